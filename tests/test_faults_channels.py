"""Sensor faults named by channel and cause (hysid.faults): each fault put into a synthetic record of a linear
3-storey shear building is found on the right channel with the right number, and healthy records (measured
against the exact model or one 5 % off in stiffness, and real CSMIP records) raise none."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from hysid.faults import FAULT_KINDS, Fault, comparison_faults, diagnose, signal_faults

DT = 0.02  # 50 Hz
N = 500  # 10 s
LEAD = 25  # 0.5 s of extra record before the window, for the delayed channels
CHANNELS = ("a[1]", "a[2]", "a[3]")
PAINTER_STREET = Path(__file__).parent / "data" / "cesmd" / "CE89324"


def modes(stiffness: float = 1.0, f1: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """Circular frequencies and participating mode shapes (phi_r Gamma_r, unit masses) of a 3-storey shear
    building (story springs 3 : 2.5 : 2) whose first mode is at f1 Hz, every story scaled by `stiffness`."""
    k = np.array([3.0, 2.5, 2.0])
    kk = np.array([[k[0] + k[1], -k[1], 0.0], [-k[1], k[1] + k[2], -k[2]], [0.0, -k[2], k[2]]])
    kk *= (2 * np.pi * f1) ** 2 / np.linalg.eigvalsh(kk)[0] * stiffness
    w2, phi = np.linalg.eigh(kk)
    return np.sqrt(w2), phi * (phi.T @ np.ones(3))


def floor_accelerations(ag: np.ndarray, dt: float, stiffness: float = 1.0, f1: float = 1.5,
                        zeta: float = 0.03) -> dict[str, np.ndarray]:
    """Absolute floor accelerations: modes superposed, each mode's transfer (2 z w s + w^2)/(s^2 + 2 z w s + w^2)
    from ag solved exactly for an input linear between samples (as scipy's lsim takes it, but without a matrix
    exponential: per pole l with residue r, x' = l x + u gives x+ = E x + u (E - 1)/l + du (E - 1 - l dt)/(l^2 dt),
    E = exp(l dt))."""
    w, shape = modes(stiffness, f1)
    out = np.zeros((3, ag.size))
    for r in range(3):
        pole = complex(-zeta * w[r], w[r] * np.sqrt(1 - zeta ** 2))
        residue = (2 * zeta * w[r] * pole + w[r] ** 2) / (2j * pole.imag)
        e = np.exp(pole * dt)
        c0, c1 = (e - 1) / pole, (e - 1 - pole * dt) / (pole ** 2 * dt)
        # the pole and its conjugate: twice the real part of one
        mode = 2 * np.real(residue * signal.lfilter([c1, c0 - c1], [1.0, -e], ag.astype(complex)))
        out += np.outer(shape[:, r], mode)
    return dict(zip(CHANNELS, out))


def ground_motion(n: int, dt: float, rng: np.random.Generator, band: tuple[float, float] = (0.3, 12.0),
                  rise: float = 1.0, shaking: float = 1.0) -> np.ndarray:
    """Band-passed white noise under an envelope that rises over `rise` s and ends at `shaking` of the record."""
    b, a = signal.butter(2, band, btype="band", fs=1 / dt)
    x = signal.lfilter(b, a, rng.standard_normal(n + 200))[200:]
    t = np.arange(n) * dt
    end = shaking * t[-1]
    return x * np.clip(np.minimum(t / rise, (end - t) / (2 * rise)), 0.0, 1.0)


def with_noise(response: dict[str, np.ndarray], share: float, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Each channel plus white noise of `share` of its RMS."""
    return {c: x + share * np.sqrt(np.mean(x ** 2)) * rng.standard_normal(x.size) for c, x in response.items()}


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x ** 2)))


def found(faults: list[Fault]) -> list[tuple]:
    """(channel, kind, other) of each fault, for comparing with what was put in."""
    return [(f.channel, f.kind, f.other) for f in faults]


@pytest.fixture(scope="module")
def case() -> dict:
    """A 10 s record at 50 Hz (LEAD samples more before it), its 3 % noisy measurement, the exact model's
    prediction and that of a model 5 % too stiff."""
    rng = np.random.default_rng(2024)
    ag = ground_motion(N + LEAD, DT, rng)
    exact = floor_accelerations(ag, DT)
    wrong = floor_accelerations(ag, DT, stiffness=1.05)
    measured = with_noise(exact, 0.03, rng)
    window = slice(LEAD, None)
    return dict(ag=ag[window], measured={c: x[window] for c, x in measured.items()},
                exact={c: x[window] for c, x in exact.items()}, wrong={c: x[window] for c, x in wrong.items()},
                early={c: x[:N] for c, x in measured.items()}, full=measured)


def test_synthetic_building_matches_its_state_space():
    """The modes superposed agree with scipy's lsim of the full state space (classical damping)."""
    rng = np.random.default_rng(0)
    ag = ground_motion(N, DT, rng)
    springs = np.array([3.0, 2.5, 2.0])
    k = np.diag(springs + np.r_[springs[1:], 0.0]) - np.diag(springs[1:], 1) - np.diag(springs[1:], -1)
    k *= (2 * np.pi * 1.5) ** 2 / np.linalg.eigvalsh(k)[0]
    w2, phi = np.linalg.eigh(k)
    c = phi @ np.diag(2 * 0.03 * np.sqrt(w2)) @ phi.T  # 3 % in every mode
    a = np.block([[np.zeros((3, 3)), np.eye(3)], [-k, -c]])
    system = signal.StateSpace(a, np.r_[np.zeros(3), -np.ones(3)][:, None], np.hstack([-k, -c]), np.zeros((3, 1)))
    _, y, _ = signal.lsim(system, ag, np.arange(N) * DT)
    ours = np.array(list(floor_accelerations(ag, DT).values()))
    assert np.abs(y.T - ours).max() < 1e-9 * np.abs(y).max()
    assert modes()[0][0] / (2 * np.pi) == pytest.approx(1.5)


@pytest.mark.parametrize("model", ["exact", "wrong"])
def test_healthy_record_raises_no_fault(case, model):
    """A clean record, against the exact model and against one 5 % too stiff (frequencies 2.5 % off, which
    decorrelates the channels to about 0.9 and shifts their phase), with the input given or not."""
    assert diagnose(case["measured"], case[model], DT) == []
    assert diagnose(case["measured"], case[model], DT, ag=case["ag"]) == []
    # the wrong model is really off: the test would pass trivially with a near-perfect prediction
    if model == "wrong":
        r = np.corrcoef(case["measured"]["a[3]"], case["wrong"]["a[3]"])[0, 1]
        assert r < 0.97


@pytest.mark.parametrize("model", ["exact", "wrong"])
def test_one_channel_in_cm_per_s2(case, model):
    m = dict(case["measured"], **{"a[2]": 100 * case["measured"]["a[2]"]})
    faults = diagnose(m, case[model], DT)
    assert found(faults) == [("a[2]", "units", None)]
    assert faults[0].value == pytest.approx(100, rel=0.1)
    assert "cm/s^2" in faults[0].detail and "input" not in faults[0].detail


def test_every_channel_in_g_blames_the_input(case):
    m = {c: x / 9.81 for c, x in case["measured"].items()}
    faults = diagnose(m, case["exact"], DT)
    assert found(faults) == [(c, "units", None) for c in CHANNELS]
    for f in faults:
        assert f.value == pytest.approx(1 / 9.81, rel=0.03)
        assert "in g" in f.detail and "input" in f.detail


@pytest.mark.parametrize("model", ["exact", "wrong"])
def test_gain_of_one_half(case, model):
    m = dict(case["measured"], **{"a[1]": 0.5 * case["measured"]["a[1]"]})
    faults = diagnose(m, case[model], DT)
    assert found(faults) == [("a[1]", "gain", None)]
    assert abs(faults[0].value - 0.5) <= 0.05


@pytest.mark.parametrize("model", ["exact", "wrong"])
def test_reversed_polarity(case, model):
    m = dict(case["measured"], **{"a[3]": -case["measured"]["a[3]"]})
    faults = diagnose(m, case[model], DT)
    assert found(faults) == [("a[3]", "sign", None)]
    assert faults[0].value == pytest.approx(-1, abs=0.15)


@pytest.mark.parametrize("model", ["exact", "wrong"])
def test_swapped_pair_names_the_other(case, model):
    m = dict(case["measured"], **{"a[1]": case["measured"]["a[3]"], "a[3]": case["measured"]["a[1]"]})
    faults = diagnose(m, case[model], DT)
    assert found(faults) == [("a[1]", "swapped", "a[3]"), ("a[3]", "swapped", "a[1]")]
    for f in faults:  # the value: the correlation with the other's prediction
        assert f.value == pytest.approx(np.corrcoef(m[f.channel], case[model][f.other])[0, 1], abs=0.01)
        assert f.value > (0.99 if model == "exact" else 0.85)


def test_swapped_floors_that_move_alike_are_told_by_amplitude():
    """Under a ground motion below the second mode the floors move in one shape (corr > 0.85): the correlation
    cannot tell a[1] from a[2], the amplitude can."""
    rng = np.random.default_rng(5)
    exact = floor_accelerations(ground_motion(N, DT, rng, band=(0.2, 1.8)), DT)
    measured = with_noise(exact, 0.03, rng)
    assert np.corrcoef(exact["a[1]"], exact["a[2]"])[0, 1] > 0.85
    m = dict(measured, **{"a[1]": measured["a[2]"], "a[2]": measured["a[1]"]})
    assert found(diagnose(m, exact, DT)) == [("a[1]", "swapped", "a[2]"), ("a[2]", "swapped", "a[1]")]
    assert diagnose(measured, exact, DT) == []


def test_base_channel_labelled_as_a_floor(case):
    rng = np.random.default_rng(3)
    ag = case["ag"]
    m = dict(case["measured"], **{"a[1]": ag + 0.03 * rms(ag) * rng.standard_normal(N)})
    faults = diagnose(m, case["exact"], DT, ag=ag)
    assert found(faults) == [("a[1]", "swapped", "ag")]
    assert faults[0].value > 0.99
    assert "ag" not in [f.other for f in diagnose(m, case["exact"], DT)]  # without the input it cannot say


def test_every_channel_late_by_half_a_second_is_the_records_clock(case):
    faults = diagnose(case["early"], case["exact"], DT)
    assert found(faults) == [(c, "clock", None) for c in CHANNELS]
    for f in faults:
        assert abs(f.value - LEAD * DT) <= DT  # measured late: positive
        assert "record's clock" in f.detail
    # with the 5 % wrong model the lag is still found, within a few samples
    wrong = diagnose(case["early"], case["wrong"], DT)
    assert [f.kind for f in wrong] == ["clock"] * 3
    assert all(abs(f.value - LEAD * DT) <= 3 * DT for f in wrong)


def test_one_channel_late_is_its_own_clock(case):
    lag = 10  # 0.2 s
    late = dict(case["measured"], **{"a[2]": case["full"]["a[2]"][LEAD - lag:LEAD - lag + N]})
    faults = diagnose(late, case["exact"], DT)
    assert found(faults) == [("a[2]", "clock", None)]
    assert abs(faults[0].value - lag * DT) <= DT / 2
    assert "this channel's clock" in faults[0].detail


def test_dead_channels(case):
    for dead in (np.full(N, 0.3), np.zeros(N), 1e-12 * case["measured"]["a[2]"]):
        m = dict(case["measured"], **{"a[2]": dead})
        faults = diagnose(m, case["exact"], DT)
        assert found(faults) == [("a[2]", "dead", None)]  # and no comparison of what is not there
        assert faults[0].value == pytest.approx(float(np.std(dead)))


def test_clipped_at_sixty_percent_of_the_peak(case):
    x = case["measured"]["a[2]"]
    level = 0.6 * np.abs(x).max()
    m = dict(case["measured"], **{"a[2]": np.clip(x, -level, level)})
    faults = diagnose(m, case["exact"], DT)
    assert found(faults) == [("a[2]", "clipped", None)]  # the amplitude lost is no gain fault
    at_level = np.mean(np.abs(x) >= level)
    assert 0.5 * at_level <= faults[0].value <= at_level
    assert faults[0].value > 0.01


def test_spikes_of_ten_rms(case):
    x = case["measured"]["a[2]"].copy()
    where = [60, 180, 410]  # in the rise, the strong part and the decay
    x[where] += 10 * rms(x) * np.array([1, -1, 1])
    faults = diagnose(dict(case["measured"], **{"a[2]": x}), case["exact"], DT)
    assert found(faults) == [("a[2]", "spikes", None)]
    assert faults[0].value == 3
    # a spike two samples wide is still one
    x = case["measured"]["a[1]"].copy()
    x[300:302] += 8 * rms(x)
    faults = signal_faults(dict(case["measured"], **{"a[1]": x}), DT)
    assert [(f.channel, f.kind, f.value) for f in faults] == [("a[1]", "spikes", 1)]


def test_gaps_of_nan_and_of_zeros(case):
    x = case["measured"]["a[2]"].copy()
    x[200:220] = np.nan
    x[300] = np.inf
    faults = diagnose(dict(case["measured"], **{"a[2]": x}), case["exact"], DT)
    assert found(faults) == [("a[2]", "gap", None)]
    assert faults[0].value == 21
    x = case["measured"]["a[2]"].copy()
    x[200:230] = 0.0
    faults = diagnose(dict(case["measured"], **{"a[2]": x}), case["exact"], DT)
    assert found(faults) == [("a[2]", "gap", None)]
    assert faults[0].value == 30
    # zeros at the start are a record padded before the event, not a gap
    x = case["measured"]["a[2]"].copy()
    x[:30] = 0.0
    assert signal_faults(dict(case["measured"], **{"a[2]": x}), DT) == []


def test_offset_of_a_fifth_of_the_rms(case):
    x = case["measured"]["a[2]"]
    faults = diagnose(dict(case["measured"], **{"a[2]": x + 0.2 * rms(x)}), case["exact"], DT)
    assert found(faults) == [("a[2]", "offset", None)]
    assert faults[0].value == pytest.approx(0.2 * rms(x), abs=0.03 * rms(x))
    # half of it is still seen, a tenth is not claimed
    assert [f.kind for f in signal_faults({"a[2]": x + 0.1 * rms(x)}, DT)] == ["offset"]
    assert signal_faults({"a[2]": x + 0.02 * rms(x)}, DT) == []


def test_linear_drift_from_zero(case):
    x = case["measured"]["a[2]"]
    drift = np.linspace(0.0, 1.5 * rms(x), N)
    faults = diagnose(dict(case["measured"], **{"a[2]": x + drift}), case["exact"], DT)
    assert found(faults) == [("a[2]", "drift", None)]  # from zero: no offset
    assert faults[0].value == pytest.approx(1.5 * rms(x), rel=0.1)
    # the same drift about an offset is both
    kinds = [f.kind for f in signal_faults({"a[2]": x + drift + 0.5 * rms(x)}, DT)]
    assert kinds == ["offset", "drift"]


def test_stuck_sensor(case):
    x = case["measured"]["a[2]"].copy()
    x[330:] = x[330]
    faults = diagnose(dict(case["measured"], **{"a[2]": x}), case["exact"], DT)
    assert [(f.channel, f.kind) for f in faults if f.channel == "a[2]"][0] == ("a[2]", "flat")
    assert faults[0].value == pytest.approx(170 / N)
    assert {f.channel for f in faults} == {"a[2]"}


def test_healthy_records_rarely_raise_a_fault():
    """200 healthy records: the 3-storey building (first mode 0.8-3 Hz, damping 2-5 %) under band-passed noise
    shaking for 30-100 % of the record (then ringing down), 4-20 s at 50-100 Hz, 2-10 % white noise; measured
    against the exact model (even records) or one 5 % off in stiffness (odd). Measured: none of these 200, none
    of 3000 more (seeds 100-114); allowed: 1 with a signal fault, 2 with any (1 %)."""
    rng = np.random.default_rng(7)
    raised, signal_raised = [], 0
    for k in range(200):
        fs = rng.uniform(50, 100)
        dt, n = 1 / fs, int(rng.uniform(4, 20) * fs)
        f1, zeta = rng.uniform(0.8, 3.0), rng.uniform(0.02, 0.05)
        band = (rng.uniform(0.1, 1.0), rng.uniform(5, min(25, 0.45 * fs)))
        ag = ground_motion(n, dt, rng, band, rise=rng.uniform(0.2, 2.0), shaking=rng.uniform(0.3, 1.0))
        exact = floor_accelerations(ag, dt, 1.0, f1, zeta)
        model = floor_accelerations(ag, dt, rng.choice([0.95, 1.05]), f1, zeta) if k % 2 else exact
        measured = with_noise(exact, rng.uniform(0.02, 0.10), rng)
        signal_raised += bool(signal_faults(measured, dt))
        faults = diagnose(measured, model, dt)
        if faults:
            raised.append((k, [f.to_dict() for f in faults]))
    assert signal_raised <= 1, raised
    assert len(raised) <= 2, json.dumps(raised, indent=1)


def test_real_records_raise_no_signal_fault():
    """The Painter Street Overpass's CSMIP V2 records (1992-2022, 50-200 Hz, cm/s^2, band-passed to 23-40 Hz:
    over-sampled and smooth, with quiet tails): healthy sensors, no fault."""
    from hysid.strongmotion import read_event
    events = sorted(p for p in PAINTER_STREET.iterdir() if p.is_dir())
    assert len(events) >= 6
    for event in events:
        channels = read_event(event)
        dt = next(iter(channels.values())).dt
        assert signal_faults({f"ch{k}": c.accel for k, c in channels.items()}, dt) == [], event.name


def test_faults_are_sorted_by_channel_and_json_ready():
    rng = np.random.default_rng(1)
    healthy = {f"a[{i}]": rng.standard_normal(400) for i in (1, 2, 10)}
    bad = dict(healthy, **{"a[10]": np.zeros(400), "a[2]": np.full(400, np.nan)})
    faults = signal_faults(bad, 0.01)
    assert [(f.channel, f.kind) for f in faults] == [("a[2]", "gap"), ("a[10]", "dead")]
    assert faults[0].value == 400
    assert all(f.kind in FAULT_KINDS for f in faults)
    assert json.loads(json.dumps(faults[1].to_dict())) == {"channel": "a[10]", "kind": "dead", "detail":
                                                           faults[1].detail, "value": 0.0, "other": None}


def test_comparison_refuses_mismatched_lengths_and_skips_missing_samples(case):
    with pytest.raises(ValueError, match=r"a\[1\]"):
        comparison_faults({"a[1]": np.ones(10)}, {"a[1]": np.ones(11)}, DT)
    with pytest.raises(ValueError, match="dt"):
        signal_faults(case["measured"], 0.0)
    m = dict(case["measured"], **{"a[1]": np.full(N, np.nan), "a[3]": 100 * case["measured"]["a[3]"]})
    assert found(comparison_faults(m, case["exact"], DT)) == [("a[3]", "units", None)]
