"""Spasticity measured by the robot: the fit on synthetic force-speed data, the protocol's
refusals, the stretches' timing, recovery of known reflex parameters from the virtual
patient through the device, a stretch stopped at the force limit, and the records."""

from __future__ import annotations

import json
import sqlite3

import numpy as np
import pytest

from device.robots import load_robot
from device.safety import SafetyConfig
from device.servo import LockstepDriver
from device.sim import SimBackend
from therapy.impairments import PRESET_IMPAIRMENTS, parse_patient_spec
from therapy.passive import passive_patient
from therapy.records import SCHEMA_VERSION, Records, apply_migration
from therapy.spasticity import (
    DEFAULT_SPEEDS_M_S,
    AssessmentRun,
    AssessParams,
    fit_reflex,
    run_headless_assessment,
    stretch_plan,
)

#: the fit's recovery target on the virtual patients (the issue's 15 %)
RECOVERY = 0.15


# ----------------------------------------------------------------------------- the fit
def synthetic(gain: float, threshold: float, noise_n: float, seed: int,
              passive=(0.4, 20.0), reps: int = 3):
    rng = np.random.default_rng(seed)
    v = np.repeat(DEFAULT_SPEEDS_M_S, reps) * (1.0 + 0.005 * rng.standard_normal(
        reps * len(DEFAULT_SPEEDS_M_S)))
    f = (passive[0] + passive[1] * v + gain * np.maximum(0.0, v - threshold)
         + noise_n * rng.standard_normal(len(v)))
    return v, f


@pytest.mark.parametrize("gain", [5.0, 12.0, 25.0, 60.0])
@pytest.mark.parametrize("threshold", [0.08, 0.1, 0.2, 0.3, 0.42])
def test_the_fit_recovers_a_noiseless_hinge_exactly(gain, threshold):
    v, f = synthetic(gain, threshold, 0.0, 0)
    fit = fit_reflex(v, f, np.random.default_rng(0), n_boot=50)
    assert fit.reflex and fit.p_value == pytest.approx(1 / 51)
    assert fit.threshold_m_s == pytest.approx(threshold, rel=1e-4)
    assert fit.gain_ns_per_m == pytest.approx(gain, rel=1e-4)
    assert fit.passive_n == pytest.approx(0.4, abs=1e-4)
    assert fit.passive_damping_ns_per_m == pytest.approx(20.0, rel=1e-4)
    assert fit.predict(np.array([0.05, 0.5])) == pytest.approx(
        0.4 + 20.0 * np.array([0.05, 0.5]) + gain * np.maximum(0.0, np.array([0.05, 0.5])
                                                               - threshold), rel=1e-4)


def test_without_a_reflex_the_gain_is_zero_and_its_interval_reaches_zero():
    """Passive resistance only, 0.2 N of noise per stretch, 20 seeds: the test at 5 %
    finds a reflex in at most 3 (P(X ≥ 4) = 1.6 % for Binomial(20, 0.05)); without one
    the gain is 0, its interval starts at 0, and the passive line is recovered."""
    found = 0
    for seed in range(20):
        v, f = synthetic(0.0, 0.2, 0.2, seed)
        fit = fit_reflex(v, f, np.random.default_rng(seed), n_boot=300)
        if fit.reflex:
            found += 1
            continue
        assert fit.threshold_m_s is None and fit.threshold_ci is None
        assert fit.gain_ns_per_m == 0.0 and fit.gain_ci[0] == 0.0 <= fit.gain_ci[1]
        assert fit.p_value >= 0.05
        # the line's slope from 24 stretches over 0.03–0.65 m/s: SD 0.2/(0.22·√24) ≈ 0.19
        assert fit.passive_damping_ns_per_m == pytest.approx(20.0, abs=0.8)
    assert found <= 3


def test_the_bootstrap_interval_covers_the_truth_under_noise():
    """0.1 N of noise: over 20 seeds the gain's 95 % interval holds the true gain in at
    least 15 (a binomial 95 % coverage gives ≥ 16 of 20 in 93 % of such sets; 15 leaves
    room for the percentile bootstrap's known undercoverage at n = 3 per speed)."""
    hits = 0
    for seed in range(20):
        v, f = synthetic(12.0, 0.2, 0.1, seed)
        fit = fit_reflex(v, f, np.random.default_rng(100 + seed), n_boot=300)
        hits += fit.gain_ci[0] <= 12.0 <= fit.gain_ci[1]
    assert hits >= 15


@pytest.mark.parametrize("v, f, message", [
    ([0.1, 0.2, 0.3], [1.0, 2.0, 3.0], "4 or more speeds"),
    ([0.1, 0.2], [1.0], "same length"),
    ([0.1, 0.2, 0.3, np.nan], [1, 2, 3, 4], "finite"),
])
def test_the_fit_refuses_what_it_cannot_fit(v, f, message):
    with pytest.raises(ValueError, match=message):
        fit_reflex(np.array(v, dtype=float), np.array(f, dtype=float),
                   np.random.default_rng(0))


# ------------------------------------------------------------------------ the protocol
@pytest.mark.parametrize("params, message", [
    (AssessParams(speeds_m_s=(0.03, 0.06, 0.3)), "at least 4 speeds"),
    (AssessParams(speeds_m_s=(0.03, 0.06, 0.4, 0.3)), "increasing"),
    (AssessParams(speeds_m_s=(0.03, 0.1, 0.3, 0.5)), "two slowest"),
    (AssessParams(speeds_m_s=(0.03, 0.06, 0.3, 1.3)), "speed limit"),
    (AssessParams(speeds_m_s=(0.03, -0.06, 0.3, 0.5)), "positive"),
    (AssessParams(repetitions=0), "repetitions"),
    (AssessParams(direction="up"), "direction"),
    (AssessParams(force_limit_n=130.0), "protective stop"),
    (AssessParams(force_limit_n=float("nan")), "force-limit"),
    (AssessParams(trim=0.6), "trim"),
    (AssessParams(length_m=0.6), "length"),
    (AssessParams(length_m=0.1, blend_m=0.06), "blend"),
])
def test_bad_protocols_are_refused_naming_the_value(params, message):
    with pytest.raises(ValueError, match=message):
        stretch_plan(params, load_robot("rehab3d"))


def test_a_bad_protocol_moves_nothing():
    rob = load_robot("rehab3d")
    with LockstepDriver(SimBackend(rob, seed=0)) as drv:
        with pytest.raises(ValueError):
            AssessmentRun(AssessParams(speeds_m_s=(0.1, 0.2)), drv)
        assert drv.t == 0.0 and drv.read().holding


@pytest.mark.parametrize("robot", ["rehab3d", "exo5", "wrex5"])
def test_the_stretches_cruise_at_their_speed_inside_the_workspace(robot):
    rob = load_robot(robot)
    plan = stretch_plan(AssessParams(), rob)
    assert len(plan) == 3 * len(DEFAULT_SPEEDS_M_S)
    lo, hi = rob.workspace_box()
    for st in plan:
        w0, w1 = st.window(0.1)
        for tau in np.linspace(w0, w1, 7):
            _, v, a = st.sample(tau)
            assert float(v @ st.direction) == pytest.approx(st.speed_m_s, rel=1e-12)
            assert np.allclose(a, 0.0)
        p_end, v_end, _ = st.sample(st.duration_s)
        assert np.allclose(v_end, 0.0)
        assert np.linalg.norm(p_end - st.start) == pytest.approx(st.length_m)
        assert np.all(st.start >= lo) and np.all(p_end <= hi + 1e-12)
        assert float((p_end - st.start) @ np.array([0.0, -1.0, 0.0])) > 0  # extension


# ------------------------------------------------------------- recovery, through the device
def _preset(level: str):
    p = PRESET_IMPAIRMENTS[level]
    return p.spasticity_threshold_mps, p.spasticity_gain_ns_per_m


@pytest.mark.parametrize("level", ["mild", "moderate", "severe"])
def test_known_spasticity_is_recovered_within_15_percent(level):
    """The preset patients (their spasticity, tremor, reduced range and arm damping),
    relaxed, measured through the simulated device's force sensor."""
    threshold, gain = _preset(level)
    out, r = run_headless_assessment(AssessParams(), "rehab3d", level, seed=0)
    assert out["completed"] and r.fit is not None and r.fit.reflex
    assert r.fit.threshold_m_s == pytest.approx(threshold, rel=RECOVERY)
    assert r.fit.gain_ns_per_m == pytest.approx(gain, rel=RECOVERY)
    assert all(not s["stopped"] for s in out["stretches"])


def test_a_custom_spec_between_the_presets_is_recovered():
    out, r = run_headless_assessment(AssessParams(), "rehab3d",
                                     "healthy;spasticity:gain=18,threshold=0.25", seed=3)
    assert r.fit.threshold_m_s == pytest.approx(0.25, rel=RECOVERY)
    assert r.fit.gain_ns_per_m == pytest.approx(18.0, rel=RECOVERY)


def test_a_patient_without_spasticity_has_no_measurable_reflex():
    out, r = run_headless_assessment(AssessParams(), "rehab3d", "healthy", seed=0)
    assert out["completed"] and not r.fit.reflex
    assert r.fit.gain_ci[0] <= 0.0 <= r.fit.gain_ci[1]
    assert out["fit"]["threshold_m_s"] is None


def test_the_assessment_reads_only_the_hand_state():
    """The patient is reached only through `act(hand, goal)`: a proxy that refuses every
    other attribute runs the whole protocol (the same code measures a person)."""
    rob = load_robot("rehab3d")
    backend = SimBackend(rob, seed=0)
    real = passive_patient(parse_patient_spec("moderate"), rob, 0, backend.grip_full_scale_n)

    class OnlyAct:
        def act(self, hand, goal):
            return real.act(hand, goal)

        def __getattr__(self, name):
            raise AssertionError(f"the assessment read the patient's {name!r}")

    params = AssessParams(speeds_m_s=(0.03, 0.06, 0.3, 0.5), repetitions=1)
    with LockstepDriver(backend) as drv:
        r = AssessmentRun(params, drv, OnlyAct()).run()
    assert r.completed and r.fit is not None


def test_a_stretch_over_the_force_limit_stops_at_once_and_counts():
    """A strong reflex against a 25 N limit: the fast stretches stop on the tick the
    force crosses it, hold, wait 4 s after the release, return, and the protocol goes on;
    each stopped stretch is a record with its stop force."""
    params = AssessParams(speeds_m_s=(0.03, 0.06, 0.3, 0.5), repetitions=1,
                          force_limit_n=25.0)
    rob = load_robot("rehab3d")
    backend = SimBackend(rob, seed=0)
    vp = passive_patient(parse_patient_spec("healthy;spasticity:gain=80,threshold=0.1,max=60"),
                         rob, 0, backend.grip_full_scale_n)
    with LockstepDriver(backend) as drv:
        run = AssessmentRun(params, drv, vp, sample_ticks=1)
        r = run.run()
    assert r.completed and r.device_status == "ok"
    stopped = [s for s in r.stretches if s["stopped"]]
    assert stopped and all(s["stop_force_n"] > 25.0 for s in stopped)
    assert [s["index"] for s in r.stretches] == [0, 1, 2, 3]
    stops = [e for e in r.events if e["type"] == "stop"]
    releases = [e for e in r.events if e["type"] == "release"]
    resumes = [e for e in r.events if e["type"] == "resume"]
    assert len(stops) == len(releases) == len(resumes) == len(stopped)
    sig = r.signals
    f = np.linalg.norm(sig["force"], axis=1)
    for st in stops:
        first = int(np.argmax((sig["t"] > st["t"] - 1.0) & (f > 25.0)))
        # the stop is the tick after the first reading over the limit
        assert st["t"] == pytest.approx(sig["t"][first] + 1e-3, abs=1.5e-3)
        held = (sig["t"] > st["t"] + 0.05) & (sig["t"] < st["t"] + 0.5)
        assert np.ptp(sig["p_ref"][held], axis=0).max() == 0.0  # the set point froze
    for rel, res in zip(releases, resumes, strict=True):
        assert res["t"] - rel["t"] == pytest.approx(4.0, abs=2e-3)


# -------------------------------------------------------------------------- the records
def test_the_result_is_stored_with_the_patient_and_exported(tmp_path):
    from therapy.export import SPASTICITY_IDENTIFIED, export_trials
    from therapy.reports import session_summaries, spasticity_points

    db = tmp_path / "r.db"
    params = AssessParams(speeds_m_s=(0.03, 0.06, 0.3, 0.5), repetitions=2)
    out, r = run_headless_assessment(params, "rehab3d", "severe", seed=1, db_path=db,
                                     record_as="P7", json_path=tmp_path / "a.json")
    assert json.loads((tmp_path / "a.json").read_text())["db_assessment_id"] == \
        out["db_assessment_id"]
    with Records(db) as rec:
        (t,) = rec.spasticity_tests_for("P7")
        assert t["session_id"] == out["db_session_id"] and t["reflex"]
        assert t["threshold_m_s"] == out["fit"]["threshold_m_s"]
        assert [t["gain_lo"], t["gain_hi"]] == out["fit"]["gain_ci"]
        assert t["stretches"] == out["stretches"] and t["protocol"]["repetitions"] == 2
        assert rec.get_session(out["db_session_id"])["mode"] == "assessment"
        pts = spasticity_points(session_summaries(rec, "P7"))
        assert [p["test"]["id"] for p in pts] == [t["id"]]
    csv_path = tmp_path / "s.csv"
    assert export_trials(db, csv_path, spasticity=True) == 1
    header, row = csv_path.read_text().splitlines()
    assert tuple(header.split(",")) == SPASTICITY_IDENTIFIED
    assert row.startswith("P7,")


@pytest.mark.parametrize("change, message", [
    ({"reflex": "yes"}, "reflex"),
    ({"gain_ns_per_m": float("nan")}, "gain_ns_per_m"),
    ({"gain_ci": [2.0, 1.0]}, "gain_ci"),
    ({"threshold_m_s": 0.2, "reflex": False}, "reflex true"),
    ({"threshold_m_s": None}, "without a threshold"),
    ({"n_stretches": 3}, "n_stretches"),
])
def test_a_bad_spasticity_test_is_refused_before_writing(tmp_path, change, message):
    fit = {"reflex": True, "threshold_m_s": 0.2, "threshold_ci": [0.19, 0.21],
           "gain_ns_per_m": 12.0, "gain_ci": [11.0, 13.0], "passive_n": 0.1,
           "passive_damping_ns_per_m": 20.0, "n_stretches": 24}
    with Records(tmp_path / "r.db") as rec:
        rec.ensure_patient("P1")
        rec.add_spasticity_test("P1", "rehab3d", fit, [], {})  # the valid one is stored
        with pytest.raises(ValueError, match=message):
            rec.add_spasticity_test("P1", "rehab3d", {**fit, **change}, [], {})
        assert len(rec.spasticity_tests_for("P1")) == 1


def test_a_schema_7_database_migrates_to_the_spasticity_table(tmp_path):
    assert SCHEMA_VERSION == 8
    path = tmp_path / "old.db"
    conn = sqlite3.connect(path, isolation_level=None)
    for v in range(1, 8):
        apply_migration(conn, v)
    conn.execute("INSERT INTO patients (id, display_name, created_at) VALUES "
                 "('P1', 'P1', '2026-01-01')")
    conn.close()
    with Records(path) as rec:
        assert rec.schema_version() == 8
        assert rec.spasticity_tests_for("P1") == []


def test_the_cli_refuses_bad_input_before_moving(tmp_path, capsys):
    import main

    assert main.main(["assess", "spasticity", "--speeds", "0.1,0.2",
                      "--json", str(tmp_path / "a.json")]) == 2
    assert "at least 4 speeds" in capsys.readouterr().err
    assert main.main(["assess", "spasticity", "--patient", "moderate;spasticity:gain=x",
                      "--json", str(tmp_path / "a.json")]) == 2
    assert "'gain=x'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main.main(["assess", "tone", "--json", str(tmp_path / "a.json")])
    assert not (tmp_path / "a.json").exists()


def test_the_safety_config_bounds_the_speeds():
    fast = SafetyConfig(speed_limit_m_s=0.5)
    with pytest.raises(ValueError, match="speed limit"):
        AssessParams().validate(fast)
