"""Strong-motion files as they come: the V2 reader on every real file of the Painter Street Overpass
(tests/data/cesmd/CE89324, both header layouts), checked against what its README's tables state and
against each file's own velocity block; the station file; a fuzz of the reader; the command line."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hysid.cli import main
from hysid.records import GroundMotion, RecordError, load_record
from hysid.station import Station, read_event_record
from hysid.strongmotion import StrongMotionError, read_event, read_v2

DATA = Path(__file__).parent / "data" / "cesmd" / "CE89324"
REPO = Path(__file__).resolve().parents[1]
MAIN_SHOCK, AFTERSHOCK2, FERNDALE = (DATA / e for e in ("1992-04-25_petrolia", "1992-04-26_petrolia_aftershock2",
                                                          "2022-12-20_ferndale"))


def _cells(line: str) -> list[str]:
    return [c.strip().strip("`") for c in line.strip().strip("|").split("|")]


def readme_tables() -> tuple[dict[str, dict], dict[Path, dict]]:
    """The README's events table (folder -> interval, band text) and file tables (path -> stated values)."""
    events, files, section = {}, {}, None
    for line in (DATA / "README.md").read_text().splitlines():
        if m := re.match(r"^### `(.+)/`", line):
            section = m.group(1)
        elif line.startswith("| `") and section is None and "/`" in line:
            c = _cells(line)
            events[c[0].rstrip("/")] = {"dt": float(c[4]), "band": c[6]}
        elif line.startswith("| `") and section is not None:
            c = _cells(line)
            files[DATA / section / c[0]] = {"channel": int(c[1]), "recorder": int(c[2]), "direction": c[3],
                                            "location": c[4], "peak": float(c[5]), "units": c[6],
                                            "peak_time": float(c[7]), "points": int(c[8])}
    return events, files


EVENTS, FILES = readme_tables()


def test_the_copy_is_the_whole_folder_byte_for_byte():
    """39 files as the README lists them, with their CRLF ends and the main shock's Ctrl-Z padding (git must not
    convert them: .gitattributes), and the folder of the project's shared data where it is beside the checkout."""
    on_disk = {p for p in DATA.glob("*/*") if p.suffix.lower() == ".v2"}
    assert len(FILES) == 39 and set(FILES) == on_disk and len(EVENTS) == 6
    assert sum(p.stat().st_size for p in on_disk) == 7_332_226  # the README's size
    for p in on_disk:
        data = p.read_bytes()
        assert data.count(b"\r\n") > 500 and b"\n" not in data.replace(b"\r\n", b"")
    for p in MAIN_SHOCK.iterdir():
        assert p.stat().st_size == 95_616 and p.read_bytes().endswith(b"\x1a")
    shared = REPO.parent / "shared" / "data" / "cesmd" / "CE89324"
    if shared.is_dir():
        assert all((shared / p.relative_to(DATA)).read_bytes() == p.read_bytes() for p in on_disk)


def _velocity_block(path: Path) -> np.ndarray:
    """The velocity block, read apart from the reader: its fields cut by the width its format states."""
    lines = path.read_bytes().split(b"\r\n")
    i = next(k for k, line in enumerate(lines) if b"points of veloc" in line.lower())
    n = int(lines[i].split()[0])
    fmt = re.search(rb"\((\d+)f(\d+)\.\d+\)", lines[i], re.I)
    per_line, width = (int(fmt.group(1)), int(fmt.group(2))) if fmt else (8, 10)
    rows = lines[i + 1:i + 1 + -(-n // per_line)]
    fields = [r[j:j + width] for r in rows for j in range(0, per_line * width, width)]
    return np.array([float(f) for f in fields if f.strip()])


@pytest.mark.parametrize("path", sorted(FILES), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_every_file_reads_as_its_header_states(path):
    """Points, dt, the peak (value and time), units, station and channel as stated; the values themselves
    checked against the file's velocity block (its step differences are the acceleration's mean over a step)."""
    stated, event = FILES[path], EVENTS[path.parent.name]
    ch = read_v2(path)
    assert ch.accel.size == stated["points"] and ch.dt == event["dt"]
    assert (ch.channel, ch.recorder_channel) == (stated["channel"], stated["recorder"])
    assert (ch.direction, ch.location, ch.units) == (stated["direction"], stated["location"], stated["units"])
    assert ch.station == "89324" and "Painter St. Overpass".upper() in ch.station_name.upper()
    assert ch.latitude == pytest.approx(40.503) and ch.longitude == pytest.approx(-124.1, abs=1.5e-3)
    k = int(np.argmax(np.abs(ch.accel)))
    assert ch.accel[k] == pytest.approx(stated["peak"], rel=2e-5) and ch.peak == stated["peak"]
    assert k * ch.dt == pytest.approx(stated["peak_time"], abs=1e-9) and ch.peak_time == stated["peak_time"]
    assert ch.to_si == 0.01 and np.array_equal(ch.accel_si, ch.accel * 0.01)  # cm/s2 -> m/s2
    band = [float(f) for f in re.findall(r"\d*\.\d+", event["band"])]
    assert [*ch.band.low, *ch.band.high] == (band if len(band) == 4 else [band[0], band[0], band[1], band[1]])
    v = _velocity_block(path)
    step = np.diff(v) / ch.dt - 0.5 * (ch.accel[1:] + ch.accel[:-1])
    assert v.size == ch.accel.size and np.sqrt(np.mean(step ** 2)) < 0.06 * np.sqrt(np.mean(ch.accel ** 2))


def test_the_variants_the_readme_lists():
    """Fields that touch, no leading zero, '(0 accel fixup)' in the record id, the wrong id of CHAN4."""
    riodell = read_v2(DATA / "2014-10-19_riodell" / "CHAN003.V2")  # line 455: ' -1.424751 -6.206131-10.413650...'
    assert list(riodell.accel[(455 - 47) * 8:][:4]) == [-1.424751, -6.206131, -10.41365, -13.14208]
    ferndale = read_v2(FERNDALE / "chan003.v2")  # line 489, 8f10.5: ' -97.89462-107.87192'
    assert list(ferndale.accel[(489 - 47) * 8 + 2:][:2]) == [-97.89462, -107.87192]
    assert read_v2(MAIN_SHOCK / "CHAN3.V2").accel[3] == -0.943  # '     -.943'
    fixup = read_v2(FERNDALE / "chan017.v2")
    assert fixup.record_id == "89324-VAA6D-22354.05" and fixup.channel == 17 and fixup.recorder_channel == 14
    assert max(len(line) for line in fixup.header) <= 81
    assert read_v2(MAIN_SHOCK / "CHAN4.V2").record_id.startswith("88324")  # as the file says; line 6 says 89324
    assert read_v2(MAIN_SHOCK / "CHAN4.V2").station == "89324"


def test_line_ends_and_padding_do_not_change_what_is_read(tmp_path):
    """The same file with LF ends and no Ctrl-Z, and with CR ends, reads the same."""
    original = MAIN_SHOCK / "CHAN7.V2"
    data = original.read_bytes()
    reference = read_v2(original)
    variants = {"lf.V2": data.rstrip(b"\x1a").replace(b"\r\n", b"\n"), "cr.V2": data.replace(b"\r\n", b"\r")}
    for name, text in variants.items():
        (tmp_path / name).write_bytes(text)
        again = read_v2(tmp_path / name)
        assert np.array_equal(again.accel, reference.accel) and again.header == reference.header


def _edited(tmp_path: Path, source: Path, line: int, text: str) -> Path:
    lines = source.read_bytes().split(b"\r\n")
    lines[line - 1] = text.encode()
    out = tmp_path / source.name
    out.write_bytes(b"\r\n".join(lines))
    return out


ROW7 = "  -0.00020   0.00079  -0.00020   0.00077  -0.00022   0.00076  -0.00022"  # 7 fields of line 50


@pytest.mark.parametrize("line, text, message", [
    (1, "UNCORRECTED ACCELEROGRAM DATA", "line 1: not a V2 corrected accelerogram"),
    (1, "Corrected acceleration    (Format v01.20 with 13 text lines) Src: 89324", "COSMOS Strong-Motion Data Format"),
    (18, "Peak acceleration = junk", "line 18: cannot read the 'peak acceleration' line"),
    (18, "Peak acceleration =   492.240    furlongs   at   36.710   sec.", "line 18: units 'furlongs'"),
    (17, "At equally-spaced intervals of   0.0x0  sec.", "line 17: the interval '0.0x0' is not a number"),
    (46, " 11346 points of accel data, in cm/sec2. (8f10.5)", "line 46: cannot read the 'points of accel data'"),
    (46, " 11346 points of veloc data equally spaced at 0.010 sec", "no 'points of accel data' line in lines 26-60"),
    (46, " 11345 points of accel data equally spaced at 0.010 sec, in cm/sec2. (8f10.5)", "line 46: the block states "
                                                                                          "11345 points, line 16"),
    (46, " 11346 points of accel data equally spaced at 0.020 sec, in cm/sec2. (8f10.5)", "line 46: the block's "
                                                                                          "interval 0.02 s differs"),
    (50, "  -0.00020   0.0007x  -0.00020", "line 50: columns 11-20: value '0.0007x' is not a number"),
    (50, "  -0.00020             -0.00020   0.00077  -0.00022   0.00076  -0.00022   0.00079", "line 50: columns 11-20: "
                                                                                               "value 26 of"),
    (50, ROW7 + "   0.00079 1.0", "line 50: text after"),
    (50, ROW7 + "     1e999", "value 32 of the acceleration block is not finite"),
    (50, ROW7 + "     999.0", "line 18: the header states a peak acceleration of -702.196"),
    (1465, "  -0.00573   0.00560   0.00000", "line 1465: text after the 2 values"),
    (16, "9" * 100 + " points of instrument- and baseline-corrected accel", "line 16: cannot read the 'points of"),
    (8, "Chan " + "1" * 100 + ":  Tran    (Sta Chn: 17)     Location: x", "line 8: cannot read the 'location' line"),
])
def test_errors_name_the_file_the_line_and_the_problem(tmp_path, line, text, message):
    path = _edited(tmp_path, FERNDALE / "chan017.v2", line, text)
    with pytest.raises(StrongMotionError) as err:
        read_v2(path)
    assert str(err.value).startswith(str(path)) and message in str(err.value), str(err.value)


def test_a_point_count_that_disagrees_with_the_data_is_refused(tmp_path):
    cases = ((AFTERSHOCK2 / "CHAN17.V2", 1475, 1472, "line 231: expected the velocity block or the end of data after "
                                                     "the 1472"),
             (AFTERSHOCK2 / "CHAN17.V2", 1475, 1483, "line 231: columns 31-40: value 1476 of the 1483 acceleration "
                                                     "values is missing"),
             (MAIN_SHOCK / "CHAN3.V2", 3000, 3008, "line 422: the acceleration block ends after 3000 values, it "
                                                   "states 3008"))
    for source, stated, n, message in cases:
        edit = source.read_bytes().split(b"\r\n")
        for i in (15, 45):
            edit[i] = edit[i].replace(str(stated).encode(), str(n).encode())
        (tmp_path / "c.V2").write_bytes(b"\r\n".join(edit))
        with pytest.raises(StrongMotionError, match=message):
            read_v2(tmp_path / "c.V2")
    lines = (AFTERSHOCK2 / "CHAN17.V2").read_bytes().split(b"\r\n")
    (tmp_path / "t.V2").write_bytes(b"\r\n".join(lines[:100]))
    with pytest.raises(StrongMotionError, match="line 100: the file ends after 432 of the 1475"):
        read_v2(tmp_path / "t.V2")
    (tmp_path / "e.V2").write_bytes(b"")
    with pytest.raises(StrongMotionError, match="not a V2 corrected accelerogram.*an empty file"):
        read_v2(tmp_path / "e.V2")
    with pytest.raises(StrongMotionError, match="cannot read"):
        read_v2(tmp_path / "missing.V2")


def _shortened(source: Path, n: int) -> bytes:
    """A real file cut to its first `n` points (a multiple of 8), its point counts and peak made to agree: a
    small, sound V2 file of the 2004-2023 layout for the fuzz."""
    lines = source.read_bytes().split(b"\r\n")
    head, data = lines[:46], lines[46:46 + n // 8]
    values = [float(r[j:j + 10]) for r in data for j in range(0, 80, 10)]
    peak = max(values, key=abs)
    for i in (15, 45):
        head[i] = re.sub(rb"^\s*\d+", f"{n:6d}".encode(), head[i])
    head[17] = re.sub(rb"=\s*\S+", f"= {peak:9.3f}".encode(), head[17])
    return b"\r\n".join([*head, *data, b"/&  ----------  End of data for channel 17  ----------", b""])


FUZZ_SOURCES = [(AFTERSHOCK2 / "CHAN17.V2").read_bytes(), _shortened(DATA / "2014-10-19_riodell" / "CHAN017.V2", 400)]


def test_the_fuzz_sources_are_sound(tmp_path):
    for k, data in enumerate(FUZZ_SOURCES):
        (tmp_path / f"{k}.V2").write_bytes(data)
        assert read_v2(tmp_path / f"{k}.V2").accel.size == (1475, 400)[k]
NASTY = st.sampled_from(["", " ", "nan", "inf", "-", ".", "1e999", "1_0", "99999999999999999999", "-1", "0", "1.2.3",
                         "\x00", "\x1a", "\x85", "é", "(8f0.5)", "(99f99.9)", "(8f10.5", "points of accel data"])


@st.composite
def damaged(draw) -> bytes:
    """A real V2 file with one kind of damage: a header or data line rewritten, a field or a number in it
    replaced, bytes overwritten, a line dropped or doubled, or the file cut short."""
    lines = draw(st.sampled_from(FUZZ_SOURCES)).split(b"\r\n")
    i = draw(st.integers(0, 60) | st.integers(0, len(lines) - 1))
    kind = draw(st.sampled_from(["line", "number", "field", "bytes", "drop", "double", "cut"]))
    text = lines[i].decode("latin-1")
    if kind == "line":
        lines[i] = draw(st.text(max_size=90) | NASTY).encode("utf-8")
    elif kind == "number" and re.search(r"[\d.]+", text):
        spans = [m.span() for m in re.finditer(r"[-\d.]+", text)]
        a, b = draw(st.sampled_from(spans))
        lines[i] = (text[:a] + draw(NASTY | st.text(max_size=12)) + text[b:]).encode("utf-8")
    elif kind == "field":
        j = draw(st.integers(0, 8)) * 10
        lines[i] = (text[:j] + draw(NASTY | st.text(min_size=10, max_size=10)).ljust(10)[:10] + text[j + 10:]).encode(
            "utf-8")
    elif kind == "drop":
        del lines[i]
    elif kind == "double":
        lines.insert(i, lines[i])
    data = b"\r\n".join(lines)
    if kind == "bytes":
        at = draw(st.integers(0, len(data) - 1))
        data = data[:at] + draw(st.binary(min_size=1, max_size=12)) + data[at + 12:]
    elif kind == "cut":
        data = data[:draw(st.integers(0, len(data)))]
    return data


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=damaged())
def test_fuzz_damaged_files_give_the_readers_error_or_a_sound_channel(tmp_path, data):
    path = tmp_path / "fuzz.V2"
    path.write_bytes(data)
    try:
        ch = read_v2(path)
    except StrongMotionError as exc:
        assert str(exc).startswith(str(path))
        return
    # read despite the damage (a blank changed to a blank, a header line the reader does not use, ...): still sound
    assert ch.accel.size >= 2 and np.all(np.isfinite(ch.accel)) and ch.dt > 0
    assert abs(np.abs(ch.accel).max() - abs(ch.peak)) <= 1e-3 * abs(ch.peak) + 1e-3
    GroundMotion(ch.accel_si, ch.dt)


STATION = """\
name = "Painter Street Overpass, transverse"
station = "89324"
[channels]
ag = 3
"a[1]" = 7
"""


def test_the_documented_station_file_reads_the_main_shock(tmp_path):
    """docs/usage.md's example station file: ground = channel 3, response = channel 7 as a[1], in m/s2."""
    text = (REPO / "docs" / "usage.md").read_text()
    section = text[text.index("## Strong-motion records"):]
    example = re.search(r"```toml\n(.*?)```", section, re.S).group(1)
    (tmp_path / "painter.toml").write_text(example)
    event = read_event_record(MAIN_SHOCK, tmp_path / "painter.toml")
    base, girder = read_v2(MAIN_SHOCK / "CHAN3.V2"), read_v2(MAIN_SHOCK / "CHAN7.V2")
    assert event.record.dt == 0.02 and np.array_equal(event.record.ag, base.accel * 0.01)
    assert list(event.measured) == ["a[1]"] and np.array_equal(event.measured["a[1]"], girder.accel * 0.01)
    assert event.notes == () and event.channels["a[1]"].location == "UNDERSIDE OF GIRDER AT CENTER BENT"
    assert np.abs(event.record.ag).max() == pytest.approx(4.38594)  # 438.594 cm/s2 is 4.38594 m/s2


def test_a_ground_input_averaged_over_several_supports(tmp_path):
    """`ag = [3, 17, 20]`: the mean of the centre bent's base and the two abutments' ground, each in m/s2 with
    its own sign and scale; a channel given twice is refused."""
    (tmp_path / "s.toml").write_text('[channels]\nag = [3, { channel = 17, sign = -1 }, 20]\n"a[1]" = 7\n')
    event = read_event_record(MAIN_SHOCK, tmp_path / "s.toml")
    base, east, west = (read_v2(MAIN_SHOCK / f"CHAN{c}.V2").accel_si for c in (3, 17, 20))
    n = event.record.ag.size
    assert np.allclose(event.record.ag, (base[:n] - east[:n] + west[:n]) / 3, rtol=0, atol=1e-15)
    assert "channels 3, 17, 20 (mean)" in event.record.name
    (tmp_path / "t.toml").write_text('[channels]\nag = [3, 7]\n"a[1]" = 7\n')
    with pytest.raises(StrongMotionError, match="channel 7 is mapped to both"):
        read_event_record(MAIN_SHOCK, tmp_path / "t.toml")


def test_two_recorders_are_cut_to_the_common_length_with_a_note(tmp_path):
    (tmp_path / "s.toml").write_text(STATION + '"a[2]" = { channel = 9, sign = -1, scale = 2.0 }\n')
    event = read_event_record(AFTERSHOCK2, tmp_path / "s.toml")
    assert event.record.ag.size == 1477 and all(v.size == 1477 for v in event.measured.values())
    assert "3: 1500, 7: 1500, 9: 1477 points" in event.notes[0] and "cut to the 1477" in event.notes[0]
    east = read_v2(AFTERSHOCK2 / "CHAN09.V2")
    assert np.array_equal(event.measured["a[2]"], -2.0 * east.accel * 0.01)
    ground_only = load_record(str(AFTERSHOCK2), station=tmp_path / "s.toml")
    assert ground_only.ag.size == 1500  # a simulation takes the ground channel alone, uncut


def test_channels_of_different_intervals_are_an_error_naming_both(tmp_path):
    shutil.copy(MAIN_SHOCK / "CHAN3.V2", tmp_path)
    shutil.copy(DATA / "2014-10-19_riodell" / "CHAN007.V2", tmp_path)
    (tmp_path / "s.toml").write_text(STATION)
    with pytest.raises(StrongMotionError, match=r"channel 3 \(CHAN3.V2\) is sampled every 0.02 s, channel 7 "
                                                r"\(CHAN007.V2\) every 0.01 s"):
        read_event_record(tmp_path, tmp_path / "s.toml")


def test_other_files_in_an_event_folder_are_ignored_and_csv_inputs_read_as_before(tmp_path):
    from hysid.cli import measured_inputs
    event = tmp_path / "event"
    event.mkdir()
    for name in ("CHAN3.V2", "CHAN7.V2"):
        shutil.copy(MAIN_SHOCK / name, event)
    (event / "ReadMe.txt").write_text("Channel 17, 18 and 20 have been reprocessed")
    (event / "CHAN3.V1").write_text("UNCORRECTED ACCELEROGRAM DATA")
    (tmp_path / "m.csv").write_text("t,ag,a[2]\n0,0,0\n0.01,0.1,0.2\n0.02,0.1,0.1\n")
    (tmp_path / "s.toml").write_text(STATION)
    (csv_record, csv_measured), (record, measured) = measured_inputs([str(tmp_path / "m.csv"), str(event)],
                                                                     str(tmp_path / "s.toml"))
    assert csv_record.dt == pytest.approx(0.01) and list(csv_measured) == ["a[2]"]
    assert record.ag.size == 3000 and list(measured) == ["a[1]"]
    assert list(read_event(event)) == [3, 7]


def test_an_event_folder_with_one_channel_twice_is_refused(tmp_path):
    shutil.copy(MAIN_SHOCK / "CHAN3.V2", tmp_path)
    shutil.copy(AFTERSHOCK2 / "CHAN03.V2", tmp_path)
    with pytest.raises(StrongMotionError, match="CHAN03.V2 and CHAN3.V2 are both station channel 3"):
        read_event(tmp_path)
    with pytest.raises(StrongMotionError, match="no V2 file"):
        read_event(tmp_path / "..")


@pytest.mark.parametrize("text, message", [
    ("[channels]\n\"a[1]\" = 7\n", "needs a [channels] table with the ground input"),
    ("[channels]\nag = 3\n\"x[1]\" = 7\n", "channels.x[1]: a V2 file's acceleration is the ground input ag or"),
    ("[channels]\nag = 3\n\"a[1]\" = 3\n", "channel 3 is mapped to both ag and a[1]"),
    ("[channels]\nag = 3\n\"a[1]\" = { channel = 7, sign = 2 }\n", "sign must be 1 or -1"),
    ("[channels]\nag = 3\n\"a[1]\" = { channel = 7, scale = -1.0 }\n", "scale must be a positive number"),
    ("[channels]\nag = 3\n\"a[1]\" = { channel = 7, gain = 2 }\n", "unknown keys ['gain']"),
    ("[channels]\nag = 0\n", "must be a station channel number"),
    ("[channels]\nag = \"3\"\n", "must be a station channel number"),
    ("stations = 1\n[channels]\nag = 3\n", "unknown keys ['stations']"),
    ("[channels\nag = 3\n", "not valid TOML"),
])
def test_station_file_errors_name_the_problem(tmp_path, text, message):
    (tmp_path / "s.toml").write_text(text)
    with pytest.raises(StrongMotionError) as err:
        Station.from_toml(tmp_path / "s.toml")
    assert str(tmp_path / "s.toml") in str(err.value) and message in str(err.value)


def test_event_errors_name_the_channel_and_the_station(tmp_path):
    (tmp_path / "s.toml").write_text(STATION + '"a[2]" = 11\n')
    with pytest.raises(StrongMotionError, match=r"no V2 file of station channel 11 \(a\[2\]\); the folder holds "
                                                r"channels 3, 4, 7, 9, 14, 17, 20"):
        read_event_record(MAIN_SHOCK, tmp_path / "s.toml")
    (tmp_path / "s.toml").write_text(STATION.replace("89324", "89325"))
    with pytest.raises(StrongMotionError, match="CHAN3.V2: station 89324, the station file is for 89325"):
        read_event_record(MAIN_SHOCK, tmp_path / "s.toml")
    with pytest.raises(RecordError, match="needs a station file"):
        load_record(str(MAIN_SHOCK))


# the command line


def _station(tmp_path: Path, extra: str = "") -> str:
    (tmp_path / "painter.toml").write_text(STATION + extra)
    return str(tmp_path / "painter.toml")


def _one_level(tmp_path: Path) -> str:
    # a one-level linear structure per unit mass, near the overpass's transverse frequency (2.3 Hz)
    (tmp_path / "b1.toml").write_text("m = [1.0]\nk = [200.0]\nc = [6.0]\nalpha = [1.0]\nbeta = [0.5]\n"
                                      "gamma = [0.5]\nn = [2.0]\n")
    return str(tmp_path / "b1.toml")


def test_cli_simulate_takes_an_event_folder_or_a_v2_file(tmp_path, capsys):
    out = tmp_path / "r.csv"
    assert main(["simulate", "--building", _one_level(tmp_path), "--record", str(AFTERSHOCK2), "--station",
                 _station(tmp_path), "--duration", "10", "--out", str(out)]) == 0
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    base = read_v2(AFTERSHOCK2 / "CHAN03.V2")
    assert data.shape[0] == 501 and np.allclose(data[:, 0], np.arange(501) * 0.02, atol=1e-12)
    assert np.array_equal(data[:, 1], base.accel[:501] * 0.01)
    assert main(["simulate", "--building", _one_level(tmp_path), "--record", str(AFTERSHOCK2 / "CHAN03.V2"),
                 "--duration", "10", "--out", str(tmp_path / "v2.csv")]) == 0
    assert np.array_equal(np.loadtxt(tmp_path / "v2.csv", delimiter=",", skiprows=1), data)


@pytest.mark.parametrize("args, message", [
    (["simulate", "--record", str(MAIN_SHOCK)], "needs a station file"),
    (["simulate", "--record", "elcentro", "--station", "s.toml"], "not a folder"),
    (["simulate", "--record", str(MAIN_SHOCK / "CHAN3.V2"), "--units", "g"], "a V2 file states its units"),
    (["simulate", "--record", str(MAIN_SHOCK), "--station", "missing.toml"], "cannot read the station file"),
    (["identify", "--measured", str(MAIN_SHOCK)], "needs a station file"),
    (["identify", "--measured", str(MAIN_SHOCK / "CHAN7.V2")], "a V2 file holds one channel"),
    (["identify", "--measured", "m.csv", "--station", "s.toml"], "no --measured is a folder"),
    (["send", "b1", "--station", "s.toml"], "give it with --record"),
    (["send", "b1", "--record", str(MAIN_SHOCK)], "needs a station file"),
])
def test_cli_bad_event_input_gets_a_clear_error(args, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text(STATION)
    (tmp_path / "m.csv").write_text("t,ag,a[1]\n0,0,0\n0.02,0.1,0.1\n")
    assert main(args) == 2
    assert message in capsys.readouterr().err


def test_cli_identify_fits_the_event_the_station_file_names(tmp_path, capsys):
    """hysid identify --measured DIR --station FILE fits what the V2 files hold: the same estimate as a
    Problem built from the two channels read directly; the cut of the aftershock's channels is noted."""
    from hysid import Building, Options, Problem, identify
    building = _one_level(tmp_path)
    (tmp_path / "east.toml").write_text(STATION.replace('"a[1]" = 7', '"a[1]" = 9'))  # the deck's east end
    args = ["identify", "--building", building, "--measured", str(AFTERSHOCK2), "--station",
            str(tmp_path / "east.toml"), "--identify", "k[1]", "--prior", "none", "--restarts", "0",
            "--max-iterations", "6", "--no-progress", "--workers", "1", "--out", str(tmp_path / "r.json")]
    assert main(args) in (0, 1, 3)  # converged, not, or a best fit (the lead's concern): a fit, not an input error
    assert "hysid: note: " in capsys.readouterr().err  # the two recorders' different lengths, on stderr
    args[4], args[6] = str(MAIN_SHOCK), _station(tmp_path)
    assert main(args) in (0, 1, 3)
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["measured"] == [["a[1]"]] and result["records"] == [str(MAIN_SHOCK)]
    base, girder = read_v2(MAIN_SHOCK / "CHAN3.V2"), read_v2(MAIN_SHOCK / "CHAN7.V2")
    problem = Problem.create(Building.from_toml(building), GroundMotion(base.accel * 0.01, 0.02),
                             {"a[1]": girder.accel * 0.01}, ["k[1]"], prior=None)
    direct = identify(problem, Options(max_iterations=6, restarts=0, workers=1, progress=False))
    assert result["parameters"]["k[1]"] == pytest.approx(direct.values[0], rel=1e-9)


def test_cli_send_takes_an_event_folder(tmp_path, capsys, monkeypatch):
    """hysid send --record DIR --station FILE sends the station's channels in m/s2 (a stand-in for the service)."""
    import hysid_service.cli as service_cli
    sent = []

    class Recorder:  # what the command hands the client
        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def send(self, structure, payload, retries):
            sent.append((structure, payload))
            return {"ok": True, "record_id": payload["record_id"], "status": "stored"}

    monkeypatch.setattr(service_cli, "_client", lambda args: Recorder())
    assert main(["send", "b1", "--record", str(AFTERSHOCK2), "--station", _station(tmp_path, '"a[2]" = 9\n'),
                 "--record-id", "as2"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["status"] == "stored" and "cut to the 1477" in captured.err
    (structure, payload), = sent
    assert structure == "b1" and payload["record_id"] == "as2" and payload["dt"] == 0.02 and payload["t0"] == 0.0
    assert payload["ag"] == list(read_v2(AFTERSHOCK2 / "CHAN03.V2").accel[:1477] * 0.01)
    assert set(payload["channels"]) == {"a[1]", "a[2]"}
    assert payload["channels"]["a[2]"] == list(read_v2(AFTERSHOCK2 / "CHAN09.V2").accel * 0.01)


# Why hysid has its own reader (hysid/strongmotion.py): the registry's readers on these files. These run only where
# the reader is installed (quakeio pulls in opensees, gmprocess obspy and much else: a scratch environment is best).


@pytest.mark.slow
def test_quakeio_carries_the_interval_of_one_file_into_the_next(tmp_path):
    """quakeio 0.1.21 keeps header fields from file to file: a file whose interval line is damaged gets the
    interval of the file read before it, without an error; hysid's reader names the line."""
    quakeio = pytest.importorskip("quakeio")
    lines = (FERNDALE / "chan007.v2").read_bytes().split(b"\r\n")
    lines[45] = b" 11346 points of accel data, in cm/sec2. (8f10.5)"  # the interval (0.010 s) left out
    (tmp_path / "chan007.v2").write_bytes(b"\r\n".join(lines))
    assert quakeio.read(str(DATA / "2016-12-05_petrolia" / "CHAN003.V2")).accel["time_step"] == 0.005
    assert quakeio.read(str(tmp_path / "chan007.v2")).accel.get("time_step") == 0.005  # not 0.01, and no error
    with pytest.raises(StrongMotionError, match="line 46"):
        read_v2(tmp_path / "chan007.v2")


@pytest.mark.slow
def test_gmprocess_refuses_every_file_of_2014_to_2022():
    """gmprocess 2.8.0's DMG (CSMIP) reader raises BaseException on each 2004-2023 layout file here."""
    dmg = pytest.importorskip("gmprocess.io.dmg.core")
    later = [p for p in FILES if p.parent.name >= "2014"]
    assert len(later) == 18
    for path in later:
        with pytest.raises(BaseException, match="distinguish horizontal from vertical"):
            dmg.read_dmg(str(path))
