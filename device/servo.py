"""The servo loop's tick and the in-process lockstep driver.

`ServoCore.tick(t)` is one servo period, the same code in both drivers:

    read backend → safety checks → evaluate the field (stiff part scaled to the
    passivity bound at the posture) → tau = J.T @ F (+ gravity, + the tracking
    feedforward's inverse dynamics) → clamp to tau_max
    → passivity observer (+ its damping, fitted to tau_max) → write backend

When the safety layer says the device may not move, the tick writes zero torque with the
brake engaged instead. The game watchdog lives here: if the game has not refreshed its
field for `game_timeout_s`, the Cartesian field fades to zero over `fade_out_s` (gravity
compensation stays, so the arm does not drop), then the device brakes and holds.

Redundant robots (more joints than the handle's three coordinates: exo5, wrex5) get a
posture term in the same tick: a joint-space spring-damper towards `q_home` projected
into the null space of the handle Jacobian, τ_ns = N·(K·(q_home − q) − D·v) with
N = I − J⁺J, J⁺ = Jᵀ(JJᵀ)⁻¹, and per-joint gains from the mass matrix at home
(K_i = ω²·M_ii, D_i = 2ζω·M_ii: each joint alone a 0.5 Hz, critically damped
oscillator, with floors of 5 N·m/rad and 0.5 N·m·s/rad, above the joints' Coulomb
friction over ~0.1 rad). It exerts no static force at the handle, so the fields feel the
same, and keeps the arm's free directions (elbow swivel, humeral rotation) from
drifting into the joint limits under Cartesian forces, as a person's own posture would.

**Local joint gains.** When the field has `Spring(local=True)` terms (passive mode's
tracking spring) and the backend `supports_local_gains` (AK motors in MIT mode), the
tick also sends per joint kp = g·k·(JᵀJ)_jj and kd = g·b·(JᵀJ)_jj — the diagonal of the
springs' joint-space stiffness Jᵀ(kI)J and damping, g the watchdog gain — which the
motor adds around the joint state just read: at that state its torque is exactly the
servo's (checked and clamped) τ; between ticks each joint's share of the spring acts at
the motor's own control rate on its fresh position instead of on a 1-period-old sample.
Not sent while the torque is being fitted into its limits, inside a spring's dead band
or while its force cap holds, or with the brake.

**Passivity** (`device.passivity`). A field is refused at `set_field` when it alone is
stiffer than `Robot.max_stiffness_n_per_m` (0.9 × the bound at home); in the tick, the
stiffness of everything active (`Field.active_stiffness_n_per_m`: a wall in contact, a
spring outside its dead band, …, times the watchdog gain) is summed and held under 0.9 ×
the passivity bound at the current posture, K_pass(q) = 2/(T·λ_max(J B⁻¹ Jᵀ)): above it
the stiff fields' force (springs, walls, channels, error augmentation) is scaled by
0.9·K_pass(q)/K_sum — at once, and back up at the fade-in rate, so the force never steps
up; dampers, constant forces and gravity compensation are never scaled, so the arm does
not drop — and `Reason.STIFFNESS_SCALED` is logged once per episode (status ok). Then a
passivity observer sums, per period, the energy the drives' held torque injected beyond
the continuous-time law it samples, less what the joints' viscous friction dissipated;
while that tank (1 mJ, full at release) is empty, the passivity controller adds a joint
damping −α·q̇, α = −E/(T·|q̇|²) ≤ α_max, fitted into the torque limits, and logs
`Reason.PASSIVITY_DAMPING` once per episode. Under the bound and with the tank not empty
the torque is the same, bit for bit, as without either.

A late period (over `overrun_s`) is a protective stop when the backend's plant runs
between ticks (hardware); a simulated plant waits for the loop, so there it is only
counted. `LockstepDriver` advances the core `n` ticks per `step(n)` in the caller's thread; time
is `tick × dt` — deterministic for a seed and faster than real time. The real-time driver
(`device.realtime`) runs the same core in its own process.
"""

from __future__ import annotations

import math

import numpy as np

from device.backend import Backend, BackendError, HumanInput
from device.fields import Field, FieldSet, as_field_set, check_stiffness
from device.linalg3 import solve3
from device.passive_motion import TRACK_MAX_FORCE_FRACTION, PassiveController
from device.passivity import (
    ENERGY_TANK_J,
    STIFFNESS_MARGIN,
    alpha_max_nms_per_rad,
    control_damping,
    observe_energy,
    stiffness_scale_at,
)
from device.robots.base import Robot
from device.safety import SafetyConfig, SafetyMonitor
from device.state import LEVEL_SOFTWARE, HandState, Reason, Status, StopEvent


def fit_torque(tau_g: np.ndarray, tau_f: np.ndarray, tau_max: list[float]) -> np.ndarray:
    """Fit gravity torque `tau_g` plus field torque `tau_f` into ±`tau_max` [N·m].

    Gravity compensation keeps its share and the field's torque is scaled by the largest
    s ∈ [0, 1] that fits (its direction kept); if gravity alone exceeds a limit, the sum
    is scaled down as a whole."""
    scale = 1.0
    for tg, tf, tm in zip(tau_g.tolist(), tau_f.tolist(), tau_max, strict=True):
        if abs(tg + tf) > tm and tf != 0.0:
            scale = min(scale, max(0.0, (math.copysign(tm, tf) - tg) / tf))
    tau = tau_g + scale * tau_f
    ratio = max(abs(a) / b for a, b in zip(tau.tolist(), tau_max, strict=True))
    return tau / ratio if ratio > 1.0 else tau


#: A passivity episode (stiffness scaled, or damping added) ends after this long without
#: either [s]; its event is logged once, when it starts.
PASSIVITY_EPISODE_QUIET_S = 1.0

#: Null-space posture of redundant robots: natural frequency [Hz] and damping ratio per
#: joint, and gain floors [N·m/rad], [N·m·s/rad].
POSTURE_HZ = 0.5
POSTURE_ZETA = 1.0
POSTURE_MIN_STIFFNESS_NM_PER_RAD = 5.0
POSTURE_MIN_DAMPING_NMS_PER_RAD = 0.5


def posture_gains(robot: Robot, hz: float = POSTURE_HZ, zeta: float = POSTURE_ZETA
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint posture stiffness [N·m/rad] and damping [N·m·s/rad] from the diagonal of
    the robot-plus-arm mass matrix at q_home (see the module docstring)."""
    import pinocchio as pin

    m = np.diag(pin.crba(robot.model_arm, robot.data_arm, robot.q_home)).copy()
    w = 2.0 * math.pi * hz
    return (np.maximum(w * w * m, POSTURE_MIN_STIFFNESS_NM_PER_RAD),
            np.maximum(2.0 * zeta * w * m, POSTURE_MIN_DAMPING_NMS_PER_RAD))


def null_space_torque(J: np.ndarray, q: np.ndarray, v: np.ndarray, q_rest: np.ndarray,
                      k: np.ndarray | float, d: np.ndarray | float) -> np.ndarray:
    """τ = N·(k·(q_rest − q) − d·v), N = I − J⁺J with J⁺ = Jᵀ(JJᵀ)⁻¹ (J: 3 × nv, nv > 3).
    Jᵀ-range components are removed, so J·τ = 0 and (JJᵀ)⁻¹J·τ = 0: no static force at
    the handle. At a singular J (JJᵀ not invertible) the null space is not defined: the
    term is zero there rather than non-finite."""
    tau0 = k * (q_rest - q) - d * v
    y = solve3(np.dot(J, J.T), np.dot(J, tau0))  # np.dot: @'s bits, ~1.5 µs less each
    if not math.isfinite(y[0] + y[1] + y[2]):
        return np.zeros_like(tau0)
    return tau0 - np.dot(J.T, np.array(y))


#: A new field that differs from the one it replaces by at most this much [N] at the last
#: reading is a refresh: no cross-fade (`ServoCore.set_field`). 0.25 N is below the
#: ~0.5 N a hand resolves at the arm's forces (a 7–10 % Weber fraction at 5 N).
FADE_MIN_STEP_N = 0.25


class ServoCore:
    """One robot's servo loop state: the active field, safety, and the last reading."""

    def __init__(self, backend: Backend, config: SafetyConfig | None = None,
                 dt_s: float = 1e-3, posture: bool = True) -> None:
        self.backend = backend
        self.robot = backend.robot
        self._overrun_matters = backend.plant_runs_between_ticks
        self.dt_s = float(dt_s)
        self.safety = SafetyMonitor(self.robot, config)
        self.config = self.safety.config
        nv = self.robot.nv
        self.tau_max = self.robot.tau_max
        if backend.torque_limits_nm is not None:  # the hardware may be weaker
            self.tau_max = np.minimum(self.tau_max,
                                      np.asarray(backend.torque_limits_nm, dtype=float))
        self._tau_max_l = self.tau_max.tolist()
        self.field: FieldSet = FieldSet(())
        self._grav = (0.0, 0.0)
        #: cross-fade after a switch: the step from the force and gravity fractions the
        #: device rendered to what the new field renders there, faded out over fade_in_s
        self._fade: tuple[tuple[float, float, float], tuple[float, float]] | None = None
        self._f_out = (0.0, 0.0, 0.0)  # the Cartesian field force of the last tick [N]
        self._g_out = (0.0, 0.0)  # and its gravity fractions
        self.t_switch = -math.inf
        self.t = 0.0
        self.t_refresh = 0.0
        self._t_last = 0.0
        self.gain = 0.0
        self.q = self.robot.q_home.copy()
        self.v = np.zeros(nv)
        self.x = self.robot.fk(self.q)
        self.xd = np.zeros(3)
        self.f = np.zeros(3)
        self.grip = 0.0
        self.grip_force_n = 0.0
        self.tau = np.zeros(nv)
        self.holding = True
        self.ticks = 0
        self.saturated_ticks = 0
        self._zero = np.zeros(nv)
        #: the null-space posture gains, for robots with more joints than 3
        self._posture = posture_gains(self.robot) if posture and nv > 3 else None
        #: local joint gains (kp, kd) sent with the last torque, or None (see below)
        self.local_gains: tuple[np.ndarray, np.ndarray] | None = None
        self._local_capable = bool(backend.supports_local_gains)
        # passivity (see "Passivity" in the module docstring and device.passivity); the
        # two switches exist to reproduce the behaviour without them in tests
        self.passivity_scaling = True
        self.passivity_control = True
        self._inv_viscous_l = (1.0 / self.robot.viscous).tolist()
        #: summed stiffness [N/m] below which no posture needs its bound evaluated
        self._k_floor = STIFFNESS_MARGIN * self.robot.passivity_bound_floor_n_per_m(self.dt_s)
        self._viscous_l = self.robot.viscous.tolist()
        self.alpha_max = alpha_max_nms_per_rad(self.robot.spec.armature, self.dt_s)
        #: the factor on the stiff fields' force (1: the field as it is)
        self.stiffness_scale = 1.0
        #: the observer's energy [J] and the controller's damping of the last tick
        self.passivity_energy_j = ENERGY_TANK_J
        self.passivity_alpha = 0.0
        self._pc_prev: tuple[list[float], list[float], list[float]] | None = None
        self._v_prev = np.zeros(nv)  # the joint velocity read last tick (local gains)
        self._episode_t = {Reason.STIFFNESS_SCALED: -math.inf,
                           Reason.PASSIVITY_DAMPING: -math.inf}
        #: the field set's passive-motion run, kept from tick to tick (see set_field)
        self.passive: PassiveController | None = None

    # ---------------------------------------------------------------- commands
    def set_field(self, field: Field, t: float | None = None, release: bool = True) -> None:
        """Install a new field and refresh the game watchdog.

        After start-up or a reset a new field is what releases the brake (then it fades
        in from zero); `release=False` installs it without releasing (a field that was
        sent before the latest reset). While running, the switch never steps the force:
        the difference between what the device rendered and what the new field renders
        at the last reading fades out over `fade_in_s` (a switch in the middle of a fade
        starts from the blended force, so fields sent every frame converge smoothly), except
        for a refresh that differs from the field it replaces by at most FADE_MIN_STEP_N at
        the last reading, which is rendered at once (its step is below what a hand feels,
        and fading every refresh would delay a moving field by ~fade_in_s/2). A field
        stiffer than the robot renders stably raises `ValueError` and changes nothing."""
        fs = as_field_set(field)
        check_stiffness(fs, self.robot.max_stiffness_n_per_m, self.robot.name)
        t = self.t if t is None else t
        motion = fs.passive
        ctrl = self.passive
        if motion is None:
            ctrl = None
        elif ctrl is None or ctrl.motion != motion:  # the same data re-sent: the same run
            ctrl = PassiveController(motion, TRACK_MAX_FORCE_FRACTION * self.config.force_limit_n)
        if self.safety.may_move:
            # fade from exactly what the device renders now — also in the middle of an
            # earlier fade — to the new field: the step between them, evaluated at the
            # last reading, decays to zero over fade_in_s
            # (the new field as this tick's stiffness scale renders it: the step is then
            # only the fields' difference, not the scale's)
            xl, vl, scale = self.x.tolist(), self.xd.tolist(), self.stiffness_scale
            nx, ny, nz = (fs.force(xl, vl, t) if scale == 1.0
                          else fs.force_scaled(xl, vl, t, scale))
            if ctrl is not None:  # a passive run renders through its controller
                if ctrl is not self.passive:
                    ctrl.update(t, tuple(self.f.tolist()), float(np.linalg.norm(self.f)), vl)
                cx, cy, cz = ctrl.force(xl, vl, scale)
                nx, ny, nz = nx + cx, ny + cy, nz + cz
            # a refresh of the same field (a moving reference, an assistance that changes
            # with the hand) differs from the field it replaces by less than
            # FADE_MIN_STEP_N there: it is rendered at once, any fade in progress going on
            # as it was; fading each refresh's small step would render the field's change
            # ~fade_in_s/2 late (a tracking spring's damping on a reference accelerating
            # at 0.15 m/s² then drags 0.6 N behind)
            old = self.field
            px, py, pz = (old.force(xl, vl, t) if scale == 1.0
                          else old.force_scaled(xl, vl, t, scale))
            if self.passive is not None:
                cx, cy, cz = self.passive.force(xl, vl, scale)
                px, py, pz = px + cx, py + cy, pz + cz
            dx, dy, dz = px - nx, py - ny, pz - nz
            if (dx * dx + dy * dy + dz * dz > FADE_MIN_STEP_N * FADE_MIN_STEP_N
                    or fs.gravity != old.gravity):
                ox, oy, oz = self._f_out
                (gd, ga), (od, oa) = fs.gravity, self._g_out
                self._fade = ((ox - nx, oy - ny, oz - nz), (od - gd, oa - ga))
                self.t_switch = t
        self.field = fs
        self.passive = ctrl
        self._grav = fs.gravity
        self.keepalive(t)
        if release and self.safety.field_arrived():
            self._fade = None  # released from the brake: fades in from zero instead

    def keepalive(self, t: float | None = None) -> None:
        """The game is alive: refresh the watchdog without changing the field."""
        self.t_refresh = self.t if t is None else t

    def estop(self, t: float | None = None) -> None:
        self.safety.estop(self.t if t is None else t)

    def reset(self, t: float | None = None) -> None:
        self.safety.reset(self.t if t is None else t)

    # -------------------------------------------------------------------- tick
    def tick(self, t: float, period_s: float | None = None) -> None:
        """Run one servo period at servo time t [s]; `period_s` is the measured time since
        the previous tick (real-time driver only) for the overrun check."""
        self.t = t
        dt_tick, self._t_last = t - self._t_last, t
        self.ticks += 1
        safety = self.safety
        cfg = self.config
        if period_s is not None and period_s > cfg.overrun_s and self._overrun_matters:
            safety.trip(t, LEVEL_SOFTWARE, Reason.OVERRUN, Status.PROTECTIVE_STOP, period_s)
        self.backend.servo_time_s = t
        try:
            s = self.backend.read()
        except BackendError as e:  # the backend says which stop (default: a fault)
            safety.trip(t, LEVEL_SOFTWARE, e.reason, e.status, e.detail)
            self._hold()
            return
        q, v, f = s.q, s.v, s.force_n
        x, J, xd = self.robot.hand_motion(q, v)  # the simulated plant reuses this pass
        dot = np.dot  # the same bits as @ for ~1.5 µs less a product at these sizes
        xl, vl = x.tolist(), xd.tolist()
        v0, v1, v2 = vl
        f0, f1, f2 = f.tolist()
        speed2, force2 = v0 * v0 + v1 * v1 + v2 * v2, f0 * f0 + f1 * f1 + f2 * f2
        qq = 0.0
        for a in q.tolist():
            qq += a * a
        # one finiteness test covers every reading: a NaN or inf in v makes xd so (inf
        # times an exact zero is NaN too), in f force2; q is tested itself, as a joint
        # whose angle moves neither x nor J (a roll about the handle axis) would hide it
        # (these sums feed only the checks, so Python's floats, not numpy's, are used)
        if not math.isfinite(speed2 + force2 + qq + s.grip + s.grip_force_n):
            safety.trip(t, LEVEL_SOFTWARE, Reason.SENSOR_NONFINITE, Status.PROTECTIVE_STOP)
            self._hold()
            return
        self.q, self.v, self.x, self.xd, self.f = q, v, x, xd, f
        self.grip, self.grip_force_n = s.grip, s.grip_force_n
        safety.check_motion(t, q, v, math.sqrt(speed2), math.sqrt(force2), s.hard_stop)
        # watchdog: fade the Cartesian field out after a stall
        stall = t - self.t_refresh - cfg.game_timeout_s
        gain = 1.0 if stall <= 0.0 else 1.0 - stall / cfg.fade_out_s
        if gain <= 0.0 and safety.may_move:
            safety.trip(t, LEVEL_SOFTWARE, Reason.GAME_STALLED, Status.PROTECTIVE_STOP)
        # the gain only ever rises at 1/fade_in_s: after a release it fades in from zero,
        # and a game that resumes refreshing mid-fade does not step the force back up
        gain = min(gain, self.gain + dt_tick / cfg.fade_in_s)
        if not safety.may_move:
            if self.passive is not None:  # the run holds where it was, for a resume
                self.passive.on_device_stop(t)
            self._hold()
            return
        self.gain = gain
        field = self.field
        ctrl = self.passive
        k_field = field.active_stiffness_n_per_m(xl, t)
        if ctrl is not None:  # the passive run decides on this very reading
            ctrl.update(t, (f0, f1, f2), math.sqrt(force2), (v0, v1, v2))
            k_field += ctrl.stiffness_n_per_m
        scale = self._scale_stiffness(J, gain * k_field, t, dt_tick)
        if scale == 1.0:
            fx, fy, fz = field.force(xl, vl, t)
        else:
            fx, fy, fz = field.force_scaled(xl, vl, t, scale)
        if ctrl is not None:
            cx, cy, cz = ctrl.force(xl, vl, scale)
            fx, fy, fz = fx + cx, fy + cy, fz + cz
        g_dev, g_arm = self._grav
        if self._fade is not None:  # cross-fade after a switch
            a = self._blend_alpha(t)
            if a >= 1.0:
                self._fade = None
            else:
                (dx, dy, dz), (dd, da) = self._fade
                r = 1.0 - a
                fx, fy, fz = fx + r * dx, fy + r * dy, fz + r * dz
                g_dev, g_arm = g_dev + r * dd, g_arm + r * da
        self._f_out = (fx, fy, fz)
        self._g_out = (g_dev, g_arm)
        tau_f = dot(J.T, np.array((fx * gain, fy * gain, fz * gain)))
        ff = field.feedforward
        if ff is not None:  # computed-torque feedforward of a moving reference
            v_ref, a_ref = ff.reference(t)
            tau_f = tau_f + gain * self.robot.tracking_feedforward(q, J, v_ref, a_ref, ff.arm)
        elif ctrl is not None:  # the passive run's reference, with the arm's inertia
            v_ref, a_ref = ctrl.feedforward()
            tau_f = tau_f + gain * self.robot.tracking_feedforward(q, J, v_ref, a_ref, True)
        if self._posture is not None:
            k_ns, d_ns = self._posture
            tau_f = tau_f + gain * null_space_torque(J, q, v, self.robot.q_home, k_ns, d_ns)
        if g_dev > 0.0 or g_arm > 0.0:
            tau_g = self._gravity(q, g_dev, g_arm)
            tau = tau_g + tau_f
        else:
            tau_g, tau = None, tau_f
        if not math.isfinite(dot(tau, tau)):
            safety.trip(t, LEVEL_SOFTWARE, Reason.TORQUE_NONFINITE, Status.PROTECTIVE_STOP)
            self._hold()
            return
        saturated = False
        for a, b in zip(tau.tolist(), self._tau_max_l, strict=True):
            if a > b or -a > b:
                tau = fit_torque(self._zero if tau_g is None else tau_g, tau_f, self._tau_max_l)
                self.saturated_ticks += 1
                saturated = True
                break
        tau = self._observe_and_control(t, q, v, tau, dt_tick)
        self.tau = tau
        self.holding = False
        local = None
        if self._local_capable and not saturated:
            lg = self.field.local_gains(xl, vl, t)
            if ctrl is not None and not ctrl.capped(xl, vl):  # its spring, in the joints too
                k0, b0 = lg if lg is not None else (0.0, 0.0)
                lg = (k0 + ctrl.motion.stiffness_n_per_m, b0 + ctrl.motion.damping_ns_per_m)
            if lg is not None and (lg[0] > 0.0 or lg[1] > 0.0):
                jj = np.einsum("ij,ij->j", J, J)  # diag(JᵀJ) [m²/rad²]
                g = gain * scale  # the spring's stiffness as the tick renders it
                local = (g * lg[0] * jj, g * lg[1] * jj)
        self.local_gains = local
        self._write(tau, False, local)

    def _scale_stiffness(self, J: np.ndarray, k_sum: float, t: float, dt_tick: float
                         ) -> float:
        """The factor on the stiff fields' force this tick: the summed stiffness `k_sum`
        [N/m] (watchdog gain included) against 0.9 × the passivity bound at the posture
        whose Jacobian is J. Falls at once (a smaller force, the safe direction), rises
        back at the fade-in rate (never a step up); an episode's first tick logs
        `Reason.STIFFNESS_SCALED` with the scale."""
        target = 1.0
        if k_sum > self._k_floor and self.passivity_scaling:
            target = stiffness_scale_at(J.tolist(), self._inv_viscous_l, self.dt_s, k_sum)
        s = self.stiffness_scale
        if target < 1.0 or s < 1.0:
            s = min(target, s + dt_tick / self.config.fade_in_s)
            if s < 1.0:
                self._episode(t, Reason.STIFFNESS_SCALED, s)
            self.stiffness_scale = s
        return s

    def _observe_and_control(self, t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray,
                             dt_tick: float) -> np.ndarray:
        """The passivity observer's step on the period just ended and the controller's
        damping for the next one (`device.passivity`); returns the torque to write.

        The port torque is everything the tick renders (the field's JᵀF, the null-space
        posture, gravity compensation, after the torque fit): its law at this reading is
        `tau`, and what the drives hold is that plus the controller's damping −α·q̇,
        itself fitted into the torque limits. Gravity compensation's large but smooth
        torque costs the observer nothing: only its change over a period enters ΔE (its
        own zero-order-hold leak, ½Δqᵀ(∂τ_g/∂q)Δq, ~1 % of a stiff wall's)."""
        lawl, ql = tau.tolist(), q.tolist()
        energy = self.passivity_energy_j
        prev = self._pc_prev
        if not self._overrun_matters:
            # a simulated plant advanced one step of dt_s between the two readings, however
            # late the tick came: that is the time friction had to dissipate in
            dt_tick = self.dt_s
        if prev is not None and dt_tick > 0.0:
            qp, lp, hp = prev
            if self.local_gains is not None:
                # the joints' own loops added kp·(q_n−1 − q) + kd·(v_n−1 − v) over the
                # period: its mean, ½(kp·Δq + kd·Δv), did not do the work hp did
                kp, kd = self.local_gains
                hp = (np.asarray(hp) - 0.5 * (kp * (q - np.asarray(qp))
                                              + kd * (v - self._v_prev))).tolist()
            energy = observe_energy(energy, lp, lawl, hp, qp, ql, self._viscous_l, dt_tick)
            self.passivity_energy_j = energy
        alpha = 0.0
        held = lawl
        if energy < 0.0 and self.passivity_control:
            alpha = control_damping(energy, v.tolist(), self.dt_s, self.alpha_max)
            if alpha > 0.0:
                tau_pc = -alpha * v
                out = tau + tau_pc
                if np.any(np.abs(out) > self.tau_max):  # fit the damping, keep the rest
                    out = fit_torque(tau, tau_pc, self._tau_max_l)
                tau = out
                held = tau.tolist()
                self._episode(t, Reason.PASSIVITY_DAMPING, energy)
        self.passivity_alpha = alpha
        self._pc_prev = (ql, lawl, held)
        if self._local_capable:
            self._v_prev = v.copy()
        return tau

    def _episode(self, t: float, reason: Reason, detail: float) -> None:
        """Log `reason` (status ok: the device keeps moving) at the first tick of an
        episode: after PASSIVITY_EPISODE_QUIET_S without it, or the first ever."""
        if t - self._episode_t[reason] > PASSIVITY_EPISODE_QUIET_S:
            self.safety._log(StopEvent(t, LEVEL_SOFTWARE, reason, Status.OK, detail))
        self._episode_t[reason] = t

    def _blend_alpha(self, t: float) -> float:
        return min(1.0, (t - self.t_switch) / self.config.fade_in_s)

    def _gravity(self, q: np.ndarray, g_dev: float, g_arm: float) -> np.ndarray:
        robot = self.robot
        if g_dev == g_arm:
            g = robot.gravity_with_arm(q)
            return g if g_dev == 1.0 else g_dev * g
        g_device = robot.gravity(q)
        if g_arm == 0.0:
            return g_dev * g_device
        return g_dev * g_device + g_arm * (robot.gravity_with_arm(q) - g_device)

    def _hold(self) -> None:
        self._f_out, self._g_out = (0.0, 0.0, 0.0), (0.0, 0.0)
        # braked: the observer restarts with a full tank when the device is released
        self._pc_prev = None
        self.passivity_energy_j = ENERGY_TANK_J
        self.passivity_alpha = 0.0
        self.stiffness_scale = 1.0
        self.tau = self._zero
        self.gain = 0.0
        self.holding = True
        self._write(self._zero, True)

    def _write(self, tau: np.ndarray, brake: bool,
               local: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        try:
            self.backend.write(tau, brake, local)
        except BackendError as e:
            self.safety.trip(self.t, LEVEL_SOFTWARE, e.reason, e.status, e.detail)

    # ------------------------------------------------------------------- state
    def hand_state(self) -> HandState:
        """A `HandState` snapshot of the last tick (copies, safe to keep)."""
        s = self.safety
        return HandState(
            t=self.t, position=np.array(self.x, dtype=float), velocity=self.xd.copy(),
            force=np.array(self.f, dtype=float), grip=float(self.grip),
            grip_force_n=float(self.grip_force_n), q=np.array(self.q, dtype=float),
            v=np.array(self.v, dtype=float), tau=np.array(self.tau, dtype=float),
            status=s.status.label, reason=s.reason.text, holding=self.holding,
            field_gain=self.gain, events=tuple(s.events),
            passive=None if self.passive is None else self.passive.status())


def frame_ticks(k: int) -> int:
    """Servo ticks (1 kHz) in 60 Hz frame `k`: 16 or 17, so that 60 frames make exactly
    1000 ticks — how a lockstep session advances the device per frame."""
    return round((k + 1) * 1000 / 60) - round(k * 1000 / 60)


#: The devices `lockstep_backend` builds: those a `LockstepDriver` can step tick by tick.
LOCKSTEP_DEVICES = ("sim", "can-emu")


def lockstep_backend(robot: Robot, device: str = "sim", seed: int = 0) -> Backend:
    """The backend of an in-process lockstep run on `device`: "sim" (`SimBackend`) or
    "can-emu" (`device.can.emulated.EmulatedCanBackend`: the CAN master against the
    emulated drives and sensors of the robot's shipped configuration). Another name is a
    `ValueError` naming the valid ones."""
    if device == "sim":
        from device.sim import SimBackend

        return SimBackend(robot, seed=seed)
    if device == "can-emu":
        from device.can.emulated import EmulatedCanBackend

        return EmulatedCanBackend(robot, seed=seed)
    raise ValueError(f"unknown device {device!r}; valid devices: {', '.join(LOCKSTEP_DEVICES)}")


class LockstepDriver:
    """In-process driver: `step(n)` advances the device n ticks of `dt_s`.

    Same API as `device.realtime.RealtimeDriver` (`open/close`, `read`, `set_field`,
    `keepalive`, `set_human`, `estop`, `reset`), plus `step`.
    """

    def __init__(self, backend: Backend, config: SafetyConfig | None = None,
                 dt_s: float = 1e-3) -> None:
        self.backend = backend
        self.core = ServoCore(backend, config, dt_s)
        self.dt_s = dt_s
        self._k = 0

    def open(self) -> LockstepDriver:
        self.backend.open()
        return self

    def close(self) -> None:
        self.backend.close()

    def __enter__(self) -> LockstepDriver:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def t(self) -> float:
        return self._k * self.dt_s

    @property
    def robot(self) -> Robot:
        """The device's robot model (as `RealtimeDriver.robot`)."""
        return self.backend.robot

    def step(self, n: int = 1) -> HandState:
        """Advance n ticks; returns the state after the last one."""
        if n < 0:
            raise ValueError(f"step(n) needs n >= 0, got {n}")
        core = self.core
        for _ in range(n):
            self._k += 1
            core.tick(self._k * self.dt_s)
        return core.hand_state()

    def read(self) -> HandState:
        return self.core.hand_state()

    def set_field(self, field: Field) -> None:
        self.core.set_field(field, self.t)

    def keepalive(self) -> None:
        self.core.keepalive(self.t)

    def set_human(self, human: HumanInput) -> None:
        self.backend.set_human(human)

    def estop(self) -> None:
        self.core.estop(self.t)

    def reset(self) -> None:
        self.core.reset(self.t)
