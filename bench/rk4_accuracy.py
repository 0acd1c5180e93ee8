"""Accuracy of the FMU's fixed-step RK4 against the tests' DOP853 reference (rtol 1e-10), by internal step.

Prints the largest relative RMS error over a[1..5] on 4 s of El Centro for the paper's building,
the yielding isolator (n = 2) and n = 1 variants; the basis of the default hmax in fmu/config.h.
usage: python bench/rk4_accuracy.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from reference import reference_response, relative_rms  # noqa: E402

from hysid import Building, Simulator, el_centro  # noqa: E402

STEPS = (1e-3, 5e-4, 2.5e-4, 1.25e-4)


def cases() -> dict[str, Building]:
    paper_n1 = Building.paper()
    paper_n1.n[0] = 1.0
    yielding_n1 = Building.yielding()
    yielding_n1.n[0], yielding_n1.beta[0], yielding_n1.gamma[0] = 1.0, 50.0, 50.0
    return {"paper (n=2)": Building.paper(), "paper, n=1": paper_n1, "yielding (n=2, 1 cm)": Building.yielding(),
            "yielding, n=1 (1 cm)": yielding_n1}


def main() -> None:
    rec = el_centro(4.0)
    print("| case | " + " | ".join(f"hmax {h:g} s" for h in STEPS) + " |")
    print("|---|" + "---|" * len(STEPS))
    with Simulator(5) as sim:
        for name, b in cases().items():
            ref = reference_response({k: np.asarray(v) for k, v in b.to_dict().items()}, rec.ag, rec.dt)
            errs = [max(relative_rms(sim.run(b, rec, hmax=h)[f"a[{i + 1}]"], ref["a"][:, i]) for i in range(5))
                    for h in STEPS]
            print(f"| {name} | " + " | ".join(f"{e:.1e}" for e in errs) + " |")


if __name__ == "__main__":
    main()
