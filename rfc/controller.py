"""The adaptive regional controller, eq. (22)–(31) of Li & Cheah, with the spec's section-8 decisions.

:class:`RegionalController` receives only what a real controller has: the joint
state q, q̇, the camera's measurement (or ``None`` when the tip is out of view), the
time t, and its own nominal guesses (the known arm model, the nominal camera and
tool mapped to θ̂_k(0), θ̂_z(0), and nominal inertias mapped to θ̂_d(0)). It never
reads the true tool, camera or inertias.

Two reference laws (``reference``):

* ``"clock"`` (default, spec 8.1): the desired trajectory runs on its own clock ϑ,
  ϑ̇ = g(x) = σ(−f_Er(x)/δ) while the tip is seen. With the fade (below) the
  trajectory starts once the fade is over: τ_v = max(0, ϑ − T_c),
  x_d = x_c + σ(τ_v/T_w) x_v(τ_v), ẋ_d = g(x) · dx_d/dϑ. ẋ_d holds neither q̇ nor ẋ,
  so B ≡ I of (25)–(27), ŝ_q = ŝ and
  q̂˙_r = Ĵ⁺ Ẑ ẋ_a − α_x Ĵᵀ Ẑ⁻¹ Δε_x − ᾱ_r J_rᵀ Δε_r,  ẋ_a = S ẋ_d (24).
* ``"paper"``: (23)–(27) as printed, x_d = x_c + w(x) x_v(t), w = σ(−f_Er/δ),
  ẋ_a = ẋ_f + A x̂˙ with the exact rank-one A = S x_v cᵀ,
  B = I − Ĵ⁺ Ẑ A Ẑ⁻¹ Ĵ, q̂˙_r = B⁻¹(Ĵ⁺ Ẑ ẋ_f − α_x Ĵᵀ Ẑ⁻¹ Δε_x − ᾱ_r J_rᵀ Δε_r).
  With one feature the scalar Ẑ cancels, B = I − β γᵀ (β = Ĵ⁺ S x_v, γ = Ĵᵀ c),
  B⁻¹ by Sherman–Morrison, det B = 1 − cᵀ S x_v; it can cross zero (spec 8.1), so
  the run stops when |det B| ≤ ``b_margin_tol`` or det B changes sign.

Both: (22) x̂˙ = Ẑ⁻¹ Ĵ q̇;
(28) τ = −Bᵀ k_p [α_x Ĵᵀ Ẑ⁻¹ Δε_x + ᾱ_r J_rᵀ Δε_r] − K_s ŝ + Y_d θ̂_d (B = I for the clock);
(29) θ̂˙_d = −L_d Y_dᵀ ŝ, (30) θ̂˙_k = k_p α_x L_k Y_kᵀ Ẑ⁻¹ Δε_x,
(31) θ̂˙_z = −k_p α_x L_z Y_zᵀ Ẑ⁻¹ Δε_x (Y_z with the measured ẋ), followed by the
projection of :mod:`rfc.adaptation` (Ẑ ≥ Z_min, Ĵ away from rank loss).

**Fade** (spec 8.5 d, ``fade_s`` = T_c > 0): ᾱ_r = (1 − σ(ϑ/T_c)) α_r, so the
Cartesian pull fades out once vision has held the tip in the reference region for
T_c of clock time. After the fade, if the tip leaves the view, the clock jumps back
to ϑ = T_c (the trajectory restarts from x_c; V does not change, since P_T is flat
outside the view) and then runs backwards at rate 1 while the tip is unseen, so the
Cartesian pull returns within T_c; V may rise by at most k_p α_r P_C(r) over such a
rewind (docs/theory.md). ``fade_s = 0`` keeps the paper's pull for ever.

Out of view: Δε_x = 0, ẋ_a = 0, B = I, θ̂_k and θ̂_z frozen,
q̂˙_r = −ᾱ_r J_rᵀ Δε_r. Only the Cartesian term acts.

q̂¨_r, needed by Y_d, is a spec decision, configurable (``qr_dd``):

* ``"filtered"`` (default): the backward difference of q̂˙_r low-passed with a
  first-order filter of time constant ``qr_dd_filter_s``;
* ``"exact"``: the total time derivative of q̂˙_r(q, x, t, ϑ, θ̂) along the current
  motion (q̇, the measured ẋ, 1, ϑ̇, θ̂˙), by a central difference of step 1e-6 s.

Each step also reports the dissipation of (37) (with the fade term of spec 8.5 d),

    D = ŝᵀ K_s ŝ + k_p ‖α_x Ĵᵀ Ẑ⁻¹ Δε_x + ᾱ_r J_rᵀ Δε_r‖² + k_p α_r σ′(ϑ/T_c)/T_c · ϑ̇ · P_C(r),

which :mod:`rfc.monitor` balances against the change of V (the energy oracle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numba import njit

from .errors import ConfigError, DepthEstimateError, SingularJacobianError, TorqueLimitError
from .regions import cartesian_potential, external_potential, smoothstep5, task_potential, task_ratio, weight
from .adaptation import _jacobian_basis, _project_depth, _project_jacobian, _rate_factor, alpha_beta_update
from .regressors import depth_features, gram2, jacobian_estimate, kinematic_regressor, tip_velocity_basis

# layout of the packed parameter vector P
_KP, _AX, _AR = 0, 1, 2
_KXE, _KT, _KAPPA, _DELTA = 3, 4, 5, 6
_XE, _A, _XBP, _XBM = 7, 9, 11, 13
_RC, _HALF, _MASK = 15, 18, 21
_XC = 24
_JTOL = 26
_BTOL = 27
_REF = 28  # 0: the trajectory clock, 1: the paper's law
_PS = 29  # 3 entries: P_s of the bounded Cartesian potential (0: the paper's)
# the rest of one step (the step kernels, :func:`control_step_pre` / :func:`control_step_post`)
_TR_RADIUS, _TR_OMEGA, _TR_PHASE = 32, 33, 34  # the circle x_v(t) of the trajectory
_TW, _TC, _DT, _QRF = 35, 36, 37, 38  # T_w, T_c (fade_s), dt, qr_dd_filter_s
_FILTERED = 39  # 1: the "filtered" q̂¨_r (the kernel), 0: "exact" (Python, around the kernel)
_PR_ON, _PR_K, _PR_Z, _PR_EPS, _PR_FLOOR, _PR_IT = 40, 41, 42, 43, 44, 45  # the projection
_DZ_E0, _DZ_ALL = 46, 47  # the dead zone: c σ_n (0: none), 1 if it gates (29)–(31), 0 if (29) only
_OBS_PREDICT, _OBS_K = 48, 49  # x̂ between frames: 1 predict, 0 hold; the observer gain K
_HOLD, _LAT_N, _TAUF, _TUP, _LAT_VEL = 50, 51, 52, 53, 54  # t_h (s; spec 9.1), latency steps d/dt (9.2),
# torque-limit factor (0: off), the re-entry ramp time of the vision weight (s), β of the latency prediction
_RATE_K = 55  # adaptation.rate_limit: the bound r̄ (1/s) on θ̂_k's relative rate (rfc.adaptation._rate_factor; 0: none)
_OBS_B = 56  # β of the α–β observer (controller.observer_velocity_gain; 0: the position-only observer)
_OBS_NF = 57  # the control steps over which a frame's correction of x̂ is spread (1: at once; rfc.controller.observe)
_NP = 58  # after _NP: the matrices and vectors listed in RegionalController._pack

REFERENCES = ("clock", "paper")
BETWEEN_FRAMES = ("predict", "hold")

# layout of the diagnostics vector
D_W, D_XD, D_ZHAT, D_MODE, D_COND, D_DEX, D_DER, D_XHATD, D_BMARGIN = 0, 1, 3, 4, 5, 6, 8, 11, 13
D_G, D_PC, D_U2, D_LMIN, D_PO = 14, 15, 16, 17, 18
N_DIAG = 19

MODE_CARTESIAN = 1  # bit: the Cartesian term Δε_r is non-zero
MODE_VISION = 2  # bit: the image term Δε_x is non-zero

STATUS_OK, STATUS_SINGULAR_J, STATUS_DEPTH, STATUS_SINGULAR_B, STATUS_TORQUE = 0, 1, 2, 3, 4

_INV_2SQRT2 = 0.5 / np.sqrt(2.0)  # as rfc.robot's regressor
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

# the int vector I of the step kernels: sizes, then offsets into S (state) and P (matrices), then indices
_I_N, _I_ND, _I_NK, _I_NZ, _I_NREG, _I_NE = 0, 1, 2, 3, 4, 5
_S_THD, _S_THK, _S_THZ, _S_CLOCK = 6, 7, 8, 9  # the "pre" record: the estimates and ϑ before a step
_S_DIAG, _S_R, _S_RATE, _S_FADE, _S_DISS, _S_PROJK, _S_PROJZ, _S_SHAT, _S_QRD, _S_TAU = range(10, 20)  # "post"
_S_ZETA, _S_MODD, _S_MODK, _S_MODZ, _S_XHAT, _S_RC = range(20, 26)  # "post" too: dead zone, x̂, box centre
_S_CONF, _S_VIS, _S_LOST = range(26, 29)  # "post" too (spec 9.1): confidence c after the step, v, time on x̂
_S_THKF, _S_THZF, _S_QRDD, _S_QRDP, _S_TAUA, _S_DTHK, _S_DTHZ, _S_XV, _S_ROT, _S_VA, _S_VB = range(29, 40)
_S_DFADE, _S_PSTEPS, _S_HAVEPREV, _S_DETPREV, _S_HAVEDET, _S_HAVEOBS = range(40, 46)
_S_CRATE, _S_VISU, _S_VISDOT, _S_VISACT, _S_RING, _S_RINGI, _S_XCORR = range(46, 53)  # spec 9.1, 9.2
_S_BHAT, _S_TFR = 53, 54  # the α–β observer: b̂ (the prediction's velocity error), time since the last fresh frame
_S_XINC, _S_XLEFT = 55, 56  # the frame's correction of x̂ spread over a frame period: per-step increment, steps left
_S_QD, _S_J6, _S_M, _S_WORK = range(57, 61)  # copies of this step's q̇, flange Jacobian, [x̂, ẋ]; work array
_P_LK, _P_LZ, _P_LD, _P_KS, _P_THK0F, _P_PLK, _P_PLZ, _P_PTHK0, _P_PTHZ0, _P_TAUMAX = range(61, 71)
_I_IDXK, _I_IDXZ, _I_IDXD = 71, 72, 73
_NI = 74


@njit(cache=True)
def control_core(P, N, nE, xv, qd, r, R, Jr, Jw, seen, x, xdot, thk, thz, thk0, idx_k, idx_z,
                 Lk, Lz, ar, qr_d, tau_a, dthk, dthz, diag, W, vis=1.0):
    """Everything of eq. (22)–(31) except the Y_d terms; returns a status code.

    ``xv`` (4,): for the paper's law [x_v(t), ẋ_v(t)]; for the clock
    [x_d − x_c, dx_d/dϑ]. ``ar`` is ᾱ_r, α_r times the fade factor. ``thk0`` is
    θ̂_k(0) embedded (the nominal Ĵ₀ for the projection's margin). ``vis``: the vision weight v ∈ [0, 1]
    of spec 9.1 (1 while the measurement is steady): α_x and the clock's rate in ẋ_a are scaled by it.

    ``W``: a work array of at least 26 + 12 n entries (the kernel allocates only for the
    adaptation's Y_k). Writes q̂˙_r into ``qr_d``, τ_a = −Bᵀ k_p u (without −K_s ŝ and Y_d θ̂_d) into
    ``tau_a``, θ̂˙_k, θ̂˙_z (base coordinates) into ``dthk``, ``dthz`` and the
    diagnostics (w, x_d, Ẑ, feedback mode, conditioning of Ĵ, Δε_x, Δε_r, x̂˙, det B,
    the clock rate g(x), P_C, ‖u‖², λ_min(sym(Ĵ Ĵ₀⁺))) into ``diag``.
    """
    n = qd.shape[0]
    kp = P[_KP]
    ax = P[_AX] * vis  # spec 9.1: the image terms fade with the vision weight v
    clock = P[_REF] == 0.0
    # Cartesian term, eq. (19)–(21)
    wo = 0  # the work array W (at least 26 + 12 n): no allocation on this path
    dEr = W[wo:wo + 3]
    wo += 3
    PC = cartesian_potential(r, P[_RC:_RC + 3], P[_HALF:_HALF + 3], P[_MASK:_MASK + 3], N, P[_PS:_PS + 3], dEr)
    diag[D_PC] = PC
    JrT_dEr = W[wo:wo + n]
    wo += n
    JrT_dEr[:] = 0.0
    for c in range(n):
        JrT_dEr[c] = Jr[0, c] * dEr[0] + Jr[1, c] * dEr[1] + Jr[2, c] * dEr[2]
    mode = 0.0
    if ar != 0.0 and (dEr[0] != 0.0 or dEr[1] != 0.0 or dEr[2] != 0.0):
        mode += MODE_CARTESIAN
    diag[D_DER] = dEr[0]
    diag[D_DER + 1] = dEr[1]
    diag[D_DER + 2] = dEr[2]
    if not seen:
        # out of view: only the Cartesian term acts
        u2 = 0.0
        for c in range(n):
            qr_d[c] = -ar * JrT_dEr[c]
            tau_a[c] = -kp * ar * JrT_dEr[c]
            u2 += (ar * JrT_dEr[c]) ** 2
        for c in range(dthk.shape[0]):
            dthk[c] = 0.0
        for c in range(dthz.shape[0]):
            dthz[c] = 0.0
        diag[D_W] = 0.0
        if clock:
            diag[D_XD] = P[_XC] + xv[0]
            diag[D_XD + 1] = P[_XC + 1] + xv[1]
        else:
            diag[D_XD] = P[_XC]
            diag[D_XD + 1] = P[_XC + 1]
        diag[D_ZHAT] = np.nan
        diag[D_MODE] = mode
        diag[D_COND] = np.nan
        diag[D_DEX] = 0.0
        diag[D_DEX + 1] = 0.0
        diag[D_XHATD] = np.nan
        diag[D_XHATD + 1] = np.nan
        diag[D_BMARGIN] = 1.0
        diag[D_G] = 0.0
        diag[D_U2] = u2
        diag[D_LMIN] = np.nan
        diag[D_PO] = 0.0
        return STATUS_OK

    # estimates Ĵ, Ẑ (22)
    J = W[wo:wo + 2 * n].reshape((2, n))
    wo += 2 * n
    jacobian_estimate(x, R, Jr, Jw, thk, J)
    phi = W[wo:wo + 13]
    wo += 13
    depth_features(r, R, phi)
    Zh = 0.0
    for c in range(13):
        Zh += phi[c] * thz[c]
    diag[D_ZHAT] = Zh
    if not Zh > 0.0:
        return STATUS_DEPTH
    # Ĵ⁺ = Ĵᵀ (Ĵ Ĵᵀ)⁻¹ and its conditioning
    g00, g01, g11 = gram2(J)
    det = g00 * g11 - g01 * g01
    tr = g00 + g11
    # ratio of the squared singular values of Ĵ, σ_min²/σ_max²
    disc = np.sqrt(max(0.0, 0.25 * (g00 - g11) ** 2 + g01 * g01))
    lmax = 0.5 * tr + disc
    cond = (det / lmax) / lmax if lmax > 0.0 else 0.0
    diag[D_COND] = cond
    if not cond > P[_JTOL]:
        return STATUS_SINGULAR_J
    i00 = g11 / det
    i01 = -g01 / det
    i11 = g00 / det
    Jp = W[wo:wo + 2 * n].reshape((n, 2))
    wo += 2 * n
    for c in range(n):
        Jp[c, 0] = J[0, c] * i00 + J[1, c] * i01
        Jp[c, 1] = J[0, c] * i01 + J[1, c] * i11
    # margin of the projection: λ_min of sym(Ĵ Ĵ₀⁺), Ĵ₀ the nominal estimate
    J0 = W[wo:wo + 2 * n].reshape((2, n))
    wo += 2 * n
    jacobian_estimate(x, R, Jr, Jw, thk0, J0)
    h00, h01, h11 = gram2(J0)
    hdet = h00 * h11 - h01 * h01
    if hdet > 0.0:
        # M = Ĵ Ĵ₀ᵀ (Ĵ₀ Ĵ₀ᵀ)⁻¹
        m00 = 0.0
        m01 = 0.0
        m10 = 0.0
        m11 = 0.0
        for c in range(n):
            m00 += J[0, c] * J0[0, c]
            m01 += J[0, c] * J0[1, c]
            m10 += J[1, c] * J0[0, c]
            m11 += J[1, c] * J0[1, c]
        a00 = (m00 * h11 - m01 * h01) / hdet
        a01 = (-m00 * h01 + m01 * h00) / hdet
        a10 = (m10 * h11 - m11 * h01) / hdet
        a11 = (-m10 * h01 + m11 * h00) / hdet
        sb = 0.5 * (a01 + a10)
        diag[D_LMIN] = 0.5 * (a00 + a11) - np.sqrt(0.25 * (a00 - a11) ** 2 + sb * sb)
    else:
        diag[D_LMIN] = np.nan
    # x̂˙ (22)
    xh0 = 0.0
    xh1 = 0.0
    for c in range(n):
        xh0 += J[0, c] * qd[c]
        xh1 += J[1, c] * qd[c]
    xh0 /= Zh
    xh1 /= Zh
    diag[D_XHATD] = xh0
    diag[D_XHATD + 1] = xh1
    # weight, clock rate and desired trajectory (23)
    cw = W[wo:wo + 2]
    wo += 2
    g = weight(x, P[_XE:_XE + 2], P[_A:_A + 2], nE, P[_KAPPA], P[_DELTA], cw)
    diag[D_G] = g
    xd = W[wo:wo + 2]
    wo += 2
    if clock:
        xd[0] = P[_XC] + xv[0]
        xd[1] = P[_XC + 1] + xv[1]
    else:
        xd[0] = P[_XC] + g * xv[0]
        xd[1] = P[_XC + 1] + g * xv[1]
        diag[D_W] = g
    diag[D_XD] = xd[0]
    diag[D_XD + 1] = xd[1]
    # image region error Δε_x (16)–(18)
    gT = W[wo:wo + 2]
    gE = W[wo + 2:wo + 4]
    wo += 4
    diag[D_PO] = (task_potential(x, xd, P[_XBP:_XBP + 2], P[_XBM:_XBM + 2], P[_KT], N, gT)
                  + external_potential(x, P[_XE:_XE + 2], P[_A:_A + 2], nE, P[_KAPPA], P[_KXE], N, gE))
    de0 = gT[0] + gE[0]
    de1 = gT[1] + gE[1]
    diag[D_DEX] = de0
    diag[D_DEX + 1] = de1
    if de0 != 0.0 or de1 != 0.0:
        mode += MODE_VISION
    diag[D_MODE] = mode
    # (24): S; clock: ẋ_a = S g dx_d/dϑ, B = I. Paper: ẋ_f = w S ẋ_v, A = S x_v cᵀ = a cᵀ
    S = W[wo:wo + 2]
    wo += 2
    task_ratio(x, xd, P[_XBP:_XBP + 2], P[_XBM:_XBM + 2], S)
    beta = W[wo:wo + n]
    gam = W[wo + n:wo + 2 * n]
    wo += 2 * n
    beta[:] = 0.0
    gam[:] = 0.0
    if clock:
        gv = g * vis  # the clock's rate ϑ̇ = v g(x) (spec 9.1)
        xf0 = S[0] * gv * xv[2]
        xf1 = S[1] * gv * xv[3]
        one_m = 1.0
    else:
        xf0 = g * S[0] * xv[2]
        xf1 = g * S[1] * xv[3]
        a0 = S[0] * xv[0]
        a1 = S[1] * xv[1]
        # B = I − β γᵀ, β = Ĵ⁺ a, γ = Ĵᵀ c  (Ẑ cancels for m = 1)
        gb = 0.0
        for c in range(n):
            beta[c] = Jp[c, 0] * a0 + Jp[c, 1] * a1
            gam[c] = J[0, c] * cw[0] + J[1, c] * cw[1]
            gb += gam[c] * beta[c]
        one_m = 1.0 - gb
    diag[D_BMARGIN] = one_m
    if not abs(one_m) > P[_BTOL]:
        return STATUS_SINGULAR_B
    # y = Ĵ⁺ Ẑ ẋ_f − α_x Ĵᵀ Ẑ⁻¹ Δε_x − ᾱ_r J_rᵀ Δε_r
    y = W[wo:wo + n]
    JT_dEx = W[wo + n:wo + 2 * n]
    wo += 2 * n
    for c in range(n):
        JT_dEx[c] = (J[0, c] * de0 + J[1, c] * de1) / Zh
        y[c] = Zh * (Jp[c, 0] * xf0 + Jp[c, 1] * xf1) - ax * JT_dEx[c] - ar * JrT_dEr[c]
    # q̂˙_r = B⁻¹ y = y + β (γᵀ y)/(1 − γᵀβ)   (β = γ = 0 for the clock)
    gy = 0.0
    for c in range(n):
        gy += gam[c] * y[c]
    gy /= one_m
    for c in range(n):
        qr_d[c] = y[c] + beta[c] * gy
    # τ_a = −Bᵀ k_p u, u = α_x Ĵᵀ Ẑ⁻¹ Δε_x + ᾱ_r J_rᵀ Δε_r;  Bᵀ u = u − γ (βᵀ u)
    bu = 0.0
    u = W[wo:wo + n]
    u2 = 0.0
    for c in range(n):
        u[c] = ax * JT_dEx[c] + ar * JrT_dEr[c]
        u2 += u[c] * u[c]
        bu += beta[c] * u[c]
    diag[D_U2] = u2
    for c in range(n):
        tau_a[c] = -kp * (u[c] - gam[c] * bu)
    # adaptation (30)–(31)
    G = np.empty((3, 4))
    tip_velocity_basis(R, Jr, Jw, qd, G)
    nk = idx_k.shape[0]
    Yk = np.empty((2, nk))
    kinematic_regressor(x, G, idx_k, Yk)
    e0 = kp * ax * de0 / Zh
    e1 = kp * ax * de1 / Zh
    ytk = np.empty(nk)
    for c in range(nk):
        ytk[c] = Yk[0, c] * e0 + Yk[1, c] * e1
    for c in range(nk):
        s = 0.0
        for d in range(nk):
            s += Lk[c, d] * ytk[d]
        dthk[c] = s
    nz = idx_z.shape[0]
    xe = xdot[0] * e0 + xdot[1] * e1  # Y_zᵀ v = φ (ẋᵀ v)
    for c in range(nz):
        s = 0.0
        for d in range(nz):
            s += Lz[c, d] * phi[idx_z[d]]
        dthz[c] = -s * xe
    return STATUS_OK


@njit(cache=True)
def trajectory_input(P, t, theta, conf, out):
    """The trajectory input of :func:`control_core` into ``out`` (4,); returns the weight w.

    Clock (spec 8.1, with the split of 9.1): the phase τ_v = max(0, ϑ − T_c) of the circle, the
    ramp w = σ(max(0, c − T_c)/T_w) from the vision confidence c (c = ϑ until c reaches its cap
    T_c + T_w, where w = 1; a loss lowers c, never ϑ),
    out = [w x_v(τ_v), σ′ x_v(τ_v)/T_w + w ẋ_v(τ_v)] = [x_d − x_c, dx_d/dϑ] for ċ = ϑ̇.
    Paper: out = [x_v(t), ẋ_v(t)] (the kernel applies w(x)); returns NaN.
    x_v is the circle of :class:`rfc.trajectory.CircleTrajectory` (P[_TR_*]).
    """
    rad = P[_TR_RADIUS]
    om = P[_TR_OMEGA]
    if P[_REF] != 0.0:
        a = om * t + P[_TR_PHASE]
        c = np.cos(a) * rad
        s = np.sin(a) * rad
        out[0] = c
        out[1] = s
        out[2] = -om * s
        out[3] = om * c
        return np.nan
    tc = conf - P[_TC]
    if tc <= 0.0:
        out[:] = 0.0
        return 0.0
    tv = max(0.0, theta - P[_TC])
    a = om * tv + P[_TR_PHASE]
    c = np.cos(a) * rad
    s = np.sin(a) * rad
    x2 = -om * s
    x3 = om * c
    w, dw = smoothstep5(tc / P[_TW])
    dw /= P[_TW]
    out[0] = w * c
    out[1] = w * s
    out[2] = dw * c + w * x2
    out[3] = dw * s + w * x3
    return w


@njit(cache=True)
def fade_pair(P, conf):
    """(1 − σ(c/T_c), d/dc of it) at the vision confidence c (spec 9.1; c = ϑ while the tip has been
    seen throughout); (1, 0) without a fade."""
    Tc = P[_TC]
    if Tc <= 0.0:
        return 1.0, 0.0
    sg, dsg = smoothstep5(conf / Tc)
    return 1.0 - sg, -dsg / Tc


@njit(cache=True)
def spread_correction(xo, inc, S, k_left):
    """One step of a frame's correction of x̂ (:func:`observe`): x̂ += inc while S[k_left] > 0 steps are left."""
    if S[k_left] > 0.0:
        xo[0] += inc[0]
        xo[1] += inc[1]
        S[k_left] -= 1.0


@njit(cache=True)
def observe(P, I, S, m, fresh, x):
    """x̂ into ``x`` (and S's x̂ record) from the camera's held sample ``m`` = [x_m, ẋ_m], the
    tip seen (docs/theory.md, "Noise"): ``"hold"`` (P[_OBS_PREDICT] = 0) x̂ = x_m;
    ``"predict"`` between frames x̂ ← x̂ + dt x̂˙ (the last step's (22)) and at a ``fresh``
    frame x̂ ← K x_m + (1 − K) x̂; the first frame after the tip was unseen is taken as it is.

    Latency (spec 9.2, ``controller.latency_s`` = d declared, P[_LAT_N] = d/dt steps): x_m is the
    image of t − d, so at a fresh frame x_m is first moved forward (the ring buffer S[_S_RING] of dt x̂˙
    over the last d/dt steps, filled by :func:`control_step_pre`):
    x(t) ≈ x(t − d) + Σ dt Ẑ⁻¹Ĵq̇ + β d (ẋ_m(t − d) − Ẑ⁻¹Ĵq̇(t − d)), β = ``latency_velocity_weight``.
    β = 0 is spec 9.2 as written (its error: that of Ẑ⁻¹Ĵ times the whole motion over d); β = 1 lets
    the frame's measured velocity carry the motion and the estimate only its change (the error of
    Ẑ⁻¹Ĵ times the change), but closes a loop through the delayed velocity that went unstable at
    50 ms on the paper run; docs/reliability.md has the numbers."""
    xo = S[I[_S_XHAT]:I[_S_XHAT] + 2]
    nl = int(P[_LAT_N])
    xc = S[I[_S_XCORR]:I[_S_XCORR] + 2]
    if nl > 0 and fresh:
        ring = S[I[_S_RING]:I[_S_RING] + 2 * nl]
        c0 = 0.0
        c1 = 0.0
        for j in range(nl):
            c0 += ring[2 * j]
            c1 += ring[2 * j + 1]
        # the frame's own ẋ_m carries the motion of the delay; the observer adds only how q̇ changed since,
        # so the error of Ẑ⁻¹Ĵ multiplies the change of the motion, not the whole motion
        io = 2 * int(S[I[_S_RINGI]])  # the oldest entry: dt x̂˙ at the frame's time
        o0, o1 = ring[io], ring[io + 1]
        b = P[_LAT_VEL]
        xc[0] = c0 + b * nl * (P[_DT] * m[2] - o0)
        xc[1] = c1 + b * nl * (P[_DT] * m[3] - o1)
    m0 = m[0] + xc[0]
    m1 = m[1] + xc[1]
    bh = S[I[_S_BHAT]:I[_S_BHAT] + 2]
    if P[_OBS_PREDICT] != 0.0 and S[I[_S_HAVEOBS]] != 0.0:
        o = I[_S_DIAG] + D_XHATD
        d0, d1 = S[o], S[o + 1]
        if np.isfinite(d0) and np.isfinite(d1):
            xo[0] += P[_DT] * (d0 + bh[0])
            xo[1] += P[_DT] * (d1 + bh[1])
        S[I[_S_TFR]] += P[_DT]
        inc = S[I[_S_XINC]:I[_S_XINC] + 2]
        if fresh:
            K = P[_OBS_K]
            r0 = m0 - xo[0]
            r1 = m1 - xo[1]
            alpha_beta_update(bh, r0, r1, P[_OBS_B], S[I[_S_TFR]])
            S[I[_S_TFR]] = 0.0
            # the correction K r, plus what is left of the last frame's, spread over n_f steps (a frame period)
            left = S[I[_S_XLEFT]]
            nf = max(1.0, P[_OBS_NF])
            inc[0] = (K * r0 + left * inc[0]) / nf
            inc[1] = (K * r1 + left * inc[1]) / nf
            S[I[_S_XLEFT]] = nf
        spread_correction(xo, inc, S, I[_S_XLEFT])
    else:
        xo[0] = m0
        xo[1] = m1
        bh[0] = 0.0
        bh[1] = 0.0
        S[I[_S_TFR]] = 0.0
        S[I[_S_XINC]:I[_S_XINC] + 2] = 0.0
        S[I[_S_XLEFT]] = 0.0
    S[I[_S_HAVEOBS]] = 1.0
    x[0] = xo[0]
    x[1] = xo[1]


@njit(cache=True)
def control_step_pre(P, I, S, t, qd, J6, H, m, seen, main):
    """The first half of a control step, up to the Slotine–Li regressor: returns a status code.

    The controller's state lives in ``S`` (offsets in ``I``; :class:`RegionalController`
    names its parts). ``J6``, ``H``: the flange Jacobian and pose at q
    (:meth:`rfc.robot.RobotModel.flange_jacobian`); ``m`` = [x, ẋ] the measurement (ignored
    when not ``seen``). q̇, J and m are copied into S for :func:`control_step_post`. In order:
    (``main``) the latency ring buffer and x̂: :func:`observe` on a measurement; on a loss
    (spec 9.1) the observer's prediction x̂ ← x̂ + dt Ẑ⁻¹Ĵq̇ while the vision weight v > 0 (it
    holds for ``hold_s`` = t_h after the last frame, then falls to 0 over another t_h, and rises
    back over t_h on a measurement); the trajectory input at (ϑ, c) and the fade at c,
    :func:`control_core` with ᾱ_r = α_r (1 − σ(c/T_c)) and the image terms scaled by v (the
    Cartesian term alone once v = 0). With ``main`` (not for the perturbed evaluations of the
    "exact" q̂¨_r) also: the paper law's det B sign check, the rates ϑ̇ = v g(x̂), ċ = v g(x̂)
    (ϑ̇ = 0, ċ = −1 with v = 0: only rates change on a loss, never ϑ or c), the filtered
    q̂¨_r and the two regressor velocities (q̇ + q̂˙_r)/(2√2), (q̇ − q̂˙_r)/2.
    """
    n = I[_I_N]
    nk = I[_I_NK]
    nz = I[_I_NZ]
    clock_law = P[_REF] == 0.0
    ck = I[_S_CLOCK]
    cf = I[_S_CONF]
    theta = S[ck]
    conf = S[cf]
    o = I[_S_QD]
    S[o:o + n] = qd
    qd = S[o:o + n]
    o = I[_S_J6]
    J = S[o:o + 6 * n].reshape((6, n))
    J[:, :] = J6
    o = I[_S_M]
    S[o:o + 4] = m
    x = S[o:o + 2]
    xdot = S[o + 2:o + 4]
    if main:
        S[I[_S_RC]:I[_S_RC] + 3] = P[_RC:_RC + 3]  # the box centre this step uses (the seek moves it after)
        dt = P[_DT]
        o = I[_S_DIAG] + D_XHATD
        d0, d1 = S[o], S[o + 1]  # x̂˙ of the last step (NaN when it used no image)
        if not (np.isfinite(d0) and np.isfinite(d1)):
            d0 = 0.0
            d1 = 0.0
        nl = int(P[_LAT_N])
        if nl > 0:  # spec 9.2: the last d/dt steps of dt x̂˙
            ri = int(S[I[_S_RINGI]])
            o = I[_S_RING] + 2 * ri
            S[o] = dt * d0
            S[o + 1] = dt * d1
            S[I[_S_RINGI]] = (ri + 1) % nl
        u = S[I[_S_VISU]]
        th = P[_HOLD]
        du = 0.0
        if seen:
            S[I[_S_LOST]] = 0.0
            observe(P, I, S, m, seen == 2, x)
            act = 1.0
            if u < 1.0:
                du = 1.0 / P[_TUP]
                u = min(1.0, u + dt * du)
        elif S[I[_S_HAVEOBS]] != 0.0 and u > 0.0 and th > 0.0:
            # a loss (spec 9.1): predict x̂ with the observer, hold v for t_h, then fade it over t_h
            S[I[_S_LOST]] += dt
            xo = S[I[_S_XHAT]:I[_S_XHAT] + 2]
            bh = S[I[_S_BHAT]:I[_S_BHAT] + 2]  # the α–β observer's velocity correction (0 without one)
            S[I[_S_TFR]] += dt
            xo[0] += dt * (d0 + bh[0])
            xo[1] += dt * (d1 + bh[1])
            spread_correction(xo, S[I[_S_XINC]:I[_S_XINC] + 2], S, I[_S_XLEFT])  # the last frame's, to its end
            x[0] = xo[0]
            x[1] = xo[1]
            xdot[0] = d0 + bh[0]
            xdot[1] = d1 + bh[1]
            act = 1.0
            if S[I[_S_LOST]] > th + 0.5 * dt:
                du = -1.0 / th
                u = max(0.0, u + dt * du)
                if u <= 0.0:
                    act = 0.0
        else:
            act = 0.0
        if act == 0.0:
            S[I[_S_HAVEOBS]] = 0.0
            S[I[_S_LOST]] = 0.0
        S[I[_S_VISU]] = u
        vis, dvis = smoothstep5(u)
        S[I[_S_VIS]] = vis
        S[I[_S_VISDOT]] = dvis * du
        S[I[_S_VISACT]] = act
    act_seen = S[I[_S_VISACT]] != 0.0
    vis = S[I[_S_VIS]]
    xv = S[I[_S_XV]:I[_S_XV] + 4]
    w = trajectory_input(P, t, theta, conf, xv)
    fade, dfade = fade_pair(P, conf)
    o = I[_S_R]
    r = S[o:o + 3]
    o = I[_S_ROT]
    R = S[o:o + 9].reshape((3, 3))
    for i in range(3):
        r[i] = H[i, 3]
        for j in range(3):
            R[i, j] = H[i, j]
    diag = S[I[_S_DIAG]:I[_S_DIAG] + N_DIAG]
    qr_d = S[I[_S_QRD]:I[_S_QRD] + n]
    o = I[_P_LK]
    Lk = P[o:o + nk * nk].reshape((nk, nk))
    o = I[_P_LZ]
    Lz = P[o:o + nz * nz].reshape((nz, nz))
    idx_k = I[I[_I_IDXK]:I[_I_IDXK] + nk]
    idx_z = I[I[_I_IDXZ]:I[_I_IDXZ] + nz]
    status = control_core(P, I[_I_NREG], I[_I_NE], xv, qd, r, R, J[:3], J[3:], act_seen, x, xdot,
                          S[I[_S_THKF]:I[_S_THKF] + 36], S[I[_S_THZF]:I[_S_THZF] + 13],
                          P[I[_P_THK0F]:I[_P_THK0F] + 36], idx_k, idx_z, Lk, Lz, P[_AR] * fade, qr_d,
                          S[I[_S_TAUA]:I[_S_TAUA] + n], S[I[_S_DTHK]:I[_S_DTHK] + nk],
                          S[I[_S_DTHZ]:I[_S_DTHZ] + nz], diag, S[I[_S_WORK]:I[_S_WORK] + 26 + 12 * n], vis)
    if clock_law:
        diag[D_W] = w
    if not main:
        return status
    if status == STATUS_OK and seen and not clock_law:
        det = diag[D_BMARGIN]
        if S[I[_S_HAVEDET]] != 0.0 and det * S[I[_S_DETPREV]] < 0.0:  # det B crossed zero
            status = STATUS_SINGULAR_B
        S[I[_S_DETPREV]] = det
        S[I[_S_HAVEDET]] = 1.0
    elif not seen:
        S[I[_S_HAVEDET]] = 0.0
    if status != STATUS_OK:
        return status
    # ζ of the dead zone (rfc.adaptation.DeadZone.factor) at x̂ and this step's x_d
    zeta = 1.0
    e0 = P[_DZ_E0]
    if seen and e0 > 0.0:
        zeta = smoothstep5((np.hypot(x[0] - diag[D_XD], x[1] - diag[D_XD + 1]) - e0) / e0)[0]
    S[I[_S_ZETA]] = zeta
    # the rates at this step (spec 9.1): ϑ̇ = ċ = v g(x̂) while the image terms act; without them
    # ϑ̇ = 0 and ċ = −1 (floored at 0): x_d returns to x_c within T_w, then the Cartesian pull within T_c
    if act_seen:
        rate = vis * diag[D_G]
        crate = rate if S[cf] < P[_TC] + P[_TW] else 0.0
    else:
        rate = 0.0
        crate = -1.0 if S[cf] > 0.0 else 0.0
    S[I[_S_RATE]] = rate
    S[I[_S_CRATE]] = crate
    S[I[_S_FADE]] = fade
    S[I[_S_DFADE]] = dfade
    if P[_FILTERED] != 0.0:
        qr_dd = S[I[_S_QRDD]:I[_S_QRDD] + n]
        prev = S[I[_S_QRDP]:I[_S_QRDP] + n]
        if S[I[_S_HAVEPREV]] == 0.0:
            prev[:] = qr_d
            S[I[_S_HAVEPREV]] = 1.0
        else:
            dt = P[_DT]
            k = dt / (P[_QRF] + dt)
            for c in range(n):
                qr_dd[c] += k * ((qr_d[c] - prev[c]) / dt - qr_dd[c])
                prev[c] = qr_d[c]
    va = S[I[_S_VA]:I[_S_VA] + n]
    vb = S[I[_S_VB]:I[_S_VB] + n]
    for c in range(n):
        va[c] = (qd[c] + qr_d[c]) * _INV_2SQRT2
        vb[c] = (qd[c] - qr_d[c]) * 0.5
    return STATUS_OK


@njit(cache=True)
def integrate_estimates(P, I, S, Yd, s, seen, W):
    """The explicit-Euler update of θ̂ over the control period: (29) for θ̂_d and, in view,
    (30)–(31) for θ̂_k, θ̂_z (their rates from :func:`control_core`), scaled by the dead zone's ζ
    ((29) only, or all three; the corrections into mod_d, mod_k, mod_z), each followed by the
    projection of :mod:`rfc.adaptation` (its corrections into proj_k, proj_z). ``W``: work
    (at least nd + 13 + 2 nz)."""
    n = I[_I_N]
    nd = I[_I_ND]
    nk = I[_I_NK]
    nz = I[_I_NZ]
    dt = P[_DT]
    theta_d = S[I[_S_THD]:I[_S_THD] + nd]
    o = I[_P_LD]
    Ld = P[o:o + nd * nd].reshape((nd, nd))
    ys = W[:nd]
    ys[:] = 0.0
    for j in range(nd):
        for i in range(n):
            ys[j] += Yd[i, j] * s[i]
    zeta = S[I[_S_ZETA]]  # the dead zone's ζ (1 without one and out of view)
    mod_d = S[I[_S_MODD]:I[_S_MODD] + nd]
    for c in range(nd):
        acc = 0.0
        for j in range(nd):
            acc += Ld[c, j] * ys[j]
        step = -dt * acc
        theta_d[c] += zeta * step
        mod_d[c] = (zeta - 1.0) * step  # the dead zone's correction of the Euler step, for the energy oracle
    proj_k = S[I[_S_PROJK]:I[_S_PROJK] + nk]
    proj_z = S[I[_S_PROJZ]:I[_S_PROJZ] + nz]
    mod_k = S[I[_S_MODK]:I[_S_MODK] + nk]
    mod_z = S[I[_S_MODZ]:I[_S_MODZ] + nz]
    if not seen:
        proj_k[:] = 0.0
        proj_z[:] = 0.0
        mod_k[:] = 0.0
        mod_z[:] = 0.0
        return
    theta_k = S[I[_S_THK]:I[_S_THK] + nk]
    theta_z = S[I[_S_THZ]:I[_S_THZ] + nz]
    dthk = S[I[_S_DTHK]:I[_S_DTHK] + nk]
    dthz = S[I[_S_DTHZ]:I[_S_DTHZ] + nz]
    zk = zeta if P[_DZ_ALL] != 0.0 else 1.0
    idx_k = I[I[_I_IDXK]:I[_I_IDXK] + nk]
    if P[_RATE_K] > 0.0:  # the rate bound of (30)–(31) (rfc.adaptation._rate_factor), θ̂_k(0) from the embedded one
        th0 = W[nd:nd + nk]
        thk0f = P[I[_P_THK0F]:I[_P_THK0F] + 36]
        for c in range(nk):
            th0[c] = thk0f[idx_k[c]]
        zk *= _rate_factor(dthk, th0, P[_RATE_K])
    for c in range(nk):
        step = dt * dthk[c]
        theta_k[c] += zk * step
        mod_k[c] = (zk - 1.0) * step
    for c in range(nz):
        step = dt * dthz[c]
        theta_z[c] += zk * step
        mod_z[c] = (zk - 1.0) * step
    idx_z = I[I[_I_IDXZ]:I[_I_IDXZ] + nz]
    if P[_PR_ON] != 0.0:
        proj_k[:] = theta_k
        proj_z[:] = theta_z
        moved = False
        o = I[_S_R]
        r = S[o:o + 3]
        o = I[_S_ROT]
        R = S[o:o + 9].reshape((3, 3))
        if P[_PR_Z] != 0.0:
            o = I[_P_PLZ]
            moved = _project_depth(theta_z, r, R, idx_z, P[I[_P_PTHZ0]:I[_P_PTHZ0] + nz],
                                   P[o:o + nz * nz].reshape((nz, nz)), P[_PR_FLOOR], W[nd:])
        eps = P[_PR_EPS]
        if P[_PR_K] != 0.0 and not S[I[_S_DIAG] + D_LMIN] > 2.0 * eps:
            A = np.empty((nk, 2, n))
            o = I[_S_J6]
            J = S[o:o + 6 * n].reshape((6, n))
            _jacobian_basis(S[I[_S_M]:I[_S_M] + 2], R, J[:3], J[3:], idx_k, np.empty((3, 4)), np.empty((2, nk)), A)
            o = I[_P_PLK]
            if _project_jacobian(theta_k, P[I[_P_PTHK0]:I[_P_PTHK0] + nk], A, P[o:o + nk * nk].reshape((nk, nk)),
                                 eps, int(P[_PR_IT])):
                moved = True
        for c in range(nk):
            proj_k[c] = theta_k[c] - proj_k[c]
        for c in range(nz):
            proj_z[c] = theta_z[c] - proj_z[c]
        if moved:
            S[I[_S_PSTEPS]] += 1.0
    thkf = S[I[_S_THKF]:I[_S_THKF] + 36]
    thzf = S[I[_S_THZF]:I[_S_THZF] + 13]
    for c in range(nk):
        thkf[idx_k[c]] = theta_k[c]
    for c in range(nz):
        thzf[idx_z[c]] = theta_z[c]


@njit(cache=True)
def control_step_post(P, I, S, Y1, Y2, seen):
    """The second half of a control step, after the regressor calls R₁, R₂
    (:meth:`rfc.robot.RobotModel.torque_regressors`): Y_d = 2 R₁ − R₂ on the base columns,
    ŝ = q̇ − q̂˙_r, τ of (28), the dissipation D, then :func:`integrate_estimates`, the
    clock ϑ ← ϑ + dt ϑ̇ and the confidence c ← min(T_c + T_w, max(0, c + dt ċ)) (spec 9.1).

    Returns a status: STATUS_TORQUE (nothing integrated) when τ is not finite or some |τ_i|
    exceeds ``sim.torque_limit_factor`` × the URDF's effort limit (P[_TAUF] > 0)."""
    n = I[_I_N]
    nd = I[_I_ND]
    idx_d = I[I[_I_IDXD]:I[_I_IDXD] + nd]
    ow = I[_S_WORK]
    Yd = S[ow:ow + n * nd].reshape((n, nd))
    qd = S[I[_S_QD]:I[_S_QD] + n]
    for i in range(n):
        for j in range(nd):
            Yd[i, j] = 2.0 * Y1[i, idx_d[j]] - Y2[i, idx_d[j]]
    qr_d = S[I[_S_QRD]:I[_S_QRD] + n]
    s = S[I[_S_SHAT]:I[_S_SHAT] + n]
    for c in range(n):
        s[c] = qd[c] - qr_d[c]
    o = I[_P_KS]
    Ks = P[o:o + n * n].reshape((n, n))
    theta_d = S[I[_S_THD]:I[_S_THD] + nd]
    tau_a = S[I[_S_TAUA]:I[_S_TAUA] + n]
    tau = S[I[_S_TAU]:I[_S_TAU] + n]
    sKs = 0.0
    for c in range(n):
        ks = 0.0
        for j in range(n):
            ks += Ks[c, j] * s[j]
        yt = 0.0
        for j in range(nd):
            yt += Yd[c, j] * theta_d[j]
        tau[c] = tau_a[c] - ks + yt
        if not (abs(tau[c]) <= P[_TAUF] * P[I[_P_TAUMAX] + c]) and (P[_TAUF] > 0.0 or not np.isfinite(tau[c])):
            return STATUS_TORQUE
        sK = 0.0
        for j in range(n):
            sK += s[j] * Ks[j, c]
        sKs += sK * s[c]
    diag = S[I[_S_DIAG]:I[_S_DIAG] + N_DIAG]
    rate = S[I[_S_RATE]]
    kp = P[_KP]
    crate = S[I[_S_CRATE]]
    D = sKs + kp * diag[D_U2] - kp * P[_AR] * S[I[_S_DFADE]] * crate * diag[D_PC]
    vd = S[I[_S_VISDOT]]
    if vd != 0.0:  # spec 9.1: V holds v k_p α_x P_O, so a changing v moves it by v̇ k_p α_x P_O(x̂)
        D -= kp * P[_AX] * vd * diag[D_PO]
    S[I[_S_DISS]] = D
    integrate_estimates(P, I, S, Yd, s, seen, S[ow + n * nd:ow + n * nd + nd + 13 + 2 * I[_I_NZ]])
    ck = I[_S_CLOCK]
    S[ck] = max(0.0, S[ck] + P[_DT] * rate)
    cf = I[_S_CONF]
    c = S[cf] + P[_DT] * crate
    cap = P[_TC] + P[_TW]
    S[cf] = cap if c > cap else (0.0 if c < 0.0 else c)
    return STATUS_OK


#: "auto" hold time t_h of spec 9.1: at least this long (s) ...
HOLD_MIN_S = 0.05
#: ... and at least this many frame periods of the camera.
HOLD_FRAMES = 3


def spread_steps(spread_s: float, rate_hz: float, dt: float, observer_gain: float = 0.5) -> int:
    """n_f of :class:`RegionalController` (``spread_steps``) for ``controller.spread_s``: the control steps over which a
    frame's correction of x̂ enters it, round(min(spread_s, one frame period 1 / rate_hz) / dt), at least 1; 1 (at
    once) for an observer gain K = 1 (no declared noise: x̂ is each frame as it is, as ``observer_gain`` says).

    Why (issue #16, the fault set): a frame's correction K r added at once steps x̂, hence q̂˙_r(x̂) and ŝ, and
    −K_s ŝ turns the step into a torque spike (1.35 × the effort limit on draw 12, 40 ms of lost frames then a
    0.23 V correction with Ĵ near rank loss). Spread over 10 ms it was 1.01 ×; over the whole frame period (21 ms at
    49 Hz) the added delay made that draw's loop oscillate (stalled at 0.054 V, 2.0 ×)."""
    if not (math.isfinite(spread_s) and spread_s >= 0):
        raise ConfigError("controller.spread_s", spread_s, "a finite number >= 0 (s)")
    if observer_gain >= 1.0:
        return 1
    return max(1, int(round(min(float(spread_s), 1.0 / float(rate_hz)) / float(dt))))


def auto_hold_s(rate_hz: float) -> float:
    """``controller.hold_s = "auto"``: t_h = max(:data:`HOLD_MIN_S`, :data:`HOLD_FRAMES` / rate) (s), from
    the declared camera rate alone. 50 ms bridges a burst of lost frames at any camera rate while the
    observer's prediction drifts by about |Ẑ⁻¹Ĵ − Z⁻¹J| |q̇| t_h (≈ 1e-3 V on the paper run with 20 %
    Jacobian error); three periods keep a slow camera (30 Hz: 0.1 s) from fading out between frames
    of a burst."""
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError("camera.sensor.rate_hz", rate_hz, "a finite number > 0 (Hz)")
    return max(HOLD_MIN_S, HOLD_FRAMES / float(rate_hz))


#: "auto" β of the latency prediction: 1 up to this declared latency (s), then falling as its square.
LATENCY_FULL_VELOCITY_S = 0.03


def auto_latency_weight(latency_s: float) -> float:
    """``controller.latency_velocity_weight = "auto"``: β = min(1, (:data:`LATENCY_FULL_VELOCITY_S` / d)²)
    from the declared latency d alone. Measured on the paper run (docs/reliability.md): β = 1 tracks at
    10 and 30 ms (6.6e-4 V, as without latency) and stops on the torque limit at 50 ms; β = 0.5 tracks at
    50 ms and stops at 100 ms; β = 0 tracks at 100 ms but leaves 2.3× the no-latency error at 30 ms.
    The loop through the delayed velocity grows as β d², hence the square."""
    if not (np.isfinite(latency_s) and latency_s >= 0):
        raise ConfigError("controller.latency_s", latency_s, "a finite number >= 0 (s)")
    return 1.0 if latency_s <= LATENCY_FULL_VELOCITY_S else (LATENCY_FULL_VELOCITY_S / latency_s) ** 2


def _spd(key: str, value, n: int, allow_zero: bool = False) -> np.ndarray:
    """A scalar (times I), a list of n diagonal entries, or an n×n SPD matrix.

    With ``allow_zero`` a zero (scalar, list or matrix) is accepted: that
    adaptation is switched off (the paper's comparisons; the proof then fails).
    """
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = float(arr) * np.eye(n)
    elif arr.ndim == 1 and arr.size == n:
        arr = np.diag(arr)
    if arr.shape != (n, n) or not np.all(np.isfinite(arr)):
        raise ConfigError(key, np.asarray(value).tolist(), f"a number, {n} numbers or a {n}×{n} matrix")
    if allow_zero and not arr.any():
        return arr
    if not np.allclose(arr, arr.T) or np.linalg.eigvalsh(0.5 * (arr + arr.T)).min() <= 0:
        raise ConfigError(key, arr.tolist(), "a symmetric positive definite matrix (all entries > 0 if diagonal)")
    return arr


@dataclass
class Gains:
    """Gains of eq. (25)–(31): scalars > 0; K_s, L_d, L_k, L_z each a scalar (× I),
    a diagonal (list) or a full SPD matrix, sized when bound to a controller."""

    k_p: float = 1.0
    alpha_x: float = 1.0
    alpha_r: float = 3e-7
    K_s: object = 5.0
    L_d: object = 1e-3
    L_k: object = 1e-3
    L_z: object = 1e-3

    def __post_init__(self):
        for key in ("k_p", "alpha_x", "alpha_r"):
            v = getattr(self, key)
            if isinstance(v, bool) or not np.isfinite(float(v)) or float(v) < 0:
                raise ConfigError(f"gains.{key}", v, "a finite number >= 0")
        if self.k_p <= 0:
            raise ConfigError("gains.k_p", self.k_p, "a finite number > 0")


class RegionalController:
    """The adaptive regional controller (eq. 22–31) for one image feature.

    Args:
        robot: the known model up to the flange (:class:`rfc.robot.RobotModel`).
        kin: its :class:`rfc.regressors.KinematicRegressors`.
        regions: :class:`rfc.regions.ImageRegions` (image units).
        box: :class:`rfc.regions.CartesianBox` of the flange (m).
        trajectory: desired image trajectory (:class:`rfc.trajectory.CircleTrajectory`).
        gains: :class:`Gains` (K_s, L_d, L_k, L_z may be passed already as matrices).
        theta_d0: θ̂_d(0) in the base coordinates of ``base_d`` (nominal inertias).
        theta_k0, theta_z0: θ̂_k(0), θ̂_z(0) in base coordinates (nominal camera and tool).
        base_d: the dynamic base reduction (:class:`rfc.base_params.BaseReduction`).
        dt: control period (s); the estimates and the clock are integrated with it (explicit Euler).
        qr_dd: ``"filtered"`` or ``"exact"`` (see the module docstring).
        qr_dd_filter_s: time constant of the ``"filtered"`` derivative (s).
        jacobian_tol: smallest σ_min²/σ_max² of Ĵ accepted before
            :class:`SingularJacobianError` (precondition P4).
        b_margin_tol: smallest |det B| accepted by the paper's law before
            :class:`SingularJacobianError`: B⁻¹ amplifies q̂˙_r by about its inverse.
        reference: ``"clock"`` (default) or ``"paper"`` (module docstring).
        T_w: the clock's ramp time (s): x_d leaves x_c as σ(τ_v/T_w).
        fade_s: T_c (s of clock time) of the Cartesian fade; 0 switches the fade off.
        projection: an :class:`rfc.adaptation.Projection`, or ``None`` for none.
        dead_zone: an :class:`rfc.adaptation.DeadZone` scaling (29) (``laws="all"``: (29)–(31)) by ζ, or
            ``None`` for none (ζ ≡ 1).
        between_frames: ``"predict"`` (default) or ``"hold"``: what x̂ is between two
            camera frames (see :meth:`observe`).
        observer_gain: K ∈ (0, 1], the weight of a new frame in x̂ (1: take it as it is).
        hold_s: t_h of spec 9.1 (s, ≥ 0): after the last measurement the image terms act on the
            observer's prediction x̂ for t_h at full weight, then their weight v falls to 0 over
            another t_h (and rises back over t_h on a measurement); 0 turns the hold off (v ≡ 1: a
            lost measurement drops the image terms at once, as before issue #16).
        reentry_s: after a loss that faded the image terms (v < 1), the time over which v rises back
            to 1 on the measurement (s, > 0). The error found at re-entry is the loss's (x_d went back
            toward x_c, the tip did not): 0.05 s re-engaged the image term on a 0.3 V error within the
            inner loop's time constant and oscillated to 5.6× the effort limit after a 1 s occlusion
            of the paper run; 0.3 s and 1 s both recover (docs/reliability.md).
        latency_s: the declared delivery latency d of the measurements (s, ≥ 0; spec 9.2): a fresh
            frame is moved forward by Σ dt x̂˙ over the last d/dt steps. A nominal value, never the
            sensor's true latency.
        latency_velocity_weight: β ∈ [0, 1] of :func:`observe`'s latency prediction (0: spec 9.2 as written).
        observer_velocity_gain: β ∈ [0, 1] of the α–β observer (α = ``observer_gain``): at a fresh frame the
            prediction's velocity error b̂ (added to Ẑ⁻¹Ĵq̇ between frames and through a loss) moves by β r / Δt,
            r the frame's residual, Δt the time since the last fresh frame (:func:`rfc.adaptation.alpha_beta_update`);
            0: the position-only observer.
        spread_steps: n_f ≥ 1: a fresh frame's correction K r of x̂ is added in n_f equal parts over the next n_f
            control steps (the setup: a frame period, round(1 / (rate dt))), so x̂ and q̂˙_r(x̂) move continuously
            instead of stepping at each frame; the observer's recursion at the frames is the same. 1: at once.
        rate_limit: r̄ ≥ 0 (1/s): the steps of (30)–(31) are scaled by ρ = min(1, r̄ / max_i |θ̂˙_k,i| / s_i)
            (:func:`rfc.adaptation._rate_factor`), so θ̂_k moves by at most r̄ dt s_i per step; 0: no bound.
        torque_limit_factor: F > 0: a step whose torque is not finite or exceeds F × ``effort``
            raises :class:`rfc.errors.TorqueLimitError` (nothing is integrated); 0: only a
            non-finite torque raises.
        effort: the known arm's effort limits (N·m, n); default the URDF's (``robot.effort_limit``).
    """

    def __init__(self, robot, kin, regions, box, trajectory, gains: Gains, theta_d0, theta_k0, theta_z0,
                 base_d, dt: float = 1e-3, qr_dd: str = "filtered", qr_dd_filter_s: float = 0.02,
                 jacobian_tol: float = 1e-8, b_margin_tol: float = 0.01, reference: str = "clock",
                 T_w: float = 2.0, fade_s: float = 0.0, projection=None, dead_zone=None,
                 between_frames: str = "predict", observer_gain: float = 1.0, hold_s: float = 0.0,
                 latency_s: float = 0.0, torque_limit_factor: float = 0.0, effort=None, reentry_s: float = 1.0,
                 latency_velocity_weight: float = 1.0, rate_limit: float = 0.0,
                 observer_velocity_gain: float = 0.0, spread_steps: int = 1):
        if qr_dd not in ("filtered", "exact"):
            raise ConfigError("sim.qr_dd", qr_dd, "'filtered' or 'exact'")
        if not dt > 0:
            raise ConfigError("sim.dt", dt, "a number > 0 (s)")
        if not qr_dd_filter_s > 0:
            raise ConfigError("sim.qr_dd_filter_s", qr_dd_filter_s, "a number > 0 (s)")
        if reference not in REFERENCES:
            raise ConfigError("controller.reference", reference, "one of " + ", ".join(map(repr, REFERENCES)))
        if not (np.isfinite(T_w) and T_w > 0):
            raise ConfigError("controller.T_w", T_w, "a finite number > 0 (s)")
        if not (np.isfinite(fade_s) and fade_s >= 0):
            raise ConfigError("cartesian.fade_s", fade_s, "a finite number >= 0 (s; 0 = no fade)")
        self.robot, self.kin, self.regions, self.box, self.trajectory = robot, kin, regions, box, trajectory
        self.gains = gains
        n = robot.nv
        self.n = n
        self.dt = float(dt)
        self.qr_dd_mode = qr_dd
        self.qr_dd_filter_s = float(qr_dd_filter_s)
        self.reference = reference
        self.clock_law = reference == "clock"
        self.T_w = float(T_w)
        self.T_c = float(fade_s)
        self.base_d = base_d
        self.idx_d = base_d.independent
        self.K_s = _spd("gains.K_s", gains.K_s, n)
        self.L_d = _spd("gains.L_d", gains.L_d, base_d.n_base, allow_zero=True)
        self.L_k = _spd("gains.L_k", gains.L_k, kin.n_k, allow_zero=True)
        self.L_z = _spd("gains.L_z", gains.L_z, kin.n_z, allow_zero=True)
        self.seek = None  # an rfc.seek.Seek, or None: the box stays where it was designed
        if between_frames not in BETWEEN_FRAMES:
            raise ConfigError("controller.between_frames", between_frames,
                              "one of " + ", ".join(map(repr, BETWEEN_FRAMES)))
        if not (np.isfinite(observer_gain) and 0.0 < observer_gain <= 1.0):
            raise ConfigError("controller.observer_gain", observer_gain, "a number in (0, 1]")
        self.predict = between_frames == "predict"
        self.observer_gain = float(observer_gain)
        if not (np.isfinite(hold_s) and hold_s >= 0):
            raise ConfigError("controller.hold_s", hold_s, "a finite number >= 0 (s), or \"auto\"")
        if not (np.isfinite(latency_s) and latency_s >= 0):
            raise ConfigError("controller.latency_s", latency_s, "a finite number >= 0 (s)")
        if not (np.isfinite(torque_limit_factor) and torque_limit_factor >= 0):
            raise ConfigError("sim.torque_limit_factor", torque_limit_factor, "a finite number >= 0 (0: off)")
        if not (np.isfinite(reentry_s) and reentry_s > 0):
            raise ConfigError("controller.reentry_s", reentry_s, "a finite number > 0 (s)")
        if not (np.isfinite(latency_velocity_weight) and 0.0 <= latency_velocity_weight <= 1.0):
            raise ConfigError("controller.latency_velocity_weight", latency_velocity_weight, "a number in [0, 1]")
        self.latency_velocity_weight = float(latency_velocity_weight)
        if not (np.isfinite(rate_limit) and rate_limit >= 0):
            raise ConfigError("adaptation.rate_limit", rate_limit, "a finite number >= 0 (1/s; 0: no bound)")
        self.rate_limit = float(rate_limit)
        if not (np.isfinite(observer_velocity_gain) and 0.0 <= observer_velocity_gain <= 1.0):
            raise ConfigError("controller.observer_velocity_gain", observer_velocity_gain, "a number in [0, 1]")
        self.observer_velocity_gain = float(observer_velocity_gain)
        if not (int(spread_steps) == spread_steps and spread_steps >= 1):
            raise ConfigError("controller.spread_steps", spread_steps, "an integer >= 1 (control steps)")
        self.spread_steps = int(spread_steps)
        self.hold_s = float(hold_s)
        self.reentry_s = float(reentry_s)
        self.latency_s = float(latency_s)
        self.latency_steps = int(round(self.latency_s / self.dt))
        self.torque_limit_factor = float(torque_limit_factor)
        self.effort = np.array(robot.effort_limit if effort is None else effort, float).reshape(-1)
        self._joint_names = list(robot.joint_names) if hasattr(robot, "joint_names") else []
        if self.effort.shape != (n,) or not np.all(self.effort > 0):
            raise ConfigError("robot.effort", self.effort.tolist(), f"{n} effort limits > 0 (N m)")
        P = np.zeros(_NP)
        P[_KP], P[_AX], P[_AR] = gains.k_p, gains.alpha_x, gains.alpha_r
        P[_KXE], P[_KT], P[_KAPPA], P[_DELTA] = regions.k_xE, regions.k_T, regions.kappa, regions.delta
        P[_XE:_XE + 2], P[_A:_A + 2] = regions.x_E, regions.a
        P[_XBP:_XBP + 2], P[_XBM:_XBM + 2] = regions.xb_plus, regions.xb_minus
        P[_RC:_RC + 3], P[_HALF:_HALF + 3], P[_MASK:_MASK + 3] = box.centre, box.half, box.mask
        P[_XC:_XC + 2] = trajectory.centre
        P[_JTOL] = jacobian_tol
        P[_BTOL] = b_margin_tol
        P[_REF] = REFERENCES.index(reference)
        P[_PS:_PS + 3] = box.Ps
        P[_TR_RADIUS], P[_TR_OMEGA] = float(trajectory.radius), float(trajectory.omega)
        P[_TR_PHASE] = float(getattr(trajectory, "phase", 0.0))
        P[_TW], P[_TC], P[_DT], P[_QRF] = self.T_w, self.T_c, self.dt, self.qr_dd_filter_s
        P[_FILTERED] = 1.0 if qr_dd == "filtered" else 0.0
        self._N = int(regions.N)
        if int(box.N) != self._N:
            raise ConfigError("regions.N", box.N, f"the same N for the image regions ({self._N}) and the box")
        self._nE = int(regions.n_E)
        self.theta_d0 = np.array(theta_d0, float)
        self.theta_k0 = np.array(theta_k0, float)
        self.theta_z0 = np.array(theta_z0, float)
        if self.theta_d0.shape != (base_d.n_base,):
            raise ConfigError("theta_d0", self.theta_d0.shape, f"{base_d.n_base} base parameters")
        self._thk0_full = kin.embed_k(self.theta_k0)
        P[_OBS_PREDICT], P[_OBS_K] = float(self.predict), self.observer_gain
        P[_HOLD], P[_LAT_N], P[_TAUF] = self.hold_s, float(self.latency_steps), self.torque_limit_factor
        P[_TUP] = self.reentry_s
        P[_LAT_VEL] = self.latency_velocity_weight
        P[_RATE_K] = self.rate_limit
        P[_OBS_B] = self.observer_velocity_gain
        P[_OBS_NF] = float(self.spread_steps)
        self._pack(P, n)
        self._zero4 = np.zeros(4)
        self._m4 = np.zeros(4)
        self.projection = projection
        self.dead_zone = dead_zone
        self.reset()

    # ------------------------------------------------------------------ packed state
    def _pack(self, P0: np.ndarray, n: int) -> None:
        """Lay out the step kernels' arrays: P (parameters, then the gain matrices, θ̂_k(0)
        embedded and the projection's own), S (the whole state of the controller: the "pre"
        record θ̂_d, θ̂_k, θ̂_z, ϑ; the "post" record diag, r, ϑ̇, fade, D, proj_k, proj_z, ŝ,
        q̂˙_r, τ, ζ, mod_d, mod_k, mod_z, x̂, r_c; then work arrays) and I (sizes, offsets, index vectors)."""
        nd, nk, nz = self.base_d.n_base, self.kin.n_k, self.kin.n_z
        I = np.zeros(_NI, dtype=np.int64)
        I[_I_N], I[_I_ND], I[_I_NK], I[_I_NZ], I[_I_NREG], I[_I_NE] = n, nd, nk, nz, self._N, self._nE
        sizes = {_S_THD: nd, _S_THK: nk, _S_THZ: nz, _S_CLOCK: 1,
                 _S_DIAG: N_DIAG, _S_R: 3, _S_RATE: 1, _S_FADE: 1, _S_DISS: 1, _S_PROJK: nk, _S_PROJZ: nz,
                 _S_SHAT: n, _S_QRD: n, _S_TAU: n, _S_ZETA: 1, _S_MODD: nd, _S_MODK: nk, _S_MODZ: nz, _S_XHAT: 2,
                 _S_RC: 3, _S_CONF: 1, _S_VIS: 1, _S_LOST: 1,
                 _S_THKF: 36, _S_THZF: 13, _S_QRDD: n, _S_QRDP: n, _S_TAUA: n, _S_DTHK: nk, _S_DTHZ: nz,
                 _S_XV: 4, _S_ROT: 9, _S_VA: n, _S_VB: n,
                 _S_DFADE: 1, _S_PSTEPS: 1, _S_HAVEPREV: 1, _S_DETPREV: 1, _S_HAVEDET: 1, _S_HAVEOBS: 1,
                 _S_CRATE: 1, _S_VISU: 1, _S_VISDOT: 1, _S_VISACT: 1, _S_RING: 2 * max(1, self.latency_steps),
                 _S_RINGI: 1, _S_XCORR: 2, _S_BHAT: 2, _S_TFR: 1, _S_XINC: 2, _S_XLEFT: 1,
                 _S_QD: n, _S_J6: 6 * n, _S_M: 4, _S_WORK: max(26 + 12 * n, n * nd + nd + 13 + 2 * nz)}
        self._slots = {}
        o = 0
        for key in range(_S_THD, _S_WORK + 1):  # in this order: the records are contiguous
            I[key] = o
            self._slots[key] = (o, sizes[key])
            o += sizes[key]
        self._S = np.zeros(o)
        self._pre = (I[_S_THD], I[_S_CLOCK] + 1)
        self._post = (I[_S_DIAG], I[_S_LOST] + 1)
        mats = {_P_LK: self.L_k, _P_LZ: self.L_z, _P_LD: self.L_d, _P_KS: self.K_s, _P_THK0F: self._thk0_full,
                _P_PLK: np.zeros((nk, nk)), _P_PLZ: np.zeros((nz, nz)), _P_PTHK0: np.zeros(nk), _P_PTHZ0: np.zeros(nz),
                _P_TAUMAX: self.effort}
        o = _NP
        for key in range(_P_LK, _P_TAUMAX + 1):
            I[key] = o
            o += mats[key].size
        P = np.zeros(o)
        P[:_NP] = P0
        for key, m in mats.items():
            P[I[key]:I[key] + m.size] = np.ascontiguousarray(m, float).reshape(-1)
        idx = (np.asarray(self.kin.idx_k), np.asarray(self.kin.idx_z), np.asarray(self.idx_d))
        I = np.concatenate([I, *idx]).astype(np.int64)
        o = _NI
        for key, ix in zip((_I_IDXK, _I_IDXZ, _I_IDXD), idx):
            I[key] = o
            o += ix.size
        self._P, self._I = P, I
        self._bind_views()

    def _bind_views(self) -> None:
        """Views of S on the hot path (rebuilt after a copy or unpickling)."""
        S, sl = self._S, self._slots
        self._tau_v, self._va, self._vb, self._qr_dd_v, self._r_v, self._x_v4 = (
            S[sl[k][0]:sl[k][0] + sl[k][1]] for k in (_S_TAU, _S_VA, _S_VB, _S_QRDD, _S_R, _S_M))
        self._x_v = self._x_v4[:2]  # x̂ of this step (the seek's input)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        for key in ("_tau_v", "_va", "_vb", "_qr_dd_v", "_r_v", "_x_v4", "_x_v"):
            state.pop(key, None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._bind_views()

    def _view(key, doc):  # noqa: N805 (a property factory, used in the class body only)
        def get(self):
            o, m = self._slots[key]
            return self._S[o:o + m]

        def put(self, value):
            o, m = self._slots[key]
            self._S[o:o + m] = value

        return property(get, put, doc=doc)

    def _scalar(key, doc, cast=float):  # noqa: N805
        def get(self):
            return cast(self._S[self._slots[key][0]])

        def put(self, value):
            self._S[self._slots[key][0]] = value

        return property(get, put, doc=doc)

    theta_d = _view(_S_THD, "θ̂_d (base coordinates), a view of the controller's state")
    theta_k = _view(_S_THK, "θ̂_k (base coordinates)")
    theta_z = _view(_S_THZ, "θ̂_z (base coordinates)")
    _thk_full = _view(_S_THKF, "θ̂_k embedded in the 36 entries the kernels read")
    _thz_full = _view(_S_THZF, "θ̂_z embedded in the 13 entries the kernels read")
    diag = _view(_S_DIAG, "the diagnostics of the last step (layout D_*)")
    flange_position = _view(_S_R, "r(q) of the last step (m), before any perturbed evaluation")
    proj_k = _view(_S_PROJK, "the projection's correction of θ̂_k at the last step")
    proj_z = _view(_S_PROJZ, "the projection's correction of θ̂_z at the last step")
    s_hat = _view(_S_SHAT, "ŝ = q̇ − q̂˙_r of the last step")
    qr_d = _view(_S_QRD, "q̂˙_r of the last step")
    qr_dd = _view(_S_QRDD, "q̂¨_r of the last step")
    tau = _view(_S_TAU, "τ of the last step (what step returns)")
    _tau_a = _view(_S_TAUA, "τ_a = −Bᵀ k_p u of the last step")
    _dthk = _view(_S_DTHK, "θ̂˙_k of the last step")
    _dthz = _view(_S_DTHZ, "θ̂˙_z of the last step")
    clock = _scalar(_S_CLOCK, "ϑ (s of clock time)")
    clock_rate = _scalar(_S_RATE, "ϑ̇ used at the last step")
    fade = _scalar(_S_FADE, "1 − σ(ϑ/T_c) at the last step")
    dissipation = _scalar(_S_DISS, "D of (37) at the last step")
    projected_steps = _scalar(_S_PSTEPS, "steps at which the projection moved θ̂", int)
    adapt_factor = _scalar(_S_ZETA, "ζ of the dead zone at the last step (1: full rate)")
    mod_d = _view(_S_MODD, "the dead zone's correction of θ̂_d at the last step, (ζ − 1) × its Euler step")
    mod_k = _view(_S_MODK, "the dead zone's correction of θ̂_k at the last step")
    mod_z = _view(_S_MODZ, "the dead zone's correction of θ̂_z at the last step")
    x_hat = _view(_S_XHAT, "x̂, the image position the last step used (:meth:`observe`; stale when unseen)")
    confidence = _scalar(_S_CONF, "c, the vision confidence of spec 9.1 after the last step (s, in [0, T_c + T_w])")
    vision = _scalar(_S_VIS, "v, the weight of the image terms at the last step (spec 9.1; 1 while seen steadily)")
    prediction_s = _scalar(_S_LOST, "s the controller has acted on its prediction x̂ without a measurement, at the "
                                    "last step (spec 9.1; 0 with a measurement, or with none and nothing to predict)")
    del _view, _scalar

    @property
    def w(self) -> float:
        """The weight of the last step (w of (23); the clock's σ(τ_v/T_w))."""
        return float(self._S[self._slots[_S_DIAG][0] + D_W])

    @property
    def pre_record(self) -> np.ndarray:
        """θ̂_d, θ̂_k, θ̂_z, ϑ as one view (what the simulation logs before a step)."""
        return self._S[self._pre[0]:self._pre[1]]

    @property
    def post_record(self) -> np.ndarray:
        """diag, r, ϑ̇, fade, D, proj_k, proj_z, ŝ, q̂˙_r, τ, ζ, mod_d, mod_k, mod_z, x̂, r_c, c, v, time
        unseen as one view (logged after a step)."""
        return self._S[self._post[0]:self._post[1]]

    @property
    def records(self) -> np.ndarray:
        """:attr:`pre_record` then :attr:`post_record`, one view (they are adjacent in the state)."""
        return self._S[self._pre[0]:self._post[1]]

    def record_layout(self) -> dict[str, tuple[str, int, int]]:
        """name -> (record, offset, size) of what :attr:`pre_record` and :attr:`post_record` hold."""
        names = {_S_THD: "theta_d", _S_THK: "theta_k", _S_THZ: "theta_z", _S_CLOCK: "clock", _S_DIAG: "diag",
                 _S_R: "r", _S_RATE: "clock_rate", _S_FADE: "fade", _S_DISS: "dissipation", _S_PROJK: "proj_k",
                 _S_PROJZ: "proj_z", _S_SHAT: "s_hat", _S_QRD: "qr_d", _S_TAU: "tau_cmd", _S_ZETA: "adapt_factor",
                 _S_MODD: "mod_d", _S_MODK: "mod_k", _S_MODZ: "mod_z", _S_XHAT: "x_hat", _S_RC: "box_centre",
                 _S_CONF: "confidence", _S_VIS: "vision", _S_LOST: "prediction_s"}
        out = {}
        for key, name in names.items():
            o, m = self._slots[key]
            rec, base = ("pre", self._pre[0]) if key <= _S_CLOCK else ("post", self._post[0])
            out[name] = (rec, o - base, m)
        return out

    @property
    def projection(self):
        """The :class:`rfc.adaptation.Projection` after each update, or ``None``."""
        return self._projection

    @projection.setter
    def projection(self, pr) -> None:
        self._projection = pr
        P, I = self._P, self._I
        P[_PR_ON] = 0.0 if pr is None else 1.0
        if pr is None:
            return
        P[_PR_K], P[_PR_Z] = float(pr.on_k), float(pr.on_z)
        P[_PR_EPS], P[_PR_FLOOR], P[_PR_IT] = pr.eps, pr.depth_floor, pr.iterations
        for key, m in ((_P_PLK, pr.L_k), (_P_PLZ, pr.L_z), (_P_PTHK0, pr.theta_k0), (_P_PTHZ0, pr.theta_z0)):
            m = np.ascontiguousarray(m, float).reshape(-1)
            P[I[key]:I[key] + m.size] = m

    @property
    def dead_zone(self):
        """The :class:`rfc.adaptation.DeadZone` scaling the update laws by ζ, or ``None``."""
        return self._dead_zone

    @dead_zone.setter
    def dead_zone(self, dz) -> None:
        self._dead_zone = dz
        self._P[_DZ_E0] = 0.0 if dz is None else dz.threshold
        self._P[_DZ_ALL] = 1.0 if (dz is not None and dz.laws == "all") else 0.0

    def reset(self) -> None:
        """Back to θ̂(0), ϑ = 0 and an empty q̂¨_r filter."""
        self._S[:] = 0.0
        self.adapt_factor = 1.0
        self._last_meas = None
        self.theta_d = self.theta_d0
        self.theta_k = self.theta_k0
        self.theta_z = self.theta_z0
        self._thk_full = self.kin.embed_k(self.theta_k0)
        self._thz_full = self.kin.embed_z(self.theta_z0)
        self.flange_position = np.nan
        self.fade = 1.0  # 1 − σ(c/T_c) at the last step
        self._S[self._slots[_S_VISU][0]] = 1.0  # the first entry is taken at full weight (v = 1)
        self.vision = 1.0
        self.status = STATUS_OK
        seek = getattr(self, "seek", None)
        if seek is not None:
            seek.reset()
            self.set_box_centre(seek.start)

    # ------------------------------------------------------------------ clock
    def fade_factor(self, conf: float) -> tuple[float, float]:
        """(1 − σ(c/T_c), d/dc of it) at the confidence c; (1, 0) without a fade."""
        return fade_pair(self._P, float(conf))

    def desired(self, t: float, theta: float, out: np.ndarray, conf: float | None = None) -> float:
        """The trajectory input of the kernel into ``out`` (4,); returns the weight w.

        Clock: τ_v = max(0, ϑ − T_c), w = σ(τ_v/T_w),
        out = [w x_v(τ_v), σ′(τ_v/T_w) x_v(τ_v)/T_w + w ẋ_v(τ_v)] = [x_d − x_c, dx_d/dϑ].
        Paper: out = [x_v(t), ẋ_v(t)] (the kernel applies w(x)). ``conf``: the confidence c of the
        ramp (spec 9.1); default c = ϑ (no loss so far).
        """
        return trajectory_input(self._P, float(t), float(theta), float(theta if conf is None else conf), out)

    def _raise(self, status, t):
        d = self.diag
        if status == STATUS_TORQUE:
            tau, lim = self.tau, self.effort
            frac = np.abs(tau) / lim
            i = int(np.argmax(np.where(np.isfinite(frac), frac, np.inf)))
            name = f", '{self._joint_names[i]}'" if i < len(self._joint_names) else ""
            what = ("is not finite" if not np.all(np.isfinite(tau)) else
                    f"exceeds sim.torque_limit_factor = {self.torque_limit_factor:g} x the URDF's effort limit "
                    f"at joint {i + 1} of {len(tau)}{name} (|tau| = {abs(tau[i]):.4g} N m, {frac[i]:.3g} x its effort "
                    f"{lim[i]:.4g} N m)")
            raise TorqueLimitError(
                f"t = {t:.4f} s: the commanded torque tau = {np.array2string(tau, precision=4)} N m {what}; "
                "the step is refused (nothing integrated). Either sim.torque_limit_factor is set below what the "
                "task needs, or the law has left the region where the proof holds (a lost or delayed measurement, "
                "a design the pre-flight could not check): see docs/reliability.md.",
                t)
        if status == STATUS_SINGULAR_J:
            raise SingularJacobianError(
                f"t = {t:.4f} s: the estimated image Jacobian J_hat is near-singular "
                f"(sigma_min^2/sigma_max^2 = {d[D_COND]:.3g} <= jacobian_tol = {self._P[_JTOL]:.3g}); "
                "precondition P4 fails. Keep the arm away from its singularities (e.g. a stretched SCARA) "
                "or lower the adaptation gains L_k."
            )
        if status == STATUS_DEPTH:
            raise DepthEstimateError(
                f"t = {t:.4f} s: the estimated depth Z_hat = {d[D_ZHAT]:.4g} m is not positive; "
                "precondition P4 fails. Check the nominal camera (theta_z(0)) or lower L_z."
            )
        raise SingularJacobianError(
            f"t = {t:.4f} s: B = I - J_hat^+ Z A Z^-1 J_hat of the paper's reference law is near-singular: "
            f"det B = 1 - c^T S x_v = {d[D_BMARGIN]:.3g}, |det B| <= sim.b_margin_tol = {self._P[_BTOL]:.3g}. "
            "The weight w rises while the circle's offset x_v points where the tip is heading (spec 8.1); "
            "use controller.reference = 'clock', whose B is the identity, or widen regions.delta."
        )

    def set_box_centre(self, centre) -> None:
        """Move the Cartesian box (19) to ``centre`` (m, 3), from the next step on (the seek, spec 8.5 e)."""
        c = np.asarray(centre, float).reshape(3)
        if not np.all(np.isfinite(c)):
            raise ConfigError("cartesian.centre", c.tolist(), "3 finite numbers (m)")
        object.__setattr__(self.box, "centre", c.copy())
        self._P[_RC:_RC + 3] = c

    def step(self, t: float, q: np.ndarray, qd: np.ndarray, measurement) -> np.ndarray:
        """One control step: joint torque τ (N·m, n) from eq. (28); updates θ̂ by (29)–(31) and ϑ.

        Args:
            t: time (s).
            q, qd: joint positions (rad) and velocities (rad/s).
            measurement: the camera's :class:`rfc.camera.Measurement` (image position x
                and velocity ẋ, image units), or ``None`` when the tip is not seen.

        Returns the torque array (owned by the controller; copy it to keep it).
        Raises :class:`SingularJacobianError` / :class:`DepthEstimateError` when
        precondition P4 fails.
        """
        if measurement is not None:
            m = self._m4
            m[:2] = measurement.x
            m[2:] = measurement.x_dot
            fresh = measurement is not self._last_meas  # the camera holds the same object between frames
            self._last_meas = measurement
            return self.step_measured(t, q, qd, m, 2 if fresh else 1)
        self._last_meas = None
        return self.step_measured(t, q, qd, self._zero4, 0)

    def step_measured(self, t: float, q: np.ndarray, qd: np.ndarray, m: np.ndarray, seen: int) -> np.ndarray:
        """:meth:`step` with the camera's held sample as one array ``m`` = [x, ẋ] (4,; ignored when
        not seen). ``seen``: 0 not seen, 1 seen (the frame of an earlier step), 2 seen (a new frame;
        what :meth:`rfc.camera.CameraSensor.sample_into` returns).

        The whole step is two compiled kernels around Pinocchio: the flange Jacobian and pose,
        :func:`control_step_pre` (with :func:`observe`), the seek's update (Python, while it is
        active), the two regressor calls, :func:`control_step_post`.
        """
        J6, H = self.robot.flange_jacobian(q)
        status = self._core(t, qd, J6, H, m, seen, True)
        sk = self.seek
        if sk is not None and sk.active and sk.update(t, self._r_v, self._x_v if seen else None):
            self.set_box_centre(sk.centre)  # from the next step on (spec 8.5 e)
        if status:
            self.status = status
            self._raise(status, t)
        if self.qr_dd_mode != "filtered":
            self._exact_qr_dd(t, q, qd, self._x_v4.copy(), seen)
        Y1, Y2 = self.robot.torque_regressors(q, self._va, self._vb, self._qr_dd_v)
        status = control_step_post(self._P, self._I, self._S, Y1, Y2, seen)
        if status:
            self.status = status
            self._raise(status, t)
        return self._tau_v

    def stepper(self):
        """:meth:`step_measured` as a closure over its arrays and Pinocchio objects (what the
        simulation calls every step: no attribute look-ups, no method calls on the way).

        The same operations in the same order as :meth:`step_measured`; valid while this
        controller and its robot are not copied. A ``_core`` replaced on the class (the law
        mutations of tests/test_law.py) is called instead of the kernel.
        """
        P, I, S = self._P, self._I, self._S
        robot = self.robot
        model, data, fid, oMf = robot.model, robot._data, robot.flange_id, robot._oMf_flange
        cfj, lwa = pin.computeFrameJacobian, _LWA
        core = None if type(self)._core is _KERNEL_CORE else self._core
        pre, finish = control_step_pre, self.finisher()

        def step(t, q, qd, m, seen):
            J6 = cfj(model, data, q, fid, lwa)
            H = oMf.homogeneous
            status = pre(P, I, S, t, qd, J6, H, m, seen, True) if core is None else core(t, qd, J6, H, m, seen, True)
            return finish(t, q, qd, seen, status)

        return step

    def kernel_inputs(self) -> tuple | None:
        """(P, I, S, model, data, flange id, flange placement): what a caller needs to run
        the flange Jacobian and :func:`control_step_pre` itself, then :meth:`finisher` (the
        simulation fuses the camera's kernel with the pre kernel); None when ``_core`` is
        replaced on the class (tests/test_law.py), whose steps must go through :meth:`stepper`."""
        if type(self)._core is not _KERNEL_CORE:
            return None
        robot = self.robot
        return self._P, self._I, self._S, robot.model, robot._data, robot.flange_id, robot._oMf_flange

    def finisher(self):
        """The rest of :meth:`step_measured` after :func:`control_step_pre` returned ``status``,
        as a closure ``finish(t, q, q̇, seen, status) -> τ``: the seek's update while it is
        active, the error for a failed precondition, the "exact" q̂¨_r, the two regressors and
        :func:`control_step_post`."""
        P, I, S = self._P, self._I, self._S
        robot = self.robot
        model, data = robot.model, robot._data
        reg = pin.computeJointTorqueRegressor
        va, vb, qr_dd, tau = self._va, self._vb, self._qr_dd_v, self._tau_v
        exact = self.qr_dd_mode != "filtered"
        post = control_step_post
        r_v, x_v, x_v4 = self._r_v, self._x_v, self._x_v4

        def finish(t, q, qd, seen, status):
            sk = self.seek
            if sk is not None and sk.active and sk.update(t, r_v, x_v if seen else None):
                self.set_box_centre(sk.centre)  # from the next step on (spec 8.5 e)
            if status:
                self.status = status
                self._raise(status, t)
            if exact:
                self._exact_qr_dd(t, q, qd, x_v4.copy(), seen)
            if post(P, I, S, reg(model, data, q, va, qr_dd), reg(model, data, q, vb, qr_dd), seen):
                self.status = STATUS_TORQUE
                self._raise(STATUS_TORQUE, t)
            return tau

        return finish

    def _core(self, t, qd, J6, H, m, seen, main) -> int:
        """One evaluation of the control kernel (:func:`control_step_pre`), the law's rates
        θ̂˙_k, θ̂˙_z in :attr:`_dthk`, :attr:`_dthz` for :func:`control_step_post` to integrate
        (tests/test_law.py wraps this to mutate the law)."""
        return control_step_pre(self._P, self._I, self._S, t, qd, J6, H, m, seen, main)

    def _exact_qr_dd(self, t, q, qd, m, seen, h: float = 1e-6) -> None:
        """q̂¨_r = d/dt q̂˙_r along (q̇, ẋ, 1, ϑ̇, ċ, v̇, θ̂˙) by a central difference of step h (s)."""
        S = self._S
        saved = S.copy()
        kin = self.kin
        theta, rate = self.clock, self.clock_rate
        ic, iv = self._slots[_S_CONF][0], self._slots[_S_VIS][0]
        conf, crate = S[ic], S[self._slots[_S_CRATE][0]]
        vis, vdot = S[iv], S[self._slots[_S_VISDOT][0]]
        zk = self.adapt_factor if self._P[_DZ_ALL] != 0.0 else 1.0  # θ̂˙ as the dead zone lets it move
        dthk, dthz = zk * self._dthk, zk * self._dthz
        thk, thz = self._thk_full.copy(), self._thz_full.copy()
        if self.robot.nq == self.robot.nv:
            q_p, q_m = q + h * qd, q - h * qd
        else:  # continuous joints etc.: move on the configuration manifold
            q_p = pin.integrate(self.robot.model, q, h * qd)
            q_m = pin.integrate(self.robot.model, q, -h * qd)
        out = []
        for sgn, tt, th, qq in ((1.0, t + h, theta + h * rate, q_p), (-1.0, t - h, max(0.0, theta - h * rate), q_m)):
            thk_s, thz_s = thk.copy(), thz.copy()
            if seen:
                thk_s[kin.idx_k] += sgn * h * dthk
                thz_s[kin.idx_z] += sgn * h * dthz
            self._thk_full, self._thz_full, self.clock = thk_s, thz_s, th
            S[ic] = max(0.0, conf + sgn * h * crate)
            S[iv] = min(1.0, max(0.0, vis + sgn * h * vdot))
            J6, H = self.robot.flange_jacobian(qq)
            x, xdot = m[:2], m[2:]
            self._core(tt, qd, J6, H, np.concatenate([x + sgn * h * xdot, xdot]), seen, False)
            out.append(self.qr_d.copy())
            S[:] = saved
        self.qr_dd = (out[0] - out[1]) / (2.0 * h)


_KERNEL_CORE = RegionalController._core  # as defined here (stepper calls the kernel directly unless it was replaced)
