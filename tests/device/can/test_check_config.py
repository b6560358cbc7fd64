"""`python main.py check-config FILE.toml` (issue 13, section 1): the shipped hardware
descriptions pass with their bus figures; a bad one gets every reason at once (exit 2);
a file that is empty, binary, not UTF-8 or truncated is refused with its name, never a
Python exception."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest

import main
from device.can import budget
from device.can.check import check_config
from device.can.config import (
    BUS_LOAD_LIMIT,
    CONFIG_DIR,
    ConfigError,
    load_config,
    parse_config,
    parse_config_all,
)
from device.robots import load_robot

from .test_config import BAD, DELETE, SHIPPED, _set, shipped, to_toml, write


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_every_shipped_file_passes_with_its_figures(path: Path, capsys) -> None:
    report = check_config(path)
    assert report.ok and report.problems == ()
    config = load_config(path)
    robot = load_robot(config.robot)
    assert [j.name for j in report.joints] == list(robot.joint_names)
    for j in report.joints:
        assert j.torque_limit_nm <= min(j.model_torque_nm, j.drive_torque_nm)
        assert j.model_torque_nm == float(robot.tau_max[j.index])
        assert max(map(abs, j.position_range)) <= j.position_max
    assert [b.name for b in report.buses] == [b.name for b in config.buses]
    for b in report.buses:
        assert b.fits and b.load == pytest.approx(config.bus_load(b.name), rel=1e-12)
        # the highest rate that fits is the budget's own bound, to its 10 Hz step
        bus = config.bus(b.name)
        frames = config.bus_frames(b.name)

        def load(rate: float, bus=bus, frames=frames) -> float:
            return budget.bus_load(frames, rate, bus.bitrate, fd=bus.fd,
                                   data_bitrate=bus.data_bitrate)
        assert load(b.max_rate_hz) <= BUS_LOAD_LIMIT
        assert b.max_rate_hz == 5000 or load(b.max_rate_hz + 10) > BUS_LOAD_LIMIT
        assert b.nodes_fit >= b.nodes
    assert main.main(["check-config", str(path)]) == 0
    out = capsys.readouterr()
    assert out.err == "" and out.out.splitlines()[-1].endswith("OK, the robot can run on "
                                                               "this description")
    assert "load 78.2% at 1000 Hz" in out.out or path.name != "rehab3d.toml"


def test_the_figures_agree_with_the_budgets_own_advice(tmp_path: Path) -> None:
    """exo5 with all five drives on can0: the budget's refusal says "up to 630 Hz" and
    "3 of 5 drives" (tests/device/can/test_config.py); the report works the same two
    figures out on its own."""
    data = shipped("exo5.toml")
    for joint in data["joint"]:
        joint["bus"] = "can0"
    data["joint"][3]["node_id"] = 4
    report = check_config(write(tmp_path, data))
    (can0,) = [b for b in report.buses if b.name == "can0"]
    assert not can0.fits and can0.load == pytest.approx(1.262, abs=5e-4)
    assert (can0.max_rate_hz, can0.nodes, can0.nodes_fit) == (630, 5, 3)
    assert any("up to 630 Hz" in p and "3 of 5 drives" in p for p in report.problems)


def test_every_reason_at_once(tmp_path: Path, capsys) -> None:
    data = shipped("rehab3d.toml")
    data["servo_rate_hz"] = 1500  # can0 over budget
    data["joint"][0]["torque_limit_nm"] = 160.0  # over the model and the drive
    data["joint"][1]["direction"] = 2
    data["joint"][2]["node_id"] = 1  # joint[0]'s
    data["bus"][1]["bitrate"] = "1M"
    data["grip_sensor"]["colour"] = "red"
    path = write(tmp_path, data)
    report = check_config(path)
    assert not report.ok
    expected = ["joint[0].torque_limit_nm: must be ≤ 60 N·m (robot 'rehab3d' model's",
                "joint[0].torque_limit_nm: must be ≤ 60 N·m (rated 0.8 N·m",
                "joint[1].direction: must be +1 or -1, got 2",
                "joint[2].node_id: 1 is already used by joint[0] on bus 'can0'",
                "bus[1].bitrate: must be an integer in 10000..1000000, got '1M'",
                "grip_sensor.colour: unknown key"]
    for fragment in expected:
        assert sum(fragment in p for p in report.problems) == 1, (fragment, report.problems)
    assert all(p.startswith(f"{path}: ") for p in report.problems)
    assert main.main(["check-config", str(path)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[:-1] == [f"error: {p}" for p in report.problems]
    assert err[-1] == f"{path}: cannot run: {len(report.problems)} problems"


@pytest.mark.parametrize("base, path, value, fragments", BAD,
                         ids=[f"{b.split('.')[0]}:{p}={v if v is not DELETE else 'DELETE'}"
                              for b, p, v, _ in BAD])
def test_the_first_of_all_problems_is_the_one_load_config_raises(base, path, value,
                                                                 fragments) -> None:
    data = copy.deepcopy(shipped(base))
    _set(data, path, value)
    with pytest.raises(ConfigError) as err:
        parse_config(data, "hw.toml")
    config, problems = parse_config_all(data, "hw.toml")
    assert problems and problems[0] == str(err.value)


@pytest.mark.parametrize("content, problem", [
    (b"", "the file is empty"),
    (b"  \n\t\n", "the file is empty"),
    (b"# only a comment\n\n", "holds no settings"),
    (b"robot = \"rehab3d\"\x00\x01\x02", "not a text file (a NUL byte at offset 17)"),
    ("robot = \"rehab3d\" # caf\u00e9\n".encode("latin-1"), "not UTF-8 text (byte 0xe9 at "
                                                            "offset 23)"),
    (b"\xff\xfe" + "robot = 1".encode("utf-16-le"), "not a text file"),
    (b"a = " + b"[" * 3000 + b"]" * 3000, "nested too deeply"),
])
def test_an_unreadable_file_is_refused_with_its_name(tmp_path: Path, content: bytes,
                                                     problem: str, capsys) -> None:
    path = tmp_path / "hw.toml"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=rf"^{path}: "):
        load_config(path)
    report = check_config(path)
    assert len(report.problems) == 1 and problem in report.problems[0], report.problems
    assert main.main(["check-config", str(path)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == [f"error: {report.problems[0]}", f"{path}: cannot run: 1 problem"]


@pytest.mark.parametrize("name", [p.name for p in SHIPPED])
def test_a_truncated_file_is_refused_with_its_name(tmp_path: Path, name: str) -> None:
    text = (CONFIG_DIR / name).read_text(encoding="utf-8")
    for cut in (len(text) // 3, len(text) // 2, len(text) - 40):
        path = tmp_path / f"cut{cut}.toml"
        path.write_text(text[:cut], encoding="utf-8")
        report = check_config(path)
        assert not report.ok and report.problems, cut
        assert all(p.startswith(f"{path}: ") for p in report.problems)


def test_a_huge_integer_is_a_config_error(tmp_path: Path) -> None:
    """TOML integers are unbounded for tomllib; before, math.isfinite raised
    OverflowError on one."""
    data = shipped("rehab3d.toml")
    data["joint"][0]["gear_ratio"] = 10**400
    data["force_sensor"]["scale_n_per_count"] = 10**400
    path = write(tmp_path, data)
    with pytest.raises(ConfigError, match="joint\\[0\\].gear_ratio: must be a number > 0"):
        load_config(path)
    problems = check_config(path).problems
    assert any("force_sensor.scale_n_per_count" in p for p in problems), problems


def test_a_position_beyond_the_drives_integer32_counts_is_refused(tmp_path: Path) -> None:
    """0x6064 is INTEGER32: rehab3d theta1's hard stops lie up to 0.82 rad from its
    zero; behind the 1:25 gear, with 2^30 counts per motor turn, that is 3.5e9 counts."""
    data = shipped("rehab3d.toml")
    data["joint"][0]["encoder_counts_per_rev"] = 2**30
    lo, hi = load_robot("rehab3d").hard_lower[0], load_robot("rehab3d").hard_upper[0]
    zero = data["joint"][0]["zero_offset_rad"]
    counts = 25 * max(abs(lo - zero), abs(hi - zero)) / (2 * math.pi) * 2**30
    assert counts > 2**31 - 1  # the premise
    msg = str(pytest.raises(ConfigError, load_config, write(tmp_path, data)).value)
    assert "joint[0].encoder_counts_per_rev: the hard stops" in msg and "INTEGER32" in msg
    data["joint"][0]["encoder_counts_per_rev"] = 2**28  # 8.8e8 counts: fits
    assert load_config(write(tmp_path, data, "ok.toml")).joints[0].encoder_counts_per_rev \
        == 2**28


def test_no_file_and_a_directory_are_refused_with_their_name(tmp_path: Path) -> None:
    for path in (tmp_path / "absent.toml", tmp_path):
        (problem,) = check_config(path).problems
        assert problem.startswith(f"{path}: cannot read"), problem


def test_to_toml_round_trips_the_shipped_files() -> None:
    """The helper the tests write files with writes what it was given."""
    import tomllib

    for path in SHIPPED:
        data = shipped(path.name)
        assert tomllib.loads(to_toml(data)) == data
