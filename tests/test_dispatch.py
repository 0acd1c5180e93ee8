"""The service's parts without a network, on both stores (SQLite, PostgreSQL): the work queue (arrival
order, oldest first across structures, one claim per structure, fencing, bounded attempts, publication
left by a dead instance), concurrent instances folding every record exactly once, stream assembly that
never retries forever, an estimate committed is never marked failed, a client that retries on codes."""

from __future__ import annotations

import json
import logging
import threading
import time

import pytest
from service_helpers import streams_rig

from hysid import Building
from hysid.estimate import Estimate
from hysid_service.client import Client, ServiceError
from hysid_service.configs import Configs
from hysid_service.jobs import JobResult
from hysid_service.payloads import parse_config
from hysid_service.pipeline import Pipeline, Publisher
from hysid_service.schema import Limits, zenoh_config
from hysid_service.server import Service
from hysid_service.store import Fenced, StoreError, open_store
from hysid_service.streams import Streams

CONFIG = {"building": Building.paper().to_dict(), "identify": ["k[1]"], "measured": ["a[1]"]}


def _record(rid: str, value: float = 0.3) -> dict:
    return {"record_id": rid, "dt": 0.02, "ag": [0.1, 0.2] * 32, "channels": {"a[1]": [value, 0.4] * 32}}


@pytest.fixture
def store(store_url):
    s = open_store(store_url)
    yield s
    s.close()


def _estimate(rid: str) -> dict:
    """An estimate's payload as a fold would commit it (the fields an Estimate needs, empty)."""
    from hysid.estimate import FIT_FIELDS
    return dict({f: None for f in FIT_FIELDS}, parameters={"k[1]": 2e5}, record_ids=[rid], alerts=[])


def test_claims_follow_arrival_order_oldest_first_one_claim_per_structure(store):
    for s in ("a", "b"):
        store.put_config(s, CONFIG)
    for s, r in [("a", "a1"), ("a", "a2"), ("b", "b1"), ("a", "a3"), ("b", "b2")]:
        assert store.ingest(s, _record(r))[0] == "stored"
    assert store.backlog() == 5
    first = store.claim("w1", 30, 3)
    assert (first.structure, first.record_id, first.seq) == ("a", "a1", 1)
    second = store.claim("w2", 30, 3)
    assert (second.structure, second.record_id) == ("b", "b1")  # a's next waits for a1: b's oldest is next
    assert store.claim("w3", 30, 3) is None  # both structures are claimed: nothing may start
    assert store.running("a") == ("a1", "w1") and store.running("b") == ("b1", "w2")
    store.commit(second, _estimate("b1"))
    store.published(second, [])
    assert store.claim("w2", 30, 3).record_id == "b2"
    store.fail(first, "a reason")
    store.published(first, [])
    nxt = store.claim("w1", 30, 3)
    assert nxt.record_id == "a2" and store.folded("a") == ["a1"] and store.last_error("a") == "record a1: a reason"
    assert store.backlog() == 3 and store.counts("a") == {"failed": 1, "pending": 2}


def test_a_claim_whose_lease_was_taken_or_whose_config_changed_cannot_commit(store):
    store.put_config("a", CONFIG)
    store.ingest("a", _record("r1"))
    paused = store.claim("w1", 0.05, 3)
    time.sleep(0.2)  # its lease runs out (the database's clock) while it is paused
    taker = store.claim("w2", 30, 3)
    assert taker.record_id == "r1" and taker.epoch == paused.epoch + 1
    assert store.heartbeat([paused], 30) == [paused]  # the paused one learns it lost the lease
    with pytest.raises(Fenced, match="no longer the structure's"):
        store.commit(paused, _estimate("r1"))
    store.put_config("a", dict(CONFIG, forgetting=0.01))  # a config change bumps the epoch too
    with pytest.raises(Fenced):
        store.commit(taker, _estimate("r1"))
    again = store.claim("w3", 30, 3)
    assert again.record_id == "r1" and again.config["forgetting"] == 0.01
    eid, _ = store.commit(again, _estimate("r1"))
    assert [e["id"] for e in store.estimates("a")] == [eid] and store.counts("a") == {"identified": 1}


def test_a_record_that_keeps_killing_its_workers_is_failed_with_the_reason(store):
    store.put_config("a", CONFIG)
    store.ingest("a", _record("poison"))
    store.ingest("a", _record("next"))
    for _ in range(3):  # three claims die without a word: their leases run out
        assert store.claim("w", 0.01, 3).record_id == "poison"
        time.sleep(0.05)
    claim = store.claim("w", 30, 3)
    assert claim.record_id is None and "abandoned 3 times" in claim.gave_up and "max_attempts = 3" in claim.gave_up
    store.published(claim, [])
    assert store.records("a")[0]["status"] == "failed" and "abandoned 3 times" in store.records("a")[0]["error"]
    assert store.claim("w", 30, 3).record_id == "next"


def test_a_released_claim_does_not_count_as_an_attempt(store):
    store.put_config("a", CONFIG)
    store.ingest("a", _record("r"))
    for _ in range(5):  # shutdowns during the job
        store.release(store.claim("w", 30, 1))
    assert store.claim("w", 30, 1).record_id == "r"


def test_estimates_a_dead_instance_left_unpublished_are_published_by_the_next_claim(store):
    store.put_config("a", CONFIG)
    store.ingest("a", _record("r1"))
    dead = store.claim("dead", 0.05, 3)
    eid, _ = store.commit(dead, _estimate("r1"))  # committed; the instance dies before it publishes
    time.sleep(0.2)
    published = []
    pipeline = Pipeline(store, Configs(store, Limits()), Limits(), Publisher(), "successor")
    pipeline.publisher.put = lambda k, p: published.append((k, p))
    claim = store.claim("successor", 30, 3)
    assert [e["id"] for e in claim.unpublished] == [eid] and claim.record_id is None
    pipeline.serve(0, claim)
    assert [(k, p["id"]) for k, p in published] == [("hysid/a/estimate", eid)]
    assert store.claim("other", 30, 3) is None  # marked published: no one publishes it again



@pytest.mark.postgres
@pytest.mark.parametrize("where", ["between statements", "inside a pipeline"])
def test_an_instance_stopped_inside_a_transaction_keeps_its_structure_no_longer_than_its_lease(postgres_server, where):
    """A stopped instance (SIGSTOP) keeps the row locks of the transaction it was in, and claims skip a
    locked structure: the server ends a transaction idle for the lease, and another instance takes it. Stopped
    inside a pipeline (before its sync, as an ingest batch may be), the server waits on the client instead, which
    no timeout ends: the next claim ends that session (Backend.end_stalled)."""
    lease = 1.0
    # the URL's own session options stay beside the bound (a connection keyword would replace them)
    url = postgres_server.database() + "?options=-c%20statement_timeout%3D12345"
    stopped, other = open_store(url, lease), open_store(url, lease)
    try:
        assert stopped.db.read("SELECT current_setting('statement_timeout'), "
                               "current_setting('idle_in_transaction_session_timeout')") == [("12345ms", "1s")]
        stopped.put_config("a", CONFIG)
        stopped.ingest("a", _record("r"))
        assert stopped.claim("stopped", lease, 3).record_id == "r"
        resume, outcome = threading.Event(), []

        def stopped_in_its_heartbeat() -> None:
            try:
                with stopped.db.transaction(durable=False) as tx:
                    if where == "inside a pipeline":
                        with tx.cursor.connection.pipeline():
                            tx.execute("UPDATE structures SET lease_expires = lease_expires WHERE name = ?", ("a",))
                            resume.wait(30)  # stopped before the pipeline's sync
                    else:
                        tx.execute("UPDATE structures SET lease_expires = lease_expires WHERE name = ?", ("a",))
                        resume.wait(30)  # stopped between two statements of the transaction
                    tx.execute("SELECT 1")
                outcome.append("committed")
            except StoreError as exc:
                outcome.append(str(exc))
        t = threading.Thread(target=stopped_in_its_heartbeat)
        t.start()
        start, claim = time.monotonic(), None
        while claim is None and time.monotonic() - start < 15:
            time.sleep(0.1)
            claim = other.claim("other", lease, 3)
        taken = time.monotonic() - start
        resume.set()
        t.join(10)
        assert claim is not None and claim.record_id == "r", "the stopped instance's lock kept the structure"
        assert taken < 4 * lease, taken
        assert outcome and outcome[0] != "committed" and "nothing was stored" in outcome[0], outcome
    finally:
        stopped.close()
        other.close()

@pytest.mark.parametrize("instances", [2])
def test_concurrent_instances_fold_every_record_exactly_once_in_arrival_order(store_url, instances):
    """Two stores on one database (two instances), two workers each, claiming and committing as fast as
    they can while records arrive; some workers pause past their lease. Every record is folded once, in
    its structure's arrival order, and fenced commits keep nothing."""
    stores = [open_store(store_url) for _ in range(instances)]
    structures = [f"s{i}" for i in range(6)]
    for s in structures:
        stores[0].put_config(s, CONFIG)
    fenced, folded, lock = [], {s: [] for s in structures}, threading.Lock()
    done = threading.Event()

    def worker(store, name, pause_every):
        n = 0
        while not done.is_set():
            c = store.claim(name, 0.3, 100)
            if c is None or c.record_id is None:
                if c is not None:
                    store.published(c, [])
                time.sleep(0.005)
                continue
            n += 1
            if pause_every and n % pause_every == 0:
                time.sleep(0.5)  # paused past the lease: another worker folds the record meanwhile
            try:
                eid, _ = store.commit(c, _estimate(c.record_id))
                with lock:
                    folded[c.structure].append(c.record_id)
                store.published(c, [eid])
            except Fenced:
                with lock:
                    fenced.append(c.record_id)

    threads = [threading.Thread(target=worker, args=(st, f"i{k}w{w}", 7 if w == 0 else 0))
               for k, st in enumerate(stores) for w in range(2)]
    for t in threads:
        t.start()
    sent = {s: [f"{s}-{j}" for j in range(12)] for s in structures}
    for j in range(12):
        for k, s in enumerate(structures):
            assert stores[(j + k) % instances].ingest(s, _record(sent[s][j], float(j)))[0] == "stored"
    end = time.time() + 60
    while sum(map(len, folded.values())) < 72 and time.time() < end:
        time.sleep(0.05)
    done.set()
    for t in threads:
        t.join()
    try:
        assert folded == sent  # each once, in arrival order
        assert fenced  # the pauses past the lease did happen, and their commits were refused
        for s in structures:
            assert stores[1].folded(s) == sent[s]
            assert [e["record_ids"] for e in stores[1].estimates(s)] == [[r] for r in sent[s]]
    finally:
        for st in stores:
            st.close()


def _chunks(rid: str, n: int = 3, value: float = 0.1) -> list[bytes]:
    # chunks of 22 samples: 3 make a record of a fit's fewest or more (hysid.problem.MIN_SAMPLES)
    return [json.dumps({"record_id": rid, "index": i, "count": n, "dt": 0.02, "ag": [value, 0.2] * 11,
                        "channels": {"a[1]": [0.3, 0.4] * 11}}).encode() for i in range(n)]


@pytest.fixture
def streams(tmp_path):
    yield from streams_rig(tmp_path / "db.sqlite", CONFIG)


def test_stream_of_an_id_stored_with_other_data_is_refused_once_not_retried(streams, caplog):
    st, store, sent = streams
    for c in _chunks("r1"):
        st.on_chunk("hysid/b1/stream/box1", c)
    assert store.records("b1")[0]["status"] == "pending"
    for c in _chunks("r1", value=9.0):  # the same id, other data
        st.on_chunk("hysid/b1/stream/box1", c)
    receipts = [p for k, p in sent if k == "hysid/b1/receipt/box1"]
    assert [r["status"] for r in receipts] == ["stored", "refused"] and receipts[1]["code"] == "conflict"
    assert store.streams() == []  # chunks dropped, nothing left to retry
    caplog.clear()
    with caplog.at_level(logging.WARNING, "hysid.service"):
        for _ in range(3):
            st.sweep()
    assert not caplog.records  # the janitor has nothing to say


def test_chunks_received_by_every_instance_make_one_record_and_one_receipt(streams):
    """Two instances on one store both receive every chunk: the chunks are stored once (idempotent key),
    the record admitted once, the box gets one receipt; the copy of the last chunk that reaches the
    second instance after the record completed is dropped at the gap timeout, quietly."""
    st, store, sent = streams
    other = Streams(store, st.configs, st.limits, st.pipeline, st.publisher, gap_timeout=0.0)
    for c in _chunks("r9"):
        st.on_chunk("hysid/b1/stream/box1", c)
        other.on_chunk("hysid/b1/stream/box1", c)
    assert [r["record_id"] for r in store.records("b1")] == ["r9"]
    assert [(s.record_id, s.stored) for s in store.streams()] == [("r9", 1)]  # the late copy
    time.sleep(0.01)
    other.sweep()
    assert store.streams() == [] and store.counts("b1") == {"pending": 1}
    assert [p["status"] for k, p in sent if k == "hysid/b1/receipt/box1"] == ["stored"]
    assert not [p for k, p in sent if k == "hysid/b1/status/events"]


def test_complete_stream_not_admitted_is_retried_until_its_deadline_then_refused(streams, monkeypatch, caplog):
    st, store, sent = streams

    def locked(*args, **kwargs):
        raise StoreError("storage refused the write (database is locked); nothing was stored")
    monkeypatch.setattr(st.pipeline, "admit", locked)
    caplog.clear()
    with caplog.at_level(logging.WARNING, "hysid.service"):
        for c in _chunks("r2"):
            st.on_chunk("hysid/b1/stream/box1", c)
        for _ in range(5):
            st.sweep()  # retried, quietly
        assert len(caplog.records) == 1 and "not admitted yet" in caplog.records[0].getMessage()
        st.admit_timeout = 0.0
        st.sweep()
    receipt = [p for k, p in sent if k == "hysid/b1/receipt/box1"][-1]
    assert receipt["status"] == "refused" and receipt["code"] == "storage" and "locked" in receipt["error"]
    assert store.streams() == []
    assert store.records("b1")[0]["status"] == "gap"
    events = [p for k, p in sent if k == "hysid/b1/status/events"]  # the README's status/events payloads
    assert events == [{"record_id": "r2", "gap": events[0]["gap"]}] and "locked" in events[0]["gap"]


def test_stream_limits_name_themselves(streams):
    st, store, sent = streams
    st.limits = Limits(max_streams=2, max_samples=30)
    for rid in ("x1", "x2", "x3"):
        st.on_chunk("hysid/b1/stream/box1", _chunks(rid)[0])
    refused = [p for k, p in sent if k.endswith("receipt/box1")]
    assert len(refused) == 1 and refused[0]["code"] == "limit" and "max_streams = 2" in refused[0]["error"]
    st.on_chunk("hysid/b1/stream/box1", _chunks("x1")[1])  # 44 samples in x1 now
    assert "max_samples = 30" in sent[-1][1]["error"]
    events = [p for k, p in sent if k == "hysid/b1/status/events"]  # each refused chunk, with its code
    assert [e["code"] for e in events] == ["limit", "limit"] and "max_streams = 2" in events[0]["error"]


def test_committed_estimate_is_never_marked_failed(tmp_path, monkeypatch):
    """Publication and alert failures after the commit leave the record identified (issue 9, point 7)."""
    store = open_store(tmp_path / "db.sqlite")
    try:
        store.put_config("b1", CONFIG)
        store.ingest("b1", _record("r1"))

        class Broken:
            def put(self, *a, **k):
                raise RuntimeError("session closed")
        pipeline = Pipeline(store, Configs(store, Limits()), Limits(), Publisher(), "me")
        pipeline.publisher.session = Broken()
        import hysid_service.pipeline as pl
        monkeypatch.setattr(pl, "alert_payloads", lambda *a: (_ for _ in ()).throw(RuntimeError("alert")))
        claim = store.claim("me", 30, 3)
        est = Estimate.from_json(_estimate("r1"))
        assert pipeline.finish(claim, JobResult(est)) == [1]  # the publication failed, and was logged
        assert store.records("b1")[0]["status"] == "identified"
        assert "alert check failed" in store.last_error("b1")
        with pytest.raises(Fenced):  # e.g. a worker that died after: the record was folded already
            pipeline.finish(claim, JobResult(error="a late failure report"))
        assert store.records("b1")[0]["status"] == "identified"
        with pytest.raises(Fenced):
            nan = dict(_estimate("r1"), parameters={"k[1]": float("nan")})
            pipeline.finish(claim, JobResult(Estimate.from_json(nan)))
        assert len(store.estimates("b1")) == 1
    finally:
        store.close()


def test_client_retries_on_codes_and_does_not_sleep_after_the_last_try(monkeypatch):
    import hysid_service.client as client
    sleeps = []
    monkeypatch.setattr(client.time, "sleep", sleeps.append)
    c = Client.__new__(Client)
    answers = iter([ServiceError("x", "queue_full"), ServiceError("y", "rate_limit"), ServiceError("z", "storage")])

    def request(*a, **k):
        raise next(answers)
    c.request = request
    with pytest.raises(ServiceError, match="not acknowledged after 3 tries: z") as err:
        c.send("b1", {"record_id": "r"}, retries=2, backoff=0.5)
    assert sleeps == [0.5, 1.0] and err.value.code == "storage"
    sleeps.clear()
    c.request = lambda *a, **k: (_ for _ in ()).throw(ServiceError("bad", "bad_request"))
    with pytest.raises(ServiceError, match="bad"):
        c.send("b1", {"record_id": "r"}, retries=5)
    assert sleeps == []  # a refusal that sending again cannot change is not retried


def test_listings_are_bounded_to_the_latest(tmp_path):
    svc = Service(tmp_path / "db.sqlite", zenoh_config(), limits=Limits(max_listing=3))  # not started
    try:
        svc.configs.put("b1", parse_config(CONFIG, svc.limits))
        for i in range(5):
            svc.store.ingest("b1", _record(f"r{i}", float(i)))
        svc.store.add_gap("b1", "g", "stream incomplete")

        class Query:
            key_expr, parameters = "hysid/b1/records", {}
        listing = svc.handlers.records(Query())
        assert [r["record_id"] for r in listing["records"]] == ["r3", "r4", "g"] and listing["truncated"]
        Query.key_expr = "hysid/b1/status"
        status = svc.handlers.status(Query())
        assert status["records"] == {"pending": 5, "gap": 1} and [g["record_id"] for g in status["gaps"]] == ["g"]
        assert status["queue"] == 5 and status["running"] is None and status["running_on"] is None
    finally:
        svc.store.close()
        svc.exports.close()
        svc.handlers.close()


def test_an_estimate_s_payload_round_trips_and_a_short_one_is_refused_naming_what_is_missing():
    payload = dict(_estimate("r1"), structure="b1", id=7, created=1.5, cusum={"k[1]": 0.25}, future_field=1)
    est = Estimate.from_json(payload)
    assert est.id == 7 and est.cusum == {"k[1]": 0.25} and est.record_ids == ["r1"]
    again = est.to_json()
    assert "future_field" not in again and Estimate.from_json(again) == est
    assert {k: v for k, v in payload.items() if k != "future_field"}.items() <= again.items()
    assert "structure" not in Estimate.from_json(_estimate("r2")).to_json()  # set only once committed
    with pytest.raises(ValueError, match=r"needs the fields \['parameters'"):
        Estimate.from_json({"std": {}})
