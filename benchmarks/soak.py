"""Soak: the window's device path, played by a virtual patient, for M minutes of wall time.

    python benchmarks/soak.py --minutes M [--task-seconds S] [--json OUT]

What runs is what the window runs, minus the drawing: `game.app.App` (off-screen, SDL's
dummy driver, sound off) with its records in an SQLite file in a temporary directory, its
`SceneManager`, and the play scene (`game.scenes.PlayScene`), which opens the device for
each task with `App.open_driver` → `game.app.realtime_driver` (the 1 kHz servo in its own
process, `device.realtime.RealtimeDriver` mode "process", simulated rehab3d), plays the
task through `game.session.TaskSession` with a virtual patient (`--patient`, default
"moderate") at the window's 60 Hz frame paced by the wall clock (`pygame.time.Clock`, as
`App.run`), records every trial as it ends through `game.recorder.BackgroundRecorder`,
and closes the device when the task ends. The results scene follows (it reads the
patient's previous session of the task, as the patient's side does) and stays for
`RESULTS_S`, then the next task starts. Session k plays task k mod 5 (shelves, stove,
eating, armwash, eggs) with assist mode k mod 6 (off, assist, resist, channel, error_aug,
aan), so 30 sessions cover every pair. Each frame the soak does what `App.frame` does
without the drawing: `scenes.update` and closing the recorders that are done. The task
modules are imported (each task built once) before the clock starts.

At M minutes the window is closed as a clinic closes it (`App.close`: the open task ends
"ended by the therapist", its device brakes and closes, the recorders write what they
hold). A device stop is not expected of this virtual patient on the simulator, with one
exception the soak tells apart: the servo's stall watchdog (`SafetyConfig`: 200 ms
without a refresh fades the field over 100 ms, then stops) after the game process was
kept off the CPU for that long by the machine (a gap between two refreshes of at least
those 300 ms, less `CLOCKS_S`, during which the whole game process used less than half
the gap in CPU time). That stop is the safety layer doing its job on an overloaded machine: it is
reported (`stops`, explained), the therapist resumes (hold G, as in the window) and the
run goes on. Device events that leave the device running (the reset of a resume, the
stiffness scaling, the passivity observer's damping) are notices: reported, counted.
Any other stop — or a stall the game made itself — is a failure, and the therapist's
Esc ends that task. Measured, and reported as happened (actual minutes,
actual ticks):

- the servo loop (`RealtimeDriver.loop_stats()` of each servo process just before it
  closes): ticks, periods later than 2 ms, the largest period; its CPU time. The ticks
  are what `loop_stats()` counts: its deadline grid's index, i.e. the 1 kHz periods of
  the servo's life; a period the loop missed under load is skipped, not run, so fewer
  ticks ran than that by the periods the late ones covered;
- resident memory (VmRSS of /proc/PID/status) of the game process and of the servo
  process, every `--sample-s` (and at each servo's open and close), open file descriptors
  (/proc/PID/fd), threads and child processes; the game's also at each idle point (the
  results scene after the recorder closed: no device, no writer thread), where each
  count must be the same every time;
- the records file (db + wal) at start, every sample and at the end, and what it holds
  (sessions, trials, hand-path samples, events), checked against what the game ended;
- every device stop, the servo processes that died, the shared-memory blocks left behind,
  the gaps between the game's refreshes of the servo's watchdog (a bounded histogram;
  each stall with the CPU time the game used in it) and its CPU time per frame.

Exit status 1 when the run went wrong (`failures` in the JSON says what; 128 + the
signal's number when SIGTERM or SIGINT ended it early, its report written all the same:
the window is closed at the next frame as at the run's end): an unexplained device
stop, a stall the game made itself (a refresh gap over the watchdog's 200 ms with the
game process busy), a servo process that died (or ended before it was closed), a
shared-memory block left after a close, a trial, sample, event or session the records do
not hold exactly as the game ended it, a records write still failing, or growth beyond
these bounds:

- Game RSS after warm-up: the least-squares slope of the game's samples taken after the
  first `WARMUP_S` (SQLite's page cache, pygame_gui's and the fonts' caches filling),
  times the fitted span, within `GAME_RSS_RATE_B_S` × span + `RSS_JITTER_B`. The rate is
  what a leak may cost in a clinic day: `GAME_RSS_DAY_B` (100 MB) over `CLINIC_DAY_S` (8 h
  of the window open) is 3.5 kB/s — a window that grows by more than half its own size
  (≈ 170 MB) in a day is leaking. The jitter term is what the allocator and the caches
  move RSS without a leak: `RSS_JITTER_B` = 4 MB, 2.7 times the largest growth fitted
  over the second minute of seven 2-minute runs on 2026-12-17 (0.20–1.48 MB, most of it
  the first play of each task × assist pair; the README has the figures). A 2-minute run
  thus fails a leak of ≳ 65 kB/s (1.9 GB a day; an injected 190 kB/s failed it, an
  injected one descriptor per task failed the descriptor check); a 60-minute run one of
  ≳ 4.6 kB/s.
- Servo RSS, per process: the pooled slope over each servo's samples after its first
  `SERVO_WARMUP_S` (one intercept per process: each is a fresh process; every process
  measured steps once by ≈ 0.25 MB 6–12 s after its start, then stays flat), times its
  longest life, within `SERVO_RSS_RATE_B_S` × life + `RSS_JITTER_B`. A servo process lives
  one task, at most 1800 s (a plan item's longest, `therapy.settings`); 10 MB over that
  life is 5.6 kB/s. The loop runs with the garbage collector off, so a reference cycle
  made per tick would show here at 1 kHz × its size.
- File descriptors, threads and child processes of the game at the idle points: never
  more than at the first idle point (exactly: a leak of one per task shows); each servo
  process's descriptors at its close no more than at its open.
- Records file: after the window closed (all connections closed, the WAL checkpointed),
  the database grew (page count × page size) by no more than the rows the game wrote at
  SQLite's record format cost: `SAMPLE_ROW_B` per hand-path sample (44 B table cell +
  20 B index cell with their 2 B cell pointers, pages ≥ 90 % full for appended rows),
  `TRIAL_ROW_B` per trial, `EVENT_ROW_B` per event and `SESSION_ROW_B` per session (its
  params JSON), plus `PAGE_SLACK_B` (interior pages, one part-filled page per table and
  index); and by at least the raw numbers of the samples (5 × 8 B each), so the data
  really is in the file. The WAL never exceeds its auto-checkpoint size plus one
  transaction (`wal_bound_b`): a starved checkpoint would grow it without end.

Late periods are reported, not judged: the simulator's plant does not run between ticks,
so a late tick there cannot stop the robot (the overrun stop applies to hardware). On a
shared 2-core machine they measure the machine's load as much as the loop.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import platform
import signal
import sqlite3
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

#: the game's fixed frame [Hz] (`game.tasks.base.FRAME_S`)
FRAME_HZ = 60
#: default length of each task [s] (the window's shortest free-play length), shorter
#: in short runs so that the five tasks are played in turn (`default_task_s`)
TASK_S = 60.0
#: how often the processes and the records file are sampled [s]
SAMPLE_S = 5.0
#: the game's warm-up: samples before this [s] are not fitted
WARMUP_S = 60.0
#: a servo process's warm-up: its samples younger than this [s] are not fitted
SERVO_WARMUP_S = 15.0
#: the results scene stays at least this long [s] (and until its recorder closed) ...
RESULTS_S = 1.0
#: ... but no longer than this [s] (a recorder that cannot write is a failure)
RESULTS_MAX_S = 10.0
#: the therapist reacts to a stop after this long [s] ...
THERAPIST_S = 1.0
#: ... and gives up on a resume that has not freed the device after this long [s]
RESUME_MAX_S = 5.0
#: a frame gap this long is kept as a stall [s]: below the servo's stall watchdog
#: (`device.safety.SafetyConfig.game_timeout_s`, 200 ms), so every gap that fades the
#: field is kept
STALL_S = 0.150
#: the game's and the servo's clocks agree to this [s] (a servo tick and the reads)
CLOCKS_S = 0.005

#: a clinic day: the window open for 8 h [s]
CLINIC_DAY_S = 8 * 3600.0
#: what a leak may cost the game process over a clinic day [B]
GAME_RSS_DAY_B = 100e6
GAME_RSS_RATE_B_S = GAME_RSS_DAY_B / CLINIC_DAY_S
#: a servo process's longest life (a plan item's longest task, `therapy.settings`) [s]
SERVO_LIFE_MAX_S = 1800.0
#: what a leak may cost a servo process over that life [B]
SERVO_RSS_LIFE_B = 10e6
SERVO_RSS_RATE_B_S = SERVO_RSS_LIFE_B / SERVO_LIFE_MAX_S
#: RSS moves this much without a leak (allocator, caches) [B] (module docstring)
RSS_JITTER_B = 4e6

#: records: bytes per row at SQLite's record format (module docstring) [B]
SAMPLE_ROW_B = 76
TRIAL_ROW_B = 400
EVENT_ROW_B = 200
SESSION_ROW_B = 2000
PAGE_SLACK_B = 64 * 4096
#: the raw numbers of one sample row (trial id, t, x, y, z as 8-byte values) [B]
SAMPLE_RAW_B = 5 * 8
#: the WAL may exceed its auto-checkpoint size by one transaction: a trial's pages [pages]
WAL_TRANSACTION_PAGES = 100

PATIENT_ID = "soak-patient"
SCREEN = (1280, 720)
_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


# ---------------------------------------------------------------------- /proc readers
def proc_status(pid: int) -> dict[str, int] | None:
    """VmRSS [B] and Threads of a process from /proc/PID/status; None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    out: dict[str, int] = {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key == "VmRSS":
            out["rss_b"] = int(value.split()[0]) * 1024
        elif key == "Threads":
            out["threads"] = int(value)
    return out if "rss_b" in out else None  # a zombie has no VmRSS


def _stat_fields(pid: int) -> list[str] | None:
    """/proc/PID/stat from its third field (state) on; None when it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat[stat.rfind(")") + 2:].split()  # comm may hold spaces and parentheses


def cpu_s(pid: int) -> float | None:
    """User + system CPU time [s] a process has used; None when it is gone."""
    f = _stat_fields(pid)
    return None if f is None else (int(f[11]) + int(f[12])) / _CLK_TCK


def fd_count(pid: int) -> int | None:
    """Open file descriptors of a process (/proc/PID/fd); None when it is gone."""
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None


def child_pids(pid: int) -> list[int]:
    """The processes whose parent is `pid` (zombies included)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            f = _stat_fields(int(entry))
            if f is not None and len(f) > 1 and int(f[1]) == pid:
                out.append(int(entry))
    return sorted(out)


def file_size(path: Path) -> int:
    try:
        return path.stat().st_size
    except FileNotFoundError:
        return 0


# ----------------------------------------------------------------------------- bounds
def default_task_s(minutes: float) -> float:
    """Each task's length [s]: `TASK_S`, or 7.5 s per minute of the run when that is less
    (a 2-minute run plays the five tasks, 15 s each, with the servo's start between)."""
    return min(TASK_S, 7.5 * minutes)


def wal_bound_b(autocheckpoint_pages: int, page_b: int) -> int:
    """The largest the WAL file may grow [B]: a 32-byte header and frames of a 24-byte
    header plus a page, up to the auto-checkpoint and one transaction past it."""
    return 32 + (autocheckpoint_pages + WAL_TRANSACTION_PAGES) * (24 + page_b)


def growth_bound(rate_b_s: float, span_s: float) -> float:
    """The RSS growth [B] allowed over `span_s`: the leak rate's share plus the jitter."""
    return rate_b_s * span_s + RSS_JITTER_B


def slope(t: Any, y: Any) -> float:
    """Least-squares slope of y over t (NaN with fewer than two distinct times)."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    if len(t) < 2 or np.ptp(t) <= 0:
        return math.nan
    tc = t - t.mean()
    return float(np.dot(tc, y - y.mean()) / np.dot(tc, tc))


def pooled_slope(groups: list[tuple[Any, Any]]) -> float:
    """One slope for several series, each with its own intercept (fixed effects): the
    within-series least squares. NaN when no series has two distinct times."""
    num = den = 0.0
    for t, y in groups:
        t, y = np.asarray(t, float), np.asarray(y, float)
        if len(t) < 2:
            continue
        tc = t - t.mean()
        num += float(np.dot(tc, y - y.mean()))
        den += float(np.dot(tc, tc))
    return num / den if den > 0 else math.nan


def preload_tasks(robot: str) -> None:
    """Import the five tasks' modules and build each once: the one-off cost the window
    pays on each task's first play lands before the clock starts, so the warm-up is
    about caches filling, not about modules loading."""
    from device.robots import load_robot
    from game.tasks import TASKS, make_task
    from therapy.workspace import default_workspace

    ws = default_workspace(load_robot(robot))
    for name in TASKS:
        make_task(name, ws, level=1, duration_s=1.0)


# ------------------------------------------------------------------------ frame gaps
class FrameGaps:
    """The gaps between the game's refreshes of the servo's watchdog (one a frame) in
    bounded memory: a 1 ms histogram up to 2 s, the largest, and each stall (a gap over
    `STALL_S`) with the CPU time the game's main thread and the whole game process used
    during it (less than half the gap for the process: the machine kept it waiting)."""

    BINS = 2001

    def __init__(self) -> None:
        self.hist = np.zeros(self.BINS, dtype=np.int64)
        self.max_s = 0.0
        self.count = 0
        self.stalls: list[dict[str, Any]] = []

    def add(self, t_s: float, gap_s: float, thread_cpu_s: float, proc_cpu_s: float,
            session: int, gap_max_s: float | None = None) -> None:
        """One gap [s] ending at `t_s`; `gap_max_s` is the longest it can have been (the
        write's time is known to within the time the refresh call took)."""
        gap_max_s = gap_s if gap_max_s is None else gap_max_s
        self.hist[min(int(gap_s * 1e3), self.BINS - 1)] += 1
        self.count += 1
        self.max_s = max(self.max_s, gap_s)
        if gap_max_s > STALL_S:
            self.stalls.append({
                "t_s": round(t_s, 3), "session": session, "gap_ms": round(1e3 * gap_s, 1),
                "gap_max_ms": round(1e3 * gap_max_s, 1),
                "thread_cpu_ms": round(1e3 * thread_cpu_s, 1),
                "process_cpu_ms": round(1e3 * proc_cpu_s, 1),
                "cause": "machine" if proc_cpu_s < 0.5 * gap_max_s else "game"})

    def percentile_ms(self, q: float) -> float:
        """The q-th percentile [ms] (to the 1 ms bin's upper edge)."""
        if not self.count:
            return 0.0
        idx = int(np.searchsorted(np.cumsum(self.hist), q / 100.0 * self.count))
        return float(min(idx, self.BINS - 1) + 1)

    def over(self, s: float) -> int:
        return int(self.hist[int(s * 1e3):].sum())


# ------------------------------------------------------------------- the watched device
@dataclass
class ServoLife:
    """One servo process, from the play scene's open to its close."""

    index: int
    game: str
    assist: str
    pid: int
    opened_at_s: float
    open_s: float
    shm_names: tuple[str, ...]
    samples: list[tuple[float, int, int]] = field(default_factory=list)  # age, rss, fds
    closed_at_s: float | None = None
    alive_at_close: bool | None = None
    exitcode: int | None = None
    cpu_s: float | None = None
    loop: dict[str, float] = field(default_factory=dict)
    shm_left: list[str] = field(default_factory=list)

    @property
    def life_s(self) -> float | None:
        return None if self.closed_at_s is None else self.closed_at_s - self.opened_at_s

    def to_dict(self) -> dict[str, Any]:
        life = self.life_s
        return {"index": self.index, "game": self.game, "assist": self.assist,
                "pid": self.pid, "opened_at_s": round(self.opened_at_s, 3),
                "open_s": round(self.open_s, 3),
                "life_s": None if life is None else round(life, 3),
                "alive_at_close": self.alive_at_close, "exitcode": self.exitcode,
                "cpu_s": self.cpu_s, "loop": self.loop, "shm_left": self.shm_left,
                "samples": [[round(a, 3), r, f] for a, r, f in self.samples]}


class WatchedDriver:
    """The window's `RealtimeDriver`, handed to the play scene unchanged, and watched by
    the soak: its servo process's pid, memory and descriptors, its loop statistics just
    before it closes, and what is left after (the exit code, the shared-memory blocks).
    The pid and the block names are the driver's private attributes: the driver offers
    no public handle on its process."""

    def __init__(self, driver: Any, soak: Soak, opened_at_s: float, open_s: float) -> None:
        self._driver = driver
        self._soak = soak
        names = tuple(b.name for b in (driver._ctrl, driver._fields, driver._state))
        self.life = ServoLife(len(soak.lives), soak.game, soak.assist,
                              int(driver._worker.pid), opened_at_s, open_s, names)
        #: the last refresh: (soak time after it, main thread's and process's CPU time,
        #: soak time before it) [s]
        self.last_refresh: tuple[float, float, float, float] | None = None
        self.sample(opened_at_s)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._driver, name)

    def keepalive(self) -> None:
        """The game's refresh of the servo's stall watchdog (once a frame): timed."""
        before = self._soak.now()
        self._driver.keepalive()
        self._soak.refreshed(self, before)

    @property
    def alive(self) -> bool:
        worker = self._driver._worker
        return worker is not None and worker.is_alive()

    @property
    def exitcode(self) -> int | None:
        worker = self._driver._worker
        return None if worker is None else worker.exitcode

    def sample(self, now_s: float) -> tuple[float, int, int] | None:
        st, fds = proc_status(self.life.pid), fd_count(self.life.pid)
        if st is None or fds is None:
            return None
        s = (now_s - self.life.opened_at_s, st["rss_b"], fds)
        self.life.samples.append(s)
        return s

    def close(self) -> None:
        life, drv = self.life, self._driver
        if drv._worker is None or life.closed_at_s is not None:
            drv.close()
            return
        now = self._soak.now()
        life.alive_at_close = self.alive
        life.loop = {k: float(v) for k, v in drv.loop_stats().items()}
        life.cpu_s = cpu_s(life.pid)
        self.sample(now)
        life.closed_at_s = now
        worker = drv._worker
        drv.close()
        life.exitcode = worker.exitcode
        life.shm_left = [n for n in life.shm_names if Path("/dev/shm", n.lstrip("/")).exists()]
        if self._soak.driver is self:
            self._soak.driver = None


# ------------------------------------------------------------------------------ the soak
@dataclass
class Soak:
    """One soak run (see the module docstring)."""

    minutes: float
    task_s: float | None = None  # None: `default_task_s(minutes)`
    patient: str = "moderate"
    seed: int = 0
    robot: str = "rehab3d"
    sample_s: float = SAMPLE_S
    workdir: Path | None = None
    verbose: bool = True

    def __post_init__(self) -> None:
        from therapy.virtual_patient import PRESETS

        if not (isinstance(self.minutes, int | float) and math.isfinite(self.minutes)
                and self.minutes > 0):
            raise ValueError(f"--minutes must be a positive number, got {self.minutes!r}")
        if self.task_s is None:
            self.task_s = default_task_s(self.minutes)
        if not (math.isfinite(self.task_s) and self.task_s > 0):
            raise ValueError(f"--task-seconds must be a positive number, got {self.task_s!r}")
        if not (math.isfinite(self.sample_s) and self.sample_s > 0):
            raise ValueError(f"--sample-s must be a positive number, got {self.sample_s!r}")
        if self.patient not in PRESETS:
            raise ValueError(f"--patient {self.patient!r}: valid patients: "
                             f"{', '.join(PRESETS)}")
        if self.seed < 0:
            raise ValueError(f"--seed must be a non-negative integer, got {self.seed}")
        from device.safety import SafetyConfig

        cfg = SafetyConfig()  # the play scene's, but for the force limit
        #: a refresh gap past this fades the field; past `stall_stop_s` it stops [s]
        self.watchdog_s = cfg.game_timeout_s
        self.stall_stop_s = cfg.game_timeout_s + cfg.fade_out_s
        self.t0 = time.monotonic()
        self.run_s = 0.0
        self.lives: list[ServoLife] = []
        self.driver: WatchedDriver | None = None
        self.game = self.assist = ""
        self.samples: list[dict[str, Any]] = []
        self.idle: list[dict[str, Any]] = []
        self.sessions: list[dict[str, Any]] = []
        self.stops: list[dict[str, Any]] = []
        self.notices: list[dict[str, Any]] = []
        self.failures: list[str] = []
        self.gaps = FrameGaps()
        self.frames = 0
        self.cpu = {"thread_s": 0.0, "process_s": 0.0}
        self._stop: dict[str, Any] | None = None  # the stop the therapist is handling
        self._judged = 0  # device events of this session already judged
        #: why the run must end before its time (a signal), or None
        self.stop_requested: str | None = None

    def now(self) -> float:
        return time.monotonic() - self.t0

    def refreshed(self, drv: WatchedDriver, before: float) -> None:
        """A refresh of the watchdog, written between `before` and now (soak time [s]):
        the gap since the device's last one (from write to write, and the longest it
        can have been: the machine may hold the game between a clock read and the
        write), with the CPU time the game used in it — what the servo's stall watchdog
        measures."""
        now, th, pr = self.now(), time.thread_time(), time.process_time()
        last = drv.last_refresh
        if last is not None:
            self.gaps.add(now, now - last[0], th - last[1], pr - last[2], len(self.sessions),
                          gap_max_s=now - last[3])
        drv.last_refresh = (now, th, pr, before)

    def log(self, text: str) -> None:
        if self.verbose:
            print(f"[{self.now():8.1f} s] {text}", flush=True)

    # ---------------------------------------------------------------- the device
    def open_driver(self, robot: str, seed: int, safety: Any = None) -> WatchedDriver:
        """The app's driver factory: `game.app.realtime_driver`, watched."""
        from game.app import realtime_driver

        t = self.now()
        drv = WatchedDriver(realtime_driver(robot, seed, safety), self, t, self.now() - t)
        self.lives.append(drv.life)
        self.driver = drv
        self.log(f"servo process {drv.life.pid} opened in {drv.life.open_s:.2f} s "
                 f"({self.game}, assist {self.assist})")
        return drv

    # ---------------------------------------------------------------- sampling
    def sample(self, db: Path) -> None:
        now = self.now()
        pid = os.getpid()
        st = proc_status(pid) or {}
        row: dict[str, Any] = {
            "t_s": round(now, 3), "game_rss_b": st.get("rss_b"), "game_fds": fd_count(pid),
            "game_threads": st.get("threads"), "db_b": file_size(db),
            "wal_b": file_size(Path(f"{db}-wal"))}
        if self.driver is not None:
            s = self.driver.sample(now)
            row.update(servo_pid=self.driver.life.pid, servo_rss_b=s[1] if s else None,
                       servo_fds=s[2] if s else None)
        self.samples.append(row)

    def idle_point(self) -> None:
        pid = os.getpid()
        st = proc_status(pid) or {}
        self.idle.append({"t_s": round(self.now(), 3), "after_session": len(self.sessions),
                          "game_rss_b": st.get("rss_b"), "fds": fd_count(pid),
                          "threads": st.get("threads"), "children": len(child_pids(pid))})

    # ---------------------------------------------------------------- sessions
    def payload(self, k: int) -> dict[str, Any]:
        """The play scene's payload of session k: the patient's side's (settings, plan
        index and day, the patient's id: recorded) with a virtual patient at the hand."""
        from game.scenes import plan_day
        from game.tasks import TASKS
        from therapy.settings import GAME_MODE, TaskSettings
        from therapy.strategies import ASSIST_MODES

        games = list(TASKS)
        game, mode = games[k % len(games)], ASSIST_MODES[k % len(ASSIST_MODES)]
        strategy = next(s for s, m in GAME_MODE.items() if m == mode)
        settings = TaskSettings(game, strategy=strategy, robot=self.robot)
        self.game, self.assist = game, mode
        return {"game": game, "level": settings.level, "assist": mode,
                "duration_s": float(self.task_s), "patient": self.patient,
                "patient_id": PATIENT_ID, "settings": settings.to_dict(),
                "plan_index": k % len(games), "plan_day": plan_day()}

    def session_done(self, play: Any, ended_early: bool) -> None:
        """What the play scene's task and session ended with (read from the scene);
        `ended_early`: the therapist's Esc or the window's close ended it."""
        task, session = play.task, play.session
        self._judge_stops(play)
        self.sessions.append({
            "index": len(self.sessions), "game": play.payload["game"],
            "assist": play.payload["assist"], "task_t_s": round(task.t, 3),
            "completed": bool(task.done and not ended_early),
            "trials": len(task.trials), "successes": sum(t.success for t in task.trials),
            "samples": int(sum(len(p) for p in task.trial_paths)),
            "events": len(session.events()), "stops": len(session.device_events)})
        self._judged = 0
        self._stop = None

    # ---------------------------------------------------------------- stops
    def _judge_stops(self, play: Any, seen: float | None = None) -> list[dict[str, Any]]:
        """Judge the session's device events not judged yet and return the new stops. An
        event that left the device running (status ok: the reset of a resume, a
        stiffness scaling, the passivity observer's damping) is a notice, reported and
        counted; a stall stop is explained when the game was kept off the CPU (a
        "machine" stall) just before it was `seen` (soak time [s], default now); any
        other stop is a failure."""
        from device.state import Reason

        events = play.session.device_events[self._judged:]
        self._judged += len(events)
        seen = self.now() if seen is None else seen
        session = len(self.sessions)
        out = []
        for ev in events:
            rec = {**ev, "session": session, "game": play.payload["game"],
                   "seen_at_s": round(seen, 3)}
            if ev.get("type") == "ok":
                self.notices.append(rec)
                continue
            why = None
            if ev.get("reason") == Reason.GAME_STALLED.text:
                why = next((s for s in reversed(self.gaps.stalls)
                            if s["session"] == session and s["cause"] == "machine"
                            and s["gap_max_ms"] >= 1e3 * (self.stall_stop_s - CLOCKS_S)
                            and seen - 1.0 <= s["t_s"] <= seen + 0.1), None)
            rec["explained_by"] = why
            self.stops.append(rec)
            out.append(rec)
            if why is None:
                self.failures.append(
                    f"device stop in session {session} ({play.payload['game']}) at servo "
                    f"t = {ev['t']} s: {ev.get('detail') or ev.get('reason')}"
                    + ("" if ev.get("reason") != Reason.GAME_STALLED.text else
                       " — no stall of the machine explains it"))
        return out

    def _key(self, app: Any, kind: int, key: int) -> None:
        import pygame

        app.process(pygame.event.Event(kind, {"key": key, "mod": 0, "unicode": "",
                                              "scancode": 0}))

    def _watch_play(self, app: Any, play: Any) -> None:
        """The therapist at the play scene: `THERAPIST_S` after a stop, an explained stall
        stop is resumed (G held until the device is free: the window's resume; pressed
        again when another explained stop comes during the resume), anything else ends
        the task (Esc). A dead servo is a failure."""
        import pygame

        from device.state import Reason

        drv = self.driver
        if drv is not None and not drv.alive and not any(
                f.startswith(f"servo process {drv.life.pid}") for f in self.failures):
            self.failures.append(f"servo process {drv.life.pid} died during play (exit "
                                 f"code {drv.exitcode})")
        hand = play.session.hand
        now = self.now()
        st = self._stop
        if hand.status == "ok" and not hand.holding:
            if st is not None and st.get("g_down"):
                self._key(app, pygame.KEYUP, pygame.K_g)
                self.log(f"resumed after {now - st['since']:.2f} s")
            self._stop = None
            return
        if st is None:
            self._stop = {"since": now}
            return
        if st.get("action") == "end" or now - st["since"] < THERAPIST_S:
            return
        resuming = st.get("action") == "resume"
        new = self._judge_stops(play, now if resuming else st["since"])
        if hand.reason == Reason.SERVO_LOST.text and not st.get("lost"):
            st["lost"] = True
            self.failures.append(f"session {len(self.sessions)}: the servo stopped "
                                 f"publishing ({hand.reason})")
        if resuming and not new:
            if now - st["pressed"] < RESUME_MAX_S:
                return
            self.failures.append(f"session {len(self.sessions)}: the resume did not free "
                                 f"the device within {RESUME_MAX_S:g} s ({hand.status}, "
                                 f"{hand.reason or 'braked'})")
        elif new and all(x["explained_by"] for x in new):
            self.log(f"device {hand.status} ({hand.reason}) after a "
                     f"{new[-1]['explained_by']['gap_max_ms']:.0f} ms stall of the machine: the "
                     f"therapist {'presses G again' if resuming else 'resumes'}")
            if st.get("g_down"):  # a hold counts once: release and press again
                self._key(app, pygame.KEYUP, pygame.K_g)
            self._key(app, pygame.KEYDOWN, pygame.K_g)
            st.update(action="resume", g_down=True, pressed=now)
            return
        elif not new and hand.status == "ok":
            self.failures.append(f"session {len(self.sessions)}: braked for "
                                 f"{now - st['since']:.1f} s without a stop")
        self.log(f"device {hand.status} ({hand.reason or 'braked'}): the therapist ends "
                 f"the task")
        if st.get("g_down"):
            self._key(app, pygame.KEYUP, pygame.K_g)
        st.update(action="end", g_down=False)
        self._key(app, pygame.KEYDOWN, pygame.K_ESCAPE)

    # ---------------------------------------------------------------- the run
    def run(self) -> dict[str, Any]:
        os.environ["SDL_VIDEODRIVER"] = "dummy"  # nothing is drawn: no display needed
        os.environ["SDL_AUDIODRIVER"] = "dummy"
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        if self.workdir is not None:
            self.workdir.mkdir(parents=True, exist_ok=True)
            return self._run(self.workdir)
        with tempfile.TemporaryDirectory(prefix="soak-") as tmp:
            return self._run(Path(tmp))

    def _run(self, workdir: Path) -> dict[str, Any]:
        import pygame

        from game.app import App
        from game.scenes import Transition

        db = workdir / "records.sqlite3"
        started = _dt.datetime.now().astimezone().isoformat(timespec="seconds")
        load_start = list(os.getloadavg())
        pygame.init()
        app = App(robot=self.robot, seed=self.seed, driver_factory=self.open_driver,
                  surface=pygame.Surface(SCREEN), sound=False, db_path=db)
        files: dict[str, Any] = {}
        closing_play = False
        try:
            app.start()
            app.records.ensure_patient(PATIENT_ID)
            preload_tasks(self.robot)
            play = app.scenes.scenes["play"]
            conn = app.records.conn
            files["page_size_b"] = int(conn.execute("PRAGMA page_size").fetchone()[0])
            files["wal_autocheckpoint_pages"] = int(
                conn.execute("PRAGMA wal_autocheckpoint").fetchone()[0])
            files["start"] = {"db_b": file_size(db), "wal_b": file_size(Path(f"{db}-wal")),
                              "pages": int(conn.execute("PRAGMA page_count").fetchone()[0])}
            self.t0 = time.monotonic()
            end_s = 60.0 * self.minutes
            self.sample(db)
            clock = pygame.time.Clock()
            k = 0
            results_since: float | None = None
            app.scenes.go(Transition("play", self.payload(k)))
            next_sample = self.now() + self.sample_s
            cpu0 = (time.thread_time(), time.process_time())
            while True:
                dt = clock.tick(FRAME_HZ) / 1000.0  # as App.run
                if self.now() >= end_s or self.stop_requested:
                    break
                for event in pygame.event.get():
                    if event.type == pygame.QUIT:  # SDL's own SIGTERM/SIGINT handling
                        self.stop_requested = self.stop_requested or "SDL quit event"
                    else:
                        app.process(event)
                app._guarded(app.scenes.update, dt)
                for rec in list(app.recorders):  # as App.frame does
                    if rec.ended and rec.pending == 0:
                        rec.close()
                        app.recorders.remove(rec)
                self.frames += 1
                scene = app.scenes.current
                if scene.name == "play":
                    self._watch_play(app, play)
                elif scene.name == "results":
                    if results_since is None:
                        results_since = self.now()
                        self.session_done(play, bool(scene.payload.get("ended_early")))
                        s = self.sessions[-1]
                        self.log(f"session {s['index']} {s['game']}/{s['assist']} ended: "
                                 f"{s['trials']} trials ({s['successes']} successes), "
                                 f"{s['stops']} stops")
                    held = self.now() - results_since
                    if (held >= RESULTS_S and not app.recorders) or held >= RESULTS_MAX_S:
                        if app.recorders:
                            self.failures.append(
                                f"session {k}: the recorder still held "
                                f"{sum(r.pending for r in app.recorders)} writes after "
                                f"{RESULTS_MAX_S:g} s ({app.recorders[0].error})")
                        self.idle_point()
                        k += 1
                        results_since = None
                        app.scenes.go(Transition("play", self.payload(k)))
                else:
                    self.failures.append(f"the window left the play flow for the "
                                         f"{scene.name!r} scene (records error: "
                                         f"{app.db_error})")
                    break
                if self.now() >= next_sample:
                    self.sample(db)
                    while next_sample <= self.now():  # after a long open: no burst
                        next_sample += self.sample_s
            self.cpu = {"thread_s": time.thread_time() - cpu0[0],
                        "process_s": time.process_time() - cpu0[1]}
            # the run's end: what the files and processes hold while the window is open
            self.sample(db)
            files["run_end"] = {"db_b": file_size(db), "wal_b": file_size(Path(f"{db}-wal"))}
            closing_play = app.scenes.current.name == "play"
            if closing_play:
                self.log(f"{'stopping early' if self.stop_requested else 'time is up'}: "
                         f"closing the window during a task")
        finally:
            self.run_s = self.now()
            app.close()  # ends the open task as the therapist, brakes, writes, closes
        if closing_play:
            self.session_done(play, ended_early=True)
        files["end"] = {"db_b": file_size(db), "wal_b": file_size(Path(f"{db}-wal"))}
        records = self._check_records(db)
        files["end"]["pages"] = records.pop("page_count")
        report = self._report(started, files, records, app.rescued)
        report["machine"]["load_avg_at_start"] = load_start
        return report

    # ---------------------------------------------------------------- records
    def _check_records(self, db: Path) -> dict[str, Any]:
        conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
        try:
            def one(sql: str, *args: Any) -> Any:
                return conn.execute(sql, args).fetchone()[0]

            return {
                "sessions": one("SELECT count(*) FROM sessions WHERE patient_id = ?",
                                PATIENT_ID),
                "sessions_ended": one("SELECT count(*) FROM sessions WHERE ended_at IS NOT "
                                      "NULL"),
                "end_reasons": dict(conn.execute(
                    "SELECT coalesce(end_reason, 'open'), count(*) FROM sessions "
                    "GROUP BY 1").fetchall()),
                "trials": one("SELECT count(*) FROM trials"),
                "samples": one("SELECT count(*) FROM samples"),
                "events": one("SELECT count(*) FROM events"),
                "page_size_b": one("PRAGMA page_size"),
                "page_count": one("PRAGMA page_count"),
                "freelist_count": one("PRAGMA freelist_count"),
                "integrity": one("PRAGMA quick_check"),
            }
        finally:
            conn.close()

    # ---------------------------------------------------------------- the report
    def _report(self, started: str, files: dict[str, Any], records: dict[str, Any],
                rescued: list[Path]) -> dict[str, Any]:
        fail = self.failures
        lives = self.lives
        if self.stop_requested:
            fail.append(f"ended early by {self.stop_requested} after "
                        f"{self.run_s / 60.0:.2f} of {self.minutes:g} min")
        # -- the servo processes
        ticks = sum(lf.loop.get("ticks", 0.0) for lf in lives)
        late = sum(lf.loop.get("late_gt_2ms", 0.0) for lf in lives)
        pmax = max((lf.loop.get("period_max_s", 0.0) for lf in lives), default=0.0)
        for lf in lives:
            if lf.alive_at_close is False:
                fail.append(f"servo process {lf.pid} ({lf.game}) had ended before its close "
                            f"(exit code {lf.exitcode})")
            if lf.closed_at_s is None:
                fail.append(f"servo process {lf.pid} ({lf.game}) was never closed")
            elif lf.alive_at_close and lf.exitcode != 0:
                fail.append(f"servo process {lf.pid} exited with code {lf.exitcode}")
            if lf.shm_left:
                fail.append(f"servo process {lf.pid}: shared-memory blocks left after its "
                            f"close: {', '.join(lf.shm_left)}")
            if lf.loop.get("field_error"):
                fail.append(f"servo process {lf.pid}: the last field failed validation")
            if len(lf.samples) >= 2 and lf.samples[-1][2] > lf.samples[0][2]:
                fail.append(f"servo process {lf.pid}: file descriptors grew from "
                            f"{lf.samples[0][2]} at open to {lf.samples[-1][2]} at close")
        groups = []
        for lf in lives:
            pts = [(a, r) for a, r, _ in lf.samples if a >= SERVO_WARMUP_S]
            if len(pts) >= 2:
                groups.append(([a for a, _ in pts], [r for _, r in pts]))
        s_slope = pooled_slope(groups)
        s_life = max((lf.life_s for lf in lives if lf.life_s is not None), default=0.0)
        s_growth = s_slope * s_life if math.isfinite(s_slope) else math.nan
        s_bound = growth_bound(SERVO_RSS_RATE_B_S, s_life)
        if math.isfinite(s_growth) and s_growth > s_bound:
            fail.append(f"servo RSS grew {s_growth / 1e6:.2f} MB over a {s_life:.0f} s life "
                        f"(pooled slope {s_slope / 1e3:.2f} kB/s), beyond the bound "
                        f"{s_bound / 1e6:.2f} MB")
        servo_cpu = [lf.cpu_s / lf.life_s for lf in lives
                     if lf.cpu_s is not None and lf.life_s]
        # -- the game process
        g = [(s["t_s"], s["game_rss_b"]) for s in self.samples
             if s["game_rss_b"] is not None and s["t_s"] >= WARMUP_S]
        if len(g) < 3:  # a run too short to fit past its warm-up
            g = []
        g_slope = slope([a for a, _ in g], [b for _, b in g])
        g_span = (g[-1][0] - g[0][0]) if len(g) >= 2 else 0.0
        g_growth = g_slope * g_span if math.isfinite(g_slope) else math.nan
        g_bound = growth_bound(GAME_RSS_RATE_B_S, g_span)
        if math.isfinite(g_growth) and g_growth > g_bound:
            fail.append(f"game RSS grew {g_growth / 1e6:.2f} MB over {g_span:.0f} s after "
                        f"the warm-up (slope {g_slope / 1e3:.2f} kB/s), beyond the bound "
                        f"{g_bound / 1e6:.2f} MB")
        if self.idle:
            first = self.idle[0]
            for key in ("fds", "threads", "children"):
                worst = max(self.idle, key=lambda p, key=key: p[key] or 0)
                if (worst[key] or 0) > (first[key] or 0):
                    fail.append(f"game {key} grew: {first[key]} at the first idle point, "
                                f"{worst[key]} after session {worst['after_session']}")
        for st in self.gaps.stalls:
            if st["cause"] == "game" and st["gap_ms"] > 1e3 * self.watchdog_s:
                fail.append(f"the game itself held a frame {st['gap_ms']:.0f} ms (process CPU "
                            f"{st['process_cpu_ms']:.0f} ms) in session {st['session']}: past "
                            f"the servo's {self.watchdog_s * 1e3:.0f} ms stall watchdog")
        # -- sessions, trials and the records
        played = self.sessions
        n_trials = sum(s["trials"] for s in played)
        n_samples = sum(s["samples"] for s in played)
        n_events = sum(s["events"] for s in played)
        for what, game_n, db_n in (("sessions", len(played), records["sessions"]),
                                   ("trials", n_trials, records["trials"]),
                                   ("hand-path samples", n_samples, records["samples"]),
                                   ("events", n_events, records["events"])):
            if game_n != db_n:
                fail.append(f"{game_n} {what} ended in the game, {db_n} in the records")
        if not played:
            fail.append("no session was played")
        if n_trials == 0:
            fail.append("no trial was recorded")
        if records["sessions_ended"] != records["sessions"]:
            fail.append(f"{records['sessions'] - records['sessions_ended']} sessions left "
                        f"open in the records")
        if records["integrity"] != "ok":
            fail.append(f"records quick_check: {records['integrity']}")
        if rescued:
            fail.append(f"sessions rescued to JSON (not written): "
                        f"{', '.join(map(str, rescued))}")
        completed = [s for s in played if s["completed"]]
        if len(completed) < len(played) - 1:
            fail.append(f"only {len(completed)} of {len(played)} sessions completed (the "
                        f"last may be cut by the window's close)")
        page_b = files["page_size_b"]
        db_growth = (files["end"]["pages"] - files["start"]["pages"]) * page_b
        db_max = (SAMPLE_ROW_B * records["samples"] + TRIAL_ROW_B * records["trials"]
                  + EVENT_ROW_B * records["events"] + SESSION_ROW_B * records["sessions"]
                  + PAGE_SLACK_B)
        db_min = SAMPLE_RAW_B * records["samples"]
        if not db_min <= db_growth <= db_max:
            fail.append(f"records grew {db_growth} B; the rows written explain "
                        f"{db_min}..{db_max} B")
        wal_max = max((s["wal_b"] for s in self.samples), default=0)
        wal_bound = wal_bound_b(files["wal_autocheckpoint_pages"], page_b)
        if wal_max > wal_bound:
            fail.append(f"the WAL reached {wal_max} B, beyond {wal_bound} B (the "
                        f"auto-checkpoint at {files['wal_autocheckpoint_pages']} pages plus "
                        f"one transaction): its checkpoints are starved")
        if files["end"]["wal_b"]:
            fail.append(f"the WAL holds {files['end']['wal_b']} B after the window closed")
        last_servo = next((lf for lf in reversed(lives) if lf.samples), None)
        explained = [s for s in self.stops if s["explained_by"]]
        return {
            "benchmark": "soak",
            "started": started,
            "machine": {"host": platform.node(), "python": platform.python_version(),
                        "cpus": os.cpu_count(), "platform": platform.platform(),
                        "load_avg_at_end": list(os.getloadavg())},
            "config": {"robot": self.robot, "patient": self.patient, "seed": self.seed,
                       "task_s": self.task_s, "sample_s": self.sample_s,
                       "frame_hz": FRAME_HZ, "minutes_requested": self.minutes},
            "minutes_run": round(self.run_s / 60.0, 3),
            "frames": self.frames,
            "servo": {
                "processes": len(lives), "ticks": int(ticks), "late_gt_2ms": int(late),
                "late_fraction": round(late / ticks, 6) if ticks else None,
                "period_max_ms": round(1e3 * pmax, 3),
                "open_s_max": round(max((lf.open_s for lf in lives), default=0.0), 3),
                "cpu_fraction_mean": round(float(np.mean(servo_cpu)), 4)
                if servo_cpu else None,
                "rss_start_b": lives[0].samples[0][1] if lives and lives[0].samples else None,
                "rss_end_b": last_servo.samples[-1][1] if last_servo else None,
                "rss_at_close_b": [lf.samples[-1][1] for lf in lives if lf.samples],
                "rss_slope_b_s": _r(s_slope), "rss_longest_life_s": round(s_life, 3),
                "rss_growth_b": _r(s_growth), "rss_growth_bound_b": round(s_bound),
                "fds_at_open": sorted({lf.samples[0][2] for lf in lives if lf.samples}),
                "fds_at_close": sorted({lf.samples[-1][2] for lf in lives if lf.samples}),
            },
            "game": {
                "pid": os.getpid(),
                "rss_start_b": self.samples[0]["game_rss_b"] if self.samples else None,
                "rss_end_b": self.samples[-1]["game_rss_b"] if self.samples else None,
                "rss_slope_b_s": _r(g_slope), "rss_fit_span_s": round(g_span, 3),
                "rss_growth_b": _r(g_growth), "rss_growth_bound_b": round(g_bound),
                "fds_start": self.samples[0]["game_fds"] if self.samples else None,
                "fds_end": self.samples[-1]["game_fds"] if self.samples else None,
                "idle_fds": sorted({p["fds"] for p in self.idle}),
                "idle_threads": sorted({p["threads"] for p in self.idle}),
                "idle_children": sorted({p["children"] for p in self.idle}),
                "cpu_ms_per_frame": round(1e3 * self.cpu["thread_s"] / max(self.frames, 1),
                                          3),
                "process_cpu_fraction": round(self.cpu["process_s"] / max(self.run_s, 1e-9),
                                              4),
                "refresh_gap_max_ms": round(1e3 * self.gaps.max_s, 3),
                "refresh_gap_p50_ms": self.gaps.percentile_ms(50),
                "refresh_gap_p99_ms": self.gaps.percentile_ms(99),
                "watchdog_ms": round(1e3 * self.watchdog_s, 3),
                "stall_stop_ms": round(1e3 * self.stall_stop_s, 3),
                "refresh_gaps_over_watchdog": self.gaps.over(self.watchdog_s),
                "refresh_gaps_over_stall_stop": self.gaps.over(self.stall_stop_s),
                "stalls": self.gaps.stalls,
            },
            "records": {
                "size_start_b": files["start"]["db_b"] + files["start"]["wal_b"],
                "size_end_b": files["end"]["db_b"] + files["end"]["wal_b"],
                "files": files, "wal_max_b": wal_max, "wal_bound_b": wal_bound,
                "growth_b": db_growth, "growth_explained_b": [db_min, db_max],
                "bytes_per_sample": round(db_growth / records["samples"], 2)
                if records["samples"] else None,
                **records,
            },
            "sessions_played": len(played), "sessions_completed": len(completed),
            "trials": n_trials, "hand_samples": n_samples,
            "stops": self.stops, "stops_explained": len(explained),
            "notices": self.notices,
            "notices_by_reason": {k: sum(n.get("reason") == k for n in self.notices)
                                  for k in sorted({n.get("reason", "") for n in self.notices})},
            "bounds": {"warmup_s": WARMUP_S, "servo_warmup_s": SERVO_WARMUP_S,
                       "game_rss_rate_b_s": round(GAME_RSS_RATE_B_S, 3),
                       "servo_rss_rate_b_s": round(SERVO_RSS_RATE_B_S, 3),
                       "rss_jitter_b": RSS_JITTER_B, "stall_s": STALL_S,
                       "record_bytes": {"sample": SAMPLE_ROW_B, "trial": TRIAL_ROW_B,
                                        "event": EVENT_ROW_B, "session": SESSION_ROW_B,
                                        "page_slack": PAGE_SLACK_B}},
            "failures": list(fail),
            "ok": not fail,
            "sessions": played,
            "idle_points": self.idle,
            "samples": self.samples,
            "servo_lives": [lf.to_dict() for lf in lives],
        }


def _r(x: float) -> float | None:
    return round(x, 3) if math.isfinite(x) else None


def table(r: dict[str, Any]) -> str:
    """The report as a table of text."""
    s, g, rec = r["servo"], r["game"], r["records"]

    def m(v: Any) -> str:
        return "-" if v is None else f"{v / 1e6:.1f} MB"

    def m2(v: Any) -> str:
        return "-" if v is None else f"{v / 1e6:+.2f} MB"

    def k(v: Any) -> str:
        return "-" if v is None else f"{v / 1e3:+.2f} kB/s"

    stops = (f"{len(r['stops'])} ({r['stops_explained']} explained by a stall of the "
             f"machine)" if r["stops"] else "none")
    notices = ", ".join(f"{n} × {k}" for k, n in r["notices_by_reason"].items()) or "none"
    rows = [
        ("wall time", f"{r['minutes_run']:.2f} min, {r['frames']} frames "
                      f"(started {r['started']})"),
        ("sessions / trials", f"{r['sessions_played']} played ({r['sessions_completed']} "
                              f"completed), {r['trials']} trials, {r['hand_samples']} hand "
                              f"samples"),
        ("servo processes", f"{s['processes']} (open ≤ {s['open_s_max']:.2f} s), "
                            f"{s['ticks']} ticks, CPU {100 * (s['cpu_fraction_mean'] or 0):.0f} %"),
        ("late periods > 2 ms", f"{s['late_gt_2ms']} ({100 * (s['late_fraction'] or 0):.3f} %)"),
        ("largest period", f"{s['period_max_ms']:.2f} ms"),
        ("servo RSS start → end", f"{m(s['rss_start_b'])} → {m(s['rss_end_b'])}"),
        ("servo RSS fit", f"{k(s['rss_slope_b_s'])}: {m2(s['rss_growth_b'])} over a "
                          f"{s['rss_longest_life_s']:.0f} s life (bound "
                          f"{m(s['rss_growth_bound_b'])})"),
        ("servo fds open / close", f"{s['fds_at_open']} / {s['fds_at_close']}"),
        ("game RSS start → end", f"{m(g['rss_start_b'])} → {m(g['rss_end_b'])}"),
        ("game RSS fit", f"{k(g['rss_slope_b_s'])}: {m2(g['rss_growth_b'])} over "
                         f"{g['rss_fit_span_s']:.0f} s (bound {m(g['rss_growth_bound_b'])})"),
        ("game fds / threads / children", f"idle {g['idle_fds']} / {g['idle_threads']} / "
                                          f"{g['idle_children']}; fds {g['fds_start']} at "
                                          f"start, {g['fds_end']} at end"),
        ("game frame CPU", f"{g['cpu_ms_per_frame']:.1f} ms/frame (main thread); the game "
                           f"process {100 * g['process_cpu_fraction']:.0f} % of a core"),
        ("watchdog refresh gaps", f"p50 {g['refresh_gap_p50_ms']:.0f} ms, p99 "
                                  f"{g['refresh_gap_p99_ms']:.0f} ms, max "
                                  f"{g['refresh_gap_max_ms']:.0f} ms; "
                                  f"{g['refresh_gaps_over_watchdog']} over "
                                  f"{g['watchdog_ms']:.0f} ms (field fades), "
                                  f"{g['refresh_gaps_over_stall_stop']} over "
                                  f"{g['stall_stop_ms']:.0f} ms (stops)"),
        ("records db + wal", f"{rec['size_start_b']} B → {rec['size_end_b']} B"),
        ("records growth", f"{rec['growth_b']} B ({rec['bytes_per_sample']} B/sample); rows "
                           f"explain {rec['growth_explained_b'][0]}.."
                           f"{rec['growth_explained_b'][1]} B"),
        ("records WAL max", f"{rec['wal_max_b']} B (bound {rec['wal_bound_b']} B)"),
        ("stops", stops),
        ("notices (device kept running)", notices),
        ("result", "ok" if r["ok"] else "FAILED"),
    ]
    w = max(len(a) for a, _ in rows)
    lines = [f"{a:<{w}}  {b}" for a, b in rows]
    lines += [f"  failure: {f}" for f in r["failures"]]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, required=True, help="wall time to run [min]")
    ap.add_argument("--task-seconds", type=float, default=None,
                    help=f"length of each task [s] (default: {TASK_S:g}, or 7.5 per "
                         f"minute of the run when less)")
    ap.add_argument("--patient", default="moderate", help="virtual patient preset")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sample-s", type=float, default=SAMPLE_S,
                    help=f"sampling interval [s] (default {SAMPLE_S:g})")
    ap.add_argument("--workdir", type=Path, default=None,
                    help="keep the records here (default: a temporary directory)")
    ap.add_argument("--json", type=Path, default=None, help="write the report here")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    args = ap.parse_args(argv)
    if args.json is not None and not args.json.parent.is_dir():
        ap.error(f"--json {args.json}: directory {args.json.parent} does not exist")
    try:
        soak = Soak(args.minutes, task_s=args.task_seconds, patient=args.patient,
                    seed=args.seed, sample_s=args.sample_s, workdir=args.workdir,
                    verbose=not args.quiet)
    except ValueError as e:
        ap.error(str(e))
    # a SIGTERM or SIGINT (a kill, a test's clean-up, Ctrl-C) ends the run at the next
    # frame through the window's close (every servo closed, every trial written) and
    # the report of what ran is still written
    def request_stop(signum: int, _frame: Any) -> None:
        soak.stop_requested = signal.Signals(signum).name

    signal.signal(signal.SIGTERM, request_stop)
    signal.signal(signal.SIGINT, request_stop)
    report = soak.run()
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    print(table(report))
    if soak.stop_requested:
        return 128 + (signal.SIGINT if soak.stop_requested == "SIGINT" else signal.SIGTERM)
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
