"""The data checks around a fit: data that the input cannot have produced is not a fit, and a failing sensor
is named (channel, cause, the number that shows it), not read as a change of the structure.

Before the first FMU run: each channel's samples alone (hysid.faults.signal_faults: dead, flat, clipped,
spikes, gaps, a baseline offset or drift) and the coherence of the input with every response channel
(hysid.coherence: multitaper, against the null of the record's length); then one run of the start's model for
the units (a channel near 100, 1/100, 9.81... times the model: a gain of that size is no model's error).
A channel found faulty is left out of the fit and named; a record none of whose channels is coherent with the
input, or whose channels all share a unit factor, is refused (Status.INCONSISTENT) before any fit.

After the fit, where the residual depends on the input: the measured channels against the fit
(hysid.faults.comparison_faults: polarity, channels exchanged, gain, clock); a suspect channel is left out and
the rest refitted, and it is confirmed against that fit's prediction of it (the gain of a channel that was in
the fit is pulled toward 1; left out it is not). A clock shared by every channel is the record's: refused
with the lag. And the share the fit explains, as skill over the better of no response and the rigid-body
prediction (the ground's motion at every floor: a stiff building's lower floors follow the ground), is tested
where it is low against the same fit with the input circularly shifted by half the record: an input that
explains the data no better than a shifted one did not produce them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
from scipy.fft import next_fast_len

from hysid.faults import CLOCK_EXACT, Fault, comparison_faults, shared, signal_faults
from hysid.problem import Experiment, Problem
from hysid.records import GroundMotion

if TYPE_CHECKING:
    from hysid.options import Options
    from hysid.result import IdentificationResult
    from hysid.sensitivity import ResponseModel

#: faults found on the samples alone that leave a channel out of the fit
SIGNAL_DROPS = ("dead", "flat", "clipped", "spikes", "gap", "offset", "drift")
#: faults of a channel against the fit that leave it out of the refit
COMPARISON_DROPS = ("units", "sign", "swapped", "gain", "clock", "incoherent")
#: a fit's skill on a channel (skill) at most this explains nothing of it: another event's floor explained 0.4 % beyond
#: the ground's motion where the other floors were explained 99.7 %
NO_SKILL = 0.05
#: a channel whose unexplained share is this many times the others' median (plus 0.01) is checked against the fit
OUTLIER = 4.0
#: the level of the tests before the fit: data are refused then only where no test of any channel hints at a relation
#: to the input at this level (a genuine 6 s record of an isolated building can show no more than p 0.007: its
#: response rings at one frequency for three cycles); every other record is fitted, and the shifted-input null
#: decides at Options.screen_alpha
HINT = 0.01
#: the skill below which the fit is tested against the shifted-input null (a fit that explains more is no chance)
SKILL_NULL = 0.5
#: a fit that explains less than nothing by at most this share is at the model's limit of no response (a story so
#: flexible that its floor stands still): it says the data are not the input's response, as one that explains a
#: little does, and is tested against the shifted-input null; one that explains less is a poor start's
NO_RESPONSE = 0.01


@dataclass(frozen=True)
class Screening:
    """What the data checks found: faults by record, the channels left out of the fit, the coherence per record,
    each channel's skill, the shifted-input null where it ran, and why the data were refused (None: they were not)."""

    faults: list[tuple[int, Fault]] = field(default_factory=list)
    dropped: list[tuple[int, str]] = field(default_factory=list)
    coherence: list[dict] = field(default_factory=list)
    skill: list[dict[str, float]] = field(default_factory=list)
    null: dict | None = None
    refused: str | None = None
    notes: list[str] = field(default_factory=list)
    simulations: int = 0

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {"faults": [{"record": r, **f.to_dict()} for r, f in self.faults],
                "dropped": [{"record": r, "channel": c} for r, c in self.dropped],
                "coherence": self.coherence, "skill": self.skill, "null": self.null, "refused": self.refused,
                "notes": self.notes}

    def summary(self) -> list[str]:
        """One line per finding, for the command line's warnings."""
        lines = [f"record {r + 1}: {f.detail}" if len(self.records) > 1 else f.detail for r, f in self.faults]
        if self.dropped:
            lines.append("left out of the fit: " + ", ".join(self._label(r, c) for r, c in self.dropped))
        return lines + list(self.notes)

    @property
    def records(self) -> set[int]:
        return {r for r, _ in self.faults} | {r for r, _ in self.dropped}

    def _label(self, record: int, channel: str) -> str:
        return f"{channel} of record {record + 1}" if len(self.records) > 1 else channel


def without(problem: Problem, dropped: list[tuple[int, str]]) -> Problem:
    """The problem with the (record, channel) pairs left out; the records keep their order."""
    if not dropped:
        return problem
    out = []
    for k, e in enumerate(problem.experiments):
        gone = {c for r, c in dropped if r == k}
        out.append(Experiment(e.record, {c: v for c, v in e.measured.items() if c not in gone},
                              {c: v for c, v in e.noise.items() if c not in gone}))
    return replace(problem, experiments=out)


def _rigid_body(m: np.ndarray, ag: np.ndarray) -> tuple[float, float]:
    """The rigid-body prediction of a channel: |m - b ag|^2 and b, the best gain on the ground's motion."""
    gg, mg = float(ag @ ag), float(m @ ag)
    return float(m @ m) - (mg ** 2 / gg if gg > 0 else 0.0), mg / gg if gg > 0 else 0.0


def _misfits(measured: dict[str, np.ndarray], fitted: dict[str, np.ndarray], ag: np.ndarray
             ) -> dict[str, tuple[float, float]]:
    """Per channel |m - fit|^2 and the better of the two baselines, |m|^2 (no response) and |m - b ag|^2 (the
    rigid-body prediction, b the best gain)."""
    out = {}
    for c, m in measured.items():
        e = m - fitted[c]
        out[c] = (float(e @ e), min(float(m @ m), _rigid_body(m, ag)[0]))
    return out


def skill(measured: dict[str, np.ndarray], fitted: dict[str, np.ndarray], ag: np.ndarray) -> dict[str, float]:
    """Per channel 1 - |m - fit|^2 / min(|m|^2, |m - b ag|^2), b the best gain: what the fit explains beyond no
    response and beyond the rigid-body prediction (the ground's motion at the floor)."""
    return {c: 1.0 - ssr / base if base > 0 else 0.0 for c, (ssr, base) in _misfits(measured, fitted, ag).items()}


def _coherence(problem: Problem, level: float, predicted: list[dict[str, np.ndarray]] | None
               ) -> tuple[list[dict], str | None]:
    """The relation of input and channels in every record (hysid.coherence): per record its summary, and why the
    data are refused where no channel of a record is related to its input. A single channel related by no test
    while others are is only reported here (hysid.coherence's `incoherent`): a top floor of a yielding building can
    be, and a channel left out for it would be a channel lost; after the fit, one that it explains nothing of either
    is left out (incoherent_channels)."""
    from hysid.coherence import input_coherence
    checks, refused = [], None
    for k, e in enumerate(problem.experiments):
        check = input_coherence(e.record.ag, e.measured, e.record.dt, level=level,
                                predicted=None if predicted is None else predicted[k])
        checks.append(check.to_dict())
        if not check.consistent and refused is None:
            refused = f"{_where(problem, k)}{check.summary()}"
    return checks, refused


def _where(problem: Problem, k: int) -> str:
    """"record k: " where the problem has several records, else nothing."""
    return f"record {k + 1}: " if len(problem.experiments) > 1 else ""


def _every_channel_clock(problem: Problem, found: list[tuple[int, Fault]], k: int) -> float | None:
    """The median lag [s] where every channel (2 or more) of record `k` shows a clock in `found`; None elsewhere."""
    clocks = [f.value for r, f in found if r == k and f.kind == "clock"]
    n = len(problem.experiments[k].channels)
    return float(np.median(clocks)) if n > 1 and len(clocks) == n else None


def shared_clock(problem: Problem, found: list[tuple[int, Fault]], against: str) -> tuple[int, str] | None:
    """The first record every channel of which shows a clock against `against` (the model, the fit), and why its
    data are refused: the record's clock, with its lag; None where no record's channels all do."""
    for k, e in enumerate(problem.experiments):
        lag = _every_channel_clock(problem, found, k)
        if lag is not None:
            side, ground = ("behind", "early") if lag > 0 else ("ahead of", "late")
            # one input against several channels: the input's clock is the one that differs (or the floors' box)
            late = f"{abs(lag):.3g} s ({abs(lag) / e.record.dt:.0f} samples)"
            return k, (f"{_where(problem, k)}every channel runs {late} {side} {against}: the record's clock "
                       f"is off, most likely the ground channel ag's, {abs(lag):.3g} s {ground} against every floor (a "
                       "clock or trigger offset of its data box, or of the floors' box if they share one): align ag "
                       "and send the record again")
    return None


def reversed_record(problem: Problem, found: list[tuple[int, Fault]]) -> tuple[int, str] | None:
    """The first record every channel of which reads reversed against the model, or reversed and late: one cause
    for all (the ground channel's polarity: every response of a linear structure to -ag is reversed; or the record's
    clock, a lag of an odd number of half periods looking like a reversal) rather than as many faulty sensors; and
    why its data are refused. None where no record's channels all do."""
    for k, e in enumerate(problem.experiments):
        mine = [f for r, f in found if r == k and f.kind in ("sign", "clock")]
        if len(e.channels) < 2 or {f.channel for f in mine} != set(e.channels) or \
                not any(f.kind == "sign" for f in mine):
            continue
        lags = [f.value for f in mine if f.kind == "clock"]
        seen = f"{len(mine) - len(lags)} reversed" + (f", {len(lags)} off by {abs(float(np.median(lags))):.3g} s" if
                                                      lags else "")
        return k, (f"{_where(problem, k)}every channel disagrees with the model as one ({seen}): the ground channel's "
                   "polarity (a response to -ag is reversed on every floor), or the record's clock (a lag of half a "
                   "period of the motion, or an odd multiple, looks like a reversal; the first period at rest is "
                   f"{first_period(problem):.3g} s, a yielding structure's motion slower); not as many faulty sensors")
    return None


def unrelated_majority(fit: Problem, screen: Screening) -> tuple[int, list[str]] | None:
    """The first record most of whose fitted channels (those of `fit`: a channel left out does not count) the
    relation tests before the fit found related to its input by no test, with those channels; None where no
    record's are."""
    for k, check in enumerate(screen.coherence[:len(fit.experiments)]):
        kept = set(fit.experiments[k].channels)
        related = {c: v["related"] for c, v in check.get("channels", {}).items() if c in kept}
        unrelated = [c for c, r in related.items() if not r]
        if len(related) > 1 and 2 * len(unrelated) > len(related):
            return k, unrelated
    return None


#: the comparisons made against an engineer's start, before any fit: faults that a model 30 % off cannot mimic
AGAINST_START = ("units", "sign", "swapped", "clock")


def before(problem: Problem, opts: Options, model: ResponseModel, compare: tuple[str, ...] = AGAINST_START
           ) -> Screening:
    """The checks before the fit: samples, coherence, and the faults of kinds `compare` against one run of the
    problem's start (units alone for a start of an engineer's guess; all of COMPARISON_DROPS where the start is a
    monitored structure's prediction, which no channel of the record was fitted to)."""
    faults: list[tuple[int, Fault]] = []
    for k, e in enumerate(problem.experiments):
        faults += [(k, f) for f in signal_faults(e.measured, e.record.dt, e.record.ag)]
    runs_before = model.simulations
    try:
        predicted = predicted_channels(problem, problem.initial_values(), model)
    except Exception:  # the start's model failing is the fit's to report, not the screening's
        predicted = None
    coherence, refused = _coherence(problem, HINT, predicted)
    found: list[tuple[int, Fault]] = []
    if predicted is not None:  # also where no relation was found: a late clock or the units say why
        for k, e in enumerate(problem.experiments):
            found += [(k, f) for f in comparison_faults(e.measured, predicted[k], e.record.dt, e.record.ag)
                      if f.kind in compare and not any(r == k and g.channel == f.channel for r, g in faults)]
    found = [(k, _unrelated_instead(f, coherence[k].get("channels", {}))) for k, f in found]
    compared, found = found, _sensor_like(problem, found)
    faults += found
    # units or a clock shared by every channel say why, over no relation found (a late record has none)
    clock = shared_clock(problem, found, "the model")
    refused = clock[1] if clock else refused
    common = reversed_record(problem, found)
    refused = common[1] if common else refused
    for k, e in enumerate(problem.experiments):
        units = [f for r, f in found if r == k and f.kind == "units"]
        if len(e.channels) > 1 and len(units) == len(e.channels) and \
                len({round(math.log(abs(f.value)), 1) for f in units}) == 1:
            refused = f"{_where(problem, k)}every channel reads {units[0].value:.4g}x the model: {units[0].detail}"
        elif predicted is not None:  # some channels' own checks may have found it, not every one's
            refused = record_units(problem, k, predicted[k]) or (None if clock else record_clock(
                problem, k, predicted[k])) or refused
    dropped = list(dict.fromkeys((r, f.channel) for r, f in faults if f.kind in SIGNAL_DROPS + COMPARISON_DROPS))
    if refused is None:
        for k, e in enumerate(problem.experiments):
            if e.channels and all((k, c) in dropped for c in e.channels):
                refused = f"{_where(problem, k)}no channel is left to fit: " + "; ".join(
                    f.detail for r, f in faults if r == k)
    notes = [why for why in (_unresolved_clock(problem, compared, found, k) for k in range(len(problem.experiments)))
             if why]
    if any(len(e.channels) - sum(1 for r, _ in dropped if r == k) == 1 for k, e in enumerate(problem.experiments)):
        notes.append("one response channel: no other channel to check it against (a gain cannot be told from "
                     "damping, a sign or a clock only from the model)")
    return Screening(faults, dropped, coherence, refused=refused, notes=notes,
                     simulations=model.simulations - runs_before)


def _unrelated_instead(f: Fault, related: dict[str, dict]) -> Fault:
    """A reversed or scaled channel (sign, gain) that no test relates to the input while another channel is: no
    response instead (incoherent). A reversed or scaled sensor's channel is still coherent with the input (the
    coherence does not see a sign or a gain); a channel that is not was read reversed by chance (another event's
    response correlates -0.62 with the model's prediction: a reviewer's)."""
    if f.kind not in ("sign", "gain") or _related(related, f.channel, True):
        return f
    others = [c for c in related if c != f.channel and _related(related, c, False)]
    if not others:
        return f
    reading = f"reversed, gain {f.value:.3g}" if f.kind == "sign" else f"{f.value:.3g}x the model"
    return Fault(f.channel, "incoherent", f"{f.channel} is no response to this ground motion: no test relates it to "
                 f"the input while {', '.join(others)} are (it reads {reading} against the model, which a reversed or "
                 "scaled sensor's response, still coherent with its input, would not): noise in its place, another "
                 "event's record, or a dead sensor at its noise floor", f.value)


def _related(related: dict[str, dict], channel: str, unknown: bool) -> bool:
    """Whether the relation tests before the fit (Screening.coherence's channels) relate `channel` to the input;
    `unknown` where they did not test it."""
    return bool(related.get(channel, {}).get("related", unknown))


#: every channel's amplitude within this factor of one unit factor (and of one another) is the record's units
RECORD_UNITS_TOLERANCE = math.log(1.3)


def record_units(problem: Problem, k: int, predicted: dict[str, np.ndarray]) -> str | None:
    """Why record `k` is refused where every channel (two or more) reads one unit factor (100, 9.81, ... :
    hysid.faults.UNIT_FACTORS) times the start's predicted amplitude (RMS), whatever their correlation with it; None
    elsewhere. A channel's own units check asks a correlation with the prediction too, which a start 20 % off does not
    keep over 10 s (0.12-0.38 on a reviewer's record in cm/s^2, whose refusal then blamed noise); no start within
    its prior of the truth is a hundred times off in amplitude on every floor at once."""
    from hysid.faults import UNIT_FACTORS, ratio_text
    e = problem.experiments[k]
    if len(e.channels) < 2:
        return None
    ratios = []
    for c in e.channels:
        m, p = e.measured[c], predicted[c]
        pp, mm = float(p @ p), float(m @ m)
        if not (pp > 0 and mm > 0):  # a dead channel or a model that does not move it: no factor to read
            return None
        ratios.append(math.sqrt(mm / pp))
    logs = np.log(ratios)
    factor = min(UNIT_FACTORS, key=lambda f: abs(float(np.median(logs)) - math.log(f)))
    if np.max(np.abs(logs - math.log(factor))) > RECORD_UNITS_TOLERANCE:
        return None
    got, expected = UNIT_FACTORS[factor]
    return (f"{_where(problem, k)}every channel reads {ratio_text(factor)} the start's predicted amplitude (RMS ratios "
            f"{min(ratios):.3g}-{max(ratios):.3g}): the floors in {got} where {expected} is expected, or the input "
            f"ag in the other units; convert the channels and send the record again")


def record_clock(problem: Problem, k: int, predicted: dict[str, np.ndarray]) -> str | None:
    """Why record `k` is refused where every channel (two or more) lags the start's prediction by one delay in the
    low band (hysid.faults.low_band_lags: below LOW_BAND of the lowest of the start's first natural frequency and the
    measured and predicted channels' dominant frequencies, where the floors follow the ground whatever the stiffness;
    a yielding isolator 20 % off read 0.18 s on every floor in the band of its frequency at rest, its secant one half
    of that), of at least LOW_CLOCK_LAG (LOW_CLOCK_PERIODS of the first period where that is longer), the lags within
    LOW_CLOCK_SPREAD of their median, the shift leaving at most LOW_CLOCK_MISFIT of lag 0's misfit and correlating at
    least LOW_CLOCK_CORRELATION there (the channels' medians: hysid.faults.shared_low_band_lag); None elsewhere. The
    whole band's clock check (comparison_faults) asks the prediction to be near exact, which a start 20 % off is not
    at resonance: a reviewer's record 0.5 s late on every channel was fitted to a local minimum and blamed on the
    start."""
    from hysid import faults
    e = problem.experiments[k]
    if len(e.channels) < 2:
        return None
    # below half the slowest of the start's first mode at rest and the channels' dominant frequencies (measured, which
    # a clock does not move, and predicted): a yielding structure's secant frequency, not its initial one
    period = first_period(problem)
    slowest = min([1 / period] + [faults.dominant_frequency(x, e.record.dt)
                                  for x in (*e.measured.values(), *predicted.values())])
    band = faults.LOW_BAND * slowest
    found = faults.shared_low_band_lag(e.measured, predicted, e.record.dt, band,
                                       max(faults.LOW_CLOCK_LAG, faults.LOW_CLOCK_PERIODS * period))
    return None if found is None else _where(problem, k) + faults.low_band_clock(found, band, "the start's prediction")


def first_period(problem: Problem) -> float:
    """The first natural period [s] of the start's linear model at rest."""
    from hysid.departures import natural_frequencies
    return float(2 * math.pi / natural_frequencies(problem.building)[0][0])


def _sensor_like(problem: Problem, found: list[tuple[int, Fault]]) -> list[tuple[int, Fault]]:
    """The comparison faults that a change of the structure cannot make: units, sign and exchanged channels always;
    a gain only where fewer than half the channels show one (a softer story changes every channel's amplitude); a
    clock on a minority of channels, or on all of them by more than half the first period or by one delay that
    makes the prediction exact on every channel (faults.CLOCK_EXACT): a record's clock (a change of the structure
    moves the phase by less, and unequally across its modes). The rest is the structure's, for the fit to find."""
    period = first_period(problem)
    out = []
    for k, e in enumerate(problem.experiments):
        mine = [f for r, f in found if r == k]
        n = len(e.channels)
        gains = [f for f in mine if f.kind == "gain"]
        clocks = [f for f in mine if f.kind == "clock"]
        shared_clock = n > 1 and len(clocks) == n and (
            min(abs(f.value) for f in clocks) > period / 2 or
            (all((f.match or 0.0) >= CLOCK_EXACT for f in clocks) and shared([f.value for f in clocks], e.record.dt)))
        for f in mine:
            if f.kind == "gain" and len(gains) > (n - 1) // 2:
                continue
            if f.kind == "clock" and not shared_clock and len(clocks) > (n - 1) // 2:
                continue
            out.append((k, f))
    return out


def _unresolved_clock(problem: Problem, compared: list[tuple[int, Fault]], kept: list[tuple[int, Fault]], k: int
                      ) -> str | None:
    """Where every channel of record `k` runs at one lag from the model's prediction (the start's, or a monitored
    structure's posterior's) that _sensor_like leaves to the fit (below half the first period, the prediction not
    exact there, or the lag drifting), what it may be: the structure unlike the model, or the ground channel's clock;
    None elsewhere."""
    lag = _every_channel_clock(problem, compared, k)
    if lag is None or any(r == k and f.kind == "clock" for r, f in kept):
        return None
    side, stiffer, ground = ("behind", "softer", "early") if lag > 0 else ("ahead of", "stiffer", "late")
    return (f"{_where(problem, k)}every channel runs {abs(lag):.3g} s {side} the model's prediction: the structure "
            f"{stiffer} than the model, or the ground channel ag {abs(lag):.3g} s {ground} against every floor (its "
            "data box's clock); where the fit does not explain the record, check ag's clock")


def predicted_channels(problem: Problem, values: np.ndarray, model: ResponseModel) -> list[dict[str, np.ndarray]]:
    """Every channel of every record of `problem` (also those left out of the fit) at the parameter values."""
    y = model.simulate(values)
    return [{c: y[k][:, j] for j, c in enumerate(e.channels)} for k, e in enumerate(problem.experiments)]


def outlier_channel(result: IdentificationResult) -> bool:
    """Whether some channel's unexplained share is far above the others' (more than OUTLIER x their median plus
    a percent): one channel the model misses while it fits the rest, the mark of a sensor's gain, sign or
    exchange that the fit gave a large noise level of its own (the residual of such a channel can be white)."""
    for k in {c.record for c in result.model_error.channels}:
        rest = sorted(1.0 - c.explained for c in result.model_error.channels if c.record == k)
        if len(rest) > 1 and rest[-1] > OUTLIER * float(np.median(rest[:-1])) + 0.01:
            return True
    return False


def suspects(problem: Problem, fit: Problem, result: IdentificationResult, coherence: list[dict] | None = None
             ) -> list[tuple[int, Fault]]:
    """Channels of the fit that disagree with it the way a sensor fault does (sign, exchange, gain, clock), and with
    the relation tests before the fit (`coherence`, Screening.coherence) those that are no response (incoherent)."""
    out = []
    for k, (e, y) in enumerate(zip(fit.experiments, result.fitted)):
        if len(e.channels) < 2:
            continue  # a single channel has nothing to be told apart from: the model's error or the sensor's
        pred = {c: y[:, j] for j, c in enumerate(e.channels)}
        related = (coherence[k].get("channels", {}) if coherence is not None and k < len(coherence) else {})
        found = [_unrelated_instead(f, related) for f in comparison_faults(e.measured, pred, e.record.dt, e.record.ag)
                 if f.kind in COMPARISON_DROPS]
        out += [(k, f) for f in found + incoherent_channels(e.measured, pred, e.record.ag, related,
                                                            {f.channel for f in found})]
    return out


def incoherent_channels(measured: dict[str, np.ndarray], fitted: dict[str, np.ndarray], ag: np.ndarray,
                        related: dict[str, dict], taken: set[str] = frozenset()) -> list[Fault]:
    """The channels that are no response to this ground motion: related to the input by no test before the fit
    (hysid.coherence), and explained by nothing of a fit (skill at most NO_SKILL: hardly better than no response or the
    ground's motion at its best gain) that explains the record's other channels, at least one of them related.
    Both are asked: a top floor of a yielding building can fail the relation tests, but the fit explains it; a fit
    that explains nothing of a channel may be the model's error, but not on a channel the input does not move
    (white noise in its place, another event's record, a dead sensor at its noise floor: a reviewer's three, each
    called converged with the channel unnamed)."""
    sk = skill(measured, fitted, ag)
    out = []
    for c in measured:
        if c in taken or _related(related, c, True) or sk[c] > NO_SKILL:
            continue
        others = [o for o in measured if o != c and o not in taken]
        linked = [o for o in others if _related(related, o, False)]
        if not others or not all(sk[o] > NO_SKILL for o in others) or not linked:
            continue
        share = 1.0 - float(np.sum((measured[c] - fitted[c]) ** 2)) / max(float(measured[c] @ measured[c]), 1e-300)
        out.append(Fault(c, "incoherent", f"{c} is no response to this ground motion: no test relates it to the input "
                         f"while {', '.join(linked)} are, and "
                         f"the fit explains nothing of it (skill {sk[c]:.2f}, {100 * share:.0f} % of its signal): "
                         "noise in its place, another event's record, or a dead sensor at its noise floor", sk[c]))
    return out


def shifted(problem: Problem) -> Problem:
    """The problem with each record's input circularly shifted by half its length: the null of an unrelated input."""
    out = []
    for e in problem.experiments:
        r = e.record
        ag = np.roll(r.ag, r.ag.size // 2)
        out.append(Experiment(GroundMotion(ag, r.dt, f"{r.name} (shifted)", r.t0), e.measured, e.noise))
    return replace(problem, experiments=out)


def null_threshold(p: int, alpha: float) -> float:
    """The 2 log likelihood ratio a fit of p parameters must exceed over its shifted-input null at level alpha."""
    from scipy.stats import chi2
    return float(chi2.ppf(1 - alpha, p))


def autocorrelation_overlap(x: np.ndarray, e: np.ndarray, lags: int | None = None) -> float:
    """Bartlett's factor 1 + 2 sum_k rho_x(k) rho_e(k) (lags 1 to a quarter of the record): how much more a chance
    fit of a series like `x` to one like `e` explains than between white series (Bartlett 1935; the effective
    degrees of freedom of Bretherton et al. 1999), at least 1. Narrowband series, a deck ringing at its frequency
    for a second, hold a few hundred independent samples in 6000."""
    n = x.size
    lags = n // 4 if lags is None else lags

    if lags < 1:
        return 1.0
    size = next_fast_len(2 * n, real=True)  # zero padding past 2n - 1: no wrap-around; 2 x 6001 is slow
    # both series' autocorrelations as the rows of one transform (a call per channel and step of a fit: the two
    # series' transforms cost mostly their calls)
    v = np.stack([x, e])
    v = v - v.mean(axis=1, keepdims=True)
    f = np.fft.rfft(v, size, axis=1)
    r = np.fft.irfft(f * np.conj(f), size, axis=1)[:, :lags + 1]
    rho = [row / row[0] if row[0] > 0 else np.zeros(lags + 1) for row in r]
    return max(1.0, float(1.0 + 2.0 * np.dot(rho[0][1:], rho[1][1:])))


def prior_part(problem: Problem, values: np.ndarray) -> float:
    """The prior's quadratic form in the objective at `values`: half the squared Mahalanobis distance from the prior's
    mean over the parameters it informs (0 without a prior)."""
    prior = problem.prior
    if prior is None:
        return 0.0
    d = np.asarray(values, float) - prior.mean
    return 0.5 * float(d @ prior.precision(np.ones(d.size)) @ d)


def data_cost(problem: Problem, result: IdentificationResult) -> float:
    """The data's part of a fit's objective: its cost less the prior's part at its values."""
    return float(result.cost) - prior_part(problem, result.values)


def effective_ratio(problem: Problem, result: IdentificationResult, other_problem: Problem,
                    other: IdentificationResult, difference: bool = False) -> tuple[float, float]:
    """How much better `result` (a fit of `problem`) explains the records than `other` (a fit of the same records'
    channels, posed by `other_problem` with its own prior or input): 2 log likelihood ratio of the objectives' data
    parts (data_cost), and the factor by which the records' samples outnumber their independent ones for it (the
    channels' autocorrelation_overlap of `result`'s response with its residual, weighted by each channel's share of
    the difference; with `difference`, of what `result` adds to `other`'s response: the direction its extra
    parameters fit, where `other` is a nested model's fit of the same data)."""
    lr = 2.0 * (data_cost(other_problem, other) - data_cost(problem, result))
    gains = []
    for k, e in enumerate(problem.experiments):
        sigma = result.noise_estimate[k] if k < len(result.noise_estimate) else {}
        for j, c in enumerate(e.channels):
            y = np.asarray(e.measured[c], float)
            own, theirs = y - result.fitted[k][:, j], y - other.fitted[k][:, j]
            var = float(sigma.get(c, 0.0)) ** 2 or float(np.mean(own ** 2)) or 1.0
            gains.append(max(0.0, float(theirs @ theirs - own @ own) / var))
    overlaps = channel_overlaps(problem, result, other if difference else None)
    factor = float(np.dot(gains, overlaps) / sum(gains)) if sum(gains) > 0 else 1.0
    return float(lr), factor


def null_test(fit: Problem, result: IdentificationResult, null: IdentificationResult, p: int, alpha: float) -> dict:
    """The fit against the same fit with the input shifted: 2 log likelihood ratio (the objectives' data parts,
    data_cost) against chi-square_p, in the records' effective samples: divided by the channels'
    autocorrelation_overlap of the fit's response with its residual (weighted by each channel's share of the
    difference), which is 1 where the residual is white and large where the data are a narrowband signal that no
    input drives (a phase-randomised deck record: 2 log LR 40.6 on 6000 samples, the factor 3.6)."""
    # the data's part of the objectives alone: whether the data are the input's response is no question for the
    # prior (a fit that went 11 prior std from it to explain 12 % of Ferndale's deck is still told by its data)
    lr, factor = effective_ratio(fit, result, fit, null)
    limit = null_threshold(p, alpha)
    statistic = lr / factor
    return {"statistic": float(statistic), "threshold": limit, "passed": bool(statistic > limit), "dof": int(p),
            "likelihood_ratio": float(lr), "overlap": factor, "data_cost": data_cost(fit, result),
            # what a nested model's test may be bounded by: the channels fitted and the null's values
            "channels": [list(e.channels) for e in fit.experiments],
            "null_values": dict(zip(fit.identify, map(float, null.values))),
            "explained": result.model_error.explained, "explained_null": null.model_error.explained}


def channel_overlaps(fit: Problem, result: IdentificationResult, other: IdentificationResult | None = None
                     ) -> list[float]:
    """Each channel's autocorrelation_overlap of the fit's response (less `other`'s, where given: what the fit adds
    to a nested model's) with its residual, record by record in the channels' order: null_test's factor is their
    mean weighted by each channel's share of the difference, so a likelihood ratio divided by the smallest is at
    least the statistic."""
    return [autocorrelation_overlap(result.fitted[k][:, j] - (other.fitted[k][:, j] if other is not None else 0.0),
                                    np.asarray(e.measured[c], float) - result.fitted[k][:, j])
            for k, e in enumerate(fit.experiments) for j, c in enumerate(e.channels)]


def fitted_channels(fit: Problem, result: IdentificationResult) -> list[dict[str, np.ndarray]]:
    """The fit's computed channels of every record, by name."""
    return [{c: y[:, j] for j, c in enumerate(e.channels)} for e, y in zip(fit.experiments, result.fitted)]


def skills(fit: Problem, result: IdentificationResult) -> list[dict[str, float]]:
    """Each record's per-channel skill of the fit."""
    return [skill(e.measured, f, e.record.ag) for e, f in zip(fit.experiments, fitted_channels(fit, result))]


def pooled_skill(fit: Problem, result: IdentificationResult) -> float:
    """The skill of the fit over every channel of every record together."""
    pairs = [v for e, f in zip(fit.experiments, fitted_channels(fit, result))
             for v in _misfits(e.measured, f, e.record.ag).values()]
    den = sum(base for _, base in pairs)
    return 1.0 - sum(ssr for ssr, _ in pairs) / den if den > 0 else 0.0


def rigid_channel(fit: Problem, result: IdentificationResult) -> tuple[str, float]:
    """The channel where the ground's motion at its best gain beats the fit by most (skill's rigid-body prediction),
    named with its record where there are several, and that gain."""
    best, found = -math.inf, ("", 0.0)
    for k, (e, f) in enumerate(zip(fit.experiments, fitted_channels(fit, result))):
        ag = np.asarray(e.record.ag, float)
        for c, (ssr, _) in _misfits(e.measured, f, ag).items():
            rigid, gain = _rigid_body(np.asarray(e.measured[c], float), ag)
            if ssr - rigid > best:
                best, found = ssr - rigid, (f"record {k + 1} {c}" if len(fit.experiments) > 1 else c, gain)
    return found


def refused_result(problem: Problem, screen: Screening, simulations: int, wall_time: float) -> IdentificationResult:
    """The result of data refused before (or instead of) a fit: the start's values with the prior's std, status
    INCONSISTENT, the reason."""
    from hysid.result import FitTest, IdentificationResult, ModelError, Status, Stop, Termination
    names = problem.identify
    x0 = problem.initial_values()
    p = len(names)
    if problem.prior is not None:
        cov = problem.prior.cov.copy()
        std = np.sqrt(np.diag(cov))
    else:
        cov = np.full((p, p), np.nan)
        np.fill_diagonal(cov, np.inf)
        std = np.full(p, np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(std, std)
    return IdentificationResult(
        names=list(names), values=x0, initial=x0, std=std, correlation=corr, covariance=cov, prior_std=std,
        data_share=np.zeros(p), singular_values=np.zeros(0), undetermined=[], prior_dominated=list(names),
        status=Status.INCONSISTENT, termination=Termination(Stop.REFUSED, {"why": screen.refused}), iterations=0,
        simulations=simulations, wall_time=wall_time, cost=math.nan, chi2=math.nan,
        channels=[e.channels for e in problem.experiments], noise_estimate=[{} for _ in problem.experiments],
        fit_test=FitTest("data checks", math.nan, math.nan, False, 0.0), model_error=ModelError(False, [], "refused",
                                                                                                 screen.refused or ""),
        restarts=0, fitted=[], history=[], bounds=[problem.bounds[n] for n in names], screening=screen)
