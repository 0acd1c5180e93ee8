"""The runner: the C record loop, threads, the reconstruction of ag between samples, and what an importer
that gives only the value or only the first derivative of ag gets."""

from __future__ import annotations

import ctypes
import threading

import fmpy
import numpy as np
import pytest
from conftest import as_params
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from reference import reference_response, relative_rms
from scipy.interpolate import CubicSpline

from hysid import Building, GroundMotion, SimulationError, Simulator
from hysid.simulator import (
    RecordRun,
    _record_loop,
    input_derivatives,
    record_run_mismatches,
)

ACC = [f"a[{i + 1}]" for i in range(5)]


def test_threads_give_bit_identical_results(record):
    """One Simulator per thread, two threads at once: every response equals the serial one bit for bit."""
    buildings = [Building.yielding(), Building.paper(), Building.yielding().with_values({"k[2]": 2.5e5})]
    with Simulator(5) as sim:
        serial = [sim.run(b, record).values for b in buildings]
    results: dict[tuple[int, int], np.ndarray] = {}
    errors: list[BaseException] = []

    def work(worker: int) -> None:
        try:
            with Simulator(5) as own:
                for repeat in range(3):
                    for j, b in enumerate(buildings[worker:] + buildings[:worker]):
                        results[worker, repeat, (j + worker) % len(buildings)] = own.run(b, record).values
        except BaseException as exc:  # reported below: a thread's exception would vanish otherwise
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(w,)) for w in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    assert len(results) == 2 * 3 * len(buildings)
    for (_, _, j), values in results.items():
        assert np.array_equal(values, serial[j])


def test_a_record_releases_the_gil():
    """While one thread runs a long record in the C loop, Python code in another thread keeps running."""
    long_record = GroundMotion(np.sin(np.arange(100_001) * 0.05), 0.02)
    with Simulator(5, outputs=["a[1]"]) as sim:
        sim.run(Building.yielding(), GroundMotion(long_record.ag[:100], 0.02))  # loaded and warm
        done = threading.Event()
        counts = []

        def run() -> None:
            sim.run(Building.yielding(), long_record)
            done.set()

        thread = threading.Thread(target=run)
        thread.start()
        n = 0
        while not done.is_set():
            n += 1
        thread.join()
        counts.append(n)
    # with the GIL held through the call this loop could only run before and after it (a few
    # thousand iterations); released, it spins all through the ~0.3 s of stepping
    assert counts[0] > 100_000, counts


@pytest.mark.parametrize("kind, bc", [("cubic", "not-a-knot"), ("natural", "natural")])
def test_input_derivatives_are_scipys_spline(record, kind, bc):
    """The record loop's reconstruction is the cubic spline scipy computes through the same samples."""
    d = input_derivatives(record, kind)
    spline = CubicSpline(record.t, record.ag, bc_type=bc)
    expected = np.column_stack([spline.c[2], 2 * spline.c[1], 6 * spline.c[0]])[: record.ag.size - 1]
    assert np.allclose(d, expected, rtol=0, atol=1e-9 * np.abs(expected).max(axis=0))
    assert np.array_equal(input_derivatives(record, "linear")[:, 0], np.diff(record.ag) / record.dt)


def test_unknown_input_is_refused(sim, record):
    with pytest.raises(ValueError, match="input must be one of"):
        sim.run(Building.paper(), record, input="quadratic")
    with pytest.raises(ValueError, match="disagree"):
        sim.run(Building.paper(), record, input="linear", interpolation="hold")
    assert np.array_equal(sim.run(Building.paper(), record, interpolation="hold").values,
                          sim.run(Building.paper(), record, input="hold").values)


@pytest.mark.parametrize("fmi", [2, 3])
def test_cubic_matches_reference(record, fmi):
    """The default input, the not-a-knot spline, against DOP853 driven by scipy's spline."""
    b = Building.yielding()
    ref = reference_response(as_params(b), record.ag, record.dt, input="cubic")
    with Simulator(5, fmi) as s:
        r = s.run(b, record)
    assert s.input == "cubic"
    for i in range(5):
        assert relative_rms(r[f"a[{i + 1}]"], ref["a"][:, i]) <= 1e-6
    # and the cubic is not the linear reconstruction: they differ by about 1 % on this record
    lin = reference_response(as_params(b), record.ag, record.dt, input="linear")
    assert relative_rms(lin["a"][:, 0], ref["a"][:, 0]) > 3e-3


def _fmpy_slave(path, fmi):
    unzipdir = fmpy.extract(str(path))
    md = fmpy.read_model_description(unzipdir)
    cls = FMU2Slave if fmi == 2 else FMU3Slave
    fmu = cls(guid=md.guid, modelIdentifier=md.coSimulation.modelIdentifier, unzipDirectory=unzipdir)
    fmu.instantiate()
    vr = {v.name: v.valueReference for v in md.modelVariables}
    if fmi == 2:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
    else:
        fmu.enterInitializationMode(startTime=0.0)
    return fmu, vr


@pytest.mark.parametrize("fmi", [2, 3])
@pytest.mark.parametrize("order", [0, 1, 3])
def test_importer_giving_some_derivatives(fmus, record, fmi, order):
    """An importer through fmpy's own calls giving ag alone, ag and its rate, or all three derivatives
    gets the hold, linear and cubic responses of the runner."""
    fmu, vr = _fmpy_slave(fmus[fmi], fmi)
    fmu.exitInitializationMode()
    d = input_derivatives(record, "cubic" if order == 3 else "linear")
    ag, dt = record.ag, record.dt
    out = [vr[n] for n in ACC]
    rows = [fmu.getReal(out) if fmi == 2 else fmu.getFloat64(out)]
    for k in range(ag.size - 1):
        if fmi == 2:
            fmu.setReal([vr["ag"]], [ag[k]])
            if order:
                fmu.setRealInputDerivatives([vr["ag"]] * order, list(range(1, order + 1)), list(d[k, :order]))
            fmu.doStep(k * dt, dt)
            rows.append(fmu.getReal(out))
        else:
            names = ["ag", "dag", "d2ag", "d3ag"][: order + 1]
            fmu.setFloat64([vr[n] for n in names], [ag[k], *d[k, :order]])
            fmu.doStep(k * dt, dt)
            rows.append(fmu.getFloat64(out))
    fmu.terminate()
    fmu.freeInstance()
    with Simulator(5, fmi) as s:
        ours = s.run(Building.paper(), record, input={0: "hold", 1: "linear", 3: "cubic"}[order])
    assert np.allclose(np.array(rows), ours.matrix(ACC), rtol=0, atol=1e-12 * np.abs(ours.values).max())


def test_fmi3_without_derivative_inputs_is_named(tmp_path, record):
    """A runner asked for cubic input on an FMU that lacks d2ag says so instead of holding ag."""
    import shutil
    import zipfile

    from hysid.fmubuild import build_fmu
    good = build_fmu(fmi=3, out=tmp_path / "good.fmu", windows=False)
    bad = tmp_path / "bad.fmu"
    with zipfile.ZipFile(good) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.namelist():
            data = zin.read(item)
            if item == "modelDescription.xml":
                text = data.decode()
                start = text.index('<Float64 name="d2ag"')
                text = text[:start] + text[text.index("/>", text.index('<Float64 name="d3ag"')) + 2:]
                data = text.encode()
            zout.writestr(item, data)
    with Simulator(5, 3, fmu=bad) as s:
        with pytest.raises(SimulationError, match="d2ag"):
            s.run(Building.paper(), record, input="cubic")
        assert np.isfinite(s.run(Building.paper(), record, input="linear").values).all()
    shutil.rmtree(tmp_path, ignore_errors=True)


def test_failure_names_the_sample(sim, record):
    runaway = Building.paper()
    runaway.beta[0] = runaway.gamma[0] = -1e9
    with pytest.raises(SimulationError, match=r"doStep at sample \d+, t = [0-9.]+ s"):
        sim.run(runaway, record)


def test_a_bouc_wen_law_that_runs_away_is_refused_where_it_does():
    """beta = -gamma / 2: loading saturates z at (2A / gamma)^(1/n), beyond the (2A / (3 gamma))^(1/n) past which z
    unloading grows as |z|^n, to infinity in finite time (beta = 0, the identification's bound, gets there on
    round-off: a fit of 1 s late data did, bench/verdicts.py's B). The step then falls below what the time can
    resolve; the run is refused there, naming the story, instead of after maxSteps = 1e7 steps of no progress (11-20
    s a run). Started at its fourth sample, as a record at any time may be: the same. beta = gamma, the paper's,
    holds z bounded, and the same run goes through."""
    from hysid.synthetic import kanai_tajimi
    b = Building(m=[900.0, 700.0, 600.0, 450.0], k=[4.5e4, 1.8e5, 5.5e5, 1.4e5], c=[77.0, 106.0, 214.0, 124.0],
                 alpha=[0.13, 1, 1, 1], beta=[-1944.0, 0.5, 0.5, 0.5], gamma=[3888.0, 0.5, 0.5, 0.5],
                 n=[1.46, 2, 2, 2])
    record = kanai_tajimi(6.0, 0.01, np.random.default_rng(2000), pga_g=0.3)
    late = GroundMotion(record.ag[3:], record.dt, t0=1e9)
    with Simulator(4) as s:
        for rec in (record, late):
            with pytest.raises(SimulationError, match=r"the response runs away at t = [0-9.e+]+ s.*z\[1\] = "
                                                      r"[-+]?[0-9.]+e\+"):
                s.run(b, rec)
        b.beta[0] = b.gamma[0]
        assert np.all(np.isfinite(s.run(b, record)["a[1]"]))


def test_continuous_multisine_at_750_hz():
    """A one-story n = 1 Bouc-Wen system (32 Hz, yielding at 0.1 mm) under a continuous multisine
    (40 tones, 5-40 Hz) sampled at 750 Hz: the cubic reconstruction reproduces the response to the
    continuous input within 1e-5 relative RMS, the linear one misses it by about 2e-3."""
    b = Building(m=[500.0], k=[2e7], c=[1e4], alpha=[0.2], beta=[5000.0], gamma=[5000.0], n=[1.0])
    f = np.linspace(5.0, 40.0, 40)
    phase = -np.pi * np.arange(1, f.size + 1) ** 2 / f.size  # Schroeder phases: a low crest factor

    def agfun(t):
        return 5.0 * np.sum(np.sin(2 * np.pi * f * t + phase)) / np.sqrt(f.size / 2)

    dt = 1 / 750
    record = GroundMotion(np.array([agfun(t) for t in dt * np.arange(451)]), dt)
    ref = reference_response(as_params(b), record.ag, dt, rtol=1e-12, atol=1e-15, agfun=agfun, kinks=True)
    with Simulator(1) as s:
        # short internal steps, so that what is measured is the input's reconstruction, not the integrator
        errors = {form: relative_rms(s.run(b, record, input=form, hmax=dt / 4)["a[1]"], ref["a"][:, 0])
                  for form in ("cubic", "linear")}
    assert errors["cubic"] <= 1e-5, errors
    assert 1e-3 <= errors["linear"] <= 5e-3, errors


def test_cli_simulate_names_the_work_limit(tmp_path, capsys):
    """`hysid simulate` that cannot reach the tolerance within the FMU's work limit says so, naming the
    tolerance and the limit, and writes nothing."""
    from hysid.cli import main
    out = tmp_path / "r.csv"
    assert main(["simulate", "--tolerance", "1e-9", "--max-steps", "100", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "cannot reach the tolerance 1e-09 within the FMU's work limit of 100 internal steps (parameter maxSteps)" \
        in err, err
    assert not out.exists()


def test_cli_simulate_input(tmp_path, record):
    """`hysid simulate --input` reaches the runner: the CSV holds the cubic or the linear response."""
    from hysid.cli import main
    written = {}
    for form in ("cubic", "linear"):
        out = tmp_path / f"{form}.csv"
        assert main(["simulate", "--duration", "4", "--input", form, "--out", str(out)]) == 0
        written[form] = np.loadtxt(out, delimiter=",", skiprows=1)[:, 2:]
    with Simulator(5) as s:
        for form, values in written.items():
            assert np.array_equal(values, s.run(Building.paper(), record, input=form).values)
    assert not np.allclose(written["cubic"], written["linear"], rtol=1e-3)


def test_record_run_mirror_is_the_c_struct():
    """hysid.simulator.RecordRun lays out every field where fmu/record_loop.h's RecordRun has it (the
    library reports offsetof and sizeof of each); a mirror that disagrees is caught."""
    lib = _record_loop()
    assert record_run_mismatches(lib) == []
    fields = RecordRun._fields_

    class Swapped(ctypes.Structure):
        _fields_ = [fields[0], fields[2], fields[1], *fields[3:]]

    class Narrow(ctypes.Structure):  # failedStep as an int, not a long
        _fields_ = [*fields[:-2], ("failedStep", ctypes.c_int), fields[-1]]

    class Short(ctypes.Structure):
        _fields_ = fields[:-1]

    assert any("field 1" in p for p in record_run_mismatches(lib, Swapped))
    assert record_run_mismatches(lib, Narrow)
    assert any("fields" in p for p in record_run_mismatches(lib, Short))
