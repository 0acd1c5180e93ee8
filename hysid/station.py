"""The station file: which strong-motion channel is the model's ground input `ag` and which are its
outputs `a[i]`, and an event folder of V2 files read through it into a record and measured channels.

A station file is TOML:

    name = "Painter Street Overpass, transverse"   # optional
    station = "89324"                               # optional: every file used must be of this station

    [channels]                                      # model name = station channel number, or a table
    ag = 3                                          # the ground input: base of the centre bent
    "a[1]" = { channel = 7, sign = 1, scale = 1.0 } # level 1: the girder at the centre bent

`sign` (+1 or -1: a sensor mounted the other way round) and `scale` (a positive factor) are optional;
they multiply the channel after its conversion to m/s2. A structure driven at several supports takes a list:
`ag = [3, 17, 20]` is their mean; `ag = [{ channel = 3, weight = 0.5 }, { channel = 17, weight = 0.3 },
{ channel = 20, weight = 0.2 }]` their weighted sum (every entry weighted, the weights summing to 1 so that the
supports moving together move the structure with them: `hysid supports` fits them). Channel numbers are the
station's (line 8's `(Sta Chn: n)`, else its `Chan n`), which is also the number in CESMD's file names.
"""

from __future__ import annotations

import math
import re
import sys
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hysid.records import GroundMotion
from hysid.strongmotion import StrongMotionError, V2Channel, read_event

GROUND = "ag"
#: a level's absolute acceleration, the model's output a[i] (i = 1, 2, ...)
OUTPUT_NAME = re.compile(r"^a\[([1-9]\d*)\]$")
_TOP_KEYS = {"name", "station", "channels"}
_CHANNEL_KEYS = {"channel", "sign", "scale"}
#: the weights of several supports must sum to 1 within this
WEIGHT_SUM_TOLERANCE = 1e-6


@dataclass(frozen=True)
class ChannelUse:
    """One station channel as the model uses it: its number and the factor on its values (sign * scale)."""

    channel: int
    sign: float = 1.0
    scale: float = 1.0

    @property
    def factor(self) -> float:
        """What the channel's values in m/s2 are multiplied by."""
        return self.sign * self.scale


def _channel_use(name: str, value, where: str) -> ChannelUse:
    table = value if isinstance(value, dict) else {"channel": value}
    if unknown := set(table) - _CHANNEL_KEYS:
        raise StrongMotionError(f"{where}: channels.{name}: unknown keys {sorted(unknown)} "
                                "(known: channel, sign, scale)")
    number = table.get("channel")
    if isinstance(number, bool) or not isinstance(number, int) or number < 1:
        raise StrongMotionError(f"{where}: channels.{name}: the channel must be a station channel number (1, 2, ...), "
                                f"not {number!r}")
    sign, scale = table.get("sign", 1), table.get("scale", 1.0)
    if sign not in (1, -1) or isinstance(sign, bool):
        raise StrongMotionError(f"{where}: channels.{name}: sign must be 1 or -1, not {sign!r}")
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (math.isfinite(scale) and scale > 0):
        raise StrongMotionError(f"{where}: channels.{name}: scale must be a positive number, not {scale!r}")
    return ChannelUse(number, float(sign), float(scale))


@dataclass(frozen=True)
class Station:
    """A station file: the channel of the ground input and those of the FMU outputs `a[i]`."""

    ground: ChannelUse
    outputs: dict[str, ChannelUse] = field(default_factory=dict)
    station: str | None = None
    name: str = ""
    ground_also: tuple[ChannelUse, ...] = ()  # `ag = [3, 17, 20]`: the ground input is the channels' mean
    weights: tuple[float, ...] | None = None  # the supports' weights (ag first), None for their mean

    @classmethod
    def from_dict(cls, data: dict, where: str = "station file") -> Station:
        """A station from parsed TOML; refuses unknown keys, outputs other than a[i] and a channel used twice."""
        if unknown := set(data) - _TOP_KEYS:
            raise StrongMotionError(f"{where}: unknown keys {sorted(unknown)} (known: {', '.join(sorted(_TOP_KEYS))})")
        channels = data.get("channels")
        if not isinstance(channels, dict) or GROUND not in channels:
            raise StrongMotionError(f"{where}: needs a [channels] table with the ground input, e.g. ag = 3")
        grounds = channels[GROUND] if isinstance(channels[GROUND], list) else [channels[GROUND]]
        if not grounds:
            raise StrongMotionError(f"{where}: channels.{GROUND}: an empty list; give a channel, or several to average")
        weights = _weights(grounds, where)
        grounds = [{k: v for k, v in g.items() if k != "weight"} if isinstance(g, dict) else g for g in grounds]
        uses = {n: _channel_use(n, v, where) for n, v in channels.items() if n != GROUND}
        uses = {GROUND: _channel_use(GROUND, grounds[0], where), **uses}
        also = tuple(_channel_use(GROUND, g, where) for g in grounds[1:])
        for n in uses:
            if n != GROUND and not OUTPUT_NAME.match(n):
                raise StrongMotionError(f"{where}: channels.{n}: a V2 file's acceleration is the ground input ag or a "
                                        "level's absolute acceleration a[i] (i = 1, 2, ...)")
        seen: dict[int, str] = {}
        for n, use in [*uses.items(), *((GROUND, a) for a in also)]:
            if use.channel in seen:
                raise StrongMotionError(f"{where}: channel {use.channel} is mapped to both {seen[use.channel]} and {n}")
            seen[use.channel] = n
        station = data.get("station")
        if station is not None and not (isinstance(station, (str, int)) and not isinstance(station, bool)):
            raise StrongMotionError(f"{where}: station must be the station number, e.g. \"89324\", not {station!r}")
        name = data.get("name", "")
        if not isinstance(name, str):
            raise StrongMotionError(f"{where}: name must be text, not {name!r}")
        outputs = {n: u for n, u in uses.items() if n != GROUND}
        return cls(uses[GROUND], dict(sorted(outputs.items(), key=lambda kv: output_level(kv[0]))),
                   None if station is None else str(station), name, also, weights)

    @classmethod
    def from_toml(cls, path: str | Path) -> Station:
        """Read a station file."""
        try:
            data = tomllib.loads(Path(path).read_text())
        except (OSError, UnicodeDecodeError) as exc:
            raise StrongMotionError(f"cannot read the station file {path}: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise StrongMotionError(f"{path}: not valid TOML: {exc}") from None
        return cls.from_dict(data, str(path))

    def uses(self) -> dict[str, ChannelUse]:
        """Every model name with its channel: ag first (the further channels of an averaged ground input as
        ag+2, ag+3, ...), then a[1], a[2], ..."""
        also = {f"{GROUND}+{k}": u for k, u in enumerate(self.ground_also, 2)}
        return {GROUND: self.ground, **also, **self.outputs}


def _weights(grounds: list, where: str) -> tuple[float, ...] | None:
    """The supports' weights of an `ag` list: None where no entry has one; else every entry's, summing to 1."""
    given = [g.get("weight") if isinstance(g, dict) else None for g in grounds]
    if all(w is None for w in given):
        return None
    if len(grounds) < 2 or any(w is None for w in given):
        raise StrongMotionError(f"{where}: channels.{GROUND}: a weight is for several supports, and then for every "
                                "one of them (e.g. ag = [{ channel = 3, weight = 0.6 }, "
                                "{ channel = 17, weight = 0.4 }])")
    for w in given:
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w):
            raise StrongMotionError(f"{where}: channels.{GROUND}: a support's weight must be a number, not {w!r}")
    if abs(sum(given) - 1.0) > WEIGHT_SUM_TOLERANCE:
        raise StrongMotionError(f"{where}: channels.{GROUND}: the supports' weights sum to {sum(given):.6g}, not 1 "
                                "(the supports moving together must move the structure with them)")
    return tuple(float(w) for w in given)


def output_level(name: str) -> int:
    """The level (1, 2, ...) of an output a[i]; ValueError for a name that is not one."""
    match = OUTPUT_NAME.match(name)
    if match is None:
        raise ValueError(f"{name!r} is not a level's acceleration a[i], i = 1, 2, ...")
    return int(match.group(1))


def weighted_input(supports: Sequence[np.ndarray], weights: Sequence[float]) -> np.ndarray:
    """A structure's ground input from its supports' accelerations: their weighted sum."""
    return sum(w * np.asarray(a, float) for w, a in zip(weights, supports))


@dataclass(frozen=True)
class EventRecord:
    """An event read through a station file: the ground record and measured outputs (m/s2, common length)."""

    record: GroundMotion
    measured: dict[str, np.ndarray]
    channels: dict[str, V2Channel]   # model name -> the V2 channel it came from
    notes: tuple[str, ...] = ()      # what was done to the data that a user should know (cut lengths)
    supports: dict[str, np.ndarray] = field(default_factory=dict)  # several supports: each one's (ag, ag+2, ...)


def _select(folder: Path, station: Station, names: list[str]) -> dict[str, V2Channel]:
    event = read_event(folder)
    uses = station.uses()
    missing = [f"{uses[n].channel} ({n})" for n in names if uses[n].channel not in event]
    if missing:
        raise StrongMotionError(f"{folder}: no V2 file of station channel {', '.join(missing)}; the folder holds "
                                f"channels {', '.join(map(str, event))}")
    chosen = {n: event[uses[n].channel] for n in names}
    stations = {c.station for c in chosen.values()}
    if station.station is not None and stations != {station.station}:
        wrong = next(c for c in chosen.values() if c.station != station.station)
        raise StrongMotionError(f"{wrong.path}: station {wrong.station}, the station file is for {station.station}")
    if len(stations) > 1:
        a, b = (next(c for c in chosen.values() if c.station == s) for s in sorted(stations)[:2])
        raise StrongMotionError(f"{folder}: {a.path.name} is of station {a.station}, {b.path.name} of {b.station}")
    return chosen


def _common(folder: Path, chosen: dict[str, V2Channel]) -> tuple[int, tuple[str, ...]]:
    """The interval all channels share (else an error naming two that differ) and a note where lengths differ."""
    first = next(iter(chosen.values()))
    for c in chosen.values():
        if not math.isclose(c.dt, first.dt, rel_tol=1e-9):
            raise StrongMotionError(f"{folder}: channel {first.channel} ({first.path.name}) is sampled every "
                                    f"{first.dt:g} s, channel {c.channel} ({c.path.name}) every {c.dt:g} s")
    sizes = {c.channel: c.accel.size for c in chosen.values()}
    n = min(sizes.values())
    if len(set(sizes.values())) == 1:
        return n, ()
    listed = ", ".join(f"{ch}: {k}" for ch, k in sizes.items())
    return n, (f"{folder}: the channels differ in length ({listed} points); all are cut to the {n} they share "
               f"({(n - 1) * first.dt:g} s), their first samples taken as simultaneous",)


def read_event_record(folder: str | Path, station: Station | str | Path, outputs: bool = True) -> EventRecord:
    """An event folder of V2 files read through a station file into the ground record `ag` and the measured
    outputs (m/s2, sign and scale applied), cut to their common length (with a note). With `outputs`
    False only the ground channel is taken (what a simulation needs); every V2 file of the folder is read.

    Raises StrongMotionError for a missing channel, a station that differs, or channels of different dt."""
    folder = Path(folder)
    station = station if isinstance(station, Station) else Station.from_toml(station)
    uses = station.uses()
    grounds = [n for n in uses if n == GROUND or n.startswith(GROUND + "+")]
    chosen = _select(folder, station, list(uses) if outputs else grounds)
    n, notes = _common(folder, chosen)
    data = {name: c.accel_si[:n] * uses[name].factor for name, c in chosen.items()}
    # several ground channels (a structure driven at several supports): their mean, or weighted sum, is the input
    supports = {g: data.pop(g) for g in grounds}
    weights = station.weights if station.weights is not None else (1.0 / len(grounds),) * len(grounds)
    ag = weighted_input(list(supports.values()), weights) if len(grounds) > 1 else supports[GROUND]
    label = ", ".join(str(chosen[g].channel) for g in grounds)
    how = "" if len(grounds) == 1 else " (mean)" if station.weights is None else \
        " (weighted " + ", ".join(f"{w:.4g}" for w in weights) + ")"
    record = GroundMotion(ag, chosen[GROUND].dt, f"{folder.name} channel{'s' * (len(grounds) > 1)} {label}{how}")
    return EventRecord(record, data, chosen, notes, supports if len(grounds) > 1 else {})



def print_note(text: str) -> None:
    """A `note` for a command line: it tells the user on standard error (standard output is the command's)."""
    print(f"hysid: note: {text}", file=sys.stderr)


def read_event_input(folder: str | Path, station: Station | str | Path | None, outputs: bool,
                     note: Callable[[str], None] | None = None) -> EventRecord:
    """An event folder with its station file as a command's input: refuses a station file given for something
    that is not a folder and a folder without one; each note goes to `note`."""
    folder = Path(folder)
    if not folder.is_dir():
        raise StrongMotionError(f"{folder}: a station file names the channels of an event folder of V2 files, and "
                                "this is not a folder")
    if station is None:
        raise StrongMotionError(f"{folder} is a folder: an event of V2 files needs a station file that names its "
                                "channels (--station)")
    event = read_event_record(folder, station, outputs)
    if outputs and not event.measured:
        raise StrongMotionError(f"{folder}: the station file maps no output a[i], so nothing of the event is measured")
    for text in event.notes if note else ():
        note(text)
    return event
