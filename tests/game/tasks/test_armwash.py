"""Arm washing: layout per level, wiping in contact and on the arm only, the stroke's
success rule, goals and field requests (surface, guide along the current segment), water,
the clean end, rendering, and headless sessions with the virtual patient (moderate alone;
severe with and without assist; the assist channel keeping strokes closer to the arm)."""

from __future__ import annotations

import functools
import math
import time

import numpy as np
import pygame
import pymunk
import pytest

from device.fields import Channel, PlaneWall, Spring
from device.robots import load_robot
from game.render import armwash as render
from game.session import run_headless_session
from game.tasks import make_task
from game.tasks.armwash import (
    CONTACT_M,
    MAX_DROPLETS,
    POINTS,
    PRESS_M,
    SURFACE_UNIT,
    ArmWashTask,
)
from game.tasks.base import FRAME_S
from tests.game.tasks.scripted import hand
from therapy.strategies import build_task_field
from therapy.workspace import default_workspace

#: scripted sponge speed along the arm [device m/s]
SPEED_M_S = 0.15


@functools.cache
def _workspace(robot: str = "rehab3d"):
    return default_workspace(load_robot(robot))


def _task(level: int = 1, duration_s: float = 60.0, robot: str = "rehab3d") -> ArmWashTask:
    task = make_task("armwash", _workspace(robot), level=level, duration_s=duration_s,
                     rng=np.random.default_rng(0))
    assert isinstance(task, ArmWashTask)
    return task


def _feed(task: ArmWashTask, points: list[np.ndarray]) -> list[str]:
    """Update the task once per point (one frame each); the kinds of the events."""
    kinds: list[str] = []
    prev = None
    for p in points:
        v = np.zeros(3) if prev is None else (p - prev) / FRAME_S
        kinds += [e.kind for e in task.update(FRAME_S, hand(task.t + FRAME_S, p, 0.0, v))]
        prev = p
    return kinds


def _hold(p: np.ndarray, frames: int) -> list[np.ndarray]:
    return [np.array(p, dtype=float)] * frames


def _outer_normal(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """In-plane unit normal of the device segment a→b on its +y side (the bend's outside)."""
    u = (b - a)[:2] / np.linalg.norm((b - a)[:2])
    n = np.array([u[1], -u[0], 0.0])
    return n if n[1] > 0 else -n


def _stroke(task: ArmWashTask, z: float, s0: float = 0.0, s1: float = 1.0,
            lateral_m: float = 0.0, speed_m_s: float = SPEED_M_S) -> list[np.ndarray]:
    """Device points along the arm's midline from fraction s0 to s1 of its device length
    at height z [m], moving at speed_m_s, offset `lateral_m` [m] to the outer side."""
    w, e, s = task.arm_device
    legs = [(w, e), (e, s)]
    lengths = [float(np.linalg.norm((b - a)[:2])) for a, b in legs]
    total = sum(lengths)
    out = []
    n = max(2, int(abs(s1 - s0) * total / (speed_m_s * FRAME_S)))
    for d in np.linspace(s0 * total, s1 * total, n):
        leg = 0 if d <= lengths[0] else 1
        a, b = legs[leg]
        f = (d - (0.0 if leg == 0 else lengths[0])) / lengths[leg]
        p = a + f * (b - a) + lateral_m * _outer_normal(a, b)
        p[2] = z
        out.append(p)
    return out


def _at_wrist(task: ArmWashTask, z: float) -> np.ndarray:
    p = task.arm_device[0].copy()
    p[2] = z
    return p


def _start(task: ArmWashTask, z: float) -> list[str]:
    """Put the sponge at the wrist at height z until the stroke proper starts."""
    kinds = _feed(task, _hold(_at_wrist(task, z), 3))
    assert "wrist" in kinds and task.phase == "stroke"
    return kinds


def _z_pressed(task: ArmWashTask) -> float:
    return task.surface_z_m - 0.002  # resting 2 mm into the skin


# ------------------------------------------------------------------------ layout
def test_layout_per_level_spreads_out_narrows_and_speeds_up() -> None:
    ws = _workspace()
    lengths, tols, lateral = [], [], []
    for level in range(1, 6):
        task = _task(level)
        units = [ws.to_unit(p)[:2] for p in task.arm_device]
        lo, hi = (0.2, 0.8) if level == 1 else (0.08, 0.92)
        assert all(lo - 1e-9 <= u <= hi + 1e-9 for p in units for u in p), (level, units)
        lengths.append(task.length_m)
        tols.append(task.tolerance_m)
        lateral.append(task.lateral_tol_m)
        # the skin surface and the pressed waypoints, in device z
        zr = ws.size[2]
        assert task.surface_z_m == pytest.approx(ws.lower[2] + SURFACE_UNIT * zr)
        assert all(p[2] == pytest.approx(task.surface_z_m - PRESS_M) for p in task.arm_device)
        # the shoulder end is towards the patient's other side: left of and nearer than
        # the wrist
        wrist, shoulder = task.arm_scene[0], task.arm_scene[2]
        assert shoulder[0] < wrist[0] and shoulder[1] < wrist[1]
    assert all(b > a for a, b in zip(lengths, lengths[1:], strict=False))
    assert all(b < a for a, b in zip(tols, tols[1:], strict=False))
    assert all(b < a for a, b in zip(lateral, lateral[1:], strict=False))
    assert ArmWashTask.trial_time_s == (20.0, 18.0, 16.0, 14.0, 12.0)
    assert lengths[-1] > 1.4 * lengths[0]
    # level 5 is the more diagonal arm: its wrist-to-shoulder chord is steeper
    t1, t5 = _task(1), _task(5)
    slope = [abs((t.arm_scene[0][1] - t.arm_scene[2][1]) / (t.arm_scene[0][0]
                                                            - t.arm_scene[2][0]))
             for t in (t1, t5)]
    assert slope[1] > slope[0]


def test_invalid_level_is_an_error() -> None:
    with pytest.raises(ValueError, match="level"):
        _task(level=6)


# ------------------------------------------------------------------------ wiping
def test_stroke_along_the_arm_in_contact_succeeds() -> None:
    task = _task()
    z = _z_pressed(task)
    # the first trial is open from the start, with the return to the wrist
    assert task.log[-1].kind == "trial_start" and task.phase == "return"
    assert task.goal().position_m == pytest.approx(task.arm_device[0])
    _start(task, z)
    kinds = _feed(task, _stroke(task, z))
    assert "waypoint" in kinds and "trial_end" in kinds
    assert kinds[-1] == "trial_start"  # the next trial opened at once
    result = task.trials[-1]
    n = len(task.washed)
    assert result.success, result.outcome
    assert result.extra["washed_fraction"] == 1.0
    assert result.extra["max_off_arm_mm"] < 1.0
    # the stroke took its length at the scripted speed
    length = sum(float(np.linalg.norm((b - a)[:2]))
                 for a, b in zip(task.arm_device[:-1], task.arm_device[1:], strict=True))
    assert result.extra["stroke_time_s"] == pytest.approx(
        (1.0 - task.along_tol_m / task.length_m) * length / SPEED_M_S, rel=0.05)
    assert result.points == POINTS + n and task.score == POINTS + n
    # the next trial starts with the return to the wrist
    assert task.phase == "return"
    assert task.goal().position_m == pytest.approx(task.arm_device[0])


def test_the_same_stroke_lifted_above_the_skin_washes_nothing() -> None:
    task = _task()
    z = task.surface_z_m + CONTACT_M + 0.005  # 15 mm above the skin
    # precondition: hovering there is within the goal's tolerance of the wrist
    assert np.linalg.norm(_at_wrist(task, z) - task.arm_device[0]) < task.tolerance_m
    _start(task, z)
    _feed(task, _stroke(task, z))
    assert not task.in_contact
    assert sum(task.washed) == 0 and task.progress_s == 0.0
    assert task.phase == "stroke" and not task.trials  # never reached the shoulder
    _feed(task, _hold(_stroke(task, z)[-1], int(task.trial_limit_s / FRAME_S)))
    result = task.trials[-1]
    assert not result.success and result.outcome == "trial time limit"
    assert result.extra["washed_fraction"] == 0.0 and result.points == 0


def test_leaving_the_arm_stops_progress() -> None:
    task = _task()
    z = _z_pressed(task)
    _start(task, z)
    _feed(task, _stroke(task, z, 0.0, 0.3))
    reached = task.progress_s
    assert reached > 0.25 * task.length_m
    # sideways off the skin (well beyond half the width + the tolerance), then on
    # parallel to the arm all the way to the shoulder's level
    off_m = task.map.device_length(task.half_width_at(task.length_m)
                                   + task.lateral_tol_m + 0.05)
    _feed(task, _stroke(task, z, 0.3, 0.3, off_m))
    assert not task.on_arm
    _feed(task, _stroke(task, z, 0.3, 1.0, off_m))
    assert task.in_contact and not task.on_arm
    assert task.progress_s == pytest.approx(reached)
    assert task.washed_fraction < 0.45
    assert not task.trials and task.phase == "stroke"
    assert task.max_off_arm_m * 1000.0 == pytest.approx(1000.0 * off_m, rel=0.05)


def test_a_gap_in_the_wiping_fails_at_the_shoulder() -> None:
    task = _task()
    z = _z_pressed(task)
    _start(task, z)
    _feed(task, _stroke(task, z, 0.0, 0.35))
    _feed(task, _stroke(task, z + 0.03, 0.35, 0.65))  # lifted over the middle
    _feed(task, _stroke(task, z, 0.65, 1.0))
    result = task.trials[-1]
    assert not result.success and result.outcome.startswith("reached the shoulder")
    assert 0.55 < result.extra["washed_fraction"] < 0.9
    assert result.points == 0 and task.score == 0


def test_trial_time_limit_fails_and_returns_to_the_wrist() -> None:
    task = _task(level=3)
    z = _z_pressed(task)
    _start(task, z)
    key = task.goal().key
    frames = int(math.ceil(task.trial_limit_s / FRAME_S)) + 1
    kinds = _feed(task, _hold(_stroke(task, z, 0.0, 0.2)[-1], frames))
    assert "trial_end" in kinds
    result = task.trials[-1]
    assert not result.success and result.outcome == "trial time limit"
    assert result.duration_s == pytest.approx(16.0, abs=2 * FRAME_S)
    assert result.extra["stroke_time_s"] == pytest.approx(16.0 - FRAME_S, abs=2 * FRAME_S)
    assert 0.0 < result.extra["washed_fraction"] < 0.4
    assert task.phase == "return" and task.goal().key != key


def test_a_return_that_never_reaches_the_wrist_fails_the_trial() -> None:
    task = _task()
    away = task.workspace.centre.copy()  # the hand rests in the middle, in the air
    _feed(task, _hold(away, int(task.trial_limit_s / FRAME_S) + 2))
    assert len(task.trials) == 1
    result = task.trials[0]
    assert not result.success
    assert result.outcome == "the sponge did not reach the wrist in time"
    assert result.duration_s == pytest.approx(20.0, abs=2 * FRAME_S)
    assert math.isnan(result.extra["max_off_arm_mm"])
    assert result.to_dict()["extra"]["max_off_arm_mm"] is None  # JSON null
    assert task.phase == "return" and task.log[-1].kind == "trial_start"


# --------------------------------------------------------------- goal and field
def test_goals_and_requests_follow_the_arm() -> None:
    task = _task()
    z = _z_pressed(task)
    req = task.field_request()
    assert req.area is task.workspace and req.guide is None
    point, normal = req.surface
    assert normal == (0.0, 0.0, 1.0) and point[2] == pytest.approx(task.surface_z_m)
    g = task.goal()
    assert g.kind == "reach" and g.tolerance_m >= PRESS_M
    _start(task, z)
    wrist, elbow, shoulder = (tuple(float(v) for v in p) for p in task.arm_device)
    assert task.goal().position_m == pytest.approx(elbow)
    assert task.field_request().guide == (wrist, elbow)
    assert task.field_request().goal_m == pytest.approx(elbow)
    _feed(task, _stroke(task, z, 0.0, 0.6))
    assert task.waypoint == 2
    assert task.goal().position_m == pytest.approx(shoulder)
    assert task.field_request().goal_m == pytest.approx(shoulder)
    assert task.field_request().guide == (elbow, shoulder)
    # in assist mode the guide becomes a channel along the upper arm; off has none
    req = task.field_request()
    assist = build_task_field("assist", req, 1500.0)
    channels = [f for f in assist.fields if isinstance(f, Channel)]
    assert len(channels) == 1
    assert channels[0].start == elbow and channels[0].end == shoulder
    assert any(isinstance(f, Spring) for f in assist.fields)
    off = build_task_field("off", req, 1500.0)
    assert not any(isinstance(f, Channel | Spring) for f in off.fields)
    assert any(isinstance(f, PlaneWall) for f in off.fields)


# ------------------------------------------------------------------------- water
def test_water_is_emitted_capped_slowed_and_pushed_by_the_sponge() -> None:
    task = _task()
    z = _z_pressed(task)
    _start(task, z)
    counts = []
    # back and forth along the arm in contact, briskly (the return wipes water too)
    path = (_stroke(task, z, 0.0, 0.9, speed_m_s=0.3) + _stroke(task, z, 0.9, 0.1, speed_m_s=0.3)
            + _stroke(task, z, 0.1, 0.9, speed_m_s=0.3))
    for p in path:
        _feed(task, [p])
        counts.append(len(task.droplets))
    assert counts[len(path) // 3] > 15
    assert max(counts) == MAX_DROPLETS  # capped, oldest removed
    assert all(c <= MAX_DROPLETS for c in counts)
    assert all(d.body.body_type == pymunk.Body.DYNAMIC for d in task.droplets)
    assert task.sponge.body_type == pymunk.Body.KINEMATIC
    sx, sy, _ = task.hand_scene
    assert task.sponge.position.x == pytest.approx(sx, abs=1e-6)
    assert task.sponge.position.y == pytest.approx(sy, abs=1e-6)
    # the space's damping slows the droplets down
    rest = _stroke(task, z + 0.03, 0.9, 0.9)[0]
    _feed(task, _hold(rest, 2))
    v0 = np.mean([d.body.velocity.length for d in task.droplets])
    _feed(task, _hold(rest, 60))
    v1 = np.mean([d.body.velocity.length for d in task.droplets])
    assert v0 > 0.0 and v1 < 0.1 * v0


@pytest.mark.parametrize("lifted", [False, True])
def test_the_sponge_pushes_water_only_while_wiping(lifted: bool) -> None:
    task = _task()
    z = _z_pressed(task) + (0.03 if lifted else 0.0)
    _start(task, _z_pressed(task))
    path = _stroke(task, z, 0.05, 0.25)
    x, y, _ = task.map.to_scene(path[len(path) // 2])
    body = pymunk.Body(0.002, pymunk.moment_for_circle(0.002, 0, 0.012))
    body.position = (x, y)
    shape = pymunk.Circle(body, 0.012)
    task.space.add(body, shape)
    _feed(task, path)
    moved = (body.position - (x, y)).length
    if lifted:
        assert moved < 1e-6
    else:
        assert moved > 0.05  # scene m: swept along ahead of the sponge


# --------------------------------------------------------------------- the end
def test_ends_cleanly_at_its_duration() -> None:
    task = _task(duration_s=5.0)
    z = _z_pressed(task)
    _start(task, z)
    _feed(task, _hold(_stroke(task, z, 0.0, 0.1)[-1], int(5.0 / FRAME_S) + 5))
    assert task.done and task.log[-1].kind == "end"
    last = task.trials[-1]
    assert last.outcome == "session time up" and not last.success and last.points == 0
    assert 0.0 < last.extra["washed_fraction"] < 0.3  # the open stroke's own numbers
    assert task.t == pytest.approx(5.0, abs=FRAME_S)
    t = task.t
    assert task.update(FRAME_S, hand(t + 1.0, _at_wrist(task, z))) == []
    assert task.t == t and task.goal() is None and task.field_request().guide is None


def test_deterministic() -> None:
    def run() -> tuple:
        task = _task()
        z = _z_pressed(task)
        _start(task, z)
        _feed(task, _stroke(task, z))
        return (task.score, tuple(task.washed),
                tuple((round(d.body.position.x, 12), round(d.body.position.y, 12))
                      for d in task.droplets))

    assert run() == run()


def test_frame_cost_is_small() -> None:
    task = _task()
    z = _z_pressed(task)
    _start(task, z)
    cost = []
    for p in _stroke(task, z) * 1:
        c0 = time.thread_time()
        _feed(task, [p])
        cost.append(time.thread_time() - c0)
    assert float(np.median(cost)) < 1e-3  # [s] per frame, with water


# --------------------------------------------------------------------- drawing
def _snapshot(task: ArmWashTask) -> tuple:
    return (task.t, task.phase, task.waypoint, tuple(task.washed), task.progress_s,
            task.score, len(task.log), task.goal().key if task.goal() else None,
            task.field_request().key(), tuple(task.sponge.position),
            tuple(task.sponge.velocity),
            tuple((tuple(d.body.position), tuple(d.body.velocity)) for d in task.droplets))


def _count(surface: pygame.Surface, colour: tuple[int, int, int]) -> int:
    px = pygame.surfarray.array3d(surface)
    return int(np.all(px == np.array(colour), axis=2).sum())


@pytest.mark.parametrize("size", [(1280, 720), (1920, 1080), (800, 600)])
def test_draw_shows_washed_skin_and_does_not_change_the_task(size) -> None:
    pygame.init()
    surface = pygame.Surface(size)
    task = _task()
    task.draw(surface)  # before the first update too
    assert _count(surface, render.SKIN_DIRTY) > 0
    assert _count(surface, render.SKIN_CLEAN) == 0
    z = _z_pressed(task)
    _start(task, z)
    _feed(task, _stroke(task, z, 0.0, 0.5))
    before = _snapshot(task)
    render.draw(surface, task)
    assert _snapshot(task) == before
    half_clean, half_dirty = _count(surface, render.SKIN_CLEAN), _count(surface,
                                                                      render.SKIN_DIRTY)
    assert half_clean > 0 and half_dirty > 0
    assert _count(surface, render.SPONGE) > 0 and _count(surface, render.WATER) > 0
    _feed(task, _stroke(task, z, 0.5, 1.0))
    assert task.trials[-1].success
    task.draw(surface)
    assert _count(surface, render.SKIN_DIRTY) == 0
    assert _count(surface, render.SKIN_CLEAN) > half_clean


def test_cached_layers_draw_what_a_fresh_draw_draws() -> None:
    """The static layers are cached per task, arm, window size and washed cells: frames
    drawn while switching windows, tasks and washing equal frames drawn from empty caches."""
    pygame.init()

    def fresh(surface: pygame.Surface, task: ArmWashTask) -> bytes:
        kept = render._BASE[:], render._STATIC[:]
        render._BASE.clear()
        render._STATIC.clear()
        render.draw(surface, task)
        render._BASE[:], render._STATIC[:] = kept  # the run's caches stay warm
        return pygame.image.tobytes(surface, "RGB")

    big, small = pygame.Surface((1280, 720)), pygame.Surface((800, 600))
    a, b = _task(), _task(level=3)
    z = _z_pressed(a)
    _start(a, z)
    render.draw(big, a)
    for lo, hi in ((0.0, 0.3), (0.3, 0.6), (0.6, 1.0)):
        _feed(a, _stroke(a, z, lo, hi))  # washes cells of the task drawn last
        for surface, task in ((big, a), (small, a), (big, b), (small, b), (big, a)):
            render.draw(surface, task)
            cached = pygame.image.tobytes(surface, "RGB")
            assert cached == fresh(surface, task)
            render.draw(surface, task)  # from the caches just filled
            assert pygame.image.tobytes(surface, "RGB") == cached


# ------------------------------------------------------------- headless sessions
@functools.cache
def _session(robot: str, patient: str, assist: str, duration_s: float = 60.0,
             seed: int = 0) -> dict:
    return run_headless_session("armwash", robot, patient, assist, duration_s, seed=seed)


@pytest.mark.parametrize("robot", ["rehab3d", "exo5", "wrex5"])
def test_moderate_patient_succeeds_alone_at_level_1(robot: str) -> None:
    res = _session(robot, "moderate", "off")
    assert res["successes"] >= 4, [t["outcome"] for t in res["trials"]]
    assert not [e for e in res["events"] if e["type"] == "protective_stop"]
    assert res["events"][-1]["type"] == "end" and res["device_status"] == "ok"
    assert res["score"] >= res["successes"] * (POINTS + 10)


def test_severe_patient_needs_assist() -> None:
    off = _session("rehab3d", "severe", "off", 30.0)
    assist = _session("rehab3d", "severe", "assist", 30.0)
    assert assist["successes"] >= off["successes"] + 3
    assert sum(not t["success"] for t in off["trials"]) >= 2
    for res in (off, assist):
        assert not [e for e in res["events"] if e["type"] == "protective_stop"]


def test_assist_channel_keeps_strokes_closer_to_the_arm() -> None:
    def off_arm(res: dict) -> list[float]:
        return [t["extra"]["max_off_arm_mm"] for t in res["trials"]
                if "max_off_arm_mm" in t["extra"] and t["duration_s"] > 1.0]

    off = off_arm(_session("rehab3d", "moderate", "off"))
    assist = off_arm(_session("rehab3d", "moderate", "assist"))
    assert len(off) >= 5 and len(assist) >= 5
    assert float(np.median(assist)) < 0.7 * float(np.median(off)), (off, assist)
    assert max(assist) < max(off)
