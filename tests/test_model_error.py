"""Data the model cannot reproduce (hysid.departures): the best fit with its status and honest uncertainty,
and a monitor that neither breaks nor raises false alarms when the model is not exact. The full study (12
records per departure, 20 monitored, a 3 % loss) is bench/model_error.py, recorded in docs/performance.md."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy import signal
from test_prior import LinearModel

from hysid import Building, GroundMotion, Options, Problem, Simulator, Status, identify
from hysid.building import Masses
from hysid.departures import measured
from hysid.estimate import Estimate
from hysid.measurements import load_measured
from hysid.problem import PAPER_PARAMETERS, Prior
from hysid.result import Stop
from hysid.sequential import (
    BLOCK_P,
    LAG,
    LEARN,
    Monitor,
    MonitorSettings,
    Observation,
    Posterior,
    block_consistency,
    block_posterior,
    bounded_step,
    deflated,
    estimate_variability,
    explained_by_record,
    jeffrey,
    spd,
    update,
)
from hysid.start import data_prior, fitted_parameters, identify_from_data
from hysid.synthetic import kanai_tajimi

CHANNELS = [f"a[{i}]" for i in range(1, 6)]


@pytest.fixture(scope="module")
def coupled():
    """A 4 s Kanai-Tajimi record of the paper's building with a spring between levels 2 and 4 (5 % of a story's
    stiffness) and 5 % white noise: a departure no parameter set of the model reproduces."""
    record = kanai_tajimi(4.0, 0.02, np.random.default_rng(31))
    return record, measured("coupling", Building.paper(), record, seed=3, noise=0.05)


def test_a_misfit_every_start_agrees_on_is_the_best_fit_and_says_how_good_it_is(coupled):
    record, data = coupled
    problem = Problem.create(Building.paper(), record, data, PAPER_PARAMETERS, prior=0.3)
    ar = identify(problem, Options(workers=2, noise_model="ar"))
    white = identify(problem, Options(workers=2, noise_model="white"))
    assert ar.status == Status.BEST_FIT and ar.converged and ar.restarts == 1  # a second start agreed
    assert not ar.model_error.describes_data and "does not describe the data fully" in ar.model_error.summary()
    channels = ar.model_error.channels
    # white noise: rho1 about 0 and a correlation time of half a sample; the spring shows in most channels
    assert all(0.5 < ch.explained < 1.0 for ch in channels)
    assert sum(ch.rho1 > 0.3 and ch.correlation_time > 0.75 * record.dt and ch.ar_order > 0 for ch in channels) >= 3
    # one estimate, two uncertainties: the correlated residual's is wider
    assert np.array_equal(ar.values, white.values)
    ks = [ar.names.index(f"k[{i}]") for i in range(1, 6)]
    assert np.all(ar.std[ks] > 1.2 * white.std[ks]), ar.std[ks] / white.std[ks]
    assert [ar.noise_model[0][c]["order"] for c in CHANNELS] == [ch.ar_order for ch in channels]


def test_white_data_give_what_the_white_noise_model_gives():
    """The noise model only enters where the residual is not white: data of the model itself are untouched."""
    truth, record = Building.paper(), kanai_tajimi(4.0, 0.02, np.random.default_rng(32))
    data = measured("white-noise", truth, record, seed=4)
    problem = Problem.create(truth, record, data, PAPER_PARAMETERS, prior=0.3)
    a = identify(problem, Options(workers=2, noise_model="ar")).to_dict()
    b = identify(problem, Options(workers=2, noise_model="white")).to_dict()
    assert a["status_name"] == "converged"
    for key in ("parameters", "std", "covariance", "interval", "cost", "iterations", "simulations"):
        assert a[key] == b[key], key


def test_the_std_of_a_fit_with_correlated_errors_matches_its_scatter():
    """A model linear in its parameters, AR(1) errors (phi 0.8) and no prior: over 200 noise draws the estimates
    scatter as the noise model's std says, to within the project's calibration band 0.8-1.25 (seen: 1.00-1.16;
    the AR coefficient estimated from a fit's residual is a little low), where the white-noise std is 2-3 times
    too small."""
    rng = np.random.default_rng(33)
    n, names = 400, ["k[1]", "k[2]", "c[1]"]
    truth = np.array([2.0e5, 2.4e5, 50.0])
    t = np.arange(n) * 0.02
    H = np.column_stack([np.sin(2 * np.pi * 0.7 * t), np.cos(2 * np.pi * 1.1 * t), t / t[-1]]) / [1e4, 1e4, 10.0]
    record = GroundMotion(np.ones(n), 0.02)
    estimates, stds = [], {"ar": [], "white": []}
    for _ in range(200):
        e = signal.lfilter([1.0], [1.0, -0.8], rng.standard_normal(n + 300))[300:]
        y = H @ truth + 0.5 * e
        problem = Problem.create(Building.paper().with_values(dict(zip(names, truth))), record, {"a[1]": y}, names)
        for model in ("ar", "white"):
            res = identify(problem, Options(continuation=0.0, geodesic=False, noise_model=model, profile=()),
                           LinearModel([H], [1]))
            stds[model].append(res.std)
        estimates.append(res.values)
    scatter = np.sqrt(np.mean((np.array(estimates) - truth) ** 2, axis=0))
    ratio = scatter / np.mean(stds["ar"], axis=0)
    assert np.all((ratio > 0.8) & (ratio < 1.25)), ratio
    assert np.all(scatter / np.mean(stds["white"], axis=0) > 2.0)


def test_identify_exits_three_for_a_best_fit_and_says_the_model_falls_short(coupled, tmp_path):
    record, data = coupled
    path = tmp_path / "m.csv"
    np.savetxt(path, np.column_stack([record.t, record.ag, *[data[c] for c in CHANNELS]]), delimiter=",",
               header="t,ag," + ",".join(CHANNELS), comments="")
    out = subprocess.run([sys.executable, "-m", "hysid.cli", "identify", "--measured", str(path), "--no-progress",
                          "--workers", "2", "--out", str(tmp_path / "r.json")], capture_output=True, text=True)
    # a best fit has an exit code of its own (3: a script tells it from a converged fit), 0 with --accept; the
    # verdict on stderr
    assert out.returncode == 3, out.stderr
    assert "status best fit (model error" in out.stdout and "hysid: warning: best fit" in out.stderr
    assert "the model does not describe the data fully" in out.stderr
    again = subprocess.run([sys.executable, "-m", "hysid.cli", "identify", "--measured", str(path), "--no-progress",
                            "--workers", "2", "--out", str(tmp_path / "r.json"), "--accept"], capture_output=True,
                           text=True)
    assert again.returncode == 0, again.stderr


def test_the_bouc_wen_benchmark_regenerated_converges():
    """Noel & Schoukens' (2016) Bouc-Wen benchmark in this project's form (m 2 kg, c 10 N.s/m, k_L 5e4 N/m, the
    hysteretic force with alpha_NS 5e4 N/m, beta_NS 1e3, gamma_NS 0.8, delta_NS -1.1, nu 1: k = 1e5, alpha = 0.5,
    beta = 800, gamma = -1100), a random-phase multisine force of 50 N RMS to 150 Hz at 750 Hz, regenerated
    noise-free by a second integrator (DOP853, 10 times finer) and an offline decimation filter: the model cannot
    make the fit exact, and its best fit is found (was: refused as not converged)."""
    from hysid.departures import digitized
    m, k_l, a_ns, b_ns, g_ns, d_ns = 2.0, 5e4, 5e4, 1e3, 0.8, -1.1
    k = k_l + a_ns
    truth = Building(m=[m], k=[k], c=[10.0], alpha=[k_l / k], beta=[b_ns * g_ns], gamma=[b_ns * d_ns], n=[1.0],
                     A=[a_ns / (k - k_l)])
    fs, rng = 750.0, np.random.default_rng(1)
    t = np.arange(int(1.2 * fs) + 1) / fs
    force = sum(np.cos(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi)) for f in range(1, 151))
    record = GroundMotion(-50.0 / m * force / np.sqrt(np.mean(force ** 2)), 1 / fs, "multisine")  # ag = -f / m
    data = digitized(truth, record, zero_phase=True)
    names = ["k[1]", "c[1]", "alpha[1]", "beta[1]", "gamma[1]"]
    guess = truth.with_values({"k[1]": 0.8 * k, "c[1]": 12.0, "alpha[1]": 0.4, "beta[1]": 600.0, "gamma[1]": -900.0})
    res = identify(Problem.create(guess, record, data, names, prior=None), Options(workers=2))
    assert res.converged, res.reason
    error = (res.values - [k, 10.0, 0.5, 800.0, -1100.0]) / np.abs([k, 10.0, 0.5, 800.0, -1100.0])
    assert abs(error[0]) < 2e-4 and abs(error[1]) < 0.03 and np.all(np.abs(error[2:]) < 0.01), error
    assert res.model_error.channels[0].explained > 0.99999


# ---------------------------------------------------------------------------------------------- monitoring
def test_spd_repairs_a_covariance_that_lost_definiteness_and_leaves_a_sound_one():
    rng = np.random.default_rng(34)
    A = rng.standard_normal((6, 6))
    sound = A @ A.T + np.eye(6)
    assert np.array_equal(spd(sound), (sound + sound.T) / 2)
    v = rng.standard_normal(6)
    broken = np.outer(v, v) * 1e4 - 1e-3 * np.eye(6)  # rank one, less a little: five eigenvalues < 0
    fixed = spd(broken)
    assert np.linalg.eigvalsh(fixed).min() > 0 and np.allclose(np.diag(fixed), np.diag(broken), rtol=1e-5)
    Prior(list("abcdef"), np.zeros(6), fixed)  # accepted as a prior


def test_deflation_is_the_kalman_update_with_the_variability_added():
    """One parameter: a fit of prior N(m0, P0) by an observation of variance C, deflated by D, equals the update by
    an observation of variance C + D."""
    m0, P0, y, C, D = 10.0, 4.0, 13.0, 1.0, 0.5
    def kalman(c):
        gain = P0 / (P0 + c)
        return m0 + gain * (y - m0), (1 - gain) * P0
    m1, P1 = kalman(C)
    mean, cov = deflated(np.array([m1]), np.array([[P1]]), Prior(["k[1]"], [m0], [[P0]]), np.array([D]))
    assert mean[0] == pytest.approx(kalman(C + D)[0], rel=1e-12) and cov[0, 0] == pytest.approx(kalman(C + D)[1])
    same = deflated(np.array([m1]), np.array([[P1]]), Prior(["k[1]"], [m0], [[P0]]), np.array([0.0]))
    assert same[0][0] == m1 and same[1][0, 0] == pytest.approx(P1, rel=1e-15)


def test_the_block_test_is_chi_square_for_records_that_share_one_parameter_set_and_finds_those_that_do_not():
    """Three records' own estimates of overlapping parameter sets (correlated, of scales 1e5 and 0.1): about their
    generalized least squares combination the block's Q is chi-square with the records' parameters less the
    block's (its rejections at 5 % and at BLOCK_P within binomial bounds); with one record's estimates moved by a
    record-to-record variability of 3 of its std the test finds it, and with that variability given to it the test
    holds again; collinear rows weigh and count their one direction."""
    rng = np.random.default_rng(41)
    names = ["k[1]", "k[2]", "alpha[1]"]
    scale = np.array([2e5, 2e5, 0.2])
    truth = scale.copy()
    sets = [[0, 1], [0, 1, 2], [1, 2]]  # a weak record, a strong one, another strong one
    covs = []
    for idx in sets:
        a = rng.standard_normal((len(idx), len(idx)))
        corr = a @ a.T + len(idx) * np.eye(len(idx))
        s = np.sqrt(np.diag(corr))
        covs.append(corr / np.outer(s, s) * np.outer(0.01 * scale[idx], 0.01 * scale[idx]))
    dof, none = sum(map(len, sets)) - 3, np.zeros(3)

    def rows(shift: float = 0.0, scatter: np.ndarray = none) -> dict:
        own = {}
        for r, (idx, c) in enumerate(zip(sets, covs)):
            y = rng.multivariate_normal(truth[idx], c + np.diag(scatter[idx]))
            if r == 0:
                y = y + shift * np.sqrt(np.diag(c))
            own[f"r{r}"] = {"names": [names[j] for j in idx], "mean": y.tolist(), "cov": c.tolist()}
        return own

    draws = [block_consistency(rows(), names, none) for _ in range(1000)]
    assert all(d["dof"] == dof for d in draws)
    q = np.array([d["chi2"] for d in draws])
    assert abs(q.mean() - dof) < 4 * np.sqrt(2 * dof / q.size), q.mean()
    for level in (0.05, BLOCK_P):
        rejected = sum(d["p"] < level for d in draws)
        assert rejected <= level * q.size + 4 * np.sqrt(level * q.size) + 1, (level, rejected)
    assert sum(d["p"] < 0.05 for d in draws) >= 0.05 * q.size - 4 * np.sqrt(0.05 * q.size)
    assert not any(block_consistency(rows(shift=30.0), names, none)["passed"] for _ in range(20))
    T = (0.03 * scale) ** 2  # the records scatter 3 x their std about the common value
    assert sum(block_consistency(rows(scatter=T), names, none)["p"] < BLOCK_P for _ in range(100)) >= 50
    assert sum(block_consistency(rows(scatter=T), names, T)["p"] < BLOCK_P for _ in range(200)) <= 3
    one = {"r0": {"names": names[:2], "mean": [1.0, 2.0], "cov": np.eye(2).tolist()}}
    assert block_consistency(one, names, none) is None  # one record: nothing to test
    twin = {"r0": {"names": names[:2], "mean": [1.0, 2.0], "cov": [[1.0, 1.0], [1.0, 1.0 + 1e-12]]},
            "r1": {"names": names[:2], "mean": [1.0, 2.0 + 1e-4], "cov": [[1.0, 1.0], [1.0, 1.0 + 1e-12]]}}
    found = block_consistency(twin, names, none)  # collinear rows: one direction each, weighted, one dof
    assert found["dof"] == 1 and found["passed"], found


def test_a_block_whose_records_disagree_is_combined_with_the_variability_it_shows():
    """Three records' own estimates that scatter 4 of their std about a common value: block_posterior's variability
    solves the moment equation (the block test's Q about the combination equals its dof with it), a parameter that
    one record alone determines gets none, and the mean and covariance are the closed form's (the block's prior plus
    each record's inverse covariance with that variability, inverted here by numpy); records that agree give None."""
    rng = np.random.default_rng(8)
    names = ["k[1]", "k[2]", "alpha[1]"]
    truth, std = np.array([2e5, 2.4e5, 0.2]), np.array([2e3, 2e3, 0.01])
    sets, own = [[0, 1], [0, 1, 2], [0, 1]], {}
    for r, idx in enumerate(sets):
        c = np.diag(std[idx] ** 2) * (1 + 0.3 * r)
        y = truth[idx] + np.where(np.array(idx) < 2, 4.0 * std[idx] * rng.standard_normal(len(idx)), 0.0)
        own[f"r{r}"] = {"names": [names[j] for j in idx], "mean": y.tolist(), "cov": c.tolist()}
    prior = Prior(names, np.array([2.1e5, 2.3e5, 0.3]), np.diag([2e4 ** 2, 2e4 ** 2, np.inf]))
    found = block_posterior(own, names, prior)
    assert found is not None and found["held"] == [0, 1, 2]
    T = np.array([found["variability"][n] ** 2 for n in names])
    assert T[0] > 0 and T[1] > 0 and T[2] == 0.0  # alpha: one record, no variability shown
    tested = block_consistency(own, names, T)
    assert tested["chi2"] == pytest.approx(tested["dof"], rel=1e-4)
    info, vec = np.zeros((3, 3)), np.zeros(3)
    for e in own.values():
        idx = [names.index(x) for x in e["names"]]
        w = np.linalg.inv(np.array(e["cov"]) + np.diag(T[idx]))
        info[np.ix_(idx, idx)] += w
        vec[idx] += w @ np.array(e["mean"])
    info[:2, :2] += np.linalg.inv(prior.cov[:2, :2])
    vec[:2] += np.linalg.inv(prior.cov[:2, :2]) @ prior.mean[:2]
    cov = np.linalg.inv(info)
    assert np.allclose(found["mean"], cov @ vec, rtol=1e-8) and np.allclose(found["cov"], cov, rtol=1e-6)
    # the stacked values tested against the records with that variability: the combination itself passes (nothing
    # replaced), values 10 of its std off do not
    assert "mean" not in block_posterior(own, names, prior, found["mean"]) and \
        block_posterior(own, names, prior, found["mean"])["stacked"]["passed"]
    assert "mean" in block_posterior(own, names, prior, found["mean"] + 10 * np.sqrt(np.diag(found["cov"])))
    agree = {r: dict(e, mean=truth[[names.index(x) for x in e["names"]]].tolist()) for r, e in own.items()}
    assert block_posterior(agree, names, prior) is None
    # own estimates that are fits against an initial prior carry it: taken out of each, it counts once (one parameter,
    # prior variance 1 and three records of variance 1/2 each: their likelihoods have variance 1)
    one = ["k[1]"]
    p1 = Prior(one, np.zeros(1), np.eye(1))
    rows = {f"r{i}": {"names": one, "mean": [0.5 * y], "cov": [[0.5]]} for i, y in enumerate((-3.0, 0.0, 4.0))}
    found = block_posterior(rows, one, p1, initial=p1)
    t = found["variability"]["k[1]"] ** 2
    w = 1.0 / (1.0 + t)
    assert found["cov"][0, 0] == pytest.approx(1.0 / (1.0 + 3 * w), rel=1e-9)
    assert found["mean"][0] == pytest.approx(w * 1.0 / (1.0 + 3 * w), rel=1e-9)  # (-3 + 0 + 4) w / (1 + 3 w)
    # records that disagree only where no parameter shows it on its own (their two stiffnesses correlated): a scale of
    # the median own variances, not a failure to bracket the root
    c = [[1.0, 0.99], [0.99, 1.0]]
    pair = {"a": {"names": names[:2], "mean": [1.0, -1.0], "cov": c}, "b": {"names": names[:2], "mean": [-1.0, 1.0],
                                                                         "cov": c}}
    assert block_posterior(pair, names, None) is not None


def test_the_block_test_reads_the_records_likelihoods_not_their_fits_against_the_initial_prior():
    """Two records whose likelihoods of one stiffness disagree (-2.5 and 2.5, variance 1: Q 12.5 on 1 dof, p 4e-4),
    each fitted alone against an initial prior of variance 1/4 at 0: their own estimates (-0.5 and 0.5, variance 1/5)
    are pulled together by it (Q 2.5, passing). The block test takes the prior out of each first (_likelihoods, as
    the update's block test does) and finds the likelihoods' Q exactly."""
    from hysid.sequential import _likelihoods
    one = ["k[1]"]
    prior = Prior(one, np.zeros(1), np.eye(1) / 4)
    likelihoods = {r: {"names": one, "mean": [y], "cov": [[1.0]]} for r, y in (("a", -2.5), ("b", 2.5))}
    fits = {r: {"names": one, "mean": [y / 5], "cov": [[0.2]]} for r, y in (("a", -2.5), ("b", 2.5))}
    none = np.zeros(1)
    assert block_consistency(fits, one, none)["chi2"] == pytest.approx(2.5, rel=1e-9)
    assert block_consistency(fits, one, none)["passed"]
    found = block_consistency(_likelihoods(fits, prior), one, none)
    assert found["chi2"] == pytest.approx(12.5, rel=1e-9) and found["dof"] == 1 and not found["passed"]
    assert found["chi2"] == pytest.approx(block_consistency(likelihoods, one, none)["chi2"], rel=1e-9)


def test_a_step_past_a_bound_goes_nine_tenths_of_the_way():
    """bounded_step, which every posterior passes through before it is folded (a combination once put n at 0.992,
    below its bound 1, and every later record failed to fold): inside, the step stands; past a bound, 0.9 of the
    room; an infinite side never binds."""
    start, lower, upper = np.array([1.2, 100.0, 0.5]), np.array([1.0, 0.0, 0.0]), np.array([np.inf, np.inf, 1.0])
    step = np.array([-0.5, 50.0, 0.7])
    assert np.allclose(bounded_step(start, step, lower, upper), [-0.18, 50.0, 0.45])
    assert np.allclose(bounded_step(start, -step, lower, upper), [0.5, -50.0, -0.45])


def test_variability_is_learnt_from_the_records_in_control_only():
    """The pooled estimate recovers a known tau^2 (T_j = tau^2 c_j) from synthetic evidence; it is zero where every
    record was white; a step in the latest LAG records (a change) does not enter it."""
    rng = np.random.default_rng(35)
    tau2, c = 3.0, np.array([1.0, 2.0, 0.5, 1.5, 1.0])
    evidence = {}
    for j in range(5):
        values = rng.normal(100.0, np.sqrt(c[j] * (1 + tau2)), 40)
        evidence[f"k[{j + 1}]"] = [[f"r{i}", float(v), float(c[j]), False] for i, v in enumerate(values)]
    T = estimate_variability(evidence, lag=0)
    est = np.array([T[f"k[{j + 1}]"] / c[j] for j in range(5)])
    # each the parameter's own estimate (40 records) shrunk toward the pooled one: within the sampling error of a
    # variance from 40 records of each
    assert np.all(np.abs(est - tau2) < 3 * tau2 * np.sqrt(2 / 39)), est
    white = {n: [r[:3] + [True] for r in rows] for n, rows in evidence.items()}
    assert estimate_variability(white) == {}
    stepped = {n: [r if i < 40 - LAG else [r[0], r[1] - 50.0, r[2], r[3]] for i, r in enumerate(rows)]
               for n, rows in evidence.items()}
    assert estimate_variability(stepped) == estimate_variability(evidence)


def test_a_record_whose_fit_fails_is_reported_and_the_monitor_goes_on(monkeypatch):
    """A fault injected into the fit of record 2: it is reported with its reason and not folded; the posterior is
    the one record 1 left, and records 3 and 4 fold as usual."""
    import hysid.sequential as sequential
    truth, rng = Building.paper(), np.random.default_rng(36)
    names = ["k[1]", "k[2]", "c[1]"]
    real = sequential.identify
    with Simulator(5, outputs=CHANNELS) as sim:
        monitor = Monitor(truth, names, MonitorSettings(options=Options(workers=1)), simulator=sim)
        for j in range(1, 5):
            record = kanai_tajimi(2.0, 0.02, rng)
            data = measured("white-noise", truth, record, seed=j)
            if j == 2:
                monkeypatch.setattr(sequential, "identify", lambda *a, **k: (_ for _ in ()).throw(
                    FloatingPointError("injected fault")))
            before = monitor.posterior
            up = monitor.add(f"r{j}", record, data)
            monkeypatch.setattr(sequential, "identify", real)
            if j == 2:
                assert not up.folded and "injected fault" in up.error and monitor.posterior is before
            else:
                assert up.folded and up.error is None and Estimate.from_update(up).not_folded is None
                # a record whose fit stands but is not folded: the published estimate says why beside its status
                why = "not folded: the fit explains less than nothing of r9 (-49 %)"
                assert Estimate.from_update(replace(up, folded=False, error=why)).not_folded == why
    assert monitor.posterior.records == ["r1", "r3", "r4"]
    assert np.linalg.eigvalsh(monitor.posterior.cov).min() > 0


def test_a_monitor_under_model_error_folds_every_record_learns_the_variability_and_stays_quiet(coupled):
    """Eight 2 s records of the coupled building: every one folded (none refused, as before this change), no alarm,
    the change test waiting while the variability is learnt, and the variability found, and reported, once
    enough records are in."""
    truth, rng = Building.paper(), np.random.default_rng(37)
    monitor = Monitor(truth, PAPER_PARAMETERS, MonitorSettings(options=Options(workers=2)))
    ups = []
    for j in range(1, 9):
        record = kanai_tajimi(2.0, 0.02, rng)
        ups.append(monitor.add(f"r{j}", record, measured("coupling", truth, record, seed=40 + j, noise=0.05)))
    assert all(u.folded and u.error is None and not u.alarms for u in ups), [(u.folded, u.error, u.alarms) for u in ups]
    # not the noise in most records; on 2 s records the tests of dependence on the input find the coupling in about
    # two of three (5 of these 8), the rest read coloured noise
    assert sum(u.result.status in (Status.BEST_FIT, Status.COLOURED_NOISE) for u in ups) >= 6, \
        [u.result.status for u in ups]
    assert sum(u.result.status == Status.BEST_FIT for u in ups) >= 4, [u.result.status for u in ups]
    assert ups[1].learning and not ups[-1].learning  # tested from record LEARN on
    assert any(ups[-1].variability.get(f"k[{i}]", 0) > 0 for i in range(1, 6)), ups[-1].variability
    post = Posterior.from_dict(monitor.posterior.to_dict())
    assert post.variability == monitor.posterior.variability and post.evidence == monitor.posterior.evidence


def test_a_weak_and_a_strong_record_that_share_no_parameter_set_are_not_stacked_once_the_variability_is_learnt():
    """Unmodelled damping (2 % in mode 1): a strong record (0.5 g: the isolator yields) and a weak one (0.05 g), each
    fitted alone from the initial prior, disagree on the stiffnesses beyond their std. Stacked, one parameter set
    splits the difference and the block's fit is far from the strong record's own (the block test's p below 1e-6,
    reported). While the variability is not learnt the records may only vary, and the block stays; once every
    parameter the weak record determines has LEARN records of evidence (here given: the strong record's own estimate
    LEARN times, no variability), the block ends there and the weak record is fitted alone against the strong one's
    posterior. The posterior keeps the block's own estimates through its JSON."""
    rng = np.random.default_rng(3)
    weak, strong = (kanai_tajimi(4.0, 0.02, rng, pga_g=g, name=n) for g, n in ((0.05, "weak"), (0.5, "strong")))
    truth = Building.paper()
    data = {"s0": measured("damping", truth, strong, seed=0, noise=0.05),
            "w1": measured("damping", truth, weak, seed=1, noise=0.05)}
    ups = {}
    for learnt in (False, True):
        monitor = Monitor(truth, PAPER_PARAMETERS, MonitorSettings())
        first = monitor.add("s0", strong, data["s0"])
        assert first.folded and first.block_test is None and list(monitor.posterior.block_own) == ["s0"]
        assert Posterior.from_dict(monitor.posterior.to_dict()).block_own == monitor.posterior.block_own
        if learnt:
            rows = monitor.posterior.evidence
            monitor.posterior.evidence = {n: [replace(r[-1], record=f"e{i}") for i in range(LEARN)] + r
                                          for n, r in rows.items()}
        ups[learnt] = monitor.add("w1", weak, data["w1"])
        assert ups[learnt].folded and ups[learnt].result.status == Status.BEST_FIT
    for up in ups.values():
        test = up.block_test
        assert test is not None and test["records"] == ["s0", "w1"] and not test["passed"] and test["p"] < 1e-6, test
    assert ups[False].fitted == ["s0", "w1"] and list(ups[False].posterior.block_own) == ["s0", "w1"]
    assert ups[True].fitted == ["w1"]
    post = ups[True].posterior  # its block: this record, or none where an alarm made it the base
    assert list(post.block_own) == post.block and post.block in ([], ["w1"])
    # stacked while the variability is not learnt, the block's values are tested against the records' combination with
    # the variability they show (block_posterior): here their disagreement is that variability, the stacked values lie
    # within their joint spread, and the posterior is the stacked fit's as Jeffrey's rule leaves it
    shown = ups[False].block_test["variability_shown"]
    assert shown["stacked"]["passed"] and "posterior" not in shown, shown
    # what the weak record does not inform (its fit alone: a data share of 0.00 in the isolator's alpha, beta, gamma) is
    # not pulled by it: its stacked fit trades the weak record's misfit against them too; they follow the parameters it
    # informs through the posterior's correlations alone (jeffrey), exactly, stacked or fitted alone
    before = first.posterior.prior(MonitorSettings().forgetting)
    u = [before.names.index(n) for n in ("alpha[1]", "beta[1]", "gamma[1]")]
    d = [j for j in range(len(before.names)) if j not in u]
    gain = before.cov[np.ix_(u, d)] @ np.linalg.inv(before.cov[np.ix_(d, d)])
    std = np.sqrt(np.diag(before.cov))[u]
    for after in (ups[False].posterior, ups[True].posterior):
        expected = before.mean[u] + gain @ (after.mean[d] - before.mean[d])
        assert np.allclose(after.mean[u], expected, rtol=0, atol=1e-6 * std.min()), (after.mean[u], expected)
        assert np.all(np.abs(after.mean[u] - before.mean[u]) < 1.5 * std), (after.mean[u] - before.mean[u]) / std
    # the estimate a client gets holds that posterior, the stacked fit beside it
    est = Estimate.from_update(ups[False])
    assert est.parameters == dict(zip(ups[False].posterior.names, map(float, ups[False].posterior.mean)))
    assert est.fit_parameters == dict(zip(ups[False].result.names, map(float, ups[False].result.values)))


def test_a_block_whose_stacked_values_lie_outside_its_records_spread_takes_their_combination():
    """The weak-after-strong block of the test above with the strong record's own estimate of the stiffnesses moved
    by 12 of its std (as a record whose own fit read them so would give): the stacked fit of the two records' data
    now lies outside the records' joint spread with the variability they show, and the block's posterior is their
    random-effects combination: each stiffness between the two records' own estimates, every value within the
    fit's bounds, far nearer the combination than the stacked values, and published as the estimate's values."""
    rng = np.random.default_rng(3)
    weak, strong = (kanai_tajimi(4.0, 0.02, rng, pga_g=g, name=n) for g, n in ((0.05, "weak"), (0.5, "strong")))
    truth = Building.paper()
    monitor = Monitor(truth, PAPER_PARAMETERS, MonitorSettings())
    monitor.add("s0", strong, measured("damping", truth, strong, seed=0, noise=0.05))
    row = monitor.posterior.block_own["s0"]
    c = np.array(row["cov"])
    moved = [v + 12.0 * math.sqrt(c[i, i]) if x.startswith("k[") else v
             for i, (x, v) in enumerate(zip(row["names"], row["mean"]))]
    monitor.posterior.block_own["s0"] = dict(row, mean=moved)
    up = monitor.add("w1", weak, measured("damping", truth, weak, seed=1, noise=0.05))
    shown = up.block_test["variability_shown"]
    assert not shown["stacked"]["passed"] and "posterior" in shown, shown
    assert shown["posterior"]["distance"] < 1e-6 * shown["stacked"]["distance"], shown  # no bound held it back
    post, fit = up.posterior, up.result
    lower, upper = np.array(fit.bounds, float).T
    assert np.all(post.mean >= lower) and np.all(post.mean <= upper)
    for name in ("k[1]", "k[2]", "k[3]", "k[4]", "k[5]"):
        j, own = post.names.index(name), [e["mean"][e["names"].index(name)] for e in post.block_own.values()]
        assert min(own) < post.mean[j] < max(own), (name, own, post.mean[j])
    assert np.all(np.linalg.eigvalsh(post.cov / np.sqrt(np.outer(np.diag(post.cov), np.diag(post.cov)))) > 0)
    assert Estimate.from_update(up).parameters == dict(zip(post.names, map(float, post.mean)))


@pytest.fixture(scope="module")
def painter_2016(tmp_path_factory) -> tuple:
    """Painter Street's 2016 and 2022 events from the masses alone as the service poses them (the bent's three supports
    averaged as the ground, the deck the response, the model the data start's on 2016), and 2016's update: building,
    names, settings, events, their (record, measured) pairs, that update."""
    data = Path(__file__).resolve().parent / "data" / "cesmd" / "CE89324"
    station = tmp_path_factory.mktemp("painter") / "station.toml"
    station.write_text('[channels]\nag = [3, 17, 20]\n"a[1]" = 7\n')
    events = ["2016-12-05_petrolia", "2022-12-20_ferndale"]
    pairs = [load_measured(data / e, station) for e in events]
    base = MonitorSettings()
    result, problem = identify_from_data(Masses(np.array([1.0])), [pairs[0][0]], [pairs[0][1]], base.fit_options(),
                                         None, None)
    building = problem.building_with(result.values)
    names = fitted_parameters(building)
    settings = replace(base, prior=data_prior(names), bounds=dict(problem.bounds),
                       options=replace(base.options, continuation=0.0))
    return building, names, settings, events, pairs, update(building, names, settings, None,
                                                             Observation(events[0], *pairs[0]))


def test_a_block_that_explains_less_than_nothing_of_a_record_ends_before_the_variability_is_learnt(painter_2016):
    """Painter Street's 2016 and 2022 events from the masses alone (the bent's three supports averaged as the ground,
    the deck the response): stacked, one parameter set explains less than nothing of 2022's deck (its prediction is
    further from the record than no response at all), and the block test fails (p below 1e-3). With no evidence of the
    variability yet, the block ends there all the same, and 2022 is fitted on its own (alone against the 2016
    posterior its fit is held near 2016's stiffness; afresh it explains 84 %, a conflict): more than none of its
    record."""
    building, names, settings, events, pairs, first = painter_2016
    assert first.folded and first.posterior.block == [events[0]]
    # the stacked fit, by hand: what the block's one parameter set makes of each record
    post = first.posterior
    prior = post.base_prior(settings.forgetting, settings.initial_prior(building, names), 2)
    stacked = identify(Problem.create(building.with_values(dict(zip(names, post.mean))), [p[0] for p in pairs],
                                      [p[1] for p in pairs], names, settings.bounds, prior=prior),
                       replace(settings.fit_options(), screen=False, restarts=0, continuation=0.0))
    assert explained_by_record(stacked)[1] < 0.0, explained_by_record(stacked)
    up = update(building, names, settings, post, Observation(events[1], *pairs[1]), [Observation(events[0], *pairs[0])])
    assert all(len(up.posterior.evidence.get(n, [])) < LEARN for n in names)  # nothing learnt yet
    assert up.block_test is not None and not up.block_test["passed"] and up.block_test["p"] < BLOCK_P, up.block_test
    assert up.folded and up.fitted == [events[1]], up.fitted
    assert explained_by_record(up.result)[0] > 0.0, explained_by_record(up.result)
    # and a fit that explains less than nothing of its record is no fit of it, whatever its status: the record is not
    # folded as agreeing with the posterior (fitted alone against it, it is fitted afresh; where that fails too, not
    # folded). Painter Street's 2022 event after 2014 and 2016: alone against their narrow posterior it explained -20 %
    from hysid.sequential import _Case, _why_not
    case = _Case.of(building, names, settings, up.posterior, Observation(events[1], *pairs[1]),
                    [Observation(r, *pairs[events.index(r)]) for r in up.posterior.block])
    worse = replace(up.result, model_error=replace(up.result.model_error, channels=[
        replace(c, explained=-0.2) for c in up.result.model_error.channels]))
    assert case.accepted(up.result) and not case.accepted(worse)
    assert "explains less than nothing of 2022-12-20_ferndale (-20 %" in _why_not(worse, [events[1]])
    # the record's channels pooled by their sums of squares: a weak channel far off beside a strong one well fitted is
    # a fit of the record (pooled 85 %), a strong channel off is not (pooled -49 %)
    c = up.result.model_error.channels[0]
    for shares, ok in (((0.9, -4.0), True), ((-0.5, 0.9), False)):
        channels = [replace(c, channel=f"a[{i + 1}]", explained=e, signal=w)
                    for i, (e, w) in enumerate(zip(shares, (1.0, 0.01)))]
        mixed = replace(up.result, model_error=replace(up.result.model_error, channels=channels))
        assert case.accepted(mixed) is ok, (shares, explained_by_record(mixed))


def test_a_record_whose_fit_alone_stops_short_gives_no_evidence_and_moves_the_posterior_by_its_stacked_fit(monkeypatch):
    """Under model error a record's own estimate is its fit alone against the initial prior, a few iterations from the
    stacked fit. Where that fit stops short (here made to: the iteration limit), its data shares and values say nothing
    of the record: the record adds no evidence of the variability and no row to the block test, and the stacked fit's
    values stand for every parameter (no Jeffrey step)."""
    from hysid import sequential
    from hysid.result import Termination
    from hysid.sequential import Monitor
    rng = np.random.default_rng(3)
    weak, strong = (kanai_tajimi(4.0, 0.02, rng, pga_g=g, name=n) for g, n in ((0.05, "weak"), (0.5, "strong")))
    truth = Building.paper()
    monitor = Monitor(truth, PAPER_PARAMETERS, MonitorSettings())
    monitor.add("s0", strong, measured("damping", truth, strong, seed=0, noise=0.05))
    real = sequential.identify

    def short(problem, options=None, model=None, start=None):
        res = real(problem, options, model, start)
        if start is None:
            return res
        return replace(res, status=Status.ITERATION_LIMIT, termination=Termination(Stop.ITERATION_LIMIT, {}))
    monkeypatch.setattr(sequential, "identify", short)
    up = monitor.add("w1", weak, measured("damping", truth, weak, seed=1, noise=0.05))
    assert up.folded and up.fitted == ["s0", "w1"] and up.block_test is None
    assert not any(r.record == "w1" for rows in up.posterior.evidence.values() for r in rows)
    assert "w1" not in up.posterior.block_own
    assert np.allclose(up.posterior.mean, up.result.values)  # no variability learnt yet: the stacked fit itself


def test_jeffrey_takes_the_determined_marginal_and_keeps_the_rest_conditional_on_it():
    """Jeffrey's rule in closed form, checked through the precision matrix (an independent route to the conditional):
    the result's marginal of the determined parameters is the fit's, and the rest given them is distributed as
    before (the same conditional covariance, the inverse of the precision's block, and the same regression)."""
    rng = np.random.default_rng(5)
    n, d = 6, [0, 2, 3]
    u = [1, 4, 5]
    scale = np.array([2e5, 0.3, 150.0, 1e4, 2.0, 0.01])  # a stiffness's variance 1e12 times an exponent's
    a = rng.normal(size=(n, n))
    before_cov = (a @ a.T + n * np.eye(n)) * np.outer(scale, scale) / n
    b = rng.normal(size=(n, n))
    cov = (b @ b.T + n * np.eye(n)) * np.outer(scale, scale) / (4 * n)
    before_mean, mean = rng.normal(size=n) * scale, rng.normal(size=n) * scale
    m, c = jeffrey(before_mean, before_cov, mean, cov, d)
    assert np.allclose(m[d], mean[d]) and np.allclose(c[np.ix_(d, d)], cov[np.ix_(d, d)])
    for given in (before_cov, c):  # the conditional of the rest from the precision matrix
        precision = np.linalg.inv(given)
        if given is before_cov:
            cond_cov = np.linalg.inv(precision[np.ix_(u, u)])
            regression = -cond_cov @ precision[np.ix_(u, d)]
        else:
            assert np.allclose(np.linalg.inv(precision[np.ix_(u, u)]), cond_cov, rtol=1e-8, atol=0)
            assert np.allclose(-np.linalg.inv(precision[np.ix_(u, u)]) @ precision[np.ix_(u, d)], regression,
                               rtol=1e-8, atol=1e-12)
    # the rest's mean: its conditional mean before, at the fit's determined values
    assert np.allclose(m[u], before_mean[u] + regression @ (mean[d] - before_mean[d]))
    # everything determined: the fit; nothing determined: the posterior before
    assert np.allclose(jeffrey(before_mean, before_cov, mean, cov, range(n))[0], mean)
    m0, c0 = jeffrey(before_mean, before_cov, mean, cov, [])
    assert np.allclose(m0, before_mean) and np.allclose(c0, before_cov)
    # a step of the rest that would cross its bound goes 0.9 of the way to it
    lower, upper = before_mean - np.abs(scale), before_mean + np.abs(scale)
    step = m[u] - before_mean[u]
    lower[u] = before_mean[u] - np.abs(step) * np.where(step < 0, 0.5, 2.0)
    upper[u] = before_mean[u] + np.abs(step) * np.where(step > 0, 0.5, 2.0)
    mb, _ = jeffrey(before_mean, before_cov, mean, cov, d, (lower, upper))
    assert np.allclose(mb[u] - before_mean[u], 0.45 * step) and np.allclose(mb[d], mean[d])


def test_a_record_its_posterior_cannot_hold_is_a_conflict_before_any_variability_is_learnt(painter_2016, monkeypatch):
    """Painter Street from the masses alone, 2016 then 2022 (the deck softened from 4.5 to 3.3 Hz): alone against
    2016's posterior the 2022 fit is held near 2016's k[1] and explains 30 % of its deck (measured with
    _Case.data_conflict off, before the sharp law: k[1] 845 against 2016's 798), its own fit from the initial prior
    84 %; the data's likelihood ratio of the two, in the deck's effective samples, is far past chi-square's at
    CONSISTENT_Z, so the record is a conflict fitted afresh. Afresh, k[1] falls by over 30 % (2016's 844 to 532 per
    kg: the initial stiffness of the n = 1 law that the data start draws from 2016's record; held, it would stay near
    844)."""
    from hysid.sequential import _Case
    building, names, settings, events, pairs, before = painter_2016
    said = []
    rule = _Case.data_conflict
    monkeypatch.setattr(_Case, "data_conflict", lambda self, a: said.append(rule(self, a)) or said[-1])
    k_before = before.posterior.mean[names.index("k[1]")]
    up = update(building, names, settings, before.posterior, Observation(events[1], *pairs[1]),
                [Observation(events[0], *pairs[0])] if before.posterior.block else [])
    k_after, share = up.posterior.mean[names.index("k[1]")], explained_by_record(up.result)[0]
    assert said == [True]  # the rule sent it afresh, nothing else did
    assert up.folded and up.conflict and share > 0.8 and k_after < 0.7 * k_before, (up.conflict, share, k_after)
