"""Load and soak: concurrent clients sending records on loopback, bounded in count and time: 10 clients
x 20 records in the default suite, 10 x 100 as a benchmark (`pytest -m slow tests/test_soak.py -s`)."""

from __future__ import annotations

import sqlite3
import threading
import time
from contextlib import closing

import numpy as np
import pytest
from service_helpers import ServiceProcess, config, make_record, wait_for

from hysid import Building
from hysid_service.client import Client


def _rss_mb(pid: int) -> float:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


pytestmark = [pytest.mark.service, pytest.mark.soak]


def test_ten_clients_twenty_records_each(tmp_path):
    # 20 each: the ingest threads' allocator arenas grow through about 60 records (measured: 10 x 10 were still
    # growing at six tenths; 10 x 20 and 10 x 30 flat from two fifths on, quiet; under a second test worker, two
    # runs of 10 x 20 grew 33 MB from two fifths to three, then 23 MB to the end), so a shorter run cannot tell a leak
    soak(tmp_path, clients=10, per_client=20)


@pytest.mark.slow
def test_ten_clients_hundred_records_each(tmp_path):
    soak(tmp_path, clients=10, per_client=100)


def soak(tmp_path, clients: int, per_client: int) -> None:
    """`clients` clients send `per_client` records each at once: every one acknowledged once, stored, and
    identified; the service's memory flat once every client sent three fifths of its records."""
    db = tmp_path / "db.sqlite"
    svc = ServiceProcess(db, "--workers", "2", "--queue", "2000").start()
    total = clients * per_client
    payload = make_record("x", Building.yielding(), seed=1)
    latencies, acked, failures, lock = [], [], [], threading.Lock()
    try:
        with Client(svc.endpoint) as c:
            c.configure("soak", dict(config(Building.yielding()), identify=["k[1]", "k[2]"]))
        rss = []

        def client(k: int) -> None:
            with Client(svc.endpoint, timeout=10) as c:
                for i in range(per_client):
                    t = time.perf_counter()
                    try:
                        ack = c.send("soak", dict(payload, record_id=f"{k}-{i}"), retries=3)
                    except Exception as exc:  # counted, then asserted to be none
                        with lock:
                            failures.append(str(exc))
                        continue
                    with lock:
                        latencies.append(time.perf_counter() - t)
                        acked.append((ack["record_id"], ack["status"]))
                    if k == 0 and i % max(1, per_client // 5) == 0:
                        rss.append(_rss_mb(svc.proc.pid))

        t0 = time.perf_counter()
        threads = [threading.Thread(target=client, args=(k,)) for k in range(clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=300)
        elapsed = time.perf_counter() - t0
        assert not failures, failures[:3]
        assert sorted(r for r, _ in acked) == sorted(f"{k}-{i}" for k in range(clients) for i in range(per_client))
        assert all(status == "stored" for _, status in acked)  # each acknowledged once, none a duplicate
        with closing(sqlite3.connect(db)) as con:
            assert con.execute("SELECT COUNT(*), COUNT(DISTINCT record_id) FROM records").fetchone() == (total, total)
        with Client(svc.endpoint, timeout=30) as c:
            wait_for(lambda: c.request("hysid/soak/status")["records"].get("identified", 0) == total, timeout=600,
                     every=1.0)
            n_est = len(c.request("hysid/soak/estimates")["estimates"])
        rss.append(_rss_mb(svc.proc.pid))
        lat = np.array(latencies) * 1e3
        print(f"\nsoak: {len(acked)} records from {clients} clients in {elapsed:.1f} s "
              f"({len(acked) / elapsed:.0f} records/s), ack latency p50 {np.percentile(lat, 50):.1f} ms "
              f"p99 {np.percentile(lat, 99):.1f} ms, {n_est} estimates, service RSS {rss[0]:.0f} -> "
              f"{rss[3]:.0f} (after three fifths of the records) -> {max(rss):.0f} MB")
        assert n_est == total
        # memory flat over the run: after three fifths of one client's records (sessions, buffers, the ingest
        # threads' allocator arenas, caches in place; one client's share, so a busy machine's scheduling moves the
        # point) the service's resident memory grows by less than 40 MB through the remaining ones and their
        # estimates: a leak of 1 MB a record shows as 80 MB
        assert max(rss[3:]) - rss[3] < 40, rss
    finally:
        svc.stop()
