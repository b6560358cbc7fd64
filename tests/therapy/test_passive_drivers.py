"""Passive mode in both drivers (issue 17): the same headless session stepped in lockstep
and played in wall-clock time through the real-time servo process, on the simulator and
over the emulated CAN bus, agree on the stop within 2 ms and on the completion within
20 ms (the servo decides both on its own ticks; the spasm is scheduled in the plant)."""

from __future__ import annotations

import pytest

from therapy.passive import PassiveParams, run_headless_passive

#: a 10 cm line in 4 s with a 70 N spasm 1 s into it, held 0.8 s
PARAMS = PassiveParams(path="line", size_m=0.1, period_s=4.0, wait_s=1.0)
SPEC = "healthy;spasm:at=1,for=0.8,force=70"
STOP_S, COMPLETION_S = 2e-3, 20e-3


@pytest.mark.timeout(180)
@pytest.mark.parametrize("device", ["sim", "can-emu"])
def test_lockstep_and_realtime_agree_on_the_stop_and_the_completion(device):
    lock, _ = run_headless_passive(PARAMS, "rehab3d", SPEC, seed=0, device=device)
    real, _ = run_headless_passive(PARAMS, "rehab3d", SPEC, seed=0, device=device,
                                   driver="realtime")
    assert lock["driver"] == "lockstep" and real["driver"] == "realtime"
    assert len(lock["stops"]) == len(real["stops"]) == 1
    a, b = lock["stops"][0], real["stops"][0]
    assert abs(a["t_stop"] - b["t_stop"]) <= STOP_S
    assert abs(a["t_release"] - b["t_release"]) <= STOP_S
    assert abs(a["t_resume"] - b["t_resume"]) <= STOP_S
    assert abs(lock["completion_time_s"] - real["completion_time_s"]) <= COMPLETION_S
    # the seed's rules in both: the resume a wait after the release (to the tick in
    # lockstep; the real-time loop may miss a period of the 1 ms grid now and then)
    for out, tol in ((lock, 1e-3), (real, STOP_S)):
        s = out["stops"][0]
        assert s["t_resume"] - s["t_release"] == pytest.approx(PARAMS.wait_s, abs=tol + 1e-9)


def test_realtime_refuses_what_it_cannot_do():
    with pytest.raises(ValueError, match="--inject runs with --driver lockstep"):
        run_headless_passive(PARAMS, driver="realtime", inject="nan-sensor@1")
    with pytest.raises(ValueError, match="--driver must be one of lockstep, realtime"):
        run_headless_passive(PARAMS, driver="fast")
