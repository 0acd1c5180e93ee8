"""Start-up of the command line and the service: wall time of a fresh interpreter that parses a data box's
`hysid send --help`, that imports the service's main process (hysid_service.server), and, as the baseline
of the same run, one that imports the fitting API (hysid.identification: scipy, fmpy). Medians of
alternating rounds, with the module cache warm (the first round is not counted).

usage: python bench/startup.py [--rounds 15]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import subprocess
import sys
import time

CASES = {
    "hysid send --help (a data box)": [sys.executable, "-m", "hysid.cli", "send", "--help"],
    "import hysid_service.server (the service's main process)": [sys.executable, "-c", "import hysid_service.server"],
    "import hysid.identification (baseline: the fitting API)": [sys.executable, "-c", "import hysid.identification"],
}


def wall(cmd: list[str]) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=15)
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {platform.python_implementation()} {platform.python_version()}; "
          f"{args.rounds} alternating rounds")
    times: dict[str, list[float]] = {k: [] for k in CASES}
    for r in range(args.rounds + 1):
        for name, cmd in CASES.items():
            t = wall(cmd)
            if r:
                times[name].append(t)
    base = statistics.median(times[list(CASES)[-1]])
    print("| start-up | median s | against the baseline |")
    print("|---|---|---|")
    for name, ts in times.items():
        m = statistics.median(ts)
        print(f"| {name} | {m:.3f} | {m / base:.2f} |")


if __name__ == "__main__":
    main()
