"""The PIN lockout kept in the records database (issue 13, section 2), and the one-time
recovery code.

The lockout must survive a PROCESS restart: a child process makes wrong attempts through
the records-backed `PinGate` and is killed with SIGKILL right after the last `attempt`
returned; a new process sees the lock with the remaining time of its (injected) wall
clock and refuses even the right PIN; once the lock's time has passed the right PIN is
accepted and the count in the database is back to 0. The clocks are injected (no real
30 s sleeps). The recovery code sets a new PIN once and only once, is never stored in
clear, and a wrong one counts towards the same lockout.
"""

from __future__ import annotations

import json
import math
import re
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from therapy import auth
from therapy.auth import (
    RECOVERY_ALPHABET,
    RECOVERY_CODE_BITS,
    LockoutState,
    PinGate,
    RecoveryCodeFormatError,
    hash_pin,
    hash_recovery_code,
    new_recovery_code,
    normalise_recovery_code,
    verify_pin,
    verify_recovery_code,
)
from therapy.records import MIGRATIONS, Records, RecordsError, apply_migration

REPO = Path(__file__).resolve().parents[2]
PIN = "retina-42"
NEW_PIN = "cortex-77"
#: any wall-clock instant (UTC epoch seconds, 2027-01-15): the tests inject it
T0 = 1_800_000_000.0
CHILD_TIMEOUT_S = 60.0

#: a child process on the records: ``wrongN`` makes N wrong attempts and kills itself
#: with SIGKILL right after the last one returned; ``check`` reports the gate's state,
#: tries the right PIN and reports again. Monotonic clock 0.0, wall clock ``argv[2]``.
CHILD = """
import json, os, signal, sys
from therapy.auth import PinGate
from therapy.records import Records
path, wall, action, pin = sys.argv[1], float(sys.argv[2]), sys.argv[3], sys.argv[4]
r = Records(path)
gate = PinGate(r.get_credential(), clock=lambda: 0.0, store=r, wall_clock=lambda: wall)
if action.startswith("wrong"):
    for i in range(int(action[5:])):
        gate.attempt(f"wrong-{i}-pin")
    os.kill(os.getpid(), signal.SIGKILL)  # right after the last attempt returned
out = {"failures": gate.failures, "locked_for_s": gate.locked_for_s()}
out["right_pin"] = gate.attempt(pin)
out["failures_after"] = gate.failures
print(json.dumps(out), flush=True)
"""


def child(path: Path, wall: float, action: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", CHILD, str(path), repr(wall), action, PIN],
                          cwd=REPO, capture_output=True, text=True, timeout=CHILD_TIMEOUT_S)


def stored(path: Path) -> tuple[int, float | None] | None:
    """The lockout row as a second, independent connection sees it (committed data)."""
    conn = sqlite3.connect(path)
    try:
        row = conn.execute("SELECT failures, locked_until FROM pin_lockout").fetchone()
    finally:
        conn.close()
    return None if row is None else (row[0], row[1])


def cheap(pin: str, record: str) -> bool:
    """Stands in for `verify_pin` where the test is about the lockout's state, not the
    hash (scrypt costs ~50 ms, several times that on a loaded machine)."""
    return pin == PIN


def gate_on(r: Records, wall: float | Clock, mono: float = 0.0) -> PinGate:
    """A records-backed gate with injected clocks and the cheap verifier."""
    return PinGate(r.get_credential(), clock=Clock(mono), store=r, verify=cheap,
                   wall_clock=wall if isinstance(wall, Clock) else Clock(wall))


class Clock:
    def __init__(self, t: float) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture(scope="module")
def pin_record() -> str:
    return hash_pin(PIN)


@pytest.fixture()
def db(tmp_path: Path, pin_record: str) -> Path:
    path = tmp_path / "records.sqlite3"
    with Records(path) as r:
        r.set_credential(pin_record)
    return path


# -- across a process restart -------------------------------------------------------------
@pytest.mark.timeout(180)
def test_the_lock_survives_a_killed_process_and_ends_on_its_time(db: Path) -> None:
    killed = child(db, T0, "wrong5")
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert stored(db) == (5, T0 + 30.0)  # 5 failures: locked for 30 s of wall time

    later = child(db, T0 + 12.0, "check")  # a new process, 12 s later
    assert later.returncode == 0, later.stderr
    seen = json.loads(later.stdout)
    assert seen["failures"] == 5 and seen["locked_for_s"] == pytest.approx(18.0)
    assert seen["right_pin"] is False  # even the right PIN, while locked
    assert seen["failures_after"] == 5  # a refused attempt neither counts nor resets
    assert stored(db) == (5, T0 + 30.0)

    done = child(db, T0 + 30.5, "check")  # after the lock's time
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout)
    assert seen["locked_for_s"] == 0.0 and seen["right_pin"] is True
    assert seen["failures_after"] == 0
    assert stored(db) == (0, None)  # the count is reset in the database


@pytest.mark.timeout(120)
def test_each_failure_is_in_the_database_when_attempt_returns(db: Path) -> None:
    # killed at once after the 3rd attempt returned: all 3 are on disk
    killed = child(db, T0, "wrong3")
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert stored(db) == (3, None)  # fewer than 5: no lock yet
    # and inside one process: another connection sees each count as attempt returns
    with Records(db) as r:
        gate = gate_on(r, T0)
        assert gate.failures == 3  # taken over from the killed process
        assert gate.attempt("wrong-again") is False
        assert stored(db) == (4, None)
        assert gate.attempt("wrong-again") is False
        assert stored(db) == (5, T0 + 30.0) and gate.locked_for_s() == 30.0


def test_a_long_lock_keeps_its_remaining_time_across_a_restart(db: Path) -> None:
    with Records(db) as r:
        wall = Clock(T0)
        gate = gate_on(r, wall)
        for _ in range(10):  # 30, 60, 120, 240, 480, then 900 s (the cap)
            wall.t += gate.locked_for_s()  # waits each lock out, on the injected clocks
            gate = gate_on(r, wall)  # and restarts
            assert gate.attempt("wrong-pin") is False
        assert gate.failures == 10 and gate.locked_for_s() == 900.0
        assert stored(db) == (10, wall.t + 900.0)
        wall.t += 100.0
        again = gate_on(r, wall, mono=5.0)
        assert again.locked_for_s() == pytest.approx(800.0)
        assert again.attempt(PIN) is False and stored(db) == (10, wall.t + 800.0)


def test_no_answer_is_given_when_the_count_cannot_be_saved(db: Path) -> None:
    """A store that fails to save: `attempt` raises instead of answering, and the gate in
    memory is still at least as strict as the count would have been."""
    with Records(db) as r:

        class Failing:
            def load_lockout(self) -> LockoutState:
                return r.load_lockout()

            def save_lockout(self, state: LockoutState) -> None:
                raise sqlite3.OperationalError("database is locked")

        mono = Clock(0.0)
        gate = PinGate(r.get_credential(), clock=mono, store=Failing(), verify=cheap,
                       wall_clock=Clock(T0))
        for _ in range(5):
            with pytest.raises(sqlite3.OperationalError):
                gate.attempt("wrong-pin")
        assert gate.failures == 5 and gate.locked_for_s() == 30.0
        assert gate.attempt(PIN) is False  # locked: refused without a save
        mono.t += 30.0
        with pytest.raises(sqlite3.OperationalError):  # right, but not saved: no "yes"
            gate.attempt(PIN)
        assert gate.failures == 5


# -- the wall clock set back or forward ---------------------------------------------------
def test_a_wall_clock_set_back_keeps_one_full_lock_and_never_clears_it(db: Path) -> None:
    with Records(db) as r:
        gate = gate_on(r, T0)
        for _ in range(5):
            gate.attempt("wrong-pin")
        assert stored(db) == (5, T0 + 30.0)
        # restarted with the clock an hour back: the stored end is 3630 s away, which no
        # 30 s lock can be; one full lock from now, saved (a second restart keeps it)
        back = T0 - 3600.0
        g2 = gate_on(r, back)
        assert g2.locked_for_s() == 30.0
        assert stored(db) == (5, back + 30.0)
        assert g2.attempt(PIN) is False
        g3 = gate_on(r, back + 10.0)
        assert g3.locked_for_s() == pytest.approx(20.0)
        # a stored end that is not a finite time is a full lock too, never none
        r.conn.execute("UPDATE pin_lockout SET locked_until = 9e999")  # +inf
        g4 = gate_on(r, T0)
        assert g4.locked_for_s() == 30.0 and stored(db) == (5, T0 + 30.0)


def test_a_wall_clock_set_forward_ends_the_lock_but_keeps_the_count(db: Path) -> None:
    with Records(db) as r:
        gate = gate_on(r, T0)
        for _ in range(5):
            gate.attempt("wrong-pin")
        ahead = gate_on(r, T0 + 3600.0)
        assert ahead.locked_for_s() == 0.0 and ahead.failures == 5
        assert ahead.attempt("wrong-pin") is False
        assert ahead.locked_for_s() == 60.0  # the 6th failure: the doubled lock


def test_within_one_process_the_lock_runs_on_the_monotonic_clock(db: Path) -> None:
    with Records(db) as r:
        mono, wall = Clock(100.0), Clock(T0)
        gate = PinGate(r.get_credential(), clock=mono, store=r, verify=cheap,
                       wall_clock=wall)
        for _ in range(5):
            gate.attempt("wrong-pin")
        wall.t -= 86_400.0  # the system clock set a day back while the program runs
        mono.t += 29.0
        assert gate.locked_for_s() == pytest.approx(1.0)
        mono.t += 1.0
        assert gate.attempt(PIN) is True and stored(db) == (0, None)


def test_a_second_gate_on_the_same_records_takes_over_the_count(db: Path) -> None:
    """Two windows on one database: a failure in one counts in the other."""
    with Records(db) as r1, Records(db) as r2:
        g1 = gate_on(r1, T0)
        g2 = gate_on(r2, T0)
        for _ in range(3):
            g1.attempt("wrong-pin")
        for _ in range(2):
            g2.attempt("wrong-pin")
        assert g2.failures == 5 and g2.locked_for_s() == 30.0
        assert g1.attempt(PIN) is False and g1.locked_for_s() == 30.0


# -- the recovery code -------------------------------------------------------------------
def test_recovery_codes_are_80_bits_of_an_unambiguous_alphabet(monkeypatch) -> None:
    assert len(RECOVERY_ALPHABET) == 32 and len(set(RECOVERY_ALPHABET)) == 32
    assert not set("ILOU") & set(RECOVERY_ALPHABET)  # no 0/O or 1/I/L look-alikes
    assert RECOVERY_CODE_BITS == 80 == 16 * math.log2(len(RECOVERY_ALPHABET))
    codes = [new_recovery_code() for _ in range(500)]
    pattern = re.compile(f"[{RECOVERY_ALPHABET}]{{4}}(-[{RECOVERY_ALPHABET}]{{4}}){{3}}")
    assert all(pattern.fullmatch(c) for c in codes)
    assert len(set(codes)) == 500
    assert set("".join(codes).replace("-", "")) == set(RECOVERY_ALPHABET)
    drawn = []  # every symbol comes from the `secrets` module's CSPRNG

    def choice(seq):
        drawn.append(seq)
        return seq[0]

    monkeypatch.setattr(auth.secrets, "choice", choice)
    assert new_recovery_code() == "0000-0000-0000-0000" and len(drawn) == 16


def test_a_typed_recovery_code_is_read_as_written_on_paper() -> None:
    code = "7KQM-9XD2-ABCD-1Z0P"
    canonical = "7KQM9XD2ABCD1Z0P"
    for typed in (code, code.lower(), canonical, " 7kqm 9xd2 abcd 1z0p ",
                  "7KQM-9XD2-ABCD-IZOP", "7KQM-9XD2-ABCD-lzoP"):  # I/l read as 1, O as 0
        assert normalise_recovery_code(typed) == canonical, typed
    for bad in ("", "7KQM-9XD2-ABCD", "7KQM-9XD2-ABCD-1Z0P-1", "7KQM-9XD2-ABCD-1Z0U",
                "7KQM-9XD2-ABCD-1Z0!"):
        with pytest.raises(RecoveryCodeFormatError) as e:
            normalise_recovery_code(bad)
        if len(bad) > 3:
            assert bad not in str(e.value)  # the message never repeats what was typed
    record = hash_recovery_code(code)
    assert record.startswith("scrypt$n=16384,r=8,p=1$")  # the PIN's record format
    assert verify_recovery_code(" 7kqm 9xd2 abcd 1zop", record) is True
    assert verify_recovery_code("7KQM-9XD2-ABCD-1Z0Q", record) is False
    assert verify_recovery_code("short", record) is False


def test_the_recovery_code_sets_a_new_pin_once_and_only_once(db: Path) -> None:
    code = new_recovery_code()
    with Records(db) as r:
        r.set_credential(r.get_credential(), hash_recovery_code(code))
        old_pin, used = r.get_credential(), r.get_recovery()
        gate = gate_on(r, T0)
        gate.attempt("wrong-pin")
        assert gate.attempt_recovery(code, used) is True and stored(db) == (0, None)
        new_code = new_recovery_code()
        new_pin, new_recovery = hash_pin(NEW_PIN), hash_recovery_code(new_code)
        r.replace_credential_after_recovery(new_pin, new_recovery, used)
        assert verify_pin(NEW_PIN, r.get_credential())
        assert not verify_pin(PIN, r.get_credential())
        # the used code never works again: checked, refused and counted as a failure
        gate = gate_on(r, T0)
        assert gate.attempt_recovery(code, r.get_recovery()) is False
        assert stored(db) == (1, None)
        # nor can the accepted code set a PIN a second time (e.g. from another window)
        before = (r.get_credential(), r.get_recovery())
        with pytest.raises(ValueError, match="already used"):
            r.replace_credential_after_recovery(old_pin, used, used)  # back to the old
        assert (r.get_credential(), r.get_recovery()) == before  # nothing written
        assert gate.attempt_recovery(new_code, r.get_recovery()) is True


def test_the_recovery_code_is_never_stored_in_clear(tmp_path: Path) -> None:
    path = tmp_path / "records.sqlite3"
    codes = [new_recovery_code() for _ in range(2)]
    with Records(path) as r:
        r.set_credential(hash_pin(PIN), hash_recovery_code(codes[0]))
        r.replace_credential_after_recovery(hash_pin(NEW_PIN), hash_recovery_code(codes[1]),
                                            r.get_recovery())
        recovery = r.get_recovery()
        assert verify_recovery_code(codes[1], recovery)
        files = [p for p in (path, Path(f"{path}-wal"), Path(f"{path}-shm")) if p.exists()]
        raw = b"".join(p.read_bytes() for p in files)
        assert recovery.encode() in raw  # the scan does see what is stored
    for code in codes:
        for form in (code, code.replace("-", ""), code.lower(), code.replace("-", "").lower()):
            for enc in ("ascii", "utf-16-le", "utf-16-be"):
                assert form.encode(enc) not in raw, (form, enc)


def test_wrong_recovery_codes_count_towards_the_lockout(db: Path, monkeypatch) -> None:
    code = new_recovery_code()
    with Records(db) as r:
        r.set_credential(r.get_credential(), hash_recovery_code(code))
        rec = r.get_recovery()
        gate = gate_on(r, T0)  # the codes are checked by scrypt, the PINs cheaply
        for _ in range(2):
            assert gate.attempt("wrong-pin") is False
        for _ in range(3):  # well-formed but wrong codes: failures like wrong PINs
            assert gate.attempt_recovery("AAAA-BBBB-CCCC-DDDD", rec) is False
        assert gate.failures == 5 and gate.locked_for_s() == 30.0
        assert stored(db) == (5, T0 + 30.0)
        calls = []
        real = auth.hashlib.scrypt
        monkeypatch.setattr(auth.hashlib, "scrypt", lambda *a, **k: calls.append(1)
                            or real(*a, **k))
        assert gate.attempt_recovery(code, rec) is False  # the right code, while locked
        assert gate.attempt(PIN) is False
        assert calls == []  # nothing was even checked
        restarted = gate_on(r, T0 + 1.0)
        assert restarted.attempt_recovery(code, rec) is False
        assert restarted.locked_for_s() == pytest.approx(29.0)
        # no recovery record to check against: a failure too, never a pass
        late = gate_on(r, T0 + 31.0)
        assert late.attempt_recovery(code, None) is False and late.locked_for_s() == 60.0


# -- the schema ---------------------------------------------------------------------------
def test_a_version_4_database_gets_the_lockout_and_keeps_its_pin(tmp_path: Path,
                                                                 pin_record: str) -> None:
    path = tmp_path / "v4.sqlite3"
    conn = sqlite3.connect(path, isolation_level=None)
    for version in (1, 2, 3, 4):
        apply_migration(conn, version)
    conn.execute("INSERT INTO credential (id, record, updated_at) VALUES (1, ?, ?)",
                 (pin_record, "2026-01-01T00:00:00+00:00"))
    conn.close()
    with Records(path) as r:
        assert r.schema_version() == len(MIGRATIONS) >= 5
        applied = [v for (v,) in r.conn.execute("SELECT version FROM schema_version "
                                                "ORDER BY version")]
        assert applied == list(range(1, len(MIGRATIONS) + 1))
        assert r.get_credential() == pin_record and r.get_recovery() is None
        assert r.load_lockout() == LockoutState(0, None)
        for bad in ("INSERT INTO pin_lockout VALUES (1, -1, NULL, 'now')",
                    "INSERT INTO pin_lockout VALUES (1, 'five', NULL, 'now')",
                    "INSERT INTO pin_lockout VALUES (1, 5, 'soon', 'now')",
                    "INSERT INTO pin_lockout VALUES (2, 5, NULL, 'now')"):
            with pytest.raises(sqlite3.IntegrityError, match="CHECK"):
                r.conn.execute(bad)
        code = new_recovery_code()
        r.set_recovery(hash_recovery_code(code))  # the first code of an old database
        assert verify_recovery_code(code, r.get_recovery())
        assert r.get_credential() == pin_record


def test_the_records_refuse_bad_lockout_and_recovery_values(tmp_path: Path) -> None:
    with Records(tmp_path / "r.sqlite3") as r:
        with pytest.raises(ValueError, match="no therapist credential"):
            r.set_recovery(hash_recovery_code(new_recovery_code()))
        with pytest.raises(ValueError):  # a plain code can never be stored
            r.set_credential(hash_pin(PIN), "7KQM-9XD2-ABCD-1Z0P")
        assert r.get_credential() is None
        for bad in (-1, True, 2.5, "3"):
            with pytest.raises(ValueError, match="failures"):
                LockoutState(bad)
        with pytest.raises(ValueError, match="finite"):
            r.save_lockout(LockoutState(5, math.inf))
        with pytest.raises(ValueError, match="LockoutState"):
            r.save_lockout((5, T0))
        assert r.load_lockout() == LockoutState()
        r.save_lockout(LockoutState(7, T0 + 120.0))
        assert r.load_lockout() == LockoutState(7, T0 + 120.0)
        # a row damaged past the table's checks (hand-edited file) is refused by name
        r.conn.execute("PRAGMA ignore_check_constraints = ON")
        r.conn.execute("UPDATE pin_lockout SET failures = -3")
        with pytest.raises(RecordsError, match="PIN lockout row is damaged"):
            r.load_lockout()
