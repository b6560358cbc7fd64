"""The soak's short run (`benchmarks/soak.py --minutes 2`): the window's device path — a
servo process per task, the virtual patient playing the tasks in turn, the records on —
for two minutes of wall time, failing on a device stop the machine's load does not
explain, a servo process that died, a trial the records do not hold, or growth of memory,
descriptors or the records file beyond the bounds the soak's docstring states. The soak
runs as a subprocess in its own process group, which the fixture ends (and checks empty)
however the test ends; the fitting helpers are checked on their own, quickly."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.benchmarks.loader import load

ROOT = Path(__file__).resolve().parents[2]
SOAK_PY = ROOT / "benchmarks" / "soak.py"


soak = load("soak")


def group_members(pgid: int) -> list[int]:
    """The live (not zombie) processes of process group `pgid`."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        f = stat[stat.rfind(")") + 2:].split()  # state, ppid, pgrp, ...
        if int(f[2]) == pgid and f[0] != "Z":
            out.append(int(entry))
    return out


@pytest.fixture
def soak_process(tmp_path):
    """The 2-minute soak in a process group of its own; afterwards the whole group (the
    soak, its servo processes, multiprocessing's resource tracker) is ended — SIGTERM
    first, which the soak unwinds through the window's close — and must be gone."""
    out = tmp_path / "soak.json"
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"}
    proc = subprocess.Popen([sys.executable, str(SOAK_PY), "--minutes", "2", "--json",
                             str(out)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        yield proc, out
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)
        deadline = time.monotonic() + 10.0  # a servo exits ≤ peer_grace_s after its game
        while group_members(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.2)
        left = group_members(proc.pid)
        for pid in left:
            os.kill(pid, signal.SIGKILL)
        assert not left, f"processes of the soak's group left running: {left}"


@pytest.mark.timeout(300)
def test_two_minute_soak_holds_its_bounds(soak_process):
    proc, out = soak_process
    log, _ = proc.communicate(timeout=270)
    assert out.exists(), f"the soak wrote no report (exit code {proc.returncode}):\n{log}"
    r = json.loads(out.read_text())
    assert proc.returncode == 0, "\n".join(r["failures"]) + "\n" + log
    assert r["ok"] and not r["failures"]

    # what happened, not what was asked: two minutes of wall time (and at most one
    # servo's start past them: `RealtimeDriver`'s 20 s start timeout), its real ticks
    assert 2.0 <= r["minutes_run"] <= 2.0 + 25.0 / 60.0
    lives = r["servo_lives"]
    assert len(lives) == r["servo"]["processes"] == r["sessions_played"] >= 3
    for life in lives:
        assert life["alive_at_close"] and life["exitcode"] == 0 and not life["shm_left"]
        # the servo's count is its 1 kHz deadline grid's index: the periods of its life
        assert life["loop"]["ticks"] <= 1000.0 * life["life_s"] + 50
        assert life["loop"]["ticks"] >= 0.9 * 1000.0 * (life["life_s"] - life["open_s"])
    assert r["servo"]["ticks"] == sum(int(lf["loop"]["ticks"]) for lf in lives)

    # the tasks in turn, each recorded exactly as the game ended it
    names = ["shelves", "stove", "eating", "armwash", "eggs"]
    assert [s["game"] for s in r["sessions"]] == [names[i % 5] for i in range(len(lives))]
    assert r["sessions_completed"] >= len(r["sessions"]) - 1
    rec = r["records"]
    assert rec["trials"] == r["trials"] == sum(s["trials"] for s in r["sessions"]) > 0
    assert rec["samples"] == r["hand_samples"] > 0
    assert rec["sessions"] == rec["sessions_ended"] == r["sessions_played"]
    assert rec["integrity"] == "ok" and rec["files"]["end"]["wal_b"] == 0

    # every stop explained by a stall of the machine (events that kept it running: notices)
    assert all(s["explained_by"] for s in r["stops"]), r["stops"]

    # growth, recomputed here from the samples with numpy's own fit
    g = [(s["t_s"], s["game_rss_b"]) for s in r["samples"] if s["t_s"] >= soak.WARMUP_S]
    t, y = np.array(g, dtype=float).T
    growth = np.polyfit(t, y, 1)[0] * np.ptp(t)
    assert growth <= soak.GAME_RSS_RATE_B_S * np.ptp(t) + soak.RSS_JITTER_B
    idle = r["idle_points"]
    assert len(idle) >= 2, "fewer than two tasks ended: nothing to compare"
    for key in ("fds", "threads", "children"):
        assert max(p[key] for p in idle) == idle[0][key], (key, idle)
    for life in lives:
        assert life["samples"][-1][2] <= life["samples"][0][2]  # descriptors
        assert life["samples"][-1][1] - life["samples"][0][1] <= soak.growth_bound(
            soak.SERVO_RSS_RATE_B_S, life["life_s"])
    per_sample = rec["growth_b"] / rec["samples"]
    assert soak.SAMPLE_RAW_B <= per_sample <= 2 * soak.SAMPLE_ROW_B
    assert rec["wal_max_b"] <= rec["wal_bound_b"]


def test_pooled_slope_fits_within_each_process():
    # three processes, each starting at its own level and growing 2 kB/s: pooling the
    # series (one intercept each) recovers the growth; one fit across them would not
    rng = np.random.default_rng(3)
    groups = []
    for level in (90e6, 80e6, 95e6):
        t = np.arange(15.0, 60.0, 5.0)
        groups.append((t, level + 2e3 * t + rng.normal(0.0, 1e3, t.size)))
    assert soak.pooled_slope(groups) == pytest.approx(2e3, rel=0.05)
    t_all = np.concatenate([g[0] + 60.0 * i for i, g in enumerate(groups)])
    y_all = np.concatenate([g[1] for g in groups])
    assert abs(soak.slope(t_all, y_all) - 2e3) > 1e4  # the levels swamp the naive fit
    assert np.isnan(soak.pooled_slope([(np.array([1.0]), np.array([5.0]))]))


def test_frame_gaps_tell_the_machine_from_the_game():
    gaps = soak.FrameGaps()
    for i in range(1000):
        gaps.add(i / 60, 1 / 60, 0.002, 0.003, 0)
    gaps.add(20.0, 0.300, 0.004, 0.010, 1)  # off the CPU: the machine kept it waiting
    gaps.add(21.0, 0.250, 0.240, 0.245, 1)  # working all along: the game's own stall
    # a gap the clock reads put under the stall limit, though the writes were further apart
    gaps.add(22.0, 0.140, 0.002, 0.003, 1, gap_max_s=0.160)
    assert [s["cause"] for s in gaps.stalls] == ["machine", "game", "machine"]
    assert gaps.stalls[2]["gap_max_ms"] == 160.0
    assert gaps.over(0.200) == 2
    assert gaps.percentile_ms(50) == 17.0  # the 16.7 ms frame's 1 ms bin
    assert gaps.max_s == pytest.approx(0.300)


def test_wal_bound_is_the_auto_checkpoint_plus_one_transaction():
    # SQLite's WAL: a 32 B header, then frames of a 24 B header and one page
    assert soak.wal_bound_b(1000, 4096) == 32 + 1100 * 4120
