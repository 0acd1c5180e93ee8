"""`hysid demo`: the paper's building under El Centro, simulated through the FMU, with figures."""

from __future__ import annotations

from pathlib import Path

from hysid.building import Building
from hysid.records import el_centro
from hysid.simulator import Simulator


def run_demo(out: Path, seed: int = 1) -> int:
    """Simulate the paper's building and its yielding variant; write CSV and figures to `out`."""
    from hysid.cli import write_response_csv
    from hysid.figures import plot_accelerations, plot_hysteresis
    out.mkdir(parents=True, exist_ok=True)
    record = el_centro(4.0)
    with Simulator(5) as sim:
        for label, building in (("paper", Building.paper()), ("yielding", Building.yielding())):
            response = sim.run(building, record)
            write_response_csv(response, out / f"{label}_response.csv")
            plot_accelerations(response, out / f"{label}_accelerations.png", f"{label} building, {record.name}")
            plot_hysteresis(response, building, out / f"{label}_hysteresis.png", f"{label} isolator")
            peak = {n: float(abs(response[n]).max()) for n in response.names if n.startswith("a[")}
            print(f"{label:9s} peak |a|: " + "  ".join(f"{n}={v:.3f}" for n, v in peak.items()) + " m/s2")
    print(f"wrote figures and CSV to {out}/")
    return 0
