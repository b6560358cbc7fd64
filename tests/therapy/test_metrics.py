"""Movement metrics against closed-form values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from therapy import metrics


def test_path_length_ratio_straight_and_semicircle() -> None:
    line = np.linspace([0, 0, 0], [0.3, 0, 0], 200)
    assert metrics.path_length_ratio(line) == pytest.approx(1.0, abs=1e-12)
    th = np.linspace(0, math.pi, 2001)
    arc = np.c_[0.1 * np.cos(th), 0.1 * np.sin(th), np.zeros_like(th)]
    assert metrics.path_length_ratio(arc) == pytest.approx(math.pi / 2, rel=1e-5)
    assert math.isnan(metrics.path_length_ratio(np.zeros((5, 3))))  # no displacement


def test_movement_time_of_a_minimum_jerk_reach() -> None:
    """Speed of a minimum-jerk reach of duration T: v ∝ s²(1 − s)²; it exceeds 10 % of
    its peak (at s = 0.5) where s(1 − s) > √0.1 · ¼, i.e. for s in [0.0865, 0.9135]:
    0.8269·T."""
    T = 1.2
    t = np.linspace(0, T, 12001)
    s = t / T
    v = 30 * s**2 * (1 - s) ** 2 * 0.3 / T
    assert metrics.movement_time(t, v) == pytest.approx(0.8269 * T, abs=2e-3)
    assert metrics.peak_speed(v) == pytest.approx(1.875 * 0.3 / T, rel=1e-6)
    assert metrics.movement_time(t, np.zeros_like(t)) == 0.0


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="path must be"):
        metrics.path_length_ratio(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        metrics.path_length(np.array([[0, 0, 0], [np.nan, 0, 0]]))
    with pytest.raises(ValueError, match="one length"):
        metrics.movement_time(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match="onset_fraction"):
        metrics.movement_time(np.zeros(3), np.zeros(3), 1.5)


def test_path_length_ratio_through_via_points() -> None:
    """A pick-and-place: out 0.3 m and back along the same line is a perfect path when
    the reference passes through the pick point, and meaningless without it."""
    out = np.linspace([0, 0, 0], [0.3, 0, 0], 100)
    path = np.vstack([out, out[::-1]])
    assert metrics.path_length_ratio(path, via=np.array([[0.3, 0, 0]])) == pytest.approx(1.0)
    assert math.isnan(metrics.path_length_ratio(path))


def test_sparc_and_ldlj_reproduce_the_published_values() -> None:
    """Balasubramanian et al. 2015: exp(−5t²), t = −1, −0.99, …, 0.99 at fs = 100 Hz."""
    t = np.arange(-1.0, 1.0, 0.01)
    assert len(t) == 200
    v = np.exp(-5.0 * t**2)
    assert metrics.sparc(v, 100.0) == pytest.approx(-1.41403, abs=5e-6)
    assert metrics.ldlj(v, 100.0) == pytest.approx(-5.81636, abs=5e-6)


def test_two_submovements_are_less_smooth_and_counted() -> None:
    t = np.arange(0.0, 2.0, 0.01)
    one = np.exp(-((t - 1.0) ** 2) / 0.05)
    two = np.exp(-((t - 0.7) ** 2) / 0.02) + np.exp(-((t - 1.3) ** 2) / 0.02)
    assert metrics.sparc(two, 100.0) < metrics.sparc(one, 100.0)
    assert metrics.ldlj(two, 100.0) < metrics.ldlj(one, 100.0)
    assert metrics.velocity_peaks(one) == 1 and metrics.velocity_peaks(two) == 2
    with pytest.raises(ValueError, match="zero throughout"):
        metrics.sparc(np.zeros(50), 100.0)
    with pytest.raises(ValueError, match="positive sampling rate"):
        metrics.ldlj(one, 0.0)
    # no jerk at all: −ln(0) has no value, and says so instead of a math domain error
    for flat in (np.full(50, 0.15), np.arange(1.0, 51.0) / 64.0):  # exact in binary
        with pytest.raises(ValueError, match="no jerk"):
            metrics.ldlj(flat, 100.0)


def test_workspace_volume_of_known_shapes() -> None:
    import itertools

    cube = np.array(list(itertools.product((0.0, 0.2), repeat=3)))
    assert metrics.workspace_volume(cube) == pytest.approx(0.008)
    rng = np.random.default_rng(0)
    inside = rng.uniform(0.0, 0.2, (200, 3))
    assert metrics.workspace_volume(np.vstack([cube, inside])) == pytest.approx(0.008)
    flat = np.c_[rng.uniform(size=(20, 2)), np.zeros(20)]
    assert metrics.workspace_volume(flat) == 0.0
    assert metrics.workspace_volume(cube[:3]) == 0.0
