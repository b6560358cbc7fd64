"""The TOML hardware description: shipped files load, every bad field is named."""

from __future__ import annotations

import copy
import json
import math
import tomllib
from pathlib import Path
from typing import Any

import pytest

from device.can.config import (
    CONFIG_DIR,
    ConfigError,
    HardwareConfig,
    default_config_path,
    load_config,
    parse_config,
)
from device.robots import KNOWN_ROBOTS

SHIPPED = sorted(CONFIG_DIR.glob("*.toml"))


# ------------------------------------------------------------------------- helpers
def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) \
            else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(v)


def to_toml(data: dict[str, Any]) -> str:
    """A small TOML writer for these documents (scalars, lists, tables, arrays of tables)."""
    lines = [f"{k} = {_value(v)}" for k, v in data.items()
             if not isinstance(v, dict) and not (isinstance(v, list) and v
                                                 and isinstance(v[0], dict))]
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            lines += [f"{kk} = {_value(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for table in v:
                lines.append(f"\n[[{k}]]")
                lines += [f"{kk} = {_value(vv)}" for kk, vv in table.items()]
    return "\n".join(lines) + "\n"


def shipped(name: str) -> dict[str, Any]:
    with (CONFIG_DIR / name).open("rb") as f:
        return tomllib.load(f)


def write(tmp_path: Path, data: dict[str, Any], name: str = "hw.toml") -> Path:
    path = tmp_path / name
    path.write_text(to_toml(data))
    return path


def expect_error(tmp_path: Path, data: dict[str, Any], *fragments: str) -> str:
    path = write(tmp_path, data)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: "), msg
    for fragment in fragments:
        assert fragment in msg, f"{fragment!r} not in {msg!r}"
    return msg


# ---------------------------------------------------------------------- good files
@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_files_load(path: Path) -> None:
    config = load_config(path)
    assert isinstance(config, HardwareConfig)
    assert config.source == str(path)
    assert config.servo_rate_hz == 1000
    for bus in config.buses:
        assert 0 < config.bus_load(bus.name) <= 0.8
    assert sum(len(config.joints_on(b.name)) for b in config.buses) == len(config.joints)
    for joint in config.joints:
        assert joint.torque_limit_nm <= joint.max_joint_torque_nm


def test_the_four_shipped_files_exist() -> None:
    assert [p.name for p in SHIPPED] == ["exo5.toml", "rehab3d.toml", "rehab3d_ak.toml",
                                         "wrex5.toml"]


@pytest.mark.parametrize("robot", KNOWN_ROBOTS)
def test_default_config_paths(robot: str) -> None:
    path = default_config_path(robot)
    assert path.is_file()
    assert load_config(path).robot == robot


def test_default_config_path_unknown_robot() -> None:
    with pytest.raises(ConfigError, match="available: rehab3d, exo5, wrex5"):
        default_config_path("nope")


def test_shipped_layouts_and_loads() -> None:
    rehab = load_config(CONFIG_DIR / "rehab3d.toml")
    assert [j.protocol for j in rehab.joints_on("can0")] == ["cia402"] * 3
    assert rehab.bus_load("can0") == pytest.approx(0.78195)
    exo = load_config(CONFIG_DIR / "exo5.toml")
    assert [j.name for j in exo.joints_on("can0")] == ["shoulder1", "shoulder2", "shoulder3"]
    assert [j.name for j in exo.joints_on("can1")] == ["shoulder4", "elbow"]
    assert exo.force_sensor is not None and exo.force_sensor.bus == "can1"
    assert exo.force_sensor.scale_n_per_count == (0.01, 0.01, 0.01)
    assert exo.force_sensor.payload_bytes == 6 and exo.force_sensor.cob_id == 0x18A
    wrex = load_config(CONFIG_DIR / "wrex5.toml")
    assert [j.model for j in wrex.joints] == ["AK80-9"] * 3 + ["AK80-6"] * 2
    assert wrex.bus_load("can0") == pytest.approx(0.75)
    assert wrex.bus_load("can1") == pytest.approx(0.50)
    ak = load_config(CONFIG_DIR / "rehab3d_ak.toml")
    assert {j.model for j in ak.joints} == {"AK80-9"} and ak.bus_load("can0") == 0.75
    assert ak.grip_sensor is not None and ak.grip_sensor.full_scale_n == 200.0


def test_joint_conversions() -> None:
    j = load_config(CONFIG_DIR / "rehab3d.toml").joints[1]
    q = 0.3
    assert j.joint_position_rad(j.motor_position_rad(q)) == pytest.approx(q)
    assert j.joint_torque_nm(j.motor_torque_nm(12.0)) == pytest.approx(12.0)
    assert j.motor_torque_nm(25.0) == pytest.approx(1.0)
    assert j.joint_velocity_rad_s(25.0) == pytest.approx(1.0)
    assert j.limits is None


def test_defaults_and_fd_bus(tmp_path: Path) -> None:
    data = shipped("exo5.toml")
    for key in ("servo_rate_hz", "feedback_timeout_periods"):
        del data[key]
    # all five drives and both sensors on one CAN FD bus, 1 / 5 Mbit/s
    data["bus"] = [{"name": "fd0", "interface": "virtual", "channel": "x",
                    "bitrate": 1_000_000, "fd": True, "data_bitrate": 5_000_000}]
    for table in data["joint"] + [data["force_sensor"], data["grip_sensor"]]:
        table["bus"] = "fd0"
    config = load_config(write(tmp_path, data))
    assert config.servo_rate_hz == 1000 and config.feedback_timeout_periods == 3
    assert config.buses[0].fd and config.buses[0].data_bitrate == 5_000_000
    assert config.bus_load("fd0") == pytest.approx(0.7110, abs=1e-4)  # 5 drives alone: 61.3 %


def test_same_node_id_on_two_buses_is_fine(tmp_path: Path) -> None:
    data = shipped("exo5.toml")
    data["joint"][3]["node_id"] = 1            # shoulder4 on can1, shoulder1 on can0
    assert load_config(write(tmp_path, data)).joints[3].node_id == 1


def test_parse_config_names_its_source() -> None:
    data = shipped("rehab3d.toml")
    data["joint"][2]["gear_ratio"] = -1
    with pytest.raises(ConfigError, match=r"^my-label: joint\[2\]\.gear_ratio: must be a "
                                          r"number > 0, got -1$"):
        parse_config(data, "my-label")
    assert issubclass(ConfigError, ValueError)


# ----------------------------------------------------------------------- bad files
def _set(data: dict[str, Any], path: str, value: Any) -> None:
    """Set (or with value DELETE remove) a key given as 'joint.2.gear_ratio'."""
    *parents, last = path.split(".")
    node: Any = data
    for p in parents:
        node = node[int(p)] if p.isdigit() else node[p]
    if value is DELETE:
        del node[int(last) if last.isdigit() else last]
    elif last.isdigit():
        node[int(last)] = value
    else:
        node[last] = value


DELETE = object()
R = "rehab3d.toml"
A = "rehab3d_ak.toml"
E = "exo5.toml"

BAD: list[tuple[str, str, Any, tuple[str, ...]]] = [
    # top level
    (R, "robot", DELETE, ("robot: missing", "one of 'rehab3d', 'exo5', 'wrex5'")),
    (R, "robot", "rehab4d", ("robot: must be one of 'rehab3d', 'exo5', 'wrex5'",
                             "'rehab4d'")),
    (R, "robot", 3, ("robot: must be one of",)),
    (R, "servo_rate_hz", 0, ("servo_rate_hz: must be a number in [100, 5000], got 0",)),
    (R, "servo_rate_hz", 10_000, ("servo_rate_hz: must be a number in [100, 5000]",)),
    (R, "servo_rate_hz", "fast", ("servo_rate_hz: must be a number in [100, 5000]",)),
    (R, "servo_rate_hz", math.nan, ("servo_rate_hz: must be a number in [100, 5000]",)),
    (R, "feedback_timeout_periods", 0, ("feedback_timeout_periods: must be an integer in "
                                        "1..50, got 0",)),
    (R, "feedback_timeout_periods", 51, ("feedback_timeout_periods", "1..50")),
    (R, "feedback_timeout_periods", 2.5, ("feedback_timeout_periods", "1..50")),
    (R, "servo_hz", 1000, ("servo_hz: unknown key; valid keys: robot, servo_rate_hz",)),
    # buses
    (R, "bus", DELETE, ("bus: missing; expected one or more [[bus]] tables",)),
    (R, "bus", [], ("bus: must be one or more [[bus]] tables",)),
    (R, "bus.0.name", DELETE, ("bus[0].name: missing",)),
    (R, "bus.1.name", "can0", ("bus[1].name: 'can0' is already used",)),
    (R, "bus.0.interface", "socketcann", ("bus[0].interface: must be one of", "'socketcan'",
                                          "'virtual'")),
    (R, "bus.0.channel", DELETE, ("bus[0].channel: missing; expected a string or an integer",)),
    (R, "bus.0.channel", True, ("bus[0].channel: must be a non-empty string or an integer",)),
    (R, "bus.0.channel", "", ("bus[0].channel: must be a non-empty string or an integer",)),
    (R, "bus.0.bitrate", DELETE, ("bus[0].bitrate: missing; expected an integer in "
                                  "10000..1000000",)),
    (R, "bus.0.bitrate", 2_000_000, ("bus[0].bitrate: must be an integer in 10000..1000000, "
                                     "got 2000000",)),
    (R, "bus.0.bitrate", "1M", ("bus[0].bitrate", "10000..1000000")),
    (R, "bus.0.bitrate", 1e6, ("bus[0].bitrate", "an integer")),
    (R, "bus.0.fd", "yes", ("bus[0].fd: must be true or false, got 'yes'",)),
    (R, "bus.0.data_bitrate", 5_000_000, ("bus[0].data_bitrate: only valid with fd = true",)),
    (R, "bus.0.speed", 1, ("bus[0].speed: unknown key; valid keys: name, interface",)),
    # joints: common fields
    (R, "joint", DELETE, ("joint: missing; expected one or more [[joint]] tables",)),
    (R, "joint.2", DELETE, ("joint: robot 'rehab3d' has 3 joints (theta1, theta2, theta3), "
                            "got 2",)),
    (R, "joint.0.name", "theta9", ("joint[0].name: must be 'theta1'", "theta1, theta2, theta3",
                                   "got 'theta9'")),
    (R, "joint.1.name", DELETE, ("joint[1].name: missing",)),
    (R, "joint.0.bus", "can9", ("joint[0].bus: must be one of 'can0', 'can1', got 'can9'",)),
    (R, "joint.0.protocol", "canopen", ("joint[0].protocol: must be one of 'cia402', "
                                        "'ak_mit', got 'canopen'",)),
    (R, "joint.0.protocol", DELETE, ("joint[0].protocol: missing; expected one of",)),
    (R, "joint.0.node_id", 0, ("joint[0].node_id: must be an integer in 1..127, got 0",)),
    (R, "joint.0.node_id", 128, ("joint[0].node_id: must be an integer in 1..127, got 128",)),
    (R, "joint.0.node_id", "1", ("joint[0].node_id", "1..127")),
    (R, "joint.2.node_id", 1, ("joint[2].node_id: 1 is already used by joint[0] on bus "
                               "'can0'", "1..127")),
    (R, "joint.2.gear_ratio", 0, ("joint[2].gear_ratio: must be a number > 0, got 0",)),
    (R, "joint.2.gear_ratio", -25, ("joint[2].gear_ratio: must be a number > 0, got -25",)),
    (R, "joint.2.gear_ratio", "25", ("joint[2].gear_ratio: must be a number > 0",)),
    (R, "joint.2.gear_ratio", math.inf, ("joint[2].gear_ratio: must be a number > 0",)),
    (R, "joint.2.gear_ratio", True, ("joint[2].gear_ratio: must be a number > 0",)),
    (R, "joint.2.gear_ratio", DELETE, ("joint[2].gear_ratio: missing; expected a number > 0",)),
    (R, "joint.1.direction", 0, ("joint[1].direction: must be +1 or -1, got 0",)),
    (R, "joint.1.direction", 2, ("joint[1].direction: must be +1 or -1",)),
    (R, "joint.1.direction", True, ("joint[1].direction: must be +1 or -1",)),
    (R, "joint.1.direction", DELETE, ("joint[1].direction: missing; expected +1 or -1",)),
    (R, "joint.0.zero_offset_rad", math.nan, ("joint[0].zero_offset_rad: must be a finite "
                                              "number",)),
    (R, "joint.0.zero_offset_rad", DELETE, ("joint[0].zero_offset_rad: missing",)),
    (R, "joint.0.torque_limit_nm", 0, ("joint[0].torque_limit_nm: must be a number > 0",)),
    (R, "joint.0.torque_limit_nm", 61.0, ("joint[0].torque_limit_nm: must be ≤ 60 N·m "
                                          "(robot 'rehab3d' model's limit for theta1)",)),
    (R, "joint.0.speed_limit_rad_s", -1, ("joint[0].speed_limit_rad_s: must be a number > 0",)),
    (R, "joint.0.gear", 25, ("joint[0].gear: unknown key; valid keys: name, bus, protocol",)),
    # cia402 specifics
    (R, "joint.0.encoder_counts_per_rev", 0, ("joint[0].encoder_counts_per_rev: must be an "
                                              "integer in 1..2147483647, got 0",)),
    (R, "joint.0.encoder_counts_per_rev", 4096.5, ("joint[0].encoder_counts_per_rev",
                                                   "1..2147483647")),
    (R, "joint.0.encoder_counts_per_rev", DELETE, ("joint[0].encoder_counts_per_rev: missing",)),
    (R, "joint.0.rated_torque_nm", 0, ("joint[0].rated_torque_nm: must be a number > 0",)),
    (R, "joint.0.rated_torque_nm", DELETE, ("joint[0].rated_torque_nm: missing",)),
    (R, "joint.0.max_torque_permille", 0, ("joint[0].max_torque_permille: must be an integer "
                                           "in 1..32767, got 0",)),
    (R, "joint.0.max_torque_permille", 40_000, ("joint[0].max_torque_permille", "1..32767")),
    (R, "joint.0.max_torque_permille", 2000, ("joint[0].torque_limit_nm: must be ≤ 40 N·m "
                                              "(rated 0.8 N·m × 2000‰ × gear 25), got 60",)),
    (R, "joint.0.model", "AK80-9", ("joint[0].model: only valid with protocol 'ak_mit'",
                                    "valid keys for 'cia402'")),
    # ak_mit specifics
    (A, "joint.0.model", "AK10-9", ("joint[0].model: must be one of 'AK80-6', 'AK80-9', "
                                    "got 'AK10-9'",)),
    (A, "joint.0.model", DELETE, ("joint[0].model: missing; expected one of 'AK80-6'",)),
    (A, "joint.0.rated_torque_nm", 1.0, ("joint[0].rated_torque_nm: only valid with protocol "
                                         "'cia402'",)),
    (A, "joint.1.gear_ratio", 5, ("joint[1].torque_limit_nm: must be ≤ 90 N·m (AK80-9 t_max "
                                  "18 N·m × gear 5), got 100",)),
    (A, "joint.0.speed_limit_rad_s", 7.0, ("joint[0].speed_limit_rad_s: must be ≤ 6.41 rad/s "
                                           "(AK80-9 ±25.64 rad/s / gear 4), got 7",)),
    (A, "joint.0.zero_offset_rad", -2.0, ("joint[0].zero_offset_rad: the hard stops",
                                         "outside the AK80-9's ±12.5 rad", "fits), got -2")),
    (A, "joint.2.node_id", 2, ("joint[2].node_id: 2 is already used by joint[1]",)),
    # sensors
    (R, "force_sensor.tpdo", 5, ("force_sensor.tpdo: must be an integer in 1..4, got 5",)),
    (R, "force_sensor.tpdo", 0, ("force_sensor.tpdo: must be an integer in 1..4, got 0",)),
    (R, "force_sensor.node_id", 11, ("grip_sensor.node_id: 11 is already used by force_sensor "
                                     "on bus 'can1'",)),
    (R, "force_sensor.bus", "can7", ("force_sensor.bus: must be one of 'can0', 'can1'",)),
    (R, "force_sensor.scale_n_per_count", 0, ("force_sensor.scale_n_per_count: must be a "
                                              "number > 0 or a list of 3 numbers > 0",)),
    (R, "force_sensor.scale_n_per_count", [0.01, 0.01], ("force_sensor.scale_n_per_count",
                                                         "a list of 3")),
    (R, "force_sensor.scale_n_per_count", DELETE, ("force_sensor.scale_n_per_count: missing",)),
    (R, "force_sensor.full_scale_n", 200.0, ("force_sensor.full_scale_n: unknown key; valid "
                                             "keys: node_id, bus, tpdo, scale_n_per_count",)),
    (R, "grip_sensor.scale_n_per_count", [0.01], ("grip_sensor.scale_n_per_count: must be a "
                                                  "number > 0 [N per count]",)),
    (R, "grip_sensor.full_scale_n", -1.0, ("grip_sensor.full_scale_n: must be a number > 0",)),
    (R, "grip_sensor", 3, ("grip_sensor: must be a table",)),
]


@pytest.mark.parametrize("base, path, value, fragments", BAD,
                         ids=[f"{b.split('.')[0]}:{p}={v if v is not DELETE else 'DELETE'}"
                              for b, p, v, _ in BAD])
def test_bad_field(tmp_path: Path, base: str, path: str, value: Any,
                   fragments: tuple[str, ...]) -> None:
    data = copy.deepcopy(shipped(base))
    _set(data, path, value)
    expect_error(tmp_path, data, *fragments)


def test_extra_joint(tmp_path: Path) -> None:
    data = shipped(R)
    data["joint"].append(dict(data["joint"][2], node_id=4, name="theta4"))
    expect_error(tmp_path, data, "joint: robot 'rehab3d' has 3 joints", "got 4")


def test_fd_data_bitrate_too_low(tmp_path: Path) -> None:
    data = shipped(R)
    data["bus"][0].update(fd=True, data_bitrate=500_000)
    expect_error(tmp_path, data, "bus[0].data_bitrate: must be an integer in "
                                 "1000000..16000000, got 500000")


def test_ak_gear_too_high_for_the_position_range(tmp_path: Path) -> None:
    data = shipped(A)
    data["joint"][1].update(gear_ratio=20, speed_limit_rad_s=1.0)
    expect_error(tmp_path, data, "joint[1].zero_offset_rad: the hard stops",
                 "no zero offset fits; gear_ratio ≤ 13.9")


def test_ak_on_fd_bus_refused(tmp_path: Path) -> None:
    data = shipped(A)
    data["bus"][0].update(fd=True, data_bitrate=5_000_000)
    expect_error(tmp_path, data, "joint[0].bus: bus 'can0' is CAN FD; AK motors are "
                                 "classical CAN only")


def test_ak_and_canopen_never_share_a_bus(tmp_path: Path) -> None:
    data = shipped(A)
    data["force_sensor"]["bus"] = "can0"
    expect_error(tmp_path, data, "bus[0] (can0): ak_mit motors cannot share a bus with "
                                 "CANopen nodes", "0x000")


def test_over_budget_bus(tmp_path: Path) -> None:
    data = shipped(E)
    for joint in data["joint"]:
        joint["bus"] = "can0"
    data["joint"][3]["node_id"] = 4
    msg = expect_error(tmp_path, data, "bus[0] (can0): bus 'can0': bus load 126.2% at 1000 Hz "
                                       "on 1 Mbit/s exceeds the limit 80%",
                       "up to 630 Hz", "3 of 5 drives at 1000 Hz", "on CAN FD")
    assert "second bus for the other 2" in msg


def test_sensors_push_a_bus_over_budget(tmp_path: Path) -> None:
    data = shipped(R)
    data["force_sensor"]["bus"] = "can0"
    expect_error(tmp_path, data, "bus[0] (can0): bus 'can0': bus load 89.8%")


def test_rate_too_high_for_the_bus(tmp_path: Path) -> None:
    data = shipped(A)
    data["servo_rate_hz"] = 2000
    expect_error(tmp_path, data, "bus[0] (can0)", "bus load 150.0% at 2000 Hz",
                 "up to 1060 Hz", "1 of 3 motors")


def test_not_toml(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("robot = \n")
    with pytest.raises(ConfigError, match=rf"^{path}: not valid TOML: .*line 1"):
        load_config(path)


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "absent.toml"
    with pytest.raises(ConfigError, match=rf"^{path}: cannot read"):
        load_config(path)


def test_bus_as_single_table(tmp_path: Path) -> None:
    path = tmp_path / "hw.toml"
    path.write_text('robot = "rehab3d"\n[bus]\nname = "can0"\n')
    with pytest.raises(ConfigError, match=rf"^{path}: bus: must be one or more \[\[bus\]\] "
                                          r"tables, got dict"):
        load_config(path)


def test_unknown_bus_lookup() -> None:
    config = load_config(CONFIG_DIR / "rehab3d.toml")
    with pytest.raises(KeyError, match="buses: can0, can1"):
        config.bus("can5")
    assert config.joints_on("can5") == ()


def test_ak_local_gains_is_a_boolean_for_ak_motors_only(tmp_path: Path) -> None:
    assert load_config(CONFIG_DIR / "wrex5.toml").ak_local_gains is True
    assert load_config(CONFIG_DIR / "rehab3d.toml").ak_local_gains is False  # default
    data = shipped("rehab3d.toml")
    data["ak_local_gains"] = True
    expect_error(tmp_path, data, "ak_local_gains: true needs ak_mit joints")
    data["ak_local_gains"] = 1
    expect_error(tmp_path, data, "ak_local_gains")
