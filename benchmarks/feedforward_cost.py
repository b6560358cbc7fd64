"""Benchmark: what the tracking feedforward adds to a servo tick (issue 17).

    python benchmarks/feedforward_cost.py [--robots rehab3d,exo5,wrex5] [--json out.json]

Per robot, two servo cores on a fixed reading (the arm at home, moving at 0.1 m/s
through J⁺, so the feedforward's joint velocity is not zero): one with passive mode's
tracking field (gravity compensation, the play area's walls, the tracking spring) and one
with the same field plus a `TrackingFeedforward` of a reference at 0.1 m/s and 0.5 m/s².
Their ticks are timed interleaved (N ticks each after 1 000 warm-up ticks), and one
`pin.aba` on the robot-plus-arm model between them as the reference of the same run.
Reported: the median tick of each [µs], the feedforward's added cost [µs] and its ratio
to one `aba`, and the tick with the feedforward as a fraction of the 1 ms period. The
run fails (exit 1) when a core did not stay able to move (a braked tick is cheaper) or
when a tick rendered no feedforward torque.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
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
    cores = []
    for f in fields:
        core = ServoCore(Fixed().open())
        core.set_field(f, 0.0)
        cores.append(core)
    model = robot.model_arm
    data = model.createData()
    q, tau0 = robot.q_home.copy(), np.zeros(robot.nv)
    plain, with_ff, aba = np.empty(n), np.empty(n), np.empty(n)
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
        if i >= 0:
            plain[i], aba[i], with_ff[i] = t1 - t0, t2 - t1, t3 - t2
    ok = all(c.safety.may_move for c in cores)
    rendered = float(np.linalg.norm(cores[1].tau - cores[0].tau))
    p, f, a = (float(np.median(x) * 1e6) for x in (plain, with_ff, aba))
    return {"robot": robot_name, "tick_us_p50": p, "tick_ff_us_p50": f, "aba_us_p50": a,
            "added_us": f - p, "added_per_aba": (f - p) / a, "tick_ff_per_period": f / 1e3,
            "ff_torque_nm": rendered, "ok": bool(ok and rendered > 0.0),
            "date": time.strftime("%Y-%m-%d %H:%M")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", default="rehab3d,exo5,wrex5")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    rows = [measure(r) for r in a.robots.split(",")]
    for r in rows:
        print(f"{r['robot']}: tick {r['tick_us_p50']:.1f} µs, with the feedforward "
              f"{r['tick_ff_us_p50']:.1f} µs (+{r['added_us']:.1f} µs = "
              f"{r['added_per_aba']:.2f} aba of {r['aba_us_p50']:.1f} µs); "
              f"{100 * r['tick_ff_per_period']:.1f} % of the 1 ms period; "
              f"feedforward torque {r['ff_torque_nm']:.3f} N·m"
              + ("" if r["ok"] else "  FAILED"))
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
