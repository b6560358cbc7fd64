"""Benchmark: what the tracking feedforward and a servo-side passive run add to a servo
tick (issue 17).

    python benchmarks/feedforward_cost.py [--robots rehab3d,exo5,wrex5] [--json out.json]

Per robot, two servo cores on a fixed reading (the arm at home, moving at 0.1 m/s
through J⁺, so the feedforward's joint velocity is not zero): one with passive mode's
tracking field (gravity compensation, the play area's walls, the tracking spring) and one
with the same field plus a `TrackingFeedforward` of a reference at 0.1 m/s and 0.5 m/s².
A third core runs the exercise itself (`device.passive_motion.PassiveMotion`: a 40 cm
circle on rehab3d, 16 cm on the exoskeletons, in 120 s so that it moves all through the
timed ticks; the servo's controller advancing its plan, its spring, compensation and
feedforward every tick) and publishes its status as the real-time process does
(`PassiveStatus.pack`). Their ticks are timed interleaved (N ticks each after 1 000
warm-up ticks), and one `pin.aba` on the robot-plus-arm model between them as the
reference of the same run. Reported: the median tick of each [µs], the added costs [µs]
and their ratio to one `aba`, the passive tick as a fraction of the 1 ms period, and the
one-off cost of a resume's replanning (`PathPlan.remaining_after`, best of 20). The run
fails (exit 1) when a core did not stay able to move (a braked tick is cheaper), when a
tick rendered no feedforward torque, or when the passive run was not moving.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import timeit
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

N = 20000
PERIOD_S = 1e-3


def measure(robot_name: str, n: int = N) -> dict[str, float | str]:
    import pinocchio as pin

    from device.backend import Backend, Sensors
    from device.fields import TrackingFeedforward
    from device.robots import load_robot
    from device.safety import SafetyConfig
    from device.servo import ServoCore
    from therapy.passive import _tracking_field

    robot = load_robot(robot_name)
    J = robot.jacobian(robot.q_home)
    v_hand = np.array([0.0, 0.1, 0.0])
    qd = J.T @ np.linalg.solve(J @ J.T, v_hand)

    class Fixed(Backend):
        def __init__(self) -> None:
            super().__init__(robot)
            self._s = Sensors(q=robot.q_home.copy(), v=qd.copy(), force_n=np.zeros(3),
                              grip=0.0, grip_force_n=0.0)

        def _read(self) -> Sensors:
            return self._s

        def _write(self, tau, brake) -> None:
            pass

    x0 = robot.fk(robot.q_home)
    ff = TrackingFeedforward(tuple(v_hand), (0.0, 0.5, 0.0), (0.0, 0.0, 0.0), 0.0, 0.05)
    fields = (_tracking_field(robot, SafetyConfig(), x0, v_hand, 0.0),
              _tracking_field(robot, SafetyConfig(), x0, v_hand, 0.0, ff))
    from device.fields import BoxWall, GravityCompensation
    from device.passive_motion import PassiveMotion

    lo, hi = robot.workspace_box()
    size = 0.40 if robot_name == "rehab3d" else 0.16
    # a period longer than the timed ticks, so the run is moving all along (the cost does
    # not depend on the speed)
    motion = PassiveMotion(1.0, "circle", "xy", tuple(0.5 * (lo + hi)), size, 120.0, 0.0,
                           60.0, 4.0, 0.5, 960.0, 40.0, 20.0)
    fields = (*fields, GravityCompensation() + BoxWall(tuple(lo - 0.01), tuple(hi + 0.01),
                                                       600.0, 1.0) + motion)
    cores = []
    for f in fields:
        core = ServoCore(Fixed().open())
        core.set_field(f, 0.0)
        cores.append(core)
    model = robot.model_arm
    data = model.createData()
    q, tau0 = robot.q_home.copy(), np.zeros(robot.nv)
    plain, with_ff, aba, passive = (np.empty(n) for _ in range(4))
    perf = time.perf_counter
    t = 0.0
    for i in range(-1000, n):
        t += PERIOD_S
        for c in cores:
            c.keepalive(t)
        t0 = perf()
        cores[0].tick(t)
        t1 = perf()
        pin.aba(model, data, q, qd, tau0)
        t2 = perf()
        cores[1].tick(t)
        t3 = perf()
        cores[2].tick(t)
        cores[2].passive.status().pack()  # what the real-time process publishes
        t4 = perf()
        if i >= 0:
            plain[i], aba[i], with_ff[i], passive[i] = t1 - t0, t2 - t1, t3 - t2, t4 - t3
    ok = all(c.safety.may_move for c in cores)
    moving = cores[2].passive.phase == "moving"
    rendered = float(np.linalg.norm(cores[1].tau - cores[0].tau))
    plan = cores[2].passive.plan
    replan = min(timeit.repeat(lambda: plan.remaining_after(10.0, 0.5), number=1,
                               repeat=20)) * 1e6
    p, f, a, ps = (float(np.median(x) * 1e6) for x in (plain, with_ff, aba, passive))
    return {"robot": robot_name, "tick_us_p50": p, "tick_ff_us_p50": f, "aba_us_p50": a,
            "tick_passive_us_p50": ps, "added_us": f - p, "added_per_aba": (f - p) / a,
            "passive_added_us": ps - p, "passive_added_per_aba": (ps - p) / a,
            "tick_passive_per_period": ps / 1e3, "replan_us": replan,
            "ff_torque_nm": rendered, "ok": bool(ok and rendered > 0.0 and moving),
            "date": time.strftime("%Y-%m-%d %H:%M")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", default="rehab3d,exo5,wrex5")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    rows = [measure(r) for r in a.robots.split(",")]
    for r in rows:
        print(f"{r['robot']}: tick {r['tick_us_p50']:.1f} µs; with the feedforward "
              f"{r['tick_ff_us_p50']:.1f} µs (+{r['added_us']:.1f} µs = "
              f"{r['added_per_aba']:.2f} aba of {r['aba_us_p50']:.1f} µs); the passive run "
              f"{r['tick_passive_us_p50']:.1f} µs (+{r['passive_added_us']:.1f} µs = "
              f"{r['passive_added_per_aba']:.2f} aba; "
              f"{100 * r['tick_passive_per_period']:.1f} % of the 1 ms period); a resume's "
              f"replanning {r['replan_us']:.0f} µs once; feedforward torque "
              f"{r['ff_torque_nm']:.3f} N·m" + ("" if r["ok"] else "  FAILED"))
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
