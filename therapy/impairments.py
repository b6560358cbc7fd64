"""Virtual patient impairments: the laws that modify the patient's hand input every frame.

Owns the impairment laws (spasticity, scripted spasms, tremor, reduced range of motion,
fatigue, slacking), their combination per impairment level (`ImpairmentParams`,
`PRESET_IMPAIRMENTS`, `build_impairments`) and the patient `SPEC` of the passive-mode
contract (`parse_patient_spec` → `PatientSpec`, or `SpecError` naming the bad part).
Each impairment is an `therapy.virtual_patient.Impairment`: a callable `(t [s],
HandState, HumanInput) -> HumanInput` that `VirtualPatient.act` applies in order; each
returns a new `HumanInput` (`dataclasses.replace`) and never modifies its inputs.
Randomness (tremor phase and direction) comes only from the session's seeded
`numpy.random.Generator`, drawn when the list is built, so a seeded session is
reproducible.

Two kinds of impairment:

- *Voluntary* ones change what the patient intends or can make: `RangeOfMotion` clips
  the intended point, `Fatigue` and `Slacking` scale the arm's stiffness, voluntary
  damping and force cap (`max_force_n`). They come first in a list.
- *Involuntary* forces (`Spasticity`, `SpasmResistance`, `Tremor`) are added to the
  direct force `force_n` by `add_involuntary_force`. The simulator caps the hand's whole
  spring-plus-direct force at `max_force_n`, but a reflex is not limited by the patient's
  voluntary strength: so each raises the cap by the magnitude of its force and, when the
  voluntary force is already saturated at the current state, folds the saturation into
  `force_n`. At the frame's state the hand's force is then exactly the previous force
  plus the added one; within the frame a saturated voluntary force changes by k·Δx
  instead of staying at its cap (≈ 0.5 N over a 60 Hz frame at 0.15 m/s with the
  moderate arm's 200 N/m). They come after the voluntary ones (a scaling of
  `max_force_n` after them would scale their headroom too).

Laws (SI units; t is the device time [s], v the handle velocity [m/s]):

- Spasticity (Lance 1980, "a motor disorder characterised by a velocity-dependent
  increase in tonic stretch reflexes"): F = −b_s·(|v| − v_th)·v/|v| for |v| > v_th,
  else 0, its magnitude capped at `max_force_n`. Isotropic at the hand: the direction
  dependence of the stretched muscles is not modelled.
- Spasm (`Spasm`, the SPEC's `spasm:at=T,for=D,force=F`): a force of F newtons (at most
  `MAX_SPASM_FORCE_N`, 5 kN) resisting the motion from T for D seconds (D at least 1 ms,
  ending within a day), F·s(t) with a raised-cosine onset and offset of `SPASM_RAMP_S`
  (50 ms; D/2 when D < 100 ms) inside [T, T + D]:
  s = ½ − ½·cos(π·min(1, (t − T)/r, (T + D − t)/r)), so the force is continuous with a
  continuous slope. The force opposes the hand's velocity at the spasm's onset (low-pass
  filtered with `MOTION_TAU_S` = 0.2 s so that a tremor does not tilt it; moving: |v| >
  `MOVING_MPS`) and keeps that direction until the spasm ends: a spasm is the
  contraction of the muscles the motion stretched, whose pull does not turn with the
  hand, and a force that followed the velocity frame by frame would be a delayed Coulomb
  friction that chatters (in the simulator it drove ±20 N lateral oscillations). A spasm
  that starts with the hand at rest resists the direction it last moved in, or, if it
  never moved, the intended motion (target − position); with neither there is nothing to
  resist and the force stays zero until there is. Overlapping spasms are refused: with
  them "a force of F newtons" would have no single meaning; touching ones are allowed.
- Tremor: F = A·sin(2π·f·t + φ)·u, one random phase φ ∈ [0, 2π) and one random unit
  direction u per session. Tremor after stroke is uncommon (Holmes tremor, for one, is
  slow, below ~5 Hz); the presets use a small 4–5 Hz tremor mainly as a stimulus for the
  smoothness metrics (SPARC, LDLJ).
- Reduced range of motion: the intended point is clipped per axis to a box
  [`lower_m`, `upper_m`] (presets: the workspace centre ± `rom_fraction` × half edges).
  Where the patient cannot intend to go, only the robot can take the hand. (`relaxed`,
  for passive mode, makes the intended point the hand's own position.)
- Fatigue (time on task): stiffness, voluntary damping and force cap × g(t) with
  g = g_min + (1 − g_min)·exp(−(t − t0)/τ), decreasing monotonically from 1 to the floor
  g_min. A softer arm follows its own minimum-jerk plan with more lag, so movements also
  become slower; the plan's durations themselves belong to `VirtualPatient.speed`.
- Slacking (Emken, Benitez, Reinkensmeyer 2007; Wolbrecht et al. 2008; the human motor
  system reduces effort when errors are small): an effort e ∈ [e_min, 1], starting at 1,
  scales stiffness, voluntary damping and force cap. The robot's help share is estimated
  from the tracking error the patient experiences, h = clip(1 − (|target − x| − d0)/d1,
  0, 1): 1 when the hand is where the patient means it to be (d0 a dead band for natural
  variability), 0 when it lags by d0 + d1 or more. The law is de/dt = −(h − h_th)/τ,
  integrated each frame and clipped to [e_min, 1]: under sustained help (robot keeps the
  error small) e falls at (1 − h_th)/τ per second to e_min; when the robot stops
  helping, the weakened arm lags, h drops below h_th and e recovers at up to h_th/τ per
  second. The robot's own force is not observable here — `HandState.force` is the
  patient's output, which the patient's spring makes from that same error — so the error
  is the signal, as in Emken's error-and-effort model. With no intended point, e holds.

Presets (`PRESET_IMPAIRMENTS`; the project's choices, ordered by severity like
`therapy.virtual_patient.PRESETS`): spasticity thresholds 0.3 / 0.2 / 0.1 m/s and gains
5 / 12 / 25 N·s/m, capped at 10 / 20 / 30 N (an assumed order of magnitude, not a
measurement: reflex torques of a few N·m at the elbow at 100–200 °/s, mapped to the hand
through a ~0.3 m forearm lever),
tremor 0.3 / 0.8 / 1.5 N, range 1.0 / 0.85 / 0.6 of the workspace half edges, fatigue to
0.85 / 0.75 / 0.6 with τ = 30 / 20 / 10 min, slacking to e_min 0.7 / 0.5 / 0.4 with
τ = 20 / 15 / 10 s. Healthy has none. The passive-mode circle of seed 000 (40 cm in 32 s,
≈ 0.04 m/s) stays below every spasticity threshold.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from device.backend import HumanInput, pulse_envelope
from device.state import HandState
from therapy.virtual_patient import (
    PRESETS,
    Impairment,
    PatientPreset,
    VirtualPatient,
    scale_voluntary,
)
from therapy.workspace import Workspace

#: Onset and offset ramp of a scripted spasm [s] (raised cosine).
SPASM_RAMP_S = 0.05
#: Hand speed above which the hand counts as moving, for a spasm's direction [m/s].
MOVING_MPS = 0.02
#: Time constant of the low-pass filter on the hand velocity that gives a spasm the
#: direction of motion [s]: the motion, not a tremor's 4–6 Hz wobble on it.
MOTION_TAU_S = 0.2
#: Smallest intended displacement that gives a spasm a direction at rest [m].
INTENT_MIN_M = 1e-4
#: Largest force a scripted spasm may have [N]: far above what an arm can push at the
#: hand (a few hundred newtons) and 40 x the device's 120 N protective stop, so every
#: meaningful spasm and every test of that stop fits; a larger one is a typo (and near
#: 1e154 N the hand force's square no longer fits a float).
MAX_SPASM_FORCE_N = 5000.0
#: Shortest scripted spasm [s]: one servo period; a shorter one would act on no tick.
MIN_SPASM_S = 1e-3
#: Latest end of a scripted spasm [s of exercise time]: a day, longer than any session
#: (beyond 2^53 s a float time cannot even tell one second from the next).
MAX_SPASM_END_S = 86400.0
#: The SPEC's spasm part, for error messages.
SPASM_SYNTAX = "spasm:at=T,for=D,force=F"


class SpecError(ValueError):
    """A malformed patient SPEC: the message names the part (counted from 1, the preset
    being part 1), quotes the offending fragment and says what would be valid."""


# --------------------------------------------------------------------------- helpers
def _vec3(name: str, value: object) -> np.ndarray:
    a = np.asarray(value, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a finite 3-vector, got {value!r}")
    return a


def _num(x: float) -> str:
    """The shortest text that parses back to exactly x ("70" for 70.0)."""
    text = repr(float(x))
    return text[:-2] if text.endswith(".0") else text


def _unit(v: np.ndarray, eps: float) -> np.ndarray | None:
    n = float(np.linalg.norm(v))
    return v / n if n > eps else None


def add_involuntary_force(hand: HandState, human: HumanInput, force_n: np.ndarray
                          ) -> HumanInput:
    """`human` with an involuntary force `force_n` [N] added at the handle, not limited by
    the patient's voluntary strength (see the module docstring): `force_n` is added to
    the direct force and its magnitude to `max_force_n`; a voluntary force saturated at
    the hand's current state is folded into the direct force first, so that at this
    state the simulated hand force is exactly the previous one plus `force_n`."""
    f = np.asarray(force_n, dtype=float)
    if not np.any(f):
        return replace(human)
    x = np.asarray(hand.position, dtype=float)
    v = np.asarray(hand.velocity, dtype=float)
    f0 = np.asarray(human.force_n, dtype=float)
    voluntary = f0 - human.damping_ns_per_m * v
    if human.target is not None:
        voluntary = voluntary + human.stiffness_n_per_m * (np.asarray(human.target) - x)
    cap = float(human.max_force_n)
    mag = float(np.linalg.norm(voluntary))
    if mag > cap:  # the simulator would scale it down to the cap: keep exactly that
        f0 = f0 + voluntary * (max(cap, 0.0) / mag - 1.0)
    return replace(human, force_n=f0 + f, max_force_n=max(cap, 0.0) + float(np.linalg.norm(f)))


# ------------------------------------------------------------------------ spasticity
def spasticity_force_n(velocity_mps: np.ndarray, threshold_mps: float, gain_ns_per_m: float,
                       max_force_n: float = math.inf) -> np.ndarray:
    """Stretch-reflex resistance [N] at hand velocity v [m/s]: −b·(|v| − v_th)·v/|v| above
    the threshold speed v_th [m/s], zero at or below it; magnitude ≤ `max_force_n` [N]."""
    v = np.asarray(velocity_mps, dtype=float)
    speed = float(np.linalg.norm(v))
    if speed <= threshold_mps or gain_ns_per_m == 0.0:
        return np.zeros(3)
    mag = min(gain_ns_per_m * (speed - threshold_mps), max_force_n)
    return -mag * v / speed


@dataclass(frozen=True)
class Spasticity:
    """Velocity-dependent resistance (`spasticity_force_n`) added to the hand's force."""

    threshold_mps: float
    gain_ns_per_m: float
    max_force_n: float = math.inf

    def __post_init__(self) -> None:
        if not (math.isfinite(self.threshold_mps) and self.threshold_mps >= 0):
            raise ValueError(f"Spasticity.threshold_mps must be >= 0 m/s, got "
                             f"{self.threshold_mps!r}")
        if not (math.isfinite(self.gain_ns_per_m) and self.gain_ns_per_m >= 0):
            raise ValueError(f"Spasticity.gain_ns_per_m must be >= 0 N·s/m, got "
                             f"{self.gain_ns_per_m!r}")
        if not self.max_force_n > 0:
            raise ValueError(f"Spasticity.max_force_n must be > 0 N, got {self.max_force_n!r}")

    def __call__(self, t: float, hand: HandState, human: HumanInput) -> HumanInput:
        f = spasticity_force_n(hand.velocity, self.threshold_mps, self.gain_ns_per_m,
                               self.max_force_n)
        return add_involuntary_force(hand, human, f)


# ---------------------------------------------------------------------------- spasms
@dataclass(frozen=True)
class Spasm:
    """A scripted spasm: `force_n` [N] resisting the motion from `at_s` [s] for
    `duration_s` [s], with raised-cosine ramps of `ramp_s` [s] (at most half the
    duration) inside that interval."""

    at_s: float
    duration_s: float
    force_n: float
    ramp_s: float = SPASM_RAMP_S

    def __post_init__(self) -> None:
        if not (math.isfinite(self.at_s) and self.at_s >= 0):
            raise ValueError(f"Spasm.at_s must be a finite time >= 0 s, got {self.at_s!r}")
        if not (math.isfinite(self.duration_s) and self.duration_s >= MIN_SPASM_S):
            raise ValueError(f"Spasm.duration_s must be finite and > 0 s (at least "
                             f"{MIN_SPASM_S:g} s, one servo period), got {self.duration_s!r}")
        if not (math.isfinite(self.force_n) and 0 < self.force_n <= MAX_SPASM_FORCE_N):
            raise ValueError(f"Spasm.force_n must be > 0 N and at most {MAX_SPASM_FORCE_N:g} N, "
                             f"got {self.force_n!r}")
        if not (math.isfinite(self.ramp_s) and self.ramp_s >= 0):
            raise ValueError(f"Spasm.ramp_s must be >= 0 s, got {self.ramp_s!r}")
        if not self.at_s + self.duration_s <= MAX_SPASM_END_S:
            raise ValueError(f"Spasm must end within {MAX_SPASM_END_S:g} s (a day) of exercise "
                             f"time, got at_s + duration_s = {self.at_s!r} + "
                             f"{self.duration_s!r}")

    @property
    def end_s(self) -> float:
        """When the spasm's force is back to zero [s]."""
        return self.at_s + self.duration_s

    def envelope(self, t: float) -> float:
        """The spasm's activation 0..1 at time t [s] (`spasm_envelope`)."""
        return spasm_envelope(t, self.at_s, self.duration_s, self.ramp_s)

    def spec(self) -> str:
        """This spasm as a SPEC part (`spasm:at=T,for=D,force=F`)."""
        return (f"spasm:at={_num(self.at_s)},for={_num(self.duration_s)},"
                f"force={_num(self.force_n)}")


def spasm_envelope(t: float, at_s: float, duration_s: float, ramp_s: float = SPASM_RAMP_S
                   ) -> float:
    """Activation 0..1 at t [s] of a spasm from `at_s` for `duration_s` [s]: zero outside
    (at_s, at_s + duration_s), one on [at_s + r, at_s + duration_s − r], raised-cosine
    ramps of r = min(ramp_s, duration_s / 2) [s] between (`device.backend.pulse_envelope`,
    the law the simulated plant renders a scheduled spasm with)."""
    return pulse_envelope(t, at_s, duration_s, ramp_s)


def check_no_overlap(spasms: Sequence[Spasm]) -> None:
    """Raise ValueError if two spasms act at the same time (touching ones are allowed)."""
    ordered = sorted(spasms, key=lambda s: s.at_s)
    for a, b in zip(ordered, ordered[1:], strict=False):
        if b.at_s < a.end_s:
            raise ValueError(f"spasm {b.spec()!r} overlaps spasm {a.spec()!r} "
                             f"({a.at_s:g} s to {a.end_s:g} s); spasms must not overlap")


#: A scheduled spasm is handed to the plant this long [s] before its onset: many game
#: frames, so that a game held up (a busy machine) still hands it over in time; its
#: direction is fixed then (0.25 s of a 0.05 m/s circle of 20 cm radius turns it 0.06 rad).
SCHEDULE_LOOKAHEAD_S = 0.25


class SpasmResistance:
    """The scripted spasms of a session as one impairment: F·s(t) newtons against the
    motion (direction law in the module docstring), added as an involuntary force.
    Stateful: it filters the hand's velocity, remembers the direction the hand last moved
    in while no spasm acted, and holds each spasm's direction from its onset."""

    def __init__(self, spasms: Sequence[Spasm], scheduled: bool = False) -> None:
        self.spasms = tuple(sorted(spasms, key=lambda s: s.at_s))
        check_no_overlap(self.spasms)
        #: hand each spasm to the plant as a scheduled pulse (`HumanInput.pulse`, rendered
        #: on every servo step) instead of a force held for the frame: its timing is then
        #: the servo's, whatever driver steps the device (passive mode, assessments)
        self.scheduled = scheduled
        self._held_for: Spasm | None = None
        self._moved: np.ndarray | None = None  # unit direction the hand last moved in
        self._held: np.ndarray | None = None   # the acting spasm's resisted direction
        self._v_mps: np.ndarray | None = None   # low-pass filtered hand velocity [m/s]
        self._t_last: float | None = None

    def force_magnitude_n(self, t: float) -> float:
        """The spasms' force magnitude [N] at time t [s], before its direction."""
        return sum(s.force_n * s.envelope(t) for s in self.spasms)

    @property
    def direction(self) -> np.ndarray | None:
        """The unit direction of the motion the acting spasm resists (None when no spasm
        acts or there is nothing to resist)."""
        return None if self._held is None else self._held.copy()

    def __call__(self, t: float, hand: HandState, human: HumanInput) -> HumanInput:
        mag = self.force_magnitude_n(t)
        v = np.asarray(hand.velocity, dtype=float)
        if self._v_mps is None or self._t_last is None:
            self._v_mps = v.copy()
        else:
            a = 1.0 - math.exp(-max(0.0, t - self._t_last) / MOTION_TAU_S)
            self._v_mps = self._v_mps + a * (v - self._v_mps)
        self._t_last = t
        moving = _unit(self._v_mps, MOVING_MPS)
        if self.scheduled:
            return self._pulse(t, hand, human, moving)
        if mag == 0.0:
            if moving is not None:
                self._moved = moving
            self._held = None
            return replace(human)
        if self._held is None:  # onset: the motion now, the last one, or the intended one
            u = self._onset_direction(hand, human, moving)
            if u is None:
                return replace(human)
            self._held = u
        return add_involuntary_force(hand, human, -mag * self._held)

    def _onset_direction(self, hand: HandState, human: HumanInput,
                         moving: np.ndarray | None) -> np.ndarray | None:
        """The direction a spasm resists from its onset: the motion now, the last one, or
        the intended one (None: nothing to resist)."""
        if moving is not None:
            self._moved = moving
        u = self._moved
        if u is None and human.target is not None:
            u = _unit(np.asarray(human.target, dtype=float)
                      - np.asarray(hand.position, dtype=float), INTENT_MIN_M)
        return u

    def _pulse(self, t: float, hand: HandState, human: HumanInput,
               moving: np.ndarray | None) -> HumanInput:
        """The scheduled form: the spasm acting now or starting within
        SCHEDULE_LOOKAHEAD_S, as `HumanInput.pulse` (in this impairment's clock), its
        direction fixed when it is first scheduled by the same law as at an onset."""
        spasm = next((s for s in self.spasms
                      if s.end_s > t and s.at_s <= t + SCHEDULE_LOOKAHEAD_S), None)
        if spasm is None:
            if moving is not None:
                self._moved = moving
            self._held, self._held_for = None, None
            return replace(human)
        if self._held_for is not spasm:
            u = self._onset_direction(hand, human, moving)
            if u is None:
                return replace(human)
            self._held, self._held_for = u, spasm
        d = -self._held
        return replace(human, pulse=(spasm.at_s, spasm.duration_s, spasm.ramp_s,
                                     spasm.force_n, float(d[0]), float(d[1]), float(d[2])))


# ---------------------------------------------------------------------------- tremor
def tremor_force_n(t: float, amplitude_n: float, frequency_hz: float, phase_rad: float,
                   direction: np.ndarray) -> np.ndarray:
    """Tremor force [N] at t [s]: A·sin(2π·f·t + φ) along the unit `direction`."""
    return amplitude_n * math.sin(2.0 * math.pi * frequency_hz * t + phase_rad) * np.asarray(
        direction, dtype=float)


@dataclass(frozen=True)
class Tremor:
    """A sinusoidal tremor force (`tremor_force_n`) added to the hand's force;
    `Tremor.random` draws its phase and direction from the session's generator."""

    amplitude_n: float
    frequency_hz: float
    phase_rad: float = 0.0
    direction: tuple[float, float, float] = (1.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.amplitude_n) and self.amplitude_n >= 0):
            raise ValueError(f"Tremor.amplitude_n must be >= 0 N, got {self.amplitude_n!r}")
        if not (math.isfinite(self.frequency_hz) and self.frequency_hz > 0):
            raise ValueError(f"Tremor.frequency_hz must be > 0 Hz, got {self.frequency_hz!r}")
        d = _vec3("Tremor.direction", self.direction)
        u = _unit(d, 1e-12)
        if u is None:
            raise ValueError("Tremor.direction must be a non-zero 3-vector")
        object.__setattr__(self, "direction", tuple(float(c) for c in u))

    @classmethod
    def random(cls, amplitude_n: float, frequency_hz: float, rng: np.random.Generator
               ) -> Tremor:
        """A tremor with phase uniform on [0, 2π) and direction uniform on the sphere."""
        phase = float(rng.uniform(0.0, 2.0 * math.pi))
        d = rng.normal(0.0, 1.0, 3)
        while float(np.linalg.norm(d)) < 1e-9:  # pragma: no cover - probability zero
            d = rng.normal(0.0, 1.0, 3)
        return cls(amplitude_n, frequency_hz, phase, tuple(float(c) for c in d))

    def force_n(self, t: float) -> np.ndarray:
        """The tremor force [N] at time t [s]."""
        return tremor_force_n(t, self.amplitude_n, self.frequency_hz, self.phase_rad,
                              self.direction)

    def __call__(self, t: float, hand: HandState, human: HumanInput) -> HumanInput:
        return add_involuntary_force(hand, human, self.force_n(t))


# ------------------------------------------------------------------- range of motion
@dataclass(frozen=True)
class RangeOfMotion:
    """Per-axis limits of the intended point: the target is clipped to the box
    [`lower_m`, `upper_m`] in the robot base frame [m]."""

    lower_m: tuple[float, float, float]
    upper_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        lo = _vec3("RangeOfMotion.lower_m", self.lower_m)
        hi = _vec3("RangeOfMotion.upper_m", self.upper_m)
        if np.any(hi < lo):
            raise ValueError(f"RangeOfMotion needs lower_m <= upper_m per axis, got "
                             f"{lo.tolist()}, {hi.tolist()}")
        object.__setattr__(self, "lower_m", tuple(float(c) for c in lo))
        object.__setattr__(self, "upper_m", tuple(float(c) for c in hi))

    @classmethod
    def of_workspace(cls, workspace: Workspace, fraction: float) -> RangeOfMotion:
        """The box around the workspace centre with half edges `fraction` × the
        workspace's half edges."""
        if not (math.isfinite(fraction) and fraction > 0):
            raise ValueError(f"range-of-motion fraction must be > 0, got {fraction!r}")
        half = 0.5 * fraction * workspace.size
        return cls(tuple(workspace.centre - half), tuple(workspace.centre + half))

    def clip(self, p: np.ndarray) -> np.ndarray:
        """The point of the range nearest to p [m] (per-axis clipping)."""
        return np.clip(np.asarray(p, dtype=float), np.array(self.lower_m),
                       np.array(self.upper_m))

    def __call__(self, t: float, hand: HandState, human: HumanInput) -> HumanInput:
        if human.target is None:
            return replace(human)
        return replace(human, target=self.clip(human.target))


def relaxed(t: float, hand: HandState, human: HumanInput) -> HumanInput:
    """A patient who lets the robot move the arm (passive mode): the intended point is
    where the hand is, so the arm's spring pulls nowhere. Put it first in a list; a range
    of motion after it still pulls a hand taken beyond the range back towards it."""
    return replace(human, target=np.array(hand.position, dtype=float))


# --------------------------------------------------------------------------- fatigue
def fatigue_factor(elapsed_s: float, tau_s: float, floor: float) -> float:
    """Strength left after `elapsed_s` [s] on task: floor + (1 − floor)·exp(−t/τ), 1 for
    t ≤ 0; decreases monotonically to `floor` with time constant `tau_s` [s]."""
    if elapsed_s <= 0.0:
        return 1.0
    return floor + (1.0 - floor) * math.exp(-elapsed_s / tau_s)


@dataclass(frozen=True)
class Fatigue:
    """Time-on-task fatigue: the arm's stiffness, voluntary damping and force cap scaled
    by `fatigue_factor(t − t0_s, tau_s, floor)`."""

    tau_s: float
    floor: float
    t0_s: float = 0.0

    def __post_init__(self) -> None:
        if not (self.tau_s > 0 and not math.isnan(self.tau_s)):
            raise ValueError(f"Fatigue.tau_s must be > 0 s, got {self.tau_s!r}")
        if not 0.0 <= self.floor <= 1.0:
            raise ValueError(f"Fatigue.floor must be in [0, 1], got {self.floor!r}")
        if not math.isfinite(self.t0_s):
            raise ValueError(f"Fatigue.t0_s must be finite, got {self.t0_s!r}")

    def factor(self, t: float) -> float:
        """The strength factor at time t [s]."""
        return fatigue_factor(t - self.t0_s, self.tau_s, self.floor)

    def __call__(self, t: float, hand: HandState, human: HumanInput) -> HumanInput:
        return scale_voluntary(human, self.factor(t))


# -------------------------------------------------------------------------- slacking
def help_share(error_m: float, dead_band_m: float, error_ref_m: float) -> float:
    """Estimated share 0..1 of the intended motion the patient need not make itself:
    clip(1 − (error − dead band)/error_ref, 0, 1) for a tracking error [m]."""
    return min(1.0, max(0.0, 1.0 - (error_m - dead_band_m) / error_ref_m))


class Slacking:
    """Effort that falls while the robot helps (module docstring): e ∈ [e_min, 1],
    de/dt = −(h − threshold)/τ, scaling the arm's stiffness, voluntary damping and force
    cap. Stateful: it integrates e between calls (a backwards or first time step counts
    as zero)."""

    def __init__(self, e_min: float, tau_s: float, threshold: float = 0.5,
                 dead_band_m: float = 0.01, error_ref_m: float = 0.03) -> None:
        if not 0.0 <= e_min <= 1.0:
            raise ValueError(f"Slacking.e_min must be in [0, 1], got {e_min!r}")
        if not (math.isfinite(tau_s) and tau_s > 0):
            raise ValueError(f"Slacking.tau_s must be > 0 s, got {tau_s!r}")
        if not 0.0 < threshold < 1.0:
            raise ValueError(f"Slacking.threshold must be in (0, 1), got {threshold!r}")
        if not (math.isfinite(dead_band_m) and dead_band_m >= 0):
            raise ValueError(f"Slacking.dead_band_m must be >= 0 m, got {dead_band_m!r}")
        if not (math.isfinite(error_ref_m) and error_ref_m > 0):
            raise ValueError(f"Slacking.error_ref_m must be > 0 m, got {error_ref_m!r}")
        self.e_min = float(e_min)
        self.tau_s = float(tau_s)
        self.threshold = float(threshold)
        self.dead_band_m = float(dead_band_m)
        self.error_ref_m = float(error_ref_m)
        self._effort = 1.0
        self._t_last: float | None = None

    @property
    def effort(self) -> float:
        """The current effort e ∈ [e_min, 1]."""
        return self._effort

    def __call__(self, t: float, hand: HandState, human: HumanInput) -> HumanInput:
        dt = 0.0 if self._t_last is None else max(0.0, t - self._t_last)
        self._t_last = t
        if human.target is not None and dt > 0.0:
            err = float(np.linalg.norm(np.asarray(human.target, dtype=float)
                                       - np.asarray(hand.position, dtype=float)))
            h = help_share(err, self.dead_band_m, self.error_ref_m)
            e = self._effort - dt * (h - self.threshold) / self.tau_s
            self._effort = min(1.0, max(self.e_min, e))
        return scale_voluntary(human, self._effort)


# -------------------------------------------------------- effort adaptation (Emken)
def effort_update(effort: float, error: float, duration_s: float, rate_per_min: float,
                  gain: float, floor: float) -> float:
    """One movement of Emken et al.'s error-and-effort learning law (module docstring):
    e' = clip(f·e + g·ε, floor, 1) with the forgetting factor f = (1 − rate)^(T/60 s)
    for a movement of T seconds and its normalised error ε ∈ [0, 1]."""
    f = (1.0 - rate_per_min) ** (max(0.0, duration_s) / 60.0)
    return min(1.0, max(floor, f * effort + gain * min(1.0, max(0.0, error))))


@dataclass(frozen=True)
class AdaptationParams:
    """The effort-adaptation law's parameters (the SPEC's `slacking:` part): `rate` the
    share of its effort the patient sheds per minute of movement while the task leaves it
    no error [1/min, 0 ≤ rate < 1], `gain` the effort it regains per movement at full
    error [1 per movement, ≥ 0], `floor` the least effort [0..1], and the error's dead
    band and reference [m] (ε = clip((lag − dead band)/reference, 0, 1))."""

    rate: float
    gain: float = 0.1
    floor: float = 0.2
    dead_band_m: float = 0.01
    error_ref_m: float = 0.05

    def __post_init__(self) -> None:
        checks = (("rate", 0.0 <= self.rate < 1.0, "in [0, 1) per minute"),
                  ("gain", math.isfinite(self.gain) and 0.0 <= self.gain <= 1.0,
                   "in [0, 1] per movement"),
                  ("floor", 0.0 <= self.floor <= 1.0, "in [0, 1]"),
                  ("dead_band_m", math.isfinite(self.dead_band_m) and self.dead_band_m >= 0,
                   ">= 0 m"),
                  ("error_ref_m", math.isfinite(self.error_ref_m) and self.error_ref_m > 0,
                   "> 0 m"))
        for name, ok, valid in checks:
            if not ok:
                raise ValueError(f"slacking {name} must be {valid}, got "
                                 f"{getattr(self, name)!r}")


class EffortAdaptation:
    """The patient's effort e ∈ [floor, 1] across movements and sessions (module
    docstring, "Effort adaptation"): `VirtualPatient` reports each movement's lag behind
    its own plan (`observe`), closes the movement when the task shows a new goal
    (`end_movement`) and scales its voluntary stiffness, damping and force cap by
    `effort`. The effort is the state a study carries from one session to the next
    (`effort` is settable; start at 1, a fresh patient)."""

    def __init__(self, params: AdaptationParams, effort: float = 1.0) -> None:
        self.params = params
        self.effort = effort
        self._lag_sum = 0.0
        self._n = 0
        self._t0: float | None = None
        self._t_last = 0.0
        #: each closed movement: (duration [s], error ε, effort after it)
        self.history: list[tuple[float, float, float]] = []

    @property
    def effort(self) -> float:
        """The current effort e ∈ [floor, 1]."""
        return self._effort

    @effort.setter
    def effort(self, value: float) -> None:
        e = float(value)
        if not 0.0 <= e <= 1.0:
            raise ValueError(f"effort must be in [0, 1], got {value!r}")
        self._effort = max(self.params.floor, e)

    def observe(self, t: float, lag_m: float) -> None:
        """One frame of a movement at time t [s]: the hand lags its plan by lag_m [m]
        (along the plan's direction; ahead counts as 0)."""
        if self._t0 is None:
            self._t0 = t
        self._t_last = t
        self._lag_sum += max(0.0, lag_m)
        self._n += 1

    def end_movement(self) -> float | None:
        """Close the observed movement: update the effort by `effort_update` from its
        mean lag and duration and return the new effort (None: nothing was observed)."""
        if self._n == 0 or self._t0 is None:
            return None
        p = self.params
        lag = self._lag_sum / self._n
        err = min(1.0, max(0.0, (lag - p.dead_band_m) / p.error_ref_m))
        duration = self._t_last - self._t0
        self._effort = effort_update(self._effort, err, duration, p.rate, p.gain, p.floor)
        self.history.append((duration, err, self._effort))
        self._lag_sum, self._n, self._t0 = 0.0, 0, None
        return self._effort


# ---------------------------------------------------------------------- combination
@dataclass(frozen=True)
class ImpairmentParams:
    """All impairment parameters of a patient (SI units); the defaults switch each off.

    Spasticity: gain [N·s/m] (0 = off), threshold speed [m/s], cap [N]. Tremor: amplitude
    [N] (0 = off), frequency [Hz]. Range of motion: `rom_fraction` of the workspace half
    edges around its centre (None = off; needs the workspace). Fatigue: floor (1 = off)
    and time constant [s]. Slacking: e_min (1 = off), time constant [s], help-share
    threshold, error dead band and reference [m].
    """

    spasticity_gain_ns_per_m: float = 0.0
    spasticity_threshold_mps: float = 0.2
    spasticity_max_force_n: float = math.inf
    tremor_amplitude_n: float = 0.0
    tremor_frequency_hz: float = 5.0
    rom_fraction: float | None = None
    fatigue_floor: float = 1.0
    fatigue_tau_s: float = 1200.0
    slacking_e_min: float = 1.0
    slacking_tau_s: float = 15.0
    slacking_threshold: float = 0.5
    slacking_dead_band_m: float = 0.01
    slacking_error_ref_m: float = 0.03

    def __post_init__(self) -> None:
        # construct each law once so that a bad parameter fails here, with its name
        Spasticity(self.spasticity_threshold_mps, self.spasticity_gain_ns_per_m,
                   self.spasticity_max_force_n)
        Tremor(self.tremor_amplitude_n, self.tremor_frequency_hz)
        if self.rom_fraction is not None and not (math.isfinite(self.rom_fraction)
                                                  and self.rom_fraction > 0):
            raise ValueError(f"rom_fraction must be > 0 or None, got {self.rom_fraction!r}")
        Fatigue(self.fatigue_tau_s, self.fatigue_floor)
        Slacking(self.slacking_e_min, self.slacking_tau_s, self.slacking_threshold,
                 self.slacking_dead_band_m, self.slacking_error_ref_m)


#: Impairments of each patient preset (choices in the module docstring).
PRESET_IMPAIRMENTS: dict[str, ImpairmentParams] = {
    "healthy": ImpairmentParams(),
    "mild": ImpairmentParams(
        spasticity_gain_ns_per_m=5.0, spasticity_threshold_mps=0.30, spasticity_max_force_n=10.0,
        tremor_amplitude_n=0.3, tremor_frequency_hz=5.0, rom_fraction=1.0,
        fatigue_floor=0.85, fatigue_tau_s=1800.0, slacking_e_min=0.7, slacking_tau_s=20.0),
    "moderate": ImpairmentParams(
        spasticity_gain_ns_per_m=12.0, spasticity_threshold_mps=0.20,
        spasticity_max_force_n=20.0, tremor_amplitude_n=0.8, tremor_frequency_hz=4.5,
        rom_fraction=0.85, fatigue_floor=0.75, fatigue_tau_s=1200.0, slacking_e_min=0.5,
        slacking_tau_s=15.0),
    "severe": ImpairmentParams(
        spasticity_gain_ns_per_m=25.0, spasticity_threshold_mps=0.10,
        spasticity_max_force_n=30.0, tremor_amplitude_n=1.5, tremor_frequency_hz=4.0,
        rom_fraction=0.6, fatigue_floor=0.6, fatigue_tau_s=600.0, slacking_e_min=0.4,
        slacking_tau_s=10.0),
}


def build_impairments(params: ImpairmentParams, rng: np.random.Generator, *,
                      workspace: Workspace | None = None) -> list[Impairment]:
    """The enabled impairments of `params`, in the order they must apply: range of
    motion, fatigue, slacking (voluntary), then spasticity and tremor (involuntary).
    The tremor's phase and direction are drawn from `rng` (only when it is on); a range
    of motion needs the `workspace` it is a fraction of."""
    out: list[Impairment] = []
    if params.rom_fraction is not None:
        if workspace is None:
            raise ValueError("a reduced range of motion (rom_fraction) needs the workspace")
        out.append(RangeOfMotion.of_workspace(workspace, params.rom_fraction))
    if params.fatigue_floor < 1.0:
        out.append(Fatigue(params.fatigue_tau_s, params.fatigue_floor))
    if params.slacking_e_min < 1.0:
        out.append(Slacking(params.slacking_e_min, params.slacking_tau_s,
                            params.slacking_threshold, params.slacking_dead_band_m,
                            params.slacking_error_ref_m))
    if params.spasticity_gain_ns_per_m > 0.0:
        out.append(Spasticity(params.spasticity_threshold_mps, params.spasticity_gain_ns_per_m,
                              params.spasticity_max_force_n))
    if params.tremor_amplitude_n > 0.0:
        out.append(Tremor.random(params.tremor_amplitude_n, params.tremor_frequency_hz, rng))
    return out


# -------------------------------------------------------------------------- the SPEC
#: The suffix of an impaired preset: `moderate-impaired` is `moderate` with its
#: `PRESET_IMPAIRMENTS` on in the games too.
IMPAIRED_SUFFIX = "-impaired"
#: Every preset name a SPEC may start with.
SPEC_PRESETS: tuple[str, ...] = tuple(PRESETS) + tuple(f"{n}{IMPAIRED_SUFFIX}" for n in PRESETS
                                                      if n != "healthy")

#: Each SPEC part kind: its syntax and its keys (key: ImpairmentParams / AdaptationParams
#: field, unit, smallest, largest, the bound in words). The first key is required.
_PART_KEYS: dict[str, tuple[str, dict[str, tuple[str, str, float, float, str]]]] = {
    "spasm": (SPASM_SYNTAX, {
        "at": ("at_s", "seconds", 0.0, MAX_SPASM_END_S, f">= 0 and at most {MAX_SPASM_END_S:g}"),
        "for": ("duration_s", "seconds", MIN_SPASM_S, MAX_SPASM_END_S,
                f"> 0 (at least {MIN_SPASM_S:g}, one servo period) and at most "
                f"{MAX_SPASM_END_S:g}"),
        "force": ("force_n", "newtons", math.ulp(0.0), MAX_SPASM_FORCE_N,
                  f"> 0 and at most {MAX_SPASM_FORCE_N:g}")}),
    "spasticity": ("spasticity:gain=B[,threshold=V][,max=F]", {
        "gain": ("spasticity_gain_ns_per_m", "N·s/m", 0.0, 500.0, ">= 0 and at most 500"),
        "threshold": ("spasticity_threshold_mps", "m/s", 0.0, 5.0, ">= 0 and at most 5"),
        "max": ("spasticity_max_force_n", "newtons", math.ulp(0.0), MAX_SPASM_FORCE_N,
                f"> 0 and at most {MAX_SPASM_FORCE_N:g}")}),
    "tremor": ("tremor:amplitude=A[,frequency=F]", {
        "amplitude": ("tremor_amplitude_n", "newtons", 0.0, 50.0, ">= 0 and at most 50"),
        "frequency": ("tremor_frequency_hz", "Hz", 0.1, 30.0, "in [0.1, 30]")}),
    "rom": ("rom:fraction=R", {
        "fraction": ("rom_fraction", "workspace half edges", 0.05, 2.0, "in [0.05, 2]")}),
    "fatigue": ("fatigue:floor=G[,tau=T]", {
        "floor": ("fatigue_floor", "(a fraction)", 0.0, 1.0, "in [0, 1]"),
        "tau": ("fatigue_tau_s", "seconds", 1.0, MAX_SPASM_END_S,
                f"in [1, {MAX_SPASM_END_S:g}]")}),
    "slacking": ("slacking:rate=R[,gain=G][,floor=E]", {
        "rate": ("rate", "per minute", 0.0, 1.0 - 1e-9, "in [0, 1)"),
        "gain": ("gain", "per movement", 0.0, 1.0, "in [0, 1]"),
        "floor": ("floor", "(a fraction)", 0.0, 1.0, "in [0, 1]")}),
}
#: The part kinds, for error messages.
PART_KINDS = tuple(_PART_KEYS)


@dataclass(frozen=True)
class PatientSpec:
    """A parsed patient SPEC: a preset name (one of `therapy.virtual_patient.PRESETS`),
    whether its `PRESET_IMPAIRMENTS` are on in the games (`impaired`, the SPEC's
    `-impaired` suffix; passive mode always has them), the impairment parameters the
    SPEC sets (`overrides`: (ImpairmentParams field, value) pairs), its effort
    adaptation (`adaptation`, the `slacking:` part) and its scripted spasms (sorted by
    start time, not overlapping)."""

    name: str
    spasms: tuple[Spasm, ...] = ()
    impaired: bool = False
    overrides: tuple[tuple[str, float], ...] = ()
    adaptation: AdaptationParams | None = None

    def __post_init__(self) -> None:
        if self.name not in PRESETS:
            raise ValueError(f"unknown patient preset {self.name!r}; valid presets: "
                             f"{', '.join(PRESETS)}")
        spasms = tuple(sorted(self.spasms, key=lambda s: s.at_s))
        check_no_overlap(spasms)
        object.__setattr__(self, "spasms", spasms)
        object.__setattr__(self, "overrides", tuple(sorted(self.overrides)))
        replace(ImpairmentParams(), **dict(self.overrides))  # a bad value fails here

    @property
    def preset(self) -> PatientPreset:
        """The patient's strength, reach, speed and grip preset."""
        return PRESETS[self.name]

    @property
    def params(self) -> ImpairmentParams:
        """The impairment parameters with the preset's on (passive mode's patient): the
        SPEC's parts over `PRESET_IMPAIRMENTS`."""
        return self.impairment_params(True)

    @property
    def game_params(self) -> ImpairmentParams:
        """The impairment parameters in the games: the preset's only when `impaired`, so
        that a bare preset plays as it always has; the SPEC's parts over them."""
        return self.impairment_params(self.impaired)

    def impairment_params(self, preset_impairments: bool) -> ImpairmentParams:
        """The SPEC's parts over the preset's impairments (`preset_impairments`) or over
        none."""
        base = PRESET_IMPAIRMENTS[self.name] if preset_impairments else ImpairmentParams()
        return replace(base, **dict(self.overrides)) if self.overrides else base

    def impairments(self, rng: np.random.Generator, *, workspace: Workspace | None = None,
                    preset_impairments: bool = True) -> list[Impairment]:
        """The impairments (`build_impairments` of `impairment_params`: with the preset's
        on, passive mode's default; the games pass `impaired`) followed by the spasms."""
        out = build_impairments(self.impairment_params(preset_impairments), rng,
                                workspace=workspace)
        if self.spasms:
            out.append(SpasmResistance(self.spasms))
        return out

    def effort_adaptation(self, effort: float = 1.0) -> EffortAdaptation | None:
        """A fresh effort-adaptation state at `effort` (None without a `slacking:` part)."""
        return None if self.adaptation is None else EffortAdaptation(self.adaptation, effort)

    def __str__(self) -> str:
        parts = [self.name + (IMPAIRED_SUFFIX if self.impaired else "")]
        given = dict(self.overrides)
        for kind, (_, keys) in _PART_KEYS.items():
            if kind in ("spasm", "slacking"):
                continue
            items = [f"{k}={_num(given[f])}" for k, (f, *_) in keys.items() if f in given]
            if items:
                parts.append(f"{kind}:{','.join(items)}")
        if self.adaptation is not None:
            a = self.adaptation
            parts.append(f"slacking:rate={_num(a.rate)},gain={_num(a.gain)},"
                         f"floor={_num(a.floor)}")
        parts.extend(s.spec() for s in self.spasms)
        return ";".join(parts)


def _spec_error(index: int, part: str, detail: str) -> SpecError:
    return SpecError(f"patient SPEC part {index} {part!r}: {detail}")


def _parse_fields(index: int, part: str, kind: str, body: str) -> dict[str, tuple[str, float]]:
    """The key=value fields of one part, checked against its kind's keys and ranges."""
    syntax, keys = _PART_KEYS[kind]
    values: dict[str, tuple[str, float]] = {}
    for k, item in enumerate(body.split(","), start=1):
        item = item.strip()
        if not item:
            raise _spec_error(index, part, f"field {k} is empty; expected {syntax}")
        key, eq, text = item.partition("=")
        key, text = key.strip(), text.strip()
        if not eq:
            raise _spec_error(index, part, f"{item!r} is not key=value; expected {syntax}")
        if key not in keys:
            raise _spec_error(index, part, f"unknown key {key!r} in {item!r}; valid keys: "
                              f"{', '.join(keys)}")
        if key in values:
            raise _spec_error(index, part, f"key {key!r} given twice ({values[key][0]!r} and "
                              f"{item!r}); each of {', '.join(keys)} at most once")
        _, unit, lo, hi, bound = keys[key]
        why = f"{item!r}: {key} must be a finite number of {unit} {bound}"
        try:
            x = float(text)
        except ValueError:
            raise _spec_error(index, part, why) from None
        if not lo <= x <= hi:  # NaN too
            raise _spec_error(index, part, why)
        values[key] = (item, x)
    required = list(keys) if kind == "spasm" else [next(iter(keys))]
    missing = [k for k in required if k not in values]
    if missing:
        raise _spec_error(index, part, f"missing {', '.join(missing)}; expected {syntax}")
    return values


def _parse_spasm(index: int, part: str, body: str) -> Spasm:
    values = _parse_fields(index, part, "spasm", body)
    (at_item, at), (for_item, duration) = values["at"], values["for"]
    if not at + duration <= MAX_SPASM_END_S:
        raise _spec_error(index, part, f"{at_item!r} + {for_item!r} ends after "
                          f"{MAX_SPASM_END_S:g} s; a spasm must end within a day of exercise "
                          "time (at + for)")
    return Spasm(at, duration, values["force"][1])


def _kinds_text() -> str:
    return "; ".join(syntax for syntax, _ in _PART_KEYS.values())


def parse_patient_spec(spec: str) -> PatientSpec:
    """Parse a patient SPEC: `PRESET` (one of `SPEC_PRESETS`) optionally followed by parts
    `;KIND:key=value,...` (module docstring, "The patient SPEC"): at most one each of
    `spasticity`, `tremor`, `rom`, `fatigue`, `slacking`, and any number of
    `spasm:at=T,for=D,force=F` (T ≥ 0 s, D > 0 s, F > 0 N, each key once, any order;
    spasms may repeat but not overlap; D at least `MIN_SPASM_S`, F at most
    `MAX_SPASM_FORCE_N`, T + D at most `MAX_SPASM_END_S`). Whitespace around parts, keys
    and values is ignored. A malformed SPEC raises `SpecError` (a ValueError) naming the
    part (counted from 1, the preset being part 1), quoting the offending fragment and
    saying what would be valid."""
    if not isinstance(spec, str) or not spec.strip():
        raise SpecError(f"patient SPEC is empty; expected PRESET[;KIND:key=value,...]..., "
                        f"PRESET one of {', '.join(SPEC_PRESETS)}")
    parts = spec.split(";")
    head = parts[0].strip()
    if head not in SPEC_PRESETS:
        raise _spec_error(1, parts[0], f"unknown patient preset; valid presets: "
                          f"{', '.join(SPEC_PRESETS)}")
    impaired = head.endswith(IMPAIRED_SUFFIX)
    name = head[:-len(IMPAIRED_SUFFIX)] if impaired else head
    spasms: list[tuple[int, str, Spasm]] = []
    overrides: dict[str, float] = {}
    adaptation: AdaptationParams | None = None
    seen: dict[str, int] = {}
    for index, raw in enumerate(parts[1:], start=2):
        part = raw.strip()
        if not part:
            raise _spec_error(index, raw, f"empty part (a doubled or trailing ';'); expected "
                              f"one of {_kinds_text()}")
        kind, colon, body = part.partition(":")
        kind = kind.strip()
        if kind not in _PART_KEYS:
            raise _spec_error(index, part, f"unknown part kind {kind!r}; valid kinds: "
                              f"{', '.join(PART_KINDS)} ({_kinds_text()})")
        syntax, keys = _PART_KEYS[kind]
        if not colon or not body.strip():
            raise _spec_error(index, part, f"no parameters; expected {syntax}")
        if kind == "spasm":
            spasms.append((index, part, _parse_spasm(index, part, body)))
            continue
        if kind in seen:
            raise _spec_error(index, part, f"a second {kind} part (the first is part "
                              f"{seen[kind]}); give each of {kind} at most once")
        seen[kind] = index
        values = _parse_fields(index, part, kind, body)
        if kind == "slacking":
            adaptation = AdaptationParams(**{keys[k][0]: x for k, (_, x) in values.items()})
        else:
            overrides.update({keys[k][0]: x for k, (_, x) in values.items()})
    ordered = sorted(spasms, key=lambda s: s[2].at_s)
    for (ia, pa, a), (ib, pb, b) in zip(ordered, ordered[1:], strict=False):
        if b.at_s < a.end_s:
            first, second = sorted([(ia, pa, a), (ib, pb, b)], key=lambda s: s[0])
            other = first[2]
            raise _spec_error(second[0], second[1], f"overlaps the spasm of part {first[0]} "
                              f"({other.at_s:g} s to {other.end_s:g} s); spasms must not "
                              "overlap")
    return PatientSpec(name, tuple(s for _, _, s in spasms), impaired,
                       tuple(overrides.items()), adaptation)


def game_patient(spec: PatientSpec | str, workspace: Workspace, rng: np.random.Generator, *,
                 grip_full_scale_n: float = 200.0, effort: float = 1.0) -> VirtualPatient:
    """The games' virtual patient of a SPEC, the one the headless session and the window
    both play with: the preset's strength, reach, speed and grip in `workspace` (the
    robot's nominal box: the patient's own reach), the impairments of
    `PatientSpec.game_params` (tremor drawn from `rng`) and spasms, and its effort
    adaptation starting at `effort` (a study's carried-over state)."""
    if isinstance(spec, str):
        spec = parse_patient_spec(spec)
    return VirtualPatient(spec.preset, workspace, rng, grip_full_scale_n=grip_full_scale_n,
                          impairments=spec.impairments(rng, workspace=workspace,
                                                       preset_impairments=spec.impaired),
                          adaptation=spec.effort_adaptation(effort))
