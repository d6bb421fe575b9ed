"""After a compiled run the Python ``pinocchio.Data`` of the plant and of the known arm hold what the Python
loop leaves in them (rfc.compiled.refresh_python_data): a user who calls robot functions afterwards, or reads
``setup.known.flange_placement``, gets the final step's values, not the state before the run.

Each case runs the same config on both loops and compares, exactly, the plant's joint placements, joint
velocities, tip placement and joint accelerations, and the known arm's joint placements, flange placement and
torque regressor: a run to its end (with and without the seek's Python steps first), a torque stop and a
divergence (the Data of the diverged step's start and its ABA). Skipped only without the native build."""

from __future__ import annotations

import warnings

import numpy as np
import pinocchio as pin
import pytest

from rfc import native
from rfc.errors import DivergenceError
from rfc.experiments import paper_config, with_changes
from rfc.setup import build
from rfc.simulation import simulate


@pytest.fixture(scope="module", autouse=True)
def _native_or_skip():
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        if native.load() is None:
            pytest.skip("the native library is unavailable")


def _run(cfg, kind, duration):
    s = build(with_changes(cfg, {"sim": {"loop": kind}}))
    try:
        r = simulate(s, duration=duration)
    except DivergenceError as exc:
        r = exc.result
    assert r.loop == kind
    return s, r


def _state(s):
    pd, kd = s.physics.data, s.known.data
    tip, fl = s.physics.tip_id, s.known.flange_id
    return {
        "plant.oMi": np.array([m.homogeneous for m in pd.oMi]),
        "plant.v": np.array([m.vector for m in pd.v]),
        "plant.oMf[tip]": pd.oMf[tip].homogeneous.copy(),
        "plant.ddq": np.array(pd.ddq),
        "plant.a": np.array([m.vector for m in pd.a]),
        "plant.f": np.array([f.vector for f in pd.f]),
        "known.oMi": np.array([m.homogeneous for m in kd.oMi]),
        "known.oMf[flange]": kd.oMf[fl].homogeneous.copy(),
        "known.flange_placement": s.known.flange_placement.homogeneous.copy(),
        "known.regressor": np.array(kd.jointTorqueRegressor),
    }


def _same_data(cfg, duration, error=""):
    a, ra = _run(cfg, "python", duration)
    b, rb = _run(cfg, "compiled", duration)
    assert ra.steps == rb.steps and ra.error.startswith(error) and rb.error == ra.error
    sa, sb = _state(a), _state(b)
    fresh = _state(build(with_changes(cfg, {"sim": {"loop": "python"}})))
    for key in sa:
        np.testing.assert_array_equal(sb[key], sa[key], err_msg=key)
    # the check can fail: the run moved the arm, so the Data of an untouched setup differs
    assert not np.array_equal(sa["known.oMf[flange]"], fresh["known.oMf[flange]"])
    assert not np.array_equal(sa["plant.oMf[tip]"], fresh["plant.oMf[tip]"])
    return b, rb


def test_data_after_a_run_to_its_end():
    b, rb = _same_data(with_changes(paper_config(), {"cartesian": {"seek": False}}), 0.3)
    # the known arm's flange placement is that of the last logged q (an independent Data)
    robot = b.known
    data = robot.model.createData()
    pin.computeFrameJacobian(robot.model, data, rb.log["q"][-1], robot.flange_id,
                             pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    np.testing.assert_array_equal(robot.flange_placement.homogeneous, data.oMf[robot.flange_id].homogeneous)


def test_data_after_the_seek_then_the_kernel():
    _same_data(paper_config(), 2.5)


def test_data_after_a_torque_stop():
    _same_data(with_changes(paper_config(), {"gains": {"alpha_r": 30.0}, "cartesian": {"seek": False}}), 1.0,
               error="torque_limit at")


def test_data_after_a_divergence():
    _same_data(with_changes(paper_config(), {"gains": {"alpha_r": 30.0}, "cartesian": {"seek": False},
                                             "sim": {"max_joint_speed": 20.0, "torque_limit_factor": 0.0}}), 5.0,
               error="diverged at")
