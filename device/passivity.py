"""Passivity of what the servo renders: the stiffness bound at a posture, the scale that
keeps the summed stiffness under it, and a time-domain passivity observer with its
passivity controller. Pure functions on floats; the servo loop (`device.servo`) calls them
once per tick.

**The bound at a posture** (Colgate & Schenkel, "Passivity of a class of sampled-data
systems: application to haptic interfaces", J. Robotic Systems 14(1), 1997; REFERENCES.md
"Haptic stability"): a virtual wall of stiffness K and virtual damping B, sampled at T
and held by the drives, is passive on a device with physical damping b when
b > K·T/2 + |B|. The device's b is its joints' viscous friction B_q = diag(viscous)
[N·m·s/rad] seen at the handle. Moving the handle at ẋ with the least dissipation the
joints allow (any joint motion q̇ with J q̇ = ẋ; the minimum-dissipation one is
q̇ = B_q⁻¹Jᵀ(J B_q⁻¹ Jᵀ)⁻¹ẋ, which is also every q̇ of a non-redundant robot) dissipates
ẋᵀ(J B_q⁻¹ Jᵀ)⁻¹ẋ, so the Cartesian damping along the worst direction is

    b_min(q) = 1 / λ_max(J(q) B_q⁻¹ J(q)ᵀ)       [N·s/m]
    K_pass(q) = 2·b_min(q) / T                    [N/m]

(no matrix inverse: finite at a singular J too, where one direction cannot move at all).
The device's inertia does not enter the passivity condition — passivity holds for any
mass (Colgate & Schenkel); mass decides only how fast an oscillation above the bound
grows. Inertia bounds the passivity controller's damping instead (below).

**Summed stiffness.** Each field reports a bound on the norm of its current stiffness
matrix ∂F/∂x (`Field.active_stiffness_n_per_m`: 0 for a wall not in contact, the spring's
k outside its dead band, ...). Norms add (triangle inequality), so the sum bounds the
summed stiffness along every direction, and K_sum ≤ 0.9·K_pass(q) suffices whatever the
fields' directions. Above it the stiff fields' force is scaled by `stiffness_scale` =
0.9·K_pass(q)/K_sum.

**Passivity observer and controller** (Hannaford & Ryu, "Time-domain passivity control of
haptic interfaces", IEEE Trans. Robotics and Automation 18(1):1–10, 2002): the observer
sums the energy that flows into a one-port, E = Σ f·v·ΔT; while E < 0 the one-port has
generated energy and the controller adds a variable damper α = −E/(ΔT·|v|²) that
dissipates it in the next period. Here the port is at the joints, not at the handle: the
drives hold a joint torque over each period, so the work of the held torque over a period
is exactly τ_held·Δq with Δq from the encoders, whereas a Cartesian F·v·ΔT would need the
force the held torque makes while J changes within the period (for the field's share the
two agree to first order: τ·Δq = F·JΔq). The torque is everything the servo writes
(field, null-space posture, gravity compensation). The one-port is *the sampling*: the
difference between the torque the drives held and the continuous-time law it samples, in
parallel with the joints' viscous friction. Per period, from q_{n−1} to q_n with
Δq = q_n − q_{n−1} and T_n its duration:

    ΔE_n = ½(τ_law,n−1 + τ_law,n)·Δq − τ_held,n−1·Δq + Δqᵀ B_q Δq / T_n
    E_n  = min(E_{n−1} + ΔE_n, E_max)

The first term is the work the continuous-time law would have done along the step
(trapezoidal rule), the second the work actually done, the third a lower bound on what the
viscous friction dissipated over the step (by Cauchy–Schwarz, ∫ q̇ᵀB_q q̇ dt ≥ ΔqᵀB_qΔq/T
for any path covering Δq in T). For a linear spring the first two give −½ΔqᵀJᵀKJΔq
(the zero-order hold's energy leak), so ΔE ≥ 0 exactly when B_q/T ≥ ½JᵀKJ: the observer
and the bound above are the same condition. Why not the plain port energy Σ τ·q̇·ΔT:
several fields are active by design — a spring to a moving reference (assist, passive
mode) or error augmentation does positive work on the arm, and a field switched on away
from the hand releases energy it never received — and would read as "generated" and be
damped away; the designed energy flow is the law's, checked by its own bounds
(`device.fields`), and only what sampling adds is observed.

E is a bounded tank: it starts full at E_max when the device is released and never holds
more, so credit from a long dissipative session cannot blind the observer; the sampled
rendering may inject at most E_max beyond what friction dissipates. While E_n < 0 the
controller adds τ_pc = −α·q̇_n with α = min(−E_n / (T·q̇_n·q̇_n), α_max); its work in the
next period enters ΔE through τ_held and brings E back to ≥ 0. α_max = ½·min(armature)/T:
the mass matrix M(q) = M_links(q) + diag(armature) ≥ min(armature)·I, so a held damper
α ≤ α_max removes at most half of any velocity per period (a sampled damper with
α·T/m > 2 would itself oscillate). The torque limits apply on top (`device.servo`).

Units: q [rad], q̇ [rad/s], τ [N·m], energy [J], T [s], stiffness [N/m], damping [N·s/m]
at the handle, [N·m·s/rad] at the joints.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

#: Fraction of the passivity bound the summed stiffness may use (the refusal limit's 0.9).
STIFFNESS_MARGIN = 0.9
#: The observer's energy tank [J]: its content at release and its ceiling. An oscillation
#: can gain at most this beyond friction before the controller acts: 1 mJ is the energy of
#: a 1.2 mm contact oscillation on a 1.5 kN/m wall (½·K·A²).
ENERGY_TANK_J = 1e-3
#: α_max = ALPHA_MAX_FRACTION · min(armature) / T (see the module docstring).
ALPHA_MAX_FRACTION = 0.5


def lambda_max_sym3(a00: float, a01: float, a02: float, a11: float, a12: float,
                    a22: float) -> float:
    """The largest eigenvalue of the symmetric 3×3 matrix [[a00 a01 a02] [a01 a11 a12]
    [a02 a12 a22]], in closed form (the trigonometric solution of the characteristic
    cubic): a few float operations, no LAPACK call. Its error is O(√ε)·‖A‖ (~1e-8
    relative) where eigenvalues coincide (acos is steep at ±1), far inside the bound's
    10 % margin."""
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    if p1 == 0.0:
        return max(a00, a11, a22)
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = math.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1) / 6.0)
    if p == 0.0:  # off-diagonal terms below the smallest float's square root
        return max(a00, a11, a22)
    # det((A − qI)/p)/2, scaled before the product so that p³ cannot underflow
    c00, c11, c22, c01, c02, c12 = b00 / p, b11 / p, b22 / p, a01 / p, a02 / p, a12 / p
    r = 0.5 * (c00 * (c11 * c22 - c12 * c12) - c01 * (c01 * c22 - c12 * c02)
               + c02 * (c01 * c12 - c11 * c02))
    r = -1.0 if r < -1.0 else (1.0 if r > 1.0 else r)
    return q + 2.0 * p * math.cos(math.acos(r) / 3.0)


def cartesian_damping_min(J: np.ndarray, inv_viscous: np.ndarray) -> float:
    """b_min = 1/λ_max(J B_q⁻¹ Jᵀ) [N·s/m]: the smallest damping the joints' viscous
    friction gives at the handle, along its worst direction. `J` is the 3×nv linear
    Jacobian [m/rad], `inv_viscous` the joints' 1/viscous [rad/(N·m·s)], all > 0. A
    handle that cannot move at all (J = 0) has infinite damping."""
    lam = lambda_max_sym3(*handle_mobility(np.asarray(J, dtype=float).tolist(),
                                           np.asarray(inv_viscous, dtype=float).tolist()))
    if not lam > 0.0:  # J = 0 (or NaN, which the servo rules out before): no motion
        return math.inf if lam == 0.0 else 0.0
    return 1.0 / lam


def handle_mobility(J_rows: Sequence[Sequence[float]], inv_viscous: Sequence[float]
                    ) -> tuple[float, float, float, float, float, float]:
    """The upper triangle (a00, a01, a02, a11, a12, a22) of A = J B_q⁻¹ Jᵀ [m/(N·s)], the
    handle's mobility through the joints' viscous friction (a force F at the handle moves
    the friction-loaded joints at q̇ = B_q⁻¹JᵀF, the handle at ẋ = A·F), in floats:
    `J_rows` the Jacobian's three rows, `inv_viscous` the joints' 1/viscous."""
    r0, r1, r2 = J_rows
    a00 = a01 = a02 = a11 = a12 = a22 = 0.0
    for x, y, z, w in zip(r0, r1, r2, inv_viscous, strict=True):
        xw, yw, zw = x * w, y * w, z * w
        a00 += xw * x
        a01 += xw * y
        a02 += xw * z
        a11 += yw * y
        a12 += yw * z
        a22 += zw * z
    return (a00, a01, a02, a11, a12, a22)


def stiffness_scale_at(J_rows: Sequence[Sequence[float]], inv_viscous: Sequence[float],
                       period_s: float, k_sum_n_per_m: float,
                       margin: float = STIFFNESS_MARGIN) -> float:
    """`stiffness_scale(k_sum, passivity_bound(J))` as the servo evaluates it each tick:
    K_sum ≤ margin·2/(T·λ_max(A)) ⟺ λ_max(A) ≤ 2·margin/(T·K_sum) =: λ_lim, tested first
    on the trace (A ⪰ 0, so λ_max ≤ trace A: a sufficient test with no eigenvalue), then on
    λ_max itself; the scale is λ_lim/λ_max when it fails. No stiffness: 1, and A is not
    even built."""
    if k_sum_n_per_m <= 0.0:
        return 1.0
    a00, a01, a02, a11, a12, a22 = handle_mobility(J_rows, inv_viscous)
    lam_lim = 2.0 * margin / (period_s * k_sum_n_per_m)
    if a00 + a11 + a22 <= lam_lim:
        return 1.0
    lam = lambda_max_sym3(a00, a01, a02, a11, a12, a22)
    if lam <= lam_lim:
        return 1.0
    if not lam < math.inf:  # NaN or inf: the bound is unknown or 0, render nothing stiff
        return 0.0
    return lam_lim / lam


def passivity_bound_n_per_m(J: np.ndarray, inv_viscous: np.ndarray, period_s: float) -> float:
    """K_pass(q) = 2·b_min(q)/T [N/m]: the stiffest sampled field that is passive at the
    posture whose Jacobian is `J` (Colgate & Schenkel's b > K·T/2, worst direction)."""
    return 2.0 * cartesian_damping_min(J, inv_viscous) / period_s


def stiffness_scale(k_sum_n_per_m: float, bound_n_per_m: float,
                    margin: float = STIFFNESS_MARGIN) -> float:
    """The factor (0..1] for the stiff fields' force that keeps the summed stiffness
    `k_sum_n_per_m` within `margin` × the bound: 1 while K_sum ≤ margin·bound, else
    margin·bound/K_sum. A non-finite or negative bound scales to 0 (nothing stiff is
    rendered where the bound is unknown)."""
    if k_sum_n_per_m <= 0.0:
        return 1.0
    limit = margin * bound_n_per_m
    if not limit >= 0.0:  # NaN
        return 0.0
    if k_sum_n_per_m <= limit:
        return 1.0
    return limit / k_sum_n_per_m


def alpha_max_nms_per_rad(armature: Sequence[float], period_s: float,
                          fraction: float = ALPHA_MAX_FRACTION) -> float:
    """The passivity controller's largest damping [N·m·s/rad]: fraction·min(armature)/T,
    so that the held damper removes at most `fraction` of any joint velocity per period."""
    m = min(float(a) for a in armature)
    if not (m > 0.0 and period_s > 0.0 and 0.0 < fraction <= 1.0):
        raise ValueError(f"alpha_max needs armature > 0, period > 0 and 0 < fraction <= 1, "
                         f"got min armature {m!r}, period {period_s!r}, fraction {fraction!r}")
    return fraction * m / period_s


def observe_energy(energy_j: float, tau_law_prev: Sequence[float],
                   tau_law: Sequence[float], tau_held_prev: Sequence[float],
                   q_prev: Sequence[float], q: Sequence[float], viscous: Sequence[float],
                   period_s: float, tank_j: float = ENERGY_TANK_J) -> float:
    """One passivity-observer step: E_n = min(E_{n−1} + ΔE_n, tank) with
    ΔE_n = ½(τ_law,n−1 + τ_law,n)·Δq − τ_held,n−1·Δq + ΔqᵀB_qΔq/T (module docstring).

    `tau_law_prev`, `tau_law`: the continuous law's joint torque [N·m] at the previous and
    the current reading; `tau_held_prev`: the torque the drives held over the period;
    `q_prev`, `q`: the joint positions [rad] read at its start and end (Δq = q − q_prev);
    `viscous`: B_q [N·m·s/rad]; `period_s`: the period's duration [s] (> 0). Positive ΔE:
    the one-port absorbed energy."""
    de = 0.0
    inv_t = 1.0 / period_s
    for lp, ln, hp, a, b, c in zip(tau_law_prev, tau_law, tau_held_prev, q_prev, q, viscous,
                                   strict=True):
        d = b - a
        de += ((0.5 * (lp + ln) - hp) + c * d * inv_t) * d
    e = energy_j + de
    return tank_j if e > tank_j else e


def control_damping(energy_j: float, v: Sequence[float], period_s: float,
                    alpha_max: float) -> float:
    """The passivity controller's damping α [N·m·s/rad] for the next period: 0 while
    E ≥ 0 or the joints are at rest (nothing to damp, and α would be unbounded), else
    α = −E/(T·|q̇|²) — the damper −α·q̇ held for T dissipates α·|q̇|²·T = −E — capped at
    `alpha_max`."""
    if energy_j >= 0.0:
        return 0.0
    v2 = 0.0
    for x in v:
        v2 += x * x
    if v2 == 0.0:
        return 0.0
    alpha = -energy_j / (period_s * v2)
    return alpha_max if alpha > alpha_max else alpha
