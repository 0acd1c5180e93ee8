"""Linear modal identification (hysid.modal) against the closed form: the eigenvalues and eigenvectors of the
shear building's state matrix, computed here from the masses, stiffnesses and dampings alone, on responses that
the FMU computes. Then one channel, three of five floors, the moving windows of a yielding isolator, and the
messages of bad input."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from hysid import Building
from hysid.modal import ModalError, UnrelatedRecord, exchanged_by_shape, identify_modes, moving_windows
from hysid.problem import add_noise
from hysid.records import GroundMotion
from hysid.simulator import Simulator
from hysid.start import linear_response
from hysid.synthetic import kanai_tajimi

FLOORS = [f"a[{i}]" for i in range(1, 6)]


def closed_form(b: Building) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frequencies [Hz], damping ratios and displacement shapes (columns) of a linear shear building, ascending:
    the eigenvalues of [[0, I], [-M^-1 K, -M^-1 C]]; story i joins level i - 1 and level i (level 0 the ground)."""
    n = b.levels

    def assemble(story: np.ndarray) -> np.ndarray:
        matrix = np.zeros((n, n))
        for i in range(n):
            matrix[i, i] += story[i]
            if i > 0:
                matrix[i - 1, i - 1] += story[i]
                matrix[i - 1, i] -= story[i]
                matrix[i, i - 1] -= story[i]
        return matrix
    m_inv = np.diag(1 / b.m)
    state = np.block([[np.zeros((n, n)), np.eye(n)], [-m_inv @ assemble(b.k), -m_inv @ assemble(b.c)]])
    lam, vectors = np.linalg.eig(state)
    keep = lam.imag > 0
    lam, shapes = lam[keep], vectors[:n, keep]
    order = np.argsort(np.abs(lam))
    # an absolute acceleration's modal shape is lambda^2 times the displacement's: the same direction
    return np.abs(lam[order]) / (2 * np.pi), -lam[order].real / np.abs(lam[order]), shapes[:, order]


def mac(a: np.ndarray, b: np.ndarray) -> float:
    """Modal assurance criterion of two shapes (real or complex)."""
    return float(abs(np.vdot(a, b)) ** 2 / (np.vdot(a, a).real * np.vdot(b, b).real))


def linear_paper_building() -> Building:
    b = Building.paper(5)
    b.alpha[:] = 1.0
    return b


@pytest.fixture(scope="module")
def paper_response():
    """The paper's building made linear, 30 s of Kanai-Tajimi ground motion at 0.2 g, the five floors."""
    b = linear_paper_building()
    rec = kanai_tajimi(30.0, 0.01, np.random.default_rng(1), pga_g=0.2)
    with Simulator(b.levels, outputs=FLOORS) as sim:
        resp = sim.run(b, rec)
    return b, rec, {name: resp[name] for name in FLOORS}


def test_closed_form_reference_is_the_textbook_one():
    # the reference itself, against an independent formula: one level, omega = sqrt(k/m), zeta = c / (2 m omega)
    b = Building(m=[2.0], k=[800.0], c=[4.0], alpha=[1.0], beta=[0.5], gamma=[0.5], n=[2.0])
    f, z, _ = closed_form(b)
    assert f[0] == pytest.approx(math.sqrt(400.0) / (2 * math.pi), rel=1e-12)
    assert z[0] == pytest.approx(4.0 / (2 * 2.0 * 20.0), rel=1e-12)


@pytest.mark.parametrize("noise", [0.0, 0.05])
def test_paper_building_modes_against_closed_form(paper_response, noise):
    """Every mode of the paper's building is excited by this record (all five, 0.96-6.68 Hz, lie in the default
    band and are found): at 5 % noise frequencies within 0.5 %, shapes MAC > 0.99, damping within 10 % of the
    model's own (the output-error refinement's; the subspace estimate alone spread the first mode's 0.105 % by
    7 % over 16 noise seeds, its largest error 14 %). Noise-free, what is left is the sampled model's mismatch
    (the FMU's cubic input against the refinement's linear one): frequencies within 0.05 %, damping within 2 %."""
    b, rec, clean = paper_response
    measured = add_noise(clean, noise, np.random.default_rng(7)) if noise else clean
    est = identify_modes(rec.ag, measured, rec.dt)
    f_true, z_true, shapes = closed_form(b)
    assert len(est.modes) == 5, est.summary()
    assert [m.frequency for m in est.modes] == sorted(m.frequency for m in est.modes)
    for j, mode in enumerate(est.modes):
        assert mode.frequency == pytest.approx(f_true[j], rel=0.005 if noise else 0.0005), est.summary()[j]
        bound = 0.10 if noise else 0.02
        assert mode.damping == pytest.approx(z_true[j], rel=bound), est.summary()[j]
        shape = np.array([mode.shape[name] for name in FLOORS])
        assert mac(shape, shapes[:, j]) > 0.99, est.summary()[j]
        assert max(abs(shape)) == pytest.approx(1.0) and shape[np.argmax(abs(shape))] > 0
        assert mode.mpc > 0.95 and mode.stable_orders >= 3
    assert est.order in est.orders and est.rule and est.refined and est.explained > 0.99
    # the windows follow the first mode: this linear structure's frequency does not move
    assert len(est.windows) >= 4
    for w in est.windows:
        assert w.frequency == pytest.approx(f_true[0], rel=0.01)


def test_the_damping_over_noise_seeds_is_near_its_cramer_rao_bound(paper_response):
    """Over 16 noise seeds at 5 %: every mode's damping within 10 % of the model's own in every seed, and the first
    mode's spread within 2x its Cramer-Rao bound (the Fisher information of the linear shear model's closed form,
    k and c of every story, propagated to zeta_1: 1.1 % of 0.105 %; the subspace estimate alone spread by 6.8 %)."""
    b, rec, clean = paper_response
    f_true, z_true, _ = closed_form(b)
    _, jac = linear_response(b.m, b.k, b.c, rec, jacobian=True)
    sigma = np.array([0.05 * np.sqrt(np.mean(clean[name] ** 2)) for name in FLOORS])  # add_noise's 5 % of RMS
    white = (jac / sigma[None, :, None]).reshape(-1, 2 * b.levels)
    cov = np.linalg.inv(white.T @ white)
    q = np.log(np.r_[b.k, b.c])
    grad = np.zeros(q.size)
    for j in range(q.size):
        up = q.copy()
        up[j] += 1e-6
        moved = b.copy()
        moved.k, moved.c = np.exp(up[:b.levels]), np.exp(up[b.levels:])
        grad[j] = (closed_form(moved)[1][0] - z_true[0]) / 1e-6
    bound = math.sqrt(grad @ cov @ grad) / z_true[0]
    errors = []
    for seed in range(16):
        est = identify_modes(rec.ag, add_noise(clean, 0.05, np.random.default_rng(seed)), rec.dt, windows=False)
        assert len(est.modes) == 5 and est.refined, est.notes
        errors.append([m.damping / z_true[j] - 1 for j, m in enumerate(est.modes)])
    errors = np.array(errors)
    assert np.max(np.abs(errors)) < 0.10, np.abs(errors).max(0)
    assert 0.005 < bound < 0.02 and np.std(errors[:, 0]) < 2 * bound, (bound, np.std(errors[:, 0]))


def test_three_of_five_floors(paper_response):
    """Floors 1, 3 and 5 measured: the shapes at those floors, the frequencies of the modes found."""
    b, rec, clean = paper_response
    chosen = ["a[1]", "a[3]", "a[5]"]
    measured = add_noise({name: clean[name] for name in chosen}, 0.05, np.random.default_rng(3))
    est = identify_modes(rec.ag, measured, rec.dt, windows=False)
    f_true, z_true, shapes = closed_form(b)
    assert est.channels == chosen and est.windows == []
    assert len(est.modes) >= 3, est.summary()
    for mode in est.modes:
        j = int(np.argmin(abs(f_true - mode.frequency)))
        assert mode.frequency == pytest.approx(f_true[j], rel=0.005), mode
        shape = np.array([mode.shape[name] for name in chosen])
        assert mac(shape, shapes[[0, 2, 4], j]) > 0.99, mode
    found = {int(np.argmin(abs(f_true - m.frequency))) for m in est.modes}
    assert {0, 1, 2} <= found


def test_one_channel_oscillator():
    """One level, 3 Hz, 5 % damping, one response channel at 5 % noise (a bridge deck on its bent)."""
    w = 2 * math.pi * 3.0
    b = Building(m=[1.0], k=[w * w], c=[2 * 0.05 * w], alpha=[1.0], beta=[0.5], gamma=[0.5], n=[2.0])
    rec = kanai_tajimi(30.0, 0.01, np.random.default_rng(1), pga_g=0.2)
    with Simulator(1, outputs=["a[1]"]) as sim:
        clean = {"a[1]": sim.run(b, rec)["a[1]"]}
    measured = add_noise(clean, 0.05, np.random.default_rng(5))
    est = identify_modes(rec.ag, measured, rec.dt)
    f_true, z_true, _ = closed_form(b)
    assert len(est.modes) == 1, est.summary()
    mode = est.modes[0]
    assert mode.frequency == pytest.approx(f_true[0], rel=0.005)
    # and the undamped natural frequency, not the damped one (0.125 % lower at 5 % damping): over 16 noise
    # seeds the error was at most 0.025 %
    assert mode.frequency == pytest.approx(f_true[0], rel=0.0005)
    assert mode.damping == pytest.approx(z_true[0], rel=0.10)
    assert mode.shape == {"a[1]": 1.0} and mode.mpc == pytest.approx(1.0)
    # windows of 8 periods (2.7 s), step half a window: most found, each near 3 Hz
    assert est.window == pytest.approx(2.7)
    assert len(est.windows) >= 15
    assert all(x.frequency == pytest.approx(3.0, rel=0.03) for x in est.windows)


def test_complex_modes_of_non_proportional_damping():
    """Two levels, all the damping in the lower story (7 and 12 % of critical): complex modes, whose phase
    collinearity and best real shape the closed form's complex eigenvectors give."""
    b = Building(m=[1.0, 1.0], k=[600.0, 400.0], c=[10.0, 0.05], alpha=[1.0, 1.0], beta=[0.5, 0.5],
                 gamma=[0.5, 0.5], n=[2.0, 2.0])
    f_true, z_true, shapes = closed_form(b)
    rec = kanai_tajimi(30.0, 0.01, np.random.default_rng(1), pga_g=0.2)
    with Simulator(2, outputs=["a[1]", "a[2]"]) as sim:
        resp = sim.run(b, rec)
    measured = add_noise({"a[1]": resp["a[1]"], "a[2]": resp["a[2]"]}, 0.05, np.random.default_rng(2))
    est = identify_modes(rec.ag, measured, rec.dt, windows=False)
    assert len(est.modes) == 2, est.summary()
    for j, mode in enumerate(est.modes):
        phi = shapes[:, j]
        mpc_true = abs(np.sum(phi * phi)) ** 2 / np.sum(abs(phi) ** 2) ** 2
        real = np.real(phi * np.exp(-0.5j * np.angle(np.sum(phi * phi))))
        real /= real[np.argmax(abs(real))]
        assert mpc_true < 0.99                                  # the case is complex enough to tell
        assert mode.mpc == pytest.approx(mpc_true, abs=0.005)
        assert [mode.shape["a[1]"], mode.shape["a[2]"]] == pytest.approx(real, abs=0.03)
        assert mode.frequency == pytest.approx(f_true[j], rel=0.005)
        assert mode.damping == pytest.approx(z_true[j], rel=0.10)


def test_moving_windows_of_a_yielding_isolator():
    """The isolator yields at about 1 cm (Building.yielding): 30 s of weak shaking (isolator drift 4 mm at
    most), then 30 s of strong (6 cm). In the weak part the window frequency is the linear (initial stiffness)
    building's first within 3 %; in the strong part it is lower."""
    b = Building.yielding(5)
    linear = b.copy()
    linear.alpha[:] = 1.0
    f_linear = closed_form(linear)[0][0]
    t = np.arange(6001) * 0.01
    base = kanai_tajimi(60.0, 0.01, np.random.default_rng(3), pga_g=1.0).ag
    ag = base / np.max(np.abs(base)) * 9.81 * np.where(t < 30, 0.01, 0.3)
    with Simulator(5, outputs=FLOORS + ["x[1]"]) as sim:
        resp = sim.run(b, GroundMotion(ag, 0.01))
    assert np.max(np.abs(resp["x[1]"][t < 30])) < 0.005 < 0.03 < np.max(np.abs(resp["x[1]"][t >= 30]))
    outputs = {name: resp[name] for name in FLOORS}
    est = identify_modes(ag, outputs, 0.01)
    weak = [w for w in est.windows if w.end <= 30]
    strong = [w for w in est.windows if w.start >= 30]
    assert len(weak) >= 3 and len(strong) >= 3, [w.to_dict() for w in est.windows]
    for w in weak:
        assert w.frequency == pytest.approx(f_linear, rel=0.03)
    assert max(w.frequency for w in strong) < min(w.frequency for w in weak)
    assert np.median([w.frequency for w in strong]) < 0.97 * np.median([w.frequency for w in weak])
    # each window's input and response peaks, recomputed from the record
    for w in est.windows:
        span = (t >= w.start - 1e-9) & (t <= w.end + 1e-9)
        assert w.amplitude == pytest.approx(np.max(np.abs(ag[span])), rel=1e-9)
        peaks = [np.max(np.abs(outputs[n][span] - outputs[n].mean())) for n in FLOORS]
        assert w.response == pytest.approx(math.sqrt(np.mean(np.square(peaks))), rel=1e-9)
    assert np.median([w.amplitude for w in strong]) > 10 * np.median([w.amplitude for w in weak])
    # a linear model fits this record worse (its modes explain 63 %): below REFINE_EXPLAINED the output-error
    # refinement is not used, and the estimate says so
    assert not est.refined and est.explained < 0.9, est.notes
    assert any("subspace estimates are kept" in note for note in est.notes), est.notes
    # the function on its own gives the same windows
    alone = moving_windows(ag, outputs, 0.01)
    assert [w.to_dict() for w in alone] == [w.to_dict() for w in est.windows]


def test_noise_alone_is_refused_and_unchecked_has_no_modes():
    """Outputs that are noise, unrelated to the input: the channel checks refuse the record, naming why; unchecked,
    no pole is stable and physical in enough orders (the subspace step's own rejection, independent of them)."""
    rng = np.random.default_rng(11)
    rec = kanai_tajimi(30.0, 0.01, rng, pga_g=0.2)
    noise = {f"a[{i}]": rng.standard_normal(rec.ag.size) for i in (1, 2, 3)}
    with pytest.raises(UnrelatedRecord, match="no channel is related to the input: no band of coherence .*"
                                              "not a response to this ground motion"):
        identify_modes(rec.ag, noise, rec.dt)
    est = identify_modes(rec.ag, noise, rec.dt, check_channels=False)
    assert est.modes == [] and est.notes
    assert est.windows == []


def _another_event(paper_response) -> np.ndarray:
    """The paper building's second floor under another record of the same kind (seed 2): another event's response."""
    b, rec, _ = paper_response
    other = kanai_tajimi(30.0, 0.01, np.random.default_rng(2), pga_g=0.2)
    with Simulator(b.levels, outputs=["a[2]"]) as sim:
        return sim.run(b, other)["a[2]"]


@pytest.mark.parametrize("fault, words", [
    ("white noise", "not related to the input by any test"),
    ("another event", "not related to the input by any test"),
    ("noise floor", "not related to the input by any test"),
    ("zeros", "holds one value (0) over all 3001 samples"),
    ("stuck", "repeats one value"),
])
def test_a_channel_that_is_no_response_is_left_out_by_name_and_the_modes_stand(paper_response, fault, words):
    """One floor replaced by what the field delivers in its place (5 % sensor noise on the others): the channel is
    left out, named with its cause, and the five modes of the other floors are the closed form's (frequencies
    within 0.5 %, shapes MAC > 0.99 at the floors kept). Before the checks, white noise in a[3] gave a shape of 0.03
    there and a noise-floor a[4] one of 0.00, without a word."""
    b, rec, clean = paper_response
    measured = add_noise(clean, 0.05, np.random.default_rng(7))
    rng = np.random.default_rng(5)
    rms = float(np.sqrt(np.mean(clean["a[2]"] ** 2)))
    bad = {"white noise": rms * rng.standard_normal(rec.ag.size),
           "another event": _another_event(paper_response) if fault == "another event" else None,
           "noise floor": 1e-4 * rms * rng.standard_normal(rec.ag.size),
           "zeros": np.zeros(rec.ag.size),
           "stuck": np.where(np.arange(rec.ag.size) > 1200, 0.37, clean["a[2]"])}[fault]
    measured["a[2]"] = bad
    est = identify_modes(rec.ag, measured, rec.dt, windows=False)
    assert list(est.left_out) == ["a[2]"] and words in est.left_out["a[2]"], est.left_out
    assert est.channels == ["a[1]", "a[3]", "a[4]", "a[5]"]
    assert json.loads(json.dumps(est.to_dict()))["left_out"] == est.left_out
    f_true, _, shapes = closed_form(b)
    assert len(est.modes) == 5, est.summary()
    kept = [0, 2, 3, 4]
    for mode, f, shape in zip(est.modes, f_true, shapes.T):
        assert mode.frequency == pytest.approx(f, rel=5e-3)
        assert mac(np.array([mode.shape[c] for c in est.channels]), shape[kept]) > 0.99


@pytest.mark.parametrize("pair", [("a[2]", "a[5]"), ("a[3]", "a[4]"), ("a[1]", "a[4]")])
def test_two_channels_exchanged_are_read_from_the_first_two_modes_shapes(paper_response, pair):
    """A shear building's first mode grows with height (its drifts, shear over stiffness, all of one sign) and its
    second changes sign once: two floors' channels exchanged break both, and their exchange alone mends both (named,
    with a note in the estimate). Not named: the floors in order; a channel 100 times too large (every other floor
    then within 0.01 of the largest, in any order) or at twice or half its gain (the first mode's order broken, no
    mode's signs: a reviewer's 17 of 40 such channels were read as exchanged before the second mode confirmed it);
    three floors of five; and a[1] and a[2] exchanged, whose second mode has one sign (not told from a gain)."""
    _, rec, clean = paper_response
    measured = add_noise(clean, 0.05, np.random.default_rng(2))

    def exchanged(a: str, b: str) -> dict:
        out = dict(measured)
        out[a], out[b] = measured[b], measured[a]
        return out
    est = identify_modes(rec.ag, exchanged(*pair), rec.dt, windows=False)
    assert exchanged_by_shape(est)[:2] == pair
    assert any(n.startswith(f"{pair[0]} and {pair[1]} exchanged: the first mode (0.95") and "changes sign" in n
               for n in est.notes), est.notes
    for good in (measured, {**measured, "a[2]": 100 * measured["a[2]"]}, {**measured, "a[3]": 2 * measured["a[3]"]},
                 {**measured, "a[4]": 0.5 * measured["a[4]"]}, {c: measured[c] for c in ("a[1]", "a[3]", "a[5]")},
                 exchanged("a[1]", "a[2]")):
        est = identify_modes(rec.ag, good, rec.dt, windows=False)
        assert exchanged_by_shape(est) is None and not any("exchanged" in n for n in est.notes)


def test_estimate_is_json_ready_and_printable(paper_response):
    _, rec, clean = paper_response
    est = identify_modes(rec.ag, clean, rec.dt, max_modes=2, windows=False)
    assert len(est.modes) == 2
    data = json.loads(json.dumps(est.to_dict()))
    assert data["modes"][0]["frequency"] == est.modes[0].frequency
    assert data["channels"] == FLOORS and data["window"] is None
    lines = est.summary()
    assert len(lines) == 2
    # the first mode's line: 0.9586 Hz (the closed form's), 0.105 % damping, the shape [0.33 0.57 0.78 0.92 1]
    assert re.fullmatch(r"mode 1: 0\.95\d\d Hz \+- 0\.0\d\d\d, damping 0\.1\d\d % \+- 0\.\d\d\d, MPC 1\.00, "
                        r"shape a\[1\] 0\.3\d a\[2\] 0\.5\d a\[3\] 0\.7\d a\[4\] 0\.9\d a\[5\] 1\.00, "
                        r"stable in \d+ orders", lines[0]), lines[0]
    assert lines[1].startswith("mode 2: 2.81")


@pytest.mark.parametrize("change, words", [
    (lambda ag, out, dt: (ag[:150], {k: v[:150] for k, v in out.items()}, dt), "too short a record"),
    (lambda ag, out, dt: (ag, {"a[1]": out["a[1]"][:-1]}, dt), "mismatched lengths: channel 'a[1]'"),
    (lambda ag, out, dt: (ag, {"a[1]": np.where(np.arange(ag.size) == 7, np.nan, out["a[1]"])}, dt, False),
     "a[1] has 1 non-finite samples (the first at index 7"),
    (lambda ag, out, dt: (ag, {"a[1]": np.where(np.arange(ag.size) == 7, np.nan, out["a[1]"])}, dt),
     "no channel to identify modes from: a[1] has 1 NaN or inf samples (0.0333 %)"),
    (lambda ag, out, dt: (np.where(np.arange(ag.size) == 3, np.inf, ag), out, dt), "ag has 1 non-finite"),
    (lambda ag, out, dt: (ag, {}, dt), "no output channel"),
    (lambda ag, out, dt: (ag, out, 0.0), "dt must be a positive number"),
    (lambda ag, out, dt: (ag, {"a[1]": np.zeros(ag.size)}, dt, False), "channel 'a[1]' is constant"),
    (lambda ag, out, dt: (ag, {"a[1]": np.zeros(ag.size)}, dt), "no channel to identify modes from: a[1] holds one"),
])
def test_bad_input_is_named(paper_response, change, words):
    """Checked or not (check_channels), bad input is named."""
    _, rec, clean = paper_response
    ag, outputs, dt, *checked = change(rec.ag, clean, rec.dt)
    with pytest.raises(ModalError, match=re.escape(words)):
        identify_modes(ag, outputs, dt, check_channels=checked[0] if checked else True)


@pytest.mark.parametrize("lag", [0.3, -0.3, 1.2])
def test_a_record_late_or_early_on_every_channel_is_said_to_have_its_clock_off(paper_response, lag):
    """Every floor shifted against the ground (5 % noise): below half the channels' dominant frequency the floors
    follow the ground, and one lag there on every channel is the record's clock's, said with its size and sign in a
    note, no model needed (a 0.2 s late record gave five modes without a word); not a refusal while the channels are
    related to the input, since a heavily damped or yielding structure's own phase can read so too (3 of a
    reviewer's 600 healthy records)."""
    _, rec, clean = paper_response
    shift = int(round(abs(lag) / rec.dt))
    moved = {c: np.r_[np.zeros(shift), v[:-shift]] if lag > 0 else np.r_[v[shift:], np.zeros(shift)]
             for c, v in clean.items()}
    est = identify_modes(rec.ag, add_noise(moved, 0.05, np.random.default_rng(4)), rec.dt, windows=False)
    said = [n for n in est.notes if n.startswith("every channel runs") and "the record's clock is off" in n]
    assert said and re.search(f"runs {abs(lag):g}[0-9]* s {'behind' if lag > 0 else 'ahead of'} the ground", said[0])
    assert "unless a heavily damped or yielding structure's own phase reads so" in said[0]
    assert est.clock == said[0]
    assert not any("clock" in n for n in identify_modes(rec.ag, clean, rec.dt, windows=False).notes)


def test_a_late_record_no_channel_of_which_is_related_is_refused_naming_its_clock():
    """The paper's building, 10 s of El Centro, every floor 1 s late: no relation test relates a channel to the input,
    and every channel runs 1 s behind the ground: refused, the clock named as the likely cause (its modes, found
    still, gave a first-mode damping seven times the model's, exit 0)."""
    from hysid import el_centro
    rec = el_centro(10.0)
    with Simulator(5, outputs=FLOORS) as sim:
        r = sim.run(Building.paper(), rec)
    late = add_noise({c: np.r_[np.zeros(50), r[c][:-50]] for c in FLOORS}, 0.05, np.random.default_rng(1))
    with pytest.raises(UnrelatedRecord, match="no channel is related to the input.*; and every channel runs "
                                              r"(0\.9[5-9]|1\.0)[0-9]* s behind the ground"):
        identify_modes(rec.ag, late, rec.dt)


def test_the_channel_checks_take_any_names_and_refuse_a_few_samples_in_words(paper_response):
    """Channels named otherwise than a[i] have no floors to order (no exchange read, no error: a reviewer's s1, s2, s3
    raised ValueError); a record of 5 samples is too short in words, not the tapers' ValueError."""
    _, rec, clean = paper_response
    named = {f"s{i}": clean[f"a[{i}]"] for i in (1, 2, 3)}
    est = identify_modes(rec.ag, named, rec.dt, windows=False)
    assert est.modes and est.channels == ["s1", "s2", "s3"] and exchanged_by_shape(est) is None
    with pytest.raises(ModalError, match="too short a record: 5 samples"):
        identify_modes(rec.ag[:5], {c: v[:5] for c, v in clean.items()}, rec.dt)


def test_bad_options_are_named(paper_response):
    _, rec, clean = paper_response
    with pytest.raises(ModalError, match="fmax = 45 Hz is above 0.8 x the Nyquist frequency 50 Hz"):
        identify_modes(rec.ag, clean, rec.dt, fmax=45.0)
    with pytest.raises(ModalError, match="max_modes must be a positive integer"):
        identify_modes(rec.ag, clean, rec.dt, max_modes=0)
    with pytest.raises(ModalError, match="the window of 40 s is longer than the record"):
        identify_modes(rec.ag, clean, rec.dt, window=40.0)
