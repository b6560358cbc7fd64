"""Passive motion inside the servo (`device.passive_motion`): the controller's rules on
scripted readings (the stop on the crossing reading, the frozen set point, the release,
the wait, the slower resume, holds during the wait, the completion), the primitive and
its status as data, and the servo keeping one run per `run_id`."""

from __future__ import annotations

import math

import numpy as np
import pytest

from device import paths
from device.fields import (
    FieldSet,
    GravityCompensation,
    TrackingFeedforward,
    pack_fields,
    unpack_fields,
)
from device.passive_motion import (
    MAX_STOPS,
    RELEASE_CONFIRM_S,
    STATUS_FLOATS,
    PassiveController,
    PassiveMotion,
    PassiveStatus,
)
from device.robots import load_robot
from device.servo import LockstepDriver
from device.sim import SimBackend

DT = 1e-3


def motion(**kw) -> PassiveMotion:
    base = dict(run_id=7.0, path="line", plane="xy", centre=(0.0, 0.68, 0.0), size_m=0.2,
                period_s=4.0, t_start_s=1.0, force_limit_n=60.0, wait_s=2.0,
                slow_factor=0.5, stiffness_n_per_m=1200.0, damping_ns_per_m=40.0)
    return PassiveMotion(**{**base, **kw})


def drive(ctrl: PassiveController, force_at, t_end: float, t0: float = 0.0):
    """Feed the controller one reading per millisecond with the force `force_at(t)` [N]
    along −y; returns [(t, phase, reference)] per tick."""
    out = []
    n = round((t_end - t0) / DT)
    for k in range(1, n + 1):
        t = t0 + k * DT
        f = force_at(t)
        ctrl.update(t, (0.0, -f, 0.0), abs(f), (0.0, 0.0, 0.0))
        out.append((t, ctrl.phase, np.array(ctrl.ref[0])))
    return out


def test_without_a_push_the_path_runs_from_its_start_time_to_its_period():
    ctrl = PassiveController(motion(), 96.0)
    trace = drive(ctrl, lambda t: 0.0, 6.0)
    plan = paths.plan_path("line", "xy", (0.0, 0.68, 0.0), 0.2, 4.0)
    pending = [x for x in trace if x[0] < 1.0 - 1e-9]
    assert all(ph == "pending" for _, ph, _ in pending)
    assert all(np.allclose(p, plan.sample(0.0)[0]) for _, _, p in pending)
    t, ph, p = trace[round(2.5 / DT) - 1]  # 1.5 s into the path
    assert ph == "moving" and np.allclose(p, plan.sample(1.5)[0])
    assert ctrl.completion_time_s == pytest.approx(4.0, abs=DT / 2)
    assert ctrl.phase == "complete" and np.allclose(ctrl.ref[0], plan.sample(4.0)[0])


def test_the_stop_is_the_crossing_reading_and_the_rest_follows_the_rules():
    """A 70 N push from 2.0005 s to 3.0 s (1 s into the path): the stop on the first
    reading over 60 N, the set point frozen there; the release 0.1 s after the force is
    back under (its first tick); the resume exactly the wait later, the rest of the path
    at half speed: the completion at resume + (4 − 1)/0.5 s."""
    ctrl = PassiveController(motion(), 96.0)
    trace = drive(ctrl, lambda t: 70.0 if 2.0005 <= t < 3.0 else 0.0, 12.0)
    phases = {t: ph for t, ph, _ in trace}
    (t_stop, t_rel, t_res, force), = ctrl.status().stops
    assert t_stop + 1.0 == pytest.approx(2.001, abs=1e-9)  # the first reading ≥ 2.0005
    assert force == 70.0 and phases[round(2.001, 3)] == "held"
    frozen = [p for t, ph, p in trace if ph == "held"]
    assert all(np.array_equal(p, frozen[0]) for p in frozen)
    plan = paths.plan_path("line", "xy", (0.0, 0.68, 0.0), 0.2, 4.0)
    assert np.allclose(frozen[0], plan.sample(1.001)[0])
    assert t_rel + 1.0 == pytest.approx(3.0, abs=1e-9)  # the first reading back under
    assert t_res + 1.0 == pytest.approx(3.0 + 2.0, abs=1e-9)
    assert ctrl.completion_time_s == pytest.approx(t_res + (4.0 - 1.001) / 0.5, abs=2e-3)


def test_a_push_during_the_wait_holds_again_without_a_new_stop():
    ctrl = PassiveController(motion(), 96.0)
    drive(ctrl, lambda t: 70.0 if (2.0 <= t < 2.5 or 3.5 <= t < 3.6) else 0.0, 9.0)
    st = ctrl.status()
    assert st.n_stops == 1 and st.n_holds == 1 and st.t_last_hold_s == pytest.approx(2.5)
    # the release is the second one's: 3.6 s, the resume 2 s after it
    assert st.stops[0][1] + 1.0 == pytest.approx(3.6) and st.stops[0][2] + 1.0 == \
        pytest.approx(5.6)


def test_a_noise_spike_shorter_than_the_release_time_keeps_the_hold():
    ctrl = PassiveController(motion(), 96.0)
    under = RELEASE_CONFIRM_S / 2
    drive(ctrl, lambda t: 70.0 if (2.0 <= t < 2.3 or 2.3 + under <= t < 2.4) else 0.0, 2.6)
    assert ctrl.status().stops[0][1] + 1.0 == pytest.approx(2.4)


def test_the_primitive_and_its_status_are_data():
    m = motion(damping_prior_ns_per_m=12.5)
    back = unpack_fields(pack_fields(GravityCompensation() + m))
    assert back.passive == m and back.force((0, 0.6, 0), (0, 0, 0), 0.0) == (0.0, 0.0, 0.0)
    assert len(m.pack()) == 15
    for bad, msg in ((dict(path="spiral"), "path"), (dict(slow_factor=0.0), "slow_factor"),
                     (dict(run_id=0.0), "run_id"), (dict(wait_s=math.nan), "wait_s"),
                     (dict(stiffness_n_per_m=1e6), "stiffness")):
        with pytest.raises(ValueError, match=msg):
            motion(**bad)
    with pytest.raises(ValueError, match="at most one passive motion"):
        FieldSet((m, motion(run_id=8.0)))
    with pytest.raises(ValueError, match="not both"):
        FieldSet((m, TrackingFeedforward((0.0, 0.0, 0.0))))
    ctrl = PassiveController(m, 96.0)
    drive(ctrl, lambda t: 70.0 if any(a <= t < a + 0.2 for a in np.arange(1.5, 40.0, 2.6))
          else 0.0, 40.0)
    st = ctrl.status()
    assert st.n_stops > MAX_STOPS and len(st.stops) == MAX_STOPS
    packed = st.pack()
    assert len(packed) == STATUS_FLOATS and PassiveStatus.unpack(packed) == st
    assert PassiveStatus.unpack([0.0] * STATUS_FLOATS) is None


def test_the_servo_keeps_one_run_per_run_id():
    rob = load_robot("rehab3d")
    with LockstepDriver(SimBackend(rob, seed=0)) as drv:
        m = motion(t_start_s=0.05, centre=tuple(rob.fk(rob.q_home) - [0.0, 0.1, 0.0]))
        for _ in range(100):  # the same data re-sent every frame: one run
            drv.set_field(GravityCompensation() + m)
            drv.step(16)
        first = drv.core.passive
        assert first is not None and drv.read().passive.phase == "moving"
        drv.set_field(GravityCompensation() + m)
        assert drv.core.passive is first
        drv.set_field(GravityCompensation() + motion(run_id=8.0, t_start_s=2.0))
        assert drv.core.passive is not first and drv.core.passive.phase == "pending"
        drv.set_field(GravityCompensation())
        drv.step(1)
        assert drv.core.passive is None and drv.read().passive is None
