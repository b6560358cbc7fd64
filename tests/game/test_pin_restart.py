"""The PIN lockout and the recovery code in the window (issue 13, section 2), driven with
posted pygame events (SDL dummy driver) on the records of a temporary directory.

Five wrong PINs, the App closed, a new App opened on the same database: its PIN screen
says "locked" with the remaining time at once and refuses the right PIN; "Forgot PIN?"
takes the recovery code written down at set-up (wrong codes count towards the same lock)
and sets a new PIN, showing a new code; the old PIN and the old code are dead. A
database set up before recovery codes existed gets one after a right PIN. Each count is
in the database when its message is put on screen. The screens of every step lay out
at 800x600 (the window's minimum) and 1920x1080.
"""

from __future__ import annotations

import re
import sqlite3
import time
from pathlib import Path

import pygame
import pygame_gui
import pytest

from tests.game.test_layout import layout_problems
from tests.game.ui import PIN, drawn_text, make_app, press, type_into
from therapy.auth import RECOVERY_ALPHABET, hash_pin, verify_pin, verify_recovery_code
from therapy.records import apply_migration

NEW_PIN = "cortex-77"
CODE_RE = re.compile(f"[{RECOVERY_ALPHABET}]{{4}}(?:-[{RECOVERY_ALPHABET}]{{4}}){{3}}")
LOCK_S = 30.0  # the first lock, after 5 failures


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def stored(db: Path) -> tuple[int, float | None] | None:
    """The lockout row as a second, independent connection sees it (committed data)."""
    conn = sqlite3.connect(db)
    try:
        row = conn.execute("SELECT failures, locked_until FROM pin_lockout").fetchone()
    finally:
        conn.close()
    return None if row is None else (row[0], row[1])


def texts(app) -> list[str]:
    return [t for _, t in drawn_text(app)]


def shown_code(app) -> str:
    """The one recovery code drawn on the screen."""
    [code] = [t for t in texts(app) if CODE_RE.fullmatch(t)]
    return code


def enter_finished(app, entry) -> None:
    """Enter pressed in an entry (the event pygame_gui posts)."""
    app.process(pygame.event.Event(pygame_gui.UI_TEXT_ENTRY_FINISHED,
                                   {"ui_element": entry, "text": entry.get_text()}))


def lays_out(app, *sizes: tuple[int, int]) -> None:
    for size in sizes:
        app.resize(size)
        problems = layout_problems(app)
        assert not problems, f"{app.scenes.current.mode} at {size}:\n" + "\n".join(problems)
    app.resize((1280, 720))


@pytest.mark.timeout(300)
def test_the_lock_survives_closing_the_window_and_the_code_sets_a_new_pin(tmp_path):
    db = tmp_path / "records.sqlite3"
    app = make_app(tmp_path, Clock())
    try:
        # --- first start: the PIN and the recovery code, shown on the set-up screen
        press(app, "therapist")
        s = app.scenes.current
        assert s.name == "pin" and s.setup
        code = shown_code(app)
        lays_out(app, (800, 600), (1920, 1080))
        assert shown_code(app) == code  # the same code after a resize
        type_into(app, s.entries["pin"], PIN)
        type_into(app, s.entries["repeat"], PIN)
        enter_finished(app, s.entries["repeat"])  # Enter does not confirm the code ...
        assert app.records.get_credential() is None and s.setup
        assert "written down" in s.message
        assert s.buttons["ok"].text == "Written down — create PIN"
        press(app, "ok")  # ... the button does
        assert app.scenes.current.name == "therapist" and app.unlocked
        assert verify_recovery_code(code, app.records.get_recovery())
        press(app, "lock")
        # --- five wrong PINs; each count is committed when its message is shown
        press(app, "therapist")
        pin = app.scenes.current
        seen: list[tuple[str, tuple | None]] = []
        real_refuse = pin.refuse
        pin.refuse = lambda key, message: (seen.append((message, stored(db))),
                                           real_refuse(key, message))
        for i in range(5):
            type_into(app, pin.entries["pin"], f"wrong{i}00")
            t_before = time.time()
            press(app, "ok")
        t_after = time.time()
        assert [count for _, (count, _) in seen] == [1, 2, 3, 4, 5]
        assert "Wrong PIN (4 of 5" in seen[3][0] and "Locked for 30 s" in seen[4][0]
        until = seen[4][1][1]
        assert t_before + LOCK_S <= until <= t_after + LOCK_S  # wall clock, epoch seconds
    finally:
        app.close()

    # --- a new window on the same records: locked, with the time that is left
    clock = Clock()
    app = make_app(tmp_path, clock)
    try:
        press(app, "therapist")
        pin = app.scenes.current
        assert pin.name == "pin" and not pin.setup and pin.mode == "enter"
        [words] = [t for t in texts(app) if t.startswith("Locked: try again in")]
        left = int(re.fullmatch(r"Locked: try again in (\d+) s\.", words).group(1))
        assert LOCK_S - (time.time() - t_before) - 1 <= left <= LOCK_S, words
        lays_out(app, (800, 600), (1920, 1080))
        type_into(app, pin.entries["pin"], PIN)  # the right PIN, while locked
        press(app, "ok")
        assert app.scenes.current is pin and not app.unlocked and "Locked" in pin.error
        assert stored(db)[0] == 5
        clock.t += LOCK_S + 1.0
        # --- "Forgot PIN?": the recovery code, through the same lockout
        press(app, "forgot")
        assert pin.mode == "recover" and pin.title() == "Forgot PIN: recovery code"
        lays_out(app, (800, 600), (1920, 1080))
        type_into(app, pin.entries["code"], "1234")  # cannot be a code: not a guess
        press(app, "ok")
        assert "16 letters and digits" in pin.error and stored(db)[0] == 5
        type_into(app, pin.entries["code"], "AAAA-BBBB-CCCC-DDDD")  # a wrong code
        press(app, "ok")
        assert pin.error == "Wrong recovery code. Locked for 1 min."  # the 6th failure
        assert stored(db)[0] == 6
        type_into(app, pin.entries["code"], code)  # the right one, while locked
        press(app, "ok")
        assert pin.mode == "recover" and "Locked" in pin.error
        clock.t += 61.0
        type_into(app, pin.entries["code"], code.lower().replace("-", " "))  # as typed
        press(app, "ok")
        assert pin.mode == "newpin" and stored(db) == (0, None)
        new_code = shown_code(app)
        assert new_code != code
        lays_out(app, (800, 600), (1920, 1080))
        assert shown_code(app) == new_code
        type_into(app, pin.entries["pin"], NEW_PIN)
        type_into(app, pin.entries["repeat"], NEW_PIN + "x")
        press(app, "ok")
        assert "differ" in pin.error and verify_pin(PIN, app.records.get_credential())
        type_into(app, pin.entries["pin"], NEW_PIN)
        type_into(app, pin.entries["repeat"], NEW_PIN)
        press(app, "ok")
        assert app.scenes.current.name == "therapist" and app.unlocked
        assert "old recovery code no longer works" in app.scenes.current.message
        record, recovery = app.records.get_credential(), app.records.get_recovery()
        assert verify_pin(NEW_PIN, record) and not verify_pin(PIN, record)
        assert verify_recovery_code(new_code, recovery)
        assert not verify_recovery_code(code, recovery)
        # --- the old code is dead (and counts); the new PIN opens the menu
        press(app, "lock")
        press(app, "therapist")
        pin = app.scenes.current
        press(app, "forgot")
        type_into(app, pin.entries["code"], code)
        press(app, "ok")
        assert pin.mode == "recover" and "Wrong recovery code (1 of 5" in pin.error
        press(app, "back")
        assert pin.mode == "enter"
        type_into(app, pin.entries["pin"], NEW_PIN)
        press(app, "ok")
        assert app.scenes.current.name == "therapist" and stored(db) == (0, None)
    finally:
        app.close()
    raw = b"".join(p.read_bytes() for p in tmp_path.iterdir() if p.name.startswith(db.name))
    for secret in (PIN, NEW_PIN, code, new_code, code.replace("-", "")):
        assert secret.encode() not in raw, secret


@pytest.mark.timeout(300)
def test_a_database_from_before_recovery_codes_gets_one_after_the_pin(tmp_path):
    db = tmp_path / "records.sqlite3"
    conn = sqlite3.connect(db, isolation_level=None)
    for version in (1, 2, 3, 4):  # the schema before recovery codes and the lockout
        apply_migration(conn, version)
    conn.execute("INSERT INTO credential (id, record, updated_at) VALUES (1, ?, ?)",
                 (hash_pin(PIN), "2026-01-01T00:00:00+00:00"))
    conn.close()
    app = make_app(tmp_path, Clock())
    try:
        press(app, "therapist")
        pin = app.scenes.current
        type_into(app, pin.entries["pin"], PIN)
        press(app, "ok")
        assert pin.mode == "newcode" and not app.unlocked  # shown before the menu opens
        first = shown_code(app)
        lays_out(app, (800, 600), (1920, 1080))
        press(app, "back")  # "Not now": on to the menu, no code stored
        assert app.scenes.current.name == "therapist" and app.unlocked
        assert app.records.get_recovery() is None
        press(app, "lock")
        press(app, "therapist")
        type_into(app, pin.entries["pin"], PIN)
        press(app, "ok")
        assert pin.mode == "newcode"
        second = shown_code(app)
        assert second != first  # a new code each time; one shown is never stored
        assert pin.buttons["ok"].text == "Written down — go on"
        press(app, "ok")
        assert app.scenes.current.name == "therapist"
        assert verify_recovery_code(second, app.records.get_recovery())
        assert not verify_recovery_code(first, app.records.get_recovery())
        press(app, "lock")
        press(app, "therapist")
        type_into(app, pin.entries["pin"], PIN)
        press(app, "ok")
        assert app.scenes.current.name == "therapist"  # asked once, not again
    finally:
        app.close()


@pytest.mark.timeout(300)
def test_a_damaged_stored_record_is_refused_by_name_never_a_pass(tmp_path):
    from therapy.records import Records

    db = tmp_path / "records.sqlite3"
    with Records(db) as r:
        r.set_credential(hash_pin(PIN))
        # a recovery record that does not parse (edited by hand)
        r.conn.execute("UPDATE credential SET recovery = 'scrypt$n=2,r=1,p=1$AAAA$AAAA'")
    app = make_app(tmp_path, Clock())
    try:
        press(app, "therapist")
        pin = app.scenes.current
        press(app, "forgot")
        type_into(app, pin.entries["code"], "AAAA-BBBB-CCCC-DDDD")
        press(app, "ok")
        assert pin.mode == "recover" and "recovery code is damaged" in pin.error
        assert stored(db) is None  # not a guess: nothing counted
        press(app, "back")
        press(app, "back")
        assert app.scenes.current.name == "title"
        app.records.conn.execute("UPDATE credential SET record = 'scrypt$garbage'")
        press(app, "therapist")  # a damaged PIN record: a records error, never a set-up
        assert app.scenes.current.name == "title" and not app.unlocked
        assert "therapist credential is damaged" in app.records_problem()
        assert app.records.get_credential() == "scrypt$garbage"  # left as it was
    finally:
        app.close()
