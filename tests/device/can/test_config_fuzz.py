"""Property tests of the hardware TOML reader (issue 13, sections 1 and 4): from the
shipped descriptions, mutated keys, values and types (TOML text) and mutated bytes
(truncated, spliced, invalid UTF-8, NUL bytes), `load_config` either returns a
`HardwareConfig` or raises `ConfigError` naming the file — no other exception — and
`check_config` agrees with it (OK exactly when `load_config` accepts) without raising.
About 300 examples in all."""

from __future__ import annotations

import datetime as dt
import json
import math
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from device.can.check import check_config
from device.can.config import CONFIG_DIR, ConfigError, HardwareConfig, load_config

from .test_config import SHIPPED, shipped

NAMES = [p.name for p in SHIPPED]
FUZZ = settings(max_examples=150, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# ------------------------------------------------------------ TOML values and text
SCALARS = st.one_of(
    st.integers(-(2**70), 2**70), st.sampled_from([0, 1, -1, 2, 127, 128, 10**400]),
    st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
    st.text(max_size=12), st.sampled_from(["can0", "cia402", "ak_mit", "AK80-9", "rehab3d",
                                           "socketcan", "virtual", ""]),
    st.datetimes(min_value=dt.datetime(1, 1, 1), max_value=dt.datetime(9999, 1, 1)),
    st.dates(),
)
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(min_size=1, max_size=6), inner,
                                                 max_size=3)), max_leaves=6)


def _key(k: str) -> str:
    return json.dumps(k)  # a quoted key is always valid TOML


def _lit(v: Any) -> str:
    """A TOML literal of `v` (inline tables for dicts)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) \
            else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dt.datetime | dt.date):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(_lit(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_lit(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def dumps(data: dict[str, Any]) -> str:
    """TOML text of a document: scalars first, then tables and arrays of tables (whose
    values are written as literals, nested tables inline)."""
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    arrays = {k: v for k, v in data.items()
              if isinstance(v, list) and v and all(isinstance(x, dict) for x in v)}
    lines = [f"{_key(k)} = {_lit(v)}" for k, v in data.items()
             if k not in tables and k not in arrays]
    for k, v in tables.items():
        lines += [f"\n[{_key(k)}]"] + [f"{_key(kk)} = {_lit(vv)}" for kk, vv in v.items()]
    for k, v in arrays.items():
        for table in v:
            lines += [f"\n[[{_key(k)}]]"] + [f"{_key(kk)} = {_lit(vv)}"
                                               for kk, vv in table.items()]
    return "\n".join(lines) + "\n"


def paths(data: Any, prefix: tuple = ()) -> Iterator[tuple]:
    """Every key path in a document (dict keys and list indices)."""
    items = data.items() if isinstance(data, dict) else enumerate(data) \
        if isinstance(data, list) else ()
    for k, v in items:
        yield prefix + (k,)
        yield from paths(v, prefix + (k,))


@st.composite
def mutated_documents(draw: st.DrawFn) -> dict[str, Any]:
    data = shipped(draw(st.sampled_from(NAMES)))
    for _ in range(draw(st.integers(1, 4))):
        if not data:
            break
        where = draw(st.sampled_from(list(paths(data))))
        *parent_path, last = where
        parent: Any = data
        for k in parent_path:
            parent = parent[k]
        action = draw(st.sampled_from(["set", "set", "delete", "add", "copy"]))
        if action == "set":
            parent[last] = draw(VALUES)
        elif action == "delete":
            del parent[last]
        elif action == "add" and isinstance(parent, dict):
            parent[draw(st.text(min_size=1, max_size=8))] = draw(VALUES)
        elif action == "copy" and isinstance(parent, list):
            parent.append(parent[last])
    return data


INVALID_UTF8 = [b"\xff", b"\xfe\xff", b"\xc3(", b"\xa0\xa1", b"\xe2\x28\xa1", b"\xed\xa0\x80",
                b"\xf0\x28\x8c\x28", b"\xc0\xaf", b"\x00", b"\x80"]


@st.composite
def mutated_bytes(draw: st.DrawFn) -> bytes:
    raw = bytearray((CONFIG_DIR / draw(st.sampled_from(NAMES))).read_bytes())
    for _ in range(draw(st.integers(1, 3))):
        at = draw(st.integers(0, len(raw)))
        kind = draw(st.sampled_from(["truncate", "cut", "insert", "utf8", "line"]))
        if kind == "truncate":
            del raw[at:]
        elif kind == "cut":
            del raw[at:at + draw(st.integers(1, 200))]
        elif kind == "insert":
            raw[at:at] = draw(st.binary(min_size=1, max_size=16))
        elif kind == "utf8":
            raw[at:at] = draw(st.sampled_from(INVALID_UTF8))
        else:  # a line of random text, or a repeated one (a duplicate key)
            lines = bytes(raw).split(b"\n")
            i = draw(st.integers(0, len(lines) - 1))
            text = draw(st.text(st.characters(blacklist_categories=("Cs",)), max_size=30))
            lines.insert(i, draw(st.sampled_from([lines[i], text.encode("utf-8")])))
            raw = bytearray(b"\n".join(lines))
    return bytes(raw)


@pytest.fixture(scope="module")
def hw_path() -> Iterator[Path]:
    with tempfile.TemporaryDirectory() as d:
        yield Path(d) / "hw.toml"


def accepts_or_refuses(path: Path) -> None:
    """The property: a config or a ConfigError naming the file; check-config agrees."""
    try:
        config = load_config(path)
    except ConfigError as e:
        assert str(e).startswith(f"{path}: "), str(e)
        accepted = False
    else:
        assert isinstance(config, HardwareConfig)
        accepted = True
    report = check_config(path)
    assert report.ok == accepted, report.problems
    assert all(p.startswith(f"{path}: ") for p in report.problems)
    report.lines()  # the summary of whatever was read never fails either


@FUZZ
@given(data=mutated_documents())
def test_mutated_documents_are_accepted_or_refused(hw_path: Path, data: dict) -> None:
    hw_path.write_text(dumps(data), encoding="utf-8")
    accepts_or_refuses(hw_path)


@FUZZ
@given(raw=mutated_bytes())
def test_mutated_bytes_are_accepted_or_refused(hw_path: Path, raw: bytes) -> None:
    hw_path.write_bytes(raw)
    accepts_or_refuses(hw_path)


def test_the_writer_round_trips_the_shipped_files(hw_path: Path) -> None:
    """`dumps` writes each shipped document as it is (so a mutation is all that differs)."""
    import tomllib

    for name in NAMES:
        assert tomllib.loads(dumps(shipped(name))) == shipped(name)
