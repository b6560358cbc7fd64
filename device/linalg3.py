"""Small linear algebra in Python floats for the servo tick: 3 × 3 systems (the handle's
J·Jᵀ) solved at a third of `np.linalg.solve`'s cost at this size. Pure functions."""

from __future__ import annotations

import math

import numpy as np


def solve3(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """x with a·x = b for a 3 × 3 matrix, by Cramer's rule in floats (a third of the cost
    of `np.linalg.solve` at this size). A singular `a` (|det| ≤ 1e-12 · max|a_ij|³)
    gives NaN."""
    (a0, a1, a2), (a3, a4, a5), (a6, a7, a8) = a.tolist()
    b0, b1, b2 = b.tolist()
    c0 = a4 * a8 - a5 * a7
    c1 = a5 * a6 - a3 * a8
    c2 = a3 * a7 - a4 * a6
    det = a0 * c0 + a1 * c1 + a2 * c2
    scale = max(abs(a0), abs(a1), abs(a2), abs(a3), abs(a4), abs(a5), abs(a6), abs(a7),
                abs(a8))
    if abs(det) <= 1e-12 * scale * scale * scale:  # singular to working precision
        return (math.nan, math.nan, math.nan)
    inv = 1.0 / det
    x0 = (b0 * c0 + a1 * (a5 * b2 - b1 * a8) + a2 * (b1 * a7 - a4 * b2)) * inv
    x1 = (a0 * (b1 * a8 - a5 * b2) + b0 * c1 + a2 * (a3 * b2 - b1 * a6)) * inv
    x2 = (a0 * (a4 * b2 - b1 * a7) + a1 * (b1 * a6 - a3 * b2) + b0 * c2) * inv
    return (x0, x1, x2)
