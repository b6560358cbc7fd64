"""Passivity of what the device renders: the stiffness bound at a posture, the summed-
stiffness scale in the tick, and the passivity observer/controller (`device.passivity`).

The physics numbers: a sampled wall of stiffness K on a device with damping b is passive
when b > K·T/2 (Colgate & Schenkel). A wall whose normal is the base joint's tangential
direction at the handle moves that joint alone (its Jacobian column; the other two joints
of rehab3d move the handle in the vertical plane through the base axis), so its joint
stiffness is K·r² against the joint's damping B₁, r the handle's distance from the axis:
the wall grows exactly when K > 2·B₁/(T·r²), and the energy of a contact oscillation
changes at the rate σ_H = (K·r²·T/2 − B₁)/I₁ (I₁ the joint's inertia; the amplitude at
σ_H/2), to first order in ω·T ≈ 0.03.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from device import servo
from device.backend import Backend, HumanInput, Sensors
from device.fields import (
    BoxWall,
    Channel,
    ConstantForce,
    Damper,
    ErrorAugmentation,
    FieldSet,
    GravityCompensation,
    PlaneWall,
    Spring,
    Zero,
)
from device.passivity import (
    ENERGY_TANK_J,
    STIFFNESS_MARGIN,
    alpha_max_nms_per_rad,
    cartesian_damping_min,
    control_damping,
    handle_mobility,
    lambda_max_sym3,
    observe_energy,
    passivity_bound_n_per_m,
    stiffness_scale,
    stiffness_scale_at,
)
from device.robots import load_robot
from device.servo import PASSIVITY_EPISODE_QUIET_S, LockstepDriver, ServoCore
from device.sim import SimBackend
from device.state import Reason

T = 1e-3
#: rehab3d's workspace corner (rehab3d.WORKSPACE_BOX: x −0.29, y 0.88, z −0.18 m), where the
#: passivity bound is lowest over the box's corners
EDGE_M = np.array([-0.29, 0.88, -0.18])
Z = (0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def rehab3d():
    return load_robot("rehab3d")


# --------------------------------------------------------------------- the bound
sym3 = st.tuples(*[st.floats(-10.0, 10.0, allow_nan=False) for _ in range(6)])


@given(sym3)
@settings(max_examples=300, deadline=None)
def test_lambda_max_sym3_is_the_largest_eigenvalue(a):
    a00, a01, a02, a11, a12, a22 = a
    m = np.array([[a00, a01, a02], [a01, a11, a12], [a02, a12, a22]])
    expected = np.linalg.eigvalsh(m).max()
    # O(√ε)·‖A‖ where eigenvalues coincide (acos is steep at ±1)
    tol = 1e-7 * max(1.0, float(np.linalg.norm(m)))
    assert lambda_max_sym3(*a) == pytest.approx(expected, abs=tol)


def test_lambda_max_sym3_diagonal_and_repeated_eigenvalues():
    assert lambda_max_sym3(1.0, 0.0, 0.0, 3.0, 0.0, 2.0) == 3.0  # diagonal: no cubic
    assert lambda_max_sym3(2.0, 0.0, 0.0, 2.0, 0.0, 2.0) == 2.0
    # eigenvalues 1, 1, 4 (J = all-ones + identity)
    assert lambda_max_sym3(2.0, 1.0, 1.0, 2.0, 1.0, 2.0) == pytest.approx(4.0, abs=1e-12)
    # eigenvalues 4, 4, 1
    v = np.array([1.0, 1.0, 1.0]) / math.sqrt(3)
    m = 4 * np.eye(3) - 3 * np.outer(v, v)
    assert lambda_max_sym3(m[0, 0], m[0, 1], m[0, 2], m[1, 1], m[1, 2], m[2, 2]) == \
        pytest.approx(4.0, abs=1e-12)


@given(st.integers(0, 2**31 - 1), st.sampled_from([3, 5]))
@settings(max_examples=100, deadline=None)
def test_cartesian_damping_is_the_inverse_formula_without_the_inverse(seed, nv):
    rng = np.random.default_rng(seed)
    J = rng.normal(0.0, 0.5, (3, nv))
    b = rng.uniform(0.1, 2.0, nv)
    b_c = np.linalg.inv(J @ np.diag(1.0 / b) @ J.T)  # the Cartesian damping matrix
    expected = np.linalg.eigvalsh(0.5 * (b_c + b_c.T)).min()
    assert cartesian_damping_min(J, 1.0 / b) == pytest.approx(expected, rel=1e-7)


def test_damping_at_a_singular_jacobian_is_finite_and_zero_jacobian_is_infinite():
    J = np.array([[0.5, 0.2, 0.0], [0.0, 0.0, 0.0], [0.1, 0.4, 0.3]])  # rank 2
    b = cartesian_damping_min(J, np.ones(3))
    assert 0.0 < b < math.inf
    assert b == pytest.approx(1.0 / np.linalg.eigvalsh(J @ J.T).max())
    assert cartesian_damping_min(np.zeros((3, 3)), np.ones(3)) == math.inf
    assert passivity_bound_n_per_m(np.zeros((3, 3)), np.ones(3), T) == math.inf


def test_bound_of_decoupled_joints_is_colgate_schenkel_per_joint():
    # each joint moves one handle axis with lever l_k: b_k/l_k² at the handle, the least
    # of them bounds K: b > K·T/2
    lever, b = np.array([0.5, 0.8, 0.3]), np.array([0.5, 0.5, 0.2])
    bound = passivity_bound_n_per_m(np.diag(lever), 1.0 / b, T)
    assert bound == pytest.approx(2.0 * min(b / lever**2) / T, rel=1e-12)


@pytest.mark.parametrize("name, bound_home, limit", [
    ("rehab3d", 1676.9, 1500.0), ("exo5", 4403.6, 3900.0), ("wrex5", 1422.5, 1200.0)])
def test_bound_at_home_is_what_the_refusal_limit_was_made_from(name, bound_home, limit):
    robot = load_robot(name)
    assert robot.passivity_bound_n_per_m(robot.q_home) == pytest.approx(bound_home, abs=0.1)
    assert robot.max_stiffness_n_per_m == limit  # floor(0.9 × bound, 100 N/m): unchanged


def test_the_bound_at_rehab3ds_workspace_edge_is_below_what_a_field_may_ask(rehab3d):
    q = rehab3d.ik(EDGE_M, rehab3d.q_home)
    bound = rehab3d.passivity_bound_n_per_m(q)
    assert bound == pytest.approx(903.1, abs=0.1)  # the "about 0.9 kN/m"
    assert STIFFNESS_MARGIN * bound < rehab3d.max_stiffness_n_per_m


@pytest.mark.parametrize("name", ["rehab3d", "exo5", "wrex5"])
def test_the_floor_is_below_the_bound_at_every_posture(name):
    """The servo skips the posture's bound for sums under 0.9 × the floor: the floor must
    hold everywhere in the joint range (and beyond it: it bounds every posture)."""
    robot = load_robot(name)
    floor = robot.passivity_bound_floor_n_per_m(T)
    assert 300.0 < floor < robot.passivity_bound_n_per_m(robot.q_home)
    rng = np.random.default_rng(1)
    span = robot.q_upper - robot.q_lower
    for _ in range(300):
        q = rng.uniform(robot.q_lower - 0.5 * span, robot.q_upper + 0.5 * span)
        assert robot.passivity_bound_n_per_m(q, T) >= floor


def test_stiffness_scale_rules():
    assert stiffness_scale(0.0, 1000.0) == 1.0
    assert stiffness_scale(900.0, 1000.0) == 1.0  # at 0.9 × the bound: not scaled
    assert stiffness_scale(1800.0, 1000.0) == pytest.approx(0.5)
    assert stiffness_scale(1800.0, math.inf) == 1.0
    assert stiffness_scale(1800.0, math.nan) == 0.0  # unknown bound: nothing stiff
    assert stiffness_scale(1800.0, 0.0) == 0.0


@given(st.integers(0, 2**31 - 1), st.floats(1.0, 20000.0))
@settings(max_examples=200, deadline=None)
def test_the_tick_s_scale_is_the_scale_of_the_bound(seed, k_sum):
    rng = np.random.default_rng(seed)
    J = rng.normal(0.0, 0.5, (3, 3))
    inv_b = 1.0 / rng.uniform(0.1, 2.0, 3)
    expected = stiffness_scale(k_sum, passivity_bound_n_per_m(J, inv_b, T))
    got = stiffness_scale_at(J.tolist(), inv_b.tolist(), T, k_sum)
    assert got == pytest.approx(expected, rel=1e-9)
    assert got * k_sum <= STIFFNESS_MARGIN * passivity_bound_n_per_m(J, inv_b, T) * (1 + 1e-9)
    a = handle_mobility(J.tolist(), inv_b.tolist())
    full = (J * inv_b) @ J.T
    assert a == pytest.approx((full[0, 0], full[0, 1], full[0, 2], full[1, 1], full[1, 2],
                               full[2, 2]), rel=1e-12, abs=1e-15)


# ------------------------------------------------------------- field stiffness
def test_active_stiffness_of_each_field():
    wall = PlaneWall((0, 0, 0), (0, 0, 1), 800.0, 5.0)
    assert wall.active_stiffness_n_per_m((0, 0, -0.001), 0.0) == 800.0  # in contact
    assert wall.active_stiffness_n_per_m((0, 0, 0.001), 0.0) == 0.0
    box = BoxWall((-0.1, -0.1, -0.1), (0.1, 0.1, 0.1), 600.0)
    assert box.active_stiffness_n_per_m((0, 0, 0), 0.0) == 0.0
    assert box.active_stiffness_n_per_m((0.11, 0.12, 0), 0.0) == 600.0  # a corner: still k
    spring = Spring((0, 0, 0), 300.0, dead_band_m=0.01)
    assert spring.active_stiffness_n_per_m((0.009, 0, 0), 0.0) == 0.0
    assert spring.active_stiffness_n_per_m((0.011, 0, 0), 0.0) == 300.0
    moving = Spring((0, 0, 0), 300.0, target_velocity=(0.1, 0, 0), dead_band_m=0.01,
                    move_duration_s=1.0)
    assert moving.active_stiffness_n_per_m((0.1, 0, 0), 1.0) == 0.0  # the target got there
    assert moving.active_stiffness_n_per_m((0.1, 0, 0), 0.0) == 300.0
    assert Spring((0, 0, 0), 300.0).active_stiffness_n_per_m((0, 0, 0), 0.0) == 300.0
    ch = Channel((0, 0, 0), (1, 0, 0), 400.0, half_width_m=0.01)
    assert ch.active_stiffness_n_per_m((0.5, 0.009, 0), 0.0) == 0.0
    assert ch.active_stiffness_n_per_m((0.5, 0.011, 0), 0.0) == 400.0
    ea = ErrorAugmentation((0, 0, 0), (1, 0, 0), 100.0, 3.5, dead_band_m=0.005)
    assert ea.active_stiffness_n_per_m((0.5, 0.004, 0), 0.0) == 0.0
    assert ea.active_stiffness_n_per_m((0.5, 0.1, 0), 0.0) == 100.0  # |gain|
    for f in (Zero(), Damper(10.0), ConstantForce((1, 2, 3)), GravityCompensation()):
        assert f.active_stiffness_n_per_m((0.3, 0.2, 0.1), 0.0) == 0.0
        assert not f.stiff
    fs = wall + box + spring + ch + Damper(5.0) + GravityCompensation()
    assert fs.active_stiffness_n_per_m((0.5, 0.5, -0.001), 0.0) == 800 + 600 + 300 + 400


points = st.tuples(*[st.floats(-0.15, 0.15) for _ in range(3)])


@given(points)
@settings(max_examples=200, deadline=None)
def test_reported_stiffness_bounds_the_force_gradient(x):
    """The spectral norm of ∂F/∂x (central differences, v = 0) never exceeds what each
    field reports, so the sum the servo checks bounds the set's stiffness everywhere."""
    fields = (Spring((0.01, 0.0, 0.02), 300.0, dead_band_m=0.01, max_force_n=10.0),
              PlaneWall((0, 0, 0.0), (0.3, 0.1, 1.0), 800.0),
              BoxWall((-0.1, -0.1, -0.1), (0.1, 0.1, 0.1), 600.0),
              Channel((-0.1, 0.0, 0.0), (0.1, 0.05, 0.0), 400.0, half_width_m=0.01,
                      max_force_n=8.0),
              ErrorAugmentation((-0.1, 0.0, 0.0), (0.1, 0.0, 0.05), 100.0, 3.5, 0.005, 0.04))
    h = 1e-7
    for f in fields:
        grad = np.empty((3, 3))
        for j in range(3):
            xp, xm = list(x), list(x)
            xp[j] += h
            xm[j] -= h
            if (f.active_stiffness_n_per_m(tuple(xp), 0.0)
                    != f.active_stiffness_n_per_m(tuple(xm), 0.0)):
                break  # straddles a contact surface: the gradient is not defined there
            grad[:, j] = (np.array(f.force(tuple(xp), Z, 0.0))
                          - np.array(f.force(tuple(xm), Z, 0.0))) / (2 * h)
        else:
            norm = np.linalg.svd(grad, compute_uv=False).max()
            assert norm <= f.active_stiffness_n_per_m(x, 0.0) * (1 + 1e-5) + 1e-3


def test_force_scaled_scales_the_stiff_fields_only_and_one_is_force_bit_for_bit():
    fs = (Spring((0.05, 0, 0), 300.0, 10.0) + PlaneWall((0, 0, 0.01), (0, 0, 1), 800.0, 5.0)
          + Damper(7.0) + ConstantForce((0.0, 0.0, -4.9)) + GravityCompensation())
    x, v = (0.0, 0.01, 0.0), (0.1, -0.2, 0.05)
    assert fs.force_scaled(x, v, 0.0, 1.0) == fs.force(x, v, 0.0)
    s = 0.6
    stiff = np.array(Spring((0.05, 0, 0), 300.0, 10.0).force(x, v, 0.0)) + np.array(
        PlaneWall((0, 0, 0.01), (0, 0, 1), 800.0, 5.0).force(x, v, 0.0))
    other = np.array(Damper(7.0).force(x, v, 0.0)) + np.array([0.0, 0.0, -4.9])
    assert fs.force_scaled(x, v, 0.0, s) == pytest.approx(tuple(s * stiff + other), abs=1e-12)


# ------------------------------------------------------- observer and controller
def test_observer_sees_the_zero_order_hold_leak_of_a_sampled_spring():
    """τ_law = −k·q held over the step: the drive does −k·q₀·Δq, the continuous spring
    −k·(q₀ + q₁)/2·Δq; the difference −½kΔq² is generated, bΔq²/T is dissipated."""
    k, b, q0, dq = 2000.0, 0.5, 0.01, 2e-4
    e = observe_energy(0.0, [-k * q0], [-k * (q0 + dq)], [-k * q0], [q0], [q0 + dq], [b], T,
                       math.inf)
    assert e == pytest.approx(-0.5 * k * dq * dq + b * dq * dq / T, rel=1e-9)
    assert e < 0.0  # k·T/2 = 1 N·m·s/rad > b: generated
    e = observe_energy(0.0, [-k * q0], [-k * (q0 + dq)], [-k * q0], [q0], [q0 + dq], [1.5], T,
                       math.inf)
    assert e > 0.0  # b > k·T/2: passive


def test_observer_signs_constant_law_zero_motion_and_the_tank():
    # a constant torque (a weight) does on the step what its continuous law does: no leak
    assert observe_energy(0.0, [3.0, -2.0], [3.0, -2.0], [3.0, -2.0], [0.0, 0.0],
                          [1e-3, 2e-3], [0.0, 0.0], T, math.inf) == 0.0
    # held above the law along the motion: the drive injected more than the law asks
    assert observe_energy(0.0, [1.0], [1.0], [1.5], [0.0], [1e-3], [0.0], T, math.inf) == \
        pytest.approx(-0.5e-3)
    # held above the law against the motion: absorbed
    assert observe_energy(0.0, [1.0], [1.0], [1.5], [0.0], [-1e-3], [0.0], T, math.inf) == \
        pytest.approx(0.5e-3)
    # no motion, no energy, whatever the torques
    assert observe_energy(0.2, [5.0, 1.0], [-7.0, 2.0], [9.0, 3.0], [0.3, -0.1], [0.3, -0.1],
                          [1.0, 1.0], T, math.inf) == 0.2
    # friction only: a positive credit, capped by the tank
    assert observe_energy(0.0, [0.0], [0.0], [0.0], [0.0], [1e-3], [0.5], T, math.inf) == \
        pytest.approx(0.5e-3)
    assert observe_energy(ENERGY_TANK_J, [0.0], [0.0], [0.0], [0.0], [1e-2], [0.5], T) == \
        ENERGY_TANK_J
    with pytest.raises(ValueError):
        observe_energy(0.0, [0.0, 0.0], [0.0], [0.0], [0.0], [0.0], [0.5], T)  # lengths


def test_controller_damping_formula_cap_and_rest():
    v = [0.3, -0.4]  # |v|² = 0.25
    assert control_damping(0.0, v, T, 10.0) == 0.0
    assert control_damping(1e-3, v, T, 10.0) == 0.0
    assert control_damping(-1e-4, [0.0, 0.0], T, 10.0) == 0.0  # at rest: nothing to damp
    assert control_damping(-1e-4, v, T, 10.0) == pytest.approx(1e-4 / (T * 0.25))
    assert control_damping(-1.0, v, T, 10.0) == 10.0  # capped


def test_the_controller_s_damping_brings_the_energy_back_to_zero_in_one_period():
    e, v = -2e-4, [0.2, 0.1, -0.3]
    alpha = control_damping(e, v, T, math.inf)
    # the law is zero; the drives hold −α·v while the joints move v·T
    held = [-alpha * x for x in v]
    q1 = [x * T for x in v]
    e1 = observe_energy(e, [0.0] * 3, [0.0] * 3, held, [0.0] * 3, q1, [0.0] * 3, T, math.inf)
    assert e1 == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("name", ["rehab3d", "exo5", "wrex5"])
def test_alpha_max_removes_at_most_half_of_any_velocity_per_period(name):
    robot = load_robot(name)
    a_max = alpha_max_nms_per_rad(robot.spec.armature, T)
    assert a_max == pytest.approx(0.5 * min(robot.spec.armature) / T)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(robot.q_lower, robot.q_upper)
        M = pin.crba(robot.model_arm, robot.data_arm, q)
        M = 0.5 * (M + M.T)
        # a held damper α·I for T changes v by −T·α·M⁻¹v: at most half of it
        assert T * a_max * np.linalg.eigvalsh(np.linalg.inv(M)).max() <= 0.5 + 1e-12
    with pytest.raises(ValueError, match="armature"):
        alpha_max_nms_per_rad([0.0, 1.0], T)


def _one_dof(k, b, m, steps, control, x0=0.01, tank=ENERGY_TANK_J):
    """A mass m [kg] with damping b [N·s/m] under a spring k [N/m] sampled at T and held
    (exact discretisation of the plant), with the observer (and the controller). Returns
    the mechanical energy ½mv² + ½kx² per step and the observer's energy."""
    from scipy.linalg import expm

    # ẋ = A·x + B·u with u held over T: [x; u] evolves by expm([[A, B], [0, 0]]·T)
    ac = np.array([[0.0, 1.0], [0.0, -b / m]])
    bc = np.array([[0.0], [1.0 / m]])
    big = expm(np.block([[ac, bc], [np.zeros((1, 3))]]) * T)
    phi, gam = big[:2, :2], big[:2, 2]
    x = np.array([x0, 0.0])
    e, law_p, held_p, xp, hs, es = min(ENERGY_TANK_J, tank), None, None, x0, [], []
    # the servo's rule (the mass as the armature); an unbounded α would itself go unstable
    # where the velocity crosses zero (α·T/m > 2)
    a_max = alpha_max_nms_per_rad([m], T)
    for _ in range(steps):
        law = -k * x[0]
        if law_p is not None:
            e = observe_energy(e, [law_p], [law], [held_p], [xp], [x[0]], [b], T, tank)
        alpha = control_damping(e, [x[1]], T, a_max) if control else 0.0
        held = law - alpha * x[1]
        hs.append(0.5 * m * x[1] ** 2 + 0.5 * k * x[0] ** 2)
        es.append(e)
        law_p, held_p, xp = law, held, x[0]
        x = phi @ x + gam * held
    return np.array(hs), np.array(es)


def test_one_dof_wall_above_the_bound_grows_and_the_controller_holds_its_energy():
    m, b = 2.0, 0.5
    k = 3.0 * 2.0 * b / T  # three times Colgate & Schenkel's bound
    h_open, e_open = _one_dof(k, b, m, 20000, control=False)
    h_pc, e_pc = _one_dof(k, b, m, 20000, control=True)
    # the energy grows at (k·T/2 − b)/m without the controller (first order in ωT)
    rate = np.log(h_open[-2000:].max() / h_open[:2000].max()) / (18000 * T)
    assert rate == pytest.approx((k * T / 2 - b) / m, rel=0.1)
    assert e_open[-1] < 0.0  # the observer saw it
    # with the controller the oscillation gains at most what the tank held, plus the one
    # period's leak the controller can only answer in the next period (E dips by that)
    gain = h_pc - h_pc[0]
    assert gain.max() <= ENERGY_TANK_J - e_pc.min() + 1e-12
    v_max2 = 2.0 * h_pc.max() / m
    one_period_leak = (k * T / 2 - b) * v_max2 * T  # (kT/2 − b)·v²·T
    assert -1.1 * one_period_leak < e_pc.min() < 0.0
    assert gain[-2000:].max() < 0.5 * (h_open[-2000:].max() - h_open[0])


def test_observer_accounts_for_the_energy_the_oscillation_gains():
    """Without the tank's ceiling, E₀ − E_n bounds the mechanical energy gained (the
    friction credit ΔqᵀBΔq/T never exceeds what friction dissipated) and is within the
    Cauchy–Schwarz slack of it."""
    m, b = 2.0, 0.5
    for k in (0.5 * 2 * b / T, 3.0 * 2 * b / T):
        h, e = _one_dof(k, b, m, 5000, control=False, tank=math.inf)
        gained, observed = h - h[0], e[0] - e
        assert np.all(gained <= observed + 1e-12)
        slack = observed - gained
        # the slack per period is T·Var(v) over the period, ~(ωT)²/12 ≈ 1e-4 of what
        # friction dissipated (b·⟨v²⟩·t = (b/m)·H·t for an oscillation)
        assert slack[-1] <= 1e-3 * (b / m) * h.max() * (len(h) * T)


def test_one_dof_wall_below_the_bound_is_left_alone():
    m, b = 2.0, 0.5
    k = 0.9 * 2.0 * b / T
    h, e = _one_dof(k, b, m, 10000, control=True)
    assert e.min() > 0.0  # the tank never empties: the controller never acts
    assert h[-1] < h[0]  # friction wins: the oscillation decays


# ------------------------------------------ (a) a wall stable at home, growing at the edge
def _tangential(x):
    r = math.hypot(x[0], x[1])
    return np.array([-x[1] / r, x[0] / r, 0.0]), r


def _contact(robot, q0, scaling: bool, control: bool, seconds: float = 4.0,
             k: float = 1500.0):
    """A virtual hand presses a 1500 N/m wall (no virtual damping, no Coulomb friction:
    only the joints' viscous damping dissipates) whose normal is the base joint's
    tangential direction at the handle: 10 N settled with a damper, then undamped, then
    the hand presses 15 N (a step that starts a contact oscillation). Returns the
    penetration and the energy KE + ½·s·K·d² − 15 N·d per tick from the step on, the
    mean stiffness scale, the observer's energy at the step and its least after it, and
    the driver."""
    sim = SimBackend(robot, seed=0, q0=q0)
    sim.coulomb[:] = 0.0
    d = LockstepDriver(sim).open()
    d.core.passivity_scaling = scaling
    d.core.passivity_control = control
    x0 = robot.fk(q0)
    n, _ = _tangential(x0)
    wall = PlaneWall(x0, n, k, 0.0)
    d.set_human(HumanInput(force_n=-10.0 * n))
    d.set_field(GravityCompensation() + wall + Damper(40.0))

    def steps(count):
        for i in range(count):
            if i % 16 == 0:
                d.keepalive()
            d.step(1)

    steps(1000)
    d.set_field(GravityCompensation() + wall)
    steps(250)
    e_step = d.core.passivity_energy_j
    d.set_human(HumanInput(force_n=-15.0 * n))
    ticks = int(round(seconds / T))
    qs, vs, ss = np.empty((ticks, 3)), np.empty((ticks, 3)), np.empty(ticks)
    e_min = e_step
    for i in range(ticks):
        if i % 16 == 0:
            d.keepalive()
        d.step(1)
        qs[i], vs[i], ss[i] = d.core.q, d.core.v, d.core.stiffness_scale
        e_min = min(e_min, d.core.passivity_energy_j)
    pen = np.array([(x0 - robot.fk(q)) @ n for q in qs])
    ke = np.array([0.5 * v @ pin.crba(robot.model_arm, robot.data_arm, q) @ v
                   for q, v in zip(qs, vs, strict=True)])
    energy = ke + 0.5 * ss * k * np.maximum(pen, 0.0) ** 2 - 15.0 * pen
    return pen, energy, float(ss.mean()), (e_step, e_min), d


def _amplitude_rate(pen, seconds):
    """The log-slope [1/s] of the contact oscillation's peak-to-peak per second."""
    amp = [np.ptp(pen[i * 1000:(i + 1) * 1000]) for i in range(int(seconds))]
    return float(np.polyfit(np.arange(len(amp)), np.log(amp), 1)[0])


def _predicted_rate(robot, q, k_eff):
    """σ_H/2 = (K·r²·T/2 − B₁)/(2·I₁): the amplitude's rate for the tangential wall."""
    _, r = _tangential(robot.fk(q))
    i1 = pin.crba(robot.model_arm, robot.data_arm, q)[0, 0]
    return (k_eff * r * r * T / 2 - robot.viscous[0]) / (2 * i1)


@pytest.mark.timeout(600)
def test_a_wall_stable_at_home_grows_at_the_edge_and_the_checks_make_it_decay(rehab3d):
    robot = rehab3d
    q_edge = robot.ik(EDGE_M, robot.q_home)
    b1 = robot.viscous[0]
    k = 1500.0  # accepted: the refusal limit (0.9 × the bound at home)
    assert k <= robot.max_stiffness_n_per_m
    k_thr = {}
    for label, q in (("home", robot.q_home), ("edge", q_edge)):
        _, r = _tangential(robot.fk(q))
        k_thr[label] = 2.0 * b1 / (T * r * r)  # B₁ > K·r²·T/2
    assert k_thr["home"] > k > k_thr["edge"]  # 2163 > 1500 > 1164 N/m
    # the worst-direction bound the servo uses is below this wall's own threshold
    assert robot.passivity_bound_n_per_m(q_edge) < k_thr["edge"]
    seconds = 4.0
    tol = 0.25  # the rates are first order in ωT ≈ 0.03; the scale follows the posture

    # without the new checks (the behaviour before): decays at home, grows at the edge
    pen, _, _, _, d = _contact(robot, robot.q_home, False, False, seconds)
    rate = _amplitude_rate(pen, seconds)
    assert rate == pytest.approx(_predicted_rate(robot, robot.q_home, k), rel=tol)
    assert rate < 0.0 and pen.min() > 0.0  # stayed in contact
    pen, energy, _, _, _ = _contact(robot, q_edge, False, False, seconds)
    rate = _amplitude_rate(pen, seconds)
    assert rate == pytest.approx(_predicted_rate(robot, q_edge, k), rel=tol)
    assert rate > 0.0 and pen.min() > 0.0
    assert energy[-1000:].max() - energy[0] > 2.0 * ENERGY_TANK_J  # it gained energy

    # with them: the summed stiffness is scaled to 0.9 × the bound there, and it decays
    pen, energy, s_mean, _, d = _contact(robot, q_edge, True, True, seconds)
    k_eff = s_mean * k
    assert k_eff == pytest.approx(STIFFNESS_MARGIN * robot.passivity_bound_n_per_m(q_edge),
                                  rel=0.02)
    rate = _amplitude_rate(pen, seconds)
    assert rate == pytest.approx(_predicted_rate(robot, q_edge, k_eff), rel=tol)
    assert rate < 0.0
    # never above the energy it started with (1e-5 J: 1 % of the tank, the energy terms'
    # O(ωT) sampling error)
    assert energy.max() <= energy[0] + 1e-5
    hand = d.read()
    assert hand.status == "ok" and not hand.holding
    assert [e.reason for e in hand.events] == [Reason.STIFFNESS_SCALED]  # once
    assert d.core.passivity_alpha == 0.0  # passive: the observer has nothing to do

    # the observer and controller alone (no scaling) hold the oscillation's energy to
    # what the tank held when the hand pressed harder
    pen, energy, _, (e_step, e_min), d = _contact(robot, q_edge, False, True, seconds)
    assert 0.0 < e_step <= ENERGY_TANK_J
    # E₀ − E_min bounds the energy gained (the observer's accounting; E dips below 0 by at
    # most one period's leak before the damping answers); 1 % of the tank: the energy
    # terms' O(ωT) sampling error
    assert -0.01 * ENERGY_TANK_J < e_min < 0.0
    assert energy.max() - energy[0] <= e_step - e_min + 0.01 * ENERGY_TANK_J
    assert _amplitude_rate(pen, seconds) < 0.25 * _predicted_rate(robot, q_edge, k)
    hand = d.read()
    assert hand.status == "ok" and not hand.holding
    assert [e.reason for e in hand.events] == [Reason.PASSIVITY_DAMPING]


# ------------------------------ (b) a stack of fields each under its limit, over the bound
class FixedBackend(Backend):
    """One fixed reading (q, v); writes are kept."""

    plant_runs_between_ticks = False

    def __init__(self, robot, q, v=None) -> None:
        super().__init__(robot)
        self.sensors = Sensors(q=np.asarray(q, dtype=float).copy(),
                               v=np.zeros(robot.nv) if v is None else np.asarray(v, float),
                               force_n=np.zeros(3), grip=0.0, grip_force_n=0.0)
        self.written = None

    def _read(self) -> Sensors:
        return self.sensors

    def _write(self, tau, brake) -> None:
        self.written = (np.array(tau), brake)


def _stack(x):
    """A spring, a wall and a channel, each under rehab3d's 1500 N/m, all acting at x."""
    x = np.asarray(x, dtype=float)
    spring = Spring(x + [0.0, 0.01, 0.0], 600.0, 5.0)
    wall = PlaneWall(x + [0.0, 0.0, 0.005], (0.0, 0.0, 1.0), 600.0, 2.0)
    channel = Channel(x + [-0.1, 0.02, 0.0], x + [0.1, 0.02, 0.0], 600.0, 2.0)
    return spring, wall, channel


def test_a_stack_over_the_bound_is_scaled_not_refused_and_logged_once(rehab3d):
    robot = rehab3d
    q = robot.q_home
    x = robot.fk(q)
    spring, wall, channel = _stack(x)
    weight = ConstantForce((0.0, 0.0, -4.9))
    field = GravityCompensation() + spring + wall + channel + Damper(3.0) + weight
    k_sum = field.active_stiffness_n_per_m(tuple(x), 0.0)
    bound = robot.passivity_bound_n_per_m(q)
    assert k_sum == 1800.0 > STIFFNESS_MARGIN * bound  # 1800 > 1509 N/m
    backend = FixedBackend(robot, q, v=[0.01, -0.02, 0.015])
    core = ServoCore(backend.open())
    core.set_field(field, 0.0)  # accepted: each field is under its own limit
    t = 0.0
    for _ in range(400):  # past the fade-in
        t += T
        core.keepalive(t)
        core.tick(t)
    s = STIFFNESS_MARGIN * bound / k_sum
    assert core.stiffness_scale == pytest.approx(s, rel=1e-9)  # 0.84
    # the rendered torque: the stiff fields scaled, damper, weight and gravity as they are
    J = robot.jacobian(q)
    xl, vl = tuple(x), tuple(J @ backend.sensors.v)
    f_stiff = sum(np.array(f.force(xl, vl, t)) for f in (spring, wall, channel))
    f_other = np.array(Damper(3.0).force(xl, vl, t)) + np.array(weight.force_n)
    expected = J.T @ (s * f_stiff + f_other) + robot.gravity_with_arm(q)
    assert core.tau == pytest.approx(expected, rel=1e-9, abs=1e-12)
    assert backend.written[1] is False  # rendering, not braked
    hand = core.hand_state()
    assert hand.status == "ok" and not hand.holding
    events = [e for e in hand.events if e.reason is Reason.STIFFNESS_SCALED]
    assert len(events) == 1 and events[0].status.label == "ok"
    assert s <= events[0].detail < 1.0  # the scale when it began (during the fade-in)

    # the stiff fields are switched off: the scale rises back at the fade-in rate, never
    # a step up
    core.set_field(GravityCompensation() + Damper(3.0) + weight, t)
    scales = []
    for _ in range(300):
        t += T
        core.keepalive(t)
        core.tick(t)
        scales.append(core.stiffness_scale)
    steps = np.diff(scales)
    assert steps.max() <= T / core.config.fade_in_s + 1e-12
    assert scales[-1] == 1.0
    # a new episode after a quiet second logs again; within it, nothing more
    for _ in range(int(PASSIVITY_EPISODE_QUIET_S / T)):
        t += T
        core.keepalive(t)
        core.tick(t)
    core.set_field(field, t)
    for _ in range(400):
        t += T
        core.keepalive(t)
        core.tick(t)
    events = [e for e in core.hand_state().events if e.reason is Reason.STIFFNESS_SCALED]
    assert len(events) == 2


def test_the_same_stack_under_the_bound_is_not_scaled(rehab3d):
    robot = rehab3d
    x = robot.fk(robot.q_home)
    spring, wall, channel = _stack(x)
    backend = FixedBackend(robot, robot.q_home)
    core = ServoCore(backend.open())
    core.set_field(GravityCompensation() + spring + wall, 0.0)  # 1200 N/m < 1509
    for i in range(1, 300):
        core.keepalive(i * T)
        core.tick(i * T)
        assert core.stiffness_scale == 1.0
    assert not [e for e in core.hand_state().events if e.reason is Reason.STIFFNESS_SCALED]


def test_the_controller_s_damping_stays_within_the_torque_limits(rehab3d):
    robot = rehab3d
    backend = FixedBackend(robot, robot.q_home, v=[1.0, -1.0, 1.0])  # 0.84 m/s
    # drives weaker than the model (as hardware may be): gravity (0, 15.3, 5.6) N·m fits,
    # gravity plus the largest damping (10 N·m·s/rad × 1 rad/s) does not
    backend.torque_limits_nm = np.array([5.0, 20.0, 8.0])
    core = ServoCore(backend.open())
    core.set_field(GravityCompensation(), 0.0)
    for i in range(1, 300):
        core.keepalive(i * T)
        core.tick(i * T)
    core.passivity_energy_j = -10.0  # an empty tank: the controller's largest damping
    core.keepalive(300 * T)
    core.tick(300 * T)
    assert core.passivity_alpha == core.alpha_max  # 10 N·m·s/rad, capped
    assert np.all(np.abs(core.tau) <= backend.torque_limits_nm * (1 + 1e-12))
    assert np.abs(core.tau).max() > 0.99 * 5.0  # it was fitted, not dropped
    g = robot.gravity_with_arm(robot.q_home)
    # the damping opposes the joints' motion (fitted, direction kept)
    assert np.all(np.sign(core.tau - g) == -np.sign(backend.sensors.v))
    events = [e for e in core.hand_state().events if e.reason is Reason.PASSIVITY_DAMPING]
    assert len(events) == 1 and events[0].detail == -10.0


class LocalGainsBackend(FixedBackend):
    """A fixed-reading backend whose joints close a local loop (AK motors in MIT mode)."""

    supports_local_gains = True

    def _write_local(self, tau, kp, kd) -> None:
        self.written = (np.array(tau), False)


@pytest.mark.parametrize("local", [False, True])
def test_the_observer_credits_the_joints_own_loops_with_their_share(local):
    """A local spring turned by the base joint alone at constant speed, on a rehab3d with
    a tenth of its friction (so that the sampled spring leaks: ½·k·r²·Δq² > b·Δq²/T).
    Rendered by the servo alone the observer sees the leak; with the joints' own loops
    (kp = k·(JᵀJ)₁₁ = k·r², rendered between ticks) that share did no zero-order-hold
    work, and the observer sees none."""
    robot = load_robot("rehab3d")
    robot.viscous[:] = 0.05
    q0 = robot.q_home.copy()
    backend = (LocalGainsBackend if local else FixedBackend)(robot, q0)
    core = ServoCore(backend.open())
    core.passivity_scaling = False  # this robot's bound is a tenth: keep the spring whole
    k = 1200.0
    core.set_field(GravityCompensation() + Spring(robot.fk(q0), k, 0.0, local=True), 0.0)
    t = 0.0
    for _ in range(300):  # past the fade-in, at rest
        t += T
        core.keepalive(t)
        core.tick(t)
    assert (core.local_gains is not None) == local
    omega, r = 0.2, _tangential(robot.fk(q0))[1]
    dq = omega * T
    e0 = core.passivity_energy_j
    energies = []
    for i in range(1, 60):
        backend.sensors.q = q0 + np.array([dq * i, 0.0, 0.0])
        backend.sensors.v = np.array([omega, 0.0, 0.0])
        t += T
        core.keepalive(t)
        core.tick(t)
        energies.append(core.passivity_energy_j)
    per_tick = (0.5 * k * r * r - 0.05 / T) * dq * dq  # leak − friction credit, > 0
    if local:
        assert energies[-1] == e0 and core.passivity_alpha == 0.0  # full: nothing leaked
    else:
        # the first period moves from rest: the law there is still the resting one
        drained = e0 - np.array(energies)
        assert np.diff(drained[1:]) == pytest.approx(per_tick, rel=0.01)


@pytest.mark.parametrize("plant_runs", [False, True])
def test_the_friction_credit_is_for_the_time_the_plant_moved(rehab3d, plant_runs):
    """On hardware the joints moved Δq over the real time between two readings; a
    simulated plant moved it in one step of dt_s however late the tick (it waits for the
    loop): a late tick must not shrink its friction credit ΔqᵀBΔq/T."""
    robot = rehab3d
    backend = FixedBackend(robot, robot.q_home)
    backend.plant_runs_between_ticks = plant_runs
    core = ServoCore(backend.open())
    core.set_field(GravityCompensation(), 0.0)
    t = 0.0
    for _ in range(300):
        t += T
        core.keepalive(t)
        core.tick(t)
    core.passivity_energy_j = 0.0
    dq = np.array([1e-4, -2e-4, 1e-4])
    backend.sensors.q = robot.q_home + dq
    late = 5 * T
    core.keepalive(t + late)
    core.tick(t + late)
    g0, g1 = robot.gravity_with_arm(robot.q_home), robot.gravity_with_arm(robot.q_home + dq)
    gravity_leak = float((0.5 * (g0 + g1) - g0) @ dq)  # gravity compensation's own share
    period = late if plant_runs else T
    expected = gravity_leak + float(dq @ (robot.viscous * dq)) / period
    assert core.passivity_energy_j == pytest.approx(expected, rel=1e-9)


def test_the_observer_restarts_with_a_full_tank_after_a_hold(rehab3d):
    robot = rehab3d
    core = ServoCore(FixedBackend(robot, robot.q_home).open())
    core.set_field(GravityCompensation(), 0.0)
    core.tick(T)
    core.passivity_energy_j = -1.0
    core.estop(2 * T)
    core.tick(3 * T)
    assert core.holding and core.passivity_energy_j == ENERGY_TANK_J
    assert core.passivity_alpha == 0.0


# ----------------------------------------- (c) the normal case renders exactly as before
@pytest.mark.parametrize("name", ["rehab3d", "exo5", "wrex5"])
def test_fields_under_the_bound_render_the_torque_they_did_before(name):
    """Near home, with a stack under 0.9 × the bound and a hand moving through it, every
    tick's torque equals, bit for bit, the tick's formula without the passivity checks
    (τ = Jᵀ·gain·F + posture + gravity), and neither check ever acts."""
    robot = load_robot(name)
    d = LockstepDriver(SimBackend(robot, seed=1)).open()
    core = d.core
    x0 = robot.fk(robot.q_home)
    kmax = robot.max_stiffness_n_per_m
    field = (GravityCompensation()
             + Spring(x0, 150.0, 5.0, max_force_n=20.0, dead_band_m=0.005)
             + PlaneWall(x0 - np.array([0, 0, 0.01]), (0, 0, 1), 0.45 * kmax, 1.0)
             + Channel(x0 - [0.1, 0, 0], x0 + [0.1, 0, 0], 0.2 * kmax, 2.0, 0.005, 20.0)
             + Damper(2.0))
    d.set_field(field)
    posture = servo.posture_gains(robot) if robot.nv > 3 else None
    checked = 0
    for k in range(1500):
        ph = 2 * np.pi * k / 1000.0
        if k % 16 == 0:
            d.set_human(HumanInput(target=x0 + [0.02 * np.cos(ph), 0.02 * np.sin(ph),
                                                -0.02 + 0.01 * np.sin(2 * ph)],
                                   stiffness_n_per_m=150.0, damping_ns_per_m=5.0))
            d.keepalive()
        d.step(1)
        assert core.stiffness_scale == 1.0 and core.passivity_alpha == 0.0
        if k > 250:  # after the fade-in (the field is never re-sent: no cross-fade)
            q, v = core.q, core.v
            x, J = robot.kinematics(q)
            g = core.gain
            fx, fy, fz = field.force(x.tolist(), (J @ v).tolist(), core.t)
            tau = J.T @ np.array([fx * g, fy * g, fz * g])
            if posture is not None:
                tau = tau + g * servo.null_space_torque(J, q, v, robot.q_home, *posture)
            tau = robot.gravity_with_arm(q) + tau
            assert np.array_equal(core.tau, tau)
            checked += 1
    assert checked > 1000
    assert core.passivity_energy_j > 0.0
    assert not [e for e in d.read().events
                if e.reason in (Reason.STIFFNESS_SCALED, Reason.PASSIVITY_DAMPING)]


def test_field_set_without_stiff_fields_costs_no_bound():
    fs = FieldSet((Damper(3.0), ConstantForce((0, 0, 1)), GravityCompensation()))
    assert fs.active_stiffness_n_per_m((0.1, 0.2, 0.3), 0.0) == 0.0
    assert stiffness_scale_at([[math.nan] * 3] * 3, [1.0] * 3, T, 0.0) == 1.0
