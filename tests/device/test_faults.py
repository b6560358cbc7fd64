"""Fault injection (issue 13, section 3): the `--inject` parser (every kind, every way to
get it wrong), what the backend base does with each sensor fault and the stop the servo
makes for it, the lockstep injector's tick-exact firing and game stall, and the
real-time driver's overrun, backend faults in its loop and servo kill."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from device.faults import (
    BACKEND_KINDS,
    CAN_KINDS,
    FORCE_SPIKE_N,
    KINDS,
    OVERRUN_PERIOD_S,
    REALTIME_KINDS,
    SENSOR_KINDS,
    Fault,
    FaultSchedule,
    LockstepInjector,
    check_supported,
    parse_inject,
    stop_report,
)
from device.fields import GravityCompensation
from device.robots import load_robot
from device.safety import ABS_FORCE_LIMIT_N, IMPLAUSIBLE_MARGIN_RAD, SafetyConfig
from device.servo import LockstepDriver
from device.sim import SimBackend
from device.state import Reason
from tests.device.helpers import run

# ------------------------------------------------------------------------------ parser


def test_the_interface_lists_all_ten_kinds_in_their_layers():
    assert KINDS == ("nan-sensor", "force-spike", "encoder-jump", "feedback-loss",
                     "game-stall", "overrun", "servo-kill", "bus-off", "emcy", "power-cut")
    assert CAN_KINDS == ("bus-off", "emcy", "power-cut")
    assert set(BACKEND_KINDS) == set(SENSOR_KINDS) | set(CAN_KINDS)
    assert set(SENSOR_KINDS) | set(CAN_KINDS) | {"game-stall"} | set(REALTIME_KINDS) \
        == set(KINDS)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("when, t", [("6", 6.0), ("0", 0.0), ("0.25", 0.25), ("1e1", 10.0)])
def test_every_kind_parses_at_a_time_and_round_trips(kind, when, t):
    (f,) = parse_inject(f"{kind}@{when}")
    assert f.kind == kind and f.t_s == t
    assert parse_inject(f.token()) == (f,)


def test_the_arguments_and_their_defaults():
    assert parse_inject("emcy@6") == (Fault("emcy", 6.0, "0x2310"),)
    assert parse_inject("emcy:0x2310@6") == parse_inject("emcy:8976@6")  # hex or decimal
    assert parse_inject("emcy:0X00ff@1")[0].arg == "0x00FF"
    assert parse_inject("emcy:0x1@1")[0].emcy_code == 1
    assert parse_inject("emcy:65535@1")[0].emcy_code == 0xFFFF
    assert parse_inject("encoder-jump@2") == (Fault("encoder-jump", 2.0, "1"),)
    assert parse_inject("encoder-jump:03@2")[0].arg == "3"
    assert parse_inject("encoder-jump:3@2")[0].joint == 2  # 0-based index
    assert Fault("emcy", 1.0).emcy_code == 0x2310  # built by hand: the default too


def test_several_faults_come_back_in_time_order_with_spaces_allowed_around_tokens():
    faults = parse_inject(" game-stall@9 , nan-sensor@2.5,force-spike@2.5,emcy:0x5530@0")
    assert [f.kind for f in faults] == ["emcy", "nan-sensor", "force-spike", "game-stall"]
    assert [f.t_s for f in faults] == [0.0, 2.5, 2.5, 9.0]


@pytest.mark.parametrize("text, says", [
    ("", "no fault given"),
    ("   ", "no fault given"),
    (",", "empty fault"),
    ("nan-sensor@1,", "empty fault"),
    ("nan-sensor@1,,force-spike@2", "empty fault"),
    ("bogus@1", "unknown kind 'bogus'"),
    ("NAN-SENSOR@1", "unknown kind 'NAN-SENSOR'"),
    ("nan_sensor@1", "unknown kind"),
    ("@1", "unknown kind ''"),
    ("nan-sensor", "no time"),
    ("nan-sensor@", "the time must be"),
    ("nan-sensor@abc", "the time must be"),
    ("nan-sensor@-0.001", "the time must be"),
    ("nan-sensor@-1", "the time must be"),
    ("nan-sensor@nan", "the time must be"),
    ("nan-sensor@inf", "the time must be"),
    ("nan-sensor@1e400", "the time must be"),
    ("nan-sensor@1_0", "the time must be"),
    ("nan-sensor@6s", "the time must be"),
    ("nan-sensor@6@7", "unknown kind"),
    ("nan-sensor:1@1", "takes no argument"),
    ("game-stall:x@1", "takes no argument"),
    ("bus-off:0@1", "takes no argument"),
    ("power-cut:1@1", "takes no argument"),
    ("overrun:15@1", "takes no argument"),
    ("emcy:@1", "empty argument"),
    ("emcy:0@1", "EMCY code"),
    ("emcy:0x0000@1", "EMCY code"),
    ("emcy:0x10000@1", "EMCY code"),
    ("emcy:65536@1", "EMCY code"),
    ("emcy:-1@1", "EMCY code"),
    ("emcy:0xZZ@1", "EMCY code"),
    ("emcy:1_0@1", "EMCY code"),
    ("emcy:0x2310:2@1", "EMCY code"),
    ("encoder-jump:0@1", "joint must be"),
    ("encoder-jump:-1@1", "joint must be"),
    ("encoder-jump:1.5@1", "joint must be"),
    ("encoder-jump:x@1", "joint must be"),
    ("encoder-jump:\u00b2@1", "joint must be"),  # a superscript two is a digit to str
    ("nan-sensor@1,nan-sensor@2", "given twice"),
    ("emcy:1@1,emcy:2@2", "given twice"),
])
def test_bad_values_are_refused_naming_the_token_and_the_valid_kinds(text, says):
    with pytest.raises(ValueError) as e:
        parse_inject(text)
    msg = str(e.value)
    assert says in msg
    assert "valid kinds: " + ", ".join(KINDS) in msg
    bad = [t.strip() for t in text.split(",") if t.strip()]
    if bad and "empty" not in says and "no fault" not in says:
        assert any(repr(t) in msg for t in bad)  # the offending token, quoted


_fault = st.builds(
    lambda kind, t, code, joint: Fault(
        kind, t, f"0x{code:04X}" if kind == "emcy" else str(joint)
        if kind == "encoder-jump" else None),
    st.sampled_from(KINDS), st.floats(0.0, 1e6, allow_nan=False),
    st.integers(1, 0xFFFF), st.integers(1, 12))


@settings(max_examples=100, deadline=None)
@given(st.lists(_fault, max_size=len(KINDS), unique_by=lambda f: f.kind))
def test_any_set_of_distinct_faults_parses_back_from_its_tokens(faults):
    text = ",".join(f"{f.kind}{'' if f.arg is None else ':' + f.arg}@{f.t_s!r}"
                    for f in faults)
    if not faults:
        with pytest.raises(ValueError):
            parse_inject(text)
        return
    assert parse_inject(text) == tuple(sorted(faults, key=lambda f: f.t_s))


@settings(max_examples=200, deadline=None)
@given(st.text(alphabet="nan-sesorfcpikgmyuwbl:@,0123456789.x-_ eE", max_size=40))
def test_any_text_either_parses_or_is_a_value_error(text):
    try:
        faults = parse_inject(text)
    except ValueError as e:
        assert "valid kinds" in str(e)
    else:
        assert faults and all(f.kind in KINDS and math.isfinite(f.t_s) and f.t_s >= 0
                              for f in faults)
        assert len({f.kind for f in faults}) == len(faults)


def test_runs_that_cannot_make_a_fault_refuse_it_with_what_would():
    for kind in CAN_KINDS:
        with pytest.raises(ValueError, match=f"{kind} needs --device can-emu"):
            check_supported(parse_inject(f"{kind}@1"), device="sim", realtime=True)
        check_supported(parse_inject(f"{kind}@1"), device="can-emu", realtime=False)
    with pytest.raises(ValueError, match="overrun needs the real-time servo process.*"
                                         "waits for the loop"):
        check_supported(parse_inject("overrun@1"), realtime=False)
    with pytest.raises(ValueError, match="servo-kill needs the real-time servo process"):
        check_supported(parse_inject("servo-kill@1"), realtime=False)
    check_supported(parse_inject("overrun@1,servo-kill@2"), realtime=True)
    with pytest.raises(ValueError, match="joints 1–3, not 4"):
        check_supported(parse_inject("encoder-jump:4@1"), nv=3)
    check_supported(parse_inject("encoder-jump:3@1"), nv=3)


def test_the_schedule_hands_out_each_fault_once_at_its_tick():
    s = FaultSchedule(parse_inject("force-spike@0.3,game-stall@0.1,nan-sensor@0.1"),
                      kinds=SENSOR_KINDS)
    assert len(s) == 2 and s.next_t == pytest.approx(0.1)
    assert s.due(0.099) == ()
    t = 0.1 - 1e-10  # a tick time k·dt a hair under T by round-off: still T's tick
    assert [f.kind for f in s.due(t)] == ["nan-sensor"]
    assert s.due(0.2) == ()
    assert [f.kind for f in s.due(5.0)] == ["force-spike"]
    assert not s and s.next_t == math.inf
    assert [(f.kind, tf) for f, tf in s.fired] == [("nan-sensor", t), ("force-spike", 5.0)]


# --------------------------------------------------------------------- backend base


@pytest.fixture(scope="module")
def robot():
    return load_robot("rehab3d")


def injected(robot, inject: str, seconds: float, refresh: bool = True, **kw):
    """A released lockstep device with `inject` fired by a `LockstepInjector`; refreshed
    like a 60 FPS game for `seconds`; returns (injector, state)."""
    drv = LockstepInjector(LockstepDriver(SimBackend(robot, seed=0), **kw).open(),
                           parse_inject(inject))
    drv.set_field(GravityCompensation())
    return drv, run(drv, seconds)


def first_stop(state):
    return next(e for e in state.events if e.status.label != "ok")


@pytest.mark.parametrize("kind, reason, status", [
    ("nan-sensor", Reason.SENSOR_NONFINITE, "protective_stop"),
    ("force-spike", Reason.FORCE_LIMIT, "protective_stop"),
    ("encoder-jump", Reason.POSITION_IMPLAUSIBLE, "fault"),
    ("feedback-loss", Reason.FEEDBACK_LOST, "fault"),
])
def test_each_sensor_fault_stops_the_device_at_the_tick_it_is_injected(robot, kind, reason,
                                                                       status):
    drv, s = injected(robot, f"{kind}@0.25", 0.4)
    assert s.status == status and s.reason == reason.text
    stop = first_stop(s)
    (fault, t_inj), = drv.injected
    assert fault.kind == kind and t_inj == pytest.approx(0.25)
    assert stop.reason is reason and stop.level == 1
    # the stop is the very tick that read the fault: 0 ms (feedback: within 3 periods)
    assert 0.0 <= stop.t - t_inj <= (3 if kind == "feedback-loss" else 0) * 1e-3 + 1e-9
    assert s.holding and np.all(s.tau == 0.0)  # braked with zero torque
    report = stop_report(s.events, drv.injected)
    assert report["reason"] == reason.text and report["kind"] == kind
    assert report["after_injection_ms"] == pytest.approx(1e3 * (stop.t - t_inj))


def test_a_fault_changes_nothing_before_its_tick_and_no_tick_is_lost(robot):
    plain = LockstepDriver(SimBackend(robot, seed=0)).open()
    plain.set_field(GravityCompensation())
    _, a = run(plain, 0.3, record=True)
    drv = LockstepInjector(LockstepDriver(SimBackend(robot, seed=0)).open(),
                           parse_inject("encoder-jump@0.2105"))  # tick 211, mid-frame
    drv.set_field(GravityCompensation())
    _, b = run(drv, 0.3, record=True)
    assert drv.t == plain.t == pytest.approx(0.3)  # the split frame kept its ticks
    # every frame up to the one holding tick 211 (frames end at ticks 16, 32, ..., 208)
    # is bit-identical to the run without the fault; from there on the reading jumped
    np.testing.assert_array_equal(a[:13], b[:13])
    assert drv.read().status == "fault"


def test_the_force_spike_is_one_reading_above_any_force_limit(robot):
    assert FORCE_SPIKE_N > ABS_FORCE_LIMIT_N  # above the highest limit a config may set
    cfg = SafetyConfig(force_limit_n=ABS_FORCE_LIMIT_N)
    drv, s = injected(robot, "force-spike@0.2", 0.3, config=cfg)
    assert first_stop(s).detail == pytest.approx(FORCE_SPIKE_N)
    drv.reset()
    s = drv.step(5)
    assert np.linalg.norm(s.force) < 1.0  # the next readings are the sensor's own again


@pytest.mark.parametrize("joint", [1, 2, 3])
def test_an_encoder_jump_is_implausible_for_each_joint_even_from_its_far_stop(robot, joint):
    j = joint - 1
    for q_j in (robot.hard_lower[j] - 0.9 * IMPLAUSIBLE_MARGIN_RAD, robot.q_home[j]):
        sim = SimBackend(robot, seed=0)
        drv = LockstepInjector(LockstepDriver(sim).open(),
                               parse_inject(f"encoder-jump:{joint}@0.002"))
        q = robot.q_home.copy()
        q[j] = q_j
        sim.set_state(q)
        s = drv.step(3)
        stop = next(e for e in s.events if e.reason is Reason.POSITION_IMPLAUSIBLE)
        assert int(stop.detail) == j and stop.t == pytest.approx(0.002)
        assert s.status == "fault"


def test_feedback_loss_lasts_and_a_reopened_device_reads_again(robot):
    sim = SimBackend(robot, seed=0)
    drv = LockstepDriver(sim).open()
    sim.inject_fault(Fault("feedback-loss", 0.0))
    drv.step(1)
    drv.reset()
    assert drv.step(3).status == "fault"  # still no reading after a reset
    sim.close()
    sim.open()
    assert np.all(np.isfinite(sim.read().q))


def test_faults_that_are_not_the_backends_are_refused_by_it(robot):
    sim = SimBackend(robot, seed=0).open()
    for kind in CAN_KINDS:
        with pytest.raises(ValueError, match=f"^{kind} needs --device can-emu$"):
            sim.inject_fault(parse_inject(f"{kind}@1")[0])
    for kind in ("game-stall", "overrun", "servo-kill"):
        with pytest.raises(ValueError, match="not a device fault"):
            sim.inject_fault(Fault(kind, 1.0))
    with pytest.raises(ValueError, match="joints 1–3, not 4"):
        sim.inject_fault(Fault("encoder-jump", 1.0, "4"))
    assert np.all(np.isfinite(sim.read().force_n))  # none of them took effect


def test_the_injector_refuses_what_lockstep_cannot_make(robot):
    drv = LockstepDriver(SimBackend(robot, seed=0))
    for text, says in (("overrun@1", "real-time"), ("servo-kill@1", "real-time"),
                       ("emcy@1", "can-emu"), ("encoder-jump:4@1", "joints 1–3")):
        with pytest.raises(ValueError, match=says):
            LockstepInjector(drv, parse_inject(text))


def test_a_fault_between_frames_fires_at_its_own_tick(robot):
    drv, s = injected(robot, "nan-sensor@0.2105", 0.3)  # inside a 16-tick frame
    assert drv.injected[0][1] == pytest.approx(0.211)  # the first tick at or after T
    assert first_stop(s).t == pytest.approx(0.211)


def test_game_stall_drops_the_refreshes_and_the_watchdog_stops_within_350_ms(robot):
    cfg = SafetyConfig()
    drv, s = injected(robot, "game-stall@0.3", 1.0)
    assert drv.game_stalled
    stop = first_stop(s)
    assert stop.reason is Reason.GAME_STALLED
    # the last refresh reached the device at the frame before T: the stop comes
    # game_timeout_s + fade_out_s after it, within one 60 Hz frame after T + 0.3 s
    after = stop.t - drv.injected[0][1]
    assert cfg.game_timeout_s + cfg.fade_out_s - 17e-3 <= after \
        <= cfg.game_timeout_s + cfg.fade_out_s + 1e-3
    assert after < 0.350


# ------------------------------------------------------------------ real-time driver


def _until(drv, pred, timeout_s):
    """Refresh like a 60 FPS game until pred(state) or the timeout; the last state."""
    end = time.monotonic() + timeout_s
    s = drv.read()
    while time.monotonic() < end and not pred(s):
        drv.keepalive()
        time.sleep(1 / 120)
        s = drv.read()
    return s


@pytest.mark.timeout(90)
def test_realtime_overrun_and_a_sensor_fault_in_the_servo_loop_then_servo_kill():
    from device.realtime import RealtimeDriver, ServoSpec

    faults = parse_inject("overrun@0.6,force-spike@1.0,servo-kill@1.5")
    drv = RealtimeDriver(ServoSpec(faults=faults)).open()
    try:
        drv.set_field(GravityCompensation())
        s = _until(drv, lambda s: s.status != "ok", 10.0)
        assert s.reason == Reason.OVERRUN.text
        stop = first_stop(s)
        (f, t_inj), = [x for x in drv.injected if x[0].kind == "overrun"]
        # the stop is the tick right after the injection's: the time between the two is
        # the late period the stop names, at least 15 ms
        assert stop.detail >= OVERRUN_PERIOD_S
        assert stop.t - t_inj == pytest.approx(stop.detail, abs=1e-6)
        # the force spike fires in the servo loop too: logged, at its own tick
        s = _until(drv, lambda s: any(e.reason is Reason.FORCE_LIMIT for e in s.events),
                   5.0)
        spike = next(e for e in s.events if e.reason is Reason.FORCE_LIMIT)
        t_spike = next(t for f, t in drv.injected if f.kind == "force-spike")
        assert 0.0 <= spike.t - t_spike <= 1e-9 and spike.detail == pytest.approx(
            FORCE_SPIKE_N)
        # servo-kill: the game side sees the servo gone as a fault, an event it keeps
        s = _until(drv, lambda s: s.status == "fault", 5.0)
        assert s.reason == Reason.SERVO_LOST.text
        assert drv._worker.exitcode == -9  # killed, no clean shutdown
        lost = [e for e in s.events if e.reason is Reason.SERVO_LOST]
        t_kill = next(t for f, t in drv.injected if f.kind == "servo-kill")
        assert len(lost) == 1 and t_kill >= 1.5 and lost[0].t >= t_kill
        # nothing the game sends releases it
        drv.reset()
        drv.set_field(GravityCompensation())
        time.sleep(0.05)
        assert drv.read().status == "fault"
    finally:
        t0 = time.monotonic()
        drv.close()
        assert time.monotonic() - t0 < 3.0


def test_realtime_driver_refuses_what_it_cannot_make_before_starting():
    from device.realtime import RealtimeDriver, ServoSpec

    with pytest.raises(ValueError, match="emcy needs --device can-emu"):
        RealtimeDriver(ServoSpec(faults=parse_inject("emcy@1"))).open()
    with pytest.raises(ValueError, match="mode='process'"):
        RealtimeDriver(ServoSpec(faults=parse_inject("servo-kill@1")), mode="thread").open()
