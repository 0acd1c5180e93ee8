"""Figures (matplotlib, PNG): responses, hysteresis loops, L-curves, parameter errors, and a structure's
history: estimates record by record (or in time), the change test's statistic, each record's modes."""

from __future__ import annotations

import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no screen is assumed
import matplotlib.dates as mdates  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker as mticker  # noqa: E402
import numpy as np  # noqa: E402

from hysid.building import Building, parameter_unit  # noqa: E402
from hysid.covariates import published_interval  # noqa: E402
from hysid.simulator import Response  # noqa: E402

#: resolution of every figure: enough to read a 6-point label, small enough to embed several in a page
DPI = 100
#: panels per row of a figure with one panel per parameter; a kind with more parameters wraps
MAX_COLUMNS = 6


def _save(fig, path: str | Path) -> Path:
    """Lay out, write as PNG and free a figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return Path(path)


def plot_channels(t, series: dict[str, dict[str, np.ndarray]], path: str | Path, title: str) -> Path:
    """Channels against time, one panel each; several labelled series overlaid (first one grey)."""
    names = list(next(iter(series.values())))
    fig, axes = plt.subplots(len(names), 1, sharex=True, figsize=(8, 1.6 * len(names) + 1), squeeze=False)
    styles = [dict(lw=0.6, color="0.5"), dict(lw=0.9, color="C3")] if len(series) > 1 else [dict(lw=0.8)]
    for ax, name in zip(axes[:, 0], names):
        for (label, data), style in zip(series.items(), styles):
            ax.plot(t, data[name], label=label or None, **style)
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    if len(series) > 1:
        axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(title)
    return _save(fig, path)


def plot_accelerations(response: Response, path: str | Path, title: str = "") -> Path:
    """Absolute floor accelerations a[i] [m/s2] against time, one panel per level, roof on top."""
    names = [n for n in response.names if n.startswith("a[")]
    return plot_channels(response.t, {"": {n: response[n] for n in reversed(names)}}, path,
                         title or "absolute floor accelerations [m/s2]")


def plot_hysteresis(responses: Response | dict[str, Response], building: Building, path: str | Path,
                    title: str = "") -> Path:
    """Restoring force fs[i] against story drift for each nonlinear story; a dict overlays labelled responses."""
    labelled = responses if isinstance(responses, dict) else {"": responses}
    stories = building.nonlinear_stories() or [0]
    fig, axes = plt.subplots(1, len(stories), figsize=(5 * len(stories), 4), squeeze=False)
    for ax, i in zip(axes[0], stories):
        for label, r in labelled.items():
            drift = r[f"x[{i + 1}]"] - (r[f"x[{i}]"] if i > 0 else 0.0)
            # the truth on top, dashed, so that an identified loop lying on it stays visible
            style = dict(color="k", ls="--", lw=0.7, zorder=3) if label.startswith("true") else dict(lw=0.9)
            ax.plot(drift * 1e3, r[f"fs[{i + 1}]"] / 1e3, label=label or None, **style)
        ax.set_xlabel(f"drift of story {i + 1} [mm]")
        ax.set_ylabel(f"fs[{i + 1}] [kN]")
        ax.grid(alpha=0.3)
        if len(labelled) > 1:
            ax.legend()
    fig.suptitle(title or "hysteresis")
    return _save(fig, path)


def plot_fit(t, measured: dict, fitted: dict, path: str | Path, title: str = "",
             noise: dict[str, tuple[float, np.ndarray]] | None = None) -> Path:
    """Measured against fitted response for each channel; with `noise` (per channel the noise model's
    innovation std and AR coefficients, empty for white) also the residual and its spectrum beside the
    noise model's: a residual whose spectrum stands above the noise's is a misfit, not noise."""
    if noise is None:
        return plot_channels(t, {"measured": measured, "identified model": fitted}, path,
                             title or "measured and fitted response")
    from scipy.signal import welch

    from hysid.noise import ar_spectrum
    names = list(measured)
    t = np.asarray(t)
    dt = float(t[1] - t[0])
    fig, axes = plt.subplots(len(names), 3, figsize=(13, 1.7 * len(names) + 1), squeeze=False,
                             gridspec_kw={"width_ratios": [3, 3, 2]})
    for row, name in zip(axes, names):
        resid = np.asarray(measured[name]) - np.asarray(fitted[name])
        row[0].plot(t, measured[name], lw=0.6, color="0.5", label="measured")
        row[0].plot(t, fitted[name], lw=0.9, color="C3", label="identified model")
        row[0].set_ylabel(name)
        row[1].plot(t, resid, lw=0.6, color="C0")
        row[1].set_ylabel(f"residual {name}")
        f, pxx = welch(resid, fs=1.0 / dt, nperseg=min(256, resid.size))
        sigma, phi = noise[name]
        row[2].semilogy(f[1:], pxx[1:], lw=0.9, color="C0", label="residual")
        row[2].semilogy(f[1:], ar_spectrum(np.asarray(phi, float), sigma, f[1:], dt), lw=0.9, color="k", ls="--",
                        label="noise model")
        for ax in row:
            ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[0, 2].legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    axes[-1, 2].set_xlabel("f [Hz]  (PSD, Welch)")
    fig.suptitle(title or "measured and fitted response, residual and its spectrum")
    return _save(fig, path)


def plot_lcurve(history: list, path: str | Path, title: str = "") -> Path:
    """The L-curves of the first and last iterations, the chosen lambda marked on each."""
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    picks = [history[0], history[-1]] if len(history) > 1 else history[:1]
    for h, color in zip(picks, ("C0", "C3")):
        c = h.lcurve
        ax.loglog(c["residual_norm"], c["solution_norm"], color=color, lw=1, label=f"iteration {h.iteration}")
        j = int(np.argmin(np.abs(np.log(c["lambda"]) - np.log(max(h.lam_rule, 1e-300)))))
        ax.loglog(c["residual_norm"][j], c["solution_norm"][j], "o", color=color,
                  label=f"lambda = {h.lam_rule:.2g}")
    ax.set_xlabel("residual norm |S d - r|")
    ax.set_ylabel("step norm |d|")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(title or "L-curve")
    return _save(fig, path)


def plot_errors(names: list[str], values, std, truth, path: str | Path, title: str = "") -> Path:
    """Relative error of each identified parameter with its 95 % interval, on a symmetric log scale."""
    values, std, truth = (np.asarray(a, float) for a in (values, std, truth))
    err = (values - truth) / np.abs(truth) * 100
    half = 1.96 * std / np.abs(truth) * 100
    fig, ax = plt.subplots(figsize=(max(6, 0.5 * len(names) + 2), 4))
    x = np.arange(len(names))
    ax.errorbar(x, err, yerr=np.where(np.isfinite(half), half, 0), fmt="o", capsize=3)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xticks(x, names, rotation=60)
    ax.set_ylabel("error [%] (95 % interval)")
    ax.grid(alpha=0.3)
    ax.set_title(title or "identified - true")
    return _save(fig, path)


#: parameter kinds, grouped as an engineer reads them
KINDS = {"stiffness": ("k",), "damping": ("c",), "Bouc-Wen": ("alpha", "beta", "gamma", "n", "A"), "mass": ("m",)}


def _titled(name: str) -> str:
    """A parameter's panel title: its name and unit (hysid.building.parameter_unit)."""
    unit = parameter_unit(name)
    return f"{name} [{unit}]" if unit else name


def _as_dict(estimate) -> dict:
    """An estimate as a result dict: IdentificationResult.to_dict() of a result, a dict as it is."""
    return estimate if isinstance(estimate, dict) else estimate.to_dict()


def _time_axis(x, dates: bool) -> np.ndarray:
    """The x values to plot: numbers, or epoch seconds as UTC dates."""
    x = np.asarray(x, float)
    return (x * 1e3).astype("datetime64[ms]") if dates else x


def _panels(groups: list[tuple[str, list[str]]], width: float = 2.6, height: float = 2.1):
    """A figure of one panel per name, each group on its own rows (at most MAX_COLUMNS a row); the axes by
    name, and the first axes of each group's first row with the group's label."""
    rows = [(label if k == 0 else "", names[k:k + MAX_COLUMNS]) for label, names in groups
            for k in range(0, len(names), MAX_COLUMNS)]
    cols = max(len(ns) for _, ns in rows)
    fig, axes = plt.subplots(len(rows), cols, figsize=(max(width * cols, 7.0), height * len(rows) + 0.9),
                             squeeze=False)
    by_name, firsts = {}, []
    for r, (label, ns) in enumerate(rows):
        for c in range(cols):
            if c >= len(ns):
                axes[r, c].axis("off")
            else:
                by_name[ns[c]] = axes[r, c]
        firsts.append((axes[r, 0], label))
    return fig, by_name, firsts


def _mark_alert(ax, x, alert: dict, y=None) -> None:
    """A red line at an alert, labelled with its statistic and threshold when it carries them."""
    ax.axvline(x, color="C3", lw=1)
    if alert.get("statistic") is not None and alert.get("threshold") is not None:
        ax.annotate(f"S {alert['statistic']:.1f} > h {alert['threshold']:.1f}", (x, 1.0 if y is None else y),
                    xycoords=("data", "axes fraction") if y is None else "data", xytext=(2, -2),
                    textcoords="offset points", ha="left", va="top", fontsize=6, color="C3",
                    bbox=dict(fc="white", ec="none", alpha=0.8, pad=0.5))


def plot_sequence(x, estimates: list, path: str | Path, truth: dict[str, float] | None = None,
                  alerts: list[dict] | None = None, xlabel: str = "record", title: str = "",
                  dates: bool = False) -> Path:
    """Each parameter's estimate +- 2 std against the record number (or time `x`), one panel per parameter,
    rows grouped by kind; prior-dominated estimates drawn hollow, the truth dashed, alerts as red lines
    labelled with their statistic and threshold.

    `estimates` are IdentificationResults or result dicts (IdentificationResult.to_dict() or the service's
    estimates): `parameters`, `std`, and optionally `prior_dominated` (a parameter an estimate lacks is not
    drawn there); `alerts` carry `parameter`, the `x` they were raised at and optionally `statistic` and
    `threshold`. With `dates`, x are seconds since the epoch, drawn as UTC dates.
    """
    estimates = [_as_dict(e) for e in estimates]
    x = _time_axis(x, dates)
    # every parameter any estimate has (a structure's config may have changed), missing values not drawn
    names = list(dict.fromkeys(n for e in estimates for n in e["parameters"]))
    groups = [(kind, [n for n in names if n.split("[")[0] in heads]) for kind, heads in KINDS.items()]
    fig, axes, firsts = _panels([(kind, ns) for kind, ns in groups if ns])
    for name, ax in axes.items():
        v = np.array([e["parameters"].get(name, np.nan) for e in estimates], float)
        s = np.array([e["std"].get(name) if e["std"].get(name) is not None else np.nan for e in estimates], float)
        weak = np.array([name in e.get("prior_dominated", []) for e in estimates])
        ax.fill_between(x, v - 2 * s, v + 2 * s, color="C0", alpha=0.2, lw=0)
        ax.plot(x, v, color="C0", lw=1)
        ax.plot(x[~weak], v[~weak], "o", color="C0", ms=3)
        ax.plot(x[weak], v[weak], "o", mfc="white", color="C0", ms=4, label="prior-dominated" if weak.any() else None)
        if truth and name in truth:
            ax.axhline(truth[name], color="k", ls="--", lw=0.7)
        for a in alerts or []:
            if a["parameter"] == name:
                _mark_alert(ax, _time_axis([a["x"]], dates)[0], a)
        ax.set_title(_titled(name), fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if weak.any():
            ax.legend(fontsize=6, loc="best")
    _label_axes(fig, axes.values(), firsts, xlabel, dates)
    fig.suptitle(title or "estimates +- 2 std")
    return _save(fig, path)


def _label_axes(fig, axes, firsts, xlabel: str, dates: bool) -> None:
    """Group labels on the left, one x label for the figure, dates as short UTC ticks."""
    for ax, label in firsts:
        if label:
            ax.set_ylabel(label, fontsize=9)
    fig.supxlabel(xlabel, fontsize=9)
    if not dates:  # records are counted: no tick between two of them
        for ax in axes:
            ax.xaxis.set_major_locator(mticker.MaxNLocator(integer=True))
    if dates:
        for ax in axes:
            locator = mdates.AutoDateLocator(minticks=2, maxticks=4)
            formatter = mdates.ConciseDateFormatter(locator)
            ax.xaxis.set_major_locator(locator)
            ax.xaxis.set_major_formatter(formatter)
            ax.xaxis.get_offset_text().set_fontsize(6)


def plot_cusum(x, estimates: list[dict], path: str | Path, alerts: list[dict] | None = None,
               xlabel: str = "record", title: str = "", dates: bool = False) -> Path:
    """The change test record by record: each watched parameter's CUSUM statistic S against its alarm
    threshold h (dashed), an alert as a red line with the statistic it reached (S restarts from 0 after it).

    `estimates` are dicts with `cusum` (name -> S) and `alert_threshold`, as the service's estimates;
    `alerts` as for plot_sequence. ValueError when no estimate carries a CUSUM.
    """
    x = _time_axis(x, dates)
    names = sorted({n for e in estimates for n in e.get("cusum") or {}},
                   key=lambda n: (n.split("[")[0], int(n.split("[")[1].rstrip("]")) if "[" in n else 0))
    if not names:
        raise ValueError("no estimate carries a CUSUM statistic (field cusum)")
    fig, axes, firsts = _panels([("CUSUM S", names)], height=1.9)
    h = np.array([e["alert_threshold"] if e.get("alert_threshold") is not None else np.nan for e in estimates], float)
    for name, ax in axes.items():
        s = np.array([(e.get("cusum") or {}).get(name, np.nan) for e in estimates], float)
        ax.plot(x, s, "o-", color="C0", lw=1, ms=2.5)
        ax.step(x, h, where="post", color="k", ls="--", lw=0.8, label="threshold h")
        for a in alerts or []:
            if a["parameter"] == name:
                xa = _time_axis([a["x"]], dates)[0]
                _mark_alert(ax, xa, a, a.get("statistic"))
                if a.get("statistic") is not None:
                    ax.plot([xa], [a["statistic"]], "o", color="C3", ms=4)
        ax.set_ylim(bottom=0)
        ax.set_title(name, fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    next(iter(axes.values())).legend(fontsize=6, loc="upper left")
    _label_axes(fig, axes.values(), firsts, xlabel, dates)
    fig.suptitle(title or "change test: CUSUM of the standardized innovations against its threshold")
    return _save(fig, path)


def plot_frequency_amplitude(estimate, path: str | Path, title: str = "") -> Path:
    """A record's moving-window first frequency against the window's peak ground acceleration, with the whole
    record's modes as lines: a structure that softens in strong shaking shows a falling curve."""
    fig, ax = plt.subplots(figsize=(6, 4))
    if estimate.windows:
        amp = np.array([w.amplitude for w in estimate.windows])
        f = np.array([w.frequency for w in estimate.windows])
        err = np.array([w.frequency_std for w in estimate.windows])
        ax.errorbar(amp, f, yerr=err, fmt="o", ms=4, capsize=2, label="moving windows")
    if estimate.modes:
        ax.axhline(estimate.modes[0].frequency, color="C3", lw=0.8, ls="--", label="whole record, mode 1")
    ax.set_xlabel("window's peak ground acceleration [m/s2]")
    ax.set_ylabel("first frequency [Hz]")
    ax.set_title(title or "first frequency against amplitude")
    ax.legend(fontsize=8)
    return _save(fig, path)


def first_frequency(estimate: dict) -> tuple[float, float]:
    """The lowest stable mode's frequency [Hz] and its spread across model orders of an estimate's `modal` (NaN:
    none)."""
    modes = (estimate.get("modal") or {}).get("modes") or []
    return (modes[0]["frequency"], modes[0].get("frequency_std") or 0.0) if modes else (np.nan, np.nan)


def plot_modal(x, estimates: list[dict], path: str | Path, xlabel: str = "record", title: str = "",
               dates: bool = False) -> Path:
    """Each record's first modal frequency (the linear modal estimate its estimate carries, bars +- its spread across
    orders; a record without a stable mode, or without a modal estimate, a grey x on the axis) above each story
    stiffness's estimate +- 2 std, on one x axis (the record's time, UTC dates with `dates`, or its number)."""
    x = _time_axis(x, dates)
    fig, (top, bottom) = plt.subplots(2, 1, sharex=True, figsize=(8.0, 5.2))
    f, spread = np.array([first_frequency(e) for e in estimates], float).T
    found = np.isfinite(f)
    top.errorbar(x[found], f[found], yerr=spread[found], fmt="o-", color="C0", ms=3.5, lw=1, capsize=2,
                 label="lowest stable mode of the record")
    if (~found).any():
        top.plot(x[~found], np.zeros((~found).sum()), "x", color="0.5", ms=5, clip_on=False,
                 transform=top.get_xaxis_transform(), label="no stable mode (or no modal estimate)")
    top.set_ylabel("lowest mode found [Hz]", fontsize=9)
    names = list(dict.fromkeys(n for e in estimates for n in e["parameters"] if n.startswith("k[")))
    for j, name in enumerate(names):
        v = np.array([e["parameters"].get(name, np.nan) for e in estimates], float)
        s = np.array([np.nan if (e.get("std") or {}).get(name) is None else e["std"][name] for e in estimates],
                     float)
        bottom.fill_between(x, v - 2 * s, v + 2 * s, color=f"C{j}", alpha=0.15, lw=0)
        bottom.plot(x, v, "o-", color=f"C{j}", ms=3, lw=1, label=name)
    bottom.set_ylabel("story stiffness k [N/m]", fontsize=9)
    for ax in (top, bottom):
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6, loc="best", ncol=2)
    _label_axes(fig, (top, bottom), [], xlabel, dates)
    fig.suptitle(title or "first modal frequency and story stiffnesses record by record")
    return _save(fig, path)


def plot_predictions(x, estimates: list[dict], path: str | Path, xlabel: str = "record", title: str = "",
                     dates: bool = False) -> Path:
    """Each watched stiffness record by record: above, the record's own estimate against its peak ground
    acceleration beside the prediction made before it (bars: its 95 % predictive interval, a t of the regression's
    dof where one stands, given the record's covariates: the regression band sampled at the records; the first
    MAX_COLUMNS stories); below, the innovation (the record's own estimate against its prediction, a N(0, 1) score)
    against the record's time or number, with +-2 marked.

    `estimates` are dicts with `predictions` (hysid.sequential.Update.predictions) and `covariates` (log_pga: ln of
    the peak ground acceleration in m/s2), as the service's estimates. ValueError when none carries a prediction.
    """
    x = _time_axis(x, dates)
    names = sorted({n for e in estimates for n in e.get("predictions") or {} if n.startswith("k[")},
                   key=lambda n: int(n.split("[")[1].rstrip("]")))
    if not names:
        raise ValueError("no estimate carries a prediction of a story stiffness (field predictions)")
    columns = min(len(names), MAX_COLUMNS)
    fig, axes = plt.subplots(2, columns, figsize=(max(2.6 * columns, 5.0), 4.6), squeeze=False)
    pga = np.array([np.exp((e.get("covariates") or {}).get("log_pga", np.nan)) / 9.80665 for e in estimates],
                   float)
    for c, name in enumerate(names[:columns]):
        rows = [(e.get("predictions") or {}).get(name) for e in estimates]
        have = np.array([r is not None for r in rows])
        value, std, own, own_std, u = (np.array([r[k] if r is not None else np.nan for r in rows], float)
                                       for k in ("value", "std", "own", "own_std", "innovation"))
        top, bottom = axes[0, c], axes[1, c]
        # the 95 % interval as the change test read it: a t of the regression's dof where one stands (a few
        # records' t is far wider than +- 2 std), else a normal
        lo, hi = (np.array(v, float) for v in zip(*[published_interval(r) for r in rows if r is not None]))
        top.errorbar(pga[have], value[have], yerr=[value[have] - lo, hi - value[have]], fmt="_", color="C7",
                     capsize=2, lw=1, label="prediction, 95 % interval")
        top.errorbar(pga[have], own[have], yerr=own_std[have], fmt="o", color="C0", ms=3, lw=0.8,
                     label="record's own +- 1 std")
        if np.isfinite(pga[have]).any():
            # log in the amplitude, labelled in plain numbers at 1, 2 and 5 (matplotlib's labels of the minor ticks
            # of less than a decade or two overlap in a panel this narrow)
            top.set_xscale("log")
            top.xaxis.set_major_locator(mticker.LogLocator(subs=(1.0, 2.0, 5.0)))
            top.xaxis.set_major_formatter(mticker.FuncFormatter(lambda v, _: f"{v:g}"))
            top.xaxis.set_minor_formatter(mticker.NullFormatter())
        top.set_title(name, fontsize=9)
        top.set_xlabel("peak ground acceleration [g]", fontsize=8)
        bottom.plot(x[have], u[have], "o-", color="C0", ms=3, lw=0.8)
        for level in (-2, 2):
            bottom.axhline(level, color="k", ls="--", lw=0.7)
        for ax in (top, bottom):
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("story stiffness k [N/m]", fontsize=9)
    axes[1, 0].set_ylabel("innovation [normal score]", fontsize=9)
    axes[0, 0].legend(fontsize=6, loc="best")
    _label_axes(fig, axes[1, :columns], [], xlabel, dates)  # the innovations' row: the record's time or number
    # wrapped to the figure's width: one or two stories' panels are narrower than a title
    fig.suptitle(textwrap.fill(title or "each record's own stiffness against its prediction, and the innovation",
                               int(12 * fig.get_figwidth())), fontsize=10)
    return _save(fig, path)
