"""Per-patient therapy settings and session plans, and their validation (issue 5,
"Therapist menu").

Owns what a therapist may set for one task (`TaskSettings`) — difficulty, strategy with
its gains, arm-weight support, force limit, session length, robot — the ranges every value
must lie in (`NUMBER_RANGES`, `CHOICES`), the parsing of a typed-in value
(`parse_value`, which refuses an invalid entry with its valid range), and a session plan
(an ordered list of tasks with durations, `check_plan`). Stored as JSON through
`therapy.records` (`Records.set_settings` / `Records.set_plan`); nothing here touches the
database or the screen.

Strategies are the therapist's names: `none` is the games' `off`; `passive` runs the
passive motion mode of seed 000 (`therapy.passive`) instead of the game, the robot moving
the arm and holding when the patient's force passes `passive_hold_n` (seed 000: 60 N).
The force limit is the session's protective-stop threshold
(`device.safety.SafetyConfig.force_limit_n`); it can only be set at or below the device's
120 N, never above, and the passive hold must lie below it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

from device.robots import KNOWN_ROBOTS
from therapy.strategies import RESIST_KINDS, Gains

TASK_NAMES = ("shelves", "stove", "eating", "armwash", "eggs")
STRATEGIES = ("none", "assist", "resist", "channel", "error_aug", "aan", "passive")
#: strategy name -> the games' assist mode (passive has none: it is its own exercise)
GAME_MODE = {"none": "off", "assist": "assist", "resist": "resist", "channel": "channel",
             "error_aug": "error_aug", "aan": "aan"}


@dataclass(frozen=True)
class NumberRange:
    """A closed range [lo, hi] in `unit`; `integer` values must be whole numbers."""

    lo: float
    hi: float
    unit: str
    integer: bool = False

    def describe(self) -> str:
        fmt = "{:.0f}" if self.integer else "{:g}"
        unit = f" {self.unit}" if self.unit else ""
        return f"{fmt.format(self.lo)}–{fmt.format(self.hi)}{unit}"


#: The numeric settings and their valid ranges. The gains' upper ends stay well inside the
#: robots' stable stiffness (1200–3900 N/m) and are capped again at the walls' share of it
#: when the field is built (`therapy.strategies.build_task_field`).
NUMBER_RANGES: dict[str, NumberRange] = {
    "level": NumberRange(1, 5, "", integer=True),
    "arm_support_pct": NumberRange(0, 100, "%"),
    "force_limit_n": NumberRange(20, 120, "N"),
    "duration_s": NumberRange(30, 1800, "s"),
    "assist_n_per_m": NumberRange(20, 400, "N/m"),
    "assist_max_force_n": NumberRange(2, 40, "N"),
    "resist_damping_ns_per_m": NumberRange(0, 40, "N·s/m"),
    "resist_elastic_n_per_m": NumberRange(0, 150, "N/m"),
    "resist_weight_kg": NumberRange(0, 2, "kg"),
    "channel_n_per_m": NumberRange(50, 600, "N/m"),
    "passive_hold_n": NumberRange(20, 110, "N"),
}
CHOICES: dict[str, tuple[str, ...]] = {
    "strategy": STRATEGIES,
    "resist_kind": RESIST_KINDS,
    "robot": KNOWN_ROBOTS,
}
#: The human labels of the settings, for the menu and the error messages.
LABELS: dict[str, str] = {
    "level": "difficulty", "strategy": "strategy", "resist_kind": "resistance kind",
    "arm_support_pct": "arm-weight support", "force_limit_n": "force limit",
    "duration_s": "session length", "robot": "robot", "assist_n_per_m": "assist stiffness",
    "assist_max_force_n": "assist force cap", "resist_damping_ns_per_m": "resist damping",
    "resist_elastic_n_per_m": "resist elastic stiffness",
    "resist_weight_kg": "resist weight", "channel_n_per_m": "channel stiffness",
    "passive_hold_n": "passive hold force",
}
#: A session plan holds 1..MAX_PLAN_ITEMS tasks of at most MAX_PLAN_TOTAL_S together.
MAX_PLAN_ITEMS = 12
MAX_PLAN_TOTAL_S = 2 * 3600.0


class SettingError(ValueError):
    """An invalid setting: the message names it and its valid range or choices."""


def _shown(value: Any) -> str:
    """`value` as an error message quotes it: its repr, shortened to 80 characters (an
    integer beyond 64 bits by its size: Python refuses to print one of 4300 digits)."""
    if isinstance(value, int) and value.bit_length() > 64:
        return f"an integer of {value.bit_length()} bits"
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def parse_value(name: str, value: Any) -> Any:
    """`value` (typed-in text or a number/choice) checked against `name`'s range or
    choices, returned as the stored type (int, float or str); `SettingError` otherwise."""
    if name in CHOICES:
        text = value.strip() if isinstance(value, str) else None
        if text not in CHOICES[name]:
            raise SettingError(f"{LABELS[name]} must be one of {', '.join(CHOICES[name])}; "
                               f"got {_shown(value)}")
        return text
    if name not in NUMBER_RANGES:
        raise SettingError(f"unknown setting {_shown(name)}; settings: "
                           f"{', '.join([*NUMBER_RANGES, *CHOICES])}")
    rng = NUMBER_RANGES[name]
    what = f"{LABELS[name]} must be {'a whole number' if rng.integer else 'a number'} " \
           f"in {rng.describe()}"
    bad = SettingError(f"{what}; got {_shown(value)}")
    if isinstance(value, bool):
        raise bad
    if isinstance(value, str):
        try:
            number = float(value.strip().replace(",", "."))
        except ValueError:
            raise bad from None
    elif isinstance(value, int | float):
        try:
            number = float(value)
        except OverflowError:  # an int beyond the float range (a hand-edited record)
            raise bad from None
    else:
        raise bad
    if not math.isfinite(number) or not rng.lo <= number <= rng.hi:
        raise bad
    if rng.integer:
        if number != int(number):
            raise bad
        return int(number)
    return number


@dataclass(frozen=True)
class TaskSettings:
    """What the therapist set for one task of one patient (validated on construction)."""

    task: str
    level: int = 1
    strategy: str = "none"
    resist_kind: str = "viscous"
    arm_support_pct: float = 100.0
    force_limit_n: float = 120.0
    duration_s: float = 120.0
    robot: str = "rehab3d"
    assist_n_per_m: float = Gains.assist_n_per_m
    assist_max_force_n: float = Gains.assist_max_force_n
    resist_damping_ns_per_m: float = Gains.resist_damping_ns_per_m
    resist_elastic_n_per_m: float = Gains.resist_elastic_n_per_m
    resist_weight_kg: float = Gains.resist_weight_kg
    channel_n_per_m: float = Gains.channel_n_per_m
    passive_hold_n: float = 60.0

    def __post_init__(self) -> None:
        if self.task not in TASK_NAMES:
            raise SettingError(f"unknown task {_shown(self.task)}; tasks: {', '.join(TASK_NAMES)}")
        for f in fields(self):
            if f.name != "task":
                object.__setattr__(self, f.name, parse_value(f.name, getattr(self, f.name)))
        if self.strategy == "passive" and self.passive_hold_n >= self.force_limit_n:
            raise SettingError(f"passive hold force ({self.passive_hold_n:g} N) must be below "
                               f"the force limit ({self.force_limit_n:g} N), where the robot "
                               f"makes a protective stop")

    @property
    def game_mode(self) -> str | None:
        """The games' assist mode, or None for the passive exercise."""
        return GAME_MODE.get(self.strategy)

    @property
    def arm_support(self) -> float:
        """Arm-weight support as the 0..1 fraction the fields take."""
        return self.arm_support_pct / 100.0

    def gains(self) -> Gains:
        return Gains(**{f.name: getattr(self, f.name) for f in fields(Gains)})

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def with_value(self, name: str, value: Any) -> TaskSettings:
        """A copy with one setting changed (validated: `SettingError` names the range)."""
        d = self.to_dict()
        d[name] = parse_value(name, value)
        return TaskSettings(**d)


def settings_from_dict(task: str, stored: Mapping[str, Any] | None) -> TaskSettings:
    """TaskSettings from what `Records.get_settings` returned (None: the defaults).
    Unknown keys are refused, so a typo never silently falls back to a default."""
    if stored is None:
        return TaskSettings(task)
    valid = {f.name for f in fields(TaskSettings)}
    if not isinstance(stored, Mapping):  # the record holds other JSON (a damaged file)
        raise SettingError(f"settings for task {_shown(task)} must be a table of setting: value, "
                           f"got {type(stored).__name__} {_shown(stored)}; settings: "
                           f"{', '.join(sorted(valid - {'task'}))}")
    unknown = sorted(k if isinstance(k, str) else _shown(k) for k in stored if k not in valid)
    if unknown:
        raise SettingError(f"unknown setting(s) {', '.join(unknown)} for task {_shown(task)}; "
                           f"settings: {', '.join(sorted(valid - {'task'}))}")
    return TaskSettings(**{**dict(stored), "task": task})


def check_plan(plan: Any) -> list[dict[str, Any]]:
    """A session plan (list of {"task": name, "duration_s": seconds}) validated: 1 to
    MAX_PLAN_ITEMS known tasks, each duration in the session-length range, at most
    MAX_PLAN_TOTAL_S together. Returns the normalised list."""
    if isinstance(plan, str | bytes) or not hasattr(plan, "__iter__"):
        raise SettingError(f"a session plan is a list of tasks with durations; got {_shown(plan)}")
    items = list(plan)
    if not 1 <= len(items) <= MAX_PLAN_ITEMS:
        raise SettingError(f"a session plan holds 1–{MAX_PLAN_ITEMS} tasks; got {len(items)}")
    out = []
    for i, item in enumerate(items):
        if not isinstance(item, Mapping) or set(item) != {"task", "duration_s"}:
            raise SettingError(f"plan item {i + 1} must have exactly 'task' and "
                               f"'duration_s'; got {_shown(item)}")
        if item["task"] not in TASK_NAMES:
            raise SettingError(f"plan item {i + 1}: unknown task {_shown(item['task'])}; tasks: "
                               f"{', '.join(TASK_NAMES)}")
        try:
            dur = parse_value("duration_s", item["duration_s"])
        except SettingError as e:
            raise SettingError(f"plan item {i + 1}: {e}") from None
        out.append({"task": item["task"], "duration_s": dur})
    total = sum(it["duration_s"] for it in out)
    if total > MAX_PLAN_TOTAL_S:
        raise SettingError(f"a session plan lasts at most {MAX_PLAN_TOTAL_S / 60:.0f} min; "
                           f"this one lasts {total / 60:.1f} min")
    return out


def default_plan() -> list[dict[str, Any]]:
    """The plan of a patient without one: every task once, 2 min each."""
    return [{"task": t, "duration_s": 120.0} for t in TASK_NAMES]
