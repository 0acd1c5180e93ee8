"""A monitored structure whose sensor fails (issue 21's service target), through the monitor the service runs
(hysid.sequential.Monitor with the service's defaults: MonitorSettings()).

The paper's building, 14 parameters, 20 records of 4 s Kanai-Tajimi shaking (0.1-0.4 g), 5 % noise; from record
11 one fault: half gain on a[3], a dead a[3], a flipped a[2], a[4] clipped at 60 % of its peak, spikes in a[1],
every channel 2 s late. Per case: stiffness alerts (none is the target), the first sensor alert naming the channel
(by record 12 is the target), records folded. Then a dead a[3] from record 11 and a 3 % loss of k[2] from record 13:
the record of the first k[2] alert (by 16 is the target). And healthy records: the false sensor alerts.

usage: python bench/sensor_faults.py [--records 20] [--healthy 200] [--cases half-gain,dead,...] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hysid import Building, Simulator  # noqa: E402
from hysid.problem import PAPER_PARAMETERS  # noqa: E402
from hysid.sequential import Monitor, MonitorSettings  # noqa: E402
from hysid.synthetic import kanai_tajimi  # noqa: E402

CHANNELS = [f"a[{i}]" for i in range(1, 6)]
FAULTS = ("half-gain", "dead", "sign", "clipped", "spikes", "clock")


def fault(kind: str, m: dict[str, np.ndarray], dt: float, rng: np.random.Generator) -> tuple[dict, str]:
    """The record's channels with the fault, and the channel it names."""
    m = {c: v.copy() for c, v in m.items()}
    if kind == "half-gain":
        m["a[3]"] *= 0.5
        return m, "a[3]"
    if kind == "dead":
        m["a[3]"] = np.full(m["a[3]"].size, 0.004)
        return m, "a[3]"
    if kind == "sign":
        m["a[2]"] = -m["a[2]"]
        return m, "a[2]"
    if kind == "clipped":
        full = 0.6 * float(np.max(np.abs(m["a[4]"])))
        m["a[4]"] = np.clip(m["a[4]"], -full, full)
        return m, "a[4]"
    if kind == "spikes":
        x = m["a[1]"]
        at = rng.choice(np.arange(10, x.size - 10), 3, replace=False)
        x[at] += 10 * float(np.sqrt(np.mean(x ** 2))) * rng.choice([-1.0, 1.0], 3)
        return m, "a[1]"
    if kind == "clock":
        # the channels' clock 2 s late against the input's: the first 2 s read the sensors' noise at rest
        lag = int(round(2.0 / dt))
        return {c: np.concatenate([0.05 * float(np.sqrt(np.mean(v ** 2))) * rng.standard_normal(lag), v[:-lag]])
                for c, v in m.items()}, "all"
    raise ValueError(kind)


def records(n: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    return [kanai_tajimi(4.0, 0.02, rng, pga_g=float(rng.uniform(0.1, 0.4))) for _ in range(n)]


def run(case: str, n: int, loss: bool = False) -> dict:
    truth = Building.paper()
    damaged = truth.with_values({"k[2]": 0.97 * truth.k[1]})
    rng = np.random.default_rng(11)
    monitor = Monitor(truth, PAPER_PARAMETERS, MonitorSettings())
    first_sensor, first_k2, stiffness_alerts, folded = None, None, [], 0
    t0 = time.perf_counter()
    with Simulator(5, outputs=CHANNELS) as sim:
        for j, rec in enumerate(records(n, 21), 1):
            b = damaged if loss and j >= 13 else truth
            y = sim.run(b, rec)
            m = {c: y[c] + 0.05 * float(np.sqrt(np.mean(y[c] ** 2))) * rng.standard_normal(y[c].size)
                 for c in CHANNELS}
            named = None
            if case != "healthy" and j >= 11:
                m, named = fault(case, m, rec.dt, rng)
            up = monitor.add(f"r{j}", rec, m)
            folded += up.folded
            stiffness_alerts += [(j, a.parameter) for a in up.alarms]
            if first_k2 is None and any(a.parameter == "k[2]" for a in up.alarms):
                first_k2 = j
            hit = [a for a in up.sensor_alerts if a["kind"] == "sensor" and (named in (None, "all") or
                                                                             a["channel"] == named)]
            if first_sensor is None and hit and j >= 11:
                first_sensor = (j, hit[0]["channel"], hit[0]["fault"])
            refused = up.error if not up.folded else ""
            print(f"  {case} r{j}: folded {up.folded} alerts {[a.parameter for a in up.alarms]} sensor "
                  f"{[(a['channel'], a['fault']) for a in up.sensor_alerts]} {refused[:90]}", flush=True)
    return {"case": case + (" + 3 % loss of k[2] from 13" if loss else ""), "records": n, "folded": folded,
            "stiffness_alerts": stiffness_alerts, "first_sensor_alert": first_sensor, "first_k2_alert": first_k2,
            "seconds": time.perf_counter() - t0}


def healthy_false_rate(n: int) -> dict:
    """Sensor alerts raised over n healthy records (monitors of 20 records each)."""
    alerts, total = 0, 0
    for block in range(max(1, n // 20)):
        truth = Building.paper()
        rng = np.random.default_rng(100 + block)
        monitor = Monitor(truth, PAPER_PARAMETERS, MonitorSettings())
        with Simulator(5, outputs=CHANNELS) as sim:
            for j, rec in enumerate(records(20, 300 + block), 1):
                y = sim.run(truth, rec)
                m = {c: y[c] + 0.05 * float(np.sqrt(np.mean(y[c] ** 2))) * rng.standard_normal(y[c].size)
                     for c in CHANNELS}
                up = monitor.add(f"r{j}", rec, m)
                alerts += sum(a["kind"] == "sensor" for a in up.sensor_alerts)
                total += 1
    return {"records": total, "sensor_alerts": alerts}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--records", type=int, default=20)
    p.add_argument("--healthy", type=int, default=200)
    p.add_argument("--cases", default=",".join(FAULTS + ("dead+loss",)))
    p.add_argument("--json")
    args = p.parse_args()
    print(f"machine: {platform.machine()}, python {platform.python_version()}")
    rows = []
    for case in args.cases.split(","):
        rows.append(run("dead", args.records, loss=True) if case == "dead+loss" else run(case, args.records))
        print(rows[-1], flush=True)
    if args.healthy:
        rows.append(healthy_false_rate(args.healthy))
        print(rows[-1])
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
