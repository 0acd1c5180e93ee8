"""The FMU as other tools see it: validation, both interfaces, both FMI versions, a second importer,
FMU state, bad calls, and the energy balance."""

from __future__ import annotations

import ctypes
import shutil
import subprocess
import sys
from pathlib import Path

import fmpy
import numpy as np
import pytest
from conftest import as_params
from fmi_drivers import simulate_me
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu
from reference import reference_response, relative_rms

from hysid import Building, GroundMotion, SimulationError, Simulator
from hysid.fmubuild import build_fmu
from hysid.simulator import StepLimitError, fmi_function

FMUTOOL = Path(sys.executable).with_name("fmutool")
FMUCONTAINER = Path(sys.executable).with_name("fmucontainer")
ACC = [f"a[{i + 1}]" for i in range(5)]


@pytest.mark.parametrize("fmi", [2, 3])
def test_validates_with_fmpy(fmus, fmi):
    assert validate_fmu(str(fmus[fmi])) == []


@pytest.mark.parametrize("fmi", [2, 3])
def test_validates_with_fmu_manipulation_toolbox(fmus, fmi):
    out = subprocess.run([str(FMUTOOL), "-input", str(fmus[fmi]), "-check"], capture_output=True, text=True)
    log = out.stdout + out.stderr
    assert out.returncode == 0, log
    assert f"compliant with FMI-{fmi}.0" in log, log
    assert "No semantic error" in log, log
    assert "ERROR" not in log, log


@pytest.mark.parametrize("fmi", [2, 3])
def test_model_description_lists_the_interface(fmus, fmi):
    md = fmpy.read_model_description(str(fmus[fmi]))
    names = {v.name: v for v in md.modelVariables}
    for base in ("m", "k", "c", "alpha", "beta", "gamma", "n", "A"):
        assert names[f"{base}[5]"].causality == "parameter"
    for base in ("a", "x", "v", "z", "fs"):
        assert names[f"{base}[1]"].causality == "output"
    assert names["ag"].causality == "input" and names["ag"].unit == "m/s2"
    assert names["k[1]"].unit == "N/m" and names["c[2]"].unit == "N.s/m" and names["fs[1]"].unit == "N"
    assert float(names["k[1]"].start) == 200e3 and float(names["alpha[1]"].start) == 0.2
    assert md.defaultExperiment.stopTime == "4.0" or float(md.defaultExperiment.stopTime) == 4.0
    # no output depends directly on ag; every der(v) does
    ag = names["ag"]
    assert all(ag not in (u.dependencies or []) for u in md.outputs)
    der_v = [u for u in md.derivatives if u.variable.name.startswith("der(v")]
    assert len(der_v) == 5 and all(ag in u.dependencies for u in der_v)
    assert md.coSimulation is not None and md.modelExchange is not None


def test_config_h_lists_the_librarys_parameter_arrays():
    """fmu/config.h's PARAMETER_ARRAYS (the struct, start values, value references and checks of C) holds
    the library's parameter arrays in its order, at the value references the modelDescription gives them."""
    from hysid.building import PARAMETER_ARRAYS
    from hysid.fmuconfig import parameter_arrays, value_references
    assert parameter_arrays() == PARAMETER_ARRAYS
    assert [value_references()[name.upper()] for name in PARAMETER_ARRAYS] == [1000 * (j + 1) for j in range(8)]


@pytest.mark.parametrize("levels", [1, 12])
def test_generated_for_other_sizes(tmp_path, levels):
    path = build_fmu(Building.yielding(levels), 2, tmp_path / "b.fmu")
    if levels == 1:
        assert validate_fmu(str(path)) == []
    else:  # the same generator; fmpy parses each of its 1 440 sensitivity variables' names for 5 s
        fmpy.read_model_description(str(path), validate=True, validate_model_structure=True)
    md = fmpy.read_model_description(str(path))
    assert len(md.derivatives) == 3 * levels and len(md.outputs) == 5 * levels


@pytest.mark.parametrize("fmi", [2, 3])
def test_model_exchange_with_cvode_matches_reference(fmus, fmi, record):
    b = Building.yielding()
    ref = reference_response(as_params(b), record.ag, record.dt)
    a = simulate_me(fmus[fmi], b, record, ACC, rtol=1e-10)
    for i in range(5):
        assert relative_rms(a[:, i], ref["a"][:, i]) <= 1e-6


@pytest.mark.parametrize("fmi", [2, 3])
def test_cosimulation_through_fmpy_simulate(fmus, fmi, sim, record):
    """fmpy's own master holds ag over each step (no input derivatives): compare with our hold run."""
    signal = np.array(list(zip(record.t, record.ag)), dtype=[("time", float), ("ag", float)])
    res = fmpy.simulate_fmu(str(fmus[fmi]), fmi_type="CoSimulation", stop_time=record.duration,
                            output_interval=record.dt, input=signal, output=ACC,
                            start_values={"dag": 0.0} if fmi == 3 else {})
    held = sim.run(Building.paper(), record, interpolation="hold")
    for name in ACC:
        assert np.allclose(res[name], held[name], rtol=0, atol=1e-12 * np.abs(held[name]).max())


def test_second_importer_fmu_container(fmus, sim, record, tmp_path):
    """fmu-manipulation-toolbox's container (its own C master) drives our FMU: same numbers as fmpy."""
    shutil.copy(fmus[2], tmp_path / "IsolatedShearBuilding.fmu")
    rules = ["rule;from_fmu;from_port;to_fmu;to_port", "FMU;IsolatedShearBuilding.fmu;;;",
             "INPUT;;ag;IsolatedShearBuilding.fmu;ag"]
    rules += [f"OUTPUT;IsolatedShearBuilding.fmu;{n};;a{n[2]}" for n in ACC]
    (tmp_path / "box.csv").write_text("\n".join(rules) + "\n")
    out = subprocess.run([str(FMUCONTAINER), "-container", f"box.csv:{record.dt}", "-fmu-directory", str(tmp_path),
                          "-no-auto-output", "-no-auto-input"], capture_output=True, text=True, cwd=tmp_path)
    assert (tmp_path / "box.fmu").is_file(), out.stdout + out.stderr
    signal = np.array(list(zip(record.t, record.ag)), dtype=[("time", float), ("ag", float)])
    res = fmpy.simulate_fmu(str(tmp_path / "box.fmu"), stop_time=record.duration, output_interval=record.dt,
                            input=signal, output=[f"a{i + 1}" for i in range(5)])
    held = sim.run(Building.paper(), record, interpolation="hold")
    for i, name in enumerate(ACC):
        assert np.allclose(res[f"a{i + 1}"], held[name], rtol=0, atol=1e-12 * np.abs(held[name]).max())
        assert np.abs(held[name]).max() > 1.0  # the building really moved


@pytest.mark.parametrize("fmi", [2, 3])
def test_source_fmu_builds_with_fmpy(tmp_path, fmi, sim, record):
    """The sources inside the FMU compile with fmpy's own cmake build and give the same response."""
    from fmpy.build import build_platform_binary
    src = build_fmu(fmi=fmi, out=tmp_path / "src.fmu", binary=False)
    unzipdir = tmp_path / "unzipped"
    fmpy.extract(str(src), str(unzipdir))
    options = {"CMAKE_C_FLAGS:STRING": "-DDISABLE_PREFIX"} if fmi == 3 else None
    (tmp_path / "build").mkdir()
    build_platform_binary(unzipdir, build_dir=tmp_path / "build", cmake_options=options)
    with Simulator(5, fmi, fmu=_zip(unzipdir, tmp_path / "built.fmu")) as other:
        r = other.run(Building.paper(), record)
    ours = sim.run(Building.paper(), record)
    assert relative_rms(r.values, ours.values) < 1e-13


def _zip(root: Path, out: Path) -> Path:
    from hysid.fmubuild import zip_fmu
    return zip_fmu(root, out)


# ---- FMU state, bad parameters, bad calls ----

def _slave(path: Path):
    unzipdir = fmpy.extract(str(path))
    md = fmpy.read_model_description(unzipdir)
    fmu = FMU2Slave(guid=md.guid, modelIdentifier=md.coSimulation.modelIdentifier, unzipDirectory=unzipdir)
    messages = []
    from fmpy.fmi2 import (
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
    )
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(lambda env, name, status, cat, msg: messages.append(msg.decode()))
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
    fmu.instantiate(callbacks=cb)
    fmu._keep = cb
    return fmu, {v.name: v.valueReference for v in md.modelVariables}, messages


def _steps(fmu, vr, ag, t0, dt, k0, n):
    rows = []
    for k in range(k0, k0 + n):
        fmu.setReal([vr["ag"]], [ag[k]])
        fmu.setRealInputDerivatives([vr["ag"]], [1], [(ag[k + 1] - ag[k]) / dt])
        fmu.doStep(t0 + k * dt, dt)
        rows.append(fmu.getReal([vr[n] for n in ACC + ["z[1]"]]))
    return np.array(rows)


def test_fmu_state_round_trip_is_bit_exact(fmus, record):
    fmu, vr, _ = _slave(fmus[2])
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal([vr["beta[1]"], vr["gamma[1]"]], [5000.0, 5000.0])
    fmu.exitInitializationMode()
    ag, dt = record.ag, record.dt
    _steps(fmu, vr, ag, 0.0, dt, 0, 60)
    state = fmu.getFMUstate()
    blob = fmu.serializeFMUstate(state)
    first = _steps(fmu, vr, ag, 0.0, dt, 60, 100)
    fmu.setFMUstate(state)
    again = _steps(fmu, vr, ag, 0.0, dt, 60, 100)
    assert np.array_equal(first, again)
    restored = fmu.deSerializeFMUstate(blob)
    fmu.setFMUstate(restored)
    third = _steps(fmu, vr, ag, 0.0, dt, 60, 100)
    assert np.array_equal(first, third)
    assert np.abs(first).max() > 0
    with pytest.raises(FMICallException):
        fmu.deSerializeFMUstate(blob[:-1])  # truncated state: refused, and the instance is in the error state
    assert fmu.getStatus(0) == 3  # fmi2DoStepStatus: error
    with pytest.raises(FMICallException):
        fmu.doStep(0.0, 0.02)
    fmu.setFMUstate(state)  # the standard's way out of the error state: a state saved before it
    assert np.array_equal(_steps(fmu, vr, ag, 0.0, dt, 60, 100), first)
    fmu.freeFMUstate(state)
    fmu.freeFMUstate(restored)
    fmu.terminate()
    fmu.freeInstance()


@pytest.mark.parametrize("name, value, reason", [
    ("m[1]", 0.0, "mass must be > 0"), ("m[3]", -500.0, "mass must be > 0"), ("n[1]", 0.5, "must be >= 1"),
    ("k[2]", 0.0, "stiffness must be > 0"), ("alpha[1]", 1.5, "[0, 1]"), ("c[1]", -1.0, "damping"),
    ("hmax", 0.0, "internal step must be > 0"), ("tolerance", 0.0, "must lie in (0, 1)"),
    ("tolerance", 1.0, "must lie in (0, 1)"), ("maxSteps", 0.5, "must be >= 1"),
])
def test_bad_parameter_is_refused_with_reason(fmus, name, value, reason):
    fmu, vr, messages = _slave(fmus[2])
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal([vr[name]], [value])
    with pytest.raises(FMICallException) as err:
        fmu.exitInitializationMode()
    assert err.value.status == 3
    assert any(name.split("[")[0] in m and reason in m for m in messages), messages
    fmu.freeInstance()


def test_importer_tolerance_is_the_step_controls(fmus, record):
    """fmi2SetupExperiment's tolerance, when the importer defines it, is co-simulation's: the same response
    as the parameter `tolerance` set to it, another than at the default; a parameter set later wins."""
    fmu, vr, _ = _slave(fmus[2])

    def run(tolerance_defined: float | None, parameter: float | None) -> np.ndarray:
        fmu.reset()
        fmu.setupExperiment(tolerance=tolerance_defined, startTime=0.0)
        fmu.enterInitializationMode()
        fmu.setReal([vr["beta[1]"], vr["gamma[1]"]], [5000.0, 5000.0])
        if parameter is not None:
            fmu.setReal([vr["tolerance"]], [parameter])
        fmu.exitInitializationMode()
        return _steps(fmu, vr, record.ag, 0.0, record.dt, 0, 150)

    default, loose = run(None, None), run(1e-3, None)
    assert np.array_equal(loose, run(None, 1e-3))
    assert not np.array_equal(loose, default)
    assert np.array_equal(run(1e-3, 5e-8), default)
    fmu.freeInstance()


def _initialized(fmu):
    fmu.reset()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_values_are_refused(fmus, value):
    fmu, vr, messages = _slave(fmus[2])
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    with pytest.raises(FMICallException):
        fmu.setReal([vr["k[1]"]], [value])
    _initialized(fmu)
    with pytest.raises(FMICallException):
        fmu.setReal([vr["ag"]], [value])
    _initialized(fmu)
    with pytest.raises(FMICallException):
        fmu.setRealInputDerivatives([vr["ag"]], [2], [value])
    assert sum("non-finite" in m or "not finite" in m for m in messages) == 3, messages
    fmu.freeInstance()


def test_bad_calls_get_error_status(fmus):
    """Every refused call returns fmi2Error and leaves the instance in the error state, where only
    reading, FMU state, reset and freeing remain; reset brings it back."""
    fmu, vr, messages = _slave(fmus[2])
    c = fmu.component
    do_step = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)(
        fmi_function(fmu, "fmi2DoStep"))
    get_real = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p)(
        fmi_function(fmu, "fmi2GetReal"))
    k = (ctypes.c_uint * 1)(vr["k[1]"])
    value = (ctypes.c_double * 1)()

    def failed() -> bool:
        return fmu.getStatus(0) == 3

    assert do_step(c, 0.0, 0.02, 1) == 3 and failed()  # before initialization
    bad_steps = [(0.0, 0.0), (0.0, -0.02), (1.0, 0.02), (0.0, float("nan"))]  # zero, negative, wrong time, NaN
    for t, h in bad_steps:
        _initialized(fmu)
        assert not failed()
        assert do_step(c, t, h, 1) == 3 and failed()
        assert get_real(c, k, 1, value) == 0 and value[0] == 200e3  # reading is still allowed
        with pytest.raises(FMICallException):
            fmu.doStep(0.0, 0.02)  # nothing else is
    fmu.reset()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    assert get_real(c, None, 1, None) == 3 and failed()  # NULL arrays
    for call in (lambda: fmu.setReal([vr["k[1]"]], [1.0]), lambda: fmu.exitInitializationMode()):
        with pytest.raises(FMICallException):
            call()
    unknown = (ctypes.c_uint * 1)(999_999)
    fmu.reset()
    assert get_real(c, unknown, 1, value) == 3 and failed()
    _initialized(fmu)
    with pytest.raises(FMICallException):
        fmu.setReal([vr["k[1]"]], [1.0])  # fixed parameter after initialization
    _initialized(fmu)
    for order in (0, 4):  # ag has derivatives of orders 1 to 3 only
        with pytest.raises(FMICallException):
            fmu.setRealInputDerivatives([vr["ag"]], [order], [1.0])
        _initialized(fmu)
    with pytest.raises(FMICallException):
        fmu.setRealInputDerivatives([vr["k[1]"]], [1], [1.0])
    assert any("unknown value reference 999999" in m for m in messages)
    assert any("fixed parameter" in m for m in messages)
    assert any("orders 1 to 3 of ag" in m for m in messages)
    assert any("fmi2DoStep: not allowed in the current state" in m for m in messages)
    fmu.freeInstance()


def test_fmi_function_is_the_loaded_binary(fmus):
    """The one reliance on fmpy beyond its documented calls (hysid.simulator.fmi_function): `fmu.dll` is
    the ctypes library holding the FMU's binary. If fmpy renames or changes it, this fails first."""
    fmu, vr, _ = _slave(fmus[2])
    assert isinstance(fmu.dll, ctypes.CDLL), "fmpy's FMU classes no longer keep the binary as .dll"
    binary = Path(fmu.unzipDirectory) / "binaries" / fmpy.platform / "IsolatedShearBuilding.so"
    assert Path(fmu.dll._name).resolve() == binary.resolve()
    own = ctypes.CDLL(str(binary))  # the same file, loaded again: the same symbol
    for name in ("fmi2DoStep", "fmi2SetRealInputDerivatives", "fmi2GetReal"):
        assert fmi_function(fmu, name) == ctypes.cast(getattr(own, name), ctypes.c_void_p).value
    fmu.freeInstance()


def test_simulator_reports_the_fmu_reason(sim, record):
    with pytest.raises(SimulationError, match="hmax"):
        sim.run(Building.paper(), record, hmax=-1.0)
    # the work limit: a simulation that needs more internal steps than maxSteps is refused, naming it
    with pytest.raises(StepLimitError, match=r"reaching tolerance 5e-08 takes more internal steps than "
                                             r"maxSteps = 50 \(at t = 0\.\d+ s"):
        sim.run(Building.paper(), record, max_steps=50)
    with pytest.raises(SimulationError, match="needs at least 2 internal steps of at most hmax = 0.01 s, more than "
                                              "the 1 left of maxSteps = 1"):
        sim.run(Building.paper(), record, hmax=0.01, max_steps=1)
    # a Bouc-Wen law that runs away (beta + gamma < 0): refused, not NaN (the response becomes non-finite, or the step
    # falls below what the time resolves first, by the order of rounding)
    runaway = Building.paper()
    runaway.beta[0] = runaway.gamma[0] = -1e9
    with pytest.raises(SimulationError, match="non-finite|runs away"):
        sim.run(runaway, record)
    ok = sim.run(Building.paper(), record)  # and the instance is usable again
    assert np.all(np.isfinite(ok.values))


def test_energy_balance_closes(sim, record):
    """Work of the ground on the structure = kinetic + elastic + hysteretic + viscous energy."""
    b = Building.yielding()
    fine_dt = record.dt / 20  # the same piecewise-linear ag, sampled finer to integrate accurately
    t = np.arange(0, record.duration + fine_dt / 2, fine_dt)
    fine = GroundMotion(np.interp(t, record.t, record.ag), fine_dt)
    r = sim.run(b, fine, input="linear")
    N = b.levels
    x = r.matrix([f"x[{i + 1}]" for i in range(N)])
    v = r.matrix([f"v[{i + 1}]" for i in range(N)])
    z = r.matrix([f"z[{i + 1}]" for i in range(N)])
    d = np.diff(np.column_stack([np.zeros(t.size), x]), axis=1)
    dd = np.diff(np.column_stack([np.zeros(t.size), v]), axis=1)
    from scipy.integrate import simpson
    w_ground = simpson(-(fine.ag[:, None] * v * b.m).sum(axis=1), x=t)
    kinetic = 0.5 * (b.m * v[-1] ** 2).sum()
    elastic = 0.5 * (b.alpha * b.k * d[-1] ** 2).sum()
    hysteretic = simpson(((1 - b.alpha) * b.k * z * dd).sum(axis=1), x=t)
    viscous = simpson((b.c * dd ** 2).sum(axis=1), x=t)
    scale = simpson(np.abs(fine.ag[:, None] * v * b.m).sum(axis=1), x=t)
    assert hysteretic > 0.05 * scale  # the isolator really dissipates
    assert abs(w_ground - (kinetic + elastic + hysteretic + viscous)) <= 1e-6 * scale


def test_built_fmu_defaults_are_its_start_values(tmp_path):
    """An FMU built for a building runs that building when an importer sets no parameter at all."""
    b = Building.yielding(3).with_values({"k[2]": 123e3, "c[3]": 77.0})
    path = build_fmu(b, 2, tmp_path / "b.fmu")
    rec = GroundMotion(np.sin(np.linspace(0, 20, 101)), 0.02)
    signal = np.array(list(zip(rec.t, rec.ag)), dtype=[("time", float), ("ag", float)])
    res = fmpy.simulate_fmu(str(path), stop_time=rec.duration, output_interval=rec.dt, input=signal,
                            output=["a[1]", "a[3]"])
    with Simulator(3, fmu=path) as sim:
        ours = sim.run(b, rec, interpolation="hold")
    # to round-off: the two importers' communication times differ in their last bits, and a yielding story's z in
    # exponential coordinates (fmu/integrator.c, rk_step) carries that about 10 times (1.4e-12 of a[1])
    for name in ("a[1]", "a[3]"):
        assert np.allclose(res[name], ours[name], rtol=0, atol=1e-11 * np.abs(ours[name]).max())


def test_missing_compiler_is_named(tmp_path, monkeypatch):
    from hysid.fmubuild import FMUBuildError
    monkeypatch.setenv("PATH", str(tmp_path))  # no cc, gcc or clang to be found
    monkeypatch.delenv("CC", raising=False)
    with pytest.raises(FMUBuildError, match="no C compiler found: install gcc"):
        build_fmu(out=tmp_path / "x.fmu")
    path = build_fmu(out=tmp_path / "src.fmu", binary=False)  # a source FMU needs none
    assert "sources/model.c" in __import__("zipfile").ZipFile(path).namelist()
