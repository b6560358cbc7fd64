"""T-Motor AK series "MIT mode" CAN frames: value ranges, fixed-point coding, packing.

This module owns the wire format only — pure functions, no bus, no state:

- `AKLimits` / `AK_MODELS`: the firmware's coding ranges (position [rad], velocity
  [rad/s], torque [N·m] symmetric ±max; kp in [0, kp_max] N·m/rad, kd in [0, kd_max]
  N·m·s/rad). AK80-6 (firmware V1.1): ±12.5 rad, ±22.5 rad/s, ±12 N·m; AK80-9 (V2):
  ±12.5 rad, ±25.64 rad/s, ±18 N·m; kp 0–500, kd 0–5 for both.
- `float_to_uint` / `uint_to_float`: the published firmware's linear coding,
  ``uint = int((x - lo) * (2**bits - 1) / (hi - lo))`` (truncation, so a decoded value
  lies at most one quantum below the original), saturating at the range ends.
- `pack_command` / `unpack_command`: the 8-byte command to the motor's id,
  ``[p15:8][p7:0][v11:4][v3:0|kp11:8][kp7:0][kd11:4][kd3:0|t11:8][t7:0]`` — big-endian bit
  packing of p (16 bit), v, kp, kd, t (12 bit each). The motor applies
  τ = kp·(p_d − p) + kd·(v_d − v) + τ_ff.
- `pack_reply` / `unpack_reply`: the 6-byte reply, ``[id][p15:8][p7:0][v11:4][v3:0|i11:8]
  [i7:0]`` (position 16 bit, velocity and torque 12 bit), one per command received.
- `ENTER_MOTOR_MODE`, `EXIT_MOTOR_MODE`, `SET_ZERO` (7×0xFF then 0xFC / 0xFD / 0xFE) and
  `special_frame`.

Values are motor side (before any gear the installation adds). Arithmetic is float64; the
firmware's float32 may differ by one code exactly at a truncation boundary.

Safety of the coding: a non-finite command value raises `MITValueError` (a NaN torque
must never reach the bus); finite values beyond the range saturate to code 0 or
2**bits − 1, as the firmware itself would. A command whose bytes would equal a special
frame (all fields at full scale with t = 0xFFC..0xFFE — which the motor would read as
enter / exit / *set zero*) is packed with kd one code lower (−0.0012 N·m·s/rad) instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

#: Payload lengths [bytes].
COMMAND_LENGTH = 8
REPLY_LENGTH = 6
#: CAN id the motors reply on (the firmware's CAN_MASTER, 0 by default)
REPLY_CAN_ID = 0x000

#: Field widths [bits].
P_BITS = 16
V_BITS = 12
KP_BITS = 12
KD_BITS = 12
T_BITS = 12

Field = Literal["p_rad", "v_rad_s", "kp", "kd", "t_nm"]
FIELDS: tuple[Field, ...] = ("p_rad", "v_rad_s", "kp", "kd", "t_nm")
_BITS: dict[str, int] = {"p_rad": P_BITS, "v_rad_s": V_BITS, "kp": KP_BITS, "kd": KD_BITS,
                         "t_nm": T_BITS}

_SPECIAL_PREFIX = b"\xff" * 7
ENTER_MOTOR_MODE = _SPECIAL_PREFIX + b"\xfc"
EXIT_MOTOR_MODE = _SPECIAL_PREFIX + b"\xfd"
SET_ZERO = _SPECIAL_PREFIX + b"\xfe"
_SPECIAL_NAMES = {0xFC: "enter", 0xFD: "exit", 0xFE: "zero"}


class MITValueError(ValueError):
    """A value cannot be coded (non-finite, bad range, code out of range, bad motor id)."""


class FrameError(MITValueError):
    """A frame has the wrong length for what it is decoded as."""


@dataclass(frozen=True)
class AKLimits:
    """Coding ranges of one motor model: p ∈ ±p_max_rad [rad], v ∈ ±v_max_rad_s [rad/s],
    t ∈ ±t_max_nm [N·m], kp ∈ [0, kp_max] [N·m/rad], kd ∈ [0, kd_max] [N·m·s/rad]."""

    p_max_rad: float
    v_max_rad_s: float
    t_max_nm: float
    kp_max: float = 500.0
    kd_max: float = 5.0

    def __post_init__(self) -> None:
        for name in ("p_max_rad", "v_max_rad_s", "t_max_nm", "kp_max", "kd_max"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise MITValueError(f"AKLimits.{name} must be finite and > 0, got {value!r}")


#: Coding ranges of the supported models (T-Motor's published firmware tables).
AK_MODELS: dict[str, AKLimits] = {
    "AK80-6": AKLimits(p_max_rad=12.5, v_max_rad_s=22.5, t_max_nm=12.0),
    "AK80-9": AKLimits(p_max_rad=12.5, v_max_rad_s=25.64, t_max_nm=18.0),
}


class MITCommand(NamedTuple):
    """A decoded command: desired position [rad], velocity [rad/s], stiffness kp
    [N·m/rad], damping kd [N·m·s/rad], feed-forward torque [N·m]."""

    p_rad: float
    v_rad_s: float
    kp: float
    kd: float
    t_nm: float


class MITReply(NamedTuple):
    """A decoded reply: motor id, position [rad], velocity [rad/s], torque [N·m]."""

    motor_id: int
    p_rad: float
    v_rad_s: float
    t_nm: float


# ------------------------------------------------------------------------- coding
def _check_range(lo: float, hi: float, bits: int) -> int:
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise MITValueError(f"coding range must be finite with lo < hi, got [{lo!r}, {hi!r}]")
    if not (isinstance(bits, int) and 1 <= bits <= 32):
        raise MITValueError(f"bits must be an integer in 1..32, got {bits!r}")
    return (1 << bits) - 1


def float_to_uint(x: float, lo: float, hi: float, bits: int) -> int:
    """Code `x` in [lo, hi] as an unsigned `bits`-bit integer, as the firmware does:
    ``int((x - lo) * (2**bits - 1) / (hi - lo))``. Values outside [lo, hi] (±inf included)
    saturate to 0 or 2**bits − 1; NaN is a `MITValueError`."""
    top = _check_range(lo, hi, bits)
    if math.isnan(x):
        raise MITValueError(f"cannot code NaN (valid range [{lo}, {hi}])")
    if x <= lo:
        return 0
    if x >= hi:
        return top
    return min(int((x - lo) * top / (hi - lo)), top)


def uint_to_float(u: int, lo: float, hi: float, bits: int) -> float:
    """Decode an unsigned `bits`-bit code to [lo, hi]: ``u * (hi - lo) / (2**bits - 1) + lo``.
    A code outside 0..2**bits − 1 is a `MITValueError`."""
    top = _check_range(lo, hi, bits)
    if not (isinstance(u, int) and 0 <= u <= top):
        raise MITValueError(f"code must be an integer in 0..{top}, got {u!r}")
    return u * (hi - lo) / top + lo


def field_range(limits: AKLimits, field: Field) -> tuple[float, float, int]:
    """(lo, hi, bits) of one command field of `limits` ("p_rad", "v_rad_s", "kp", "kd",
    "t_nm"; the reply's fields share the p, v and t ranges)."""
    if field == "p_rad":
        return -limits.p_max_rad, limits.p_max_rad, P_BITS
    if field == "v_rad_s":
        return -limits.v_max_rad_s, limits.v_max_rad_s, V_BITS
    if field == "kp":
        return 0.0, limits.kp_max, KP_BITS
    if field == "kd":
        return 0.0, limits.kd_max, KD_BITS
    if field == "t_nm":
        return -limits.t_max_nm, limits.t_max_nm, T_BITS
    raise MITValueError(f"unknown field {field!r}; fields: {', '.join(FIELDS)}")


def quantum(limits: AKLimits, field: Field) -> float:
    """One code step of `field` in its SI unit: (hi − lo) / (2**bits − 1)."""
    lo, hi, bits = field_range(limits, field)
    return (hi - lo) / ((1 << bits) - 1)


def _code(limits: AKLimits, field: Field, x: float) -> int:
    lo, hi, bits = field_range(limits, field)
    return float_to_uint(x, lo, hi, bits)


def _value(limits: AKLimits, field: Field, u: int) -> float:
    lo, hi, bits = field_range(limits, field)
    return uint_to_float(u, lo, hi, bits)


def _check_finite(**values: float) -> None:
    for name, value in values.items():
        if not (isinstance(value, int | float) and math.isfinite(value)):
            raise MITValueError(f"{name} must be a finite number, got {value!r}")


def _check_length(data: bytes, expected: int, what: str) -> None:
    if len(data) != expected:
        raise FrameError(f"{what} must be {expected} bytes, got {len(data)}")


# ----------------------------------------------------------------------- commands
def pack_command(p_rad: float, v_rad_s: float, kp: float, kd: float, t_nm: float,
                 limits: AKLimits) -> bytes:
    """The 8-byte MIT command for desired position [rad], velocity [rad/s], kp [N·m/rad],
    kd [N·m·s/rad] and feed-forward torque [N·m]. Out-of-range values saturate; a
    non-finite value raises `MITValueError`. Never returns a special frame (see module)."""
    _check_finite(p_rad=p_rad, v_rad_s=v_rad_s, kp=kp, kd=kd, t_nm=t_nm)
    p = _code(limits, "p_rad", p_rad)
    v = _code(limits, "v_rad_s", v_rad_s)
    kp_u = _code(limits, "kp", kp)
    kd_u = _code(limits, "kd", kd)
    t = _code(limits, "t_nm", t_nm)
    word = (p << 48) | (v << 36) | (kp_u << 24) | (kd_u << 12) | t
    data = word.to_bytes(COMMAND_LENGTH, "big")
    if data[:7] == _SPECIAL_PREFIX:
        word = (p << 48) | (v << 36) | (kp_u << 24) | ((kd_u - 1) << 12) | t
        data = word.to_bytes(COMMAND_LENGTH, "big")
    return data


def unpack_command(data: bytes, limits: AKLimits) -> MITCommand:
    """Decode an 8-byte MIT command (`FrameError` on another length). A special frame
    decodes like any other 8 bytes; check `special_frame` first."""
    _check_length(data, COMMAND_LENGTH, "MIT command")
    word = int.from_bytes(data, "big")
    return MITCommand(
        p_rad=_value(limits, "p_rad", (word >> 48) & 0xFFFF),
        v_rad_s=_value(limits, "v_rad_s", (word >> 36) & 0xFFF),
        kp=_value(limits, "kp", (word >> 24) & 0xFFF),
        kd=_value(limits, "kd", (word >> 12) & 0xFFF),
        t_nm=_value(limits, "t_nm", word & 0xFFF),
    )


# ------------------------------------------------------------------------ replies
def pack_reply(motor_id: int, p_rad: float, v_rad_s: float, t_nm: float,
               limits: AKLimits) -> bytes:
    """The 6-byte reply of motor `motor_id` (0..255) at position [rad], velocity [rad/s]
    and torque [N·m] (saturating; non-finite is a `MITValueError`)."""
    if not (isinstance(motor_id, int) and 0 <= motor_id <= 0xFF):
        raise MITValueError(f"motor_id must be an integer in 0..255, got {motor_id!r}")
    _check_finite(p_rad=p_rad, v_rad_s=v_rad_s, t_nm=t_nm)
    p = _code(limits, "p_rad", p_rad)
    v = _code(limits, "v_rad_s", v_rad_s)
    t = _code(limits, "t_nm", t_nm)
    word = (motor_id << 40) | (p << 24) | (v << 12) | t
    return word.to_bytes(REPLY_LENGTH, "big")


def unpack_reply(data: bytes, limits: AKLimits) -> MITReply:
    """Decode a 6-byte reply (`FrameError` on another length)."""
    _check_length(data, REPLY_LENGTH, "MIT reply")
    word = int.from_bytes(data, "big")
    return MITReply(
        motor_id=word >> 40,
        p_rad=_value(limits, "p_rad", (word >> 24) & 0xFFFF),
        v_rad_s=_value(limits, "v_rad_s", (word >> 12) & 0xFFF),
        t_nm=_value(limits, "t_nm", word & 0xFFF),
    )


# ------------------------------------------------------------------ special frames
def special_frame(data: bytes) -> str | None:
    """"enter", "exit" or "zero" if `data` is that special frame, else None."""
    if len(data) == COMMAND_LENGTH and data[:7] == _SPECIAL_PREFIX:
        return _SPECIAL_NAMES.get(data[7])
    return None
