"""Every command given a records file that is not what it should be (issue 13, section 1)
refuses it with ONE line on stderr naming the file and the problem, exit code 2, no
traceback, and leaves the file and its directory byte for byte as they were; `report`
and `export` only read, so they read a read-only file; bad arguments name their flag; a
passive run that ends in a stop says why."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest

import main
from tests.therapy.test_records_refusal import (
    KINDS,
    PID,
    PROBLEMS,
    READABLE,
    bad_files,
    snapshot,
    writable_again,
)

#: a command line per command, `{db}` the records file and `{out}` a writable directory
COMMANDS = {
    "headless": ["--headless", "--duration", "1", "--db", "{db}"],
    "report": ["report", "--patient", PID, "--out", "{out}/report.png", "--db", "{db}"],
    "export": ["export", "--out", "{out}/trials.csv", "--db", "{db}"],
    "calibrate": ["calibrate", "--patient", "healthy", "--db", "{db}"],
    "passive": ["--headless", "--mode", "passive", "--period", "8", "--size", "0.1",
                "--db", "{db}"],
    # without a display, the window's command line plays a headless session
    "window": ["--db", "{db}"],
}
READERS = ("report", "export")


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Path]]:
    root = tmp_path_factory.mktemp("bad")
    made = bad_files(root)
    yield made
    writable_again(root)


def run(argv: list[str], db: Path, out: Path, capsys) -> tuple[int, list[str]]:
    code = main.main([a.format(db=db, out=out) for a in argv])
    err = capsys.readouterr().err
    return code, [ln for ln in err.splitlines() if ln.strip()]


#: every (file kind, command) but a reader given a read-only file (the next test)
REFUSED = [(k, c) for k in KINDS for c in COMMANDS if not (k in READABLE and c in READERS)]


@pytest.mark.parametrize("kind, command", REFUSED, ids=[f"{k}-{c}" for k, c in REFUSED])
def test_a_bad_records_file_is_refused_in_one_line_and_not_touched(
        files, tmp_path, capsys, monkeypatch, kind: str, command: str) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    root = files["text"].parent
    before = snapshot(root)
    code, err = run(COMMANDS[command], files[kind], tmp_path, capsys)
    assert code == 2
    assert len(err) == 1, err
    assert err[0].startswith("error: ") and str(files[kind]) in err[0], err[0]
    assert PROBLEMS[kind] in err[0], err[0]
    assert snapshot(root) == before
    assert list(tmp_path.iterdir()) == []  # no report, no export, nothing else


@pytest.mark.parametrize("kind, command", [("readonly", "report"), ("readonly", "export"),
                                           ("readonly_dir", "export")])
def test_report_and_export_read_a_read_only_file(files, tmp_path, capsys, kind: str,
                                                 command: str) -> None:
    """(A report of the read-only directory's file opens it the same way as the export,
    `Records(readonly_ok=True)`, and costs ~10 s of drawing: left out.)"""
    root = files["text"].parent
    before = snapshot(root)
    code, err = run(COMMANDS[command], files[kind], tmp_path, capsys)
    assert (code, err) == (0, [])
    assert snapshot(root) == before
    (written,) = tmp_path.iterdir()
    assert written.stat().st_size > 0
    if command == "export":  # the 3 sessions × 4 trials of the records
        assert len(written.read_text(encoding="utf-8").splitlines()) == 1 + 12


@pytest.mark.parametrize("argv, flag, valid", [
    (["--headless", "--seed", "-5"], "--seed", "0..4294967295"),
    (["--headless", "--seed", "1.5"], "--seed", "0..4294967295"),
    (["--headless", "--seed", str(2**32)], "--seed", "0..4294967295"),
    (["calibrate", "--patient", "healthy", "--seed", "-5"], "--seed", "0..4294967295"),
    (["--headless", "--db", "{out}/r.sqlite3", "--record-as", ""], "--record-as",
     "[A-Za-z0-9_-]{1,64}"),
    (["--headless", "--db", "{out}/r.sqlite3", "--record-as", "P 001"], "--record-as",
     "[A-Za-z0-9_-]{1,64}"),
    (["calibrate", "--patient", "healthy", "--db", "{out}/r.sqlite3", "--record-as", "a/b"],
     "--record-as", "[A-Za-z0-9_-]{1,64}"),
])
def test_a_bad_argument_names_its_flag_and_what_is_valid(tmp_path, capsys, argv, flag,
                                                         valid) -> None:
    with pytest.raises(SystemExit) as exc:
        main.main([a.format(out=tmp_path) for a in argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}:" in err and valid in err, err
    assert "non-negative" not in err  # numpy's words, not the program's
    assert list(tmp_path.iterdir()) == []  # nothing recorded


def test_a_passive_run_is_recorded_in_its_db_as_the_window_records_one(tmp_path,
                                                                      capsys) -> None:
    """`--mode passive --db` records the run (it was silently not recorded): a "passive"
    session of the --record-as patient, its parameters, its events and the window's
    "passive_result" event with the completion time the JSON reports; an injected
    fault's stop ends its session "interrupted"."""
    from therapy.records import Records

    db, out = tmp_path / "r.sqlite3", tmp_path / "p.json"
    argv = ["--headless", "--mode", "passive", "--period", "8", "--size", "0.1",
            "--db", str(db), "--record-as", "P-7", "--json", str(out)]
    assert main.main(argv) == 0
    assert "recorded as session 1 in" in capsys.readouterr().out
    assert main.main(argv[:-2] + ["--inject", "nan-sensor@2.6"]) == 0
    result = json.loads(out.read_text())
    with Records(db) as rec:
        (first, second) = rec.sessions_for("P-7")
        assert (first["mode"], first["end_reason"]) == ("passive", "completed")
        assert second["end_reason"] == "interrupted"
        assert first["params"]["period_s"] == 8.0 and first["params"]["size_m"] == 0.1
        assert second["params"]["inject"] == "nan-sensor@2.6"
        done = [e for e in rec.events_for(first["id"]) if e["type"] == "passive_result"]
        assert len(done) == 1 and done[0]["detail"] == "completed"
        assert done[0]["completion_time_s"] == pytest.approx(result["completion_time_s"])
    assert result["db_session_id"] == 1


def test_a_passive_run_that_ends_in_a_stop_says_why(capsys) -> None:
    """A 150 N spasm 1 s into the path: the run holds as the hand force crosses the
    passive limit (60 N) and ends in the device's protective stop at its 120 N
    interaction limit; both are printed with their reason."""
    code = main.main(["--headless", "--mode", "passive", "--period", "8", "--size", "0.2",
                      "--patient", "healthy;spasm:at=1,for=2,force=150"])
    out = capsys.readouterr().out
    assert code == 0
    hold = [ln.strip() for ln in out.splitlines() if ln.strip().startswith("stop at")]
    assert len(hold) == 1 and "(hand force" in hold[0], out
    assert "N over the 60 N limit), not released" in hold[0], out
    end = [ln.strip() for ln in out.splitlines() if ln.strip().startswith("ended at")]
    assert len(end) == 1, out
    assert "device protective_stop: interaction force limit exceeded" in end[0], out
