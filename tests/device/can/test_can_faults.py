"""`--inject`'s CAN faults on `--device can-emu` (`device/can/emulated.py` makes them in the
emulator, `device/can/master.py` detects them): bus-off, emcy and power-cut each end, on
every robot, in the stop the master promises for it — its level, status and reason, the
bus and nodes named, within its documented timeout — with the torque cut and the brakes
(the AK motors' hold) on, the plant still stepping once per tick, no automatic restart
and no thread left behind. A fault this device cannot make is refused before it runs.

Lockstep path: `LockstepDriver` on `EmulatedCanBackend`, the fault handed to
`Backend.inject_fault` just before the tick at its time, as `device.faults`'s injector
does. The bound for every kind is the master's feedback timeout (the configs'
`feedback_timeout_periods` = 3 servo periods); in lockstep each is seen at the first read
after the fault is made, one servo period after the injection.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
import pytest

from device.backend import HumanInput
from device.can import mit
from device.can.cia402 import (
    FAULT,
    NMT_PREOP,
    OPERATION_ENABLED,
    SWITCH_ON_DISABLED,
)
from device.can.emulated import EmulatedCanBackend, check_can_fault
from device.can.emulator import EMCY_BUS_OFF_RECOVERED, EMCY_CODES
from device.faults import Fault
from device.fields import GravityCompensation
from device.robots import load_robot
from device.servo import LockstepDriver
from device.state import LEVEL_SOFTWARE, Reason, Status

pytestmark = pytest.mark.timeout(120)  # a hang guard: the file takes 30–45 s at load 10–12

ROBOTS = ("rehab3d", "exo5", "wrex5")
#: the injection time [s]: 50 ticks of a moving arm before it
T_FAULT = 0.05
#: the stop each kind must end in: (status, reason)
EXPECTED = {"bus-off": (Status.PROTECTIVE_STOP, Reason.BUS_ERROR),
            "emcy": (Status.FAULT, Reason.DRIVE_FAULT),
            "power-cut": (Status.PROTECTIVE_STOP, Reason.FEEDBACK_LOST)}
CASES = [(r, k) for r in ROBOTS for k in EXPECTED if not (r == "wrex5" and k == "emcy")]


def wait_for(cond: Callable[[], bool], wall_s: float = 2.0) -> bool:
    """Wait (wall time, the emulator's thread and timers running) until `cond()`."""
    deadline = time.monotonic() + wall_s
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.002)
    return True


def step_and_catch_up(drv: LockstepDriver, backend: EmulatedCanBackend, n: int) -> None:
    """Step the stopped driver n ticks (the latched master no longer waits for the
    feedback), then wait until the emulated plant has made a step for each."""
    emu = backend.emulator
    steps = emu.stats.plant_steps
    for _ in range(n):
        drv.keepalive()
        drv.step(1)
    assert wait_for(lambda: emu.stats.plant_steps - steps >= n), \
        f"the plant made {emu.stats.plant_steps - steps} steps for {n} ticks"


def start_moving(robot: str, seed: int) -> tuple[LockstepDriver, EmulatedCanBackend]:
    """An open driver whose arm is being pulled 3 cm by the simulated hand under gravity
    compensation, stepped to the tick before `T_FAULT`."""
    rob = load_robot(robot)
    backend = EmulatedCanBackend(rob, seed=seed)
    drv = LockstepDriver(backend).open()
    x0 = rob.fk(drv.read().q)
    drv.set_human(HumanInput(target=x0 + np.array([0.03, 0.0, 0.02]),
                             stiffness_n_per_m=300.0, damping_ns_per_m=5.0))
    drv.set_field(GravityCompensation())
    n = round(T_FAULT / drv.dt_s) - 1
    for k in range(0, n, 10):
        drv.keepalive()
        s = drv.step(min(10, n - k))
    assert s.status == "ok" and not s.holding, s.events
    assert np.linalg.norm(s.velocity) > 1e-3  # the fault meets a moving arm
    return drv, backend


def first_stop(drv: LockstepDriver, max_ticks: int = 5):
    for _ in range(max_ticks):
        drv.keepalive()
        s = drv.step(1)
        stops = [e for e in s.events if e.status is not Status.OK]
        if stops:
            return s, stops[0]
    raise AssertionError(f"no stop within {max_ticks} ticks of the injection")


@pytest.mark.parametrize(("robot", "kind"), CASES)
def test_each_can_fault_ends_in_its_stop_within_the_masters_timeout(robot: str,
                                                                    kind: str) -> None:
    seed = (ROBOTS.index(robot) + list(EXPECTED).index(kind)) % 3  # seeds 0–2 over the set
    threads = threading.active_count()
    drv, backend = start_moving(robot, seed)
    try:
        emu, cfg, master = backend.emulator, backend.config, backend.master
        first = cfg.joints[0]
        dead_bus = cfg.bus(first.bus)
        period = 1.0 / cfg.servo_rate_hz
        backend.inject_fault(Fault(kind, T_FAULT, "0x2310" if kind == "emcy" else None))
        s, ev = first_stop(drv)
        assert [f.kind for f, _ in backend.faults_made] == [kind]
        status, reason = EXPECTED[kind]
        assert (ev.level, ev.status, ev.reason) == (LEVEL_SOFTWARE, status, reason), ev
        latency = ev.t - T_FAULT
        assert latency <= cfg.feedback_timeout_periods * period + 1e-9
        assert latency == pytest.approx(period, abs=1e-9)  # the first read after the fault
        err = str(backend.last_error)
        assert f"CAN bus {dead_bus.name!r}" in err
        if kind == "bus-off":
            assert "bus-off" in err
        elif kind == "emcy":
            assert ev.detail == 0x2310 and "EMCY 0x2310" in err
            assert f"node {first.node_id} ({first.name})" in err
        else:  # every silent node named, on every bus, and what silences them all
            for j in cfg.joints:
                assert f"{j.node_id} ({j.name})" in err, err
            assert "power cut" in err
        # the stop holds: braked, the servo's zero torque, the same stop, no other
        for _ in range(20):
            drv.keepalive()
            s = drv.step(1)
        assert s.holding and s.status == status.label and np.all(s.tau == 0.0)
        assert [e.reason for e in s.events if e.status is not Status.OK] == [reason]
        # the plant steps once per tick, the bus-off one's included (lockstep waits only
        # for the channels still carrying frames), so what the arm does is physics
        step_and_catch_up(drv, backend, 30)
        # what the drives do: torque off and brakes on (CiA 402; on a dead bus once the
        # drive finds it off at its next heartbeat and takes its 0x6007 fault action);
        # AK motors hold with the master's brake PD, or go limp at their CAN timeout on
        # the dead bus (they have no brake)
        plant, drives = emu.backend, emu.drives
        dead = {j.node_id for j in cfg.joints_on(dead_bus.name)}
        if backend.protocol == "cia402":
            assert wait_for(lambda: not any(d.state == OPERATION_ENABLED
                                            for d in drives.values()))
            step_and_catch_up(drv, backend, 3)
            assert not plant.tau_cmd.any() and all(plant.brake_mask), \
                (plant.tau_cmd, plant.brake_mask)
        elif kind == "power-cut":
            assert not plant.tau_cmd.any() and all(plant.brake_mask)
        else:
            motors = {m.joint.node_id: m for m in master._motors}
            assert wait_for(lambda: all(drives[i].limp for i in dead))
            step_and_catch_up(drv, backend, 3)
            for nid, m in drives.items():
                if nid in dead:
                    assert (m.kp, m.kd, m.t_ff, m.tau_m) == (0.0, 0.0, 0.0, 0.0)
                else:
                    lim = m.limits
                    assert m.kp == pytest.approx(motors[nid].hold_kp,
                                                 abs=mit.quantum(lim, "kp"))
                    assert m.kp > 0.0 and abs(m.t_ff) <= mit.quantum(lim, "t_nm")
        # the operator's reset and a new field do not restart motion
        drv.reset()
        drv.set_field(GravityCompensation())
        for _ in range(20):
            drv.keepalive()
            s = drv.step(1)
            assert s.holding and s.status != "ok"
    finally:
        drv.close()
    assert threading.active_count() == threads  # emulator and canopen threads ended


@pytest.mark.parametrize("robot", ["rehab3d", "wrex5"])
def test_power_returns_the_drives_boot_unconfigured_and_nothing_moves(robot: str) -> None:
    """When the supply returns the drives boot as from power-on — CiA 402: boot-up, NMT
    PRE-OPERATIONAL, every object at its default (no PDO mapping, no heartbeat consumer,
    no mode), SWITCH ON DISABLED; AK motors in rest mode — and neither they nor the
    master, still latched, restart motion after the operator's reset and a new field."""
    threads = threading.active_count()
    drv, backend = start_moving(robot, 0)
    try:
        emu = backend.emulator
        backend.inject_fault(Fault("power-cut", T_FAULT))
        first_stop(drv)
        emu.supply_restore()
        drv.reset()
        drv.set_field(GravityCompensation())
        for _ in range(50):
            drv.keepalive()
            s = drv.step(1)
            assert s.holding and s.status == "protective_stop"
        step_and_catch_up(drv, backend, 1)
        for d in emu.drives.values():
            assert d.supplied
            if backend.protocol == "cia402":
                assert (d.nmt, d.state) == (NMT_PREOP, SWITCH_ON_DISABLED)
                # what the master configured is gone: heartbeat consumer and producer, CST
                assert d.values[(0x1016, 1)] == 0 and d.values[(0x1017, 0)] == 0
                assert d.values[(0x6060, 0)] == 0
            else:
                assert not d.motor_mode and d.tau_m == 0.0
        assert not emu.backend.tau_cmd.any()
        assert backend.master.stats["frames_out"] > 0  # the master kept braking
    finally:
        drv.close()
    assert threading.active_count() == threads


def test_a_bus_that_comes_back_restarts_nothing() -> None:
    """rehab3d's drive bus goes bus-off and returns: the drives, faulted when they found
    it off, say they recovered (EMCY 0x8140) and stay in FAULT; the master stays stopped."""
    drv, backend = start_moving("rehab3d", 1)
    try:
        emu, cfg = backend.emulator, backend.config
        backend.inject_fault(Fault("bus-off", T_FAULT))
        first_stop(drv)
        assert wait_for(lambda: all(d.state == FAULT for d in emu.drives.values()))
        assert all(d.values[(0x603F, 0)] == 0x8100 for d in emu.drives.values())
        sent = emu.stats.emcy_sent
        emu.bus_restore(cfg.bus(cfg.joints[0].bus).channel)
        assert emu.stats.emcy_sent - sent == len(emu.drives)  # one EMCY each:
        assert EMCY_BUS_OFF_RECOVERED == 0x8140  # "recovered from bus-off"
        drv.reset()
        drv.set_field(GravityCompensation())
        for _ in range(30):
            drv.keepalive()
            s = drv.step(1)
            assert s.holding and s.status == "protective_stop"
        step_and_catch_up(drv, backend, 1)
        assert all(d.state == FAULT for d in emu.drives.values())
        assert not emu.backend.tau_cmd.any() and all(emu.backend.brake_mask)
    finally:
        drv.close()


def test_faults_this_device_cannot_make_are_refused_before_they_run() -> None:
    wrex5 = EmulatedCanBackend(load_robot("wrex5"))
    with pytest.raises(ValueError, match=r"MIT mode \(protocol ak_mit\), which has no "
                                         r"EMCY.*valid here: bus-off, power-cut"):
        wrex5.check_fault(Fault("emcy", 6.0, "0x2310"))
    rehab3d = EmulatedCanBackend(load_robot("rehab3d"))
    with pytest.raises(ValueError, match=r"EMCY code 0x1234 is not one.*valid codes: "
                                         r"0x2310 \(continuous over-current\)"):
        rehab3d.check_fault(Fault("emcy", 6.0, "0x1234"))
    with pytest.raises(ValueError, match="the CAN faults are bus-off, emcy, power-cut"):
        rehab3d.check_fault(Fault("nan-sensor", 6.0))
    for code in EMCY_CODES:
        rehab3d.check_fault(Fault("emcy", 6.0, f"0x{code:04X}"))
    # the same without a backend, from the robot's shipped configuration (a run's check
    # before it starts)
    with pytest.raises(ValueError, match=r"protocol ak_mit\), which has no EMCY"):
        check_can_fault(Fault("emcy", 6.0, "0x2310"), "wrex5")
    for kind in ("bus-off", "power-cut"):
        check_can_fault(Fault(kind, 6.0), "wrex5")
    check_can_fault(Fault("emcy", 6.0, "0x4310"), "exo5")
    with LockstepDriver(rehab3d) as drv:  # refused at injection too: nothing is pending
        with pytest.raises(ValueError, match="0x1234"):
            rehab3d.inject_fault(Fault("emcy", 0.0, "0x1234"))
        drv.set_field(GravityCompensation())
        drv.keepalive()
        assert drv.step(5).status == "ok" and not rehab3d.faults_made
        emu = rehab3d.emulator
        with pytest.raises(ValueError, match="the drives are 1, 2, 3"):
            emu.supply_cut([9])
        with pytest.raises(ValueError, match="no emulated channel 'can9'"):
            emu.bus_off("can9")

