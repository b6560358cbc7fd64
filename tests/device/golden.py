"""Golden trajectories of the servo tick and the simulated plant (issue 15).

`run_scenario(robot_name)` plays one fixed 10 s scenario on the lockstep driver and
returns, per 1 ms tick, the joint reading q [rad], the joint velocity v [rad/s] and the
torque written τ [N·m] (the servo's state after the tick). The scenario exercises what
the tick does:

- 0–4 s: a spring towards the current goal (300 N/m, 20 N·s/m), a floor wall at 1.2 kN/m
  under the workspace centre and full gravity compensation; the moderate virtual patient
  reaches for four goals in turn (a new goal every second), acting at 60 Hz;
- 4.0 s: an emergency stop (the brake holds); 5.0 s: reset; 5.2 s: a channel (800 N/m)
  with half the arm's gravity compensated releases the brake and fades in;
- 7.5 s: error augmentation plus a damper, cross-fading from the channel;
- 8.5 s: a stiff box of springs summing above the passivity bound (the tick scales it);
- 9.0–9.25 s: the game stalls (no refresh): the watchdog starts fading the field out, and
  it fades back in; from 9.6 s it stalls for good: the fade ends in a protective stop.

`python -m tests.device.golden [DIR]` records the three robots' files (into
`tests/device/golden/` by default) from the code as it is, with the platform's
fingerprint; `tests/device/test_golden.py` asserts that the code reproduces them to 1e-9.
On a platform with another fingerprint (numpy, Pinocchio, BLAS or SIMD differ, and with
them last bits) the test records the reference afresh: this scenario, run on the device
and therapy code of `RECORDED_AT` taken out of git. Record the files only when the
physics or control is meant to change, and say so in the commit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from device.fields import (
    Channel,
    Damper,
    ErrorAugmentation,
    FieldSet,
    GravityCompensation,
    PlaneWall,
    Spring,
)
from device.robots import load_robot
from device.servo import LockstepDriver, frame_ticks
from device.sim import SimBackend
from therapy.intent import Goal
from therapy.virtual_patient import VirtualPatient, preset
from therapy.workspace import default_workspace

GOLDEN_DIR = Path(__file__).resolve().parent / "golden"
#: the commit whose code the files were recorded from (re-recorded when the servo began
#: rendering a refresh under 0.25 N without a cross-fade, `device.servo.FADE_MIN_STEP_N`)
RECORDED_AT = "b8dd7aa40b1cf24c192c68a95032e539b329e1e3"
ROBOTS = ("rehab3d", "exo5", "wrex5")
DURATION_S = 10.0
SEED = 11


def _goals(ws) -> list[np.ndarray]:
    c, half = ws.centre, 0.5 * ws.size
    return [c + half * np.array(d) for d in ((0.5, 0.3, 0.0), (-0.4, 0.5, 0.2),
                                             (-0.5, -0.3, -0.1), (0.3, -0.4, 0.3))]


def run_scenario(robot_name: str) -> dict[str, np.ndarray]:
    """The scenario's per-tick q, v and τ (arrays of shape (ticks, nv)), the tick times t
    [s] and the safety events logged (rows of time [s], `Reason`, `Status`)."""
    robot = load_robot(robot_name)
    ws = default_workspace(robot)
    rng = np.random.default_rng(SEED)
    vp = VirtualPatient(preset("moderate"), ws, rng)
    goals = _goals(ws)
    c = ws.centre
    floor = PlaneWall(point=tuple(c - np.array([0.0, 0.0, 0.3 * ws.size[2]])),
                      normal=(0.0, 0.0, 1.0), stiffness_n_per_m=1200.0,
                      damping_ns_per_m=5.0)
    channel = Channel(start=tuple(goals[2]), end=tuple(goals[3]), stiffness_n_per_m=800.0,
                      damping_ns_per_m=10.0, half_width_m=0.01, max_force_n=30.0)
    augment = FieldSet((ErrorAugmentation(start=tuple(goals[3]), end=tuple(goals[0]),
                                          gain_n_per_m=200.0, max_force_n=10.0,
                                          max_error_m=0.1),
                        Damper(8.0), GravityCompensation(1.0, 1.0)))
    box = FieldSet(tuple(Spring(target=tuple(g), stiffness_n_per_m=0.45
                                * robot.max_stiffness_n_per_m, damping_ns_per_m=5.0)
                         for g in (c, goals[0], goals[1]))
                   + (GravityCompensation(1.0, 1.0),))
    ticks = int(round(DURATION_S * 1000))
    out = {k: np.empty((ticks, robot.nv)) for k in ("q", "v", "tau")}
    t_out = np.empty(ticks)
    backend = SimBackend(robot, seed=SEED)
    with LockstepDriver(backend) as drv:
        k, frame = 0, 0
        hand = drv.read()
        while k < ticks:
            t = drv.t
            goal_i = int(t) % len(goals)
            goal = Goal(key=goal_i + 1, position_m=goals[goal_i], tolerance_m=0.02)
            stalled = 9.0 <= t < 9.25 or t >= 9.6
            if t < 4.0:
                drv.set_field(FieldSet((Spring(target=tuple(goals[goal_i]),
                                               stiffness_n_per_m=300.0,
                                               damping_ns_per_m=20.0, max_force_n=25.0),
                                        floor, GravityCompensation(1.0, 1.0))))
            elif t < 5.0:
                if hand.status != "estop":
                    drv.estop()
            elif t < 5.2:
                if hand.status != "ok":
                    drv.reset()
            elif t < 7.5:
                drv.set_field(FieldSet((channel, GravityCompensation(1.0, 0.5))))
            elif t < 8.5:
                drv.set_field(augment)
            elif not stalled:
                drv.set_field(box)
            drv.set_human(vp.act(hand, goal))
            n = min(frame_ticks(frame), ticks - k)
            for _ in range(n):
                hand = drv.step(1)
                core = drv.core
                out["q"][k], out["v"][k], out["tau"][k] = core.q, core.v, core.tau
                t_out[k] = core.t
                k += 1
            frame += 1
        events = np.array([(e.t, int(e.reason), int(e.status))
                           for e in drv.core.safety.events], dtype=float).reshape(-1, 3)
    return {"t": t_out, **out, "events": events}


def path(robot_name: str) -> Path:
    return GOLDEN_DIR / f"{robot_name}.npz"


def platform_fingerprint() -> str:
    """What the last bits of a trajectory depend on besides the code: numpy's and
    Pinocchio's versions, numpy's BLAS and the SIMD extensions numpy dispatches to (its
    products fuse multiply-adds, its tanh is its own). A recording compares bit for bit
    only on the same fingerprint."""
    import json

    import pinocchio as pin

    cfg = np.show_config(mode="dicts")
    blas = cfg.get("Build Dependencies", {}).get("blas", {})
    simd = cfg.get("SIMD Extensions", {})
    return json.dumps({"numpy": np.__version__, "pinocchio": pin.__version__,
                       "blas": [blas.get("name"), blas.get("version")],
                       "simd": sorted(simd.get("found", []))}, sort_keys=True)


def record(out_dir: Path = GOLDEN_DIR) -> None:
    """Record the three robots' scenarios into `out_dir` with this platform's fingerprint."""
    out_dir.mkdir(parents=True, exist_ok=True)
    fingerprint = np.array(platform_fingerprint())
    for name in ROBOTS:
        target = out_dir / f"{name}.npz"
        np.savez_compressed(target, **run_scenario(name), fingerprint=fingerprint)
        print(f"recorded {target}")


if __name__ == "__main__":
    import sys

    record(Path(sys.argv[1]) if len(sys.argv) > 1 else GOLDEN_DIR)
