"""`--device can-emu`: a headless game played through the CAN master and the emulated
CiA 402 drives matches the same session on the simulator, and what the emulated run
cannot serve is refused with the reason."""

from __future__ import annotations

import math
import statistics
import threading

import numpy as np
import pytest

from device.can.emulated import EmulatedCanBackend, emulated_config
from device.robots import load_robot
from game.session import run_headless_session

#: can-emu − sim over seeds 0–4 (shelves, moderate, 30 s; `python tools/figures_games.py
#: --only can`, 2026-12-17): per robot the gaps in score, successes and trials, and
#: each session's median over its paired reaches (those that succeeded in both, paired by
#: trial index) of the movement-time gap [ms]. The bus adds one servo period of delay,
#: torque, position and velocity quantisation and a filtered velocity.
MEASURED_GAPS = {
    "rehab3d": {"score": (0, 0, 0, 0, 0), "successes": (0, 0, 0, 0, 0),
                "trials": (0, 0, 0, 0, 0), "movement_ms": (16.0, 11.2, 7.9, 26.7, 5.6)},
    "exo5": {"score": (10, 0, 0, 0, 0), "successes": (1, 0, 0, 0, 0),
             "trials": (1, 0, 0, 0, 0), "movement_ms": (0.3, -2.6, 5.4, 11.3, -0.5)},
    "wrex5": {"score": (0, 0, 0, 0, 0), "successes": (0, 0, 0, 0, 0),
              "trials": (0, 0, 0, 0, 0), "movement_ms": (-2.0, 3.1, -5.6, -10.6, -5.3)},
}
#: one count of each: 10 points (a success), a success, a trial, a 60 Hz frame [ms]
QUANTUM = {"score": 10.0, "successes": 1.0, "trials": 1.0, "movement_ms": 1000.0 / 60.0}
T975_4 = 2.776  # Student's t, 97.5 % quantile, 4 degrees of freedom (5 seeds)


def allowed(robot: str, what: str) -> tuple[float, float]:
    """The band one seed's gap must lie in: the measured mean ± max(t(0.975, 4)·sd·√(1 +
    1/5), one count). That is the 95 % prediction interval for one more seed's gap from
    the 5 measured ones (the gap is a property of the bus; seed to seed it is a sample
    of one distribution), widened to one count where the seeds agree (sd 0): a gap is a
    difference of whole counts (movement times of whole frames), and one count is its
    smallest change (e.g. a reach that ends just before the session's end on one device
    and is cut off by it on the other)."""
    gaps = MEASURED_GAPS[robot][what]
    mean = statistics.fmean(gaps)
    w = max(T975_4 * statistics.stdev(gaps) * math.sqrt(1.0 + 1.0 / len(gaps)),
            QUANTUM[what])
    return mean - w, mean + w


# a hang guard, not a timing target: one robot's pair of 30 s sessions took 64-89 s on a
# quiet host here (2026-12-17) and over 120 s on CI's loaded machine
@pytest.mark.timeout(600)
@pytest.mark.parametrize("robot", ["rehab3d", "exo5", "wrex5"])
def test_a_headless_session_over_the_emulated_bus_matches_the_simulator(robot: str) -> None:
    """rehab3d: 3 CiA 402 drives + 2 sensors on two buses; exo5: 5 drives on two buses;
    wrex5: 5 AK motors on two buses, the sensors on a third. Seed 0's gaps in score,
    successes and trials, and the median movement-time gap of the reaches that succeeded
    in both, lie in the bands `allowed` derives from seeds 0–4. The median, not each
    reach: a reach's movement time is the sum of its phases' onset-to-offset times
    (`therapy.reaching`), and in 9 of the 75 measured reaches a sub-movement near the
    speed threshold counted on one device and not on the other (0.6–1.0 s), where the
    other 66 agree within 2.3 % (≤ 80 ms)."""
    threads = threading.active_count()
    sim = run_headless_session("shelves", robot=robot, duration_s=30.0, seed=0)
    emu = run_headless_session("shelves", robot=robot, duration_s=30.0, seed=0,
                               device="can-emu")
    assert emu["device"] == "can-emu" and emu["device_status"] == "ok"
    assert not [e for e in emu["events"] if e["type"] in ("protective_stop", "fault")]
    pairs = [(a["movement_time_s"], b["movement_time_s"])
             for a, b in zip(sim["trials"], emu["trials"], strict=False)
             if a["success"] and b["success"]]
    assert len(pairs) >= 3
    gaps = {"score": emu["score"] - sim["score"],
            "successes": emu["successes"] - sim["successes"],
            "trials": len(emu["trials"]) - len(sim["trials"]),
            "movement_ms": statistics.median(1000.0 * (b - a) for a, b in pairs)}
    for what, gap in gaps.items():
        lo, hi = allowed(robot, what)
        assert lo - 1e-9 <= gap <= hi + 1e-9, (what, gap, (lo, hi), sim["score"],
                                               emu["score"], pairs)
    assert emu["sim_time_s"] == pytest.approx(sim["sim_time_s"], abs=1e-6)
    assert threading.active_count() == threads  # emulator and master threads ended


@pytest.mark.timeout(120)
def test_a_run_over_two_emulated_buses_is_deterministic() -> None:
    """Lockstep over two buses: the plant steps once per servo tick whatever the machine's
    load, so the same seed gives the same trials, to the bit (an early step on a wall-
    clock timeout once made these differ under load)."""
    runs = [run_headless_session("stove", robot="exo5", duration_s=10.0, seed=4,
                                 device="can-emu") for _ in range(2)]
    assert runs[0]["trials"] and runs[0]["trials"] == runs[1]["trials"]
    assert runs[0]["score"] == runs[1]["score"]


def test_the_emulated_configuration_and_its_refusals() -> None:
    cfg = emulated_config("rehab3d", "cia402", "chan-x")
    assert [(b.interface, b.channel) for b in cfg.buses] == [
        ("virtual", "chan-x-can0"), ("virtual", "chan-x-can1")]
    assert {j.protocol for j in cfg.joints} == {"cia402"}
    assert cfg.force_sensor.bus == "can1" and cfg.grip_sensor.node_id == 11  # over CAN
    assert emulated_config("rehab3d", "ak_mit", "c").source.endswith("rehab3d_ak.toml")
    assert EmulatedCanBackend(load_robot("wrex5")).protocol == "ak_mit"  # its shipped one
    assert len(EmulatedCanBackend(load_robot("exo5")).config.buses) == 2
    with pytest.raises(ValueError, match="no shipped cia402 configuration for 'wrex5'"):
        emulated_config("wrex5", "cia402", "c")
    with pytest.raises(ValueError, match="valid: cia402, ak_mit"):
        emulated_config("rehab3d", "ethercat", "c")
    with pytest.raises(ValueError, match="valid devices: sim, can-emu"):
        run_headless_session("shelves", device="ethercat")


@pytest.mark.timeout(60)
@pytest.mark.parametrize("robot", ["rehab3d", "exo5", "wrex5"])
def test_force_and_grip_cross_the_bus_from_the_sensor_nodes(robot: str) -> None:
    """The handle's force and the grip reach the master as the sensor nodes' TPDOs
    (0.01 N counts), equal to the plant's reading of the same step to half a count; a
    sensor that goes silent is a protective stop naming it."""
    from device.backend import BackendError, HumanInput
    from device.state import Status

    rob = load_robot(robot)
    with EmulatedCanBackend(rob, seed=3) as backend:
        emu = backend.emulator
        s = backend.read()
        backend.set_human(HumanInput(target=rob.fk(s.q) + np.array([0.0, 0.0, 0.03]),
                                     stiffness_n_per_m=800.0, grip=0.4))
        for _ in range(200):
            backend.write(np.zeros(rob.nv), True)
            s = backend.read()
            r = emu.reading()  # the emulator is idle between the master's cycles
            assert np.allclose(s.force_n, r.force_n, atol=0.005 + 1e-9)
            assert s.grip_force_n == pytest.approx(r.grip_force_n, abs=0.005 + 1e-9)
            assert s.grip == pytest.approx(r.grip, abs=0.005 / 200.0 + 1e-9)
        assert s.force_n[2] > 10.0 and s.grip == pytest.approx(0.4, abs=1e-3)
        assert not backend.master.stats["bad_length"]
        grip_node = emu.sensors[backend.config.grip_sensor.node_id]
        with emu.paused():
            grip_node.on_nmt(0x02)  # NMT stop: the grip sensor falls silent
        with pytest.raises(BackendError, match="grip sensor") as err:
            for _ in range(10):
                backend.write(np.zeros(rob.nv), True)
                backend.read()
        assert err.value.status is Status.PROTECTIVE_STOP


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


@pytest.mark.timeout(60)
def test_ak_local_gains_reach_the_motors_around_their_latest_reply() -> None:
    """rehab3d_ak.toml sets `ak_local_gains`: with a local spring every MIT command carries
    kp, kd = the servo's joint gains / gear² and p_des, v_des = the motor's latest reply,
    so the emulated motor's torque is the servo's torque up to the reply's quantisation
    (kp·½ position code + kd·½ velocity code + one torque code); CiA 402 drives have none."""
    from device.can import mit
    from device.fields import GravityCompensation, Spring
    from device.servo import LockstepDriver

    assert not EmulatedCanBackend(load_robot("rehab3d"), "cia402").supports_local_gains
    rob = load_robot("rehab3d")
    backend = EmulatedCanBackend(rob, "ak_mit", seed=0)
    assert backend.supports_local_gains
    sent: list[tuple] = []  # per local write: the command, and the motors as they are
    original = backend._write_local

    def spy(tau, kp, kd):  # the emulator is idle here: it has applied the last command
        motors = [(m, backend.emulator.drives[m.joint.node_id]) for m in backend.master._motors]
        sent.append((tau.copy(), kp.copy(), kd.copy(),
                     [(m.p, m.vel) for m, _ in motors],
                     [(e.kp, e.kd, e.p_des, e.v_des, e.tau_m) for _, e in motors]))
        original(tau, kp, kd)

    backend._write_local = spy
    with LockstepDriver(backend) as drv:
        x0 = rob.fk(drv.read().q)
        drv.set_field(GravityCompensation()
                      + Spring(tuple(x0 + [0.0, 0.03, 0.0]), 800.0, 40.0, local=True))
        for _ in range(600):
            drv.keepalive()
            drv.step(1)
        assert drv.read().status == "ok"
        motors = backend.master._motors
        assert backend.master.stats["local_gain_cycles"] == len(sent) > 500
    for prev, now in zip(sent, sent[1:], strict=False):
        tau, kp_j, kd_j, replies, _ = prev
        for m, (p, vel), (kp, kd, p_des, v_des, tau_m) in zip(motors, replies, now[4],
                                                               strict=True):
            lim, i = m.limits, m.joint.index
            g = m.joint.gear_ratio
            assert kp == pytest.approx(kp_j[i] / g**2, abs=mit.quantum(lim, "kp"))
            assert kd == pytest.approx(kd_j[i] / g**2, abs=mit.quantum(lim, "kd"))
            assert kp <= kp_j[i] / g**2 + 1e-12 and kd <= kd_j[i] / g**2 + 1e-12
            assert p_des == pytest.approx(p, abs=1e-9) and v_des == pytest.approx(vel, abs=1e-9)
            bound = g * (kp * mit.quantum(lim, "p_rad") + kd * mit.quantum(lim, "v_rad_s")
                         + mit.quantum(lim, "t_nm"))
            assert abs(tau_m * m.joint.direction * g - tau[i]) <= bound + 1e-9
    assert max(k.max() for _, k, _, _, _ in sent) > 10.0  # N·m/rad at the joint


@pytest.mark.timeout(120)
def test_passive_mode_over_the_emulated_ak_motors_with_local_gains_matches_the_sim() -> None:
    """Seed 000's passive circle (16 s) on rehab3d's AK motors with local gains: the same
    completion time as on the simulator and the path error within 0.2 mm of it."""
    from device.servo import LockstepDriver
    from device.sim import SimBackend
    from therapy.passive import PassiveParams, passive_patient, run_passive

    rob = load_robot("rehab3d")
    out = {}
    for kind, backend in (("sim", SimBackend(rob, seed=0)),
                          ("ak", EmulatedCanBackend(rob, "ak_mit", seed=0))):
        vp = passive_patient("healthy", rob, 0, backend.grip_full_scale_n)
        with LockstepDriver(backend) as drv:
            out[kind] = run_passive(PassiveParams(period_s=16.0), drv, vp).to_dict()
            if kind == "ak":  # the events say why, should a run ever brake early
                assert backend.master.stats["local_gain_cycles"] > 15000, (
                    backend.master.stats, drv.core.safety.events)
    assert out["ak"]["completion_time_s"] == out["sim"]["completion_time_s"] == 16.0
    assert out["ak"]["max_path_error_mm"] == pytest.approx(out["sim"]["max_path_error_mm"],
                                                           abs=0.2)
    assert not out["ak"]["stops"]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("robot", ["rehab3d", "wrex5"])
def test_an_ak_protective_stop_holds_the_arm_like_the_simulators_brake(robot: str) -> None:
    """AK motors have no brake: braked, they hold the position where the stop came with
    their own PD (15 Hz, critically damped). Measured over 1 s of e-stop: the handle
    moves 1.8 mm (rehab3d) and 3.7 mm (wrex5), as with the simulator's brake, where a
    limp "brake" let the arm fall 64 and 57 cm."""
    from device.fields import GravityCompensation
    from device.servo import LockstepDriver
    from device.sim import SimBackend

    rob = load_robot(robot)
    drops = {}
    for kind, backend in (("sim", SimBackend(rob, seed=0)),
                          ("ak", EmulatedCanBackend(rob, "ak_mit", seed=0))):
        with LockstepDriver(backend) as drv:
            drv.set_field(GravityCompensation())
            for _ in range(10):
                drv.keepalive()
                drv.step(10)
            x0 = drv.read().position
            drv.estop()
            for _ in range(100):
                drv.keepalive()
                s = drv.step(10)
            assert s.status == "estop" and s.holding
            drops[kind] = float(np.linalg.norm(s.position - x0))
    assert drops["ak"] < 5e-3
    assert drops["ak"] == pytest.approx(drops["sim"], abs=1e-3)
