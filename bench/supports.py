"""Several supports: the Painter Street Overpass's deck driven at its centre bent and its two abutments, the ground
input the supports' weighted sum (hysid.supports) against their mean and the bent's base alone.

The six events of tests/data/cesmd/CE89324, each the 20 s around the girder's peak (bench/real_records.py's
window), supports = channels 3 (base of the centre bent), 17 and 20 (the abutments' ground), response = channel 7
(the girder at the centre bent), unit mass:
- in sample: the weights fitted to all six (each event its own linear stories), and to each event alone;
- across events (the issue's test): each event's weights learnt from the other five (pooled, and as the line of
  their own weights in log PGA taken at the held-out event's amplitude: hysid.supports.amplitude_weights), then on
  the held-out event its own linear stories fitted (closed form) with those weights held, against the mean and the
  bent's base alone; and the Bouc-Wen fit of the held-out event through the FMU (bench/real_records.py's `fit`)
  with each set of weights against the mean: the share of the girder's signal explained.

usage: python bench/supports.py [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from real_records import ABUTMENT_GROUNDS, BOUC_WEN, GIRDER, GROUND, fit  # noqa: E402

from hysid import GroundMotion  # noqa: E402
from hysid.building import Masses  # noqa: E402
from hysid.strongmotion import read_event  # noqa: E402
from hysid.supports import SupportRecord, amplitude_weights, fit_weights, peak_input, weighted_input  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "cesmd" / "CE89324"
SUPPORTS = (GROUND, *ABUTMENT_GROUNDS)
UNIT = Masses(np.array([1.0]))


def support_event(folder: Path) -> SupportRecord:
    """The event's 20 s around the girder's peak: the three supports' ground and the girder [m/s2]."""
    chans = read_event(folder)
    n = min(c.accel.size for c in chans.values())
    dt = chans[GROUND].dt
    i0 = max(0, int(round((chans[GIRDER].peak_time - 5.0) / dt)))
    i1 = min(n, i0 + int(round(20.0 / dt)) + 1)
    return SupportRecord([chans[c].accel_si[i0:i1].copy() for c in SUPPORTS], dt,
                         {"a[1]": chans[GIRDER].accel_si[i0:i1].copy()}, folder.name)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", help="write the numbers here")
    args = ap.parse_args()
    t0 = time.perf_counter()
    events = [support_event(f) for f in sorted(p for p in DATA.iterdir() if p.is_dir())]
    mean, bent = np.full(3, 1 / 3), np.array([1.0, 0.0, 0.0])
    print(f"machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}")
    out: dict = {"machine": platform.platform(), "supports": list(SUPPORTS)}
    cpu = time.process_time()
    pooled = fit_weights(UNIT, events)
    out["pooled"] = dict(pooled.to_dict(), cpu=time.process_time() - cpu)
    print(f"all six events: weights {np.round(pooled.weights, 3).tolist()} +- {np.round(pooled.std, 3).tolist()} "
          f"(channels {', '.join(map(str, SUPPORTS))}); explained {100 * pooled.explained:.1f} % against "
          f"{100 * pooled.explained_mean:.1f} % with the mean ({out['pooled']['cpu']:.2f} CPU s)")
    rows = []
    for h, held in enumerate(events):
        others = [e for j, e in enumerate(events) if j != h]
        learnt = fit_weights(UNIT, others).weights
        by_amplitude = amplitude_weights(UNIT, others).at(peak_input(held))
        own = fit_weights(UNIT, [held])
        row = {"event": held.name, "learnt": learnt.tolist(), "own": own.weights.tolist(),
               "by_amplitude": by_amplitude.tolist(), "own_explained": own.explained,
               "learnt_explained": fit_weights(UNIT, [held], learnt).explained,
               "amplitude_explained": fit_weights(UNIT, [held], by_amplitude).explained,
               "mean_explained": fit_weights(UNIT, [held], mean).explained,
               "bent_explained": fit_weights(UNIT, [held], bent).explained}
        for label, w in (("learnt", learnt), ("amplitude", by_amplitude), ("mean", mean)):
            record = GroundMotion(weighted_input(held.supports, w), held.dt, held.name)
            res = fit(record, held.measured, BOUC_WEN)
            row[f"bouc_wen_{label}"] = {"status": res["status"], "explained": res["explained"], "f0_hz": res["f0_hz"]}
        rows.append(row)
        print(f"{held.name:34s} learnt from the others {np.round(learnt, 3).tolist()}, at its amplitude "
              f"{np.round(by_amplitude, 3).tolist()}, its own {np.round(own.weights, 3).tolist()}; linear: learnt "
              f"{100 * row['learnt_explained']:.1f} %, by amplitude {100 * row['amplitude_explained']:.1f} %, mean "
              f"{100 * row['mean_explained']:.1f} %, bent {100 * row['bent_explained']:.1f} %, own "
              f"{100 * row['own_explained']:.1f} %; Bouc-Wen: learnt {100 * row['bouc_wen_learnt']['explained']:.1f} %"
              f", by amplitude {100 * row['bouc_wen_amplitude']['explained']:.1f} % "
              f"({row['bouc_wen_amplitude']['status']}), mean {100 * row['bouc_wen_mean']['explained']:.1f} % "
              f"({row['bouc_wen_mean']['status']})", flush=True)
    out["held_out"] = rows
    for label, key in (("the learnt weights", "learnt"), ("the weights at the event's amplitude", "amplitude")):
        better = sum(r[f"{key}_explained"] > r["mean_explained"] for r in rows)
        better_bw = sum(r[f"bouc_wen_{key}"]["explained"] > r["bouc_wen_mean"]["explained"] for r in rows)
        print(f"held out: {label} explain more than the mean in {better} of {len(rows)} events (linear), "
              f"{better_bw} of {len(rows)} (Bouc-Wen); medians "
              f"{100 * np.median([r[f'{key}_explained'] for r in rows]):.1f} against "
              f"{100 * np.median([r['mean_explained'] for r in rows]):.1f} % (linear), "
              f"{100 * np.median([r[f'bouc_wen_{key}']['explained'] for r in rows]):.1f} against "
              f"{100 * np.median([r['bouc_wen_mean']['explained'] for r in rows]):.1f} % (Bouc-Wen)")
    print(f"bench: {time.perf_counter() - t0:.1f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
