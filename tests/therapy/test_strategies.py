"""The games' assistance strategies build passive fields within the robot's limits."""

from __future__ import annotations

import numpy as np
import pytest

from device.fields import (
    BoxWall,
    Channel,
    ConstantForce,
    Damper,
    ErrorAugmentation,
    GravityCompensation,
    PlaneWall,
    Spring,
    as_field_set,
    check_stiffness,
)
from device.robots import KNOWN_ROBOTS, load_robot
from therapy import strategies
from therapy.strategies import FieldRequest, as_point, build_task_field
from therapy.workspace import default_workspace


@pytest.mark.parametrize("name", KNOWN_ROBOTS)
def test_every_mode_respects_the_robot_stiffness_limit(name: str) -> None:
    rob = load_robot(name)
    ws = default_workspace(rob)
    req = FieldRequest(ws, as_point(ws.centre), surface=(as_point(ws.centre), (0, 0, 1)),
                       guide=(as_point(ws.lower), as_point(ws.upper)), viscous_ns_per_m=8.0)
    for mode in strategies.ASSIST_MODES:
        fs = as_field_set(build_task_field(mode, req, rob.max_stiffness_n_per_m))
        check_stiffness(fs, rob.max_stiffness_n_per_m, name)  # raises if any is too stiff


def test_modes_add_what_they_promise() -> None:
    rob = load_robot("rehab3d")
    ws = default_workspace(rob)
    goal = as_point(ws.centre + 0.1)
    req = FieldRequest(ws, goal)
    kinds = {m: [type(f) for f in as_field_set(build_task_field(m, req, 1500.0)).fields]
             for m in strategies.ASSIST_MODES}
    assert Spring not in kinds["off"] and Damper not in kinds["off"]
    assert BoxWall in kinds["off"]  # the play area's walls are always there
    spring = next(f for f in as_field_set(build_task_field("assist", req, 1500.0)).fields
                  if isinstance(f, Spring))
    assert spring.target == goal and spring.max_force_n == strategies.ASSIST_MAX_FORCE_N
    # within the 1 cm dead band the spring is silent; 10 cm off it pulls back with
    # k·(d − 1 cm) = 13.5 N
    assert np.allclose(spring.force(goal, (0, 0, 0), 0.0), 0.0)
    assert np.allclose(spring.force((goal[0] - 0.009, goal[1], goal[2]), (0.1, 0, 0), 0.0),
                       0.0)
    f = spring.force((goal[0] - 0.1, goal[1], goal[2]), (0, 0, 0), 0.0)
    assert f[0] == pytest.approx(strategies.ASSIST_N_PER_M * (0.1 - 0.01))
    assert Damper in kinds["resist"] and Spring not in kinds["resist"]


def test_surface_and_walls_push_out_only() -> None:
    ws = default_workspace(load_robot("rehab3d"))
    req = FieldRequest(ws, None, surface=((0, 0, -0.05), (0, 0, 1)))
    fs = as_field_set(build_task_field("off", req, 1500.0))
    wall = next(f for f in fs.fields if isinstance(f, PlaneWall))
    assert wall.force((0, 0.6, -0.06), (0, 0, 0), 0.0)[2] > 0  # 1 cm into the surface
    assert wall.force((0, 0.6, -0.04), (0, 0, 0), 0.0) == (0.0, 0.0, 0.0)


def test_bad_mode_names_the_valid_ones() -> None:
    ws = default_workspace(load_robot("rehab3d"))
    with pytest.raises(ValueError, match="valid modes: off, assist, resist, channel"):
        build_task_field("help", FieldRequest(ws), 1500.0)


def _only(fs, kind):
    items = [f for f in as_field_set(fs).fields if isinstance(f, kind)]
    assert len(items) == 1, [type(f).__name__ for f in as_field_set(fs).fields]
    return items[0]


def test_resist_kinds_force_laws() -> None:
    ws = default_workspace(load_robot("rehab3d"))
    start = ws.centre
    req = FieldRequest(ws, as_point(start + np.array([0.2, 0.0, 0.0])))
    visc = _only(build_task_field("resist", req, 1500.0, hand_m=start), Damper)
    assert visc.force(tuple(start), (0.2, 0.0, 0.0), 0.0) == pytest.approx((-3.0, 0, 0))
    el = _only(build_task_field("resist", req, 1500.0, hand_m=start, resist_kind="elastic"),
               Spring)
    # 10 cm away from where the movement started: 60 N/m · 0.1 m = 6 N back
    x = start + np.array([0.1, 0.0, 0.0])
    assert el.force(tuple(x), (0, 0, 0), 0.0) == pytest.approx((-6.0, 0.0, 0.0))
    x = start + np.array([0.5, 0.0, 0.0])  # far: capped at 15 N
    assert el.force(tuple(x), (0, 0, 0), 0.0) == pytest.approx((-15.0, 0.0, 0.0))
    w = _only(build_task_field("resist", req, 1500.0, resist_kind="weight"), ConstantForce)
    assert w.force((0, 0, 0), (0, 0, 0), 0.0) == pytest.approx((0.0, 0.0, -0.5 * 9.81))
    with pytest.raises(ValueError, match="valid kinds: viscous, elastic, weight"):
        build_task_field("resist", req, 1500.0, resist_kind="rubber")


def test_channel_and_error_augmentation_around_the_ideal_path() -> None:
    ws = default_workspace(load_robot("rehab3d"))
    start = ws.centre
    goal = start + np.array([0.2, 0.0, 0.0])
    req = FieldRequest(ws, as_point(goal))
    ch = _only(build_task_field("channel", req, 1500.0, hand_m=start), Channel)
    mid = start + np.array([0.1, 0.0, 0.0])
    assert ch.force(tuple(mid), (0, 0, 0), 0.0) == pytest.approx((0.0, 0.0, 0.0))  # free
    off = mid + np.array([0.0, 0.03, 0.0])  # 3 cm across: 400 N/m · (3 − 1) cm = 8 N
    assert ch.force(tuple(off), (0, 0, 0), 0.0) == pytest.approx((0.0, -8.0, 0.0))
    ea = _only(build_task_field("error_aug", req, 1500.0, hand_m=start), ErrorAugmentation)
    assert ea.force(tuple(mid), (0, 0, 0), 0.0) == pytest.approx((0.0, 0.0, 0.0))
    off = mid + np.array([0.0, 0.02, 0.0])  # amplified: 100 N/m · (2 − 0.5) cm = 1.5 N
    assert ea.force(tuple(off), (0, 0, 0), 0.0) == pytest.approx((0.0, 1.5, 0.0))
    far = mid + np.array([0.0, 0.30, 0.0])  # bounded: saturates at 100·(4 − 0.5) cm
    assert ea.force(tuple(far), (0, 0, 0), 0.0) == pytest.approx((0.0, 3.5, 0.0))
    # the task's own guide takes precedence over the straight line
    guide = (as_point(start), as_point(start + np.array([0.0, 0.1, 0.0])))
    ch = _only(build_task_field("channel", FieldRequest(ws, as_point(goal), guide=guide),
                                1500.0, hand_m=start), Channel)
    assert ch.end == guide[1]


def test_arm_weight_support_is_a_percentage() -> None:
    ws = default_workspace(load_robot("rehab3d"))
    g = _only(build_task_field("off", FieldRequest(ws), 1500.0, arm_support=0.4),
              GravityCompensation)
    assert (g.device, g.arm) == (1.0, 0.4)
    with pytest.raises(ValueError, match="arm support must be 0..1"):
        build_task_field("off", FieldRequest(ws), 1500.0, arm_support=1.2)


def test_therapist_gains_set_the_force_laws_and_stay_capped() -> None:
    rob = load_robot("wrex5")  # k_wall = min(800, 0.6 * 1200) = 720 N/m
    ws = default_workspace(rob)
    start = ws.centre
    goal = start + np.array([0.1, 0.0, 0.0])
    req = FieldRequest(ws, as_point(goal), guide=(as_point(start), as_point(goal)))
    g = strategies.Gains(assist_n_per_m=300.0, assist_max_force_n=10.0,
                         resist_damping_ns_per_m=30.0, resist_elastic_n_per_m=2000.0,
                         resist_weight_kg=1.5, channel_n_per_m=5000.0)
    k = rob.max_stiffness_n_per_m
    sp = _only(build_task_field("assist", req, k, gains=g), Spring)
    # 2 cm short of the goal: (0.02 - 0.01 dead band) · 300 N/m = 3 N; far: capped 10 N
    x = goal - np.array([0.02, 0.0, 0.0])
    assert sp.force(tuple(x), (0, 0, 0), 0.0)[0] == pytest.approx(3.0)
    assert sp.force(tuple(goal - [0.5, 0, 0]), (0, 0, 0), 0.0)[0] == pytest.approx(10.0)
    d = _only(build_task_field("resist", req, k, hand_m=start, gains=g), Damper)
    assert d.force(tuple(start), (0.1, 0, 0), 0.0) == pytest.approx((-3.0, 0, 0))
    w = _only(build_task_field("resist", req, k, resist_kind="weight", gains=g), ConstantForce)
    assert w.force((0, 0, 0), (0, 0, 0), 0.0)[2] == pytest.approx(-1.5 * 9.81)
    for mode, kind in (("resist", "elastic"), ("channel", "viscous"), ("assist", "viscous")):
        fs = as_field_set(build_task_field(mode, req, k, hand_m=start, resist_kind=kind,
                                           gains=g))
        check_stiffness(fs, k, "wrex5")  # 2000 and 5000 N/m were capped at 720 N/m
    with pytest.raises(ValueError, match="assist_n_per_m must be a finite number >= 0"):
        strategies.Gains(assist_n_per_m=float("nan"))
