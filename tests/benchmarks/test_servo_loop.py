"""The servo benchmark (`benchmarks/servo_loop.py`) can fail: its verdict on results (a
stopped loop, an impossible measurement) and its latency bookkeeping, on synthetic
records and on short real runs of the loop. No timing targets: what a machine measures
is the benchmark's report, not a test's."""

from __future__ import annotations

import copy
import math
import multiprocessing as mp
import os
import threading

import numpy as np
import pytest

from device.faults import Fault
from device.realtime import LoopRecord
from tests.benchmarks.loader import load

pytestmark = pytest.mark.timeout(60)
KNOWN_POLICIES = {"SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH", "SCHED_IDLE"}


bench = load("servo_loop")


def clean_way(**over) -> dict:
    way = {"ticks": 10000, "ticks_recorded": 10000, "latency_p50_us": 300.0,
           "latency_p99_us": 600.0, "latency_max_us": 3000.0, "latency_min_us": 180.0,
           "rate_hz": 999.5, "late_periods": 2, "missed_periods": 1,
           "final_status": "ok", "final_reason": "", "policy": "SCHED_OTHER"}
    way.update(over)
    return way


def clean_result() -> dict:
    return {"process": clean_way(policy="SCHED_FIFO"), "thread": clean_way(),
            "step_us_p50": 170.0, "servo_only_us_p50": 110.0, "aba_us_p50": 6.0,
            "step_per_aba": 170.0 / 6.0}


def with_way(way: str, **over) -> dict:
    r = copy.deepcopy(clean_result())
    r[way].update(over)
    return r


# ------------------------------------------------------------------------ verdict
def test_a_clean_result_passes():
    assert bench.verdict(clean_result()) == []


def test_late_and_missed_periods_are_figures_not_failures():
    assert bench.verdict(with_way("thread", late_periods=400, missed_periods=900)) == []


def test_a_loop_that_ended_stopped_fails_naming_way_and_reason():
    problems = bench.verdict(with_way("process", final_status="protective_stop",
                                      final_reason="game stopped refreshing its field"))
    assert problems == ["process: the loop ended in protective_stop "
                        "(game stopped refreshing its field)"]
    assert bench.verdict(with_way("thread", final_status="fault"))


def test_a_negative_latency_fails():
    problems = bench.verdict(with_way("thread", latency_min_us=-3.0))
    assert len(problems) == 1 and "thread: negative latency" in problems[0]


def test_zero_ticks_fails():
    r = with_way("process", ticks=0, ticks_recorded=0, latency_p50_us=math.nan,
                 latency_p99_us=math.nan, latency_max_us=math.nan,
                 latency_min_us=math.nan, rate_hz=math.nan)
    problems = bench.verdict(r)
    assert "process: no ticks ran (or none was recorded)" in problems
    assert all(p.startswith("process: ") for p in problems)


@pytest.mark.parametrize("key", ["latency_p99_us", "rate_hz", "latency_max_us"])
def test_a_nan_figure_fails(key):
    assert bench.verdict(with_way("thread", **{key: math.nan})) == [f"thread: {key} is nan"]


def test_ticks_not_all_recorded_fail():
    assert bench.verdict(with_way("thread", ticks_recorded=900)) == [
        "thread: only 900 of 10000 ticks recorded"]


@pytest.mark.parametrize("key", ["step_us_p50", "aba_us_p50", "step_per_aba"])
def test_a_missing_or_impossible_tick_cost_fails(key):
    r = clean_result()
    r[key] = math.nan
    assert bench.verdict(r) == [f"{key} is nan"]
    del r[key]
    assert bench.verdict(r) == [f"{key} is None"]


def test_a_missing_way_fails():
    r = clean_result()
    del r["thread"]
    assert bench.verdict(r) == ["thread: not measured"]


# -------------------------------------------------------- bookkeeping, synthetic
def record(latency_s, grid, missed, ticks=None, periods=None) -> LoopRecord:
    latency_s, grid = np.asarray(latency_s, float), np.asarray(grid, float)
    n = len(latency_s)
    return LoopRecord(periods_s=np.full(n, 1e-3) if periods is None else np.asarray(periods),
                      work_s=np.full(n, 2e-4), latency_s=latency_s, grid=grid,
                      ticks=n if ticks is None else ticks, missed=missed, policy=os.SCHED_FIFO,
                      priority=20, policy_end=os.SCHED_FIFO, priority_end=20, tid=11, pid=10,
                      cpus=(0, 1))


def test_summary_of_a_record_with_a_late_tick_and_skipped_periods():
    # ticks on grid 1..4, then 8, 9: the tick of period 4 came 3.5 ms late, 5..7 skipped
    lat = [2e-4, 3e-4, 2e-4, 3.5e-3, 2.5e-4, 2e-4]
    s = bench.summarize(record(lat, [1, 2, 3, 4, 8, 9], missed=3))
    assert s["ticks"] == s["ticks_recorded"] == 6
    assert s["late_periods"] == 1 and s["missed_periods"] == 3
    assert s["latency_max_us"] == pytest.approx(3500.0)
    assert s["latency_min_us"] == pytest.approx(200.0)
    assert s["latency_max_at_s"] == pytest.approx(4e-3)
    # 6 ticks whose torques were written from 1.2 ms to 9.2 ms: 5 intervals in 8 ms
    assert s["rate_hz"] == pytest.approx(5 / 8e-3)
    assert s["policy"] == "SCHED_FIFO" and s["priority"] == 20
    assert s["read_in"] == "process 10, loop thread 11"


def test_summary_of_an_empty_record_is_an_impossible_measurement():
    s = bench.summarize(record([], [], missed=0))
    s.update(final_status="ok", final_reason="")
    problems = bench.way_problems(s)
    assert "no ticks ran (or none was recorded)" in problems
    assert "latency_p99_us is nan" in problems and "rate_hz is nan" in problems


def test_a_negative_latency_in_a_record_reaches_the_verdict():
    s = bench.summarize(record([2e-4, -1e-5, 2e-4], [1, 2, 3], missed=0))
    s.update(final_status="ok", final_reason="")
    assert any("negative latency" in p for p in bench.way_problems(s))


def test_policy_names_are_the_os_constants():
    assert bench.policy_name(os.SCHED_OTHER) == "SCHED_OTHER"
    assert bench.policy_name(os.SCHED_FIFO) == "SCHED_FIFO"
    assert bench.policy_name(-1) == "unknown"


# -------------------------------------------------------------- real short runs
@pytest.fixture
def run_way():
    """`bench.run_way`; afterwards no servo thread or servo process may be left."""
    yield bench.run_way
    for t in threading.enumerate():
        if t.name == "servo-loop":
            t.join(timeout=5.0)
    assert not [t for t in threading.enumerate() if t.name == "servo-loop"]
    for p in mp.active_children():
        p.join(timeout=5.0)
    assert not mp.active_children()


def check_bookkeeping(r: dict) -> None:
    assert r["ticks"] > 0 and r["ticks_recorded"] == r["ticks"]
    assert r["latency_min_us"] >= 0.0
    assert r["latency_min_us"] <= r["latency_p50_us"] <= r["latency_p99_us"]
    assert r["latency_p99_us"] <= r["latency_max_us"]
    assert math.isfinite(r["rate_hz"]) and r["rate_hz"] > 0
    assert r["policy"] in KNOWN_POLICIES and r["policy_at_end"] in KNOWN_POLICIES
    assert isinstance(r["priority"], int) and r["priority"] >= 0


def test_a_short_thread_run_measures_latency_and_reads_its_policy_back(run_way):
    r = run_way("thread", 0.7, render=False)
    check_bookkeeping(r)
    assert bench.way_problems(r) == []
    assert r["final_status"] == "ok"
    # read inside the loop's own thread of this process, and it is what the OS says here
    assert r["read_in"].startswith(f"process {os.getpid()}, loop thread ")
    assert not r["read_in"].endswith(f" {threading.get_native_id()}")
    assert r["policy"] == bench.policy_name(os.sched_getscheduler(0))
    assert r["rt_priority_requested"] is None


def test_a_short_process_run_reports_the_policy_in_force(run_way):
    r = run_way("process", 0.5, render=False, rt_priority=20)
    check_bookkeeping(r)
    assert r["final_status"] == "ok"
    assert not r["read_in"].startswith(f"process {os.getpid()},")
    assert r["rt_priority_requested"] == 20
    # what the OS granted, whichever it was: FIFO at the priority asked, or the refusal
    assert (r["policy"], r["priority"]) in {("SCHED_FIFO", 20), ("SCHED_OTHER", 0)}


def test_an_injected_overrun_is_late_missed_and_a_failed_run(run_way):
    r = run_way("thread", 0.6, render=False, faults=(Fault("overrun", 0.2),))
    check_bookkeeping(r)
    # the 15 ms period: its successor's torque came > 1 period late, the periods it
    # spanned got no tick, and the servo stopped for it (judged as hardware from there)
    assert r["late_periods"] >= 1 and r["missed_periods"] >= 10
    assert r["latency_max_us"] > 1000.0
    assert r["final_status"] == "protective_stop"
    assert bench.way_problems(r) == [
        "the loop ended in protective_stop (servo loop overrun)"]
