"""CAN bus load budgets: worst-case frame times and the load of one servo cycle.

This module owns the arithmetic of bus time — pure functions, no bus:

- `frame_bits`: the worst-case duration of one data frame, in nominal bit times, including
  the 3-bit interframe space.
- `CycleFrames` and the two cycle shapes this project uses: `cia402_cycle` (CANopen drives
  in cyclic synchronous torque mode: SYNC, RPDO, TPDOs, heartbeats) and `ak_mit_cycle`
  (T-Motor AK MIT mode: one 8-byte command and one 6-byte reply per motor per cycle).
- `bus_load` (fraction of the bus's time, 1.0 = 100 %) and `check_bus_load`, which raises
  `BusBudgetError` above a limit and says what would fit instead.

Frame times (payload n bytes, worst-case bit stuffing):

- Classical CAN, 11-bit id (Davis, Burns, Bril, Lukkien, "Controller Area Network (CAN)
  schedulability analysis: refuted, revisited and revised", Real-Time Systems 35, 2007,
  eq. 3; /work/shared/REFERENCES.md "## CAN"): ``8n + 47 + floor((34 + 8n − 1)/4)``. The 47
  bits are SOF, id 11, RTR, IDE, r0, DLC 4, CRC 15, CRC delimiter, ACK slot, ACK
  delimiter, EOF 7 and IFS 3; the 34 + 8n bits from SOF to the end of the CRC are subject
  to stuffing, worst case one stuff bit after the first 5 and then after every 4.
  8 bytes: 111 bits without stuffing, 135 worst case (111–135 µs at 1 Mbit/s).
- Classical CAN, 29-bit id (same source, g = 54): the extended arbitration field adds
  SRR, IDE-recessive and 18 more id bits (+ r1 in place of RTR position, net +20 bits),
  all stuffed: ``8n + 67 + floor((54 + 8n − 1)/4)``.
- CAN FD (ISO 11898-1:2015 frame format; worst case derived here the same way). The
  arbitration phase, SOF … BRS, is A = 17 bits (11-bit id: SOF, id 11, RRS, IDE, FDF, res,
  BRS) or A = 36 (29-bit id: SOF, id 11, SRR, IDE, id 18, RRS, FDF, res, BRS), at the
  nominal rate. The data phase (at the data rate when BRS is set, else nominal) is ESI,
  DLC 4 and the data: D = 5 + 8n bits. Dynamic stuffing covers SOF … end of data:
  S = floor((A + D − 1)/4) stuff bits, of which floor((A − 1)/4) fall in the arbitration
  phase and the rest in the data phase. Then, in the data phase, the CRC field with its
  fixed stuff bits: 1 fixed stuff bit + stuff count 4 + CRC c + floor((4 + c − 1)/4) fixed
  stuff bits, c = 17 for n ≤ 16 and 21 above (6 and 7 fixed stuff bits). The CRC
  delimiter (where the rate switches back), ACK slot, ACK delimiter, EOF 7 and IFS 3 —
  13 bits — are counted at the nominal rate (the CRC delimiter and BRS bit are partly at
  the other rate; counting both at nominal over-estimates by < 2 bit times). Valid FD
  payloads: 0–8, 12, 16, 20, 24, 32, 48, 64 bytes.

Time units: bit times of the nominal bit rate [bit], rates [Hz], bit rates [bit/s].
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

#: Interframe space [bit], included in every frame time.
IFS_BITS = 3
#: The frame's tail after the CRC sequence [bit]: CRC delimiter 1, ACK slot and
#: delimiter 2, end of frame 7, and the interframe space.
_TAIL_BITS = 1 + 2 + 7 + IFS_BITS
#: Payload sizes a CAN FD frame can carry [bytes].
FD_PAYLOADS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
#: Data bit rate assumed for the "on CAN FD" hint of `check_bus_load` [bit/s].
FD_HINT_DATA_BITRATE = 5_000_000
#: Heartbeat producer time of every node but the master [s].
HEARTBEAT_PERIOD_S = 0.1
#: The master's heartbeat producer time [s] (`device.can.master` sends it; 10 ms so that
#: the drives' 50 ms consumer timeout catches a silent master quickly).
MASTER_HEARTBEAT_PERIOD_S = 0.010
#: Bit-rate ranges accepted [bit/s].
NOMINAL_BITRATE_RANGE = (10_000, 1_000_000)
DATA_BITRATE_MAX = 16_000_000

Item = tuple[int, float]


class BusBudgetError(ValueError):
    """A bus cannot carry the requested traffic, or a budget argument is out of range."""


def _check_bitrates(nominal_bitrate: float, data_bitrate: float | None, fd: bool) -> None:
    lo, hi = NOMINAL_BITRATE_RANGE
    if not (isinstance(nominal_bitrate, int | float) and lo <= nominal_bitrate <= hi):
        raise BusBudgetError(f"nominal_bitrate must be in {lo}..{hi} bit/s, "
                             f"got {nominal_bitrate!r}")
    if data_bitrate is None:
        return
    if not fd:
        raise BusBudgetError(f"data_bitrate ({data_bitrate!r}) is only valid with fd=True")
    if not (isinstance(data_bitrate, int | float)
            and nominal_bitrate <= data_bitrate <= DATA_BITRATE_MAX):
        raise BusBudgetError(f"data_bitrate must be in {nominal_bitrate:g}..{DATA_BITRATE_MAX} "
                             f"bit/s (≥ the nominal bit rate), got {data_bitrate!r}")


def frame_bits(payload_bytes: int, *, extended_id: bool = False, fd: bool = False,
               brs: bool = False, nominal_bitrate: float = 1_000_000,
               data_bitrate: float | None = None, worst_case: bool = True) -> float:
    """Duration of one data frame carrying `payload_bytes`, in nominal bit times, IFS
    included (formulas in the module docstring). `worst_case=False` leaves the stuff bits
    out (the shortest the frame can be). With `fd` and `brs`, the data phase runs at
    `data_bitrate` [bit/s] (required); classical payloads are 0–8 bytes."""
    if not isinstance(payload_bytes, int) or isinstance(payload_bytes, bool):
        raise BusBudgetError(f"payload_bytes must be an integer, got {payload_bytes!r}")
    if brs and not fd:
        raise BusBudgetError("brs=True needs fd=True (bit-rate switching is CAN FD only)")
    if brs and data_bitrate is None:
        raise BusBudgetError("brs=True needs a data_bitrate [bit/s]")
    _check_bitrates(nominal_bitrate, data_bitrate, fd)
    n = payload_bytes
    stuff = 1 if worst_case else 0
    if not fd:
        if not 0 <= n <= 8:
            raise BusBudgetError(f"classical CAN payload must be 0..8 bytes, got {n}")
        g = 54 if extended_id else 34
        return float(g + 8 * n + _TAIL_BITS + stuff * ((g + 8 * n - 1) // 4))
    if n not in FD_PAYLOADS:
        raise BusBudgetError(f"CAN FD payload must be one of {', '.join(map(str, FD_PAYLOADS))}"
                             f" bytes, got {n}")
    a = 36 if extended_id else 17
    d = 5 + 8 * n
    stuff_a = stuff * ((a - 1) // 4)
    stuff_d = stuff * ((a + d - 1) // 4) - stuff_a
    crc = 17 if n <= 16 else 21
    crc_field = 1 + 4 + crc + (4 + crc - 1) // 4
    nominal_part = a + stuff_a + _TAIL_BITS
    data_part = d + stuff_d + crc_field
    ratio = nominal_bitrate / data_bitrate if brs and data_bitrate else 1.0
    return nominal_part + data_part * ratio


def _items(values: Iterable[tuple[int, float]], what: str) -> tuple[Item, ...]:
    out = []
    for i, item in enumerate(values):
        try:
            payload, amount = item
        except (TypeError, ValueError):
            raise BusBudgetError(f"{what}[{i}] must be a (payload_bytes, amount) pair, "
                                 f"got {item!r}") from None
        if not (isinstance(payload, int) and 0 <= payload <= 64):
            raise BusBudgetError(f"{what}[{i}] payload must be an integer in 0..64 bytes, "
                                 f"got {payload!r}")
        if not (isinstance(amount, int | float) and math.isfinite(amount) and amount >= 0):
            raise BusBudgetError(f"{what}[{i}] amount must be finite and ≥ 0, got {amount!r}")
        out.append((payload, float(amount)))
    return tuple(out)


@dataclass(frozen=True)
class CycleFrames:
    """The traffic of one bus per servo cycle.

    `frames`: (payload_bytes, per_cycle_fraction) items — a frame sent every cycle has
    fraction 1.0, a TPDO sent every 10th SYNC 0.1. `per_second`: (payload_bytes,
    frames_per_s) items for traffic that does not scale with the servo rate (heartbeats).
    `node_frames` / `node_per_second` / `nodes`: the share of one drive or motor (already
    included in the totals), used to say how many would fit. `classical_only`: the nodes
    cannot take CAN FD frames (AK motors). `fd_frames`: the same traffic as it would be
    laid out on CAN FD (e.g. one 12-byte TPDO instead of two), if different.
    """

    frames: tuple[Item, ...]
    per_second: tuple[Item, ...] = ()
    node_frames: tuple[Item, ...] = ()
    node_per_second: tuple[Item, ...] = ()
    nodes: int = 0
    node_kind: str = "drive"
    classical_only: bool = False
    fd_frames: CycleFrames | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        for name in ("frames", "per_second", "node_frames", "node_per_second"):
            object.__setattr__(self, name, _items(getattr(self, name), name))
        if not (isinstance(self.nodes, int) and self.nodes >= 0):
            raise BusBudgetError(f"nodes must be an integer ≥ 0, got {self.nodes!r}")

    def __add__(self, other: CycleFrames) -> CycleFrames:
        """Both traffics on one bus. The per-node share is kept when only one side has
        nodes (or both have the same kind and share); otherwise it is dropped."""
        if not self.nodes or not other.nodes:
            main = self if self.nodes else other
            node = (main.node_frames, main.node_per_second, main.nodes, main.node_kind)
        elif (self.node_frames, self.node_per_second, self.node_kind) == (
                other.node_frames, other.node_per_second, other.node_kind):
            node = (self.node_frames, self.node_per_second, self.nodes + other.nodes,
                    self.node_kind)
        else:
            node = ((), (), 0, "node")
        classical_only = self.classical_only or other.classical_only
        fd_frames = None
        if not classical_only and (self.fd_frames or other.fd_frames):
            fd_frames = (self.fd_frames or self) + (other.fd_frames or other)
        return CycleFrames(self.frames + other.frames, self.per_second + other.per_second,
                           node[0], node[1], node[2], node[3], classical_only, fd_frames)


def _heartbeats(count: int) -> tuple[Item, ...]:
    return ((1, count / HEARTBEAT_PERIOD_S),) if count else ()


def cia402_cycle(n_drives: int, fd: bool = False, velocity_every: int = 10) -> CycleFrames:
    """CiA 402 drives in cyclic synchronous torque mode, per SYNC: the SYNC (0 bytes) and
    per drive an RPDO (controlword + target torque, 4 bytes); on classical CAN TPDO1
    (statusword + position actual + torque actual, 8 bytes, every SYNC) and TPDO2
    (velocity actual, 4 bytes, every `velocity_every` SYNCs); on CAN FD one 12-byte TPDO
    (statusword, position, velocity, torque) every SYNC. Heartbeats (1 byte) of the
    master (every 10 ms) and of every drive (every 100 ms) are `per_second` traffic.
    `n_drives` = 0 leaves the SYNC and the master's heartbeat (a bus carrying only
    CANopen sensors)."""
    if not (isinstance(n_drives, int) and 0 <= n_drives <= 127):
        raise BusBudgetError(f"n_drives must be an integer in 0..127, got {n_drives!r}")
    if not (isinstance(velocity_every, int) and 1 <= velocity_every <= 240):
        raise BusBudgetError(f"velocity_every must be an integer in 1..240 SYNCs "
                             f"(PDO transmission type), got {velocity_every!r}")
    if fd:
        node: tuple[Item, ...] = ((4, 1.0), (12, 1.0))
    else:
        node = ((4, 1.0), (8, 1.0), (4, 1.0 / velocity_every))
    node_hb = _heartbeats(1)
    return CycleFrames(
        frames=((0, 1.0),) + node * n_drives,
        per_second=((1, 1.0 / MASTER_HEARTBEAT_PERIOD_S + n_drives / HEARTBEAT_PERIOD_S),),
        node_frames=node, node_per_second=node_hb, nodes=n_drives, node_kind="drive",
        fd_frames=None if fd else cia402_cycle(n_drives, fd=True, velocity_every=velocity_every),
    )


def ak_mit_cycle(n_motors: int) -> CycleFrames:
    """T-Motor AK motors in MIT mode: per motor an 8-byte command and its 6-byte reply
    every cycle; no SYNC, no heartbeat. Classical CAN only."""
    if not (isinstance(n_motors, int) and 0 <= n_motors <= 127):
        raise BusBudgetError(f"n_motors must be an integer in 0..127, got {n_motors!r}")
    node: tuple[Item, ...] = ((8, 1.0), (6, 1.0))
    return CycleFrames(frames=node * n_motors, node_frames=node, nodes=n_motors,
                       node_kind="motor", classical_only=True)


def sensor_cycle(tpdo_payloads: Iterable[int]) -> CycleFrames:
    """CANopen sensors, each one synchronous TPDO of the given payload [bytes] every SYNC
    and a heartbeat every 100 ms. The SYNC itself comes with `cia402_cycle` (use
    `cia402_cycle(0)` on a bus without drives)."""
    payloads = tuple(tpdo_payloads)
    return CycleFrames(frames=tuple((p, 1.0) for p in payloads),
                       per_second=_heartbeats(len(payloads)))


def _check_rate(rate_hz: float) -> None:
    if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0):
        raise BusBudgetError(f"rate_hz must be finite and > 0 Hz, got {rate_hz!r}")


def _bits(items: Iterable[Item], nominal_bitrate: float, fd: bool,
          data_bitrate: float | None, classical_only: bool) -> float:
    as_fd = fd and not classical_only
    brs = as_fd and data_bitrate is not None and data_bitrate > nominal_bitrate
    return sum(n * frame_bits(p, fd=as_fd, brs=brs, nominal_bitrate=nominal_bitrate,
                              data_bitrate=data_bitrate if as_fd else None)
               for p, n in items)


def _split(frames: CycleFrames, nominal_bitrate: float, fd: bool,
           data_bitrate: float | None) -> tuple[float, float]:
    """(bits per cycle, bits per second not scaling with the rate)."""
    _check_bitrates(nominal_bitrate, data_bitrate, fd)
    args = (nominal_bitrate, fd, data_bitrate, frames.classical_only)
    return _bits(frames.frames, *args), _bits(frames.per_second, *args)


def bus_load(frames: CycleFrames, rate_hz: float, nominal_bitrate: float, *,
             fd: bool = False, data_bitrate: float | None = None) -> float:
    """Worst-case fraction of the bus's time the traffic takes at servo rate `rate_hz`
    (1.0 = 100 %). With `fd`, frames are CAN FD frames, bit-rate switched when
    `data_bitrate` [bit/s] is above `nominal_bitrate`; `classical_only` traffic is counted
    as classical frames."""
    _check_rate(rate_hz)
    cycle_bits, second_bits = _split(frames, nominal_bitrate, fd, data_bitrate)
    return (cycle_bits * rate_hz + second_bits) / nominal_bitrate


def _mbit(bitrate: float) -> str:
    return f"{bitrate / 1e6:g} Mbit/s" if bitrate >= 1e6 else f"{bitrate / 1e3:g} kbit/s"


def check_bus_load(frames: CycleFrames, rate_hz: float, nominal_bitrate: float, *,
                   fd: bool = False, data_bitrate: float | None = None, limit: float = 0.8,
                   what: str = "bus") -> float:
    """`bus_load`, or `BusBudgetError` if it exceeds `limit` (0 < limit ≤ 1). The message
    gives the load and the limit in %, the highest servo rate that fits (rounded down to
    10 Hz), how many drives/motors fit at this rate (the rest for a second bus) and, on a
    classical bus, the load the same traffic would make on CAN FD."""
    if not (isinstance(limit, int | float) and 0 < limit <= 1):
        raise BusBudgetError(f"limit must be in (0, 1], got {limit!r}")
    load = bus_load(frames, rate_hz, nominal_bitrate, fd=fd, data_bitrate=data_bitrate)
    if load <= limit:
        return load
    cycle_bits, second_bits = _split(frames, nominal_bitrate, fd, data_bitrate)
    budget = limit * nominal_bitrate
    hints = []
    max_rate = math.floor((budget - second_bits) / cycle_bits / 10) * 10 if cycle_bits else 0
    hints.append(f"up to {max_rate} Hz servo rate" if max_rate > 0
                 else "no servo rate (even the fixed traffic is too much)")
    if frames.nodes:
        args = (nominal_bitrate, fd, data_bitrate, frames.classical_only)
        node_load = (_bits(frames.node_frames, *args) * rate_hz
                     + _bits(frames.node_per_second, *args)) / nominal_bitrate
        fit = frames.nodes - math.ceil((load - limit) / node_load - 1e-12) if node_load else 0
        fit = max(fit, 0)
        kind = frames.node_kind
        hints.append(f"{fit} of {frames.nodes} {kind}s at {rate_hz:g} Hz "
                     f"(a second bus for the other {frames.nodes - fit})")
    if not fd:
        if frames.classical_only:
            hints.append(f"CAN FD would not help ({frames.node_kind}s are classical CAN only)")
        else:
            data = max(FD_HINT_DATA_BITRATE, nominal_bitrate)
            fd_load = bus_load(frames.fd_frames or frames, rate_hz, nominal_bitrate, fd=True,
                               data_bitrate=data)
            hints.append(f"{fd_load:.1%} on CAN FD ({_mbit(nominal_bitrate)} nominal, "
                         f"{_mbit(data)} data)")
    speed = _mbit(nominal_bitrate) + (f" / {_mbit(data_bitrate)} FD" if fd and data_bitrate
                                      else " FD" if fd else "")
    raise BusBudgetError(f"{what}: bus load {load:.1%} at {rate_hz:g} Hz on {speed} exceeds "
                         f"the limit {limit:.0%}; would fit: " + "; ".join(hints))
