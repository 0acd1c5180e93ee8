"""Starting values drawn from the records for a building given by its masses alone: the linear shear model that
reproduces the records' modes and frequency response, the hysteresis from how the first frequency falls with the
amplitude, the prior that such a start allows, and the fit from there (linear first, then the hysteresis).

The linear shear model's response has a closed form: the modes of its state equations, each a first-order
recursion exact for a ground acceleration linear between samples (scipy's lfilter), a conjugate pair by one of its
two: no FMU, 0.3-0.9 ms for 20 s of 1-8 levels (the FMU's cubic input differs from it by about 0.3 % of the
response), and its derivatives in log k and log c in closed form beside it (2.8 ms for 5 levels), so that the
least-squares fit needs no difference quotients. With every level measured,
the stiffnesses that reproduce an identified mode solve (K - w^2 M) phi = 0, linear in k (non-negative least
squares), and the modal
damping 2 zeta w phi^T M phi = phi^T C phi is linear in c; with levels unmeasured they are not unique (the low modes
fix the series flexibility between measured levels), so the closed form is fitted to the records themselves
(scipy's least squares in log k, log c) from a uniform building of the first mode's frequency and damping; what the
records leave undetermined is named.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy import optimize
from scipy.linalg import expm

from hysid.blas import single_threaded
from hysid.building import Building, Masses
from hysid.departures import natural_frequencies, story_assembly
from hysid.faults import Fault
from hysid.leastsq import least_squares
from hysid.modal import ModalEstimate, identify_modes, mode_responses
from hysid.problem import Prior, Problem, ProblemError
from hysid.records import GroundMotion
from hysid.station import OUTPUT_NAME, output_level

#: a parameter whose relative standard error in the closed-form fit exceeds this is named undetermined by the records
UNDETERMINED_RSE = 0.25
#: the first frequency "moves" with the amplitude when the strong windows' falls below the weak windows' by this
#: share (and by three of its standard errors): below it the start is linear
FREQUENCY_DROP = 0.05
#: the data start's prior on the Bouc-Wen shape (absolute, centred on generic values, never on the record's fit):
#: alpha, the post-yield ratio, anywhere in (0, 1); n from a sharp (1) to a smooth (4) yield. k, c, beta and gamma,
#: which set the structure's own scales, get none
DATA_PRIOR = {"alpha": (0.5, 0.3), "n": (2.0, 1.0)}
#: an isolator stiffer than this many times the linear fit's to give the weak windows' frequency: no knee is read
ISOLATOR_REACH = 100.0
#: the closed-form fit's effort: at most this many evaluations of its residual and Jacobian (2.8 ms for 5 levels, 20 s)
MAX_EVALUATIONS = 25
#: the data start's lower bound of beta, as a share of the start's beta (= gamma)
BETA_FLOOR = 0.1
#: the exponent of the hysteretic start (the paper's): the yield displacement then fixes beta = gamma
START_N = 2.0
#: the exponent of the second Bouc-Wen candidate (the law's bound, DATA_PRIOR's sharp end), tried from the first
#: fit at its yield displacement and shape where that fit ran into the beta floor
SHARP_N = 1.0
#: the second candidate's lower bound of beta, as a share of its start's beta (BETA_FLOOR's for the first)
SHARP_BETA_FLOOR = 0.0
#: the iteration limit of the fits from the records' start (unless the caller gives one): a generic Bouc-Wen story
#: (alpha 0.5, the yield at a third of the peak drift) is further from its fit than a user's design values are
#: (Ferndale 2022 at Painter Street: 56 iterations to a fit explaining 55 %, where the limit of 50 left the linear
#: fit's 32 %)
DATA_ITERATIONS = 100
#: the largest change of a scaled parameter in one iteration of the Bouc-Wen fits from there (Options.max_step,
#: relative to max(|theta|, 1): 9 lets a value grow tenfold): the closed form leaves the damping of stories between
#: unmeasured floors at ~0 where the truth is 1000 times more (an 8-level building measured at 4 floors: c[4] 0.53
#: N s/m for 1040), and a growth capped at doubling took 44 iterations and 155 FMU runs (13 and 50 at 9, the same
#: minimum; Painter Street's six events a median of 434 runs against 415: docs/performance.md)
DATA_MAX_STEP = 9.0
#: the Bouc-Wen story wins over the linear one where its fit explains more at this level: 2 log likelihood ratio of
#: the two fits' data parts, in the effective samples of the direction the Bouc-Wen story adds (hysteresis_test),
#: beyond chi-square on its parameters' excess (alpha, beta, gamma); else its gain is what any three more parameters
#: buy on a coloured residual (Rio Dell 2014: 0.4 % of the deck for beta 1e8 and gamma -1.8e8)
HYSTERESIS_ALPHA = 0.01
#: the hysteresis test is made against the linear closed form's response, without the linear FMU fit, where it passes
#: by this many times its threshold (the paper's building from the masses: the linear fit cost 89-105 FMU runs more)
CLOSED_FORM_MARGIN = 10.0
#: modal superposition where the state matrix's eigenvectors are conditioned better than this; else the exact
#: first-order-hold discretization (a story at critical damping has a repeated eigenvalue and no eigenvector basis)
MODAL_CONDITION = 1e8
#: the same for the Jacobian in closed form (its error grows as the eigenvalues' gap shrinks: 5e-3 of a column at
#: 1 - 1e-7 of critical damping); beyond it, central differences of the discretization
JACOBIAN_CONDITION = 1e3
#: the stiffest and most damped story the records can tell from a rigid one: its own frequency sqrt(k / m) (the
#: lightest level's mass) at most this many times the records' Nyquist frequency, its damping at most critical there.
#: Beyond it the fit only stiffens the FMU's explicit steps (c[2] 2.7e9 N s/m on 500 kg: 7.9e6 steps of a 4 s run)
NYQUIST_REACH = 2.0


@dataclass(frozen=True)
class DataStart:
    """The start drawn from the records: the linear model, the hysteretic one where the frequency moves, how each
    was found, and what the records leave open."""

    linear: Building
    hysteretic: Building | None
    method: str  # "modes" (every level measured) or "frequency response" (the closed form fitted)
    explained: float  # the share of the measured signal the linear closed form explains (pooled)
    undetermined: list[str]
    notes: list[str]
    modal: list[ModalEstimate]  # per record
    knee: dict | None = None  # the hysteresis from the windows: k weak, secant points, alpha, yield

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {"source": "data", "method": self.method, "explained": self.explained,
                "linear": self.linear.to_dict(), "hysteretic": None if self.hysteretic is None else
                self.hysteretic.to_dict(), "undetermined": self.undetermined, "notes": self.notes,
                "knee": self.knee, "modal": [m.to_dict() for m in self.modal]}


# ---------------------------------------------------------------------------------------------- the closed form
def _state(m: np.ndarray, k: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The linear shear building's state matrix [[0, I], [-M^-1 K, -M^-1 C]] and the rows that give the absolute
    level accelerations from the state."""
    n = m.size
    minv = 1.0 / m
    out_rows = np.hstack([-minv[:, None] * story_assembly(k), -minv[:, None] * story_assembly(c)])
    return np.vstack([np.hstack([np.zeros((n, n)), np.eye(n)]), out_rows]), out_rows


def _modes(m: np.ndarray, k: np.ndarray, c: np.ndarray, limit: float):
    """The state matrix's modes of the linear shear building: its eigenvalues, right and left vectors, each mode's
    input and each mode at each level's absolute acceleration (levels, modes); None where the eigenvectors'
    condition number passes `limit` (a story near critical damping: a repeated eigenvalue)."""
    n = m.size
    a, out_rows = _state(m, k, c)
    lam, vec = np.linalg.eig(a)
    if not np.linalg.cond(vec) < limit:
        return None
    inv = np.linalg.inv(vec)
    b = inv @ np.r_[np.zeros(n), -np.ones(n)]  # the input on each mode
    out = out_rows @ vec  # each mode at each level
    return lam, vec, inv, b, out


def _held_response(m: np.ndarray, k: np.ndarray, c: np.ndarray, record: GroundMotion) -> np.ndarray:
    """The same response by the state equations' exact first-order-hold discretization (one matrix exponential of
    the augmented matrix, then the recursion): where modal superposition cannot serve."""
    n = m.size
    a, out_rows = _state(m, k, c)
    h, u = record.dt, np.asarray(record.ag, float)
    s = 2 * n
    aug = np.zeros((s + 2, s + 2))
    aug[:s, :s] = a * h
    aug[:s, s] = np.r_[np.zeros(n), -np.ones(n)] * h
    aug[s, s + 1] = 1.0
    e = expm(aug)
    phi, g0, g1 = e[:s, :s], e[:s, s], e[:s, s + 1]   # x+ = phi x + g0 u + g1 (u+ - u)
    x = np.zeros(s)
    y = np.zeros((u.size, n))
    for j in range(1, u.size):
        x = phi @ x + g0 * u[j - 1] + g1 * (u[j] - u[j - 1])
        y[j] = out_rows @ x
    return y


def _held(m: np.ndarray, k: np.ndarray, c: np.ndarray, record: GroundMotion, jacobian: bool):
    """linear_response where modal superposition cannot serve: _held_response, its Jacobian by central differences
    in log k, log c."""
    y = _held_response(m, k, c, record)
    if not jacobian:
        return y
    n, step = m.size, 1e-6
    q = np.log(np.r_[k, c])
    jac = np.zeros(y.shape + (2 * n,))
    for j in range(2 * n):
        up, down = q.copy(), q.copy()
        up[j] += step
        down[j] -= step
        jac[:, :, j] = (_held_response(m, np.exp(up[:n]), np.exp(up[n:]), record)
                        - _held_response(m, np.exp(down[:n]), np.exp(down[n:]), record)) / (2 * step)
    return y, jac


def linear_response(m: np.ndarray, k: np.ndarray, c: np.ndarray, record: GroundMotion, jacobian: bool = False):
    """The linear shear building's absolute level accelerations under `record` (samples, levels), at rest at its
    first sample: the closed form by modal superposition of the state equations, exact for a ground acceleration
    linear between samples (a first-order hold), each complex mode one first-order recursion (scipy's lfilter), a
    conjugate pair by one of its two. With `jacobian`, also their derivatives in log k and log c (samples, levels,
    2 levels): the eigenvalues' and residues' derivatives in closed form (distinct eigenvalues), each mode's
    derivative in its eigenvalue by its recursion differentiated."""
    n = m.size
    # the eigenvectors' derivatives divide by the eigenvalues' gaps, squared in effect: the Jacobian wants them wider
    modes = _modes(m, k, c, JACOBIAN_CONDITION if jacobian else MODAL_CONDITION)
    if modes is None:
        return _held(m, k, c, record, jacobian)
    lam, vec, inv, b, out = modes
    keep = lam.imag >= 0
    weight = np.where(lam.imag > 0, 2.0, 1.0)[keep]  # a conjugate pair's sum is twice either's real part
    residue = out * b  # (levels, modes)
    q, dq = mode_responses(lam[keep], record.dt, np.asarray(record.ag, float), jacobian)
    y = np.real(q @ (weight * residue[:, keep]).T)
    if not jacobian:
        return y
    minv = 1.0 / m
    rows = np.zeros((2 * n, n, 2 * n))  # d(out_rows)/d(log k_i), d(out_rows)/d(log c_i)
    for i in range(n):
        unit = np.zeros(n)
        unit[i] = 1.0
        s = -minv[:, None] * story_assembly(unit)
        rows[i, :, :n] = k[i] * s
        rows[n + i, :, n:] = c[i] * s
    p = rows @ vec  # (params, levels, modes)
    g = inv[:, n:] @ p  # the state matrix's derivative in the modal coordinates (params, modes, modes)
    dlam = np.diagonal(g, axis1=1, axis2=2)
    gap = lam[None, :] - lam[:, None]
    np.fill_diagonal(gap, np.inf)
    f = g / gap  # the right vectors' derivative: d vec = vec f
    dout = p + out @ f
    db = -(f @ b)
    dres = dout * b + out * db[:, None, :]  # (params, levels, modes)
    nm = int(keep.sum())
    direct = (weight * dres[:, :, keep]).reshape(-1, nm).T  # (modes, params x levels)
    through = (weight * residue[:, keep] * dlam[:, None, keep]).reshape(-1, nm).T
    jac = np.real(q @ direct + dq @ through).reshape(q.shape[0], 2 * n, n)
    return y, jac.transpose(0, 2, 1)


# ---------------------------------------------------------------------------------------------- from the modes
def from_modes(m: np.ndarray, modes: list[tuple[float, float, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """k and c of a shear building whose every level is measured, from identified modes (frequency [Hz], damping
    ratio, real shape at the levels 1..N): (K - w^2 M) phi = 0 and 2 zeta w phi^T M phi = phi^T C phi, each linear in
    the story values, by non-negative least squares over the modes."""
    n = m.size
    rows_k, rhs_k, rows_c, rhs_c = [], [], [], []
    for f, zeta, phi in modes:
        w = 2 * np.pi * f
        drift = phi - np.r_[0.0, phi[:-1]]  # story i's drift, level i over level i-1
        a = np.zeros((n, n))
        for i in range(n):
            a[i, i] += drift[i]
            if i + 1 < n:
                a[i, i + 1] -= drift[i + 1]
        scale = 1.0 / (w * w * np.max(np.abs(m * phi)))
        rows_k.append(a * scale)
        rhs_k.append(w * w * m * phi * scale)
        rows_c.append(drift ** 2 / float(phi @ (m * phi)))
        rhs_c.append(2 * zeta * w)
    k = optimize.nnls(np.vstack(rows_k), np.concatenate(rhs_k))[0]
    c = optimize.nnls(np.vstack(rows_c), np.asarray(rhs_c))[0]
    return k, c


def uniform(m: np.ndarray, frequency: float, damping: float) -> tuple[np.ndarray, np.ndarray]:
    """Equal stories whose first mode has `frequency` [Hz], stiffness-proportional damping of ratio `damping` there."""
    k = np.full(m.size, (frequency / _first_frequency(m, np.ones_like(m))) ** 2)
    return k, 2 * damping / (2 * np.pi * frequency) * k


def resolvable(m: np.ndarray, records: Sequence[GroundMotion]) -> tuple[float, float]:
    """The largest story stiffness and damping the records resolve (NYQUIST_REACH)."""
    w = NYQUIST_REACH * math.pi / min(float(r.dt) for r in records)
    light = float(np.min(m))
    return light * w * w, 2.0 * light * w


# ---------------------------------------------------------------------------------------------- the linear start
def _levels_of(channels: Sequence[str]) -> list[int]:
    return [output_level(c) - 1 for c in channels]


def linear_start(masses: Masses, records: Sequence[GroundMotion], measured: Sequence[dict[str, np.ndarray]],
                 modal: Sequence[ModalEstimate | None] | None = None) -> DataStart:
    """The linear shear model that reproduces the records: from the modes where every level is measured, then the
    closed-form response fitted to the records (acceleration channels a[i] only)."""
    m = np.asarray(masses.m, float)
    n = m.size
    for meas in measured:
        if not meas or any(not OUTPUT_NAME.match(c) for c in meas):
            raise ProblemError("a start from the records (a building file of masses alone) needs measured absolute "
                               f"accelerations a[i] only, got {sorted(meas)}")
    # the modes as given (identify_from_data's, their channels checked: checked_modes), else of every channel given
    # (the fits' data checks, hysid.screening, judge the channels)
    given = list(modal) if modal is not None else [None] * len(records)
    modal = [est if est is not None else identify_modes(r.ag, meas, r.dt, check_channels=False)
             for est, r, meas in zip(given, records, measured)]
    notes: list[str] = [f"record {k + 1}: {note}" if len(modal) > 1 else note for k, est in enumerate(modal)
                        for note in est.notes]
    first = modal[0].modes[0] if modal[0].modes else None
    zeta1 = min(max(first.damping, 0.005), 0.3) if first is not None else math.nan
    if first is None:
        # no stable mode (a record that a linear one-input model fits poorly): the uniform building whose closed form
        # explains the records best over a grid of first frequencies and dampings
        f, zeta = _grid(m, records, measured)
        notes.append(f"no stable mode: the start is the uniform building whose closed form explains the records best "
                     f"on a grid ({f:.3g} Hz, {100 * zeta:.2g} % damping)")
        k0, c0 = uniform(m, f, zeta)
    else:
        k0, c0 = uniform(m, first.frequency, zeta1)
    method = "frequency response"
    channels0 = list(measured[0])
    if first is not None and sorted(_levels_of(channels0)) == list(range(n)) and \
            all(f"a[{i + 1}]" in modal[0].channels for i in range(n)):
        shapes = [(md.frequency, md.damping, np.array([md.shape[f"a[{i + 1}]"] for i in range(n)]))
                  for md in modal[0].modes[:n]]
        k_modes, c_modes = from_modes(m, shapes)
        if np.all(k_modes > 0):
            # the higher modes' damping, which non-proportional dampers spread, can leave a story's c at zero: then
            # stiffness-proportional damping of the first mode's ratio, which the closed-form fit refines
            k0, method = k_modes, "modes"
            c0 = c_modes if np.all(c_modes > 0) else 2 * zeta1 / (2 * np.pi * first.frequency) * k_modes
    k, c, explained, rse = _fit_closed_form(m, k0, c0, records, measured)
    if first is not None:
        # the first mode found need not be the building's first (El Centro's 4 s hold under four cycles of the paper's
        # 0.96 Hz: its 2.82 Hz mode was taken for the first, and the fit from there fell to floors decoupled by k 3.4
        # and 2.7e8 N/m, explaining 13.7 %): the grid's uniform building is fitted too, and the better fit kept
        f, zeta = _grid(m, records, measured)
        fit = _fit_closed_form(m, *uniform(m, f, zeta), records, measured)
        if fit[2] > explained:
            k, c, explained, rse = fit
            method = "frequency response"
            notes.append(f"the closed form explains more from the uniform building of the grid ({f:.3g} Hz, "
                         f"{100 * zeta:.2g} % damping) than from the first mode found")
    names = [f"k[{i + 1}]" for i in range(n)] + [f"c[{i + 1}]" for i in range(n)]
    undetermined = [nm for nm, e in zip(names, rse) if not e <= UNDETERMINED_RSE]
    if undetermined:
        notes.append("the records leave " + ", ".join(undetermined) + " undetermined at the linear level "
                     f"(relative standard error above {UNDETERMINED_RSE:.0%}): their start is the uniform "
                     "building's or the modes', and the fit's prior or bounds must carry them")
    if masses.unit:
        notes.append(f"unit masses on {n} levels: the levels' mass ratios are assumed equal, not identified; k and c "
                     "are per unit mass")
    linear = Building(m=m, k=k, c=c, alpha=np.ones(n), beta=np.zeros(n), gamma=np.zeros(n), n=np.full(n, START_N))
    return DataStart(linear, None, method, explained, undetermined, notes, modal)


#: the grid of the start where no mode is stable: first frequencies [Hz] and damping ratios
GRID_FREQUENCIES = np.geomspace(0.2, 20.0, 61)
GRID_DAMPING = (0.02, 0.05, 0.1, 0.2)


def _grid(m: np.ndarray, records: Sequence[GroundMotion], measured: Sequence[dict[str, np.ndarray]]
          ) -> tuple[float, float]:
    """The first frequency and damping of the uniform building whose closed form explains the records best."""
    residual, total = _weighted_residual(m, records, measured)
    best, found = -math.inf, (1.0, 0.05)
    for f in GRID_FREQUENCIES:
        for zeta in GRID_DAMPING:
            r = residual(*uniform(m, float(f), zeta))
            share = 1.0 - float(r @ r) / total
            if share > best:
                best, found = share, (float(f), zeta)
    return found


def _weighted_residual(m: np.ndarray, records: Sequence[GroundMotion], measured: Sequence[dict[str, np.ndarray]]):
    """The closed form's residual against the records as a function of (k, c), each channel weighted by 1 / its RMS,
    and the weighted signal's sum of squares (1 - |residual|^2 / it is the share explained); with `jacobian=True`
    the residual's derivatives in log k and log c beside it."""
    data = [(r, np.column_stack([meas[ch] for ch in meas]), _levels_of(list(meas))) for r, meas in
            zip(records, measured)]
    weights = [1.0 / np.sqrt(np.mean(y ** 2, axis=0)) for _, y, _ in data]

    def residual(k: np.ndarray, c: np.ndarray, jacobian: bool = False):
        if not jacobian:
            return np.concatenate([((linear_response(m, k, c, r)[:, idx] - y) * w).ravel()
                                   for (r, y, idx), w in zip(data, weights)])
        parts = [linear_response(m, k, c, r, jacobian=True) for r, _, _ in data]
        res = np.concatenate([((yr[:, idx] - y) * w).ravel() for (yr, _), (_, y, idx), w in zip(parts, data, weights)])
        jac = np.vstack([(jr[:, idx, :] * w[None, :, None]).reshape(-1, jr.shape[2])
                         for (_, jr), (_, _, idx), w in zip(parts, data, weights)])
        return res, jac
    return residual, sum(float(np.sum((y * w) ** 2)) for (_, y, _), w in zip(data, weights))


def _fit_closed_form(m: np.ndarray, k0: np.ndarray, c0: np.ndarray, records: Sequence[GroundMotion],
                     measured: Sequence[dict[str, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """The closed-form linear response fitted to the records in log k, log c: values, the pooled share explained,
    and each value's relative standard error (Gauss-Newton, white residual: a lower bound)."""
    n = m.size
    residual, total = _weighted_residual(m, records, measured)
    q0 = np.log(np.r_[k0, c0])

    def evaluate(q: np.ndarray):
        return residual(np.exp(q[:n]), np.exp(q[n:]), jacobian=True)
    # log c may wander where the records say little of a story's damping: bounded to 1e-6..1e3 times the start
    # a bounded effort: one channel of five levels leaves directions flat, where the search would wander for minutes
    fit, _ = least_squares(evaluate, q0, (q0 - 14, q0 + 7), MAX_EVALUATIONS)
    k_max, c_max = resolvable(m, records)
    cap = np.log(np.r_[np.full(n, k_max), np.full(n, c_max)])
    if np.any(fit.x > cap):
        # a story stiffer or more damped than the records resolve: the fit again below that (resolvable)
        q0 = np.minimum(q0, cap - 1e-9)
        fit, _ = least_squares(evaluate, q0, (q0 - 14, np.minimum(q0 + 7, cap)), MAX_EVALUATIONS)
    q = fit.x
    r = fit.fun
    explained = 1.0 - float(r @ r) / total
    dof = max(r.size - q.size, 1)
    s2 = float(r @ r) / dof
    jtj = fit.jac.T @ fit.jac
    try:
        cov = s2 * np.linalg.pinv(jtj, rcond=1e-12)
        rse = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        rse = np.full(q.size, np.inf)
    return np.exp(q[:n]), np.exp(q[n:]), explained, rse


# ---------------------------------------------------------------------------------------------- the hysteresis
def _first_frequency(m: np.ndarray, k: np.ndarray) -> float:
    b = Building(m=m, k=k, c=np.ones_like(m), alpha=np.ones_like(m), beta=np.zeros_like(m), gamma=np.zeros_like(m),
                 n=np.ones_like(m))
    return float(natural_frequencies(b)[0][0]) / (2 * np.pi)


def _weak_part(start: DataStart, records: Sequence[GroundMotion], measured: Sequence[dict[str, np.ndarray]],
               f_weak: float) -> Building:
    """The linear model of the records' weak beginnings: the closed form fitted again on each record up to the end
    of its first windows whose frequency is the weak one's (the structure at rest at the start, the isolator not yet
    yielding), from the whole records' fit; the whole records' fit where no record begins weak for two windows."""
    cut_records, cut_measured = [], []
    for est, r, meas in zip(start.modal, records, measured):
        end = None
        for w in sorted(est.windows, key=lambda w: w.start):
            if w.frequency < f_weak * (1 - FREQUENCY_DROP):
                break
            end = w.end
        if end is None or end < 2 * est.window:
            continue
        n = min(r.ag.size, int(round(end / r.dt)) + 1)
        cut_records.append(GroundMotion(r.ag[:n].copy(), r.dt, r.name, r.t0))
        cut_measured.append({c: v[:n].copy() for c, v in meas.items()})
    if not cut_records:
        return start.linear
    b = start.linear
    k, c, _, _ = _fit_closed_form(b.m, b.k, b.c, cut_records, cut_measured)
    out = b.copy()
    out.k, out.c = k, c
    return out


def _isolator_for(m: np.ndarray, k: np.ndarray, frequency: float) -> float:
    """Story 1's stiffness that gives the building the first frequency `frequency` [Hz], the others as they are."""
    def gap(log_s: float) -> float:
        kk = k.copy()
        kk[0] *= math.exp(log_s)
        return math.log(_first_frequency(m, kk) / frequency)
    lo, hi = -12.0, 12.0
    if gap(lo) > 0 or gap(hi) < 0:
        return float(k[0] * math.exp(lo if gap(lo) > 0 else hi))
    return float(k[0] * math.exp(optimize.brentq(gap, lo, hi, xtol=1e-10)))


def hysteretic_start(start: DataStart, records: Sequence[GroundMotion], measured: Sequence[dict[str, np.ndarray]]
                     ) -> DataStart:
    """The Bouc-Wen isolation story (level 1) from the moving windows: k from the weak windows, the post-yield ratio
    and the yield displacement from the secant stiffness against the story's drift amplitude
    (k_sec / k = alpha + (1 - alpha) y / X beyond the knee); none where the frequency does not move."""
    windows = [(w, k) for k, est in enumerate(start.modal) for w in est.windows]
    if len(windows) < 3:
        return _generic_hysteresis(replace(start, notes=start.notes + [
            "too few moving windows hold a stable mode to see whether the frequency moves"]), measured)
    amp = np.array([w.amplitude for w, _ in windows])
    freq = np.array([w.frequency for w, _ in windows])
    fstd = np.array([w.frequency_std for w, _ in windows])
    order = np.argsort(amp)
    third = max(1, len(windows) // 3)
    weak, strong = order[:third], order[-third:]
    f_weak, f_strong = float(np.median(freq[weak])), float(np.min(freq[strong]))
    spread = float(np.hypot(np.median(fstd[weak]), fstd[strong][np.argmin(freq[strong])]))
    drop = 1.0 - f_strong / f_weak
    if drop < FREQUENCY_DROP or f_weak - f_strong < 3 * spread:
        # a frequency higher in the strong windows (a negative drop) is no softening either: said as what it is
        change = f"a drop of {100 * drop:.1f} %" if drop >= 0 else f"a rise of {-100 * drop:.1f} %"
        still = (f"the first frequency does not move with the amplitude in the windows ({f_weak:.3g} Hz weak, "
                 f"{f_strong:.3g} Hz strong, {change})")
        if start.explained >= LINEAR_ENOUGH:
            return replace(start, notes=start.notes + [still + ": a linear start"])
        # a window's equivalent-linear frequency averages its cycles: an isolator that yields in a few peaks moves it
        # little (2 % of 2 Hz for a drift 2.3 times the yield, measured), while the linear model's misfit shows it
        return _generic_hysteresis(replace(start, notes=start.notes + [
            still + f", but the linear model explains only {100 * start.explained:.1f} % of the records"]), measured)
    b = _weak_part(start, records, measured, f_weak)
    m = b.m
    k_weak = b.k.copy()
    k_weak[0] = _isolator_for(m, b.k, f_weak)
    if not k_weak[0] < ISOLATOR_REACH * b.k[0]:
        # the other stories as fitted cannot give the weak frequency with any isolator (the linear fit is poor where
        # the isolator yields far): no knee to read, the generic candidate
        return _generic_hysteresis(replace(start, notes=start.notes + [
            f"the first frequency falls from {f_weak:.3g} Hz (weak windows) to {f_strong:.3g} Hz (strong), but the "
            "linear fit's upper stories cannot give the weak frequency with any isolator"]), measured)
    shape = natural_frequencies(replace_k(b, k_weak))[1][:, 0]
    points = []
    for (w, rec), f in zip(windows, freq):
        ks = _isolator_for(m, k_weak, f)
        levels = _levels_of(list(measured[rec]))
        lowest = min(levels)
        omega = 2 * np.pi * f
        # the first mode dominates the response: story 1's drift amplitude from the lowest measured level's peak
        drift = w.response / omega ** 2 * abs(shape[0] / shape[lowest])
        points.append((drift, ks / k_weak[0]))
    x = np.array([p[0] for p in points])
    ratio = np.array([p[1] for p in points])
    beyond = ratio < 1 - FREQUENCY_DROP
    if beyond.sum() >= 2:
        a, slope = np.polyfit(1.0 / x[beyond], ratio[beyond], 1)[::-1]
    else:
        a, slope = 0.2, float(np.min(ratio) - 0.2) * float(x[np.argmin(ratio)])
    alpha = float(np.clip(a, 0.05, 0.9))
    y = float(np.clip(slope / (1 - alpha), 1e-2 * np.min(x), np.max(x)))
    hyst = _with_isolator(replace_k(b, k_weak), alpha, y)
    # the linear fit's damping holds the hysteresis' dissipation: the weak windows' damping is the viscous part
    z_weak = float(np.median([w.damping for w, _ in (windows[i] for i in weak)]))
    z_lin = start.modal[0].modes[0].damping if start.modal[0].modes else z_weak
    if b is start.linear:  # a fit of the weak beginning has the viscous damping already
        hyst.c *= float(np.clip(z_weak / max(z_lin, 1e-6), 0.2, 1.0))
    knee = {"frequency_weak_hz": f_weak, "frequency_strong_hz": f_strong, "k_weak": float(k_weak[0]),
            "alpha": alpha, "yield": y, "points": [[float(p), float(r)] for p, r in points]}
    return replace(start, hysteretic=hyst, knee=knee, notes=start.notes + [
        f"the first frequency falls from {f_weak:.3g} Hz (weak windows) to {f_strong:.3g} Hz (strong): a yielding "
        f"isolation story, alpha {alpha:.2g}, yield about {1e3 * y:.2g} mm"])


#: a linear start that explains at least this share of the records needs no Bouc-Wen candidate where the windows
#: see the frequency stay
LINEAR_ENOUGH = 0.95
#: where the windows cannot tell whether the frequency moves: the Bouc-Wen story tried from the linear fit with this
#: post-yield ratio and a yield at this share of the linear fit's peak drift (docs/real-records.md's start)
GENERIC_ALPHA, GENERIC_YIELD = 0.5, 1 / 3


def _generic_hysteresis(start: DataStart, measured: Sequence[dict[str, np.ndarray]]) -> DataStart:
    """The hysteretic candidate where the windows cannot tell: the linear fit's stiffness, alpha
    GENERIC_ALPHA, a yield at GENERIC_YIELD of story 1's peak drift in the linear fit (to be kept only where it
    explains more than the linear one)."""
    b = start.linear
    w, shapes = natural_frequencies(b)
    phi = shapes[:, 0]
    peaks = []
    for meas in measured:
        lowest = min(_levels_of(list(meas)))
        peak = float(np.max(np.abs(meas[f"a[{lowest + 1}]"])))
        peaks.append(peak / w[0] ** 2 * abs(phi[0] / phi[lowest]))
    y = GENERIC_YIELD * max(peaks)
    return replace(start, hysteretic=_with_isolator(b, GENERIC_ALPHA, y),
                   knee={"source": "generic", "alpha": GENERIC_ALPHA, "yield": y},
                   notes=start.notes + [
                       f"the Bouc-Wen story is tried from the linear fit (alpha {GENERIC_ALPHA}, a yield of "
                       f"{1e3 * y:.2g} mm, a third of its peak drift) and kept only where it explains more"])


def _with_isolator(b: Building, alpha: float, y: float) -> Building:
    """A copy of b whose story 1 is a Bouc-Wen isolator of post-yield ratio alpha and yield displacement y (n START_N,
    beta = gamma: (A / (beta + gamma))^(1/n) = y)."""
    out = b.copy()
    beta = 0.5 / y ** START_N
    out.alpha[0], out.beta[0], out.gamma[0], out.n[0] = alpha, beta, beta, START_N
    out.validate()
    return out


def sharper(b: Building, values: dict) -> Building | None:
    """The second Bouc-Wen candidate: b with the first fit's `values` and story 1's exponent SHARP_N, at the same
    yield displacement (A / (beta + gamma))^(1/n) and the same share beta / (beta + gamma); None where the fit's law
    has no yield (beta + gamma <= 0) or is not finite."""
    out = b.with_values({k: v for k, v in values.items() if k in b.parameters()})
    bg, n0, a = float(out.beta[0] + out.gamma[0]), float(out.n[0]), float(out.A[0])
    if not (np.isfinite(bg) and bg > 0 and a > 0):
        return None
    share = float(out.beta[0]) / bg
    y = (a / bg) ** (1.0 / n0)
    total = a / y ** SHARP_N
    out.beta[0], out.gamma[0], out.n[0] = share * total, (1 - share) * total, SHARP_N
    try:
        out.validate()
    except Exception:
        return None
    return out


def replace_k(b: Building, k: np.ndarray) -> Building:
    """A copy of b with the stiffnesses k."""
    out = b.copy()
    out.k = np.asarray(k, float).copy()
    return out


def data_start(masses: Masses, records: Sequence[GroundMotion], measured: Sequence[dict[str, np.ndarray]],
               modal: Sequence[ModalEstimate | None] | None = None) -> DataStart:
    """The linear start and, where the first frequency moves with the amplitude, the hysteretic one (from the
    records' modal estimates where given, per record or None)."""
    return hysteretic_start(linear_start(masses, records, measured, modal), records, measured)


def data_prior(names: Sequence[str]) -> Prior:
    """The prior of a fit started from the records (DATA_PRIOR): none on k, c, beta, gamma; alpha and n centred on
    generic values, never on the record's own fit (which would use the data twice)."""
    mean, std = [], []
    for name in names:
        kind = name.split("[")[0]
        mu, sd = DATA_PRIOR.get(kind, (0.0, math.inf))
        mean.append(mu)
        std.append(sd)
    return Prior.independent(list(names), np.array(mean), np.array(std))


def fitted_parameters(building: Building) -> list[str]:
    """What a fit from the data start identifies: every k and c, and alpha, beta, gamma of the hysteretic story; its
    exponent n stays at START_N (it trades against beta and gamma along a valley that the loop crawls: on the 1992
    Painter Street main shock 50 iterations gained 0.5 % of the signal explained, and beta went to 0, where the
    Bouc-Wen law is marginally stable)."""
    from hysid.problem import default_parameters
    return [n for n in default_parameters(building) if not n.startswith("n[")]


def data_bounds(building: Building, bounds: dict | None = None, beta_floor: float = BETA_FLOOR,
                records: Sequence[GroundMotion] | None = None) -> dict[str, tuple[float, float]]:
    """The bounds of a fit from the data start: the user's, of the parameters it identifies, and beta at least
    `beta_floor` of its start where the user gives none (beta = 0 leaves the Bouc-Wen law no margin against an
    overshoot past its saturation: the unloading branch runs away, and the FMU's step control stalled there on two
    Painter Street events; the sharp candidate's floor is SHARP_BETA_FLOOR)."""
    names = fitted_parameters(building)
    given = {n: b for n, b in (bounds or {}).items() if n in names}
    for i in building.nonlinear_stories():
        given.setdefault(f"beta[{i + 1}]", (beta_floor * float(building.beta[i]), math.inf))
    if records:
        # no stiffer or more damped story than the records resolve (the start's own values where beyond)
        k_max, c_max = resolvable(building.m, records)
        for i in range(building.levels):
            given.setdefault(f"k[{i + 1}]", (0.0, max(k_max, float(building.k[i]))))
            given.setdefault(f"c[{i + 1}]", (0.0, max(c_max, float(building.c[i]))))
    return given


def shifted_linear_start(masses: Masses) -> Callable[[Problem], np.ndarray]:
    """The linear start of records whose input is shifted (the shifted-input null's, identify's `null_start`): the
    closed form's global search made for that input, as the fit's was for its own. Without restarts, a null started
    where the real input's fit is loses by its start alone (a phase-randomised deck record passed on it)."""
    def start(shifted: Problem) -> np.ndarray:
        # the channels the fit kept (a faulty one left out is left out of the null's start too)
        kept = [{c: e.measured[c] for c in e.channels} for e in shifted.experiments]
        values = linear_start(masses, [e.record for e in shifted.experiments], kept).linear.parameters()
        return np.array([values[n] for n in shifted.identify])
    return start


def _fitted_problem(problem: Problem, result) -> Problem:
    """The problem on the channels its fit kept (the result's screening leaves the faulty ones out)."""
    from hysid import screening
    dropped = list(result.screening.dropped) if result.screening is not None else []
    return screening.without(problem, dropped)


def hysteresis_test(problem: Problem, result, linear_problem: Problem, linear, candidates: int = 1) -> dict | None:
    """Whether the Bouc-Wen fit (`result` of `problem`) explains the records better than the linear one (`linear` of
    `linear_problem`) by more than its extra parameters buy by chance: 2 log likelihood ratio of their data parts over
    the records' effective samples (screening.effective_ratio, of the difference of the two fits' responses) against
    chi-square on the parameters' excess at HYSTERESIS_ALPHA / `candidates` (the Bouc-Wen fits it was the best of:
    Bonferroni's bound on choosing the better). None where the two fits kept different channels (no likelihood ratio
    between them)."""
    from hysid import screening
    fit, other = _fitted_problem(problem, result), _fitted_problem(linear_problem, linear)
    if [e.channels for e in fit.experiments] != [e.channels for e in other.experiments]:
        return None
    # the effective samples of the direction the three parameters add (the Bouc-Wen response less the linear one)
    # against the residual: counted by the fit's whole response instead, linear records with the deck's coloured noise
    # passed in 4.6 % of 281 copies at the nominal 1 % (an independent review's calibration; bench/hysteresis_level.py)
    lr, factor = screening.effective_ratio(fit, result, other, linear, difference=True)
    extra = max(len(problem.identify) - len(linear_problem.identify), 1)
    limit = screening.null_threshold(extra, HYSTERESIS_ALPHA / max(candidates, 1))
    return {"statistic": lr / factor, "likelihood_ratio": lr, "overlap": factor, "dof": extra, "threshold": limit,
            "passed": bool(lr / factor > limit), "against": "linear fit"}


def closed_form_hysteresis_test(problem: Problem, result, linear_problem: Problem, linear: Building, opts,
                                candidates: int = 1) -> dict | None:
    """hysteresis_test against the linear closed form's response (linear_response at the linear start, no FMU run),
    passed only where the statistic exceeds CLOSED_FORM_MARGIN times the threshold: the linear model's FMU fit
    differs from its closed-form least squares only in the channels' weights (on the paper's building it narrowed the
    gap by 0.1-0.5 %); None where the margin is not reached (the linear fit decides) or the fit left channels out."""
    from types import SimpleNamespace

    from hysid.objective import Objective
    values = linear.parameters()
    theta = np.array([values[n] for n in linear_problem.identify])
    y = [linear_response(linear.m, linear.k, linear.c, e.record)[:, _levels_of(e.channels)]
         for e in linear_problem.experiments]
    point = Objective(linear_problem, opts).point(theta / linear_problem.scale, y)
    # the closed form's "fit": what effective_ratio reads of one (its objective, values and computed channels)
    closed = SimpleNamespace(cost=point.objective, values=theta, fitted=y, screening=None)
    test = hysteresis_test(problem, result, linear_problem, closed, candidates)
    if test is None or not test["statistic"] > CLOSED_FORM_MARGIN * test["threshold"]:
        return None
    return dict(test, against="linear closed form")


# the start's matrices are small too (samples x levels): one BLAS thread, as in identify, whose threads would otherwise
# wake for the closed form's fit and spin through the FMU fits after it (the 8-level building's start took 6.2 CPU s,
# 3.1-3.6 s with one thread, the same result to 1e-10)
@single_threaded
def identify_from_data(masses: Masses, records: Sequence[GroundMotion], measured: Sequence[dict[str, np.ndarray]],
                       options=None, bounds: dict | None = None, noise=None, prior=None,
                       iterations: int | None = None, keep_hysteresis: bool = False):  # -> (result, Problem)
    """Identify a building given by its masses alone: the start from the records (data_start), the prior that such a
    start allows (data_prior, unless `prior` is given: then centred on the start, as a user's design values would
    be), the hysteretic fit where the frequency moves (and, where it ran into its beta floor, a sharper law from its
    yield: SHARP_N, beta down to SHARP_BETA_FLOOR of its start, kept where it explains more), the linear fit where it
    does not or where the hysteretic one fails to explain more; the result (whose `start` says which won and what was
    tried) and the winner's problem.
    The fits' iteration limit is `iterations`, else the options' where they set another than the default, else
    DATA_ITERATIONS. A hysteretic fit that stands must earn its parameters against the linear fit (hysteresis_test,
    reported in the result's `start`), unless `keep_hysteresis`: a monitor's model, drawn from its first record and
    fixed for the records after it, keeps the Bouc-Wen story (the linear one is its alpha = 1), since a later, stronger
    record may need what this one does not show."""
    from hysid.identification import identify
    from hysid.options import Options
    from hysid.result import CONVERGED_STATUSES
    from hysid.simulator import SimulationError

    t0 = time.perf_counter()
    modal, exchanged = checked_modes(records, measured)
    gone = {(r, f.channel) for r, f in exchanged}
    measured = [{c: v for c, v in meas.items() if (k, c) not in gone} for k, meas in enumerate(measured)]
    if exchanged and noise is not None:
        # the noise levels given, per record, of the channels still fitted (a level of a channel left out is refused)
        each = [noise] * len(measured) if isinstance(noise, Mapping) else list(noise)
        noise = [None if levels is None else {c: v for c, v in levels.items() if c in meas}
                 for levels, meas in zip(each, measured)]
    start = data_start(masses, records, measured, modal)
    fitted: dict = {}
    null_start = shifted_linear_start(masses)

    starts = {"hysteretic": start.hysteretic, "linear": start.linear}  # and "sharp" where it is tried

    def posed(label: str) -> Problem:
        """The problem of one start: its parameters, bounds and prior."""
        building = starts[label]
        names = fitted_parameters(building)
        chosen = data_prior(names) if prior is None else prior
        limits = data_bounds(building, bounds, SHARP_BETA_FLOOR if label == "sharp" else BETA_FLOOR, records)
        return Problem.create(building, list(records), list(measured), names, limits, noise, prior=chosen)

    def candidate(label: str) -> tuple:
        """The fit from one start, once: (result, problem)."""
        if label not in fitted:
            problem = posed(label)
            # the start is a fit of the whole records already (the closed form's): no warm-up fits on their first
            # seconds, which are for starts far off; and the linear model's global search was the closed form's (grid
            # or modes, then least squares), so that its FMU fit needs no restarts to tell a local minimum from model
            # error
            base = options or Options()
            # the caller's limit where given (here, or in options other than the default's)
            limit = iterations if iterations is not None else \
                DATA_ITERATIONS if base.max_iterations == Options.max_iterations else base.max_iterations
            opts = replace(base, continuation=0.0, max_iterations=limit)
            if label == "linear":
                opts = replace(opts, restarts=0)
            elif label == "hysteretic" and base.max_step == Options.max_step:
                # the generic Bouc-Wen story's fit; the linear fit starts at the closed form's minimum, the sharp one
                # at the first Bouc-Wen fit's (from there a tenfold step took a noise-free record's sharp fit to its
                # iteration limit, 2720 FMU runs against 1420)
                opts = replace(opts, max_step=DATA_MAX_STEP)
            # whether the records are the input's response at all is a question of the data: the linear story's
            # shifted-input null answers it at a fraction of the hysteretic one's cost (aftershock 1 of Painter Street's
            # 1992 events: 89 FMU runs against 250), and where it passes the hysteretic fit takes it as its own
            null = linear_null if label in ("hysteretic", "sharp") else None
            # the closed form's search is the linear story's global one: a fit that explains as much is not sent to
            # start elsewhere for explaining less than the ground at its best gain (Rio Dell 2014: the deck follows
            # the bent's base at 2.79 times its motion, which no start of this model gives)
            fitted[label] = (identify(problem, opts, null=null, null_start=null_start if label == "linear" else None,
                                      linear_search=start.explained), problem)
        return fitted[label]

    def linear_null() -> dict | None:
        """The linear story's shifted-input null of these records, labelled as such (None: it has none, or its fit
        failed: then the hysteretic fit runs its own)."""
        try:
            test = getattr(candidate("linear")[0].screening, "null", None)
        except (SimulationError, ProblemError):
            return None
        return None if test is None else dict(test, model="linear")
    order = (["hysteretic", "sharp"] if start.hysteretic is not None else []) + ["linear"]
    best, best_key, best_problem, won = None, None, None, None
    for label in order:
        # a hysteretic fit stands when it converged and explains at least what the linear closed form does
        if label == "linear" and best is not None and best_key[0] and best_key[1] >= start.explained - 0.02:
            break
        if label == "sharp":
            # the first Bouc-Wen fit ran into its beta floor: the data ask for a sharper unloading than the law at
            # START_N gives within its margin; the law at SHARP_N from that fit's yield, kept only where it explains
            # more
            first, first_problem = fitted["hysteretic"]
            lo = first_problem.bounds.get("beta[1]", (0.0, math.inf))[0]
            b = sharper(first_problem.building, first.parameters) if np.all(np.isfinite(first.values)) else None
            if b is None or not (lo > 0 and first.parameters.get("beta[1]", math.inf) <= lo * (1 + 1e-6)):
                continue
            starts["sharp"] = b
        result, problem = candidate(label)
        explained = result.model_error.explained
        # a fit stands when it converged and no stiffness or damping collapsed; a Bouc-Wen value flagged uncertain is
        # reported as such but does not make the better fit a worse one
        lost = [n for n in result.collapsed if n.split("[")[0] in ("k", "c")]
        key = (result.status in CONVERGED_STATUSES and not lost, explained)
        if best is None or key > best_key:
            best, best_key, best_problem, won = result, key, problem, label
    hysteresis = None
    if won in ("hysteretic", "sharp") and best_key[0]:
        # the hysteresis must earn its parameters against the linear story: its closed form where the gap is wide,
        # else its FMU fit (made for its null already where the records are weak; else from the closed form's values);
        # the best of two Bouc-Wen laws is tested at half the level (one more pass in 120 linear copies without:
        # bench/hysteresis_level.py)
        laws = sum(label in fitted for label in ("hysteretic", "sharp"))
        if "linear" not in fitted:
            hysteresis = closed_form_hysteresis_test(best_problem, best, posed("linear"), start.linear,
                                                     options or Options(), laws)
        if hysteresis is None:
            try:
                linear, linear_problem = candidate("linear")
            except (SimulationError, ProblemError):
                linear = None
            if linear is not None and linear.status in CONVERGED_STATUSES and \
                    not [n for n in linear.collapsed if n.split("[")[0] in ("k", "c")]:
                hysteresis = hysteresis_test(best_problem, best, linear_problem, linear, laws)
                if hysteresis is not None and not hysteresis["passed"] and not keep_hysteresis:
                    best, best_problem, won = linear, linear_problem, "linear"
        hysteresis = dict(hysteresis, kept=keep_hysteresis) if hysteresis else None
    # every fit made, in the order they ended (the linear one may have been made for its null alone, inside the
    # hysteretic one)
    tried = [{"start": label, "status": r.status.name.lower(), "explained": r.model_error.explained,
              "simulations": r.simulations, "parameters": r.parameters} for label, (r, _) in fitted.items()]
    info = dict(start.to_dict(), won=won, tried=tried, hysteresis=hysteresis)
    return replace(best, start=info, simulations=sum(t["simulations"] for t in tried),
                   wall_time=time.perf_counter() - t0, screening=_with_exchanged(best.screening, exchanged)), \
        best_problem


def checked_modes(records: Sequence[GroundMotion], measured: Sequence[dict[str, np.ndarray]]
                  ) -> tuple[list[ModalEstimate | None], list[tuple[int, Fault]]]:
    """Per record its modal estimate with the channels checked (hysid.modal.identify_modes; None where it refuses the
    record: the fits' own data checks then say why), and the channels its first two modes' shapes read exchanged
    (hysid.modal.exchanged_by_shape) as `swapped` faults, the estimate then made again without them. A start fitted
    to exchanged channels predicts them exchanged, so no comparison with it finds them (a reviewer's a[2] and a[5]
    of a yielding building ended a best fit at 31 % with no channel named)."""
    from hysid.modal import ModalError, accelerations, exchanged_by_shape
    estimates: list[ModalEstimate | None] = []
    out = []
    for k, (record, meas) in enumerate(zip(records, measured)):
        try:
            est = identify_modes(record.ag, accelerations(meas), record.dt)
        except ModalError:
            estimates.append(None)
            continue
        found = exchanged_by_shape(est)
        if found:
            lower, upper, why = found
            shape = est.modes[0].shape
            out += [(k, Fault(lower, "swapped", why, shape[lower], upper)),
                    (k, Fault(upper, "swapped", f"{upper}: exchanged with {lower} (its first-mode amplitude "
                              f"{shape[upper]:.2f}, below {lower}'s)", shape[upper], lower))]
            try:
                est = identify_modes(record.ag, {c: v for c, v in accelerations(meas).items()
                                                 if c not in (lower, upper)}, record.dt)
            except ModalError:
                est = None
        estimates.append(est)
    return estimates, out


def _with_exchanged(screen, exchanged: list[tuple[int, Fault]]):
    """The fit's screening with the exchanged channels named and left out before it (None: no screening, none
    found)."""
    if not exchanged:
        return screen
    from hysid.screening import Screening
    dropped = [(k, f.channel) for k, f in exchanged]
    if screen is None:
        return Screening(faults=list(exchanged), dropped=dropped)
    return replace(screen, faults=list(exchanged) + list(screen.faults),
                   dropped=list(dict.fromkeys(dropped + list(screen.dropped))))
