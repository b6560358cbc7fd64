"""Therapy records in SQLite (standard library): patients, settings, sessions, trials,
events, calibrations and hand-path samples.

Durability contract (issue 5, "Records"):

* the journal is WAL with ``synchronous=FULL`` and foreign keys are enforced;
* every trial is written in ONE transaction (its row plus all of its samples), so a crash
  at any moment loses at most the trial in progress and nothing that was committed;
* the schema carries a version (``PRAGMA user_version``, plus a ``schema_version`` log
  table) and is brought up to date by the ordered ``MIGRATIONS``, one transaction each;
  a database from a newer version, a foreign SQLite database, a file that is not a
  database, a damaged or truncated one (``PRAGMA quick_check``, and the indexes of every
  table but ``samples`` against their rows) and, unless the reader asks for it
  (``readonly_ok``), a read-only one are refused with a one-line message naming the file
  and the problem, probed on a read-only connection that writes nothing, so the file
  and its directory are left byte for byte as they were;
* the database file is only ever opened by SQLite, never by a plain ``open()``: on POSIX,
  closing ANY descriptor of a file drops ALL of the process's fcntl locks on it (SQLite,
  "How To Corrupt An SQLite Database File", section 2.2), after which another process
  (the sqlite3 shell, a backup, ``python main.py export``) takes itself for the last
  connection and deletes the live WAL. The header is checked through SQLite (its first
  read of a file that is not a database fails with ``SQLITE_NOTADB``), before anything is
  written, so the same file can be opened by several ``Records`` of one process at once.

Times are ISO-8601 UTC strings; trial/event times are seconds of task time. Trial metrics
that are "not applicable" (NaN in ``TrialResult``, ``None`` in ``TrialResult.to_dict()``)
are stored as NULL and read back as ``None``.
"""

from __future__ import annotations

import json
import math
import os
import re
import sqlite3
import stat
import sys
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from therapy import reaching

#: marks a database as ours (``PRAGMA application_id``, "RHGB")
APPLICATION_ID = 0x52484742
AFFECTED_SIDES = ("left", "right", "both", "unknown")
#: hand-path samples must come at >= 50 Hz: median sample interval at most this [s]
MAX_SAMPLE_INTERVAL_S = 0.020
#: trials at least this long [s] must carry samples at the rate above
MIN_CHECKED_DURATION_S = 1.0
#: ``Records.end_session`` reasons (``sessions.end_reason``, schema version 4)
END_REASONS = ("completed", "ended_by_therapist", "interrupted")
#: what a new patient id may be (it ends up in file names of reports and exports)
PATIENT_ID_PATTERN = re.compile(r"[A-Za-z0-9_-]{1,64}")

#: ordered schema migrations; MIGRATIONS[i] takes the schema from version i to i + 1
MIGRATIONS: list[str] = [
    # 1: people, settings, sessions, trials, events
    f"""
    PRAGMA application_id = {APPLICATION_ID};
    CREATE TABLE schema_version (
        version INTEGER PRIMARY KEY,
        applied_at TEXT NOT NULL
    );
    CREATE TABLE patients (
        id TEXT PRIMARY KEY,
        display_name TEXT NOT NULL DEFAULT '',
        affected_side TEXT NOT NULL DEFAULT 'unknown'
            CHECK (affected_side IN ('left', 'right', 'both', 'unknown')),
        notes TEXT NOT NULL DEFAULT '',
        archived INTEGER NOT NULL DEFAULT 0 CHECK (archived IN (0, 1)),
        created_at TEXT NOT NULL
    );
    CREATE TABLE therapists (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL,
        created_at TEXT NOT NULL
    );
    CREATE TABLE settings (
        patient_id TEXT NOT NULL REFERENCES patients(id),
        task TEXT NOT NULL,
        settings TEXT NOT NULL,
        updated_at TEXT NOT NULL,
        PRIMARY KEY (patient_id, task)
    );
    CREATE TABLE sessions (
        id INTEGER PRIMARY KEY,
        patient_id TEXT NOT NULL REFERENCES patients(id),
        started_at TEXT NOT NULL,
        ended_at TEXT,
        robot TEXT NOT NULL,
        mode TEXT NOT NULL,
        params TEXT NOT NULL DEFAULT '{{}}'
    );
    CREATE TABLE trials (
        id INTEGER PRIMARY KEY,
        session_id INTEGER NOT NULL REFERENCES sessions(id),
        idx INTEGER NOT NULL CHECK (idx >= 0),
        success INTEGER NOT NULL CHECK (success IN (0, 1)),
        t_start_s REAL NOT NULL,
        duration_s REAL NOT NULL CHECK (duration_s >= 0),
        movement_time_s REAL,
        path_length_ratio REAL,
        peak_speed_mps REAL,
        outcome TEXT NOT NULL,
        points INTEGER NOT NULL DEFAULT 0,
        extra TEXT NOT NULL DEFAULT '{{}}',
        sparc REAL,
        ldlj REAL,
        velocity_peaks INTEGER NOT NULL DEFAULT 0,
        UNIQUE (session_id, idx)
    );
    CREATE TABLE events (
        id INTEGER PRIMARY KEY,
        session_id INTEGER NOT NULL REFERENCES sessions(id),
        t REAL NOT NULL,
        type TEXT NOT NULL,
        detail TEXT NOT NULL DEFAULT '',
        extra TEXT NOT NULL DEFAULT '{{}}'
    );
    CREATE INDEX sessions_patient ON sessions(patient_id, started_at);
    CREATE INDEX events_session ON events(session_id, t);
    """,
    # 2: calibrations and hand-path samples
    """
    CREATE TABLE calibrations (
        id INTEGER PRIMARY KEY,
        patient_id TEXT NOT NULL REFERENCES patients(id),
        session_id INTEGER REFERENCES sessions(id),
        created_at TEXT NOT NULL,
        hull_points TEXT NOT NULL,
        volume_m3 REAL NOT NULL CHECK (volume_m3 >= 0),
        rom TEXT NOT NULL DEFAULT '{}'
    );
    CREATE TABLE samples (
        trial_id INTEGER NOT NULL REFERENCES trials(id),
        t REAL NOT NULL,
        x REAL NOT NULL,
        y REAL NOT NULL,
        z REAL NOT NULL
    );
    CREATE INDEX samples_trial ON samples(trial_id, t);
    CREATE INDEX calibrations_patient ON calibrations(patient_id, created_at);
    """,
    # 3: the therapist credential, per-patient session plans, the calibrated box
    """
    CREATE TABLE credential (
        id INTEGER PRIMARY KEY CHECK (id = 1),
        record TEXT NOT NULL,
        updated_at TEXT NOT NULL
    );
    CREATE TABLE plans (
        patient_id TEXT PRIMARY KEY REFERENCES patients(id),
        plan TEXT NOT NULL,
        updated_at TEXT NOT NULL
    );
    ALTER TABLE calibrations ADD COLUMN box TEXT;
    """,
    # 4: how a session ended (NULL: still open, or ended before this version)
    """
    ALTER TABLE sessions ADD COLUMN end_reason TEXT
        CHECK (end_reason IS NULL
               OR end_reason IN ('completed', 'ended_by_therapist', 'interrupted'));
    """,
    # 5: the PIN lockout that survives a restart (failures, the lock's end in UTC epoch
    # seconds of the wall clock), and the scrypt record of the one-time recovery code
    # (NULL: none yet, as in every database set up before this version)
    """
    CREATE TABLE pin_lockout (
        id INTEGER PRIMARY KEY CHECK (id = 1),
        failures INTEGER NOT NULL CHECK (typeof(failures) = 'integer' AND failures >= 0),
        locked_until REAL CHECK (locked_until IS NULL OR typeof(locked_until) = 'real'),
        updated_at TEXT NOT NULL
    );
    ALTER TABLE credential ADD COLUMN recovery TEXT;
    """,
    # 6: each trial's movement phases with their reaching measures
    # (``therapy.reaching.PhaseMeasures``; NULL: not applicable), and grip-strength tests
    # (Jamar-style: the peak force [N] of each maximal squeeze, the best of them, and the
    # sensor's full scale, so a reading at full scale is known to be a lower bound)
    """
    CREATE TABLE trial_phases (
        trial_id INTEGER NOT NULL REFERENCES trials(id),
        idx INTEGER NOT NULL CHECK (idx >= 0),
        name TEXT NOT NULL,
        t_start_s REAL NOT NULL,
        t_end_s REAL NOT NULL,
        moved INTEGER NOT NULL CHECK (moved IN (0, 1)),
        t_onset_s REAL,
        t_offset_s REAL,
        reaction_time_s REAL,
        initial_direction_error_deg REAL,
        initial_distance_ratio REAL,
        initial_speed_ratio REAL,
        speed_maxima INTEGER NOT NULL DEFAULT 0 CHECK (speed_maxima >= 0),
        min_max_speed_diff_mps REAL,
        movement_time_s REAL,
        path_length_ratio REAL,
        peak_speed_mps REAL,
        sparc REAL,
        ldlj REAL,
        PRIMARY KEY (trial_id, idx)
    );
    CREATE TABLE grip_tests (
        id INTEGER PRIMARY KEY,
        patient_id TEXT NOT NULL REFERENCES patients(id),
        session_id INTEGER REFERENCES sessions(id),
        created_at TEXT NOT NULL,
        robot TEXT NOT NULL,
        tries_n TEXT NOT NULL,
        best_n REAL NOT NULL CHECK (best_n >= 0),
        full_scale_n REAL NOT NULL CHECK (full_scale_n > 0)
    );
    CREATE INDEX grip_tests_patient ON grip_tests(patient_id, created_at);
    """,
    # 7: each trial's work figures (``TrialResult``): the hand's net mechanical work on the
    # handle [J], the robot field's work on the handle [J] (positive: assistive) and the
    # mean magnitude of the hand's force [N] (NULL: not measured, as for every trial
    # recorded before this version)
    """
    ALTER TABLE trials ADD COLUMN patient_work_j REAL;
    ALTER TABLE trials ADD COLUMN robot_work_j REAL;
    ALTER TABLE trials ADD COLUMN mean_patient_force_n REAL;
    """,
    # 8: spasticity measured by the robot (``therapy.spasticity``): the fitted reflex
    # threshold [m/s] (NULL: no measurable reflex) and gain [N·s/m] with their 95 %
    # intervals, the reflex test's p-value, the passive resistance, and the stretches and
    # protocol as JSON
    """
    CREATE TABLE spasticity_tests (
        id INTEGER PRIMARY KEY,
        patient_id TEXT NOT NULL REFERENCES patients(id),
        session_id INTEGER REFERENCES sessions(id),
        created_at TEXT NOT NULL,
        robot TEXT NOT NULL,
        reflex INTEGER NOT NULL CHECK (reflex IN (0, 1)),
        threshold_m_s REAL CHECK (threshold_m_s IS NULL OR threshold_m_s >= 0),
        threshold_lo REAL,
        threshold_hi REAL,
        gain_ns_per_m REAL NOT NULL,
        gain_lo REAL NOT NULL,
        gain_hi REAL NOT NULL,
        passive_n REAL NOT NULL,
        passive_damping_ns_per_m REAL NOT NULL,
        n_stretches INTEGER NOT NULL CHECK (n_stretches >= 4),
        p_value REAL CHECK (p_value IS NULL OR (p_value >= 0 AND p_value <= 1)),
        stretches TEXT NOT NULL,
        protocol TEXT NOT NULL
    );
    CREATE INDEX spasticity_tests_patient ON spasticity_tests(patient_id, created_at);
    """,
]
SCHEMA_VERSION = len(MIGRATIONS)

#: TrialResult fields in column order (the column for ``index`` is ``idx``)
TRIAL_FIELDS = ("index", "success", "t_start_s", "duration_s", "movement_time_s",
                "path_length_ratio", "peak_speed_mps", "outcome", "points", "extra",
                "sparc", "ldlj", "velocity_peaks", "patient_work_j", "robot_work_j",
                "mean_patient_force_n")
_TRIAL_COLUMNS = ("idx",) + TRIAL_FIELDS[1:]
#: a movement phase's stored fields, in column order (``therapy.reaching``)
PHASE_FIELDS = reaching.PHASE_FIELDS
_TRIAL_REQUIRED = ("index", "success", "t_start_s", "duration_s", "outcome")
#: metric fields that may be "not applicable" (None / NaN -> NULL)
_TRIAL_OPTIONAL_FLOATS = ("movement_time_s", "path_length_ratio", "peak_speed_mps",
                          "sparc", "ldlj", "patient_work_j", "robot_work_j",
                          "mean_patient_force_n")


#: the tables whose indexes are not compared with their rows on open: ``samples`` is
#: ~95 % of a clinic's file and its index check alone costs more than all of
#: ``PRAGMA quick_check`` (README, "Refusing bad files"); its pages are still checked
UNCHECKED_INDEX_TABLES = ("samples",)
#: the first 8 bytes of an SQLite rollback journal's header (its initial database size
#: in pages follows at offset 16, big-endian)
_JOURNAL_MAGIC = bytes.fromhex("d9d505f920a163d7")
#: files found intact in this process: (st_dev, st_ino, st_size, st_mtime_ns, st_ctime_ns)
_INTACT: set[tuple[int, int, int, int, int]] = set()


class RecordsError(Exception):
    """The database file cannot be used (corrupt, foreign, newer schema)."""


class UnknownRecordError(RecordsError, LookupError):
    """An id (patient, session) that is not in the database."""


def default_db_path() -> Path:
    """The records file in the user's data directory (nothing is created here)."""
    if sys.platform == "win32":
        base = os.environ.get("LOCALAPPDATA") or os.environ.get("APPDATA")
        root = Path(base) if base else Path.home() / "AppData" / "Local"
    elif sys.platform == "darwin":
        root = Path.home() / "Library" / "Application Support"
    else:
        xdg = os.environ.get("XDG_DATA_HOME", "")
        # the XDG spec: a relative path is invalid and must be ignored
        root = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".local" / "share"
    return root / "rehab-games" / "records.sqlite3"


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="microseconds")


def _statements(script: str) -> list[str]:
    """Split a migration into complete SQL statements (no implicit COMMIT, unlike
    ``executescript``)."""
    out: list[str] = []
    buf = ""
    for line in script.splitlines(keepends=True):
        buf += line
        if sqlite3.complete_statement(buf):
            if buf.strip():
                out.append(buf.strip())
            buf = ""
    if buf.strip():
        raise ValueError(f"incomplete SQL statement in migration: {buf.strip()!r}")
    return out


def _json(value: Any, what: str) -> str:
    try:
        return json.dumps(value, allow_nan=False, sort_keys=True)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what} must be JSON-serialisable without NaN/inf: {e}") from e


def _text(value: Any, what: str, *, empty_ok: bool = True) -> str:
    if not isinstance(value, str):
        raise ValueError(f"{what} must be a string, got {value!r}")
    if not empty_ok and not value.strip():
        raise ValueError(f"{what} must not be empty, got {value!r}")
    return value


def _patient_id(value: Any) -> str:
    """An id to look up: the lenient check that ids stored before ``PATIENT_ID_PATTERN``
    (e.g. "P 001") pass, so old databases stay readable."""
    pid = _text(value, "patient id", empty_ok=False)
    if pid != pid.strip() or len(pid) > 64 or any(not c.isprintable() for c in pid):
        raise ValueError(f"patient id must be 1-64 printable characters without surrounding "
                         f"spaces, got {value!r}")
    return pid


def _new_patient_id(value: Any) -> str:
    """An id for a new patient row: ``PATIENT_ID_PATTERN`` (safe in file names)."""
    pid = _text(value, "patient id", empty_ok=False)
    if not PATIENT_ID_PATTERN.fullmatch(pid):
        raise ValueError(f"patient id may contain only letters, digits, '-' and '_' "
                         f"(1-64 characters), got {value!r}; letters are A-Z and a-z "
                         f"(no accents)")
    return pid


def _end_reason(value: Any) -> str:
    if not isinstance(value, str) or value not in END_REASONS:
        raise ValueError(f"session end reason must be one of {END_REASONS}, got {value!r}")
    return value


def _side(value: Any) -> str:
    if value not in AFFECTED_SIDES:
        raise ValueError(f"affected side must be one of {AFFECTED_SIDES}, got {value!r}")
    return str(value)


def _finite(value: Any, what: str, *, optional: bool = False) -> float | None:
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ValueError(f"{what} must be a number, got {value!r}")
    f = float(value)
    if math.isnan(f) and optional:
        return None
    if not math.isfinite(f):
        raise ValueError(f"{what} must be finite, got {value!r}")
    return f


def _integer(value: Any, what: str, *, minimum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{what} must be an integer, got {value!r}")
    if minimum is not None and value < minimum:
        raise ValueError(f"{what} must be >= {minimum}, got {value!r}")
    return int(value)


def _phase_rows(phases: Any) -> list[tuple[Any, ...]]:
    """Validate a trial's movement phases (``PhaseMeasures.to_dict()`` dicts) into
    ``trial_phases`` column tuples (without the trial id), in order."""
    if phases is None:
        return []
    if isinstance(phases, str | bytes | Mapping) or not isinstance(phases, Iterable):
        raise ValueError(f"trial phases must be a list of dicts, got {phases!r}")
    rows = []
    for i, ph in enumerate(phases):
        if not isinstance(ph, Mapping):
            raise ValueError(f"trial phase {i} must be a dict, got {ph!r}")
        unknown = sorted(set(ph) - set(PHASE_FIELDS))
        if unknown:
            raise ValueError(f"unknown field(s) {unknown} in trial phase {i}; known: "
                             f"{PHASE_FIELDS}")
        missing = [k for k in ("name", "t_start_s", "t_end_s", "moved") if k not in ph]
        if missing:
            raise ValueError(f"trial phase {i} is missing field(s) {missing}")
        if ph["moved"] not in (True, False):
            raise ValueError(f"trial phase {i} moved must be a bool, got {ph['moved']!r}")
        values: dict[str, Any] = {
            "name": _text(ph["name"], f"trial phase {i} name", empty_ok=False),
            "t_start_s": _finite(ph["t_start_s"], f"trial phase {i} t_start_s"),
            "t_end_s": _finite(ph["t_end_s"], f"trial phase {i} t_end_s"),
            "moved": int(bool(ph["moved"])),
            "speed_maxima": _integer(ph.get("speed_maxima", 0), f"trial phase {i} "
                                     "speed_maxima", minimum=0),
        }
        for k in PHASE_FIELDS:
            if k not in values:
                values[k] = _finite(ph.get(k), f"trial phase {i} {k}", optional=True)
        rows.append((i, *(values[k] for k in PHASE_FIELDS)))
    return rows


def _trial_row(trial: Mapping[str, Any] | Any) -> tuple[Any, ...]:
    """Validate one trial (a ``TrialResult`` or its ``to_dict()``, without its phases)
    into a column tuple."""
    if hasattr(trial, "to_dict") and not isinstance(trial, Mapping):
        trial = trial.to_dict()
    if not isinstance(trial, Mapping):
        raise ValueError(f"trial must be a mapping or TrialResult, got {type(trial).__name__}")
    trial = {k: v for k, v in trial.items() if k != "phases"}
    unknown = sorted(set(trial) - set(TRIAL_FIELDS))
    if unknown:
        raise ValueError(f"unknown trial field(s) {unknown}; known: {TRIAL_FIELDS}")
    missing = [k for k in _TRIAL_REQUIRED if k not in trial]
    if missing:
        raise ValueError(f"trial is missing field(s) {missing}")
    success = trial["success"]
    if success not in (True, False) or not isinstance(success, bool | int | np.bool_):
        raise ValueError(f"trial success must be a bool, got {success!r}")
    duration = _finite(trial["duration_s"], "trial duration_s")
    assert duration is not None
    if duration < 0:
        raise ValueError(f"trial duration_s must be >= 0, got {duration!r}")
    extra = trial.get("extra") or {}
    if not isinstance(extra, Mapping):
        raise ValueError(f"trial extra must be a dict, got {extra!r}")
    values: dict[str, Any] = {
        "index": _integer(trial["index"], "trial index", minimum=0),
        "success": int(bool(success)),
        "t_start_s": _finite(trial["t_start_s"], "trial t_start_s"),
        "duration_s": duration,
        "outcome": _text(trial["outcome"], "trial outcome"),
        "points": _integer(trial.get("points", 0), "trial points"),
        "extra": _json(dict(extra), "trial extra"),
        "velocity_peaks": _integer(trial.get("velocity_peaks", 0), "trial velocity_peaks",
                                   minimum=0),
    }
    for k in _TRIAL_OPTIONAL_FLOATS:
        values[k] = _finite(trial.get(k), f"trial {k}", optional=True)
    return tuple(values[k] for k in TRIAL_FIELDS)


def _sample_array(samples: Any, duration_s: float) -> np.ndarray:
    """Validate hand-path samples: shape (n, 4) rows t, x, y, z [s, m], finite, strictly
    increasing t, and >= 50 Hz (median interval <= 20 ms) for a trial of >= 1 s."""
    try:
        arr = np.asarray(samples, dtype=float)
    except (TypeError, ValueError) as e:
        raise ValueError(f"samples must be a numeric (n, 4) array of t, x, y, z: {e}") from e
    if arr.size == 0:
        arr = arr.reshape(0, 4)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"samples must have shape (n, 4) (t, x, y, z), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0][0])
        raise ValueError(f"samples must be finite; row {bad} is {arr[bad].tolist()}")
    dt = np.diff(arr[:, 0])
    if np.any(dt <= 0):
        bad = int(np.argmax(dt <= 0)) + 1
        raise ValueError(f"sample times must strictly increase; row {bad} has "
                         f"t = {arr[bad, 0]!r} after {arr[bad - 1, 0]!r}")
    if duration_s >= MIN_CHECKED_DURATION_S:
        if len(arr) < 2:
            raise ValueError(f"a trial of {duration_s} s needs hand-path samples at >= 50 Hz, "
                             f"got {len(arr)} sample(s)")
        median = float(np.median(dt))
        if median > MAX_SAMPLE_INTERVAL_S + 1e-9:
            raise ValueError(f"sample rate below 50 Hz: median sample interval {median:.6g} s "
                             f"> {MAX_SAMPLE_INTERVAL_S} s (trial of {duration_s} s)")
    return arr


class Records:
    """The records database. Use as a context manager, or call ``close()``."""

    def __init__(self, path: str | os.PathLike[str], *, readonly_ok: bool = False) -> None:
        """Open the records at ``path`` (a missing file is created, with its directory).

        Before anything is written the file is probed on a read-only connection: its
        header and schema (``_check_schema``) and its integrity (``_check_integrity``);
        a file that fails is refused with a ``RecordsError`` whose one-line message starts
        with the path and names the problem, and not a byte of it (nor a -wal/-shm file
        beside it) is changed. A file that cannot be written (its mode, its directory's,
        a read-only file system) is refused too — a read-only database cannot record —
        unless ``readonly_ok`` (the readers: report, export), which opens it read-only
        instead: ``read_only`` is then True, nothing is migrated (an older schema is
        refused) and any write raises ``sqlite3.OperationalError``."""
        self.path = Path(path)
        self.read_only = False
        st = self._check_file()
        why = self._unwritable(st)
        if why is not None:
            if not readonly_ok or st is None:
                raise RecordsError(f"{self.path} is read-only ({why}): a read-only records "
                                   f"database cannot record; make it writable or choose "
                                   f"another file")
            self.read_only = True
        if st is not None:
            self.conn = self._probe()
            try:
                self._check_schema()
                self._check_integrity(st)
            except BaseException:
                self.conn.close()
                raise
            if self.read_only:
                return
            self.conn.close()
        else:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise RecordsError(f"{self.path}: cannot create its directory "
                                   f"({e.strerror or e})") from e
        try:
            self.conn = sqlite3.connect(self.path, isolation_level=None)
        except sqlite3.Error as e:
            raise RecordsError(f"cannot open records database {self.path}: {e}") from e
        try:
            self._check_schema()
            self.conn.execute("PRAGMA foreign_keys = ON")
            mode = self.conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise RecordsError(f"{self.path}: could not enable the WAL journal (got {mode})")
            self.conn.execute("PRAGMA synchronous = FULL")
            self._migrate()
        except BaseException:
            self.conn.close()
            raise

    # -- opening -------------------------------------------------------------------------
    def _not_sqlite(self) -> RecordsError:
        return RecordsError(f"{self.path} is not an SQLite database (corrupted or foreign "
                            f"file); refusing to open it, it was left untouched")

    def _check_file(self) -> os.stat_result | None:
        """What ``stat`` can tell without opening the file (module docstring: a plain
        ``open()``/``close()`` of a live database drops this process's locks on it); its
        ``stat`` (None: there is no file yet)."""
        try:
            st = self.path.stat()
        except FileNotFoundError:
            return None
        except OSError as e:
            raise RecordsError(f"cannot open records database {self.path}: {e}") from e
        if not stat.S_ISREG(st.st_mode):
            raise RecordsError(f"records database {self.path} is not a file")
        # SQLite's unix VFS reports a 1-byte file as empty (a work-around for OS X msdos
        # file systems) and would write a new database over it; an SQLite database is
        # 0 bytes (new) or at least one 512-byte page
        if st.st_size == 1:
            raise self._not_sqlite()
        self._check_journal()
        return st

    def _check_journal(self) -> None:
        """Ours are WAL databases from their first transaction on, so the only rollback
        journal of ours is that of a database whose creation was interrupted (its
        header's initial size is 0 pages: SQLite rolls it back to an empty file). Any
        other hot journal beside the file is another program's, which SQLite would play
        back into the file (a write) on the first read: refused. (The -journal file is
        read with ``open()``: SQLite takes no locks on it.)"""
        journal = Path(f"{self.path}-journal")
        if not os.path.lexists(journal):
            return
        try:
            with open(journal, "rb") as f:
                head = f.read(20)
        except OSError as e:
            raise RecordsError(f"{self.path}: cannot read the rollback journal beside it "
                               f"({e.strerror or e}); refusing to open it") from e
        if len(head) < 20 or head[:8] != _JOURNAL_MAGIC:
            return  # not a hot journal: SQLite ignores it as well
        if int.from_bytes(head[16:20], "big") == 0:
            return  # the interrupted creation of a new database
        raise RecordsError(f"{self.path} has a rollback journal ({journal.name}) beside it, "
                           f"so another program was writing it; refusing to open it, both "
                           f"were left untouched")

    def _unwritable(self, st: os.stat_result | None) -> str | None:
        """Why the records here cannot be written (None: they can). The write bits are
        checked as well as ``os.access``, so a file made read-only (mode 0444) is
        read-only for the superuser too. SQLite writes the -wal and -shm files beside
        the database, so its directory must be writable as well."""
        if st is not None and (not st.st_mode & 0o222 or not os.access(self.path, os.W_OK)):
            return f"file mode {stat.S_IMODE(st.st_mode):04o}"
        parent = self.path.parent
        try:
            pst = parent.stat()
        except FileNotFoundError:
            return None  # created with the file (a failure to create it is reported then)
        except OSError as e:
            return f"its directory {parent} cannot be read: {e.strerror or e}"
        if not pst.st_mode & 0o222 or not os.access(parent, os.W_OK | os.X_OK):
            return (f"its directory {parent} has mode {stat.S_IMODE(pst.st_mode):04o}, and "
                    f"SQLite writes its journal there")
        return None

    def _probe(self) -> sqlite3.Connection:
        """A read-only connection to the existing file, which writes nothing, ever: with
        ``immutable=1`` (no lock, no -shm) when no -wal file is beside it (so no
        connection, in any process, has it open in WAL mode), else ``mode=ro`` through
        the -wal and -shm that are there (a read-only connection never checkpoints)."""
        uri = self.path.absolute().as_uri() + "?mode=ro"
        if not os.path.lexists(f"{self.path}-wal"):
            uri += "&immutable=1"
        try:
            return sqlite3.connect(uri, uri=True, isolation_level=None)
        except sqlite3.Error as e:
            raise RecordsError(f"cannot open records database {self.path}: {e}") from e

    def _check_schema(self) -> None:
        """Read the header through SQLite, before anything is written: a file that is not
        a database fails here (``SQLITE_NOTADB``) and is left as it was."""
        try:
            version = self.conn.execute("PRAGMA user_version").fetchone()[0]
            app_id = self.conn.execute("PRAGMA application_id").fetchone()[0]
            n_objects = self.conn.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]
        except sqlite3.DatabaseError as e:
            if getattr(e, "sqlite_errorcode", None) == sqlite3.SQLITE_NOTADB:
                raise self._not_sqlite() from e
            raise RecordsError(f"{self.path} is damaged or truncated (SQLite: {e}); refusing "
                               f"to open it, it was left untouched") from e
        if (version or n_objects) and app_id != APPLICATION_ID:
            raise RecordsError(f"{self.path} is an SQLite database of another application "
                               f"(application_id {app_id}); refusing to open it, it was left "
                               f"untouched")
        if version > SCHEMA_VERSION:
            raise RecordsError(f"{self.path} has schema version {version}, newer than this "
                               f"program's {SCHEMA_VERSION}; refusing to downgrade it, it was "
                               f"left untouched")
        if self.read_only and version < SCHEMA_VERSION:
            what = ("holds no records (an empty database)" if not (version or n_objects)
                    else f"has schema version {version}, older than this program's "
                         f"{SCHEMA_VERSION}")
            raise RecordsError(f"{self.path} {what} and is read-only, so it cannot be brought "
                               f"up to date; make it writable once, it was left untouched")

    def _check_integrity(self, st: os.stat_result) -> None:
        """Refuse a damaged file: ``PRAGMA quick_check`` (every page, b-tree, cell, free
        list, record format, NOT NULL and CHECK constraint: O(N)), then
        ``PRAGMA integrity_check(T)`` (each index against its rows) for every table but
        ``UNCHECKED_INDEX_TABLES``. Once per process for the same file unchanged
        (device, inode, size, mtime and ctime: ``_INTACT``)."""
        key = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
        if key in _INTACT:
            return
        try:
            problems = [str(r[0]) for r in self.conn.execute("PRAGMA quick_check")]
            if problems == ["ok"] and sqlite3.sqlite_version_info >= (3, 33, 0):
                tables = [str(n) for (n,) in self.conn.execute(
                    "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT IN "
                    f"({', '.join('?' * len(UNCHECKED_INDEX_TABLES))})",
                    UNCHECKED_INDEX_TABLES)]
                for t in tables:
                    quoted = t.replace("'", "''")
                    problems = [str(r[0]) for r in
                                self.conn.execute(f"PRAGMA integrity_check('{quoted}')")]
                    if problems != ["ok"]:
                        break
        except sqlite3.DatabaseError as e:
            problems = [str(e)]
        if problems != ["ok"]:
            lines = [ln.strip() for p in problems for ln in p.splitlines()
                     if ln.strip() and not ln.startswith("*** in database")]
            more = f" and {len(lines) - 1} more problem(s)" if len(lines) > 1 else ""
            raise RecordsError(f"{self.path} is damaged (SQLite integrity check: "
                               f"{lines[0] if lines else 'failed'}{more}); refusing to open "
                               f"it, it was left untouched: restore it from a backup")
        _INTACT.add(key)

    def _migrate(self) -> None:
        for target in range(self.schema_version() + 1, SCHEMA_VERSION + 1):
            apply_migration(self.conn, target)

    def schema_version(self) -> int:
        return int(self.conn.execute("PRAGMA user_version").fetchone()[0])

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        self.conn.execute("BEGIN IMMEDIATE")
        try:
            yield self.conn
        except BaseException:
            self.conn.execute("ROLLBACK")
            raise
        self.conn.execute("COMMIT")

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> Records:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # -- patients ------------------------------------------------------------------------
    def _require_patient(self, patient_id: Any) -> str:
        pid = _patient_id(patient_id)
        if self.conn.execute("SELECT 1 FROM patients WHERE id = ?", (pid,)).fetchone() is None:
            raise UnknownRecordError(f"unknown patient id {pid!r}")
        return pid

    def add_patient(self, patient_id: str, display_name: str = "",
                    affected_side: str = "unknown", notes: str = "") -> dict[str, Any]:
        """Create a patient; the id must match ``PATIENT_ID_PATTERN`` (ValueError)."""
        pid = _new_patient_id(patient_id)
        row = (pid, _text(display_name, "display name"), _side(affected_side),
               _text(notes, "notes"), _now())
        try:
            with self._tx() as c:
                c.execute("INSERT INTO patients (id, display_name, affected_side, notes, "
                          "created_at) VALUES (?, ?, ?, ?, ?)", row)
        except sqlite3.IntegrityError as e:
            raise ValueError(f"duplicate patient id {pid!r}") from e
        return self.get_patient(pid)

    def get_patient(self, patient_id: str) -> dict[str, Any]:
        pid = _patient_id(patient_id)
        cur = self.conn.execute("SELECT * FROM patients WHERE id = ?", (pid,))
        row = cur.fetchone()
        if row is None:
            raise UnknownRecordError(f"unknown patient id {pid!r}")
        return self._patient_dict(cur, row)

    @staticmethod
    def _patient_dict(cur: sqlite3.Cursor, row: tuple[Any, ...]) -> dict[str, Any]:
        d = dict(zip([c[0] for c in cur.description], row, strict=True))
        d["archived"] = bool(d["archived"])
        return d

    def list_patients(self, include_archived: bool = False) -> list[dict[str, Any]]:
        sql = "SELECT * FROM patients"
        if not include_archived:
            sql += " WHERE archived = 0"
        cur = self.conn.execute(sql + " ORDER BY id")
        return [self._patient_dict(cur, r) for r in cur.fetchall()]

    def update_patient(self, patient_id: str, *, display_name: str | None = None,
                       affected_side: str | None = None,
                       notes: str | None = None) -> dict[str, Any]:
        changes: dict[str, Any] = {}
        if display_name is not None:
            changes["display_name"] = _text(display_name, "display name")
        if affected_side is not None:
            changes["affected_side"] = _side(affected_side)
        if notes is not None:
            changes["notes"] = _text(notes, "notes")
        with self._tx() as c:
            pid = self._require_patient(patient_id)
            if changes:  # column names come from the fixed set above, never from input
                sets = ", ".join(f"{k} = ?" for k in changes)
                c.execute(f"UPDATE patients SET {sets} WHERE id = ?", (*changes.values(), pid))
        return self.get_patient(pid)

    def archive_patient(self, patient_id: str, archived: bool = True) -> None:
        with self._tx() as c:
            pid = self._require_patient(patient_id)
            c.execute("UPDATE patients SET archived = ? WHERE id = ?", (int(bool(archived)), pid))

    def ensure_patient(self, patient_id: str, display_name: str | None = None) -> dict[str, Any]:
        """The patient, created (with ``display_name``, default the id) if missing. An
        existing patient is found by the lenient check (old ids stay usable); a new one
        needs an id matching ``PATIENT_ID_PATTERN`` (ValueError)."""
        pid = _patient_id(patient_id)
        name = _text(pid if display_name is None else display_name, "display name")
        with self._tx() as c:
            if c.execute("SELECT 1 FROM patients WHERE id = ?", (pid,)).fetchone() is None:
                c.execute("INSERT INTO patients (id, display_name, created_at) "
                          "VALUES (?, ?, ?)", (_new_patient_id(pid), name, _now()))
        return self.get_patient(pid)

    # -- therapists ----------------------------------------------------------------------
    def add_therapist(self, name: str) -> int:
        with self._tx() as c:
            cur = c.execute("INSERT INTO therapists (name, created_at) VALUES (?, ?)",
                            (_text(name, "therapist name", empty_ok=False), _now()))
        return int(cur.lastrowid or 0)

    def list_therapists(self) -> list[dict[str, Any]]:
        cur = self.conn.execute("SELECT id, name, created_at FROM therapists ORDER BY id")
        return [{"id": i, "name": n, "created_at": t} for i, n, t in cur.fetchall()]

    # -- the therapist credential --------------------------------------------------------
    def get_credential(self) -> str | None:
        """The stored scrypt record of the therapist credential (``therapy.auth``), or None
        before the first start has created one. Only the hash record is ever stored."""
        row = self.conn.execute("SELECT record FROM credential WHERE id = 1").fetchone()
        return None if row is None else str(row[0])

    def set_credential(self, record: str, recovery: str | None = None) -> None:
        """Store (or replace) the credential record, and with ``recovery`` the recovery
        code's record in the same transaction (without it, a recovery record already
        stored is kept). Both must parse as scrypt records, so a plain PIN or code can
        never be written here by mistake."""
        from therapy.auth import parse_record

        parse_record(record)  # raises InvalidCredentialRecord (a ValueError)
        if recovery is not None:
            parse_record(recovery)
        with self._tx() as c:
            c.execute("INSERT INTO credential (id, record, recovery, updated_at) "
                      "VALUES (1, ?, ?, ?) ON CONFLICT (id) DO UPDATE SET "
                      "record = excluded.record, "
                      "recovery = coalesce(excluded.recovery, credential.recovery), "
                      "updated_at = excluded.updated_at", (record, recovery, _now()))

    def get_recovery(self) -> str | None:
        """The scrypt record of the one-time recovery code (``therapy.auth``), or None
        when there is none (no credential yet, or one set up before schema version 5)."""
        row = self.conn.execute("SELECT recovery FROM credential WHERE id = 1").fetchone()
        return None if row is None or row[0] is None else str(row[0])

    def set_recovery(self, recovery: str) -> None:
        """Store the recovery code's record beside the existing credential (a database
        set up before schema version 5 gets its first one); ValueError without one."""
        from therapy.auth import parse_record

        parse_record(recovery)
        with self._tx() as c:
            cur = c.execute("UPDATE credential SET recovery = ?, updated_at = ? WHERE id = 1",
                            (recovery, _now()))
            if cur.rowcount != 1:
                raise ValueError("there is no therapist credential to add a recovery code to")

    def replace_credential_after_recovery(self, record: str, recovery: str,
                                          used_recovery: str) -> None:
        """Replace the PIN record and the recovery record after the recovery code of
        ``used_recovery`` was accepted, in one transaction: refused (ValueError, nothing
        written) unless ``used_recovery`` is still the stored one, so a code sets a new
        PIN once and only once, even from two windows at the same time."""
        from therapy.auth import parse_record

        for r in (record, recovery, used_recovery):
            parse_record(r)
        with self._tx() as c:
            cur = c.execute("UPDATE credential SET record = ?, recovery = ?, updated_at = ? "
                            "WHERE id = 1 AND recovery = ?",
                            (record, recovery, _now(), used_recovery))
            if cur.rowcount != 1:
                raise ValueError("this recovery code was already used to set a PIN; "
                                 "nothing was changed")

    def load_lockout(self) -> Any:
        """The PIN lockout's ``therapy.auth.LockoutState`` (no failures before the first
        one was saved)."""
        from therapy.auth import LockoutState

        row = self.conn.execute("SELECT failures, locked_until FROM pin_lockout "
                                "WHERE id = 1").fetchone()
        if row is None:
            return LockoutState()
        try:
            return LockoutState(row[0], row[1])
        except ValueError as e:  # only a hand-edited file gets past the table's checks
            raise RecordsError(f"{self.path}: the PIN lockout row is damaged ({e})") from e

    def save_lockout(self, state: Any) -> None:
        """Store the PIN lockout's ``therapy.auth.LockoutState``, committed (durable)
        when this returns: the gate saves it before the answer is shown."""
        from therapy.auth import LockoutState

        if not isinstance(state, LockoutState):
            raise ValueError(f"the PIN lockout must be a therapy.auth.LockoutState, got "
                             f"{state!r}")
        until = None if state.locked_until_s is None else float(state.locked_until_s)
        if until is not None and not math.isfinite(until):
            raise ValueError(f"the PIN lock's end must be finite, got {until!r}")
        with self._tx() as c:
            c.execute("INSERT INTO pin_lockout (id, failures, locked_until, updated_at) "
                      "VALUES (1, ?, ?, ?) ON CONFLICT (id) DO UPDATE SET "
                      "failures = excluded.failures, locked_until = excluded.locked_until, "
                      "updated_at = excluded.updated_at",
                      (int(state.failures), until, _now()))

    # -- session plans -------------------------------------------------------------------
    def set_plan(self, patient_id: str, plan: Iterable[Mapping[str, Any]]) -> None:
        """Store the patient's session plan: an ordered list of dicts (task, duration_s,
        …; validated by ``therapy.settings.check_plan`` before it gets here)."""
        items = [dict(item) for item in plan]
        blob = _json(items, "session plan")
        with self._tx() as c:
            pid = self._require_patient(patient_id)
            c.execute("INSERT INTO plans (patient_id, plan, updated_at) VALUES (?, ?, ?) "
                      "ON CONFLICT (patient_id) DO UPDATE SET plan = excluded.plan, "
                      "updated_at = excluded.updated_at", (pid, blob, _now()))

    def get_plan(self, patient_id: str) -> list[dict[str, Any]] | None:
        """The patient's session plan, or None if none was saved."""
        pid = self._require_patient(patient_id)
        row = self.conn.execute("SELECT plan FROM plans WHERE patient_id = ?",
                                (pid,)).fetchone()
        return None if row is None else json.loads(row[0])

    # -- settings ------------------------------------------------------------------------
    def set_settings(self, patient_id: str, task: str, settings: Mapping[str, Any]) -> None:
        task = _text(task, "task", empty_ok=False)
        if not isinstance(settings, Mapping):
            raise ValueError(f"settings must be a dict, got {settings!r}")
        blob = _json(dict(settings), f"settings for task {task!r}")
        with self._tx() as c:
            pid = self._require_patient(patient_id)
            c.execute("INSERT INTO settings (patient_id, task, settings, updated_at) "
                      "VALUES (?, ?, ?, ?) ON CONFLICT (patient_id, task) DO UPDATE SET "
                      "settings = excluded.settings, updated_at = excluded.updated_at",
                      (pid, task, blob, _now()))

    def get_settings(self, patient_id: str, task: str) -> dict[str, Any] | None:
        """The patient's settings for ``task``, or None if none were saved."""
        pid = self._require_patient(patient_id)
        row = self.conn.execute("SELECT settings FROM settings WHERE patient_id = ? AND "
                                "task = ?", (pid, _text(task, "task"))).fetchone()
        return None if row is None else json.loads(row[0])

    # -- sessions ------------------------------------------------------------------------
    def start_session(self, patient_id: str, robot: str, mode: str,
                      params: Mapping[str, Any] | None = None,
                      started_at: str | None = None) -> int:
        robot = _text(robot, "robot", empty_ok=False)
        mode = _text(mode, "mode", empty_ok=False)
        blob = _json(dict(params or {}), "session params")
        with self._tx() as c:
            pid = self._require_patient(patient_id)
            cur = c.execute("INSERT INTO sessions (patient_id, started_at, robot, mode, params) "
                            "VALUES (?, ?, ?, ?, ?)",
                            (pid, started_at or _now(), robot, mode, blob))
        return int(cur.lastrowid or 0)

    def _require_own_session(self, c: sqlite3.Connection, session_id: Any,
                             pid: str) -> None:
        """`session_id` (None: no session) exists and is patient `pid`'s."""
        if session_id is None:
            return
        sid = self._require_session(session_id)
        owner = c.execute("SELECT patient_id FROM sessions WHERE id = ?",
                          (sid,)).fetchone()[0]
        if owner != pid:
            raise ValueError(f"session {sid} belongs to patient {owner!r}, not {pid!r}")

    def _require_session(self, session_id: Any, *, open_: bool = False) -> int:
        sid = _integer(session_id, "session id")
        row = self.conn.execute("SELECT ended_at FROM sessions WHERE id = ?", (sid,)).fetchone()
        if row is None:
            raise UnknownRecordError(f"unknown session id {sid!r}")
        if open_ and row[0] is not None:
            raise ValueError(f"session {sid} already ended at {row[0]}")
        return sid

    def end_session(self, session_id: int, ended_at: str | None = None,
                    reason: str = "completed") -> None:
        """End an open session at ``ended_at`` (default now) for ``reason``, one of
        ``END_REASONS``; a session that already ended is a ValueError."""
        reason = _end_reason(reason)
        with self._tx() as c:
            sid = self._require_session(session_id, open_=True)
            c.execute("UPDATE sessions SET ended_at = ?, end_reason = ? WHERE id = ?",
                      (ended_at or _now(), reason, sid))

    def close_interrupted(self, session_id: int, ended_at: str | None = None) -> None:
        """End an open session left behind by a crash, with reason 'interrupted' (the
        same as ``end_session(session_id, ended_at, reason="interrupted")``)."""
        self.end_session(session_id, ended_at, reason="interrupted")

    def open_sessions(self, patient_id: str) -> list[dict[str, Any]]:
        """The patient's sessions that never ended (``ended_at`` NULL), oldest first."""
        pid = self._require_patient(patient_id)
        cur = self.conn.execute("SELECT * FROM sessions WHERE patient_id = ? AND "
                                "ended_at IS NULL ORDER BY started_at, id", (pid,))
        return [self._session_dict(cur, r) for r in cur.fetchall()]

    def get_session(self, session_id: int) -> dict[str, Any]:
        """The session's row as a dict (params decoded; ``end_reason`` None while open
        or for a session ended before schema version 4)."""
        sid = self._require_session(session_id)
        cur = self.conn.execute("SELECT * FROM sessions WHERE id = ?", (sid,))
        return self._session_dict(cur, cur.fetchone())

    @staticmethod
    def _session_dict(cur: sqlite3.Cursor, row: tuple[Any, ...]) -> dict[str, Any]:
        d = dict(zip([c[0] for c in cur.description], row, strict=True))
        d["params"] = json.loads(d["params"])
        return d

    def sessions_for(self, patient_id: str) -> list[dict[str, Any]]:
        pid = self._require_patient(patient_id)
        cur = self.conn.execute("SELECT * FROM sessions WHERE patient_id = ? "
                                "ORDER BY started_at, id", (pid,))
        return [self._session_dict(cur, r) for r in cur.fetchall()]

    # -- trials and samples --------------------------------------------------------------
    def record_trial(self, session_id: int, trial: Mapping[str, Any] | Any,
                     samples: Any) -> int:
        """Store one trial, its movement phases (``phases``, if it has them) and its
        hand-path samples (rows t, x, y, z) in ONE transaction; returns the trial's row id.
        Everything is validated before writing."""
        if hasattr(trial, "to_dict") and not isinstance(trial, Mapping):
            trial = trial.to_dict()
        phase_rows = _phase_rows(trial.get("phases") if isinstance(trial, Mapping) else None)
        row = _trial_row(trial)
        arr = _sample_array(samples, row[TRIAL_FIELDS.index("duration_s")])
        index = row[0]
        with self._tx() as c:
            sid = self._require_session(session_id, open_=True)
            cols = ", ".join(_TRIAL_COLUMNS)
            try:
                cur = c.execute(f"INSERT INTO trials (session_id, {cols}) VALUES "
                                f"(?{', ?' * len(_TRIAL_COLUMNS)})", (sid, *row))
            except sqlite3.IntegrityError as e:
                raise ValueError(f"trial index {index} already recorded for session "
                                 f"{sid}") from e
            trial_id = int(cur.lastrowid or 0)
            c.executemany(f"INSERT INTO trial_phases (trial_id, idx, {', '.join(PHASE_FIELDS)}) "
                          f"VALUES (?, ?{', ?' * len(PHASE_FIELDS)})",
                          [(trial_id, *r) for r in phase_rows])
            self._insert_samples(trial_id, arr)
        return trial_id

    def _insert_samples(self, trial_id: int, arr: np.ndarray) -> None:
        self.conn.executemany("INSERT INTO samples (trial_id, t, x, y, z) VALUES (?, ?, ?, ?, ?)",
                              ((trial_id, *r) for r in arr.tolist()))

    def trials_for(self, session_id: int) -> list[dict[str, Any]]:
        """The session's trials in index order, as ``TrialResult.to_dict()``-style dicts
        (NULL metrics as None; the work figures ``patient_work_j``, ``robot_work_j`` and
        ``mean_patient_force_n`` are None for trials recorded before schema version 7)
        with their movement phases (``phases``: a list of ``PhaseMeasures.to_dict()``-style
        dicts; empty for trials recorded without)."""
        sid = self._require_session(session_id)
        cur = self.conn.execute(f"SELECT id, {', '.join(_TRIAL_COLUMNS)} FROM trials "
                                "WHERE session_id = ? ORDER BY idx", (sid,))
        out = []
        ids = []
        for r in cur.fetchall():
            d = dict(zip(TRIAL_FIELDS, r[1:], strict=True))
            d["success"] = bool(d["success"])
            d["extra"] = json.loads(d["extra"])
            d["phases"] = []
            ids.append(r[0])
            out.append(d)
        by_id = dict(zip(ids, out, strict=True))
        cur = self.conn.execute(
            f"SELECT p.trial_id, {', '.join('p.' + k for k in PHASE_FIELDS)} FROM trial_phases p "
            "JOIN trials t ON t.id = p.trial_id WHERE t.session_id = ? "
            "ORDER BY p.trial_id, p.idx", (sid,))
        for r in cur.fetchall():
            ph = dict(zip(PHASE_FIELDS, r[1:], strict=True))
            ph["moved"] = bool(ph["moved"])
            by_id[r[0]]["phases"].append(ph)
        return out

    def samples_for(self, session_id: int, index: int) -> np.ndarray:
        """The hand-path samples (n, 4: t, x, y, z) of trial ``index`` of the session."""
        sid = self._require_session(session_id)
        row = self.conn.execute("SELECT id FROM trials WHERE session_id = ? AND idx = ?",
                                (sid, _integer(index, "trial index"))).fetchone()
        if row is None:
            raise UnknownRecordError(f"no trial {index!r} in session {sid}")
        rows = self.conn.execute("SELECT t, x, y, z FROM samples WHERE trial_id = ? "
                                 "ORDER BY t", (row[0],)).fetchall()
        return np.array(rows, dtype=float).reshape(-1, 4)

    # -- events --------------------------------------------------------------------------
    def record_events(self, session_id: int, events: Iterable[Mapping[str, Any]]) -> int:
        """Store events (dicts with t, type, detail; other keys such as a protective stop's
        level and reason are kept) in one transaction; returns how many."""
        rows = []
        for i, ev in enumerate(events):
            if not isinstance(ev, Mapping):
                raise ValueError(f"event {i} must be a dict, got {ev!r}")
            if "t" not in ev or "type" not in ev:
                raise ValueError(f"event {i} needs 't' and 'type', got {dict(ev)!r}")
            other = {k: v for k, v in ev.items() if k not in ("t", "type", "detail")}
            rows.append((_finite(ev["t"], f"event {i} t"),
                         _text(ev["type"], f"event {i} type", empty_ok=False),
                         _text(ev.get("detail", ""), f"event {i} detail"),
                         _json(other, f"event {i} fields")))
        with self._tx() as c:
            sid = self._require_session(session_id)
            c.executemany("INSERT INTO events (session_id, t, type, detail, extra) "
                          "VALUES (?, ?, ?, ?, ?)", [(sid, *r) for r in rows])
        return len(rows)

    def events_for(self, session_id: int) -> list[dict[str, Any]]:
        sid = self._require_session(session_id)
        cur = self.conn.execute("SELECT t, type, detail, extra FROM events WHERE session_id = ? "
                                "ORDER BY t, id", (sid,))
        return [{"t": t, "type": k, "detail": d, **json.loads(x)} for t, k, d, x in cur]

    # -- calibrations --------------------------------------------------------------------
    def add_calibration(self, patient_id: str, hull_points: Any, volume_m3: float,
                        rom: Mapping[str, Any] | None = None,
                        session_id: int | None = None,
                        box: tuple[Any, Any] | None = None) -> int:
        """Store a workspace calibration: hull points (n, 3) [m], volume [m^3], per-joint
        range of motion (JSON-serialisable dict) and the fitted box (lower, upper) [m] the
        tasks lay out in (``therapy.calibration.scale_layout_workspace``)."""
        pts = np.asarray(hull_points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
            raise ValueError(f"hull points must be a finite (n, 3) array, got shape {pts.shape}")
        vol = _finite(volume_m3, "workspace volume_m3")
        assert vol is not None
        if vol < 0:
            raise ValueError(f"workspace volume_m3 must be >= 0, got {volume_m3!r}")
        rom_blob = _json(dict(rom or {}), "range of motion")
        box_blob = None
        if box is not None:
            b = np.asarray(box, dtype=float)
            if b.shape != (2, 3) or not np.all(np.isfinite(b)) or np.any(b[1] <= b[0]):
                raise ValueError(f"calibration box must be finite (lower, upper) corners with "
                                 f"lower < upper, got {np.asarray(box).tolist()!r}")
            box_blob = _json(b.tolist(), "calibration box")
        with self._tx() as c:
            pid = self._require_patient(patient_id)
            self._require_own_session(c, session_id, pid)
            cur = c.execute("INSERT INTO calibrations (patient_id, session_id, created_at, "
                            "hull_points, volume_m3, rom, box) VALUES (?, ?, ?, ?, ?, ?, ?)",
                            (pid, session_id, _now(), _json(pts.tolist(), "hull points"),
                             vol, rom_blob, box_blob))
        return int(cur.lastrowid or 0)

    def calibrations_for(self, patient_id: str) -> list[dict[str, Any]]:
        pid = self._require_patient(patient_id)
        cur = self.conn.execute("SELECT * FROM calibrations WHERE patient_id = ? "
                                "ORDER BY created_at, id", (pid,))
        names = [c[0] for c in cur.description]
        out = []
        for r in cur.fetchall():
            d = dict(zip(names, r, strict=True))
            d["hull_points"] = np.array(json.loads(d["hull_points"]), dtype=float).reshape(-1, 3)
            d["rom"] = json.loads(d["rom"])
            d["box"] = None if d["box"] is None else np.array(json.loads(d["box"]), dtype=float)
            out.append(d)
        return out


    # -- grip-strength tests -------------------------------------------------------------
    def add_grip_test(self, patient_id: str, robot: str, tries_n: Iterable[Any],
                      full_scale_n: float, session_id: int | None = None) -> int:
        """Store a grip-strength test: the peak force [N] of each maximal squeeze (1–5
        tries, each finite, 0 <= force <= full scale), its best, and the grip sensor's full
        scale [N] (a best at full scale is a lower bound, not a strength)."""
        fs = _finite(full_scale_n, "grip full_scale_n")
        assert fs is not None
        if not fs > 0:
            raise ValueError(f"grip full_scale_n must be > 0 N, got {full_scale_n!r}")
        tries = [_finite(v, f"grip try {i + 1}") for i, v in enumerate(tries_n)]
        if not 1 <= len(tries) <= 5:
            raise ValueError(f"a grip test has 1 to 5 tries, got {len(tries)}")
        for i, v in enumerate(tries):
            assert v is not None
            if not 0.0 <= v <= fs:
                raise ValueError(f"grip try {i + 1} must lie in 0..{fs:g} N (the sensor's "
                                 f"range), got {v!r}")
        best = max(float(v) for v in tries if v is not None)
        rob = _text(robot, "robot", empty_ok=False)
        with self._tx() as c:
            pid = self._require_patient(patient_id)
            self._require_own_session(c, session_id, pid)
            cur = c.execute("INSERT INTO grip_tests (patient_id, session_id, created_at, robot, "
                            "tries_n, best_n, full_scale_n) VALUES (?, ?, ?, ?, ?, ?, ?)",
                            (pid, session_id, _now(), rob, _json(tries, "grip tries"), best,
                             fs))
        return int(cur.lastrowid or 0)

    def grip_tests_for(self, patient_id: str) -> list[dict[str, Any]]:
        """The patient's grip tests, oldest first: dicts with id, session_id, created_at,
        robot, tries_n (list [N]), best_n, full_scale_n and ``at_full_scale`` (the best
        reached the sensor's full scale: the strength is at least that)."""
        pid = self._require_patient(patient_id)
        cur = self.conn.execute("SELECT * FROM grip_tests WHERE patient_id = ? "
                                "ORDER BY created_at, id", (pid,))
        names = [c[0] for c in cur.description]
        out = []
        for r in cur.fetchall():
            d = dict(zip(names, r, strict=True))
            d["tries_n"] = json.loads(d["tries_n"])
            d["at_full_scale"] = d["best_n"] >= d["full_scale_n"]
            out.append(d)
        return out

    # -- spasticity tests ----------------------------------------------------------------
    def add_spasticity_test(self, patient_id: str, robot: str, fit: Mapping[str, Any],
                            stretches: Iterable[Mapping[str, Any]],
                            protocol: Mapping[str, Any],
                            session_id: int | None = None) -> int:
        """Store a spasticity assessment (``therapy.spasticity``): its fit (the keys of
        ``ReflexFit.to_dict()``: threshold and gain with 95 % intervals, passive force
        and damping, ``reflex``), the stretches and the protocol. Validated before
        writing: finite numbers, intervals in order, no threshold without a reflex."""
        reflex = fit.get("reflex")
        if reflex not in (True, False):
            raise ValueError(f"spasticity fit 'reflex' must be true or false, got {reflex!r}")
        vals: dict[str, float | None] = {}
        for key in ("gain_ns_per_m", "passive_n", "passive_damping_ns_per_m"):
            vals[key] = _finite(fit.get(key), f"spasticity fit {key}")
        glo, ghi = (_finite(x, "spasticity fit gain_ci") for x in (fit.get("gain_ci") or
                                                                   (None, None)))
        if glo is None or ghi is None or glo > ghi:
            raise ValueError(f"spasticity fit gain_ci must be [low, high], low <= high, got "
                             f"{fit.get('gain_ci')!r}")
        th = _finite(fit.get("threshold_m_s"), "spasticity fit threshold_m_s", optional=True)
        tci = fit.get("threshold_ci")
        if th is None:
            if reflex or tci is not None:
                raise ValueError("a spasticity fit without a threshold must have reflex "
                                 "false and no threshold_ci")
            tlo = thi = None
        else:
            if not reflex or th < 0:
                raise ValueError(f"a spasticity threshold needs reflex true and >= 0 m/s, got "
                                 f"{th!r} with reflex {reflex!r}")
            tlo, thi = (_finite(x, "spasticity fit threshold_ci") for x in (tci or (None, None)))
            if tlo is None or thi is None or tlo > thi:
                raise ValueError(f"spasticity fit threshold_ci must be [low, high], got "
                                 f"{tci!r}")
        rows = [dict(r) for r in stretches]
        n = _integer(fit.get("n_stretches"), "spasticity fit n_stretches", minimum=4)
        pv = _finite(fit.get("p_value"), "spasticity fit p_value", optional=True)
        if pv is not None and not 0.0 <= pv <= 1.0:
            raise ValueError(f"spasticity fit p_value must lie in [0, 1], got {pv!r}")
        rob = _text(robot, "robot", empty_ok=False)
        with self._tx() as c:
            pid = self._require_patient(patient_id)
            self._require_own_session(c, session_id, pid)
            cur = c.execute(
                "INSERT INTO spasticity_tests (patient_id, session_id, created_at, robot, "
                "reflex, threshold_m_s, threshold_lo, threshold_hi, gain_ns_per_m, gain_lo, "
                "gain_hi, passive_n, passive_damping_ns_per_m, n_stretches, p_value, "
                "stretches, protocol) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, "
                "?)",
                (pid, session_id, _now(), rob, int(bool(reflex)), th, tlo, thi,
                 vals["gain_ns_per_m"], glo, ghi, vals["passive_n"],
                 vals["passive_damping_ns_per_m"], n, pv, _json(rows, "spasticity stretches"),
                 _json(dict(protocol), "spasticity protocol")))
        return int(cur.lastrowid or 0)

    def spasticity_tests_for(self, patient_id: str) -> list[dict[str, Any]]:
        """The patient's spasticity assessments, oldest first: dicts of the table's columns,
        ``reflex`` a bool, ``stretches`` and ``protocol`` parsed."""
        pid = self._require_patient(patient_id)
        cur = self.conn.execute("SELECT * FROM spasticity_tests WHERE patient_id = ? "
                                "ORDER BY created_at, id", (pid,))
        names = [c[0] for c in cur.description]
        out = []
        for r in cur.fetchall():
            d = dict(zip(names, r, strict=True))
            d["reflex"] = bool(d["reflex"])
            d["stretches"] = json.loads(d["stretches"])
            d["protocol"] = json.loads(d["protocol"])
            out.append(d)
        return out


def apply_migration(conn: sqlite3.Connection, version: int) -> None:
    """Apply ``MIGRATIONS[version - 1]`` in one transaction and set the version to
    ``version`` (the connection must be in autocommit mode, ``isolation_level=None``)."""
    current = int(conn.execute("PRAGMA user_version").fetchone()[0])
    if version != current + 1:
        raise RecordsError(f"migration {version} cannot follow schema version {current}")
    conn.execute("BEGIN IMMEDIATE")
    try:
        for stmt in _statements(MIGRATIONS[version - 1]):
            conn.execute(stmt)
        conn.execute("INSERT INTO schema_version (version, applied_at) VALUES (?, ?)",
                     (version, _now()))
        conn.execute(f"PRAGMA user_version = {int(version)}")
    except BaseException:
        conn.execute("ROLLBACK")
        raise
    conn.execute("COMMIT")
