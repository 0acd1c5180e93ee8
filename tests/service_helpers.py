"""What the service's tests share: `hysid serve` in a subprocess (listening, or a client of a router), a
zenoh router, configs and simulated records of the paper's building, waiting for a condition."""

from __future__ import annotations

import json
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from contextlib import closing
from pathlib import Path

import numpy as np

from hysid import Building, Simulator, el_centro
from hysid.problem import add_noise
from hysid_service.client import Client, ServiceError, record_from_arrays
from hysid_service.configs import Configs
from hysid_service.pipeline import Pipeline, Publisher
from hysid_service.schema import Limits
from hysid_service.store import open_store
from hysid_service.streams import Streams

HERE = Path(__file__).parent
IDENTIFY = ["k[1]", "k[2]", "k[3]", "k[4]", "k[5]", "c[1]", "alpha[1]", "n[1]"]
CHANNELS = [f"a[{i}]" for i in range(1, 6)]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServiceProcess:
    """`hysid serve` in a subprocess on a free loopback port; `db` a SQLite file or a postgresql:// URL."""

    def __init__(self, db, *extra: str) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.db, self.extra = str(db), extra
        self.proc = None

    def start(self) -> ServiceProcess:
        self.proc = subprocess.Popen([sys.executable, "-m", "hysid.cli", "serve", "--listen", self.endpoint,
                                      "--db", self.db, *self.extra], stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        end = time.monotonic() + 90
        while time.monotonic() < end:  # up once its liveliness token is there (declared last)
            if self.proc.poll() is not None:
                break
            try:
                with Client(self.endpoint, timeout=2.0) as c:
                    if list(c.session.liveliness().get("hysid/_alive/**", timeout=1.0)):
                        return self
            except ServiceError:
                pass
            time.sleep(0.2)
        raise RuntimeError("service did not come up: " + self.stop())

    def stop(self, sig=signal.SIGTERM) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            out, _ = self.proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        return out or ""


class Router:
    """A zenoh router in its own process (tests/zenoh_router.py), restartable on the same endpoint."""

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
    """`hysid serve` as a zenoh client of `router`, on store `db` (a SQLite file or a postgresql:// URL)."""

    def __init__(self, tmp: Path, name: str, router: Router, *extra: str, db: str | None = None) -> None:
        self.db = db or str(tmp / f"{name}.sqlite")
        self.conf = tmp / f"{name}.json5"
        self.conf.write_text(json.dumps({"mode": "client", "connect": {"endpoints": [router.endpoint]},
                                         "scouting": {"multicast": {"enabled": False}}}))
        self.extra, self.proc, self.instance = extra, None, None
        self._log: list[str] = []

    def command(self) -> list[str]:
        return [sys.executable, "-m", "hysid.cli", "serve", "--db", self.db, "--zenoh-config", str(self.conf),
                *self.extra]

    def start(self) -> Instance:
        self.proc = subprocess.Popen(self.command(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        seen = ""
        while line := self.proc.stdout.readline():  # "hysid service <id> serving ...", printed once it is up
            seen += line
            if line.startswith("hysid service") and "serving" in line:
                self.instance = line.split()[2]
                self._log = [seen]
                self._drain = threading.Thread(target=self._pump, daemon=True)
                self._drain.start()  # keep the pipe drained, the log kept for log() and stop()
                return self
        raise RuntimeError("service did not come up: " + seen + self.stop())

    def _pump(self) -> None:
        for line in self.proc.stdout:
            self._log.append(line)

    def log(self) -> str:
        """What the instance has printed so far."""
        return "".join(self._log)

    def records(self) -> list[str]:
        """structure/record of every record in its SQLite store, sorted."""
        with closing(sqlite3.connect(self.db)) as con:
            return sorted(f"{r[0]}/{r[1]}" for r in con.execute("SELECT structure, record_id FROM records"))

    def stop(self, sig=signal.SIGTERM) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        self.proc.wait(timeout=30)
        if getattr(self, "_drain", None) is not None:
            self._drain.join(timeout=10)
        return "".join(self._log)


def config(building: Building) -> dict:
    return {"building": building.to_dict(), "identify": IDENTIFY, "measured": CHANNELS}


def make_record(rid: str, building: Building, seed: int, duration: float = 4.0) -> dict:
    rec = el_centro(duration)
    with Simulator(5, outputs=CHANNELS) as sim:
        r = sim.run(building, rec)
    noisy = add_noise({c: r[c] for c in CHANNELS}, 0.05, np.random.default_rng(seed))
    return record_from_arrays(rid, rec.dt, rec.ag, noisy)


def heavy_record(rid: str, building: Building | None = None, channels: list[str] | None = None, seed: int = 0,
                 duration: float = 990.0) -> dict:
    """Within every default limit but heavy: a genuine response (5 % noise) of `building` (by default the yielding
    one: give a structure the service is not configured with) to `duration` s of Kanai-Tajimi shaking every
    0.02 s (about 50 000 samples a channel, 6 MB): each run takes tens of ms, and a fit from the initial prior
    toward a structure it does not start near (continuation, restarts) takes far more than a worker's job budget of
    a few seconds. (Noise for data is no longer heavy: the data checks refuse it at once as no response.)"""
    from hysid.synthetic import kanai_tajimi
    channels = channels or CHANNELS
    building = building or Building.yielding(len(channels))
    rec = kanai_tajimi(duration, 0.02, np.random.default_rng(seed), pga_g=0.2)
    with Simulator(building.levels, outputs=channels) as sim:
        r = sim.run(building, rec)
    return record_from_arrays(rid, rec.dt, rec.ag, add_noise({c: r[c] for c in channels}, 0.05,
                                                             np.random.default_rng(seed + 1)))


def wait_for(fn, timeout: float = 90.0, every: float = 0.3, describe=None):
    """fn()'s first true value within `timeout` s; else AssertionError, with describe()'s account of why."""
    end = time.time() + timeout
    while time.time() < end:
        value = fn()
        if value:
            return value
        time.sleep(every)
    raise AssertionError(f"condition not met in {timeout:g} s" + (f": {describe()}" if describe else ""))


def estimates(client: Client, structure: str) -> list[dict]:
    return client.request(f"hysid/{structure}/estimates")["estimates"]


class Sent(Publisher):
    """A publisher that keeps what it would put."""

    def __init__(self) -> None:
        super().__init__()
        self.sent = []

    def put(self, key_expr: str, payload: dict) -> None:
        self.sent.append((key_expr, payload))


def streams_rig(path: Path, config: dict):
    """A structure's stream receiver on a store at `path` without a network: (Streams, the store, what it sent)."""
    store = open_store(path)
    limits = Limits()
    store.put_config("b1", config)
    configs, publisher = Configs(store, limits), Sent()
    pipeline = Pipeline(store, configs, limits, publisher, "me", queue_size=10)
    yield Streams(store, configs, limits, pipeline, publisher, gap_timeout=60, admit_timeout=60), store, publisher.sent
    store.close()
