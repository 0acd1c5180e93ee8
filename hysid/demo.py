"""`hysid demo`: the seed paper's case end to end, then the yielding isolator the data can resolve."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from hysid.building import Building
from hysid.identify import IdentificationResult, Options, identify
from hysid.problem import PAPER_PARAMETERS, Problem, add_noise
from hysid.records import el_centro
from hysid.sensitivity import ResponseModel, default_workers
from hysid.simulator import Simulator

CHANNELS = [f"a[{i}]" for i in range(1, 6)]
# errors the paper reports (Han & Zhang 2018): stiffness <= 0.5 %, damping <= 10 %, and at 5 % noise
# alpha 0.1960, beta 0.5012, gamma 0.4950, n 2.04
PAPER_REPORTED = {"k": "<= 0.5", "c": "<= 10"}
PAPER_5PCT = {"alpha[1]": 0.1960, "beta[1]": 0.5012, "gamma[1]": 0.4950, "n[1]": 2.04}


def initial_guess(truth: Building, rng: np.random.Generator, spread: float = 0.3) -> Building:
    """The true building with each identified parameter off by up to `spread` (uniform, seeded)."""
    p = truth.parameters()
    return truth.with_values({n: p[n] * (1 + rng.uniform(-spread, spread)) for n in PAPER_PARAMETERS})


def table(result: IdentificationResult, truth: Building, noise: float, paper_case: bool) -> str:
    """The paper's table form: true, identified, error, with the standard error and the paper's figure."""
    tv = truth.parameters()
    lines = [f"  {'parameter':10s} {'true':>11s} {'identified':>12s} {'error %':>9s} {'std %':>9s}  "
             f"{'paper':>8s}",
             "  " + "-" * 66]
    for name, value, std in zip(result.names, result.values, result.std):
        true = tv[name]
        err = (value - true) / true * 100
        rel = std / abs(true) * 100
        paper = PAPER_REPORTED.get(name.split("[")[0], "")
        if paper_case and noise == 0.05 and name in PAPER_5PCT:
            paper = f"{(PAPER_5PCT[name] - true) / true * 100:+.1f}"
        flag = "  (not determined)" if name in result.undetermined else ""
        lines.append(f"  {name:10s} {true:11.5g} {value:12.6g} {err:+9.3f} {rel:9.3g}  {paper:>8s}{flag}")
    return "\n".join(lines)


def _case(title: str, truth: Building, duration: float, noises: list[float], rng: np.random.Generator,
          opts: Options, paper_case: bool) -> dict[float, tuple[Problem, IdentificationResult]]:
    record = el_centro(duration)
    with Simulator(truth.levels, outputs=CHANNELS) as sim:
        clean = sim.run(truth, record)
    guess = initial_guess(truth, rng)
    out = {}
    with ResponseModel(guess, record, CHANNELS, PAPER_PARAMETERS, workers=opts.workers) as model:
        for noise in noises:
            measured = add_noise({c: clean[c] for c in CHANNELS}, noise, rng) if noise else \
                {c: clean[c] for c in CHANNELS}
            problem = Problem.create(guess, record, measured, PAPER_PARAMETERS)
            result = identify(problem, opts, model)
            status = "converged" if result.converged else "NOT converged"
            print(f"\n{title}, {noise * 100:.0f} % noise: {status} in {result.iterations} iterations, "
                  f"{result.simulations} FMU runs, {result.wall_time:.2f} s ({result.reason})")
            print(table(result, truth, noise, paper_case))
            if result.undetermined:
                print(f"  the data do not determine (relative std > {opts.undetermined_rse:.0%}): "
                      + ", ".join(result.undetermined))
            out[noise] = (problem, result)
    return out


def run_demo(out: Path, seed: int = 1) -> int:
    """Run both cases, print the tables, write Fig. 2 and Fig. 3 analogues to `out`."""
    from hysid.figures import plot_fit, plot_hysteresis
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    opts = Options(workers=default_workers())
    print("hysid demo: Han & Zhang (2018) base-isolated shear building, El Centro 1940 NS, five floor "
          "accelerations, 14 parameters, initial guesses up to 30 % off")
    paper = _case("paper's building, 4 s", Building.paper(), 4.0, [0.0, 0.05, 0.10], rng, opts, True)
    print("\nWith beta = gamma = 0.5 m^-2 the isolator yields at 1 m and drifts 5 cm: its Bouc-Wen parameters "
          "barely touch the response (Cramer-Rao bound ~900 % at 5 % noise), so no method can measure them "
          "from these data; the standard errors say so.")
    yielding = _case("yielding isolator (beta = gamma = 5000 m^-2), 20 s", Building.yielding(), 20.0, [0.05],
                     rng, opts, False)
    problem, result = paper[0.05]
    fitted = dict(zip(problem.channels, result.fitted.T))
    plot_fit(problem.record.t, problem.measured, fitted, out / "fig2_accelerations.png",
             "Fig. 2 analogue: measured (5 % noise) and identified floor accelerations")
    problem, result = yielding[0.05]
    with Simulator(5) as sim:
        loops = {"initial guess": sim.run(problem.building, problem.record),
                 "identified (5 % noise)": sim.run(problem.building_with(result.values), problem.record),
                 "true": sim.run(Building.yielding(), problem.record)}
    plot_hysteresis(loops, Building.yielding(), out / "fig3_hysteresis.png",
                    "Fig. 3 analogue: isolator hysteresis, yielding case")
    print(f"\nwrote {out}/fig2_accelerations.png and {out}/fig3_hysteresis.png "
          f"({time.perf_counter() - t0:.1f} s in all)")
    return 0
