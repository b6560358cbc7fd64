"""`--device can-emu`: a headless game played through the CAN master and the emulated
CiA 402 drives matches the same session on the simulator, and what the emulated run
cannot serve is refused with the reason."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from device.can.emulated import EmulatedCanBackend, emulated_config
from device.robots import load_robot
from game.session import run_headless_session

#: tolerances of can-emu against sim (measured: shelves 30 s, moderate, seed 0: score
#: 60 vs 60, 6 vs 6 successes of 7 trials, mean movement time 3.20 vs 3.49 s): the bus
#: adds one servo period of delay, 1 ‰ torque quantisation and a filtered velocity
SCORE_TOL = 10
SUCCESS_TOL = 1
MOVEMENT_TIME_REL = 0.25


@pytest.mark.timeout(120)
def test_a_headless_session_over_the_emulated_bus_matches_the_simulator() -> None:
    threads = threading.active_count()
    sim = run_headless_session("shelves", duration_s=30.0, seed=0)
    emu = run_headless_session("shelves", duration_s=30.0, seed=0, device="can-emu")
    assert emu["device"] == "can-emu" and emu["device_status"] == "ok"
    assert not [e for e in emu["events"] if e["type"] in ("protective_stop", "fault")]
    assert abs(emu["score"] - sim["score"]) <= SCORE_TOL
    assert abs(emu["successes"] - sim["successes"]) <= SUCCESS_TOL
    assert abs(len(emu["trials"]) - len(sim["trials"])) <= 1
    mt = [np.mean([t["movement_time_s"] for t in r["trials"]]) for r in (sim, emu)]
    assert mt[1] == pytest.approx(mt[0], rel=MOVEMENT_TIME_REL)
    assert emu["sim_time_s"] == pytest.approx(sim["sim_time_s"], abs=1e-6)
    assert threading.active_count() == threads  # emulator and master threads ended


def test_the_emulated_configuration_and_its_refusals() -> None:
    cfg = emulated_config("rehab3d", "cia402", "chan-x")
    assert [b.interface for b in cfg.buses] == ["virtual"] and cfg.buses[0].channel == "chan-x"
    assert {j.protocol for j in cfg.joints} == {"cia402"} and cfg.force_sensor is None
    with pytest.raises(ValueError, match="sit on 2 buses"):
        EmulatedCanBackend(load_robot("exo5"))
    with pytest.raises(ValueError, match="valid: cia402, ak_mit"):
        emulated_config("rehab3d", "ethercat", "c")
    with pytest.raises(ValueError, match="valid devices: sim, can-emu"):
        run_headless_session("shelves", device="ethercat")


@pytest.mark.timeout(60)
def test_the_real_time_servo_process_runs_the_emulated_bus() -> None:
    """The window's driver with `--device can-emu`: master and emulator both live in the
    servo process (a virtual bus does not cross processes) and keep real time."""
    import time

    from device.fields import GravityCompensation
    from device.realtime import RealtimeDriver, ServoSpec

    drv = RealtimeDriver(ServoSpec(robot="rehab3d", backend="can-emu")).open()
    try:
        drv.set_field(GravityCompensation(device=1.0, arm=1.0))
        t0, s0 = time.perf_counter(), drv.read()
        while time.perf_counter() - t0 < 1.0:
            drv.keepalive()
            time.sleep(0.02)
        s1 = drv.read()
        assert s1.status == "ok", s1.events
        assert s1.t - s0.t == pytest.approx(time.perf_counter() - t0, abs=0.3)
    finally:
        drv.close()


@pytest.mark.timeout(60)
def test_can_stops_reach_the_servo_with_their_status_reason_and_code() -> None:
    """An EMCY is a fault carrying its code; the hard-wired power cut a protective stop;
    neither restarts motion after a reset and a fresh field."""
    from device.fields import GravityCompensation
    from device.servo import LockstepDriver
    from device.state import Reason

    for provoke, status, reason, detail in (
            (lambda emu: emu.inject_emcy(2, 0x2310), "fault", Reason.DRIVE_FAULT, 0x2310),
            (lambda emu: emu.power_cut(), "protective_stop", Reason.POWER_CUT, None)):
        backend = EmulatedCanBackend(load_robot("rehab3d"))
        with LockstepDriver(backend) as drv:
            drv.set_field(GravityCompensation(device=1.0, arm=1.0))
            drv.keepalive()
            assert drv.step(50).status == "ok"
            provoke(backend.emulator)
            drv.keepalive()
            s = drv.step(5)
            assert s.status == status and s.holding
            ev = s.events[-1]
            assert ev.reason is reason, ev
            if detail is not None:
                assert ev.detail == detail
            drv.reset()
            drv.set_field(GravityCompensation(device=1.0, arm=1.0))
            drv.keepalive()
            assert drv.step(20).status != "ok"  # no automatic restart of motion


def test_the_servo_fits_torques_into_the_hardware_limits() -> None:
    """The config's joint limits (rehab3d.toml: 60 N·m at theta2, below the model's
    100 N·m) are what the servo fits into, so the force keeps its direction and the
    master's own clamp never has to cut one joint alone."""
    from device.servo import ServoCore

    rob = load_robot("rehab3d")
    backend = EmulatedCanBackend(rob)
    core = ServoCore(backend)
    limits = np.array([j.torque_limit_nm for j in backend.config.joints])
    assert np.array_equal(core.tau_max, np.minimum(rob.tau_max, limits))
    assert core.tau_max[1] < rob.tau_max[1]
