"""The stacked m-marker law (issue #18, :mod:`rfc.markers`) as compiled kernels, and the named layouts of their arrays.

:class:`rfc.markers.MarkerController` packs its parameters, state and sizes into three flat arrays, as
:class:`rfc.controller.RegionalController` does for one point (:mod:`rfc.law`): ``P`` (float: the scalars of
:data:`PAR_M`, then the matrices of :data:`PMAT_M`), ``S`` (float: the controller's whole state,
:data:`STATE_M`; its "pre" and "post" records are what the simulation logs) and ``I`` (int: the sizes of
:data:`DIMS_M`, then the offsets of the STATE_M, PMAT_M and IDX_M fields, then the index vectors of
:data:`IDX_M`). A step is

    J6, H = flange Jacobian and pose (Pinocchio, Python)
    markers_pre(P, I, S, t, q, q̇, J6, H, meas, seen, ns...)   -> status (the law up to q̂˙_r, q̂¨_r, the regressor velocities)
    R₁, R₂ = the two joint-torque regressors at va, vb (Pinocchio, Python)
    markers_post(P, I, S, R₁, R₂, seen)                  -> status (Y_d, τ, D, the updates, the projection, the clock)

the same operations as the reference :meth:`rfc.markers.MarkerController.step_markers_reference` (plain numpy) in
the same order; a status other than 0 is raised from Python with the reference's message (the offending marker or
set of markers and the value in S's ``err_a``, ``err_v``). The tables stay in this file, the kernels' own: numba's
cache keys on it (docs/quirks.md).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .adaptation import _min_eig_sym2
from .layout import Layout, fixed_accessors, follow_sources, index_accessor, slot_accessor, slot_offset_accessor
from .regions import (cartesian_axis, external_potential_s, smoothstep5, task_potential_s, task_ratio_s,
                      weight_s)
from .redundancy import add_null_space as _add_null_space
from .regressors import tip_velocity_basis as _tip_velocity_basis
from .trajectory import table_eval as _table_eval

# other files' kernels inlined where these kernels call them (numba increfs and decrefs each array argument of a
# compiled call: rfc.law._inlined, docs/quirks.md)
table_eval = njit(inline="always")(_table_eval.py_func)
tip_velocity_basis_i = njit(inline="always")(_tip_velocity_basis.py_func)

#: P's scalars, at fixed offsets from 0
PAR_M = Layout("markers P", [
    ("k_p", 1, False, "1", "k_p of (28)"),
    ("alpha_x", 1, False, "1", "α_x, the weight of the image term"),
    ("alpha_r", 1, False, "1", "α_r, the weight of the Cartesian term"),
    ("k_xE", 1, False, "1", "k_xE of the external region's potential"),
    ("k_T", 1, False, "1", "k_T of the task region's potential"),
    ("kappa", 1, False, "1", "κ of the reference region"),
    ("delta", 1, False, "1", "δ of the weight (23)"),
    ("x_E", 2, False, "image", "centre of the external region"),
    ("a", 2, False, "image", "half-widths of the external region"),
    ("xb_plus", 2, False, "image", "the task region's upper boundary"),
    ("xb_minus", 2, False, "image", "the task region's lower boundary"),
    ("box_centre", 3, False, "m", "the Cartesian box's centre"),
    ("box_half", 3, False, "m", "the box's half-widths"),
    ("box_mask", 3, False, "1", "1 for a constrained coordinate"),
    ("box_Ps", 3, False, "1", "the bounded potential's P_s (0: the paper's)"),
    ("T_c", 1, False, "s", "the fade's time (controller.fade_s)"),
    ("T_w", 1, False, "s", "the ramp of x_d (controller.T_w)"),
    ("dt", 1, False, "s", "the control period"),
    ("qr_dd_filter_s", 1, False, "s", "the filter of q̂¨_r"),
    ("jacobian_tol", 1, False, "1", "P4's bound on σ_min²/σ_max² of an active set's Ĵ"),
    ("torque_limit_factor", 1, False, "1", "sim.torque_limit_factor (0: no check)"),
    ("proj_on", 1, False, "-", "1 with a projection"),
    ("proj_k_on", 1, False, "-", "1 when the projection acts on θ̂_k (L_k ≠ 0)"),
    ("proj_z_on", 1, False, "-", "1 when the projection acts on θ̂_z (L_z ≠ 0)"),
    ("depth_floor", 1, False, "1", "ρ_Z of the depth projection"),
    ("proj_eps", 1, False, "1", "ε of the per-feature Jacobian projection"),
    ("stacked_margin", 1, False, "1", "ε_s of the stacked Jacobian projection (0: off)"),
    ("weak_beta", 1, False, "(image/rad)²", "β of the weak-direction metric W (0: off, W = I)"),
    ("weak_lambda", 1, False, "(image/rad)²", "λ of the weak-direction metric W"),
    ("weak_all", 1, False, "-", "1: W's rows unweighted and β × Π_a g_a (gains.weak_activation = \"all_markers\")"),
    ("weak_nominal", 1, False, "-", "1: W from the nominal Ẑ₀⁻¹Ĵ₀ at (q, x) (gains.weak_basis = \"nominal\"), 0: the estimate's"),
    ("mirror_delta", 1, False, "1", "δ of the mirror guard of θ̂˙_k, θ̂˙_z (0: off; rfc.markers.mirror_factor)"),
    ("proj_iterations", 1, False, "-", "the projections' iterations"),
    ("L_k_diag", 1, False, "-", "1 when L_k is diagonal (its products skip the zeros: the same sums)"),
    ("L_z_diag", 1, False, "-", "1 when L_z is diagonal"),
    ("L_d_diag", 1, False, "-", "1 when L_d is diagonal"),
    ("proj_L_k_diag", 1, False, "-", "1 when the projection's L_k is diagonal"),
    ("proj_L_z_diag", 1, False, "-", "1 when the projection's L_z is diagonal"),
])
#: the matrices and vectors after P's scalars (offsets in I)
PMAT_M = Layout("markers P matrices", [
    ("K_s", "n*n", False, "1", "K_s"),
    ("L_d", "nd*nd", False, "1", "L_d"),
    ("L_k", "nk*nk", False, "1", "L_k"),
    ("L_z", "nz*nz", False, "1", "L_z"),
    ("x_c", "2*m", False, "image", "the trajectory's centre, point after point"),
    ("effort", "n", False, "N m", "the known arm's effort limits"),
    ("proj_theta_k0", "nk", False, "1", "the projection's θ̂_k(0) (base coordinates)"),
    ("proj_theta_z0", "nz", False, "1", "the projection's θ̂_z(0) (base coordinates)"),
    ("proj_L_k", "nk*nk", False, "1", "the projection's metric L_k"),
    ("proj_L_z", "nz*nz", False, "1", "the projection's metric L_z"),
    ("traj", "n_traj", False, "image", "the trajectory's compiled table (rfc.trajectory)"),
    ("weak_theta_k0_full", "nkf", False, "1", "θ̂_k(0) in the full stacked coordinates (W's nominal basis)"),
    ("weak_theta_z0", "nz", False, "1", "θ̂_z(0) (base coordinates; W's nominal basis)"),
])
#: the marker controller's state record: sizes in the dims m (markers), n, nd, nk, nz, nkf (9 + 27 m); "pre" logged
#: before a step, "post" after it (the log's names, shapes (N, size)); the rest is the kernels' own
STATE_M = Layout("markers S", [
    ("theta_d", "nd", "pre", "1", "dynamic parameter estimate (base coordinates)"),
    ("theta_k", "nk", "pre", "1", "stacked kinematic parameter estimate (base coordinates)"),
    ("theta_z", "nz", "pre", "1", "stacked depth parameter estimate (base coordinates)"),
    ("clock", 1, "pre", "s", "the trajectory clock ϑ"),
    ("w", 1, "post", "1", "the trajectory weight w"),
    ("x_d", "2*m", "post", "image", "desired image positions x_c + w x_v, point after point"),
    ("Z_hat", "m", "post", "m", "estimated depth of each marker, NaN when not seen"),
    ("mode", 1, "post", "-", "bit 1: Cartesian term acts, bit 2: image term acts"),
    ("cond_J", 1, "post", "1", "σ_min²/σ_max² of the seen rows of Ĵ, NaN when none seen"),
    ("det_B", 1, "post", "1", "1 (the clock law: B = I)"),
    ("r", 3, "post", "m", "flange position"),
    ("clock_rate", 1, "post", "1", "dϑ/dt = g_1(x_1), marker 1's weight (0 while it is not seen)"),
    ("fade", 1, "post", "1", "fade factor 1 − σ(c/T_c)"),
    ("dissipation", 1, "post", "1/s", "D of (37) with the fade term"),
    ("proj_k", "nk", "post", "1", "the projection's correction of θ̂_k at the step"),
    ("proj_z", "nz", "post", "1", "the projection's correction of θ̂_z at the step"),
    ("s_hat", "n", "post", "rad/s", "ŝ = q̇ − q̂˙_r"),
    ("qr_d", "n", "post", "rad/s", "reference velocity q̂˙_r"),
    ("tau_cmd", "n", "post", "N m", "commanded torques before saturation"),
    ("adapt_factor", 1, "post", "1", "ρ of the mirror guard (adaptation.mirror_guard; 1: off or not all of markers 1-3 seen)"),
    ("mod_d", "nd", "post", "1", "0 (no dead zone)"),
    ("mod_k", "nk", "post", "1", "the mirror guard's correction (ρ − 1) dt θ̂˙_k of the step (0: off or ρ = 1)"),
    ("mod_z", "nz", "post", "1", "the mirror guard's correction (ρ − 1) dt θ̂˙_z of the step (0: off or ρ = 1)"),
    ("x_hat", "2*m", "post", "image", "the image positions the controller used, NaN for a marker not seen"),
    ("box_centre", 3, "post", "m", "centre of the Cartesian box"),
    ("confidence", 1, "post", "s", "vision confidence c (spec 9.1)"),
    ("vision", 1, "post", "1", "1 (no fading hold for m > 1)"),
    ("prediction_s", 1, "post", "s", "0 (no prediction for m > 1)"),
    ("seen_used", "m", "post", "-", "1 for each marker the controller had a measurement of"),
    ("dex", "2*m", False, "image", "Δε_x stacked"),
    ("qr_d_prev", "n", False, "rad/s", "q̂˙_r of the previous step"),
    ("qr_dd", "n", False, "rad/s²", "filtered q̂¨_r"),
    # the kernels' own (not in the reference's record)
    ("thk_full", "nkf", False, "1", "θ̂_k embedded in the full stacked coordinates (9 + 27 m)"),
    ("have_prev", 1, False, "-", "1 once qr_d_prev holds a q̂˙_r"),
    ("rate", 1, False, "1", "ϑ̇ of the step"),
    ("conf_rate", 1, False, "1", "ċ of the step"),
    ("dfade", 1, False, "1/s", "d/dc of the fade factor"),
    ("P_C", 1, False, "1", "the Cartesian potential P_C(r)"),
    ("any_seen", 1, False, "-", "1 when some marker was seen at the step"),
    ("err_a", 1, False, "-", "a failed precondition's marker (0-based) or bit set of markers"),
    ("err_v", 1, False, "1", "a failed precondition's value (Ẑ_a, σ_min²/σ_max²)"),
    ("u", "n", False, "1", "u = α_x Ĵᵀ Ẑ⁻¹ Δε_x + ᾱ_r J_rᵀ Δε_r"),
    ("weak_D", 1, False, "1", "uᵀ(W − I)u = β |A⁻¹ J̃ u|² of the weak-direction metric (D's part)"),
    ("va", "n", False, "rad/s", "the first regressor velocity (q̇ + q̂˙_r)/(2√2)"),
    ("vb", "n", False, "rad/s", "the second regressor velocity (q̇ − q̂˙_r)/2"),
    ("qd", "n", False, "rad/s", "this step's q̇"),
    ("xv", "4*m", False, "image", "the clock's [x_d − x_c, dx_d/dϑ]"),
    ("xs", "2*m", False, "image", "x on the seen rows, 0 on the others (the regressors' and the projection's x)"),
    ("rot", 9, False, "1", "R_F of the step, row-major"),
    ("J6", "6*n", False, "-", "this step's flange Jacobian (LOCAL_WORLD_ALIGNED)"),
    ("Gam", "12*n", False, "-", "Γ (4, 3, n) of rfc.markers.gamma_basis"),
    ("phi", "m*nz", False, "-", "φ_a (m, nz) in base columns"),
    ("G", 12, False, "-", "G(q, q̇) (3 × 4)"),
    ("J", "2*m*n", False, "-", "the stacked Ĵ (2m × n), 0 on the unseen rows"),
    ("Srat", "2*m", False, "1", "the task ratios S of (24)"),
    ("gw", "m", False, "1", "each seen marker's region weight g_a"),
    ("e", "2*m", False, "-", "Ẑ⁻¹ Δε_x"),
    ("ff", "n", False, "rad/s", "the feed-forward Ĵ^⊕ Ẑ ẋ_a"),
    ("dthk", "nk", False, "1/s", "θ̂˙_k of the step"),
    ("dthz", "nz", False, "1/s", "θ̂˙_z of the step"),
    ("J0", "2*m*n", False, "-", "the nominal Ĵ₀ (2m × n) at the step (the projections')"),
    ("Yd", "n*nd", False, "-", "Y_d (n × nd)"),
    ("work", "5*nk + 2*nd + nz + 4*m + 8", False, "-", "work of the kernels"),
])
#: the sizes at the head of I
DIMS_M = Layout("markers I sizes", [
    ("m", 1, False, "-", "markers"),
    ("n", 1, False, "-", "joints (nv)"),
    ("nd", 1, False, "-", "dynamic base parameters"),
    ("nk", 1, False, "-", "kinematic base parameters"),
    ("nz", 1, False, "-", "depth base parameters"),
    ("nkf", 1, False, "-", "full stacked kinematic parameters, 9 + 27 m"),
    ("N", 1, False, "-", "N of the region functions (regions.N)"),
    ("n_E", 1, False, "-", "n_E of the external region"),
    ("box_N", 1, False, "-", "N of the Cartesian box"),
])
#: the index vectors at the tail of I
IDX_M = Layout("markers I index vectors", [
    ("idx_k", "nk", False, "-", "the kinematic base columns"),
    ("idx_z", "nz", False, "-", "the depth base columns"),
    ("idx_d", "nd", False, "-", "the dynamic base columns"),
    ("dec_k", "4*nk", False, "-", "per kinematic base column (marker b or −1 for the shared camera entries, i_r, j, k): "
                                 "Y_k's entry E(x_b)[r, i_r] G[j, k] (rfc.law_m.decode_k)"),
    ("dec_z", "2*nz", False, "-", "per depth base column (−2, j: r_j; −3, 0: 1; b, e: marker b's R_F entry e)"),
])
I_STATE = DIMS_M.end
I_PMAT = I_STATE + len(STATE_M) + 1
I_IDX = I_PMAT + len(PMAT_M) + 1
N_I = I_IDX + len(IDX_M) + 1  # then the index vectors
NP = PAR_M.end  # after NP: the matrices of PMAT_M

par, ppar, parv = fixed_accessors(PAR_M, "mpar")
dim, _dim_put, _dim_view = fixed_accessors(DIMS_M, "mdim")
seg = slot_accessor(STATE_M, I_STATE, "mseg")
soff = slot_offset_accessor(STATE_M, I_STATE, "msoff")
mat = slot_accessor(PMAT_M, I_PMAT, "mmat")
moff = slot_offset_accessor(PMAT_M, I_PMAT, "mmoff")
ivec = index_accessor(IDX_M, I_IDX, "mivec")

STATUS_OK, STATUS_SINGULAR_J, STATUS_DEPTH, STATUS_TORQUE = 0, 1, 2, 4
_INV_2SQRT2 = 0.5 / np.sqrt(2.0)


def _is_diag(L) -> float:
    L = np.asarray(L, float)
    return float(not np.any(L - np.diag(np.diag(L))))


@njit(cache=True, inline="always")
def _marker_rows(thk, a, Gam, x0, x1, J, row, scale, n):
    """Rows ``row``, ``row + 1`` of J = scale × Ĵ_a, Ĵ_a = E(x_a) Σ_k Θ̂_a,k Γ_k (rfc.markers.MarkerRegressors.
    jacobian_rows) from the full stacked θ_k ``thk`` (9 shared camera entries, then 27 per marker)."""
    for c in range(n):
        M0 = 0.0
        M1 = 0.0
        M2 = 0.0
        for j in range(3):
            g0 = Gam[0, j, c]
            M0 += thk[j] * g0
            M1 += thk[3 + j] * g0
            M2 += thk[6 + j] * g0
            for k in range(3):
                gk = Gam[k + 1, j, c]
                M0 += thk[9 + 27 * a + j * 3 + k] * gk
                M1 += thk[9 + 27 * a + 9 + j * 3 + k] * gk
                M2 += thk[9 + 27 * a + 18 + j * 3 + k] * gk
        J[row, c] = (M0 - x0 * M2) * scale
        J[row + 1, c] = (M1 - x1 * M2) * scale


@njit(cache=True, inline="always")
def _matvec(L, y, out, diag):
    """out = L y (L square); for a diagonal L (``diag``) only its diagonal: the sums without their zero terms."""
    k = y.shape[0]
    if diag:
        for i in range(k):
            out[i] = L[i, i] * y[i]
    else:
        for i in range(k):
            acc = 0.0
            for c in range(k):
                acc += L[i, c] * y[c]
            out[i] = acc


def pack(ctrl):
    """(P, I) of a :class:`rfc.markers.MarkerController` (its gains, regions, box, trajectory, projection) and the
    dims for :data:`STATE_M` (``ctrl._S`` is laid out by :meth:`Layout.slots` of the same dims, so the two agree)."""
    m, n = ctrl.m, ctrl.n
    kin, reg, box, g = ctrl.kin, ctrl.regions, ctrl.box, ctrl.gains
    table = np.ascontiguousarray(ctrl.trajectory.table, float)
    dims = dict(ctrl.dims, nkf=9 + 27 * m, n_traj=table.size)
    pr = ctrl.projection
    on = pr is not None
    P = np.zeros(NP + PMAT_M.total(dims))
    PAR_M.pack(P, {
        "k_p": g.k_p, "alpha_x": g.alpha_x, "alpha_r": g.alpha_r, "k_xE": reg.k_xE, "k_T": reg.k_T,
        "kappa": reg.kappa, "delta": reg.delta, "x_E": reg.x_E, "a": reg.a, "xb_plus": reg.xb_plus,
        "xb_minus": reg.xb_minus, "box_centre": box.centre, "box_half": box.half, "box_mask": box.mask,
        "box_Ps": box.Ps, "T_c": ctrl.T_c, "T_w": ctrl.T_w, "dt": ctrl.dt, "qr_dd_filter_s": ctrl.qr_dd_filter_s,
        "jacobian_tol": ctrl.jacobian_tol, "torque_limit_factor": ctrl.torque_limit_factor,
        "proj_on": float(on), "proj_k_on": float(on and pr.on_k), "proj_z_on": float(on and pr.on_z),
        "depth_floor": pr.depth_floor if on else 0.0, "proj_eps": pr.eps if on else 0.0,
        "stacked_margin": pr.stacked_margin if on else 0.0, "proj_iterations": pr.iterations if on else 0,
        "weak_beta": ctrl.weak_beta, "weak_lambda": ctrl.weak_lambda, "mirror_delta": ctrl.mirror_delta,
        "weak_nominal": float(ctrl.weak_nominal), "weak_all": float(ctrl.weak_all),
        "L_k_diag": _is_diag(ctrl.L_k), "L_z_diag": _is_diag(ctrl.L_z), "L_d_diag": _is_diag(ctrl.L_d),
        "proj_L_k_diag": _is_diag(pr.L_k) if on else 1.0, "proj_L_z_diag": _is_diag(pr.L_z) if on else 1.0,
    })
    PMAT_M.pack(P, {
        "K_s": ctrl.K_s, "L_d": ctrl.L_d, "L_k": ctrl.L_k, "L_z": ctrl.L_z, "x_c": ctrl.x_c, "effort": ctrl.effort,
        "proj_theta_k0": pr.theta_k0 if on else np.zeros(kin.n_k),
        "proj_theta_z0": pr.theta_z0 if on else np.zeros(kin.n_z),
        "proj_L_k": pr.L_k if on else np.zeros((kin.n_k, kin.n_k)),
        "proj_L_z": pr.L_z if on else np.zeros((kin.n_z, kin.n_z)),
        "traj": table,
        "weak_theta_k0_full": kin.embed_k(ctrl.theta_k0), "weak_theta_z0": ctrl.theta_z0,
    }, dims, start=NP)
    I = np.zeros(N_I + 5 * kin.n_k + 3 * kin.n_z + len(ctrl.idx_d), dtype=np.int64)  # noqa: E741
    DIMS_M.pack(I, {"m": m, "n": n, "nd": dims["nd"], "nk": kin.n_k, "nz": kin.n_z, "nkf": dims["nkf"],
                    "N": int(reg.N), "n_E": int(reg.n_E), "box_N": int(box.N)})
    for name, value in (("regions.N", reg.N), ("regions.n_E", reg.n_E), ("the box's N", box.N)):
        if int(value) != value:  # the reference's kernels compile their powers for an int
            raise ValueError(f"the compiled marker law needs an integer {name}, got {value}")
    STATE_M.place(I, I_STATE, dims)
    PMAT_M.place(I, I_PMAT, dims, start=NP)
    IDX_M.place(I, I_IDX, dims, start=N_I)
    dec_z = [(-2, i) if i < 3 else ((-3, 0) if i == 3 else ((i - 4) // 9, (i - 4) % 9)) for i in kin.idx_z]
    IDX_M.pack(I, {"idx_k": kin.idx_k, "idx_z": kin.idx_z, "idx_d": np.asarray(ctrl.idx_d, np.int64),
                   "dec_k": [decode_k(int(i)) for i in kin.idx_k], "dec_z": dec_z}, dims, start=N_I)
    return P, I, dims


@njit(cache=True, inline="always")
def _fade_pair(P, c):
    Tc = par(P, "T_c")
    if Tc <= 0.0:
        return 1.0, 0.0
    s, ds = smoothstep5(c / Tc)
    return 1.0 - s, -ds / Tc


@njit(cache=True, inline="always")
def _trajectory_input(P, I, theta, conf, out, m):
    """:meth:`rfc.markers.MarkerController.trajectory_input`: the clock's [x_d − x_c, dx_d/dϑ] (4m) into ``out``;
    returns w."""
    Tc = par(P, "T_c")
    tc = conf - Tc
    if tc <= 0.0:
        out[:] = 0.0
        return 0.0
    table_eval(P, moff(I, "traj"), max(0.0, theta - Tc), out)
    w2 = 2 * m
    w, dw = smoothstep5(tc / par(P, "T_w"))
    dw /= par(P, "T_w")
    for j in range(w2):
        xv = out[j]
        out[j] = w * xv
        out[w2 + j] = dw * xv + w * out[w2 + j]
    return w


def decode_k(i):
    """Full stacked θ_k column i -> (marker b, −1 for the shared camera entries; image row i_r; j; k) with
    Y_k's entry E[r, i_r] G[j, k] and Ĵ's basis E[r, i_r] Γ_k[j, :]."""
    if i < 9:
        return -1, i // 3, i % 3, 0
    rem = (i - 9) % 27
    return (i - 9) // 27, rem // 9, (rem % 9) // 3, rem % 3 + 1


@njit(cache=True)
def _inv_small(M, out):
    """out = M⁻¹ by Gauss-Jordan elimination with partial pivoting; False when a pivot is 0 (numpy's
    LinAlgError)."""
    k = M.shape[0]
    W = np.empty((k, 2 * k))
    for i in range(k):
        for j in range(k):
            W[i, j] = M[i, j]
            W[i, k + j] = 1.0 if i == j else 0.0
    for col in range(k):
        p = col
        best = abs(W[col, col])
        for i in range(col + 1, k):
            if abs(W[i, col]) > best:
                best = abs(W[i, col])
                p = i
        if best == 0.0:
            return False
        if p != col:
            for j in range(2 * k):
                tmp = W[col, j]
                W[col, j] = W[p, j]
                W[p, j] = tmp
        d = W[col, col]
        for j in range(2 * k):
            W[col, j] /= d
        for i in range(k):
            if i != col:
                f = W[i, col]
                if f != 0.0:
                    for j in range(2 * k):
                        W[i, j] -= f * W[col, j]
    for i in range(k):
        for j in range(k):
            out[i, j] = W[i, k + j]
    return True


@njit(cache=True)
def _cond_rows(J, rows, nr):
    """σ_min²/σ_max² of the rows ``rows[:nr]`` of J (0 when σ_max = 0): the singular values by one-sided Jacobi
    (Hestenes) rotations of the rows, which give them to high relative accuracy, as the reference's SVD does, without
    LAPACK's allocations and U, V."""
    n = J.shape[1]
    A = np.empty((nr, n))
    for i in range(nr):
        for c in range(n):
            A[i, c] = J[rows[i], c]
    for _ in range(60):
        rotated = False
        for p in range(nr - 1):
            for q in range(p + 1, nr):
                al = 0.0
                be = 0.0
                ga = 0.0
                for c in range(n):
                    al += A[p, c] * A[p, c]
                    be += A[q, c] * A[q, c]
                    ga += A[p, c] * A[q, c]
                if ga == 0.0 or abs(ga) <= 1e-15 * np.sqrt(al * be):
                    continue
                rotated = True
                zeta = (be - al) / (2.0 * ga)
                t = (1.0 if zeta >= 0.0 else -1.0) / (abs(zeta) + np.sqrt(1.0 + zeta * zeta))
                cs = 1.0 / np.sqrt(1.0 + t * t)
                sn = cs * t
                for c in range(n):
                    ap = A[p, c]
                    aq = A[q, c]
                    A[p, c] = cs * ap - sn * aq
                    A[q, c] = sn * ap + cs * aq
        if not rotated:
            break
    smax = 0.0
    smin = np.inf
    for i in range(nr):
        acc = 0.0
        for c in range(n):
            acc += A[i, c] * A[i, c]
        sv = np.sqrt(acc)
        smax = max(smax, sv)
        smin = min(smin, sv)
    return (smin / smax) ** 2 if smax > 0 else 0.0


@njit(cache=True)
def feed_forward_kernel(J, y, h, m, tol, out, err):
    """:meth:`rfc.markers.MarkerController.feed_forward` into ``out`` (n): Σ_P (Π h_a Π (1 − h_a)) J_P⁺ y_P over the
    active sets P of the markers with h_a > 0. Returns 0, or 1 (P4 fails) with err = [bit set of P, its
    σ_min²/σ_max²]."""
    n = J.shape[1]
    for c in range(n):
        out[c] = 0.0
    part = np.empty(m, np.int64)
    full = np.empty(m, np.int64)
    npart = 0
    nfull = 0
    for a in range(m):
        ha = min(1.0, max(0.0, h[a]))
        if ha > 0.0 and ha < 1.0:
            part[npart] = a
            npart += 1
        elif ha >= 1.0:
            full[nfull] = a
            nfull += 1
    inP = np.zeros(m, np.bool_)
    rows = np.empty(2 * m, np.int64)
    for bits in range(1 << npart):
        wP = 1.0
        for k in range(npart):
            hk = min(1.0, max(0.0, h[part[k]]))
            if (bits >> k) & 1:
                wP *= hk
            else:
                wP *= 1.0 - hk
        for a in range(m):
            inP[a] = False
        for k in range(nfull):
            inP[full[k]] = True
        for k in range(npart):
            if (bits >> k) & 1:
                inP[part[k]] = True
        nr = 0
        mask = 0
        for a in range(m):
            if inP[a]:
                rows[nr] = 2 * a
                rows[nr + 1] = 2 * a + 1
                nr += 2
                mask |= 1 << a
        if not (wP > 0.0 and nr > 0):
            continue
        cond = _cond_rows(J, rows, nr)
        if not cond > tol:
            err[0] = mask
            err[1] = cond
            return 1
        JJ = np.empty((nr, nr))
        yP = np.empty(nr)
        for i in range(nr):
            yP[i] = y[rows[i]]
            for j in range(nr):
                acc = 0.0
                for c in range(n):
                    acc += J[rows[i], c] * J[rows[j], c]
                JJ[i, j] = acc
        z = np.linalg.solve(JJ, yP)
        for c in range(n):
            acc = 0.0
            for i in range(nr):
                acc += J[rows[i], c] * z[i]
            out[c] += wP * acc
    return 0


@njit(cache=True)
def _signed_area(x):
    """rfc.markers.signed_area: markers 1 -> 2 -> 3, > 0 counter-clockwise."""
    return 0.5 * ((x[2] - x[0]) * (x[5] - x[1]) - (x[4] - x[0]) * (x[3] - x[1]))


@njit(cache=True)
def _mirror_factor(x, xd, seen, delta):
    """rfc.markers.mirror_factor: ρ = smoothstep((A/A_d)/δ) (cubic, clipped), 1 unless markers 1, 2, 3 are seen."""
    if not delta > 0.0 or seen.shape[0] < 3 or not (seen[0] and seen[1] and seen[2]):
        return 1.0
    Ad = _signed_area(xd)
    if Ad == 0.0:
        return 1.0
    s = (_signed_area(x) / Ad) / delta
    if s >= 1.0:
        return 1.0
    if s <= 0.0:
        return 0.0
    return s * s * (3.0 - 2.0 * s)


@njit(cache=True)
def markers_pre(P, I, S, t, q, qd, J6, H, meas, seen, ns_qi, ns_lo, ns_hi, ns_prm):  # noqa: E741
    """The first half of a step of the stacked law, up to the regressor velocities (module docstring; ``q`` is not
    read by the law itself: it is there for the null-space posture term of 2m < n, see below): writes r,
    w, x_d, x̂, Ẑ, Δε_x, Ĵ, cond_J, mode, q̂˙_r, u, θ̂˙_k, θ̂˙_z, the rates, the filtered q̂¨_r, va and vb into S.
    ``ns_qi``, ``ns_lo``, ``ns_hi``, ``ns_prm``: the null-space posture term's joints and constants
    (:func:`rfc.redundancy.add_null_space`, ``MarkerController.null_space``; k_null = 0 in ``ns_prm``: no term).
    ``seen`` (m): non-zero for a marker measured. Returns a status (err_a, err_v name the failed precondition)."""
    m = dim(I, "m")
    n = dim(I, "n")
    nk = dim(I, "nk")
    nz = dim(I, "nz")
    N = dim(I, "N")
    nE = dim(I, "n_E")
    w2 = 2 * m
    kp = par(P, "k_p")
    ax = par(P, "alpha_x")
    qd_s = seg(S, I, "qd")
    for c in range(n):
        qd_s[c] = qd[c]
    J6s = seg(S, I, "J6").reshape((6, n))
    for i in range(6):
        for c in range(n):
            J6s[i, c] = J6[i, c]
    Jr = J6s[:3]
    Jw = J6s[3:]
    r = seg(S, I, "r")
    R = seg(S, I, "rot").reshape((3, 3))
    for i in range(3):
        r[i] = H[i, 3]
        for j in range(3):
            R[i, j] = H[i, j]
    theta = S[soff(I, "clock")]
    conf = S[soff(I, "confidence")]
    fade, dfade = _fade_pair(P, conf)
    ar = par(P, "alpha_r") * fade
    # the Cartesian term (rfc.regions.cartesian_potential)
    dEr0 = 0.0
    dEr1 = 0.0
    dEr2 = 0.0
    PC = 0.0
    box_N = dim(I, "box_N")
    for j in range(3):
        g = 0.0
        if parv(P, "box_mask")[j] != 0.0:
            on, pj, gj = cartesian_axis(r[j] - parv(P, "box_centre")[j], parv(P, "box_half")[j], box_N,
                                        parv(P, "box_Ps")[j])
            if on:
                PC += pj
                g = gj
        if j == 0:
            dEr0 = g
        elif j == 1:
            dEr1 = g
        else:
            dEr2 = g
    S[soff(I, "P_C")] = PC
    mode = 1.0 if (ar != 0.0 and (dEr0 != 0.0 or dEr1 != 0.0 or dEr2 != 0.0)) else 0.0
    seen_used = seg(S, I, "seen_used")
    any_seen = False
    for a in range(m):
        if seen[a]:
            seen_used[a] = 1.0
            any_seen = True
        else:
            seen_used[a] = 0.0
    S[soff(I, "any_seen")] = 1.0 if any_seen else 0.0
    xv = seg(S, I, "xv")
    w = _trajectory_input(P, I, theta, conf, xv, m)
    S[soff(I, "w")] = w
    xd = seg(S, I, "x_d")
    xc = mat(P, I, "x_c")
    for j in range(w2):
        xd[j] = xc[j] + xv[j]
    x = meas[:w2]
    xdot = meas[w2:]
    xh = seg(S, I, "x_hat")
    Zh = seg(S, I, "Z_hat")
    dex = seg(S, I, "dex")
    for j in range(w2):
        xh[j] = np.nan
        dex[j] = 0.0
    for a in range(m):
        Zh[a] = np.nan
    u = seg(S, I, "u")
    qr = seg(S, I, "qr_d")
    for c in range(n):
        jd = Jr[0, c] * dEr0 + Jr[1, c] * dEr1 + Jr[2, c] * dEr2
        u[c] = ar * jd
        qr[c] = -ar * jd
    dthk = seg(S, I, "dthk")
    dthz = seg(S, I, "dthz")
    dthk[:] = 0.0
    dthz[:] = 0.0
    rate = 0.0
    S[soff(I, "cond_J")] = np.nan
    S[soff(I, "weak_D")] = 0.0
    S[soff(I, "adapt_factor")] = 1.0  # the mirror guard's ρ (MarkerController.step_markers_reference)
    if par(P, "mirror_delta") > 0.0:
        seg(S, I, "mod_k")[:] = 0.0
        seg(S, I, "mod_z")[:] = 0.0
    if any_seen:
        thz = seg(S, I, "theta_z")
        thk = seg(S, I, "thk_full")
        dec = ivec(I, "dec_k")
        dz = ivec(I, "dec_z")
        # Γ (rfc.markers.gamma_basis): Γ₀ = J_r, Γ_k = −[R_F e_k]× J_ω
        Gam = seg(S, I, "Gam").reshape((4, 3, n))
        for c in range(n):
            Gam[0, 0, c] = Jr[0, c]
            Gam[0, 1, c] = Jr[1, c]
            Gam[0, 2, c] = Jr[2, c]
        for k in range(3):
            e0 = R[0, k]
            e1 = R[1, k]
            e2 = R[2, k]
            for c in range(n):
                w0 = Jw[0, c]
                w1 = Jw[1, c]
                wz = Jw[2, c]
                Gam[k + 1, 0, c] = -(e1 * wz - e2 * w1)
                Gam[k + 1, 1, c] = -(e2 * w0 - e0 * wz)
                Gam[k + 1, 2, c] = -(e0 * w1 - e1 * w0)
        # φ_a in base columns (rfc.markers.MarkerRegressors.phi_full)
        phi = seg(S, I, "phi").reshape((m, nz))
        Rf = seg(S, I, "rot")
        for a in range(m):
            for c in range(nz):
                kind = dz[2 * c]
                if kind == -2:
                    phi[a, c] = r[dz[2 * c + 1]]
                elif kind == -3:
                    phi[a, c] = 1.0
                elif kind == a:
                    phi[a, c] = Rf[dz[2 * c + 1]]
                else:
                    phi[a, c] = 0.0
        G = seg(S, I, "G").reshape((3, 4))
        tip_velocity_basis_i(R, Jr, Jw, qd_s, G)
        xs = seg(S, I, "xs")
        for a in range(m):
            if seen[a]:
                xs[2 * a] = x[2 * a]
                xs[2 * a + 1] = x[2 * a + 1]
            else:
                xs[2 * a] = 0.0
                xs[2 * a + 1] = 0.0
        J = seg(S, I, "J").reshape((w2, n))
        Srat = seg(S, I, "Srat")
        gw = seg(S, I, "gw")
        for j in range(w2):
            Srat[j] = 1.0
            for c in range(n):
                J[j, c] = 0.0
        for a in range(m):
            gw[a] = 0.0
        g1 = 0.0
        for a in range(m):
            if not seen[a]:
                continue
            x0 = x[2 * a]
            x1 = x[2 * a + 1]
            xh[2 * a] = x0
            xh[2 * a + 1] = x1
            Za = 0.0
            for c in range(nz):
                Za += phi[a, c] * thz[c]
            Zh[a] = Za
            if not Za > 0.0:
                S[soff(I, "err_a")] = a
                S[soff(I, "err_v")] = Za
                return STATUS_DEPTH
            _marker_rows(thk, a, Gam, x0, x1, J, 2 * a, 1.0, n)  # Ĵ_a = E(x_a) Σ_k Θ̂_a,k Γ_k
            ga, _c0, _c1 = weight_s(x0, x1, parv(P, "x_E")[0], parv(P, "x_E")[1], parv(P, "a")[0], parv(P, "a")[1],
                                    nE, par(P, "kappa"), par(P, "delta"))
            gw[a] = ga
            if a == 0:
                g1 = ga
            xd0 = xd[2 * a]
            xd1 = xd[2 * a + 1]
            xp = parv(P, "xb_plus")
            xm = parv(P, "xb_minus")
            _PT, gT0, gT1 = task_potential_s(x0, x1, xd0, xd1, xp[0], xp[1], xm[0], xm[1], par(P, "k_T"), N)
            _PE, gE0, gE1 = external_potential_s(x0, x1, parv(P, "x_E")[0], parv(P, "x_E")[1], parv(P, "a")[0],
                                                 parv(P, "a")[1], nE, par(P, "kappa"), par(P, "k_xE"), N)
            dex[2 * a] = gT0 + gE0
            dex[2 * a + 1] = gT1 + gE1
            S0, S1 = task_ratio_s(x0, x1, xd0, xd1, xp[0], xp[1], xm[0], xm[1])
            Srat[2 * a] = S0
            Srat[2 * a + 1] = S1
        rows = np.empty(w2, np.int64)
        nr = 0
        for a in range(m):
            if seen[a]:
                rows[nr] = 2 * a
                rows[nr + 1] = 2 * a + 1
                nr += 2
        S[soff(I, "cond_J")] = _cond_rows(J, rows, nr)
        # the clock's rate: marker 1's (the tip's) weight g_1, as for one point
        rate = g1 if seen[0] else 0.0
        dxd = xv[w2:]
        feed = False
        if rate > 0.0:
            for i in range(nr):
                if dxd[rows[i]] != 0.0:
                    feed = True
        e = seg(S, I, "e")
        nonzero = False
        for a in range(m):
            za = Zh[a] if seen[a] else 1.0
            for j in range(2):
                e[2 * a + j] = dex[2 * a + j] / za
                if dex[2 * a + j] != 0.0:
                    nonzero = True
        for c in range(n):
            acc = 0.0
            for j in range(w2):
                acc += J[j, c] * e[j]
            jd = Jr[0, c] * dEr0 + Jr[1, c] * dEr1 + Jr[2, c] * dEr2
            u[c] = ax * acc + ar * jd
            qr[c] = -ax * acc - ar * jd
        beta = par(P, "weak_beta") * w  # faded in with x_d's ramp w (MarkerController.step_markers_reference)
        wall = par(P, "weak_all") > 0.0  # gains.weak_activation = "all_markers": β w Π_a g_a, rows unweighted
        if wall and beta > 0.0:
            gp = 1.0
            for a in range(m):
                gp *= gw[a] if seen[a] else 0.0
            beta = beta * gp
        if beta > 0.0:  # q̂˙_r −= (W − I) u = β w J̃ᵀ A⁻² J̃ u, A = J̃J̃ᵀ + λI (MarkerController.weak_metric)
            Jt = np.empty((w2, n))
            if par(P, "weak_nominal") > 0.0:  # gains.weak_basis = "nominal": J̃ from Ĵ₀, Ẑ₀ at the same q and x
                thk0 = mat(P, I, "weak_theta_k0_full")
                thz0 = mat(P, I, "weak_theta_z0")
                for a in range(m):
                    f = 0.0
                    if seen[a]:
                        Z0a = 0.0
                        for c in range(nz):
                            Z0a += phi[a, c] * thz0[c]
                        f = (1.0 if wall else gw[a]) / Z0a if Z0a > 0.0 else 0.0
                    if f == 0.0:
                        for j in range(2):
                            for c in range(n):
                                Jt[2 * a + j, c] = 0.0
                        continue
                    x0 = x[2 * a]
                    x1 = x[2 * a + 1]
                    _marker_rows(thk0, a, Gam, x0, x1, Jt, 2 * a, f, n)  # the nominal Ĵ₀,a × f
            else:
                for a in range(m):
                    f = (1.0 if wall else gw[a]) / Zh[a] if seen[a] else 0.0
                    for j in range(2):
                        for c in range(n):
                            Jt[2 * a + j, c] = J[2 * a + j, c] * f
            lam = par(P, "weak_lambda")
            A = np.empty((w2, w2))
            yv = np.empty(w2)
            for i in range(w2):
                acc = 0.0
                for c in range(n):
                    acc += Jt[i, c] * u[c]
                yv[i] = acc
                for j in range(w2):
                    acc = 0.0
                    for c in range(n):
                        acc += Jt[i, c] * Jt[j, c]
                    A[i, j] = acc + (lam if i == j else 0.0)
            z = np.linalg.solve(A, yv)
            z2 = np.linalg.solve(A, z)
            zz = 0.0
            for i in range(w2):
                zz += z[i] * z[i]
            S[soff(I, "weak_D")] = beta * zz
            for c in range(n):
                acc = 0.0
                for i in range(w2):
                    acc += Jt[i, c] * z2[i]
                qr[c] = qr[c] - beta * acc
        if nonzero:
            mode += 2.0
        if feed:  # ẋ_a = S g dx_d/dϑ; the continuous inverse of the seen rows weighted by each marker's g_a
            wk = seg(S, I, "work")
            y = wk[:w2]
            h = wk[w2:w2 + m]
            err = wk[w2 + m:w2 + m + 2]
            for a in range(m):
                za = Zh[a] if seen[a] else 1.0
                h[a] = gw[a] if seen[a] else 0.0
                for j in range(2):
                    y[2 * a + j] = za * (Srat[2 * a + j] * rate * dxd[2 * a + j])
            ff = seg(S, I, "ff")
            if feed_forward_kernel(J, y, h, m, par(P, "jacobian_tol"), ff, err):
                S[soff(I, "err_a")] = err[0]
                S[soff(I, "err_v")] = err[1]
                return STATUS_SINGULAR_J
            for c in range(n):
                qr[c] = qr[c] + ff[c]
        # θ̂˙_k = L_k Y_kᵀ k_p α_x Ẑ⁻¹ Δε_x, Y_k (2m × nk) of rfc.markers.MarkerRegressors.Y_k_full at xs
        yk = seg(S, I, "work")[:nk]
        for c in range(nk):
            b, ir, j, k = dec[4 * c], dec[4 * c + 1], dec[4 * c + 2], dec[4 * c + 3]
            gjk = G[j, k]
            acc = 0.0
            for a in range(m):
                if b >= 0 and b != a:
                    continue
                e0 = 1.0 if ir == 0 else (0.0 if ir == 1 else -xs[2 * a])
                e1 = 0.0 if ir == 0 else (1.0 if ir == 1 else -xs[2 * a + 1])
                acc += (e0 * gjk) * (kp * ax * e[2 * a]) + (e1 * gjk) * (kp * ax * e[2 * a + 1])
            yk[c] = acc
        _matvec(mat(P, I, "L_k").reshape((nk, nk)), yk, dthk, par(P, "L_k_diag") != 0.0)
        # θ̂˙_z = −L_z Y_zᵀ k_p α_x Ẑ⁻¹ Δε_x, Y_zᵀ v = Σ_a φ_a (ẋ_aᵀ v_a)
        yz = seg(S, I, "work")[nk:nk + nz]
        yz[:] = 0.0
        for a in range(m):
            if seen[a]:
                s_a = xdot[2 * a] * (kp * ax * e[2 * a]) + xdot[2 * a + 1] * (kp * ax * e[2 * a + 1])
                for c in range(nz):
                    yz[c] += phi[a, c] * s_a
        _matvec(mat(P, I, "L_z").reshape((nz, nz)), yz, dthz, par(P, "L_z_diag") != 0.0)
        for i in range(nz):
            dthz[i] = -dthz[i]
        delta = par(P, "mirror_delta")
        if delta > 0.0:  # issue #18: the mirror guard (rfc.markers.mirror_factor), the same arithmetic
            rho = _mirror_factor(x, xd, seen, delta)
            S[soff(I, "adapt_factor")] = rho
            dtc = par(P, "dt")
            mk = seg(S, I, "mod_k")  # the Euler step's correction, booked by the oracle as the dead zone's
            mz = seg(S, I, "mod_z")
            for c in range(nk):
                mk[c] = (rho - 1.0) * (dtc * dthk[c])
                dthk[c] = rho * dthk[c]
            for c in range(nz):
                mz[c] = (rho - 1.0) * (dtc * dthz[c])
                dthz[c] = rho * dthz[c]
    S[soff(I, "mode")] = mode
    # issue #18, item 4: the null-space posture term for 2m < n (rfc.redundancy) adds to q̂˙_r here, after it is formed
    # and before the filtered q̂¨_r, as in step_markers_reference (the rows of Ĵ of a marker not seen are not read)
    _add_null_space(qr, q, seg(S, I, "J").reshape((w2, n)), x, seen, Jr, r, conf, ns_qi, ns_lo, ns_hi, ns_prm)
    # the rates (spec 9.1 for m points, the tip's as for one point)
    cap = par(P, "T_c") + par(P, "T_w")
    if seen[0]:
        crate = rate if conf < cap else 0.0
    else:
        crate = -1.0 if conf > 0.0 else 0.0
    S[soff(I, "rate")] = rate
    S[soff(I, "conf_rate")] = crate
    S[soff(I, "clock_rate")] = rate
    S[soff(I, "fade")] = fade
    S[soff(I, "dfade")] = dfade
    # the filtered q̂¨_r
    qr_dd = seg(S, I, "qr_dd")
    prev = seg(S, I, "qr_d_prev")
    if S[soff(I, "have_prev")] == 0.0:
        for c in range(n):
            prev[c] = qr[c]
        S[soff(I, "have_prev")] = 1.0
    else:
        dt = par(P, "dt")
        kf = dt / (par(P, "qr_dd_filter_s") + dt)
        for c in range(n):
            qr_dd[c] += kf * ((qr[c] - prev[c]) / dt - qr_dd[c])
            prev[c] = qr[c]
    va = seg(S, I, "va")
    vb = seg(S, I, "vb")
    for c in range(n):
        va[c] = (qd_s[c] + qr[c]) * _INV_2SQRT2
        vb[c] = (qd_s[c] - qr[c]) * 0.5
    return STATUS_OK


@njit(cache=True)
def _project_depth_m(thz, phi, thz0, Lz, floor, iterations, work, diag):
    """:meth:`rfc.markers.MarkerProjection.depth` (in place): θ̂_z onto φ_aᵀθ ≥ ρ_Z φ_aᵀθ₀ for every row of φ."""
    m, nz = phi.shape
    Lf = work[:nz]
    moved = False
    for _ in range(iterations):
        done = True
        for a in range(m):
            f0 = 0.0
            f1 = 0.0
            for c in range(nz):
                f0 += phi[a, c] * thz0[c]
                f1 += phi[a, c] * thz[c]
            gap = floor * f0 - f1
            if gap > 1e-15:
                _matvec(Lz, phi[a], Lf, diag)
                den = 0.0
                for i in range(nz):
                    den += phi[a, i] * Lf[i]
                for i in range(nz):
                    thz[i] += Lf[i] * (gap / den)
                moved = True
                done = False
        if done:
            break
    return moved


@njit(cache=True, inline="always")
def _e_entry(r, ir, x0, x1):
    """E(x)[r, ir] of rfc.markers._E: [[1, 0, −x₀], [0, 1, −x₁]]."""
    if ir == 2:
        return -x0 if r == 0 else -x1
    return 1.0 if ir == r else 0.0


@njit(cache=True, inline="always")
def _lagrange_step(theta, grad, Lk, diag, Lg, gap):
    """θ += L ∇λ · gap / (∇λᵀ L ∇λ) (in place; rfc.adaptation._eigen_step with sign +1); False when ∇λᵀ L ∇λ is not
    positive (θ unchanged)."""
    nk = theta.shape[0]
    _matvec(Lk, grad, Lg, diag)
    den = 0.0
    for i in range(nk):
        den += grad[i] * Lg[i]
    if not den > 0.0:
        return False
    step = gap / den
    for i in range(nk):
        theta[i] += Lg[i] * step
    return True


@njit(cache=True)
def _chol_above(M, level):
    """True when M − level I (symmetric) is positive definite (its Cholesky factorisation succeeds): λ_min(M) > level
    without an eigen-decomposition."""
    k = M.shape[0]
    L = np.empty((k, k))
    for i in range(k):
        for j in range(i + 1):
            acc = M[i, j] - (level if i == j else 0.0)
            for p in range(j):
                acc -= L[i, p] * L[j, p]
            if i == j:
                if not acc > 0.0:
                    return False
                L[i, i] = np.sqrt(acc)
            else:
                L[i, j] = acc / L[j, j]
    return True


@njit(cache=True)
def _project_jacobians(thk, thk0, xs, Gam, dec, Lk, diag, eps, eps_s, iterations, seen, J0, work):
    """The Jacobian projections of :meth:`rfc.markers.MarkerProjection.jacobian` on θ̂_k (in place): for every seen
    marker a in turn the single point's set λ_min(sym(Ĵ_a Ĵ₀,a⁺)) ≥ ε (rfc.adaptation._project_jacobian on the basis
    ∂Ĵ_a/∂θ_k), then, with every marker seen and ε_s > 0, the stacked set λ_min(sym(Ĵ Ĵ₀⁺)) ≥ ε_s
    (:meth:`rfc.markers.MarkerProjection.stacked`). The same steps, on the basis's structure: column i of θ_k (marker
    b, or every marker for the shared camera entries) has ∂Ĵ_a[r, :]/∂θ_i = E(x_a)[r, i_r] Γ_k[j, :], so
    sym(∂Ĵ/∂θ_i Ĵ₀⁺) is E[r, i_r] (Γ_k[j, :] Ĵ₀⁺) on marker a's rows, formed without the (nk, 2m, n) basis.
    ``J0`` (2m × n): out, the nominal Ĵ₀ at xs. True if θ̂_k moved."""
    nk = thk.shape[0]
    w2, n = J0.shape
    m = w2 // 2
    for r in range(w2):
        for c in range(n):
            J0[r, c] = 0.0
    for i in range(nk):
        b, ir, j, k = dec[4 * i], dec[4 * i + 1], dec[4 * i + 2], dec[4 * i + 3]
        t0 = thk0[i]
        for a in range(m):
            if b >= 0 and b != a:
                continue
            e0 = _e_entry(0, ir, xs[2 * a], xs[2 * a + 1])
            e1 = _e_entry(1, ir, xs[2 * a], xs[2 * a + 1])
            for c in range(n):
                gv = Gam[k, j, c]
                J0[2 * a, c] += t0 * (e0 * gv)
                J0[2 * a + 1, c] += t0 * (e1 * gv)
    grad = work[:nk]
    Lg = work[nk:2 * nk]
    B = work[2 * nk:5 * nk].reshape((nk, 3))
    GP = np.empty((4, 3, w2))
    Pa = np.empty((n, 2))
    moved = False
    all_seen = True
    for a in range(m):
        if not seen[a]:
            all_seen = False
            continue
        r0 = 2 * a
        g00 = 0.0
        g01 = 0.0
        g11 = 0.0
        for c in range(n):
            g00 += J0[r0, c] * J0[r0, c]
            g01 += J0[r0, c] * J0[r0 + 1, c]
            g11 += J0[r0 + 1, c] * J0[r0 + 1, c]
        det = g00 * g11 - g01 * g01
        if not det > 0.0:
            continue
        # Γ_k[j, :] Ĵ₀,a⁺, Ĵ₀,a⁺ = Ĵ₀,aᵀ (Ĵ₀,a Ĵ₀,aᵀ)⁻¹ (n × 2)
        for c in range(n):
            Pa[c, 0] = (J0[r0, c] * g11 - J0[r0 + 1, c] * g01) / det
            Pa[c, 1] = (-J0[r0, c] * g01 + J0[r0 + 1, c] * g00) / det
        for k in range(4):
            for j in range(3):
                s0 = 0.0
                s1 = 0.0
                for c in range(n):
                    s0 += Gam[k, j, c] * Pa[c, 0]
                    s1 += Gam[k, j, c] * Pa[c, 1]
                GP[k, j, 0] = s0
                GP[k, j, 1] = s1
        x0 = xs[r0]
        x1 = xs[r0 + 1]
        for i in range(nk):
            b, ir, j, k = dec[4 * i], dec[4 * i + 1], dec[4 * i + 2], dec[4 * i + 3]
            if b >= 0 and b != a:
                B[i, 0] = 0.0
                B[i, 1] = 0.0
                B[i, 2] = 0.0
                continue
            e0 = _e_entry(0, ir, x0, x1)
            e1 = _e_entry(1, ir, x0, x1)
            B[i, 0] = e0 * GP[k, j, 0]
            B[i, 1] = 0.5 * (e0 * GP[k, j, 1] + e1 * GP[k, j, 0])
            B[i, 2] = e1 * GP[k, j, 1]
        for _ in range(iterations):
            sa = 0.0
            sb = 0.0
            sd = 0.0
            for i in range(nk):
                sa += thk[i] * B[i, 0]
                sb += thk[i] * B[i, 1]
                sd += thk[i] * B[i, 2]
            lam, v0, v1 = _min_eig_sym2(sa, sb, sd)
            if lam >= eps - 1e-12:
                break
            for i in range(nk):
                grad[i] = v0 * v0 * B[i, 0] + 2.0 * v0 * v1 * B[i, 1] + v1 * v1 * B[i, 2]
            if not _lagrange_step(thk, grad, Lk, diag, Lg, eps - lam):
                break
            moved = True
    if not (all_seen and eps_s > 0.0):
        return moved
    # the stacked set: Ĵ₀⁺ = Ĵ₀ᵀ (Ĵ₀ Ĵ₀ᵀ)⁻¹ (n × 2m)
    G0 = np.empty((w2, w2))
    for r in range(w2):
        for q in range(w2):
            acc = 0.0
            for c in range(n):
                acc += J0[r, c] * J0[q, c]
            G0[r, q] = acc
    Gi = np.empty((w2, w2))
    if not _inv_small(G0, Gi):
        return moved
    Pp = np.empty((n, w2))
    for c in range(n):
        for q in range(w2):
            acc = 0.0
            for r in range(w2):
                acc += J0[r, c] * Gi[r, q]
            Pp[c, q] = acc
    for k in range(4):
        for j in range(3):
            for q in range(w2):
                acc = 0.0
                for c in range(n):
                    acc += Gam[k, j, c] * Pp[c, q]
                GP[k, j, q] = acc
    M = np.empty((w2, w2))
    gv = np.empty((4, 3))
    for _ in range(iterations):
        # M(θ) = Σ_i θ_i sym(B_i), B_i = E[r, i_r] (Γ_k[j, :] Ĵ₀⁺) on the rows of the markers column i acts on
        for r in range(w2):
            for q in range(w2):
                M[r, q] = 0.0
        for i in range(nk):
            b, ir, j, k = dec[4 * i], dec[4 * i + 1], dec[4 * i + 2], dec[4 * i + 3]
            ti = thk[i]
            for a in range(m):
                if b >= 0 and b != a:
                    continue
                for r in range(2):
                    e = _e_entry(r, ir, xs[2 * a], xs[2 * a + 1])
                    if e == 0.0:
                        continue
                    te = ti * e
                    for q in range(w2):
                        M[2 * a + r, q] += te * GP[k, j, q]
        for r in range(w2):
            for q in range(r + 1, w2):
                v = 0.5 * (M[r, q] + M[q, r])
                M[r, q] = v
                M[q, r] = v
        if _chol_above(M, eps_s - 1e-12):  # λ_min ≥ ε_s (the reference's test, without the eigenvectors)
            break
        lam, vec = np.linalg.eigh(M)
        if lam[0] >= eps_s - 1e-12:
            break
        for k in range(4):
            for j in range(3):
                acc = 0.0
                for q in range(w2):
                    acc += GP[k, j, q] * vec[q, 0]
                gv[k, j] = acc
        for i in range(nk):  # ∇λ_i = vᵀ B_i v
            b, ir, j, k = dec[4 * i], dec[4 * i + 1], dec[4 * i + 2], dec[4 * i + 3]
            acc = 0.0
            for a in range(m):
                if b >= 0 and b != a:
                    continue
                acc += (vec[2 * a, 0] * _e_entry(0, ir, xs[2 * a], xs[2 * a + 1])
                        + vec[2 * a + 1, 0] * _e_entry(1, ir, xs[2 * a], xs[2 * a + 1])) * gv[k, j]
            grad[i] = acc
        if not _lagrange_step(thk, grad, Lk, diag, Lg, eps_s - lam[0]):
            break
        moved = True
    return moved


@njit(cache=True)
def markers_post(P, I, S, R1, R2, seen):  # noqa: E741
    """The second half of a step (module docstring): Y_d = 2 R₁ − R₂ on the base columns, ŝ, τ, the torque check,
    D, then θ̂_d, θ̂_k, θ̂_z (explicit Euler), the projection, ϑ and c. Returns STATUS_TORQUE (nothing integrated)
    when τ is not finite or exceeds sim.torque_limit_factor × the effort."""
    m = dim(I, "m")
    n = dim(I, "n")
    nd = dim(I, "nd")
    nk = dim(I, "nk")
    nz = dim(I, "nz")
    w2 = 2 * m
    idx_d = ivec(I, "idx_d")
    Yd = seg(S, I, "Yd").reshape((n, nd))
    for i in range(n):
        for j in range(nd):
            Yd[i, j] = 2.0 * R1[i, idx_d[j]] - R2[i, idx_d[j]]
    qd = seg(S, I, "qd")
    qr = seg(S, I, "qr_d")
    s = seg(S, I, "s_hat")
    for c in range(n):
        s[c] = qd[c] - qr[c]
    Ks = mat(P, I, "K_s").reshape((n, n))
    thd = seg(S, I, "theta_d")
    u = seg(S, I, "u")
    tau = seg(S, I, "tau_cmd")
    kp = par(P, "k_p")
    lim = par(P, "torque_limit_factor")
    eff = mat(P, I, "effort")
    bad = False
    for c in range(n):
        ks = 0.0
        for j in range(n):
            ks += Ks[c, j] * s[j]
        yt = 0.0
        for j in range(nd):
            yt += Yd[c, j] * thd[j]
        tau[c] = -kp * u[c] - ks + yt
        if not np.isfinite(tau[c]) or (lim > 0.0 and abs(tau[c]) > lim * eff[c]):
            bad = True
    if bad:
        return STATUS_TORQUE
    sKs = 0.0
    uu = 0.0
    for c in range(n):
        acc = 0.0
        for j in range(n):
            acc += Ks[c, j] * s[j]
        sKs += s[c] * acc
        uu += u[c] * u[c]
    D = (sKs + kp * (uu + S[soff(I, "weak_D")])  # uᵀWu = |u|² + uᵀ(W − I)u (the weak-direction metric; 0: off)
         - kp * par(P, "alpha_r") * S[soff(I, "dfade")] * S[soff(I, "conf_rate")] * S[soff(I, "P_C")])
    S[soff(I, "dissipation")] = D
    dt = par(P, "dt")
    Ld = mat(P, I, "L_d").reshape((nd, nd))
    wk = seg(S, I, "work")
    ys = wk[:nd]
    for j in range(nd):
        acc = 0.0
        for i in range(n):
            acc += Yd[i, j] * s[i]
        ys[j] = acc
    ld = wk[nd:2 * nd]
    _matvec(Ld, ys, ld, par(P, "L_d_diag") != 0.0)
    for i in range(nd):
        thd[i] -= dt * ld[i]
    proj_k = seg(S, I, "proj_k")
    proj_z = seg(S, I, "proj_z")
    proj_k[:] = 0.0
    proj_z[:] = 0.0
    if S[soff(I, "any_seen")] != 0.0:
        thk = seg(S, I, "theta_k")
        thz = seg(S, I, "theta_z")
        dthk = seg(S, I, "dthk")
        dthz = seg(S, I, "dthz")
        for c in range(nk):
            thk[c] += dt * dthk[c]
        for c in range(nz):
            thz[c] += dt * dthz[c]
        if par(P, "proj_on") != 0.0:
            for c in range(nk):
                proj_k[c] = thk[c]
            for c in range(nz):
                proj_z[c] = thz[c]
            iters = int(par(P, "proj_iterations"))
            phi = seg(S, I, "phi").reshape((m, nz))
            if par(P, "proj_z_on") != 0.0:
                _project_depth_m(thz, phi, mat(P, I, "proj_theta_z0"), mat(P, I, "proj_L_z").reshape((nz, nz)),
                                 par(P, "depth_floor"), iters, wk, par(P, "proj_L_z_diag") != 0.0)
            if par(P, "proj_k_on") != 0.0:
                _project_jacobians(thk, mat(P, I, "proj_theta_k0"), seg(S, I, "xs"),
                                   seg(S, I, "Gam").reshape((4, 3, n)), ivec(I, "dec_k"),
                                   mat(P, I, "proj_L_k").reshape((nk, nk)), par(P, "proj_L_k_diag") != 0.0,
                                   par(P, "proj_eps"), par(P, "stacked_margin"), iters, seen,
                                   seg(S, I, "J0").reshape((w2, n)), wk)
            for c in range(nk):
                proj_k[c] = thk[c] - proj_k[c]
            for c in range(nz):
                proj_z[c] = thz[c] - proj_z[c]
        idx_k = ivec(I, "idx_k")
        thkf = seg(S, I, "thk_full")
        thkf[:] = 0.0
        for c in range(nk):
            thkf[idx_k[c]] = thk[c]
    ck = soff(I, "clock")
    S[ck] = max(0.0, S[ck] + dt * S[soff(I, "rate")])
    cap = par(P, "T_c") + par(P, "T_w")
    cf = soff(I, "confidence")
    S[cf] = min(cap, max(0.0, S[cf] + dt * S[soff(I, "conf_rate")]))
    return STATUS_OK


@njit(cache=True)
def marker_states(J6, H, rel, v, P, V):
    """True marker positions P (m, 3) and velocities V (m, 3) from the true flange's Jacobian J6 (6 × n,
    LOCAL_WORLD_ALIGNED) and pose H at q̇ = v, the markers at ``rel`` (m, 3) in the flange frame about its origin
    (:meth:`rfc.simulation.MarkerLoop.marker_states`): p + R d, ṗ + ω × R d."""
    n = v.shape[0]
    m = rel.shape[0]
    pv0 = 0.0
    pv1 = 0.0
    pv2 = 0.0
    w0 = 0.0
    w1 = 0.0
    w2 = 0.0
    for c in range(n):
        vc = v[c]
        pv0 += J6[0, c] * vc
        pv1 += J6[1, c] * vc
        pv2 += J6[2, c] * vc
        w0 += J6[3, c] * vc
        w1 += J6[4, c] * vc
        w2 += J6[5, c] * vc
    for a in range(m):
        d0 = rel[a, 0] * H[0, 0] + rel[a, 1] * H[0, 1] + rel[a, 2] * H[0, 2]
        d1 = rel[a, 0] * H[1, 0] + rel[a, 1] * H[1, 1] + rel[a, 2] * H[1, 2]
        d2 = rel[a, 0] * H[2, 0] + rel[a, 1] * H[2, 1] + rel[a, 2] * H[2, 2]
        P[a, 0] = H[0, 3] + d0
        P[a, 1] = H[1, 3] + d1
        P[a, 2] = H[2, 3] + d2
        V[a, 0] = pv0 + (w1 * d2 - w2 * d1)
        V[a, 1] = pv1 + (w2 * d0 - w0 * d2)
        V[a, 2] = pv2 + (w0 * d1 - w1 * d0)


# numba keys each cached kernel on its own file: these kernels also inline the kernels of these files (and this
# file's tables through rfc.layout), so their cache follows them (docs/quirks.md)
from . import adaptation as _adaptation, layout as _layout, regions as _regions, regressors as _regressors  # noqa: E402
from . import redundancy as _redundancy, trajectory as _trajectory  # noqa: E402

CACHE_FLUSHED = follow_sources((markers_pre, markers_post, marker_states, feed_forward_kernel, _cond_rows, _inv_small,
                                _project_depth_m, _project_jacobians, _chol_above), _adaptation, _layout, _regions, _regressors,
                                _trajectory, _redundancy)
