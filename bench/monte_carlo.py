"""Monte Carlo study of the identification's honesty (yielding isolator, 20 s of El Centro, 5 % noise).

For `--seeds` noise realizations (each from its own random initial guess up to 30 % off): the RMS error
of each parameter against its Cramer-Rao standard deviation (computed at the truth from central
sensitivities), and how often the reported 95 % interval covers the truth. Then `--starts` random
initial guesses up to 50 % off on one realization: how many reach the best fit.
Prints a table and PASS/FAIL for: RMS error <= 1.3 x CRB, coverage in [85 %, 100 %], >= 95 % of starts.

usage: python bench/monte_carlo.py [--seeds 30] [--starts 20] [--workers 2]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from hysid import Building, Simulator, el_centro
from hysid.demo import initial_guess
from hysid.identify import Options, identify
from hysid.problem import PAPER_PARAMETERS, Problem, add_noise
from hysid.sensitivity import ResponseModel, default_workers

CHANNELS = [f"a[{i}]" for i in range(1, 6)]


def cramer_rao(truth: Building, record, clean: dict, noise: float, model: ResponseModel) -> np.ndarray:
    """Standard deviations of an efficient estimator: (J^T Sigma^-1 J)^-1 at the truth."""
    x = np.array([truth.parameters()[n] for n in PAPER_PARAMETERS])
    y = model.simulate(x)
    lo, hi = np.full(x.size, -np.inf), np.full(x.size, np.inf)
    S = model.sensitivities(x, y, np.ones_like(x), lo, hi, "central")  # d y / d x (unscaled)
    sigma = np.array([noise * np.sqrt(np.mean(clean[c] ** 2)) for c in CHANNELS])
    Jw = S / np.tile(sigma, record.ag.size)[:, None]
    return np.sqrt(np.diag(np.linalg.inv(Jw.T @ Jw)))


def run(seeds: int, starts: int, workers: int, noise: float = 0.05, duration: float = 20.0) -> bool:
    truth = Building.yielding()
    record = el_centro(duration)
    with Simulator(5, outputs=CHANNELS) as sim:
        r = sim.run(truth, record)
    clean = {c: r[c] for c in CHANNELS}
    true = np.array([truth.parameters()[n] for n in PAPER_PARAMETERS])
    rng = np.random.default_rng(2026)
    opts = Options(workers=workers)
    t0 = time.perf_counter()
    with ResponseModel(truth, record, CHANNELS, PAPER_PARAMETERS, workers=workers) as model:
        crb = cramer_rao(truth, record, clean, noise, model)
        est, std, cover, conv = [], [], np.zeros(true.size), 0
        for _ in range(seeds):
            measured = add_noise(clean, noise, rng)
            guess = initial_guess(truth, rng)
            res = identify(Problem.create(guess, record, measured, PAPER_PARAMETERS), opts, model)
            conv += res.converged
            est.append(res.values)
            std.append(res.std)
            cover += [lo <= t <= hi for t, (lo, hi) in zip(true, map(res.interval, PAPER_PARAMETERS))]
        est, std = np.array(est), np.array(std)
        rms = np.sqrt(np.mean((est - true) ** 2, axis=0))
        coverage = cover / seeds
        # many starts on one realization
        measured = add_noise(clean, noise, rng)
        problem = Problem.create(truth, record, measured, PAPER_PARAMETERS)
        runs = []
        for _ in range(starts):
            theta = true * (1 + rng.uniform(-0.5, 0.5, true.size))
            runs.append(identify(problem, opts, model, start=np.clip(theta, [b[0] for b in problem.bounds.values()],
                                                                      [b[1] for b in problem.bounds.values()])))
    best = min(runs, key=lambda x: x.cost)
    reached = sum(x.converged and np.all(np.abs(x.values - best.values) <= 0.1 * best.std) for x in runs)
    print(f"yielding isolator, {duration:g} s, {noise:.0%} noise, {seeds} seeds, {conv} converged, "
          f"{time.perf_counter() - t0:.0f} s")
    print("| parameter | true | CRB std % | RMS error % | RMS / CRB | mean reported std % | 95 % coverage |")
    print("|---|---|---|---|---|---|---|")
    for j, n in enumerate(PAPER_PARAMETERS):
        print(f"| {n} | {true[j]:g} | {crb[j] / true[j] * 100:.3g} | {rms[j] / true[j] * 100:.3g} | "
              f"{rms[j] / crb[j]:.2f} | {std[:, j].mean() / true[j] * 100:.3g} | {coverage[j] * 100:.0f} % |")
    ok_rms = bool(np.all(rms <= 1.3 * crb))
    ok_cover = bool(np.all((coverage >= 0.85) & (coverage <= 1.0)))
    ok_starts = reached >= 0.95 * starts
    print(f"RMS error <= 1.3 x CRB for every parameter: {'PASS' if ok_rms else 'FAIL'} "
          f"(worst ratio {np.max(rms / crb):.2f})")
    print(f"95 % intervals cover the truth in 85-100 %: {'PASS' if ok_cover else 'FAIL'} "
          f"(lowest {coverage.min() * 100:.0f} %)")
    print(f"random starts up to 50 % off reaching the best fit: {reached} of {starts} "
          f"{'PASS' if ok_starts else 'FAIL'}")
    return ok_rms and ok_cover and ok_starts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--starts", type=int, default=20)
    ap.add_argument("--workers", type=int, default=default_workers())
    args = ap.parse_args()
    sys.exit(0 if run(args.seeds, args.starts, args.workers) else 1)


if __name__ == "__main__":
    main()
