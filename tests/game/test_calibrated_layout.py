"""Tasks laid out in a calibrated workspace (issue 5): every goal a task emits lies inside
the layout box of a severe patient's calibration on every robot, each task's scene fits
in its scene even in the smallest boxes, a recorded calibration is used automatically
by headless sessions on its robot, and the severe virtual patient does at least as well
in its calibrated layout as in the robot's nominal one."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

import game.session as session_mod
from device.robots import load_robot
from game.session import run_headless_session
from game.tasks import TASKS, make_task
from game.tasks.base import FRAME_S
from tests.game.tasks.scripted import hand
from therapy.calibration import (
    CalibrationResult,
    run_headless_calibration,
    save_calibration,
    scale_layout_workspace,
)
from therapy.records import Records
from therapy.workspace import MIN_EDGE_M, Workspace, default_workspace

ROBOTS = ("rehab3d", "exo5", "wrex5")
#: a goal may lie this far outside the layout box [m] (rounding only)
EPS_M = 1e-6


@cache
def _severe(robot: str, seed: int = 0) -> CalibrationResult:
    return run_headless_calibration(robot, "severe", seed)


@cache
def _layout(robot: str, seed: int = 0) -> Workspace:
    return scale_layout_workspace(_severe(robot, seed),
                                  bounds=default_workspace(load_robot(robot)))


def _goals_of_session(monkeypatch, game: str, robot: str, ws: Workspace, level: int,
                      patient: str = "severe", duration_s: float = 20.0
                      ) -> tuple[dict, np.ndarray]:
    """Play a headless session in `ws`; returns its result and every goal position the
    task handed out (one row per frame that had a goal)."""
    goals: list[np.ndarray] = []

    def recording_make_task(name, workspace, **kwargs):
        task = make_task(name, workspace, **kwargs)
        inner = task.goal

        def goal():
            g = inner()
            if g is not None:
                goals.append(np.array(g.position_m, dtype=float))
            return g

        task.goal = goal
        return task

    monkeypatch.setattr(session_mod, "make_task", recording_make_task)
    out = run_headless_session(game, robot, patient, duration_s=duration_s, seed=0,
                               level=level, workspace=ws)
    return out, np.array(goals).reshape(-1, 3)


@pytest.mark.parametrize("robot", ROBOTS)
def test_severe_calibration_gives_a_small_layout_inside_the_nominal_box(robot: str) -> None:
    nominal = default_workspace(load_robot(robot))
    cal = _severe(robot)
    lay = _layout(robot)
    assert cal.complete
    assert nominal.contains(lay.lower, 1e-9) and nominal.contains(lay.upper, 1e-9)
    assert np.prod(lay.size) < 0.5 * np.prod(nominal.size)
    assert np.all(lay.size >= MIN_EDGE_M - 1e-12)


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("game", list(TASKS))
def test_every_goal_lies_inside_the_severe_patients_layout_box(monkeypatch, game: str,
                                                              robot: str) -> None:
    lay = _layout(robot)
    for level in (1, 5):  # the narrowest and the widest spread
        out, goals = _goals_of_session(monkeypatch, game, robot, lay, level)
        assert out["layout"] == "custom"
        assert out["layout_box"]["lower"] == pytest.approx(lay.lower.tolist(), abs=1e-6)
        assert len(goals) > 0 and len(out["trials"]) >= 1
        below = np.max(lay.lower - goals)
        above = np.max(goals - lay.upper)
        assert below <= EPS_M and above <= EPS_M, (game, robot, level, below, above)


def _small_boxes() -> dict[str, Workspace]:
    c = default_workspace(load_robot("rehab3d")).centre
    e = MIN_EDGE_M * (1 + 1e-6)
    return {"cube": Workspace(c - 0.5 * e, c + 0.5 * e),
            "flat": Workspace(c - [0.15, 0.15, 0.5 * e], c + [0.15, 0.15, 0.5 * e]),
            "thin": Workspace(c - [0.15, 0.5 * e, 0.15], c + [0.15, 0.5 * e, 0.15]),
            "narrow": Workspace(c - [0.5 * e, 0.15, 0.15], c + [0.5 * e, 0.15, 0.15])}


def _scene_points(task) -> list[tuple[str, float, float]]:
    """The task's placed things as (what, scene x, scene y)."""
    name = task.name
    pts: list[tuple[str, float, float]] = []
    if name == "shelves":
        pts += [("item", *it.home) for it in task.items]
        bx0, bx1, by0, by1 = task.basket
        pts += [("basket", bx0, by0), ("basket", bx1, by1)]
    elif name == "stove":
        pts += [("dirt", p.x_m, p.y_m) for p in task.patches]
    elif name == "eating":
        pts += [("plate", task.plate_x[0], task.plate_y),
                ("plate", task.plate_x[1] + 0.02, task.plate_y),
                ("holder", task.holder_x[0], task.plate_y),
                ("spoon", *task.holder_hand), ("food", *task.dip_hand),
                ("mouth", *task.mouth_hand)]
    elif name == "armwash":
        pts += [("arm", x, y) for x, y in task.arm_scene]
    elif name == "eggs":
        pts += [("egg", *home) for home, _ in task.slots]
        pts += [("pan", task.pan_x[0], task.pan_bottom_y), ("pan", task.pan_x[1], task.rim_y),
                ("carton", task.carton_x[0], task.table_y),
                ("carton", task.carton_x[1], task.table_y)]
    return pts


@pytest.mark.parametrize("game", list(TASKS))
def test_each_task_fits_its_scene_and_plays_in_the_smallest_boxes(game: str) -> None:
    for box_name, ws in _small_boxes().items():
        for level in (1, 3, 5):
            task = make_task(game, ws, level=level, duration_s=5.0,
                             rng=np.random.default_rng(level))
            w, h = task.scene_size_m
            for what, x, y in _scene_points(task):
                assert -1e-9 <= x <= w + 1e-9 and 0.0 < y <= h + 1e-9, \
                    (game, box_name, level, what, x, y)
            g = task.goal()
            assert g is not None and ws.contains(g.position_m, EPS_M)
            # a still hand at the first goal: frames run, goals stay in the box
            while not task.done:
                task.update(FRAME_S, hand(task.t, g.position_m, 0.0))
                g2 = task.goal()
                if g2 is not None:
                    assert ws.contains(g2.position_m, EPS_M), (game, box_name, level)
            assert len(task.trials) >= 1


def test_a_recorded_calibration_lays_out_later_sessions_on_its_robot(tmp_path) -> None:
    db = tmp_path / "records.sqlite3"
    cal = _severe("rehab3d")
    with Records(db) as rec:
        rec.ensure_patient("virtual-severe")
        sid, cid = save_calibration(rec, "virtual-severe", cal, "rehab3d",
                                    load_robot("rehab3d").joint_names)
    lay = _layout("rehab3d")
    out = run_headless_session("shelves", "rehab3d", "severe", duration_s=2.0, db_path=db)
    assert out["layout"] == "calibrated" and out["calibration_id"] == cid
    assert out["layout_box"]["lower"] == pytest.approx(lay.lower.tolist(), abs=1e-6)
    assert out["layout_box"]["upper"] == pytest.approx(lay.upper.tolist(), abs=1e-6)
    with Records(db) as rec:
        params = rec.get_session(out["db_session_id"])["params"]
        assert params["layout"] == "calibrated" and params["calibration_id"] == cid
        assert params["layout_box"] == out["layout_box"]
        assert rec.get_session(sid)["mode"] == "calibration"
    # another robot has no calibration of this patient: its nominal box
    out = run_headless_session("shelves", "wrex5", "severe", duration_s=2.0, db_path=db)
    nominal = default_workspace(load_robot("wrex5"))
    assert out["layout"] == "default" and "calibration_id" not in out
    assert out["layout_box"]["upper"] == pytest.approx(nominal.upper.tolist(), abs=1e-6)
    # another patient id has none either; an explicit workspace wins over the record
    out = run_headless_session("shelves", "rehab3d", "severe", duration_s=2.0, db_path=db,
                               record_as="someone-else")
    assert out["layout"] == "default"
    box = Workspace(lay.lower, lay.lower + 0.1)
    out = run_headless_session("shelves", "rehab3d", "severe", duration_s=2.0, db_path=db,
                               workspace=box)
    assert out["layout"] == "custom" and "calibration_id" not in out
    assert out["layout_box"]["upper"] == pytest.approx(box.upper.tolist(), abs=1e-6)
    out = run_headless_session("shelves", "rehab3d", "severe", duration_s=2.0)
    assert out["layout"] == "default"
    with pytest.raises(ValueError, match="Workspace"):
        run_headless_session("shelves", "rehab3d", "severe", duration_s=2.0,
                             workspace=(lay.lower, lay.upper))


#: successes of the severe patient, 60 s, level 1, no assist, rehab3d, seeds 0, 1, 2:
#: shelves default 4, 5, 5 → calibrated 5, 5, 5; eating default 2, 3, 2 → calibrated
#: 7, 8, 8 (measured). Asserted: shelves never worse, eating at least 3 more per seed.
MARGIN = {"shelves": 0, "eating": 3}


@pytest.mark.parametrize("seed", (0, 1, 2))
@pytest.mark.parametrize("game", list(MARGIN))
def test_the_severe_patient_does_at_least_as_well_in_its_calibrated_layout(
        tmp_path, game: str, seed: int) -> None:
    db = tmp_path / "records.sqlite3"
    with Records(db) as rec:
        rec.ensure_patient("virtual-severe")
        save_calibration(rec, "virtual-severe", _severe("rehab3d", seed), "rehab3d",
                         load_robot("rehab3d").joint_names)
    default = run_headless_session(game, "rehab3d", "severe", duration_s=60.0, seed=seed)
    calibrated = run_headless_session(game, "rehab3d", "severe", duration_s=60.0,
                                      seed=seed, db_path=db)
    assert default["layout"] == "default" and calibrated["layout"] == "calibrated"
    assert calibrated["successes"] >= default["successes"] + MARGIN[game], \
        (game, seed, default["successes"], calibrated["successes"])


def _zones_device_m(task) -> dict[str, float]:
    """The smallest device half-extent [m] of each capture zone of `task`."""
    gx, gy = task.map.scene_gain()
    g = max(gx, gy)
    depth = float(task.workspace.size[task.map.axes[2]])
    name = task.name
    if name == "shelves":
        return {"capture": task.capture_m / g, "depth": task.depth_tol * depth,
                "basket x": task.basket_zone_m[0] / gx, "basket y": task.basket_zone_m[1] / gy}
    if name == "eggs":
        return {"capture": task.capture_m / g, "depth": task.depth_tol * depth,
                "rim": task.rim_zone_m / gx}
    if name == "stove":
        return {"patch": task.patch_radius_m / g}
    if name == "armwash":
        return {"on arm": (min(task.half_width_at(0.0), task.half_width_at(task.length_m))
                           + task.lateral_tol_m) / g}
    return {"mouth": min(task.mouth_axes_m[0] / gx, task.mouth_axes_m[1] / gy),
            "grasp": min(task.grasp_axes_m[0] / gx, task.grasp_axes_m[1] / gy),
            "food": min(task.food_half_m / gx, task.food_h_m / gy)}


@pytest.mark.parametrize("game", list(TASKS))
def test_capture_zones_span_at_least_2_cm_of_device_travel_in_small_boxes(game: str) -> None:
    boxes = dict(_small_boxes())
    boxes.update({f"severe-{r}": _layout(r) for r in ROBOTS})
    for box_name, ws in boxes.items():
        for level in (1, 5):
            task = make_task(game, ws, level=level, duration_s=5.0,
                             rng=np.random.default_rng(0))
            for zone, m in _zones_device_m(task).items():
                assert m >= 0.020 - 1e-9, (game, box_name, level, zone, m)
