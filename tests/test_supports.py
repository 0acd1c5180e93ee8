"""Several supports (hysid.supports, the station file's weighted `ag`): the weights of a known mixture recovered
from the linear closed form's response at 5 % noise, records that disagree on them flagged, the station file's
weights read, refused when they do not sum to 1, and `hysid supports` on two Painter Street events."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hysid.building import Masses
from hysid.cli import main
from hysid.problem import add_noise
from hysid.records import GroundMotion
from hysid.start import linear_response
from hysid.station import Station, read_event_record
from hysid.strongmotion import StrongMotionError, read_v2
from hysid.supports import (
    SupportRecord,
    SupportsError,
    amplitude_weights,
    fit_weights,
    peak_input,
    station_lines,
    weighted_input,
)
from hysid.synthetic import kanai_tajimi

DATA = Path(__file__).resolve().parent / "data" / "cesmd" / "CE89324"
MAIN_SHOCK = DATA / "1992-04-25_petrolia"
UNIT = Masses(np.array([1.0]))


def _records(weights_of, seeds=(0, 1, 2), pga_of=lambda e: 0.2, duration=20.0) -> list[SupportRecord]:
    """Records of a one-level structure (3, 2.5, 3.3, 2.8 Hz) driven by a mixture of three supports (two of them
    correlated, as a bridge's are), its response from the closed form with 5 % noise."""
    out = []
    for e, (f, z) in zip(seeds, [(3.0, 0.05), (2.5, 0.08), (3.3, 0.04), (2.8, 0.06)]):
        sup = [kanai_tajimi(duration, 0.01, np.random.default_rng(10 * e + s), pga_g=pga_of(e)).ag for s in range(3)]
        sup[1] = 0.7 * sup[0] + 0.3 * sup[1]
        w0 = 2 * np.pi * f
        ag = weighted_input(sup, weights_of(e))
        y = linear_response(np.array([1.0]), np.array([w0 ** 2]), np.array([2 * z * w0]), GroundMotion(ag, 0.01))
        out.append(SupportRecord(sup, 0.01, add_noise({"a[1]": y[:, 0]}, 0.05, np.random.default_rng(e)), f"e{e}"))
    return out


def test_the_weights_of_a_known_mixture_are_found():
    truth = np.array([0.6, 0.3, 0.1])
    found = fit_weights(UNIT, _records(lambda e: truth))
    assert found.weights.sum() == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(found.weights, truth, atol=0.01)
    assert np.all(np.abs(found.weights - truth) < 5 * found.std), (found.weights, found.std)
    assert found.explained > 0.99 and found.explained_mean < found.explained - 0.1
    # each record's stiffness is its own: (2 pi f)^2 for 3, 2.5 and 3.3 Hz
    for story, f in zip(found.stories, (3.0, 2.5, 3.3)):
        assert story["k"][0] == pytest.approx((2 * np.pi * f) ** 2, rel=0.01)
    assert not found.heterogeneous, (found.between_std, found.own_std)
    # held weights: the mean explains what the pooled fit says of it
    mean = fit_weights(UNIT, _records(lambda e: truth), np.full(3, 1 / 3))
    assert mean.explained == pytest.approx(found.explained_mean, rel=1e-9)
    np.testing.assert_array_equal(mean.weights, np.full(3, 1 / 3))


def test_records_that_disagree_on_the_weights_are_flagged():
    mixtures = {0: [0.6, 0.3, 0.1], 1: [0.2, 0.5, 0.3], 2: [0.4, 0.2, 0.4]}
    found = fit_weights(UNIT, _records(lambda e: np.array(mixtures[e])))
    assert found.heterogeneous
    for own, e in zip(found.own, (0, 1, 2)):
        np.testing.assert_allclose(own, mixtures[e], atol=0.02)


def test_bad_support_records_are_named():
    good = _records(lambda e: np.array([0.5, 0.3, 0.2]))[0]
    with pytest.raises(SupportsError, match="no record"):
        fit_weights(UNIT, [])
    with pytest.raises(SupportsError, match="1 support"):
        fit_weights(UNIT, [SupportRecord(good.supports[:1], good.dt, good.measured, "one")])
    with pytest.raises(SupportsError, match="differ in length"):
        fit_weights(UNIT, [SupportRecord([s[:-1] if k else s for k, s in enumerate(good.supports)], good.dt,
                                         good.measured, "short")])
    with pytest.raises(SupportsError, match="constant"):
        fit_weights(UNIT, [SupportRecord([good.supports[0], np.zeros_like(good.supports[1]), good.supports[2]],
                                         good.dt, good.measured, "dead")])
    with pytest.raises(SupportsError, match="above the building's 1 levels"):
        fit_weights(UNIT, [SupportRecord(good.supports, good.dt, {"a[2]": good.measured["a[1]"]}, "high")])
    with pytest.raises(SupportsError, match="summing to 1"):
        fit_weights(UNIT, [good], [0.5, 0.5, 0.5])
    with pytest.raises(SupportsError, match="summing to 1"):
        fit_weights(UNIT, [good], [0.5, float("nan"), 0.5])
    with pytest.raises(SupportsError, match="supports 1 and 3 move as one"):
        fit_weights(UNIT, [SupportRecord([good.supports[0], good.supports[1], good.supports[0]], good.dt,
                                         good.measured, "twice")])
    for name, words in (("a[0]", "not a level's acceleration"), ("a[x]", "not a level's acceleration")):
        with pytest.raises(SupportsError, match=words):
            fit_weights(UNIT, [SupportRecord(good.supports, good.dt, {name: good.measured["a[1]"]}, "bad")])
    with pytest.raises(SupportsError, match="channel a\\[1\\] is constant"):
        fit_weights(UNIT, [SupportRecord(good.supports, good.dt, {"a[1]": np.zeros_like(good.supports[0])}, "flat")])


def test_the_station_files_weights_make_the_input(tmp_path):
    (tmp_path / "s.toml").write_text('[channels]\nag = [{ channel = 3, weight = 0.5 }, { channel = 17, weight = 0.3, '
                                     'sign = -1 }, { channel = 20, weight = 0.2 }]\n"a[1]" = 7\n')
    event = read_event_record(MAIN_SHOCK, tmp_path / "s.toml")
    base, east, west = (read_v2(MAIN_SHOCK / f"CHAN{c}.V2").accel_si for c in (3, 17, 20))
    n = event.record.ag.size
    np.testing.assert_allclose(event.record.ag, 0.5 * base[:n] - 0.3 * east[:n] + 0.2 * west[:n], rtol=0, atol=1e-15)
    assert "(weighted 0.5, 0.3, 0.2)" in event.record.name and list(event.supports) == ["ag", "ag+2", "ag+3"]
    np.testing.assert_array_equal(event.supports["ag+2"], -east[:n])
    for text, words in [('ag = [{ channel = 3, weight = 0.5 }, { channel = 17, weight = 0.4 }]', "sum to 0.9"),
                        ('ag = [{ channel = 3, weight = 0.5 }, 17]', "for every one of them"),
                        ('ag = [{ channel = 3, weight = 1.0 }]', "for several supports"),
                        ('ag = [{ channel = 3, weight = "a" }, { channel = 17, weight = 0.5 }]', "must be a number")]:
        with pytest.raises(StrongMotionError, match=words):
            Station.from_dict({"channels": {"ag": __import__("tomllib").loads(text)["ag"], "a[1]": 7}})


def test_the_command_fits_two_events_and_writes_a_station_line(tmp_path, capsys):
    (tmp_path / "s.toml").write_text('[channels]\nag = [3, 17, 20]\n"a[1]" = 7\n')
    events = [str(DATA / "1992-04-25_petrolia"), str(DATA / "1992-04-26_petrolia_aftershock2")]
    code = main(["supports", "--station", str(tmp_path / "s.toml"), "--out", str(tmp_path / "w.json")]
                + [a for e in events for a in ("--measured", e)])
    out = capsys.readouterr().out
    assert code == 0, out
    saved = json.loads((tmp_path / "w.json").read_text())
    assert saved["channels"] == [3, 17, 20] and sum(saved["weights"]) == pytest.approx(1.0)
    assert saved["explained"] > saved["explained_mean"] and len(saved["own"]) == 2
    # the printed line is a station file's ag whose weights read back and sum to 1
    line = next(x for x in out.splitlines() if x.startswith("station file: "))[len("station file: "):]
    (tmp_path / "w.toml").write_text(f'[channels]\n{line}\n"a[1]" = 7\n')
    station = Station.from_toml(tmp_path / "w.toml")
    assert station.weights is not None and sum(station.weights) == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(station.weights, saved["weights"], atol=1e-4)
    (tmp_path / "one.toml").write_text('[channels]\nag = 3\n"a[1]" = 7\n')
    assert main(["supports", "--station", str(tmp_path / "one.toml"), "--measured", events[0]]) == 2
    assert "list the supports" in capsys.readouterr().err


def test_station_lines_round_to_weights_that_sum_to_one():
    found = fit_weights(UNIT, _records(lambda e: np.array([0.6, 0.3, 0.1]))[:1])
    line = station_lines([3, 17, 20], found)
    weights = [float(x.split("weight = ")[1].rstrip(" }]")) for x in line.split("},")]
    assert sum(weights) == pytest.approx(1.0, abs=1e-12) and line.startswith("ag = [{ channel = 3, weight = ")


def test_weights_that_move_with_the_amplitude_are_followed():
    """Four records of 0.05-0.4 g whose bent's weight falls by 0.1 per e-fold of the shaking: the line of their own
    weights gives each slope within 0.02, and a record left out its weights at its amplitude within 0.03."""
    pga = {0: 0.05, 1: 0.1, 2: 0.2, 3: 0.4}

    def truth(e):
        shift = -0.1 * np.log(pga[e] / 0.1)
        return np.array([0.5 + shift, 0.3 - 0.6 * shift, 0.2 - 0.4 * shift])
    records = _records(truth, seeds=(0, 1, 2, 3), pga_of=lambda e: pga[e])
    line = amplitude_weights(UNIT, records)
    assert line.slope.sum() == pytest.approx(0.0, abs=1e-12) and line.at(1.0).sum() == pytest.approx(1.0)
    np.testing.assert_allclose(line.slope, [-0.1, 0.06, 0.04], atol=0.02)
    for e, own in enumerate(line.own):
        np.testing.assert_allclose(own, truth(e), atol=0.02)
    held = amplitude_weights(UNIT, records[:3]).at(peak_input(records[3]))
    np.testing.assert_allclose(held, truth(3), atol=0.03)
    with pytest.raises(SupportsError, match="at least 3"):
        amplitude_weights(UNIT, records[:2])
    with pytest.raises(SupportsError, match="positive acceleration"):
        line.at(0.0)
    same = _records(truth, seeds=(0, 1, 2))
    with pytest.raises(SupportsError, match="one amplitude"):
        amplitude_weights(UNIT, [same[0], same[0], same[0]])


def test_the_command_predicts_an_events_weights_from_its_amplitude(tmp_path, capsys):
    (tmp_path / "s.toml").write_text('[channels]\nag = [3, 17, 20]\n"a[1]" = 7\n')
    fitted = ["1992-04-25_petrolia", "1992-04-26_petrolia_aftershock1", "1992-04-26_petrolia_aftershock2"]
    code = main(["supports", "--station", str(tmp_path / "s.toml"), "--out", str(tmp_path / "w.json"),
                 "--predict", str(DATA / "2022-12-20_ferndale")] + [a for e in fitted for a in ("--measured",
                                                                                                 str(DATA / e))])
    out = capsys.readouterr().out
    assert code == 0 and "2022-12-20_ferndale (peak input" in out, out
    saved = json.loads((tmp_path / "w.json").read_text())["amplitude"]
    assert saved["predicted"] == "2022-12-20_ferndale" and sum(saved["predicted_weights"]) == pytest.approx(1.0)
    assert len(saved["own"]) == 3 and sum(saved["slope"]) == pytest.approx(0.0, abs=1e-9)
    line = next(x for x in out.splitlines() if x.startswith("station file for it: "))
    assert line.count("weight = ") == 3


def test_ten_records_of_one_mixture_are_not_called_heterogeneous():
    """The records' agreement is judged against each one's own standard errors, not the pooled fit's (which shrink
    as the records grow: against them ten records of one mixture disagreed)."""
    records = [r for seeds in ((0, 1, 2, 3), (4, 5, 6, 7), (8, 9)) for r in
               _records(lambda e: np.array([0.6, 0.3, 0.1]), seeds=seeds, duration=4.0)]
    found = fit_weights(UNIT, records)
    assert len(found.own) == 10 and not found.heterogeneous, (found.between_std, np.mean(found.own_std, axis=0))
