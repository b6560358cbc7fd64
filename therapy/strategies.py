"""Assistance strategies for the games: turn a task's field request into a device field.

A task says what it needs (`FieldRequest`: its play area, the current goal, a surface to
rest on, a path to guide along, its own viscous feel) and the therapist's choice of mode
(`ASSIST_MODES`) decides what the robot adds. Tasks never build fields or torques
themselves; this module builds them only from `device.fields` primitives, evaluated in
the 1 kHz servo loop. Every mode includes gravity compensation of the device and of
`arm_support` (0–1, the therapist's arm-weight support %) of the arm, and the play area's
walls. The modes:

- `off`: nothing more.
- `assist`: a spring-damper (ASSIST_N_PER_M, damping on the velocity relative to the
  reference, capped at ASSIST_MAX_FORCE_N) to a reference that travels from the hand to
  the goal at ASSIST_SPEED_M_S and rests there, silent within ASSIST_DEAD_BAND_M of it —
  a patient who keeps up with it feels nothing; plus the task's guide channel, if any.
- `resist` (`resist_kind`): `viscous` — a damper RESIST_DAMPING_NS_PER_M; `elastic` — a
  spring RESIST_ELASTIC_N_PER_M back to where the movement started (capped at
  RESIST_MAX_FORCE_N); `weight` — a constant RESIST_WEIGHT_KG × g downwards.
- `channel`: a tunnel around the ideal path (the task's guide, else the straight line from
  where the hand was when the goal was set to the goal): GUIDE_N_PER_M across beyond
  GUIDE_HALF_WIDTH_M, free along it.
- `error_aug`: the same ideal path, with the deviation amplified
  (`device.fields.ErrorAugmentation`, EA_GAIN_N_PER_M beyond EA_DEAD_BAND_M, saturating
  at EA_MAX_ERROR_M, force ≤ EA_MAX_FORCE_N).
- `aan`: assist-as-needed (`therapy.aan`), added per frame by the session on top of the
  base built here.

Bounds: walls, surfaces and channels use at most `WALL_FRACTION` of the robot's stable
stiffness limit (`Robot.max_stiffness_n_per_m`, 0.9 × the passivity bound at home), the
assist and resist springs are softer still, so all of them are passive at 1 kHz; error
augmentation is a negative stiffness and not passive: its force is capped (≤ 8 N here,
≤ 20 N by the field itself) and its gain (100 N/m) stays below a relaxed arm's stiffness,
so the energy it can add is at most its force cap times the distance moved.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from device.fields import (
    BoxWall,
    Channel,
    ConstantForce,
    Damper,
    ErrorAugmentation,
    Field,
    GravityCompensation,
    PlaneWall,
    Spring,
)
from therapy.workspace import Workspace

#: The modes a therapist can choose for a game.
ASSIST_MODES = ("off", "assist", "resist", "channel", "error_aug", "aan")
RESIST_KINDS = ("viscous", "elastic", "weight")

#: Play-area walls, surfaces and guides: this fraction of the robot's stiffness limit,
#: and at most WALL_N_PER_M [N/m].
WALL_FRACTION = 0.6
WALL_N_PER_M = 800.0
WALL_DAMPING_NS_PER_M = 1.0
#: Assist: a spring-damper to a reference that travels from the hand to the goal at
#: ASSIST_SPEED_M_S and rests there; saturating, so it guides rather than yanks, and never
#: drives the arm faster than the reference (the damping acts on the velocity relative
#: to the reference's).
ASSIST_N_PER_M = 150.0
ASSIST_DAMPING_NS_PER_M = 15.0
ASSIST_MAX_FORCE_N = 20.0
ASSIST_SPEED_M_S = 0.25
ASSIST_DEAD_BAND_M = 0.01
#: Guide channel around a task path (arm washing): stiff across, free along.
GUIDE_N_PER_M = 400.0
GUIDE_HALF_WIDTH_M = 0.01
GUIDE_MAX_FORCE_N = 15.0
#: Resist: viscous resistance [N·s/m], an elastic pull back to the movement's start
#: [N/m] (capped [N]), or a constant weight [kg] for strengthening.
RESIST_DAMPING_NS_PER_M = 15.0
RESIST_ELASTIC_N_PER_M = 60.0
RESIST_MAX_FORCE_N = 15.0
RESIST_WEIGHT_KG = 0.5
GRAVITY_M_S2 = 9.81
#: Error augmentation around the ideal path.
EA_GAIN_N_PER_M = 100.0
EA_DEAD_BAND_M = 0.005
EA_MAX_ERROR_M = 0.04
EA_MAX_FORCE_N = 8.0


@dataclass(frozen=True)
class Gains:
    """The therapist's gains of the modes (defaults: the module constants above). Every
    stiffness is still capped at the walls' share of the robot's stable limit when the
    field is built; `therapy.settings.GAIN_RANGES` holds the ranges a therapist may set."""

    assist_n_per_m: float = ASSIST_N_PER_M
    assist_max_force_n: float = ASSIST_MAX_FORCE_N
    resist_damping_ns_per_m: float = RESIST_DAMPING_NS_PER_M
    resist_elastic_n_per_m: float = RESIST_ELASTIC_N_PER_M
    resist_weight_kg: float = RESIST_WEIGHT_KG
    channel_n_per_m: float = GUIDE_N_PER_M

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, int | float) and np.isfinite(v) and v >= 0):
                raise ValueError(f"gain {f.name} must be a finite number >= 0, got {v!r}")


DEFAULT_GAINS = Gains()


@dataclass(frozen=True)
class FieldRequest:
    """What a task needs from the robot now (device frame, SI units).

    `area` is the play area (virtual walls keep the hand inside); `goal_m` the current
    goal (assist pulls towards it); `surface` a one-sided plane (point, outward normal)
    to rest on — a stovetop, a pan's rim; `guide` a path segment (start, end) to channel
    along in assist mode; `viscous_ns_per_m` the task's own feel (scrubbing).
    """

    area: Workspace
    goal_m: tuple[float, float, float] | None = None
    surface: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    guide: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    viscous_ns_per_m: float = 0.0

    def key(self) -> tuple:
        """Hashable identity: the field is rebuilt (and cross-faded) only when it changes."""
        return (tuple(self.area.lower), tuple(self.area.upper), self.goal_m, self.surface,
                self.guide, self.viscous_ns_per_m)


def as_point(p: np.ndarray) -> tuple[float, float, float]:
    """A device-frame point [m] as the plain tuple `FieldRequest` holds."""
    a = np.asarray(p, dtype=float).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))


def check_mode(mode: str) -> str:
    if mode not in ASSIST_MODES:
        raise ValueError(f"unknown assist mode {mode!r}; valid modes: {', '.join(ASSIST_MODES)}")
    return mode


def assist_spring(goal_m: tuple[float, float, float], hand_m: np.ndarray | None = None,
                  t_s: float = 0.0, k_n_per_m: float = ASSIST_N_PER_M,
                  max_force_n: float = ASSIST_MAX_FORCE_N) -> Spring:
    """The assist spring (stiffness `k_n_per_m`, capped at `max_force_n`) to `goal_m` [m]:
    with the hand's position `hand_m` [m] at servo time `t_s` [s], its reference ramps from
    the hand to the goal at ASSIST_SPEED_M_S."""
    if hand_m is None:
        return Spring(goal_m, k_n_per_m, ASSIST_DAMPING_NS_PER_M,
                      max_force_n=max_force_n, dead_band_m=ASSIST_DEAD_BAND_M)
    start = np.asarray(hand_m, dtype=float).reshape(3)
    d = np.asarray(goal_m, dtype=float) - start
    dist = float(np.linalg.norm(d))
    if dist < 1e-4:
        return Spring(goal_m, k_n_per_m, ASSIST_DAMPING_NS_PER_M,
                      max_force_n=max_force_n, dead_band_m=ASSIST_DEAD_BAND_M)
    return Spring(as_point(start), k_n_per_m, ASSIST_DAMPING_NS_PER_M,
                  target_velocity=as_point(d / dist * ASSIST_SPEED_M_S), t_ref_s=t_s,
                  max_force_n=max_force_n, move_duration_s=dist / ASSIST_SPEED_M_S,
                  dead_band_m=ASSIST_DEAD_BAND_M)


def ideal_path(request: FieldRequest, hand_m: np.ndarray | None
               ) -> tuple[tuple[float, float, float], tuple[float, float, float]] | None:
    """The path the hand should follow now: the task's guide, else the straight line from
    the hand (where it was when the goal was set) to the goal; None without either."""
    if request.guide is not None:
        return request.guide
    if request.goal_m is None or hand_m is None:
        return None
    a = as_point(hand_m)
    if float(np.linalg.norm(np.subtract(request.goal_m, a))) < 1e-3:
        return None
    return a, request.goal_m


def build_task_field(mode: str, request: FieldRequest, max_stiffness_n_per_m: float,
                     arm_support: float = 1.0, hand_m: np.ndarray | None = None,
                     t_s: float = 0.0, resist_kind: str = "viscous",
                     gains: Gains = DEFAULT_GAINS) -> Field:
    """The device field for a task's request under `mode` (see module docstring).

    `max_stiffness_n_per_m` is the robot's stable limit; `arm_support` the fraction of the
    arm's weight the robot carries (0..1; the device's own weight is always compensated);
    `hand_m` and `t_s` the hand's position [m] and servo time [s] now, where the assist's
    moving reference starts (without them the assist pulls straight to the goal);
    `gains` the therapist's gains (stiffnesses capped at the walls' stiffness).
    """
    check_mode(mode)
    if resist_kind not in RESIST_KINDS:
        raise ValueError(f"unknown resist kind {resist_kind!r}; valid kinds: "
                         f"{', '.join(RESIST_KINDS)}")
    if not 0.0 <= arm_support <= 1.0:
        raise ValueError(f"arm support must be 0..1 (0–100 %), got {arm_support}")
    if not max_stiffness_n_per_m > 0:
        raise ValueError(f"max_stiffness_n_per_m must be > 0, got {max_stiffness_n_per_m}")
    k_wall = min(WALL_N_PER_M, WALL_FRACTION * max_stiffness_n_per_m)
    k_guide = min(gains.channel_n_per_m, k_wall)
    field: Field = GravityCompensation(device=1.0, arm=arm_support)
    field = field + BoxWall(request.area.lower, request.area.upper, k_wall,
                            WALL_DAMPING_NS_PER_M)
    if request.surface is not None:
        point, normal = request.surface
        field = field + PlaneWall(point, normal, k_wall, WALL_DAMPING_NS_PER_M)
    if request.viscous_ns_per_m > 0:
        field = field + Damper(request.viscous_ns_per_m)
    if mode == "assist":
        if request.guide is not None:
            a, b = request.guide
            field = field + Channel(a, b, k_guide, WALL_DAMPING_NS_PER_M,
                                    GUIDE_HALF_WIDTH_M, GUIDE_MAX_FORCE_N)
        if request.goal_m is not None:
            field = field + assist_spring(request.goal_m, hand_m, t_s,
                                          min(gains.assist_n_per_m, k_wall),
                                          gains.assist_max_force_n)
    elif mode == "resist":
        if resist_kind == "viscous":
            field = field + Damper(gains.resist_damping_ns_per_m)
        elif resist_kind == "elastic" and hand_m is not None:
            field = field + Spring(as_point(hand_m), min(gains.resist_elastic_n_per_m, k_wall),
                                   max_force_n=RESIST_MAX_FORCE_N)
        elif resist_kind == "weight":
            field = field + ConstantForce((0.0, 0.0, -gains.resist_weight_kg * GRAVITY_M_S2))
    elif mode in ("channel", "error_aug"):
        path = ideal_path(request, hand_m)
        if path is not None:
            a, b = path
            if mode == "channel":
                field = field + Channel(a, b, k_guide, WALL_DAMPING_NS_PER_M,
                                        GUIDE_HALF_WIDTH_M, GUIDE_MAX_FORCE_N)
            else:
                field = field + ErrorAugmentation(a, b, EA_GAIN_N_PER_M, EA_MAX_FORCE_N,
                                                  EA_DEAD_BAND_M, EA_MAX_ERROR_M)
    return field
