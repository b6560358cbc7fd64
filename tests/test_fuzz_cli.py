"""Property tests (hypothesis) of the command line, `main.main(argv)`: argument
combinations drawn from the real flag vocabulary (`main.build_parser()`'s options and
the `report`, `calibrate` and `export` subcommands), each with valid, boundary and
random values (paths that exist, are missing, are directories, are too long for the
file system, carry undecodable bytes; numbers at and beyond their limits, NaN, inf,
huge; unknown names), in random order, with abbreviations and `--flag=value`.

The long-running work is replaced by recorders (`main.run_headless`, `main.run_passive`,
`game.app.App`, `game.haptic_window.HapticWindow`, `therapy.reports.build_report`,
`therapy.calibration.run_headless_calibration` / `save_calibration`,
`therapy.export.export_trials`), so no session runs. Properties:

- `main` returns 0 or 2, or exits through argparse with 0 (help) or 2 (a usage error);
  no other exception leaves it, and a refusal (2) says why on stderr;
- what it dispatches is valid: known game, robot, patient, assist mode and device, a
  finite duration in (0, MAX_DURATION_S], a seed >= 0, a level 1..5, an arm support in
  0..100 %, an existing directory for every output, a patient id for `--record-as`.

stdout and stderr are UTF-8 streams with the terminal's error handlers (strict and
backslashreplace), so printing what a user typed behaves as it does in a shell.
Deterministic (`derandomize=True`).
"""

from __future__ import annotations

import io
import math
import sys
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

import main

FUZZ = settings(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])
REPO = Path(__file__).resolve().parents[1]
LONG = "n" * 300  # one path component beyond NAME_MAX (255)


class Dispatched(list):
    """What the command dispatched: (worker, arguments) in order."""


# --------------------------------------------------------------------- the sandbox
@pytest.fixture(scope="module")
def sandbox(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory with a records database, a text file, a CSV and nothing else."""
    root = tmp_path_factory.mktemp("cli")
    from therapy.records import Records

    with Records(root / "records.sqlite3") as r:
        r.add_patient("P001")
    (root / "notes.txt").write_text("not a database\n")
    (root / "sub").mkdir()
    return root


def _mostly(valid: st.SearchStrategy[str], odd: st.SearchStrategy[str]
            ) -> st.SearchStrategy[str]:
    """Valid values three times in four, so that most argument lists get past the
    parser and the checks after it run; odd ones otherwise."""
    return st.one_of(valid, valid, valid, odd)


def _paths(*names: str) -> st.SearchStrategy[str]:
    """Path arguments: relative names (the test runs in the sandbox), or odd ones: the
    sandbox's other files, missing directories, a directory, empty, a component too
    long for the file system, undecodable bytes (a non-UTF-8 argv)."""
    return _mostly(st.sampled_from(names), st.sampled_from(
        ["", ".", "sub", "missing/x.out", "notes.txt", "records.sqlite3", LONG,
         f"sub/{LONG}/x", f"{LONG}.json", f"{LONG}.pdf", "\udcff\udcfe.json",
         "sub/\udcff.pdf", "\udcff.csv", "/proc/self/no-such", "-", "--db"]))


_TEXT = st.text(max_size=12)
_ODD_NUM = st.one_of(
    st.sampled_from(["0", "-0", "-1", "-5", "1e-300", "100.0001", "3600.0001", "1e309",
                     "nan", "inf", "-inf", "", " 5", "1_0", "0x10", "\u0663",
                     "99999999999999999999999999", "9" * 5000]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-10**20, 10**20).map(str), _TEXT)


def _num(*valid: str) -> st.SearchStrategy[str]:
    return _mostly(st.sampled_from(valid), _ODD_NUM)


def _names(valid: tuple[str, ...]) -> st.SearchStrategy[str]:
    return _mostly(st.sampled_from(valid), st.sampled_from(
        [*(v.upper() for v in valid), "", "none", " " + valid[0]]) | _TEXT)


_RECORD_AS = _mostly(st.sampled_from(["P001", "P-2_x", "new-patient"]),
                     st.sampled_from(["", " ", "a" * 65, "é", "P 1", "../x"]) | _TEXT)

#: value strategies of the main parser's options, by option string (flags without a
#: value are recognised from the parser itself, so new options need no entry)
MAIN_VALUES: dict[str, st.SearchStrategy[str]] = {
    "--game": _names(main.GAMES), "--robot": _names(main.ROBOTS),
    "--patient": _names(main.PATIENTS) | st.sampled_from(
        ["moderate;spasm:at=12.3,for=8.3,force=70", "healthy;spasm:at=1e308,for=1,force=1",
         "mild;", "severe;spasm:force=1e400"]),
    "--mode": _names(main.MODES), "--path": _names(main.PATHS),
    "--plane": _names(main.PLANES), "--size": _num("0.4", "0.2", "0.05"),
    "--period": _num("32", "8", "1e-3"), "--force-limit": _num("60", "119.9", "120"),
    "--wait": _num("4", "0"), "--slow-factor": _num("0.5", "1"),
    "--assist": _names(main.ASSIST), "--resist-kind": _names(main.RESIST_KINDS),
    "--arm-support": _num("0", "50", "100"), "--level": _num("1", "3", "5", "6"),
    "--duration": _num("60", "0.001", "3600", "1e-9"),
    "--seed": _num("0", "3", "4294967295", "18446744073709551616"),
    "--json": _paths("out.json", "sub/out.json"),
    "--db": _paths("records.sqlite3", "new.sqlite3", "sub/new.sqlite3"),
    "--record-as": _RECORD_AS,
    "--device": _names(main.DEVICES),
    "--config": _mostly(st.sampled_from([str(REPO / "assets/can/rehab3d.toml"),
                                         str(REPO / "assets/can/wrex5.toml")]),
                        st.sampled_from(["missing.toml", "sub", "notes.txt", LONG])),
    "--inject": _mostly(st.sampled_from(["nan-sensor@6", "force-spike@1,feedback-loss@2",
                                         "emcy:0x2310@3", "bus-off@1", "servo-kill@2"]),
                        st.sampled_from(["bogus@1", "nan-sensor@-1", "nan-sensor@nan",
                                         "nan-sensor", "@", "", "nan-sensor@1e400"]) | _TEXT),
}
SUB_VALUES: dict[str, dict[str, st.SearchStrategy[str] | None]] = {
    "report": {"--patient": _mostly(st.just("P001"), st.sampled_from(["P404", ""]) | _TEXT),
               "--out": _paths("r.pdf", "r.png", "r.PDF", "sub/r.pdf", "r.txt"),
               "--db": _paths("records.sqlite3", "notes.txt", "new.sqlite3")},
    "calibrate": {"--patient": _names(main.PATIENTS), "--robot": _names(main.ROBOTS),
                  "--seed": MAIN_VALUES["--seed"],
                  "--db": _paths("records.sqlite3", "cal.sqlite3"),
                  "--record-as": _RECORD_AS},
    "export": {"--out": _paths("e.csv", "sub/e.csv"), "--deidentify": None,
               "--db": _paths("records.sqlite3", "notes.txt"),
               "--patient": _mostly(st.just("P001"), st.sampled_from(["P404", ""]) | _TEXT)},
}


REQUIRED = {"report": ("--patient", "--out"), "calibrate": ("--patient",),
            "export": ("--out",)}


@cache
def main_options() -> dict[str, bool]:
    """Every option string of the main parser: whether it takes a value."""
    out = {}
    for action in main.build_parser()._actions:
        for opt in action.option_strings:
            out[opt] = action.nargs != 0
    return out


@st.composite
def argv(draw: st.DrawFn) -> list[str]:
    sub = draw(st.sampled_from([None] * 5 + list(SUB_VALUES)))
    if sub is None:
        takes = main_options()
        values = MAIN_VALUES
    else:
        takes = {k: v is not None for k, v in SUB_VALUES[sub].items()} | {"-h": False}
        values = {k: v for k, v in SUB_VALUES[sub].items() if v is not None}
    out = [] if sub is None else [sub]
    # the usual start, often, so that dispatch is reached: a headless or passive run,
    # a subcommand's required options
    if sub is None:
        out += draw(st.sampled_from([[], ["--headless"], ["--headless"], ["--mode", "passive"]]))
    else:
        for opt in REQUIRED[sub]:
            if draw(st.integers(0, 9)):
                out += [opt, draw(values[opt])]
    for _ in range(draw(st.integers(0, 4))):
        opt = draw(st.sampled_from(sorted(takes)))
        if not draw(st.integers(0, 9)):  # now and then an odd token instead
            opt = draw(st.sampled_from(["--", "--nope", "x", "--se", "--dur", "--s", "-"]))
        if opt in ("-h", "--help") and draw(st.integers(0, 3)):
            continue  # help only now and then
        if not takes.get(opt, False):
            out.append(opt)
            continue
        value = draw(values.get(opt, _TEXT))
        form = draw(st.sampled_from(["spaced"] * 16 + ["equals"] * 2 + ["missing", "abbrev"]))
        if form == "equals":
            out.append(f"{opt}={value}")
        elif form == "missing":
            out.append(opt)
        elif form == "abbrev" and len(opt) > 5:
            out += [opt[:5], value]
        else:
            out += [opt, value]
    return out


# ----------------------------------------------------------------- the recorders
def _valid_seed(seed: Any) -> None:
    assert isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0, seed
    limit = getattr(main, "MAX_SEED", None)
    assert limit is None or seed <= limit
    np.random.default_rng(seed)  # numpy takes it


def _valid_dir_of(path: Any) -> None:
    if path:
        assert Path(path).parent.is_dir(), path


def _valid_common(args: Any) -> None:
    assert args.robot in main.ROBOTS and args.device in main.DEVICES
    _valid_seed(args.seed)
    _valid_dir_of(args.json)
    _valid_dir_of(args.db)
    if args.record_as is not None:
        from therapy.records import PATIENT_ID_PATTERN

        assert args.db and PATIENT_ID_PATTERN.fullmatch(args.record_as), args.record_as


def _run_headless(dispatched: Dispatched):
    def run(args: Any, announce: str) -> int:
        _valid_common(args)
        assert args.game in main.GAMES and args.patient in main.PATIENTS
        assert args.assist in main.ASSIST and args.resist_kind in main.RESIST_KINDS
        assert args.device in ("sim", "can-emu")
        assert math.isfinite(args.duration) and 0 < args.duration <= main.MAX_DURATION_S
        assert args.level in (1, 2, 3, 4, 5)
        assert math.isfinite(args.arm_support) and 0.0 <= args.arm_support <= 100.0
        dispatched.append(("headless", args))
        print(announce)
        return 0
    return run


def _run_passive(dispatched: Dispatched):
    def run(args: Any) -> int:
        from device.safety import SafetyConfig
        from therapy.impairments import parse_patient_spec
        from therapy.passive import PassiveParams

        _valid_common(args)
        assert args.device in ("sim", "can-emu")
        # the floats are checked by the passive run itself, which main's run_passive
        # turns into exit 2: they must either pass that check or fail it with ValueError
        params = PassiveParams(path=args.path, plane=args.plane, size_m=args.size,
                               period_s=args.period, force_limit_n=args.force_limit,
                               wait_s=args.wait, slow_factor=args.slow_factor)
        try:
            params.validate(SafetyConfig())
            parse_patient_spec(args.patient or "healthy")
        except ValueError:
            dispatched.append(("passive refused", args))
            print("error: refused", file=sys.stderr)
            return 2
        dispatched.append(("passive", args))
        return 0
    return run


def _app(dispatched: Dispatched):
    class App:
        def __init__(self, robot: str = "rehab3d", seed: int = 0, db_path: Any = None,
                     device: str = "sim", config_path: Any = None, **kw: Any) -> None:
            assert robot in main.ROBOTS and device in main.DEVICES
            _valid_seed(seed)
            _valid_dir_of(db_path)
            assert (config_path is not None) == (device == "can")
            self.db_path = db_path
            self.records_refused = None
            dispatched.append(("window", (robot, seed, db_path, device, config_path, kw)))

        def run(self) -> None:
            pass
    return App


def _haptic(dispatched: Dispatched):
    class HapticWindow:
        def __init__(self, seed: int = 0, **kw: Any) -> None:
            _valid_seed(seed)
            dispatched.append(("haptic demo", seed))

        def run(self) -> None:
            pass
    return HapticWindow


@cache
def _calibration() -> Any:
    from therapy.calibration import CalibrationProtocol, Calibrator

    c = Calibrator(CalibrationProtocol(hold_s=0.1, step_timeout_s=0.2))
    for k, p in enumerate([(0, 0.6, 0), (0.1, 0.7, 0.05), (-0.1, 0.6, -0.05), (0, 0.5, 0.1)]):
        c.update(0.05 * k, p, (0.1 * k, 0.2, 0.3))
    return c.result()


@pytest.fixture
def cli(sandbox: Path, monkeypatch: pytest.MonkeyPatch):
    """main.main with every worker replaced by a recorder, run in the sandbox, with
    terminal-like stdout/stderr; returns run(argv) -> (outcome, stdout, stderr, log)."""
    import game.app
    import game.haptic_window
    import therapy.calibration
    import therapy.export
    import therapy.records
    import therapy.reports

    log = Dispatched()
    monkeypatch.chdir(sandbox)
    monkeypatch.setenv("XDG_DATA_HOME", str(sandbox / "xdg"))
    monkeypatch.setattr(therapy.records, "default_db_path", lambda: sandbox / "default.sqlite3")
    monkeypatch.setattr(main, "run_headless", _run_headless(log))
    monkeypatch.setattr(main, "run_passive", _run_passive(log))
    monkeypatch.setattr(game.app, "App", _app(log))
    monkeypatch.setattr(game.haptic_window, "HapticWindow", _haptic(log))

    def build_report(db: Any, patient: Any, out: Any) -> Path:
        assert Path(db).is_file() and Path(out).suffix.lower() in (".pdf", ".png")
        assert Path(out).parent.is_dir() and isinstance(patient, str)
        log.append(("report", (db, patient, out)))
        return Path(out)

    def calibration(robot: str, patient: str, seed: int = 0, *a: Any) -> Any:
        assert robot in main.ROBOTS and patient in main.PATIENTS
        _valid_seed(seed)
        log.append(("calibrate", (robot, patient, seed)))
        return _calibration()

    def export_trials(db: Any, out: Any, deidentify: bool, patient: Any,
                      phases: bool = False, spasticity: bool = False) -> int:
        assert isinstance(deidentify, bool)
        log.append(("export", (db, out, deidentify, patient)))
        return 0

    monkeypatch.setattr(therapy.reports, "build_report", build_report)
    monkeypatch.setattr(therapy.calibration, "run_headless_calibration", calibration)
    monkeypatch.setattr(therapy.calibration, "save_calibration", lambda *a, **k: (1, 1))
    monkeypatch.setattr(therapy.export, "export_trials", export_trials)

    def run(args: list[str], display: bool) -> tuple[Any, str, str, Dispatched]:
        monkeypatch.setattr(main, "display_available", lambda: display)
        out_b, err_b = io.BytesIO(), io.BytesIO()
        out = io.TextIOWrapper(out_b, encoding="utf-8", errors="strict")
        err = io.TextIOWrapper(err_b, encoding="utf-8", errors="backslashreplace")
        log.clear()
        old = sys.stdout, sys.stderr
        sys.stdout, sys.stderr = out, err
        try:
            try:
                outcome: Any = main.main(args)
            except SystemExit as e:
                outcome = ("exit", e.code)
        finally:
            sys.stdout, sys.stderr = old
            out.flush()
            err.flush()
        return (outcome, out_b.getvalue().decode("utf-8", "backslashreplace"),
                err_b.getvalue().decode("utf-8", "backslashreplace"), log)
    return run


# `cli` is one fixture for all examples on purpose: its recorders' log is cleared on
# every run, and building the sandbox once keeps the examples fast
@settings(FUZZ, max_examples=300,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(args=argv(), display=st.booleans())
# what the fuzzing found, kept as fixed examples (the named tests below say more)
@example(args=["--headless", "--seed", "-5"], display=False)
@example(args=["--headless", "--db", "new.sqlite3", "--record-as", ""], display=False)
@example(args=["--headless", "--json", f"{LONG}.json"], display=False)
@example(args=["--mode", "passive", "--db", f"sub/{LONG}/x"], display=False)
@example(args=["report", "--patient", "P001", "--out", "sub/\udcff.pdf"], display=False)
@example(args=["export", "--out", "\udcff.csv"], display=True)
def test_the_command_line_refuses_or_dispatches_valid_arguments(cli, args: list[str],
                                                                display: bool) -> None:
    outcome, out, err, log = cli(args, display)
    event(f"dispatched {log[0][0]}" if log else f"returned {outcome}")
    if isinstance(outcome, tuple):  # argparse: --help (0) or a usage error (2)
        assert outcome[1] in (0, 2), (args, outcome, err)
        code = outcome[1]
    else:
        assert type(outcome) is int and outcome in (0, 2), (args, outcome, err)
        code = outcome
    if code == 2:
        assert err.strip(), (args, out)  # a refusal says why
    assert len(log) <= 1
    if code == 0 and log:
        assert log[0][0] != "passive refused"


# ------------------------------------------------- what the fuzzing found (named)
FOUND = [
    # numpy's "expected non-negative integer" instead of a refusal naming --seed
    (["--headless", "--seed", "-5"], "--seed"),
    (["calibrate", "--patient", "mild", "--seed", "-1"], "--seed"),
    # an empty patient id dispatched to the session's records
    (["--headless", "--db", "new.sqlite3", "--record-as", ""], "--record-as"),
    # OSError (ENAMETOOLONG) from the path checks: a traceback, exit 1
    (["--headless", "--json", f"{LONG}.json"], "--json"),
    (["--headless", "--db", f"sub/{LONG}/x"], "--db"),
    (["report", "--patient", "P001", "--out", "r.pdf", "--db", LONG], "--db"),
    (["report", "--patient", "P001", "--out", f"sub/{LONG}/r.pdf", "--db", "records.sqlite3"],
     "--out"),
]


@pytest.mark.parametrize(("args", "flag"), FOUND)
def test_the_command_line_bugs_found_by_fuzzing_are_refused_naming_the_flag(
        cli, args: list[str], flag: str) -> None:
    outcome, out, err, log = cli(args, False)
    code = outcome[1] if isinstance(outcome, tuple) else outcome
    assert code == 2 and not log, (outcome, out, err, log)
    assert flag in err, err


@pytest.mark.parametrize("args", [
    ["report", "--patient", "P001", "--out", "sub/\udcff.pdf", "--db", "records.sqlite3"],
    ["export", "--out", "\udcff\udcfe.csv", "--db", "records.sqlite3"],
])
def test_a_path_with_undecodable_bytes_is_printed_not_a_traceback(cli, args: list[str]
                                                                  ) -> None:
    """Found by fuzzing: a file name from a non-UTF-8 argv (surrogate escapes) made the
    closing "wrote ..." line raise UnicodeEncodeError on a UTF-8 terminal: exit 1 after
    the work was done."""
    outcome, out, err, log = cli(args, False)
    assert outcome == 0 and len(log) == 1, (outcome, err)
    assert "wrote" in out and ("\\udcff" in out or "\\xff" in out), out
