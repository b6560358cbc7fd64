"""The real-time driver: the servo loop in its own process at 1 kHz, talking to the game
through shared memory behind seqlocks.

The servo process (spawned, so it shares no interpreter state or GIL with the game) runs
`ServoCore.tick` on an absolute deadline grid (deadline_k = t0 + k·dt, never sleep(dt)):
it sleeps until `spin_s` before each deadline, then spins on `time.perf_counter()`.
Garbage collection is off in the loop. Three blocks cross the process boundary:

- control (game → servo): counters for field version, watchdog refresh, e-stop, reset,
  shutdown and the simulated human input; the game is its only writer;
- fields (game → servo): the packed field set, read only when the field version changes,
  unpacked and re-validated in the servo (a corrupt buffer keeps the old field);
- state (servo → game): the `HandState` numbers, the last eight stop events and loop
  statistics.

Neither side ever waits for the other. If the game stops refreshing, the core's watchdog
fades the field and holds; if the game process vanishes, the servo holds and exits after
`peer_grace_s`; if the servo stops publishing, `read()` reports a fault.

Where the OS allows it (CAP_SYS_NICE), the servo process runs SCHED_FIFO (`rt_priority`);
`benchmarks/servo_loop.py` reads back, inside the loop, what the OS granted and measures
the torque latency it gives (the README's measured figures).

`mode="thread"` runs the same loop in a thread of the calling process — the baseline the
benchmark compares against.

Recording (`ServoSpec.record` = N > 0, for benchmarks): the loop keeps, for its first N
ticks, in preallocated arrays, the period (wake-up to wake-up), the work (wake-up to state
published), the latency (the period's deadline on the grid, t0 + k·dt, to the moment
`ServoCore.tick` returned — the tick's last act is the backend write, so this is when the
period's torque was written; for the simulator that write includes the plant's step) and
the grid index k of that deadline; and for the whole run it counts the ticks and the grid
periods it skipped (a wake-up more than a period late resynchronises the grid: the tick
runs for the deadline it waited for, the periods between that and the one now under way
get no tick). It reads the scheduling policy, priority and CPU affinity back from the OS
in its own thread (Linux: `sched_getscheduler` of the thread's native id), at its start
and its end. `RealtimeDriver.close_and_collect_record()` returns all of it
(`LoopRecord`).

Fault injection (`ServoSpec.faults`, `device.faults`): the servo loop fires each backend
fault (`device.faults.BACKEND_KINDS`) into its backend at the first tick at or after its
servo time, and `overrun` makes that tick's period `OVERRUN_PERIOD_S` (15 ms) long by
sleeping through it; each fault's firing time travels back in the state block
(`RealtimeDriver.injected`). A simulated plant waits for the loop, where a late period
is no hazard and only counted (`device.servo`); so that the injected one meets the stop
hardware gets, the servo judges its periods as hardware's from the overrun's tick on
(`ServoSpec.hardware_timing` does so from the start — not the default, since the
start-up's own late periods would then stop a session before its injection).
`servo-kill` is the game side's: the first
`read()` that sees the servo time at or after T kills the servo process (SIGKILL, no
`finally`, as a crash) and from then on reads a fault, "servo process not responding",
with that stop as an event at the servo time it was seen (`Reason.SERVO_LOST`); nothing
the game sends can release it. `record_injection` lets the game note a fault it made
itself (the window's game-stall).
"""

from __future__ import annotations

import gc
import math
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from device.backend import PULSE_FLOATS, HumanInput
from device.faults import (
    BACKEND_KINDS,
    KINDS,
    OVERRUN_PERIOD_S,
    Fault,
    FaultSchedule,
    check_supported,
)
from device.fields import (
    MAX_FIELDS,
    SLOT_FLOATS,
    Field,
    as_field_set,
    check_stiffness,
    pack_fields,
    unpack_fields,
)
from device.passive_motion import STATUS_FLOATS, PassiveStatus
from device.safety import SafetyConfig
from device.shm import SeqlockBlock
from device.state import LEVEL_SOFTWARE, HandState, Reason, Status, StopEvent

# control block
C_FIELD_VER, C_REFRESH, C_ESTOP, C_RESET, C_SHUTDOWN, C_HUMAN_SEQ = range(6)
C_H_TARGET, C_H_HAS_TARGET, C_H_K, C_H_B, C_H_FORCE, C_H_FMAX, C_H_GRIP = 6, 9, 10, 11, 12, 15, 16
C_FIELD_EPOCH = 17  # the reset counter when the field was sent: only a newer one releases
C_H_PASSIVE_B = 18  # the arm's passive damping [N·s/m] (HumanInput.passive_damping_ns_per_m)
C_H_PULSE = 19  # HumanInput.pulse: PULSE_FLOATS slots, t_on NaN for none
C_SIZE = C_H_PULSE + PULSE_FLOATS
F_SIZE = MAX_FIELDS * SLOT_FLOATS
# state block
(S_T, S_TICKS, S_X, S_XD, S_F, S_GRIP, S_GRIP_N, S_STATUS, S_REASON, S_HOLDING, S_GAIN,
 S_EVENTS, S_PERIOD, S_PERIOD_MAX, S_LATE, S_ALIVE, S_FIELD_VER, S_FIELD_ERR) = (
    0, 1, 2, 5, 8, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23)
S_INJECTED = 24  # one slot per fault kind: the servo time it fired (NaN: not yet)
S_HEAD = S_INJECTED + len(KINDS)
EV_SLOTS, EV_SIZE = 8, 5
# stats block (ServoSpec.record = N): this header, then N periods, N works, N latencies
# and N grid indices
(ST_N, ST_TICKS, ST_MISSED, ST_POLICY, ST_PRIO, ST_POLICY_END, ST_PRIO_END, ST_TID,
 ST_PID, ST_CPUS) = range(10)
ST_HEAD = 10
ST_ARRAYS = 4


def stats_size(record: int) -> int:
    return ST_HEAD + ST_ARRAYS * record


def read_sched() -> tuple[float, float, float, float]:
    """The calling thread's scheduling as the OS has it in force: (policy, priority,
    native thread id, CPU affinity as a bit mask); -1 where the OS does not say. On Linux
    the policy is per thread: read with the thread's native id."""
    tid = float(threading.get_native_id())
    who = int(tid) if sys.platform.startswith("linux") else 0
    try:
        policy = float(os.sched_getscheduler(who))
        prio = float(os.sched_getparam(who).sched_priority)
    except (AttributeError, OSError):
        policy = prio = -1.0
    try:
        cpus = float(sum(1 << c for c in os.sched_getaffinity(who) if c < 52))
    except (AttributeError, OSError):
        cpus = -1.0
    return policy, prio, tid, cpus


def state_size(nv: int) -> int:
    return S_HEAD + 3 * nv + EV_SLOTS * EV_SIZE + STATUS_FLOATS


def passive_offset(nv: int) -> int:
    """Where the passive run's status (`device.passive_motion.PassiveStatus.pack`) sits
    in the state block: after the joints and the events."""
    return S_HEAD + 3 * nv + EV_SLOTS * EV_SIZE


@dataclass(frozen=True)
class ServoSpec:
    """What the servo side needs to build its robot, backend and core (picklable)."""

    robot: str = "rehab3d"
    robot_options: tuple[tuple[str, Any], ...] = ()
    backend: str = "sim"  # "sim", "can-emu" (master + drive emulator) or "can"
    config_path: str | None = None  # backend "can": the hardware description (TOML)
    seed: int = 0
    dt_s: float = 1e-3
    spin_s: float = 250e-6
    safety: SafetyConfig = SafetyConfig()
    peer_grace_s: float = 1.0
    record: int = 0  # number of periods to record for benchmarks
    cpu: int | None = None  # pin the servo process to this CPU (None: let the OS place it)
    #: SCHED_FIFO priority 1..99 for the servo process where the OS allows it (0: normal
    #: scheduling). The loop sleeps most of each period (spin ≤ spin_s plus the tick), so
    #: it never starves the game; the kernel's RT throttling caps it at 95 % regardless.
    rt_priority: int = 20
    #: faults to inject (`device.faults`): backend kinds and overrun fire in the loop
    faults: tuple[Fault, ...] = ()
    #: treat the plant as hardware from the start (its time runs while the loop is late,
    #: so a late period is a protective stop) even on the simulator; an injected overrun
    #: does so from its own tick on
    hardware_timing: bool = False


@dataclass(frozen=True)
class LoopRecord:
    """What a recording servo loop (`ServoSpec.record` > 0) measured; see the module
    docstring. Arrays hold the first `len(latency_s)` ticks, in order."""

    periods_s: np.ndarray  # wake-up to wake-up
    work_s: np.ndarray  # wake-up to state published
    latency_s: np.ndarray  # the period's deadline on the grid to its torque written
    grid: np.ndarray  # grid index k of each tick's deadline (t0 + k·dt)
    ticks: int  # ticks that ran, recorded or not
    missed: int  # grid periods that got no tick
    policy: int  # scheduling policy read back in the loop's thread at its start (-1: unknown)
    priority: int
    policy_end: int  # and at its end
    priority_end: int
    tid: int  # the loop thread's native id
    pid: int  # its process
    cpus: tuple[int, ...]  # its CPU affinity at the start (empty: unknown)


@dataclass
class _Names:
    control: str
    fields: str
    state: str
    stats: str | None


def _build_core(spec: ServoSpec):
    from device.robots import load_robot
    from device.servo import ServoCore
    from device.sim import SimBackend

    robot = load_robot(spec.robot, **dict(spec.robot_options))
    backend: Any
    if spec.backend == "sim":
        backend = SimBackend(robot, seed=spec.seed, dt_s=spec.dt_s)
    elif spec.backend == "can-emu":  # both ends of the virtual bus live in this process
        from device.can.emulated import EmulatedCanBackend

        backend = EmulatedCanBackend(robot, seed=spec.seed)
    elif spec.backend == "can":
        from device.can.config import load_config
        from device.can.master import CanBackend

        if spec.config_path is None:
            raise ValueError("backend 'can' needs a hardware config (config_path)")
        backend = CanBackend(robot, load_config(spec.config_path))
    else:
        raise ValueError(f"unknown backend {spec.backend!r}; known backends: sim, can-emu, "
                         f"can")
    if spec.hardware_timing:
        backend.plant_runs_between_ticks = True  # before the core reads it
    backend.open()
    return ServoCore(backend, spec.safety, spec.dt_s)


class _StatePublisher:
    """Writes the core's state into the state block; events only when there are new ones."""

    def __init__(self, block: SeqlockBlock, nv: int) -> None:
        self.block = block
        self.nv = nv
        self.buf = np.zeros(state_size(nv))
        self.buf[S_INJECTED:S_HEAD] = math.nan
        self._events_seen = 0

    def injected(self, fault: Fault, t: float) -> None:
        """Fault `fault` fired at servo time t [s] (published with the next state)."""
        self.buf[S_INJECTED + KINDS.index(fault.kind)] = t

    def publish(self, core, ticks: int, period: float, period_max: float, late: int,
                field_ver: float, field_err: float) -> None:
        s = core.safety
        buf, nv = self.buf, self.nv
        buf[S_T] = core.t
        buf[S_TICKS] = ticks
        buf[S_X:S_X + 3] = core.x
        buf[S_XD:S_XD + 3] = core.xd
        buf[S_F:S_F + 3] = core.f
        buf[S_GRIP] = core.grip
        buf[S_GRIP_N] = core.grip_force_n
        buf[S_STATUS] = s.status
        buf[S_REASON] = s.reason
        buf[S_HOLDING] = core.holding
        buf[S_GAIN] = core.gain
        buf[S_EVENTS] = s.event_count
        buf[S_PERIOD] = period
        buf[S_PERIOD_MAX] = period_max
        buf[S_LATE] = late
        buf[S_ALIVE] = 1.0
        buf[S_FIELD_VER] = field_ver
        buf[S_FIELD_ERR] = field_err
        o = S_HEAD
        buf[o:o + nv] = core.q
        buf[o + nv:o + 2 * nv] = core.v
        buf[o + 2 * nv:o + 3 * nv] = core.tau
        po = passive_offset(nv)
        ctrl = core.passive
        if ctrl is not None:
            buf[po:po + STATUS_FLOATS] = ctrl.status().pack()
        elif buf[po] != 0.0:
            buf[po] = 0.0  # no run: its first float says so
        if s.event_count != self._events_seen:
            self._events_seen = s.event_count
            ev = s.events
            e0 = o + 3 * nv
            for i in range(min(EV_SLOTS, len(ev))):
                e = ev[-1 - i]
                j = e0 + i * EV_SIZE
                buf[j:j + EV_SIZE] = (e.t, e.level, e.reason, e.status, e.detail)
        self.block.write(buf)

    def mark_exited(self) -> None:
        self.buf[S_ALIVE] = 0.0
        self.block.write(self.buf)


class _CommandReader:
    """Applies the game's commands to the core, each once (counters, not flags)."""

    def __init__(self, fields: SeqlockBlock) -> None:
        self.fields = fields
        self.seen = np.zeros(C_SIZE)
        self.fbuf = np.zeros(F_SIZE)
        self.field_err = 0.0

    def apply(self, core, c: np.ndarray, t: float) -> bool:
        """Apply one control snapshot; returns True when the game asks to shut down."""
        seen = self.seen
        if c[C_SHUTDOWN]:
            return True
        if c[C_ESTOP] != seen[C_ESTOP]:
            core.estop(t)
        if c[C_RESET] != seen[C_RESET]:
            core.reset(t)
        field_ver = seen[C_FIELD_VER]
        if c[C_FIELD_VER] != field_ver:
            if self.fields.read(self.fbuf) is not None:
                field_ver = c[C_FIELD_VER]
                try:
                    # a field sent before the latest reset may not release the brake
                    core.set_field(unpack_fields(self.fbuf), t,
                                   release=c[C_FIELD_EPOCH] == c[C_RESET])
                    self.field_err = 0.0
                except ValueError:
                    self.field_err = 1.0
                    core.keepalive(t)
            # else: the game is mid-write; read the new version on the next tick
        elif c[C_REFRESH] != seen[C_REFRESH]:
            core.keepalive(t)
        if c[C_HUMAN_SEQ] != seen[C_HUMAN_SEQ]:
            core.backend.set_human(unpack_human(c))
        seen[:] = c
        seen[C_FIELD_VER] = field_ver
        return False


def run_servo_loop(spec: ServoSpec, names: _Names, parent_alive=None,
                   own_process: bool = False) -> None:
    """The real-time loop. Runs until the control block asks for shutdown, or the parent
    has been gone for `peer_grace_s`. Same code for the process and the thread driver;
    only in its own process does it switch the garbage collector off."""
    core = ctrl = fblk = state = stats = publisher = None
    n_rec = ticks = missed = 0
    rec_period = np.zeros(spec.record)
    rec_work = np.zeros(spec.record)
    rec_latency = np.zeros(spec.record)
    rec_grid = np.zeros(spec.record)
    sched = (-1.0, -1.0, -1.0, -1.0)
    gc_was = gc.isenabled()
    try:
        core = _build_core(spec)
        nv = core.robot.nv
        ctrl = SeqlockBlock.attach(names.control, C_SIZE)
        fblk = SeqlockBlock.attach(names.fields, F_SIZE)
        state = SeqlockBlock.attach(names.state, state_size(nv))
        stats = (SeqlockBlock.attach(names.stats, stats_size(spec.record))
                 if names.stats else None)
        commands = _CommandReader(fblk)
        cbuf = np.zeros(C_SIZE)
        publisher = _StatePublisher(state, nv)
        dt, spin = spec.dt_s, spec.spin_s
        late = 0
        period_max = 0.0
        peer_lost_at = math.inf
        perf = time.perf_counter
        sleep = time.sleep
        faults = FaultSchedule(spec.faults, kinds=BACKEND_KINDS + ("overrun",))
        overrun_at = math.inf
        if own_process:
            gc.disable()
        # non-finite values are the safety layer's to catch, tick by tick; numpy's warnings
        # about them would only write to stderr from the loop (error state is per thread)
        np.seterr(all="ignore")
        if parent_alive is not None:  # its first call imports multiprocessing.connection
            parent_alive()  # (10–18 ms, measured): before the loop, not in its 50th tick
        sched = read_sched()
        t0 = perf()
        last = t0
        k = 0
        while True:
            k += 1
            deadline = t0 + k * dt
            remaining = deadline - perf()
            if remaining > spin:
                sleep(remaining - spin)
            while perf() < deadline:
                pass
            wake = perf()
            period = wake - last
            last = wake
            if period > 2e-3:
                late += 1
            if k > 1 and period > period_max:
                period_max = period
            k_tick = k  # this tick is its deadline's
            if wake - deadline > dt:  # missed whole periods: resynchronise the grid
                k = int((wake - t0) / dt)
                missed += k - k_tick
            t = wake - t0
            c = ctrl.read(cbuf)
            if c is not None and commands.apply(core, c, t):
                break
            if parent_alive is not None and k % 50 == 0 and not parent_alive():
                if peer_lost_at == math.inf:
                    peer_lost_at = t
                    core.safety.trip(t, LEVEL_SOFTWARE, Reason.PEER_LOST,
                                     Status.PROTECTIVE_STOP)
                elif t - peer_lost_at > spec.peer_grace_s:
                    break
            if t >= faults.next_t:
                for f in faults.due(t):
                    if f.kind == "overrun":
                        overrun_at = wake
                        # judged as on hardware from here on, whatever the plant: the
                        # injected late period must meet the stop hardware gets
                        core._overrun_matters = True
                    else:
                        core.backend.inject_fault(f)
                    publisher.injected(f, t)
            core.tick(t, period if k > 1 else None)
            written = perf()  # the tick ends with the backend write
            ticks += 1
            publisher.publish(core, k, period, period_max, late, commands.seen[C_FIELD_VER],
                              commands.field_err)
            if overrun_at != math.inf:  # this period lasts OVERRUN_PERIOD_S
                end = overrun_at + OVERRUN_PERIOD_S
                overrun_at = math.inf
                if end - perf() > spin:
                    sleep(end - perf() - spin)
                while perf() < end:
                    pass
            if n_rec < spec.record:
                rec_period[n_rec] = period
                rec_work[n_rec] = perf() - wake
                rec_latency[n_rec] = written - deadline
                rec_grid[n_rec] = k_tick
                n_rec += 1
    finally:
        if gc_was:
            gc.enable()
        if core is not None:
            core.backend.close()  # brakes with zero torque
        if publisher is not None:
            publisher.mark_exited()
        if stats is not None:
            n = spec.record
            out = np.zeros(stats_size(n))
            end = read_sched()
            out[ST_N], out[ST_TICKS], out[ST_MISSED] = n_rec, ticks, missed
            out[ST_POLICY], out[ST_PRIO], out[ST_TID], out[ST_CPUS] = sched
            out[ST_POLICY_END], out[ST_PRIO_END] = end[0], end[1]
            out[ST_PID] = os.getpid()
            for i, arr in enumerate((rec_period, rec_work, rec_latency, rec_grid)):
                out[ST_HEAD + i * n:ST_HEAD + (i + 1) * n] = arr
            stats.write(out)
        for block in (stats, ctrl, fblk, state):
            if block is not None:
                block.close()


def pack_human(c: np.ndarray, human: HumanInput) -> None:
    """Write every field of `human` into its slots of the control block `c` (pure; the
    inverse of `unpack_human`, so the servo's simulated hand is the game's)."""
    if human.target is not None:
        c[C_H_TARGET:C_H_TARGET + 3] = human.target
        c[C_H_HAS_TARGET] = 1.0
    else:
        c[C_H_HAS_TARGET] = 0.0
    c[C_H_K] = human.stiffness_n_per_m
    c[C_H_B] = human.damping_ns_per_m
    c[C_H_FORCE:C_H_FORCE + 3] = human.force_n
    c[C_H_FMAX] = human.max_force_n
    c[C_H_GRIP] = human.grip
    c[C_H_PASSIVE_B] = human.passive_damping_ns_per_m
    if human.pulse:
        c[C_H_PULSE:C_H_PULSE + PULSE_FLOATS] = human.pulse
    else:
        c[C_H_PULSE:C_H_PULSE + PULSE_FLOATS] = math.nan


def unpack_human(c: np.ndarray) -> HumanInput:
    """The `HumanInput` that `pack_human` wrote into the control block `c`."""
    target = c[C_H_TARGET:C_H_TARGET + 3].copy() if c[C_H_HAS_TARGET] else None
    return HumanInput(target=target, stiffness_n_per_m=float(c[C_H_K]),
                      damping_ns_per_m=float(c[C_H_B]),
                      force_n=c[C_H_FORCE:C_H_FORCE + 3].copy(),
                      max_force_n=float(c[C_H_FMAX]), grip=float(c[C_H_GRIP]),
                      passive_damping_ns_per_m=float(c[C_H_PASSIVE_B]),
                      pulse=() if math.isnan(c[C_H_PULSE]) else tuple(
                          float(x) for x in c[C_H_PULSE:C_H_PULSE + PULSE_FLOATS]))


def _process_main(spec: ServoSpec, names: _Names) -> None:
    # SIGTERM (RealtimeDriver.close's last resort) unwinds through the loop's `finally`,
    # which brakes the device with zero torque before the process ends
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    if spec.cpu is not None and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {spec.cpu})
        except OSError:
            pass  # not allowed or no such CPU: run unpinned
    if spec.rt_priority and hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(spec.rt_priority))
        except (OSError, PermissionError):
            pass  # needs CAP_SYS_NICE: run at normal priority
    parent = mp.parent_process()
    run_servo_loop(spec, names, parent_alive=(parent.is_alive if parent else None),
                   own_process=True)


class RealtimeDriver:
    """Runs the servo loop in its own process (or, as a baseline, a thread)."""

    def __init__(self, spec: ServoSpec | None = None, mode: str = "process",
                 start_timeout_s: float = 20.0, stale_s: float = 0.25) -> None:
        if mode not in ("process", "thread"):
            raise ValueError(f"mode must be 'process' or 'thread', got {mode!r}")
        self.spec = spec or ServoSpec()
        self.mode = mode
        self.start_timeout_s = start_timeout_s
        self.stale_s = stale_s
        self._worker: Any = None
        self._ctrl: SeqlockBlock | None = None
        self._stats: SeqlockBlock | None = None
        self._cbuf = np.zeros(C_SIZE)
        self._last_ticks = -1.0
        self._last_change = 0.0
        self.nv = 0
        self._kill = FaultSchedule(self.spec.faults, kinds=("servo-kill",))
        #: faults the game side made: (fault, servo time [s]) — servo-kill, game-stall
        self._game_injected: list[tuple[Fault, float]] = []
        self._lost: StopEvent | None = None

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> RealtimeDriver:
        if self._worker is not None:
            return self
        from device.robots import load_robot

        self.robot = load_robot(self.spec.robot, **dict(self.spec.robot_options))
        self.nv = self.robot.nv
        check_supported(self.spec.faults, device=self.spec.backend, realtime=True,
                        nv=self.nv)
        if self.mode == "thread" and any(f.kind == "servo-kill" for f in self.spec.faults):
            raise ValueError("servo-kill needs mode='process': a thread cannot be killed")
        self._kill = FaultSchedule(self.spec.faults, kinds=("servo-kill",))
        self._game_injected, self._lost = [], None
        self._cbuf = np.zeros(C_SIZE)  # fresh counters: a reopened driver starts clean
        self._cbuf[C_H_FMAX] = 60.0
        self._last_ticks, self._last_change = -1.0, time.monotonic()
        blocks: list[SeqlockBlock] = []
        try:
            for n in (C_SIZE, F_SIZE, state_size(self.nv)):
                blocks.append(SeqlockBlock.create(n))
            if self.spec.record:
                blocks.append(SeqlockBlock.create(stats_size(self.spec.record)))
        except Exception:
            for block in blocks:
                block.close()
            raise
        self._ctrl, self._fields, self._state = blocks[:3]
        self._stats = blocks[3] if self.spec.record else None
        self._sbuf = np.zeros(state_size(self.nv))
        names = _Names(self._ctrl.name, self._fields.name, self._state.name,
                       self._stats.name if self._stats else None)
        self._ctrl.write(self._cbuf)
        if self.mode == "process":
            ctx = mp.get_context("spawn")
            self._worker = ctx.Process(target=_process_main, args=(self.spec, names),
                                       name="servo-loop", daemon=True)
        else:
            self._worker = threading.Thread(target=run_servo_loop, args=(self.spec, names),
                                            name="servo-loop", daemon=True)
        self._worker.start()
        deadline = time.monotonic() + self.start_timeout_s
        while time.monotonic() < deadline:
            s = self._state.read(self._sbuf)
            if s is not None and s[S_TICKS] > 0:
                return self
            if not self._worker.is_alive():
                break
            time.sleep(0.01)
        exitcode = getattr(self._worker, "exitcode", None)
        alive = self._worker.is_alive()
        self.close()
        if not alive:
            raise RuntimeError(f"servo loop ended before its first tick (exit code {exitcode})")
        raise RuntimeError(f"servo loop did not start within {self.start_timeout_s} s")

    def close(self) -> None:
        """Ask the loop to stop (it brakes with zero torque), wait, then free the blocks."""
        if self._worker is None:
            return
        self._cbuf[C_SHUTDOWN] = 1.0
        self._ctrl.write(self._cbuf)
        self._worker.join(timeout=5.0)
        if self.mode == "process" and self._worker.is_alive():
            self._worker.terminate()
            self._worker.join(timeout=2.0)
        self._worker = None
        for block in (self._ctrl, self._fields, self._state, self._stats):
            if block is not None:
                block.close()

    def __enter__(self) -> RealtimeDriver:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------- commands
    def _send(self) -> None:
        if self._worker is None:
            raise RuntimeError("RealtimeDriver is not open: call open() (or use `with`)")
        self._ctrl.write(self._cbuf)

    def set_field(self, field: Field) -> None:
        """Send a new field and refresh the watchdog. A field stiffer than the robot
        renders stably raises `ValueError` here, before anything is sent."""
        if self._worker is None:
            raise RuntimeError("RealtimeDriver is not open: call open() (or use `with`)")
        fs = as_field_set(field)
        check_stiffness(fs, self.robot.max_stiffness_n_per_m, self.robot.name)
        self._fields.write(pack_fields(fs))
        self._cbuf[C_FIELD_VER] += 1
        self._cbuf[C_FIELD_EPOCH] = self._cbuf[C_RESET]
        self._cbuf[C_REFRESH] += 1
        self._send()

    def keepalive(self) -> None:
        self._cbuf[C_REFRESH] += 1
        self._send()

    def set_human(self, human: HumanInput) -> None:
        pack_human(self._cbuf, human)
        self._cbuf[C_HUMAN_SEQ] += 1
        self._send()

    def estop(self) -> None:
        self._cbuf[C_ESTOP] += 1
        self._send()

    def reset(self) -> None:
        self._cbuf[C_RESET] += 1
        self._send()

    # ---------------------------------------------------------------------- state
    def _refresh_state(self) -> None:
        """Copy the newest state into `_sbuf`; on a failed read the last whole snapshot
        stays."""
        if self._worker is not None:
            self._state.read(self._sbuf)

    def read(self) -> HandState:
        """The latest state; a servo that stopped publishing reads as a fault."""
        self._refresh_state()
        s = self._sbuf
        now = time.monotonic()
        if s[S_TICKS] != self._last_ticks:
            self._last_ticks = s[S_TICKS]
            self._last_change = now
        nv = self.nv
        o = S_HEAD
        events = []
        n_ev = int(s[S_EVENTS])
        e0 = o + 3 * nv
        for i in reversed(range(min(EV_SLOTS, n_ev))):
            j = e0 + i * EV_SIZE
            events.append(StopEvent(float(s[j]), int(s[j + 1]), Reason(int(s[j + 2])),
                                    Status(int(s[j + 3])), float(s[j + 4])))
        status, reason = Status(int(s[S_STATUS])), Reason(int(s[S_REASON]))
        if self._kill and float(s[S_T]) >= self._kill.next_t:
            self._kill_servo(self._kill.due(float(s[S_T])))
            now = time.monotonic()
        alive = self._worker is not None and self._worker.is_alive() and s[S_ALIVE] == 1.0
        if not alive or now - self._last_change > self.stale_s:
            status, reason = Status.FAULT, Reason.SERVO_LOST
            if self._lost is None:  # the game side's stop: an event at the time seen
                self._lost = StopEvent(self._servo_time(now), LEVEL_SOFTWARE,
                                       Reason.SERVO_LOST, Status.FAULT)
        if self._lost is not None:
            events.append(self._lost)
        return HandState(
            t=float(s[S_T]), position=s[S_X:S_X + 3].copy(), velocity=s[S_XD:S_XD + 3].copy(),
            force=s[S_F:S_F + 3].copy(), grip=float(s[S_GRIP]), grip_force_n=float(s[S_GRIP_N]),
            q=s[o:o + nv].copy(), v=s[o + nv:o + 2 * nv].copy(),
            tau=s[o + 2 * nv:o + 3 * nv].copy(), status=status.label, reason=reason.text,
            holding=bool(s[S_HOLDING]), field_gain=float(s[S_GAIN]), events=tuple(events),
            passive=PassiveStatus.unpack(s[passive_offset(nv):passive_offset(nv)
                                           + STATUS_FLOATS]))

    def _servo_time(self, now: float) -> float:
        """The servo time [s] at monotonic time `now`, from the newest state seen."""
        return float(self._sbuf[S_T]) + max(0.0, now - self._last_change)

    def _kill_servo(self, faults: tuple[Fault, ...]) -> None:
        """servo-kill: SIGKILL the servo process (no `finally` runs: a crash) and wait
        until it is gone."""
        worker = self._worker
        t = self._servo_time(time.monotonic())
        for f in faults:
            self._game_injected.append((f, t))
        if worker is not None and worker.is_alive() and worker.pid is not None:
            os.kill(worker.pid, signal.SIGKILL)
            worker.join(timeout=2.0)

    def record_injection(self, fault: Fault) -> None:
        """Note a fault the game made itself (the window's game-stall) at the servo time
        now, so that it shows in `injected`."""
        self._game_injected.append((fault, self._servo_time(time.monotonic())))

    @property
    def injected(self) -> list[tuple[Fault, float]]:
        """Each fault fired so far and the servo time [s] it fired, in time order: those of
        the servo loop (from the state block) and the game side's."""
        out = list(self._game_injected)
        if getattr(self, "_sbuf", None) is None:  # never opened
            return out
        fired = self._sbuf[S_INJECTED:S_HEAD]
        for f in self.spec.faults:
            t = float(fired[KINDS.index(f.kind)])
            if f.kind in BACKEND_KINDS + ("overrun",) and math.isfinite(t):
                out.append((f, t))
        return sorted(out, key=lambda ft: ft[1])

    def loop_stats(self) -> dict[str, float]:
        """Live loop figures: ticks, last and max period [s], periods later than 2 ms,
        and whether the last field sent failed validation in the servo."""
        self._refresh_state()
        s = self._sbuf
        return {"ticks": float(s[S_TICKS]), "period_s": float(s[S_PERIOD]),
                "period_max_s": float(s[S_PERIOD_MAX]), "late_gt_2ms": float(s[S_LATE]),
                "field_version": float(s[S_FIELD_VER]), "field_error": float(s[S_FIELD_ERR])}

    def close_and_collect(self) -> tuple[np.ndarray, np.ndarray]:
        """Stop the loop and return (periods [s], tick work [s]) it recorded."""
        rec = self.close_and_collect_record()
        return rec.periods_s, rec.work_s

    def close_and_collect_record(self) -> LoopRecord:
        """Stop the loop and return everything it recorded (`LoopRecord`). A loop that
        never wrote its statistics (killed) reads as zero ticks."""
        if self._stats is None:
            raise ValueError("ServoSpec.record was 0: nothing recorded")
        stats, n = self._stats, self.spec.record
        self._stats = None
        self.close()
        out = stats.read()
        stats.close()
        if out is None:
            raise RuntimeError("could not read the recorded statistics")
        count = int(out[ST_N])
        arrays = [out[ST_HEAD + i * n:ST_HEAD + i * n + count].copy()
                  for i in range(ST_ARRAYS)]
        if out[ST_PID] <= 0:  # never written (the loop was killed): nothing is known
            out[ST_POLICY] = out[ST_PRIO] = out[ST_POLICY_END] = out[ST_PRIO_END] = -1.0
            out[ST_CPUS] = -1.0
        mask = int(out[ST_CPUS])
        cpus = () if mask < 0 else tuple(c for c in range(52) if mask >> c & 1)
        return LoopRecord(*arrays, ticks=int(out[ST_TICKS]), missed=int(out[ST_MISSED]),
                          policy=int(out[ST_POLICY]), priority=int(out[ST_PRIO]),
                          policy_end=int(out[ST_POLICY_END]),
                          priority_end=int(out[ST_PRIO_END]), tid=int(out[ST_TID]),
                          pid=int(out[ST_PID]), cpus=cpus)
