"""Painter Street's six events (tests/data/cesmd/CE89324) folded in time order through hysid.sequential.update from
the masses alone (the building file `m = [1.0]`), as the service does for a structure configured so: the bent's three
supports averaged as the ground (channels 3, 17, 20), the deck (channel 7) the response, each event whole. The model
is the data start's on the first event (hysid.start.identify_from_data), with its parameters, bounds and prior; each
later event is folded with it. Per event: folded, status, the records its fit stacks, the share of each explained
(its channels pooled), the block test (and where the block stayed stacked, its values and the records' random-effects
combination against them: hysid.sequential.block_posterior), whether it was a conflict (fitted afresh), the alarms,
k[1] after it, CPU s.

usage: python bench/masses_monitor.py [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hysid.building import Masses  # noqa: E402
from hysid.measurements import load_measured  # noqa: E402
from hysid.sequential import MonitorSettings, Observation, explained_by_record, update  # noqa: E402
from hysid.start import data_prior, identify_from_data  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "cesmd" / "CE89324"
STATION = '[channels]\nag = [3, 17, 20]\n"a[1]" = 7\n'


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json")
    args = ap.parse_args()
    print(f"# masses-alone monitor, {platform.machine()}, python {platform.python_version()}", flush=True)
    events = sorted(p.name for p in DATA.iterdir() if p.is_dir())
    with tempfile.TemporaryDirectory() as tmp:
        station = Path(tmp) / "station.toml"
        station.write_text(STATION)
        pairs = [load_measured(DATA / e, station) for e in events]
    base = MonitorSettings()
    t0 = time.process_time()
    result, problem = identify_from_data(Masses(np.array([1.0])), [pairs[0][0]], [pairs[0][1]], base.fit_options(),
                                         None, None, keep_hysteresis=True)  # as the service
    print(f"data start on {events[0]}: {result.start['won']}, {time.process_time() - t0:.1f} CPU s", flush=True)
    building = problem.building_with(result.values)
    names = list(problem.bounds)  # as the service: the parameters that fit identified
    settings = replace(base, prior=data_prior(names), bounds=dict(problem.bounds),
                       options=replace(base.options, continuation=0.0))
    posterior, earlier, rows = None, [], []
    for event, (record, measured) in zip(events, pairs):
        obs = Observation(event, record, measured)
        t = time.process_time()
        up = update(building, names, settings, posterior, obs, earlier)
        cpu = time.process_time() - t
        shares = explained_by_record(up.result) if up.result is not None else {}
        row = {"event": event, "folded": up.folded, "status": up.result.status.name.lower() if up.result else None,
               "fitted": up.fitted, "explained": {up.fitted[k]: v for k, v in shares.items() if k < len(up.fitted)},
               "block_test": up.block_test, "conflict": up.conflict, "alarms": [a.parameter for a in up.alarms],
               "error": up.error, "k1": float(up.posterior.mean[names.index("k[1]")]) if up.posterior else None,
               "cpu": cpu}
        rows.append(row)
        test = "-" if not up.block_test else (f"Q {up.block_test['chi2']:.4g} on {up.block_test['dof']} dof, "
                                              f"p {up.block_test['p']:.2g}")
        shown = (up.block_test or {}).get("variability_shown")
        if shown:  # the block stayed stacked: its values against the records' combination, with the variability shown
            st = shown["stacked"]
            test += (f"; stacked values' distance {st['distance']:.3g} on {st['dof']} dof, p {st['p']:.2g}" +
                     (f", the posterior's {shown['posterior']['distance']:.3g}" if "posterior" in shown else ""))
        print(f"{event:34s} folded {up.folded!s:5s} {row['status']:>14s}  fitted {', '.join(up.fitted)}; explained "
              + ", ".join(f"{100 * v:.1f} %" for v in row["explained"].values())
              + f"; block test {test}; conflict {up.conflict}; alarms {row['alarms'] or '-'}; k[1] {row['k1']:.1f}; "
              f"{cpu:.1f} CPU s" + (f"; {up.error}" if up.error else ""), flush=True)
        if up.posterior is not None and up.folded:
            posterior = up.posterior
            earlier = [o for o in [*earlier, obs] if o.record_id in posterior.block]
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
