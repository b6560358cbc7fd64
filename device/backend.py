"""The device backend interface: what a backend must do (I/O hooks) and what it must not.

Like python-can's `BusABC`, a backend implements a few small hooks — `_open`, `_close`,
`_read` and `_write` — and this base owns the lifecycle: `open`/`close` are idempotent,
the class is a context manager, `close` leaves the device braked with zero torque, and
I/O on a closed backend is an error. Timing and safety belong to the servo loop
(`device.servo`), never to a backend.

Fault injection (`device.faults`): `inject_fault(fault)` makes the backend's readings
faulty from the next `read()` on, as the hazard would: the base applies the sensor kinds
itself on any backend (nan-sensor: a NaN in the force reading, every reading;
force-spike: one force reading of `FORCE_SPIKE_N`; encoder-jump: the joint's position
offset by its range plus 3 plausibility margins, every reading; feedback-loss: every
read raises `BackendError`, the lost-feedback fault) and hands the CAN kinds to the
hook `_inject_fault`, which only a CAN backend implements. Injected faults last until
the backend is opened again.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from device.faults import (
    CAN_KINDS,
    ENCODER_JUMP_MARGINS,
    FORCE_SPIKE_N,
    SENSOR_KINDS,
    Fault,
)
from device.robots.base import Robot
from device.safety import IMPLAUSIBLE_MARGIN_RAD
from device.state import Reason, Status


class BackendError(RuntimeError):
    """A backend could not read or write (lost feedback, bus error, closed backend).

    `status`, `reason` and `detail` say which stop the servo loop makes and why (a fault
    for lost feedback unless a backend says more, e.g. the CAN backend's EMCY code)."""

    status: Status = Status.FAULT
    reason: Reason = Reason.FEEDBACK_LOST
    detail: float = math.nan


@dataclass(slots=True)
class Sensors:
    """One reading: joint positions [rad] and velocities [rad/s], the handle force sensor
    [N] (force the human applies, base frame), grip (0..1 and [N]), and which joints sit
    on a mechanical hard stop (the simulator's level-3 contact, or a drive's flag) — None
    when none does, the common case, which the servo then checks at no cost."""

    q: np.ndarray
    v: np.ndarray
    force_n: np.ndarray
    grip: float
    grip_force_n: float
    hard_stop: np.ndarray | None = None


@dataclass
class HumanInput:
    """The patient's hand, for backends that simulate one: a force at the handle [N] made
    of a spring-damper towards an intended point (mouse intent, virtual patient) plus a
    direct force, capped at `max_force_n` (what the muscles can make), plus the arm's
    passive damping (tissue; not capped, present even in a limp arm); and the grip
    squeeze 0..1."""

    target: np.ndarray | None = None
    stiffness_n_per_m: float = 0.0
    damping_ns_per_m: float = 0.0
    force_n: np.ndarray = field(default_factory=lambda: np.zeros(3))
    max_force_n: float = 60.0
    grip: float = 0.0
    passive_damping_ns_per_m: float = 0.0
    #: a scheduled involuntary force the simulated plant renders on every step, not once
    #: per game frame: (t_on [s, servo time], duration [s], ramp [s], force [N], ux, uy,
    #: uz) gives force·pulse_envelope(t, t_on, duration, ramp)·u (a spasm whose timing
    #: must not depend on when the game's frames fall); () for none
    pulse: tuple[float, ...] = ()


PULSE_FLOATS = 7


def pulse_envelope(t: float, at_s: float, duration_s: float, ramp_s: float) -> float:
    """Activation 0..1 at t [s] of a pulse from `at_s` for `duration_s` [s]: zero outside
    (at_s, at_s + duration_s), one on [at_s + r, at_s + duration_s − r], raised-cosine
    ramps of r = min(ramp_s, duration_s / 2) [s] between."""
    tau = t - at_s
    if tau <= 0.0 or tau >= duration_s:
        return 0.0
    r = min(ramp_s, 0.5 * duration_s)
    if r <= 0.0:
        return 1.0
    s = min(1.0, tau / r, (duration_s - tau) / r)
    return 0.5 - 0.5 * math.cos(math.pi * s)


class Backend(ABC):
    """Base of device backends. Subclasses implement only the I/O hooks.

    `plant_runs_between_ticks` says whether the device keeps moving while the servo loop
    is late (true for hardware). A simulated plant advances only when written to, so a
    late tick cannot lose control of it; the servo loop's overrun stop applies only when
    this is true.
    """

    plant_runs_between_ticks: bool = True
    #: the hardware's joint torque limits [N·m] when below the model's `tau_max` (the
    #: servo then fits the torque into these, keeping the force's direction); None: none
    torque_limits_nm: np.ndarray | None = None
    #: whether joints can render a stiffness and damping in their own control loop
    #: (`write(..., local_gains=...)`: T-Motor AK motors in MIT mode); False: ignored
    supports_local_gains: bool = False
    #: the servo time [s] of the tick in progress, set by the servo core before it reads
    #: (a simulated plant renders a scheduled human pulse at it, so that a spasm lands on
    #: the servo's clock even when the real-time loop misses a period)
    servo_time_s: float = 0.0

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        self._is_open = False
        self.local_gains_refused = 0
        self.clear_faults()

    # ------------------------------------------------------------------ lifecycle
    @property
    def is_open(self) -> bool:
        return self._is_open

    def open(self) -> Backend:
        """Open the device (idempotent). Returns self."""
        if not self._is_open:
            self._open()
            self._is_open = True
            self.clear_faults()
        return self

    def close(self) -> None:
        """Brake with zero torque, then release the device (idempotent)."""
        if self._is_open:
            try:
                self._write(np.zeros(self.robot.nv), True)
            finally:
                self._close()
                self._is_open = False

    def __enter__(self) -> Backend:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------------ I/O
    def read(self) -> Sensors:
        """Read all sensors. Raises `BackendError` if the device gave no feedback."""
        if not self._is_open:
            raise BackendError(f"{type(self).__name__}: read on a closed backend")
        if self._faulty:
            return self._faulty_read()
        return self._read()

    def write(self, tau: np.ndarray, brake: bool,
              local_gains: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Command joint torques [N·m] (already checked and clamped by the servo loop) and
        the brake state.

        `local_gains` = (kp [N·m/rad], kd [N·m·s/rad]) per joint asks a backend that
        `supports_local_gains` to add, in each joint's own loop, kp·(q_meas − q) +
        kd·(v_meas − v) around the joint state of its latest reading, so that at that
        state the joint torque is `tau` and the stiffness and damping act between two
        servo ticks at the joint's own rate. Ignored with the brake and by backends
        without the capability; refused (counted in `local_gains_refused`, the plain
        torque written instead) unless both are finite, non-negative and one per joint."""
        if not self._is_open:
            raise BackendError(f"{type(self).__name__}: write on a closed backend")
        if local_gains is not None and not brake and self.supports_local_gains:
            kp, kd = (np.asarray(g, dtype=float) for g in local_gains)
            n = self.robot.nv
            if (kp.shape == kd.shape == (n,) and np.isfinite(kp).all()
                    and np.isfinite(kd).all() and (kp >= 0).all() and (kd >= 0).all()):
                self._write_local(tau, kp, kd)
                return
            self.local_gains_refused += 1
        self._write(tau, brake)

    # ------------------------------------------------------------ fault injection
    def inject_fault(self, fault: Fault) -> None:
        """Make the readings faulty from the next `read()` on (module docstring). The CAN
        kinds go to `_inject_fault`; a kind that is not the device's (game-stall,
        overrun, servo-kill) or a joint this robot lacks is a `ValueError`."""
        kind = fault.kind
        if kind in CAN_KINDS:
            self._inject_fault(fault)
            return
        if kind not in SENSOR_KINDS:
            raise ValueError(f"{kind} is not a device fault: the game loop or the real-time "
                             f"driver makes it, not {type(self).__name__}")
        if kind == "nan-sensor":
            self._nan_sensor = True
        elif kind == "force-spike":
            self._force_spikes += 1
        elif kind == "encoder-jump":
            j, nv = fault.joint, self.robot.nv
            if not 0 <= j < nv:
                raise ValueError(f"{fault.token()}: {self.robot.name} has joints 1–{nv}, "
                                 f"not {j + 1}")
            r = self.robot
            self._q_offset[j] += float(r.hard_upper[j] - r.hard_lower[j]) \
                + ENCODER_JUMP_MARGINS * IMPLAUSIBLE_MARGIN_RAD
        else:  # feedback-loss
            self._feedback_lost = True
        self._faulty = True

    def clear_faults(self) -> None:
        """Forget injected sensor faults (a re-opened device reads true again)."""
        self._faulty = False
        self._nan_sensor = False
        self._force_spikes = 0
        self._feedback_lost = False
        self._q_offset = np.zeros(self.robot.nv)

    def _faulty_read(self) -> Sensors:
        if self._feedback_lost:
            raise BackendError(f"{type(self).__name__}: no reading (feedback-loss injected)")
        s = self._read()
        if self._force_spikes:
            self._force_spikes -= 1
            s.force_n = np.array([0.0, 0.0, FORCE_SPIKE_N])
        if self._nan_sensor:
            s.force_n = np.array(s.force_n, dtype=float)
            s.force_n[0] = math.nan
        if self._q_offset.any():
            s.q = s.q + self._q_offset
        return s

    def _inject_fault(self, fault: Fault) -> None:
        """Make a CAN fault (bus-off, emcy, power-cut): only a CAN backend can."""
        raise ValueError(f"{fault.kind} needs --device can-emu")

    def set_human(self, human: HumanInput) -> None:  # noqa: B027 - optional hook
        """Set the simulated patient's hand; real hardware has a real one and ignores it."""

    # ---------------------------------------------------------------------- hooks
    def _open(self) -> None:  # noqa: B027 - optional hook
        """Acquire the device."""

    def _close(self) -> None:  # noqa: B027 - optional hook
        """Release the device."""

    @abstractmethod
    def _read(self) -> Sensors:
        """Return one reading."""

    @abstractmethod
    def _write(self, tau: np.ndarray, brake: bool) -> None:
        """Apply torques and brake state for the next period."""

    def _write_local(self, tau: np.ndarray, kp: np.ndarray, kd: np.ndarray) -> None:
        """Apply torques with local joint gains, brake released (backends that
        `supports_local_gains`; see `write`)."""
        raise NotImplementedError(f"{type(self).__name__} has no local joint gains")
