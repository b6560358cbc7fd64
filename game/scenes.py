"""The scene flow of the window.

The patient's side: title → today (the session plan the therapist assigned to the
patient) → play → results → the plan's next task. The therapist's side (`game.menu`,
behind the PIN) holds patients, settings, plans, calibration, reports and a free-play
flow for demonstrations: patient (who plays: mouse or a virtual patient) → game (task,
level, mode, length) → play → results.

`SceneManager` owns the current scene and the hand-over: a scene's `update` or `handle`
returns a `Transition(next, payload)`; the manager calls the old scene's `exit()` (which
returns what it hands on, merged into the payload) and the new scene's `enter(payload)`.
A scene marked `therapist_only` is entered only while the therapist menu is unlocked;
otherwise the manager enters the PIN scene instead.
Scenes build their pygame_gui buttons in `layout(size)` (on enter and on every resize)
and draw only from state. `PlayScene` runs the task at the fixed 60 Hz step through a
`game.session.TaskSession`; the hand is the mouse (intent for the simulated hand, button =
grasp, wheel = grip force) or a virtual patient the therapist watches.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pygame
import pygame_gui

from device.backend import HumanInput
from game.render import common
from game.tasks import TASKS, TITLES, make_task
from game.tasks.base import FRAME_S
from therapy.strategies import ASSIST_MODES
from therapy.virtual_patient import PRESETS, VirtualPatient
from therapy.workspace import default_workspace

#: The mouse-driven hand: spring-damper from the handle to the cursor's point.
MOUSE_N_PER_M = 150.0
MOUSE_DAMPING_NS_PER_M = 12.0
MOUSE_MAX_FORCE_N = 40.0
#: Mouse grip: the wheel sets the force [N] the button applies.
GRIP_STEP_N = 2.0
GRIP_MAX_N = 60.0
GRIP_DEFAULT_N = 16.0
DURATIONS_S = (60.0, 120.0, 300.0)
MAX_CATCH_UP_FRAMES = 4


@dataclass
class Transition:
    to: str
    payload: dict[str, Any] = field(default_factory=dict)


class Scene:
    """Base scene: no-op hooks."""

    name = "scene"
    #: entered only while the therapist menu is unlocked (else the PIN scene is shown)
    therapist_only = False

    def __init__(self, app: Any) -> None:
        self.app = app
        self.payload: dict[str, Any] = {}
        self.buttons: dict[str, pygame_gui.elements.UIButton] = {}

    def enter(self, payload: dict[str, Any]) -> None:
        self.payload = dict(payload)
        self.layout(self.app.size)

    def exit(self) -> dict[str, Any]:
        return {}

    def layout(self, size: tuple[int, int]) -> None:
        self.app.ui.clear_and_reset()
        self.buttons = {}

    def button(self, key: str, text: str, rect: pygame.Rect) -> None:
        self.buttons[key] = pygame_gui.elements.UIButton(rect, text, self.app.ui)

    def pressed(self, event: pygame.event.Event) -> str | None:
        if event.type == pygame_gui.UI_BUTTON_PRESSED:
            return next((k for k, b in self.buttons.items() if b is event.ui_element), None)
        return None

    def handle(self, event: pygame.event.Event) -> Transition | None:
        return None

    def update(self, dt: float) -> Transition | None:
        return None

    def draw(self, surface: pygame.Surface) -> None:
        surface.fill(common.BG)


def _column(size: tuple[int, int], n: int, top: int, w: int = 420, h: int = 64,
            gap: int = 16) -> list[pygame.Rect]:
    x = (size[0] - w) // 2
    return [pygame.Rect(x, top + i * (h + gap), w, h) for i in range(n)]


class TitleScene(Scene):
    """Start the assigned session (when the therapist selected a patient), open the
    therapist menu, or quit. Shows only the selected patient's name."""

    name = "title"

    def layout(self, size: tuple[int, int]) -> None:
        super().layout(size)
        r = _column(size, 3, size[1] // 2)
        self.button("start", "Start my session", r[0])
        if self.app.active_patient is None:
            self.buttons["start"].disable()
        self.button("therapist", "Therapist menu", r[1])
        self.button("quit", "Quit", r[2])

    def handle(self, event: pygame.event.Event) -> Transition | None:
        key = self.pressed(event)
        if key == "start" or (event.type == pygame.KEYDOWN and event.key == pygame.K_RETURN):
            if self.app.active_patient is not None:
                return Transition("today", {"plan_index": 0})
        if key == "therapist":
            return Transition("therapist")
        if key == "quit":
            self.app.running = False
        return None

    def draw(self, surface: pygame.Surface) -> None:
        super().draw(surface)
        w, h = surface.get_size()
        common.text(surface, self.app.assets, "Arm therapy games", (w // 2, h // 4), 72,
                    anchor="center")
        pid = self.app.active_patient
        who = (f"patient: {self.app.patient_name(pid)}" if pid is not None else
               "a therapist selects the patient in the therapist menu")
        common.text(surface, self.app.assets, f"robot: simulated {self.app.robot}   ·   {who}",
                    (w // 2, h // 4 + 60), 32, common.MUTED, anchor="center")


class TodayScene(Scene):
    """The patient's side: the plan the therapist assigned, played task by task with the
    therapist's settings (nothing here can change them)."""

    name = "today"

    def enter(self, payload: dict[str, Any]) -> None:
        from therapy.settings import default_plan

        self.pid = self.app.active_patient
        recs = self.app.records
        self.plan = recs.get_plan(self.pid) or default_plan()
        self.index = int(payload.get("plan_index", 0))
        super().enter(payload)

    def layout(self, size: tuple[int, int]) -> None:
        super().layout(size)
        w, h = size
        done = self.index >= len(self.plan)
        self.button("go", "Finish" if done else ("Begin" if self.index == 0 else "Next task"),
                    pygame.Rect(w - 520, h - 100, 240, 66))
        self.button("back", "Back", pygame.Rect(w - 260, h - 100, 240, 66))

    def play_payload(self) -> dict[str, Any]:
        """The play scene's payload for the plan's current task, from the settings."""
        from therapy.settings import settings_from_dict

        item = self.plan[self.index]
        s = settings_from_dict(item["task"], self.app.records.get_settings(self.pid,
                                                                           item["task"]))
        out = {"game": s.task, "level": s.level, "assist": s.game_mode or "off",
               "duration_s": float(item["duration_s"]), "patient": "mouse",
               "patient_id": self.pid, "settings": s.to_dict(), "plan_index": self.index,
               "robot": s.robot, "passive": s.game_mode is None}
        if s.game_mode is None:  # seed 000's passive circle, sized to the robot's box
            from device.robots import load_robot

            ws = default_workspace(load_robot(s.robot))
            out["passive_params"] = {
                "force_limit_n": s.passive_hold_n,
                "size_m": round(min(0.40, 0.8 * float(min(ws.size[0], ws.size[1]))), 3),
                "period_s": float(item["duration_s"])}  # once round in the item's time
        return out

    def handle(self, event: pygame.event.Event) -> Transition | None:
        key = self.pressed(event)
        if key == "back" or (event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE):
            return Transition("title")
        if key == "go" or (event.type == pygame.KEYDOWN and event.key == pygame.K_RETURN):
            if self.index >= len(self.plan):
                return Transition("title")
            p = self.play_payload()
            return Transition("passive" if p["passive"] else "play", p)
        return None

    def draw(self, surface: pygame.Surface) -> None:
        super().draw(surface)
        a = self.app.assets
        common.text(surface, a, f"Today's session · {self.app.patient_name(self.pid)}",
                    (60, 50), 52)
        for i, item in enumerate(self.plan):
            colour = (common.MUTED if i < self.index else
                      common.ACCENT if i == self.index else common.INK)
            mark = "done" if i < self.index else "now" if i == self.index else ""
            common.text(surface, a, mark, (60, 140 + i * 44), 30, colour)
            common.text(surface, a, f"{i + 1}. {TITLES[item['task']]}  ·  "
                        f"{item['duration_s'] / 60:.1f} min", (140, 140 + i * 44), 34, colour)
        if self.index >= len(self.plan):
            common.text(surface, a, "All done for today — well done!", (80, 160 + len(
                self.plan) * 44), 38, common.GOOD)


class PatientScene(Scene):
    """Free play (therapist): who plays, the person at the mouse or a virtual patient."""

    name = "patient"
    therapist_only = True

    def layout(self, size: tuple[int, int]) -> None:
        super().layout(size)
        names = ["mouse", *PRESETS]
        rects = _column(size, len(names) + 1, 170)
        self.button("mouse", "I play (mouse hand)", rects[0])
        for r, name in zip(rects[1:], PRESETS, strict=False):
            self.button(name, f"Watch virtual patient: {name}", r)
        self.button("back", "Back", rects[-1])

    def handle(self, event: pygame.event.Event) -> Transition | None:
        key = self.pressed(event)
        if key == "back" or (event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE):
            return Transition("therapist")
        if key is not None:
            return Transition("game", {"patient": key})
        return None

    def draw(self, surface: pygame.Surface) -> None:
        super().draw(surface)
        common.text(surface, self.app.assets, "Who is playing?",
                    (surface.get_width() // 2, 100), 56, anchor="center")


class GameScene(Scene):
    """Free play (therapist): the task, its level, the robot's mode and the length."""

    name = "game"
    therapist_only = True

    def enter(self, payload: dict[str, Any]) -> None:
        self.choice = {"game": payload.get("game", "shelves"), "level": payload.get("level", 1),
                       "assist": payload.get("assist", "off"),
                       "duration_s": payload.get("duration_s", DURATIONS_S[0])}
        super().enter(payload)

    def layout(self, size: tuple[int, int]) -> None:
        super().layout(size)
        w, _ = size
        x0, bw, bh = 60, 300, 60
        for i, name in enumerate(TASKS):
            self.button(f"game:{name}", TITLES[name],
                        pygame.Rect(x0, 150 + i * (bh + 12), bw, bh))
        xr = max(x0 + bw + 60, w // 2)
        for i in range(5):
            self.button(f"level:{i + 1}", str(i + 1), pygame.Rect(xr + i * 76, 170, 64, 56))
        for i, mode in enumerate(ASSIST_MODES):
            self.button(f"assist:{mode}", mode.replace("_", " "),
                        pygame.Rect(xr + (i % 3) * 130, 280 + (i // 3) * 62, 118, 54))
        for i, d in enumerate(DURATIONS_S):
            self.button(f"duration_s:{d}", f"{d / 60:.0f} min",
                        pygame.Rect(xr + i * 130, 450, 118, 54))
        self.button("play", "Play", pygame.Rect(xr, 530, 380, 66))
        self.button("back", "Back", pygame.Rect(x0, 150 + 5 * (bh + 12) + 20, bw, bh))
        self._mark()

    def _mark(self) -> None:
        for key, b in self.buttons.items():
            if ":" not in key:
                continue
            k, v = key.split(":")
            chosen = str(self.choice[k]) == v
            b.colours["normal_bg"] = pygame.Color((0, 102, 204) if chosen else (69, 73, 78))
            b.rebuild()

    def handle(self, event: pygame.event.Event) -> Transition | None:
        key = self.pressed(event)
        if key == "back" or (event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE):
            return Transition("patient")
        if key == "play":
            return Transition("play", {**self.payload, **self.choice})
        if key is not None and ":" in key:
            k, v = key.split(":")
            self.choice[k] = (int(v) if k == "level" else float(v) if k == "duration_s"
                              else v)
            self._mark()
        return None

    def draw(self, surface: pygame.Surface) -> None:
        super().draw(surface)
        w, _ = surface.get_size()
        a = self.app.assets
        common.text(surface, a, "Choose a task", (60, 80), 48)
        xr = max(60 + 300 + 60, w // 2)
        common.text(surface, a, "Level", (xr, 130), 32, common.MUTED)
        common.text(surface, a, "Robot help", (xr, 242), 32, common.MUTED)
        common.text(surface, a, "Session length", (xr, 412), 32, common.MUTED)
        who = self.payload.get("patient", "mouse")
        common.text(surface, a, "player: " + ("you, with the mouse" if who == "mouse"
                                               else f"virtual patient ({who})"),
                    (xr, 610), 28, common.MUTED)


class PlayScene(Scene):
    """One task session on the device (see module docstring)."""

    name = "play"

    def enter(self, payload: dict[str, Any]) -> None:
        from device.safety import SafetyConfig
        from game.session import TaskSession, fit_task_to_robot
        from therapy.settings import TaskSettings

        self.payload = dict(payload)
        app = self.app
        settings = (TaskSettings(**payload["settings"]) if "settings" in payload
                    else TaskSettings(payload["game"], robot=app.robot))
        self.settings = settings
        self.driver = app.open_driver(settings.robot,
                                      SafetyConfig(force_limit_n=settings.force_limit_n))
        robot = self.driver.robot
        self.pid: str | None = payload.get("patient_id")
        ws = self._layout_workspace(robot, settings.robot)
        rng = np.random.default_rng(app.seed)
        self.task = fit_task_to_robot(
            make_task(payload["game"], ws, level=int(payload["level"]),
                      duration_s=float(payload["duration_s"]), rng=rng), robot.joint_names)
        who = payload.get("patient", "mouse")
        patient = None if who == "mouse" else VirtualPatient(PRESETS[who], ws, rng)
        self.session = TaskSession(self.task, self.driver, robot.max_stiffness_n_per_m,
                                   payload["assist"], patient,
                                   arm_support=settings.arm_support,
                                   resist_kind=settings.resist_kind, gains=settings.gains())
        self.mouse = who == "mouse"
        self.grip_n = GRIP_DEFAULT_N
        self.acc = 0.0
        self.session_id: int | None = None
        self.stored = 0
        if self.pid is not None:  # the patient's side: every trial is recorded as it ends
            self.session_id = app.records.start_session(self.pid, settings.robot, "game", {
                **settings.to_dict(), "game": payload["game"], "assist": payload["assist"],
                "duration_s": float(payload["duration_s"]), "seed": app.seed,
                "layout": self.layout_source})
        self.layout(app.size)

    def _layout_workspace(self, robot: Any, robot_name: str) -> Any:
        """The patient's calibrated layout on this robot if there is one, else the
        robot's nominal box."""
        self.layout_source = "default"
        if self.pid is not None:
            from therapy.calibration import latest_layout_workspace

            ws = latest_layout_workspace(self.app.records, self.pid, robot_name)
            if ws is not None:
                self.layout_source = "calibrated"
                return ws
        return default_workspace(robot)

    def _record_trials(self) -> None:
        if self.session_id is None:
            return
        task = self.task
        while self.stored < len(task.trials):
            self.app.records.record_trial(self.session_id, task.trials[self.stored],
                                          task.trial_paths[self.stored])
            self.stored += 1

    def layout(self, size: tuple[int, int]) -> None:
        super().layout(size)
        w, h = size
        self.button("estop", "STOP [Space]", pygame.Rect(w - 250, h - 70, 230, 56))
        self.button("resume", "Resume [G]", pygame.Rect(w - 490, h - 70, 230, 56))
        self.button("end", "End [Esc]", pygame.Rect(w - 730, h - 70, 230, 56))

    def exit(self) -> dict[str, Any]:
        if not self.task.done:
            self.task.finish()
        summary = {**self.payload, "result": self.task.summary(),
                   "events": self.session.events(), "title": self.task.title}
        self.driver.close()
        if self.session_id is not None:
            self._record_trials()
            self.app.records.record_events(self.session_id, summary["events"])
            self.app.records.end_session(self.session_id)
            summary["session_id"] = self.session_id
        return summary

    def mouse_input(self) -> HumanInput:
        """The mouse as the patient's hand intent, mapped into the task's plane."""
        task = self.task
        view = common.view_for(self.app.surface, task)
        mx, my = pygame.mouse.get_pos()
        sx, sy = view.scene(mx, my)
        w, h = task.scene_size_m
        sx, sy = min(w, max(0.0, sx)), min(h, max(0.0, sy))
        g = task.goal()
        depth = task.map.to_scene(g.position_m)[2] if g is not None else task.hand_scene[2]
        target = task.map.to_device(sx, sy, depth)
        grip = self.grip_n if pygame.mouse.get_pressed()[0] else 0.0
        return HumanInput(target=target, stiffness_n_per_m=MOUSE_N_PER_M,
                          damping_ns_per_m=MOUSE_DAMPING_NS_PER_M,
                          max_force_n=MOUSE_MAX_FORCE_N, grip=grip / 200.0)

    def handle(self, event: pygame.event.Event) -> Transition | None:
        key = self.pressed(event)
        if event.type == pygame.KEYDOWN:
            key = {pygame.K_SPACE: "estop", pygame.K_e: "estop", pygame.K_g: "resume",
                   pygame.K_r: "reset", pygame.K_ESCAPE: "end"}.get(event.key, key)
        if event.type == pygame.MOUSEWHEEL:
            self.grip_n = min(GRIP_MAX_N, max(GRIP_STEP_N, self.grip_n + GRIP_STEP_N * event.y))
        if key == "estop":
            self.driver.estop()
        elif key == "reset":
            self.driver.reset()
        elif key == "resume":
            self.driver.reset()
            self.session.set_mode(self.session.mode)  # sends the field again: releases
        elif key == "end":
            return Transition("results")
        return None

    def update(self, dt: float) -> Transition | None:
        self.acc = min(self.acc + dt, MAX_CATCH_UP_FRAMES * FRAME_S)
        while self.acc >= FRAME_S - 1e-9 and not self.task.done:
            events = self.session.frame(self.mouse_input() if self.mouse else None)
            for ev in events:
                self.app.assets.play_event(ev.kind, ev.detail)
            self.acc -= FRAME_S
        self._record_trials()
        if self.task.done:
            return Transition("results")
        return None

    def draw(self, surface: pygame.Surface) -> None:
        self.task.draw(surface, self.app.assets)
        if self.mouse:
            common.text(surface, self.app.assets, f"mouse grip {self.grip_n:.0f} N (wheel)",
                        (20, surface.get_height() - 40), 26, common.MUTED)


class ResultsScene(Scene):
    """The session's trials and, for a recorded session, the report's plots (trends over
    the patient's sessions and this session's hand paths). On the patient's side it leads
    on to the plan's next task; in free play, to another round."""

    name = "results"

    def enter(self, payload: dict[str, Any]) -> None:
        self.image: pygame.Surface | None = None
        self._image_size: tuple[int, int] | None = None
        super().enter(payload)

    @property
    def planned(self) -> bool:
        return "plan_index" in self.payload and "patient_id" in self.payload

    def layout(self, size: tuple[int, int]) -> None:
        super().layout(size)
        w, h = size
        if self.planned:
            self.button("next", "Continue", pygame.Rect(w - 260, h - 90, 230, 60))
        else:
            self.button("again", "Play again", pygame.Rect(w - 760, h - 90, 230, 60))
            self.button("game", "Another task", pygame.Rect(w - 510, h - 90, 230, 60))
            self.button("quit", "Quit", pygame.Rect(w - 260, h - 90, 230, 60))
        sid = self.payload.get("session_id")
        if sid is not None and self._image_size != size:
            from game.render.report_view import report_surface
            from therapy.reports import report_image

            img_w, img_h = max(320, w - 700), max(240, h - 250)
            self.image = report_surface(report_image(self.app.db_path,
                                                     self.payload["patient_id"],
                                                     (img_w, img_h), session_id=sid))
            self._image_size = size

    def handle(self, event: pygame.event.Event) -> Transition | None:
        key = self.pressed(event)
        if self.planned:
            if key == "next" or (event.type == pygame.KEYDOWN and
                                 event.key in (pygame.K_RETURN, pygame.K_ESCAPE)):
                return Transition("today", {"plan_index": int(self.payload["plan_index"]) + 1})
            return None
        keep = {k: self.payload[k] for k in ("patient", "game", "level", "assist",
                                             "duration_s") if k in self.payload}
        if key == "again":
            return Transition("play", keep)
        if key == "game" or (event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE):
            return Transition("game", keep)
        if key == "quit":
            self.app.running = False
        return None

    def draw(self, surface: pygame.Surface) -> None:
        super().draw(surface)
        a = self.app.assets
        res = self.payload.get("result", {"score": 0, "trials": []})
        if "passive" in res:
            self._draw_passive(surface, res)
            return
        trials = res["trials"]
        ok = sum(t["success"] for t in trials)
        common.text(surface, a, f"{self.payload.get('title', '')} — level "
                    f"{self.payload.get('level', '')}", (60, 40), 52)
        common.text(surface, a, f"score {res['score']}    successful trials {ok} of "
                    f"{len(trials)}", (60, 100), 38, common.ACCENT)
        cols = ("trial", "result", "time [s]", "movement [s]", "path ratio", "peak [m/s]")
        xs: tuple[int, ...] = (60, 160, 480, 620, 800, 960)
        width = 26
        if self.image is not None:  # the plots take the right: a compact table
            cols, xs, width = cols[:3] + cols[4:5], (60, 130, 440, 540), 24
        for x, c in zip(xs, cols, strict=True):
            common.text(surface, a, c, (x, 160), 28, common.MUTED)
        for i, t in enumerate(trials[-12:]):
            y = 195 + i * 32
            plr = t["path_length_ratio"]
            row = (str(t["index"]), t["outcome"][:width], f"{t['duration_s']:.1f}",
                   f"{t['movement_time_s']:.1f}", "–" if plr is None or math.isnan(plr)
                   else f"{plr:.2f}", f"{t['peak_speed_mps']:.2f}")
            if self.image is not None:
                row = row[:3] + row[4:5]
            colour = common.GOOD if t["success"] else common.BAD
            for j, (x, c) in enumerate(zip(xs, row, strict=True)):
                common.text(surface, a, c, (x, y), 28, colour if j == 1 else common.INK)
        stops = [e for e in self.payload.get("events", []) if e["type"] in
                 ("protective_stop", "estop", "fault")]
        if stops:
            common.text(surface, a, f"robot stops: {len(stops)} — {stops[0]['reason']}",
                        (60, surface.get_height() - 140), 28, common.BAD)
        if self.image is not None:
            surface.blit(self.image, (surface.get_width() - self.image.get_width() - 20, 150))


    def _draw_passive(self, surface: pygame.Surface, res: dict[str, Any]) -> None:
        a = self.app.assets
        common.text(surface, a, "Passive motion", (60, 40), 52)
        if res.get("error"):
            common.text(surface, a, f"refused: {res['error']}", (60, 110), 30, common.BAD)
            return
        p = res.get("passive") or {}
        done = p.get("completion_time_s")
        common.text(surface, a, f"completed in {done:.1f} s" if done is not None
                    else "not completed", (60, 110), 38, common.GOOD if done else common.BAD)
        stops = p.get("stops", [])
        common.text(surface, a, f"spasm holds: {len(stops)}", (60, 170), 30)
        for i, st in enumerate(stops[:8]):
            common.text(surface, a, f"hold at {st['t_stop']:.1f} s, released "
                        f"{st['t_release']} s, resumed {st['t_resume']} s",
                        (80, 210 + 34 * i), 26, common.MUTED)
        err = p.get("max_joint_error_deg")
        if err:
            common.text(surface, a, "max joint error " + ", ".join(f"{e:.2f}" for e in err)
                        + " deg", (60, 500), 28)
        if self.image is not None:
            surface.blit(self.image, (surface.get_width() - self.image.get_width() - 20, 150))


class SceneManager:
    """Runs one scene at a time and hands payloads over on transitions."""

    def __init__(self, scenes: list[Scene], first: str,
                 unlocked: Callable[[], bool] = lambda: True) -> None:
        self.scenes = {s.name: s for s in scenes}
        self.unlocked = unlocked
        self.current = self.scenes[first]
        self.current.enter({})

    def go(self, t: Transition) -> None:
        if t.to not in self.scenes:
            raise ValueError(f"unknown scene {t.to!r}; scenes: {', '.join(self.scenes)}")
        if self.scenes[t.to].therapist_only and not self.unlocked():
            # the menu is locked: ask for the PIN, then go on where this was going
            t = Transition("pin", {"after": t.to, "after_payload": t.payload})
        handed = self.current.exit()
        nxt = self.scenes[t.to]
        self.current = nxt
        nxt.enter({**handed, **t.payload})

    def handle(self, event: pygame.event.Event) -> None:
        if event.type == pygame.VIDEORESIZE:
            self.current.layout(event.size)
            return
        t = self.current.handle(event)
        if t is not None:
            self.go(t)

    def update(self, dt: float) -> None:
        t = self.current.update(dt)
        if t is not None:
            self.go(t)

    def draw(self, surface: pygame.Surface) -> None:
        self.current.draw(surface)
