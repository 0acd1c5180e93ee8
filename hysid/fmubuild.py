"""Build the IsolatedShearBuilding FMU (sources, Linux binary, and a win64 binary when a mingw-w64 cross
compiler is at hand) and the record-loop library from the C sources in fmu/, with a cache."""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import fmpy

from hysid import __version__, fmuconfig
from hysid.building import PARAMETER_ARRAYS, Building
from hysid.modeldescription import (
    HEADER_FILES,
    MODEL_IDENTIFIER,
    SOURCE_FILES,
    build_description,
    instantiation_token,
    model_description,
)

#: the warnings the model is held to (the Reference-FMUs' set); -O3 without fast-math keeps IEEE results
CFLAGS = ("-std=c99", "-O3", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-fPIC", "-fvisibility=hidden")
#: the same for the mingw-w64 cross compiler (a DLL exports what FMI2_Export marks; no -fPIC on Windows)
WINDOWS_CFLAGS = ("-std=c99", "-O3", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-static-libgcc")
#: Debian's cross compiler for 64-bit Windows (package gcc-mingw-w64-x86-64)
WINDOWS_CC = "x86_64-w64-mingw32-gcc"
HEADERS = {2: ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
           3: ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")}
#: the binaries/ folder of a win64 binary, by FMI version
WINDOWS_PLATFORM = {2: "win64", 3: "x86_64-windows"}
#: the importer-side loop (fmu/record_loop.c), its library's file name
RECORD_LOOP_SOURCE = "record_loop.c"
RECORD_LOOP_HEADER = "record_loop.h"
RECORD_LOOP_LIBRARY = "libhysid_record_loop.so"


class FMUBuildError(RuntimeError):
    """The FMU could not be built; the message says what is missing or what the compiler said."""


def c_sources() -> Path:
    """The folder holding the C model: installed as hysid/_csrc, or fmu/ in a checkout."""
    try:
        return fmuconfig.c_sources()
    except FileNotFoundError as exc:
        raise FMUBuildError(str(exc)) from None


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


def windows_compiler() -> str | None:
    """The mingw-w64 cross compiler ($CC_WIN64, else x86_64-w64-mingw32-gcc on PATH), or None."""
    for name in filter(None, (os.environ.get("CC_WIN64"), WINDOWS_CC)):
        path = shutil.which(name)
        if path:
            return path
    return None


def _compile(command: list[str], what: str) -> None:
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise FMUBuildError(f"compiling {what} failed ({' '.join(command)}):\n{result.stderr}")


def write_sources(building: Building, fmi: int, root: Path) -> None:
    """Lay out an unzipped source FMU for `building` in `root` (no binary yet)."""
    src = c_sources()
    (root / "sources").mkdir(parents=True, exist_ok=True)
    for name in (*HEADER_FILES, *SOURCE_FILES[fmi]):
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
    (root / "modelDescription.xml").write_text(model_description(building, fmi))
    if fmi == 3:
        (root / "sources" / "buildDescription.xml").write_text(build_description())


def compile_binary(root: Path, fmi: int) -> Path:
    """Compile the sources in `root` into binaries/<platform>/IsolatedShearBuilding.so."""
    if sys.platform != "linux":
        raise FMUBuildError(f"building the binary is supported on Linux only, not {sys.platform}; "
                            "compile the source FMU with fmpy.build.build_platform_binary")
    out = root / "binaries" / binary_dir(fmi) / f"{MODEL_IDENTIFIER}.so"
    return _compile_fmu(root, fmi, [compiler(), *CFLAGS], out, ["-lm"], "the FMU")


def compile_windows_binary(root: Path, fmi: int) -> Path:
    """Cross-compile the sources in `root` into binaries/win64 (FMI 2) or x86_64-windows (FMI 3)."""
    cc = windows_compiler()
    if cc is None:
        raise FMUBuildError(f"no mingw-w64 cross compiler found: install {WINDOWS_CC} (Debian package "
                            "gcc-mingw-w64-x86-64) or set CC_WIN64 to build the win64 binary")
    out = root / "binaries" / WINDOWS_PLATFORM[fmi] / f"{MODEL_IDENTIFIER}.dll"
    return _compile_fmu(root, fmi, [cc, *WINDOWS_CFLAGS], out, [], "the FMU's win64 binary")


def _compile_fmu(root: Path, fmi: int, cc: list[str], out: Path, libs: list[str], what: str) -> Path:
    """Compile the FMU's sources in `root` with the compiler command `cc` into the shared library `out`: each source
    to an object on its own core (the integrator's, with the sensitivities, takes most of a build), then linked."""
    out.parent.mkdir(parents=True, exist_ok=True)
    sources = [root / "sources" / f for f in SOURCE_FILES[fmi]]
    with tempfile.TemporaryDirectory(prefix="hysid-objects-") as tmp:  # not in `root`: it is zipped whole
        objects = [str(Path(tmp) / f"{source.stem}.o") for source in sources]
        with ThreadPoolExecutor(max(1, min(len(sources), os.cpu_count() or 1))) as pool:
            list(pool.map(lambda so: _compile([*cc, "-c", "-I", str(root / "sources"), str(so[0]), "-o", so[1]],
                                              what), zip(sources, objects)))
        _compile([*cc, "-shared", *objects, "-o", str(out), *libs], what)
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
              binary: bool = True, windows: bool | None = None) -> Path:
    """Write the FMU for `building` (default: the paper's) to `out`: sources, and the binaries if `binary`.

    `windows`: also cross-compile the win64 binary; None does so when the cross compiler is found,
    True requires it (FMUBuildError naming the missing compiler), False skips it.
    """
    building = building or Building.paper()
    if fmi not in (2, 3):
        raise FMUBuildError(f"FMI version must be 2 or 3, not {fmi}")
    out = Path(out) if out else Path(f"{MODEL_IDENTIFIER}.fmu")
    with tempfile.TemporaryDirectory(prefix="hysid-fmu-") as tmp:
        root = Path(tmp)
        write_sources(building, fmi, root)
        if binary:
            compile_binary(root, fmi)
            if windows or (windows is None and windows_compiler() is not None):
                compile_windows_binary(root, fmi)
        return zip_fmu(root, out)


def fmu_platforms(path: str | Path) -> list[str]:
    """The binaries/ platforms an FMU carries."""
    with zipfile.ZipFile(path) as zf:
        return sorted({n.split("/")[1] for n in zf.namelist() if n.startswith("binaries/") and n.count("/") >= 2})


def cache_dir() -> Path:
    """Where built FMUs are kept: $HYSID_CACHE, else $XDG_CACHE_HOME/hysid, else ~/.cache/hysid."""
    if os.environ.get("HYSID_CACHE"):
        return Path(os.environ["HYSID_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "hysid"


def _digest(*names: str, extra: str = "") -> str:
    h = hashlib.sha256(f"{__version__} {CFLAGS} {platform.machine()} {extra}".encode())
    src = c_sources()
    for name in names:
        h.update((src / name).read_bytes())
    for name in ("modeldescription.py", "fmubuild.py", "fmuconfig.py"):
        h.update((Path(__file__).parent / name).read_bytes())
    return h.hexdigest()[:16]


def cached_fmu(levels: int = 5, fmi: int = 2) -> Path:
    """The FMU of `levels` levels from the cache (Linux binary only), built on first use.

    Start values in the cached FMU are the paper building's; the simulator sets every parameter
    before each run, so one binary serves every building with that number of levels.
    """
    digest = _digest(*HEADER_FILES, *SOURCE_FILES[fmi], extra=str(fmi))
    path = cache_dir() / digest / f"{MODEL_IDENTIFIER}_N{levels}_fmi{fmi}.fmu"
    if not path.is_file():
        build_fmu(Building.paper(levels), fmi, path, windows=False)
    return path


def record_loop_library() -> Path:
    """The record-loop library (fmu/record_loop.c) from the cache, compiled on first use."""
    path = cache_dir() / _digest(RECORD_LOOP_SOURCE, RECORD_LOOP_HEADER, extra="loop") / RECORD_LOOP_LIBRARY
    if path.is_file():
        return path
    if sys.platform != "linux":
        raise FMUBuildError(f"building the record loop is supported on Linux only, not {sys.platform}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".so.part")
    os.close(fd)
    try:
        _compile([compiler(), *CFLAGS, "-shared", "-I", str(fmi_headers()), str(c_sources() / RECORD_LOOP_SOURCE),
                  "-o", tmp], "the record loop")
        os.replace(tmp, path)  # atomic: a concurrent builder never loads half a library
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path
