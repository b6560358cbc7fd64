"""Seed 000's passive motion inside the servo tick: the primitive as data, the servo-side
controller that runs it, and the status it publishes (`000_8f88779017f90984.txt`,
sections 3.2 and 4).

`PassiveMotion` is a field: the game sends it like any other (it travels to the real-time
servo process packed in one shared-memory slot, `device.fields.pack_fields`). The servo
keeps one `PassiveController` per run (a new `run_id` or other parameters start a new
one; the same data re-sent, as a refresh, keeps it) and updates it on every tick's
reading before the tick's force is evaluated, so that in every driver — lockstep or the
real-time process, on the simulator, the emulated bus or real drives — the stop is
decided on the tick whose reading crosses the force limit, and that same tick already
holds the frozen set point.

The controller's law, tick by tick at servo time t with the reading's force magnitude f:
- before `t_start_s` ("pending") it holds the path's start (the game brings the arm there);
- "moving": the reference is the `device.paths` plan at t − t0 (t0 the plan's start).
  f > limit: the set point freezes there ("held", a stop with its force). The plan's end
  reached: "complete", holding the end point;
- "held": released once f has stayed ≤ limit for RELEASE_CONFIRM_S (the release is that
  run's first tick) → "waiting";
- "waiting": f > limit holds again (a hold during the wait: no new stop); `wait_s` after
  the release it resumes along the rest of the path at `slow_factor` × the previous speed
  (`PathPlan.remaining_after`) → "moving".

Its force: a spring-damper to the reference (the reference's velocity as the damper's
target), magnitude capped at `max_force_n`, stiff (scaled with the other stiff fields by
the passivity layer) and rendered in the joints' own loops where they can; the arm's
estimated viscous resistance carried at the reference's velocity (`DampingEstimate`,
b̂·v_ref, ≤ COMP_MAX_N and a quarter of the limit, zero where the reference rests); and
the reference's velocity and acceleration for the servo's computed-torque feedforward.

A device stop (the safety layer's brake: a protective stop, an e-stop) holds a moving run
like a spasm does, its stop recorded with the force DEVICE_STOP_FORCE; it never resumes
by itself — after the therapist's reset and resume (the field re-sent releases the brake)
the release, the wait and the slower resume follow as after a spasm.

`PassiveStatus` is what the game watches (`HandState.passive`): the run, its phase, the
reference, the completion time, the stops (servo-side times, exercise time: 0 at
`t_start_s`) and the holds during waits. It packs into STATUS_FLOATS floats for the
real-time state block. Units: m, s, N, N/m, N·s/m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from device import paths
from device.fields import (
    MAX_DAMPING_NS_PER_M,
    MAX_STIFFNESS_N_PER_M,
    Field,
    Vec,
    _in_range,
    _vec,
)

#: The force must stay under the limit this long [s] to count as released.
RELEASE_CONFIRM_S = 0.1
#: The arm's damping estimate: forgetting time [s], bounds [N·s/m], and the force it may
#: carry [N] (also at most a quarter of the force limit).
COMP_TAU_S = 1.0
COMP_MAX_DAMPING_NS_PER_M = 60.0
COMP_MAX_N = 10.0
#: The tracking spring's force never exceeds this fraction of the device's interaction-
#: force stop (the servo's passive run; the game's approach to the start too).
TRACK_MAX_FORCE_FRACTION = 0.8
#: The weight [m²/s] a prior estimate of the damping starts with (1 s at ~3 cm/s).
PRIOR_WEIGHT = 1e-3
PHASES = ("pending", "moving", "held", "waiting", "complete")
#: The stops a status carries (the latest ones; the count is whole).
MAX_STOPS = 8
STATUS_FLOATS = 11 + 4 * MAX_STOPS
TICK_S = 1e-3
#: The force recorded with a stop the device itself made (a protective stop or e-stop)
DEVICE_STOP_FORCE = -1.0


class DampingEstimate:
    """Least squares of the patient's force f [N] on the hand velocity v [m/s], f ≈ −b·v,
    with exponential forgetting over `tau_s`: b̂ = −Σf·v / Σv·v, in [0, b_max]; 0 until
    the hand has moved (Σv·v ≥ (1 cm/s)² s). `prior` starts it at that value with the
    weight PRIOR_WEIGHT."""

    def __init__(self, tau_s: float = COMP_TAU_S, b_max: float = COMP_MAX_DAMPING_NS_PER_M,
                 dt_s: float = TICK_S, prior: float = 0.0) -> None:
        self.keep = 1.0 - dt_s / tau_s
        self.dt_s, self.b_max = dt_s, b_max
        self.s_vv = PRIOR_WEIGHT if prior > 0.0 else 0.0
        self.s_fv = -prior * self.s_vv

    def observe(self, force_n: Any, velocity_m_s: Any) -> None:
        f0, f1, f2 = force_n
        v0, v1, v2 = velocity_m_s
        self.s_fv = self.keep * self.s_fv + self.dt_s * (f0 * v0 + f1 * v1 + f2 * v2)
        self.s_vv = self.keep * self.s_vv + self.dt_s * (v0 * v0 + v1 * v1 + v2 * v2)

    @property
    def damping_ns_per_m(self) -> float:
        if self.s_vv < 1e-4:
            return 0.0
        return min(max(-self.s_fv / self.s_vv, 0.0), self.b_max)


def compensation_force_n(damping_ns_per_m: float, v_ref: Any, force_limit_n: float
                         ) -> tuple[float, float, float]:
    """b̂·v_ref [N], its magnitude capped at COMP_MAX_N and a quarter of the force limit."""
    cap = min(COMP_MAX_N, 0.25 * force_limit_n)
    fx, fy, fz = (damping_ns_per_m * float(c) for c in v_ref)
    mag = math.sqrt(fx * fx + fy * fy + fz * fz)
    if mag <= cap:
        return (fx, fy, fz)
    s = cap / mag
    return (fx * s, fy * s, fz * s)


@dataclass(frozen=True)
class PassiveMotion(Field):
    """One passive exercise as data (module docstring): the path (`device.paths` names:
    line, circle, square; plane xy or yz; centre [m]; size [m]: stroke, diameter or edge;
    period [s]), when it starts (servo time [s]), the stop's rules (force limit [N], wait
    [s], slow factor) and the tracking spring (stiffness [N/m], damping [N·s/m], force cap
    [N]); `damping_prior_ns_per_m` the arm's damping estimated before the start (the
    approach), 0 for none; `run_id` tells runs apart (a positive number)."""

    run_id: float
    path: str
    plane: str
    centre: Vec
    size_m: float
    period_s: float
    t_start_s: float
    force_limit_n: float
    wait_s: float
    slow_factor: float
    stiffness_n_per_m: float
    damping_ns_per_m: float
    damping_prior_ns_per_m: float = 0.0
    code: ClassVar[int] = 10
    stiff: ClassVar[bool] = True
    controlled: ClassVar[bool] = True

    def __post_init__(self) -> None:
        if self.path not in paths.PATH_NAMES:
            raise ValueError(f"PassiveMotion.path must be one of {', '.join(paths.PATH_NAMES)}, "
                             f"got {self.path!r}")
        if self.plane not in paths.PLANE_NAMES:
            raise ValueError(f"PassiveMotion.plane must be one of "
                             f"{', '.join(paths.PLANE_NAMES)}, got {self.plane!r}")
        object.__setattr__(self, "centre", _vec("PassiveMotion.centre", self.centre))
        for name, lo, hi, open_ in (("run_id", 0.0, 2.0 ** 52, True),
                                    ("size_m", 0.0, 2.0, True),
                                    ("period_s", 0.0, 3600.0, True),
                                    ("t_start_s", -1e9, 1e9, False),
                                    ("force_limit_n", 0.0, 1e4, True),
                                    ("wait_s", 0.0, 600.0, False),
                                    ("slow_factor", 0.0, 1.0, True),
                                    ("stiffness_n_per_m", 0.0, MAX_STIFFNESS_N_PER_M, False),
                                    ("damping_ns_per_m", 0.0, MAX_DAMPING_NS_PER_M, False),
                                    ("damping_prior_ns_per_m", 0.0,
                                     COMP_MAX_DAMPING_NS_PER_M, False)):
            object.__setattr__(self, name, _in_range(
                f"PassiveMotion.{name}", getattr(self, name), lo, hi, "", lo_open=open_))

    def force(self, x: Vec, v: Vec, t: float) -> Vec:
        """No force of its own: the servo's `PassiveController` renders it."""
        return (0.0, 0.0, 0.0)

    def pack(self) -> list[float]:
        return [self.run_id, float(paths.PATH_NAMES.index(self.path)),
                float(paths.PLANE_NAMES.index(self.plane)), *self.centre, self.size_m,
                self.period_s, self.t_start_s, self.force_limit_n, self.wait_s,
                self.slow_factor, self.stiffness_n_per_m, self.damping_ns_per_m,
                self.damping_prior_ns_per_m]

    @classmethod
    def unpack(cls, p: list[float]) -> PassiveMotion:
        def name(kind: str, names: tuple[str, ...], x: float) -> str:
            if not (math.isfinite(x) and x == int(x) and 0 <= x < len(names)):
                raise ValueError(f"PassiveMotion: bad {kind} code {x!r} in a packed buffer")
            return names[int(x)]

        return cls(p[0], name("path", paths.PATH_NAMES, p[1]),
                   name("plane", paths.PLANE_NAMES, p[2]), tuple(p[3:6]), *p[6:15])


@dataclass(frozen=True)
class PassiveStatus:
    """What the servo's passive controller shows (exercise time: 0 at `t_start_s`)."""

    run_id: float
    phase: str
    completion_time_s: float | None
    #: (t_stop, t_release or None, t_resume or None, force [N]) of the latest stops
    stops: tuple[tuple[float, float | None, float | None, float], ...]
    n_stops: int
    n_holds: int
    t_last_hold_s: float | None
    reference: tuple[float, float, float]
    damping_ns_per_m: float

    def pack(self) -> list[float]:
        nan = math.nan

        def f(x: float | None) -> float:
            return nan if x is None else float(x)

        out = [1.0, self.run_id, float(PHASES.index(self.phase)), f(self.completion_time_s),
               float(self.n_stops), float(self.n_holds), f(self.t_last_hold_s),
               *self.reference, self.damping_ns_per_m]
        for i in range(MAX_STOPS):
            out.extend((f(x) for x in self.stops[i]) if i < len(self.stops)
                       else (nan, nan, nan, nan))
        return out

    @staticmethod
    def unpack(buf: Any) -> PassiveStatus | None:
        """From `pack`'s floats; None when the block holds no run (its first float 0)."""
        b = [float(x) for x in buf]
        if b[0] != 1.0:
            return None

        def o(x: float) -> float | None:
            return None if math.isnan(x) else x

        n_stops = int(b[4])
        stops = []
        for i in range(min(n_stops, MAX_STOPS)):
            t_stop, t_rel, t_res, force = b[11 + 4 * i:15 + 4 * i]
            stops.append((t_stop, o(t_rel), o(t_res), force))
        return PassiveStatus(b[1], PHASES[int(b[2])], o(b[3]), tuple(stops), n_stops,
                             int(b[5]), o(b[6]), (b[7], b[8], b[9]), b[10])


class PassiveController:
    """The servo-side state of one `PassiveMotion` run (module docstring). `update` on
    each tick's reading, then `force`/`feedforward`/`local_gains` for that tick; `status`
    for the game. `max_force_n` caps the tracking spring [N] (the servo passes 0.8 × its
    interaction-force stop)."""

    def __init__(self, motion: PassiveMotion, max_force_n: float) -> None:
        self.motion = m = motion
        self.max_force_n = float(max_force_n)
        self.plan = paths.plan_path(m.path, m.plane, m.centre, m.size_m, m.period_s)
        self.phase = "pending"
        self.plan_t0 = m.t_start_s
        self.limit = m.force_limit_n
        self.start, _, _ = self.plan.sample(0.0)
        self.frozen = self.start
        self.ref = (self.start, np.zeros(3), np.zeros(3))
        self._under_since: float | None = None
        self._t_release = 0.0
        self._stop_tau = 0.0
        self.completion_time_s: float | None = None
        self.stops: list[list[float | None]] = []
        self.n_holds = 0
        self.t_last_hold_s: float | None = None
        self.damping = DampingEstimate(prior=m.damping_prior_ns_per_m)

    @property
    def stiffness_n_per_m(self) -> float:
        return self.motion.stiffness_n_per_m

    def update(self, t: float, force: tuple[float, float, float], f_mag: float,
               velocity: tuple[float, float, float]) -> None:
        """Advance the run on the reading at servo time t [s] (force [N] and its
        magnitude, hand velocity [m/s]); sets this tick's reference."""
        m, limit = self.motion, self.limit
        t_ex = t - m.t_start_s
        phase = self.phase
        if phase == "pending" and t >= m.t_start_s - 1e-9:
            phase = self.phase = "moving"
            self.plan_t0 = m.t_start_s
        if phase == "moving":
            tau = t - self.plan_t0
            if f_mag > limit:
                self.frozen = self.plan.sample(tau)[0]
                self._stop_tau = tau
                self.stops.append([t_ex, None, None, f_mag])
                self.phase, self._under_since = "held", None
            elif tau >= self.plan.duration_s - 1e-9:
                self.completion_time_s = t_ex
                self.frozen = self.plan.sample(self.plan.duration_s)[0]
                self.phase = "complete"
            else:
                if f_mag < 0.5 * limit:  # a spasm is not the arm's damping
                    self.damping.observe(force, velocity)
                self.ref = self.plan.sample(tau)
                return
        elif phase == "held":
            if f_mag > limit:
                self._under_since = None
            elif self._under_since is None:
                self._under_since = t
            elif t - self._under_since >= RELEASE_CONFIRM_S - 1e-9:
                self._t_release = self._under_since
                self.stops[-1][1] = self._t_release - m.t_start_s
                self.phase = "waiting"
        elif phase == "waiting":
            if f_mag > limit:
                self.phase, self._under_since = "held", None
                self.n_holds += 1
                self.t_last_hold_s = t_ex
            elif t - self._t_release >= m.wait_s - 1e-9:
                self.stops[-1][2] = t_ex
                self.plan = self.plan.remaining_after(self._stop_tau, m.slow_factor)
                self.plan_t0 = t
                self.phase = "moving"
                self.ref = self.plan.sample(0.0)
                return
        z = np.zeros(3)
        self.ref = (self.frozen if self.phase != "pending" else self.start, z, z)

    def on_device_stop(self, t: float) -> None:
        """The device stopped (braked) at servo time t [s]: a moving run holds where its
        reference was, as for a spasm (a stop with force DEVICE_STOP_FORCE), a waiting one
        holds again; after the therapist's reset and resume the usual release, wait and
        slower resume follow. Never resumes by itself: the brake holds until then."""
        if self.phase == "moving":
            self._stop_tau = t - self.plan_t0
            self.frozen = self.plan.sample(self._stop_tau)[0]
            self.stops.append([t - self.motion.t_start_s, None, None, DEVICE_STOP_FORCE])
            self.phase, self._under_since = "held", None
        elif self.phase == "waiting":
            self.phase, self._under_since = "held", None
            self.n_holds += 1
            self.t_last_hold_s = t - self.motion.t_start_s
        elif self.phase == "held":
            self._under_since = None  # a release needs readings of a moving device
        z = np.zeros(3)
        if self.phase != "pending":
            self.ref = (self.frozen, z, z)

    def force(self, x: Any, v: Any, scale: float = 1.0) -> tuple[float, float, float]:
        """This tick's Cartesian force [N] at handle position x [m], velocity v [m/s]: the
        spring-damper to the reference (capped, × the passivity layer's `scale`) plus the
        arm's compensation (not scaled)."""
        p, vr, _ = self.ref
        k, b = self.motion.stiffness_n_per_m, self.motion.damping_ns_per_m
        fx = k * (p[0] - x[0]) + b * (vr[0] - v[0])
        fy = k * (p[1] - x[1]) + b * (vr[1] - v[1])
        fz = k * (p[2] - x[2]) + b * (vr[2] - v[2])
        mag = math.sqrt(fx * fx + fy * fy + fz * fz)
        if mag > self.max_force_n:
            s = self.max_force_n / mag
            fx, fy, fz = fx * s, fy * s, fz * s
        if scale != 1.0:
            fx, fy, fz = fx * scale, fy * scale, fz * scale
        if self.phase == "moving":
            cx, cy, cz = compensation_force_n(self.damping.damping_ns_per_m, vr, self.limit)
            fx, fy, fz = fx + cx, fy + cy, fz + cz
        return (fx, fy, fz)

    def capped(self, x: Any, v: Any) -> bool:
        """Whether the spring's cap holds its force at (x, v) (no local gains then)."""
        p, vr, _ = self.ref
        k, b = self.motion.stiffness_n_per_m, self.motion.damping_ns_per_m
        e = [k * (p[i] - x[i]) + b * (vr[i] - v[i]) for i in range(3)]
        return math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2) >= self.max_force_n * (1 - 1e-9)

    def feedforward(self) -> tuple[Any, Any]:
        """This tick's reference (velocity [m/s], acceleration [m/s²])."""
        _, v, a = self.ref
        return v, a

    def status(self) -> PassiveStatus:
        stops = tuple((float(s[0]), s[1], s[2], float(s[3]))  # type: ignore[arg-type]
                      for s in self.stops[-MAX_STOPS:])
        p = self.ref[0]
        return PassiveStatus(self.motion.run_id, self.phase, self.completion_time_s, stops,
                             len(self.stops), self.n_holds, self.t_last_hold_s,
                             (float(p[0]), float(p[1]), float(p[2])),
                             float(self.damping.damping_ns_per_m))
