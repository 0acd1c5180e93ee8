"""The real thing (issue 17, point 7): a PostgreSQL server, a zenoh router and three identical `hysid serve`
instances on one database. While a box sends, one instance is killed (-9) during a job, another is
stopped (SIGSTOP) past its lease during a job and resumed, and the database server is restarted once.
Every acknowledged record is identified exactly once, each structure's posterior folds its records in
arrival order, every estimate is published, and the final posteriors equal those of one SQLite instance
fed the same records in the same order."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest
from service_helpers import Instance, Router, ServiceProcess, make_record, wait_for

from hysid import Building
from hysid_service.client import Client, ServiceError
from hysid_service.store import Store, open_store

pytestmark = [pytest.mark.service, pytest.mark.postgres]
STRUCTURES = [f"p{i}" for i in range(4)]
RECORDS = 4
LEASE = 2.0
IDENTIFY = ["k[1]", "k[2]", "c[1]"]


def _config() -> dict:
    b = Building.paper()
    return {"building": b.with_values({"k[1]": 1.05 * b.k[0]}).to_dict(), "identify": IDENTIFY,
            "measured": ["a[1]", "a[2]", "a[3]", "a[4]", "a[5]"]}


def _records() -> dict[str, list[dict]]:
    """Each structure's records, in the order the box sends them (its own noise on each)."""
    base = make_record("x", Building.paper(), seed=0, duration=2.0)
    rng = np.random.default_rng(1)
    out = {}
    for s in STRUCTURES:
        out[s] = [dict(base, record_id=f"{s}-r{j}", channels={k: (np.asarray(v) + 0.02 * rng.standard_normal(len(v)))
                                                               .tolist() for k, v in base["channels"].items()})
                  for j in range(RECORDS)]
    return out


def _held_by(store: Store, instance: str) -> tuple[str, str] | None:
    """(structure, record) of a job whose lease the instance holds now, None when it holds none: read from the
    database (Store.running), which a stopped instance cannot keep from answering."""
    for s in STRUCTURES:
        running = store.running(s)
        if running is not None and running[1] == instance:
            return s, running[0]
    return None


def _signal_during_a_job(store: Store, inst: Instance, sig: int, avoid: tuple[str, str] | None = None
                         ) -> tuple[str, str]:
    """Stop the instance while it folds a record other than `avoid` (checked once it is stopped: a job that
    ended just before the signal does not count), then send `sig`; the (structure, record) it held."""
    while True:
        held = wait_for(lambda: (h := _held_by(store, inst.instance)) not in (None, avoid) and h, timeout=60,
                        every=0.02)
        os.kill(inst.proc.pid, signal.SIGSTOP)
        time.sleep(0.3)  # a commit already on its way lands meanwhile
        if _held_by(store, inst.instance) == held:
            if sig != signal.SIGSTOP:
                os.kill(inst.proc.pid, sig)
            return held
        os.kill(inst.proc.pid, signal.SIGCONT)


def _record_status(box: Client, s: str, rid: str) -> str | None:
    return {r["record_id"]: r["status"] for r in _request(box, f"hysid/{s}/records")["records"]}.get(rid)


def _settled(box: Client, s: str) -> dict | None:
    """The structure's record counts once none of its records waits any more."""
    counts = _request(box, f"hysid/{s}/status")["records"]
    return counts if sum(counts.get(k, 0) for k in ("identified", "failed", "gap")) == RECORDS else None


def _sessions(url: str) -> str:
    """The database's sessions as the server sees them: state, what each waits on and who blocks it, its query."""
    import psycopg
    with psycopg.connect(url, autocommit=True, connect_timeout=5) as conn:
        rows = conn.execute("SELECT pid, state, wait_event_type, wait_event, pg_blocking_pids(pid), "
                            "now() - xact_start, left(query, 120) FROM pg_stat_activity WHERE datname = "
                            "current_database() AND pid <> pg_backend_pid()").fetchall()
    return " | ".join(str(r) for r in rows)


def _request(box: Client, key: str, timeout: float = 60.0) -> dict:
    """A query answered by whichever instance the router picks, asked again while none answers."""
    end = time.monotonic() + timeout
    while True:
        try:
            return box.request(key, timeout=3.0)
        except ServiceError as exc:
            if not exc.retryable or time.monotonic() > end:
                raise
            time.sleep(0.3)


def test_three_instances_survive_a_kill_a_pause_past_the_lease_and_a_database_restart(postgres_server, tmp_path):
    url = postgres_server.database("cluster")
    router = Router().start()
    args = ("--workers", "1", "--lease", f"{LEASE:g}", "--gap-timeout", "5")
    instances = [Instance(tmp_path, f"i{k}", router, *args, db=url) for k in range(3)]
    records, acked, published, errors = _records(), {s: [] for s in STRUCTURES}, {}, []
    lock = threading.Lock()
    try:
        for inst in instances:
            inst.start()
        with Client(router.endpoint, timeout=3.0) as box:
            def on_estimate(kind, p):
                with lock:
                    published.setdefault(p["id"], p)  # dedupe by estimate id: a successor may publish again
            box.watch("*", on_estimate)
            for s in STRUCTURES:
                wait_for(lambda s=s: box.configure(s, _config())["ok"], timeout=30)

            restarting = threading.Event()

            def send() -> None:
                for j in range(RECORDS):
                    if j == RECORDS - 1:
                        restarting.wait(timeout=120)  # the last records go while the database restarts
                    for s in STRUCTURES:
                        try:
                            acked[s].append(box.send(s, records[s][j], retries=8, backoff=0.3)["record_id"])
                        except ServiceError as exc:
                            errors.append(str(exc))
                    time.sleep(0.4)
            sender = threading.Thread(target=send)
            sender.start()
            killed, paused = instances[0], instances[1]
            store = open_store(url)  # the test's own view of the leases, closed before the database restarts
            try:
                # each on its own record: a record abandoned twice would have its last attempt (max_attempts = 3)
                # left to the one instance still running, with no slack for a lease it loses on a loaded machine
                dead = _signal_during_a_job(store, killed, signal.SIGKILL)
                s_paused, r_paused = _signal_during_a_job(store, paused, signal.SIGSTOP, avoid=dead)
            finally:
                store.close()
            # past its lease, another instance takes the structure and folds the record meanwhile
            wait_for(lambda: _record_status(box, s_paused, r_paused) == "identified", timeout=90, every=0.3,
                     describe=lambda: f"{s_paused}/{r_paused} is {_record_status(box, s_paused, r_paused)}; "
                                      + "; ".join(f"{i.instance}: {i.log()[-3000:]}" for i in instances[2:])
                                      + "; sessions: " + _sessions(url))
            os.kill(paused.proc.pid, signal.SIGCONT)
            # it learns that its claim is gone, and commits nothing
            wait_for(lambda: any(m in paused.log() for m in ("lease of", "no longer the structure's")),
                     timeout=30, every=0.1, describe=paused.log)
            restarting.set()
            postgres_server.restart()  # the database goes away and comes back while the box sends
            sender.join(timeout=240)
            assert not errors, errors[:3]
            assert acked == {s: [r["record_id"] for r in records[s]] for s in STRUCTURES}

            def account() -> dict:
                return {s: (_request(box, f"hysid/{s}/status"), _request(box, f"hysid/{s}/records")["records"])
                        for s in STRUCTURES}
            settled = {s: wait_for(lambda s=s: _settled(box, s), timeout=180, every=0.5, describe=account)
                       for s in STRUCTURES}
            assert all(c.get("identified") == RECORDS for c in settled.values()), account()
            ours = {s: _request(box, f"hysid/{s}/posterior") for s in STRUCTURES}
            listed = {s: _request(box, f"hysid/{s}/estimates")["estimates"] for s in STRUCTURES}
            wait_for(lambda: len(published) >= RECORDS * len(STRUCTURES), timeout=30)
    finally:
        for inst in instances[1:]:
            if inst.proc is not None and inst.proc.poll() is None:
                os.kill(inst.proc.pid, signal.SIGCONT)
                inst.stop()
        router.stop()
    for s in STRUCTURES:
        assert ours[s]["records"] == acked[s]  # folded once each, in arrival order
        assert [e["record_ids"][-1] for e in listed[s]] == acked[s]  # one estimate per record, in order
        assert _request_free_counts(listed[s])
    ids = {e["id"] for s in STRUCTURES for e in listed[s]}
    assert ids == set(published)  # every estimate committed was published
    # one SQLite instance fed the same records in the same order ends with the same posteriors
    ref = ServiceProcess(tmp_path / "ref.sqlite", "--workers", "1").start()
    try:
        with Client(ref.endpoint, timeout=30) as c:
            for s in STRUCTURES:
                c.configure(s, _config())
            for j in range(RECORDS):
                for s in STRUCTURES:
                    c.send(s, records[s][j])
            for s in STRUCTURES:
                wait_for(lambda s=s: c.request(f"hysid/{s}/status")["records"].get("identified") == RECORDS,
                         timeout=180, every=0.5)
            theirs = {s: c.request(f"hysid/{s}/posterior") for s in STRUCTURES}
    finally:
        ref.stop()
    for s in STRUCTURES:
        assert theirs[s]["records"] == ours[s]["records"]
        np.testing.assert_allclose(ours[s]["mean"], theirs[s]["mean"], rtol=1e-9)
        np.testing.assert_allclose(ours[s]["cov"], theirs[s]["cov"], rtol=1e-6, atol=1e-300)


def _request_free_counts(estimates: list[dict]) -> bool:
    """Each estimate started from the one before it (no fold lost between two estimates)."""
    return [e["previous_estimate"] for e in estimates] == [None] + [e["id"] for e in estimates[:-1]]
