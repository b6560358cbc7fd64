"""Passive mode's tracking (issue 17): the computed-torque feedforward against inverse
dynamics, the feedforward as data, a refresh rendered without a cross-fade, and every
path of seed 000 in both planes at the paper's speed and twice it within the paper's
joint errors on rehab3d."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from device.fields import (
    FieldSet,
    GravityCompensation,
    Spring,
    TrackingFeedforward,
    pack_fields,
    unpack_fields,
)
from device.robots import load_robot
from device.servo import FADE_MIN_STEP_N, LockstepDriver
from device.sim import SimBackend
from therapy.passive import PassiveParams, _min_jerk_accel, run_headless_passive

#: seed 000's tracking errors (000_8f88779017f90984.txt, section 4): joints 2 and 3 [deg]
PAPER_J2_DEG, PAPER_J3_DEG = 0.48, 0.22


def _joint_trajectory(robot, t: float, h: float = 1e-4):
    """A smooth joint trajectory's (q, q̇, q̈) at t and its handle (v, a) by differences."""
    def qf(s: float) -> np.ndarray:
        return robot.q_home + 0.2 * np.sin(np.arange(1, robot.nv + 1) * s + 0.3)

    q = qf(t)
    qd, qdd = (qf(t + h) - qf(t - h)) / (2 * h), (qf(t + h) - 2 * q + qf(t - h)) / h ** 2
    p = [robot.fk(qf(s)) for s in (t - h, t, t + h)]
    return q, qd, qdd, (p[2] - p[0]) / (2 * h), (p[2] - 2 * p[1] + p[0]) / h ** 2


@pytest.mark.parametrize("t", [0.1, 0.7, 1.9])
def test_the_feedforward_is_the_inverse_dynamics_of_the_motion(t):
    """rehab3d (as many joints as the handle has coordinates): the feedforward of the
    handle's velocity and acceleration is rnea of the joint motion on the zero-gravity
    robot-plus-arm model, plus the modelled friction (finite differences: 1e-6 N·m)."""
    rob = load_robot("rehab3d")
    q, qd, qdd, v, a = _joint_trajectory(rob, t)
    _, J = rob.kinematics(q)
    model = rob.model_arm.copy()
    model.gravity = pin.Motion.Zero()
    want = (pin.rnea(model, model.createData(), q, qd, qdd) + rob.viscous * qd
            + rob.coulomb * np.tanh(qd / 0.01))
    assert rob.tracking_feedforward(q, J, v, a, arm=True) == pytest.approx(want, abs=1e-6)
    without_arm = rob.tracking_feedforward(q, J, v, a, arm=False)
    assert np.linalg.norm(without_arm - want) > 1e-3  # the arm's inertia is in it


def test_the_feedforward_alone_carries_the_handle_along_a_reach():
    """No spring at all: a 5 cm minimum-jerk reach in 1 s rendered by the feedforward and
    gravity compensation only follows the reference within 1 mm (the plant is the model:
    what remains is the 16 ms refresh's extrapolation and the friction's smoothing)."""
    rob = load_robot("rehab3d")
    d, dur = np.array([0.0, 0.05, 0.0]), 1.0
    with LockstepDriver(SimBackend(rob, seed=0)) as drv:
        for _ in range(100):
            drv.set_field(GravityCompensation())
            drv.step(15)
        p0, t0 = drv.read().position.copy(), drv.t
        worst = 0.0
        for k in range(1000):
            u = min(max((drv.t - t0) / dur, 0.0), 1.0)
            if k % 16 == 0:
                v = d * 30 * u * u * (1 - u) ** 2 / dur
                a0 = _min_jerk_accel(d, dur, drv.t - t0)
                a1 = _min_jerk_accel(d, dur, drv.t - t0 + 0.016)
                drv.set_field(GravityCompensation() + TrackingFeedforward(
                    tuple(v), tuple(a0), tuple((a1 - a0) / 0.016), drv.t, 0.05))
            s = drv.step(1)
            u = min(max((drv.t - t0) / dur, 0.0), 1.0)
            ref = p0 + d * u ** 3 * (10 - 15 * u + 6 * u * u)
            worst = max(worst, float(np.linalg.norm(s.position - ref)))
    assert worst < 1e-3


def test_the_feedforward_is_data_checked_and_packed():
    ff = TrackingFeedforward((0.1, 0.0, 0.0), (0.0, 0.5, 0.0), (1.0, 0.0, 0.0), 2.0, 0.032)
    fs = GravityCompensation() + ff + Spring((0.0, 0.6, 0.0), 300.0)
    back = unpack_fields(pack_fields(fs))
    assert back.feedforward == ff and back.fields == fs.fields
    v, a = ff.reference(2.01)
    assert v == pytest.approx((0.1 + 0.5 * 1e-4, 0.005, 0.0))
    assert a == pytest.approx((0.01, 0.5, 0.0))
    late_v, late_a = ff.reference(5.0)  # past its horizon: the velocity holds, no push
    assert late_v == pytest.approx(ff.reference(2.032)[0]) and late_a == (0.0, 0.0, 0.0)
    assert ff.force((0, 0, 0), (0, 0, 0), 2.0) == (0.0, 0.0, 0.0)  # no Cartesian force
    for bad, msg in (({"velocity_m_s": (3.0, 0, 0)}, "velocity_m_s"),
                     ({"accel_m_s2": (0, math.nan, 0)}, "finite"),
                     ({"horizon_s": 0.5}, "horizon_s"), ({"t_ref_s": math.inf}, "t_ref_s")):
        kw = {"velocity_m_s": (0.0, 0.0, 0.0), **bad}
        with pytest.raises(ValueError, match=msg):
            TrackingFeedforward(**kw)
    with pytest.raises(ValueError, match="at most one TrackingFeedforward"):
        FieldSet((ff, ff))


def test_a_refresh_under_the_step_is_rendered_at_once_and_a_switch_still_fades():
    """The same spring re-sent with its target moved by 0.1 mm (0.03 N at 300 N/m, under
    FADE_MIN_STEP_N) is rendered on the next tick; a target moved by 2 cm (6 N) fades in
    over fade_in_s (its first tick still near the old force)."""
    rob = load_robot("rehab3d")
    with LockstepDriver(SimBackend(rob, seed=0, friction=False)) as drv:
        x0 = rob.fk(rob.q_home)
        for _ in range(40):
            drv.set_field(GravityCompensation() + Spring(tuple(x0), 300.0))
            drv.step(16)
        core = drv.core
        small = x0 + np.array([1e-4, 0.0, 0.0])
        assert 300.0 * 1e-4 < FADE_MIN_STEP_N
        drv.set_field(GravityCompensation() + Spring(tuple(small), 300.0))
        drv.step(1)
        want = core.field.force(core.x.tolist(), core.xd.tolist(), core.t)
        # the tick rendered the new field at the reading it took (no fade term left)
        assert core._fade is None or core.t_switch < core.t - 0.1
        assert core._f_out == pytest.approx(want, abs=1e-9)
        big = x0 + np.array([0.02, 0.0, 0.0])
        drv.set_field(GravityCompensation() + Spring(tuple(big), 300.0))
        drv.step(1)
        assert core._fade is not None
        new = core.field.force(core.x.tolist(), core.xd.tolist(), core.t)
        assert abs(core._f_out[0]) < 0.1 * abs(new[0])  # still the old field's ~0 N


CASES = [(path, plane, speed) for path in ("line", "circle", "square")
         for plane in ("xy", "yz") for speed in (1.0, 2.0)]


@pytest.mark.parametrize("path, plane, speed", CASES)
def test_every_path_tracks_within_the_papers_errors(path, plane, speed):
    """Each path in both planes at the largest size ≤ 40 cm that fits rehab3d's
    workspace (36 cm in YZ), at the paper's speed (32 s for 40 cm, scaled with the size)
    and at twice it: joint 2 within 0.48°, joint 3 within 0.22° (seed 000), completed in
    its period to the tick."""
    size = 0.40 if plane == "xy" else 0.36
    period = 32.0 * size / 0.40 / speed
    out, r = run_headless_passive(PassiveParams(path=path, plane=plane, size_m=size,
                                                period_s=period), "rehab3d", "healthy")
    assert r.completion_time_s == pytest.approx(period, abs=1.5e-3)
    j = r.max_joint_error_deg
    assert j[1] < PAPER_J2_DEG and j[2] < PAPER_J3_DEG, j
