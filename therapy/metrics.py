"""Kinematic movement metrics computed from a trial's sampled hand path.

Pure functions of arrays (positions [m], speeds [m/s], times [s]); nothing here reads a
device. Definitions:
- path-length ratio: travelled path length over the straight distance between the first
  and the last sample (1 for a straight reach; Kinarm's "path length ratio"); for a trial
  made of several movements (reach, then carry) the straight reference is the polyline
  from the first sample through the given via points (where the goal changed) to the last;
- movement time: from movement onset to offset, both where the speed crosses a fraction
  (default 10 %) of its peak (the common onset rule in reaching studies, e.g. Kinarm);
- peak speed: the largest sampled speed;
- SPARC, the spectral arc length, and LDLJ, the log dimensionless jerk of the speed
  profile: Balasubramanian, Melendez-Calderon, Roby-Brami, Burdet, "On the analysis of
  movement smoothness", J NeuroEng Rehabil 12:112, 2015 (both reproduce the paper's
  values for exp(−5t²), t = −1 … 0.99, fs = 100 Hz: −1.41403 and −5.81636);
- velocity peaks: local maxima of the speed above a fraction of its peak (a count of
  sub-movements, Kinarm's "speed maxima count");
- workspace volume: the volume of the convex hull of reached points (scipy's Qhull).
"""

from __future__ import annotations

import math

import numpy as np


def _path(xyz: np.ndarray) -> np.ndarray:
    p = np.asarray(xyz, dtype=float)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"a path must be an (N, 2) or (N, 3) array of positions [m], "
                         f"got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("a path must hold only finite positions")
    return p


def path_length(xyz: np.ndarray) -> float:
    """Travelled length of the sampled path [m]."""
    p = _path(xyz)
    if len(p) < 2:
        return 0.0
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))


def path_length_ratio(xyz: np.ndarray, via: np.ndarray | None = None,
                      min_distance_m: float = 1e-3) -> float:
    """Path length over the straight reference (start → via points → end; ≥ 1); NaN when
    the reference is shorter than `min_distance_m`, where the ratio means nothing."""
    p = _path(xyz)
    if len(p) < 2:
        return math.nan
    ref = p[[0, -1]] if via is None or len(via) == 0 else np.vstack(
        [p[:1], _path(np.atleast_2d(via)), p[-1:]])
    straight = path_length(ref)
    if straight < min_distance_m:
        return math.nan
    return max(1.0, path_length(p) / straight)


def peak_speed(speed: np.ndarray) -> float:
    """The largest sampled speed [m/s] (0 for no samples)."""
    s = np.asarray(speed, dtype=float)
    return float(np.max(s)) if s.size else 0.0


def movement_time(t: np.ndarray, speed: np.ndarray, onset_fraction: float = 0.1) -> float:
    """Time [s] from the first to the last sample whose speed exceeds `onset_fraction` of
    the peak speed; 0 when the hand never moved."""
    t = np.asarray(t, dtype=float)
    s = np.asarray(speed, dtype=float)
    if t.shape != s.shape or t.ndim != 1:
        raise ValueError(f"t and speed must be 1-D arrays of one length, got {t.shape} and "
                         f"{s.shape}")
    if not 0.0 < onset_fraction < 1.0:
        raise ValueError(f"onset_fraction must be in (0, 1), got {onset_fraction}")
    if s.size == 0 or float(np.max(s)) <= 0.0:
        return 0.0
    above = np.flatnonzero(s > onset_fraction * float(np.max(s)))
    return float(t[above[-1]] - t[above[0]])


def _speed(speed: np.ndarray, fs: float) -> np.ndarray:
    v = np.asarray(speed, dtype=float)
    if v.ndim != 1 or v.size < 3:
        raise ValueError(f"speed must be a 1-D profile of at least 3 samples, got shape "
                         f"{v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError("speed must hold only finite values")
    if not (math.isfinite(fs) and fs > 0):
        raise ValueError(f"fs must be a positive sampling rate [Hz], got {fs}")
    if float(np.max(np.abs(v))) == 0.0:
        raise ValueError("speed is zero throughout: smoothness is undefined")
    return v


def sparc(speed: np.ndarray, fs: float, padlevel: int = 4, fc: float = 10.0,
          amp_th: float = 0.05) -> float:
    """Spectral arc length of a speed profile [dimensionless, ≤ 0; closer to 0 is
    smoother] (Balasubramanian et al. 2015): the magnitude spectrum, zero-padded to
    2^(⌈log2 N⌉ + padlevel) points and normalised by its maximum, is kept up to `fc` [Hz]
    and then cut to the last frequency whose magnitude is ≥ `amp_th`; SPARC is minus the
    arc length of that curve with the frequency axis normalised by its span."""
    v = _speed(speed, fs)
    nfft = int(2 ** (math.ceil(math.log2(len(v))) + padlevel))
    f = np.arange(nfft) * (fs / nfft)
    mag = np.abs(np.fft.fft(v, nfft))
    mag = mag / mag.max()
    keep = f <= fc
    f_sel, m_sel = f[keep], mag[keep]
    above = np.flatnonzero(m_sel >= amp_th)
    f_sel, m_sel = f_sel[above[0]:above[-1] + 1], m_sel[above[0]:above[-1] + 1]
    if len(f_sel) < 2:
        return 0.0
    df = np.diff(f_sel) / (f_sel[-1] - f_sel[0])
    return float(-np.sum(np.sqrt(df * df + np.diff(m_sel) ** 2)))


def ldlj(speed: np.ndarray, fs: float) -> float:
    """Log dimensionless jerk of a speed profile (Balasubramanian et al. 2015):
    −ln( T³ / v_peak² · Σ (d²v/dt²)² · dt ), T = N/fs the duration, the derivative by
    second differences [dimensionless; closer to 0 is smoother]."""
    v = _speed(speed, fs)
    dt = 1.0 / fs
    duration = len(v) * dt
    jerk = np.diff(v, 2) / (dt * dt)
    dj = duration ** 3 / float(np.max(np.abs(v))) ** 2 * float(np.sum(jerk * jerk)) * dt
    if not dj > 0.0:
        raise ValueError("speed has no jerk (a constant or linear profile: no movement "
                         "to measure): LDLJ is undefined")
    return float(-math.log(dj))


def velocity_peaks(speed: np.ndarray, min_fraction: float = 0.1) -> int:
    """Local maxima of the speed above `min_fraction` of its peak (sub-movements)."""
    s = np.asarray(speed, dtype=float)
    if s.ndim != 1:
        raise ValueError(f"speed must be 1-D, got shape {s.shape}")
    if not 0.0 <= min_fraction < 1.0:
        raise ValueError(f"min_fraction must be in [0, 1), got {min_fraction}")
    if s.size < 3 or float(np.max(s)) <= 0.0:
        return 0
    mid = s[1:-1]
    is_peak = (mid > s[:-2]) & (mid >= s[2:]) & (mid >= min_fraction * float(np.max(s)))
    return int(np.count_nonzero(is_peak))


def workspace_volume(points: np.ndarray) -> float:
    """Volume [m³] of the convex hull of reached points (N, 3); 0 for fewer than 4 points
    or points that span no volume (all on a plane)."""
    from scipy.spatial import ConvexHull, QhullError

    p = _path(points)
    if p.shape[1] != 3:
        raise ValueError(f"workspace_volume needs (N, 3) points [m], got {p.shape}")
    if len(p) < 4:
        return 0.0
    try:
        return float(ConvexHull(p).volume)
    except QhullError:  # coplanar or collinear: no volume
        return 0.0
