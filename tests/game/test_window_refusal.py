"""The window given a records file it cannot use (issue 13, section 1): it opens anyway,
says in the records strip that the file was refused, and every way on from the title
(the therapist menu, Quit) is a screen naming the file and the problem; it stays usable
(Back) and closable (its button, the window's close), and the file is not touched.
Before, `App.start` raised for most of these and opened a damaged file as if it were
sound (the therapist menu then set a PIN in it). Driven with posted events on the SDL
dummy driver (`tests.game.ui`)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pygame
import pytest

from game.app import RECORDS_STRIP_H, App
from tests.game.ui import drawn_text, lockstep, press
from tests.therapy.test_records_refusal import (
    KINDS,
    PROBLEMS,
    bad_files,
    snapshot,
    writable_again,
)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Path]]:
    root = tmp_path_factory.mktemp("bad")
    made = bad_files(root)
    yield made
    writable_again(root)


def open_app(db: Path) -> App:
    pygame.init()
    app = App(driver_factory=lockstep, surface=pygame.Surface((1280, 720)), sound=False,
              db_path=db)
    app.start()
    return app


def text_on_screen(app: App) -> str:
    return " ".join(s for _, s in drawn_text(app))


@pytest.mark.parametrize("kind", KINDS)
def test_the_window_shows_the_refusal_and_stays_usable(files, kind: str, capsys) -> None:
    db = files[kind]
    root = files["text"].parent
    before = snapshot(root)
    app = open_app(db)
    try:
        assert app.records is None and app.records_refused is not None
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error:")]
        assert len(err) == 1 and str(db) in err[0] and PROBLEMS[kind] in err[0], err
        strip = [s for r, s in drawn_text(app) if r.bottom <= RECORDS_STRIP_H]
        assert strip and strip[0].startswith("Records refused: "), strip
        assert app.scenes.current.name == "title"

        press(app, "therapist")
        assert app.scenes.current.name == "refusal"  # never the PIN over that file
        shown = text_on_screen(app)
        assert f"File: {db}" in shown, shown
        assert PROBLEMS[kind].split(" (")[0] in shown, shown
        press(app, "back")
        assert app.scenes.current.name == "title" and app.running

        press(app, "quit")  # the patient's side's Quit: no PIN to ask without records
        assert app.scenes.current.name == "refusal"
        press(app, "quit")
        assert not app.running
    finally:
        app.close()
    assert snapshot(root) == before


def test_the_windows_close_button_closes_it(files) -> None:
    app = open_app(files["damaged"])
    try:
        app.frame(1 / 60)
        app.process(pygame.event.Event(pygame.QUIT, {}))
        assert not app.running and not app.confirm_close  # no session: nothing to confirm
    finally:
        app.close()
