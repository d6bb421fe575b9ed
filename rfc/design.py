"""Design from nominal knowledge only (spec 8.4 a, 8.5 e; issue #7).

Every function here takes what a user knows — the known arm, the nominal tool and
camera, the task and the declared bounds of the ``[uncertainty]`` table — and never a
truth argument. :func:`resolve` is the one entry point: it fills every ``"auto"`` of a
validated config and reads only the keys in :data:`NOMINAL_KEYS`; a test changes every
``tool.true_*`` and ``camera.true.*`` key and checks that nothing designed moves.

What ``"auto"`` means, key by key:

* ``start.q_ref`` (empty, with ``start.q = "auto"``): the arm's ready posture
  (:func:`ready_configuration`): the nominal tool pointing straight down, its tip over
  the nominal camera's target, elbow up, at the height where the tip's Jacobian is best
  conditioned (between the shoulder's height and half the reach above it, :func:`arm_geometry`); the middle of the joint limits only when the arm has no
  such posture.
* ``robot.plane_height``: the height of the nominal tool tip at the reference
  configuration q_ref (``start.q`` when given, else ``start.q_ref``): the ready posture's
  tip height. :func:`workspace_findings` checks, for the pre-flight,
  that the plane and the box lie above the arm's mounting surface, clear of its base and
  inside its reach.

``start.q`` and ``start.q_ref`` hold one angle per joint (nv), for continuous joints too
(:meth:`rfc.robot.RobotModel.q_from_angles` converts them to Pinocchio's q at the boundary).
* ``regions.x_E``, ``regions.a``, ``regions.xb_plus``, ``regions.xb_minus``: the
  external region (10) centred on the trajectory's centre x_c, its half-axes 96 % of
  the room between x_c and the sensor's edge, the task boundaries (13) at x_E ± 0.9 a
  (so reference ⊂ task ⊂ external: P0 and P1).
* ``cartesian.centre``: :func:`nominal_box_centre`, the flange position that puts the
  tip of the middle tool of the declared bounds (:func:`middle_tool`; the nominal tool
  without bounds) at x_c as the middle camera of the bounds sees it (the nominal one
  without bounds).
* ``gains.K_s``: a quarter of the explicit-Euler bound K_s < 2 / (dt λ_max(M̂⁻¹)) over
  the box (:func:`euler_bound_K_s`; M̂ the nominal mass matrix, a lower bound of the
  true one when the nominal inertias are low and the tool adds mass).
* ``gains.alpha_r``: the saturated pull of the bounded potential (spec 8.4 b) moves the
  flange at ``cartesian.reach_speed``: α_r = v / (|Δε_r|_max λ_max(J_r J_rᵀ)) at the
  box centre, raised (up to 10 times) so that the flange also leaves the start at v
  (:func:`reach_alpha_r`); ṙ = −α_r J_r J_rᵀ Δε_r far from the box.
* ``controller.observer_gain``: the steady-state Kalman gain of the observer x̂ for the
  *declared* noise ``adaptation.noise_level`` (never ``camera.sensor.noise_std``, the
  truth) at the camera's rate ``camera.sensor.rate_hz``, with the prediction error
  modelled as a random walk of intensity ``controller.prediction_noise``²
  (:func:`observer_gain`; 1 without declared noise: x̂ = each frame, as before).
* ``start.q``: the nominal tool tip ``start.outside_m`` outside the nominal camera's
  footprint, in the direction ``start.side_deg`` from the footprint's centre
  (:func:`start_configuration`).

The declared bounds give the *hypotheses* (:func:`tool_hypotheses`,
:func:`camera_hypotheses`): the corners and the middle of the declared set. The
pre-flight (:mod:`rfc.preflight`) checks the design over them, and the seek
(:func:`seek_centres`) visits the flange positions they allow.
"""

from __future__ import annotations

import copy
import itertools
import math

import numpy as np
import pinocchio as pin
from numba import njit

from .errors import ConfigError

#: The config keys the design may read (everything else, above all tool.true_* and camera.true.*, it never sees).
NOMINAL_KEYS = ("robot", "tool.nominal_offset", "dynamics", "camera.nominal", "regions",
                "cartesian", "controller", "trajectory", "gains", "start", "sim.dt", "sim.jacobian_tol", "uncertainty",
                "adaptation.noise_level", "adaptation.jacobian_ceiling", "camera.sensor.rate_hz")

#: Fraction of the room between x_E and the sensor edge given to the external region's half-axes.
REGION_ROOM = 0.96
#: Task boundaries at x_E ± TASK_FRACTION · a.
TASK_FRACTION = 0.9
#: K_s = KS_FRACTION × the explicit-Euler bound.
KS_FRACTION = 0.25


# ---------------------------------------------------------------------------- kinematics
def reference_q(known, start: dict) -> np.ndarray:
    """q_ref (nq,): ``start.q`` when given, else ``start.q_ref``, else the middle of the joint limits.

    ``start.q`` and ``start.q_ref`` hold one angle per joint (nv; issue #17, item 3),
    converted here to Pinocchio's q (a continuous joint's (cos, sin)); a wrong length
    raises ConfigError naming the key and the joints. :func:`resolve` fills an empty
    ``start.q_ref`` with :func:`ready_configuration` first, so the midpoint is only the
    fallback when the arm has no ready posture.
    """
    if start["q"] != "auto":
        return known.q_from_angles(start["q"], "start.q")
    if start["q_ref"]:
        return known.q_from_angles(start["q_ref"], "start.q_ref")
    return known.q_from_angles(_angle_midpoint(known), "start.q_ref")


def _angle_midpoint(known) -> np.ndarray:
    lo, hi = known.angle_lower, known.angle_upper
    ok = np.isfinite(lo) & np.isfinite(hi)
    return np.where(ok, 0.5 * (np.where(ok, lo, 0.0) + np.where(ok, hi, 0.0)), 0.0)


#: The box must stay this far (m, horizontally) from the axis of the arm's first joint (the base).
BASE_CLEARANCE_M = 0.10


def arm_geometry(known) -> dict:
    """Where the arm stands, from its URDF alone (Pinocchio's kinematics at the neutral posture).

    ``base_xy``: the first joint's axis point on the floor plane (m); ``mount_z``: the
    height of the mounting surface, the URDF's root link (world z = 0); ``shoulder_z``:
    the height of the first joint whose axis is not vertical (the shoulder: the height
    about which the arm's horizontal reach is largest), or of the first joint when every
    axis is vertical (a SCARA); ``reach``: the largest distance of the flange from the
    shoulder over 400 seeded samples of the joint limits.
    """
    cached = getattr(known, "derived", {}).get("arm_geometry")
    if cached is not None:
        return dict(cached)
    m, d = known.model, known.model.createData()
    q = pin.neutral(m)
    pin.computeJointJacobians(m, d, q)
    shoulder = None
    for j in range(1, m.njoints):
        if m.joints[j].nv == 0:
            continue
        J = pin.getJointJacobian(m, d, j, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        w = J[3:, m.joints[j].idx_v]
        if np.linalg.norm(w) > 1e-9 and abs(w[2]) / np.linalg.norm(w) < 0.999:
            shoulder = d.oMi[j].translation.copy()
            break
    first = d.oMi[1].translation.copy()
    if shoulder is None:
        shoulder = first
    rng = np.random.default_rng(0)
    lo = np.where(np.isfinite(known.angle_lower), known.angle_lower, -np.pi)
    hi = np.where(np.isfinite(known.angle_upper), known.angle_upper, np.pi)
    reach = 0.0
    for _ in range(400):
        r = known.kinematics(known.q_from_angles(rng.uniform(lo, hi)))[0]
        reach = max(reach, float(np.linalg.norm(r - shoulder)))
    out = {"base_xy": first[:2], "mount_z": 0.0, "shoulder_z": float(shoulder[2]), "reach": reach}
    if isinstance(getattr(known, "derived", None), dict):
        known.derived["arm_geometry"] = out  # the arm's own geometry: the same for every call
    return dict(out)


def _skew(v) -> np.ndarray:
    """[v]×: _skew(v) @ w = v × w."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _ready_at(known, p, target, starts, iterations, with_direction):
    """Postures [(lowest joint height, q)] with the tip at ``target`` (and the tool down), one per converged start."""
    L = float(np.linalg.norm(p))
    lo = np.where(np.isfinite(known.angle_lower), known.angle_lower, -np.inf)
    hi = np.where(np.isfinite(known.angle_upper), known.angle_upper, np.inf)
    m, d = known.model, known.model.createData()
    down = np.array([0.0, 0.0, -1.0])
    found = []
    for a0 in starts:
        a = np.array(a0, float)
        for _ in range(iterations):
            r, R, Jr, Jw = known.kinematics(known.q_from_angles(a, "start.q_ref"))
            Rp = R @ p
            e = target - (r + Rp)
            J = Jr - _skew(Rp) @ Jw
            if with_direction:
                dvec = Rp / L
                e = np.concatenate([e, down - dvec])
                J = np.vstack([J, -_skew(dvec) @ Jw])
            if np.linalg.norm(e) < 1e-10:
                break
            da = J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(len(e)), e)
            step = np.linalg.norm(da)
            if step > 0.3:
                da *= 0.3 / step
            a = np.clip(a + da, lo, hi)
        if np.linalg.norm(e) < 1e-6:
            q = known.q_from_angles(a, "start.q_ref")
            pin.forwardKinematics(m, d, q)
            lowest = min(float(d.oMi[j].translation[2]) for j in range(2, m.njoints)) if m.njoints > 2 else 0.0
            found.append((lowest, q, a))
    return found


def ready_configuration(known, nominal_offset, target_xy, height: float | None = None, seeds: int = 8,
                        iterations: int = 150):
    """The arm's ready posture (nq,) for the design, or None: the nominal tool points straight down
    with its tip over ``target_xy`` (the nominal camera's target), elbow up, at the height where
    the arm is most dexterous there.

    For each candidate height (``height`` alone when given; else 7 heights from the shoulder's
    to half the reach above it, :func:`arm_geometry`: above the base), damped
    Gauss–Newton in joint angles (inside the limits) on the tip position and the tool's
    direction R_F p̂/|p̂| = −e_z (rows of eq. 3's ṙ_t = (J_r − [R_F p̂]× J_ω) q̇ and
    ḋ = −[d]× J_ω q̇), from the middle of the limits, seeded perturbations of it and the
    posture found at the previous height; at each height the posture whose lowest joint is
    highest (elbow up, above the plane). Of the heights, the one whose tip Jacobian's smallest
    singular value is largest (m/rad: the farthest from a singularity and the workspace's edge). Without an exact solution with
    the direction, the same without it; else None. Issue #17, item 4.
    """
    p = np.asarray(nominal_offset, float)
    geo = arm_geometry(known)
    if height is not None:
        heights = [float(height)]
    else:
        heights = list(geo["shoulder_z"] + np.linspace(0.0, 0.5 * geo["reach"], 7))
    lo = np.where(np.isfinite(known.angle_lower), known.angle_lower, -np.pi)
    hi = np.where(np.isfinite(known.angle_upper), known.angle_upper, np.pi)
    mid = _angle_midpoint(known)
    rng = np.random.default_rng(0)
    base_starts = [mid] + [np.clip(mid + rng.uniform(-1.0, 1.0, known.nv), lo, hi) for _ in range(seeds - 1)]
    for with_direction in ((True, False) if np.linalg.norm(p) > 1e-9 else (False,)):
        best, prev = None, None
        for z in heights:
            target = np.array([float(target_xy[0]), float(target_xy[1]), z])
            # from the posture at the previous height first (the same elbow); all starts when it fails
            found = _ready_at(known, p, target, [prev], iterations, with_direction) if prev is not None else []
            if not found:
                found = _ready_at(known, p, target, base_starts, iterations, with_direction)
            if not found:
                continue
            _, q, prev = max(found, key=lambda f: f[0])
            r, R, Jr, Jw = known.kinematics(q)
            sigma = float(np.linalg.svd(Jr - _skew(R @ p) @ Jw, compute_uv=False).min())
            if best is None or sigma > best[0] + 1e-12:
                best = (sigma, q)
        if best is not None:
            return best[1]
    return None


def workspace_findings(known, plane_height: float, box_centre, half, mask, reached: int, total: int) -> list:
    """``[(level, message, fix)]``: the motion plane and the box in the arm's reachable workspace,
    above its mounting surface and clear of its base (issue #17, item 4); empty when all hold."""
    geo = arm_geometry(known)
    c, hw = np.asarray(box_centre, float), np.asarray(half, float)
    m = np.asarray(mask, float) > 0
    out = []
    if plane_height <= geo["mount_z"]:
        out.append(("warning", f"the motion plane (robot.plane_height = {plane_height:.3g} m) is not above the arm's "
                    f"mounting surface (z = {geo['mount_z']:g} m, its root link)",
                    "give robot.plane_height above 0, or leave it \"auto\" with start.q and start.q_ref unset"))
    low = c[2] - (hw[2] if m[2] else 0.0)
    if low <= geo["mount_z"]:
        out.append(("warning", f"the Cartesian box reaches down to z = {low:.3g} m, not above the arm's mounting "
                    f"surface (z = {geo['mount_z']:g} m): the flange would go under the base",
                    "raise robot.plane_height or move cartesian.centre up"))
    dxy = c[:2] - geo["base_xy"]
    near = max(0.0, float(np.linalg.norm(dxy)) - float(np.linalg.norm(np.where(m[:2], hw[:2], 0.0))))
    if near < BASE_CLEARANCE_M:
        out.append(("warning", f"the Cartesian box comes within {near:.3g} m (horizontally) of the axis of the arm's "
                    f"first joint, its base (clearance {BASE_CLEARANCE_M:g} m)",
                    "move camera.nominal.target (and the true camera) away from the base, or give cartesian.centre"))
    if reached < total:
        out.append(("warning", f"the arm reaches only {reached} of the {total} grid points of the Cartesian box "
                    f"(its reach is about {geo['reach']:.3g} m from the shoulder)",
                    "move the camera's target closer to the arm or shrink cartesian.half_width"))
    return out


def solve_tip(known, offset, target, q0, mask=(1.0, 1.0, 0.0), iterations: int = 100):
    """(q, error): Gauss–Newton on the tip r + R_F p = target (masked rows) from ``q0``, inside the limits.

    The elbow of ``q0`` is kept. A straight (singular) ``q0`` is nudged first.
    """
    p = np.asarray(offset, float)
    rows = np.flatnonzero(np.asarray(mask, float) > 0)
    target = np.asarray(target, float)
    damp = 1e-9 * np.eye(len(rows))
    # [R_F p]× J_ω on the masked rows only, numpy.cross's formula (row 0: a1 J_ω,2 − a2 J_ω,1; row 1:
    # a2 J_ω,0 − a0 J_ω,2; row 2: a0 J_ω,1 − a1 J_ω,0) as two gathers: the same products and differences,
    # element by element, as the three-row array of before (bit for bit, tests/test_design.py), in a third
    # of the time; ‖e‖ as √(e·e), which is numpy.linalg.norm's own formula for a vector
    first, second = np.array([2, 0, 1])[rows], np.array([1, 2, 0])[rows]
    c_first, c_second = np.array([1, 2, 0])[rows], np.array([2, 0, 1])[rows]
    best = (None, np.inf)
    for nudge in (0.0, 0.3, -0.3):
        q = np.array(q0, float) + nudge
        q = np.clip(q, known.lower, known.upper)
        err = np.inf
        for _ in range(iterations):
            r, R, Jr, Jw = known.kinematics(q)
            Rp = R @ p
            e = (target - (r + Rp))[rows]
            err = math.sqrt(float(e.dot(e)))
            if err < 1e-10:
                break
            # ṙ_t = (J_r − [R_F p]× J_ω) q̇ (eq. 3)
            J = Jr[rows] - (Rp[c_first][:, None] * Jw[first] - Rp[c_second][:, None] * Jw[second])
            dq = J.T @ np.linalg.solve(J @ J.T + damp, e)
            step = math.sqrt(float(dq.dot(dq)))
            if step > 0.5:
                dq *= 0.5 / step
            q = q + dq if known.nq == known.nv else pin.integrate(known.model, q, dq)
            q = np.clip(q, known.lower, known.upper)
        if err < best[1]:
            best = (q.copy(), err)
        if err < 1e-6:
            break
    return best


# ------------------------------------------------------------- solve_tip compiled (the pre-flight's P2)
@njit(cache=True)
def _gn_one(c_fj, h, fid, p, target, q0, rows, lower, upper, iterations, J, H, best_q):
    """:func:`solve_tip` in numba, with the flange kinematics by ``rfc_frame_jacobian`` (the native C ABI):
    the same iteration, nudges, damping, step bound and clip; the 2×2 (3×3) damped normal equations by
    Gaussian elimination with partial pivoting (LAPACK's dgesv in :func:`solve_tip`), so q and the error
    agree with it to round-off, not bit for bit (tests/test_solve_tip.py). Writes the best q into
    ``best_q``; returns its error (inf when none was finite), or -1.0 when a C call failed."""
    n = q0.shape[0]
    k = rows.shape[0]
    best_err = np.inf
    q = np.empty(n)
    Rp = np.empty(3)
    e = np.empty(k)
    Jm = np.empty((k, n))
    A = np.empty((k, k))
    y = np.empty(k)
    dq = np.empty(n)
    first = np.array([2, 0, 1])
    second = np.array([1, 2, 0])
    c_first = np.array([1, 2, 0])
    c_second = np.array([2, 0, 1])
    for nudge in (0.0, 0.3, -0.3):
        for c in range(n):
            x = q0[c] + nudge
            q[c] = min(max(x, lower[c]), upper[c])
        err = np.inf
        for _ in range(iterations):
            if c_fj(h, q.ctypes.data, fid, J.ctypes.data, H.ctypes.data) != 0:
                return -1.0
            for a in range(3):
                Rp[a] = H[a, 0] * p[0] + H[a, 1] * p[1] + H[a, 2] * p[2]
            s = 0.0
            for a in range(k):
                ra = rows[a]
                e[a] = target[ra] - (H[ra, 3] + Rp[ra])
                s += e[a] * e[a]
            err = np.sqrt(s)
            if err < 1e-10:
                break
            for a in range(k):
                ra = rows[a]
                for c in range(n):
                    Jm[a, c] = J[ra, c] - (Rp[c_first[ra]] * J[3 + first[ra], c] - Rp[c_second[ra]] * J[3 + second[ra], c])
            for a in range(k):
                for b in range(k):
                    s = 0.0
                    for c in range(n):
                        s += Jm[a, c] * Jm[b, c]
                    A[a, b] = s + (1e-9 if a == b else 0.0)
                y[a] = e[a]
            for col in range(k):  # elimination with partial pivoting
                piv = col
                for a in range(col + 1, k):
                    if abs(A[a, col]) > abs(A[piv, col]):
                        piv = a
                if piv != col:
                    for b in range(k):
                        A[col, b], A[piv, b] = A[piv, b], A[col, b]
                    y[col], y[piv] = y[piv], y[col]
                for a in range(col + 1, k):
                    f = A[a, col] / A[col, col]
                    for b in range(col, k):
                        A[a, b] -= f * A[col, b]
                    y[a] -= f * y[col]
            for a in range(k - 1, -1, -1):
                s = y[a]
                for b in range(a + 1, k):
                    s -= A[a, b] * y[b]
                y[a] = s / A[a, a]
            s = 0.0
            for c in range(n):
                x = 0.0
                for a in range(k):
                    x += Jm[a, c] * y[a]
                dq[c] = x
                s += x * x
            step = np.sqrt(s)
            if step > 0.5:
                for c in range(n):
                    dq[c] *= 0.5 / step
            for c in range(n):
                q[c] = min(max(q[c] + dq[c], lower[c]), upper[c])
        if err < best_err:
            best_err = err
            best_q[:] = q
        if err < 1e-6:
            break
    return best_err


@njit(cache=True)
def _gn_chains(c_fj, h, fid, tools, targets, q_c, rows, lower, upper, iterations, errs, flanges):
    """For every target (row of ``targets``), :func:`_gn_one` for each tool in turn, warm-started from the
    last solution below 1e-6 (from ``q_c`` at first), as the pre-flight's P2 chains them: ``errs[t, j]``
    the error, ``flanges[t, j]`` the flange position at the solution (when its error is below 1e-6).
    Returns 0, or -1 when a C call failed."""
    n = q_c.shape[0]
    J = np.empty((6, n))
    H = np.empty((4, 4))
    q_prev = np.empty(n)
    q = np.empty(n)
    for t in range(targets.shape[0]):
        q_prev[:] = q_c
        for j in range(tools.shape[0]):
            err = _gn_one(c_fj, h, fid, tools[j], targets[t], q_prev, rows, lower, upper, iterations, J, H, q)
            if err < 0.0:
                return -1
            errs[t, j] = err
            if err > 1e-6:
                continue
            q_prev[:] = q
            if c_fj(h, q.ctypes.data, fid, J.ctypes.data, H.ctypes.data) != 0:
                return -1
            for a in range(3):
                flanges[t, j, a] = H[a, 3]
    return 0


_FJ = None


def solve_tip_chains(known, tools, targets, q_c, mask, iterations: int = 40):
    """(errs (T, m), flanges (T, m, 3)) of the pre-flight's P2 solves by the compiled solver (:func:`_gn_chains`),
    or None when it does not apply (nq != nv, or the native library not built in this machine's cache:
    then :func:`solve_tip` is the path; no build and no warning here)."""
    global _FJ
    if known.nq != known.nv:
        return None
    from . import native

    if native.loaded() is None and native.library_path() is None:
        return None
    if native.load(build_if_missing=False) is None:
        return None
    from .compiled import _CFunction
    from numba import types

    if _FJ is None:
        i32, i64, ptr = types.int32, types.int64, types.uint64
        _FJ = _CFunction(native.functions()["frame_jacobian"], i32(i64, ptr, i64, ptr, ptr))
    hk = _native_known(known)
    tools = np.ascontiguousarray(tools, dtype=float).reshape(-1, 3)
    targets = np.ascontiguousarray(targets, dtype=float).reshape(-1, 3)
    rows = np.flatnonzero(np.asarray(mask, float) > 0).astype(np.int64)
    errs = np.full((len(targets), len(tools)), np.inf)
    flanges = np.full((len(targets), len(tools), 3), np.nan)
    rc = _gn_chains(_FJ, hk.handle, int(known.flange_id), tools, targets, np.ascontiguousarray(q_c, dtype=float),
                    rows, np.ascontiguousarray(known.lower, dtype=float), np.ascontiguousarray(known.upper, dtype=float),
                    int(iterations), errs, flanges)
    if rc != 0:
        raise RuntimeError(f"rfc.native: rfc_frame_jacobian failed: {native.last_error()}")
    return errs, flanges


_NATIVE_KNOWN: dict = {}


def _native_known(known):
    """The known model's C++ copy (:class:`rfc.native.NativeModel`), kept by the model's serialized text (a
    sweep's runs build a fresh known arm of the same model)."""
    from . import native

    text = known.model.saveToString()
    hit = _NATIVE_KNOWN.get(text)
    if hit is None:
        if len(_NATIVE_KNOWN) > 4:
            _NATIVE_KNOWN.clear()
        hit = _NATIVE_KNOWN[text] = native.NativeModel(known.model)
    return hit


def tip_position(known, q, offset) -> np.ndarray:
    r, R, _, _ = known.kinematics(np.asarray(q, float))
    return r + R @ np.asarray(offset, float)


def plane_height(known, nominal_offset, q_ref) -> float:
    """``robot.plane_height = "auto"``: the height of the nominal tool tip at q_ref (m)."""
    return float(tip_position(known, q_ref, nominal_offset)[2])


def nominal_box_centre(known, camera_nominal, nominal_offset, x_c, plane_point, plane_normal, q_start,
                       mask=(1.0, 1.0, 0.0), iterations: int = 100) -> np.ndarray:
    """Flange position (m, 3) whose nominal tool tip images at ``x_c`` (image units) in the nominal camera.

    x_c is back-projected through the nominal camera onto the motion plane and the
    flange placed there by inverse kinematics of the known arm with the nominal tool
    (:func:`solve_tip`, from ``q_start``). Raises :class:`ConfigError` (key
    ``cartesian.centre``) when no configuration of the arm puts the nominal tip there.
    """
    target = camera_nominal.backproject_to_plane(np.asarray(x_c, float), plane_point, plane_normal)
    q, err = solve_tip(known, nominal_offset, target, q_start, mask, iterations)
    if err > 1e-6:
        raise ConfigError("cartesian.centre", "auto",
                          f"a reachable box: no configuration of the arm puts the nominal tool tip at the nominal "
                          f"back-projection {np.round(target, 4).tolist()} m of x_c (closest {err:.3g} m away); "
                          "give the centre by hand or check the nominal camera")
    return known.kinematics(q)[0].copy()


def flange_configuration(known, r, q0, mask):
    """q that puts the flange at ``r`` (masked coordinates), from q0; None when unreachable."""
    q, err = solve_tip(known, np.zeros(3), r, q0, mask)
    return q if err < 1e-6 else None


# ---------------------------------------------------------------------------- regions
def design_regions(sensor, x_c, radius, kappa, size_key: str = "trajectory.radius", unit: str = "V") -> dict:
    """x_E, a, xb_plus, xb_minus of ``regions = "auto"`` (image units: the nominal camera's ``unit``).

    ``radius`` is the trajectory's extent max|x_v| (a circle's radius). Raises ConfigError
    (key ``size_key``, the trajectory's size key) when the trajectory does not fit in the
    reference region that the sensor allows.
    """
    u_min, u_max, v_min, v_max = sensor
    x_c = np.asarray(x_c, float)
    room = np.array([min(u_max - x_c[0], x_c[0] - u_min), min(v_max - x_c[1], x_c[1] - v_min)])
    if np.any(room <= 0):
        raise ConfigError("trajectory.centre", x_c.tolist(), f"a point on the sensor [{u_min:g}, {u_max:g}] × "
                          f"[{v_min:g}, {v_max:g}] {unit}")
    a = REGION_ROOM * room
    if radius >= kappa * a.min():
        raise ConfigError(size_key, radius,
                          f"a trajectory inside the reference region the sensor allows: its extent max|x_v| < kappa "
                          f"a_min = {kappa:g} x {a.min():.4g} = {kappa * a.min():.4g} {unit} (x_c is {room.min():.4g} {unit} from "
                          f"the sensor's edge); move trajectory.centre towards the sensor's centre or shrink it")
    return {"x_E": x_c.tolist(), "a": a.tolist(), "xb_plus": (x_c + TASK_FRACTION * a).tolist(),
            "xb_minus": (x_c - TASK_FRACTION * a).tolist()}


# ---------------------------------------------------------------------------- gains
def box_configurations(known, box_centre, half, mask, q0, n: int = 5) -> list[np.ndarray]:
    """Configurations that put the flange on an n × n grid over the box's constrained coordinates.

    Kept per process (rfc.cache) under a key of everything it reads: the known arm's model (its serialization),
    flange and locked joints, the box's centre and half-widths, the mask, q0 and n, as numbers. The design asks
    for the grid at every draw (the Jacobian ceiling, and the K_s bound when "auto"), from the box's own centre
    configuration, which a sweep that draws the truth and the start does not change: 25 Gauss-Newton solves a
    draw before (50 with K_s "auto"; issue #19, brief sweep19d); the pre-flight's grid, from the drawn start, is
    another key."""
    from . import cache

    key = (known.model.saveToString(), known.flange_id, list(known.locked_joints), np.asarray(box_centre, float),
           np.asarray(half, float), np.asarray(mask, float), np.asarray(q0, float), int(n))
    return cache.memo("box_configurations", key, lambda: _box_configurations(known, box_centre, half, mask, q0, n))


def _box_configurations(known, box_centre, half, mask, q0, n: int = 5) -> list[np.ndarray]:
    """:func:`box_configurations` itself."""
    rows = np.flatnonzero(np.asarray(mask, float) > 0)
    axes = [np.linspace(-1.0, 1.0, n) if j in rows else [0.0] for j in range(3)]
    out = []
    for d in itertools.product(*axes):
        r = np.asarray(box_centre, float) + np.asarray(d) * np.asarray(half, float)
        q = flange_configuration(known, r, q0, mask)
        if q is not None:
            out.append(q)
    return out


def max_inverse_inertia(known, configurations, nominal_scale: float) -> float:
    """max over the configurations of λ_max(M̂⁻¹), M̂ = nominal_scale × M (Pinocchio's CRBA)."""
    worst = 0.0
    for q in configurations:
        M = nominal_scale * known.mass_matrix(q)
        worst = max(worst, 1.0 / float(np.linalg.eigvalsh(M).min()))
    return worst


def euler_bound_K_s(known, configurations, nominal_scale: float, dt: float) -> float:
    """The explicit-Euler bound on a scalar K_s: 2 / (dt max λ(M̂⁻¹)) (issue #7, item 1).

    The damping −K_s s of (28) integrated by explicit Euler over dt is stable only when
    dt K_s λ(M⁻¹) < 2 for every eigenvalue; the worst configuration over the box rules.
    """
    return 2.0 / (dt * max_inverse_inertia(known, configurations, nominal_scale))


def diagonal_K_s(known, configurations, nominal_scale: float, dt: float) -> np.ndarray:
    """A diagonal K_s of (28) from the per-joint explicit-Euler bound, nominal knowledge only (n,).

    The scalar design (``KS_FRACTION`` × :func:`euler_bound_K_s`) is set by the lightest
    direction of M̂ and leaves the heavy joints almost undamped (the SO-100: λ_min(M̂) =
    6.5e-5 kg m², its wrist roll; K_s/M̂_11 = 1.3-3.2 1/s at the shoulder pan). Here joint i gets
    κ d_i, d_i = 1 / max_q (M̂⁻¹)_ii (the joint's own explicit-Euler scale), κ such that
    dt λ_max(M̂⁻¹ diag(κ d)) = 2 · KS_FRACTION (the scalar design's margin, 0.5) over the
    configurations, and no entry below the scalar design (the lightest joint keeps its damping:
    with less, the SO-100's wrist roll spins up). The result's dt λ_max(M̂⁻¹ K_s) stays near
    the scalar's 0.5, far below 2 (the pre-flight's ``euler`` check measures it).
    Not what ``gains.K_s = "auto"`` designs (that stays the scalar); so100.toml writes it out.
    """
    Ms = [nominal_scale * known.mass_matrix(q) for q in configurations]
    d = 1.0 / np.max([np.diag(np.linalg.inv(M)) for M in Ms], axis=0)
    lam = max(float(np.abs(np.linalg.eigvals(np.linalg.solve(M, np.diag(d)))).max()) for M in Ms)
    margin = 2.0 * KS_FRACTION  # dt λ_max(M̂⁻¹ K_s) of the scalar design
    return np.maximum(margin / (dt * lam) * d, KS_FRACTION * euler_bound_K_s(known, configurations, nominal_scale, dt))


#: The start's α_r may exceed the box centre's (the old design) by at most this factor.
ALPHA_R_BOOST_MAX = 10.0


def reach_alpha_r(known, box, q_centre, reach_speed: float, q_start=None) -> float:
    """α_r of ``gains.alpha_r = "auto"``: the saturated pull moves the flange at ``reach_speed`` (m/s).

    Far from the box |Δε_r,j| → the saturated gradient G_j of the bounded potential
    (:meth:`rfc.regions.CartesianBox.max_gradient`), and the reference velocity
    −α_r J_rᵀ Δε_r moves the flange at ṙ = −α_r J_r J_rᵀ Δε_r, so
    α_c = v / (max_j G_j · λ_max(J_r J_rᵀ)) on the constrained rows at the box centre: at most
    v anywhere near the box. With the start ``q_start`` outside the box, the flange must also
    leave the start at v: α_s = v / |J_r J_rᵀ Δε_r| at the start (Δε_r of (21) there). A folded
    start moves the flange slowly along its weak direction (the Panda's ready posture: 14 times
    slower along x than λ_max says), so α_r = max(α_c, min(α_s, ALPHA_R_BOOST_MAX α_c)).
    """
    if box.potential_kind != "bounded":
        raise ConfigError("gains.alpha_r", "auto", "a number with cartesian.potential = 'paper' (its gradient "
                          "grows without bound, so no speed fixes alpha_r); 'auto' needs the bounded potential")
    G = float(np.max(box.max_gradient(600)))
    _, _, Jr, _ = known.kinematics(q_centre)
    J = Jr[box.mask > 0]
    lam = float(np.linalg.eigvalsh(J @ J.T).max())
    alpha_c = reach_speed / (G * lam)
    if q_start is None:
        return alpha_c
    r0, _, Jr0, _ = known.kinematics(np.asarray(q_start, float))
    _, g = box.potential(r0)
    v0 = float(np.linalg.norm(Jr0 @ (Jr0.T @ (g * box.mask))))
    if v0 <= 0.0:  # the start is inside the box: no pull there
        return alpha_c
    return max(alpha_c, min(reach_speed / v0, ALPHA_R_BOOST_MAX * alpha_c))


# ---------------------------------------------------------------------------- start
class StartUnreachable(ConfigError):
    """``start.q = "auto"``: the asked start (side, distance, elbow) is out of the arm's reach (a sweep counts
    such a draw as skipped, :func:`rfc.sweep.start_skip_reason`)."""


#: ``start.elbow``: the sign of the elbow joint's angle (the arm's second joint, :data:`ELBOW_JOINT`).
ELBOWS = ("auto", "up", "down")
#: The index of the joint whose sign names the elbow branch (the SCARA's elbow; issue #16).
ELBOW_JOINT = 1


def elbow_of(q) -> str:
    """"up" when the elbow joint's angle is ≥ 0, else "down" (:data:`ELBOW_JOINT`)."""
    return "up" if float(np.asarray(q, float)[ELBOW_JOINT]) >= 0.0 else "down"


class FootprintDistance:
    """``cam.distance_outside_footprint(p, plane_point, plane_normal)`` for many points p of one camera and plane
    (:meth:`rfc.camera.PinholeCamera.distance_outside_footprint`): the same operations on the same numbers, with
    what depends on the camera and the plane alone (the unit normal, the footprint, its edges and their squared
    lengths) made once instead of at every call, and each edge's cross product by components, as ``numpy.cross``
    forms them (a₁b₂ − a₂b₁, a₂b₀ − a₀b₂, a₀b₁ − a₁b₀), instead of through its axis moves: the same bits
    (tests/test_overhead_cache.py), about a sixth of the time. The pre-flight asks it for the 135 hypotheses'
    start tips, the start's design for its 60 bisection steps (issue #19, brief sweep19d)."""

    def __init__(self, cam, plane_point, plane_normal):
        from .camera import _unit

        self.n = _unit("plane_normal", plane_normal)
        self.C = cam.footprint(plane_point, self.n)
        self.edges = []
        for i in range(4):
            a, b = self.C[i], self.C[(i + 1) % 4]
            e = b - a
            self.edges.append((a, e, float(e[0]), float(e[1]), float(e[2]), float(e @ e)))

    def __call__(self, p) -> float:
        from .camera import _finite_array

        n = self.n
        pv = _finite_array("p", p, (3,))
        q = pv - n * float(n @ (pv - self.C[0]))
        dmin = math.inf
        signs = []
        for a, e, e0, e1, e2, ee in self.edges:
            w = q - a
            w0, w1, w2 = float(w[0]), float(w[1]), float(w[2])
            signs.append(float(n @ np.array([e1 * w2 - e2 * w1, e2 * w0 - e0 * w2, e0 * w1 - e1 * w0])))
            tt = min(1.0, max(0.0, float(e @ w) / ee))
            dmin = min(dmin, float(np.linalg.norm(w - tt * e)))
        inside = all(s >= 0.0 for s in signs) or all(s <= 0.0 for s in signs)
        return -dmin if inside else dmin


def start_target(camera_nominal, plane_point, plane_normal, outside_m: float, side_deg: float) -> np.ndarray:
    """The point on the plane ``outside_m`` outside the nominal footprint, towards ``side_deg`` from its centre.

    The direction is measured in the plane from the world x axis, starting at the
    footprint's centre (the mean of its corners); the distance along the ray is found
    by bisection on :meth:`distance_outside_footprint`.
    """
    C = camera_nominal.footprint(plane_point, plane_normal)
    centre = C.mean(axis=0)
    u = np.array([math.cos(math.radians(side_deg)), math.sin(math.radians(side_deg)), 0.0])
    lo, hi = 0.0, 10.0
    dist = FootprintDistance(camera_nominal, plane_point, plane_normal)  # distance_outside_footprint, the same bits
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        d = dist(centre + mid * u)
        lo, hi = (mid, hi) if d < outside_m else (lo, mid)
    return centre + hi * u


def _elbow_seeds(known, q0, elbow: str):
    """Starting points of the inverse kinematics on the asked elbow branch: q0 with the elbow joint's sign set,
    the shoulder (joint 0) turned through eight angles."""
    q0 = np.asarray(q0, float)
    if elbow == "auto":
        yield np.clip(q0, known.lower, known.upper)
        yield np.clip(-q0, known.lower, known.upper)  # the other elbow (today's fallback)
        return
    sign = 1.0 if elbow == "up" else -1.0
    base = q0.copy()
    base[ELBOW_JOINT] = sign * max(abs(base[ELBOW_JOINT]), 0.5)
    for turn in (0.0, 0.8, -0.8, 1.6, -1.6, 2.4, -2.4, math.pi):
        q = base.copy()
        q[0] += turn
        yield np.clip(q, known.lower, known.upper)


def start_configuration(known, camera_nominal, nominal_offset, plane_point, plane_normal, outside_m: float,
                        side_deg: float, q0, mask=(1.0, 1.0, 0.0), elbow: str = "auto",
                        _try_other: bool = True) -> np.ndarray:
    """``start.q = "auto"``: the nominal tip ``outside_m`` outside the nominal footprint, towards ``side_deg``.

    The target is :func:`start_target`; the arm is put there by :func:`solve_tip`.
    ``elbow`` "auto" keeps the elbow of ``q0`` (else takes the other); "up" / "down"
    solve on that branch only (:func:`elbow_of`: the sign of the elbow joint's angle),
    from several shoulder angles. Raises :class:`StartUnreachable` (key
    ``start.side_deg``, or ``start.elbow`` when only the other elbow reaches) when the
    arm cannot put the nominal tip there.
    """
    if elbow not in ELBOWS:
        raise ConfigError("start.elbow", elbow, "one of " + ", ".join(repr(e) for e in ELBOWS))
    if elbow != "auto" and known.nq <= ELBOW_JOINT:
        raise ConfigError("start.elbow", elbow, f"'auto' for an arm of {known.nq} joint(s): 'up' and 'down' name the "
                          f"sign of joint {ELBOW_JOINT}")
    target = start_target(camera_nominal, plane_point, plane_normal, outside_m, side_deg)
    best = (None, np.inf)
    for seed in _elbow_seeds(known, q0, elbow):
        q, err = solve_tip(known, nominal_offset, target, seed, mask)
        if elbow != "auto" and err <= 1e-6 and elbow_of(q) != elbow:
            continue  # it crossed to the other branch
        if err < best[1]:
            best = (q, err)
        if err <= 1e-6:
            return q
    other = None
    if elbow != "auto" and _try_other:
        try:
            other = start_configuration(known, camera_nominal, nominal_offset, plane_point, plane_normal, outside_m,
                                        side_deg, q0, mask, "down" if elbow == "up" else "up", _try_other=False)
        except StartUnreachable:
            other = None
    if other is not None:
        raise StartUnreachable("start.elbow", elbow,
                               f"an elbow that reaches {outside_m:g} m outside the nominal camera's view towards "
                               f"{side_deg:g}°: the point {np.round(target, 3).tolist()} m is out of reach with the "
                               f"elbow {elbow} (closest {best[1]:.3g} m) but reached with it "
                               f"{'down' if elbow == 'up' else 'up'}; pick that elbow or 'auto'")
    raise StartUnreachable("start.side_deg", side_deg,
                           f"a direction in which the arm reaches {outside_m:g} m outside the nominal camera's view"
                           + (f" (elbow {elbow})" if elbow != "auto" else "") +
                           f": the point {np.round(target, 3).tolist()} m is {best[1]:.3g} m out of reach; "
                           "pick another side or a smaller start.outside_m")


# ---------------------------------------------------------------------------- the declared bounds
#: The default bound of each ``[uncertainty]`` key left "auto" (absent from the table), about the NOMINAL
#: value (issue #16, item 2): (kind, size). "scale": nominal × [1 − size, 1 + size]; "plus": nominal ± size;
#: "tilt": the nominal tilt's size ± size, floored at 0. Never from the truth (tests/test_design.py).
DEFAULT_BOUNDS = {
    "tool_length_m": ("scale", 0.5),  # the in-plane length |p_xy| ± 50 %
    "tool_angle_deg": ("plus", 35.0),  # the grasp angle atan2(p_y, p_x) ± 35°
    "camera_tilt_deg": ("tilt", 12.0),  # 0–12° about any horizontal axis for an untilted nominal camera
    "camera_roll_deg": ("plus", 20.0),  # ± 20°
    "camera_height_m": ("scale", 0.15),  # ± 15 %
    "camera_focal_scale": ("scale", 0.15),  # ± 15 %
    "camera_target_x_m": ("plus", 0.03),  # the optical axis's target ± 3 cm
    "camera_target_y_m": ("plus", 0.03),
}
#: Each key's schema range (rfc.config), so that a default bound is itself a valid declared bound.
_BOUND_LIMITS = {"tool_angle_deg": (-180.0, 180.0), "camera_tilt_deg": (0.0, 60.0), "camera_roll_deg": (-180.0, 180.0),
                 "camera_focal_scale": (1e-3, 1e3), "camera_height_m": (0.0, math.inf), "tool_length_m": (0.0, math.inf)}


def _nominal_of(key: str, nominal_offset, camera_nominal: dict | None) -> float | None:
    """The nominal value an ``[uncertainty]`` key bounds (None: no nominal value to bound about)."""
    if key.startswith("tool_"):
        p = np.asarray(nominal_offset, float)
        if np.hypot(p[0], p[1]) == 0.0:  # a tool along the flange z: its length and angle in x–y are undefined
            return None
        return float(np.hypot(p[0], p[1])) if key == "tool_length_m" else math.degrees(math.atan2(p[1], p[0]))
    if camera_nominal is None:
        return None
    c = camera_nominal
    return {"camera_tilt_deg": abs(float(c.get("tilt_deg", 0.0))), "camera_roll_deg": float(c.get("roll_deg", 0.0)),
            "camera_height_m": float(c["height"]), "camera_focal_scale": float(c.get("focal_scale", 1.0)),
            "camera_target_x_m": float(c["target"][0]), "camera_target_y_m": float(c["target"][1])}[key]


def default_bound(key: str, nominal_offset, camera_nominal: dict | None) -> list[float]:
    """The default bound [low, high] of ``uncertainty.<key>`` about the nominal value (:data:`DEFAULT_BOUNDS`).

    [] when there is no nominal value to bound about (a tool with no part in the
    flange's x–y plane has no length or grasp angle there).
    """
    v0 = _nominal_of(key, nominal_offset, camera_nominal)
    if v0 is None:
        return []
    kind, size = DEFAULT_BOUNDS[key]
    lo, hi = {"scale": (v0 * (1.0 - size), v0 * (1.0 + size)), "plus": (v0 - size, v0 + size),
              "tilt": (max(0.0, v0 - size), v0 + size)}[kind]
    a, b = _BOUND_LIMITS.get(key, (-math.inf, math.inf))
    return [round(float(min(max(lo, a), b)), 12), round(float(min(max(hi, a), b)), 12)]


def fill_bounds(unc: dict, nominal_offset, camera_nominal: dict | None) -> tuple[dict, list[str]]:
    """(the ``[uncertainty]`` table with every "auto" key replaced by its :func:`default_bound`, those keys)."""
    out, defaulted = dict(unc), []
    for key in DEFAULT_BOUNDS:
        if out.get(key, "auto") == "auto":
            out[key] = default_bound(key, nominal_offset, camera_nominal)
            defaulted.append(key)
    return out, defaulted


def _levels(bounds, nominal, n=3):
    if not bounds:
        return [nominal]
    lo, hi = bounds
    return sorted({lo, hi, 0.5 * (lo + hi)}) if n == 3 else [lo, hi]


def middle_tool(nominal_offset, unc: dict) -> np.ndarray:
    """The tool offset (m, 3) at the middle of the declared length and angle bounds (the nominal one without)."""
    unc, _ = fill_bounds(unc, nominal_offset, None)
    p = np.asarray(nominal_offset, float)
    if not unc["tool_length_m"] and not unc["tool_angle_deg"]:
        return p.copy()
    L = 0.5 * sum(unc["tool_length_m"]) if unc["tool_length_m"] else float(np.hypot(p[0], p[1]))
    a = (0.5 * sum(unc["tool_angle_deg"]) if unc["tool_angle_deg"] else math.degrees(math.atan2(p[1], p[0])))
    return np.array([L * math.cos(math.radians(a)), L * math.sin(math.radians(a)), p[2]])


def tool_hypotheses(nominal_offset, unc: dict) -> list[np.ndarray]:
    """Tool offsets (m, 3) at the corners and middle of the declared length × angle bounds.

    Length and grasp angle are the polar form of the offset's part in the flange's x–y
    plane (its z part kept); without tool bounds, the nominal offset alone.
    """
    unc, _ = fill_bounds(unc, nominal_offset, None)
    p = np.asarray(nominal_offset, float)
    if not unc["tool_length_m"] and not unc["tool_angle_deg"]:
        return [p.copy()]
    L0 = float(np.hypot(p[0], p[1]))
    a0 = math.degrees(math.atan2(p[1], p[0]))
    out = []
    for L in _levels(unc["tool_length_m"], L0):
        for a in _levels(unc["tool_angle_deg"], a0):
            out.append(np.array([L * math.cos(math.radians(a)), L * math.sin(math.radians(a)), p[2]]))
    return out


def camera_hypotheses(nominal: dict, unc: dict) -> list[dict]:
    """Camera tables (as in ``[camera.nominal]``) over the declared bounds.

    The middle of the declared set, then each bound at its low and high end with the
    others at the middle, then the tilt at its largest about four horizontal axes.
    Without bounds, the nominal camera alone.
    """
    unc, _ = fill_bounds(unc, [0.0, 0.0, 0.0], nominal)
    keys = {"camera_height_m": "height", "camera_roll_deg": "roll_deg", "camera_focal_scale": "focal_scale"}
    mid = copy.deepcopy(nominal)
    for k, field in keys.items():
        if unc[k]:
            mid[field] = 0.5 * sum(unc[k])
    for i, k in enumerate(("camera_target_x_m", "camera_target_y_m")):
        if unc[k]:
            mid["target"] = list(mid["target"])
            mid["target"][i] = 0.5 * sum(unc[k])
    if unc["camera_tilt_deg"]:  # the nominal tilt (about the nominal axis), clipped into the bound
        lo, hi = unc["camera_tilt_deg"]
        t0 = float(nominal.get("tilt_deg", 0.0))
        mid["tilt_deg"] = math.copysign(float(min(max(abs(t0), lo), hi)), t0 if t0 else 1.0)
    out = [mid]
    for k, field in keys.items():
        for v in unc[k]:
            c = copy.deepcopy(mid)
            c[field] = v
            out.append(c)
    for i, k in enumerate(("camera_target_x_m", "camera_target_y_m")):
        for v in unc[k]:
            c = copy.deepcopy(mid)
            c["target"] = list(c["target"])
            c["target"][i] = v
            out.append(c)
    if unc["camera_tilt_deg"]:
        for az in (0.0, 90.0, 180.0, 270.0):
            c = copy.deepcopy(mid)
            c["tilt_deg"] = unc["camera_tilt_deg"][1]
            c["tilt_axis"] = [math.cos(math.radians(az)), math.sin(math.radians(az)), 0.0]
            out.append(c)
    return out


def seek_centres(known, cameras, tools, x_c, plane_point, plane_normal, first_centre, q0, mask,
                 min_spacing: float) -> list[np.ndarray]:
    """The flange positions the seek visits (spec 8.5 e), in visiting order.

    For every camera × tool hypothesis, the flange position that puts that tool's tip on
    x_c as that camera sees it (unreachable ones dropped). Positions within
    ``min_spacing`` of one already kept are merged; the tour starts at the box's own
    centre and goes to the nearest unvisited position each time.
    """
    cands = []
    for cam in cameras:
        target = cam.backproject_to_plane(np.asarray(x_c, float), plane_point, plane_normal)
        for p in tools:
            q, err = solve_tip(known, p, target, q0, mask)
            if err < 1e-6:
                cands.append(known.kinematics(q)[0].copy())
    m = np.asarray(mask, float) > 0
    kept = [np.asarray(first_centre, float)]
    for c in cands:
        if all(np.linalg.norm((c - k)[m]) >= min_spacing for k in kept):
            kept.append(c)
    tour = [kept.pop(0)]
    while kept:
        i = int(np.argmin([np.linalg.norm((k - tour[-1])[m]) for k in kept]))
        tour.append(kept.pop(i))
    return tour[1:]


# ---------------------------------------------------------------------------- the Jacobian ceiling
#: ``adaptation.jacobian_ceiling = "auto"``: E = CEILING_MARGIN × the largest λ_max(sym(J Ĵ₀⁺)) over the hypotheses.
CEILING_MARGIN = 1.5


def image_jacobian(known, q, x, Pi, offset) -> np.ndarray:
    """The depth-scaled image Jacobian J (2 × n) of a tool tip: Z ẋ = J q̇ for the camera Π (3×4) and the tool
    offset p (m, flange frame) at the image point x, J = (Π₁₂ − x π₃)|₃ₓ₃ (J_r − [R_F p]× J_ω) (eq. 3, 7:
    what the law's Ĵ(θ_k) is for θ_k = θ_k(Π, p); computed here from Π and p directly)."""
    _, R, Jr, Jw = known.kinematics(q)
    return _image_jacobian_of(_tip_jacobian(R, Jr, Jw, offset), x, Pi)


def _tip_jacobian(R, Jr, Jw, offset) -> np.ndarray:
    """J_r − [R_F p]× J_ω (3 × n): the tip's Jacobian of :func:`image_jacobian`, from the flange kinematics."""
    return Jr - _skew(R @ np.asarray(offset, float)) @ Jw


def _image_jacobian_of(Jt, x, Pi) -> np.ndarray:
    """(Π₁₂ − x π₃)|₃ₓ₃ J_t: :func:`image_jacobian` from the tip's Jacobian J_t (:func:`_tip_jacobian`)."""
    Pi = np.asarray(Pi, float)
    E = Pi[:2, :3] - np.outer(np.asarray(x, float)[:2], Pi[2, :3])
    return E @ Jt


def _tool_z_moves_tip(known, configurations, offset) -> bool:
    """Whether the tool offset's part along the flange z (which no ``[uncertainty]`` key bounds) moves the tip
    at any of the configurations: ‖[R_F e_z]× J_ω‖ > 0 (never on a planar arm, whose ω stays along the flange z)."""
    p = np.asarray(offset, float)
    if abs(p[2]) <= 1e-9:
        return False
    for q in configurations:
        _, R, _, Jw = known.kinematics(q)
        if np.linalg.norm(_skew(R[:, 2]) @ Jw) > 1e-9 * max(1.0, float(np.linalg.norm(Jw))):
            return True
    return False


def jacobian_ceiling(known, cameras, tools, camera_nominal, nominal_offset, configurations, regions,
                     margin: float = CEILING_MARGIN) -> tuple[float, dict]:
    """``adaptation.jacobian_ceiling = "auto"`` (issue #16): (E, how it was found), from nominal knowledge only.

    For every camera × tool hypothesis of the bounds (:func:`camera_hypotheses`, :func:`tool_hypotheses`) and
    every configuration (the box's grid, :func:`box_configurations`) at which that camera sees that tool's tip
    inside the external region, M = J Ĵ₀⁺ with J the hypothesis's :func:`image_jacobian` and Ĵ₀ the nominal
    one at the same image point (what the projection compares, :class:`rfc.adaptation.Projection`); E is
    ``margin`` × the largest λ_max(sym M), at least ``margin`` (the nominal itself has λ = 1).

    E = 0 (no ceiling) when the nominal tool has a part along the flange z that moves the tip
    (:func:`_tool_z_moves_tip`): no ``[uncertainty]`` key bounds that length, so no bound of J can be derived
    from the declared ones (e.g. the SO-101's tool, 0.07 m nominal, 0.10 m true). ``how``: {"E", "lambda_max",
    "states", "hypotheses", "margin", "why"}.
    """
    p0 = np.asarray(nominal_offset, float)
    n_h = len(cameras) * len(tools)
    if _tool_z_moves_tip(known, configurations, p0):
        return 0.0, {"E": 0.0, "lambda_max": None, "states": 0, "hypotheses": n_h, "margin": margin,
                     "why": "the nominal tool reaches along the flange's z axis, a length no [uncertainty] key bounds, "
                            "and the arm turns that axis: no upper bound of the image Jacobian follows from the bounds"}
    Pi0 = camera_nominal.projection_matrix
    top, states = 1.0, 0
    for q in configurations:
        r, R, Jr, Jw = known.kinematics(q)
        Jt0 = None  # the nominal tool's and each tool's tip Jacobian at q, made once (image_jacobian's arithmetic)
        for p in tools:
            tip = r + R @ np.asarray(p, float)
            Jt = None
            for cam in cameras:
                x = cam.measure(tip)
                if x is None or not regions.f_E(np.asarray(x[:2], float)) < 0:
                    continue
                if Jt0 is None:
                    Jt0 = _tip_jacobian(R, Jr, Jw, p0)
                J0 = _image_jacobian_of(Jt0, x[:2], Pi0)
                if np.linalg.matrix_rank(J0) < 2:
                    continue
                if Jt is None:
                    Jt = _tip_jacobian(R, Jr, Jw, p)
                M = _image_jacobian_of(Jt, x[:2], cam.projection_matrix) @ np.linalg.pinv(J0)
                top = max(top, float(np.linalg.eigvalsh(0.5 * (M + M.T))[-1]))
                states += 1
    E = margin * top
    return E, {"E": E, "lambda_max": top, "states": states, "hypotheses": n_h, "margin": margin,
               "why": f"{margin:g} × {top:.3g}, the largest λ_max(sym(J Ĵ₀⁺)) of the {n_h} hypotheses of the bounds "
                      f"at {states} in-view states of the box's grid"}


def _jacobian_ceiling_kept(known, cameras, tools, camera_nominal, nominal_offset, configurations, regions):
    """:func:`jacobian_ceiling`, kept per process (rfc.cache) under a key of everything it reads: the known arm's
    model (its serialization) and flange, the hypothesis cameras and the nominal one (their attributes), the
    tools, the nominal offset, the configurations (their bits) and the regions. A sweep's skip check and its
    pre-flight resolve the same draw under two design keys (the pre-flight's holds the compiled table) and so
    computed the same ceiling twice (0.12-0.45 s each, the largest part of a robustness run outside the loop,
    scripts/overhead.py); now the second is the first's value, the same bits (tests/test_overhead_p2.py)."""
    from . import cache

    def cam(c):  # what a camera's projection and measure read (not what it keeps for later: its footprints)
        return {k: v for k, v in vars(c).items() if k != "_footprints"}

    def reg(r):  # the regions' numbers (not the scratch its functions write their gradients into)
        return {k: v for k, v in vars(r).items() if k != "_scratch"}

    key = (known.model.saveToString(), known.flange, known.flange_id, [cam(c) for c in cameras],
           [np.asarray(p, float) for p in tools], cam(camera_nominal), np.asarray(nominal_offset, float),
           [np.asarray(q, float) for q in configurations], reg(regions), CEILING_MARGIN)
    return cache.memo("jacobian_ceiling", key, lambda: jacobian_ceiling(
        known, cameras, tools, camera_nominal, nominal_offset, configurations, regions))


# ---------------------------------------------------------------------------- the observer (noise)
def observer_gain(noise_level: float, rate_hz: float, prediction_noise: float, prediction_bias: float = 0.0) -> float:
    """The steady-state Kalman gain K of the observer x̂ (docs/theory.md, "Noise": "An observer gain
    from the declared noise"), for ``controller.observer_gain = "auto"``.

    The observer predicts x̂ ← x̂ + dt x̂˙ between frames and corrects x̂ ← K x_m + (1 − K) x̂ at
    each (:func:`rfc.controller.observe`). Model: the prediction error ε = x̂ − x is a random walk,
    ε̇ = w with E[w(t) w(s)] = q δ(t − s) per coordinate (q = ``prediction_noise``²), so over a
    frame period T = 1/``rate_hz`` it gains the variance Q = q T; a frame is x_m = x + n, n of
    variance R = σ_n² (σ_n = ``noise_level``, declared). The scalar Riccati equation
    P⁻ = K R + Q, K = P⁻/(P⁻ + R) gives K² + λ K − λ = 0, λ = Q/R:

        K = (−λ + √(λ² + 4λ)) / 2  ∈ (0, 1),      K = 1 when σ_n = 0.

    K → 1 as λ → ∞ (noiseless or slow camera), K ≈ √λ for small λ; the noise variance left in
    x̂ is K/(2 − K) σ_n².

    With ``prediction_bias`` b > 0 (image units/s: a persistent error of the predicted image
    velocity, ``controller.prediction_bias`` × the trajectory's image speed r|ω|) the observer
    also lags by b T (1 − K)/K in steady state, and K minimises the total mean-square error

        J(K) = ((1 − K)² Q + K² R) / (1 − (1 − K)²) + (b T (1 − K)/K)²

    (``scipy.optimize.minimize_scalar`` on (0, 1]; with b = 0 its minimum is the Kalman gain above).
    """
    for key, v in (("adaptation.noise_level", noise_level), ("camera.sensor.rate_hz", rate_hz),
                   ("controller.prediction_noise", prediction_noise), ("controller.prediction_bias", prediction_bias)):
        zero_ok = key in ("adaptation.noise_level", "controller.prediction_bias")
        if not math.isfinite(v) or v < 0 or (v == 0 and not zero_ok):
            raise ConfigError(key, v, "a finite number >= 0" if zero_ok else "a finite number > 0")
    if noise_level == 0.0:
        return 1.0
    lam = prediction_noise ** 2 / rate_hz / noise_level ** 2
    # the root in a form without cancellation: (−λ + √(λ² + 4λ))/2 = 2λ / (λ + √(λ² + 4λ))
    k_kalman = float(min(1.0, 2.0 * lam / (lam + math.sqrt(lam * lam + 4.0 * lam))))
    if prediction_bias == 0.0:
        return k_kalman
    from scipy.optimize import minimize_scalar

    T, Q, R = 1.0 / rate_hz, prediction_noise ** 2 / rate_hz, noise_level ** 2

    def cost(K):
        return ((1 - K) ** 2 * Q + K ** 2 * R) / (1 - (1 - K) ** 2) + (prediction_bias * T * (1 - K) / K) ** 2

    res = minimize_scalar(cost, bounds=(k_kalman, 1.0), method="bounded", options={"xatol": 1e-10})
    return float(res.x) if cost(res.x) < cost(1.0) else 1.0


# ---------------------------------------------------------------------------- the one entry point
def _nominal_view(cfg: dict) -> dict:
    """The part of a config the design may read (a copy): :data:`NOMINAL_KEYS`."""
    out: dict = {}
    for key in NOMINAL_KEYS:
        src, dst = cfg, out
        parts = key.split(".")
        for k in parts[:-1]:
            src = src[k]
            dst = dst.setdefault(k, {})
        dst[parts[-1]] = copy.deepcopy(src[parts[-1]])
    return out


def resolve(cfg: dict, known, make_camera, trajectory=None) -> tuple[dict, dict]:
    """(config with every "auto" filled, {dotted key: designed value}), from nominal knowledge only
    (:func:`_resolve`).

    The designed values are kept per process (rfc.cache) under a key of everything the design reads:
    the nominal view (:data:`NOMINAL_KEYS`), the trajectory's table and the run's length
    (``sim.duration``, the config's folder) or the numbers of a compiled ``trajectory`` given, the known
    arm's whole Pinocchio model (its serialization) and flange. A sweep's skip check and pre-flight
    resolve the same config one after the other; a draw that changes only the truth resolves to the same
    design. Not kept: a trajectory given as another object than a compiled table, or another
    ``make_camera`` than rfc.setup's; a design that raises is raised again every time."""
    from . import cache
    from .trajectory import CompiledTrajectory

    if getattr(make_camera, "__module__", None) != "rfc.setup" or getattr(make_camera, "__qualname__", None) \
            != "make_camera" or (trajectory is not None and type(trajectory) is not CompiledTrajectory):
        return _resolve(cfg, known, make_camera, trajectory)
    traj = None if trajectory is None else (  # a compiled table (the pre-flight's and build's): its numbers
        trajectory.kind, trajectory.table, list(trajectory.centre), trajectory.periodic, trajectory.span,
        trajectory.duration, trajectory.extent, list(trajectory.extent_hv), trajectory.peak_speed,
        trajectory.size_key, trajectory.open_ended)
    key = (_nominal_view(cfg), cfg["trajectory"], float(cfg["sim"]["duration"]), cfg.get("_source", ""), traj,
           known.model.saveToString(), known.flange, known.flange_id, list(known.locked_joints))
    def compute():
        rcfg, designed = _resolve(cfg, known, make_camera, trajectory)
        return designed, rcfg.get("_design_notes", {})

    designed, notes = cache.memo("design", key, compute)
    out = copy.deepcopy(cfg)
    for k, v in designed.items():
        node = out
        parts = k.split(".")
        for part in parts[:-1]:
            node = node[part]
        node[parts[-1]] = copy.deepcopy(v)
    out["_design"] = {**cfg.get("_design", {}), **designed}
    if notes:
        out["_design_notes"] = {**cfg.get("_design_notes", {}), **notes}  # rfc check's sentences (_resolve)
    return out, designed


def _resolve(cfg: dict, known, make_camera, trajectory=None) -> tuple[dict, dict]:
    """:func:`resolve` itself: (config with every "auto" filled, {dotted key: designed value}).

    ``known`` is the known arm, ``make_camera(table, plane_height, key)`` builds a camera
    from a ``[camera.*]`` table. Only :data:`NOMINAL_KEYS` are read: the design works on
    a copy holding those alone, so it cannot see the truth. ``trajectory`` is a Python
    trajectory given instead of ``[trajectory]`` (:func:`rfc.trajectory.for_config`); the design
    reads the trajectory's properties only (centre, extent max|x_v|, peak speed max|ẋ_v|).
    """
    from .regions import CartesianBox
    from .trajectory import for_config

    nom = _nominal_view(cfg)
    designed: dict = {}
    rc, st, cc, rg, g = nom["robot"], nom["start"], nom["cartesian"], nom["regions"], nom["gains"]
    p_nom = np.asarray(nom["tool"]["nominal_offset"], float)
    mask = [float(b) for b in cc["constrain"]]
    if st["q"] == "auto" and not st["q_ref"]:  # the ready posture over the nominal camera's target
        q_ready = ready_configuration(known, p_nom, nom["camera"]["nominal"]["target"])
        if q_ready is not None:
            designed["start.q_ref"] = st["q_ref"] = known.angles_from_q(q_ready).tolist()
    # the [uncertainty] keys left "auto" (absent): default bounds about the nominal values (issue #16)
    nom["uncertainty"], defaulted = fill_bounds(nom["uncertainty"], p_nom, nom["camera"]["nominal"])
    for key in defaulted:
        designed[f"uncertainty.{key}"] = nom["uncertainty"][key]
    q_ref = reference_q(known, st)
    if rc["plane_height"] == "auto":
        designed["robot.plane_height"] = rc["plane_height"] = plane_height(known, p_nom, q_ref)
    h = rc["plane_height"]
    plane_point, plane_normal = np.array([0.0, 0.0, h]), np.array([0.0, 0.0, 1.0])
    cam_nom = make_camera(nom["camera"]["nominal"], h, "camera.nominal")
    tr = nom["trajectory"]
    traj = for_config(cfg, trajectory)
    if tr["centre"] is None or list(tr["centre"]) != list(traj.centre):  # waypoints/table: their first point
        designed["trajectory.centre"] = tr["centre"] = list(traj.centre)
    if "auto" in (rg["x_E"], rg["a"], rg["xb_plus"], rg["xb_minus"]):
        reg = design_regions(cam_nom.sensor, tr["centre"], traj.extent, rg["kappa"], traj.size_key, cam_nom.unit)
        for k, v in reg.items():
            if rg[k] == "auto":
                designed[f"regions.{k}"] = rg[k] = v
    if cc["centre"] == "auto":  # about the middle of the declared bounds (the nominal tool and camera without bounds)
        unc = nom["uncertainty"]
        cam_mid = make_camera(camera_hypotheses(nom["camera"]["nominal"], unc)[0], h, "camera.nominal")
        designed["cartesian.centre"] = cc["centre"] = nominal_box_centre(
            known, cam_mid, middle_tool(p_nom, unc), tr["centre"], plane_point, plane_normal, q_ref,
            mask=mask).tolist()
    box = CartesianBox(cc["centre"], cc["half_width"], mask, N=rg["N"], potential_kind=cc["potential"],
                       saturation=cc["saturation_m"])
    q_centre = flange_configuration(known, box.centre, q_ref, mask)
    if q_centre is None:
        raise ConfigError("cartesian.centre", cc["centre"], "a flange position the arm reaches")
    if st["q"] == "auto":
        designed["start.q"] = st["q"] = known.angles_from_q(start_configuration(
            known, cam_nom, p_nom, plane_point, plane_normal, st["outside_m"], st["side_deg"], q_centre,
            mask, st["elbow"])).tolist()  # one angle per joint, as a user writes it
    if g["K_s"] == "auto":
        configs = box_configurations(known, box.centre, box.half, mask, q_centre) + [
            known.q_from_angles(st["q"], "start.q")]
        bound = euler_bound_K_s(known, configs, nom["dynamics"]["nominal_scale"], nom["sim"]["dt"])
        designed["gains.K_s"] = g["K_s"] = KS_FRACTION * bound
    if g["alpha_r"] == "auto":
        designed["gains.alpha_r"] = g["alpha_r"] = reach_alpha_r(known, box, q_centre, cc["reach_speed"],
                                                                 known.q_from_angles(st["q"], "start.q"))
    notes: dict = {}
    if nom["adaptation"]["jacobian_ceiling"] == "auto":  # from the bounds' hypotheses (issue #16)
        from .regions import ImageRegions

        regions = ImageRegions(rg["x_E"], rg["a"], rg["n_E"], rg["kappa"], rg["xb_plus"], rg["xb_minus"], N=rg["N"],
                               k_xE=g["k_xE"], k_T=g["k_T"], delta=rg["delta"])
        unc = nom["uncertainty"]
        cameras = [make_camera(c, h, "camera.nominal") for c in camera_hypotheses(nom["camera"]["nominal"], unc)]
        E, how = _jacobian_ceiling_kept(known, cameras, tool_hypotheses(p_nom, unc), cam_nom, p_nom,
                                        box_configurations(known, box.centre, box.half, mask, q_centre), regions)
        designed["adaptation.jacobian_ceiling"] = nom["adaptation"]["jacobian_ceiling"] = round(E, 6)
        notes["adaptation.jacobian_ceiling"] = how["why"]
    ctl = nom["controller"]
    if ctl["observer_gain"] == "auto":
        speed = traj.peak_speed  # the trajectory's peak image speed max|ẋ_v| (a circle's r|ω|)
        designed["controller.observer_gain"] = ctl["observer_gain"] = observer_gain(
            nom["adaptation"]["noise_level"], nom["camera"]["sensor"]["rate_hz"], ctl["prediction_noise"],
            ctl["prediction_bias"] * speed)
    out = copy.deepcopy(cfg)
    for key, v in designed.items():
        node = out
        parts = key.split(".")
        for k in parts[:-1]:
            node = node[k]
        node[parts[-1]] = v
    out["_design"] = {**cfg.get("_design", {}), **designed}  # what was designed, also in an earlier pass
    out["_design_notes"] = {**cfg.get("_design_notes", {}), **notes}  # how (a sentence per key, for rfc check)
    return out, designed


def seek_positions(cfg: dict, known, make_camera) -> list[np.ndarray]:
    """The seek's tour (:func:`seek_centres`) for a resolved config, from nominal knowledge only.

    Hypotheses: :func:`camera_hypotheses` × :func:`tool_hypotheses` of the
    ``[uncertainty]`` bounds; positions closer than half the box's smallest half-width
    are merged.

    Kept per process (rfc.cache, issue #19 brief sweep19d) under a key of everything it reads: the nominal
    view (:data:`NOMINAL_KEYS`, the drawn start among them) and the known arm's whole model (its
    serialization), flange and locked joints. A sweep run builds its setup twice with the same resolved
    config (the pre-flight's first-torque check, :func:`rfc.preflight._first_torque`, then the run's), and
    the tour was 135 Gauss-Newton solves each time; the second is now the first's, the same bits
    (tests/test_overhead_cache.py). Not kept for another ``make_camera`` than rfc.setup's.
    """
    from . import cache

    if getattr(make_camera, "__module__", None) != "rfc.setup" or getattr(make_camera, "__qualname__", None) \
            != "make_camera":
        return _seek_positions(cfg, known, make_camera)
    key = (_nominal_view(cfg), known.model.saveToString(), known.flange, known.flange_id, list(known.locked_joints))
    return cache.memo("seek_positions", key, lambda: _seek_positions(cfg, known, make_camera))


def _seek_positions(cfg: dict, known, make_camera) -> list[np.ndarray]:
    """:func:`seek_positions` itself."""
    nom = _nominal_view(cfg)
    cc, h = nom["cartesian"], nom["robot"]["plane_height"]
    mask = [float(b) for b in cc["constrain"]]
    plane_point, plane_normal = np.array([0.0, 0.0, h]), np.array([0.0, 0.0, 1.0])
    unc = nom["uncertainty"]
    cameras = [make_camera(c, h, "camera.nominal") for c in camera_hypotheses(nom["camera"]["nominal"], unc)]
    tools = tool_hypotheses(nom["tool"]["nominal_offset"], unc)
    half = np.asarray(cc["half_width"], float)
    spacing = 0.5 * float(half[np.asarray(mask) > 0].min())
    q0 = reference_q(known, nom["start"])
    return seek_centres(known, cameras, tools, nom["trajectory"]["centre"], plane_point, plane_normal,
                        cc["centre"], q0, mask, spacing)
