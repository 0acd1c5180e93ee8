"""The `hysid` command line: demo, simulate, fmu build, export modelica."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from hysid.building import Building, BuildingError
from hysid.fmubuild import FMUBuildError, build_fmu
from hysid.records import RecordError, load_record
from hysid.simulator import Response, SimulationError, Simulator


def write_response_csv(response: Response, path: str | Path) -> Path:
    """Write `t,ag,<outputs>` with full double precision."""
    data = np.column_stack([response.t, response.ag, response.values])
    header = ",".join(["t", "ag", *response.names])
    np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.17g")
    return Path(path)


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
    with Simulator(building.levels, args.fmi) as sim:
        response = sim.run(building, record, hmax=args.hmax)
    out = write_response_csv(response, args.out)
    print(f"wrote {out} ({record.ag.size} samples, {len(response.names)} outputs)")
    if args.figures:
        from hysid.figures import plot_accelerations, plot_hysteresis
        fig_dir = Path(args.figures)
        fig_dir.mkdir(parents=True, exist_ok=True)
        print(f"wrote {plot_accelerations(response, fig_dir / 'accelerations.png', record.name)}")
        print(f"wrote {plot_hysteresis(response, building, fig_dir / 'hysteresis.png', record.name)}")
    return 0


def cmd_fmu_build(args: argparse.Namespace) -> int:
    building = _building(args.building, args.levels)
    out = args.out or f"IsolatedShearBuilding_N{building.levels}_fmi{args.fmi}.fmu"
    path = build_fmu(building, args.fmi, out, binary=not args.source_only)
    kind = "source FMU" if args.source_only else "FMU (sources and Linux binary)"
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
    s.set_defaults(func=cmd_simulate)

    f = sub.add_parser("fmu", help="the FMU")
    fsub = f.add_subparsers(dest="fmu_command", required=True)
    fb = fsub.add_parser("build", help="write the FMU (C sources inside, Linux binary)")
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
    except (BuildingError, RecordError, FMUBuildError, SimulationError, OSError) as exc:
        print(f"hysid: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
