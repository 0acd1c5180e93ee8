"""Real earthquake records of an instrumented structure: the Painter Street Overpass (CESMD 89324, Rio Dell),
transverse, six events 1992-2022 (tests/data/cesmd/CE89324/, original CSMIP V2 files).

The deck on its centre bent responds in the transverse direction roughly as one story over the base of the
bent: ground = channel 3 (base of the centre bent), response = channel 7 (girder / top of column at the centre
bent). Accelerations alone fix k/m and c/m, not the mass: the structure is identified per unit mass (m = 1 kg,
k in N/m per kg = omega^2). Each event is fitted on 20 s around its peak (5 s before, 15 after), from the
frequency where the girder-to-ground transfer function (Welch, H1) peaks between 1.5 and 8 Hz, with:

- "linear": k and c alone (alpha = 1);
- "bouc-wen": k, c, alpha, beta, gamma, n (one Bouc-Wen story), started from the linear fit;
- "bouc-wen, mean ground": the same with the ground input the mean of the centre bent's base and the two
  abutments' ground channels (17, 20): the deck is driven at three supports, not one.

Then the events (with the mean ground input) are folded in time order through hysid.sequential.Monitor with
the service's defaults, from the first event's start: for each event the monitor's 95 % predictive interval
of k (its posterior before the event, the record-to-record variability learnt from the events before, the
event's own variance) against the event's own fit; beside it the amplitude guard's published prediction of the
event's own k (the estimate's `predictions`, a t on the events before it, docs/method.md), each scored by its log
predictive density of the event's own fit, its coverage and its mean 95 % width.

Last (with --service DIR), the same events go through a real service in time order (`hysid serve` on a
temporary SQLite database, the events sent as a data box would, 20 s each) and `hysid report` writes the
structure's history to DIR (docs/figures/painter/ holds this version's).

With --loo, only the mean-ground fits, then each event's own k predicted from the other events' (leave one event
out): the random-effects prediction (DerSimonian-Laird, with a Knapp-Hartung t) against the covariates'
(hysid.covariates.fit on log PGA and on log Sa at the other events' median first period, the slope prior of
hysid.sequential.SLOPE_PRIOR_LOG, Knapp-Hartung t): log predictive density, 95 % interval width, coverage.

usage: python bench/real_records.py [--json out.json] [--service DIR] [--loo]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
from scipy import signal, stats

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from hysid import Building, GroundMotion, Options, Problem, identify  # noqa: E402
from hysid.covariates import published_interval  # noqa: E402
from hysid.records import G  # noqa: E402
from hysid.sequential import Monitor, MonitorSettings  # noqa: E402
from hysid.strongmotion import read_event  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "cesmd" / "CE89324"
GROUND, GIRDER, ABUTMENT_GROUNDS = 3, 7, (17, 20)
#: the initial guesses per unit mass: 3 Hz, 5 % damping, a Bouc-Wen story yielding at a few centimetres
START = Building(m=[1.0], k=[(2 * math.pi * 3.0) ** 2], c=[2 * 0.05 * 2 * math.pi * 3.0], alpha=[0.5],
                 beta=[50.0], gamma=[50.0], n=[1.5], A=[1.0])
BOUC_WEN = ["k[1]", "c[1]", "alpha[1]", "beta[1]", "gamma[1]", "n[1]"]
LINEAR = ["k[1]", "c[1]"]
PRIOR = 0.5


def event(folder: Path, mean_ground: bool = False) -> tuple[GroundMotion, dict[str, np.ndarray], dict]:
    """The event's 20 s around the girder's peak: ground and girder accelerations [m/s2], and what it was."""
    chans = read_event(folder)
    n = min(c.accel.size for c in chans.values())
    dt = chans[GROUND].dt
    ground = chans[GROUND].accel_si[:n]
    if mean_ground:
        ground = np.mean([chans[c].accel_si[:n] for c in (GROUND, *ABUTMENT_GROUNDS)], axis=0)
    girder = chans[GIRDER].accel_si[:n]
    t_peak = chans[GIRDER].peak_time
    i0 = max(0, int(round((t_peak - 5.0) / dt)))
    i1 = min(n, i0 + int(round(20.0 / dt)) + 1)
    info = {"event": folder.name, "dt": dt, "window": [i0 * dt, (i1 - 1) * dt],
            "pga_g": float(np.max(np.abs(chans[GROUND].accel_si[i0:i1])) / G),
            "peak_girder_g": float(np.max(np.abs(girder[i0:i1])) / G)}
    return GroundMotion(ground[i0:i1], dt, folder.name), {"a[1]": girder[i0:i1]}, info


def transfer_peak(record: GroundMotion, data: dict) -> float:
    """The frequency [Hz] between 1.5 and 8 Hz where the girder-to-ground transfer function H1 = Pxy / Pxx peaks."""
    fs = 1.0 / record.dt
    f, pxy = signal.csd(record.ag, data["a[1]"], fs=fs, nperseg=min(512, record.ag.size))
    _, pxx = signal.welch(record.ag, fs=fs, nperseg=min(512, record.ag.size))
    band = (f >= 1.5) & (f <= 8.0)
    return float(f[band][np.argmax(np.abs(pxy[band]) / pxx[band])])


def start_for(names: list[str], record: GroundMotion, data: dict) -> Building:
    """The initial guesses: the transfer function's peak frequency, 5 % damping, a story yielding at centimetres."""
    w = 2 * math.pi * transfer_peak(record, data)
    b = START.with_values({"k[1]": w * w, "c[1]": 2 * 0.05 * w})
    return b if "alpha[1]" in names else b.with_values({"alpha[1]": 1.0})


def fit(record: GroundMotion, data: dict, names: list[str]) -> dict:
    """One event's fit; the Bouc-Wen story starts from the linear fit's stiffness and damping (the linear
    model's basin is wide, the hysteretic one's narrow)."""
    start = start_for(LINEAR, record, data)
    linear = identify(Problem.create(start, record, data, LINEAR, prior=PRIOR), Options(workers=2))
    if names == LINEAR:
        res = linear
    else:
        start = START.with_values(linear.parameters)
        res = identify(Problem.create(start, record, data, names, prior=PRIOR), Options(workers=2))
    p = res.parameters
    out = {"status": res.status.name.lower(), "explained": res.model_error.channels[0].explained,
           "runs": res.simulations, "f0_hz": math.sqrt(p["k[1]"]) / (2 * math.pi),
           "k": p["k[1]"], "k_std": float(res.std[0]), "summary": res.model_error.summary()}
    if "alpha[1]" in p:
        out.update(alpha=p["alpha[1]"], f_yielded_hz=math.sqrt(p["alpha[1]"] * p["k[1]"]) / (2 * math.pi),
                   yield_mm=1e3 * (1.0 / max(p["beta[1]"] + p["gamma[1]"], 1e-12)) ** (1 / p["n[1]"]),
                   n=p["n[1]"])
    return out


def monitored(events: list[tuple], own_k: list[float]) -> list[dict]:
    """The events in time order through the monitor: each event's own fit (`own_k`, alone, with the mean ground
    input) against the monitor's predictive interval before it."""
    first = identify(Problem.create(start_for(LINEAR, *events[0][:2]), *events[0][:2], LINEAR, prior=PRIOR),
                     Options(workers=2))
    monitor = Monitor(START.with_values(first.parameters), BOUC_WEN,
                      MonitorSettings(prior=PRIOR, options=Options(workers=2)))
    rows = []
    for (record, data, info), k_own in zip(events, own_k):
        post = monitor.posterior
        pred = post.predictive_std() if post is not None else None
        up = monitor.add(info["event"], record, data)
        row = {"event": info["event"], "pga_g": info["pga_g"], "folded": up.folded,
               "status": up.result.status.name.lower() if up.result else None,
               "alarms": [a.parameter for a in up.alarms], "error": up.error}
        if pred is not None:
            j = BOUC_WEN.index("k[1]")
            half = 1.959964 * pred["k[1]"]
            row.update(k_fit=k_own, k_predicted=float(post.mean[j]), k_half_width=half,
                       inside=bool(abs(k_own - post.mean[j]) <= half), learning=up.learning,
                       variability=up.variability.get("k[1]", 0.0),
                       k_log_density=float(stats.norm.logpdf(k_own, post.mean[j], pred["k[1]"])))
        guard = up.predictions.get("k[1]")
        if guard is not None:  # the amplitude guard's prediction of the event's own k, published before it folds
            lo, hi = published_interval(guard)
            law = stats.norm(guard["value"], guard["std"]) if guard["dof"] is None else \
                stats.t(guard["dof"], guard["value"], guard["std"])
            row["guard"] = {"value": guard["value"], "std": guard["std"], "dof": guard["dof"],
                            "half_width": (hi - lo) / 2,
                            "own": guard["own"], "inside": bool(lo <= k_own <= hi),
                            "log_density": float(law.logpdf(k_own)), "own_inside": bool(lo <= guard["own"] <= hi),
                            "covariates": sorted(guard["covariates"])}
        rows.append(row)
    return rows


def scored(rows: list[dict]) -> dict[str, dict]:
    """The events' log predictive density of their own k, coverage and mean 95 % width, for the posterior's
    predictive (a normal about the posterior mean) and for the amplitude guard's prediction (a t), on the events
    where both predict."""
    both = [r for r in rows if "inside" in r and "guard" in r]
    out = {}
    for label, get in (("posterior", lambda r: (r["k_log_density"], r["inside"], r["k_half_width"])),
                       ("guard", lambda r: (r["guard"]["log_density"], r["guard"]["inside"],
                                            r["guard"]["half_width"]))):
        got = [get(r) for r in both]
        out[label] = {"events": len(got), "log_density": float(sum(g[0] for g in got)),
                      "inside": int(sum(g[1] for g in got)), "mean_width": float(np.mean([2 * g[2] for g in got]))
                      if got else math.nan}
    return out


def leave_one_out(events: list[tuple], fits: list[dict]) -> dict:
    """Each event's own k (its mean-ground fit, its std) predicted from the other events' alone (their median k sets
    the first period of log Sa and the slope prior's scale): the random-effects mean and variability with a
    Knapp-Hartung t (no covariate) against the regression on each input-side covariate."""
    from scipy import stats

    from hysid.covariates import fit as regress
    from hysid.covariates import input_covariates
    from hysid.sequential import SLOPE_PRIOR_LOG
    k = np.array([f["k"] for f in fits])
    v = np.array([f["k_std"] for f in fits]) ** 2
    out = {"events": [info["event"] for _, _, info in events], "models": {}}
    for model in ("none", "log_pga", "log_sa"):
        rows = []
        for j in range(len(k)):
            others = [i for i in range(len(k)) if i != j]
            scale = float(np.median(k[others]))
            period = 2 * math.pi / math.sqrt(scale)
            x = [input_covariates(rec.ag, rec.dt, period) for rec, _, _ in events]
            if model == "none":
                p = regress(k[others], v[others]).predict(variance=float(v[j]))
            else:
                col = np.array([[x[i][model]] for i in others])
                reg = regress(k[others], v[others], col, SLOPE_PRIOR_LOG * scale, [model])
                p = reg.predict({model: x[j][model]}, variance=float(v[j]))
            lo, hi = p.interval(0.95)
            z = (k[j] - p.mean) / p.predictive_std
            rows.append({"event": events[j][2]["event"], "k": float(k[j]), "predicted": p.mean, "period_s": period,
                         "std": p.predictive_std, "dof": p.dof, "inside": bool(lo <= k[j] <= hi), "width": hi - lo,
                         "log_density": float(stats.t.logpdf(z, p.dof) - math.log(p.predictive_std))})
        out["models"][model] = {"rows": rows, "coverage": float(np.mean([r["inside"] for r in rows])),
                                "mean_width": float(np.mean([r["width"] for r in rows])),
                                "log_predictive_density": float(np.sum([r["log_density"] for r in rows]))}
    return out


def through_the_service(events: list[tuple], start: Building, out: Path) -> None:
    """The events through `hysid serve` in time order, then `hysid report` of the structure into `out`."""
    import tempfile

    from service_load import start_service, stop

    from hysid_service.client import Client, record_from_arrays
    with tempfile.TemporaryDirectory() as d:
        proc, endpoint = start_service(Path(d) / "s.db", 1, 16)
        try:
            with Client(endpoint, timeout=30.0) as c:
                c.configure("painter", {"building": start.to_dict(), "identify": BOUC_WEN, "measured": ["a[1]"],
                                        "prior": PRIOR})
                for record, data, info in events:
                    payload = record_from_arrays(info["event"], record.dt, record.ag, data)
                    got = threading.Event()
                    subs = c.watch("painter", lambda kind, e, rid=info["event"], got=got:
                                   rid in e.get("record_ids", ()) and got.set())
                    c.send("painter", payload)
                    got.wait(600)
                    for sub in subs:
                        sub.undeclare()
                    est = c.request("hysid/painter/estimate")
                    print(f"  {info['event']:34s} estimate {est['id']}: {est['status_name']}, k[1] "
                          f"{est['parameters']['k[1]']:.4g} +- {est['std']['k[1]']:.3g}, alerts "
                          f"{[a['parameter'] for a in est['alerts']] or '-'}")
            subprocess.run([sys.executable, "-m", "hysid.cli", "report", "painter", "--out", str(out), "--by", "record",
                            "--connect", endpoint], check=True)
        finally:
            stop(proc)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json")
    ap.add_argument("--service", help="also fold the events through a real service and write its report here")
    ap.add_argument("--loo", action="store_true", help="the mean-ground fits and the leave-one-event-out predictions "
                                                       "alone")
    args = ap.parse_args()
    print(f"# real records bench, {platform.node()} ({platform.machine()}), python {platform.python_version()}; "
          f"CESMD 89324 transverse, ground ch {GROUND}, girder ch {GIRDER}, per unit mass, prior {PRIOR:g}")
    folders = sorted(p for p in DATA.iterdir() if p.is_dir())
    if args.loo:
        mean = [event(f, mean_ground=True) for f in folders]
        fits = [fit(rec, data, BOUC_WEN) for rec, data, _ in mean]
        loo = leave_one_out(mean, fits)
        print("each event's own k [N/m per kg] from the other five (log Sa at their median first period):")
        for model, m in loo["models"].items():
            print(f"  {model:8s}: log predictive density {m['log_predictive_density']:.2f}, coverage "
                  f"{m['coverage']:.2f}, mean 95 % width {m['mean_width']:.0f}; " + ", ".join(
                      f"{r['event'][:4]} {r['k']:.0f} vs {r['predicted']:.0f} +- {r['std']:.0f}"
                      f"{'' if r['inside'] else ' OUT'}" for r in m["rows"]))
        if args.json:
            Path(args.json).write_text(json.dumps({"fits": fits, "loo": loo}, indent=1))
        return 0
    events = [event(f) for f in folders]
    out = {"fits": [], "monitor": None}
    for (record, data, info), folder in zip(events, folders):
        t0 = time.perf_counter()
        row = dict(info, linear=fit(record, data, LINEAR), bouc_wen=fit(record, data, BOUC_WEN))
        r2, d2, _ = event(folder, mean_ground=True)
        row["bouc_wen_mean_ground"] = fit(r2, d2, BOUC_WEN)
        out["fits"].append(row)
        lin, bw, mg = row["linear"], row["bouc_wen"], row["bouc_wen_mean_ground"]
        print(f"\n{info['event']}: PGA {info['pga_g']:.3f} g, girder peak {info['peak_girder_g']:.3f} g, window "
              f"{info['window'][0]:.1f}-{info['window'][1]:.1f} s ({time.perf_counter() - t0:.0f} s)")
        print(f"  linear     : {lin['status']:9s} explains {100 * lin['explained']:5.1f} %, f {lin['f0_hz']:.2f} Hz")
        for label, r in (("bouc-wen   ", bw), ("mean ground", mg)):
            print(f"  {label}: {r['status']:9s} explains {100 * r['explained']:5.1f} %, f0 {r['f0_hz']:.2f} Hz "
                  f"(+- {100 * r['k_std'] / r['k'] / 2:.1f} %), yielded {r['f_yielded_hz']:.2f} Hz, alpha "
                  f"{r['alpha']:.2f}, yield {r['yield_mm']:.3g} mm, n {r['n']:.2f}; {r['runs']} runs")
    out["monitor"] = monitored([event(f, mean_ground=True) for f in folders],
                               [r["bouc_wen_mean_ground"]["k"] for r in out["fits"]])
    print("\nfolded in time order (monitor, service defaults, mean ground input): predictive 95 % interval of k[1] "
          "against each event's own fit")
    for row in out["monitor"]:
        pred = (f"k fit {row['k_fit']:.4g}, predicted {row['k_predicted']:.4g} +- {row['k_half_width']:.3g}: "
                f"{'inside' if row['inside'] else 'OUTSIDE'}") if "inside" in row else "first event: no prediction"
        print(f"  {row['event']:34s} {row['status'] or '-':9s} folded {row['folded']}, alarms {row['alarms'] or '-'}; "
              f"{pred}")
    for label, test in (("strong (PGA >= 0.1 g)", lambda g: g >= 0.1), ("weak (PGA < 0.1 g)", lambda g: g < 0.1)):
        rows = [r for r in out["monitor"] if "inside" in r and test(r["pga_g"])]
        if rows:
            print(f"  {label}: {sum(r['inside'] for r in rows)} of {len(rows)} events inside the predictive interval")
    print("the amplitude guard's published prediction of each event's own k (the estimate's predictions.k[1]):")
    for row in out["monitor"]:
        g = row.get("guard")
        if g is not None:
            dof = "normal" if g["dof"] is None else f"t of {g['dof']:.3g} dof"
            print(f"  {row['event']:34s} k fit {row['k_fit']:.4g} (the monitor's own reading {g['own']:.4g}), "
                  f"predicted {g['value']:.4g} +- {g['half_width']:.3g} ({dof}, covariates "
                  f"{', '.join(g['covariates']) or 'none'}): {'inside' if g['inside'] else 'OUTSIDE'}")
    out["scores"] = scored(out["monitor"])
    for label, sc in out["scores"].items():
        print(f"  {label:9s}: log predictive density {sc['log_density']:.2f} over {sc['events']} events, "
              f"{sc['inside']} of {sc['events']} inside, mean 95 % width {sc['mean_width']:.4g} N/m per kg")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    if args.service:
        print(f"\nthrough the service (hysid serve, SQLite), mean ground input; report in {args.service}")
        mean = [event(f, mean_ground=True) for f in folders]
        first = identify(Problem.create(start_for(LINEAR, *mean[0][:2]), *mean[0][:2], LINEAR, prior=PRIOR),
                         Options(workers=2))
        through_the_service(mean, START.with_values(first.parameters), Path(args.service))
    return 0


if __name__ == "__main__":
    sys.exit(main())
