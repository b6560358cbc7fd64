"""Benchmark: the headless sessions' speed, working tree against a baseline commit.

    python benchmarks/compare_headless.py --baseline <commit> [--robot rehab3d,exo5,wrex5]
                                          [--duration 10] [--rounds 2] [--json out.json]

What it measures: for each robot, the sessions of `benchmarks/headless.py` (one per task,
`--duration` s each, seeded) run once with the code of `--baseline` and once with the code
of the working tree as it is now (uncommitted changes included), on the same machine in
the same run, so that the two figures share the machine's state. The baseline is checked
out in a temporary git worktree (`git worktree add --detach`), removed at the end however
the run ends. Each run is a subprocess, `python benchmarks/headless.py --robot R
--duration S --json F`, with its cwd in its tree and this interpreter: each tree's script
puts its own tree first on `sys.path`, which is checked before the first run.

The runs alternate, baseline then current for every robot, `--rounds` times (ABAB…), so
that a drift of the machine's speed weighs on both; per robot and task it reports the
median over the rounds of each side's real-time factor (sim s / wall s), `tick_us` and
`tick_per_aba`, and the ratio current/baseline of the real-time factors ("× faster than
baseline"), and per robot the geometric mean of those ratios.

It fails (exit 1) when any run failed (its exit code, or no report), or when a baseline
session and the working tree's same session did not play the same successes/trials in
every round: speed work must not change what a session plays.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
HEADLESS = Path("benchmarks") / "headless.py"
DEFAULT_ROBOTS = "rehab3d"
SIDES = ("baseline", "current")
#: what the two sides must agree on, session by session
PLAY_KEYS = ("successes", "trials")


def real_time_factor(row: Mapping[str, Any]) -> float:
    """A session row's sim s / wall s, from its times when it has them (less rounded)."""
    sim, wall = row.get("sim_time_s"), row.get("wall_time_s")
    if sim is not None and wall:
        return float(sim) / float(wall)
    return float(row["speedup"])


def median_of(rows: Sequence[Mapping[str, Any]], key: str) -> float | None:
    values = [float(r[key]) for r in rows if r.get(key) is not None]
    return statistics.median(values) if values else None


def geometric_mean(values: Sequence[float]) -> float | None:
    """The geometric mean of positive values; None when there are none (pure)."""
    vals = [v for v in values if v is not None and math.isfinite(v) and v > 0]
    if not vals:
        return None
    return math.exp(sum(math.log(v) for v in vals) / len(vals))


def compare(baseline: Sequence[Sequence[Mapping[str, Any]]],
            current: Sequence[Sequence[Mapping[str, Any]]]) -> dict[str, Any]:
    """The side-by-side figures of two lists of rounds (pure).

    `baseline[k]` and `current[k]` are the session rows (`headless.py`'s, each with its
    `robot` and `game`) of round k for all robots. Per (robot, game) in first-seen order:
    each side's medians over the rounds and the plays it had, the ratio of the median
    real-time factors current/baseline, and whether both sides played the same in every
    round; per robot the geometric mean of the ratios; and the mismatches, in words."""
    groups: dict[tuple[str, str], dict[str, list[list[Mapping[str, Any]]]]] = {}
    for side, rounds in zip(SIDES, (baseline, current), strict=True):
        for k, rows in enumerate(rounds):
            for r in rows:
                g = groups.setdefault((r["robot"], r["game"]),
                                      {s: [[] for _ in range(max(len(baseline), len(current)))]
                                       for s in SIDES})
                g[side][k].append(r)
    sessions: list[dict[str, Any]] = []
    mismatches: list[str] = []
    for (robot, game), g in groups.items():
        entry: dict[str, Any] = {"robot": robot, "game": game}
        for side in SIDES:
            rows = [r for per_round in g[side] for r in per_round]
            rtf = [real_time_factor(r) for r in rows]
            entry[side] = {
                "rounds": len(rows),
                "speedup": statistics.median(rtf) if rtf else None,
                "tick_us": median_of(rows, "tick_us"),
                "tick_per_aba": median_of(rows, "tick_per_aba"),
                "plays": [[r[k] for k in PLAY_KEYS] for r in rows],
            }
        b, c = entry["baseline"], entry["current"]
        entry["ratio"] = (c["speedup"] / b["speedup"]
                          if b["speedup"] and c["speedup"] is not None else None)
        same = bool(b["plays"]) and bool(c["plays"])
        for k, (rb, rc) in enumerate(zip(g["baseline"], g["current"], strict=True)):
            pb = [[r[key] for key in PLAY_KEYS] for r in rb]
            pc = [[r[key] for key in PLAY_KEYS] for r in rc]
            if pb != pc:
                same = False
                mismatches.append(
                    f"{game} on {robot}, round {k + 1}: baseline played "
                    f"{_plays(pb)}, current {_plays(pc)}")
        entry["same_play"] = same
        sessions.append(entry)
    robots: dict[str, dict[str, Any]] = {}
    for robot in dict.fromkeys(e["robot"] for e in sessions):
        ratios = [e["ratio"] for e in sessions if e["robot"] == robot]
        robots[robot] = {"sessions": len(ratios), "geomean_ratio": geometric_mean(ratios),
                         "same_play": all(e["same_play"] for e in sessions
                                          if e["robot"] == robot)}
    return {"sessions": sessions, "robots": robots, "mismatches": mismatches}


def _plays(plays: Sequence[Sequence[int]]) -> str:
    if not plays:
        return "nothing (no such session)"
    return ", ".join(f"{s}/{t}" for s, t in plays)


def _fmt(x: float | None, spec: str) -> str:
    return "—" if x is None else format(x, spec)


def format_table(comparison: Mapping[str, Any]) -> list[str]:
    """The comparison as printed lines, a block per robot (pure)."""
    lines: list[str] = []
    head = (f"{'game':8s} {'baseline':>9s} {'tick_us':>8s} {'t/aba':>6s}   "
            f"{'current':>9s} {'tick_us':>8s} {'t/aba':>6s}   {'current/baseline':>16s}  play")
    for robot, summary in comparison["robots"].items():
        lines += [f"{robot}:", "  " + head]
        for e in comparison["sessions"]:
            if e["robot"] != robot:
                continue
            b, c = e["baseline"], e["current"]
            play = "same" if e["same_play"] else "DIFFERENT"
            plays = f"{_plays(b['plays'][:1])} vs {_plays(c['plays'][:1])}"
            lines.append(
                f"  {e['game']:8s} {_fmt(b['speedup'], '8.2f')}x {_fmt(b['tick_us'], '8.1f')} "
                f"{_fmt(b['tick_per_aba'], '6.1f')}   {_fmt(c['speedup'], '8.2f')}x "
                f"{_fmt(c['tick_us'], '8.1f')} {_fmt(c['tick_per_aba'], '6.1f')}   "
                f"{_fmt(e['ratio'], '13.3f')}x faster  {play} ({plays})")
        lines.append(f"  geometric mean: {_fmt(summary['geomean_ratio'], '.3f')}x faster "
                     f"than baseline over {summary['sessions']} sessions")
    return lines


def git(*args: str, cwd: Path = ROOT) -> str:
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True,
                          text=True).stdout.strip()


@contextlib.contextmanager
def baseline_tree(commit: str) -> Iterator[Path]:
    """A detached git worktree of `commit` in a temporary directory, removed on exit."""
    tmp = Path(tempfile.mkdtemp(prefix="compare_headless_"))
    tree = tmp / "baseline"
    added = False
    try:
        git("worktree", "add", "--detach", str(tree), commit)
        added = True
        yield tree
    finally:
        if added:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT,
                           capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)
        subprocess.run(["git", "worktree", "prune"], cwd=ROOT, capture_output=True)


def check_imports_from(tree: Path) -> str | None:
    """None when a script of `tree` that puts `tree` first on sys.path imports the
    project's packages from `tree` (not from an installed copy), else what it imports."""
    probe = ("import sys; sys.path.insert(0, sys.argv[1]); import device, game, therapy; "
             "print('\\n'.join(m.__file__ for m in (device, game, therapy)))")
    out = subprocess.run([sys.executable, "-c", probe, str(tree)], cwd=tree,
                         capture_output=True, text=True, timeout=120)
    if out.returncode != 0:
        return f"the import probe failed: {out.stderr.strip()[-500:]}"
    files = out.stdout.split()
    wrong = [f for f in files if not Path(f).resolve().is_relative_to(tree.resolve())]
    return f"imported from outside {tree}: {wrong}" if wrong or not files else None


def run_headless(tree: Path, robot: str, duration_s: float, out: Path, timeout_s: float
                 ) -> dict[str, Any]:
    """One `headless.py` run in `tree`: its exit code, wall time, rows and its stderr's
    tail. A timeout or an interrupt ends the subprocess (subprocess.run kills it)."""
    cmd = [sys.executable, str(HEADLESS), "--robot", robot, "--duration", str(duration_s),
           "--json", str(out)]
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"}
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True,
                              timeout=timeout_s)
        rc, stdout, stderr = proc.returncode, proc.stdout, proc.stderr
    except subprocess.TimeoutExpired as exc:
        rc, stdout, stderr = None, str(exc.stdout or ""), f"timed out after {timeout_s:.0f} s"
    wall = time.perf_counter() - t0
    rows: list[dict[str, Any]] = []
    report_error = None
    if out.exists():
        try:
            rows = json.loads(out.read_text())["rows"]
        except (ValueError, KeyError) as exc:
            report_error = f"unreadable report: {exc}"
        out.unlink()
    else:
        report_error = "no report written"
    return {"robot": robot, "returncode": rc, "wall_s": round(wall, 3), "rows": rows,
            "report_error": report_error, "stdout": stdout,
            "stderr_tail": stderr.strip()[-2000:]}


def run_failures(run: Mapping[str, Any], side: str, k: int) -> list[str]:
    """Why a run's report is not a measurement (pure)."""
    where = f"{side} run of {run['robot']}, round {k + 1}"
    out = []
    if run["returncode"] != 0:
        out.append(f"{where}: exit code {run['returncode']}: {run['stderr_tail'][-300:]}")
    if run["report_error"]:
        out.append(f"{where}: {run['report_error']}")
    elif not run["rows"]:
        out.append(f"{where}: no session rows")
    return out


def _terminate(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", required=True, help="the commit to compare against")
    ap.add_argument("--robot", default=DEFAULT_ROBOTS,
                    help="a robot, or several comma-separated (rehab3d,exo5,wrex5)")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per session")
    ap.add_argument("--rounds", type=int, default=2, help="ABAB… rounds (medians over them)")
    ap.add_argument("--timeout", type=float, default=None,
                    help="seconds a headless run may take (default: 120 + 50 × duration)")
    ap.add_argument("--json", help="write everything here")
    args = ap.parse_args()
    robots = [r.strip() for r in args.robot.split(",") if r.strip()]
    if not robots or args.rounds < 1 or not args.duration > 0:
        ap.error("give at least one robot, --rounds ≥ 1 and --duration > 0")
    timeout_s = args.timeout if args.timeout else 120.0 + 50.0 * args.duration
    try:
        commit = git("rev-parse", "--verify", f"{args.baseline}^{{commit}}")
    except subprocess.CalledProcessError as exc:
        print(f"FAILED: no such commit {args.baseline!r}: {exc.stderr.strip()}",
              file=sys.stderr)
        return 1
    head = git("rev-parse", "HEAD")
    dirty = [line for line in git("status", "--porcelain").splitlines() if line]
    print(f"baseline {commit[:12]} ({args.baseline}) vs the working tree at {head[:12]}"
          f"{f' with {len(dirty)} changed paths' if dirty else ''}; robots "
          f"{','.join(robots)}, {args.duration:g} s sessions, {args.rounds} rounds")

    signal.signal(signal.SIGTERM, _terminate)  # unwind (worktree removed) on SIGTERM too
    runs: dict[str, list[list[dict[str, Any]]]] = {s: [] for s in SIDES}
    failures: list[str] = []
    try:
        with baseline_tree(commit) as tree, tempfile.TemporaryDirectory() as tmp:
            trees = {"baseline": tree, "current": ROOT}
            for side, t in trees.items():
                wrong = check_imports_from(t)
                if wrong:
                    failures.append(f"{side} tree: {wrong}")
            if not failures:
                for k in range(args.rounds):
                    for side in SIDES:
                        runs[side].append([])
                    for robot in robots:
                        for side in SIDES:
                            out = Path(tmp) / f"{side}_{robot}_{k}.json"
                            run = run_headless(trees[side], robot, args.duration, out,
                                               timeout_s)
                            run["round"] = k + 1
                            runs[side][k].append(run)
                            failures += run_failures(run, side, k)
                            print(f"round {k + 1}/{args.rounds} {robot:8s} {side:8s} "
                                  f"exit {run['returncode']} in {run['wall_s']:.1f} s",
                                  flush=True)
    except KeyboardInterrupt:
        print("interrupted: the baseline worktree is removed", file=sys.stderr)
        return 130

    def rows_of(side: str) -> list[list[dict[str, Any]]]:
        return [[row for run in per_round for row in run["rows"]] for per_round in runs[side]]

    comparison = compare(rows_of("baseline"), rows_of("current"))
    for line in format_table(comparison):
        print(line)
    failures += comparison["mismatches"]
    if args.json:
        report = {"host": platform.node(), "cpus": os.cpu_count(), "python": sys.executable,
                  "baseline": {"ref": args.baseline, "commit": commit},
                  "current": {"head": head, "changed_paths": dirty},
                  "robots": robots, "duration_s": args.duration, "rounds": args.rounds,
                  "order": "per round and robot: baseline, then current",
                  "comparison": comparison, "failures": failures,
                  "runs": {s: [[{k: v for k, v in run.items() if k != "stdout"}
                                for run in per_round] for per_round in runs[s]]
                           for s in SIDES}}
        Path(args.json).write_text(json.dumps(report, indent=1))
    for m in failures:
        print(f"FAILED: {m}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
