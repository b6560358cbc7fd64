"""The CAN backend against the drive emulator in one process (`--device can-emu`).

`EmulatedCanBackend` is a `device.backend.Backend` that, on `open`, starts the emulated
drives of the robot (`device.can.emulator.run_emulator`) on a fresh python-can `virtual`
channel and opens the real master (`device.can.master.CanBackend`, lockstep: the drives
step the Pinocchio plant on each SYNC the master sends) on the same channel; `close`
brakes through the master and then stops the emulator. Every joint command and every
joint reading crosses the virtual bus as CiA 402 PDOs or MIT-mode frames.

What does not cross the bus: the emulator emulates drives, not the handle's force sensor
or the grip sensor, so those two readings are taken from the emulated plant after the
master's reading of the same tick (the emulator thread is idle then: it steps only on
SYNC). The simulated patient's hand (`set_human`) goes to the plant, as with `SimBackend`.

The configuration is the robot's shipped one (`assets/can/<robot>.toml`, or
`<robot>_ak.toml` for MIT mode) with its drive bus moved onto the virtual channel; a
configuration whose drives sit on more than one bus is refused, because one emulator
serves one bus (one plant for all joints).
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path
from typing import Any

import numpy as np

from device.backend import Backend, HumanInput, Sensors
from device.robots.base import Robot

PROTOCOLS = ("cia402", "ak_mit")
_channels = itertools.count()


def emulated_config_path(robot: str, protocol: str) -> Path:
    """The shipped hardware description the emulated run uses."""
    from device.can.config import default_config_path

    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown CAN protocol {protocol!r}; valid: {', '.join(PROTOCOLS)}")
    path = default_config_path(robot)
    if protocol == "ak_mit":
        path = path.with_name(f"{robot}_ak.toml")
    if not path.is_file():
        raise ValueError(f"no shipped {protocol} configuration for {robot!r} ({path.name})")
    return path


def emulated_config(robot: str, protocol: str, channel: str) -> Any:
    """The shipped configuration of `robot` with its one drive bus on the virtual
    `channel` and without the sensor nodes (read from the plant, see the module
    docstring)."""
    from device.can.config import load_config

    path = emulated_config_path(robot, protocol)
    cfg = load_config(path)
    protocols = {j.protocol for j in cfg.joints}
    if protocols != {protocol}:
        raise ValueError(f"{path.name}: joints use {', '.join(sorted(protocols))}, "
                         f"not only {protocol}")
    buses = sorted({j.bus for j in cfg.joints})
    if len(buses) != 1:
        raise ValueError(f"{path.name}: {robot}'s drives sit on {len(buses)} buses "
                         f"({', '.join(buses)}); the emulator serves one bus, so "
                         f"--device can-emu supports robots whose drives share one bus")
    bus = dataclasses.replace(cfg.bus(buses[0]), interface="virtual", channel=channel)
    return dataclasses.replace(cfg, buses=(bus,), force_sensor=None, grip_sensor=None)


class EmulatedCanBackend(Backend):
    """The master and the emulated drives of `robot` on one virtual channel (see the
    module docstring). `protocol` is "cia402" or "ak_mit"."""

    plant_runs_between_ticks = False

    def __init__(self, robot: Robot, protocol: str = "cia402", seed: int = 0,
                 channel: str | None = None) -> None:
        super().__init__(robot)
        self.protocol = protocol
        self.seed = seed
        self.channel = channel or f"can-emu-{robot.name}-{next(_channels)}"
        self.config = emulated_config(robot.name, protocol, self.channel)
        self.torque_limits_nm = np.array(self.config.torque_limits_nm)
        self.emulator: Any = None
        self.master: Any = None
        self._cm: Any = None
        self._human: HumanInput | None = None

    @property
    def grip_full_scale_n(self) -> float:
        """The plant's grip full scale [N] (its default before the emulator runs)."""
        if self.emulator is not None:
            return float(self.emulator.backend.grip_full_scale_n)
        from device.sim.simulator import GRIP_FULL_SCALE_N

        return GRIP_FULL_SCALE_N

    def _open(self) -> None:
        from device.can.emulator import run_emulator
        from device.can.master import CanBackend, emulator_motor_configs

        cfg = self.config
        self._cm = run_emulator(self.robot.name, self.protocol, self.channel,
                                [j.node_id for j in cfg.joints], seed=self.seed,
                                config=emulator_motor_configs(cfg))
        self.emulator = self._cm.__enter__()
        try:
            if self._human is not None:
                self.emulator.set_human(self._human)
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
                self.master.close()
        finally:
            self.master = None
            self._stop_emulator()

    def _read(self) -> Sensors:
        s = self.master.read()
        plant = self.emulator.backend.read()  # idle between SYNCs: the force and grip
        return Sensors(s.q, s.v, np.array(plant.force_n), float(plant.grip),
                       float(plant.grip_force_n), s.hard_stop)

    def _write(self, tau: np.ndarray, brake: bool) -> None:
        self.master.write(tau, brake)

    def set_human(self, human: HumanInput) -> None:
        self._human = human
        if self.emulator is not None:
            self.emulator.set_human(human)
