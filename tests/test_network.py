"""The service on a real router network: two zenoh routers linked on loopback, the service a client
of one, data boxes clients of the other; a router restart while boxes send; two service instances,
each owning its structures."""

from __future__ import annotations

import json
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from contextlib import closing
from pathlib import Path

import fmpy
import pytest
from service_helpers import config, estimates, free_port, make_record, wait_for

from hysid import Building
from hysid_service.client import Client, ServiceError, Stream

HERE = Path(__file__).parent


class Router:
    """A zenoh router in its own process, restartable on the same endpoint."""

    def __init__(self, connect: list[str] | None = None) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.connect = connect or []
        self.proc: subprocess.Popen | None = None

    def start(self) -> Router:
        self.proc = subprocess.Popen([sys.executable, str(HERE / "zenoh_router.py"), self.endpoint, *self.connect],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert self.proc.stdout.readline().strip() == "router up"
        return self

    def stop(self, sig=signal.SIGTERM) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(sig)
            self.proc.communicate(timeout=30)


class Instance:
    """`hysid serve` as a zenoh client of `router`."""

    def __init__(self, tmp: Path, name: str, router: Router, *extra: str) -> None:
        self.db = tmp / f"{name}.sqlite"
        self.conf = tmp / f"{name}.json5"
        self.conf.write_text(json.dumps({"mode": "client", "connect": {"endpoints": [router.endpoint]},
                                         "scouting": {"multicast": {"enabled": False}}}))
        self.extra, self.proc, self.instance = extra, None, None

    def start(self, wait_with: Client | None = None) -> Instance:
        self.proc = subprocess.Popen([sys.executable, "-m", "hysid.cli", "serve", "--db", str(self.db),
                                      "--zenoh-config", str(self.conf), *self.extra],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        seen = ""
        while line := self.proc.stdout.readline():  # "hysid service <id> serving ...", printed once it is up
            seen += line
            if line.startswith("hysid service") and "serving" in line:
                self.instance = line.split()[2]
                self._log = [seen]
                self._drain = threading.Thread(target=lambda: self._log.append(self.proc.stdout.read()), daemon=True)
                self._drain.start()  # keep the pipe drained, the log kept for stop()
                return self
        raise RuntimeError("service did not come up: " + seen + self.stop())

    def stop(self, sig=signal.SIGTERM) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        self.proc.wait(timeout=30)
        self._drain.join(timeout=10)
        return "".join(self._log)

    def records(self) -> list[str]:
        with closing(sqlite3.connect(self.db)) as con:
            return sorted(f"{r[0]}/{r[1]}" for r in con.execute("SELECT structure, record_id FROM records"))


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
                    ack = c.send("n2", dict(payload, record_id=f"b{k}-{i}"), retries=12, backoff=0.25)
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


def test_two_instances_own_their_structures(network, tmp_path):
    """Two instances on one network, each owning its structures, one box talking to both; a third
    claiming an owned structure refuses to start and names the owner; ending one leaves the other's
    structures served."""
    a, b = network
    one = Instance(tmp_path, "one", a, "--structures", "s1").start()
    two = Instance(tmp_path, "two", a, "--structures", "s2,s3").start()
    try:
        with _box(b) as box:
            for s in ("s1", "s2"):
                wait_for(lambda s=s: box.configure(s, config(Building.paper())), timeout=30)
                assert box.send(s, make_record("r", Building.paper(), seed=4))["status"] == "stored"
            assert one.records() == ["s1/r"] and two.records() == ["s2/r"]
            assert box.request("hysid/s1/status")["service"] == one.instance
            assert box.request("hysid/s2/status")["service"] == two.instance
            third = Instance(tmp_path, "three", b, "--structures", "s3,s4")
            third.proc = subprocess.Popen([sys.executable, "-m", "hysid.cli", "serve", "--db", str(third.db),
                                           "--zenoh-config", str(third.conf), *third.extra],
                                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            out, err = third.proc.communicate(timeout=60)
            assert third.proc.returncode == 2, (out, err)
            assert f"structure 's3' is already served by instance {two.instance}" in err, err
            one.stop()
            with pytest.raises(ServiceError, match="no reply"):
                box.request("hysid/s1/status", timeout=2.0)
            assert box.send("s2", make_record("after", Building.paper(), seed=5))["status"] == "stored"
            wait_for(lambda: len(estimates(box, "s2")) == 2, timeout=120)
    finally:
        for inst in (one, two):
            inst.stop()
