"""What the data checks and the residual analysis cost (issue 21's last measured target): the same fits of good
records with and without the data checks (Options.screen), alternated in one run; and the residual analysis's
share of a fit's time, timed on its own.

usage: python bench/screening_cost.py [--records 20]
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hysid import Building, Options, Problem, identify  # noqa: E402
from hysid.departures import measured  # noqa: E402
from hysid.identification import fit_test  # noqa: E402
from hysid.objective import Objective  # noqa: E402
from hysid.problem import PAPER_PARAMETERS  # noqa: E402
from hysid.synthetic import kanai_tajimi  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--records", type=int, default=20)
    args = p.parse_args()
    print(f"machine: {platform.machine()}, python {platform.python_version()}")
    truth, rng = Building.paper(), np.random.default_rng(5)
    on, off = Options(workers=2), Options(workers=2, screen=False)
    t_on = t_off = runs_on = runs_off = t_tests = 0.0
    for j in range(args.records):
        rec = kanai_tajimi(4.0, 0.02, rng)
        problem = Problem.create(truth, rec, measured("white-noise", truth, rec, seed=900 + j), PAPER_PARAMETERS,
                                 prior=0.3)
        for opts in ((on, off) if j % 2 else (off, on)):  # alternated: the load falls on both alike
            t0 = time.perf_counter()
            r = identify(problem, opts)
            dt = time.perf_counter() - t0
            if opts.screen:
                t_on, runs_on = t_on + dt, runs_on + r.simulations
            else:
                t_off, runs_off = t_off + dt, runs_off + r.simulations
        # the residual analysis alone, as each fit runs it (once per start)
        objective = Objective(problem, replace(off))
        pt = objective.point(r.values / problem.scale, r.fitted)
        t0 = time.perf_counter()
        fit_test(problem, objective, pt, 14.0, off)
        t_tests += time.perf_counter() - t0
    print(f"{args.records} good records of the paper's building (4 s, 5 % noise): with the data checks "
          f"{t_on:.2f} s, {runs_on:.0f} FMU runs; without {t_off:.2f} s, {runs_off:.0f} runs; "
          f"ratio {t_on / t_off:.3f} (time), {runs_on / runs_off:.3f} (runs)")
    print(f"the residual analysis: {1e3 * t_tests / args.records:.1f} ms a fit, "
          f"{100 * t_tests / t_off:.1f} % of the fits' time without the checks")


if __name__ == "__main__":
    main()
