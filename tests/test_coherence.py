"""The relation tests before a fit (hysid.coherence) against their nulls, and on a genuine response."""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from hysid.coherence import arx_test, coherence_threshold, input_coherence, multitaper_coherence


def test_the_coherence_null_holds_its_level_over_the_band():
    rng = np.random.default_rng(1)
    n, dt, level, draws = 1000, 0.02, 0.01, 300
    band = (0.1, 20.0)
    c = coherence_threshold(n, dt, band, level)
    over = 0
    for _ in range(draws):
        u = lfilter([1.0], [1.0, -1.5, 0.7], rng.standard_normal(n))
        y = lfilter([1.0], [1.0, -0.9], rng.standard_normal(n))
        f, coh = multitaper_coherence(u, y, dt)
        inside = (f >= band[0]) & (f <= band[1])
        over += bool(np.any(coh[inside] > c))
    assert over / draws < 0.03, over / draws


def test_the_arx_test_holds_its_level_on_coloured_independent_series():
    rng = np.random.default_rng(2)
    p = [arx_test(lfilter([1.0], [1.0, -1.6, 0.8], rng.standard_normal(400)), rng.standard_normal(400))
         for _ in range(300)]
    assert np.mean(np.array(p) < 0.01) < 0.03


def test_a_genuine_response_is_related_and_noise_for_it_is_not():
    rng = np.random.default_rng(3)
    n, dt = 1000, 0.02
    u = lfilter([1.0], [1.0, -1.2, 0.5], rng.standard_normal(n))
    w, z = 2 * np.pi * 2.0, 0.05
    # an SDOF's absolute acceleration, discretized (bilinear) from its transfer function
    from scipy.signal import bilinear
    b, a = bilinear([2 * z * w, w * w], [1.0, 2 * z * w, w * w], 1 / dt)
    y = lfilter(b, a, u)
    genuine = input_coherence(u, {"a[1]": y + 0.05 * y.std() * rng.standard_normal(n)}, dt, level=0.01)
    assert genuine.consistent and genuine.p < 1e-6
    refused = sum(not input_coherence(u, {"a[1]": rng.standard_normal(n), "a[2]": rng.standard_normal(n)}, dt,
                                      level=0.01).consistent for _ in range(40))
    assert refused >= 34, refused  # two channels, two tests each at 1 %: about 4 % read related by chance
