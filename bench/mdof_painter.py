"""Independent reference: linear modal identification of the Painter Street Overpass (CESMD 89324), transverse,
with `mdof` (Chern, Perez et al., BRACE2 / STAIRlab; PyPI `mdof`), SRIM and OKID-ERA.

Not part of hysid and not run by its tests: mdof brings an environment of about 1 GB (opensees, sees, numba,
plotly, ...), so it lives in its own virtual environment, never in the system python:

    python3 -m venv /tmp/mdof-venv && /tmp/mdof-venv/bin/pip install mdof
    /tmp/mdof-venv/bin/python bench/mdof_painter.py            # from the repository root

It writes bench/data/mdof_painter.json (`--out` to write elsewhere) in about 40 s on 2 cores, the same numbers
on every run. Nothing of hysid is installed into that environment: the V2 files are read with hysid's own
reader (`hysid.strongmotion.read_event`, numpy only) by putting the repository root on sys.path, with
byte-code writing turned off so that the run leaves nothing in the work tree.

What is identified, per event (tests/data/cesmd/CE89324/, six events 1992-2022):

- input = channel 3 (base of the centre bent), output = channel 7 (girder / top of the column at the centre
  bent), transverse accelerations in m/s2, one input and one output;
- window: 30 s starting 1 s before the first arrival, the first sample where |ag| (channel 3) exceeds 5 % of
  its peak; cut at the record's start or end where the record is shorter (stated per event in the JSON);
- every record is brought to an identification step of 0.02 s by mdof's own `decimation` (1 for the 1992
  files at 0.02 s, 2 at 0.01 s, 4 at 0.005 s). mdof decimates by keeping every d-th sample, without an
  anti-alias filter: the records hold at most 0.1 % of their power above the new Nyquist frequency (25 Hz);
- SRIM: `mdof.sysid(u, y, dt=dt, method="srim", order=12, horizon=190, decimation=d)`, i.e. 12 states and a
  prediction horizon (block rows of the data matrices) of 190 steps = 3.8 s (order 12 and horizon 190 are the
  values of mdof's own CE89324 notebook, notebooks/06_MIMO_History.ipynb);
- OKID-ERA: `mdof.sysid(..., method="okid-era", order=12, m=101, horizon=50, nc=50, decimation=d)`: 101
  Markov parameters (2 s) from OKID, an ERA Hankel matrix of 50 block rows by 50 block columns (1 s each).
  Not the notebook's m = 500, horizon = nc = 190: with 1,470-1,500 samples per window, OKID's least squares
  would have 1,001 unknowns; at m = 101 it has 203;
- modes: `Realization.modes()` (= `mdof.modal.system_modes(realization, dt_identification)`), every mode in
  0.5-10 Hz with its frequency and damping ratio as mdof reports them, including those with negative damping
  (unstable eigenvalues, |lambda| > 1), flagged `stable: false`.

Added here, not by mdof (each is said in the JSON):

- which mode is dominant: among the stable modes in 0.5-10 Hz, the one whose own contribution to the
  predicted output (the realization in modal coordinates driven by the measured input) has the largest RMS;
  `rms_share` is that RMS over the RMS of the measured output;
- `explained`: 1 - SSE/SST of mdof's prediction (`Realization.stabilize().predict(u)`: unstable modes removed,
  zero initial state) against the measured output at the identification step;
- the dominant mode at every order 4-20 (step 2) and at other horizons / numbers of Markov parameters (order
  12): how much the answer depends on the choice;
- a Welch H1 transfer-function peak (scipy, 5.12 s segments) as a non-parametric cross-check of the frequency;
- `fir_check`: a least-squares FIR from input to output over -1..+1 s of lags, the share of its energy at
  negative lags (the output leading the input) and what it explains with and without them: how far one causal
  input (channel 3) can account for channel 7 at all;
- checks: a known single-degree-of-freedom oscillator (2.5 Hz, 5 %) driven by two of the recorded inputs
  through the same calls, and the Markov parameters of OKID against the exact ones (mdof 0.0.23's OKID omits
  one term of the recursion from observer to system Markov parameters; the same OKID with that term restored,
  followed by mdof's own ERA, is reported beside it).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import platform
import sys
import warnings
from importlib import metadata
from pathlib import Path

import numpy as np
from scipy import signal

sys.dont_write_bytecode = True  # importing hysid from the work tree must not leave __pycache__ in it
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import mdof  # noqa: E402
from mdof import markov, realize  # noqa: E402

from hysid.strongmotion import read_event  # noqa: E402

DATA = ROOT / "tests" / "data" / "cesmd" / "CE89324"
OUT = ROOT / "bench" / "data" / "mdof_painter.json"
G = 9.80665
INPUT, OUTPUT = 3, 7
WINDOW_S, PRE_S, ARRIVAL_SHARE = 30.0, 1.0, 0.05
DT_ID = 0.02
BAND_HZ = (0.5, 10.0)
ORDER = 12
METHODS = {
    "srim": {"method": "srim", "order": ORDER, "horizon": 190},
    "okid-era": {"method": "okid-era", "order": ORDER, "m": 101, "horizon": 50, "nc": 50},
}
ORDERS = list(range(4, 22, 2))
VARIANTS = {
    "srim": [{"horizon": h} for h in (50, 100, 190)],
    "okid-era": [{"m": m, "horizon": (m - 1) // 2, "nc": (m - 1) // 2} for m in (101, 201, 301)],
}
FIR_LAGS = 50  # +-1 s at the identification step
SYNTHETIC = {"freq_hz": 2.5, "damping": 0.05, "events": ["1992-04-25_petrolia", "2016-12-05_petrolia"]}


def window(folder: Path) -> dict:
    """The event's input and output on the window of the brief, at the record's own step."""
    chans = read_event(folder)
    dt = chans[INPUT].dt
    if chans[OUTPUT].dt != dt:
        raise ValueError(f"{folder.name}: channels {INPUT} and {OUTPUT} have different steps")
    n = min(chans[INPUT].accel.size, chans[OUTPUT].accel.size)
    ag, y = chans[INPUT].accel_si[:n], chans[OUTPUT].accel_si[:n]
    first = int(np.argmax(np.abs(ag) > ARRIVAL_SHARE * np.max(np.abs(ag))))
    i0 = max(0, first - round(PRE_S / dt))
    i1 = min(n, i0 + round(WINDOW_S / dt))
    return {"event": folder.name, "dt": dt, "u": ag[i0:i1], "y": y[i0:i1], "first": first * dt,
            "i0": i0, "i1": i1, "decimation": max(1, round(DT_ID / dt))}


def quiet(fn, *args, **kw):
    """mdof prints and warns on its own (numerical warnings of its validation metrics): keep the log readable."""
    with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*args, **kw)


def identify(ev: dict, options: dict):
    """mdof's realization of the event, at the identification step (mdof decimates)."""
    return quiet(mdof.sysid, ev["u"][None, :], ev["y"][None, :], dt=ev["dt"], decimation=ev["decimation"], **options)


def in_band(f: float) -> bool:
    return BAND_HZ[0] <= f <= BAND_HZ[1]


def modal_contributions(real, u: np.ndarray, y_rms: float) -> list[dict]:
    """Each complex mode's own contribution to the predicted output under the measured input (zero initial
    state), as RMS over the measured output's RMS; frequency and damping from the same eigenvalue."""
    A, B, C, _ = real
    lam, vec = np.linalg.eig(A)
    b = np.linalg.solve(vec, B)[:, 0]
    c = (C @ vec)[0]
    out = []
    for i, li in enumerate(lam):
        if li.imag <= 0:          # one of each conjugate pair; real eigenvalues are no oscillating mode
            continue
        s = np.log(li) / real.dt
        f, z = abs(s) / (2 * np.pi), -s.real / abs(s)
        stable = abs(li) < 1
        rms = None
        if stable:
            x = signal.lfilter([0.0, b[i]], [1.0, -li], u.astype(complex))
            rms = float(np.sqrt(np.mean((2 * np.real(c[i] * x)) ** 2)) / y_rms)
        out.append({"freq_hz": f, "damping": z, "stable": bool(stable), "rms_share": rms})
    return out


def dominant(real, u: np.ndarray, y_rms: float) -> dict | None:
    """The stable mode in the band with the largest output share, and the runner-up's share and frequency (a
    runner-up near the winner's share: no single dominant mode)."""
    cands = sorted((m for m in modal_contributions(real, u, y_rms) if m["stable"] and in_band(m["freq_hz"])),
                   key=lambda m: -m["rms_share"])
    if not cands:
        return None
    top = dict(cands[0])
    if len(cands) > 1:
        top["next"] = cands[1]
    return top


def explained(real, u: np.ndarray, y: np.ndarray) -> float:
    pred = quiet(lambda: real.stabilize().predict(u[None, :])[0])
    return float(1.0 - np.sum((y - pred) ** 2) / np.sum((y - y.mean()) ** 2))


def rounded(m: dict | None) -> dict | None:
    if m is None:
        return None
    out = {"freq_hz": round(float(m["freq_hz"]), 4), "damping": round(float(m["damping"]), 5)}
    if "stable" in m:
        out["stable"] = m["stable"]
    if m.get("rms_share") is not None:
        out["rms_share"] = round(m["rms_share"], 4)
    if "next" in m:
        out["next_freq_hz"] = round(float(m["next"]["freq_hz"]), 4)
        out["next_rms_share"] = round(m["next"]["rms_share"], 4)
    return out


def mdof_modes(real, u: np.ndarray, y_rms: float) -> list[dict]:
    """The modes in the band as mdof reports them (`Realization.modes()`), with this script's stability flag and
    output share matched by eigenvalue (frequency)."""
    reported = quiet(real.modes)
    contrib = modal_contributions(real, u, y_rms)
    rows = []
    for mode in sorted(reported.values(), key=lambda v: v["freq"]):
        f, z = float(np.real(mode["freq"])), float(np.real(mode["damp"]))
        if not in_band(f):
            continue
        match = min(contrib, key=lambda m: abs(m["freq_hz"] - f) + abs(m["damping"] - z)) if contrib else None
        row = {"freq_hz": f, "damping": z, "stable": bool(z > 0)}
        if match is not None and abs(match["freq_hz"] - f) < 1e-6 * max(f, 1.0):
            row["stable"], row["rms_share"] = match["stable"], match["rms_share"]
        rows.append(row)
    return [rounded(r) for r in rows]


def okid_restored(u: np.ndarray, y: np.ndarray, m: int) -> np.ndarray:
    """OKID as in mdof.markov.okid (observer Markov parameters by least squares over the same data matrix), with
    the system Markov parameters recovered by the complete recursion of Juang et al. (1993):
    Y_k = Ybar1_k + Ybar2_k D + sum_{i=1}^{k-1} Ybar2_i Y_{k-i}; mdof 0.0.23 sums to k-2 only."""
    q, nt = u.shape
    p = y.shape[0]
    V = np.zeros((m + 1, nt, q + p))
    for i in range(m + 1):
        V[i, nt - (nt - i):, :q] = u[:, :nt - i].T
        V[i, nt - (nt - i):, q:] = y[:, :nt - i].T
    V = V.transpose((1, 0, 2)).reshape((nt, (m + 1) * (p + q))).T
    V = np.delete(V, slice(q, q + p), axis=0)
    Ybar = y @ np.linalg.pinv(V, rcond=1e-15)
    D = Ybar[:, :q]
    Y1 = [Ybar[:, q + (q + p) * i: q + (q + p) * i + q] for i in range(m)]
    Y2 = [Ybar[:, q + (q + p) * i + q: q + (q + p) * (i + 1)] for i in range(m)]
    H = np.zeros((p, q, m + 1))
    H[:, :, 0] = D
    for k in range(1, m + 1):                    # H[k] = Y_k
        acc = Y1[k - 1] + Y2[k - 1] @ D
        for i in range(1, k):
            acc = acc + Y2[i - 1] @ H[:, :, k - i]
        H[:, :, k] = acc
    return H


def era_restored(ev: dict, options: dict):
    d = ev["decimation"]
    u, y = ev["u"][None, ::d], ev["y"][None, ::d]
    H = okid_restored(u, y, options["m"])
    A, B, C, D = quiet(realize.era, H, **{k: v for k, v in options.items() if k != "method"})
    return mdof.Realization(A, B, C, D, dt=ev["dt"] * d, provenance={"method": "okid(restored)-era"})


def tf_peak(u: np.ndarray, y: np.ndarray, dt: float) -> float:
    nper = round(5.12 / dt)
    f, pxy = signal.csd(u, y, fs=1 / dt, nperseg=nper)
    _, pxx = signal.welch(u, fs=1 / dt, nperseg=nper)
    band = (f >= BAND_HZ[0]) & (f <= BAND_HZ[1])
    return float(f[band][np.argmax(np.abs(pxy[band]) / pxx[band])])


def fir_causality(u: np.ndarray, y: np.ndarray, lags: int) -> dict:
    """A two-sided FIR y[k] = sum_{j=-L..L} h_j u[k-j] by least squares (L = `lags` steps): the share of its
    energy at negative lags (the output leading the input) and how much of the output it and its causal half
    (j >= 0 only) explain. A large negative-lag share says the one input is not the whole input."""
    n = u.size
    X = np.array([u[lags - j: n - lags - j] for j in range(-lags, lags + 1)]).T
    Y = y[lags: n - lags]
    sst = np.sum((Y - Y.mean()) ** 2)
    h, *_ = np.linalg.lstsq(X, Y, rcond=None)
    hc, *_ = np.linalg.lstsq(X[:, lags:], Y, rcond=None)
    return {"negative_lag_energy_share": round(float(np.sum(h[:lags] ** 2) / np.sum(h ** 2)), 3),
            "explained_two_sided": round(float(1 - np.sum((Y - X @ h) ** 2) / sst), 3),
            "explained_causal": round(float(1 - np.sum((Y - X[:, lags:] @ hc) ** 2) / sst), 3)}


def event_result(ev: dict) -> dict:
    d, dt = ev["decimation"], ev["dt"]
    u, y = ev["u"][::d], ev["y"][::d]
    y_rms = float(np.sqrt(np.mean(y ** 2)))
    out = {"event": ev["event"], "dt_record_s": dt, "decimation": d, "dt_identification_s": round(dt * d, 6),
           "first_arrival_s": round(ev["first"], 4),
           "window_s": [round(ev["i0"] * dt, 4), round((ev["i1"] - 1) * dt, 4)],
           "window_samples_record": ev["i1"] - ev["i0"], "samples_identified": int(u.size),
           "input_peak_g": round(float(np.max(np.abs(ev["u"]))) / G, 4),
           "output_peak_g": round(float(np.max(np.abs(ev["y"]))) / G, 4),
           "tf_h1_peak_hz": round(tf_peak(u, y, dt * d), 3),
           "fir_check": {"lags_s": round(FIR_LAGS * dt * d, 3), **fir_causality(u, y, FIR_LAGS)}}
    for name, options in METHODS.items():
        real = identify(ev, options)
        res = {"parameters": options, "modes": mdof_modes(real, u, y_rms),
               "dominant": rounded(dominant(real, u, y_rms)), "explained": round(explained(real, u, y), 4)}
        res["order_sweep"] = [{"order": n,
                               "dominant": rounded(dominant(identify(ev, {**options, "order": n}), u, y_rms))}
                              for n in ORDERS]
        res["parameter_sweep"] = [{**var, "order": ORDER,
                                   "dominant": rounded(dominant(identify(ev, {**options, **var}), u, y_rms))}
                                  for var in VARIANTS[name]]
        out[name] = res
        dom = res["dominant"]
        print(f"  {name:8s} dominant {dom['freq_hz'] if dom else '-'} Hz, {dom['damping'] if dom else '-'}; "
              f"explained {res['explained']}", flush=True)
    real = era_restored(ev, METHODS["okid-era"])
    out["okid-era_restored_recursion"] = {"modes": mdof_modes(real, u, y_rms),
                                          "dominant": rounded(dominant(real, u, y_rms)),
                                          "explained": round(explained(real, u, y), 4)}
    return out


def summary(e: dict) -> dict:
    """One row per event: each method's dominant mode at the chosen parameters and the range of the dominant
    frequency over the order sweep."""
    row = {"event": e["event"], "input_peak_g": e["input_peak_g"], "tf_h1_peak_hz": e["tf_h1_peak_hz"]}
    for name in (*METHODS, "okid-era_restored_recursion"):
        d = e[name]["dominant"]
        cell = {k: d[k] for k in ("freq_hz", "damping", "rms_share", "next_freq_hz", "next_rms_share") if k in d} \
            if d else None
        if cell is not None and "order_sweep" in e[name]:
            fs = [o["dominant"]["freq_hz"] for o in e[name]["order_sweep"] if o["dominant"]]
            cell["order_sweep_freq_hz"] = [min(fs), max(fs)]
            cell["orders_without_dominant"] = sum(o["dominant"] is None for o in e[name]["order_sweep"])
        if cell is not None:
            cell["explained"] = e[name]["explained"]
        row[name] = cell
    return row


def sdof_response(u: np.ndarray, dt: float, f: float, z: float) -> np.ndarray:
    """Absolute acceleration of a linear oscillator (f Hz, damping z) on ground acceleration u: exact for an
    input held over each step."""
    w = 2 * np.pi * f
    sys_c = signal.StateSpace([[0.0, 1.0], [-w * w, -2 * z * w]], [[0.0], [-1.0]], [[-w * w, -2 * z * w]], [[0.0]])
    return signal.dlsim(sys_c.to_discrete(dt, method="zoh"), u)[1][:, 0]


def checks() -> dict:
    f0, z0 = SYNTHETIC["freq_hz"], SYNTHETIC["damping"]
    rows = []
    for name in SYNTHETIC["events"]:
        ev = window(DATA / name)
        ev["y"] = sdof_response(ev["u"], ev["dt"], f0, z0)
        d = ev["decimation"]
        u, y = ev["u"][::d], ev["y"][::d]
        y_rms = float(np.sqrt(np.mean(y ** 2)))
        row = {"input_event": name, "decimation": d}
        for method, options in METHODS.items():
            real = identify(ev, options)
            row[method] = {"dominant": rounded(dominant(real, u, y_rms)), "explained": round(explained(real, u, y), 4)}
        real = era_restored(ev, METHODS["okid-era"])
        row["okid-era_restored_recursion"] = {"dominant": rounded(dominant(real, u, y_rms)),
                                              "explained": round(explained(real, u, y), 4)}
        rows.append(row)
    # OKID's Markov parameters against the exact ones of the discrete oscillator (record step 0.02 s, no decimation)
    ev = window(DATA / SYNTHETIC["events"][0])
    dt, u = ev["dt"], ev["u"]
    w = 2 * np.pi * f0
    sys_d = signal.StateSpace([[0.0, 1.0], [-w * w, -2 * z0 * w]], [[0.0], [-1.0]], [[-w * w, -2 * z0 * w]],
                              [[0.0]]).to_discrete(dt, method="zoh")
    y = signal.dlsim(sys_d, u)[1][:, 0]
    m = METHODS["okid-era"]["m"]
    exact = np.array([sys_d.D[0, 0]] + [(sys_d.C @ np.linalg.matrix_power(sys_d.A, k - 1) @ sys_d.B)[0, 0]
                                        for k in range(1, m + 1)])
    mine = okid_restored(u[None, :], y[None, :], m)[0, 0]
    theirs = quiet(markov.okid, u[None, :], y[None, :], m=m)[0, 0]
    scale = float(np.max(np.abs(exact)))
    return {
        "synthetic_oscillator": {"freq_hz": f0, "damping": z0, "note": "absolute acceleration of a linear "
                                 "oscillator driven by the event's channel-3 window, noise-free, same calls and "
                                 "parameters as the events", "runs": rows},
        "okid_markov_parameters": {
            "note": "first Markov parameters Y_0..Y_6 of the same oscillator at 0.02 s (exact: C A^(k-1) B); "
                    "mdof.markov.okid 0.0.23 recovers Y_k with the sum over i < k-1 instead of i < k (the term "
                    "Ybar2_{k-1} Y_1 is left out); 'restored' adds it",
            "m": m, "exact": [round(float(v), 5) for v in exact[:7]],
            "mdof": [round(float(v), 5) for v in theirs[:7]],
            "restored": [round(float(v), 5) for v in mine[:7]],
            "max_error_over_peak_mdof": round(float(np.max(np.abs(theirs - exact)) / scale), 5),
            "max_error_over_peak_restored": round(float(np.max(np.abs(mine - exact)) / scale), 8)},
    }


def versions() -> dict:
    out = {"python": platform.python_version()}
    for pkg in ("mdof", "numpy", "scipy"):
        out[pkg] = metadata.version(pkg)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    events = []
    for folder in sorted(p for p in DATA.iterdir() if p.is_dir()):
        print(folder.name, flush=True)
        events.append(event_result(window(folder)))
    result = {
        "what": "Linear modal identification of the Painter Street Overpass (CESMD 89324), transverse, input "
                "channel 3 (base of the centre bent), output channel 7 (girder / top of column at the centre "
                "bent), with mdof's SRIM and OKID-ERA; an independent reference for hysid (bench/real_records.py)",
        "generated_by": "bench/mdof_painter.py",
        "commands": {"environment": "python3 -m venv /tmp/mdof-venv && /tmp/mdof-venv/bin/pip install mdof",
                     "run": "/tmp/mdof-venv/bin/python bench/mdof_painter.py"},
        "versions": versions(),
        "data": {"folder": "tests/data/cesmd/CE89324", "reader": "hysid.strongmotion.read_event (V2 acceleration "
                 "block, header units to m/s2)", "input_channel": INPUT, "output_channel": OUTPUT},
        "window": f"{WINDOW_S:g} s from {PRE_S:g} s before the first sample where |channel {INPUT}| exceeds "
                  f"{ARRIVAL_SHARE:.0%} of its peak, cut at the record's ends",
        "parameters": {"dt_identification_s": DT_ID, "decimation": "mdof's (every d-th sample, no anti-alias "
                       "filter), d = round(0.02 / dt)", "band_hz": list(BAND_HZ), "methods": METHODS,
                       "order_sweep": ORDERS, "parameter_sweep": VARIANTS},
        "definitions": {
            "modes": "every mode of Realization.modes() in the band, frequency [Hz] and damping ratio as mdof reports "
                     "them; stable = |eigenvalue| < 1 (negative damping otherwise)",
            "rms_share": "RMS of the mode's own contribution to the predicted output under the measured input "
                         "(zero initial state) over the RMS of the measured output (this script, not mdof)",
            "dominant": "the stable mode in the band with the largest rms_share (this script, not mdof)",
            "explained": "1 - SSE/SST of Realization.stabilize().predict(input) against the measured output",
            "tf_h1_peak_hz": "frequency of the largest |Pxy|/Pxx in the band, Welch, 5.12 s segments (scipy)",
            "fir_check": "least-squares FIR from input to output over +-1 s of lags (this script): share of its "
                         "energy at negative lags, and the output share explained by it and by its causal half",
            "okid-era_restored_recursion": "OKID with the full observer-to-system Markov recursion, then mdof's "
                                           "realize.era with the same parameters (not mdof's own result)"},
        "summary": [summary(e) for e in events],
        "events": events,
        "checks": checks(),
        "caveats": [
            "One input, one output: the deck is driven at the abutments too (channels 17, 20), so channel 3 is "
            "not the whole input; fir_check and 'explained' say how much of channel 7 a causal linear model of "
            "channel 3 can give.",
            "Frequencies and above all damping ratios depend on the model order and the horizon: see order_sweep, "
            "parameter_sweep, and next_rms_share (a runner-up close to the dominant mode's share: the response is "
            "spread over several lightly damped modes of the model rather than one).",
            "The damping ratios are those of a linear time-invariant fit to a softening, amplitude-dependent "
            "response over 30 s; near-zero values come with a comb of closely spaced modes and are not a "
            "measured damping of the bridge.",
            "mdof 0.0.23's OKID leaves out one term of the observer-to-system Markov recursion "
            "(checks.okid_markov_parameters); its OKID-ERA results and their 'explained' are reported as mdof "
            "gives them, and beside them the same steps with the term restored.",
            "mdof decimates by dropping samples (no anti-alias filter); the records' power above 25 Hz is at most "
            "0.1 % of the total."],
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
