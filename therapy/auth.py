"""Therapist access: PIN/password hashing with scrypt, and a lockout gate.

Key derivation (``hashlib.scrypt``, RFC 7914), parameters of every new record:

- ``n = 2**14`` (16384, CPU/memory cost), ``r = 8`` (block size), ``p = 1`` (parallelism),
  ``dklen = 32`` bytes: 128·n·r = 16 MiB of memory and roughly 50 ms per hash;
- a fresh 16-byte random salt from ``secrets.token_bytes(16)`` for every record;
- the secret is the PIN/password normalised to Unicode NFC and encoded as UTF-8.

The credential is stored ONLY as a self-describing record string::

    scrypt$n=16384,r=8,p=1$<salt, standard base64>$<hash, standard base64>

Parsing is strict: exactly four ``$``-separated fields, the ``scrypt`` tag, canonical
decimal parameters in that order, canonical padded base64, a 16-byte salt and a 32-byte
hash. Parameters weaker than the minimum above (n < 2**14, r < 8) or costlier than the
limits (n a power of two ≤ 2**18, 128·n·r ≤ 256 MiB, p ≤ 4) are refused, so a tampered
record can neither downgrade the hash nor be used to exhaust memory. A malformed or
tampered record raises :class:`InvalidCredentialRecord` - it is never a pass. Verification
recomputes scrypt with the record's own parameters and salt and compares the digests with
``hmac.compare_digest`` (constant time).

Credential policy: at least 6 characters (after NFC normalisation), not all whitespace.
The PIN itself is never stored, logged or included in an exception message.

Lockout (:class:`PinGate`), with ``k`` consecutive failed attempts:

- k = 1 … 4: no delay;
- k ≥ 5: locked for ``min(30 s · 2**(k - 5), 15 min)``, i.e. 30 s, 60 s, 120 s, 240 s,
  480 s, then 900 s for every further failure;
- while locked, :meth:`PinGate.attempt` returns ``False`` without checking the PIN; such
  refused attempts neither count as failures nor reset anything;
- a successful attempt (only possible while not locked) resets the counter to zero.

Persistence (issue 13, "The PIN lockout survives a restart"): given a ``store`` (the
:class:`LockoutStore` protocol: ``load_lockout()`` / ``save_lockout(state)``, implemented
by ``therapy.records.Records``; this module never touches SQLite), the gate keeps its
:class:`LockoutState` there - the failure count and the wall-clock time the lock ends -
and saves it BEFORE :meth:`PinGate.attempt` returns, so killing the process right after a
wrong attempt keeps the count. A save that fails raises (the caller shows the error);
the in-memory count is raised first, so the gate is never less strict than the store.
Two clocks, both injectable:

- ``clock`` (monotonic, ``time.monotonic``) times a lock inside one process, so setting
  the system clock while the program runs changes nothing;
- ``wall_clock`` (UTC epoch seconds, ``time.time``) is what is stored, because a restart
  loses the monotonic clock. When the stored state is loaded (at construction, and again
  before every attempt if another gate on the same store changed it), the remaining time
  is ``locked_until - wall_clock()``. A remaining time longer than the lock's own
  scheduled length (at most 15 min) can only come from a wall clock set back (or a
  stored time that is not finite): it is clamped to the full scheduled length from now
  and that clamped end is saved - never cleared, never longer than one full lock. A wall
  clock set FORWARD across a restart shortens the current lock (there is no trusted
  clock to tell); the failure count is kept, so the next wrong attempt locks again for
  the doubled time.

Without a store the state is in memory only (as before issue 13).

Recovery codes (a clinic's way back in when the PIN is forgotten): :func:`new_recovery_code`
draws 16 symbols with :mod:`secrets` from Crockford's base-32 alphabet
(``0-9 A-Z`` without ``I L O U``: no 0/O or 1/I/L confusion, 5 bits each, 80 bits in all),
shown as four groups of four (``7K2M-Q9XD-...``). It is stored only as an scrypt record
of the same format as the PIN (:func:`hash_recovery_code`), is typed back in any case,
with or without the dashes and spaces (O is read as 0, I and L as 1), and is checked
through the same gate (:meth:`PinGate.attempt_recovery`): a wrong code is a failure like
a wrong PIN, and no code is checked while the gate is locked. A string that cannot be a
recovery code (wrong length, a symbol outside the alphabet) raises
:class:`RecoveryCodeFormatError` from :func:`normalise_recovery_code` and is refused by
the menu before the gate - it is not a guess, so it costs no attempt. The code is never
stored, logged or included in an exception message.

First start: :func:`needs_setup` is ``True`` only when there is no record
yet - a present but corrupted record raises instead, so corrupting the stored credential
can never re-open the "create a credential" path.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import math
import re
import secrets
import time
import unicodedata
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

__all__ = [
    "InvalidCredentialRecord",
    "BASE_DELAY_S",
    "LockoutState",
    "LockoutStore",
    "MAX_DELAY_S",
    "MAX_FAILURES",
    "MIN_PIN_LENGTH",
    "PinGate",
    "PinPolicyError",
    "RECOVERY_ALPHABET",
    "RECOVERY_CODE_BITS",
    "RECOVERY_GROUPS",
    "RECOVERY_GROUP_LEN",
    "RecoveryCodeFormatError",
    "SCRYPT_DKLEN",
    "SCRYPT_N",
    "SCRYPT_P",
    "SCRYPT_R",
    "SALT_BYTES",
    "ScryptRecord",
    "check_pin_policy",
    "hash_pin",
    "hash_recovery_code",
    "lock_delay_s",
    "needs_setup",
    "new_recovery_code",
    "normalise_recovery_code",
    "parse_record",
    "verify_pin",
    "verify_recovery_code",
]

SCRYPT_N = 2**14
SCRYPT_R = 8
SCRYPT_P = 1
SCRYPT_DKLEN = 32
SALT_BYTES = 16
MIN_PIN_LENGTH = 6

_MIN_N = 2**14
_MAX_N = 2**18
_MIN_R = 8
_MAX_R = 32
_MAX_P = 4
_MAX_MEM_BYTES = 2**28  # 256 MiB for the 128·n·r working set
_MAX_RECORD_CHARS = 256
_TAG = "scrypt"
_PARAMS_RE = re.compile(r"n=([1-9][0-9]{0,9}),r=([1-9][0-9]{0,3}),p=([1-9][0-9]{0,3})")

MAX_FAILURES = 5
BASE_DELAY_S = 30.0
MAX_DELAY_S = 15 * 60.0

#: Crockford's base 32: digits and capitals without I, L, O and U (5 bits a symbol)
RECOVERY_ALPHABET = "0123456789ABCDEFGHJKMNPQRSTVWXYZ"
RECOVERY_GROUPS = 4
RECOVERY_GROUP_LEN = 4
_RECOVERY_LEN = RECOVERY_GROUPS * RECOVERY_GROUP_LEN
#: log2(32**16) = 80 bits of entropy per recovery code
RECOVERY_CODE_BITS = _RECOVERY_LEN * (len(RECOVERY_ALPHABET).bit_length() - 1)
#: what a person may type for a look-alike symbol (Crockford's decoding rules)
_RECOVERY_ALIASES = str.maketrans({"O": "0", "I": "1", "L": "1"})


class PinPolicyError(ValueError):
    """A new PIN/password does not meet the credential policy."""


class InvalidCredentialRecord(ValueError):
    """A stored credential record is malformed, tampered with or uses refused parameters."""


class RecoveryCodeFormatError(ValueError):
    """A typed string cannot be a recovery code (length or symbols); names no secret."""


@dataclass(frozen=True, slots=True)
class LockoutState:
    """What the lockout keeps across a restart.

    ``failures``: consecutive failed attempts since the last success (>= 0);
    ``locked_until_s``: when the current lock ends, in UTC epoch seconds of the wall
    clock (``time.time``), or None when no lock was started.
    """

    failures: int = 0
    locked_until_s: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.failures, bool) or not isinstance(self.failures, int) \
                or self.failures < 0:
            raise ValueError(f"lockout failures must be an integer >= 0, got "
                             f"{self.failures!r}")
        if self.locked_until_s is not None and (
                isinstance(self.locked_until_s, bool)
                or not isinstance(self.locked_until_s, int | float)):
            raise ValueError(f"lockout locked_until_s must be a number of UTC epoch seconds "
                             f"or None, got {self.locked_until_s!r}")


class LockoutStore(Protocol):
    """Where a :class:`PinGate` keeps its :class:`LockoutState` (``therapy.records``).

    ``save_lockout`` must have made the state durable (committed) when it returns.
    """

    def load_lockout(self) -> LockoutState: ...

    def save_lockout(self, state: LockoutState) -> None: ...


@dataclass(frozen=True, slots=True)
class ScryptRecord:
    """A parsed credential record (salt and hash as raw bytes)."""

    n: int
    r: int
    p: int
    salt: bytes
    digest: bytes

    def encode(self) -> str:
        """Serialise to ``scrypt$n=…,r=…,p=…$<salt b64>$<hash b64>``."""
        salt = base64.b64encode(self.salt).decode("ascii")
        digest = base64.b64encode(self.digest).decode("ascii")
        return f"{_TAG}$n={self.n},r={self.r},p={self.p}${salt}${digest}"


def _normalise(pin: str) -> bytes:
    if not isinstance(pin, str):
        raise TypeError("the PIN/password must be a str")
    return unicodedata.normalize("NFC", pin).encode("utf-8")


def _check_params(n: int, r: int, p: int) -> None:
    if n < _MIN_N or n > _MAX_N or n & (n - 1):
        raise InvalidCredentialRecord(
            f"scrypt n must be a power of two in [{_MIN_N}, {_MAX_N}], got {n}"
        )
    if not _MIN_R <= r <= _MAX_R:
        raise InvalidCredentialRecord(f"scrypt r must be in [{_MIN_R}, {_MAX_R}], got {r}")
    if not 1 <= p <= _MAX_P:
        raise InvalidCredentialRecord(f"scrypt p must be in [1, {_MAX_P}], got {p}")
    if 128 * n * r > _MAX_MEM_BYTES:
        raise InvalidCredentialRecord("scrypt parameters exceed the memory limit")


def _b64(field: str, what: str, size: int) -> bytes:
    try:
        raw = base64.b64decode(field.encode("ascii"), validate=True)
    except (UnicodeEncodeError, binascii.Error, ValueError):
        raise InvalidCredentialRecord(f"credential record: {what} is not valid base64") from None
    if base64.b64encode(raw).decode("ascii") != field:
        raise InvalidCredentialRecord(f"credential record: {what} is not canonical base64")
    if len(raw) != size:
        raise InvalidCredentialRecord(
            f"credential record: {what} must be {size} bytes, got {len(raw)}"
        )
    return raw


def _scrypt(secret: bytes, salt: bytes, n: int, r: int, p: int) -> bytes:
    maxmem = 128 * r * (n + p + 2) + 2**20
    return hashlib.scrypt(secret, salt=salt, n=n, r=r, p=p, dklen=SCRYPT_DKLEN, maxmem=maxmem)


def check_pin_policy(pin: str) -> None:
    """Raise :class:`PinPolicyError` unless ``pin`` is an acceptable new credential."""
    if not isinstance(pin, str):
        raise TypeError("the PIN/password must be a str")
    normalised = unicodedata.normalize("NFC", pin)
    if len(normalised) < MIN_PIN_LENGTH:
        raise PinPolicyError(f"the PIN/password must be at least {MIN_PIN_LENGTH} characters long")
    if not normalised.strip():
        raise PinPolicyError("the PIN/password must not consist only of whitespace")


def parse_record(record: str) -> ScryptRecord:
    """Parse and validate a stored record; raise :class:`InvalidCredentialRecord` if bad."""
    if not isinstance(record, str):
        raise InvalidCredentialRecord("credential record must be a str")
    if len(record) > _MAX_RECORD_CHARS:
        raise InvalidCredentialRecord("credential record is too long")
    fields = record.split("$")
    if len(fields) != 4:
        raise InvalidCredentialRecord("credential record must have 4 '$'-separated fields")
    tag, params, salt_b64, digest_b64 = fields
    if tag != _TAG:
        raise InvalidCredentialRecord("credential record is not an scrypt record")
    match = _PARAMS_RE.fullmatch(params)
    if match is None:
        raise InvalidCredentialRecord("credential record: malformed parameters")
    n, r, p = (int(g) for g in match.groups())
    _check_params(n, r, p)
    salt = _b64(salt_b64, "salt", SALT_BYTES)
    digest = _b64(digest_b64, "hash", SCRYPT_DKLEN)
    return ScryptRecord(n=n, r=r, p=p, salt=salt, digest=digest)


def _hash_secret(secret: bytes) -> str:
    salt = secrets.token_bytes(SALT_BYTES)
    digest = _scrypt(secret, salt, SCRYPT_N, SCRYPT_R, SCRYPT_P)
    return ScryptRecord(SCRYPT_N, SCRYPT_R, SCRYPT_P, salt, digest).encode()


def hash_pin(pin: str) -> str:
    """Hash a new PIN/password into a record string (policy-checked, fresh random salt)."""
    check_pin_policy(pin)
    return _hash_secret(_normalise(pin))


def verify_pin(pin: str, record: str) -> bool:
    """Whether ``pin`` matches ``record`` (constant-time compare).

    Raises :class:`InvalidCredentialRecord` for a malformed or tampered record (never a
    pass) and ``TypeError`` for a non-str pin. A well-formed record whose hash or salt was
    altered simply does not match.
    """
    parsed = parse_record(record)
    candidate = _scrypt(_normalise(pin), parsed.salt, parsed.n, parsed.r, parsed.p)
    return hmac.compare_digest(candidate, parsed.digest)


def new_recovery_code() -> str:
    """A fresh one-time recovery code, ``XXXX-XXXX-XXXX-XXXX`` (80 bits from ``secrets``)."""
    symbols = "".join(secrets.choice(RECOVERY_ALPHABET) for _ in range(_RECOVERY_LEN))
    return "-".join(symbols[i:i + RECOVERY_GROUP_LEN]
                    for i in range(0, _RECOVERY_LEN, RECOVERY_GROUP_LEN))


def normalise_recovery_code(code: str) -> str:
    """The canonical 16 symbols of a typed recovery code: any case, dashes and white space
    ignored, O read as 0 and I, L as 1. Raises :class:`RecoveryCodeFormatError` for a
    string that cannot be a code (the message never repeats what was typed)."""
    if not isinstance(code, str):
        raise TypeError("the recovery code must be a str")
    canonical = "".join(c for c in code.upper() if c != "-" and not c.isspace())
    canonical = canonical.translate(_RECOVERY_ALIASES)
    if len(canonical) != _RECOVERY_LEN:
        raise RecoveryCodeFormatError(
            f"a recovery code has {_RECOVERY_LEN} letters and digits ({RECOVERY_GROUPS} "
            f"groups of {RECOVERY_GROUP_LEN}), {len(canonical)} were typed")
    if any(c not in RECOVERY_ALPHABET for c in canonical):
        raise RecoveryCodeFormatError(
            "a recovery code has only the letters A-Z without U and the digits 0-9")
    return canonical


def hash_recovery_code(code: str) -> str:
    """The scrypt record of a recovery code (its canonical form; fresh random salt)."""
    return _hash_secret(normalise_recovery_code(code).encode("ascii"))


def verify_recovery_code(code: str, record: str) -> bool:
    """Whether ``code`` is the recovery code of ``record`` (constant-time compare).

    A string that cannot be a recovery code is simply ``False``; a malformed or tampered
    record raises :class:`InvalidCredentialRecord` (never a pass).
    """
    parsed = parse_record(record)
    try:
        canonical = normalise_recovery_code(code)
    except RecoveryCodeFormatError:
        return False
    candidate = _scrypt(canonical.encode("ascii"), parsed.salt, parsed.n, parsed.r,
                        parsed.p)
    return hmac.compare_digest(candidate, parsed.digest)


def needs_setup(record: str | None) -> bool:
    """``True`` when no therapist credential exists yet (first start).

    ``None`` or an empty string means "not set up". A non-empty record must parse; a
    corrupted one raises :class:`InvalidCredentialRecord` rather than re-opening setup.
    """
    if record is None or record == "":
        return True
    parse_record(record)
    return False


def lock_delay_s(
    failures: int,
    *,
    max_failures: int = MAX_FAILURES,
    base_delay_s: float = BASE_DELAY_S,
    max_delay_s: float = MAX_DELAY_S,
) -> float:
    """The lock duration after ``failures`` consecutive failures (0 below the threshold)."""
    if failures < max_failures:
        return 0.0
    exponent = min(failures - max_failures, 62)  # 2**62 · 30 s is far above any cap
    return float(min(base_delay_s * 2**exponent, max_delay_s))


class PinGate:
    """Lockout wrapper around :func:`verify_pin` and :func:`verify_recovery_code`; see the
    module docstring for the schedule, the persistence and the clocks.

    ``clock`` returns monotonic seconds, ``wall_clock`` UTC epoch seconds (used only with a
    ``store``). ``verify`` / ``verify_recovery`` are injectable for tests. Not thread-safe
    (the menu calls it from the UI thread only).
    """

    def __init__(
        self,
        record: str,
        clock: Callable[[], float] = time.monotonic,
        *,
        verify: Callable[[str, str], bool] = verify_pin,
        store: LockoutStore | None = None,
        wall_clock: Callable[[], float] = time.time,
        verify_recovery: Callable[[str, str], bool] = verify_recovery_code,
    ) -> None:
        parse_record(record)  # fail early on a bad record
        self._record = record
        self._clock = clock
        self._wall = wall_clock
        self._verify = verify
        self._verify_recovery = verify_recovery
        self._store = store
        self._failures = 0
        self._locked_until: float | None = None
        self._lock_len = 0.0
        #: the state the store held when last loaded or saved by this gate
        self._known: LockoutState | None = None
        self.refresh()

    @property
    def failures(self) -> int:
        """Consecutive failed attempts since the last success."""
        return self._failures

    def refresh(self) -> None:
        """Take over the store's state if it changed since this gate last saw it (another
        gate or process on the same records); nothing without a store."""
        if self._store is None:
            return
        state = self._store.load_lockout()
        if state != self._known:
            self._adopt(state)

    def _adopt(self, state: LockoutState) -> None:
        """Set the in-memory lock from a stored state (wall clock -> monotonic clock)."""
        self._failures = state.failures
        self._known = state
        self._locked_until, self._lock_len = None, 0.0
        lock_len = lock_delay_s(state.failures)
        if lock_len <= 0.0 or state.locked_until_s is None:
            return
        wall_now = self._wall()
        remaining = float(state.locked_until_s) - wall_now
        if not math.isfinite(remaining) or remaining > lock_len:
            # the wall clock was set back (or the stored end is not finite): one full
            # scheduled lock from now, saved so that a later restart keeps it
            remaining = lock_len
            clamped = LockoutState(state.failures, wall_now + lock_len)
            self._save(clamped)
        if remaining > 0.0:
            self._lock_len = lock_len
            self._locked_until = self._clock() + remaining

    def _save(self, state: LockoutState) -> None:
        if self._store is not None:
            self._store.save_lockout(state)
            self._known = state

    def locked_for_s(self) -> float:
        """Seconds left in the current lock (0.0 when not locked).

        Clamped to the lock's own length, so a clock that steps backwards cannot extend it
        beyond its schedule.
        """
        if self._locked_until is None:
            return 0.0
        remaining = self._locked_until - self._clock()
        if remaining <= 0.0:
            return 0.0
        return min(remaining, self._lock_len)

    def attempt(self, pin: str) -> bool:
        """Try ``pin``. ``False`` while locked (the PIN is not checked), else the result;
        the new state is in the store before this returns."""
        return self._attempt(lambda: self._verify(pin, self._record))

    def attempt_recovery(self, code: str, recovery_record: str | None) -> bool:
        """Try a recovery code against ``recovery_record`` through the same lockout: a
        wrong code (or no record to check it against) is a failure like a wrong PIN, and
        nothing is checked while locked. ``True`` resets the count like a right PIN."""
        if recovery_record is not None:
            parse_record(recovery_record)  # a bad stored record raises, never counts
        return self._attempt(lambda: recovery_record is not None
                             and self._verify_recovery(code, recovery_record))

    def _attempt(self, check: Callable[[], bool]) -> bool:
        self.refresh()
        if self.locked_for_s() > 0.0:
            return False
        if check():
            self._save(LockoutState(0, None))  # durable before the answer
            self._failures = 0
            self._locked_until = None
            self._lock_len = 0.0
            return True
        self._failures += 1  # in memory first: never less strict than the store
        delay = lock_delay_s(self._failures)
        until_s = None
        if delay > 0.0:
            self._lock_len = delay
            self._locked_until = self._clock() + delay
            until_s = self._wall() + delay
        self._save(LockoutState(self._failures, until_s))  # durable before the answer
        return False

    def __repr__(self) -> str:
        return f"PinGate(failures={self._failures}, locked_for_s={self.locked_for_s():.1f})"
