"""Noise models of the residual (hysid.noise) and the covariance of a fit with correlated errors, against
closed forms and statistical bounds."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from hysid.noise import (
    ar_fit,
    autocorrelation,
    colour,
    correlation_time,
    dominant_frequency,
    fit_noise_model,
    select_order,
    stable,
    whiten_ar,
)


def ar_noise(phi: list[float], n: int, rng: np.random.Generator, burn: int = 500) -> np.ndarray:
    """AR(p) noise of unit innovations, started long before its first sample (stationary)."""
    e = signal.lfilter([1.0], np.concatenate([[1.0], -np.asarray(phi)]), rng.standard_normal(n + burn))
    return e[burn:]


def test_ar_coefficients_are_recovered_within_their_standard_error():
    rng = np.random.default_rng(1)
    n = 20000
    phi = ar_fit(ar_noise([0.6, 0.3], n, rng), 2)
    # asymptotic std of each least-squares coefficient of an AR(2): sqrt((1 - phi2^2) / n)
    assert np.all(np.abs(phi - [0.6, 0.3]) < 4 * np.sqrt((1 - 0.3 ** 2) / n)), phi


def test_bic_finds_white_noise_white_and_the_order_of_ar_noise():
    rng = np.random.default_rng(2)
    white = [select_order(rng.standard_normal(1000)) for _ in range(40)]
    assert white.count(0) >= 36, white  # BIC's false orders are rare: a few in 100 at n = 1000
    orders = [select_order(ar_noise([0.5, 0.3], 2000, rng)) for _ in range(20)]
    assert sum(o == 2 for o in orders) >= 16, orders


def test_colour_gives_the_quadratic_form_of_the_ar_covariance():
    """x^T Sigma x = s^2 |colour(x)|^2 for AR noise from rest, Sigma built as a dense matrix."""
    rng = np.random.default_rng(3)
    n, phi, s = 60, np.array([0.7, -0.2]), 1.7
    Phi = np.eye(n) - phi[0] * np.eye(n, k=-1) - phi[1] * np.eye(n, k=-2)  # e = Phi^-1 w
    Sigma = s ** 2 * np.linalg.inv(Phi) @ np.linalg.inv(Phi).T
    X = rng.standard_normal((n, 3))
    assert np.allclose(s ** 2 * colour(X, phi).T @ colour(X, phi), X.T @ Sigma @ X, rtol=1e-10)
    assert np.allclose(whiten_ar(np.linalg.inv(Phi) @ X[:, 0], phi), X[2:, 0], atol=1e-12)


def test_a_non_stationary_fit_is_lowered_to_a_stationary_order():
    assert stable(np.array([0.5, 0.3])) and not stable(np.array([1.2]))
    rng = np.random.default_rng(4)
    walk = np.cumsum(rng.standard_normal(3000))  # a random walk: its AR(1) coefficient is 1
    assert stable(fit_noise_model(walk))


def test_autocorrelation_correlation_time_and_dominant_frequency_against_closed_forms():
    rng = np.random.default_rng(5)
    dt = 0.01
    x = ar_noise([0.8], 200000, rng)
    rho = autocorrelation(x, 5)
    assert np.allclose(rho, 0.8 ** np.arange(6), atol=0.01)
    # integral time scale of AR(1): dt (sum_k phi^k - 1/2) = dt (1 / (1 - phi) - 1/2) up to the first zero
    assert correlation_time(x, dt) == pytest.approx(dt * (1 / (1 - 0.8) - 0.5), rel=0.1)
    assert abs(correlation_time(rng.standard_normal(100000), dt)) < dt  # white: about half a sample... or less
    t = np.arange(4000) * dt
    assert dominant_frequency(np.sin(2 * np.pi * 7.0 * t) + 0.1 * rng.standard_normal(t.size), dt) == \
        pytest.approx(7.0, abs=0.4)
