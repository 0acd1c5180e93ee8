"""The `hysid` command line: demo, simulate, identify, modal, supports, fmu build, export modelica, and the zenoh
service: serve, configure, send, watch, query, report."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

# only what the parser needs at the top: a data box's `hysid send`, `query` or `watch` then starts in a fraction
# of the time `import hysid.identification` takes (scipy.stats, fmpy); each command imports what it runs
from hysid.building import BuildingError, load_building, parameter_unit, per_unit_mass
from hysid.noise import DEFAULT_NOISE_MODEL, NOISE_MODELS
from hysid.options import DIFFERENCES
from hysid.problem import DEFAULT_PRIOR, ProblemError, default_parameters, parse_bounds, parse_noise
from hysid.records import GroundMotion, RecordError, load_record
from hysid.result import Status, plural, status_label
from hysid.station import print_note

__all__ = ["main", "parser"]


def measured_inputs(specs: list[str], station: str | None) -> list[tuple[GroundMotion, dict[str, np.ndarray]]]:
    """identify's --measured inputs: CSV files, and event folders of V2 files read through the --station file."""
    from hysid.measurements import load_measured
    folders = {s for s in specs if Path(s).is_dir()}
    if station is not None and not folders:
        raise RecordError(f"--station {station} names the channels of an event folder of V2 files, and no --measured "
                          "is a folder")
    return [load_measured(s, station if s in folders else None, print_note) for s in specs]


def windowed(record: GroundMotion, measured: dict[str, np.ndarray], window: str | None
             ) -> tuple[GroundMotion, dict[str, np.ndarray]]:
    """identify's --window START:END (seconds from each record's first sample; END may be left out) applied to a
    record and its measured channels."""
    if not window:
        return record, measured
    start, sep, end = window.partition(":")
    try:
        t0, t1 = float(start or 0.0), float(end) if end else None
    except ValueError:
        raise RecordError(f"--window: expected START:END seconds, got {window!r}") from None
    if not sep:
        raise RecordError(f"--window: expected START:END seconds, got {window!r}")
    cut = record.window(t0, t1)
    return (GroundMotion(record.ag[cut].copy(), record.dt, record.name, record.t0 + cut.start * record.dt),
            {c: v[cut].copy() for c, v in measured.items()})


def cmd_simulate(args: argparse.Namespace) -> int:
    from hysid.measurements import write_response_csv
    from hysid.simulator import Simulator, StepLimitError

    building = load_building(args.building)
    record = load_record(args.record, args.units, args.station, print_note)
    # El Centro's first 4 s by default (the paper's record); a record of the user's whole unless --duration says
    duration = args.duration if args.duration is not None else 4.0 if args.record == "elcentro" else None
    if duration:
        record = record.truncated(duration)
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


def cmd_identify(args: argparse.Namespace) -> int:
    from hysid.building import Masses, read_building_file
    from hysid.identification import Options, identify, multistart
    from hysid.problem import Problem
    from hysid.sensitivity import default_workers

    building = read_building_file(args.building) if args.building else load_building(None)
    if getattr(args, "truth", None):  # read now: a bad file is refused before the fit, not after it
        try:
            load_building(args.truth)
        except BuildingError as exc:
            raise BuildingError(f"--truth {args.truth}: {exc}") from None
    pairs = [windowed(r, m, args.window) for r, m in measured_inputs(args.measured, args.station)]
    records, measured = [r for r, _ in pairs], [m for _, m in pairs]
    rule, value = args.lambda_rule, None
    if rule not in ("lcurve", "gcv"):
        try:
            rule, value = "fixed", float(rule)
        except ValueError:
            raise ProblemError(f"--lambda must be lcurve, gcv or a number, not {args.lambda_rule!r}") from None
    iterations = Options.max_iterations if args.max_iterations is None else args.max_iterations
    opts = Options(lambda_rule=rule, lambda_value=value, differences=args.differences,
                   max_iterations=iterations, workers=args.workers or default_workers(),
                   progress=not args.no_progress, restarts=args.restarts, input=args.input,
                   noise_model=args.noise_model)
    if isinstance(building, Masses):
        from hysid.start import identify_from_data
        if args.identify or args.starts > 1:
            raise ProblemError(f"{args.building} gives the masses alone: the parameters and the start come from the "
                               "records (--identify and --starts need a building file with every parameter array)")
        if args.prior is not None and args.prior.strip().lower() != "none":
            raise ProblemError(f"--prior {args.prior}: {args.building} gives the masses alone, so the start comes from "
                               "the records, and a prior centred on it would use the data twice; give design values "
                               "in a building file with every array (the prior is centred on them), or --prior none")
        print("the start from the records: modal identification, the linear closed form, then the FMU fits")
        result, problem = identify_from_data(building, records, measured, opts, parse_bounds(args.bounds),
                                             parse_noise(args.noise), None if args.prior is None else "none",
                                             args.max_iterations)
        for line in start_lines(result.start):
            print(f"  {line}")
        informed = [] if problem.prior is None else [
            f"{n} {m:g} +- {sd:g}" for n, m, sd in zip(problem.prior.names, problem.prior.mean, problem.prior.std)
            if np.isfinite(sd)]
        prior_text = "none (maximum likelihood)" if problem.prior is None else \
            f"the data start's ({', '.join(informed)}; none on the others)" if informed else \
            f"the data start's (none on {', '.join(problem.prior.names)})"
    else:
        names = [n.strip() for n in args.identify.split(",") if n.strip()] if args.identify else \
            default_parameters(building)
        prior = str(DEFAULT_PRIOR) if args.prior is None else args.prior
        problem = Problem.create(building, records, measured, names, parse_bounds(args.bounds),
                                 parse_noise(args.noise), prior=prior)
        prior_text = "none (maximum likelihood)" if problem.prior is None else prior
        if args.starts > 1:
            result, runs = multistart(problem, args.starts, args.spread, np.random.default_rng(args.seed), opts)
            agree = sum(np.allclose(r.values, result.values, rtol=1e-3) for r in runs)
            print(f"multi-start: {agree} of {len(runs)} starts reached the best fit")
        else:
            result = identify(problem, opts)
    return _report_identified(args, result, problem, records, prior_text)


def start_lines(start: dict) -> list[str]:
    """What the start from the records was: the modes, the linear closed form's share, the hysteresis, which won."""
    lines = []
    for k, modal in enumerate(start.get("modal", [])):
        for mode in modal["modes"]:
            lines.append(f"{f'record {k + 1} ' if len(start['modal']) > 1 else ''}mode: {mode['frequency']:.3f} Hz "
                         f"+- {mode['frequency_std']:.2g}, damping {100 * mode['damping']:.2f} % +- "
                         f"{100 * mode['damping_std']:.2g}")
    lines.append(f"linear start ({start['method']}): explains {100 * start['explained']:.1f} %")
    lines += start.get("notes", [])
    # the sharp start is the Bouc-Wen law at n = 1 drawn from the first Bouc-Wen fit (hysid.start.SHARP_N)
    named = {"sharp": "sharp (Bouc-Wen at n = 1, from the first fit's yield)"}
    for t in start.get("tried", []):
        lines.append(f"from the {named.get(t['start'], t['start'])} start: {t['status']}, explains "
                     f"{100 * t['explained']:.1f} %, {t['simulations']} FMU runs")
    test = start.get("hysteresis")
    if test:
        verdict = "beyond" if test["passed"] else "within"
        chance = "" if test["passed"] else f": its gain is what {test['dof']} more parameters buy by chance"
        kept = "; the Bouc-Wen story is kept for the records after this one" if test.get("kept") else ""
        against = test.get("against", "linear fit")
        def tenths(x: float) -> str:
            return f"{x if not abs(x) < 0.05 else 0.0:.1f}"   # no "-0.0" where the hysteresis gains nothing (NaN kept)
        lines.append(f"the hysteresis against the {against}: {tenths(test['statistic'])} (2 log LR "
                     f"{tenths(test['likelihood_ratio'])} over {test['overlap']:.1f} samples per independent one) "
                     f"{verdict} chance's {test['threshold']:.1f}{chance}{kept}")
    if "won" in start:
        lines.append(f"the {start['won']} start won")
    return lines


def _report_identified(args: argparse.Namespace, result, problem, records: list, prior_text: str) -> int:
    """identify's output: the result JSON, the table of channels and parameters, the verdict, the figures."""
    from hysid.estimate import Estimate
    from hysid.simulator import Simulator
    building = problem.building
    # the estimate's shape (hysid.estimate.Estimate, as the service publishes), with what this fit adds: its
    # covariance and iterations, the inputs, and the identified building
    full = result.to_dict()
    out = Estimate.from_result(result).to_json()
    out["covariance"], out["history"] = full["covariance"], full["history"]
    out["measured"] = [e.channels for e in problem.experiments]
    out["records"] = list(args.measured)
    out["prior"] = problem.prior.to_dict() if problem.prior is not None else None
    out["building"] = problem.building_with(result.values).to_dict()
    out["start"] = result.start or {"source": "building file", "file": args.building}
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    # the status as the exit code reads it: a converged fit with parameters not to be taken as found is a fit to check
    taken = f", but {', '.join(result.collapsed)} not to be taken as found" if result.collapsed else ""
    print(f"status {status_label(result.status.name)}{taken}, after {result.iterations} iterations, "
          f"{result.simulations} simulations, {result.wall_time:.2f} s; {plural(len(records), 'record')}, prior: "
          f"{prior_text}, noise model: {args.noise_model}")
    for line in channel_table(result, [e.channels for e in problem.experiments]):
        print(f"  {line}")
    flags = result.flags
    if result.status != Status.INCONSISTENT:
        per_kg = per_unit_mass(building.m)
        for j, (n, v, e) in enumerate(zip(result.names, result.values, result.std)):
            share = f"data share {result.data_share[j]:4.2f}" if problem.prior is not None else ""
            print(f"  {n:10s} {v:14.6g} +- {e:<10.3g} {parameter_unit(n, per_kg):13s} {share}  {', '.join(flags[n])}")
    code = exit_code(result, args.accept)
    verdict(result, code)
    print(f"wrote {args.out}")
    if args.figures:
        from hysid.figures import plot_errors, plot_fit, plot_hysteresis, plot_lcurve
        d = Path(args.figures)
        d.mkdir(parents=True, exist_ok=True)
        for k, (e, y) in enumerate(zip(problem.experiments, result.fitted)):
            name = "fit.png" if k == 0 else f"fit_{k + 1}.png"
            noise = {c: (result.noise_estimate[k][c], np.array(result.noise_model[k][c]["phi"])) for c in e.channels}
            plot_fit(e.record.t, e.measured, dict(zip(e.channels, y.T)), d / name,
                     f"measured and identified response, residual and spectrum ({args.measured[k]})", noise)
        plot_lcurve(result.history, d / "lcurve.png")
        record = records[0]
        with Simulator(building.levels, input=args.input) as sim:
            loops = {"initial": sim.run(building, record), "identified": sim.run(problem.building_with(result.values),
                                                                               record)}
            truth = load_building(args.truth) if args.truth else None
            if truth is not None:
                loops["true"] = sim.run(truth, record)
        plot_hysteresis(loops, building, d / "hysteresis.png", "identified and initial hysteresis")
        if truth is not None:
            tv = truth.parameters()
            plot_errors(result.names, result.values, result.std, [tv[n] for n in result.names], d / "errors.png")
        print(f"wrote figures to {d}/")
    return code


def channel_table(result, channels: list[list[str]] | None = None) -> list[str]:
    """Per record and channel: the share the fit explains, its skill over the rigid-body prediction, the residual's
    whiteness and independence from the input (Holm-rejected marked *), the fault found, if any; `channels` the
    problem's (those left out of the fit too), by record."""
    screen = result.screening
    tests = {(t.record, t.channel): t for t in (result.fit_test.residuals.channels
                                                if result.fit_test.residuals is not None else [])}
    explained = {(c.record, c.channel): c.explained for c in result.model_error.channels}
    faults = {} if screen is None else {(r, f.channel): f for r, f in screen.faults}
    dropped = set() if screen is None else set(screen.dropped)
    skill = {} if screen is None else {(k, c): v for k, row in enumerate(screen.skill) for c, v in row.items()}
    many = len(result.channels) > 1
    lines = [f"{'record ' if many else ''}{'channel':8s} {'explained':>9s} {'skill':>6s} {'white p':>8s} "
             f"{'input p':>8s}  fault"]
    for k, names in enumerate(channels or result.channels):
        for c in names:
            key = (k, c)
            t = tests.get(key)
            p_white = "" if t is None else f"{t.p[0]:.1e}{'*' if t.rejected[0] else ' '}"
            p_input = "" if t is None else f"{min(t.p[1:]):.1e}{'*' if any(t.rejected[1:]) else ' '}"
            share = f"{100 * explained[key]:.1f} %" if key in explained else ""
            sk = f"{skill[key]:.2f}" if key in skill else ""
            fault = faults[key].kind if key in faults else ""
            if key in dropped:
                fault += " (left out)"
            lines.append(f"{f'{k + 1:<7d}' if many else ''}{c:8s} {share:>9s} {sk:>6s} {p_white:>8s} {p_input:>8s}  "
                         f"{fault}")
    for t in (result.fit_test.residuals.common if result.fit_test.residuals is not None else []):
        lines.append(f"channels against one another{f' (record {t.record + 1})' if many else ''}: p {t.p:.1e}"
                     f"{' *' if t.rejected else ''} (most: {t.pair[0]} and {t.pair[1]}, {t.correlation:.2f})")
    return lines


def exit_code(result, accept: bool = False) -> int:
    """The command's exit code (docs/usage.md): 0 converged, 3 a best fit to check (model error, or parameters that
    collapsed), 4 data inconsistent with the input, 1 not converged; --accept takes a best fit as 0."""
    from hysid.result import EXIT_CODES
    code = EXIT_CODES[result.status]
    if code == 0 and result.collapsed:
        code = 3
    return 0 if accept and code == 3 else code


def say(kind: str, text: str) -> None:
    """A warning or an error on stderr, as every command words them."""
    print(f"hysid: {kind}: {text}", file=sys.stderr)


def verdict(result, code: int) -> None:
    """The verdict on stderr: what the status means, the data checks' findings, the parameters not to be taken."""
    screen = result.screening
    for line in (screen.summary() if screen is not None else []):
        say("warning", line)
    if result.collapsed:
        say("warning", "not to be taken as found: " + ", ".join(
            f"{n} ({', '.join(f for f in result.flags[n] if f != 'prior-dominated')})" for n in result.collapsed))
    if result.status in (Status.CONVERGED, Status.COLOURED_NOISE):
        if result.status == Status.COLOURED_NOISE:
            say("warning", result.model_error.summary())
        return
    if result.status == Status.BEST_FIT:
        say("warning", f"best fit, not converged to the noise: {result.model_error.summary()}")
        return
    say("error", result.reason)


def cmd_modal(args: argparse.Namespace) -> int:
    from hysid.modal import UnrelatedRecord, accelerations, identify_modes
    pairs = [windowed(r, m, args.window) for r, m in measured_inputs(args.measured, args.station)]
    out, refused = [], 0
    for spec, (record, measured) in zip(args.measured, pairs):
        channels = accelerations(measured)
        if not channels:
            raise RecordError(f"{spec}: no absolute acceleration channel a[i] to identify modes from")
        other = [c for c in measured if c not in channels]
        if other:  # said, not dropped silently (a column A[2] was)
            print(f"{spec}: left out, not absolute accelerations a[i] (i = 1, 2, ...): {', '.join(other)}")
        try:
            est = identify_modes(record.ag, channels, record.dt, max_damping=args.max_damping)
        except UnrelatedRecord as exc:
            # the data refused, as hysid identify's exit 4; the other records are still identified
            say("error", f"{spec}: {exc}")
            out.append({"record": spec, "refused": str(exc)})
            refused += 1
            continue
        for channel, why in est.left_out.items():
            say("warning", f"{spec}: {channel} left out: {why}")
        if est.clock:   # a note too
            say("warning", f"{spec}: {est.clock}")
        print(f"{spec}: {plural(len(est.modes), 'mode')} between {est.fmin:.3g} and {est.fmax:.3g} Hz, model order "
              f"{est.order} ({est.rule}), {est.wall_time:.3f} s")
        for line in est.summary():
            print(f"  {line}")
        if est.refined:
            print(f"  values refined by an output-error fit of the record (the modes explain "
                  f"{100 * est.explained:.1f} %; the +- are the orders' spread)")
        for note in est.notes:
            print(f"  note: {note}")
        if est.windows:
            print(f"  moving windows ({len(est.windows)}): start [s]  peak ag [m/s2]  frequency [Hz]  damping [%]")
            for w in est.windows:
                print(f"    {w.start:8.2f}  {w.amplitude:14.3g}  {w.frequency:14.3f}  {100 * w.damping:11.2f}")
        out.append({"record": spec, **est.to_dict()})
        if args.figures:
            from hysid.figures import plot_frequency_amplitude
            d = Path(args.figures)
            d.mkdir(parents=True, exist_ok=True)
            name = "frequency_amplitude.png" if len(out) == 1 else f"frequency_amplitude_{len(out)}.png"
            print(f"  wrote {plot_frequency_amplitude(est, d / name, spec)}")
    Path(args.out).write_text(json.dumps(out if len(out) > 1 else out[0], indent=2) + "\n")
    print(f"wrote {args.out}")
    return 4 if refused else 0


def cmd_supports(args: argparse.Namespace) -> int:
    from hysid.building import Masses, read_building_file
    from hysid.records import G
    from hysid.station import Station, read_event_input
    from hysid.supports import (
        SupportRecord,
        SupportsError,
        amplitude_weights,
        fit_weights,
        peak_input,
        station_lines,
    )
    station = Station.from_toml(args.station)
    grounds = [station.ground, *station.ground_also]
    if len(grounds) < 2:
        raise SupportsError(f"{args.station}: ag names one channel; list the supports, e.g. ag = [3, 17, 20]")
    masses = Masses(np.array([1.0])) if args.building is None else read_building_file(args.building)
    if not isinstance(masses, Masses):
        masses = Masses(np.asarray(masses.m, float))   # the stories are each record's own: only the masses count
    records = []
    for spec in args.measured:
        event = read_event_input(spec, station, True, print_note)
        records.append(SupportRecord(list(event.supports.values()), event.record.dt, event.measured, Path(spec).name))
    found = fit_weights(masses, records)
    channels = [g.channel for g in grounds]
    print(f"supports {', '.join(map(str, channels))}: weights " + ", ".join(
        f"{w:.3f} +- {s:.3f}" for w, s in zip(found.weights, found.std)) + f" ({len(records)} record"
          f"{'s' * (len(records) > 1)}, each with its own linear stories; the +- Gauss-Newton's, a lower bound)")
    print(f"  explained {100 * found.explained:.1f} % of the records' signal, {100 * found.explained_mean:.1f} % "
          "with the supports' mean")
    if len(records) > 1:
        for name, w in zip(found.records, found.own):
            print(f"  {name}: alone {', '.join(f'{x:.3f}' for x in w)}")
        print("  spread between records " + ", ".join(f"{x:.3f}" for x in found.between_std)
              + (": the records disagree on the weights beyond their errors (they are not the structure's alone)"
                 if found.heterogeneous else ""))
    print(f"station file: {station_lines(channels, found)}")
    out = {"channels": channels, **found.to_dict()}
    if args.predict:
        # the weights of another event from its amplitude: their line in log PGA over the events measured
        event = read_event_input(args.predict, station, True, print_note)
        target = SupportRecord(list(event.supports.values()), event.record.dt, event.measured, Path(args.predict).name)
        line = amplitude_weights(masses, records, found.own)
        pga = peak_input(target)
        weights = line.at(pga)
        print("per e-fold of the peak input (the supports' mean), the weights change by "
              + ", ".join(f"{x:+.3f}" for x in line.slope) + f" (from {len(records)} records, "
              f"{line.pga.min() / G:.3g}-{line.pga.max() / G:.3g} g)")
        outside = not line.pga.min() <= pga <= line.pga.max()
        beyond = ", outside the records' range: extrapolated" if outside else ""
        listed = ", ".join(f"{x:.3f}" for x in weights)
        print(f"{target.name} (peak input {pga / G:.3g} g{beyond}): weights {listed}")
        print(f"station file for it: {station_lines(channels, weights)}")
        out["amplitude"] = dict(line.to_dict(), predicted=target.name, predicted_pga=pga,
                                predicted_weights=weights.tolist(), outside=outside)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


def cmd_fmu_build(args: argparse.Namespace) -> int:
    from hysid.fmubuild import build_fmu, fmu_platforms

    building = load_building(args.building, args.levels)
    out = args.out or f"IsolatedShearBuilding_N{building.levels}_fmi{args.fmi}.fmu"
    path = build_fmu(building, args.fmi, out, binary=not args.source_only)
    if args.source_only:
        kind = "source FMU"
    else:
        kind = f"FMU (sources and binaries for {', '.join(fmu_platforms(path))})"
    print(f"wrote {path}: {kind}, FMI {args.fmi}.0, {plural(building.levels, 'level')}")
    return 0


def cmd_export_modelica(args: argparse.Namespace) -> int:
    from hysid.modelica import modelica_source
    building = load_building(args.building)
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
    s.add_argument("--record", default="elcentro", help="'elcentro' (default), a PEER .AT2 file, a CSV file, a V2 "
                                                        "file, or an event folder of V2 files (with --station)")
    s.add_argument("--station", help="station file (TOML) that names the ground channel of an event folder")
    s.add_argument("--units", choices=["g", "m/s2"], help="units of a CSV record (default m/s2)")
    s.add_argument("--duration", type=float, help="seconds of the record to use (default: El Centro's first 4, a "
                                                  "record file's whole)")
    s.add_argument("--out", default="response.csv", help="CSV file t,ag,<outputs> (default response.csv)")
    s.add_argument("--figures", help="folder for accelerations.png and hysteresis.png")
    s.add_argument("--fmi", type=int, choices=[2, 3], default=2, help="FMI version of the FMU to run")
    s.add_argument("--hmax", type=float, help="largest internal step [s] (default: the FMU's, 0.02)")
    s.add_argument("--tolerance", type=float, help="the step control's relative tolerance (default: the FMU's, 5e-8)")
    s.add_argument("--max-steps", dest="max_steps", type=int,
                   help="work limit: internal steps per simulation (default: the FMU's maxSteps, 1e7)")
    s.add_argument("--input", choices=["cubic", "linear"], default="cubic",
                   help="ag between samples: cubic (not-a-knot spline, default) or linear")
    s.set_defaults(func=cmd_simulate)

    i = sub.add_parser("identify", help="identify parameters from measured responses")
    i.add_argument("--building", help="building TOML file: the initial guesses (default: the paper's), or the masses "
                                      "alone (m = [...]): the start is then drawn from the records (hysid modal)")
    i.add_argument("--measured", required=True, action="append",
                   help="CSV with header t,ag,<measured outputs> (ag in m/s2), or an event folder of V2 files (with "
                        "--station); repeat it for several records of the same structure (one parameter set)")
    i.add_argument("--station", help="station file (TOML) that maps the channels of the event folders to ag and "
                                     "a[i]")
    i.add_argument("--identify", help='parameters by FMU name, e.g. "k[1],c[1],alpha[1]" (default: every k and '
                                      "c, and the Bouc-Wen parameters of each nonlinear story)")
    i.add_argument("--out", default="result.json", help="result JSON (default result.json)")
    i.add_argument("--bounds", help='e.g. "alpha[1]=0:1,k[1]=1e3:" (defaults: k, c > 0; 0 <= alpha <= 1; '
                                    "n >= 1; beta >= 0; gamma free)")
    i.add_argument("--noise", help='noise std per channel in its units, e.g. "a[1]=0.05" (default: estimated with '
                                   "the parameters)")
    i.add_argument("--prior",
                   help=f"Gaussian prior centred on the building file's values: a relative std for every parameter "
                        f"(default {DEFAULT_PRIOR}), per parameter e.g. \"k[1]=0.5,alpha[1]=+-0.05\" (+-: absolute, "
                        "in the parameter's units; parameters not named get none), or none (maximum likelihood); "
                        "with a building file of masses alone the start comes from the records and the prior is "
                        "the data start's (docs/method.md) or none")
    i.add_argument("--window", help="START:END seconds of every record to fit (e.g. 0:20; default the whole "
                                    "records)")
    i.add_argument("--restarts", type=int, default=3, help="at most this many restarts from prior draws of a fit "
                                                           "whose residual is more than white noise, until two "
                                                           "starts agree (default 3)")
    i.add_argument("--noise-model", choices=list(NOISE_MODELS), default=DEFAULT_NOISE_MODEL,
                   help=f"noise of a channel whose level is not given: white, or ar (an AR(p) model per channel by "
                        f"BIC where the best fit's residual is not white; default {DEFAULT_NOISE_MODEL})")
    i.add_argument("--lambda", dest="lambda_rule", default="lcurve", help="lcurve (default), gcv, or a number")
    i.add_argument("--sensitivities", "--differences", dest="differences", choices=list(DIFFERENCES),
                   default="exact", help="exact (integrated by the FMU with the state; default), or finite "
                                         "differences: forward, central, auto (forward, then central near the end)")
    i.add_argument("--max-iterations", type=int,
                   help="the fits' iteration limit (default 50; 100 for a building given by its masses alone)")
    i.add_argument("--workers", type=int, help="FMU threads for the sensitivities (default: the cores)")
    i.add_argument("--starts", type=int, default=1, help="random initial guesses (multi-start)")
    i.add_argument("--spread", type=float, default=0.3, help="relative spread of the random starts")
    i.add_argument("--seed", type=int, default=0)
    i.add_argument("--figures", help="folder for fit.png, lcurve.png, hysteresis.png (and errors.png)")
    i.add_argument("--truth", help="building TOML with the true values, for errors.png")
    i.add_argument("--no-progress", action="store_true", help="no progress bar")
    i.add_argument("--input", choices=["cubic", "linear"], default="cubic",
                   help="ag between samples in the model: cubic (not-a-knot spline, default) or linear")
    i.add_argument("--accept", action="store_true",
                   help="exit 0 for a best fit (model error, or parameters flagged as collapsed) as for a converged "
                        "fit: for scripts that take best fits (the warning is still printed)")
    i.set_defaults(func=cmd_identify)

    mo = sub.add_parser("modal", help="linear modal identification of records: frequencies, damping, mode shapes, "
                                      "and the first frequency in moving windows against the amplitude")
    mo.add_argument("--measured", required=True, action="append",
                    help="CSV with header t,ag,a[i]... (m/s2), or an event folder of V2 files (with --station); "
                         "repeat it for several records")
    mo.add_argument("--station", help="station file (TOML) that maps the channels of the event folders to ag and a[i]")
    mo.add_argument("--window", help="START:END seconds of every record (default the whole records)")
    mo.add_argument("--max-damping", dest="max_damping", type=float, default=0.3,
                    help="modes more damped than this ratio are rejected as spurious (default 0.3: yielding and soil)")
    mo.add_argument("--out", default="modes.json", help="modes JSON (default modes.json)")
    mo.add_argument("--figures", help="folder for frequency_amplitude.png")
    mo.set_defaults(func=cmd_modal)

    su = sub.add_parser("supports", help="the weights of several supports' ground accelerations (ag = [3, 17, 20]) "
                                         "that best reproduce event records, each with its own linear stories")
    su.add_argument("--measured", required=True, action="append",
                    help="an event folder of V2 files; repeat it for several events")
    su.add_argument("--station", required=True, help="station file whose ag lists the supports' channels")
    su.add_argument("--building", help="building TOML (its masses; default one level of unit mass)")
    su.add_argument("--out", default="supports.json", help="weights JSON (default supports.json)")
    su.add_argument("--predict", help="an event folder not fitted: its weights from its amplitude (the line of the "
                                      "measured events' own weights in log PGA; at least 3 events)")
    su.set_defaults(func=cmd_supports)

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
    except BrokenPipeError:
        # the reader of the output went (`hysid ... | head`): nothing to say, and Python's own message on exit silenced
        sys.stdout = None
        return 0
    except Exception as exc:
        if not isinstance(exc, _input_errors()):
            raise
        print(f"hysid: error: {exc}", file=sys.stderr)
        return 2


def _input_errors() -> tuple[type[Exception], ...]:
    """The errors of bad input, said in one line with exit code 2 (imported when one is raised)."""
    from hysid.fmubuild import FMUBuildError
    from hysid.modal import ModalError
    from hysid.simulator import SimulationError
    return BuildingError, RecordError, ProblemError, FMUBuildError, ModalError, SimulationError, OSError


if __name__ == "__main__":
    sys.exit(main())
