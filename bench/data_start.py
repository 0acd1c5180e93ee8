"""Identification from the masses alone (hysid.start: the start drawn from the records) against today's starts.

Real records: the six Painter Street events of tests/data/cesmd/CE89324 posed as a new user would, ground = the
base of the centre bent (channel 3), response = the deck (channel 7), 30 s from 1 s before the first arrival (the
first sample where |ag| exceeds 5 % of its peak), no window chosen by hand. Three fits of each, on the same window
and input, the CLI's defaults otherwise:
- "masses": the building file `m = [1.0]`, nothing else (hysid.start.identify_from_data);
- "real-records": docs/real-records.md's procedure (a linear fit from the transfer function's peak, then the
  Bouc-Wen story from it, the prior at 50 %: bench/real_records.py's `fit`);
- "transfer": today's start for a new user: k from the transfer function's peak, 5 % damping, the Bouc-Wen story
  of bench/real_records.py's START, every parameter of it identified with the default prior (30 %).
Each: status, share explained, FMU runs, CPU seconds (process time: the FMU threads are the process's).

Model data (--synthetic): the paper's case (El Centro 4 s, 5 of 5 floors) and an 8-level building with 4 of 8
floors measured, at 0 and 5 % noise, from the masses alone against today's start 10-30 % off (hysid.demo's
initial_guess) with the same parameters and prior: the objective reached, the largest parameter difference
between the two minima, FMU runs.

usage: python bench/data_start.py [--synthetic] [--json out.json]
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
sys.path.insert(0, str(Path(__file__).resolve().parent))

from real_records import GIRDER, GROUND, START, fit, transfer_peak  # noqa: E402

from hysid import Building, GroundMotion, Options, Problem, el_centro, identify  # noqa: E402
from hysid.building import Masses  # noqa: E402
from hysid.demo import initial_guess  # noqa: E402
from hysid.problem import add_noise, default_parameters  # noqa: E402
from hysid.simulator import Simulator  # noqa: E402
from hysid.start import data_prior, identify_from_data  # noqa: E402
from hysid.strongmotion import read_event  # noqa: E402
from hysid.synthetic import kanai_tajimi  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "cesmd" / "CE89324"
DURATION = 30.0


def first_arrival_window(folder: Path) -> tuple[GroundMotion, dict[str, np.ndarray], float]:
    """The event's 30 s from 1 s before the first arrival: ground (channel 3) and deck (channel 7), m/s2."""
    chans = read_event(folder)
    n = min(chans[GROUND].accel.size, chans[GIRDER].accel.size)
    dt = chans[GROUND].dt
    ag, deck = chans[GROUND].accel_si[:n], chans[GIRDER].accel_si[:n]
    i = int(np.argmax(np.abs(ag) > 0.05 * np.max(np.abs(ag))))
    i0 = max(0, i - int(round(1.0 / dt)))
    i1 = min(n, i0 + int(round(DURATION / dt)) + 1)
    return GroundMotion(ag[i0:i1].copy(), dt, folder.name), {"a[1]": deck[i0:i1].copy()}, i0 * dt


def explained(result) -> float:
    """The share of the signal the fit explains (its channels' mean)."""
    return result.model_error.explained


def timed(run, *args):
    """(result, CPU seconds) of run(*args)."""
    t = time.process_time()
    out = run(*args)
    return out, time.process_time() - t


def real_records(opts: Options) -> list[dict]:
    """The six events, three fits each."""
    rows = []
    for folder in sorted(p for p in DATA.iterdir() if p.is_dir()):
        record, data, t0 = first_arrival_window(folder)
        row = {"event": folder.name, "window": [t0, t0 + DURATION], "dt": record.dt}
        (res, _), cpu = timed(identify_from_data, Masses(np.array([1.0])), [record], [data], opts)
        row["masses"] = {"status": res.status.name.lower(), "explained": explained(res), "runs": res.simulations,
                         "cpu": cpu, "won": res.start["won"], "parameters": res.parameters,
                         "modes": [m["frequency"] for m in res.start["modal"][0]["modes"]],
                         "f0_hz": math.sqrt(res.parameters["k[1]"]) / (2 * math.pi)}
        out, cpu = timed(fit, record, data, ["k[1]", "c[1]", "alpha[1]", "beta[1]", "gamma[1]", "n[1]"])
        row["real-records"] = {"status": out["status"], "explained": out["explained"], "runs": out["runs"],
                               "cpu": cpu, "f0_hz": out["f0_hz"]}
        w = 2 * math.pi * transfer_peak(record, data)
        start = START.with_values({"k[1]": w * w, "c[1]": 2 * 0.05 * w})
        names = default_parameters(start)
        res, cpu = timed(identify, Problem.create(start, record, data, names, prior=0.3), opts)
        row["transfer"] = {"status": res.status.name.lower(), "explained": explained(res), "runs": res.simulations,
                           "cpu": cpu, "f0_hz": math.sqrt(res.parameters["k[1]"]) / (2 * math.pi)}
        rows.append(row)
        print(f"{folder.name:34s}" + "".join(
            f"  {k}: {row[k]['status']:>14s} {100 * row[k]['explained']:5.1f} % {row[k]['runs']:5d} runs "
            f"{row[k]['cpu']:6.1f} s" for k in ("masses", "real-records", "transfer")), flush=True)
    return rows


def eight_levels() -> Building:
    """An 8-level isolated building: stories stiffer at the bottom, 2 % damping, the isolator yielding at ~2 cm."""
    k = np.array([120e3, 300e3, 280e3, 260e3, 240e3, 220e3, 200e3, 180e3])
    return Building(m=np.full(8, 500.0), k=k, c=0.004 * k, alpha=np.r_[0.2, np.ones(7)],
                    beta=np.r_[1250.0, np.full(7, 0.5)], gamma=np.r_[1250.0, np.full(7, 0.5)], n=np.full(8, 2.0))


def synthetic(opts: Options) -> list[dict]:
    """The paper's case and the 8-level building, at 0 and 5 % noise: masses alone against today's start."""
    cases = [("paper, 5 of 5 floors", Building.yielding(5), el_centro(4.0), [f"a[{i}]" for i in range(1, 6)]),
             ("8 levels, 4 of 8 floors", eight_levels(),
              kanai_tajimi(20.0, 0.01, np.random.default_rng(4), pga_g=0.3), ["a[1]", "a[3]", "a[5]", "a[8]"])]
    rows = []
    for label, truth, record, channels in cases:
        with Simulator(truth.levels, outputs=channels) as sim:
            clean = {c: sim.run(truth, record)[c].copy() for c in channels}
        for noise in (0.0, 0.05):
            data = add_noise(clean, noise, np.random.default_rng(1)) if noise else clean
            (res, problem), cpu = timed(identify_from_data, Masses(truth.m), [record], [data], opts)
            names = problem.identify
            guess = initial_guess(truth, np.random.default_rng(2))
            start = guess.with_values({n: guess.parameters()[n] for n in names})
            ref_problem = Problem.create(start, record, data, names, prior=data_prior(names))
            ref, ref_cpu = timed(identify, ref_problem, opts)
            diff = float(np.max(np.abs(res.values - ref.values) / np.maximum(np.abs(ref.values), 1e-12)))
            row = {"case": label, "noise": noise, "names": names, "won": res.start["won"],
                   "masses": {"status": res.status.name.lower(), "cost": res.cost, "runs": res.simulations,
                              "cpu": cpu, "explained": explained(res)},
                   "today": {"status": ref.status.name.lower(), "cost": ref.cost, "runs": ref.simulations,
                             "cpu": ref_cpu, "explained": explained(ref)},
                   "largest_relative_difference": diff,
                   "truth_error": float(np.max(np.abs(res.values - np.array([truth.parameters()[n] for n in names]))
                                               / np.abs([truth.parameters()[n] for n in names])))}
            rows.append(row)
            print(f"{label:26s} noise {noise:4.2f}: {len(names)} parameters ({row['won']} start); masses: "
                  f"{row['masses']['status']} cost {res.cost:.6g}, {res.simulations} runs, {cpu:.1f} s; today: "
                  f"{row['today']['status']} cost {ref.cost:.6g}, {ref.simulations} runs, {ref_cpu:.1f} s; minima "
                  f"differ by {100 * diff:.2g} %, masses' largest error against the truth "
                  f"{100 * row['truth_error']:.2g} %",
                  flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--synthetic", action="store_true", help="the model-data cases instead of the real records")
    ap.add_argument("--json", help="write the numbers here")
    args = ap.parse_args()
    opts = Options(workers=2)
    print(f"machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}")
    out: dict = {"machine": platform.platform()}
    if args.synthetic:
        out["synthetic"] = synthetic(opts)
    else:
        rows = real_records(opts)
        out["real"] = rows
        for k in ("masses", "real-records", "transfer"):
            runs = [r[k]["runs"] for r in rows]
            cpu = [r[k]["cpu"] for r in rows]
            ok = sum(r[k]["status"] in ("converged", "best_fit", "coloured_noise") for r in rows)
            print(f"{k:13s}: {ok} of {len(rows)} converged or best fit; median {np.median(runs):.0f} FMU runs "
                  f"({min(runs)}-{max(runs)}), median {np.median(cpu):.1f} CPU s")
        at_least = sum(r["masses"]["explained"] >= r["real-records"]["explained"] - 1e-3 for r in rows)
        print(f"masses explain at least as much as the real-records start in {at_least} of {len(rows)} events")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
