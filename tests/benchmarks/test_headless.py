"""The headless benchmarks (`benchmarks/headless.py`, `benchmarks/compare_headless.py`)
can fail and can be trusted: a short batch in two spawned workers plays what one process
plays and reports its throughput; the verdict on a session's row; the comparison's
ratios, geometric means and mismatches, on synthetic rows. No timing targets: what a
machine measures is the benchmark's report, not a test's."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.benchmarks.loader import load

pytestmark = pytest.mark.timeout(120)
ROOT = Path(__file__).resolve().parents[2]
HEADLESS_PY = ROOT / "benchmarks" / "headless.py"


headless = load("headless")
compare_headless = load("compare_headless")


def run_batch(tmp_path: Path, jobs: int) -> tuple[subprocess.CompletedProcess, dict]:
    out = tmp_path / f"jobs{jobs}.json"
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"}
    proc = subprocess.run([sys.executable, str(HEADLESS_PY), "--robot", "rehab3d",
                           "--duration", "3", "--jobs", str(jobs), "--json", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=50)
    assert out.exists(), f"no report (exit {proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    return proc, json.loads(out.read_text())


def test_two_workers_play_what_one_process_plays(tmp_path):
    par, rp = run_batch(tmp_path, 2)
    assert par.returncode == 0, par.stdout + par.stderr
    assert rp["jobs"] == 2 and rp["start_method"] in ("spawn", "forkserver")
    assert rp["throughput_sim_s_per_wall_s"] > 0 and rp["batch_wall_s"] > 0
    assert rp["sim_time_s"] == pytest.approx(sum(r["sim_time_s"] for r in rp["rows"]))
    assert rp["throughput_sim_s_per_wall_s"] == pytest.approx(
        rp["sim_time_s"] / rp["batch_wall_s"], rel=1e-2)
    assert not rp["errors"] and not rp["failures"]
    assert "throughput" in par.stdout and "in 2 processes" in par.stdout

    one, r1 = run_batch(tmp_path, 1)
    assert one.returncode == 0, one.stdout + one.stderr
    assert r1["jobs"] == 1 and r1["start_method"] == "in-process"
    assert r1["throughput_sim_s_per_wall_s"] > 0

    def plays(report: dict) -> list[tuple]:
        return [(r["robot"], r["game"], r["successes"], r["trials"], r["sim_time_s"],
                 r["device_status"]) for r in report["rows"]]

    assert len(rp["rows"]) == len(r1["rows"]) == 5  # one per task, in the tasks' order
    assert plays(rp) == plays(r1)


def good_row(**over: Any) -> dict[str, Any]:
    row = {"game": "shelves", "robot": "rehab3d", "sim_time_s": 3.0, "wall_time_s": 1.0,
           "speedup": 3.0, "device_status": "ok", "successes": 1, "trials": 2}
    row.update(over)
    return row


def test_problems_flag_a_stopped_device_and_no_trial():
    assert headless.problems(good_row()) == []
    stopped = headless.problems(good_row(device_status="fault"))
    assert len(stopped) == 1 and "ended fault" in stopped[0] and "shelves on rehab3d" in stopped[0]
    none = headless.problems(good_row(trials=0, successes=0))
    assert len(none) == 1 and "no trial" in none[0]
    both = headless.problems(good_row(device_status="estop", trials=0, sim_time_s=0.0))
    assert len(both) == 3


def test_jobs_and_robots_arguments():
    assert headless.parse_jobs("all") == headless.parse_jobs("0") == 0
    assert headless.parse_jobs("3") == 3
    for bad in ("-1", "x"):
        with pytest.raises(headless.argparse.ArgumentTypeError):
            headless.parse_jobs(bad)
    assert headless.workers_used(0, 15, 2) == 2  # one per CPU
    assert headless.workers_used(0, 15, None) == 1
    assert headless.workers_used(8, 5, 2) == 5  # never more workers than sessions
    assert headless.workers_used(1, 5, 2) == 1
    assert headless.parse_robots("rehab3d, exo5,wrex5") == ["rehab3d", "exo5", "wrex5"]
    for bad in ("nope", "rehab3d,rehab3d", ","):
        with pytest.raises(headless.argparse.ArgumentTypeError):
            headless.parse_robots(bad)


def rows(robot: str, speedups: dict[str, float], plays: dict[str, tuple[int, int]] | None = None
         ) -> list[dict[str, Any]]:
    plays = plays or {}
    return [good_row(robot=robot, game=g, sim_time_s=10.0, wall_time_s=10.0 / s,
                     speedup=round(s, 2), tick_us=1000.0 / s, tick_per_aba=200.0 / s,
                     successes=plays.get(g, (1, 2))[0], trials=plays.get(g, (1, 2))[1])
            for g, s in speedups.items()]


def test_comparison_ratios_geometric_means_and_medians():
    base = [rows("rehab3d", {"shelves": 2.0, "stove": 4.0}) + rows("exo5", {"eggs": 1.0}),
            rows("rehab3d", {"shelves": 2.0, "stove": 4.0}) + rows("exo5", {"eggs": 1.0}),
            rows("rehab3d", {"shelves": 3.0, "stove": 4.0}) + rows("exo5", {"eggs": 1.0})]
    cur = [rows("rehab3d", {"shelves": 4.0, "stove": 2.0}) + rows("exo5", {"eggs": 3.0}),
           rows("rehab3d", {"shelves": 8.0, "stove": 2.0}) + rows("exo5", {"eggs": 3.0}),
           rows("rehab3d", {"shelves": 8.0, "stove": 2.0}) + rows("exo5", {"eggs": 3.0})]
    c = compare_headless.compare(base, cur)
    assert c["mismatches"] == []
    by = {(e["robot"], e["game"]): e for e in c["sessions"]}
    assert list(by) == [("rehab3d", "shelves"), ("rehab3d", "stove"), ("exo5", "eggs")]
    shelves = by["rehab3d", "shelves"]
    assert shelves["baseline"]["speedup"] == pytest.approx(2.0)  # median of 2, 2, 3
    assert shelves["current"]["speedup"] == pytest.approx(8.0)  # median of 4, 8, 8
    assert shelves["ratio"] == pytest.approx(4.0)
    assert shelves["baseline"]["tick_us"] == pytest.approx(500.0)
    assert shelves["current"]["tick_per_aba"] == pytest.approx(25.0)
    assert shelves["same_play"] and shelves["baseline"]["rounds"] == 3
    assert by["rehab3d", "stove"]["ratio"] == pytest.approx(0.5)
    assert c["robots"]["rehab3d"]["geomean_ratio"] == pytest.approx(math.sqrt(4.0 * 0.5))
    assert c["robots"]["exo5"]["geomean_ratio"] == pytest.approx(3.0)
    assert c["robots"]["rehab3d"]["sessions"] == 2 and c["robots"]["exo5"]["same_play"]
    assert compare_headless.geometric_mean([2.0, 8.0]) == pytest.approx(4.0)
    assert compare_headless.geometric_mean([]) is None
    lines = compare_headless.format_table(c)
    assert any("4.000x faster" in line for line in lines)
    assert any(line.startswith("exo5:") for line in lines)


def test_comparison_flags_different_plays():
    base = [rows("rehab3d", {"shelves": 2.0, "stove": 2.0}),
            rows("rehab3d", {"shelves": 2.0, "stove": 2.0})]
    cur = [rows("rehab3d", {"shelves": 2.0, "stove": 2.0}),
           rows("rehab3d", {"shelves": 2.0, "stove": 2.0}, plays={"stove": (2, 2)})]
    c = compare_headless.compare(base, cur)
    assert len(c["mismatches"]) == 1
    assert "stove on rehab3d, round 2" in c["mismatches"][0]
    assert "1/2" in c["mismatches"][0] and "2/2" in c["mismatches"][0]
    by = {e["game"]: e for e in c["sessions"]}
    assert by["shelves"]["same_play"] and not by["stove"]["same_play"]
    assert not c["robots"]["rehab3d"]["same_play"]
    assert any("DIFFERENT" in line for line in compare_headless.format_table(c))

    # a session one side did not play at all is a mismatch too
    missing = compare_headless.compare([rows("rehab3d", {"shelves": 2.0, "stove": 2.0})],
                                       [rows("rehab3d", {"shelves": 2.0})])
    assert any("stove" in m and "nothing" in m
                                for m in missing["mismatches"])
    assert {e["game"]: e["ratio"] for e in missing["sessions"]}["stove"] is None


def test_a_failed_run_is_a_failure():
    ok = {"robot": "rehab3d", "returncode": 0, "report_error": None, "rows": [good_row()],
          "stderr_tail": ""}
    assert compare_headless.run_failures(ok, "current", 0) == []
    assert compare_headless.run_failures({**ok, "returncode": 1}, "baseline", 1)[0].startswith(
        "baseline run of rehab3d, round 2: exit code 1")
    assert compare_headless.run_failures({**ok, "rows": []}, "current", 0)
    assert compare_headless.run_failures({**ok, "returncode": None,
                                          "report_error": "no report written"}, "current", 0)
