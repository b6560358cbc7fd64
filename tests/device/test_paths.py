"""Paths and timing of the passive motion mode (`device.paths`): geometry, smooth timing,
completion times, the replan after a spasm, the seed-000 64 s arithmetic, reachability on
rehab3d, speed/acceleration bounds and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from device.paths import (
    MIN_JERK_PEAK_ACCEL,
    MIN_JERK_PEAK_SPEED,
    check_reachable,
    check_speed,
    make_path,
    peak_speed_acceleration,
    plan,
    plan_path,
    predict_run,
)
from device.robots import load_robot

CENTRE = (0.0, 0.68, 0.0)  # centre of rehab3d's WORKSPACE_BOX [m]


@pytest.fixture(scope="module")
def rehab3d():
    return load_robot("rehab3d")


def _dense(p, dt=1e-3):
    ts = np.arange(0.0, p.duration_s + 0.5 * dt, dt)
    samples = [p.sample(float(t)) for t in ts]
    pos = np.array([s[0] for s in samples])
    vel = np.array([s[1] for s in samples])
    acc = np.array([s[2] for s in samples])
    return ts, pos, vel, acc


# ------------------------------------------------------------------------ geometry
def test_circle_is_a_40cm_diameter_circle_in_xy_counter_clockwise_from_the_body():
    path = make_path("circle", "xy", CENTRE, 0.40)
    assert path.length_m == pytest.approx(math.pi * 0.40, rel=1e-15)
    assert path.stop_points == (0.0, path.length_m)
    np.testing.assert_allclose(path.position(0.0), [0.0, 0.88, 0.0], atol=1e-15)
    c = np.array(CENTRE)
    for s in np.linspace(0.0, path.length_m, 101):
        p, t = path.position(s), path.tangent(s)
        assert np.linalg.norm(p - c) == pytest.approx(0.20, abs=1e-15)
        assert p[2] == 0.0
        assert np.linalg.norm(t) == pytest.approx(1.0, abs=1e-15)
        assert np.cross(p - c, t)[2] == pytest.approx(0.20, abs=1e-15)  # CCW about +z
    # a quarter of the way round (CCW from +y) is the point at −x
    np.testing.assert_allclose(path.position(path.length_m / 4), [-0.2, 0.68, 0.0], atol=1e-15)


def test_circle_in_yz_lies_in_the_plane_x_equals_centre():
    path = make_path("circle", "yz", (0.05, 0.68, 0.0), 0.30)
    for s in np.linspace(0.0, path.length_m, 37):
        p = path.position(s)
        assert p[0] == pytest.approx(0.05, abs=1e-15)
        assert math.hypot(p[1] - 0.68, p[2]) == pytest.approx(0.15, abs=1e-15)
    np.testing.assert_allclose(path.position(0.0), [0.05, 0.68, 0.15], atol=1e-15)


def test_square_edges_corners_and_stop_points():
    a = 0.2
    path = make_path("square", "xy", CENTRE, a)
    assert path.length_m == pytest.approx(4 * a, abs=1e-15)
    assert [seg.length_m for seg in path.segments] == pytest.approx([a] * 4, abs=1e-15)
    np.testing.assert_allclose(path.stop_points, [0.0, a, 2 * a, 3 * a, 4 * a], atol=1e-15)
    corners = [path.position(s) for s in path.stop_points]
    expected = [(0.1, 0.78), (-0.1, 0.78), (-0.1, 0.58), (0.1, 0.58), (0.1, 0.78)]
    for p, (x, y) in zip(corners, expected, strict=True):
        np.testing.assert_allclose(p, [x, y, 0.0], atol=1e-15)
    np.testing.assert_allclose(path.tangent(0.5 * a), [-1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(path.tangent(a), [0.0, -1.0, 0.0], atol=1e-15)  # edge ahead


def test_line_is_a_back_and_forth_stroke_with_one_turn_back_point():
    path = make_path("line", "yz", CENTRE, 0.30)
    assert path.length_m == pytest.approx(0.60, abs=1e-15)
    np.testing.assert_allclose(path.stop_points, [0.0, 0.30, 0.60], atol=1e-15)
    np.testing.assert_allclose(path.position(0.0), [0.0, 0.68, 0.15], atol=1e-15)
    np.testing.assert_allclose(path.position(0.30), [0.0, 0.68, -0.15], atol=1e-15)
    np.testing.assert_allclose(path.position(0.60), [0.0, 0.68, 0.15], atol=1e-15)
    # the XY line is a reach along y, from the end in front of the body
    xy = make_path("line", "xy", CENTRE, 0.30)
    np.testing.assert_allclose(xy.position(0.0), [0.0, 0.83, 0.0], atol=1e-15)
    np.testing.assert_allclose(xy.position(0.30), [0.0, 0.53, 0.0], atol=1e-15)


# ---------------------------------------------------------------------- timing law
@pytest.mark.parametrize(("name", "plane", "size", "period"), [
    ("circle", "xy", 0.40, 32.0), ("square", "yz", 0.20, 20.0), ("line", "xy", 0.30, 7.0),
])
def test_completion_time_equals_the_period_exactly(name, plane, size, period):
    p = plan_path(name, plane, CENTRE, size, period)
    assert p.duration_s == period
    assert p.stop_times[-1] == period
    start = p.path.position(0.0)
    for t in (period, period + 5.0):
        pos, vel, acc = p.sample(t)
        np.testing.assert_allclose(pos, start, atol=1e-15)  # closed path, clamped
        assert np.all(vel == 0.0) and np.all(acc == 0.0)
    pos, vel, _ = p.sample(-1.0)
    np.testing.assert_allclose(pos, start, atol=1e-15)
    assert np.all(vel == 0.0)


def test_time_is_shared_in_proportion_to_length():
    sq = plan_path("square", "xy", CENTRE, 0.2, 20.0)
    assert [m.duration_s for m in sq.moves] == pytest.approx([5.0] * 4, abs=1e-15)
    assert all(m.blend_s is None for m in sq.moves)
    line = plan_path("line", "xy", CENTRE, 0.3, 7.0)
    assert [m.duration_s for m in line.moves] == pytest.approx([3.5, 3.5], abs=1e-15)
    circle = plan_path("circle", "xy", CENTRE, 0.4, 32.0)
    (move,) = circle.moves
    assert move.blend_s == 4.0  # 1/8 of the period
    assert move.cruise_speed_m_s == pytest.approx(math.pi * 0.4 / 28.0, rel=1e-15)


@pytest.mark.parametrize(("name", "plane", "size", "period"), [
    ("circle", "xy", 0.40, 32.0), ("square", "yz", 0.20, 20.0), ("line", "xy", 0.30, 7.0),
])
def test_no_velocity_jumps_and_rest_at_every_stop_point(name, plane, size, period):
    p = plan_path(name, plane, CENTRE, size, period)
    peaks = peak_speed_acceleration(p)
    dt = 1e-3
    _, pos, vel, acc = _dense(p, dt)
    # position and velocity change by at most peak rate × dt between samples
    assert np.max(np.linalg.norm(np.diff(pos, axis=0), axis=1)) <= peaks.speed_m_s * dt + 1e-12
    assert np.max(np.linalg.norm(np.diff(vel, axis=0), axis=1)) <= peaks.accel_m_s2 * dt + 1e-12
    # velocity and acceleration are the derivatives of the position (central differences)
    np.testing.assert_allclose((pos[2:] - pos[:-2]) / (2 * dt), vel[1:-1], atol=1e-6)
    # (away from the stop points, where the jerk jumps as the direction turns)
    ts = np.arange(len(pos)) * dt
    away = np.min(np.abs(ts[1:-1, None] - np.array(p.stop_times)[None, :]), axis=1) > 1.5 * dt
    np.testing.assert_allclose(((vel[2:] - vel[:-2]) / (2 * dt))[away], acc[1:-1][away],
                               atol=1e-5)
    for t, s in zip(p.stop_times, p.stop_points, strict=True):
        for tt in (t, math.nextafter(t, -math.inf), math.nextafter(t, math.inf)):
            q, v, a = p.sample(tt)
            assert np.linalg.norm(v) < 1e-9 and np.linalg.norm(a) < 1e-9
        np.testing.assert_allclose(p.sample(t)[0], p.path.position(s), atol=1e-12)


def test_s_of_t_and_t_of_s_are_inverse():
    for p in (plan_path("circle", "xy", CENTRE, 0.4, 32.0),
              plan_path("square", "xy", CENTRE, 0.2, 20.0)):
        for t in np.linspace(0.0, p.duration_s, 57):
            assert p.t_of_s(p.s_of_t(t)) == pytest.approx(t, abs=1e-9)
    circle = plan_path("circle", "xy", CENTRE, 0.4, 32.0)
    vc = math.pi * 0.4 / 28.0
    assert circle.s_of_t(12.3) == pytest.approx(vc * (2.0 + 8.3), rel=1e-14)  # cruise


# ------------------------------------------------------------------------- replan
def test_remaining_from_starts_at_rest_at_s_stop_and_half_speed_doubles_the_rest():
    p = plan_path("circle", "xy", CENTRE, 0.4, 32.0)
    s_stop = p.s_of_t(12.3)
    half = p.remaining_from(s_stop, 0.5)
    full = p.remaining_from(s_stop, 1.0)
    assert full.duration_s == pytest.approx(32.0 - 12.3, abs=1e-9)
    assert half.duration_s == pytest.approx(2.0 * (32.0 - 12.3), abs=1e-9)
    assert half.s_start == s_stop and half.s_end == p.path.length_m
    pos, vel, acc = half.sample(0.0)
    np.testing.assert_allclose(pos, p.path.position(s_stop), atol=1e-15)
    assert np.all(vel == 0.0) and np.linalg.norm(acc) == 0.0
    pos, vel, _ = half.sample(half.duration_s)
    np.testing.assert_allclose(pos, p.path.position(p.path.length_m), atol=1e-12)
    assert np.linalg.norm(vel) < 1e-15
    # literally half the speed: the cruise speed halves, the 4 s blends stay
    (move,) = half.moves
    assert move.cruise_speed_m_s == pytest.approx(0.5 * p.moves[0].cruise_speed_m_s, rel=1e-12)
    assert move.blend_s == pytest.approx(4.0, abs=1e-9)
    assert peak_speed_acceleration(half).speed_m_s == pytest.approx(
        0.5 * peak_speed_acceleration(p).speed_m_s, rel=1e-12)
    # and it is as smooth as the original
    peaks = peak_speed_acceleration(half)
    _, _, vel, _ = _dense(half, 1e-3)
    assert np.max(np.linalg.norm(np.diff(vel, axis=0), axis=1)) <= peaks.accel_m_s2 * 1e-3 + 1e-12


@pytest.mark.parametrize(("t_stop", "f", "blend"), [
    (12.3, 0.8, 4.0 / (2 * 0.8)),  # stop in the cruise: t_b' = t_b / (2f)
    (20.0, 0.25, 4.0 / (2 * 0.25)),
    (0.0, 0.5, 4.0 / 0.5),  # a stop at the start is the whole plan stretched by 1/f
    (1.0, 0.5, 4.0 * (1 - 0.25 + 0.25 ** 4 * (2.5 - 0.75 + 0.0625)) / 0.5),  # start blend
])
def test_resumed_circle_cruises_at_exactly_f_times_the_speed(t_stop, f, blend):
    p = plan_path("circle", "xy", CENTRE, 0.4, 32.0)
    rest = p.remaining_after(t_stop, f)
    (move,) = rest.moves
    assert rest.duration_s == pytest.approx((32.0 - t_stop) / f, abs=1e-9)
    assert move.cruise_speed_m_s == pytest.approx(f * p.moves[0].cruise_speed_m_s, rel=1e-12)
    assert move.blend_s == pytest.approx(blend, rel=1e-12)


def test_a_stop_in_the_final_blend_resumes_without_a_cruise():
    p = plan_path("circle", "xy", CENTRE, 0.4, 32.0)
    rest = p.remaining_after(30.0, 0.5)
    (move,) = rest.moves
    assert rest.duration_s == pytest.approx(4.0, abs=1e-9)
    assert move.blend_s == pytest.approx(2.0, abs=1e-12)  # two blends, no cruise
    assert peak_speed_acceleration(rest).speed_m_s < 0.5 * p.moves[0].cruise_speed_m_s


@pytest.mark.parametrize("f", [0.25, 0.5, 0.8, 1.0])
def test_remaining_duration_is_rest_of_period_over_factor(f):
    sq = plan_path("square", "xy", CENTRE, 0.2, 20.0)
    for t_stop in (0.0, 3.7, 5.0, 12.2, 19.9):
        rest = sq.remaining_after(t_stop, f)
        assert rest.duration_s == pytest.approx((20.0 - t_stop) / f, abs=1e-9)
        assert rest.s_end == pytest.approx(0.8, abs=1e-15)
        # the corners ahead are still stop points, taken at rest
        ahead = [s for s in sq.stop_points if s > sq.s_of_t(t_stop) + 1e-12]
        assert list(rest.stop_points[1:]) == pytest.approx(ahead, abs=1e-15)
        for t in rest.stop_times:
            assert np.linalg.norm(rest.sample(t)[1]) < 1e-12


def test_a_stop_at_a_corner_replans_whole_edges():
    sq = plan_path("square", "xy", CENTRE, 0.2, 20.0)
    rest = sq.remaining_from(0.4, 0.5)  # the third corner, up to rounding of the sum
    assert len(rest.moves) == 2 and rest.s_start == sq.stop_points[2]
    assert [m.duration_s for m in rest.moves] == pytest.approx([10.0, 10.0], abs=1e-12)


def test_the_seed_experiment_completes_at_32_s_and_at_64_s_with_the_spasm():
    p = plan_path("circle", "xy", CENTRE, 0.40, 32.0)
    assert predict_run(p, [], 4.0, 0.5).completion_time_s == 32.0
    run = predict_run(p, [(12.3, 8.3)], wait_s=4.0, slow_factor=0.5)
    # 12.3 s moving + 8.3 s spasm + 4 s wait + (32 − 12.3) / 0.5 = 39.4 s at half speed
    assert run.completion_time_s == pytest.approx(64.0, abs=1e-9)
    assert np.ravel(run.stops) == pytest.approx([12.3, 20.6, 24.6], abs=1e-12)
    assert 12.3 + 8.3 + 4.0 + 2.0 * (32.0 - 12.3) == pytest.approx(64.0, abs=1e-12)


def test_two_spasms_each_halve_the_speed_before():
    p = plan_path("circle", "xy", CENTRE, 0.40, 32.0)
    run = predict_run(p, [(12.3, 8.3), (30.0, 2.0)], wait_s=4.0, slow_factor=0.5)
    # second stop 5.4 s into the 39.4 s slow plan: 34 s left → 68 s at quarter speed
    assert np.ravel(run.stops) == pytest.approx([12.3, 20.6, 24.6, 30.0, 32.0, 36.0],
                                                abs=1e-12)
    assert run.completion_time_s == pytest.approx(36.0 + 68.0, abs=1e-9)
    with pytest.raises(ValueError, match="does not fall while the robot moves"):
        predict_run(p, [(12.3, 8.3), (22.0, 1.0)], wait_s=4.0, slow_factor=0.5)


# ------------------------------------------------------------------ reachability
def test_seed_circle_is_reachable_on_rehab3d(rehab3d):
    lo, hi = rehab3d.workspace_box()
    centre = 0.5 * (lo + hi)
    p = plan_path("circle", "xy", centre, 0.40, 32.0)
    joints = check_reachable(p, rehab3d)
    assert joints.q_rad.shape == (len(joints.s_m), 3)
    assert len(joints.s_m) >= 629
    for s, q in zip(joints.s_m[::50], joints.q_rad[::50], strict=True):
        np.testing.assert_allclose(rehab3d.fk(q), p.path.position(s), atol=1e-9)


def test_a_1m_circle_is_refused_naming_the_point(rehab3d):
    p = plan_path("circle", "xy", CENTRE, 1.0, 32.0)
    with pytest.raises(ValueError, match=r"s = 0\.0000 m, p = \[0\.0, 1\.18, 0\.0\] m is "
                                         r"outside the rehab3d workspace box.*y above the "
                                         r"box by 0\.3000 m"):
        check_reachable(p, rehab3d)


def test_the_40cm_circle_does_not_fit_the_360mm_high_box_in_yz(rehab3d):
    p = plan_path("circle", "yz", CENTRE, 0.40, 32.0)
    with pytest.raises(ValueError, match=r"z above the box by 0\.0200 m"):
        check_reachable(p, rehab3d)
    check_reachable(plan_path("circle", "yz", CENTRE, 0.36, 32.0), rehab3d)


class _StubRobot:
    """A robot whose IK fails beyond x = 0.05 m and whose q equals the point."""

    name = "stub"
    q_lower = np.array([-0.08, 0.0, -1.0])
    q_upper = np.array([0.08, 1.0, 1.0])

    def workspace_box(self):
        return np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])

    def ik(self, p, q0=None):
        if p[1] > 0.75:
            raise ValueError("stub.ik: out of reach")
        return np.asarray(p, dtype=float)

    def within_limits(self, q, margin=0.0):
        return bool(np.all(q >= self.q_lower + margin) and np.all(q <= self.q_upper - margin))


def test_ik_failure_and_joint_limits_are_named():
    robot = _StubRobot()
    # starts at y = 0.83 m: IK fails at the first point
    with pytest.raises(ValueError, match=r"s = 0\.0000 m.*inverse kinematics failed: stub"):
        check_reachable(plan_path("line", "xy", CENTRE, 0.30, 6.0), robot)
    # square of 0.1 m: x = ±0.05 is inside ±0.08 but not with a 0.05 rad margin
    sq = plan_path("square", "xy", CENTRE, 0.10, 6.0)
    check_reachable(sq, robot)
    with pytest.raises(ValueError, match=r"joint 0 at 2\.86 deg, outside its limits "
                                         r"-4\.58\.\.4\.58 deg with a margin of 2\.86 deg"):
        check_reachable(sq, robot, margin_rad=0.05)


def test_remaining_plan_is_checked_on_its_remainder(rehab3d):
    rest = plan_path("circle", "xy", CENTRE, 0.40, 32.0).remaining_after(12.3, 0.5)
    joints = check_reachable(rest, rehab3d, step_m=0.01)
    assert joints.s_m[0] == rest.s_start and joints.s_m[-1] == rest.s_end
    assert np.all(np.diff(joints.s_m) <= 0.01 + 1e-12)


# ------------------------------------------------------------ speed / acceleration
def test_minimum_jerk_peaks_are_1_875_d_over_t_and_5_7735_d_over_t2():
    assert MIN_JERK_PEAK_SPEED == 1.875
    assert MIN_JERK_PEAK_ACCEL == pytest.approx(5.7735, abs=1e-4)
    d, period = 0.30, 6.0  # two strokes of 0.3 m, 3 s each
    p = plan_path("line", "xy", CENTRE, d, period)
    peaks = peak_speed_acceleration(p)
    assert peaks.speed_m_s == pytest.approx(1.875 * d / 3.0, rel=1e-14)
    assert peaks.accel_m_s2 == pytest.approx(5.773502691896258 * d / 9.0, rel=1e-14)
    assert peaks.t_speed_s == pytest.approx(1.5, abs=1e-12)
    _, _, vel, acc = _dense(p, 1e-3)
    assert np.max(np.linalg.norm(vel, axis=1)) == pytest.approx(peaks.speed_m_s, rel=1e-6)
    assert np.max(np.linalg.norm(acc, axis=1)) == pytest.approx(peaks.accel_m_s2, rel=1e-5)


def test_circle_peaks_include_the_centripetal_term():
    p = plan_path("circle", "xy", CENTRE, 0.40, 32.0)
    peaks = peak_speed_acceleration(p)
    vc = math.pi * 0.4 / 28.0
    assert peaks.speed_m_s == pytest.approx(vc, rel=1e-14)
    _, _, vel, acc = _dense(p, 2e-3)
    assert np.max(np.linalg.norm(vel, axis=1)) == pytest.approx(vc, rel=1e-12)
    sampled = np.max(np.linalg.norm(acc, axis=1))
    assert sampled <= peaks.accel_m_s2 + 1e-15
    assert sampled == pytest.approx(peaks.accel_m_s2, rel=1e-6)
    assert peaks.accel_m_s2 > 1.875 * vc / 4.0  # more than the tangential blend alone


def test_an_impossible_request_is_refused_before_motion():
    p = plan_path("circle", "xy", CENTRE, 0.5, 0.5)  # 3.59 m/s
    with pytest.raises(ValueError, match=r"3\.59 m/s .* above the speed limit 1\.5 m/s; it "
                                         r"needs at least 1\.197 s"):
        check_speed(p)
    ok = check_speed(plan_path("circle", "xy", CENTRE, 0.4, 32.0))
    assert ok.speed_m_s < 0.05
    with pytest.raises(ValueError, match="above the limit 0.01 m/s²"):
        check_speed(plan_path("circle", "xy", CENTRE, 0.4, 32.0), accel_limit_m_s2=0.01)


# --------------------------------------------------------------------- bad input
def test_bad_input_is_refused_with_the_valid_choices():
    with pytest.raises(ValueError, match="unknown path 'spiral'; valid paths are line, "
                                         "circle, square"):
        make_path("spiral", "xy", CENTRE, 0.2)
    with pytest.raises(ValueError, match="unknown plane 'xz'; valid planes are xy, yz"):
        make_path("line", "xz", CENTRE, 0.2)
    for size in (0.0, -0.1, math.nan, math.inf):
        with pytest.raises(ValueError, match="size_m"):
            make_path("circle", "xy", CENTRE, size)
    with pytest.raises(ValueError, match="centre"):
        make_path("circle", "xy", (0.0, 0.68), 0.2)
    path = make_path("circle", "xy", CENTRE, 0.2)
    for period in (0.0, -3.0, math.nan):
        with pytest.raises(ValueError, match="period_s"):
            plan(path, period)
    with pytest.raises(ValueError, match="blend_fraction"):
        plan(path, 10.0, blend_fraction=0.6)
    p = plan(path, 10.0)
    for f in (0.0, -0.5, 1.5, math.nan):
        with pytest.raises(ValueError, match=r"speed_factor \(slow factor\) must be in \(0, 1\]"):
            p.remaining_from(0.1, f)
    with pytest.raises(ValueError, match="nothing remains"):
        p.remaining_from(p.s_end, 0.5)
    with pytest.raises(ValueError, match="slow factor"):
        predict_run(p, [(1.0, 1.0)], 4.0, 2.0)
