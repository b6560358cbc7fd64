"""The servo tick and the simulated plant reproduce their golden trajectories (issue 15).

Speed work must not change the physics or the control: the 10 s scenario of
`tests/device/golden.py` (fields, the moderate virtual patient, an e-stop and a reset,
cross-fades, stiffness scaling, passivity damping, a watchdog fade and its protective
stop) gives, tick by tick, the joint angles, velocities and torques recorded from the code
before the optimisation, to 1e-9, and the same safety events at the same ticks. Last bits
depend on numpy's build and the CPU (see `golden.platform_fingerprint`): on another
platform the reference is recorded afresh from the recording commit's code, on the spot.
"""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import numpy as np
import pytest

from tests.device import golden

#: absolute tolerance on q [rad], v [rad/s] and τ [N·m]: far below any physical effect
#: (1 nrad, 1 nN·m), far above the floating-point reassociation a rewrite may introduce
#: over 10 000 ticks (~1e-13 relative per tick)
TOL = 1e-9


REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def reference_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The recorded files when this platform is the one they were recorded on; otherwise
    the same scenarios recorded here from the code of `golden.RECORDED_AT` (out of git,
    in a subprocess), so that the comparison is bit for bit on any machine."""
    stored = np.load(golden.path(golden.ROBOTS[0]))
    if str(stored["fingerprint"]) == golden.platform_fingerprint():
        return golden.GOLDEN_DIR
    out = tmp_path_factory.mktemp("golden_ref")
    record_from_commit(golden.RECORDED_AT, out, tmp_path_factory.mktemp("golden_code"))
    return out


def record_from_commit(commit: str, out: Path, tree: Path) -> None:
    """Record this scenario (today's `tests/device/golden.py`) into `out`, run on the
    device and therapy code of `commit` taken out of git into `tree`."""
    try:
        archive = subprocess.run(["git", "-C", str(REPO), "archive", commit, "device",
                                  "therapy", "assets/robots"],
                                 check=True, capture_output=True, timeout=120)
    except (OSError, subprocess.SubprocessError) as e:  # no git, or a shallow clone
        pytest.skip(f"the recording commit {commit[:12]} cannot be taken out of git here "
                    f"({e}); this platform: {golden.platform_fingerprint()}")
    with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
        tar.extractall(tree, filter="data")
    (tree / "tests" / "device").mkdir(parents=True)
    for name in ("tests/__init__.py", "tests/device/__init__.py", "tests/device/golden.py"):
        shutil.copyfile(REPO / name, tree / name)
    subprocess.run([sys.executable, "-m", "tests.device.golden", str(out)], cwd=tree,
                   check=True, timeout=600, capture_output=True,
                   env={**os.environ, "PYTHONPATH": str(tree)})


@pytest.mark.parametrize("robot", golden.ROBOTS)
def test_the_tick_reproduces_its_golden_trajectory(robot: str, reference_dir: Path) -> None:
    ref = np.load(reference_dir / f"{robot}.npz")
    run = golden.run_scenario(robot)
    np.testing.assert_array_equal(run["t"], ref["t"])
    for key in ("q", "v", "tau"):
        gap = np.abs(run[key] - ref[key]).max(axis=1)
        first = int(np.argmax(gap > TOL)) if np.any(gap > TOL) else None
        assert first is None, (
            f"{robot}: {key} leaves the golden trajectory at tick {first} "
            f"(t = {ref['t'][first]:.3f} s) by {gap[first]:.3e}; max gap {gap.max():.3e}")
    np.testing.assert_array_equal(run["events"][:, 1:], ref["events"][:, 1:])
    np.testing.assert_allclose(run["events"][:, 0], ref["events"][:, 0], atol=1e-12)


def test_the_scenario_exercises_what_the_tick_does() -> None:
    """The recorded scenario holds the e-stop, the reset, stiffness scaling, passivity
    damping and the watchdog's stop, and torques well above the tolerance."""
    from device.state import Reason

    ref = np.load(golden.path("rehab3d"))
    reasons = {Reason(int(r)) for r in ref["events"][:, 1]}
    assert {Reason.ESTOP, Reason.RESET, Reason.STIFFNESS_SCALED, Reason.PASSIVITY_DAMPING,
            Reason.GAME_STALLED} <= reasons
    assert np.abs(ref["tau"]).max() > 1.0  # N·m
    braked = np.all(ref["tau"] == 0.0, axis=1)
    assert braked[4100:4900].all() and not braked[6000:8000].any()


def test_the_files_are_the_recording_commits_trajectories(tmp_path: Path) -> None:
    """The stored files hold what the code of `golden.RECORDED_AT` plays (recorded again
    here from git, the way the fixture does on another platform), bit for bit on the
    platform they were recorded on."""
    out = tmp_path / "ref"
    record_from_commit(golden.RECORDED_AT, out, tmp_path / "code")
    for robot in golden.ROBOTS:
        fresh, stored = np.load(out / f"{robot}.npz"), np.load(golden.path(robot))
        if str(stored["fingerprint"]) != golden.platform_fingerprint():
            pytest.skip("another platform: its last bits differ from the stored files'")
        for key in ("t", "q", "v", "tau", "events"):
            np.testing.assert_array_equal(fresh[key], stored[key], err_msg=f"{robot} {key}")
