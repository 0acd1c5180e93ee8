"""Durable state in SQLite: configs, records, chunks of streamed records, estimates, alerts.

Every write commits before it returns (WAL journal, synchronous=FULL): what the service
acknowledged survives a crash of the process or of the machine.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import threading
import time
from contextlib import contextmanager
from pathlib import Path

SCHEMA = """
CREATE TABLE IF NOT EXISTS structures (name TEXT PRIMARY KEY, config TEXT NOT NULL, updated REAL NOT NULL);
CREATE TABLE IF NOT EXISTS records (
    structure TEXT NOT NULL, record_id TEXT NOT NULL, received REAL NOT NULL, digest TEXT NOT NULL,
    data TEXT NOT NULL, status TEXT NOT NULL, error TEXT, PRIMARY KEY (structure, record_id));
CREATE TABLE IF NOT EXISTS chunks (
    structure TEXT NOT NULL, record_id TEXT NOT NULL, idx INTEGER NOT NULL, count INTEGER NOT NULL,
    data TEXT NOT NULL, received REAL NOT NULL, PRIMARY KEY (structure, record_id, idx));
CREATE TABLE IF NOT EXISTS estimates (
    id INTEGER PRIMARY KEY AUTOINCREMENT, structure TEXT NOT NULL, created REAL NOT NULL,
    record_ids TEXT NOT NULL, data TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS alerts (
    id INTEGER PRIMARY KEY AUTOINCREMENT, structure TEXT NOT NULL, created REAL NOT NULL, data TEXT NOT NULL);
CREATE INDEX IF NOT EXISTS estimates_by_structure ON estimates (structure, created);
CREATE TABLE IF NOT EXISTS posteriors (structure TEXT PRIMARY KEY, data TEXT NOT NULL, updated REAL NOT NULL);
"""


class StoreError(RuntimeError):
    """The database refused a write (locked, full, read-only...); nothing of that write was kept.
    `code` is the error code of the reply (see hysid_service.schema.CODES)."""

    code = "storage"


class ConflictError(StoreError):
    """A record id already stored with other data."""

    code = "conflict"


def digest(data: dict) -> str:
    """Content hash of a record, to tell a re-send from a different record under the same id."""
    body = {k: v for k, v in data.items() if k != "schema"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


class Store:
    """One SQLite database shared by the service's threads (a lock serializes access)."""

    def __init__(self, path: str | Path, timeout: float = 5.0) -> None:
        self.path = str(path)
        if self.path != ":memory:":
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        self._db = sqlite3.connect(self.path, timeout=timeout, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.executescript(SCHEMA)

    def _write(self, sql: str, args: tuple = ()) -> sqlite3.Cursor:
        return self._transaction([(sql, args)])[0]

    def _transaction(self, statements: list[tuple[str, tuple]]) -> list[sqlite3.Cursor]:
        """Run the statements in one transaction: all committed, or none (StoreError)."""
        with self._atomic() as db:
            return [db.execute(sql, args) for sql, args in statements]

    @contextmanager
    def _atomic(self):
        """A transaction on the database: committed when the block ends, rolled back (StoreError) if a
        statement fails."""
        with self._lock:
            try:
                self._db.execute("BEGIN IMMEDIATE")
                yield self._db
                self._db.execute("COMMIT")
            except sqlite3.Error as exc:
                try:
                    self._db.execute("ROLLBACK")
                except sqlite3.Error:
                    pass
                raise StoreError(f"storage refused the write ({exc}); nothing was stored") from None

    def _read(self, sql: str, args: tuple = ()) -> list[tuple]:
        with self._lock:
            try:
                return self._db.execute(sql, args).fetchall()
            except sqlite3.Error as exc:
                raise StoreError(f"storage could not be read ({exc})") from None

    # ---- structures ----
    def put_config(self, name: str, config: dict, reset_posterior: bool = False) -> None:
        """Store a structure's config; with `reset_posterior` its posterior goes in the same transaction (a
        config that changes the model starts the structure's history afresh)."""
        statements = [("INSERT INTO structures (name, config, updated) VALUES (?, ?, ?) ON CONFLICT(name) DO UPDATE "
                       "SET config = excluded.config, updated = excluded.updated",
                       (name, json.dumps(config), time.time()))]
        if reset_posterior:
            statements.append(("DELETE FROM posteriors WHERE structure = ?", (name,)))
        self._transaction(statements)

    def config(self, name: str) -> dict | None:
        rows = self._read("SELECT config FROM structures WHERE name = ?", (name,))
        return json.loads(rows[0][0]) if rows else None

    def structures(self) -> list[str]:
        return [r[0] for r in self._read("SELECT name FROM structures ORDER BY name")]

    # ---- records ----
    def add_record(self, structure: str, data: dict) -> str:
        """Store a record; returns "stored", or "duplicate" for a re-send of the same content.

        Raises ConflictError for an id already used by different data. A record that was a gap (a
        stream never completed) may be sent again under its id.
        """
        rid, h = data["record_id"], digest(data)
        with self._lock:
            rows = self._read("SELECT digest, status FROM records WHERE structure = ? AND record_id = ?",
                              (structure, rid))
            if rows and rows[0][1] == "gap":
                self._write("UPDATE records SET received = ?, digest = ?, data = ?, status = 'pending', error = NULL "
                            "WHERE structure = ? AND record_id = ?", (time.time(), h, json.dumps(data), structure, rid))
                return "stored"
            if rows:
                if rows[0][0] == h:
                    return "duplicate"
                raise ConflictError(f"record_id {rid!r} is already stored with different data; use a new id")
            self._write("INSERT INTO records (structure, record_id, received, digest, data, status) "
                        "VALUES (?, ?, ?, ?, ?, 'pending')", (structure, rid, time.time(), h, json.dumps(data)))
        return "stored"

    def record(self, structure: str, record_id: str) -> dict | None:
        rows = self._read("SELECT data FROM records WHERE structure = ? AND record_id = ?", (structure, record_id))
        return json.loads(rows[0][0]) if rows else None

    def records(self, structure: str, limit: int = -1, status: str | None = None) -> list[dict]:
        """The structure's records in arrival order: the latest `limit` (all when negative), of one status
        when given."""
        rows = self._read("SELECT * FROM (SELECT record_id, received, status, error, rowid FROM records WHERE "
                          "structure = ? AND (? IS NULL OR status = ?) ORDER BY received DESC, rowid DESC LIMIT ?) "
                          "ORDER BY received, rowid", (structure, status, status, limit))
        return [{"record_id": r[0], "received": r[1], "status": r[2], "error": r[3]} for r in rows]

    def counts(self, structure: str) -> dict[str, int]:
        """Records of the structure by status."""
        return dict(self._read("SELECT status, COUNT(*) FROM records WHERE structure = ? GROUP BY status",
                               (structure,)))

    def pending(self, structures: list[str] | None = None) -> list[tuple[str, str]]:
        """(structure, record_id) of every record stored but not yet identified, in arrival order
        (of `structures` only, when given)."""
        rows = self._read("SELECT structure, record_id FROM records WHERE status = 'pending' "
                          "ORDER BY received, rowid")
        return [(r[0], r[1]) for r in rows if structures is None or r[0] in structures]

    def fail(self, structure: str, record_id: str, error: str) -> None:
        """Mark a pending record failed with the reason (an identified record stays identified)."""
        self._write("UPDATE records SET status = 'failed', error = ? WHERE structure = ? AND record_id = ? "
                    "AND status = 'pending'", (error, structure, record_id))

    def add_gap(self, structure: str, record_id: str, error: str) -> None:
        """Remember a streamed record that cannot be completed (never identified)."""
        self._write("INSERT OR IGNORE INTO records (structure, record_id, received, digest, data, status, error) "
                    "VALUES (?, ?, ?, '', '{}', 'gap', ?)", (structure, record_id, time.time(), error))

    # ---- chunks of streamed records ----
    def add_chunk(self, structure: str, record_id: str, index: int, count: int, data: dict) -> None:
        self._write("INSERT OR IGNORE INTO chunks (structure, record_id, idx, count, data, received) "
                    "VALUES (?, ?, ?, ?, ?, ?)", (structure, record_id, index, count, json.dumps(data), time.time()))

    def chunks(self, structure: str, record_id: str) -> list[dict]:
        return [json.loads(r[0]) for r in self._read(
            "SELECT data FROM chunks WHERE structure = ? AND record_id = ? ORDER BY idx", (structure, record_id))]

    def open_streams(self) -> list[tuple[str, str, int, float, str]]:
        """(structure, record_id, chunks expected, last arrival, box) of the streams whose chunks are stored."""
        return [tuple(r) for r in self._read(
            "SELECT structure, record_id, MAX(count), MAX(received), MAX(json_extract(data, '$.box')) FROM chunks "
            "GROUP BY structure, record_id")]

    def drop_chunks(self, structure: str, record_id: str) -> None:
        self._write("DELETE FROM chunks WHERE structure = ? AND record_id = ?", (structure, record_id))

    # ---- estimates and alerts ----
    def add_estimate(self, structure: str, record_ids: list[str], data: dict, posterior: dict | None = None,
                     alerts: list[dict] = ()) -> tuple[int, float]:
        """Store an estimate, mark its records identified, and replace the structure's posterior and add its
        alerts, all in one transaction; returns the estimate's id and creation time."""
        created = time.time()
        with self._atomic() as db:
            eid = int(db.execute("INSERT INTO estimates (structure, created, record_ids, data) VALUES (?, ?, ?, ?)",
                                 (structure, created, json.dumps(record_ids), json.dumps(data))).lastrowid)
            for rid in record_ids:
                db.execute("UPDATE records SET status = 'identified', error = NULL WHERE structure = ? AND "
                           "record_id = ?", (structure, rid))
            if posterior is not None:
                db.execute("INSERT INTO posteriors (structure, data, updated) VALUES (?, ?, ?) ON CONFLICT(structure) "
                           "DO UPDATE SET data = excluded.data, updated = excluded.updated",
                           (structure, json.dumps(posterior), created))
            for alert in alerts:
                db.execute("INSERT INTO alerts (structure, created, data) VALUES (?, ?, ?)",
                           (structure, created, json.dumps(dict(alert, estimate_id=eid))))
        return eid, created

    def posterior(self, structure: str) -> dict | None:
        """The structure's posterior (hysid.sequential.Posterior.to_dict), None before its first estimate."""
        rows = self._read("SELECT data FROM posteriors WHERE structure = ?", (structure,))
        return json.loads(rows[0][0]) if rows else None

    def estimates(self, structure: str, since: float | None = None, until: float | None = None,
                  limit: int = -1) -> list[dict]:
        """Estimates created between since and until, oldest first: the latest `limit` of them (all when
        negative)."""
        rows = self._read("SELECT * FROM (SELECT id, created, data FROM estimates WHERE structure = ? AND created >= ? "
                          "AND created <= ? ORDER BY id DESC LIMIT ?) ORDER BY id",
                          (structure, since or 0.0, until or 1e300, limit))
        return [dict(json.loads(r[2]), id=r[0], created=r[1]) for r in rows]

    def latest_estimate(self, structure: str) -> dict | None:
        rows = self._read("SELECT id, created, data FROM estimates WHERE structure = ? ORDER BY id DESC LIMIT 1",
                          (structure,))
        return dict(json.loads(rows[0][2]), id=rows[0][0], created=rows[0][1]) if rows else None

    def alerts(self, structure: str, limit: int = -1) -> list[dict]:
        """The latest `limit` alerts (all when negative), oldest first."""
        return [json.loads(r[0]) for r in self._read(
            "SELECT data FROM (SELECT id, data FROM alerts WHERE structure = ? ORDER BY id DESC LIMIT ?) ORDER BY id",
            (structure, limit))]

    def close(self) -> None:
        with self._lock:
            self._db.close()
