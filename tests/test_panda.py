"""Any URDF for real (issue #7, item 7): the Panda from example-robot-data and from a plain URDF path."""

from __future__ import annotations

import copy

import pytest

from rfc import config, preflight
from rfc.errors import ConfigError
from rfc.experiments import shipped, simulate
from rfc.robot import EXAMPLE_ROBOTS, example_robot_data_dir
from rfc.setup import known_arm

FINGERS = ["panda_finger_joint1", "panda_finger_joint2"]


def _lines(path) -> int:
    return sum(1 for line in path.read_text().splitlines() if line.strip() and not line.strip().startswith("#"))


@pytest.fixture(scope="module")
def panda():
    return config.load(shipped("panda"))


def test_panda_toml_is_short_and_designed(panda):
    assert _lines(shipped("panda")) <= 25
    rep = preflight.check(panda)
    assert not rep.infeasible, rep.text()
    assert {"robot.plane_height", "cartesian.centre", "gains.K_s", "gains.alpha_r", "start.q",
            "regions.x_E", "regions.a"} <= set(rep.designed)


def test_lock_joints_locks_the_fingers(panda):
    assert known_arm(panda).nq == 7
    cfg = copy.deepcopy(panda)
    cfg["robot"]["lock_joints"] = ["panda_finger_joint1"]
    assert known_arm(cfg).nq == 8
    cfg["robot"]["lock_joints"] = ["panda_thumb"]
    with pytest.raises(ConfigError, match="panda_finger_joint2") as e:  # the message lists the joints
        known_arm(cfg)
    assert e.value.key == "robot.lock_joints" and "panda_thumb" in str(e.value)


def test_a_plain_urdf_path_designs_the_same_and_runs(panda, tmp_path):
    path = example_robot_data_dir() / EXAMPLE_ROBOTS["panda"][0]
    cfg = copy.deepcopy(panda)
    cfg["robot"].update(example_robot_data="", urdf=str(path), flange="panda_hand", lock_joints=FINGERS)
    cfg = config.validate({k: v for k, v in cfg.items() if not k.startswith("_")})
    a, b = preflight.check(panda), preflight.check(cfg)
    assert not b.infeasible
    assert b.designed.keys() == a.designed.keys()
    for k in a.designed:
        assert b.designed[k] == pytest.approx(a.designed[k], abs=1e-9), k
    _, s = simulate(cfg, duration=1.0)
    assert not s["diverged"] and s["outcome"] in ("never_entered", "stalled", "too_short")  # 1 s: still reaching


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_the_6_and_7_dof_examples_track_from_what_the_design_fills(name):
    """Issue #7: the Panda and UR5 runs track from designed boxes (and designed regions, K_s, α_r)."""
    cfg = config.load(shipped(name))
    rep = preflight.check(cfg)
    assert not rep.infeasible, rep.text()
    assert {"cartesian.centre", "gains.K_s", "gains.alpha_r", "regions.a", "robot.plane_height"} <= set(rep.designed)
    res, s = simulate(cfg)
    assert s["outcome"] == "tracked", s["outcome_reason"]
    assert s["rms_error_last_period"] <= 0.01 and not s["diverged"]
    assert abs(s["energy_residual"]) < 0.02  # the energy oracle balances: the law is the proof's
