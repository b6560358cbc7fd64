"""The passive motion mode in the window: the robot moves the arm along a path (seed 000,
`therapy.passive`), holds on a spasm, waits and resumes slower, while the therapist
watches the path, the set point, the hand, the phase and the measured force.

`PassiveScene` is entered with a payload holding a `therapy.passive.PassiveParams` under
``"passive_params"`` (or a dict of its fields there), and/or its fields (``path``,
``plane``, ``size_m``, ``period_s``, ``force_limit_n``, ``wait_s``, ``slow_factor``,
``centre_m``) directly, which take precedence (`passive_params`); optionally
``"patient"``, a virtual-patient SPEC (``"healthy"``,
``"moderate;spasm:at=12.3,for=8.3,force=70"``, as `therapy.impairments.
parse_patient_spec` reads it; ``"mouse"`` or none: no virtual patient, nobody's hand on
the handle). A request `therapy.passive.make_plan` refuses (or a malformed SPEC) opens no
device: the scene shows the reason and End leads on with it.

The device: the servo runs the exercise (`device.passive_motion`: the stop on the tick
whose reading crosses the limit, in every driver). On the simulator and ``--device
can-emu`` this scene builds its own in-process lockstep device
(`therapy.passive.passive_backend`) and steps a `therapy.passive.PassiveRun` on it 16 or
17 ticks per 60 Hz frame (60 frames = 1000 ticks, as `game.session.TaskSession`): with the
same parameters, patient and seed the run is tick for tick the headless
`run_headless_passive`'s. On real drives (``--device can``) it takes the app's device,
the real-time servo process (``app.open_driver()``), and polls the run once a frame
(`PassiveRun.poll`); the arm on the handle is the patient's, so no virtual patient acts.
`exit()` closes the device (the robot brakes). With the app's
`--inject`, the faults lockstep can make are fired at their servo tick
(`device.faults.LockstepInjector`, as the headless passive run; overrun and servo-kill
need the real-time process this scene does not use), and each is an "injected" event
before the stop it ends in.

Keys (no on-screen buttons: the patient's hand never operates a control): Space (or E)
is the e-stop (`driver.estop()`); the run holds where it was and never resumes by itself:
R resets the stop (the brake stays on) and G held 1 s resumes (the run's field sent
again releases the brake; the servo's run then releases, waits and goes on at the slower
speed, as after a spasm), as in the games; Esc (or End) ends the exercise and goes to
``"results"`` with
``{"result": {"score": 0, "trials": [], "passive": PassiveResult.to_dict()}, "title":
"Passive motion", "events": [device stops], ...}``. Drawing only reads state.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from typing import Any

import numpy as np
import pygame

from device.servo import frame_ticks
from game.hold import HoldKey
from game.mapping import ScreenView
from game.render import common
from game.scenes import MAX_CATCH_UP_FRAMES, Scene, Transition, draw_keys
from game.tasks.base import FRAME_S
from therapy.passive import PassiveParams, PassiveRun

TITLE = "Passive motion"
KEYS = "Space: STOP  ·  R: reset  ·  hold G 1 s: resume  ·  Esc: end the exercise"
#: hand positions kept for the exercise's trail (one per frame: 3 min at 60 Hz)
TRAIL_FRAMES = 60 * 180
#: empty space around the path in the plane view [m]
VIEW_MARGIN_M = 0.06
SIDE_W = 330
STATE_COLOURS = {"moving": common.ACCENT, "holding": common.WARN, "waiting": common.WARN,
                 "finished": common.GOOD, "stopped": common.BAD}
STATE_TEXT = {"moving": "Moving along the path", "holding": "Holding: force over the limit",
              "waiting": "Waiting before resuming", "finished": "Path completed",
              "stopped": "Stopped"}
#: run events → sounds (the hold on a spasm is deliberately silent: calm, no alarm)
EVENT_SOUNDS = {"complete": "success", "device_stop": "stop"}
_FIELDS = tuple(f.name for f in dataclasses.fields(PassiveParams))


def passive_params(payload: dict[str, Any]) -> PassiveParams:
    """The exercise of a payload: ``payload["passive_params"]`` (a `PassiveParams` or a
    dict of its fields; default `PassiveParams()`) with any `PassiveParams` fields found
    in the payload itself taking precedence. A wrong type or an unknown key in the dict is
    a `ValueError`; the values themselves are checked by `make_plan`."""
    given = payload.get("passive_params")
    if given is None:
        base, extra = PassiveParams(), {}
    elif isinstance(given, PassiveParams):
        base, extra = given, {}
    elif isinstance(given, dict):
        unknown = sorted(set(given) - set(_FIELDS))
        if unknown:
            raise ValueError(f"unknown passive parameters {unknown}; valid: "
                             f"{', '.join(_FIELDS)}")
        base, extra = PassiveParams(), given
    else:
        raise ValueError(f"passive_params must be a PassiveParams or a dict, got "
                         f"{type(given).__name__}")
    src = {**extra, **{k: payload[k] for k in _FIELDS if k in payload}}
    kw: dict[str, Any] = {}
    for name, v in src.items():
        try:
            if name in ("path", "plane"):
                kw[name] = str(v)
            elif name == "centre_m":
                kw[name] = None if v is None else tuple(float(c) for c in v)
                if kw[name] is not None and len(kw[name]) != 3:
                    raise ValueError("three coordinates needed")
            else:
                kw[name] = float(v)
        except (TypeError, ValueError) as e:
            raise ValueError(f"bad passive parameter {name}={v!r}: {e}") from e
    return dataclasses.replace(base, **kw)


class PassiveScene(Scene):
    """One passive exercise on its own lockstep device (see the module docstring)."""

    name = "passive"

    def enter(self, payload: dict[str, Any]) -> None:
        from device.faults import REALTIME_KINDS, LockstepInjector
        from device.robots import load_robot
        from device.safety import SafetyConfig
        from device.servo import LockstepDriver
        from therapy.impairments import parse_patient_spec
        from therapy.passive import (
            PASSIVE_DEVICES,
            make_plan,
            passive_backend,
            passive_patient,
        )

        self.payload = dict(payload)
        self.error: str | None = None
        self.realtime = False
        self.resume_key = HoldKey(pygame.K_g)
        self.driver: Any = None
        self.run: PassiveRun | None = None
        self._summary: dict[str, Any] | None = None
        self._closed = False
        self._frame = 0
        self.acc = 0.0
        self._n_events = 0
        #: the hand, once per frame: on the move to the path's start, and in the exercise
        self.approach_trail: list[np.ndarray] = []
        self.trail: deque[np.ndarray] = deque(maxlen=TRAIL_FRAMES)
        app = self.app
        self.params = PassiveParams()
        who = payload.get("patient")
        self.patient_spec: str | None = None
        try:
            self.params = passive_params(payload)
            spec = None if who in (None, "", "mouse") else parse_patient_spec(str(who))
            self.robot_name = str(payload.get("robot", app.robot))
            robot = load_robot(self.robot_name)
            make_plan(self.params, robot, SafetyConfig())  # refused before a device exists
            self.realtime = app.device not in PASSIVE_DEVICES  # real drives
            backend = None if self.realtime else passive_backend(robot, app.seed,
                                                                 app.device)
        except ValueError as e:
            self.error = str(e)
        else:
            self.patient_spec = None if spec is None else str(spec)
            if self.realtime:
                # the servo runs the exercise in its real-time process (its stop on the
                # crossing tick): the app's device; a person's arm, no virtual patient
                self.driver = app.open_driver(self.robot_name)
                vp = None
                self.patient_spec = "the patient on the robot"
            else:
                vp = (None if spec is None else
                      passive_patient(spec, robot, app.seed, backend.grip_full_scale_n))
                self.driver = LockstepDriver(backend).open()
                faults = [f for f in app.inject if f.kind not in REALTIME_KINDS]
                if faults:  # --inject: fired at their tick, as in a headless passive run
                    self.driver = LockstepInjector(self.driver, faults, app.device)
            # the therapist may reset and resume after a device stop, as in the games
            self.run = PassiveRun(self.params, self.driver, vp, resumable=True)
            self.approach_trail.append(np.array(self.run.hand.position))
        self.device = None if self.run is None else self.run.hand
        self._path = None if self.run is None else self.run.path_points()
        self.recorder: Any = None
        self.pid: str | None = payload.get("patient_id")
        if self.pid is not None and self.run is not None:  # the patient's side: recorded
            self.recorder = app.recorder(
                self.pid, self.robot_name, "passive",
                {**dataclasses.asdict(self.params), "seed": app.seed,
                 "game": payload.get("game"), "plan_index": payload.get("plan_index"),
                 "plan_day": payload.get("plan_day")})
        self.layout(app.size)

    def layout(self, size: tuple[int, int]) -> None:
        super().layout(size)  # no on-screen buttons: the controls are the therapist's keys

    # ------------------------------------------------------------------------ logic
    def frame(self) -> None:
        """One 60 Hz frame of the exercise (nothing once it has ended)."""
        run = self.run
        if run is None or run.done:
            return
        if self.realtime:
            run.poll()  # the servo process keeps its own time
        else:
            run.step(frame_ticks(self._frame))
        self._frame += 1
        self.device = run.hand
        (self.approach_trail if run.approaching else self.trail).append(
            np.array(run.hand.position))
        for ev in run.events[self._n_events:]:
            if ev["type"] in EVENT_SOUNDS:
                self.app.assets.play(EVENT_SOUNDS[ev["type"]])
        self._n_events = len(run.events)

    def update(self, dt: float) -> Transition | None:
        run = self.run
        if run is None or not run.device_stopped:
            self.resume_key.cancel()  # a hold counts only while the robot is stopped
        elif self.resume_key.update(dt):
            run.resume()
        self.acc = min(self.acc + dt, MAX_CATCH_UP_FRAMES * FRAME_S)
        while self.acc >= FRAME_S - 1e-9:
            self.frame()
            self.acc -= FRAME_S
        return None

    def handle(self, event: pygame.event.Event) -> Transition | None:
        if self.resume_key.handle(event):
            return None
        key = None
        if event.type == pygame.KEYDOWN:
            key = {pygame.K_SPACE: "estop", pygame.K_e: "estop", pygame.K_r: "reset",
                   pygame.K_ESCAPE: "end"}.get(event.key)
        if key == "estop" and self.driver is not None and not self._closed:
            self.driver.estop()
            self.device = self.driver.read()
        elif key == "reset" and self.driver is not None and not self._closed:
            self.driver.reset()  # the brake stays on: the resume releases it
        elif key == "end":
            return Transition("results", self.summary())
        return None

    def summary(self) -> dict[str, Any]:
        """What the results scene gets (computed once; ends the run if it is going)."""
        if self._summary is None:
            result: dict[str, Any] = {"score": 0, "trials": [], "passive": None}
            events: list[dict[str, Any]] = []
            if self.run is not None:
                self._summary_ended_early = not self.run.done
                self.run.end("ended by the therapist")
                result["passive"] = self.run.result().to_dict()
                events = [{"t": round(t, 4), "type": "injected", "kind": f.kind,
                           "arg": f.arg, "detail": f"fault injected: {f.token()}"}
                          for f, t in getattr(self.driver, "injected", ())]
                events += [{"t": round(ev.t, 4), "type": "protective_stop"
                            if ev.status.label == "protective_stop" else ev.status.label,
                            "level": ev.level, "reason": ev.reason.text,
                            "detail": ev.describe()} for ev in self.run.hand.events]
                events.sort(key=lambda e: e["t"])  # stable: an injection before its stop
            if self.error is not None:
                result["error"] = self.error
            self._summary = {**self.payload, "result": result, "events": events,
                             "title": TITLE, "passive_params": self.params,
                             "ended_early": getattr(self, "_summary_ended_early", False)}
        return self._summary

    def exit(self) -> dict[str, Any]:
        out = self.summary()
        if self.driver is not None and not self._closed:
            self.driver.close()  # the robot brakes
            self._closed = True
            if self.recorder is not None:  # written through the recorder: never lost
                res = out["result"]["passive"] or {}
                self.recorder.end([
                    *out["events"],
                    {"t": float(res.get("completion_time_s") or 0.0),
                     "type": "passive_result",
                     "detail": "completed" if res.get("completion_time_s") is not None
                     else "not completed",
                     "completion_time_s": res.get("completion_time_s"),
                     "stops": len(res.get("stops", []))}],
                    "ended_by_therapist" if out["ended_early"] else "completed")
                out["session_id"] = self.recorder.session_id
        return out

    # ---------------------------------------------------------------------- drawing
    def plane_view(self, surface: pygame.Surface) -> tuple[ScreenView, np.ndarray,
                                                           np.ndarray, np.ndarray]:
        """(view, origin [m], u, v): the exercise plane around the path, left of the side
        panel; a device point p is at scene ((p − origin)·u, (p − origin)·v)."""
        w, h = surface.get_size()
        u, v = (np.array(a, dtype=float) for a in self._axes())
        pts = self._path if self._path is not None else np.zeros((1, 3))
        a, b = pts @ u, pts @ v
        lo = np.array([a.min(), b.min()]) - VIEW_MARGIN_M
        hi = np.array([a.max(), b.max()]) + VIEW_MARGIN_M
        origin = lo[0] * u + lo[1] * v
        m = 16
        rect = (m, common.HUD_H + m, max(50, w - SIDE_W - 3 * m),
                max(50, h - common.HUD_H - common.FOOTER_H - 2 * m))
        return ScreenView((float(hi[0] - lo[0]), float(hi[1] - lo[1])), rect), origin, u, v

    def _axes(self) -> tuple[Any, Any]:
        from device.paths import PLANE_AXES

        return PLANE_AXES.get(self.params.plane, PLANE_AXES["xy"])

    def draw(self, surface: pygame.Surface) -> None:
        a = self.app.assets
        w, h = surface.get_size()
        surface.fill(common.BG)
        if self.run is None:
            self._header(surface)
            common.banner(surface, a, "Passive exercise refused", common.BAD)
            for i, line in enumerate(_wrap(self.error or "", 90)[:4]):
                common.text(surface, a, line, (w // 2, h // 2 + 50 + 30 * i), 28, common.INK,
                            anchor="center")
            return
        view, origin, u, v = self.plane_view(surface)
        common.scene_frame(surface, view)  # fills the background too
        self._header(surface)
        screen = surface.get_rect()

        def px(p: np.ndarray) -> tuple[int, int]:
            d = np.asarray(p, dtype=float) - origin
            x, y = view.px(float(d @ u), float(d @ v))
            return (min(max(x, -10_000), 10_000), min(max(y, -10_000), 10_000))

        clip = surface.get_clip()
        x0, y0 = view.px(0.0, view.scene_size_m[1])
        x1, y1 = view.px(view.scene_size_m[0], 0.0)
        surface.set_clip(pygame.Rect(x0, y0, x1 - x0, y1 - y0).clip(screen))
        path = [px(p) for p in self._path]
        width = max(3, view.length(0.012))
        pygame.draw.lines(surface, common.STEEL, False, path, width)
        for q in path:  # round joints: a thick polyline has notches at its vertices
            pygame.draw.circle(surface, common.STEEL, q, width // 2)
        pygame.draw.circle(surface, common.MUTED, path[0], max(5, view.length(0.008)), 2)
        run = self.run
        for trail, colour in ((self.approach_trail, common.SHADOW), (self.trail, common.HAND)):
            if len(trail) > 1:
                pygame.draw.lines(surface, colour, False, [px(p) for p in trail], 2)
        ref_colour = STATE_COLOURS[run.state]
        pygame.draw.circle(surface, ref_colour, px(run.reference), view.length(0.02), 4)
        hand = px(self.device.position)
        r = max(6, view.length(0.012))
        pygame.draw.circle(surface, common.HAND, hand, r)
        pygame.draw.circle(surface, common.INK, hand, r, 2)
        surface.set_clip(clip)
        names = {"xy": ("x", "y"), "yz": ("y", "z")}.get(self.params.plane, ("u", "v"))
        common.text(surface, a, f"{names[0]} to the right, {names[1]} up",
                    (x0 + 10, y1 - 30), 22, common.MUTED)
        self._side(surface)
        draw_keys(surface, a, KEYS, self.resume_key.progress)
        if self.device.status != "ok" or self.run.device_stopped:
            common.banner(surface, a, f"Robot stopped ({self.device.status.replace('_', ' ')})"
                          ": R resets, hold G 1 s to resume", common.BAD)

    def _header(self, surface: pygame.Surface) -> None:
        a = self.app.assets
        w, _ = surface.get_size()
        common.header_band(surface)
        p = self.params
        common.text(surface, a, f"{TITLE}  ·  {p.path} in {p.plane}, {p.size_m:g} m, "
                    f"{p.period_s:g} s", (16, 10), 34)
        who = self.patient_spec or "no virtual patient"
        robot = (f"{self.app.robot} on CAN" if self.realtime
                 else f"simulated {self.app.robot}")
        common.text(surface, a, f"patient: {who}   ·   robot: {robot}", (16, 42), 22,
                    common.MUTED)
        if self.run is not None:
            t = max(0.0, self.run.t_exercise)
            common.text(surface, a, f"time {t:5.1f} s", (w - 16, 10), 34, anchor="topright")

    def _side(self, surface: pygame.Surface) -> None:
        a, run, p = self.app.assets, self.run, self.params
        w, _ = surface.get_size()
        x = w - SIDE_W
        y = common.HUD_H + 24
        state = run.state
        colour = STATE_COLOURS[state]
        common.text(surface, a, state.upper(), (x, y), 44, colour)
        detail = STATE_TEXT[state]
        if run.approaching:
            detail = "Moving to the path's start"
        elif state == "waiting" and run.stops and run.stops[-1]["t_release"] is not None:
            left = p.wait_s - (run.t_exercise - run.stops[-1]["t_release"])
            detail = f"Resuming in {max(0.0, left):.1f} s at {p.slow_factor:g}× speed"
        elif state == "finished":
            detail = f"Path completed in {run.completion_time_s:.1f} s"
        elif state == "stopped" and run.device_stopped and not run.done:
            detail = "Holding, brake on: R, then hold G"
        elif state == "stopped":
            detail = {"device_stop": "The robot stopped (brake on)",
                      "timeout": "Not completed in time",
                      "ended": "Ended"}.get(run.end_reason or "", "Stopped")
        common.text(surface, a, detail, (x, y + 46), 24, common.INK)
        # the measured force against the limit, on the device's force-stop scale
        y += 100
        f, limit, full = run.force_n, p.force_limit_n, run.safety.force_limit_n
        common.text(surface, a, f"force {f:5.1f} N   limit {limit:g} N", (x, y), 28)
        common.force_bar(surface, pygame.Rect(x, y + 32, SIDE_W - 30, 22), f, limit, full)
        common.text(surface, a, f"0 … {full:g} N (device stop)", (x, y + 60), 20, common.MUTED)
        y += 100
        n = len(run.stops)
        common.text(surface, a, f"holds: {n}", (x, y), 28)
        if n:
            s = run.stops[-1]
            why = "robot stop" if s["force_n"] is None else f"{s['force_n']:.0f} N"
            common.text(surface, a, f"last at {s['t_stop']:.1f} s ({why})",
                        (x, y + 30), 22, common.MUTED)
        common.text(surface, a, f"wait {p.wait_s:g} s, then {p.slow_factor:g}× speed",
                    (x, y + 60), 22, common.MUTED)


def _wrap(s: str, n: int) -> list[str]:
    """Words of s in lines of at most about n characters."""
    lines: list[str] = []
    for word in s.split():
        if lines and len(lines[-1]) + 1 + len(word) <= n:
            lines[-1] += " " + word
        else:
            lines.append(word)
    return lines
