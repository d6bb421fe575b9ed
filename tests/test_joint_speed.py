"""A joint speed above the URDF's velocity limit is reported, not passed over silently.

A newcomer's Kinova run reached 142 % of a joint's velocity limit and nothing said so. The
summary carries the peak |q̇_i| / velocity_limit_i per joint (the KNOWN model's URDF limits),
and the outcome sentence (printed by the CLI on its ``outcome:`` line) warns about each joint
above 1. It is a warning, not an outcome: the outcome word stays what the tracking made it.
"""

from __future__ import annotations

import numpy as np
import pytest

from rfc.cli import summary_text
from rfc.experiments import paper_config, simulate
from rfc.results import joint_speed_summary, summarize


@pytest.fixture(scope="module")
def short_run():
    return simulate(paper_config(), duration=3.0, quiet=True)


def test_the_summary_gives_each_joints_peak_speed_against_the_known_urdf_limit(short_run):
    res, s = short_run
    known = res.setup.known
    peak = np.abs(np.asarray(res.log["qd"])).max(axis=0)  # independent of rfc.results
    assert s["peak_velocity_fraction_per_joint"] == pytest.approx((peak / known.velocity_limit).tolist())
    assert s["peak_velocity_fraction"] == pytest.approx(max(peak / known.velocity_limit))
    assert s["peak_velocity_fraction"] < 1.0 and s["joints_over_velocity_limit"] == []
    assert "velocity limit" not in s["outcome_reason"]


def test_a_joint_above_its_limit_is_named_in_the_outcome_sentence_and_the_cli_text(short_run):
    res, s0 = short_run
    known = res.setup.known
    peak = np.abs(np.asarray(res.log["qd"])).max(axis=0)
    saved = known.velocity_limit.copy()
    try:
        # the known URDF's limit of joint 2 at 1/1.42 of the speed it reached: 142 %, as on the Kinova
        known.velocity_limit = saved.copy()
        known.velocity_limit[1] = peak[1] / 1.42
        s = summarize(res)
    finally:
        known.velocity_limit = saved
    assert s["outcome"] == s0["outcome"]  # a warning, not another outcome
    over = s["joints_over_velocity_limit"]
    assert [o["joint"] for o in over] == [2] and over[0]["name"] == known.joint_names[1]
    assert over[0]["fraction"] == pytest.approx(1.42)
    assert s["peak_velocity_fraction_per_joint"][1] == pytest.approx(1.42)
    k = int(np.argmax(np.abs(res.log["qd"][:, 1])))
    assert over[0]["at_s"] == pytest.approx(float(res.log["t"][k]))
    reason = s["outcome_reason"]
    assert f"joint 2 ('{known.joint_names[1]}') reached 142 % of its URDF velocity limit" in reason
    first = summary_text(s).splitlines()[0]
    assert first.startswith("outcome: ") and "142 % of its URDF velocity limit" in first


def test_joints_without_a_urdf_limit_are_left_out_not_infinite():
    t = np.array([0.0, 0.1, 0.2])
    qd = np.array([[0.1, 3.0, -0.5], [0.4, -1.0, 0.2], [0.2, 0.0, 0.1]])
    out = joint_speed_summary(t, qd, np.array([0.2, 0.0, np.inf]), ["a", "b", "c"])
    assert out["peak_velocity_fraction_per_joint"] == [pytest.approx(2.0), None, None]
    assert out["peak_velocity_fraction"] == pytest.approx(2.0)
    assert out["joints_over_velocity_limit"] == [
        {"joint": 1, "name": "a", "fraction": pytest.approx(2.0), "peak_rad_s": 0.4, "limit_rad_s": 0.2,
         "at_s": 0.1}]
    none = joint_speed_summary(t, qd, np.zeros(3))
    assert none["peak_velocity_fraction"] is None and none["joints_over_velocity_limit"] == []
