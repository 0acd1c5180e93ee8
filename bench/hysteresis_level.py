"""The level of the hysteresis test (hysid.start.hysteresis_test) on records that are linear by construction.

Painter Street's second 1992 aftershock as bench/data_start.py poses it (30 s from the first arrival, the bent's
base as the ground, the deck as a[1], the building file `m = [1.0]`): the linear fit's response plus a copy of its
residual with the same spectrum and random phases (linear data in the deck's own coloured noise), each copy
identified from the masses alone (hysid.start.identify_from_data, the CLI's defaults). The share of copies whose
Bouc-Wen fit passes the test (it should be at most the nominal HYSTERESIS_ALPHA, 1 %) with its Clopper-Pearson 95 %
interval, the statistic's quantiles against chi-square_3's, and each copy's winner.

usage: python bench/hysteresis_level.py [--copies 100] [--seed 1] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from data_start import DATA, first_arrival_window  # noqa: E402
from unrelated_records import phase_randomised  # noqa: E402

from hysid import GroundMotion, Options  # noqa: E402
from hysid.building import Masses  # noqa: E402
from hysid.start import HYSTERESIS_ALPHA, identify_from_data  # noqa: E402

EVENT = "1992-04-26_petrolia_aftershock2"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--copies", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json")
    args = ap.parse_args()
    record, data, _ = first_arrival_window(DATA / EVENT)
    opts = Options(workers=2)
    base, _ = identify_from_data(Masses(np.array([1.0])), [record], [data], opts)
    linear = next(t for t in base.start["tried"] if t["start"] == "linear")
    fit = base if base.start["won"] == "linear" else None
    if fit is None:
        raise SystemExit("the event's own fit is not the linear one: no linear truth to copy")
    response = fit.fitted[0][:, 0]
    residual = data["a[1]"] - response
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}; {EVENT}: "
          f"linear fit explains {100 * linear['explained']:.1f} %, k[1] {fit.parameters['k[1]']:.4g}", flush=True)
    rows, t0 = [], time.perf_counter()
    for i in range(args.copies):
        y = response + phase_randomised(residual, args.seed * 100_000 + i)
        t = time.process_time()
        res, _ = identify_from_data(Masses(np.array([1.0])), [GroundMotion(record.ag, record.dt, f"copy {i}")],
                                    [{"a[1]": y}], opts)
        test = res.start.get("hysteresis")
        rows.append({"copy": i, "won": res.start["won"], "status": res.status.name.lower(),
                     "test": test, "cpu": time.process_time() - t})
        shown = "no test" if test is None else (f"{test['statistic']:6.2f} ({test['likelihood_ratio']:.1f} / "
                                                f"{test['overlap']:.2f}) {'PASSED' if test['passed'] else ''}")
        print(f"copy {i:3d}: {res.status.name.lower():13s} {res.start['won']:10s} {shown}", flush=True)
    tested = [r["test"] for r in rows if r["test"] is not None]
    passed = sum(t["passed"] for t in tested)
    s = np.array([t["statistic"] for t in tested])
    ci = stats.binomtest(passed, len(tested)).proportion_ci() if tested else None
    print(f"{len(tested)} of {len(rows)} copies tested; passed {passed} ({100 * passed / max(len(tested), 1):.1f} %, "
          f"95 % CI {100 * ci.low:.1f}-{100 * ci.high:.1f} %) at the nominal {100 * HYSTERESIS_ALPHA:.0f} %; "
          f"statistic quantiles 0.5/0.9/0.99 {np.quantile(s, [0.5, 0.9, 0.99]).round(2).tolist()} against "
          f"chi-square_3's {stats.chi2.ppf([0.5, 0.9, 0.99], 3).round(2).tolist()}; "
          f"{time.perf_counter() - t0:.0f} s wall", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows}, indent=1, default=float))


if __name__ == "__main__":
    main()
