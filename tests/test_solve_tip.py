"""design.solve_tip, made faster for the pre-flight's P2 (issue #19, item 3), gives the same bits as before.

The solver of before (copied below as the reference) built the masked tip Jacobian from a three-row array
and took numpy.linalg.norm; the new one gathers the masked rows and takes √(e·e). Both do the same IEEE
products and differences element by element, so q and the error must be equal bit for bit, for the
SCARA (mask x, y), the UR5 (x, y, z and x, y) and the Kinova (continuous joints: pin.integrate), from
random starts, offsets and targets (reachable and not).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from rfc import design
from rfc.robot import RobotModel


def _solve_tip_before(known, offset, target, q0, mask=(1.0, 1.0, 0.0), iterations: int = 100):
    p = np.asarray(offset, float)
    rows = np.flatnonzero(np.asarray(mask, float) > 0)
    target = np.asarray(target, float)
    best = (None, np.inf)
    for nudge in (0.0, 0.3, -0.3):
        q = np.array(q0, float) + nudge
        q = np.clip(q, known.lower, known.upper)
        err = np.inf
        for _ in range(iterations):
            r, R, Jr, Jw = known.kinematics(q)
            Rp = R @ p
            e = (target - (r + Rp))[rows]
            err = float(np.linalg.norm(e))
            if err < 1e-10:
                break
            a0, a1, a2 = Rp
            J = (Jr - np.array([a1 * Jw[2] - a2 * Jw[1], a2 * Jw[0] - a0 * Jw[2], a0 * Jw[1] - a1 * Jw[0]]))[rows]
            dq = J.T @ np.linalg.solve(J @ J.T + 1e-9 * np.eye(len(rows)), e)
            step = np.linalg.norm(dq)
            if step > 0.5:
                dq *= 0.5 / step
            q = q + dq if known.nq == known.nv else pin.integrate(known.model, q, dq)
            q = np.clip(q, known.lower, known.upper)
        if err < best[1]:
            best = (q.copy(), err)
        if err < 1e-6:
            break
    return best


def _arms():
    from tests.conftest import SCARA_URDF

    return {"scara": (RobotModel.from_urdf(SCARA_URDF, "flange"), [(1.0, 1.0, 0.0)]),
            "ur5": (RobotModel.from_example_robot_data("ur5"), [(1.0, 1.0, 1.0), (1.0, 1.0, 0.0)]),
            "kinova": (RobotModel.from_example_robot_data("kinova"), [(1.0, 1.0, 1.0)])}


@pytest.mark.parametrize("name", ["scara", "ur5", "kinova"])
def test_solve_tip_is_the_same_bits_as_before(name):
    arm, masks = _arms()[name]
    rng = np.random.default_rng(11)
    pin.seed(11)
    converged = 0
    for k in range(40):
        q_goal = pin.randomConfiguration(arm.model)
        p = rng.normal(size=3) * 0.05
        r, R, _, _ = arm.kinematics(q_goal)
        target = r + R @ p + (rng.normal(size=3) * 0.5 if k % 5 == 4 else 0.0)  # every fifth out of reach, maybe
        q0 = pin.randomConfiguration(arm.model)
        for mask in masks:
            new = design.solve_tip(arm, p, target, q0, mask, iterations=40)
            old = _solve_tip_before(arm, p, target, q0, mask, iterations=40)
            assert new[1] == old[1] or (np.isnan(new[1]) and np.isnan(old[1]))
            assert (new[0] is None and old[0] is None) or new[0].tobytes() == old[0].tobytes()
            converged += new[1] < 1e-6
    assert converged >= 10  # the comparison covers solves that converged
