"""`hysid db migrate SOURCE TARGET`: copy a store into another, SQLite <-> PostgreSQL, so that a laptop's
deployment can grow onto a shared database (and back). Both are brought to the latest schema first; the
copy keeps every row, its sequence numbers and ids, and releases every lease."""

from __future__ import annotations

from hysid_service.db import redacted
from hysid_service.store import Store, open_store

#: the tables and columns a store holds at the latest migration, with the key that orders a copy
TABLES = {
    "structures": (["name", "config", "updated", "config_version", "next_seq", "folded_seq", "epoch", "last_error"],
                   "name"),
    "records": (["structure", "record_id", "received", "digest", "data", "status", "error", "seq", "attempts"],
                "structure, record_id"),
    "chunks": (["structure", "record_id", "idx", "count", "data", "received", "box", "samples"],
               "structure, record_id, idx"),
    "estimates": (["id", "structure", "created", "record_ids", "data", "published"], "id"),
    "alerts": (["id", "structure", "created", "data"], "id"),
    "posteriors": (["structure", "data", "updated"], "structure"),
}
BATCH = 500


def copy_store(source: str, target: str) -> dict[str, int]:
    """Copy every row of the store at `source` into the one at `target` (made if new), in one transaction
    on the target; the rows copied per table. ValueError when the target already holds a structure."""
    if str(source) == str(target):
        raise ValueError("source and target are the same store")
    src = open_store(source)
    try:
        dst = open_store(target, lease=None)  # one transaction that reads the source between its statements
        try:
            held = dst.structures()
            if held:
                raise ValueError(f"the target store {redacted(target)} already holds {len(held)} structures "
                                 f"({', '.join(held[:3])}{', ...' if len(held) > 3 else ''}); copy into an empty store")
            return _copy(src, dst)
        finally:
            dst.close()
    finally:
        src.close()


def _copy(src: Store, dst: Store) -> dict[str, int]:
    counts = {}
    with dst.db.transaction() as tx:
        for table, (columns, order) in TABLES.items():
            names = ", ".join(columns)
            insert = f"INSERT INTO {table} ({names}) VALUES ({', '.join('?' * len(columns))})"
            counts[table] = 0
            while True:
                rows = src.db.read(f"SELECT {names} FROM {table} ORDER BY {order} LIMIT ? OFFSET ?",
                                   (BATCH, counts[table]))
                for row in rows:
                    tx.execute(insert, tuple(row))
                counts[table] += len(rows)
                if len(rows) < BATCH:
                    break
        for table in ("estimates", "alerts"):  # the next ids follow the copied ones
            tx.execute(dst.db.next_id_sql(table))
    return counts
