"""The command line as a new user calls it."""

from __future__ import annotations

import subprocess
import sys

import fmpy
import numpy as np
import pytest

from hysid import Building, Simulator, el_centro
from hysid.cli import main


def test_simulate_writes_csv_and_figures(tmp_path, capsys):
    b = Building.yielding(3)
    (tmp_path / "b.toml").write_text(b.to_toml())
    out = tmp_path / "r.csv"
    assert main(["simulate", "--building", str(tmp_path / "b.toml"), "--duration", "2", "--out", str(out),
                 "--figures", str(tmp_path / "figs")]) == 0
    header = out.read_text().splitlines()[0].split(",")
    assert header[:3] == ["t", "ag", "a[1]"] and "fs[3]" in header
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data.shape == (101, 2 + 15)
    with Simulator(3) as sim:
        r = sim.run(b, el_centro(2.0))
    assert np.array_equal(data[:, 2:], r.values)  # full precision in the file
    assert (tmp_path / "figs" / "hysteresis.png").stat().st_size > 10_000


def test_fmu_build_and_export(tmp_path):
    assert main(["fmu", "build", "--levels", "3", "--fmi", "3", "--out", str(tmp_path / "b.fmu")]) == 0
    md = fmpy.read_model_description(str(tmp_path / "b.fmu"))
    assert md.fmiVersion == "3.0" and "k[3]" in {v.name for v in md.modelVariables}
    assert main(["fmu", "build", "--source-only", "--out", str(tmp_path / "s.fmu")]) == 0
    assert fmpy.read_model_description(str(tmp_path / "s.fmu")).coSimulation.modelIdentifier
    assert main(["export", "modelica", "--out", str(tmp_path / "b.mo")]) == 0
    assert "model Building" in (tmp_path / "b.mo").read_text()


@pytest.mark.parametrize("args, message", [
    (["simulate", "--building", "/nonexistent.toml"], "cannot read the building file"),
    (["simulate", "--record", "/nonexistent.csv"], "no such file"),
    (["simulate", "--duration", "100"], "lasts"),
    (["simulate", "--hmax", "-1"], "hmax"),
    (["fmu", "build", "--levels", "0"], "--levels"),
])
def test_bad_input_gets_a_clear_error(args, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    assert message in capsys.readouterr().err


def test_console_script_runs():
    out = subprocess.run([sys.executable, "-m", "hysid.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "simulate" in out.stdout


@pytest.fixture(scope="module")
def response_csv(tmp_path_factory):
    """The paper's building under 4 s of El Centro, its five floors' accelerations (noise-free), as a CSV."""
    d = tmp_path_factory.mktemp("csv")
    rec = el_centro(4.0)
    with Simulator(5, outputs=[f"a[{i}]" for i in range(1, 6)]) as sim:
        r = sim.run(Building.paper(), rec)
    cols = {"t": rec.t, "ag": rec.ag, **{c: r[c] for c in r.names}}
    (d / "ok.csv").write_text(",".join(cols) + "\n" + "\n".join(",".join(repr(float(v)) for v in row)
                                                            for row in zip(*cols.values())) + "\n")
    (d / "zero_ag.csv").write_text(",".join(cols) + "\n" + "\n".join(
        ",".join(repr(float(v)) for v in (row[0], 0.0, *row[2:])) for row in zip(*cols.values())) + "\n")
    rows = zip(rec.t, rec.ag, r["a[1]"])
    (d / "force.csv").write_text("t,ag,a[1],fs[1]\n" + "\n".join(f"{float(t)!r},{float(a)!r},{float(y)!r},{float(y)!r}"
                                                               for t, a, y in rows) + "\n")
    (d / "mass.toml").write_text("m = [500.0, 500.0, 500.0, 500.0, 500.0]\n")
    return d


@pytest.mark.parametrize("args, message", [
    # a window too short for the data checks to tell a response from noise: refused, not called inconsistent
    (["identify", "--measured", "{d}/ok.csv", "--window", "0:0.4"], "at least 64 samples"),
    (["modal", "--measured", "{d}/ok.csv", "--window", "0:2"], "too short a record"),
    (["modal", "--measured", "{d}/zero_ag.csv"], "ag is constant"),
    (["identify", "--building", "{d}/mass.toml", "--measured", "{d}/force.csv"], "absolute accelerations a[i] only"),
])
def test_records_a_fit_cannot_use_are_refused_in_a_line(args, message, response_csv, capsys, tmp_path, monkeypatch):
    """Records that no identification can use are bad input (exit 2, one line naming why), not a traceback (a
    reviewer's short windows and constant ground record) and not a verdict on the data."""
    monkeypatch.chdir(tmp_path)
    assert main([a.format(d=response_csv) for a in args] + (["--no-progress"] if args[0] == "identify" else [])) == 2
    err = capsys.readouterr().err
    assert err.startswith("hysid: error: ") and message in err and "Traceback" not in err


def test_simulate_takes_a_record_files_whole_length(response_csv, tmp_path, capsys):
    """A record file is simulated whole unless --duration says otherwise (a reviewer's 60 s event came out as 4 s);
    El Centro, the default record, keeps its first 4 s."""
    csv = tmp_path / "ag.csv"
    rec = el_centro(8.0)
    csv.write_text("t,ag\n" + "\n".join(f"{float(t)!r},{float(a)!r}" for t, a in zip(rec.t, rec.ag)) + "\n")
    assert main(["simulate", "--record", str(csv), "--out", str(tmp_path / "r.csv")]) == 0
    assert np.loadtxt(tmp_path / "r.csv", delimiter=",", skiprows=1).shape[0] == rec.ag.size
    assert main(["simulate", "--out", str(tmp_path / "e.csv")]) == 0
    assert np.loadtxt(tmp_path / "e.csv", delimiter=",", skiprows=1).shape[0] == 201


def test_a_bad_truth_file_is_refused_before_the_fit(response_csv, tmp_path, capsys):
    (tmp_path / "truth.toml").write_text("m = [1.0]\nk = [1.0]\n")
    assert main(["identify", "--measured", str(response_csv / "ok.csv"), "--truth", str(tmp_path / "truth.toml"),
                 "--out", str(tmp_path / "result.json"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"--truth {tmp_path / 'truth.toml'}" in err and not (tmp_path / "result.json").exists()


def test_modal_names_the_columns_it_leaves_out_and_a_closed_pipe_is_no_error(response_csv, tmp_path):
    """A column that is no absolute acceleration a[i] (a header's A[2]) is named as left out, not dropped silently;
    a reader that goes (`hysid modal ... | head`) leaves no "hysid: error: [Errno 32] Broken pipe" behind."""
    text = (response_csv / "ok.csv").read_text().splitlines()
    text[0] = text[0].replace("a[2]", "A[2]")
    csv = tmp_path / "A2.csv"
    csv.write_text("\n".join(text) + "\n")
    out = subprocess.run([sys.executable, "-m", "hysid.cli", "modal", "--measured", str(csv), "--out",
                          str(tmp_path / "m.json")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "left out, not absolute accelerations a[i] (i = 1, 2, ...): A[2]" in out.stdout
    p = subprocess.Popen([sys.executable, "-m", "hysid.cli", "modal", "--measured", str(csv), "--out",
                          str(tmp_path / "m2.json")], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()  # the reader gone before the first line
    err = p.communicate(timeout=120)[1].decode()
    assert p.returncode == 0 and "Broken pipe" not in err and "Traceback" not in err, err


def test_modal_leaves_out_a_channel_that_is_no_response_and_refuses_a_record_of_noise(response_csv, capsys, tmp_path):
    """`hysid modal` checks the channels as `hysid identify` does: white noise in a[3]'s place on 10 s of the paper's
    building is left out with a warning naming it (exit 0, the modes from the other floors); on the 4 s record
    (four cycles of its first mode) it is kept with a note saying why (too short to leave a channel out on); a record
    of noise alone is refused with exit 4 naming why, and the other records given beside it are still identified."""
    import json
    rng = np.random.default_rng(3)
    rec = el_centro(10.0)
    with Simulator(5, outputs=[f"a[{i}]" for i in range(1, 6)]) as sim:
        r = sim.run(Building.paper(), rec)
    cols = {"t": rec.t, "ag": rec.ag, **{c: r[c] for c in r.names}}
    cols["a[3]"] = float(np.std(r["a[3]"])) * rng.standard_normal(rec.ag.size)
    (tmp_path / "a3.csv").write_text(",".join(cols) + "\n" + "\n".join(
        ",".join(repr(float(v)) for v in row) for row in zip(*cols.values())) + "\n")
    lines = (response_csv / "ok.csv").read_text().splitlines()
    short = [lines[0]] + [",".join(row.split(",")[:4] + [repr(float(rng.standard_normal()))] + row.split(",")[5:])
                          for row in lines[1:]]
    (tmp_path / "short.csv").write_text("\n".join(short) + "\n")
    noise = [lines[0]] + [",".join(row.split(",")[:2] + [repr(float(x)) for x in rng.standard_normal(5)])
                          for row in lines[1:]]
    (tmp_path / "noise.csv").write_text("\n".join(noise) + "\n")
    out = tmp_path / "m.json"
    assert main(["modal", "--measured", str(tmp_path / "a3.csv"), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "hysid: warning: " in err and "a[3] left out: a[3] is not related to the input by any test" in err, err
    written = json.loads(out.read_text())
    assert "a[3]" not in written["channels"] and written["modes"]
    assert main(["modal", "--measured", str(tmp_path / "short.csv"), "--out", str(out)]) == 0
    written = json.loads(out.read_text())
    assert "a[3]" in written["channels"] and not written["left_out"]
    assert any(n.startswith("a[3]: related to the input by no test") and "under 8" in n for n in written["notes"])
    assert main(["modal", "--measured", str(tmp_path / "noise.csv"), "--measured", str(response_csv / "ok.csv"),
                 "--out", str(out)]) == 4
    err = capsys.readouterr().err
    assert f"hysid: error: {tmp_path / 'noise.csv'}: no channel is related to the input" in err, err
    written = json.loads(out.read_text())
    assert "no channel is related to the input" in written[0]["refused"] and written[1]["modes"]
