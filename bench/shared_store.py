"""The shared store (issue 17): a PostgreSQL server of its own (tests/pg_server.py), `hysid serve` instances
as processes, clients on loopback. Each measure is a ratio against a baseline of the same run.

  latency   one instance on PostgreSQL against one on SQLite, alternated: acknowledged-ingest p50 and
            record-to-estimate latency
  folds     the store alone: empty folds per second (claim, commit, publish mark), threads on one database
  scale     structures kept in real time (one 4 s record every 4 s each): 2 instances x 1 worker on
            PostgreSQL against 1 instance x 2 workers on SQLite
  failover  a killed (-9) or paused (SIGSTOP) instance's structure folding again on the other, and the time
            the dead instance's queryables take to leave the routing
  burst     1000 structures each sending one 4 s record within 10 s to 2 instances: acknowledgements (p99),
            none lost, the backlog drained at the workers' rate

usage: python bench/shared_store.py [latency|folds|scale|failover|burst ...] (default: all)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from pg_server import PostgresServer  # noqa: E402
from service_helpers import Instance, Router, ServiceProcess  # noqa: E402
from service_load import config, estimate_times, ingest_latency, real_time, records  # noqa: E402

from hysid_service.client import Client, ServiceError  # noqa: E402
from hysid_service.store import open_store  # noqa: E402


def ms(values) -> str:
    return f"p50 {np.percentile(values, 50) * 1e3:.1f} ms, p99 {np.percentile(values, 99) * 1e3:.1f} ms"


def latency(pg: PostgresServer, d: Path, payloads: list[dict], rounds: int = 3) -> None:
    """Single instance (2 workers) on each store, alternated `rounds` times: ingest p50 and estimate latency."""
    out = {"sqlite": [], "postgres": []}
    for k in range(rounds):
        for kind in ("sqlite", "postgres"):
            db = str(d / f"lat{k}.sqlite") if kind == "sqlite" else pg.database("lat")
            svc = ServiceProcess(db, "--workers", "2", "--queue", "100000").start()
            try:
                p50 = ingest_latency(svc.endpoint, payloads[:100], kind)
                with Client(svc.endpoint, timeout=30) as c:
                    c.configure("est", config())
                    estimate_times(c, "est", [dict(payloads[0], record_id="warm")])
                    est = estimate_times(c, "est", [dict(p, record_id=f"e{i}") for i, p in enumerate(payloads[1:9])])
                out[kind].append((p50, float(np.median(est))))
            finally:
                svc.stop()
    for kind, runs in out.items():
        print(f"{kind}: ingest p50 ms {[round(a, 2) for a, _ in runs]}, record to estimate median s "
              f"{[round(b, 3) for _, b in runs]}")
    ing = np.median([a for a, _ in out["postgres"]]) / np.median([a for a, _ in out["sqlite"]])
    est = np.median([b for _, b in out["postgres"]]) / np.median([b for _, b in out["sqlite"]])
    print(f"PostgreSQL / SQLite, one instance: ingest p50 {ing:.2f}, record to estimate {est:.2f} (target <= 1.5)")


def folds(pg: PostgresServer, d: Path, structures: int = 200, per: int = 10, workers: int = 4,
          threads: int = 2) -> None:
    """Empty folds per second: every structure's records ingested first, then `workers` processes (instances)
    of `threads` threads each claim, commit an estimate and mark it published as fast as they can."""
    import multiprocessing
    for kind in ("postgres", "sqlite"):
        url = pg.database("folds") if kind == "postgres" else str(d / "folds.sqlite")
        s0 = open_store(url)
        for i in range(structures):
            s0.put_config(f"s{i}", {"building": {}})
        rec = {"record_id": "x", "dt": 0.02, "ag": [0.0] * 201, "channels": {"a[1]": [0.0] * 201}}
        for j in range(per):
            for i in range(structures):
                s0.ingest(f"s{i}", dict(rec, record_id=f"r{j}"))
        # PostgreSQL: `workers` processes, as instances are; SQLite: threads of one process, as it is deployed
        procs, per_proc = (workers, threads) if kind == "postgres" else (1, workers * threads)
        ctx = multiprocessing.get_context("spawn")
        start, results = ctx.Barrier(procs), ctx.Queue()
        ps = [ctx.Process(target=fold_all, args=(url, f"p{k}", per_proc, kind == "sqlite", start, results))
              for k in range(procs)]
        for p in ps:
            p.start()
        runs = [results.get(timeout=600) for _ in ps]
        for p in ps:
            p.join()
        count = sum(n for n, _, _ in runs)
        took = max(b for _, _, b in runs) - min(a for _, a, _ in runs)  # from the first claim to the last commit
        assert count == structures * per and s0.backlog() == 0, (count, s0.backlog())
        s0.close()
        print(f"empty folds on {kind}, {procs} processes x {per_proc} threads: {count} in {took:.2f} s = "
              f"{count / took:.0f} per second")


def fold_all(url: str, name: str, threads: int, shared: bool, start, results) -> None:
    """Fold every record (claim, commit, publication mark) with `threads` threads, each its own store (one
    store for all with `shared`, as an embedded instance has), once every process is ready (`start`): puts
    the folds done and the first and the last commit's time on `results`. Ends when no record was free 20
    times in a row (the others hold the last ones, or all is folded)."""
    count, lock, times = [0], threading.Lock(), []
    est = {"record_ids": [], "parameters": {"k[1]": 1.0}}

    def work(store, me):
        idle = 0
        while idle < 20:
            c = store.claim(me, 30, 3)
            if c is None or c.record_id is None:
                if c is not None:
                    store.published(c, [])
                idle += 1
                time.sleep(0.005)
                continue
            idle = 0
            eid, _ = store.commit(c, est, {"names": []})
            store.published(c, [eid])
            with lock:
                count[0] += 1
                times.append(time.time())
    stores = [open_store(url)] * threads if shared else [open_store(url) for _ in range(threads)]
    ts = [threading.Thread(target=work, args=(st, f"{name}-{k}")) for k, st in enumerate(stores)]
    start.wait()
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    for st in set(stores):
        st.close()
    results.put((count[0], (min(times) if times else time.time()), (max(times) if times else time.time())))


def scale(pg: PostgresServer, d: Path, payloads: list[dict], sizes=(8, 16, 24, 32)) -> None:
    """Structures kept in real time, alternating the two deployments at each size."""
    print("| structures | 1 x 2 workers, SQLite: worst lag s | 2 x 1 worker, PostgreSQL: worst lag s |")
    print("|---|---|---|")
    for n in sizes:
        cells = []
        for kind in ("sqlite", "postgres"):
            if kind == "sqlite":
                svc = ServiceProcess(d / f"scale{n}.sqlite", "--workers", "2", "--queue", "10000").start()
                procs, endpoint = [svc], svc.endpoint
            else:
                router = Router().start()
                url = pg.database("scale")
                procs = [Instance(d, f"scale{n}-{k}", router, "--workers", "1", "--queue", "10000", db=url).start()
                         for k in range(2)]
                endpoint = router.endpoint
            try:
                warm(endpoint, payloads)
                kept, worst, got = real_time(endpoint, payloads, n)
                cells.append(f"{worst:.2f} ({got} of {5 * n}{'' if kept else ', not kept'})")
            finally:
                for p in procs:
                    p.stop()
                if kind == "postgres":
                    router.stop()
        print(f"| {n} | {cells[0]} | {cells[1]} |", flush=True)


def warm(endpoint: str, payloads: list[dict], workers: int = 2) -> None:
    """Give every worker a first job (its FMU loaded) before a timed run, as a service that has run a while."""
    with Client(endpoint, timeout=30) as c:
        names = [f"warm{i}" for i in range(2 * workers)]
        for s in names:
            c.configure(s, config())
        for s in names:
            c.send(s, dict(payloads[0], record_id="warm"))
        end = time.monotonic() + 120
        while time.monotonic() < end and not all(c.request(f"hysid/{s}/status")["records"].get("identified")
                                                  for s in names):
            time.sleep(0.2)


def _folding(box: Client, names: list[str], instance: str) -> str | None:
    for s in names:
        try:
            if box.request(f"hysid/{s}/status", timeout=2.0).get("running_on") == instance:
                return s
        except ServiceError:
            pass
    return None


def failover(pg: PostgresServer, d: Path, payloads: list[dict], lease: float, how: str, repeats: int = 3) -> None:
    """A structure being folded by the instance that dies (kill -9) or stops (SIGSTOP, as a host gone
    silent): seconds from the fault to that structure's next estimate, folded by the other instance; and
    when the dead instance's queryables stop getting queries routed to them."""
    takeover, leave = [], []
    for k in range(repeats):
        router = Router().start()
        url = pg.database("failover")
        insts = [Instance(d, f"f{k}-{i}", router, "--workers", "1", "--lease", f"{lease:g}", db=url).start()
                 for i in range(2)]
        names = [f"f{i}" for i in range(4)]
        try:
            with Client(router.endpoint, timeout=3.0) as box:
                for s in names:
                    box.configure(s, config())
                got, lock = {}, threading.Lock()

                def on(kind, p, got=got, lock=lock):
                    with lock:
                        got.setdefault(p["structure"], []).append((time.perf_counter(), p["record_ids"][-1]))
                box.watch("*", on)
                stop = threading.Event()

                def send(stop=stop, names=names):
                    j = 0
                    while not stop.is_set():
                        for s in names:
                            try:
                                box.send(s, dict(payloads[j % len(payloads)], record_id=f"r{j}"), retries=10,
                                         backoff=0.2)
                            except ServiceError:
                                pass
                        j += 1
                        stop.wait(1.0)
                sender = threading.Thread(target=send)
                sender.start()
                victim = insts[k % 2]
                end = time.monotonic() + 60
                held = None
                while held is None and time.monotonic() < end:
                    held = _folding(box, names, victim.instance)
                t0 = time.perf_counter()
                os.kill(victim.proc.pid, signal.SIGKILL if how == "kill" else signal.SIGSTOP)
                answered = None
                while time.perf_counter() - t0 < 30:  # queries reach the living instance only
                    try:
                        if box.request(f"hysid/{held}/status", timeout=0.5)["service"] != victim.instance:
                            answered = time.perf_counter() - t0
                            break
                    except ServiceError:
                        pass
                while time.perf_counter() - t0 < 60:
                    with lock:
                        after = [t for t, _ in got.get(held, []) if t > t0]
                    if after:
                        break
                    time.sleep(0.05)
                takeover.append(after[0] - t0 if after else float("inf"))
                leave.append(answered if answered is not None else float("inf"))
                stop.set()
                sender.join()
        finally:
            for inst in insts:
                if inst.proc.poll() is None:
                    os.kill(inst.proc.pid, signal.SIGCONT)
                inst.stop(signal.SIGKILL if inst is insts[k % 2] else signal.SIGTERM)
            router.stop()
    print(f"failover ({how}, lease {lease:g} s): the structure being folded folds again on the other instance after "
          f"{[round(t, 2) for t in takeover]} s (target: lease + 5 = {lease + 5:g} s); queries answered by the "
          f"other instance after {[round(t, 2) for t in leave]} s")


def burst(pg: PostgresServer, d: Path, payloads: list[dict], structures: int = 1000, window: float = 10.0,
          senders: int = 100, sessions: int = 20) -> None:
    """`structures` structures each send one record within `window` s through one router to two instances
    (one worker each): acknowledgement latency, records lost, and the drain rate against the workers'."""
    router = Router().start()
    url = pg.database("burst")
    insts = [Instance(d, f"b{i}", router, "--workers", "1", "--queue", str(2 * structures), "--max-structures",
                      str(structures), db=url).start() for i in range(2)]
    names = [f"b{i:04d}" for i in range(structures)]
    lat, acked, errors, lock = [], [], [], threading.Lock()
    try:
        with Client(router.endpoint, timeout=30) as c:
            for s in names:
                c.configure(s, config())
        time.sleep(2.0)  # the instances subscribe to the new structures' streams (their janitors, every second)

        def send(c: Client, part: list[str], start: float) -> None:
            for i, s in enumerate(part):
                time.sleep(max(0.0, start + window * i / len(part) - time.perf_counter()))
                t = time.perf_counter()
                try:
                    c.send(s, dict(payloads[i % len(payloads)], record_id="quake"), retries=8)
                    with lock:
                        lat.append(time.perf_counter() - t)
                        acked.append(s)
                except ServiceError as exc:
                    with lock:
                        errors.append(str(exc))
        boxes = [Client(router.endpoint, timeout=10) for _ in range(sessions)]  # senders share their sessions
        t0 = time.perf_counter() + 0.5
        ts = [threading.Thread(target=send, args=(boxes[k % sessions], names[k::senders], t0))
              for k in range(senders)]
        for t in ts:
            t.start()
        for t in ts:
            t.join()
        for box in boxes:
            box.close()
        sent_in = time.perf_counter() - t0
        store = open_store(url)
        backlog = [(time.perf_counter(), store.backlog())]
        while backlog[-1][1] > 0 and time.perf_counter() - t0 < 1800:
            time.sleep(2.0)
            backlog.append((time.perf_counter(), store.backlog()))
        drained = time.perf_counter() - t0
        identified = sum(int(n) for (n,) in store.db.read("SELECT COUNT(*) FROM records WHERE status = 'identified'"))
        job = store.db.read("SELECT data FROM estimates")
        job_s = [json.loads(r[0])["timing"]["job_s"] for r in job]
        store.close()
    finally:
        logs = [inst.stop() for inst in insts]
        router.stop()
    gaps = [line.split("hysid.service INFO heartbeat: ")[1] for log in logs for line in log.splitlines()
            if "longest time between two lease renewals" in line]
    print(f"burst: heartbeats of the two instances: {gaps}")
    rate = (backlog[0][1] - backlog[-1][1]) / (backlog[-1][0] - backlog[0][0]) if len(backlog) > 1 else float("nan")
    print(f"burst: {structures} structures, one record each within {window:g} s ({senders} senders on {sessions} "
          "zenoh sessions): "
          f"{len(acked)} acknowledged in {sent_in:.1f} s, ack {ms(lat)}, max {max(lat) * 1e3:.0f} ms, errors "
          f"{len(errors)}; backlog {backlog[0][1]} after the burst, drained {drained:.0f} s after its start, "
          f"{identified} identified; drain {rate:.2f} records/s against the 2 workers' {2 / np.median(job_s):.2f} "
          f"(2 / median job {np.median(job_s):.3f} s)")


def load() -> str:
    """The machine's load averages over 1, 5 and 15 minutes (other engineers' jobs share the cores)."""
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", nargs="*", default=["latency", "folds", "scale", "failover", "burst"])
    ap.add_argument("--lease", type=float, nargs="*", default=[5.0], help="leases to try in the failover")
    ap.add_argument("--structures", type=int, default=1000, help="structures of the burst")
    ap.add_argument("--sizes", type=int, nargs="*", default=[8, 16, 24, 32], help="structures in real time")
    args = ap.parse_args()
    server = subprocess.run(["psql", "--version"], capture_output=True, text=True).stdout.strip()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.python_implementation()} "
          f"{platform.python_version()}; {server}; load average {load()}")
    payloads = records(40)
    pg = PostgresServer().start()
    try:
        with tempfile.TemporaryDirectory() as d:
            d = Path(d)
            if "latency" in args.what:
                latency(pg, d, payloads)
            if "folds" in args.what:
                folds(pg, d)
            if "scale" in args.what:
                scale(pg, d, payloads, args.sizes)
            if "failover" in args.what:
                for lease in args.lease:
                    failover(pg, d, payloads, lease, "kill")
                    failover(pg, d, payloads, lease, "stop", repeats=2)
            if "burst" in args.what:
                burst(pg, d, payloads, args.structures)
        print(f"load average at the end: {load()}")
    finally:
        pg.close()


if __name__ == "__main__":
    main()
