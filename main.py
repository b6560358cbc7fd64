"""Entry point: argument parsing and wiring only.

`python main.py` opens the therapy games on the simulated robot (`game.app`). With no
display (no DISPLAY / WAYLAND_DISPLAY, or SDL cannot open a window) it says so and plays a
bounded headless session with a virtual patient instead, prints its summary and exits 0.

Headless contract (README): `python main.py --headless --game G --robot R --patient P
--assist A --duration S --seed N --json OUT.json` plays G in lockstep and writes JSON.
`--haptic-demo` opens the device-layer demo window of the device-core issue.

Records subcommands, each with `--db PATH` (default: the user's data directory):
`report --patient ID --out FILE.pdf|.png`, `export --out FILE.csv [--deidentify] [--phases]`,
`calibrate --patient PRESET [--grip]` (a headless workspace calibration, then the grip
test). The window opens the same database (`--db`); the therapist menu in it is behind
the PIN. A records file that cannot be used (not a database, another program's, damaged
or truncated, newer; read-only for the commands that record) is refused by every command
with one line on stderr naming it and the problem, exit code 2, and is left as it was;
`report` and `export` only read, so they open a read-only file read-only.

`assess spasticity --robot R --patient SPEC --json OUT.json [--db PATH [--record-as ID]]`
measures spasticity with constant-velocity stretches (`game.assess`, `therapy.spasticity`).

`check-config FILE.toml` checks a hardware description as an integrator would before a
robot is connected (`device.can.check`): exit 0 when it can run, 2 with every reason.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from typing import Any

GAMES = ("shelves", "stove", "eating", "armwash", "eggs")
ROBOTS = ("rehab3d", "exo5", "wrex5")
PATIENTS = ("healthy", "mild", "moderate", "severe")
ASSIST = ("off", "assist", "resist", "channel", "error_aug", "aan")
RESIST_KINDS = ("viscous", "elastic", "weight")
MODES = ("game", "passive")
DEVICES = ("sim", "can-emu", "can")
PATHS = ("line", "circle", "square")
PLANES = ("xy", "yz")
MAX_DURATION_S = 3600.0
#: the largest --seed: an unsigned 32-bit number (numpy's generators take any seed >= 0;
#: this bound keeps a seed the same number in every place it is passed on)
MAX_SEED = 2**32 - 1


def display_available() -> bool:
    """True if SDL can open a window here."""
    if os.environ.get("SDL_VIDEODRIVER") in ("dummy", "offscreen"):
        return False
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return False
    import pygame

    try:
        pygame.display.init()
        pygame.display.set_mode((1, 1), pygame.HIDDEN)
        return True
    except pygame.error:
        return False
    finally:
        pygame.display.quit()


def _choice(kind: str, valid: tuple[str, ...]):
    def parse(value: str) -> str:
        if value not in valid:
            raise argparse.ArgumentTypeError(
                f"unknown {kind} {value!r}; valid {kind}s: {', '.join(valid)}")
        return value
    return parse


def _duration(value: str) -> float:
    try:
        d = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"duration must be a number of seconds, got "
                                         f"{value!r}") from None
    if not (math.isfinite(d) and 0 < d <= MAX_DURATION_S):
        raise argparse.ArgumentTypeError(
            f"duration must be > 0 and at most {MAX_DURATION_S:.0f} s, got {value}")
    return d


def _percent(value: str) -> float:
    try:
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"arm support must be a percentage, got "
                                         f"{value!r}") from None
    if not (math.isfinite(v) and 0.0 <= v <= 100.0):
        raise argparse.ArgumentTypeError(f"arm support must be 0..100 %, got {value}")
    return v


def _level(value: str) -> int:
    if value not in ("1", "2", "3", "4", "5"):
        raise argparse.ArgumentTypeError(f"level must be 1, 2, 3, 4 or 5, got {value!r}")
    return int(value)


def _seed(value: str) -> int:
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"the seed must be a whole number 0..{MAX_SEED}, "
                                         f"got {value!r}") from None
    if not 0 <= n <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"the seed must be 0..{MAX_SEED}, got {value}")
    return n


def _record_as(value: str) -> str:
    from therapy.records import PATIENT_ID_PATTERN

    if not PATIENT_ID_PATTERN.fullmatch(value):
        raise argparse.ArgumentTypeError(
            f"{value!r} is not a patient id: 1-64 letters A-Z a-z, digits, '-' or '_' "
            f"(therapy.records.PATIENT_ID_PATTERN {PATIENT_ID_PATTERN.pattern})")
    return value


def db_errors() -> tuple[type[BaseException], ...]:
    """What a records database that cannot be used raises: `RecordsError` (refused on
    open: not a database, another program's, damaged, truncated, newer, read-only) and
    `sqlite3.Error` (damage met after the open)."""
    import sqlite3

    from therapy.records import RecordsError

    return (RecordsError, sqlite3.Error)


def refuse_db(exc: BaseException, db: object) -> int:
    """One line on stderr naming the database file and its problem; exit code 2."""
    msg = " ".join(str(exc).split())
    if str(db) not in msg:
        msg = f"records database {db}: {msg}"
    print(f"error: {msg}", file=sys.stderr)
    return 2


def stop_lines(out: dict, force_limit_n: float) -> list[str]:
    """A passive run's stops, each with its reason: the holds (hand force over the
    limit: released, resumed) and the stop it ended in (a device stop, a timeout)."""
    lines = []
    for s in out["stops"]:
        force = s.get("force_n")
        why = (f"hand force {force:g} N over the {force_limit_n:g} N limit"
               if force is not None else "held")
        then = ("not released" if s["t_release"] is None else
                f"released {s['t_release']} s, " + ("not resumed" if s["t_resume"] is None
                                                    else f"resumed {s['t_resume']} s"))
        lines.append(f"  stop at {s['t_stop']} s ({why}), {then}")
    for e in out["events"]:
        if e["type"] in ("device_stop", "timeout", "ended"):
            lines.append(f"  ended at {e['t']} s: {e['detail']}")
    return lines


def _not_there(path: Any, kind: str) -> str | None:
    """None when `path` is an existing `kind` ("dir" or "file"); otherwise why not, in
    words: "" when it is simply not there, or the OS's reason when it cannot even be
    asked (a name longer than the file system allows: ENAMETOOLONG)."""
    try:
        ok = path.is_dir() if kind == "dir" else path.is_file()
    except OSError as exc:
        return exc.strerror or str(exc)
    return None if ok else ""


def check_output_args(parser: argparse.ArgumentParser, json_path: str | None,
                      db: str | None, record_as: str | None) -> None:
    """Refuse (the parser's error, exit 2), before anything runs, a `--json` file that
    cannot be written, a `--db` in a directory that is not there, and `--record-as`
    without `--db`."""
    from pathlib import Path

    if json_path:
        from game.session import check_json_path

        try:
            check_json_path(json_path)
        except ValueError as exc:
            parser.error(str(exc))
    if db:
        why = _not_there(Path(db).parent, "dir")
        if why is not None:
            parser.error(f"--db {db}: {why or f'directory {Path(db).parent} does not exist'}")
    if record_as is not None and not db:
        parser.error("--record-as needs --db PATH")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description="Robot-assisted upper-limb therapy games")
    p.add_argument("--headless", action="store_true",
                   help="play a session with a virtual patient, without a window")
    p.add_argument("--game", type=_choice("game", GAMES), default="shelves",
                   help=f"task to play: {', '.join(GAMES)} (default shelves)")
    p.add_argument("--robot", type=_choice("robot", ROBOTS), default="rehab3d",
                   help=f"simulated robot: {', '.join(ROBOTS)} (default rehab3d)")
    p.add_argument("--patient", default=None,
                   help=f"virtual patient SPEC: a preset ({', '.join(PATIENTS)}, or "
                        "mild-impaired, moderate-impaired, severe-impaired) and optional "
                        "parts, e.g. 'moderate;spasticity:gain=12,threshold=0.2;"
                        "slacking:rate=0.4' (default moderate; passive mode: healthy, e.g. "
                        "'moderate;spasm:at=12.3,for=8.3,force=70'; README)")
    p.add_argument("--mode", type=_choice("mode", MODES), default="game",
                   help="game (default) or passive: the robot moves the arm along a path")
    p.add_argument("--path", type=_choice("path", PATHS), default="circle",
                   help=f"passive mode path: {', '.join(PATHS)} (default circle)")
    p.add_argument("--plane", type=_choice("plane", PLANES), default="xy",
                   help="passive mode plane: xy (parallel to the table) or yz (default xy)")
    p.add_argument("--size", type=float, default=0.40,
                   help="passive mode path size [m]: line length, circle diameter, square "
                        "edge (default 0.40)")
    p.add_argument("--period", type=float, default=32.0,
                   help="passive mode time for the whole path [s] (default 32)")
    p.add_argument("--force-limit", type=float, default=60.0,
                   help="passive mode: hold when the hand force exceeds this [N] (default 60)")
    p.add_argument("--wait", type=float, default=4.0,
                   help="passive mode: wait after the release before resuming [s] (default 4)")
    p.add_argument("--slow-factor", type=float, default=0.5,
                   help="passive mode: speed after a resume, x the previous (default 0.5)")
    p.add_argument("--assist", type=_choice("assist mode", ASSIST), default="off",
                   help=f"robot behaviour: {', '.join(ASSIST)} (default off)")
    p.add_argument("--resist-kind", type=_choice("resist kind", RESIST_KINDS),
                   default="viscous", help="with --assist resist: viscous, elastic or weight")
    p.add_argument("--arm-support", type=_percent, default=100.0,
                   help="arm-weight support by the robot, 0..100 %% (default 100)")
    p.add_argument("--level", type=_level, default=1, help="difficulty 1..5 (default 1)")
    p.add_argument("--duration", type=_duration, default=60.0,
                   help="session length [s of simulated time] (default 60)")
    p.add_argument("--seed", type=_seed, default=0,
                   help=f"seed of the session's RNG, 0..{MAX_SEED} (default 0)")
    p.add_argument("--json", metavar="OUT.json", help="write the headless result here")
    p.add_argument("--db", metavar="PATH",
                   help="record the session in this SQLite file (default for the app: "
                        "the user's data directory)")
    p.add_argument("--record-as", metavar="ID", type=_record_as,
                   help="with --db: the patient id to record under (default "
                        "virtual-<preset>): 1-64 letters, digits, '-' or '_'")
    p.add_argument("--device", type=_choice("device", DEVICES), default="sim",
                   help="sim (default): the simulated robot; can-emu: the CAN master "
                        "against the emulated CiA 402 drives (python-can virtual bus); "
                        "can: real drives described by --config (window only)")
    p.add_argument("--driver", type=_choice("driver", ("lockstep", "realtime")),
                   default="lockstep",
                   help="passive mode, headless: lockstep (default: tick by tick, faster "
                        "than real time) or realtime (wall-clock time through the real-time "
                        "servo process, as on hardware)")
    p.add_argument("--config", metavar="FILE.toml",
                   help="with --device can: the hardware description (assets/can/*.toml)")
    p.add_argument("--haptic-demo", action="store_true",
                   help="open the device-layer demo window (springs, walls, channel)")
    p.add_argument("--inject", metavar="KIND@T[,KIND@T...]",
                   help="provoke faults at T s of device time to show the safety layer's "
                        "stop: nan-sensor, force-spike, encoder-jump[:JOINT], "
                        "feedback-loss, game-stall, overrun and servo-kill (the window "
                        "only), with --device can-emu also bus-off, emcy[:CODE], "
                        "power-cut; a headless run ends at the stop, exit 0")
    return p


def run_passive(args: argparse.Namespace) -> int:
    from therapy.passive import PassiveParams, run_headless_passive

    params = PassiveParams(path=args.path, plane=args.plane, size_m=args.size,
                           period_s=args.period, force_limit_n=args.force_limit,
                           wait_s=args.wait, slow_factor=args.slow_factor)
    try:
        out, _ = run_headless_passive(params, args.robot, args.patient or "healthy",
                                      args.seed, args.json, device=args.device,
                                      inject=args.inject, db_path=args.db,
                                      record_as=args.record_as, driver=args.driver)
    except db_errors() as exc:
        return refuse_db(exc, args.db)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    done = out["completion_time_s"]
    where = "" if args.device == "sim" else " (over the emulated CAN bus)"
    print(f"Passive mode: {args.path} in {args.plane}, {args.size:g} m, {args.period:g} s "
          f"on {args.robot}{where}, patient {out['patient']}")
    print(f"  completed at {done:.2f} s" if done is not None else "  not completed")
    for line in stop_lines(out, args.force_limit):
        print(line)
    print("  max joint error [deg] " + ", ".join(f"{e:.3f}" for e in
                                                 out["max_joint_error_deg"])
          + f"; max path error {out['max_path_error_mm']:.2f} mm")
    if args.inject:
        print_injection(out)
    if args.json:
        print(f"  wrote {args.json}")
    if args.db:
        print(f"  recorded as session {out['db_session_id']} in {args.db}")
    return 0


def print_injection(result: dict) -> None:
    """The faults an `--inject` run fired and the stop it ended in."""
    for f in result["injected"]:
        when = "not fired (the run ended first)" if f["t"] is None else f"at {f['t']:.3f} s"
        print(f"  injected {f['kind']}{'' if f['arg'] is None else ':' + f['arg']} {when}")
    stop = result["stop"]
    if stop is None:
        print("  no stop after the injection")
    else:
        print(f"  stop: {stop['type']} at {stop['t']:.3f} s, {stop['after_injection_ms']:g} "
              f"ms after the {stop['kind']} injection: {stop['reason']}")


def run_headless(args: argparse.Namespace, announce: str) -> int:
    from game.session import run_headless_session

    try:
        result = run_headless_session(args.game, args.robot, args.patient, args.assist,
                                      args.duration, args.seed, args.level, args.json,
                                      arm_support=args.arm_support / 100.0,
                                      resist_kind=args.resist_kind, db_path=args.db,
                                      record_as=args.record_as, device=args.device,
                                      inject=args.inject)
    except db_errors() as exc:
        return refuse_db(exc, args.db)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(announce)
    n = len(result["trials"])
    stops = [e for e in result["events"] if e["type"] in ("protective_stop", "estop", "fault")]
    where = result["robot"] + ("" if result["device"] == "sim" else f" ({result['device']})")
    print(f"  {result['game']} level {result['level']} on {where}, patient "
          f"{result['patient']}, assist {result['assist']}, seed {result['seed']}")
    print(f"  simulated {result['sim_time_s']:.1f} s in {result['wall_time_s']:.2f} s "
          f"({result['speedup']}x real time)")
    print(f"  score {result['score']}, successful trials {result['successes']}/{n}")
    print(f"  device status {result['device_status']}, protective stops {len(stops)}")
    if args.inject:
        print_injection(result)
    if args.json:
        print(f"  wrote {args.json}")
    if args.db:
        print(f"  recorded as session {result['db_session_id']} in {args.db}")
    return 0


def report_main(argv: list[str]) -> int:
    """`python main.py report --patient ID --out FILE.pdf|.png [--db PATH]`."""
    p = argparse.ArgumentParser(prog="main.py report",
                                description="Build a patient's progress report")
    p.add_argument("--patient", required=True, help="the patient's id")
    p.add_argument("--out", required=True, help="the report file: .pdf or .png")
    p.add_argument("--db", help="the records database (default: the user's data directory)")
    args = p.parse_args(argv)
    from pathlib import Path

    from therapy.records import default_db_path

    db = Path(args.db) if args.db else default_db_path()
    why = _not_there(db, "file")
    if why is not None:
        p.error(f"--db {db}: {why or 'no records database there'}")
    out = Path(args.out)
    if out.suffix.lower() not in (".pdf", ".png"):
        p.error(f"--out {out}: the report must be a .pdf or a .png file")
    why = _not_there(out.parent, "dir")
    if why is not None:
        p.error(f"--out {out}: {why or f'directory {out.parent} does not exist'}")
    from therapy.reports import build_report

    try:
        path = build_report(db, args.patient, out)
    except db_errors() as exc:
        return refuse_db(exc, db)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


def calibrate_main(argv: list[str]) -> int:
    """`python main.py calibrate --patient PRESET [--robot R] [--seed N] [--db PATH]
    [--record-as ID] [--grip]`: the workspace calibration (ArmeoSpring protocol) run
    headless with a virtual patient, and with `--grip` the grip test after it; stored
    under the patient, printed as volume, box, joint ROM and the grip's tries."""
    p = argparse.ArgumentParser(prog="main.py calibrate",
                                description="Calibrate a virtual patient's workspace")
    p.add_argument("--patient", required=True, type=_choice("patient", PATIENTS),
                   help=f"virtual patient preset: {', '.join(PATIENTS)}")
    p.add_argument("--robot", type=_choice("robot", ROBOTS), default="rehab3d",
                   help=f"simulated robot: {', '.join(ROBOTS)} (default rehab3d)")
    p.add_argument("--seed", type=_seed, default=0,
                   help=f"seed of the run's RNG, 0..{MAX_SEED} (default 0)")
    p.add_argument("--db", help="the records database (default: the user's data directory)")
    p.add_argument("--record-as", metavar="ID", type=_record_as,
                   help="the patient id to store under (default virtual-<preset>): 1-64 "
                        "letters, digits, '-' or '_'")
    p.add_argument("--grip", action="store_true",
                   help="then the grip test (three maximal squeezes, the best counts), "
                        "stored with the calibration")
    args = p.parse_args(argv)
    from pathlib import Path

    from therapy.records import default_db_path

    db = Path(args.db) if args.db else default_db_path()
    why = _not_there(db.parent, "dir") if args.db else None
    if why is not None:
        p.error(f"--db {db}: {why or f'directory {db.parent} does not exist'}")
    import numpy as np

    from device.robots import load_robot
    from therapy.calibration import run_headless_calibration, save_calibration
    from therapy.records import Records

    pid = args.record_as or f"virtual-{args.patient}"
    try:
        with Records(db) as records:  # a file it cannot use is refused before the run
            result = run_headless_calibration(args.robot, args.patient, args.seed)
            joints = load_robot(args.robot).joint_names
            grip = None
            if args.grip:
                from therapy.grip_test import run_headless_grip_test, save_grip_test

                grip = run_headless_grip_test(args.robot, args.patient, args.seed)
            records.ensure_patient(pid)
            sid, cid = save_calibration(records, pid, result, args.robot, joints)
            gid = None if grip is None else save_grip_test(records, pid, grip, args.robot,
                                                           session_id=sid)
    except db_errors() as exc:
        return refuse_db(exc, db)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    size_cm = 100.0 * result.box.size
    print(f"Workspace calibration on {args.robot}, patient {args.patient}, seed {args.seed}"
          + ("" if result.complete else " (incomplete: some extremes not held)"))
    print(f"  volume {1000.0 * result.volume_m3:.3f} L (convex hull of "
          f"{len(result.points)} samples)")
    print(f"  box {size_cm[0]:.1f} x {size_cm[1]:.1f} x {size_cm[2]:.1f} cm "
          "(lateral x forward x up)")
    if result.joint_rom is not None:
        for name, (lo, hi) in zip(joints, np.degrees(result.joint_rom), strict=True):
            print(f"  ROM {name}: {lo:.1f} .. {hi:.1f} deg ({hi - lo:.1f} deg)")
    if grip is not None:
        print(f"  grip test: {grip.words()}")
    print(f"  stored as calibration {cid} (session {sid}) of {pid} in {db}"
          + ("" if gid is None else f", grip test {gid} with it"))
    return 0


def export_main(argv: list[str]) -> int:
    """`python main.py export --out FILE.csv [--deidentify] [--phases | --spasticity]
    [--db PATH] [--patient ID]`."""
    p = argparse.ArgumentParser(prog="main.py export",
                                description="Export the recorded trials as CSV")
    p.add_argument("--out", required=True, help="the export file: .csv")
    p.add_argument("--deidentify", action="store_true",
                   help="no names, notes, free text or dates; random pseudonyms")
    p.add_argument("--db", help="the records database (default: the user's data directory)")
    p.add_argument("--patient", help="export only this patient's trials (default: all)")
    p.add_argument("--phases", action="store_true",
                   help="one row per movement phase of each trial (reaction time, "
                        "direction error, … per phase) instead of one per trial")
    p.add_argument("--spasticity", action="store_true",
                   help="one row per robot-measured spasticity test (threshold, gain and "
                        "their intervals) instead of the trials")
    args = p.parse_args(argv)
    if args.phases and args.spasticity:
        p.error("--phases and --spasticity are different exports; give one")
    from therapy.export import export_trials
    from therapy.records import default_db_path

    try:
        n = export_trials(args.db or default_db_path(), args.out, args.deidentify,
                          args.patient, phases=args.phases, spasticity=args.spasticity)
    except db_errors() as exc:
        return refuse_db(exc, args.db or default_db_path())
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    what = ("movement phases" if args.phases else "spasticity tests" if args.spasticity
            else "trials")
    print(f"wrote {n} {what} to {args.out}")
    return 0


def check_config_main(argv: list[str]) -> int:
    """`python main.py check-config FILE.toml`: the integrator's check of a hardware
    description (`device.can.check`); exit 0 when the robot can run on it, 2 with every
    reason when it cannot."""
    p = argparse.ArgumentParser(prog="main.py check-config",
                                description="Check a hardware description (assets/can/*.toml) "
                                            "before connecting a robot")
    p.add_argument("file", metavar="FILE.toml", help="the hardware description")
    args = p.parse_args(argv)
    from device.can.check import check_config

    report = check_config(args.file)
    for line in report.lines() if report.config is not None else ():
        print(line)
    if report.ok:
        print(f"{report.source}: OK, the robot can run on this description")
        return 0
    for problem in report.problems:
        print(f"error: {problem}", file=sys.stderr)
    n = len(report.problems)
    print(f"{report.source}: cannot run: {n} problem{'s' if n != 1 else ''}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # a file name from a non-UTF-8 command line (surrogate escapes) is printed, escaped,
    # never a UnicodeEncodeError after the work is done
    for stream in (sys.stdout, sys.stderr):
        if hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="backslashreplace")
    if argv and argv[0] == "check-config":
        return check_config_main(argv[1:])
    if argv and argv[0] == "report":
        return report_main(argv[1:])
    if argv and argv[0] == "calibrate":
        return calibrate_main(argv[1:])
    if argv and argv[0] == "export":
        return export_main(argv[1:])
    if argv and argv[0] == "assess":
        from game.assess import assess_main

        return assess_main(argv[1:])
    if argv and argv[0] == "study":
        from game.study import study_main

        return study_main(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    check_output_args(parser, args.json, args.db, args.record_as)
    if args.inject is not None:
        from device.faults import check_supported, parse_inject

        try:
            args.inject = parse_inject(args.inject)
            if args.haptic_demo:
                raise ValueError("faults are injected into headless sessions, passive "
                                 "runs and the window's sessions, not --haptic-demo")
            window = not (args.headless or args.mode == "passive") and display_available()
            check_supported(args.inject, device=args.device, realtime=window,
                            robot=args.robot)
        except ValueError as exc:
            parser.error(f"--inject: {exc}")
    if args.config is not None and args.device != "can":
        parser.error("--config FILE describes real hardware: it needs --device can")
    if args.device == "can":
        if args.config is None:
            parser.error("--device can needs --config FILE.toml (see assets/can/)")
        from device.can.config import ConfigError, load_config

        try:
            args.robot = load_config(args.config).robot
        except (ConfigError, OSError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        if args.headless or args.mode == "passive" or not display_available():
            parser.error("--device can runs real drives in the window only: a headless "
                         "session's virtual patient cannot move a real arm")
    if args.mode == "passive":
        if args.device not in ("sim", "can-emu"):
            parser.error("passive mode runs headless on --device sim or can-emu")
        return run_passive(args)  # headless; in the window it is a plan's "passive" task
    if args.patient is None:
        args.patient = "moderate"
    else:
        from therapy.impairments import SpecError, parse_patient_spec

        try:
            parse_patient_spec(args.patient)
        except SpecError as exc:
            parser.error(f"argument --patient: {exc}")
    if args.headless:
        return run_headless(args, "Headless session:")
    if not display_available():
        return run_headless(args, "No display available: running headless demo session "
                                  "with a virtual patient on the simulated robot.")
    if args.haptic_demo:
        from game.haptic_window import HapticWindow

        HapticWindow(seed=args.seed).run()
        return 0
    from game.app import App

    app = App(robot=args.robot, seed=args.seed, db_path=args.db, device=args.device,
              config_path=args.config, inject=args.inject)
    try:
        app.run()  # a refused records file: the window says why (and stderr, one line)
    except db_errors() as exc:
        return refuse_db(exc, app.db_path)
    return 2 if app.records_refused is not None else 0


if __name__ == "__main__":
    sys.exit(main())
