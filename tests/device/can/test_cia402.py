"""The shared CiA 402 statusword table, checked over every 16-bit statusword."""

from __future__ import annotations

from device.can import cia402


def test_every_statusword_shows_at_most_one_state_and_each_state_its_own() -> None:
    counts = [0] * 8
    for sw in range(1 << 16):
        hits = [i for i, (m, b) in enumerate(zip(cia402.STATUS_MASKS, cia402.STATUS_BITS,
                                                 strict=True)) if sw & m == b]
        assert len(hits) <= 1, (hex(sw), hits)
        state = cia402.state_of(sw)
        assert state == (hits[0] if hits else None)
        assert cia402.state_name(sw) == (cia402.STATE_NAMES[state] if hits else "UNKNOWN")
        if hits:
            counts[hits[0]] += 1
    # a state's mask fixes 5 (0x4F) or 6 (0x6F) bits; the rest are free
    assert counts == [1 << (16 - bin(m).count("1")) for m in cia402.STATUS_MASKS]
    for i, bits in enumerate(cia402.STATUS_BITS):  # what a drive reports decodes back
        for extra in (0, cia402.SW_VOLTAGE_ENABLED, cia402.SW_REMOTE | cia402.SW_FOLLOWS):
            assert cia402.state_of(bits | extra) == i


def test_the_names_and_nmt_codes_are_the_standards() -> None:
    assert cia402.STATE_NAMES[cia402.OPERATION_ENABLED] == "OPERATION ENABLED"
    assert cia402.state_name(0x0637) == "OPERATION ENABLED"  # 0x27 + voltage + remote
    assert cia402.state_name(0x0218) == "FAULT"
    assert cia402.NMT_STATE_NAMES[0x7F] == "PRE-OPERATIONAL"
    assert (cia402.CW_SHUTDOWN, cia402.CW_SWITCH_ON, cia402.CW_ENABLE) == (6, 7, 15)
