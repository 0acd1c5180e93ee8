"""The loop's stopping rules in the residual's independent samples (Options.effective_samples)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.signal import lfilter

from hysid import Options, Status
from hysid.loop import Fit, State, stopped
from hysid.result import Iteration, Stop


def _history(costs: list[float], retries: int = 3) -> list[Iteration]:
    """Accepted steps from cost to cost, each damped `retries` times."""
    return [Iteration(i + 1, a, b, 1.0, 1.0, 0.01, retries, [], 1.0, {})
            for i, (a, b) in enumerate(zip(costs, costs[1:]))]


def test_a_fall_in_chi_square_counts_in_the_residuals_independent_samples():
    """Five damped steps that lowered chi-square by 0.1 together: progress between white samples (stall_chi2 0.05),
    chance where the residual holds one independent sample in three."""
    history = _history([100.0 - 0.01 * i for i in range(6)])  # the objective is half chi-square: 0.1 in all
    opts = Options()
    assert stopped(history, 0.01, 3, opts) is None
    stall = stopped(history, 0.01, 3, opts, overlap=3.0)
    assert stall is not None and stall.stop == Stop.STALL
    assert stall.detail["fallen"] == pytest.approx(0.1 / 3.0) and stall.detail["overlap"] == 3.0
    assert "per independent sample" in stall.message


def test_the_sample_overlap_is_bartletts_factor_weighted_by_each_channels_share_of_the_promised_change():
    """Two channels, one column each, and a prior row: a white residual against an AR(1) response (factor 1), and an
    AR(1) residual (b = 0.8) against an AR(1) response (a = 0.9): (1 + ab) / (1 - ab) = 6.14 (Bartlett 1935). The
    loop's factor is their mean weighted by each channel's share of the Gauss-Newton step's change of the response,
    the prior's row counted as one sample (factor 1); the residual is the one the step leaves (the part of each channel
    it fits is its column's colour, not the residual's)."""
    rng = np.random.default_rng(11)
    n = 200_000
    x1, x2 = (lfilter([1.0], [1.0, -0.9], rng.standard_normal(n)) for _ in range(2))
    e1 = rng.standard_normal(n)
    e2 = lfilter([1.0], [1.0, -0.8], rng.standard_normal(n))
    r1, r2 = 0.02 * x1 + e1, 0.05 * x2 + e2  # each residual holds some of its column: the step has a gain
    J = np.zeros((2 * n + 1, 2))
    J[:n, 0], J[n:2 * n, 1] = x1, x2
    J[2 * n] = [3.0, -2.0]  # the prior's row
    r = np.concatenate([r1, r2, [0.7]])
    fit = SimpleNamespace(objective=SimpleNamespace(R=np.zeros((1, 2)), rows=[np.arange(n), n + np.arange(n)]),
                          lo=np.full(2, -np.inf), hi=np.full(2, np.inf))
    state = State(SimpleNamespace(r=r, theta=np.zeros(2)), J=J, current=True)
    change = J @ np.linalg.lstsq(J, r, rcond=None)[0]
    w = np.array([change[:n] @ change[:n], change[n:2 * n] @ change[n:2 * n], change[2 * n] ** 2])
    expected = (w[0] * 1.0 + w[1] * 1.72 / 0.28 + w[2]) / w.sum()  # the prior's row counts once
    assert Fit.sample_overlap(fit, state) == pytest.approx(expected, rel=0.05)
    assert 1.0 < expected < 6.0  # both channels count


def test_a_fit_crawling_along_a_valley_of_a_coloured_residual_stops_where_chance_would_explain_its_gains():
    """Rio Dell 2014 at Painter Street from the deck's mass alone: the Bouc-Wen fit crawls (beta and gamma towards
    +-1e8, 0.01-0.1 of chi-square per iteration, lambda raised three times in each; it hit the limit of 50 iterations).
    Counted in the deck residual's independent samples it stalls after about 33, with what it gave up within chance
    (the share explained to 0.5 %) at under 80 % of the FMU runs. Its fit is the best this model gives (it explains
    less than the bent's motion at its best gain, 2.8, but as much as the linear story's closed-form global search:
    tests/test_verdicts.py),
    and what it gains over the linear fit is chance, so the linear fit wins."""
    import sys
    from pathlib import Path

    from hysid.building import Masses
    from hysid.start import identify_from_data
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from data_start import DATA, first_arrival_window
    record, data, _ = first_arrival_window(DATA / "2014-10-19_riodell")
    masses = Masses(np.array([1.0]))

    def hysteretic(opts: Options) -> tuple:
        result, _ = identify_from_data(masses, [record], [data], opts)
        return result, next(t for t in result.start["tried"] if t["start"] == "hysteretic")

    counted, tried = hysteretic(Options(workers=2))
    assert tried["status"] == "best_fit" and counted.status == Status.BEST_FIT, tried
    assert counted.start["won"] == "linear" and not counted.start["hysteresis"]["passed"], counted.start["hysteresis"]
    _, white = hysteretic(Options(workers=2, effective_samples=False))
    assert tried["simulations"] < 0.8 * white["simulations"], (tried["simulations"], white["simulations"])
    assert tried["explained"] == pytest.approx(white["explained"], abs=0.005)  # what it gave up is chance


def test_a_white_residual_far_from_its_minimum_reads_white():
    """A ringing column (AR(2) near the unit circle) and a residual of white noise plus a large multiple of it: the step
    would fit that multiple; what it leaves is white, so the factor is 1 (against the whole residual it read 4.0)."""
    rng = np.random.default_rng(5)
    n = 6000
    x = lfilter([1.0], [1.0, -1.9, 0.95], rng.standard_normal(n))
    x /= np.std(x)
    r = rng.standard_normal(n) + 0.4 * x  # a chi-square gain of about 1000 on offer
    fit = SimpleNamespace(objective=SimpleNamespace(R=np.zeros((0, 1)), rows=[np.arange(n)]),
                          lo=np.full(1, -np.inf), hi=np.full(1, np.inf))
    state = State(SimpleNamespace(r=r, theta=np.zeros(1)), J=x[:, None], current=True)
    assert Fit.sample_overlap(fit, state) < 1.5
