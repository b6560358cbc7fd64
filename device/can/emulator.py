"""Drive emulators on python-can's `virtual` bus, backed by the simulated robot.

This module owns the *device side* of the CAN path: CANopen CiA 402 servo drives and
T-Motor AK motors in MIT mode, one per joint of a robot, answering on a python-can
`virtual` channel exactly as the protocols say, with `device.sim.SimBackend` as the
plant. The master (`device.can.master`) or any generic CANopen master (the `canopen`
package's `BaseNode402` with `assets/can/emulated_cia402.eds`) talks to it as to real
hardware. Nothing happens at import time; `run_emulator(...)` builds and starts it.

**Threading.** All drives of one emulator are served by ONE background thread (one
`can.Bus`, one receive loop, drives dispatched by CAN id): a Notifier or thread per drive
was measured to overrun a 1 kHz cycle on 2 cores. The public methods of `Emulator` are
thread-safe (one lock, held while a frame is handled). An exception in the thread ends
it and is re-raised by `run_emulator` on exit; malformed frames never raise — they are
counted in `Emulator.stats` and ignored.

**Time (lockstep with the master).** The plant advances only when the master's traffic
says so; wall-clock time drives only the protocol timers (heartbeats, timeouts).

- `cia402`: every SYNC frame (COB-ID 0x1005, default 0x080) is one plant step of `dt_s`:
  (1) each drive in NMT OPERATIONAL applies the synchronous RPDOs (transmission type
  0–240) received since the previous SYNC — the newest of each PDO wins, earlier RPDO
  data stay in force; (2) the plant is stepped once with every joint's torque; (3) each
  drive in NMT OPERATIONAL sends its synchronous TPDOs (type 1–240: every n-th SYNC; 0:
  at a SYNC when the mapped values changed), carrying the state after the step — in
  every CiA 402 state, so the statusword is always visible. Asynchronous RPDOs (254/255)
  apply on reception; asynchronous TPDOs (254/255) are sent when their values change
  (checked at each SYNC, state change and timer poll), at most once per inhibit time,
  and on their event timer. With drives on several channels, (2) waits until every one
  of those channels has had its SYNC (each channel's RPDOs apply at its own SYNC), and
  (3) follows the step on every channel.
- `ak_mit`: there is no SYNC. The plant is stepped once every motor (on whichever
  channel) has received a command frame since the last step; the torque of each motor
  is the law evaluated at the state before the step and held over it (zero-order hold).
  After the step every motor sends one 6-byte reply per command received since the
  last step (state after the step), as the firmware answers each command.
- A step still waiting `STEP_TIMEOUT_S` (0.5 s wall clock) after its first SYNC or
  command happens without the channels or motors that stay silent (for a master that
  drives only some of them).

**Channels.** `channel` is one python-can virtual channel for every drive, or one per
joint (a robot whose drives sit on several buses). The emulator's buses share one
receive queue, so one thread serves all channels in the order frames were sent
(`_open_buses`); a node answers on its own channel and NMT, SYNC and heartbeats act on
the nodes of the channel they arrive on. Node ids are distinct across channels. AK
channels carry only AK motors (their replies use CAN id 0, CANopen's NMT).

**Sensor nodes** (`SensorSpec`, `SensorNode`): the handle's 3-axis force sensor and the
grip sensor as CANopen devices on a CANopen channel (with drives or alone): boot-up, NMT
slave, one pre-mapped synchronous TPDO of INT16 counts (the plant's reading after the
latest step ÷ the scale, rounded, saturating at ±32767 and counted) on each SYNC while
OPERATIONAL, a minimal SDO server (0x1000 = 0x194, CiA 404; 0x1001; 0x1018:1). A SYNC on
a sensor-only channel while a step waits for another channel's SYNC is answered after
that step; otherwise with the latest step's state (the master sends the drive buses'
SYNCs first, so its sensors sample the state its drives just reported).

**CiA 402 drive** (node id 1..127): NMT slave (0x000: start 0x01, stop 0x02, pre-op
0x80, reset node 0x81, reset communication 0x82; boot-up 0x700+id [0x00] at start and
after each reset, then PRE-OPERATIONAL); SDO server on 0x600+id → 0x580+id, expedited and
segmented upload and download (block transfer is refused with 0x05040001), aborts
0x06020000 no object, 0x06090011 no sub-index, 0x06010002 read-only, 0x06010001
write-only, 0x06070012/13 length too high/low, 0x06090031/32 above/below the EDS limits,
0x06090030 invalid value, 0x06040041 not mappable, 0x06040042 PDO length exceeded,
0x06040043 incompatible parameter (e.g. two heartbeat consumers of one node), 0x05030000
toggle bit, 0x05040001 unknown command. PDOs are configured by SDO as CiA 301 says (and
canopen's `PdoMap.save()` does): the COB-ID (0x14xx/0x18xx:1) changes only while bit 31
marks the PDO invalid, its mapping only while invalid and after writing count 0, and a
PDO is enabled only with a non-empty mapping on a non-restricted 11-bit id (else
0x06090030, as CANopenNode); RPDOs map the "rww" objects (0x6040, 0x6060, 0x6071,
0x6072), TPDOs the readable non-"rww" ones. No SDO, PDO or EMCY in NMT STOPPED. The object
dictionary is the EDS file itself (`EDS_PATH`, loaded at start), plus per-joint values
from the motor configuration. Units:

- 0x6064 position actual [inc]: encoder increments at the motor,
  ``direction·gear·q·cpr/(2π) + zero_offset_counts`` (0x608F:1 = cpr, 0x6091 = gear,
  0x607E = polarity 0xC0 for direction −1, 0x607C = zero offset); wraps as INT32.
- 0x606C velocity actual [inc/s] (not rpm as maxon: 1 rpm is 0.1 rad/s, too coarse for
  haptic damping), ``direction·gear·v·cpr/(2π)``, saturating at INT32.
- 0x6071 target / 0x6077 actual torque [‰ of 0x6076], 0x6076 motor rated torque [mN·m],
  joint torque ``τ = direction·gear·‰/1000·0x6076/1000`` [N·m]; the target is clamped to
  ±0x6072 max torque [‰] (default 1000, statusword bit 11 "internal limit" while it
  clamps). 0x6077 is the torque applied over the last step (0 when not applied).
- 0x6060 modes of operation: 0 (no mode) and 10 (CST) only; another value by SDO is
  aborted with 0x06090030, by RPDO it is ignored (0x6061 stays). Default 0.

The CiA 402 state machine is complete (not ready → switch on disabled → ready to switch
on → switched on → operation enabled; quick stop active; fault reaction active → fault;
fault reset on a rising edge of controlword bit 7; "switch on + enable operation" 0x0F
from ready to switch on does transitions 3 and 4). The statusword has bits 0–6 as
CiA 402, bit 4 "voltage enabled" whenever motor power is on, bit 9 remote, bit 11
internal limit, bit 12 "drive follows the command value" while the torque is applied.
Torque is applied only in OPERATION ENABLED with mode 10 and motor power on; otherwise
the joint gets zero torque and its brake. Quick stop (0x605A): 0 → switch on disabled at
once; 1, 2 → brake, switch on disabled when the joint has stopped (|v| < 0.01 rad/s);
5, 6 (default 6) → brake and stay in quick stop active (0x0F resumes, transition 16);
other codes are refused (0x06090030). A drive-initiated transition (abort-connection
action, quick-stop completion, power cut) latches the controlword: the value that was
being sent is ignored until the master sends a different one, so a controlword of 0x0F
repeated by a synchronous RPDO cannot re-enable the drive behind the master's back.

Error control: heartbeat producer (0x1017 [ms], default 0 = off) on 0x700+id with the
NMT state (0x04 stopped, 0x05 operational, 0x7F pre-operational); heartbeat consumer
0x1016:1..2 (bits 23–16 node id, 15–0 time [ms]). As CiA 301 says, monitoring of a node
starts with its first heartbeat; when it then stays silent longer than its time, the
drive sends EMCY 0x8130 and takes the 0x6007 abort-connection action (0 none, 1 fault —
the default —, 2 disable voltage, 3 quick stop); the same action follows NMT stop and
reset communication while in operation enabled (CiA 402). With action 1 the fault stays
until a fault reset; otherwise the communication error bit is cleared (EMCY 0x0000)
when the heartbeat returns. EMCY producer on 0x1014 (0x080+id): ``u16 code, u8 error
register (0x1001), 5 zero bytes``; 0x0000 with register 0 after a fault reset.
`Emulator.inject_emcy(node_id, code)` raises a drive fault with that code (error
register bit by code class: 0x2xxx current, 0x3xxx voltage, 0x4xxx temperature, 0x8xxx
communication, 0xFFxx manufacturer; bit 0 always). Not implemented: 0x1029 (the NMT state
never changes on errors), SYNC-loss monitoring (0x1006 is stored only), RPDO deadline
monitoring (0x14xx has no event timer), the error history 0x1003, RTR, LSS. A malformed
frame is only counted: a PDO of the wrong length sends no EMCY 0x8210.

**AK motor in MIT mode** (CAN id = node id, 11-bit): enter/exit motor mode and set zero
special frames; an 8-byte command (`device.can.mit`) sets p_d, v_d, kp, kd, τ_ff; the
motor's torque is ``τ_m = kp(p_d − p_m) + kd(v_d − v_m) + τ_ff`` clamped to the model's
±t_max, in the motor's frame at its output shaft (p_m = direction·gear·q + zero, kp
[N·m/rad] and kd [N·m·s/rad] there, as the firmware), and the joint gets direction·gear·τ_m.
The 6-byte reply ``[id][p][v][i]`` is sent on CAN id `MIT_MASTER_ID` (0, the firmware's
CAN_MASTER), its current field carrying the torque τ_m [N·m] (the firmware sends
i_q·K_t, the same thing through its torque constant). Replies only in motor mode (a
command outside motor mode is ignored and unanswered; enter and set-zero are answered
at once, exit is not). Entering or leaving motor mode zeroes the gains (limp). If no frame
arrives for `can_timeout_s` (default 0.1 s, 0 = never), kp, kd and τ_ff are zeroed as
the firmware does — limp, not braked — until the next command.

**Motor power** (`Emulator.power_cut()`, the hard-wired e-stop): every joint is braked
with zero torque; CiA 402 drives (logic power stays) go to switch on disabled with bit 4
cleared, report torque actual 0 and refuse to switch on until `power_restore()`; AK
motors go dark (no replies; frames still advance time) and come back in rest mode.

**Drive supply cut** (`Emulator.supply_cut(node_ids)`, `supply_restore(node_ids)`; every
drive by default): the drives lose their supply, logic and motor power both. An unpowered
drive is dark — it neither answers nor sends anything (no TPDO, heartbeat, EMCY or SDO;
NMT commands are lost) — and its joint gets zero torque and its brake, as with
`power_cut()`. When the supply returns it boots as from power-on: boot-up message, NMT
PRE-OPERATIONAL, every object at its EDS default (PDO mapping, heartbeat consumer and
producer, 0x6060 mode 0; CiA 402 NOT READY → SWITCH ON DISABLED), so no RPDO reaches it
and it cannot be enabled before a master configures it again. An AK motor comes back in
rest mode (out of motor mode: it ignores commands until ENTER_MOTOR_MODE).

**Bus-off** (`Emulator.bus_off(channel)`, `bus_restore(channel)`): the channel stops
carrying frames, as a bus whose every node went bus-off (a short between CAN_H and CAN_L,
a transceiver stuck dominant): the emulated nodes on it neither receive nor send, and the
master's side gets the one error frame its own controller reports (CAN id 0x040, the
class bit of socketcan's CAN_ERR_BUSOFF). A CiA 402 drive finds out at its next
transmission attempt (its heartbeat, every 0x1017) and takes its 0x6007 abort-connection
action (CiA 402 lists bus-off among its causes; default 1: fault, zero torque, brake);
until then it keeps applying its last target torque, as a real CST drive that gets no
SYNC does. An AK motor gets no commands and goes limp at its CAN timeout. The plant keeps
stepping once per master cycle on the channels still carrying traffic (lockstep waits
only for those; with no drive channel left, each SYNC on a sensor channel is a step).

Per-joint motor values come from `config` (see `MotorConfig` and `motor_configs`), the
same values the master must use. Defaults: gear 1, 65536 increments per revolution,
rated torque = the joint's tau_max / gear (so 1000 ‰ = tau_max), direction +1, zero
offset 0, AK80-9, CAN timeout 0.1 s. With gear 1 an AK80-9 gives at most 18 N·m at a
joint (the robots' tau_max are 15–100 N·m): set `gear_ratio` for a real transmission.
"""

from __future__ import annotations

import contextlib
import functools
import math
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from fractions import Fraction
from pathlib import Path
from typing import Any

import can
import numpy as np

from device.backend import BackendError, HumanInput
from device.can.cia402 import (
    FAULT,
    FAULT_REACTION_ACTIVE,
    MODE_CST,
    MODE_NONE,
    NMT_BOOT,
    NMT_ENTER_PREOP,
    NMT_OPERATIONAL,
    NMT_PREOP,
    NMT_RESET_COMM,
    NMT_RESET_NODE,
    NMT_START,
    NMT_STOP,
    NMT_STOPPED,
    NOT_READY,
    OPERATION_ENABLED,
    QUICK_STOP_ACTIVE,
    READY_TO_SWITCH_ON,
    STATE_NAMES,
    STATUS_BITS,
    SW_FOLLOWS,
    SW_INTERNAL_LIMIT,
    SW_REMOTE,
    SW_VOLTAGE_ENABLED,
    SWITCH_ON_DISABLED,
    SWITCHED_ON,
)
from device.can.mit import REPLY_CAN_ID
from device.robots.base import Robot
from device.sim.simulator import SimBackend

__all__ = [
    "EDS_PATH", "MIT_MASTER_ID", "PROTOCOLS", "Emulator", "EmulatedPlant", "EmulatorStats",
    "MotorConfig", "SensorNode", "SensorSpec", "motor_configs", "run_emulator",
]

#: The EDS describing (and defining) the emulated CiA 402 drive's object dictionary.
EDS_PATH = Path(__file__).resolve().parents[2] / "assets" / "can" / "emulated_cia402.eds"
PROTOCOLS = ("cia402", "ak_mit")
#: CAN id the AK motors reply on (the firmware's CAN_MASTER, default 0).
MIT_MASTER_ID = REPLY_CAN_ID
#: Wall time [s] after a step's first SYNC (several channels) or first AK command after
#: which the plant steps without the channels or motors still missing. Only a master that
#: leaves some out needs it; for one that was merely descheduled between its frames, an
#: early step would silently run the plant one step ahead of it, so this is 3 × the
#: longest stall measured on a loaded 2-core machine (146 ms) and above the master's
#: lockstep feedback wait (0.2 s), which stops on a channel that is really gone.
STEP_TIMEOUT_S = 0.5
#: The CAN id of the error frame a controller reports bus-off with (socketcan's
#: CAN_ERR_BUSOFF class bit; python-can keeps it as the error frame's id).
CAN_ERR_BUSOFF = 0x040
#: Longest the thread sleeps in recv before re-checking its stop flag [s].
_IDLE_S = 0.02
#: Most frames handled in a row before the timers run.
_DRAIN_MAX = 256
#: Send timeout towards a full receive queue [s]; a dropped frame is counted.
_SEND_TIMEOUT_S = 0.05
#: Longest segmented SDO download accepted [bytes] (no object here is longer).
_SDO_MAX_BYTES = 256
#: A quick stop with option 1/2 completes below this joint speed [rad/s].
_STOPPED_RAD_S = 0.01


# SDO abort codes (CiA 301).
ABORT_TOGGLE = 0x05030000
ABORT_COMMAND = 0x05040001
ABORT_OUT_OF_MEMORY = 0x05040005
ABORT_WRITE_ONLY = 0x06010001
ABORT_READ_ONLY = 0x06010002
ABORT_NO_OBJECT = 0x06020000
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_LENGTH = 0x06040042
ABORT_INCOMPATIBLE = 0x06040043
ABORT_LENGTH_MISMATCH = 0x06070010
ABORT_LENGTH_HIGH = 0x06070012
ABORT_LENGTH_LOW = 0x06070013
ABORT_NO_SUBINDEX = 0x06090011
ABORT_INVALID_VALUE = 0x06090030
ABORT_VALUE_HIGH = 0x06090031
ABORT_VALUE_LOW = 0x06090032

# EMCY codes.
EMCY_RESET = 0x0000
EMCY_COMMUNICATION = 0x8100
EMCY_HEARTBEAT = 0x8130
EMCY_BUS_OFF_RECOVERED = 0x8140
#: The drive faults a test or `--inject emcy:CODE` may raise (`Emulator.inject_emcy`):
#: the CiA 301 / CiA 402 EMCY codes this package already names (REFERENCES.md "## CAN",
#: the emulator's own, and the drive faults its tests use).
EMCY_CODES: dict[int, str] = {
    0x2310: "continuous over-current",
    0x4310: "excess temperature, drive",
    0x8100: "communication error",
    0x8120: "CAN in error passive mode",
    0x8130: "heartbeat or life guard error",
    0x8140: "recovered from bus-off",
    0x8250: "RPDO timeout",
}

# NMT, CiA 402 states, statusword bits and modes: device.can.cia402.
_QUICK_STOP_OPTIONS = (0, 1, 2, 5, 6)

_TWO_PI = 2.0 * math.pi
_INT16 = (-(1 << 15), (1 << 15) - 1)
_INT32 = (-(1 << 31), (1 << 31) - 1)


def _clamp_int(x: float, lo_hi: tuple[int, int]) -> int:
    return int(min(max(round(x), lo_hi[0]), lo_hi[1]))


def _wrap_int32(x: int) -> int:
    return ((x + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)


# ===================================================================== configuration
@dataclass(frozen=True)
class MotorConfig:
    """One joint's drive train, shared by emulator and master.

    - `gear_ratio`: motor revolutions per joint revolution (> 0).
    - `counts_per_rev`: encoder increments per motor revolution (CiA 402, 0x608F:1).
    - `rated_torque_nm`: motor rated torque [N·m] (0x6076, stored in mN·m); None: the
      joint's tau_max / gear_ratio, resolved by `motor_configs`.
    - `direction`: +1 if the motor turns with the joint, −1 against (position, velocity
      and torque all flip).
    - `zero_offset_counts`: CiA 402 position actual at q = 0 [inc] (0x607C).
    - `zero_offset_rad`: AK motor position at q = 0 [rad] until a set-zero frame.
    - `ak_model`: "AK80-6" or "AK80-9" (`device.can.mit.AK_MODELS`).
    - `can_timeout_s`: AK CAN timeout [s]; 0 disables it.
    """

    gear_ratio: float = 1.0
    counts_per_rev: int = 65536
    rated_torque_nm: float | None = None
    direction: int = 1
    zero_offset_counts: int = 0
    zero_offset_rad: float = 0.0
    ak_model: str = "AK80-9"
    can_timeout_s: float = 0.1

    def __post_init__(self) -> None:
        from device.can.mit import AK_MODELS

        if not (math.isfinite(self.gear_ratio) and self.gear_ratio > 0):
            raise ValueError(f"gear_ratio must be finite and > 0, got {self.gear_ratio!r}")
        if not (isinstance(self.counts_per_rev, int) and 1 <= self.counts_per_rev < 1 << 32):
            raise ValueError(f"counts_per_rev must be an integer in 1..2^32-1, "
                             f"got {self.counts_per_rev!r}")
        if self.rated_torque_nm is not None and not (
                math.isfinite(self.rated_torque_nm) and 0 < self.rated_torque_nm < 4.2e6):
            raise ValueError(f"rated_torque_nm must be finite and > 0, got "
                             f"{self.rated_torque_nm!r}")
        if self.direction not in (1, -1):
            raise ValueError(f"direction must be +1 or -1, got {self.direction!r}")
        if not (isinstance(self.zero_offset_counts, int)
                and _INT32[0] <= self.zero_offset_counts <= _INT32[1]):
            raise ValueError(f"zero_offset_counts must be an INT32, got "
                             f"{self.zero_offset_counts!r}")
        if not math.isfinite(self.zero_offset_rad):
            raise ValueError(f"zero_offset_rad must be finite, got {self.zero_offset_rad!r}")
        if self.ak_model not in AK_MODELS:
            raise ValueError(f"unknown ak_model {self.ak_model!r}; known: "
                             f"{', '.join(AK_MODELS)}")
        if not (math.isfinite(self.can_timeout_s) and self.can_timeout_s >= 0):
            raise ValueError(f"can_timeout_s must be finite and >= 0, got "
                             f"{self.can_timeout_s!r}")

    # ------------------------------------------------------------ CiA 402 units
    @property
    def rated_torque_mnm(self) -> int:
        """0x6076 [mN·m] (needs a resolved config, see `motor_configs`)."""
        if self.rated_torque_nm is None:
            raise ValueError("rated_torque_nm is unresolved; use motor_configs()")
        return max(1, round(self.rated_torque_nm * 1000.0))

    @property
    def _motor_per_joint(self) -> float:
        return self.direction * self.gear_ratio

    def counts(self, q_rad: float) -> int:
        """0x6064 position actual [inc] at joint angle `q_rad` (wrapping as INT32)."""
        x = self._motor_per_joint * q_rad * self.counts_per_rev / _TWO_PI
        return _wrap_int32(round(x) + self.zero_offset_counts)

    def joint_rad(self, counts: int) -> float:
        """Joint angle [rad] of a position actual value (no unwrapping)."""
        return (counts - self.zero_offset_counts) * _TWO_PI / (
            self.counts_per_rev * self._motor_per_joint)

    def counts_per_s(self, v_rad_s: float) -> int:
        """0x606C velocity actual [inc/s] at joint speed `v_rad_s` (saturating)."""
        return _clamp_int(self._motor_per_joint * v_rad_s * self.counts_per_rev / _TWO_PI,
                          _INT32)

    def joint_rad_s(self, counts_per_s: int) -> float:
        """Joint speed [rad/s] of a velocity actual value."""
        return counts_per_s * _TWO_PI / (self.counts_per_rev * self._motor_per_joint)

    def per_mille(self, tau_joint_nm: float) -> int:
        """0x6071 target torque [‰ of 0x6076] for joint torque `tau_joint_nm` (saturating
        at INT16)."""
        tau_motor = tau_joint_nm / self._motor_per_joint
        return _clamp_int(tau_motor * 1e6 / self.rated_torque_mnm, _INT16)

    def joint_torque_nm(self, per_mille: int) -> float:
        """Joint torque [N·m] of a torque value [‰ of 0x6076]."""
        return self._motor_per_joint * per_mille * self.rated_torque_mnm * 1e-6

    # ------------------------------------------------------------ AK MIT units
    def motor_rad(self, q_rad: float, zero_rad: float | None = None) -> float:
        """AK position [rad] at joint angle `q_rad`."""
        return self._motor_per_joint * q_rad + (self.zero_offset_rad if zero_rad is None
                                                 else zero_rad)

    def motor_rad_s(self, v_rad_s: float) -> float:
        """AK velocity [rad/s] at joint speed `v_rad_s`."""
        return self._motor_per_joint * v_rad_s

    def joint_torque_from_motor(self, tau_motor_nm: float) -> float:
        """Joint torque [N·m] of a motor (AK output) torque."""
        return self._motor_per_joint * tau_motor_nm


_FIELD_NAMES = {f.name for f in fields(MotorConfig)}
_ALIASES = {"gear": "gear_ratio", "model": "ak_model", "encoder_counts_per_rev": "counts_per_rev"}
_CONTAINER_KEYS = ("motors", "joints", "drives")


def _entry_fields(entry: Any, where: str) -> dict[str, Any]:
    """The MotorConfig fields given by one entry: a MotorConfig, a mapping of field names
    (unknown keys are an error), or an object whose attributes of those names are read."""
    if isinstance(entry, MotorConfig):
        return {f.name: getattr(entry, f.name) for f in fields(MotorConfig)}
    out: dict[str, Any] = {}
    if isinstance(entry, Mapping):
        for key, value in entry.items():
            name = _ALIASES.get(key, key)
            if name not in _FIELD_NAMES:
                raise ValueError(f"{where}: unknown motor setting {key!r}; known: "
                                 f"{', '.join(sorted(_FIELD_NAMES))}")
            out[name] = value
        return out
    for name in (*_FIELD_NAMES, *_ALIASES):
        if hasattr(entry, name):
            out[_ALIASES.get(name, name)] = getattr(entry, name)
    return out


def motor_configs(robot: Robot, config: Any = None,
                  node_ids: Sequence[int] | None = None) -> list[MotorConfig]:
    """Resolve `config` into one `MotorConfig` per joint of `robot` (rated torque filled
    in). `config` may be None (defaults), a MotorConfig or mapping/object of settings
    for every joint, a sequence with one entry per joint, a mapping {node_id: entry}, or
    a mapping/object with such a sequence under "motors", "joints" or "drives"."""
    n = robot.nv
    ids = list(range(1, n + 1)) if node_ids is None else list(node_ids)
    entries: list[Any]
    if config is None:
        entries = [MotorConfig()] * n
    else:
        inner = None
        for key in _CONTAINER_KEYS:
            if isinstance(config, Mapping) and key in config:
                inner = config[key]
            elif not isinstance(config, Mapping) and hasattr(config, key):
                inner = getattr(config, key)
        if inner is not None:
            config = inner
        if isinstance(config, Mapping) and config and all(isinstance(k, int) for k in config):
            missing = [i for i in ids if i not in config]
            if missing:
                raise ValueError(f"motor config has no entry for node ids {missing}")
            entries = [config[i] for i in ids]
        elif isinstance(config, Sequence) and not isinstance(config, str | bytes):
            if len(config) != n:
                raise ValueError(f"motor config needs {n} entries (one per joint of "
                                 f"{robot.spec.name}), got {len(config)}")
            entries = list(config)
        else:
            entries = [config] * n
    out = []
    for j, entry in enumerate(entries):
        cfg = MotorConfig(**_entry_fields(entry, f"joint {j}"))
        if cfg.rated_torque_nm is None:
            cfg = replace(cfg, rated_torque_nm=float(robot.tau_max[j]) / cfg.gear_ratio)
        out.append(cfg)
    return out


# ========================================================================= the plant
class EmulatedPlant(SimBackend):
    """`SimBackend` with one brake per joint (each emulated drive has its own): a joint
    whose brake engages is held where it was at that moment; a released joint feels no
    brake torque; with every brake engaged on a plant at rest the brakes hold it still
    (`_held_at_rest`). `_write(tau, brake)` (the Backend interface) brakes all or none."""

    def __init__(self, robot: Robot, **options: Any) -> None:
        super().__init__(robot, **options)
        self._holding_full = np.asarray(self.brake_holding, dtype=float).copy()
        self.brake_mask: tuple[bool, ...] = (False,) * robot.nv

    def write_joints(self, tau: np.ndarray | Sequence[float],
                     brake_mask: Sequence[bool]) -> None:
        """Apply joint torques [N·m] and per-joint brakes for one step of `dt_s`."""
        if not self.is_open:
            raise BackendError("EmulatedPlant: write on a closed backend")
        mask = tuple(bool(b) for b in brake_mask)
        if mask != self.brake_mask:
            newly = np.array(mask) & ~np.array(self.brake_mask)
            if newly.any():
                self.brake_anchor = np.where(newly, self.q, self.brake_anchor)
            self.brake_mask = mask
            self.brake = any(mask)
            self.brake_holding = np.where(np.array(mask), self._holding_full, 0.0)
        self.tau_cmd = np.asarray(tau, dtype=float)
        self._tau_cmd_l = self.tau_cmd.tolist()
        if all(mask) and self._held_at_rest():
            self.t += self.dt_s
            return
        h = self.dt_s / self.substeps
        for _ in range(self.substeps):
            self._substep(h)
        self.t += self.dt_s

    def _held_at_rest(self) -> bool:
        """Every brake engaged on a plant at rest where they engaged, and the static load
        (gravity, the hand, the command) within every brake's holding torque: the
        brakes' static friction holds it still, as a real holding brake does (the
        simulator's brake is a 15 Hz spring-damper, which would let the arm sag ~1 mm
        and start the session moving after the drives' braked bring-up cycles)."""
        if self.v.any() or not np.array_equal(self.q, self.brake_anchor):
            return False
        import pinocchio as pin

        load = pin.computeGeneralizedGravity(self.model, self.data, self.q) \
            - self._held_torque(self.q, self.v)
        return bool(np.all(np.abs(load) <= self.brake_holding))

    def _write(self, tau: np.ndarray, brake: bool) -> None:
        self.write_joints(tau, (bool(brake),) * self.robot.nv)


# ==================================================================== statistics
@dataclass
class EmulatorStats:
    """Counters of one emulator (written by its thread only)."""

    frames_in: int = 0
    frames_out: int = 0
    #: malformed or unaddressed frames (wrong length, unknown id, remote/error/FD/29-bit)
    bad_frames: int = 0
    bad_by_reason: Counter = field(default_factory=Counter)
    #: well-formed frames the node's state ignores (PDO outside OPERATIONAL, SDO in
    #: STOPPED, MIT command outside motor mode or without motor power, bad mode by RPDO)
    ignored_frames: int = 0
    #: frames that could not be queued to a receiver within the send timeout
    tx_dropped: int = 0
    #: frames lost on a channel that is bus-off (`Emulator.bus_off`), either way
    bus_off_lost: int = 0
    syncs: int = 0
    plant_steps: int = 0
    sdo_aborts: int = 0
    emcy_sent: int = 0
    #: thread time spent handling frames and timers [s] (for load measurements)
    busy_s: float = 0.0
    #: longest wait of a received frame between its send and its handling [s] (how late
    #: the emulator thread was scheduled; the virtual bus stamps frames with time.time())
    max_rx_delay_s: float = 0.0

    def bad(self, reason: str) -> None:
        self.bad_frames += 1
        self.bad_by_reason[reason] += 1


# ============================================================= object dictionary
_STRUCTS = {0x01: struct.Struct("<?"), 0x02: struct.Struct("<b"), 0x03: struct.Struct("<h"),
            0x04: struct.Struct("<i"), 0x05: struct.Struct("<B"), 0x06: struct.Struct("<H"),
            0x07: struct.Struct("<I"), 0x08: struct.Struct("<f")}
_VISIBLE_STRING = 0x09


@dataclass(frozen=True, slots=True)
class _Entry:
    """One sub-object of the dictionary, as the EDS gives it."""

    index: int
    sub: int
    name: str
    data_type: int
    access: str
    default: Any
    low: int | None
    high: int | None
    pdo_mappable: bool
    st: struct.Struct | None  # None for VISIBLE_STRING

    @property
    def readable(self) -> bool:
        return self.access != "wo"

    @property
    def writable(self) -> bool:
        return self.access in ("rw", "wo", "rww", "rwr")

    @property
    def bits(self) -> int:
        return 8 * self.st.size if self.st is not None else 0

    def encode(self, value: Any) -> bytes:
        if self.st is None:
            return str(value).encode("ascii", errors="replace")
        return self.st.pack(value)


@functools.cache
def _dictionary(path: str, node_id: int) -> dict[int, dict[int, _Entry]]:
    """{index: {sub: _Entry}} from the EDS (canopen's parser, $NODEID resolved)."""
    from canopen import objectdictionary as cod

    od = cod.import_od(path, node_id)
    out: dict[int, dict[int, _Entry]] = {}
    for obj in od.values():
        members = [obj] if isinstance(obj, cod.ODVariable) else list(obj.subindices.values())
        subs: dict[int, _Entry] = {}
        for var in members:
            if var.data_type not in _STRUCTS and var.data_type != _VISIBLE_STRING:
                raise ValueError(f"{path}: 0x{var.index:04X}:{var.subindex} has an "
                                 f"unsupported data type 0x{var.data_type:X}")
            default = var.default
            if default is None:
                default = "" if var.data_type == _VISIBLE_STRING else 0
            subs[var.subindex] = _Entry(var.index, var.subindex, var.name, var.data_type,
                                        var.access_type, default, var.min, var.max,
                                        bool(var.pdo_mappable), _STRUCTS.get(var.data_type))
        out[obj.index] = subs
    return out


def _restricted_cob_id(cob: int) -> bool:
    """CiA 301's restricted CAN ids, which a PDO may not use."""
    return (cob <= 0x07F or 0x101 <= cob <= 0x180 or 0x581 <= cob <= 0x5FF
            or 0x601 <= cob <= 0x67F or 0x6E0 <= cob <= 0x6FF or cob >= 0x701)


def _error_register_bits(code: int) -> int:
    """Error register (0x1001) bits for an EMCY code: bit 0 generic always, plus its class."""
    bits = 0x01
    hi = code >> 12
    if hi == 0x2:
        bits |= 0x02
    elif hi == 0x3:
        bits |= 0x04
    elif hi == 0x4:
        bits |= 0x08
    elif hi == 0x8:
        bits |= 0x10
    elif code >> 8 == 0xFF:
        bits |= 0x80
    return bits


# ======================================================================= CiA 402
@dataclass(slots=True)
class _Pdo:
    """One PDO's run-time state (its parameters live in the drive's values)."""

    number: int          # 0..3
    tx: bool
    comm: int            # 0x1400+n / 0x1800+n
    mapping: int         # 0x1600+n / 0x1A00+n
    entries: list[tuple[tuple[int, int], struct.Struct, int]] = field(default_factory=list)
    size: int = 0        # bytes
    pending: bytes | None = None   # RPDO data awaiting the next SYNC
    sync_count: int = 0
    last_data: bytes | None = None
    last_tx: float = -math.inf
    next_event: float = math.inf


@dataclass(slots=True)
class _SdoTransfer:
    download: bool
    index: int
    sub: int
    toggle: int = 0
    buffer: bytearray = field(default_factory=bytearray)
    size: int | None = None
    pos: int = 0


@dataclass(slots=True)
class _Consumer:
    node: int
    period_s: float
    deadline: float | None = None  # armed by the node's first heartbeat


class _SdoReplies:
    """The SDO server's answer frames (0x580 + node id) of a CANopen node with `emu`,
    `node_id` and `port`: shared by the drives and the sensor nodes."""

    emu: Emulator
    node_id: int
    port: int

    def _sdo_send(self, payload: bytes) -> None:
        self.emu.send(0x580 + self.node_id, payload.ljust(8, b"\x00"), self.port)

    def _sdo_abort(self, index: int, sub: int, code: int) -> None:
        self.emu.stats.sdo_aborts += 1
        self._sdo_send(struct.pack("<BHBI", 0x80, index, sub, code))

    def _sdo_expedited_upload(self, index: int, sub: int, raw: bytes) -> None:
        """The expedited upload response for 1..4 bytes `raw`."""
        self._sdo_send(struct.pack("<BHB", 0x43 | (4 - len(raw)) << 2, index, sub) + raw)


class Cia402Drive(_SdoReplies):
    """One emulated CiA 402 drive (CST) on joint `joint`; driven by its `Emulator`."""

    def __init__(self, emu: Emulator, node_id: int, joint: int, cfg: MotorConfig) -> None:
        self.emu = emu
        self.node_id = node_id
        self.joint = joint
        self.cfg = cfg
        #: index of the emulator channel the drive sits on (set by the Emulator)
        self.port = 0
        self.od = _dictionary(str(EDS_PATH), node_id)
        self.values: dict[tuple[int, int], Any] = {}
        self.nmt = NMT_BOOT
        self.state = NOT_READY
        self._cw = 0
        self._cw_latch: int | None = None
        self._sdo: _SdoTransfer | None = None
        self._hb_next = math.inf
        self._consumers: list[_Consumer] = []
        self._hb_lost: set[int] = set()
        self.applied_pm = 0
        self._limited = False
        #: the drive's supply is on (`Emulator.supply_cut`); off, the drive is dark
        self.supplied = True
        #: the drive's controller found its bus off (`Emulator.bus_off`)
        self.bus_off = False
        self.rpdos = [_Pdo(n, False, 0x1400 + n, 0x1600 + n) for n in range(4)]
        self.tpdos = [_Pdo(n, True, 0x1800 + n, 0x1A00 + n) for n in range(4)]
        self._live: dict[tuple[int, int], Callable[[], Any]] = {
            (0x6041, 0): self.statusword,
            (0x6064, 0): lambda: self.cfg.counts(float(self.emu.backend.q[self.joint])),
            (0x606C, 0): lambda: self.cfg.counts_per_s(float(self.emu.backend.v[self.joint])),
            (0x6077, 0): lambda: self.applied_pm,
        }
        self._hooks: dict[int, Callable[[int, Any], int]] = {
            0x6040: self._w_controlword, 0x6060: self._w_mode, 0x605A: self._w_quick_stop,
            0x1005: self._w_sync_cob, 0x1016: self._w_consumer, 0x1017: self._w_producer,
        }
        for n in range(4):
            self._hooks[0x1400 + n] = functools.partial(self._w_comm, self.rpdos[n])
            self._hooks[0x1600 + n] = functools.partial(self._w_mapping, self.rpdos[n])
            self._hooks[0x1800 + n] = functools.partial(self._w_comm, self.tpdos[n])
            self._hooks[0x1A00 + n] = functools.partial(self._w_mapping, self.tpdos[n])
        self._load_defaults(comm_only=False)

    # ------------------------------------------------------------------ helpers
    @property
    def state_name(self) -> str:
        return STATE_NAMES[self.state]

    @property
    def sync_cob_id(self) -> int:
        return self.values[(0x1005, 0)] & 0x7FF

    def _now(self) -> float:
        return time.monotonic()

    def get(self, index: int, sub: int = 0) -> Any:
        """The current value of an object (live objects computed now)."""
        fn = self._live.get((index, sub))
        return fn() if fn is not None else self.values[(index, sub)]

    def statusword(self) -> int:
        sw = STATUS_BITS[self.state] | SW_REMOTE
        if self.emu.powered:
            sw |= SW_VOLTAGE_ENABLED
        if self.state == OPERATION_ENABLED and self._applies_torque():
            sw |= SW_FOLLOWS
            if self._limited:
                sw |= SW_INTERNAL_LIMIT
        return sw

    def _applies_torque(self) -> bool:
        return (self.state == OPERATION_ENABLED and self.emu.powered
                and self.values[(0x6061, 0)] == MODE_CST)

    def _load_defaults(self, comm_only: bool) -> None:
        for index, subs in self.od.items():
            if comm_only and not 0x1000 < index < 0x2000:  # 0x1001 is state, not a parameter
                continue
            for sub, entry in subs.items():
                self.values[(index, sub)] = entry.default
        if not comm_only:
            cfg = self.cfg
            gear = Fraction(cfg.gear_ratio).limit_denominator(0xFFFF)
            self.values.update({
                (0x6076, 0): cfg.rated_torque_mnm, (0x607C, 0): cfg.zero_offset_counts,
                (0x607E, 0): 0xC0 if cfg.direction < 0 else 0x00,
                (0x608F, 1): cfg.counts_per_rev, (0x608F, 2): 1,
                (0x6091, 1): gear.numerator, (0x6091, 2): gear.denominator,
            })
        for p in (*self.rpdos, *self.tpdos):
            self._compile(p)
            p.pending = None
            p.sync_count = 0
            p.last_data = None
            p.last_tx = -math.inf
            p.next_event = math.inf
        self._rebuild_consumers()
        self._hb_lost.clear()
        self._sdo = None

    def _pdo_valid(self, p: _Pdo) -> bool:
        return not self.values[(p.comm, 1)] & 0x80000000

    def _pdo_cob(self, p: _Pdo) -> int:
        return self.values[(p.comm, 1)] & 0x7FF

    def _compile(self, p: _Pdo) -> int:
        """Compile the mapping of `p` from its values; returns an abort code (0 = valid)."""
        count = self.values[(p.mapping, 0)]
        entries = []
        offset = 0
        for i in range(1, count + 1):
            code, item = self._check_map_entry(p, self.values[(p.mapping, i)])
            if code:
                return code
            if item is None:
                continue
            key, st = item
            entries.append((key, st, offset))
            offset += st.size
        if offset > 8:
            return ABORT_PDO_LENGTH
        p.entries = entries
        p.size = offset
        return 0

    def _check_map_entry(self, p: _Pdo, value: int
                         ) -> tuple[int, tuple[tuple[int, int], struct.Struct] | None]:
        if value == 0:
            return 0, None
        index, sub, bits = value >> 16, (value >> 8) & 0xFF, value & 0xFF
        subs = self.od.get(index)
        if subs is None:
            return ABORT_NO_OBJECT, None
        entry = subs.get(sub)
        if entry is None:
            return ABORT_NO_SUBINDEX, None
        if (not entry.pdo_mappable or entry.st is None
                or (p.tx and (not entry.readable or entry.access == "rww"))
                or (not p.tx and (not entry.writable or entry.access == "rwr"))):
            return ABORT_NOT_MAPPABLE, None
        if bits != entry.bits:
            return ABORT_INCOMPATIBLE, None
        return 0, ((index, sub), entry.st)

    def _pack(self, p: _Pdo) -> bytes:
        get = self.get
        return b"".join([st.pack(get(*key)) for key, st, _ in p.entries])

    # ----------------------------------------------------------------- NMT
    def boot(self, now: float) -> None:
        """Power-on / reset: boot-up message, then PRE-OPERATIONAL."""
        self.nmt = NMT_PREOP
        if self.state == NOT_READY:
            self.state = SWITCH_ON_DISABLED  # transition 1, automatic
        self.emu.send(0x700 + self.node_id, b"\x00", self.port)
        period = self.values[(0x1017, 0)] / 1000.0
        self._hb_next = now + period if period > 0 else math.inf
        self.emu.wake_at(self._hb_next)

    def on_nmt(self, command: int) -> None:
        if not self.supplied:
            self.emu.stats.ignored_frames += 1
            return
        now = self._now()
        if command == NMT_START:
            if self.nmt != NMT_OPERATIONAL:
                for p in self.tpdos:
                    p.sync_count = 0
                    p.last_data = None
            self.nmt = NMT_OPERATIONAL
        elif command == NMT_STOP:
            if self.state == OPERATION_ENABLED:
                self._abort_connection(EMCY_COMMUNICATION, emcy=False)
            self._leave_operational()
            self.nmt = NMT_STOPPED
            self._sdo = None
        elif command == NMT_ENTER_PREOP:
            self._leave_operational()
            self.nmt = NMT_PREOP
        elif command == NMT_RESET_NODE:
            self.state = NOT_READY
            self._cw = 0
            self._cw_latch = None
            self.applied_pm = 0
            self._load_defaults(comm_only=False)
            self.boot(now)
        elif command == NMT_RESET_COMM:
            if self.state == OPERATION_ENABLED:
                self._abort_connection(EMCY_COMMUNICATION, emcy=False)
            self._load_defaults(comm_only=True)
            self.emu.reroute()
            self.boot(now)
        self.emu.reroute()

    def _leave_operational(self) -> None:
        for p in self.rpdos:
            p.pending = None

    # ------------------------------------------------------------- state machine
    def _enter(self, state: int) -> None:
        self.state = state
        if state == QUICK_STOP_ACTIVE and self.values[(0x605A, 0)] == 0:
            self.state = SWITCH_ON_DISABLED  # option 0: disable drive function at once
        if self.state != OPERATION_ENABLED:
            self._limited = False

    def _internal(self, state: int) -> None:
        """A transition the drive makes by itself: latch the controlword."""
        self._enter(state)
        self._cw_latch = self._cw

    def _controlword(self, cw: int) -> None:
        prev, self._cw = self._cw, cw
        if self.state == FAULT:
            if cw & 0x80 and not prev & 0x80:
                self._fault_reset()
            return
        if self._cw_latch is not None:
            if cw == self._cw_latch:
                return
            self._cw_latch = None
        if self.state in (NOT_READY, FAULT_REACTION_ACTIVE) or cw & 0x80:
            return
        for _ in range(3):  # 0x0F from ready to switch on: transitions 3 and 4
            nxt = self._transition(cw)
            if nxt is None:
                break
            self._enter(nxt)

    def _transition(self, cw: int) -> int | None:
        s, powered = self.state, self.emu.powered
        disable_voltage = not cw & 0x02
        quick_stop = (cw & 0x06) == 0x02
        shutdown = (cw & 0x07) == 0x06
        switch_on = (cw & 0x07) == 0x07
        enable = (cw & 0x0F) == 0x0F
        if s == SWITCH_ON_DISABLED:
            return READY_TO_SWITCH_ON if shutdown and powered else None       # 2
        if s == READY_TO_SWITCH_ON:
            if disable_voltage or quick_stop:
                return SWITCH_ON_DISABLED                                       # 7
            return SWITCHED_ON if switch_on and powered else None              # 3
        if s == SWITCHED_ON:
            if disable_voltage or quick_stop:
                return SWITCH_ON_DISABLED                                       # 10
            if shutdown:
                return READY_TO_SWITCH_ON                                       # 6
            return OPERATION_ENABLED if enable and powered else None           # 4
        if s == OPERATION_ENABLED:
            if disable_voltage:
                return SWITCH_ON_DISABLED                                       # 9
            if quick_stop:
                return QUICK_STOP_ACTIVE                                        # 11
            if shutdown:
                return READY_TO_SWITCH_ON                                       # 8
            if switch_on and not enable:
                return SWITCHED_ON                                              # 5
            return None
        if s == QUICK_STOP_ACTIVE:
            if disable_voltage:
                return SWITCH_ON_DISABLED                                       # 12
            if enable and self.values[(0x605A, 0)] in (5, 6) and powered:
                return OPERATION_ENABLED                                        # 16
        return None

    def fault(self, code: int, extra_bits: int = 0) -> None:
        """A drive error: fault reaction (zero torque, brake), EMCY, then FAULT."""
        bits = _error_register_bits(code) | extra_bits
        self.values[(0x1001, 0)] |= bits
        if self.state in (FAULT_REACTION_ACTIVE, FAULT):
            self.emcy(code)  # a further error while faulted is still reported
            return
        self.values[(0x603F, 0)] = code
        self.state = FAULT_REACTION_ACTIVE
        self._limited = False
        self.emcy(code)
        self.emu.wake_at(self._now())  # the reaction completes at the next poll

    def _fault_reset(self) -> None:
        self.state = SWITCH_ON_DISABLED                                         # 15
        self.values[(0x603F, 0)] = 0
        self.values[(0x1001, 0)] = 0
        self._hb_lost.clear()
        self.emcy(EMCY_RESET)

    def _abort_connection(self, code: int, emcy: bool) -> None:
        """Take the 0x6007 action for a lost connection."""
        option = self.values[(0x6007, 0)]
        if option == 1:
            if self.state not in (FAULT_REACTION_ACTIVE, FAULT):
                self.values[(0x1001, 0)] |= _error_register_bits(code)
                self.values[(0x603F, 0)] = code
                self.state = FAULT_REACTION_ACTIVE
                self._limited = False
                self.emu.wake_at(self._now())
            if emcy:
                self.emcy(code)
            return
        if emcy:
            self.values[(0x1001, 0)] |= _error_register_bits(code)
            self.emcy(code)
        if option == 2 and self.state in (READY_TO_SWITCH_ON, SWITCHED_ON,
                                          OPERATION_ENABLED, QUICK_STOP_ACTIVE):
            self._internal(SWITCH_ON_DISABLED)
        elif option == 3:
            if self.state == OPERATION_ENABLED:
                self._internal(QUICK_STOP_ACTIVE)
            elif self.state in (READY_TO_SWITCH_ON, SWITCHED_ON):
                self._internal(SWITCH_ON_DISABLED)

    def power_cut(self) -> None:
        if self.state in (READY_TO_SWITCH_ON, SWITCHED_ON, OPERATION_ENABLED,
                          QUICK_STOP_ACTIVE):
            self._internal(SWITCH_ON_DISABLED)
        self.applied_pm = 0

    def supply_cut(self) -> None:
        """The drive's supply is lost (module docstring): dark, zero torque, brake; its
        volatile state is gone (NMT state "off", no timers, no SDO transfer)."""
        self.supplied = False
        self.nmt = NMT_BOOT
        self.state = NOT_READY
        self._cw, self._cw_latch = 0, None
        self.applied_pm = 0
        self._limited = False
        self._hb_next = math.inf
        self._consumers = []
        self._hb_lost.clear()
        self._sdo = None
        self.bus_off = False
        for p in self.rpdos:
            p.pending = None

    def supply_restore(self) -> None:
        """The supply is back: power-on boot with every object at its default."""
        if self.supplied:
            return
        self.supplied = True
        self.on_nmt(NMT_RESET_NODE)

    def find_bus_off(self) -> None:
        """The drive's controller finds its bus off (at a transmission attempt): the
        0x6007 abort-connection action, once (its EMCY cannot leave the drive)."""
        if self.bus_off:
            return
        self.bus_off = True
        self._abort_connection(EMCY_COMMUNICATION, emcy=False)

    def bus_recovered(self) -> None:
        """The bus carries frames again: a drive that had found it off says so (EMCY
        0x8140, recovered from bus-off); a fault it took stays until a fault reset."""
        if self.bus_off and self.supplied:
            self.bus_off = False
            self.emcy(EMCY_BUS_OFF_RECOVERED)

    # ------------------------------------------------------------------ EMCY
    def emcy(self, code: int) -> None:
        if self.nmt not in (NMT_PREOP, NMT_OPERATIONAL):
            return
        reg = self.values[(0x1001, 0)] if code != EMCY_RESET else 0
        self.emu.send(self.values[(0x1014, 0)] & 0x7FF,
                      struct.pack("<HB5s", code, reg, bytes(5)), self.port)
        self.emu.stats.emcy_sent += 1

    # ------------------------------------------------------------- heartbeat
    def _rebuild_consumers(self) -> None:
        self._consumers = []
        for sub in sorted(self.od[0x1016]):
            if sub == 0:
                continue
            value = self.values[(0x1016, sub)]
            node, ms = (value >> 16) & 0xFF, value & 0xFFFF
            if node and ms:
                # a reconfigured consumer re-arms with the node's next heartbeat
                self._consumers.append(_Consumer(node, ms / 1000.0, None))

    def on_heartbeat(self, node: int, now: float) -> None:
        for c in self._consumers:
            if c.node == node:
                c.deadline = now + c.period_s
                self.emu.wake_at(c.deadline)
        if node in self._hb_lost:
            self._hb_lost.discard(node)
            if not self._hb_lost and self.state not in (FAULT_REACTION_ACTIVE, FAULT):
                self.values[(0x1001, 0)] = 0
                self.emcy(EMCY_RESET)

    # ------------------------------------------------------------------ poll
    def poll(self, now: float) -> float:
        """Run the timers due at `now`; return the next deadline."""
        nxt = math.inf
        if not self.supplied:
            return nxt
        if self.state == FAULT_REACTION_ACTIVE:
            self.state = FAULT                                                  # 14
        if self._hb_next <= now:
            if self.emu.port_off(self.port):  # the heartbeat cannot go out: bus-off
                self.find_bus_off()
            self.emu.send(0x700 + self.node_id, bytes((self.nmt,)), self.port)
            period = self.values[(0x1017, 0)] / 1000.0
            self._hb_next = (self._hb_next + period if self._hb_next + period > now
                             else now + period)
        nxt = min(nxt, self._hb_next)
        for c in self._consumers:
            if c.deadline is not None:
                if now > c.deadline:
                    c.deadline = None  # disarmed until the node's next heartbeat
                    self._hb_lost.add(c.node)
                    self._abort_connection(EMCY_HEARTBEAT, emcy=True)
                else:
                    nxt = min(nxt, c.deadline)
        if self.state == QUICK_STOP_ACTIVE and self.values[(0x605A, 0)] in (1, 2):
            self._quick_stop_progress()
            nxt = min(nxt, now + 0.01)
        if self.state == FAULT_REACTION_ACTIVE:
            nxt = now
        if self.nmt == NMT_OPERATIONAL:
            nxt = min(nxt, self.tx_async(now))
        return nxt

    def _quick_stop_progress(self) -> None:
        if abs(float(self.emu.backend.v[self.joint])) < _STOPPED_RAD_S:
            self._internal(SWITCH_ON_DISABLED)                                  # 12

    # ------------------------------------------------------------------ PDOs
    def on_rpdo(self, p: _Pdo, data: bytes) -> None:
        if self.nmt != NMT_OPERATIONAL or not self._pdo_valid(p):
            self.emu.stats.ignored_frames += 1
            return
        if len(data) != p.size:
            self.emu.stats.bad("rpdo length")
            return
        if self.values[(p.comm, 2)] <= 240:
            p.pending = bytes(data)
        else:
            self._apply_rpdo(p, data)
            self.tx_async(self._now())

    def _apply_rpdo(self, p: _Pdo, data: bytes) -> None:
        for key, st, offset in p.entries:
            value = st.unpack_from(data, offset)[0]
            hook = self._hooks.get(key[0])
            if hook is not None:
                if hook(key[1], value):
                    self.emu.stats.ignored_frames += 1
            else:
                self.values[key] = value

    def sync_apply(self) -> None:
        """SYNC, before the plant step: apply the synchronous RPDOs received since the
        previous SYNC."""
        if self.nmt != NMT_OPERATIONAL:
            return
        for p in self.rpdos:
            if p.pending is not None:
                data, p.pending = p.pending, None
                self._apply_rpdo(p, data)

    def actuation(self) -> tuple[float, bool]:
        """The joint torque [N·m] and brake for the coming step."""
        if self.state == QUICK_STOP_ACTIVE and self.values[(0x605A, 0)] in (1, 2):
            self._quick_stop_progress()
        if not self._applies_torque():
            self.applied_pm = 0
            self._limited = False
            return 0.0, True
        pm = self.values[(0x6071, 0)]
        limit = self.values[(0x6072, 0)]
        self._limited = abs(pm) > limit
        pm = max(-limit, min(limit, pm))
        self.applied_pm = pm
        return self.cfg.joint_torque_nm(pm), False

    def sync_transmit(self) -> None:
        """SYNC, after the plant step: the synchronous TPDOs."""
        if self.nmt != NMT_OPERATIONAL:
            return
        now = time.monotonic()
        for p in self.tpdos:
            if not self._pdo_valid(p):
                continue
            trans = self.values[(p.comm, 2)]
            if trans > 240:
                continue
            if trans == 0:
                data = self._pack(p)
                if data != p.last_data:
                    self._send_tpdo(p, data, now)
                continue
            p.sync_count += 1
            if p.sync_count >= trans:
                p.sync_count = 0
                self._send_tpdo(p, self._pack(p), now)

    def tx_async(self, now: float) -> float:
        """Send the event-driven TPDOs (254/255) that are due; return the next deadline."""
        nxt = math.inf
        if self.nmt != NMT_OPERATIONAL:
            return nxt
        for p in self.tpdos:
            if not self._pdo_valid(p) or self.values[(p.comm, 2)] < 254:
                continue
            data = self._pack(p)
            event_s = self.values[(p.comm, 5)] / 1000.0
            inhibit_s = self.values[(p.comm, 3)] * 1e-4
            due = event_s > 0 and now >= p.next_event
            if data != p.last_data or due:
                if now - p.last_tx >= inhibit_s:
                    self._send_tpdo(p, data, now)
                    p.next_event = now + event_s if event_s > 0 else math.inf
                else:
                    nxt = min(nxt, p.last_tx + inhibit_s)
            nxt = min(nxt, p.next_event)
        return nxt

    def _send_tpdo(self, p: _Pdo, data: bytes, now: float) -> None:
        self.emu.send(self._pdo_cob(p), data, self.port)
        p.last_data = data
        p.last_tx = now

    # ------------------------------------------------------------------- SDO
    def on_sdo(self, data: bytes) -> None:
        if self.nmt not in (NMT_PREOP, NMT_OPERATIONAL):
            self.emu.stats.ignored_frames += 1
            return
        if len(data) != 8:
            self.emu.stats.bad("sdo length")
            return
        cmd = data[0]
        ccs = cmd >> 5
        index, sub = struct.unpack_from("<HB", data, 1)
        if ccs == 4:                           # abort from the client
            self._sdo = None
        elif ccs == 1:
            self._sdo_initiate_download(cmd, index, sub, data)
        elif ccs == 0:
            self._sdo_download_segment(cmd, data)
        elif ccs == 2:
            self._sdo_initiate_upload(index, sub)
        elif ccs == 3:
            self._sdo_upload_segment(cmd)
        else:                                  # 5, 6 block transfer; 7 undefined
            self._sdo = None
            self._sdo_abort(index, sub, ABORT_COMMAND)
        self.tx_async(self._now())

    def _lookup(self, index: int, sub: int) -> tuple[int, _Entry | None]:
        subs = self.od.get(index)
        if subs is None:
            return ABORT_NO_OBJECT, None
        entry = subs.get(sub)
        if entry is None:
            return ABORT_NO_SUBINDEX, None
        return 0, entry

    def _sdo_initiate_download(self, cmd: int, index: int, sub: int, data: bytes) -> None:
        self._sdo = None
        code, entry = self._lookup(index, sub)
        if not code and not entry.writable:
            code = ABORT_READ_ONLY
        if code:
            self._sdo_abort(index, sub, code)
            return
        expedited, size_given = bool(cmd & 0x02), bool(cmd & 0x01)
        if expedited:
            n = 4 - ((cmd >> 2) & 0x03) if size_given else 4
            code = self.write(index, sub, bytes(data[4:4 + n]), exact=size_given)
            if code:
                self._sdo_abort(index, sub, code)
            else:
                self._sdo_send(struct.pack("<BHB", 0x60, index, sub))
            return
        size = struct.unpack_from("<I", data, 4)[0] if size_given else None
        if size is not None and entry.st is not None and size != entry.st.size:
            self._sdo_abort(index, sub, ABORT_LENGTH_HIGH if size > entry.st.size
                            else ABORT_LENGTH_LOW)
            return
        self._sdo = _SdoTransfer(True, index, sub, size=size)
        self._sdo_send(struct.pack("<BHB", 0x60, index, sub))

    def _sdo_download_segment(self, cmd: int, data: bytes) -> None:
        t = self._sdo
        if t is None or not t.download:
            self._sdo_abort(0, 0, ABORT_COMMAND)
            return
        toggle = (cmd >> 4) & 1
        if toggle != t.toggle:
            self._sdo = None
            self._sdo_abort(t.index, t.sub, ABORT_TOGGLE)
            return
        n = (cmd >> 1) & 0x07
        t.buffer += data[1:8 - n]
        t.toggle ^= 1
        if len(t.buffer) > _SDO_MAX_BYTES:
            self._sdo = None
            self._sdo_abort(t.index, t.sub, ABORT_OUT_OF_MEMORY)
            return
        if not cmd & 0x01:
            self._sdo_send(bytes((0x20 | toggle << 4,)))
            return
        self._sdo = None
        if t.size is not None and len(t.buffer) != t.size:
            self._sdo_abort(t.index, t.sub, ABORT_LENGTH_MISMATCH)
            return
        code = self.write(t.index, t.sub, bytes(t.buffer), exact=True)
        if code:
            self._sdo_abort(t.index, t.sub, code)
        else:
            self._sdo_send(bytes((0x20 | toggle << 4,)))

    def _sdo_initiate_upload(self, index: int, sub: int) -> None:
        self._sdo = None
        code, raw = self.read(index, sub)
        if code:
            self._sdo_abort(index, sub, code)
            return
        if 0 < len(raw) <= 4:
            self._sdo_expedited_upload(index, sub, raw)
            return
        self._sdo = _SdoTransfer(False, index, sub, buffer=bytearray(raw), size=len(raw))
        self._sdo_send(struct.pack("<BHBI", 0x41, index, sub, len(raw)))

    def _sdo_upload_segment(self, cmd: int) -> None:
        t = self._sdo
        if t is None or t.download:
            self._sdo_abort(0, 0, ABORT_COMMAND)
            return
        toggle = (cmd >> 4) & 1
        if toggle != t.toggle:
            self._sdo = None
            self._sdo_abort(t.index, t.sub, ABORT_TOGGLE)
            return
        chunk = bytes(t.buffer[t.pos:t.pos + 7])
        t.pos += len(chunk)
        last = t.pos >= len(t.buffer)
        self._sdo_send(bytes(((toggle << 4) | (7 - len(chunk)) << 1 | int(last),)) + chunk)
        t.toggle ^= 1
        if last:
            self._sdo = None

    # ------------------------------------------------------- dictionary access
    def read(self, index: int, sub: int) -> tuple[int, bytes]:
        """(abort code, encoded value) of an SDO upload."""
        code, entry = self._lookup(index, sub)
        if code:
            return code, b""
        if not entry.readable:
            return ABORT_WRITE_ONLY, b""
        return 0, entry.encode(self.get(index, sub))

    def write(self, index: int, sub: int, raw: bytes, exact: bool = True) -> int:
        """An SDO download of `raw`; returns the abort code (0 = written). Without `exact`
        (expedited, size not indicated) the object's size is taken from the front."""
        code, entry = self._lookup(index, sub)
        if code:
            return code
        if not entry.writable:
            return ABORT_READ_ONLY
        if entry.st is None:
            value: Any = raw.decode("ascii", errors="replace")
        else:
            size = entry.st.size
            if len(raw) != size and (exact or len(raw) < size):
                return ABORT_LENGTH_HIGH if len(raw) > size else ABORT_LENGTH_LOW
            value = entry.st.unpack_from(raw)[0]
            if entry.low is not None and value < entry.low:
                return ABORT_VALUE_LOW
            if entry.high is not None and value > entry.high:
                return ABORT_VALUE_HIGH
        hook = self._hooks.get(index)
        if hook is not None:
            return hook(sub, value)
        self.values[(index, sub)] = value
        return 0

    # ----------------------------------------------------------- write hooks
    def _w_controlword(self, sub: int, value: int) -> int:
        self.values[(0x6040, 0)] = value
        self._controlword(value)
        return 0

    def _w_mode(self, sub: int, value: int) -> int:
        if value not in (MODE_NONE, MODE_CST):
            return ABORT_INVALID_VALUE
        self.values[(0x6060, 0)] = value
        self.values[(0x6061, 0)] = value
        return 0

    def _w_quick_stop(self, sub: int, value: int) -> int:
        if value not in _QUICK_STOP_OPTIONS:
            return ABORT_INVALID_VALUE
        self.values[(0x605A, 0)] = value
        return 0

    def _w_sync_cob(self, sub: int, value: int) -> int:
        if value & 0x60000000 or value & 0x1FFFF800:  # producer or 29-bit: not supported
            return ABORT_INVALID_VALUE
        self.values[(0x1005, 0)] = value
        self.emu.reroute()
        return 0

    def _w_producer(self, sub: int, value: int) -> int:
        self.values[(0x1017, 0)] = value
        self._hb_next = self._now() + value / 1000.0 if value else math.inf
        self.emu.wake_at(self._hb_next)
        return 0

    def _w_consumer(self, sub: int, value: int) -> int:
        if value & 0xFF000000:
            return ABORT_INVALID_VALUE
        node, ms = (value >> 16) & 0xFF, value & 0xFFFF
        if node and ms:
            for other in self.od[0x1016]:
                if other in (0, sub):
                    continue
                v = self.values[(0x1016, other)]
                if (v >> 16) & 0xFF == node and v & 0xFFFF:
                    return ABORT_INCOMPATIBLE
        self.values[(0x1016, sub)] = value
        self._rebuild_consumers()
        return 0

    def _w_comm(self, p: _Pdo, sub: int, value: int) -> int:
        valid = self._pdo_valid(p)
        if sub == 1:
            new_valid = not value & 0x80000000
            if value & 0x20000000 or value & 0x1FFFF800:
                return ABORT_INVALID_VALUE           # 29-bit ids are not supported
            if new_valid:
                cob = value & 0x7FF
                if valid and cob != self._pdo_cob(p):
                    return ABORT_INVALID_VALUE       # change the id only while invalid
                if _restricted_cob_id(cob) or not p.entries:
                    return ABORT_INVALID_VALUE
            self.values[(p.comm, 1)] = value
            p.pending = None
            p.sync_count = 0
            p.last_data = None
            p.next_event = math.inf
            if not p.tx:
                self.emu.reroute()
            return 0
        if sub == 2:
            if not (value <= 240 or value >= 254):
                return ABORT_INVALID_VALUE
        elif sub == 3 and valid:
            return ABORT_INVALID_VALUE               # inhibit time only while invalid
        self.values[(p.comm, sub)] = value
        if p.tx and sub in (2, 5):
            p.next_event = math.inf
            p.last_data = None
            self.emu.wake_at(self._now())
        return 0

    def _w_mapping(self, p: _Pdo, sub: int, value: int) -> int:
        if self._pdo_valid(p) or (sub > 0 and self.values[(p.mapping, 0)] != 0):
            return ABORT_INVALID_VALUE               # disable the PDO, then count 0, first
        if sub == 0:
            old = self.values[(p.mapping, 0)]
            self.values[(p.mapping, 0)] = value
            code = self._compile(p)
            if code:
                self.values[(p.mapping, 0)] = old
                self._compile(p)
            return code
        code, _ = self._check_map_entry(p, value)
        if code:
            return code
        self.values[(p.mapping, sub)] = value
        return 0


# ========================================================================= AK MIT
class AkMitMotor:
    """One emulated T-Motor AK motor in MIT mode on joint `joint`."""

    def __init__(self, emu: Emulator, node_id: int, joint: int, cfg: MotorConfig) -> None:
        from device.can import mit

        self._mit = mit
        self.emu = emu
        self.node_id = node_id
        self.joint = joint
        self.cfg = cfg
        self.port = 0
        self.limits = mit.AK_MODELS[cfg.ak_model]
        self.motor_mode = False
        self.p_des = self.v_des = self.kp = self.kd = self.t_ff = 0.0
        self.zero_rad = cfg.zero_offset_rad
        self.last_rx = -math.inf
        self.limp = False
        self.pending = 0
        self.commanded = False
        self.tau_m = 0.0
        #: the motor's supply is on (`Emulator.supply_cut`)
        self.supplied = True

    @property
    def _live(self) -> bool:
        """Powered: motor power on (`Emulator.power_cut`) and the supply on."""
        return self.emu.powered and self.supplied

    def position(self) -> float:
        return self.cfg.motor_rad(float(self.emu.backend.q[self.joint]), self.zero_rad)

    def velocity(self) -> float:
        return self.cfg.motor_rad_s(float(self.emu.backend.v[self.joint]))

    def _zero_gains(self) -> None:
        self.kp = self.kd = self.t_ff = 0.0

    def on_frame(self, data: bytes) -> None:
        st = self.emu.stats
        if len(data) != 8:
            st.bad("mit length")
            return
        now = time.monotonic()
        special = self._mit.special_frame(bytes(data))
        if not self._live:
            st.ignored_frames += 1
            if special is None:
                self.commanded = True
                self.emu.mit_command_received(now)
            return
        self.last_rx = now
        if self.cfg.can_timeout_s > 0:
            self.emu.wake_at(now + self.cfg.can_timeout_s)
        if special == "enter":
            self.motor_mode = True
            self._zero_gains()
            self.limp = False
            self._reply()
        elif special == "exit":
            self.motor_mode = False
            self._zero_gains()
            self.pending = 0
            self.tau_m = 0.0
        elif special == "zero":
            self.zero_rad = -self.cfg.motor_rad(float(self.emu.backend.q[self.joint]), 0.0)
            if self.motor_mode:
                self._reply()
        else:
            if self.motor_mode:
                cmd = self._mit.unpack_command(bytes(data), self.limits)
                self.p_des, self.v_des, self.kp, self.kd, self.t_ff = cmd
                self.limp = False
                self.pending += 1
            else:
                st.ignored_frames += 1
            self.commanded = True
            self.emu.mit_command_received(now)

    def poll(self, now: float) -> float:
        timeout = self.cfg.can_timeout_s
        if not (self.motor_mode and timeout > 0):
            return math.inf
        if now - self.last_rx > timeout:
            if not self.limp:
                self._zero_gains()
                self.limp = True
            return math.inf
        return self.last_rx + timeout

    def actuation(self) -> tuple[float, bool]:
        if not (self.motor_mode and self._live):
            self.tau_m = 0.0
            return 0.0, not self._live
        tau = (self.kp * (self.p_des - self.position()) + self.kd * (self.v_des - self.velocity())
               + self.t_ff)
        t_max = self.limits.t_max_nm
        self.tau_m = max(-t_max, min(t_max, tau))
        return self.cfg.joint_torque_from_motor(self.tau_m), False

    def after_step(self) -> None:
        self.commanded = False
        if self.motor_mode and self._live:
            for _ in range(self.pending):
                self._reply()
        self.pending = 0

    def _reply(self) -> None:
        self.emu.send(MIT_MASTER_ID, self._mit.pack_reply(
            self.node_id, self.position(), self.velocity(), self.tau_m, self.limits),
            self.port)

    def power_cut(self) -> None:
        self.motor_mode = False
        self._zero_gains()
        self.pending = 0
        self.tau_m = 0.0

    def supply_cut(self) -> None:
        """Supply lost: dark, as a motor power cut; it comes back in rest mode."""
        self.supplied = False
        self.power_cut()

    def supply_restore(self) -> None:
        self.supplied = True


# ================================================================ sensor nodes
#: CiA 301 device type of the emulated sensors: CiA 404 (measuring devices).
SENSOR_DEVICE_TYPE = 0x00000194
SENSOR_KINDS = {"force": 3, "grip": 1}
_INT16 = (-0x8000, 0x7FFF)


@dataclass(frozen=True)
class SensorSpec:
    """An emulated CANopen sensor node: the handle's force sensor ("force", 3 axes, the
    plant's interaction force [N] in the base frame) or the grip sensor ("grip", 1 axis,
    the plant's grip force [N]). It sends ``round(value / scale)`` as INT16 (saturating)
    per axis in TPDO `tpdo` (1..4, COB-ID 0x180 + 0x100·(tpdo − 1) + node id) on every
    SYNC while OPERATIONAL. `channel`: the virtual channel it sits on (None: the first
    drive's). `scale_n_per_count` has one entry per axis, or one for all;
    `full_scale_n` (grip) is the plant's grip full scale."""

    kind: str
    node_id: int
    channel: str | None = None
    tpdo: int = 1
    scale_n_per_count: tuple[float, ...] = (0.01,)
    full_scale_n: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in SENSOR_KINDS:
            raise ValueError(f"sensor kind must be one of {', '.join(SENSOR_KINDS)}, "
                             f"got {self.kind!r}")
        if not (isinstance(self.node_id, int) and 1 <= self.node_id <= 127):
            raise ValueError(f"{self.kind} sensor node id must be in 1..127, "
                             f"got {self.node_id!r}")
        if self.tpdo not in (1, 2, 3, 4):
            raise ValueError(f"{self.kind} sensor tpdo must be 1..4, got {self.tpdo!r}")
        scale = tuple(float(k) for k in self.scale_n_per_count)
        axes = SENSOR_KINDS[self.kind]
        if len(scale) == 1:
            scale = scale * axes
        if len(scale) != axes or not all(math.isfinite(k) and k > 0 for k in scale):
            raise ValueError(f"{self.kind} sensor scale_n_per_count needs 1 or {axes} "
                             f"finite values > 0, got {self.scale_n_per_count!r}")
        object.__setattr__(self, "scale_n_per_count", scale)
        if self.full_scale_n is not None and not (
                math.isfinite(self.full_scale_n) and self.full_scale_n > 0):
            raise ValueError(f"{self.kind} sensor full_scale_n must be finite and > 0, "
                             f"got {self.full_scale_n!r}")

    @property
    def cob_id(self) -> int:
        return 0x180 + 0x100 * (self.tpdo - 1) + self.node_id


class SensorNode(_SdoReplies):
    """One emulated CANopen sensor (see `SensorSpec`): NMT slave with boot-up, one
    pre-mapped synchronous TPDO (transmission type 1), and an SDO server answering
    expedited uploads of 0x1000 device type, 0x1001 error register and 0x1018 identity
    (sub 0..1); every other object is aborted (0x06020000, or 0x06010002 for a download
    to one of those), any other SDO command with 0x05040001. No heartbeat, no EMCY."""

    def __init__(self, emu: Emulator, spec: SensorSpec, port: int) -> None:
        self.emu = emu
        self.spec = spec
        self.node_id = spec.node_id
        self.port = port
        self.nmt = NMT_BOOT
        self._pack = struct.Struct(f"<{SENSOR_KINDS[spec.kind]}h").pack
        self._od = {(0x1000, 0): SENSOR_DEVICE_TYPE, (0x1001, 0): 0, (0x1018, 0): 1,
                    (0x1018, 1): 0}
        self.saturated = 0

    def boot(self) -> None:
        self.nmt = NMT_PREOP
        self.emu.send(0x700 + self.node_id, b"\x00", self.port)

    def on_nmt(self, command: int) -> None:
        if command == NMT_START:
            self.nmt = NMT_OPERATIONAL
        elif command == NMT_STOP:
            self.nmt = NMT_STOPPED
        elif command == NMT_ENTER_PREOP:
            self.nmt = NMT_PREOP
        elif command in (NMT_RESET_NODE, NMT_RESET_COMM):
            self.boot()

    def values(self) -> tuple[float, ...]:
        r = self.emu.reading()
        if self.spec.kind == "force":
            return tuple(float(f) for f in r.force_n)
        return (float(r.grip_force_n),)

    def sync_transmit(self) -> None:
        if self.nmt != NMT_OPERATIONAL:
            return
        counts = []
        for value, k in zip(self.values(), self.spec.scale_n_per_count, strict=True):
            c = round(value / k) if math.isfinite(value) else 0
            if not _INT16[0] <= c <= _INT16[1]:
                self.saturated += 1
                c = max(_INT16[0], min(_INT16[1], c))
            counts.append(c)
        self.emu.send(self.spec.cob_id, self._pack(*counts), self.port)

    def on_sdo(self, data: bytes) -> None:
        if self.nmt not in (NMT_PREOP, NMT_OPERATIONAL):
            self.emu.stats.ignored_frames += 1
            return
        if len(data) != 8:
            self.emu.stats.bad("sdo length")
            return
        cmd, index, sub = data[0], int.from_bytes(data[1:3], "little"), data[3]
        ccs = cmd >> 5
        known = (index, sub) in self._od
        if ccs == 2:  # initiate upload
            if known:
                width = 1 if index == 0x1001 or (index, sub) == (0x1018, 0) else 4
                self._sdo_expedited_upload(index, sub,
                                           self._od[(index, sub)].to_bytes(width, "little"))
                return
            code = ABORT_NO_OBJECT
        elif ccs == 1:  # initiate download
            code = ABORT_READ_ONLY if known else ABORT_NO_OBJECT
        else:
            code = ABORT_COMMAND
        self._sdo_abort(index, sub, code)


# ======================================================================= emulator
@dataclass
class _Port:
    """One virtual channel of an emulator: its bus, its nodes and its CAN-id routes."""

    index: int
    channel: str
    bus: Any = None
    drives: list[Any] = field(default_factory=list)
    sensors: list[SensorNode] = field(default_factory=list)
    routes: dict[int, Callable[[bytes], None]] = field(default_factory=dict)
    #: the channel is bus-off (`Emulator.bus_off`): nothing in, nothing out
    off: bool = False
    #: SYNC received for the coming plant step (multi-channel lockstep, CiA 402)
    synced: bool = False
    #: nodes whose SYNC transmission waits for that step
    deferred: list[Any] = field(default_factory=list)


def _open_buses(channels: Sequence[str]) -> list[can.BusABC]:
    """One python-can virtual bus per channel, all receiving into ONE queue, so that one
    thread waits on every channel at once and handles frames in the order they were
    sent; each received frame's `channel` names its channel (the virtual bus sets it).
    python-can has no public multi-channel receive; this re-points the extra buses'
    receive queues (`VirtualBus.queue`, registered in `virtual.channels`) at the first
    bus's, checked against the attributes python-can 4.x has."""
    from can.interfaces import virtual

    buses = [virtual.VirtualBus(channel=c, receive_own_messages=False) for c in channels]
    if len(buses) > 1:
        shared = buses[0].queue
        with virtual.channels_lock:
            for b in buses[1:]:
                members = getattr(b, "channel", None)
                if not isinstance(members, list) or b.queue not in members:
                    for bus in buses:
                        bus.shutdown()
                    raise RuntimeError(f"python-can {can.__version__}: VirtualBus has no "
                                       f"channel queue list; the multi-channel emulator "
                                       f"needs python-can 4.x's virtual interface")
                members.remove(b.queue)
                b.queue = shared
                members.append(shared)
    return buses


class Emulator:
    """The emulated drives (and sensor nodes) of one robot on one or more virtual
    channels, served by one thread. Built and started by `run_emulator`. Attributes:
    `robot`, `protocol`, `channel` (the first drive's channel), `channels` (every channel,
    drives' first), `node_ids` (the drives'), `dt_s`, `backend` (the plant, an
    `EmulatedPlant`), `drives` ({node_id: Cia402Drive or AkMitMotor}, for inspection),
    `sensors` ({node_id: SensorNode}), `motor_configs`, `stats`, `powered`, `alive`,
    `error`. Methods (thread-safe): `set_human`, `inject_emcy`, `power_cut`,
    `power_restore`, `supply_cut`, `supply_restore`, `bus_off`, `bus_restore`, `stop`,
    `paused` (a context holding the thread)."""

    def __init__(self, robot: str | Robot, protocol: str, channel: str | Sequence[str],
                 node_ids: Sequence[int] | None = None, *, seed: int = 0,
                 dt_s: float = 1e-3, config: Any = None,
                 sensors: Sequence[SensorSpec] = ()) -> None:
        if protocol not in PROTOCOLS:
            raise ValueError(f"unknown protocol {protocol!r}; known: {', '.join(PROTOCOLS)}")
        if isinstance(robot, str):
            from device.robots import load_robot

            robot = load_robot(robot)
        n = robot.nv
        ids = list(range(1, n + 1)) if node_ids is None else [int(i) for i in node_ids]
        if len(ids) != n:
            raise ValueError(f"{robot.spec.name} has {n} joints; got {len(ids)} node ids")
        sensors = tuple(sensors)
        all_ids = ids + [s.node_id for s in sensors]
        if len(set(all_ids)) != len(all_ids) or not all(1 <= i <= 127 for i in all_ids):
            raise ValueError(f"node ids (drives and sensors) must be distinct and in "
                             f"1..127, got {all_ids}")
        if isinstance(channel, str):
            joint_channels = [channel] * n
        else:
            joint_channels = [str(c) for c in channel]
            if len(joint_channels) != n:
                raise ValueError(f"{robot.spec.name} has {n} joints; got "
                                 f"{len(joint_channels)} channels (one per joint, or one)")
        names = list(dict.fromkeys(joint_channels))
        sensor_channels = [s.channel or joint_channels[0] for s in sensors]
        for s, c in zip(sensors, sensor_channels, strict=True):
            if protocol == "ak_mit" and c in joint_channels:
                raise ValueError(f"{s.kind} sensor node {s.node_id} on channel {c!r}: "
                                 f"AK motors reply on CAN id 0 (CANopen's NMT), so a "
                                 f"CANopen sensor cannot share their channel")
            if c not in names:
                names.append(c)
        self.robot = robot
        self.protocol = protocol
        self.channel = joint_channels[0]
        self.channels = tuple(names)
        self.node_ids = ids
        self.dt_s = float(dt_s)
        self.motor_configs = motor_configs(robot, config, ids)
        grip = [s.full_scale_n for s in sensors if s.kind == "grip" and s.full_scale_n]
        options = {"grip_full_scale_n": grip[0]} if grip else {}
        self.backend = EmulatedPlant(robot, seed=seed, dt_s=dt_s, **options)
        self.stats = EmulatorStats()
        self.powered = True
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._ports = [_Port(i, c) for i, c in enumerate(names)]
        self._port_of = {c: p for c, p in zip(names, self._ports, strict=True)}
        self._next_poll = 0.0
        self._step_first: float | None = None
        self._reading: Any = None
        self._tau = [0.0] * n
        self._brake = [True] * n
        kind = Cia402Drive if protocol == "cia402" else AkMitMotor
        self._drives: list[Any] = []
        for j, (nid, cfg, c) in enumerate(zip(ids, self.motor_configs, joint_channels,
                                              strict=True)):
            d = kind(self, nid, j, cfg)
            port = self._port_of[c]
            d.port = port.index
            port.drives.append(d)
            self._drives.append(d)
        self._sensor_nodes: list[SensorNode] = []
        for s, c in zip(sensors, sensor_channels, strict=True):
            port = self._port_of[c]
            node = SensorNode(self, s, port.index)
            port.sensors.append(node)
            self._sensor_nodes.append(node)
        self._drive_ports = [p for p in self._ports if p.drives]
        #: the drive channels a lockstep step waits for (those not bus-off), their drives
        self._stepping = list(self._drive_ports)
        self._stepping_drives = list(self._drives)
        self.drives: dict[int, Any] = {d.node_id: d for d in self._drives}
        self.sensors: dict[int, SensorNode] = {s.node_id: s for s in self._sensor_nodes}

    # ------------------------------------------------------------- public API
    @property
    def alive(self) -> bool:
        """True while the thread runs."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def error(self) -> BaseException | None:
        """The exception that ended the thread, if any."""
        return self._error

    def set_human(self, human: HumanInput) -> None:
        """Set the simulated patient's hand on the plant."""
        with self._lock:
            self.backend.set_human(human)

    def inject_emcy(self, node_id: int, code: int) -> None:
        """Raise a drive error `code` on CiA 402 drive `node_id`: fault reaction, EMCY
        `code`, FAULT (0x603F = code)."""
        if self.protocol != "cia402":
            raise ValueError("inject_emcy: AK motors in MIT mode have no EMCY")
        if not 0 < code <= 0xFFFF:
            raise ValueError(f"EMCY code must be in 0x0001..0xFFFF, got {code!r}")
        with self._lock:
            self.drives[node_id].fault(code)

    def power_cut(self) -> None:
        """The hard-wired e-stop: motor power off, every brake on (see the module)."""
        with self._lock:
            self.powered = False
            for d in self._drives:
                d.power_cut()

    def power_restore(self) -> None:
        """Motor power back on (the drives stay disabled until the master enables them)."""
        with self._lock:
            self.powered = True

    def _nodes(self, node_ids: Sequence[int] | None, what: str) -> list[Any]:
        if node_ids is None:
            return list(self._drives)
        ids = [int(i) for i in node_ids]
        unknown = [i for i in ids if i not in self.drives]
        if unknown or not ids:
            raise ValueError(f"{what}: no drive with node id {unknown or '(none given)'}; "
                             f"the drives are {', '.join(map(str, self.drives))}")
        return [self.drives[i] for i in ids]

    def supply_cut(self, node_ids: Sequence[int] | None = None) -> None:
        """The supply of drives `node_ids` (default: every drive) is cut: they go dark
        (see the module docstring)."""
        nodes = self._nodes(node_ids, "supply_cut")
        with self._lock:
            for d in nodes:
                d.supply_cut()

    def supply_restore(self, node_ids: Sequence[int] | None = None) -> None:
        """The supply returns: the drives boot as from power-on (module docstring)."""
        nodes = self._nodes(node_ids, "supply_restore")
        with self._lock:
            for d in nodes:
                d.supply_restore()
            self.wake_at(time.monotonic())

    def _port_named(self, channel: str, what: str) -> _Port:
        port = self._port_of.get(channel)
        if port is None:
            raise ValueError(f"{what}: no emulated channel {channel!r}; the channels are "
                             f"{', '.join(self.channels)}")
        return port

    def bus_off(self, channel: str) -> None:
        """Channel `channel` goes bus-off (module docstring): the master's side gets one
        bus-off error frame, then nothing travels either way."""
        port = self._port_named(channel, "bus_off")
        with self._lock:
            if port.off:
                return
            with contextlib.suppress(can.CanError):
                port.bus.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True,
                                          data=bytes(8), is_extended_id=False),
                              timeout=_SEND_TIMEOUT_S)
            port.off = True
            port.synced = False
            port.deferred = []
            self._set_stepping()
            # a step that waited only for this channel goes ahead without it
            if self._step_first is not None:
                if self.protocol == "ak_mit":
                    if self._all_commanded():
                        self._mit_step()
                elif self._stepping and all(p.synced for p in self._stepping):
                    self._sync_step()

    def bus_restore(self, channel: str) -> None:
        """Channel `channel` carries frames again (its drives stay as they reacted)."""
        port = self._port_named(channel, "bus_restore")
        with self._lock:
            if not port.off:
                return
            port.off = False
            self._set_stepping()
            for d in port.drives:
                if isinstance(d, Cia402Drive):
                    d.bus_recovered()

    def _set_stepping(self) -> None:
        self._stepping = [p for p in self._drive_ports if not p.off]
        self._stepping_drives = [d for p in self._stepping for d in p.drives]

    def port_off(self, index: int) -> bool:
        """Whether channel number `index` is bus-off."""
        return self._ports[index].off

    def stop(self) -> None:
        """Ask the thread to end (`run_emulator` joins it on exit)."""
        self._stop.set()

    @contextlib.contextmanager
    def paused(self) -> Iterator[None]:
        """Hold the emulator thread (for scripted bursts of frames in tests): frames sent
        meanwhile queue up and are handled in order, all before any timer runs, when the
        block ends."""
        with self._lock:
            yield

    # ---------------------------------------------------- used by the nodes
    def send(self, cob_id: int, data: bytes, port: int = 0) -> None:
        p = self._ports[port]
        if p.off:
            self.stats.bus_off_lost += 1
            return
        msg = can.Message(arbitration_id=cob_id, data=data, is_extended_id=False, check=False)
        try:
            p.bus.send(msg, timeout=_SEND_TIMEOUT_S)
        except can.CanOperationError:
            self.stats.tx_dropped += 1
            return
        self.stats.frames_out += 1

    def wake_at(self, t: float) -> None:
        if t < self._next_poll:
            self._next_poll = t

    def reading(self) -> Any:
        """The plant's sensor reading after the latest step (one `read` per step, so the
        plant's force noise draws as many numbers as a `SimBackend` run)."""
        if self._reading is None:
            self._reading = self.backend.read()
        return self._reading

    def reroute(self) -> None:
        """Rebuild each channel's CAN id → handler table (after a COB-ID or NMT change)."""
        for port in self._ports:
            self._route(port)

    def _route(self, port: _Port) -> None:
        routes: dict[int, list[Callable[[bytes], None]]] = {}

        def add(cob: int, fn: Callable[[bytes], None]) -> None:
            routes.setdefault(cob, []).append(fn)

        if self.protocol == "cia402" or not port.drives:
            add(0x000, functools.partial(self._on_nmt, port))
            for node in range(1, 128):
                add(0x700 + node, functools.partial(self._on_heartbeat, port, node))
            syncs: dict[int, tuple[list[Any], list[SensorNode]]] = {}
            for d in port.drives:
                syncs.setdefault(d.sync_cob_id, ([], []))[0].append(d)
                add(0x600 + d.node_id, d.on_sdo)
                for p in d.rpdos:
                    if d._pdo_valid(p):
                        add(d._pdo_cob(p), functools.partial(d.on_rpdo, p))
            for s in port.sensors:
                syncs.setdefault(0x080, ([], []))[1].append(s)
                add(0x600 + s.node_id, s.on_sdo)
            for cob, (drives, sensor_nodes) in syncs.items():
                add(cob, functools.partial(self._on_sync, port, drives, sensor_nodes))
        else:
            for m in port.drives:
                add(m.node_id, m.on_frame)
        table: dict[int, Callable[[bytes], None]] = {}
        for cob, fns in routes.items():
            if len(fns) == 1:
                table[cob] = fns[0]
            else:
                table[cob] = functools.partial(self._fan_out, tuple(fns))
        port.routes = table

    @staticmethod
    def _fan_out(fns: tuple[Callable[[bytes], None], ...], data: bytes) -> None:
        for fn in fns:
            fn(data)

    # -------------------------------------------------------------- handlers
    def _on_nmt(self, port: _Port, data: bytes) -> None:
        if len(data) != 2:
            self.stats.bad("nmt length")
            return
        command, node = data[0], data[1]
        if command not in (NMT_START, NMT_STOP, NMT_ENTER_PREOP, NMT_RESET_NODE,
                           NMT_RESET_COMM):
            self.stats.bad("nmt command")
            return
        for d in port.drives:
            if node == 0 or node == d.node_id:
                d.on_nmt(command)
        for s in port.sensors:
            if node == 0 or node == s.node_id:
                s.on_nmt(command)

    def _on_heartbeat(self, port: _Port, node: int, data: bytes) -> None:
        if len(data) != 1:
            self.stats.bad("heartbeat length")
            return
        now = time.monotonic()
        for d in port.drives:
            if d.node_id != node:
                d.on_heartbeat(node, now)

    def _on_sync(self, port: _Port, drives: list[Cia402Drive],
                 sensor_nodes: list[SensorNode], data: bytes) -> None:
        """One SYNC on `port`. The plant steps once every channel carrying drives has
        had its SYNC (at once with one such channel); each node then transmits (drives:
        the state after the step). A SYNC on a sensor-only channel while a step is
        pending waits for it; otherwise its sensors send the latest step's state."""
        if len(data) > 1:
            self.stats.bad("sync length")
            return
        self.stats.syncs += 1
        if self.protocol == "ak_mit":  # sensors only: AK channels carry no SYNC
            if not self._stepping:  # every motor channel bus-off: the SYNC is the cycle
                if port is self._clock_port():
                    self._mit_step()
                self._transmit(sensor_nodes)
            elif self._step_first is not None:
                port.deferred.extend(sensor_nodes)
            else:
                self._transmit(sensor_nodes)
            return
        for d in drives:
            d.sync_apply()
        if not self._stepping:  # every drive channel bus-off: the SYNC is the cycle
            if port is self._clock_port():
                self._step()
            self._transmit(sensor_nodes)
            return
        if not drives and not any(p.synced for p in self._stepping):
            self._transmit(sensor_nodes)
            return
        port.deferred.extend(drives)
        port.deferred.extend(sensor_nodes)
        if drives:
            port.synced = True
        if all(p.synced for p in self._stepping):
            self._sync_step()
        elif self._step_first is None:
            self._step_first = time.monotonic()
            self.wake_at(self._step_first + STEP_TIMEOUT_S)

    def _sync_step(self) -> None:
        """The CiA 402 plant step, then every deferred transmission."""
        self._step()
        self._step_first = None
        for p in self._ports:
            p.synced = False
        self._flush()

    def _flush(self) -> None:
        now = time.monotonic()
        for p in self._ports:
            nodes, p.deferred = p.deferred, []
            for node in nodes:
                node.sync_transmit()
                if isinstance(node, Cia402Drive):
                    node.tx_async(now)

    @staticmethod
    def _transmit(sensor_nodes: list[SensorNode]) -> None:
        for s in sensor_nodes:
            s.sync_transmit()

    def _step(self) -> None:
        tau, brake = self._tau, self._brake
        powered = self.powered
        for j, d in enumerate(self._drives):
            tau[j], brake[j] = d.actuation()
            if not powered:
                tau[j], brake[j] = 0.0, True
        self.backend.write_joints(tau, brake)
        self._reading = None
        self.stats.plant_steps += 1

    def mit_command_received(self, now: float) -> None:
        if self._step_first is None:
            self._step_first = now
            self.wake_at(now + STEP_TIMEOUT_S)
        if self._all_commanded():
            self._mit_step()

    def _clock_port(self) -> _Port | None:
        """With every drive channel bus-off, the channel whose SYNC steps the plant: the
        first sensor channel still carrying frames (one step per master cycle)."""
        return next((p for p in self._ports if p.sensors and not p.off), None)

    def _all_commanded(self) -> bool:
        """Every AK motor on a channel that is not bus-off has its command."""
        return all(m.commanded for m in self._stepping_drives)

    def _mit_step(self) -> None:
        self._step()
        for m in self._drives:
            m.after_step()
        self._step_first = None
        self._flush()

    # ------------------------------------------------------------------ loop
    def _start(self) -> None:
        buses = _open_buses(self.channels)
        for port, bus in zip(self._ports, buses, strict=True):
            port.bus = bus
        self.backend.open()
        self.reroute()
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name=f"can-emulator-{'+'.join(self.channels)}")
        self._thread.start()

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # re-raised by run_emulator on exit
            self._error = exc

    def _loop(self) -> None:
        bus, stats, lock = self._ports[0].bus, self.stats, self._lock
        clock = time.monotonic
        perf = time.perf_counter
        with lock:
            now = clock()
            for node in (*self._drives, *self._sensor_nodes):
                if isinstance(node, Cia402Drive):
                    node.boot(now)
                elif isinstance(node, SensorNode):
                    node.boot()
            self._next_poll = now
        while not self._stop.is_set():
            timeout = min(max(self._next_poll - clock(), 0.0), _IDLE_S)
            msg = bus.recv(timeout)  # every channel's frames (one shared queue)
            with lock:
                t0 = perf()
                # drain what is queued before the timers run, so that a thread that was
                # descheduled never declares a timeout for a frame waiting in its queue
                for _ in range(_DRAIN_MAX):
                    if msg is None or self._stop.is_set():
                        break
                    self._dispatch(msg)
                    msg = bus.recv(0.0)
                if msg is not None and not self._stop.is_set():
                    self._dispatch(msg)
                now = clock()
                if now >= self._next_poll:
                    self._poll(now)
                stats.busy_s += perf() - t0

    def _dispatch(self, msg: can.Message) -> None:
        stats = self.stats
        stats.frames_in += 1
        delay = time.time() - msg.timestamp
        if delay > stats.max_rx_delay_s:
            stats.max_rx_delay_s = delay
        port = self._port_of.get(msg.channel) if len(self._ports) > 1 else self._ports[0]
        if port is None:
            stats.bad("unknown channel")
        elif port.off:
            stats.bus_off_lost += 1
        elif msg.is_error_frame:
            stats.bad("error frame")
        elif msg.is_remote_frame:
            stats.bad("remote frame")
        elif msg.is_extended_id or msg.is_fd:
            stats.bad("unknown id")
        else:
            handler = port.routes.get(msg.arbitration_id)
            if handler is None:
                stats.bad("unknown id")
            else:
                handler(msg.data)

    def _poll(self, now: float) -> None:
        nxt = now + _IDLE_S
        for d in self._drives:
            nxt = min(nxt, d.poll(now))
        if self._step_first is not None:
            due = self._step_first + STEP_TIMEOUT_S
            if now >= due:  # a channel stayed silent: step with what has arrived
                if self.protocol == "ak_mit":
                    self._mit_step()
                else:
                    self._sync_step()
            else:
                nxt = min(nxt, due)
        self._next_poll = max(nxt, now)

    def _shutdown(self, join_timeout_s: float = 5.0) -> BaseException | None:
        """Stop and join the thread, shut the buses down; return the thread's exception."""
        self._stop.set()
        hung = False
        if self._thread is not None:
            self._thread.join(join_timeout_s)
            hung = self._thread.is_alive()
        for port in self._ports:
            if port.bus is not None:
                port.bus.shutdown()
        with self._lock:
            self.backend.close()
        if hung:
            return RuntimeError(f"emulator thread on {'+'.join(self.channels)!r} did not "
                                f"stop within {join_timeout_s} s")
        return self._error


@contextlib.contextmanager
def run_emulator(robot: str | Robot, protocol: str, channel: str | Sequence[str],
                 node_ids: list[int] | None = None, *, seed: int = 0, dt_s: float = 1e-3,
                 config: Any = None, sensors: Sequence[SensorSpec] = ()
                 ) -> Iterator[Emulator]:
    """Run the emulated drives of `robot` ("cia402" or "ak_mit", one per joint, node ids
    1..n by default) on the python-can virtual channel `channel` (or one channel per
    joint: a sequence), and the CANopen sensor nodes `sensors`, in one background
    thread; yield the `Emulator`. On exit the thread is joined and the buses shut down;
    an exception raised in the thread is re-raised here."""
    emu = Emulator(robot, protocol, channel, node_ids, seed=seed, dt_s=dt_s, config=config,
                   sensors=sensors)
    try:
        emu._start()
    except BaseException:
        emu._shutdown()
        raise
    try:
        yield emu
    except BaseException:
        err = emu._shutdown()
        if err is not None:
            raise err  # noqa: B904 - the thread's failure, with the body's as context
        raise
    err = emu._shutdown()
    if err is not None:
        raise err
