"""Records that are no response to their input, posed from the masses alone: how many the status refuses.

Each Painter Street event's deck record (tests/data/cesmd/CE89324, 30 s from the first arrival as
bench/data_start.py poses it, the bent's base as the ground) is replaced by copies with its amplitude spectrum and
random phases: the deck's colour, no relation to the ground's motion. Each copy goes through
hysid.start.identify_from_data with the CLI's defaults (`m = [1.0]`, nothing else), as a new user's record would.
The target: every copy refused (status inconsistent); printed per event the statuses, the shifted-input null's
statistic over every sample and in the effective ones, and the FMU runs and CPU seconds.

usage: python bench/unrelated_records.py [--events aftershock2,...] [--copies 25] [--json out.json]
"""

from __future__ import annotations

import argparse
import collections
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from data_start import DATA, first_arrival_window  # noqa: E402

from hysid import Options  # noqa: E402
from hysid.building import Masses  # noqa: E402
from hysid.start import identify_from_data  # noqa: E402


def phase_randomised(y: np.ndarray, seed: int) -> np.ndarray:
    """A series with y's amplitude spectrum and uniformly random phases."""
    spectrum = np.fft.rfft(y)
    phase = np.random.default_rng(seed).uniform(0.0, 2.0 * np.pi, spectrum.size)
    phase[0] = phase[-1] = 0.0
    return np.fft.irfft(np.abs(spectrum) * np.exp(1j * phase), y.size)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", help="comma-separated parts of event folder names (default: all six)")
    ap.add_argument("--copies", type=int, default=25)
    ap.add_argument("--json")
    args = ap.parse_args()
    folders = sorted(f for f in DATA.iterdir() if f.is_dir())
    if args.events:
        folders = [f for f in folders if any(e in f.name for e in args.events.split(","))]
    print(f"machine: {platform.machine()}, python {platform.python_version()}")
    rows = []
    for folder in folders:
        record, data, _ = first_arrival_window(folder)
        for seed in range(args.copies):
            t = time.process_time()
            result, _ = identify_from_data(Masses(np.array([1.0])), [record],
                                           [{"a[1]": phase_randomised(data["a[1]"], seed)}], Options(workers=2))
            null = result.screening.null if result.screening is not None else None
            rows.append({"event": folder.name, "seed": seed, "status": result.status.name.lower(),
                         "explained": result.model_error.explained, "runs": result.simulations,
                         "cpu": time.process_time() - t,
                         # (a null counted over every sample has no overlap: its ratio is the statistic)
                         "null": None if null is None else dict(
                             {k: null.get(k) for k in ("statistic", "threshold", "passed", "model")},
                             likelihood_ratio=null.get("likelihood_ratio", null["statistic"]),
                             overlap=null.get("overlap", 1.0))})
            r = rows[-1]
            n = r["null"]
            print(f"{folder.name:34s} copy {seed:2d}: {r['status']:15s} explains {100 * r['explained']:6.2f} %  "
                  + ("no null" if n is None else f"null {n['likelihood_ratio']:7.1f} / {n['overlap']:5.2f} = "
                     f"{n['statistic']:6.1f} ({'>' if n['passed'] else '<='} {n['threshold']:.1f})")
                  + f"  {r['runs']:4d} runs {r['cpu']:5.1f} s", flush=True)
        mine = [r for r in rows if r["event"] == folder.name]
        tally = collections.Counter(r["status"] for r in mine)
        print(f"  {folder.name}: {tally.get('inconsistent', 0)} of {len(mine)} refused; {dict(tally)}; "
              f"runs median {np.median([r['runs'] for r in mine]):.0f}, CPU median "
              f"{np.median([r['cpu'] for r in mine]):.2f} s, max {max(r['cpu'] for r in mine):.1f} s", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
