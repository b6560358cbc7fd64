"""CANopen protocol constants (CiA 301 NMT, CiA 402 drive profile) and the pure decoding
of a CiA 402 statusword, shared by the master (`device.can.master`) and the drive
emulator (`device.can.emulator`), so both sides speak from one table. No I/O.

CiA 402 states are numbered 0..7 in `STATE_NAMES` order; a drive reports state i as
`STATUS_BITS[i]` in statusword bits 0-6 (bit 4 "voltage enabled", bit 9 "remote" and the
others come on top), and a master recognises it by ``sw & STATUS_MASKS[i] ==
STATUS_BITS[i]`` (CiA 402 table 30; REFERENCES.md "## CAN").
"""

from __future__ import annotations

# NMT commands (first byte of COB-ID 0x000) and states (heartbeat byte).
NMT_START, NMT_STOP, NMT_ENTER_PREOP, NMT_RESET_NODE, NMT_RESET_COMM = 0x01, 0x02, 0x80, 0x81, 0x82
NMT_BOOT, NMT_STOPPED, NMT_OPERATIONAL, NMT_PREOP = 0x00, 0x04, 0x05, 0x7F
NMT_STATE_NAMES = {NMT_BOOT: "BOOT-UP", NMT_STOPPED: "STOPPED",
                   NMT_OPERATIONAL: "OPERATIONAL", NMT_PREOP: "PRE-OPERATIONAL"}

# Controlwords (0x6040) of the transitions the master uses.
CW_DISABLE_VOLTAGE, CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE, CW_FAULT_RESET = \
    0x00, 0x06, 0x07, 0x0F, 0x80

# The CiA 402 states.
NOT_READY, SWITCH_ON_DISABLED, READY_TO_SWITCH_ON, SWITCHED_ON = 0, 1, 2, 3
OPERATION_ENABLED, QUICK_STOP_ACTIVE, FAULT_REACTION_ACTIVE, FAULT = 4, 5, 6, 7
STATE_NAMES = ("NOT READY TO SWITCH ON", "SWITCH ON DISABLED", "READY TO SWITCH ON",
               "SWITCHED ON", "OPERATION ENABLED", "QUICK STOP ACTIVE",
               "FAULT REACTION ACTIVE", "FAULT")
STATUS_BITS = (0x0000, 0x0040, 0x0021, 0x0023, 0x0027, 0x0007, 0x000F, 0x0008)
STATUS_MASKS = (0x4F, 0x4F, 0x6F, 0x6F, 0x6F, 0x6F, 0x4F, 0x4F)

# Further statusword bits.
SW_VOLTAGE_ENABLED, SW_REMOTE, SW_INTERNAL_LIMIT, SW_FOLLOWS = 0x0010, 0x0200, 0x0800, 0x1000

# Modes of operation (0x6060 / 0x6061).
MODE_NONE, MODE_CST = 0, 10


def state_of(statusword: int) -> int | None:
    """The CiA 402 state (0..7) a statusword shows, or None for a bit pattern that is
    no state."""
    for i, (mask, bits) in enumerate(zip(STATUS_MASKS, STATUS_BITS, strict=True)):
        if statusword & mask == bits:
            return i
    return None


def state_name(statusword: int) -> str:
    """The name of the CiA 402 state a statusword shows ("UNKNOWN" for none)."""
    i = state_of(statusword)
    return STATE_NAMES[i] if i is not None else "UNKNOWN"
