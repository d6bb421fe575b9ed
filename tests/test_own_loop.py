"""Issue #16 (F7): the "Your own loop" example of docs/architecture.md runs as written and tracks."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

DOC = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"


def _example() -> str:
    text = DOC.read_text(encoding="utf-8")
    section = text.split("## Your own loop", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, "the section has one runnable example"
    return blocks[0]


def test_the_own_loop_example_of_the_docs_runs_and_tracks(capsys):
    ns: dict = {}
    exec(compile(_example(), f"{DOC}:your-own-loop", "exec"), ns)  # noqa: S102
    out = capsys.readouterr().out
    assert re.search(r"t = 15\.000 s: \|x - x_d\| = \S+ V", out), out
    c = ns["c"]
    assert np.all(np.isfinite(ns["q"])) and np.all(np.isfinite(ns["tau"]))
    assert c.clock > 1.0  # the clock ran: the tip was seen and the trajectory started
    assert ns["error"] < 0.01, ns["error"]  # tracked_rms of the PSD: tracking by 15 s
    # the example's last error is the summary's final_error of the same 15 s run (issue #19's newcomer, finding 14:
    # it compared the tip after the last step with that step's x_d)
    from rfc.experiments import paper_config, simulate, with_changes

    _, summary = simulate(with_changes(paper_config(), {"sim": {"duration": 15.0}}), quiet=True)
    assert ns["error"] == summary["final_error"], (ns["error"], summary["final_error"])
