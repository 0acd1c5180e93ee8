"""An independent model of the same equations for the tests: scipy DOP853, with ag reconstructed between
samples by scipy's not-a-knot cubic spline (hysid's default), linearly, or any continuous function of time.

Written from ../shared/DESIGN.md without using hysid's code, so that agreement means something.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline


def story_rates(p: dict, x: np.ndarray, v: np.ndarray, z: np.ndarray):
    """Drift, drift rate, story force f, restoring force fs and dz/dt of every story."""
    d = np.diff(np.concatenate([[0.0], x]))
    dd = np.diff(np.concatenate([[0.0], v]))
    az = np.abs(z)
    dz = p["A"] * dd - p["beta"] * np.abs(dd) * az ** (p["n"] - 1) * z - p["gamma"] * dd * az ** p["n"]
    fs = p["alpha"] * p["k"] * d + (1 - p["alpha"]) * p["k"] * z
    f = p["c"] * dd + fs
    return d, dd, f, fs, dz


def _kink_events(p: dict, N: int) -> list:
    """Event functions for the zeros of each yielding story's drift rate and z (where |.| kinks the law)."""
    events = []
    for i in range(N):
        if p["alpha"][i] < 1 and (p["beta"][i] != 0 or p["gamma"][i] != 0):
            def rate(t, y, *args, i=i):
                return y[N + i] - (y[N + i - 1] if i > 0 else 0.0)

            def hysteretic(t, y, *args, i=i):
                return y[2 * N + i]
            events += [rate, hysteretic]
    for e in events:
        e.terminal = True
    return events


def reference_response(p: dict, ag: np.ndarray, dt: float, rtol: float = 1e-10, atol: float = 1e-13,
                       agfun: Callable[[float], float] | None = None, kinks: bool = False,
                       input: str = "cubic") -> dict:
    """Integrate interval by interval (restarting at each sample, where the input's derivatives jump).

    The samples `ag` (from t = 0, every `dt`) are joined by scipy's not-a-knot cubic spline
    (`input="cubic"`) or by straight lines (`"linear"`); `agfun(t)` replaces them by a continuous
    input (the samples then only fix the output times). With `kinks` the integration also stops and
    restarts where a yielding story's drift rate or z changes sign, so that every piece is smooth.
    """
    N = len(p["m"])
    m = np.asarray(p["m"], float)
    if agfun is None and input == "cubic":
        agfun = CubicSpline(dt * np.arange(ag.size), ag, bc_type="not-a-knot")
    elif agfun is None and input != "linear":
        raise ValueError(f"input must be 'cubic' or 'linear', not {input!r}")

    def rhs(t, y, t0, ag0, rate):
        x, v, z = y[:N], y[N:2 * N], y[2 * N:]
        _, _, f, _, dz = story_rates(p, x, v, z)
        f_above = np.concatenate([f[1:], [0.0]])
        ground = agfun(t) if agfun is not None else ag0 + rate * (t - t0)
        return np.concatenate([v, (f_above - f) / m - ground, dz])

    events = _kink_events(p, N) if kinks else []
    for e in events:
        e.direction = 0.0
    y = np.zeros(3 * N)
    states = [y]
    for k in range(ag.size - 1):
        rate = (ag[k + 1] - ag[k]) / dt
        t0, t_end = k * dt, (k + 1) * dt
        t, idle = t0, set()
        while True:
            active = [e for j, e in enumerate(events) if j not in idle]
            sol = solve_ivp(rhs, (t, t_end), y, method="DOP853", rtol=rtol, atol=atol, args=(t0, ag[k], rate),
                            events=active or None)
            y = sol.y[:, -1]
            if sol.status != 1:
                break
            t = float(sol.t[-1])
            for e, te in zip(active, sol.t_events):
                if not te.size:
                    continue
                # the side the indicator moves to: only leaving it counts as its next crossing (the
                # restart may sit a hair before the zero); at rest it has no side until the next sample
                side = np.sign(e(t, y + 1e-6 * dt * rhs(t, y, t0, ag[k], rate)) - e(t, y))
                e.direction = -side
                if side == 0:
                    idle.add(events.index(e))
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
