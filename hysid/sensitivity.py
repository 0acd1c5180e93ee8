"""Responses of a problem's measured channels and their finite-difference sensitivities, on FMU threads."""

from __future__ import annotations

import os
import queue
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from hysid.building import PARAMETER_ARRAYS, Building, parse_name
from hysid.problem import Experiment, Problem
from hysid.simulator import SimulationError, Simulator

#: default relative finite-difference steps (of the scaled parameters, which are of order one):
#: forward differences balance truncation against the ~1e-15 round-off of the fixed-step response
#: at about sqrt(1e-15) ~ 3e-8, and the Bouc-Wen kinks make a larger step safer; central
#: differences balance at about (1e-15)^(1/3) ~ 1e-5
FD_STEPS = {"forward": 1e-6, "central": 1e-4}

#: what a response is for the loop: the computed channels of each record (samples by row)
Responses = list[np.ndarray]


class ResponseModel:
    """The measured channels of a problem's records as a function of the identified parameters' values.

    Built from the Problem it serves (records, channels, identified names and the building's other
    values), so that the two cannot disagree; `check(problem)` tells whether it serves another one.
    Runs go to `workers` FMU instances, one per thread: the simulator's record loop is one foreign
    call, during which ctypes releases the GIL, so the threads run in parallel with nothing to
    spawn, pickle or copy. `simulations` counts every FMU run (one per record). Outputs are collected
    for the union of the records' channels; the other outputs are not read.
    """

    def __init__(self, problem: Problem, workers: int = 1, fmi: int = 2, hmax: float | None = None,
                 simulator: Simulator | None = None, input: str | None = None) -> None:
        self._setup(problem, hmax, input)
        self.workers = max(1, int(workers))
        self._own: list[Simulator] = []
        self._parent: ResponseModel | None = None
        self._count = 0
        sims = []
        if simulator is not None:
            if simulator.levels != self.building.levels or not set(self.outputs) <= set(simulator.outputs):
                raise ValueError(f"the simulator handed in collects {simulator.outputs} of {simulator.levels} "
                                 f"levels; this problem needs {self.outputs} of {self.building.levels}")
            sims.append(simulator)  # reused and left open
        try:
            while len(sims) < self.workers:
                sim = Simulator(self.building.levels, fmi, outputs=self.outputs)
                self._own.append(sim)
                sims.append(sim)
        except Exception:
            self.close()
            raise
        self._sims = sims
        self._free: queue.SimpleQueue[Simulator] = queue.SimpleQueue()
        for sim in sims:
            self._free.put(sim)
        self._pool = ThreadPoolExecutor(self.workers, thread_name_prefix="hysid-fmu") if self.workers > 1 else None

    def _setup(self, problem: Problem, hmax: float | None, input: str | None) -> None:
        self.building: Building = problem.building
        self.experiments: list[Experiment] = list(problem.experiments)
        self.names = list(problem.identify)
        self.hmax = hmax
        self._run_kw = {} if input is None else {"input": input}
        self.outputs = list(dict.fromkeys(c for e in self.experiments for c in e.channels))
        self._cols = [[self.outputs.index(c) for c in e.channels] for e in self.experiments]
        levels = self.building.levels
        self._base = self.building.vector()
        self._where = np.array([PARAMETER_ARRAYS.index(a) * levels + i
                                for a, i in (parse_name(n, levels, PARAMETER_ARRAYS) for n in self.names)], int)

    def view(self, problem: Problem) -> ResponseModel:
        """A model of another problem on the same FMU instances and threads (e.g. the first seconds of the
        records), counting its runs here; it must measure a subset of this model's outputs."""
        root = self._parent or self
        other = object.__new__(ResponseModel)
        other._setup(problem, self.hmax, self._run_kw.get("input"))
        if not set(other.outputs) <= set(root.outputs):
            raise ValueError(f"a view can compute {root.outputs}, not {other.outputs}")
        other._cols = [[root.outputs.index(c) for c in e.channels] for e in other.experiments]
        other.workers, other._own, other._parent, other._count = root.workers, [], root, 0
        other._sims, other._free, other._pool = root._sims, root._free, root._pool
        return other

    @property
    def simulations(self) -> int:
        """FMU runs so far (one per record), those of its views included."""
        return (self._parent or self)._count

    def _add_runs(self, n: int) -> None:
        (self._parent or self)._count += n

    def check(self, problem: Problem) -> None:
        """Raise ValueError unless this model computes `problem`'s responses (records, channels, names, and
        the values of the parameters it does not identify)."""
        if list(problem.identify) != self.names:
            raise ValueError(f"the response model identifies {self.names}, the problem {problem.identify}")
        if len(problem.experiments) != len(self.experiments):
            raise ValueError(f"the response model has {len(self.experiments)} records, the problem "
                             f"{len(problem.experiments)}")
        for i, (a, b) in enumerate(zip(self.experiments, problem.experiments)):
            if a.channels != b.channels:
                raise ValueError(f"record {i + 1}: the response model computes {a.channels}, the problem "
                                 f"measures {b.channels}")
            if a.record is not b.record and not (a.record.dt == b.record.dt and a.record.t0 == b.record.t0 and
                                                 np.array_equal(a.record.ag, b.record.ag)):
                raise ValueError(f"record {i + 1}: the response model was built for another ground motion")
        mine, theirs = self.building.parameters(), problem.building.parameters()
        fixed = [n for n in mine if n not in self.names and mine[n] != theirs[n]]
        if fixed:
            raise ValueError(f"the response model was built for other values of {', '.join(fixed[:4])} "
                             "(parameters that are not identified)")

    # ---- runs ----
    def _run(self, parameters: np.ndarray, e: int) -> np.ndarray:
        sim = self._free.get()
        try:
            return sim.run_parameters(parameters, self.experiments[e].record, self.hmax,
                                      **self._run_kw).values[:, self._cols[e]]
        finally:
            self._free.put(sim)

    def _parameters(self, values: np.ndarray) -> np.ndarray:
        # the building's parameter vector with the identified ones replaced; the FMU checks their domains
        # (and refuses with the reason), so no Building is made per run
        vec = self._base.copy()
        vec[self._where] = values
        return vec

    def simulate(self, values: np.ndarray) -> Responses:
        """Channels of every record for parameter values; SimulationError if the FMU refuses them."""
        out = self.simulate_many([values])[0]
        if isinstance(out, str):
            raise SimulationError(out)
        return out

    def simulate_many(self, points: list[np.ndarray]) -> list[Responses | str]:
        """Channels of every record for several parameter vectors, all runs spread over the threads; an
        error message in place of a point the FMU refused."""
        n_exp = len(self.experiments)
        self._add_runs(len(points) * n_exp)

        def task(j: int, e: int) -> np.ndarray | str:
            try:
                return self._run(self._parameters(np.asarray(points[j], float)), e)
            except (SimulationError, ValueError) as exc:
                return str(exc)

        jobs = [(j, e) for j in range(len(points)) for e in range(n_exp)]
        if self._pool is None or len(jobs) < 2:
            flat = [task(j, e) for j, e in jobs]
        else:
            flat = list(self._pool.map(lambda je: task(*je), jobs))
        out: list[Responses | str] = []
        for j in range(len(points)):
            runs = flat[j * n_exp:(j + 1) * n_exp]
            errors = [r for r in runs if isinstance(r, str)]
            out.append(errors[0] if errors else runs)
        return out

    def sensitivities(self, values: np.ndarray, base: Responses, scale: np.ndarray, lo: np.ndarray,
                      hi: np.ndarray, method: str = "forward", rel_step: float | None = None) -> np.ndarray:
        """d channels / d scaled parameters, shape (rows, parameters), rows as in `stack`.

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
        base_rows = stack(base)
        columns, k = [], 0
        for j, steps in enumerate(plan):
            ys = results[k:k + len(steps)]
            k += len(steps)
            for y in ys:
                if isinstance(y, str):
                    raise SimulationError(f"sensitivity to {self.names[j]}: {y}")
            if len(steps) == 2:
                col = (stack(ys[0]) - stack(ys[1])) / (2 * steps[0])
            else:
                col = (stack(ys[0]) - base_rows) / steps[0]
            columns.append(col)
        return np.column_stack(columns)

    def close(self) -> None:
        """Stop the threads and free the FMU instances this model made (a view leaves them to its model)."""
        if getattr(self, "_parent", None) is not None:
            return
        if getattr(self, "_pool", None) is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None
        for sim in self._own:
            sim.close()
        self._own = []

    def __enter__(self) -> ResponseModel:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def stack(responses: Responses) -> np.ndarray:
    """Every record's channels as one vector: record by record, each sample by sample (row-major)."""
    return np.concatenate([np.asarray(y).ravel() for y in responses])


def default_workers() -> int:
    """FMU threads for the sensitivities: the cores this process may use, at most 8."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:
        n = os.cpu_count() or 1
    return max(1, min(8, n))
