"""Records files that are not what they should be (issue 13, section 1): a text file,
random bytes, another program's SQLite database, a truncated, a damaged, a newer and a
read-only records database are each refused by ``Records`` with one line naming the file
and the problem, probed without changing a byte of the file or leaving a -wal, -shm or
-journal file beside it; a read-only file is opened read-only for a reader that asks.

``bad_files(directory)`` makes one file of each kind (the CLI and window tests use it)."""

from __future__ import annotations

import hashlib
import random
import sqlite3
import stat
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from therapy.records import MIGRATIONS, Records, RecordsError

from .test_records import samples, trial

PID = "P-1"
#: the problem each kind of file is refused for (a fragment of the one-line message)
PROBLEMS = {
    "text": "is not an SQLite database",
    "random": "is not an SQLite database",
    "foreign": "is an SQLite database of another application",
    "truncated": "is damaged or truncated",
    "damaged": "is damaged",
    "newer": f"has schema version {len(MIGRATIONS) + 1}, newer than this program's "
             f"{len(MIGRATIONS)}",
    "readonly": "is read-only (file mode 0444): a read-only records database cannot record",
    "readonly_dir": "is read-only (its directory",
}
KINDS = tuple(PROBLEMS)
#: kinds a reader (report, export: ``readonly_ok``) opens anyway
READABLE = ("readonly", "readonly_dir")


def make_records(path: Path, sessions: int = 3) -> Path:
    """A real records database: a patient, `sessions` game sessions of 4 trials with
    2 s of 60 Hz hand-path samples each, and their events."""
    with Records(path) as r:
        r.add_patient(PID, "Ada")
        for s in range(sessions):
            sid = r.start_session(PID, "rehab3d", "game",
                                  {"game": "shelves", "level": 1, "assist": "off"})
            for i in range(4):
                r.record_trial(sid, trial(i), samples(seed=10 * s + i))
            r.record_events(sid, [{"t": 1.0 + i, "type": "trial_end", "detail": f"t{i}"}
                                  for i in range(4)])
            r.end_session(sid)
    return path


def page_size(path: Path) -> int:
    conn = sqlite3.connect(f"{path.absolute().as_uri()}?mode=ro&immutable=1", uri=True)
    try:
        return int(conn.execute("PRAGMA page_size").fetchone()[0])
    finally:
        conn.close()


def integrity(path: Path, pragma: str = "integrity_check") -> list[str]:
    """SQLite's own verdict on a file, read without a byte written or a file created."""
    conn = sqlite3.connect(f"{path.absolute().as_uri()}?mode=ro&immutable=1", uri=True)
    try:
        return [str(r[0]) for r in conn.execute(f"PRAGMA {pragma}")]
    except sqlite3.DatabaseError as e:
        return [f"error: {e}"]
    finally:
        conn.close()


def damage_interior_page(path: Path) -> None:
    """Overwrite the page in the middle of the file (its b-tree page header and cell
    pointers) with 0xFF: a torn or overwritten page, as storage damage leaves it."""
    size, ps = path.stat().st_size, page_size(path)
    page = size // ps // 2
    with open(path, "r+b") as f:
        f.seek(page * ps)
        f.write(b"\xff" * 512)


def bad_files(directory: Path) -> dict[str, Path]:
    """One file of each of `KINDS` in `directory` (the read-only directory one in a
    subdirectory of mode 0555; `writable_again` undoes the modes for clean-up)."""
    directory.mkdir(parents=True, exist_ok=True)
    good = make_records(directory / "good.sqlite3")
    out: dict[str, Path] = {}
    out["text"] = directory / "text.sqlite3"
    out["text"].write_text("patient,trial,score\nP-1,1,10\n", encoding="utf-8")
    out["random"] = directory / "random.sqlite3"
    out["random"].write_bytes(random.Random(13).randbytes(3 * 4096))
    out["foreign"] = directory / "foreign.sqlite3"
    conn = sqlite3.connect(out["foreign"])
    conn.execute("CREATE TABLE contacts (name TEXT, phone TEXT)")
    conn.execute("INSERT INTO contacts VALUES ('a', '1')")
    conn.commit()
    conn.close()
    data = good.read_bytes()
    out["truncated"] = directory / "truncated.sqlite3"
    out["truncated"].write_bytes(data[: len(data) // 2 + 100])
    out["damaged"] = directory / "damaged.sqlite3"
    out["damaged"].write_bytes(data)
    damage_interior_page(out["damaged"])
    out["newer"] = directory / "newer.sqlite3"
    out["newer"].write_bytes(data)
    conn = sqlite3.connect(out["newer"])
    conn.execute(f"PRAGMA user_version = {len(MIGRATIONS) + 1}")
    conn.close()
    out["readonly"] = directory / "readonly.sqlite3"
    out["readonly"].write_bytes(data)
    out["readonly"].chmod(0o444)
    sub = directory / "readonly_dir"
    sub.mkdir()
    out["readonly_dir"] = sub / "records.sqlite3"
    out["readonly_dir"].write_bytes(data)
    sub.chmod(0o555)
    good.unlink()
    return out


def writable_again(directory: Path) -> None:
    for p in directory.rglob("*"):
        if p.is_dir():
            p.chmod(0o755)


def snapshot(directory: Path) -> dict[str, str]:
    """Every file under `directory` (names relative to it) and its sha256."""
    return {str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(directory.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Path]]:
    """Made once: every test checks that it leaves them as they were."""
    root = tmp_path_factory.mktemp("bad")
    made = bad_files(root)
    yield made
    writable_again(root)


def test_the_bad_files_are_what_they_claim(files: dict[str, Path]) -> None:
    """Preconditions, by SQLite's own checks: the damaged file fails integrity_check and
    the truncated one cannot even be read; the others are intact databases."""
    assert integrity(files["damaged"]) != ["ok"]
    assert integrity(files["truncated"]) != ["ok"]
    for kind in ("newer", "readonly", "readonly_dir", "foreign"):
        assert integrity(files[kind]) == ["ok"], kind
    assert stat.S_IMODE(files["readonly"].stat().st_mode) == 0o444


@pytest.mark.parametrize("kind", KINDS)
def test_a_bad_file_is_refused_in_one_line_and_left_byte_for_byte(
        files: dict[str, Path], kind: str) -> None:
    root = files["text"].parent
    before = snapshot(root)
    with pytest.raises(RecordsError) as err:
        Records(files[kind])
    msg = str(err.value)
    assert msg.startswith(str(files[kind])), msg  # names the file first
    assert PROBLEMS[kind] in msg and "\n" not in msg, msg
    assert snapshot(root) == before  # not a byte changed, no -wal/-shm/-journal made


@pytest.mark.parametrize("kind", [k for k in KINDS if k not in READABLE])
def test_a_reader_refuses_them_too(files: dict[str, Path], kind: str) -> None:
    root = files["text"].parent
    before = snapshot(root)
    with pytest.raises(RecordsError, match=PROBLEMS[kind].split(" (")[0]):
        Records(files[kind], readonly_ok=True)
    assert snapshot(root) == before


@pytest.mark.parametrize("kind", READABLE)
def test_a_read_only_file_is_read_read_only_and_never_written(files: dict[str, Path],
                                                             kind: str) -> None:
    root = files["text"].parent
    before = snapshot(root)
    with Records(files[kind], readonly_ok=True) as r:
        assert r.read_only
        sid = r.sessions_for(PID)[0]["id"]
        assert [t["index"] for t in r.trials_for(sid)] == [0, 1, 2, 3]
        assert len(r.samples_for(sid, 0)) == len(samples())
        with pytest.raises(sqlite3.OperationalError, match="readonly"):
            r.add_patient("P-2")
    assert snapshot(root) == before


def test_an_index_that_disagrees_with_its_rows_is_refused(tmp_path: Path) -> None:
    """Damage quick_check cannot see (an index entry whose page is well formed but whose
    key no longer matches its row) in a clinical table: the check on open compares each
    index of every table but ``samples`` with its rows."""
    path = make_records(tmp_path / "r.sqlite3")
    conn = sqlite3.connect(path, isolation_level=None)
    row = conn.execute("SELECT type, name, tbl_name, rootpage, sql FROM sqlite_master "
                       "WHERE name = 'events_session'").fetchone()
    conn.execute("PRAGMA writable_schema = ON")
    conn.execute("DELETE FROM sqlite_master WHERE name = 'events_session'")
    conn.close()
    conn = sqlite3.connect(path, isolation_level=None)  # the schema without the index
    conn.execute("UPDATE events SET t = t + 100")  # the index keeps the old times
    conn.execute("PRAGMA writable_schema = ON")
    conn.execute("INSERT INTO sqlite_master VALUES (?, ?, ?, ?, ?)", row)
    conn.close()
    assert integrity(path, "quick_check") == ["ok"]
    assert integrity(path) != ["ok"]
    before = snapshot(tmp_path)
    with pytest.raises(RecordsError, match="is damaged .*events_session"):
        Records(path)
    assert snapshot(tmp_path) == before


def test_a_file_checked_once_is_checked_again_after_it_changed(tmp_path: Path) -> None:
    """The check runs once per process for an unchanged file; a change (here damage
    after the first open) is seen at the next open."""
    path = make_records(tmp_path / "r.sqlite3")
    Records(path).close()
    time.sleep(0.05)  # past the file system's timestamp granularity
    damage_interior_page(path)
    with pytest.raises(RecordsError, match="is damaged"):
        Records(path)


def test_a_read_only_older_schema_cannot_be_brought_up_to_date(tmp_path: Path) -> None:
    from therapy.records import apply_migration

    path = tmp_path / "old.sqlite3"
    conn = sqlite3.connect(path, isolation_level=None)
    for v in range(1, len(MIGRATIONS)):
        apply_migration(conn, v)
    conn.close()
    path.chmod(0o444)
    before = snapshot(tmp_path)
    with pytest.raises(RecordsError, match=f"has schema version {len(MIGRATIONS) - 1}, "
                                           "older than .* read-only"):
        Records(path, readonly_ok=True)
    assert snapshot(tmp_path) == before


def test_a_rollback_journal_beside_the_file_is_never_rolled_back(tmp_path: Path) -> None:
    """Ours are WAL databases: a hot -journal of a database that had pages belongs to
    another program, and SQLite would write it back into the file on the first read.
    (A journal of a database being created, initial size 0 pages, is rolled back: an
    interrupted creation of ours; tests/therapy/test_records_crash.py.)"""
    path = make_records(tmp_path / "r.sqlite3")
    magic = bytes.fromhex("d9d505f920a163d7")
    header = magic + (1).to_bytes(4, "big") + b"\x12\x34\x56\x78" + (9).to_bytes(4, "big")
    Path(f"{path}-journal").write_bytes(header + b"\x00" * (512 - len(header)))
    before = snapshot(tmp_path)
    with pytest.raises(RecordsError, match="rollback journal"):
        Records(path)
    assert snapshot(tmp_path) == before


def test_the_journal_of_an_interrupted_creation_is_rolled_back(tmp_path: Path) -> None:
    """A kill while SQLite created the file leaves a hot journal whose database had 0
    pages: the next open rolls it back and sets the records up (not a refusal)."""
    path = tmp_path / "r.sqlite3"
    path.write_bytes(b"")
    magic = bytes.fromhex("d9d505f920a163d7")
    header = magic + (1).to_bytes(4, "big") + b"\x12\x34\x56\x78" + (0).to_bytes(4, "big")
    Path(f"{path}-journal").write_bytes(header + b"\x00" * (512 - len(header)))
    with Records(path) as r:
        assert r.schema_version() == len(MIGRATIONS)
    assert not Path(f"{path}-journal").exists()


def test_an_empty_read_only_file_holds_no_records(tmp_path: Path) -> None:
    path = tmp_path / "empty.sqlite3"
    path.write_bytes(b"")
    path.chmod(0o444)
    with pytest.raises(RecordsError, match="holds no records"):
        Records(path, readonly_ok=True)
    assert path.read_bytes() == b""
