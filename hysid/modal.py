"""Linear modal identification of one earthquake record: frequencies, damping ratios and mode shapes of a
structure, from the ground acceleration (the one input) to the measured absolute accelerations (the outputs).

The method is input-output subspace identification, PO-MOESP (past-outputs MOESP: Verhaegen 1994, Automatica 30;
Van Overschee & De Moor 1996, Subspace Identification for Linear Systems, ch. 4 and 6), on numpy/scipy alone. The
`mdof` package does this, and ERA/OKID, on CESMD records, but it brings an environment of about 1 GB for one
function; the method itself is a block Hankel matrix, one QR and one SVD. Subspace rather than ERA/OKID: it uses
the measured input directly (no impulse response to estimate first), a white sensor noise does not bias it (past
inputs and outputs are its instruments), and one decomposition serves every model order.

1. The record is detrended (means removed) and decimated (scipy.signal.decimate, zero-phase IIR, the same filter
   on the input and every output, so that their relation is kept) by the largest factor that keeps fmax below
   NYQUIST_FRACTION of the decimated Nyquist frequency: the Hankel matrices stay small, a block row spans more
   time, and white noise above the band is filtered out. fmax defaults to BAND_MARGIN times the frequency below
   which BAND_SHARE of the outputs' power lies (each channel weighted alike), at most STRUCTURAL_FMAX and
   NYQUIST_FRACTION of the record's Nyquist: the modes that hold the response's power are the ones it excites.
2. The input leads the outputs by LEAD decimated samples: a sampled band-limited system is not causal (between
   samples ag is a spline or, after the decimation's filter, a band-limited signal, not a held value), and the
   lead takes up its anticipation; its states sit at z = 0 (real poles, discarded). Measured noise-free on the
   paper's building: at 4x decimation and 5-10 block rows the lead took the first mode's damping bias from
   4-10 % to under 1.2 %; with BLOCK_ROWS = 30 from at most 7.5 % to at most 4.3 %. The continuous model's
   absolute accelerations have no feedthrough (DESIGN.md: no output depends directly on ag); the sampled model
   has one, which PO-MOESP allows for (D is not needed for the modes and is not formed).
3. Input and outputs are scaled to unit RMS; one LQ decomposition (numpy.linalg.qr of the transposed block Hankel
   matrix [U_future; U_past; Y_past; Y_future], BLOCK_ROWS block rows) and one SVD of the block that relates the
   future outputs to the past, the future inputs projected out, give the extended observability matrix of every
   order at once: order n takes its first n columns; A_n follows by shift invariance from one QR of the largest
   order's shifted matrix, truncated (nested least squares), so that each order costs one n x n eigenproblem.
4. Poles lambda_c = log(mu) / dt of A_n's eigenvalues mu: frequency |lambda_c| / 2 pi (the undamped natural
   frequency), damping -Re(lambda_c) / |lambda_c|; the complex shape C_n v at the output channels (in m/s2, the
   scaling undone), its real shape by the rotation that maximizes its real part, and its modal phase
   collinearity (MPC, Pappa et al. 1993) |sum phi^2|^2 / (sum |phi|^2)^2.

The stabilization diagram (orders 2 .. 2 max_modes + ORDER_MARGIN): a pole of order n is stable when the nearest
pole of order n - 1 is within FREQUENCY_TOLERANCE in frequency (relative), within DAMPING_TOLERANCE in damping
(relative to the damping, |dz| / z; or within DAMPING_FLOOR of critical, absolute, for a lightly damped mode), and
their complex shapes have a MAC of at least MAC_TOLERANCE. Spurious poles are rejected: damping outside
(0, max_damping], MPC below MIN_MPC, frequency above fmax (at most NEAR_NYQUIST of the Nyquist frequency) or below
MIN_CYCLES cycles in the record. Stable poles are grouped into modes (by frequency: a gap above
FREQUENCY_TOLERANCE, or a MAC below MAC_TOLERANCE to the group's first shape, starts a new one; one pole per order
kept); a mode must be stable in at least max(MIN_STABLE_ORDERS, MIN_STABLE_SHARE of the orders tried). A mode
reports its mean and sample standard deviation over the orders where it is stable: that spread is how far the
orders disagree, not a standard error, though of its size (at 5 % noise the paper building's first-mode damping,
0.105 %, spreads by 4 % across orders, median of 16 noise seeds, and by 7 % across the seeds; the fifth mode's by
1.4 % and 3.5 %). The order reported is the lowest order at which every mode is
stable, else the lowest with the most. `tolerance` widens every stability tolerance (frequency, damping and
1 - MAC) by a factor, for records that a linear one-input model fits worse.

The output-error refinement (`refine`, on by default): the stable modes' poles fitted to the whole record, each
channel weighted alike, as the modal superposition y_c = sum_r Re(R_cr q_r) + D_c ag + offset_c, q_r' = lambda_r
q_r + ag exact for ag linear between samples (`mode_responses`). The residues R, the quasi-static share D of the
modes out of band and the offsets are linear given the poles and are solved for (variable projection, Golub &
Pereyra 1973; Kaufman's Jacobian), so that the search is over each mode's log frequency (within REFINE_FREQUENCY
of the subspace's) and log damping alone. The subspace step is consistent but not efficient: at 5 % noise the
paper building's first-mode damping (0.105 %) spread by 6.8 % over 16 noise seeds from the subspace, 1.2 % refined,
against a Cramer-Rao bound of 1.1 % (tests/test_modal.py). The refined values replace the orders' means (the
spreads stay the orders'), the shapes are the residues' real shapes, and `explained` is the share of the record
below fmax that the modes reproduce (noise above the band, which no mode explains, does not count: the paper
building at 50 % noise still explains 92 % there); where that is below REFINE_EXPLAINED, or the search ends on a
bound, the subspace estimates are kept and a note says why (residues fitted beside dynamics the modes found do
not hold absorb them: a yielding building's shapes); where the subspace's own poles explain less than that by
REFINE_REACH, the search is not run. The phi functions of the recursion go by their series where
|lambda h| is small (SERIES_BELOW), where the closed forms cancel.

Moving windows (the first mode through the record): windows of WINDOW_PERIODS periods of the record's first mode
(at least MIN_WINDOW s; a fifth of the record where it has no mode), step half a window, each identified on its
own with fewer block rows as its length allows and the stability tolerances WINDOW_RELAX times wider. The
window's first mode is the one nearest in frequency to the record's first among those shaped like it (MAC at
least WINDOW_MAC), its lowest where the record has none; a window without one is left out. A yielding
structure's frequency falls in the strong part of a record: frequency against the window's peak input shows it.

The channels are checked first (`check_channels`, on by default: channels_left_out): a channel that is no response
corrupts every shape and can bring modes of its own. A channel is left out where its samples alone show it dead,
stuck, clipped, spiky or gapped (hysid.faults, MODAL_DROPS; an offset or a drift is taken out by the detrending and
the decimation's filter), or where no relation test (hysid.coherence: multitaper coherence, ARX) relates it to the
input at RELATION_LEVEL while another channel is (white noise, another event's response or a sensor at its noise
floor in a channel's place), such channels are a minority and the record holds RELATION_CYCLES cycles of the
related channels' lowest dominant frequency (else it is kept with a note). The estimate names each channel left
out and why; a record with no channel related to its input and no stable mode is refused (UnrelatedRecord).
Units cannot be judged here (a channel's gain scales its shape alone): hysid identify compares every channel with
a model. Two channels exchanged are read from the first two modes' shapes (exchanged_by_shape), in a note.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy import signal
from scipy.linalg import solve_triangular

from hysid.blas import single_threaded_blas
from hysid.leastsq import least_squares

#: stable between consecutive orders: relative frequency change below this
FREQUENCY_TOLERANCE = 0.01
#: stable between consecutive orders: damping change relative to the damping, |dz| / z, below this, or below
#: DAMPING_FLOOR of critical (absolute): a 0.1 %-damped mode in an 8-period window moves by 0.03 % of critical
#: from one order to the next, 30 % of itself, while its frequency moves by 0.05 % (measured, 5 % noise)
DAMPING_TOLERANCE = 0.05
DAMPING_FLOOR = 0.0005
#: stable between consecutive orders: MAC of the complex shapes at least this
MAC_TOLERANCE = 0.95
#: a mode's shape must be this collinear (MPC; 1 for a real, classically damped shape)
MIN_MPC = 0.5
#: a mode must be stable in at least this many orders, and in MIN_STABLE_SHARE of the orders tried (measured over
#: 12 noise seeds at 5 % noise: the paper building's modes were stable in 10-16 of 19 orders, a 3 Hz oscillator's
#: in 18-19; spurious poles, that the other rules let through, in at most 4)
MIN_STABLE_ORDERS = 3
MIN_STABLE_SHARE = 0.3
#: modes reported at most, when the caller does not say; orders tried: 2 .. 2 max_modes + ORDER_MARGIN
DEFAULT_MAX_MODES = 6
#: states beyond two per mode: the lead's states at z = 0 and those the sampled model's mismatch takes
ORDER_MARGIN = 8
#: block rows (past horizon = future horizon) of the Hankel matrix; more where the order needs them
BLOCK_ROWS = 30
#: decimated samples by which the input leads the outputs (the sampled system's non-causal part)
LEAD = 2
#: the decimation keeps fmax below this fraction of the decimated Nyquist frequency; also the default cap
NYQUIST_FRACTION = 0.4
#: no pole is trusted above this fraction of the Nyquist frequency (decimate's filter starts at 0.8)
NEAR_NYQUIST = 0.8
#: [Hz] the upper end of the default band: the structural modes that earthquakes excite
STRUCTURAL_FMAX = 25.0
#: the default band holds this share of the outputs' power, widened by BAND_MARGIN
BAND_SHARE = 0.99
BAND_MARGIN = 1.5
#: a mode must complete this many cycles in the record (or window)
MIN_CYCLES = 5
#: default window: this many periods of the record's first mode, at least MIN_WINDOW s
WINDOW_PERIODS = 8
MIN_WINDOW = 2.0
#: a window's first mode is shaped like the record's first: MAC at least this (a yielding structure's first
#: shape changes with its frequency; another mode's shape is far from it)
WINDOW_MAC = 0.8
#: a window's stability tolerances are this many times wider (2 %, 10 % of the damping or 0.2 % of critical, MAC
#: 0.9): a window holds a tenth of the record, and a yielding structure's equivalent-linear pole moves more from
#: order to order (measured: with the record's tolerances the strong windows of a yielding isolator were lost)
WINDOW_RELAX = 2.0
#: a window's Hankel matrix has at least this many columns per row (fewer block rows in short windows; measured
#: on a one-channel 3 Hz oscillator in 2.7 s windows: 21 of 21 windows found with 1.5, 4 of 21 with 3)
COLUMNS_PER_ROW = 1.5
#: the fewest block rows a record may have (a shorter record is refused), and a window (a shorter one is skipped)
MIN_BLOCK_ROWS = 10
MIN_WINDOW_BLOCK_ROWS = 5
#: the highest order tried must be at least this: one mode, the lead's states and room to tell stable poles
MIN_ORDER = 8
#: the output-error refinement: each mode's frequency within this factor of its subspace estimate, its damping at
#: least REFINE_MIN_DAMPING (and at most max_damping), at most REFINE_EVALUATIONS evaluations of the fit
REFINE_FREQUENCY = 1.1
REFINE_MIN_DAMPING = 1e-5
REFINE_MAX_DAMPING = 0.99   # the damped frequency sqrt(1 - zeta^2) vanishes at critical damping
REFINE_EVALUATIONS = 50
#: the refinement stands only where the modes found explain at least this share of the record: residues fitted
#: beside unmodelled dynamics absorb them (a yielding 3-level building's one mode: MPC 0.95, a shape 12 % off)
REFINE_EXPLAINED = 0.9
#: the search is run only where the subspace's poles already explain REFINE_EXPLAINED less this (moving the poles
#: gained at most 0.03 on the records measured: bench/modal.py's)
REFINE_REACH = 0.05
#: mode_responses' phi functions by their series where |lambda h| is below this
SERIES_BELOW = 1e-2
#: faults found on a channel's samples alone that leave it out (hysid.faults): each corrupts the shapes and the
#: poles, where an offset or a drift is taken out by the detrending and the decimation's filter
MODAL_DROPS = ("dead", "flat", "clipped", "spikes", "gap")
#: a channel is related to the input where some relation test reaches this level (hysid.screening.HINT: a genuine
#: 6 s record of an isolated building can show no more than p 0.007); one related by none is left out only where
#: the record holds this many cycles of the related channels' lowest dominant frequency
RELATION_LEVEL = 0.01
RELATION_CYCLES = 8
#: the fewest samples the channel checks judge (the identification needs 64 per decimation step)
MIN_CHECK_SAMPLES = 64
#: a shear building's first mode grows with height (its story drifts, shear over stiffness, are all of one sign):
#: a floor's first-mode amplitude below the one under it by more than this share of the two's larger is out of order
SHAPE_ORDER_TOLERANCE = 0.1
#: the least MPC of a first and second mode whose shapes are read for the floors' order, and the least ratio of the
#: second mode's frequency to the first's (a shear building's 2.6 and more; its third to its second 1.7)
SHAPE_ORDER_MPC = 0.9
SHAPE_SECOND_RATIO = 2.0


class ModalError(ValueError):
    """Input that modal identification cannot use; the message names the problem."""


class UnrelatedRecord(ModalError):
    """A record none of whose channels is related to its input (or none is left to identify from): the data
    are refused, the message says why."""


@dataclass(frozen=True)
class Mode:
    """One identified mode: its output-error refinement (or, unrefined, its mean over the orders where it is
    stable), and the spread across those orders."""

    frequency: float          # [Hz] undamped natural frequency |lambda_c| / 2 pi
    damping: float            # ratio -Re(lambda_c) / |lambda_c|
    shape: dict[str, float]   # real shape at the output channels, largest |component| = 1 and positive
    frequency_std: float      # [Hz] sample std across the stable orders (their disagreement, not a standard error)
    damping_std: float
    mpc: float                # modal phase collinearity in [0, 1]
    stable_orders: int        # orders in which the pole is stable

    def to_dict(self) -> dict:
        """The mode as JSON-ready values."""
        return {"frequency": self.frequency, "damping": self.damping, "shape": dict(self.shape),
                "frequency_std": self.frequency_std, "damping_std": self.damping_std, "mpc": self.mpc,
                "stable_orders": self.stable_orders}


@dataclass(frozen=True)
class WindowMode:
    """The first mode identified in one window of the record, with the window's peak input and response."""

    start: float              # [s] from the record's first sample
    end: float
    frequency: float          # [Hz]
    damping: float
    frequency_std: float      # [Hz] across the window's stable orders
    amplitude: float          # [m/s2] the window's peak |ag|
    response: float           # [m/s2] RMS over channels of each channel's peak |output| in the window

    def to_dict(self) -> dict:
        """The window as JSON-ready values."""
        return {"start": self.start, "end": self.end, "frequency": self.frequency, "damping": self.damping,
                "frequency_std": self.frequency_std, "amplitude": self.amplitude, "response": self.response}


@dataclass(frozen=True)
class ModalEstimate:
    """The modes of one record, how they were found, and the first mode through the record's windows."""

    modes: list[Mode]         # ascending frequency, spurious ones rejected
    channels: list[str]
    order: int                # the state dimension chosen, by `rule`
    rule: str
    orders: list[int]         # orders tried
    windows: list[WindowMode]
    wall_time: float          # [s]
    fmax: float = math.nan    # [Hz] the band's upper end
    decimation: int = 1       # the decimation factor
    block_rows: int = 0       # the Hankel matrix's block rows (past horizon, in decimated samples)
    window: float = math.nan  # [s] the moving windows' length (NaN without windows)
    notes: list[str] = field(default_factory=list)
    refined: bool = False     # the modes' values from the output-error fit of the whole record (else the orders' mean)
    explained: float = math.nan  # the share of the record below fmax (channels weighted alike) the modes found explain
    fmin: float = math.nan    # [Hz] the band's lower end: a mode completes MIN_CYCLES cycles in the record
    left_out: dict[str, str] = field(default_factory=dict)  # the channels left out (channels_left_out) and why
    clock: str | None = None  # the note that every channel runs one lag from the ground: the record's clock, likely

    def to_dict(self) -> dict:
        """The estimate as JSON-ready values (NaN as None)."""
        def clean(x: float) -> float | None:
            return None if not math.isfinite(x) else x
        return {"modes": [m.to_dict() for m in self.modes], "channels": list(self.channels), "order": self.order,
                "rule": self.rule, "orders": list(self.orders), "windows": [w.to_dict() for w in self.windows],
                "wall_time": self.wall_time, "fmax": clean(self.fmax), "decimation": self.decimation,
                "block_rows": self.block_rows, "window": clean(self.window), "notes": list(self.notes),
                "refined": self.refined, "explained": clean(self.explained), "fmin": clean(self.fmin),
                "left_out": dict(self.left_out), "clock": self.clock}

    def summary(self) -> list[str]:
        """One printable line per mode."""
        def digits(x: float, significant: int) -> int:
            # decimals that give `significant` digits to x; its spread is printed to the same decimals
            return max(0, significant - 1 - math.floor(math.log10(abs(x)))) if x else significant
        lines = []
        for j, m in enumerate(self.modes, 1):
            shape = " ".join(f"{name} {value:.2f}" for name, value in m.shape.items())
            fd, zd = digits(m.frequency, 4), digits(100 * m.damping, 3)
            lines.append(f"mode {j}: {m.frequency:.{fd}f} Hz +- {m.frequency_std:.{fd}f}, damping "
                         f"{100 * m.damping:.{zd}f} % +- {100 * m.damping_std:.{zd}f}, MPC {m.mpc:.2f}, shape {shape}, "
                         f"stable in {m.stable_orders} orders")
        return lines


@dataclass(frozen=True)
class _Setup:
    """A record made ready: decimated, detrended, scaled, the input leading; and the raw record for peaks."""

    u: np.ndarray             # (N, 1) decimated, scaled input, leading by LEAD samples
    y: np.ndarray             # (N, r) decimated, scaled outputs
    scale: np.ndarray         # (r,) the outputs' RMS (the shapes' units back)
    dt: float                 # decimated step [s]
    q: int                    # decimation factor
    fmax: float
    ag: np.ndarray            # raw input
    outputs: np.ndarray       # raw outputs (n, r)
    raw_dt: float
    channels: list[str]


def _check(ag: np.ndarray, outputs: Mapping[str, np.ndarray], dt: float, samples: bool = True
           ) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The input and the outputs as float arrays, or ModalError naming the problem (with `samples` false, the
    outputs' samples are not judged: channels_left_out does that)."""
    if isinstance(dt, bool) or not (isinstance(dt, (int, float, np.floating)) and math.isfinite(dt) and dt > 0):
        raise ModalError(f"dt must be a positive number of seconds, not {dt!r}")
    a = np.asarray(ag, dtype=float)
    if a.ndim != 1:
        raise ModalError(f"ag must be one series of samples, not an array of shape {a.shape}")
    if not isinstance(outputs, Mapping):
        raise ModalError(f"outputs must map each channel's name to its samples, not a {type(outputs).__name__}")
    if len(outputs) == 0:
        raise ModalError("no output channel: give at least one measured response, e.g. {'a[1]': samples}")
    columns, names = [], []
    for name, values in outputs.items():
        v = np.asarray(values, dtype=float)
        if v.ndim != 1:
            raise ModalError(f"channel {name!r} must be one series of samples, not an array of shape {v.shape}")
        if v.size != a.size:
            raise ModalError(f"mismatched lengths: channel {name!r} has {v.size} samples, ag has {a.size}")
        columns.append(v)
        names.append(str(name))
    y = np.column_stack(columns)
    for what, x in [("ag", a)] + (list(zip(names, columns)) if samples else []):
        bad = np.flatnonzero(~np.isfinite(x))
        if bad.size:
            raise ModalError(f"{what} has {bad.size} non-finite samples (the first at index {bad[0]}, t = "
                             f"{bad[0] * dt:g} s)")
    if np.ptp(a) == 0:
        raise ModalError("ag is constant: the record has no input to identify from")
    for name, x in zip(names, columns) if samples else ():
        if np.ptp(x) == 0:
            raise ModalError(f"channel {name!r} is constant: a dead channel has no modes")
    return a, y, names


def default_fmax(outputs: np.ndarray, dt: float) -> float:
    """The default band's upper end [Hz] for outputs (samples by row) sampled every dt: see the module's note."""
    nyquist = 0.5 / dt
    n = outputs.shape[0]
    f, p = signal.welch(outputs - outputs.mean(0), fs=1 / dt, axis=0, nperseg=min(n, max(16, int(round(4 / dt)))))
    p = p / np.maximum(p.sum(0), np.finfo(float).tiny)   # each channel counts alike, whatever its level
    share = np.cumsum(p.sum(1))
    f_band = f[min(int(np.searchsorted(share, BAND_SHARE * share[-1])), f.size - 1)]
    return float(min(STRUCTURAL_FMAX, NYQUIST_FRACTION * nyquist, max(BAND_MARGIN * f_band, 4 * (f[1] - f[0]))))


def _decimate(x: np.ndarray, q: int) -> np.ndarray:
    """x (samples by row) decimated by q, zero-phase, in stages of at most 8 (scipy advises stages below 13 for
    its IIR filter)."""
    while q > 1:
        stage = next(k for k in range(min(q, 8), 1, -1) if q % k == 0)
        x = signal.decimate(x, stage, axis=0, zero_phase=True)
        q //= stage
    return x


def _factor(dt: float, fmax: float) -> int:
    """The largest decimation factor, a product of factors <= 8, that keeps fmax <= NYQUIST_FRACTION x Nyquist."""
    q_max = max(1, int(math.floor(NYQUIST_FRACTION / (2 * fmax * dt) + 1e-9)))

    def smooth(k: int) -> bool:
        for p in (2, 3, 5, 7):
            while k % p == 0:
                k //= p
        return k == 1
    return next(k for k in range(q_max, 0, -1) if smooth(k))


def _setup(ag: np.ndarray, outputs: Mapping[str, np.ndarray], dt: float, fmax: float | None) -> _Setup:
    """Check, band, decimate, detrend, scale and lead a record."""
    a, y, names = _check(ag, outputs, dt)
    nyquist = 0.5 / dt
    if fmax is None:
        fmax = default_fmax(y, dt)
    elif not (isinstance(fmax, (int, float, np.floating)) and math.isfinite(fmax) and fmax > 0):
        raise ModalError(f"fmax must be a positive frequency in Hz, not {fmax!r}")
    elif fmax > NEAR_NYQUIST * nyquist:
        raise ModalError(f"fmax = {fmax:g} Hz is above {NEAR_NYQUIST:g} x the Nyquist frequency {nyquist:g} Hz of "
                         f"dt = {dt:g} s: no pole there can be trusted")
    q = _factor(dt, float(fmax))
    both = np.column_stack([a, y])
    if a.size < 64 * q:   # the zero-phase filter's padding alone takes 27 samples a stage
        raise ModalError(f"too short a record: {a.size} samples at {dt:g} s")
    both = _decimate(both - both.mean(0), q)
    both -= both.mean(0)
    scale = both.std(0)
    if not np.all(scale > 0):
        raise ModalError("a channel has no signal left in the band below fmax")
    both /= scale
    u, yd = both[LEAD:, :1], both[:both.shape[0] - LEAD, 1:]
    return _Setup(u, yd, scale[1:], dt * q, q, float(fmax), a, y, dt, names)


def _block_rows(n: int, m: int, r: int, limit: int = BLOCK_ROWS, columns_per_row: float = 1.0) -> int:
    """Block rows for n samples: `limit`, fewer where the Hankel matrix would have fewer than columns_per_row
    columns per row."""
    # columns j = n - 2 s + 1 >= columns_per_row * 2 s (m + r)
    fit = int((n + 1) // (2 * (columns_per_row * (m + r) + 1)))
    return max(0, min(limit, fit))


def _observability(u: np.ndarray, y: np.ndarray, s: int) -> tuple[np.ndarray, np.ndarray]:
    """PO-MOESP: left singular vectors and singular values of the part of the future outputs that the past
    explains once the future inputs are projected out (its column space is the extended observability
    matrix's)."""
    m, r = u.shape[1], y.shape[1]
    j = u.shape[0] - 2 * s + 1

    def blocks(x: np.ndarray, first: int) -> list[np.ndarray]:
        return [x[first + k:first + k + j] for k in range(s)]
    # the transposed block Hankel matrix [U_future; U_past; Y_past; Y_future]^T: its R' is the LQ's L
    ht = np.concatenate(blocks(u, s) + blocks(u, 0) + blocks(y, 0) + blocks(y, s), axis=1) / math.sqrt(j)
    lower = np.linalg.qr(ht, mode="r").T
    a, b = s * m, s * m + s * (m + r)
    vectors, values, _ = np.linalg.svd(lower[b:, a:b], full_matrices=False)
    return vectors, values


def _real_shapes(phi: np.ndarray) -> np.ndarray:
    """Real shapes (columns) from complex ones: the rotation that maximizes the real part, then the largest
    |component| = 1 and positive."""
    theta = -0.5 * np.angle(np.sum(phi * phi, axis=0))
    real = np.real(phi * np.exp(1j * theta))
    peak = real[np.argmax(np.abs(real), axis=0), np.arange(real.shape[1])]
    return real / np.where(peak == 0, 1.0, peak)


def _mpc(phi: np.ndarray) -> np.ndarray:
    """The modal phase collinearity of each complex shape (columns): |sum phi^2|^2 / (sum |phi|^2)^2, 1 for a real
    shape (Pappa et al. 1993)."""
    power = np.sum(np.abs(phi) ** 2, axis=0)
    return np.abs(np.sum(phi * phi, axis=0)) ** 2 / np.maximum(power ** 2, np.finfo(float).tiny)


def _mac(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """MAC of every column of a against every column of b (complex shapes)."""
    num = np.abs(a.conj().T @ b) ** 2
    den = np.outer(np.sum(np.abs(a) ** 2, axis=0), np.sum(np.abs(b) ** 2, axis=0))
    return num / np.maximum(den, np.finfo(float).tiny)


@dataclass
class _Poles:
    """The oscillating poles (Im lambda_c > 0) of one order."""

    frequency: np.ndarray
    damping: np.ndarray
    shapes: np.ndarray        # (r, k) complex, in the outputs' units
    mpc: np.ndarray


def _orders_poles(vectors: np.ndarray, values: np.ndarray, orders: list[int], r: int, dt: float,
                  scale: np.ndarray) -> dict[int, _Poles]:
    """The poles of every order, from one truncated observability matrix and one QR of its shifted part."""
    n_max = max(orders)
    gamma = vectors[:, :n_max] * np.sqrt(values[:n_max])
    basis, tri = np.linalg.qr(gamma[:-r])
    shifted = basis.T @ gamma[r:]
    result = {}
    for n in orders:
        # the least-squares A of order n from the first n columns: nested, so one QR serves every order
        a = solve_triangular(tri[:n, :n], shifted[:n, :n])
        mu, v = np.linalg.eig(a)
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = np.log(mu.astype(complex)) / dt
        keep = np.isfinite(lam) & (lam.imag > 0)
        lam, phi = lam[keep], (gamma[:r, :n] @ v[:, keep]) * scale[:, None]
        magnitude = np.abs(lam)
        result[n] = _Poles(magnitude / (2 * np.pi), -lam.real / magnitude, phi, _mpc(phi))
    return result


def _stable_modes(poles: dict[int, _Poles], orders: list[int], fmin: float, fmax: float, max_damping: float,
                  channels: list[str], max_modes: int, relax: float = 1.0) -> tuple[list[Mode], list[list[int]]]:
    """Modes from a stabilization diagram (the module's rules, each tolerance `relax` times wider), and the
    orders where each is stable."""
    f_tol, z_tol, z_floor = relax * FREQUENCY_TOLERANCE, relax * DAMPING_TOLERANCE, relax * DAMPING_FLOOR
    mac_tol = 1 - relax * (1 - MAC_TOLERANCE)
    rows = []   # (order, frequency, damping, complex shape, mpc)
    for previous, n in zip(orders, orders[1:]):
        now, before = poles[n], poles[previous]
        if now.frequency.size == 0 or before.frequency.size == 0:
            continue
        physical = ((now.damping > 0) & (now.damping <= max_damping) & (now.mpc >= MIN_MPC)
                    & (now.frequency >= fmin) & (now.frequency <= fmax))
        mac = _mac(now.shapes, before.shapes)
        for i in np.flatnonzero(physical):
            j = int(np.argmin(np.abs(before.frequency - now.frequency[i])))
            df = abs(before.frequency[j] - now.frequency[i]) / now.frequency[i]
            dz = abs(before.damping[j] - now.damping[i])
            if df < f_tol and dz < max(z_tol * now.damping[i], z_floor) and mac[i, j] >= mac_tol:
                rows.append((n, now.frequency[i], now.damping[i], now.shapes[:, i], now.mpc[i]))
    rows.sort(key=lambda row: row[1])
    groups: list[list[tuple]] = []
    for row in rows:
        g = groups[-1] if groups else None
        if (g is not None and (row[1] - g[-1][1]) / row[1] <= f_tol
                and _mac(row[3][:, None], g[0][3][:, None])[0, 0] >= mac_tol):
            g.append(row)
        else:
            groups.append([row])
    needed = max(MIN_STABLE_ORDERS, math.ceil(MIN_STABLE_SHARE * len(orders)))
    found = []
    for g in groups:
        centre = float(np.median([row[1] for row in g]))
        best: dict[int, tuple] = {}
        for row in g:   # one pole per order: the nearest to the group's median frequency
            if row[0] not in best or abs(row[1] - centre) < abs(best[row[0]][1] - centre):
                best[row[0]] = row
        if len(best) >= needed:
            found.append(sorted(best.values(), key=lambda row: row[0]))
    # the modes stable in most orders, then in ascending frequency
    found = sorted(sorted(found, key=lambda g: -len(g))[:max_modes], key=lambda g: np.mean([r[1] for r in g]))
    modes = []
    for g in found:
        f = np.array([row[1] for row in g])
        z = np.array([row[2] for row in g])
        real = _real_shapes(np.column_stack([row[3] for row in g]))
        real *= np.where(real.T @ real[:, 0] < 0, -1.0, 1.0)   # one sign for all orders before averaging
        shape = real.mean(axis=1)
        shape /= shape[np.argmax(np.abs(shape))]
        modes.append(Mode(float(f.mean()), float(z.mean()), {c: float(v) for c, v in zip(channels, shape)},
                          _spread(f), _spread(z), float(np.mean([row[4] for row in g])), len(g)))
    return modes, [[row[0] for row in g] for g in found]


def _spread(x: np.ndarray) -> float:
    """The sample standard deviation of x (0 for one value)."""
    return float(np.std(x, ddof=1)) if x.size > 1 else 0.0


def _choose_order(stable: list[list[int]], orders: list[int]) -> tuple[int, str]:
    """The order reported and the rule that chose it."""
    if not stable:
        return 0, "no mode is stable in enough orders"
    count = {n: sum(n in s for s in stable) for n in orders}
    every = [n for n in orders if count[n] == len(stable)]
    if every:
        return every[0], ("the lowest order at which the mode is stable" if len(stable) == 1 else
                          f"the lowest order at which all {len(stable)} modes are stable")
    most = max(count.values())
    n = next(n for n in orders if count[n] == most)
    return n, f"no order holds all {len(stable)} modes stable; the lowest order with the most ({most})"  # >= 2 modes


def _identify(u: np.ndarray, y: np.ndarray, dt: float, scale: np.ndarray, channels: list[str], fmax: float,
              max_modes: int, max_damping: float, s_limit: int, columns_per_row: float, relax: float = 1.0,
              min_rows: int = MIN_BLOCK_ROWS) -> tuple[list[Mode], list[list[int]], list[int], int]:
    """Modes of one (decimated, scaled) stretch of record; raises ModalError when it is too short."""
    m, r = u.shape[1], y.shape[1]
    s = _block_rows(u.shape[0], m, r, max(s_limit, math.ceil((2 * max_modes + ORDER_MARGIN) / r) + 1),
                    columns_per_row)
    n_max = min(2 * max_modes + ORDER_MARGIN, (s - 1) * r)
    if s < min_rows or n_max < MIN_ORDER:
        # the fewest block rows that satisfy both, and the samples they take
        rows = max(min_rows, math.ceil(MIN_ORDER / r) + 1)
        have, need = u.shape[0] + LEAD, math.ceil(2 * rows * (columns_per_row * (m + r) + 1) - 1 + LEAD)
        raise ModalError(f"too short a record: {(have - 1) * dt:.3g} s ({have} samples at {dt:g} s after "
                         f"decimation); at least {(need - 1) * dt:.3g} s ({need} samples) are needed")
    vectors, values = _observability(u, y, s)
    n_max = min(n_max, int(np.sum(values > values[0] * 1e-12)))
    orders = list(range(2, n_max + 1))
    if len(orders) < 2:
        raise ModalError("the record's outputs hold no dynamics related to ag (the past and future are unrelated)")
    poles = _orders_poles(vectors, values, orders, r, dt, scale)
    fmin = MIN_CYCLES / (dt * (u.shape[0] - 1))
    modes, stable = _stable_modes(poles, orders, fmin, fmax, max_damping, channels, max_modes, relax)
    return modes, stable, orders, s


def _phi(z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """phi1 = (e^z - 1)/z, phi2 = (e^z - 1 - z)/z^2 and their derivatives in z, by series where |z| is small (the
    closed forms cancel there: at z = -1e-7 the derivative of phi2 lost every digit)."""
    small = np.abs(z) < SERIES_BELOW
    zs = np.where(small, 0.0, z)
    zs = np.where(zs == 0, 1.0, zs)   # only the series is used where z is small
    em1 = np.expm1(zs)
    p1, p2 = em1 / zs, (em1 - zs) / zs ** 2
    d1 = (zs * (em1 + 1) - em1) / zs ** 2
    d2 = (zs * em1 - 2 * (em1 - zs)) / zs ** 3
    # the series to z^4: their error below 1e-12 relative at |z| < SERIES_BELOW
    p1s = 1 + z / 2 + z ** 2 / 6 + z ** 3 / 24 + z ** 4 / 120
    p2s = 0.5 + z / 6 + z ** 2 / 24 + z ** 3 / 120 + z ** 4 / 720
    d1s = 0.5 + z / 3 + z ** 2 / 8 + z ** 3 / 30 + z ** 4 / 144
    d2s = 1 / 6 + z / 12 + z ** 2 / 40 + z ** 3 / 180 + z ** 4 / 1008
    return (np.where(small, p1s, p1), np.where(small, p2s, p2), np.where(small, d1s, d1), np.where(small, d2s, d2))


def mode_responses(lam: np.ndarray, h: float, u: np.ndarray, derivative: bool
                   ) -> tuple[np.ndarray, np.ndarray | None]:
    """Each mode's response q' = lam q + u to u sampled every h s (samples, modes): exact for u linear between
    samples (a first-order hold), at rest at the first sample; and, if asked, its derivative in lam, by the same
    recursion differentiated (else None)."""
    lam = np.asarray(lam, complex)
    z = lam * h
    e = np.exp(z)
    p1, p2, d1, d2 = _phi(z)
    g0, g1 = h * p1, h * p2             # (e - 1) / lam and -1 / lam + (e - 1) / (lam^2 h)
    dg0, dg1 = h * h * d1, h * h * d2   # their derivatives in lam
    du = np.diff(u)
    q = np.zeros((u.size, lam.size), complex)
    dq = np.zeros_like(q) if derivative else None
    for r in range(lam.size):
        # q[j] = e q[j-1] + g0 u[j-1] + g1 (u[j] - u[j-1]), q[0] = 0
        q[1:, r] = signal.lfilter([1.0], [1.0, -e[r]], g0[r] * u[:-1] + g1[r] * du)
        if derivative:
            dq[1:, r] = signal.lfilter([1.0], [1.0, -e[r]], h * e[r] * q[:-1, r] + dg0[r] * u[:-1] + dg1[r] * du)
    return q, dq


def _band_share(res: np.ndarray, y: np.ndarray, setup: _Setup) -> float:
    """The share of the outputs (samples by row) that a fit with residual `res` explains in the band the modes were
    sought in (below fmax, a zero-phase Butterworth low-pass): white noise above it, which no mode could explain,
    does not count against the modes (at 35 % noise the paper building's five modes explained 89 % of the whole
    band)."""
    nyquist = 0.5 / setup.raw_dt
    if setup.fmax < 0.95 * nyquist:
        sos = signal.butter(8, setup.fmax / nyquist, output="sos")
        res, y = signal.sosfiltfilt(sos, res, axis=0), signal.sosfiltfilt(sos, y, axis=0)
    return 1.0 - float(np.sum(res ** 2)) / float(np.sum(y ** 2))


def _refine(setup: _Setup, modes: list[Mode], max_damping: float) -> tuple[list[Mode], str, float]:
    """The modes refined by an output-error fit of the whole record (see the module's note): the modes, a note
    where the subspace's are kept, and the share of the record the fitted modes explain."""
    u = setup.ag - setup.ag.mean()
    y = setup.outputs - setup.outputs.mean(0)
    y = y / setup.outputs.std(0)   # each channel weighted alike, as in the subspace step
    h, k = setup.raw_dt, len(modes)
    omega0 = np.array([2 * np.pi * m.frequency for m in modes])
    zeta0 = np.array([m.damping for m in modes])
    lower = np.r_[np.log(omega0 / REFINE_FREQUENCY), np.full(k, math.log(REFINE_MIN_DAMPING))]
    upper = np.r_[np.log(omega0 * REFINE_FREQUENCY), np.full(k, math.log(min(max_damping, REFINE_MAX_DAMPING)))]
    x0 = np.clip(np.r_[np.log(omega0), np.log(zeta0)], lower + 1e-9, upper - 1e-9)
    extra = np.column_stack([u, np.ones_like(u)])   # the modes out of band (their quasi-static share) and an offset

    def poles(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        omega, zeta = np.exp(x[:k]), np.exp(x[k:])
        root = np.sqrt(1 - zeta ** 2)
        lam = omega * (-zeta + 1j * root)
        return lam, lam, zeta * omega * (-1 - 1j * zeta / root)   # lam, d lam / d log omega, d lam / d log zeta

    def solve(x: np.ndarray) -> tuple:
        lam, dlw, dlz = poles(x)
        q, dq = mode_responses(lam, h, u, True)
        basis = np.column_stack([q.real, -q.imag, extra])
        qb, _ = np.linalg.qr(basis)
        coef = np.linalg.lstsq(basis, y, rcond=None)[0]
        res = y - basis @ coef
        residue = coef[:k] + 1j * coef[k:2 * k]   # each mode's complex residue at each channel (modes, channels)
        cols = []
        for d in (dlw, dlz):
            for j in range(k):
                # Kaufman's variable-projection Jacobian: the basis' derivative on the solved coefficients,
                # projected off the basis
                v = np.real(np.outer(dq[:, j] * d[j], residue[j]))
                cols.append(-(v - qb @ (qb.T @ v)).ravel())
        return res.ravel(), np.column_stack(cols), residue, lam

    def incomplete(share: float, fit: str) -> str:
        return (f"the {k} mode{'s' if k > 1 else ''} found explain{'s' if k == 1 else ''} {100 * share:.0f} % of the "
                f"record ({fit}), below {100 * REFINE_EXPLAINED:.0f} %: a fit of so incomplete a model is biased, and "
                "the subspace estimates are kept")

    # the subspace's poles first: a record they explain far below the threshold no search of the poles brings to it
    # (the residues are already the best for them), and the search is not run
    start = _band_share(solve(x0)[0].reshape(y.shape), y, setup)
    if start < REFINE_EXPLAINED - REFINE_REACH:
        return modes, incomplete(start, "output-error fit at their poles"), start
    fit, (res, _, residue, lam) = least_squares(solve, x0, (lower, upper), REFINE_EVALUATIONS)
    span = upper - lower
    held = np.flatnonzero((fit.x - lower < 1e-6 * span) | (upper - fit.x < 1e-6 * span))
    explained = _band_share(res.reshape(y.shape), y, setup)
    if explained < REFINE_EXPLAINED:
        return modes, incomplete(explained, "output-error fit"), explained
    if not fit.success or held.size:
        which = ", ".join(f"mode {j % k + 1}" for j in held) or "its search"
        return modes, (f"the output-error refinement did not settle ({which} on its bound or "
                       f"{fit.message.rstrip('.')}): the subspace estimates are kept"), explained
    shapes = residue.T * setup.outputs.std(0)[:, None]   # (channels, modes) in the outputs' units
    real = _real_shapes(shapes)
    mpc = _mpc(shapes)
    refined = []
    for j, m in enumerate(modes):
        refined.append(Mode(float(abs(lam[j]) / (2 * np.pi)), float(-lam[j].real / abs(lam[j])),
                            {c: float(v) for c, v in zip(setup.channels, real[:, j])}, m.frequency_std,
                            m.damping_std, float(mpc[j]), m.stable_orders))
    return refined, "", explained


def _check_options(max_modes: int | None, max_damping: float) -> int:
    """max_modes as an int (its default where None); ModalError for a value out of range."""
    if max_modes is None:
        max_modes = DEFAULT_MAX_MODES
    if isinstance(max_modes, bool) or not isinstance(max_modes, (int, np.integer)) or max_modes < 1:
        raise ModalError(f"max_modes must be a positive integer, not {max_modes!r}")
    if not (isinstance(max_damping, (int, float, np.floating)) and 0 < max_damping <= 1):
        raise ModalError(f"max_damping must be a damping ratio in (0, 1], not {max_damping!r}")
    return int(max_modes)


def _windows(setup: _Setup, window: float, step: float, max_modes: int, max_damping: float,
             reference: Mode | None, tolerance: float) -> list[WindowMode]:
    """The first mode in each window of a prepared record: the window's mode nearest in frequency to the
    record's first mode (`reference`) among those of a similar shape, else its lowest."""
    if not (isinstance(window, (int, float, np.floating)) and math.isfinite(window) and window > 0):
        raise ModalError(f"window must be a positive number of seconds, not {window!r}")
    if not (isinstance(step, (int, float, np.floating)) and math.isfinite(step) and step > 0):
        raise ModalError(f"step must be a positive number of seconds, not {step!r}")
    duration = setup.raw_dt * (setup.ag.size - 1)
    if window > duration + 1e-9:
        raise ModalError(f"the window of {window:g} s is longer than the record ({duration:g} s)")
    width = int(round(window / setup.dt))
    result = []
    for k in range(int(math.floor((duration - window) / step + 1e-9)) + 1):
        start = k * step
        i0 = int(round(start / setup.dt))
        u, y = setup.u[i0:i0 + width], setup.y[i0:i0 + width]
        if u.shape[0] < width:
            break
        try:
            modes, stable, _, _ = _identify(u - u.mean(0), y - y.mean(0), setup.dt, setup.scale, setup.channels,
                                            setup.fmax, max_modes, max_damping, BLOCK_ROWS, COLUMNS_PER_ROW,
                                            WINDOW_RELAX * tolerance, MIN_WINDOW_BLOCK_ROWS)
        except ModalError:
            continue
        first = _first(modes, reference)
        if first is None:
            continue
        r0, r1 = int(round(start / setup.raw_dt)), int(round((start + window) / setup.raw_dt)) + 1
        peaks = np.max(np.abs(setup.outputs[r0:r1] - setup.outputs.mean(0)), axis=0)
        result.append(WindowMode(float(start), float(start + window), first.frequency, first.damping,
                                 first.frequency_std, float(np.max(np.abs(setup.ag[r0:r1]))),
                                 float(np.sqrt(np.mean(peaks ** 2)))))
    return result


def _first(modes: list[Mode], reference: Mode | None) -> Mode | None:
    """A window's first mode: of the modes shaped like the record's first (MAC >= WINDOW_MAC), the nearest to it
    in log frequency; the lowest mode where the record has none."""
    if reference is None:
        return modes[0] if modes else None
    ref = np.array(list(reference.shape.values()))
    alike = [m for m in modes
             if _mac(np.array(list(m.shape.values()))[:, None], ref[:, None])[0, 0] >= WINDOW_MAC]
    return min(alike, key=lambda m: abs(math.log(m.frequency / reference.frequency)), default=None)


def default_window(frequency: float | None, duration: float) -> float:
    """The default window [s]: WINDOW_PERIODS periods of the first mode, at least MIN_WINDOW s (a fifth of the
    record where no mode is known), at most the record."""
    wanted = duration / 5 if frequency is None or not frequency > 0 else WINDOW_PERIODS / frequency
    # rounded up to a tenth of a second: windows that start at readable times
    return min(duration, max(MIN_WINDOW, math.ceil(10 * wanted - 1e-9) / 10))


def _check_tolerance(tolerance: float) -> float:
    """The tolerance factor, or ModalError."""
    if not (isinstance(tolerance, (int, float, np.floating)) and math.isfinite(tolerance) and tolerance >= 1):
        raise ModalError(f"tolerance must be a factor of at least 1 on the stability tolerances, not {tolerance!r}")
    return float(tolerance)


def accelerations(channels: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The absolute accelerations a[i] (i = 1, 2, ...: hysid.station.OUTPUT_NAME) among a record's channels: what the
    modes are identified from."""
    from hysid.station import OUTPUT_NAME
    return {c: v for c, v in channels.items() if OUTPUT_NAME.match(c)}


@dataclass(frozen=True)
class ChannelCheck:
    """What the channel checks before a modal identification found: the channels left out and why, notes on those
    kept though no test relates them, and why the record would be refused where no channel is related (the modes
    decide: a record none of whose channels a test relates but whose modes are stable is kept)."""

    left_out: dict[str, str]
    notes: list[str]
    unrelated: str | None
    clock: str | None = None  # every channel at one lag from the ground (record_clock): the record's clock, likely


def channels_left_out(ag: np.ndarray, outputs: Mapping[str, np.ndarray], dt: float) -> ChannelCheck:
    """The channel checks of a modal identification (the module's note): MODAL_DROPS found on a channel's samples
    leave it out; a channel no relation test relates to the input while others are is left out where such channels
    are a minority and the record holds RELATION_CYCLES cycles of the related channels' lowest dominant frequency (a
    short record of a flexible, lightly damped structure leaves the tests little to go on: a reviewer's 84 of 798
    healthy records lost channels, three of five on a 4 s record of the paper's building), else kept with a note;
    and the record's clock against the ground (record_clock), the likely cause where no channel is related, else a
    note. UnrelatedRecord where every channel is left out."""
    from hysid.coherence import input_coherence
    from hysid.faults import dominant_frequency, signal_faults
    a, _, names = _check(ag, outputs, dt, samples=False)
    if a.size < MIN_CHECK_SAMPLES:   # the relation tests' tapers need samples; the identification would refuse it
        raise ModalError(f"too short a record: {a.size} samples at {dt:g} s")
    data = {name: np.asarray(outputs[name], float) for name in names}
    out: dict[str, str] = {}
    for f in signal_faults(data, dt, a):
        if f.kind in MODAL_DROPS and f.channel in data:
            out.setdefault(f.channel, f.detail)
    if len(out) == len(data):
        raise UnrelatedRecord("no channel to identify modes from: " + "; ".join(out.values()))
    kept = {c: x for c, x in data.items() if c not in out}
    # a lag of every channel from the ground: the record's clock, or a heavily damped or yielding structure's own
    # phase (a reviewer's 3 of 600 healthy records), which no model tells apart here: said, the record not refused
    dominant = {c: dominant_frequency(x, dt) for c, x in kept.items()}
    clock = record_clock(a, kept, dt, min(dominant.values()))
    check = input_coherence(a, kept, dt, level=RELATION_LEVEL)
    if not check.consistent:   # a late record fails the relation tests too: its clock is then the likely cause
        return ChannelCheck(out, [], check.summary() + (f"; and {clock}" if clock else ""), clock)
    unrelated = check.incoherent
    related = [c for c in kept if c not in unrelated]
    cycles = dt * (a.size - 1) * min(dominant[c] for c in related)
    cycles = cycles if math.isfinite(cycles) else 0.0   # no frequency read: no cycles to judge by
    notes = []
    if unrelated and (2 * len(unrelated) >= len(kept) or cycles < RELATION_CYCLES):
        why = (f"the record holds {cycles:.2g} cycles of the related channels' dominant frequency, under "
               f"{RELATION_CYCLES}" if cycles < RELATION_CYCLES else f"they are {len(unrelated)} of {len(kept)}")
        notes.append(f"{', '.join(unrelated)}: related to the input by no test while the others are, but kept: {why}, "
                     "too little to leave a channel out on (a short record of a flexible structure can fail the tests; "
                     "noise in a channel's place does)")
        unrelated = []
    for c in unrelated:
        out[c] = (f"{c} is not related to the input by any test at level {RELATION_LEVEL:g} while the other channels "
                  "are: not a response to this ground motion (noise, another event's record, a sensor at its noise "
                  "floor)")
    return ChannelCheck(out, notes, None, clock)


def record_clock(ag: np.ndarray, outputs: Mapping[str, np.ndarray], dt: float, slowest: float | None = None
                 ) -> str | None:
    """What a record's clock looks like where every channel (two or more) runs one lag from the ground in the low band:
    below half the channels' lowest dominant frequency a structure's floors follow the ground (a one-degree-of-freedom's
    phase at f1 / 2 is 0.09 rad at 30 % damping), so the rules of hysid.screening.record_clock apply with ag as every
    floor's prediction, no model needed, and the lag searched within a whole period of the band (healthy records of
    the paper's and a yielding building: lags of -0.09 to +0.12 s at correlations of 0.67-0.99; 0.2-1.5 s late or
    early read within 0.05 s, 2 s on 30 s records; but 3 of a reviewer's 600 healthy records, heavily damped or
    yielding, read 0.18-0.71 s: a note, not a refusal); None elsewhere."""
    from hysid import faults
    if len(outputs) < 2:
        return None
    if slowest is None:   # the channels' lowest dominant frequency, unless the caller has it
        slowest = min(faults.dominant_frequency(x, dt) for x in outputs.values())
    if not math.isfinite(slowest):
        return None
    band = faults.LOW_BAND * slowest
    found = faults.shared_low_band_lag(outputs, {c: ag for c in outputs}, dt, band,
                                       max(faults.LOW_CLOCK_LAG, faults.LOW_CLOCK_PERIODS / slowest), reach=1.0)
    return None if found is None else faults.low_band_clock(found, band, "the ground")


def exchanged_by_shape(est: ModalEstimate) -> tuple[str, str, str] | None:
    """Two channels a[i], a[j] whose exchange alone puts the first mode's amplitudes in the order of their floors
    (SHAPE_ORDER_TOLERANCE), and why, where that order is broken: (lower channel, upper channel, the sentence); None
    where it holds, or where it cannot be read: fewer than three channels, no mode, a first mode whose shape changes
    sign at the measured floors (a higher mode taken for the first, the first below the band), an MPC below
    SHAPE_ORDER_MPC, no single exchange that mends it, or a second mode that does not confirm it (below). Needs no
    model: a start fitted to exchanged channels (from the masses alone) predicts them exchanged. Floors whose second
    mode has one sign (a[1] and a[2] of most buildings) are not told exchanged from a gain error: not named."""
    return _exchanged(est.modes, est.channels)


def _exchanged(modes: list[Mode], channels: list[str]) -> tuple[str, str, str] | None:
    """exchanged_by_shape of these modes at these channels (identify_modes reads it before its estimate is made)."""
    from hysid.station import OUTPUT_NAME, output_level
    if len(channels) < 3 or not modes or not all(OUTPUT_NAME.match(c) for c in channels):
        return None   # floors' order needs floors: channels named otherwise have none
    mode = modes[0]
    channels = sorted(channels, key=output_level)
    phi = np.array([mode.shape[c] for c in channels])
    if mode.mpc < SHAPE_ORDER_MPC or not (np.all(phi > 0) or np.all(phi < 0)):
        return None
    phi = np.abs(phi) / np.max(np.abs(phi))

    def ordered(x: np.ndarray) -> bool:
        # each floor up at least the one below less the tolerance of the two's larger (not of the largest alone: one
        # channel scaled 100 times leaves the others within an absolute tolerance of the mode's largest, in any order)
        return bool(np.all(np.diff(x) > -SHAPE_ORDER_TOLERANCE * np.maximum(x[1:], x[:-1])))
    if ordered(phi):
        return None
    mends = []
    for i in range(phi.size):
        for j in range(i + 1, phi.size):
            y = phi.copy()
            y[[i, j]] = y[[j, i]]
            if ordered(y):
                mends.append((i, j))
    if len(mends) != 1:
        return None
    i, j = mends[0]
    # the second mode confirms it: the exchange must also leave it the one change of sign a shear building's second
    # mode has, where it showed more; and the first mode found must be the building's (the second found at least
    # SHAPE_SECOND_RATIO times its frequency: a short record's second and third modes, its first not found, are 1.6
    # apart and read as exchanged; a single channel at twice or half its gain breaks the first mode's order too, but
    # no mode's signs)
    second = modes[1] if len(modes) > 1 else None
    if second is None or second.mpc < SHAPE_ORDER_MPC or second.frequency < SHAPE_SECOND_RATIO * mode.frequency:
        return None
    psi = np.array([second.shape[c] for c in channels])
    swapped = psi.copy()
    swapped[[i, j]] = swapped[[j, i]]
    if not (_sign_changes(psi) > 1 >= _sign_changes(swapped)):
        return None
    lower, upper = channels[i], channels[j]
    return lower, upper, (f"{lower} and {upper} exchanged: the first mode ({mode.frequency:.3g} Hz) reads {phi[i]:.2f} "
                          f"of its largest amplitude at {lower} and {phi[j]:.2f} at {upper}, a floor above it, where a "
                          "shear building's first mode grows with height, and the second mode "
                          f"({second.frequency:.3g} Hz) changes sign {_sign_changes(psi)} times up the floors "
                          "measured, where a shear building's changes once; exchanged, both are a shear building's: "
                          "the two channels' cables or labels exchanged")


def _sign_changes(shape: np.ndarray) -> int:
    """Changes of sign along a shape (by floor), its entries below a tenth of its largest left out (a node's)."""
    big = shape[np.abs(shape) >= 0.1 * np.max(np.abs(shape))]
    return int(np.count_nonzero(np.diff(np.sign(big)) != 0))


def identify_modes(ag: np.ndarray, outputs: dict[str, np.ndarray], dt: float, *, fmax: float | None = None,
                   max_modes: int | None = None, windows: bool = True, window: float | None = None,
                   max_damping: float = 0.3, tolerance: float = 1.0, refine: bool = True,
                   check_channels: bool = True) -> ModalEstimate:
    """The modes of a structure from one record: ground acceleration `ag` and absolute accelerations `outputs`
    (by channel name), sampled every `dt` s, in m/s2; with the first mode in moving windows (`windows`). With
    `check_channels`, the channels that are no response are left out first (channels_left_out).

    `tolerance` widens every stability tolerance by that factor (frequency, damping, 1 - MAC): the module's
    rules are for a linear structure under one input; a real record (a nonlinear structure, several supports)
    may need 2-3, and the reader should know it was asked for (it is in `rule`)."""
    t0 = time.perf_counter()
    max_modes = _check_options(max_modes, max_damping)
    tolerance = _check_tolerance(tolerance)
    # the matrices are small (a few hundred columns): threaded BLAS gains nothing on them, and on a loaded
    # machine its spinning threads made one QR 10 times slower (measured: 0.03 s alone, 0.1-0.5 s threaded)
    with single_threaded_blas():
        checked = channels_left_out(ag, outputs, dt) if check_channels else ChannelCheck({}, [], None)
        left_out = checked.left_out
        outputs = {c: x for c, x in outputs.items() if c not in left_out}
        setup = _setup(ag, outputs, dt, fmax)
        modes, stable, orders, s = _identify(setup.u, setup.y, setup.dt, setup.scale, setup.channels, setup.fmax,
                                             max_modes, max_damping, BLOCK_ROWS, 1.0, tolerance)
        order, rule = _choose_order(stable, orders)
        if tolerance != 1:
            rule += f" (stability tolerances widened {tolerance:g} times)"
        if checked.unrelated and (not modes or checked.clock):
            # no test relates a channel to the input, and no mode is stable or every channel runs one lag from the
            # ground: the data are refused
            raise UnrelatedRecord(checked.unrelated)
        notes = list(checked.notes)
        clock = None
        if checked.clock and not checked.unrelated:
            clock = (f"{checked.clock}; unless a heavily damped or yielding structure's own phase reads so, which no "
                     "model tells apart here (hysid identify compares the start's prediction)")
            notes.append(clock)
        if checked.unrelated:
            from hysid.result import plural
            notes.append(f"no relation test relates a channel to the input ({checked.unrelated}), but "
                         f"{plural(len(modes), 'mode')} {'is' if len(modes) == 1 else 'are'} stable: the record is "
                         "kept")
        refined, explained = False, math.nan
        if modes and refine:
            modes, note, explained = _refine(setup, modes, max_damping)
            modes.sort(key=lambda m: m.frequency)
            refined = not note
            notes += [note] if note else []
        if not modes:
            notes.append("no mode is stable in enough orders: the record may not excite the structure above its "
                         "noise, or the input-output relation is not that of a linear structure under this input")
        exchanged = _exchanged(modes, setup.channels) if check_channels else None
        if exchanged:
            notes.append(exchanged[2])
        duration = dt * (setup.ag.size - 1)
        fmin = MIN_CYCLES / duration
        if not (explained >= REFINE_EXPLAINED):
            # what the modes leave may be a mode below the band, which a short record cannot hold (an isolation
            # layer's 1 Hz in 4 s: the next mode up was then read as the first)
            notes.append(f"no mode below {fmin:.3g} Hz was sought (a mode must complete {MIN_CYCLES} cycles in the "
                         f"record's {duration:.3g} s): a lower one, such as an isolation layer's, needs a longer "
                         "record")
        found, length = [], math.nan
        if windows:
            first = modes[0] if modes else None
            length = window if window is not None else default_window(first.frequency if first else None,
                                                                      dt * (setup.ag.size - 1))
            found = _windows(setup, length, 0.5 * length, max_modes, max_damping, first, tolerance)
            if not found:
                notes.append(f"no window of {length:g} s held a stable first mode")
    return ModalEstimate(modes, setup.channels, order, rule, orders, found, time.perf_counter() - t0, setup.fmax,
                         setup.q, s, float(length), notes, refined, explained, fmin, left_out, clock)


def moving_windows(ag: np.ndarray, outputs: dict[str, np.ndarray], dt: float, *, window: float | None = None,
                   step: float | None = None, fmax: float | None = None, max_modes: int | None = None,
                   max_damping: float = 0.3, tolerance: float = 1.0, check_channels: bool = True
                   ) -> list[WindowMode]:
    """The first mode in windows through the record (default length: `default_window` of the whole record's
    first mode; default step half a window); windows without a stable mode are left out, and with
    `check_channels` the channels that are no response (channels_left_out)."""
    max_modes = _check_options(max_modes, max_damping)
    tolerance = _check_tolerance(tolerance)
    with single_threaded_blas():   # as in identify_modes
        if check_channels:
            left_out = channels_left_out(ag, outputs, dt).left_out
            outputs = {c: x for c, x in outputs.items() if c not in left_out}
        setup = _setup(ag, outputs, dt, fmax)
        # the whole record's first mode: the default window's length and the mode the windows follow
        modes, _, _, _ = _identify(setup.u, setup.y, setup.dt, setup.scale, setup.channels, setup.fmax,
                                   max_modes, max_damping, BLOCK_ROWS, 1.0, tolerance)
        first = modes[0] if modes else None
        if window is None:
            window = default_window(first.frequency if first else None, dt * (setup.ag.size - 1))
        return _windows(setup, window, 0.5 * window if step is None else step, max_modes, max_damping, first,
                        tolerance)
