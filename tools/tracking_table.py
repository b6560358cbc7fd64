"""The passive mode's tracking table: max joint errors and max path error per robot, path,
plane and speed (issue 17), on the simulated robot with a relaxed healthy subject.

`python tools/tracking_table.py [--robots rehab3d,exo5,wrex5] [--jobs N] [--json OUT]`

Sizes and speeds: the seed's experiment is a 40 cm circle in 32 s (seed 000, section 4).
Each path runs at the largest size ≤ 0.40 m (in 1 cm steps) that the robot's workspace and
joint limits allow in that plane, with its period scaled by size/0.40 m (the same shape
and speed as the paper's, the path drawn smaller): "1x"; and at half that period: "2x".
The errors are `therapy.passive.PassiveResult`'s: every tick sampled, while moving.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PAPER_SIZE_M = 0.40
PAPER_PERIOD_S = 32.0


def largest_size(robot_name: str, path: str, plane: str) -> float | None:
    from device.robots import load_robot
    from device.safety import SafetyConfig
    from therapy.passive import PassiveParams, make_plan

    rob = load_robot(robot_name)
    for cm in range(40, 4, -1):
        size = cm / 100.0
        try:
            make_plan(PassiveParams(path=path, plane=plane, size_m=size,
                                    period_s=PAPER_PERIOD_S * size / PAPER_SIZE_M),
                      rob, SafetyConfig())
            return size
        except ValueError:
            continue
    return None


def one(job: tuple[str, str, str, float, str]) -> dict:
    from therapy.passive import PassiveParams, run_headless_passive

    robot, path, plane, size, speed = job
    period = PAPER_PERIOD_S * size / PAPER_SIZE_M / (2.0 if speed == "2x" else 1.0)
    t0 = time.perf_counter()
    out, r = run_headless_passive(PassiveParams(path=path, plane=plane, size_m=size,
                                                period_s=period), robot, "healthy", seed=0)
    return {"robot": robot, "path": path, "plane": plane, "size_m": size,
            "period_s": round(period, 3), "speed": speed,
            "completion_time_s": out["completion_time_s"],
            "max_joint_error_deg": out["max_joint_error_deg"],
            "max_path_error_mm": out["max_path_error_mm"],
            "wall_s": round(time.perf_counter() - t0, 2)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", default="rehab3d,exo5,wrex5")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    jobs = []
    for robot in a.robots.split(","):
        for path in ("line", "circle", "square"):
            for plane in ("xy", "yz"):
                size = largest_size(robot, path, plane)
                if size is None:
                    print(f"{robot} {path} {plane}: no size fits", flush=True)
                    continue
                jobs += [(robot, path, plane, size, s) for s in ("1x", "2x")]
    with ProcessPoolExecutor(a.jobs) as pool:
        rows = list(pool.map(one, jobs))
    bad = [r for r in rows if r["completion_time_s"] is None
           or abs(r["completion_time_s"] - r["period_s"]) > 2e-3]
    for r in rows:
        j = ", ".join(f"{e:.3f}" for e in r["max_joint_error_deg"])
        print(f"| {r['robot']} | {r['path']} | {r['plane']} | {r['size_m']:.2f} | "
              f"{r['period_s']:g} | {j} | {r['max_path_error_mm']:.2f} |", flush=True)
    if a.json:
        a.json.write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "rows": rows},
                                     indent=1))
    if bad:
        print(f"{len(bad)} runs did not complete in their period: {bad}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
