"""Run the FMU over whole records many times: load once, reset, set parameters, then the whole record in
one call into the C record loop (fmu/record_loop.c), which releases the GIL."""

from __future__ import annotations

import ctypes
import shutil
from collections.abc import Sequence
from ctypes import CFUNCTYPE, POINTER, c_bool, c_double, c_int, c_long, c_size_t, c_uint32, c_void_p
from dataclasses import dataclass
from functools import cache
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
from hysid.fmubuild import cached_fmu, record_loop_library
from hysid.fmuconfig import sensitivity_columns, sensitivity_name
from hysid.records import GroundMotion

STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")
#: how ag is reconstructed between samples (the record loop's INPUT_* kinds): "linear" and "cubic" are
#: the two a user picks; "cubic" is the not-a-knot spline (docs/performance.md has the measurement
#: that chose it); "hold" is what an importer without input derivatives does; "natural" and
#: "catmull-rom" are the other cubic forms measured against it
INPUTS = {"hold": 0, "linear": 1, "cubic": 2, "not-a-knot": 2, "natural": 3, "catmull-rom": 4}
#: the record loop's names of the call that failed
_CALLS = ("getting the initial outputs", "setting ag", "setting the derivatives of ag", "doStep", "getting outputs")
#: the FMU's parameters of co-simulation's step control, in the order the simulator sets them
STEP_CONTROL = ("tolerance", "hmax", "maxSteps")


class SimulationError(RuntimeError):
    """The FMU refused a call; the message carries its log."""


class StepLimitError(SimulationError):
    """The FMU's step control could not reach its tolerance within maxSteps internal steps."""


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


def input_kind(input: str) -> int:
    """The record loop's number for an input reconstruction name, or ValueError naming the choices."""
    try:
        return INPUTS[input]
    except (KeyError, TypeError):
        raise ValueError(f"input must be one of {list(INPUTS)}, not {input!r}") from None


def fmi_function(fmu: FMU2Slave | FMU3Slave, name: str) -> int:
    """The address of FMI function `name` in the binary that fmpy loaded for `fmu`.

    The one place hysid relies on fmpy beyond its documented calls: `fmu.dll`, the ctypes library
    that fmpy's FMU classes load the binary into (tests/test_fmi.py checks that it is that binary and
    that the address is the exported symbol's). fmpy's private `_functions` is not used.
    """
    return ctypes.cast(getattr(fmu.dll, name), c_void_p).value


def _raw(address: int, *argtypes):
    """A ctypes prototype on a function address: plain ints for pointers, no fmpy wrapper, GIL released."""
    return CFUNCTYPE(c_int, *argtypes)(address)


class RecordRun(ctypes.Structure):
    """fmu/record_loop.h's RecordRun, field by field (`record_run_mismatches` checks it against the C)."""

    _fields_ = [("fmiVersion", c_int), ("instance", c_void_p),
                ("fmi2SetReal", c_void_p), ("fmi2SetRealInputDerivatives", c_void_p), ("fmi2DoStep", c_void_p),
                ("fmi2GetReal", c_void_p),
                ("fmi3SetFloat64", c_void_p), ("fmi3DoStep", c_void_p), ("fmi3GetFloat64", c_void_p),
                ("inputVr", c_uint32 * 4), ("outputVr", c_void_p), ("nOutputs", c_size_t),
                ("ag", c_void_p), ("n", c_size_t), ("t0", c_double), ("dt", c_double), ("kind", c_int),
                ("work", c_void_p), ("out", c_void_p), ("failedStep", c_long), ("failedCall", c_int)]


def record_run_mismatches(lib: ctypes.CDLL, mirror: type[ctypes.Structure] = RecordRun) -> list[str]:
    """Where the ctypes `mirror` and the library's RecordRun disagree (name, order, offset, size): none, or
    each difference in words."""
    c_fields = []
    name, offset, size = ctypes.c_char_p(), c_size_t(), c_size_t()
    while lib.hysid_record_run_field(len(c_fields), ctypes.byref(name), ctypes.byref(offset),
                                     ctypes.byref(size)) == 0:
        c_fields.append((name.value.decode(), offset.value, size.value))
    py_fields = [(f, getattr(mirror, f).offset, getattr(mirror, f).size) for f, _ in mirror._fields_]
    problems = [f"field {j}: C has {c}, ctypes {p}" for j, (c, p) in enumerate(zip(c_fields, py_fields)) if c != p]
    if len(c_fields) != len(py_fields):
        problems.append(f"C has {len(c_fields)} fields, ctypes {len(py_fields)}")
    if lib.hysid_record_run_size() != ctypes.sizeof(mirror):
        problems.append(f"sizeof: C {lib.hysid_record_run_size()}, ctypes {ctypes.sizeof(mirror)}")
    return problems


@cache
def _record_loop() -> ctypes.CDLL:
    # a CDLL (not a PyDLL): each call releases the GIL for the whole record
    lib = ctypes.CDLL(str(record_loop_library()))
    P, S, D = c_void_p, c_size_t, c_double
    lib.hysid_run_record.argtypes = [POINTER(RecordRun)]
    lib.hysid_record_run_field.argtypes = [c_int, POINTER(ctypes.c_char_p), POINTER(c_size_t), POINTER(c_size_t)]
    lib.hysid_record_run_size.restype = c_size_t
    lib.hysid_input_derivatives.argtypes = [c_int, P, S, D, P, P]
    for f in (lib.hysid_run_record, lib.hysid_record_run_field, lib.hysid_input_derivatives):
        f.restype = c_int
    problems = record_run_mismatches(lib)
    if problems:
        raise SimulationError(f"{record_loop_library()} does not match hysid.simulator.RecordRun: "
                              + "; ".join(problems))
    return lib


_DESCRIPTIONS: dict[tuple[str, int, float], object] = {}


def _model_description(fmu: Path, unzipped: Path):
    """The FMU's parsed modelDescription, once per FMU file and version of it in the process: an FMU of N levels
    declares 5 N min(8 N, 24) sensitivity variables, and parsing them is most of a Simulator's start."""
    stat = fmu.stat()
    key = (str(fmu.resolve()), stat.st_size, stat.st_mtime)
    if key not in _DESCRIPTIONS:
        _DESCRIPTIONS[key] = fmpy.read_model_description(str(unzipped))
    return _DESCRIPTIONS[key]


def input_derivatives(record: GroundMotion, input: str) -> np.ndarray:
    """Derivatives of orders 1..3 of the reconstruction of ag at the start of each interval, as the
    record loop gives them to the FMU: shape (samples - 1, 3)."""
    ag = np.ascontiguousarray(record.ag, dtype=float)
    work, d = np.empty(2 * ag.size), np.empty((ag.size - 1, 3))
    if _record_loop().hysid_input_derivatives(input_kind(input), ag.ctypes.data, ag.size, float(record.dt),
                                              work.ctypes.data, d.ctypes.data) != 0:
        raise ValueError(f"cannot reconstruct {record.name or 'the record'} as {input!r}")
    return d


class Simulator:
    """One FMU instance (co-simulation) that runs records for any building with its number of levels.

    The FMU is unzipped, loaded and instantiated once (by fmpy, which keeps the callbacks); `run`
    resets it, sets every parameter and hands the whole record to the C record loop, which sets ag
    and its derivatives (FMI 2 input derivatives, or the FMI 3 inputs dag, d2ag, d3ag), steps and
    reads the requested outputs. One instance per thread: separate instances run in parallel.
    `input` is the default reconstruction of ag between samples for `run` (see INPUTS).
    """

    def __init__(self, levels: int = 5, fmi: int = 2, fmu: str | Path | None = None,
                 outputs: Sequence[str] | None = None, input: str = "cubic") -> None:
        if fmi not in (2, 3):
            raise ValueError(f"FMI version must be 2 or 3, not {fmi}")
        input_kind(input)
        self.levels, self.fmi, self.input = levels, fmi, input
        self.fmu = None
        self.fmu_path = Path(fmu) if fmu else cached_fmu(levels, fmi)
        self.unzipdir = Path(fmpy.extract(str(self.fmu_path))).resolve()
        try:  # a refused FMU or output name must not leave the unzipped FMU behind
            md = _model_description(self.fmu_path, self.unzipdir)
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
        self.parameter_names = [f"{a}[{i + 1}]" for a in PARAMETER_ARRAYS for i in range(levels)] + list(STEP_CONTROL)
        #: how many sensitivity columns one run integrates (the FMU's sensitivityParameter[1..])
        self.sensitivity_columns = sensitivity_columns(levels)
        self._sens_names = [f"sensitivityParameter[{j + 1}]" for j in range(self.sensitivity_columns)]
        if self._sens_names and self._sens_names[-1] not in self.vr:
            self.sensitivity_columns, self._sens_names = 0, []  # an FMU of an older hysid: no sensitivities
        #: the FMU's defaults of the step control (start values of tolerance, hmax, maxSteps)
        self.step_control = {v.name: float(v.start) for v in md.modelVariables if v.name in STEP_CONTROL}
        self._param_vr = np.array([self.vr[n] for n in self.parameter_names + self._sens_names], dtype=np.uint32)
        self._param_val = np.zeros(self._param_vr.size)
        self._sens_outputs: dict[tuple[str, ...], tuple[np.ndarray, list[float]]] = {}
        self._out_vr = np.array([self.vr[n] for n in self.outputs], dtype=np.uint32)
        # FMI 3: ag then the inputs that carry its derivatives (an FMU without them takes hold input only)
        self._input_vr = np.array([self.vr.get(n, 0) for n in ("ag", "dag", "d2ag", "d3ag")], dtype=np.uint32)
        # addresses of the buffers every run uses (each .ctypes access costs a microsecond or two)
        self._param_vr_ptr, self._param_val_ptr = self._param_vr.ctypes.data, self._param_val.ctypes.data
        self._out_vr_ptr, self._nout = self._out_vr.ctypes.data, self._out_vr.size
        self._work = np.empty(0)
        self._work_ptr = self._work.ctypes.data
        self._t_key, self._t = None, np.empty(0)
        self._ag, self._ag_ptr = None, 0
        self._loop = _record_loop()
        self._instantiate(md)

    def _log(self, status: int, category: bytes, message: bytes) -> None:
        label = STATUS[status] if 0 <= status < len(STATUS) else str(status)
        self.messages.append(f"[{label}] {category.decode(errors='replace')}: {message.decode(errors='replace')}")

    def _instantiate(self, md) -> None:
        common = dict(guid=md.guid, modelIdentifier=md.coSimulation.modelIdentifier,
                      unzipDirectory=str(self.unzipdir), instanceName="hysid")
        P, S, D = c_void_p, c_size_t, c_double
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
            f = {name: fmi_function(self.fmu, name) for name in (
                "fmi2Reset", "fmi2SetupExperiment", "fmi2EnterInitializationMode", "fmi2SetReal",
                "fmi2ExitInitializationMode", "fmi2SetRealInputDerivatives", "fmi2DoStep", "fmi2GetReal")}
            self._reset = _raw(f["fmi2Reset"], P)
            self._setup = _raw(f["fmi2SetupExperiment"], P, c_int, D, D, c_int, D)
            self._enter = _raw(f["fmi2EnterInitializationMode"], P)
            self._set = _raw(f["fmi2SetReal"], P, P, S, P)
            self._exit = _raw(f["fmi2ExitInitializationMode"], P)
        else:
            self.fmu = FMU3Slave(**common)
            self.fmu.instantiate(logMessage=lambda env, status, cat, msg: self._log(status, cat, msg))
            f = {name: fmi_function(self.fmu, name) for name in (
                "fmi3Reset", "fmi3EnterInitializationMode", "fmi3SetFloat64", "fmi3ExitInitializationMode",
                "fmi3DoStep", "fmi3GetFloat64")}
            self._reset = _raw(f["fmi3Reset"], P)
            self._enter3 = _raw(f["fmi3EnterInitializationMode"], P, c_bool, D, D, c_bool, D)
            self._set3 = _raw(f["fmi3SetFloat64"], P, P, S, P, S)
            self._exit = _raw(f["fmi3ExitInitializationMode"], P)
        self._c = self.fmu.component
        # the record loop's description of this instance; the record's fields are set by each run
        run = self._run = RecordRun(fmiVersion=self.fmi, instance=self._c, outputVr=self._out_vr_ptr,
                                    nOutputs=self._nout)
        run.inputVr[:] = [int(v) for v in self._input_vr]
        self._run_ref = ctypes.byref(run)
        if self.fmi == 2:
            run.fmi2SetReal, run.fmi2SetRealInputDerivatives = f["fmi2SetReal"], f["fmi2SetRealInputDerivatives"]
            run.fmi2DoStep, run.fmi2GetReal = f["fmi2DoStep"], f["fmi2GetReal"]
            self._init_names = ("fmi2Reset", "fmi2SetupExperiment", "fmi2EnterInitializationMode",
                                "fmi2SetReal(parameters)", "fmi2ExitInitializationMode")
        else:
            run.fmi3SetFloat64, run.fmi3DoStep = f["fmi3SetFloat64"], f["fmi3DoStep"]
            run.fmi3GetFloat64 = f["fmi3GetFloat64"]
            self._init_names = ("fmi3Reset", "fmi3EnterInitializationMode", "fmi3SetFloat64(parameters)",
                                "fmi3ExitInitializationMode")

    def _fail(self, what: str, status: int) -> SimulationError:
        log = "\n".join(self.messages[-10:]) or "(the FMU logged nothing)"
        return SimulationError(f"{what} returned {STATUS[status] if 0 <= status < 6 else status}:\n{log}")

    def _initialize(self, parameters: np.ndarray, t0: float, control: tuple[float | None, ...],
                    sensitivity: Sequence[float] = ()) -> None:
        if self.fmu is None:
            raise SimulationError("the simulator is closed")
        self.messages.clear()
        c, val = self._c, self._param_val
        n, p = len(STEP_CONTROL), len(self.parameter_names) - len(STEP_CONTROL)
        if parameters.size != p:
            raise ValueError(f"a parameter vector of {parameters.size} values for an FMU of {self.levels} levels, "
                             f"which takes {p} (m, k, c, alpha, beta, gamma, n, A of every level)")
        val[:p] = parameters
        val[p:p + n] = [self.step_control[name] if value is None else value
                        for name, value in zip(STEP_CONTROL, control)]
        val[p + n:] = 0.0
        val[p + n:p + n + len(sensitivity)] = sensitivity
        # every call made, then checked once (a refused call leaves the FMU failed, so the later ones
        # are refused too): the first failure is the one reported
        vr, nval, pval = self._param_vr_ptr, val.size, self._param_val_ptr
        if self.fmi == 2:
            statuses = (self._reset(c), self._setup(c, 0, 0.0, t0, 0, 0.0), self._enter(c),
                        self._set(c, vr, nval, pval), self._exit(c))
        else:
            statuses = (self._reset(c), self._enter3(c, False, 0.0, t0, False, 0.0),
                        self._set3(c, vr, nval, pval, nval), self._exit(c))
        if max(statuses) > 1:
            k = next(i for i, status in enumerate(statuses) if status > 1)
            raise self._fail(self._init_names[k], statuses[k])

    def _times(self, record: GroundMotion) -> np.ndarray:
        """The record's sample times, shared read-only by the responses of records with the same grid."""
        key = (record.t0, record.dt, record.ag.size)
        if self._t_key != key:
            self._t_key, self._t = key, record.t
            self._t.setflags(write=False)
        return self._t

    @property
    def default_hmax(self) -> float:
        """The FMU's largest internal step by default [s] (start value of `hmax`)."""
        return self.step_control["hmax"]

    @property
    def default_tolerance(self) -> float:
        """The FMU's tolerance of co-simulation's step control by default (start value of `tolerance`)."""
        return self.step_control["tolerance"]

    @property
    def internal_steps(self) -> int:
        """The internal steps co-simulation took in the last run (the FMU's variable `steps`)."""
        get = self.fmu.getReal if self.fmi == 2 else self.fmu.getFloat64
        return int(get([self.vr["steps"]])[0])

    def parameter_vector(self, building: Building) -> np.ndarray:
        """The building's parameters as `run_parameters` takes them: the FMU's arrays m, k, ..., A end to end."""
        if building.levels != self.levels:
            raise BuildingError(f"the simulator's FMU has {self.levels} levels, the building {building.levels}")
        return building.vector()

    def run(self, building: Building, record: GroundMotion, hmax: float | None = None, input: str | None = None,
            interpolation: str | None = None, tolerance: float | None = None,
            max_steps: float | None = None) -> Response:
        """Simulate `building` under `record`; outputs at every sample of the record.

        `input` reconstructs ag between samples (default: the simulator's, "cubic"): "cubic" (the
        not-a-knot spline through the samples), "linear", or "hold" (constant over each interval,
        as an importer without input derivatives does); see INPUTS. `interpolation` is its older name.
        `tolerance`, `hmax` and `max_steps` set the FMU's step control (parameters tolerance, hmax,
        maxSteps; None: the FMU's defaults).
        Raises SimulationError with the FMU's log when the FMU refuses a call, among them a record
        that needs more than maxSteps internal steps to reach the tolerance.
        """
        return self.run_parameters(self.parameter_vector(building), record, hmax, input, interpolation, tolerance,
                                   max_steps)

    def run_parameters(self, parameters: np.ndarray, record: GroundMotion, hmax: float | None = None,
                       input: str | None = None, interpolation: str | None = None, tolerance: float | None = None,
                       max_steps: float | None = None) -> Response:
        """`run` for a parameter vector (see parameter_vector) that the FMU itself checks: what a loop that
        changes a few parameters of one building calls, without a Building per run."""
        if interpolation is not None and input is not None and interpolation != input:
            raise ValueError(f"input={input!r} and interpolation={interpolation!r} disagree")
        kind = self._input_kind(input or interpolation or self.input)
        return self._run_record(parameters, record, kind, (tolerance, hmax, max_steps), self._out_vr)[0]

    def _input_kind(self, input: str) -> int:
        """The record loop's kind of input reconstruction `input`, refused where the FMU cannot take it."""
        kind = input_kind(input)
        if self.fmi == 3 and kind > 0 and not all(name in self.vr for name in ("dag", "d2ag", "d3ag")[:min(kind, 3)]):
            raise SimulationError(f"{self.fmu_path} has no inputs for the derivatives of ag: "
                                  f"input {input!r} needs dag, d2ag, d3ag")
        return kind

    def run_sensitivities(self, parameters: np.ndarray, record: GroundMotion, names: Sequence[str],
                          hmax: float | None = None, input: str | None = None, tolerance: float | None = None,
                          max_steps: float | None = None) -> tuple[Response, np.ndarray]:
        """`run_parameters` and the sensitivities of its outputs to the parameters `names` ("k[1]", ...),
        integrated by the FMU with the state: shape (samples, outputs, len(names)). More parameters than the
        FMU's columns take one run per `sensitivity_columns` of them."""
        if not self.sensitivity_columns:
            raise SimulationError(f"{self.fmu_path} integrates no sensitivities (built by an older hysid)")
        kind = self._input_kind(input or self.input)
        names = list(names)
        sens = np.empty((record.ag.size, self._nout, len(names)))
        if not names:
            return self._run_record(parameters, record, kind, (tolerance, hmax, max_steps), self._out_vr)[0], sens
        response = None
        for start in range(0, len(names), self.sensitivity_columns):
            chunk = tuple(names[start:start + self.sensitivity_columns])
            vr, columns = self._sensitivity_outputs(chunk)
            response, out = self._run_record(parameters, record, kind, (tolerance, hmax, max_steps), vr, columns)
            sens[:, :, start:start + len(chunk)] = out[:, self._nout:].reshape(-1, self._nout, len(chunk))
        return response, sens

    def _sensitivity_outputs(self, names: tuple[str, ...]) -> tuple[np.ndarray, list[float]]:
        """The value references read by a run with sensitivities to `names` (the outputs, then each output's
        columns) and the values of sensitivityParameter[1..] that ask for them."""
        if names not in self._sens_outputs:
            for n in names:
                parse_name(n, self.levels, PARAMETER_ARRAYS)  # a name that is no parameter is refused, named
            columns = [float(self.vr[n]) for n in names]
            vr = list(self._out_vr) + [self.vr[sensitivity_name(o, j + 1)] for o in self.outputs
                                       for j in range(len(names))]
            self._sens_outputs[names] = (np.array(vr, dtype=np.uint32), columns)
        return self._sens_outputs[names]

    def _run_record(self, parameters: np.ndarray, record: GroundMotion, kind: int,
                    control: tuple[float | None, ...], output_vr: np.ndarray,
                    sensitivity: Sequence[float] = ()) -> tuple[Response, np.ndarray]:
        """One run of the record through the C loop reading `output_vr` at every sample: the Response of the
        simulator's outputs (the first columns) and everything read."""
        self._initialize(parameters, record.t0, control, sensitivity)
        ag, dt, t0 = np.ascontiguousarray(record.ag, dtype=float), float(record.dt), float(record.t0)
        n = ag.size
        out = np.empty((n, output_vr.size))
        if self._work.size < 5 * n:
            self._work = np.empty(5 * n)
            self._work_ptr = self._work.ctypes.data
        if ag is not self._ag:  # the same record run again (identification): its address is known
            self._ag, self._ag_ptr = ag, ag.ctypes.data
        run = self._run
        # a plain run reads the simulator's outputs, whose address is known (each .ctypes access costs a microsecond)
        run.outputVr = self._out_vr_ptr if output_vr is self._out_vr else output_vr.ctypes.data
        run.nOutputs = output_vr.size
        run.ag, run.n, run.t0, run.dt, run.kind = self._ag_ptr, n, t0, dt, kind
        run.work, run.out = self._work_ptr, ctypes.addressof(ctypes.c_char.from_buffer(out))
        # one call for the whole record: the GIL is released until it returns
        status = self._loop.hysid_run_record(self._run_ref)
        if status > 1:
            k, call = max(run.failedStep, 0), run.failedCall
            where = f" ({_CALLS[call]} at sample {k}, t = {t0 + k * dt:g} s)" if 0 <= call < len(_CALLS) else ""
            error = self._fail(f"simulating {record.name or 'the record'}{where}", status)
            # the FMU's refusal at its work limit (fmu/integrator.c) names maxSteps
            if call == _CALLS.index("doStep") and "maxSteps" in str(error):
                raise StepLimitError(str(error))
            raise error
        values = out if output_vr.size == self._nout else out[:, :self._nout]
        return Response(self._times(record), ag, list(self.outputs), values), out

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
             fmi: int = 2, hmax: float | None = None, input: str = "cubic", tolerance: float | None = None) -> Response:
    """One simulation (loads the FMU for this call; use Simulator for many)."""
    with Simulator(building.levels, fmi, outputs=outputs, input=input) as sim:
        return sim.run(building, record, hmax, tolerance=tolerance)
