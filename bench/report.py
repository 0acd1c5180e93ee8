"""`hysid report` on a structure with 100 estimates: the wall time of the command (a fresh process, as a
user runs it) against a baseline in the same run, `hysid query` of the same estimates listing (the same
interpreter start, zenoh session and transfer, no figures), where the time goes in process, and the page's
size. The service runs in its own process and is filled by real identifications: the yielding 5-level
building, 8 parameters, 4 s records with 5 % noise, story 2 losing 5 % of its stiffness from record 60 on.

usage: python bench/report.py [--records 100] [--db FILE (kept: a second run reuses it)] [--repeat 5]
                              [--screenshot docs/figures/report.png [--screenshot-height 3300]]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from service_helpers import ServiceProcess, wait_for  # noqa: E402  the tests' service in its own process

from hysid import Building, Simulator, el_centro  # noqa: E402
from hysid.problem import add_noise  # noqa: E402
from hysid.synthetic import kanai_tajimi  # noqa: E402
from hysid_service.client import Client, record_from_arrays  # noqa: E402

STRUCTURE = "bench"
CHANNELS = [f"a[{i}]" for i in range(1, 6)]
IDENTIFY = ["k[1]", "k[2]", "k[3]", "k[4]", "k[5]", "c[1]", "alpha[1]", "n[1]"]
LOSS, LOSS_FROM = 0.05, 60


def fill(endpoint: str, records: int) -> float:
    """Register the structure and send `records` records (the ones already there are kept); seconds taken."""
    t0 = time.perf_counter()
    truth = Building.yielding()
    rng = np.random.default_rng(11)
    with Client(endpoint, timeout=30) as c, Simulator(5, outputs=CHANNELS) as sim:
        try:
            have = len(c.request(f"hysid/{STRUCTURE}/estimates")["estimates"])
        except Exception:
            c.configure(STRUCTURE, {"building": truth.to_dict(), "identify": IDENTIFY, "measured": CHANNELS})
            have = 0
        for j in range(have, records):
            b = truth.with_values({"k[2]": truth.k[1] * (1 - LOSS)}) if j >= LOSS_FROM else truth
            ground = kanai_tajimi(4.0, 0.02, rng) if j else el_centro(4.0)  # a different excitation each record
            r = sim.run(b, ground)
            noisy = add_noise({ch: r[ch] for ch in CHANNELS}, 0.05, rng)
            c.send(STRUCTURE, record_from_arrays(f"r{j:03d}", ground.dt, ground.ag, noisy))
            if j % 10 == 9:  # keep the queue short: a record every 0.1 s would outrun one worker
                wait_for(lambda j=j: len(c.request(f"hysid/{STRUCTURE}/estimates")["estimates"]) >= j - 4,
                         timeout=600)
        wait_for(lambda: len(c.request(f"hysid/{STRUCTURE}/estimates")["estimates"]) >= records, timeout=600)
    return time.perf_counter() - t0


def timed(command: list[str]) -> float:
    t0 = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed: {done.stderr}")
    return time.perf_counter() - t0


def in_process(endpoint: str, out: Path) -> dict[str, float]:
    """Seconds of each step of a report, in this process (imports and FMU loading not counted)."""
    from hysid_service import report
    with Client(endpoint, timeout=30) as c:
        t0 = time.perf_counter()
        snap = report.gather(c, STRUCTURE)
        t1 = time.perf_counter()
    with report.Simulators() as sims:
        sims.get(5, "cubic")
        t2 = time.perf_counter()
        page = report.write_report(snap, out, "time", sims)
        t3 = time.perf_counter()
    return {"queries": t1 - t0, "figures and page": t3 - t2, "estimates": len(snap.estimates),
            "page bytes": page.stat().st_size}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--records", type=int, default=100)
    ap.add_argument("--db", help="service database (kept; default a temporary one)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--screenshot", help="write a screenshot of the page's top here (headless Chromium)")
    ap.add_argument("--screenshot-height", type=int, default=3300, help="px of the page in the screenshot")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="hysid-bench-report-"))
    svc = ServiceProcess(args.db or tmp / "db.sqlite").start()
    try:
        took = fill(svc.endpoint, args.records)
        print(f"machine: {platform.machine()} {os.cpu_count()} cores, CPython {platform.python_version()}, "
              f"load average {os.getloadavg()[0]:.2f} at the start")
        print(f"service filled with {args.records} estimates in {took:.1f} s")
        hysid = [sys.executable, "-m", "hysid.cli"]
        conn = ["--connect", svc.endpoint]
        out = tmp / "page"
        timed(hysid + ["report", STRUCTURE, "--out", str(out)] + conn)  # the FMU is built into the cache once
        report_s, query_s = [], []
        for _ in range(args.repeat):  # alternated, so that both meet the same load
            report_s.append(timed(hysid + ["report", STRUCTURE, "--out", str(out)] + conn))
            query_s.append(timed(hysid + ["query", f"hysid/{STRUCTURE}/estimates", "--out", str(tmp / "q.json")]
                                 + conn))
        size = (out / "index.html").stat().st_size
        steps = in_process(svc.endpoint, tmp / "page2")
        print(f"hysid report, {args.repeat} runs: median {statistics.median(report_s):.2f} s, "
              f"max {max(report_s):.2f} s")
        print(f"hysid query of the estimates listing (baseline): median {statistics.median(query_s):.2f} s; "
              f"ratio {statistics.median(report_s) / statistics.median(query_s):.2f}")
        print(f"in process: queries {steps['queries']:.2f} s ({steps['estimates']} estimates), figures and page "
              f"{steps['figures and page']:.2f} s")
        figures = {p.name: p.stat().st_size for p in sorted(out.glob("*.png"))}
        print(f"page {size / 1e6:.2f} MB ({size} bytes); figures: "
              + ", ".join(f"{n} {s / 1e3:.0f} kB" for n, s in figures.items()))
        print(f"load average {os.getloadavg()[0]:.2f} at the end")
        if args.screenshot:
            import browser
            seen = browser.layout(out / "index.html", 1300)
            height = min(seen["height"], args.screenshot_height)
            browser.screenshot(out / "index.html", Path(args.screenshot), 1300, height)
            from PIL import Image  # 64 colours: a third of the bytes, the same to the eye (for the repository)
            Image.open(args.screenshot).convert("RGB").quantize(64, Image.Quantize.MEDIANCUT).save(args.screenshot,
                                                                                                 optimize=True)
            print(f"wrote {args.screenshot} (the top {height} px of {seen['height']})")
    finally:
        svc.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
