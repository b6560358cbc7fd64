"""The CAN bus master: `CanBackend`, the device backend for CAN-connected robots — real
hardware or the drive emulator (`device.can.emulator`) on python-can's `virtual` bus.

Like every backend it implements only the I/O hooks (`_open`, `_close`, `_read`,
`_write`); timing and safety stay in the servo loop (`device.servo`). One servo tick is
one bus cycle: `_read` collects the feedback the drives sent for the previous SYNC,
`_write` sends the commands, then the SYNC.

**What `canopen` (2.4) does and what is written here.** `canopen` is used for the
bring-up only: a `canopen.Network` on each python-can bus, one `canopen.BaseNode402` per
CiA 402 drive with its EDS (default `assets/can/emulated_cia402.eds`; a real drive takes
its vendor's EDS: `eds_path`), NMT commands, SDO access and the PDO mapping
(`PdoMap.save` does CiA 301's disable → map → enable sequence). canopen's own 402 state
machine is not used: with synchronous RPDOs setting `BaseNode402.controlword` does not
transmit anything, and its waits assume free-running SYNC. After the SDO phase the
canopen notifier is stopped and the servo thread reads the bus itself (`bus.recv` with
a deadline): one thread hop less per cycle, no listener thread to die silently, and the
cyclic frames are packed and unpacked with `struct` against the mapping written above
(canopen's `PdoVariable` decoding costs several µs per value). Written here: the master
heartbeat producer, the SYNC producer, the CiA 402 state machine over RPDO + SYNC, the
cyclic PDO exchange, unit conversion, velocity estimation, feedback ageing, EMCY /
heartbeat / error-frame supervision, and all of T-Motor AK MIT mode (no CANopen there).

**Bring-up (`_open`)**, per bus; every wait is bounded (`bringup_timeout_s`) and fails
with a `CanBackendError` naming the bus, node and joint, and the state it got stuck in:

1. CiA 402 drives: NMT pre-operational; SDO: 0x1000 must be a CiA 402 device, 0x6502
   bit 9 (CST), 0x6076 rated torque must match the config (±0.5 %: the per-mille scale
   depends on it), 0x608F encoder resolution (if the drive has it) must match
   `encoder_counts_per_rev`, 0x6060 = 10 and 0x6061 read back, 0x6072 =
   `max_torque_permille`; RPDO1 = 0x6040 controlword + 0x6071 target torque
   (synchronous, type 1), TPDO1 = 0x6041 statusword + 0x6064 position + 0x6077 torque
   (type 1), TPDO2 = 0x606C velocity (type 10: every 10th SYNC), every other PDO
   disabled; 0x1006 = the servo period [µs]; 0x1016:1 = (master id << 16) | consumer
   time, 0x1017 = drive heartbeat, 0x6007 = 1 (fault on abort connection); NMT start.
   Sensors (force, grip): NMT start only (their one TPDO is theirs to configure). Buses
   carrying drives come first in every cycle, sensor-only buses last.
2. CiA 402 state machine through RPDO1 + SYNC, reading the statusword in TPDO1: a
   FAULT gets one fault reset (controlword 0x00 then 0x80; an operator opening the
   device is the deliberate act a fault reset needs), then 0x06 → 0x07 until SWITCHED
   ON (braked, see brake below); its last cycle's feedback is what the first `_read`
   collects. OPERATION ENABLED comes with the first unbraked `_write` (0x0F and that
   cycle's torque in one RPDO): never a released brake with zero torque.
3. AK motors: ENTER_MOTOR_MODE to each, wait for its reply, then one zero command.

**Master heartbeat and SYNC.** canopen has no master heartbeat producer: `_write` sends
the master's heartbeat (COB-ID 0x700 + `master_node_id`, state 0x05) every
`heartbeat_period_s` worth of ticks (default 10 ms = 10 ticks at 1 kHz), after the SYNC
— tick-counted, so a lockstep run sends the same frames every time; a heartbeat is also
sent when that much wall time has passed since the last one (a lockstep run slower
than real time). Each drive's consumer (0x1016) fails after `heartbeat_timeout_s`
(default 50 ms = 5 heartbeat periods on hardware): the drive then faults itself (0x6007
= 1) and brakes. 50 ms rides out four late or lost heartbeats and is five times the
servo loop's own 10 ms overrun stop, so on hardware the servo catches its own lateness
first and the drive's watchdog is the backstop for a master that died (which would
otherwise leave a CST drive applying the last target torque, as no SYNC comes to change
it). In lockstep the default is 1 s (see the wait bound below). The master's
heartbeat period is `device.can.budget.MASTER_HEARTBEAT_PERIOD_S`, which the bus budget
counts (100 frames/s, 0.65 % of a 1 Mbit/s bus). One SYNC per `_write`, after the RPDOs.
AK buses carry neither (the motors' own CAN timeout makes them limp when commands stop).

**Commands (`_write(tau, brake)`).** Joint torque [N·m] → per drive the target torque
0x6071 in per mille of 0x6076 at the motor, ``‰ = round(1000·τ/(direction·gear·rated))``,
clamped to ±`torque_limit_nm` at the joint (rounded towards zero at the limit, so no
frame ever asks for more). What `brake` means per protocol:

- CiA 402: controlword 0x07 (switch on / disable operation, CiA 402 transition 5:
  SWITCHED ON — power stage off, holding brake engaged) with target torque 0;
  `brake=False` sends 0x0F (enable operation: OPERATION ENABLED, brake released).
- AK MIT (the motor has no brake): a hold by the motor's own PD — kp = m_jj·ω², kd =
  2·m_jj·ω (ω = 2π·15 Hz, m_jj the joint's inertia with the arm at home, as the
  simulator's brake; / gear² at the motor), v_des = 0, no feed-forward, p_des = the
  position of the motor's latest reply when the brake engaged; where the hold would ask
  more than the joint's torque limit at the replied state, p_des and v_des are moved
  towards it so that it asks exactly the limit (`_Motor.command_hold`: it yields like a
  brake at its holding torque, and springs back after). Being held needs
  commands: when the master falls silent the motor goes limp at its CAN timeout (0.1 s),
  and after close (EXIT_MOTOR_MODE) and a power cut it is limp. A limp brake let the arm
  fall 57 cm (wrex5) and 64 cm (rehab3d_ak) in 1 s of protective stop on the emulator;
  held, 1–3 mm, as the simulator's brake.

AK torque commands are pure torque (p_des = v_des = kp = kd = 0). With the config's
`ak_local_gains` the backend `supports_local_gains`: `write(tau, False, (kp, kd))` (the
servo's passive-mode tracking spring, `device.servo`) sends each AK motor kp/gear²,
kd/gear² (clamped to the model's range) around p_des, v_des = its latest reply (exactly:
same code grids), τ_ff as above — at the replied state the motor's torque is the
servo's; CiA 402 drives get their torque as always. If the master then falls silent,
the motor holds that last position with kp until its CAN timeout (0.1 s) makes it limp.

A non-finite torque (or a vector of the wrong size) is never sent: the whole command
becomes zero torque with the brake, counted in `stats["nonfinite_torque"]`.

**Feedback (`_read`)** waits (bounded) for this cycle's TPDO1 of every drive (and TPDO2
when due, sensor TPDOs, AK replies), then converts: ``q = zero_offset_rad + direction ·
counts·2π/cpr / gear`` (config convention; no INT32 unwrapping — no joint turns 2^31
counts), torque actual → `tau_actual` [N·m]. *Velocity:* TPDO2 brings 0x606C (inc/s)
every 10th SYNC; on the SYNCs between, the master differentiates position: the backward
difference ``(q_k − q_j)/((k − j)·T)`` (T the servo period, k − j SYNCs apart) through a
first-order low-pass ``v += α·(raw − v)``, ``α = 1 − exp(−2π·f_c·T)``, f_c =
`velocity_cutoff_hz` (default 100 Hz: time constant 1.6 ms); when the drive's own
velocity arrives, it replaces the filter state. One count at 4096 counts/rev behind 1:25
is 61 µrad, a raw-difference quantum of 0.06 rad/s at 1 kHz. Measured on rehab3d.toml
against the emulated plant's true velocity (a 300 N/m spring pulling the handle 8.8 cm,
joint speeds 0.2 rad/s RMS, 1.5 s): joint error RMS / max 0.020 / 0.063 rad/s unfiltered,
0.013 / 0.044 at 200 Hz, 0.0084 / 0.030 at 100 Hz, 0.0062 / 0.033 at 50 Hz (handle:
8.6 mm/s RMS at 100 Hz); 100 Hz keeps the lag short for damping terms. AK replies carry
velocity (12 bit): used as is. Sensors: force = INT16 counts × `scale_n_per_count`, taken
as the base frame (the config has no mounting rotation); grip force likewise, grip =
force / `full_scale_n` clipped to 0..1; without sensors both read zero. No hard-stop
flags (`Sensors.hard_stop` is None).

Wait bound (`read_timeout_s`): hardware `0.5·T` (the frames of the previous SYNC are
normally already queued), then the reading is used stale and its age grows. Lockstep
`max(feedback_timeout_periods·T, 0.2 s)` of wall time, then a missing frame stops at
once. In lockstep the emulated plant only moves when the master sends, so neither this
wait nor the drives' heartbeat watchdog protects anything physical; they only have to
tell a dead peer from a descheduled one, and on a loaded machine (three CPU hogs on two
cores) the emulator thread was measured to miss a 20 ms wait and the master to miss a
50 ms heartbeat timeout within a 30 s headless session — hence 0.2 s and 1 s there.

**Stops.** Each of these raises a `CanBackendError` (a `BackendError`; the servo loop
stops on it), carrying `status` (the stop it calls for: `Status.PROTECTIVE_STOP` or
`Status.FAULT`), `detail` (the number that makes it precise), `bus`, `node_id`, `code`:

- feedback older than `feedback_timeout_periods` servo periods (hardware), or not there
  after the wait (lockstep): protective stop, naming every silent node (the oldest
  first, then those of the other buses) and the age, and when every drive of a bus with
  several is silent, that they lost their supply (power cut) or the bus is disconnected;
- an EMCY (code ≠ 0x0000): fault, `code` and `detail` = the EMCY code;
- a statusword with bit 4 (voltage enabled) clear: "motor power cut (hard-wired
  emergency stop?)", protective stop; an AK bus whose motors all fall silent at once
  says the same (AK motors go dark without power) alongside "or bus disconnected";
- a drive in FAULT, or out of the state commanded (OPERATION ENABLED when enabled,
  SWITCHED ON when braked; the other of the two is tolerated for `state_grace_s` after
  a change): fault; a drive heartbeat reporting any NMT state but OPERATIONAL: fault;
- a bus error: `can.CanError` (or any exception) on send — raised by that `_write`,
  the only time `_write` raises — or an error frame received: protective stop.

The first of these latches. **There is no automatic restart of motion after any of
them:** every later `_read` raises the latched error again and every later `_write`
sends zero torque with the brake (controlword 0x07, AK hold; send failures are
then only counted), whatever the servo asks, until the backend is closed and opened
again (which runs the whole bring-up, fault reset included).

Frames of the wrong length, unknown or extended ids, remote frames and out-of-range
values (an AK reply position at its coding limit, a drive velocity over 100× the
joint's speed limit, an AK reply from an unknown motor) are counted in `stats` and
ignored; nothing a frame contains can raise out of the loop.

**Close (`_close`).** The base class first writes one braked cycle; then each CiA 402
drive gets controlword 0x00 (disable voltage: power stage off, brake on) + SYNC and NMT
*reset communication* — which restores its communication objects, the heartbeat
consumer included, so the drive neither faults on the master's silence nor keeps the
mapping, and leaves it PRE-OPERATIONAL (NMT stop is not used: a stopped drive would still
consume the heartbeat and fault); sensors NMT pre-operational; AK motors
EXIT_MOTOR_MODE; networks disconnected, buses shut down. Idempotent, never raises, safe
after a fault or a half-finished `_open`.

`plant_runs_between_ticks` is True (hardware); `lockstep=True` (the emulator stepping
only on the master's SYNC / commands) makes it False, so the servo's overrun stop does
not apply.
"""

from __future__ import annotations

import math
import struct
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from device.backend import Backend, BackendError, Sensors
from device.can import budget, mit
from device.can.cia402 import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE,
    CW_FAULT_RESET,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    MODE_CST,
    NMT_ENTER_PREOP,
    NMT_RESET_COMM,
    NMT_START,
    NMT_STATE_NAMES,
    OPERATION_ENABLED,
    STATUS_BITS,
    STATUS_MASKS,
    SW_VOLTAGE_ENABLED,
    SWITCHED_ON,
    state_name,
)
from device.can.config import BusConfig, HardwareConfig, JointConfig, SensorConfig
from device.robots.base import Robot
from device.state import Reason, Status

__all__ = ["DEFAULT_EDS", "CanBackend", "CanBackendError",
           "default_bus_factory"]

#: The EDS of the emulated drive; a real drive is opened with its vendor's (`eds_path`).
DEFAULT_EDS = Path(__file__).resolve().parents[2] / "assets" / "can" / "emulated_cia402.eds"

MASTER_NODE_ID = 127
HEARTBEAT_PERIOD_S = budget.MASTER_HEARTBEAT_PERIOD_S
HEARTBEAT_TIMEOUT_S = 0.050
LOCKSTEP_HEARTBEAT_TIMEOUT_S = 1.0
DRIVE_HEARTBEAT_S = 0.100
VELOCITY_CUTOFF_HZ = 100.0
VELOCITY_EVERY = 10
STATE_GRACE_S = 0.100
BRINGUP_TIMEOUT_S = 2.0
LOCKSTEP_MIN_WAIT_S = 0.2
#: how long the master waits for an SDO answer [s] (one request, no retry): a real
#: drive answers within milliseconds, and 0.3 s is canopen's own default; the emulated
#: drives answer from a thread that shares the process's CPU, which a loaded machine can
#: keep off it longer than that (a bring-up refused as "no SDO answer" under load)
SDO_TIMEOUT_S = 0.3
LOCKSTEP_SDO_TIMEOUT_S = 1.0
HARDWARE_WAIT_PERIODS = 0.5
#: a drive velocity above this many times the joint's speed limit is not a reading
VELOCITY_IMPLAUSIBLE = 100.0

# CiA 301 / 402 constants and the statusword decoding: device.can.cia402.
_OE_MASK, _OE_BITS = STATUS_MASKS[OPERATION_ENABLED], STATUS_BITS[OPERATION_ENABLED]
_SO_MASK, _SO_BITS = STATUS_MASKS[SWITCHED_ON], STATUS_BITS[SWITCHED_ON]

_RPDO = struct.Struct("<Hh")      # controlword, target torque [‰]
_TPDO1 = struct.Struct("<Hih")    # statusword, position actual [inc], torque actual [‰]
_TPDO2 = struct.Struct("<i")      # velocity actual [inc/s]
_EMCY = struct.Struct("<HB")      # code, error register (+ 5 vendor bytes)
_INT16_MAX = 32767
#: CAN id the AK motors reply on (the firmware's CAN_MASTER id, 0 by default)
AK_REPLY_ID = mit.REPLY_CAN_ID
_AK_KEY = 0x10000                 # pending-set key of an AK reply: _AK_KEY | motor id
#: The AK "brake" (no mechanical one): a hold by the motor's own PD at this natural
#: frequency [Hz] and damping ratio on each joint's inertia (robot and arm at home), as
#: the simulator's brake (15 Hz, critically damped)
AK_HOLD_HZ = 15.0
AK_HOLD_ZETA = 1.0
_TWO_PI = 2.0 * math.pi


class CanBackendError(BackendError):
    """A CAN backend stop. `status`: the stop it calls for; `detail`: the number that
    makes it precise (EMCY code, feedback age in periods; NaN if none); `bus`, `node_id`,
    `code` (EMCY or error code) where known."""

    def __init__(self, message: str, *, status: Status = Status.FAULT,
                 detail: float = math.nan, bus: str | None = None,
                 node_id: int | None = None, code: int | None = None,
                 reason: Reason = Reason.FEEDBACK_LOST) -> None:
        super().__init__(message)
        self.status = status
        self.reason = reason
        self.detail = float(detail)
        self.bus = bus
        self.node_id = node_id
        self.code = code


def default_bus_factory(bus: BusConfig) -> can.BusABC:
    """`can.Bus` for one configured bus (interface, channel, bit rates, FD)."""
    kwargs: dict[str, Any] = {"interface": bus.interface, "channel": bus.channel,
                              "bitrate": bus.bitrate, "fd": bus.fd}
    if bus.data_bitrate is not None:
        kwargs["data_bitrate"] = bus.data_bitrate
    return can.Bus(**kwargs)


# ======================================================================== nodes
@dataclass(eq=False)
class _Drive:
    """One CiA 402 drive: conversion constants, the cyclic frame, the last feedback."""

    joint: JointConfig
    eds: str
    rpdo: can.Message = field(init=False)
    tpdo1_cob: int = field(init=False)
    tpdo2_cob: int = field(init=False)
    rad_per_count: float = field(init=False)
    pm_per_nm: float = field(init=False)
    pm_max: int = field(init=False)
    v_max: float = field(init=False)
    node: Any = None
    # raw feedback, written by the frame handlers
    status: int = 0
    counts: int = 0
    torque_pm: int = 0
    fb_sync: int = -1          # SYNC count when the last TPDO1 arrived
    vel_counts: int = 0
    vel_sync: int = -1         # SYNC count when the last TPDO2 arrived
    vel_next: int = -1         # SYNC count at which the next TPDO2 is due (-1: unknown)
    # converted state
    used_sync: int = -1
    q: float = 0.0
    v: float = 0.0
    tau: float = 0.0
    cw: int = CW_SWITCH_ON
    cw_sync: int = 0           # SYNC count when the controlword last changed

    def __post_init__(self) -> None:
        j = self.joint
        nid = j.node_id
        self.rpdo = can.Message(arbitration_id=0x200 + nid, data=bytearray(4),
                                is_extended_id=False)
        self.tpdo1_cob, self.tpdo2_cob = 0x180 + nid, 0x280 + nid
        self.rad_per_count = j.direction * _TWO_PI / (j.encoder_counts_per_rev * j.gear_ratio)
        self.pm_per_nm = 1000.0 / (j.direction * j.gear_ratio * j.rated_torque_nm)
        pm = j.torque_limit_nm / (j.gear_ratio * j.rated_torque_nm) * 1000.0
        self.pm_max = min(int(math.floor(pm + 1e-9)), j.max_torque_permille, _INT16_MAX)
        self.v_max = VELOCITY_IMPLAUSIBLE * j.speed_limit_rad_s

    @property
    def label(self) -> str:
        return f"node {self.joint.node_id} ({self.joint.name})"


def _pm(d: _Drive, tau_nm: float) -> int:
    """Target torque [‰] for joint torque `tau_nm` (finite), clamped to the joint's limit
    before rounding (a huge finite torque × ‰ per N·m overflows to inf, which `round`
    refuses)."""
    pm = tau_nm * d.pm_per_nm
    lim = d.pm_max
    return lim if pm > lim else (-lim if pm < -lim else round(pm))


@dataclass(eq=False)
class _Motor:
    """One AK motor in MIT mode."""

    joint: JointConfig
    limits: mit.AKLimits = field(init=False)
    cmd: can.Message = field(init=False)
    t_max: float = field(init=False)     # |τ_motor| that may be commanded [N·m]
    t_half_q: float = field(init=False)  # half a torque code [N·m]
    hold_kp: float = 0.0                 # the hold's gains at the motor [N·m/rad], [N·m·s/rad]
    hold_kd: float = 0.0
    hold_p: float | None = None          # the held position [rad, motor frame] while braked
    p_half_q: float = field(init=False)  # half a position code [rad]
    v_half_q: float = field(init=False)  # half a velocity code [rad/s]
    fb_sync: int = -1
    p: float = 0.0
    vel: float = 0.0
    t: float = 0.0
    used_sync: int = -1
    q: float = 0.0
    v: float = 0.0
    tau: float = 0.0

    def __post_init__(self) -> None:
        j = self.joint
        assert j.model is not None
        self.limits = mit.AK_MODELS[j.model]
        self.cmd = can.Message(arbitration_id=j.node_id, data=bytearray(8),
                               is_extended_id=False)
        self.t_half_q = 0.5 * mit.quantum(self.limits, "t_nm")
        self.p_half_q = 0.5 * mit.quantum(self.limits, "p_rad")
        self.v_half_q = 0.5 * mit.quantum(self.limits, "v_rad_s")
        # round-to-nearest coding (below): the value coded stays within the joint's limit
        self.t_max = min(j.torque_limit_nm / j.gear_ratio, self.limits.t_max_nm) \
            - self.t_half_q

    @property
    def label(self) -> str:
        return f"AK motor {self.joint.node_id} ({self.joint.name})"

    def command(self, tau_joint: float) -> bytes:
        """The MIT frame for joint torque `tau_joint` (finite): pure torque, kp = kd = 0.
        The firmware's coding truncates (half a code low on average); half a code is
        added so it rounds to the nearest code instead. The 12-bit range has no exact
        zero: 0 N·m goes out as +0.0044 N·m on an AK80-9 (truncated: −0.0044)."""
        return mit.pack_command(0.0, 0.0, 0.0, 0.0, self._t_ff(tau_joint), self.limits)

    def _t_ff(self, tau_joint: float) -> float:
        """The feed-forward to code for joint torque `tau_joint` [N·m]: at the motor,
        clamped to ±t_max, plus half a code (round to nearest, see `command`)."""
        j = self.joint
        t = tau_joint / (j.direction * j.gear_ratio)
        t = self.t_max if t > self.t_max else (-self.t_max if t < -self.t_max else t)
        return t + self.t_half_q

    def set_hold_gains(self, kp_joint: float, kd_joint: float) -> None:
        """The hold's joint gains [N·m/rad], [N·m·s/rad], kept at the motor (/ gear²,
        clamped to the model's range)."""
        self.hold_kp, self.hold_kd = self._at_motor(kp_joint, kd_joint)

    def _at_motor(self, kp_joint: float, kd_joint: float) -> tuple[float, float]:
        """Joint gains as the motor's: / gear², clamped to the model's range."""
        g2 = self.joint.gear_ratio ** 2
        return min(kp_joint / g2, self.limits.kp_max), min(kd_joint / g2, self.limits.kd_max)

    def command_hold(self) -> bytes:
        """The braked command: the motor holds, with its own PD (`hold_kp`, `hold_kd`,
        v_des = 0, no feed-forward), the position of its latest reply when the brake
        engaged (latched in `hold_p`), as a brake holds where it engaged. At the latest
        reply's state the hold asks τ = kp·(hold_p − p) − kd·v; where that exceeds the
        joint's torque limit t_max, p_des and v_des move towards the replied state by the
        factor s = t_max/|τ| (p_des = p + s·(hold_p − p), v_des = (1 − s)·v), so the law
        asks exactly t_max there: pushed (or moving) harder, the hold yields like a brake at
        its holding torque, and springs back to `hold_p` when the push ends."""
        if self.hold_p is None:
            self.hold_p = self.p
        p_des, v_des = self.hold_p, 0.0
        tau = self.hold_kp * (self.hold_p - self.p) - self.hold_kd * self.vel
        if abs(tau) > self.t_max:
            scale = self.t_max / abs(tau)
            p_des = self.p + scale * (self.hold_p - self.p)
            v_des = (1.0 - scale) * self.vel
        return mit.pack_command(p_des + self.p_half_q, v_des + self.v_half_q, self.hold_kp,
                                self.hold_kd, self.t_half_q, self.limits)

    def command_local(self, tau_joint: float, kp_joint: float, kd_joint: float) -> bytes:
        """The MIT frame for joint torque `tau_joint` with local joint gains kp [N·m/rad],
        kd [N·m·s/rad] (finite, >= 0) around the motor's latest reply: p_des, v_des =
        that reply's position and velocity (the same 16- and 12-bit grids, coded to the
        nearest code, so exactly them), kp, kd at the motor = joint / gear² (clamped to
        the model's range, truncated: never above what was asked), τ_ff as `command`.
        At the replied state the motor's torque is τ_ff; off it, the gains act."""
        return mit.pack_command(self.p + self.p_half_q, self.vel + self.v_half_q,
                                *self._at_motor(kp_joint, kd_joint), self._t_ff(tau_joint),
                                self.limits)


@dataclass(eq=False)
class _Sensor:
    cfg: SensorConfig
    fb_sync: int = -1
    values: tuple[int, ...] = ()

    @property
    def label(self) -> str:
        return f"{self.cfg.kind} sensor node {self.cfg.node_id}"


@dataclass(eq=False)
class _Bus:
    """One CAN bus with what is on it."""

    cfg: BusConfig
    drives: list[_Drive]
    motors: list[_Motor]
    sensors: list[_Sensor]
    bus: can.BusABC | None = None
    network: Any = None
    handlers: dict[int, Callable[[bytearray], None]] = field(default_factory=dict)
    pending: set[int] = field(default_factory=set)
    sync_count: int = 0
    hb_tick: int = 0
    hb_wall: float = 0.0
    sync_msg: can.Message = field(
        default_factory=lambda: can.Message(arbitration_id=0x080, data=b"",
                                            is_extended_id=False))
    hb_msg: can.Message | None = None
    emcy: list[tuple[int, int, int]] = field(default_factory=list)  # (node, code, register)
    nmt_bad: list[tuple[int, int]] = field(default_factory=list)    # (node, state)
    error_frame: can.Message | None = None

    @property
    def canopen(self) -> bool:
        """Whether this bus carries CANopen nodes (SYNC, heartbeat)."""
        return bool(self.drives or self.sensors)

    @property
    def name(self) -> str:
        return self.cfg.name


# ====================================================================== backend
class CanBackend(Backend):
    """The CAN backend (module docstring). `robot` is the device model; `config` the
    checked hardware description (`device.can.config.load_config`); `bus_factory(bus)`
    returns an open python-can bus for a `BusConfig` (default `default_bus_factory`).
    `lockstep=True` for the emulator stepping on the master's SYNC. `eds_path`: a path
    for every drive, or a mapping from node id or joint name to a path (default
    `DEFAULT_EDS`). `heartbeat_timeout_s` (the drives' watchdog on the master) and
    `read_timeout_s` default to the hardware or the lockstep values (module docstring)."""

    plant_runs_between_ticks = True

    def __init__(self, robot: Robot, config: HardwareConfig, *,
                 bus_factory: Callable[[BusConfig], can.BusABC] | None = None,
                 lockstep: bool = False,
                 eds_path: str | Path | Mapping[int | str, str | Path] | None = None,
                 master_node_id: int = MASTER_NODE_ID,
                 heartbeat_period_s: float = HEARTBEAT_PERIOD_S,
                 heartbeat_timeout_s: float | None = None,
                 drive_heartbeat_s: float = DRIVE_HEARTBEAT_S,
                 velocity_cutoff_hz: float = VELOCITY_CUTOFF_HZ,
                 read_timeout_s: float | None = None,
                 state_grace_s: float = STATE_GRACE_S,
                 bringup_timeout_s: float = BRINGUP_TIMEOUT_S) -> None:
        super().__init__(robot)
        if len(config.joints) != robot.nv or (config.robot != robot.name):
            raise ValueError(f"hardware config {config.source!r} describes {config.robot!r} "
                             f"with {len(config.joints)} joints; the robot is "
                             f"{robot.name!r} with {robot.nv}")
        if heartbeat_timeout_s is None:
            heartbeat_timeout_s = LOCKSTEP_HEARTBEAT_TIMEOUT_S if lockstep \
                else HEARTBEAT_TIMEOUT_S
        if not 1 <= master_node_id <= 127:
            raise ValueError(f"master_node_id must be in 1..127, got {master_node_id}")
        for name, value in (("heartbeat_period_s", heartbeat_period_s),
                            ("heartbeat_timeout_s", heartbeat_timeout_s),
                            ("drive_heartbeat_s", drive_heartbeat_s),
                            ("velocity_cutoff_hz", velocity_cutoff_hz),
                            ("state_grace_s", state_grace_s),
                            ("bringup_timeout_s", bringup_timeout_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if heartbeat_timeout_s <= heartbeat_period_s or heartbeat_timeout_s > 65.535:
            raise ValueError("heartbeat_timeout_s must be above heartbeat_period_s and at "
                             f"most 65.535 s, got {heartbeat_timeout_s!r}")
        self.config = config
        #: the config's `ak_local_gains` (which needs AK motors; see `_write_local`)
        self.supports_local_gains = bool(config.ak_local_gains)
        #: the servo fits its torque into these (the config's limits, at most the model's)
        self.torque_limits_nm = np.array(config.torque_limits_nm)
        self.lockstep = bool(lockstep)
        self.plant_runs_between_ticks = not self.lockstep
        self.bus_factory = bus_factory or default_bus_factory
        self.master_node_id = int(master_node_id)
        self.period_s = 1.0 / float(config.servo_rate_hz)
        self.timeout_periods = int(config.feedback_timeout_periods)
        self.heartbeat_timeout_s = float(heartbeat_timeout_s)
        self.drive_heartbeat_s = float(drive_heartbeat_s)
        self.hb_ticks = max(1, round(heartbeat_period_s / self.period_s))
        self.hb_wall_s = float(heartbeat_period_s)
        self.alpha = 1.0 - math.exp(-_TWO_PI * velocity_cutoff_hz * self.period_s)
        self.grace_syncs = max(1, math.ceil(state_grace_s / self.period_s))
        self.bringup_timeout_s = float(bringup_timeout_s)
        if read_timeout_s is None:
            read_timeout_s = (max(self.timeout_periods * self.period_s, LOCKSTEP_MIN_WAIT_S)
                              if self.lockstep else HARDWARE_WAIT_PERIODS * self.period_s)
        self.read_timeout_s = float(read_timeout_s)
        self._eds = eds_path

        self.buses: list[_Bus] = []
        self._drives: list[_Drive] = []
        self._motors: list[_Motor] = []
        for bc in config.buses:
            on = config.joints_on(bc.name)
            drives = [_Drive(j, self._eds_for(j)) for j in on
                      if j.protocol == "cia402"]
            motors = [_Motor(j) for j in on if j.protocol == "ak_mit"]
            sensors = [_Sensor(s) for s in config.sensors_on(bc.name)]
            if not (drives or motors or sensors):
                continue
            for d in drives + motors:
                if d.joint.node_id == master_node_id:
                    raise ValueError(f"{d.label} on bus {bc.name!r} uses the master's node "
                                     f"id {master_node_id}; pass another master_node_id")
            self.buses.append(_Bus(bc, drives, motors, sensors))
            self._drives += drives
            self._motors += motors
        if self._motors:  # the AK "brake": a hold tuned as the simulator's brake
            from device.servo import posture_gains

            kp_hold, kd_hold = posture_gains(robot, AK_HOLD_HZ, AK_HOLD_ZETA)
            for m in self._motors:
                m.set_hold_gains(float(kp_hold[m.joint.index]),
                                 float(kd_hold[m.joint.index]))
        # buses carrying drives first: a sensor-only bus's SYNC then samples the state the
        # drives' SYNC of the same cycle produced (in lockstep, after the plant's step)
        self.buses.sort(key=lambda b: not (b.drives or b.motors))
        n = robot.nv
        self._force = config.force_sensor
        self._grip = config.grip_sensor
        self._sensor_nodes: dict[str, _Sensor] = {
            s.cfg.kind: s for b in self.buses for s in b.sensors}
        self.stats: Counter[str] = Counter()
        self.tau_actual = np.zeros(n)
        self.last_error: CanBackendError | None = None
        self.bringup_s = math.nan
        self.bringup_log: list[str] = []
        self._fault: CanBackendError | None = None
        self._syncs = 0          # cycles (writes) since open

    @property
    def grip_full_scale_n(self) -> float:
        """The grip sensor's full scale [N] (`HardwareConfig.grip_full_scale_n`)."""
        return self.config.grip_full_scale_n

    # ------------------------------------------------------------------ helpers
    def _eds_for(self, j: JointConfig) -> str:
        eds = getattr(j, "eds", None) or self._eds
        if isinstance(eds, Mapping):
            eds = eds.get(j.node_id, eds.get(j.name))
        return str(eds if eds is not None else DEFAULT_EDS)

    def _latch(self, err: CanBackendError) -> CanBackendError:
        if self._fault is None:
            self._fault = err
            self.last_error = err
            self.stats["stops"] += 1
        return self._fault

    def _raise(self) -> None:
        err = self._fault
        assert err is not None
        raise CanBackendError(str(err), status=err.status, detail=err.detail, bus=err.bus,
                              node_id=err.node_id, code=err.code, reason=err.reason)

    def _send(self, b: _Bus, msg: can.Message) -> bool:
        """Send one frame; a failure latches a bus error (returns False)."""
        try:
            b.bus.send(msg)  # type: ignore[union-attr]
        except Exception as e:  # noqa: BLE001 - any send failure is a bus failure
            self.stats["send_errors"] += 1
            self._latch(CanBackendError(
                f"CAN bus {b.name!r}: send of 0x{msg.arbitration_id:03X} failed: "
                f"{type(e).__name__}: {e} (bus error / bus-off?)",
                status=Status.PROTECTIVE_STOP, bus=b.name, reason=Reason.BUS_ERROR))
            return False
        self.stats["frames_out"] += 1
        return True

    # --------------------------------------------------------------- bring-up
    def _open(self) -> None:
        t0 = time.perf_counter()
        self._fault = None
        self.last_error = None
        self._syncs = 0
        self.bringup_log = []
        try:
            for b in self.buses:
                b.pending.clear()
                b.emcy.clear()
                b.nmt_bad.clear()
                b.error_frame = None
                b.sync_count = 0
                b.hb_tick = 0
                for d in b.drives:
                    d.fb_sync = d.vel_sync = d.vel_next = d.used_sync = -1
                    d.cw, d.cw_sync = CW_SWITCH_ON, 0
                for m in b.motors:
                    m.fb_sync = m.used_sync = -1
                for s in b.sensors:
                    s.fb_sync = -1
                try:
                    b.bus = self.bus_factory(b.cfg)
                except Exception as e:
                    raise self._fail(b, f"cannot open {b.cfg.interface} channel "
                                        f"{b.cfg.channel!r}: {type(e).__name__}: {e}") from e
                b.hb_msg = can.Message(arbitration_id=0x700 + self.master_node_id,
                                       data=bytes((0x05,)), is_extended_id=False)
                self._build_handlers(b)
                if b.canopen:
                    self._configure_canopen(b)
            self._enable_all()
            for b in self.buses:
                for m in b.motors:
                    self._ak_enter(b, m)
            # the first cycle, braked; the first _read collects its feedback
            self._write(np.zeros(self.robot.nv), True)
            if self._fault is not None:
                raise self._fault
        except BaseException:
            self._close()
            raise
        self.bringup_s = time.perf_counter() - t0

    def _fail(self, b: _Bus, message: str, node_id: int | None = None,
              code: int | None = None) -> CanBackendError:
        return CanBackendError(f"CAN bus {b.name!r}: {message}", status=Status.FAULT,
                               bus=b.name, node_id=node_id, code=code)

    def _configure_canopen(self, b: _Bus) -> None:
        try:
            import canopen
        except ImportError as e:  # pragma: no cover - dependency
            raise self._fail(b, "CiA 402 needs the 'canopen' package (pip install "
                                "'canopen>=2.4,<3')") from e
        net = canopen.Network(b.bus)
        net.NOTIFIER_CYCLE = 0.02  # stopping the notifier joins its thread within this
        b.network = net
        net.connect()
        try:
            for d in b.drives:
                d.node = canopen.BaseNode402(d.joint.node_id, d.eds)
                d.node.sdo.RESPONSE_TIMEOUT = (LOCKSTEP_SDO_TIMEOUT_S if self.lockstep
                                               else SDO_TIMEOUT_S)
                net.add_node(d.node)
            for d in b.drives:
                self._configure_drive(b, d, canopen)
            for d in b.drives:
                d.node.nmt.state = "OPERATIONAL"
            for s in b.sensors:
                net.send_message(0x000, bytes((NMT_START, s.cfg.node_id)))
        finally:
            # from here on the servo thread reads this bus itself
            if net.notifier is not None:
                net.notifier.stop(1.0)

    def _configure_drive(self, b: _Bus, d: _Drive, canopen: Any) -> None:
        j, node = d.joint, d.node
        nid = j.node_id

        def sdo(index: int, sub: int | None = None, value: int | None = None,
                optional: bool = False) -> int | None:
            where = f"0x{index:04X}" + (f":{sub}" if sub is not None else "")
            try:
                var = node.sdo[index] if sub is None else node.sdo[index][sub]
                if value is None:
                    return int(var.raw)
                var.raw = value
                return value
            except canopen.SdoAbortedError as e:
                if optional and e.code in (0x06020000, 0x06090011):
                    return None
                raise self._fail(b, f"{d.label}: SDO {where} aborted: {e}", nid,
                                 e.code) from e
            except canopen.SdoCommunicationError as e:
                raise self._fail(b, f"{d.label}: no SDO answer for {where} ({e}); is the "
                                    f"drive powered, at {b.cfg.bitrate} bit/s, with node id "
                                    f"{nid}?", nid) from e
            except KeyError as e:
                if optional:
                    return None
                raise self._fail(b, f"{d.label}: {where} is not in the EDS {d.eds}",
                                 nid) from e

        node.nmt.state = "PRE-OPERATIONAL"
        device_type = sdo(0x1000)
        if device_type is not None and device_type & 0xFFFF != 402:
            raise self._fail(b, f"{d.label}: device type 0x{device_type:08X} is not a CiA "
                                "402 drive", nid)
        modes = sdo(0x6502, optional=True)
        if modes is not None and not modes & (1 << 9):
            raise self._fail(b, f"{d.label}: does not support cyclic synchronous torque "
                                f"(0x6502 = 0x{modes:08X})", nid)
        rated = sdo(0x6076)
        want = j.rated_torque_nm * 1000.0
        if rated is None or abs(rated - want) > max(1.0, 0.005 * want):
            raise self._fail(b, f"{d.label}: 0x6076 motor rated torque is {rated} mN·m, the "
                                f"config says {want:g} mN·m ({self.config.source}); torque "
                                "would be scaled wrong", nid)
        incs = sdo(0x608F, 1, optional=True)
        revs = sdo(0x608F, 2, optional=True)
        if incs is not None and revs and incs / revs != j.encoder_counts_per_rev:
            raise self._fail(b, f"{d.label}: 0x608F encoder resolution is {incs}/{revs} per "
                                f"revolution, the config says {j.encoder_counts_per_rev}", nid)
        sdo(0x6060, value=MODE_CST)
        shown = sdo(0x6061)
        if shown != MODE_CST:
            raise self._fail(b, f"{d.label}: modes of operation display 0x6061 = {shown} "
                                f"after writing 0x6060 = {MODE_CST} (CST)", nid)
        sdo(0x6072, value=int(j.max_torque_permille))
        sdo(0x1006, value=round(self.period_s * 1e6), optional=True)
        try:
            self._map_pdos(d, nid)
        except canopen.SdoAbortedError as e:
            raise self._fail(b, f"{d.label}: PDO mapping refused: {e}", nid, e.code) from e
        except canopen.SdoCommunicationError as e:
            raise self._fail(b, f"{d.label}: no SDO answer while mapping PDOs ({e})",
                             nid) from e
        sdo(0x1016, 1, (self.master_node_id << 16) | round(self.heartbeat_timeout_s * 1000))
        sdo(0x1017, value=round(self.drive_heartbeat_s * 1000))
        sdo(0x6007, value=1)

    def _map_pdos(self, d: _Drive, nid: int) -> None:
        node = d.node
        rpdo = node.rpdo[1]
        rpdo.clear()
        rpdo.add_variable(0x6040)
        rpdo.add_variable(0x6071)
        rpdo.cob_id, rpdo.trans_type, rpdo.enabled = 0x200 + nid, 1, True
        rpdo.save()
        for n, entries, trans in ((1, (0x6041, 0x6064, 0x6077), 1),
                                  (2, (0x606C,), VELOCITY_EVERY)):
            tpdo = node.tpdo[n]
            tpdo.clear()
            for index in entries:
                tpdo.add_variable(index)
            tpdo.cob_id = (0x080 + 0x100 * n) + nid
            tpdo.trans_type, tpdo.enabled, tpdo.rtr_allowed = trans, True, False
            tpdo.save()
        if (rpdo.length, node.tpdo[1].length, node.tpdo[2].length) != (32, 64, 32):
            raise BackendError(f"node {nid}: PDO mapping lengths "
                               f"{rpdo.length}/{node.tpdo[1].length}/{node.tpdo[2].length} "
                               "bits, expected 32/64/32 (check the EDS's data types)")
        for n in (2, 3, 4):  # unused PDOs off: no stray traffic on a loaded bus
            node.sdo[0x1400 + n - 1][1].raw = 0x80000000 | (0x100 + 0x100 * n + nid)
        for n in (3, 4):
            node.sdo[0x1800 + n - 1][1].raw = 0xC0000000 | (0x080 + 0x100 * n + nid)

    def _enable_all(self) -> None:
        """The CiA 402 state machine of every drive to SWITCHED ON (bounded): ready, power
        stage on, brake engaged. OPERATION ENABLED comes with the servo's first unbraked
        write, whose RPDO carries the enable and that cycle's torque together: enabling
        here, with zero torque, would release the brakes for a cycle and let the arm sag
        under gravity (measured on the emulated rehab3d: 2 cm/s at the handle after the
        release cycle, 3.8 mm of drift 0.2 s later under gravity compensation)."""
        drives = [(b, d) for b in self.buses for d in b.drives]
        if not drives:
            return
        deadline = time.perf_counter() + self.bringup_timeout_s
        reset_logged: set[int] = set()
        cw = {id(d): CW_DISABLE_VOLTAGE for _, d in drives}
        while True:
            self._bringup_cycle(cw)
            if self._fault is not None:
                raise self._fault
            now = time.perf_counter()
            done = True
            for b, d in drives:
                if b.emcy:
                    codes = ", ".join(f"0x{c:04X} from node {n}" for n, c, _ in b.emcy)
                    self.bringup_log.append(f"{b.name}: EMCY {codes} during bring-up")
                    b.emcy.clear()
                if d.fb_sync != b.sync_count:
                    if now > deadline:
                        raise self._fail(b, f"{d.label}: no TPDO1 answer to SYNC within "
                                            f"{self.bringup_timeout_s:g} s of bring-up (NMT "
                                            "OPERATIONAL? PDO mapping?)", d.joint.node_id)
                    done = False
                    continue
                sw = d.status
                state = state_name(sw)
                nxt = {"NOT READY TO SWITCH ON": CW_DISABLE_VOLTAGE,
                       "SWITCH ON DISABLED": CW_SHUTDOWN,
                       "READY TO SWITCH ON": CW_SWITCH_ON,
                       "SWITCHED ON": CW_SWITCH_ON,
                       "OPERATION ENABLED": CW_SWITCH_ON,  # transition 5: brake again
                       "QUICK STOP ACTIVE": CW_DISABLE_VOLTAGE}.get(state)
                if state in ("FAULT", "FAULT REACTION ACTIVE"):
                    # fault reset is a rising edge of bit 7: 0x00, 0x80, 0x00, ...
                    nxt = CW_FAULT_RESET if cw[id(d)] != CW_FAULT_RESET else CW_DISABLE_VOLTAGE
                    if d.joint.node_id not in reset_logged:
                        reset_logged.add(d.joint.node_id)
                        self.bringup_log.append(f"{b.name}: {d.label} was in {state} "
                                                f"(statusword 0x{sw:04X}); fault reset")
                if state != "SWITCHED ON":
                    done = False
                    if now > deadline:
                        hint = ("; motor power off (statusword bit 4 clear: hard-wired "
                                "emergency stop?)" if not sw & SW_VOLTAGE_ENABLED else "")
                        raise self._fail(b, f"{d.label}: stuck in {state} (statusword "
                                            f"0x{sw:04X}) for {self.bringup_timeout_s:g} s "
                                            f"on the way to SWITCHED ON{hint}",
                                            d.joint.node_id)
                cw[id(d)] = nxt if nxt is not None else CW_DISABLE_VOLTAGE
            if done:
                return
            if not self.lockstep:
                time.sleep(self.period_s)

    def _bringup_cycle(self, cw: Mapping[int, int]) -> None:
        """One bus cycle with the given controlwords and zero torque, then its feedback
        (waiting up to 0.1 s)."""
        for b in self.buses:
            if not b.canopen:
                continue
            b.sync_count += 1
            b.pending = {d.tpdo1_cob for d in b.drives}
            for d in b.drives:
                struct.pack_into("<Hh", d.rpdo.data, 0, cw[id(d)], 0)
                self._send(b, d.rpdo)
            self._send(b, b.sync_msg)
            self._heartbeat(b, force=True)
        deadline = time.perf_counter() + max(0.1, self.read_timeout_s)
        for b in self.buses:
            if b.canopen:
                self._collect(b, deadline)

    def _ak_enter(self, b: _Bus, m: _Motor) -> None:
        msg = can.Message(arbitration_id=m.joint.node_id, data=mit.ENTER_MOTOR_MODE,
                          is_extended_id=False)
        b.pending = {_AK_KEY | m.joint.node_id}
        before = m.fb_sync
        if not self._send(b, msg):
            raise self._fault  # type: ignore[misc]
        self._collect(b, time.perf_counter() + self.bringup_timeout_s)
        if m.fb_sync == before:
            raise self._fail(b, f"{m.label}: no reply to enter-motor-mode within "
                                f"{self.bringup_timeout_s:g} s (powered? id?)", m.joint.node_id)

    # --------------------------------------------------------------- frames
    def _build_handlers(self, b: _Bus) -> None:
        stats = self.stats
        h: dict[int, Callable[[bytearray], None]] = {}
        for d in b.drives:
            h[d.tpdo1_cob] = self._tpdo1_handler(b, d)
            h[d.tpdo2_cob] = self._tpdo2_handler(b, d)
            h[0x080 + d.joint.node_id] = self._emcy_handler(b, d.joint.node_id)
            h[0x700 + d.joint.node_id] = self._heartbeat_handler(b, d.joint.node_id)
        for s in b.sensors:
            h[s.cfg.cob_id] = self._sensor_handler(b, s)
            h[0x080 + s.cfg.node_id] = self._emcy_handler(b, s.cfg.node_id)
            h[0x700 + s.cfg.node_id] = self._heartbeat_handler(b, s.cfg.node_id)
        if b.motors:
            motors = {m.joint.node_id: m for m in b.motors}

            def on_reply(data: bytearray) -> None:
                if len(data) != mit.REPLY_LENGTH:
                    stats["bad_length"] += 1
                    return
                m = motors.get(data[0])
                if m is None:
                    stats["unknown_id"] += 1
                    return
                p_code = (data[1] << 8) | data[2]
                if p_code in (0, 0xFFFF):  # at the coding limit: beyond the hard stops
                    stats["out_of_range"] += 1
                    return
                r = mit.unpack_reply(bytes(data), m.limits)
                m.p, m.vel, m.t = r.p_rad, r.v_rad_s, r.t_nm
                m.fb_sync = b.sync_count
                b.pending.discard(_AK_KEY | r.motor_id)

            h[AK_REPLY_ID] = on_reply
        b.handlers = h

    def _tpdo1_handler(self, b: _Bus, d: _Drive) -> Callable[[bytearray], None]:
        unpack, stats, cob = _TPDO1.unpack, self.stats, d.tpdo1_cob

        def on_tpdo1(data: bytearray) -> None:
            if len(data) != 8:
                stats["bad_length"] += 1
                return
            d.status, d.counts, d.torque_pm = unpack(data)
            d.fb_sync = b.sync_count
            b.pending.discard(cob)
        return on_tpdo1

    def _tpdo2_handler(self, b: _Bus, d: _Drive) -> Callable[[bytearray], None]:
        unpack, stats, cob = _TPDO2.unpack, self.stats, d.tpdo2_cob

        def on_tpdo2(data: bytearray) -> None:
            if len(data) != 4:
                stats["bad_length"] += 1
                return
            (counts,) = unpack(data)
            b.pending.discard(cob)
            # the drive sends TPDO2 right after the TPDO1 of the same SYNC, so it belongs
            # to that TPDO1's SYNC even when it is handled in the next cycle (an
            # unexpected one, outside `pending`, can miss this cycle's drain): stamping it
            # with the bus's count instead once misaligned `vel_next` by one and made
            # lockstep runs depend on thread timing
            d.vel_next = d.fb_sync + VELOCITY_EVERY
            if abs(counts * d.rad_per_count) > d.v_max:
                stats["out_of_range"] += 1
                return
            d.vel_counts = counts
            d.vel_sync = d.fb_sync
        return on_tpdo2

    def _sensor_handler(self, b: _Bus, s: _Sensor) -> Callable[[bytearray], None]:
        n, stats, cob = s.cfg.axes, self.stats, s.cfg.cob_id
        unpack = struct.Struct(f"<{n}h").unpack

        def on_sensor(data: bytearray) -> None:
            if len(data) != 2 * n:
                stats["bad_length"] += 1
                return
            s.values = unpack(data)
            s.fb_sync = b.sync_count
            b.pending.discard(cob)
        return on_sensor

    def _emcy_handler(self, b: _Bus, node_id: int) -> Callable[[bytearray], None]:
        stats = self.stats

        def on_emcy(data: bytearray) -> None:
            if len(data) != 8:
                stats["bad_length"] += 1
                return
            code, register = _EMCY.unpack_from(data)
            stats["emcy"] += 1
            if code != 0x0000:  # 0x0000: error reset / no error
                b.emcy.append((node_id, code, register))
        return on_emcy

    def _heartbeat_handler(self, b: _Bus, node_id: int) -> Callable[[bytearray], None]:
        stats = self.stats

        def on_heartbeat(data: bytearray) -> None:
            if len(data) != 1:
                stats["bad_length"] += 1
                return
            state = data[0] & 0x7F
            if state != 0x05 and self._syncs > 0:  # after bring-up: must stay operational
                b.nmt_bad.append((node_id, state))
        return on_heartbeat

    def _dispatch(self, b: _Bus, msg: can.Message) -> None:
        stats = self.stats
        stats["frames_in"] += 1
        if msg.is_error_frame:
            stats["error_frames"] += 1
            if b.error_frame is None:
                b.error_frame = msg
            return
        if msg.is_remote_frame or msg.is_extended_id:
            stats["unknown_id"] += 1
            return
        handler = b.handlers.get(msg.arbitration_id)
        if handler is None:
            stats["unknown_id"] += 1
            return
        try:
            handler(msg.data)
        except Exception:  # noqa: BLE001 - a frame must never crash the loop
            stats["bad_frame"] += 1

    def _collect(self, b: _Bus, deadline: float) -> None:
        """Receive until this cycle's frames are in or `deadline`, then drain the rest."""
        bus = b.bus
        if bus is None:
            return
        pending, dispatch, clock = b.pending, self._dispatch, time.perf_counter
        try:
            while pending:
                remaining = deadline - clock()
                if remaining <= 0.0:
                    break
                msg = bus.recv(remaining)
                if msg is None:
                    break
                dispatch(b, msg)
                pending = b.pending
            while (msg := bus.recv(0.0)) is not None:
                dispatch(b, msg)
        except Exception as e:  # noqa: BLE001 - a dead bus is a bus error
            self.stats["recv_errors"] += 1
            self._latch(CanBackendError(f"CAN bus {b.name!r}: receive failed: "
                                        f"{type(e).__name__}: {e}",
                                        status=Status.PROTECTIVE_STOP, bus=b.name,
                                        reason=Reason.BUS_ERROR))

    def _heartbeat(self, b: _Bus, force: bool = False) -> None:
        now = time.monotonic()
        b.hb_tick += 1
        if force or b.hb_tick >= self.hb_ticks or now - b.hb_wall >= self.hb_wall_s:
            b.hb_tick = 0
            b.hb_wall = now
            self._send(b, b.hb_msg)  # type: ignore[arg-type]

    # ------------------------------------------------------------------ write
    def _write(self, tau: np.ndarray, brake: bool) -> None:
        self._cycle(tau, brake, None)

    def _write_local(self, tau: np.ndarray, kp: np.ndarray, kd: np.ndarray) -> None:
        """`_write` with the brake released and local joint gains on the AK motors
        (`_Motor.command_local`); CiA 402 drives get their torque as always."""
        self._cycle(tau, False, (kp.tolist(), kd.tolist()))

    def _cycle(self, tau: np.ndarray, brake: bool,
               gains: tuple[list[float], list[float]] | None) -> None:
        n = self.robot.nv
        try:
            tl = [float(x) for x in tau]
        except (TypeError, ValueError):
            tl = []
        if len(tl) != n or not math.isfinite(sum(tl)):
            self.stats["nonfinite_torque"] += 1
            tl, brake = [0.0] * n, True
        latched = self._fault is not None
        if latched:
            tl, brake = [0.0] * n, True
        if brake:
            gains = None
        elif gains is not None:
            self.stats["local_gain_cycles"] += 1
        cw = CW_SWITCH_ON if brake else CW_ENABLE
        self._syncs += 1
        send = self._send
        for b in self.buses:
            if b.bus is None:
                continue
            b.sync_count += 1
            sc = b.sync_count
            pending = set()
            for d in b.drives:
                if d.cw != cw:
                    d.cw, d.cw_sync = cw, sc
                pm = 0 if brake else _pm(d, tl[d.joint.index])
                _RPDO.pack_into(d.rpdo.data, 0, cw, pm)
                send(b, d.rpdo)
                pending.add(d.tpdo1_cob)
                if d.vel_next == sc:
                    pending.add(d.tpdo2_cob)
            for m in b.motors:
                i = m.joint.index
                if brake:
                    m.cmd.data[:] = m.command_hold()
                elif gains is None:
                    m.hold_p = None
                    m.cmd.data[:] = m.command(tl[i])
                else:
                    m.hold_p = None
                    m.cmd.data[:] = m.command_local(tl[i], gains[0][i], gains[1][i])
                send(b, m.cmd)
                pending.add(_AK_KEY | m.joint.node_id)
            for s in b.sensors:
                pending.add(s.cfg.cob_id)
            if b.canopen:
                send(b, b.sync_msg)
                self._heartbeat(b)
            b.pending = pending
        if not latched and self._fault is not None:
            self._raise()

    # ------------------------------------------------------------------- read
    def _read(self) -> Sensors:
        if self._fault is not None:
            for b in self.buses:
                b.pending.clear()
                self._collect(b, 0.0)  # drain
            self._raise()
        deadline = time.perf_counter() + self.read_timeout_s
        for b in self.buses:
            self._collect(b, deadline)
        self._check()
        if self._fault is not None:
            self._raise()
        n = self.robot.nv
        q, v = [0.0] * n, [0.0] * n
        alpha = self.alpha
        for d in self._drives:
            if d.fb_sync != d.used_sync:
                q_new = d.joint.zero_offset_rad + d.counts * d.rad_per_count
                if d.vel_sync == d.fb_sync:
                    d.v = d.vel_counts * d.rad_per_count
                elif d.used_sync >= 0:
                    raw = (q_new - d.q) / ((d.fb_sync - d.used_sync) * self.period_s)
                    d.v += alpha * (raw - d.v)
                d.q, d.used_sync = q_new, d.fb_sync
                d.tau = d.torque_pm / d.pm_per_nm
            i = d.joint.index
            q[i], v[i] = d.q, d.v
            self.tau_actual[i] = d.tau
        for m in self._motors:
            if m.fb_sync != m.used_sync:
                j = m.joint
                m.q = j.zero_offset_rad + j.direction * m.p / j.gear_ratio
                m.v = j.direction * m.vel / j.gear_ratio
                m.tau = j.direction * j.gear_ratio * m.t
                m.used_sync = m.fb_sync
            i = m.joint.index
            q[i], v[i] = m.q, m.v
            self.tau_actual[i] = m.tau
        force, grip, grip_n = np.zeros(3), 0.0, 0.0
        fs = self._sensor_nodes.get("force")
        if fs is not None and fs.values:
            force = np.array([c * k for c, k in zip(fs.values, fs.cfg.scale_n_per_count,
                                                    strict=True)])
        gs = self._sensor_nodes.get("grip")
        if gs is not None and gs.values:
            grip_n = gs.values[0] * gs.cfg.scale_n_per_count[0]
            grip = min(1.0, max(0.0, grip_n / self.config.grip_full_scale_n))
        return Sensors(np.array(q), np.array(v), force, grip, grip_n, None)

    def _check(self) -> None:
        """Turn this cycle's supervision results into the first stop, latched."""
        if self._fault is not None:
            return
        for b in self.buses:
            if b.error_frame is not None:
                f = b.error_frame
                self._latch(CanBackendError(
                    f"CAN bus {b.name!r}: error frame received (id 0x{f.arbitration_id:X}, "
                    f"data {bytes(f.data).hex() or '-'}): bus error / bus-off",
                    status=Status.PROTECTIVE_STOP, bus=b.name, reason=Reason.BUS_ERROR))
                return
        for b in self.buses:
            for d in b.drives:
                if d.fb_sync >= 0 and not d.status & SW_VOLTAGE_ENABLED:
                    emcy = "".join(f"; EMCY 0x{c:04X} from node {n}" for n, c, _ in b.emcy)
                    self._latch(CanBackendError(
                        f"CAN bus {b.name!r}: motor power cut (hard-wired emergency stop?): "
                        f"{d.label} statusword 0x{d.status:04X} shows voltage disabled "
                        f"({state_name(d.status)}){emcy}",
                        status=Status.PROTECTIVE_STOP, bus=b.name,
                        node_id=d.joint.node_id, reason=Reason.POWER_CUT))
                    return
        for b in self.buses:
            if b.emcy:
                node, code, reg = b.emcy[0]
                self.stats["emcy_faults"] += 1
                self._latch(CanBackendError(
                    f"CAN bus {b.name!r}: EMCY 0x{code:04X} (error register 0x{reg:02X}) from "
                    f"node {node}{self._joint_of(b, node)}",
                    status=Status.FAULT, detail=code, bus=b.name, node_id=node, code=code,
                    reason=Reason.DRIVE_FAULT))
                return
            if b.nmt_bad:
                node, state = b.nmt_bad[0]
                self._latch(CanBackendError(
                    f"CAN bus {b.name!r}: node {node}{self._joint_of(b, node)} reports NMT "
                    f"state {NMT_STATE_NAMES.get(state, hex(state))} (reset or stopped?)",
                    status=Status.FAULT, detail=node, bus=b.name, node_id=node,
                    reason=Reason.DRIVE_STATE))
                return
        for b in self.buses:
            sc = b.sync_count
            for d in b.drives:
                if d.fb_sync != sc:
                    continue
                sw = d.status
                enabled = sw & _OE_MASK == _OE_BITS
                switched_on = sw & _SO_MASK == _SO_BITS
                in_grace = sc - d.cw_sync <= self.grace_syncs
                ok = (enabled or (switched_on and in_grace)) if d.cw == CW_ENABLE else \
                    (switched_on or (enabled and in_grace))
                if not ok:
                    want = "OPERATION ENABLED" if d.cw == CW_ENABLE else "SWITCHED ON (braked)"
                    self._latch(CanBackendError(
                        f"CAN bus {b.name!r}: {d.label} left {want}: now "
                        f"{state_name(sw)} (statusword 0x{sw:04X})",
                        status=Status.FAULT, detail=sw, bus=b.name, node_id=d.joint.node_id,
                        reason=Reason.DRIVE_STATE))
                    return
        # every bus's silent nodes are named in the one stop: a supply cut silences the
        # drives of every bus at once
        lost = [x for b in self.buses if (x := self._check_ages(b)) is not None]
        if lost:
            err, _ = lost[0]
            if len(lost) > 1:
                also = "; ".join(f"bus {e.bus!r}: {label}" for e, label in lost[1:])
                err = CanBackendError(f"{err}; also silent on {also}", status=err.status,
                                      detail=err.detail, bus=err.bus, node_id=err.node_id)
            self._latch(err)

    def _check_ages(self, b: _Bus) -> tuple[CanBackendError, str] | None:
        """The feedback-lost stop of bus `b` and the silent nodes it names, if it has
        one this cycle."""
        sc = b.sync_count
        late = [n for n in (*b.drives, *b.motors, *b.sensors) if n.fb_sync != sc]
        if not late:  # the every-tick case: nothing more to do
            return None
        limit = self.timeout_periods
        self.stats["stale_reads"] += 1
        worst = min(late, key=lambda n: n.fb_sync)
        age = sc - worst.fb_sync
        if age < limit and not self.lockstep:
            return None
        # every silent node is named (the worst first): a supply cut or an unplugged
        # bus silences several at once, which one node's name would hide
        label = ", ".join(n.label for n in (worst, *(n for n in late if n is not worst)))
        if isinstance(worst, _Sensor):
            nid, what = worst.cfg.node_id, "TPDO"
        else:
            nid, what = worst.joint.node_id, ("TPDO1" if isinstance(worst, _Drive) else "reply")
        waited = self.read_timeout_s * 1e3
        how = (f"not there {waited:.1f} ms after SYNC {sc} (lockstep)" if self.lockstep
               else f"{age} servo periods old ({age * self.period_s * 1e3:.1f} ms; limit "
                    f"{limit})")
        silent_ak = b.motors and sum(isinstance(n, _Motor) for n in late) == len(b.motors)
        silent_cia = b.drives and sum(isinstance(n, _Drive) for n in late) == len(b.drives)
        hint = ("; every AK motor on the bus is silent: motor power cut (hard-wired "
                "emergency stop?) or bus disconnected" if silent_ak and len(b.motors) > 1
                else "; every drive on the bus is silent: drive supply cut (power cut?) "
                "or bus disconnected" if silent_cia and len(b.drives) > 1 else "")
        return CanBackendError(
            f"CAN bus {b.name!r}: feedback lost from {label}: last {what} {how}{hint}",
            status=Status.PROTECTIVE_STOP, detail=float(age), bus=b.name, node_id=nid), label

    @staticmethod
    def _joint_of(b: _Bus, node: int) -> str:
        for d in (*b.drives, *b.motors):
            if d.joint.node_id == node:
                return f" ({d.joint.name})"
        for s in b.sensors:
            if s.cfg.node_id == node:
                return f" ({s.cfg.kind} sensor)"
        return ""

    # ------------------------------------------------------------------ close
    def _close(self) -> None:
        for b in self.buses:
            bus = b.bus
            if bus is None:
                continue
            try:
                if b.drives:
                    for d in b.drives:
                        _RPDO.pack_into(d.rpdo.data, 0, CW_DISABLE_VOLTAGE, 0)
                        self._quiet_send(bus, d.rpdo)
                    self._quiet_send(bus, b.sync_msg)
                    for d in b.drives:
                        self._quiet_send(bus, can.Message(
                            arbitration_id=0x000, data=bytes((NMT_RESET_COMM, d.joint.node_id)),
                            is_extended_id=False))
                for s in b.sensors:
                    self._quiet_send(bus, can.Message(
                        arbitration_id=0x000, data=bytes((NMT_ENTER_PREOP, s.cfg.node_id)),
                        is_extended_id=False))
                for m in b.motors:
                    self._quiet_send(bus, can.Message(arbitration_id=m.joint.node_id,
                                                      data=mit.EXIT_MOTOR_MODE,
                                                      is_extended_id=False))
            finally:
                net, b.network = b.network, None
                if net is not None:
                    try:
                        if net.notifier is not None:
                            net.notifier.stop(1.0)
                        for d in b.drives:
                            if d.node is not None and d.node.id in net:
                                del net[d.node.id]
                    except Exception:  # noqa: BLE001 - closing must not raise
                        self.stats["close_errors"] += 1
                    net.bus = None
                for d in b.drives:
                    d.node = None
                b.bus = None
                try:
                    bus.shutdown()
                except Exception:  # noqa: BLE001
                    self.stats["close_errors"] += 1

    def _quiet_send(self, bus: can.BusABC, msg: can.Message) -> None:
        try:
            bus.send(msg)
            self.stats["frames_out"] += 1
        except Exception:  # noqa: BLE001 - closing after a bus error must not raise
            self.stats["close_errors"] += 1
