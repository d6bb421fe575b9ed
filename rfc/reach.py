"""The pattern's reach over the declared marker bounds (issue #18, item 3): nominal knowledge only.

With m > 1 markers and ``kind = "pattern"`` the task holds (or moves) the **nominal** pattern's image. A true tool
whose markers differ from the nominal ones makes that image only at another pose, and the arm may not have one (an
elbow stretched out straight, a joint at its limit). This module asks, for each hypothesis of the declared bounds,
whether such a pose exists:

* :func:`marker_hypotheses`: the marker sets of ``uncertainty.marker_scale`` × ``uncertainty.marker_rotate_deg``
  (the model of :func:`rfc.sweep.about_nominal`: each nominal marker's offset from the nominal tip scaled per
  coordinate within [lo, hi], turned within [lo, hi] deg about the flange's z through the tip; marker 1 stays the
  nominal tip): the middle, the uniform-scale low / high ends × the rotation's low / high ends, and
  :data:`SEEDED_DRAWS` seeded draws from the box. Without marker bounds, the nominal markers alone.
* :func:`pattern_pose`: damped Gauss–Newton (Levenberg–Marquardt) in the joints, inside their limits, on the
  stacked image error x_d − x(q) of m markers through one camera (2m rows).
* :func:`reach_study`: for every camera hypothesis × marker hypothesis and every x_d of the path at w = 1 (the held
  pattern: one), the best pose; a hypothesis **fails** when its residual exceeds :data:`REACH_TOL` (× the camera's
  image scale), or its pose has σ_min of the arm's 6 × n frame Jacobian below :data:`SINGULAR_FRACTION` × its value
  at the design's reference posture (``start.q_ref``, the ready posture), or a joint within :data:`LIMIT_FRACTION`
  of its range of a limit. Kept per process (rfc.cache) under a key of every number it reads (the sweep's draws
  share their nominal config, so they share the study).

The design does not choose ``robot.plane_height`` from this study: ``camera.*.height`` is measured above the motion
plane (docs/quirks.md), so a different plane height moves the cameras, the true one included, with it: it places the
whole task elsewhere in the arm's workspace (as mounting the arm at another height would) instead of designing within
the given one. A rule that did so was built and measured (docs/experiments/markers.md) and is not shipped.

Nothing here reads ``tool.true_*`` or ``camera.true.*``.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import ConfigError

#: a hypothesis is reachable when the best pose images every marker within REACH_TOL × image_scale of its x_d
REACH_TOL = 1e-3
#: ... and σ_min of the arm's 6 × n frame Jacobian there is at least this fraction of its value at q_ref
SINGULAR_FRACTION = 0.25
#: ... and every joint is at least this fraction of its range from its limits
LIMIT_FRACTION = 0.02
#: the seeded draws of the marker box added to its middle and its four ends (seed 0)
SEEDED_DRAWS = 4
#: the points of a moving pattern's path at w = 1 the study visits (a held pattern: one)
PATH_POINTS = 8


def declared(unc: dict) -> bool:
    """True when ``[uncertainty]`` declares a marker bound (marker_scale or marker_rotate_deg non-empty)."""
    return bool(unc.get("marker_scale") or unc.get("marker_rotate_deg"))


def _turn(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def markers_of(nominal, scale, rotate_deg: float) -> np.ndarray:
    """The markers (m, 3) of one hypothesis: marker 1 the nominal tip, marker i the tip plus
    R_z(rotate_deg) (s_i ⊙ (p̂_i − p̂_1)) (``scale`` (m − 1, 3), or a number for every coordinate)."""
    P = np.asarray(nominal, float).reshape(-1, 3)
    S = np.broadcast_to(np.asarray(scale, float), (len(P) - 1, 3))
    R = _turn(rotate_deg)
    return np.vstack([P[:1]] + [P[0] + R @ (s * (p - P[0])) for s, p in zip(S, P[1:])])


def marker_hypotheses(nominal, unc: dict, draws: int = SEEDED_DRAWS) -> list[np.ndarray]:
    """Marker sets (each (m, 3)) over the declared ``uncertainty.marker_scale`` × ``marker_rotate_deg``: the middle,
    the uniform-scale low / high ends × the rotation's low / high ends, then ``draws`` seeded draws of the box (a
    factor per coordinate, seed 0). Without marker bounds: the nominal markers alone."""
    P = np.asarray(nominal, float).reshape(-1, 3)
    if not declared(unc):
        return [P.copy()]
    sc = list(unc.get("marker_scale") or [1.0, 1.0])
    rt = list(unc.get("marker_rotate_deg") or [0.0, 0.0])
    out = [markers_of(P, 0.5 * (sc[0] + sc[1]), 0.5 * (rt[0] + rt[1]))]
    for s in sorted({sc[0], sc[1]}):
        for a in sorted({rt[0], rt[1]}):
            out.append(markers_of(P, s, a))
    rng = np.random.default_rng(0)
    for _ in range(draws):
        out.append(markers_of(P, rng.uniform(sc[0], sc[1], size=(len(P) - 1, 3)), float(rng.uniform(rt[0], rt[1]))))
    return out


def _frame_sigma(known, q) -> float:
    _, _, Jr, Jw = known.kinematics(q)
    return float(np.linalg.svd(np.vstack([Jr, Jw]), compute_uv=False).min())


def _image(cam, r, R, P):
    """(x (m, 2), Z (m,)) of the markers P at the flange pose (r, R) through ``cam``."""
    x, Z = cam.project_each(r + P @ R.T)
    return np.asarray(x, float).reshape(-1, 2), np.asarray(Z, float).reshape(-1)


def pattern_pose(known, P, cam, xd, q0, iterations: int = 80):
    """(q, residual): the joint configuration (inside the limits) whose markers P (m, 3) image closest to ``xd``
    (m, 2) through ``cam``, by Levenberg–Marquardt from ``q0``; the residual is the largest marker's image distance
    (image units; inf when a marker is behind the camera at every iterate)."""
    P = np.asarray(P, float).reshape(-1, 3)
    xd = np.asarray(xd, float).reshape(-1)
    m = len(P)
    Pi = cam.projection_matrix
    Pb = Pi[:, :3]
    q = np.clip(np.array(q0, float), known.lower, known.upper)
    lam = 1e-4

    def state(q):
        r, R, Jr, Jw = known.kinematics(q)
        x, Z = _image(cam, r, R, P)
        if not np.all(Z > 0):
            return None
        e = xd - x.reshape(-1)
        return r, R, Jr, Jw, x, Z, e, float(e.dot(e))

    s = state(q)
    if s is None:
        return q, math.inf
    for _ in range(iterations):
        r, R, Jr, Jw, x, Z, e, cost = s
        if cost < 1e-20:
            break
        rows = []
        for a in range(m):
            Rp = R @ P[a]
            Jt = Jr - np.cross(Rp, Jw.T).T  # J_r − [R p]× J_ω (eq. 3)
            L = (Pb[:2] - np.outer(x[a], Pb[2])) / Z[a]  # ẋ = L ṗ / Z (eq. 4-5)
            rows.append(L @ Jt)
        J = np.vstack(rows)
        A, g = J.T @ J, J.T @ e
        improved = False
        for _ in range(8):
            dq = np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-9), g)
            step = float(np.linalg.norm(dq))
            if step > 0.3:
                dq *= 0.3 / step
            qn = q + dq if known.nq == known.nv else _integrate(known, q, dq)
            qn = np.clip(qn, known.lower, known.upper)
            sn = state(qn)
            if sn is not None and sn[-1] < cost:
                q, s, lam, improved = qn, sn, max(lam / 3.0, 1e-9), True
                break
            lam *= 4.0
        if not improved:
            break
    x, e = s[4], s[6]
    return q, float(np.max(np.linalg.norm(e.reshape(-1, 2), axis=1)))


def _integrate(known, q, dq):
    import pinocchio as pin

    return pin.integrate(known.model, q, dq)


def _limit_margin(known, q) -> float:
    """The smallest distance of a joint from its limits as a fraction of its range (1 for unbounded joints)."""
    a = known.angles_from_q(q)
    lo, hi = known.angle_lower, known.angle_upper
    ok = np.isfinite(lo) & np.isfinite(hi) & (hi > lo)
    if not np.any(ok):
        return 1.0
    rng = (hi - lo)[ok]
    return float(np.min(np.minimum(a[ok] - lo[ok], hi[ok] - a[ok]) / rng))


def path_points(traj, m: int) -> np.ndarray:
    """The x_d of the pattern's path at w = 1 (k, m, 2): one for a held pattern, :data:`PATH_POINTS` over its span
    for a moving one."""
    x_c = np.asarray(traj.centre, float).reshape(1, m, 2)
    span = getattr(traj, "span", None) or traj.period
    if not span or not math.isfinite(span):
        return x_c
    periodic = getattr(traj, "periodic", True)
    t = np.linspace(0.0, span, PATH_POINTS, endpoint=not periodic)
    xs = np.asarray(traj.sample(t, 1.0), float).reshape(-1, m, 2)
    if np.max(np.abs(xs - x_c)) < 1e-12:
        return x_c
    return xs


def _study(known, cams, hyps, xds, q_start, q_ref, image_scale) -> list[dict]:
    sigma_ref = _frame_sigma(known, q_ref)
    rng = np.random.default_rng(1)
    out = []
    for ci, cam in enumerate(cams):
        for hi, P in enumerate(hyps):
            worst_res, worst_sig, worst_lim, q_prev = 0.0, math.inf, math.inf, np.array(q_start, float)
            for xd in xds:
                best = None
                for k in range(4):  # the previous solution, then seeded perturbations of it
                    q0 = q_prev if k == 0 else q_prev + rng.uniform(-0.5, 0.5, len(q_prev))
                    q, res = pattern_pose(known, P, cam, xd, q0)
                    sig = _frame_sigma(known, q) / sigma_ref if sigma_ref > 0 else 0.0
                    lim = _limit_margin(known, q)
                    ok = res <= REACH_TOL * image_scale and sig >= SINGULAR_FRACTION and lim >= LIMIT_FRACTION
                    cand = (ok, -res if not ok else sig, q, res, sig, lim)
                    if best is None or (cand[0], cand[1]) > (best[0], best[1]):
                        best = cand
                    if ok:
                        break
                ok, _, q, res, sig, lim = best
                q_prev = q
                worst_res, worst_sig, worst_lim = max(worst_res, res), min(worst_sig, sig), min(worst_lim, lim)
            out.append({"camera": ci, "markers": hi, "residual": worst_res, "sigma": worst_sig, "limit": worst_lim,
                        "q": q_prev,
                        "ok": bool(worst_res <= REACH_TOL * image_scale and worst_sig >= SINGULAR_FRACTION
                                   and worst_lim >= LIMIT_FRACTION)})
    return out


def reach_study(known, cams, hyps, xds, q_start, q_ref, image_scale: float = 1.0) -> list[dict]:
    """For every camera (``cams``, camera objects) × marker hypothesis (``hyps``), a record: ``residual`` the worst
    over the path's x_d (``xds`` (k, m, 2)) of :func:`pattern_pose`'s residual (image units), ``sigma`` the smallest
    σ_min of the 6 × n frame Jacobian at the poses / its value at ``q_ref``, ``limit`` the smallest joint-limit
    margin (fraction of the range), ``q`` the last pose, ``ok`` all three within their bounds. The path is followed
    from ``q_start`` (the design's pose), each x_d from the previous pose, with up to 3 seeded restarts when it
    fails. Kept per process (rfc.cache) under a key of every number read."""
    from . import cache

    key = ("reach", known.model.saveToString(), int(known.flange_id),
           [(np.asarray(c.projection_matrix, float), tuple(map(float, c.sensor))) for c in cams],
           [np.asarray(P, float) for P in hyps], np.asarray(xds, float), np.asarray(q_start, float),
           np.asarray(q_ref, float), float(image_scale), REACH_TOL, SINGULAR_FRACTION, LIMIT_FRACTION)
    return cache.memo("reach_study", key, lambda: _study(known, cams, hyps, np.asarray(xds, float), q_start, q_ref,
                                                         image_scale))


def summary(records: list[dict]) -> dict:
    """(failed, total, the worst record: the largest residual, else the smallest σ ratio)."""
    bad = [r for r in records if not r["ok"]]
    worst = max(records, key=lambda r: (r["residual"], -r["sigma"])) if records else None
    if bad:
        worst = max(bad, key=lambda r: (r["residual"], -r["sigma"]))
    return {"failed": len(bad), "total": len(records), "worst": worst}
