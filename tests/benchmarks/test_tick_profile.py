"""`benchmarks/tick_profile.py`: its figures are what they claim (sums and ratios of
what it timed), and a tick that did not stay "ok" fails the run instead of timing a
braked tick."""

from __future__ import annotations

import math

import pytest

from tests.benchmarks.loader import load

bench = load("tick_profile")


@pytest.fixture(scope="module")
def quick(request):
    """One profile of rehab3d with few repeats (the figures' arithmetic, not their size)."""
    mp = pytest.MonkeyPatch()
    mp.setattr(bench, "REPEAT", 2)
    mp.setattr(bench, "NUMBER", 50)
    request.addfinalizer(mp.undo)
    return bench.profile("rehab3d")


def test_the_floors_are_the_sums_of_what_was_timed(quick):
    r = quick
    floor = r["floor_servo_jacobian_us"] + r["floor_servo_gravity_us"] + 2.0 * r["aba_us"]
    assert r["floor_us"] == pytest.approx(floor, abs=2e-3)
    assert r["exact_floor_us"] == pytest.approx(floor + r["floor_numpy_exact_us"], abs=2e-3)
    assert r["exact_floor_us"] > r["floor_us"] > 0.0


def test_the_ratios_are_the_tick_over_each_reference(quick):
    r = quick
    for key, ref in (("tick_per_floor", "floor_us"), ("tick_per_exact_floor", "exact_floor_us"),
                     ("tick_per_py_ref", "py_ref_us"), ("tick_per_aba", "aba_us")):
        assert r[key] == pytest.approx(r["tick_us"] / r[ref], rel=0.01, abs=0.01), key
    assert all(math.isfinite(v) and v > 0 for k, v in r.items() if k.endswith("_us"))
    assert r["device_status"] == "ok"


def test_a_device_that_stopped_fails_the_run(monkeypatch, capsys):
    monkeypatch.setattr(bench, "profile", lambda name: {
        "robot": name, "device_status": "protective_stop", "tick_us": 1.0, "aba_us": 1.0,
        "floor_us": 1.0, "exact_floor_us": 1.0, "plant_step_us": 1.0, "tick_per_aba": 1.0,
        "tick_per_floor": 1.0, "tick_per_exact_floor": 1.0, "tick_per_py_ref": 1.0})
    monkeypatch.setattr("sys.argv", ["tick_profile.py", "--robot", "rehab3d"])
    assert bench.main() == 1
    assert "FAILED: rehab3d: the device ended protective_stop" in capsys.readouterr().err
