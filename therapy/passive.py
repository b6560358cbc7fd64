"""The passive motion mode of seed 000, the game's side: the robot moves the arm along a
path and yields to spasms (`000_8f88779017f90984.txt`, sections 3.2 and 4).

Owns `PassiveParams` (path, plane, size, period, force limit, wait, slow factor) and their
validation, `PassiveRun` (one exercise: the approach to the path's start, the hand-over
to the servo, watching it, ending it), `run_passive` (a lockstep loop over it),
`run_realtime` (a wall-clock loop over it on the real-time driver) and the headless
contract `run_headless_passive` (`--driver lockstep|realtime`).

The exercise itself runs in the servo (`device.passive_motion`: `PassiveMotion` is the
data, the servo's `PassiveController` the rules), tick by tick, in every driver:
- the path and its timing come from `device.paths` (smooth, corners at rest: each
  straight move is minimum-jerk, so velocity and acceleration are continuous and zero at
  every corner and turn-back, and the period is kept). The robot tracks it with a stiff
  spring-damper under three model terms: gravity compensation of the device and the arm,
  the computed-torque feedforward of the reference's motion (Pinocchio `rnea` on the
  robot-plus-arm model, with the joints' friction), and the arm's estimated viscous
  resistance carried at the reference's velocity, inside the play area's walls;
- on the tick whose reading exceeds the force limit the set point freezes on the path
  and the robot holds it. The force back under the limit for 0.1 s is the release; the
  robot waits `wait_s` and resumes along the rest of the path at `slow_factor` × the
  previous speed. Further spasms are handled the same way, each slowing the rest again,
  and a force over the limit during the wait holds again;
- a device stop (a force over the device's own 120 N stop, an e-stop) is the safety
  layer's: the device brakes, the servo's run holds, and passive mode never resumes by
  itself. Headless, the run ends there. In the window (`resumable`), the therapist's reset
  and resume (the run's field sent again) release the brake, and the release, the wait
  and the slower resume follow.

The game side brings the handle to the path's start (a 2 s minimum-jerk approach with
its own spring and feedforward), hands the run to the servo 50 ms before the start, at
rest, then refreshes it, lets the virtual patient act (its spasms scheduled in the
simulated plant, `HumanInput.pulse`), samples the signals and turns the servo's status
(`HandState.passive`) into stops and events at the servo's own times.

Before any motion the request is refused (`ValueError`, with the reason) when a value is
out of range, the path leaves the robot's workspace or joint limits, or it would need more
than the device's speed limit.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from device import paths
from device.fields import (
    BoxWall,
    Field,
    GravityCompensation,
    Spring,
    TrackingFeedforward,
)
from device.passive_motion import (
    DEVICE_STOP_FORCE,
    RELEASE_CONFIRM_S,  # noqa: F401  (part of this module's contract: the release rule)
    TRACK_MAX_FORCE_FRACTION,
    DampingEstimate,
    PassiveMotion,
)
from device.paths import PathPlan
from device.safety import SafetyConfig

#: Tracking spring: this fraction of the robot's stable stiffness limit, at most
#: TRACK_N_PER_M [N/m]; its damping acts on the velocity relative to the reference.
TRACK_FRACTION = 0.8
TRACK_N_PER_M = 1200.0
TRACK_DAMPING_NS_PER_M = 40.0
#: Ticks between reference refreshes (the game's frame), and their time [s].
REFRESH_TICKS = 16
TICK_S = 1e-3
REFRESH_S = REFRESH_TICKS * TICK_S
#: Samples kept for the result's signals and errors, every this many ticks.
SAMPLE_TICKS = 10
WALL_N_PER_M = 800.0
#: The approach to the path's start [s] and the settling after it [s].
APPROACH_S = 2.0
APPROACH_SETTLE_S = 0.5
#: The servo takes the exercise over this long [s] before it starts (at rest on the start).
MOTION_LEAD_S = 0.05
#: Samples this long before a stop are left out of the tracking error [s].
STOP_ONSET_EXCLUDE_S = 0.1


@dataclass(frozen=True)
class PassiveParams:
    """One passive exercise (SI units). `centre_m` None: the workspace centre."""

    path: str = "circle"
    plane: str = "xy"
    size_m: float = 0.40
    period_s: float = 32.0
    force_limit_n: float = 60.0
    wait_s: float = 4.0
    slow_factor: float = 0.5
    centre_m: tuple[float, float, float] | None = None

    def validate(self, safety: SafetyConfig) -> None:
        """Raise `ValueError` naming the bad value and what would be valid."""
        if self.path not in paths.PATH_NAMES:
            raise ValueError(f"unknown path {self.path!r}; valid paths: "
                             f"{', '.join(paths.PATH_NAMES)}")
        if self.plane not in paths.PLANE_NAMES:
            raise ValueError(f"unknown plane {self.plane!r}; valid planes: "
                             f"{', '.join(paths.PLANE_NAMES)}")
        for name, value in (("size", self.size_m), ("period", self.period_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"--{name} must be a positive number, got {value}")
        f = self.force_limit_n
        if not (math.isfinite(f) and 0.0 < f < safety.force_limit_n):
            raise ValueError(
                f"--force-limit must be > 0 N and below the device's interaction-force "
                f"protective stop ({safety.force_limit_n:g} N), got {f:g} N")
        if not (math.isfinite(self.wait_s) and self.wait_s >= 0.0):
            raise ValueError(f"--wait must be a number of seconds >= 0, got {self.wait_s}")
        if not (math.isfinite(self.slow_factor) and 0.0 < self.slow_factor <= 1.0):
            raise ValueError(f"--slow-factor must be in (0, 1], got {self.slow_factor}")


@dataclass
class PassiveResult:
    completion_time_s: float | None
    stops: list[dict[str, float | None]]
    max_joint_error_deg: list[float]
    max_path_error_mm: float
    events: list[dict[str, Any]]
    sim_time_s: float
    wall_time_s: float
    device_status: str
    #: sampled signals: t [s] (exercise time), p and p_ref [m], q and q_ref [rad], force
    #: [N], speed [m/s], tau [N·m], moving (not holding)
    signals: dict[str, np.ndarray] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"completion_time_s": None if self.completion_time_s is None
                else round(self.completion_time_s, 4),
                "stops": self.stops,
                "max_joint_error_deg": [round(e, 4) for e in self.max_joint_error_deg],
                "max_path_error_mm": round(self.max_path_error_mm, 3),
                "events": self.events, "sim_time_s": round(self.sim_time_s, 4),
                "wall_time_s": round(self.wall_time_s, 3),
                "device_status": self.device_status}


def make_plan(params: PassiveParams, robot: Any, safety: SafetyConfig) -> PathPlan:
    """The checked plan: valid values, reachable inside the joint limits, within the
    device's speed limit (with the tracking lag's margin: 80 % of it)."""
    params.validate(safety)
    lo, hi = robot.workspace_box()
    centre = (0.5 * (lo + hi)) if params.centre_m is None else np.asarray(params.centre_m)
    plan = paths.plan_path(params.path, params.plane, centre, params.size_m, params.period_s)
    paths.check_reachable(plan, robot)
    paths.check_speed(plan, 0.8 * safety.speed_limit_m_s)
    return plan


def reference_feedforward(v_ref: np.ndarray, a_ref: np.ndarray, a_next: np.ndarray,
                          t: float) -> TrackingFeedforward:
    """The tracking feedforward of the reference at servo time t [s]: its velocity [m/s],
    acceleration [m/s²] and the jerk to the acceleration `a_next` one refresh later (the
    servo extrapolates in between), with the patient's arm's inertia. The servo turns it
    into M·q̈_d + C·q̇_d + the joints' friction (`Robot.tracking_feedforward`); without
    it the Coulomb friction alone (0.3 N·m per joint on rehab3d) leaves the elbow 0.5°
    behind the reference (README, "Tracking on every path", for what the whole does)."""
    jerk = (np.asarray(a_next) - np.asarray(a_ref)) / REFRESH_S
    return TrackingFeedforward(tuple(v_ref.tolist()), tuple(a_ref.tolist()),
                               tuple(jerk.tolist()), t, horizon_s=2 * REFRESH_S, arm=True)


def _tracking_field(robot: Any, safety: SafetyConfig, p: np.ndarray, v: np.ndarray,
                    t: float, ff: TrackingFeedforward | None = None) -> Field:
    lo, hi = robot.workspace_box()
    k = min(TRACK_N_PER_M, TRACK_FRACTION * robot.max_stiffness_n_per_m)
    k_wall = min(WALL_N_PER_M, 0.6 * robot.max_stiffness_n_per_m)
    field = (GravityCompensation()
             + BoxWall(tuple(lo - 0.01), tuple(hi + 0.01), k_wall, 1.0)
             + Spring(tuple(p.tolist()), k, TRACK_DAMPING_NS_PER_M,
                      target_velocity=tuple(v.tolist()), t_ref_s=t,
                      max_force_n=TRACK_MAX_FORCE_FRACTION * safety.force_limit_n,
                      local=True))  # in the joints' own loops too, where they can
    if ff is not None:
        field = field + ff
    return field


def _min_jerk_accel(d: np.ndarray, duration_s: float, t: float) -> np.ndarray:
    """Acceleration [m/s²] at time t [s] of a minimum-jerk move by d [m] in duration_s."""
    u = min(max(t / duration_s, 0.0), 1.0)
    return d * (u * (60.0 + u * (-180.0 + 120.0 * u))) / duration_s ** 2


#: What `PassiveRun.state` shows: the exercise is moving (also while approaching the
#: start), holding a spasm, waiting after the release, finished (path completed) or
#: stopped (the device stopped, the time ran out, or the run was ended early).
STATES = ("moving", "holding", "waiting", "finished", "stopped")
_DISPLAY = {"approach": "moving", "moving": "moving", "held": "holding",
            "waiting": "waiting"}


class PassiveRun:
    """One passive exercise on an open `driver` (its robot at rest). On a lockstep driver
    the caller steps it: `step(ticks)` advances the device by that many servo ticks, doing
    per tick exactly what `run_passive`'s loop does (that function is a loop over this
    object, so both give bit-identical results). On the real-time driver the caller calls
    `poll()` once a frame (`run_realtime`). An optional virtual patient acts
    (`act(hand, None)`) at every refresh. `resumable`: a device stop holds the run for the
    therapist's `resume()` instead of ending it. Refused at construction, before any
    motion, if the request is invalid (see `make_plan`).

    For display: `state` (one of `STATES`), `approaching` (moving to the path's start,
    before the exercise's clock starts), `t_exercise` [s], `reference` (the set point [m]
    of the last tick), `hand` (the last `HandState`), `force_n`, `path_points()` (the
    whole path, for drawing) and `plane_axes` (the exercise plane's in-plane unit
    vectors). `result()` is the `PassiveResult` (available at any time; before the end
    its completion time is None)."""

    def __init__(self, params: PassiveParams, driver: Any, patient: Any = None,
                 safety: SafetyConfig | None = None, max_time_s: float | None = None,
                 sample_ticks: int = SAMPLE_TICKS, resumable: bool = False) -> None:
        t_wall = time.perf_counter()
        self.params = params
        self.driver = driver
        self.patient = patient
        self.safety = safety = safety or SafetyConfig()
        self.robot = driver.robot
        self.plan = self.plan_full = make_plan(params, self.robot, safety)
        self.limit = params.force_limit_n
        self.max_time_s = 40.0 * params.period_s + 60.0 if max_time_s is None else max_time_s
        self.sample_ticks = sample_ticks
        self.events: list[dict[str, Any]] = []
        self.stops: list[dict[str, float | None]] = []
        # bring the handle to the path's start (not part of the exercise): a 2 s
        # minimum-jerk move from where it is, when it is more than 2 mm away
        self.hand = hand = driver.read()
        self._start = self.plan.sample(0.0)[0]
        self._t0 = hand.t
        self._p0 = np.array(hand.position, dtype=float)
        self._lead_s = APPROACH_S if np.linalg.norm(self._start - self._p0) > 2e-3 else 0.0
        self.t_start = self._t0 + (self._lead_s + APPROACH_SETTLE_S if self._lead_s else 0.0)
        self._phase = "approach"  # approach, moving, held, waiting, ended
        self.end_reason: str | None = None  # complete, device_stop, timeout, ended
        self._k = 0
        self.reference = np.array(self._p0)
        self.completion_time_s: float | None = None
        self._samples: dict[str, list] = {k: [] for k in (
            "t", "p", "p_ref", "q", "q_ref", "force", "speed", "tau", "moving")}
        self._q_ref_prev: np.ndarray | None = None
        #: the arm's damping seen during the approach: the servo's estimate starts from it
        self.damping = DampingEstimate()
        #: this run in the servo (`device.passive_motion`), once handed over
        self.run_id = float(round(self.t_start * 1e3)) + 1.0
        self.motion: PassiveMotion | None = None
        self._holds = 0
        #: a device stop does not end the run: the therapist may reset and resume it (the
        #: window); headless runs end in it (`resumable` False)
        self.resumable = resumable
        self._device_stopped = False
        self._settle()  # no approach needed: the exercise starts at once
        self._wall_s = time.perf_counter() - t_wall

    # ------------------------------------------------------------------ display state
    @property
    def done(self) -> bool:
        return self._phase == "ended"

    @property
    def approaching(self) -> bool:
        return self._phase == "approach"

    @property
    def state(self) -> str:
        if self._phase == "ended":
            return "finished" if self.end_reason == "complete" else "stopped"
        if self._device_stopped:
            return "stopped"
        return _DISPLAY[self._phase]

    @property
    def device_stopped(self) -> bool:
        """The device is stopped or braked and the run waits for a resume."""
        return self._device_stopped

    @property
    def t_exercise(self) -> float:
        """Exercise time [s] of the last tick (negative while approaching the start)."""
        return self.hand.t - self.t_start

    @property
    def force_n(self) -> float:
        """The measured interaction force's magnitude [N] of the last tick."""
        return float(np.linalg.norm(self.hand.force))

    @property
    def plane_axes(self) -> tuple[np.ndarray, np.ndarray]:
        """The exercise plane's in-plane unit vectors (u, v), base frame."""
        u, v = paths.PLANE_AXES[self.params.plane]
        return np.array(u), np.array(v)

    def path_points(self, step_m: float = 0.005) -> np.ndarray:
        """The whole path (n, 3) [m], sampled every `step_m` of arc length."""
        path = self.plan_full.path
        s = np.linspace(0.0, path.length_m, max(2, int(path.length_m / step_m) + 1))
        return np.array([path.position(x) for x in s])

    # ------------------------------------------------------------------------ stepping
    def _event(self, t_device: float, kind: str, detail: str = "") -> None:
        """Events carry exercise time [s] (0 at the path's start), like the stops."""
        self.events.append({"t": round(t_device - self.t_start, 4), "type": kind,
                            "detail": detail})

    def _act(self) -> None:  # the patient's clock is the exercise's (its spasms' "at")
        if self.patient is not None:
            hand = self.hand
            human = self.patient.act(replace(hand, t=hand.t - self.t_start), None)
            if human.pulse:  # a scheduled spasm: from exercise time to the servo's
                human = replace(human, pulse=(human.pulse[0] + self.t_start,
                                              *human.pulse[1:]))
            self.driver.set_human(human)

    def _end(self, reason: str) -> None:
        self._phase = "ended"
        self.end_reason = reason

    def step(self, ticks: int) -> None:
        """Advance the device by `ticks` servo ticks (fewer if the run ends first)."""
        if ticks < 0:
            raise ValueError(f"step(ticks) needs ticks >= 0, got {ticks}")
        t_wall = time.perf_counter()
        n = 0
        while n < ticks and self._advance():
            n += 1
        self._settle()
        self._wall_s += time.perf_counter() - t_wall

    def run(self) -> PassiveResult:
        """Step until the run ends; its result."""
        t_wall = time.perf_counter()
        while self._advance():
            pass
        self._wall_s += time.perf_counter() - t_wall
        return self.result()

    def _settle(self) -> None:
        """The checks that take no tick, made as soon as they can be (so `done` and
        `approaching` are current after every `step`): the approach's end (the exercise
        starts) and, from the servo's status, the path's completion."""
        if self._phase == "approach" and not self.hand.t < self.t_start - 1e-9:
            p = self.params
            self._event(self.hand.t, "start", f"{p.path} in {p.plane}, {p.size_m:g} m, "
                                              f"{p.period_s:g} s")
            self._phase = "moving"
            self._k = 0
            if self.motion is None:  # no approach: the motion goes now
                self._send_motion()
        if self._phase in ("moving", "held", "waiting"):
            self._watch()

    def _advance(self) -> bool:
        """One servo tick of the run; False (no tick) once it has ended."""
        self._settle()
        if self._phase == "ended":
            return False
        if self._phase == "approach":
            self._approach_tick()
        else:
            self._exercise_tick()
        return True

    def _motion(self) -> PassiveMotion:
        """The exercise as the servo runs it (`device.passive_motion`)."""
        p, robot = self.params, self.robot
        k = min(TRACK_N_PER_M, TRACK_FRACTION * robot.max_stiffness_n_per_m)
        return PassiveMotion(self.run_id, p.path, p.plane, tuple(self.plan.path.centre),
                             p.size_m, p.period_s, self.t_start, p.force_limit_n, p.wait_s,
                             p.slow_factor, k, TRACK_DAMPING_NS_PER_M,
                             self.damping.damping_ns_per_m)

    def _send_motion(self) -> None:
        """Hand the exercise to the servo (once; later refreshes re-send the same data,
        which keeps the servo's run): gravity compensation, the walls and the motion."""
        self.motion = self._motion()
        self._refresh()

    def _refresh(self) -> None:
        if self._device_stopped:  # the brake holds: only a resume sends the field again
            self.driver.keepalive()
            return
        self._send_field()

    def resume(self) -> None:
        """The therapist's resume of a resumable run after a device stop: reset the stop
        and send the run's field again, which releases the brake; the servo's run then
        releases, waits and resumes at the slower speed as after a spasm. A no-op unless
        the device is stopped and the servo has the run."""
        if self._device_stopped and self.motion is not None and not self.done:
            self.driver.reset()
            self._send_field()

    def _send_field(self) -> None:
        lo, hi = self.robot.workspace_box()
        k_wall = min(WALL_N_PER_M, 0.6 * self.robot.max_stiffness_n_per_m)
        self.driver.set_field(GravityCompensation()
                              + BoxWall(tuple(lo - 0.01), tuple(hi + 0.01), k_wall, 1.0)
                              + self.motion)
        self.driver.keepalive()

    def _approach_tick(self) -> None:
        if self._k % REFRESH_TICKS == 0:
            self._approach_refresh()
        else:
            self._approach_reference()
        self.hand = self.driver.step(1)
        self._k += 1
        self._observe_approach()

    def _approach_reference(self) -> tuple[np.ndarray, np.ndarray]:
        """The approach's set point [m] and velocity [m/s] at the last reading's time."""
        lead_s, p0, start = self._lead_s, self._p0, self._start
        s = min(1.0, (self.hand.t - self._t0) / lead_s)
        h = s * s * s * (10 - 15 * s + 6 * s * s)
        dh = 30 * s * s * (1 - s) ** 2 / lead_s
        p = p0 + (start - p0) * h
        self.reference = p
        return p, ((start - p0) * dh if s < 1.0 else np.zeros(3))

    def _approach_refresh(self) -> None:
        """A frame of the approach: its spring and feedforward, or the hand-over to the
        servo, and the patient."""
        p, v = self._approach_reference()
        t = self.hand.t
        if self.motion is not None:
            self._refresh()
        elif t >= self.t_start - MOTION_LEAD_S:
            # the servo takes over at rest on the start, before the exercise begins, so
            # that its clock, not a frame's, starts the path in every driver
            self._send_motion()
        else:
            d, lead_s = self._start - self._p0, self._lead_s
            a, a_next = (_min_jerk_accel(d, lead_s, t - self._t0 + dt)
                         for dt in (0.0, REFRESH_S))
            ff = reference_feedforward(v, a, a_next, t)
            self.driver.set_field(_tracking_field(self.robot, self.safety, p, v, t, ff))
            self.driver.keepalive()
        self._act()

    def _observe_approach(self) -> None:
        if self.motion is None and float(np.linalg.norm(self.hand.force)) < 0.5 * self.limit:
            self.damping.observe(self.hand.force, self.hand.velocity)

    def poll(self) -> None:
        """One frame of a run on a real-time driver (one that has no `step`: the servo
        runs in its own process): read the device, then do what a frame does — the
        approach's field or the servo's run refreshed, the patient, a sample, the servo's
        status taken in. Call it once per 60 Hz frame until `done`."""
        if self.done:
            return
        t_wall = time.perf_counter()
        self.hand = hand = self.driver.read()
        if self._device_stop():
            pass
        else:
            self._settle()
            if self._phase == "approach":
                self._observe_approach()
                self._approach_refresh()
            elif not self.done:
                self._exercise_refresh(sample=True)
                if hand.t - self.t_start > self.max_time_s:
                    self._event(hand.t, "timeout",
                                f"not completed within {self.max_time_s:g} s")
                    self._end("timeout")
        self._wall_s += time.perf_counter() - t_wall

    def _exercise_tick(self) -> None:
        """One tick of the exercise, which the servo runs: refresh and act every 16
        ticks, sample, step, then read what the servo decided (`_watch`)."""
        self._exercise_refresh(sample=self._k % self.sample_ticks == 0,
                               refresh=self._k % REFRESH_TICKS == 0)
        self.hand = hand = self.driver.step(1)
        self._k += 1
        if self._device_stop():
            return
        self._watch()
        if not self.done and hand.t - self.t_start > self.max_time_s:
            self._event(hand.t, "timeout", f"not completed within {self.max_time_s:g} s")
            self._end("timeout")

    def _exercise_refresh(self, sample: bool, refresh: bool = True) -> None:
        """What the game does at a reading of the exercise: the servo's run refreshed and
        the patient (`refresh`), and a sample of the signals (`sample`)."""
        hand, robot = self.hand, self.robot
        st = hand.passive if hand.passive is not None and \
            hand.passive.run_id == self.run_id else None
        p_ref = self.reference if st is None else np.array(st.reference)
        self.reference = p_ref
        if refresh:
            self._refresh()
            self._act()
        if sample:
            q_ref_prev = self._q_ref_prev
            q_ref = robot.ik(p_ref, q0=q_ref_prev if q_ref_prev is not None else hand.q)
            self._q_ref_prev = q_ref
            samples = self._samples
            samples["t"].append(hand.t - self.t_start)
            samples["p"].append(np.array(hand.position))
            samples["p_ref"].append(np.array(p_ref))
            samples["q"].append(np.array(hand.q))
            samples["q_ref"].append(q_ref)
            samples["force"].append(np.array(hand.force))
            samples["speed"].append(float(np.linalg.norm(hand.velocity)))
            samples["tau"].append(np.array(hand.tau))
            samples["moving"].append(self._phase == "moving")

    def _device_stop(self) -> bool:
        """Whether the device is stopped now (an event at its onset): a run that is not
        `resumable`, or one still approaching the start, ends in it; a resumable one waits
        for the therapist's reset and resume, its servo run holding meanwhile."""
        hand = self.hand
        if hand.status == "ok" and not (self._device_stopped and hand.holding):
            self._device_stopped = False
            return False
        if not self._device_stopped and hand.status != "ok":
            self._device_stopped = True
            then = ("passive mode does not resume by itself"
                    if not (self.resumable and self.motion is not None)
                    else "holding; reset and resume to go on")
            self._event(hand.t, "device_stop", f"device {hand.status}: {hand.reason}; {then}")
            if not (self.resumable and self.motion is not None):
                self._end("device_stop")
        return True

    def _watch(self) -> None:
        """Take in the servo's status of this run (`HandState.passive`): its stops,
        releases, resumes and holds as events at the servo's own times, its phase, and
        its completion."""
        st = self.hand.passive
        if st is None or st.run_id != self.run_id or self.done:
            return
        limit, t0 = self.limit, self.t_start
        base = st.n_stops - len(st.stops)
        for i, (t_stop, t_rel, t_res, force) in enumerate(st.stops):
            idx = base + i
            while len(self.stops) <= idx:
                by_device = force == DEVICE_STOP_FORCE
                self.stops.append({"t_stop": round(t_stop, 4), "t_release": None,
                                   "t_resume": None,
                                   "force_n": None if by_device else round(force, 2)})
                if not by_device:  # a device stop has its own event (device_stop)
                    self._event(t0 + t_stop, "stop",
                                f"force {force:.1f} N > {limit:g} N: holding")
            d = self.stops[idx]
            if t_rel is not None and d["t_release"] is None:
                d["t_release"] = round(t_rel, 4)
                self._event(t0 + t_rel, "release", f"force back under {limit:g} N")
            if t_res is not None and d["t_resume"] is None:
                d["t_resume"] = round(t_res, 4)
                self._event(t0 + t_res, "resume",
                            f"at {self.params.slow_factor:g} x the previous speed")
        while self._holds < st.n_holds:
            self._holds += 1
            self._event(t0 + (st.t_last_hold_s or 0.0), "stop",
                        f"force over {limit:g} N during the wait: holding")
        self._phase = {"pending": "moving", "moving": "moving", "held": "held",
                       "waiting": "waiting"}.get(st.phase, self._phase)
        if st.phase == "complete":
            t = float(st.completion_time_s)
            self.completion_time_s = t
            self.reference = np.array(st.reference)
            self._event(t0 + t, "complete", f"path completed at {t:.3f} s")
            self._end("complete")

    def end(self, detail: str = "ended before the path was completed") -> None:
        """End the run now (the therapist's End): no further ticks; a no-op once ended.
        The servo's run is replaced by a spring holding its last set point (so the robot
        stays where the exercise was, without going on along the path)."""
        if not self.done:
            self._event(self.hand.t, "ended", detail)
            self._end("ended")
            if self.motion is not None and self.hand.status == "ok":
                self.driver.set_field(_tracking_field(self.robot, self.safety,
                                                      np.asarray(self.reference, dtype=float),
                                                      np.zeros(3), self.hand.t))
                self.driver.keepalive()

    # -------------------------------------------------------------------------- result
    def result(self) -> PassiveResult:
        """The run's result so far (final once `done`): completion time (None unless the
        path was completed), stops, tracking errors, events (the run's plus the device's
        stops, time-ordered), sampled signals."""
        hand, stops, robot = self.hand, self.stops, self.robot
        sig = {k: np.array(v) for k, v in self._samples.items()}
        moving = sig["moving"].astype(bool) if len(sig["t"]) else np.zeros(0, dtype=bool)
        # tracking error: while moving, except the onset of each spasm (the
        # STOP_ONSET_EXCLUDE_S before its stop), where the patient, not the controller,
        # sets the error
        for st in stops:
            onset = ((sig["t"] >= st["t_stop"] - STOP_ONSET_EXCLUDE_S)
                     & (sig["t"] <= st["t_stop"]))
            moving = moving & ~onset
        if moving.any():
            jerr = np.degrees(np.abs(sig["q"][moving] - sig["q_ref"][moving])).max(axis=0)
            perr = 1e3 * float(path_distance_m(self.plan_full.path, sig["p"][moving]).max())
        else:
            jerr, perr = np.zeros(robot.nv), 0.0
        events = list(self.events)
        for ev in hand.events:
            events.append({"t": round(ev.t - self.t_start, 4), "type": "protective_stop"
                           if ev.status.label == "protective_stop" else ev.status.label,
                           "detail": ev.describe()})
        events.sort(key=lambda e: e["t"])
        return PassiveResult(self.completion_time_s, [dict(s) for s in stops],
                             [float(e) for e in jerr], perr, events, hand.t, self._wall_s,
                             hand.status, sig)


def run_passive(params: PassiveParams, driver: Any, patient: Any = None,
                safety: SafetyConfig | None = None, max_time_s: float | None = None,
                sample_ticks: int = SAMPLE_TICKS) -> PassiveResult:
    """Run one passive exercise on a lockstep `driver` (open, its robot at rest), with an
    optional virtual patient (`act(hand, None)` each frame), to its end: a loop over
    `PassiveRun`. Refused before any motion if the request is invalid (see `make_plan`)."""
    return PassiveRun(params, driver, patient, safety, max_time_s, sample_ticks).run()


def path_distance_m(path: paths.Path, points: np.ndarray, step_m: float = 5e-4
                    ) -> np.ndarray:
    """Distance [m] of each point (n, 3) from the path: to the polyline through the path
    sampled every `step_m` of arc length (each point projected onto the chords beside
    its two nearest samples), whose error on an arc of radius r is below step²/(8·r), 0.2 µm
    here; on straight pieces it is exact."""
    s = np.linspace(0.0, path.length_m, max(2, int(path.length_m / step_m) + 1))
    ref = np.array([path.position(x) for x in s])
    pts = np.asarray(points, dtype=float)
    out = np.empty(len(pts))
    last = len(ref) - 1
    for i in range(0, len(pts), 256):
        chunk = pts[i:i + 256]
        dist = np.linalg.norm(chunk[:, None, :] - ref[None, :, :], axis=2)
        two = np.argpartition(dist, 1, axis=1)[:, :2]  # a closed path's start is its end
        best = np.full(len(chunk), np.inf)
        for a, b in ((np.maximum(n - 1, 0), n) if side else (n, np.minimum(n + 1, last))
                     for n in (two[:, 0], two[:, 1]) for side in (0, 1)):
            p0, seg = ref[a], ref[b] - ref[a]
            den = np.einsum("ij,ij->i", seg, seg)
            u = np.where(den > 0.0, np.einsum("ij,ij->i", chunk - p0, seg)
                         / np.where(den > 0.0, den, 1.0), 0.0)
            foot = p0 + np.clip(u, 0.0, 1.0)[:, None] * seg
            best = np.minimum(best, np.linalg.norm(chunk - foot, axis=1))
        out[i:i + 256] = best
    return out


def passive_patient(spec: Any, robot: Any, seed: int = 0,
                    grip_full_scale_n: float = 200.0) -> Any:
    """The virtual patient of a passive run, as the headless contract builds it: the
    SPEC's preset (a `PatientSpec` or a SPEC string) in the robot's default workspace,
    `relaxed` (it intends to stay where the robot puts it) followed by the preset's
    impairments and the SPEC's spasms, drawn from `numpy.random.default_rng(seed)`. Its
    spasms are scheduled (`SpasmResistance.scheduled`): the simulated plant renders each
    on every servo step, so the stop's time does not depend on the driver's frames."""
    from therapy.impairments import parse_patient_spec, relaxed
    from therapy.virtual_patient import VirtualPatient
    from therapy.workspace import default_workspace

    if isinstance(spec, str):
        spec = parse_patient_spec(spec)
    from therapy.impairments import SpasmResistance

    rng = np.random.default_rng(seed)
    ws = default_workspace(robot)
    impairments = spec.impairments(rng, workspace=ws)
    for imp in impairments:  # spasms at the servo's own time, in every driver
        if isinstance(imp, SpasmResistance):
            imp.scheduled = True
    return VirtualPatient(spec.preset, ws, rng, grip_full_scale_n=grip_full_scale_n,
                          impairments=[relaxed, *impairments])


#: The simulated devices a lockstep passive run (headless, or the window on them) steps.
PASSIVE_DEVICES = ("sim", "can-emu")
#: How a headless passive run steps its device: in lockstep (tick by tick, faster than
#: real time, deterministic) or in wall-clock time through the real-time servo process.
PASSIVE_DRIVERS = ("lockstep", "realtime")
#: The real-time driver's game frame [s].
REALTIME_FRAME_S = 1.0 / 60.0


def passive_backend(robot: Any, seed: int, device: str = "sim") -> Any:
    """The lockstep backend of a passive run (`device.servo.lockstep_backend`): the
    simulator, or the CAN master against the emulated drives (with AK motors whose config
    sets `ak_local_gains`, the tracking spring is also rendered in the motors' own loop).
    Real drives are refused with the reason."""
    from device.servo import lockstep_backend

    if device not in PASSIVE_DEVICES:
        raise ValueError(f"passive mode runs on {', '.join(PASSIVE_DEVICES)}, not "
                         f"{device!r}, headless and in lockstep: on real drives it runs in "
                         f"the window (--device can), through the real-time servo process")
    return lockstep_backend(robot, device, seed)


def run_headless_passive(params: PassiveParams, robot: str = "rehab3d",
                         patient: str = "healthy", seed: int = 0,
                         json_path: Any = None, device: str = "sim",
                         inject: Any = None, db_path: Any = None,
                         record_as: str | None = None, driver: str = "lockstep",
                         ) -> tuple[dict[str, Any], PassiveResult]:
    """The headless passive contract: parse the patient SPEC, check the request, run it on
    the simulated robot (or `device="can-emu"`: over the emulated CAN bus) in lockstep,
    and return (and optionally write) the JSON dict.

    `inject`: faults (an `--inject` string or `device.faults.Fault`s) fired at their
    servo tick by a `device.faults.LockstepInjector` (game-stall: the run's field
    refreshes stop reaching the device); the run ends in the device stop as any device
    stop ends it. The JSON then has `inject`, `injected` (each fault and the servo time
    it fired) and `stop` (the stop it ended in, ms after the injection) in servo time
    [s], as `--inject` counts it, and an "injected" event in exercise time, as the
    run's other events. A fault after the run's nominal end (approach + path) is refused
    before any motion.

    `db_path`: record the run in that records database (`therapy.records.Records`, which
    refuses a file it cannot use before anything moves) as a "passive" session of
    `record_as` (default "virtual-<preset>"), with the run's events and a
    "passive_result" event as the window records a passive plan item; the session ends
    "completed", or "interrupted" when an injected fault's stop ended it. The JSON then
    has `db_session_id`."""
    import json as _json

    from device.faults import as_faults, check_supported
    from device.robots import load_robot
    from therapy.impairments import parse_patient_spec

    if driver not in PASSIVE_DRIVERS:
        raise ValueError(f"--driver must be one of {', '.join(PASSIVE_DRIVERS)}, got "
                         f"{driver!r}")
    spec = parse_patient_spec(patient)
    rob = load_robot(robot)
    faults = as_faults(inject)
    if faults and driver == "realtime":
        raise ValueError("--inject runs with --driver lockstep (the window's real-time "
                         "driver takes them with --inject there)")
    try:
        check_supported(faults, device=device, realtime=False, nv=rob.nv,
                        robot=robot)
    except ValueError as exc:
        raise ValueError(f"--inject {exc}") from None
    make_plan(params, rob, SafetyConfig())  # refuse before anything is built or moves
    records = None
    if db_path is not None:  # refused here, before the device is built, when unusable
        from therapy.records import Records

        records = Records(db_path)
    try:
        out, result = _run_passive(params, rob, robot, spec, seed, device, faults,
                                   records, record_as, driver)
    finally:
        if records is not None:
            records.close()
    if json_path is not None:
        from pathlib import Path

        Path(json_path).write_text(_json.dumps(out, indent=1))
    return out, result


def _realtime(robot: str, seed: int, device: str) -> Any:
    """The real-time driver of a passive run: the servo in its own process, on the
    simulator or the CAN master against the emulated drives."""
    from device.realtime import RealtimeDriver, ServoSpec

    if device not in PASSIVE_DEVICES:
        raise ValueError(f"--driver realtime runs headless on {', '.join(PASSIVE_DEVICES)}, "
                         f"not {device!r}")
    return RealtimeDriver(ServoSpec(robot=robot, seed=seed, backend=device))


def run_realtime(run: PassiveRun, frame_s: float = REALTIME_FRAME_S) -> PassiveResult:
    """Play `run` (on an open real-time driver) to its end in wall-clock time: one
    `PassiveRun.poll` per frame on an absolute grid of `frame_s`."""
    next_t = time.monotonic()
    while not run.done:
        next_t += frame_s
        wait = next_t - time.monotonic()
        if wait > 0.0:
            time.sleep(wait)
        run.poll()
    return run.result()


def _run_passive(params: PassiveParams, rob: Any, robot: str, spec: Any, seed: int,
                 device: str, faults: Any, records: Any, record_as: str | None,
                 driver: str = "lockstep") -> tuple[dict[str, Any], PassiveResult]:
    """`run_headless_passive`'s run itself, recorded in `records` when given."""
    import dataclasses

    from device.faults import LockstepInjector, injected_report, stop_report
    from device.servo import LockstepDriver

    sid = None
    backend = passive_backend(rob, seed, device)
    vp = passive_patient(spec, rob, seed, backend.grip_full_scale_n)
    if driver == "realtime":
        lockstep, injector = _realtime(robot, seed, device), None
    else:
        lockstep = LockstepDriver(backend)
        injector = LockstepInjector(lockstep, faults, device) if faults else None
    with injector or lockstep as drv:
        run = PassiveRun(params, drv, vp)
        end_s = run.t_start + run.plan.duration_s
        late = [f.token() for f in faults if f.t_s >= end_s]
        if late:
            raise ValueError(f"--inject {','.join(late)}: at or after the passive run's "
                             f"nominal end ({end_s:g} s of device time: the approach to "
                             f"the start and the path); inject before it")
        if records is not None:  # the request is whole: from here on it is recorded
            pid = record_as or f"virtual-{spec.name}"
            records.ensure_patient(pid)
            sid = records.start_session(pid, robot, "passive", {
                **dataclasses.asdict(params), "seed": seed, "patient": str(spec),
                "device": device, "inject": ",".join(f.token() for f in faults) or None})
        try:
            result = run_realtime(run) if driver == "realtime" else run.run()
        except BaseException:
            if sid is not None:  # a run that broke off is not left open
                records.end_session(sid, reason="interrupted")
            raise
    if injector is not None:
        result.events[:0] = [{"t": round(t - run.t_start, 4), "type": "injected",
                              "detail": f"fault injected: {fault.token()}"}
                             for fault, t in injector.injected]
        result.events.sort(key=lambda e: e["t"])  # stable: an injection before its stop
    out = {"mode": "passive", "robot": robot, "device": device, "driver": driver,
           "patient": str(spec),
           "seed": seed,
           "path": params.path, "plane": params.plane, "size_m": params.size_m,
           "period_s": params.period_s, "force_limit_n": params.force_limit_n,
           "wait_s": params.wait_s, "slow_factor": params.slow_factor,
           **result.to_dict()}
    if injector is not None:
        out["inject"] = ",".join(f.token() for f in faults)
        out["injected"] = injected_report(faults, injector.injected)
        out["stop"] = stop_report(run.hand.events, injector.injected)
    if records is not None:
        done = result.completion_time_s
        records.record_events(sid, [*out["events"], {
            "t": float(done or 0.0), "type": "passive_result",
            "detail": "completed" if done is not None else "not completed",
            "completion_time_s": done, "stops": len(out["stops"])}])
        stopped = injector is not None and out["stop"] is not None
        records.end_session(sid, reason="interrupted" if stopped else "completed")
        out["db_session_id"] = sid
    return out, result
