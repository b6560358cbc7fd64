"""The spasticity assessment in the window: from the therapist menu, behind the PIN, a
virtual patient measured frame by frame on its own lockstep device, the fit shown and
stored with the patient; the e-stop and the early end; real drives refused."""

from __future__ import annotations

import pygame
import pytest

from game.assess_scene import AssessScene
from game.scenes import Transition
from tests.game.ui import drawn_text, key, make_app, press, unlock
from therapy.spasticity import AssessParams

SHORT = AssessParams(speeds_m_s=(0.03, 0.06, 0.3, 0.5), repetitions=1)


@pytest.fixture()
def app(tmp_path, monkeypatch):
    monkeypatch.setattr(AssessScene, "PROTOCOL", SHORT)
    a = make_app(tmp_path)
    yield a
    a.close()


def _patient(app, pid="P-001"):
    app.records.ensure_patient(pid)


def test_the_menu_opens_it_and_a_completed_assessment_is_stored(app):
    unlock(app)
    _patient(app)
    app.scenes.go(Transition("therapist", {"patient_id": "P-001"}))
    press(app, "assess")
    s = app.scenes.current
    assert s.name == "assessment" and s.stage == "choice"
    press(app, "severe")
    assert s.stage == "running"
    for _ in range(90 * 60):
        app.frame(1 / 60)
        if s.stage == "done":
            break
    assert s.stage == "done" and s.saved["test_id"] is not None
    app.frame(1 / 60)
    text = " ".join(t for _, t in drawn_text(app))
    assert "stretch reflex" in text.lower() and "stored as test" in text
    (t,) = app.records.spasticity_tests_for("P-001")
    assert t["reflex"] and t["session_id"] == s.saved["session_id"]
    assert app.records.get_session(t["session_id"])["end_reason"] == "completed"
    press(app, "back")
    assert app.scenes.current.name == "therapist"


def test_it_needs_the_pin(app):
    _patient(app)
    app.scenes.go(Transition("assessment", {"patient_id": "P-001"}))
    assert app.scenes.current.name == "pin"


def test_esc_ends_it_early_storing_the_session_but_no_fit(app):
    unlock(app)
    _patient(app)
    app.scenes.go(Transition("assessment", {"patient_id": "P-001", "patient": "moderate"}))
    s = app.scenes.current
    for _ in range(120):
        app.frame(1 / 60)
    key(app, pygame.K_ESCAPE)
    assert s.stage == "done" and s.saved["test_id"] is None
    assert app.records.spasticity_tests_for("P-001") == []
    assert app.records.get_session(s.saved["session_id"])["end_reason"] == \
        "ended_by_therapist"


def test_space_is_the_estop_and_it_does_not_resume(app):
    unlock(app)
    _patient(app)
    app.scenes.go(Transition("assessment", {"patient_id": "P-001", "patient": "mild"}))
    s = app.scenes.current
    for _ in range(60):
        app.frame(1 / 60)
    key(app, pygame.K_SPACE)
    for _ in range(60):
        app.frame(1 / 60)
    assert s.stage == "done" and s.run.end_reason == "device_stop"
    assert app.records.get_session(s.saved["session_id"])["end_reason"] == "interrupted"
    assert "does not resume" in " ".join(t for _, t in drawn_text(app))


def test_real_drives_are_refused_with_the_reason(app, monkeypatch):
    unlock(app)
    _patient(app)
    monkeypatch.setattr(app, "device", "can")
    app.scenes.go(Transition("assessment", {"patient_id": "P-001", "patient": "mild"}))
    s = app.scenes.current
    assert s.stage == "refused" and "the assessment runs on sim, can-emu" in s.error
    assert app.records.sessions_for("P-001") == []
    press(app, "back")
    assert app.scenes.current.name == "therapist"
