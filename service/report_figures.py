"""The report's figure of each record's modal first frequency beside the story stiffnesses, drawn as hysid.figures
draws a structure's history (its time axis, labels and file)."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from hysid.figures import _label_axes, _save, _time_axis


def first_frequency(estimate: dict) -> tuple[float, float]:
    """The first mode's frequency [Hz] and its spread across model orders of an estimate's `modal` (NaN: none)."""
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
