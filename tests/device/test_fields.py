"""Field primitives: forces from physics, validation at construction, packing round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from device.fields import (
    MAX_FIELDS,
    SLOT_FLOATS,
    BoxWall,
    Channel,
    ConstantForce,
    Damper,
    ErrorAugmentation,
    Field,
    FieldSet,
    GravityCompensation,
    PlaneWall,
    Spring,
    Zero,
    as_field_set,
    check_stiffness,
    pack_fields,
    unpack_fields,
)

Z = (0.0, 0.0, 0.0)


def test_spring_is_hookes_law_with_damping_and_moving_target():
    s = Spring((0.1, 0.2, 0.3), 300.0, 10.0)
    assert s.force((0.1, 0.2, 0.2), Z, 0.0) == pytest.approx((0.0, 0.0, 30.0))
    assert s.force((0.1, 0.2, 0.3), (0.5, 0.0, 0.0), 0.0) == pytest.approx((-5.0, 0.0, 0.0))
    m = Spring(Z, 100.0, 0.0, target_velocity=(0.1, 0.0, 0.0), t_ref_s=2.0)
    assert m.force(Z, Z, 3.0) == pytest.approx((10.0, 0.0, 0.0))  # target moved 0.1 m
    # a ramp: the target moves 0.05 m/s for 2 s from t = 1 s, resting before and after
    r = Spring(Z, 100.0, 10.0, target_velocity=(0.05, 0.0, 0.0), t_ref_s=1.0,
               move_duration_s=2.0)
    assert r.force(Z, Z, 0.5) == pytest.approx((0.0, 0.0, 0.0))
    assert r.force(Z, Z, 2.0) == pytest.approx((100 * 0.05 + 10 * 0.05, 0.0, 0.0))
    assert r.force(Z, Z, 9.0) == pytest.approx((100 * 0.1, 0.0, 0.0))  # rests at 0.1 m
    assert r.force((0.1, 0, 0), (0.05, 0, 0), 9.0) == pytest.approx((-0.5, 0.0, 0.0))
    with pytest.raises(ValueError, match="move_duration_s"):
        Spring(Z, 100.0, move_duration_s=0.0)
    capped = Spring(Z, 1000.0, max_force_n=20.0)
    f = capped.force((0.0, 0.3, 0.4), Z, 0.0)
    assert math.hypot(*f) == pytest.approx(20.0)
    assert f[1] / f[2] == pytest.approx(0.75)


def test_spring_dead_band_is_free_inside_and_springs_on_the_excess_outside():
    s = Spring(Z, 100.0, 10.0, dead_band_m=0.02)
    assert s.force((0.01, 0.0, 0.0), Z, 0.0) == Z  # inside the band
    assert s.force((0.0, 0.02, 0.0), Z, 0.0) == Z  # on its edge
    # moving inside the band: no damping either
    assert s.force((0.01, 0.0, 0.0), (0.0, 5.0, -3.0), 0.0) == Z
    # outside: k (d - db) along e = target - x: 100 N/m x (0.05 - 0.02) m = 3 N
    assert s.force((0.05, 0.0, 0.0), Z, 0.0) == pytest.approx((-3.0, 0.0, 0.0))
    assert s.force((0.0, 0.03, 0.04), Z, 0.0) == pytest.approx((0.0, -1.8, -2.4))
    # ... and the damping applies there: -10 N s/m x 0.2 m/s
    assert s.force((0.05, 0.0, 0.0), (0.0, 0.2, 0.0), 0.0) == pytest.approx((-3.0, -2.0, 0.0))
    # a moving target: the band moves with it, damping acts on the relative velocity
    m = Spring(Z, 100.0, 10.0, target_velocity=(0.1, 0.0, 0.0), dead_band_m=0.02)
    assert m.force((0.1, 0.01, 0.0), Z, 1.0) == Z  # target at 0.1 m, within the band
    assert m.force((0.1, 0.05, 0.0), (0.1, 0.0, 0.0), 1.0) == pytest.approx((0.0, -3.0, 0.0))
    assert m.force((0.1, 0.05, 0.0), Z, 1.0) == pytest.approx((1.0, -3.0, 0.0))
    # the cap as before: 1000 N/m x 0.49 m = 490 N, capped at 5 N along e
    c = Spring(Z, 1000.0, max_force_n=5.0, dead_band_m=0.01)
    assert c.force((0.0, 0.3, 0.4), Z, 0.0) == pytest.approx((0.0, -3.0, -4.0))
    # the spring part is continuous at the edge of the band
    edge = Spring(Z, 100.0, dead_band_m=0.02).force((0.0200001, 0.0, 0.0), Z, 0.0)
    assert edge[0] == pytest.approx(-1e-5, abs=1e-9)


def test_spring_dead_band_is_the_last_field_and_defaults_to_zero():
    s = Spring(Z, 100.0, 1.0, (0.1, 0.0, 0.0), 0.5, 20.0, 2.0)  # the old positional form
    assert s.dead_band_m == 0.0
    assert Spring(Z, 100.0, 1.0, (0.1, 0.0, 0.0), 0.5, 20.0, 2.0, 0.03).dead_band_m == 0.03
    assert Spring(Z, 100.0, dead_band_m=1.0).dead_band_m == 1.0


def _old_spring_force(f: Spring, x, v, t):
    """The Spring law before the dead band existed, verbatim."""
    k, b = f.stiffness_n_per_m, f.damping_ns_per_m
    tx, ty, tz = f.target
    vx, vy, vz = f.target_velocity
    dt = t - f.t_ref_s
    s = min(max(dt, 0.0), f.move_duration_s)
    wx, wy, wz = (vx, vy, vz) if 0.0 <= dt <= f.move_duration_s else (0.0, 0.0, 0.0)
    fx = k * (tx + vx * s - x[0]) + b * (wx - v[0])
    fy = k * (ty + vy * s - x[1]) + b * (wy - v[1])
    fz = k * (tz + vz * s - x[2]) + b * (wz - v[2])
    cap = f.max_force_n
    if cap != math.inf:
        mag = math.sqrt(fx * fx + fy * fy + fz * fz)
        if mag > cap:
            s = cap / mag
            return (fx * s, fy * s, fz * s)
    return (fx, fy, fz)


def _dead_band_reference(f: Spring, x, v, t):
    """The dead-band law written independently with numpy."""
    dt = t - f.t_ref_s
    target = np.array(f.target) + np.array(f.target_velocity) * np.clip(
        dt, 0.0, f.move_duration_s)
    w = np.array(f.target_velocity) if 0.0 <= dt <= f.move_duration_s else np.zeros(3)
    e = target - np.array(x)
    d = float(np.linalg.norm(e))
    if d <= f.dead_band_m:
        return np.zeros(3)
    out = f.stiffness_n_per_m * (d - f.dead_band_m) * e / d \
        + f.damping_ns_per_m * (w - np.array(v))
    mag = float(np.linalg.norm(out))
    return out * (f.max_force_n / mag) if mag > f.max_force_n else out


small = st.floats(-0.5, 0.5, allow_nan=False)
svec = st.tuples(small, small, small)


@st.composite
def springs(draw, dead_band=None):
    dead_band = st.just(0.0) if dead_band is None else dead_band
    return Spring(draw(svec), draw(st.floats(0, 5000)), draw(st.floats(0, 50)), draw(svec),
                  draw(st.floats(-2, 2)), draw(st.one_of(st.just(math.inf), st.floats(1, 100))),
                  draw(st.one_of(st.just(math.inf), st.floats(0.01, 10))),
                  draw(dead_band))


@settings(max_examples=300, deadline=None)
@given(springs(), svec, svec, st.floats(-3, 3))
def test_spring_without_dead_band_is_exactly_the_old_law(f, x, v, t):
    assert f.dead_band_m == 0.0
    assert f.force(x, v, t) == _old_spring_force(f, x, v, t)


@settings(max_examples=300, deadline=None)
@given(springs(st.floats(1e-4, 0.3)), svec, svec, st.floats(-3, 3))
def test_spring_with_dead_band_matches_the_law(f, x, v, t):
    assert np.allclose(f.force(x, v, t), _dead_band_reference(f, x, v, t),
                       rtol=1e-9, atol=1e-9)


def test_error_augmentation_amplifies_the_deviation_from_the_path():
    ea = ErrorAugmentation(Z, (1.0, 0.0, 0.0), 200.0, 15.0, dead_band_m=0.01,
                           max_error_m=0.05)
    assert ea.force((0.5, 0.0, 0.0), (0.3, 0.0, 0.0), 0.0) == Z  # on the path
    assert ea.force((0.5, 0.005, 0.0), Z, 0.0) == Z  # inside its dead band
    assert ea.force((0.5, 0.0, 0.01), Z, 0.0) == Z  # on the band's edge
    # outward, + gain (e - db): 200 N/m x (0.03 - 0.01) m = 4 N away from the path
    assert ea.force((0.5, 0.03, 0.0), Z, 0.0) == pytest.approx((0.0, 4.0, 0.0))
    assert ea.force((0.3, 0.0, -0.04), Z, 0.0) == pytest.approx((0.0, 0.0, -6.0))
    assert ea.force((0.5, 0.018, 0.024), Z, 0.0) == pytest.approx((0.0, 2.4, 3.2))
    # it depends on the position only (no damping, no time)
    assert ea.force((0.5, 0.03, 0.0), (1.0, -2.0, 3.0), 99.0) == pytest.approx((0.0, 4.0, 0.0))
    # saturation above max_error_m: stays at 200 x (0.05 - 0.01) = 8 N, continuous there
    assert ea.force((0.5, 0.05, 0.0), Z, 0.0) == pytest.approx((0.0, 8.0, 0.0))
    assert ea.force((0.5, 0.1, 0.0), Z, 0.0) == pytest.approx((0.0, 8.0, 0.0))
    assert ea.force((0.5, 0.0, -0.19), Z, 0.0) == pytest.approx((0.0, 0.0, -8.0))
    # beyond the ends: away from the nearest end point
    assert ea.force((1.03, 0.0, 0.0), Z, 0.0) == pytest.approx((4.0, 0.0, 0.0))
    assert ea.force((-0.04, 0.03, 0.0), Z, 0.0) == pytest.approx((-6.4, 4.8, 0.0))
    assert ea.force((1.005, 0.005, 0.0), Z, 0.0) == Z  # within the band of the end
    # any direction of the segment: the perpendicular part only
    z = ErrorAugmentation((0.1, 0.2, 0.3), (0.1, 0.2, 0.7), 100.0, 20.0)
    assert z.force((0.13, 0.2, 0.5), Z, 0.0) == pytest.approx((3.0, 0.0, 0.0))
    assert z.force((0.1, 0.2, 0.45), Z, 0.0) == Z
    # the cap: 500 N/m x 0.1 m = 50 N, capped at 10 N; below the cap it is the law
    c = ErrorAugmentation(Z, (1.0, 0.0, 0.0), 500.0, 10.0, max_error_m=0.2)
    assert c.force((0.5, 0.1, 0.0), Z, 0.0) == pytest.approx((0.0, 10.0, 0.0))
    assert c.force((0.5, 0.0, 0.01), Z, 0.0) == pytest.approx((0.0, 0.0, 5.0))
    assert ea.dead_band_m == 0.01 and ErrorAugmentation(Z, (1, 0, 0), 1.0, 1.0).max_error_m == 0.05


@settings(max_examples=300, deadline=None)
@given(svec, svec, st.floats(0, 500), st.floats(0.1, 20), st.floats(0, 0.99),
       st.floats(1e-3, 0.2), svec)
def test_error_augmentation_is_outward_and_never_exceeds_its_cap(a, b, gain, cap, frac, me, x):
    if math.dist(a, b) < 1e-3:
        b = (a[0] + 1.0, a[1], a[2])
    ea = ErrorAugmentation(a, b, gain, cap, frac * me, me)
    f = np.array(ea.force(x, Z, 0.0))
    # closest point of the segment, written independently
    pa, u, xv = np.array(ea.start), np.array(ea.end) - np.array(ea.start), np.array(x)
    r = xv - (pa + np.clip((xv - pa) @ u / (u @ u), 0.0, 1.0) * u)
    e = float(np.linalg.norm(r))
    expect = min(gain * (min(e, me) - ea.dead_band_m), cap) if e > ea.dead_band_m else 0.0
    assert float(np.linalg.norm(f)) == pytest.approx(expect, rel=1e-9, abs=1e-9)
    assert float(np.linalg.norm(f)) <= cap * (1 + 1e-12)
    if expect > 0.0:
        assert np.allclose(f, expect * r / e, rtol=1e-9, atol=1e-9)  # along +r: outward


def test_check_stiffness_holds_error_augmentation_gain_to_the_robot_limit():
    ea = ErrorAugmentation(Z, (1.0, 0.0, 0.0), 400.0, 10.0)
    check_stiffness(as_field_set(ea), 400.0, "weakbot")
    with pytest.raises(ValueError,
                       match="ErrorAugmentation.gain_n_per_m = 400 N/m exceeds the 300 N/m "
                             "weakbot can render stably"):
        check_stiffness(as_field_set(GravityCompensation() + ea), 300.0, "weakbot")
    with pytest.raises(ValueError, match="Spring.stiffness_n_per_m = 800 N/m"):
        check_stiffness(as_field_set(Damper(400.0) + Spring(Z, 800.0, dead_band_m=0.1)),
                        300.0, "weakbot")


def test_damper_and_constant_force():
    assert Damper(8.0).force(Z, (0.1, -0.2, 0.0), 0.0) == pytest.approx((-0.8, 1.6, 0.0))
    assert ConstantForce((0.0, 0.0, -9.81)).force((1, 2, 3), (4, 5, 6), 7.0) == (0, 0, -9.81)


def test_plane_wall_pushes_out_only_when_penetrated_and_never_pulls():
    w = PlaneWall((0.0, 0.0, 0.1), (0.0, 0.0, 2.0), 2000.0, 5.0)  # normal normalised
    assert w.normal == (0.0, 0.0, 1.0)
    assert w.force((0.0, 0.0, 0.2), Z, 0.0) == Z
    assert w.force((0.0, 0.0, 0.09), Z, 0.0) == pytest.approx((0.0, 0.0, 20.0))
    # moving into the wall adds damping; moving out fast cannot make it pull
    assert w.force((0.0, 0.0, 0.09), (0.0, 0.0, -1.0), 0.0)[2] == pytest.approx(25.0)
    assert w.force((0.0, 0.0, 0.099), (0.0, 0.0, 10.0), 0.0) == Z


def test_box_wall_keeps_inside():
    b = BoxWall((-0.1, -0.1, -0.1), (0.1, 0.1, 0.1), 1000.0)
    assert b.force(Z, Z, 0.0) == Z
    f = b.force((0.12, -0.13, 0.0), Z, 0.0)
    assert f == pytest.approx((-20.0, 30.0, 0.0))


def test_channel_is_free_along_and_springy_across():
    c = Channel((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 500.0, 0.0, half_width_m=0.01)
    assert c.force((0.5, 0.005, 0.0), Z, 0.0) == Z  # inside the dead band
    assert c.force((0.5, 0.0, 0.0), (1.0, 0.0, 0.0), 0.0) == Z  # free along the axis
    f = c.force((0.5, 0.03, 0.0), Z, 0.0)
    assert f == pytest.approx((0.0, -10.0, 0.0))  # 500 N/m x (0.03 - 0.01) m
    f_end = c.force((1.2, 0.0, 0.0), Z, 0.0)  # beyond the end: pulled back to it
    assert f_end[0] == pytest.approx(-500.0 * (0.2 - 0.01))
    capped = Channel((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 500.0, 100.0, max_force_n=5.0)
    assert capped.force((0.5, 0.0, 0.3), Z, 0.0) == pytest.approx((0.0, 0.0, -5.0))
    # rushing towards the axis: the damping term is capped too
    f = capped.force((0.5, 0.0, 0.03), (0.0, 0.0, -1.0), 0.0)
    assert math.hypot(*f) == pytest.approx(5.0)


def test_fields_sum():
    s = Spring(Z, 100.0) + ConstantForce((1.0, 2.0, 3.0)) + Zero()
    assert isinstance(s, FieldSet)
    assert len(s.fields) == 2
    assert s.force((0.01, 0.0, 0.0), Z, 0.0) == pytest.approx((0.0, 2.0, 3.0))
    g = GravityCompensation(0.5, 0.25) + GravityCompensation(0.5, 0.25)
    assert g.gravity == (1.0, 0.5)
    with pytest.raises(ValueError, match="add up"):
        GravityCompensation(0.7) + GravityCompensation(0.7)


MAGNITUDES = [
    lambda bad: Spring(Z, bad),
    lambda bad: Spring(Z, 100.0, bad),
    lambda bad: Damper(bad),
    lambda bad: PlaneWall(Z, (0, 0, 1), bad),
    lambda bad: BoxWall((0, 0, 0), (1, 1, 1), bad),
    lambda bad: Channel(Z, (1, 0, 0), 100.0, bad),
    lambda bad: Channel(Z, (1, 0, 0), 100.0, 0.0, bad),
    lambda bad: GravityCompensation(bad),
    lambda bad: GravityCompensation(1.0, bad),
    lambda bad: Spring(Z, 100.0, dead_band_m=bad),
    lambda bad: ErrorAugmentation(Z, (1, 0, 0), bad, 10.0),
    lambda bad: ErrorAugmentation(Z, (1, 0, 0), 100.0, bad),
    lambda bad: ErrorAugmentation(Z, (1, 0, 0), 100.0, 10.0, bad),
    lambda bad: ErrorAugmentation(Z, (1, 0, 0), 100.0, 10.0, 0.0, bad),
]
COORDINATES = [
    lambda bad: Spring((0, 0, bad), 100.0),
    lambda bad: Spring(Z, 100.0, target_velocity=(bad, 0, 0)),
    lambda bad: ConstantForce((bad, 0, 0)),
    lambda bad: PlaneWall((0, bad, 0), (0, 0, 1), 100.0),
    lambda bad: BoxWall((0, 0, 0), (1, 1, bad), 100.0),
    lambda bad: Channel((bad, 0, 0), (1, 0, 0), 100.0),
    lambda bad: ErrorAugmentation((bad, 0, 0), (1, 0, 0), 100.0, 10.0),
    lambda bad: ErrorAugmentation(Z, (1, bad, 0), 100.0, 10.0),
]


@pytest.mark.parametrize("build", MAGNITUDES)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -1.0])
def test_bad_magnitudes_raise_at_construction(build, bad):
    with pytest.raises(ValueError, match="must"):
        build(bad)


@pytest.mark.parametrize("build", COORDINATES)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_coordinates_raise_at_construction(build, bad):
    with pytest.raises(ValueError, match="must"):
        build(bad)


@pytest.mark.parametrize("build,msg", [
    (lambda: PlaneWall(Z, Z, 100.0), "non-zero"),
    (lambda: BoxWall((0, 0, 0), (1, 0, 1), 100.0), "exceed"),
    (lambda: Channel(Z, Z, 100.0), "differ"),
    (lambda: Spring(Z, 1e9), "Spring.stiffness"),
    (lambda: Spring(Z, 10.0, max_force_n=0.0), "max_force"),
    (lambda: Spring("abc", 10.0), "3-vector"),
    (lambda: FieldSet(tuple(Damper(1.0) for _ in range(MAX_FIELDS + 1))), "at most"),
    (lambda: Spring(Z, 10.0, dead_band_m=1.5), r"Spring\.dead_band_m must be \[0, 1\]"),
    (lambda: ErrorAugmentation(Z, Z, 100.0, 10.0), "differ"),
])
def test_impossible_geometry_raises(build, msg):
    with pytest.raises(ValueError, match=msg):
        build()


_EA_FORCE = r"ErrorAugmentation\.max_force_n must be finite and in \(0, 20\] N \(.*not passive"
_EA_GAIN = r"ErrorAugmentation\.gain_n_per_m must be finite and in \[0, 500\] N/m \(.*not passive"
_EA_ERR = r"ErrorAugmentation\.max_error_m must be finite and in \(0, 0\.2\] m"
_EA_BAND = (r"ErrorAugmentation\.dead_band_m must be finite and in \[0, 0\.05\) m "
            r"\(below max_error_m\)")


@pytest.mark.parametrize("kwargs,msg", [
    ({"max_force_n": math.inf}, _EA_FORCE),  # unbounded: refused, unlike the passive fields
    ({"max_force_n": 20.5}, _EA_FORCE),
    ({"max_force_n": 0.0}, _EA_FORCE),
    ({"gain_n_per_m": 500.1}, _EA_GAIN),
    ({"gain_n_per_m": -10.0}, _EA_GAIN),
    ({"max_error_m": 0.25}, _EA_ERR),
    ({"max_error_m": 0.0}, _EA_ERR),
    ({"dead_band_m": 0.05}, _EA_BAND),  # a band as wide as the saturation: no force at all
    ({"dead_band_m": -0.01}, _EA_BAND),
    ({"gain_n_per_m": "lots"}, r"gain_n_per_m must be a number"),
])
def test_error_augmentation_refuses_unbounded_parameters(kwargs, msg):
    args = {"start": Z, "end": (0.3, 0.0, 0.0), "gain_n_per_m": 100.0, "max_force_n": 10.0}
    with pytest.raises(ValueError, match=msg):
        ErrorAugmentation(**(args | kwargs))


def test_error_augmentation_accepts_its_bounds():
    ea = ErrorAugmentation(Z, (0.3, 0.0, 0.0), 500.0, 20.0, 0.19, 0.2)
    assert (ea.gain_n_per_m, ea.max_force_n, ea.dead_band_m, ea.max_error_m) == (
        500.0, 20.0, 0.19, 0.2)
    assert ErrorAugmentation.code not in {cls.code for cls in (
        Spring, Damper, ConstantForce, PlaneWall, BoxWall, Channel, GravityCompensation)}


finite = st.floats(-10.0, 10.0, allow_nan=False)
pos = st.floats(0.0, 5000.0)
vec = st.tuples(finite, finite, finite)


@st.composite
def any_field(draw):
    kind = draw(st.integers(0, 7))
    if kind == 0:
        return Spring(draw(vec), draw(pos), draw(st.floats(0, 50)), draw(vec),
                      draw(finite), draw(st.one_of(st.just(math.inf), st.floats(1, 100))),
                      draw(st.one_of(st.just(math.inf), st.floats(0.01, 10))),
                      draw(st.one_of(st.just(0.0), st.floats(0, 1))), draw(st.booleans()))
    if kind == 1:
        return Damper(draw(st.floats(0, 100)))
    if kind == 2:
        return ConstantForce(draw(vec))
    if kind == 3:
        n = draw(vec)
        if math.hypot(*n) < 1e-3:
            n = (0.0, 0.0, 1.0)
        return PlaneWall(draw(vec), n, draw(pos), draw(st.floats(0, 50)))
    if kind == 4:
        lo = draw(vec)
        return BoxWall(lo, tuple(a + 0.5 for a in lo), draw(pos), draw(st.floats(0, 50)))
    if kind == 5:
        a = draw(vec)
        return Channel(a, tuple(x + 1.0 for x in a), draw(pos), draw(st.floats(0, 50)),
                       draw(st.floats(0, 0.5)),
                       draw(st.one_of(st.just(math.inf), st.floats(1, 100))))
    if kind == 6:
        a, b = draw(vec), draw(vec)
        if math.dist(a, b) < 1e-3:
            b = (a[0], a[1] + 1.0, a[2])
        me = draw(st.floats(1e-3, 0.2))
        return ErrorAugmentation(a, b, draw(st.floats(0, 500)), draw(st.floats(0.1, 20)),
                                 me * draw(st.floats(0, 0.99)), me)
    return GravityCompensation(draw(st.floats(0, 0.1)), draw(st.floats(0, 0.1)))


@settings(max_examples=300, deadline=None)
@given(st.lists(any_field(), min_size=0, max_size=MAX_FIELDS), vec, vec, finite)
def test_pack_unpack_round_trip_preserves_fields_and_forces(items, x, v, t):
    fs = FieldSet(tuple(items))
    back = unpack_fields(pack_fields(fs))
    assert [type(f) for f in back.fields] == [type(f) for f in fs.fields]
    assert np.allclose(pack_fields(back), pack_fields(fs), equal_nan=True, rtol=1e-15)
    assert np.allclose(back.force(x, v, t), fs.force(x, v, t))
    assert back.gravity == pytest.approx(fs.gravity)


def test_new_parameters_survive_packing():
    fs = (Spring((0.1, 0.2, 0.3), 300.0, 5.0, (0.01, 0.0, 0.0), 1.0, 30.0, 4.0, 0.015, True)
          + ErrorAugmentation((0.1, 0.0, 0.0), (0.4, 0.1, 0.0), 150.0, 12.0, 0.004, 0.03))
    back = unpack_fields(pack_fields(fs))
    assert back.fields == fs.fields  # frozen dataclasses: every parameter equal
    assert all(len(f.pack()) <= SLOT_FLOATS - 1 for f in fs.fields)
    x, v = (0.25, 0.03, 0.01), (0.1, -0.1, 0.0)
    assert back.force(x, v, 2.0) == fs.force(x, v, 2.0)


def test_local_springs_report_their_gains_where_the_force_grows() -> None:
    """`Spring(local=True)`: (k, b) where the plain law acts; (0, 0) in the dead band,
    while the cap holds the force, and for an ordinary spring; a set sums its local
    springs and is None without any."""
    x, v = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    s = Spring((0.01, 0.0, 0.0), 800.0, 40.0, local=True)
    assert s.local_gains(x, v, 0.0) == (800.0, 40.0)
    assert s.force(x, v, 0.0) == Spring((0.01, 0.0, 0.0), 800.0, 40.0).force(x, v, 0.0)
    assert Spring((0.01, 0.0, 0.0), 800.0, 40.0).local_gains(x, v, 0.0) == (0.0, 0.0)
    capped = Spring((0.1, 0.0, 0.0), 800.0, 40.0, max_force_n=20.0, local=True)
    assert capped.local_gains(x, v, 0.0) == (0.0, 0.0)  # 80 N asked, 20 N given
    assert capped.local_gains((0.09, 0.0, 0.0), v, 0.0) == (800.0, 40.0)  # 8 N
    band = Spring((0.01, 0.0, 0.0), 800.0, 40.0, dead_band_m=0.02, local=True)
    assert band.local_gains(x, v, 0.0) == (0.0, 0.0)
    assert band.local_gains((-0.02, 0.0, 0.0), v, 0.0) == (800.0, 40.0)
    fs = s + Spring(Z, 200.0, 10.0, local=True) + Spring(Z, 500.0) + Damper(5.0)
    assert fs.local_gains(x, v, 0.0) == (1000.0, 50.0)
    assert FieldSet((Spring(Z, 500.0), Damper(5.0))).local_gains(x, v, 0.0) is None
    with pytest.raises(ValueError, match="Spring.local must be True or False"):
        Spring(Z, 100.0, local=2)


def test_a_field_too_big_for_its_slot_is_refused_when_packed():
    class Big(Field):
        code = 99

        def pack(self) -> list[float]:
            return [0.0] * SLOT_FLOATS

    with pytest.raises(ValueError, match=f"at most {SLOT_FLOATS - 1}"):
        pack_fields(FieldSet((Big(),)))


def test_corrupt_buffer_is_rejected():
    buf = pack_fields(Spring(Z, 100.0))
    buf[4] = -5.0  # negative stiffness
    with pytest.raises(ValueError, match="stiffness"):
        unpack_fields(buf)
    buf = pack_fields(Zero())
    buf[0] = 42.0
    with pytest.raises(ValueError, match="unknown field code"):
        unpack_fields(buf)
    buf = pack_fields(ErrorAugmentation(Z, (1.0, 0.0, 0.0), 100.0, 10.0))
    buf[8] = math.inf  # an unbounded error-augmentation force
    with pytest.raises(ValueError, match="max_force_n"):
        unpack_fields(buf)
    buf = pack_fields(Spring(Z, 100.0, dead_band_m=0.01))
    buf[12] = -0.01  # a negative dead band
    with pytest.raises(ValueError, match="dead_band_m"):
        unpack_fields(buf)
