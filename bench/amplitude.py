"""A structure whose stiffness moves with the shaking, monitored with a linear model of it (issue 23's first target).

The truth is the paper's building whose upper stories (2-5) soften gradually with their drift (Bouc-Wen, n = 1,
alpha 0.5, beta = gamma = `--softening` m^-1: with 2, their own stiffness fits about 2.5 % lower at 0.45 g than at
0.05 g, each fit white at 5 % noise),
monitored with the paper's linear model of them (14 parameters, hysid.sequential.MonitorSettings' defaults),
5 % white noise; Kanai-Tajimi records of 4 s whose peak ground acceleration is drawn log-uniform in 0.05-0.5 g.
For each seed, three sequences of `--records` records: no change (false alarms), k[3] losing `--loss` from record
11 on (the record of its first alarm), and the same loss arriving with the sequence's strongest record. Each
sequence is monitored three ways: without covariates (`covariates=False`), with covariates but without the amplitude
guard (covariates in the prediction where the records' residuals show model error or white records disagree beyond
their noise; white records tested by the stacked fits' Kalman shifts: the default before the guard), and the default
(MonitorSettings.amplitude_guard: each record's own estimates against the regression of the records before it on
their amplitude).

Per variant: false alarms per record (in the unchanged sequences, and every alarm on a story that has not changed in
all three), the losses alerted by record 14, the coverage of the 95 % predictive interval
of each record's own estimate of the watched stiffnesses (records 8 on, before any loss) with its Wilson interval,
and the mean interval score (Gneiting & Raftery 2007: width + 2/0.05 x the miss; lower is better).

usage: python bench/amplitude.py [--seeds 5] [--first-seed 1] [--records 20] [--loss 0.03] [--softening 2]
    [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hysid import Building  # noqa: E402
from hysid.covariates import published_interval  # noqa: E402
from hysid.departures import measured  # noqa: E402
from hysid.problem import PAPER_PARAMETERS  # noqa: E402
from hysid.sequential import Monitor, MonitorSettings  # noqa: E402
from hysid.synthetic import kanai_tajimi  # noqa: E402

WATCHED = [f"k[{i}]" for i in range(1, 6)]
CHANGED = "k[3]"
SCENARIOS = ("none", "loss", "loss-strongest")
#: name -> MonitorSettings' covariates and amplitude_guard
VARIANTS = {"without covariates": (False, False), "covariates, no amplitude guard": (True, False),
            "the default (covariates and amplitude guard)": (True, True)}


def truth(softening: float) -> Building:
    """The paper's building with upper stories that soften with their drift."""
    b = Building.paper()
    alpha, beta, gamma, n = b.alpha.copy(), b.beta.copy(), b.gamma.copy(), b.n.copy()
    alpha[1:], beta[1:], gamma[1:], n[1:] = 0.5, softening, softening, 1.0
    return replace(b, alpha=alpha, beta=beta, gamma=gamma, n=n)


def sequence(seed: int, records: int, scenario: str, loss: float, softening: float) -> list[tuple]:
    """The records of one sequence: (id, ground motion, measured channels)."""
    rng = np.random.default_rng(seed)
    pgas = np.exp(rng.uniform(math.log(0.05), math.log(0.5), records))
    if scenario == "loss-strongest":  # the loss comes with the strongest record
        j = int(np.argmax(pgas))
        pgas[[10, j]] = pgas[[j, 10]]
    base = truth(softening)
    out = []
    for i, pga in enumerate(pgas, 1):
        rec = kanai_tajimi(4.0, 0.02, rng, pga_g=float(pga), name=f"r{i}")
        b = base
        if scenario != "none" and i >= 11:
            k = b.k.copy()
            k[int(CHANGED[2]) - 1] *= 1 - loss
            b = replace(b, k=k)
        out.append((f"r{i}", rec, measured("white-noise", b, rec, seed=seed * 1000 + i, noise=0.05)))
    return out


def run(args: tuple) -> dict:
    """One sequence monitored with or without the covariates."""
    seed, records, scenario, loss, softening, variant = args
    covariates, guard = VARIANTS[variant]
    monitor = Monitor(Building.paper(), list(PAPER_PARAMETERS),
                      MonitorSettings(covariates=covariates, amplitude_guard=guard))
    rows, t0 = [], time.process_time()
    for rid, rec, data in sequence(seed, records, scenario, loss, softening):
        up = monitor.add(rid, rec, data)
        rows.append({"record": rid, "folded": up.folded, "error": up.error,
                     "alarms": [a.parameter for a in up.alarms], "predictions": up.predictions,
                     "pga_g": float(np.abs(rec.ag).max() / 9.81),
                     "selected": sorted({c for p in up.predictions.values() for c in p["covariates"]})})
    return {"seed": seed, "scenario": scenario, "variant": variant, "rows": rows,
            "cpu": time.process_time() - t0}


def wilson(hits: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson's interval of a binomial proportion."""
    if n == 0:
        return (math.nan, math.nan)
    p = hits / n
    centre, half = (p + z * z / (2 * n)) / (1 + z * z / n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (
        1 + z * z / n)
    return centre - half, centre + half


def summary(results: list[dict], variant: str) -> dict:
    """The variant's false alarms, detections, coverage and interval score."""
    mine = [r for r in results if r["variant"] == variant]
    null = [r for r in mine if r["scenario"] == "none"]
    false = sum(len(row["alarms"]) for r in null for row in r["rows"])
    checked = sum(len(r["rows"]) for r in null)
    # every alarm on a story that has not changed: in the unchanged sequences, and in the others before the loss or
    # on another story than the one that lost stiffness
    wrong = sum(a != CHANGED or r["scenario"] == "none" or int(row["record"][1:]) < 11
                for r in mine for row in r["rows"] for a in row["alarms"])
    out = {"false_alarms": false, "records": checked, "false_alarms_all": wrong,
           "records_all": sum(len(r["rows"]) for r in mine)}
    for scenario in ("loss", "loss-strongest"):
        runs = [r for r in mine if r["scenario"] == scenario]
        first = []
        for r in runs:
            hit = [int(row["record"][1:]) for row in r["rows"] if CHANGED in row["alarms"] and
                   int(row["record"][1:]) >= 11]
            early = [int(row["record"][1:]) for row in r["rows"] if row["alarms"] and int(row["record"][1:]) < 11]
            first.append({"first": hit[0] if hit else None, "false_before": len(early)})
        out[scenario] = {"by_14": sum(f["first"] is not None and f["first"] <= 14 for f in first), "runs": len(runs),
                         "first": [f["first"] for f in first]}
    hits = n = 0
    scores = []
    for r in mine:
        for row in r["rows"]:
            i = int(row["record"][1:])
            if i < 8 or (r["scenario"] != "none" and i >= 11):
                continue
            for name in WATCHED:
                p = row["predictions"].get(name)
                if p is None:
                    continue
                (lo, hi), y = published_interval(p), p["own"]
                hits += lo <= y <= hi
                n += 1
                scores.append((hi - lo) + 2 / 0.05 * (max(0.0, lo - y) + max(0.0, y - hi)))
    out["coverage"] = hits / n if n else math.nan
    out["coverage_interval"] = wilson(hits, n)
    out["predictions"] = n
    out["interval_score"] = float(np.mean(scores)) if scores else math.nan
    out["cpu"] = sum(r["cpu"] for r in mine)
    out["selected_share"] = float(np.mean([bool(row["selected"]) for r in mine for row in r["rows"]]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=1, help="the first seed (later ones: held out)")
    ap.add_argument("--records", type=int, default=20)
    ap.add_argument("--loss", type=float, default=0.03)
    ap.add_argument("--softening", type=float, default=2.0)
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json")
    args = ap.parse_args()
    jobs = [(seed, args.records, sc, args.loss, args.softening, cov)
            for seed in range(args.first_seed, args.first_seed + args.seeds)
            for sc in args.scenarios.split(",") for cov in VARIANTS]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(run, jobs))
    print(f"machine: {platform.processor() or platform.machine()}, {args.workers} workers, "
          f"{time.perf_counter() - t0:.0f} s wall")
    out = {name: summary(results, name) for name in VARIANTS}
    for name, s in out.items():
        lo, hi = s["coverage_interval"]
        print(f"{name}: false alarms {s['false_alarms']} in {s['records']} records of the unchanged sequences, "
              f"{s['false_alarms_all']} on unchanged stories in all {s['records_all']}; 3 % loss of {CHANGED} by "
              f"record 14: {s['loss']['by_14']}/{s['loss']['runs']} (first {s['loss']['first']}), with the strongest "
              f"record {s['loss-strongest']['by_14']}/{s['loss-strongest']['runs']} "
              f"(first {s['loss-strongest']['first']}); 95 % predictive coverage {s['coverage']:.3f} "
              f"[{lo:.3f}, {hi:.3f}] of {s['predictions']}; interval score {s['interval_score']:.4g} N/m; "
              f"records with a covariate {s['selected_share']:.2f}; {s['cpu']:.0f} CPU s")
    if args.json:
        Path(args.json).write_text(json.dumps({"summary": out, "runs": results}, indent=1, default=float))


if __name__ == "__main__":
    main()
