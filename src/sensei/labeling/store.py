"""The label store: one SQLite file (WAL) per annotation job, shared with distillation.

Path: ``RUN_DIR/annotations/<job>/labels.sqlite``. The tables ``meta``, ``pairs`` and
``requests`` are a contract with ``sensei distill`` (column names must not change); see
:data:`SCHEMA`. Every answered request is committed on arrival, together with its pair's
final label when it is the pair's last view, so a crash loses at most the requests in flight.

Distillation opens the store read-only and reads meta ``train_view`` and the done pairs
(:meth:`LabelStore.done_pairs`) from the replay of the run folder the store lives in (meta
``run_dir`` only for a store kept outside a run folder, so a copied run reads its own replay); labels
are canonical (0 = a more interesting, 1 = b, 2 = both/equal, 3 = no clue/unparseable). A pair ends
``invalid`` (label 3) when a reply was unparseable or two views disagreed. Meta ``models`` (JSON) is the
model of each view. A reply is stored cut to :data:`sensei.labeling.replies.RAW_CAP` characters.
"""

from __future__ import annotations

import contextlib
import json
import os
import sqlite3
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from sensei.errors import SenseiError, StorageError, os_error_message, redact
from sensei.labeling.annotators import Answer
from sensei.labeling.pairs import PairRef
from sensei.labeling.replies import cap_text
from sensei.labeling.store_report import REASKED, UNPARSEABLE, job_report
from sensei.paths import ANNOTATIONS_DIR, QUARANTINE_DIR
from sensei.rundir import label_store_paths
from sensei.utils import ensure_dir

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS pairs (
   id INTEGER PRIMARY KEY,
   ref_a TEXT NOT NULL, ref_b TEXT NOT NULL,
   episode_a INTEGER, step_a INTEGER, episode_b INTEGER, step_b INTEGER,
   swapped INTEGER NOT NULL,
   status TEXT NOT NULL DEFAULT 'pending',
   label INTEGER,
   created REAL, updated REAL,
   UNIQUE(ref_a, ref_b));
CREATE TABLE IF NOT EXISTS requests (
   id INTEGER PRIMARY KEY, pair_id INTEGER NOT NULL REFERENCES pairs(id), view TEXT NOT NULL,
   answer INTEGER,
   raw TEXT, prompt_tokens INTEGER, completion_tokens INTEGER, cost REAL,
   attempts INTEGER, error TEXT, started REAL, finished REAL);
CREATE INDEX IF NOT EXISTS pairs_status ON pairs(status);
CREATE INDEX IF NOT EXISTS requests_pair ON requests(pair_id);
"""



@dataclass(frozen=True)
class PendingPair:
    """A pair still to be labelled."""

    id: int
    ref_a: str
    ref_b: str
    swapped: bool


class LabelStore:
    """The SQLite label store of one annotation job; ``readonly`` opens an existing one to read.

    A store whose file disappears or is replaced while it is open stops every later write with a
    SenseiError (SQLite would go on writing into the deleted file, and the labels would be lost).
    """

    def __init__(self, path: str | os.PathLike, readonly: bool = False):
        self.path = Path(path)
        if readonly:
            self.db = _connect_readonly(self.path)
            self._identity = _identity(self.path)
            return
        ensure_dir(self.path.parent)
        existed = self.path.exists()
        if existed and self.path.stat().st_size == 0 and not _nonempty(self.path.with_name(self.path.name + "-wal")):
            # SQLite would take it as a new empty store, and the labels it held would vanish without a word
            raise _unreadable(self.path, "the file is empty (0 bytes)")
        try:
            if not existed:  # made whole aside, then renamed: a kill never leaves an empty or tableless store
                _create(self.path)
            # Autocommit mode; multi-statement writes use explicit transactions (see _transaction).
            self.db = sqlite3.connect(self.path, isolation_level=None, timeout=30)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL survives a process kill
            self.db.execute("PRAGMA foreign_keys=ON")
            _check_integrity(self.db, self.path)
            if existed:
                tables = {row[0] for row in self.db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
                if not {"meta", "pairs"} <= tables:
                    raise sqlite3.DatabaseError(f"it has no label tables (tables: {sorted(tables) or 'none'})")
            self.db.executescript(SCHEMA)
        except sqlite3.OperationalError as err:
            if _is_full(err):
                raise StorageError(_full(self.path)) from err
            raise _unreadable(self.path, err) from err
        except sqlite3.DatabaseError as err:
            raise _unreadable(self.path, err) from err
        self._identity = _identity(self.path)

    def close(self) -> None:
        """Close the connection."""
        self.db.close()

    def check_file(self) -> None:
        """A SenseiError when the store's file was deleted or replaced since it was opened."""
        now = _identity(self.path)
        if now != self._identity:
            what = "was deleted" if now is None else "was replaced by another file"
            raise SenseiError(f"label store {self.path} {what} while the job ran; the labels written since are "
                              "lost with it. Restore the file (or remove the rest of its folder) and re-run the "
                              "same command")

    def meta(self) -> dict[str, str]:
        """All meta entries."""
        return dict(self.db.execute("SELECT key, value FROM meta"))

    def set_meta(self, entries: dict[str, object]) -> None:
        """Insert or replace meta entries; non-strings are stored as JSON (every text redacted)."""
        rows = [(k, redact(v if isinstance(v, str) else json.dumps(v))) for k, v in entries.items()]
        with self._transaction():
            self.db.executemany("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)", rows)

    def pair_keys(self) -> set[tuple[str, str]]:
        """(ref_a, ref_b) of every stored pair."""
        return {(a, b) for a, b in self.db.execute("SELECT ref_a, ref_b FROM pairs")}

    def add_pairs(self, pairs: Iterable[PairRef]) -> int:
        """Insert pairs not already stored (in either order); returns how many were new."""
        now = time.time()
        existing = self.pair_keys()
        rows = [(p.ref_a, p.ref_b, p.episode_a, p.step_a, p.episode_b, p.step_b, int(p.swapped), now, now)
                for p in pairs if (p.ref_a, p.ref_b) not in existing and (p.ref_b, p.ref_a) not in existing]
        with self._transaction():
            self.db.executemany(
                "INSERT OR IGNORE INTO pairs (ref_a, ref_b, episode_a, step_a, episode_b, step_b, swapped,"
                " created, updated) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)", rows)
        return len(rows)

    def done_pairs(self) -> list[tuple[int, str, str, object]]:
        """(id, ref_a, ref_b, label) of the closed, labelled pairs in id order; labels as stored."""
        try:
            return self.db.execute(
                "SELECT id, ref_a, ref_b, label FROM pairs WHERE status = 'done' ORDER BY id").fetchall()
        except sqlite3.DatabaseError as err:
            raise SenseiError(f"{self.path} is not a readable label store ({err})") from err

    def pending(self) -> list[PendingPair]:
        """Pairs without a final label, in id order."""
        rows = self.db.execute("SELECT id, ref_a, ref_b, swapped FROM pairs WHERE status = 'pending' ORDER BY id")
        return [PendingPair(i, a, b, bool(s)) for i, a, b, s in rows]

    def answered_views(self) -> dict[int, dict[str, int | None]]:
        """For pending pairs: the views already answered and their as-presented answer (None: unparseable)."""
        rows = self.db.execute(
            "SELECT r.pair_id, r.view, r.answer FROM requests r JOIN pairs p ON p.id = r.pair_id "
            "WHERE p.status = 'pending' AND (r.error IS NULL OR r.error = ?)", (UNPARSEABLE,))
        out: dict[int, dict[str, int | None]] = {}
        for pair_id, view, answer in rows:
            out.setdefault(pair_id, {})[view] = answer
        return out

    def record(self, pair_id: int, view: str, answer: Answer,
               final: tuple[str, int] | None = None) -> None:
        """Store one request; with ``final=(status, label)`` also close its pair, atomically."""
        error = answer.error if answer.error is not None else (UNPARSEABLE if answer.answer is None else None)
        with self._transaction():
            self.db.execute(
                "INSERT INTO requests (pair_id, view, answer, raw, prompt_tokens, completion_tokens, cost,"
                " attempts, error, started, finished) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (pair_id, view, answer.answer, redact(cap_text(answer.raw)), answer.prompt_tokens,
                 answer.completion_tokens, answer.cost, answer.attempts, None if error is None else redact(error),
                 answer.started, answer.finished))
            if final is not None:
                self._finish(pair_id, *final)

    def finish(self, pair_id: int, status: str, label: int) -> None:
        """Close a pair whose views were all answered earlier."""
        with self._transaction():
            self._finish(pair_id, status, label)

    def _finish(self, pair_id: int, status: str, label: int) -> None:
        self.db.execute("UPDATE pairs SET status = ?, label = ?, updated = ? WHERE id = ?",
                        (status, label, time.time(), pair_id))

    def counts(self) -> dict[str, int]:
        """Number of pairs per status."""
        counts = {"pending": 0, "done": 0, "invalid": 0}
        counts.update(dict(self.db.execute("SELECT status, COUNT(*) FROM pairs GROUP BY status")))
        return counts

    def spent(self) -> float:
        """USD spent on requests so far."""
        return float(self.db.execute("SELECT COALESCE(SUM(cost), 0) FROM requests").fetchone()[0])

    def report(self) -> dict:
        """Counts, labels, position bias, agreement, why pairs are invalid, tokens and cost of the job
        (:func:`sensei.labeling.store_report.job_report`)."""
        return job_report(self.db, self.meta(), self.counts(), self.models())

    def holds_answers(self) -> bool:
        """Whether anything was answered into this store (a reply, parsed or not, or a context answer)."""
        row = self.db.execute("SELECT 1 FROM requests WHERE error IS NULL OR error IN (?, ?) LIMIT 1",
                              (UNPARSEABLE, REASKED)).fetchone()
        return row is not None or "context" in self.meta()

    def reopen_unparseable(self, pair_ids: Iterable[int] | None = None) -> int:
        """Put the pairs that ended invalid through an unparseable reply (not through two views disagreeing)
        back to pending, all of them or those of ``pair_ids``; returns how many. Their unparseable requests
        are marked :data:`REASKED`, so only those views are asked again (and paid for)."""
        wanted = None if pair_ids is None else set(pair_ids)
        with self._transaction():
            ids = [i for (i,) in self.db.execute(
                "SELECT DISTINCT p.id FROM pairs p JOIN requests r ON r.pair_id = p.id"
                " WHERE p.status = 'invalid' AND r.error = ?", (UNPARSEABLE,)) if wanted is None or i in wanted]
            self.db.executemany("UPDATE requests SET error = ? WHERE pair_id = ? AND error = ?",
                                [(REASKED, i, UNPARSEABLE) for i in ids])
            self.db.executemany("UPDATE pairs SET status = 'pending', label = NULL, updated = ? WHERE id = ?",
                                [(time.time(), i) for i in ids])
        return len(ids)

    def models(self) -> dict[str, str]:
        """The model of each view (meta ``models``; stores written before it: meta ``model`` for all)."""
        meta = self.meta()
        views = json.loads(meta.get("views", '["main"]'))
        if "models" in meta:
            return dict(json.loads(meta["models"]))
        return {view: meta.get("model", "") for view in views}

    def __enter__(self) -> LabelStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextlib.contextmanager
    def _transaction(self) -> Iterator[None]:
        """BEGIN IMMEDIATE ... COMMIT, rolled back on error; refused when the file is gone."""
        self.check_file()
        try:
            self.db.execute("BEGIN IMMEDIATE")
            try:
                yield
            except BaseException:
                if self.db.in_transaction:  # SQLite has already rolled back after a full disk
                    self.db.execute("ROLLBACK")
                raise
            self.db.execute("COMMIT")
        except sqlite3.OperationalError as err:
            if _is_full(err):
                raise StorageError(_full(self.path)) from err
            raise


def _create(path: Path) -> None:
    """A new store with its tables at ``path``, written under a temporary name and renamed into place."""
    tmp = path.with_name(f".{path.name}.tmp")
    for leftover in (tmp, *(tmp.with_name(tmp.name + suffix) for suffix in ("-journal", "-wal", "-shm"))):
        leftover.unlink(missing_ok=True)
    db = sqlite3.connect(tmp, isolation_level=None)
    try:
        db.executescript(SCHEMA)
        db.execute("PRAGMA journal_mode=WAL")
    finally:
        db.close()
    os.replace(tmp, path)


def _is_full(err: sqlite3.Error) -> bool:
    return "full" in str(err).lower()  # SQLITE_FULL: "database or disk is full"


def _full(path: Path) -> str:
    import errno

    return os_error_message(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)), path)


def _nonempty(path: Path) -> bool:
    try:
        return path.stat().st_size > 0
    except OSError:
        return False


def _connect_readonly(path: Path) -> sqlite3.Connection:
    """A read-only connection to an existing store; SenseiError naming the problem otherwise."""
    if not path.exists():
        raise SenseiError(f"label store {path} does not exist (written by `sensei annotate`)")
    try:
        db = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True, timeout=30)
        _check_integrity(db, path)
        db.execute("SELECT 1 FROM pairs LIMIT 1")
        db.execute("SELECT 1 FROM meta LIMIT 1")
    except sqlite3.DatabaseError as err:
        raise _unreadable(path, err, reading=True) from err
    return db


def _check_integrity(db: sqlite3.Connection, path: Path) -> None:
    """sqlite3.DatabaseError when the file is not an intact SQLite database (torn, garbled)."""
    result = db.execute("PRAGMA quick_check").fetchone()[0]
    if result != "ok":
        raise sqlite3.DatabaseError(f"integrity check: {result}")


def _unreadable(path: Path, err: Exception | str, reading: bool = False) -> SenseiError:
    """The error for a store that cannot be opened; ``reading``: opened to read (distill), where --job
    means nothing, so the fix names --labels."""
    run_dir = path.parents[2] if path.parent.parent.name == ANNOTATIONS_DIR else None
    other = "pass --labels with another label store" if reading else "pass --job NEW_NAME"
    fix = (f"`sensei doctor {run_dir} --fix` moves it to {run_dir / QUARANTINE_DIR}/ so that the job starts again, "
           f"or {other}" if run_dir else
           f"restore it, or {other if reading else 'annotate into a new job (--job NEW_NAME)'}")
    return SenseiError(f"label store {path} is not a readable SQLite label store ({err})", fix=fix)


def _identity(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return (st.st_dev, st.st_ino)


def unlabelled_pairs(run_dir: str | os.PathLike) -> dict[Path, int]:
    """The pairs still pending (requests that failed) in each label store of a run folder; stores
    with none pending are left out. A stage that needs every pair labelled refuses to go on."""
    out: dict[Path, int] = {}
    for path in label_store_paths(run_dir):
        with LabelStore(path) as store:
            pending = store.counts()["pending"]
        if pending:
            out[path] = pending
    return out
