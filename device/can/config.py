"""The hardware description of a CAN-connected robot: a TOML file, parsed and checked.

This module owns the file format and every check that can be made before a bus is opened
(names, ranges, ids, what the motors can give, the bus-load budget). It opens no bus.
`load_config(path)` reads a file, `parse_config(data, source)` a dict already read;
both return a `HardwareConfig` or raise `ConfigError` naming the file, the key path
(e.g. ``joint[2].gear_ratio``) and the valid range or choices (a file that is empty,
binary, not UTF-8 or not TOML is refused by `read_document` with its name).
`parse_config_all` gives every problem instead of the first (`device.can.check`, the
``check-config`` command). Shipped examples:
`default_config_path(robot)` and `assets/can/*.toml`.

Schema (every key listed; any other key is refused):

Top level
  ``robot``                     one of device.robots.KNOWN_ROBOTS (required).
  ``servo_rate_hz``             servo / SYNC rate [Hz], 100..5000, default 1000.
  ``feedback_timeout_periods``  servo periods without feedback before a joint counts as
                                lost, integer 1..50, default 3.
  ``ak_local_gains``            boolean, default false: the AK motors (MIT mode) render
                                the stiffness and damping of passive mode's tracking
                                spring in their own loop as well (`device.servo`, "local
                                joint gains"); needs ak_mit joints.

``[[bus]]`` (one or more)
  ``name``          unique name that joints and sensors refer to, e.g. "can0".
  ``interface``     a python-can interface name ("socketcan", "pcan", "kvaser",
                    "virtual", … — `can.interfaces.VALID_INTERFACES`).
  ``channel``       the interface's channel, a string ("can0", "PCAN_USBBUS1") or an
                    integer (kvaser 0).
  ``bitrate``       nominal bit rate [bit/s], integer 10_000..1_000_000.
  ``fd``            CAN FD, boolean, default false.
  ``data_bitrate``  data-phase bit rate [bit/s] with bit-rate switching, integer
                    bitrate..16_000_000; only with fd = true (omit for FD without BRS).

``[[joint]]`` (one per robot joint, in the robot's joint order)
  ``name``               the robot's joint name at this position (checked).
  ``bus``                a bus name.
  ``protocol``           "cia402" (CANopen drive, cyclic synchronous torque) or "ak_mit"
                         (T-Motor AK series, MIT mode).
  ``node_id``            CANopen node id or AK motor id, 1..127, unique per bus (sensors
                         included).
  ``gear_ratio``         motor turns per joint turn, > 0 (for ak_mit: any reduction
                         *after* the AK's own output, 1 if none).
  ``direction``          +1 or −1: sign of joint motion per positive motor motion.
  ``zero_offset_rad``    joint angle [rad] at which the motor position reads 0.
  ``torque_limit_nm``    joint-side torque limit [N·m], > 0, ≤ the robot model's
                         (`Robot.tau_max`) and ≤ what motor × gear can give (below).
  ``speed_limit_rad_s``  joint-side speed limit [rad/s], > 0 (ak_mit: ≤ the model's
                         velocity range / gear_ratio).
  cia402 only:
  ``encoder_counts_per_rev``  position counts per motor revolution (0x6064 units),
                              integer > 0; at the hard stops the position
                              must fit 0x6064's INTEGER32 counts.
  ``rated_torque_nm``         0x6076 motor rated torque [N·m] (0x6071 / 0x6077 are per
                              mille of it), > 0.
  ``max_torque_permille``     0x6072 max torque, per mille of rated, integer 1..32767,
                              default 1000; the drive can give rated_torque_nm ×
                              max_torque_permille / 1000 × gear_ratio at the joint.
  ak_mit only:
  ``model``                   a key of device.can.mit.AK_MODELS ("AK80-6", "AK80-9"); the
                              motor can give t_max_nm × gear_ratio at the joint, and its
                              position range ±p_max_rad must cover the joint's hard stops:
                              |gear_ratio × (q − zero_offset_rad)| ≤ p_max_rad.

``[force_sensor]`` and ``[grip_sensor]`` (optional; CANopen nodes sending one synchronous
TPDO every SYNC)
  ``node_id``            1..127, unique per bus.
  ``bus``                a bus name (not one carrying ak_mit motors).
  ``tpdo``               which TPDO, 1..4 (COB-ID 0x180 + 0x100·(tpdo − 1) + node_id).
  ``scale_n_per_count``  force per count [N], > 0: force sensor three INT16 (x, y, z) in a
                         6-byte TPDO, a number or a list of 3; grip sensor one INT16 in 2
                         bytes, a number.
  ``full_scale_n``       grip sensor only: the force read as grip 1.0 [N], > 0, default
                         200.

Conventions (motor side → joint side, ideal gear): q = zero_offset_rad + direction ·
θ_motor / gear_ratio; τ_joint = direction · gear_ratio · τ_motor. See the `JointConfig`
conversion methods.

Cross checks: every joint name and the count match the robot; bus names are unique and
every referenced bus exists; ak_mit motors are classical CAN only (fd = false) and never
share a bus with CANopen nodes (their replies use CAN id 0x000, CANopen's NMT); every bus
passes `budget.check_bus_load` at servo_rate_hz with limit 80 % (CiA 402 drives,
sensors' TPDOs and the SYNC, heartbeats, or AK command + reply per motor).
"""

from __future__ import annotations

import functools
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from device.can import budget
from device.can.mit import AK_MODELS, AKLimits

CONFIG_DIR = Path(__file__).resolve().parents[2] / "assets" / "can"
#: Shipped hardware descriptions: robot name → the default file.
DEFAULT_CONFIGS = {"rehab3d": "rehab3d.toml", "exo5": "exo5.toml", "wrex5": "wrex5.toml"}

PROTOCOLS = ("cia402", "ak_mit")
SERVO_RATE_RANGE_HZ = (100, 5000)
FEEDBACK_TIMEOUT_RANGE = (1, 50)
NODE_ID_RANGE = (1, 127)
BITRATE_RANGE = budget.NOMINAL_BITRATE_RANGE
DATA_BITRATE_MAX = budget.DATA_BITRATE_MAX
BUS_LOAD_LIMIT = 0.8
#: the largest position a CiA 402 drive reports (0x6064 position actual, INTEGER32)
POSITION_COUNTS_MAX = 2**31 - 1
GRIP_FULL_SCALE_N = 200.0

_TOP_KEYS = ("robot", "servo_rate_hz", "feedback_timeout_periods", "ak_local_gains", "bus",
             "joint", "force_sensor", "grip_sensor")
_BUS_KEYS = ("name", "interface", "channel", "bitrate", "fd", "data_bitrate")
_JOINT_COMMON = ("name", "bus", "protocol", "node_id", "gear_ratio", "direction",
                 "zero_offset_rad", "torque_limit_nm", "speed_limit_rad_s")
_JOINT_ONLY = {"cia402": ("encoder_counts_per_rev", "rated_torque_nm", "max_torque_permille"),
               "ak_mit": ("model",)}
_SENSOR_KEYS = {"force": ("node_id", "bus", "tpdo", "scale_n_per_count"),
                "grip": ("node_id", "bus", "tpdo", "scale_n_per_count", "full_scale_n")}
_SENSOR_AXES = {"force": 3, "grip": 1}


class ConfigError(ValueError):
    """A hardware description is unreadable, incomplete, out of range or over budget."""


# ------------------------------------------------------------------------ records
@dataclass(frozen=True)
class BusConfig:
    """One CAN bus: python-can `interface` and `channel`, nominal `bitrate` [bit/s], CAN FD
    and its `data_bitrate` [bit/s] (None: classical, or FD without bit-rate switching)."""

    name: str
    interface: str
    channel: str | int
    bitrate: int
    fd: bool = False
    data_bitrate: int | None = None


@dataclass(frozen=True)
class JointConfig:
    """One joint's drive. Protocol-specific fields are None for the other protocol."""

    index: int
    name: str
    bus: str
    protocol: str
    node_id: int
    gear_ratio: float
    direction: int
    zero_offset_rad: float
    torque_limit_nm: float
    speed_limit_rad_s: float
    encoder_counts_per_rev: int | None = None
    rated_torque_nm: float | None = None
    max_torque_permille: int | None = None
    model: str | None = None

    @property
    def limits(self) -> AKLimits | None:
        """The AK model's coding ranges (ak_mit), else None."""
        return AK_MODELS[self.model] if self.model is not None else None

    @property
    def max_joint_torque_nm(self) -> float:
        """What motor × gear can give at the joint [N·m] (cia402: rated × max torque per
        mille × gear; ak_mit: the model's t_max_nm × gear)."""
        if self.model is not None:
            return AK_MODELS[self.model].t_max_nm * self.gear_ratio
        assert self.rated_torque_nm is not None and self.max_torque_permille is not None
        return self.rated_torque_nm * self.max_torque_permille / 1000.0 * self.gear_ratio

    def joint_position_rad(self, motor_position_rad: float) -> float:
        """Joint angle [rad] from the motor's position [rad]."""
        return self.zero_offset_rad + self.direction * motor_position_rad / self.gear_ratio

    def motor_position_rad(self, joint_position_rad: float) -> float:
        """Motor position [rad] at joint angle [rad]."""
        return self.direction * self.gear_ratio * (joint_position_rad - self.zero_offset_rad)

    def joint_velocity_rad_s(self, motor_velocity_rad_s: float) -> float:
        """Joint velocity [rad/s] from the motor's [rad/s]."""
        return self.direction * motor_velocity_rad_s / self.gear_ratio

    def joint_torque_nm(self, motor_torque_nm: float) -> float:
        """Joint torque [N·m] from the motor's [N·m] (ideal gear)."""
        return self.direction * self.gear_ratio * motor_torque_nm

    def motor_torque_nm(self, joint_torque_nm: float) -> float:
        """Motor torque [N·m] that gives `joint_torque_nm` (ideal gear)."""
        return self.direction * joint_torque_nm / self.gear_ratio


@dataclass(frozen=True)
class SensorConfig:
    """A CANopen force ("force", 3 axes) or grip ("grip", 1 axis) sensor sending INT16
    counts in one synchronous TPDO; `scale_n_per_count` has one entry per axis [N]."""

    kind: str
    node_id: int
    bus: str
    tpdo: int
    scale_n_per_count: tuple[float, ...]
    full_scale_n: float | None = None

    @property
    def axes(self) -> int:
        return len(self.scale_n_per_count)

    @property
    def payload_bytes(self) -> int:
        """TPDO length [bytes]: one INT16 per axis."""
        return 2 * self.axes

    @property
    def cob_id(self) -> int:
        """The TPDO's default COB-ID (CiA 301)."""
        return 0x180 + 0x100 * (self.tpdo - 1) + self.node_id


@dataclass(frozen=True)
class HardwareConfig:
    """A checked hardware description; `source` is the file (or label) it came from."""

    source: str
    robot: str
    servo_rate_hz: float
    feedback_timeout_periods: int
    buses: tuple[BusConfig, ...]
    joints: tuple[JointConfig, ...]
    force_sensor: SensorConfig | None = None
    grip_sensor: SensorConfig | None = None
    ak_local_gains: bool = False

    @property
    def grip_full_scale_n(self) -> float:
        """The grip sensor's full scale [N] (grip = force / full scale);
        `GRIP_FULL_SCALE_N` without a grip sensor."""
        g = self.grip_sensor
        return float(g.full_scale_n) if g is not None and g.full_scale_n else \
            GRIP_FULL_SCALE_N

    @property
    def sensors(self) -> tuple[SensorConfig, ...]:
        return tuple(s for s in (self.force_sensor, self.grip_sensor) if s is not None)

    def bus(self, name: str) -> BusConfig:
        """The bus called `name` (`KeyError` naming the known ones otherwise)."""
        for b in self.buses:
            if b.name == name:
                return b
        raise KeyError(f"no bus {name!r}; buses: {', '.join(b.name for b in self.buses)}")

    @property
    def torque_limits_nm(self) -> tuple[float, ...]:
        """Every joint's torque limit [N·m], in joint order."""
        return tuple(j.torque_limit_nm for j in self.joints)

    def joints_on(self, bus_name: str) -> tuple[JointConfig, ...]:
        """The joints on bus `bus_name`, in joint order."""
        return tuple(j for j in self.joints if j.bus == bus_name)

    def sensors_on(self, bus_name: str) -> tuple[SensorConfig, ...]:
        return tuple(s for s in self.sensors if s.bus == bus_name)

    def bus_frames(self, bus_name: str) -> budget.CycleFrames:
        """The traffic of one bus per servo cycle (see `budget`)."""
        bus = self.bus(bus_name)
        return _bus_frames(bus, self.joints_on(bus_name), self.sensors_on(bus_name))

    def bus_load(self, bus_name: str) -> float:
        """Worst-case load of one bus at the servo rate (1.0 = 100 %)."""
        bus = self.bus(bus_name)
        return budget.bus_load(self.bus_frames(bus_name), self.servo_rate_hz, bus.bitrate,
                               fd=bus.fd, data_bitrate=bus.data_bitrate)


def _bus_frames(bus: BusConfig, joints: tuple[JointConfig, ...],
                sensors: tuple[SensorConfig, ...]) -> budget.CycleFrames:
    return bus_cycle_frames(bus, sum(j.protocol == "cia402" for j in joints),
                            sum(j.protocol == "ak_mit" for j in joints),
                            tuple(s.payload_bytes for s in sensors))


def bus_cycle_frames(bus: BusConfig, n_cia402: int, n_ak_mit: int,
                     sensor_payloads: tuple[int, ...] = ()) -> budget.CycleFrames:
    """The traffic per servo cycle of `n_cia402` CiA 402 drives, `n_ak_mit` AK motors and
    CANopen sensors with TPDOs of `sensor_payloads` [bytes] on `bus` (see `budget`)."""
    frames = budget.CycleFrames(())
    if n_cia402 or sensor_payloads:
        frames = budget.cia402_cycle(n_cia402, fd=bus.fd)
        if sensor_payloads:
            frames = frames + budget.sensor_cycle(sensor_payloads)
    if n_ak_mit:
        frames = frames + budget.ak_mit_cycle(n_ak_mit)
    return frames


# ------------------------------------------------------------------------ parsing
class _Skip(Exception):
    """A collecting parse (`parse_config_all`) cannot read this table on: its problem is
    recorded, the parse goes on with the next one."""


#: a value that failed its check in a collecting parse (its problem is recorded)
BAD: Any = type("Bad", (), {"__repr__": lambda self: "BAD"})()


def _finite(value: Any) -> bool:
    """A TOML number that is finite as a float (TOML integers are unbounded here)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


class _Table:
    """One TOML table being read: its key path for messages and the keys it may have.
    With `problems` None the first problem raises `ConfigError`; with a list each one is
    appended and the failed value reads as `BAD` (`bad` counts them)."""

    def __init__(self, source: str, path: str, data: Any, allowed: tuple[str, ...],
                 problems: list[str] | None = None) -> None:
        self.source, self.path, self.problems = source, path, problems
        self.bad = 0
        if not isinstance(data, Mapping):
            self.fail("", f"must be a table, got {type(data).__name__} {data!r}")
        self.data = data
        for key in data:
            if key not in allowed:  # a problem, but the table's own values stay usable
                self.report(key, f"unknown key; valid keys: {', '.join(allowed)}",
                            value_bad=False)

    def key(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path and key else (self.path or key)

    def report(self, key: str, message: str, value_bad: bool = True) -> Any:
        """A problem at `key`: raised (strict), or recorded and `BAD` returned (`bad`
        counts the values that failed)."""
        text = f"{self.source}: {self.key(key)}: {message}"
        if self.problems is None:
            raise ConfigError(text)
        self.problems.append(text)
        self.bad += value_bad
        return BAD

    def fail(self, key: str, message: str) -> None:
        """A problem after which this table cannot be read on (`_Skip` when collecting)."""
        self.report(key, message)
        raise _Skip

    def get(self, key: str, valid: str, default: Any = ...) -> Any:
        """The value at `key`, else `default`; a missing key without default fails."""
        if key in self.data:
            return self.data[key]
        if default is ...:
            return self.report(key, f"missing; expected {valid}")
        return default

    def string(self, key: str, choices: tuple[str, ...] | None = None) -> str:
        valid = f"one of {', '.join(repr(c) for c in choices)}" if choices else "a string"
        value = self.get(key, valid)
        if value is BAD:
            return value
        if not isinstance(value, str) or not value or (choices is not None
                                                       and value not in choices):
            return self.report(key, f"must be {valid if choices else 'a non-empty string'}, "
                                    f"got {value!r}")
        return value

    def integer(self, key: str, lo: int, hi: int | None, default: Any = ...) -> int:
        valid = f"an integer in {lo}..{hi}" if hi is not None else f"an integer ≥ {lo}"
        value = self.get(key, valid, default)
        if value is BAD:
            return value
        if (not isinstance(value, int) or isinstance(value, bool) or value < lo
                or (hi is not None and value > hi)):
            return self.report(key, f"must be {valid}, got {value!r}")
        return value

    def number(self, key: str, *, lo: float | None = None, hi: float | None = None,
               lo_open: bool = True, default: Any = ...) -> float:
        if lo is None:
            valid = "a finite number"
        elif hi is None:
            valid = f"a number {'>' if lo_open else '≥'} {lo:g}"
        else:
            valid = f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
        value = self.get(key, valid, default)
        if value is BAD:
            return value
        ok = _finite(value)
        if ok and lo is not None:
            ok = value > lo if lo_open else value >= lo
        if ok and hi is not None:
            ok = value <= hi
        if not ok:
            return self.report(key, f"must be {valid}, got {value!r}")
        return float(value)

    def boolean(self, key: str, default: bool) -> bool:
        value = self.get(key, "true or false", default)
        if value is not BAD and not isinstance(value, bool):
            return self.report(key, f"must be true or false, got {value!r}")
        return value


def _array(source: str, data: Mapping[str, Any], key: str,
           problems: list[str] | None = None) -> list[Any]:
    """The array of tables at `key` ([] after a problem recorded in `problems`)."""
    if key not in data:
        message = f"{source}: {key}: missing; expected one or more [[{key}]] tables"
    elif not isinstance(data[key], list) or not data[key]:
        message = (f"{source}: {key}: must be one or more [[{key}]] tables, "
                   f"got {type(data[key]).__name__} {data[key]!r}")
    else:
        return data[key]
    if problems is None:
        raise ConfigError(message)
    problems.append(message)
    return []


@functools.lru_cache(maxsize=8)
def robot_limits(name: str) -> tuple[tuple[str, ...], tuple[float, ...], tuple[float, ...],
                                    tuple[float, ...]]:
    """(joint names, tau_max [N·m], hard_lower, hard_upper [rad]) of a robot model
    (built once per process)."""
    from device.robots import load_robot

    robot = load_robot(name)
    return (tuple(robot.joint_names), tuple(map(float, robot.tau_max)),
            tuple(map(float, robot.hard_lower)), tuple(map(float, robot.hard_upper)))


def _interfaces() -> tuple[str, ...]:
    import can.interfaces

    return tuple(sorted(can.interfaces.VALID_INTERFACES))


def _parse_bus(source: str, i: int, data: Any,
               problems: list[str] | None = None) -> BusConfig:
    t = _Table(source, f"bus[{i}]", data, _BUS_KEYS, problems)
    name = t.string("name")
    interface = t.string("interface", _interfaces())
    channel = t.get("channel", "a string or an integer")
    if channel is not BAD and not ((isinstance(channel, str) and channel)
                                   or (isinstance(channel, int)
                                       and not isinstance(channel, bool))):
        channel = t.report("channel", f"must be a non-empty string or an integer, got "
                                      f"{channel!r}")
    bitrate = t.integer("bitrate", *BITRATE_RANGE)
    fd = t.boolean("fd", False)
    data_bitrate = None
    if "data_bitrate" in t.data and fd is not BAD:
        if not fd:
            data_bitrate = t.report("data_bitrate", "only valid with fd = true")
        elif bitrate is not BAD:
            data_bitrate = t.integer("data_bitrate", bitrate, DATA_BITRATE_MAX)
    if t.bad:
        raise _Skip
    return BusConfig(name, interface, channel, bitrate, fd, data_bitrate)


def _bus_name(t: _Table, buses: Mapping[str, BusConfig]) -> str:
    if not buses:  # only in a collecting parse: every [[bus]] had a problem
        return t.report("bus", "refers to a bus, but no [[bus]] table could be read")
    return t.string("bus", tuple(buses))


def _parse_joint(source: str, i: int, data: Any, buses: Mapping[str, BusConfig],
                 robot: str, problems: list[str] | None = None) -> JointConfig:
    names, tau_max, hard_lower, hard_upper = robot_limits(robot)
    allowed = _JOINT_COMMON + _JOINT_ONLY["cia402"] + _JOINT_ONLY["ak_mit"]
    t = _Table(source, f"joint[{i}]", data, allowed, problems)
    protocol = t.string("protocol", PROTOCOLS)
    for other, keys in _JOINT_ONLY.items():
        for key in keys:
            if protocol is not BAD and other != protocol and key in t.data:
                t.report(key, f"only valid with protocol {other!r}; valid keys for "
                              f"{protocol!r}: {', '.join(_JOINT_COMMON + _JOINT_ONLY[protocol])}")
    name = t.string("name")
    if name is not BAD and i < len(names) and name != names[i]:
        t.report("name", f"must be {names[i]!r} (robot {robot!r} joints in order: "
                         f"{', '.join(names)}), got {name!r}")
    bus = _bus_name(t, buses)
    node_id = t.integer("node_id", *NODE_ID_RANGE)
    gear = t.number("gear_ratio", lo=0.0)
    direction = t.get("direction", "+1 or -1")
    if direction is not BAD and (isinstance(direction, bool) or direction not in (1, -1)):
        direction = t.report("direction", f"must be +1 or -1, got {direction!r}")
    zero = t.number("zero_offset_rad")
    torque = t.number("torque_limit_nm", lo=0.0)
    speed = t.number("speed_limit_rad_s", lo=0.0)
    fields: dict[str, Any] = {}
    if protocol == "cia402":
        fields["encoder_counts_per_rev"] = t.integer("encoder_counts_per_rev", 1, 2**31 - 1)
        fields["rated_torque_nm"] = t.number("rated_torque_nm", lo=0.0)
        fields["max_torque_permille"] = t.integer("max_torque_permille", 1, 32767, 1000)
    elif protocol == "ak_mit":
        fields["model"] = t.string("model", tuple(AK_MODELS))
        if bus is not BAD and buses[bus].fd:
            t.report("bus", f"bus {bus!r} is CAN FD; AK motors are classical CAN only "
                            "(use a bus with fd = false)")
    if t.bad:
        raise _Skip  # only a joint read in full is checked against the model and budget
    joint = JointConfig(i, name, bus, protocol, node_id, gear, int(direction), zero, torque,
                        speed, **fields)
    if i < len(tau_max) and torque > tau_max[i]:
        t.report("torque_limit_nm", f"must be ≤ {tau_max[i]:g} N·m (robot {robot!r} model's "
                                    f"limit for {name}), got {torque:g}")
    capability = joint.max_joint_torque_nm
    if torque > capability * (1 + 1e-12):
        how = (f"{joint.model} t_max {joint.limits.t_max_nm:g} N·m × gear {gear:g}"
               if joint.limits else
               f"rated {joint.rated_torque_nm:g} N·m × {joint.max_torque_permille}‰ × gear "
               f"{gear:g}")
        t.report("torque_limit_nm", f"must be ≤ {capability:g} N·m ({how}), got {torque:g}")
    if joint.encoder_counts_per_rev is not None and i < len(hard_lower):
        counts = [joint.motor_position_rad(q) / (2 * math.pi) * joint.encoder_counts_per_rev
                  for q in (hard_lower[i], hard_upper[i])]
        if max(map(abs, counts)) > POSITION_COUNTS_MAX:
            t.report("encoder_counts_per_rev",
                     f"the hard stops [{hard_lower[i]:.4f}, {hard_upper[i]:.4f}] rad put the "
                     f"position at [{min(counts):.4g}, {max(counts):.4g}] counts, beyond the "
                     f"drive's INTEGER32 position (0x6064, ±{POSITION_COUNTS_MAX}); lower "
                     f"encoder_counts_per_rev × gear_ratio or move zero_offset_rad into "
                     f"the range, got {joint.encoder_counts_per_rev}")
    if joint.limits is not None:
        v_max = joint.limits.v_max_rad_s / gear
        if speed > v_max:
            t.report("speed_limit_rad_s", f"must be ≤ {v_max:g} rad/s ({joint.model} "
                                          f"±{joint.limits.v_max_rad_s:g} rad/s / gear "
                                          f"{gear:g}), got {speed:g}")
        if i < len(hard_lower):
            p = [joint.motor_position_rad(q) for q in (hard_lower[i], hard_upper[i])]
            if max(map(abs, p)) > joint.limits.p_max_rad:
                lo = hard_upper[i] - joint.limits.p_max_rad / gear
                hi = hard_lower[i] + joint.limits.p_max_rad / gear
                fix = (f"a zero offset in [{lo:.4f}, {hi:.4f}] rad fits" if lo <= hi else
                       f"no zero offset fits; gear_ratio ≤ "
                       f"{2 * joint.limits.p_max_rad / (hard_upper[i] - hard_lower[i]):.3g}")
                t.report("zero_offset_rad",
                         f"the hard stops [{hard_lower[i]:.4f}, {hard_upper[i]:.4f}] rad put "
                         f"the motor at [{min(p):.2f}, {max(p):.2f}] rad, outside the "
                         f"{joint.model}'s ±{joint.limits.p_max_rad:g} rad ({fix}), got "
                         f"{zero:g}")
    return joint


def _parse_sensor(source: str, kind: str, data: Any, buses: Mapping[str, BusConfig],
                  problems: list[str] | None = None) -> SensorConfig:
    key = f"{kind}_sensor"
    t = _Table(source, key, data, _SENSOR_KEYS[kind], problems)
    node_id = t.integer("node_id", *NODE_ID_RANGE)
    bus = _bus_name(t, buses)
    tpdo = t.integer("tpdo", 1, 4)
    axes = _SENSOR_AXES[kind]
    valid = "a number > 0" + (f" or a list of {axes} numbers > 0" if axes > 1 else "")
    raw = t.get("scale_n_per_count", valid)
    items = raw if isinstance(raw, list) and axes > 1 else [raw]
    if raw is not BAD and not ((len(items) == axes or not isinstance(raw, list))
                               and all(_finite(x) and x > 0 for x in items)):
        t.report("scale_n_per_count", f"must be {valid} [N per count], got {raw!r}")
    full_scale = None
    if kind == "grip":
        full_scale = t.number("full_scale_n", lo=0.0, default=GRIP_FULL_SCALE_N)
    if t.bad:
        raise _Skip
    scale = tuple(float(x) for x in items) * (axes if len(items) == 1 else 1)
    return SensorConfig(kind, node_id, bus, tpdo, scale, full_scale)


def parse_config(data: Mapping[str, Any], source: str) -> HardwareConfig:
    """Check a parsed TOML document (`source` names it in messages) and return the
    `HardwareConfig`; the first problem is a `ConfigError` (schema: module docstring)."""
    config = _parse(data, source, None)
    assert config is not None
    return config


def parse_config_all(data: Any, source: str
                     ) -> tuple[HardwareConfig | None, tuple[str, ...]]:
    """Every problem of a parsed TOML document, not only the first (each message as
    `parse_config` would raise it), and the `HardwareConfig` when the document could be
    read into one (it is usable only without problems). A table that cannot be read (not
    a table, a field of the wrong type) is left out of the cross checks; the joints are
    checked only against a valid `robot`, the buses' budgets only with a valid
    `servo_rate_hz`."""
    problems: list[str] = []
    config = _parse(data, source, problems)
    return config, tuple(problems)


def _parse(data: Any, source: str, problems: list[str] | None) -> HardwareConfig | None:
    """`parse_config` (`problems` None: the first problem raises) or `parse_config_all`
    (each problem appended to `problems`; None when no config can be built)."""
    from device.robots import KNOWN_ROBOTS

    def problem(message: str) -> None:
        if problems is None:
            raise ConfigError(message)
        problems.append(message)

    try:
        top = _Table(source, "", data, _TOP_KEYS, problems)
    except _Skip:
        return None
    robot = top.string("robot", KNOWN_ROBOTS)
    rate = top.number("servo_rate_hz", lo=SERVO_RATE_RANGE_HZ[0], hi=SERVO_RATE_RANGE_HZ[1],
                      lo_open=False, default=1000.0)
    timeout = top.integer("feedback_timeout_periods", *FEEDBACK_TIMEOUT_RANGE, 3)
    local_gains = top.boolean("ak_local_gains", False)

    buses: dict[str, BusConfig] = {}
    for i, raw in enumerate(_array(source, data, "bus", problems)):
        try:
            bus = _parse_bus(source, i, raw, problems)
        except _Skip:
            continue
        if bus.name in buses:
            problem(f"{source}: bus[{i}].name: {bus.name!r} is already used; bus names "
                    "must be unique")
            continue
        buses[bus.name] = bus

    joints: list[JointConfig] = []
    if robot is not BAD:
        names = robot_limits(robot)[0]
        raw_joints = _array(source, data, "joint", problems)
        for i, raw in enumerate(raw_joints):
            try:
                joints.append(_parse_joint(source, i, raw, buses, robot, problems))
            except _Skip:
                continue
        if raw_joints and len(raw_joints) != len(names):
            problem(f"{source}: joint: robot {robot!r} has {len(names)} joints "
                    f"({', '.join(names)}), got {len(raw_joints)} [[joint]] tables")
    elif "joint" in data:
        problem(f"{source}: joint: not checked, as robot is not valid (each [[joint]] is "
                f"checked against the robot model's joints)")

    sensors: dict[str, SensorConfig] = {}
    for kind in ("force", "grip"):
        if f"{kind}_sensor" in data:
            try:
                sensors[kind] = _parse_sensor(source, kind, data[f"{kind}_sensor"], buses,
                                              problems)
            except _Skip:
                continue

    used: dict[tuple[str, int], str] = {}
    nodes = [(f"joint[{j.index}]", j.bus, j.node_id) for j in joints]
    nodes += [(f"{s.kind}_sensor", s.bus, s.node_id) for s in sensors.values()]
    for where, bus_name, node_id in nodes:
        other = used.setdefault((bus_name, node_id), where)
        if other != where:
            problem(f"{source}: {where}.node_id: {node_id} is already used by {other} on bus "
                    f"{bus_name!r}; node ids must be unique per bus (1..127)")

    if local_gains is True and not any(j.protocol == "ak_mit" for j in joints):
        problem(f"{source}: ak_local_gains: true needs ak_mit joints (CiA 402 drives in "
                f"cyclic synchronous torque mode have no local gains); remove it or set it "
                f"to false")
    if BAD in (robot, rate, timeout, local_gains):
        return None
    config = HardwareConfig(source, robot, rate, timeout, tuple(buses.values()),
                            tuple(joints), sensors.get("force"), sensors.get("grip"),
                            local_gains)
    for i, bus in enumerate(config.buses):
        on_bus = config.joints_on(bus.name)
        if any(j.protocol == "ak_mit" for j in on_bus) and (
                config.sensors_on(bus.name) or any(j.protocol == "cia402" for j in on_bus)):
            problem(f"{source}: bus[{i}] ({bus.name}): ak_mit motors cannot share a bus with "
                    "CANopen nodes (AK replies use CAN id 0x000, CANopen's NMT); put them on "
                    "separate buses")
            continue
        try:
            budget.check_bus_load(config.bus_frames(bus.name), rate, bus.bitrate, fd=bus.fd,
                                  data_bitrate=bus.data_bitrate, limit=BUS_LOAD_LIMIT,
                                  what=f"bus {bus.name!r}")
        except budget.BusBudgetError as e:
            problem(f"{source}: bus[{i}] ({bus.name}): {e}")
    return config


def read_document(path: str | Path) -> dict[str, Any]:
    """The TOML document at `path`, as a dict; a `ConfigError` naming the file when it
    cannot be read, is empty, is binary (a NUL byte), is not UTF-8 text, is not valid
    TOML (a truncated file usually is not) or nests too deeply to parse."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror or e}") from e
    if not raw.strip():
        raise ConfigError(f"{path}: the file is empty; expected a TOML hardware "
                          f"description (examples: {CONFIG_DIR}/*.toml)")
    nul = raw.find(b"\x00")
    if nul >= 0:
        raise ConfigError(f"{path}: not a text file (a NUL byte at offset {nul}); expected "
                          f"a TOML hardware description")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not UTF-8 text (byte 0x{raw[e.start]:02x} at offset "
                          f"{e.start}); a TOML file must be UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from e
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML here: arrays or tables nested too "
                          f"deeply to read") from None
    if not data:
        raise ConfigError(f"{path}: holds no settings (only comments or blank lines); "
                          f"expected a TOML hardware description (examples: "
                          f"{CONFIG_DIR}/*.toml)")
    return data


def load_config(path: str | Path) -> HardwareConfig:
    """Read and check the TOML hardware description at `path` (`ConfigError` on any
    problem, naming the file: `read_document`, then `parse_config`)."""
    return parse_config(read_document(path), str(Path(path)))


def default_config_path(robot: str) -> Path:
    """The shipped hardware description of `robot` (illustrative values; an installation
    replaces them with its own). `assets/can/rehab3d_ak.toml` is an AK-motor alternative
    for rehab3d."""
    if robot not in DEFAULT_CONFIGS:
        raise ConfigError(f"no shipped hardware description for robot {robot!r}; "
                          f"available: {', '.join(DEFAULT_CONFIGS)}")
    return CONFIG_DIR / DEFAULT_CONFIGS[robot]
