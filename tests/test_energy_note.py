"""Issue #16 (F6): an energy residual that is n/a says why (the summary's energy_residual_note, the terminal)."""

from __future__ import annotations

import numpy as np

from rfc.results import energy_residual_note


def test_a_residual_with_a_value_has_no_note():
    assert energy_residual_note({"energy_residual": 0.01, "rho": np.zeros(5), "uncovered_steps": 0}) is None


def test_a_non_positive_dissipation_over_the_covered_steps_is_named_with_its_numbers():
    note = energy_residual_note({"energy_residual": None, "rho": np.zeros(60000), "uncovered_steps": 11900,
                                 "dissipated": -0.434})
    assert note.startswith("n/a: ")
    assert "-0.434 <= 0" in note and "48100 covered of 60000 steps" in note and "11900 uncovered" in note


def test_too_short_a_log_is_named():
    assert "fewer than two logged steps" in energy_residual_note({"energy_residual": None, "rho": np.zeros(0)})


def test_the_terminal_prints_the_note_for_n_a():
    from rfc import cli

    text = cli.summary_text({"energy_residual": None, "energy_residual_note": "n/a: because"})
    assert "energy residual: n/a: because" in text
