"""The robot-measured spasticity assessment in the window (`therapy.spasticity`), from the
therapist menu: the robot stretches the relaxed arm at each speed in turn while the
therapist watches the stretch, the force against the limit and the force–speed points;
at the end the fit is shown and stored with the patient.

`AssessScene` is entered with ``{"patient_id": ID}`` (and optionally ``"patient"``, a
virtual-patient SPEC, which starts at once; tests set ``PROTOCOL`` to a shorter one). It
opens on a choice of whose arm it measures: a virtual patient (healthy, mild, moderate,
severe: a demonstration on the simulated robot; its result is stored like any other).
As passive mode, the assessment decides its stop on the tick of the force crossing, so it
steps its own in-process lockstep device on the app's device (`therapy.passive.
passive_backend`: the simulator, or ``--device can-emu``); on real drives (``--device
can``) it is refused with that reason.

Keys while it runs (no on-screen control under the patient's hand): Space (or E) is the
e-stop (the assessment does not resume by itself), Esc ends it early (nothing stored
but the session, ended by the therapist). A stretch whose force crosses the limit stops
at once, holds, waits and returns the arm to the start, and counts as a measurement.
When the protocol completes, the session ("assessment") and its spasticity test are
written to the records; "Back" returns to the therapist menu. Drawing only reads state.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pygame

from device.servo import frame_ticks
from game import layout
from game.render import common
from game.scenes import MAX_CATCH_UP_FRAMES, Scene, Transition, draw_keys
from game.tasks.base import FRAME_S

TITLE = "Spasticity assessment"
WHO = ("healthy", "mild", "moderate", "severe")
STATE_COLOURS = {"moving": common.ACCENT, "holding": common.WARN, "waiting": common.WARN,
                 "finished": common.GOOD, "stopped": common.BAD}
STATE_TEXT = {"moving": "Stretching the arm", "holding": "Holding: force over the limit",
              "waiting": "Waiting, then back to the start", "finished": "Completed",
              "stopped": "Stopped"}


class AssessScene(Scene):
    """One spasticity assessment on its own lockstep device (module docstring)."""

    name = "assessment"
    therapist_only = True
    #: the protocol (None: `therapy.spasticity.AssessParams()`; tests set a shorter one)
    PROTOCOL: Any = None

    def enter(self, payload: dict[str, Any]) -> None:
        self.payload = dict(payload)
        self.pid: str = payload["patient_id"]
        self.robot_name = str(payload.get("robot", self.app.robot))
        self.error: str | None = None
        self.driver: Any = None
        self.run: Any = None
        self.spec: str | None = None
        self.saved: dict[str, Any] | None = None
        self.acc = 0.0
        self._frame = 0
        self._sid: int | None = None
        self._closed = False
        self.layout(self.app.size)
        if payload.get("patient") is not None:
            self.start(str(payload["patient"]))

    @property
    def stage(self) -> str:
        """"choice", "running", "done" (completed, stopped or ended) or "refused"."""
        if self.error is not None:
            return "refused"
        if self.run is None:
            return "choice"
        return "done" if self.run.done else "running"

    def start(self, who: str) -> None:
        """Open the device and begin the protocol with the virtual patient `who` (a
        SPEC); a refusal (real drives, a bad SPEC or protocol) is shown, nothing moves."""
        from device.robots import load_robot
        from device.servo import LockstepDriver
        from therapy.impairments import parse_patient_spec
        from therapy.passive import PASSIVE_DEVICES, passive_backend, passive_patient
        from therapy.spasticity import AssessmentRun, AssessParams, _protocol_dict, stretch_plan

        params = self.PROTOCOL or AssessParams()
        try:
            spec = parse_patient_spec(who)
            robot = load_robot(self.robot_name)
            stretch_plan(params, robot)
            if self.app.device not in PASSIVE_DEVICES:
                raise ValueError(
                    f"the assessment runs on {', '.join(PASSIVE_DEVICES)}, not "
                    f"{self.app.device!r}: its stretches are stepped tick by tick in the "
                    f"game, not yet in the real-time servo process that real drives need")
            backend = passive_backend(robot, self.app.seed, self.app.device)
        except ValueError as e:
            self.error = str(e)
            self.layout(self.app.size)
            return
        self.spec = str(spec)
        vp = passive_patient(spec, robot, self.app.seed, backend.grip_full_scale_n)
        self.driver = LockstepDriver(backend).open()
        self.run = AssessmentRun(params, self.driver, vp, seed=self.app.seed)
        self._sid = self.app.records.start_session(self.pid, self.robot_name, "assessment", {
            **_protocol_dict(params), "kind": "spasticity", "seed": self.app.seed,
            "patient": self.spec, "device": self.app.device})
        self.layout(self.app.size)

    # ------------------------------------------------------------------------- layout
    def layout(self, size: tuple[int, int]) -> None:
        super().layout(size)
        w, h = size
        stage = self.stage
        if stage == "choice":
            top = int(h * 0.36)
            area = pygame.Rect(w // 2 - 300, top, 600, h - common.FOOTER_H - 20 - top)
            cells = layout.grid(area, len(WHO) + 1, 1, gap=(12, 12), min_size=(200, 40),
                                max_size=(600, 64), order="rows")
            for key, r in zip((*WHO, "back"), cells, strict=True):
                self.button(key, "Back" if key == "back" else f"Virtual patient: {key}", r)
        elif stage == "refused":
            self.button("back", "Back to the therapist menu",
                        pygame.Rect(w // 2 - 200, h - common.FOOTER_H - 80, 400, 56))
        elif stage == "done":  # under the side panel, clear of the plot
            self.button("back", "Back to the therapist menu",
                        pygame.Rect(w - 420, h - common.FOOTER_H - 70, 400, 56))

    # -------------------------------------------------------------------------- logic
    def frame(self) -> None:
        run = self.run
        if run is None or run.done:
            return
        run.step(frame_ticks(self._frame))
        self._frame += 1
        if run.done:
            self._finish()

    def _finish(self) -> None:
        """Store what was measured (once): the session's events, the fit when the
        protocol completed, how it ended."""
        if self._sid is None or self.saved is not None:
            return
        from therapy.spasticity import _protocol_dict

        res = self.run.result()
        out = res.to_dict()
        records = self.app.records
        records.record_events(self._sid, out["events"])
        tid = None
        if res.fit is not None:
            tid = records.add_spasticity_test(self.pid, self.robot_name, out["fit"],
                                              out["stretches"], _protocol_dict(self.run.params),
                                              session_id=self._sid)
        how = ("completed" if res.completed else "ended_by_therapist"
               if self.run.end_reason == "ended" else "interrupted")
        records.end_session(self._sid, reason=how)
        self.saved = {"session_id": self._sid, "test_id": tid, "result": out}
        self.app.assets.play("success" if res.completed else "stop")
        self.layout(self.app.size)

    def update(self, dt: float) -> Transition | None:
        self.acc = min(self.acc + dt, MAX_CATCH_UP_FRAMES * FRAME_S)
        while self.acc >= FRAME_S - 1e-9:
            self.frame()
            self.acc -= FRAME_S
        return None

    def handle(self, event: pygame.event.Event) -> Transition | None:
        key = self.pressed(event)
        if key in WHO and self.stage == "choice":
            self.start(key)
            return None
        if key == "back":
            return Transition("therapist", {"patient_id": self.pid})
        if event.type == pygame.KEYDOWN and self.stage == "running":
            if event.key in (pygame.K_SPACE, pygame.K_e):
                self.driver.estop()
            elif event.key == pygame.K_ESCAPE:
                self.run.end("ended by the therapist")
                self._finish()
        elif event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE:
            return Transition("therapist", {"patient_id": self.pid})
        return None

    def exit(self) -> dict[str, Any]:
        if self.run is not None and not self.run.done:
            self.run.end("left the assessment")
            self._finish()
        if self.driver is not None and not self._closed:
            self.driver.close()  # the robot brakes
            self._closed = True
        return {"patient_id": self.pid}

    # ------------------------------------------------------------------------ drawing
    def draw(self, surface: pygame.Surface) -> None:
        a = self.app.assets
        w, h = surface.get_size()
        surface.fill(common.BG)
        self._header(surface)
        stage = self.stage
        if stage == "refused":
            common.banner(surface, a, "Assessment refused", common.BAD)
            r = pygame.Rect(60, h // 2 + 20, w - 120, 120)
            common.fit_text(surface, a, self.error or "", r, 26, common.INK, anchor="center")
            return
        if stage == "choice":
            from therapy.spasticity import AssessParams

            p = self.PROTOCOL or AssessParams()
            lines = (f"The robot stretches the relaxed arm ({p.direction}) at "
                     f"{len(p.speeds_m_s)} speeds, {p.repetitions} times each,",
                     "and measures the force the arm opposes. Whose arm?")
            for i, line in enumerate(lines):
                common.fit_text(surface, a, line, pygame.Rect(40, int(h * 0.22) + 40 * i,
                                                              w - 80, 36), 26, common.INK,
                                anchor="center")
            return
        run = self.run
        side = pygame.Rect(w - 420, common.HUD_H + 20, 400, h - common.HUD_H
                           - common.FOOTER_H - 40)
        plot = pygame.Rect(40, common.HUD_H + 40, side.x - 80,
                           h - common.HUD_H - common.FOOTER_H - 120)
        self._plot(surface, plot)
        self._side(surface, side)
        if stage == "running":
            draw_keys(surface, a, "Space: STOP  ·  Esc: end the assessment")
        if run.hand.status != "ok":
            common.banner(surface, a, f"Robot stopped ({run.hand.status.replace('_', ' ')}):"
                          " the assessment does not resume by itself", common.BAD)

    def _header(self, surface: pygame.Surface) -> None:
        a = self.app.assets
        common.header_band(surface)
        common.text(surface, a, f"{TITLE}  ·  {self.pid}", (16, 10), 34)
        who = self.spec or "choose whose arm"
        common.text(surface, a, f"patient: {who}   ·   robot: simulated {self.robot_name}",
                    (16, 42), 22, common.MUTED)

    def _plot(self, surface: pygame.Surface, r: pygame.Rect) -> None:
        """The force–speed points so far and, once fitted, the fit and its passive part."""
        a = self.app.assets
        pygame.draw.rect(surface, common.PANEL, r)
        pygame.draw.rect(surface, common.MUTED, r, 1)
        pts = [(s["speed_m_s"], s["force_n"], s["stopped"]) for s in self.run.result().stretches
               if s["speed_m_s"] is not None]
        v_step = 0.1
        v_max = v_step * math.ceil(max(self.run.params.speeds_m_s) * 1.05 / v_step)
        f_top = max([10.0] + [f * 1.1 for _, f, _ in pts])
        f_step = next(s for s in (2.0, 5.0, 10.0, 20.0, 50.0) if f_top / s <= 6)
        f_max = f_step * math.ceil(f_top / f_step)
        inner = r.inflate(-90, -80).move(25, -10)

        def px(v: float, f: float) -> tuple[int, int]:
            return (inner.x + int(inner.w * v / v_max),
                    inner.bottom - int(inner.h * min(max(f / f_max, -0.05), 1.05)))

        pygame.draw.line(surface, common.INK, inner.bottomleft, inner.bottomright, 2)
        pygame.draw.line(surface, common.INK, inner.bottomleft, inner.topleft, 2)
        for k in range(round(v_max / v_step) + 1):
            x, y = px(k * v_step, 0.0)
            common.text(surface, a, f"{k * v_step:.1f}", (x, y + 8), 20, common.MUTED,
                        anchor="midtop")
        for k in range(round(f_max / f_step) + 1):
            x, y = px(0.0, k * f_step)
            common.text(surface, a, f"{k * f_step:.0f}", (x - 8, y), 20, common.MUTED,
                        anchor="midright")
        common.text(surface, a, "hand speed [m/s]", (inner.centerx, inner.bottom + 36), 22,
                    common.INK, anchor="midtop")
        common.text(surface, a, "resisting force [N]", (inner.x, r.y + 8), 22, common.INK)
        fit = self.saved and self.saved["result"]["fit"]
        if fit:
            from therapy.spasticity import ReflexFit

            f = ReflexFit(fit["threshold_m_s"], None, fit["gain_ns_per_m"],
                          tuple(fit["gain_ci"]), fit["passive_n"],
                          fit["passive_damping_ns_per_m"], (0.0, 0.0), 0.0, 0, fit["reflex"])
            vs = np.linspace(0.0, v_max, 60)
            for values, colour in ((fit["passive_n"] + fit["passive_damping_ns_per_m"] * vs,
                                    common.STEEL), (f.predict(vs), common.BAD)):
                pygame.draw.lines(surface, colour, False,
                                  [px(float(v), float(y)) for v, y in zip(vs, values,
                                                                          strict=True)], 3)
        for v, f, stopped in pts:
            pygame.draw.circle(surface, common.WARN if stopped else common.ACCENT, px(v, f), 6)

    def _side(self, surface: pygame.Surface, r: pygame.Rect) -> None:
        a, run = self.app.assets, self.run
        x, y = r.x, r.y
        state = run.state
        common.text(surface, a, state.upper(), (x, y), 44, STATE_COLOURS[state])
        done_n, total = run.progress
        st = run.current
        detail = STATE_TEXT[state]
        act = run.activity
        if act == "approach":
            detail = "Moving to the start"
        elif act == "stretch" and st is not None:
            detail = f"Stretch {st.index + 1} of {total}: {st.speed_m_s:g} m/s"
        elif act in ("rest", "return"):
            detail = "Back to the start" if act == "return" else "Resting"
        elif state == "stopped":
            detail = {"device_stop": "The robot stopped (brake on)",
                      "ended": "Ended by the therapist"}.get(run.end_reason or "", "Stopped")
        common.fit_text(surface, a, detail, pygame.Rect(x, y + 48, r.w, 30), 24, common.INK)
        y += 100
        f, limit, full = run.force_n, run.params.force_limit_n, run.safety.force_limit_n
        common.text(surface, a, f"force {f:5.1f} N   limit {limit:g} N", (x, y), 26)
        common.force_bar(surface, pygame.Rect(x, y + 32, r.w - 20, 22), f, limit, full)
        y += 80
        common.text(surface, a, f"measured: {done_n} of {total} stretches", (x, y), 24)
        stopped = sum(1 for s in run.result().stretches if s["stopped"])
        if stopped:
            common.text(surface, a, f"stopped at the limit: {stopped}", (x, y + 30), 22,
                        common.WARN)
        y += 70
        fit = None if self.saved is None else self.saved["result"]["fit"]
        if self.saved is not None:
            if fit is None:
                lines = ["No fit: the protocol did not complete."]
            elif fit["reflex"]:
                (tlo, thi), (glo, ghi) = fit["threshold_ci"], fit["gain_ci"]
                lines = ["Stretch reflex",
                         f"threshold {fit['threshold_m_s']:.3f} m/s",
                         f"   (95 % CI {tlo:.3f} … {thi:.3f})",
                         f"gain {fit['gain_ns_per_m']:.2f} N·s/m",
                         f"   (95 % CI {glo:.2f} … {ghi:.2f})"]
            else:
                lines = ["No measurable stretch reflex",
                         f"gain 0 N·s/m (95 % bound {fit['gain_ci'][1]:.2f})"]
            if fit is not None:
                lines.append(f"passive {round(fit['passive_n'], 2) + 0.0:.2f} N + "
                             f"{fit['passive_damping_ns_per_m']:.2f} N·s/m × speed")
            for i, line in enumerate(lines):
                common.text(surface, a, line, (x, y), 24 if i == 0 else 22,
                            common.INK if i else STATE_COLOURS[state])
                y += 30
            if self.saved["test_id"] is not None:
                common.text(surface, a, f"stored as test {self.saved['test_id']}", (x, y + 6),
                            22, common.GOOD)

