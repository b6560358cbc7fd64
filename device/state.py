"""What the game reads each frame: `HandState` (a DESIGN.md contract), its status values and
stop events, and the fixed table of stop reasons shared by the servo loop and shared memory.

Units: time [s], position [m], velocity [m/s], force [N], joint positions [rad], joint
velocities [rad/s], torques [N·m]; grip is 0..1 and [N].
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np


class Status(IntEnum):
    """Device status; its `name.lower()` is the string in `HandState.status`."""

    OK = 0
    PROTECTIVE_STOP = 1
    ESTOP = 2
    FAULT = 3

    @property
    def label(self) -> str:
        return self.name.lower()


class Reason(IntEnum):
    """Why the device stopped (or was released, or adapted what it renders without stopping:
    `STIFFNESS_SCALED`, `PASSIVITY_DAMPING`, logged with status ok); the code travels
    through shared memory."""

    NONE = 0
    TORQUE_NONFINITE = 1
    SENSOR_NONFINITE = 2
    SPEED_LIMIT = 3
    FORCE_LIMIT = 4
    LIMIT_SWITCH = 5
    HARD_STOP = 6
    ESTOP = 7
    GAME_STALLED = 8
    FEEDBACK_LOST = 9
    OVERRUN = 10
    PEER_LOST = 11
    RESET = 12
    SERVO_LOST = 13
    POSITION_IMPLAUSIBLE = 14
    DRIVE_FAULT = 15
    BUS_ERROR = 16
    POWER_CUT = 17
    DRIVE_STATE = 18
    STIFFNESS_SCALED = 19
    PASSIVITY_DAMPING = 20

    @property
    def text(self) -> str:
        return _REASON_TEXT[self]


_REASON_TEXT = {
    Reason.NONE: "",
    Reason.TORQUE_NONFINITE: "non-finite torque computed",
    Reason.SENSOR_NONFINITE: "non-finite sensor value read",
    Reason.SPEED_LIMIT: "handle speed limit exceeded",
    Reason.FORCE_LIMIT: "interaction force limit exceeded",
    Reason.LIMIT_SWITCH: "joint limit switch",
    Reason.HARD_STOP: "mechanical hard stop reached",
    Reason.ESTOP: "emergency stop",
    Reason.GAME_STALLED: "game stopped refreshing its field",
    Reason.FEEDBACK_LOST: "device feedback lost",
    Reason.OVERRUN: "servo loop overrun",
    Reason.PEER_LOST: "shared-memory peer vanished",
    Reason.RESET: "stop reset by operator",
    Reason.SERVO_LOST: "servo process not responding",
    Reason.POSITION_IMPLAUSIBLE: "joint position beyond the mechanical range (sensor fault)",
    Reason.DRIVE_FAULT: "drive fault (EMCY; the detail is its code)",
    Reason.BUS_ERROR: "CAN bus error or bus-off",
    Reason.POWER_CUT: "motor power cut (hard-wired emergency stop?)",
    Reason.DRIVE_STATE: "a drive left operation enabled",
    Reason.STIFFNESS_SCALED: "fields' summed stiffness above the passivity bound at this "
                             "posture: stiff fields scaled down (the detail is the scale)",
    Reason.PASSIVITY_DAMPING: "passivity observer: the rendering generated energy; damping "
                              "added (the detail is the energy in J)",
}

#: Safety levels after seed 000 (000_8f88779017f90984.txt, section 3.1).
LEVEL_SOFTWARE = 1
LEVEL_LIMIT_SWITCH = 2
LEVEL_HARD_STOP = 3
LEVEL_ESTOP = 4


@dataclass(frozen=True)
class StopEvent:
    """One safety event: servo time [s], safety level 1–4, reason and the status it caused.

    `detail` carries a number that makes the reason precise (the joint index for a limit
    switch, the measured value for a limit), NaN when there is none.
    """

    t: float
    level: int
    reason: Reason
    status: Status
    detail: float = float("nan")

    def describe(self) -> str:
        text = self.reason.text
        if self.reason in (Reason.LIMIT_SWITCH, Reason.HARD_STOP, Reason.POSITION_IMPLAUSIBLE
                           ) and np.isfinite(self.detail):
            text += f" (joint {int(self.detail) + 1})"  # the detail is the joint's index
        elif self.reason is Reason.DRIVE_FAULT and np.isfinite(self.detail):
            text += f" (0x{int(self.detail):04X})"  # the EMCY error code, as drives list it
        elif np.isfinite(self.detail):
            text += f" ({self.detail:.3g})"
        return f"t={self.t:.3f}s level {self.level}: {text} -> {self.status.label}"


@dataclass(frozen=True)
class HandState:
    """One snapshot of the device, as the game reads it."""

    t: float
    position: np.ndarray
    velocity: np.ndarray
    force: np.ndarray
    grip: float
    grip_force_n: float
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    status: str = "ok"
    reason: str = ""
    holding: bool = False
    field_gain: float = 1.0
    events: tuple[StopEvent, ...] = field(default_factory=tuple)
    #: the servo's passive-motion run (`device.passive_motion.PassiveStatus`), or None
    passive: Any = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"
