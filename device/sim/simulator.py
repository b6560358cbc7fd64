"""The simulated device: Pinocchio forward dynamics of the robot with the patient's arm.

`SimBackend` integrates `pin.aba` on the robot-plus-arm model (`Robot.model_arm`) with a
fixed step (default 1 ms, optional substeps) by velocity Verlet, a semi-implicit scheme
(half kick, drift, half kick: two `aba` per step) with the servo's torque held constant
over the step, a zero-order hold as on a real drive. Plain semi-implicit Euler with one
`aba` would make servo and plant together one symplectic integrator and hide the
sampled-data energy leak that bounds a virtual wall's stiffness (b > K·T/2); with the
hold, the simulated wall goes unstable where the passivity bound says. Also: joint
viscous and Coulomb friction (a tanh of width `coulomb_v_eps`),
hard stops as stiff one-sided spring-dampers (seed 000 safety level 3, 10 Hz per joint),
and a brake that holds the joint where it engaged (a critically damped 15 Hz
spring-damper per joint, saturating at the holding torque).

Sensors: a 3-axis force sensor at the handle reading the force the human applies (plus
seeded Gaussian noise), and a grip sensor (0..1 and newtons, full scale
`grip_full_scale_n`). The human hand is a `HumanInput`. Deterministic for a seed: one
`numpy.random.Generator` per backend.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from device.backend import Backend, BackendError, HumanInput, Sensors, pulse_envelope
from device.robots.base import Robot

#: grip sensor full scale [N]: the grip reading 1.0
GRIP_FULL_SCALE_N = 200.0


class SimBackend(Backend):
    """Simulated robot for the servo loop. `_write` applies the torque for one step `dt_s`;
    between writes the simulated device does not move (`plant_runs_between_ticks` False,
    unless a test sets it to emulate hardware)."""

    plant_runs_between_ticks = False

    def __init__(self, robot: Robot, *, seed: int = 0, dt_s: float = 1e-3, substeps: int = 1,
                 q0: np.ndarray | None = None, friction: bool = True,
                 hard_stop_hz: float = 10.0, hard_stop_zeta: float = 0.3,
                 brake_hz: float = 15.0, brake_zeta: float = 1.0,
                 brake_holding_nm: np.ndarray | None = None, coulomb_v_eps: float = 0.01,
                 force_noise_n: float = 0.05, grip_full_scale_n: float = GRIP_FULL_SCALE_N,
                 gravity: bool = True) -> None:
        super().__init__(robot)
        if not (dt_s > 0 and math.isfinite(dt_s)) or substeps < 1:
            raise ValueError(f"dt_s must be > 0 and substeps >= 1, got {dt_s}, {substeps}")
        self.dt_s = float(dt_s)
        self.substeps = int(substeps)
        self.rng = np.random.default_rng(seed)
        self.model = robot.model_arm
        if not gravity:
            self.model = self.model.copy()
            self.model.gravity = pin.Motion.Zero()
        self.data = self.model.createData()
        q_start = robot.q_home if q0 is None else np.asarray(q0, dtype=float)
        if q_start.shape != (robot.nq,) or not np.all(np.isfinite(q_start)):
            raise ValueError(f"q0 must be a finite vector of {robot.nq} joint angles [rad]")
        self.q = q_start.copy()
        self.v = np.zeros(robot.nv)
        self.t = 0.0
        self.friction = friction
        self.viscous = robot.viscous.copy()
        self.coulomb = robot.coulomb.copy()
        # Stops and brake are spring-dampers tuned per joint from the joint's inertia at
        # home (mass-matrix diagonal, armature included), so a light wrist joint and a heavy
        # shoulder ring at the same frequency and both stay stable at the 1 ms step.
        m_jj = np.diag(pin.crba(self.model, self.data, self.q)).copy()
        w_stop, w_brake = 2 * math.pi * hard_stop_hz, 2 * math.pi * brake_hz
        self.k_stop = m_jj * w_stop**2
        self.d_stop = 2.0 * hard_stop_zeta * m_jj * w_stop
        self.k_brake = m_jj * w_brake**2
        self.d_brake = 2.0 * brake_zeta * m_jj * w_brake
        self.brake_holding = (2.0 * robot.tau_max if brake_holding_nm is None
                              else np.asarray(brake_holding_nm, dtype=float))
        self.brake = False
        self.brake_anchor = self.q.copy()
        self.force_noise_n = force_noise_n
        self.grip_full_scale_n = grip_full_scale_n
        self.set_human(HumanInput())
        self._zero3 = (0.0, 0.0, 0.0)
        #: the hand's force on the handle at the start of the last step [N] (3 floats)
        self.f_human: tuple[float, float, float] | list[float] = self._zero3
        self._inv_eps = 1.0 / coulomb_v_eps
        self._hard_lo = robot.hard_lower.tolist()
        self._hard_hi = robot.hard_upper.tolist()
        self._noise_buf: list[list[float]] = []
        self._noise_i = 0
        self.tau_cmd = np.zeros(robot.nv)
        self._tau_cmd_l = self.tau_cmd.tolist()
        self.fault_feedback = False  # tests set this to emulate a dead encoder link

    # --------------------------------------------------------------------- inputs
    def set_human(self, human: HumanInput) -> None:
        """Set the patient's hand (intent target, stiffness, force, grip)."""
        self.human = human
        self._grip = min(1.0, max(0.0, float(human.grip)))
        self._pulse = tuple(float(x) for x in human.pulse) if human.pulse else None
        self._human_on = bool((human.target is not None and human.stiffness_n_per_m)
                              or human.damping_ns_per_m or human.passive_damping_ns_per_m
                              or np.any(np.asarray(human.force_n) != 0.0)
                              or self._pulse is not None)
        # plain floats for the per-step force: a handful of float operations beat a dozen
        # numpy calls on 3-vectors by ~4 µs a step
        k = float(human.stiffness_n_per_m) if human.target is not None else 0.0
        target = (np.asarray(human.target, dtype=float).tolist() if human.target is not None
                  else [0.0, 0.0, 0.0])
        self._human_params = (*target, k, float(human.damping_ns_per_m),
                              *np.asarray(human.force_n, dtype=float).tolist(),
                              float(human.max_force_n),
                              float(human.passive_damping_ns_per_m))

    def set_state(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        """Place the simulated robot (for tests and scenario set-up)."""
        self.q = np.asarray(q, dtype=float).copy()
        self.v = np.zeros(self.robot.nv) if v is None else np.asarray(v, dtype=float).copy()

    # ---------------------------------------------------------------------- hooks
    def _read(self) -> Sensors:
        if self.fault_feedback:
            raise BackendError("simulated encoder link lost")
        grip = self._grip
        hard = None
        for a, lo, hi in zip(self.q.tolist(), self._hard_lo, self._hard_hi, strict=True):
            if a < lo or a > hi:
                hard = (self.q < self.robot.hard_lower) | (self.q > self.robot.hard_upper)
                break
        fh, (n0, n1, n2) = self.f_human, self._noise()
        return Sensors(self.q.copy(), self.v.copy(),
                       np.array((fh[0] + n0, fh[1] + n1, fh[2] + n2)),
                       grip, grip * self.grip_full_scale_n, hard)

    def _noise(self) -> list[float]:
        """Force-sensor noise [N], drawn from the seeded generator 1000 samples at a time."""
        if self._noise_i >= len(self._noise_buf):
            self._noise_buf = self.rng.normal(0.0, self.force_noise_n, (1000, 3)).tolist()
            self._noise_i = 0
        self._noise_i += 1
        return self._noise_buf[self._noise_i - 1]

    def _write(self, tau: np.ndarray, brake: bool) -> None:
        if brake and not self.brake:
            self.brake_anchor = self.q.copy()
        self.brake = bool(brake)
        self.tau_cmd = np.asarray(tau, dtype=float)
        self._tau_cmd_l = self.tau_cmd.tolist()
        h = self.dt_s / self.substeps
        for _ in range(self.substeps):
            self._substep(h)
        self.t += self.dt_s

    # ------------------------------------------------------------------- dynamics
    # Plain floats inside a step: the vectors are 3 to 5 long, where one numpy call
    # (~1.5–4 µs on these VMs) costs more than the arithmetic in Python. Products with
    # the Jacobian and the tanh stay numpy's: its products fuse multiply-adds and its tanh
    # is its own, so Python's floats would differ in the last bit, and the passivity
    # observer's and the patient's thresholds turn last bits into 1e-4 rad within 1.4 s
    # (wrex5; tests/device/test_golden.py holds the trajectories to 1e-9). `np.dot`
    # gives `@`'s bits for ~1.5 µs less.
    def _human_force(self, x: list[float], xd: list[float]) -> list[float]:
        """The hand's force [N]: f0 + k·(target − x) − b·ẋ, capped at max_force_n, minus
        the passive damping b_p·ẋ."""
        tx, ty, tz, k, b, f0x, f0y, f0z, f_max, bp = self._human_params
        x0, x1, x2 = x
        v0, v1, v2 = xd
        fx = f0x + k * (tx - x0) - b * v0
        fy = f0y + k * (ty - x1) - b * v1
        fz = f0z + k * (tz - x2) - b * v2
        mag = math.sqrt(fx * fx + fy * fy + fz * fz)
        if mag > f_max:
            s = f_max / mag
            fx, fy, fz = fx * s, fy * s, fz * s
        out = [fx - bp * v0, fy - bp * v1, fz - bp * v2]
        pulse = self._pulse
        if pulse is not None:  # a scheduled spasm, at the servo time of this step's tick
            t_on, dur, ramp, force, ux, uy, uz = pulse
            g = force * pulse_envelope(self.servo_time_s, t_on, dur, ramp)
            if g != 0.0:
                out = [out[0] + g * ux, out[1] + g * uy, out[2] + g * uz]
        return out

    def _held_torque_l(self, q: np.ndarray, v: np.ndarray, vl: list[float]) -> list[float]:
        """The joint torques [N·m] held over the step: the servo's command, the human hand
        and joint friction at (q, v) (the hand's spring is soft: K·T/2 ≈ 0.1 N·s/m)."""
        tau = self._tau_cmd_l
        if self._human_on:
            # at the start of a step (q, v) is the reading the servo just took: the robot
            # hands back the servo's own kinematics (`Robot.hand_motion`), no second pass
            x, J, xd = self.robot.hand_motion(q, v)
            f = self._human_force(x.tolist(), xd.tolist())
            self.f_human = f
            tau = [t + a for t, a in zip(tau, np.dot(J.T, np.array(f)).tolist(), strict=True)]
        elif self.f_human is not self._zero3:
            self.f_human = self._zero3
        if self.friction:
            th = np.tanh(v * self._inv_eps).tolist()
            tau = [t - b * w - c * h for t, w, b, c, h in
                   zip(tau, vl, self.viscous.tolist(), self.coulomb.tolist(), th, strict=True)]
        return tau

    def _held_torque(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """`_held_torque_l` as an array [N·m]."""
        return np.array(self._held_torque_l(q, v, v.tolist()))

    def _stops_and_brake(self, ql: list[float], vl: list[float], tau: list[float]
                         ) -> list[float]:
        """Add the stiff position-dependent torques [N·m] — hard stops and the brake — at
        (q, v); evaluated at both ends of the step, like gravity inside `aba`."""
        for a, lo, hi in zip(ql, self._hard_lo, self._hard_hi, strict=True):
            if a < lo or a > hi:
                q, v = np.array(ql), np.array(vl)
                lo_a, hi_a = self.robot.hard_lower, self.robot.hard_upper
                below = np.minimum(q - lo_a, 0.0)
                above = np.maximum(q - hi_a, 0.0)
                tau = (np.array(tau) - self.k_stop * (below + above)
                       - self.d_stop * np.where(below < 0, np.minimum(v, 0.0), 0.0)
                       - self.d_stop * np.where(above > 0, np.maximum(v, 0.0), 0.0)).tolist()
                break
        if self.brake:
            q, v = np.array(ql), np.array(vl)
            hold = -self.k_brake * (q - self.brake_anchor) - self.d_brake * v
            tau = (np.array(tau) + np.clip(hold, -self.brake_holding,
                                           self.brake_holding)).tolist()
        return tau

    def _substep(self, h: float) -> None:
        """Velocity Verlet over one step with the servo torque held constant (zero-order
        hold): kick with the acceleration at the start, drift, kick with the one at the
        end. Symplectic for the plant's conservative forces, exact for constant forces."""
        q, v = self.q, self.v
        ql, vl = q.tolist(), v.tolist()
        held = self._held_torque_l(q, v, vl)
        a0 = pin.aba(self.model, self.data, q, v,
                     np.array(self._stops_and_brake(ql, vl, held))).tolist()
        hh = 0.5 * h
        vh = [b + hh * a for b, a in zip(vl, a0, strict=True)]
        q1 = [a + h * b for a, b in zip(ql, vh, strict=True)]
        q1a = np.array(q1)
        a1 = pin.aba(self.model, self.data, q1a, np.array(vh),
                     np.array(self._stops_and_brake(q1, vh, held))).tolist()
        self.q = q1a
        self.v = np.array([b + hh * a for b, a in zip(vh, a1, strict=True)])

    # -------------------------------------------------------------------- helpers
    def energy(self) -> float:
        """Kinetic plus potential energy of robot and arm [J] (for physics tests)."""
        # ½·vᵀM(q)v with the joint-space inertia from CRBA, which includes the motors'
        # reflected rotor inertia (armature); computeKineticEnergy leaves it out
        M = pin.crba(self.model, self.data, self.q)
        ke = 0.5 * float(self.v @ M @ self.v)
        pe = pin.computePotentialEnergy(self.model, self.data, self.q)
        return float(ke + pe)
