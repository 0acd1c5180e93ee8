"""The weights of several supports' ground accelerations: a structure driven at its bent and its abutments takes
ag = sum_s w_s a_s (sum_s w_s = 1, so that supports moving together move it with them), the mean being the
equal-weight case; the weights are fitted to one or more records, each with its own linear shear model.

The fit is the closed-form linear response of hysid.start (no FMU): for given stories the response is linear in
the weights, so they are solved for (variable projection, Golub & Pereyra 1973, with Kaufman's Jacobian) while
scipy's least squares searches each record's log k and log c (every channel weighted by 1 / its RMS, as the data
start's fit). Each record keeps its own stiffness and damping (a weak and a strong event soften differently):
the weights alone are shared. Their standard errors are Gauss-Newton's with the residual taken as white, a lower
bound; with several records each is also fitted alone, and the spread of those weights says whether the records
agree on them (`heterogeneous`: on Painter Street they do not, by 0.05-0.1 against standard errors of 0.004, and
weights learnt from five events explained the sixth no better than the mean: `bench/supports.py`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from hysid.building import Masses
from hysid.covariates import dersimonian_laird
from hysid.leastsq import least_squares
from hysid.records import GroundMotion, RecordError
from hysid.start import MAX_EVALUATIONS, linear_response, linear_start
from hysid.station import OUTPUT_NAME, output_level, weighted_input

#: the joint fit's effort: at most this many evaluations per record fitted
EVALUATIONS_PER_RECORD = MAX_EVALUATIONS
#: the records disagree on the weights where Cochran's Q of a support's weight has a p-value below this
HETEROGENEITY_P = 1e-3
#: two supports whose accelerations correlate beyond this cannot be told apart (a channel listed twice)
COLLINEAR = 1 - 1e-9


class SupportsError(RecordError):
    """Input that the support weights cannot be fitted from; the message names the problem."""


@dataclass(frozen=True)
class SupportRecord:
    """One record of a structure driven at several supports: each support's ground acceleration (m/s2, the
    same length and interval) and the measured absolute accelerations a[i]."""

    supports: list[np.ndarray]
    dt: float
    measured: dict[str, np.ndarray]
    name: str = ""


@dataclass(frozen=True)
class SupportWeights:
    """Fitted weights of the supports (summing to 1), their standard errors, and what they explain."""

    weights: np.ndarray
    std: np.ndarray           # Gauss-Newton, residual taken as white (a lower bound)
    explained: float          # share of the records' signal (channels weighted alike) with these weights
    explained_mean: float     # the same with the supports' mean (each record's own stories refitted)
    records: list[str]
    stories: list[dict]       # each record's fitted linear stories {"k": [...], "c": [...]}
    own: list[np.ndarray]     # several records: each one's weights fitted alone
    between_std: np.ndarray   # several records: the sample std of their own weights (NaN for one record)
    own_std: list[np.ndarray] = field(default_factory=list)  # each record's own weights' standard errors

    @property
    def heterogeneous(self) -> bool:
        """The records' own weights disagree beyond their own standard errors (Cochran's Q of some support's weight
        above chi-square_(records - 1) at 1 - HETEROGENEITY_P): the weights are not the structure's alone, and
        `between_std` is their honest spread."""
        if len(self.own) < 2 or len(self.own_std) != len(self.own):
            return False
        w, sd = np.array(self.own), np.maximum(np.array(self.own_std), 1e-12)
        k = len(self.own)
        q = [dersimonian_laird(w[:, s], sd[:, s] ** 2)[0] + (k - 1) for s in range(w.shape[1])]
        return bool(np.any(np.array(q) > chi2.ppf(1 - HETEROGENEITY_P, k - 1)))

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {"weights": self.weights.tolist(), "std": self.std.tolist(), "explained": self.explained,
                "explained_mean": self.explained_mean, "records": list(self.records), "stories": self.stories,
                "own": [w.tolist() for w in self.own], "between_std": [None if not np.isfinite(x) else float(x)
                                                                        for x in self.between_std],
                "heterogeneous": self.heterogeneous}


def _check(records: Sequence[SupportRecord]) -> int:
    """The number of supports, or SupportsError naming what is wrong."""
    if not records:
        raise SupportsError("no record to fit the supports' weights from")
    count = {len(r.supports) for r in records}
    if len(count) > 1:
        raise SupportsError(f"the records have different numbers of supports ({sorted(count)}): give each the same")
    n = count.pop()
    if n < 2:
        raise SupportsError(f"{n} support: weights are for a structure driven at several supports (ag = [3, 17, 20])")
    for r in records:
        sizes = {np.asarray(a).size for a in r.supports} | {np.asarray(v).size for v in r.measured.values()}
        if len(sizes) > 1:
            raise SupportsError(f"record {r.name or '?'}: the supports and channels differ in length {sorted(sizes)}")
        if not r.measured:
            raise SupportsError(f"record {r.name or '?'}: the weights are fitted to absolute accelerations a[i], got "
                                "none")
        for k, a in enumerate(r.supports):
            if not np.all(np.isfinite(a)) or np.ptp(a) == 0:
                raise SupportsError(f"record {r.name or '?'}: support {k + 1} is constant or not finite")
        for c, v in r.measured.items():
            if not OUTPUT_NAME.match(c):
                raise SupportsError(f"record {r.name or '?'}: {c!r} is not a level's acceleration a[i], i = 1, 2, ... "
                                    "(the weights are fitted to absolute accelerations)")
            if not np.all(np.isfinite(v)) or np.ptp(v) == 0:
                raise SupportsError(f"record {r.name or '?'}: channel {c} is constant or not finite")
        corr = np.corrcoef(np.array([np.asarray(a, float) for a in r.supports]))
        for i in range(n):
            for j in range(i + 1, n):
                if abs(corr[i, j]) > COLLINEAR:
                    raise SupportsError(f"record {r.name or '?'}: supports {i + 1} and {j + 1} move as one "
                                        f"(correlation {corr[i, j]:.9f}): their weights cannot be told apart (a "
                                        "channel listed twice?)")
    return n


def fit_weights(masses: Masses, records: Sequence[SupportRecord], weights: Sequence[float] | None = None,
                starts: Sequence[np.ndarray] | None = None) -> SupportWeights:
    """The supports' weights that, with each record's own linear shear model, best reproduce the records; with
    `weights` given, those held (each record's stories still fitted): what they explain elsewhere. `starts`: each
    record's log k, log c to start from (default: the data start's linear stories under the supports' mean)."""
    n_supports = _check(records)
    for r in records:
        top = max(output_level(c) for c in r.measured)
        if top > masses.levels:
            raise SupportsError(f"record {r.name or '?'}: channel a[{top}] is above the building's {masses.levels} "
                                "levels")
    starts = _starts(masses, records, n_supports) if starts is None else [np.asarray(q, float) for q in starts]
    held = None if weights is None else np.asarray(weights, float)
    if held is not None and (held.size != n_supports or not np.all(np.isfinite(held)) or abs(held.sum() - 1) > 1e-6):
        raise SupportsError(f"weights {held.tolist()}: one per support ({n_supports}), summing to 1")
    w_all, std, explained, stories = _fitted(masses, records, held, starts)
    mean = np.full(n_supports, 1.0 / n_supports)
    mean_explained = explained if held is not None and np.allclose(held, mean) else \
        _fitted(masses, records, mean, starts)[2]
    # each record alone, for whether they agree (its own fit's share explained with the mean is not needed)
    alone = [_fitted(masses, [r], None, [q]) for r, q in zip(records, starts)] \
        if held is None and len(records) > 1 else []
    own = [a[0] for a in alone] or [w_all]
    between = np.std(own, axis=0, ddof=1) if len(own) > 1 else np.full(n_supports, np.nan)
    return SupportWeights(w_all, std, explained, mean_explained, [r.name for r in records], stories, own, between,
                          [a[1] for a in alone] or [std])


def _starts(masses: Masses, records: Sequence[SupportRecord], n_supports: int) -> list[np.ndarray]:
    """Each record's log k, log c to start from: the data start's linear stories under the supports' mean."""
    out = []
    for r in records:
        mean = GroundMotion(weighted_input(r.supports, np.full(n_supports, 1.0 / n_supports)), r.dt)
        b = linear_start(masses, [mean], [r.measured]).linear
        out.append(np.log(np.r_[b.k, b.c]))
    return out


def _fitted(masses: Masses, records: Sequence[SupportRecord], held: np.ndarray | None, starts: Sequence[np.ndarray]
            ) -> tuple[np.ndarray, np.ndarray, float, list[dict]]:
    """The joint fit of records fit_weights checked: the weights (`held`, or fitted), their standard errors (0 where
    held), the share explained, each record's stories."""
    n_supports = len(records[0].supports)
    m = np.asarray(masses.m, float)
    n = m.size
    data = []
    for r in records:
        levels = [output_level(c) - 1 for c in r.measured]
        y = np.column_stack([r.measured[c] for c in r.measured])
        w = 1.0 / np.sqrt(np.mean(y ** 2, axis=0))
        data.append((r, levels, (y * w).ravel(), w))
    total = float(sum(np.sum(d[2] ** 2) for d in data))
    q0 = np.concatenate(starts)

    def responses(q: np.ndarray) -> list[tuple[list[np.ndarray], list[np.ndarray]]]:
        # each record's weighted response to each support alone and its Jacobian in that record's log k, log c
        out = []
        for j, (r, levels, _, w) in enumerate(data):
            k, c = np.exp(q[2 * n * j:2 * n * j + n]), np.exp(q[2 * n * j + n:2 * n * (j + 1)])
            ys, js = [], []
            for a in r.supports:
                yr, jr = linear_response(m, k, c, GroundMotion(a, r.dt), jacobian=True)
                ys.append((yr[:, levels] * w).ravel())
                js.append((jr[:, levels, :] * w[None, :, None]).reshape(-1, 2 * n))
            out.append((ys, js))
        return out

    def solve(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Residual, Kaufman's Jacobian in q, the weights, the basis in the free weights, and the Jacobian in q
        with the weights held (for their covariance)."""
        parts = responses(q)
        # sum_s w_s Y_s = Y_1 + sum_{s>1} w_s (Y_s - Y_1): the free weights are w_2.., w_1 = 1 - their sum
        basis = np.concatenate([np.column_stack([ys[s] - ys[0] for s in range(1, n_supports)])
                                for ys, _ in parts])
        rhs = np.concatenate([d[2] - ys[0] for d, (ys, _) in zip(data, parts)])
        free = held[1:] if held is not None else np.linalg.lstsq(basis, rhs, rcond=None)[0]
        w_all = held.copy() if held is not None else np.r_[1 - free.sum(), free]
        res = rhs - basis @ free
        rows = [sum(wt * js[s] for s, wt in enumerate(w_all)) for _, js in parts]
        jac = np.zeros((res.size, q.size))
        row = 0
        for j, block in enumerate(rows):
            jac[row:row + block.shape[0], 2 * n * j:2 * n * (j + 1)] = -block
            row += block.shape[0]
        raw = jac.copy()
        if held is None:
            qb, _ = np.linalg.qr(basis)
            jac -= qb @ (qb.T @ jac)   # projected off the weights' basis (variable projection)
        return res, jac, w_all, basis, raw

    fit, (res, _, w_all, basis, raw) = least_squares(solve, q0, (q0 - 14, q0 + 7),
                                                     EVALUATIONS_PER_RECORD * len(records))
    explained = 1.0 - float(res @ res) / total
    std = np.zeros(n_supports)
    if held is None:
        # the full Jacobian (stories and free weights) for the weights' Gauss-Newton covariance
        full = np.column_stack([raw, -basis])
        dof = max(res.size - full.shape[1], 1)
        cov = float(res @ res) / dof * np.linalg.pinv(full.T @ full, rcond=1e-12)
        free_cov = cov[q0.size:, q0.size:]
        ones = np.ones(n_supports - 1)
        std = np.sqrt(np.clip(np.r_[ones @ free_cov @ ones, np.diag(free_cov)], 0, None))
    stories = [{"k": np.exp(fit.x[2 * n * j:2 * n * j + n]).tolist(),
                "c": np.exp(fit.x[2 * n * j + n:2 * n * (j + 1)]).tolist()} for j in range(len(records))]
    return w_all, std, explained, stories


#: the least number of records the weights' amplitude dependence is fitted from (an intercept and a slope)
AMPLITUDE_RECORDS = 3


@dataclass(frozen=True)
class AmplitudeWeights:
    """The supports' weights as each record's own, and their straight line in the log of the record's peak input
    (the supports' mean's peak |ag|): the weights of a record of another amplitude, which the supports' stiffness
    shares follow where their soil softens with the shaking (a linear multi-support model's weights are its
    supports' stiffness shares: docs/real-records.md)."""

    records: list[str]
    pga: np.ndarray           # [m/s2] each record's peak of the supports' mean
    own: np.ndarray           # (records, supports) each record's weights fitted alone
    reference: float          # the records' mean log PGA (ln m/s2): the intercept's amplitude
    intercept: np.ndarray     # (supports,) the weights at the reference amplitude
    slope: np.ndarray         # (supports,) their change per e-fold of PGA (the slopes sum to 0)

    def at(self, pga: float) -> np.ndarray:
        """The weights of a record whose supports' mean peaks at `pga` [m/s2] (they sum to 1)."""
        if not (np.isfinite(pga) and pga > 0):
            raise SupportsError(f"the peak input must be a positive acceleration in m/s2, not {pga!r}")
        return self.intercept + self.slope * (math.log(pga) - self.reference)

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {"records": list(self.records), "pga": self.pga.tolist(), "own": self.own.tolist(),
                "reference_log_pga": self.reference, "intercept": self.intercept.tolist(),
                "slope": self.slope.tolist()}


def peak_input(record: SupportRecord) -> float:
    """The peak |ag| [m/s2] of the supports' mean: the record's amplitude, whatever the weights."""
    return float(np.max(np.abs(np.mean([np.asarray(a, float) for a in record.supports], axis=0))))


def amplitude_weights(masses: Masses, records: Sequence[SupportRecord], own: Sequence[np.ndarray] | None = None
                      ) -> AmplitudeWeights:
    """Each record's own weights (`own`, as fit_weights found them for these records, or fitted here) and their
    least-squares line in log PGA (each weight alike: the predictions sum to 1, as every record's weights do); at
    least AMPLITUDE_RECORDS records, of different amplitudes."""
    if len(records) < AMPLITUDE_RECORDS:
        raise SupportsError(f"{len(records)} record(s): the weights' dependence on the amplitude needs at least "
                            f"{AMPLITUDE_RECORDS}")
    _check(records)
    pga = np.array([peak_input(r) for r in records])
    x = np.log(pga)
    if np.ptp(x) < 1e-6:
        raise SupportsError("the records share one amplitude: no dependence on it can be fitted")
    if own is not None and len(own) != len(records):
        raise SupportsError(f"{len(own)} records' own weights for {len(records)} records")
    own = np.array([fit_weights(masses, [r]).weights for r in records] if own is None else own, float)
    reference = float(x.mean())
    design = np.column_stack([np.ones_like(x), x - reference])
    coef = np.linalg.lstsq(design, own, rcond=None)[0]
    return AmplitudeWeights([r.name for r in records], pga, own, reference, coef[0], coef[1])


def station_lines(channels: Sequence[int], weights: SupportWeights | np.ndarray) -> str:
    """The station file's `ag` line with the fitted (or given) weights."""
    values = weights.weights if isinstance(weights, SupportWeights) else np.asarray(weights, float)
    if len(channels) != values.size:
        raise SupportsError(f"{len(channels)} channels for {values.size} weights")
    # rounded to 4 decimals, the last support takes the rest so that they sum to 1 exactly as written
    w = [round(float(x), 4) for x in values[:-1]]
    w.append(round(1.0 - sum(w), 4))
    entries = ", ".join(f"{{ channel = {c}, weight = {x:g} }}" for c, x in zip(channels, w))
    return f"ag = [{entries}]"


__all__ = ["AmplitudeWeights", "SupportRecord", "SupportWeights", "SupportsError", "amplitude_weights", "fit_weights",
           "peak_input", "station_lines", "weighted_input"]
