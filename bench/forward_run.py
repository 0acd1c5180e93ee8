"""Time forward runs as ratios in one run: the runner (hysid.Simulator: fmpy instance, C record loop)
against the same C core looped natively, against the code before this change (bench/baseline.py's BEFORE, run in
a subprocess), and against scipy solve_ivp; then the yielding n = 1 isolator at equal accuracy.

Paper's building (5 levels), 4 s of El Centro (201 samples), all 25 outputs at every sample.
Each comparison is repeated `--rounds` times, alternating the two sides; the ratios' median is shown.

usage: python bench/forward_run.py [--repeats 200] [--rounds 3] [--no-baseline]
"""

from __future__ import annotations

import argparse
import ctypes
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
from reference import reference_response, relative_rms, story_rates  # noqa: E402  the tests' independent model

from hysid import Building, Simulator, el_centro  # noqa: E402
from hysid.fmubuild import CFLAGS, c_sources, compiler, fmi_headers  # noqa: E402

# run against the tree before this change: its own bench/forward_run.py gives best_of and native_time
OLD_RUNNER = """
from forward_run import best_of, native_time
from hysid import Building, Simulator, el_centro
b = Building.from_dict(PAYLOAD["building"])
rec = el_centro(4.0)
with Simulator(5) as sim:
    hmax = PAYLOAD["hmax"] or sim.default_hmax
    RESULT = {"time": best_of(lambda: sim.run(b, rec, hmax=hmax), PAYLOAD["repeats"]), "hmax": hmax,
              "values": sim.run(b, rec, hmax=hmax).values.tolist() if PAYLOAD.get("values") else None}
    if PAYLOAD.get("native"):
        RESULT["native"] = native_time(rec.ag, rec.dt, PAYLOAD["repeats"])
"""


def best_of(fn, repeats: int, rounds: int = 5) -> float:
    """Smallest mean time per call over `rounds` rounds of `repeats` calls (least disturbed by load)."""
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(repeats):
            fn()
        times.append((time.perf_counter() - t0) / repeats)
    return min(times)


def native_library(folder: Path) -> ctypes.CDLL:
    """bench/native_loop.c as a library (compiled as the FMU is), with the record loop's reconstruction of ag."""
    lib = folder / "libnative_loop.so"
    src = c_sources()
    # model.c first, as in the FMU's build: the same machine code at the same place in the library (the
    # placement of the stepping loop alone moves its speed by ~10 % on this machine)
    subprocess.run([compiler(), *CFLAGS, "-shared", "-DNATIVE_LOOP_LIBRARY", "-I", str(src), "-I", str(fmi_headers()),
                    str(src / "model.c"), str(src / "integrator.c"), str(ROOT / "bench" / "native_loop.c"),
                    str(src / "record_loop.c"),
                    "-o", str(lib), "-lm"], check=True)
    native = ctypes.CDLL(str(lib))
    native.native_loop.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_int, ctypes.c_double,
                                   ctypes.c_int, ctypes.POINTER(ctypes.c_double)]
    native.native_loop.restype = ctypes.c_double
    return native


def paired(runner, native, calls: int, rounds: int) -> tuple[float, float]:
    """Best mean time per run of the runner and of the native loop, measured in turn `rounds` times
    (`calls` runs each) in this process, so that both see the same load."""
    r, n = [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(calls):
            runner()
        r.append((time.perf_counter() - t0) / calls)
        n.append(native(calls))
    return min(r), min(n)


def solve_ivp_run(b: Building, t: np.ndarray, ag: np.ndarray) -> np.ndarray:
    from scipy.integrate import solve_ivp
    p = {k: np.asarray(v, float) for k, v in b.to_dict().items()}
    N, m = b.levels, p["m"]

    def rhs(time_, y):
        x, v, z = y[:N], y[N:2 * N], y[2 * N:]
        _, _, f, _, dz = story_rates(p, x, v, z)
        return np.concatenate([v, (np.concatenate([f[1:], [0.0]]) - f) / m - np.interp(time_, t, ag), dz])

    return solve_ivp(rhs, (t[0], t[-1]), np.zeros(3 * N), method="RK45", rtol=1e-8, atol=1e-11, t_eval=t).y


def yielding_n1() -> Building:
    b = Building.yielding()
    b.n[0], b.beta[0], b.gamma[0] = 1.0, 50.0, 50.0
    return b


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--no-baseline", action="store_true", help="skip the comparison with the code before this change")
    args = ap.parse_args()
    b, rec = Building.paper(), el_centro(4.0)
    print(f"machine: {platform.processor() or platform.machine()}, {platform.python_implementation()} "
          f"{platform.python_version()}; {rec.ag.size} samples, 25 outputs; shared machine: best of 5 x "
          f"{args.repeats} runs per measurement, {args.rounds} alternating rounds")
    with tempfile.TemporaryDirectory() as tmp, Simulator(5) as sim:
        lib = native_library(Path(tmp))
        ag = np.ascontiguousarray(rec.ag)
        checksum = ctypes.c_double()
        hmax = sim.default_hmax
        settings = {"default (cubic)": (hmax, "cubic", 2), "default hmax, linear": (hmax, "linear", 1),
                    "hmax 2.5e-4, linear (the settings before)": (2.5e-4, "linear", 1)}
        rows = {name: {"runner": [], "native": [], "old": [], "old native": []} for name in settings}
        for _ in range(args.rounds):
            for name, (h, form, kind) in settings.items():
                runner, native = paired(lambda h=h, form=form: sim.run(b, rec, hmax=h, input=form),
                                        lambda calls, h=h, kind=kind: lib.native_loop(ag.ctypes.data, ag.size, rec.dt,
                                                                                      calls, h, kind, checksum),
                                        max(1, args.repeats // 10), 10)
                rows[name]["runner"].append(runner)
                rows[name]["native"].append(native)
            if not args.no_baseline:
                old = baseline.run(OLD_RUNNER, {"building": b.to_dict(), "hmax": None, "repeats": args.repeats,
                                                "native": True})
                for r in rows.values():
                    r["old"].append(old["time"])
                    r["old native"].append(old["native"])
        print(f"\nforward run, this code (default hmax {hmax:g} s):")
        print("| settings | runner ms | native ms | runner / native | before's runner / this runner |")
        print("|---|---|---|---|---|")
        for name, r in rows.items():
            ratio = statistics.median(a / c for a, c in zip(r["runner"], r["native"]))
            speedup = statistics.median(o / a for o, a in zip(r["old"], r["runner"])) if r["old"] else float("nan")
            print(f"| {name} | {min(r['runner']) * 1e3:.3f} | {min(r['native']) * 1e3:.3f} | {ratio:.3f} | "
                  f"{speedup:.2f} |")
        if not args.no_baseline:
            r = next(iter(rows.values()))
            print(f"before (hmax 2.5e-4, linear, Python per-sample loop): runner {min(r['old']) * 1e3:.3f} ms, "
                  f"native {min(r['old native']) * 1e3:.3f} ms, runner / native "
                  f"{statistics.median(a / c for a, c in zip(r['old'], r['old native'])):.2f}")
        # threads: the same runs on one thread and split over two (one Simulator each); the record loop
        # releases the GIL, so on two free cores the two threads take about half the time
        with Simulator(5) as other:
            sims = (sim, other)

            def runs(s: Simulator, count: int) -> None:
                for _ in range(count):
                    s.run(b, rec)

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
        ivp = best_of(lambda: solve_ivp_run(b, rec.t, rec.ag), 1, rounds=3)
        runner = min(rows["default (cubic)"]["runner"])
        print(f"scipy solve_ivp RK45 1e-8: {ivp * 1e3:.1f} ms, solve_ivp / runner = {ivp / runner:.0f}")

        # the yielding n = 1 isolator at equal accuracy: the step this code needs to match the error before
        y1 = yielding_n1()
        p = {k: np.asarray(v, float) for k, v in y1.to_dict().items()}
        ref = reference_response(p, rec.ag, rec.dt, rtol=1e-12, atol=1e-15, kinks=True, input="linear")

        def error(values: np.ndarray) -> float:
            return max(relative_rms(values[:, i], ref["a"][:, i]) for i in range(5))
        print("\nyielding isolator, n = 1 (beta = gamma = 50 m^-1), linear input, at equal accuracy:")
        if args.no_baseline:
            return
        old_times, new_times = [], []
        for _ in range(args.rounds):
            old = baseline.run(OLD_RUNNER, {"building": y1.to_dict(), "hmax": None, "repeats": args.repeats,
                                            "values": True})
            target = error(np.array(old["values"]))
            steps = [0.02 / k for k in range(1, 81)]
            h = next(s for s in steps if error(sim.run(y1, rec, hmax=s, input="linear").values) <= target)
            new_times.append(best_of(lambda h=h: sim.run(y1, rec, hmax=h, input="linear"), args.repeats))
            old_times.append(old["time"])
        print(f"before, at hmax {old['hmax']:g} s: error {target:.2e}, {min(old_times) * 1e3:.3f} ms; this code needs "
              f"hmax {h:.3g} s (error {error(sim.run(y1, rec, hmax=h, input='linear').values):.2e}): "
              f"{min(new_times) * 1e3:.3f} ms; before / this = "
              f"{statistics.median(o / n for o, n in zip(old_times, new_times)):.2f}")


if __name__ == "__main__":
    main()
