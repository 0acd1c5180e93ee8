"""Run the FMU over whole records many times: load once, reset, set parameters, step, collect outputs."""

from __future__ import annotations

import ctypes
import shutil
from collections.abc import Sequence
from ctypes import CFUNCTYPE, c_double, c_int, c_size_t, c_void_p
from dataclasses import dataclass
from pathlib import Path

import fmpy
import numpy as np
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.fmi3 import FMU3Slave

from hysid.building import OUTPUT_ARRAYS, PARAMETER_ARRAYS, Building, BuildingError, parse_name
from hysid.fmubuild import cached_fmu
from hysid.records import GroundMotion

STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")


class SimulationError(RuntimeError):
    """The FMU refused a call; the message carries its log."""


@dataclass
class Response:
    """Outputs at every sample of a record: `values[:, j]` is output `names[j]`."""

    t: np.ndarray
    ag: np.ndarray
    names: list[str]
    values: np.ndarray

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.values[:, self.names.index(name)]
        except ValueError:
            raise KeyError(f"output {name!r} was not collected; collected: {self.names}") from None

    def matrix(self, names: Sequence[str]) -> np.ndarray:
        """The columns `names`, samples by row."""
        return np.column_stack([self[n] for n in names])


def all_outputs(levels: int) -> list[str]:
    """Every output of an FMU with `levels` levels, in FMU order."""
    return [f"{name}[{i + 1}]" for name in OUTPUT_ARRAYS for i in range(levels)]


def _raw(function, *argtypes):
    """A ctypes prototype on the address of an FMI function: plain ints for pointers, no wrapper."""
    return CFUNCTYPE(c_int, *argtypes)(ctypes.cast(function, c_void_p).value)


class Simulator:
    """One FMU instance (co-simulation) that runs records for any building with its number of levels.

    The FMU is unzipped, loaded and instantiated once; `run` resets it, sets every parameter, and
    steps it sample by sample with the ground acceleration linear between samples (FMI 2 input
    derivatives, or the FMI 3 input `dag`).
    """

    def __init__(self, levels: int = 5, fmi: int = 2, fmu: str | Path | None = None,
                 outputs: Sequence[str] | None = None) -> None:
        if fmi not in (2, 3):
            raise ValueError(f"FMI version must be 2 or 3, not {fmi}")
        self.levels, self.fmi = levels, fmi
        self.fmu_path = Path(fmu) if fmu else cached_fmu(levels, fmi)
        self.unzipdir = Path(fmpy.extract(str(self.fmu_path))).resolve()
        try:  # a refused FMU or output name must not leave the unzipped FMU behind
            md = fmpy.read_model_description(str(self.unzipdir))
            self.vr = {v.name: v.valueReference for v in md.modelVariables}
            if f"m[{levels}]" not in self.vr or f"m[{levels + 1}]" in self.vr:
                raise BuildingError(f"{self.fmu_path} is not an FMU of {levels} levels")
            self.outputs = list(outputs) if outputs is not None else all_outputs(levels)
            for name in self.outputs:
                parse_name(name, levels, OUTPUT_ARRAYS)
        except BaseException:
            shutil.rmtree(self.unzipdir, ignore_errors=True)
            raise
        self.model_description = md
        self.messages: list[str] = []
        self.parameter_names = [f"{a}[{i + 1}]" for a in PARAMETER_ARRAYS for i in range(levels)] + ["hmax"]
        self._param_vr = np.array([self.vr[n] for n in self.parameter_names], dtype=np.uint32)
        self._param_val = np.zeros(len(self.parameter_names))
        self._out_vr = np.array([self.vr[n] for n in self.outputs], dtype=np.uint32)
        self._ag_vr = np.array([self.vr["ag"]], dtype=np.uint32)
        self._dag_vr = np.array([self.vr.get("dag", 0)], dtype=np.uint32)
        self._order = np.array([1], dtype=np.int32)
        self._buf = np.zeros(1)
        self._instantiate(md)

    def _log(self, status: int, category: bytes, message: bytes) -> None:
        label = STATUS[status] if 0 <= status < len(STATUS) else str(status)
        self.messages.append(f"[{label}] {category.decode(errors='replace')}: {message.decode(errors='replace')}")

    def _instantiate(self, md) -> None:
        common = dict(guid=md.guid, modelIdentifier=md.coSimulation.modelIdentifier,
                      unzipDirectory=str(self.unzipdir), instanceName="hysid")
        if self.fmi == 2:
            self.fmu = FMU2Slave(**common)
            cb = fmi2CallbackFunctions()
            cb.logger = fmi2CallbackLoggerTYPE(lambda env, name, status, cat, msg: self._log(status, cat, msg))
            cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
            cb.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
            # no fmpy.logging.addLoggerProxy: it keeps one logger for the whole process, so a second
            # instance would receive the first one's messages; the FMU sends preformatted text instead
            self._callbacks = cb
            self.fmu.instantiate(callbacks=cb)
            f = self.fmu._functions
            P = c_void_p
            self._set = _raw(f["fmi2SetReal"], P, P, c_size_t, P)
            self._get = _raw(f["fmi2GetReal"], P, P, c_size_t, P)
            self._set_der = _raw(f["fmi2SetRealInputDerivatives"], P, P, c_size_t, P, P)
            self._step2 = _raw(f["fmi2DoStep"], P, c_double, c_double, c_int)
        else:
            self.fmu = FMU3Slave(**common)
            self.fmu.instantiate(logMessage=lambda env, status, cat, msg: self._log(status, cat, msg))
            f = self.fmu._functions
            P = c_void_p
            self._set3 = _raw(f["fmi3SetFloat64"], P, P, c_size_t, P, c_size_t)
            self._get3 = _raw(f["fmi3GetFloat64"], P, P, c_size_t, P, c_size_t)
            self._step3 = _raw(f["fmi3DoStep"], P, c_double, c_double, c_int, P, P, P, P)
            self._flags = np.zeros(4, dtype=np.int64)  # three fmi3Booleans and lastSuccessfulTime
            self._flags_f = np.zeros(1)
        self._c = self.fmu.component

    def _fail(self, what: str, status: int) -> SimulationError:
        log = "\n".join(self.messages[-10:]) or "(the FMU logged nothing)"
        return SimulationError(f"{what} returned {STATUS[status] if 0 <= status < 6 else status}:\n{log}")

    def _check(self, what: str, status: int) -> None:
        if status > 1:
            raise self._fail(what, status)

    def _initialize(self, building: Building, t0: float, hmax: float | None) -> None:
        if building.levels != self.levels:
            raise BuildingError(f"the simulator's FMU has {self.levels} levels, the building {building.levels}")
        self.messages.clear()
        fmu = self.fmu
        fmu.reset()
        self._param_val[:-1] = np.concatenate([getattr(building, a) for a in PARAMETER_ARRAYS])
        self._param_val[-1] = hmax if hmax is not None else self.default_hmax
        if self.fmi == 2:
            self._check("fmi2SetupExperiment", fmu.fmi2SetupExperiment(self._c, 0, 0.0, t0, 0, 0.0))
            self._check("fmi2EnterInitializationMode", fmu.fmi2EnterInitializationMode(self._c))
            self._check("fmi2SetReal(parameters)", self._set(self._c, self._param_vr.ctypes.data,
                                                            self._param_vr.size, self._param_val.ctypes.data))
            status = fmu._functions["fmi2ExitInitializationMode"](self._c)
            self._check("fmi2ExitInitializationMode", status)
        else:
            status = fmu._functions["fmi3EnterInitializationMode"](self._c, 0, 0.0, t0, 0, 0.0)
            self._check("fmi3EnterInitializationMode", status)
            self._check("fmi3SetFloat64(parameters)", self._set3(self._c, self._param_vr.ctypes.data,
                                                                self._param_vr.size, self._param_val.ctypes.data,
                                                                self._param_val.size))
            self._check("fmi3ExitInitializationMode", fmu._functions["fmi3ExitInitializationMode"](self._c))

    @property
    def default_hmax(self) -> float:
        """The FMU's default internal step [s] (start value of `hmax`)."""
        var = next(v for v in self.model_description.modelVariables if v.name == "hmax")
        return float(var.start)

    def run(self, building: Building, record: GroundMotion, hmax: float | None = None,
            interpolation: str = "linear") -> Response:
        """Simulate `building` under `record`; outputs at every sample of the record.

        `interpolation` is "linear" (the model's convention: ag linear between samples) or "hold"
        (ag constant over each sample interval, as an importer without input derivatives does).
        """
        if interpolation not in ("linear", "hold"):
            raise ValueError(f"interpolation must be 'linear' or 'hold', not {interpolation!r}")
        self._initialize(building, record.t0, hmax)
        ag, dt, t0 = np.ascontiguousarray(record.ag, dtype=float), float(record.dt), float(record.t0)
        n, nout = ag.size, self._out_vr.size
        out = np.empty((n, nout))
        rate = np.diff(ag) / dt if interpolation == "linear" else np.zeros(n - 1)
        c, out_vr, out_ptr, row = self._c, self._out_vr.ctypes.data, out.ctypes.data, 8 * nout
        ag_vr, buf = self._ag_vr.ctypes.data, self._buf
        buf_ptr = buf.ctypes.data
        if self.fmi == 2:
            get, set_, set_der, step = self._get, self._set, self._set_der, self._step2
            order, status = self._order.ctypes.data, get(c, out_vr, nout, out_ptr)
            rate_ptr, ag_ptr = rate.ctypes.data, ag.ctypes.data
            for k in range(n - 1):
                # pointers into the record itself: no copy per step
                status |= set_(c, ag_vr, 1, ag_ptr + 8 * k)
                status |= set_der(c, ag_vr, 1, order, rate_ptr + 8 * k)
                status |= step(c, t0 + k * dt, dt, 1)
                status |= get(c, out_vr, nout, out_ptr + row * (k + 1))
                if status > 1:
                    break
        else:
            get, set_, step = self._get3, self._set3, self._step3
            dag_vr, flags = self._dag_vr.ctypes.data, self._flags.ctypes.data
            f0, f1, f2, f3 = flags, flags + 8, flags + 16, flags + 24
            status = get(c, out_vr, nout, out_ptr, nout)
            for k in range(n - 1):
                buf[0] = ag[k]
                status |= set_(c, ag_vr, 1, buf_ptr, 1)
                buf[0] = rate[k]
                status |= set_(c, dag_vr, 1, buf_ptr, 1)
                status |= step(c, t0 + k * dt, dt, 1, f0, f1, f2, f3)
                status |= get(c, out_vr, nout, out_ptr + row * (k + 1), nout)
                if status > 1:
                    break
        if status > 1:
            raise self._fail(f"simulating {record.name or 'the record'}", 3)
        return Response(record.t, ag, list(self.outputs), out)

    def close(self) -> None:
        """Free the instance and remove the unzipped FMU."""
        if getattr(self, "fmu", None) is not None:
            try:
                self.fmu.freeInstance()
            finally:
                self.fmu = None
                shutil.rmtree(self.unzipdir, ignore_errors=True)

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: nothing left to free
            pass


def simulate(building: Building, record: GroundMotion, outputs: Sequence[str] | None = None,
             fmi: int = 2, hmax: float | None = None) -> Response:
    """One simulation (loads the FMU for this call; use Simulator for many)."""
    with Simulator(building.levels, fmi, outputs=outputs) as sim:
        return sim.run(building, record, hmax)
