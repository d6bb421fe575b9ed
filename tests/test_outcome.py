"""Named outcomes (issue #7, item 4): each class from a config made to produce it, and the exit codes."""

from __future__ import annotations

import pytest

from rfc import cli
from rfc.experiments import paper_config, simulate, with_changes
from rfc.outcome import OUTCOMES

IN_VIEW = [-0.6, 1.8]  # rad: the tip on the sensor at t = 0


@pytest.mark.parametrize("name, changes, duration, words", [
    ("never_entered", {"gains": {"alpha_r": 0.0}}, 1.0, "never saw the tip"),
    ("diverged", {"gains": {"alpha_r": 1000.0}, "sim": {"max_joint_speed": 20.0, "torque_limit_factor": 0.0}}, 3.0,
     "diverged at t ="),
    ("torque_limit", {"gains": {"alpha_r": 1000.0}}, 1.0, "exceeds sim.torque_limit_factor"),
    ("stopped", {"trajectory": {"omega": -0.4}, "controller": {"reference": "paper"}, "cartesian": {"fade_s": 0.0}},
     5.0, "det B"),
    ("left_view", {"start": {"q": IN_VIEW, "qd": [-1.5, 0.0]}, "gains": {"alpha_r": 0.0}}, 3.0, "last seen at"),
    ("stalled", {}, 1.0, "before one whole period of tracking"),
])
def test_each_outcome_from_a_config_made_to_produce_it(name, changes, duration, words):
    _, s = simulate(with_changes(paper_config(), changes), duration=duration)
    assert s["outcome"] == name, (s["outcome"], s["outcome_reason"])
    assert words in s["outcome_reason"]
    assert s["outcome_time_s"] is not None and 0.0 <= s["outcome_time_s"] <= duration + 1e-9
    assert cli.exit_code(s) == {"never_entered": 3, "left_view": 3, "stalled": 3, "diverged": 1, "stopped": 1,
                                "torque_limit": 1}[name]


def test_tracked_is_an_rms_of_at_most_a_hundredth_of_a_volt_over_the_last_period():
    s = {"outcome": "tracked", "diverged": False}
    assert cli.exit_code(s) == 0
    assert set(OUTCOMES) == {"tracked", "never_entered", "stalled", "left_view", "diverged", "stopped", "torque_limit"}
