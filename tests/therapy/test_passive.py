"""Passive motion mode (seed 000): the paper's circle with and without a spasm, exact stop
and resume timing, two spasms, device limits, refusals before motion, and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from device import paths
from device.robots import load_robot
from device.safety import SafetyConfig
from device.servo import LockstepDriver
from device.sim import SimBackend
from therapy.impairments import parse_patient_spec, relaxed
from therapy.passive import PassiveParams, run_headless_passive, run_passive
from therapy.virtual_patient import VirtualPatient
from therapy.workspace import default_workspace

SEED_SPASM = "moderate;spasm:at=12.3,for=8.3,force=70"
TICK = 1e-3


def run(spec: str, params: PassiveParams | None = None, sample_ticks: int = 10):
    rob = load_robot("rehab3d")
    ws = default_workspace(rob)
    rng = np.random.default_rng(0)
    s = parse_patient_spec(spec)
    vp = VirtualPatient(s.preset, ws, rng,
                        impairments=[relaxed, *s.impairments(rng, workspace=ws)])
    with LockstepDriver(SimBackend(rob, seed=0)) as drv:
        return run_passive(params or PassiveParams(), drv, vp, sample_ticks=sample_ticks), rob


@pytest.fixture(scope="module")
def no_spasm():
    return run("healthy")


@pytest.fixture(scope="module")
def seed_spasm():
    return run(SEED_SPASM, sample_ticks=1)


def test_without_a_spasm_the_circle_takes_its_period_and_tracks_better_than_the_paper(
        no_spasm):
    r, rob = no_spasm
    assert r.completion_time_s == pytest.approx(32.0, abs=TICK)
    assert r.stops == []
    # seed 000 measured 0.48° (joint 2) and 0.22° (joint 3)
    assert r.max_joint_error_deg[1] < 0.48 and r.max_joint_error_deg[2] < 0.22
    assert r.max_path_error_mm < 2.0
    assert r.device_status == "ok"


def test_the_seed_experiment_with_a_spasm_completes_at_64_s(seed_spasm):
    r, _ = seed_spasm
    assert r.completion_time_s == pytest.approx(64.0, abs=0.5)
    assert len(r.stops) == 1
    s = r.stops[0]
    assert 12.3 < s["t_stop"] < 12.4  # the 70 N spasm crosses 60 N on its 50 ms onset
    assert 20.5 < s["t_release"] < 20.65  # and falls back under it on its offset
    assert s["t_resume"] - s["t_release"] == pytest.approx(4.0, abs=1e-9)
    # the rest at half speed: (32 − t_stop)/0.5 after the resume
    assert r.completion_time_s == pytest.approx(
        s["t_resume"] + (32.0 - s["t_stop"]) / 0.5, abs=2 * TICK)


def test_the_stop_comes_within_one_tick_of_the_crossing(seed_spasm):
    r, _ = seed_spasm
    sig = r.signals
    f = np.linalg.norm(sig["force"], axis=1)
    t_stop = r.stops[0]["t_stop"]
    over = np.flatnonzero((f > 60.0) & (sig["t"] > 10.0))
    crossing = sig["t"][over[0]]  # the first sampled tick whose reading is over 60 N
    assert -1e-4 <= t_stop - crossing <= TICK + 1e-4  # t_stop is rounded to 0.1 ms
    moving = sig["moving"].astype(bool)
    after = sig["t"] > t_stop + TICK
    held = after & (sig["t"] < r.stops[0]["t_resume"])
    assert not moving[held].any()  # the set point stays frozen until the resume
    # the reference does not move while held
    p_ref = sig["p_ref"][held]
    assert np.ptp(p_ref, axis=0).max() < 1e-12


def test_two_spasms_are_each_handled_and_slow_the_rest_again():
    r, _ = run("healthy;spasm:at=6,for=3,force=70;spasm:at=30,for=2,force=70")
    assert len(r.stops) == 2
    for s in r.stops:
        assert s["t_resume"] - s["t_release"] == pytest.approx(4.0, abs=1e-9)
    plan = paths.plan_path("circle", "xy", default_workspace(load_robot("rehab3d")).centre,
                           0.4, 32.0)
    ideal = paths.predict_run(plan, [(s["t_stop"], s["t_release"] - s["t_stop"])
                                     for s in r.stops], 4.0, 0.5)
    assert r.completion_time_s == pytest.approx(ideal.completion_time_s, abs=0.05)


def test_passive_motion_stays_inside_the_device_limits(seed_spasm, no_spasm):
    cfg = SafetyConfig()
    for r, rob in (seed_spasm, no_spasm):
        assert r.signals["speed"].max() < cfg.speed_limit_m_s
        assert np.all(np.abs(r.signals["tau"]) <= rob.tau_max + 1e-9)
        assert not [e for e in r.events if e["type"] == "protective_stop"]


def test_a_force_above_the_device_stop_is_the_safety_layers_and_does_not_resume():
    r, _ = run("healthy;spasm:at=5,for=3,force=150")
    assert r.device_status == "protective_stop"
    assert r.completion_time_s is None
    assert any(e["type"] == "device_stop" for e in r.events)
    assert all(s["t_resume"] is None for s in r.stops)


@pytest.mark.parametrize(("params", "message"), [
    (PassiveParams(size_m=1.0), "outside the rehab3d workspace box"),
    (PassiveParams(plane="yz"), "z above the box"),  # 40 cm does not fit 36 cm of height
    (PassiveParams(period_s=0.3), "above the speed limit"),
    (PassiveParams(force_limit_n=0.0), "must be > 0 N and below"),
    (PassiveParams(force_limit_n=120.0), "protective stop (120 N)"),
    (PassiveParams(slow_factor=0.0), "--slow-factor must be in (0, 1]"),
    (PassiveParams(slow_factor=1.5), "--slow-factor must be in (0, 1]"),
    (PassiveParams(path="zigzag"), "valid paths: line, circle, square"),
    (PassiveParams(plane="xz"), "valid planes: xy, yz"),
    (PassiveParams(wait_s=-1.0), "--wait must be"),
])
def test_bad_requests_are_refused_before_any_motion(params, message):
    rob = load_robot("rehab3d")
    with LockstepDriver(SimBackend(rob, seed=0)) as drv:
        with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")
                           .replace("[", r"\[").replace("]", r"\]")):
            run_passive(params, drv)
        s = drv.read()
        assert drv.t == 0.0 and s.holding  # nothing was sent, the robot never moved


def test_malformed_spec_is_refused_naming_the_part():
    with pytest.raises(ValueError, match="part 2 'spasm:at=x'"):
        run_headless_passive(PassiveParams(), patient="moderate;spasm:at=x")


def test_square_and_line_complete_with_corners_at_rest():
    for path, size in (("square", 0.2), ("line", 0.3)):
        r, _ = run("healthy", PassiveParams(path=path, size_m=size, period_s=16.0),
                   sample_ticks=1)
        assert r.completion_time_s == pytest.approx(16.0, abs=TICK)
        assert r.max_path_error_mm < 3.0


def test_with_the_spasm_the_tracking_still_beats_the_paper():
    """The seed's run with a relaxed subject: outside the spasm's onset (the 0.1 s before
    the stop, where the patient sets the error) the tracking beats 0.48° and 0.22°."""
    r, _ = run("healthy;spasm:at=12.3,for=8.3,force=70")
    assert r.completion_time_s == pytest.approx(64.0, abs=0.5)
    assert r.max_joint_error_deg[1] < 0.48 and r.max_joint_error_deg[2] < 0.22


def test_headless_passive_mode_takes_the_simulated_devices():
    """The approach's tracking spring is local (the AK motors render it in their own loop
    too); a headless run takes a simulated device, sim or can-emu; real drives are
    refused with where they do run (the window, through the real-time servo)."""
    from device.fields import Spring
    from therapy.passive import PASSIVE_DEVICES, _tracking_field, passive_backend

    rob = load_robot("rehab3d")
    field = _tracking_field(rob, SafetyConfig(), rob.fk(rob.q_home), np.zeros(3), 0.0)
    assert [f.local for f in field.items() if isinstance(f, Spring)] == [True]
    assert PASSIVE_DEVICES == ("sim", "can-emu")
    assert type(passive_backend(rob, 0, "can-emu")).__name__ == "EmulatedCanBackend"
    with pytest.raises(ValueError, match="passive mode runs on sim, can-emu, not 'can'"):
        run_headless_passive(PassiveParams(), "rehab3d", "healthy", 0, device="can")
