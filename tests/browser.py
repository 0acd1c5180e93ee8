"""A real browser for the tests: Debian's headless Chromium renders a page, says where its images and tables
landed and whether it decoded each image, and takes a screenshot of the whole page."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
#: no network, no profile, no GPU, no background services: the page is all there is
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--hide-scrollbars",
         "--force-device-scale-factor=1", "--disable-extensions", "--mute-audio"]
#: run in the page once it has loaded: where each image and table is (CSS px = screenshot px at scale 1),
#: each image's decoded size, the page's height; written into a hidden element that --dump-dom prints
PROBE = """<pre id="probe-boxes" hidden></pre><script>
window.addEventListener("load", () => {
  const box = e => { const r = e.getBoundingClientRect();
                     return {id: e.id, x: r.left + scrollX, y: r.top + scrollY, w: r.width, h: r.height}; };
  document.getElementById("probe-boxes").textContent = JSON.stringify({
    height: document.documentElement.scrollHeight,
    images: [...document.images].map(i => Object.assign(box(i), {complete: i.complete, naturalWidth: i.naturalWidth,
                                                                  naturalHeight: i.naturalHeight})),
    tables: [...document.querySelectorAll("table")].map(t => Object.assign(box(t), {rows: t.rows.length}))});
});
</script>"""


def _run(args: list[str], timeout: float = 120.0) -> subprocess.CompletedProcess:
    """Chromium with a fresh profile, in its own process group: whatever it spawns ends with it."""
    with tempfile.TemporaryDirectory(prefix="hysid-chromium-") as profile:
        proc = subprocess.Popen([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *args], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
        try:
            out, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, err = proc.communicate()
            raise RuntimeError(f"chromium did not finish within {timeout:g} s: {err[-2000:]}") from None
        finally:
            try:  # the renderer and helpers share its group: none outlives this call
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    if proc.returncode != 0:
        raise RuntimeError(f"chromium exited with {proc.returncode}: {err[-2000:]}")
    return subprocess.CompletedProcess(args, proc.returncode, out, err)


def layout(page: Path, width: int) -> dict:
    """Load a copy of `page` with the probe script added and return what the probe saw (see PROBE)."""
    probed = page.with_name(page.stem + ".probe.html")
    probed.write_text(page.read_text(encoding="utf-8").replace("</body>", PROBE + "</body>"), encoding="utf-8")
    try:
        dom = _run([f"--window-size={width},1000", "--virtual-time-budget=5000", "--dump-dom",
                    probed.resolve().as_uri()]).stdout
    finally:
        probed.unlink()
    found = re.search(r'<pre id="probe-boxes" hidden="">(.*?)</pre>', dom, re.S)
    if not found or not found.group(1).strip():
        raise RuntimeError(f"the probe did not run in {page}: {dom[-2000:]}")
    import html
    return json.loads(html.unescape(found.group(1)))


def screenshot(page: Path, png: Path, width: int, height: int) -> Path:
    """A screenshot of `page` (unchanged) in a window of width x height CSS px."""
    _run([f"--window-size={width},{height}", f"--screenshot={png.resolve()}", page.resolve().as_uri()])
    return png
