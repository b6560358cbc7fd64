"""Benchmark: the CAN master at 1 kHz against the drive emulator, 3 CiA 402 drives.

    python benchmarks/can_loop.py --seconds 10 --json out.json

The servo core (gravity compensation and a spring on rehab3d) ticks on an absolute 1 ms
deadline grid (sleep until 250 µs before, then spin) in the main thread; its backend is
`device.can.emulated.EmulatedCanBackend`: each tick the master sends 3 RPDOs and a SYNC
on the drives' python-can virtual bus and a SYNC on the sensors' bus, the emulator
thread steps the plant and answers with the drives' TPDOs and the force and grip
sensors' TPDOs, and the master waits for them (`--drives-only`: the drive bus alone, as
rehab3d.toml without its sensors). Reported:

- ticks, rate_hz, late_cycles (a tick that ended after the next deadline) and
  late_fraction;
- tick_us_p50 / p99 / max: the work of a tick (write, SYNC, feedback, servo maths);
- feedback_age_us_p50 / p99 / max: from the SYNC that sampled the drives (sent at the end
  of a tick, after the RPDOs) to the moment the next tick's `read` returns with every
  drive's TPDOs of that SYNC: the age of the reading the servo uses (about one period,
  since the servo samples once per period);
- frames_per_s: frames on the bus per second (master → drives and drives → master);
- the device status at the end (a protective stop would show here).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from device.can.emulated import EmulatedCanBackend  # noqa: E402
from device.fields import GravityCompensation, Spring  # noqa: E402
from device.robots import load_robot  # noqa: E402
from device.servo import ServoCore  # noqa: E402
from therapy.workspace import default_workspace  # noqa: E402

PERIOD_S = 1e-3
SPIN_S = 250e-6


def run(seconds: float, drives_only: bool = False) -> dict:
    rob = load_robot("rehab3d")
    backend = EmulatedCanBackend(rob, "cia402", seed=0)
    if drives_only:  # the drive bus alone: no sensor nodes, no second bus
        cfg = backend.config
        backend.config = dataclasses.replace(
            cfg, buses=tuple(b for b in cfg.buses if cfg.joints_on(b.name)),
            force_sensor=None, grip_sensor=None)
    backend.open()
    core = ServoCore(backend, None, PERIOD_S)
    x0 = default_workspace(rob).centre
    core.set_field(GravityCompensation(device=1.0, arm=1.0)
                   + Spring(tuple(x0), 200.0, 5.0, max_force_n=20.0), t=0.0)
    n = int(round(seconds / PERIOD_S))
    work = np.zeros(n)
    age = np.zeros(n)
    late = 0
    master = backend.master
    emu = backend.emulator
    t_sync = [float("nan")]
    age_now = [float("nan")]
    write, read = master.write, master.read

    def timed_write(tau, brake):  # the SYNC goes out at the end of write
        write(tau, brake)
        t_sync[0] = time.perf_counter()

    def timed_read():
        s = read()
        age_now[0] = time.perf_counter() - t_sync[0]
        return s

    master.write, master.read = timed_write, timed_read
    f0 = emu.stats.frames_in + emu.stats.frames_out
    t0 = time.perf_counter()
    try:
        for k in range(n):
            deadline = t0 + k * PERIOD_S
            while True:
                now = time.perf_counter()
                if now >= deadline:
                    break
                if deadline - now > SPIN_S:
                    time.sleep(deadline - now - SPIN_S)
            a = time.perf_counter()
            core.keepalive(k * PERIOD_S)
            core.tick(k * PERIOD_S, a - (t0 + (k - 1) * PERIOD_S) if k else PERIOD_S)
            b = time.perf_counter()
            work[k] = b - a
            age[k] = age_now[0]
            if b > deadline + PERIOD_S:
                late += 1
        wall = time.perf_counter() - t0
        frames = emu.stats.frames_in + emu.stats.frames_out - f0
        status = core.safety.status.name
    finally:
        backend.close()
    us = 1e6
    fin = age[np.isfinite(age)]
    return {
        "machine": platform.platform(), "python": platform.python_version(),
        "seconds": seconds, "ticks": n, "rate_hz": round(n / wall, 1),
        "late_cycles": late, "late_fraction": round(late / n, 5),
        "tick_us_p50": round(float(np.percentile(work, 50)) * us, 1),
        "tick_us_p99": round(float(np.percentile(work, 99)) * us, 1),
        "tick_us_max": round(float(work.max()) * us, 1),
        "feedback_age_us_p50": round(float(np.percentile(fin, 50)) * us, 1) if fin.size
        else None,
        "feedback_age_us_p99": round(float(np.percentile(fin, 99)) * us, 1) if fin.size
        else None,
        "feedback_age_us_max": round(float(fin.max()) * us, 1) if fin.size else None,
        "frames_per_s": round(frames / wall, 1),
        "sensor_bus": not drives_only,
        "status": status,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--json", help="write the figures here")
    p.add_argument("--drives-only", action="store_true",
                   help="the 3 drives' bus alone, without the force/grip sensor bus")
    args = p.parse_args()
    out = run(args.seconds, args.drives_only)
    print(json.dumps(out, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
