"""Paths and timing of the passive motion mode: geometry, time scaling, replanning.

This module owns the pure, deterministic part of the passive motion mode of seed 000
(Shin & Lee, `000_8f88779017f90984.txt`, sections 3.2 and 4): *where* the handle goes and
*when*. The servo integration, the spasm detection (force limit, default 60 N), the hold,
the wait (default 4 s) and the CLI are built on it elsewhere.

Seed numbers used here (section 4): "a circle of diameter 40 cm" (지름 40cm — the 40 cm
is the DIAMETER, so `size_m` of a circle is its diameter), drawn counter-clockwise from in
front of the body; 32 s to complete without a spasm; a spasm at 12.3 s; resume after the
wait at half the previous speed; 64 s to complete with the spasm.

Paths (section 3.2: line, circle and square, in the XY plane parallel to the table or the
YZ plane perpendicular to it) lie in a plane through `centre` [m] (robot base frame) with
in-plane axes (u, v) and normal n = u × v: `xy` has (u, v, n) = (x, y, z), `yz` has
(y, z, x). Every path starts at rest on the +v side of the centre (in `xy`, +y is towards
the patient, so every XY path starts in front of the body as in the seed's Fig. 7), is
closed (ends where it started, so laps chain) and is parameterised by arc length
s ∈ [0, L] [m]:

- `line`: a back-and-forth stroke of length `size_m` along v: c + (size/2)v →
  c − (size/2)v → back; L = 2·size. A line exercise returns the arm to where it began,
  like the circle and the square; the turn-back point is a stop point.
- `circle`: diameter `size_m`, starting at c + (size/2)v, counter-clockwise about n
  (in `xy`: counter-clockwise seen from above, as in the seed); L = π·size; no corners.
- `square`: edge `size_m`, axis-aligned in (u, v), starting at the corner (+u, +v) and
  running counter-clockwise about n; L = 4·size; the four corners are stop points.

Stop points (the ends and every corner or turn-back) are where the motion comes to rest.

Timing law (`plan`): the period T [s] is shared over the moves between stop points in
proportion to their length (equal peak speed on every move), and the sum is exactly T.
- A straight move (line stroke, square edge) follows a minimum-jerk time scaling
  s = d·(10u³ − 15u⁴ + 6u⁵), u = t/D: zero velocity and acceleration at both ends, peak
  speed 1.875·d/D at u = ½, peak acceleration (10/√3)·d/D² ≈ 5.7735·d/D².
- The circle is one "cruise" move: constant speed v_c along the arc, entered and left by
  blends of length t_b = `blend_fraction`·T (default 1/8, 4 s of the seed's 32 s) in
  which the speed follows the quintic smoothstep v = v_c·h(t/t_b), h(u) = 10u³ − 15u⁴ +
  6u⁵, so acceleration is continuous and zero at rest. Each blend covers v_c·t_b/2, hence
  v_c = L/(T − t_b) and the completion time is exactly T. Why not one minimum-jerk over
  the whole circle: the seed's "half the previous speed" only has a plain meaning when
  the speed is constant, and the cruise law's peak speed is 1.14·L/T instead of 1.875·L/T.

Replanning after a stop (`PathPlan.remaining_from(s_stop, f)`): the remaining path is
covered at f × the original speed, "half speed takes twice as long": the remaining
duration is exactly (T − t(s_stop))/f, where t(s_stop) is the original plan's time at
s_stop; each remaining move keeps its original duration stretched by 1/f. The new plan
starts at rest at s_stop and ends at rest at the path end; corners ahead are still
taken at rest. A partial cruise move gets new blends t_b' = D' − d'/(f·v_c) (D', d' its
new duration and remaining arc), which makes the new cruise speed exactly f·v_c as well
(for a stop in the cruise, t_b' = t_b/(2f): at f = ½ the blends stay 4 s); a stop in the
final blend leaves too little arc for that, and the rest is two blends, t_b' = D'/2. A partial
minimum-jerk move is a new minimum-jerk over its remaining arc in D'.

The seed experiment with this law: no spasm → 32 s. A stop at 12.3 s (in the cruise),
held 8.3 s (release at 20.6 s), a 4 s wait (resume at 24.6 s), the rest at half speed:
(32 − 12.3)/0.5 = 39.4 s, completion 24.6 + 39.4 = 64.0 s — the seed's figure, exactly
(`predict_run`). Plan times are relative to the plan's own start (t ∈ [0, duration]).

Checks before motion: `check_reachable` (workspace box, IK, joint limits along the path)
and `check_speed` (peak speed against `device.safety.SafetyConfig.speed_limit_m_s`,
1.5 m/s by default, and an optional acceleration limit). Units: m, s, m/s, m/s², rad.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import minimize_scalar

if TYPE_CHECKING:  # only for annotations: a duck-typed robot (a stub) works too
    from device.robots.base import Robot

PATH_NAMES = ("line", "circle", "square")
PLANE_NAMES = ("xy", "yz")
#: (u, v) in-plane axes per plane, base frame; the normal is u × v
PLANE_AXES: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "xy": ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    "yz": ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
}
#: each blend of the circle's cruise law lasts this fraction of its period
DEFAULT_BLEND_FRACTION = 0.125
#: peak speed of a minimum-jerk move, × distance / duration
MIN_JERK_PEAK_SPEED = 1.875
#: peak acceleration of a minimum-jerk move, × distance / duration² (10/√3)
MIN_JERK_PEAK_ACCEL = 10.0 / math.sqrt(3.0)
#: a point this far [m] outside the workspace box still counts as inside (rounding)
BOX_TOLERANCE_M = 1e-9
#: an arc length this close [m] to a stop point is taken as that stop point
SNAP_M = 1e-12
#: arc-length sampling step of `check_reachable` [m]
DEFAULT_REACH_STEP_M = 0.002

Vec3 = tuple[float, float, float]


# ------------------------------------------------------------------------ validation
def _finite(name: str, value: object) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a number, got {value!r}") from exc
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return x


def _positive(name: str, value: object, unit: str) -> float:
    x = _finite(name, value)
    if x <= 0.0:
        raise ValueError(f"{name} must be > 0 {unit}, got {value!r}")
    return x


def check_speed_factor(speed_factor: object) -> float:
    """The slow factor as a float; `ValueError` unless it lies in (0, 1]."""
    try:
        f = float(speed_factor)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        f = math.nan
    if not 0.0 < f <= 1.0:  # also refuses NaN
        raise ValueError(f"speed_factor (slow factor) must be in (0, 1], got {speed_factor!r}")
    return f


def _vec3(name: str, value: object) -> Vec3:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a 3-vector [m], got {value!r}") from exc
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be a finite 3-vector [m], got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _choice(kind: str, name: object, valid: Sequence[str]) -> str:
    if not isinstance(name, str) or name not in valid:
        raise ValueError(f"unknown {kind} {name!r}; valid {kind}s are {', '.join(valid)}")
    return name


# -------------------------------------------------------------------------- geometry
@dataclass(frozen=True)
class Segment:
    """One smooth piece of a path, between two stop points.

    `kind` "line": from `start` along the unit `direction` for `length_m`.
    `kind` "arc": centre `start`, radius `radius_m`, position
    start + r(cos φ e1 + sin φ e2) with φ = phi0 + ds/r (counter-clockwise about e1 × e2).
    """

    kind: str
    start: Vec3
    length_m: float
    direction: Vec3 = (0.0, 0.0, 0.0)
    e1: Vec3 = (0.0, 0.0, 0.0)
    e2: Vec3 = (0.0, 0.0, 0.0)
    radius_m: float = 0.0
    phi0: float = 0.0

    @property
    def curvature_per_m(self) -> float:
        """1/r for an arc, 0 for a straight piece [1/m]."""
        return 1.0 / self.radius_m if self.kind == "arc" else 0.0

    def geometry(self, ds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position [m], unit tangent and d²p/ds² [1/m] at arc length ds into the piece."""
        if self.kind == "line":
            d = np.array(self.direction)
            return np.array(self.start) + ds * d, d, np.zeros(3)
        r = self.radius_m
        phi = self.phi0 + ds / r
        c, s = math.cos(phi), math.sin(phi)
        e1, e2 = np.array(self.e1), np.array(self.e2)
        radial = c * e1 + s * e2
        return np.array(self.start) + r * radial, -s * e1 + c * e2, -radial / r


@dataclass(frozen=True)
class Path:
    """A closed path of smooth segments; s ∈ [0, length_m]; rest at every stop point."""

    name: str
    plane: str
    centre: Vec3
    size_m: float
    segments: tuple[Segment, ...]
    #: arc length at the start of each segment [m] (derived)
    offsets: tuple[float, ...] = field(init=False)
    #: total arc length L [m] (derived)
    length_m: float = field(init=False)

    def __post_init__(self) -> None:
        if not self.segments:
            raise ValueError("a path needs at least one segment")
        out = [0.0]
        for seg in self.segments:
            out.append(out[-1] + seg.length_m)
        object.__setattr__(self, "offsets", tuple(out[:-1]))
        object.__setattr__(self, "length_m", out[-1])

    @property
    def stop_points(self) -> tuple[float, ...]:
        """Arc lengths [m] where the motion rests: the start, every corner, the end."""
        return (*self.offsets, self.length_m)

    def segment_index(self, s: float) -> int:
        """The segment holding arc length s; a boundary belongs to the segment it starts."""
        idx = int(np.searchsorted(self.offsets, s, side="right")) - 1
        return min(max(idx, 0), len(self.segments) - 1)

    def _local(self, s: float, index: int | None) -> tuple[Segment, float]:
        s = min(max(float(s), 0.0), self.length_m)
        i = self.segment_index(s) if index is None else index
        seg = self.segments[i]
        return seg, min(max(s - self.offsets[i], 0.0), seg.length_m)

    def position(self, s: float, index: int | None = None) -> np.ndarray:
        """Point [m] at arc length s (clamped to [0, L])."""
        seg, ds = self._local(s, index)
        return seg.geometry(ds)[0]

    def tangent(self, s: float, index: int | None = None) -> np.ndarray:
        """Unit tangent at arc length s (at a corner: the tangent of the segment ahead)."""
        seg, ds = self._local(s, index)
        return seg.geometry(ds)[1]


def make_path(name: str, plane: str, centre: object, size_m: float) -> Path:
    """The named path ("line", "circle", "square") in `plane` ("xy", "yz") through
    `centre` [m]; `size_m` is the line's stroke, the circle's DIAMETER, the square's edge."""
    name = _choice("path", name, PATH_NAMES)
    plane = _choice("plane", plane, PLANE_NAMES)
    c = np.array(_vec3("centre", centre))
    size = _positive("size_m", size_m, "m")
    u, v = (np.array(a) for a in PLANE_AXES[plane])
    h = 0.5 * size

    def tup(a: np.ndarray) -> Vec3:
        return (float(a[0]), float(a[1]), float(a[2]))

    if name == "circle":
        segments: tuple[Segment, ...] = (
            Segment("arc", tup(c), math.pi * size, e1=tup(u), e2=tup(v), radius_m=h,
                    phi0=0.5 * math.pi),)
    else:
        if name == "line":
            corners = [(0.0, h), (0.0, -h), (0.0, h)]
        else:
            corners = [(h, h), (-h, h), (-h, -h), (h, -h), (h, h)]
        pts = [c + a * u + b * v for a, b in corners]
        segs = []
        for p0, p1 in zip(pts[:-1], pts[1:], strict=True):
            length = float(np.linalg.norm(p1 - p0))
            segs.append(Segment("line", tup(p0), length, direction=tup((p1 - p0) / length)))
        segments = tuple(segs)
    return Path(name, plane, tup(c), size, segments)


# ---------------------------------------------------------------------------- timing
def _h(u: float) -> float:
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def _dh(u: float) -> float:
    return 30.0 * u * u * (1.0 - u) * (1.0 - u)


def _ddh(u: float) -> float:
    return u * (60.0 + u * (-180.0 + 120.0 * u))


def _big_h(u: float) -> float:
    """∫₀ᵘ h: the distance of a smoothstep speed blend, H(1) = ½."""
    return u ** 4 * (2.5 + u * (-3.0 + u))


@dataclass(frozen=True)
class Move:
    """Motion from rest at arc length s0 to rest at s1 [m] on one segment, starting at
    plan time t0 [s] and lasting duration_s [s].

    `blend_s` None: minimum-jerk time scaling. Otherwise the cruise law: constant speed
    `cruise_speed_m_s` between two smoothstep blends of blend_s [s] each.
    """

    segment: int
    s0: float
    s1: float
    t0: float
    duration_s: float
    blend_s: float | None = None

    @property
    def distance_m(self) -> float:
        return self.s1 - self.s0

    @property
    def cruise_speed_m_s(self) -> float:
        """Cruise speed of a cruise move [m/s] (for minimum-jerk: its mean speed)."""
        tb = self.blend_s or 0.0
        return self.distance_m / (self.duration_s - tb)

    def progress(self, tau: float) -> tuple[float, float, float]:
        """(ds [m], ṡ [m/s], s̈ [m/s²]) at time tau [s] into the move (clamped)."""
        d, dur = self.distance_m, self.duration_s
        tau = min(max(tau, 0.0), dur)
        if self.blend_s is None:
            u = tau / dur
            return d * _h(u), d / dur * _dh(u), d / (dur * dur) * _ddh(u)
        tb = self.blend_s
        vc = d / (dur - tb)
        if tau <= tb:
            u = tau / tb
            return vc * tb * _big_h(u), vc * _h(u), vc / tb * _dh(u)
        if tau >= dur - tb:
            u = (dur - tau) / tb
            return d - vc * tb * _big_h(u), vc * _h(u), -vc / tb * _dh(u)
        return vc * (0.5 * tb + tau - tb), vc, 0.0

    def time_at(self, ds: float) -> float:
        """Time [s] into the move at which it has covered ds [m] (inverse of progress)."""
        d, dur = self.distance_m, self.duration_s
        if ds <= 0.0:
            return 0.0
        if ds >= d:
            return dur
        if self.blend_s is not None:
            tb = self.blend_s
            vc = d / (dur - tb)
            if 0.5 * vc * tb <= ds <= d - 0.5 * vc * tb and dur > 2.0 * tb:
                return tb + (ds - 0.5 * vc * tb) / vc
        lo, hi = 0.0, dur
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if mid in (lo, hi):
                break
            if self.progress(mid)[0] < ds:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    def peak_speed_m_s(self) -> float:
        """Largest ṡ [m/s] of the move (analytic)."""
        if self.blend_s is None:
            return MIN_JERK_PEAK_SPEED * self.distance_m / self.duration_s
        return self.cruise_speed_m_s

    def peak_tangential_accel_m_s2(self) -> float:
        """Largest |s̈| [m/s²] of the move (analytic)."""
        if self.blend_s is None:
            return MIN_JERK_PEAK_ACCEL * self.distance_m / self.duration_s ** 2
        return MIN_JERK_PEAK_SPEED * self.cruise_speed_m_s / self.blend_s


@dataclass(frozen=True)
class Peaks:
    """Peak handle speed [m/s] and acceleration magnitude [m/s²] of a plan, and when."""

    speed_m_s: float
    accel_m_s2: float
    t_speed_s: float
    t_accel_s: float


@dataclass(frozen=True)
class PathPlan:
    """A timed motion along `path` from rest at `s_start` to rest at its end.

    `moves` are consecutive in time from t = 0 and in arc length from `s_start`;
    `duration_s` is their total. `sample(t)` gives the reference, clamped outside
    [0, duration_s].
    """

    path: Path
    moves: tuple[Move, ...]

    @property
    def duration_s(self) -> float:
        """Completion time of this plan [s]: the sum of its moves' durations."""
        return float(sum(m.duration_s for m in self.moves))

    @property
    def s_start(self) -> float:
        return self.moves[0].s0

    @property
    def s_end(self) -> float:
        return self.moves[-1].s1

    @property
    def stop_points(self) -> tuple[float, ...]:
        """Arc lengths [m] where this plan rests: its start and the end of every move."""
        return (self.s_start, *(m.s1 for m in self.moves))

    @property
    def stop_times(self) -> tuple[float, ...]:
        """Plan times [s] at which it rests (the start and the end of every move)."""
        return (0.0, *(m.t0 + m.duration_s for m in self.moves))

    def _snap(self, s: float) -> float:
        """s, or the stop point it lies within `SNAP_M` of (rounding of corner positions)."""
        for point in self.stop_points:
            if abs(s - point) <= SNAP_M:
                return point
        return s

    def _move_at_time(self, t: float) -> Move:
        starts = np.array([m.t0 for m in self.moves])
        i = int(np.searchsorted(starts, t, side="right")) - 1
        return self.moves[min(max(i, 0), len(self.moves) - 1)]

    def s_of_t(self, t: float) -> float:
        """Arc length [m] reached at plan time t [s] (clamped)."""
        t = min(max(float(t), 0.0), self.duration_s)
        m = self._move_at_time(t)
        return m.s0 + m.progress(t - m.t0)[0]

    def t_of_s(self, s: float) -> float:
        """Plan time [s] at which arc length s [m] is reached (s in [s_start, s_end])."""
        s = self._snap(_finite("s", s))
        if not self.s_start <= s <= self.s_end:
            raise ValueError(f"arc length {s!r} m is outside this plan's "
                             f"[{self.s_start:.6g}, {self.s_end:.6g}] m")
        starts = np.array([m.s0 for m in self.moves])
        i = int(np.searchsorted(starts, s, side="right")) - 1
        m = self.moves[min(max(i, 0), len(self.moves) - 1)]
        return m.t0 + m.time_at(s - m.s0)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position [m], velocity [m/s], acceleration [m/s²]) at plan time t [s]."""
        t = min(max(float(t), 0.0), self.duration_s)
        m = self._move_at_time(t)
        ds, sd, sdd = m.progress(t - m.t0)
        seg = self.path.segments[m.segment]
        offset = self.path.offsets[m.segment]
        p, tangent, curv = seg.geometry(min(max(m.s0 + ds - offset, 0.0), seg.length_m))
        return p, tangent * sd, tangent * sdd + curv * (sd * sd)

    def remaining_from(self, s_stop: float, speed_factor: float) -> PathPlan:
        """The rest of the path from rest at arc length s_stop [m] at speed_factor × this
        plan's speed (0 < f ≤ 1): duration exactly (duration_s − t_of_s(s_stop)) / f.

        Raises `ValueError` for a bad factor or when nothing remains after s_stop.
        """
        f = check_speed_factor(speed_factor)
        s_stop = self._snap(_finite("s_stop", s_stop))
        if not self.s_start <= s_stop < self.s_end:
            raise ValueError(f"s_stop {s_stop!r} m must lie in [{self.s_start:.6g}, "
                             f"{self.s_end:.6g}) m; at the end nothing remains")
        t_stop = self.t_of_s(s_stop)
        moves: list[Move] = []
        t0 = 0.0
        for m in self.moves:
            t_end = m.t0 + m.duration_s
            if t_end <= t_stop:
                continue
            s0 = max(m.s0, s_stop)
            dist = m.s1 - s0
            if dist <= 0.0:
                continue
            dur = (t_end - max(m.t0, t_stop)) / f
            if dur <= 0.0:
                continue
            blend = None
            if m.blend_s is not None:
                blend = dur - dist / (f * m.cruise_speed_m_s)
                if not 0.0 < blend <= 0.5 * dur:
                    blend = 0.5 * dur
            moves.append(Move(m.segment, s0, m.s1, t0, dur, blend))
            t0 += dur
        if not moves:
            raise ValueError(f"nothing remains after s_stop {s_stop!r} m")
        return PathPlan(self.path, tuple(moves))

    def remaining_after(self, t_stop: float, speed_factor: float) -> PathPlan:
        """`remaining_from` at the arc length this plan reaches at time t_stop [s]."""
        return self.remaining_from(self.s_of_t(_finite("t_stop", t_stop)), speed_factor)


def plan(path: Path, period_s: float, *,
         blend_fraction: float = DEFAULT_BLEND_FRACTION) -> PathPlan:
    """Time `path` to complete in exactly `period_s` [s] (see the module docstring).

    Time is shared over the segments in proportion to their length; straight segments
    are minimum-jerk, an arc (the circle) uses the cruise law with blends of
    blend_fraction × its duration (0 < blend_fraction ≤ ½; ½ means no cruise).
    """
    period = _positive("period_s", period_s, "s")
    bf = _finite("blend_fraction", blend_fraction)
    if not 0.0 < bf <= 0.5:
        raise ValueError(f"blend_fraction must be in (0, 0.5], got {blend_fraction!r}")
    total = path.length_m
    moves = []
    t0 = 0.0
    for i, (seg, s0) in enumerate(zip(path.segments, path.offsets, strict=True)):
        dur = period - t0 if i == len(path.segments) - 1 else period * seg.length_m / total
        blend = bf * dur if seg.kind == "arc" else None
        moves.append(Move(i, s0, s0 + seg.length_m, t0, dur, blend))
        t0 += dur
    return PathPlan(path, tuple(moves))


def plan_path(name: str, plane: str, centre: object, size_m: float, period_s: float, *,
              blend_fraction: float = DEFAULT_BLEND_FRACTION) -> PathPlan:
    """`plan(make_path(name, plane, centre, size_m), period_s)`."""
    return plan(make_path(name, plane, centre, size_m), period_s,
                blend_fraction=blend_fraction)


# ------------------------------------------------------------------ limits and checks
def _accel_norm(m: Move, kappa: float, tau: float) -> float:
    _, sd, sdd = m.progress(tau)
    return math.hypot(sdd, kappa * sd * sd)


def _neg_accel_norm(tau: float, m: Move, kappa: float) -> float:
    return -_accel_norm(m, kappa, float(tau))


def peak_speed_acceleration(p: PathPlan) -> Peaks:
    """Peak handle speed [m/s] and acceleration magnitude [m/s²] of plan p.

    Speed is analytic (|v| = ṡ). Acceleration is analytic on straight moves (|a| = |s̈|);
    on the arc |a| = √(s̈² + (ṡ²/r)²) is maximised by a dense scan refined with a
    bounded scalar search (relative error < 1e-9).
    """
    best_v = (-1.0, 0.0)
    best_a = (-1.0, 0.0)
    for m in p.moves:
        if m.blend_s is None:
            tv, ta = 0.5 * m.duration_s, (0.5 - math.sqrt(3.0) / 6.0) * m.duration_s
        else:
            tv, ta = 0.5 * m.duration_s, 0.5 * m.blend_s
        v = m.peak_speed_m_s()
        if v > best_v[0]:
            best_v = (v, m.t0 + tv)
        kappa = p.path.segments[m.segment].curvature_per_m
        if kappa == 0.0:
            a = m.peak_tangential_accel_m_s2()
        else:
            taus = np.linspace(0.0, m.duration_s, 2049)
            vals = [_accel_norm(m, kappa, float(x)) for x in taus]
            k = int(np.argmax(vals))
            lo, hi = float(taus[max(k - 1, 0)]), float(taus[min(k + 1, len(taus) - 1)])
            res = minimize_scalar(_neg_accel_norm, bounds=(lo, hi), args=(m, kappa),
                                  method="bounded", options={"xatol": 1e-12})
            if -float(res.fun) > vals[k]:
                ta, a = float(res.x), -float(res.fun)
            else:
                ta, a = float(taus[k]), float(vals[k])
        if a > best_a[0]:
            best_a = (a, m.t0 + ta)
    return Peaks(best_v[0], best_a[0], best_v[1], best_a[1])


def check_speed(p: PathPlan, speed_limit_m_s: float | None = None,
                accel_limit_m_s2: float | None = None) -> Peaks:
    """Refuse (`ValueError`) a plan whose peak speed exceeds `speed_limit_m_s` (default:
    the device's `SafetyConfig().speed_limit_m_s`, 1.5 m/s) or whose peak acceleration
    exceeds `accel_limit_m_s2` (if given); the message gives the shortest duration that
    would pass. Returns the peaks."""
    if speed_limit_m_s is None:
        from device.safety import SafetyConfig
        speed_limit_m_s = SafetyConfig().speed_limit_m_s
    vmax = _positive("speed_limit_m_s", speed_limit_m_s, "m/s")
    peaks = peak_speed_acceleration(p)
    dur = p.duration_s
    if peaks.speed_m_s > vmax:
        raise ValueError(
            f"{p.path.name} plan of {dur:.4g} s would reach {peaks.speed_m_s:.4g} m/s at "
            f"t = {peaks.t_speed_s:.4g} s, above the speed limit {vmax:.4g} m/s; it needs "
            f"at least {dur * peaks.speed_m_s / vmax:.4g} s")
    if accel_limit_m_s2 is not None:
        amax = _positive("accel_limit_m_s2", accel_limit_m_s2, "m/s²")
        if peaks.accel_m_s2 > amax:
            raise ValueError(
                f"{p.path.name} plan of {dur:.4g} s would reach {peaks.accel_m_s2:.4g} m/s² "
                f"at t = {peaks.t_accel_s:.4g} s, above the limit {amax:.4g} m/s²; it "
                f"needs at least {dur * math.sqrt(peaks.accel_m_s2 / amax):.4g} s")
    return peaks


@dataclass(frozen=True)
class JointPath:
    """The joint positions [rad] (n, nq) that put the handle on the path at arc lengths
    s_m [m] (n,), as found by `check_reachable`."""

    s_m: np.ndarray
    q_rad: np.ndarray


def _arc_samples(p: PathPlan, step_m: float) -> np.ndarray:
    n = max(2, int(math.ceil((p.s_end - p.s_start) / step_m)) + 1)
    s = np.linspace(p.s_start, p.s_end, n)
    return np.unique(np.concatenate([s, np.array(p.stop_points)]))


def check_reachable(p: PathPlan, robot: Robot, margin_rad: float = 0.0,
                    step_m: float = DEFAULT_REACH_STEP_M) -> JointPath:
    """Refuse (`ValueError`) a plan whose path leaves what `robot` can do.

    Samples the plan's path every `step_m` [m] (and at every stop point) and checks, in
    this order, that each point lies in `robot.workspace_box()` (± 1 nm), that `robot.ik`
    solves it (seeded with the previous solution), and that the solution lies at least
    `margin_rad` inside the joint limits. The error names the first failing point (its
    arc length and position) and the reason. Returns the joint path on success.
    """
    margin = _finite("margin_rad", margin_rad)
    step = _positive("step_m", step_m, "m")
    lo, hi = (np.asarray(a, dtype=float) for a in robot.workspace_box())
    ss = _arc_samples(p, step)
    qs = []
    q_prev = None
    for s in ss:
        pt = p.path.position(float(s))
        where = (f"{p.path.name} point at s = {s:.4f} m, p = "
                 f"{np.round(pt, 4).tolist()} m")
        below, above = lo - pt, pt - hi
        if np.any(below > BOX_TOLERANCE_M) or np.any(above > BOX_TOLERANCE_M):
            axis = int(np.argmax(np.maximum(below, above)))
            side, by = (("below", below[axis]) if below[axis] > above[axis]
                        else ("above", above[axis]))
            raise ValueError(
                f"{where} is outside the {robot.name} workspace box "
                f"{np.round(lo, 4).tolist()}..{np.round(hi, 4).tolist()} m "
                f"({'xyz'[axis]} {side} the box by {by:.4f} m)")
        try:
            q = np.asarray(robot.ik(pt, q_prev), dtype=float)
        except ValueError as exc:
            raise ValueError(f"{where}: inverse kinematics failed: {exc}") from exc
        if not robot.within_limits(q, margin=margin):
            lo_q, hi_q = robot.q_lower + margin, robot.q_upper - margin
            bad = int(np.argmax(np.maximum(lo_q - q, q - hi_q)))
            raise ValueError(
                f"{where} needs joint {bad} at {math.degrees(q[bad]):.2f} deg, outside its "
                f"limits {math.degrees(robot.q_lower[bad]):.2f}.."
                f"{math.degrees(robot.q_upper[bad]):.2f} deg with a margin of "
                f"{math.degrees(margin):.2f} deg")
        qs.append(q)
        q_prev = q
    return JointPath(ss, np.array(qs))


# ---------------------------------------------------------------- expected run timing
@dataclass(frozen=True)
class RunTiming:
    """Ideal timing of a passive run [s]: completion and one (t_stop, t_release,
    t_resume) per spasm, in run time."""

    completion_time_s: float
    stops: tuple[tuple[float, float, float], ...]


def predict_run(p: PathPlan, spasms: Sequence[tuple[float, float]], wait_s: float,
                slow_factor: float) -> RunTiming:
    """The ideal timing of plan p with spasms [(onset [s], duration [s]), ...] in run time:
    the motion stops at the onset (at the arc length reached), holds for the spasm,
    waits `wait_s`, then covers the rest at `slow_factor` × the speed before the stop
    (so a second spasm slows it again). Each onset must fall while the robot moves."""
    wait = _finite("wait_s", wait_s)
    if wait < 0.0:
        raise ValueError(f"wait_s must be >= 0 s, got {wait_s!r}")
    f = check_speed_factor(slow_factor)
    current, t_begin = p, 0.0
    stops = []
    for onset, length in sorted((_finite("onset", a), _finite("duration", b))
                                for a, b in spasms):
        if length < 0.0:
            raise ValueError(f"spasm duration must be >= 0 s, got {length!r}")
        if not t_begin <= onset < t_begin + current.duration_s:
            raise ValueError(f"spasm at {onset:g} s does not fall while the robot moves "
                             f"({t_begin:g}..{t_begin + current.duration_s:g} s)")
        current = current.remaining_after(onset - t_begin, f)
        release = onset + length
        t_begin = release + wait
        stops.append((onset, release, t_begin))
    return RunTiming(t_begin + current.duration_s, tuple(stops))
