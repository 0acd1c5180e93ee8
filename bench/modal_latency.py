"""How soon a record's modal estimate is published through the service, and whether before the record's estimate
(issue 22, point 5: within a second of its arrival, before the nonlinear fit).

A service in its own process (`hysid serve`, the defaults, SQLite in a temporary folder), one structure (a linear
3-level building, its k and c identified, a[1..3] measured), `--records` records of 10 s of El Centro with 5 % noise,
each sent once the previous record's estimate is out. Per record: the time from the send to the modal publication on
hysid/<s>/modal and to the estimate on hysid/<s>/estimate, as the client sees them. `--load N` runs N busy processes
beside it (a machine shared with other work: the modal worker runs at low priority and is not waited for once its
record is queued behind the fit).

usage: python bench/modal_latency.py [--records 20] [--load 0]
"""

from __future__ import annotations

import argparse
import multiprocessing
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from service_helpers import ServiceProcess, estimates, wait_for  # noqa: E402
from test_service_modal import CHANNELS, LINEAR, TRUTH, record  # noqa: E402

from hysid_service.client import Client  # noqa: E402


def busy(stop) -> None:
    """A process that keeps one core busy until `stop` is set."""
    x = 0
    while not stop.is_set():
        for i in range(100000):
            x += i * i


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=int, default=20)
    ap.add_argument("--load", type=int, default=0)
    args = ap.parse_args()
    stop = multiprocessing.Event()
    hogs = [multiprocessing.Process(target=busy, args=(stop,), daemon=True) for _ in range(args.load)]
    svc = ServiceProcess(Path(tempfile.mkdtemp(prefix="hysid-modal-bench-")) / "db.sqlite").start()
    modal, estimate, first = [], [], 0
    try:
        with Client(svc.endpoint) as c:
            c.configure("lin", {"building": TRUTH.to_dict(), "identify": LINEAR, "measured": CHANNELS})
            got: list[tuple[str, float, str]] = []
            c.watch("lin", lambda kind, p: got.append((kind, time.monotonic(), p["record_id"] if kind == "modal"
                                                        else p["record_ids"][-1])), kinds=("modal", "estimate"))
            c.send("lin", record("warm", seed=0))  # the modal worker's imports, after the service's start
            wait_for(lambda: len(estimates(c, "lin")) == 1, timeout=60)
            for h in hogs:
                h.start()
            for j in range(1, args.records + 1):
                rid, payload = f"r{j}", record(f"r{j}", seed=j)
                sent = time.monotonic()
                c.send("lin", payload)
                wait_for(lambda rid=rid: any(k == "estimate" and r == rid for k, _, r in got), timeout=120)
                wait_for(lambda rid=rid: any(k == "modal" and r == rid for k, _, r in got), timeout=30)
                at = {k: t for k, t, r in got if r == rid}
                modal.append(at["modal"] - sent)
                estimate.append(at["estimate"] - sent)
                first += at["modal"] < at["estimate"]
    finally:
        stop.set()
        for h in hogs:
            h.join(timeout=5)
        svc.stop()
    print(f"machine: {platform.processor() or platform.machine()}, {args.load} busy processes beside the service")
    print(f"modal estimate after the send: median {statistics.median(modal):.3f} s, max {max(modal):.3f} s; "
          f"estimate: median {statistics.median(estimate):.3f} s; modal first in {first} of {len(modal)}")


if __name__ == "__main__":
    main()
