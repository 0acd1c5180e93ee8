"""The service's parts without a network: per-structure order, stream assembly that never retries
forever, an estimate committed is never marked failed, a client that retries on codes."""

from __future__ import annotations

import logging

import pytest

from hysid import Building
from hysid_service.admission import Admission
from hysid_service.client import Client, ServiceError
from hysid_service.dispatch import Scheduler
from hysid_service.payloads import parse_config
from hysid_service.schema import Limits, zenoh_config
from hysid_service.server import Service
from hysid_service.store import Store, StoreError
from hysid_service.streams import Streams

CONFIG = {"building": Building.paper().to_dict(), "identify": ["k[1]"], "measured": ["a[1]"]}


def test_scheduler_keeps_arrival_order_per_structure_and_never_idles_behind_one():
    q = Scheduler()
    for s, r in [("a", "a1"), ("a", "a2"), ("b", "b1"), ("a", "a3"), ("b", "b2")]:
        q.put(s, r)
    assert q.size() == 5
    assert q.take(0.1) == ("a", "a1")
    assert q.take(0.1) == ("b", "b1")  # a's next waits for a1; the second worker takes b's
    assert q.take(0.05) is None  # both structures have one running: nothing may start
    q.done("b")
    assert q.take(0.1) == ("b", "b2")
    q.done("a")
    assert q.take(0.1) == ("a", "a2")
    q.done("a")
    q.done("b")
    assert q.take(0.1) == ("a", "a3") and q.size() == 0 and q.running("a") == "a3"


def _chunks(rid: str, n: int = 3, value: float = 0.1) -> list[bytes]:
    import json
    return [json.dumps({"record_id": rid, "index": i, "count": n, "dt": 0.02, "ag": [value, 0.2],
                        "channels": {"a[1]": [0.3, 0.4]}}).encode() for i in range(n)]


@pytest.fixture
def streams(tmp_path):
    store = Store(tmp_path / "db.sqlite")
    limits = Limits()
    configs = {"b1": parse_config(CONFIG, limits)}
    sent = []
    st = Streams(store, configs, limits, Admission(store, Scheduler(), limits, 10),
                 lambda k, p: sent.append((k, p)), gap_timeout=60, admit_timeout=60)
    yield st, store, sent
    store.close()


def test_stream_of_an_id_stored_with_other_data_is_refused_once_not_retried(streams, caplog):
    st, store, sent = streams
    for c in _chunks("r1"):
        st.on_chunk("hysid/b1/stream/box1", c)
    assert store.records("b1")[0]["status"] == "pending"
    for c in _chunks("r1", value=9.0):  # the same id, other data
        st.on_chunk("hysid/b1/stream/box1", c)
    receipts = [p for k, p in sent if k == "hysid/b1/receipt/box1"]
    assert [r["status"] for r in receipts] == ["stored", "refused"] and receipts[1]["code"] == "conflict"
    assert store.open_streams() == [] and st._open == {}  # chunks dropped, nothing left to retry
    caplog.clear()
    with caplog.at_level(logging.WARNING, "hysid.service"):
        for _ in range(3):
            st.sweep()
    assert not caplog.records  # the janitor has nothing to say


def test_complete_stream_not_admitted_is_retried_until_its_deadline_then_refused(streams, monkeypatch, caplog):
    st, store, sent = streams

    def locked(*args):
        raise StoreError("storage refused the write (database is locked); nothing was stored")
    monkeypatch.setattr(st.admission, "accept", locked)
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
    assert st._open == {} and store.open_streams() == []
    assert store.records("b1")[0]["status"] == "gap"
    events = [p for k, p in sent if k == "hysid/b1/status/events"]  # the README's status/events payloads
    assert events == [{"record_id": "r2", "gap": events[0]["gap"]}] and "locked" in events[0]["gap"]


def test_stream_limits_name_themselves(streams):
    st, store, sent = streams
    st.limits = Limits(max_streams=2, max_samples=3)
    for rid in ("x1", "x2", "x3"):
        st.on_chunk("hysid/b1/stream/box1", _chunks(rid)[0])
    refused = [p for k, p in sent if k.endswith("receipt/box1")]
    assert len(refused) == 1 and refused[0]["code"] == "limit" and "max_streams = 2" in refused[0]["error"]
    st.on_chunk("hysid/b1/stream/box1", _chunks("x1")[1])  # 4 samples in x1 now
    assert "max_samples = 3" in sent[-1][1]["error"]
    events = [p for k, p in sent if k == "hysid/b1/status/events"]  # each refused chunk, with its code
    assert [e["code"] for e in events] == ["limit", "limit"] and "max_streams = 2" in events[0]["error"]


def test_committed_estimate_is_never_marked_failed(tmp_path, monkeypatch):
    """Publication and alert failures after the commit leave the record identified (issue 9, point 7)."""
    svc = Service(tmp_path / "db.sqlite", zenoh_config())  # not started: no session
    try:
        svc.configs["b1"] = parse_config(CONFIG, svc.limits)
        rec = {"record_id": "r1", "dt": 0.02, "ag": [0.1, 0.2], "channels": {"a[1]": [0.3, 0.4]}}
        svc.store.add_record("b1", rec)

        class Broken:
            def put(self, *a, **k):
                raise RuntimeError("session closed")
        svc.session = Broken()
        import hysid_service.server as server
        monkeypatch.setattr(server, "alert_payloads", lambda *a: (_ for _ in ()).throw(RuntimeError("alert")))
        est = {"parameters": {"k[1]": 2e5}, "std": {"k[1]": 1.0}, "record_ids": ["r1"], "converged": True}
        svc._finished("b1", "r1", est, None)
        assert svc.store.records("b1")[0]["status"] == "identified"
        assert "alert check failed" in svc.last_error["b1"]
        svc._finished("b1", "r1", None, "a late failure report")  # e.g. a worker that died after
        assert svc.store.records("b1")[0]["status"] == "identified"
        svc._finished("b1", "r1", dict(est, parameters={"k[1]": float("nan")}), None)
        assert len(svc.store.estimates("b1")) == 1
    finally:
        svc.session = None
        svc.store.close()
        svc.exports.close()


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
        svc.configs["b1"] = parse_config(CONFIG, svc.limits)
        for i in range(5):
            svc.store.add_record("b1", {"record_id": f"r{i}", "dt": 0.02, "ag": [0.1, 0.2],
                                        "channels": {"a[1]": [0.3, float(i)]}})
        svc.store.add_gap("b1", "g", "stream incomplete")

        class Query:
            key_expr, parameters = "hysid/b1/records", {}
        listing = svc.handlers.records(Query())
        assert [r["record_id"] for r in listing["records"]] == ["r3", "r4", "g"] and listing["truncated"]
        Query.key_expr = "hysid/b1/status"
        status = svc.handlers.status(Query())
        assert status["records"] == {"pending": 5, "gap": 1} and [g["record_id"] for g in status["gaps"]] == ["g"]
    finally:
        svc.store.close()
        svc.exports.close()
