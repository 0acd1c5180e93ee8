"""The main job as a new user runs it: every case converges, the loss is found, the figures are written."""

from __future__ import annotations

import re

from hysid.demo import LOSS_FROM, RECORDS, run_demo


def test_demo_converges_and_finds_the_loss(tmp_path, capsys):
    assert run_demo(tmp_path, seed=1) == 0
    out = capsys.readouterr().out
    cases = re.findall(r"noise: (converged|NOT converged) in", out)
    assert cases == ["converged"] * 4, out  # the paper's building at 0, 5, 10 % and the yielding isolator
    found = re.search(r"was found at record (\d+)", out)
    assert found and LOSS_FROM <= int(found.group(1)) <= LOSS_FROM + 2, out
    assert "false alarms:" not in out
    assert len(re.findall(r"^\s+\d+\s+\d", out, re.M)) == RECORDS  # one line per monitored record
    # the README's excerpt is the demo's own output (the 5 % case comes first with those rows)
    from test_readme import demo_excerpt
    printed = [line.rstrip() for line in out.splitlines()]
    assert all(row in printed for row in demo_excerpt()), demo_excerpt()
    for name in ("fig2_accelerations.png", "fig3_hysteresis.png", "fig4_sequence.png"):
        assert (tmp_path / name).stat().st_size > 20_000
