"""Build the IsolatedShearBuilding FMU (source + Linux binary) from the C model in fmu/, with a cache."""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import fmpy

from hysid import __version__
from hysid.building import PARAMETER_ARRAYS, Building
from hysid.modeldescription import (
    MODEL_IDENTIFIER,
    SOURCE_FILES,
    build_description,
    instantiation_token,
    model_description,
)

#: the warnings the model is held to (the Reference-FMUs' set); -O2 and no fast-math keep IEEE results
CFLAGS = ("-std=c99", "-O3", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-fPIC", "-fvisibility=hidden")
HEADERS = {2: ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
           3: ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")}


class FMUBuildError(RuntimeError):
    """The FMU could not be built; the message says what is missing or what the compiler said."""


def c_sources() -> Path:
    """The folder holding the C model: installed as hysid/_csrc, or fmu/ in a checkout."""
    for candidate in (Path(__file__).parent / "_csrc", Path(__file__).parents[1] / "fmu"):
        if (candidate / "model.c").is_file():
            return candidate
    raise FMUBuildError("the C sources of the FMU (model.c) are not installed with hysid")


def fmi_headers() -> Path:
    """The FMI headers that fmpy ships (c-code/)."""
    return Path(fmpy.__file__).parent / "c-code"


def binary_dir(fmi: int) -> str:
    """The platform folder under binaries/ for this machine."""
    return fmpy.platform if fmi == 2 else fmpy.platform_tuple


def compiler() -> str:
    """The C compiler to use: $CC, else cc or gcc or clang on PATH."""
    for name in filter(None, (os.environ.get("CC"), "cc", "gcc", "clang")):
        path = shutil.which(name)
        if path:
            return path
    raise FMUBuildError("no C compiler found: install gcc (or clang) or set CC to build the FMU's binary")


def write_sources(building: Building, fmi: int, root: Path) -> None:
    """Lay out an unzipped source FMU for `building` in `root` (no binary yet)."""
    src = c_sources()
    (root / "sources").mkdir(parents=True, exist_ok=True)
    for name in ("config.h", "model.h", *SOURCE_FILES[fmi]):
        shutil.copy2(src / name, root / "sources" / name)
    for name in HEADERS[fmi]:
        shutil.copy2(fmi_headers() / name, root / "sources" / name)
    starts = "".join(f"#define START_{name.upper()} {{{', '.join(repr(float(v)) for v in getattr(building, name))}}}\n"
                     for name in PARAMETER_ARRAYS)
    (root / "sources" / "levels.h").write_text(
        "/* written by hysid for this FMU: number of levels, instantiation token, start values */\n"
        f"#define NLEVELS {building.levels}\n"
        f'#define INSTANTIATION_TOKEN "{instantiation_token(building.levels)}"\n' + starts
    )
    (root / "modelDescription.xml").write_text(model_description(building, fmi, src / "config.h"))
    if fmi == 3:
        (root / "sources" / "buildDescription.xml").write_text(build_description())


def compile_binary(root: Path, fmi: int) -> Path:
    """Compile the sources in `root` into binaries/<platform>/IsolatedShearBuilding.so."""
    if sys.platform != "linux":
        raise FMUBuildError(f"building the binary is supported on Linux only, not {sys.platform}; "
                            "compile the source FMU with fmpy.build.build_platform_binary")
    out = root / "binaries" / binary_dir(fmi) / f"{MODEL_IDENTIFIER}.so"
    out.parent.mkdir(parents=True, exist_ok=True)
    sources = [str(root / "sources" / f) for f in SOURCE_FILES[fmi]]
    command = [compiler(), *CFLAGS, "-shared", "-I", str(root / "sources"), *sources, "-o", str(out), "-lm"]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise FMUBuildError(f"compiling the FMU failed ({' '.join(command)}):\n{result.stderr}")
    return out


def zip_fmu(root: Path, filename: Path) -> Path:
    """Zip an unzipped FMU folder into `filename` atomically (concurrent builders never see half a file)."""
    filename.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=filename.parent, suffix=".part")
    os.close(fd)
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(root.rglob("*")):
            if path.is_file():
                zf.write(path, path.relative_to(root).as_posix())
    os.replace(tmp, filename)
    return filename


def build_fmu(building: Building | None = None, fmi: int = 2, out: str | Path | None = None,
              binary: bool = True) -> Path:
    """Write the FMU for `building` (default: the paper's) to `out`: sources, and the binary if `binary`."""
    building = building or Building.paper()
    if fmi not in (2, 3):
        raise FMUBuildError(f"FMI version must be 2 or 3, not {fmi}")
    out = Path(out) if out else Path(f"{MODEL_IDENTIFIER}.fmu")
    with tempfile.TemporaryDirectory(prefix="hysid-fmu-") as tmp:
        root = Path(tmp)
        write_sources(building, fmi, root)
        if binary:
            compile_binary(root, fmi)
        return zip_fmu(root, out)


def cache_dir() -> Path:
    """Where built FMUs are kept: $HYSID_CACHE, else $XDG_CACHE_HOME/hysid, else ~/.cache/hysid."""
    if os.environ.get("HYSID_CACHE"):
        return Path(os.environ["HYSID_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "hysid"


def _source_digest(fmi: int) -> str:
    h = hashlib.sha256(f"{__version__} {CFLAGS} {platform.machine()} {fmi}".encode())
    src = c_sources()
    for name in ("config.h", "model.h", *SOURCE_FILES[fmi]):
        h.update((src / name).read_bytes())
    for name in ("modeldescription.py", "fmubuild.py"):
        h.update((Path(__file__).parent / name).read_bytes())
    return h.hexdigest()[:16]


def cached_fmu(levels: int = 5, fmi: int = 2) -> Path:
    """The FMU of `levels` levels from the cache, built on first use.

    Start values in the cached FMU are the paper building's; the simulator sets every parameter
    before each run, so one binary serves every building with that number of levels.
    """
    path = cache_dir() / _source_digest(fmi) / f"{MODEL_IDENTIFIER}_N{levels}_fmi{fmi}.fmu"
    if not path.is_file():
        build_fmu(Building.paper(levels), fmi, path)
    return path
