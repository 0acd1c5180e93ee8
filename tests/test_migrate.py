"""The store's schema and its copies: a database of the service before versioned migrations is brought up
to date in place (its records numbered in arrival order, its pending ones still to fold), and `hysid db
migrate` copies a store SQLite -> PostgreSQL -> SQLite with every row, sequence and id."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
from contextlib import closing

import pytest

from hysid import Building
from hysid_service.migrate import TABLES, copy_store
from hysid_service.store import open_store

CONFIG = {"building": Building.paper().to_dict(), "identify": ["k[1]"], "measured": ["a[1]"]}
#: the embedded store's schema as the service of issues 4-11 made it (service/store.py before issue 17)
LEGACY = """
CREATE TABLE structures (name TEXT PRIMARY KEY, config TEXT NOT NULL, updated REAL NOT NULL);
CREATE TABLE records (structure TEXT NOT NULL, record_id TEXT NOT NULL, received REAL NOT NULL, digest TEXT NOT NULL,
    data TEXT NOT NULL, status TEXT NOT NULL, error TEXT, PRIMARY KEY (structure, record_id));
CREATE TABLE chunks (structure TEXT NOT NULL, record_id TEXT NOT NULL, idx INTEGER NOT NULL, count INTEGER NOT NULL,
    data TEXT NOT NULL, received REAL NOT NULL, PRIMARY KEY (structure, record_id, idx));
CREATE TABLE estimates (id INTEGER PRIMARY KEY AUTOINCREMENT, structure TEXT NOT NULL, created REAL NOT NULL,
    record_ids TEXT NOT NULL, data TEXT NOT NULL);
CREATE TABLE alerts (id INTEGER PRIMARY KEY AUTOINCREMENT, structure TEXT NOT NULL, created REAL NOT NULL,
    data TEXT NOT NULL);
CREATE INDEX estimates_by_structure ON estimates (structure, created);
CREATE TABLE posteriors (structure TEXT PRIMARY KEY, data TEXT NOT NULL, updated REAL NOT NULL);
"""


def _record(rid: str) -> dict:
    return {"record_id": rid, "dt": 0.02, "ag": [0.1, 0.2] * 32, "channels": {"a[1]": [0.3, 0.4] * 32}}


def test_a_database_of_the_earlier_service_is_brought_up_to_date_in_place(tmp_path):
    db = tmp_path / "old.sqlite"
    with closing(sqlite3.connect(db)) as con:
        con.executescript(LEGACY)
        con.execute("INSERT INTO structures VALUES ('b1', ?, 1.0)", (json.dumps(CONFIG),))
        for i, (rid, status) in enumerate([("r0", "identified"), ("r1", "failed"), ("g", "gap"), ("r2", "pending"),
                                           ("r3", "pending")]):
            con.execute("INSERT INTO records VALUES ('b1', ?, ?, 'h', ?, ?, NULL)",
                        (rid, 10.0 + i, json.dumps(_record(rid)), status))
        con.execute("INSERT INTO estimates (structure, created, record_ids, data) VALUES ('b1', 11, '[\"r0\"]', '{}')")
        con.commit()
    store = open_store(db)
    try:
        assert store.version() == 2
        assert store.folded("b1") == ["r0", "r1"] and store.backlog() == 2
        claim = store.claim("me", 30, 3)
        assert (claim.record_id, claim.seq) == ("r2", 3) and claim.unpublished == []  # earlier ones were published
        assert store.ingest("b1", _record("r4"))[0] == "stored"
        assert [r["record_id"] for r in store.records("b1")] == ["r0", "r1", "g", "r2", "r3", "r4"]
    finally:
        store.close()
    reopened = open_store(db)  # migrations run once
    assert reopened.version() == 2 and reopened.backlog() == 3
    reopened.close()


def _fill(url: str) -> None:
    """A store with two structures, records folded and waiting, an estimate, an alert, a posterior, a chunk."""
    s = open_store(url)
    try:
        for name in ("b1", "b2"):
            s.put_config(name, CONFIG)
        for rid in ("r1", "r2", "r3"):
            s.ingest("b1", _record(rid))
        s.ingest("b2", _record("x1"))
        c = s.claim("me", 30, 3)
        eid, _ = s.commit(c, {"record_ids": [c.record_id], "parameters": {"k[1]": 1.0}}, {"names": ["k[1]"]},
                          [{"parameter": "k[1]"}])
        s.published(c, [eid])
        s.add_chunk("b2", "s1", 0, 2, {"ag": [1.0]}, 1, "box1")
        s.add_gap("b2", "g1", "stream incomplete")
    finally:
        s.close()


def _rows(url: str) -> dict[str, list[tuple]]:
    s = open_store(url)
    try:
        return {t: [tuple(r) for r in s.db.read(f"SELECT {', '.join(c)} FROM {t} ORDER BY {o}")]
                for t, (c, o) in TABLES.items()}
    finally:
        s.close()


@pytest.mark.postgres
def test_db_migrate_copies_sqlite_to_postgresql_and_back(tmp_path, postgres_server):
    first, pg, back = str(tmp_path / "laptop.sqlite"), postgres_server.database("migrated"), str(tmp_path / "b.sqlite")
    _fill(first)

    def migrate(src: str, dst: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "hysid.cli", "db", "migrate", src, dst], capture_output=True,
                              text=True, timeout=120)
    out = migrate(first, pg)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == {"structures": 2, "records": 5, "chunks": 1, "estimates": 1, "alerts": 1,
                                      "posteriors": 1}
    assert copy_store(pg, back)["records"] == 5  # the command's function, without a second interpreter
    original, copied = _rows(first), _rows(back)
    for table in TABLES:
        assert copied[table] == original[table], table
    with pytest.raises(ValueError, match="already holds 2 structures"):  # refused, nothing changed
        copy_store(first, pg)
    s = open_store(pg)
    try:  # the copy goes on where the original stood: the next record, the next ids
        assert s.claim("other", 30, 3).record_id == "r2"
        assert s.ingest("b1", _record("r4")) == ("stored", 4)
        c = s.claim("other2", 30, 3)
        assert c.structure == "b2" and c.record_id == "x1"
        assert s.commit(c, {"record_ids": ["x1"]})[0] == 2
    finally:
        s.close()
