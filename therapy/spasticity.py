"""Spasticity measured by the robot: constant-velocity stretches of the relaxed arm, the
resistance at the handle's force sensor, and the stretch reflex's velocity threshold and
gain fitted to the force–speed relation.

Owns `AssessParams` (the protocol) and its validation, `stretch_plan` (the timed
stretches), `AssessmentRun` (one assessment on a lockstep device driver, stepped by its
caller like `therapy.passive.PassiveRun`), `fit_reflex` (the pure fit, with bootstrap
confidence intervals) and `run_headless_assessment` (the `python main.py assess
spasticity` contract: JSON, optional records).

What a clinician does by hand with the Modified Ashworth and Tardieu scales, measured: the
robot moves the relaxed arm along a straight line, away from the body (the elbow
extends, stretching its flexors), at a constant hand speed, at several speeds, each
repeated; the force the arm opposes to the motion is read at the handle. Lance (1980)
defines spasticity as a velocity-dependent increase of the tonic stretch reflexes; the
model fitted is his, as `therapy.impairments.spasticity_force_n` writes it, on top of the
arm's passive (non-reflex) resistance:

    F(v) = c + b_p·v + G·max(0, v − v_th)

c [N] the elastic part of the tissue (the same at every speed along the same line),
b_p [N·s/m] the passive viscosity, G [N·s/m] the reflex gain and v_th [m/s] the reflex's
velocity threshold. The passive part is measured by the slowest speeds, which the
protocol keeps below any threshold it can resolve: v_th is searched from the second
slowest speed up (a threshold below it would read as passive viscosity), and the two
slowest are at most 0.06 m/s, under the lowest threshold of the presets (0.1 m/s). For a
given v_th the model is linear in (c, b_p, G) (least squares, with G ≥ 0: a reflex
resists the stretch, it never helps it); v_th minimises the residual
(a grid over the speeds' range, then a bounded scalar search). The 95 % confidence
intervals come from a stratified bootstrap (stretches resampled with replacement within
each speed, `n_boot` times, with the session's seeded generator): they show the
stretch-to-stretch repeatability, not the model's bias. Whether there is a reflex at all
is a test (`fit_reflex`): does the hinge explain the forces better than the passive line
alone, beyond what fitting a hinge to noise does (p < 0.05, a residual bootstrap that
repeats the threshold search)? Without one ("no measurable reflex") no threshold is
reported, the gain is 0 with its one-sided 97.5 % bound, and the passive part is the
line's.

The assessment sees only what the robot sees: the `HandState` (positions, velocities, the
handle's force sensor), never the virtual patient's parameters — the same code measures a
person.

Each stretch's measurement is the cruise at constant speed, less `trim` of it at each
end: the mean resisting force along the stretch (−f·d̂) and the mean measured hand speed
along it; inertia does not enter (no acceleration in the window). A stretch whose force
crosses the force limit stops at once, as in passive mode (seed 000,
`000_8f88779017f90984.txt` section 3.2: hold, the force back under the limit for 0.1 s, a
wait, then on): the robot holds, waits `wait_s` after the release and returns the arm
slowly to the start; the stretch counts as a measurement, with `stopped` and the force at
the stop, and enters the fit with the part of its window it completed (at least 0.05 s),
else only the record. Units: m, s, m/s, N, N·s/m.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from scipy.optimize import minimize_scalar

from device.paths import Move
from device.safety import SafetyConfig
from therapy.passive import (
    REFRESH_S,
    REFRESH_TICKS,
    RELEASE_CONFIRM_S,
    TICK_S,
    _min_jerk_accel,
    _tracking_field,
    reference_feedforward,
)

#: The default speeds [m/s]: two slow ones for the passive resistance, then the range a
#: clinician's fast Tardieu stretch covers at the hand (~15–150 °/s at the elbow
#: through a 0.3 m forearm is 0.08–0.8 m/s).
DEFAULT_SPEEDS_M_S = (0.03, 0.06, 0.15, 0.25, 0.35, 0.45, 0.55, 0.65)
#: The two slowest speeds must be at most this [m/s] (below the presets' lowest threshold).
MAX_SLOW_SPEED_M_S = 0.06
DIRECTIONS = {"extension": (0.0, -1.0, 0.0), "flexion": (0.0, 1.0, 0.0)}
#: Shortest stretch [m] and the margin to the workspace box [m].
MIN_LENGTH_M = 0.08
BOX_MARGIN_M = 0.02
#: The least window [s] a stretch must have measured to enter the fit.
MIN_WINDOW_S = 0.05
#: Bootstrap resamples for the confidence intervals and the reflex test, the test's
#: level, and the threshold grid's points.
N_BOOT = 1000
REFLEX_ALPHA = 0.05
GRID_POINTS = 241
SAMPLE_TICKS = 10
#: the spawn key of the fit's random stream (bootstrap and test) under the session's seed
FIT_STREAM = 1


@dataclass(frozen=True)
class AssessParams:
    """The stretch protocol (SI units). `length_m` None: the workspace's extent along the
    direction less 2 cm at each end, at most 0.25 m."""

    speeds_m_s: tuple[float, ...] = DEFAULT_SPEEDS_M_S
    repetitions: int = 3
    direction: str = "extension"
    length_m: float | None = None
    blend_m: float = 0.04
    trim: float = 0.1
    return_s: float = 3.0
    rest_s: float = 1.0
    force_limit_n: float = 60.0
    wait_s: float = 4.0

    def validate(self, safety: SafetyConfig) -> None:
        """Raise `ValueError` naming the bad value and what would be valid."""
        sp = tuple(self.speeds_m_s)
        if len(sp) < 4:
            raise ValueError(f"--speeds needs at least 4 speeds (two slow ones for the passive "
                             f"resistance, two above the threshold), got {len(sp)}")
        if any(not (math.isfinite(v) and v > 0) for v in sp) or list(sp) != sorted(set(sp)):
            raise ValueError(f"--speeds must be distinct positive numbers in increasing order "
                             f"[m/s], got {list(sp)}")
        if sp[1] > MAX_SLOW_SPEED_M_S:
            raise ValueError(f"--speeds: the two slowest must be at most {MAX_SLOW_SPEED_M_S:g} "
                             f"m/s (they measure the passive resistance), got {sp[:2]}")
        if sp[-1] > 0.8 * safety.speed_limit_m_s:
            raise ValueError(f"--speeds: {sp[-1]:g} m/s exceeds 80 % of the device's speed limit "
                             f"({safety.speed_limit_m_s:g} m/s)")
        if not (isinstance(self.repetitions, int) and 1 <= self.repetitions <= 20):
            raise ValueError(f"--repetitions must be an integer in [1, 20], got "
                             f"{self.repetitions!r}")
        if self.direction not in DIRECTIONS:
            raise ValueError(f"unknown --direction {self.direction!r}; valid: "
                             f"{', '.join(DIRECTIONS)}")
        for name, value, lo, hi in (("blend", self.blend_m, 0.005, 0.2),
                                    ("trim", self.trim, 0.0, 0.4),
                                    ("return", self.return_s, 0.5, 30.0),
                                    ("rest", self.rest_s, 0.0, 30.0),
                                    ("wait", self.wait_s, 0.0, 60.0)):
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"--{name} must be in [{lo:g}, {hi:g}], got {value!r}")
        f = self.force_limit_n
        if not (math.isfinite(f) and 0.0 < f < safety.force_limit_n):
            raise ValueError(f"--force-limit must be > 0 N and below the device's "
                             f"interaction-force protective stop ({safety.force_limit_n:g} N), "
                             f"got {f:g} N")


# ------------------------------------------------------------------------------ plan
@dataclass(frozen=True)
class Stretch:
    """One stretch: from `start` [m] along the unit `direction` for `length_m` at the
    cruise speed `speed_m_s`, entered and left by smoothstep blends of `blend_s` [s]
    (each covering the protocol's blend distance); `duration_s` in all."""

    index: int
    repetition: int
    speed_m_s: float
    start: np.ndarray
    direction: np.ndarray
    length_m: float
    blend_s: float
    duration_s: float

    def sample(self, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reference (position [m], velocity [m/s], acceleration [m/s²]) at tau [s] into
        the stretch (clamped): the cruise law of `device.paths.Move`."""
        s, sd, sdd = Move(0, 0.0, self.length_m, 0.0, self.duration_s,
                          self.blend_s).progress(tau)
        d = self.direction
        return self.start + s * d, sd * d, sdd * d

    def window(self, trim: float) -> tuple[float, float]:
        """The measured part [s into the stretch]: the cruise less `trim` of it each end."""
        cruise = self.duration_s - 2.0 * self.blend_s
        return self.blend_s + trim * cruise, self.duration_s - self.blend_s - trim * cruise


def stretch_line(params: AssessParams, robot: Any) -> tuple[np.ndarray, np.ndarray, float]:
    """(start [m], unit direction, length [m]) of the protocol's stretches on `robot`: a
    line through the workspace centre along the direction, inside the box by 2 cm;
    refused (`ValueError`) when too short or not reachable within the joint limits."""
    lo, hi = robot.workspace_box()
    d = np.array(DIRECTIONS[params.direction])
    axis = int(np.argmax(np.abs(d)))
    extent = float(hi[axis] - lo[axis]) - 2.0 * BOX_MARGIN_M
    length = min(0.25, extent) if params.length_m is None else float(params.length_m)
    if not (math.isfinite(length) and MIN_LENGTH_M <= length <= extent + 1e-9):
        raise ValueError(f"--length must be in [{MIN_LENGTH_M:g}, {extent:.3f}] m on "
                         f"{robot.name} (its workspace along the stretch less "
                         f"{BOX_MARGIN_M:g} m each end), got {length!r}")
    centre = 0.5 * (lo + hi)
    start = centre - 0.5 * length * d
    for u in np.linspace(0.0, 1.0, 26):
        p = start + u * length * d
        q = robot.ik(p)
        if not (np.allclose(robot.fk(q), p, atol=1e-4) and robot.within_limits(q)):
            raise ValueError(f"the stretch line is not reachable on {robot.name} at "
                             f"{np.round(p, 3).tolist()} m (inverse kinematics or joint "
                             f"limits); choose a shorter --length")
    if 2.0 * params.blend_m >= length:
        raise ValueError(f"--blend {params.blend_m:g} m leaves no cruise on a {length:.3f} m "
                         f"stretch; it must be below half the length")
    return start, d, length


def stretch_plan(params: AssessParams, robot: Any, safety: SafetyConfig | None = None
                 ) -> list[Stretch]:
    """The checked, ordered stretches: `repetitions` rounds over the speeds, slowest first
    in each round (the passive baseline before any fast stretch of that round)."""
    safety = safety or SafetyConfig()
    params.validate(safety)
    start, d, length = stretch_line(params, robot)
    out = []
    for r in range(params.repetitions):
        for v in params.speeds_m_s:
            tb = 2.0 * params.blend_m / v
            dur = (length - 2.0 * params.blend_m) / v + 2.0 * tb
            out.append(Stretch(len(out), r, float(v), start, d, length, tb, dur))
    return out


# ------------------------------------------------------------------------------- fit
@dataclass
class ReflexFit:
    """The fitted model F = c + b_p·v + G·max(0, v − v_th) and its 95 % intervals."""

    threshold_m_s: float | None
    threshold_ci: tuple[float, float] | None
    gain_ns_per_m: float
    gain_ci: tuple[float, float]
    passive_n: float
    passive_damping_ns_per_m: float
    passive_damping_ci: tuple[float, float]
    residual_sd_n: float
    n_stretches: int
    reflex: bool
    #: the test's p-value: the hinge's gain over the passive line alone, under the line
    p_value: float = 1.0

    def to_dict(self) -> dict[str, Any]:
        def r(x: float | None, n: int = 4) -> float | None:
            return None if x is None else round(float(x), n)

        def ci(c: tuple[float, float] | None) -> list[float] | None:
            return None if c is None else [round(float(c[0]), 4), round(float(c[1]), 4)]

        return {"threshold_m_s": r(self.threshold_m_s), "threshold_ci": ci(self.threshold_ci),
                "gain_ns_per_m": r(self.gain_ns_per_m), "gain_ci": ci(self.gain_ci),
                "passive_n": r(self.passive_n), "passive_damping_ns_per_m":
                    r(self.passive_damping_ns_per_m),
                "passive_damping_ci": ci(self.passive_damping_ci),
                "residual_sd_n": r(self.residual_sd_n), "n_stretches": self.n_stretches,
                "reflex": self.reflex, "p_value": r(self.p_value)}

    def predict(self, v: np.ndarray) -> np.ndarray:
        """The fitted force [N] at speeds v [m/s] (the passive part alone without a reflex)."""
        v = np.asarray(v, dtype=float)
        out = self.passive_n + self.passive_damping_ns_per_m * v
        if self.threshold_m_s is not None:
            out = out + self.gain_ns_per_m * np.maximum(0.0, v - self.threshold_m_s)
        return out


def _solve(v: np.ndarray, f: np.ndarray, w: np.ndarray, vth: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least squares of F = c + b·v + G·max(0, v − v_th) for every v_th of the
    array at once: (coefficients (m, 3), weighted residual sums of squares (m,))."""
    h = np.maximum(0.0, v[None, :] - vth[:, None])  # (m, n)
    ones = np.ones_like(h)
    X = np.stack([ones, np.broadcast_to(v, h.shape), h], axis=2)  # (m, n, 3)
    Xw = X * w[None, :, None]
    A = np.einsum("mni,mnj->mij", Xw, X) + 1e-12 * np.eye(3)
    b = np.einsum("mni,n->mi", Xw, f)
    coef = np.linalg.solve(A, b[..., None])[..., 0]
    neg = coef[:, 2] < 0.0
    if np.any(neg):  # a reflex does not help the stretch: G = 0, the passive part alone
        A2 = A[0, :2, :2]
        c2 = np.linalg.solve(A2, b[0, :2])
        coef[neg] = (c2[0], c2[1], 0.0)
    res = f[None, :] - np.einsum("mni,mi->mn", X, coef)
    return coef, np.einsum("mn,n->m", res * res, w)


def _best(v: np.ndarray, f: np.ndarray, w: np.ndarray, lo: float, hi: float,
          refine: bool) -> tuple[float, np.ndarray, float]:
    grid = np.linspace(lo, hi, GRID_POINTS)
    coef, sse = _solve(v, f, w, grid)
    i = int(np.argmin(sse))
    if not refine:
        return float(grid[i]), coef[i], float(sse[i])
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    r = minimize_scalar(lambda x: float(_solve(v, f, w, np.array([x]))[1][0]),
                        bounds=(a, b), method="bounded", options={"xatol": 1e-6})
    x = float(r.x) if r.fun <= sse[i] else float(grid[i])
    c, s = _solve(v, f, w, np.array([x]))
    return x, c[0], float(s[0])


def fit_reflex(speeds_m_s: np.ndarray, forces_n: np.ndarray, rng: np.random.Generator,
               n_boot: int = N_BOOT) -> ReflexFit:
    """Fit F = c + b_p·v + G·max(0, v − v_th) (G ≥ 0) to stretches (mean speed [m/s],
    mean resisting force [N] each), v_th between the second slowest and the second
    fastest distinct speed.

    Whether there is a reflex is a test of the hinge against the passive line alone
    (F = c + b_p·v): the drop of the residual sum of squares, against its distribution
    under the passive line (a residual bootstrap of `n_boot` data sets, the threshold
    searched in each as in the data, so the search's own gain is priced in); a reflex
    when p < REFLEX_ALPHA. The 95 % intervals are percentiles of `n_boot` stratified
    bootstrap refits (stretches resampled within each commanded-speed group: the speeds
    rounded to 1 cm/s). Without a reflex the gain is 0, its interval [0, the 97.5 %
    bound], the passive part the line's. Refused (`ValueError`) with fewer than 4
    distinct speeds."""
    v = np.asarray(speeds_m_s, dtype=float)
    f = np.asarray(forces_n, dtype=float)
    if v.shape != f.shape or v.ndim != 1 or not (np.all(np.isfinite(v))
                                                  and np.all(np.isfinite(f))):
        raise ValueError("fit_reflex needs two finite 1-D arrays of the same length")
    groups = np.round(v, 2)
    levels = np.unique(groups)
    if len(levels) < 4:
        raise ValueError(f"fit_reflex needs stretches at 4 or more speeds, got "
                         f"{len(levels)}: {levels.tolist()}")
    lo = float(v[groups == levels[1]].mean())
    hi = float(v[groups == levels[-2]].mean())
    ones = np.ones_like(v)
    vth, coef, sse = _best(v, f, ones, lo, hi, refine=True)
    c0, b0 = _passive_only(v, f, ones)
    res0 = f - c0 - b0 * v
    drop = float(res0 @ res0) - sse
    # the test: how often the passive line plus resampled residuals drops as much
    null = np.empty(n_boot)
    for k in range(n_boot):
        fk = c0 + b0 * v + rng.choice(res0, size=len(v), replace=True)
        ck, bk = _passive_only(v, fk, ones)
        rk = fk - ck - bk * v
        null[k] = float(rk @ rk) - _best(v, fk, ones, lo, hi, refine=False)[2]
    p_value = (1.0 + float(np.sum(null >= drop - 1e-12))) / (n_boot + 1.0)
    members = [np.flatnonzero(groups == g) for g in levels]
    boot = np.empty((n_boot, 6))
    for k in range(n_boot):
        w = np.zeros_like(v)
        for idx in members:
            np.add.at(w, rng.choice(idx, size=len(idx), replace=True), 1.0)
        x, c, _ = _best(v, f, w, lo, hi, refine=False)
        boot[k] = (x, *c, *_passive_only(v, f, w))
    q = np.percentile(boot, [2.5, 97.5], axis=0)
    if p_value >= REFLEX_ALPHA:  # no measurable reflex: the passive line
        return ReflexFit(None, None, 0.0, (0.0, float(q[1, 3])), c0, b0,
                         (float(q[0, 5]), float(q[1, 5])),
                         math.sqrt(float(res0 @ res0) / max(1, len(v) - 2)), len(v), False,
                         p_value)
    return ReflexFit(
        threshold_m_s=vth, threshold_ci=(float(q[0, 0]), float(q[1, 0])),
        gain_ns_per_m=float(coef[2]), gain_ci=(float(q[0, 3]), float(q[1, 3])),
        passive_n=float(coef[0]), passive_damping_ns_per_m=float(coef[1]),
        passive_damping_ci=(float(q[0, 2]), float(q[1, 2])),
        residual_sd_n=math.sqrt(sse / max(1, len(v) - 4)), n_stretches=len(v), reflex=True,
        p_value=p_value)


def _passive_only(v: np.ndarray, f: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """Weighted least squares of F = c + b·v (no reflex): (c [N], b [N·s/m])."""
    X = np.stack([np.ones_like(v), v], axis=1)
    Xw = X * w[:, None]
    c, b = np.linalg.solve(Xw.T @ X, Xw.T @ f)
    return float(c), float(b)


# ------------------------------------------------------------------------------- run
#: The approach to the first stretch's start [s], and the settling after it [s].
APPROACH_S = 2.0
SETTLE_S = 0.5


@dataclass
class AssessmentResult:
    """What one assessment measured: per stretch (index, repetition, commanded and
    measured speed [m/s], mean resisting force [N], peak force [N], the window measured
    [s], stopped), the fit (None when the device stopped first or too few stretches
    entered it), events (exercise time [s]), the device's status, and sampled signals."""

    stretches: list[dict[str, Any]]
    fit: ReflexFit | None
    events: list[dict[str, Any]]
    sim_time_s: float
    wall_time_s: float
    device_status: str
    completed: bool
    signals: dict[str, np.ndarray] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"completed": self.completed, "stretches": self.stretches,
                "fit": None if self.fit is None else self.fit.to_dict(),
                "events": self.events, "sim_time_s": round(self.sim_time_s, 4),
                "wall_time_s": round(self.wall_time_s, 3), "device_status": self.device_status}


class AssessmentRun:
    """One spasticity assessment on a lockstep `driver` (open, its robot at rest), stepped
    by the caller (`step(ticks)`) or to its end (`run()`); an optional virtual patient acts
    at every reference refresh, as in passive mode. Refused at construction, before any
    motion, when the protocol is invalid or the line is not reachable.

    For display: `state` ("moving", "holding", "waiting", "finished", "stopped"),
    `current` (the stretch being measured or returned from, or None), `reference` [m],
    `hand`, `force_n`, `done`; `result()` at any time."""

    def __init__(self, params: AssessParams, driver: Any, patient: Any = None,
                 safety: SafetyConfig | None = None, seed: int = 0,
                 sample_ticks: int = SAMPLE_TICKS) -> None:
        t_wall = time.perf_counter()
        self.params = params
        self.driver = driver
        self.patient = patient
        self.safety = safety = safety or SafetyConfig()
        self.robot = driver.robot
        self.plan = stretch_plan(params, self.robot, safety)
        # the fit's own stream of the session's seed (the virtual patient draws from
        # default_rng(seed) itself): SeedSequence([seed, FIT_STREAM]), independent of it
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, FIT_STREAM]))
        self.limit = params.force_limit_n
        self.sample_ticks = sample_ticks
        self.events: list[dict[str, Any]] = []
        self.hand = hand = driver.read()
        self.t0 = hand.t
        self.reference = np.array(hand.position, dtype=float)
        self._k = 0
        self.end_reason: str | None = None
        self.current: Stretch | None = None
        self._records: list[dict[str, Any]] = []
        self._acc = np.zeros(3)  # window sums: resisting force, speed, samples
        self._next = 0  # the next stretch's index in the plan
        self._phase = "approach"
        self._seg: tuple[str, float, Any] = ("minjerk", self.t0,
                                             (self.reference.copy(), self.plan[0].start,
                                              APPROACH_S))
        self._seg_end = self.t0 + APPROACH_S + SETTLE_S
        self._frozen: np.ndarray | None = None
        self._under_since: float | None = None
        self._t_release = 0.0
        self._samples: dict[str, list] = {k: [] for k in ("t", "p", "p_ref", "force",
                                                          "speed")}
        self._wall_s = time.perf_counter() - t_wall

    # ------------------------------------------------------------------ display state
    @property
    def done(self) -> bool:
        return self._phase == "ended"

    @property
    def state(self) -> str:
        if self._phase == "ended":
            return "finished" if self.end_reason == "complete" else "stopped"
        return {"held": "holding", "waiting": "waiting"}.get(self._phase, "moving")

    @property
    def force_n(self) -> float:
        return float(np.linalg.norm(self.hand.force))

    @property
    def activity(self) -> str:
        """What the robot is doing: "approach" (to the first start), "stretch", "rest"
        (at either end), "return" (to the start), "held", "waiting" or "ended"."""
        return {"rest_end": "rest"}.get(self._phase, self._phase)

    @property
    def progress(self) -> tuple[int, int]:
        """(stretches measured, stretches in the protocol)."""
        return len(self._records), len(self.plan)

    # ------------------------------------------------------------------------ stepping
    def _event(self, kind: str, detail: str = "", t: float | None = None) -> None:
        """An event at servo time t [s] (default: the last tick's), in assessment time."""
        t = self.hand.t if t is None else t
        self.events.append({"t": round(t - self.t0, 4), "type": kind, "detail": detail})

    def step(self, ticks: int) -> None:
        """Advance the device by `ticks` servo ticks (fewer if the run ends first)."""
        if ticks < 0:
            raise ValueError(f"step(ticks) needs ticks >= 0, got {ticks}")
        t_wall = time.perf_counter()
        n = 0
        while n < ticks and not self.done:
            self._tick()
            n += 1
        self._wall_s += time.perf_counter() - t_wall

    def run(self) -> AssessmentResult:
        """Step until the protocol ends; its result."""
        t_wall = time.perf_counter()
        while not self.done:
            self._tick()
        self._wall_s += time.perf_counter() - t_wall
        return self.result()

    def end(self, detail: str = "ended before the protocol was completed") -> None:
        """End the run now (the therapist's End); a no-op once ended."""
        if not self.done:
            self._event("ended", detail)
            self._phase, self.end_reason = "ended", "ended"

    def _reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        kind, t0, data = self._seg
        tau = t - t0
        if kind == "hold":
            return data, np.zeros(3), np.zeros(3)
        if kind == "stretch":
            return data.sample(tau)
        p0, p1, dur = data
        u = min(max(tau / dur, 0.0), 1.0)
        d = p1 - p0
        v = d * (30.0 * u * u * (1.0 - u) ** 2 / dur) if u < 1.0 else np.zeros(3)
        return (p0 + d * (u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)), v,
                _min_jerk_accel(d, dur, tau))

    def _begin(self, phase: str, kind: str, t: float, data: Any, until: float) -> None:
        self._phase, self._seg, self._seg_end = phase, (kind, t, data), until

    def _advance_phase(self, t: float) -> None:
        """The schedule's next segment once the current one has ended."""
        p = self.params
        if self._phase in ("approach", "rest") or (self._phase == "return" and p.rest_s == 0):
            if self._next >= len(self.plan):
                self._event("complete", f"{len(self._records)} stretches measured")
                self._phase, self.end_reason = "ended", "complete"
                return
            st = self.current = self.plan[self._next]
            self._next += 1
            self._acc[:] = 0.0
            self._stretch_peak = 0.0
            self._stopped_force: float | None = None
            self._begin("stretch", "stretch", t, st, t + st.duration_s)
        elif self._phase == "stretch":
            self._record(stopped=False)
            self._begin("rest_end", "hold", t, self.current.start + self.current.length_m
                        * self.current.direction, t + p.rest_s)
        elif self._phase == "rest_end":
            self._return(t)
        elif self._phase == "return":
            self._begin("rest", "hold", t, self.current.start, t + p.rest_s)

    def _return(self, t: float) -> None:
        p0 = self.reference.copy()
        self._begin("return", "minjerk", t, (p0, self.current.start, self.params.return_s),
                    t + self.params.return_s)

    def _record(self, stopped: bool) -> None:
        st, acc = self.current, self._acc
        n = int(acc[2])
        self._records.append({
            "index": st.index, "repetition": st.repetition, "speed_cmd_m_s": st.speed_m_s,
            "speed_m_s": round(float(acc[1]) / n, 5) if n else None,
            "force_n": round(float(acc[0]) / n, 4) if n else None,
            "peak_force_n": round(self._stretch_peak, 3), "window_s": round(n * TICK_S, 3),
            "stopped": stopped, "stop_force_n": self._stopped_force})

    def _tick(self) -> None:
        driver, hand = self.driver, self.hand
        t = hand.t
        if self._phase in ("approach", "stretch", "rest_end", "return", "rest") \
                and t >= self._seg_end - 1e-9:
            self._advance_phase(t)
            if self.done:
                return
        p_ref, v_ref, a_ref = self._reference(t)
        self.reference = p_ref
        if self._k % REFRESH_TICKS == 0:
            a_next = self._reference(t + REFRESH_S)[2]
            ff = reference_feedforward(v_ref, a_ref, a_next, t)
            driver.set_field(_tracking_field(self.robot, self.safety, p_ref, v_ref, t, ff))
            driver.keepalive()
            if self.patient is not None:
                driver.set_human(self.patient.act(replace(hand, t=t - self.t0), None))
        if self._k % self.sample_ticks == 0:
            s = self._samples
            s["t"].append(t - self.t0)
            s["p"].append(np.array(hand.position))
            s["p_ref"].append(np.array(p_ref))
            s["force"].append(np.array(hand.force))
            s["speed"].append(float(np.linalg.norm(hand.velocity)))
        self.hand = hand = driver.step(1)
        self._k += 1
        if hand.status != "ok":
            self._event("device_stop", f"device {hand.status}: {hand.reason}; the "
                                       "assessment does not resume by itself")
            self._phase, self.end_reason = "ended", "device_stop"
            return
        f = float(np.linalg.norm(hand.force))
        if self._phase == "stretch":
            st = self.current
            d = st.direction
            tau = hand.t - self._seg[1]
            self._stretch_peak = max(self._stretch_peak, f)
            w0, w1 = st.window(self.params.trim)
            if w0 <= tau <= w1:
                self._acc += (-float(hand.force @ d), float(hand.velocity @ d), 1.0)
            if f > self.limit:
                self._frozen = p_ref.copy()
                self._stopped_force = round(f, 2)
                self._event("stop", f"stretch {st.index + 1} at {st.speed_m_s:g} m/s: force "
                                    f"{f:.1f} N > {self.limit:g} N: holding")
                self._record(stopped=True)
                self._begin("held", "hold", hand.t, self._frozen, math.inf)
                self._under_since = None
        elif self._phase == "held":
            tr = hand.t
            if f > self.limit:
                self._under_since = None
            elif self._under_since is None:
                self._under_since = tr
            elif tr - self._under_since >= RELEASE_CONFIRM_S - 1e-9:
                self._t_release = self._under_since  # the release is that run's first tick
                self._event("release", f"force back under {self.limit:g} N", self._t_release)
                self._phase = "waiting"
        elif self._phase == "waiting":
            if f > self.limit:
                self._phase, self._under_since = "held", None
                self._event("stop", f"force {f:.1f} N > {self.limit:g} N during the wait")
            elif hand.t - self._t_release >= self.params.wait_s - 1e-9:
                self._event("resume", "returning to the start")
                self._return(hand.t)

    # -------------------------------------------------------------------------- result
    def result(self) -> AssessmentResult:
        recs = [dict(r) for r in self._records]
        fit = None
        use = [r for r in recs if r["window_s"] >= MIN_WINDOW_S and r["force_n"] is not None]
        if self.end_reason == "complete" and len({round(r["speed_cmd_m_s"], 2)
                                                  for r in use}) >= 4:
            fit = fit_reflex(np.array([r["speed_m_s"] for r in use]),
                             np.array([r["force_n"] for r in use]), self.rng)
        sig = {k: np.array(v) for k, v in self._samples.items()}
        events = list(self.events)
        for ev in self.hand.events:  # the device's stops (not its status-ok notes)
            if ev.status.label != "ok":
                events.append({"t": round(ev.t - self.t0, 4), "type": ev.status.label,
                               "detail": ev.describe()})
        events.sort(key=lambda e: e["t"])
        return AssessmentResult(recs, fit, events, self.hand.t - self.t0, self._wall_s,
                                self.hand.status, self.end_reason == "complete", sig)


def run_headless_assessment(params: AssessParams, robot: str = "rehab3d",
                            patient: str = "healthy", seed: int = 0, json_path: Any = None,
                            device: str = "sim", db_path: Any = None,
                            record_as: str | None = None
                            ) -> tuple[dict[str, Any], AssessmentResult]:
    """The `python main.py assess spasticity` contract: parse the patient SPEC, check the
    protocol (refused before anything moves), run it on the simulated robot (or
    `device="can-emu"`) in lockstep with the relaxed virtual patient of passive mode, and
    return (and optionally write) the JSON dict. `db_path`: store the result with the
    patient `record_as` (default "virtual-<preset>") in that records database, as an
    "assessment" session holding the protocol and its events, and the fit (when the
    protocol completed) as a `spasticity_tests` row (`Records.add_spasticity_test`); the
    JSON then has `db_session_id` and `db_assessment_id` (None without a fit)."""
    import json as _json

    from device.robots import load_robot
    from device.servo import LockstepDriver
    from therapy.impairments import parse_patient_spec
    from therapy.passive import passive_backend, passive_patient

    spec = parse_patient_spec(patient)
    rob = load_robot(robot)
    stretch_plan(params, rob)  # refuse before anything is built or moves
    records = None
    if db_path is not None:
        from therapy.records import Records

        records = Records(db_path)
    try:
        backend = passive_backend(rob, seed, device)
        vp = passive_patient(spec, rob, seed, backend.grip_full_scale_n)
        sid = None
        with LockstepDriver(backend) as drv:
            run = AssessmentRun(params, drv, vp, seed=seed)
            if records is not None:
                pid = record_as or f"virtual-{spec.name}"
                records.ensure_patient(pid)
                sid = records.start_session(pid, robot, "assessment", {
                    **_protocol_dict(params), "kind": "spasticity", "seed": seed,
                    "patient": str(spec), "device": device})
            try:
                result = run.run()
            except BaseException:
                if sid is not None:
                    records.end_session(sid, reason="interrupted")
                raise
        out = {"mode": "assess", "kind": "spasticity", "robot": robot, "device": device,
               "patient": str(spec), "seed": seed, "protocol": _protocol_dict(params),
               **result.to_dict()}
        if records is not None:
            records.record_events(sid, out["events"])
            aid = None
            if result.fit is not None:
                aid = records.add_spasticity_test(pid, robot, out["fit"], out["stretches"],
                                                  out["protocol"], session_id=sid)
            records.end_session(sid, reason="completed" if result.completed
                                else "interrupted")
            out["db_session_id"], out["db_assessment_id"] = sid, aid
    finally:
        if records is not None:
            records.close()
    if json_path is not None:
        from pathlib import Path

        Path(json_path).write_text(_json.dumps(out, indent=1))
    return out, result


def _protocol_dict(params: AssessParams) -> dict[str, Any]:
    d = asdict(params)
    d["speeds_m_s"] = list(params.speeds_m_s)
    return d
