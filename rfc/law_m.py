"""The stacked m-marker law (issue #18, :mod:`rfc.markers`) as compiled kernels, and the named layouts of their arrays.

:class:`rfc.markers.MarkerController` packs its parameters, state and sizes into three flat arrays, as
:class:`rfc.controller.RegionalController` does for one point (:mod:`rfc.law`): ``P`` (float: the scalars of
:data:`PAR_M`, then the matrices of :data:`PMAT_M`), ``S`` (float: the controller's whole state,
:data:`STATE_M`; its "pre" and "post" records are what the simulation logs) and ``I`` (int: the sizes of
:data:`DIMS_M`, then the offsets of the STATE_M, PMAT_M and IDX_M fields, then the index vectors of
:data:`IDX_M`). A step is

    J6, H = flange Jacobian and pose (Pinocchio, Python)
    markers_pre(P, I, S, t, q̇, J6, H, meas, seen)      -> status (the law up to q̂˙_r, q̂¨_r, the regressor velocities)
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

from .adaptation import _project_jacobian
from .layout import Layout, fixed_accessors, follow_sources, index_accessor, slot_accessor, slot_offset_accessor
from .regions import (cartesian_axis, external_potential_s, smoothstep5, task_potential_s, task_ratio_s,
                      weight_s)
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
    ("proj_iterations", 1, False, "-", "the projections' iterations"),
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
    ("adapt_factor", 1, "post", "1", "1 (no dead zone for m > 1)"),
    ("mod_d", "nd", "post", "1", "0 (no dead zone)"),
    ("mod_k", "nk", "post", "1", "0 (no dead zone)"),
    ("mod_z", "nz", "post", "1", "0 (no dead zone)"),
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
    ("A", "nk*2*n", False, "-", "∂Ĵ_a/∂θ_k of one feature (nk, 2, n)"),
    ("Ast", "nk*2*m*n", False, "-", "∂Ĵ/∂θ_k of the stacked Ĵ (nk, 2m, n)"),
    ("Bst", "nk*4*m*m", False, "-", "sym(A_i Ĵ₀⁺) of the stacked projection (nk, 2m, 2m)"),
    ("Yd", "n*nd", False, "-", "Y_d (n × nd)"),
    ("work", "2*nk + nd + nz + 4*m + 8", False, "-", "work of the kernels"),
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
    })
    PMAT_M.pack(P, {
        "K_s": ctrl.K_s, "L_d": ctrl.L_d, "L_k": ctrl.L_k, "L_z": ctrl.L_z, "x_c": ctrl.x_c, "effort": ctrl.effort,
        "proj_theta_k0": pr.theta_k0 if on else np.zeros(kin.n_k),
        "proj_theta_z0": pr.theta_z0 if on else np.zeros(kin.n_z),
        "proj_L_k": pr.L_k if on else np.zeros((kin.n_k, kin.n_k)),
        "proj_L_z": pr.L_z if on else np.zeros((kin.n_z, kin.n_z)),
        "traj": table,
    }, dims, start=NP)
    I = np.zeros(N_I + kin.n_k + kin.n_z + len(ctrl.idx_d), dtype=np.int64)  # noqa: E741
    DIMS_M.pack(I, {"m": m, "n": n, "nd": dims["nd"], "nk": kin.n_k, "nz": kin.n_z, "nkf": dims["nkf"],
                    "N": int(reg.N), "n_E": int(reg.n_E), "box_N": int(box.N)})
    for name, value in (("regions.N", reg.N), ("regions.n_E", reg.n_E), ("the box's N", box.N)):
        if int(value) != value:  # the reference's kernels compile their powers for an int
            raise ValueError(f"the compiled marker law needs an integer {name}, got {value}")
    STATE_M.place(I, I_STATE, dims)
    PMAT_M.place(I, I_PMAT, dims, start=NP)
    IDX_M.place(I, I_IDX, dims, start=N_I)
    IDX_M.pack(I, {"idx_k": kin.idx_k, "idx_z": kin.idx_z, "idx_d": np.asarray(ctrl.idx_d, np.int64)}, dims,
               start=N_I)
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


@njit(cache=True, inline="always")
def _decode_k(i):
    """Full stacked θ_k column i -> (marker b, −1 for the shared camera entries; image row i_r; j; k) with
    Y_k's entry E[r, i_r] G[j, k] and Ĵ's basis E[r, i_r] Γ_k[j, :]."""
    if i < 9:
        return -1, i // 3, i % 3, 0
    rem = (i - 9) % 27
    return (i - 9) // 27, rem // 9, (rem % 9) // 3, rem % 3 + 1


@njit(cache=True, inline="always")
def _basis_rows(x0, x1, Gam, a, idx_k, A):
    """∂Ĵ_a/∂θ_base (nk, 2, n) of marker a at its image (x0, x1) into ``A``
    (:meth:`rfc.markers.MarkerRegressors.jacobian_basis_rows`)."""
    n = Gam.shape[2]
    for c in range(idx_k.shape[0]):
        b, ir, j, k = _decode_k(idx_k[c])
        if b >= 0 and b != a:
            for r in range(2):
                for cc in range(n):
                    A[c, r, cc] = 0.0
            continue
        e0 = 1.0 if ir == 0 else (0.0 if ir == 1 else -x0)
        e1 = 0.0 if ir == 0 else (1.0 if ir == 1 else -x1)
        for cc in range(n):
            gv = Gam[k, j, cc]
            A[c, 0, cc] = e0 * gv
            A[c, 1, cc] = e1 * gv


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
    """σ_min²/σ_max² of the rows ``rows[:nr]`` of J (0 when σ_max = 0), by the SVD as the reference."""
    n = J.shape[1]
    Js = np.empty((nr, n))
    for i in range(nr):
        for c in range(n):
            Js[i, c] = J[rows[i], c]
    sv = np.linalg.svd(Js)[1]
    s0 = sv[0]
    s1 = sv[sv.shape[0] - 1]
    return (s1 / s0) ** 2 if s0 > 0 else 0.0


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
def markers_pre(P, I, S, t, qd, J6, H, meas, seen):  # noqa: E741
    """The first half of a step of the stacked law, up to the regressor velocities (module docstring): writes r,
    w, x_d, x̂, Ẑ, Δε_x, Ĵ, cond_J, mode, q̂˙_r, u, θ̂˙_k, θ̂˙_z, the rates, the filtered q̂¨_r, va and vb into S.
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
    if any_seen:
        thz = seg(S, I, "theta_z")
        thk = seg(S, I, "thk_full")
        idx_k = ivec(I, "idx_k")
        idx_z = ivec(I, "idx_z")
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
        for a in range(m):
            for c in range(nz):
                i = idx_z[c]
                if i < 3:
                    phi[a, c] = r[i]
                elif i == 3:
                    phi[a, c] = 1.0
                elif (i - 4) // 9 == a:
                    rem = (i - 4) % 9
                    phi[a, c] = R[rem // 3, rem % 3]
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
        thk_s = thk[:9]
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
            # Ĵ_a = E(x_a) Σ_k Θ̂_a,k Γ_k (rfc.markers.MarkerRegressors.jacobian_rows)
            thk_a = thk[9 + 27 * a:9 + 27 * (a + 1)]
            for c in range(n):
                M0 = 0.0
                M1 = 0.0
                M2 = 0.0
                for j in range(3):
                    g0 = Gam[0, j, c]
                    M0 += thk_s[j] * g0
                    M1 += thk_s[3 + j] * g0
                    M2 += thk_s[6 + j] * g0
                    for k in range(3):
                        gk = Gam[k + 1, j, c]
                        M0 += thk_a[j * 3 + k] * gk
                        M1 += thk_a[9 + j * 3 + k] * gk
                        M2 += thk_a[18 + j * 3 + k] * gk
                J[2 * a, c] = M0 - x0 * M2
                J[2 * a + 1, c] = M1 - x1 * M2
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
            b, ir, j, k = _decode_k(idx_k[c])
            gjk = G[j, k]
            acc = 0.0
            for a in range(m):
                if b >= 0 and b != a:
                    continue
                e0 = 1.0 if ir == 0 else (0.0 if ir == 1 else -xs[2 * a])
                e1 = 0.0 if ir == 0 else (1.0 if ir == 1 else -xs[2 * a + 1])
                acc += (e0 * gjk) * (kp * ax * e[2 * a]) + (e1 * gjk) * (kp * ax * e[2 * a + 1])
            yk[c] = acc
        Lk = mat(P, I, "L_k").reshape((nk, nk))
        for i in range(nk):
            acc = 0.0
            for c in range(nk):
                acc += Lk[i, c] * yk[c]
            dthk[i] = acc
        # θ̂˙_z = −L_z Y_zᵀ k_p α_x Ẑ⁻¹ Δε_x, Y_zᵀ v = Σ_a φ_a (ẋ_aᵀ v_a)
        yz = seg(S, I, "work")[nk:nk + nz]
        yz[:] = 0.0
        for a in range(m):
            if seen[a]:
                s_a = xdot[2 * a] * (kp * ax * e[2 * a]) + xdot[2 * a + 1] * (kp * ax * e[2 * a + 1])
                for c in range(nz):
                    yz[c] += phi[a, c] * s_a
        Lz = mat(P, I, "L_z").reshape((nz, nz))
        for i in range(nz):
            acc = 0.0
            for c in range(nz):
                acc += Lz[i, c] * yz[c]
            dthz[i] = -acc
    S[soff(I, "mode")] = mode
    # (issue #18, item 4: a null-space posture term for 2m < n adds to q̂˙_r here, before the filtered q̂¨_r)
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
def _project_depth_m(thz, phi, thz0, Lz, floor, iterations, work):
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
                den = 0.0
                for i in range(nz):
                    acc = 0.0
                    for c in range(nz):
                        acc += Lz[i, c] * phi[a, c]
                    Lf[i] = acc
                    den += phi[a, i] * acc
                for i in range(nz):
                    thz[i] += Lf[i] * (gap / den)
                moved = True
                done = False
        if done:
            break
    return moved


@njit(cache=True)
def _project_stacked(thk, thk0, Ast, Bst, Lk, eps, iterations, work):
    """:meth:`rfc.markers.MarkerProjection.stacked` (in place): θ̂_k onto λ_min(sym(Ĵ Ĵ₀⁺)) ≥ ε_s, Ast the stacked
    basis (nk, 2m, n). True if it moved."""
    nk, w2, n = Ast.shape
    J0 = np.zeros((w2, n))
    for i in range(nk):
        ti = thk0[i]
        for r in range(w2):
            for c in range(n):
                J0[r, c] += ti * Ast[i, r, c]
    G0 = np.empty((w2, w2))
    for r in range(w2):
        for s in range(w2):
            acc = 0.0
            for c in range(n):
                acc += J0[r, c] * J0[s, c]
            G0[r, s] = acc
    Gi = np.empty((w2, w2))
    if not _inv_small(G0, Gi):
        return False
    Pp = np.empty((n, w2))  # Ĵ₀⁺ = Ĵ₀ᵀ (Ĵ₀ Ĵ₀ᵀ)⁻¹
    for c in range(n):
        for s in range(w2):
            acc = 0.0
            for r in range(w2):
                acc += J0[r, c] * Gi[r, s]
            Pp[c, s] = acc
    for i in range(nk):
        for r in range(w2):
            for s in range(w2):
                acc = 0.0
                for c in range(n):
                    acc += Ast[i, r, c] * Pp[c, s]
                Bst[i, r, s] = acc
        for r in range(w2):
            for s in range(r + 1, w2):
                v = 0.5 * (Bst[i, r, s] + Bst[i, s, r])
                Bst[i, r, s] = v
                Bst[i, s, r] = v
    grad = work[:nk]
    Lg = work[nk:2 * nk]
    M = np.empty((w2, w2))
    moved = False
    for _ in range(iterations):
        for r in range(w2):
            for s in range(w2):
                M[r, s] = 0.0
        for i in range(nk):
            ti = thk[i]
            for r in range(w2):
                for s in range(w2):
                    M[r, s] += ti * Bst[i, r, s]
        lam, vec = np.linalg.eigh(M)
        if lam[0] >= eps - 1e-12:
            break
        for i in range(nk):
            acc = 0.0
            for r in range(w2):
                vr = vec[r, 0]
                for s in range(w2):
                    acc += Bst[i, r, s] * vr * vec[s, 0]
            grad[i] = acc
        den = 0.0
        for i in range(nk):
            acc = 0.0
            for c in range(nk):
                acc += Lk[i, c] * grad[c]
            Lg[i] = acc
            den += grad[i] * acc
        if not den > 0.0:
            break
        for i in range(nk):
            thk[i] += Lg[i] * ((eps - lam[0]) / den)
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
    D = sKs + kp * uu - kp * par(P, "alpha_r") * S[soff(I, "dfade")] * S[soff(I, "conf_rate")] * S[soff(I, "P_C")]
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
    for i in range(nd):
        acc = 0.0
        for j in range(nd):
            acc += Ld[i, j] * ys[j]
        thd[i] -= dt * acc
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
                                 par(P, "depth_floor"), iters, wk)
            if par(P, "proj_k_on") != 0.0:
                idx_k = ivec(I, "idx_k")
                xs = seg(S, I, "xs")
                Gam = seg(S, I, "Gam").reshape((4, 3, n))
                A = seg(S, I, "A").reshape((nk, 2, n))
                thk0 = mat(P, I, "proj_theta_k0")
                Lk = mat(P, I, "proj_L_k").reshape((nk, nk))
                eps = par(P, "proj_eps")
                all_seen = True
                for a in range(m):
                    if not seen[a]:
                        all_seen = False
                        continue
                    _basis_rows(xs[2 * a], xs[2 * a + 1], Gam, a, idx_k, A)
                    _project_jacobian(thk, thk0, A, Lk, eps, iters, 0.0)
                if all_seen and par(P, "stacked_margin") > 0.0:
                    Ast = seg(S, I, "Ast").reshape((nk, w2, n))
                    for a in range(m):
                        _basis_rows(xs[2 * a], xs[2 * a + 1], Gam, a, idx_k, A)
                        for i in range(nk):
                            for r in range(2):
                                for c in range(n):
                                    Ast[i, 2 * a + r, c] = A[i, r, c]
                    _project_stacked(thk, thk0, Ast, seg(S, I, "Bst").reshape((nk, w2, w2)), Lk,
                                     par(P, "stacked_margin"), iters, wk)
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


# numba keys each cached kernel on its own file: these kernels also inline the kernels of these files (and this
# file's tables through rfc.layout), so their cache follows them (docs/quirks.md)
from . import adaptation as _adaptation, layout as _layout, regions as _regions, regressors as _regressors  # noqa: E402
from . import trajectory as _trajectory  # noqa: E402

CACHE_FLUSHED = follow_sources((markers_pre, markers_post, feed_forward_kernel, _cond_rows, _inv_small,
                                _project_depth_m, _project_stacked), _adaptation, _layout, _regions, _regressors,
                                _trajectory)
