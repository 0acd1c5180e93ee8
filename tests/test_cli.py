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
