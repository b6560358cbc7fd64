"""The `Robot` wrapper: one Pinocchio model per device, its own `Data`, limits and the handle.

A `Robot` owns two Pinocchio models built from the same URDF:

- `model`: the device alone (links, motors' reflected inertia as armature);
- `model_arm`: the device with the patient's arm segments attached where the device holds
  the arm (see `device.robots.arm`). The simulator integrates this one; gravity
  compensation can cancel the device's weight, the arm's weight, or both.

Units: q [rad], v [rad/s], tau [N·m], positions [m], forces [N]. Jacobians are the linear
rows of `pin.computeFrameJacobian(..., pin.LOCAL_WORLD_ALIGNED)` at the handle frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from device.linalg3 import solve3
from device.passivity import passivity_bound_n_per_m

ASSETS = Path(__file__).resolve().parents[2] / "assets" / "robots"


def load_urdf_model(path: Path) -> pin.Model:
    """Build a Pinocchio model from a URDF file; a failure names the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"robot URDF not found: {path}")
    try:
        return pin.buildModelFromUrdf(str(path))
    except Exception as exc:  # Pinocchio raises ValueError/RuntimeError with terse text
        raise ValueError(f"failed to load robot URDF {path}: {exc}") from exc


@dataclass(frozen=True)
class ArmBody:
    """One patient arm segment attached to a device joint.

    `joint` is the device joint name the segment moves with; `inertia` is expressed in
    the joint frame (mass [kg], centre of mass [m], rotational inertia [kg·m²]).
    """

    name: str
    joint: str
    inertia: pin.Inertia


@dataclass
class RobotSpec:
    """Everything `Robot` needs besides the URDF model."""

    name: str
    handle_frame: str
    q_lower: np.ndarray
    q_upper: np.ndarray
    hard_lower: np.ndarray
    hard_upper: np.ndarray
    tau_max: np.ndarray
    q_home: np.ndarray
    viscous: np.ndarray  # joint viscous friction [N·m·s/rad]
    coulomb: np.ndarray  # joint Coulomb friction [N·m]
    armature: np.ndarray  # reflected rotor inertia [kg·m²]
    params: dict[str, float] = field(default_factory=dict)
    arm_bodies: tuple[ArmBody, ...] = ()
    #: stiffest field [N/m] the servo accepts; None: 0.9 × the passivity bound at q_home
    max_stiffness_n_per_m: float | None = None
    #: the nominal task workspace, an axis-aligned box around the home handle position:
    #: centre = fk(q_home) + workspace_offset_m, edges workspace_size_m [m]; every point of
    #: its 3×3×3 grid is reachable inside the joint limits (tests/device/robots)
    workspace_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    workspace_size_m: tuple[float, float, float] = (0.2, 0.2, 0.2)


class Robot:
    """A device model: kinematics, gravity and limits. Pinocchio model/data split.

    Subclasses may override `ik` (closed form) and `fk`/`jacobian` stay Pinocchio-based.
    """

    def __init__(self, model: pin.Model, spec: RobotSpec,
                 ik_solver: Callable[[Robot, np.ndarray, np.ndarray | None], np.ndarray]
                 | None = None) -> None:
        self.name = spec.name
        self.spec = spec
        model = model.copy()
        model.armature = np.asarray(spec.armature, dtype=float).copy()
        model.gravity = pin.Motion(np.array([0.0, 0.0, -9.81, 0.0, 0.0, 0.0]))
        self.model = model
        self.data = model.createData()
        model_arm = model.copy()
        for body in spec.arm_bodies:
            if not model_arm.existJointName(body.joint):
                raise ValueError(f"{spec.name}: arm segment {body.name!r} names unknown joint "
                                 f"{body.joint!r}; joints are {list(model_arm.names)[1:]}")
            jid = model_arm.getJointId(body.joint)
            model_arm.appendBodyToJoint(jid, body.inertia, pin.SE3.Identity())
        self.model_arm = model_arm
        self.data_arm = model_arm.createData()
        # zero-gravity copies for the tracking feedforward (rnea then gives M·q̈ + C·q̇,
        # armature included, without the gravity the servo compensates on its own)
        self._ff = {}
        for with_arm, m in ((False, model), (True, model_arm)):
            m0 = m.copy()
            m0.gravity = pin.Motion.Zero()
            self._ff[with_arm] = (m0, m0.createData())
        self._zero_v = np.zeros(model.nv)
        if not model.existFrame(spec.handle_frame):
            raise ValueError(f"{spec.name}: handle frame {spec.handle_frame!r} not in model")
        self.handle_id = model.getFrameId(spec.handle_frame)
        self._handle_pose = self.data.oMf[self.handle_id]
        self.nq = model.nq
        self.nv = model.nv
        for label in ("q_lower", "q_upper", "hard_lower", "hard_upper", "tau_max", "q_home",
                      "viscous", "coulomb", "armature"):
            arr = np.asarray(getattr(spec, label), dtype=float)
            if arr.shape != (self.nv,):
                raise ValueError(f"{spec.name}: {label} must have shape ({self.nv},), "
                                 f"got {arr.shape}")
        self.q_lower = np.asarray(spec.q_lower, dtype=float).copy()
        self.q_upper = np.asarray(spec.q_upper, dtype=float).copy()
        self.hard_lower = np.asarray(spec.hard_lower, dtype=float).copy()
        self.hard_upper = np.asarray(spec.hard_upper, dtype=float).copy()
        self.tau_max = np.asarray(spec.tau_max, dtype=float).copy()
        self.q_home = np.asarray(spec.q_home, dtype=float).copy()
        self.viscous = np.asarray(spec.viscous, dtype=float).copy()
        self.coulomb = np.asarray(spec.coulomb, dtype=float).copy()
        self.params = dict(spec.params)
        if not (np.all(np.isfinite(self.tau_max)) and np.all(self.tau_max > 0)):
            raise ValueError(f"{spec.name}: tau_max must be finite and > 0, got {self.tau_max}")
        if not np.all(self.q_lower < self.q_upper):
            raise ValueError(f"{spec.name}: every q_lower must be below q_upper")
        self._ik_solver = ik_solver
        self.max_stiffness_n_per_m = (spec.max_stiffness_n_per_m
                                      or self.passive_stiffness_limit(self.q_home))
        self._g = np.zeros(self.nv)
        #: the last `hand_motion` answer, keyed on its (q, v) bytes
        self._motion_memo: tuple[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None

    # ----------------------------------------------------------------- kinematics
    def kinematics(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Handle position [m] and its 3×nv linear Jacobian, from one Pinocchio pass."""
        J6 = pin.computeFrameJacobian(self.model, self.data, q, self.handle_id,
                                      pin.LOCAL_WORLD_ALIGNED)
        # the handle's placement in data.oMf is a live reference, taken once (~2 µs less
        # than indexing data.oMf each tick); its translation is a view, hence the copy
        return self._handle_pose.translation.copy(), J6[:3]

    def hand_motion(self, q: np.ndarray, v: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Handle position [m], its 3×nv linear Jacobian and the handle velocity J·v [m/s]
        at the joint state (q, v) (float arrays of nv). Read-only results: the last answer
        is kept and handed again for the same (q, v) bits, so that the servo and the
        simulated plant, which both need them at the reading the servo just took, share one
        Pinocchio pass (`SimBackend` on the arm model gets the same bits: the arm's bodies
        add inertia, not joints)."""
        key = q.tobytes() + v.tobytes()
        memo = self._motion_memo
        if memo is not None and memo[0] == key:
            return memo[1]
        x, J = self.kinematics(q)
        out = (x, J, np.dot(J, v))  # np.dot: the same bits as @, ~1.5 µs less
        self._motion_memo = (key, out)  # one assignment: a reader sees old or new, whole
        return out

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Handle position in the base frame [m], shape (3,)."""
        q = np.asarray(q, dtype=float)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.handle_id].translation.copy()

    @property
    def joint_names(self) -> list[str]:
        """Names of the joints in q order (the URDF's)."""
        return list(self.model.names)[1:]

    def workspace_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) corners of the nominal task workspace [m], base frame."""
        centre = self.fk(self.q_home) + np.asarray(self.spec.workspace_offset_m, dtype=float)
        half = 0.5 * np.asarray(self.spec.workspace_size_m, dtype=float)
        return centre - half, centre + half

    def skeleton(self, q: np.ndarray) -> np.ndarray:
        """Joint origins then the handle, in the base frame [m], shape (njoints, 3): the
        stick figure a display draws."""
        q = np.asarray(q, dtype=float)
        pin.framesForwardKinematics(self.model, self.data, q)
        pts = [self.data.oMi[j].translation.copy() for j in range(1, self.model.njoints)]
        pts.append(self.data.oMf[self.handle_id].translation.copy())
        return np.array(pts)

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Linear Jacobian of the handle in base-aligned axes (LOCAL_WORLD_ALIGNED), (3, nv)."""
        return self.kinematics(np.asarray(q, dtype=float))[1].copy()

    def ik(self, p: np.ndarray, q0: np.ndarray | None = None) -> np.ndarray:
        """Joint positions that put the handle at `p` [m], inside the joint limits.

        Raises `ValueError` when `p` cannot be reached within the limits.
        """
        p = np.asarray(p, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"{self.name}.ik: target must be a finite 3-vector [m], got {p!r}")
        if self._ik_solver is None:
            raise NotImplementedError(f"{self.name} has no inverse kinematics")
        return self._ik_solver(self, p, None if q0 is None else np.asarray(q0, dtype=float))

    # ---------------------------------------------------------------- feedforward
    def tracking_feedforward(self, q: np.ndarray, J: np.ndarray, v_ref: tuple[float, ...],
                             a_ref: tuple[float, ...], arm: bool = True,
                             friction_v_eps_rad_s: float = 0.01) -> np.ndarray:
        """Joint torques [N·m] that move the handle, from the joint configuration q (J its
        handle Jacobian), with the reference's velocity v_ref [m/s] and acceleration a_ref
        [m/s²]: computed-torque feedforward without gravity (the servo compensates gravity
        on its own) plus the joints' modelled friction.

        q̇_d = J⁺·v_ref, q̈_d = J⁺·(a_ref − J̇·q̇_d) (J⁺ = Jᵀ(JJᵀ)⁻¹, the least-norm joint
        motion; J̇·q̇_d is the handle's classical acceleration at (q, q̇_d, 0), from
        Pinocchio), τ = rnea(q, q̇_d, q̈_d) on the zero-gravity model (with the patient's
        arm when `arm`: M·q̈_d + C·q̇_d, the rotors' armature included) + b·q̇_d +
        c·tanh(q̇_d/ε)."""
        model, data = self._ff[bool(arm)]
        JJt = np.dot(J, J.T)
        qd = np.dot(J.T, solve3(JJt, np.asarray(v_ref, dtype=float)))
        pin.forwardKinematics(model, data, q, qd, self._zero_v)
        drift = pin.getFrameClassicalAcceleration(model, data, self.handle_id,
                                                  pin.LOCAL_WORLD_ALIGNED).linear
        qdd = np.dot(J.T, solve3(JJt, np.asarray(a_ref, dtype=float) - drift))
        tau = pin.rnea(model, data, q, qd, qdd)
        return tau + self.viscous * qd + self.coulomb * np.tanh(qd / friction_v_eps_rad_s)

    # -------------------------------------------------------------------- gravity
    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Joint torques [N·m] that hold the device alone against gravity, shape (nv,)."""
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def gravity_with_arm(self, q: np.ndarray) -> np.ndarray:
        """Joint torques [N·m] that hold the device and the patient's arm, shape (nv,)."""
        return pin.computeGeneralizedGravity(self.model_arm, self.data_arm, q).copy()

    def arm_gravity(self, q: np.ndarray) -> np.ndarray:
        """The patient arm's share of the holding torque [N·m], shape (nv,)."""
        return self.gravity_with_arm(q) - self.gravity(q)

    def passivity_bound_n_per_m(self, q: np.ndarray, period_s: float = 1e-3) -> float:
        """The largest virtual stiffness [N/m] that stays passive at posture q, along the
        worst direction: 2·b_min/T from b > K·T/2 (Colgate & Schenkel), with b_min =
        1/λ_max(J B⁻¹ Jᵀ) the smallest Cartesian damping the joints' viscous friction B
        gives at the handle (`device.passivity.passivity_bound_n_per_m`, which the servo
        evaluates every tick on the Jacobian it already has)."""
        return passivity_bound_n_per_m(self.jacobian(q), 1.0 / self.viscous, period_s)

    def passivity_bound_floor_n_per_m(self, period_s: float = 1e-3) -> float:
        """A lower bound [N/m] of `passivity_bound_n_per_m` over every posture, from the
        chain alone: a revolute joint k moves the handle at most as fast as its lever L_k,
        the summed lengths of the links from joint k to the handle (|J_k(q)| ≤ L_k), and
        λ_max(J B⁻¹ Jᵀ) ≤ trace = Σ_k |J_k|²/b_k ≤ Σ_k L_k²/b_k, so the bound is at least
        2/(T·Σ_k L_k²/b_k). 0 (no floor) if the handle hangs on a joint that is not
        revolute. The servo skips the posture's bound for fields softer than 0.9 × this."""
        model = self.model
        lever = float(np.linalg.norm(model.frames[self.handle_id].placement.translation))
        total = 0.0
        j = model.frames[self.handle_id].parentJoint
        while j > 0:
            joint = model.joints[j]
            if joint.nv != 1 or not joint.shortname().startswith("JointModelR"):
                return 0.0
            total += lever * lever / float(self.viscous[joint.idx_v])
            lever += float(np.linalg.norm(model.jointPlacements[j].translation))
            j = model.parents[j]
        return math.inf if total == 0.0 else 2.0 / (period_s * total)

    def passive_stiffness_limit(self, q: np.ndarray, period_s: float = 1e-3) -> float:
        """0.9 × `passivity_bound_n_per_m(q)`, rounded down to 100 N/m: the refusal limit
        `max_stiffness_n_per_m` at q_home."""
        return math.floor(0.9 * self.passivity_bound_n_per_m(q, period_s) / 100.0) * 100.0

    # --------------------------------------------------------------------- limits
    def within_limits(self, q: np.ndarray, margin: float = 0.0) -> bool:
        """True if every joint lies within [q_lower + margin, q_upper - margin]."""
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.q_lower + margin) and np.all(q <= self.q_upper - margin))

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, nq={self.nq}, params={self.params})"


def spec_from_model(model: pin.Model, *, name: str, handle_frame: str, hard_stop_margin: float,
                    armature: np.ndarray, q_home: np.ndarray, params: dict[str, float],
                    arm_bodies: tuple[ArmBody, ...] = (),
                    workspace_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
                    workspace_size_m: tuple[float, float, float] = (0.2, 0.2, 0.2)
                    ) -> RobotSpec:
    """A `RobotSpec` whose limits, torques and friction come from the URDF.

    URDF `<limit lower/upper>` are the virtual limit switches, `effort` the drive torque
    limit, `<dynamics damping/friction>` the viscous and Coulomb friction; the simulator's
    hard stops sit `hard_stop_margin` [rad] beyond the switches.
    """
    lower = np.asarray(model.lowerPositionLimit, dtype=float).copy()
    upper = np.asarray(model.upperPositionLimit, dtype=float).copy()
    return RobotSpec(
        name=name, handle_frame=handle_frame, q_lower=lower, q_upper=upper,
        hard_lower=lower - hard_stop_margin, hard_upper=upper + hard_stop_margin,
        tau_max=np.asarray(model.effortLimit, dtype=float).copy(),
        q_home=np.asarray(q_home, dtype=float), viscous=np.asarray(model.damping).copy(),
        coulomb=np.asarray(model.friction).copy(), armature=np.asarray(armature, dtype=float),
        params=params, arm_bodies=arm_bodies, workspace_offset_m=workspace_offset_m,
        workspace_size_m=workspace_size_m)


def stretched_inertia(inertia: pin.Inertia, axis: np.ndarray, scale: float) -> pin.Inertia:
    """The inertia of a link stretched by `scale` along `axis` through its frame origin.

    Models a length-adjustable (sliding) link: its mass is kept and every mass element at
    r moves to S r with S = I + (scale − 1) a aᵀ, so the centre of mass becomes S c and the
    second moments about the origin Σ = ∫ r rᵀ dm become S Σ S (exact for the affine map).
    """
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    s_mat = np.eye(3) + (scale - 1.0) * np.outer(a, a)
    m = inertia.mass
    c = np.asarray(inertia.lever, dtype=float)
    i_c = np.asarray(inertia.inertia, dtype=float)
    sigma_c = 0.5 * np.trace(i_c) * np.eye(3) - i_c  # ∫ d dᵀ dm about the COM
    sigma_o = sigma_c + m * np.outer(c, c)
    sigma_o = s_mat @ sigma_o @ s_mat
    c_new = s_mat @ c
    sigma_c = sigma_o - m * np.outer(c_new, c_new)
    i_new = np.trace(sigma_c) * np.eye(3) - sigma_c
    return pin.Inertia(m, c_new, 0.5 * (i_new + i_new.T))
