"""How smooth is the computed response in the parameters? Finite differences of the five floor
accelerations built here through the Simulator (no sensitivity code), compared column by column:
|S_1 - S_2| / |S_2| for each of the 14 parameters of the yielding case (4 s El Centro): central
differences at two steps, and the forward differences at 1e-6 that identification uses
(hysid.sensitivity) against central ones at 1e-4; for this code and, side by side, the code before
co-simulation's step control (bench/forward_run.py's TODAY: fixed-step RK4 at hmax 1e-3 s).

A response that is smooth in the parameters gives differences that shrink as h^2 (the truncation
error of the larger step); a step sequence that jumps as a parameter moves gives noise that does not.
(The n[1] column of the 2e-3 pair straddles n = 1.9969, where a velocity reversal of the isolator just
grazes zero: there the true response is not analytic in n, as the DOP853 reference shows too.)

usage: python bench/fd_agreement.py [--no-baseline]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import baseline  # noqa: E402
from forward_run import TODAY  # noqa: E402

from hysid import Building, Simulator  # noqa: E402
from hysid.problem import PAPER_PARAMETERS  # noqa: E402

STEPS = (2e-3, 1e-3, 1e-4, 1e-5, -1e-6)  # a negative step: forward differences at its size
PAIRS = ((1e-3, 1e-4), (2e-3, 1e-4), (1e-4, 1e-5), (-1e-6, 1e-4))

# the same computation, run by this code and by the code before it
CODE = """
import numpy as np
from hysid import Building, Simulator, el_centro
truth = Building.from_dict(PAYLOAD["building"])
rec = el_centro(4.0)
names = PAYLOAD["names"]
columns = {}
with Simulator(truth.levels, outputs=[f"a[{i + 1}]" for i in range(truth.levels)]) as sim:
    for h in PAYLOAD["steps"]:
        cols = []
        base = sim.run(truth, rec).values
        for name in names:
            value = truth.parameters()[name]
            up = sim.run(truth.with_values({name: value * (1 + abs(h))}), rec).values
            if h < 0:  # forward
                cols.append(((up - base) / abs(h)).ravel())
                continue
            down = sim.run(truth.with_values({name: value * (1 - h)}), rec).values
            cols.append(((up - down) / (2 * h)).ravel())
        columns[h] = np.array(cols)
norm = np.linalg.norm
RESULT = {(f"forward {-a:g}, central {b:g}" if a < 0 else f"{a:g}, {b:g}"):
          (norm(columns[a] - columns[b], axis=1) / norm(columns[b], axis=1)).tolist() for a, b in PAYLOAD["pairs"]}
"""


def differences(payload: dict) -> dict:
    """CODE run in this process."""
    scope = {"PAYLOAD": payload}
    exec(CODE, scope)
    return scope["RESULT"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--no-baseline", action="store_true", help="skip the rows of the code before this change")
    args = ap.parse_args()
    payload = {"building": Building.yielding().to_dict(), "names": PAPER_PARAMETERS, "steps": STEPS, "pairs": PAIRS}
    with Simulator(5) as sim:
        tolerance = sim.default_tolerance
    rows = {f"this code (tolerance {tolerance:g})": differences(payload)}
    if not args.no_baseline:
        rows["today (hmax 1e-3 s)"] = baseline.run(CODE, payload, rev=TODAY)
    print("finite differences of a[1..5] at steps h1 and h2 of the scaled parameters, yielding case, 4 s El Centro:"
          " |S_h1 - S_h2| / |S_h2| per column")
    print("| code | h1, h2 | " + " | ".join(PAPER_PARAMETERS) + " | largest |")
    print("|---|---|" + "---|" * (len(PAPER_PARAMETERS) + 1))
    for code, result in rows.items():
        for pair, values in result.items():
            print(f"| {code} | {pair} | " + " | ".join(f"{v:.1e}" for v in values)
                  + f" | {max(values):.1e} |")


if __name__ == "__main__":
    main()
