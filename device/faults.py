"""Fault injection on demand: the fault kinds, the `--inject` syntax, and the schedule that
fires each fault at its time.

A fault is one hazard a clinic can meet, provoked on purpose at a known time so that an
installation, a reviewer or a test can watch the safety layer's control for it act:

==============  ======================================================  ===============
kind            what is injected                                        fired by
==============  ======================================================  ===============
nan-sensor      every reading from then on carries a NaN (force x)      backend base
force-spike     one force reading of `FORCE_SPIKE_N` (above any limit)  backend base
encoder-jump    joint J's position steps by more than it can move        backend base
                (its range + 3 × the plausibility margin), and stays
feedback-loss   readings stop: every read raises `BackendError`         backend base
game-stall      the game stops refreshing its field and keepalives      game loop
overrun         one servo period of `OVERRUN_PERIOD_S` (15 ms)          real-time loop
servo-kill      the real-time servo process is killed (SIGKILL)         real-time driver
bus-off         a CAN bus goes bus-off                                  CAN backend
emcy            a drive reports a fault (EMCY) with its error code      CAN backend
power-cut       the motor power is cut                                  CAN backend
==============  ======================================================  ===============

Syntax (`parse_inject`): ``KIND[:ARG]@T[,KIND[:ARG]@T…]`` — T is the time of the fault
in seconds of device (servo) time since the session's device started, finite and ≥ 0.
Two kinds take an argument, the others none:

- ``emcy[:CODE]``: the EMCY error code, 0x0001–0xFFFF, hexadecimal with ``0x`` or
  decimal (default 0x2310, "continuous over-current"); `Fault.arg` is the code as
  ``0x%04X`` (``emcy:8976@6`` and ``emcy:0x2310@6`` are the same fault, arg "0x2310").
- ``encoder-jump[:JOINT]``: the joint, numbered from 1 as the stop events number them
  (default 1); `Fault.arg` is the number as a string. Whether the robot has that joint
  is checked where the fault meets the robot (`Backend.inject_fault`).

Each kind may appear once. The parser is pure and strict: anything else is a
`ValueError` naming the token, what is wrong, and the valid kinds and syntax.

Where each kind fires: `BACKEND_KINDS` go to `Backend.inject_fault` at the servo tick at
or after T (the base handles `SENSOR_KINDS` in its `read()`; `CAN_KINDS` go to the hook
`_inject_fault`, which only the emulated CAN backend implements); `game-stall` is the
game loop's (it stops calling `set_field`/`keepalive` from T); `overrun` and `servo-kill`
need the real-time driver (`check_supported` refuses them in lockstep, where the
simulated plant waits for the loop and there is no servo process).

`FaultSchedule` holds the faults in time order and hands out those due at a time, once
each. `LockstepInjector` wraps a lockstep driver and fires its faults tick-exactly (it
splits a frame's `step(n)` at the fault's tick), recording the injection times; the
real-time driver (`device.realtime`) fires them in its servo loop.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

#: every fault kind, in the order the README's hazard table lists them
KINDS = ("nan-sensor", "force-spike", "encoder-jump", "feedback-loss", "game-stall",
         "overrun", "servo-kill", "bus-off", "emcy", "power-cut")
#: faults only the emulated CAN bus can make (`--device can-emu`)
CAN_KINDS = ("bus-off", "emcy", "power-cut")
#: sensor faults the backend base applies in its `read()`, on any backend
SENSOR_KINDS = ("nan-sensor", "force-spike", "encoder-jump", "feedback-loss")
#: faults fired into the backend (`Backend.inject_fault`) at the servo tick at/after T
BACKEND_KINDS = SENSOR_KINDS + CAN_KINDS
#: faults of the game's side
GAME_KINDS = ("game-stall",)
#: faults only the real-time driver can make (its loop's timing, its process)
REALTIME_KINDS = ("overrun", "servo-kill")

#: the force the force-spike reading shows [N]: 1.5 × the highest force limit the safety
#: layer allows (140 N, ISO/TS 15066's hand limit), so it is above any configured limit
FORCE_SPIKE_N = 210.0
#: the period the overrun fault makes [s]: one servo period of 15 ms (the overrun limit
#: is 10 ms)
OVERRUN_PERIOD_S = 0.015
#: the encoder-jump step, in multiples of the plausibility margin past the joint's range
ENCODER_JUMP_MARGINS = 3.0
#: the EMCY code an `emcy` fault without one reports: 0x2310, continuous over-current
EMCY_DEFAULT_CODE = 0x2310
#: times closer than this are the same servo tick [s] (float round-off of k·dt)
TICK_EPS_S = 1e-9

SYNTAX = "KIND[:ARG]@SECONDS[,KIND[:ARG]@SECONDS…]"


@dataclass(frozen=True)
class Fault:
    """One fault: its kind (one of `KINDS`), its time [s] of servo time, and its argument
    (`emcy`: the code as "0x%04X"; `encoder-jump`: the joint number from 1; else None)."""

    kind: str
    t_s: float
    arg: str | None = None

    def token(self) -> str:
        """The fault as `--inject` spells it (parses back to an equal fault)."""
        arg = f":{self.arg}" if self.arg is not None else ""
        return f"{self.kind}{arg}@{self.t_s:g}"

    @property
    def number(self) -> int | None:
        """The argument as a number (the EMCY code, the joint number), None without one."""
        return None if self.arg is None else int(self.arg, 0)

    @property
    def joint(self) -> int:
        """`encoder-jump`: the 0-based joint index."""
        if self.kind != "encoder-jump":
            raise ValueError(f"{self.kind} has no joint")
        return (self.number or 1) - 1

    @property
    def emcy_code(self) -> int:
        """`emcy`: the EMCY error code."""
        if self.kind != "emcy":
            raise ValueError(f"{self.kind} has no EMCY code")
        return EMCY_DEFAULT_CODE if self.number is None else self.number


def _valid() -> str:
    return f"valid kinds: {', '.join(KINDS)}; syntax {SYNTAX}"


def _parse_arg(kind: str, arg: str | None, token: str) -> str | None:
    if kind == "emcy":
        if arg is None:
            return f"0x{EMCY_DEFAULT_CODE:04X}"
        try:
            code = int(arg, 16) if arg.lower().startswith("0x") else int(arg, 10)
        except ValueError:
            code = -1
        if not 0x0001 <= code <= 0xFFFF or arg.strip() != arg or "_" in arg:
            raise ValueError(f"{token!r}: the EMCY code must be 0x0001–0xFFFF (hexadecimal "
                             f"with 0x, or decimal), got {arg!r}; {_valid()}")
        return f"0x{code:04X}"
    if kind == "encoder-jump":
        if arg is None:
            return "1"
        if not (arg.isascii() and arg.isdigit()) or int(arg) < 1:
            raise ValueError(f"{token!r}: the joint must be a number from 1, got {arg!r}; "
                             f"{_valid()}")
        return str(int(arg))
    if arg is not None:
        raise ValueError(f"{token!r}: {kind} takes no argument (only emcy:CODE and "
                         f"encoder-jump:JOINT do); {_valid()}")
    return None


def parse_inject(text: str) -> tuple[Fault, ...]:
    """Parse an `--inject` value into its faults, in time order (ties in the order given).

    Refuses (`ValueError` naming the token and the valid kinds) an empty value or token,
    an unknown kind, a missing, negative or non-finite time, an argument a kind does not
    take or a bad one, and a kind given twice."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"no fault given; {_valid()}")
    faults: list[Fault] = []
    seen: dict[str, str] = {}
    for raw in text.split(","):
        token = raw.strip()
        if not token:
            raise ValueError(f"empty fault in {text!r} (a stray comma?); {_valid()}")
        head, at, when = token.rpartition("@")
        if not at:
            raise ValueError(f"{token!r}: no time (KIND@SECONDS, e.g. nan-sensor@6); "
                             f"{_valid()}")
        kind, colon, arg = head.partition(":")
        if kind not in KINDS:
            raise ValueError(f"{token!r}: unknown kind {kind!r}; {_valid()}")
        if colon and not arg:
            raise ValueError(f"{token!r}: empty argument after ':'; {_valid()}")
        try:
            t_s = float(when)
        except ValueError:
            t_s = math.nan
            when_ok = False
        else:
            when_ok = when.strip() == when and "_" not in when
        if not (when_ok and math.isfinite(t_s) and t_s >= 0.0):
            raise ValueError(f"{token!r}: the time must be a finite number of seconds "
                             f">= 0, got {when!r}; {_valid()}")
        if kind in seen:
            raise ValueError(f"{token!r}: {kind} is given twice ({seen[kind]!r} and "
                             f"{token!r}); each kind may be injected once; {_valid()}")
        seen[kind] = token
        faults.append(Fault(kind, t_s + 0.0, _parse_arg(kind, arg if colon else None,
                                                         token)))
    return tuple(sorted(faults, key=lambda f: f.t_s))


def check_supported(faults: Iterable[Fault], *, device: str = "sim",
                    realtime: bool = False, nv: int | None = None,
                    robot: str | None = None) -> None:
    """Refuse, before anything runs, faults this run cannot make: the CAN kinds without
    `device="can-emu"`, overrun and servo-kill on the lockstep driver (`realtime`
    False), an encoder-jump of a joint the robot (`nv` joints) lacks, and, given the
    `robot`'s name on can-emu, a CAN fault its emulated bus cannot make
    (`device.can.emulated.check_can_fault`: emcy on AK motors, an unknown EMCY code).
    `ValueError` with the reason and what would make it."""
    faults = tuple(faults)
    if device == "can-emu" and robot is not None:
        from device.can.emulated import check_can_fault

        for f in faults:
            if f.kind in CAN_KINDS:
                check_can_fault(f, robot)
    for f in faults:
        if f.kind == "encoder-jump" and nv is not None and not 0 <= f.joint < nv:
            raise ValueError(f"{f.token()}: the robot has joints 1–{nv}, not {f.joint + 1}")
        if f.kind in CAN_KINDS and device != "can-emu":
            raise ValueError(f"{f.token()}: {f.kind} needs --device can-emu (the emulated CAN "
                             f"bus; this run's device is {device!r})")
        if f.kind in REALTIME_KINDS and not realtime:
            why = ("the lockstep driver's simulated plant waits for the loop, so a late "
                   "period is no hazard there" if f.kind == "overrun"
                   else "the lockstep driver has no servo process to kill")
            raise ValueError(f"{f.token()}: {f.kind} needs the real-time servo process (the "
                             f"window, or --driver realtime): {why}")


class FaultSchedule:
    """Faults in time order; `due(t)` hands out, once each, those whose time has come.

    `fired` lists (fault, time it fired [s]) in firing order."""

    def __init__(self, faults: Iterable[Fault] = (), kinds: Iterable[str] | None = None
                 ) -> None:
        keep = None if kinds is None else frozenset(kinds)
        self._pending = sorted((f for f in faults if keep is None or f.kind in keep),
                               key=lambda f: f.t_s)
        self.fired: list[tuple[Fault, float]] = []

    def __len__(self) -> int:
        return len(self._pending)

    def __bool__(self) -> bool:
        return bool(self._pending)

    @property
    def pending(self) -> tuple[Fault, ...]:
        return tuple(self._pending)

    @property
    def next_t(self) -> float:
        """The time of the next fault [s] (inf when none is left)."""
        return self._pending[0].t_s if self._pending else math.inf

    def due(self, t_s: float) -> tuple[Fault, ...]:
        """The faults due at time t_s [s] (time ≤ t_s, within `TICK_EPS_S`), each once;
        they are recorded in `fired` at t_s."""
        out: list[Fault] = []
        while self._pending and self._pending[0].t_s <= t_s + TICK_EPS_S:
            f = self._pending.pop(0)
            out.append(f)
            self.fired.append((f, t_s))
        return tuple(out)


class LockstepInjector:
    """A lockstep driver (`device.servo.LockstepDriver`) with faults fired at their tick.

    The same API as the driver it wraps (anything else is passed through): `step(n)`
    advances n ticks, stopping before the first tick at or after a fault's time to fire
    it, so the tick at T already reads the faulty sensors (backend kinds:
    `driver.backend.inject_fault`). From `game-stall` on, `set_field` and `keepalive`
    are dropped — the game's refreshes stop reaching the device — and `game_stalled`
    is True; the patient's hand (`set_human`, physics in the simulator) goes on.
    `injected` lists (fault, servo time it fired [s]). Real-time kinds are refused
    (`check_supported`), and so is a joint the robot lacks."""

    def __init__(self, driver: Any, faults: Iterable[Fault], device: str = "sim") -> None:
        faults = tuple(faults)
        check_supported(faults, device=device, realtime=False, nv=driver.robot.nv)
        self.driver = driver
        self.schedule = FaultSchedule(faults)
        self.game_stalled = False

    def __getattr__(self, name: str) -> Any:
        if name == "driver":  # not set yet (a failed __init__, a copy): no recursion
            raise AttributeError(name)
        return getattr(self.driver, name)

    def __enter__(self) -> LockstepInjector:
        self.driver.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.driver.close()

    @property
    def injected(self) -> list[tuple[Fault, float]]:
        return self.schedule.fired

    def step(self, n: int = 1) -> Any:
        driver, sched = self.driver, self.schedule
        if n < 0:
            raise ValueError(f"step(n) needs n >= 0, got {n}")
        dt = driver.dt_s
        while sched:
            k_now = round(driver.t / dt)
            k_fault = max(k_now + 1, math.ceil(sched.next_t / dt - 1e-6))
            if k_fault > k_now + n:
                break
            if k_fault - 1 > k_now:
                driver.step(k_fault - 1 - k_now)
                n -= k_fault - 1 - k_now
            for f in sched.due(k_fault * dt):
                if f.kind == "game-stall":
                    self.game_stalled = True
                else:
                    driver.backend.inject_fault(f)
        return driver.step(n)

    def set_field(self, field: Any) -> None:
        if not self.game_stalled:
            self.driver.set_field(field)

    def keepalive(self) -> None:
        if not self.game_stalled:
            self.driver.keepalive()


def as_faults(inject: str | Iterable[Fault] | None) -> tuple[Fault, ...]:
    """`inject` as faults: None → none, a string → `parse_inject` (its `ValueError` names
    --inject), faults → as given (in time order)."""
    if inject is None:
        return ()
    if isinstance(inject, str):
        try:
            return parse_inject(inject)
        except ValueError as exc:
            raise ValueError(f"--inject: {exc}") from None
    faults = tuple(inject)
    for f in faults:
        if not isinstance(f, Fault):
            raise ValueError(f"--inject: expected faults (device.faults.Fault), got {f!r}")
    return tuple(sorted(faults, key=lambda f: f.t_s))


def stop_report(events: Iterable[Any], injected: Sequence[tuple[Fault, float]]
                ) -> dict[str, Any] | None:
    """The stop an injection ended in, as a result's JSON shows it: the first stop event
    (`device.state.StopEvent`, status not ok) at or after the first injection, with the
    fault fired last before it and the stop's delay after that injection [ms]; None
    before any injection or stop. Times [s] are servo time, as `--inject`'s."""
    if not injected:
        return None
    t_first = min(t for _, t in injected)
    for ev in sorted(events, key=lambda e: e.t):
        if ev.status.label == "ok" or ev.t < t_first - TICK_EPS_S:
            continue
        fault, t_inj = max(((f, t) for f, t in injected if t <= ev.t + TICK_EPS_S),
                           key=lambda ft: ft[1])
        return {"t": round(ev.t, 4), "type": ev.status.label, "level": ev.level,
                "reason": ev.reason.text, "detail": ev.describe(), "kind": fault.kind,
                "injected_t": round(t_inj, 4),
                "after_injection_ms": round(1e3 * (ev.t - t_inj), 3)}
    return None


def injected_report(faults: Sequence[Fault], injected: Sequence[tuple[Fault, float]]
                    ) -> list[dict[str, Any]]:
    """Each requested fault, the time asked for and the servo time it fired [s] (None: it
    did not, the run ended first), for a result's JSON."""
    fired = {f: t for f, t in injected}
    return [{"kind": f.kind, "arg": f.arg, "t_requested": f.t_s,
             "t": None if f not in fired else round(fired[f], 4)} for f in faults]
