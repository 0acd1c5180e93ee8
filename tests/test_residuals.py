"""The residual analysis (hysid.residuals) against what its tests promise: a rate of false rejections at the stated
level under each null (white noise, coloured noise independent of the input), and the dependence each test is
for found when it is there (linear, even in the input, shared by the channels)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from hysid.residuals import TESTS, analyse, channel_tests, holm, lag_count

N, LAGS = 600, 20


def ground(rng: np.random.Generator) -> np.ndarray:
    """A coloured input: white noise through a resonant filter (a soil's)."""
    return lfilter([1.0], [1.0, -1.6, 0.8], rng.standard_normal(N))


def test_holm_rejects_step_down_and_stops_at_the_first_acceptance():
    # sorted p: 0.001 <= 0.05/4, 0.012 <= 0.05/3, 0.03 > 0.05/2: the last two accepted whatever follows
    assert holm([0.03, 0.001, 0.04, 0.012], 0.05) == [False, True, False, True]
    assert holm([0.2, 0.3], 0.05) == [False, False]


def test_lags_cover_the_first_mode_within_a_tenth_of_the_record():
    assert lag_count(200, 0.02, 474.0) == 20  # the paper's isolator remembers for minutes: a tenth of 200 samples
    assert lag_count(6000, 0.01, 0.5) == 50  # 3 / (zeta omega) = 0.5 s at 100 Hz
    assert lag_count(6000, 0.01, None) == 10


@pytest.mark.parametrize("noise", ["white", "coloured"])
def test_noise_independent_of_the_input_is_not_called_dependent_beyond_the_level(noise):
    rng = np.random.default_rng(7)
    alpha, draws = 0.01, 300
    rejected = np.zeros(len(TESTS))
    for _ in range(draws):
        u = ground(rng)
        w = rng.standard_normal(N)
        e = w if noise == "white" else lfilter([1.0], [1.0, -0.9], w)
        rejected += np.array(channel_tests(e, u, LAGS, 0, "a[1]").p) < alpha
    rate = rejected / draws
    # each test of dependence on the input holds its level (at most twice it, with the binomial's spread)
    assert np.all(rate[1:] <= 2 * alpha + 3 * np.sqrt(alpha / draws)), dict(zip(TESTS, rate))
    if noise == "white":
        assert rate[0] <= 2 * alpha + 3 * np.sqrt(alpha / draws)
    else:
        assert rate[0] > 0.99  # coloured: whiteness rejected


def test_each_dependence_is_found_by_its_test():
    rng = np.random.default_rng(8)
    u = ground(rng)
    z = u / u.std()
    linear = 0.4 * lfilter([0.0, 1.0, 0.5], [1.0, -0.5], z) + rng.standard_normal(N)
    even = 0.4 * (z ** 2 - 1) + rng.standard_normal(N)
    lin, ev = channel_tests(linear, u, LAGS, 0, "a[1]"), channel_tests(even, u, LAGS, 0, "a[2]")
    assert lin.p[TESTS.index("independence")] < 1e-6
    assert ev.p[TESTS.index("even")] < 1e-6 and ev.p[TESTS.index("independence")] > 1e-3  # even: no linear trace
    assert lin.fir_share > 0.05 and channel_tests(rng.standard_normal(N), u, LAGS, 0, "a").fir_share < 0.03


def test_the_verdicts_noise_coloured_noise_and_model_error():
    rng = np.random.default_rng(9)
    u = ground(rng)
    white = [(0, f"a[{i}]", rng.standard_normal(N), u) for i in range(1, 4)]
    coloured = [(0, c, lfilter([1.0], [1.0, -0.9], e), u) for _, c, e, _ in white]
    # one mode's response to the input, in every channel, below the noise: shared by the channels
    mode = lfilter([0.0, 0.05], [1.0, -1.9, 0.95], u / u.std())
    mode *= 0.5 / mode.std()
    shared = [(0, c, e + (i + 1) * mode, u) for i, (_, c, e, _) in enumerate(white)]
    assert analyse(white, [LAGS] * 3, 1e-3).verdict == "noise"
    out = analyse(coloured, [LAGS] * 3, 1e-3)
    assert out.verdict == "coloured noise" and not out.passed and "independent of the input" in out.summary()
    found = analyse(shared, [LAGS] * 3, 1e-3)
    assert found.verdict == "model error" and found.common[0].rejected, found.to_dict()
    assert "move together" in found.summary()


def test_a_single_channel_has_no_test_across_channels():
    rng = np.random.default_rng(10)
    u = ground(rng)
    out = analyse([(0, "a[1]", rng.standard_normal(N), u)], [LAGS], 1e-3)
    assert out.common == [] and out.verdict == "noise"
