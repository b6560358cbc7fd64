"""Benchmark: the CAN master at 1 kHz against the drive emulator, 3 CiA 402 drives.

    python benchmarks/can_loop.py --seconds 10 --json out.json

The servo core (gravity compensation and a spring on rehab3d) ticks on an absolute 1 ms
deadline grid (sleep until 250 µs before, then spin) in the main thread; its backend is
`device.can.emulated.EmulatedCanBackend`: each tick the master sends 3 RPDOs and a SYNC
on the drives' python-can virtual bus and a SYNC on the sensors' bus, the emulator
thread steps the plant and answers with the drives' TPDOs and the force and grip
sensors' TPDOs, and the master waits for them (`--drives-only`: the drive bus alone, as
rehab3d.toml without its sensors). Master and emulator share one process, so one GIL:
what the emulator does while the master waits shows up in the master's tick. Reported:

- ticks, rate_hz, late_cycles (a tick that ended after the next deadline) and
  late_fraction;
- tick_us_p50 / p99 / max: the work of a tick (read, servo maths, write, SYNC);
- wait_us_p50 / p99 / max: the part of each tick the master spent blocked waiting for
  the feedback: the `recv` with a timeout in `CanBackend._collect` (called from `read`)
  while the virtual bus's queue was empty, timed by wrapping `recv` on the master's bus
  instances from here (device/ is untouched); a `recv` that finds a frame already queued
  is the master's work, not a wait. This is where the emulator thread's work (its
  receives, the plant step, its sends) lands when it did not fit in the tick's sleep;
- master_work_us_p50 / p99 / max: tick minus wait, the master's own work (its servo
  maths, its sends, its receives of frames that were there), and late_cycles_own_work:
  the ticks whose own work alone exceeded the period, i.e. would have been late had the
  tick started on its deadline and not waited for the bus; master_cpu_us_p50 / p99 /
  max: the CPU time the master's thread used in the tick (`time.thread_time`), so that
  own work well above it is time the thread was runnable but not running (the GIL held
  by the emulator thread, or the VM descheduling it), and late_cycles_own_cpu: the ticks
  whose master CPU time alone exceeded the period, what the master's computation would
  cost a tick with the interpreter to itself (drives on a real bus are other machines,
  the emulator thread is not); start_lag_us_p50 / p99: how far
  after its deadline each tick started (sleep overshoot, and the backlog of earlier late
  ticks: the grid is absolute, a loop that falls behind never catches up);
- emulator_busy_us_per_tick: the emulator thread's own busy time (`EmulatorStats.busy_s`)
  per tick;
- bus_frame_us_p50 / p99 (and bus_send_us_p50, bus_recv_us_p50): the cost of one frame
  through python-can's virtual bus, measured in this run (before and after the loop,
  pooled; `bus_frame_us_p50_before` / `_after` show the drift): a `send` on one
  `can.Bus(interface="virtual")` and the matching `recv` on a second bus of the same
  (fresh) channel, in one thread, an 8-byte frame as the PDOs are, over
  `BUS_FRAMES` frames each time; bus_frames_lost counts frames that did not arrive
  intact (any fails the run);
- bus_frames_per_tick: frames each tick puts through the buses, both ways (the
  emulator's frames in + out over the loop, per tick); bus_us_per_tick_est =
  bus_frame_us_p50 × bus_frames_per_tick, its share of tick_us_p50 (bus_share_of_tick),
  and bus_us_per_tick_master_est: the master's side of it (its sends of the frames the
  emulator received, its receives of those the emulator sent, at the measured send and
  recv costs), with its share of master_work_us_p50 (bus_share_of_master_work);
- the reference, measured in the same run (these VMs drift 40 % between minutes): one
  `pin.aba` on rehab3d's simulator model (`SimBackend.model`, the robot's `model_arm`)
  at its home posture, the mean of the medians before and after the loop (aba_us_p50,
  as in benchmarks/headless.py), and the ratios tick_per_aba, master_work_per_aba,
  wait_per_aba, bus_frame_per_aba;
- feedback_age_us_p50 / p99 / max: from the SYNC that sampled the drives (sent at the end
  of a tick, after the RPDOs) to the moment the next tick's `read` returns with every
  drive's TPDOs of that SYNC: the age of the reading the servo uses (about one period,
  since the servo samples once per period);
- frames_per_s: frames on the bus per second (master → drives and drives → master);
- the device status at the end (a protective stop would show here).

The run fails (exit 1, the reasons on stderr) when what it measured went wrong: a final
device status other than "ok", frames lost in the bus-cost measurement, or a figure that
is not finite (or a tick shorter than its own wait). Late cycles are figures, not
failures.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import reference  # noqa: E402
from device.can.emulated import EmulatedCanBackend  # noqa: E402
from device.fields import GravityCompensation, Spring  # noqa: E402
from device.robots import load_robot  # noqa: E402
from device.robots.base import Robot  # noqa: E402
from device.servo import ServoCore  # noqa: E402
from therapy.workspace import default_workspace  # noqa: E402

PERIOD_S = 1e-3
SPIN_S = 250e-6
#: frames timed through the virtual bus before the loop, and again after it
BUS_FRAMES = 3000
#: frames sent first and not timed (queues, caches, the allocator warmed up)
BUS_WARMUP = 200
#: pin.aba calls per reference measurement
ABA_CALLS = 5000
US = 1e6
_bench_channels = itertools.count()


# ------------------------------------------------------------------ pure helpers
def summary_us(name: str, seconds: np.ndarray | list[float],
               percentiles: tuple[int, ...] = (50, 99), maximum: bool = True,
               digits: int = 1) -> dict[str, float | None]:
    """`{name}_p50`, `{name}_p99` (each of `percentiles`) and `{name}_max` of durations
    given in seconds, in µs rounded to `digits`; the non-finite samples are left out, and
    with none left every figure is None. Pure."""
    x = np.asarray(seconds, dtype=float).ravel()
    x = x[np.isfinite(x)]
    keys = [f"{name}_p{p}" for p in percentiles] + ([f"{name}_max"] if maximum else [])
    if not x.size:
        return dict.fromkeys(keys, None)
    vals = [float(np.percentile(x, p)) for p in percentiles]
    if maximum:
        vals.append(float(x.max()))
    return {k: round(v * US, digits) for k, v in zip(keys, vals, strict=True)}


def count_over(seconds: np.ndarray, limit_s: float) -> int:
    """How many of `seconds` exceed `limit_s` (the ticks whose work alone is late). Pure."""
    return int(np.count_nonzero(np.asarray(seconds, dtype=float) > limit_s))


def ratio(a: float | None, b: float | None, digits: int = 3) -> float | None:
    """a / b rounded, None when either is missing or b is not positive. Pure."""
    if a is None or b is None or not b > 0:
        return None
    return round(a / b, digits)


#: the figures of a run that must be there, finite and positive
POSITIVE_KEYS = ("tick_us_p50", "tick_us_p99", "master_work_us_p50", "master_work_us_p99",
                 "master_cpu_us_p50",
                 "bus_frame_us_p50", "bus_frame_us_p99", "bus_send_us_p50",
                 "bus_recv_us_p50", "bus_frames_per_tick", "bus_us_per_tick_est",
                 "bus_share_of_tick", "bus_us_per_tick_master_est", "aba_us_p50",
                 "tick_per_aba", "master_work_per_aba", "bus_frame_per_aba")
#: the figures that must be there, finite and >= 0 (a loop that keeps up waits for
#: nothing: the emulator answered during the sleep)
NONNEGATIVE_KEYS = ("wait_us_p50", "wait_us_p99", "late_cycles", "late_cycles_own_work",
                    "late_cycles_own_cpu", "wait_per_aba")


def problems(r: dict[str, Any]) -> list[str]:
    """Why a run's figures do not measure what they claim (pure): the device did not end
    "ok", the bus-cost measurement lost frames, a figure is missing or not finite, or
    the master's own work exceeds the tick it is part of."""
    out = []
    if r.get("status") != "ok":
        out.append(f"the device ended in {r.get('status')!r}, not 'ok'")
    lost = r.get("bus_frames_lost")
    if lost != 0:
        out.append(f"the virtual-bus cost measurement lost {lost} of "
                   f"{r.get('bus_frames_timed')} frames")
    for key in POSITIVE_KEYS + NONNEGATIVE_KEYS:
        v = r.get(key)
        ok = isinstance(v, (int, float)) and math.isfinite(v) and (
            v > 0 if key in POSITIVE_KEYS else v >= 0)
        if not ok:
            out.append(f"{key} = {v!r}: not a finite "
                       f"{'positive' if key in POSITIVE_KEYS else 'non-negative'} figure")
    for p in ("p50", "p99"):
        w, t = r.get(f"master_work_us_{p}"), r.get(f"tick_us_{p}")
        if isinstance(w, (int, float)) and isinstance(t, (int, float)) \
                and math.isfinite(w) and math.isfinite(t) and w > t:
            out.append(f"master_work_us_{p} {w} exceeds tick_us_{p} {t}")
    return out


# ------------------------------------------------------------------ references
def bus_frame_cost(n: int = BUS_FRAMES, warmup: int = BUS_WARMUP
                   ) -> tuple[np.ndarray, np.ndarray, int]:
    """Per frame through python-can's virtual bus, in one thread: the seconds of a `send`
    on one bus and of the matching `recv` on a second bus of the same fresh channel, for
    `n` timed 8-byte frames (after `warmup` untimed ones), and how many frames did not
    arrive intact (missing, or another id or payload)."""
    import can

    channel = f"can-loop-frame-cost-{os.getpid()}-{next(_bench_channels)}"
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel)
    send_s, recv_s = np.empty(n), np.empty(n)
    lost = 0
    perf = time.perf_counter
    try:
        msg = can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False)
        for i in range(-warmup, n):
            payload = (i % 2**32).to_bytes(4, "little") + b"\x00\x01\x02\x03"
            msg.data[:] = payload
            t0 = perf()
            tx.send(msg)
            t1 = perf()
            got = rx.recv(0.1)
            t2 = perf()
            if i >= 0:
                send_s[i], recv_s[i] = t1 - t0, t2 - t1
                if got is None or got.arbitration_id != 0x181 or bytes(got.data) != payload:
                    lost += 1
        while rx.recv(0.0) is not None:  # a frame too many is a frame that went astray
            lost += 1
    finally:
        tx.shutdown()
        rx.shutdown()
    return send_s, recv_s, lost


def aba_us_p50(robot: Robot, n: int = ABA_CALLS) -> float:
    """Median µs of one `pin.aba` on the simulator's model (`SimBackend.model`: the
    robot's `model_arm`) at the robot's home posture, as benchmarks/headless.py does."""
    return reference.aba_us_p50(robot.model_arm, robot.q_home, n)


# ------------------------------------------------------------------ instrumentation
def _timed_recv(bus: Any, wait_s: list[float]) -> Callable[..., Any]:
    """`bus.recv` that adds to `wait_s[0]` the time of a call with a timeout made while
    the bus's queue was empty (the master blocked for its feedback); any other call goes
    straight through, uncounted."""
    recv = bus.recv
    queue = bus.queue  # python-can's VirtualBus: the queue `recv` reads
    perf = time.perf_counter

    def timed(timeout: float | None = None) -> Any:
        if (timeout is not None and timeout <= 0.0) or not queue.empty():
            return recv(timeout)
        t0 = perf()
        try:
            return recv(timeout)
        finally:
            wait_s[0] += perf() - t0

    return timed


def run(seconds: float, drives_only: bool = False) -> dict[str, Any]:
    rob = load_robot("rehab3d")
    aba_before = aba_us_p50(rob)
    send_a, recv_a, lost_a = bus_frame_cost()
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
    wait = np.zeros(n)
    lag = np.zeros(n)
    cpu = np.zeros(n)
    age = np.zeros(n)
    late = 0
    master = backend.master
    emu = backend.emulator
    t_sync = [float("nan")]
    age_now = [float("nan")]
    wait_s = [0.0]
    write, read = master.write, master.read

    def timed_write(tau: np.ndarray, brake: bool) -> None:  # the SYNC goes out at the end
        write(tau, brake)
        t_sync[0] = time.perf_counter()

    def timed_read() -> Any:
        s = read()
        age_now[0] = time.perf_counter() - t_sync[0]
        return s

    master.write, master.read = timed_write, timed_read
    for b in master.buses:
        if b.bus is not None:
            b.bus.recv = _timed_recv(b.bus, wait_s)
    f_in0, f_out0 = emu.stats.frames_in, emu.stats.frames_out
    busy0 = emu.stats.busy_s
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
            wait_s[0] = 0.0
            c = time.thread_time()
            a = time.perf_counter()
            core.keepalive(k * PERIOD_S)
            core.tick(k * PERIOD_S, a - (t0 + (k - 1) * PERIOD_S) if k else PERIOD_S)
            b_ = time.perf_counter()
            cpu[k] = time.thread_time() - c
            work[k] = b_ - a
            wait[k] = wait_s[0]
            lag[k] = a - deadline
            age[k] = age_now[0]
            if b_ > deadline + PERIOD_S:
                late += 1
        wall = time.perf_counter() - t0
        f_in = emu.stats.frames_in - f_in0  # master → emulator
        f_out = emu.stats.frames_out - f_out0  # emulator → master
        busy = emu.stats.busy_s - busy0
        status = core.safety.status.name.lower()
    finally:
        backend.close()
    send_b, recv_b, lost_b = bus_frame_cost()
    aba = 0.5 * (aba_before + aba_us_p50(rob))

    own = work - wait
    frame_a, frame_b = send_a + recv_a, send_b + recv_b
    frame = summary_us("bus_frame_us", np.concatenate([frame_a, frame_b]), maximum=False,
                       digits=2)
    send_p50 = summary_us("s", np.concatenate([send_a, send_b]), (50,), False, 2)["s_p50"]
    recv_p50 = summary_us("r", np.concatenate([recv_a, recv_b]), (50,), False, 2)["r_p50"]
    frames_per_tick = (f_in + f_out) / n if n else float("nan")
    frame_p50 = frame["bus_frame_us_p50"]
    bus_tick = frame_p50 * frames_per_tick if frame_p50 is not None else None
    bus_master = (f_in * send_p50 + f_out * recv_p50) / n \
        if n and send_p50 is not None and recv_p50 is not None else None
    tick = summary_us("tick_us", work)
    mw = summary_us("master_work_us", own)
    wt = summary_us("wait_us", wait)
    out: dict[str, Any] = {
        "machine": platform.platform(), "python": platform.python_version(),
        "seconds": seconds, "ticks": n, "rate_hz": round(n / wall, 1),
        "late_cycles": late, "late_fraction": round(late / n, 5),
        **tick, **wt, **mw,
        "late_cycles_own_work": count_over(own, PERIOD_S),
        "late_fraction_own_work": round(count_over(own, PERIOD_S) / n, 5),
        **summary_us("master_cpu_us", cpu),
        "late_cycles_own_cpu": count_over(cpu, PERIOD_S),
        "late_fraction_own_cpu": round(count_over(cpu, PERIOD_S) / n, 5),
        **summary_us("start_lag_us", lag, maximum=False),
        "emulator_busy_us_per_tick": round(busy / n * US, 1),
        **frame,
        "bus_frame_us_p50_before": summary_us("x", frame_a, (50,), False, 2)["x_p50"],
        "bus_frame_us_p50_after": summary_us("x", frame_b, (50,), False, 2)["x_p50"],
        "bus_send_us_p50": send_p50, "bus_recv_us_p50": recv_p50,
        "bus_frames_timed": 2 * BUS_FRAMES, "bus_frames_lost": lost_a + lost_b,
        "bus_frames_per_tick": round(frames_per_tick, 3),
        "bus_us_per_tick_est": round(bus_tick, 1) if bus_tick is not None else None,
        "bus_share_of_tick": ratio(bus_tick, tick["tick_us_p50"]),
        "bus_us_per_tick_master_est": round(bus_master, 1) if bus_master is not None
        else None,
        "bus_share_of_master_work": ratio(bus_master, mw["master_work_us_p50"]),
        "aba_us_p50": round(aba, 3),
        "tick_per_aba": ratio(tick["tick_us_p50"], aba, 1),
        "master_work_per_aba": ratio(mw["master_work_us_p50"], aba, 1),
        "wait_per_aba": ratio(wt["wait_us_p50"], aba, 1),
        "bus_frame_per_aba": ratio(frame_p50, aba, 2),
        **summary_us("feedback_age_us", age),
        "frames_per_s": round((f_in + f_out) / wall, 1),
        "sensor_bus": not drives_only,
        "status": status,
    }
    return out


def reading(r: dict[str, Any]) -> str:
    """A few lines saying what the figures mean (for the terminal)."""
    return "\n".join([
        f"late cycles {r['late_cycles']} of {r['ticks']} ({r['late_fraction']:.2%}); "
        f"on the master's own work alone {r['late_cycles_own_work']} "
        f"({r['late_fraction_own_work']:.2%}); on its CPU time alone "
        f"{r['late_cycles_own_cpu']} ({r['late_fraction_own_cpu']:.2%})",
        f"tick p50 {r['tick_us_p50']} µs = {r['tick_per_aba']} aba: master's own work "
        f"{r['master_work_us_p50']} µs ({r['master_work_per_aba']} aba; its CPU "
        f"{r['master_cpu_us_p50']} µs) + wait for the "
        f"feedback {r['wait_us_p50']} µs; emulator busy {r['emulator_busy_us_per_tick']} "
        f"µs/tick",
        f"virtual bus: {r['bus_frame_us_p50']} µs/frame (p99 {r['bus_frame_us_p99']}) = "
        f"{r['bus_frame_per_aba']} aba of {r['aba_us_p50']} µs; "
        f"{r['bus_frames_per_tick']} frames/tick → {r['bus_us_per_tick_est']} µs/tick, "
        f"{r['bus_share_of_tick']} of the tick p50; master's side "
        f"{r['bus_us_per_tick_master_est']} µs, {r['bus_share_of_master_work']} of its "
        f"own work",
    ])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--json", help="write the figures here")
    p.add_argument("--drives-only", action="store_true",
                   help="the 3 drives' bus alone, without the force/grip sensor bus")
    args = p.parse_args()
    if not args.seconds >= PERIOD_S:
        p.error(f"--seconds must be at least one period ({PERIOD_S} s)")
    out = run(args.seconds, args.drives_only)
    bad = problems(out)
    out["problems"] = bad
    print(json.dumps(out, indent=1))
    print(reading(out), file=sys.stderr)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    for msg in bad:
        print(f"FAIL: {msg}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
