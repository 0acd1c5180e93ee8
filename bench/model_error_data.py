"""How far each departure of hysid.departures puts the data from the model: the relative RMS difference of
each channel a[1..N] from the FMU's response (the model's), on El Centro, for the paper's building and the
yielding one, at each departure's default size; with --zero also each generator at size 0 (what makes it
trustworthy: the FMU's response, to within the integrators' accuracy), and with --steps OpenSees at
finer steps (how its difference from the FMU falls: Newmark second order, the Bouc-Wen material first).

Prints a Markdown table per building (docs/performance.md, "Data beside the model").

usage: python bench/model_error_data.py [--duration 4] [--seed 0] [--zero] [--steps]
"""

from __future__ import annotations

import argparse
import time

from hysid import Building, Simulator, el_centro
from hysid import departures as dp
from hysid.opensees import opensees_response, unavailable
from hysid.reference import relative_rms


def rows(building: Building, record, seed: int, zero: bool, steps: bool) -> list[tuple[str, dict, float]]:
    """(label, data, seconds) for every departure of the building, each at its default size."""
    out = []

    def add(label: str, make) -> None:
        start = time.perf_counter()
        data = make()
        out.append((label, data, time.perf_counter() - start))

    for kind, d in dp.DEPARTURES.items():
        if kind == "opensees" and unavailable():
            print(f"(skipped {kind}: {unavailable()})")
            continue
        size = f"{d.default_size:g} {d.unit}" if d.size_name else "step 1e-3 s"
        add(f"{kind} ({size})", lambda kind=kind: dp.measured(kind, building, record, seed=seed))
        if zero and d.size_name:
            add(f"{kind}, size 0", lambda kind=kind: dp.measured(kind, building, record, size=0, seed=seed))
    if steps and not unavailable():
        for h in (5e-4, 2.5e-4):
            add(f"opensees (step {h:g} s)", lambda h=h: opensees_response(building, record, step=h))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=4.0, help="seconds of El Centro (default 4, the paper's)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the noises")
    ap.add_argument("--zero", action="store_true", help="also every generator at size 0")
    ap.add_argument("--steps", action="store_true", help="also OpenSees at steps of 5e-4 and 2.5e-4 s")
    args = ap.parse_args()
    record = el_centro(args.duration)
    for name, building in (("paper", Building.paper()), ("yielding", Building.yielding())):
        names = dp.channels(building.levels)
        with Simulator(building.levels, outputs=names) as sim:
            model = dp.model_response(building, record, sim)
        print(f"\n{name} building, El Centro {args.duration:g} s: relative RMS difference from the FMU's response\n")
        print("| departure | " + " | ".join(names) + " | seconds |")
        print("|---|" + "---|" * (len(names) + 1))
        for label, data, seconds in rows(building, record, args.seed, args.zero, args.steps):
            cells = " | ".join(f"{relative_rms(data[n], model[n]):.2g}" for n in names)
            print(f"| {label} | {cells} | {seconds:.2f} |")


if __name__ == "__main__":
    main()
