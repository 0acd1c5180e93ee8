"""Time forward runs as ratios in one run: this code's runner (hysid.Simulator: fmpy instance, C record loop)
at its default step control, against the code before the step control (bench/baseline.py's TODAY:
fixed-step RK4 at hmax 1e-3 s, run in a subprocess with its own FMU cache), against the same integrator
looped natively in C, and two Simulators in two threads against one; the accuracy of each against the
tests' DOP853 reference beside it.

Two cases, 4 s of El Centro (201 samples), all 5N outputs at every sample: the paper's building, and the
yielding isolator with every n = 1 (Building.yielding(), beta = gamma = 5000 m^-1: yield at 0.1 mm).
Times are CPU times of the running thread (the native loop's too: bench/native_loop.c); each comparison
is repeated `--rounds` times, alternating the sides; the ratios' median is shown.

usage: python bench/forward_run.py [--repeats 200] [--rounds 5]
"""

from __future__ import annotations

import argparse
import ctypes
import inspect
import platform
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))

import baseline  # noqa: E402
from reference import reference_response, relative_rms  # noqa: E402  the tests' independent model

from hysid import Building, Simulator, el_centro  # noqa: E402
from hysid.fmubuild import CFLAGS, c_sources, compiler, fmi_headers  # noqa: E402

#: the code before the step control: main when it began (fixed-step RK4 split at the kinks, hmax 1e-3 s)
TODAY = "9d2395b"


def best_of(fn, repeats: int, rounds: int = 5) -> float:
    """Smallest mean CPU time of this thread per call over `rounds` rounds of `repeats` calls: the other
    processes on a shared machine do not count (the record loop runs in this thread)."""
    times = []
    for _ in range(rounds):
        t0 = time.thread_time()
        for _ in range(repeats):
            fn()
        times.append((time.thread_time() - t0) / repeats)
    return min(times)


# run in TODAY's tree, timed by best_of above (its source sent along)
OLD_RUNNER = "import time\n" + inspect.getsource(best_of) + """
from hysid import Building, Simulator, el_centro
rec = el_centro(4.0)
RESULT = {}
with Simulator(5) as sim:
    for name, b in PAYLOAD["cases"].items():
        b = Building.from_dict(b)
        hmax = PAYLOAD["hmax"] or sim.default_hmax
        RESULT[name] = {"runner": best_of(lambda: sim.run(b, rec, hmax=hmax), PAYLOAD["repeats"]),
                        "values": sim.run(b, rec, hmax=hmax).values.tolist(), "hmax": hmax}
"""


def native_library(folder: Path) -> ctypes.CDLL:
    """bench/native_loop.c as a library (compiled as the FMU is), with the record loop's reconstruction of ag."""
    lib = folder / "libnative_loop.so"
    src = c_sources()
    # the model's sources first, as in the FMU's build: the same machine code at the same place in the
    # library (the placement of the stepping loop alone moved its speed by ~10 % on this machine)
    subprocess.run([compiler(), *CFLAGS, "-shared", "-DNATIVE_LOOP_LIBRARY", "-I", str(src), "-I", str(fmi_headers()),
                    str(src / "model.c"), str(src / "integrator.c"), str(ROOT / "bench" / "native_loop.c"),
                    str(src / "record_loop.c"), "-o", str(lib), "-lm"], check=True)
    native = ctypes.CDLL(str(lib))
    native.native_loop.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_int, ctypes.c_double,
                                   ctypes.c_double, ctypes.c_int, ctypes.POINTER(ctypes.c_double)]
    native.native_loop.restype = ctypes.c_double
    return native


def paired(runner, native, calls: int, rounds: int) -> tuple[float, float]:
    """Best mean time per run of the runner and of the native loop, measured in turn `rounds` times
    (`calls` runs each) in this process, so that both see the same load."""
    r, n = [], []
    for _ in range(rounds):
        r.append(best_of(runner, calls, rounds=1))
        n.append(native(calls))
    return min(r), min(n)


def yielding_n1() -> Building:
    """The yielding isolator with n = 1 and yield at 1 cm (beta = gamma = 50 m^-1)."""
    b = Building.yielding()
    b.n[0], b.beta[0], b.gamma[0] = 1.0, 50.0, 50.0
    return b


def yielding_all_n1() -> Building:
    """Building.yielding() with every n = 1: the isolator yields at 0.1 mm (beta = gamma = 5000 m^-1), the
    case issue 16 measured at 1.8e-3 with hmax 1e-3."""
    b = Building.yielding()
    b.n[:] = 1.0
    return b


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    rec = el_centro(4.0)
    cases = {"paper": Building.paper(), "yielding, every n = 1": yielding_all_n1()}
    print(f"machine: {platform.processor() or platform.machine()}, {platform.python_implementation()} "
          f"{platform.python_version()}; {rec.ag.size} samples, 25 outputs; shared machine: best of 5 x "
          f"{args.repeats} runs per measurement, {args.rounds} alternating rounds")
    refs = {name: reference_response({k: np.asarray(v, float) for k, v in b.to_dict().items()}, rec.ag, rec.dt,
                                     rtol=1e-12, atol=1e-15, kinks=True) for name, b in cases.items()}

    def error(values: np.ndarray, name: str) -> float:
        return max(relative_rms(values[:, i], refs[name]["a"][:, i]) for i in range(5))

    rows = {name: {"runner": [], "native": [], "today": []} for name in cases}
    payload = {"cases": {n: b.to_dict() for n, b in cases.items()}, "hmax": None, "repeats": args.repeats}
    with tempfile.TemporaryDirectory() as tmp, Simulator(5) as sim:
        lib = native_library(Path(tmp))
        ag = np.ascontiguousarray(rec.ag)
        checksum = ctypes.c_double()
        for _ in range(args.rounds):
            for name, b in cases.items():
                b_vec = b.vector()
                # the native loop runs the paper's start values: the paper's case only
                native = (lambda calls: lib.native_loop(ag.ctypes.data, ag.size, rec.dt, calls, 0.0, 0.0, 2, checksum)
                          ) if name == "paper" else (lambda calls: float("nan"))
                runner, nat = paired(lambda b_vec=b_vec: sim.run_parameters(b_vec, rec), native,
                                     max(1, args.repeats // 10), 10)
                rows[name]["runner"].append(runner)
                rows[name]["native"].append(nat)
            today = baseline.run(OLD_RUNNER, payload, rev=TODAY)
            for name in cases:
                rows[name]["today"].append(today[name]["runner"])
        steps = {}
        for name, b in cases.items():
            values = sim.run(b, rec).values
            steps[name] = (sim.internal_steps, error(values, name))
        print(f"\nforward run: this code at its defaults (tolerance {sim.default_tolerance:g}, hmax "
              f"{sim.default_hmax:g} s) against today's (hmax {today['paper']['hmax']:g} s):")
        print("| case | this code ms | internal steps | error | today ms | today's error | today / this | "
              "this / native loop |")
        print("|---|---|---|---|---|---|---|---|")
        for name, r in rows.items():
            speedup = statistics.median(o / a for o, a in zip(r["today"], r["runner"]))
            ratio = statistics.median(a / c for a, c in zip(r["runner"], r["native"]))
            print(f"| {name} | {min(r['runner']) * 1e3:.3f} | {steps[name][0]} | {steps[name][1]:.1e} | "
                  f"{min(r['today']) * 1e3:.3f} | {error(np.array(today[name]['values']), name):.1e} | "
                  f"{speedup:.2f} | {ratio:.3f} |")

        # today's code at equal accuracy on the yielding n = 1 case: the hmax it needs to reach 1e-6
        name, b = "yielding, every n = 1", cases["yielding, every n = 1"]
        for hmax in (5e-4, 2.5e-4):
            old = baseline.run(OLD_RUNNER, {**payload, "cases": {name: b.to_dict()}, "hmax": hmax}, rev=TODAY)
            print(f"today's code on {name} at hmax {hmax:g} s: {old[name]['runner'] * 1e3:.3f} ms, error "
                  f"{error(np.array(old[name]['values']), name):.1e}")

        # threads: the same runs on one thread and split over two (one Simulator each); the record loop
        # releases the GIL, so on two free cores the two threads take about half the time
        with Simulator(5) as other:
            sims = (sim, other)
            paper = cases["paper"]

            def runs(s: Simulator, count: int) -> None:
                for _ in range(count):
                    s.run(paper, rec)

            one, two = [], []
            for _ in range(3 * args.rounds):  # the least disturbed of several: other engineers share the cores
                t0 = time.perf_counter()
                runs(sim, args.repeats)
                one.append(time.perf_counter() - t0)
                threads = [threading.Thread(target=runs, args=(s, args.repeats // 2)) for s in sims]
                t0 = time.perf_counter()
                for t in threads:
                    t.start()
                for t in threads:
                    t.join()
                two.append(time.perf_counter() - t0)
        print(f"two threads (one Simulator each) against one, the same {args.repeats} runs: best "
              f"{min(one) * 1e3:.0f} ms against {min(two) * 1e3:.0f} ms, speed-up {min(one) / min(two):.2f}")


if __name__ == "__main__":
    main()
