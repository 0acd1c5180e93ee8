"""Load on the zenoh service over loopback: acknowledged-ingest latency (p50, p99) and records per
second, directly and across two linked routers; a streamed record's receipt; time from record to
published estimate; a job cancelled at its budget while two other structures are served; the exit
time on SIGTERM during a job; a refusal at the work limit; and how many structures it keeps up with
in real time (one 4 s record every 4 s each). The service runs in its own process, as deployed.

usage: python bench/service_load.py [--workers 2] [--records 200] [--skip-real-time | --only-real-time]
                                    [--sizes 1 2 4 ... 64]
"""

from __future__ import annotations

import argparse
import json
import platform
import signal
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
from hysid_service.client import Client, ServiceError, record_from_arrays

CHANNELS = [f"a[{i}]" for i in range(1, 6)]
IDENTIFY = ["k[1]", "k[2]", "k[3]", "k[4]", "k[5]", "c[1]", "alpha[1]", "n[1]"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


ROUTER = """
import json, signal, sys, threading, zenoh
conf = zenoh.Config()
conf.insert_json5("mode", '"router"')
conf.insert_json5("listen/endpoints", json.dumps([sys.argv[1]]))
conf.insert_json5("connect/endpoints", json.dumps(sys.argv[2:]))
conf.insert_json5("scouting/multicast/enabled", "false")
done = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: done.set())
with zenoh.open(conf):
    print("up", flush=True)
    while not done.wait(0.2):  # timed: a signal caught on a zenoh thread is acted on here
        pass
"""


def start_router(*connect: str) -> tuple[subprocess.Popen, str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen([sys.executable, "-c", ROUTER, endpoint, *connect], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "up"
    return proc, endpoint


def start_service(db: Path, workers: int, queue: int, *extra: str, via: str | None = None,
                  box: str | None = None) -> tuple[subprocess.Popen, str]:
    """The service listening on a free port, or a zenoh client of router `via` (boxes then use `box`)."""
    endpoint = box or f"tcp/127.0.0.1:{free_port()}"
    where = ["--listen", endpoint]
    if via:
        conf = db.with_suffix(".json5")
        conf.write_text(json.dumps({"mode": "client", "connect": {"endpoints": [via]}}))
        where = ["--zenoh-config", str(conf)]
    proc = subprocess.Popen([sys.executable, "-m", "hysid.cli", "serve", *where, "--db", str(db),
                             "--workers", str(workers), "--queue", str(queue), *extra],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for _ in range(300):
        try:
            with Client(endpoint, timeout=2.0) as c:
                if list(c.session.liveliness().get("hysid/_alive/**", timeout=1.0)):
                    return proc, endpoint
        except Exception:
            pass
        time.sleep(0.1)
    raise RuntimeError("service did not start")


def stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)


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


def ingest_latency(endpoint: str, payloads: list[dict], what: str = "direct") -> float:
    """Acknowledged ingest of `payloads` by one client; prints and returns the p50 in ms."""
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
    print(f"acknowledged ingest ({what}), one client, {len(lat)} records of 201 samples x 6 channels, each its "
          f"own noise: p50 {np.percentile(lat, 50):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms, "
          f"{len(lat) / total:.0f} records/s (identifications running behind)")
    return float(np.percentile(lat, 50))


def ingest_components(payload: dict, d: Path, n: int = 200) -> None:
    """Where an acknowledged record's time goes, in this process: JSON decoding, the schema, the meaning
    checks, and the durable commit (SQLite WAL, synchronous=FULL)."""
    from hysid_service.payloads import parse_config, parse_record
    from hysid_service.schema import Limits, validate
    from hysid_service.store import open_store
    body, limits = json.dumps(payload).encode(), Limits()
    cfg, data = parse_config(config(), limits), json.loads(body)
    store = open_store(d / "components.sqlite")
    store.put_config("c", config())

    def ms(f) -> float:
        t = time.perf_counter()
        for i in range(n):
            f(i)
        return (time.perf_counter() - t) / n * 1e3
    parts = {"JSON decode": ms(lambda i: json.loads(body)), "schema (fastjsonschema)": ms(lambda i: validate(data,
                                                                                                           "record")),
             "meaning checks": ms(lambda i: parse_record(data, cfg, limits, validated=True)),
             "commit": ms(lambda i: store.ingest("c", dict(data, record_id=f"c{i}")))}
    store.close()
    print("ingest components, ms per record: " + ", ".join(f"{k} {v:.2f}" for k, v in parts.items()))


def stream_receipt(endpoint: str, payload: dict, what: str, repeats: int = 10) -> float:
    """Median seconds from the first chunk of a 5-chunk record to its receipt."""
    times = []
    with Client(endpoint) as c:
        c.configure("streams", config())
        for i in range(repeats):
            t = time.perf_counter()
            assert c.stream("streams", dict(payload, record_id=f"s{i}"), chunk_samples=50, linger=0.0)["status"] == \
                "stored"
            times.append(time.perf_counter() - t)
    print(f"streamed record (5 chunks) to its receipt ({what}): median {np.median(times) * 1e3:.1f} ms, "
          f"max {np.max(times) * 1e3:.1f} ms")
    return float(np.median(times))


def heavy_record(rid: str) -> dict:
    """Within the default limits but heavy: the paper's building's response to 600 s of shaking every 0.02 s
    (tests/service_helpers.py's; noise for data is refused at once by the data checks)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from service_helpers import heavy_record as genuine
    return genuine(rid)


def estimate_times(c: Client, structure: str, payloads: list[dict]) -> list[float]:
    """Seconds from each send to its published estimate, one record at a time."""
    out = []
    for p in payloads:
        got = threading.Event()
        subs = c.watch(structure, lambda kind, e, got=got, rid=p["record_id"]: rid in e.get("record_ids", ()) and
                       got.set())
        t = time.perf_counter()
        c.send(structure, p)
        got.wait(120)
        out.append(time.perf_counter() - t)
        for sub in subs:
            sub.undeclare()
    return out


def budget(d: Path, workers: int, payloads: list[dict], job_timeout: float = 10.0) -> None:
    """A heavy job cancelled at its budget while two other structures are served: their latency to
    estimate then, against the same service idle."""
    proc, endpoint = start_service(d / "budget.sqlite", workers, 100, "--job-timeout", f"{job_timeout:g}")
    try:
        with Client(endpoint, timeout=30) as c:
            for s in ("heavy", "a", "b"):
                c.configure(s, config())
            estimate_times(c, "a", [dict(payloads[0], record_id="warm")])  # the workers' first job loads the FMU
            idle = estimate_times(c, "a", [dict(p, record_id=f"idle{i}") for i, p in enumerate(payloads[1:6])])
            t0 = time.perf_counter()
            c.send("heavy", heavy_record("heavy"))
            while c.request("hysid/heavy/status")["running"] != "heavy":
                time.sleep(0.05)
            during = []
            for i in range(3):
                for s in ("a", "b"):
                    during += estimate_times(c, s, [dict(payloads[6 + i], record_id=f"{s}during{i}")])
            served_by = time.perf_counter() - t0
            while not c.request("hysid/heavy/status")["records"].get("failed"):
                time.sleep(0.05)
            cancelled = time.perf_counter() - t0
            reason = c.request("hysid/heavy/records")["records"][0]["error"]
    finally:
        stop(proc)
    ratio = np.median(during) / np.median(idle)
    print(f"job budget {job_timeout:g} s: heavy record cancelled {cancelled:.1f} s after it was sent ({reason!r}); "
          f"meanwhile 6 records of two other structures identified by {served_by:.1f} s, record to estimate median "
          f"{np.median(during):.2f} s against {np.median(idle):.2f} s idle (ratio {ratio:.2f})")


def sigterm_exit(d: Path, repeats: int = 10) -> None:
    """Seconds from SIGTERM to exit while a worker runs a job."""
    times = []
    for i in range(repeats):
        proc, endpoint = start_service(d / f"term{i}.sqlite", 1, 10)
        with Client(endpoint, timeout=30) as c:
            c.configure("t", config())
            c.send("t", heavy_record("heavy"))
            while c.request("hysid/t/status")["running"] != "heavy":
                time.sleep(0.05)
        t = time.perf_counter()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
        times.append(time.perf_counter() - t)
    print(f"SIGTERM during a job, {repeats} times: exit after median {np.median(times):.2f} s, max {max(times):.2f} s")


def work_limit(endpoint: str) -> None:
    """The refusal of 2000 samples every 100 s (8e8 RK4 steps a simulation)."""
    slow = {"record_id": "slow", "dt": 100.0, "ag": [0.1] * 2000, "channels": {ch: [0.1] * 2000 for ch in CHANNELS}}
    with Client(endpoint) as c:
        c.configure("limits", config())
        times = []
        for _ in range(20):
            t = time.perf_counter()
            try:
                c.send("limits", slow, retries=0)
            except ServiceError as exc:
                times.append(time.perf_counter() - t)
                msg, code = str(exc), exc.code
    print(f"work limit: {code} in median {np.median(times) * 1e3:.1f} ms: {msg}")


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
                    lags.append(time.perf_counter() - sent[(s, p["record_ids"][-1])])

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
    ap.add_argument("--skip-real-time", action="store_true", help="leave out the structures-in-real-time table")
    ap.add_argument("--sizes", type=int, nargs="*", default=[1, 2, 4, 8, 12, 16, 24, 32, 48, 64],
                    help="structures in real time, tried in order until one is not kept up with")
    ap.add_argument("--only-real-time", action="store_true", help="the structures-in-real-time table alone")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {platform.python_implementation()} {platform.python_version()}, "
          f"service with {args.workers} worker processes")
    payloads = records(args.records)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        if not args.only_real_time:
            proc, endpoint = start_service(d / "db.sqlite", args.workers, queue=100_000)
            try:
                direct = ingest_latency(endpoint, payloads)
                ingest_components(payloads[0], d)
                receipt_direct = stream_receipt(endpoint, payloads[0], "direct")
                work_limit(endpoint)
            finally:
                stop(proc)
            ra, a = start_router()
            rb, b = start_router(a)
            proc, _ = start_service(d / "routed.sqlite", args.workers, 100_000, via=a, box=b)
            try:
                routed = ingest_latency(b, payloads, "service a client of router A, the box a client of router B")
                receipt_routed = stream_receipt(b, payloads[0], "across the two routers")
            finally:
                stop(proc)
                for r in (rb, ra):
                    stop(r)
            print(f"across two routers / direct: ingest p50 {routed / direct:.2f}, stream receipt "
                  f"{receipt_routed / receipt_direct:.2f}")
            budget(d, args.workers, payloads)
            sigterm_exit(d)
        if args.skip_real_time:
            return
        proc, endpoint = start_service(d / "db2.sqlite", args.workers, queue=1000)
        try:
            estimate_latency(endpoint, payloads[0])
            print("| structures (one 4 s record every 4 s each) | estimates | worst lag s | keeps up |")
            print("|---|---|---|---|")
            for n in args.sizes:
                kept, worst, got = real_time(endpoint, payloads, n)
                print(f"| {n} | {got} of {5 * n} | {worst:.2f} | {'yes' if kept else 'no'} |", flush=True)
                if not kept:
                    break
        finally:
            stop(proc)


if __name__ == "__main__":
    main()
