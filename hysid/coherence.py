"""Can the input have produced the response? Before the fit, three tests per channel of a relation between the
ground acceleration and the channel, each against its null for the record's length; a channel is related to the
input where one of them is significant:

- the multitaper coherence (below);
- a linear input-output model: an ARX model (8 output lags, the input at lags 0..8) against the AR model of the
  same output lags alone, N log(SSR_AR / SSR_ARX) chi-square(9) when the channel is independent of the input
  (the AR part whitens the channel's own colour). A lightly damped structure's response rings longer than a short
  record and than a taper's resolution: its coherence is low (0.3-0.7 on 4 s of El Centro), and the ARX's poles
  carry the resonance that the coherence smears;
- the start model's prediction (one FMU run, by hysid.screening): the correlation at lag 0 of the channel with
  the model's, against Bartlett's variance of the correlation of two independent coloured series,
  sum_k rho_m(k) rho_p(k) / N; a model 30 % off still follows the ground where a hysteretic isolator makes the
  linear tests weak.

The magnitude-squared coherence of u and y from K orthogonal (DPSS) tapers of time-bandwidth NW (Thomson 1982;
Percival & Walden 1993, ch. 7): C(f) = |sum_k U_k Y_k*|^2 / (sum_k |U_k|^2 sum_k |Y_k|^2). Under independence
(at least one of the two Gaussian) it has the closed-form distribution P(C > c) = (1 - c)^(K - 1), whatever
the spectra: a short record has few tapers to average and a high chance coherence, which the threshold
carries; the threshold is Sidak's over the band's frequency bins at the stated level. What the null does not
carry: two independent records whose strong phases line up share an envelope, and read related far more often
than the level (for the coherence and the ARX test alike: measured 54-99 % with plain tapers on 4 s). So these
tests only ever refuse (where nothing hints at a relation); they never confirm one, which the fit and the
shifted-input null of hysid.screening must.

The coherence: a channel is coherent with the input where some band is. The record is inconsistent only where no
channel is related to the input by any of the tests (a weak record or a coda has a low share explained by its
signal-to-noise alone, but where the structure moves with the ground some band shows it). A floor's absolute
acceleration equals the ground's at low frequency (the rigid-body part) and a linear structure's response is fully
coherent with its input wherever the noise is small; a hysteretic one loses some coherence, never all of it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

#: the tapers' time-bandwidth product: K = 2 NW - 1 tapers (7 for 4)
NW = 4.0
#: the band tested: from LOW_HZ to this share of the Nyquist frequency (above it a recorder's anti-alias filter
#: leaves little of either signal)
LOW_HZ, HIGH_SHARE = 0.1, 0.8


@lru_cache(maxsize=16)
def _tapers(n: int, nw: float, k: int) -> np.ndarray:
    """The K DPSS tapers of n samples (the same for every channel of a record)."""
    from scipy.signal.windows import dpss
    return dpss(n, nw, k)


def multitaper_coherence(u: np.ndarray, y: np.ndarray, dt: float, nw: float = NW, k: int | None = None
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies [Hz] and the multitaper magnitude-squared coherence of u and y (K = 2 nw - 1 DPSS tapers)."""
    k = int(2 * nw - 1) if k is None else k
    return _coherence(tapered(u, nw, k), tapered(y, nw, k), u.size, dt)


def tapered(x: np.ndarray, nw: float = NW, k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The eigenspectra of x less its mean (K DPSS tapers, K = 2 nw - 1 by default) and their power summed over the
    tapers: the input's once per record, for all its channels."""
    k = int(2 * nw - 1) if k is None else k
    spectra = np.fft.rfft(_tapers(x.size, nw, k) * (x - x.mean()), axis=1)  # the tapers (k, n), orthonormal
    return spectra, np.sum(np.abs(spectra) ** 2, axis=0)


def _coherence(u: tuple[np.ndarray, np.ndarray], y: tuple[np.ndarray, np.ndarray], n: int, dt: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """multitaper_coherence from the two series' eigenspectra (`tapered`) of n samples."""
    (U, suu), (Y, syy) = u, y
    suy = np.sum(U * np.conj(Y), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.where((suu > 0) & (syy > 0), np.abs(suy) ** 2 / (suu * syy), 0.0)
    return np.fft.rfftfreq(n, dt), c


def coherence_threshold(n: int, dt: float, band: tuple[float, float], level: float, nw: float = NW,
                        k: int | None = None) -> float:
    """The coherence that independent series exceed somewhere in `band` with probability `level`: Sidak's over the
    band's frequency bins, each with P(C > c) = (1 - c)^(K - 1). (Counting the tapers' independent bands instead,
    width / (2 nw / T), lets 4-7 times the level through: neighbouring bins are correlated, but their maximum is
    nearly as variable as that of independent ones.)"""
    k = int(2 * nw - 1) if k is None else k
    per = 1.0 - (1.0 - level) ** (1.0 / _bins(n, dt, band))
    return float(1.0 - per ** (1.0 / (k - 1)))


def _bins(n: int, dt: float, band: tuple[float, float]) -> float:
    """The frequency bins of an n-sample record inside `band`."""
    return max(1.0, (band[1] - band[0]) * n * dt)


def coherence_p(peak: float, n: int, dt: float, band: tuple[float, float], nw: float = NW) -> float:
    """The chance that independent series reach coherence `peak` somewhere in `band` (the threshold's inverse)."""
    k = int(2 * nw - 1)
    one = (1.0 - min(max(peak, 0.0), 1.0)) ** (k - 1)
    return float(1.0 - (1.0 - one) ** _bins(n, dt, band))


@dataclass(frozen=True)
class ChannelCoherence:
    """One channel's coherence with the input: its peak and where, and the bands above the threshold."""

    channel: str
    peak: float
    frequency: float
    bands: list[tuple[float, float]]
    arx_p: float = 1.0  # the ARX test's p-value
    coherence_p: float = 1.0  # the chance that independent series reach the peak coherence somewhere in the band
    model_p: float = 1.0  # the start model's correlation's p-value (1: no prediction given)
    model_correlation: float = 0.0
    level: float = 1e-3

    @property
    def coherent(self) -> bool:
        """Whether the channel is related to the input: some band significant, or the ARX or the model's test."""
        return bool(self.bands) or self.arx_p < self.level or self.model_p < self.level

    @property
    def p(self) -> float:
        """The smallest p-value of the channel's tests: how strongly some test relates it to the input."""
        return min(self.coherence_p, self.arx_p, self.model_p)


@dataclass(frozen=True)
class CoherenceCheck:
    """The record's coherence check: per channel, the threshold and the band tested, and the verdict."""

    channels: list[ChannelCoherence]
    threshold: float
    band: tuple[float, float]
    level: float
    duration: float
    rate: float
    predicted: bool = False  # whether a model's response was tested too

    @property
    def consistent(self) -> bool:
        """Whether some channel is coherent with the input in some band."""
        return any(c.coherent for c in self.channels)

    @property
    def p(self) -> float:
        """The smallest p-value of any channel's tests."""
        return min((c.p for c in self.channels), default=1.0)

    @property
    def incoherent(self) -> list[str]:
        """The channels with no significant band while others have one."""
        return [c.channel for c in self.channels if not c.coherent] if self.consistent else []

    def summary(self) -> str:
        """One line: what was found."""
        where = f"threshold {self.threshold:.2f} for {self.duration:.3g} s at {self.rate:.3g} Hz, level {self.level:g}"
        if not self.consistent:
            best = max(self.channels, key=lambda c: c.peak)
            return (f"no channel is related to the input: no band of coherence between {self.band[0]:.3g} and "
                    f"{self.band[1]:.3g} Hz (highest: {best.channel} {best.peak:.2f} at {best.frequency:.3g} Hz; "
                    f"{where}), no linear input-output model (smallest ARX p {min(c.arx_p for c in self.channels):.2g})"
                    + (f", the start model's response uncorrelated (smallest p "
                       f"{min(c.model_p for c in self.channels):.2g})" if self.predicted else "")
                    + ": the channels are not a response to this ground motion")
        bad = self.incoherent
        if bad:
            return (f"{', '.join(bad)}: not related to the input by any test ({where}), while the other channels "
                    "are")
        return f"every channel is related to the input ({where})"

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {"consistent": self.consistent, "p": self.p, "threshold": self.threshold, "band": list(self.band),
                "level": self.level, "summary": self.summary(),
                "channels": {c.channel: {"peak": c.peak, "frequency": c.frequency, "bands": [list(b) for b in c.bands],
                                         "coherence_p": c.coherence_p, "arx_p": c.arx_p, "model_p": c.model_p,
                                         "model_correlation": c.model_correlation, "related": c.coherent}
                             for c in self.channels}}


def _bands(f: np.ndarray, above: np.ndarray) -> list[tuple[float, float]]:
    out, start = [], None
    for i, a in enumerate(above):
        if a and start is None:
            start = i
        if start is not None and (not a or i == above.size - 1):
            end = i if a else i - 1
            out.append((float(f[start]), float(f[end])))
            start = None
    return out


#: the ARX test's orders: output lags, input lags (0..ARX_INPUT)
ARX_OUTPUT, ARX_INPUT = 8, 8


def arx_inputs(u: np.ndarray, na: int = ARX_OUTPUT, nb: int = ARX_INPUT) -> np.ndarray:
    """arx_test's input regressors: u at lags 0..nb from sample max(na, nb) on."""
    from hysid.noise import lag_matrix
    m = max(na, nb)
    return np.column_stack([u[m:], lag_matrix(u, m)[:, :nb]])


def arx_test(y: np.ndarray, u: np.ndarray, na: int = ARX_OUTPUT, nb: int = ARX_INPUT,
             regressors: np.ndarray | None = None) -> float:
    """The p-value of the input's terms of an ARX model of y (na output lags, u at lags 0..nb) against the AR
    model of the same output lags: N log(SSR_AR / SSR_ARX) is chi-square(nb + 1) when y is independent of u
    (`regressors`: arx_inputs(u, na, nb), where a record's channels share them)."""
    from scipy.special import chdtrc

    from hysid.noise import lag_matrix
    m = max(na, nb)
    if y.size < 4 * (na + nb + 1):
        return 1.0
    target = y[m:]
    a = lag_matrix(y, m)[:, :na]
    b = arx_inputs(u, na, nb) if regressors is None else regressors

    def ssr(x: np.ndarray) -> float:
        coef, *_ = np.linalg.lstsq(x, target, rcond=None)
        r = target - x @ coef
        return float(r @ r)
    s0, s1 = ssr(a), ssr(np.hstack([a, b]))
    if not (s0 > 0 and s1 > 0):
        return 0.0 if s0 > 0 else 1.0
    return float(chdtrc(nb + 1, target.size * math.log(s0 / s1)))


def input_coherence(ag: np.ndarray, measured: Mapping[str, np.ndarray], dt: float, level: float = 1e-3,
                    band: tuple[float, float] | None = None,
                    predicted: Mapping[str, np.ndarray] | None = None) -> CoherenceCheck:
    """Each measured channel's relation to the input (coherence, ARX, and the start model's `predicted` response
    where given), each test at `level` (the coherence's over the band's frequencies)."""
    n = ag.size
    nyquist = 0.5 / dt
    lo, hi = band if band is not None else (LOW_HZ, HIGH_SHARE * nyquist)
    lo = max(lo, 1.0 / (n * dt))
    threshold = coherence_threshold(n, dt, (lo, hi), level)
    u = np.asarray(ag, float)
    # the input's side of each channel's tests, once for the record
    spectra = tapered(u)
    regressors = arx_inputs(u) if u.size >= 4 * (ARX_OUTPUT + ARX_INPUT + 1) else None
    out = []
    for c, y in measured.items():
        y = np.asarray(y, float)
        f, coh = _coherence(spectra, tapered(y), n, dt)
        inside = (f >= lo) & (f <= hi)
        fi, ci = f[inside], coh[inside]
        j = int(np.argmax(ci)) if ci.size else 0
        from hysid.residuals import correlation_test
        r, p_model = correlation_test(y, np.asarray(predicted[c], float)) if predicted is not None and \
            c in predicted else (0.0, 1.0)
        peak = float(ci[j]) if ci.size else 0.0
        out.append(ChannelCoherence(c, peak, float(fi[j]) if ci.size else 0.0, _bands(fi, ci > threshold),
                                    arx_test(y, u, regressors=regressors), coherence_p(peak, n, dt, (lo, hi)),
                                    p_model, r, level))
    return CoherenceCheck(out, threshold, (float(lo), float(hi)), level, n * dt, 1.0 / dt, predicted is not None)


__all__ = ["CoherenceCheck", "arx_test", "coherence_threshold", "input_coherence", "multitaper_coherence"]
