"""Faults the service survives: SIGKILL during ingest, the hub going away and back while clients send,
a locked database, a full disk, a crashed worker; and a record that cannot be fitted."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from contextlib import closing
from pathlib import Path

import numpy as np
import pytest
from service_helpers import CHANNELS, ServiceProcess, config, estimates, heavy_record, make_record, wait_for

from hysid import Building
from hysid_service.client import Client, ServiceError

pytestmark = pytest.mark.service


def _senders(endpoint: str, structure: str, n_clients: int, per_client: int, payload: dict) -> tuple:
    """Clients sending records concurrently with retries; returns (threads, acked ids, errors)."""
    acked, errors, lock = [], [], threading.Lock()

    def run(k: int) -> None:
        with Client(endpoint, timeout=3.0) as c:
            for i in range(per_client):
                rid = f"c{k}-{i}"
                try:
                    ack = c.send(structure, dict(payload, record_id=rid), retries=16, backoff=0.1)
                    with lock:
                        acked.append((rid, ack["status"]))
                except ServiceError as exc:
                    with lock:
                        errors.append((rid, str(exc)))

    threads = [threading.Thread(target=run, args=(k,)) for k in range(n_clients)]
    for t in threads:
        t.start()
    return threads, acked, errors


def _stored(db) -> list[str]:
    with closing(sqlite3.connect(db)) as con:
        return [r[0] for r in con.execute("SELECT record_id FROM records WHERE structure = 'f'")]


# SIGTERM's path through a job is the default suite's too (the sigterm test below); here it is slow only
@pytest.mark.parametrize("how", [signal.SIGKILL, pytest.param(signal.SIGTERM, marks=pytest.mark.slow)])
def test_service_lost_during_ingest_loses_and_duplicates_nothing(tmp_path, how):
    """SIGKILL (a crash) or SIGTERM (the hub link dropped) while 3 clients send; the service comes back
    on the same endpoint, the clients retry: every record acknowledged, each stored exactly once.
    (The slow test below runs the same faults with 3 x 80 records.)"""
    lost_during_ingest(tmp_path, how, per_client=24, lose_after=12)


@pytest.mark.slow
@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGTERM])
def test_service_lost_during_a_long_ingest_loses_and_duplicates_nothing(tmp_path, how):
    """The same faults with 3 x 80 records, the service lost after 40 acknowledgements."""
    lost_during_ingest(tmp_path, how, per_client=80, lose_after=40)


def lost_during_ingest(tmp_path: Path, how: int, per_client: int, lose_after: int) -> dict[str, float]:
    """The fault of the test above: 3 clients send `per_client` records each, the service is lost after
    `lose_after` acknowledgements and comes back; the phases' seconds."""
    db = tmp_path / "db.sqlite"
    t0 = time.monotonic()
    svc = ServiceProcess(db).start()
    with Client(svc.endpoint) as c:
        c.configure("f", config(Building.paper()))
    payload = make_record("x", Building.paper(), seed=1)
    phases = {"start": time.monotonic() - t0}
    threads, acked, errors = _senders(svc.endpoint, "f", 3, per_client, payload)
    wait_for(lambda: len(acked) >= lose_after, every=0.005)
    phases["before loss"] = time.monotonic() - t0
    svc.proc.send_signal(how)
    at_loss = len(acked)
    svc.proc.wait(timeout=60)
    time.sleep(1.0)
    again = ServiceProcess(db)
    again.port, again.endpoint = svc.port, svc.endpoint  # the same endpoint the clients know
    again.start()
    phases["back"] = time.monotonic() - t0
    try:
        for t in threads:
            t.join(timeout=240)
        phases["all acknowledged"] = time.monotonic() - t0
        assert not errors, errors[:3]
        ids = [rid for rid, _ in acked]
        assert at_loss < 3 * per_client  # the service went away in the middle of the sending
        assert sorted(ids) == sorted(f"c{k}-{i}" for k in range(3) for i in range(per_client))
        stored = _stored(db)
        assert sorted(stored) == sorted(ids)  # every acknowledged record, once
        assert any(status == "stored" for _, status in acked)
    finally:
        again.stop()
    print(f"\nservice lost during ingest ({signal.Signals(how).name}): " +
          ", ".join(f"{k} {v:.1f} s" for k, v in phases.items()))
    return phases


def test_locked_database_refuses_ingest_clearly_and_keeps_earlier_data(tmp_path):
    db = tmp_path / "db.sqlite"
    svc = ServiceProcess(db).start()
    try:
        with Client(svc.endpoint, timeout=30) as c:
            c.configure("f", config(Building.paper()))
            first = make_record("before", Building.paper(), seed=2)
            assert c.send("f", first)["status"] == "stored"
            locker = sqlite3.connect(db, isolation_level=None, timeout=1)
            locker.execute("BEGIN EXCLUSIVE")  # another program holds the database
            with pytest.raises(ServiceError, match="storage refused the write .*locked.*nothing was stored"):
                c.send("f", dict(first, record_id="during"), retries=0)
            locker.execute("ROLLBACK")
            locker.close()
            assert c.send("f", dict(first, record_id="after"))["status"] == "stored"
            ids = [r["record_id"] for r in c.request("hysid/f/records")["records"]]
            assert ids == ["before", "after"]
    finally:
        svc.stop()


def test_full_disk_refuses_ingest_clearly_and_keeps_earlier_data(tmp_path):
    """The service's files may not grow past 600 kB (RLIMIT_FSIZE, as a full disk): ingest is
    refused with the storage's reason, the service stays up, earlier records survive a restart."""
    db = tmp_path / "db.sqlite"
    port_holder = ServiceProcess(db)
    code = (
        "import resource, signal, sys\n"
        "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (600_000, 600_000))\n"
        "from hysid.cli import main\n"
        f"sys.exit(main(['serve', '--listen', {port_holder.endpoint!r}, '--db', {str(db)!r}]))\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    port_holder.proc = proc
    try:
        wait_for(lambda: _up(port_holder.endpoint), timeout=60)
        acked, refused = [], None
        with Client(port_holder.endpoint, timeout=30) as c:
            c.configure("f", config(Building.paper()))
            payload = make_record("x", Building.paper(), seed=3)
            for i in range(60):
                try:
                    acked.append(c.send("f", dict(payload, record_id=f"r{i}"), retries=0)["record_id"])
                except ServiceError as exc:
                    refused = str(exc)
                    break
            assert refused and "storage refused the write" in refused, refused
            assert c.request("hysid/f/status")["structure"] == "f"  # still serving
    finally:
        port_holder.stop()
    assert acked and sorted(_stored(db)) == sorted(acked)
    svc = ServiceProcess(db).start()  # no limit now
    try:
        with Client(svc.endpoint) as c:
            assert sorted(r["record_id"] for r in c.request("hysid/f/records")["records"]) == sorted(acked)
    finally:
        svc.stop()


def _up(endpoint: str) -> bool:
    try:
        with Client(endpoint, timeout=1.0) as c:
            return bool(list(c.session.liveliness().get("hysid/_alive/**", timeout=1.0)))
    except Exception:
        return False


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()
    return [int(p) for p in out]


def test_crashed_worker_is_reported_and_replaced(tmp_path):
    svc = ServiceProcess(tmp_path / "db.sqlite").start()
    try:
        with Client(svc.endpoint, timeout=30) as c:
            cfg = dict(config(Building.yielding()), identify=["k[1]", "k[2]", "k[3]", "k[4]", "k[5]", "c[1]",
                                                            "alpha[1]", "beta[1]", "gamma[1]", "n[1]"])
            c.configure("f", cfg)
            c.send("f", make_record("warm", Building.yielding(), seed=4))  # starts the worker process
            wait_for(lambda: estimates(c, "f"))
            long = make_record("long", Building.yielding(), seed=5, duration=30.0)
            c.send("f", long)
            wait_for(lambda: c.request("hysid/f/status")["running"] == "long", timeout=30, every=0.05)
            for pid in _children(svc.proc.pid):
                if b"hysid_service.worker" in open(f"/proc/{pid}/cmdline", "rb").read():
                    os.kill(pid, signal.SIGKILL)
            status = wait_for(lambda: (s := c.request("hysid/f/status"))["last_error"] and s, timeout=60)
            assert "worker crashed (exit status -9); it was replaced" in status["last_error"]
            assert status["records"].get("failed") == 1
            c.send("f", make_record("after", Building.yielding(), seed=6))
            wait_for(lambda: len(estimates(c, "f")) == 2, timeout=120)
            assert c.request("hysid/f/status")["last_error"] is None
    finally:
        svc.stop()


def test_record_that_cannot_be_fitted_is_reported(tmp_path):
    """White noise in place of the floor accelerations: the estimate says that the fit explains almost
    nothing of the data, and that it did not converge or that the prior dominates, with finite numbers,
    and the service goes on."""
    svc = ServiceProcess(tmp_path / "db.sqlite").start()
    try:
        with Client(svc.endpoint, timeout=30) as c:
            c.configure("f", config(Building.paper()))
            rec = make_record("noise", Building.paper(), seed=7)
            rng = np.random.default_rng(0)
            rec["channels"] = {k: rng.standard_normal(len(v)).tolist() for k, v in rec["channels"].items()}
            c.send("f", rec)
            est = wait_for(lambda: estimates(c, "f"), timeout=120)[0]
            assert all(np.isfinite(v) for v in est["parameters"].values())
            assert (not est["converged"]) or est["prior_dominated"], json.dumps(est)[:500]
            assert est["fit_test"]["explained"] < 0.05
            assert est["reason"]
            status = c.request("hysid/f/status")
            assert status["records"] == {"identified": 1}
            assert status["latest_converged"] == est["converged"] and status["latest_reason"] == est["reason"]
    finally:
        svc.stop()


assert CHANNELS


def test_limits_are_refused_with_their_name_and_value(tmp_path):
    svc = ServiceProcess(tmp_path / "db.sqlite", "--rate-limit", "2", "--max-samples", "150", "--max-channels", "5",
                         "--max-structures", "2").start()
    try:
        with Client(svc.endpoint, timeout=30) as c:
            c.configure("f", config(Building.paper()))
            c.configure("g", config(Building.paper()))
            with pytest.raises(ServiceError, match="limit max_structures = 2"):
                c.configure("h", config(Building.paper()))
            rec = make_record("x", Building.paper(), seed=8)
            with pytest.raises(ServiceError, match="limit max_samples = 150"):
                c.send("f", rec, retries=0)
            short = dict(rec, ag=rec["ag"][:100], channels={k: v[:100] for k, v in rec["channels"].items()})
            with pytest.raises(ServiceError, match="limit max_channels = 5"):
                c.configure("f", dict(config(Building.paper()), measured=[f"a[{i}]" for i in range(1, 6)] +
                                      ["x[1]"]))
            answers = []
            for i in range(8):
                try:
                    answers.append(c.send("f", dict(short, record_id=f"r{i}"), retries=0)["status"])
                except ServiceError as exc:
                    answers.append(str(exc))
            refused = [a for a in answers if a != "stored"]
            assert refused and all("rate limit: at most 2 records per second" in a for a in refused), answers
            stored = {r["record_id"] for r in c.request("hysid/f/records")["records"]}
            assert stored == {f"r{i}" for i, a in enumerate(answers) if a == "stored"}
            time.sleep(1.0)
            assert c.send("f", dict(short, record_id="later"), retries=0)["status"] == "stored"
    finally:
        svc.stop()


YIELDING_ALL = ["k[1]", "k[2]", "k[3]", "k[4]", "k[5]", "c[1]", "alpha[1]", "beta[1]", "gamma[1]", "n[1]"]


def _worker_pids(service_pid: int) -> list[int]:
    return [p for p in _children(service_pid) if b"hysid_service.worker" in open(f"/proc/{p}/cmdline", "rb").read()]


def _gone(pid: int) -> bool:
    """The process has ended (gone, or a zombie waiting for a reaper)."""
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


def test_job_over_its_budget_is_cancelled_while_other_structures_are_served(tmp_path):
    """A heavy record (heavy_record) would keep a worker for a minute; with --job-timeout 6 it is
    cancelled at 6 s, its worker ended and replaced, the record failed with the reason, and two other
    structures' records sent meanwhile are identified before that, on the other worker."""
    svc = ServiceProcess(tmp_path / "db.sqlite", "--workers", "2", "--job-timeout", "6").start()
    try:
        with Client(svc.endpoint, timeout=30) as c:
            c.configure("slow", config(Building.paper()))
            for s in ("fa", "fb"):
                c.configure(s, config(Building.paper()))
            records = {s: make_record("r", Building.paper(), seed=6) for s in ("fa", "fb")}  # made beforehand
            c.send("slow", heavy_record("long"))
            wait_for(lambda: c.request("hysid/slow/status")["running"] == "long", timeout=30, every=0.05)
            workers = _worker_pids(svc.proc.pid)
            t0 = time.monotonic()
            for s in ("fa", "fb"):
                c.send(s, records[s])
            def account() -> str:
                return "; ".join(f"{s}: {c.request(f'hysid/{s}/status')}" for s in ("slow", "fa", "fb"))
            for s in ("fa", "fb"):  # served while the long job runs
                wait_for(lambda s=s: estimates(c, s), timeout=60, every=0.05, describe=account)
            took = time.monotonic() - t0
            status = c.request("hysid/slow/status")
            assert status["running"] == "long", (took, status)
            status = wait_for(lambda: (s := c.request("hysid/slow/status"))["records"].get("failed") and s,
                              timeout=60)
            assert "cancelled at its wall-clock budget (limit job_timeout = 6 s)" in status["last_error"]
            assert [r["error"] for r in c.request("hysid/slow/records")["records"]] == [
                "identification cancelled at its wall-clock budget (limit job_timeout = 6 s); the worker was "
                "ended and replaced"]
            wait_for(lambda: len(_worker_pids(svc.proc.pid)) == 2, timeout=30)
            assert len(set(workers) - set(_worker_pids(svc.proc.pid))) == 1  # exactly one replaced
            c.send("slow", make_record("short", Building.paper(), seed=7, duration=2.0))
            wait_for(lambda: estimates(c, "slow"), timeout=120)
    finally:
        svc.stop()


def test_sigterm_during_a_job_exits_within_seconds_and_the_record_is_identified_after_restart(tmp_path):
    db = tmp_path / "db.sqlite"
    svc = ServiceProcess(db).start()
    with Client(svc.endpoint, timeout=30) as c:
        c.configure("t", dict(config(Building.yielding()), identify=YIELDING_ALL))
        c.send("t", make_record("long", Building.yielding(), seed=8, duration=30.0))
        wait_for(lambda: c.request("hysid/t/status")["running"] == "long", timeout=30, every=0.05)
    workers = _worker_pids(svc.proc.pid)
    t0 = time.monotonic()
    svc.proc.send_signal(signal.SIGTERM)
    svc.proc.wait(timeout=30)
    took = time.monotonic() - t0
    print(f"\nSIGTERM during a job: exited after {took:.2f} s")
    assert svc.proc.returncode == 0 and took < 10, took
    assert workers and all(_gone(p) for p in workers)
    with closing(sqlite3.connect(db)) as con:
        rows = con.execute("SELECT status, error FROM records").fetchall()
        assert [r[0] for r in rows] == ["pending"], (rows, svc.stop())  # abandoned, not failed
    again = ServiceProcess(db).start()
    try:
        with Client(again.endpoint, timeout=30) as c:
            est = wait_for(lambda: estimates(c, "t"), timeout=180)
            assert est[0]["record_ids"] == ["long"]
    finally:
        again.stop()


def test_workers_end_with_their_service_even_when_it_is_killed(tmp_path):
    """SIGKILL gives the service no chance to end its workers: they end by themselves (PR_SET_PDEATHSIG)."""
    svc = ServiceProcess(tmp_path / "db.sqlite", "--workers", "2").start()
    with Client(svc.endpoint, timeout=30) as c:
        c.configure("k", config(Building.paper()))
        c.send("k", heavy_record("long"))
        wait_for(lambda: c.request("hysid/k/status")["running"] == "long", timeout=30, every=0.05)
    workers = wait_for(lambda: len(w := _worker_pids(svc.proc.pid)) == 2 and w, timeout=30)
    os.kill(svc.proc.pid, signal.SIGKILL)
    svc.proc.wait()
    wait_for(lambda: all(_gone(p) for p in workers), timeout=5, every=0.05)


def _tgkill(pid: int, tid: int, sig: int) -> None:
    """Send `sig` to one thread of another process (tgkill: glibc's wrapper, else the x86_64/aarch64 syscall)."""
    import ctypes
    libc = ctypes.CDLL(None, use_errno=True)
    if hasattr(libc, "tgkill"):
        rc = libc.tgkill(pid, tid, sig)
    else:
        number = {"x86_64": 234, "aarch64": 131}.get(os.uname().machine)
        if number is None:
            pytest.skip("no tgkill on this machine")
        rc = libc.syscall(number, pid, tid, sig)
    assert rc == 0, ctypes.get_errno()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_landing_on_a_zenoh_thread_still_ends_the_service(tmp_path, sig):
    """The kernel may hand a process-directed signal to any thread; on one of zenoh's, Python's handler
    only sets a flag. The service once sat in an untimed wait and never exited (1 SIGTERM in 10 in the
    bench); here the signal is sent to a zenoh thread on purpose."""
    svc = ServiceProcess(tmp_path / "db.sqlite").start()
    try:
        tasks = {int(p.name): (p / "comm").read_text().strip() for p in Path(f"/proc/{svc.proc.pid}/task").iterdir()}
        tid = next(t for t, name in sorted(tasks.items()) if name.startswith(("net-", "rx-", "tx-")))
        _tgkill(svc.proc.pid, tid, sig)
        svc.proc.wait(timeout=10)
        assert svc.proc.returncode == 0
    finally:
        svc.stop(signal.SIGKILL)
