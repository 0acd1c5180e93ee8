"""How often the residual analysis calls coloured noise and the exact model "model error", and its power against
each departure of hysid.departures by size (issue 21's second measured target).

The paper's building (14 parameters, the default prior, noise model ar), Kanai-Tajimi records of 4 s as in
bench/model_error.py, each record fitted alone with identify's defaults. Per case and size: the share of records
whose verdict is model error (status BEST_FIT or LOCAL_MINIMUM), coloured noise, the noise, and refused, with the
binomial's 95 % interval; the level of the family is Options.fit_alpha (1e-3 per record).

usage: python bench/residual_tests.py [--records 100] [--cases exact,ar1-noise,damping:0.01,...] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hysid import Building, Options, Problem, Status, identify  # noqa: E402
from hysid.departures import DEPARTURES, measured  # noqa: E402
from hysid.problem import PAPER_PARAMETERS  # noqa: E402
from hysid.synthetic import kanai_tajimi  # noqa: E402

CASES = ["exact", "ar1-noise", "damping:0.01", "damping:0.02", "coupling:0.025", "coupling:0.05",
         "digitizer", "zero-phase-digitizer"]


def data(case: str, building: Building, record, seed: int) -> dict[str, np.ndarray]:
    kind, _, size = case.partition(":")
    if kind == "exact":
        return measured("white-noise", building, record, seed=seed)
    noise = 0.0 if DEPARTURES[kind].random else 0.05
    return measured(kind, building, record, size=float(size) if size else None, seed=seed, noise=noise)


def wilson(k: int, n: int) -> tuple[float, float]:
    """The 95 % Wilson interval of a binomial share k / n."""
    if n == 0:
        return (0.0, 1.0)
    z, p = 1.959964, k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def run(case: str, records: int) -> dict:
    truth = Building.paper()
    rng = np.random.default_rng(200)
    counts = {"model error": 0, "coloured noise": 0, "noise": 0, "refused": 0, "not converged": 0}
    t0 = time.perf_counter()
    for j in range(records):
        rec = kanai_tajimi(4.0, 0.02, rng)
        problem = Problem.create(truth, rec, data(case, truth, rec, 5000 + j), PAPER_PARAMETERS, prior=0.3)
        r = identify(problem, Options(workers=2))
        if r.status == Status.INCONSISTENT:
            counts["refused"] += 1
        elif r.status in (Status.BEST_FIT, Status.LOCAL_MINIMUM):
            counts["model error"] += 1
        elif r.status == Status.COLOURED_NOISE:
            counts["coloured noise"] += 1
        elif r.status == Status.CONVERGED:
            counts["noise"] += 1
        else:
            counts["not converged"] += 1
    k = counts["model error"]
    lo, hi = wilson(k, records)
    return {"case": case, "records": records, **counts, "model_error_share": k / records,
            "interval": [lo, hi], "seconds": time.perf_counter() - t0}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--records", type=int, default=100)
    p.add_argument("--cases", default=",".join(CASES))
    p.add_argument("--json")
    args = p.parse_args()
    print(f"machine: {platform.machine()}, python {platform.python_version()}; level {Options().fit_alpha:g} per "
          "record")
    print("| case | records | model error | coloured noise | noise | refused | not converged | model error share "
          "(95 %) | s |")
    print("|---|---|---|---|---|---|---|---|---|")
    rows = []
    for case in args.cases.split(","):
        row = run(case, args.records)
        rows.append(row)
        print(f"| {case} | {row['records']} | {row['model error']} | {row['coloured noise']} | {row['noise']} | "
              f"{row['refused']} | {row['not converged']} | {row['model_error_share']:.2f} "
              f"({row['interval'][0]:.3f}-{row['interval'][1]:.3f}) | {row['seconds']:.0f} |", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
