"""Issue #16 (F5): peak_torque_fraction comes from every step, not only the logged ones (both loops), and a
commanded torque above 100 % of the URDF's effort limit is a warning in the outcome sentence."""

from __future__ import annotations

import numpy as np
import pytest

from rfc.experiments import paper_config, with_changes
from rfc.results import summarize, torque_warning
from rfc.setup import build
from rfc.simulation import simulate


def _draw(j):
    from pathlib import Path

    import rfc.experiments as ex
    from rfc.sweep import load_spec, plan

    return plan(load_spec(Path(ex.__file__).parent / "robustness.toml"))[j].config


@pytest.mark.parametrize("loop", ["python", "compiled"])
def test_the_peak_torque_fraction_counts_every_step_with_a_sparse_log(loop):
    """With log_every = 37 the logged rows miss most steps; the summary's peak must be the every-step one
    (an independent run with log_every = 1, whose rows are every step)."""
    T = 1.0
    cfg = _draw(3)  # a robustness draw whose peak is at step 413 (the paper run's is at step 0, always logged)
    full = simulate(build(with_changes(cfg, {"sim": {"loop": loop, "log_every": 1}})), duration=T)
    sparse = simulate(build(with_changes(cfg, {"sim": {"loop": loop, "log_every": 37}})), duration=T)
    assert full.loop == sparse.loop == loop
    eff = full.setup.known.effort_limit
    every = np.max(np.abs(full.log["tau_cmd"]), axis=0) / eff
    logged_only = np.max(np.abs(sparse.log["tau_cmd"]), axis=0) / eff
    assert np.max(logged_only) < np.max(every)  # the sparse rows do miss the peak step (could be false)
    s = summarize(sparse)
    np.testing.assert_allclose(s["peak_torque_fraction_per_joint"], every, rtol=1e-12)
    assert s["peak_torque_fraction"] == pytest.approx(float(np.max(every)), rel=1e-12)
    np.testing.assert_allclose(sparse.tau_peak, full.tau_peak, rtol=1e-12)
    # the running max over every step equals the every-step log's own max
    np.testing.assert_allclose(full.tau_peak, np.max(np.abs(full.log["tau_cmd"]), axis=0), rtol=0)


def test_a_torque_above_the_effort_limit_is_a_warning():
    w = torque_warning([1.0056188554658383, 0.43], ["joint1", "joint2"], np.array([50.0, 30.0]), False)
    assert "joint 1 ('joint1') was commanded 100.6 % of its URDF effort limit (50.28 of 50 N m)" in w
    assert "joint 2" not in w
    assert "clipped" in torque_warning([1.2], [], np.array([10.0]), True)
    assert torque_warning([1.0, 0.5], [], np.array([1.0, 1.0]), False) == ""  # at the limit: no warning
