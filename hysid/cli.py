"""The `hysid` command line: demo, simulate, identify, fmu build, export modelica, and the zenoh
service: serve, configure, send, watch, query, report."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from hysid.building import Building, BuildingError
from hysid.fmubuild import FMUBuildError, build_fmu, fmu_platforms
from hysid.measurements import read_measurements, write_response_csv
from hysid.problem import DEFAULT_PRIOR, ProblemError, default_parameters, name_values
from hysid.records import RecordError, load_record
from hysid.simulator import SimulationError, Simulator, StepLimitError

__all__ = ["main", "parser", "parse_bounds", "parse_noise", "read_measurements", "write_response_csv"]


def _building(path: str | None, levels: int | None = None) -> Building:
    if path:
        b = Building.from_toml(path)
        if levels and b.levels != levels:
            raise BuildingError(f"{path} describes {b.levels} levels, --levels says {levels}")
        return b
    return Building.paper(levels or 5)


def cmd_simulate(args: argparse.Namespace) -> int:
    building = _building(args.building)
    record = load_record(args.record, args.units)
    if args.duration:
        record = record.truncated(args.duration)
    # --tolerance and --max-steps where the parser offers them; else the FMU's defaults
    tolerance, max_steps = getattr(args, "tolerance", None), getattr(args, "max_steps", None)
    with Simulator(building.levels, args.fmi, input=args.input) as sim:
        try:
            response = sim.run(building, record, hmax=args.hmax, tolerance=tolerance, max_steps=max_steps)
        except StepLimitError as exc:
            control = sim.step_control
            raise StepLimitError(
                f"the simulation cannot reach the tolerance {tolerance or control['tolerance']:g} within the FMU's "
                f"work limit of {max_steps or control['maxSteps']:.0f} internal steps (parameter maxSteps): a "
                f"larger tolerance or a larger maxSteps (Simulator.run(tolerance=..., max_steps=...)) lets it "
                f"finish.\n{exc}") from None
    out = write_response_csv(response, args.out)
    print(f"wrote {out} ({record.ag.size} samples, {len(response.names)} outputs)")
    if args.figures:
        from hysid.figures import plot_accelerations, plot_hysteresis
        fig_dir = Path(args.figures)
        fig_dir.mkdir(parents=True, exist_ok=True)
        print(f"wrote {plot_accelerations(response, fig_dir / 'accelerations.png', record.name)}")
        print(f"wrote {plot_hysteresis(response, building, fig_dir / 'hysteresis.png', record.name)}")
    return 0


def parse_bounds(text: str | None) -> dict[str, tuple[float, float]]:
    """--bounds "alpha[1]=0:1,k[1]=1e3:" into {name: (lower, upper)}; an empty side is unbounded."""
    bounds = {}
    for name, value in name_values(text, "--bounds").items():
        lo, sep, hi = value.partition(":")
        try:
            bounds[name] = (float(lo) if lo else -np.inf, float(hi) if hi else np.inf)
        except ValueError:
            raise ProblemError(f"--bounds {name}: expected lower:upper numbers, got {value!r}") from None
        if not sep:
            raise ProblemError(f"--bounds {name}: expected lower:upper, got {value!r}")
    return bounds


def parse_noise(text: str | None) -> dict[str, float]:
    """--noise "a[1]=0.05,a[2]=0.04": noise standard deviation of each channel in its units."""
    try:
        return {n: float(v) for n, v in name_values(text, "--noise").items()}
    except ValueError as exc:
        raise ProblemError(f"--noise: {exc}") from None


def cmd_identify(args: argparse.Namespace) -> int:
    from hysid.identify import Options, identify, multistart
    from hysid.problem import Problem
    from hysid.sensitivity import default_workers

    building = _building(args.building)
    pairs = [read_measurements(path) for path in args.measured]
    records, measured = [r for r, _ in pairs], [m for _, m in pairs]
    names = [n.strip() for n in args.identify.split(",") if n.strip()] if args.identify else \
        default_parameters(building)
    problem = Problem.create(building, records, measured, names, parse_bounds(args.bounds), parse_noise(args.noise),
                             prior=args.prior)
    rule, value = args.lambda_rule, None
    if rule not in ("lcurve", "gcv"):
        try:
            rule, value = "fixed", float(rule)
        except ValueError:
            raise ProblemError(f"--lambda must be lcurve, gcv or a number, not {args.lambda_rule!r}") from None
    opts = Options(lambda_rule=rule, lambda_value=value, differences=args.differences,
                   max_iterations=args.max_iterations, workers=args.workers or default_workers(),
                   progress=not args.no_progress, restarts=args.restarts, input=args.input)
    if args.starts > 1:
        result, runs = multistart(problem, args.starts, args.spread, np.random.default_rng(args.seed), opts)
        agree = sum(np.allclose(r.values, result.values, rtol=1e-3) for r in runs)
        print(f"multi-start: {agree} of {len(runs)} starts reached the best fit")
    else:
        result = identify(problem, opts)
    out = result.to_dict()
    out["measured"] = [e.channels for e in problem.experiments]
    out["records"] = list(args.measured)
    out["prior"] = problem.prior.to_dict() if problem.prior is not None else None
    out["building"] = problem.building_with(result.values).to_dict()
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    status = "converged" if result.converged else "NOT converged"
    print(f"{status} ({result.reason}) after {result.iterations} iterations, {result.simulations} simulations, "
          f"{result.wall_time:.2f} s; {len(records)} record(s), prior: "
          f"{'none (maximum likelihood)' if problem.prior is None else args.prior}")
    flags = result.flags
    for j, (n, v, e) in enumerate(zip(result.names, result.values, result.std)):
        share = f"data share {result.data_share[j]:4.2f}" if problem.prior is not None else ""
        print(f"  {n:10s} {v:14.6g} +- {e:<10.3g} {share}  {', '.join(flags[n])}")
    print(f"wrote {args.out}")
    if args.figures:
        from hysid.figures import plot_errors, plot_fit, plot_hysteresis, plot_lcurve
        d = Path(args.figures)
        d.mkdir(parents=True, exist_ok=True)
        for k, (e, y) in enumerate(zip(problem.experiments, result.fitted)):
            name = "fit.png" if k == 0 else f"fit_{k + 1}.png"
            plot_fit(e.record.t, e.measured, dict(zip(e.channels, y.T)), d / name,
                     f"measured and identified response ({args.measured[k]})")
        plot_lcurve(result.history, d / "lcurve.png")
        record = records[0]
        with Simulator(building.levels, input=args.input) as sim:
            loops = {"initial": sim.run(building, record), "identified": sim.run(problem.building_with(result.values),
                                                                               record)}
            truth = _building(args.truth) if args.truth else None
            if truth is not None:
                loops["true"] = sim.run(truth, record)
        plot_hysteresis(loops, building, d / "hysteresis.png", "identified and initial hysteresis")
        if truth is not None:
            tv = truth.parameters()
            plot_errors(result.names, result.values, result.std, [tv[n] for n in result.names], d / "errors.png")
        print(f"wrote figures to {d}/")
    return 0 if result.converged else 1


def cmd_fmu_build(args: argparse.Namespace) -> int:
    building = _building(args.building, args.levels)
    out = args.out or f"IsolatedShearBuilding_N{building.levels}_fmi{args.fmi}.fmu"
    path = build_fmu(building, args.fmi, out, binary=not args.source_only)
    if args.source_only:
        kind = "source FMU"
    else:
        kind = f"FMU (sources and binaries for {', '.join(fmu_platforms(path))})"
    print(f"wrote {path}: {kind}, FMI {args.fmi}.0, {building.levels} levels")
    return 0


def cmd_export_modelica(args: argparse.Namespace) -> int:
    from hysid.modelica import modelica_source
    building = _building(args.building)
    text = modelica_source(building)
    if args.out:
        Path(args.out).write_text(text)
        print(f"wrote {args.out}: package IsolatedShearBuilding, model IsolatedShearBuilding.Building")
    else:
        sys.stdout.write(text)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from hysid.demo import run_demo
    return run_demo(Path(args.out), seed=args.seed)


def parser() -> argparse.ArgumentParser:
    """The argument parser of `hysid`."""
    p = argparse.ArgumentParser(prog="hysid", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="the paper's case end to end")
    d.add_argument("--out", default="hysid-demo", help="folder for the figures and tables (default hysid-demo)")
    d.add_argument("--seed", type=int, default=1, help="seed of the noise and the initial guesses")
    d.set_defaults(func=cmd_demo)

    s = sub.add_parser("simulate", help="simulate a building under a ground-acceleration record")
    s.add_argument("--building", help="building TOML file (default: the paper's building)")
    s.add_argument("--record", default="elcentro", help="'elcentro' (default), a PEER .AT2 file or a CSV file")
    s.add_argument("--units", choices=["g", "m/s2"], help="units of a CSV record (default m/s2)")
    s.add_argument("--duration", type=float, default=4.0, help="seconds of the record to use (default 4)")
    s.add_argument("--out", default="response.csv", help="CSV file t,ag,<outputs> (default response.csv)")
    s.add_argument("--figures", help="folder for accelerations.png and hysteresis.png")
    s.add_argument("--fmi", type=int, choices=[2, 3], default=2, help="FMI version of the FMU to run")
    s.add_argument("--hmax", type=float, help="internal RK4 step [s] (default: the FMU's)")
    s.add_argument("--input", choices=["cubic", "linear"], default="cubic",
                   help="ag between samples: cubic (not-a-knot spline, default) or linear")
    s.set_defaults(func=cmd_simulate)

    i = sub.add_parser("identify", help="identify parameters from measured responses")
    i.add_argument("--building", help="building TOML file: the initial guesses (default: the paper's)")
    i.add_argument("--measured", required=True, action="append",
                   help="CSV with header t,ag,<measured outputs> (ag in m/s2); repeat it for several records of the "
                        "same structure (one parameter set)")
    i.add_argument("--identify", help='parameters by FMU name, e.g. "k[1],c[1],alpha[1]" (default: every k and '
                                      "c, and the Bouc-Wen parameters of each nonlinear story)")
    i.add_argument("--out", default="result.json", help="result JSON (default result.json)")
    i.add_argument("--bounds", help='e.g. "alpha[1]=0:1,k[1]=1e3:" (defaults: k, c > 0; 0 <= alpha <= 1; '
                                    "n >= 1; beta >= 0; gamma free)")
    i.add_argument("--noise", help='noise std per channel in its units, e.g. "a[1]=0.05" (default: estimated with '
                                   "the parameters)")
    i.add_argument("--prior", default=str(DEFAULT_PRIOR),
                   help=f"Gaussian prior centred on the building file's values: a relative std for every parameter "
                        f"(default {DEFAULT_PRIOR}), per parameter e.g. \"k[1]=0.5,alpha[1]=+-0.05\" (+-: absolute, "
                        "in the parameter's units; parameters not named get none), or none (maximum likelihood)")
    i.add_argument("--restarts", type=int, default=3, help="restarts from prior draws of a fit whose residual the "
                                                           "noise does not explain (default 3)")
    i.add_argument("--lambda", dest="lambda_rule", default="lcurve", help="lcurve (default), gcv, or a number")
    i.add_argument("--differences", choices=["auto", "forward", "central"], default="auto")
    i.add_argument("--max-iterations", type=int, default=50)
    i.add_argument("--workers", type=int, help="FMU threads for the sensitivities (default: the cores)")
    i.add_argument("--starts", type=int, default=1, help="random initial guesses (multi-start)")
    i.add_argument("--spread", type=float, default=0.3, help="relative spread of the random starts")
    i.add_argument("--seed", type=int, default=0)
    i.add_argument("--figures", help="folder for fit.png, lcurve.png, hysteresis.png (and errors.png)")
    i.add_argument("--truth", help="building TOML with the true values, for errors.png")
    i.add_argument("--no-progress", action="store_true", help="no progress bar")
    i.add_argument("--input", choices=["cubic", "linear"], default="cubic",
                   help="ag between samples in the model: cubic (not-a-knot spline, default) or linear")
    i.set_defaults(func=cmd_identify)

    from hysid_service.cli import add_commands
    add_commands(sub)  # serve, configure, send, watch, query: the service's own commands

    f = sub.add_parser("fmu", help="the FMU")
    fsub = f.add_subparsers(dest="fmu_command", required=True)
    fb = fsub.add_parser("build", help="write the FMU (C sources inside, the Linux binary, and win64 where mingw-w64 "
                                       "is installed)")
    fb.add_argument("--levels", type=int, help="number of levels N (default 5, or the building's)")
    fb.add_argument("--fmi", type=int, choices=[2, 3], default=2, help="FMI version (default 2)")
    fb.add_argument("--building", help="building TOML file whose values become the start values")
    fb.add_argument("--out", help="output .fmu file")
    fb.add_argument("--source-only", action="store_true", help="sources only, no binary")
    fb.set_defaults(func=cmd_fmu_build)

    e = sub.add_parser("export", help="export the model")
    esub = e.add_subparsers(dest="export_command", required=True)
    em = esub.add_parser("modelica", help="write the Modelica twin of the FMU")
    em.add_argument("--building", help="building TOML file (default: the paper's building)")
    em.add_argument("--out", help="output .mo file (default: standard output)")
    em.set_defaults(func=cmd_export_modelica)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `hysid` console script."""
    args = parser().parse_args(argv)
    if getattr(args, "levels", None) is not None and args.levels < 1:
        print("hysid: error: --levels must be at least 1", file=sys.stderr)
        return 2
    try:
        return args.func(args)
    except (BuildingError, RecordError, ProblemError, FMUBuildError, SimulationError, OSError) as exc:
        print(f"hysid: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
