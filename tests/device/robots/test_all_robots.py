"""What every robot model owes the servo loop, checked on all three."""

from __future__ import annotations

import numpy as np
import pytest

from device.robots import KNOWN_ROBOTS, load_robot


@pytest.fixture(scope="module", params=KNOWN_ROBOTS)
def robot(request):
    return load_robot(request.param)


def test_jacobian_equals_finite_differences_of_fk(robot):
    rng = np.random.default_rng(5)
    h = 1e-6
    for _ in range(30):
        q = rng.uniform(robot.q_lower, robot.q_upper)
        fd = np.column_stack([(robot.fk(q + h * d) - robot.fk(q - h * d)) / (2 * h)
                              for d in np.eye(robot.nv)])
        np.testing.assert_allclose(robot.jacobian(q), fd, atol=1e-6)


def test_hand_motion_is_the_kinematics_at_every_state_and_the_arm_models_too(robot):
    """`hand_motion` hands back its last answer for the same (q, v): it must be the fresh
    one at every state, whatever came before (the same q with another v, the same v with
    another q, a -0.0 for a 0.0), and bit for bit what the arm model (`SimBackend`'s)
    computes, since the simulated plant takes the servo's answer for its own."""
    import pinocchio as pin

    rng = np.random.default_rng(11)
    fid = robot.model_arm.getFrameId(robot.spec.handle_frame)
    data = robot.model_arm.createData()
    q = rng.uniform(robot.q_lower, robot.q_upper)
    v = rng.normal(0.0, 1.0, robot.nv)
    states = [(q, v), (q, v), (q, 2.0 * v), (q + 0.1, 2.0 * v), (q + 0.1, 2.0 * v)]
    states += [(rng.uniform(robot.q_lower, robot.q_upper), rng.normal(0.0, 1.0, robot.nv))
               for _ in range(50)]
    states += [(np.zeros(robot.nv), np.zeros(robot.nv)), (-np.zeros(robot.nv),
                                                           np.zeros(robot.nv))]
    for qs, vs in states:
        x, J, xd = robot.hand_motion(qs, vs)
        J6 = pin.computeFrameJacobian(robot.model_arm, data, qs, fid, pin.LOCAL_WORLD_ALIGNED)
        assert np.array_equal(J, J6[:3])
        assert np.array_equal(x, data.oMf[fid].translation)
        assert np.array_equal(xd, J6[:3] @ vs)


def test_contract_shapes_and_limits(robot):
    assert robot.nq == robot.nv == robot.q_lower.shape[0]
    assert np.all(robot.q_lower < robot.q_upper)
    assert np.all(robot.hard_lower < robot.q_lower) and np.all(robot.hard_upper > robot.q_upper)
    assert robot.within_limits(robot.q_home)
    assert np.all(robot.tau_max > 0)
    assert robot.gravity(robot.q_home).shape == (robot.nv,)
    # the holding torque of device and arm at home fits the drives with margin to move
    assert np.all(np.abs(robot.gravity_with_arm(robot.q_home)) < 0.8 * robot.tau_max)


def test_skeleton_ends_at_the_handle(robot):
    pts = robot.skeleton(robot.q_home)
    assert pts.shape == (robot.model.njoints, 3)
    assert np.allclose(pts[-1], robot.fk(robot.q_home))


@pytest.mark.parametrize("name", KNOWN_ROBOTS)
def test_workspace_box_is_reachable_inside_the_joint_limits(name: str) -> None:
    """Every point of the nominal workspace's 3×3×3 grid (corners, edge and face centres)
    has an IK solution at least 3° inside the joint limits, so the games' layouts, which
    live in this box, are reachable with each robot."""
    import itertools

    rob = load_robot(name)
    lo, hi = rob.workspace_box()
    assert np.all(hi - lo >= 0.15)  # at least 15 cm on every axis
    for u in itertools.product((0.0, 0.5, 1.0), repeat=3):
        p = lo + np.array(u) * (hi - lo)
        q = rob.ik(p)
        assert np.allclose(rob.fk(q), p, atol=1e-5)
        assert rob.within_limits(q, margin=np.radians(3.0)), (name, u)
