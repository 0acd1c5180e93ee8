"""The service's commands of `hysid`: serve, db migrate, configure, send, watch, query, report (`hysid.cli`
dispatches here)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import fields
from pathlib import Path


def cmd_serve(args: argparse.Namespace) -> int:
    from hysid_service.ownership import OwnershipError
    from hysid_service.schema import Limits
    from hysid_service.server import serve
    from hysid_service.store import StoreError
    if args.structures is not None:
        print("hysid: error: --structures is gone: every instance serves every structure of its store; run any "
              "number of instances on one PostgreSQL database (--db postgresql://...) to share the work (README, "
              "Deployment)", file=sys.stderr)
        return 2
    if not 0 < args.lease < float("inf"):
        print(f"hysid: error: --lease {args.lease:g}: a claim's lease must be a finite number of seconds > 0",
              file=sys.stderr)
        return 2
    limits = Limits(**{f.name: getattr(args, f.name) for f in fields(Limits)})
    try:
        return serve(args.db, args.listen, args.zenoh_config, args.workers, args.queue, limits, args.gap_timeout,
                     args.lease)
    except (OwnershipError, StoreError) as exc:
        print(f"hysid: error: {exc}", file=sys.stderr)
        return 2


def cmd_db_migrate(args: argparse.Namespace) -> int:
    from hysid_service.migrate import copy_store
    from hysid_service.store import StoreError
    try:
        counts = copy_store(args.source, args.target)
    except (StoreError, ValueError) as exc:
        print(f"hysid: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(counts))
    return 0


def _client(args: argparse.Namespace):
    from hysid_service.client import Client
    return Client(args.connect, args.zenoh_config, timeout=args.timeout)


def _client_command(command):
    """A client command that exits 2 with one line (naming the endpoint) when the service refuses,
    does not answer, or cannot be reached."""
    def run(args: argparse.Namespace) -> int:
        from hysid_service.client import ServiceError
        try:
            return command(args)
        except ServiceError as exc:
            print(f"hysid: error: {exc}", file=sys.stderr)
            return 2
    run.__doc__ = command.__doc__
    return run


def cmd_configure(args: argparse.Namespace) -> int:
    from hysid.building import Masses, load_building, read_building_file
    from hysid.problem import default_parameters, parse_bounds, parse_noise
    # a building file of the masses alone: the service draws the model from the structure's first record; without
    # one, the paper's building as a designer's guess (the demo's, each value up to 30 % off), so that the records
    # `hysid send` simulates of the paper's building are identified, not handed their answer as the prior's centre
    if args.building:
        building = read_building_file(args.building)
    else:
        import numpy as np

        from hysid.demo import initial_guess
        building = initial_guess(load_building(None), np.random.default_rng(0))
    masses = isinstance(building, Masses)
    measured = [c.strip() for c in args.measured.split(",")] if args.measured else \
        [f"a[{i + 1}]" for i in range(building.levels)]
    identify = [c.strip() for c in args.identify.split(",")] if args.identify else \
        [] if masses else default_parameters(building)
    config = {"building": {"m": building.m.tolist()} if masses else building.to_dict(), "identify": identify,
              "measured": measured,
              "bounds": {k: list(v) for k, v in parse_bounds(args.bounds).items()}, "noise": parse_noise(args.noise)}
    for name in ("prior", "forgetting", "alert_rate", "block", "input", "noise_model", "amplitude_guard"):
        if getattr(args, name) is not None:
            config[name] = getattr(args, name)
    if isinstance(config.get("prior"), str):
        try:  # a bare number is a relative std for every parameter
            config["prior"] = float(config["prior"])
        except ValueError:
            pass
    with _client(args) as client:
        print(json.dumps(client.configure(args.structure, config)))
    return 0


class CovariateAction(argparse.Action):
    """send's --covariate NAME=VALUE, repeatable: collected as a dict in the order given; a malformed one (no '=', a
    value that is not a finite number, a name that is not a covariate's or is one the monitor computes, a name given
    twice) is an argparse error before anything is read or sent."""

    def __call__(self, parser, namespace, value, option_string=None) -> None:
        from hysid_service.schema import SchemaError, check_covariates
        covariates = dict(getattr(namespace, self.dest, None) or {})
        name, eq, number = value.partition("=")
        name = name.strip()
        if not eq or not name:
            raise argparse.ArgumentError(self, f"{value!r} is not NAME=VALUE (e.g. temperature=12.5)")
        if name in covariates:
            raise argparse.ArgumentError(self, f"covariate {name!r} is given twice")
        try:
            parsed = float(number)
        except ValueError:
            raise argparse.ArgumentError(self, f"{value!r}: {number.strip()!r} is not a number") from None
        try:
            covariates.update(check_covariates({name: parsed}, "--covariate"))
        except SchemaError as exc:
            raise argparse.ArgumentError(self, str(exc).removeprefix("--covariate: ")) from None
        setattr(namespace, self.dest, covariates)


def send_payload(args: argparse.Namespace) -> dict:
    """The record `hysid send` sends: read (a CSV, an event folder through its station file) or simulated (the
    building with noise, as a data box would send), with its id and its --covariate values."""
    import numpy as np

    from hysid.building import load_building
    from hysid.measurements import load_measured
    from hysid.records import RecordError
    from hysid.station import print_note
    from hysid_service.client import record_from_arrays
    if args.record:  # a CSV, or an event folder of V2 files read through the station file
        record, channels = load_measured(args.record, args.station, print_note)
    elif args.station:
        raise RecordError(f"--station {args.station} names the channels of an event folder: give it with --record")
    else:  # a simulated record of the building with noise, as a data box would send
        from hysid.problem import add_noise
        from hysid.records import el_centro
        from hysid.simulator import Simulator
        building = load_building(args.building)
        record = el_centro(args.duration)
        with Simulator(building.levels, outputs=[f"a[{i + 1}]" for i in range(building.levels)]) as sim:
            r = sim.run(building, record)
        channels = add_noise({n: r[n] for n in r.names}, args.noise, np.random.default_rng(args.seed))
    rid = args.record_id or f"{args.structure}-{int(time.time() * 1000)}"
    return record_from_arrays(rid, record.dt, record.ag, channels, record.t0, args.covariates)


def cmd_send(args: argparse.Namespace) -> int:
    payload = send_payload(args)
    with _client(args) as client:
        if args.stream:  # the service's receipt: stored or duplicate, else ServiceError
            print(json.dumps(client.stream(args.structure, payload, box=args.box, chunk_samples=args.chunk)))
        else:
            print(json.dumps(client.send(args.structure, payload, retries=args.retries)))
    return 0


def _alert_key(payload: dict) -> tuple:
    """What tells an estimate's alerts apart: the kind (a missing one, of earlier versions, is "change"), the
    parameter of a change alert, the channel of a sensor alert or recovery."""
    return payload.get("kind") or "change", payload.get("parameter"), payload.get("channel")


def _show(kind: str, payload: dict) -> None:
    """Print one estimate (value +- std per parameter, flags, why the change test started afresh), a record's modes,
    or an alert (a stiffness change, a sensor fault or a sensor's recovery)."""
    if kind == "estimate":
        from hysid.building import parameter_unit, per_unit_mass
        from hysid.result import plural, status_label
        std, flags = payload.get("std", {}), payload.get("flags", {})
        print(f"estimate {payload.get('id')} after record {payload.get('record_ids', ['?'])[-1]} "
              f"({plural(payload.get('records_folded', 1), 'record')} folded in): "
              f"{status_label(payload.get('status_name'), payload.get('converged'))}",
              flush=True)
        if payload.get("not_folded"):  # the record was not folded: the values are the posterior's before it
            print(f"  the record was {payload['not_folded']}", flush=True)
        per_kg = per_unit_mass(((payload.get("start") or {}).get("building") or {}).get("m", []))
        for n, v in payload.get("parameters", {}).items():
            sd, unit = std.get(n), parameter_unit(n, per_kg)
            note = f"  [{', '.join(flags[n])}]" if flags.get(n) else ""
            print(f"  {n:10s} {v:12.6g} +- {sd:<9.3g} {unit}{note}" if sd is not None else
                  f"  {n:10s} {v:12.6g} {unit}{note}", flush=True)
        predictions = {n: p for n, p in (payload.get("predictions") or {}).items() if n.startswith("k[")}
        if predictions:
            # the record's own stiffness against the prediction made before it: the innovation the change test read
            # (a t's prediction, of few records: +- its scale, and the innovation as the normal score the CUSUM reads)
            print("  the record's own k against its prediction: " + ", ".join(
                f"{n} {p['own']:.6g} vs {p['value']:.6g} +- {p['std']:.3g} " + (
                    f"({p['innovation']:+.2f} std)" if p.get("dof") is None else
                    f"(t of {p['dof']:.3g} dof: score {p['innovation']:+.2f})")
                for n, p in predictions.items()), flush=True)
        if payload.get("restarted"):
            print(f"  the change test started afresh: {payload['restarted']}", flush=True)
        start = payload.get("start") or {}
        if start.get("source") == "data":
            print(f"  the model drawn from record {start.get('record', '?')} (masses alone)", flush=True)
        return
    if kind == "modal":
        modal = payload.get("modal") or {}
        modes = ", ".join(f"{m['frequency']:.3g} Hz ({100 * m['damping']:.2g} %)" for m in modal.get("modes", []))
        why = payload.get("reason") or "; ".join(modal.get("notes", [])) or "no stable mode"
        band = f" above {modal['fmin']:.3g} Hz" if modes and modal.get("fmin") else ""
        print(f"modes of record {payload.get('record_id', '?')} ({payload.get('delay', 0):.2f} s after it was "
              f"stored){band}: {modes or why}", flush=True)
        return
    alert = payload.get("kind") or "change"
    where = f"{payload.get('structure', '?')} record {payload.get('record', '?')}"
    if alert == "sensor":
        other = f" (with {payload['other']})" if payload.get("other") else ""
        left_out = " (left out of the fit)" if payload.get("left_out") else ""
        print(f"sensor alert {where}: {payload.get('channel')} {payload.get('fault')}{other}{left_out}: "
              f"{payload.get('detail', '')}", flush=True)
    elif alert == "sensor-recovered":
        print(f"sensor recovered {where}: {payload.get('channel')} (was {payload.get('fault')} from record "
              f"{payload.get('since', '?')}): {payload.get('detail', '')}", flush=True)
    elif alert != "change":  # a kind of a later version: shown as it came
        print(f"alert {alert} {payload.get('structure', '?')}: {json.dumps(payload)}", flush=True)
    else:
        lo, hi = payload.get("before_interval", [None, None]), payload.get("after_interval", [None, None])
        print(f"ALERT {payload.get('parameter')}: {payload.get('before'):.6g} [{lo[0]:.6g}, {lo[1]:.6g}] -> "
              f"{payload.get('after'):.6g} [{hi[0]:.6g}, {hi[1]:.6g}] ({payload.get('change', 0) * 100:+.2f} %), "
              f"CUSUM {payload.get('statistic'):.2f} > {payload.get('threshold'):.2f}, records "
              f"{', '.join(payload.get('records', []))}", flush=True)


def _latest(client, structure: str) -> tuple[dict | None, int]:
    """The structure's latest estimate (None before its first) and its records not yet identified, by the
    status and estimate queries; ServiceError naming `hysid configure` for a structure not configured."""
    from hysid_service.client import ServiceError
    from hysid_service.schema import key
    try:
        status = client.request(key(structure, "status"))
    except ServiceError as exc:
        if exc.code == "not_found":  # the status query's only not_found: no config for the structure
            raise ServiceError(f"structure {structure!r} is not configured on the service at {client.endpoint}: "
                               f"configure it first (hysid configure {structure})", "not_found") from None
        raise
    pending = int(status.get("records", {}).get("pending", 0))
    if status.get("latest_estimate") is None:
        return None, pending
    try:
        return client.request(key(structure, "estimate")), pending
    except ServiceError as exc:
        if exc.code == "not_found":
            return None, pending
        raise


def cmd_watch(args: argparse.Namespace) -> int:
    """The structure's latest estimate first (asked for after subscribing, so that nothing published meanwhile
    is missed), then each estimate and alert as it is published; an estimate that comes both ways, or
    twice (a successor publishes what a dead instance committed), is shown once (by its id)."""
    import queue

    from hysid_service.schema import STRUCTURE
    s = args.structure
    if args.count is not None and args.count < 1:
        print("hysid: error: --count must be at least 1 (leave it out to watch until Ctrl-C)", file=sys.stderr)
        return 2
    pattern = "*" in s  # a key expression (e.g. "*"): every matching structure, live only
    if not pattern and not STRUCTURE.match(s):
        print(f"hysid: error: {s!r} is not a structure name (letters, digits, '_', '.', '-', starting with a "
              "letter or digit; at most 64)", file=sys.stderr)
        return 2
    arrived: queue.SimpleQueue = queue.SimpleQueue()  # filled on zenoh's threads, printed on this one
    shown: set[int] = set()  # ids of the estimates printed
    alerted: set[tuple] = set()  # (estimate id, kind, parameter, channel) of the alerts printed
    floor = -1  # estimates up to the latest one shown at the start are not shown again
    left = args.count

    def take(kind: str, payload: dict) -> bool:
        """Show what arrived unless it was shown already; whether it counts (a record's modes, published before its
        estimate, do not: --count counts estimates and alerts)."""
        if kind == "modal":
            _show(kind, payload)
            return False
        eid = payload.get("id") if kind == "estimate" else payload.get("estimate_id")
        if kind == "estimate":
            if eid is not None and (eid in shown or eid <= floor):
                return False
            shown.add(eid)
        else:
            tag = (eid, *_alert_key(payload))
            if eid is not None and (tag in alerted or eid < floor):
                return False
            alerted.add(tag)
        _show(kind, payload)
        return True

    with _client(args) as client:
        subs = client.watch(s, lambda kind, payload: arrived.put((kind, payload)), ("estimate", "alert", "modal"))
        try:
            if pattern:
                print(f"watching every structure matching {s!r} (no latest estimate is shown for a pattern): "
                      "waiting for estimates and alerts ...", file=sys.stderr, flush=True)
            else:
                latest, pending = _latest(client, s)
                records = f"{pending} record{'s' * (pending != 1)} pending" if pending else "no record pending"
                if latest is not None:
                    take("estimate", latest)
                    floor = latest["id"]
                    left = None if left is None else left - 1
                if left == 0 and pending:  # what was just sent may not be in it yet
                    print(f"({s} has {records}: estimate {floor} is the one before; --count 2 waits for the "
                          "next)", file=sys.stderr, flush=True)
                elif left is None or left > 0:
                    if latest is None:
                        print(f"no estimate of {s} yet ({records}): waiting for its first estimate ...",
                              file=sys.stderr, flush=True)
                    else:
                        print(f"waiting for the next estimate of {s} (latest: estimate {latest['id']} of record "
                              f"{latest.get('record_ids', ['?'])[-1]}; {records}) ...", file=sys.stderr, flush=True)
            while left is None or left > 0:
                try:  # timed: Ctrl-C caught on a zenoh thread acts here
                    kind, payload = arrived.get(timeout=0.2)
                except queue.Empty:
                    continue
                if take(kind, payload) and left is not None:
                    left -= 1
        except KeyboardInterrupt:
            pass
        finally:
            for sub in subs:
                sub.undeclare()
    return 0


def cmd_query(args: argparse.Namespace) -> int:
    from hysid_service.schema import PREFIX, STRUCTURES
    payload = None
    if args.payload:
        payload = Path(args.payload[1:]).read_bytes() if args.payload.startswith("@") else args.payload.encode()
    if not args.key.startswith(PREFIX + "/"):  # refused here: a service would just not answer for 10 s
        print(f"hysid: error: key {args.key!r} is not under {PREFIX}/: the service answers keys such as "
              f"{PREFIX}/<structure>/status, {PREFIX}/<structure>/estimate and {STRUCTURES}", file=sys.stderr)
        return 2
    with _client(args) as client:
        replies = client.get(args.key, payload)
    if not replies:
        print(f"hysid: error: no reply on {args.key} from {client.endpoint} within {args.timeout:g} s",
              file=sys.stderr)
        return 2
    code = 0
    for ok, data in replies:
        if args.out and ok:
            Path(args.out).write_bytes(data)
            print(f"wrote {args.out} ({len(data)} bytes)")
            continue
        try:
            text = json.dumps(json.loads(data), indent=2)
        except ValueError:
            text = data.decode(errors="replace")
        print(text if ok else f"error: {text}")
        code = code if ok else 2
    return code


def cmd_report(args: argparse.Namespace) -> int:
    from hysid_service.report import gather, parse_when, write_all, write_report
    if bool(args.structure) == args.all:
        print("hysid: error: name one STRUCTURE, or give --all", file=sys.stderr)
        return 2
    try:
        since, until = parse_when(args.since), parse_when(args.until)
    except ValueError as exc:
        print(f"hysid: error: --since/--until: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out or (args.structure and f"hysid-report-{args.structure}") or "hysid-report")
    with _client(args) as client:
        if args.all:
            page, rows = write_all(client, out, since, until, args.by)
            failed = [r for r in rows if r.error]
            print(f"wrote {page} ({len(rows)} structures)")
            for r in failed:
                print(f"hysid: error: {r.structure}: {r.error}", file=sys.stderr)
            return 2 if failed else 0
        snap = gather(client, args.structure, since, until)
    page = write_report(snap, out, args.by)
    n, r = len(snap.estimates), len(snap.records)
    print(f"wrote {page} ({page.stat().st_size} bytes; {n} estimate{'s' * (n != 1)}, {r} record{'s' * (r != 1)})")
    return 0


def add_commands(sub) -> None:
    """Add serve, db, configure, send, watch, query and report to the `hysid` subparsers `sub`."""
    from hysid_service.schema import DEFAULT_LISTEN, Limits
    from hysid_service.store import LEASE
    def zenoh_args(q: argparse.ArgumentParser) -> None:
        q.add_argument("--connect", default=DEFAULT_LISTEN, help=f"the service's endpoint (default {DEFAULT_LISTEN})")
        q.add_argument("--zenoh-config", help="a zenoh JSON5 config file (mode, endpoints, TLS, auth)")
        q.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for a reply")

    sv = sub.add_parser("serve", help="run the zenoh identification service")
    sv.add_argument("--listen", help="endpoint to listen on (default tcp/127.0.0.1:7447 without --zenoh-config)")
    sv.add_argument("--db", default="hysid-service.db",
                    help="the store: a SQLite file (default hysid-service.db), or postgresql://USER@HOST/DB shared by "
                         "any number of instances")
    sv.add_argument("--zenoh-config", help="a zenoh JSON5 config file (peer/client/router, endpoints, TLS, ACL)")
    sv.add_argument("--workers", type=int, default=1, help="identification worker processes (default 1)")
    sv.add_argument("--queue", type=int, default=64, help="most identification jobs waiting (default 64)")
    sv.add_argument("--structures", help=argparse.SUPPRESS)  # gone: refused with the reason
    sv.add_argument("--lease", type=float, default=LEASE,
                    help=f"seconds a worker's claim on a structure lasts unless renewed; a dead instance's buildings "
                         f"are taken over after it (default {LEASE:g})")
    for f in fields(Limits):
        shown = f"{f.default:g}" if isinstance(f.default, float) else str(f.default)
        sv.add_argument("--" + f.name.replace("_", "-"), type=type(f.default), default=f.default,
                        help=f"{f.metadata['help']} (default {shown})")
    sv.add_argument("--gap-timeout", type=float, default=10.0,
                    help="seconds after its last chunk that an incomplete streamed record is reported as a gap")
    sv.set_defaults(func=cmd_serve)

    db = sub.add_parser("db", help="the service's store").add_subparsers(dest="db_command", required=True)
    mg = db.add_parser("migrate", help="copy a store into another (SQLite <-> PostgreSQL), the target's schema "
                                       "made or brought up to date first; the target must hold no structure yet")
    mg.add_argument("source", help="the store to copy: a SQLite file or postgresql://...")
    mg.add_argument("target", help="the store to fill: a SQLite file or postgresql://...")
    mg.set_defaults(func=cmd_db_migrate)

    cf = sub.add_parser("configure", help="register or update a structure with the service")
    cf.add_argument("structure")
    cf.add_argument("--building", help="building TOML (initial guesses; default the paper's with each value up to "
                                       "30 %% off, the demo's guesses; m = [...] alone: the model is drawn from the "
                                       "first record)")
    cf.add_argument("--identify", help="parameters by FMU name (default: every k and c, and the Bouc-Wen "
                                       "parameters of the nonlinear stories)")
    cf.add_argument("--measured", help="measured channels (default a[1..N])")
    cf.add_argument("--bounds")
    cf.add_argument("--noise")
    cf.add_argument("--prior", help='as for hysid identify: 0.3 (the default), "k[1]=0.5,alpha[1]=+-0.05" or none')
    cf.add_argument("--forgetting", type=float, help="relative std of a random walk per record (default 0.001)")
    cf.add_argument("--alert-rate", dest="alert_rate", type=float,
                    help="false alarms per record of the stiffness-loss test (default 0.001)")
    cf.add_argument("--block", type=int, help="records fitted together before they are summarized (default 4)")
    cf.add_argument("--input", choices=["cubic", "linear"], help="ag between samples (default cubic)")
    cf.add_argument("--noise-model", dest="noise_model", choices=["white", "ar"],
                    help="noise of channels whose level is not given (default ar)")
    cf.add_argument("--amplitude-guard", dest="amplitude_guard", action=argparse.BooleanOptionalAction, default=None,
                    help="test each record's own estimates against the regression of the records before it on "
                         "their amplitude (default on; --no-amplitude-guard: the stacked fits' shifts, docs/method.md)")
    zenoh_args(cf)
    cf.set_defaults(func=_client_command(cmd_configure))

    se = sub.add_parser("send", help="send a record (acknowledged, retried) or stream it in chunks")
    se.add_argument("structure")
    se.add_argument("--record", help="CSV t,ag,<channels>, or an event folder of V2 files with --station (default: "
                                     "simulate one)")
    se.add_argument("--station", help="station file (TOML) that maps the event folder's channels to ag and a[i]")
    se.add_argument("--record-id", help="id of the record (default: structure and time)")
    se.add_argument("--building", help="building to simulate (default the paper's)")
    se.add_argument("--duration", type=float, default=4.0)
    se.add_argument("--noise", type=float, default=0.05, help="relative noise of a simulated record")
    se.add_argument("--seed", type=int, default=0)
    se.add_argument("--retries", type=int, default=5)
    se.add_argument("--stream", action="store_true", help="publish chunks from an advanced publisher")
    se.add_argument("--box", default="box", help="data box name (stream key hysid/<structure>/stream/<box>)")
    se.add_argument("--chunk", type=int, default=100, help="samples per chunk")
    se.add_argument("--covariate", dest="covariates", action=CovariateAction, metavar="NAME=VALUE",
                    help="a value measured with the record, in the box's units (e.g. temperature=12.5), regressed on "
                         "by the monitor; repeat it for several (log_pga and log_sa are computed from the record)")
    zenoh_args(se)
    se.set_defaults(func=_client_command(cmd_send))

    wa = sub.add_parser("watch", help="print a structure's latest estimate, then its estimates and alerts as they "
                                      "arrive")
    wa.add_argument("structure")
    wa.add_argument("--count", type=int,
                    help="stop after this many messages (estimates and alerts), the latest estimate shown first "
                         "counting as one: --count 1 prints the latest estimate, or waits for the first; without "
                         "it, watch until Ctrl-C")
    zenoh_args(wa)
    wa.set_defaults(func=_client_command(cmd_watch))

    qu = sub.add_parser("query", help="query a key, e.g. hysid/<structure>/status")
    qu.add_argument("key")
    qu.add_argument("--payload", help="JSON text, or @file")
    qu.add_argument("--out", help="write the reply bytes to this file (e.g. export/fmu)")
    zenoh_args(qu)
    qu.set_defaults(func=_client_command(cmd_query))

    rp = sub.add_parser("report", help="write a structure's history as a self-contained HTML page and PNG figures")
    rp.add_argument("structure", nargs="?", help="the structure (or --all)")
    rp.add_argument("--all", action="store_true", help="every structure the service serves, and an index page")
    rp.add_argument("--out", help="folder of index.html and the figures (default hysid-report-STRUCTURE, or "
                                  "hysid-report with --all)")
    rp.add_argument("--since", help="estimates from: epoch seconds, ISO 8601 (UTC unless an offset is given), or a "
                                    "span back from now: 90m, 24h, 7d, 2w")
    rp.add_argument("--until", help="estimates until (the same forms)")
    rp.add_argument("--by", choices=["time", "record"], default="time",
                    help="x axis of the histories: time (UTC, default) or record number in arrival order")
    zenoh_args(rp)
    rp.set_defaults(func=_client_command(cmd_report))
