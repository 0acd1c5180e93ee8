"""`hysid demo`: the seed paper's case end to end, the yielding isolator the data can resolve, and a
building monitored record by record until a story softens."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from hysid.building import Building, parameter_unit
from hysid.identification import IdentificationResult, Options, identify
from hysid.problem import DEFAULT_PRIOR, PAPER_PARAMETERS, Problem, add_noise, parse_prior
from hysid.records import el_centro
from hysid.sensitivity import ResponseModel, default_workers
from hysid.sequential import BLOCK, CUSUM_KAPPA, Monitor, MonitorSettings, cusum_threshold
from hysid.simulator import Simulator
from hysid.synthetic import kanai_tajimi

CHANNELS = [f"a[{i}]" for i in range(1, 6)]
# errors the paper reports (Han & Zhang 2018): stiffness <= 0.5 %, damping <= 10 %, and at 5 % noise
# alpha 0.1960, beta 0.5012, gamma 0.4950, n 2.04
PAPER_REPORTED = {"k": "<= 0.5", "c": "<= 10"}
PAPER_5PCT = {"alpha[1]": 0.1960, "beta[1]": 0.5012, "gamma[1]": 0.4950, "n[1]": 2.04}
#: the sequential part: forgetting per record, false alarms per record, the loss and when it starts
FORGETTING = 0.001
ALERT_RATE = 0.001
LOSS, LOSS_STORY, LOSS_FROM, RECORDS = 0.01, 2, 9, 14


def initial_guess(truth: Building, rng: np.random.Generator, spread: float = 0.3) -> Building:
    """The true building with each identified parameter off by up to `spread` (uniform, seeded)."""
    p = truth.parameters()
    return truth.with_values({n: p[n] * (1 + rng.uniform(-spread, spread)) for n in PAPER_PARAMETERS})


def table(result: IdentificationResult, truth: Building, noise: float, paper_case: bool) -> str:
    """The paper's table form: true, identified, error, with the posterior std, the data share, the flags
    and the paper's figure."""
    tv = truth.parameters()
    lines = [f"  {'parameter':10s} {'unit':6s} {'true':>10s} {'identified':>11s} {'error %':>9s} {'std %':>8s} "
             f"{'data':>6s}  {'paper %':>8s}  flags",
             "  " + "-" * 85]
    flags = result.flags
    for j, (name, value, std) in enumerate(zip(result.names, result.values, result.std)):
        true = tv[name]
        err = (value - true) / true * 100
        rel = std / abs(true) * 100
        paper = PAPER_REPORTED.get(name.split("[")[0], "")
        if paper_case and noise == 0.05 and name in PAPER_5PCT:
            paper = f"{(PAPER_5PCT[name] - true) / true * 100:+.1f}"
        lines.append(f"  {name:10s} {parameter_unit(name):6s} {true:10.5g} {value:11.6g} {err:+9.3f} {rel:8.3g} "
                     f"{result.data_share[j]:6.2f}  {paper:>8s}  {', '.join(flags[name])}")
    return "\n".join(lines)


def _case(title: str, truth: Building, duration: float, noises: list[float], rng: np.random.Generator,
          opts: Options, paper_case: bool) -> dict[float, tuple[Problem, IdentificationResult]]:
    record = el_centro(duration)
    with Simulator(truth.levels, outputs=CHANNELS) as sim:
        clean = sim.run(truth, record)
    guess = initial_guess(truth, rng)
    measured = {c: clean[c] for c in CHANNELS}
    out = {}
    with ResponseModel(Problem.create(guess, record, measured, PAPER_PARAMETERS), workers=opts.workers) as model:
        for noise in noises:
            data = add_noise(measured, noise, rng) if noise else measured
            problem = Problem.create(guess, record, data, PAPER_PARAMETERS, prior=DEFAULT_PRIOR)
            result = identify(problem, opts, model)
            status = "converged" if result.converged else "NOT converged"
            print(f"\n{title}, {noise * 100:.0f} % noise: {status} in {result.iterations} iterations, "
                  f"{result.simulations} FMU runs, {result.wall_time:.2f} s ({result.reason})")
            print(table(result, truth, noise, paper_case))
            if result.prior_dominated:
                print(f"  prior-dominated (data share < {opts.prior_dominated:.0%}; the value is the initial guess, "
                      "moved a little by the data): " + ", ".join(result.prior_dominated))
            out[noise] = (problem, result)
    return out


def _sequence(out: Path, rng: np.random.Generator, opts: Options) -> None:
    """Records of one building, one at a time, each updating the posterior; a story loses stiffness."""
    from hysid.figures import plot_sequence
    truth = Building.paper()
    design = initial_guess(truth, rng)
    names = PAPER_PARAMETERS
    x0 = np.array([design.parameters()[n] for n in names])
    prior0 = parse_prior(DEFAULT_PRIOR, names, x0)
    threshold = cusum_threshold(ALERT_RATE, sum(n.startswith("k[") for n in names))
    print(f"\nmonitoring: {RECORDS} records of 4 s (Kanai-Tajimi ground motions, 0.3 g, 5 % noise), each fitted with "
          f"the posterior so far as its prior (the last {BLOCK} records fitted together; forgetting {FORGETTING:g} "
          f"per record); story {LOSS_STORY} loses "
          f"{LOSS:.0%} of its stiffness from record {LOSS_FROM} on; alarm: CUSUM of the stiffness innovations, "
          f"kappa {CUSUM_KAPPA:g}, h {threshold:.2f} (false alarms {ALERT_RATE:g} per record)")
    print(f"  {'record':>6s} {'k[1] kN/m':>16s} {'k[2] kN/m':>16s} {'k[3] kN/m':>16s} {'c[1] N.s/m':>14s}  alarms")
    estimates, alerts = [], []
    key = f"k[{LOSS_STORY}]"
    with Simulator(5, outputs=CHANNELS) as sim:
        settings = MonitorSettings(prior=prior0, forgetting=FORGETTING, alert_rate=ALERT_RATE, options=opts)
        monitor = Monitor(design, names, settings, simulator=sim)
        for j in range(1, RECORDS + 1):
            building = truth.with_values({key: truth.parameters()[key] * (1 - LOSS)}) if j >= LOSS_FROM else truth
            record = kanai_tajimi(4.0, 0.02, rng)
            response = sim.run(building, record)
            measured = add_noise({c: response[c] for c in CHANNELS}, 0.05, rng)
            up = monitor.add(f"r{j}", record, measured)
            est = dict(up.result.to_dict(), prior_dominated=up.prior_dominated)
            estimates.append(est)
            for a in up.alarms:
                alerts.append(dict(a.to_dict(), x=j))
            cells = " ".join(f"{up.result.parameters[n] / u:8.2f} +- {est['std'][n] / u:5.2f}"
                             for n, u in (("k[1]", 1e3), ("k[2]", 1e3), ("k[3]", 1e3), ("c[1]", 1.0)))
            note = "; ".join(f"{a.parameter} {a.before / 1e3:.2f} -> {a.after / 1e3:.2f} kN/m (S {a.statistic:.1f})"
                             for a in up.alarms)
            print(f"  {j:6d} {cells}  {note}")
    found = [a for a in alerts if a["parameter"] == key]
    if found:
        print(f"  the {LOSS:.0%} loss of {key} from record {LOSS_FROM} was found at record {found[0]['x']}")
    else:
        print(f"  the {LOSS:.0%} loss of {key} from record {LOSS_FROM} was not found within {RECORDS} records")
    others = [a for a in alerts if a["parameter"] != key or a["x"] < LOSS_FROM]
    if others:
        print(f"  false alarms: {', '.join(a['parameter'] + ' at record ' + str(a['x']) for a in others)}")
    truth_values = {n: truth.parameters()[n] for n in names}
    plot_sequence(np.arange(1, RECORDS + 1), estimates, out / "fig4_sequence.png", truth_values, alerts,
                  title=f"estimates +- 2 std record by record; {key} loses {LOSS:.0%} from record {LOSS_FROM} (dashed: "
                        "truth before the loss; red: alarm)")


def run_demo(out: Path, seed: int = 1) -> int:
    """Run the cases, print the tables, write Fig. 2 and Fig. 3 analogues and the monitoring figure to `out`."""
    from hysid.figures import plot_fit, plot_hysteresis
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    opts = Options(workers=default_workers())
    print("hysid demo: Han & Zhang (2018) base-isolated shear building, El Centro 1940 NS, five floor "
          "accelerations, 14 parameters, initial guesses up to 30 % off; the prior: each initial guess with a "
          f"relative std of {DEFAULT_PRIOR:.0%}, the noise level estimated with the parameters")
    paper = _case("paper's building, 4 s", Building.paper(), 4.0, [0.0, 0.05, 0.10], rng, opts, True)
    print("\nWith beta = gamma = 0.5 m^-2 the isolator yields at 1 m and drifts 5 cm: its Bouc-Wen parameters "
          "barely touch the response (Cramer-Rao bound ~900 % at 5 % noise), so no method can measure them "
          "from these data: their data share says so, and they keep the prior's value and std.")
    yielding = _case("yielding isolator (beta = gamma = 5000 m^-2), 20 s", Building.yielding(), 20.0, [0.05],
                     rng, opts, False)
    _sequence(out, rng, opts)
    problem, result = paper[0.05]
    fitted = dict(zip(problem.channels, result.fitted[0].T))
    plot_fit(problem.record.t, problem.measured, fitted, out / "fig2_accelerations.png",
             "Fig. 2 analogue: measured (5 % noise) and identified floor accelerations")
    problem, result = yielding[0.05]
    with Simulator(5) as sim:
        loops = {"initial guess": sim.run(problem.building, problem.record),
                 "identified (5 % noise)": sim.run(problem.building_with(result.values), problem.record),
                 "true": sim.run(Building.yielding(), problem.record)}
    plot_hysteresis(loops, Building.yielding(), out / "fig3_hysteresis.png",
                    "Fig. 3 analogue: isolator hysteresis, yielding case")
    print(f"\nwrote {out}/fig2_accelerations.png, {out}/fig3_hysteresis.png and {out}/fig4_sequence.png "
          f"({time.perf_counter() - t0:.1f} s in all)")
    return 0
