"""Issue #16 (F9): the wording a newcomer tripped on: a full stop before "Fix:", the whole-sensor occluder in the
occluders' [x0, y0, x1, y1] order, "the default bounds" when the seek's bounds were defaults, "1 stretch", and a
success map whose title and legend count the draws it cannot draw."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import numpy as np
import pandas as pd
import pytest

from rfc import preflight
from rfc.errors import InfeasibleError
from rfc.experiments import paper_config, with_changes


def test_a_full_stop_before_fix():
    rep = preflight.Report(cfg={}, designed={})
    rep.add("seek", "warning", "the bounds are defaults and the seek use them", "declare [uncertainty]")
    rep.add("sensor", "warning", "a sentence that ends.", "do this")
    text = rep.text()
    assert "the seek use them. Fix: declare [uncertainty]" in text
    assert "a sentence that ends. Fix: do this" in text and ".. Fix" not in text
    msg = str(InfeasibleError([("p4", "J is singular", "lower L_k"), ("p5", "done.", "x")]))
    assert "p4: J is singular. Fix: lower L_k" in msg and "p5: done. Fix: x" in msg


def test_the_whole_sensor_occluder_is_named_in_the_occluders_order():
    cfg = with_changes(paper_config(), {"camera": {"sensor": {"occluders": [[-6.0, -7.0, 6.0, 7.0]]}}})
    rep = preflight.check(cfg)
    f = [x for x in rep.findings if x.check == "occluders" and "whole sensor" in x.message]
    assert f, rep.text()
    assert "[x0, y0, x1, y1] = [-5.0, -5.0, 5.0, 5.0]" in f[0].message
    assert "[-5.0, 5.0, -5.0, 5.0]" not in f[0].message


def test_the_seek_sentence_names_default_or_declared_bounds():
    from rfc.outcome import _bounds_words
    from rfc.setup import build

    assert _bounds_words(build(paper_config()))[0] == "the default bounds (no [uncertainty] table)"
    declared = build(_robustness_first())
    assert _bounds_words(declared)[0] == "the declared bounds"


def _robustness_first():
    from pathlib import Path

    from rfc.sweep import load_spec, plan

    import rfc.experiments as ex

    spec = load_spec(Path(ex.__file__).parent / "robustness.toml")
    return plan(spec)[0].config


def test_one_stretch_is_singular():
    from rfc.results import prediction_words

    one = prediction_words({"predicted_s": 0.05, "prediction_stretches": 1, "longest_prediction_s": 0.05,
                            "prediction_bound_s": 0.1})
    assert "(1 stretch," in one and "stretches" not in one
    assert "(2 stretches," in prediction_words({"predicted_s": 0.05, "prediction_stretches": 2,
                                                  "longest_prediction_s": 0.03, "prediction_bound_s": 0.1})


def test_the_success_map_counts_the_skipped_draws(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    from rfc import sweep_plots

    seen = {}

    def grab(self, path, **kw):
        ax = self.axes[0]
        seen["title"] = ax.get_title()
        seen["legend"] = [t.get_text() for t in ax.get_legend().get_texts()]
        seen["dots"] = sum(len(c.get_offsets()) for c in ax.collections if hasattr(c, "get_offsets"))

    monkeypatch.setattr(Figure, "savefig", grab)
    nan = float("nan")
    table = pd.DataFrame({"outcome": ["tracked"] * 5 + ["stalled"] + ["skipped"] * 9,
                          "start_tip_x_m": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6] + [nan] * 9,
                          "start_tip_y_m": [0.1] * 6 + [nan] * 9})

    class Spec:
        name = "robustness"

    sweep_plots.success_map(table, Spec(), tmp_path / "m.png")
    assert "6 of 15 draws drawn" in seen["title"], seen
    assert "15 runs" not in seen["title"]
    assert any(t.startswith("skipped") and ": 9 (9 without a start position, not drawn)" in t for t in seen["legend"]), seen
    assert any(": 5" in t and t.startswith("tracked") for t in seen["legend"]), seen


def test_no_full_stop_before_a_semicolon_clause():
    from rfc.outcome import join_clause

    assert join_clause("the tip sits still.", "; the measurement was lost") == "the tip sits still; the measurement was lost"
    assert join_clause("tracked", "; warning: x") == "tracked; warning: x"
    assert join_clause("done.", "") == "done."
