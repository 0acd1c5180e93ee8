"""The FMU's win64 binary, cross-compiled with mingw-w64, run under wine by a small C master cross-compiled
the same way (tests/win_master.c with fmu/record_loop.c): the same numbers as the Linux binary."""

from __future__ import annotations

import os
import shutil
import subprocess
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest

from hysid import Building, Simulator
from hysid.fmubuild import WINDOWS_CC, WINDOWS_PLATFORM, build_fmu, fmi_headers, fmu_platforms, windows_compiler
from hysid.simulator import INPUTS

REPO = Path(__file__).resolve().parents[1]
WINE = shutil.which("wine64") or shutil.which("wine")
OUTPUTS = [f"{a}[{i}]" for a in ("a", "z", "fs") for i in (1, 5)]
pytestmark = pytest.mark.wine


def _tools():
    missing = []
    if windows_compiler() is None:
        missing.append(f"{WINDOWS_CC} (apt-get install gcc-mingw-w64-x86-64)")
    if WINE is None:
        missing.append("wine64 or wine (apt-get install wine64)")
    if missing:
        pytest.skip("not installed: " + ", ".join(missing))


@pytest.fixture(scope="module")
def master(tmp_path_factory) -> Path:
    _tools()
    exe = tmp_path_factory.mktemp("win") / "win_master.exe"
    command = [windows_compiler(), "-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-static-libgcc",
               "-I", str(fmi_headers()), "-I", str(REPO / "fmu"), str(REPO / "tests" / "win_master.c"),
               str(REPO / "fmu" / "record_loop.c"), "-o", str(exe)]
    result = subprocess.run(command, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return exe


@pytest.fixture(scope="module")
def wine_env(tmp_path_factory):
    """A private wine prefix; its wineserver is stopped afterwards, so that nothing outlives the tests."""
    prefix = tmp_path_factory.mktemp("wineprefix")
    env = dict(os.environ, WINEPREFIX=str(prefix), WINEDEBUG="-all", WINEDLLOVERRIDES="mscoree,mshtml=")
    yield env
    server = shutil.which("wineserver")
    if server:
        subprocess.run([server, "-k"], env=env, capture_output=True, timeout=60)
        subprocess.run([server, "-w"], env=env, capture_output=True, timeout=60)


@pytest.mark.parametrize("fmi", [2, 3])
def test_fmu_carries_the_win64_binary(tmp_path, fmi):
    _tools()
    path = build_fmu(Building.paper(), fmi, tmp_path / "b.fmu", windows=True)
    assert WINDOWS_PLATFORM[fmi] in fmu_platforms(path)
    with zipfile.ZipFile(path) as zf:
        dll = zf.read(f"binaries/{WINDOWS_PLATFORM[fmi]}/IsolatedShearBuilding.dll")
    assert dll[:2] == b"MZ"  # a PE image
    assert fmpy.read_model_description(str(path)).coSimulation is not None


@pytest.mark.parametrize("fmi, input", [(2, "cubic"), (3, "linear")])
def test_windows_binary_under_wine_matches_linux(tmp_path, master, wine_env, record, fmi, input):
    building = Building.yielding().with_values({"k[3]": 2.1e5, "c[2]": 120.0})
    path = build_fmu(Building.paper(), fmi, tmp_path / "b.fmu", windows=True)
    unzipped = tmp_path / "unzipped"
    fmpy.extract(str(path), str(unzipped))
    md = fmpy.read_model_description(str(unzipped))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    with Simulator(5, fmi, fmu=path, outputs=OUTPUTS) as sim:
        linux = sim.run(building, record, input=input).values
        control = sim.step_control
    parameters = {**building.parameters(), **control}
    lines = [f"{INPUTS[input]} {record.dt!r} {record.ag.size} {len(parameters)} {len(OUTPUTS)}"]
    lines += [f"{vr[name]} {value!r}" for name, value in parameters.items()]
    lines.append(" ".join(str(vr[name]) for name in OUTPUTS))
    lines.append(" ".join(str(vr.get(name, 0)) for name in ("ag", "dag", "d2ag", "d3ag")))
    lines += [repr(float(a)) for a in record.ag]
    (tmp_path / "input.txt").write_text("\n".join(lines) + "\n")
    dll = unzipped / "binaries" / WINDOWS_PLATFORM[fmi] / "IsolatedShearBuilding.dll"
    run = subprocess.run([WINE, str(master), str(fmi), str(dll), md.guid, str(tmp_path / "input.txt"),
                          str(tmp_path / "output.txt")], env=wine_env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, f"wine: {run.stdout}\n{run.stderr}"
    windows = np.loadtxt(tmp_path / "output.txt")
    assert windows.shape == linux.shape
    assert np.abs(linux).max() > 1.0  # the building really moved
    # the same C compiled by gcc 12 for two platforms: equal to round-off (seen bit for bit)
    assert np.allclose(windows, linux, rtol=0, atol=1e-13 * np.abs(linux).max(axis=0))
