"""Running a virtual-patient study: its runs on local cores or on a Ray cluster,
resumable, into `DIR/study.sqlite`, then `DIR/results.csv`, `DIR/summary.json` and
`DIR/report.pdf`.

Owns the study store (`StudyStore`: SQLite, one committed row per finished run, the
SPEC's digest it belongs to), the engines that run sessions (`LocalEngine`: a process
pool over the cores; `RayEngine`: Ray tasks on a running cluster or on a local instance
started for the study), the scheduler (`run_study`) and one run (`execute_run`, a
headless lockstep session, `game.session.run_headless_session`).

A patient's effort adaptation carries from each run to the next in play order (session,
then task), so each (arm, patient) chain runs one run at a time, and the chains run in
parallel. A run's result depends only on its seed, its patient SPEC and the effort it
starts with, never on the engine, the order or the number of workers: the same SPEC
gives the same `results.csv`, byte for byte. A run that raises or exceeds the SPEC's
`timeout_s` is tried once more; if it fails again it is recorded as failed with its error
(its effort passes unchanged to the chain's next run) and the study goes on. A study
killed at any moment loses at most the runs in flight; started again with the same
command it skips the finished runs. A SPEC whose digest differs from the one the
directory was made with is refused (`StudyError`), naming what changed.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import sqlite3
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from game.study_spec import Run, StudySpec, load_study_spec
from therapy.study_report import COLUMNS

#: The columns of `results.csv`, in order (one row per run, sorted by run_id): the one
#: definition its reader, `therapy.study_report`, checks against.
RESULT_COLUMNS = COLUMNS
_FLOATS = ("success_rate", "patient_work_j", "robot_work_j", "mean_patient_force_n",
           "movement_time_s", "sparc", "effort_start", "effort_end")
#: Tries per run: the first and one retry.
MAX_ATTEMPTS = 2
_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
    run_id TEXT PRIMARY KEY, arm TEXT NOT NULL, patient INTEGER NOT NULL,
    session INTEGER NOT NULL, task TEXT NOT NULL, seed INTEGER NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('ok', 'failed')), attempts INTEGER NOT NULL,
    error TEXT NOT NULL, successes INTEGER, trials INTEGER, success_rate REAL, score INTEGER,
    patient_work_j REAL, robot_work_j REAL, mean_patient_force_n REAL,
    movement_time_s REAL, sparc REAL, effort_start REAL NOT NULL, effort_end REAL NOT NULL,
    patient_spec TEXT NOT NULL, wall_time_s REAL, finished_at TEXT NOT NULL);
"""


class StudyError(RuntimeError):
    """A study that cannot run as asked (a changed SPEC, an unusable directory, a missing
    engine); the message says why and what to do."""


# ----------------------------------------------------------------------- one run
#: After a run's time limit, the alarm repeats this often [s] until the run has stopped.
ALARM_REPEAT_S = 0.1


class RunTimeout(Exception):
    """A run exceeded its wall-time limit."""


def _mean(values: Iterable[float | None]) -> float:
    xs = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return sum(xs) / len(xs) if xs else math.nan


def _sum(values: Iterable[float | None]) -> float:
    xs = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return sum(xs) if xs else math.nan


def execute_run(payload: dict[str, Any]) -> dict[str, Any]:
    """Play one run (a headless lockstep session) and return its metrics. `payload`:
    task, robot, patient_spec, assist, arm_support, resist_kind, duration_s, level,
    seed, effort_start, timeout_s, and optionally aan (assist-as-needed's parameters).
    Raises on any failure (`RunTimeout` past timeout_s, enforced with SIGALRM where the
    run has the main thread)."""
    from game.session import run_headless_session

    timeout = float(payload["timeout_s"])
    armed = threading.current_thread() is threading.main_thread() and hasattr(signal,
                                                                               "SIGALRM")
    if armed:
        def on_alarm(signum: int, frame: Any) -> None:
            raise RunTimeout(f"run exceeded its {timeout:g} s wall-time limit")

        previous = signal.signal(signal.SIGALRM, on_alarm)
        # and again every ALARM_REPEAT_S after: an alarm that lands while Python runs a
        # finalizer (a `__del__`, a weakref callback) has its exception ignored there
        signal.setitimer(signal.ITIMER_REAL, timeout, ALARM_REPEAT_S)
    t0 = time.perf_counter()
    try:
        out = run_headless_session(
            payload["task"], payload["robot"], payload["patient_spec"], payload["assist"],
            float(payload["duration_s"]), int(payload["seed"]), int(payload["level"]),
            arm_support=float(payload["arm_support"]), resist_kind=payload["resist_kind"],
            effort=float(payload["effort_start"]),
            aan=payload.get("aan") or None)
    finally:
        if armed:
            signal.setitimer(signal.ITIMER_REAL, 0.0, 0.0)
            signal.signal(signal.SIGALRM, previous)
    trials = out["trials"]
    n = len(trials)
    return {
        "successes": int(out["successes"]), "trials": n,
        "success_rate": out["successes"] / n if n else math.nan,
        "score": int(out["score"]),
        "patient_work_j": _sum(t["patient_work_j"] for t in trials),
        "robot_work_j": _sum(t["robot_work_j"] for t in trials),
        "mean_patient_force_n": _mean(t["mean_patient_force_n"] for t in trials),
        "movement_time_s": _mean(t["movement_time_s"] for t in trials),
        "sparc": _mean(t["sparc"] for t in trials),
        "effort_end": float(out.get("effort_end", payload["effort_start"])),
        "wall_time_s": time.perf_counter() - t0,
    }


# ------------------------------------------------------------------------- store
class StudyStore:
    """`DIR/study.sqlite`: the SPEC the directory belongs to and one row per finished
    run, each committed as it finishes."""

    def __init__(self, directory: Path, spec: StudySpec, spec_text: str) -> None:
        self.path = directory / "study.sqlite"
        try:
            self.db = sqlite3.connect(self.path, isolation_level=None)
            self.db.executescript(_SCHEMA)
            meta = dict(self.db.execute("SELECT key, value FROM meta"))
        except sqlite3.DatabaseError as exc:
            raise StudyError(f"{self.path}: not a study store ({exc}); give --out a new "
                             "directory") from None
        if not meta:
            with self.db:
                self.db.executemany("INSERT INTO meta VALUES (?, ?)", [
                    ("digest", spec.digest),
                    ("spec", json.dumps(spec.canonical(), sort_keys=True)),
                    ("spec_text", spec_text),
                    ("created_at", datetime.now(UTC).isoformat(timespec="seconds"))])
        elif meta.get("digest") != spec.digest:
            old = json.loads(meta.get("spec", "{}"))
            new = spec.canonical()
            changed = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
            raise StudyError(f"{self.path.parent} holds a study made from a different SPEC "
                             f"(changed: {', '.join(changed) or 'unknown'}); resuming it "
                             "would mix two studies. Run the original SPEC, or give --out "
                             "a new directory")

    def finished(self) -> dict[str, dict[str, Any]]:
        """Every recorded run, by run_id."""
        cur = self.db.execute("SELECT * FROM runs")
        names = [d[0] for d in cur.description]
        return {row[0]: dict(zip(names, row, strict=True)) for row in cur}

    def record(self, row: dict[str, Any]) -> None:
        """Commit one finished run (NaN stored as NULL)."""
        clean = {k: (None if isinstance(v, float) and math.isnan(v) else v)
                 for k, v in row.items()}
        cols = ", ".join(clean)
        marks = ", ".join("?" for _ in clean)
        with self.db:
            self.db.execute(f"INSERT OR REPLACE INTO runs ({cols}) VALUES ({marks})",
                            tuple(clean.values()))

    def close(self) -> None:
        self.db.close()


# ----------------------------------------------------------------------- engines
class LocalEngine:
    """A process pool over the local cores (`jobs` workers)."""

    name = "local"

    def __init__(self, jobs: int) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.jobs = jobs
        self._ctx = multiprocessing.get_context("spawn")
        self._make = lambda: ProcessPoolExecutor(max_workers=jobs, mp_context=self._ctx)
        self.pool = self._make()

    @property
    def slots(self) -> int:
        return self.jobs

    def submit(self, payload: dict[str, Any]) -> Any:
        return self.pool.submit(execute_run, payload)

    def wait(self, handles: list[Any]) -> list[tuple[Any, dict[str, Any] | None, str]]:
        """Block until at least one run ends: (handle, metrics or None, error text)."""
        from concurrent.futures import FIRST_COMPLETED
        from concurrent.futures import wait as futures_wait
        from concurrent.futures.process import BrokenProcessPool

        done, _ = futures_wait(handles, return_when=FIRST_COMPLETED)
        out = []
        broken = False
        for h in done:
            exc = h.exception()
            if exc is None:
                out.append((h, h.result(), ""))
            else:
                broken = broken or isinstance(exc, BrokenProcessPool)
                out.append((h, None, f"{type(exc).__name__}: {exc}"))
        if broken:  # a worker died (killed, crashed): a new pool for the retries
            self.pool.shutdown(wait=False, cancel_futures=True)
            self.pool = self._make()
        return out

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class RayEngine:
    """Ray tasks: on the cluster at `address`, or on a local Ray instance started for the
    study (and stopped after it) when `address` is None. `jobs`: runs in flight (default
    the cluster's CPUs)."""

    name = "ray"

    def __init__(self, address: str | None, jobs: int | None) -> None:
        try:
            import ray
        except ImportError:
            raise StudyError("--engine ray needs Ray: pip install -e '.[cluster]'") from None
        self.ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                  "configure_logging": False}
            if address is None:
                kw["num_cpus"] = jobs or os.cpu_count() or 1
            try:
                ray.init(address=address, **kw)
            except Exception as exc:  # ConnectionError and Ray's own
                raise StudyError(f"--engine ray: cannot reach a Ray cluster at "
                                 f"{address or 'a new local instance'} ({exc})") from None
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.jobs = jobs or cpus
        self._remote = ray.remote(max_retries=0, num_cpus=1)(execute_run)

    @property
    def slots(self) -> int:
        return self.jobs

    def submit(self, payload: dict[str, Any]) -> Any:
        return self._remote.remote(payload)

    def wait(self, handles: list[Any]) -> list[tuple[Any, dict[str, Any] | None, str]]:
        done, _ = self.ray.wait(handles, num_returns=1)
        out = []
        for h in done:
            try:
                out.append((h, self.ray.get(h), ""))
            except Exception as exc:  # RayTaskError wraps the run's own exception
                cause = getattr(exc, "cause", None) or exc
                out.append((h, None, f"{type(cause).__name__}: {cause}"))
        return out

    def close(self) -> None:
        if self._started:
            self.ray.shutdown()


# ---------------------------------------------------------------------- progress
class Progress:
    """Runs done, failures and an ETA: a tqdm bar on a terminal, plain lines (at most one
    every `every_s`, and the last) otherwise."""

    def __init__(self, name: str, total: int, done: int, *, stream: Any = None,
                 every_s: float = 5.0) -> None:
        self.stream = stream or sys.stderr
        self.total, self.done, self.failed = total, done, 0
        self.name, self.every_s = name, every_s
        self._t0 = time.monotonic()
        self._start_done = done
        self._last = -math.inf
        self.bar = None
        if getattr(self.stream, "isatty", lambda: False)():
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, unit="run", desc=f"study {name}",
                            file=self.stream, dynamic_ncols=True)

    def eta_s(self) -> float:
        ran = self.done - self._start_done
        if ran <= 0:
            return math.nan
        return (time.monotonic() - self._t0) / ran * (self.total - self.done)

    def update(self, failed: bool) -> None:
        self.done += 1
        self.failed += int(failed)
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(failed=self.failed)
            return
        now = time.monotonic()
        if now - self._last >= self.every_s or self.done == self.total:
            self._last = now
            eta = self.eta_s()
            eta_text = "?" if math.isnan(eta) else f"{eta:.0f} s"
            print(f"study {self.name}: {self.done}/{self.total} runs done, {self.failed} "
                  f"failed, ETA {eta_text}", file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# --------------------------------------------------------------------- scheduler
@dataclass
class StudyOutcome:
    """What `run_study` did: runs in the study, run now, failed, and the wall time."""

    total: int
    ran: int
    failed: int
    wall_s: float
    directory: Path


def _payload(spec: StudySpec, run: Run, effort: float) -> dict[str, Any]:
    arm = spec.arms[run.arm]
    return {"task": spec.tasks[run.task], "robot": spec.robot,
            "patient_spec": spec.patient_spec(run.patient), "assist": arm.assist,
            "arm_support": arm.arm_support, "resist_kind": arm.resist_kind,
            "duration_s": spec.duration_s, "level": spec.level, "seed": run.seed,
            "effort_start": effort, "timeout_s": spec.timeout_s,
            "aan": dict(arm.aan)}


def _row(spec: StudySpec, run: Run, payload: dict[str, Any], attempts: int,
         metrics: dict[str, Any] | None, error: str) -> dict[str, Any]:
    row: dict[str, Any] = {
        "run_id": run.run_id, "arm": spec.arms[run.arm].name, "patient": run.patient,
        "session": run.session, "task": spec.tasks[run.task], "seed": run.seed,
        "status": "ok" if metrics is not None else "failed", "attempts": attempts,
        "error": error, "effort_start": payload["effort_start"],
        "patient_spec": payload["patient_spec"],
        "finished_at": datetime.now(UTC).isoformat(timespec="seconds")}
    if metrics is None:
        row["effort_end"] = payload["effort_start"]
    else:
        row.update(metrics)
    return row


def run_study(spec: StudySpec, spec_text: str, out_dir: str | Path, *,
              engine: Any = "local", jobs: int | None = None, address: str | None = None,
              progress_stream: Any = None,
              on_record: Callable[[dict[str, Any]], None] | None = None) -> StudyOutcome:
    """Run every unfinished run of `spec` into `out_dir` (created if missing), then write
    results.csv, summary.json and report.pdf there. `engine` "local" (`jobs` processes,
    default the cores) or "ray" (`address` of a running cluster, or a local instance), or
    an engine object with `slots`, `jobs`, `submit`, `wait` and `close` like theirs.
    `on_record` is called with each row as it is committed (tests use it)."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise StudyError(f"--out {out}: is a file; give a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StudyError(f"--out {out}: cannot create it ({exc.strerror})") from None
    if isinstance(engine, str) and engine not in ("local", "ray"):
        raise StudyError(f"unknown engine {engine!r}; valid engines: local, ray")
    if jobs is not None and jobs < 1:
        raise StudyError(f"--jobs must be >= 1, got {jobs}")
    store = StudyStore(out, spec, spec_text)
    t0 = time.perf_counter()
    finished = store.finished()
    chains = [list(c) for c in spec.chains()]
    total = sum(len(c) for c in chains)
    ready: list[tuple[int, int, float]] = []  # (chain, index in chain, effort)
    for ci, chain in enumerate(chains):
        effort = 1.0
        for k, run in enumerate(chain):
            row = finished.get(run.run_id)
            if row is None:
                ready.append((ci, k, effort))
                break
            effort = float(row["effort_end"])
    progress = Progress(spec.name, total, len(finished), stream=progress_stream)
    ran = failed = 0
    eng: Any = None
    try:
        if ready:
            if not isinstance(engine, str):
                eng = engine
            elif engine == "local":
                eng = LocalEngine(jobs or os.cpu_count() or 1)
            else:
                eng = RayEngine(address, jobs)
        inflight: dict[Any, tuple[int, int, dict[str, Any], int]] = {}
        while ready or inflight:
            while ready and len(inflight) < eng.slots:
                ci, k, effort = ready.pop(0)
                payload = _payload(spec, chains[ci][k], effort)
                inflight[eng.submit(payload)] = (ci, k, payload, 1)
            for handle, metrics, error in eng.wait(list(inflight)):
                ci, k, payload, attempts = inflight.pop(handle)
                if metrics is None and attempts < MAX_ATTEMPTS:
                    inflight[eng.submit(payload)] = (ci, k, payload, attempts + 1)
                    continue
                run = chains[ci][k]
                row = _row(spec, run, payload, attempts, metrics, error)
                store.record(row)
                if on_record is not None:
                    on_record(row)
                ran += 1
                failed += metrics is None
                progress.update(metrics is None)
                if k + 1 < len(chains[ci]):
                    ready.append((ci, k + 1, float(row["effort_end"])))
    finally:
        progress.close()
        if eng is not None:
            eng.close()
    rows = store.finished()
    store.close()
    wall = time.perf_counter() - t0
    write_results(rows.values(), out / "results.csv")
    _write_outputs(spec, out, wall, ran, engine if isinstance(engine, str)
                   else getattr(engine, "name", "custom"),
                   eng.jobs if eng is not None else 0)
    return StudyOutcome(total, ran, sum(r["status"] == "failed" for r in rows.values()),
                        wall, out)


def _cell(key: str, value: Any) -> str:
    if value is None:
        return ""
    if key in _FLOATS:
        x = float(value)
        return "" if math.isnan(x) else repr(x)
    return str(value)


def write_results(rows: Iterable[dict[str, Any]], path: Path) -> None:
    """results.csv: `RESULT_COLUMNS`, one row per run sorted by run_id, floats in their
    shortest exact form (repr), NULL/NaN as empty cells; written to a temporary file and
    renamed, so a reader never sees half a file."""
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(RESULT_COLUMNS)
        for row in sorted(rows, key=lambda r: r["run_id"]):
            w.writerow([_cell(k, row.get(k)) for k in RESULT_COLUMNS])
    os.replace(tmp, path)


def _write_outputs(spec: StudySpec, out: Path, wall_s: float, ran: int, engine: str,
                   jobs: int) -> None:
    from therapy import study_report

    rows = study_report.load_results(out / "results.csv")
    summary = study_report.summarize(rows)
    summary["study"] = {"name": spec.name, "digest": spec.digest, "spec": spec.canonical(),
                        "runs": len(rows),
                        "failed": sum(r["status"] == "failed" for r in rows),
                        "last_invocation": {"engine": engine, "jobs": jobs, "runs": ran,
                                            "wall_time_s": round(wall_s, 3),
                                            "runs_per_s": round(ran / wall_s, 4)
                                            if wall_s > 0 and ran else None}}
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=1, allow_nan=False))
    os.replace(tmp, out / "summary.json")
    study_report.write_report(rows, out / "report.pdf", title=f"Study {spec.name}")


# --------------------------------------------------------------------------- CLI
def study_main(argv: list[str]) -> int:
    """`python main.py study SPEC.toml --out DIR [--engine local|ray] [--address ADDR]
    [--jobs N]`: exit 0 when every run succeeded, 3 when some failed (recorded), 2 for a
    bad SPEC or a refused directory."""
    import argparse

    from game.study_spec import StudySpecError

    p = argparse.ArgumentParser(prog="main.py study",
                                description="Run a virtual-patient study (README, Studies)")
    p.add_argument("spec", metavar="SPEC.toml", help="the study SPEC")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="the study directory (created; an existing one is resumed)")
    p.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="local: a process pool over the cores (default); ray: Ray tasks")
    p.add_argument("--address", default=None,
                   help="with --engine ray: a running cluster's address (default: start a "
                        "local Ray instance for the study)")
    p.add_argument("--jobs", type=int, default=None,
                   help="runs at once (default: the cores, or the Ray cluster's CPUs)")
    args = p.parse_args(argv)
    if args.address is not None and args.engine != "ray":
        p.error("--address needs --engine ray")
    if args.jobs is not None and args.jobs < 1:
        p.error(f"argument --jobs: must be >= 1, got {args.jobs}")
    try:
        spec, text = load_study_spec(args.spec)
    except StudySpecError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    n = len(spec.runs())
    print(f"Study {spec.name}: {len(spec.arms)} arms x {spec.n} patients x {spec.sessions} "
          f"sessions x {len(spec.tasks)} tasks = {n} runs of {spec.duration_s:g} s on "
          f"{spec.robot}, engine {args.engine}")
    try:
        outcome = run_study(spec, text, args.out, engine=args.engine, jobs=args.jobs,
                            address=args.address)
    except StudyError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except Exception:
        traceback.print_exc()
        return 1
    rate = outcome.ran / outcome.wall_s if outcome.wall_s > 0 else math.nan
    print(f"  {outcome.ran} runs now ({outcome.total - outcome.ran} already done), "
          f"{outcome.failed} failed, {outcome.wall_s:.1f} s wall ({rate:.3f} runs/s)")
    for name in ("results.csv", "summary.json", "report.pdf"):
        print(f"  wrote {outcome.directory / name}")
    return 3 if outcome.failed else 0
