"""Measured floor accelerations that hysid's model cannot reproduce, one departure from it at a time, each
with a size whose value 0 gives the model's own response: data for tests and benchmarks of
identification under model error (issue 15, point 7).

Every generator takes a Building and a GroundMotion and returns {"a[1]": ..., "a[N]": ...}, the absolute
floor accelerations at the record's samples. The structural departures (unmodelled damping, a coupling
spring) and the digitizer are integrated by hysid.reference (scipy DOP853, not the FMU), with ag
reconstructed between samples as the FMU does by default (the not-a-knot cubic spline); the noises are
added to the FMU's response; the finite-element structure is OpenSees' (hysid.opensees). Everything
random is drawn from the seed given.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import partial

import numpy as np
from scipy import linalg, signal

from hysid.building import PARAMETER_ARRAYS, Building
from hysid.opensees import opensees_response
from hysid.records import GroundMotion
from hysid.reference import LinearForces, reference_response
from hysid.simulator import Simulator

#: DOP853's tolerances for the departures it integrates: its error is then below 1e-9 relative on the
#: paper's building (5.6e-8 at rtol 1e-10), under the FMU's former RK4 at its default hmax (about 1e-7,
#: docs/performance.md), at no greater cost
RTOL, ATOL = 1e-12, 1e-15
#: the kinds of sensor noise: white (the control), AR(1), band-limited (white through a Butterworth band-pass)
NOISE_KINDS = ("white", "ar1", "band")
#: a filtered noise starts after its filter's memory has decayed to this share of its amplitude (stationary)
_MEMORY = 1e-8
#: the most samples of noise one call may draw (channels times samples)
MAX_NOISE_SAMPLES = 50_000_000


class DepartureError(ValueError):
    """A departure that cannot be made as asked; the message names the argument."""


def channels(levels: int) -> list[str]:
    """The measured outputs of a building of `levels` levels: a[1] .. a[N]."""
    return [f"a[{i + 1}]" for i in range(levels)]


def _size(name: str, value: float) -> float:
    """A departure's size, checked: a finite number >= 0."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise DepartureError(f"{name} must be a number, not {value!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise DepartureError(f"{name} must be a finite number >= 0, not {value}")
    return value


def story_assembly(values: np.ndarray) -> np.ndarray:
    """The N by N matrix of story elements of `values` joining level i to level i-1 (level 0 the ground)."""
    K = np.diag(values + np.append(values[1:], 0.0))
    K -= np.diag(values[1:], 1) + np.diag(values[1:], -1)
    return K


def initial_tangent(building: Building) -> np.ndarray:
    """Each story's stiffness at rest, alpha*k + (1 - alpha)*k*A (z' = A*d' there) [N/m]."""
    b = building
    return b.k * (b.alpha + (1 - b.alpha) * b.A)


def stiffness_matrix(building: Building) -> np.ndarray:
    """The stiffness matrix at rest (each story's initial tangent)."""
    return story_assembly(initial_tangent(building))


def damping_matrix(building: Building) -> np.ndarray:
    """The damping matrix of the model's story dampers c."""
    return story_assembly(building.c)


def natural_frequencies(building: Building) -> tuple[np.ndarray, np.ndarray]:
    """Undamped circular frequencies [rad/s] at rest, ascending, and the mass-normalised mode shapes (columns)."""
    w2, shapes = linalg.eigh(stiffness_matrix(building), np.diag(building.m))
    return np.sqrt(w2), shapes


def model_response(building: Building, record: GroundMotion,
                   simulator: Simulator | None = None) -> dict[str, np.ndarray]:
    """What the model itself gives: the FMU's absolute floor accelerations (its default input and step)."""
    names = channels(building.levels)
    if simulator is None:
        with Simulator(building.levels, outputs=names) as sim:
            response = sim.run(building, record)
    else:
        response = simulator.run(building, record)
    return {name: response[name].copy() for name in names}


def _independent(building: Building, record: GroundMotion, extra: LinearForces | None = None,
                 oversample: int = 1, rtol: float = RTOL, atol: float = ATOL) -> np.ndarray:
    """Absolute floor accelerations by DOP853 (hysid.reference), every dt/oversample: samples by row."""
    p = {name: getattr(building, name) for name in PARAMETER_ARRAYS}
    return reference_response(p, record.ag, record.dt, rtol=rtol, atol=atol, kinks=True, extra=extra,
                              oversample=oversample)["a"]


def _by_channel(a: np.ndarray) -> dict[str, np.ndarray]:
    return {name: a[:, j].copy() for j, name in enumerate(channels(a.shape[1]))}


def mass_proportional_damping(building: Building, share: float) -> LinearForces:
    """Rayleigh damping a0*M with a0 = 2*share*omega_1: `share` of critical in the first mode at rest."""
    share = _size("the damping share", share)
    a0 = 2 * share * natural_frequencies(building)[0][0]
    N = building.levels
    return LinearForces(np.zeros((N, N)), a0 * np.diag(building.m))


def unmodelled_damping(building: Building, record: GroundMotion, share: float = 0.02, rtol: float = RTOL,
                       atol: float = ATOL) -> dict[str, np.ndarray]:
    """The building with mass-proportional damping of `share` of critical in its first mode (at rest) on
    top of its story dampers: a force a0*m_i*v_i on each level (v relative to the ground, as Rayleigh
    damping is written), which the accelerometers feel."""
    return _by_channel(_independent(building, record, mass_proportional_damping(building, share), rtol=rtol,
                                    atol=atol))


def coupling_stiffness(building: Building, share: float, span: tuple[int, int] = (2, 4)) -> np.ndarray:
    """The stiffness matrix of a spring joining levels span[0] < span[1] (0 the ground), at least two
    apart, of `share` times the mean initial stiffness of the stories it spans."""
    share = _size("the coupling share", share)
    lower, upper = (int(s) for s in span)
    if not (0 <= lower and upper <= building.levels and upper - lower >= 2):
        raise DepartureError(f"the coupling spring's levels {span} must satisfy 0 <= lower, upper <= "
                             f"{building.levels} and upper - lower >= 2 (a spring across one story is a stiffer "
                             "story, which the model describes)")
    kc = share * float(np.mean(initial_tangent(building)[lower:upper]))
    K = np.zeros((building.levels, building.levels))
    K[upper - 1, upper - 1] += kc
    if lower > 0:
        K[lower - 1, lower - 1] += kc
        K[lower - 1, upper - 1] -= kc
        K[upper - 1, lower - 1] -= kc
    return K


def coupling_spring(building: Building, record: GroundMotion, share: float = 0.05, span: tuple[int, int] = (2, 4),
                    rtol: float = RTOL, atol: float = ATOL) -> dict[str, np.ndarray]:
    """The building with a linear spring between levels `span` (two or more apart: non-shear coupling, a
    brace or a wall over two floors) of `share` of the stiffness of the stories it spans."""
    N = building.levels
    extra = LinearForces(coupling_stiffness(building, share, span), np.zeros((N, N)))
    return _by_channel(_independent(building, record, extra, rtol=rtol, atol=atol))


def noise_filter(kind: str, dt: float, phi: float = 0.8, band: tuple[float, float] = (1.0, 10.0),
                 order: int = 2) -> np.ndarray | None:
    """The filter (second-order sections) that colours white noise: AR(1) e_j = phi*e_(j-1) + w_j, or a
    Butterworth band-pass of `order` between band[0] and band[1] Hz; None for white."""
    if kind == "white":
        return None
    if kind == "ar1":
        if not (math.isfinite(phi) and -1 < phi < 1):
            raise DepartureError(f"the AR(1) coefficient phi must lie in (-1, 1), not {phi}")
        return np.array([[1.0, 0.0, 0.0, 1.0, -phi, 0.0]])
    if kind == "band":
        lo, hi = (float(f) for f in band)
        if not (0 < lo < hi < 0.5 / dt):
            raise DepartureError(f"the noise band {band} Hz must satisfy 0 < low < high < {0.5 / dt:g} Hz "
                                 "(the record's Nyquist frequency)")
        if not (isinstance(order, int) and 1 <= order <= 8):
            raise DepartureError(f"the band-pass order must be a whole number from 1 to 8, not {order!r}")
        return signal.butter(order, [lo, hi], btype="bandpass", fs=1.0 / dt, output="sos")
    raise DepartureError(f"the noise kind must be one of {NOISE_KINDS}, not {kind!r}")


def unit_noise(kind: str, n: int, dt: float, rng: np.random.Generator, phi: float = 0.8,
               band: tuple[float, float] = (1.0, 10.0), order: int = 2) -> np.ndarray:
    """`n` samples of stationary noise of unit variance (see noise_filter), from its first sample on: the
    filter runs through a warm-up until its memory of the start has decayed, and is scaled by its
    exact stationary variance (the energy of its impulse response)."""
    sos = noise_filter(kind, dt, phi, band, order)
    if sos is None:
        return rng.standard_normal(n)
    poles = np.concatenate([np.roots(section[3:]) for section in sos])
    radius = max(float(np.max(np.abs(poles))), _MEMORY)
    memory = max(1, math.ceil(math.log(_MEMORY) / math.log(radius)))
    if n + memory > MAX_NOISE_SAMPLES:
        raise DepartureError(f"{n} samples and a filter memory of {memory} exceed the {MAX_NOISE_SAMPLES} samples "
                             "one call may draw (a band edge too close to 0 Hz?)")
    impulse = signal.sosfilt(sos, np.eye(1, 2 * memory).ravel())
    return signal.sosfilt(sos, rng.standard_normal(n + memory))[memory:] / math.sqrt(float(np.sum(impulse ** 2)))


def add_sensor_noise(clean: Mapping[str, np.ndarray], share: float, rng: np.random.Generator, dt: float,
                     kind: str = "white", **colour) -> dict[str, np.ndarray]:
    """Each channel plus noise of standard deviation `share` times its RMS, of `kind` (see unit_noise; its
    `colour` arguments phi, band, order), drawn channel by channel in order. White noise is exactly
    hysid.problem.add_noise's "p % noise"."""
    share = _size("the noise share", share)
    if sum(v.size for v in clean.values()) > MAX_NOISE_SAMPLES:
        raise DepartureError(f"at most {MAX_NOISE_SAMPLES} noise samples are drawn in one call")
    return {name: v + share * np.sqrt(np.mean(v ** 2)) * unit_noise(kind, v.size, dt, rng, **colour)
            for name, v in clean.items()}


def sensor_noise(building: Building, record: GroundMotion, share: float = 0.05, seed: int | np.random.Generator = 0,
                 kind: str = "ar1", phi: float = 0.8, band: tuple[float, float] = (1.0, 10.0), order: int = 2,
                 simulator: Simulator | None = None) -> dict[str, np.ndarray]:
    """The model's response (the FMU's) plus sensor noise of `kind` at `share` of each channel's RMS:
    coloured (AR(1) of coefficient `phi`, or band-limited to `band` Hz) or white, the control."""
    rng = np.random.default_rng(seed)
    return add_sensor_noise(model_response(building, record, simulator), share, rng, record.dt, kind, phi=phi,
                            band=band, order=order)


def anti_alias_filter(order: int, corner: float, rate: float) -> np.ndarray:
    """A Butterworth low-pass of `order` with its corner at `corner` Hz for signals sampled at `rate` Hz
    (bilinear, corner prewarped), second-order sections; the stand-in of a recorder's analog filter."""
    if not (isinstance(order, int) and 1 <= order <= 12):
        raise DepartureError(f"the anti-alias filter's order must be a whole number from 1 to 12, not {order!r}")
    if not (math.isfinite(corner) and 0 < corner < 0.5 * rate):
        raise DepartureError(f"the anti-alias corner {corner} Hz must lie in (0, {0.5 * rate:g}) Hz, below the "
                             "fine grid's Nyquist frequency")
    return signal.butter(order, corner, fs=rate, output="sos")


def recorder_filter(dt: float, oversample: int, order: int = 4, corner: float | None = None) -> np.ndarray | None:
    """The anti-alias filter of a recorder that samples `oversample` times per record step `dt`: a
    Butterworth low-pass of `order` (0: none, None returned) with its corner at `corner` Hz (default 0.8
    times the record's Nyquist frequency); refuses settings it cannot make."""
    if not (isinstance(oversample, int) and 1 <= oversample <= 1000):
        raise DepartureError(f"oversample must be a whole number from 1 to 1000, not {oversample!r}")
    if isinstance(order, bool) or not (isinstance(order, (int, float, np.number)) and float(order).is_integer()
                                       and order >= 0):
        raise DepartureError(f"the filter order must be a whole number >= 0, not {order!r}")
    if order == 0:
        return None
    return anti_alias_filter(int(order), 0.4 / dt if corner is None else float(corner), oversample / dt)


def digitize(fine: np.ndarray, dt: float, oversample: int, order: int = 4, corner: float | None = None,
             zero_phase: bool = False) -> np.ndarray:
    """What a recorder makes of signals sampled `oversample` times per record step `dt` (samples by row,
    from rest at t = 0): filtered by recorder_filter, then every `oversample`-th sample. The filter is
    causal, as a recorder's analog filter is (at the default corner its phase lag is a delay of about a
    sample); `zero_phase` runs it forwards and backwards instead (gain |H|^2, no lag), as offline
    decimation does (scipy.signal.decimate, MATLAB's decimate)."""
    sos = recorder_filter(dt, oversample, order, corner)
    if sos is not None:
        # causally from rest: the accelerations are 0 up to t = 0
        fine = signal.sosfiltfilt(sos, fine, axis=0) if zero_phase else signal.sosfilt(sos, fine, axis=0)
    return fine[::oversample]


def digitized(building: Building, record: GroundMotion, order: int = 4, corner: float | None = None,
              oversample: int = 10, zero_phase: bool = False, rtol: float = RTOL,
              atol: float = ATOL) -> dict[str, np.ndarray]:
    """The accelerations as a recorder digitizes them (see digitize): computed by DOP853 `oversample` times
    finer than the record's step, anti-alias filtered and decimated to the record's samples."""
    recorder_filter(record.dt, oversample, order, corner)  # bad settings refused before the integration
    fine = _independent(building, record, oversample=oversample, rtol=rtol, atol=atol)
    return _by_channel(digitize(fine, record.dt, oversample, order, corner, zero_phase))


@dataclass(frozen=True)
class Departure:
    """One kind of data beside the model: its generator and the argument that sets its size."""

    name: str
    size_name: str | None  # the generator's argument that the size sets (None: the departure has no size)
    default_size: float | None
    unit: str  # what the size is, read after its value ("0.02 of critical in mode 1")
    description: str
    generator: Callable[..., dict[str, np.ndarray]]
    random: bool = False  # takes a seed


DEPARTURES: dict[str, Departure] = {d.name: d for d in (
    Departure("damping", "share", 0.02, "of critical in mode 1",
              "mass-proportional (Rayleigh a0*M) damping on top of the story dampers", unmodelled_damping),
    Departure("coupling", "share", 0.05, "of the spanned stories' stiffness",
              "a spring between levels 2 and 4 (non-shear coupling)", coupling_spring),
    Departure("white-noise", "share", 0.05, "of each channel's RMS", "white sensor noise (the control)",
              partial(sensor_noise, kind="white"), random=True),
    Departure("ar1-noise", "share", 0.05, "of each channel's RMS", "AR(1) sensor noise, phi = 0.8",
              partial(sensor_noise, kind="ar1"), random=True),
    Departure("band-noise", "share", 0.05, "of each channel's RMS", "sensor noise band-limited to 1-10 Hz",
              partial(sensor_noise, kind="band"), random=True),
    Departure("digitizer", "order", 4, "= the Butterworth's order, corner 0.8 x Nyquist",
              "computed 10x finer, anti-alias filtered causally (a recorder's analog filter) and decimated",
              digitized),
    Departure("zero-phase-digitizer", "order", 4, "= the Butterworth's order, corner 0.8 x Nyquist",
              "computed 10x finer, filtered forwards and backwards (offline decimation) and decimated",
              partial(digitized, zero_phase=True)),
    Departure("opensees", None, None, "",
              "simulated by OpenSees (zeroLength stick, BoucWen, Newmark average acceleration at 1e-3 s)",
              opensees_response),
)}


def measured(kind: str, building: Building, record: GroundMotion, size: float | None = None, seed: int = 0,
             noise: float = 0.0, **options) -> dict[str, np.ndarray]:
    """Measurements with departure `kind` (a key of DEPARTURES) of `size` (default: its default size; 0:
    none), plus, when `noise` > 0, white noise of that share of each channel's RMS (the project's
    "p % noise"), everything random drawn from `seed`. `options` go to the generator."""
    try:
        departure = DEPARTURES[kind]
    except KeyError:
        raise DepartureError(f"unknown departure {kind!r}; the kinds are {list(DEPARTURES)}") from None
    if size is not None:
        if departure.size_name is None:
            raise DepartureError(f"the departure {kind!r} has no size")
        options[departure.size_name] = size
    rng = np.random.default_rng(seed)
    if departure.random:
        options["seed"] = rng
    data = departure.generator(building, record, **options)
    return add_sensor_noise(data, noise, rng, record.dt) if noise else data
