"""What a store backend is: transactions of portable SQL (`?` parameters), the database's clock, row
locks, a wake-up for other instances; and the one exception type of the storage layer."""

from __future__ import annotations

import re
from contextlib import AbstractContextManager
from typing import Any


class StoreError(RuntimeError):
    """The database refused a write or a read (locked, full, read-only, unreachable...); nothing of that
    write was kept. `code` is the error code of the reply (see hysid_service.schema.CODES)."""

    code = "storage"


class Tx:
    """One transaction's statements: `execute` runs one (the rows, if any, in `rows`), `one` the first row."""

    def __init__(self, cursor: Any) -> None:
        self.cursor, self.rows, self.rowcount, self.rolled_back = cursor, [], 0, False

    def execute(self, sql: str, args: tuple = ()) -> Tx:
        if not sql:
            return self
        self.cursor.execute(self.prepare(sql), args)
        self.rows = self.cursor.fetchall() if self.cursor.description else []
        self.rowcount = self.cursor.rowcount
        return self

    def one(self, sql: str, args: tuple = ()) -> tuple | None:
        rows = self.execute(sql, args).rows
        return tuple(rows[0]) if rows else None

    def many(self, statements: list[tuple[str, tuple]]) -> list[list[tuple]]:
        """Run statements in order; each one's rows. A backend may send them together (PostgreSQL: one round
        trip), so no statement's arguments may depend on an earlier one's rows."""
        return [self.execute(sql, args).rows for sql, args in statements]

    def rollback(self) -> None:
        """End the transaction without keeping anything, when the block ends."""
        self.rolled_back = True

    @staticmethod
    def prepare(sql: str) -> str:
        """The backend's form of portable SQL (parameters as `?`)."""
        return sql


class Backend:
    """A database the Store runs on. Subclasses set the SQL fragments below and implement the methods."""

    url: str
    #: the database's clock in seconds since the epoch, as an SQL expression
    now: str
    #: appended to the claim's SELECT (table alias s): lock the row, skipping rows other workers hold
    skip_locked: str = ""
    #: executed in the ingest transaction: wakes the workers of other instances when it commits
    notify: str = ""
    #: appended to a SELECT of one structure's row: lock it until the transaction ends (SQLite's transactions
    #: are serialized already)
    lock_row: str = ""
    #: the migrations' column types ({float}, {serial})
    tokens: dict[str, str]
    #: called when another instance ingested a record (set by the Store)
    on_notify = staticmethod(lambda: None)

    def transaction(self, exclusive: bool = False, durable: bool = True) -> AbstractContextManager[Tx]:
        """A transaction: committed when the block ends, rolled back (StoreError) if a statement fails.
        `exclusive`: one at a time across every instance (migrations); `durable=False`: a commit that may be
        lost in a crash of the database server (only for what is safe to do twice)."""
        raise NotImplementedError

    def read(self, sql: str, args: tuple = ()) -> list[tuple]:
        """The rows of one query, outside any transaction."""
        raise NotImplementedError

    def end_stalled(self, seconds: float) -> int:
        """End other sessions stalled mid-query for `seconds` by a client that stopped (the server waits on them, and
        their row locks keep every other instance from the rows); how many. SQLite has none to end: one process owns
        its store."""
        return 0

    def next_id_sql(self, table: str) -> str:
        """SQL that makes the next id of `table` follow its largest (after rows were copied with their ids);
        SQLite's AUTOINCREMENT does so by itself."""
        return ""

    def close(self) -> None:
        raise NotImplementedError


def first_line(exc: BaseException) -> str:
    """An exception's message on one line (PostgreSQL's span several)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def redacted(url: str) -> str:
    """A store URL without its password, for logs and messages."""
    return re.sub(r"(://[^:/@]+):[^@]*@", r"\1:***@", str(url))
