"""Accuracy of co-simulation's step control on the grid of tests/accuracy_grid.py, against the tests'
independent DOP853 model, side by side with the code before it (bench/forward_run.py's TODAY: fixed-step
RK4 at its default hmax 1e-3 s, run in a subprocess with its own FMU cache); then how error and work
follow the tolerance on three cases.

Printed: the largest relative RMS error over a[1..N] of each case at the defaults, with this code's
internal steps; then error and steps by tolerance. The references restart at every sample and kink
(rtol 1e-11; against rtol 1e-13 they differ by at most 3e-10 on the cases checked).

usage: python bench/accuracy.py [--no-baseline] [--cases 0,5,26]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))
import baseline  # noqa: E402
from accuracy_grid import CASES, error, reference  # noqa: E402
from forward_run import TODAY  # noqa: E402

from hysid import Simulator  # noqa: E402

# run by TODAY's code: each case's building and record at its default hmax
OLD = """
from hysid import Building, GroundMotion, SimulationError, Simulator
RESULT = {}
for name, case in PAYLOAD.items():
    b = Building.from_dict(case["building"])
    with Simulator(b.levels, outputs=[f"a[{i + 1}]" for i in range(b.levels)]) as sim:
        try:
            RESULT[name] = sim.run(b, GroundMotion(case["ag"], case["dt"])).values.tolist()
        except SimulationError as exc:  # RK4 past its stability limit: the response ran away
            RESULT[name] = str(exc).splitlines()[-1]
"""
TOLERANCES = (1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10)
SWEEP = (0, 24, 27)  # a nearly linear isolator, a hard n = 1.5 one at 0.05 g, the n = 1 corner at 1.5 g


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--no-baseline", action="store_true", help="skip the column of the code before this change")
    ap.add_argument("--cases", help="indices of the cases to run (default: all)")
    args = ap.parse_args()
    chosen = [CASES[int(i)] for i in args.cases.split(",")] if args.cases else CASES
    t0 = time.perf_counter()
    refs = {case.name: reference(case) for case in chosen}
    print(f"references: {len(refs)} in {time.perf_counter() - t0:.0f} s")
    old = {} if args.no_baseline else baseline.run(OLD, {
        case.name: {"building": case.building().to_dict(), "ag": case.ground_motion().ag.tolist(),
                    "dt": case.ground_motion().dt} for case in chosen}, rev=TODAY)
    sims: dict[int, Simulator] = {}

    def simulator(levels: int) -> Simulator:
        if levels not in sims:
            sims[levels] = Simulator(levels, outputs=[f"a[{i + 1}]" for i in range(levels)])
        return sims[levels]

    print("\n| # | case | today (hmax 1e-3 s) | this code | internal steps |")
    print("|---|---|---|---|---|")
    worst = 0.0
    for case in chosen:
        sim = simulator(case.levels)
        err = error(sim.run(case.building(), case.ground_motion()).values, refs[case.name])
        worst = max(worst, err)
        today = "" if not old else old[case.name] if isinstance(old[case.name], str) else \
            f"{error(np.array(old[case.name]), refs[case.name]):.1e}"
        print(f"| {CASES.index(case)} | {case.name} | {today} | {err:.1e} | {sim.internal_steps} |", flush=True)
    print(f"largest error at the defaults: {worst:.2e}")

    sweep = [CASES[i] for i in SWEEP if CASES[i] in chosen]
    if sweep:
        print("\nerror (internal steps) by tolerance:")
        print("| case | " + " | ".join(f"{t:g}" for t in TOLERANCES) + " |")
        print("|---|" + "---|" * len(TOLERANCES))
        for case in sweep:
            sim = simulator(case.levels)
            cells = []
            for tol in TOLERANCES:
                values = sim.run(case.building(), case.ground_motion(), tolerance=tol).values
                cells.append(f"{error(values, refs[case.name]):.1e} ({sim.internal_steps})")
            print(f"| {case.name} | " + " | ".join(cells) + " |", flush=True)
    for sim in sims.values():
        sim.close()


if __name__ == "__main__":
    main()
