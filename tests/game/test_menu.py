"""The therapist menu, driven with posted pygame events (SDL dummy driver) on the lockstep
device with the records in a temporary directory: the PIN's first-start creation and its
lockout, patients created/edited/archived, a setting changed (and a bad one refused with
its range), a plan saved, a workspace calibrated, a report shown, and the patient's side
playing the assigned plan with those settings while it cannot reach the menu."""

from __future__ import annotations

import logging

import numpy as np
import pygame
import pygame_gui
import pytest

from game.scenes import Transition
from tests.game.ui import (
    PIN,
    choose,
    choose_option,
    drawn_text,
    key,
    make_app,
    opened,
    press,
    type_into,
    unlock,
)


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture()
def clock() -> Clock:
    return Clock()


@pytest.fixture()
def app(tmp_path, clock):
    a = make_app(tmp_path, clock)
    yield a
    a.close()


def new_patient(app, pid: str, name: str, side: str = "left", notes: str = "") -> None:
    press(app, "new")
    s = app.scenes.current
    assert s.name == "patient_edit"
    type_into(app, s.entries["id"], pid)
    type_into(app, s.entries["display_name"], name)
    choose(app, s.drops["affected_side"], side)
    if notes:
        type_into(app, s.entries["notes"], notes)
    press(app, "save")
    assert app.scenes.current.name == "therapist", s.error


def test_first_start_creates_the_pin_and_only_its_scrypt_record_is_stored(app, tmp_path,
                                                                          caplog, capsys):
    caplog.set_level(logging.DEBUG)
    assert app.records.get_credential() is None
    press(app, "therapist")
    pin_scene = app.scenes.current
    assert pin_scene.name == "pin" and pin_scene.setup
    type_into(app, pin_scene.entries["pin"], "12345")  # too short
    type_into(app, pin_scene.entries["repeat"], "12345")
    press(app, "ok")
    assert app.scenes.current is pin_scene and "at least 6 characters" in pin_scene.error
    type_into(app, pin_scene.entries["pin"], PIN)
    type_into(app, pin_scene.entries["repeat"], PIN + "0")
    press(app, "ok")
    assert "differ" in pin_scene.error and app.records.get_credential() is None
    assert pin_scene.entries["pin"].get_text() == ""  # a typed PIN does not linger
    type_into(app, pin_scene.entries["pin"], PIN)
    type_into(app, pin_scene.entries["repeat"], PIN)
    press(app, "ok")
    assert app.scenes.current.name == "therapist" and app.unlocked
    assert app.records.get_credential().startswith("scrypt$n=16384,r=8,p=1$")
    new_patient(app, "P-007", "Ada Example")
    app.records.conn.execute("PRAGMA wal_checkpoint(FULL)")
    for f in tmp_path.iterdir():
        assert PIN.encode() not in f.read_bytes(), f
    out = capsys.readouterr()
    assert PIN not in caplog.text + out.out + out.err


def test_menu_scenes_need_the_pin_and_lock_out_after_five_failures(app, clock):
    unlock(app)
    press(app, "lock")
    assert app.scenes.current.name == "title" and not app.unlocked
    for scene in ("therapist", "settings", "plan", "calibration", "report", "patient",
                  "game", "patient_edit"):
        app.scenes.go(Transition(scene, {"patient_id": "x"}))
        assert app.scenes.current.name == "pin", scene  # never the scene itself
        key(app, pygame.K_ESCAPE)
    press(app, "therapist")
    pin = app.scenes.current
    for i in range(5):
        type_into(app, pin.entries["pin"], f"wrong{i}00")
        press(app, "ok")
    assert "Locked for 30 s" in pin.error
    type_into(app, pin.entries["pin"], PIN)  # the right PIN, while locked: refused
    press(app, "ok")
    assert app.scenes.current is pin and not app.unlocked
    clock.t += 29.0
    type_into(app, pin.entries["pin"], PIN)
    press(app, "ok")
    assert app.scenes.current is pin
    clock.t += 1.5
    type_into(app, pin.entries["pin"], PIN)
    press(app, "ok")
    assert app.scenes.current.name == "therapist"


def test_patients_are_created_edited_and_archived(app):
    unlock(app)
    new_patient(app, "P-001", "Ada", "left", "shoulder pain in flexion")
    new_patient(app, "P-002", "Bo", "right")
    press(app, "new")
    s = app.scenes.current
    type_into(app, s.entries["id"], "P-001")  # duplicate: refused, nothing changes
    press(app, "save")
    assert app.scenes.current is s and "duplicate patient id" in s.error
    press(app, "cancel")
    t = app.scenes.current
    t.selected = "P-001"
    press(app, "edit")
    e = app.scenes.current
    assert e.entries["display_name"].get_text() == "Ada"
    type_into(app, e.entries["display_name"], "Ada L.")
    press(app, "save")
    assert app.records.get_patient("P-001")["display_name"] == "Ada L."
    assert app.records.get_patient("P-001")["notes"] == "shoulder pain in flexion"
    t = app.scenes.current
    t.selected = "P-002"
    press(app, "archive")
    assert app.records.get_patient("P-002")["archived"]
    assert [p["id"] for p in t.patients()] == ["P-001"]  # hidden from the list
    press(app, "archived")
    assert [p["id"] for p in t.patients()] == ["P-001", "P-002"]
    t.selected = "P-002"
    press(app, "start")  # an archived patient cannot be handed a session
    assert app.scenes.current is t and "archived" in t.error
    assert len(app.records.sessions_for("P-002")) == 0


def test_settings_are_validated_on_entry_and_saved(app):
    unlock(app)
    new_patient(app, "P-001", "Ada")
    press(app, "settings")
    s = app.scenes.current
    assert s.name == "settings" and s.task == "shelves"
    choose(app, s.drops["task"], "stove")
    assert s.task == "stove"
    type_into(app, s.entries["level"], "7")
    press(app, "save")
    assert "difficulty must be a whole number in 1–5; got '7'" in s.error
    assert app.records.get_settings("P-001", "stove") is None  # nothing saved
    type_into(app, s.entries["level"], "3")
    type_into(app, s.entries["force_limit_n"], "130")
    press(app, "save")
    assert "force limit must be a number in 20–120 N" in s.error
    type_into(app, s.entries["force_limit_n"], "80")
    choose(app, s.drops["strategy"], "resist")
    type_into(app, s.entries["resist_damping_ns_per_m"], "25")
    type_into(app, s.entries["arm_support_pct"], "60")
    app.resize((1400, 800))  # rebuilding the widgets keeps what was typed
    press(app, "save")
    assert s.error == "" and "Saved" in s.message
    st = app.records.get_settings("P-001", "stove")
    assert (st["level"], st["strategy"], st["force_limit_n"], st["arm_support_pct"],
            st["resist_damping_ns_per_m"]) == (3, "resist", 80.0, 60.0, 25.0)


def test_patient_side_plays_the_plan_with_the_settings_and_records_it(app):
    unlock(app)
    new_patient(app, "P-001", "Ada")
    app.records.set_settings("P-001", "eggs", {"task": "eggs", "level": 2,
                                               "strategy": "assist", "force_limit_n": 90.0,
                                               "arm_support_pct": 50.0})
    press(app, "plan")
    p = app.scenes.current
    press(app, "clear")
    choose(app, p.drops["task"], "eggs")
    type_into(app, p.entries["duration_s"], "30")
    press(app, "add")
    choose(app, p.drops["task"], "shelves")
    type_into(app, p.entries["duration_s"], "10")  # below 30 s: refused
    press(app, "add")
    assert "session length must be a number in 30–1800 s" in p.error and len(p.plan) == 1
    type_into(app, p.entries["duration_s"], "45")
    press(app, "add")
    press(app, "save")
    assert app.records.get_plan("P-001") == [{"task": "eggs", "duration_s": 30.0},
                                             {"task": "shelves", "duration_s": 45.0}]
    press(app, "back")
    press(app, "start")
    assert app.scenes.current.name == "title" and not app.unlocked
    assert app.active_patient == "P-001"
    press(app, "start")
    today = app.scenes.current
    assert today.name == "today"
    press(app, "go")
    play = app.scenes.current
    assert play.name == "play"
    assert (play.task.name, play.task.level, play.session.mode) == ("eggs", 2, "assist")
    assert play.session.arm_support == 0.5 and play.task.duration_s == 30.0
    assert opened[-1].core.safety.config.force_limit_n == 90.0
    for _ in range(12 * 60):
        app.frame(1 / 60)
    n_trials = len(play.task.trials)
    assert play.recorder.wait_idle(10.0)  # written by the recorder's thread as they end
    [sess] = app.records.sessions_for("P-001")
    assert len(app.records.trials_for(sess["id"])) == n_trials  # recorded as they end
    key(app, pygame.K_ESCAPE)
    res = app.scenes.current
    assert res.name == "results" and "eggs cracked into the pan" in res.lines()[0][0]
    app.frame(1 / 60)
    assert sess["params"]["game"] == "eggs" and sess["params"]["force_limit_n"] == 90.0
    assert app.records.get_session(sess["id"])["ended_at"] is not None
    press(app, "next")
    today = app.scenes.current
    assert today.name == "today" and today.index == 1
    # the patient's side never reaches the menu without the PIN
    key(app, pygame.K_ESCAPE)
    press(app, "therapist")
    assert app.scenes.current.name == "pin"


def test_calibration_then_the_tasks_lay_out_in_the_calibrated_box(app):
    unlock(app)
    new_patient(app, "P-001", "Ada")
    app.scenes.go(Transition("calibration", {"patient_id": "P-001", "patient": "severe"}))
    cal = app.scenes.current
    assert cal.name == "calibration"
    for _ in range(120 * 60):
        app.frame(1 / 60)
        if cal.saved is not None:
            break
    assert cal.saved is not None, cal.cal.prompt
    app.frame(1 / 60)
    [c] = app.records.calibrations_for("P-001")
    assert c["volume_m3"] > 0 and c["box"] is not None
    press(app, "end")
    assert app.scenes.current.name == "therapist"
    assert opened[-1].backend.is_open is False
    press(app, "start")
    press(app, "start")
    press(app, "go")
    play = app.scenes.current
    assert play.layout_source == "calibrated"
    lo, hi = c["box"]
    assert np.all(play.task.workspace.lower >= lo - 1e-9)
    assert np.all(play.task.workspace.upper <= hi + 1e-9)


def test_report_scene_shows_the_plots(app):
    unlock(app)
    new_patient(app, "P-001", "Ada")
    press(app, "report")
    r = app.scenes.current
    assert r.name == "report" and r.image is not None
    app.frame(1 / 60)
    assert pygame.surfarray.array3d(app.surface).std() > 5.0
    press(app, "back")
    assert app.scenes.current.name == "therapist"


def test_a_passive_plan_item_runs_seed_000s_passive_mode_and_is_recorded(app):
    unlock(app)
    new_patient(app, "P-001", "Ada")
    app.records.set_settings("P-001", "stove", {"task": "stove", "strategy": "passive",
                                                "passive_hold_n": 50.0})
    app.records.set_plan("P-001", [{"task": "stove", "duration_s": 30.0}])
    press(app, "start")
    press(app, "start")
    press(app, "go")
    ps = app.scenes.current
    assert ps.name == "passive" and ps.error is None
    assert ps.params.force_limit_n == 50.0 and ps.params.period_s == 30.0
    assert ps.params.size_m == pytest.approx(0.32)  # 0.8 × rehab3d's 0.40 m box depth
    for _ in range(40 * 60):
        app.frame(1 / 60)
        if ps.run.done:
            break
    res = ps.run.result()
    assert res.completion_time_s == pytest.approx(30.0, abs=0.05)
    key(app, pygame.K_ESCAPE)
    assert app.scenes.current.name == "results"
    app.frame(1 / 60)
    [sess] = app.records.sessions_for("P-001")
    assert sess["mode"] == "passive" and sess["ended_at"] is not None
    [done] = [e for e in app.records.events_for(sess["id"]) if e["type"] == "passive_result"]
    assert done["completion_time_s"] == pytest.approx(30.0, abs=0.05)
    assert sess["end_reason"] == "completed" and sess["params"]["plan_index"] == 0
    press(app, "next")  # the plan moves on after a passive item too
    today = app.scenes.current
    assert today.name == "today" and today.index == 1 and today.position.states == ["done"]


def test_a_foreign_database_is_refused_before_the_window_and_left_untouched(tmp_path):
    """The window does not open such a file: it names the problem (the refusal screen,
    tests/game/test_window_refusal.py) and leaves the file as it was."""
    from game.app import App

    bad = tmp_path / "records.sqlite3"
    bad.write_bytes(b"not a database at all\n" * 50)
    before = bad.read_bytes()
    app = App(surface=pygame.Surface((800, 600)), sound=False, db_path=bad)
    app.start()
    assert app.records is None and "not an SQLite database" in app.records_refused
    app.close()
    assert bad.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["records.sqlite3"]


# -- the form's fixes: task switching, messages at their fields, ids, display names -----------
def _settings(app):
    unlock(app)
    new_patient(app, "P-001", "Ada")
    press(app, "settings")
    s = app.scenes.current
    assert s.name == "settings"
    return s


def test_switching_the_task_shows_and_saves_that_tasks_own_settings(app):
    s = _settings(app)
    assert s.task == "shelves"
    type_into(app, s.entries["level"], "4")
    type_into(app, s.entries["force_limit_n"], "70")
    choose_option(app, s.drops["strategy"], "aan")
    press(app, "save")
    assert s.error == "", s.error
    choose_option(app, s.drops["task"], "stove")  # no stored settings: the defaults
    assert s.task == "stove"
    assert s.entries["level"].get_text() == "1"
    assert s.entries["force_limit_n"].get_text() == "120"
    assert s.drops["strategy"].selected_option == ("no robot help", "none")
    assert s.drops["task"].selected_option == ("Stove", "stove")
    type_into(app, s.entries["level"], "2")
    type_into(app, s.entries["resist_damping_ns_per_m"], "30")
    press(app, "save")
    assert "Saved the Stove settings" in s.message
    choose_option(app, s.drops["task"], "shelves")  # back: its own stored values
    assert s.entries["level"].get_text() == "4"
    assert s.entries["force_limit_n"].get_text() == "70"
    assert s.entries["resist_damping_ns_per_m"].get_text() == "15"
    assert s.drops["strategy"].selected_option == ("assist as needed", "aan")
    press(app, "save")
    shelves = app.records.get_settings("P-001", "shelves")
    stove = app.records.get_settings("P-001", "stove")
    assert (shelves["level"], shelves["force_limit_n"], shelves["strategy"],
            shelves["resist_damping_ns_per_m"]) == (4, 70.0, "aan", 15.0)
    assert (stove["level"], stove["force_limit_n"], stove["strategy"],
            stove["resist_damping_ns_per_m"]) == (2, 120.0, "none", 30.0)


def assert_shown_at(app, field: str, words: str) -> None:
    """The current scene's message `words` is drawn right beside or below the widget of
    `field`, that widget is framed in red, and no other text says it."""
    from game.render import common

    s = app.scenes.current
    widget = (s.entries.get(field) or s.drops.get(field)).rect
    texts = drawn_text(app)
    near = [(r, t) for r, t in texts if 0 <= r.top - widget.bottom <= 40
            or (0 <= r.left - widget.right <= 40 and r.colliderect(widget.inflate(400, 0)))]
    said = " ".join(t for _, t in near)
    assert words in said, (words, texts)
    assert all(words not in t for r, t in texts if (r, t) not in near)  # not also elsewhere
    for x, y in ((widget.x - 4, widget.centery), (widget.right + 3, widget.centery),
                 (widget.centerx, widget.y - 4), (widget.centerx, widget.bottom + 3)):
        assert tuple(app.surface.get_at((x, y)))[:3] == common.BAD, (x, y)


def test_a_refused_setting_is_shown_at_its_row_with_its_range(app):
    s = _settings(app)
    type_into(app, s.entries["force_limit_n"], "150")
    press(app, "save")
    assert s.error_field == "force_limit_n"
    assert_shown_at(app, "force_limit_n", "force limit must be a number in 20–120 N; got")
    assert app.records.get_settings("P-001", "shelves") is None
    type_into(app, s.entries["force_limit_n"], "90")
    press(app, "save")  # a success goes to the status line; no field is marked any more
    assert s.error_field is None and "Saved" in s.message
    texts = drawn_text(app)
    assert any("Saved the Shelves settings of P-001" in t for _, t in texts)
    assert tuple(app.surface.get_at((s.entries["force_limit_n"].rect.x - 4,
                                     s.entries["force_limit_n"].rect.centery)))[:3] != \
        (190, 40, 40)


def test_a_refused_patient_id_is_shown_at_the_id_and_nothing_is_created(app):
    unlock(app)
    press(app, "new")
    s = app.scenes.current
    type_into(app, s.entries["id"], "P 001")
    type_into(app, s.entries["display_name"], "Ada")
    press(app, "save")
    assert app.scenes.current is s and s.error_field == "id"
    assert "patient id may contain only letters, digits, '-' and '_'" in s.error
    assert_shown_at(app, "id", "may contain only letters, digits")
    assert app.records.list_patients(include_archived=True) == []
    type_into(app, s.entries["id"], "P-001")
    press(app, "save")
    assert app.scenes.current.name == "therapist"
    assert [p["id"] for p in app.records.list_patients()] == ["P-001"]
    press(app, "new")  # a duplicate id is also shown at the id
    s = app.scenes.current
    type_into(app, s.entries["id"], "P-001")
    press(app, "save")
    assert s.error_field == "id"
    assert_shown_at(app, "id", "duplicate patient id")


def test_a_refused_plan_length_and_a_wrong_pin_are_shown_at_their_entries(app):
    unlock(app)
    new_patient(app, "P-001", "Ada")
    press(app, "plan")
    p = app.scenes.current
    type_into(app, p.entries["duration_s"], "10")
    press(app, "add")
    assert p.error_field == "duration_s"
    assert_shown_at(app, "duration_s", "session length must be a number in 30–1800 s")
    press(app, "back")
    press(app, "lock")
    press(app, "therapist")
    pin = app.scenes.current
    type_into(app, pin.entries["pin"], "not-the-pin")
    press(app, "ok")
    assert pin.error_field == "pin"
    assert_shown_at(app, "pin", "Wrong PIN (1 of 5")


def test_drop_downs_and_free_play_show_names_and_keep_the_identifiers(app):
    from game.labels import MODE_NAMES, RESIST_NAMES, ROBOT_NAMES
    from therapy.settings import CHOICES

    s = _settings(app)
    for field, names in (("strategy", MODE_NAMES), ("robot", ROBOT_NAMES),
                         ("resist_kind", RESIST_NAMES)):
        assert s.drops[field].options_list == [(names[o], o) for o in CHOICES[field]]
    assert s.drops["strategy"].selected_option == ("no robot help", "none")
    shown = [b.text for d in s.drops.values() for b in d.get_container().elements
             if isinstance(b, pygame_gui.elements.UIButton)]
    assert "no robot help" in shown and "3-DOF end-effector (rehab3d)" in shown
    assert not any("_" in t for t in shown), shown
    choose_option(app, s.drops["strategy"], "error_aug")
    choose_option(app, s.drops["robot"], "wrex5")
    choose_option(app, s.drops["resist_kind"], "elastic")
    app.resize((1300, 760))  # a re-layout keeps the identifiers and shows the names
    assert s.drops["strategy"].selected_option == ("error augmentation", "error_aug")
    press(app, "save")
    st = app.records.get_settings("P-001", "shelves")
    assert (st["strategy"], st["robot"], st["resist_kind"]) == ("error_aug", "wrex5",
                                                                "elastic")
    press(app, "back")
    press(app, "free")
    press(app, "mouse")
    g = app.scenes.current
    assert g.name == "game"
    helps = {k: b.text for k, b in g.buttons.items() if k.startswith("assist:")}
    assert helps == {f"assist:{m}": MODE_NAMES[m] for m in
                     ("off", "assist", "resist", "channel", "error_aug", "aan")}
    press(app, "assist:error_aug")
    assert g.choice["assist"] == "error_aug"
    press(app, "play")
    assert app.scenes.current.name == "play" and app.scenes.current.session.mode == \
        "error_aug"


def test_the_therapist_menu_opens_the_session_results_of_the_selected_patient(app):
    unlock(app)
    new_patient(app, "P-001", "Ada")
    t = app.scenes.current
    assert t.buttons["results"].text == "Session results"
    event = pygame.event.Event(pygame_gui.UI_BUTTON_PRESSED,
                               {"ui_element": t.buttons["results"]})
    assert t.handle(event) == Transition("session_results", {"patient_id": "P-001"})


def test_quitting_asks_for_the_pin_with_the_same_lockout(app, clock):
    unlock(app)  # creates the PIN
    press(app, "lock")
    app.scenes.go(Transition("pin", {"after": "quit"}))
    pin = app.scenes.current
    assert pin.name == "pin"
    assert any(t == "Quit — therapist PIN" for _, t in drawn_text(app))
    assert pin.buttons["ok"].text == "Quit"
    press(app, "back")
    assert app.scenes.current.name == "title" and app.running
    app.scenes.go(Transition("pin", {"after": "quit"}))
    pin = app.scenes.current
    for i in range(5):
        type_into(app, pin.entries["pin"], f"wrong{i}00")
        press(app, "ok")
    assert "Locked for 30 s" in pin.error and app.running
    type_into(app, pin.entries["pin"], PIN)  # the right PIN while locked: refused
    press(app, "ok")
    assert app.running and "Locked" in pin.error
    clock.t += 31.0
    type_into(app, pin.entries["pin"], PIN)
    press(app, "ok")
    assert not app.running and not app.unlocked
    assert app.scenes.current is pin  # nothing else was entered
