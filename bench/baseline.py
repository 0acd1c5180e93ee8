"""The code before a change, for side-by-side benchmarks: a git revision (default BEFORE, main when the
speed work began) unpacked into a temporary folder, and Python code run against it in a subprocess
with its own FMU cache."""

from __future__ import annotations

import atexit
import json
import os
import shutil
import subprocess
import sys
import tempfile
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: main when the speed work (issue 10) began: the code before this change
BEFORE = "9f69246"


@cache
def tree(rev: str = BEFORE) -> Path:
    """`rev` of this repository unpacked into a temporary folder (removed at exit)."""
    folder = Path(tempfile.mkdtemp(prefix=f"hysid-{rev}-"))
    atexit.register(shutil.rmtree, folder, True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return folder


def run(code: str, payload: object = None, rev: str = BEFORE) -> object:
    """Run `code` with `rev`'s hysid first on the path: it finds the JSON `payload` as PAYLOAD and
    leaves its answer, JSON-ready, in RESULT."""
    old = tree(rev)
    wrapper = ("import json, sys\nimport hysid\n"
               f"assert hysid.__file__.startswith({str(old)!r}), hysid.__file__\n"
               "PAYLOAD = json.load(sys.stdin)\n" + code + "\nprint('@@RESULT@@' + json.dumps(RESULT))\n")
    env = dict(os.environ, PYTHONPATH=f"{old}{os.pathsep}{old / 'tests'}{os.pathsep}{old / 'bench'}",
               HYSID_CACHE=str(old / ".hysid-cache"))
    out = subprocess.run([sys.executable, "-c", wrapper], input=json.dumps(payload), capture_output=True, text=True,
                         env=env, cwd=old)
    if out.returncode != 0:
        raise RuntimeError(f"the {rev} code failed:\n{out.stderr}")
    line = next(x for x in out.stdout.splitlines() if x.startswith("@@RESULT@@"))
    return json.loads(line[len("@@RESULT@@"):])
