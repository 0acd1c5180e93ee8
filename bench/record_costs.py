"""Where a monitored record's FMU runs go (issue 16 point 4): the share of each part of hysid.sequential.update
in the runs of a sequence of records, on data of the model itself and on a building with a departure.

Parts: the warm-up fits on the records' first seconds (continuation), the main loop of the block's stacked fit,
the sensitivities at its end, the restarts, the n profile, the single-record fits that give a non-white
record's own estimates, the fits alone and afresh of a record that does not fit with its block. A run of a
stacked fit of k records counts k runs (one per record), as the service's work does.

Then, per case, the records whose folded fit ran the n profile and the others by why not (Update.profile), and the
process's CPU time per record.

usage: python bench/record_costs.py [--records 20] [--cases exact,damping]
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from collections import Counter
from contextlib import contextmanager
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from model_error import data, records  # noqa: E402

import hysid.identification as identification  # noqa: E402
import hysid.loop as loop  # noqa: E402
import hysid.sequential as sequential  # noqa: E402
from hysid import Building, Options, Simulator  # noqa: E402
from hysid.problem import PAPER_PARAMETERS  # noqa: E402

runs: Counter = Counter()
_stack: list[str] = []


@contextmanager
def part(name: str):
    _stack.append(name)
    try:
        yield
    finally:
        _stack.pop()


def counted(fn, label):
    """fn with its FMU runs (the model's count before and after, less the nested parts') booked to `label`."""
    def wrapper(self, *args, **kwargs):
        model = self.model
        before = model.simulations
        inner_before = sum(runs.values())
        with part(label(self, args, kwargs) if callable(label) else label):
            out = fn(self, *args, **kwargs)
        nested = sum(runs.values()) - inner_before
        runs[_path()] += model.simulations - before - nested
        return out
    return wrapper


def _path() -> str:
    return " / ".join(_stack) if _stack else "other"


def install() -> None:
    """Book every Fit.iterate and every ensure_sensitivities to the part of update it serves."""
    loop.Fit.iterate = counted(loop.Fit.iterate, lambda self, a, k: "warm-up" if k.get("warmup") else
                               "restart" if k.get("target") is not None else "loop")
    loop.Fit.ensure_sensitivities = counted(loop.Fit.ensure_sensitivities, "sensitivities")
    original_profile = identification.profile

    def profile(problem, result, j, opts, model, temper=1.0):
        with part("n profile"):
            return original_profile(problem, result, j, opts, model, temper)
    identification.profile = profile
    original_identify = sequential.identify

    def identify(problem, opts, model, start=None):
        purpose = "own estimate" if start is not None else "alone/afresh" if len(problem.experiments) == 1 and \
            problem.prior is not None and opts.restarts else "block fit"
        with part(purpose):
            return original_identify(problem, opts, model, start)
    sequential.identify = identify


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=int, default=20)
    ap.add_argument("--cases", default="exact,damping")
    args = ap.parse_args()
    install()
    print(f"# record costs, {platform.node()} ({platform.machine()}), python {platform.python_version()}; "
          f"{args.records} records of 4 s, paper building, service defaults")
    truth = Building.paper()
    for case in args.cases.split(","):
        runs.clear()
        # one loaded FMU for every record, as the service's workers keep theirs (hysid_service.jobs.simulator): the
        # CPU time is the records', not that of unpacking the FMU for each
        sim = Simulator(truth.levels, outputs=[f"a[{i}]" for i in range(1, truth.levels + 1)])
        monitor = sequential.Monitor(truth, PAPER_PARAMETERS, sequential.MonitorSettings(options=Options(workers=2)),
                                     simulator=sim)
        measured = [(rec, data(case, truth, rec, 2000 + j)) for j, rec in enumerate(records(args.records, 200), 1)]
        t0, c0 = time.perf_counter(), time.process_time()  # the records' fits alone, not the making of their data
        outcomes: dict[str, list[str]] = {}
        for j, (rec, channels) in enumerate(measured, 1):
            up = monitor.add(f"r{j}", rec, channels)
            for row in getattr(up, "profile", {}).values():  # (the code before the profile's report has none)
                outcomes.setdefault(row["outcome"], []).append(f"r{j}")
        cpu = time.process_time() - c0
        sim.close()
        total = sum(runs.values())
        print(f"\n{case}: {total} FMU runs in {args.records} records ({total / args.records:.0f} per record), "
              f"{time.perf_counter() - t0:.0f} s wall, {cpu:.1f} s CPU ({cpu / args.records:.3f} s CPU per record)")
        for name, n in runs.most_common():
            print(f"  {100 * n / total:5.1f} %  {n:6d}  {name}")
        if outcomes:
            print("  n profile: " + "; ".join(f"{k} {len(v)} ({', '.join(v)})" for k, v in sorted(outcomes.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
