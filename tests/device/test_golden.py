"""The servo tick and the simulated plant reproduce their golden trajectories (issue 15).

Speed work must not change the physics or the control: the 10 s scenario of
`tests/device/golden.py` (fields, the moderate virtual patient, an e-stop and a reset,
cross-fades, stiffness scaling, passivity damping, a watchdog fade and its protective
stop) gives, tick by tick, the joint angles, velocities and torques recorded from the code
before the optimisation, to 1e-9, and the same safety events at the same ticks.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.device import golden

#: absolute tolerance on q [rad], v [rad/s] and τ [N·m]: far below any physical effect
#: (1 nrad, 1 nN·m), far above the floating-point reassociation a rewrite may introduce
#: over 10 000 ticks (~1e-13 relative per tick)
TOL = 1e-9


@pytest.mark.parametrize("robot", golden.ROBOTS)
def test_the_tick_reproduces_its_golden_trajectory(robot: str) -> None:
    ref = np.load(golden.path(robot))
    run = golden.run_scenario(robot)
    np.testing.assert_array_equal(run["t"], ref["t"])
    for key in ("q", "v", "tau"):
        gap = np.abs(run[key] - ref[key]).max(axis=1)
        first = int(np.argmax(gap > TOL)) if np.any(gap > TOL) else None
        assert first is None, (
            f"{robot}: {key} leaves the golden trajectory at tick {first} "
            f"(t = {ref['t'][first]:.3f} s) by {gap[first]:.3e}; max gap {gap.max():.3e}")
    np.testing.assert_array_equal(run["events"][:, 1:], ref["events"][:, 1:])
    np.testing.assert_allclose(run["events"][:, 0], ref["events"][:, 0], atol=1e-12)


def test_the_scenario_exercises_what_the_tick_does() -> None:
    """The recorded scenario holds the e-stop, the reset, stiffness scaling, passivity
    damping and the watchdog's stop, and torques well above the tolerance."""
    from device.state import Reason

    ref = np.load(golden.path("rehab3d"))
    reasons = {Reason(int(r)) for r in ref["events"][:, 1]}
    assert {Reason.ESTOP, Reason.RESET, Reason.STIFFNESS_SCALED, Reason.PASSIVITY_DAMPING,
            Reason.GAME_STALLED} <= reasons
    assert np.abs(ref["tau"]).max() > 1.0  # N·m
    braked = np.all(ref["tau"] == 0.0, axis=1)
    assert braked[4100:4900].all() and not braked[6000:8000].any()
