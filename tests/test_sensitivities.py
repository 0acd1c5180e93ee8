"""The sensitivities the FMU integrates with the state (fmu/integrator.c): against finite differences of the
discrete solution at a tight tolerance on the accuracy grid, continuous across the kinks of the Bouc-Wen law,
one-sided at n's bound, the same through FMI 2 and FMI 3 and through fmpy's own calls, and what they cost the
identification."""

from __future__ import annotations

import numpy as np
import pytest
from accuracy_grid import CASES, QUICK
from conftest import as_params
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model, FMU2Slave
from reference import reference_response

from hysid import Building, GroundMotion, Simulator, el_centro
from hysid.building import BuildingError
from hysid.demo import initial_guess
from hysid.fmubuild import cached_fmu
from hysid.fmuconfig import sensitivity_columns, sensitivity_name
from hysid.identification import Options, identify
from hysid.problem import PAPER_PARAMETERS, Problem

#: the reference: central differences (forward at n's bound) of the discrete solution at this tolerance
TIGHT = dict(tolerance=1e-12)
#: the agreement asked of every column: this fraction of the reference's norm, beside the differences' own
#: round-off, NOISE of the response's norm over the step (the sensitivities of an isolator that barely
#: yields, 1e-10 of the response for a change of 100 %, are below what differences resolve)
AGREE, NOISE = 1e-4, 1e-12
#: on the whole grid: the step control watches the state, not its sensitivities, and at the default tolerance the
#: columns of the isolators with n = 1.5 are up to 2.2e-4 off (2e-5 at tolerance 1e-9, 1.5e-6 at 1e-11)
AGREE_GRID = 3e-4
ISOLATOR = ["k[1]", "c[1]", "alpha[1]", "beta[1]", "gamma[1]", "n[1]", "A[1]", "m[1]"]
#: the default suite's share of them (the whole list on the whole grid is a slow test)
QUICK_NAMES = ["k[1]", "c[1]", "alpha[1]", "beta[1]", "n[1]"]


#: the model's domain where a parameter's differences are one-sided: (array, lower bound, upper bound)
DOMAIN = {"n": (1.0, np.inf), "alpha": (0.0, 1.0)}


def reference_column(sim: Simulator, v: np.ndarray, record: GroundMotion, name: str,
                     steps: tuple[float, ...] = (1e-7,)) -> tuple[np.ndarray, float, np.ndarray]:
    """d outputs / d `name` by differences of tight-tolerance runs, their step and their own spread: central, at
    a step of `steps` times the value (of 1 for the dimensionless ones; the stiff corners need so small a step),
    one-sided where the model's domain ends (n = 1, alpha = 0 or 1). With several steps, the two neighbours that
    agree best (the classic choice between truncation and round-off): the larger's difference, and the two's
    difference as its spread; with one, no spread."""
    j = sim.parameter_names.index(name)
    array = name.split("[")[0]
    lower, upper = DOMAIN.get(array, (-np.inf, np.inf))
    out = []
    for step in steps:
        h = step * (max(abs(v[j]), 1.0) if array in ("alpha", "n", "A") else abs(v[j]))
        up, down = v.copy(), v.copy()
        up[j] = v[j] + h if v[j] + h <= upper else v[j]
        down[j] = v[j] - h if v[j] - h >= lower else v[j]
        out.append(((sim.run_parameters(up, record, **TIGHT).values -
                     sim.run_parameters(down, record, **TIGHT).values) / (up[j] - down[j]), up[j] - down[j]))
    if len(out) == 1:
        return out[0][0], out[0][1], np.zeros_like(out[0][0])
    best = min(range(len(out) - 1), key=lambda i: np.linalg.norm(out[i][0] - out[i + 1][0]))
    return out[best][0], out[best][1], out[best][0] - out[best + 1][0]


def _grid_case(case, isolator: list[str], steps: tuple[float, ...] = (1e-7,), agree: float = AGREE) -> None:
    building, record = case.building(), case.ground_motion()
    names = isolator + [f"k[{building.levels}]"] + (["alpha[4]", "n[4]"] if building.levels == 8 else [])
    outputs = {o: [f"{o}[{i + 1}]" for i in range(building.levels)] for o in ("a", "x", "fs")}
    with Simulator(building.levels, outputs=[n for names_ in outputs.values() for n in names_]) as sim:
        v = sim.parameter_vector(building)
        response, S = sim.run_sensitivities(v, record, names)
        for c, name in enumerate(names):
            ref, h, spread = reference_column(sim, v, record, name, steps)
            for o, of in outputs.items():  # each output array against its own norms
                cols = [sim.outputs.index(n) for n in of]
                y, r = np.linalg.norm(response.values[:, cols]), ref[:, cols]
                err = np.linalg.norm(S[:, cols, c] - r)
                assert err <= agree * np.linalg.norm(r) + NOISE * y / h + np.linalg.norm(spread[:, cols]), \
                    f"{case.name}, d {o} / d {name}: off by {err / np.linalg.norm(r):.1e} of its norm"


@pytest.mark.parametrize("case", QUICK, ids=lambda c: c.name)
def test_sensitivities_agree_with_differences_on_the_accuracy_grid(case):
    """The floor accelerations, displacements and restoring forces by the isolator's k, c, alpha, beta, n and a
    top story's k within AGREE of the tight-tolerance differences of the discrete solution (the grid's stiff
    corners: n = 1 with beta + gamma = 1e4 at 1.5 g, n = 1.5, an 8-level building with a second Bouc-Wen story)."""
    _grid_case(case, QUICK_NAMES)


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_sensitivities_agree_on_the_whole_grid(case):
    """Every parameter of the isolator on every case of the accuracy grid within AGREE_GRID, against differences at
    the steps 1e-5 to 1e-8 (at beta + gamma = 1e5 and 1.5 g the differences at 1e-7 are round-off: 3e-3 from these
    sensitivities, 4e-5 at 1e-5; at 1e4 the step must be small)."""
    _grid_case(case, ISOLATOR, (1e-5, 1e-6, 1e-7, 1e-8), AGREE_GRID)


def test_the_column_in_alpha_at_alpha_1():
    """At alpha = 1 a story's z moves no force, yet the column in alpha is k (d - z): its z is integrated as a
    yielding story's when that column is asked for. Against differences of the independent model (tests/reference.py,
    alpha 1 and 1 - 1e-5): within 1e-4 (1.2e-3 when that z was not watched; 2.3e3 on the stiff corner, 8 levels at
    1.5 g, beta + gamma = 1e5)."""
    b = Building.paper()
    b.alpha[0], b.beta[0], b.gamma[0], b.n[0] = 1.0, 5000.0, 5000.0, 2.0
    record = el_centro(4.0)
    record = record.scaled(0.3 * 9.80665 / np.abs(record.ag).max())
    with Simulator(5, outputs=[f"a[{i + 1}]" for i in range(5)]) as sim:
        _, S = sim.run_sensitivities(sim.parameter_vector(b), record, ["alpha[1]"])
    below = Building.from_dict(b.to_dict())
    below.alpha[0] = 1.0 - 1e-5
    runs = [reference_response(as_params(x), record.ag, record.dt, rtol=1e-12, atol=1e-15, kinks=True)["a"]
            for x in (b, below)]
    reference = (runs[0] - runs[1]) / 1e-5
    assert np.linalg.norm(S[:, :, 0] - reference) <= 1e-4 * np.linalg.norm(reference)


def test_sensitivities_are_continuous_across_a_kink():
    """Sampled every 0.5 ms through the isolator's velocity reversals and the zero crossings of z (n = 1.5,
    where |z|^n ln|z| enters the derivative in n), no sensitivity jumps: its change over the sample that holds a
    kink is within twice the largest change over the ten samples on either side (a jump of the Jacobian alone
    bends them: 1.3 at most here; a jump of 1 % of a sensitivity's range would be 10 to 100 times that)."""
    b = Building.yielding()
    b.n[0], b.beta[0], b.gamma[0] = 1.5, 3000.0, 1000.0
    fine = el_centro(4.0)
    t = np.arange(0.0, 4.0, 5e-4)
    record = GroundMotion(np.interp(t, fine.t, fine.ag), 5e-4, "El Centro every 0.5 ms")
    names = ["k[1]", "alpha[1]", "beta[1]", "n[1]"]
    with Simulator(5, outputs=["v[1]", "z[1]", "a[1]"]) as sim:
        response, S = sim.run_sensitivities(sim.parameter_vector(b), record, names)
    v, z = response["v[1]"], response["z[1]"]
    kinks = np.flatnonzero((np.sign(v[1:]) != np.sign(v[:-1])) | (np.sign(z[1:]) != np.sign(z[:-1])))
    assert kinks.size >= 10, "the record crosses the isolator's kinks"
    for c, name in enumerate(names):
        for o, output in enumerate(("v[1]", "z[1]", "a[1]")):
            steps = np.abs(np.diff(S[:, o, c]))
            for k in kinks:
                near = np.r_[steps[max(k - 10, 0):max(k - 1, 0)], steps[k + 2:k + 11]]
                assert steps[k] <= 2 * near.max(), \
                    f"d {output} / d {name} jumps at t = {t[k]:.4f} s: {steps[k]:.2e} against {near.max():.2e} nearby"


def test_fmi3_gives_the_same_sensitivities_and_the_base_response_is_unchanged():
    """FMI 3 steps through the same C as FMI 2; a run with sensitivities computes the very response of a
    run without them (the sensitivities follow the state's steps, they do not choose them)."""
    b, record = Building.yielding(), el_centro(2.0)
    out = {}
    for fmi in (2, 3):
        with Simulator(5, fmi, outputs=["a[1]", "x[5]", "fs[1]"]) as sim:
            v = sim.parameter_vector(b)
            plain = sim.run_parameters(v, record).values
            response, out[fmi] = sim.run_sensitivities(v, record, ["k[1]", "beta[1]", "c[3]"])
            np.testing.assert_array_equal(response.values, plain)
    np.testing.assert_allclose(out[3], out[2], rtol=0, atol=1e-12 * np.abs(out[2]).max())


def test_sensitivity_variables_through_fmpys_own_calls(tmp_path, capfd):
    """What another simulator's optimizer sees: set sensitivityParameter[1..] before initialization ends, step,
    read d<output>dp[i,j]: the same numbers as hysid's record loop (a second path into the same FMU); a value
    that is no parameter's value reference is refused, naming the variable; Model Exchange refuses to read
    them, saying co-simulation integrates them."""
    b, record = Building.yielding(), el_centro(1.0)
    names = ["k[1]", "alpha[1]"]
    with Simulator(5, outputs=["a[2]"]) as sim:
        _, S = sim.run_sensitivities(sim.parameter_vector(b), record, names, input="hold")
    path = cached_fmu(5, 2)
    unzipped = extract(str(path), str(tmp_path / "fmu"))
    md = read_model_description(unzipped)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    assert sum(name.startswith("sensitivityParameter[") for name in vr) == sensitivity_columns(5)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier)
    fmu.instantiate()
    try:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        params = b.parameters()
        fmu.setReal([vr[n] for n in params], list(params.values()))
        fmu.setReal([vr["sensitivityParameter[1]"], vr["sensitivityParameter[2]"]], [float(vr[n]) for n in names])
        fmu.exitInitializationMode()
        read = [vr[sensitivity_name("a[2]", j + 1)] for j in range(2)]
        got = [fmu.getReal(read)]
        for k in range(record.ag.size - 1):
            fmu.setReal([vr["ag"]], [record.ag[k]])
            fmu.doStep(record.t[k], record.dt)
            got.append(fmu.getReal(read))
        np.testing.assert_allclose(np.array(got), S[:, 0, :], rtol=0, atol=1e-12 * np.abs(S).max())
        fmu.reset()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.setReal([vr["sensitivityParameter[1]"]], [float(vr["k[1]"]) + 0.5])
        with pytest.raises(FMICallException):
            fmu.exitInitializationMode()
        refusal = "parameter sensitivityParameter[1] = 2000.5: must be 0 (off) or the value reference"
        assert refusal in capfd.readouterr().out
    finally:
        fmu.freeInstance()
    me = FMU2Model(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.modelExchange.modelIdentifier)
    me.instantiate()
    try:
        me.setupExperiment(startTime=0.0)
        me.enterInitializationMode()
        me.exitInitializationMode()
        with pytest.raises(FMICallException):
            me.getReal([vr[sensitivity_name("a[1]", 1)]])
        assert "is a sensitivity, integrated by co-simulation only" in capfd.readouterr().out
    finally:
        me.freeInstance()
    with Simulator(5) as sim:
        with pytest.raises(BuildingError, match="q"):
            sim.run_sensitivities(sim.parameter_vector(b), record, ["q[1]"])


def test_more_parameters_than_columns_take_more_runs():
    """A building of 8 levels has 64 parameters and the FMU 24 columns: asking for all of them takes three runs,
    and each column is the one a run of it alone gives, output by output; no parameter asks for a plain run."""
    b, record = Building.yielding(8), el_centro(1.0)
    names = [f"{a}[{i + 1}]" for a in ("m", "k", "c", "alpha", "beta", "gamma", "n", "A") for i in range(8)]
    with Simulator(8, outputs=["a[8]", "x[3]"]) as sim:
        v = sim.parameter_vector(b)
        _, S = sim.run_sensitivities(v, record, names)
        for name in ("m[1]", "A[8]"):
            _, alone = sim.run_sensitivities(v, record, [name])
            np.testing.assert_array_equal(S[:, :, names.index(name)], alone[:, :, 0])
        response, none = sim.run_sensitivities(v, record, [])
        assert none.shape == (record.ag.size, 2, 0)
        np.testing.assert_array_equal(response.values, sim.run_parameters(v, record).values)
        with pytest.raises(ValueError, match="takes 64"):
            sim.run_parameters(v[:-1], record)


def test_identification_with_exact_sensitivities_reaches_the_finite_differences_estimate(record):
    """The paper's case from the demo's first guess: the FMU's sensitivities and today's finite differences
    reach the truth alike (noise-free data), the exact ones in fewer FMU runs."""
    truth = Building.paper()
    channels = [f"a[{i}]" for i in range(1, 6)]
    with Simulator(5, outputs=channels) as sim:
        r = sim.run(truth, record)
    problem = Problem.create(initial_guess(truth, np.random.default_rng(1)), record, {c: r[c] for c in channels},
                             PAPER_PARAMETERS)
    true = np.array([truth.parameters()[n] for n in PAPER_PARAMETERS])
    results = {m: identify(problem, Options(differences=m, progress=False, workers=1)) for m in ("exact", "auto")}
    for method, res in results.items():
        assert np.max(np.abs(res.values / true - 1)) < 1e-5, method
    assert results["exact"].simulations < results["auto"].simulations
