"""The service on a real router network: two zenoh routers linked on loopback, the service a client
of one, data boxes clients of the other; a router restart while boxes send; two service instances,
one store."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import threading
import time
from contextlib import closing
from pathlib import Path

import fmpy
import pytest
from service_helpers import Instance, Router, config, estimates, make_record, wait_for

from hysid import Building
from hysid_service.client import Client, ServiceError, Stream

pytestmark = pytest.mark.service

HERE = Path(__file__).parent


@pytest.fixture
def network(tmp_path):
    """Router A (the service's) and router B (the boxes'), B connected to A."""
    a = Router().start()
    b = Router([a.endpoint]).start()
    yield a, b
    b.stop()
    a.stop()


def _box(router: Router, timeout: float = 10.0) -> Client:
    end = time.monotonic() + 30
    while True:
        try:
            return Client(router.endpoint, timeout=timeout)
        except ServiceError:
            if time.monotonic() > end:
                raise
            time.sleep(0.2)


def _served(box: Client, structure: str) -> bool:
    try:
        box.request(f"hysid/{structure}/config", timeout=2.0)
        return True
    except ServiceError:
        return False


def test_whole_path_across_two_routers(network, tmp_path):
    """Ingest, a streamed record whose third chunk is lost while the boxes' router is down (recovered from
    the box's cache: the service's advanced subscriber queries it when the box's publisher reappears or a
    sequence gap shows), the estimates, and the exported FMU."""
    a, b = network
    svc = Instance(tmp_path, "svc", a).start()
    try:
        with _box(b) as box:
            wait_for(lambda: list(box.session.liveliness().get("hysid/_alive/**", timeout=1.0)), timeout=30)
            got = []
            box.watch("n1", lambda kind, p: got.append(p))
            assert box.configure("n1", config(Building.paper()))["ok"]
            assert box.send("n1", make_record("acked", Building.paper(), seed=1))["status"] == "stored"
            wait_for(lambda: got, timeout=60)
            record = make_record("streamed", Building.paper(), seed=2)
            with Stream(box, "n1", record, box="box1", chunk_samples=50) as st:
                st.send([0, 1])
                wait_for(lambda: any("streamed" in r for r in svc.records()) or _chunks(svc.db) == 2, timeout=30)
                b.stop(signal.SIGKILL)  # the boxes' router goes away
                st.send([2])  # lost
                b.start()
                wait_for(lambda: _served(box, "n1"), timeout=60)  # the box reconnected through B to A
                st.send([3, 4])
                receipt = st.receipt(timeout=30)
            assert receipt["status"] == "stored" and receipt["chunks"] == 5
            wait_for(lambda: len(estimates(box, "n1")) == 2, timeout=120)
            fmu = box.get("hysid/n1/export/fmu", timeout=60)
            assert fmu and fmu[0][0]
            (tmp_path / "n1.fmu").write_bytes(fmu[0][1])
            md = fmpy.read_model_description(str(tmp_path / "n1.fmu"))
            latest = box.request("hysid/n1/estimate")
            start = {v.name: float(v.start) for v in md.modelVariables if v.name in latest["parameters"]}
            assert start == pytest.approx(latest["parameters"], rel=1e-15)
        assert svc.records() == ["n1/acked", "n1/streamed"]
    finally:
        svc.stop()


def _chunks(db: Path) -> int:
    with closing(sqlite3.connect(db)) as con:
        return con.execute("SELECT COUNT(*) FROM chunks").fetchone()[0]


def test_router_restart_while_boxes_send_loses_nothing_acknowledged(network, tmp_path):
    """Three boxes on router B send 40 records each while router A (the service's) is killed and
    restarted: every record is acknowledged after retries, and each is stored exactly once."""
    a, b = network
    svc = Instance(tmp_path, "svc", a).start()
    acked, errors, lock = [], [], threading.Lock()
    payload = make_record("x", Building.paper(), seed=3)

    def box(k: int) -> None:
        with _box(b, timeout=3.0) as c:
            for i in range(40):
                try:
                    ack = c.send("n2", dict(payload, record_id=f"b{k}-{i}"), retries=16, backoff=0.1)
                    with lock:
                        acked.append(ack["record_id"])
                except ServiceError as exc:
                    with lock:
                        errors.append(str(exc))
    try:
        with _box(b) as admin:
            wait_for(lambda: _served(admin, "n2") or admin.configure("n2", config(Building.paper())), timeout=60)
        threads = [threading.Thread(target=box, args=(k,)) for k in range(3)]
        for t in threads:
            t.start()
        wait_for(lambda: len(acked) >= 20, every=0.01)
        a.stop(signal.SIGKILL)
        at_loss = len(acked)
        time.sleep(1.0)
        a.start()
        for t in threads:
            t.join(timeout=300)
        assert not errors, errors[:3]
        assert at_loss < 120  # the router went away in the middle of the sending
        assert sorted(acked) == sorted(f"b{k}-{i}" for k in range(3) for i in range(40))
        assert svc.records() == sorted(f"n2/{r}" for r in acked)  # each acknowledged record, once
    finally:
        svc.stop()


@pytest.mark.postgres
def test_instances_of_one_store_answer_each_query_once_and_another_store_may_not_join(network, tmp_path,
                                                                                       postgres_server):
    """Two instances of one PostgreSQL store behind router A, a box on router B: each query gets exactly one
    reply (queryables declared complete), each record is stored once whichever instance takes it; an instance
    of another store refuses to start naming it; the answering instance killed, the other answers at once
    and folds what comes."""
    a, b = network
    url = postgres_server.database()
    one = Instance(tmp_path, "one", a, db=url).start()
    two = Instance(tmp_path, "two", a, db=url).start()
    try:
        with _box(b) as box:
            wait_for(lambda: box.configure("s1", config(Building.paper())), timeout=30)
            for _ in range(10):
                replies = box.get("hysid/s1/status")
                assert len(replies) == 1 and replies[0][0], replies
            listing = box.get("hysid/_structures")
            assert len(listing) == 1 and json.loads(listing[0][1])["structures"] == ["s1"]
            answering = box.request("hysid/s1/status")["service"]
            assert answering in (one.instance, two.instance)
            assert box.send("s1", make_record("r1", Building.paper(), seed=4))["status"] == "stored"
            wait_for(lambda: len(estimates(box, "s1")) == 1, timeout=120)
            other = Instance(tmp_path, "other", b)  # its own SQLite file: another store
            out = subprocess.run(other.command(), capture_output=True, text=True, timeout=60)
            assert out.returncode == 2 and "serves another store" in out.stderr, (out.stdout, out.stderr)
            victim, survivor = (one, two) if one.instance == answering else (two, one)
            os.kill(victim.proc.pid, signal.SIGKILL)
            t0 = time.monotonic()
            status = wait_for(lambda: _answer(box, "hysid/s1/status"), timeout=15, every=0.05)
            print(f"\nthe killed instance's queryables left the routing after {time.monotonic() - t0:.2f} s")
            assert status["service"] == survivor.instance
            assert box.send("s1", make_record("r2", Building.paper(), seed=5))["status"] == "stored"
            wait_for(lambda: len(estimates(box, "s1")) == 2, timeout=120)
    finally:
        for inst in (one, two):
            inst.stop()


def _answer(box: Client, key: str) -> dict | None:
    try:
        return box.request(key, timeout=1.0)
    except ServiceError:
        return None
