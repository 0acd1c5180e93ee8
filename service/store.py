"""The service's one store: configs, records in arrival order, chunks of streamed records, estimates,
alerts and posteriors, and the work queue with its leases; the same SQL on SQLite (embedded) and on
PostgreSQL (shared by any number of instances), through a backend (db_sqlite, db_postgres).

Every write commits before it returns: what the service acknowledged survives a crash of the process,
of the machine, or (PostgreSQL) of the database server. Times are the database's clock.

The work queue: ingest gives each record its structure's next sequence number in the transaction that
stores it; a worker claims the structure whose next unfolded record is the oldest and whose lease is
free, bumping the structure's epoch; its commit succeeds only while the epoch and the folded sequence are
what it claimed (fencing: a worker paused past its lease, or one whose structure's config changed,
cannot commit); the estimate is published after the commit and then marked published, and the next
claim of the structure publishes what a dead instance left.
"""

from __future__ import annotations

import hashlib
import json
import threading
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from hysid_service.db import Backend, StoreError, Tx

__all__ = ["LEASE", "Claim", "ConflictError", "Fenced", "Ingest", "Store", "StoreError", "digest", "encode",
           "open_store"]

MIGRATIONS = Path(__file__).parent / "migrations"
#: seconds a claim leases its structure unless renewed (every third of it): a dead instance's structures are
#: folded again within it; chosen by measurement (bench/store_failover.py, docs/performance.md)
LEASE = 5.0
#: SQL of a structure whose lease is free (never taken, released, or expired on the database's clock)
FREE = "(s.lease_expires IS NULL OR s.lease_expires < {now})"


class ConflictError(StoreError):
    """A record id already stored with other data."""

    code = "conflict"


class Fenced(RuntimeError):
    """A commit refused because the claim is no longer the structure's (its lease was taken by another
    worker, or a config change bumped the epoch): nothing of it was kept."""


def digest(data: dict) -> str:
    """Content hash of a record, to tell a re-send from a different record under the same id."""
    return encode(data)[0]


def encode(data: dict) -> tuple[str, str]:
    """A record's digest and the JSON text it is stored as, its numbers encoded once for both (their text is most
    of an ingest's CPU time): the digest is of the canonical text (keys sorted, no schema version), the stored
    text keeps the record's order (its channels' order is the measured order)."""
    parts = {k: _texts(v) for k, v in data.items()}
    keys = {k: json.dumps(k) for k in data}
    body = "{" + ",".join(f"{keys[k]}:{parts[k][0]}" for k in sorted(data) if k != "schema") + "}"
    text = "{" + ",".join(f"{keys[k]}:{parts[k][1]}" for k in data) + "}"
    return hashlib.sha256(body.encode()).hexdigest(), text


def _texts(value) -> tuple[str, str]:
    """A value's JSON text with its keys sorted (compact, as json.dumps(sort_keys=True) gives) and in its own
    order, from one encoding of its leaves."""
    if isinstance(value, dict) and all(isinstance(k, str) for k in value):
        parts = {k: _texts(v) for k, v in value.items()}
        keys = {k: json.dumps(k) for k in value}
        return ("{" + ",".join(f"{keys[k]}:{parts[k][0]}" for k in sorted(value)) + "}",
                "{" + ",".join(f"{keys[k]}:{parts[k][1]}" for k in value) + "}")
    leaf = json.dumps(value, sort_keys=True, separators=(",", ":"))
    return leaf, leaf


@dataclass
class Ingest:
    """One record of a batch of ingests: its structure, its data (Record.to_json), the config version it was
    checked against (None: any; another version makes its outcome "stale", nothing stored), and its digest and
    text (`encode`) when the caller made them (off the batch's critical path)."""

    structure: str
    data: dict
    config_version: int | None = None
    encoded: tuple[str, str] | None = None


@dataclass
class Claim:
    """A structure claimed by a worker: its epoch, the record to fold next (None when there is only
    publication to do), the config it is folded with, and the estimates a dead instance left unpublished."""

    structure: str
    epoch: int
    owner: str
    seq: int | None = None
    record_id: str | None = None
    config: dict | None = None
    config_version: int = 0
    unpublished: list[dict] = field(default_factory=list)
    gave_up: str | None = None  # a record failed in this claim after too many attempts: the reason


@dataclass
class StreamState:
    """What the store holds of one streamed record's chunks."""

    structure: str
    record_id: str
    count: int  # the chunks the record has
    stored: int  # the chunks stored
    samples: int
    last: float  # the latest chunk's arrival
    box: str

    @property
    def complete(self) -> bool:
        return self.stored >= self.count


class Store:
    """The service's durable state over one backend (SQLite file or PostgreSQL database)."""

    def __init__(self, backend: Backend) -> None:
        self.db = backend
        self.url = backend.url
        self._work = threading.Event()
        backend.on_notify = self._work.set  # LISTEN/NOTIFY (PostgreSQL): work ingested on another instance
        self.id = self.migrate()

    # ---------------------------------------------------------------- schema
    def migrate(self) -> str:
        """Apply the migrations this database lacks (service/migrations/NNNN_*.sql, in order, each in one
        transaction); returns the store's identity (made once, kept in table meta)."""
        with self.db.transaction(exclusive=True) as tx:
            tx.execute("CREATE TABLE IF NOT EXISTS schema_migrations (version INTEGER PRIMARY KEY, name TEXT NOT NULL, "
                       f"applied {self.db.tokens['float']} NOT NULL)")
        for path in sorted(MIGRATIONS.glob("*.sql")):
            version = int(path.name.split("_", 1)[0])
            with self.db.transaction(exclusive=True) as tx:
                if tx.one("SELECT 1 FROM schema_migrations WHERE version = ?", (version,)):
                    continue
                for statement in statements(path.read_text().format(**self.db.tokens)):
                    tx.execute(statement)
                tx.execute(f"INSERT INTO schema_migrations (version, name, applied) VALUES (?, ?, {self.db.now})",
                           (version, path.stem))
        with self.db.transaction(exclusive=True) as tx:
            tx.execute("INSERT INTO meta (key, value) VALUES ('store_id', ?) ON CONFLICT (key) DO NOTHING",
                       (uuid.uuid4().hex[:16],))
            return tx.one("SELECT value FROM meta WHERE key = 'store_id'")[0]

    def version(self) -> int:
        """The latest migration applied."""
        return self.db.read("SELECT MAX(version) FROM schema_migrations")[0][0]

    def now(self) -> float:
        """The database's clock, seconds since the epoch."""
        return float(self.db.read(f"SELECT {self.db.now}")[0][0])

    # ---------------------------------------------------------------- structures
    def put_config(self, name: str, config: dict, reset_posterior: bool = False) -> int:
        """Store a structure's config; its epoch is bumped and its lease released, so a record being folded
        with the old config cannot commit. With `reset_posterior` the posterior goes in the same transaction
        (a config that changes the model starts the structure's history afresh). Returns its version."""
        now = self.db.now
        with self.db.transaction() as tx:
            version = tx.one(f"INSERT INTO structures (name, config, updated) VALUES (?, ?, {now}) ON CONFLICT (name) "
                             "DO UPDATE SET config = excluded.config, updated = excluded.updated, config_version = "
                             "structures.config_version + 1, epoch = structures.epoch + 1, lease_owner = NULL, "
                             "lease_expires = NULL RETURNING config_version", (name, json.dumps(config)))[0]
            if reset_posterior:
                tx.execute("DELETE FROM posteriors WHERE structure = ?", (name,))
        return int(version)

    def config(self, name: str) -> tuple[dict, int] | None:
        """The structure's config and its version (bumped by every change), None for an unknown structure."""
        rows = self.db.read("SELECT config, config_version FROM structures WHERE name = ?", (name,))
        return (json.loads(rows[0][0]), int(rows[0][1])) if rows else None

    def structures(self) -> list[str]:
        return [r[0] for r in self.db.read("SELECT name FROM structures ORDER BY name")]

    def last_error(self, name: str) -> str | None:
        """The latest failure of the structure's records or alerts, cleared by its next estimate."""
        rows = self.db.read("SELECT last_error FROM structures WHERE name = ?", (name,))
        return rows[0][0] if rows else None

    # ---------------------------------------------------------------- records in
    def ingest(self, structure: str, data: dict, max_backlog: int | None = None,
               chunks: int | None = None) -> tuple[str, int]:
        """Store a record with the structure's next sequence number, in one transaction that locks the
        structure's row: ("stored", backlog), ("duplicate", backlog) for a re-send of the same content, or
        ("full", backlog) when `max_backlog` records are waiting (nothing stored). With `chunks`, the
        record's streamed chunks (that many) are taken in the same transaction: ("taken", 0) when another
        instance took them first.

        Raises ConflictError for an id already used by different data. A record that was a gap (a
        stream never completed) may be sent again under its id. Without `chunks`: `ingest_batch` of one.
        """
        if chunks is None:
            out = self.ingest_batch([Ingest(structure, data)], max_backlog)[0]
            if isinstance(out, Exception):
                raise out
            return out
        rid, (h, text) = data["record_id"], encode(data)
        with self.db.transaction() as tx:
            # the structure's row locked and its next number taken at once (rolled back unless the record is stored)
            seq = tx.one("UPDATE structures SET next_seq = next_seq + 1 WHERE name = ? RETURNING next_seq",
                         (structure,))
            if seq is None:
                raise StoreError(f"unknown structure {structure!r}")
            if chunks is not None and tx.execute("DELETE FROM chunks WHERE structure = ? AND record_id = ?",
                                                 (structure, rid)).rowcount != chunks:
                tx.rollback()
                return "taken", 0
            old, status, backlog = tx.one(
                "SELECT (SELECT digest FROM records WHERE structure = ? AND record_id = ?), (SELECT status FROM "
                "records WHERE structure = ? AND record_id = ?), (SELECT COALESCE(SUM(next_seq - folded_seq), 0) "
                "FROM structures)", (structure, rid, structure, rid))
            backlog = int(backlog) - 1  # without this record's number
            if status is not None and status != "gap":
                tx.rollback()
                if old == h:
                    return "duplicate", backlog
                raise ConflictError(f"record_id {rid!r} is already stored with different data; use a new id")
            if max_backlog is not None and backlog >= max_backlog:
                tx.rollback()
                return "full", backlog
            if status == "gap":  # a gap sent again
                tx.execute(f"UPDATE records SET received = {self.db.now}, digest = ?, data = ?, status = 'pending', "
                           "error = NULL, seq = ?, attempts = 0 WHERE structure = ? AND record_id = ?",
                           (h, text, seq[0], structure, rid))
            else:
                tx.execute(f"INSERT INTO records (structure, record_id, received, digest, data, status, seq) "
                           f"VALUES (?, ?, {self.db.now}, ?, ?, 'pending', ?)", (structure, rid, h, text, seq[0]))
            tx.execute(self.db.notify)
        self._work.set()
        return "stored", backlog + 1

    def ingest_batch(self, batch: list[Ingest], max_backlog: int | None = None) -> list[tuple[str, int] | Exception]:
        """Store several records in one transaction (one disk flush for all: group commit), each as `ingest`
        would alone: per record ("stored", backlog), ("duplicate", backlog), ("full", backlog), ("stale", 0)
        when its structure's config is no longer the version it was checked against, or the exception that
        refuses it (ConflictError, StoreError for an unknown structure); nothing of a refused record is kept.
        A transaction that fails raises StoreError: none of the batch is stored.

        The structures' rows are locked in name order, so that two instances' batches cannot deadlock; a
        structure's records keep their order in the batch (their sequence numbers)."""
        now, lock = self.db.now, self.db.lock_row
        order = sorted(range(len(batch)), key=lambda i: batch[i].structure)
        coded = {i: batch[i].encoded or encode(batch[i].data) for i in order}
        out: list[tuple[str, int] | Exception] = [("stale", 0)] * len(batch)  # each set below unless stale
        with self.db.transaction() as tx:
            # one round trip: the backlog, then each structure's row locked with what it holds of the record
            rows = tx.many([("SELECT COALESCE(SUM(next_seq - folded_seq), 0) FROM structures", ())] + [
                (f"SELECT config_version, (SELECT digest FROM records WHERE structure = ? AND record_id = ?), "
                 f"(SELECT status FROM records WHERE structure = ? AND record_id = ?) FROM structures WHERE "
                 f"name = ?{lock}", (b.structure, b.data["record_id"], b.structure, b.data["record_id"], b.structure))
                for b in (batch[i] for i in order)])
            backlog = int(rows[0][0][0])
            stored: dict[tuple[str, str], str] = {}  # records stored by this batch: their digests
            writes: list[tuple[str, tuple]] = []
            for i, found in zip(order, rows[1:]):
                b, (h, text) = batch[i], coded[i]
                rid = b.data["record_id"]
                if not found:
                    out[i] = StoreError(f"unknown structure {b.structure!r}")
                    continue
                version, old, status = found[0]
                if (b.structure, rid) in stored:  # the same record twice in one batch (a re-send)
                    old, status = stored[b.structure, rid], "pending"
                if b.config_version is not None and int(version) != b.config_version:
                    continue  # stale: checked against another config
                if status is not None and status != "gap":
                    out[i] = ("duplicate", backlog) if old == h else ConflictError(
                        f"record_id {rid!r} is already stored with different data; use a new id")
                    continue
                if max_backlog is not None and backlog >= max_backlog:
                    out[i] = ("full", backlog)
                    continue
                seq = "(SELECT next_seq FROM structures WHERE name = ?)"  # the number the statement before took
                writes.append(("UPDATE structures SET next_seq = next_seq + 1 WHERE name = ?", (b.structure,)))
                if status == "gap":  # a gap sent again
                    writes.append((f"UPDATE records SET received = {now}, digest = ?, data = ?, status = 'pending', "
                                   f"error = NULL, seq = {seq}, attempts = 0 WHERE structure = ? AND record_id = ?",
                                   (h, text, b.structure, b.structure, rid)))
                else:
                    writes.append((f"INSERT INTO records (structure, record_id, received, digest, data, status, seq) "
                                   f"VALUES (?, ?, {now}, ?, ?, 'pending', {seq})", (b.structure, rid, h, text,
                                                                                    b.structure)))
                stored[b.structure, rid] = h
                backlog += 1
                out[i] = ("stored", backlog)
            if writes:
                tx.many(writes + [(self.db.notify, ())] if self.db.notify else writes)
        if stored:
            self._work.set()
        return out

    @staticmethod
    def _backlog(tx: Tx) -> int:
        return int(tx.one("SELECT COALESCE(SUM(next_seq - folded_seq), 0) FROM structures")[0])

    def backlog(self) -> int:
        """Records stored and not yet folded, over every structure: the work queue's length."""
        with self.db.transaction() as tx:
            return self._backlog(tx)

    def record(self, structure: str, record_id: str) -> dict | None:
        rows = self.db.read("SELECT data FROM records WHERE structure = ? AND record_id = ?", (structure, record_id))
        return json.loads(rows[0][0]) if rows else None

    def records(self, structure: str, limit: int = -1, status: str | None = None) -> list[dict]:
        """The structure's records in arrival order: the latest `limit` (all when negative), of one status
        when given."""
        rows = self.db.read("SELECT * FROM (SELECT record_id, received, status, error, seq FROM records WHERE "
                            "structure = ? AND (CAST(? AS TEXT) IS NULL OR status = ?) ORDER BY received DESC, "
                            "seq DESC LIMIT ?) t ORDER BY received, seq",
                            (structure, status, status, limit if limit >= 0 else 1 << 62))
        return [{"record_id": r[0], "received": r[1], "status": r[2], "error": r[3]} for r in rows]

    def counts(self, structure: str) -> dict[str, int]:
        """Records of the structure by status."""
        return {s: int(n) for s, n in self.db.read(
            "SELECT status, COUNT(*) FROM records WHERE structure = ? GROUP BY status", (structure,))}

    def folded(self, structure: str) -> list[str]:
        """The structure's records up to its folded sequence (identified or failed), in arrival order."""
        return [r[0] for r in self.db.read(
            "SELECT r.record_id FROM records r JOIN structures s ON s.name = r.structure WHERE r.structure = ? AND "
            "r.seq <= s.folded_seq ORDER BY r.seq", (structure,))]

    # ---------------------------------------------------------------- the work queue
    def claim(self, owner: str, lease: float, max_attempts: int) -> Claim | None:
        """Claim the structure with estimates a dead instance left unpublished, else the one whose next
        unfolded record is the oldest (across every structure), among those whose lease is free; None
        when there is none. The claim bumps the epoch and leases the structure for `lease` s. Its record's
        attempts are counted: past `max_attempts` (the instances or workers that took it all died, or lost
        their lease) the record is failed here with that reason, and the claim has no record."""
        now, skip = self.db.now, self.db.skip_locked
        free = FREE.format(now=now)
        self.db.end_stalled(lease)  # a stopped instance's rows locked mid-pipeline would be skipped for ever
        # not durable: a claim lost in a crash of the database server may see its epoch issued again, and
        # the folded sequence still fences the second of two commits; a commit flushes the claim before it
        with self.db.transaction(durable=False) as tx:
            row = tx.one(f"SELECT s.name FROM estimates e JOIN structures s ON s.name = e.structure WHERE "
                         f"e.published = 0 AND {free} ORDER BY e.id LIMIT 1{skip}")
            row = row or tx.one(f"SELECT s.name FROM structures s JOIN records r ON r.structure = s.name AND "
                                f"r.seq = s.folded_seq + 1 WHERE {free} ORDER BY r.received, s.name LIMIT 1{skip}")
            if row is None:
                return None
            epoch, folded, config, version = tx.one(
                f"UPDATE structures SET epoch = epoch + 1, lease_owner = ?, lease_expires = {now} + ? WHERE name = ? "
                "RETURNING epoch, folded_seq, config, config_version", (owner, lease, row[0]))
            c = Claim(row[0], int(epoch), owner, config=json.loads(config), config_version=int(version))
            c.unpublished = [dict(json.loads(d), structure=c.structure, id=int(i), created=t) for i, t, d in tx.execute(
                "SELECT id, created, data FROM estimates WHERE structure = ? AND published = 0 ORDER BY id",
                (c.structure,)).rows]
            head = tx.one("UPDATE records SET attempts = attempts + 1 WHERE structure = ? AND seq = ? "
                          "RETURNING record_id, attempts", (c.structure, folded + 1))
            if head is None:
                return c
            if head[1] > max_attempts:
                c.gave_up = (f"identification abandoned {head[1] - 1} times: the instances or workers that took the "
                             f"record died or lost their lease while folding it (limit max_attempts = "
                             f"{max_attempts}); the record is failed")
                self._fold(tx, c, folded + 1, head[0], "failed", c.gave_up)
                return c
            c.seq, c.record_id = folded + 1, head[0]
            return c

    def wait_for_work(self, timeout: float) -> None:
        """Until a record is ingested (here, or on another instance: NOTIFY) or `timeout` s pass."""
        if self._work.wait(timeout):
            self._work.clear()

    def heartbeat(self, claims: list[Claim], lease: float) -> list[Claim]:
        """Extend the leases of these claims by `lease` s from now; returns the claims that are lost."""
        lost = []
        with self.db.transaction(durable=False) as tx:  # a renewal lost in a crash only shortens the lease
            for c in sorted(claims, key=lambda c: c.structure):  # rows locked in name order, as a batch of ingests
                if tx.execute(f"UPDATE structures SET lease_expires = {self.db.now} + ? WHERE name = ? AND epoch = ? "
                              "AND lease_owner = ?", (lease, c.structure, c.epoch, c.owner)).rowcount != 1:
                    lost.append(c)
        return lost

    def _fold(self, tx: Tx, c: Claim, seq: int, record_id: str, status: str, error: str | None) -> None:
        """Advance the structure past record `seq` (fenced by the claim's epoch), with the record's status."""
        last_error = None if error is None else f"record {record_id}: {error}"
        if tx.execute("UPDATE structures SET folded_seq = ?, last_error = ? WHERE name = ? AND epoch = ? AND "
                      "folded_seq = ?", (seq, last_error, c.structure, c.epoch, seq - 1)).rowcount != 1:
            raise Fenced(f"structure {c.structure!r}: the claim of epoch {c.epoch} on record {record_id} is no longer "
                         "the structure's (its lease was taken, or its config changed); nothing was committed")
        tx.execute("UPDATE records SET status = ?, error = ? WHERE structure = ? AND seq = ?",
                   (status, error, c.structure, seq))

    def commit(self, c: Claim, estimate: dict, posterior: dict | None = None, alerts: list[dict] = (),
               problem: str | None = None) -> tuple[int, float]:
        """Commit the claim's record folded: its estimate (unpublished), its status identified, the
        structure's posterior and its alerts, in one transaction; only while the claim holds (else Fenced).
        `problem` (e.g. an alert check that failed) is kept as the structure's last error. Returns the
        estimate's id and creation time."""
        with self.db.transaction() as tx:
            self._fold(tx, c, c.seq, c.record_id, "identified", None)
            if problem:
                tx.execute("UPDATE structures SET last_error = ? WHERE name = ?", (problem, c.structure))
            eid, created = tx.one(f"INSERT INTO estimates (structure, created, record_ids, data, published) VALUES "
                                  f"(?, {self.db.now}, ?, ?, 0) RETURNING id, created",
                                  (c.structure, json.dumps(estimate.get("record_ids", [c.record_id])),
                                   json.dumps(estimate)))
            if posterior is not None:
                tx.execute("INSERT INTO posteriors (structure, data, updated) VALUES (?, ?, ?) ON CONFLICT (structure) "
                           "DO UPDATE SET data = excluded.data, updated = excluded.updated",
                           (c.structure, json.dumps(posterior), created))
            for alert in alerts:
                tx.execute("INSERT INTO alerts (structure, created, data) VALUES (?, ?, ?)",
                           (c.structure, created, json.dumps(dict(alert, estimate_id=int(eid)))))
        return int(eid), float(created)

    def fail(self, c: Claim, error: str) -> None:
        """Fail the claim's record with the reason (fenced as commit) and move the structure past it."""
        with self.db.transaction() as tx:
            self._fold(tx, c, c.seq, c.record_id, "failed", error)

    def published(self, c: Claim, estimate_ids: list[int]) -> None:
        """Mark estimates published and release the claim's lease (if it is still the claim's)."""
        with self.db.transaction(durable=False) as tx:
            for eid in estimate_ids:
                tx.execute("UPDATE estimates SET published = 1 WHERE id = ?", (eid,))
            tx.execute("UPDATE structures SET lease_owner = NULL, lease_expires = NULL WHERE name = ? AND epoch = ?",
                       (c.structure, c.epoch))

    def release(self, c: Claim) -> None:
        """Give a claim up unfolded (the service is shutting down): its attempt is not counted."""
        with self.db.transaction() as tx:
            if tx.execute("UPDATE structures SET lease_owner = NULL, lease_expires = NULL WHERE name = ? AND "
                          "epoch = ?", (c.structure, c.epoch)).rowcount == 1 and c.seq is not None:
                tx.execute("UPDATE records SET attempts = attempts - 1 WHERE structure = ? AND seq = ? AND "
                           "attempts > 0", (c.structure, c.seq))

    def running(self, structure: str) -> tuple[str, str] | None:
        """The record a worker is folding now (its structure's lease held) and the instance that holds the
        lease, None when none is."""
        rows = self.db.read(f"SELECT r.record_id, s.lease_owner FROM structures s JOIN records r ON r.structure = "
                            f"s.name AND r.seq = s.folded_seq + 1 WHERE s.name = ? AND r.attempts > 0 AND "
                            f"s.lease_expires >= {self.db.now}", (structure,))
        return (rows[0][0], rows[0][1]) if rows else None

    # ---------------------------------------------------------------- chunks of streamed records
    def add_chunk(self, structure: str, record_id: str, index: int, count: int, data: dict, samples: int,
                  box: str) -> bool:
        """Store a chunk under its idempotent key (structure, record, index); False when it was stored already
        (recovered twice, or received by another instance too)."""
        with self.db.transaction() as tx:
            return tx.execute(f"INSERT INTO chunks (structure, record_id, idx, count, data, received, box, samples) "
                              f"VALUES (?, ?, ?, ?, ?, {self.db.now}, ?, ?) ON CONFLICT (structure, record_id, idx) "
                              "DO NOTHING", (structure, record_id, index, count, json.dumps(data), box,
                                             samples)).rowcount == 1

    def chunks(self, structure: str, record_id: str) -> list[dict]:
        return [json.loads(r[0]) for r in self.db.read(
            "SELECT data FROM chunks WHERE structure = ? AND record_id = ? ORDER BY idx", (structure, record_id))]

    def chunk_indices(self, structure: str, record_id: str) -> set[int]:
        return {int(r[0]) for r in self.db.read("SELECT idx FROM chunks WHERE structure = ? AND record_id = ?",
                                                (structure, record_id))}

    def streams(self, structure: str | None = None, record_id: str | None = None) -> list[StreamState]:
        """The streamed records whose chunks are stored (of one structure, or one record, when given)."""
        rows = self.db.read("SELECT structure, record_id, MAX(count), COUNT(*), SUM(samples), MAX(received), MAX(box) "
                            "FROM chunks WHERE (CAST(? AS TEXT) IS NULL OR structure = ?) AND "
                            "(CAST(? AS TEXT) IS NULL OR record_id = ?) GROUP BY structure, record_id "
                            "ORDER BY MAX(received)",
                            (structure, structure, record_id, record_id))
        return [StreamState(r[0], r[1], int(r[2]), int(r[3]), int(r[4]), float(r[5]), r[6]) for r in rows]

    def end_stream(self, structure: str, record_id: str, reason: str) -> str | None:
        """Drop a stream's chunks and remember the record as a gap (never identified, unless sent again):
        "gap"; "stored" when the record is stored already (the chunks were late copies of a completed
        stream: no gap); None when another instance ended or completed it first."""
        with self.db.transaction() as tx:
            if tx.execute("DELETE FROM chunks WHERE structure = ? AND record_id = ?", (structure, record_id)
                          ).rowcount == 0:
                return None
            row = tx.one("SELECT status FROM records WHERE structure = ? AND record_id = ?", (structure, record_id))
            if row and row[0] != "gap":
                return "stored"
            self._gap(tx, structure, record_id, reason)
            return "gap"

    def add_gap(self, structure: str, record_id: str, error: str) -> None:
        """Remember a streamed record that cannot be completed (never identified)."""
        with self.db.transaction() as tx:
            self._gap(tx, structure, record_id, error)

    def _gap(self, tx: Tx, structure: str, record_id: str, error: str) -> None:
        tx.execute(f"INSERT INTO records (structure, record_id, received, digest, data, status, error) VALUES "
                   f"(?, ?, {self.db.now}, '', '{{}}', 'gap', ?) ON CONFLICT (structure, record_id) DO NOTHING",
                   (structure, record_id, error))

    # ---------------------------------------------------------------- estimates, alerts, posteriors
    def posterior(self, structure: str) -> dict | None:
        """The structure's posterior (hysid.sequential.Posterior.to_dict), None before its first estimate."""
        rows = self.db.read("SELECT data FROM posteriors WHERE structure = ?", (structure,))
        return json.loads(rows[0][0]) if rows else None

    def estimates(self, structure: str, since: float | None = None, until: float | None = None,
                  limit: int = -1) -> list[dict]:
        """Estimates created between since and until, oldest first: the latest `limit` of them (all when
        negative)."""
        rows = self.db.read("SELECT * FROM (SELECT id, created, data FROM estimates WHERE structure = ? AND "
                            "created >= ? AND created <= ? ORDER BY id DESC LIMIT ?) t ORDER BY id",
                            (structure, since or 0.0, until or 1e300, limit if limit >= 0 else 1 << 62))
        return [dict(json.loads(r[2]), id=int(r[0]), created=float(r[1])) for r in rows]

    def latest_estimate(self, structure: str) -> dict | None:
        rows = self.db.read("SELECT id, created, data FROM estimates WHERE structure = ? ORDER BY id DESC LIMIT 1",
                            (structure,))
        return dict(json.loads(rows[0][2]), id=int(rows[0][0]), created=float(rows[0][1])) if rows else None

    def alerts(self, structure: str, limit: int = -1) -> list[dict]:
        """The latest `limit` alerts (all when negative), oldest first."""
        return [json.loads(r[0]) for r in self.db.read(
            "SELECT data FROM (SELECT id, data FROM alerts WHERE structure = ? ORDER BY id DESC LIMIT ?) t ORDER BY id",
            (structure, limit if limit >= 0 else 1 << 62))]

    def close(self) -> None:
        self.db.close()


def statements(sql: str) -> list[str]:
    """The statements of a migration file: separated by ';' at a line's end, comments dropped."""
    lines = [line for line in sql.splitlines() if not line.lstrip().startswith("--")]
    parts = (s.strip().rstrip(";").strip() for s in "\n".join(lines).split(";\n"))
    return [s for s in parts if s]


def open_store(url: str | Path, lease: float | None = LEASE) -> Store:
    """The store at `url`: postgresql://... (or postgres://...) for a shared PostgreSQL database, else a
    SQLite file (created with its folder), or ":memory:". On PostgreSQL a transaction idle for `lease` s
    is ended by the server, so a stopped instance's locks last no longer than its leases (None: no bound,
    for a migration's copy, which reads its source between its statements)."""
    text = str(url)
    if text.startswith(("postgresql://", "postgres://")):
        from hysid_service.db_postgres import PostgresBackend
        return Store(PostgresBackend(text, idle=lease))
    from hysid_service.db_sqlite import SqliteBackend
    return Store(SqliteBackend(text))
