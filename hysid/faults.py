"""Sensor faults that name the channel and the likely cause, from the record alone and against a model.

A fault of one sensor in one record of a monitored structure looks like a sudden change of the stories next
to it; only the channel-by-channel view tells the two apart (J. Kullaa on sensor validation: by minimum mean
square error estimation, Mech. Syst. Signal Process. 2010; detection, identification and quantification of
sensor faults in a sensor network, MSSP 2013). What the field gets wrong, and what each leaves in the data
(DESIGN.md, "What a verdict must survive"): units (a channel's best gain near 100, 1/100, 9.81 or 1/9.81),
polarity (-1), a clock (a lag of the cross-correlation's peak), swapped channels, a dead channel (constant),
clipping (plateaus at the extremes), spikes, gaps, a baseline drift. Pure numpy and scipy: no FMU is run;
`predicted` is whatever response a model gave for the same samples (an independent fit, the prior model).

Checks on the data alone (`signal_faults`), each channel on its own samples:

- dead: every sample equal (zero included), or std < 1e-9 x the median std of the channels.
- flat: more than 20 % of the samples in runs of one value repeated exactly for >= max(3 samples, 0.1 s): a
  stuck sensor. Runs at the extremes are clipping, unless one alone holds 20 % (stuck at its last value).
  Meant for float records (V2, SI): counts quantized to a few levels over long quiet stretches would reach it.
- clipped: runs of >= 3 samples at exactly the channel's maximum or minimum, >= 0.5 % of the samples in them:
  the full scale. A float record of a healthy sensor reaches each extreme once.
- spikes: samples more than 12 robust std from the 5-sample running median, and more than the channel's RMS
  (smaller ones change no fit; in a quiet tail they are often small transients), in runs of at most 2 samples,
  at most max(5, 1 % of the samples) of them (more means the scale is wrong). The robust std is local (~1 s):
  1.4826 x the running median of the distance from the 4 neighbours' median (the sample left out: with it in,
  the distance is exactly 0 for a fifth of white noise), at least 0.2 x the signal's own running MAD x 1.4826
  (a smooth, over-sampled record is then not judged against its near-zero second difference).
- gap: NaN or inf samples, or runs of >= 3 exact zeros inside the record (not touching its ends: padding) when
  fewer than 1 % of the other samples are zero; the value is their count. The other checks see the gap filled
  in linearly, and judge no spike within half a second of it.
- offset: |mean| > 5 % of the RMS and > 4 standard errors. A structure's acceleration has mean
  (v(T) - v(0))/T, so the standard error is that of a record of bounded velocity, sqrt(2) std(v)/T (v the
  integral of the channel less its mean and trend), with the sensor's white noise, sigma/sqrt(n), in quadrature
  (sigma the robust std of the distance from the neighbours' median). The white-noise formula
  std/sqrt(n_eff), n_eff from the autocorrelation, is far too wide for a narrow-band response (what counts is
  its spectrum at 0 Hz, near zero); this one also covers a window that ends mid-motion. With a drift found, the
  offset is the fitted line's value at the start (a drift from zero is no offset).
- drift: a linear trend explaining > 5 % of the variance, its slope > 4 standard errors; the same argument one
  integral up: a structure's slope is set by its end velocities and displacement, standard error
  12 sqrt(2) std(d)/T^3 (d the integral of v less its mean), with the noise's sigma/sqrt(sum (t - t_mean)^2).

Checks against the model (`comparison_faults`), on mean- and trend-free signals (an offset or drift is its
own fault), per channel: the least-squares gain g = <m, p>/<p, p>, the amplitude ratio a = rms(m)/rms(p) with
the sign of the correlation r of m and p, the peak of their cross-correlation, and the correlations
corr(m_i, p_j) and unit-gain misfits e_ij = ||m_i - p_j||^2/||m_i||^2 of every pair:

- units: a or g within 15 % (|ln(|a| / f)| < ln 1.15) of f = 100, 1/100, 9.81, 1/9.81, 981 or 1/981, and |r| >=
  0.5 (g is right under sensor noise, a under a model's phase error, which shrinks g by r). Every channel (2 or
  more) at one f: the detail blames the units of the input against the floors'.
- gain: a outside [0.7, 1.4] (a model's own amplitude error, e.g. 30 % in damping at resonance, stays inside),
  not a unit factor, with r > 0.8: the shape is right, the amplitude not. Every channel alike points at the
  model or the input's scale rather than a sensor.
- sign: r < -0.5.
- clock: the lag of the peak of |cross-correlation| normalized by the overlap's norms (sub-sample by a parabola
  through the peak), searched within +- min(5 s, half the record: a data box 2 s late on a 4 s record), when |lag|
  >= 2 samples, |corr| there > 0.7, and the shift leaves less than a quarter of lag 0's misfit (1 - r^2): a
  model's frequency error shifts the phase near its modes only and leaves more (1800 healthy channels against a
  model 5 % off in stiffness: 0.30 at least; lags of 0.1-1 s: 0.06 at most against the exact model, 0.14 typical
  against the wrong one, where 85 % are found). This replaces "beats lag 0 by 0.1", which a wrong model passes and
  a lag of half a period (r = -0.9) fails. Every channel (2 or more) at one lag, within a sample: the record's
  clock (the input's timing).
- swapped, a pair i <-> j: both corr(m_i, p_j) and corr(m_j, p_i) > 0.7, each 0.2 above the channel's own; or,
  where floors move alike (one mode, an isolated building: corr near 1 between floors), both e_ij and e_ji
  < 0.25 and each channel's own e_ii above its exchanged one by 0.1 of its signal (floors alike in shape and
  amplitude too are not told apart, and their exchange changes little). One way: corr(m_i, p_j) > 0.9 and
  0.2 above corr(m_i, p_i); j is then reported with i when it too fits i's prediction better than its own.
  With `ag` given, a channel whose corr with ag is > 0.9 and 0.2 above its own is swapped with "ag": the base
  channel labelled as a floor.

Each channel gets at most one comparison fault, the most specific: swapped, units, clock, sign, gain; and
`diagnose` gives a channel that is clipped, flat or spiky no gain fault (the amplitude lost is theirs). The
false-alarm rate on healthy records is measured in tests/test_faults_channels.py: none in 3200 synthetic
records (4-20 s, 50-100 Hz, 2-10 % noise, half against a model 5 % off) nor in the Painter Street records.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np
from scipy.ndimage import median_filter

#: "incoherent" is hysid.screening's (no band coherent with the input: hysid.coherence), named here with the rest
FAULT_KINDS = ("dead", "flat", "clipped", "spikes", "gap", "offset", "drift", "incoherent", "units", "gain", "sign",
               "clock", "swapped")

#: fewer samples than this are checked for gaps and a dead sensor only
MIN_SAMPLES = 16
#: a channel is dead when its std is below this fraction of the median std of the channels
DEAD_RATIO = 1e-9
#: share of samples in runs of a repeated value above which a channel is flat (stuck)
FLAT_SHARE = 0.20
#: shortest run of a repeated value counted as stuck [s] (and at least MIN_RUN samples)
FLAT_RUN_SECONDS = 0.1
#: shortest run of samples at an extreme that is a plateau, and of exact zeros that is a gap
MIN_RUN = 3
#: share of samples at the extremes (in plateaus) from which a channel is clipped
CLIP_SHARE = 0.005
#: spike threshold in robust standard deviations of the distance from the running median
SPIKE_SIGMAS = 12.0
#: window of the running median a spike is measured from [samples], the sample itself left out
SPIKE_KERNEL = 5
#: least spike, as a share of the channel's RMS
SPIKE_LEAST = 1.0
#: floor of the spike scale as a fraction of the signal's own robust scale (see the module docstring)
SPIKE_FLOOR = 0.2
#: window of the local scales [s]
SCALE_SECONDS = 1.0
#: most samples in one spike; most spikes as a share of the samples (at least SPIKE_MIN_COUNT allowed)
SPIKE_WIDTH, SPIKE_SHARE, SPIKE_MIN_COUNT = 2, 0.01, 5
#: zeros elsewhere above which a zero run is quantization near rest, not a gap
GAP_ZERO_SHARE = 0.01
#: an offset exceeds this share of the RMS and OFFSET_SIGMAS standard errors
OFFSET_SHARE, OFFSET_SIGMAS = 0.05, 4.0
#: a drift explains more than this share of the variance, its slope beyond DRIFT_SIGMAS standard errors
DRIFT_SHARE, DRIFT_SIGMAS = 0.05, 4.0
#: unit factors (measured / model) and what each means: the channel's units where the model's are expected
UNIT_FACTORS = {100.0: ("cm/s^2", "m/s^2"), 0.01: ("m/s^2", "cm/s^2"), 9.81: ("m/s^2", "g"),
                1 / 9.81: ("g", "m/s^2"), 981.0: ("cm/s^2", "g"), 1 / 981.0: ("g", "cm/s^2")}
#: largest log-distance of a gain from a unit factor, and least |correlation| for units
UNIT_TOLERANCE, UNIT_CORRELATION = math.log(1.15), 0.5
#: gains inside this range are the model's own error; outside with a correlation above GAIN_CORRELATION, a fault
GAIN_RANGE, GAIN_CORRELATION = (0.7, 1.4), 0.8
#: a correlation below this is a reversed polarity
SIGN_CORRELATION = -0.5
#: the clock's search range [s] (and at most half the record), least lag [samples], least correlation at
#: the lag, and the largest share of lag 0's misfit (1 - r^2) the lag may leave
CLOCK_SEARCH, CLOCK_MIN_LAG, CLOCK_CORRELATION, CLOCK_MISFIT = 5.0, 2, 0.7, 0.25
#: a clock shared by every channel is the record's, whatever its size, where the delay makes the prediction this
#: exact on every channel and the lag is the same in either half of the record (against a start 30 % off, 0.85-0.94
#: at the best lag; against the model itself, 0.999; an isolated building's isolator 6-12 % off reaches 0.98-0.99 at
#: one lag, which drifts through the record: a frequency unlike the model's, not a delay)
CLOCK_EXACT = 0.98
#: the record's clock in the low band: below LOW_BAND x the start's first natural frequency f1 (or the measured or
#: predicted channels' dominant frequency, the lowest: hysid.screening.record_clock) a structure's floors
#: follow the ground (phase near zero whatever the stiffness: a start 20-30 % off moves it little; a 1-DOF's phase
#: at f1 / 2 is 0.09 rad at 30 % damping, a delay of 0.03 / f1), so a lag shared by every channel there is the
#: clock's. Least lag: LOW_CLOCK_LAG [s] or LOW_CLOCK_PERIODS of the first period, whichever is longer (healthy
#: channels against a start 20 % off: at most 0.09 s on the paper's building, first period 1.04 s, and on a yielding
#: one); largest spread of the channels' lags about their median (a share of it); the largest share of lag 0's
#: misfit (1 - r^2, the channels' median) the lag may leave (a delay of 0.2 s: 0.70-0.72; healthy channels 0.99); and
#: the least median correlation at the lag (a delay of 2 s, beyond the search, peaked at an alias of 0.41-0.55; delays
#: within it at 0.80-0.99; healthy upper floors of a 10 s record reach 0.34 at lags of -0.26 s)
LOW_BAND, LOW_CLOCK_LAG, LOW_CLOCK_PERIODS, LOW_CLOCK_SPREAD, LOW_CLOCK_MISFIT = 0.5, 0.15, 0.1, 0.25, 0.9
LOW_CLOCK_CORRELATION = 0.7
#: the least number of the band's periods in the record: in 2-4 of them a reviewer's flexible buildings (first period
#: 2-3 s, the band 0.1-0.2 Hz) read lags off by more than 20 % (0.3 s late as 1.44 s), and one healthy record as late
LOW_CLOCK_CYCLES = 4.0
#: swapped by shape: corr with another channel's prediction above SWAP_CORRELATION (SWAP_PAIR_CORRELATION when
#: both of a pair do) and SWAP_MARGIN above its own
SWAP_CORRELATION, SWAP_PAIR_CORRELATION, SWAP_MARGIN = 0.9, 0.7, 0.2
#: swapped by shape and amplitude (pairs only): the exchanged misfits below SWAP_MISFIT, each channel's own
#: misfit above its exchanged one by SWAP_MARGIN_MISFIT (shares of the channel's signal)
SWAP_MISFIT, SWAP_MARGIN_MISFIT = 0.25, 0.1


@dataclass(frozen=True)
class Fault:
    """A sensor fault found in one channel: what, how sure, and the number that shows it."""

    channel: str  # the channel named ("ag" for the input)
    kind: str  # one of FAULT_KINDS
    detail: str  # one sentence for an engineer, with the number
    value: float  # the factor, the lag in s, the fraction clipped, the count of spikes or missing samples, ...
    other: str | None = None  # for "swapped": the channel it matches
    # for "clock": the correlation with the prediction at the lag (1: a pure delay), where the lag is the same in either
    # half of the record (None where it drifts: a frequency unlike the model's, not a clock)
    match: float | None = None

    def to_dict(self) -> dict:
        """JSON-ready (`match` only where it applies: a clock)."""
        out = asdict(self)
        if out["match"] is None:
            del out["match"]
        return out


def channel_order(name: str) -> list:
    """Sort key that puts a[2] before a[10] (text and numbers alternate in re.split)."""
    return [int(s) if i % 2 else s for i, s in enumerate(re.split(r"(\d+)", name))]


def runs(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start index and length of each run of exactly equal consecutive samples."""
    if x.size == 0:
        return np.zeros(0, int), np.zeros(0, int)
    starts = np.concatenate([[0], np.flatnonzero(x[1:] != x[:-1]) + 1])
    return starts, np.diff(np.concatenate([starts, [x.size]]))


def odd_window(seconds: float, dt: float, least: int = 25) -> int:
    """An odd window length of about `seconds` (at least `least` samples)."""
    return int(max(least, round(seconds / dt)) // 2 * 2 + 1)


def fill_gaps(x: np.ndarray, missing: np.ndarray) -> np.ndarray:
    """The channel with its missing samples linearly interpolated (the ends held)."""
    if not missing.any():
        return x
    idx = np.arange(x.size)
    return np.interp(idx, idx[~missing], x[~missing])


def dropouts(raw: np.ndarray) -> np.ndarray:
    """Which samples are in runs of >= MIN_RUN exact zeros inside the record, when the channel is otherwise
    non-zero (fewer than GAP_ZERO_SHARE zeros elsewhere: else it is quantization near rest)."""
    starts, lengths = runs(raw)
    zero = (raw[starts] == 0) & (lengths >= MIN_RUN) & (starts > 0) & (starts + lengths < raw.size)
    mask = np.repeat(zero, lengths)
    elsewhere = np.count_nonzero(raw[~mask] == 0)
    return mask if elsewhere <= GAP_ZERO_SHARE * (~mask).sum() else np.zeros(raw.size, bool)


def dead_fault(name: str, x: np.ndarray, typical_std: float) -> Fault | None:
    """A constant channel, or one whose std is negligible against the other channels'."""
    std = float(np.std(x))
    if np.ptp(x) == 0 or std == 0.0:
        return Fault(name, "dead", f"{name} holds one value ({x[0]:.6g}) over all {x.size} samples: a dead sensor "
                     "or a channel not connected", std)
    if std < DEAD_RATIO * typical_std:
        return Fault(name, "dead", f"{name} has std {std:.3g}, {std / typical_std:.1e} of the channels' median: "
                     "a dead sensor", std)
    return None


def gap_fault(name: str, lost: np.ndarray, zeros: np.ndarray) -> Fault | None:
    """Missing samples: NaN or inf (`lost`), and runs of exact zeros inside the record (`zeros`)."""
    bad, dropped = int(lost.sum()), int(zeros.sum())
    if not bad + dropped:
        return None
    said = []
    if bad:
        said.append(f"{bad} NaN or inf samples ({100 * bad / lost.size:.3g} %): samples lost in transmission or "
                    "storage")
    if dropped:
        count = int(np.count_nonzero(np.diff(zeros.astype(int), prepend=0) == 1))
        said.append(f"{dropped} samples of exact zeros in {count} run(s) inside the record: a dropout filled with "
                    "zeros")
    return Fault(name, "gap", f"{name} has " + "; and ".join(said), float(bad + dropped))


def plateaus(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runs (starts, lengths) and which of them are clipping plateaus: at an extreme, at least MIN_RUN long,
    and none alone holding more than FLAT_SHARE of the record (that is a sensor stuck at its last value)."""
    starts, lengths = runs(x)
    values = x[starts]
    at = (values == x.max()) | (values == x.min())
    return starts, lengths, at & (lengths >= MIN_RUN) & (lengths <= FLAT_SHARE * x.size)


def clipped_fault(name: str, x: np.ndarray) -> Fault | None:
    """Plateaus at the channel's maximum or minimum: the sensor's full scale."""
    _, lengths, plateau = plateaus(x)
    held = int(lengths[plateau].sum())
    share = held / x.size
    if held == 0 or share < CLIP_SHARE:
        return None
    return Fault(name, "clipped", f"{name} sits at its extreme ({x.min():.4g} / {x.max():.4g}) for "
                 f"{100 * share:.1f} % of the samples: clipped at the sensor's full scale", share)


def flat_fault(name: str, x: np.ndarray, dt: float, filled: np.ndarray) -> Fault | None:
    """A large share of the record in runs of one repeated value: a stuck sensor (samples filled in for a gap
    do not count: a gap at the end is held at the last value)."""
    starts, lengths, plateau = plateaus(x)
    least = max(MIN_RUN, int(round(FLAT_RUN_SECONDS / dt)))
    # plateaus at the extremes are clipping (zeros inside the record, a gap, are filled in before)
    stuck = np.repeat((lengths >= least) & ~plateau, lengths) & ~filled
    share = float(stuck.sum()) / max(int((~filled).sum()), 1)
    if share <= FLAT_SHARE:
        return None
    return Fault(name, "flat", f"{name} repeats one value exactly over {100 * share:.0f} % of the record: a stuck "
                 "sensor", share)


def neighbour_median(x: np.ndarray, half: int) -> np.ndarray:
    """The median of each sample's `half` neighbours on either side, the sample itself left out (ends mirrored)."""
    pad = np.pad(x, half, mode="reflect")
    n = x.size
    around = [pad[half + k:half + k + n] for k in range(-half, half + 1) if k]
    if half == 2:
        # the median of four, the mean of the middle two: the larger of the pairs' minima and the smaller of their
        # maxima are those two (np.median's partition and mean, sample by sample, at a quarter of its cost)
        a, b, c, d = around
        return (np.maximum(np.minimum(a, b), np.minimum(c, d)) + np.minimum(np.maximum(a, b), np.maximum(c, d))) / 2
    return np.median(np.stack(around), axis=0)


def spike_fault(name: str, x: np.ndarray, dt: float, filled: np.ndarray) -> Fault | None:
    """Isolated samples far from their running median compared with the local scale (not judged within half a
    scale window of samples filled in for a gap: a straight stretch has no scale)."""
    w = odd_window(SCALE_SECONDS, dt)
    # the distance from the running median (the sample in it: a step is no spike), judged by the scale of the
    # distance from the neighbours' median (the sample left out: with it in, the distance is exactly 0 for a
    # fifth of white noise and its robust scale comes out at a third of the noise's std); mirrored ends, as a
    # window padded with copies of the first sample would make the scale there near zero
    r = np.abs(x - median_filter(x, size=SPIKE_KERNEL, mode="mirror"))
    loo = np.abs(x - neighbour_median(x, SPIKE_KERNEL // 2))
    spread = np.abs(x - median_filter(x, size=w, mode="mirror"))
    scale = 1.4826 * np.maximum(median_filter(loo, size=w, mode="mirror"),
                                SPIKE_FLOOR * median_filter(spread, size=w, mode="mirror"))
    scale = np.maximum(scale, 1e-12 * float(np.max(np.abs(x))))
    rms = float(np.sqrt(np.mean(x ** 2)))
    # below the channel's RMS a sample changes no fit, and in a record's quiet tail it is often a small transient
    hit = (r > SPIKE_SIGMAS * scale) & (r > SPIKE_LEAST * rms)
    if filled.any():
        hit &= np.convolve(filled, np.ones(w), mode="same") == 0
    if not hit.any():
        return None
    starts, lengths = runs(hit)
    on = hit[starts]
    # a burst longer than a couple of samples is not a spike, and many spikes mean the scale is wrong
    if lengths[on].max() > SPIKE_WIDTH or on.sum() > max(SPIKE_MIN_COUNT, SPIKE_SHARE * x.size):
        return None
    count = int(on.sum())
    worst = float((r / scale)[hit].max())
    return Fault(name, "spikes", f"{name} has {count} spike(s), the largest {worst:.0f} robust std from its "
                 "neighbours: electrical interference or a loose connector", float(count))


def trend(x: np.ndarray, dt: float) -> dict:
    """Mean, slope and the standard errors of both for a structure's acceleration (see the module docstring)."""
    n = x.size
    span = n * dt
    t = (np.arange(n) - (n - 1) / 2) * dt
    mean = float(x.mean())
    slope = float(t @ (x - mean) / (t @ t))
    r = x - mean - slope * t
    v = np.cumsum(r) * dt
    d = np.cumsum(v - v.mean()) * dt
    # the sensor's own noise, white as far as the mean is concerned: its integral is a random walk, of which the
    # velocity's spread above holds only a third of the variance
    noise = 1.4826 * float(np.median(np.abs(x - neighbour_median(x, SPIKE_KERNEL // 2))))
    explained = slope ** 2 * float(t @ t) / max(float((x - mean) @ (x - mean)), 1e-300)
    return dict(mean=mean, slope=slope, span=span, explained=explained, rms=float(np.sqrt(np.mean(x ** 2))),
                se_mean=math.hypot(math.sqrt(2) * float(np.std(v)) / span, noise / math.sqrt(n)),
                se_slope=math.hypot(12 * math.sqrt(2) * float(np.std(d)) / span ** 3, noise / math.sqrt(float(t @ t))))


def baseline_faults(name: str, x: np.ndarray, dt: float) -> list[Fault]:
    """An offset and a drift of the baseline, judged against what a structure at rest before and after allows."""
    s = trend(x, dt)
    faults = []
    drift = s["explained"] > DRIFT_SHARE and abs(s["slope"]) > DRIFT_SIGMAS * s["se_slope"]
    if drift:
        change = s["slope"] * s["span"]
        faults.append(Fault(name, "drift", f"{name} drifts by {change:.4g} over the record ({s['slope']:.3g}/s, "
                            f"{100 * s['explained']:.0f} % of its variance): a baseline drift (temperature, tilt)",
                            change))
    # with a drift, the offset is where the line starts: a drift from zero is no offset
    level = s["mean"] - s["slope"] * s["span"] / 2 if drift else s["mean"]
    se = math.hypot(s["se_mean"], s["se_slope"] * s["span"] / 2) if drift else s["se_mean"]
    if abs(level) > OFFSET_SHARE * s["rms"] and abs(level) > OFFSET_SIGMAS * se:
        faults.append(Fault(name, "offset", f"{name} has a baseline offset of {level:.4g} ("
                            f"{100 * level / s['rms']:.0f} % of its RMS, {abs(level) / se:.0f} standard errors): a "
                            "structure at rest reads zero", level))
    return faults


def _baseline(name: str, x: np.ndarray, dt: float, ag: np.ndarray | None) -> list[Fault]:
    """The baseline faults of a channel, judged on the channel less the ground's (and, for a channel mounted the
    other way, plus the ground's, and on its own): a fault only where every one of them shows it, reported as the
    channel less the ground's shows it."""
    if ag is None or np.size(ag) != x.size:
        return baseline_faults(name, x, dt)
    g = np.nan_to_num(np.asarray(ag, float))
    found = baseline_faults(name, x - g, dt)
    # the other two only where the first finds one (a healthy channel costs one trend, not three)
    return found if found and baseline_faults(name, x + g, dt) and baseline_faults(name, x, dt) else []


def signal_faults(measured: Mapping[str, np.ndarray], dt: float, ag: np.ndarray | None = None) -> list[Fault]:
    """Faults each channel shows on its own: dead, flat, clipped, spikes, gap, offset, drift (the thresholds
    are in the module docstring). With `ag` (the ground acceleration of the same samples) the baseline is judged on
    the channel less the ground's: a floor follows a ground whose record has a baseline of its own (a synthetic or
    uncorrected record ending with a net velocity), and what a structure starts and ends at rest in is its motion
    relative to the ground. Raises ValueError for a non-positive dt."""
    if not dt > 0:
        raise ValueError(f"dt must be positive, not {dt}")
    data = {name: np.asarray(x, dtype=float).ravel() for name, x in measured.items()}
    stds = [float(np.std(x[np.isfinite(x)])) for x in data.values() if np.isfinite(x).any()]
    typical = float(np.median(stds)) if stds else 0.0
    faults: list[Fault] = []
    for name, raw in data.items():
        if raw.size == 0 or not np.isfinite(raw).any():
            faults.append(Fault(name, "gap", f"{name} has no finite sample ({raw.size} samples)", float(raw.size)))
            continue
        lost = ~np.isfinite(raw)
        zeros = dropouts(np.where(lost, np.nan, raw))
        filled = lost | zeros
        faults += [f for f in [gap_fault(name, lost, zeros)] if f]
        x = fill_gaps(raw, filled)
        dead = dead_fault(name, x, typical)
        if dead or x.size < MIN_SAMPLES:
            faults += [dead] if dead else []
            continue
        flat = flat_fault(name, x, dt, filled)
        clipped = clipped_fault(name, x)
        faults += [f for f in (clipped, flat) if f]
        # a stuck stretch leaves no local scale to judge spikes by, and has a mean and a slope of its own
        faults += [] if flat else [f for f in [spike_fault(name, x, dt, filled)] if f] + _baseline(name, x, dt, ag)
    return sorted(faults, key=sort_key)


def sort_key(f: Fault) -> tuple:
    """Faults by channel (a[2] before a[10]), then in the order of FAULT_KINDS."""
    return channel_order(f.channel), FAULT_KINDS.index(f.kind)


def detrend(x: np.ndarray) -> np.ndarray:
    """The signal less its least-squares line."""
    t = np.arange(x.size) - (x.size - 1) / 2
    y = x - x.mean()
    return y - t * (t @ y) / max(float(t @ t), 1e-300)


def correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Correlation of two zero-mean signals (0 where either is zero)."""
    den = math.sqrt(float(a @ a) * float(b @ b))
    return float(a @ b) / den if den > 0 else 0.0


def lag_correlation(m: np.ndarray, p: np.ndarray, max_lag: int) -> tuple[np.ndarray, np.ndarray]:
    """Lags k (m[i + k] against p[i]) and the correlation over each lag's overlap, for |k| <= max_lag."""
    from scipy import fft
    n = m.size
    # scipy.signal.correlate(m, p, "full", method="fft") as it computes it (fftconvolve of m with p reversed: rfft at
    # next_fast_len(2n - 1), the product, irfft), without the dispatch that was two thirds of its cost on 201 samples
    size = fft.next_fast_len(2 * n - 1, real=True)
    full = fft.irfft(fft.rfft(m, size) * fft.rfft(p[::-1], size), size)[:2 * n - 1]
    lags = np.arange(1 - n, n)  # scipy.signal.correlation_lags(n, n, "full")
    keep = np.abs(lags) <= max_lag
    lags, full = lags[keep], full[keep]
    cm = np.concatenate([[0.0], np.cumsum(m * m)])
    cp = np.concatenate([[0.0], np.cumsum(p * p)])
    pos = np.maximum(lags, 0)
    neg = np.maximum(-lags, 0)
    # overlap of lag k: m[k:] with p[:n-k] for k >= 0, m[:n+k] with p[-k:] for k < 0
    em = cm[n - neg] - cm[pos]
    ep = cp[n - pos] - cp[neg]
    den = np.sqrt(np.maximum(em * ep, 1e-300))
    return lags, full / den


def clock_lag(m: np.ndarray, p: np.ndarray, dt: float) -> tuple[float, float]:
    """The lag [s] of the peak of |cross-correlation| (measured late: positive) and the correlation there."""
    max_lag = int(min(CLOCK_SEARCH / dt, m.size // 2))
    if max_lag < 1:
        return 0.0, correlation(m, p)
    lags, rho = lag_correlation(m, p, max_lag)
    k = int(np.argmax(np.abs(rho)))
    return float((lags[k] + _vertex(np.abs(rho), k)) * dt), float(rho[k])


def _vertex(y: np.ndarray, k: int) -> float:
    """The sub-sample offset of the peak of y at k (the vertex of the parabola through y[k-1], y[k], y[k+1]); 0 at
    an end or where the three do not curve down."""
    if not 0 < k < y.size - 1:
        return 0.0
    y0, y1, y2 = y[k - 1:k + 2]
    curve = y0 - 2 * y1 + y2
    return float(0.5 * (y0 - y2) / curve) if curve < 0 else 0.0


def dominant_frequency(x: np.ndarray, dt: float, least: float = 0.1) -> float:
    """The frequency [Hz] of the peak of a channel's periodogram (Hann window, trend out, smoothed over three bins)
    above `least` Hz: where its response concentrates (a yielding structure's secant frequency, not its initial one).
    The whole record's periodogram, not hysid.noise's Welch estimate of a residual: its 256-sample segments resolve
    0.2 Hz at 50 Hz, too coarse for a 1 Hz structure's secant frequency. inf where fewer than three bins, or none
    above `least`, are there to read."""
    from scipy import signal
    x = np.asarray(x, float)
    if x.size < 4:
        return math.inf
    # scipy.signal.periodogram(x, window="hann", detrend="linear")'s peak, without its set-up (a third of its cost)
    p = np.abs(np.fft.rfft(signal.detrend(x) * signal.get_window("hann", x.size))) ** 2
    f = np.fft.rfftfreq(x.size, dt)
    p = np.convolve(p, np.ones(3) / 3, "same")
    above = f >= least
    return float(f[above][np.argmax(p[above])]) if above.any() else math.inf


def low_band_lags(measured: Mapping[str, np.ndarray], predicted: Mapping[str, np.ndarray], dt: float,
                  band: float, reach: float = 0.5) -> dict[str, tuple[float, float, float]]:
    """Per channel, measured against predicted below `band` Hz (zero-phase Butterworth, order 4, trends out): the lag
    [s] of the peak of their cross-correlation (measured late: positive; searched within `reach` periods of `band`:
    a clock shifts and does not reverse, and the next positive peak is a period away; against the ground itself,
    whose correlation with the floors is near one there, a whole period is safe), the correlation there and at lag
    0. A channel whose peak lies on the search's edge (a lag beyond it) is left out; empty where the band is not
    below the Nyquist frequency or the record holds fewer than LOW_CLOCK_CYCLES of its periods."""
    from scipy import signal
    n = min(np.asarray(x).size for x in measured.values()) if measured else 0
    if not (0 < band < 0.5 / dt) or n * dt * band < LOW_CLOCK_CYCLES:
        return {}
    sos = signal.butter(4, band, fs=1 / dt, output="sos")
    max_lag = int(min(reach / band, CLOCK_SEARCH) / dt)
    out = {}
    filtered: dict[int, np.ndarray] = {}   # one reference for every channel (the ground) is filtered once

    def low(x: np.ndarray) -> np.ndarray:
        if id(x) not in filtered:
            filtered[id(x)] = signal.sosfiltfilt(sos, detrend(np.asarray(x, float)))
        return filtered[id(x)]
    for c, m in measured.items():
        if c not in predicted:
            continue
        lm, lp = signal.sosfiltfilt(sos, detrend(np.asarray(m, float))), low(predicted[c])
        lags, rho = lag_correlation(lm, lp, max_lag)
        k = int(np.argmax(rho))   # a clock shifts, it does not reverse: the largest positive correlation
        if not 0 < k < rho.size - 1:
            continue
        out[c] = (float((lags[k] + _vertex(rho, k)) * dt), float(rho[k]), float(rho[lags == 0][0]))
    return out


def shared_low_band_lag(measured: Mapping[str, np.ndarray], reference: Mapping[str, np.ndarray], dt: float,
                        band: float, least: float, reach: float = 0.5) -> tuple[float, np.ndarray] | None:
    """The one lag [s] every channel (two or more) shows against `reference` below `band` Hz (low_band_lags), with
    the channels' lags, where it is a clock's: at least `least` (and two samples), the lags within LOW_CLOCK_SPREAD
    of their median, the shift leaving at most LOW_CLOCK_MISFIT of lag 0's misfit and correlating at least
    LOW_CLOCK_CORRELATION there (the channels' medians); None elsewhere."""
    if len(measured) < 2:
        return None
    lags = low_band_lags(measured, reference, dt, band, reach)
    if len(lags) < len(measured):
        return None
    values = np.array([lag for lag, _, _ in lags.values()])
    median = float(np.median(values))
    misfit = float(np.median([(1 - r * r) / max(1 - r0 * r0, 1e-12) for _, r, r0 in lags.values()]))
    if abs(median) < max(least, 2 * dt) or np.max(np.abs(values - median)) > LOW_CLOCK_SPREAD * abs(median) or \
            misfit > LOW_CLOCK_MISFIT or float(np.median([r for _, r, _ in lags.values()])) < LOW_CLOCK_CORRELATION:
        return None
    return median, values


def low_band_clock(found: tuple[float, np.ndarray], band: float, against: str) -> str:
    """The sentence of a record refused for its clock (shared_low_band_lag's lag and lags, read below `band` Hz
    against `against`: "the ground", "the start's prediction")."""
    median, values = found
    side, ground = ("behind", "early") if median > 0 else ("ahead of", "late")
    return (f"every channel runs {abs(median):.3g} s {side} {against} below {band:.3g} Hz (lags {values.min():+.3g} to "
            f"{values.max():+.3g} s), where a structure's floors follow the ground whatever its stiffness: the "
            f"record's clock is off, most likely the ground channel ag's, {abs(median):.3g} s {ground} against every "
            "floor (a clock or trigger offset of its data box, or of the floors' box if they share one): align ag and "
            "send the record again")


def unit_factor(g: float) -> float | None:
    """The unit factor |g| is within UNIT_TOLERANCE of, if any."""
    if not g or not math.isfinite(g):
        return None
    best = min(UNIT_FACTORS, key=lambda f: abs(math.log(abs(g) / f)))
    return best if abs(math.log(abs(g) / best)) < UNIT_TOLERANCE else None


def ratio_text(f: float) -> str:
    """100 as '100x', 1/9.81 as '1/9.81 x'."""
    return f"{f:g}x" if f >= 1 else f"1/{1 / f:.3g} x"


@dataclass(frozen=True)
class ChannelFit:
    """What the model's prediction says about one measured channel."""

    gain: float  # least squares <m, p>/<p, p>
    ratio: float  # rms(m)/rms(p), with the sign of r: the amplitude, whatever the phase
    r: float  # correlation at lag 0
    lag: float  # [s] of the peak of |cross-correlation|, positive: measured late
    r_lag: float  # correlation at that lag
    unit: float | None  # the unit factor the amplitude matches, if any
    steady: bool = False  # the lag the same, within a sample, in either half of the record (a delay, not a drift)


def channel_fit(m: np.ndarray, p: np.ndarray, dt: float) -> ChannelFit:
    """Gain, amplitude ratio, correlation, lag and unit factor of one measured channel against its prediction."""
    g = float(m @ p) / float(p @ p)
    r = correlation(m, p)
    ratio = math.copysign(math.sqrt(float(m @ m) / float(p @ p)), r)
    lag, r_lag = clock_lag(m, p, dt)
    # a clock delays the whole record alike; a frequency unlike the model's shifts the phase more as the record goes on
    half = m.size // 2
    steady = half >= 8 and all(abs(clock_lag(m[part], p[part], dt)[0] - lag) <= dt
                               for part in (slice(0, half), slice(half, None)))
    # the least-squares gain is right under sensor noise, the ratio under a model's phase error (which shrinks
    # the gain by the correlation): either one near a unit factor names the units
    unit = (unit_factor(ratio) or unit_factor(g)) if abs(r) >= UNIT_CORRELATION else None
    return ChannelFit(g, ratio, r, lag, r_lag, unit, steady)


def misfit(m: np.ndarray, p: np.ndarray) -> float:
    """The share of the measured channel that the prediction leaves with unit gain."""
    return float((m - p) @ (m - p)) / max(float(m @ m), 1e-300)


def swaps(ms: dict[str, np.ndarray], ps: dict[str, np.ndarray], ag: np.ndarray | None) -> dict[str, tuple]:
    """Channel -> (the channel its measurement matches, the correlation with that one's prediction, why) for
    channels that match another's prediction clearly better than their own."""
    names = list(ms)
    c = {(i, j): correlation(ms[i], ps[j]) for i in names for j in names}
    e = {(i, j): misfit(ms[i], ps[j]) for i in names for j in names}
    found: dict[str, tuple] = {}

    def exchange(i: str, j: str, why: str) -> None:
        found[i] = (j, c[i, j], why)

    # pairs first: an exchange confirmed both ways needs less of each side
    for a, i in enumerate(names):
        for j in names[a + 1:]:
            if i in found or j in found:
                continue
            shape = (min(c[i, j], c[j, i]) > SWAP_PAIR_CORRELATION and c[i, j] > c[i, i] + SWAP_MARGIN
                     and c[j, i] > c[j, j] + SWAP_MARGIN)
            # floors that move alike (a first mode, an isolated building) share the shape: the amplitude tells
            amplitude = (max(e[i, j], e[j, i]) < SWAP_MISFIT and e[i, i] > e[i, j] + SWAP_MARGIN_MISFIT
                         and e[j, j] > e[j, i] + SWAP_MARGIN_MISFIT)
            for u, w in ((i, j), (j, i)):
                if shape:
                    exchange(u, w, f"corr {c[u, w]:.2f} with {w}'s prediction against {c[u, u]:.2f} with its own")
                elif amplitude:
                    exchange(u, w, f"{w}'s prediction leaves {100 * e[u, w]:.0f} % of it, its own "
                             f"{100 * e[u, u]:.0f} %")
    for i in names:
        pool = [j for j in names if j != i and j not in found and c[i, j] > SWAP_CORRELATION
                and c[i, j] > c[i, i] + SWAP_MARGIN]
        if i in found or not pool:
            continue
        j = max(pool, key=lambda j: c[i, j])
        exchange(i, j, f"corr {c[i, j]:.2f} with {j}'s prediction against {c[i, i]:.2f} with its own")
        # the other side of an exchange agrees when it too fits better exchanged, if not clearly
        if c[j, i] > c[j, j]:
            exchange(j, i, f"corr {c[j, i]:.2f} with {i}'s prediction against {c[j, j]:.2f} with its own, and {i} "
                     "matches its prediction")
    if ag is not None:
        base = np.asarray(ag, dtype=float).ravel()
        base = detrend(base) if np.isfinite(base).all() else np.zeros(0)
        for i in names:
            ca = correlation(ms[i], base) if base.size == ms[i].size else 0.0
            if i not in found and ca > SWAP_CORRELATION and ca > c[i, i] + SWAP_MARGIN:
                found[i] = ("ag", ca, f"corr {ca:.2f} with the ground acceleration against {c[i, i]:.2f} with its "
                            "prediction: the base channel labelled as a floor")
    return found


def shared(values: list[float], tolerance: float) -> bool:
    """Whether 2 or more values agree within `tolerance` of their median."""
    return len(values) >= 2 and bool(np.all(np.abs(np.asarray(values) - np.median(values)) <= tolerance))


def comparison_faults(measured: Mapping[str, np.ndarray], predicted: Mapping[str, np.ndarray], dt: float,
                      ag: np.ndarray | None = None) -> list[Fault]:
    """Faults the model's prediction shows in each measured channel it predicts: swapped, units, clock,
    sign, gain (at most one per channel, the most specific). Channels with non-finite samples or without
    variance are left to `signal_faults`. Raises ValueError when a channel's two lengths differ."""
    if not dt > 0:
        raise ValueError(f"dt must be positive, not {dt}")
    ms, ps = {}, {}
    for name in measured:
        if name not in predicted:
            continue
        m = np.asarray(measured[name], dtype=float).ravel()
        p = np.asarray(predicted[name], dtype=float).ravel()
        if m.size != p.size:
            raise ValueError(f"{name}: {m.size} measured samples against {p.size} predicted")
        if m.size < 4 or not (np.isfinite(m).all() and np.isfinite(p).all()):
            continue
        m, p = detrend(m), detrend(p)
        if float(m @ m) > 0 and float(p @ p) > 0:
            ms[name], ps[name] = m, p
    fits = {name: channel_fit(ms[name], ps[name], dt) for name in ms}
    swapped = swaps(ms, ps, ag)
    faults = [Fault(i, "swapped", f"{i} matches {j}: {why}: the two channels' cables or labels exchanged"
                    if j != "ag" else f"{i} matches the input ag: {why}", v, j) for i, (j, v, why) in swapped.items()]
    rest = [name for name in ms if name not in swapped]
    unit = [fits[n].unit for n in rest]
    all_units = len(ms) >= 2 and len(rest) == len(ms) and None not in unit and len(set(unit)) == 1
    clocked = {n for n in rest if clock_fault(fits[n], dt)}
    # every channel's peak at one lag of two samples or more, the correlation there above CLOCK_CORRELATION: one cause
    # for all of them (the record's clock, or a structure unlike the model), whether or not the shift removes enough
    # of each channel's misfit to flag it; a channel flagged alone would be taken for its own sensor's clock. A
    # channel that reads reversed stays so: every channel reversed or late is the record's one cause already
    # (hysid.screening.reversed_record: a lag of half a period looks like a reversal)
    if len(ms) >= 2 and len(rest) == len(ms) and clocked and shared([fits[n].lag for n in ms], dt) and \
            all(abs(fits[n].lag) >= CLOCK_MIN_LAG * dt and abs(fits[n].r_lag) > CLOCK_CORRELATION for n in ms):
        clocked |= {n for n in ms if fits[n].r >= SIGN_CORRELATION}
    all_clock = len(ms) >= 2 and clocked == set(ms) and shared([fits[n].lag for n in ms], dt)
    all_gain = len(ms) >= 2 and all(gain_fault(fits[n]) for n in rest) and len(rest) == len(ms)
    for name in rest:
        f = fits[name]
        faults += [fault for fault in [describe(name, f, dt, all_units, all_clock, all_gain, name in clocked)]
                   if fault]
    return sorted(faults, key=sort_key)


def clock_fault(f: ChannelFit, dt: float) -> bool:
    """Whether the cross-correlation's peak sits away from lag 0 and the shift explains most of the misfit
    (a model's frequency error shifts the phase near its modes only, and leaves more than a quarter)."""
    return (abs(f.lag) >= CLOCK_MIN_LAG * dt and abs(f.r_lag) > CLOCK_CORRELATION
            and 1 - f.r_lag ** 2 < CLOCK_MISFIT * (1 - f.r ** 2))


def gain_fault(f: ChannelFit) -> bool:
    """Whether the shape is right and the amplitude not (and not by a unit factor)."""
    return f.unit is None and f.r > GAIN_CORRELATION and not GAIN_RANGE[0] <= f.ratio <= GAIN_RANGE[1]


def describe(name: str, f: ChannelFit, dt: float, all_units: bool, all_clock: bool, all_gain: bool,
             clocked: bool | None = None) -> Fault | None:
    """The most specific comparison fault of one channel, if any (units, clock, sign, gain); `clocked`: whether it
    reads as a clock (default clock_fault's: comparison_faults also flags every channel of one shared lag)."""
    if f.unit is not None:
        have, want = UNIT_FACTORS[f.unit]
        flip = ", and its polarity reversed" if f.r < 0 else ""
        cause = (f"as does every channel: the floors are in {have} and the input ag in {want} (the input's units)"
                 if all_units else f"{have} where {want} is expected")
        value = f.ratio if unit_factor(f.ratio) == f.unit else f.gain
        return Fault(name, "units", f"{name} reads {ratio_text(f.unit)} the model (amplitude ratio {f.ratio:.4g}, "
                     f"gain {f.gain:.4g}){flip}: {cause}", value)
    if clock_fault(f, dt) if clocked is None else clocked:
        side = "behind" if f.lag > 0 else "ahead of"
        flip = ", reversed," if f.r_lag < 0 else ""
        cause = ("every channel is shifted alike: the record's clock (the input's timing) is off" if all_clock
                 else "this channel's clock or its digitizer's trigger is off")
        return Fault(name, "clock", f"{name} runs {abs(f.lag):.3f} s {side} the model{flip} (corr {abs(f.r_lag):.3f} "
                     f"there against {f.r:.2f} at lag 0): {cause}", f.lag, match=abs(f.r_lag) if f.steady else None)
    if f.r < SIGN_CORRELATION:
        return Fault(name, "sign", f"{name} is reversed: corr {f.r:.2f} with the model, gain {f.gain:.3g}: the sensor "
                     "mounted the other way or its polarity wired reversed", f.gain)
    if gain_fault(f):
        cause = ("every channel alike: the model's amplitude (damping, mass) or the input's scale, not one sensor"
                 if all_gain else "a sensitivity or amplifier gain set wrong")
        return Fault(name, "gain", f"{name} reads {f.ratio:.3g}x the model with the right shape (corr {f.r:.2f}): "
                     f"{cause}", f.ratio)
    return None


def diagnose(measured: Mapping[str, np.ndarray], predicted: Mapping[str, np.ndarray], dt: float,
             ag: np.ndarray | None = None) -> list[Fault]:
    """Every fault found: the signal checks (of the input too, when given), then the model's comparison for
    the channels not dead and without gaps, sorted by channel. A channel clipped, flat or spiky keeps no gain
    fault: the amplitude it lost is the signal fault's doing."""
    faults = signal_faults(measured, dt)
    if ag is not None:
        faults += [f for f in signal_faults({"ag": ag}, dt) if f.channel == "ag"]
    lost = {f.channel for f in faults if f.kind in ("dead", "gap")}
    distorted = {f.channel for f in faults if f.kind in ("clipped", "flat", "spikes")}
    compared = comparison_faults({n: x for n, x in measured.items() if n not in lost}, predicted, dt, ag)
    faults += [f for f in compared if not (f.kind == "gain" and f.channel in distorted)]
    return sorted(faults, key=sort_key)
