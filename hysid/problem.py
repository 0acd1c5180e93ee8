"""An identification problem: building (initial guess), record, measured channels, parameters, bounds, noise."""

from __future__ import annotations

import math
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


class ProblemError(ValueError):
    """An identification problem that cannot be posed; the message names the problem."""


@dataclass
class Problem:
    """What to identify from what: use Problem.create, which checks everything."""

    building: Building
    record: GroundMotion
    measured: dict[str, np.ndarray]
    identify: list[str]
    bounds: dict[str, tuple[float, float]]
    noise: dict[str, float]
    scale: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        x0 = self.initial_values()
        # scaled parameters theta = value / scale: order one, so that the sensitivity matrix is balanced
        self.scale = np.where(x0 != 0, np.abs(x0), 1.0)

    @classmethod
    def create(cls, building: Building, record: GroundMotion, measured: dict[str, np.ndarray],
               identify: list[str], bounds: dict[str, tuple[float, float]] | None = None,
               noise: dict[str, float] | None = None) -> Problem:
        """Check and build a problem.

        `measured` maps FMU output names ("a[1]", "x[3]", ...) to samples at the record's times;
        `bounds` overrides the defaults by name; `noise` gives each channel's noise standard
        deviation in its units (default: the channel's RMS, i.e. equal relative noise).
        Raises ProblemError naming the first thing that is wrong.
        """
        if not isinstance(record, GroundMotion):
            raise ProblemError("record must be a GroundMotion")
        if not measured:
            raise ProblemError("no measured channels")
        if not identify:
            raise ProblemError("no parameters to identify")
        levels = building.levels
        clean: dict[str, np.ndarray] = {}
        for name, values in measured.items():
            try:
                parse_name(name, levels, OUTPUT_ARRAYS)
            except BuildingError:
                raise ProblemError(f"measured channel {name!r}: the model has no such output; it has "
                                   f"{', '.join(f'{a}[1..{levels}]' for a in OUTPUT_ARRAYS)}") from None
            arr = np.asarray(values, dtype=float).ravel()
            if arr.size != record.ag.size:
                raise ProblemError(f"measured channel {name!r} has {arr.size} samples, the record {record.ag.size}")
            try:
                check_samples(arr, f"measured channel {name!r}")
            except RecordError as exc:
                raise ProblemError(str(exc)) from None
            if not np.any(arr != 0):
                raise ProblemError(f"measured channel {name!r} is identically zero")
            clean[name] = arr
        names = list(dict.fromkeys(identify))
        if len(names) != len(identify):
            raise ProblemError("a parameter is named twice in the list to identify")
        for name in names:
            try:
                parse_name(name, levels, PARAMETER_ARRAYS)
            except BuildingError as exc:
                raise ProblemError(f"parameter to identify: {exc}") from None
        all_bounds = {}
        for name in names:
            lo, hi = DEFAULT_BOUNDS[name.split("[")[0]]
            if bounds and name in bounds:
                lo, hi = (float(v) for v in bounds[name])
            if not lo < hi or math.isnan(lo) or math.isnan(hi):
                raise ProblemError(f"bounds of {name}: need lower < upper, got [{lo}, {hi}]")
            value = building.parameters()[name]
            if not lo <= value <= hi:
                raise ProblemError(f"initial value {name} = {value} lies outside its bounds [{lo}, {hi}]")
            all_bounds[name] = (lo, hi)
        for name in (bounds or {}):
            if name not in names:
                raise ProblemError(f"bounds given for {name!r}, which is not identified")
        sigma = {}
        for name, arr in clean.items():
            s = float(noise[name]) if noise and name in noise else float(np.sqrt(np.mean(arr ** 2)))
            if not (math.isfinite(s) and s > 0):
                raise ProblemError(f"noise level of {name!r} must be a positive number, got {s}")
            sigma[name] = s
        for name in (noise or {}):
            if name not in clean:
                raise ProblemError(f"noise level given for {name!r}, which is not measured")
        return cls(building, record, clean, names, all_bounds, sigma)

    @property
    def channels(self) -> list[str]:
        """Measured channel names, in order."""
        return list(self.measured)

    def initial_values(self) -> np.ndarray:
        """Initial guesses of the identified parameters (the building's values)."""
        p = self.building.parameters()
        return np.array([p[n] for n in self.identify])

    def data(self) -> np.ndarray:
        """Measured samples, samples by row, channels by column."""
        return np.column_stack([self.measured[c] for c in self.channels])

    def weights(self) -> np.ndarray:
        """1 / noise standard deviation of each channel."""
        return np.array([1.0 / self.noise[c] for c in self.channels])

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


def add_noise(response: dict[str, np.ndarray], fraction: float, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Add Gaussian white noise of standard deviation `fraction` times each channel's RMS."""
    return {name: v + fraction * np.sqrt(np.mean(v ** 2)) * rng.standard_normal(v.size) for name, v in response.items()}
