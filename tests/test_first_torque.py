"""Issue #16 (F8): a sim.torque_limit_factor below the first step's commanded torque is named by the pre-flight
as a warning (the key, the value, the first step's fraction and a fix): the run that stops at t = 0 with an empty
log is no longer unannounced."""

from __future__ import annotations

import numpy as np
import pytest

from rfc import preflight
from rfc.experiments import paper_config, with_changes
from rfc.setup import build
from rfc.simulation import simulate


def _first_fraction():
    """Independently: the logged first step of a run with the guard off."""
    s = build(with_changes(paper_config(), {"sim": {"torque_limit_factor": 0.0, "log_every": 1}}))
    r = simulate(s, duration=0.002)
    return float(np.max(np.abs(r.log["tau_cmd"][0]) / s.known.effort_limit))


def test_a_factor_below_the_first_steps_torque_is_warned_before_simulating():
    need = _first_fraction()  # 0.0355 on the paper run
    rep = preflight.check(with_changes(paper_config(), {"sim": {"torque_limit_factor": 0.02}}))
    bad = [f for f in rep.warnings if f.check == "torque"]
    assert len(bad) == 1, rep.text()
    assert "sim.torque_limit_factor = 0.02" in bad[0].message and f"{need:.3g} x its URDF effort limit" in bad[0].message
    assert f"raise sim.torque_limit_factor above {need:.3g}" in bad[0].fix
    assert "the run will stop at t = 0" in bad[0].message
    assert not [f for f in rep.infeasible if f.check == "torque"]


def test_the_default_factor_passes_and_the_guard_off_is_not_checked():
    ok = [f for f in preflight.check(paper_config()).findings if f.check == "torque"]
    assert len(ok) == 1 and ok[0].level == "ok"
    off = preflight.check(with_changes(paper_config(), {"sim": {"torque_limit_factor": 0.0}}))
    assert not [f for f in off.findings if f.check == "torque"]
    just = preflight.check(with_changes(paper_config(), {"sim": {"torque_limit_factor": 1.05 * _first_fraction()}}))
    assert [f.level for f in just.findings if f.check == "torque"] == ["ok"]
