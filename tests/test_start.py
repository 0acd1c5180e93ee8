"""The start drawn from the records (hysid.start): the closed-form linear response against the FMU, the inverse
eigenproblem against the building's own modes, the closed form fitted to the FMU's response, the hysteresis from
the windows, the prior such a start allows, and a building file of masses alone."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import chi2

from hysid import Building, GroundMotion, Options, Problem, Status, el_centro
from hysid.building import BuildingError, Masses, read_building_file
from hysid.cli import main
from hysid.departures import damping_matrix, natural_frequencies
from hysid.problem import add_noise
from hysid.simulator import Simulator
from hysid.start import (
    DATA_PRIOR,
    LINEAR_ENOUGH,
    data_prior,
    data_start,
    from_modes,
    identify_from_data,
    linear_response,
    linear_start,
)
from hysid.synthetic import kanai_tajimi


def _linear(building: Building) -> Building:
    b = building.copy()
    b.alpha[:] = 1.0
    return b


@pytest.fixture(scope="module")
def record():
    return kanai_tajimi(20.0, 0.01, np.random.default_rng(3), pga_g=0.2)


@pytest.fixture(scope="module")
def fmu_linear(record):
    b = _linear(Building.paper(5))
    b.c *= 20  # 1-4 % damping: a structure's, not the paper's 0.1 %
    with Simulator(5) as sim:
        response = sim.run(b, record)
    return b, {f"a[{i + 1}]": response[f"a[{i + 1}]"].copy() for i in range(5)}


def test_the_closed_form_is_the_fmus_linear_response(record, fmu_linear):
    b, measured = fmu_linear
    y = linear_response(b.m, b.k, b.c, record)
    for i in range(5):
        a = measured[f"a[{i + 1}]"]
        # the FMU interpolates the ground acceleration by a cubic spline, the closed form linearly: they differ by
        # the interpolation alone (0.2-0.4 % seen), which a finer record removes
        assert np.linalg.norm(y[:, i] - a) <= 6e-3 * np.linalg.norm(a)


def test_the_closed_forms_jacobian_is_its_derivative(record):
    # against central differences of the closed form itself (their truncation and round-off about 1e-7 of a
    # column here), on stories of unequal stiffness and damping and a record that does not start at rest
    m = np.array([800.0, 500.0, 450.0, 400.0])
    k = np.array([40e3, 300e3, 250e3, 180e3])
    c = np.array([300.0, 900.0, 400.0, 700.0])
    shaken = GroundMotion(np.r_[0.5, record.ag[1:]], record.dt)
    y, jac = linear_response(m, k, c, shaken, jacobian=True)
    np.testing.assert_array_equal(y, linear_response(m, k, c, shaken))
    q, h = np.log(np.r_[k, c]), 1e-6
    for j in range(q.size):
        up, down = q.copy(), q.copy()
        up[j] += h
        down[j] -= h
        fd = (linear_response(m, np.exp(up[:4]), np.exp(up[4:]), shaken)
              - linear_response(m, np.exp(down[:4]), np.exp(down[4:]), shaken)) / (2 * h)
        assert np.linalg.norm(jac[:, :, j] - fd) <= 1e-5 * np.linalg.norm(fd), j


@pytest.mark.parametrize("zeta", [0.05, 1.0 - 1e-7, 1.0, 3.0])
def test_the_closed_form_holds_at_and_beyond_critical_damping(record, zeta):
    """Under-, near-critically, critically and over-damped stories: the response against scipy's lsim (the exact
    first-order hold, an independent integration), its Jacobian against central differences of lsim."""
    from scipy import signal
    short = GroundMotion(record.ag[:1001], record.dt)
    t = np.arange(short.ag.size) * short.dt

    def lsim(k: float, c: float) -> np.ndarray:
        system = signal.StateSpace([[0, 1], [-k, -c]], [[0], [-1]], [[-k, -c]], [[0]])
        return signal.lsim(system, short.ag, t, interp=True)[1]
    k, c = 100.0, 2 * zeta * 10.0
    y, jac = linear_response(np.array([1.0]), np.array([k]), np.array([c]), short, jacobian=True)
    ref = lsim(k, c)
    assert np.linalg.norm(y[:, 0] - ref) <= 1e-8 * np.linalg.norm(ref)
    for j, (dk, dc) in enumerate(((1e-6, 0.0), (0.0, 1e-6))):
        fd = (lsim(k * np.exp(dk), c * np.exp(dc)) - lsim(k * np.exp(-dk), c * np.exp(-dc))) / 2e-6
        assert np.linalg.norm(jac[:, 0, j] - fd) <= 1e-5 * np.linalg.norm(fd), (zeta, j)


def test_the_inverse_eigenproblem_returns_the_stories():
    b = Building.paper(5)
    b.alpha[:] = 1.0
    b.k = np.array([150e3, 260e3, 240e3, 200e3, 180e3])
    w, shapes = natural_frequencies(b)
    c = np.array([900.0, 1500.0, 1400.0, 1200.0, 1000.0])
    b.c = c
    modes = []
    for j in range(2):
        phi = shapes[:, j]
        zeta = float(phi @ damping_matrix(b) @ phi) / (2 * w[j])  # mass-normalised: phi^T C phi = 2 zeta w
        modes.append((w[j] / (2 * np.pi), zeta, phi / phi[np.argmax(np.abs(phi))]))
    k, c_found = from_modes(b.m, modes)
    np.testing.assert_allclose(k, b.k, rtol=1e-9)
    # two modal dampings do not fix five dampers: the least-squares damping reproduces the modes' damping
    for f, zeta, phi in modes:
        bc = b.copy()
        bc.c = c_found
        assert float(phi @ damping_matrix(bc) @ phi) / float(phi @ (b.m * phi)) == pytest.approx(
            2 * zeta * 2 * np.pi * f, rel=1e-6)


def test_the_linear_start_recovers_a_linear_building(record, fmu_linear):
    b, measured = fmu_linear
    noisy = add_noise(measured, 0.05, np.random.default_rng(0))
    start = linear_start(Masses(b.m), [record], [noisy])
    assert start.method == "modes"
    np.testing.assert_allclose(start.linear.k, b.k, rtol=0.03)
    assert start.explained > 0.99
    assert start.hysteretic is None and not start.undetermined


def test_three_of_five_floors_leave_the_series_flexibility(record, fmu_linear):
    b, measured = fmu_linear
    some = {c: measured[c] for c in ("a[1]", "a[3]", "a[5]")}
    start = linear_start(Masses(b.m), [record], [some])
    assert start.method == "frequency response"
    # the first modes, which the record excites, fit; the closed form explains the channels whatever the split
    w_found = natural_frequencies(start.linear)[0][:2]
    np.testing.assert_allclose(w_found, natural_frequencies(b)[0][:2], rtol=0.01)
    assert start.explained > 0.99


def test_the_data_prior_is_never_centred_on_the_record():
    names = ["k[1]", "c[1]", "alpha[1]", "beta[1]", "gamma[1]", "n[1]"]
    prior = data_prior(names)
    assert list(prior.mean[[2, 5]]) == [DATA_PRIOR["alpha"][0], DATA_PRIOR["n"][0]]
    assert np.all(np.isinf(prior.std[[0, 1, 3, 4]]))


def test_a_building_file_of_masses_alone(tmp_path):
    path = tmp_path / "b.toml"
    path.write_text("m = [1.0, 1.0]\n")
    found = read_building_file(path)
    assert isinstance(found, Masses) and found.unit and found.levels == 2
    path.write_text("m = [1.0, -2.0]\n")
    with pytest.raises(BuildingError, match="positive mass"):
        read_building_file(path)
    path.write_text("m = [1.0]\nk = [2.0]\n")
    with pytest.raises(BuildingError, match="missing"):
        read_building_file(path)


def test_the_yielding_paper_case_from_its_masses_alone():
    """The paper's building with the yielding isolator, noise-free: the start from the records reaches the truth
    (13 parameters; n stays at the start's 2, the truth's), which a start 10-30 % off reaches too."""
    truth = Building.yielding(5)
    record = el_centro(4.0)
    channels = [f"a[{i}]" for i in range(1, 6)]
    with Simulator(5, outputs=channels) as sim:
        response = sim.run(truth, record)
    measured = {c: response[c].copy() for c in channels}
    result, problem = identify_from_data(Masses(truth.m), [record], [measured], Options(workers=2))
    assert result.start["won"] == "hysteretic" and result.converged
    assert "n[1]" not in result.names
    true = truth.parameters()
    for name, value in result.parameters.items():
        assert value == pytest.approx(true[name], rel=1e-6), name
    assert result.simulations < 800


def test_two_floors_of_the_paper_building_from_the_masses_alone_converge_in_seconds():
    """a[1] and a[5] of the paper's building under El Centro's 4 s (5 % noise), the masses alone: the record holds
    under five cycles of its 0.96 Hz first mode, which the modal identification does not seek, and its 2.82 Hz mode
    taken for the first once started the closed form 9x too stiff; the fit from there decoupled the floors (k 3.4 and
    2.7e8 N/m, 13.7 % explained) and its shifted-input null refused genuine data as inconsistent; without noise it
    crawled for minutes, k and c doubling per iteration into millions of FMU steps a run. The grid's uniform building
    as a second start and stories no stiffer than the sampling resolves: converged, every stiffness within 3 %."""
    truth, record = Building.paper(), el_centro(4.0)
    with Simulator(5, outputs=["a[1]", "a[5]"]) as sim:
        response = sim.run(truth, record)
    measured = add_noise({c: response[c] for c in ("a[1]", "a[5]")}, 0.05, np.random.default_rng(1))
    result, problem = identify_from_data(Masses(truth.m), [record], [measured], Options(workers=2))
    assert result.status == Status.CONVERGED, result.reason
    assert result.model_error.explained > 0.99
    for i in range(1, 6):
        assert result.parameters[f"k[{i}]"] == pytest.approx(truth.k[i - 1], rel=0.03), i
    assert result.simulations < 400


@pytest.mark.parametrize("pair", [("a[2]", "a[5]"), ("a[1]", "a[2]")])
def test_two_channels_exchanged_are_named_from_the_masses_alone_and_the_rest_fitted(pair):
    """The yielding paper building, 10 s of El Centro, 5 % noise, two floors' channels exchanged, the masses alone:
    the start fitted to them predicts them exchanged, so no comparison with it finds them (a reviewer's a[2] and a[5]
    ended a best fit at 31 % with no channel named). The first two modes' shapes (the first grows with height in a
    shear building, the second changes sign once) name a[2] and a[5] before any fit; a[1] and a[2], whose second mode
    has one sign, are named by the comparison with the start fitted to the rest. Both are left out and the three
    others fitted to convergence. The same record unexchanged names nothing."""
    truth, record = Building.yielding(5), el_centro(10.0)
    channels = [f"a[{i}]" for i in range(1, 6)]
    with Simulator(5, outputs=channels) as sim:
        response = sim.run(truth, record)
    clean = add_noise({c: response[c] for c in channels}, 0.05, np.random.default_rng(3))
    measured = dict(clean)
    measured[pair[0]], measured[pair[1]] = clean[pair[1]], clean[pair[0]]
    result, _ = identify_from_data(Masses(truth.m), [record], [measured], Options(workers=2))
    found = {(f.kind, f.channel, f.other) for _, f in result.screening.faults}
    assert {("swapped", pair[0], pair[1]), ("swapped", pair[1], pair[0])} <= found, found
    if pair == ("a[2]", "a[5]"):   # named by the modes' shapes before any fit (a[1], a[2]: by the start's prediction)
        why = result.screening.faults[0][1].detail
        assert "exchanged" in why and "grows with height" in why, why
    assert set(result.screening.dropped) == {(0, pair[0]), (0, pair[1])}
    assert result.channels == [[c for c in channels if c not in pair]]
    assert result.status == Status.CONVERGED, result.reason
    result, _ = identify_from_data(Masses(truth.m), [record], [clean], Options(workers=2))
    assert not [f for _, f in result.screening.faults if f.kind == "swapped"] and not result.screening.dropped
    if pair == ("a[2]", "a[5]"):
        # noise levels given for every channel, the exchanged ones too: theirs go with them (the whole fit was refused)
        levels = {c: 0.05 * float(np.std(clean[c])) for c in channels}
        result, _ = identify_from_data(Masses(truth.m), [record], [measured], Options(workers=2), noise=levels)
        assert result.channels == [[c for c in channels if c not in pair]] and result.status == Status.CONVERGED


def test_the_hysteresis_earned_by_a_wide_margin_is_tested_against_the_linear_closed_form_without_its_fit():
    """The paper's building with the yielding isolator at 5 % noise from its masses alone: the Bouc-Wen fit beats the
    linear closed form's response by far more than CLOSED_FORM_MARGIN times the threshold, so the linear FMU fit is
    not made (it cost 90 FMU runs). That fit, made here, explains the records better than the closed form (its
    objective's data part is the lower: the ratio against it is the smaller) and still loses beyond the threshold:
    the closed form decided as the fit would have."""
    from hysid import identify
    from hysid.problem import add_noise
    from hysid.start import data_bounds, data_prior, fitted_parameters, hysteresis_test
    truth = Building.yielding(5)
    record = el_centro(4.0)
    channels = [f"a[{i}]" for i in range(1, 6)]
    with Simulator(5, outputs=channels) as sim:
        response = sim.run(truth, record)
    measured = add_noise({c: response[c].copy() for c in channels}, 0.05, np.random.default_rng(1))
    result, problem = identify_from_data(Masses(truth.m), [record], [measured], Options(workers=2))
    test = result.start["hysteresis"]
    assert result.start["won"] == "hysteretic" and [t["start"] for t in result.start["tried"]] == ["hysteretic"]
    assert test["against"] == "linear closed form" and test["passed"] and not test["kept"], test
    assert test["statistic"] > 10 * test["threshold"]
    linear = Building.from_dict(result.start["linear"])
    names = fitted_parameters(linear)
    linear_problem = Problem.create(linear, record, measured, names, data_bounds(linear), prior=data_prior(names))
    fit = identify(linear_problem, Options(workers=2, restarts=0, continuation=0.0, max_iterations=100))
    against_fit = hysteresis_test(problem, result, linear_problem, fit)
    assert test["threshold"] < against_fit["statistic"] < test["statistic"], (against_fit, test)
    assert against_fit["likelihood_ratio"] < test["likelihood_ratio"]


def test_the_command_line_from_masses_alone(tmp_path, capsys):
    w = 2 * np.pi * 3.0
    truth = Building(m=[1.0], k=[w * w], c=[2 * 0.05 * w], alpha=[1.0], beta=[0.0], gamma=[0.0], n=[2.0])
    record = kanai_tajimi(20.0, 0.01, np.random.default_rng(5), pga_g=0.1)
    with Simulator(1) as sim:
        a = sim.run(truth, record)["a[1]"]
    a = a + 0.05 * np.std(a) * np.random.default_rng(6).standard_normal(a.size)
    csv = tmp_path / "m.csv"
    np.savetxt(csv, np.column_stack([record.t, record.ag, a]), delimiter=",", header="t,ag,a[1]", comments="")
    (tmp_path / "mass.toml").write_text("m = [1.0]\n")
    assert main(["modal", "--measured", str(csv), "--out", str(tmp_path / "modes.json")]) == 0
    modes = json.loads((tmp_path / "modes.json").read_text())
    assert modes["modes"][0]["frequency"] == pytest.approx(3.0, rel=0.005)
    assert modes["modes"][0]["damping"] == pytest.approx(0.05, rel=0.1)
    out = tmp_path / "r.json"
    assert main(["identify", "--building", str(tmp_path / "mass.toml"), "--measured", str(csv), "--out", str(out),
                 "--no-progress"]) == 0
    found = json.loads(out.read_text())
    assert found["start"]["source"] == "data" and found["start"]["won"] == "linear"
    assert found["parameters"]["k[1]"] == pytest.approx(w * w, rel=0.01)
    printed = capsys.readouterr().out
    assert "the linear start won" in printed and "prior: the data start's (none on k[1], c[1])" in printed, printed
    # a prior centred on the records' own start is refused, naming why
    assert main(["identify", "--building", str(tmp_path / "mass.toml"), "--measured", str(csv), "--prior", "0.3",
                 "--out", str(out)]) == 2
    assert "use the data twice" in capsys.readouterr().err


def test_a_yielding_story_the_windows_miss_is_still_tried():
    """One isolator story yielding at 1 cm under a record whose amplitude grows to a drift of 2.3 cm: the windows'
    equivalent-linear frequency hardly moves (a few percent), the linear model explains under 95 %, so the Bouc-Wen
    story is tried, and from the masses alone the fit reaches the truth (noise-free)."""
    w, y = 2 * np.pi * 2.0, 0.01
    truth = Building(m=[1.0], k=[w * w], c=[2 * 0.03 * w], alpha=[0.3], beta=[0.5 / y ** 2], gamma=[0.5 / y ** 2],
                     n=[2.0])
    base = kanai_tajimi(40.0, 0.01, np.random.default_rng(7), pga_g=0.3)
    record = GroundMotion(base.ag * np.linspace(0.05, 1.0, base.ag.size) ** 2, 0.01, "growing")
    with Simulator(1) as sim:
        measured = {"a[1]": sim.run(truth, record)["a[1]"].copy()}
    start = data_start(Masses(truth.m), [record], [measured])
    assert start.hysteretic is not None and start.explained < LINEAR_ENOUGH
    result, _ = identify_from_data(Masses(truth.m), [record], [measured], Options(workers=2))
    assert result.start["won"] == "hysteretic" and result.converged
    for name, value in result.parameters.items():
        assert value == pytest.approx(truth.parameters()[name], rel=1e-4), name


def test_the_knee_gives_back_the_secant_law_of_an_elastoplastic_story():
    """Windows whose frequencies follow the elastoplastic secant law k_sec / k = alpha + (1 - alpha) y / X (the
    closed form of a bilinear story's secant stiffness at drift amplitude X) give back alpha and y."""
    from hysid.modal import ModalEstimate, WindowMode
    from hysid.start import DataStart, hysteretic_start
    w0, alpha, y = 2 * np.pi * 2.0, 0.3, 0.01
    linear = Building(m=[1.0], k=[w0 * w0], c=[2 * 0.03 * w0], alpha=[1.0], beta=[0.0], gamma=[0.0], n=[2.0])
    windows = []
    for j, x in enumerate([0.002, 0.003, 0.004, 0.005, 0.015, 0.02, 0.03, 0.04, 0.06]):
        ratio = 1.0 if x <= y else alpha + (1 - alpha) * y / x
        w = w0 * np.sqrt(ratio)
        windows.append(WindowMode(2.0 * j, 2.0 * j + 4.0, w / (2 * np.pi), 0.03, 0.001, 0.5 + j, x * w * w))
    modal = ModalEstimate([], ["a[1]"], 0, "", [], windows, 0.0, window=4.0)
    start = hysteretic_start(DataStart(linear, None, "frequency response", 0.8, [], [], [modal]), [], [{"a[1]": None}])
    assert start.knee["alpha"] == pytest.approx(alpha, rel=1e-6)
    assert start.knee["yield"] == pytest.approx(y, rel=1e-6)
    h = start.hysteretic
    assert h.k[0] == pytest.approx(w0 * w0, rel=1e-6) and h.alpha[0] == pytest.approx(alpha, rel=1e-6)
    assert (1.0 / (h.beta[0] + h.gamma[0])) ** (1 / h.n[0]) == pytest.approx(y, rel=1e-6)  # the yield of its z


def test_a_frequency_that_rises_with_the_amplitude_is_said_to_rise():
    """Windows whose frequency is higher where the shaking is stronger (Painter Street's 1992 main shock: 3.4 Hz weak,
    5.46 Hz strong) are no softening: the note says the frequency rises by that share (it read "a drop of -60.4 %")."""
    from hysid.modal import ModalEstimate, WindowMode
    from hysid.start import LINEAR_ENOUGH, DataStart, hysteretic_start
    w0 = 2 * np.pi * 2.0
    linear = Building(m=[1.0], k=[w0 * w0], c=[2 * 0.03 * w0], alpha=[1.0], beta=[0.0], gamma=[0.0], n=[2.0])
    windows = [WindowMode(2.0 * j, 2.0 * j + 4.0, f, 0.03, 0.001, 0.5 + j, 0.01 * (j + 1))
               for j, f in enumerate([2.0, 2.0, 2.0, 3.0, 3.0, 3.0])]
    modal = ModalEstimate([], ["a[1]"], 0, "", [], windows, 0.0, window=4.0)
    start = hysteretic_start(DataStart(linear, None, "frequency response", LINEAR_ENOUGH, [], [], [modal]), [],
                             [{"a[1]": None}])
    assert "(2 Hz weak, 3 Hz strong, a rise of 50.0 %): a linear start" in " ".join(start.notes), start.notes


def test_the_linear_storys_null_stands_for_the_hysteretic_fits_and_the_linear_fit_wins_what_hysteresis_does_not_earn():
    """Painter Street's second 1992 aftershock from the deck's mass alone (30 s from the first arrival, the bent's base
    as the ground): the hysteretic fit explains too little to pass without the shifted-input null, and the linear
    story's null (its fit is made for it) stands for it: the same test, its share explained the linear fit's; the
    hysteretic fit stands (best fit), and ends with beta on its floor, so the sharp law (n = 1) is tried from it. Its 3
    points more of the deck (48.4 % against 45.5 %) are what three more parameters buy on the deck's coloured residual
    (2 log LR 81 over 12.5 samples per independent one, those of the direction they add: 6.5, below chi-square_3's
    12.8 at 0.5 %, half the level for the better of two laws), so the linear fit wins: a weak event, which
    docs/real-records.md reads as linear too.
    Noise in place of the data keeps its own null and is refused (tests/test_verdicts.py)."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from data_start import DATA, first_arrival_window  # the window bench/data_start.py poses
    record, data, _ = first_arrival_window(DATA / "1992-04-26_petrolia_aftershock2")
    result, _ = identify_from_data(Masses(np.array([1.0])), [record], [data], Options(workers=2))
    tried = {t["start"]: t for t in result.start["tried"]}
    assert set(tried) == {"linear", "hysteretic", "sharp"} and tried["hysteretic"]["status"] == "best_fit", tried
    test = result.start["hysteresis"]
    assert result.start["won"] == "linear" and not test["passed"], test
    assert test["threshold"] == pytest.approx(chi2.isf(0.01 / 2, 3)) and test["dof"] == 3  # two laws fitted
    assert test["statistic"] == pytest.approx(test["likelihood_ratio"] / test["overlap"])
    from hysid.cli import start_lines
    assert any("within chance's 12.8" in line for line in start_lines(result.start)), start_lines(result.start)
    assert tried["hysteretic"]["explained"] > tried["linear"]["explained"] == result.model_error.explained
    null = result.screening.null
    assert null is not None and null["passed"] and null["threshold"] == pytest.approx(chi2.isf(1e-3, 2)), null
    assert null["explained"] == pytest.approx(tried["linear"]["explained"], abs=1e-12)  # the linear fit's own
    assert tried["hysteretic"]["explained"] - null["explained"] > 0.01  # the hysteretic fit explains more
    assert result.simulations == sum(t["simulations"] for t in tried.values())


def test_the_main_shock_from_the_masses_alone_explains_what_a_fit_that_identifies_n_does():
    """Painter Street's 1992 main shock from the deck's mass alone (bench/data_start.py's window): the Bouc-Wen fit at
    n = 2 ends with beta on its floor at 66.3 %; the sharp law from its yield (n = 1, beta down to 0) explains more,
    at least the 71.3 % that docs/real-records.md's procedure reaches by identifying n (at its bound 1, beta 0), and
    earns its parameters against the linear fit."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from data_start import DATA, first_arrival_window

    from hysid.start import SHARP_N
    record, data, _ = first_arrival_window(DATA / "1992-04-25_petrolia")
    result, problem = identify_from_data(Masses(np.array([1.0])), [record], [data], Options(workers=2))
    tried = {t["start"]: t for t in result.start["tried"]}
    assert result.start["won"] == "sharp" and result.status.name == "BEST_FIT", result.start
    assert tried["sharp"]["explained"] > tried["hysteretic"]["explained"] + 0.03, tried
    assert result.model_error.explained >= 0.713 and problem.building.n[0] == SHARP_N
    assert result.start["hysteresis"]["passed"], result.start["hysteresis"]


def test_the_fits_from_the_masses_alone_take_the_callers_iteration_limit_else_twice_the_default(fmu_linear, record,
                                                                                              monkeypatch):
    """identify_from_data's fits run to DATA_ITERATIONS (100) unless the caller says otherwise: `iterations`, or
    options with another limit than the default 50 (a service config's); the CLI passes --max-iterations when given."""
    import hysid.identification
    from hysid.start import DATA_ITERATIONS, identify_from_data

    class Asked(Exception):
        pass

    def asked(problem, opts, *args, **kwargs):
        raise Asked(opts.max_iterations)
    monkeypatch.setattr(hysid.identification, "identify", asked)
    building, data = fmu_linear
    masses = Masses(building.m)
    for options, iterations, expected in [(None, None, DATA_ITERATIONS), (Options(max_iterations=30), None, 30),
                                          (Options(), 70, 70), (Options(max_iterations=30), 80, 80)]:
        with pytest.raises(Asked) as said:
            identify_from_data(masses, [record], [data], options, iterations=iterations)
        assert said.value.args == (expected,)
    assert DATA_ITERATIONS == 2 * Options.max_iterations
