"""Time one forward run of the paper's building on 4 s of El Centro three ways, as ratios in one run:
the Python runner through the FMU, the same C core looped natively, and scipy solve_ivp (RK45, rtol 1e-8).

usage: python bench/forward_run.py [--repeats 200]
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from reference import story_rates  # noqa: E402  the tests' independent numpy model of the equations

from hysid import Building, Simulator, el_centro  # noqa: E402
from hysid.fmubuild import CFLAGS, c_sources, compiler  # noqa: E402


def best_of(fn, repeats: int, rounds: int = 5) -> float:
    """Smallest mean time per call over `rounds` rounds of `repeats` calls (least disturbed by load)."""
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(repeats):
            fn()
        times.append((time.perf_counter() - t0) / repeats)
    return min(times)


def native_time(ag: np.ndarray, dt: float, repeats: int) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        exe = Path(tmp) / "native_loop"
        src = c_sources()
        subprocess.run([compiler(), *[f for f in CFLAGS if f != "-fPIC"], "-I", str(src),
                        str(ROOT / "bench" / "native_loop.c"), str(src / "model.c"), "-o", str(exe), "-lm"],
                       check=True)
        rec = Path(tmp) / "ag.txt"
        np.savetxt(rec, ag, fmt="%.17g")
        runs = [float(subprocess.run([str(exe), str(rec), str(dt), str(repeats)], check=True, capture_output=True,
                                     text=True).stdout.split()[0]) for _ in range(5)]
    return min(runs)


def solve_ivp_run(b: Building, t: np.ndarray, ag: np.ndarray) -> np.ndarray:
    from scipy.integrate import solve_ivp
    p = {k: np.asarray(v, float) for k, v in b.to_dict().items()}
    N, m = b.levels, p["m"]

    def rhs(time_, y):
        x, v, z = y[:N], y[N:2 * N], y[2 * N:]
        _, _, f, _, dz = story_rates(p, x, v, z)
        return np.concatenate([v, (np.concatenate([f[1:], [0.0]]) - f) / m - np.interp(time_, t, ag), dz])

    return solve_ivp(rhs, (t[0], t[-1]), np.zeros(3 * N), method="RK45", rtol=1e-8, atol=1e-11, t_eval=t).y


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=200)
    args = ap.parse_args()
    b, rec = Building.paper(), el_centro(4.0)
    with Simulator(5) as sim:
        runner = best_of(lambda: sim.run(b, rec), args.repeats)
        hmax = sim.default_hmax
    native = native_time(rec.ag, rec.dt, args.repeats)
    ivp = best_of(lambda: solve_ivp_run(b, rec.t, rec.ag), 1, rounds=3)
    print(f"machine: {platform.processor() or platform.machine()}, {platform.python_implementation()} "
          f"{platform.python_version()}, hmax {hmax:g} s, {rec.ag.size} samples")
    print(f"python runner (FMU, FMI 2 CS): {runner * 1e3:8.3f} ms per run")
    print(f"native C loop (same core):     {native * 1e3:8.3f} ms per run   runner/native = {runner / native:.2f}")
    print(f"scipy solve_ivp RK45 1e-8:     {ivp * 1e3:8.1f} ms per run   solve_ivp/runner = {ivp / runner:.0f}")


if __name__ == "__main__":
    main()
