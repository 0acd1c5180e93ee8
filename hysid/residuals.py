"""Residual analysis as in system identification (Ljung, System Identification, 2nd ed., sec. 16.6): is a
fit's residual the noise, coloured noise that has nothing to do with the input, or the model's error?

Per channel, four tests on a record's residual e and its ground acceleration u (the input):
- whiteness: n rho_1^2 of e's lag-one autocorrelation, chi-square(1) when e is white (the misfits it is for are
  smooth, rho_1 near 1: a portmanteau over M lags dilutes that power, and a 2 s record of noise alone reached
  Ljung-Box p 7e-5 over 10 lags where its lag one gave 2e-4, enough to turn a monitor's regime);
- independence from past inputs: the cross-correlation of the input prewhitened by its own AR filter,
  v = L_u u, with the residual through the same filter, w = L_u e, over lags 0..M: N r^T R_w^-1 r is
  chi-square(M + 1) when e is independent of u (Ljung's statistic; v is white, so the variance of each
  r(k) is 1/N whatever e's colour, and the Toeplitz R_w carries the correlation between lags that w's
  colour leaves: for two coloured series the variance of a cross-correlation is sum rho_u(k) rho_e(k) / N,
  not 1/N). Prewhitening by the residual's own filter instead (w white) is as valid under the null but
  annihilates a narrow-band misfit (a record missed by a story's stiffness rings in one mode, which the
  residual's AR model predicts from its own past): measured on a 2 s record 30 % off in a story, p 0.1-0.8
  against p below 1e-10 with the input's filter (tests/test_residuals.py);
- the nonlinear cross-correlations of Billings & Voon (1986): u^2 - mean(u^2) with the residual, prewhitened
  the same way by u^2's own filter (a hysteretic misfit is largely even in u: a yield missed on both sides of
  the loop leaves no linear correlation), and the residual prewhitened by its own AR filter, w, with the
  product w u of the past (the residual's dependence on the input's and its own past together).
And per record with two channels or more, the test that the channels' prewhitened residuals are independent of
one another (Ljung's whiteness test of a multi-output residual: cross-correlations at lags -M..M of every pair,
N sum r^2 chi-square(pairs (2M + 1))). Sensor noise is independent from channel to channel; a model's error is
the structure's response in every channel at once, through the same modes. On 4 s records of the paper's
building this is the test with the power (bench/residual_tests.py): a misfit that rings in a lightly damped mode
is a function of the whole past of the input, spread over more lags than the cross-correlation with the input
can hold, while at the same time it is in phase in every channel.
The family of one record set (4 tests x channels, one per record across channels) is held to one stated level
by Holm's step-down method. Coloured noise of a sensor is independent of the ground motion and of the other
channels; a model's error is a function of the input: only whiteness rejected reads coloured noise (the noise
model's std holds), any test of dependence rejected reads model error (the std is conditional on the model).

Beside the tests, an effect size: the share of a channel's residual variance that a short FIR filter
from the input explains (by least squares, less the share that chance gives an FIR of that length), the
number that says how far the model misses where the test only says that it does. What the parameters
absorbed cannot show here: the fit makes its residual orthogonal to the sensitivities.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from hysid.noise import autocorrelation, by_samples, fit_noise_model, lag_matrix, whiten_ar

#: the tests of one channel, in the order of ChannelTests.p
TESTS = ("whiteness", "independence", "even", "product")
#: the FIR's length [samples] of the effect size
FIR_TAPS = 20
#: lags of the tests: at least this many, and at most this share of the record's samples
MIN_LAGS, MAX_LAG_SHARE, MAX_LAGS = 10, 0.1, 200


def lag_count(samples: int, dt: float, decay_time: float | None) -> int:
    """The tests' lags: about 3 / (zeta_1 omega_1) (the first mode's memory) in samples, kept between MIN_LAGS and
    a tenth of the record (a statistic over more lags than that has too few samples per lag), at most MAX_LAGS."""
    wanted = MIN_LAGS if decay_time is None or not math.isfinite(decay_time) else int(math.ceil(decay_time / dt))
    return int(max(min(wanted, int(MAX_LAG_SHARE * samples), MAX_LAGS), min(MIN_LAGS, max(samples // 4, 1))))


def _fft_size(n: int) -> int:
    """The FFT length of a correlation of n samples: a power of two past 2n - 1 (no wrap-around)."""
    return 1 << int(math.ceil(math.log2(2 * n)))


@dataclass(frozen=True)
class Centred:
    """A series less its mean: its length, std and zero-padded spectrum, computed once for all its correlations."""

    n: int
    sd: float
    spectrum: np.ndarray


def centred(x: np.ndarray) -> Centred:
    """The series' length, std and spectrum (of length _fft_size), after removing its mean."""
    n = x.size
    x = x - x.mean()
    return Centred(n, math.sqrt(float(x @ x) / n), np.fft.rfft(x, _fft_size(n)))


def correlate(w: Centred, v: Centred, lags: int) -> np.ndarray:
    """cross_correlation from the two series' spectra (of the same length)."""
    if not (w.sd > 0 and v.sd > 0):
        return np.zeros(lags + 1)
    c = np.fft.irfft(w.spectrum * np.conj(v.spectrum), _fft_size(w.n))[:lags + 1]
    return c / (w.n * w.sd * v.sd)


def cross_correlation(w: np.ndarray, v: np.ndarray, lags: int) -> np.ndarray:
    """r_wv(k) = sum_t w(t) v(t - k) / (N sd_w sd_v) for k = 0..lags: the residual against the input's past."""
    return correlate(centred(w), centred(v), lags)


def _chi2_sf(x: float, dof: int) -> float:
    from scipy.special import chdtrc  # the ufunc: scipy.stats' frozen machinery costs 0.2 ms a call
    return float(chdtrc(dof, x))


def _norm_sf(z: float) -> float:
    return 0.5 * math.erfc(z / math.sqrt(2.0))


def _norm_isf(p: float) -> float:
    from scipy.special import ndtri
    return float(-ndtri(p))


def independence_statistic(w: np.ndarray, v: np.ndarray, lags: int, coloured: str = "v") -> float:
    """Ljung's N r^T R^-1 r of r_wv(0..lags), R the Toeplitz autocorrelation of the coloured one of the two
    (`coloured` "v" or "w"): chi-square(lags + 1) when the other is white and the two are independent."""
    return _ljung(cross_correlation(w, v, lags), autocorrelation(v if coloured == "v" else w, lags), w.size)


def _ljung(r: np.ndarray, rho: np.ndarray, n: int) -> float:
    """N r^T R^-1 r, R the Toeplitz matrix of the autocorrelation rho (r^T r where R is singular)."""
    from scipy.linalg import solve_toeplitz
    try:
        q = float(r @ solve_toeplitz(rho, r))
    except np.linalg.LinAlgError:
        q = float(r @ r)
    return n * max(q, 0.0)


def correlation_test(m: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """The correlation of m and p at lag 0 and its two-sided p-value against Bartlett's variance for independent
    coloured series (sum over lags of the product of their autocorrelations, over N)."""
    n = m.size
    m, p = m - m.mean(), p - p.mean()
    den = math.sqrt(float(m @ m) * float(p @ p))
    if not den > 0:
        return 0.0, 1.0
    r = float(m @ p) / den
    lags = max(1, n // 4)
    rho = autocorrelation(m, lags) * autocorrelation(p, lags)
    var = (rho[0] + 2 * float(np.sum(rho[1:]))) / n
    if not var > 0:
        return r, 1.0
    return r, float(2 * _norm_sf(abs(r) / math.sqrt(var)))


#: windows of the envelope test: a record's samples / 8, between 8 and 32 windows
ENVELOPE_WINDOWS = (8, 32)


@dataclass(frozen=True)
class EnvelopeTest:
    """One record's test that its residual's local variance does not follow the response's (Stouffer's z over the
    channels), with the channel that shows the most."""

    record: int
    windows: int
    z: float
    p: float
    channel: str
    correlation: float
    rejected: bool = False

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {"record": self.record, "windows": self.windows, "z": self.z, "p": self.p, "channel": self.channel,
                "correlation": self.correlation, "rejected": self.rejected}


def envelope_test(residual: dict[str, np.ndarray], measured: dict[str, np.ndarray], record: int) -> EnvelopeTest:
    """Does the residual's variance rise and fall with the response? Per channel the correlation of the log variance
    of the residual and of the measured signal over consecutive windows (Bartlett's variance: both envelopes are
    smooth), one-sided; Stouffer's z over the channels (their noises are independent). Stationary sensor noise,
    white or coloured, does not follow the shaking; a model's error does (it is the response's own)."""
    zs, best, best_r = [], "", -2.0
    windows = 0
    for c, e in residual.items():
        m = measured[c]
        n = e.size
        windows = int(np.clip(n // 8, *ENVELOPE_WINDOWS))
        size = n // windows
        if size < 2:
            continue
        s = np.mean(e[:windows * size].reshape(windows, size) ** 2, axis=1)
        q = np.mean(m[:windows * size].reshape(windows, size) ** 2, axis=1)
        r, p = correlation_test(np.log(s + 1e-300), np.log(q + 1e-300))
        zs.append(_norm_isf(max(p / 2, 1e-300)) * (1.0 if r > 0 else -1.0))
        if r > best_r:
            best, best_r = c, r
    if not zs:
        return EnvelopeTest(record, windows, 0.0, 1.0, "", 0.0)
    z = float(np.sum(zs) / math.sqrt(len(zs)))
    return EnvelopeTest(record, windows, z, _norm_sf(z), best, float(best_r))


def fir_design(u: np.ndarray, taps: int = FIR_TAPS) -> tuple[np.ndarray, np.ndarray]:
    """fir_share's regressors, u at lags 0..taps - 1 (at most a quarter of the samples), and their Gram matrix."""
    n = u.size
    if n <= 4 * taps:
        taps = max(1, n // 4)
    X = np.column_stack([u[taps - 1:], lag_matrix(u, taps - 1)]) if taps > 1 else u[:, None]
    return X, X.T @ X


def fir_share(e: np.ndarray, u: np.ndarray, taps: int = FIR_TAPS,
              design: tuple[np.ndarray, np.ndarray] | None = None) -> float:
    """The share of e's variance that an FIR of `taps` from u (of e's length) explains, less the share chance gives
    (taps / N); `design` fir_design(u, taps) where it is at hand (one per record for all its channels)."""
    X, gram = fir_design(u, taps) if design is None else design
    taps = X.shape[1]
    y = e[taps - 1:]
    ss = float(y @ y)
    if not ss > 0:
        return 0.0
    # the normal equations: a few taps against thousands of samples, well conditioned for a broadband input
    try:
        coef = np.linalg.solve(gram, X.T @ y)
    except np.linalg.LinAlgError:
        return 0.0
    resid = y - X @ coef
    return float(max(0.0, 1.0 - float(resid @ resid) / ss - taps / y.size))


def holm(p: Sequence[float], alpha: float) -> list[bool]:
    """Holm's step-down rejections of a family of p-values at family-wise level alpha."""
    order = sorted(range(len(p)), key=lambda i: p[i])
    reject = [False] * len(p)
    for rank, i in enumerate(order):
        if p[i] > alpha / (len(p) - rank):
            break
        reject[i] = True
    return reject


@dataclass(frozen=True)
class ChannelTests:
    """One channel's residual analysis: each test's statistic, degrees of freedom and p-value (TESTS order), which
    were rejected (Holm across the record's family), and the FIR effect size."""

    record: int
    channel: str
    lags: int
    statistic: tuple[float, ...]
    dof: tuple[int, ...]
    p: tuple[float, ...]
    rejected: tuple[bool, ...] = (False,) * len(TESTS)
    fir_share: float = 0.0
    ar_order: int = 0

    @property
    def white(self) -> bool:
        """Whether whiteness holds."""
        return not self.rejected[0]

    @property
    def input_free(self) -> bool:
        """Whether every test of dependence on the input holds."""
        return not any(self.rejected[1:])

    def to_dict(self) -> dict:
        """JSON-ready, the tests by name."""
        return {"record": self.record, "channel": self.channel, "lags": self.lags, "ar_order": self.ar_order,
                "fir_share": self.fir_share,
                "tests": {t: {"statistic": s, "dof": d, "p": p, "rejected": r}
                          for t, s, d, p, r in zip(TESTS, self.statistic, self.dof, self.p, self.rejected)}}


@dataclass(frozen=True)
class CommonTest:
    """One record's test that its channels' prewhitened residuals are independent of one another, with the pair
    that shows the most."""

    record: int
    lags: int
    statistic: float
    dof: int
    p: float
    pair: tuple[str, str]
    correlation: float  # the largest |cross-correlation| of that pair's prewhitened residuals
    rejected: bool = False

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {"record": self.record, "lags": self.lags, "statistic": self.statistic, "dof": self.dof, "p": self.p,
                "pair": list(self.pair), "correlation": self.correlation, "rejected": self.rejected}


def common_test(whitened: dict[str, np.ndarray], lags: int, record: int) -> CommonTest | None:
    """The channels' prewhitened residuals against one another at lags -lags..lags (None with one channel)."""
    names = list(whitened)
    if len(names) < 2:
        return None
    n = min(w.size for w in whitened.values())
    ws = {c: centred(whitened[c][-n:]) for c in names}  # each channel's spectrum once, for all its pairs
    lags = max(1, min(lags, n // 4))
    q, dof, worst, pair = 0.0, 0, -1.0, (names[0], names[1])
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            r = np.concatenate([correlate(ws[a], ws[b], lags), correlate(ws[b], ws[a], lags)[1:]])
            q += n * float(r @ r)
            dof += 2 * lags + 1
            peak = float(np.max(np.abs(r)))
            if peak > worst:
                worst, pair = peak, (a, b)
    return CommonTest(record, lags, q, dof, _chi2_sf(q, dof), pair, worst)


@dataclass(frozen=True)
class ResidualAnalysis:
    """The residual analysis of a fit: per channel the tests, and the verdict: "noise" (white and independent of the
    input), "coloured noise" (independent of the input, not white) or "model error" (a function of the input)."""

    channels: list[ChannelTests]
    level: float
    common: list[CommonTest] = field(default_factory=list)
    envelope: list[EnvelopeTest] = field(default_factory=list)
    verdict: str = field(init=False)

    def __post_init__(self) -> None:
        if any(not c.input_free for c in self.channels) or any(t.rejected for t in self.common + self.envelope):
            verdict = "model error"
        elif any(not c.white for c in self.channels):
            verdict = "coloured noise"
        else:
            verdict = "noise"
        object.__setattr__(self, "verdict", verdict)

    @property
    def passed(self) -> bool:
        """Whether the residual is the noise (white and independent of the input)."""
        return self.verdict == "noise"

    def summary(self) -> str:
        """One line: the verdict and the channels that carry it."""
        if self.verdict == "noise":
            return f"the residual is white and independent of the input in every channel (Holm, level {self.level:g})"
        if self.verdict == "coloured noise":
            names = [c.channel for c in self.channels if not c.white]
            return (f"the residual is coloured in {', '.join(names)} but independent of the input: coloured noise "
                    "(the noise model's std holds)")
        bad = [c for c in self.channels if not c.input_free]
        parts = [f"{c.channel} ({', '.join(t for t, r in zip(TESTS[1:], c.rejected[1:]) if r)}; an FIR from the "
                 f"input explains {100 * c.fir_share:.2g} % of its residual)" for c in bad]
        parts += [f"the channels' residuals move together (record {t.record + 1}: {t.pair[0]} and {t.pair[1]}, "
                  f"correlation {t.correlation:.2f}): the structure's own response" for t in self.common if t.rejected]
        parts += [f"the residual's variance follows the shaking (record {t.record + 1}, most in {t.channel}: "
                  f"correlation {t.correlation:.2f} over {t.windows} windows)" for t in self.envelope if t.rejected]
        return ("the residual depends on the input: model error (the std is conditional on the model): "
                + "; ".join(parts))

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {"verdict": self.verdict, "level": self.level, "summary": self.summary(),
                "channels": [c.to_dict() for c in self.channels], "common": [t.to_dict() for t in self.common],
                "envelope": [t.to_dict() for t in self.envelope]}


def channel_tests(e: np.ndarray, u: np.ndarray, lags: int, record: int, channel: str,
                  phi: np.ndarray | None = None) -> ChannelTests:
    """The four tests of one channel's residual e against its input u (phi: the AR noise model to prewhiten with;
    None fits one by BIC)."""
    return _channel(e, record_input(u), lags, record, channel, phi)[0]


@dataclass(frozen=True)
class RecordInput:
    """What the tests take from a record's input u, the same for each of its channels: u; u and u^2 less its mean,
    each one's own AR filter and the series it whitens (the input side of the tests of dependence); the FIR's
    regressors."""

    u: np.ndarray
    phi_u: np.ndarray
    phi_u2: np.ndarray
    vu: Centred
    v2: Centred
    fir: tuple[np.ndarray, np.ndarray]


def record_input(u: np.ndarray) -> RecordInput:
    """The record's input side of the tests (computed once per distinct input: see _record_input)."""
    return _record_input(np.asarray(u, dtype=float))


# a monitored structure's stacked fits analyse the same records again at each new record (blocks of up to 4 in the
# 20-record sequences), and their inputs' filters do not change; 8 records of 6000 samples hold about 10 MB, mostly
# the FIR's regressors
@by_samples(8)
def _record_input(u: np.ndarray) -> RecordInput:
    u2 = (u - u.mean()) ** 2
    u2 = u2 - u2.mean()
    phi_u, phi_u2 = fit_noise_model(u), fit_noise_model(u2)
    return RecordInput(u, phi_u, phi_u2, centred(whiten_ar(u, phi_u)), centred(whiten_ar(u2, phi_u2)),
                       fir_design(u))


def _channel(e: np.ndarray, inp: RecordInput, lags: int, record: int, channel: str, phi: np.ndarray | None
             ) -> tuple[ChannelTests, np.ndarray]:
    e = np.asarray(e, float)
    u = inp.u
    n = e.size
    lags = max(1, min(lags, n // 4))
    if phi is None:
        phi = fit_noise_model(e)
    w, v = whiten_ar(e, phi), whiten_ar(u, phi)
    p_order = phi.size
    # the tests of dependence on the input prewhiten by the input's own AR filter (Box & Jenkins): the residual's
    # filter would annihilate a narrow-band misfit (a record the model misses by a story's stiffness rings in one
    # mode, which its AR model predicts from its own past), the input's keeps it as the impulse response it is
    wu, w2 = whiten_ar(e, inp.phi_u), whiten_ar(e, inp.phi_u2)
    m = w.size
    rho1 = autocorrelation(e, 1)[1] if e.size > 2 else 0.0
    q_white = float(e.size * rho1 * rho1)
    q_lin = _ljung(correlate(centred(wu), inp.vu, lags), autocorrelation(wu, lags), wu.size)
    q_even = _ljung(correlate(centred(w2), inp.v2, lags), autocorrelation(w2, lags), w2.size)
    # w(t) against w(t-1-k) v(t-1-k): white when w is white and independent of v (Billings & Voon's phi_e(eu))
    z = w[:-1] * v[:-1]
    rz = cross_correlation(w[1:], z, lags - 1)
    q_prod = float((m - 1) * (rz @ rz))
    stats = (q_white, q_lin, q_even, q_prod)
    dof = (1, lags + 1, lags + 1, lags)
    p = tuple(_chi2_sf(s, d) for s, d in zip(stats, dof))
    return ChannelTests(record, channel, lags, stats, dof, p, fir_share=fir_share(e, u, design=inp.fir),
                        ar_order=int(p_order)), w


def analyse(residuals: Sequence[tuple], lags: Sequence[int], level: float,
            phi: Sequence[np.ndarray | None] | None = None) -> ResidualAnalysis:
    """The residual analysis of a fit: `residuals` as (record, channel, residual, input[, measured]) per channel,
    `lags` per channel; Holm across every channel's four tests and every record's tests across channels (the
    channels against one another; with the measured signals, the envelope) at `level`."""
    tests, whitened, inputs, raw, signal = [], {}, {}, {}, {}
    for i, (item, k) in enumerate(zip(residuals, lags)):
        r, c, e, u = item[:4]
        if r not in inputs:  # one record, one input: its filters and whitened series once for all its channels
            inputs[r] = record_input(u)
        t, w = _channel(e, inputs[r], k, r, c, None if phi is None else phi[i])
        tests.append(t)
        whitened.setdefault(r, {})[c] = w
        if len(item) > 4:
            raw.setdefault(r, {})[c] = np.asarray(e, float)
            signal.setdefault(r, {})[c] = np.asarray(item[4], float)
    common = [t for t in (common_test(ws, next(x.lags for x in tests if x.record == r), r)
                          for r, ws in whitened.items()) if t is not None]
    envelope = [envelope_test(raw[r], signal[r], r) for r in raw]
    flat = [p for t in tests for p in t.p] + [t.p for t in common] + [t.p for t in envelope]
    reject = holm(flat, level)
    out, i = [], 0
    for t in tests:
        out.append(ChannelTests(t.record, t.channel, t.lags, t.statistic, t.dof, t.p,
                                tuple(reject[i:i + len(TESTS)]), t.fir_share, t.ar_order))
        i += len(TESTS)
    common = [CommonTest(t.record, t.lags, t.statistic, t.dof, t.p, t.pair, t.correlation, reject[i + j])
              for j, t in enumerate(common)]
    i += len(common)
    envelope = [replace(t, rejected=reject[i + j]) for j, t in enumerate(envelope)]
    return ResidualAnalysis(out, level, common, envelope)
