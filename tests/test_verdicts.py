"""The verdict on data the field gets wrong (issue 21): data no structure made is never a fit, a faulty channel
is named with its cause and number and left out, parameters that collapsed are flagged, and the command line
says it on stderr with an exit code of its own. The full table over two buildings is bench/verdicts.py."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import chi2

from hysid import Building, Options, Problem, Simulator, Status, el_centro, identify
from hysid.cli import exit_code, main
from hysid.measurements import write_response_csv
from hysid.problem import default_parameters
from hysid.records import G

CHANNELS = ["a[1]", "a[2]", "a[3]"]


@pytest.fixture(scope="module")
def clean():
    """The 3-level yielding building under El Centro 4 s, and its floor accelerations."""
    truth, record = Building.yielding(3), el_centro(4.0)
    with Simulator(3, outputs=CHANNELS) as sim:
        response = sim.run(truth, record)
    return truth, record, {c: response[c].copy() for c in CHANNELS}


def noisy(clean: dict, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    return {c: v + 0.05 * float(np.sqrt(np.mean(v ** 2))) * rng.standard_normal(v.size) for c, v in clean.items()}


def fit(truth, record, measured, building=None):
    b = building or truth
    return identify(Problem.create(b, record, measured, default_parameters(b), prior=0.3), Options(workers=2))


def faults_of(result) -> dict[str, list]:
    out: dict[str, list] = {}
    for _, f in result.screening.faults:
        out.setdefault(f.channel, []).append(f)
    return out


def k_within(result, truth, z: float = 4.0) -> bool:
    tv = truth.parameters()
    return all(abs(result.values[j] - tv[n]) <= z * result.std[j] for j, n in enumerate(result.names) if n[0] == "k")


def test_good_data_converge_with_nothing_found(clean):
    truth, record, data = clean
    r = fit(truth, record, noisy(data, 1))
    assert r.status == Status.CONVERGED and exit_code(r) == 0
    assert r.screening.faults == [] and r.screening.dropped == [] and r.collapsed == []
    assert k_within(r, truth)
    assert all(s > 0.9 for s in r.screening.skill[0].values())


def test_white_noise_for_data_is_inconsistent_not_a_fit(clean):
    truth, record, data = clean
    rng = np.random.default_rng(2)
    fake = {c: float(np.sqrt(np.mean(v ** 2))) * rng.standard_normal(v.size) for c, v in data.items()}
    r = fit(truth, record, fake)
    assert r.status == Status.INCONSISTENT and not r.converged and exit_code(r) == 4
    assert "not" in r.reason and "response" in r.reason


def test_units_of_every_channel_are_named_with_their_factor(clean):
    truth, record, data = clean
    for factor, unit in ((100.0, "cm/s^2"), (1 / G, "g")):
        r = fit(truth, record, {c: factor * v for c, v in noisy(data, 3).items()})
        assert r.status == Status.INCONSISTENT and exit_code(r) == 4
        found = faults_of(r)
        assert set(found) == set(CHANNELS)
        for c in CHANNELS:
            assert found[c][0].kind == "units" and found[c][0].value == pytest.approx(factor, rel=0.2)
        assert unit in r.reason


def test_every_channel_in_cm_per_s2_against_a_start_30_percent_off_is_named_the_records_units(clean):
    """Every floor x100 against a start 30 % off: each channel's correlation with the start's prediction is too low
    for its own units check (a reviewer's record: 0.12-0.38), and the refusal blamed noise; every channel reading 100x
    the start's amplitude is the record's units, said so."""
    truth, record, data = clean
    guess = truth.with_values({n: v * (1.3 if i % 2 else 0.7) for i, (n, v) in
                               enumerate(truth.parameters().items()) if n[0] in "kc"})
    r = fit(truth, record, {c: 100 * v for c, v in noisy(data, 15).items()}, building=guess)
    assert r.status == Status.INCONSISTENT and "every channel reads 100x the start's predicted amplitude" in r.reason
    assert "cm/s^2 where m/s^2 is expected" in r.reason


def test_a_flipped_channel_is_named_left_out_and_the_rest_fitted(clean):
    truth, record, data = clean
    m = noisy(data, 4)
    m["a[2]"] = -m["a[2]"]
    r = fit(truth, record, m)
    assert [(f.kind, f.channel) for _, f in r.screening.faults] == [("sign", "a[2]")]
    assert r.screening.dropped == [(0, "a[2]")] and r.channels == [["a[1]", "a[3]"]]
    assert r.converged and k_within(r, truth)


@pytest.mark.parametrize("what", ["white noise", "another event", "noise floor"])
def test_a_channel_that_is_no_response_is_named_left_out_and_the_rest_fitted(what, clean):
    """One floor's channel replaced by what no ground motion made of it: white noise of its RMS, the same floor's
    response to another event (the building under El Centro's seconds 4-8 for 0-4), or a dead sensor's noise floor
    (a hundredth of its RMS): named incoherent on that channel, left out, and the rest fitted to the truth (a
    reviewer's three, each called converged, the channel unnamed)."""
    truth, record, data = clean
    m = noisy(data, 8)
    rms = float(np.sqrt(np.mean(m["a[2]"] ** 2)))
    rng = np.random.default_rng(9)
    if what == "white noise":
        m["a[2]"] = rms * rng.standard_normal(m["a[2]"].size)
    elif what == "noise floor":
        m["a[2]"] = 0.01 * rms * rng.standard_normal(m["a[2]"].size)
    else:
        later = el_centro(8.0)
        other = type(record)(later.ag[200:], later.dt, "El Centro 4-8 s")
        with Simulator(3, outputs=CHANNELS) as sim:
            m["a[2]"] = sim.run(truth, other)["a[2]"]
    r = fit(truth, record, m)
    assert [(f.kind, f.channel) for _, f in r.screening.faults] == [("incoherent", "a[2]")], r.screening.faults
    assert r.screening.dropped == [(0, "a[2]")] and r.channels == [["a[1]", "a[3]"]]
    assert r.converged and k_within(r, truth)


def test_a_half_gain_channel_is_found_against_the_fit_without_it(clean):
    truth, record, data = clean
    m = noisy(data, 5)
    m["a[3]"] = 0.5 * m["a[3]"]
    r = fit(truth, record, m)
    found = faults_of(r)
    assert list(found) == ["a[3]"] and found["a[3]"][0].kind == "gain"
    assert found["a[3]"][0].value == pytest.approx(0.5, abs=0.05)  # left out of the fit: not pulled toward 1
    assert (0, "a[3]") in r.screening.dropped and k_within(r, truth)


def test_a_dead_channel_is_left_out_and_a_late_clock_refused_with_its_lag(clean):
    truth, record, data = clean
    m = noisy(data, 6)
    m["a[1]"] = np.full(m["a[1]"].size, 0.02)
    r = fit(truth, record, m)
    assert faults_of(r)["a[1]"][0].kind == "dead" and (0, "a[1]") in r.screening.dropped and r.converged
    m["a[1]"] = np.zeros(m["a[1]"].size)  # all zeros, as a constant: dead and left out (it stopped the whole fit)
    r = fit(truth, record, m)
    assert faults_of(r)["a[1]"][0].kind == "dead" and (0, "a[1]") in r.screening.dropped and r.converged
    lag = int(round(1.0 / record.dt))
    late = noisy({c: np.concatenate([np.zeros(lag), v[:-lag]]) for c, v in data.items()}, 7)
    r = fit(truth, record, late)
    assert r.status == Status.INCONSISTENT and exit_code(r) == 4
    clocks = [f for _, f in r.screening.faults if f.kind == "clock"]
    assert clocks and all(f.value == pytest.approx(1.0, abs=2 * record.dt) for f in clocks), r.reason


def test_every_response_reversed_is_one_cause_not_as_many_faulty_sensors(clean):
    """The ground channel's polarity reversed (or the clock off by half a period) reads as every floor reversed: one
    cause is named, not three sensors."""
    truth, record, data = clean
    r = fit(truth, record, {c: -v for c, v in noisy(data, 11).items()})
    assert r.status == Status.INCONSISTENT and exit_code(r) == 4
    assert "ground channel's polarity" in r.reason and "record's clock" in r.reason and "3 reversed" in r.reason
    assert {f.channel for _, f in r.screening.faults if f.kind == "sign"} == set(CHANNELS)


def test_the_ground_half_a_period_late_is_one_cause_reversed_and_late():
    """The paper's building (first period about 1 s), its ground 0.5 s late: four floors read reversed and one
    0.52 s ahead; one cause is named with both readings."""
    from hysid import GroundMotion
    from hysid.demo import initial_guess
    truth, record = Building.paper(5), el_centro(4.0)
    with Simulator(5) as sim:
        response = sim.run(truth, record)
    late = GroundMotion(np.r_[np.zeros(25), record.ag[:-25]], record.dt)
    rng = np.random.default_rng(3)
    data = {f"a[{i}]": response[f"a[{i}]"] + 0.05 * np.std(response[f"a[{i}]"]) * rng.standard_normal(late.ag.size)
            for i in range(1, 6)}
    start = initial_guess(truth, np.random.default_rng(2))
    r = identify(Problem.create(start, late, data, default_parameters(start), prior=0.3), Options(workers=2))
    assert r.status == Status.INCONSISTENT, r.reason
    assert "4 reversed, 1 off by 0.52" in r.reason and "record's clock" in r.reason, r.reason


def test_the_ground_a_tenth_of_a_second_late_against_a_start_30_percent_off_blames_no_floor():
    """Against an engineer's start 30 % off, the ground 0.1 s late (a tenth of the first period) moves every floor by
    about one lag, which a stiffer structure could too: no floor is blamed for its own clock and left out (two of five
    were, as sensor faults), and the data checks say what the lag may be, the ground channel's clock among it; the fit
    is not called converged."""
    from hysid import GroundMotion
    from hysid.demo import initial_guess
    truth, record = Building.paper(5), el_centro(10.0)
    with Simulator(5) as sim:
        response = sim.run(truth, record)
    lag = int(round(0.1 / record.dt))
    late = GroundMotion(np.r_[np.zeros(lag), record.ag[:-lag]], record.dt)
    rng = np.random.default_rng(0)
    data = {f"a[{i}]": response[f"a[{i}]"] + 0.05 * np.std(response[f"a[{i}]"]) * rng.standard_normal(late.ag.size)
            for i in range(1, 6)}
    start = initial_guess(truth, np.random.default_rng(1))
    r = identify(Problem.create(start, late, data, default_parameters(start), prior=0.3), Options(workers=2))
    assert not r.screening.dropped and not [f for _, f in r.screening.faults if f.kind == "clock"], r.screening.faults
    assert any("ground channel ag" in n and "late" in n for n in r.screening.notes), r.screening.notes
    assert r.status != Status.CONVERGED, r.status


@pytest.mark.parametrize("lag", [0.3, -0.3])
def test_a_record_late_or_early_on_every_channel_against_a_start_30_percent_off_is_refused_naming_its_clock(lag):
    """The floors 0.3 s behind (or ahead of) the ground on every channel, against an engineer's start 30 % off: the
    whole band's clock check asks a near-exact prediction and the fit ended at a local minimum blamed on the start (a
    reviewer's); below half the start's first frequency the floors follow the ground whatever the stiffness, and one
    lag there on every channel is the record's clock, refused with its size and sign. Without the lag the same record
    from the same start is fitted (not refused)."""
    from hysid.demo import initial_guess
    truth, record = Building.paper(5), el_centro(10.0)
    with Simulator(5) as sim:
        response = sim.run(truth, record)
    shift = int(round(abs(lag) / record.dt))
    rng = np.random.default_rng(4)

    def moved(v: np.ndarray) -> np.ndarray:
        return np.r_[np.zeros(shift), v[:-shift]] if lag > 0 else np.r_[v[shift:], np.zeros(shift)]
    data = {f"a[{i}]": moved(response[f"a[{i}]"]) for i in range(1, 6)}
    data = {c: v + 0.05 * np.std(v) * rng.standard_normal(v.size) for c, v in data.items()}
    start = initial_guess(truth, np.random.default_rng(1))
    r = identify(Problem.create(start, record, data, default_parameters(start), prior=0.3), Options(workers=2))
    assert r.status == Status.INCONSISTENT and exit_code(r) == 4, r.reason
    side = "behind" if lag > 0 else "ahead of"
    assert "every channel runs 0.3" in r.reason and f"s {side} the start's prediction below" in r.reason, r.reason
    assert "the record's clock is off" in r.reason and r.simulations < 5, r.reason
    unmoved = {c: v + 0.05 * np.std(v) * rng.standard_normal(v.size) for c, v in
               ((f"a[{i}]", response[f"a[{i}]"]) for i in range(1, 6))}
    r = identify(Problem.create(start, record, unmoved, default_parameters(start), prior=0.3), Options(workers=2))
    assert r.status != Status.INCONSISTENT and "clock" not in (r.reason or ""), r.reason


def test_a_yielding_isolators_secant_band_tells_its_phase_from_a_clock():
    """A 4-level building whose isolator yields (post-yield ratio 0.15) under 30 s of 0.3 g, from a start 20 % off in
    every value: in the band below half its first frequency at rest every floor lags the start by 0.13-0.23 s (the
    yielded isolator's phase, no clock; bench/verdicts.py's good record of it was refused as late), below half its
    dominant (secant) frequency by at most 0.18 s with no gain in correlation: no record is refused; the same records
    0.3 s and 1 s late are, each with its lag (within 0.1 s or 20 %: the low band reads the yielded phase too)."""
    from hysid import screening
    from hysid.synthetic import kanai_tajimi
    truth = Building(m=[900.0, 700.0, 600.0, 450.0], k=[150e3, 320e3, 260e3, 180e3], c=[120.0, 250.0, 200.0, 150.0],
                     alpha=[0.15, 1, 1, 1], beta=[3000.0, 0.5, 0.5, 0.5], gamma=[3000.0, 0.5, 0.5, 0.5],
                     n=[1.5, 2, 2, 2])
    names = default_parameters(truth)
    values = truth.parameters()
    start = truth.with_values({n: values[n] * (1.2 if j % 2 == 0 else 0.85) for j, n in enumerate(names)})
    channels = [f"a[{i}]" for i in range(1, 5)]
    with Simulator(4, outputs=channels) as sim:
        for seed in range(3):
            rec = kanai_tajimi(30.0, 0.01, np.random.default_rng(2000 + seed), pga_g=0.3)
            y, p = sim.run(truth, rec), sim.run(start, rec)
            rng = np.random.default_rng(seed)
            measured = {c: y[c] + 0.05 * np.std(y[c]) * rng.standard_normal(y[c].size) for c in channels}
            predicted = {c: p[c] for c in channels}
            problem = Problem.create(start, rec, measured, names, prior=0.3)
            assert screening.record_clock(problem, 0, predicted) is None, seed
            for lag in (0.3, 1.0):
                n = int(round(lag / rec.dt))
                late = {c: np.r_[np.zeros(n), v[:-n]] for c, v in measured.items()}
                why = screening.record_clock(Problem.create(start, rec, late, names, prior=0.3), 0, predicted)
                assert why is not None and "the record's clock is off" in why, (seed, lag)
                found = float(why.split("every channel runs ")[1].split(" s")[0])
                assert found == pytest.approx(lag, rel=0.2, abs=0.1), (seed, lag, why)
            # 10 s of it hold under four periods of the band (0.2 Hz): no lag is read there, none refused
            from hysid import GroundMotion
            short = Problem.create(start, GroundMotion(rec.ag[:1001], rec.dt),
                                   {c: np.r_[np.zeros(30), v[:971]] for c, v in measured.items()}, names, prior=0.3)
            assert screening.record_clock(short, 0, {c: v[:1001] for c, v in predicted.items()}) is None


def test_an_isolated_buildings_isolator_change_is_no_clock():
    """A building whose first mode dominates (the paper's, its upper stories 10 times stiffer and its isolator at 0.3):
    its isolator 6-12 % softer or 10 % stiffer, against the unchanged model, delays every floor by one lag at a
    correlation of 0.98-0.99 there, as a late ground would; but the lag drifts through the record (a frequency unlike
    the model's), where a clock's does not: no record is refused and no channel is left out. These six records were
    refused as ag's clock before the two halves were compared (12 of 80: five sizes, eight records, 1 and 2 %
    noise)."""
    from hysid import screening
    from hysid.problem import PAPER_PARAMETERS
    from hysid.sensitivity import ResponseModel
    from hysid.synthetic import kanai_tajimi
    iso = Building.paper()
    iso.k[1:] *= 10
    iso.k[0] *= 0.3
    opts = Options(workers=1)
    with Simulator(5) as sim:
        for factor, seed in ((0.88, 5), (0.9, 4), (0.9, 5), (0.94, 5), (1.1, 4), (1.1, 5)):
            rec = kanai_tajimi(4.0, 0.02, np.random.default_rng(seed))
            y = sim.run(iso.with_values({"k[1]": iso.k[0] * factor}), rec)
            noise = np.random.default_rng(100 + seed)
            data = {c: y[c] + 0.02 * np.std(y[c]) * noise.standard_normal(rec.ag.size) for c in
                    (f"a[{i}]" for i in range(1, 6))}
            p = Problem.create(iso, rec, data, PAPER_PARAMETERS, prior=0.1)
            with ResponseModel.for_options(p, opts, sim) as model:
                s = screening.before(p, opts, model, screening.COMPARISON_DROPS)
            assert s.refused is None and not s.dropped, (factor, seed, s.refused, s.dropped)


def test_a_monitored_structures_record_whose_ground_is_late_names_the_ground_channels_clock():
    """Against a monitored structure's prediction (its posterior: the model describes it), the ground 0.06 s and 0.2 s
    late (3 and 10 samples, well under half the first period of 1.04 s) moves every floor by one delay that makes the
    prediction exact (corr 0.998-0.999 there): the record is not folded, and the reason names ag's clock and its
    lag. A change of the structure is no clock: the isolator 30 % softer, or every story 20 % softer, is folded as a
    change (fitted afresh), its floors' phases moved unequally."""
    import copy

    from hysid.departures import measured
    from hysid.problem import PAPER_PARAMETERS
    from hysid.records import GroundMotion
    from hysid.sequential import Monitor, MonitorSettings
    from hysid.synthetic import kanai_tajimi
    rng = np.random.default_rng(4)
    truth = Building.paper()
    monitor = Monitor(truth, PAPER_PARAMETERS, MonitorSettings())
    for j in range(3):
        rec = kanai_tajimi(4.0, 0.02, rng)
        assert monitor.add(f"r{j}", rec, measured("white-noise", truth, rec, seed=j)).folded
    rec = kanai_tajimi(4.0, 0.02, rng)
    data = measured("white-noise", truth, rec, seed=10)
    for lag in (0.06, 0.2):
        k = int(round(lag / rec.dt))
        up = copy.deepcopy(monitor).add("late", GroundMotion(np.r_[np.zeros(k), rec.ag[:-k]], rec.dt), data)
        assert not up.folded and "ground channel ag's" in up.error and f"({k} samples) ahead" in up.error, up.error
        assert " s late against every floor" in up.error, up.error
    p = truth.parameters()
    for change in ({"k[1]": 0.7}, {f"k[{i}]": 0.8 for i in range(1, 6)}):
        changed = truth.with_values({n: p[n] * f for n, f in change.items()})
        up = copy.deepcopy(monitor).add("changed", rec, measured("white-noise", changed, rec, seed=11))
        assert up.folded and up.conflict and up.error is None, up.error


def test_noise_that_one_channel_passes_by_chance_is_refused_by_the_shifted_input():
    """The paper's building, 4 s, every floor replaced by white noise: at the screening's hint level one channel of
    five passes a relation test by chance, so the data are fitted; the fit explains nothing beyond the ground's
    motion, and the shifted-input null, run before any advice to start elsewhere, refuses them."""
    from hysid.demo import initial_guess
    truth, record = Building.paper(5), el_centro(4.0)
    with Simulator(5) as sim:
        response = sim.run(truth, record)
    rng = np.random.default_rng(0)
    fake = {f"a[{i}]": np.std(response[f"a[{i}]"]) * rng.standard_normal(record.ag.size) for i in range(1, 6)}
    start = initial_guess(truth, np.random.default_rng(2))
    problem = Problem.create(start, record, fake, default_parameters(start), prior=0.3)
    r = identify(problem, Options(workers=2))
    assert r.screening.coherence[0]["consistent"], r.screening.coherence  # the path: some channel passed
    assert r.status == Status.INCONSISTENT and "shifted by half the record" in r.reason, r.reason
    # another model's null that these data failed (hysid.start's linear story's) is not taken for this fit's: its own
    # runs, at half the level (either test may let data through), and refuses them the same way
    asked = []
    failed = dict(r.screening.null, passed=False, explained=0.0)
    again = identify(problem, Options(workers=2), null=lambda: asked.append(1) or failed)
    assert asked == [1] and again.status == Status.INCONSISTENT and "shifted by half the record" in again.reason
    assert again.screening.null["statistic"] == pytest.approx(r.screening.null["statistic"], rel=1e-9)
    assert again.screening.null["threshold"] == pytest.approx(chi2.ppf(1 - 0.5e-3, r.screening.null["dof"]))


def test_noise_that_the_model_cannot_follow_is_refused_naming_the_unrelated_channels(clean):
    """White noise for the 3-level building's floors (bench/verdicts.py's case A, seed 0), the start 20 % off: one
    channel of three passes a relation test by chance, the fit explains less than no response at all (the shifted
    input cannot judge a fit that poor), and the two channels related by no test are named."""
    truth, record, data = clean
    rng = np.random.default_rng(0)
    noisy(data, 0)  # the bench's draws for its good case come first
    for v in data.values():
        rng.standard_normal(v.size)
    fake = {c: float(np.sqrt(np.mean(v ** 2))) * rng.standard_normal(v.size) for c, v in data.items()}
    values = truth.parameters()
    start = truth.with_values({n: values[n] * (1.2 if j % 2 == 0 else 0.85)
                               for j, n in enumerate(default_parameters(truth))})
    r = fit(truth, record, fake, start)
    assert r.status == Status.INCONSISTENT and exit_code(r) == 4, r.reason
    assert "a[1], a[3] (2 of 3 channels) are related to the input by no test" in r.reason, r.reason


def test_a_model_with_levels_the_data_do_not_have_is_flagged(clean):
    truth, record, data = clean
    five = Building(**{k: np.concatenate([getattr(truth, k), getattr(truth, k)[-1:].repeat(2)])
                       for k in ("m", "k", "c", "alpha", "beta", "gamma", "n")})
    r = fit(truth, record, noisy(data, 8), five)
    # k[4], k[5] are not in the data: the prior holds them, or they collapse; never a clean exit
    assert exit_code(r) != 0 or all(d < 0.5 for n, d in zip(r.names, r.data_share) if n in ("k[4]", "k[5]"))


def test_the_command_line_says_the_verdict_on_stderr_with_its_exit_code(clean, tmp_path, capsys):
    truth, record, data = clean
    building = tmp_path / "b.toml"
    building.write_text(truth.to_toml())
    good, fake = tmp_path / "good.csv", tmp_path / "noise.csv"
    from hysid.simulator import Response
    m = noisy(data, 9)
    m["a[2]"] = -m["a[2]"]
    t = record.t
    write_response_csv(Response(t, record.ag, list(m), np.column_stack([m[c] for c in m])), good)
    rng = np.random.default_rng(10)
    write_response_csv(Response(t, record.ag, list(m), rng.standard_normal((t.size, 3))), fake)
    out = tmp_path / "r.json"
    assert main(["identify", "--measured", str(good), "--building", str(building), "--out", str(out),
                 "--no-progress"]) == 0
    said = capsys.readouterr()
    assert "hysid: warning: a[2]" in said.err and "sign" in said.out and "(left out)" in said.out
    saved = json.loads(out.read_text())
    assert saved["provenance"]["data_sha256"] and saved["provenance"]["fmu_sources_sha256"]
    assert saved["screening"]["dropped"] == [{"record": 0, "channel": "a[2]"}]
    assert main(["identify", "--measured", str(fake), "--building", str(building), "--out", str(out),
                 "--no-progress"]) == 4
    said = capsys.readouterr()
    assert "hysid: error:" in said.err and json.loads(out.read_text())["status_name"] == "inconsistent"


def test_the_autocorrelation_overlap_is_bartletts_closed_form():
    """Two independent AR(1) series, coefficients a and b: a chance fit of one to the other explains
    (1 + ab) / (1 - ab) times what it would between white series (Bartlett 1935); white against anything: 1."""
    from scipy.signal import lfilter

    from hysid.screening import autocorrelation_overlap
    rng = np.random.default_rng(7)
    n = 400_000
    x = lfilter([1.0], [1.0, -0.9], rng.standard_normal(n))
    e = lfilter([1.0], [1.0, -0.8], rng.standard_normal(n))
    assert autocorrelation_overlap(x, e, lags=400) == pytest.approx((1 + 0.72) / (1 - 0.72), rel=0.05)
    assert autocorrelation_overlap(x, rng.standard_normal(n), lags=400) == pytest.approx(1.0, abs=0.05)


def _deck_window(event: str):
    """A Painter Street event as bench/data_start.py poses it (30 s from 1 s before the first arrival, the bent's
    base as the ground, the deck as a[1]): its record and data."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from data_start import DATA, first_arrival_window
    record, data, _ = first_arrival_window(DATA / event)
    return record, data


def _phase_randomised_deck(seed: int):
    """Painter Street's second 1992 aftershock with the deck's record replaced by one of its spectrum and random
    phases (bench/unrelated_records.py's): no response to this input, the deck's colour."""
    record, data = _deck_window("1992-04-26_petrolia_aftershock2")  # puts bench/ on the path
    from unrelated_records import phase_randomised
    return record, {"a[1]": phase_randomised(data["a[1]"], seed)}


@pytest.mark.parametrize("seed", [0, 23])
def test_a_phase_randomised_deck_record_is_refused_not_sent_to_start_elsewhere(seed):
    """From the deck's mass alone, two phase-randomised copies whose fits end at the model's limit of no response
    (explaining 0 and -0.03 %) with starts that disagree: they are tested against the shifted input and refused
    (they ended local_minimum, 'start elsewhere', before: 6 of 25 such copies did)."""
    from hysid.building import Masses
    from hysid.start import identify_from_data
    record, data = _phase_randomised_deck(seed)
    result, _ = identify_from_data(Masses(np.array([1.0])), [record], [data], Options(workers=2))
    assert result.status == Status.INCONSISTENT, (result.status, result.reason)
    assert "shifted by half the record" in result.reason


def test_the_linear_storys_null_counts_a_narrowband_records_effective_samples():
    """A phase-randomised deck copy (seed 3) that the linear story's fit explains 2.4 % of, against its shifted input
    fitted from the closed form's own start for that input: 2 log LR about 40 over 6000 samples, which passed; over
    the deck's effective samples (the autocorrelation overlap about 3.6) it is below the half level's threshold, and
    the linear fit is refused (its null no longer stands for the hysteretic fit's)."""
    from dataclasses import replace as with_

    from hysid.building import Masses
    from hysid.problem import Problem
    from hysid.start import data_prior, data_start, fitted_parameters, shifted_linear_start
    record, data = _phase_randomised_deck(3)
    masses = Masses(np.array([1.0]))
    linear = data_start(masses, [record], [data]).linear
    names = fitted_parameters(linear)
    problem = Problem.create(linear, [record], [data], names, prior=data_prior(names))
    opts = Options(workers=2, continuation=0.0, restarts=0)
    result = identify(problem, with_(opts, screen_alpha=opts.screen_alpha / 2),
                      null_start=shifted_linear_start(masses))
    null = result.screening.null
    assert result.status == Status.INCONSISTENT and null is not None and not null["passed"], result.reason
    assert null["likelihood_ratio"] > null["threshold"] and null["overlap"] > 2.0, null
    assert null["statistic"] == pytest.approx(null["likelihood_ratio"] / null["overlap"], rel=1e-12)


def test_a_local_minimum_that_explains_no_more_than_chance_says_both_causes_and_keeps_its_status():
    """Ferndale's 2022 deck record from the transfer function's peak (the Bouc-Wen story, prior 30 %): starts that
    disagree, 7.3 % explained, and a shifted-input null that it does not beat in the deck's effective samples. The
    record is the deck's response (from the masses alone the fit explains 32 %), so one local minimum does not refuse
    it: it stays local_minimum, and the note says either a better minimum exists or the data are not the response."""
    import math

    record, data = _deck_window("2022-12-20_ferndale")  # puts bench/ on the path
    from real_records import START, transfer_peak
    w = 2 * math.pi * transfer_peak(record, data)
    start = START.with_values({"k[1]": w * w, "c[1]": 2 * 0.05 * w})  # bench/data_start.py's "transfer" start
    result = identify(Problem.create(start, record, data, default_parameters(start), prior=0.3), Options(workers=2))
    null = result.screening.null
    assert result.status == Status.LOCAL_MINIMUM, (result.status, result.reason)
    assert null is not None and not null["passed"] and null["overlap"] > 5, null
    assert any("a better minimum may exist" in n and "not this structure's response" in n
               for n in result.screening.notes), result.screening.notes


def test_a_nested_models_null_bounds_this_one_only_on_the_same_channels_and_within_the_bounds():
    """_nested_bound (the linear story's failed null standing for the hysteretic fit's own): None where the other
    fit had other channels (a channel one model's checks left out), or where alpha is bounded below 1 (no longer
    nested)."""
    from types import SimpleNamespace

    from hysid.identification import _nested_bound
    from hysid.problem import Problem
    record, data = _deck_window("1992-04-26_petrolia_aftershock2")
    b = Building(m=[1.0], k=[400.0], c=[2.0], alpha=[0.5], beta=[50.0], gamma=[50.0], n=[2.0])
    names = ["k[1]", "c[1]", "alpha[1]", "beta[1]", "gamma[1]"]
    other = {"channels": [["a[2]"]], "null_values": {"k[1]": 300.0, "c[1]": 1.0}, "likelihood_ratio": 1.0,
             "data_cost": 0.0}
    fit = Problem.create(b, [record], [data], names)
    assert _nested_bound(fit, SimpleNamespace(values=fit.initial_values()), other) is None
    bounded = Problem.create(b, [record], [data], names, bounds={"alpha[1]": (0.0, 0.8)})
    same = dict(other, channels=[["a[1]"]])
    assert _nested_bound(bounded, SimpleNamespace(values=bounded.initial_values()), same) is None


def test_a_deck_that_follows_its_ground_at_a_gain_no_start_of_the_model_gives_is_its_best_fit():
    """Rio Dell 2014 at Painter Street: the deck follows the bent's base at 2.79 times its motion (59 % of it; at gain
    1, 35 %). The linear story's closed form (hysid.start.linear_response, not the FMU) explains at most 38 % over a
    grid of first frequencies 0.5-20 Hz and damping 2-40 %. From the masses alone, the closed form's global search is
    the data start's, so its fits, which explain as much, are best fits, not local minima ("start elsewhere"), and the
    note names the channel's gain and the likely causes (several supports, a gain or the ground channel wrong). The
    same linear fit from a building file has no such search behind it: a local minimum, the gain named."""
    from hysid.building import Masses
    from hysid.start import _weighted_residual, identify_from_data, uniform
    record, data = _deck_window("2014-10-19_riodell")
    m, ag = data["a[1]"], record.ag
    gain = float(m @ ag / (ag @ ag))
    assert gain == pytest.approx(2.79, abs=0.01)
    stiff = 1 - float((m - ag) @ (m - ag)) / float(m @ m)
    best_gain = 1 - (float(m @ m) - float(m @ ag) ** 2 / float(ag @ ag)) / float(m @ m)
    residual, total = _weighted_residual(np.array([1.0]), [record], [data])
    grid = max(1 - float(r @ r) / total for r in (residual(*uniform(np.array([1.0]), f, z))
                                                 for f in np.geomspace(0.5, 20, 25) for z in (0.02, 0.1, 0.2, 0.4)))
    assert stiff < grid < 0.38 < best_gain
    result, _ = identify_from_data(Masses(np.array([1.0])), [record], [data], Options(workers=2))
    assert result.status == Status.BEST_FIT, result.reason
    assert result.model_error.explained == pytest.approx(grid, abs=0.01)  # the model's best, as the closed form's
    note = next(n for n in result.screening.notes if "best gain" in n)
    assert f"a[1] follows it at {gain:.2f} times" in note and "several supports" in note, note
    assert "global search in closed form" in note, note
    building = Building.from_dict(result.start["linear"])
    alone = identify(Problem.create(building, record, data, ["k[1]", "c[1]"], prior=0.3), Options(workers=2))
    assert alone.status == Status.LOCAL_MINIMUM, alone.reason
    note = next(n for n in alone.screening.notes if "best gain" in n)
    assert f"a[1] follows it at {gain:.2f} times" in note and "start elsewhere" in note, note


def test_a_refused_record_raises_no_sensor_alert_and_a_folded_one_raises_and_clears_them(clean):
    """The channels' state follows the folded records: a record refused for one cause (every channel in cm/s2) is
    not three faulty sensors (a reviewer's report kept five faulty channels after good records, their alerts never
    cleared); a dead channel in a folded record is alerted, and cleared by the next record that fits it."""
    from hysid.sequential import Monitor
    truth, record, data = clean
    monitor = Monitor(truth, default_parameters(truth))
    assert monitor.add("r1", record, noisy(data, 11)).folded
    cms = monitor.add("r2", record, {c: 100 * v for c, v in noisy(data, 12).items()})
    assert not cms.folded and "100" in cms.error and cms.sensor_alerts == []
    dead = noisy(data, 13)
    dead["a[1]"] = np.full(dead["a[1]"].size, 0.02)
    up = monitor.add("r3", record, dead)
    assert up.folded and [(a["kind"], a["channel"], a["fault"]) for a in up.sensor_alerts] == \
        [("sensor", "a[1]", "dead")]
    up = monitor.add("r4", record, noisy(data, 14))
    assert up.folded and [(a["kind"], a["channel"]) for a in up.sensor_alerts] == [("sensor-recovered", "a[1]")]
