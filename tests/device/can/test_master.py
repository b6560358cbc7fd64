"""`CanBackend` (device/can/master.py) against the drive emulator on python-can's virtual
bus: bring-up, the servo loop through CAN, what is put on the wire, and every stop.

Each test uses its own virtual channel(s). The servo loop currently turns every
`BackendError` into a `fault` with reason FEEDBACK_LOST (device/servo.py); the stop the
backend asks for (`CanBackendError.status`: protective stop or fault, `detail`, `code`)
is checked on `backend.last_error`, and `assert_stopped` also accepts the servo mapping
that status through once it does.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import struct
import time

import can
import numpy as np
import pytest

from device.backend import BackendError
from device.can import mit
from device.can.config import HardwareConfig, load_config
from device.can.emulated import emulator_motor_configs
from device.can.emulator import (
    EMCY_HEARTBEAT,
    FAULT,
    OPERATION_ENABLED,
    SWITCHED_ON,
    run_emulator,
)
from device.can.master import (
    LOCKSTEP_SDO_TIMEOUT_S,
    CanBackend,
    CanBackendError,
    default_bus_factory,
)
from device.fields import GravityCompensation, Spring
from device.robots import load_robot
from device.servo import LockstepDriver
from device.sim import SimBackend
from device.state import Status

pytestmark = pytest.mark.timeout(60)

ASSETS = "assets/can"
_ids = itertools.count()


@pytest.fixture(scope="module")
def robot():
    return load_robot("rehab3d")


def channel(tag: str) -> str:
    return f"test-master-{tag}-{next(_ids)}-{time.monotonic_ns()}"


def virtual(name: str, tag: str, sensors: bool = False) -> HardwareConfig:
    """The shipped config `name` on unique virtual channels; without its sensors unless
    asked (the emulator has none)."""
    cfg = load_config(f"{ASSETS}/{name}.toml")
    buses = tuple(dataclasses.replace(b, interface="virtual", channel=channel(f"{tag}-{b.name}"))
                  for b in cfg.buses)
    if not sensors:
        buses = tuple(b for b in buses if cfg.joints_on(b.name))
        cfg = dataclasses.replace(cfg, force_sensor=None, grip_sensor=None)
    return dataclasses.replace(cfg, buses=buses)


def protocol_of(cfg: HardwareConfig) -> str:
    return cfg.joints[0].protocol


def emulate(robot, cfg: HardwareConfig, **kw):
    bus = cfg.bus(cfg.joints[0].bus)
    return run_emulator(robot, protocol_of(cfg), bus.channel,
                        [j.node_id for j in cfg.joints], config=emulator_motor_configs(cfg),
                        **kw)


class RecordingBus(can.BusABC):
    """A python-can bus wrapping another: records every frame sent; `failing = True`
    makes send raise `can.CanOperationError` (a bus-off controller)."""

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.sent: list[tuple[int, bytes]] = []
        self.failing = False
        super().__init__(channel=getattr(inner, "channel_info", "inner"))
        self.channel_info = f"recording {inner.channel_info}"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.failing:
            raise can.CanOperationError("bus-off (test)")
        self.sent.append((msg.arbitration_id, bytes(msg.data)))
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None):
        return self.inner._recv_internal(timeout)

    def shutdown(self) -> None:
        self.inner.shutdown()
        super().shutdown()


class Recorder:
    """bus_factory that wraps every bus in a RecordingBus."""

    def __init__(self) -> None:
        self.buses: list[RecordingBus] = []

    def __call__(self, bus_cfg):
        rb = RecordingBus(default_bus_factory(bus_cfg))
        self.buses.append(rb)
        return rb

    @property
    def sent(self) -> list[tuple[int, bytes]]:
        return [f for b in self.buses for f in b.sent]


def rogue(cfg: HardwareConfig, bus_name: str | None = None) -> can.BusABC:
    """Another node on the bus (to inject frames)."""
    bus = cfg.bus(bus_name or cfg.joints[0].bus)
    return can.Bus(interface="virtual", channel=bus.channel)


def silence_tpdo1(cfg: HardwareConfig, node_id: int) -> None:
    """Another SDO client sets drive `node_id`'s TPDO1 COB-ID invalid (0x1800:1 bit 31):
    the drive stops sending its statusword and position, as if its link were cut."""
    other = rogue(cfg)
    try:
        value = 0xC0000180 + node_id
        other.send(can.Message(arbitration_id=0x600 + node_id, is_extended_id=False,
                               data=struct.pack("<BHBI", 0x23, 0x1800, 1, value)))
        reply = other.recv(1.0)
        while reply is not None and reply.arbitration_id != 0x580 + node_id:
            reply = other.recv(1.0)
        assert reply is not None and reply.data[0] == 0x60, reply  # download confirmed
    finally:
        other.shutdown()


def stop_emulator(emu) -> None:
    emu.stop()
    deadline = time.monotonic() + 2.0
    while emu.alive and time.monotonic() < deadline:
        time.sleep(0.005)
    assert not emu.alive


def tick_until_stopped(d: LockstepDriver, max_ticks: int = 50) -> int:
    """Step one tick at a time until the device reports a stop; returns the ticks taken."""
    for k in range(1, max_ticks + 1):
        s = d.step(1)
        if s.status != "ok":
            return k
    raise AssertionError(f"no stop within {max_ticks} ticks")


def assert_stopped(d: LockstepDriver, backend: CanBackend, status: Status, text: str) -> None:
    # one more tick: a stop raised by write() shows as holding from the next tick on
    s = d.step(1)
    err = backend.last_error
    assert isinstance(err, CanBackendError) and err.status is status, err
    assert text in str(err), str(err)
    # the servo makes the stop the backend asked for, with its reason and detail
    assert s.status == status.label and s.holding, s
    ev = s.events[0]
    assert (ev.status, ev.reason) == (status, err.reason), s.events
    if err.code is not None:
        assert ev.detail == err.code


def assert_no_restart(d: LockstepDriver, backend: CanBackend, rec: Recorder | None = None,
                      field=None) -> None:
    """After a stop: reset and a new field (the operator's resume) never move the device;
    every RPDO sent from then on is braked (controlword 0x07, zero torque)."""
    n0 = len(rec.sent) if rec else 0
    d.reset()
    d.set_field(field or GravityCompensation())
    for _ in range(20):
        d.keepalive()
        s = d.step(1)
        assert s.holding and s.status != "ok"
    with pytest.raises(BackendError):
        backend.read()
    if rec is not None:
        cia = [(cob, data) for cob, data in rec.sent[n0:] if 0x201 <= cob <= 0x27F]
        assert cia, "no RPDO sent after the stop"
        assert all(struct.unpack("<Hh", data) == (0x07, 0) for _, data in cia)


def run_field(d: LockstepDriver, field, seconds: float) -> None:
    d.set_field(field)
    n = round(seconds / d.dt_s)
    for k in range(0, n, 16):
        d.keepalive()
        d.step(min(16, n - k))


SPRING_OFFSET = np.array([0.06, -0.04, 0.05])


def spring_field(robot):
    return GravityCompensation() + Spring(robot.fk(robot.q_home) + SPRING_OFFSET, 300.0, 15.0)


# =========================================================================== bring-up
def test_bringup_of_three_cia402_drives_to_operation_enabled(robot):
    cfg = virtual("rehab3d", "bringup")
    with emulate(robot, cfg) as emu:
        be = CanBackend(robot, cfg, lockstep=True)
        with be:
            s = be.read()  # the first cycle's feedback: the bring-up's braked cycle
            assert np.abs(s.q - robot.q_home).max() < 1e-3
            # the emulated drives hold exactly the configuration the master wrote
            for j in cfg.joints:
                drv = emu.drives[j.node_id]
                assert drv.nmt == 0x05  # OPERATIONAL
                assert drv.values[(0x6061, 0)] == 10  # CST
                assert drv.values[(0x1016, 1)] == (127 << 16) | 1000  # lockstep: 1 s
                assert drv.values[(0x1017, 0)] == 100
                assert drv.values[(0x6007, 0)] == 1
                assert drv.values[(0x6072, 0)] == j.max_torque_permille
                assert drv.values[(0x1801, 2)] == 10  # TPDO2 every 10th SYNC
                assert [drv.values[(0x1A00, i)] for i in (1, 2, 3)] == \
                    [0x60410010, 0x60640020, 0x60770010]
                # after the bring-up's last (braked) cycle: SWITCHED ON, brake on
                assert drv.state == SWITCHED_ON
            assert be.bringup_s < 2.0
            be.write(np.zeros(3), False)
            be.read()
            assert all(emu.drives[j.node_id].state == OPERATION_ENABLED for j in cfg.joints)
            be.write(np.zeros(3), True)
            be.read()
            assert all(emu.drives[j.node_id].state == SWITCHED_ON for j in cfg.joints)
        print(f"bring-up of 3 drives: {be.bringup_s * 1e3:.1f} ms")
        # closed: disable voltage, then NMT reset communication (heartbeat consumer off)
        time.sleep(0.1)
        for j in cfg.joints:
            drv = emu.drives[j.node_id]
            assert drv.state_name == "SWITCH ON DISABLED" and drv.nmt == 0x7F
            assert drv.values[(0x1016, 1)] == 0


def test_bringup_resets_a_faulted_drive_and_names_a_missing_one(robot):
    cfg = virtual("rehab3d", "bringup-fault")
    with emulate(robot, cfg) as emu:
        emu.inject_emcy(2, 0x2310)
        time.sleep(0.01)
        with CanBackend(robot, cfg, lockstep=True) as be:
            assert any("node 2 (theta2) was in FAULT" in m for m in be.bringup_log)
            be.write(np.zeros(3), False)
            be.read()
            assert emu.drives[2].state == OPERATION_ENABLED
    # node 3 absent: a clear error naming it, bounded by canopen's SDO timeout
    cfg = virtual("rehab3d", "bringup-missing")
    bus = cfg.bus("can0")
    with run_emulator(robot, "cia402", bus.channel, [1, 2, 4],
                      config=emulator_motor_configs(cfg)):
        be = CanBackend(robot, cfg, lockstep=True)
        t0 = time.perf_counter()
        with pytest.raises(CanBackendError, match=r"node 3 \(theta3\).*no SDO answer"):
            be.open()
        # the emulated drives' SDO wait (they answer from a thread that shares the CPU)
        assert LOCKSTEP_SDO_TIMEOUT_S <= time.perf_counter() - t0 < 5.0
        assert not be.is_open
        be.close()  # harmless


def test_bringup_with_motor_power_off_names_the_state_it_got_stuck_in(robot):
    cfg = virtual("rehab3d", "bringup-power")
    with emulate(robot, cfg) as emu:
        emu.power_cut()
        be = CanBackend(robot, cfg, lockstep=True, bringup_timeout_s=0.3)
        with pytest.raises(CanBackendError, match=r"stuck in SWITCH ON DISABLED.*motor power off"):
            be.open()


def test_rated_torque_mismatch_is_refused(robot):
    cfg = virtual("rehab3d", "bringup-rated")
    wrong = [dataclasses.replace(m, rated_torque_nm=1.2) for m in emulator_motor_configs(cfg)]
    with run_emulator(robot, "cia402", cfg.bus("can0").channel, [1, 2, 3], config=wrong):
        with pytest.raises(CanBackendError, match="0x6076 motor rated torque is 1200"):
            CanBackend(robot, cfg, lockstep=True).open()


def test_ak_bringup_enters_motor_mode(robot):
    cfg = virtual("rehab3d_ak", "ak-bringup")
    with emulate(robot, cfg) as emu:
        with CanBackend(robot, cfg, lockstep=True) as be:
            assert all(emu.drives[j.node_id].motor_mode for j in cfg.joints)
            s = be.read()
            assert np.abs(s.q - robot.q_home).max() < 2e-3
        time.sleep(0.05)
        assert not any(m.motor_mode for m in emu.drives.values())  # EXIT_MOTOR_MODE


# ===================================================================== servo through CAN
@pytest.mark.parametrize("name", ["rehab3d", "rehab3d_ak"])
def test_spring_field_through_can_moves_like_the_simulator(robot, name):
    """1 s of a 300 N/m spring 8.8 cm away, LockstepDriver on CanBackend vs SimBackend.
    Measured: 0.044 mm apart on CiA 402 (61 µrad position counts, 1 ‰ torque steps, the
    estimated velocity; 0.09–0.14 mm before the drives' braked bring-up stopped letting
    the arm sag) and 0.081 mm on AK (starting from the motors' hold); tolerance 0.5 mm.
    The handle travels 87 mm."""
    field = spring_field(robot)
    ref = LockstepDriver(SimBackend(robot, seed=0)).open()
    run_field(ref, field, 1.0)
    x_ref = ref.read().position
    cfg = virtual(name, f"spring-{name}")
    with emulate(robot, cfg) as emu, \
            LockstepDriver(CanBackend(robot, cfg, lockstep=True)) as d:
        run_field(d, field, 1.0)
        s = d.read()
        assert s.status == "ok", s.events
        assert np.linalg.norm(s.position - x_ref) < 5e-4
        assert np.linalg.norm(s.position - robot.fk(robot.q_home)) > 0.08
        # and the reading is the plant's own (lockstep: the emulator waits for the SYNC)
        assert np.abs(s.q - emu.backend.q).max() < 0.05  # one step of motion apart
        assert d.backend.stats["stale_reads"] == 0


def test_velocity_estimate_error(robot):
    """The estimated joint velocity against the plant's (module docstring: 100 Hz
    low-pass of the position difference, the drive's 0x606C every 10th SYNC). Measured
    RMS 0.0084 rad/s, max 0.030 rad/s."""
    cfg = virtual("rehab3d", "velocity")
    with emulate(robot, cfg) as emu:
        be = CanBackend(robot, cfg, lockstep=True)
        errors = []
        read = be._read

        def spy():
            s = read()
            errors.append(s.v - emu.backend.v)  # the emulator waits for the next SYNC
            return s

        be._read = spy
        with LockstepDriver(be) as d:
            run_field(d, spring_field(robot), 1.0)
        e = np.array(errors[1:])
        assert np.sqrt((e ** 2).mean()) < 0.015
        assert np.abs(e).max() < 0.06


# ============================================================================ the wire
def _decode_rpdos(cfg, frames):
    joints = {0x200 + j.node_id: j for j in cfg.joints}
    out = []
    for cob, data in frames:
        if cob in joints:
            j = joints[cob]
            assert len(data) == 4
            cw, pm = struct.unpack("<Hh", data)
            out.append((j, cw, pm, j.direction * j.gear_ratio * pm / 1000.0 * j.rated_torque_nm))
    return out


def test_no_frame_ever_carries_a_nonfinite_or_out_of_range_torque(robot):
    cfg = virtual("rehab3d", "wire")
    rec = Recorder()
    with emulate(robot, cfg), CanBackend(robot, cfg, lockstep=True, bus_factory=rec) as be:
        d = LockstepDriver(be)
        # the servo at its limits: a stiff spring far away saturates the drives
        far = robot.fk(robot.q_home) + np.array([0.3, 0.3, -0.3])
        run_field(d, GravityCompensation() + Spring(far, 1000.0, 0.0), 0.05)
        nan = float("nan")
        bad = [np.array([nan, 1.0, 2.0]), np.array([1.0, math.inf, 0.0]),
               np.array([-math.inf, 0.0, 0.0]), np.array([1.0, 2.0]), np.array([1e9, -1e9, 1e300])]
        n_before = be.stats["nonfinite_torque"]
        marks = []
        for tau in bad:
            marks.append(len(rec.sent))
            be.write(tau, False)
            be.read()
        assert be.stats["nonfinite_torque"] - n_before == 4
        # the four bad vectors were sent as braked zero torque
        for m in marks[:4]:
            cycle = _decode_rpdos(cfg, rec.sent[m:m + 4])
            assert len(cycle) == 3 and all(cw == 0x07 and pm == 0 for _, cw, pm, _ in cycle)
        # 1e9 N·m was clamped to each joint's limit
        big = _decode_rpdos(cfg, rec.sent[marks[4]:marks[4] + 4])
        assert [t for *_, t in big] == pytest.approx([60.0, -60.0, 60.0], abs=0.02)
    frames = _decode_rpdos(cfg, rec.sent)
    assert len(frames) > 100
    for j, cw, pm, tau in frames:
        assert cw in (0x00, 0x06, 0x07, 0x0F, 0x80)
        assert math.isfinite(tau) and abs(tau) <= j.torque_limit_nm + 1e-9
        assert abs(pm) <= j.max_torque_permille
    assert any(abs(tau) > 59.9 for *_, tau in frames)  # the limit was reached


def test_no_ak_frame_ever_carries_a_nonfinite_or_out_of_range_torque(robot):
    cfg = virtual("rehab3d_ak", "wire-ak")
    rec = Recorder()
    with emulate(robot, cfg), CanBackend(robot, cfg, lockstep=True, bus_factory=rec) as be:
        d = LockstepDriver(be)
        far = robot.fk(robot.q_home) + np.array([0.3, 0.3, -0.3])
        run_field(d, GravityCompensation() + Spring(far, 1000.0, 0.0), 0.05)
        for tau in (np.array([float("nan"), 1.0, 2.0]), np.array([1e9, -1e9, 1e9])):
            be.write(tau, False)
            be.read()
        assert be.stats["nonfinite_torque"] == 1
        hold = {m.joint.node_id: (m.hold_kp, m.hold_kd) for m in be._motors}
    joints = {j.node_id: j for j in cfg.joints}
    n = held = 0
    for cob, data in rec.sent:
        if cob in joints and mit.special_frame(data) is None:
            j = joints[cob]
            c = mit.unpack_command(data, j.limits)
            assert math.isfinite(c.t_nm)
            assert abs(c.t_nm * j.gear_ratio) <= j.torque_limit_nm + 1e-9
            if c.kp == 0.0 and c.kd == 0.0:  # a torque command
                n += 1
            else:  # braked: the hold, no feed-forward (the NaN write was one)
                kp, kd = hold[cob]
                assert c.kp == pytest.approx(kp, abs=mit.quantum(j.limits, "kp"))
                assert c.kd == pytest.approx(kd, abs=mit.quantum(j.limits, "kd"))
                assert abs(c.t_nm) <= mit.quantum(j.limits, "t_nm")
                held += 1
    assert n > 100 and held >= 2 * len(joints)  # the first cycle, the NaN write


# ================================================================================ stops
def test_feedback_timeout_when_the_emulator_stops(robot):
    cfg = virtual("rehab3d", "timeout-stop")
    with emulate(robot, cfg) as emu, \
            LockstepDriver(CanBackend(robot, cfg, lockstep=True)) as d:
        run_field(d, spring_field(robot), 0.1)
        stop_emulator(emu)
        ticks = tick_until_stopped(d)
        assert ticks <= 3
        assert_stopped(d, d.backend, Status.PROTECTIVE_STOP, "feedback lost from node 1 (theta1)")
        assert "not there" in str(d.backend.last_error)


@pytest.mark.parametrize("lockstep", [True, False])
def test_feedback_timeout_of_one_silenced_drive(robot, lockstep):
    """Drive 2 stops sending TPDO1 (another node invalidates it by SDO; the drive still
    steps its joint). Lockstep: stopped at the first tick without its feedback; hardware
    timing (`lockstep=False`; a 20 ms wait stands for "the frames are there at read time",
    and a 0.25 s heartbeat timeout keeps those waits from tripping the drives' watchdog):
    at the feedback_timeout_periods = 3rd tick without it."""
    cfg = virtual("rehab3d", f"timeout-one-{lockstep}")
    rec = Recorder()
    hw = {} if lockstep else {"read_timeout_s": 0.02, "heartbeat_timeout_s": 0.25}
    with emulate(robot, cfg), \
            LockstepDriver(CanBackend(robot, cfg, lockstep=lockstep, bus_factory=rec,
                                      **hw)) as d:
        run_field(d, spring_field(robot), 0.1)
        assert d.read().status == "ok"
        silence_tpdo1(cfg, 2)
        # the next tick still reads the answer to the SYNC sent before the silence; the
        # ticks after it are the ones without drive 2's feedback
        ticks = tick_until_stopped(d) - 1
        assert ticks == (1 if lockstep else 3)
        assert_stopped(d, d.backend, Status.PROTECTIVE_STOP, "feedback lost from node 2 (theta2)")
        if not lockstep:
            assert "3 servo periods old" in str(d.backend.last_error)
            assert d.backend.last_error.detail == 3
        assert_no_restart(d, d.backend, rec)


def test_emcy_is_a_fault_with_its_code(robot):
    cfg = virtual("rehab3d", "emcy")
    rec = Recorder()
    with emulate(robot, cfg) as emu, \
            LockstepDriver(CanBackend(robot, cfg, lockstep=True, bus_factory=rec)) as d:
        run_field(d, spring_field(robot), 0.1)
        emu.inject_emcy(3, 0x2310)
        ticks = tick_until_stopped(d)
        assert ticks <= 2
        assert_stopped(d, d.backend, Status.FAULT, "EMCY 0x2310")
        err = d.backend.last_error
        assert err.code == 0x2310 and err.detail == 0x2310 and err.node_id == 3
        assert_no_restart(d, d.backend, rec)


def test_malformed_and_unknown_frames_are_counted_and_ignored(robot):
    cfg = virtual("rehab3d", "malformed")
    with emulate(robot, cfg), \
            LockstepDriver(CanBackend(robot, cfg, lockstep=True)) as d:
        run_field(d, spring_field(robot), 0.05)
        be = d.backend
        before = dict(be.stats)
        other = rogue(cfg)
        try:
            for cob, data in ((0x181, b"\x27\x02\x00"),          # TPDO1 of node 1, 3 bytes
                              (0x282, b"\x01\x02"),              # TPDO2 of node 2, 2 bytes
                              (0x083, b"\x10\x23"),              # EMCY of node 3, 2 bytes
                              (0x701, b"\x05\x05"),              # heartbeat, 2 bytes
                              (0x555, bytes(8)),                 # nobody's
                              (0x7F0, b"\x01"),                  # nobody's
                              (0x281, struct.pack("<i", 2**31 - 1))):  # absurd velocity
                other.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
            other.send(can.Message(arbitration_id=0x181, is_remote_frame=True, dlc=8,
                                   is_extended_id=False))
            other.send(can.Message(arbitration_id=0x18000181, data=bytes(8)))
            for _ in range(30):
                d.keepalive()
                s = d.step(1)
        finally:
            other.shutdown()
        assert s.status == "ok", s.events
        grew = {k: be.stats[k] - before.get(k, 0) for k in ("bad_length", "unknown_id",
                                                            "out_of_range")}
        assert grew == {"bad_length": 4, "unknown_id": 4, "out_of_range": 1}


def test_malformed_ak_replies_are_counted_and_ignored(robot):
    cfg = virtual("rehab3d_ak", "malformed-ak")
    with emulate(robot, cfg), LockstepDriver(CanBackend(robot, cfg, lockstep=True)) as d:
        run_field(d, spring_field(robot), 0.05)
        be = d.backend
        other = rogue(cfg)
        try:
            lim = mit.AK_MODELS["AK80-9"]
            for data in (b"\x01\x02\x03", mit.pack_reply(9, 0.0, 0.0, 0.0, lim),
                         mit.pack_reply(2, 99.0, 0.0, 0.0, lim)):  # 99 rad: at the limit
                other.send(can.Message(arbitration_id=0x000, data=data, is_extended_id=False))
            for _ in range(20):
                d.keepalive()
                s = d.step(1)
        finally:
            other.shutdown()
        assert s.status == "ok", s.events
        assert (be.stats["bad_length"], be.stats["unknown_id"], be.stats["out_of_range"]) == \
            (1, 1, 1)


def test_bus_error_on_send_is_a_stop_without_restart(robot):
    cfg = virtual("rehab3d", "bus-error")
    rec = Recorder()
    with emulate(robot, cfg), \
            LockstepDriver(CanBackend(robot, cfg, lockstep=True, bus_factory=rec)) as d:
        run_field(d, spring_field(robot), 0.1)
        rec.buses[0].failing = True
        ticks = tick_until_stopped(d)
        assert ticks <= 2
        assert_stopped(d, d.backend, Status.PROTECTIVE_STOP, "bus error / bus-off")
        assert "CanOperationError" in str(d.backend.last_error)
        assert_no_restart(d, d.backend)  # and _write no longer raises (the loop runs on)
        rec.buses[0].failing = False     # the bus recovers: still no motion
        assert_no_restart(d, d.backend, rec)


def test_error_frame_is_a_stop(robot):
    cfg = virtual("rehab3d", "error-frame")
    with emulate(robot, cfg), LockstepDriver(CanBackend(robot, cfg, lockstep=True)) as d:
        run_field(d, spring_field(robot), 0.05)
        other = rogue(cfg)
        try:
            other.send(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)))
            ticks = tick_until_stopped(d)
        finally:
            other.shutdown()
        assert ticks <= 2
        assert_stopped(d, d.backend, Status.PROTECTIVE_STOP, "error frame received")


def test_power_cut_is_a_stop_without_restart(robot):
    cfg = virtual("rehab3d", "power")
    rec = Recorder()
    with emulate(robot, cfg) as emu, \
            LockstepDriver(CanBackend(robot, cfg, lockstep=True, bus_factory=rec)) as d:
        run_field(d, spring_field(robot), 0.1)
        emu.power_cut()
        ticks = tick_until_stopped(d)
        assert ticks <= 2
        assert_stopped(d, d.backend, Status.PROTECTIVE_STOP,
                       "motor power cut (hard-wired emergency stop?)")
        emu.power_restore()
        assert_no_restart(d, d.backend, rec)
        assert all(drv.state != OPERATION_ENABLED for drv in emu.drives.values())
        # closing and opening again is what restarts
        d.close()
        d.open()
        d.reset()  # the servo's own latch: the operator's reset, then a new field
        d.set_field(GravityCompensation())
        d.keepalive()
        s = d.step(5)
        assert s.status == "ok" and not s.holding
        assert all(drv.state == OPERATION_ENABLED for drv in emu.drives.values())


def test_ak_power_cut_is_a_stop_without_restart(robot):
    cfg = virtual("rehab3d_ak", "power-ak")
    with emulate(robot, cfg) as emu, \
            LockstepDriver(CanBackend(robot, cfg, lockstep=True)) as d:
        run_field(d, spring_field(robot), 0.1)
        emu.power_cut()
        ticks = tick_until_stopped(d)
        assert ticks <= 3
        assert_stopped(d, d.backend, Status.PROTECTIVE_STOP, "motor power cut")
        emu.power_restore()
        assert_no_restart(d, d.backend)


def test_master_silence_disables_the_drives_by_their_heartbeat_watchdog(robot):
    """The drives' heartbeat consumer at 0.2 s (hardware default 50 ms, lockstep 1 s: a
    value between, so a loaded test machine does not trip it while the master runs)."""
    cfg = virtual("rehab3d", "silence")
    with emulate(robot, cfg) as emu, \
            LockstepDriver(CanBackend(robot, cfg, lockstep=True,
                                      heartbeat_timeout_s=0.2)) as d:
        assert emu.drives[1].values[(0x1016, 1)] == (127 << 16) | 200
        run_field(d, spring_field(robot), 0.1)
        assert all(drv.state == OPERATION_ENABLED for drv in emu.drives.values())
        sent = emu.stats.emcy_sent
        time.sleep(0.6)  # the master stops writing: no SYNC, no heartbeat
        for drv in emu.drives.values():
            assert drv.state == FAULT and drv.values[(0x603F, 0)] == EMCY_HEARTBEAT
        assert emu.stats.emcy_sent - sent == 3
        tick_until_stopped(d)
        assert_stopped(d, d.backend, Status.FAULT, "EMCY 0x8130")


def test_master_silence_makes_ak_motors_limp(robot):
    cfg = virtual("rehab3d_ak", "silence-ak")
    with emulate(robot, cfg) as emu, \
            LockstepDriver(CanBackend(robot, cfg, lockstep=True)) as d:
        run_field(d, spring_field(robot), 0.1)
        assert not any(m.limp for m in emu.drives.values())
        time.sleep(0.3)  # the emulated firmware's CAN timeout is 0.1 s
        assert all(m.limp and m.kp == m.kd == m.t_ff == 0.0 for m in emu.drives.values())


def test_close_is_idempotent_and_safe_after_a_fault(robot):
    cfg = virtual("rehab3d", "close")
    with emulate(robot, cfg) as emu:
        be = CanBackend(robot, cfg, lockstep=True).open()
        stop_emulator(emu)
        with pytest.raises(CanBackendError, match="feedback lost"):
            for _ in range(3):  # the bring-up's last cycle may already have been answered
                be.read()
                be.write(np.zeros(3), True)
        be.close()
        be.close()
        assert not be.is_open


# ============================================================================ sensors
class FakeSensors:
    """CANopen force (node 10, 3 × INT16) and grip (node 11, 1 × INT16) sensors answering
    every SYNC with their TPDO1, on their own bus."""

    def __init__(self, channel: str, force_counts=(150, -200, 2500), grip_counts=(4000,)):
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.force, self.grip = force_counts, grip_counts
        self.started: set[int] = set()
        self.notifier = can.Notifier(self.bus, [self.on_message], timeout=0.02)

    def on_message(self, msg: can.Message) -> None:
        if msg.arbitration_id == 0x000 and msg.data[0] == 0x01:
            self.started.add(msg.data[1])
        elif msg.arbitration_id == 0x080 and self.started >= {10, 11}:
            self.bus.send(can.Message(arbitration_id=0x18A, is_extended_id=False,
                                      data=struct.pack("<3h", *self.force)))
            self.bus.send(can.Message(arbitration_id=0x18B, is_extended_id=False,
                                      data=struct.pack("<h", *self.grip)))

    def close(self) -> None:
        self.notifier.stop(1.0)
        self.bus.shutdown()


def test_force_and_grip_sensors_on_their_own_bus(robot):
    cfg = virtual("rehab3d", "sensors", sensors=True)
    sensors = FakeSensors(cfg.bus("can1").channel)
    try:
        with emulate(robot, cfg), CanBackend(robot, cfg, lockstep=True) as be:
            s = be.read()
            assert s.force_n == pytest.approx([1.5, -2.0, 25.0])
            assert s.grip_force_n == pytest.approx(40.0) and s.grip == pytest.approx(0.2)
            sensors.force = (0, 0, 0)
            # the sensor goes silent: its feedback is lost like a drive's
            sensors.started.clear()
            be.write(np.zeros(3), True)
            with pytest.raises(CanBackendError, match="force sensor node 10"):
                be.read()
    finally:
        sensors.close()


# ============================================================================ timing
def test_per_tick_cost_with_three_drives(robot):
    """_write + _read with 3 CiA 402 drives in lockstep. Measured on this 2-core VM, quiet:
    wall p50 177–185 µs, p99 ~310 µs (the emulator thread's work is ~115 µs of it); the
    master thread's CPU p50 ~69 µs (write ~40 µs), most of it python-can's virtual bus
    deep-copying each frame (~9 µs a frame). With other jobs on the machine: wall p50
    ~360 µs, master CPU ~140 µs."""
    cfg = virtual("rehab3d", "timing")
    with emulate(robot, cfg), CanBackend(robot, cfg, lockstep=True) as be:
        be.read()
        wall, cpu = [], []
        tau = np.array([0.5, 20.0, 3.0])
        for _ in range(1000):
            t0, c0 = time.perf_counter(), time.thread_time()
            be.write(tau, False)
            be.read()
            wall.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
        w50, c50 = np.median(wall) * 1e6, np.median(cpu) * 1e6
        print(f"per tick: wall p50 {w50:.0f} µs, p99 {np.percentile(wall, 99) * 1e6:.0f} µs; "
              f"master CPU p50 {c50:.0f} µs")
        assert w50 < 2000  # inside a 1 ms period with room on a quiet machine; loose for CI


def test_a_bus_that_cannot_be_opened_is_named(robot):
    cfg = virtual("rehab3d", "no-bus")

    def factory(bus_cfg):
        raise can.CanInterfaceNotImplementedError("no such interface (test)")

    be = CanBackend(robot, cfg, lockstep=True, bus_factory=factory)
    with pytest.raises(CanBackendError, match="CAN bus 'can0': cannot open virtual channel"):
        be.open()
    assert not be.is_open


@pytest.mark.parametrize("dp, vel", [(0.0, 0.0), (0.001, 0.0), (0.0, -0.3), (0.2, 0.0),
                                     (-0.2, 1.5), (0.05, -4.0)])
def test_the_ak_hold_asks_at_most_the_joints_torque_limit(robot, dp, vel):
    """The braked AK command: a PD hold of `hold_p`; at the replied state its torque is
    kp·(hold_p − p) − kd·v, or exactly ±t_max (the joint's limit at the motor) where that
    would be more — with the law's stiffness and damping kept."""
    cfg = virtual("rehab3d_ak", "hold")
    be = CanBackend(robot, cfg, lockstep=True)
    for m in be._motors:
        lim = m.limits
        assert 0 < m.hold_kp <= lim.kp_max and 0 < m.hold_kd <= lim.kd_max
        m.p, m.vel, m.hold_p = 0.4, vel, 0.4 + dp
        c = mit.unpack_command(m.command_hold(), lim)
        assert m.hold_p == 0.4 + dp  # the latched position is kept
        asked = m.hold_kp * dp - m.hold_kd * vel
        law = c.kp * (c.p_rad - m.p) + c.kd * (c.v_rad_s - m.vel) + c.t_nm
        tol = (c.kp * mit.quantum(lim, "p_rad") + c.kd * mit.quantum(lim, "v_rad_s")
               + mit.quantum(lim, "t_nm"))
        want = asked if abs(asked) <= m.t_max else math.copysign(m.t_max, asked)
        assert law == pytest.approx(want, abs=tol)
        assert abs(law) <= m.t_max + tol
        m.hold_p = None
        c = mit.unpack_command(m.command_hold(), lim)  # engaging: holds where it is
        assert m.hold_p == m.p and abs(c.p_rad - m.p) <= mit.quantum(lim, "p_rad")
