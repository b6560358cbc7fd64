"""The contract every device backend meets; each new backend adds itself to BACKENDS."""

from __future__ import annotations

import numpy as np
import pytest

from device.backend import Backend, BackendError
from device.fields import GravityCompensation
from device.robots import load_robot
from device.servo import LockstepDriver
from device.sim import SimBackend


def _sim(name: str) -> Backend:
    return SimBackend(load_robot(name), seed=0)


def _can_emu(name: str) -> Backend:
    from device.can.emulated import EmulatedCanBackend

    return EmulatedCanBackend(load_robot(name), seed=0)


BACKENDS = {
    "can-emu-exo5": lambda: _can_emu("exo5"),         # 5 CiA 402 drives on two buses
    "can-emu-rehab3d": lambda: _can_emu("rehab3d"),   # 3 drives, sensors on a 2nd bus
    "can-emu-wrex5": lambda: _can_emu("wrex5"),       # 5 AK motors on two buses
    "sim-rehab3d": lambda: _sim("rehab3d"),
    "sim-exo5": lambda: _sim("exo5"),
    "sim-wrex5": lambda: _sim("wrex5"),
}


@pytest.fixture(params=sorted(BACKENDS))
def backend(request):
    b = BACKENDS[request.param]()
    yield b
    b.close()


def test_io_on_a_closed_backend_is_an_error(backend):
    with pytest.raises(BackendError, match="closed"):
        backend.read()
    with pytest.raises(BackendError, match="closed"):
        backend.write(np.zeros(backend.robot.nv), True)


def test_open_and_close_are_idempotent_and_a_context_manager(backend):
    assert backend.open() is backend
    backend.open()
    assert backend.is_open
    backend.close()
    backend.close()
    assert not backend.is_open
    with backend as b:
        assert b.is_open
    assert not backend.is_open


def test_a_reading_has_the_documented_shapes_and_ranges(backend):
    with backend:
        s = backend.read()
        nv = backend.robot.nv
        assert s.q.shape == (nv,) and s.v.shape == (nv,) and s.force_n.shape == (3,)
        assert 0.0 <= s.grip <= 1.0 and s.grip_force_n >= 0.0
        assert np.all(np.isfinite(s.q)) and np.all(np.isfinite(s.v))
        assert s.hard_stop is None or s.hard_stop.shape == (nv,)


def test_the_reading_is_a_copy_not_a_view(backend):
    with backend:
        s = backend.read()
        s.q[:] = 99.0
        assert not np.any(backend.read().q == 99.0)


def test_close_leaves_the_device_braked_with_zero_torque(backend, monkeypatch):
    writes = []
    hook = backend._write
    monkeypatch.setattr(backend, "_write",
                        lambda tau, brake: (writes.append((np.array(tau), brake)),
                                            hook(tau, brake)))
    with LockstepDriver(backend) as d:
        d.set_field(GravityCompensation())
        d.step(300)
        assert writes[-1][1] is False  # released and rendering
    tau, brake = writes[-1]
    assert brake is True and not tau.any()  # close() braked with zero torque
