"""Identification: exact recovery, data from another integrator, bounds, errors, sensitivities, statistics."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import as_params
from reference import reference_response

from hysid import Building, GroundMotion, Simulator
from hysid.cli import main
from hysid.demo import initial_guess
from hysid.identification import Options, identify, multistart
from hysid.measurements import write_response_csv
from hysid.problem import PAPER_PARAMETERS, Problem, ProblemError, add_noise
from hysid.records import RecordError
from hysid.sensitivity import ResponseModel

CHANNELS = [f"a[{i}]" for i in range(1, 6)]


def _measure(building: Building, record: GroundMotion, channels=CHANNELS) -> dict[str, np.ndarray]:
    with Simulator(building.levels, outputs=channels) as sim:
        r = sim.run(building, record)
    return {c: r[c] for c in channels}


@pytest.fixture(scope="module")
def paper_data(record):
    return _measure(Building.paper(), record)


def test_noise_free_paper_case_gives_back_all_14(record, paper_data):
    truth = Building.paper()
    guess = initial_guess(truth, np.random.default_rng(1))
    res = identify(Problem.create(guess, record, paper_data, PAPER_PARAMETERS))
    true = np.array([truth.parameters()[n] for n in PAPER_PARAMETERS])
    assert res.converged, res.reason
    err = np.abs(res.values / true - 1)
    assert err.max() <= 1e-6, dict(zip(PAPER_PARAMETERS, err))
    assert np.all(np.isfinite(res.std)) and res.simulations > 0 and res.wall_time > 0
    assert len(res.singular_values) == 14 and res.history[0].lcurve["lambda"].size > 10


def test_data_from_another_integrator(record):
    """Data from the tests' DOP853 model: the identified values differ from the truth by what the
    integrators' difference predicts through the linearized model, J^+ W (y_ref - y_fmu)."""
    truth = Building.yielding()
    ref = reference_response(as_params(truth), record.ag, record.dt)
    measured = {c: ref["a"][:, i] for i, c in enumerate(CHANNELS)}
    fmu = _measure(truth, record)
    problem = Problem.create(initial_guess(truth, np.random.default_rng(2)), record, measured, PAPER_PARAMETERS)
    res = identify(problem)
    assert res.converged, res.reason
    true = np.array([truth.parameters()[n] for n in PAPER_PARAMETERS])
    # the noise levels are estimated with the parameters: the fit weights each channel by 1 / its own
    w = np.array([1 / res.noise_estimate[0][c] for c in CHANNELS])
    with ResponseModel(problem) as model:
        y = model.simulate(true)
        J = model.sensitivities(true, y, "central") * np.tile(w, record.ag.size)[:, None]
    diff = ((problem.data() - np.column_stack([fmu[c] for c in CHANNELS])) * w).ravel()
    predicted = np.linalg.lstsq(J, diff, rcond=None)[0] * problem.scale
    shift = res.values - true
    assert np.abs(diff).max() > 0  # the integrators do differ
    assert np.all(np.abs(shift - predicted) <= 0.05 * np.abs(predicted) + 1e-9 * np.abs(true))
    assert np.abs(shift / true).max() < 1e-4


def test_bounds_hold(record, paper_data):
    guess = Building.paper().with_values({"alpha[1]": 0.5, "k[1]": 150e3})
    problem = Problem.create(guess, record, paper_data, ["k[1]", "alpha[1]", "n[1]"],
                             bounds={"alpha[1]": (0.3, 1.0)})
    res = identify(problem)
    p = res.parameters
    assert p["alpha[1]"] == pytest.approx(0.3, abs=1e-12)  # the truth (0.2) lies outside: held at the bound
    assert p["n[1]"] >= 1.0 and p["k[1]"] > 0
    assert any("alpha[1]" in h.active_bounds for h in res.history)


@pytest.mark.parametrize("change, message", [
    (dict(identify=["q[1]"]), "unknown name"),
    (dict(identify=["k[9]"]), "out of range"),
    (dict(identify=["k[1]", "k[1]"]), "named twice"),
    (dict(measured={"a[7]": np.zeros(201)}), "no such output"),
    (dict(measured={"acc": np.zeros(201)}), "no such output"),
    (dict(measured={"a[1]": np.ones(150)}), "150 samples, the record 201"),
    (dict(measured={"a[1]": np.r_[np.nan, np.ones(200)]}), "non-finite"),
    (dict(measured={"a[1]": np.r_[np.inf, np.ones(200)]}), "non-finite"),
    (dict(bounds={"k[1]": (5.0, 1.0)}), "lower < upper"),
    (dict(bounds={"k[1]": (1e6, 2e6)}), "outside its bounds"),
    (dict(bounds={"c[3]": (0.0, 1.0)}), "not identified"),
    (dict(noise={"a[1]": -1.0}), "positive"),
    (dict(noise={"a[4]": 1.0}), "not measured"),
])
def test_bad_problems_are_refused_with_reason(record, paper_data, change, message):
    args = dict(building=Building.paper(), record=record, measured={"a[1]": paper_data["a[1]"]},
                identify=["k[1]"])
    args.update(change)
    with pytest.raises(ProblemError, match=message):
        Problem.create(**args)


def test_bad_records_are_refused(paper_data):
    with pytest.raises(RecordError, match="dt"):
        GroundMotion(np.ones(201), -0.02)
    with pytest.raises(RecordError, match="non-finite"):
        GroundMotion(np.r_[np.nan, np.ones(200)], 0.02)


def test_sensitivities_against_finer_differences_and_the_reference(record):
    truth = Building.yielding()
    names = ["k[1]", "c[1]", "alpha[1]", "beta[1]", "n[1]", "k[3]"]
    x = np.array([truth.parameters()[n] for n in names])
    lo, hi = np.full(6, -np.inf), np.full(6, np.inf)
    with ResponseModel(Problem.create(truth, record, _measure(truth, record), names)) as model:
        y = model.simulate(x)
        fwd = model.sensitivities(x, y, "forward", scale=x, bounds=(lo, hi))
        cen = model.sensitivities(x, y, "central", scale=x, bounds=(lo, hi))
        fine = model.sensitivities(x, y, "central", rel_step=1e-5, scale=x, bounds=(lo, hi))
    size = np.linalg.norm(fine, axis=0)
    # the |d'| and |z| kinks of the Bouc-Wen law leave the response only about once differentiable in
    # k and n at these steps (seen: 5e-4 between central steps 1e-4 and 1e-5; 1e-7 for c, alpha, beta)
    assert np.all(np.linalg.norm(cen - fine, axis=0) <= 2e-3 * size)
    assert np.all(np.linalg.norm(fwd - fine, axis=0) <= 2e-3 * size)
    # the independent integrator's central differences agree (its own accuracy limits this)
    h = 1e-3
    for j, name in enumerate(names[:3]):
        plus = reference_response(as_params(truth.with_values({name: x[j] * (1 + h)})), record.ag, record.dt)
        minus = reference_response(as_params(truth.with_values({name: x[j] * (1 - h)})), record.ag, record.dt)
        ref_col = ((plus["a"] - minus["a"]) / (2 * h)).ravel()
        assert np.linalg.norm(ref_col - cen[:, j]) <= 1e-3 * np.linalg.norm(ref_col)


def test_threads_give_the_same_sensitivities(record):
    truth = Building.yielding()
    names = PAPER_PARAMETERS
    x = np.array([truth.parameters()[n] for n in names])
    lo, hi = np.full(14, -np.inf), np.full(14, np.inf)
    problem = Problem.create(truth, record, _measure(truth, record), names)
    with ResponseModel(problem) as serial:
        y = serial.simulate(x)
        a = serial.sensitivities(x, y, scale=x, bounds=(lo, hi))
    with ResponseModel(problem, workers=2) as pooled:
        b = pooled.sensitivities(x, y, scale=x, bounds=(lo, hi))
        assert pooled.simulations == 14
    assert np.array_equal(a, b)


def test_standard_errors_match_the_scatter(record):
    """Stiffnesses from 5 % noise over 24 seeds: the reported standard error matches the scatter of the
    estimates, each parameter's ratio inside the chi-square(24) 0.1 %..99.9 % band, and 95 % intervals
    cover the truth in >= 80 % of the cases."""
    from scipy.stats import chi2
    truth = Building.yielding()
    clean = _measure(truth, record)
    names = [f"k[{i}]" for i in range(1, 6)]
    true = np.array([truth.parameters()[n] for n in names])
    estimates, stds, covered = [], [], 0
    rng = np.random.default_rng(7)
    with ResponseModel(Problem.create(truth, record, clean, names)) as model:
        for _ in range(24):
            problem = Problem.create(truth, record, add_noise(clean, 0.05, rng), names)
            res = identify(problem, model=model)
            assert res.converged, res.reason
            estimates.append(res.values)
            stds.append(res.std)
            covered += sum(lo <= t <= hi for t, (lo, hi) in zip(true, map(res.interval, names)))
    ratio = np.sqrt(np.mean(((np.array(estimates) - true) / np.array(stds)) ** 2, axis=0))
    lo, hi = np.sqrt(chi2.ppf([0.001, 0.999], 24) / 24)
    assert np.all((ratio > lo) & (ratio < hi)), (ratio, lo, hi)
    assert covered / (24 * 5) >= 0.8


def test_multistart_finds_the_same_minimum(record, paper_data):
    problem = Problem.create(Building.paper(), record, paper_data, ["k[1]", "k[2]", "c[1]"])
    best, runs = multistart(problem, 3, 0.5, np.random.default_rng(0))
    assert len(runs) == 3 and all(r.converged for r in runs)
    assert all(np.allclose(r.values, [200e3, 240e3, 50.0], rtol=1e-6) for r in runs)
    assert best.cost == min(r.cost for r in runs)


def test_unstable_trial_points_are_rejected_not_propagated(record, paper_data):
    """A start far off (gamma very negative makes the Bouc-Wen law run away) still ends finite."""
    guess = Building.paper().with_values({"gamma[1]": -50.0})
    problem = Problem.create(guess, record, paper_data, ["k[1]", "gamma[1]"])
    res = identify(problem, Options(max_iterations=30))
    assert np.all(np.isfinite(res.values)) and np.isfinite(res.cost)


def test_cli_identify_writes_the_result(tmp_path, record, capsys):
    truth = Building.paper()
    with Simulator(5, outputs=["a[1]", "a[5]"]) as sim:
        write_response_csv(sim.run(truth, record), tmp_path / "m.csv")
    (tmp_path / "b.toml").write_text(truth.with_values({"k[1]": 230e3, "c[2]": 140.0}).to_toml())
    (tmp_path / "t.toml").write_text(truth.to_toml())
    code = main(["identify", "--building", str(tmp_path / "b.toml"), "--measured", str(tmp_path / "m.csv"),
                 "--identify", "k[1],k[2],c[2]", "--out", str(tmp_path / "R.json"), "--workers", "1",
                 "--figures", str(tmp_path / "figs"), "--truth", str(tmp_path / "t.toml"), "--no-progress"])
    assert code == 0
    out = json.loads((tmp_path / "R.json").read_text())
    for key in ("parameters", "std", "converged", "iterations", "simulations"):
        assert key in out
    assert out["converged"] is True and out["parameters"]["k[1]"] == pytest.approx(200e3, rel=1e-6)
    assert out["building"]["k"][0] == pytest.approx(200e3, rel=1e-6)
    for fig in ("fit.png", "lcurve.png", "hysteresis.png", "errors.png"):
        assert (tmp_path / "figs" / fig).stat().st_size > 5000


def test_cli_identify_two_records_and_a_prior(tmp_path, record, capsys):
    """--measured twice (each record its own ground motion and channels) and a per-parameter prior: one
    parameter set from both, the prior in the result, the data share of each parameter."""
    from hysid.synthetic import kanai_tajimi
    truth = Building.paper()
    second = kanai_tajimi(3.0, 0.01, np.random.default_rng(3))
    with Simulator(5, outputs=["a[1]", "a[3]", "a[5]"]) as sim:
        write_response_csv(sim.run(truth, record), tmp_path / "m1.csv")
        write_response_csv(sim.run(truth, second), tmp_path / "m2.csv")
    (tmp_path / "b.toml").write_text(truth.with_values({"k[1]": 230e3, "c[2]": 140.0}).to_toml())
    code = main(["identify", "--building", str(tmp_path / "b.toml"), "--measured", str(tmp_path / "m1.csv"),
                 "--measured", str(tmp_path / "m2.csv"), "--identify", "k[1],k[2],c[2]",
                 "--prior", "k[1]=0.3,k[2]=30%,c[2]=+-50", "--out", str(tmp_path / "R.json"), "--workers", "2",
                 "--no-progress"])
    assert code == 0, capsys.readouterr().out
    out = json.loads((tmp_path / "R.json").read_text())
    assert out["records"] == [str(tmp_path / "m1.csv"), str(tmp_path / "m2.csv")]
    assert len(out["noise_estimate"]) == 2 and out["measured"] == [["a[1]", "a[3]", "a[5]"]] * 2
    assert out["prior"]["std"] == {"k[1]": pytest.approx(69e3), "k[2]": pytest.approx(72e3), "c[2]": 50.0}
    assert out["parameters"]["k[1]"] == pytest.approx(200e3, rel=1e-6)
    assert set(out["data_share"]) == {"k[1]", "k[2]", "c[2]"} and out["data_share"]["k[1]"] > 0.99
    assert "data share" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--identify", "k[1],q[2]"], "unknown name"),
    (["--prior", "k[1]=-1"], "prior of k[1]"),
    (["--measured", "MISSING", "--prior", "0.3"], "cannot read"),
    (["--bounds", "k[1]=abc"], "lower:upper"),
    (["--lambda", "sometimes"], "--lambda"),
    (["--measured", "MISSING"], "cannot read"),
])
def test_cli_identify_bad_input(tmp_path, record, capsys, args, message):
    with Simulator(5, outputs=["a[1]"]) as sim:
        write_response_csv(sim.run(Building.paper(), record), tmp_path / "m.csv")
    base = ["identify", "--measured", str(tmp_path / "m.csv"), "--identify", "k[1]", "--out",
            str(tmp_path / "R.json"), "--workers", "1", "--no-progress"]
    for i in range(0, len(args), 2):
        if args[i] in base:
            base[base.index(args[i]) + 1] = args[i + 1] if args[i + 1] != "MISSING" else str(tmp_path / "none.csv")
        else:
            base += args[i:i + 2]
    assert main(base) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("scale", ["prior std", "start"])
def test_a_start_a_fifth_of_two_stiffnesses_off_reaches_the_global_minimum(scale, monkeypatch):
    """The Bayesian Monte Carlo's seed 46 at 5 % noise (bench/monte_carlo.py's draws): a start 0.16 and 0.18 of the
    true k[2] and k[5], with the prior centred there. Scaled by the prior's std, where it is the larger (Problem's
    rule), the first start reaches the fit that the start at the truth reaches (an independent run), residual white,
    with no restart. Scaled by the start's values (the rule before it, put back here to hold the restarts' rule), the
    first start ends with k[5] on its bound of zero, residual far from white, and the first restart agrees with it:
    that agreement on a story without stiffness is not a best fit, and a later restart reaches the global minimum."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from monte_carlo import CHANNELS, draw_start

    from hysid import Prior, Problem, el_centro
    from hysid.problem import PAPER_PARAMETERS, add_noise
    from hysid.result import Status
    from hysid.sensitivity import ResponseModel

    if scale == "start":
        def by_start(problem: Problem) -> None:
            x0 = problem.initial_values()
            problem.scale = np.where(x0 != 0, np.abs(x0), 1.0)
        monkeypatch.setattr(Problem, "__post_init__", by_start)
    truth, record, names = Building.paper(), el_centro(4.0), PAPER_PARAMETERS
    with Simulator(5, outputs=CHANNELS) as sim:
        r = sim.run(truth, record)
    clean = {c: r[c] for c in CHANNELS}
    true = np.array([truth.parameters()[n] for n in names])
    std = 0.3 * np.abs(true)
    template = Problem.create(truth, record, clean, names)
    lo, hi = (np.array([template.bounds[n][j] for n in names]) for j in (0, 1))
    rng = np.random.default_rng(2076)  # the bench's stream at 5 % noise, to its 47th draw
    for _ in range(47):
        measured, start = add_noise(clean, 0.05, rng), None
        start = draw_start(true, std, lo, hi, rng)
    assert start[1] / true[1] < 0.2 and start[4] / true[4] < 0.2  # the far-off start
    problem = Problem.create(truth.with_values(dict(zip(names, start))), record, measured, names,
                             prior=Prior.independent(names, start, std))
    with ResponseModel(template, workers=2) as model:
        res = identify(problem, Options(workers=2), model)
        check = identify(problem, Options(workers=2), model, start=true)
    assert res.status == Status.CONVERGED and (res.restarts == 0 if scale == "prior std" else res.restarts >= 2), \
        (res.status, res.restarts, res.reason)
    assert res.cost == pytest.approx(check.cost, abs=0.01)
    assert np.all(np.abs(res.values[:5] / true[:5] - 1) < 0.01), res.values[:5] / true[:5]


def test_a_simulator_handed_in_serves_channels_in_any_order(record):
    """The service hands the fit a Simulator collecting its config's channels; a record whose channels come in
    another order is computed channel by channel, not column by column (it once paired x[5] with a[1])."""
    truth = Building.paper()
    with Simulator(5, outputs=["a[1]", "x[5]"]) as sim:
        r = sim.run(truth, record)
        problem = Problem.create(truth, record, {"x[5]": r["x[5]"], "a[1]": r["a[1]"]}, ["k[1]"])
        with ResponseModel(problem, simulator=sim, workers=2) as model:
            y = model.simulate(problem.initial_values())[0]
            S = model.sensitivities(problem.initial_values(), [y], "exact")
    with ResponseModel(problem) as own:  # its own instances, collecting the record's channels in its order
        expected = own.sensitivities(problem.initial_values(), [y], "exact")
    np.testing.assert_array_equal(y, np.column_stack([r["x[5]"], r["a[1]"]]))
    np.testing.assert_array_equal(S, expected)
