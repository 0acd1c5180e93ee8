"""Bayesian Monte Carlo study of the identification's honesty (the paper's building, 4 s of El Centro).

For the check to be consistent, the prior is the distribution the start is drawn from: prior std
absolute, 0.3 x the true value, the same for every seed; start = truth + that std x N(0, 1), redrawn
inside the bounds; the prior centred on the start. For each of `--seeds` seeds at each noise level:
one noise realization, one start, the MAP with its posterior std. Reported per parameter: the RMS of
(error / posterior std) (1 for an honest std), how often the 95 % interval covers the truth, the mean
data share; and how many runs converged, how many reached the global minimum (the objective of a
second fit started at the truth, with the same prior, is not lower by more than 0.01), the median
FMU runs. With `--baseline` the same seeds are fitted by scipy's least_squares (trf) on the residual
with the prior rows appended and a Laplace covariance, on the same runner: the baseline the issue
names.

Criteria (PASS/FAIL): every run converged at the global minimum; RMS z in 0.8-1.25 and coverage in
88-100 % for every parameter; median FMU runs at 5 % noise at most 417 (a third of the 1252 the
maximum-likelihood loop took before the prior).

usage: python bench/monte_carlo.py [--seeds 30] [--noise 0.05 0.10] [--workers 2] [--baseline]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from hysid import Building, Simulator, el_centro
from hysid.identification import Options, identify
from hysid.problem import PAPER_PARAMETERS, Prior, Problem, add_noise
from hysid.sensitivity import ResponseModel, default_workers, stack
from hysid.synthetic import kanai_tajimi

CHANNELS = [f"a[{i}]" for i in range(1, 6)]


def draw_start(true: np.ndarray, std: np.ndarray, lo: np.ndarray, hi: np.ndarray, rng: np.random.Generator):
    """truth + std x N(0, 1), each parameter redrawn until it lies inside its bounds (strictly for k, c > 0)."""
    x = true.copy()
    for j in range(true.size):
        while True:
            x[j] = true[j] + std[j] * rng.standard_normal()
            if lo[j] < x[j] <= hi[j] or (lo[j] == x[j] and not np.isinf(lo[j]) and lo[j] != 0):
                break
    return x


def baseline(problem: Problem, model: ResponseModel) -> tuple[np.ndarray, np.ndarray, int, bool]:
    """scipy least_squares (trf) on the residual with the prior rows appended; Laplace covariance."""
    from scipy.optimize import least_squares
    prior = problem.prior
    data = stack([e.data() for e in problem.experiments])
    scale = problem.scale
    lo, hi = problem.scaled_bounds()
    R = np.linalg.cholesky(prior.precision(scale)).T
    theta0 = prior.mean / scale
    runs = [0]
    # the noise level as the identification estimates it at the start: each channel's residual RMS
    y0 = stack(model.simulate(problem.initial_values()))
    e = problem.experiments[0]
    nc = len(e.channels)

    def residual(theta):
        runs[0] += 1
        try:
            y = stack(model.simulate(theta * scale))
        except Exception:
            return np.full(data.size + theta.size, 1e6)
        return np.concatenate([(data - y) / sigma_rows, R @ (theta - theta0)])

    # two passes: weights from the residual of the previous one (the noise is not given)
    sigma_rows = np.tile(np.sqrt(np.mean((data - y0).reshape(-1, nc) ** 2, axis=0)), e.samples)
    sol = least_squares(residual, np.clip(problem.initial_values() / scale, lo + 1e-12, hi), bounds=(lo, hi),
                        method="trf", x_scale="jac")
    sigma_rows = np.tile(np.sqrt(np.mean(sol.fun[:data.size].reshape(-1, nc) ** 2, axis=0)) * sigma_rows[:nc],
                         e.samples)
    sol = least_squares(residual, sol.x, bounds=(lo, hi), method="trf", x_scale="jac")
    cov = np.linalg.inv(sol.jac.T @ sol.jac)
    return sol.x * scale, np.sqrt(np.diag(cov)) * scale, runs[0], bool(sol.success)


def run(seeds: int, noises: list[float], workers: int, with_baseline: bool = False,
        excitation: str = "elcentro") -> bool:
    truth = Building.paper()
    if excitation == "elcentro":
        record = el_centro(4.0)
    else:  # one synthetic earthquake for every seed, as the sequential study's records
        record = kanai_tajimi(4.0, 0.02, np.random.default_rng(2027))
    with Simulator(5, outputs=CHANNELS) as sim:
        r = sim.run(truth, record)
    clean = {c: r[c] for c in CHANNELS}
    names = PAPER_PARAMETERS
    true = np.array([truth.parameters()[n] for n in names])
    prior_std = 0.3 * np.abs(true)
    opts = Options(workers=workers)
    ok = True
    template = Problem.create(truth, record, clean, names)
    lo = np.array([template.bounds[n][0] for n in names])
    hi = np.array([template.bounds[n][1] for n in names])
    with ResponseModel(template, workers=workers) as model:
        for noise in noises:
            rng = np.random.default_rng(round(2026 + 1000 * noise))
            t0 = time.perf_counter()
            z, cover, share, runs, conv, glob, base = [], [], [], [], 0, 0, []
            for _ in range(seeds):
                measured = add_noise(clean, noise, rng)
                start = draw_start(true, prior_std, lo, hi, rng)
                guess = truth.with_values(dict(zip(names, start)))
                prior = Prior.independent(names, start, prior_std)
                problem = Problem.create(guess, record, measured, names, prior=prior)
                res = identify(problem, opts, model)
                check = identify(problem, opts, model, start=true)  # the global minimum's objective
                at_global = res.cost <= check.cost + 0.01
                conv += res.converged
                glob += res.converged and at_global
                z.append((res.values - true) / res.std)
                cover.append([a <= t <= b for t, (a, b) in zip(true, map(res.interval, names))])
                share.append(res.data_share)
                runs.append(res.simulations)
                if with_baseline:
                    values, std, n_runs, success = baseline(problem, model)
                    # a local minimum: more than 3 posterior std from the global one in some parameter
                    local = bool(np.max(np.abs(values - check.values) / check.std) > 3)
                    base.append(((values - true) / std, np.abs(values - true) <= 1.959964 * std, n_runs, success,
                                 local))
            z, cover, share = np.array(z), np.array(cover), np.array(share)
            zrms = np.sqrt(np.mean(z ** 2, axis=0))
            coverage = cover.mean(axis=0)
            print(f"\npaper's building, {record.name or excitation} 4 s, {noise:.0%} noise, {seeds} seeds: "
                  f"{conv} converged, {glob} at the global minimum, FMU runs median {np.median(runs):.0f} "
                  f"(max {max(runs)}), {time.perf_counter() - t0:.0f} s")
            print("| parameter | RMS z | 95 % coverage | mean data share |" + (" baseline RMS z | baseline coverage |"
                                                                           if with_baseline else ""))
            print("|---|---|---|---|" + ("---|---|" if with_baseline else ""))
            bz = np.array([b[0] for b in base]) if base else None
            bc = np.array([b[1] for b in base]) if base else None
            for j, n in enumerate(names):
                extra = f" {np.sqrt(np.mean(bz[:, j] ** 2)):.2f} | {bc[:, j].mean() * 100:.0f} % |" if base else ""
                print(f"| {n} | {zrms[j]:.2f} | {coverage[j] * 100:.0f} % | {share[:, j].mean():.3f} |" + extra)
            if base:
                print("baseline (least_squares trf, prior rows): FMU runs median "
                      f"{np.median([b[2] for b in base]):.0f}, reported success {sum(b[3] for b in base)} of {seeds}, "
                      f"local minima {sum(b[4] for b in base)} "
                      f"({sum(b[3] and b[4] for b in base)} of them reported as success)")
            c_global = glob == seeds
            c_z = bool(np.all((zrms >= 0.8) & (zrms <= 1.25)))
            c_cover = bool(np.all((coverage >= 0.88) & (coverage <= 1.0)))
            print(f"all converged at the global minimum: {'PASS' if c_global else 'FAIL'} ({glob} of {seeds})")
            print(f"RMS z in 0.8-1.25 for every parameter: {'PASS' if c_z else 'FAIL'} "
                  f"(range {zrms.min():.2f}-{zrms.max():.2f})")
            print(f"95 % coverage in 88-100 % for every parameter: {'PASS' if c_cover else 'FAIL'} "
                  f"(lowest {coverage.min() * 100:.0f} %)")
            ok &= c_global and c_z and c_cover
            if noise == 0.05:
                c_runs = float(np.median(runs)) <= 417
                print(f"median FMU runs at 5 % noise <= 417: {'PASS' if c_runs else 'FAIL'} ({np.median(runs):.0f})")
                ok &= c_runs
    return ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--noise", type=float, nargs="+", default=[0.05, 0.10])
    ap.add_argument("--workers", type=int, default=default_workers())
    ap.add_argument("--baseline", action="store_true", help="also fit every seed with scipy least_squares")
    ap.add_argument("--excitation", choices=["elcentro", "kanai-tajimi"], default="elcentro")
    args = ap.parse_args()
    sys.exit(0 if run(args.seeds, args.noise, args.workers, args.baseline, args.excitation) else 1)


if __name__ == "__main__":
    main()
