"""Accuracy of the FMU's fixed-step RK4 (split at the Bouc-Wen kinks) against the tests' DOP853 reference,
by internal step; the basis of the default hmax in fmu/config.h.

The reference (tests/reference.py) restarts at every sample and at every zero of a yielding story's
drift rate and z, rtol 1e-12: its own error is about 1e-11. Printed: the largest relative RMS error
over a[1..N] on 4 s of El Centro for each case, at this code's steps and, side by side, for the code
before this change (bench/baseline.py's BEFORE: linear input, no kink location, its Python loop);
then the order table of the yielding n = 1 case.

usage: python bench/rk4_accuracy.py [--no-baseline]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))
import baseline  # noqa: E402
from forward_run import yielding_n1  # noqa: E402
from reference import reference_response, relative_rms  # noqa: E402

from hysid import Building, Simulator, el_centro  # noqa: E402

STEPS = (2e-3, 0.02 / 12, 0.02 / 14, 1.25e-3, 1e-3, 5e-4, 2.5e-4)
MAIN_STEPS = (1e-3, 5e-4, 2.5e-4)
ORDER_STEPS = tuple(0.02 / 2 ** k for k in range(8))

OLD = """
from hysid import Building, Simulator, el_centro
rec = el_centro(4.0)
RESULT = {}
for name, b in PAYLOAD["cases"].items():
    b = Building.from_dict(b)
    with Simulator(b.levels) as sim:
        RESULT[name] = [sim.run(b, rec, hmax=h).matrix([f"a[{i + 1}]" for i in range(b.levels)]).tolist()
                        for h in PAYLOAD["steps"]]
"""


def cases() -> dict[str, Building]:
    paper_n1 = Building.paper()
    paper_n1.n[0] = 1.0
    eight = Building.yielding(8)
    eight.alpha[1], eight.beta[1], eight.gamma[1] = 0.5, 3000.0, 1000.0  # a second Bouc-Wen story
    return {"paper (n=2)": Building.paper(), "paper, n=1": paper_n1, "yielding (n=2, 1 cm)": Building.yielding(),
            "yielding, n=1 (1 cm)": yielding_n1(), "N=8, two Bouc-Wen stories": eight}


def error(values: np.ndarray, ref: dict) -> float:
    return max(relative_rms(values[:, i], ref["a"][:, i]) for i in range(values.shape[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--no-baseline", action="store_true", help="skip the columns of the code before this change")
    args = ap.parse_args()
    rec = el_centro(4.0)
    refs = {}
    with Simulator(5) as sim:
        default = sim.default_hmax
    print(f"this code, default input (cubic), default hmax {default:g} s:")
    print("| case | " + " | ".join(f"{h:.4g} s" for h in STEPS) + " |")
    print("|---|" + "---|" * len(STEPS))
    for name, b in cases().items():
        p = {k: np.asarray(v, float) for k, v in b.to_dict().items()}
        refs[name] = {form: reference_response(p, rec.ag, rec.dt, rtol=1e-12, atol=1e-15, kinks=True, input=form)
                      for form in ("cubic", "linear")}
        with Simulator(b.levels) as sim:
            acc = [f"a[{i + 1}]" for i in range(b.levels)]
            errs = [error(sim.run(b, rec, hmax=h).matrix(acc), refs[name]["cubic"]) for h in STEPS]
        print(f"| {name} | " + " | ".join(f"{e:.1e}" for e in errs) + " |", flush=True)

    if not args.no_baseline:
        old = baseline.run(OLD, {"cases": {n: b.to_dict() for n, b in cases().items()}, "steps": MAIN_STEPS})
        print("\nthe same cases, linear input: before this change (no kink location) against this code")
        print("| case | " + " | ".join(f"before {h:g} s | this {h:g} s" for h in MAIN_STEPS) + " |")
        print("|---|" + "---|---|" * len(MAIN_STEPS))
        for name, b in cases().items():
            acc = [f"a[{i + 1}]" for i in range(b.levels)]
            with Simulator(b.levels) as sim:
                ours = [error(sim.run(b, rec, hmax=h, input="linear").matrix(acc), refs[name]["linear"])
                        for h in MAIN_STEPS]
            theirs = [error(np.array(v), refs[name]["linear"]) for v in old[name]]
            print(f"| {name} | " + " | ".join(f"{t:.1e} | {o:.1e}" for t, o in zip(theirs, ours)) + " |")

    name = "yielding, n=1 (1 cm)"
    b = cases()[name]
    print(f"\norder on the {name} case (cubic input): error and ratio per halving of hmax")
    print("| hmax s | error | ratio |")
    print("|---|---|---|")
    with Simulator(5) as sim:
        errs = [error(sim.run(b, rec, hmax=h).matrix([f"a[{i + 1}]" for i in range(5)]), refs[name]["cubic"])
                for h in ORDER_STEPS]
    for j, (h, e) in enumerate(zip(ORDER_STEPS, errs)):
        print(f"| {h:.4g} | {e:.2e} | {errs[j - 1] / e:.1f} |" if j else f"| {h:.4g} | {e:.2e} | |")


if __name__ == "__main__":
    main()
