"""Therapist settings and session plans: every value is checked against its range, an
invalid one is refused with that range, and the stored JSON round-trips."""

from __future__ import annotations

import json

import pytest

from therapy import strategies
from therapy.settings import (
    MAX_PLAN_ITEMS,
    NUMBER_RANGES,
    STRATEGIES,
    SettingError,
    TaskSettings,
    check_plan,
    default_plan,
    parse_value,
    settings_from_dict,
)


def test_defaults_are_the_strategies_constants() -> None:
    s = TaskSettings("shelves")
    assert s.gains() == strategies.DEFAULT_GAINS
    assert s.level == 1 and s.strategy == "none" and s.game_mode == "off"
    assert s.force_limit_n == 120.0 and s.arm_support == 1.0
    assert set(STRATEGIES) >= {"none", "assist", "resist", "channel", "aan", "passive"}
    assert TaskSettings("eggs", strategy="passive").game_mode is None


@pytest.mark.parametrize("name", sorted(NUMBER_RANGES))
def test_every_range_is_inclusive_and_refused_outside(name: str) -> None:
    r = NUMBER_RANGES[name]
    assert parse_value(name, r.lo) == r.lo and parse_value(name, str(r.hi)) == r.hi
    span = r.hi - r.lo
    for bad in (r.lo - max(1.0, 0.01 * span), r.hi + max(1.0, 0.01 * span), "nan", "inf",
                "", "abc", None, True):
        with pytest.raises(SettingError) as e:
            parse_value(name, bad)
        assert r.describe() in str(e.value)  # the message states the valid range


def test_typed_values_and_messages() -> None:
    assert parse_value("level", " 3 ") == 3 and isinstance(parse_value("level", "3"), int)
    assert parse_value("arm_support_pct", "42,5") == 42.5
    with pytest.raises(SettingError, match=r"difficulty must be a whole number in 1–5"):
        parse_value("level", "2.5")
    with pytest.raises(SettingError, match=r"force limit must be a number in 20–120 N; "
                                           r"got '150'"):
        parse_value("force_limit_n", "150")
    with pytest.raises(SettingError, match="strategy must be one of none, assist"):
        parse_value("strategy", "push")
    with pytest.raises(SettingError, match="robot must be one of rehab3d, exo5, wrex5"):
        parse_value("robot", "armeo")
    with pytest.raises(SettingError, match="unknown setting 'speed'"):
        parse_value("speed", 1)
    with pytest.raises(SettingError, match="unknown task 'chess'"):
        TaskSettings("chess")


def test_with_value_and_stored_round_trip() -> None:
    s = TaskSettings("stove").with_value("strategy", "resist").with_value("level", "4")
    s = s.with_value("resist_damping_ns_per_m", "25")
    stored = json.loads(json.dumps(s.to_dict()))
    assert settings_from_dict("stove", stored) == s
    assert s.gains().resist_damping_ns_per_m == 25.0
    with pytest.raises(SettingError, match="resist damping must be a number in 0–40"):
        s.with_value("resist_damping_ns_per_m", "41")
    assert settings_from_dict("stove", None) == TaskSettings("stove")
    with pytest.raises(SettingError, match="unknown setting"):
        settings_from_dict("stove", {**stored, "levle": 2})
    with pytest.raises(SettingError, match="difficulty"):
        settings_from_dict("stove", {**stored, "level": 9})  # a tampered record


def test_plans() -> None:
    plan = check_plan([{"task": "shelves", "duration_s": "90"},
                       {"task": "eggs", "duration_s": 60}])
    assert plan == [{"task": "shelves", "duration_s": 90.0},
                    {"task": "eggs", "duration_s": 60.0}]
    assert check_plan(default_plan()) == default_plan()
    with pytest.raises(SettingError, match="1–12 tasks; got 0"):
        check_plan([])
    with pytest.raises(SettingError, match="1–12 tasks"):
        check_plan([{"task": "eggs", "duration_s": 30}] * (MAX_PLAN_ITEMS + 1))
    with pytest.raises(SettingError, match="plan item 2: unknown task 'golf'"):
        check_plan([{"task": "eggs", "duration_s": 30}, {"task": "golf", "duration_s": 30}])
    with pytest.raises(SettingError, match="plan item 1: session length must be a number "
                                           "in 30–1800 s"):
        check_plan([{"task": "eggs", "duration_s": 10}])
    with pytest.raises(SettingError, match="at most 120 min"):
        check_plan([{"task": "eggs", "duration_s": 1800}] * 5)
    with pytest.raises(SettingError, match="exactly 'task' and 'duration_s'"):
        check_plan([{"task": "eggs"}])
    with pytest.raises(SettingError, match="list of tasks"):
        check_plan("shelves")


def test_passive_hold_lies_below_the_protective_stop() -> None:
    s = TaskSettings("shelves", strategy="passive")
    assert s.passive_hold_n == 60.0 and s.force_limit_n == 120.0  # seed 000's 60 N
    with pytest.raises(SettingError, match=r"passive hold force \(60 N\) must be below the "
                                           r"force limit \(50 N\)"):
        s.with_value("force_limit_n", 50)
    assert TaskSettings("shelves", force_limit_n=50).passive_hold_n == 60.0  # games: unused
