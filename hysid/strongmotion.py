"""CSMIP / COSMOS "V2" corrected accelerograms (one text file per channel) read as they come.

A V2 file holds a 25-line text header (station, channel, location, filter band, points, interval,
peak), 100 integers and 100 reals of numeric header, then the acceleration, velocity and
displacement blocks, each opened by a line such as `3000 POINTS OF ACCEL DATA EQUALLY SPACED AT
.020 SEC.` and written as fixed-width Fortran fields. This reader takes both header layouts
(1979-1992, all capitals; 2004-2023, mixed case), CRLF or LF line ends, Ctrl-Z padding, trimmed
and 81-column lines, a wrapped header line, text such as `(0 accel fixup)` in the record id, and
numbers that touch (`-6.206131-10.413650`) or lack a leading zero (`-.943`): the acceleration is
read by column, in the format the block's first line states (`(8f10.5)`), else 8F10.3. Only the
acceleration block is read; the line after it must open the velocity block or end the data, which
checks the point count, and the largest value read must be the peak the header states. The COSMOS
Strong-Motion Data Format (line 1 `Corrected acceleration (Format v01.20 ...)`), another layout of
the same data, is refused with a message that says so.

Why a reader of our own: the registry's readers were tried on every file of the Painter Street
Overpass records (CESMD 89324, tests/data/cesmd/CE89324/, 39 files of both layouts).
`quakeio` 0.1.21 reads the points, dt and peak of all 39 correctly, but it is not sound: its header
parser keeps the fields it found in a mutable default argument, so a file whose interval line is
damaged silently gets the interval of the file read before it (a 2022 file at 0.01 s came back at
the 0.005 s of a 2016 file); header failures are swallowed by a bare `except`; a damaged number
becomes NaN without a word; a point count that disagrees with the data goes unnoticed; its errors
are AttributeError, StopIteration or AssertionError naming neither file nor line; and it pulls in
`opensees` and `sees` (a 900 MB environment). `gmprocess` 2.8.0 (its `dmg` reader) reads the 21
files of 1992 and raises `BaseException("Not enough information to distinguish horizontal from
vertical channels")` on all 18 of 2014-2022, and gives every channel the same SEED code, so station
channel numbers are lost. This reader names the file, the line and what is wrong in every refusal
(StrongMotionError, a RecordError).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hysid.records import G, GroundMotion, RecordError

#: largest V2 file read [bytes]: three blocks of 1e6 points at 10 characters each fit well within it
MAX_BYTES = 64 * 2**20
#: lines of the text header, where its labelled lines are looked for
TEXT_HEADER_LINES = 25
#: columns of a header line that are read (80 in the format, 81 seen): bounds the work of its patterns
HEADER_COLUMNS = 160
#: the acceleration block opens within these lines (numbered from 1; line 46 in every file seen)
BLOCK_SEARCH = (26, 60)
#: the layout of the data when the block's first line states no format (1979-1992 files): 8F10.3
DEFAULT_FORMAT = (8, 10)
#: units of acceleration a header may state, as the factor to m/s2 (spaces removed, lower case)
UNITS_TO_SI = {"cm/sec/sec": 0.01, "cm/sec2": 0.01, "cm/s/s": 0.01, "cm/s2": 0.01, "cm/sec**2": 0.01,
               "cm/s**2": 0.01, "cm/sec^2": 0.01, "cm/s^2": 0.01, "gal": 0.01, "m/sec/sec": 1.0, "m/sec2": 1.0,
               "m/s/s": 1.0, "m/s2": 1.0, "m/s**2": 1.0, "m/s^2": 1.0, "mm/sec/sec": 1e-3, "mm/s2": 1e-3,
               "g": G}
# what a Fortran F or E field may hold: digits, sign, point, exponent letter, blanks
_NOT_NUMERIC = str.maketrans("", "", "0123456789+-.eEdD ")


class StrongMotionError(RecordError):
    """A strong-motion file (or folder, or station file) that cannot be used; the message names the
    file, the line where there is one, and what is wrong."""


@dataclass(frozen=True)
class Band:
    """The band-pass filter the header states [Hz]: each corner as (start, end) of its ramp, or
    (f, f) for a 3 dB point."""

    low: tuple[float, float]
    high: tuple[float, float]
    text: str


@dataclass(frozen=True)
class V2Channel:
    """One channel of a V2 file: its acceleration as stated in the file and what the header says."""

    path: Path
    record_id: str
    station: str                 # station number (line 6), e.g. "89324"
    station_name: str            # line 7, columns 1-40
    latitude: float | None       # degrees north (south negative), where line 6 states it
    longitude: float | None      # degrees east (west negative)
    channel: int                 # station channel number: "(Sta Chn: n)" on line 8, else the recorder's
    recorder_channel: int        # "Chan n:" on line 8
    direction: str               # e.g. "360 DEG", "Tran", "Up"
    location: str                # e.g. "BASE OF CENTER BENT"
    dt: float                    # [s]
    accel: np.ndarray            # in `units`, sample k at t = k*dt
    units: str                   # as the header states them, e.g. "CM/SEC/SEC"
    to_si: float                 # factor from `units` to m/s2
    peak: float                  # peak acceleration as the header states it, in `units`
    peak_time: float             # [s]
    band: Band | None            # None where the header's filter line is not one of the two forms known
    header: tuple[str, ...]      # the text header, lines 1-25, as read

    @property
    def accel_si(self) -> np.ndarray:
        """The acceleration in m/s2."""
        return self.accel * self.to_si

    @property
    def duration(self) -> float:
        """Time from the first to the last sample [s]."""
        return self.dt * (self.accel.size - 1)

    def ground_motion(self) -> GroundMotion:
        """This channel as a ground-acceleration record (m/s2, t0 = 0)."""
        return GroundMotion(self.accel_si, self.dt, f"{self.path.parent.name}/{self.path.name}")


class _Text:
    """The lines of one file, and errors that name it and the line."""

    def __init__(self, path: Path, lines: list[str]) -> None:
        self.path, self.lines = path, lines

    def error(self, index: int | None, what: str) -> StrongMotionError:
        where = f"{self.path}: line {index + 1}" if index is not None else f"{self.path}"
        return StrongMotionError(f"{where}: {what}")

    def find(self, pattern: re.Pattern, label: str, lines: range) -> tuple[int, re.Match]:
        """The first line in `lines` that holds `label` (case-insensitive), matched against `pattern`."""
        for i in lines:
            line = self.lines[i][:HEADER_COLUMNS] if i < len(self.lines) else ""
            if label in line.lower():
                match = pattern.search(line)
                if match is None:
                    raise self.error(i, f"cannot read the {label!r} line: {line.strip()[:100]!r}")
                return i, match
        raise self.error(None, f"no {label!r} line in lines {lines.start + 1}-{lines.stop}")

    def number(self, index: int, text: str, what: str) -> float:
        """A finite number in Fortran notation, or an error naming the line."""
        try:
            value = float(text.replace("D", "E").replace("d", "e"))
        except ValueError:
            value = math.nan
        if text.translate(_NOT_NUMERIC) or not math.isfinite(value):
            raise self.error(index, f"{what} {text.strip()[:40]!r} is not a number")
        return value


def _lines(path: Path) -> list[str]:
    """The file's lines: CRLF, CR or LF ends, cut at the first Ctrl-Z (DOS end of file)."""
    try:
        size = path.stat().st_size
        if size > MAX_BYTES:
            raise StrongMotionError(f"{path}: {size} bytes, more than the {MAX_BYTES} a V2 file may have (MAX_BYTES)")
        data = path.read_bytes()
    except OSError as exc:
        raise StrongMotionError(f"{path}: cannot read: {exc}") from None
    data = data.split(b"\x1a", 1)[0]
    # bytes.splitlines knows only \n, \r and \r\n (str.splitlines would also break at \x1c, \x85, ...)
    return [line.decode("latin-1") for line in data.splitlines()]


_FIRST_LINE = re.compile(r"^\s*corrected\s+accelerogram\s*(\S*)", re.I)
_STATION = re.compile(r"station\s+no\.?\s*(\d+)(?:\s+(\d+\.?\d*)\s*([NS])\s*,\s*(\d+\.?\d*)\s*([EW]))?", re.I)
# integers that are converted have at most 9 digits (int() refuses strings of more than 4300)
_CHANNEL = re.compile(r"^\s*chan\s*(\d{1,9})\s*:\s*(.*?)\s*(?:\(\s*sta\s*chn\s*:\s*(\d{1,9})\s*\))?"
                      r"\s*location\s*:\s*(.*?)\s*$", re.I)
_POINTS = re.compile(r"^\s*(\d{1,9})\s+points\s+of\s+instrument", re.I)
_INTERVAL = re.compile(r"intervals\s+of\s+(\S+?)\s*sec", re.I)
_PEAK = re.compile(r"peak\s+acceleration\s*=\s*(\S+)\s+(\S+)\s+at\s+(\S+?)\s*sec", re.I)
_RAMPS = re.compile(r"ramps\s+at\s*(\S+?)\s*-\s*(\S+)\s+and\s+(\S+?)\s*-\s*(\S+?)\s*cyc", re.I)
_POINTS_3DB = re.compile(r"3\s*db\s+pts\s+at\s*(\S+)\s+and\s+(\S+?)\s*cyc", re.I)
_BLOCK = re.compile(r"^\s*(\d{1,9})\s+points\s+of\s+accel\s+data\s+equally\s+spaced\s+at\s+(\S+?)\s*sec", re.I)
_ANY_BLOCK = re.compile(r"^\s*\d+\s+points\s+of\s+(accel|veloc|displ)", re.I)
_BLOCK_FORMAT = re.compile(r"\(\s*(\d{1,9})\s*[fegd]\s*(\d{1,9})\s*\.\s*\d+\s*\)", re.I)
_BLOCK_UNITS = re.compile(r"(?:units\s*:|,\s*in)\s*([a-z][a-z/0-9*^]*?)\.?(?=[\s)]|$)", re.I)


def _units(text: _Text, index: int, units: str) -> float:
    factor = UNITS_TO_SI.get(units.lower().replace(" ", ""))
    if factor is None:
        raise text.error(index, f"units {units!r} are not units of acceleration known here ({', '.join(UNITS_TO_SI)})")
    return factor


def _band(text: _Text, header: range) -> Band | None:
    for i in header:
        line = text.lines[i][:HEADER_COLUMNS] if i < len(text.lines) else ""
        if "filtered" in line.lower():
            if m := _RAMPS.search(line):
                f = [text.number(i, v, "the filter frequency") for v in m.groups()]
                return Band((f[0], f[1]), (f[2], f[3]), line.strip())
            if m := _POINTS_3DB.search(line):
                lo, hi = (text.number(i, v, "the filter frequency") for v in m.groups())
                return Band((lo, lo), (hi, hi), line.strip())
    return None


def _channel_line(text: _Text, header: range) -> tuple[int, int, str, str]:
    i, m = text.find(_CHANNEL, "location", header)
    recorder = int(m.group(1))
    return recorder, int(m.group(3)) if m.group(3) else recorder, m.group(2), m.group(4)


def _block_layout(text: _Text, index: int) -> tuple[int, int]:
    """Values per line and field width of the block opened on line `index`."""
    m = _BLOCK_FORMAT.search(text.lines[index][:HEADER_COLUMNS])
    if m is None:
        return DEFAULT_FORMAT
    per_line, width = int(m.group(1)), int(m.group(2))
    if not (1 <= per_line <= 40 and 2 <= width <= 40):
        raise text.error(index, f"the data format {m.group(0)} is not one of 1-40 values of width 2-40")
    return per_line, width


def _values(text: _Text, start: int, n: int, layout: tuple[int, int]) -> tuple[np.ndarray, int]:
    """`n` values in fixed-width fields from line `start` on, and the index of the line after them."""
    per_line, width = layout
    values = []
    index = start
    while len(values) < n:
        if index >= len(text.lines):
            raise text.error(index - 1, f"the file ends after {len(values)} of the {n} acceleration values")
        line, count = text.lines[index], min(per_line, n - len(values))
        if _ANY_BLOCK.match(line) or line.lstrip().startswith("/&"):
            raise text.error(index, f"the acceleration block ends after {len(values)} values, it states {n}")
        fields = [line[j * width:(j + 1) * width] for j in range(count)]
        try:  # the fast path: every field a plain number (no blanks inside, no nan, inf or _)
            if line[:count * width].translate(_NOT_NUMERIC) or not all(f.strip() for f in fields):
                raise ValueError
            parsed = [float(f) for f in fields]
        except ValueError:  # find the field at fault, and say what is wrong with it
            for j, field in enumerate(fields):
                columns = f"columns {j * width + 1}-{(j + 1) * width}"
                if not field.strip():
                    raise text.error(index, f"{columns}: value {len(values) + j + 1} of the {n} acceleration "
                                            "values is missing") from None
                text.number(index, field, f"{columns}: value")
            parsed = [text.number(index, f, "value") for f in fields]  # D exponents
        values.extend(parsed)
        if line[count * width:].strip():
            raise text.error(index, f"text after the {count} values of {width} columns each: "
                                    f"{line[count * width:].strip()[:60]!r}")
        index += 1
    out = np.array(values)
    if (bad := np.flatnonzero(~np.isfinite(out))).size:  # 1e999 is a float, and not a number of a record
        k = int(bad[0])
        raise text.error(start + k // per_line, f"value {k + 1} of the acceleration block is not finite")
    return out, index


def _check_block_end(text: _Text, index: int, n: int) -> None:
    """After the acceleration block: the velocity block, the end line, or the end of the file."""
    rest = [i for i in range(index, min(index + 2, len(text.lines))) if text.lines[i].strip()]
    if not rest:
        return
    line = text.lines[rest[0]].lower()
    if not (line.lstrip().startswith("/&") or _ANY_BLOCK.match(line)):
        raise text.error(rest[0], f"expected the velocity block or the end of data after the {n} acceleration "
                                  f"values the block states, found {text.lines[rest[0]].strip()[:60]!r}")


def _check_peak(text: _Text, accel: np.ndarray, peak: float, peak_index: int, dt: float, data_start: int,
                per_line: int) -> None:
    """The largest value read must be the peak the header states (printed to 3 decimals)."""
    k = int(np.argmax(np.abs(accel)))
    if abs(accel[k] - peak) > 1e-3 * abs(peak) + 1e-3:
        raise text.error(peak_index, f"the header states a peak acceleration of {peak:g}, the largest value read is "
                                     f"{accel[k]:g} (sample {k + 1}, t = {k * dt:g} s, line "
                                     f"{data_start + k // per_line + 1}): the data do not match their header")


def _identity(text: _Text) -> dict:
    """Record id, station and channel, as lines 1, 6-8 state them."""
    first = _FIRST_LINE.match(text.lines[0]) if text.lines else None
    if first is None:
        found = text.lines[0].strip()[:60] if text.lines else "an empty file"
        # the COSMOS Strong-Motion Data Format names its version on line 1: another layout, not read here
        other = " (the COSMOS Strong-Motion Data Format, a layout hysid does not read)" if re.search(
            r"\(format\s+v\d", found, re.I) else ""
        raise text.error(0 if text.lines else None, f"not a V2 corrected accelerogram: line 1 should begin "
                                                    f"'CORRECTED ACCELEROGRAM', found {found!r}{other}")
    header = range(TEXT_HEADER_LINES)
    i_station, st = text.find(_STATION, "station no", header)
    recorder, channel, direction, location = _channel_line(text, header)
    name = text.lines[i_station + 1][:40].strip() if i_station + 1 < len(text.lines) else ""  # after the number
    lat = float(st.group(2)) * (1 if st.group(3).upper() == "N" else -1) if st.group(2) else None
    lon = float(st.group(4)) * (1 if st.group(5).upper() == "E" else -1) if st.group(4) else None
    return dict(record_id=first.group(1), station=st.group(1), station_name=name, latitude=lat, longitude=lon,
                channel=channel, recorder_channel=recorder, direction=direction, location=location,
                band=_band(text, header), header=tuple(text.lines[:TEXT_HEADER_LINES]))


@dataclass(frozen=True)
class _Stated:
    """What the text header says of the acceleration, and on which lines (indexes from 0)."""

    n: int
    dt: float
    peak: float
    peak_time: float
    units: str
    to_si: float
    lines: dict[str, int]


def _stated(text: _Text) -> _Stated:
    header = range(TEXT_HEADER_LINES)
    i_points, m = text.find(_POINTS, "points of instrument", header)
    i_dt, m_dt = text.find(_INTERVAL, "intervals of", header)
    i_peak, m_peak = text.find(_PEAK, "peak acceleration", header)
    dt = text.number(i_dt, m_dt.group(1), "the interval")
    if dt <= 0:
        raise text.error(i_dt, f"the interval {dt:g} s must be positive")
    return _Stated(int(m.group(1)), dt, text.number(i_peak, m_peak.group(1), "the peak"),
                   text.number(i_peak, m_peak.group(3), "the time of the peak"), m_peak.group(2),
                   _units(text, i_peak, m_peak.group(2)), {"points": i_points, "dt": i_dt, "peak": i_peak})


def _acceleration(text: _Text, stated: _Stated) -> np.ndarray:
    """The acceleration block, checked against the text header: points, interval, units, its end, the peak."""
    i, m = text.find(_BLOCK, "points of accel data", range(BLOCK_SEARCH[0] - 1, BLOCK_SEARCH[1]))
    n, dt = int(m.group(1)), text.number(i, m.group(2), "the interval")
    if n != stated.n:
        raise text.error(i, f"the block states {n} points, line {stated.lines['points'] + 1} states {stated.n}")
    if n < 2:
        raise text.error(i, f"{n} points: a record needs at least two")
    if not math.isclose(dt, stated.dt, rel_tol=1e-6):
        raise text.error(i, f"the block's interval {dt:g} s differs from line {stated.lines['dt'] + 1}'s "
                            f"{stated.dt:g} s")
    units = _BLOCK_UNITS.search(text.lines[i][:HEADER_COLUMNS])
    if units and _units(text, i, units.group(1)) != stated.to_si:
        raise text.error(i, f"the block is in {units.group(1)}, line {stated.lines['peak'] + 1} states {stated.units}")
    layout = _block_layout(text, i)
    accel, after = _values(text, i + 1, n, layout)
    _check_block_end(text, after, n)
    _check_peak(text, accel, stated.peak, stated.lines["peak"], dt, i + 1, layout[0])
    return accel


def read_v2(path: str | Path) -> V2Channel:
    """Read one CSMIP / COSMOS V2 corrected accelerogram (its acceleration block and header).

    Raises StrongMotionError naming the file, the line and the problem."""
    path = Path(path)
    text = _Text(path, _lines(path))
    identity = _identity(text)
    stated = _stated(text)
    return V2Channel(path=path, dt=stated.dt, accel=_acceleration(text, stated), units=stated.units,
                     to_si=stated.to_si, peak=stated.peak, peak_time=stated.peak_time, **identity)


#: most V2 files read from one event folder
MAX_EVENT_FILES = 500


def v2_files(folder: str | Path) -> list[Path]:
    """The V2 files of an event folder (name ending .v2 in any case), sorted by name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise StrongMotionError(f"{folder}: not a folder of V2 files")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() == ".v2" and p.is_file())
    if not files:
        raise StrongMotionError(f"{folder}: no V2 file (*.v2, *.V2) in the folder")
    if len(files) > MAX_EVENT_FILES:
        raise StrongMotionError(f"{folder}: {len(files)} V2 files, more than the {MAX_EVENT_FILES} an event may have "
                                f"(MAX_EVENT_FILES)")
    return files


def read_event(folder: str | Path) -> dict[int, V2Channel]:
    """Every V2 file of an event folder, by station channel number (two files of one channel are refused)."""
    channels: dict[int, V2Channel] = {}
    for path in v2_files(folder):
        ch = read_v2(path)
        if ch.channel in channels:
            raise StrongMotionError(f"{folder}: {channels[ch.channel].path.name} and {path.name} are both station "
                                    f"channel {ch.channel}")
        channels[ch.channel] = ch
    return dict(sorted(channels.items()))
