"""Responses of the measured channels and their finite-difference sensitivities, on a pool of FMU workers."""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from hysid.building import PARAMETER_ARRAYS, Building
from hysid.records import GroundMotion
from hysid.simulator import SimulationError, Simulator

#: default relative finite-difference steps (of the scaled parameters, which are of order one):
#: forward differences balance truncation against the ~1e-15 round-off of the fixed-step response
#: at about sqrt(1e-15) ~ 3e-8, and the Bouc-Wen kinks make a larger step safer; central
#: differences balance at about (1e-15)^(1/3) ~ 1e-5
FD_STEPS = {"forward": 1e-6, "central": 1e-4}

_worker: dict = {}


def _init_worker(levels: int, fmi: int, fmu: str, channels: list[str], building: dict, names: list[str],
                 ag: np.ndarray, dt: float, t0: float) -> None:
    # each worker process loads its FMU once and keeps it for every column it is sent
    _worker["sim"] = Simulator(levels, fmi, fmu=fmu, outputs=channels)
    _worker["building"] = Building.from_dict(building)
    _worker["names"] = names
    _worker["record"] = GroundMotion(ag, dt, t0=t0)


def run_points(sim: Simulator, building: Building, names: list[str], record: GroundMotion,
               points: list[np.ndarray], hmax: float | None) -> list[np.ndarray | str]:
    """Responses at parameter vectors `points`; the FMU's reason in place of a response it refused."""
    out: list[np.ndarray | str] = []
    for values in points:
        try:
            b = building.with_values(dict(zip(names, map(float, values))))
            out.append(sim.run(b, record, hmax).values)
        except (SimulationError, ValueError) as exc:
            out.append(str(exc))
    return out


def _run_batch(batch: list[np.ndarray], hmax: float | None) -> list[np.ndarray | str]:
    w = _worker
    return run_points(w["sim"], w["building"], w["names"], w["record"], batch, hmax)


class ResponseModel:
    """The measured channels as a function of the identified parameters' values.

    Simulates in this process, and spreads batches (finite-difference columns) over `workers`
    processes that each load the FMU once. `simulations` counts every FMU run.
    """

    def __init__(self, building: Building, record: GroundMotion, channels: list[str], names: list[str],
                 workers: int = 1, fmi: int = 2, hmax: float | None = None, simulator: Simulator | None = None) -> None:
        self.building, self.record, self.channels, self.names = building, record, channels, names
        self.hmax = hmax
        # a simulator handed in (with these outputs) is reused and left open; else one is made here
        self._own_sim = simulator is None
        self.sim = simulator if simulator is not None else Simulator(building.levels, fmi, outputs=channels)
        self.simulations = 0
        self.workers = max(1, int(workers))
        self._pool: ProcessPoolExecutor | None = None
        if self.workers > 1:
            # spawn: safe beside the threads of a zenoh session, and the FMU is loaded anew per worker
            ctx = multiprocessing.get_context("spawn")
            self._pool = ProcessPoolExecutor(
                self.workers, mp_context=ctx, initializer=_init_worker,
                initargs=(building.levels, fmi, str(self.sim.fmu_path), channels,
                          {a: getattr(building, a).tolist() for a in PARAMETER_ARRAYS}, names,
                          record.ag, record.dt, record.t0))

    def simulate(self, values: np.ndarray) -> np.ndarray:
        """Channels (samples by row) for parameter values; SimulationError if the FMU refuses them."""
        self.simulations += 1
        b = self.building.with_values(dict(zip(self.names, map(float, values))))
        return self.sim.run(b, self.record, self.hmax).values

    def simulate_many(self, points: list[np.ndarray]) -> list[np.ndarray | str]:
        """Channels for several parameter vectors (in parallel when there are workers); an error
        message in place of a response the FMU refused."""
        self.simulations += len(points)
        if self._pool is None or len(points) < 2:
            return run_points(self.sim, self.building, self.names, self.record, points, self.hmax)
        chunks = np.array_split(np.arange(len(points)), self.workers)
        futures = [self._pool.submit(_run_batch, [points[i] for i in c], self.hmax) for c in chunks if c.size]
        return [y for f in futures for y in f.result()]

    def sensitivities(self, values: np.ndarray, base: np.ndarray, scale: np.ndarray, lo: np.ndarray,
                      hi: np.ndarray, method: str = "forward", rel_step: float | None = None) -> np.ndarray:
        """d channels / d scaled parameters, shape (samples*channels, parameters).

        The step of scaled parameter j is rel_step * max(|theta_j|, 1); a forward step that would
        leave the bounds goes backward instead; a central difference next to a bound falls back
        to a one-sided one.
        """
        if method not in FD_STEPS:
            raise ValueError(f"finite differences must be one of {list(FD_STEPS)}, not {method!r}")
        h_rel = FD_STEPS[method] if rel_step is None else rel_step
        theta = values / scale
        p = theta.size
        h = h_rel * np.maximum(np.abs(theta), 1.0)
        points, plan = [], []
        for j in range(p):
            up_ok, down_ok = theta[j] + h[j] <= hi[j], theta[j] - h[j] >= lo[j]
            if method == "central" and up_ok and down_ok:
                steps = (h[j], -h[j])
            else:
                steps = (h[j] if up_ok else -h[j],)
            for s in steps:
                t = theta.copy()
                t[j] += s
                points.append(t * scale)
            plan.append(steps)
        results = self.simulate_many(points)
        columns, k = [], 0
        for j, steps in enumerate(plan):
            ys = results[k:k + len(steps)]
            k += len(steps)
            for y in ys:
                if isinstance(y, str):
                    raise SimulationError(f"sensitivity to {self.names[j]}: {y}")
            if len(steps) == 2:
                col = (ys[0] - ys[1]) / (2 * steps[0])
            else:
                col = (ys[0] - base) / steps[0]
            columns.append(col.ravel())
        return np.column_stack(columns)

    def close(self) -> None:
        """Stop the workers and free the FMU."""
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None
        if self._own_sim:
            self.sim.close()

    def __enter__(self) -> ResponseModel:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def default_workers() -> int:
    """Worker processes for the sensitivities: the cores this process may use, at most 8."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:
        n = os.cpu_count() or 1
    return max(1, min(8, n))
