"""Noise models of a channel's residual and what a residual says about the fit.

A residual that is correlated in time holds fewer independent samples than it has: treated as white it
makes the posterior too narrow. Here the correlation is modelled per channel as AR(p) noise (order by
BIC, coefficients by least squares: Ljung, System Identification, 2nd ed., ch. 7), e = Phi^-1 w with w
white and Phi the prediction-error filter 1 - sum_k phi_k q^-k. The estimate stays the best fit of the
model (the white-noise fit: under model error its limit is the parameter set closest to the data, and
re-weighting by the AR model would down-weight exactly the band where a structure's response and its
misfit live). Its covariance is the sandwich of a fit whose errors are correlated,
A^-1 (J^T Sigma_w J + P0^-1) A^-1 with A the fit's Hessian and Sigma_w the AR covariance in the fit's
weights (White 1982 on misspecified models; Simoen, Papadimitriou & Lombaert 2013, J. Sound Vib. 332,
on prediction-error correlation in Bayesian model updating); a white residual gives the Laplace one.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache, wraps
from typing import TypeVar

import numpy as np

T = TypeVar("T")

NOISE_MODELS = ("white", "ar")
#: the noise model of the CLI, the demo and the service (chosen by measurement: docs/performance.md)
DEFAULT_NOISE_MODEL = "ar"
#: the highest AR order tried by the order selection
MAX_ORDER = 12


def lag_matrix(e: np.ndarray, p: int) -> np.ndarray:
    """Columns e_(t-1) .. e_(t-p) for t = p .. n-1."""
    n = e.size
    return np.column_stack([e[p - k:n - k] for k in range(1, p + 1)]) if p else np.zeros((n, 0))


def ar_fit(e: np.ndarray, p: int) -> np.ndarray:
    """Least-squares AR(p) coefficients of a residual (conditional on its first p samples)."""
    if p == 0:
        return np.zeros(0)
    phi, *_ = np.linalg.lstsq(lag_matrix(e, p), e[p:], rcond=None)
    return phi


def whiten_ar(e: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """The innovations e_t - sum_k phi_k e_(t-k) of a residual, from sample p on."""
    p = phi.size
    return e[p:] - lag_matrix(e, p) @ phi if p else e


def stable(phi: np.ndarray) -> bool:
    """Whether the AR polynomial 1 - sum_k phi_k z^-k has every root inside the unit circle."""
    return phi.size == 0 or bool(np.all(np.abs(np.roots(np.concatenate([[1.0], -phi]))) < 1.0))


def by_samples(maxsize: int) -> Callable[[Callable[..., T]], Callable[..., T]]:
    """fn(x, *args) remembered for the last `maxsize` float64 series x by their samples (a series of another dtype is
    computed each time): the same residual or record input reaches the fit, the residual analysis and the summaries,
    and a monitored structure's stacked fits analyse the same records again at each new record."""
    def decorate(fn: Callable[..., T]) -> Callable[..., T]:
        @lru_cache(maxsize=maxsize)
        def remembered(key: bytes, n: int, *args):
            return fn(np.frombuffer(key, dtype=np.float64, count=n), *args)

        @wraps(fn)
        def call(x: np.ndarray, *args):
            if x.dtype != np.float64:
                return fn(x, *args)
            x = np.ascontiguousarray(x)
            return remembered(x.tobytes(), x.size, *args)
        return call
    return decorate


def fit_noise_model(e: np.ndarray, max_order: int = MAX_ORDER) -> np.ndarray:
    """The AR coefficients of a residual: the order by BIC, lowered until the model is stationary."""
    return _fit_noise_model(e, max_order).copy()  # a copy: the caller's to change


@by_samples(64)
def _fit_noise_model(e: np.ndarray, max_order: int) -> np.ndarray:
    """fit_noise_model's fit, computed."""
    p = select_order(e, max_order)
    phi = ar_fit(e, p)
    while not stable(phi):
        p -= 1
        phi = ar_fit(e, p)
    return phi


def colour(x: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Phi^-T x along axis 0: the backward pass of the AR synthesis filter, so that x^T Sigma x = s^2 |colour(x)|^2
    for AR noise of innovation variance s^2 (Sigma = s^2 Phi^-1 Phi^-T, from rest)."""
    if phi.size == 0:
        return x
    a = np.concatenate([[1.0], -phi])
    from scipy.signal import lfilter  # here: a command line that only parses pays no scipy
    return lfilter([1.0], a, x[::-1], axis=0)[::-1]


def select_order(e: np.ndarray, max_order: int = MAX_ORDER) -> int:
    """The AR order of a residual by BIC, every order compared on the same samples (t >= max_order)."""
    return _select_order(e, max_order)


@by_samples(64)  # a fit's residual is ordered by its noise model and again by describe, per channel
def _select_order(e: np.ndarray, max_order: int) -> int:
    """select_order's BIC, computed."""
    n = e.size
    top = int(min(max_order, max(0, n // 10)))
    target = e[top:]
    m = target.size
    if m < 8:
        return 0
    lags = lag_matrix(e, top)
    # the orders are nested: one QR of the lag matrix gives every order's least-squares residual sum of squares
    # (the squares of Q^T target past the p-th column leave the fit of order p)
    q, r = np.linalg.qr(lags) if top else (np.zeros((m, 0)), np.zeros((0, 0)))
    proj = q.T @ target
    total = float(target @ target)
    best, best_p = math.inf, 0
    for p in range(top + 1):
        if p and abs(r[p - 1, p - 1]) <= 1e-12 * max(abs(r[0, 0]), 1e-300):
            break  # a lag dependent on the lower ones (a residual of few distinct values): no higher order
        ssr = total - float(proj[:p] @ proj[:p])
        if ssr <= 1e-15 * total:
            return p
        bic = m * math.log(ssr / m) + p * math.log(m)
        if bic < best - 1e-9:
            best, best_p = bic, p
    return best_p


def ar_spectrum(phi: np.ndarray, sigma: float, f: np.ndarray, dt: float) -> np.ndarray:
    """One-sided power spectral density of AR noise (innovation std sigma) at frequencies f [Hz]."""
    z = np.exp(-2j * np.pi * np.outer(f, np.arange(1, phi.size + 1)) * dt)
    h = 1.0 - z @ phi if phi.size else np.ones(f.size)
    return 2.0 * sigma ** 2 * dt / np.abs(h) ** 2


#: autocorrelations up to this many lags are summed directly, more through the FFT
DIRECT_LAGS = 4


def autocorrelation(e: np.ndarray, lags: int) -> np.ndarray:
    """Sample autocorrelation of e at lags 0..lags (biased estimator, as in the Ljung-Box test)."""
    e = e - e.mean()
    n = e.size
    if lags <= DIRECT_LAGS:  # a few dot products cost less than two FFTs of 2n (the tests' lag one, per channel)
        acov = np.array([float(e[k:] @ e[:max(n - k, 0)]) for k in range(lags + 1)])  # (0 past the end)
    else:
        acov = np.fft.irfft(np.abs(np.fft.rfft(e, 2 * n)) ** 2, 2 * n)[:lags + 1]
    if not acov[0] > 0:
        return np.concatenate([[1.0], np.zeros(lags)])
    return acov / acov[0]


def correlation_time(e: np.ndarray, dt: float) -> float:
    """The residual's integral time scale [s]: dt times the sum of its autocorrelation up to the first
    lag where it crosses zero (dt/2 for white noise, longer for a smooth misfit)."""
    n = e.size
    rho = autocorrelation(e, min(n - 1, 2000))
    below = np.flatnonzero(rho <= 0)
    end = int(below[0]) if below.size else rho.size
    return float(dt * (rho[:end].sum() - 0.5))


def dominant_frequency(e: np.ndarray, dt: float) -> float:
    """The frequency [Hz] where the residual's power spectral density (Welch) peaks."""
    nperseg = min(256, e.size)
    if e.size >= 2 and e.dtype == np.float64:
        f, pxx = _welch(e, 1.0 / dt, nperseg)
        top = pxx[1:]
        k = int(np.argmax(top))
        # scipy's welch is the definition: this one is its spectrum to round-off and a positive factor (a call of it
        # costs 0.1-0.2 ms, mostly its set-up, on a record of 201 samples), which can rank only a near tie otherwise
        second = np.partition(top, -2)[-2] if top.size > 1 else -math.inf
        if np.isfinite(top[k]) and top[k] - second > 1e-9 * top[k]:
            return float(f[k + 1])
    from scipy.signal import welch
    f, pxx = welch(e, fs=1.0 / dt, nperseg=nperseg)
    return float(f[int(np.argmax(pxx[1:])) + 1]) if f.size > 1 else 0.0


def _welch(e: np.ndarray, fs: float, nperseg: int) -> tuple[np.ndarray, np.ndarray]:
    """scipy.signal.welch's frequencies and spectrum up to a positive factor (its defaults: periodic Hann segments
    overlapping by half, each less its mean, averaged), for at least 2 samples and as many bins as it has."""
    from scipy import fft
    hop = nperseg - nperseg // 2
    count = (e.size - nperseg // 2) // hop  # scipy's segments: those that fit in the record
    segments = np.lib.stride_tricks.sliding_window_view(e, nperseg)[::hop][:count]
    power = np.abs(fft.rfft(_hann(nperseg) * (segments - segments.mean(axis=1, keepdims=True)), axis=1)) ** 2
    pxx = power.mean(axis=0)
    pxx[1:-1 if nperseg % 2 == 0 else None] *= 2  # a one-sided density: every bin but 0 and Nyquist twice
    return fft.rfftfreq(nperseg, 1 / fs), pxx


@lru_cache(maxsize=8)
def _hann(n: int) -> np.ndarray:
    """The periodic Hann window of n samples (welch's default)."""
    from scipy.signal import get_window
    return get_window("hann", n)


@dataclass
class ChannelResidual:
    """What the residual of one channel of one record says: the share of the signal the fit explains,
    the residual's correlation time and dominant frequency, the AR order BIC gives it, its lag-1
    autocorrelation, and the noise model used."""

    record: int
    channel: str
    explained: float
    correlation_time: float
    dominant_frequency: float
    ar_order: int
    rho1: float
    noise_order: int  # the AR order of the noise model the fit used (0: white)
    signal: float = 0.0  # the channel's sum of squares (what `explained` is a share of): to pool a record's channels

    def to_dict(self) -> dict:
        """JSON-ready (the pooling weight left out)."""
        return {k: v for k, v in self.__dict__.items() if k != "signal"}


def describe(e: np.ndarray, data: np.ndarray, dt: float, record: int, channel: str,
             noise_order: int) -> ChannelResidual:
    """The residual summary of one channel (e: measured - fitted, data: measured)."""
    ss = float(data @ data)
    rho = autocorrelation(e, 1)[1] if e.size > 1 else 0.0
    return ChannelResidual(record, channel, 1.0 - float(e @ e) / ss if ss > 0 else 0.0, correlation_time(e, dt),
                           dominant_frequency(e, dt), select_order(e), float(rho), noise_order, ss)

