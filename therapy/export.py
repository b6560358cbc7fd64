"""CSV export of the trial records (issue 5, "Export").

This module owns the export file format: which columns an export has, how a
de-identified export is made, and writing the file atomically. It reads the database only
through the public methods of :class:`therapy.records.Records` (``list_patients``,
``get_patient``, ``sessions_for``, ``trials_for``) and never writes to it.

``export_trials(db_path, out_path, deidentify=False, patient_id=None, phases=False,
spasticity=False)`` writes one CSV row per trial (header first) and returns the number of
rows written. With ``phases=True`` it writes one row per movement phase of each trial instead
(``therapy.reaching``): the trial's columns up to ``success``, then the phase's index
(``phase``, from 0) and every ``PHASE_COLUMNS`` measure as stored (the phase's name is a
task's fixed phrase, ``PHASE_NAMES``; de-identified, any other becomes ``"other"``).
With ``spasticity=True`` it writes one row per robot-measured spasticity test
(``therapy.spasticity``) instead: the patient, the test, its robot and its fit.

Identified export (``IDENTIFIED_COLUMNS``): the patient's id, display name and affected
side, the session id and its start time as stored, the session's robot and mode, how it
ended (``end_reason``: one of ``therapy.records.END_REASONS``, empty while the session is
open or for one recorded before schema version 4), the task ("game"), level and assist
mode from the session's params (empty if absent), and the trial's index, success (0/1),
times [s], metrics, work figures (``patient_work_j`` and ``robot_work_j`` [J],
``mean_patient_force_n`` [N]; empty for a trial recorded before schema version 7) and
outcome exactly as stored; NULL metrics are empty cells. A text cell that starts with
``= + - @``, a tab or a carriage return gets a leading ``'`` (`FORMULA_STARTS`), so that a
display name such as ``=HYPERLINK(…)`` stays text when a spreadsheet opens the file.
Patient notes and the trials' ``extra`` dicts are not exported.

De-identified export (``DEIDENTIFIED_COLUMNS``):

* no display name, no notes, no free text: every text cell is either a number or a value
  from one of the fixed vocabularies below; any other value becomes ``"other"``;
* the patient id is replaced by a pseudonym ``"S-" + 8 hex digits`` drawn with
  :mod:`secrets` — fresh for every export, the same for all rows of one patient within an
  export, never derived from the id (no hashing), so two exports cannot be linked;
  patients are written in pseudonym order, so the row order does not reveal the sorted
  order of the real ids either;
* the session id is replaced by a sequence 1..n in the order of the export;
* no dates: only the session's start year (``session_year``);
* ``end_reason`` comes from the fixed vocabulary ``END_REASONS`` (the records' own), so it
  is exported unchanged (empty if NULL, "other" if a value outside it ever got there);
* the outcome is the app's outcome text only if it is one of ``OUTCOMES`` (the tasks'
  fixed outcome phrases); the three phrases that carry a count or a percentage ("3 of 4
  pieces eaten", …) are reduced to a fixed phrase without the number
  (``OUTCOME_PATTERNS``); anything else, e.g. text typed by a person or an outcome of a
  newer task, is ``"other"``. Success (0/1) is always exported.

The file is written to a temporary file in the destination's directory, flushed to disk
and moved into place with ``os.replace``, so a failure never leaves a partial file and
never clobbers an existing file. The file is created readable by its owner only (mode
0600, as ``tempfile.mkstemp`` makes it): it holds patient data.

Bad arguments raise ``ValueError`` naming the problem and what is valid: a missing
database (none is created), an output name not ending in ``.csv``, a missing output
directory, an unknown patient id, an unusable database file (not a database, another
program's, damaged, truncated, newer). A read-only database is exported: it is opened
read-only (``Records(readonly_ok=True)``), as nothing here writes to it.
"""

from __future__ import annotations

import csv
import os
import re
import secrets
import sqlite3
import tempfile
from datetime import datetime
from pathlib import Path
from typing import Any

from therapy.records import (
    END_REASONS,
    PHASE_FIELDS,
    Records,
    RecordsError,
    UnknownRecordError,
)

SUFFIX = ".csv"

IDENTIFIED_COLUMNS: tuple[str, ...] = (
    "patient_id", "display_name", "affected_side", "session", "session_started_at",
    "robot", "mode", "end_reason", "game", "level", "assist", "trial", "success", "t_start_s",
    "duration_s", "movement_time_s", "path_length_ratio", "peak_speed_mps", "sparc", "ldlj",
    "velocity_peaks", "patient_work_j", "robot_work_j", "mean_patient_force_n", "outcome",
    "points",
)
DEIDENTIFIED_COLUMNS: tuple[str, ...] = (
    "pseudonym", "affected_side", "session", "session_year", "robot", "mode", "end_reason",
    "game", "level", "assist", "trial", "success", "t_start_s", "duration_s", "movement_time_s",
    "path_length_ratio", "peak_speed_mps", "sparc", "ldlj", "velocity_peaks",
    "patient_work_j", "robot_work_j", "mean_patient_force_n", "outcome", "points",
)
#: the phase columns of a phase export (``phases=True``), after the trial's "success"
PHASE_COLUMNS: tuple[str, ...] = ("phase", "phase_name") + tuple(
    k for k in PHASE_FIELDS if k != "name")
#: the tasks' fixed phase names (game/tasks/*.py ``phase_names``, armwash's and stove's)
PHASE_NAMES = (
    "reach for the item", "carry to the basket", "after the release", "after the drop",
    "wipe the patch",
    "reach for the spoon", "scoop the food", "carry to the mouth",
    "return to the wrist", "wipe to the wrist", "wipe to the elbow", "wipe to the shoulder",
    "reach for the egg", "carry over the pan", "strike the rim",
)
#: the spasticity tests' columns (``spasticity=True``), after the patient's and the
#: robot's: the fit as ``Records.spasticity_tests_for`` holds it
SPASTICITY_FIELDS: tuple[str, ...] = (
    "reflex", "threshold_m_s", "threshold_lo", "threshold_hi", "gain_ns_per_m", "gain_lo",
    "gain_hi", "passive_n", "passive_damping_ns_per_m", "n_stretches", "p_value")
SPASTICITY_IDENTIFIED: tuple[str, ...] = (
    "patient_id", "display_name", "affected_side", "session", "test", "created_at",
    "robot") + SPASTICITY_FIELDS
SPASTICITY_DEIDENTIFIED: tuple[str, ...] = (
    "pseudonym", "affected_side", "test", "test_year", "robot") + SPASTICITY_FIELDS
#: trial fields copied as they are (numbers), in column order, after "trial" and "success"
_TRIAL_NUMBERS = ("t_start_s", "duration_s", "movement_time_s", "path_length_ratio",
                  "peak_speed_mps", "sparc", "ldlj", "velocity_peaks", "patient_work_j",
                  "robot_work_j", "mean_patient_force_n")

#: the fixed vocabularies of the de-identified export (tests check them against the app's
#: own lists: device.robots.KNOWN_ROBOTS, game.tasks.TASKS, therapy.strategies.ASSIST_MODES;
#: END_REASONS is therapy.records' own)
ROBOTS = ("rehab3d", "exo5", "wrex5")
MODES = ("game", "passive", "calibration", "assessment")
GAMES = ("shelves", "stove", "eating", "armwash", "eggs")
ASSISTS = ("off", "assist", "resist", "channel", "error_aug", "aan")
AFFECTED_SIDES = ("left", "right", "both", "unknown")
LEVELS = (1, 2, 3, 4, 5)
#: the tasks' fixed outcome phrases (game/tasks/*.py)
OUTCOMES = (
    "trial time limit", "session time up", "ended by the therapist",
    "item in the basket", "item missed the basket", "item dropped",  # shelves
    "patch clean",  # stove
    "the sponge did not reach the wrist in time",  # armwash
    "all food spilled", "spoon dropped",  # eating
    "egg cracked into the pan", "egg crushed", "egg dropped", "egg dropped and broke",  # eggs
)
#: outcome phrases that carry a number → the fixed phrase exported instead
OUTCOME_PATTERNS: tuple[tuple[re.Pattern[str], str], ...] = (
    (re.compile(r"\d+ of \d+ pieces eaten"), "pieces eaten"),
    (re.compile(r"arm washed to the shoulder \(\d+% of the skin\)"),
     "arm washed to the shoulder"),
    (re.compile(r"reached the shoulder with only \d+% washed"),
     "reached the shoulder partly washed"),
)
OTHER = "other"
PSEUDONYM_PREFIX = "S-"
PSEUDONYM_HEX_BYTES = 4


#: A text cell starting with one of these would run as a formula when the file is opened
#: in a spreadsheet (CSV / formula injection, OWASP): it is written with a leading "'".
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def _cell(value: Any) -> Any:
    """A CSV cell: None → empty, bool → 0/1, text that a spreadsheet would take for a
    formula → the same text after a "'" (the usual guard; the stored value is unchanged),
    anything else as it is."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, str) and value.startswith(FORMULA_STARTS):
        return "'" + value
    return value


def _code(value: Any, vocabulary: tuple[Any, ...]) -> Any:
    """``value`` if it is in the fixed vocabulary, "" if absent, else "other"."""
    if value is None or value == "":
        return ""
    if isinstance(value, bool) or value not in vocabulary:
        return OTHER
    return vocabulary[vocabulary.index(value)]  # the vocabulary's own spelling (1, not 1.0)


def deidentified_outcome(outcome: Any) -> str:
    """The outcome as exported without free text (see the module docstring)."""
    if not isinstance(outcome, str) or not outcome:
        return ""
    if outcome in OUTCOMES:
        return outcome
    for pattern, phrase in OUTCOME_PATTERNS:
        if pattern.fullmatch(outcome):
            return phrase
    return OTHER


def _year(started_at: Any) -> int | str:
    """The year of an ISO-8601 time, "" if it does not parse (never the raw text)."""
    try:
        return datetime.fromisoformat(str(started_at)).year
    except ValueError:
        return ""


def _pseudonyms(patient_ids: list[str]) -> dict[str, str]:
    """A fresh random pseudonym per patient (unique within this export)."""
    out: dict[str, str] = {}
    used: set[str] = set()
    for pid in patient_ids:
        while True:
            name = PSEUDONYM_PREFIX + secrets.token_hex(PSEUDONYM_HEX_BYTES)
            if name not in used:
                break
        used.add(name)
        out[pid] = name
    return out


def _check_paths(db: Path, out: Path) -> None:
    if out.suffix.lower() != SUFFIX:
        raise ValueError(f"export file must end in {SUFFIX}, got {str(out)!r}")
    if not out.parent.is_dir():
        raise ValueError(f"export directory {str(out.parent)!r} does not exist "
                         f"(for {str(out)!r})")
    if out.is_dir():
        raise ValueError(f"export file {str(out)!r} is a directory; give a file name "
                         f"ending in {SUFFIX}")
    if not db.exists():  # Records would create an empty database
        raise ValueError(f"no records database at {str(db)!r} (none was created)")
    if not db.is_file():
        raise ValueError(f"records database {str(db)!r} is not a file")
    if out.exists() and os.path.samefile(out, db):
        raise ValueError(f"export file {str(out)!r} is the records database itself")


def _collect(records: Records, patient_id: str | None, deidentify: bool,
             phases: bool = False, spasticity: bool = False
             ) -> tuple[tuple[str, ...], list[list[Any]]]:
    """The header and the rows of the export."""
    if patient_id is None:
        patients = records.list_patients(include_archived=True)
    else:
        try:
            patients = [records.get_patient(patient_id)]
        except UnknownRecordError:
            known = [p["id"] for p in records.list_patients(include_archived=True)]
            shown = ", ".join(repr(k) for k in known[:20]) + (", …" if len(known) > 20 else "")
            raise ValueError(f"unknown patient id {patient_id!r}; known patient ids: "
                             f"{shown or 'none (the database has no patients)'}") from None
    names = _pseudonyms([p["id"] for p in patients]) if deidentify else {}
    if deidentify:  # row order must not follow the real ids' sorted order
        patients = sorted(patients, key=lambda p: names[p["id"]])
    if spasticity:
        return _collect_spasticity(records, patients, names, deidentify)
    rows: list[list[Any]] = []
    seq = 0
    for patient in patients:
        for session in records.sessions_for(patient["id"]):
            seq += 1
            params = session["params"] if isinstance(session["params"], dict) else {}
            trials = records.trials_for(session["id"])
            if deidentify:
                head = [names[patient["id"]], _code(patient["affected_side"], AFFECTED_SIDES),
                        seq, _year(session["started_at"]),
                        _code(session["robot"], ROBOTS), _code(session["mode"], MODES),
                        _code(session.get("end_reason"), END_REASONS),
                        _code(params.get("game"), GAMES), _code(params.get("level"), LEVELS),
                        _code(params.get("assist"), ASSISTS)]
            else:
                head = [patient["id"], patient["display_name"], patient["affected_side"],
                        session["id"], session["started_at"], session["robot"],
                        session["mode"], session.get("end_reason"), params.get("game"),
                        params.get("level"), params.get("assist")]
            for t in trials:
                if phases:
                    for i, ph in enumerate(t.get("phases") or []):
                        name = _code(ph["name"], PHASE_NAMES) if deidentify else ph["name"]
                        row = [*head, t["index"], t["success"], i, name,
                               *(ph[k] for k in PHASE_COLUMNS[2:])]
                        rows.append([_cell(v) for v in row])
                    continue
                outcome = deidentified_outcome(t["outcome"]) if deidentify else t["outcome"]
                row = [*head, t["index"], t["success"], *(t[k] for k in _TRIAL_NUMBERS),
                       outcome, t["points"]]
                rows.append([_cell(v) for v in row])
    columns = DEIDENTIFIED_COLUMNS if deidentify else IDENTIFIED_COLUMNS
    if phases:
        columns = columns[:columns.index("success") + 1] + PHASE_COLUMNS
    return columns, rows


def _collect_spasticity(records: Records, patients: list[dict[str, Any]],
                        names: dict[str, str], deidentify: bool
                        ) -> tuple[tuple[str, ...], list[list[Any]]]:
    """One row per spasticity test of the patients (in their order), oldest first."""
    rows: list[list[Any]] = []
    seq = 0
    for patient in patients:
        for t in records.spasticity_tests_for(patient["id"]):
            seq += 1
            fit = [int(t["reflex"]), *(t[k] for k in SPASTICITY_FIELDS[1:])]
            if deidentify:
                row = [names[patient["id"]], _code(patient["affected_side"], AFFECTED_SIDES),
                       seq, _year(t["created_at"]), _code(t["robot"], ROBOTS), *fit]
            else:
                row = [patient["id"], patient["display_name"], patient["affected_side"],
                       t["session_id"], t["id"], t["created_at"], t["robot"], *fit]
            rows.append([_cell(v) for v in row])
    return (SPASTICITY_DEIDENTIFIED if deidentify else SPASTICITY_IDENTIFIED), rows


def _write_atomically(out: Path, header: tuple[str, ...], rows: list[list[Any]]) -> None:
    """Write the CSV to a temporary file next to ``out``, fsync it, then ``os.replace``."""
    fd, tmp_name = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp")
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "w", newline="", encoding="utf-8") as f:
            writer = csv.writer(f)
            writer.writerow(header)
            writer.writerows(rows)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if hasattr(os, "O_DIRECTORY"):  # make the rename itself durable (POSIX)
        try:
            dir_fd = os.open(out.parent, os.O_RDONLY | os.O_DIRECTORY)
        except OSError:
            return
        try:
            os.fsync(dir_fd)
        except OSError:
            pass
        finally:
            os.close(dir_fd)


def export_trials(db_path: str | os.PathLike[str], out_path: str | os.PathLike[str],
                  deidentify: bool = False, patient_id: str | None = None,
                  phases: bool = False, spasticity: bool = False) -> int:
    """Export the trials of every patient (archived ones included), or of ``patient_id``
    only, from the records database ``db_path`` to the CSV file ``out_path``; returns the
    number of rows written (trials, or with ``phases=True`` their movement phases, or with
    ``spasticity=True`` the spasticity tests: ``SPASTICITY_IDENTIFIED`` /
    ``SPASTICITY_DEIDENTIFIED`` columns, the test's date reduced to its year and its id to
    a sequence when de-identified).
    ``deidentify=True`` writes the de-identified export (module docstring). Nothing is
    written when a ``ValueError`` is raised."""
    db, out = Path(db_path), Path(out_path)
    _check_paths(db, out)
    try:  # read-only is enough: the export never writes to the database
        with Records(db, readonly_ok=True) as records:
            if phases and spasticity:
                raise ValueError("--phases and --spasticity are different exports; give one")
            header, rows = _collect(records, patient_id, bool(deidentify), bool(phases),
                                    bool(spasticity))
    except RecordsError as e:  # corrupt, foreign, newer database (its message names it)
        raise ValueError(f"cannot read records database: {e}") from e
    except sqlite3.DatabaseError as e:  # damage met while reading (past the open's check)
        raise ValueError(f"cannot read records database: {db} is damaged (SQLite: {e}); "
                         f"it was left untouched") from e
    _write_atomically(out, header, rows)
    return len(rows)
