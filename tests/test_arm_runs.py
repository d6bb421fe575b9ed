"""Each shipped example-robot-data arm tracks from outside the view (issue #17, acceptance), through
``robot.example_robot_data`` and through a plain ``robot.urdf`` path to the same file.

Budget (CI, 2 cores): one 15 s run per arm by name (long enough for the tip to enter the view, x_d
to reach the whole circle, w = 1, and the image error to settle near it on every arm) and a 1 s run
by path that must repeat the first second of it exactly. A "tracked" outcome needs a whole period
after w = 1 (26 s and more); the full 60 s runs' numbers, all tracked, are in docs/robots.md.
"""

from __future__ import annotations

import numpy as np
import pytest

from rfc import config
from rfc.experiments import shipped, simulate
from rfc.robot import EXAMPLE_ROBOTS, example_robot_data_dir

#: The arms whose shipped config is run here: 15 s by name, 1 s by path (docs/robots.md: every arm's 60 s numbers).
TRACKING = ["ur3", "ur10", "panda", "kinova", "xarm7", "z1", "so100", "so101"]
DURATION_S = 15.0

_runs: dict = {}


def _by_name(name):
    if name not in _runs:
        _runs[name] = simulate(config.load(shipped(name)), duration=DURATION_S)
    return _runs[name]


def _by_path(name) -> dict:
    cfg = config.load(shipped(name))
    rel, flange, lock = EXAMPLE_ROBOTS[name]
    cfg["robot"].update(example_robot_data="", urdf=str(example_robot_data_dir() / rel), flange=flange,
                        lock_joints=list(cfg["robot"]["lock_joints"] or lock))
    return config.validate({k: v for k, v in cfg.items() if not k.startswith("_")})


@pytest.mark.parametrize("name", TRACKING)
def test_the_arm_enters_the_view_and_tracks_by_name(name):
    res, s = _by_name(name)
    assert s["start_outside_view"] is True, s["outcome_reason"]
    assert not s["diverged"], s["outcome_reason"]
    assert s["entered_view_s"] is not None and s["entered_view_s"] < 5.0, s["entered_view_s"]
    assert s["w_reached_1_s"] is not None and s["w_reached_1_s"] < DURATION_S - 2.0, s["outcome_reason"]
    # on the whole circle for at least the last 2 s, seen all along, and near it: the RMS image error over
    # the last 2 s below 4 % of the circle's radius (a 60 s run's last period is below 0.01 V: docs/robots.md)
    t = np.asarray(res.log["t"])
    last = t >= t[-1] - 2.0
    assert np.all(np.asarray(res.log["seen"])[last])
    e = np.linalg.norm(np.asarray(res.log["x"])[last] - np.asarray(res.log["x_d"])[last], axis=1)
    radius = res.setup.cfg["trajectory"]["radius"]
    assert np.sqrt(np.mean(e ** 2)) < 0.04 * radius, np.sqrt(np.mean(e ** 2))
    assert abs(s["energy_residual"]) < 0.02  # the energy balance of (37) closes: the law is the proof's


@pytest.mark.parametrize("name", TRACKING)
def test_the_same_arm_through_a_plain_urdf_path_runs_the_same(name):
    res, _ = _by_name(name)
    res2, s2 = simulate(_by_path(name), duration=1.0)
    assert res2.setup.known.source != res.setup.known.source  # a file path, not the example-robot-data name
    assert not s2["diverged"] and s2["start_outside_view"] is True
    n = len(res2.log["t"])
    for key in ("q", "tau", "x"):
        a, b = np.asarray(res.log[key][:n], float), np.asarray(res2.log[key], float)
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-9, err_msg=key)
