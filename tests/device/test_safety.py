"""Safety levels 1–4 of seed 000 and the watchdogs, each provoked on the simulated rehab3d."""

from __future__ import annotations

import math

import numpy as np
import pytest

from device.backend import HumanInput, Sensors
from device.fields import ConstantForce, Damper, GravityCompensation, Spring
from device.robots import load_robot
from device.safety import SafetyConfig
from device.servo import LockstepDriver
from device.sim import SimBackend
from device.state import Reason, Status, StopEvent
from tests.device.helpers import run


class RecordingSim(SimBackend):
    """A simulator that logs every command and can corrupt its next reading."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.writes: list[tuple[np.ndarray, bool]] = []
        self.poison: str | None = None

    def _read(self) -> Sensors:
        s = super()._read()
        if self.poison == "q":
            s.q[1] = math.nan
        elif self.poison == "v":
            s.v[0] = math.inf
        elif self.poison == "wild q":
            s.q[2] = self.robot.hard_upper[2] + 0.5  # a finite but impossible reading
        elif self.poison == "grip":
            s.grip_force_n = math.nan
        elif self.poison == "force":
            s.force_n[0] = math.inf
        return s

    def _write(self, tau, brake):
        self.writes.append((np.array(tau, dtype=float), brake))
        super()._write(tau, brake)


@pytest.fixture(scope="module")
def robot():
    return load_robot("rehab3d")


def make(robot, config=None, **kw):
    sim = RecordingSim(robot, seed=0, **kw)
    d = LockstepDriver(sim, config).open()
    return d, sim


def released(robot, config=None, field=None, **kw):
    d, sim = make(robot, config, **kw)
    d.set_field(field or GravityCompensation())
    run(d, 0.3)
    return d, sim


def assert_stopped(s, reason: Reason, level: int, status="protective_stop"):
    assert s.status == status
    assert s.reason == reason.text
    assert s.holding
    assert np.all(s.tau == 0.0)
    assert any(e.reason is reason and e.level == level for e in s.events)


def test_defaults_and_ceilings_of_the_software_limits():
    cfg = SafetyConfig()
    assert cfg.force_limit_n == 120.0 and cfg.speed_limit_m_s == 1.5
    assert cfg.game_timeout_s == 0.2 and cfg.fade_out_s == 0.1
    SafetyConfig(force_limit_n=140.0, speed_limit_m_s=3.0)
    with pytest.raises(ValueError, match="force_limit_n"):
        SafetyConfig(force_limit_n=141.0)
    with pytest.raises(ValueError, match="speed_limit_m_s"):
        SafetyConfig(speed_limit_m_s=3.01)
    with pytest.raises(ValueError, match="speed_limit_m_s"):
        SafetyConfig(speed_limit_m_s=math.nan)


def test_speed_limit_is_a_protective_stop_that_brakes(robot):
    d, sim = released(robot, SafetyConfig(speed_limit_m_s=0.3))
    x0 = d.read().position
    d.set_human(HumanInput(target=x0 + np.array([0.3, 0.0, 0.0]), stiffness_n_per_m=2000.0,
                           max_force_n=60.0))
    s = run(d, 0.5)
    assert_stopped(s, Reason.SPEED_LIMIT, 1)
    trip = next(e for e in s.events if e.reason is Reason.SPEED_LIMIT)
    assert 0.3 < trip.detail < 0.35  # caught within a tick of crossing 0.3 m/s
    assert np.linalg.norm(s.velocity) < 0.05  # the brake stopped it
    assert np.linalg.norm(s.position - x0) < 0.1


def test_interaction_force_limit_is_a_protective_stop(robot):
    d, sim = released(robot)
    d.set_human(HumanInput(force_n=np.array([0.0, 0.0, -130.0]), max_force_n=130.0))
    d.step(2)  # the sensor reads the new force on the next tick
    s = d.read()
    assert_stopped(s, Reason.FORCE_LIMIT, 1)


def test_limit_switch_brakes_before_the_hard_stop(robot):
    # without the arm's weight compensated the handle sinks, slowed by a damping field,
    # until theta2 reaches its switch
    d, sim = released(robot, field=GravityCompensation(device=1.0, arm=0.0) + Damper(20.0))
    s = run(d, 4.0)
    assert_stopped(s, Reason.LIMIT_SWITCH, 2)
    ev = next(e for e in s.events if e.reason is Reason.LIMIT_SWITCH)
    j = int(ev.detail)
    assert robot.hard_lower[j] < s.q[j] < robot.q_lower[j]  # held between switch and stop
    assert not any(e.reason is Reason.HARD_STOP for e in s.events)
    q_held = s.q.copy()
    s = run(d, 2.0)
    assert np.abs(s.q - q_held).max() < np.radians(0.5)


def test_hard_stop_contact_is_a_level_3_event(robot):
    # a brake too weak to hold lets the arm reach the mechanical stop
    d, sim = released(robot, field=GravityCompensation(device=1.0, arm=0.0),
                      brake_holding_nm=np.zeros(3))
    d.set_human(HumanInput(force_n=np.array([0.0, 0.0, -15.0])))
    s = run(d, 4.0)
    assert any(e.reason is Reason.HARD_STOP and e.level == 3 for e in s.events)
    assert s.q[1] >= robot.hard_lower[1] - np.radians(1.0)  # the stop held the joint


def test_estop_latches_cuts_torque_brakes_and_reset_never_restarts_motion(robot):
    d, sim = released(robot)
    x0 = d.read().position
    d.set_field(GravityCompensation() + Spring(x0 + np.array([0.1, 0.0, 0.0]), 300.0, 20.0))
    d.step(50)
    d.estop()
    s = d.step(1)
    assert_stopped(s, Reason.ESTOP, 4, status="estop")
    assert sim.writes[-1][1] is True and not sim.writes[-1][0].any()
    # sending fields does not release an e-stop
    d.set_field(GravityCompensation() + Spring(x0, 300.0))
    s = run(d, 1.0)
    assert s.status == "estop" and s.holding
    q_stop = s.q.copy()
    d.reset()
    s = run(d, 1.0)
    assert s.status == "ok" and s.holding  # reset alone: still braked
    assert np.abs(s.q - q_stop).max() < np.radians(0.5)
    assert any(e.reason is Reason.RESET for e in s.events)
    d.set_field(GravityCompensation() + Spring(x0, 300.0, 20.0))
    s = d.step(1)
    assert not s.holding and s.field_gain < 0.01  # released, fading in from zero
    s = run(d, 2.0)
    assert np.linalg.norm(s.position - x0) < 5e-3


@pytest.mark.filterwarnings("ignore:invalid value encountered")
@pytest.mark.parametrize("where", ["q", "v", "force", "grip"])
def test_non_finite_reading_stops_within_one_tick_and_writes_no_bad_torque(robot, where):
    d, sim = released(robot)
    sim.poison = where
    s = d.step(1)
    assert_stopped(s, Reason.SENSOR_NONFINITE, 1)
    tau, brake = sim.writes[-1]
    assert brake and not tau.any()
    assert all(np.all(np.isfinite(t)) for t, _ in sim.writes)


def test_an_impossible_joint_reading_is_a_sensor_fault(robot):
    d, sim = released(robot)
    sim.poison = "wild q"
    s = d.step(1)
    assert s.status == "fault" and s.reason == Reason.POSITION_IMPLAUSIBLE.text
    assert s.holding and sim.writes[-1][1] is True


@pytest.mark.filterwarnings("ignore:overflow encountered")
def test_non_finite_torque_is_never_written(robot):
    d, sim = released(robot)
    d.set_field(GravityCompensation() + ConstantForce((1e308, 1e308, 0.0)))
    s = run(d, 0.3)
    assert_stopped(s, Reason.TORQUE_NONFINITE, 1)
    assert all(np.all(np.isfinite(t)) for t, _ in sim.writes)


def test_stalled_game_fades_the_field_within_100_ms_then_holds(robot):
    d, sim = released(robot)
    x0 = d.read().position
    d.set_field(GravityCompensation() + Spring(x0, 300.0, 20.0))
    d.set_human(HumanInput(force_n=np.array([3.0, 0.0, 0.0])))
    run(d, 0.5)
    d.keepalive()
    t_last = d.t
    d.step(200)  # the game stops refreshing
    assert d.read().field_gain == pytest.approx(1.0)
    d.step(50)
    assert 0.4 < d.read().field_gain < 0.6  # halfway through the 100 ms fade
    s = d.step(51)
    assert_stopped(s, Reason.GAME_STALLED, 1)
    stall = next(e for e in s.events if e.reason is Reason.GAME_STALLED)
    assert stall.t - t_last == pytest.approx(0.3, abs=2e-3)
    # gravity compensation stayed on during the fade: the handle did not drop
    assert abs(s.position[2] - x0[2]) < 2e-3


def test_lost_feedback_is_a_fault_that_holds(robot):
    d, sim = released(robot)
    sim.fault_feedback = True
    s = d.step(1)
    assert s.status == "fault" and s.reason == Reason.FEEDBACK_LOST.text
    assert sim.writes[-1][1] is True


def test_loop_overrun_is_a_protective_stop_on_a_plant_that_keeps_moving(robot):
    class HardwareLikeSim(RecordingSim):
        plant_runs_between_ticks = True  # as hardware: time passes while the loop is late

    d = LockstepDriver(HardwareLikeSim(robot, seed=0)).open()
    d.set_field(GravityCompensation())
    run(d, 0.3)
    core = d.core
    core.tick(core.t + 0.011, period_s=0.011)
    assert_stopped(core.hand_state(), Reason.OVERRUN, 1)


def test_a_late_tick_does_not_stop_the_simulator_which_waits_for_the_loop(robot):
    d, sim = released(robot)
    core = d.core
    core.keepalive(core.t + 0.05)
    core.tick(core.t + 0.05, period_s=0.05)
    assert core.hand_state().status == "ok"


def test_every_stop_is_an_event_with_time_level_and_reason(robot):
    d, sim = released(robot)
    d.estop()
    s = d.step(3)
    ev = s.events[-1]
    assert ev.t == pytest.approx(d.t - 0.003, abs=1e-9)
    assert "level 4" in ev.describe() and "emergency stop" in ev.describe()


def test_a_stop_describes_its_detail_in_the_unit_it_is_in():
    """A joint is named from 1, an EMCY code in hex as drive manuals list it (8976 was
    printed as "8.98e+03"), a measured value with three digits."""
    def text(reason, detail):
        return StopEvent(1.0, 1, reason, Status.FAULT, detail).describe()

    assert "(joint 2)" in text(Reason.POSITION_IMPLAUSIBLE, 1.0)
    assert "(joint 3)" in text(Reason.LIMIT_SWITCH, 2.0)
    assert "(0x2310)" in text(Reason.DRIVE_FAULT, float(0x2310))
    assert "(0xFF00)" in text(Reason.DRIVE_FAULT, float(0xFF00))
    assert "(1.62)" in text(Reason.SPEED_LIMIT, 1.6234)
    assert text(Reason.DRIVE_FAULT, math.nan).endswith("(EMCY; the detail is its code) "
                                                        "-> fault")


def test_a_game_that_resumes_mid_fade_does_not_step_the_force_back(robot):
    d, sim = released(robot)
    d.keepalive()
    d.step(250)  # 50 ms into the 100 ms fade
    g_low = d.read().field_gain
    assert 0.4 < g_low < 0.6
    d.keepalive()  # the game is back
    gains = []
    for _ in range(150):
        d.keepalive()
        gains.append(d.step(1).field_gain)
    assert gains[0] <= g_low + 0.006  # 1 ms at 1/0.2 s
    assert np.max(np.diff(gains)) <= 0.0051 and gains[-1] == pytest.approx(1.0)


def test_release_after_a_long_stop_still_fades_in(robot):
    d, sim = released(robot)
    sim.poison = "q"
    d.step(1)
    sim.poison = None
    run(d, 2.0)  # stopped and braked for 2 s
    d.reset()
    d.set_field(GravityCompensation())
    assert d.step(1).field_gain <= 0.006
