"""Random CAN frames against both ends of the CAN path, on both protocols (CiA 402 and
T-Motor AK MIT mode): the master's receive path (`device.can.master.CanBackend`: its
`_read` → `_collect` → `_dispatch` → frame handlers, over python-can's `virtual` bus) and
the drive emulator's (`device.can.emulator.Emulator._dispatch` → its nodes' handlers).

Frames: arbitration ids in and around the used COB-IDs (NMT, SYNC, EMCY, TPDO1-4,
RPDO1-4, SDO, heartbeat, the sensors', the AK motor ids and their reply id 0) and
anywhere in 0..0x7FF, 29-bit ids, DLC 0-8 with random data (and the right length for
the id half of the time, so the decoders run), remote frames, error frames, CAN FD
frames. Properties:

- no exception but the master's own stop (`CanBackendError`, from `_read`) ever leaves
  a receive path, and no handler falls back on the master's catch-all
  (`stats["bad_frame"]` stays 0: every bad frame is counted under its own reason);
- a malformed frame (wrong length, unknown or 29-bit id, remote, an out-of-range value)
  is counted and ignored: the master does not stop, reads exactly what the well-formed
  feedback says, and its counters account for every such frame;
- every command the master puts on the bus is finite and within the joint's limit, and
  after a stop it is zero torque with the brake (CiA 402) or the hold (AK);
- the emulator's thread never dies, counts its bad frames by reason, and the plant only
  ever gets finite torques.

Hypothesis examples are deterministic (`derandomize=True`); the bursts send 10 000+
seeded random frames per protocol through each end in one run.
"""

from __future__ import annotations

import math
import random
import struct
import time
import uuid
from functools import cache
from typing import Any
from unittest import mock

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from device.can import emulator as emulator_module
from device.can import master as master_module
from device.can import mit
from device.can.cia402 import CW_ENABLE, CW_SWITCH_ON, NMT_START
from device.can.emulated import emulated_config, emulator_motor_configs, emulator_sensors
from device.can.emulator import Cia402Drive, Emulator, SensorNode, _open_buses, run_emulator
from device.can.master import CanBackend, CanBackendError, default_bus_factory
from device.robots import load_robot

pytestmark = pytest.mark.timeout(300)  # a hang guard; a failing example shrinks slowly

#: deterministic runs (the same examples every time), no example database in the tree
FUZZ = settings(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])
PROTOCOLS = ("cia402", "ak_mit")
#: frames per protocol and per end in the bursts
BURST = 10_000
ROBOT = "rehab3d"


@cache
def robot() -> Any:
    return load_robot(ROBOT)

_BASES = (0x000, 0x080, 0x100, 0x180, 0x200, 0x280, 0x300, 0x380, 0x400, 0x480, 0x500,
          0x580, 0x600, 0x680, 0x700, 0x780)


def _ids_near() -> list[int]:
    """Every COB-ID base (CiA 301) + node 0..12 (drives 1-3, sensors 10-11, neighbours)."""
    return sorted({(b + n) & 0x7FF for b in _BASES for n in range(13)})


IDS_NEAR = _ids_near()
#: the AK motors' ids (their special frames are sent now and then)
_AK_IDS = range(1, 4)
#: the payload each used id carries (so that half the frames reach the decoders)
_LENGTHS = {0x000: (2, 6), 0x080: (0, 1)}
for _n in range(1, 13):
    _LENGTHS.update({0x080 + _n: (8,), 0x180 + _n: (8, 6, 2), 0x280 + _n: (4,),
                     0x200 + _n: (4,), 0x600 + _n: (8,), 0x700 + _n: (1,), _n: (8,)})


#: the ids each protocol's nodes use (drives 1-3, sensors 10-11, master 127)
USED_IDS = {
    "cia402": sorted({0x000, 0x080, 0x77F} | {b + n for n in (1, 2, 3, 10, 11)
                                              for b in (0x080, 0x180, 0x280, 0x200, 0x580,
                                                        0x600, 0x700)}),
    "ak_mit": [0x000, 1, 2, 3, 0x080, 0x18A, 0x18B, 0x60A, 0x60B, 0x70A, 0x70B],
}


@st.composite
def frames(draw: st.DrawFn, used: list[int]) -> can.Message:
    """One random frame (see the module docstring); most of them on an id in `used`."""
    kind = draw(st.sampled_from(["std"] * 12 + ["ext", "remote", "error", "fd"]))
    in_use = st.sampled_from(used)
    cob = draw(st.one_of(in_use, in_use, in_use, st.sampled_from(IDS_NEAR),
                         st.integers(0, 0x7FF)))
    if kind == "ext":
        return can.Message(arbitration_id=draw(st.integers(0, 0x1FFFFFFF)),
                           data=draw(st.binary(max_size=8)), is_extended_id=True)
    if kind == "remote":
        return can.Message(arbitration_id=cob, is_remote_frame=True,
                           dlc=draw(st.integers(0, 8)), is_extended_id=False)
    if kind == "error":
        return can.Message(arbitration_id=draw(st.sampled_from([0x040, 0x004, 0x020])),
                           is_error_frame=True, data=draw(st.binary(max_size=8)),
                           is_extended_id=False)
    if kind == "fd":
        return can.Message(arbitration_id=cob, is_fd=True, is_extended_id=False,
                           data=draw(st.binary(min_size=9, max_size=64)))
    size = draw(st.sampled_from(_LENGTHS.get(cob, (8,))) | st.integers(0, 8))
    data = draw(st.binary(min_size=size, max_size=size))
    if cob in _AK_IDS and size == 8 and draw(st.integers(0, 5)) == 0:
        data = draw(st.sampled_from([mit.ENTER_MOTOR_MODE, mit.EXIT_MOTOR_MODE, mit.SET_ZERO]))
    return can.Message(arbitration_id=cob, data=data, is_extended_id=False)


def random_frame(rng: random.Random, used: list[int]) -> can.Message:
    """One frame of the same vocabulary from a seeded `random.Random` (the bursts)."""
    r, u = rng.random(), rng.random()
    cob = rng.choice(used) if u < 0.4 else rng.choice(IDS_NEAR) if u < 0.85 \
        else rng.randrange(0x800)
    if r < 0.03:
        return can.Message(arbitration_id=rng.randrange(1 << 29), is_extended_id=True,
                           data=rng.randbytes(rng.randrange(9)))
    if r < 0.06:
        return can.Message(arbitration_id=cob, is_remote_frame=True, dlc=rng.randrange(9),
                           is_extended_id=False)
    if r < 0.08:
        return can.Message(arbitration_id=cob, is_fd=True, is_extended_id=False,
                           data=rng.randbytes(rng.choice([12, 16, 24, 32, 48, 64])))
    size = rng.choice(_LENGTHS.get(cob, (8,))) if rng.random() < 0.5 else rng.randrange(9)
    data = rng.randbytes(size)
    if cob in _AK_IDS and size == 8 and rng.random() < 0.1:
        data = rng.choice([mit.ENTER_MOTOR_MODE, mit.EXIT_MOTOR_MODE, mit.SET_ZERO])
    return can.Message(arbitration_id=cob, data=data, is_extended_id=False)


class FakeClock:
    """Stands in for the `time` module of the master or the emulator in the single-
    threaded rigs: 10 µs pass per reading, so the examples do not depend on how the
    machine schedules the test (heartbeat and CAN timeouts, step timeouts)."""

    def __init__(self) -> None:
        self.now = 1000.0

    def _tick(self) -> float:
        self.now += 1e-5
        return self.now

    monotonic = perf_counter = time = _tick

    def sleep(self, seconds: float) -> None:
        self.now += seconds


# ============================================================================ master
class MasterRig:
    """A `CanBackend` on virtual buses (hardware timing), its frame handlers built as
    `_open` builds them, and the drive side played by the test from one virtual bus per
    channel: each cycle the master writes (RPDOs / AK commands, SYNC), the test answers
    with well-formed feedback for every node, plus whatever junk it is given, and the
    master reads."""

    def __init__(self, protocol: str) -> None:
        self.protocol = protocol
        self.cfg = emulated_config(ROBOT, protocol, f"fuzz-{uuid.uuid4().hex[:8]}")
        self.be = CanBackend(robot(), self.cfg)
        self._clock = mock.patch.object(master_module, "time", FakeClock())
        self._clock.start()
        self.side: dict[str, can.BusABC] = {}
        for b in self.be.buses:
            b.bus = default_bus_factory(b.cfg)
            b.hb_msg = can.Message(arbitration_id=0x700 + self.be.master_node_id,
                                   data=b"\x05", is_extended_id=False)
            self.be._build_handlers(b)
            self.side[b.name] = can.Bus(interface="virtual", channel=b.cfg.channel,
                                        receive_own_messages=False)
        self.sent = 0          # frames the drive side sent (feedback and junk)
        self.stopped: CanBackendError | None = None
        self.cycle = 0

    def close(self) -> None:
        self._clock.stop()
        for b in self.be.buses:
            if b.bus is not None:
                b.bus.shutdown()
                b.bus = None
        for bus in self.side.values():
            bus.shutdown()

    # the drive side -------------------------------------------------------------------
    def expected_counts(self, i: int) -> int:
        return 1000 * (i + 1)

    def _feedback(self, b: Any, commands: dict[int, bytes]) -> list[can.Message]:
        out = []
        for d in b.drives:
            cw = struct.unpack_from("<H", commands[d.rpdo.arbitration_id])[0]
            sw = 0x1237 if cw == CW_ENABLE else 0x0233  # OPERATION ENABLED / SWITCHED ON
            out.append(can.Message(arbitration_id=d.tpdo1_cob, is_extended_id=False,
                                   data=struct.pack("<Hih", sw, self.expected_counts(
                                       d.joint.index), 0)))
            out.append(can.Message(arbitration_id=d.tpdo2_cob, is_extended_id=False,
                                   data=struct.pack("<i", 0)))
        for s in b.sensors:
            out.append(can.Message(arbitration_id=s.cfg.cob_id, is_extended_id=False,
                                   data=struct.pack(f"<{s.cfg.axes}h", *[7] * s.cfg.axes)))
        for m in b.motors:
            out.append(can.Message(arbitration_id=mit.REPLY_CAN_ID, is_extended_id=False,
                                   data=mit.pack_reply(m.joint.node_id, 0.5, 0.0, 0.0,
                                                       m.limits)))
        return out

    def check_commands(self, b: Any, commands: dict[int, bytes], braked: bool) -> None:
        """What the master put on the bus this cycle: finite, within every limit, and the
        brake (zero torque, or the AK hold) when `braked`."""
        for d in b.drives:
            cw, pm = struct.unpack("<Hh", commands[d.rpdo.arbitration_id])
            assert cw in (CW_SWITCH_ON, CW_ENABLE) and abs(pm) <= d.pm_max
            if braked:
                assert (cw, pm) == (CW_SWITCH_ON, 0)
        for m in b.motors:
            cmd = mit.unpack_command(commands[m.joint.node_id], m.limits)
            assert all(math.isfinite(x) for x in cmd)
            assert abs(cmd.t_nm) <= m.t_max + 2 * m.t_half_q
            if braked:  # the hold: no feed-forward beyond half a code, the hold's gains
                assert abs(cmd.t_nm) <= 2 * m.t_half_q
                assert cmd.kp == pytest.approx(m.hold_kp, abs=mit.quantum(m.limits, "kp"))

    def step(self, tau: list[float], junk: list[tuple[int, can.Message]]) -> Any:
        """One servo cycle: write `tau` (brake released), answer it with feedback and
        `junk` (half before, half after), read. A junk item (k, frame) goes to bus k
        (modulo the number of buses). Returns the Sensors, or None when the master
        stopped (its `CanBackendError`)."""
        self.cycle += 1
        self.be._write(np.array(tau), False)
        braked = self.be._fault is not None or not np.all(np.isfinite(tau))
        buses = self.be.buses
        for i, b in enumerate(buses):
            side = self.side[b.name]
            commands = {}
            while (msg := side.recv(0.0)) is not None:
                commands[msg.arbitration_id] = bytes(msg.data)
            self.check_commands(b, commands, braked)
            mine = [msg for k, msg in junk if k % len(buses) == i]
            half = len(mine) // 2
            for msg in [*mine[:half], *self._feedback(b, commands), *mine[half:]]:
                side.send(msg)
                self.sent += 1
        try:
            return self.be._read()
        except CanBackendError as e:
            self.stopped = e
            return None


def _junk_for(rig: MasterRig, draw: st.DrawFn) -> tuple[int, can.Message]:
    """A frame the master must count and ignore: a remote or 29-bit frame, an id nobody
    uses, a used id with the wrong length, an AK reply from an unknown motor or at its
    position code's limit, a drive velocity far beyond the joint's limit; with the name
    of the bus it goes to."""
    k = draw(st.integers(0, len(rig.be.buses) - 1))
    return k, _junk_frame(rig.be.buses[k], draw)


def _junk_frame(b: Any, draw: st.DrawFn) -> can.Message:
    used = sorted(b.handlers)
    kind = draw(st.sampled_from(["remote", "ext", "unknown", "length", "length", "value"]))
    if kind == "remote":
        return can.Message(arbitration_id=draw(st.sampled_from(used)), is_remote_frame=True,
                           dlc=draw(st.integers(0, 8)), is_extended_id=False)
    if kind == "ext":
        return can.Message(arbitration_id=draw(st.integers(0, 0x1FFFFFFF)),
                           is_extended_id=True, data=draw(st.binary(max_size=8)))
    if kind == "unknown":
        cob = draw(st.sampled_from(IDS_NEAR) | st.integers(0, 0x7FF))
        if cob in b.handlers:
            cob = 0x7FF if 0x7FF not in b.handlers else 0x7FE
        return can.Message(arbitration_id=cob, data=draw(st.binary(max_size=8)),
                           is_extended_id=False)
    lengths = {d.tpdo1_cob: 8 for d in b.drives} | {d.tpdo2_cob: 4 for d in b.drives} \
        | {s.cfg.cob_id: 2 * s.cfg.axes for s in b.sensors} | {mit.REPLY_CAN_ID: 6}
    cob = draw(st.sampled_from(used))
    right = lengths.get(cob, 8 if (cob & 0x780) == 0x080 else 1)
    if kind == "value" and b.motors:
        m = draw(st.sampled_from(b.motors))
        motor_id = draw(st.sampled_from([0, 4, 99, 127, 255]))
        data = bytearray(mit.pack_reply(m.joint.node_id, 0.0, 0.0, 0.0, m.limits))
        if draw(st.booleans()):
            data[0] = motor_id
        else:
            data[1:3] = draw(st.sampled_from([b"\x00\x00", b"\xff\xff"]))
        return can.Message(arbitration_id=mit.REPLY_CAN_ID, data=bytes(data),
                           is_extended_id=False)
    if kind == "value" and b.drives:
        d = draw(st.sampled_from(b.drives))
        limit = int(d.v_max / abs(d.rad_per_count)) + 1
        counts = draw(st.integers(limit, 2**31 - 1)) * draw(st.sampled_from([1, -1]))
        return can.Message(arbitration_id=d.tpdo2_cob, data=struct.pack("<i", counts),
                           is_extended_id=False)
    size = draw(st.integers(0, 8).filter(lambda n: n != right))
    return can.Message(arbitration_id=cob, data=draw(st.binary(min_size=size, max_size=size)),
                       is_extended_id=False)


_COUNTED = ("bad_length", "unknown_id", "out_of_range")


@pytest.mark.parametrize("protocol", PROTOCOLS)
@settings(FUZZ, max_examples=25)
@given(data=st.data())
def test_malformed_frames_are_counted_and_ignored_by_the_master(protocol: str,
                                                               data: st.DataObject) -> None:
    rig = MasterRig(protocol)
    try:
        _malformed_cycles(rig, data)
    finally:
        rig.close()


def _malformed_cycles(rig: MasterRig, data: st.DataObject) -> None:
    before = {k: rig.be.stats[k] for k in _COUNTED}
    n_junk = 0
    for _ in range(data.draw(st.integers(1, 3))):
        junk = [_junk_for(rig, data.draw) for _ in range(data.draw(st.integers(0, 12)))]
        n_junk += len(junk)
        tau = data.draw(st.lists(st.floats(-50, 50), min_size=3, max_size=3))
        sensors = rig.step(tau, junk)
        assert rig.stopped is None, rig.stopped
        # exactly what the well-formed feedback says
        for d in rig.be._drives:
            assert sensors.q[d.joint.index] == pytest.approx(
                d.joint.zero_offset_rad + rig.expected_counts(d.joint.index) * d.rad_per_count,
                abs=1e-12)
            assert sensors.v[d.joint.index] == 0.0
        for m in rig.be._motors:
            j = m.joint
            r = mit.unpack_reply(mit.pack_reply(j.node_id, 0.5, 0.0, 0.0, m.limits), m.limits)
            assert sensors.q[j.index] == j.zero_offset_rad + j.direction * r.p_rad / j.gear_ratio
            assert sensors.v[j.index] == j.direction * r.v_rad_s / j.gear_ratio
    counted = sum(rig.be.stats[k] - before[k] for k in _COUNTED)
    assert counted == n_junk
    assert rig.be.stats["bad_frame"] == 0 and rig.be.stats["frames_in"] == rig.sent


_TAU = st.lists(st.floats(allow_nan=True, allow_infinity=True) | st.floats(-80, 80),
                min_size=3, max_size=3)


@pytest.mark.parametrize("protocol", PROTOCOLS)
@settings(FUZZ, max_examples=25)
@given(data=st.data())
def test_random_frames_never_raise_out_of_the_master_nor_unbrake_it(protocol: str,
                                                                    data: st.DataObject) -> None:
    cycles = data.draw(st.lists(st.tuples(_TAU, st.lists(st.tuples(
        st.sampled_from([0, 0, 0, 1]), frames(USED_IDS[protocol])), max_size=30)),
        min_size=1, max_size=4))
    rig = MasterRig(protocol)
    try:
        for tau, junk in cycles:
            sensors = rig.step(tau, junk)  # check_commands: finite, limited, braked if stopped
            if sensors is not None:
                assert np.all(np.isfinite(sensors.q)) and np.all(np.isfinite(sensors.v))
                assert np.all(np.isfinite(sensors.force_n)) and 0.0 <= sensors.grip <= 1.0
            else:
                assert isinstance(rig.stopped, CanBackendError)
        rig.step([0.0, 0.0, 0.0], [])  # after any stop: braked (checked in step)
        assert rig.be.stats["bad_frame"] == 0 and rig.be.stats["frames_in"] == rig.sent
    finally:
        rig.close()


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_a_huge_finite_torque_is_clamped_to_the_limit_not_an_overflow(protocol: str) -> None:
    """Found by fuzzing: `_write` of a finite 1.7e308 N·m raised OverflowError (its per
    mille overflowed to inf before the clamp, and `round(inf)` fails) out of the master."""
    rig = MasterRig(protocol)
    try:
        assert rig.step([1.7e308, -1.7e308, 0.0], []) is not None  # checked in step
        b = rig.be.buses[0]
        cmds = {}
        while (msg := rig.side[b.name].recv(0.0)) is not None:
            cmds[msg.arbitration_id] = bytes(msg.data)
        rig.be._write(np.array([1.7e308, -1.7e308, 0.0]), False)
        while (msg := rig.side[b.name].recv(0.0)) is not None:
            cmds[msg.arbitration_id] = bytes(msg.data)
        for d in b.drives[:2]:
            cw, pm = struct.unpack("<Hh", cmds[d.rpdo.arbitration_id])
            assert (cw, pm) == (CW_ENABLE, d.pm_max if d.joint.index == 0 else -d.pm_max)
        for m in b.motors[:2]:
            t = mit.unpack_command(cmds[m.joint.node_id], m.limits).t_nm
            assert abs(abs(t) - m.t_max) <= 2 * m.t_half_q and (t > 0) == (m.joint.index == 0)
    finally:
        rig.close()


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_a_burst_of_random_frames_through_the_master(protocol: str) -> None:
    rig = MasterRig(protocol)
    rng = random.Random(f"master-{protocol}")
    try:
        n = 0
        while n < BURST:
            junk = [(rng.randrange(2), random_frame(rng, USED_IDS[protocol]))
                    for _ in range(50)]
            n += len(junk)
            tau = [rng.uniform(-80, 80) if rng.random() < 0.95 else math.nan for _ in range(3)]
            rig.step(tau, junk)
        assert n >= BURST and rig.be.stats["frames_in"] == rig.sent >= BURST
        assert rig.be.stats["bad_frame"] == 0
        assert rig.be.stats["unknown_id"] + rig.be.stats["bad_length"] > BURST // 3
    finally:
        rig.close()


# ========================================================================== emulator
class EmulatorRig:
    """An `Emulator` whose nodes are started as its thread starts them, fed frames by the
    test through `_dispatch` (the handler its receive loop calls) in the test's thread;
    the plant's torques are recorded. `alive` drives: NMT start, then CiA 402 drives
    enabled by RPDO + SYNC, AK motors in motor mode."""

    def __init__(self, protocol: str) -> None:
        self.cfg = emulated_config(ROBOT, protocol, f"fuzz-emu-{uuid.uuid4().hex[:8]}")
        self.clock = FakeClock()
        self._clock = mock.patch.object(emulator_module, "time", self.clock)
        self._clock.start()
        joints = self.cfg.joints
        self.emu = Emulator(robot(), protocol,
                            [self.cfg.bus(j.bus).channel for j in joints],
                            [j.node_id for j in joints], config=emulator_motor_configs(self.cfg),
                            sensors=emulator_sensors(self.cfg))
        emu = self.emu
        for port, bus in zip(emu._ports, _open_buses(emu.channels), strict=True):
            port.bus = bus
        emu.backend.open()
        emu.reroute()
        now = self.clock.monotonic()
        for node in (*emu._drives, *emu._sensor_nodes):
            if isinstance(node, Cia402Drive):
                node.boot(now)
            elif isinstance(node, SensorNode):
                node.boot()
        self.taus: list[list[float]] = []
        write = emu.backend.write_joints

        def recording(tau, brake):
            self.taus.append([float(x) for x in tau])
            return write(tau, brake)

        emu.backend.write_joints = recording
        self.drive_channel = self.cfg.bus(joints[0].bus).channel
        self.protocol = protocol
        self.sent = 0

    def send(self, msg: can.Message, channel: str | None = None) -> None:
        msg.channel = channel or self.drive_channel
        msg.timestamp = self.clock.time()
        self.emu._dispatch(msg)
        self.sent += 1

    def enable(self) -> None:
        std = {"is_extended_id": False}
        if self.protocol == "ak_mit":
            for nid in self.emu.drives:
                self.send(can.Message(arbitration_id=nid, data=mit.ENTER_MOTOR_MODE, **std))
            return
        for ch in self.emu.channels:
            self.send(can.Message(arbitration_id=0, data=bytes((NMT_START, 0)), **std), ch)
        for nid in self.emu.drives:  # SDO download 0x6060 = 10 (CST)
            self.send(can.Message(arbitration_id=0x600 + nid,
                                  data=bytes((0x2F, 0x60, 0x60, 0x00, 10, 0, 0, 0)), **std))
        for cw in (0x06, 0x07, 0x0F):
            for nid in self.emu.drives:
                self.send(can.Message(arbitration_id=0x200 + nid,
                                      data=struct.pack("<Hh", cw, 100), **std))
            self.send(can.Message(arbitration_id=0x080, data=b"", **std))

    def close(self) -> None:
        self._clock.stop()
        for port in self.emu._ports:
            if port.bus is not None:
                port.bus.shutdown()
        self.emu.backend.close()

    def check(self) -> None:
        assert all(math.isfinite(x) for tau in self.taus for x in tau)
        assert np.all(np.isfinite(self.emu.backend.q)) and np.all(np.isfinite(self.emu.backend.v))
        st_ = self.emu.stats
        assert st_.frames_in == self.sent
        assert sum(st_.bad_by_reason.values()) == st_.bad_frames


@pytest.mark.parametrize("protocol", PROTOCOLS)
@settings(FUZZ, max_examples=40)
@given(data=st.data())
def test_random_frames_never_raise_out_of_the_emulator(protocol: str,
                                                       data: st.DataObject) -> None:
    batch = data.draw(st.lists(frames(USED_IDS[protocol]), min_size=1, max_size=120))
    rig = EmulatorRig(protocol)
    try:
        rig.enable()
        channels = rig.emu.channels
        for k, msg in enumerate(batch):  # every 7th on the sensors' channel
            rig.send(msg, channels[k % len(channels)] if k % 7 == 3 else None)
            if k % 40 == 39:  # the timers, 50 ms later (heartbeats, timeouts)
                rig.clock.sleep(0.05)
                rig.emu._poll(rig.clock.monotonic())
        rig.clock.sleep(0.6)  # past the step timeout: a waiting step happens
        rig.emu._poll(rig.clock.monotonic())
        rig.check()
    finally:
        rig.close()


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_a_burst_of_random_frames_through_the_emulators_thread(protocol: str) -> None:
    """The emulator's own receive loop, in its thread, over the virtual bus."""
    cfg = emulated_config(ROBOT, protocol, f"fuzz-thread-{uuid.uuid4().hex[:8]}")
    channel = cfg.bus(cfg.joints[0].bus).channel
    rng = random.Random(f"emulator-{protocol}")
    taus: list[float] = []
    with run_emulator(ROBOT, protocol, channel, [j.node_id for j in cfg.joints],
                      config=emulator_motor_configs(cfg)) as emu, \
            can.Bus(interface="virtual", channel=channel, receive_own_messages=False) as bus:
        write = emu.backend.write_joints

        def recording(tau, brake):
            taus.extend(float(x) for x in tau)
            return write(tau, brake)

        with emu.paused():
            emu.backend.write_joints = recording
        std = {"is_extended_id": False}
        if protocol == "cia402":
            bus.send(can.Message(arbitration_id=0, data=bytes((NMT_START, 0)), **std))
        else:
            for nid in emu.drives:
                bus.send(can.Message(arbitration_id=nid, data=mit.ENTER_MOTOR_MODE, **std))
        for k in range(BURST):
            bus.send(random_frame(rng, USED_IDS[protocol]))
            if k % 500 == 499:  # let it drain: the virtual queue is unbounded, memory is not
                deadline = time.monotonic() + 30.0
                while emu.stats.frames_in < k + 2 and time.monotonic() < deadline:
                    time.sleep(0.005)
        deadline = time.monotonic() + 60.0
        while emu.stats.frames_in < BURST + 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert emu.alive and emu.error is None
        assert emu.stats.frames_in >= BURST
        assert emu.stats.bad_frames == sum(emu.stats.bad_by_reason.values()) > BURST // 3
        assert all(math.isfinite(x) for x in taus)
