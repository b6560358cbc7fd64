"""Benchmark: where one servo tick's time goes, part by part, against one `pin.aba`.

    python benchmarks/tick_profile.py [--robot rehab3d,exo5,wrex5] [--json out.json]

Per robot: the lockstep driver on the simulator with a spring, a wall in contact and full
gravity compensation, the patient's hand on (a spring-damper towards a point 5 cm off),
warmed up for 400 ticks. Then, each timed as the best of 7 repeats of 2 000 calls
(`timeit`), so that the figure is the part's own cost and not the host's stalls:

- the whole tick (`tick_us`: servo + simulated plant) and the plant's step alone (with
  a reset of its state after each, ~1 µs);
- the servo's parts on the last reading: the backend read, the kinematics, the speed and
  force checks, the passivity scale, the field's force, JᵀF, gravity, the passivity
  observer; and the plant's: the held torque (hand, friction), one `aba`;
- the Pinocchio floor: the calls a tick cannot do without — the frame Jacobian (the
  servo's, which the plant reuses through `Robot.hand_motion`), gravity and the plant's two
  `aba` — timed the same way;
- the exact floor: the Pinocchio floor plus the numpy calls the tick keeps so as to stay
  bit for bit what the golden trajectories hold (`tests/device/test_golden.py`): the
  Jacobian products J·v and JᵀF (servo and plant), numpy's tanh of the plant's friction,
  and the arrays `aba` takes and gives back. Python floats in their place change the last
  bits (fused multiply-adds, numpy's own tanh), which the passivity observer's and the
  patient's thresholds grow into 1e-4 rad.

Each figure is also given in units of one `pin.aba` on the simulator's model at home
(`*_per_aba`), measured in the same run; `tick_per_floor` is the whole tick over the
floor (issue 15's target: ≤ 3), `tick_per_exact_floor` over the exact floor. A pure-Python
reference (`py_ref_us`: a fixed loop of float arithmetic and calls, the kind of work the
tick's logic is) is timed in the same run too, as `aba` does not slow down with the host's
interpreter as Python code does (`tick_per_py_ref`). The run fails (exit 1) when the
device did not stay "ok" through the warm-up and the timed ticks: a stopped device would
time a braked tick.
"""

from __future__ import annotations

import argparse
import json
import sys
import timeit
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

REPEAT, NUMBER = 7, 2000


def _best_us(fn, number: int | None = None) -> float:
    """Best of REPEAT × `number` (default NUMBER, read at the call) calls of `fn` [µs]."""
    number = NUMBER if number is None else number
    return min(timeit.repeat(fn, number=number, repeat=REPEAT)) / number * 1e6


def _py_ref() -> float:
    """A fixed piece of pure Python: 3-vector float arithmetic through small calls."""
    def axpy(a: float, x: tuple, y: tuple) -> tuple:
        return (a * x[0] + y[0], a * x[1] + y[1], a * x[2] + y[2])
    acc = (0.0, 0.0, 0.0)
    for k in range(100):
        acc = axpy(1e-3 * k, (1.0, 2.0, 3.0), acc)
    return acc[0]


def profile(robot_name: str) -> dict:
    import pinocchio as pin

    from device.backend import HumanInput
    from device.fields import FieldSet, GravityCompensation, PlaneWall, Spring
    from device.robots import load_robot
    from device.servo import LockstepDriver
    from device.sim import SimBackend

    rob = load_robot(robot_name)
    be = SimBackend(rob, seed=0)
    x0 = rob.fk(rob.q_home)
    drv = LockstepDriver(be).open()
    try:
        drv.set_field(FieldSet((
            Spring(tuple(x0 + [0.05, 0.0, 0.0]), 300.0, 10.0),
            PlaneWall(tuple(x0 + [0.0, 0.0, 0.002]), (0.0, 0.0, 1.0), 1000.0, 5.0),
            GravityCompensation(1.0, 1.0))))
        drv.set_human(HumanInput(target=x0 + [0.0, 0.05, 0.0], stiffness_n_per_m=200.0,
                                 damping_ns_per_m=5.0, max_force_n=30.0))
        core = drv.core
        k = [0]

        def tick() -> None:
            k[0] += 1
            t = k[0] * 1e-3
            core.tick(t)
            core.t_refresh = t  # the game refreshes every tick: no watchdog fade

        for _ in range(400):
            tick()
        s = be.read()
        q, v = s.q, s.v
        x, J = rob.kinematics(q)
        xd = np.dot(J, v)
        xl, vl, t = x.tolist(), xd.tolist(), core.t
        tau = core.tau.copy()
        m, d = be.model, be.model.createData()
        z = np.zeros(rob.nv)
        lwa = pin.LOCAL_WORLD_ALIGNED
        f3 = [1.0, 2.0, 3.0]
        inv_eps = 1.0 / 0.01

        def numpy_exact() -> None:  # the numpy calls a bit-exact tick keeps (see above)
            np.dot(J, v)
            np.dot(J.T, np.array(f3))
            np.dot(J.T, np.array(f3))
            np.tanh(v * inv_eps).tolist()
            np.array(vl0).tolist()
            np.array(vl0)
            np.array(vl0)
            np.array(vl0).tolist()
            np.array(vl0)

        vl0 = v.tolist()
        parts = {
            "py_ref": _py_ref,
            "floor_numpy_exact": numpy_exact,
            "aba": lambda: pin.aba(m, d, q, z, z),
            "tick": tick,
            "servo_read": be.read,
            "servo_kinematics": lambda: rob.kinematics(q),
            "servo_checks": lambda: core.safety.check_motion(t, q, v, 0.1, 1.0, None),
            "servo_passivity_scale": lambda: core._scale_stiffness(
                J, core.field.active_stiffness_n_per_m(xl, t), t, 1e-3),
            "servo_field_force": lambda: core.field.force(xl, vl, t),
            "servo_jt_f": lambda: np.dot(J.T, np.array((1.0, 2.0, 3.0))),
            "servo_gravity": lambda: core._gravity(q, 1.0, 1.0),
            "servo_observer": lambda: core._observe_and_control(t, q, v, tau, 1e-3),
            "plant_held_torque": lambda: be._held_torque(q, v),
            "floor_servo_jacobian": lambda: pin.computeFrameJacobian(rob.model, rob.data, q,
                                                                     rob.handle_id, lwa),
            "floor_servo_gravity": lambda: pin.computeGeneralizedGravity(
                rob.model_arm, rob.data_arm, q),
        }
        out: dict = {"robot": robot_name}
        for name, fn in parts.items():
            out[f"{name}_us"] = round(_best_us(fn, 500 if name == "tick" else NUMBER), 3)
        q_plant, v_plant = be.q.copy(), be.v.copy()

        def plant_step() -> None:
            be._write(tau, False)
            be.set_state(q_plant, v_plant)

        out["plant_step_us"] = round(_best_us(plant_step), 3)
        status = drv.read().status
    finally:
        drv.close()
    aba = out["aba_us"]
    floor = out["floor_servo_jacobian_us"] + out["floor_servo_gravity_us"] + 2.0 * aba
    exact = floor + out["floor_numpy_exact_us"]
    out["floor_us"] = round(floor, 3)
    out["exact_floor_us"] = round(exact, 3)
    out["tick_per_floor"] = round(out["tick_us"] / floor, 2)
    out["tick_per_exact_floor"] = round(out["tick_us"] / exact, 2)
    out["tick_per_py_ref"] = round(out["tick_us"] / out["py_ref_us"], 2)
    for key in list(out):
        if key.endswith("_us") and key != "aba_us":
            out[key.removesuffix("_us") + "_per_aba"] = round(out[key] / aba, 2)
    out["device_status"] = status
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="rehab3d,exo5,wrex5")
    ap.add_argument("--json")
    args = ap.parse_args()
    rows = [profile(r) for r in args.robot.split(",")]
    for r in rows:
        print(f"{r['robot']}: tick {r['tick_us']:.1f} µs = {r['tick_per_aba']:.1f} aba "
              f"(aba {r['aba_us']:.2f} µs) = {r['tick_per_floor']:.1f} × the Pinocchio floor "
              f"of {r['floor_us']:.1f} µs = {r['tick_per_exact_floor']:.1f} × the exact "
              f"floor of {r['exact_floor_us']:.1f} µs = {r['tick_per_py_ref']:.1f} × the "
              f"Python reference; plant step {r['plant_step_us']:.1f} µs")
        for key, val in r.items():
            if key.endswith("_us") and key not in ("tick_us", "aba_us", "floor_us",
                                                    "exact_floor_us", "plant_step_us"):
                print(f"    {key.removesuffix('_us'):24s} {val:7.2f} µs  "
                      f"{r[key.removesuffix('_us') + '_per_aba']:5.2f} aba")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    bad = [r for r in rows if r["device_status"] != "ok"]
    for r in bad:
        print(f"FAILED: {r['robot']}: the device ended {r['device_status']}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
