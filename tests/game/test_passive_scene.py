"""The passive motion mode in the window, off-screen (SDL dummy driver): a short line
completes tick for tick like the headless run, Space stops the device, Esc ends to the
results with the passive result and closes the device, a refused request opens no device,
and the scene draws at 1280×720 and after resizes."""

from __future__ import annotations

import inspect

import numpy as np
import pygame
import pytest

from device.robots import load_robot
from device.servo import LockstepDriver
from device.sim import SimBackend
from game.app import App
from game.passive_scene import PassiveScene, passive_params
from game.scenes import Transition
from game.tasks.base import FRAME_S
from therapy.passive import (
    PassiveParams,
    PassiveRun,
    passive_patient,
    run_headless_passive,
    run_passive,
)

LINE = {"path": "line", "size_m": 0.1, "period_s": 4.0}
MAX_FRAMES = 60 * 20


def lockstep(robot: str, seed: int, safety=None) -> LockstepDriver:
    return LockstepDriver(SimBackend(load_robot(robot), seed=seed), safety).open()


@pytest.fixture()
def app(tmp_path):
    pygame.init()
    kw = {"db_path": tmp_path / "records.sqlite3"} \
        if "db_path" in inspect.signature(App).parameters else {}
    a = App(driver_factory=lockstep, surface=pygame.Surface((1280, 720)), sound=False, **kw)
    a.start()
    a.scenes.scenes["passive"] = PassiveScene(a)
    yield a
    if isinstance(a.scenes.current, PassiveScene):
        a.scenes.current.exit()
    if hasattr(a, "close"):
        a.close()
    else:
        pygame.quit()


def enter(app: App, payload: dict) -> PassiveScene:
    app.scenes.go(Transition("passive", payload))
    scene = app.scenes.current
    assert isinstance(scene, PassiveScene)
    return scene


def key(app: App, k: int) -> None:
    app.process(pygame.event.Event(pygame.KEYDOWN, {"key": k, "mod": 0, "unicode": ""}))


def run_to_end(app: App, scene: PassiveScene) -> int:
    frames = 0
    while not scene.run.done and frames < MAX_FRAMES:
        app.frame(FRAME_S)
        frames += 1
    return frames


def test_a_short_line_completes_like_the_headless_run(app: App) -> None:
    headless, ref = run_headless_passive(PassiveParams(**LINE), "rehab3d", "healthy", seed=0)
    scene = enter(app, {**LINE, "patient": "healthy"})
    assert scene.run.approaching and scene.run.state == "moving"
    frames = run_to_end(app, scene)
    run = scene.run
    assert run.done and run.state == "finished" and run.end_reason == "complete"
    assert run.completion_time_s == pytest.approx(headless["completion_time_s"], abs=FRAME_S)
    # the frames only batch the ticks: the run is the headless one, tick for tick
    res = run.result()
    assert res.completion_time_s == ref.completion_time_s
    assert res.events == ref.events and res.stops == ref.stops
    assert res.max_joint_error_deg == ref.max_joint_error_deg
    assert res.max_path_error_mm == ref.max_path_error_mm
    assert frames == int(np.ceil(res.sim_time_s / FRAME_S - 1e-6))  # 16/17 ticks a frame
    assert scene.driver.t == pytest.approx(res.sim_time_s, abs=1e-9)
    app.frame(FRAME_S)  # once done the device is no longer stepped
    assert scene.driver.t == pytest.approx(res.sim_time_s, abs=1e-9)


def test_an_injected_fault_ends_the_exercise_in_its_stop_as_headless(app: App) -> None:
    """`--inject nan-sensor@2.6` in the window's passive exercise (it was ignored there):
    the device stops on the tick of the injection, as the headless passive run, the run
    holds for the therapist (as after any device stop in the window), and the results get
    an "injected" event before the stop."""
    from device.faults import parse_inject
    from device.state import Reason

    headless, _ = run_headless_passive(PassiveParams(**LINE), "rehab3d", "healthy", seed=0,
                                       inject="nan-sensor@2.6")
    app.inject = parse_inject("nan-sensor@2.6")
    scene = enter(app, {**LINE, "patient": "healthy"})
    run_to_end(app, scene)
    assert scene.run.device_stopped and scene.run.completion_time_s is None
    assert scene.run.hand.events[-1].reason is Reason.SENSOR_NONFINITE
    assert scene.run.hand.events[-1].t == pytest.approx(2.6, abs=1e-9)
    assert headless["stop"]["after_injection_ms"] == 0
    events = scene.summary()["events"]
    kinds = [e["type"] for e in events]
    assert kinds.index("injected") < kinds.index("protective_stop")
    assert events[kinds.index("injected")]["t"] == pytest.approx(2.6, abs=1e-9)


def test_params_object_and_no_patient(app: App) -> None:
    scene = enter(app, {"passive_params": PassiveParams(**LINE), "patient": "mouse"})
    assert scene.params == PassiveParams(**LINE) and scene.run.patient is None
    run_to_end(app, scene)
    assert scene.run.state == "finished"
    assert scene.run.completion_time_s == pytest.approx(4.0, abs=1e-3)


def test_space_stops_the_device(app: App) -> None:
    scene = enter(app, {**LINE, "patient": "healthy"})
    for _ in range(int(3.0 / FRAME_S)):  # past the approach (2.5 s): moving on the path
        app.frame(FRAME_S)
    assert scene.run.state == "moving" and not scene.run.approaching
    key(app, pygame.K_SPACE)
    app.frame(FRAME_S)
    run = scene.run  # it holds for the therapist's reset and resume (see below)
    assert run.device_stopped and not run.done and run.state == "stopped"
    assert run.hand.status == "estop" and run.hand.holding
    assert scene.driver.read().status == "estop"
    assert run.completion_time_s is None
    pygame.surfarray.array3d(app.surface)  # the stopped state draws (with its banner)


def test_the_stop_button_stops_the_device(app: App) -> None:
    scene = enter(app, dict(LINE))
    for _ in range(10):
        app.frame(FRAME_S)
    key(app, pygame.K_SPACE)
    assert scene.driver.read().status == "estop" and scene.device.status == "estop"


def test_esc_ends_to_results_and_closes_the_driver(app: App) -> None:
    scene = enter(app, {**LINE, "patient": "healthy", "level": 1})
    for _ in range(int(3.0 / FRAME_S)):
        app.frame(FRAME_S)
    driver = scene.driver
    key(app, pygame.K_ESCAPE)
    res = app.scenes.current
    assert res.name == "results"
    assert driver.backend.is_open is False  # the robot brakes
    r = res.payload["result"]
    assert r["score"] == 0 and r["trials"] == []
    p = r["passive"]
    assert p["completion_time_s"] is None  # ended early
    assert p["events"][-1]["type"] == "ended"
    assert {"stops", "max_joint_error_deg", "max_path_error_mm", "sim_time_s",
            "device_status"} <= set(p)
    assert res.payload["title"] == "Passive motion"
    assert res.payload["passive_params"] == PassiveParams(**LINE)
    app.frame(FRAME_S)  # the results scene draws it
    assert pygame.surfarray.array3d(app.surface).std() > 5.0
    scene.exit()  # a second exit (App.close) is harmless
    assert driver.backend.is_open is False


def test_a_completed_run_hands_its_result(app: App) -> None:
    scene = enter(app, {**LINE, "patient": "healthy"})
    run_to_end(app, scene)
    key(app, pygame.K_ESCAPE)
    p = app.scenes.current.payload["result"]["passive"]
    assert p["completion_time_s"] == pytest.approx(4.0, abs=1e-3)
    assert p["device_status"] == "ok" and p["events"][-1]["type"] == "complete"


@pytest.mark.parametrize(("payload", "message"), [
    ({"path": "zigzag"}, "valid paths"),
    ({**LINE, "size_m": 1.0}, "outside the rehab3d workspace box"),
    ({**LINE, "patient": "moderate;spasm:at=x"}, "part 2"),
    ({"passive_params": {"path": "line", "speed": 2}}, "unknown passive parameters"),
    ({"size_m": "big"}, "bad passive parameter size_m"),
])
def test_a_refused_request_opens_no_device(app: App, payload, message) -> None:
    scene = enter(app, payload)
    assert scene.run is None and scene.driver is None
    assert message in scene.error
    app.frame(FRAME_S)  # shows the reason
    assert pygame.surfarray.array3d(app.surface).std() > 5.0
    key(app, pygame.K_SPACE)  # nothing to stop
    key(app, pygame.K_ESCAPE)
    assert app.scenes.current.name == "results"
    r = app.scenes.current.payload["result"]
    assert r["passive"] is None and message in r["error"]


@pytest.mark.timeout(120)
def test_the_passive_task_runs_on_the_apps_device(app: App) -> None:
    """With `--device can-emu` the passive task runs over the emulated CAN bus (the same
    completion as the headless can-emu run)."""
    headless, _ = run_headless_passive(PassiveParams(**LINE), "rehab3d", "healthy", seed=0,
                                       device="can-emu")
    app.device = "can-emu"
    scene = enter(app, {**LINE, "patient": "healthy"})
    assert type(scene.driver.backend).__name__ == "EmulatedCanBackend"
    run_to_end(app, scene)
    assert scene.run.state == "finished"
    assert scene.run.completion_time_s == headless["completion_time_s"]
    key(app, pygame.K_ESCAPE)


@pytest.mark.timeout(120)
def test_on_real_drives_the_servo_process_runs_the_exercise(app: App, monkeypatch) -> None:
    """With `--device can` the scene takes the app's device — the real-time servo
    process — and polls the run once a frame while the servo runs it: the path completes
    in its period, in wall-clock time (here the servo process on the simulator, as the
    app's driver factory would give it the drives), and no virtual patient acts."""
    import time

    from device.realtime import RealtimeDriver, ServoSpec

    drivers: list[RealtimeDriver] = []

    def realtime(robot: str, seed: int, safety=None) -> RealtimeDriver:
        drivers.append(RealtimeDriver(ServoSpec(robot=robot, seed=seed)).open())
        return drivers[-1]

    monkeypatch.setattr(app, "driver_factory", realtime)
    app.device = "can"
    scene = enter(app, {**LINE, "patient": "healthy"})
    try:
        assert scene.realtime and scene.driver is drivers[0] and scene.run.patient is None
        deadline = time.monotonic() + 30.0
        while not scene.run.done and time.monotonic() < deadline:
            app.frame(FRAME_S)
            time.sleep(FRAME_S)
        assert scene.run.state == "finished", scene.run.events
        # the servo's clock: the path's own period, to the tick
        assert scene.run.completion_time_s == pytest.approx(LINE["period_s"], abs=2e-3)
    finally:
        key(app, pygame.K_ESCAPE)
        for d in drivers:
            d.close()


def test_passive_params_from_fields() -> None:
    p = passive_params({"path": "square", "size_m": 0.2, "period_s": 16, "game": "x",
                        "centre_m": [0.0, 0.68, 0.0]})
    assert p == PassiveParams(path="square", size_m=0.2, period_s=16.0,
                              centre_m=(0.0, 0.68, 0.0))
    assert passive_params({}) == PassiveParams()
    assert passive_params({"passive_params": {"wait_s": 2}}) == PassiveParams(wait_s=2.0)
    # fields in the payload itself take precedence over a handed-on passive_params
    assert passive_params({"passive_params": PassiveParams(**LINE), "size_m": 0.2}) == \
        PassiveParams(**{**LINE, "size_m": 0.2})
    with pytest.raises(ValueError, match="must be a PassiveParams or a dict"):
        passive_params({"passive_params": "circle"})


def test_stepping_in_any_chunks_is_the_headless_loop() -> None:
    """PassiveRun stepped in uneven chunks (a spasm: hold, wait, slower resume) ends
    exactly as run_passive's loop over it, and shows each phase on the way."""
    params = PassiveParams(**LINE)
    spec = "healthy;spasm:at=1,for=1,force=70"
    rob = load_robot("rehab3d")

    def fresh() -> tuple[LockstepDriver, object]:
        backend = SimBackend(rob, seed=0)
        return LockstepDriver(backend).open(), passive_patient(spec, rob, 0,
                                                               backend.grip_full_scale_n)

    drv, vp = fresh()
    ref = run_passive(params, drv, vp, sample_ticks=1)
    drv.close()
    drv, vp = fresh()
    run = PassiveRun(params, drv, vp, sample_ticks=1)
    seen = []
    chunks = iter([1, 7, 16, 17, 100, 3] * 1000)
    while not run.done:
        run.step(next(chunks))
        if not seen or seen[-1] != run.state:
            seen.append(run.state)
    drv.close()
    assert seen == ["moving", "holding", "waiting", "moving", "finished"]
    res = run.result()
    assert res.completion_time_s == ref.completion_time_s
    assert res.stops == ref.stops and res.events == ref.events
    assert res.sim_time_s == ref.sim_time_s
    for k, v in ref.signals.items():
        assert np.array_equal(res.signals[k], v), k
    run.step(10)  # a finished run takes no more ticks
    assert run.hand.t == ref.sim_time_s
    with pytest.raises(ValueError, match="ticks >= 0"):
        run.step(-1)


@pytest.mark.parametrize("size", [(1280, 720), (800, 600), (1920, 1080)])
def test_draws_at_any_size(app: App, size) -> None:
    scene = enter(app, {"path": "circle", "size_m": 0.3, "period_s": 16.0,
                        "patient": "healthy;spasm:at=1,for=1.5,force=70"})
    app.resize(size)
    assert scene.buttons == {}  # the controls are keys: no hand can press a button
    shots = []
    for t_end in (1.0, 3.4, 4.6):  # approaching, moving, holding the spasm
        while scene.run.hand.t < t_end:
            app.frame(FRAME_S)
        shot = pygame.surfarray.array3d(app.surface)
        assert shot.shape[:2] == size and shot.std() > 5.0
        shots.append(shot)
    assert scene.run.state == "holding"
    assert not np.array_equal(shots[0], shots[1])
    # the set point ring, in the state's colour, sits where the reference projects
    view, origin, u, v = scene.plane_view(app.surface)
    d = scene.run.reference - origin
    cx, cy = view.px(float(d @ u), float(d @ v))
    ring = shots[2][cx - 30:cx + 31, cy - 30:cy + 31].reshape(-1, 3)
    assert np.any(np.all(ring == (200, 120, 0), axis=1))  # common.WARN: holding


def test_an_estop_holds_the_run_and_the_therapists_resume_goes_on_slower(app: App) -> None:
    """Space mid-path: the robot brakes and the run holds (it never resumes by itself,
    even after R); R then G held 1 s: the field goes out again, the servo's run releases,
    waits and goes on at the slower speed, and the path completes."""
    scene = enter(app, {"path": "line", "size_m": 0.1, "period_s": 4.0, "wait_s": 1.0,
                        "patient": "healthy"})
    while scene.run.approaching or scene.run.t_exercise < 1.0:
        app.frame(FRAME_S)
    key(app, pygame.K_SPACE)
    for _ in range(60):
        app.frame(FRAME_S)
    assert scene.run.device_stopped and not scene.run.done and scene.run.state == "stopped"
    key(app, pygame.K_r)
    for _ in range(120):  # reset alone: still braked, nothing moves
        app.frame(FRAME_S)
    assert scene.run.device_stopped and scene.device.holding
    app.process(pygame.event.Event(pygame.KEYDOWN, {"key": pygame.K_g, "mod": 0,
                                                    "unicode": "g"}))
    for _ in range(70):  # held 1 s: the resume
        app.frame(FRAME_S)
    app.process(pygame.event.Event(pygame.KEYUP, {"key": pygame.K_g, "mod": 0}))
    run_to_end(app, scene)
    assert scene.run.state == "finished"
    (stop,) = scene.run.stops
    assert stop["force_n"] is None  # the device's stop, not a spasm
    assert stop["t_resume"] - stop["t_release"] == pytest.approx(1.0, abs=2e-3)
    # stopped 1 s into the 4 s line: the remaining 3 s at half speed after the resume
    assert scene.run.completion_time_s == pytest.approx(stop["t_resume"] + 6.0, abs=0.05)
    kinds = [e["type"] for e in scene.run.events]
    assert kinds.count("device_stop") == 1 and "resume" in kinds
