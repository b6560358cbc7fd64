"""CAN bus-load budgets: frame times, the project's cycle shapes, the refusal message."""

from __future__ import annotations

import re

import pytest
from hypothesis import given
from hypothesis import strategies as st

from device.can.budget import (
    FD_PAYLOADS,
    BusBudgetError,
    CycleFrames,
    ak_mit_cycle,
    bus_load,
    check_bus_load,
    cia402_cycle,
    frame_bits,
    sensor_cycle,
)

MBIT = 1_000_000


# ---------------------------------------------------------------------- frame times
def test_classical_standard_frame_times_from_references() -> None:
    """REFERENCES.md: 8n + 47 bits before stuffing, worst case ⌊(34 + 8n − 1)/4⌋ more; an
    8-byte standard frame is 111–135 µs at 1 Mbit/s (7 400–9 000 frames/s)."""
    for n in range(9):
        assert frame_bits(n) == 8 * n + 47 + (34 + 8 * n - 1) // 4
        assert frame_bits(n, worst_case=False) == 8 * n + 47
    assert frame_bits(8, worst_case=False) == 111
    assert frame_bits(8) == 135
    assert 7_400 <= MBIT / frame_bits(8) <= 7_410
    assert 9_000 <= MBIT / frame_bits(8, worst_case=False) <= 9_010
    assert frame_bits(0) == 55            # SYNC
    assert frame_bits(1) == 65            # heartbeat
    assert frame_bits(4) == 95
    assert frame_bits(6) == 115


def test_classical_extended_frame_times() -> None:
    for n in range(9):
        assert frame_bits(n, extended_id=True, worst_case=False) == 8 * n + 67
        assert frame_bits(n, extended_id=True) == 8 * n + 67 + (54 + 8 * n - 1) // 4
    assert frame_bits(8, extended_id=True) == 160


def test_fd_frame_times() -> None:
    # 0 bytes, no BRS: arbitration 17 + 4 stuff, data 5 + 1 stuff, CRC field 27, tail 13.
    assert frame_bits(0, fd=True) == 67
    assert frame_bits(0, fd=True, worst_case=False) == 17 + 5 + 27 + 13
    # 12 bytes at 1/5 Mbit/s: 17 + 4 + 13 nominal; (101 + 25 + 27) / 5 data.
    assert frame_bits(12, fd=True, brs=True, data_bitrate=5 * MBIT) == pytest.approx(
        34 + (101 + 25 + 27) / 5)
    # above 16 bytes the CRC is 21 bits with 7 fixed stuff bits (+5 bits)
    no_stuff = [frame_bits(n, fd=True, worst_case=False) for n in (16, 20)]
    assert no_stuff[1] - no_stuff[0] == 32 + 5
    # with the same bit rate in both phases, FD costs more than classical
    for n in range(9):
        assert frame_bits(n, fd=True) > frame_bits(n)
    # ... but bit-rate switching at 5 Mbit/s wins for 8 bytes
    assert frame_bits(8, fd=True, brs=True, data_bitrate=5 * MBIT) < 0.5 * frame_bits(8)


@pytest.mark.parametrize("kwargs, match", [
    ({"payload_bytes": 9}, r"0\.\.8 bytes, got 9"),
    ({"payload_bytes": -1}, r"0\.\.8 bytes, got -1"),
    ({"payload_bytes": 10, "fd": True}, r"one of 0, 1, .*, 64 bytes, got 10"),
    ({"payload_bytes": 65, "fd": True}, r"got 65"),
    ({"payload_bytes": 8, "brs": True}, r"needs fd=True"),
    ({"payload_bytes": 8, "fd": True, "brs": True}, r"needs a data_bitrate"),
    ({"payload_bytes": 8, "data_bitrate": 2 * MBIT}, r"only valid with fd=True"),
    ({"payload_bytes": 8, "fd": True, "data_bitrate": 500_000}, r"data_bitrate must be in"),
    ({"payload_bytes": 8, "nominal_bitrate": 2 * MBIT}, r"10000\.\.1000000 bit/s"),
    ({"payload_bytes": 2.0}, r"integer"),
])
def test_frame_bits_refuses(kwargs: dict, match: str) -> None:
    n = kwargs.pop("payload_bytes")
    with pytest.raises(BusBudgetError, match=match):
        frame_bits(n, **kwargs)
    assert issubclass(BusBudgetError, ValueError)


@given(n=st.integers(0, 7), ext=st.booleans(), wc=st.booleans())
def test_classical_more_payload_more_bits(n: int, ext: bool, wc: bool) -> None:
    assert frame_bits(n + 1, extended_id=ext, worst_case=wc) > frame_bits(
        n, extended_id=ext, worst_case=wc)
    assert frame_bits(n, extended_id=True, worst_case=wc) > frame_bits(n, worst_case=wc)
    assert frame_bits(n, worst_case=True, extended_id=ext) >= frame_bits(
        n, worst_case=False, extended_id=ext)


@given(i=st.integers(0, len(FD_PAYLOADS) - 2), ext=st.booleans(),
       data=st.sampled_from([None, 2 * MBIT, 5 * MBIT, 8 * MBIT]))
def test_fd_more_payload_more_bits(i: int, ext: bool, data: int | None) -> None:
    kw = {"fd": True, "extended_id": ext, "brs": data is not None, "data_bitrate": data}
    assert frame_bits(FD_PAYLOADS[i + 1], **kw) > frame_bits(FD_PAYLOADS[i], **kw)


@given(n=st.sampled_from(FD_PAYLOADS), lo=st.integers(1, 8), hi=st.integers(1, 8))
def test_fd_faster_data_phase_fewer_bits(n: int, lo: int, hi: int) -> None:
    lo, hi = sorted((lo, hi))
    slow = frame_bits(n, fd=True, brs=True, data_bitrate=lo * MBIT)
    fast = frame_bits(n, fd=True, brs=True, data_bitrate=hi * MBIT)
    assert fast <= slow <= frame_bits(n, fd=True)


# ---------------------------------------------------------------------- cycle shapes
def test_cia402_cycle_shape() -> None:
    c = cia402_cycle(3)
    assert c.frames == ((0, 1.0),) + ((4, 1.0), (8, 1.0), (4, 0.1)) * 3
    assert c.per_second == ((1, 130.0),)     # the master's every 10 ms, 3 drives' every 100 ms
    assert c.nodes == 3 and not c.classical_only
    fd = cia402_cycle(3, fd=True)
    assert fd.frames == ((0, 1.0),) + ((4, 1.0), (12, 1.0)) * 3
    assert cia402_cycle(2, velocity_every=5).frames[3] == (4, 0.2)
    assert cia402_cycle(0).frames == ((0, 1.0),)


def test_ak_cycle_shape() -> None:
    c = ak_mit_cycle(2)
    assert c.frames == ((8, 1.0), (6, 1.0)) * 2
    assert c.per_second == ()
    assert c.classical_only


@pytest.mark.parametrize("bad", [-1, 128, 1.5])
def test_cycle_arguments_checked(bad: object) -> None:
    with pytest.raises(BusBudgetError, match=r"0\.\.127"):
        cia402_cycle(bad)  # type: ignore[arg-type]
    with pytest.raises(BusBudgetError, match=r"0\.\.127"):
        ak_mit_cycle(bad)  # type: ignore[arg-type]
    with pytest.raises(BusBudgetError, match=r"1\.\.240"):
        cia402_cycle(3, velocity_every=0)


def test_cycle_frames_validated() -> None:
    with pytest.raises(BusBudgetError, match=r"frames\[0\] payload .*0\.\.64"):
        CycleFrames([(65, 1.0)])  # type: ignore[list-item]
    with pytest.raises(BusBudgetError, match=r"frames\[1\] amount"):
        CycleFrames([(8, 1.0), (8, -0.1)])  # type: ignore[list-item]
    assert CycleFrames([(8, 1)]).frames == ((8, 1.0),)  # type: ignore[list-item]


# ------------------------------------------------------------------------- bus loads
def test_three_cia402_drives_fit_one_classical_bus() -> None:
    # per cycle: SYNC 55 + 3 × (RPDO 95 + TPDO1 135 + TPDO2 95 / 10) = 773.5 bits
    # per second: heartbeats (65 bits) of the master 100 + 3 drives × 10 = 8450 bits
    load = check_bus_load(cia402_cycle(3), 1000, MBIT)
    assert load == pytest.approx((773.5 * 1000 + 8450) / MBIT)
    assert load == pytest.approx(0.782, abs=0.001)


def test_five_cia402_drives_refused() -> None:
    with pytest.raises(BusBudgetError) as err:
        check_bus_load(cia402_cycle(5), 1000, MBIT, what="can0")
    msg = str(err.value)
    assert msg.startswith("can0: bus load 126.2% at 1000 Hz on 1 Mbit/s")
    assert "limit 80%" in msg
    assert "up to 630 Hz servo rate" in msg
    assert "3 of 5 drives at 1000 Hz (a second bus for the other 2)" in msg
    assert "61.3% on CAN FD (1 Mbit/s nominal, 5 Mbit/s data)" in msg


def test_ak_mit_loads() -> None:
    """REFERENCES.md: 3 AK motors at 1 kHz load a 1 Mbit/s bus 62–75 %, 5 do not fit."""
    assert check_bus_load(ak_mit_cycle(3), 1000, MBIT) == pytest.approx(0.75)
    best = 3 * (frame_bits(8, worst_case=False) + frame_bits(6, worst_case=False)) * 1000
    assert best / MBIT == pytest.approx(0.618)
    assert bus_load(ak_mit_cycle(5), 1000, MBIT) == pytest.approx(1.25)
    with pytest.raises(BusBudgetError) as err:
        check_bus_load(ak_mit_cycle(5), 1000, MBIT, what="can1")
    msg = str(err.value)
    assert "can1: bus load 125.0%" in msg
    assert "up to 640 Hz" in msg
    assert "3 of 5 motors" in msg
    assert "CAN FD would not help (motors are classical CAN only)" in msg


def test_fd_bus_loads() -> None:
    assert bus_load(cia402_cycle(3, fd=True), 1000, MBIT, fd=True,
                    data_bitrate=5 * MBIT) == pytest.approx(0.386, abs=0.001)
    assert check_bus_load(cia402_cycle(5, fd=True), 1000, MBIT, fd=True,
                          data_bitrate=5 * MBIT) == pytest.approx(0.613, abs=0.001)
    # FD without bit-rate switching is worse than classical
    with pytest.raises(BusBudgetError, match=r"95\.9% at 1000 Hz on 1 Mbit/s FD"):
        check_bus_load(cia402_cycle(3, fd=True), 1000, MBIT, fd=True)
    # AK motors stay classical frames on an FD bus
    assert bus_load(ak_mit_cycle(3), 1000, MBIT, fd=True,
                    data_bitrate=5 * MBIT) == pytest.approx(0.75)


def test_rounded_rate_fits_and_next_does_not() -> None:
    frames = cia402_cycle(5)
    msg = ""
    try:
        check_bus_load(frames, 1000, MBIT)
    except BusBudgetError as e:
        msg = str(e)
    rate = int(re.search(r"up to (\d+) Hz", msg).group(1))  # type: ignore[union-attr]
    assert rate % 10 == 0
    assert bus_load(frames, rate, MBIT) <= 0.8 < bus_load(frames, rate + 10, MBIT)
    fit = int(re.search(r"(\d+) of 5 drives", msg).group(1))  # type: ignore[union-attr]
    assert bus_load(cia402_cycle(fit), 1000, MBIT) <= 0.8 < bus_load(
        cia402_cycle(fit + 1), 1000, MBIT)


def test_sums_and_sensors() -> None:
    both = cia402_cycle(2) + sensor_cycle([6, 2])
    assert both.nodes == 2
    expected = (bus_load(cia402_cycle(2), 1000, MBIT)
                + (115 + 75) * 1000 / MBIT + 2 * 10 * 65 / MBIT)
    assert bus_load(both, 1000, MBIT) == pytest.approx(expected)
    assert (both.fd_frames is not None
            and both.fd_frames.frames[-2:] == ((6, 1.0), (2, 1.0)))
    mixed = cia402_cycle(1) + ak_mit_cycle(1)
    assert mixed.nodes == 0 and mixed.classical_only and mixed.fd_frames is None
    assert (ak_mit_cycle(2) + ak_mit_cycle(1)).nodes == 3


def test_limit_and_rate_checked() -> None:
    with pytest.raises(BusBudgetError, match=r"limit must be in \(0, 1\]"):
        check_bus_load(ak_mit_cycle(1), 1000, MBIT, limit=1.5)
    with pytest.raises(BusBudgetError, match="rate_hz must be finite and > 0"):
        bus_load(ak_mit_cycle(1), 0, MBIT)
    # a limit of 100 % accepts 4 motors (100 %), not 5 (125 %)
    assert check_bus_load(ak_mit_cycle(4), 1000, MBIT, limit=1.0) == pytest.approx(1.0)
    with pytest.raises(BusBudgetError, match="limit 100%"):
        check_bus_load(ak_mit_cycle(5), 1000, MBIT, limit=1.0)


@given(n=st.integers(0, 20), r1=st.floats(1, 5000), r2=st.floats(1, 5000),
       fd=st.booleans())
def test_higher_rate_more_load(n: int, r1: float, r2: float, fd: bool) -> None:
    lo, hi = sorted((r1, r2))
    data = 5 * MBIT if fd else None
    for frames in (cia402_cycle(n, fd=fd), ak_mit_cycle(n)):
        assert bus_load(frames, lo, MBIT, fd=fd, data_bitrate=data) <= bus_load(
            frames, hi, MBIT, fd=fd, data_bitrate=data)


@given(n=st.integers(0, 30), rate=st.floats(10, 5000))
def test_more_nodes_more_load(n: int, rate: float) -> None:
    assert bus_load(cia402_cycle(n), rate, MBIT) < bus_load(cia402_cycle(n + 1), rate, MBIT)
    assert bus_load(ak_mit_cycle(n), rate, MBIT) < bus_load(ak_mit_cycle(n + 1), rate, MBIT)


@given(bitrate=st.sampled_from([125_000, 250_000, 500_000, 1_000_000]),
       rate=st.floats(10, 2000))
def test_slower_bus_more_load(bitrate: int, rate: float) -> None:
    assert bus_load(ak_mit_cycle(2), rate, bitrate) >= bus_load(ak_mit_cycle(2), rate, MBIT)
