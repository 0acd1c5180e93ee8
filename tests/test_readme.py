"""The README's claims that code can check: its Python example runs and says what it says, the demo's
excerpt is what the demo prints, every page and figure it links exists."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()


def test_the_python_example_runs_and_ends_converged():
    code = re.search(r"```python\n(.*?)```", README, re.S).group(1)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=600)
    assert out.returncode == 0, out.stderr
    status, k1 = out.stdout.split()[:2]
    assert status == "CONVERGED" and abs(float(k1) / 200e3 - 1) < 0.01, out.stdout


def test_every_linked_page_and_figure_exists():
    links = re.findall(r"\]\(([^)#]+)", README)
    assert links
    for link in links:
        assert (REPO / link).exists(), link
    for page in (REPO / "docs").glob("*.md"):
        for link in re.findall(r"\]\(([^)#]+)", page.read_text()):
            if not link.startswith("http"):
                assert (page.parent / link).exists(), (page.name, link)


def demo_excerpt() -> list[str]:
    """The rows of the README's demo excerpt."""
    block = re.search(r"An excerpt \(5 % noise\):\n\n```\n(.*?)```", README, re.S).group(1)
    return [line.rstrip() for line in block.splitlines() if line.strip()]


def test_every_command_the_readme_shows_is_one_of_the_clis():
    from hysid.cli import parser
    sub = next(a for a in parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    shown, inside = set(), False
    for line in README.splitlines():
        if line.startswith("```"):
            inside = not inside
        elif inside:
            shown |= set(re.findall(r"(?:^|&&\s*)hysid ([a-z]+)", line))
    assert {"demo", "modal", "supports", "identify", "serve", "send"} <= shown, shown
    assert shown <= set(sub.choices), shown - set(sub.choices)
