"""An independent integrator of the building's equations: scipy DOP853 on DESIGN.md's equations, written
without the FMU's code, with ag reconstructed between samples as the FMU does (the not-a-knot cubic
spline), linearly, or by any continuous function of time; optionally with linear forces that the model
does not have (the departures of hysid.departures) and outputs on a grid finer than the record's.

The tests check the FMU against it (tests/reference.py re-exports it), so agreement means something.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline


@dataclass(frozen=True)
class LinearForces:
    """Forces on the levels that the model does not have, `stiffness @ x + damping @ v` (N by N matrices on
    the displacements and velocities relative to the ground), resisting the motion like the story forces."""

    stiffness: np.ndarray
    damping: np.ndarray

    def __call__(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        return self.stiffness @ x + self.damping @ v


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
                       input: str = "cubic", extra: LinearForces | None = None, oversample: int = 1) -> dict:
    """Integrate interval by interval (restarting at each sample, where the input's derivatives jump).

    `p` holds the FMU's parameter arrays by name (m, k, c, alpha, beta, gamma, n, A). The samples `ag`
    (from t = 0, every `dt`) are joined by scipy's not-a-knot cubic spline (`input="cubic"`) or by
    straight lines (`"linear"`); `agfun(t)` replaces them by a continuous input (the samples then only
    fix the output times). With `kinks` the integration also stops and restarts where a yielding
    story's drift rate or z changes sign, so that every piece is smooth. `extra` adds linear forces
    the model lacks (the absolute accelerations include them). Returns the arrays x, v, z, a
    (absolute acceleration) and fs, one row per output time: every `dt / oversample` from 0 to the
    last sample (DOP853's dense output between the samples).
    """
    N = len(p["m"])
    m = np.asarray(p["m"], float)
    if agfun is None and input == "cubic":
        agfun = CubicSpline(dt * np.arange(ag.size), ag, bc_type="not-a-knot")
    elif agfun is None and input != "linear":
        raise ValueError(f"input must be 'cubic' or 'linear', not {input!r}")
    if not (isinstance(oversample, int) and oversample >= 1):
        raise ValueError(f"oversample must be a whole number >= 1, not {oversample!r}")

    def level_forces(x, v, z):
        """The net force on each level from the stories (and the extra forces), and fs."""
        _, _, f, fs, dz = story_rates(p, x, v, z)
        net = np.concatenate([f[1:], [0.0]]) - f
        return (net if extra is None else net - extra(x, v)), fs, dz

    def rhs(t, y, t0, ag0, rate):
        x, v, z = y[:N], y[N:2 * N], y[2 * N:]
        net, _, dz = level_forces(x, v, z)
        ground = agfun(t) if agfun is not None else ag0 + rate * (t - t0)
        return np.concatenate([v, net / m - ground, dz])

    events = _kink_events(p, N) if kinks else []
    for e in events:
        e.direction = 0.0
    y = np.zeros(3 * N)
    states = [y]
    h = dt / oversample
    for k in range(ag.size - 1):
        rate = (ag[k + 1] - ag[k]) / dt
        t0, t_end = k * dt, (k + 1) * dt
        # the interval's output times before its end (its end is the state the loop arrives at)
        inner = list(t0 + h * np.arange(1, oversample))
        t, idle = t0, set()
        while True:
            active = [e for j, e in enumerate(events) if j not in idle]
            sol = solve_ivp(rhs, (t, t_end), y, method="DOP853", rtol=rtol, atol=atol, args=(t0, ag[k], rate),
                            events=active or None, dense_output=bool(inner))
            y = sol.y[:, -1]
            while inner and inner[0] <= sol.t[-1]:
                states.append(sol.sol(inner.pop(0)))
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
        net, fs[j], _ = level_forces(x[j], v[j], z[j])
        a[j] = net / m
    return {"x": x, "v": v, "z": z, "a": a, "fs": fs}


def relative_rms(a: np.ndarray, b: np.ndarray) -> float:
    """RMS of a - b relative to the RMS of b."""
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))
