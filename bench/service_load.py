"""Load on the zenoh service over loopback: acknowledged-ingest latency (p50, p99) and records per
second, time from record to published estimate, and how many structures it keeps up with in real
time (one 4 s record every 4 s each). The service runs in its own process, as deployed.

usage: python bench/service_load.py [--workers 2] [--records 200]
"""

from __future__ import annotations

import argparse
import platform
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from hysid import Building, Simulator, el_centro
from hysid.problem import add_noise
from hysid_service.client import Client, record_from_arrays

CHANNELS = [f"a[{i}]" for i in range(1, 6)]
IDENTIFY = ["k[1]", "k[2]", "k[3]", "k[4]", "k[5]", "c[1]", "alpha[1]", "n[1]"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_service(db: Path, workers: int, queue: int) -> tuple[subprocess.Popen, str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "hysid.cli", "serve", "--listen", endpoint, "--db", str(db),
                             "--workers", str(workers), "--queue", str(queue)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for _ in range(200):
        try:
            with Client(endpoint, timeout=2.0) as c:
                if list(c.session.liveliness().get("hysid/_alive/**", timeout=1.0)):
                    return proc, endpoint
        except Exception:
            time.sleep(0.1)
    raise RuntimeError("service did not start")


def records(n: int, seed: int = 0) -> list[dict]:
    rec = el_centro(4.0)
    with Simulator(5, outputs=CHANNELS) as sim:
        r = sim.run(Building.yielding(), rec)
    rng = np.random.default_rng(seed)
    return [record_from_arrays(f"r{i}", rec.dt, rec.ag, add_noise({c: r[c] for c in CHANNELS}, 0.05, rng))
            for i in range(n)]


def config() -> dict:
    """The yielding building as initial guesses, each identified parameter 10 % off."""
    truth = Building.yielding()
    guess = truth.with_values({n: truth.parameters()[n] * (1.1 if i % 2 else 0.9) for i, n in enumerate(IDENTIFY)})
    return {"building": guess.to_dict(), "identify": IDENTIFY, "measured": CHANNELS}


def ingest_latency(endpoint: str, payloads: list[dict]) -> None:
    with Client(endpoint) as c:
        c.configure("load", config())
        lat = []
        t0 = time.perf_counter()
        for p in payloads:
            t = time.perf_counter()
            c.send("load", p)
            lat.append(time.perf_counter() - t)
        total = time.perf_counter() - t0
    lat = np.array(lat) * 1e3
    print(f"acknowledged ingest, one client, {len(lat)} records of 201 samples x 6 channels, each its own noise: "
          f"p50 {np.percentile(lat, 50):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms, "
          f"{len(lat) / total:.0f} records/s (identifications running behind)")


def estimate_latency(endpoint: str, payload: dict, repeats: int = 5) -> None:
    times = []
    with Client(endpoint) as c:
        for i in range(repeats):
            s = f"lat{i}"
            c.configure(s, config())
            got = threading.Event()
            subs = c.watch(s, lambda kind, p, got=got: got.set())
            t = time.perf_counter()
            c.send(s, dict(payload, record_id="x"))
            got.wait(120)
            times.append(time.perf_counter() - t)
            for sub in subs:
                sub.undeclare()
    print(f"record to published estimate ({len(IDENTIFY)} parameters, idle service): "
          f"median {np.median(times):.2f} s, max {np.max(times):.2f} s")


def real_time(endpoint: str, payloads: list[dict], structures: int, rounds: int = 5, period: float = 4.0) -> tuple:
    """Each structure sends one record every `period` s (each its own noise); returns (kept up, worst
    lag s, estimates): kept up when every estimate came and none later than one period."""
    sent: dict[tuple[str, str], float] = {}
    lags: list[float] = []
    lock = threading.Lock()
    with Client(endpoint) as c:
        names = [f"rt{structures}_{i}" for i in range(structures)]
        for s in names:
            c.configure(s, config())

        def on(kind, p, s):
            if kind == "estimate":
                with lock:
                    lags.append(time.perf_counter() - sent[(s, p["record_ids"][0])])

        subs = [sub for s in names for sub in c.watch(s, lambda k, p, s=s: on(k, p, s))]
        t0 = time.perf_counter()
        for k in range(rounds):
            for s in names:
                rid = f"t{k}"
                sent[(s, rid)] = time.perf_counter()
                c.send(s, dict(payloads[(k * structures + names.index(s)) % len(payloads)], record_id=rid))
            time.sleep(max(0.0, t0 + (k + 1) * period - time.perf_counter()))
        deadline = time.perf_counter() + 3 * period
        while len(lags) < rounds * structures and time.perf_counter() < deadline:
            time.sleep(0.1)
        for sub in subs:
            sub.undeclare()
    kept = len(lags) == rounds * structures and max(lags) < period
    return kept, (max(lags) if lags else float("inf")), len(lags)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--records", type=int, default=200)
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {platform.python_implementation()} {platform.python_version()}, "
          f"service with {args.workers} worker processes")
    payloads = records(args.records)
    with tempfile.TemporaryDirectory() as d:
        proc, endpoint = start_service(Path(d) / "db.sqlite", args.workers, queue=100_000)
        try:
            ingest_latency(endpoint, payloads)
        finally:
            proc.kill()
            proc.wait()
        proc, endpoint = start_service(Path(d) / "db2.sqlite", args.workers, queue=1000)
        try:
            estimate_latency(endpoint, payloads[0])
            print("| structures (one 4 s record every 4 s each) | estimates | worst lag s | keeps up |")
            print("|---|---|---|---|")
            for n in (1, 2, 4, 8, 12, 16, 24, 32, 48, 64):
                kept, worst, got = real_time(endpoint, payloads, n)
                print(f"| {n} | {got} of {5 * n} | {worst:.2f} | {'yes' if kept else 'no'} |", flush=True)
                if not kept:
                    break
        finally:
            proc.terminate()
            proc.wait(timeout=60)


if __name__ == "__main__":
    main()
