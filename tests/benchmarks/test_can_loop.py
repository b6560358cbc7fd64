"""The CAN loop benchmark (`benchmarks/can_loop.py`): its summary helpers and verdict on
synthetic figures, its wait instrumentation and bus-cost measurement on real virtual
buses, and one short real run that must exit 0 with every figure it promises. No timing
targets: what a machine measures is the benchmark's report, not a test's."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from tests.benchmarks.loader import load

pytestmark = pytest.mark.timeout(150)
ROOT = Path(__file__).resolve().parents[2]
CAN_LOOP_PY = ROOT / "benchmarks" / "can_loop.py"


bench = load("can_loop")


def clean_result(**over: Any) -> dict[str, Any]:
    r: dict[str, Any] = {k: 1.0 for k in bench.POSITIVE_KEYS}
    r.update({k: 0 for k in bench.NONNEGATIVE_KEYS})
    r.update(status="ok", bus_frames_lost=0, bus_frames_timed=6000,
             tick_us_p50=300.0, tick_us_p99=700.0, master_work_us_p50=200.0,
             master_work_us_p99=500.0)
    r.update(over)
    return r


# ------------------------------------------------------------------ summary_us
def test_summary_us_gives_percentiles_and_max_in_microseconds():
    x = np.arange(1, 101) * 1e-6  # 1..100 µs
    s = bench.summary_us("tick_us", x)
    assert s == {"tick_us_p50": 50.5, "tick_us_p99": 99.0, "tick_us_max": 100.0}


def test_summary_us_chooses_percentiles_digits_and_drops_the_max():
    s = bench.summary_us("f", [1.234567e-6, 2.345678e-6], (50,), maximum=False, digits=3)
    assert s == {"f_p50": round((1.234567 + 2.345678) / 2, 3)}


def test_summary_us_leaves_out_non_finite_samples():
    s = bench.summary_us("age", [float("nan"), 2e-6, float("inf"), 4e-6], digits=2)
    assert s == {"age_p50": 3.0, "age_p99": 3.98, "age_max": 4.0}


def test_summary_us_without_samples_is_none_for_every_figure():
    assert bench.summary_us("age", [float("nan")]) == {"age_p50": None, "age_p99": None,
                                                        "age_max": None}
    assert bench.summary_us("w", [], (50,), False) == {"w_p50": None}


def test_count_over_counts_strictly_above_the_limit():
    assert bench.count_over(np.array([0.5e-3, 1e-3, 1.0001e-3, 2e-3]), 1e-3) == 2
    assert bench.count_over(np.zeros(0), 1e-3) == 0


def test_ratio_is_none_without_a_positive_reference():
    assert bench.ratio(10.0, 4.0) == 2.5
    assert bench.ratio(1.0, 3.0, 2) == 0.33
    assert bench.ratio(None, 4.0) is None
    assert bench.ratio(1.0, None) is None
    assert bench.ratio(1.0, 0.0) is None


# ------------------------------------------------------------------ verdict
def test_a_clean_result_passes():
    assert bench.problems(clean_result()) == []


def test_late_cycles_are_figures_not_failures():
    assert bench.problems(clean_result(late_cycles=10000, late_cycles_own_work=900)) == []


def test_a_final_status_other_than_ok_fails():
    out = bench.problems(clean_result(status="protective_stop"))
    assert out == ["the device ended in 'protective_stop', not 'ok'"]


def test_lost_frames_in_the_bus_measurement_fail():
    out = bench.problems(clean_result(bus_frames_lost=3))
    assert out == ["the virtual-bus cost measurement lost 3 of 6000 frames"]


@pytest.mark.parametrize("key", ["bus_frame_us_p50", "aba_us_p50", "master_work_us_p99",
                                 "bus_frames_per_tick", "tick_per_aba"])
@pytest.mark.parametrize("value", [None, float("nan"), float("inf"), 0.0, -1.0])
def test_a_missing_or_impossible_figure_fails(key: str, value: Any):
    out = bench.problems(clean_result(**{key: value}))
    assert len(out) == 1 and out[0].startswith(f"{key} = ")


def test_a_zero_wait_passes_but_a_negative_one_fails():
    assert bench.problems(clean_result(wait_us_p50=0.0, wait_us_p99=0.0)) == []
    out = bench.problems(clean_result(wait_us_p50=-1.0))
    assert len(out) == 1 and out[0].startswith("wait_us_p50 = ")


def test_own_work_above_the_tick_fails():
    out = bench.problems(clean_result(master_work_us_p99=800.0))
    assert out == ["master_work_us_p99 800.0 exceeds tick_us_p99 700.0"]


# ------------------------------------------------------------ on virtual buses
def test_bus_frame_cost_times_every_frame_and_loses_none():
    send_s, recv_s, lost = bench.bus_frame_cost(n=300, warmup=10)
    assert lost == 0
    assert send_s.shape == recv_s.shape == (300,)
    assert np.all(send_s > 0) and np.all(recv_s > 0)
    assert np.all(np.isfinite(send_s + recv_s))


def test_timed_recv_counts_only_a_blocked_wait():
    tx = can.Bus(interface="virtual", channel="test-can-loop-timed-recv")
    rx = can.Bus(interface="virtual", channel="test-can-loop-timed-recv")
    try:
        wait = [0.0]
        recv = bench._timed_recv(rx, wait)
        tx.send(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False))
        assert recv(0.5) is not None  # already queued: the master's work, not a wait
        assert wait[0] == 0.0
        assert recv(0.0) is None  # a drain never waits
        assert wait[0] == 0.0
        t0 = time.perf_counter()
        assert recv(0.02) is None  # empty queue: blocked for the whole timeout
        assert 0.015 <= wait[0] <= time.perf_counter() - t0
    finally:
        tx.shutdown()
        rx.shutdown()


# ------------------------------------------------------------------ a real run
NEW_KEYS = ("bus_frame_us_p50", "bus_frame_us_p99", "bus_frames_per_tick",
            "bus_us_per_tick_est", "bus_share_of_tick", "bus_send_us_p50",
            "bus_recv_us_p50", "bus_us_per_tick_master_est", "master_work_us_p50",
            "master_work_us_p99", "aba_us_p50", "tick_per_aba", "bus_frame_per_aba",
            "master_work_per_aba", "emulator_busy_us_per_tick", "master_cpu_us_p50")
#: figures that may be 0 on a machine that keeps up (nothing to wait for, nothing late)
MAY_BE_ZERO = ("wait_us_p50", "wait_us_p99", "wait_per_aba", "late_cycles_own_work",
               "late_cycles_own_cpu")


def test_a_one_second_run_exits_0_with_every_figure(tmp_path: Path):
    out = tmp_path / "can_loop.json"
    proc = subprocess.run([sys.executable, str(CAN_LOOP_PY), "--seconds", "1",
                           "--json", str(out)], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    r = json.loads(out.read_text())
    assert r == json.loads(proc.stdout)
    assert r["problems"] == [] and r["status"] == "ok"
    assert r["ticks"] == 1000 and r["bus_frames_lost"] == 0
    for key in NEW_KEYS:
        v = r[key]
        assert isinstance(v, (int, float)) and math.isfinite(v) and v > 0, (key, v)
    for key in MAY_BE_ZERO:
        v = r[key]
        assert isinstance(v, (int, float)) and math.isfinite(v) and v >= 0, (key, v)
    for p in ("p50", "p99", "max"):
        assert r[f"master_work_us_{p}"] <= r[f"tick_us_{p}"]
        assert r[f"wait_us_{p}"] <= r[f"tick_us_{p}"]
    assert r["late_cycles_own_work"] <= r["ticks"]
    assert r["late_cycles_own_cpu"] <= r["ticks"]
    # bus_us_per_tick_est is the product it claims to be (both figures rounded)
    est = r["bus_frame_us_p50"] * r["bus_frames_per_tick"]
    assert r["bus_us_per_tick_est"] == pytest.approx(est, rel=1e-3, abs=0.1)
    assert r["bus_frame_per_aba"] == pytest.approx(r["bus_frame_us_p50"] / r["aba_us_p50"],
                                                   rel=1e-2)
    # each tick puts at least its 3 RPDOs, the SYNC and the 3 TPDO1s through the bus
    assert r["bus_frames_per_tick"] >= 7
