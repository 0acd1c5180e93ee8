"""Figures (matplotlib, PNG): floor accelerations and hysteresis loops."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no screen is assumed
import matplotlib.pyplot as plt  # noqa: E402

from hysid.building import Building  # noqa: E402
from hysid.simulator import Response  # noqa: E402


def plot_accelerations(response: Response, path: str | Path, title: str = "") -> Path:
    """Absolute floor accelerations a[i] against time, one panel per level, roof on top."""
    names = [n for n in response.names if n.startswith("a[")]
    fig, axes = plt.subplots(len(names), 1, sharex=True, figsize=(8, 1.6 * len(names) + 1), squeeze=False)
    for ax, name in zip(axes[:, 0], reversed(names)):
        ax.plot(response.t, response[name], lw=0.8)
        ax.set_ylabel(f"{name}\n[m/s²]")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(title or "absolute floor accelerations")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_hysteresis(responses: Response | dict[str, Response], building: Building, path: str | Path,
                    title: str = "") -> Path:
    """Restoring force fs[i] against story drift for each nonlinear story; a dict overlays labelled responses."""
    labelled = responses if isinstance(responses, dict) else {"": responses}
    stories = building.nonlinear_stories() or [0]
    fig, axes = plt.subplots(1, len(stories), figsize=(5 * len(stories), 4), squeeze=False)
    for ax, i in zip(axes[0], stories):
        for label, r in labelled.items():
            drift = r[f"x[{i + 1}]"] - (r[f"x[{i}]"] if i > 0 else 0.0)
            ax.plot(drift * 1e3, r[f"fs[{i + 1}]"] / 1e3, lw=0.8, label=label or None)
        ax.set_xlabel(f"drift of story {i + 1} [mm]")
        ax.set_ylabel(f"fs[{i + 1}] [kN]")
        ax.grid(alpha=0.3)
        if len(labelled) > 1:
            ax.legend()
    fig.suptitle(title or "hysteresis")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)
