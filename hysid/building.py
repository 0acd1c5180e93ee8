"""The building description: FMU parameter arrays by name, the paper's case, TOML files."""

from __future__ import annotations

import functools
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hysid.fmuconfig import parameter_domains

#: the FMU's parameter arrays, in the order of the modelDescription
PARAMETER_ARRAYS = ("m", "k", "c", "alpha", "beta", "gamma", "n", "A")
#: units of the parameter arrays (beta and gamma are in m^-n, which depends on n)
PARAMETER_UNITS = {"m": "kg", "k": "N/m", "c": "N.s/m", "alpha": "1", "beta": "m^-n", "gamma": "m^-n",
                   "n": "1", "A": "1"}


def parameter_unit(name: str, per_kg: bool = False) -> str:
    """The unit of a parameter by FMU name (k[1]: N/m); `per_kg`: of a structure identified per unit mass (every mass
    1: accelerations fix k/m and c/m, not the mass), k and c per kg of their level's mass ("-" for a ratio)."""
    unit = PARAMETER_UNITS.get(name.split("[")[0], "")
    if unit == "1":  # a ratio or an exponent: shown as a dash, as tables do
        return "-"
    return f"{unit} per kg" if per_kg and name.split("[")[0] in ("k", "c") else unit


def per_unit_mass(m) -> bool:
    """Whether masses `m` are the unit masses of a structure identified per unit mass (all 1)."""
    m = np.asarray(m, float)
    return bool(m.size and np.all(m == 1.0))


PARAMETER_DESCRIPTIONS = {
    "m": "mass of level i",
    "k": "initial stiffness of story i",
    "c": "viscous damping of story i",
    "alpha": "post- to pre-yield stiffness ratio of story i (1 = linear)",
    "beta": "Bouc-Wen beta of story i",
    "gamma": "Bouc-Wen gamma of story i",
    "n": "Bouc-Wen exponent of story i",
    "A": "Bouc-Wen A of story i",
}
#: the FMU's per-level outputs
OUTPUT_ARRAYS = ("a", "x", "v", "z", "fs")
OUTPUT_UNITS = {"a": "m/s2", "x": "m", "v": "m/s", "z": "m", "fs": "N"}
OUTPUT_DESCRIPTIONS = {
    "a": "absolute acceleration of level i",
    "x": "displacement of level i relative to the ground",
    "v": "velocity of level i relative to the ground",
    "z": "Bouc-Wen hysteretic displacement of story i",
    "fs": "restoring force of story i without the viscous part",
}


@functools.cache
def _domain_vectors(levels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lower bounds, whether each is exclusive, and upper bounds of every parameter of a building of
    `levels` levels, in PARAMETER_ARRAYS order (config.h's domains, repeated per level)."""
    domains = [parameter_domains()[name] for name in PARAMETER_ARRAYS]
    return (np.repeat([d.lower for d in domains], levels), np.repeat([d.lower_open for d in domains], levels),
            np.repeat([d.upper for d in domains], levels))


class BuildingError(ValueError):
    """A building description that the model cannot take."""


@dataclass
class Building:
    """A shear building of N levels, level 1 the isolation layer, as the FMU's parameter arrays."""

    m: np.ndarray
    k: np.ndarray
    c: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    gamma: np.ndarray
    n: np.ndarray
    A: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        levels = len(np.atleast_1d(self.m))
        if self.A is None:
            self.A = np.ones(levels)
        for name in PARAMETER_ARRAYS:
            value = np.array(getattr(self, name), dtype=float).ravel()
            if value.size != levels:
                raise BuildingError(f"'{name}' has {value.size} values, 'm' has {levels}: one per level is needed")
            setattr(self, name, value)
        self.validate()

    @property
    def levels(self) -> int:
        """Number of levels N."""
        return int(self.m.size)

    def validate(self) -> None:
        """Raise BuildingError naming the first value the model would refuse (config.h's domains)."""
        if self.levels < 1:
            raise BuildingError("a building needs at least one level")
        lower, lower_open, upper = _domain_vectors(self.levels)
        x = self.vector()
        # one vectorized test for every value
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(x) & np.where(lower_open, x > lower, x >= lower) & (x <= upper)
        if not ok.all():
            j = int(np.argmin(ok))
            name, i, v = PARAMETER_ARRAYS[j // self.levels], j % self.levels, float(x[j])
            if not math.isfinite(v):
                raise BuildingError(f"{name}[{i + 1}] = {v} is not a finite number")
            raise BuildingError(f"{name}[{i + 1}] = {v} {parameter_domains()[name].rule}")

    @classmethod
    def paper(cls, levels: int = 5) -> Building:
        """The seed paper's building (Han & Zhang 2018): isolation story at level 1."""
        def per_story(first: float, rest: float) -> np.ndarray:
            return np.array([first] + [rest] * (levels - 1))
        return cls(m=np.full(levels, 500.0), k=per_story(200e3, 240e3), c=per_story(50.0, 100.0),
                   alpha=per_story(0.2, 1.0), beta=np.full(levels, 0.5), gamma=np.full(levels, 0.5),
                   n=np.full(levels, 2.0), A=np.ones(levels))

    @classmethod
    def yielding(cls, levels: int = 5) -> Building:
        """The paper's building with an isolator that yields at about 1 cm (beta = gamma = 5000 m^-2)."""
        b = cls.paper(levels)
        b.beta[0] = b.gamma[0] = 5000.0
        return b

    @classmethod
    def from_dict(cls, data: dict) -> Building:
        """Build from a mapping of the FMU parameter arrays (`A` optional, default 1)."""
        unknown = set(data) - set(PARAMETER_ARRAYS)
        if unknown:
            raise BuildingError(f"unknown building keys {sorted(unknown)}; expected {list(PARAMETER_ARRAYS)}")
        missing = [name for name in PARAMETER_ARRAYS[:-1] if name not in data]
        if missing:
            raise BuildingError(f"building is missing {missing}")
        try:
            arrays = {name: np.array(data[name], dtype=float).ravel() for name in data}
        except (TypeError, ValueError) as exc:
            raise BuildingError(f"building arrays must hold numbers: {exc}") from None
        return cls(**arrays)

    @classmethod
    def from_toml(cls, path: str | Path) -> Building:
        """Read a building file whose top-level keys are the FMU parameter arrays."""
        return cls.from_dict(_toml(path))

    def to_dict(self) -> dict[str, list[float]]:
        """The parameter arrays as lists."""
        return {name: getattr(self, name).tolist() for name in PARAMETER_ARRAYS}

    def to_toml(self) -> str:
        """The building file text that from_toml reads back."""
        lines = [f"# hysid building, {self.levels} levels (level 1 = isolation layer)"]
        for name in PARAMETER_ARRAYS:
            lines.append(f"{name} = [{', '.join(repr(float(v)) for v in getattr(self, name))}]")
        return "\n".join(lines) + "\n"

    def vector(self) -> np.ndarray:
        """The parameters as the FMU's arrays m, k, ..., A end to end (the order of its value references)."""
        return np.concatenate([getattr(self, name) for name in PARAMETER_ARRAYS])

    def parameters(self) -> dict[str, float]:
        """Every parameter by FMU name ("k[1]", ...)."""
        return {f"{name}[{i + 1}]": float(v) for name in PARAMETER_ARRAYS for i, v in enumerate(getattr(self, name))}

    def copy(self) -> Building:
        """An independent copy (of a building already checked: no second validation)."""
        new = object.__new__(Building)
        for name in PARAMETER_ARRAYS:
            setattr(new, name, getattr(self, name).copy())
        return new

    def with_values(self, values: dict[str, float]) -> Building:
        """A copy with some parameters replaced, by FMU name."""
        b = self.copy()
        for name, value in values.items():
            array, index = parse_name(name, b.levels, PARAMETER_ARRAYS)
            getattr(b, array)[index] = value
        b.validate()
        return b

    def nonlinear_stories(self) -> list[int]:
        """Indices (0-based) of the stories with a hysteretic part (alpha < 1)."""
        return [i for i, a in enumerate(self.alpha) if a < 1.0]


def _toml(path: str | Path) -> dict:
    """A building file's TOML, or BuildingError naming the file."""
    try:
        return tomllib.loads(Path(path).read_text())
    except tomllib.TOMLDecodeError as exc:
        raise BuildingError(f"{path}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise BuildingError(f"{path}: cannot read the building file: {exc}") from None


def parse_name(name: str, levels: int, arrays: tuple[str, ...]) -> tuple[str, int]:
    """Split an FMU name like "k[2]" into ("k", 1), checking it exists in a model of `levels`."""
    head, sep, tail = name.partition("[")
    if not sep or not tail.endswith("]") or head not in arrays:
        raise BuildingError(f"unknown name {name!r}; expected one of {list(arrays)} indexed like 'k[1]'")
    try:
        index = int(tail[:-1])
    except ValueError:
        raise BuildingError(f"unknown name {name!r}: the index must be an integer") from None
    if not 1 <= index <= levels:
        raise BuildingError(f"{name!r}: index out of range, the building has {levels} levels")
    return head, index - 1


@dataclass(frozen=True)
class Masses:
    """A building file that gives the masses alone (`m = [...]`): the start is to be drawn from the records
    (hysid.start)."""

    m: np.ndarray

    @property
    def levels(self) -> int:
        """Number of levels."""
        return int(self.m.size)

    @property
    def unit(self) -> bool:
        """Unit masses on several levels: the levels' mass ratios are assumed, not identified."""
        return self.levels > 1 and bool(np.all(self.m == 1.0))


def read_building_file(path: str | Path) -> Building | Masses:
    """A building file: the FMU's parameter arrays (the user's start), or the masses alone (a start from the
    records)."""
    data = _toml(path)
    if set(data) != {"m"}:
        return Building.from_dict(data)
    try:
        m = np.array(data["m"], dtype=float).ravel()
    except (TypeError, ValueError):
        raise BuildingError(f"{path}: m must hold numbers, got {data['m']!r}") from None
    if m.size < 1 or not np.all(np.isfinite(m) & (m > 0)):
        raise BuildingError(f"{path}: m must be one positive mass per level (kg), got {data['m']!r}")
    return Masses(m)


def load_building(path: str | None, levels: int | None = None) -> Building:
    """The building of a TOML file, or the paper's (of `levels` levels, default 5) without one; BuildingError
    when the file describes another number of levels than `levels`."""
    if path:
        b = read_building_file(path)
        if isinstance(b, Masses):
            raise BuildingError(f"{path} gives the masses alone: this command needs every parameter array "
                                f"({', '.join(PARAMETER_ARRAYS)}); `hysid identify` draws the rest from the records")
        if levels and b.levels != levels:
            raise BuildingError(f"{path} describes {b.levels} levels, --levels says {levels}")
        return b
    return Building.paper(levels or 5)
