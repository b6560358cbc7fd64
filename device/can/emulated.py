"""The CAN backend against the drive emulator in one process (`--device can-emu`).

`EmulatedCanBackend` is a `device.backend.Backend` that, on `open`, starts the emulated
drives and sensor nodes of the robot (`device.can.emulator.run_emulator`) on fresh
python-can `virtual` channels, one per bus of the robot's configuration, and opens the
real master (`device.can.master.CanBackend`, lockstep: the plant steps once per servo
tick, when every drive bus has had its SYNC, or, for AK motors, when every motor has
had its command) on the same channels; `close` brakes through the master and then stops
the emulator. Every joint command, every joint reading and the force and grip readings
cross the virtual buses, as CiA 402 PDOs, MIT-mode frames and the sensors' TPDOs. The
simulated patient's hand (`set_human`) goes to the plant, as with `SimBackend`.

The configuration is the robot's shipped one (`assets/can/<robot>.toml`, or
`<robot>_ak.toml` for MIT mode) with each bus moved onto its own virtual channel
(``<channel>-<bus name>``); all its joints must use `protocol`.

**Fault injection** (`Backend.inject_fault` hands the CAN kinds of `device.faults` to
`_inject_fault`): the fault is made in the emulator at the next `write`, where the
emulator is idle (the previous step's frames are all in), so the first SYNC or command
that meets it is that write's and a lockstep run stays deterministic up to the stop (after
a bus-off the drives on the dead bus react on their own wall-clock timers, as their
heartbeat watchdog always has). What each makes:

- ``bus-off``: the bus of the first joint (its drive's bus, e.g. rehab3d's ``can0``) goes
  bus-off (`Emulator.bus_off`: nothing travels on it, and the master's controller
  reports it with a bus-off error frame);
- ``emcy[:CODE]``: the first joint's drive faults with EMCY CODE (`Emulator.inject_emcy`),
  one of `device.can.emulator.EMCY_CODES`; CiA 402 only — AK motors in MIT mode have no
  EMCY, which is refused;
- ``power-cut``: every drive loses its supply (`Emulator.supply_cut`: dark, zero torque,
  brake). The power stays off for the rest of the run; when an emulator's
  `supply_restore` brings it back, the drives boot in NMT PRE-OPERATIONAL with their
  defaults and the master, latched, keeps braking.

`check_can_fault(fault, robot)` (and `EmulatedCanBackend.check_fault`) refuses what this
device cannot make; a run calls it before it starts.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np

from device.backend import Backend, HumanInput, Sensors
from device.faults import CAN_KINDS, Fault
from device.robots.base import Robot

PROTOCOLS = ("cia402", "ak_mit")
_SUFFIX = {"cia402": "cia402", "ak_mit": "ak"}
_channels = itertools.count()


def _shipped_config(robot: str, protocol: str | None) -> Any:
    """The shipped hardware description the emulated run uses, loaded: `<robot>.toml`
    (None: whichever protocol it uses), or the variant `<robot>_ak.toml` /
    `<robot>_cia402.toml` when `<robot>.toml` uses another protocol."""
    from device.can.config import default_config_path, load_config

    if protocol is not None and protocol not in PROTOCOLS:
        raise ValueError(f"unknown CAN protocol {protocol!r}; valid: {', '.join(PROTOCOLS)}")
    base = default_config_path(robot)
    if protocol is None:
        return load_config(base)
    tried = (base, base.with_name(f"{robot}_{_SUFFIX[protocol]}.toml"))
    for path in tried:
        if path.is_file():
            cfg = load_config(path)
            if {j.protocol for j in cfg.joints} == {protocol}:
                return cfg
    raise ValueError(f"no shipped {protocol} configuration for {robot!r} (looked for "
                     f"{' and '.join(p.name for p in tried)})")


def emulated_config(robot: str, protocol: str | None, channel: str) -> Any:
    """The shipped configuration of `robot` with each of its buses on the virtual channel
    ``f"{channel}-{bus name}"``; all its joints use one protocol (`protocol` if given)."""
    cfg = _shipped_config(robot, protocol)
    protocols = {j.protocol for j in cfg.joints}
    if len(protocols) != 1:
        raise ValueError(f"{Path(cfg.source).name}: joints use "
                         f"{', '.join(sorted(protocols))}, not one protocol")
    buses = tuple(dataclasses.replace(b, interface="virtual", channel=f"{channel}-{b.name}")
                  for b in cfg.buses)
    return dataclasses.replace(cfg, buses=buses)


def emulator_motor_configs(config: Any) -> list[Any]:
    """The emulator's `MotorConfig` per joint for a hardware description, in the
    emulator's conventions, so that `run_emulator(..., config=emulator_motor_configs(c))`
    behaves as the hardware `c` describes (the emulator reads zero offsets differently:
    CiA 402 as position counts at q = 0, AK as motor radians at q = 0)."""
    from device.can.emulator import MotorConfig

    out = []
    for j in config.joints:
        if j.protocol == "cia402":
            zero = round(-j.direction * j.zero_offset_rad * j.gear_ratio
                         * j.encoder_counts_per_rev / math.tau)
            out.append(MotorConfig(gear_ratio=j.gear_ratio,
                                   counts_per_rev=j.encoder_counts_per_rev,
                                   rated_torque_nm=j.rated_torque_nm, direction=j.direction,
                                   zero_offset_counts=zero))
        else:
            out.append(MotorConfig(gear_ratio=j.gear_ratio, direction=j.direction,
                                   zero_offset_rad=-j.direction * j.gear_ratio
                                   * j.zero_offset_rad, ak_model=j.model))
    return out


def emulator_sensors(cfg: Any) -> list[Any]:
    """The emulated sensor nodes matching `cfg`'s force and grip sensors."""
    from device.can.emulator import SensorSpec

    return [SensorSpec(s.kind, s.node_id, cfg.bus(s.bus).channel, s.tpdo,
                       s.scale_n_per_count, s.full_scale_n) for s in cfg.sensors]


def check_can_fault(fault: Fault, robot: str, protocol: str | None = None) -> None:
    """Refuse, with a `ValueError` naming what would be valid, a CAN fault the emulated
    `robot` (its shipped configuration, `protocol` if given) cannot make: a kind that is
    not a CAN one, `emcy` on AK motors (MIT mode has no EMCY), an EMCY code the emulated
    drive does not raise (`device.can.emulator.EMCY_CODES`). Pure but for reading the
    shipped configuration; call it before a run starts."""
    from device.can.emulator import EMCY_CODES

    if fault.kind not in CAN_KINDS:
        raise ValueError(f"{fault.token()}: not a CAN fault; the CAN faults are "
                         f"{', '.join(CAN_KINDS)}")
    if fault.kind != "emcy":
        return
    if protocol is None:
        protocol = _shipped_config(robot, None).joints[0].protocol
    if protocol != "cia402":
        valid = ", ".join(k for k in CAN_KINDS if k != "emcy")
        raise ValueError(
            f"{fault.token()}: {robot}'s joints are T-Motor AK motors in MIT mode (protocol "
            f"{protocol}), which has no EMCY (a CANopen CiA 301 service, CiA 402 drives "
            f"only); the CAN faults valid here: {valid}")
    code = fault.emcy_code
    if code not in EMCY_CODES:
        valid = ", ".join(f"0x{c:04X} ({name})" for c, name in EMCY_CODES.items())
        raise ValueError(f"{fault.token()}: EMCY code 0x{code:04X} is not one the emulated "
                         f"drive raises; valid codes: {valid}")


class EmulatedCanBackend(Backend):
    """The master and the emulated drives and sensors of `robot` on virtual channels
    (see the module docstring). `protocol` is "cia402", "ak_mit" or None (the shipped
    configuration's); `channel` the prefix of the channel names (default: a fresh one)."""

    plant_runs_between_ticks = False

    def __init__(self, robot: Robot, protocol: str | None = None, seed: int = 0,
                 channel: str | None = None) -> None:
        super().__init__(robot)
        self.seed = seed
        self.channel = channel or f"can-emu-{robot.name}-{next(_channels)}"
        self.config = emulated_config(robot.name, protocol, self.channel)
        self.protocol: str = self.config.joints[0].protocol
        self.supports_local_gains = bool(self.config.ak_local_gains)  # AK configs only
        self.torque_limits_nm = np.array(self.config.torque_limits_nm)
        self.emulator: Any = None
        self.master: Any = None
        self._last_error: Any = None
        self._cm: Any = None
        self._human: HumanInput | None = None
        self._human_pending = False
        #: what each injected CAN fault did, in order: (fault, description)
        self.faults_made: list[tuple[Fault, str]] = []

    @property
    def grip_full_scale_n(self) -> float:
        """The grip sensor's full scale [N] (the config's; the plant uses the same)."""
        return float(self.config.grip_full_scale_n)

    @property
    def last_error(self) -> Any:
        """The master's latched stop (`CanBackendError`: its message names the bus, node
        and code), None before any; kept after `close`."""
        return self._last_error if self.master is None else self.master.last_error

    def _open(self) -> None:
        from device.can.emulator import run_emulator
        from device.can.master import CanBackend

        cfg = self.config
        self._cm = run_emulator(self.robot.name, self.protocol,
                                [cfg.bus(j.bus).channel for j in cfg.joints],
                                [j.node_id for j in cfg.joints], seed=self.seed,
                                config=emulator_motor_configs(cfg),
                                sensors=emulator_sensors(cfg))
        self.emulator = self._cm.__enter__()
        try:
            if self._human is not None:
                self.emulator.set_human(self._human)
                self._human_pending = False
            self.master = CanBackend(self.robot, cfg, lockstep=True)
            self.master.open()
        except BaseException:
            self._stop_emulator()
            raise

    def _stop_emulator(self) -> None:
        cm, self._cm = self._cm, None
        if cm is not None:
            cm.__exit__(None, None, None)

    def _close(self) -> None:
        try:
            if self.master is not None:
                self._last_error = self.master.last_error
                self.master.close()
        finally:
            self.master = None
            self._stop_emulator()

    def _read(self) -> Sensors:
        return self.master.read()

    def _write(self, tau: np.ndarray, brake: bool) -> None:
        self._make_faults()
        self._hand_over()
        self.master.write(tau, brake)

    def _write_local(self, tau: np.ndarray, kp: np.ndarray, kd: np.ndarray) -> None:
        self._make_faults()
        self._hand_over()
        self.master.write(tau, False, (kp, kd))

    # ------------------------------------------------------------ fault injection
    def check_fault(self, fault: Fault) -> None:
        """`check_can_fault` for this backend's robot and protocol."""
        check_can_fault(fault, self.robot.name, self.protocol)

    def clear_faults(self) -> None:
        """Forget injected faults, the CAN ones not yet made included."""
        super().clear_faults()
        self._can_pending: list[Fault] = []

    def _inject_fault(self, fault: Fault) -> None:
        """Check the fault, then make it at the next `write` (module docstring)."""
        self.check_fault(fault)
        self._can_pending.append(fault)

    def _make_faults(self) -> None:
        pending = self._can_pending
        while pending and self.emulator is not None:
            fault = pending.pop(0)
            emu, cfg = self.emulator, self.config
            first = cfg.joints[0]
            if fault.kind == "bus-off":
                bus = cfg.bus(first.bus)
                emu.bus_off(bus.channel)
                joints = ", ".join(j.name for j in cfg.joints_on(bus.name))
                what = f"bus {bus.name!r} ({joints}) bus-off"
            elif fault.kind == "emcy":
                emu.inject_emcy(first.node_id, fault.emcy_code)
                what = f"EMCY {fault.arg} from node {first.node_id} ({first.name})"
            else:
                emu.supply_cut()
                what = (f"supply cut to every drive (nodes "
                        f"{', '.join(str(j.node_id) for j in cfg.joints)})")
            self.faults_made.append((fault, what))

    def _hand_over(self) -> None:
        if self.emulator is not None:  # the tick's servo time, for a scheduled pulse
            self.emulator.backend.servo_time_s = self.servo_time_s
        if self._human_pending and self.emulator is not None:
            # the emulator is idle here (the previous step's frames are all in), so the
            # hand applies from the coming step on, as `SimBackend.set_human` does
            self._human_pending = False
            self.emulator.set_human(self._human)

    def set_human(self, human: HumanInput) -> None:
        """The simulated hand, handed to the plant at the next `write`: set now, it would
        race the plant step of the SYNC the last `write` sent (the emulator thread may be
        in it), and a lockstep run would depend on thread timing."""
        self._human = human
        self._human_pending = True
