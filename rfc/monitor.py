"""The theorem as a test oracle: the Lyapunov function (34) and preconditions P0–P5.

The simulator knows the truth, so V is evaluated at every logged step with the true
inertia matrix M(q), the true image position x of the tip (also when the camera does
not see it) and the true parameters θ (in the controller's base coordinates):

    V = ½ ŝᵀ M ŝ + P_O(x) + (1 − σ(ϑ/T_c)) P_C(r) + ½ Δθ_dᵀ L_d⁻¹ Δθ_d + ½ Δθ_kᵀ L_k⁻¹ Δθ_k + ½ Δθ_zᵀ L_z⁻¹ Δθ_z

with Δθ = θ − θ̂ and the fade factor of spec 8.5 d (1 without a fade). A term whose
adaptation gain is zero (adaptation off) is left out of V: its Δθ is then constant
and the proof does not cover the run.

The energy-balance oracle (spec 8.3): (37) is an equality, V̇ = −D with the
dissipation D the controller reports (:class:`rfc.controller.RegionalController`),
so per logged step

    ρ_k = V_{k+1} − V_k + Δt · D_k − ΔE_proj,k − ΔE_mod,k − ΔE_Euler,k

must vanish up to discretisation; ΔE_proj,k ≤ 0 is the change of the parameter
energy caused by the projection at that step (from the logged corrections),
ΔE_mod,k the change caused by the dead zone of :class:`rfc.adaptation.DeadZone`
(the logged corrections ``mod_*``: the update was ζ δ instead of δ; 0 without one), and
ΔE_Euler,k = ½ δᵀ L⁻¹ δ ≥ 0, δ = θ̂_{k+1} − θ̂_k − (projection) − (dead zone), is the
second-order term of the explicit-Euler update of θ̂: E(θ̂ + δ) − E(θ̂) =
−δᵀ L⁻¹ Δθ + ½ δᵀ L⁻¹ δ, whose first part is what the proof cancels and whose second
part grows with L (it is the discrete-time reason why too large an adaptation gain
makes V rise). Both are known without the truth. The
summary reports Σρ / Σ(Δt · D) as ``energy_residual``: a wrong update law breaks the
cancellations of the proof and leaves a residual of the order of the dissipation
itself, while "V never rises" cannot see it because V is mostly parameter energy.
"""

from __future__ import annotations

import numpy as np

from .regions import CartesianBox, ImageRegions, cartesian_potential, superellipse_points, task_boundary_points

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
    centres = log.get("box_centre")
    for i in range(n_log):
        sh = log["s_hat"][i]
        M = plant.mass_matrix(log["q"][i])
        terms[i, 0] = 0.5 * sh @ M @ sh
        x = log["x"][i]
        PT, _ = reg.P_T(x, log["x_d"][i])
        PE, _ = reg.P_E(x)
        terms[i, 1] = g.k_p * g.alpha_x * (PT + PE)
        PC = box_potential(box, log["r"][i], None if centres is None else centres[i])
        terms[i, 2] = g.k_p * g.alpha_r * PC * (log["fade"][i] if "fade" in log else 1.0)
    for col, key, L, th in ((3, "theta_d", ctrl.L_d, truth.theta_d), (4, "theta_k", ctrl.L_k, truth.theta_k),
                            (5, "theta_z", ctrl.L_z, truth.theta_z)):
        if not L.any():
            continue
        d = th[None, :] - log[key]
        Linv = np.linalg.inv(L)
        terms[:, col] = 0.5 * np.einsum("ij,jk,ik->i", d, Linv, d)
    return terms.sum(axis=1), terms


def box_potential(box: CartesianBox, r, centre=None) -> float:
    """P_C/(k_p α_r) of the box at r, about ``centre`` (the box's own centre when None)."""
    if centre is None:
        return box.potential(r)[0]
    g = np.empty(3)
    return cartesian_potential(np.asarray(r, float), np.asarray(centre, float), box.half, box.mask, box.N, box.Ps, g)


def seek_energy(result) -> np.ndarray:
    """ΔE_seek,k = k_p α_r fade_{k+1} [P̄_C(r_{k+1}; r_c,k+1) − P̄_C(r_{k+1}; r_c,k)] per logged step (rfc.seek).

    The explicit change of V when the seek moves the box between two steps; zero where
    the box did not move.
    """
    log = result.log
    n = len(log["t"])
    out = np.zeros(max(n - 1, 0))
    c = log.get("box_centre")
    if c is None or n < 2:
        return out
    moved = np.flatnonzero(np.any(c[1:] != c[:-1], axis=1))
    if not moved.size:
        return out
    s = result.setup
    g = s.controller.gains
    box = s.box
    fade = log["fade"] if "fade" in log else np.ones(n)
    for k in moved:
        r = log["r"][k + 1]
        out[k] = g.k_p * g.alpha_r * fade[k + 1] * (box_potential(box, r, c[k + 1]) - box_potential(box, r, c[k]))
    return out


def box_mask(result) -> np.ndarray:
    """Per logged step: the flange inside its box (about the centre used at that step)."""
    log, box = result.log, result.setup.box
    c = log.get("box_centre")
    if c is None:
        return np.array([box.contains(r) for r in log["r"]], dtype=bool)
    inside = np.abs(log["r"] - c) < box.half
    return np.all(inside[:, box.mask > 0], axis=1)


def parameter_energies(result, theta_k: np.ndarray, theta_z: np.ndarray) -> np.ndarray:
    """½ Δθᵀ L⁻¹ Δθ of the kinematic and depth terms for rows of estimates (n_log,)."""
    s = result.setup
    ctrl, truth = s.controller, s.truth
    out = np.zeros(len(theta_k))
    for L, th, est in ((ctrl.L_k, truth.theta_k, theta_k), (ctrl.L_z, truth.theta_z, theta_z)):
        if L.any():
            d = th[None, :] - est
            out += 0.5 * np.einsum("ij,jk,ik->i", d, np.linalg.inv(L), d)
    return out


def energy_balance(result, V: np.ndarray | None = None) -> dict:
    """The oracle of spec 8.3: residual ρ per logged step and its summary numbers.

    Returns ``rho`` (n_log − 1,), ``energy_residual`` = Σρ / Σ(Δt D),
    ``energy_residual_max_step`` = max |ρ_k| / mean(Δt D) (the largest single step in
    units of the mean dissipation per step), ``dissipated`` = Σ Δt D, and
    ``projection_energy`` = Σ ΔE_proj (≤ 0), ``euler_energy`` = Σ ΔE_Euler (≥ 0),
    ``dead_zone_energy`` = Σ ΔE_mod (either sign: what the frozen laws left uncancelled).
    Exact only with ``sim.log_every = 1``.
    """
    log = result.log
    if V is None:
        V, _ = lyapunov(result)
    n = len(V)
    if n < 2 or "dissipation" not in log:
        return {"rho": np.zeros(0), "energy_residual": None, "energy_residual_max_step": None,
                "dissipated": 0.0, "projection_energy": 0.0, "euler_energy": 0.0, "dead_zone_energy": 0.0,
                "seek_energy": 0.0}
    dt = np.diff(log["t"])
    D = log["dissipation"][:-1]
    # the projection at step k moved θ̂_{k+1} by c_k: ΔE = E(θ̂_{k+1}) − E(θ̂_{k+1} − c_k)
    thk1, thz1 = log["theta_k"][1:], log["theta_z"][1:]
    ck, cz = log["proj_k"][:-1], log["proj_z"][:-1]
    moved = np.flatnonzero(np.any(ck != 0, axis=1) | np.any(cz != 0, axis=1))
    dE = np.zeros(n - 1)
    if moved.size:
        dE[moved] = parameter_energies(result, thk1[moved], thz1[moved]) - \
            parameter_energies(result, thk1[moved] - ck[moved], thz1[moved] - cz[moved])
    ctrl = result.setup.controller
    truth = result.setup.truth
    dEu = np.zeros(n - 1)
    dEm = np.zeros(n - 1)
    for key, L, pk, mk, th in (("theta_d", ctrl.L_d, None, "mod_d", truth.theta_d),
                               ("theta_k", ctrl.L_k, "proj_k", "mod_k", truth.theta_k),
                               ("theta_z", ctrl.L_z, "proj_z", "mod_z", truth.theta_z)):
        if not L.any():
            continue
        Linv = np.linalg.inv(L)
        d = np.diff(log[key], axis=0) - (log[pk][:-1] if pk else 0.0)
        if mk in log:
            # the dead zone at step k changed θ̂ by m_k before the projection:
            # ΔE_mod = E(θ̂_{k+1} − c_k) − E(θ̂_{k+1} − c_k − m_k)
            m = log[mk][:-1]
            rows = np.flatnonzero(np.any(m != 0, axis=1))
            if rows.size:
                a = th[None, :] - (log[key][1:][rows] - (log[pk][:-1][rows] if pk else 0.0))
                b = a + m[rows]
                dEm[rows] += 0.5 * (np.einsum("ij,jk,ik->i", a, Linv, a) - np.einsum("ij,jk,ik->i", b, Linv, b))
            d = d - m
        dEu += 0.5 * np.einsum("ij,jk,ik->i", d, Linv, d)
    dS = seek_energy(result)
    rho = np.diff(V) + dt * D - dE - dEm - dEu - dS
    total = float(np.sum(dt * D))
    mean = total / (n - 1)
    return {"rho": rho, "energy_residual": float(rho.sum() / total) if total > 0 else None,
            "energy_residual_max_step": float(np.abs(rho).max() / mean) if mean > 0 else None,
            "dissipated": total, "projection_energy": float(dE.sum()), "euler_energy": float(dEu.sum()),
            "dead_zone_energy": float(dEm.sum()), "seek_energy": float(dS.sum())}


def desired_positions(setup, n: int = 90) -> np.ndarray:
    """Every x_d the trajectory can ask for: x_c + w x_v(t), w ∈ [0, 1], over one period."""
    tr = setup.trajectory
    t = np.linspace(0.0, tr.period, n, endpoint=False)
    out = [tr.sample(t, w) for w in np.linspace(0.0, 1.0, 6)]
    return np.vstack(out)


def static_region_preconditions(reg, trajectory, n: int = 90) -> tuple[bool, bool]:
    """(P0, P1) over every x_d = x_c + w x_v(t) the trajectory can ask for (w ∈ [0, 1], one period)."""
    t = np.linspace(0.0, trajectory.period, n, endpoint=False)
    xds = np.vstack([trajectory.sample(t, w) for w in np.linspace(0.0, 1.0, 6)])
    # P0: f_E (10) < 0 on every task boundary (13); vectorised over x_d and the boundary points
    tb = np.stack([task_boundary_points(xd, reg.xb_plus, reg.xb_minus, 64) for xd in xds])  # (k, 64, 2)
    fE = np.sum(((tb - reg.x_E) / reg.a) ** reg.n_E, axis=-1) - 1.0
    p0 = bool(np.all(fE < 0.0))
    # P1: f_T (13) <= 0 on the reference region's boundary (11), with the four-part boundary
    ref = superellipse_points(reg.x_E, reg.kappa * reg.a, reg.n_E, 128)[None]  # (1, 128, 2)
    xd = xds[:, None, :]
    xb = np.where(ref >= xd, reg.xb_plus, reg.xb_minus)
    fT = np.sum((ref - xd) ** 2 / (xb - xd) ** 2, axis=-1) - 1.0
    p1 = bool(np.all(fT <= 0.0))
    return p0, p1


def geometric_preconditions(setup) -> dict[str, bool]:
    """P0, P1 (region geometry over the whole trajectory) and P5 (parameters)."""
    reg = setup.regions
    p0, p1 = static_region_preconditions(reg, setup.trajectory)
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
    in_box = box_mask(result)
    in_ext = np.array([seen[i] and reg.f_E(x[i]) < 0.0 for i in range(len(x))], dtype=bool)
    out["P2"] = bool(np.all(in_box[in_ref]))
    out["P3"] = bool(np.all(in_ext[in_box]))
    z_ok = np.all(log["Z_hat"][seen] > 0)
    j_ok = np.all(log["cond_J"][seen] > s.cfg["sim"]["jacobian_tol"])
    out["P4"] = bool(z_ok and j_ok) and not result.error
    return {k: out[k] for k in ("P0", "P1", "P2", "P3", "P4", "P5")}
