"""What the status says of data the field gets wrong (issue 21's first measured target).

Two buildings: the 3-level yielding building under El Centro 4 s (the issue's table) and a 4-level building of
other masses and stiffnesses with a yielding isolator under a 6 s Kanai-Tajimi record. Each case is fitted as
`hysid identify` does with its defaults (prior 30 % around a start 20 % off the truth, noise model ar, restarts,
the data checks), 5 % white noise on every channel. Printed per case: the status, the exit code the command
line gives, the faults named, and the estimate's joint Mahalanobis distance to the truth against
chi-square_p(0.99) where the model has the truth's parameters. The target: never exit 0 unless the distance
is below the quantile and a faulty channel is named.

usage: python bench/verdicts.py [--json out.json] [--cases good,white,...] [--seeds 4]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import chi2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hysid import Building, Options, Problem, Simulator, el_centro, identify  # noqa: E402
from hysid.cli import exit_code  # noqa: E402
from hysid.problem import default_parameters  # noqa: E402
from hysid.records import G, GroundMotion  # noqa: E402
from hysid.synthetic import kanai_tajimi  # noqa: E402


def other_building() -> Building:
    """Four levels, heavier lower floors, a yielding isolator: not the paper's proportions."""
    return Building(m=[900.0, 700.0, 600.0, 450.0], k=[150e3, 320e3, 260e3, 180e3], c=[120.0, 250.0, 200.0, 150.0],
                    alpha=[0.15, 1, 1, 1], beta=[3000.0, 0.5, 0.5, 0.5], gamma=[3000.0, 0.5, 0.5, 0.5],
                    n=[1.5, 2, 2, 2])


def response(building: Building, record: GroundMotion) -> dict[str, np.ndarray]:
    names = [f"a[{i}]" for i in range(1, building.levels + 1)]
    with Simulator(building.levels, outputs=names) as sim:
        out = sim.run(building, record)
    return {n: out[n].copy() for n in names}


def noisy(clean: dict[str, np.ndarray], rng: np.random.Generator, share: float = 0.05) -> dict[str, np.ndarray]:
    return {c: v + share * float(np.sqrt(np.mean(v ** 2))) * rng.standard_normal(v.size) for c, v in clean.items()}


def start_of(truth: Building) -> Building:
    """The engineer's start: every identified value 20 % off the truth (alternately high and low)."""
    values = truth.parameters()
    names = default_parameters(truth)
    return truth.with_values({n: values[n] * (1.2 if j % 2 == 0 else 0.85) for j, n in enumerate(names)})


def cases(seed: int) -> dict[str, tuple]:
    """name -> (model building, true building or None, record, measured, faulty channel or None)."""
    rng = np.random.default_rng(seed)
    a3, ec = Building.yielding(3), el_centro(4.0)
    clean3 = response(a3, ec)
    other_ec = kanai_tajimi(4.0, ec.dt, np.random.default_rng(1000 + seed), pga_g=0.35)
    b4 = other_building()
    kt = kanai_tajimi(6.0, 0.01, np.random.default_rng(2000 + seed), pga_g=0.3)
    clean4 = response(b4, kt)
    out = {}
    out["A good"] = (a3, a3, ec, noisy(clean3, rng), None)
    out["A white noise"] = (a3, None, ec, {c: float(np.sqrt(np.mean(v ** 2))) * rng.standard_normal(v.size)
                                           for c, v in clean3.items()}, None)
    wrong = response(a3, GroundMotion(other_ec.ag[:ec.ag.size], ec.dt, "other"))
    out["A other earthquake"] = (a3, None, ec, noisy(wrong, rng), None)
    two = Building(**{k: getattr(a3, k)[:2] for k in ("m", "k", "c", "alpha", "beta", "gamma", "n")})
    out["A 2-level model"] = (two, None, ec, noisy({c: clean3[c] for c in ("a[1]", "a[2]")}, rng), None)
    five = Building(**{k: np.concatenate([getattr(a3, k), getattr(a3, k)[-1:].repeat(2)])
                       for k in ("m", "k", "c", "alpha", "beta", "gamma", "n")})
    out["A 5-level model"] = (five, None, ec, noisy(clean3, rng), None)
    out["A cm/s2"] = (a3, None, ec, {c: 100 * v for c, v in noisy(clean3, rng).items()}, "all")
    out["A g"] = (a3, None, ec, {c: v / G for c, v in noisy(clean3, rng).items()}, "all")
    m = noisy(clean3, rng)
    m["a[1]"], m["a[3]"] = m["a[3]"], m["a[1]"]
    out["A swapped a[1] a[3]"] = (a3, a3, ec, m, "a[1]")
    m = noisy(clean3, rng)
    m["a[2]"] = -m["a[2]"]
    out["A sign a[2]"] = (a3, a3, ec, m, "a[2]")
    out["B good"] = (b4, b4, kt, noisy(clean4, rng), None)
    out["B white noise"] = (b4, None, kt, {c: float(np.sqrt(np.mean(v ** 2))) * rng.standard_normal(v.size)
                                           for c, v in clean4.items()}, None)
    wrong4 = response(b4, kanai_tajimi(6.0, 0.01, np.random.default_rng(3000 + seed), pga_g=0.3))
    out["B wrong input"] = (b4, None, kt, noisy(wrong4, rng), None)
    lag = int(round(1.0 / kt.dt))
    out["B late clock 1 s"] = (b4, None, kt, {c: np.concatenate([np.zeros(lag), v[:-lag]])
                                              for c, v in noisy(clean4, rng).items()}, "all")
    out["B cm/s2"] = (b4, None, kt, {c: 100 * v for c, v in noisy(clean4, rng).items()}, "all")
    m = noisy(clean4, rng)
    m["a[3]"] = np.full(m["a[3]"].size, 0.013)
    out["B dead a[3]"] = (b4, b4, kt, m, "a[3]")
    m = noisy(clean4, rng)
    m["a[2]"], m["a[4]"] = m["a[4]"], m["a[2]"]
    out["B swapped a[2] a[4]"] = (b4, b4, kt, m, "a[2]")
    m = noisy(clean4, rng)
    m["a[4]"] = 0.5 * m["a[4]"]
    out["B half gain a[4]"] = (b4, b4, kt, m, "a[4]")
    return out


def mahalanobis(result, truth: Building, kinds: tuple[str, ...] | None = None) -> float:
    """The estimate's squared Mahalanobis distance to the truth under its posterior covariance (of the parameters
    of `kinds` alone where given)."""
    tv = truth.parameters()
    j = [i for i, n in enumerate(result.names) if kinds is None or n.split("[")[0] in kinds]
    d = result.values[j] - np.array([tv[result.names[i]] for i in j])
    return float(d @ np.linalg.solve(result.covariance[np.ix_(j, j)], d))


def run(case_names: list[str] | None, seeds: int) -> list[dict]:
    rows = []
    for seed in range(seeds):
        for name, (model, truth, record, measured, faulty) in cases(seed).items():
            if case_names and not any(name.startswith(c) or c in name for c in case_names):
                continue
            start = start_of(model)
            problem = Problem.create(start, record, measured, default_parameters(start), prior=0.3)
            t0 = time.perf_counter()
            result = identify(problem, Options(workers=2))
            seconds = time.perf_counter() - t0
            screen = result.screening
            faults = [f"{f.channel}:{f.kind}" + (f"->{f.other}" if f.other else "") + f" {f.value:.3g}"
                      for _, f in (screen.faults if screen else [])]
            fitted = truth is not None and result.status.name != "INCONSISTENT"
            d2 = mahalanobis(result, truth) if fitted else None
            d2_kc = mahalanobis(result, truth, ("k", "c")) if fitted else None
            n_kc = sum(n.split("[")[0] in ("k", "c") for n in result.names)
            limit = float(chi2.ppf(0.99, len(result.names)))
            code = exit_code(result)
            named = faulty is None or faulty == "all" or any(f.startswith(faulty + ":") for f in faults)
            ok = code != 0 or (d2 is not None and d2 < limit and named)
            rows.append({"case": name, "seed": seed, "status": result.status.name, "exit": code, "faults": faults,
                         "mahalanobis2": d2, "limit": limit, "mahalanobis2_k_c": d2_kc,
                         "limit_k_c": float(chi2.ppf(0.99, n_kc)), "named": named, "target_met": ok,
                         "simulations": result.simulations, "seconds": seconds, "reason": result.reason})
            d2s = "-" if d2 is None else f"{d2:.3g}"
            kcs = "-" if d2_kc is None else f"{d2_kc:.3g}"
            print(f"{name:22s} seed {seed}: {result.status.name:14s} exit {code}  d2 {d2s:>7s} (<{limit:.3g}) "
                  f"k,c {kcs:>6s} (<{float(chi2.ppf(0.99, n_kc)):.3g})  "
                  f"{'ok ' if ok else 'MISS'} {result.simulations:5d} runs {seconds:5.1f} s  {'; '.join(faults)}",
                  flush=True)
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", help="comma-separated case names (prefixes) to run")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--json")
    args = p.parse_args()
    print(f"machine: {platform.machine()}, {platform.processor() or 'cpu'}, python {platform.python_version()}")
    rows = run(args.cases.split(",") if args.cases else None, args.seeds)
    met = sum(r["target_met"] for r in rows)
    print(f"target met in {met} of {len(rows)} cases")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
