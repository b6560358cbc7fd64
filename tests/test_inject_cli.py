"""`--inject` from the command line and the window (issue 13, section 3): each fault a
headless session or a passive run can make ends in the safety layer's stop for it, at
the injection's tick (feedback loss within 3 periods, the game stall within 350 ms),
exit 0 with the stop in the JSON, and the records keep every trial that ended before it
and the events up to it; what a run cannot make is refused up front, naming --inject;
and in the window a game stall and a killed servo process are stops the screen shows."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

import main
from device.state import Reason
from game.session import run_headless_session
from tests.game.ui import lockstep
from therapy.records import Records

ROOT = Path(__file__).resolve().parents[1]

STOPS = {  # kind -> (reason, status, latest stop after the injection [ms])
    "nan-sensor": (Reason.SENSOR_NONFINITE, "protective_stop", 2.0),
    "force-spike": (Reason.FORCE_LIMIT, "protective_stop", 2.0),
    "encoder-jump": (Reason.POSITION_IMPLAUSIBLE, "fault", 2.0),
    "feedback-loss": (Reason.FEEDBACK_LOST, "fault", 3.0),  # its timeout: 3 periods
    "game-stall": (Reason.GAME_STALLED, "protective_stop", 350.0),
}


def trial_end(t: dict) -> float:
    return t["t_start_s"] + t["duration_s"]


def check_recorded(db: Path, result: dict, t_inject: float, reference: list[dict]) -> None:
    """R holds exactly the trials the uninjected run ended before the injection, and the
    events up to the stop, the injection among them."""
    stop = result["stop"]
    with Records(db) as r:
        (session,) = r.sessions_for(f"virtual-{result['patient']}")
        assert session["end_reason"] == "interrupted"
        trials = r.trials_for(session["id"])
        events = r.events_for(session["id"])
    before = [t for t in reference if trial_end(t) <= t_inject]
    assert [t["outcome"] for t in trials] == [t["outcome"] for t in before]
    assert [t["t_start_s"] for t in trials] == pytest.approx([t["t_start_s"] for t in before])
    assert all(trial_end(t) <= t_inject + 1e-9 for t in trials)
    # nothing after the stop's 60 Hz frame (the task notes the stop at the frame's end)
    assert max(e["t"] for e in events) <= stop["t"] + 1 / 60 + 1e-9
    inj = [e for e in events if e["type"] == "injected"]
    assert len(inj) == 1 and inj[0]["t"] == pytest.approx(t_inject, abs=1e-3)
    assert any(e["type"] == stop["type"] and e["reason"] == stop["reason"]
               and e["t"] == pytest.approx(stop["t"]) for e in events)


def check_stop(result: dict, kind: str, t_inject: float) -> None:
    reason, status, within_ms = STOPS[kind]
    stop = result["stop"]
    assert result["ended"] == "device_stop"
    assert stop["kind"] == kind and stop["reason"] == reason.text and stop["type"] == status
    assert result["injected"][0]["t"] == pytest.approx(t_inject, abs=1e-3)
    assert 0.0 <= stop["after_injection_ms"] <= within_ms
    assert result["device_status"] == status


@pytest.mark.timeout(120)
def test_the_issue_command_ends_in_the_nan_stop_keeps_the_trials_and_exits_0(tmp_path):
    db, out = tmp_path / "R.sqlite3", tmp_path / "J.json"
    cmd = [sys.executable, "main.py", "--headless", "--game", "shelves", "--duration", "20",
           "--inject", "nan-sensor@6", "--db", str(db), "--json", str(out)]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=110)
    assert p.returncode == 0, p.stderr
    assert "stop: protective_stop at 6.000 s, 0 ms after the nan-sensor injection" in p.stdout
    result = json.loads(out.read_text())
    check_stop(result, "nan-sensor", 6.0)
    assert result["sim_time_s"] <= 6.0 + 1 / 60 + 1e-9  # ended in the frame of the stop
    reference = run_headless_session("shelves", duration_s=7.0)["trials"]
    assert any(trial_end(t) <= 6.0 for t in reference)  # something to keep
    check_recorded(db, result, 6.0, reference)


@pytest.fixture(scope="module")
def healthy_reference():
    """The uninjected run the injected ones must agree with up to their injection."""
    return run_headless_session("shelves", patient="healthy", duration_s=3.0)["trials"]


@pytest.mark.timeout(120)
@pytest.mark.parametrize("kind", ["force-spike", "encoder-jump", "feedback-loss",
                                  "game-stall"])
def test_each_generic_kind_ends_in_its_stop_with_the_records_before_it(tmp_path, kind,
                                                                       healthy_reference,
                                                                       capsys):
    db, out = tmp_path / "R.sqlite3", tmp_path / "J.json"
    t_inject = 2.5
    assert main.main(["--headless", "--patient", "healthy", "--duration", "3",
                      "--inject", f"{kind}@{t_inject}", "--db", str(db),
                      "--json", str(out)]) == 0
    assert f"injected {kind}" in capsys.readouterr().out
    result = json.loads(out.read_text())
    check_stop(result, kind, t_inject)
    assert any(trial_end(t) <= t_inject for t in healthy_reference)
    check_recorded(db, result, t_inject, healthy_reference)


@pytest.mark.timeout(120)
def test_a_passive_run_ends_in_the_injected_stop_and_exits_0(tmp_path, capsys):
    out = tmp_path / "J.json"
    # the exercise starts at 2.5 s of device time (the approach to the path's start)
    assert main.main(["--mode", "passive", "--period", "8", "--inject", "nan-sensor@2.6",
                      "--json", str(out)]) == 0
    assert "stop: protective_stop at 2.600 s" in capsys.readouterr().out
    result = json.loads(out.read_text())
    assert result["stop"]["reason"] == Reason.SENSOR_NONFINITE.text
    assert result["stop"]["after_injection_ms"] == 0.0
    assert result["completion_time_s"] is None and result["device_status"] == "protective_stop"
    kinds = [e["type"] for e in result["events"]]
    assert kinds.index("injected") < kinds.index("device_stop")


@pytest.mark.parametrize("argv, says", [
    (["--headless", "--inject", "overrun@1"], "overrun needs the real-time servo process"),
    (["--headless", "--inject", "servo-kill@1"], "servo-kill needs the real-time servo"),
    (["--headless", "--inject", "emcy@1"], "emcy needs --device can-emu"),
    (["--headless", "--inject", "bus-off@1"], "bus-off needs --device can-emu"),
    (["--mode", "passive", "--inject", "power-cut@1"], "power-cut needs --device can-emu"),
    (["--headless", "--inject", "bogus@1"], "unknown kind 'bogus'; valid kinds: nan-sensor"),
    (["--headless", "--inject", "nan-sensor@-1"], "the time must be"),
    (["--haptic-demo", "--inject", "nan-sensor@1"], "not --haptic-demo"),
])
def test_what_a_run_cannot_make_is_refused_naming_inject(argv, says, capsys, tmp_path):
    db = tmp_path / "R.sqlite3"
    with pytest.raises(SystemExit) as e:
        main.main([*argv, "--db", str(db)])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--inject" in err and says in err
    assert not db.exists()  # refused before anything was recorded


def test_a_fault_the_run_cannot_reach_is_refused_before_anything_is_recorded(tmp_path,
                                                                             capsys):
    db = tmp_path / "R.sqlite3"
    assert main.main(["--headless", "--duration", "5", "--inject", "nan-sensor@5",
                      "--db", str(db)]) == 2
    assert "--inject nan-sensor@5: at or after the session's end" in capsys.readouterr().err
    assert not db.exists()
    assert main.main(["--mode", "passive", "--period", "8", "--inject",
                      "nan-sensor@30"]) == 2
    assert "passive run's nominal end" in capsys.readouterr().err
    assert main.main(["--headless", "--inject", "encoder-jump:4@1", "--db", str(db)]) == 2
    assert "--inject encoder-jump:4@1: the robot has joints 1–3, not 4" in \
        capsys.readouterr().err
    assert not db.exists()


# ----------------------------------------------------------------------------- window


def drawn_text(app, monkeypatch) -> str:
    from game.render import common

    seen: list[str] = []
    real = common.text

    def spy(surface, assets, s, *a, **k):
        seen.append(s)
        return real(surface, assets, s, *a, **k)

    monkeypatch.setattr(common, "text", spy)
    app.frame(1 / 60)
    monkeypatch.setattr(common, "text", real)
    return " ".join(seen)


def frames_until(app, pred, timeout_s: float) -> None:
    """Run the window's frame loop at 60 Hz of wall time until pred() or the timeout."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not pred():
        t0 = time.monotonic()
        app.frame(1 / 60)
        time.sleep(max(0.0, 1 / 60 - (time.monotonic() - t0)))


@pytest.mark.timeout(120)
def test_the_window_shows_a_game_stall_then_a_killed_servo_as_stops(tmp_path, monkeypatch):
    import pygame

    from device.faults import parse_inject
    from device.safety import SafetyConfig
    from game.app import App, realtime_driver
    from game.scenes import Transition

    faults = parse_inject("game-stall@1.0,servo-kill@5.0")
    # the game watchdog at 1 s instead of 0.2 s: on a loaded test machine the window's
    # own first frames can be late by more than 0.3 s, which is a (real) stall too
    cfg = SafetyConfig(game_timeout_s=1.0)

    def factory(robot, seed, safety):
        return realtime_driver(robot, seed, cfg, inject=faults)

    pygame.init()
    app = App(driver_factory=lockstep, surface=pygame.Surface((1280, 720)), sound=False,
              db_path=tmp_path / "records.sqlite3", inject=faults)
    app.start()
    payload = {"game": "shelves", "level": 1, "duration_s": 30.0, "assist": "off",
               "patient": "moderate"}
    try:
        # warm up on the lockstep device (its injector fires nothing within 5 frames):
        # the scene's first frames import and cache what it draws, slow once
        app.scenes.go(Transition("play", payload))
        for _ in range(5):
            app.frame(1 / 60)
        app.scenes.go(Transition("title"))
        app.driver_factory = factory
        app.scenes.go(Transition("play", payload))
        play = app.scenes.current
        assert play.name == "play" and type(play.driver).__name__ == "RealtimeDriver"
        frames_until(app, lambda: play.session.hand.status != "ok", 10.0)
        hand = play.session.hand
        assert hand.status == "protective_stop" and hand.reason == Reason.GAME_STALLED.text
        assert "protective stop" in drawn_text(app, monkeypatch)
        events = play.session.events()
        stall = next(e for e in events if e["type"] == "injected")
        stop = next(e for e in events if e.get("reason") == Reason.GAME_STALLED.text)
        assert stall["kind"] == "game-stall" and stall["t"] >= 1.0
        # the watchdog's time after the last refresh, which came before the stall was seen
        limit = cfg.game_timeout_s + cfg.fade_out_s
        assert 0.0 < stop["t"] - stall["t"] <= limit + 2e-3
        # the killed servo: a fault the window shows, and nothing the therapist does
        # releases it
        frames_until(app, lambda: play.session.hand.status == "fault", 10.0)
        assert play.session.hand.reason == Reason.SERVO_LOST.text
        assert "Robot fault" in drawn_text(app, monkeypatch)
        play.resume()
        frames_until(app, lambda: False, 0.2)
        assert play.session.hand.status == "fault"
        events = play.session.events()
        assert [e["kind"] for e in events if e["type"] == "injected"] == ["game-stall",
                                                                         "servo-kill"]
        lost = [e for e in events if e.get("reason") == Reason.SERVO_LOST.text]
        assert len(lost) == 1 and lost[0]["type"] == "fault"
    finally:
        app.close()
