"""T-Motor AK MIT-mode coding: round trips, saturation, exact bit layout, special frames."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from device.can import mit
from device.can.mit import (
    AK_MODELS,
    ENTER_MOTOR_MODE,
    EXIT_MOTOR_MODE,
    SET_ZERO,
    AKLimits,
    FrameError,
    MITCommand,
    MITReply,
    float_to_uint,
    pack_command,
    pack_reply,
    quantum,
    special_frame,
    uint_to_float,
    unpack_command,
    unpack_reply,
)

MODELS = sorted(AK_MODELS)
AK80_9 = AK_MODELS["AK80-9"]
AK80_6 = AK_MODELS["AK80-6"]


def in_range(limits: AKLimits, field: mit.Field) -> st.SearchStrategy[float]:
    lo, hi, _ = mit.field_range(limits, field)
    return st.floats(lo, hi, allow_nan=False)


@st.composite
def commands(draw: st.DrawFn) -> tuple[AKLimits, MITCommand]:
    limits = AK_MODELS[draw(st.sampled_from(MODELS))]
    values = [draw(in_range(limits, f)) for f in mit.FIELDS]
    return limits, MITCommand(*values)


@st.composite
def replies(draw: st.DrawFn) -> tuple[AKLimits, MITReply]:
    limits = AK_MODELS[draw(st.sampled_from(MODELS))]
    return limits, MITReply(draw(st.integers(0, 255)), draw(in_range(limits, "p_rad")),
                            draw(in_range(limits, "v_rad_s")), draw(in_range(limits, "t_nm")))


def test_models_as_published() -> None:
    assert AK80_6 == AKLimits(12.5, 22.5, 12.0, 500.0, 5.0)
    assert AK80_9 == AKLimits(12.5, 25.64, 18.0, 500.0, 5.0)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_limits_validated(bad: float) -> None:
    with pytest.raises(ValueError, match="t_max_nm"):
        AKLimits(12.5, 25.0, bad)


# ------------------------------------------------------------------- scalar coding
@given(x=st.floats(-100, 100, allow_nan=False), bits=st.sampled_from([12, 16]))
def test_scalar_round_trip_within_one_quantum(x: float, bits: int) -> None:
    lo, hi = -12.5, 12.5
    u = float_to_uint(x, lo, hi, bits)
    assert 0 <= u <= (1 << bits) - 1
    back = uint_to_float(u, lo, hi, bits)
    clamped = min(max(x, lo), hi)
    q = (hi - lo) / ((1 << bits) - 1)
    assert back <= clamped + 1e-12          # truncation: never above
    assert clamped - back <= q * (1 + 1e-9)


def test_scalar_matches_firmware_formula() -> None:
    for x in (-12.5, -3.3, 0.0, 0.1, 7.77, 12.49):
        assert float_to_uint(x, -12.5, 12.5, 16) == int((x + 12.5) * 65535 / 25.0)


@pytest.mark.parametrize("x, code", [(-13.0, 0), (-math.inf, 0), (12.5, 65535),
                                     (99.0, 65535), (math.inf, 65535)])
def test_scalar_saturates(x: float, code: int) -> None:
    assert float_to_uint(x, -12.5, 12.5, 16) == code


def test_scalar_refuses_nan_and_bad_codes() -> None:
    with pytest.raises(ValueError, match=r"NaN.*\[-12.5, 12.5\]"):
        float_to_uint(math.nan, -12.5, 12.5, 16)
    with pytest.raises(ValueError, match=r"0\.\.4095.*4096"):
        uint_to_float(4096, -1.0, 1.0, 12)
    with pytest.raises(ValueError, match="lo < hi"):
        float_to_uint(0.0, 1.0, 1.0, 12)
    with pytest.raises(ValueError, match="bits"):
        float_to_uint(0.0, -1.0, 1.0, 0)


# ------------------------------------------------------------------------ commands
@given(commands())
def test_command_round_trip(case: tuple[AKLimits, MITCommand]) -> None:
    limits, cmd = case
    data = pack_command(*cmd, limits)
    assert len(data) == 8
    back = unpack_command(data, limits)
    for f, want, got in zip(mit.FIELDS, cmd, back, strict=True):
        assert abs(want - got) <= quantum(limits, f) * (1 + 1e-9), f


@given(replies())
def test_reply_round_trip(case: tuple[AKLimits, MITReply]) -> None:
    limits, rep = case
    data = pack_reply(*rep, limits)
    assert len(data) == 6
    back = unpack_reply(data, limits)
    assert back.motor_id == rep.motor_id
    for f, want, got in zip(("p_rad", "v_rad_s", "t_nm"), rep[1:], back[1:], strict=True):
        assert abs(want - got) <= quantum(limits, f) * (1 + 1e-9), f


@given(code=st.integers(0, (1 << 64) - 1))
def test_every_command_word_decodes_and_repacks(code: int) -> None:
    """Decoding any 8 bytes and packing the result gives each field's code back or one
    lower: the firmware's truncating formula is not a fixed point of decode → encode
    (code 1 decodes to lo + q, which float rounding can put just below the boundary)."""
    data = code.to_bytes(8, "big")
    cmd = unpack_command(data, AK80_9)
    again = int.from_bytes(pack_command(*cmd, AK80_9), "big")
    for shift, mask in ((48, 0xFFFF), (36, 0xFFF), (24, 0xFFF), (12, 0xFFF), (0, 0xFFF)):
        want = (code >> shift) & mask
        got = (again >> shift) & mask
        # kd may also drop one code when the result would be a special frame
        assert want - got in (0, 1) or (shift == 12 and want - got == 2), (shift, want, got)


@pytest.mark.parametrize("model", MODELS)
def test_command_saturates(model: str) -> None:
    limits = AK_MODELS[model]
    high = pack_command(1e3, 1e3, 1e4, 1e2, 1e3, limits)
    low = pack_command(-1e3, -1e3, -1.0, -1.0, -1e3, limits)
    assert low == bytes(8)
    # all fields at full scale, but kd one code lower: never the "set zero"-like prefix.
    assert high == bytes.fromhex("ffffffffffffefff")
    assert special_frame(high) is None


def test_zero_command_packs_to_mid_codes() -> None:
    # p: int(12.5 * 65535 / 25) = 32767 = 0x7FFF; v, t: int(2047.5) = 0x7FF; kp = kd = 0.
    assert pack_command(0.0, 0.0, 0.0, 0.0, 0.0, AK80_9) == bytes.fromhex("7fff7ff0000007ff")
    assert pack_command(0.0, 0.0, 0.0, 0.0, 0.0, AK80_6) == bytes.fromhex("7fff7ff0000007ff")


def test_hand_computed_bit_layout() -> None:
    # AK80-9: p = 6.25 rad -> int(18.75 * 65535 / 25) = 49151 = 0xBFFF
    # v = -25.64 -> 0x000; kp = 500 -> 0xFFF; kd = 2.5 -> int(2047.5) = 0x7FF
    # t = 9 N·m -> int(27 * 4095 / 36) = 3071 = 0xBFF
    data = pack_command(6.25, -25.64, 500.0, 2.5, 9.0, AK80_9)
    assert data == bytes([0xBF, 0xFF, 0x00, 0x0F, 0xFF, 0x7F, 0xFB, 0xFF])
    # reply id 7, p = -12.5 -> 0x0000, v = 25.64 -> 0xFFF, t = -9 -> int(9 * 4095/36) = 1023
    assert pack_reply(7, -12.5, 25.64, -9.0, AK80_9) == bytes([7, 0, 0, 0xFF, 0xF3, 0xFF])


def test_command_field_boundaries_are_independent() -> None:
    """Each 12-bit field straddles a byte; setting one field to full scale touches only its
    own bits."""
    zero = int.from_bytes(pack_command(-12.5, -22.5, 0, 0, -12.0, AK80_6), "big")
    assert zero == 0
    shifts = {"p_rad": (48, 0xFFFF), "v_rad_s": (36, 0xFFF), "kp": (24, 0xFFF),
              "kd": (12, 0xFFF), "t_nm": (0, 0xFFF)}
    for i, f in enumerate(mit.FIELDS):
        args = [-12.5, -22.5, 0.0, 0.0, -12.0]
        args[i] = mit.field_range(AK80_6, f)[1]
        word = int.from_bytes(pack_command(*args, AK80_6), "big")
        shift, mask = shifts[f]
        assert word == mask << shift, f


@pytest.mark.parametrize("i", range(5))
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_command_refuses_non_finite(i: int, bad: float) -> None:
    args = [0.0] * 5
    args[i] = bad
    with pytest.raises(ValueError, match=mit.FIELDS[i]):
        pack_command(*args, AK80_9)


@pytest.mark.parametrize("i", range(1, 4))
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_reply_refuses_non_finite(i: int, bad: float) -> None:
    args: list[float] = [1, 0.0, 0.0, 0.0]
    args[i] = bad
    with pytest.raises(ValueError, match="finite"):
        pack_reply(*args, AK80_9)  # type: ignore[arg-type]


@pytest.mark.parametrize("motor_id", [-1, 256, 1.5])
def test_reply_refuses_bad_motor_id(motor_id: object) -> None:
    with pytest.raises(ValueError, match=r"0\.\.255"):
        pack_reply(motor_id, 0.0, 0.0, 0.0, AK80_9)  # type: ignore[arg-type]


@pytest.mark.parametrize("n", [0, 5, 7, 9, 16])
def test_command_wrong_length(n: int) -> None:
    with pytest.raises(FrameError, match=f"8 bytes, got {n}"):
        unpack_command(bytes(n), AK80_9)


@pytest.mark.parametrize("n", [0, 5, 7, 8])
def test_reply_wrong_length(n: int) -> None:
    with pytest.raises(FrameError, match=f"6 bytes, got {n}"):
        unpack_reply(bytes(n), AK80_9)
    assert issubclass(FrameError, ValueError)


# ------------------------------------------------------------------ special frames
def test_special_frames() -> None:
    assert ENTER_MOTOR_MODE == bytes.fromhex("fffffffffffffffc")
    assert EXIT_MOTOR_MODE == bytes.fromhex("fffffffffffffffd")
    assert SET_ZERO == bytes.fromhex("fffffffffffffffe")
    assert special_frame(ENTER_MOTOR_MODE) == "enter"
    assert special_frame(EXIT_MOTOR_MODE) == "exit"
    assert special_frame(SET_ZERO) == "zero"
    assert special_frame(b"\xff" * 8) is None
    assert special_frame(b"\xff" * 7) is None
    assert special_frame(bytes(8)) is None
    assert special_frame(b"\xff" * 6 + b"\xfe" + b"\xfc") is None


@pytest.mark.parametrize("last", [0xFC, 0xFD, 0xFE])
def test_full_scale_command_never_becomes_special(last: int) -> None:
    """p, v, kp, kd at full scale with t = 0xFFC..0xFFE would be bit-identical to enter /
    exit / set-zero; the packer moves kd down by one code instead."""
    t_code = 0xF00 | last
    t_nm = uint_to_float(t_code, -18.0, 18.0, 12) + quantum(AK80_9, "t_nm") / 2
    data = pack_command(12.5, 25.64, 500.0, 5.0, t_nm, AK80_9)
    assert special_frame(data) is None
    cmd = unpack_command(data, AK80_9)
    assert cmd.kd == pytest.approx(5.0 - quantum(AK80_9, "kd"))
    assert cmd.t_nm == pytest.approx(uint_to_float(t_code, -18.0, 18.0, 12))


@given(commands())
def test_packed_commands_are_never_special(case: tuple[AKLimits, MITCommand]) -> None:
    limits, cmd = case
    assert special_frame(pack_command(*cmd, limits)) is None


def test_quantum_values() -> None:
    assert quantum(AK80_9, "p_rad") == pytest.approx(25.0 / 65535)
    assert quantum(AK80_9, "t_nm") == pytest.approx(36.0 / 4095)
    assert quantum(AK80_6, "kp") == pytest.approx(500.0 / 4095)
    with pytest.raises(ValueError, match="unknown field"):
        quantum(AK80_6, "i_a")  # type: ignore[arg-type]
