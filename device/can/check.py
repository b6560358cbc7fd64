"""What an integrator checks in a hardware description before a robot is connected
(``python main.py check-config FILE.toml``).

`check_config(path)` reads the file (`device.can.config.read_document`: an unreadable,
empty, binary, non-UTF-8 or non-TOML file is refused with its name), collects every
problem of it, not only the first (`device.can.config.parse_config_all`: every field,
each joint against the robot model — name, torque limit against the model's
`Robot.tau_max` and what motor × gear can give, the position coding over the model's hard
stops, an AK's speed range — and each bus's load against the 80 % budget), and works out
for every joint and every bus what was compared: the limits side by side, the load at the
servo rate, the highest servo rate that fits and how many drives or motors of the bus's
kind would fit at this rate. It returns a `CheckReport`; `ok` says whether the robot can
run on this description, `lines()` are the summary the command prints and `problems`
the reasons it cannot.

Pure: no bus is opened, nothing is printed or written. Units: N·m, rad, rad/s, Hz,
bit/s; loads are fractions of the bus's time (1.0 = 100 %).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from device.can import budget
from device.can.config import (
    BUS_LOAD_LIMIT,
    NODE_ID_RANGE,
    POSITION_COUNTS_MAX,
    SERVO_RATE_RANGE_HZ,
    BusConfig,
    ConfigError,
    HardwareConfig,
    JointConfig,
    bus_cycle_frames,
    parse_config_all,
    read_document,
    robot_limits,
)


@dataclass(frozen=True)
class JointCheck:
    """One joint's drive against the robot model: torque limits [N·m] (the file's, the
    model's, what motor × gear can give), the speed limit and, for AK motors, their
    range [rad/s], the model's hard stops [rad] and the motor position they mean, in the
    position coding's `position_unit` (CiA 402: 0x6064 counts; AK: rad of the motor),
    against what the coding holds (± `position_max`)."""

    index: int
    name: str
    protocol: str
    bus: str
    node_id: int
    torque_limit_nm: float
    model_torque_nm: float
    drive_torque_nm: float
    speed_limit_rad_s: float
    speed_max_rad_s: float | None
    hard_stops_rad: tuple[float, float]
    position_range: tuple[float, float]
    position_max: float
    position_unit: str


@dataclass(frozen=True)
class BusCheck:
    """One bus's budget at the servo rate: `load` against `limit`, the highest servo rate
    [Hz, 10 Hz steps] under the limit, and how many drives or motors of `node_kind` would
    fit on it at the servo rate with its sensors (`nodes_fit`, at most the 127 node ids)."""

    name: str
    description: str
    joints: tuple[str, ...]
    sensors: tuple[str, ...]
    rate_hz: float
    load: float
    limit: float
    max_rate_hz: int
    node_kind: str
    nodes: int
    nodes_fit: int

    @property
    def fits(self) -> bool:
        return self.load <= self.limit


@dataclass(frozen=True)
class CheckReport:
    """The result of `check_config`: `problems` (each naming the file and the key),
    the config when the file could be read into one, and what was compared."""

    source: str
    problems: tuple[str, ...]
    config: HardwareConfig | None = None
    joints: tuple[JointCheck, ...] = ()
    buses: tuple[BusCheck, ...] = ()

    @property
    def ok(self) -> bool:
        """The robot can run on this description: it was read and nothing is wrong."""
        return self.config is not None and not self.problems

    def lines(self) -> list[str]:
        """The summary: what the file describes and each joint's and bus's figures."""
        c = self.config
        if c is None:
            return [f"{self.source}: not checked further (see the problems)"]
        out = [f"{self.source}: robot {c.robot}, servo {c.servo_rate_hz:g} Hz, feedback "
               f"timeout {c.feedback_timeout_periods} periods "
               f"({1e3 * c.feedback_timeout_periods / c.servo_rate_hz:g} ms)"]
        for j in self.joints:
            speed = (f"speed limit {j.speed_limit_rad_s:g} rad/s" +
                     (f" (AK range {j.speed_max_rad_s:.4g})" if j.speed_max_rad_s else ""))
            out.append(f"  joint {j.index} {j.name}: {j.protocol} on {j.bus} node {j.node_id}; "
                       f"torque limit {j.torque_limit_nm:g} N·m (model {j.model_torque_nm:g}, "
                       f"drive {j.drive_torque_nm:.4g}); {speed}; hard stops "
                       f"[{j.hard_stops_rad[0]:.4f}, {j.hard_stops_rad[1]:.4f}] rad -> "
                       f"position [{j.position_range[0]:.6g}, {j.position_range[1]:.6g}] "
                       f"{j.position_unit} of ±{j.position_max:.6g}")
        if not self.buses and c.buses:
            out.append("  buses: no figures, as not every joint and sensor could be read")
        for b in self.buses:
            carries = ", ".join(b.joints + b.sensors) or "nothing"
            verdict = "within" if b.fits else "OVER"
            out.append(f"  bus {b.name} ({b.description}): {carries}; load {b.load:.1%} at "
                       f"{b.rate_hz:g} Hz, {verdict} the {b.limit:.0%} limit; would fit: a "
                       f"servo rate up to {b.max_rate_hz} Hz, or at {b.rate_hz:g} Hz up to "
                       f"{b.nodes_fit} {b.node_kind}{'s' if b.nodes_fit != 1 else ''} (it has "
                       f"{b.nodes})")
        return out


def check_config(path: str | Path) -> CheckReport:
    """Check the hardware description at `path` as an integrator would (module
    docstring); never raises for a bad file: its problems are in the report."""
    source = str(Path(path))
    try:
        data = read_document(path)
    except ConfigError as e:
        return CheckReport(source, (str(e),))
    config, problems = parse_config_all(data, source)
    if config is None:
        return CheckReport(source, problems)
    n_model = len(robot_limits(config.robot)[0])  # a joint past the model's is a problem
    joints = tuple(_joint_check(config, j) for j in config.joints if j.index < n_model)
    # a bus's figures only when all of its traffic is known: every joint and sensor read
    complete = (len(config.joints) == n_model
                == len(data.get("joint", ())) and all(
                    (f"{k}_sensor" in data) == (getattr(config, f"{k}_sensor") is not None)
                    for k in ("force", "grip")))
    buses = tuple(_bus_check(config, b) for b in config.buses) if complete else ()
    return CheckReport(source, problems, config, joints, buses)


def _joint_check(config: HardwareConfig, j: JointConfig) -> JointCheck:
    _, tau_max, hard_lower, hard_upper = robot_limits(config.robot)
    lo, hi = hard_lower[j.index], hard_upper[j.index]
    motor = sorted(j.motor_position_rad(q) for q in (lo, hi))
    if j.limits is not None:
        span, coding, unit = motor, j.limits.p_max_rad, "rad"
        speed_max: float | None = j.limits.v_max_rad_s / j.gear_ratio
    else:
        assert j.encoder_counts_per_rev is not None
        span = [m / (2 * math.pi) * j.encoder_counts_per_rev for m in motor]
        coding, unit, speed_max = float(POSITION_COUNTS_MAX), "counts", None
    return JointCheck(j.index, j.name, j.protocol, j.bus, j.node_id, j.torque_limit_nm,
                      tau_max[j.index], j.max_joint_torque_nm, j.speed_limit_rad_s,
                      speed_max, (lo, hi), (span[0], span[1]), coding, unit)


def _load(bus: BusConfig, frames: budget.CycleFrames, rate_hz: float) -> float:
    return budget.bus_load(frames, rate_hz, bus.bitrate, fd=bus.fd,
                           data_bitrate=bus.data_bitrate)


def _bus_check(config: HardwareConfig, bus: BusConfig) -> BusCheck:
    joints = config.joints_on(bus.name)
    sensors = config.sensors_on(bus.name)
    payloads = tuple(s.payload_bytes for s in sensors)
    frames = config.bus_frames(bus.name)
    rate = config.servo_rate_hz
    load = _load(bus, frames, rate)
    # the load is linear in the rate: per-cycle bits × rate + per-second bits
    per_hz = _load(bus, frames, 2.0) - _load(bus, frames, 1.0)
    fixed = _load(bus, frames, 1.0) - per_hz
    room = (BUS_LOAD_LIMIT - fixed) / per_hz if per_hz > 0 else math.inf
    max_rate = (SERVO_RATE_RANGE_HZ[1] if room >= SERVO_RATE_RANGE_HZ[1]
                else max(0, math.floor(room / 10) * 10))
    kind = "ak_mit" if any(j.protocol == "ak_mit" for j in joints) else "cia402"
    fit = 0
    for n in range(NODE_ID_RANGE[1] - len(sensors) + 1):
        counts = (0, n) if kind == "ak_mit" else (n, 0)
        if _load(bus, bus_cycle_frames(bus, *counts, payloads), rate) > BUS_LOAD_LIMIT:
            break
        fit = n
    speed = f"{bus.bitrate / 1e6:g} Mbit/s" + (
        f", FD {bus.data_bitrate / 1e6:g} Mbit/s data" if bus.fd and bus.data_bitrate
        else ", FD" if bus.fd else "")
    return BusCheck(bus.name, f"{bus.interface} {bus.channel}, {speed}",
                    tuple(j.name for j in joints), tuple(f"{s.kind}_sensor" for s in sensors),
                    rate, load, BUS_LOAD_LIMIT, max_rate,
                    "motor" if kind == "ak_mit" else "drive", len(joints), fit)
