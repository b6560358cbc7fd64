"""Shared fixtures: headless SDL for every pygame test, and the parallel run's one rule.

`make test` runs the suite on every core (pytest-xdist, `--dist loadgroup`). The tests
whose pass depends on wall-clock time — the real-time servo process and its benchmarks,
the soak, the CAN master's bounded waits against the emulator thread (the emulated-bus
sessions and the backend contract's can-emu cases), the therapy day's window sessions —
share one group (`WALL_CLOCK`), so xdist runs them one after the other on one worker:
never two of them competing for the same two cores, as a serial run never does either.
The other tests run beside them. (The study tests run their studies' process pools and
Ray at `nice 19`, so that those processes take only idle CPU.)"""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

#: test files (relative to the repository) run in one xdist group, one at a time
WALL_CLOCK = (
    "tests/benchmarks/test_can_loop.py",
    "tests/benchmarks/test_servo_loop.py",
    "tests/benchmarks/test_soak.py",
    "tests/device/can/test_emulated.py",
    "tests/device/test_backend_contract.py",
    "tests/device/test_realtime.py",
    "tests/game/test_passive_scene.py",
    "tests/game/test_therapy_day.py",
    "tests/therapy/test_passive_drivers.py",
)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.nodeid.split("::", 1)[0] in WALL_CLOCK:
            item.add_marker(pytest.mark.xdist_group("wall-clock"))
