"""Crash safety of therapy.records under SIGKILL, and the therapist PIN never on disk.

A writer subprocess records trials (2 s of 60 Hz samples each) into one database file and
reports each trial on stdout right after ``record_trial`` returned (= committed). The test
kills it with SIGKILL at a random moment, 50 times in a row on the same file, and after
every kill checks ``PRAGMA integrity_check`` and that every reported trial is there with
all of its samples (and nothing that was never begun).
"""

from __future__ import annotations

import inspect
import os
import select
import signal
import sqlite3
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from therapy.auth import hash_pin, verify_pin
from therapy.export import export_trials
from therapy.records import Records

from .test_records import samples, trial

REPO = Path(__file__).resolve().parents[2]
RUNS = 50
SEED = 20240605
N_SAMPLES = len(samples())  # 2 s at 60 Hz
MAX_TRIALS_PER_RUN = 100_000  # never reached: every run is killed long before
STARTUP_TIMEOUT_S = 30.0
WAIT_TIMEOUT_S = 10.0


def crash_trial(index: int) -> dict:
    """A complete trial dict (as ``TrialResult.to_dict()``) without importing game."""
    return {"index": index, "success": index % 2 == 0, "t_start_s": 1.0 + 3 * index,
            "duration_s": 2.0, "movement_time_s": 1.234567, "path_length_ratio": 1.1,
            "peak_speed_mps": 0.321, "outcome": "reached", "points": 10 * index,
            "extra": {"err_m": 0.0123}, "sparc": -1.41403, "ldlj": -5.81636,
            "velocity_peaks": 2}


def seed_for(session_id: int, index: int) -> int:
    """The samples' seed of one trial, different for every (session, trial)."""
    return 1_000_003 * session_id + index


# The writer gets the helpers' own source (not an import of test_records, which would
# pull in pytest and game and cost ~0.45 s of start-up per run, x 50 runs).
WRITER = "\n".join([
    "import sys",
    "import numpy as np",
    "from therapy.records import Records",
    inspect.getsource(samples),
    inspect.getsource(crash_trial),
    inspect.getsource(seed_for),
    f"""
path, which, start = sys.argv[1], sys.argv[2], int(sys.argv[3])
print("opening", flush=True)
r = Records(path)
print("opened", flush=True)
r.ensure_patient("P1")
sid = r.start_session("P1", "rehab3d", "game", {{"game": "shelves"}}) if which == "new" \\
    else int(which)
print("session", sid, flush=True)
for i in range(start, start + {MAX_TRIALS_PER_RUN}):
    s = samples(seed=seed_for(sid, i))
    print("begin", i, flush=True)
    r.record_trial(sid, crash_trial(i), s)
    print("done", i, flush=True)  # only now is the trial reported as committed
print("finished", flush=True)
"""])


def kill_delay_s(rng: np.random.Generator, run: int) -> float:
    """When to kill, after the writer's first output ("opening", just before it opens the
    database): 10 % within 1 ms (during the open), 20 % 1-15 ms (open, patient and
    session set-up, the first trials), 70 % 15-150 ms (between trials or mid-transaction,
    after tens of trials). Run 0 is killed while it creates the database."""
    u = rng.random()
    if run == 0 or u < 0.1:
        return float(rng.uniform(0.0, 0.001))
    if u < 0.3:
        return float(rng.uniform(0.001, 0.015))
    return float(rng.uniform(0.015, 0.150))


def run_and_kill(path: Path, which: str, start: int, delay_s: float) -> list[str]:
    """Start a writer, SIGKILL it ``delay_s`` after its first line; its stdout lines."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    # unbuffered binary pipes: readline() below must not read ahead past the first line,
    # or communicate(), which reads the file descriptor itself, would miss those lines
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path), which, str(start)],
                            cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, bufsize=0)
    try:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], STARTUP_TIMEOUT_S)
        first = proc.stdout.readline() if ready else b""
        if first != b"opening\n":
            proc.kill()
            _, err = proc.communicate(timeout=WAIT_TIMEOUT_S)
            pytest.fail(f"writer did not start (first line {first!r}): {err.decode()}")
        time.sleep(delay_s)
        proc.send_signal(signal.SIGKILL)
        rest, err = proc.communicate(timeout=WAIT_TIMEOUT_S)
        assert proc.returncode == -signal.SIGKILL, f"writer ended by itself: {err.decode()}"
        # only whole lines: the kill can cut a line short ("begin " without its number:
        # with PYTHONUNBUFFERED print() writes its parts one by one), and a cut line
        # reports nothing
        *whole, _partial = rest.decode().split("\n")
        return [first.decode().strip(), *whole]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=WAIT_TIMEOUT_S)
        for pipe in (proc.stdout, proc.stderr):
            if pipe is not None:
                pipe.close()


def stage(lines: list[str]) -> str:
    """Where the kill landed, from the writer's last line."""
    last = lines[-1].split()[0]
    return {"opening": "during open", "opened": "patient/session set-up",
            "session": "before the first trial", "done": "between trials",
            "begin": "in record_trial"}[last]


def open_for_check(path: Path) -> tuple[sqlite3.Connection, bool]:
    """A connection to check the file with, and whether it had to roll back a journal.

    Read-only, so that closing it neither checkpoints nor removes the WAL: the next writer
    opens the file exactly as the kill left it. The one exception: a kill while the very
    first write created the file (before the switch to WAL) leaves a hot rollback journal,
    which only a writable connection may roll back (as the next ``Records`` would)."""
    conn = sqlite3.connect(f"{path.as_uri()}?mode=ro", uri=True)
    try:
        conn.execute("SELECT count(*) FROM sqlite_master").fetchone()
        return conn, False
    except sqlite3.OperationalError:
        conn.close()
        if not Path(f"{path}-journal").exists():
            raise
    return sqlite3.connect(path), True


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL (POSIX)")
def test_sigkill_at_random_moments_never_loses_a_committed_trial(tmp_path: Path) -> None:
    t0 = time.perf_counter()
    rng = np.random.default_rng(SEED)
    path = tmp_path / "crash.sqlite3"
    reported: set[tuple[int, int]] = set()  # (session, index) printed as committed
    in_flight: set[tuple[int, int]] = set()  # begun, not reported: may or may not be in
    stages: Counter[str] = Counter()
    before_first_commit = hot_journals = 0
    known_sid: int | None = None
    next_index = 0
    for run in range(RUNS):
        delay = kill_delay_s(rng, run)
        cont = known_sid is not None and bool(rng.random() < 0.5)
        which, start = (str(known_sid), next_index) if cont else ("new", 0)
        lines = run_and_kill(path, which, start, delay)
        stages[stage(lines)] += 1
        sid = next((int(x.split()[1]) for x in lines if x.startswith("session ")), None)
        done = [int(x.split()[1]) for x in lines if x.startswith("done ")]
        begun = [int(x.split()[1]) for x in lines if x.startswith("begin ")]
        before_first_commit += not done
        if sid is not None:
            assert done == list(range(start, start + len(done)))
            reported |= {(sid, i) for i in done}
            in_flight |= {(sid, i) for i in begun if i not in done}

        if not path.exists():  # killed before sqlite3 created the file
            assert not reported
            continue
        conn, rolled_back = open_for_check(path)
        hot_journals += rolled_back
        try:
            assert conn.execute("PRAGMA integrity_check").fetchall() == [("ok",)], run
            assert conn.execute("PRAGMA foreign_key_check").fetchall() == [], run
            if conn.execute("SELECT 1 FROM sqlite_master WHERE name = 'samples'").fetchone() \
                    is None:  # killed before the schema was committed
                assert not reported
                continue
            counts = dict(((s, i), n) for s, i, n in conn.execute(
                "SELECT t.session_id, t.idx, count(s.trial_id) FROM trials t "
                "LEFT JOIN samples s ON s.trial_id = t.id GROUP BY t.id"))
            assert reported <= set(counts), (run, sorted(reported - set(counts)))
            assert set(counts) <= reported | in_flight, run  # nothing never begun
            assert set(counts.values()) <= {N_SAMPLES}, run  # every trial complete
            for i in done:  # this run's trials: the samples exactly
                got = np.array(conn.execute(
                    "SELECT s.t, s.x, s.y, s.z FROM samples s JOIN trials t ON "
                    "t.id = s.trial_id WHERE t.session_id = ? AND t.idx = ? ORDER BY s.t",
                    (sid, i)).fetchall(), dtype=float)
                assert np.array_equal(got, samples(seed=seed_for(sid, i))), (run, sid, i)
            if sid is not None:
                known_sid = sid
                next_index = max((i for s, i in counts if s == sid), default=-1) + 1
        finally:
            conn.close()

    elapsed = time.perf_counter() - t0
    print(f"\n{RUNS} SIGKILLs in {elapsed:.1f} s; {len(reported)} trials reported committed, "
          f"{before_first_commit} runs killed before their first commit; stages: "
          f"{dict(stages)}; hot rollback journals (kill while creating the file): "
          f"{hot_journals}")
    assert before_first_commit >= 1 and stages["in record_trial"] >= 1
    assert RUNS - before_first_commit >= 5  # kills after committed trials too
    with Records(path) as r:  # and the file is still a usable records database
        assert r.conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        sid = r.start_session("P1", "rehab3d", "game")
        r.record_trial(sid, crash_trial(0), samples())


def test_the_pin_never_reaches_the_disk(tmp_path: Path) -> None:
    pin = "90417352"
    secret = pin.encode("utf-8")
    path = tmp_path / "r.sqlite3"
    exports = (tmp_path / "identified.csv", tmp_path / "deidentified.csv")

    def files() -> list[Path]:
        names = [path, Path(f"{path}-wal"), Path(f"{path}-shm"), *exports]
        return [p for p in names if p.exists()]

    with Records(path) as r:
        record = hash_pin(pin)
        r.set_credential(record)
        r.add_patient("P1", "Ada", "left", "note")
        sid = r.start_session("P1", "rehab3d", "game", {"game": "shelves", "level": 2})
        for i in range(3):
            r.record_trial(sid, trial(i), samples(seed=i))
        r.record_events(sid, [{"t": 0.5, "type": "trial_start", "detail": "0"}])
        r.end_session(sid)
        assert verify_pin(pin, r.get_credential())
        assert export_trials(path, exports[0]) == 3
        assert export_trials(path, exports[1], deidentify=True) == 3
        # with the writer's connection open the WAL holds the recent pages
        wal = Path(f"{path}-wal")
        assert wal.exists()
        raw = path.read_bytes() + wal.read_bytes()
        assert record.encode() in raw  # the scan does see what is stored
        for f in files():
            assert secret not in f.read_bytes(), f
    assert exports[0].exists() and exports[1].exists()
    for f in files():  # and after the close (checkpointed into the main file)
        assert secret not in f.read_bytes(), f
    assert record.encode() in path.read_bytes()
