"""An identification problem: building (initial guess), records with their measured channels, parameters,
bounds, noise and a Gaussian prior."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from hysid.building import OUTPUT_ARRAYS, PARAMETER_ARRAYS, Building, BuildingError, parse_name
from hysid.fmuconfig import default_bounds, strict_lower_bounds
from hysid.records import GroundMotion, RecordError, check_samples

#: default bounds by parameter array; a lower bound in STRICT is exclusive (k, c > 0): fmu/config.h's domain table
DEFAULT_BOUNDS: dict[str, tuple[float, float]] = default_bounds()
STRICT = strict_lower_bounds()
#: the paper's 14 parameters for a building whose story 1 is the isolator
PAPER_PARAMETERS = [f"k[{i}]" for i in range(1, 6)] + [f"c[{i}]" for i in range(1, 6)] + \
    ["alpha[1]", "beta[1]", "gamma[1]", "n[1]"]
#: the prior of the CLI, the demo and the service: each identified parameter's design value known to
#: within a relative standard deviation of 30 % (see the README, "Prior information")
DEFAULT_PRIOR = 0.3
#: the fewest samples of a record that the data checks take (hysid.identification.identify with Options.screen): with
#: fewer they cannot tell a response from noise, and called the paper's own response at 50 samples per second (31
#: samples, 0.6 s) unrelated to its input, where 51 (1 s) converged; the residual analysis and the AR noise model's
#: orders need as many
MIN_SAMPLES = 64


def check_length(problem: Problem) -> None:
    """ProblemError naming the first record shorter than MIN_SAMPLES (the data checks' fewest)."""
    for i, e in enumerate(problem.experiments):
        rec = e.record
        if rec.ag.size < MIN_SAMPLES:
            least = (MIN_SAMPLES - 1) * rec.dt
            raise ProblemError(f"record {i + 1} ({rec.name}) has {rec.ag.size} samples ({rec.duration:g} s); a "
                               f"record is identified from at least {MIN_SAMPLES} samples ({least:g} s at its step): "
                               "the data checks cannot tell a response from noise in fewer")


class ProblemError(ValueError):
    """An identification problem that cannot be posed; the message names the problem."""


@dataclass
class Experiment:
    """One record of the structure: its ground motion, the measured channels and their noise.

    `noise[c]` is channel c's noise standard deviation in its units, or None where it is unknown
    and estimated with the parameters (its variance marginalized under a Jeffreys prior).
    """

    record: GroundMotion
    measured: dict[str, np.ndarray]
    noise: dict[str, float | None]

    @property
    def channels(self) -> list[str]:
        """Measured channel names, in order."""
        return list(self.measured)

    @property
    def samples(self) -> int:
        """Samples per channel."""
        return int(self.record.ag.size)

    def data(self) -> np.ndarray:
        """Measured samples, samples by row, channels by column."""
        return np.column_stack([self.measured[c] for c in self.channels])


@dataclass
class Prior:
    """A Gaussian prior of the identified parameters in their own units: mean and covariance.

    A parameter without prior information has an infinite variance (and no covariance).
    """

    names: list[str]
    mean: np.ndarray
    cov: np.ndarray

    def __post_init__(self) -> None:
        self.mean = np.asarray(self.mean, float).ravel()
        self.cov = np.asarray(self.cov, float)
        p = len(self.names)
        if self.mean.shape != (p,) or self.cov.shape != (p, p):
            raise ProblemError(f"prior: {p} names need a mean of {p} values and a {p} x {p} covariance")
        if not np.all(np.isfinite(self.mean)):
            raise ProblemError("prior: the mean must be finite")
        var = np.diag(self.cov)
        if np.any(np.isnan(self.cov)) or np.any(var <= 0):
            raise ProblemError("prior: every variance must be > 0 (infinite for no information)")
        flat = ~np.isfinite(var)
        off = self.cov.copy()
        np.fill_diagonal(off, 0.0)
        if np.any(off[flat, :] != 0) or np.any(off[:, flat] != 0) or np.any(~np.isfinite(off)):
            raise ProblemError("prior: a parameter without prior information cannot be correlated")
        finite = ~flat
        if finite.any():
            block = self.cov[np.ix_(finite, finite)]
            if not np.allclose(block, block.T, rtol=1e-10, atol=0):
                raise ProblemError("prior: the covariance must be symmetric")
            # definiteness is a property of the correlation matrix: in the parameters' units the eigenvalues
            # span the squares of their scales (N/m and a dimensionless alpha), and round-off of the largest
            # swamps the smallest
            d = np.sqrt(np.diag(block))
            try:
                np.linalg.cholesky((block + block.T) / 2 / np.outer(d, d))
            except np.linalg.LinAlgError:
                raise ProblemError("prior: the covariance must be positive definite") from None

    @classmethod
    def independent(cls, names: list[str], mean: np.ndarray, std: np.ndarray) -> Prior:
        """Independent parameters with standard deviations `std` (inf: no information)."""
        std = np.asarray(std, float)
        return cls(list(names), mean, np.diag(np.where(np.isfinite(std), std ** 2, np.inf)))

    @property
    def std(self) -> np.ndarray:
        """Prior standard deviations (inf where there is no information)."""
        return np.sqrt(np.diag(self.cov))

    def precision(self, scale: np.ndarray) -> np.ndarray:
        """Inverse covariance of the scaled parameters value / scale (zero rows without information)."""
        finite = np.isfinite(np.diag(self.cov))
        out = np.zeros_like(self.cov)
        if finite.any():
            block = self.cov[np.ix_(finite, finite)] / np.outer(scale[finite], scale[finite])
            out[np.ix_(finite, finite)] = np.linalg.inv(block)
        return (out + out.T) / 2

    def to_dict(self) -> dict:
        """JSON-ready: mean and std by name, and the correlation matrix."""
        std = self.std
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = self.cov / np.outer(std, std)
        corr = np.where(np.isfinite(corr), corr, 0.0)
        np.fill_diagonal(corr, 1.0)
        return {"mean": dict(zip(self.names, map(float, self.mean))),
                "std": {n: (float(s) if math.isfinite(s) else None) for n, s in zip(self.names, std)},
                "correlation": corr.tolist()}


def name_values(text: str | None, what: str, form: str = "name=value") -> dict[str, str]:
    """Parse "name=value,name=value" (names may hold brackets); ProblemError naming `what` otherwise."""
    out: dict[str, str] = {}
    for item in filter(None, (t.strip() for t in (text or "").split(","))):
        name, sep, value = item.partition("=")
        if not sep or not name.strip() or not value.strip():
            raise ProblemError(f"{what}: expected {form}, got {item!r}")
        out[name.strip()] = value.strip()
    return out


def _prior_std(text: str | float, name: str, value: float) -> float:
    """One prior std: a number (or "30%") is relative to the value, "+-X" is absolute."""
    if isinstance(text, bool):
        raise ProblemError(f"prior of {name}: expected a number, got {text!r}")
    if isinstance(text, (int, float)):
        rel, absolute = float(text), None
    else:
        s = str(text).strip()
        try:
            if s.startswith("+-") or s.startswith("±"):
                rel, absolute = None, float(s.lstrip("+-±").strip())
            elif s.endswith("%"):
                rel, absolute = float(s[:-1]) / 100.0, None
            else:
                rel, absolute = float(s), None
        except ValueError:
            raise ProblemError(f"prior of {name}: expected a relative std like 0.3 or 30%, or an absolute one "
                               f"like +-0.05, got {text!r}") from None
    if absolute is not None:
        if not (math.isfinite(absolute) and absolute > 0):
            raise ProblemError(f"prior of {name}: the absolute std must be a positive number, got {absolute}")
        return absolute
    if not (math.isfinite(rel) and rel > 0):
        raise ProblemError(f"prior of {name}: the relative std must be a positive number, got {rel}")
    if value == 0:
        raise ProblemError(f"prior of {name}: a relative std of a parameter whose value is 0 means nothing; "
                           "give it as an absolute std, e.g. +-0.1")
    return rel * abs(value)


def parse_prior(spec, names: list[str], values: np.ndarray) -> Prior | None:
    """A prior centred on `values` from its user form.

    None or "none": no prior (maximum likelihood). A number (or "30%"): that relative std for every
    parameter. A mapping, or the text "k[1]=0.3,alpha[1]=+-0.05": per parameter, relative (a number or
    "30%") or absolute ("+-X" in the parameter's units); parameters it does not name get no prior.
    A Prior is returned as it is (after checking its names).
    """
    if spec is None or (isinstance(spec, str) and spec.strip().lower() == "none"):
        return None
    if isinstance(spec, Prior):
        if list(spec.names) != list(names):
            raise ProblemError(f"prior is for {spec.names}, the parameters identified are {names}")
        return spec
    values = np.asarray(values, float)
    if isinstance(spec, str) and "=" not in spec:
        spec = spec.strip()
        per = {n: spec for n in names}
    elif isinstance(spec, (int, float)) and not isinstance(spec, bool):
        per = {n: spec for n in names}
    elif isinstance(spec, str):
        per = name_values(spec, "prior", "name=std")
    elif isinstance(spec, Mapping):
        per = dict(spec)
    else:
        raise ProblemError(f"prior: expected none, a number, 'name=std,...' or a mapping, got {type(spec).__name__}")
    for name in per:
        if name not in names:
            raise ProblemError(f"prior given for {name!r}, which is not identified")
    std = np.array([_prior_std(per[n], n, v) if n in per else math.inf for n, v in zip(names, values)])
    return Prior.independent(names, values, std)


@dataclass
class Problem:
    """What to identify from what: use Problem.create, which checks everything."""

    building: Building
    experiments: list[Experiment]
    identify: list[str]
    bounds: dict[str, tuple[float, float]]
    prior: Prior | None = None
    scale: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        x0 = self.initial_values()
        # scaled parameters theta = value / scale: order one, so that the sensitivity matrix is balanced
        scale = np.where(x0 != 0, np.abs(x0), 1.0)
        if self.prior is not None and list(self.prior.names) == list(self.identify):
            # no scale below the prior's std: a start at a value that collapsed toward zero (a damper at its bound in
            # a monitor's posterior, 5e-17 N s/m) would stretch that parameter by orders of magnitude, and the fit
            # from there stalls (lambda raised 16 times at the first step)
            sd = np.sqrt(np.diag(self.prior.cov))
            scale = np.where(np.isfinite(sd) & (sd > scale), sd, scale)
        self.scale = scale

    @classmethod
    def create(cls, building: Building, record: GroundMotion | Sequence[GroundMotion],
               measured: Mapping[str, np.ndarray] | Sequence[Mapping[str, np.ndarray]], identify: list[str],
               bounds: Mapping[str, tuple[float, float]] | None = None,
               noise: Mapping[str, float] | Sequence[Mapping[str, float] | None] | None = None,
               prior=None) -> Problem:
        """Check and build a problem.

        `record` is one GroundMotion or a list of them (several records of one structure, one parameter
        set); `measured` maps FMU output names ("a[1]", "x[3]", ...) to samples at the record's times,
        one mapping per record; `bounds` overrides the defaults by name; `noise` gives channels' noise
        standard deviations in their units (one mapping for every record, or one per record); a channel
        without one has its noise level estimated with the parameters. `prior` is anything
        `parse_prior` takes, centred on the building's values. Raises ProblemError naming the first
        thing that is wrong.
        """
        records = [record] if isinstance(record, GroundMotion) else list(record) if \
            isinstance(record, Sequence) else [record]
        if not records:
            raise ProblemError("no record")
        for i, rec in enumerate(records):
            if not isinstance(rec, GroundMotion):
                raise ProblemError(f"record {i + 1} must be a GroundMotion")
        many = len(records) > 1
        measured_list = [measured] if isinstance(measured, Mapping) else list(measured)
        if len(measured_list) != len(records):
            raise ProblemError(f"{len(records)} records but {len(measured_list)} sets of measured channels")
        shared = noise is None or isinstance(noise, Mapping)
        if shared:
            noise_list = [noise] * len(records)
        else:
            noise_list = list(noise)
            if len(noise_list) != len(records):
                raise ProblemError(f"{len(records)} records but {len(noise_list)} sets of noise levels")
        levels = building.levels
        experiments = []
        for i, (rec, meas, nz) in enumerate(zip(records, measured_list, noise_list)):
            where = f" of record {i + 1}" if many else ""
            experiments.append(_experiment(rec, meas, nz, levels, where, check_names=not (shared and many)))
        if shared and many:
            for name in (noise or {}):
                if not any(name in e.measured for e in experiments):
                    raise ProblemError(f"noise level given for {name!r}, which no record measures")
        names = list(dict.fromkeys(identify))
        if not identify:
            raise ProblemError("no parameters to identify")
        if len(names) != len(identify):
            raise ProblemError("a parameter is named twice in the list to identify")
        for name in names:
            try:
                parse_name(name, levels, PARAMETER_ARRAYS)
            except BuildingError as exc:
                raise ProblemError(f"parameter to identify: {exc}") from None
        all_bounds, initial = {}, building.parameters()
        for name in names:
            lo, hi = DEFAULT_BOUNDS[name.split("[")[0]]
            if bounds and name in bounds:
                try:
                    lo, hi = (float(v) for v in bounds[name])
                except (TypeError, ValueError):
                    raise ProblemError(f"bounds of {name}: need two numbers [lower, upper], got "
                                       f"{bounds[name]!r}") from None
            if not lo < hi or math.isnan(lo) or math.isnan(hi):
                raise ProblemError(f"bounds of {name}: need lower < upper, got [{lo}, {hi}]")
            value = initial[name]
            if not lo <= value <= hi:
                raise ProblemError(f"initial value {name} = {value} lies outside its bounds [{lo}, {hi}]")
            all_bounds[name] = (lo, hi)
        for name in (bounds or {}):
            if name not in names:
                raise ProblemError(f"bounds given for {name!r}, which is not identified")
        values = np.array([initial[n] for n in names])
        return cls(building, experiments, names, all_bounds, parse_prior(prior, names, values))

    # ---- one record (the common case) ----
    def _single(self) -> Experiment:
        if len(self.experiments) != 1:
            raise ProblemError(f"the problem has {len(self.experiments)} records: use problem.experiments")
        return self.experiments[0]

    @property
    def record(self) -> GroundMotion:
        """The record of a one-record problem."""
        return self._single().record

    @property
    def measured(self) -> dict[str, np.ndarray]:
        """The measured channels of a one-record problem."""
        return self._single().measured

    @property
    def channels(self) -> list[str]:
        """Measured channel names of a one-record problem, in order."""
        return self._single().channels

    def data(self) -> np.ndarray:
        """Measured samples of a one-record problem, samples by row, channels by column."""
        return self._single().data()

    # ---- parameters ----
    def initial_values(self) -> np.ndarray:
        """Initial guesses of the identified parameters (the building's values)."""
        p = self.building.parameters()
        return np.array([p[n] for n in self.identify])

    def scaled_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the scaled parameters; exclusive lower bounds moved just inside."""
        lo = np.array([self.bounds[n][0] for n in self.identify]) / self.scale
        hi = np.array([self.bounds[n][1] for n in self.identify]) / self.scale
        strict = np.array([n.split("[")[0] in STRICT for n in self.identify])
        lo = np.where(strict & (lo == 0.0), 1e-9, lo)
        return lo, hi

    def building_with(self, values: np.ndarray) -> Building:
        """The building with the identified parameters set to `values`."""
        return self.building.with_values(dict(zip(self.identify, map(float, values))))

    def window(self, duration: float) -> Problem:
        """The same problem on the first `duration` seconds of each record (whole records that are shorter)."""
        experiments = []
        for e in self.experiments:
            n = min(e.samples, int(round(duration / e.record.dt)) + 1)
            rec = GroundMotion(e.record.ag[:n], e.record.dt, e.record.name, e.record.t0)
            experiments.append(Experiment(rec, {c: v[:n] for c, v in e.measured.items()}, dict(e.noise)))
        return Problem(self.building, experiments, self.identify, self.bounds, self.prior)


def _experiment(record: GroundMotion, measured: Mapping[str, np.ndarray], noise: Mapping[str, float] | None,
                levels: int, where: str, check_names: bool = True) -> Experiment:
    if not measured:
        raise ProblemError(f"no measured channels{where}")
    clean: dict[str, np.ndarray] = {}
    for name, values in measured.items():
        try:
            parse_name(name, levels, OUTPUT_ARRAYS)
        except BuildingError:
            raise ProblemError(f"measured channel {name!r}{where}: the model has no such output; it has "
                               f"{', '.join(f'{a}[1..{levels}]' for a in OUTPUT_ARRAYS)}") from None
        arr = np.asarray(values, dtype=float).ravel()
        if arr.size != record.ag.size:
            raise ProblemError(f"measured channel {name!r}{where} has {arr.size} samples, the record {record.ag.size}")
        try:
            check_samples(arr, f"measured channel {name!r}{where}")
        except RecordError as exc:
            raise ProblemError(str(exc)) from None
        # a channel of zeros is kept: the data checks call it dead and leave it out, as a constant one (hysid.screening)
        clean[name] = arr
    sigma: dict[str, float | None] = {}
    for name in clean:
        s = noise.get(name) if noise else None
        if s is not None:
            try:
                s = float(s)
            except (TypeError, ValueError):
                raise ProblemError(f"noise level of {name!r}{where} must be a positive number, got {s!r}") from None
            if not (math.isfinite(s) and s > 0):
                raise ProblemError(f"noise level of {name!r}{where} must be a positive number, got {s}")
        sigma[name] = s
    for name in (noise or {}) if check_names else ():
        if name not in clean:
            raise ProblemError(f"noise level given for {name!r}{where}, which is not measured")
    return Experiment(record, clean, sigma)


def add_noise(response: dict[str, np.ndarray], fraction: float, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Add Gaussian white noise of standard deviation `fraction` times each channel's RMS."""
    return {name: v + fraction * np.sqrt(np.mean(v ** 2)) * rng.standard_normal(v.size) for name, v in response.items()}


def default_parameters(building: Building) -> list[str]:
    """Every stiffness and damping, and alpha, beta, gamma, n of each nonlinear story."""
    N = building.levels
    names = [f"k[{i + 1}]" for i in range(N)] + [f"c[{i + 1}]" for i in range(N)]
    for i in building.nonlinear_stories():
        names += [f"{a}[{i + 1}]" for a in ("alpha", "beta", "gamma", "n")]
    return names


def parse_bounds(text: str | None) -> dict[str, tuple[float, float]]:
    """--bounds "alpha[1]=0:1,k[1]=1e3:" into {name: (lower, upper)}; an empty side is unbounded."""
    bounds = {}
    for name, value in name_values(text, "--bounds").items():
        lo, sep, hi = value.partition(":")
        try:
            bounds[name] = (float(lo) if lo else -np.inf, float(hi) if hi else np.inf)
        except ValueError:
            raise ProblemError(f"--bounds {name}: expected lower:upper numbers, got {value!r}") from None
        if not sep:
            raise ProblemError(f"--bounds {name}: expected lower:upper, got {value!r}")
    return bounds


def parse_noise(text: str | None) -> dict[str, float]:
    """--noise "a[1]=0.05,a[2]=0.04": noise standard deviation of each channel in its units."""
    try:
        return {n: float(v) for n, v in name_values(text, "--noise").items()}
    except ValueError as exc:
        raise ProblemError(f"--noise: {exc}") from None
