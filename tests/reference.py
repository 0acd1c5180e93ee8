"""An independent model of the same equations for the tests: scipy DOP853, ag linear between samples.

Written from ../shared/DESIGN.md without using hysid's code, so that agreement means something.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp


def story_rates(p: dict, x: np.ndarray, v: np.ndarray, z: np.ndarray):
    """Drift, drift rate, story force f, restoring force fs and dz/dt of every story."""
    d = np.diff(np.concatenate([[0.0], x]))
    dd = np.diff(np.concatenate([[0.0], v]))
    az = np.abs(z)
    dz = p["A"] * dd - p["beta"] * np.abs(dd) * az ** (p["n"] - 1) * z - p["gamma"] * dd * az ** p["n"]
    fs = p["alpha"] * p["k"] * d + (1 - p["alpha"]) * p["k"] * z
    f = p["c"] * dd + fs
    return d, dd, f, fs, dz


def reference_response(p: dict, ag: np.ndarray, dt: float, rtol: float = 1e-10, atol: float = 1e-13) -> dict:
    """Integrate interval by interval (restarting at each sample, where ag has a kink)."""
    N = len(p["m"])
    m = np.asarray(p["m"], float)

    def rhs(t, y, ag0, rate):
        x, v, z = y[:N], y[N:2 * N], y[2 * N:]
        _, _, f, _, dz = story_rates(p, x, v, z)
        f_above = np.concatenate([f[1:], [0.0]])
        return np.concatenate([v, (f_above - f) / m - (ag0 + rate * t), dz])

    y = np.zeros(3 * N)
    states = [y]
    for k in range(ag.size - 1):
        rate = (ag[k + 1] - ag[k]) / dt
        sol = solve_ivp(rhs, (0.0, dt), y, method="DOP853", rtol=rtol, atol=atol, args=(ag[k], rate))
        y = sol.y[:, -1]
        states.append(y)
    Y = np.array(states)
    x, v, z = Y[:, :N], Y[:, N:2 * N], Y[:, 2 * N:]
    a = np.empty_like(x)
    fs = np.empty_like(x)
    for j in range(Y.shape[0]):
        _, _, f, fs[j], _ = story_rates(p, x[j], v[j], z[j])
        a[j] = (np.concatenate([f[1:], [0.0]]) - f) / m
    return {"x": x, "v": v, "z": z, "a": a, "fs": fs}


def relative_rms(a: np.ndarray, b: np.ndarray) -> float:
    """RMS of a - b relative to the RMS of b."""
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))
