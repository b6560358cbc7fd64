"""Tests for the trials' work figures (schema version 7): ``patient_work_j``,
``robot_work_j`` and ``mean_patient_force_n`` go from a ``TrialResult`` through
``Records.record_trial`` and ``Records.trials_for`` to the CSV export; missing figures are
NULL and empty cells; a database of the previous schema migrates keeping its trials;
non-finite figures are refused."""

from __future__ import annotations

import csv
import math
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from game.tasks.base import TrialResult
from therapy.export import DEIDENTIFIED_COLUMNS, IDENTIFIED_COLUMNS, export_trials
from therapy.records import (
    MIGRATIONS,
    SCHEMA_VERSION,
    TRIAL_FIELDS,
    Records,
    apply_migration,
)

WORK = ("patient_work_j", "robot_work_j", "mean_patient_force_n")
#: the schema version that added the work columns (migration 7)
WORK_VERSION = 7


def _samples(duration_s: float = 0.5) -> np.ndarray:
    t = np.arange(0.0, duration_s, 1.0 / 60.0)
    return np.column_stack([t, 0.01 * t, 0.5 + 0.02 * t, -0.03 * t])


def _trial(index: int, **kw) -> TrialResult:
    return TrialResult(index=index, success=True, t_start_s=1.0 + index, duration_s=0.5,
                       movement_time_s=0.4, path_length_ratio=1.2, peak_speed_mps=0.3,
                       outcome="item in the basket", points=10, sparc=-1.5, ldlj=-5.75,
                       velocity_peaks=2, **kw)


def _read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


def _db(tmp_path: Path) -> tuple[Path, int]:
    path = tmp_path / "records.sqlite3"
    with Records(path) as r:
        r.add_patient("P001", "Ada", "left")
        sid = r.start_session("P001", "rehab3d", "game",
                              {"game": "shelves", "level": 2, "assist": "assist"})
    return path, sid


def test_the_work_columns_follow_velocity_peaks_everywhere() -> None:
    assert SCHEMA_VERSION == len(MIGRATIONS) >= WORK_VERSION
    assert TRIAL_FIELDS[TRIAL_FIELDS.index("velocity_peaks") + 1:][:3] == WORK
    for columns in (IDENTIFIED_COLUMNS, DEIDENTIFIED_COLUMNS):
        i = columns.index("velocity_peaks")
        assert columns[i + 1:i + 4] == WORK
        assert columns[i + 4:] == ("outcome", "points")


def test_work_figures_round_trip_to_the_read_api_and_both_exports(tmp_path: Path) -> None:
    path, sid = _db(tmp_path)
    given = _trial(0, patient_work_j=1.2345678912, robot_work_j=-0.000123456789,
                   mean_patient_force_n=7.65432109)
    stored = given.to_dict()  # what the app records: rounded to 6 decimals
    assert [stored[k] for k in WORK] == [1.234568, -0.000123, 7.654321]
    with Records(path) as r:
        r.record_trial(sid, given, _samples())
        # a dict with the exact (unrounded) figures is stored exactly too
        r.record_trial(sid, {**stored, "index": 1, "patient_work_j": 1.2345678912,
                             "robot_work_j": np.float64(0.25), "mean_patient_force_n": 3},
                       _samples())
        got = r.trials_for(sid)
        row = r.conn.execute("SELECT typeof(patient_work_j), typeof(robot_work_j), "
                             "typeof(mean_patient_force_n) FROM trials WHERE idx = 1")
        assert row.fetchone() == ("real", "real", "real")
    assert [got[0][k] for k in WORK] == [1.234568, -0.000123, 7.654321]
    assert [got[1][k] for k in WORK] == [1.2345678912, 0.25, 3.0]
    assert all(type(t[k]) is float for t in got for k in WORK)
    out = tmp_path / "all.csv"
    assert export_trials(path, out) == 2
    header, rows = _read_csv(out)
    assert header == list(IDENTIFIED_COLUMNS)
    for row, t in zip(rows, got, strict=True):
        assert [float(row[k]) for k in WORK] == [t[k] for k in WORK]  # bit-exact
        assert row["velocity_peaks"] == "2" and row["outcome"] == "item in the basket"
    deid = tmp_path / "deid.csv"
    assert export_trials(path, deid, deidentify=True) == 2
    header, rows = _read_csv(deid)
    assert header == list(DEIDENTIFIED_COLUMNS)
    for row, t in zip(rows, got, strict=True):
        assert [float(row[k]) for k in WORK] == [t[k] for k in WORK]


def test_missing_work_figures_are_null_and_empty_cells(tmp_path: Path) -> None:
    path, sid = _db(tmp_path)
    with Records(path) as r:
        r.record_trial(sid, _trial(0), _samples())  # NaN by default → None in to_dict
        r.record_trial(sid, {**_trial(1).to_dict(), "robot_work_j": math.nan,
                             "patient_work_j": None}, _samples())
        d = _trial(2).to_dict()
        for k in WORK:  # an older caller's dict without the keys at all
            del d[k]
        r.record_trial(sid, d, _samples())
        nulls = r.conn.execute("SELECT count(*) FROM trials WHERE patient_work_j IS NULL "
                               "AND robot_work_j IS NULL AND mean_patient_force_n IS NULL")
        assert nulls.fetchone()[0] == 3
        assert [[t[k] for k in WORK] for t in r.trials_for(sid)] == [[None] * 3] * 3
    for deidentify in (False, True):
        out = tmp_path / f"out{int(deidentify)}.csv"
        assert export_trials(path, out, deidentify=deidentify) == 3
        rows = _read_csv(out)[1]
        assert [[row[k] for k in WORK] for row in rows] == [[""] * 3] * 3
        assert [row["sparc"] for row in rows] == ["-1.5"] * 3  # the other metrics stay


def test_a_previous_schema_database_migrates_keeping_its_trials(tmp_path: Path) -> None:
    previous = WORK_VERSION - 1  # the schema before the work columns
    path = tmp_path / f"v{previous}.sqlite3"
    conn = sqlite3.connect(path, isolation_level=None)
    for version in range(1, previous + 1):
        apply_migration(conn, version)
    columns = [c[1] for c in conn.execute("PRAGMA table_info(trials)")]
    assert not set(WORK) & set(columns)
    conn.execute("INSERT INTO patients (id, created_at) VALUES ('OLD', '2020-01-01')")
    sid = conn.execute("INSERT INTO sessions (patient_id, started_at, ended_at, robot, mode, "
                       "params, end_reason) VALUES ('OLD', '2020-01-02', '2020-01-02T01:00', "
                       "'rehab3d', 'game', '{\"game\": \"eggs\"}', 'completed')").lastrowid
    tid = conn.execute("INSERT INTO trials (session_id, idx, success, t_start_s, duration_s, "
                       "movement_time_s, path_length_ratio, peak_speed_mps, outcome, points, "
                       "extra, sparc, ldlj, velocity_peaks) VALUES "
                       "(?, 0, 1, 0.5, 0.25, 0.2, 1.1, 0.3, 'egg crushed', 5, '{}', -1.5, "
                       "-5.75, 3)", (sid,)).lastrowid
    conn.executemany("INSERT INTO samples VALUES (?, ?, ?, ?, ?)",
                     [(tid, 0.5 + k / 60, 0.1 * k, 0.0, 0.0) for k in range(5)])
    conn.close()
    with Records(path) as r:
        assert r.schema_version() == SCHEMA_VERSION
        applied = [v for (v,) in r.conn.execute("SELECT version FROM schema_version "
                                                "ORDER BY version")]
        assert applied == list(range(1, SCHEMA_VERSION + 1))
        assert r.conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        (old,) = r.trials_for(sid)
        assert {k: old[k] for k in ("index", "success", "t_start_s", "duration_s",
                                    "movement_time_s", "path_length_ratio",
                                    "peak_speed_mps", "outcome", "points", "extra", "sparc",
                                    "ldlj", "velocity_peaks", "phases")} == {
            "index": 0, "success": True, "t_start_s": 0.5, "duration_s": 0.25,
            "movement_time_s": 0.2, "path_length_ratio": 1.1, "peak_speed_mps": 0.3,
            "outcome": "egg crushed", "points": 5, "extra": {}, "sparc": -1.5,
            "ldlj": -5.75, "velocity_peaks": 3, "phases": []}
        assert [old[k] for k in WORK] == [None] * 3
        assert len(r.samples_for(sid, 0)) == 5
        # the migrated database takes new trials with their figures
        sid2 = r.start_session("OLD", "rehab3d", "game")
        r.record_trial(sid2, _trial(0, patient_work_j=0.5, robot_work_j=-0.25,
                                    mean_patient_force_n=4.0), _samples())
        assert [r.trials_for(sid2)[0][k] for k in WORK] == [0.5, -0.25, 4.0]
    out = tmp_path / "old.csv"
    assert export_trials(path, out) == 2
    rows = _read_csv(out)[1]
    assert [[row[k] for k in WORK] for row in rows] == [["", "", ""], ["0.5", "-0.25", "4.0"]]
    assert rows[0]["outcome"] == "egg crushed" and rows[0]["velocity_peaks"] == "3"


@pytest.mark.parametrize("field", WORK)
@pytest.mark.parametrize("bad", [math.inf, -math.inf, "1.5", True])
def test_non_finite_or_non_numeric_figures_are_refused(tmp_path: Path, field: str,
                                                       bad: object) -> None:
    path, sid = _db(tmp_path)
    with Records(path) as r:
        trial = {**_trial(0).to_dict(), field: bad}
        what = "finite" if isinstance(bad, float) else "a number"
        with pytest.raises(ValueError, match=f"trial {field} must be {what}"):
            r.record_trial(sid, trial, _samples())
        if isinstance(bad, float):  # a TrialResult carrying inf is refused the same way
            with pytest.raises(ValueError, match=f"trial {field} must be finite"):
                r.record_trial(sid, _trial(0, **{field: bad}), _samples())
        assert r.trials_for(sid) == []  # nothing written
        assert r.conn.execute("SELECT count(*) FROM samples").fetchone()[0] == 0
