"""The theorem as a test oracle: the Lyapunov function (34) and preconditions P0–P5.

The simulator knows the truth, so V is evaluated at every logged step with the true
inertia matrix M(q), the true image position x of the tip (also when the camera does
not see it) and the true parameters θ (in the controller's base coordinates):

    V = ½ ŝᵀ M ŝ + P_O(x) + P_C(r) + ½ Δθ_dᵀ L_d⁻¹ Δθ_d + ½ Δθ_kᵀ L_k⁻¹ Δθ_k + ½ Δθ_zᵀ L_z⁻¹ Δθ_z

with Δθ = θ − θ̂. A term whose adaptation gain is zero (adaptation off) is left out
of V: its Δθ is then constant and the proof does not cover the run.
"""

from __future__ import annotations

import numpy as np

from .regions import CartesianBox, ImageRegions, superellipse_points, task_boundary_points

V_TERMS = ("kinetic", "P_O", "P_C", "theta_d", "theta_k", "theta_z")


def lyapunov(result) -> tuple[np.ndarray, np.ndarray]:
    """V of eq. (34) at every logged step and its six terms (columns as :data:`V_TERMS`)."""
    s = result.setup
    ctrl = s.controller
    log = result.log
    n_log = len(log["t"])
    terms = np.zeros((n_log, 6))
    plant = s.plant
    reg: ImageRegions = s.regions
    box: CartesianBox = s.box
    g = ctrl.gains
    truth = s.truth
    for i in range(n_log):
        sh = log["s_hat"][i]
        M = plant.mass_matrix(log["q"][i])
        terms[i, 0] = 0.5 * sh @ M @ sh
        x = log["x"][i]
        PT, _ = reg.P_T(x, log["x_d"][i])
        PE, _ = reg.P_E(x)
        terms[i, 1] = g.k_p * g.alpha_x * (PT + PE)
        PC, _ = box.potential(log["r"][i])
        terms[i, 2] = g.k_p * g.alpha_r * PC
    for col, key, L, th in ((3, "theta_d", ctrl.L_d, truth.theta_d), (4, "theta_k", ctrl.L_k, truth.theta_k),
                            (5, "theta_z", ctrl.L_z, truth.theta_z)):
        if not L.any():
            continue
        d = th[None, :] - log[key]
        Linv = np.linalg.inv(L)
        terms[:, col] = 0.5 * np.einsum("ij,jk,ik->i", d, Linv, d)
    return terms.sum(axis=1), terms


def desired_positions(setup, n: int = 90) -> np.ndarray:
    """Every x_d the trajectory can ask for: x_c + w x_v(t), w ∈ [0, 1], over one period."""
    tr = setup.trajectory
    t = np.linspace(0.0, tr.period, n, endpoint=False)
    out = [tr.sample(t, w) for w in np.linspace(0.0, 1.0, 6)]
    return np.vstack(out)


def geometric_preconditions(setup) -> dict[str, bool]:
    """P0, P1 (region geometry over the whole trajectory) and P5 (parameters)."""
    reg = setup.regions
    xds = desired_positions(setup)
    p0 = all(max(reg.f_E(p) for p in task_boundary_points(xd, reg.xb_plus, reg.xb_minus, 64)) < 0.0
             for xd in xds)
    ref = superellipse_points(reg.x_E, reg.kappa * reg.a, reg.n_E, 128)
    p1 = all(max(reg.f_T(p, xd) for p in ref) <= 0.0 for xd in xds)
    c = setup.controller
    g = c.gains
    gains_ok = g.k_p > 0 and g.alpha_x > 0 and g.alpha_r > 0 and reg.k_xE > 0 and reg.k_T > 0
    spd = all(np.linalg.eigvalsh(M).min() > 0 for M in (c.K_s, c.L_d, c.L_k, c.L_z))
    p5 = bool(reg.N % 2 == 0 and reg.N >= 4 and reg.n_E % 2 == 0 and 0 < reg.kappa < 1 and gains_ok and spd)
    return {"P0": bool(p0), "P1": bool(p1), "P5": p5}


def preconditions(result) -> dict[str, bool]:
    """P0–P5 of spec section 6: P0, P1, P5 from the geometry, P2–P4 along the run."""
    s = result.setup
    log = result.log
    out = geometric_preconditions(s)
    reg, box = s.regions, s.box
    x, seen = log["x"], log["seen"] > 0
    in_ref = np.array([seen[i] and reg.f_Er(x[i]) <= 0.0 for i in range(len(x))], dtype=bool)
    in_box = np.array([box.contains(r) for r in log["r"]], dtype=bool)
    in_ext = np.array([seen[i] and reg.f_E(x[i]) < 0.0 for i in range(len(x))], dtype=bool)
    out["P2"] = bool(np.all(in_box[in_ref]))
    out["P3"] = bool(np.all(in_ext[in_box]))
    z_ok = np.all(log["Z_hat"][seen] > 0)
    j_ok = np.all(log["cond_J"][seen] > s.cfg["sim"]["jacobian_tol"])
    out["P4"] = bool(z_ok and j_ok) and not result.error
    return {k: out[k] for k in ("P0", "P1", "P2", "P3", "P4", "P5")}
