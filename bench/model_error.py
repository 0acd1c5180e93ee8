"""Identification and monitoring on data the model cannot reproduce (issue 15's measured targets).

For each departure of hysid.departures (and the exact model as the baseline), on the paper's building
(14 parameters, the default prior, 5 % white noise on top of every structural departure), Kanai-Tajimi
records of 4 s:

A. The first `--records` records of B, each fitted alone (hysid identify's defaults, noise model as --noise-model):
   their statuses, the FMU runs, the model-error summary, and per stiffness the scatter of the estimates
   across records against the mean std the fits report.
B. `--monitor` records of the unchanged structure folded with the service's defaults
   (hysid.sequential.MonitorSettings()): records folded, false alarms, exceptions, FMU runs, and per
   stiffness the scatter of A against the std the monitor predicts for the next record's k (its
   posterior with the record-to-record variability estimated from the records before, records 8 on).
C. The same with k[2] losing `--loss` (3 %) from record 11 on: the record of the first k[2] alarm.

With --loss-seeds N, C alone over N more sequences (records and noise drawn from seeds 1..N, 14 records each): per
seed the first k[2] alarm and any other alarm, and how many seeds alarm by record 14.

usage: python bench/model_error.py [--cases damping,coupling,...] [--records 12] [--monitor 20] [--json out.json]
                                   [--noise-model ar|white] [--single-only] [--loss-seeds N]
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

from hysid import Building, Options, Problem, identify  # noqa: E402
from hysid.departures import DEPARTURES, measured  # noqa: E402
from hysid.problem import PAPER_PARAMETERS  # noqa: E402
from hysid.sequential import Monitor, MonitorSettings  # noqa: E402
from hysid.synthetic import kanai_tajimi  # noqa: E402

KS = [f"k[{i}]" for i in range(1, 6)]
CASES = ["exact", "ar1-noise", "damping", "coupling", "digitizer", "zero-phase-digitizer", "opensees"]


def data(case: str, building: Building, record, seed: int) -> dict[str, np.ndarray]:
    """5 % noise on the exact model or on a structural departure; the noise departures are the noise."""
    if case == "exact":
        return measured("white-noise", building, record, seed=seed)
    noise = 0.0 if DEPARTURES[case].random else 0.05
    return measured(case, building, record, seed=seed, noise=noise)


def records(n: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    return [kanai_tajimi(4.0, 0.02, rng) for _ in range(n)]


def single_fits(case: str, n: int, noise_model: str) -> dict:
    truth = Building.paper()
    ks, stds, runs, statuses, summaries = [], [], [], [], []
    for j, rec in enumerate(records(n, 200), 1):  # the monitored structure's first records (B), fitted alone
        problem = Problem.create(truth, rec, data(case, truth, rec, 2000 + j), PAPER_PARAMETERS, prior=0.3)
        res = identify(problem, Options(workers=2, noise_model=noise_model))
        ks.append(res.values[:5])
        stds.append(res.std[:5])
        runs.append(res.simulations)
        statuses.append(res.status.name.lower())
        summaries.append(res.model_error.summary())
    ks, stds = np.array(ks), np.array(stds)
    return {"statuses": {s: statuses.count(s) for s in sorted(set(statuses))}, "runs_median": float(np.median(runs)),
            "scatter": ks.std(axis=0, ddof=1).tolist(), "mean_std": stds.mean(axis=0).tolist(),
            "scatter_over_std": (ks.std(axis=0, ddof=1) / stds.mean(axis=0)).tolist(), "summary": summaries[0]}


def monitored(case: str, n: int, loss: float, seed: int = 200, noise_seed: int = 2000) -> dict:
    truth = Building.paper()
    monitor = Monitor(truth, PAPER_PARAMETERS, MonitorSettings(options=Options(workers=2)))
    folded, alarms, errors, runs, predicted, first = 0, [], [], 0, [], None
    for j, rec in enumerate(records(n, seed), 1):
        b = truth.with_values({"k[2]": truth.k[1] * (1 - loss)}) if loss and j >= 11 else truth
        if j >= 8 and monitor.posterior is not None:
            pred = monitor.posterior.predictive_std()
            predicted.append([pred[k] for k in KS])
        up = monitor.add(f"r{j}", rec, data(case, b, rec, noise_seed + j))
        folded += up.folded
        runs += up.result.simulations if up.result is not None else 0
        if up.error and up.result is None:
            errors.append(up.error)
        for a in up.alarms:
            alarms.append((j, a.parameter))
            if a.parameter == "k[2]" and loss and j >= 11 and first is None:
                first = j
    return {"folded": folded, "alarms": alarms, "errors": errors, "runs": runs, "first_alarm": first,
            "predicted_std": np.mean(predicted, axis=0).tolist() if predicted else None}


def loss_seeds(cases: list[str], n: int, loss: float, json_path: str | None) -> int:
    """C over seeds 1..n: the first k[2] alarm of each, the other alarms, and the share alarmed by record 14."""
    out = {}
    for case in cases:
        rows = []
        for seed in range(1, n + 1):
            c = monitored(case, 14, loss, seed, 1000 * seed)
            other = [a for a in c["alarms"] if not (a[1] == "k[2]" and a[0] >= 11)]
            rows.append({"seed": seed, "first_alarm": c["first_alarm"], "other_alarms": other})
            print(f"{case} seed {seed}: first k[2] alarm {c['first_alarm']}, other alarms {other or 'none'}",
                  flush=True)
        found = sum(r["first_alarm"] is not None for r in rows)
        print(f"{case}: the {loss:.0%} loss alarmed by record 14 in {found} of {n} seeds, "
              f"{sum(len(r['other_alarms']) for r in rows)} other alarms", flush=True)
        out[case] = rows
    if json_path:
        Path(json_path).write_text(json.dumps(out, indent=1))
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--records", type=int, default=12)
    ap.add_argument("--monitor", type=int, default=20)
    ap.add_argument("--loss", type=float, default=0.03)
    ap.add_argument("--noise-model", default="ar")
    ap.add_argument("--json")
    ap.add_argument("--single-only", action="store_true", help="the single fits (A) alone: what --noise-model changes")
    ap.add_argument("--loss-seeds", type=int, default=0, help="C alone over this many more seeds (14 records each)")
    args = ap.parse_args()
    if args.loss_seeds:
        return loss_seeds(args.cases.split(","), args.loss_seeds, args.loss, args.json)
    print(f"# model error bench, {platform.node()} ({platform.processor() or platform.machine()}), python "
          f"{platform.python_version()}; {args.records} single fits, {args.monitor} monitored records, loss "
          f"{args.loss:.0%} of k[2] from record 11", flush=True)
    out = {}
    for case in args.cases.split(","):
        t0 = time.perf_counter()
        a = single_fits(case, args.records, args.noise_model)
        if args.single_only:
            print(f"\n{case}, noise model {args.noise_model} ({time.perf_counter() - t0:.0f} s)\n  A. single fits: "
                  f"{a['statuses']}, median {a['runs_median']:.0f} FMU runs; scatter / mean std of k[1..5]: "
                  f"{' '.join(f'{v:.2f}' for v in a['scatter_over_std'])}", flush=True)
            out[case] = {"single": a}
            continue
        b = monitored(case, args.monitor, 0.0)
        c = monitored(case, 16, args.loss)
        ratio = (np.array(a["scatter"]) / np.array(b["predicted_std"])).tolist() if b["predicted_std"] else None
        out[case] = {"single": a, "unchanged": b, "loss": c, "scatter_over_predicted": ratio}
        print(f"\n{case} ({time.perf_counter() - t0:.0f} s)")
        print(f"  A. single fits: {a['statuses']}, median {a['runs_median']:.0f} FMU runs; scatter / mean std of "
              f"k[1..5]: {' '.join(f'{v:.2f}' for v in a['scatter_over_std'])}")
        print(f"     e.g. {a['summary']}")
        print(f"  B. unchanged, {args.monitor} records: {b['folded']} folded, alarms {b['alarms'] or 'none'}, "
              f"{len(b['errors'])} exceptions, {b['runs']} FMU runs; scatter / predicted std of k[1..5]: "
              f"{' '.join(f'{v:.2f}' for v in ratio) if ratio else '-'}")
        print(f"  C. k[2] -{args.loss:.0%} from record 11: first k[2] alarm at record {c['first_alarm']}, all alarms "
              f"{c['alarms'] or 'none'}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
