"""The servo tick on the simulated rehab3d: gravity compensation, springs, walls, clamping."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from device.backend import HumanInput
from device.fields import ConstantForce, GravityCompensation, PlaneWall, Spring
from device.robots import load_robot
from device.servo import LockstepDriver, fit_torque
from device.sim import SimBackend
from tests.device.helpers import run


@pytest.fixture(scope="module")
def robot():
    return load_robot("rehab3d")


def driver(robot, **sim_kw):
    return LockstepDriver(SimBackend(robot, seed=0, **sim_kw)).open()


def test_device_starts_braked_until_a_field_arrives(robot):
    d = driver(robot)
    s = run(d, 1.0)
    assert s.holding and s.status == "ok"
    assert np.abs(s.q - robot.q_home).max() < np.radians(0.5)  # brake held it up
    d.set_field(GravityCompensation())
    s = run(d, 0.1)
    assert not s.holding


@pytest.mark.parametrize("name", ["rehab3d", "exo5", "wrex5"])
def test_gravity_compensation_holds_the_handle_within_1_mm_for_5_s(name):
    robot = load_robot(name)
    for friction in (True, False):
        d = driver(robot, friction=friction)
        d.set_field(GravityCompensation())
        s0 = d.step(1)
        s = run(d, 5.0)
        assert np.linalg.norm(s.position - s0.position) < 1e-3
        assert s.status == "ok"


@pytest.mark.parametrize("name", ["rehab3d", "exo5", "wrex5"])
def test_without_arm_compensation_the_arm_weight_pulls_the_handle_down(name):
    robot = load_robot(name)
    d = driver(robot)
    d.set_field(GravityCompensation(device=1.0, arm=0.0))
    s0 = d.step(1)
    s = run(d, 1.0)
    assert s0.position[2] - s.position[2] > 0.05


def test_spring_300_n_per_m_settles_on_its_target(robot):
    d = driver(robot)
    x0 = robot.fk(robot.q_home)
    target = x0 + np.array([0.06, -0.04, 0.05])
    d.set_field(GravityCompensation() + Spring(target, 300.0, 15.0))
    s, trace = run(d, 4.0, record=True)
    # Coulomb friction 0.3 N m per joint over a ~0.7 m lever leaves < 1.5 N of dead band,
    # i.e. < 5 mm at 300 N/m; settled means it has also stopped moving
    assert np.linalg.norm(s.position - target) < 5e-3
    assert np.linalg.norm(trace[-1] - trace[-30]) < 1e-4
    assert np.linalg.norm(s.velocity) < 1e-3


def test_spring_deflects_by_force_over_stiffness(robot):
    d = driver(robot, friction=False)
    x0 = robot.fk(robot.q_home)
    d.set_field(GravityCompensation() + Spring(x0, 300.0, 20.0))
    d.set_human(HumanInput(force_n=np.array([0.0, 6.0, 0.0])))
    s = run(d, 4.0)
    assert s.position - x0 == pytest.approx([0.0, 6.0 / 300.0, 0.0], abs=2e-4)


def _wall_amplitudes(robot, stiffness, seconds=6.0):
    """Push 10 N into a floor of the given stiffness (no virtual damping, no Coulomb
    friction: only the joints' viscous damping dissipates) and return the peak-to-peak
    height of the handle in each second."""
    robot = load_robot("rehab3d")
    robot.max_stiffness_n_per_m = float("inf")  # this test shows what the refusal is for
    sim = SimBackend(robot, seed=0)
    sim.coulomb[:] = 0.0
    d = LockstepDriver(sim).open()
    # the old behaviour, to show the wall itself is unstable above the bound: without the
    # tick's summed-stiffness scaling and passivity controller (tests/device/test_passivity.py)
    d.core.passivity_scaling = d.core.passivity_control = False
    x0 = robot.fk(robot.q_home)
    d.set_field(GravityCompensation() + PlaneWall(x0, (0.0, 0.0, 1.0), stiffness, 0.0))
    run(d, 0.5)
    d.set_human(HumanInput(force_n=np.array([0.0, 0.0, -10.0])))
    _, trace = run(d, seconds, frame_ticks=1, record=True)
    z = trace[:, 2]
    return np.array([np.ptp(z[i * 1000:(i + 1) * 1000]) for i in range(int(seconds))]), z, x0


def cartesian_damping_min(robot, q):
    J_inv = np.linalg.inv(robot.jacobian(q))
    return float(np.linalg.eigvalsh(J_inv.T @ np.diag(robot.viscous) @ J_inv).min())


def test_wall_is_stable_below_the_passivity_bound_and_not_far_above_it(robot):
    b = cartesian_damping_min(robot, robot.q_home)
    k_pass = 2.0 * b / 1e-3  # b > K T / 2
    assert 1500.0 < k_pass < 2000.0  # 0.84 N s/m at home -> 1.68 kN/m
    amp, z, x0 = _wall_amplitudes(robot, 1500.0)
    assert amp[-1] < 0.9 * amp[0]  # contact oscillation decays
    assert x0[2] - z[-1000:].mean() == pytest.approx(10.0 / 1500.0, rel=0.05)
    amp_hi, _, _ = _wall_amplitudes(robot, 2.0 * k_pass)
    assert amp_hi[-1] > 1.2 * amp_hi[0]  # twice the bound: the sampled wall leaks energy


def test_fields_stiffer_than_the_robot_renders_stably_are_refused(robot):
    d = driver(robot)
    x0 = robot.fk(robot.q_home)
    assert robot.max_stiffness_n_per_m == 1500.0  # 0.9 x the passivity bound at home
    with pytest.raises(ValueError, match="1500 N/m rehab3d can render stably"):
        d.set_field(GravityCompensation() + PlaneWall(x0, (0, 0, 1), 2000.0))
    assert d.read().holding  # nothing was installed, nothing released
    d.set_field(GravityCompensation() + PlaneWall(x0, (0, 0, 1), 1500.0))
    assert not d.step(1).holding


def test_a_saturating_field_never_exceeds_tau_max():
    robot = load_robot("rehab3d")
    g = robot.gravity_with_arm(robot.q_home)
    robot.tau_max = np.array([60.0, g[1] + 8.0, g[2] + 8.0])  # weak drives: 8 N m headroom
    d = driver(robot)
    d.set_field(GravityCompensation() + ConstantForce((0.0, 0.0, 60.0)))
    for _ in range(150):
        s = d.step(1)
        assert np.all(np.abs(s.tau) <= robot.tau_max + 1e-9)
    assert d.core.saturated_ticks > 50 and s.status == "ok"
    # gravity compensation kept its share: what is left of the field still points up
    assert np.all(s.tau[1:] > robot.gravity_with_arm(s.q)[1:] - 1e-9)


vec5 = st.lists(st.floats(-300, 300), min_size=5, max_size=5).map(np.array)


@settings(max_examples=500, deadline=None)
@given(vec5, vec5, st.lists(st.floats(1, 100), min_size=5, max_size=5))
def test_fit_torque_keeps_gravity_and_the_fields_direction(tau_g, tau_f, tau_max):
    out = fit_torque(tau_g, tau_f, tau_max)
    lim = np.array(tau_max)
    assert np.all(np.abs(out) <= lim * (1 + 1e-12))
    if not tau_f.any():
        assert np.allclose(out, tau_g if np.all(np.abs(tau_g) <= lim) else out)
    elif np.all(np.abs(tau_g) <= lim):
        s = np.linalg.lstsq(tau_f[:, None], out - tau_g, rcond=None)[0][0]
        assert np.allclose(out, tau_g + s * tau_f, atol=1e-9)  # gravity kept, field scaled
        # reconstructing s divides a rounded difference by tau_f: allow for its rounding
        tol = 1e-12 * (1.0 + np.abs(tau_g).max() / np.abs(tau_f).max())
        assert -tol <= s <= 1 + tol
        if s < 1 - 1e-9 - tol:  # only scaled down as far as needed: some joint sits at its limit
            assert np.any(np.isclose(np.abs(out), lim))
        else:
            assert np.allclose(out, tau_g + tau_f)


def test_switching_fields_cross_fades_instead_of_stepping(robot):
    d = driver(robot, friction=False)
    x0 = robot.fk(robot.q_home)
    d.set_field(GravityCompensation())
    run(d, 0.5)
    # a 20 N push switched on: the force ramps over fade_in_s, it does not step
    d.set_field(GravityCompensation() + ConstantForce((20.0, 0.0, 0.0)))
    taus = []
    for _ in range(250):
        d.keepalive()
        taus.append(d.step(1).tau - robot.gravity_with_arm(d.read().q))
    J = robot.jacobian(d.read().q)
    fx = [np.linalg.lstsq(J.T, tf, rcond=None)[0][0] for tf in taus]
    assert fx[0] < 0.5 and fx[99] == pytest.approx(10.0, abs=0.3) and fx[-1] == pytest.approx(20.0)
    assert np.max(np.abs(np.diff(fx))) < 0.2
    assert np.linalg.norm(d.read().position - x0) > 1e-3


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 10_000))
@example(seed=7866)  # wrex5 near a singularity: cond(JJᵀ) = 3.9e9
def test_null_space_torque_exerts_no_force_at_the_handle(seed):
    """J·τ_ns = 0 for any posture of a redundant robot, so the equivalent handle force
    (JJᵀ)⁻¹J·τ_ns vanishes, while τ_ns itself is not zero away from home. "0" to the
    accuracy of the 3 × 3 solve: 1e-9 relative, or 16·ε·cond(JJᵀ)·|J|·|τ₀| near a
    singularity (the worst of all 10 001 seeds is 0.03 of that bound)."""
    from device.servo import null_space_torque, posture_gains

    rob = load_robot("wrex5" if seed % 2 else "exo5")
    rng = np.random.default_rng(seed)
    q = rng.uniform(rob.q_lower, rob.q_upper)
    v = rng.normal(0, 1, rob.nv)
    J = rob.jacobian(q)
    k, d = posture_gains(rob)
    tau = null_space_torque(J, q, v, rob.q_home, k, d)
    tau0 = k * (rob.q_home - q) - d * v
    solve_error = 16 * np.finfo(float).eps * np.linalg.cond(J @ J.T) \
        * np.linalg.norm(J) * np.linalg.norm(tau0)
    assert np.abs(J @ tau).max() < max(1e-9 * max(1.0, np.abs(tau).max()), solve_error)
    assert np.linalg.norm(tau) > 1e-6
    J_singular = J.copy()
    J_singular[2] = J_singular[0]  # two handle directions the same: JJᵀ singular
    assert np.array_equal(null_space_torque(J_singular, q, v, rob.q_home, k, d),
                          np.zeros(rob.nv))


@pytest.mark.parametrize("name", ["exo5", "wrex5"])
def test_redundant_posture_returns_home_with_the_handle_held(name):
    """Start a redundant robot in another posture with the same handle position; a
    spring holds the handle. The posture term brings the joints back towards q_home
    (the free directions), while the handle stays put."""
    rob = load_robot(name)
    n = np.linalg.svd(rob.jacobian(rob.q_home))[2][-1]  # a null-space direction at home
    q_far = np.clip(rob.q_home + 0.3 * n, rob.q_lower + 0.05, rob.q_upper - 0.05)
    p = rob.fk(rob.q_home)  # the handle is held where it is at home, a few mm away
    assert np.linalg.norm(rob.fk(q_far) - p) < 0.03
    assert np.linalg.norm(q_far - rob.q_home) > 0.2
    be = SimBackend(rob, seed=0, q0=q_far)
    d = LockstepDriver(be).open()
    d.set_field(GravityCompensation() + Spring(tuple(p), 300.0, 10.0))
    s = run(d, 6.0)
    assert np.linalg.norm(s.q - rob.q_home) < 0.3 * np.linalg.norm(q_far - rob.q_home)
    assert np.linalg.norm(s.position - p) < 0.01
    assert s.status == "ok"


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 100_000))
def test_solve3_matches_numpy_and_flags_singular(seed):
    from device.servo import solve3

    rng = np.random.default_rng(seed)
    a = rng.normal(size=(3, 3))
    b = rng.normal(size=3)
    x = np.array(solve3(a, b))
    assert np.allclose(x, np.linalg.solve(a, b), rtol=1e-7, atol=1e-9 * np.abs(x).max())
    y = solve3(np.array([[1.0, 2, 3], [2, 4, 6], [0, 0, 1]]), b)  # rank 2
    assert not np.all(np.isfinite(y))


def test_fields_sent_every_frame_converge_without_steps(robot):
    """A game that re-sends (or nudges) its field every frame: each switch fades from the
    force already reached, so the output moves smoothly to the newest field instead of
    restarting a fade from the oldest one and never arriving."""
    d = driver(robot, friction=False)
    x0 = robot.fk(robot.q_home)
    d.set_field(GravityCompensation() + Spring(tuple(x0), 300.0, 20.0))
    run(d, 0.5)
    goal = x0 + np.array([0.03, 0.0, 0.0])
    new = GravityCompensation() + Spring(tuple(goal), 300.0, 20.0)
    fx, expected = [], []
    for _ in range(90):  # 1.5 s at 60 FPS, each frame sends the new field again
        d.set_field(new)
        for _ in range(16):
            s = d.step(1)
            J = robot.jacobian(s.q)
            tau_f = s.tau - robot.gravity_with_arm(s.q)
            fx.append(np.linalg.lstsq(J.T, tau_f, rcond=None)[0][0])
            expected.append(new.force(tuple(s.position), tuple(s.velocity), 0.0)[0])
    assert abs(fx[0]) < 0.5  # the first tick after the switch: still the old spring's ~0
    assert fx[-1] == pytest.approx(expected[-1], abs=0.2)  # arrived at the newest field
    assert np.linalg.norm(s.position - goal) < 2e-3
    assert np.max(np.abs(np.diff(fx))) < 0.3  # never a step: ≤ 0.3 N per 1 ms tick


class _LocalSim(SimBackend):
    """The simulator with the local-gains capability, recording what each write got."""

    supports_local_gains = True

    def __init__(self, robot, **kw):
        super().__init__(robot, **kw)
        self.calls: list[tuple[np.ndarray, np.ndarray, np.ndarray] | None] = []

    def _write(self, tau, brake):
        self.calls.append(None)
        super()._write(tau, brake)

    def _write_local(self, tau, kp, kd):
        self.calls.append((np.array(tau), kp.copy(), kd.copy()))
        super()._write(tau, False)


def test_local_gains_are_the_diagonal_of_the_springs_joint_stiffness(robot):
    """kp = g·k·diag(JᵀJ), kd = g·b·diag(JᵀJ) for a `Spring(local=True)` (k = 800 N/m,
    b = 40 N·s/m) on a backend with the capability; the torque is the one without them."""
    backend = _LocalSim(robot, seed=0)
    plain = LockstepDriver(SimBackend(robot, seed=0)).open()
    d = LockstepDriver(backend).open()
    x0 = robot.fk(robot.q_home)
    for drv, local in ((d, True), (plain, False)):
        drv.set_field(GravityCompensation() + Spring(tuple(x0 + [0.0, 0.02, 0.0]), 800.0,
                                                     40.0, local=local))
    for _ in range(300):
        d.keepalive()
        plain.keepalive()
        s, sp = d.step(1), plain.step(1)
        assert np.array_equal(s.tau, sp.tau)
    tau, kp, kd = backend.calls[-1]
    J = robot.jacobian(d.core.q)
    jj = (J * J).sum(axis=0)
    assert d.core.gain == 1.0
    assert np.allclose(kp, 800.0 * jj, rtol=1e-12) and np.allclose(kd, 40.0 * jj, rtol=1e-12)
    assert kp.min() > 0.0
    assert np.array_equal(tau, d.core.tau)
    plain.close()
    d.close()


def test_no_local_gains_without_a_local_spring_with_the_brake_or_when_fitting(robot):
    backend = _LocalSim(robot, seed=0)
    d = LockstepDriver(backend).open()
    d.step(5)  # braked until a field arrives
    assert backend.calls and all(c is None for c in backend.calls)
    d.set_field(GravityCompensation() + Spring(tuple(robot.fk(robot.q_home)), 500.0))
    d.step(20)
    assert all(c is None for c in backend.calls)
    d.close()
    weak = load_robot("rehab3d")
    g = weak.gravity_with_arm(weak.q_home)
    weak.tau_max = np.array([60.0, g[1] + 8.0, g[2] + 8.0])  # 8 N·m of headroom
    backend = _LocalSim(weak, seed=0)
    d = LockstepDriver(backend).open()
    d.set_field(GravityCompensation() + ConstantForce((0.0, 0.0, 60.0))
                + Spring(tuple(weak.fk(weak.q_home)), 500.0, local=True))
    for _ in range(150):
        d.step(1)
        fitted = any(abs(a) > b - 1e-9 for a, b in zip(d.core.tau, weak.tau_max, strict=True))
        assert (backend.calls[-1] is None) == fitted or d.core.gain < 1.0
    assert d.core.saturated_ticks > 50 and backend.calls[-1] is None
    d.close()


def test_a_backend_without_the_capability_ignores_local_gains_and_bad_ones_are_refused(
        robot):
    sim = SimBackend(robot, seed=0).open()
    sim.write(np.zeros(3), False, (np.ones(3), np.ones(3)))  # ignored: plain write
    assert sim.local_gains_refused == 0
    local = _LocalSim(robot, seed=0).open()
    for bad in ((np.full(3, np.nan), np.ones(3)), (-np.ones(3), np.ones(3)),
                (np.ones(2), np.ones(2)), (np.ones(3), np.full(3, np.inf))):
        local.write(np.zeros(3), False, bad)
    assert local.local_gains_refused == 4 and local.calls == [None] * 4
    local.write(np.zeros(3), True, (np.ones(3), np.ones(3)))  # braked: never local
    assert local.calls[-1] is None and local.local_gains_refused == 4
    sim.close()
    local.close()
