"""The embedded store: one SQLite file (WAL journal, synchronous=FULL), shared by the threads of one
process (a lock serializes them) and, on one host, by processes (SQLite's own locks)."""

from __future__ import annotations

import sqlite3
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from hysid_service.db import Backend, StoreError, Tx


class SqliteBackend(Backend):
    """A SQLite database file (or ":memory:")."""

    # the host's clock in microseconds (julianday('now') has milliseconds: records that arrive within one
    # would tie in arrival order); on one host every process of a SQLite store reads the same clock
    now = "hysid_now()"
    tokens = {"float": "REAL", "serial": "INTEGER PRIMARY KEY AUTOINCREMENT"}

    def __init__(self, path: str, timeout: float = 5.0) -> None:
        self.url = self.path = path
        if path != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        try:
            self._db = sqlite3.connect(path, timeout=timeout, check_same_thread=False, isolation_level=None)
            self._db.create_function("hysid_now", 0, time.time)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
        except sqlite3.Error as exc:
            raise StoreError(f"cannot open the SQLite database {path} ({exc})") from None

    @contextmanager
    def transaction(self, exclusive: bool = False, durable: bool = True) -> Iterator[Tx]:
        # BEGIN IMMEDIATE takes the database's write lock at once: transactions are serialized, which is
        # what FOR UPDATE and SKIP LOCKED give on PostgreSQL
        with self._lock:
            try:
                self._db.execute("BEGIN IMMEDIATE")
                tx = Tx(self._db.cursor())
                yield tx
                self._db.execute("ROLLBACK" if tx.rolled_back else "COMMIT")
            except sqlite3.Error as exc:
                self._abort()
                raise StoreError(f"storage refused the write ({exc}); nothing was stored") from None
            except BaseException:
                self._abort()
                raise

    def _abort(self) -> None:
        try:
            self._db.execute("ROLLBACK")
        except sqlite3.Error:
            pass

    def read(self, sql: str, args: tuple = ()) -> list[tuple]:
        with self._lock:
            try:
                return self._db.execute(sql, args).fetchall()
            except sqlite3.Error as exc:
                raise StoreError(f"storage could not be read ({exc})") from None

    def close(self) -> None:
        with self._lock:
            self._db.close()
