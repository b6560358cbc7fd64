"""The compiled reference the benchmarks measure their timings against: one `pin.aba`.

These VMs drift by 40 % between minutes, so a benchmark reports its timings also as a
ratio to this reference, measured in the same run (benchmarks/headless.py,
benchmarks/can_loop.py).
"""

from __future__ import annotations

import time

import numpy as np


def aba_us_p50(model, q: np.ndarray, n: int = 5000) -> float:
    """Median µs of one `pin.aba` on the Pinocchio `model` at posture `q` [rad], at rest
    and with no torque (200 calls of warm-up first)."""
    import pinocchio as pin

    data = model.createData()
    q = np.asarray(q, dtype=float).copy()
    v, tau = np.zeros(model.nv), np.zeros(model.nv)
    out = np.empty(n)
    perf = time.perf_counter
    for i in range(-200, n):
        t0 = perf()
        pin.aba(model, data, q, v, tau)
        if i >= 0:
            out[i] = perf() - t0
    return float(np.median(out) * 1e6)
