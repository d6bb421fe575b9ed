"""Design from nominal knowledge only (spec 8.4 a; the first piece of issue #7).

A design function takes what a user knows — the known arm, the nominal tool and
camera, the task — and never a truth argument, so it cannot read one.

* :func:`nominal_box_centre`: the flange position that puts the *nominal* tool tip on
  the trajectory's centre x_c as the *nominal* camera sees it: x_c is back-projected
  through the nominal camera onto the motion plane, and the flange is placed there by
  inverse kinematics of the known arm with the nominal tool (Gauss–Newton on the tip
  position, from the start configuration, so the elbow of the start is kept).
  ``cartesian.centre = "auto"`` uses it.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .errors import ConfigError


def nominal_box_centre(known, camera_nominal, nominal_offset, x_c, plane_point, plane_normal, q_start,
                       mask=(1.0, 1.0, 0.0), iterations: int = 100) -> np.ndarray:
    """Flange position (m, 3) whose nominal tool tip images at ``x_c`` (image units) in the nominal camera.

    Args:
        known: the known arm (:class:`rfc.robot.RobotModel`), flange frame F.
        camera_nominal: the controller's camera guess (:class:`rfc.camera.PinholeCamera`).
        nominal_offset: the nominal tool-tip offset in F (m, 3).
        x_c: the trajectory's centre (image units, 2).
        plane_point, plane_normal: the motion plane (m).
        q_start: the start configuration (rad), where the inverse kinematics begins.
        mask: the box's constrained coordinates; only those of the tip are solved for.

    Raises :class:`ConfigError` (key ``cartesian.centre``) when no configuration of the
    arm puts the nominal tip there.
    """
    target = camera_nominal.backproject_to_plane(np.asarray(x_c, float), plane_point, plane_normal)
    p = np.asarray(nominal_offset, float)
    rows = np.flatnonzero(np.asarray(mask, float) > 0)
    q = np.array(q_start, float)
    err = np.inf
    for _ in range(iterations):
        r, R, Jr, Jw = known.kinematics(q)
        Rp = R @ p
        e = (target - (r + Rp))[rows]
        err = float(np.linalg.norm(e))
        if err < 1e-10:
            break
        J = (Jr - np.cross(Rp, Jw.T).T)[rows]  # ṙ_t = (J_r − [R_F p]× J_ω) q̇ (eq. 3)
        dq = J.T @ np.linalg.solve(J @ J.T + 1e-9 * np.eye(len(rows)), e)
        q = q + dq if known.nq == known.nv else pin.integrate(known.model, q, dq)
        q = np.clip(q, known.lower, known.upper)
    if err > 1e-6:
        raise ConfigError("cartesian.centre", "auto",
                          f"a reachable box: no configuration of the arm puts the nominal tool tip at the nominal "
                          f"back-projection {np.round(target, 4).tolist()} m of x_c (closest {err:.3g} m away); "
                          "give the centre by hand or check the nominal camera")
    return known.kinematics(q)[0].copy()
