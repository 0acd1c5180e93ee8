"""Figures (matplotlib, PNG): responses, hysteresis loops, L-curves, parameter errors."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no screen is assumed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hysid.building import Building  # noqa: E402
from hysid.simulator import Response  # noqa: E402


def _save(fig, path: str | Path) -> Path:
    """Lay out, write as PNG and free a figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=120)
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


def plot_fit(t, measured: dict, fitted: dict, path: str | Path, title: str = "") -> Path:
    """Measured against fitted response for each channel."""
    return plot_channels(t, {"measured": measured, "identified model": fitted}, path,
                         title or "measured and fitted response")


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


def plot_sequence(x, estimates: list[dict], path: str | Path, truth: dict[str, float] | None = None,
                  alerts: list[dict] | None = None, xlabel: str = "record", title: str = "") -> Path:
    """Each parameter's estimate +- 2 std against the record number (or time `x`), one panel per parameter,
    rows grouped by kind; prior-dominated estimates drawn hollow, the truth dashed, alerts as red lines.

    `estimates` are result dicts (IdentificationResult.to_dict() or the service's estimates): `parameters`,
    `std`, and optionally `prior_dominated`; `alerts` carry `parameter` and the `x` they were raised at.
    """
    x = np.asarray(x, float)
    names = list(estimates[0]["parameters"])
    rows = [(kind, [n for n in names if n.split("[")[0] in heads]) for kind, heads in KINDS.items()]
    rows = [(kind, ns) for kind, ns in rows if ns]
    cols = max(len(ns) for _, ns in rows)
    fig, axes = plt.subplots(len(rows), cols, figsize=(2.6 * cols, 2.1 * len(rows) + 0.6), squeeze=False)
    for r, (kind, ns) in enumerate(rows):
        for c in range(cols):
            ax = axes[r, c]
            if c >= len(ns):
                ax.axis("off")
                continue
            name = ns[c]
            v = np.array([e["parameters"][name] for e in estimates], float)
            s = np.array([e["std"].get(name) if e["std"].get(name) is not None else np.nan for e in estimates], float)
            weak = np.array([name in e.get("prior_dominated", []) for e in estimates])
            ax.fill_between(x, v - 2 * s, v + 2 * s, color="C0", alpha=0.2, lw=0)
            ax.plot(x, v, color="C0", lw=1)
            ax.plot(x[~weak], v[~weak], "o", color="C0", ms=3)
            ax.plot(x[weak], v[weak], "o", mfc="white", color="C0", ms=4,
                    label="prior-dominated" if weak.any() else None)
            if truth and name in truth:
                ax.axhline(truth[name], color="k", ls="--", lw=0.7)
            for a in alerts or []:
                if a["parameter"] == name:
                    ax.axvline(a["x"], color="C3", lw=1)
            ax.set_title(name, fontsize=9)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
            if c == 0:
                ax.set_ylabel(kind, fontsize=9)
            if r == len(rows) - 1:
                ax.set_xlabel(xlabel, fontsize=8)
            if weak.any():
                ax.legend(fontsize=6, loc="best")
    fig.suptitle(title or "estimates +- 2 std")
    return _save(fig, path)
