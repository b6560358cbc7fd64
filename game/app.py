"""The therapy-games window: pygame-ce display, pygame_gui, the scene manager and the
device driver.

`App` opens a resizable 1280×720 window, loads the assets (explicitly), opens the records
database (`therapy.records`; the user's data directory unless `db_path` is given) and
runs the scenes of `game.scenes` (the patient's side) and `game.menu` (the therapist's,
behind the PIN) at the display's pace while each scene steps its own logic at the fixed
60 Hz frame. It holds the session-wide state the scenes share: the records, the PIN gate
(failure count and lockout, in memory), whether the therapist menu is unlocked, and the
patient the therapist handed the patient's side to. The device is the simulated robot in
its own real-time servo process (`device.realtime.RealtimeDriver`), opened when a task
starts and closed when it ends; tests inject a lockstep driver factory
`factory(robot, seed, safety)` and render off-screen (`surface=`). `inject` (`--inject`,
`device.faults`) hands faults to each task's device, fired at T of its servo time; the
game-stall is the frame loop's own (`_game_stalled`).

Nothing the records do ends the window: each recorded session writes through a
`game.recorder.BackgroundRecorder` (in a thread of its own: queued, retried, rescued to
JSON at close), and any
other database error a scene meets is caught here, shown in a strip at the top of the
screen and the scene goes on (a scene that cannot be entered leads to the title). A
records file that cannot be used at all is refused at `start()` and the window runs the
refusal screen of `game.refusal` instead of the scenes, touching nothing.
Closing the window while a session is open (a device is running, or a patient's plan is
under way) asks for a confirmation on the keyboard (Y closes, N or Esc goes on), so a
click can never confirm it.
"""

from __future__ import annotations

import functools
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pygame
import pygame_gui

from game.assess_scene import AssessScene
from game.assets import ASSETS_DIR, Assets
from game.menu import (
    CalibrationScene,
    PatientEditScene,
    PinScene,
    PlanScene,
    ReportScene,
    SessionResultsScene,
    SettingsScene,
    TherapistScene,
)
from game.passive_scene import PassiveScene
from game.scenes import (
    GameScene,
    PatientScene,
    PlayScene,
    ResultsScene,
    SceneManager,
    TitleScene,
    TodayScene,
)

SIZE = (1280, 720)
MIN_SIZE = (800, 600)
#: height of the strip that tells the therapist recording is failing [px]
RECORDS_STRIP_H = 44
#: a database error a screen met stays on screen this long after it last happened [s]
DB_ERROR_SHOWN_S = 15.0


def realtime_driver(robot: str, seed: int, safety: Any = None, device: str = "sim",
                    config_path: str | None = None, inject: tuple[Any, ...] = ()) -> Any:
    """The device in its real-time servo process: the simulator, the CAN master against
    the drive emulator ("can-emu"), or real drives ("can", described by `config_path`);
    `inject`: `device.faults.Fault`s its servo loop and driver fire (`device.realtime`)."""
    from device.realtime import RealtimeDriver, ServoSpec
    from device.safety import SafetyConfig

    return RealtimeDriver(ServoSpec(robot=robot, seed=seed, backend=device,
                                    config_path=config_path,
                                    safety=safety or SafetyConfig(),
                                    faults=tuple(inject))).open()


class App:
    #: why the records file was refused at `start()` (one line naming the file), or None
    records_refused: str | None = None

    def __init__(self, robot: str = "rehab3d", seed: int = 0,
                 driver_factory: Callable[..., Any] = realtime_driver,
                 surface: pygame.Surface | None = None, sound: bool = True,
                 db_path: str | Path | None = None,
                 pin_clock: Callable[[], float] = time.monotonic,
                 device: str = "sim", config_path: str | None = None,
                 inject: tuple[Any, ...] = ()) -> None:
        from therapy.records import default_db_path

        self.robot = robot
        self.seed = seed
        self.device = device
        #: faults (`device.faults.Fault`) each task's device fires, at T of its servo time
        self.inject = tuple(inject or ())
        if driver_factory is realtime_driver and ((device, config_path) != ("sim", None)
                                                  or self.inject):
            driver_factory = functools.partial(realtime_driver, device=device,
                                               config_path=config_path,
                                               inject=self.inject)
        self.driver_factory = driver_factory
        self._offscreen = surface
        self._sound = sound
        self.running = False
        self.surface: pygame.Surface | None = surface
        self.size = SIZE if surface is None else surface.get_size()
        self.db_path = Path(db_path) if db_path is not None else default_db_path()
        self.records: Any = None
        self.pin_clock = pin_clock
        self.gate: Any = None
        self.unlocked = False
        self.active_patient: str | None = None
        #: sessions being written (`BackgroundRecorder`), each by a thread of its own
        self.recorders: list[Any] = []
        #: the last database error a scene met, and when (`time.monotonic`) it happened
        self.db_error: str | None = None
        self.db_error_t = -float("inf")
        #: the window's close button was pressed while a session is open
        self.confirm_close = False
        #: --inject game-stall: the fault, and the real-time drivers it stalls / stalled
        self._stall = next((f for f in self.inject if f.kind == "game-stall"), None)
        self._stalling: Any = None
        self._stall_done: Any = None
        self.rescued: list[Path] = []

    def open_recorder_records(self) -> Any:
        """A connection of the records for a recorder's writer thread (tests replace it to
        inject database faults)."""
        from therapy.records import Records

        return Records(self.db_path)

    def recorder(self, patient_id: str, robot: str, mode: str,
                 params: dict[str, Any]) -> Any:
        """A `game.recorder.BackgroundRecorder` for a new recorded session: its writes run
        in a thread on a connection of its own, so a slow or locked database never holds
        the frame loop (and with it the servo's stall watchdog)."""
        from game.recorder import BackgroundRecorder

        rec = BackgroundRecorder(self.open_recorder_records, patient_id, robot, mode,
                                 params)
        self.recorders.append(rec)
        return rec

    def records_problem(self) -> str | None:
        """What to tell the therapist about the records now (None when all is written)."""
        if self.records_refused is not None:
            return f"Records refused: {self.records_refused}"
        failing = [r for r in self.recorders if r.failing]
        if failing:
            n = sum(r.pending_trials for r in failing)
            return (f"Recording is failing ({failing[0].error}) — {n} trial"
                    f"{'s' if n != 1 else ''} kept in memory, retrying every second")
        if self.db_error is not None and \
                time.monotonic() - self.db_error_t < DB_ERROR_SHOWN_S:
            return f"Records error: {self.db_error}"
        return None

    def report_db_error(self, message: str) -> None:
        """A database error a screen met: shown for `DB_ERROR_SHOWN_S`, and on stderr."""
        self.db_error, self.db_error_t = message, time.monotonic()
        print(f"records: {message}", file=sys.stderr)

    def session_open(self) -> bool:
        """A device is running for the current scene, or a patient's plan is under way."""
        scene = self.scenes.current if getattr(self, "scenes", None) else None
        return (getattr(scene, "driver", None) is not None or self.active_patient is not None
                or any(r.pending for r in self.recorders))

    def open_driver(self, robot: str | None = None, safety: Any = None) -> Any:
        """The device for `robot` (default the app's) with `safety` limits (default the
        device's own). With `inject`, the real-time driver fires the faults itself; a
        lockstep driver (tests' factories) is wrapped in a `device.faults.LockstepInjector`
        with the faults lockstep can make (not overrun, servo-kill)."""
        driver = self.driver_factory(robot or self.robot, self.seed, safety)
        if self.inject and hasattr(driver, "step"):
            from device.faults import REALTIME_KINDS, LockstepInjector

            driver = LockstepInjector(driver, [f for f in self.inject
                                               if f.kind not in REALTIME_KINDS], self.device)
        return driver

    def pin_gate(self) -> Any:
        """The therapist PIN gate for the stored credential (made again after the PIN
        changed, `gate = None`). Its failure count and lock end are kept in the records
        (`Records.load_lockout` / `save_lockout`) and saved before an answer is shown, so
        they outlive a wrong entry, a closed window and a killed process; within a run
        the lock is timed on `pin_clock` (monotonic), across runs on the wall clock."""
        from therapy.auth import PinGate

        if self.gate is None:
            self.gate = PinGate(self.records.get_credential(), self.pin_clock,
                                store=self.records)
        return self.gate

    def patient_name(self, patient_id: str | None) -> str:
        """The display name of the patient (the id when it has none)."""
        if patient_id is None:
            return ""
        p = self.records.get_patient(patient_id)
        return p["display_name"] or p["id"]

    def start(self) -> None:
        """Open the records, then initialise pygame, the window (unless rendering
        off-screen), UI and assets. A records file `therapy.records.Records` refuses (not
        a database, another program's, damaged or truncated, newer, read-only), or that
        fails to open, is left untouched: `records_refused` says why (one line, also on
        stderr), the window opens on the title with it in the records strip, and
        `game.refusal` runs the scenes (every way on leads to the refusal screen)."""
        if self.records is None and self.records_refused is None:
            import sqlite3

            from therapy.records import Records, RecordsError

            try:
                self.records = Records(self.db_path)
            except (RecordsError, sqlite3.Error) as e:
                msg = " ".join(str(e).split())
                if str(self.db_path) not in msg:
                    msg = f"{self.db_path}: {type(e).__name__}: {msg}"
                self.records_refused = msg
                print(f"error: {msg}", file=sys.stderr)
        pygame.init()
        if self._offscreen is None:
            self.surface = pygame.display.set_mode(SIZE, pygame.RESIZABLE)
            where = {"sim": "simulated", "can-emu": "emulated CAN"}.get(self.device, "CAN")
            pygame.display.set_caption(f"Arm therapy games — {where} {self.robot}")
        elif pygame.display.get_surface() is None:
            # off-screen: pygame_gui converts its images to the display's pixel format,
            # so a (hidden, 1×1) display must exist
            pygame.display.set_mode((1, 1), pygame.HIDDEN)
        self.size = self.surface.get_size()
        self.ui = pygame_gui.UIManager(self.size, str(ASSETS_DIR / "theme.json"))
        self.assets = Assets.load(sound=self._sound)
        if self.records_refused is not None:
            from game.refusal import RefusalManager, RefusalScene

            self.scenes = RefusalManager([TitleScene(self), RefusalScene(self)], "title",
                                         unlocked=lambda: False,
                                         on_error=self.report_db_error)
            self.running = True
            return
        self.scenes = SceneManager(
            [TitleScene(self), TodayScene(self), PatientScene(self), GameScene(self),
             PlayScene(self), PassiveScene(self), ResultsScene(self), PinScene(self),
             TherapistScene(self), PatientEditScene(self), SettingsScene(self),
             PlanScene(self), CalibrationScene(self), AssessScene(self), ReportScene(self),
             SessionResultsScene(self)],
            "title", unlocked=lambda: self.unlocked, on_error=self.report_db_error)
        self.running = True

    def resize(self, size: tuple[int, int]) -> None:
        size = (max(MIN_SIZE[0], size[0]), max(MIN_SIZE[1], size[1]))
        if self._offscreen is None:
            self.surface = pygame.display.set_mode(size, pygame.RESIZABLE)
        else:
            self.surface = pygame.Surface(size)
        self.size = size
        self.ui.set_window_resolution(size)
        self.scenes.current.layout(size)

    def process(self, event: pygame.event.Event) -> None:
        if event.type == pygame.QUIT:
            if self.session_open():
                self.confirm_close = True
            else:
                self.running = False
            return
        if event.type == pygame.VIDEORESIZE:
            self.resize(event.size)
            return
        if self.confirm_close:  # only the keyboard answers; everything else waits
            if event.type == pygame.KEYDOWN and event.key == pygame.K_y:
                self.running = False
            elif event.type == pygame.KEYDOWN and event.key in (pygame.K_n, pygame.K_ESCAPE):
                self.confirm_close = False
            return
        self.ui.process_events(event)
        self._guarded(self.scenes.handle, event)

    def _guarded(self, fn: Callable[..., Any], *args: Any) -> None:
        """Run a scene hook; a database error is shown, never an exit."""
        from game.recorder import DB_ERRORS

        try:
            fn(*args)
        except DB_ERRORS as e:
            self.report_db_error(f"{type(e).__name__}: {e}")

    def frame(self, dt: float) -> None:
        """One display frame: update the scene and the UI, write what the recorders hold,
        draw both and the records' and the close confirmation's strips."""
        if not self._game_stalled():
            self._guarded(self.scenes.update, dt)
        for rec in list(self.recorders):
            if rec.ended and rec.pending == 0:
                rec.close()
                self.recorders.remove(rec)
        self.ui.update(dt)
        self._guarded(self.scenes.draw, self.surface)
        self.ui.draw_ui(self.surface)
        self._draw_strips(self.surface)

    def _game_stalled(self) -> bool:
        """--inject game-stall on a real-time device: from T of the scene's device time
        the frame loop stops updating the scene — no field, no keepalive reaches the
        servo — until the device reports its stop, which the scene then shows; once per
        device. (A lockstep device stalls in its `LockstepInjector`: the scene steps it.)"""
        stall = self._stall
        scenes = getattr(self, "scenes", None)
        drv = getattr(scenes.current, "driver", None) if scenes is not None else None
        if stall is None or drv is None or hasattr(drv, "step") or drv is self._stall_done:
            return False
        hand = drv.read()
        if hand.t < stall.t_s:
            return False
        if drv is not self._stalling:
            self._stalling = drv
            note = getattr(drv, "record_injection", None)
            if note is not None:
                note(stall)
        if hand.ok:
            return True
        self._stall_done = drv
        return False

    def _draw_strips(self, surface: pygame.Surface) -> None:
        from game.render import common

        problem = self.records_problem()
        w, h = surface.get_size()
        if problem is not None:
            r = pygame.Rect(0, 0, w, RECORDS_STRIP_H)
            pygame.draw.rect(surface, common.BAD, r)
            common.fit_text(surface, self.assets, problem, r.inflate(-24, -8), 26,
                            common.PANEL)
        if self.confirm_close:
            common.banner(surface, self.assets, "Close the program? The robot brakes; "
                          "played trials are kept.  Y: close   N: go on", common.WARN)

    def run(self, max_seconds: float | None = None) -> None:
        self.start()
        clock = pygame.time.Clock()
        t = 0.0
        try:
            while self.running:
                dt = clock.tick(60) / 1000.0
                t += dt
                for event in pygame.event.get():
                    self.process(event)
                self.frame(dt)
                pygame.display.flip()
                if max_seconds is not None and t >= max_seconds:
                    self.running = False
        finally:
            self.close()

    def close(self) -> None:
        """Close the current scene's device (the robot brakes), write what the recorders
        still hold (what cannot be written is rescued to JSON beside the database), close
        the records and pygame."""
        from game.recorder import DB_ERRORS

        if getattr(self, "scenes", None) is not None and hasattr(self.scenes.current,
                                                                  "driver"):
            try:
                self._guarded(self.scenes.current.exit)
            finally:
                self.scenes = None
        for rec in self.recorders:
            if not rec.close():
                try:
                    out = rec.rescue(self.db_path.parent)
                except OSError as e:
                    print(f"records: could not save the unsaved session of "
                          f"{rec.patient_id} ({e})", file=sys.stderr)
                    continue
                if out is not None:
                    self.rescued.append(out)
                    print(f"records: the database could not be written ({rec.error}); the "
                          f"session's unsaved writes are in {out}", file=sys.stderr)
        self.recorders = []
        if self.records is not None:
            try:
                self.records.close()
            except DB_ERRORS:
                pass
            self.records = None
        pygame.quit()
