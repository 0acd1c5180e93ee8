"""Responses of a problem's measured channels and their sensitivities (the FMU's own, integrated with the state,
or finite differences), on FMU threads."""

from __future__ import annotations

import os
import queue
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from hysid.building import PARAMETER_ARRAYS, parse_name
from hysid.fmuconfig import sensitivity_columns
from hysid.problem import Experiment, Problem
from hysid.simulator import SimulationError, Simulator

#: default relative finite-difference steps (of the scaled parameters, which are of order one):
#: forward differences balance truncation against the ~1e-15 round-off of the fixed-step response
#: at about sqrt(1e-15) ~ 3e-8, and the Bouc-Wen kinks make a larger step safer; central
#: differences balance at about (1e-15)^(1/3) ~ 1e-5
FD_STEPS = {"forward": 1e-6, "central": 1e-4}
#: how the sensitivities are computed: integrated by the FMU with the state, or finite differences
METHODS = ("exact", *FD_STEPS)

#: what a response is for the loop: the computed channels of each record (samples by row)
Responses = list[np.ndarray]


class FMUPool:
    """FMU instances, one per thread, and the threads: the simulator's record loop is one foreign call, during
    which ctypes releases the GIL, so the threads run in parallel with nothing to spawn, pickle or copy.
    `runs` counts every FMU run (one per record) made on the pool."""

    def __init__(self, levels: int, outputs: list[str], workers: int = 1, fmi: int = 2,
                 simulator: Simulator | None = None) -> None:
        self.levels, self.outputs, self.workers = levels, list(outputs), max(1, int(workers))
        self.runs = 0
        self._own: list[Simulator] = []
        sims = []
        if simulator is not None:
            if simulator.levels != levels or not set(self.outputs) <= set(simulator.outputs):
                raise ValueError(f"the simulator handed in collects {simulator.outputs} of {simulator.levels} "
                                 f"levels; this problem needs {self.outputs} of {levels}")
            # its outputs in its own order: a record's channels may come in another (the columns are looked up
            # by name in these); the pool's other instances collect the same
            self.outputs = list(simulator.outputs)
            sims.append(simulator)  # reused and left open
        try:
            while len(sims) < self.workers:
                sim = Simulator(levels, fmi, outputs=self.outputs)
                self._own.append(sim)
                sims.append(sim)
        except Exception:
            self.close()
            raise
        self._free: queue.SimpleQueue[Simulator] = queue.SimpleQueue()
        for sim in sims:
            self._free.put(sim)
        self.executor = ThreadPoolExecutor(self.workers, thread_name_prefix="hysid-fmu") if self.workers > 1 else None

    def acquire(self) -> Simulator:
        """A free FMU instance (wait for one); give it back with release()."""
        return self._free.get()

    def release(self, sim: Simulator) -> None:
        self._free.put(sim)

    def close(self) -> None:
        """Stop the threads and free the FMU instances this pool made."""
        if getattr(self, "executor", None) is not None:
            self.executor.shutdown(cancel_futures=True)
            self.executor = None
        for sim in self._own:
            sim.close()
        self._own = []


class ResponseModel:
    """The measured channels of a problem's records as a function of the identified parameters' values.

    It holds the Problem it serves (records, channels, identified names and the building's other values)
    and computes them on an FMUPool; `view(problem)` serves another problem (a window of the records, a
    subset of the parameters) on the same pool. `simulations` counts every FMU run of the pool. Outputs
    are collected for the union of the records' channels; the other outputs are not read.
    """

    def __init__(self, problem: Problem, workers: int = 1, fmi: int = 2, hmax: float | None = None,
                 simulator: Simulator | None = None, input: str | None = None, pool: FMUPool | None = None,
                 max_steps: int | None = None) -> None:
        self.problem = problem
        self.hmax, self.input, self.max_steps = hmax, input, max_steps
        outputs = channels_of(problem)
        self._owns_pool = pool is None
        self.pool = pool if pool is not None else FMUPool(problem.building.levels, outputs, workers, fmi, simulator)
        if problem.building.levels != self.pool.levels or not set(outputs) <= set(self.pool.outputs):
            raise ValueError(f"a model on FMUs of {self.pool.levels} levels computing {self.pool.outputs} cannot "
                             f"serve a problem of {problem.building.levels} levels measuring {outputs}")
        self._cols = [[self.pool.outputs.index(c) for c in e.channels] for e in problem.experiments]
        levels = problem.building.levels
        self._base = problem.building.vector()
        self._where = np.array([PARAMETER_ARRAYS.index(a) * levels + i
                                for a, i in (parse_name(n, levels, PARAMETER_ARRAYS) for n in problem.identify)], int)
        self._run_kw = {k: v for k, v in (("input", input), ("max_steps", max_steps)) if v is not None}

    @classmethod
    def for_options(cls, problem: Problem, opts, simulator: Simulator | None = None) -> ResponseModel:
        """The model an identification's Options ask for: its threads, hmax, input and work limit."""
        return cls(problem, workers=opts.workers, hmax=opts.hmax, simulator=simulator, input=opts.input,
                   max_steps=opts.max_steps)

    @property
    def names(self) -> list[str]:
        """The identified parameters, in order."""
        return self.problem.identify

    @property
    def experiments(self) -> list[Experiment]:
        return self.problem.experiments

    @property
    def workers(self) -> int:
        return self.pool.workers

    def view(self, problem: Problem) -> ResponseModel:
        """A model of another problem on the same FMU instances and threads (e.g. the first seconds of the
        records), counting its runs here; it must measure a subset of this model's outputs."""
        return ResponseModel(problem, hmax=self.hmax, input=self.input, pool=self.pool, max_steps=self.max_steps)

    @property
    def simulations(self) -> int:
        """FMU runs so far (one per record) on this model's pool, its views' included."""
        return self.pool.runs

    # ---- runs ----
    def _run(self, parameters: np.ndarray, e: int) -> np.ndarray:
        sim = self.pool.acquire()
        try:
            return sim.run_parameters(parameters, self.experiments[e].record, self.hmax,
                                      **self._run_kw).values[:, self._cols[e]]
        finally:
            self.pool.release(sim)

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
        self.pool.runs += len(points) * n_exp

        def task(j: int, e: int) -> np.ndarray | str:
            try:
                return self._run(self._parameters(np.asarray(points[j], float)), e)
            except (SimulationError, ValueError) as exc:
                return str(exc)

        jobs = [(j, e) for j in range(len(points)) for e in range(n_exp)]
        executor = self.pool.executor
        if executor is None or len(jobs) < 2:
            flat = [task(j, e) for j, e in jobs]
        else:
            flat = list(executor.map(lambda je: task(*je), jobs))
        out: list[Responses | str] = []
        for j in range(len(points)):
            runs = flat[j * n_exp:(j + 1) * n_exp]
            errors = [r for r in runs if isinstance(r, str)]
            out.append(errors[0] if errors else runs)
        return out

    def sensitivities(self, values: np.ndarray, base: Responses, method: str = "forward",
                      rel_step: float | None = None, *, scale: np.ndarray | None = None,
                      bounds: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """d channels / d scaled parameters, shape (rows, parameters), rows as in `stack`; the scale and the
        scaled bounds are the problem's unless given.

        "exact": the FMU integrates the sensitivities with the state (one run per record; fmu/integrator.c),
        the derivative of its Runge-Kutta steps on the same stages. "forward", "central": finite differences,
        the step of scaled parameter j rel_step * max(|theta_j|, 1); a forward step that would leave the
        bounds goes backward instead; a central difference next to a bound falls back to a one-sided one.
        """
        if method not in METHODS:
            raise ValueError(f"sensitivities must be one of {list(METHODS)}, not {method!r}")
        scale = self.problem.scale if scale is None else scale
        if method == "exact":
            return self._integrated(values) * scale

        h_rel = FD_STEPS[method] if rel_step is None else rel_step
        lo, hi = self.problem.scaled_bounds() if bounds is None else bounds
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

    def _integrated(self, values: np.ndarray) -> np.ndarray:
        """d channels / d parameter values as the FMU integrates them, one run per record on the threads."""
        parameters = self._parameters(np.asarray(values, float))
        # one run per record for every sensitivity_columns parameters (the FMU's columns)
        self.pool.runs += len(self.experiments) * max(1, -(-len(self.names) // sensitivity_columns(self.pool.levels)))

        def task(e: int) -> np.ndarray:
            sim = self.pool.acquire()
            try:
                _, sens = sim.run_sensitivities(parameters, self.experiments[e].record, self.names, self.hmax,
                                                **self._run_kw)
            finally:
                self.pool.release(sim)
            return sens[:, self._cols[e], :].reshape(-1, len(self.names))

        executor = self.pool.executor
        n = len(self.experiments)
        blocks = list(executor.map(task, range(n))) if executor is not None and n > 1 else [task(e) for e in range(n)]
        return np.vstack(blocks)

    def close(self) -> None:
        """Stop the threads and free the FMU instances of the pool this model made (a view leaves them)."""
        if self._owns_pool:
            self.pool.close()

    def __enter__(self) -> ResponseModel:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def channels_of(problem: Problem) -> list[str]:
    """The union of the records' measured channels, in order of first appearance."""
    return list(dict.fromkeys(c for e in problem.experiments for c in e.channels))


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
