"""Ingests committed together (group commit, the burst of docs/performance.md) on both stores: every record of a
batch gets its own outcome and is stored once, a commit that fails acknowledges none of its batch, and a record
checked against a config that changed before its commit is checked again against the new one."""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager

import pytest

from hysid import Building
from hysid_service.configs import Configs
from hysid_service.groupcommit import GroupCommit
from hysid_service.payloads import parse_config
from hysid_service.pipeline import Pipeline, Publisher
from hysid_service.schema import Limits, SchemaError, dumps
from hysid_service.store import ConflictError, Ingest, StoreError, open_store

CONFIG = {"building": Building.paper().to_dict(), "identify": ["k[1]"], "measured": ["a[1]"]}


def _record(rid: str, value: float = 0.3, channel: str = "a[1]") -> dict:
    return {"record_id": rid, "dt": 0.02, "t0": 0.0, "ag": [0.1, 0.2] * 32, "channels": {channel: [value, 0.4] * 32}}


@pytest.fixture
def store(store_url):
    s = open_store(store_url)
    yield s
    s.close()


@contextmanager
def failing_commits(store):
    """Every transaction of `store` runs its statements and then fails instead of committing, as a commit the
    database refuses (disk full, the server gone)."""
    real = store.db.transaction

    @contextmanager
    def transaction(*args, **kwargs):
        with real(*args, **kwargs) as tx:
            yield tx
            tx.rollback()
        raise StoreError("storage refused the write (disk full); nothing was stored")
    store.db.transaction = transaction
    try:
        yield
    finally:
        store.db.transaction = real


def test_a_batch_gives_each_record_its_outcome_and_stores_each_once(store):
    for s in ("a", "b"):
        store.put_config(s, CONFIG)
    version = int(store.config("a")[1])
    batch = [Ingest("b", _record("r1")), Ingest("a", _record("r1")), Ingest("a", _record("r2")),
             Ingest("a", _record("r1")),  # the same record again in the batch (a re-send): a duplicate
             Ingest("a", _record("r2", 0.9)),  # another record under r2's id: refused
             Ingest("c", _record("r1")),  # no such structure
             Ingest("b", _record("r2"), version + 1),  # checked against another config: stale, not stored
             Ingest("b", _record("r3"), version)]
    out = store.ingest_batch(batch)
    # taken in structure order (the rows' lock order), each structure's in the batch's order
    assert out[:4] == [("stored", 3), ("stored", 1), ("stored", 2), ("duplicate", 2)]
    assert isinstance(out[4], ConflictError) and isinstance(out[5], StoreError)
    assert out[6] == ("stale", 0) and out[7] == ("stored", 4)
    assert [r["record_id"] for r in store.records("a")] == ["r1", "r2"]  # in the batch's order, each once
    assert [r["record_id"] for r in store.records("b")] == ["r1", "r3"]
    assert store.record("a", "r2")["channels"]["a[1]"] == [0.3, 0.4] * 32 and store.backlog() == 4
    # alone again: a duplicate, and the queue bound counts what the batch stored before it
    assert store.ingest_batch([Ingest("a", _record("r1")), Ingest("a", _record("r4")), Ingest("b", _record("r5"))],
                              max_backlog=5) == [("duplicate", 4), ("stored", 5), ("full", 5)]
    assert store.claim("w", 30, 3).record_id in ("r1",)  # the oldest first, numbered in order


def test_a_failed_commit_acknowledges_none_of_its_batch(store):
    store.put_config("a", CONFIG)
    commits = GroupCommit(lambda batch: store.ingest_batch(batch), max_items=64, parallel=1)
    outcomes: dict[str, object] = {}

    def send(rid: str) -> None:
        try:
            outcomes[rid] = commits.submit(Ingest("a", _record(rid)))
        except StoreError as exc:
            outcomes[rid] = exc
    with failing_commits(store):
        threads = [threading.Thread(target=send, args=(f"r{i}",)) for i in range(12)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(10)
    assert len(outcomes) == 12 and all(isinstance(o, StoreError) for o in outcomes.values())
    assert store.records("a") == [] and store.backlog() == 0  # nothing of any batch was kept
    outcomes.clear()
    threads = [threading.Thread(target=send, args=(f"r{i}",)) for i in range(12)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert sorted(outcomes.values()) == [("stored", n) for n in range(1, 13)]  # sent again: each stored once
    assert sorted(r["record_id"] for r in store.records("a")) == sorted(f"r{i}" for i in range(12))


def test_ingests_that_wait_meanwhile_are_committed_together():
    batches: list[list[int]] = []
    release = threading.Event()

    def commit(items: list[int]) -> list[object]:
        batches.append(items)
        if len(batches) == 1:
            release.wait(5)  # the first batch holds the commit while the others arrive
        return [ValueError(f"refused {i}") if i == 7 else i * 10 for i in items]
    commits = GroupCommit(commit, max_items=4, parallel=1)
    got: dict[int, object] = {}

    def send(i: int) -> None:
        try:
            got[i] = commits.submit(i)
        except ValueError as exc:
            got[i] = str(exc)
    first = threading.Thread(target=send, args=(0,))
    first.start()
    while not batches:
        time.sleep(0.001)
    rest = [threading.Thread(target=send, args=(i,)) for i in range(1, 11)]
    for t in rest:
        t.start()
    time.sleep(0.2)
    release.set()
    for t in [first, *rest]:
        t.join(10)
    assert got == {i: ("refused 7" if i == 7 else i * 10) for i in range(11)}  # each its own outcome
    assert batches[0] == [0] and [len(b) for b in batches[1:]] == [4, 4, 2]  # the 10 waiting: in 3 batches
    assert sorted(i for b in batches for i in b) == list(range(11))


def test_a_record_checked_against_a_config_changed_meanwhile_is_checked_again(store):
    limits = Limits()
    configs = Configs(store, limits)
    configs.put("a", parse_config(CONFIG, limits))
    pipeline = Pipeline(store, configs, limits, Publisher(), "test")
    assert pipeline.ingest("a", dumps(_record("r1")))["status"] == "stored"  # the config cached at its put
    Configs(store, limits).put("a", parse_config(dict(CONFIG, measured=["a[2]"]), limits))  # another instance
    with pytest.raises(SchemaError, match="not among the structure's measured channels"):
        pipeline.ingest("a", dumps(_record("r2")))  # valid for the cached config, not the store's
    assert pipeline.ingest("a", dumps(_record("r3", channel="a[2]")))["status"] == "stored"
    assert [r["record_id"] for r in store.records("a")] == ["r1", "r3"]
