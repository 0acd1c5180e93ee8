"""What the FMU's own sensitivities cost and buy, as ratios within one run (CPU seconds of this process):

  matrix    the paper's case (14 parameters, 4 s of El Centro, 5 floors): one run integrating every column
            against forward and central differences (14 and 28 runs); each method's accuracy against central
            differences of tight-tolerance runs (tolerance 1e-12), as the largest error of a column over its
            norm; the cost of one column against one run, at 1, 4 and 14 columns
  stage     one DOP853 stage in the C core alone (bench/sensitivity_stage.c, compiled as the FMU is): one
            column's tangent and stage combination against one state right-hand side
  identify  noise-free identifications with --sensitivities exact against auto (today's default: forward,
            then central near the end), one thread: the paper's case (14 parameters, 5 of 5 floors) and the
            yielding isolator, 8 seeds of the demo's first guess each; an 8-level building with two Bouc-Wen
            stories, 24 parameters, 4 of 8 floors measured, 3 seeds: CPU time, FMU runs, largest parameter
            error

usage: python bench/sensitivities.py [matrix] [stage] [identify] [--seeds 8]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from hysid import Building, Simulator, el_centro
from hysid.fmubuild import CFLAGS, c_sources, compiler
from hysid.identification import Options, identify
from hysid.problem import PAPER_PARAMETERS, Problem
from hysid.sensitivity import ResponseModel
from hysid.synthetic import kanai_tajimi

CHANNELS = [f"a[{i}]" for i in range(1, 6)]


def cpu(fn, repeats: int = 20, rounds: int = 5) -> float:
    """The smallest mean CPU time per call over `rounds` rounds of `repeats` calls."""
    best = np.inf
    for _ in range(rounds):
        t0 = time.process_time()
        for _ in range(repeats):
            fn()
        best = min(best, (time.process_time() - t0) / repeats)
    return best


def matrix() -> None:
    truth, record = Building.paper(), el_centro(4.0)
    truth.n[0] = 1.7  # a non-integer exponent: the general case of the Bouc-Wen law (pow at every stage)
    with Simulator(5, outputs=CHANNELS) as sim:
        data = {c: sim.run(truth, record)[c] for c in CHANNELS}
    problem = Problem.create(truth, record, data, PAPER_PARAMETERS)
    with ResponseModel(problem, workers=1) as model:
        x = problem.initial_values()
        y = model.simulate(x)
        sim = model.pool.acquire()
        v = model._parameters(x)
        ref = np.column_stack([(sim.run_parameters(v + dv, record, tolerance=1e-12).values
                                - sim.run_parameters(v - dv, record, tolerance=1e-12).values).ravel() / (2 * h)
                               for h, dv in ((1e-6 * abs(v[j]), np.eye(v.size)[j] * 1e-6 * abs(v[j]))
                                             for j in model._where)])
        model.pool.release(sim)
        ref = ref * problem.scale
        rows = {}
        for method in ("exact", "forward", "central"):
            S = model.sensitivities(x, y, method)
            err = max(np.linalg.norm(S[:, j] - ref[:, j]) / np.linalg.norm(ref[:, j]) for j in range(ref.shape[1]))
            rows[method] = (cpu(lambda m=method: model.sensitivities(x, y, m)), err)
        run = cpu(lambda: model.simulate(x))
        print(f"the full sensitivity matrix, paper case (n = 1.7), 14 parameters, 4 s, one thread; "
              f"a run {run * 1e3:.3f} ms")
        print("| method | CPU per matrix | against exact | largest column error against the tight reference |")
        print("|---|---|---|---|")
        for method, (t, err) in rows.items():
            print(f"| {method} | {t * 1e3:.2f} ms ({t / run:.1f} runs) | {t / rows['exact'][0]:.2f}x | {err:.1e} |")
        sim = model.pool.acquire()
        for n in (1, 4, 14):
            names = PAPER_PARAMETERS[:n]
            t = cpu(lambda names=names: sim.run_sensitivities(v, record, names))
            plain = cpu(lambda: sim.run_parameters(v, record))
            print(f"{n:2d} columns: {t * 1e3:.3f} ms against a run's {plain * 1e3:.3f} ms: one column costs "
                  f"{(t - plain) / plain / n:.2f} of a run")
        model.pool.release(sim)


def stage() -> None:
    with tempfile.TemporaryDirectory() as d:
        exe = Path(d) / "stage"
        src = c_sources()
        subprocess.run([compiler(), *(f for f in CFLAGS if f not in ("-fPIC", "-fvisibility=hidden")),
                        "-D_POSIX_C_SOURCE=199309L", "-I", str(src), str(src / "model.c"),
                        str(Path(__file__).with_name("sensitivity_stage.c")), "-o", str(exe), "-lm"], check=True)
        print("one stage, the paper's building (n = 1.7), CPU time per call:")
        print(subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout, end="")


def eight_levels() -> Building:
    """8 levels, the isolator and story 4 yielding (Bouc-Wen), stiffer at the bottom, 2 % damping."""
    k = np.array([120e3, 300e3, 280e3, 260e3, 240e3, 220e3, 200e3, 180e3])
    b = Building(m=np.full(8, 500.0), k=k, c=0.004 * k, alpha=np.r_[0.2, 1, 1, 0.5, np.ones(4)],
                 beta=np.r_[1250.0, 0.5, 0.5, 3000.0, np.full(4, 0.5)],
                 gamma=np.r_[1250.0, 0.5, 0.5, 1000.0, np.full(4, 0.5)], n=np.full(8, 2.0))
    return b


def identify_cases(seeds: int) -> None:
    cases = [("paper, 14 parameters, 5 of 5 floors", Building.paper(), el_centro(4.0), CHANNELS, PAPER_PARAMETERS,
              seeds),
             ("yielding isolator, 14 parameters, 5 of 5 floors", Building.yielding(), el_centro(4.0), CHANNELS,
              PAPER_PARAMETERS, seeds),
             ("8 levels, two Bouc-Wen stories, 24 parameters, 4 of 8 floors", eight_levels(),
              kanai_tajimi(10.0, 0.01, np.random.default_rng(4), pga_g=0.3), ["a[1]", "a[3]", "a[5]", "a[8]"],
              [f"k[{i}]" for i in range(1, 9)] + [f"c[{i}]" for i in range(1, 9)]
              + [f"{a}[{i}]" for i in (1, 4) for a in ("alpha", "beta", "gamma", "n")], max(1, seeds // 3 + 1))]
    for label, truth, record, channels, names, n in cases:
        with Simulator(truth.levels, outputs=channels) as sim:
            r = sim.run(truth, record)
        data = {c: r[c] for c in channels}
        true = np.array([truth.parameters()[p] for p in names])
        out = {m: [] for m in ("auto", "exact")}
        for seed in range(n):
            rng = np.random.default_rng(seed)
            start = truth.with_values({p: truth.parameters()[p] * (1 + rng.uniform(-0.3, 0.3)) for p in names})
            problem = Problem.create(start, record, data, names)
            for method in ("auto", "exact") if seed % 2 == 0 else ("exact", "auto"):  # alternated
                with ResponseModel(problem, workers=1) as model:
                    t0 = time.process_time()
                    res = identify(problem, Options(workers=1, differences=method, progress=False), model)
                    t = time.process_time() - t0
                out[method].append((t, res.simulations, float(np.max(np.abs(res.values / true - 1))),
                                    res.status.name))
        print(f"\n{label}, {n} seeds, one thread")
        print("| sensitivities | CPU median (s) | FMU runs median | largest parameter error, worst seed | statuses |")
        print("|---|---|---|---|---|")
        for method, rows in out.items():
            ts, runs, errs, st = zip(*rows)
            print(f"| {method} | {statistics.median(ts):.2f} | {statistics.median(runs):.0f} | {max(errs):.1e} | "
                  f"{', '.join(f'{st.count(s)} {s.lower()}' for s in sorted(set(st)))} |")
        ratio = statistics.median(a[0] for a in out["auto"]) / statistics.median(e[0] for e in out["exact"])
        print(f"auto / exact, CPU: {ratio:.2f}x")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", nargs="*", default=["matrix", "stage", "identify"])
    ap.add_argument("--seeds", type=int, default=8)
    args = ap.parse_args()
    print(f"# {platform.node()} ({platform.machine()}, {os.cpu_count()} cores), python {platform.python_version()}, "
          f"load average {os.getloadavg()[0]:.1f}")
    if "matrix" in args.what:
        matrix()
    if "stage" in args.what:
        stage()
    if "identify" in args.what:
        identify_cases(args.seeds)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
