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
`factory(robot, seed, safety)` and render off-screen (`surface=`).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pygame
import pygame_gui

from game.assets import ASSETS_DIR, Assets
from game.menu import (
    CalibrationScene,
    PatientEditScene,
    PinScene,
    PlanScene,
    ReportScene,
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


def realtime_driver(robot: str, seed: int, safety: Any = None, device: str = "sim",
                    config_path: str | None = None) -> Any:
    """The device in its real-time servo process: the simulator, the CAN master against
    the drive emulator ("can-emu"), or real drives ("can", described by `config_path`)."""
    from device.realtime import RealtimeDriver, ServoSpec
    from device.safety import SafetyConfig

    return RealtimeDriver(ServoSpec(robot=robot, seed=seed, backend=device,
                                    config_path=config_path,
                                    safety=safety or SafetyConfig())).open()


class App:
    def __init__(self, robot: str = "rehab3d", seed: int = 0,
                 driver_factory: Callable[..., Any] = realtime_driver,
                 surface: pygame.Surface | None = None, sound: bool = True,
                 db_path: str | Path | None = None,
                 pin_clock: Callable[[], float] = time.monotonic,
                 device: str = "sim", config_path: str | None = None) -> None:
        from therapy.records import default_db_path

        self.robot = robot
        self.seed = seed
        self.device = device
        if driver_factory is realtime_driver and (device, config_path) != ("sim", None):
            driver_factory = functools.partial(realtime_driver, device=device,
                                               config_path=config_path)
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

    def open_driver(self, robot: str | None = None, safety: Any = None) -> Any:
        """The device for `robot` (default the app's) with `safety` limits (default the
        device's own)."""
        return self.driver_factory(robot or self.robot, self.seed, safety)

    def pin_gate(self) -> Any:
        """The therapist PIN gate (one per app run: its lockout outlives a wrong entry)."""
        from therapy.auth import PinGate

        if self.gate is None:
            self.gate = PinGate(self.records.get_credential(), self.pin_clock)
        return self.gate

    def patient_name(self, patient_id: str | None) -> str:
        """The display name of the patient (the id when it has none)."""
        if patient_id is None:
            return ""
        p = self.records.get_patient(patient_id)
        return p["display_name"] or p["id"]

    def start(self) -> None:
        """Open the records (a corrupt, foreign or newer database raises `RecordsError`
        before any window opens, and is left untouched), then initialise pygame, the
        window (unless rendering off-screen), UI and assets."""
        if self.records is None:
            from therapy.records import Records

            self.records = Records(self.db_path)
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
        self.scenes = SceneManager(
            [TitleScene(self), TodayScene(self), PatientScene(self), GameScene(self),
             PlayScene(self), PassiveScene(self), ResultsScene(self), PinScene(self),
             TherapistScene(self), PatientEditScene(self), SettingsScene(self),
             PlanScene(self), CalibrationScene(self), ReportScene(self)],
            "title", unlocked=lambda: self.unlocked)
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
            self.running = False
            return
        if event.type == pygame.VIDEORESIZE:
            self.resize(event.size)
            return
        self.ui.process_events(event)
        self.scenes.handle(event)

    def frame(self, dt: float) -> None:
        """One display frame: update the scene and the UI, draw both."""
        self.scenes.update(dt)
        self.ui.update(dt)
        self.scenes.draw(self.surface)
        self.ui.draw_ui(self.surface)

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
        """Close the current scene's device (the robot brakes), the records and pygame."""
        if getattr(self, "scenes", None) is not None and hasattr(self.scenes.current,
                                                                  "driver"):
            try:
                self.scenes.current.exit()
            finally:
                self.scenes = None
        if self.records is not None:
            self.records.close()
            self.records = None
        pygame.quit()
