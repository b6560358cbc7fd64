"""Force-field primitives as data, their evaluation, and their packing for shared memory.

A field is a small frozen value object; therapy and game code build them, the servo loop
evaluates them at 1 kHz as a Cartesian force F(x, v, t) [N] at the handle and maps it to
joint torques with tau = J(q).T @ F. Two terms are joint-space: gravity compensation and
the tracking feedforward (`TrackingFeedforward`: the reference's motion, which the servo
turns into the torques that move the arm along it with Pinocchio's `rnea`).
Fields compose by summing: `a + b` is a `FieldSet`.

Each field also reports the stiffness it renders where the handle is
(`active_stiffness_n_per_m`: a wall only in contact, a spring outside its dead band), and
a set can render its stiff fields scaled (`FieldSet.force_scaled`): the servo holds their
sum under the passivity bound at the current posture (`device.passivity`).

Every parameter is checked at construction: a non-finite value, a negative stiffness or
damping, a zero normal or an empty box raise `ValueError` there, so a bad field never
reaches the loop. Evaluation works on Python floats (x, v as 3-tuples): for 3-vectors
this is several times cheaper than numpy at the servo rate.

Units: positions [m], velocities [m/s], stiffness [N/m], damping [N·s/m], force [N],
time [s] (servo time, as in `HandState.t`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

Vec = tuple[float, float, float]

#: Largest stiffness a field may ask for [N/m]; see the README's wall-stability figures.
MAX_STIFFNESS_N_PER_M = 20_000.0
#: Largest damping a field may ask for [N·s/m].
MAX_DAMPING_NS_PER_M = 500.0
#: Bounds of `ErrorAugmentation` (a negative stiffness, so never passive: see its docstring).
ERROR_AUGMENTATION_MAX_GAIN_N_PER_M = 500.0
ERROR_AUGMENTATION_MAX_FORCE_N = 20.0
ERROR_AUGMENTATION_MAX_ERROR_M = 0.2
#: Shared-memory packing: floats per field slot and the number of slots.
SLOT_FLOATS = 16
MAX_FIELDS = 16


def _vec(name: str, value: object) -> Vec:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a 3-vector of numbers, got {value!r}") from exc
    if arr.shape != (3,):
        raise ValueError(f"{name} must be a 3-vector, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _nonneg(name: str, value: object, upper: float = math.inf) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a number, got {value!r}") from exc
    if not math.isfinite(x) or x < 0.0 or x > upper:
        bound = f"[0, {upper:g}]" if math.isfinite(upper) else "finite and >= 0"
        raise ValueError(f"{name} must be {bound}, got {value!r}")
    return x


def _positive_or_inf(name: str, value: object) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a number, got {value!r}") from exc
    if math.isnan(x) or x <= 0.0:
        raise ValueError(f"{name} must be > 0 (inf for no limit), got {value!r}")
    return x


def _in_range(name: str, value: object, lo: float, hi: float, unit: str, *,
              lo_open: bool = False, hi_open: bool = False, why: str = "") -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a number, got {value!r}") from exc
    ok = (math.isfinite(x) and (x > lo if lo_open else x >= lo)
          and (x < hi if hi_open else x <= hi))
    if not ok:
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        raise ValueError(f"{name} must be finite and in {rng} {unit}{why}, got {value!r}")
    return x


class Field:
    """Base of all field primitives."""

    code: ClassVar[int] = -1
    #: The attribute `check_stiffness` reads as the field's stiffness magnitude [N/m].
    stiffness_attr: ClassVar[str] = "stiffness_n_per_m"
    #: Whether the field has a stiffness (its force depends on the position): the part
    #: the servo scales when the summed stiffness exceeds the bound at the posture.
    stiff: ClassVar[bool] = False
    #: Whether the servo runs the field through a controller that keeps state from tick to
    #: tick (`device.passive_motion.PassiveMotion`); such a field renders nothing itself.
    controlled: ClassVar[bool] = False

    def force(self, x: Vec, v: Vec, t: float) -> Vec:
        """Cartesian force [N] at handle position x [m], velocity v [m/s], time t [s]."""
        raise NotImplementedError

    def active_stiffness_n_per_m(self, x: Vec, t: float) -> float:
        """The stiffness [N/m] the field renders at handle position x [m], time t [s]: an
        upper bound on the spectral norm of ∂F/∂x there, the stiffest it is along any
        direction (a wall not in contact, a spring inside its dead band: 0; otherwise its
        k). Norms add (the triangle inequality), so the sum over a set bounds the set's,
        which the servo holds under the passivity bound at the posture
        (`device.passivity`)."""
        return 0.0

    def items(self) -> tuple[Field, ...]:
        return (self,)

    def __add__(self, other: Field) -> FieldSet:
        if not isinstance(other, Field):
            return NotImplemented
        return FieldSet(self.items() + other.items())

    def pack(self) -> list[float]:
        """Parameters as floats for a shared-memory slot (after the type code)."""
        raise NotImplementedError


@dataclass(frozen=True)
class Zero(Field):
    """No force."""

    code: ClassVar[int] = 0

    def force(self, x: Vec, v: Vec, t: float) -> Vec:
        return (0.0, 0.0, 0.0)

    def items(self) -> tuple[Field, ...]:
        return ()

    def pack(self) -> list[float]:
        return []


@dataclass(frozen=True)
class Spring(Field):
    """Spring-damper to a target that may move at constant velocity for a while:
    target(t) = target + target_velocity·clip(t − t_ref_s, 0, move_duration_s), and the
    damping acts on the velocity relative to the target's; |F| saturates at max_force_n.
    A ramp from the handle to a goal (`move_duration_s` = distance / speed) is a moving
    reference that guides at a set speed instead of yanking the arm towards a far goal.

    `dead_band_m` (0..1 m) lets the handle move freely within that distance of the target:
    with e = target(t) − x and d = |e|, the force is zero for d ≤ dead_band_m, and beyond
    it F = k·(d − dead_band_m)·e/d + b·(target velocity − v) (spring on the excess only,
    damping only outside the band), then the cap. dead_band_m = 0 is the plain law.

    `local=True` asks a device whose joints close their own loop (T-Motor AK motors in
    MIT mode, `Backend.supports_local_gains`) to render this spring's stiffness and
    damping there as well (`local_gains`); the force is the same, see `device.servo`."""

    target: Vec
    stiffness_n_per_m: float
    damping_ns_per_m: float = 0.0
    target_velocity: Vec = (0.0, 0.0, 0.0)
    t_ref_s: float = 0.0
    max_force_n: float = math.inf
    move_duration_s: float = math.inf
    dead_band_m: float = 0.0
    local: bool = False
    code: ClassVar[int] = 1
    stiff: ClassVar[bool] = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "target", _vec("Spring.target", self.target))
        object.__setattr__(self, "target_velocity",
                           _vec("Spring.target_velocity", self.target_velocity))
        object.__setattr__(self, "stiffness_n_per_m", _nonneg(
            "Spring.stiffness_n_per_m", self.stiffness_n_per_m, MAX_STIFFNESS_N_PER_M))
        object.__setattr__(self, "damping_ns_per_m", _nonneg(
            "Spring.damping_ns_per_m", self.damping_ns_per_m, MAX_DAMPING_NS_PER_M))
        t_ref = float(self.t_ref_s)
        if not math.isfinite(t_ref):
            raise ValueError(f"Spring.t_ref_s must be finite, got {self.t_ref_s!r}")
        object.__setattr__(self, "t_ref_s", t_ref)
        object.__setattr__(self, "max_force_n",
                           _positive_or_inf("Spring.max_force_n", self.max_force_n))
        object.__setattr__(self, "move_duration_s",
                           _positive_or_inf("Spring.move_duration_s", self.move_duration_s))
        object.__setattr__(self, "dead_band_m",
                           _nonneg("Spring.dead_band_m", self.dead_band_m, 1.0))
        if self.local not in (True, False, 0.0, 1.0):
            raise ValueError(f"Spring.local must be True or False, got {self.local!r}")
        object.__setattr__(self, "local", bool(self.local))

    def local_gains(self, x: Vec, v: Vec, t: float) -> tuple[float, float]:
        """The stiffness [N/m] and damping [N·s/m] the force has around (x, v) at t, for a
        device rendering them locally: (k, b) where the plain law acts, (0, 0) inside the
        dead band or while the cap holds |F| (the force does not grow there); (0, 0) for
        a spring that is not `local`."""
        if not self.local:
            return (0.0, 0.0)
        k, b = self.stiffness_n_per_m, self.damping_ns_per_m
        if self.dead_band_m > 0.0 or self.max_force_n != math.inf:
            fx, fy, fz = self.force(x, v, t)
            mag2 = fx * fx + fy * fy + fz * fz
            if mag2 == 0.0 and self.dead_band_m > 0.0:
                return (0.0, 0.0)
            if mag2 >= self.max_force_n * self.max_force_n * (1.0 - 1e-9):
                return (0.0, 0.0)
        return (k, b)

    def active_stiffness_n_per_m(self, x: Vec, t: float) -> float:
        """k, or 0 inside the dead band (the cap is not credited: under it the tangential
        stiffness is cap/d < k and the radial one 0, so k bounds both)."""
        db = self.dead_band_m
        if db > 0.0:
            tx, ty, tz = self.target
            vx, vy, vz = self.target_velocity
            s = min(max(t - self.t_ref_s, 0.0), self.move_duration_s)
            ex, ey, ez = tx + vx * s - x[0], ty + vy * s - x[1], tz + vz * s - x[2]
            if ex * ex + ey * ey + ez * ez <= db * db:
                return 0.0
        return self.stiffness_n_per_m

    def force(self, x: Vec, v: Vec, t: float) -> Vec:
        k, b = self.stiffness_n_per_m, self.damping_ns_per_m
        tx, ty, tz = self.target
        vx, vy, vz = self.target_velocity
        dt = t - self.t_ref_s
        s = min(max(dt, 0.0), self.move_duration_s)
        # before the start and after the end of its move the target rests
        wx, wy, wz = (vx, vy, vz) if 0.0 <= dt <= self.move_duration_s else (0.0, 0.0, 0.0)
        db = self.dead_band_m
        if db == 0.0:  # the plain law (fast path)
            fx = k * (tx + vx * s - x[0]) + b * (wx - v[0])
            fy = k * (ty + vy * s - x[1]) + b * (wy - v[1])
            fz = k * (tz + vz * s - x[2]) + b * (wz - v[2])
        else:
            ex, ey, ez = tx + vx * s - x[0], ty + vy * s - x[1], tz + vz * s - x[2]
            d = math.sqrt(ex * ex + ey * ey + ez * ez)
            if d <= db:  # inside the dead band: neither spring nor damping
                return (0.0, 0.0, 0.0)
            ks = k * (d - db) / d  # spring on the excess over the band (d > db > 0)
            fx = ks * ex + b * (wx - v[0])
            fy = ks * ey + b * (wy - v[1])
            fz = ks * ez + b * (wz - v[2])
        cap = self.max_force_n
        if cap != math.inf:
            mag = math.sqrt(fx * fx + fy * fy + fz * fz)
            if mag > cap:
                s = cap / mag
                return (fx * s, fy * s, fz * s)
        return (fx, fy, fz)

    def pack(self) -> list[float]:
        return [*self.target, self.stiffness_n_per_m, self.damping_ns_per_m,
                *self.target_velocity, self.t_ref_s, self.max_force_n, self.move_duration_s,
                self.dead_band_m, float(self.local)]


@dataclass(frozen=True)
class Damper(Field):
    """Viscous field F = −b·v."""

    damping_ns_per_m: float
    code: ClassVar[int] = 2

    def __post_init__(self) -> None:
        object.__setattr__(self, "damping_ns_per_m", _nonneg(
            "Damper.damping_ns_per_m", self.damping_ns_per_m, MAX_DAMPING_NS_PER_M))

    def force(self, x: Vec, v: Vec, t: float) -> Vec:
        b = self.damping_ns_per_m
        return (-b * v[0], -b * v[1], -b * v[2])

    def pack(self) -> list[float]:
        return [self.damping_ns_per_m]


@dataclass(frozen=True)
class ConstantForce(Field):
    """A constant force [N] (e.g. a resistive load or a weight to lift)."""

    force_n: Vec
    code: ClassVar[int] = 3

    def __post_init__(self) -> None:
        object.__setattr__(self, "force_n", _vec("ConstantForce.force_n", self.force_n))

    def force(self, x: Vec, v: Vec, t: float) -> Vec:
        return self.force_n

    def pack(self) -> list[float]:
        return list(self.force_n)


@dataclass(frozen=True)
class PlaneWall(Field):
    """A one-sided virtual wall: the half-space behind `point` along −`normal` is solid.

    Penetration d = (point − x)·n; when d > 0 the wall pushes along n with k·d − b·(v·n),
    never pulling (the force is clipped at zero)."""

    point: Vec
    normal: Vec
    stiffness_n_per_m: float
    damping_ns_per_m: float = 0.0
    code: ClassVar[int] = 4
    stiff: ClassVar[bool] = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", _vec("PlaneWall.point", self.point))
        n = _vec("PlaneWall.normal", self.normal)
        norm = math.sqrt(n[0] ** 2 + n[1] ** 2 + n[2] ** 2)
        if norm < 1e-9:
            raise ValueError(f"PlaneWall.normal must be non-zero, got {n}")
        object.__setattr__(self, "normal", (n[0] / norm, n[1] / norm, n[2] / norm))
        object.__setattr__(self, "stiffness_n_per_m", _nonneg(
            "PlaneWall.stiffness_n_per_m", self.stiffness_n_per_m, MAX_STIFFNESS_N_PER_M))
        object.__setattr__(self, "damping_ns_per_m", _nonneg(
            "PlaneWall.damping_ns_per_m", self.damping_ns_per_m, MAX_DAMPING_NS_PER_M))

    def active_stiffness_n_per_m(self, x: Vec, t: float) -> float:
        """k while the handle is in the wall (penetration > 0), else 0."""
        nx, ny, nz = self.normal
        px, py, pz = self.point
        d = (px - x[0]) * nx + (py - x[1]) * ny + (pz - x[2]) * nz
        return self.stiffness_n_per_m if d > 0.0 else 0.0

    def force(self, x: Vec, v: Vec, t: float) -> Vec:
        nx, ny, nz = self.normal
        px, py, pz = self.point
        d = (px - x[0]) * nx + (py - x[1]) * ny + (pz - x[2]) * nz
        if d <= 0.0:
            return (0.0, 0.0, 0.0)
        vn = v[0] * nx + v[1] * ny + v[2] * nz
        mag = self.stiffness_n_per_m * d - self.damping_ns_per_m * vn
        if mag <= 0.0:
            return (0.0, 0.0, 0.0)
        return (mag * nx, mag * ny, mag * nz)

    def pack(self) -> list[float]:
        return [*self.point, *self.normal, self.stiffness_n_per_m, self.damping_ns_per_m]


@dataclass(frozen=True)
class BoxWall(Field):
    """Six one-sided walls that keep the handle inside the box [lower, upper]."""

    lower: Vec
    upper: Vec
    stiffness_n_per_m: float
    damping_ns_per_m: float = 0.0
    code: ClassVar[int] = 5
    stiff: ClassVar[bool] = True

    def __post_init__(self) -> None:
        lo = _vec("BoxWall.lower", self.lower)
        hi = _vec("BoxWall.upper", self.upper)
        if not all(h > lw for lw, h in zip(lo, hi, strict=True)):
            raise ValueError(f"BoxWall.upper must exceed lower on every axis, got {lo}..{hi}")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)
        object.__setattr__(self, "stiffness_n_per_m", _nonneg(
            "BoxWall.stiffness_n_per_m", self.stiffness_n_per_m, MAX_STIFFNESS_N_PER_M))
        object.__setattr__(self, "damping_ns_per_m", _nonneg(
            "BoxWall.damping_ns_per_m", self.damping_ns_per_m, MAX_DAMPING_NS_PER_M))

    def active_stiffness_n_per_m(self, x: Vec, t: float) -> float:
        """k while the handle is outside the box on any axis (its stiffness matrix is k on
        each axis it is out on: largest eigenvalue k), else 0."""
        lo, hi = self.lower, self.upper
        for i in range(3):
            if x[i] < lo[i] or x[i] > hi[i]:
                return self.stiffness_n_per_m
        return 0.0

    def force(self, x: Vec, v: Vec, t: float) -> Vec:
        k, b = self.stiffness_n_per_m, self.damping_ns_per_m
        out = [0.0, 0.0, 0.0]
        for i in range(3):
            below = self.lower[i] - x[i]
            if below > 0.0:
                out[i] = max(0.0, k * below - b * v[i])
                continue
            above = x[i] - self.upper[i]
            if above > 0.0:
                out[i] = min(0.0, -k * above - b * v[i])
        return (out[0], out[1], out[2])

    def pack(self) -> list[float]:
        return [*self.lower, *self.upper, self.stiffness_n_per_m, self.damping_ns_per_m]


def closest_on_segment(start: Vec, end: Vec, x: Vec) -> Vec:
    """The point of the segment start→end nearest to x (the channel's and the error
    augmentation's ideal-path point)."""
    ax, ay, az = start
    ux, uy, uz = end[0] - ax, end[1] - ay, end[2] - az
    length2 = ux * ux + uy * uy + uz * uz
    s = ((x[0] - ax) * ux + (x[1] - ay) * uy + (x[2] - az) * uz) / length2
    s = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
    return (ax + s * ux, ay + s * uy, az + s * uz)


@dataclass(frozen=True)
class Channel(Field):
    """A channel around the segment start→end: free motion along it, a spring-damper back
    to it (perpendicular components only) once the handle is more than `half_width_m` off
    the segment; beyond the ends the spring pulls to the nearest end point. |F| saturates
    at `max_force_n`, so a channel switched on far from the handle guides, not yanks."""

    start: Vec
    end: Vec
    stiffness_n_per_m: float
    damping_ns_per_m: float = 0.0
    half_width_m: float = 0.0
    max_force_n: float = math.inf
    code: ClassVar[int] = 6
    stiff: ClassVar[bool] = True

    def __post_init__(self) -> None:
        a = _vec("Channel.start", self.start)
        e = _vec("Channel.end", self.end)
        if math.dist(a, e) < 1e-6:
            raise ValueError(f"Channel.start and end must differ by > 1 µm, got {a} and {e}")
        object.__setattr__(self, "start", a)
        object.__setattr__(self, "end", e)
        object.__setattr__(self, "stiffness_n_per_m", _nonneg(
            "Channel.stiffness_n_per_m", self.stiffness_n_per_m, MAX_STIFFNESS_N_PER_M))
        object.__setattr__(self, "damping_ns_per_m", _nonneg(
            "Channel.damping_ns_per_m", self.damping_ns_per_m, MAX_DAMPING_NS_PER_M))
        object.__setattr__(self, "half_width_m", _nonneg("Channel.half_width_m",
                                                         self.half_width_m, 1.0))
        object.__setattr__(self, "max_force_n",
                           _positive_or_inf("Channel.max_force_n", self.max_force_n))

    def active_stiffness_n_per_m(self, x: Vec, t: float) -> float:
        """k once the handle is more than `half_width_m` off the segment (across the
        channel k, along it at most k·(d − w)/d), else 0."""
        px, py, pz = closest_on_segment(self.start, self.end, x)
        ex, ey, ez = px - x[0], py - x[1], pz - x[2]
        w = self.half_width_m
        d2 = ex * ex + ey * ey + ez * ez
        return self.stiffness_n_per_m if d2 > w * w and d2 > 0.0 else 0.0

    def force(self, x: Vec, v: Vec, t: float) -> Vec:
        px, py, pz = closest_on_segment(self.start, self.end, x)
        ex = px - x[0]
        ey = py - x[1]
        ez = pz - x[2]
        dist = math.sqrt(ex * ex + ey * ey + ez * ez)
        if dist <= self.half_width_m or dist == 0.0:
            return (0.0, 0.0, 0.0)
        # spring on the excess over the dead band, damping on the velocity towards the axis
        k, b = self.stiffness_n_per_m, self.damping_ns_per_m
        nx, ny, nz = ex / dist, ey / dist, ez / dist
        vn = v[0] * nx + v[1] * ny + v[2] * nz
        mag = k * (dist - self.half_width_m) - b * vn
        cap = self.max_force_n
        if mag > cap:
            mag = cap
        elif mag < -cap:  # damping against fast motion towards the axis: capped as well
            mag = -cap
        return (mag * nx, mag * ny, mag * nz)

    def pack(self) -> list[float]:
        return [*self.start, *self.end, self.stiffness_n_per_m, self.damping_ns_per_m,
                self.half_width_m, self.max_force_n]


@dataclass(frozen=True)
class ErrorAugmentation(Field):
    """Error augmentation (Patton et al.; Emken & Reinkensmeyer): a force that AMPLIFIES the
    hand's deviation from the ideal path, the segment start→end, to speed up learning.

    With p the point of the segment closest to x (beyond the ends: the nearest end point),
    r = x − p (perpendicular to the segment alongside it) and e = |r|:
    F = gain·(min(e, max_error_m) − dead_band_m)·r/e for e > dead_band_m, else 0, and then
    |F| ≤ max_force_n. On the path and within the dead band (natural variability) there
    is no force; above max_error_m the force stays at its value there (a saturation: a
    hand far off the path is not pushed ever harder). There is no damping term.

    This is a negative stiffness and NOT passive: moving away from the path the field does
    positive work on the hand. It is bounded instead, and construction refuses anything
    unbounded: gain ≤ 500 N/m, 0 < max_force_n ≤ 20 N (finite), 0 < max_error_m ≤ 0.2 m,
    0 ≤ dead_band_m < max_error_m; `check_stiffness` also holds |gain| to the robot's
    stiffness limit. The force never exceeds F_sat = min(gain·(max_error_m − dead_band_m),
    max_force_n) ≤ max_force_n, so the energy it can inject is at most max_force_n × the
    distance the hand moves (its power at most max_force_n·|v|). In continuous time the
    force depends on e only (F = φ(e)·∇e), so the hand returns on the way back to the path
    the energy it was given on the way out; but the stored energy −∫φ de has no lower
    bound (it falls by up to F_sat per metre off the path) and sampling adds its own
    error: no passivity is claimed. The coupled hand stays statically stable near the path
    only while the arm's own endpoint stiffness exceeds the gain; a relaxed arm's is of the
    order of 100–300 N/m (a figure not verified against a source here; a paretic arm may be
    softer), i.e. BELOW the 500 N/m cap, so with a higher gain than the arm's stiffness the
    hand is pushed off the path until the force saturates, and then held off it with the
    constant force F_sat (about F_sat / k_arm away: 20 N / 200 N/m = 0.1 m). Choose the
    gain below the patient's arm stiffness for a hand that is not actively reaching."""

    start: Vec
    end: Vec
    gain_n_per_m: float
    max_force_n: float
    dead_band_m: float = 0.0
    max_error_m: float = 0.05
    code: ClassVar[int] = 8
    stiffness_attr: ClassVar[str] = "gain_n_per_m"
    stiff: ClassVar[bool] = True

    def __post_init__(self) -> None:
        a = _vec("ErrorAugmentation.start", self.start)
        e = _vec("ErrorAugmentation.end", self.end)
        if math.dist(a, e) < 1e-6:
            raise ValueError("ErrorAugmentation.start and end must differ by > 1 µm, "
                             f"got {a} and {e}")
        object.__setattr__(self, "start", a)
        object.__setattr__(self, "end", e)
        why = " (error augmentation is a negative stiffness, not passive: it must be bounded)"
        object.__setattr__(self, "gain_n_per_m", _in_range(
            "ErrorAugmentation.gain_n_per_m", self.gain_n_per_m,
            0.0, ERROR_AUGMENTATION_MAX_GAIN_N_PER_M, "N/m", why=why))
        object.__setattr__(self, "max_force_n", _in_range(
            "ErrorAugmentation.max_force_n", self.max_force_n,
            0.0, ERROR_AUGMENTATION_MAX_FORCE_N, "N", lo_open=True, why=why))
        object.__setattr__(self, "max_error_m", _in_range(
            "ErrorAugmentation.max_error_m", self.max_error_m,
            0.0, ERROR_AUGMENTATION_MAX_ERROR_M, "m", lo_open=True, why=why))
        object.__setattr__(self, "dead_band_m", _in_range(
            "ErrorAugmentation.dead_band_m", self.dead_band_m,
            0.0, self.max_error_m, "m", hi_open=True, why=" (below max_error_m)"))

    def active_stiffness_n_per_m(self, x: Vec, t: float) -> float:
        """|gain| (a negative stiffness, counted by its magnitude as `check_stiffness`
        does) once the hand is beyond the dead band; beyond max_error_m the force's
        magnitude stops growing and its direction turns at F/e ≤ gain: gain bounds both."""
        px, py, pz = closest_on_segment(self.start, self.end, x)
        rx, ry, rz = x[0] - px, x[1] - py, x[2] - pz
        e2 = rx * rx + ry * ry + rz * rz
        db = self.dead_band_m
        return self.gain_n_per_m if e2 > db * db and e2 > 0.0 else 0.0

    def force(self, x: Vec, v: Vec, t: float) -> Vec:
        px, py, pz = closest_on_segment(self.start, self.end, x)
        rx = x[0] - px
        ry = x[1] - py
        rz = x[2] - pz
        e = math.sqrt(rx * rx + ry * ry + rz * rz)
        db = self.dead_band_m
        if e <= db or e == 0.0:
            return (0.0, 0.0, 0.0)
        mag = self.gain_n_per_m * (min(e, self.max_error_m) - db)  # >= 0: pushes outward
        if mag > self.max_force_n:
            mag = self.max_force_n
        g = mag / e
        return (g * rx, g * ry, g * rz)

    def pack(self) -> list[float]:
        return [*self.start, *self.end, self.gain_n_per_m, self.max_force_n,
                self.dead_band_m, self.max_error_m]


@dataclass(frozen=True)
class GravityCompensation(Field):
    """Cancel a fraction (0..1) of the device's and of the patient arm's weight, computed by
    Pinocchio from the robot model (joint space; no Cartesian force)."""

    device: float = 1.0
    arm: float = 1.0
    code: ClassVar[int] = 7

    def __post_init__(self) -> None:
        object.__setattr__(self, "device", _nonneg("GravityCompensation.device",
                                                   self.device, 1.0))
        object.__setattr__(self, "arm", _nonneg("GravityCompensation.arm", self.arm, 1.0))

    def force(self, x: Vec, v: Vec, t: float) -> Vec:
        return (0.0, 0.0, 0.0)

    def pack(self) -> list[float]:
        return [self.device, self.arm]


#: Bounds of `TrackingFeedforward`'s reference (above a passive path's or a game's reach).
FEEDFORWARD_MAX_SPEED_M_S = 2.0
FEEDFORWARD_MAX_ACCEL_M_S2 = 20.0
FEEDFORWARD_MAX_JERK_M_S3 = 2000.0
FEEDFORWARD_MAX_HORIZON_S = 0.1


@dataclass(frozen=True)
class TrackingFeedforward(Field):
    """The reference motion a tracking spring follows, for the servo's computed-torque
    feedforward (joint space, like gravity compensation; no Cartesian force).

    At servo time t the reference has velocity v(t) = v + a·s + ½·j·s² [m/s] and
    acceleration a(t) = a + j·s [m/s²], s = clip(t − t_ref_s, 0, horizon_s) (extrapolated
    between the game's refreshes; past the horizon the velocity holds and the
    acceleration is zero, so a stalled game leaves no open-loop push); the servo renders
    `Robot.tracking_feedforward(q, J, v(t), a(t), arm)`: M·q̈_d + C·q̇_d + friction(q̇_d)
    for the least-norm joint motion that moves the handle so, with the patient's arm's
    inertia when `arm`. The tracking spring then corrects only what the model misses. A
    set holds at most one. Not a stiffness (not scaled by the passivity layer); the
    watchdog's gain fades it with the rest of the field."""

    velocity_m_s: Vec
    accel_m_s2: Vec = (0.0, 0.0, 0.0)
    jerk_m_s3: Vec = (0.0, 0.0, 0.0)
    t_ref_s: float = 0.0
    horizon_s: float = 0.05
    arm: bool = True
    code: ClassVar[int] = 9

    def __post_init__(self) -> None:
        for name, bound in (("velocity_m_s", FEEDFORWARD_MAX_SPEED_M_S),
                            ("accel_m_s2", FEEDFORWARD_MAX_ACCEL_M_S2),
                            ("jerk_m_s3", FEEDFORWARD_MAX_JERK_M_S3)):
            vec = _vec(f"TrackingFeedforward.{name}", getattr(self, name))
            if math.sqrt(vec[0] ** 2 + vec[1] ** 2 + vec[2] ** 2) > bound:
                raise ValueError(f"TrackingFeedforward.{name} must have a magnitude <= "
                                 f"{bound:g}, got {list(vec)}")
            object.__setattr__(self, name, vec)
        t_ref = float(self.t_ref_s)
        if not math.isfinite(t_ref):
            raise ValueError(f"TrackingFeedforward.t_ref_s must be finite, got {self.t_ref_s!r}")
        object.__setattr__(self, "t_ref_s", t_ref)
        object.__setattr__(self, "horizon_s", _nonneg(
            "TrackingFeedforward.horizon_s", self.horizon_s, FEEDFORWARD_MAX_HORIZON_S))
        if self.arm not in (True, False, 0.0, 1.0):
            raise ValueError(f"TrackingFeedforward.arm must be True or False, got {self.arm!r}")
        object.__setattr__(self, "arm", bool(self.arm))

    def force(self, x: Vec, v: Vec, t: float) -> Vec:
        return (0.0, 0.0, 0.0)

    def reference(self, t: float) -> tuple[Vec, Vec]:
        """The reference's (velocity [m/s], acceleration [m/s²]) at servo time t [s]; past
        the horizon (no refresh came) the velocity holds and the acceleration is zero, as
        the tracking spring's target then moves on at constant velocity."""
        s = min(max(t - self.t_ref_s, 0.0), self.horizon_s)
        (vx, vy, vz), (ax, ay, az), (jx, jy, jz) = (self.velocity_m_s, self.accel_m_s2,
                                                    self.jerk_m_s3)
        h = 0.5 * s * s
        v = (vx + ax * s + jx * h, vy + ay * s + jy * h, vz + az * s + jz * h)
        if t - self.t_ref_s > self.horizon_s:
            return v, (0.0, 0.0, 0.0)
        return v, (ax + jx * s, ay + jy * s, az + jz * s)

    def pack(self) -> list[float]:
        return [*self.velocity_m_s, *self.accel_m_s2, *self.jerk_m_s3, self.t_ref_s,
                self.horizon_s, float(self.arm)]


@dataclass(frozen=True)
class FieldSet(Field):
    """The sum of several fields."""

    fields: tuple[Field, ...] = field(default_factory=tuple)
    code: ClassVar[int] = -2

    def __post_init__(self) -> None:
        flat: list[Field] = []
        for f in self.fields:
            if not isinstance(f, Field):
                raise ValueError(f"FieldSet items must be fields, got {f!r}")
            flat.extend(f.items())
        if len(flat) > MAX_FIELDS:
            raise ValueError(f"a field set holds at most {MAX_FIELDS} fields, got {len(flat)}")
        object.__setattr__(self, "fields", tuple(flat))
        dev = sum(f.device for f in flat if isinstance(f, GravityCompensation))
        arm = sum(f.arm for f in flat if isinstance(f, GravityCompensation))
        if dev > 1.0 + 1e-12 or arm > 1.0 + 1e-12:
            raise ValueError(f"gravity compensation fractions add up to device={dev:g}, "
                             f"arm={arm:g}; each must be <= 1")
        ff = tuple(f for f in flat if isinstance(f, TrackingFeedforward))
        if len(ff) > 1:
            raise ValueError(f"a field set holds at most one TrackingFeedforward, got {len(ff)}")
        object.__setattr__(self, "_feedforward", ff[0] if ff else None)
        ctl = tuple(f for f in flat if f.controlled)
        if len(ctl) > 1:
            raise ValueError(f"a field set holds at most one passive motion, got {len(ctl)}")
        if ctl and ff:
            raise ValueError("a passive motion makes its own feedforward: a field set holds "
                             "a PassiveMotion or a TrackingFeedforward, not both")
        object.__setattr__(self, "_controlled", ctl[0] if ctl else None)
        forces = tuple(f for f in flat if not (f.controlled or isinstance(
            f, GravityCompensation | TrackingFeedforward)))
        object.__setattr__(self, "_forces", forces)
        object.__setattr__(self, "_stiff", tuple(f for f in forces if f.stiff))
        object.__setattr__(self, "_scaled", tuple((f, f.stiff) for f in forces))
        object.__setattr__(self, "_local", tuple(
            f for f in flat if isinstance(f, Spring) and f.local))
        object.__setattr__(self, "_gravity", (dev, arm))

    def items(self) -> tuple[Field, ...]:
        return self.fields

    def force(self, x: Vec, v: Vec, t: float) -> Vec:
        fx = fy = fz = 0.0
        for f in self._forces:  # type: ignore[attr-defined]
            a, b, c = f.force(x, v, t)
            fx += a
            fy += b
            fz += c
        return (fx, fy, fz)

    def active_stiffness_n_per_m(self, x: Vec, t: float) -> float:
        """The sum of the fields' `active_stiffness_n_per_m` [N/m] at x, t."""
        k = 0.0
        for f in self._stiff:  # type: ignore[attr-defined]
            k += f.active_stiffness_n_per_m(x, t)
        return k

    def force_scaled(self, x: Vec, v: Vec, t: float, scale: float) -> Vec:
        """`force` with the stiff fields' forces (`Field.stiff`: springs, walls, channels,
        error augmentation — with their damping) multiplied by `scale`; dampers and
        constant forces as they are. Summed in the same order as `force`, so scale 1
        gives the same floats."""
        fx = fy = fz = 0.0
        for f, stiff in self._scaled:  # type: ignore[attr-defined]
            a, b, c = f.force(x, v, t)
            if stiff:
                a, b, c = a * scale, b * scale, c * scale
            fx += a
            fy += b
            fz += c
        return (fx, fy, fz)

    def local_gains(self, x: Vec, v: Vec, t: float) -> tuple[float, float] | None:
        """The summed `Spring.local_gains` of the set's local springs (isotropic stiffness
        [N/m], damping [N·s/m]), or None when the set has none."""
        local = self._local  # type: ignore[attr-defined]
        if not local:
            return None
        k = b = 0.0
        for f in local:
            dk, db = f.local_gains(x, v, t)
            k += dk
            b += db
        return (k, b)

    @property
    def gravity(self) -> tuple[float, float]:
        """(device, arm) gravity-compensation fractions of the whole set."""
        return self._gravity  # type: ignore[attr-defined]

    @property
    def feedforward(self) -> TrackingFeedforward | None:
        """The set's `TrackingFeedforward`, or None."""
        return self._feedforward  # type: ignore[attr-defined]

    @property
    def passive(self) -> Any:
        """The set's field that the servo runs through a controller (a
        `device.passive_motion.PassiveMotion`), or None."""
        return self._controlled  # type: ignore[attr-defined]

    def pack(self) -> list[float]:
        raise TypeError("a FieldSet packs as several slots; use pack_fields()")


def as_field_set(f: Field) -> FieldSet:
    """Any field as a `FieldSet` (the form the servo loop evaluates)."""
    return f if isinstance(f, FieldSet) else FieldSet(f.items())


_FIELD_TYPES: tuple[type[Field], ...] = (
    Spring, Damper, ConstantForce, PlaneWall, BoxWall, Channel, GravityCompensation,
    ErrorAugmentation, TrackingFeedforward)
_BY_CODE: dict[int, type[Field]] = {cls.code: cls for cls in _FIELD_TYPES}
#: `device.passive_motion.PassiveMotion`'s code (that module imports this one)
PASSIVE_MOTION_CODE = 10.0
if len(_BY_CODE) != len(_FIELD_TYPES):
    raise RuntimeError("device.fields: field type codes must be unique")


def pack_fields(f: Field) -> np.ndarray:
    """Pack a field (set) into MAX_FIELDS × SLOT_FLOATS float64; unused slots have code −1."""
    out = np.full((MAX_FIELDS, SLOT_FLOATS), np.nan)
    out[:, 0] = -1.0
    for i, item in enumerate(as_field_set(f).fields):
        params = item.pack()
        if len(params) > SLOT_FLOATS - 1:  # slot 0 holds the code
            raise ValueError(f"{type(item).__name__} packs {len(params)} floats; a slot holds "
                             f"at most {SLOT_FLOATS - 1} after the code")
        out[i, 0] = float(item.code)
        out[i, 1:1 + len(params)] = params
    return out.reshape(-1)


def unpack_fields(buf: np.ndarray) -> FieldSet:
    """Inverse of `pack_fields`; every field is re-validated, so a corrupted buffer raises
    `ValueError` instead of reaching the loop."""
    slots = np.asarray(buf, dtype=float).reshape(MAX_FIELDS, SLOT_FLOATS)
    items: list[Field] = []
    for row in slots:
        code = row[0]
        if code == -1.0:
            continue
        p = [float(x) for x in row[1:]]
        if code == PASSIVE_MOTION_CODE:  # its module builds on this one: imported here
            from device.passive_motion import PassiveMotion

            items.append(PassiveMotion.unpack(p))
            continue
        if not math.isfinite(code) or int(code) not in _BY_CODE or int(code) != code:
            raise ValueError(f"unknown field code {code!r} in packed field buffer")
        cls = _BY_CODE[int(code)]
        if cls is Spring:
            items.append(Spring(tuple(p[0:3]), p[3], p[4], tuple(p[5:8]), p[8], p[9], p[10],
                                p[11], p[12]))
        elif cls is Damper:
            items.append(Damper(p[0]))
        elif cls is ConstantForce:
            items.append(ConstantForce(tuple(p[0:3])))
        elif cls is PlaneWall:
            items.append(PlaneWall(tuple(p[0:3]), tuple(p[3:6]), p[6], p[7]))
        elif cls is BoxWall:
            items.append(BoxWall(tuple(p[0:3]), tuple(p[3:6]), p[6], p[7]))
        elif cls is Channel:
            items.append(Channel(tuple(p[0:3]), tuple(p[3:6]), p[6], p[7], p[8], p[9]))
        elif cls is ErrorAugmentation:
            items.append(ErrorAugmentation(tuple(p[0:3]), tuple(p[3:6]), p[6], p[7], p[8],
                                           p[9]))
        elif cls is TrackingFeedforward:
            items.append(TrackingFeedforward(tuple(p[0:3]), tuple(p[3:6]), tuple(p[6:9]),
                                             p[9], p[10], p[11]))
        else:
            items.append(GravityCompensation(p[0], p[1]))
    return FieldSet(tuple(items))


def check_stiffness(fs: FieldSet, limit_n_per_m: float, robot: str = "the robot") -> None:
    """Raise `ValueError` if any field of the set is stiffer than `limit_n_per_m`, the
    stiffest field the robot renders passively (`Robot.max_stiffness_n_per_m`).

    Each field names its stiffness attribute in `Field.stiffness_attr`; the magnitude is
    checked, so `ErrorAugmentation.gain_n_per_m` (a negative stiffness) is held to the
    same limit. Fields without that attribute (dampers, constant forces) pass."""
    for f in fs.fields:
        attr = f.stiffness_attr
        k = abs(getattr(f, attr, 0.0))
        if k > limit_n_per_m:
            raise ValueError(f"{type(f).__name__}.{attr} = {k:g} N/m exceeds the "
                             f"{limit_n_per_m:g} N/m {robot} can render stably at 1 kHz")
