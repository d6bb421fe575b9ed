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

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numba import njit

from .errors import ConfigError, DepthEstimateError, SingularJacobianError
from .regions import cartesian_potential, external_potential, smoothstep5, task_potential, task_ratio, weight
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
_NP = 32

REFERENCES = ("clock", "paper")
BETWEEN_FRAMES = ("predict", "hold")

# layout of the diagnostics vector
D_W, D_XD, D_ZHAT, D_MODE, D_COND, D_DEX, D_DER, D_XHATD, D_BMARGIN = 0, 1, 3, 4, 5, 6, 8, 11, 13
D_G, D_PC, D_U2, D_LMIN = 14, 15, 16, 17
N_DIAG = 18

MODE_CARTESIAN = 1  # bit: the Cartesian term Δε_r is non-zero
MODE_VISION = 2  # bit: the image term Δε_x is non-zero

STATUS_OK, STATUS_SINGULAR_J, STATUS_DEPTH, STATUS_SINGULAR_B = 0, 1, 2, 3


@njit(cache=True)
def control_core(P, N, nE, xv, qd, r, R, Jr, Jw, seen, x, xdot, thk, thz, thk0, idx_k, idx_z,
                 Lk, Lz, ar, qr_d, tau_a, dthk, dthz, diag):
    """Everything of eq. (22)–(31) except the Y_d terms; returns a status code.

    ``xv`` (4,): for the paper's law [x_v(t), ẋ_v(t)]; for the clock
    [x_d − x_c, dx_d/dϑ]. ``ar`` is ᾱ_r, α_r times the fade factor. ``thk0`` is
    θ̂_k(0) embedded (the nominal Ĵ₀ for the projection's margin).

    Writes q̂˙_r into ``qr_d``, τ_a = −Bᵀ k_p u (without −K_s ŝ and Y_d θ̂_d) into
    ``tau_a``, θ̂˙_k, θ̂˙_z (base coordinates) into ``dthk``, ``dthz`` and the
    diagnostics (w, x_d, Ẑ, feedback mode, conditioning of Ĵ, Δε_x, Δε_r, x̂˙, det B,
    the clock rate g(x), P_C, ‖u‖², λ_min(sym(Ĵ Ĵ₀⁺))) into ``diag``.
    """
    n = qd.shape[0]
    kp = P[_KP]
    ax = P[_AX]
    clock = P[_REF] == 0.0
    # Cartesian term, eq. (19)–(21)
    dEr = np.empty(3)
    PC = cartesian_potential(r, P[_RC:_RC + 3], P[_HALF:_HALF + 3], P[_MASK:_MASK + 3], N, P[_PS:_PS + 3], dEr)
    diag[D_PC] = PC
    JrT_dEr = np.zeros(n)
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
        return STATUS_OK

    # estimates Ĵ, Ẑ (22)
    J = np.empty((2, n))
    jacobian_estimate(x, R, Jr, Jw, thk, J)
    phi = np.empty(13)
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
    Jp = np.empty((n, 2))
    for c in range(n):
        Jp[c, 0] = J[0, c] * i00 + J[1, c] * i01
        Jp[c, 1] = J[0, c] * i01 + J[1, c] * i11
    # margin of the projection: λ_min of sym(Ĵ Ĵ₀⁺), Ĵ₀ the nominal estimate
    J0 = np.empty((2, n))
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
    cw = np.empty(2)
    g = weight(x, P[_XE:_XE + 2], P[_A:_A + 2], nE, P[_KAPPA], P[_DELTA], cw)
    diag[D_G] = g
    xd = np.empty(2)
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
    gT = np.empty(2)
    gE = np.empty(2)
    task_potential(x, xd, P[_XBP:_XBP + 2], P[_XBM:_XBM + 2], P[_KT], N, gT)
    external_potential(x, P[_XE:_XE + 2], P[_A:_A + 2], nE, P[_KAPPA], P[_KXE], N, gE)
    de0 = gT[0] + gE[0]
    de1 = gT[1] + gE[1]
    diag[D_DEX] = de0
    diag[D_DEX + 1] = de1
    if de0 != 0.0 or de1 != 0.0:
        mode += MODE_VISION
    diag[D_MODE] = mode
    # (24): S; clock: ẋ_a = S g dx_d/dϑ, B = I. Paper: ẋ_f = w S ẋ_v, A = S x_v cᵀ = a cᵀ
    S = np.empty(2)
    task_ratio(x, xd, P[_XBP:_XBP + 2], P[_XBM:_XBM + 2], S)
    beta = np.zeros(n)
    gam = np.zeros(n)
    if clock:
        xf0 = S[0] * g * xv[2]
        xf1 = S[1] * g * xv[3]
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
    y = np.empty(n)
    JT_dEx = np.empty(n)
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
    u = np.empty(n)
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
    """

    def __init__(self, robot, kin, regions, box, trajectory, gains: Gains, theta_d0, theta_k0, theta_z0,
                 base_d, dt: float = 1e-3, qr_dd: str = "filtered", qr_dd_filter_s: float = 0.02,
                 jacobian_tol: float = 1e-8, b_margin_tol: float = 0.01, reference: str = "clock",
                 T_w: float = 2.0, fade_s: float = 0.0, projection=None, dead_zone=None,
                 between_frames: str = "predict", observer_gain: float = 1.0):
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
        self.projection = projection
        self.seek = None  # an rfc.seek.Seek, or None: the box stays where it was designed
        if between_frames not in BETWEEN_FRAMES:
            raise ConfigError("controller.between_frames", between_frames,
                              "one of " + ", ".join(map(repr, BETWEEN_FRAMES)))
        if not (np.isfinite(observer_gain) and 0.0 < observer_gain <= 1.0):
            raise ConfigError("controller.observer_gain", observer_gain, "a number in (0, 1]")
        self.dead_zone = dead_zone
        self.predict = between_frames == "predict"
        self.observer_gain = float(observer_gain)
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
        self._P = P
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
        # work arrays (no allocation on the hot path beyond what Pinocchio returns)
        self._xv = np.zeros(4)
        self._xv4 = np.zeros(4)
        self._qr_d = np.zeros(n)
        self._tau_a = np.zeros(n)
        self._dthk = np.zeros(kin.n_k)
        self._dthz = np.zeros(kin.n_z)
        self.diag = np.zeros(N_DIAG)
        self._zero2 = np.zeros(2)
        self.reset()

    def reset(self) -> None:
        """Back to θ̂(0), ϑ = 0 and an empty q̂¨_r filter."""
        self.theta_d = self.theta_d0.copy()
        self.theta_k = self.theta_k0.copy()
        self.theta_z = self.theta_z0.copy()
        self._thk_full = self.kin.embed_k(self.theta_k)
        self._thz_full = self.kin.embed_z(self.theta_z)
        self.qr_d = np.zeros(self.n)
        self.qr_dd = np.zeros(self.n)
        self.s_hat = np.zeros(self.n)
        self.tau = np.zeros(self.n)
        self.flange_position = np.full(3, np.nan)
        self.clock = 0.0  # ϑ (s of clock time)
        self.clock_rate = 0.0  # ϑ̇ used at the last step
        self.fade = 1.0  # 1 − σ(ϑ/T_c) at the last step
        self.w = 0.0
        self.dissipation = 0.0
        self.proj_k = np.zeros(self.kin.n_k)  # the projection's correction at the last step
        self.proj_z = np.zeros(self.kin.n_z)
        self.projected_steps = 0
        self.adapt_factor = 1.0  # ζ of the dead zone at the last step
        self.mod_d = np.zeros(len(self.theta_d0))  # the dead zone's correction at the last step
        self.mod_k = np.zeros(self.kin.n_k)
        self.mod_z = np.zeros(self.kin.n_z)
        self._obs_m = None  # the frame x̂ last took in (None: not seen at the last step)
        self._obs_x = np.zeros(2)
        self._qr_d_prev = None
        self._det_prev = None
        self.status = STATUS_OK
        seek = getattr(self, "seek", None)
        if seek is not None:
            seek.reset()
            self.set_box_centre(seek.start)

    # ------------------------------------------------------------------ clock
    def fade_factor(self, theta: float) -> tuple[float, float]:
        """(1 − σ(ϑ/T_c), d/dϑ of it); (1, 0) without a fade."""
        if self.T_c <= 0.0:
            return 1.0, 0.0
        sg, dsg = smoothstep5(theta / self.T_c)
        return 1.0 - sg, -dsg / self.T_c

    def desired(self, t: float, theta: float, out: np.ndarray) -> float:
        """The trajectory input of the kernel into ``out`` (4,); returns the weight w.

        Clock: τ_v = max(0, ϑ − T_c), w = σ(τ_v/T_w),
        out = [w x_v(τ_v), σ′(τ_v/T_w) x_v(τ_v)/T_w + w ẋ_v(τ_v)] = [x_d − x_c, dx_d/dϑ].
        Paper: out = [x_v(t), ẋ_v(t)] (the kernel applies w(x)).
        """
        if not self.clock_law:
            self.trajectory.evaluate(t, out)
            return np.nan
        tv = theta - self.T_c
        if tv <= 0.0:
            out[:] = 0.0
            return 0.0
        xv = self._xv4
        self.trajectory.evaluate(tv, xv)
        w, dw = smoothstep5(tv / self.T_w)
        dw /= self.T_w
        out[0] = w * xv[0]
        out[1] = w * xv[1]
        out[2] = dw * xv[0] + w * xv[2]
        out[3] = dw * xv[1] + w * xv[3]
        return w

    # ------------------------------------------------------------------ core
    def _core(self, t, theta, q, qd, x, xdot, seen, thk_full, thz_full, qr_d_out):
        r, R, Jr, Jw = self.robot.kinematics(q)
        self._kin_last = (r, R, Jr, Jw)
        w = self.desired(t, theta, self._xv)
        self._fade_pair = fade, _ = self.fade_factor(theta)
        status = control_core(self._P, self._N, self._nE, self._xv, qd, r, R, Jr, Jw, seen, x, xdot,
                              thk_full, thz_full, self._thk0_full, self.kin.idx_k, self.kin.idx_z, self.L_k,
                              self.L_z, self.gains.alpha_r * fade, qr_d_out, self._tau_a, self._dthk, self._dthz,
                              self.diag)
        if self.clock_law:
            self.diag[D_W] = w
        return status

    def _raise(self, status, t):
        d = self.diag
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

    def _clock_rate(self, seen: bool) -> float:
        """ϑ̇ at this step: g(x) in view; out of view after the fade, rewind at rate 1."""
        if seen:
            return float(self.diag[D_G])
        if self.T_c > 0.0 and self.clock > 0.0:
            return -1.0
        return 0.0

    def observe(self, m) -> np.ndarray:
        """x̂, the image position the controller uses at this step, from the camera's sample ``m``.

        ``"hold"``: the last frame, x̂ = x_m. ``"predict"``: between frames x̂ moves with
        the controller's own estimate of the image velocity (22), x̂ ← x̂ + dt Ẑ⁻¹ Ĵ q̇
        (of the last step), and a new frame corrects it, x̂ ← K x_m + (1 − K) x̂ (K = 1:
        x̂ = x_m at every frame, so a camera at the control rate gives x̂ = x_m exactly).
        The first frame after the tip was unseen is taken as it is. Only q̇, the
        controller's estimates and the camera are used (docs/theory.md, "Noise").
        """
        if not self.predict:
            return m.x
        x = self._obs_x
        if self._obs_m is None:
            x[:] = m.x
        else:
            xh = self.diag[D_XHATD:D_XHATD + 2]
            if np.isfinite(xh[0]) and np.isfinite(xh[1]):
                x += self.dt * xh
            if m is not self._obs_m:
                K = self.observer_gain
                x[:] = K * m.x + (1.0 - K) * x
        self._obs_m = m
        return x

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
        seen = measurement is not None
        if seen:
            x, xdot = self.observe(measurement), measurement.x_dot
        else:
            self._obs_m = None
            x = xdot = self._zero2
            if self.clock_law and self.T_c > 0.0 and self.clock > self.T_c:
                self.clock = self.T_c  # the tip left after the fade: restart the trajectory (V unchanged)
        theta = self.clock
        qr_d = self.qr_d
        status = self._core(t, theta, q, qd, x, xdot, seen, self._thk_full, self._thz_full, qr_d)
        r, R, Jr, Jw = self._kin_last
        self.flange_position = r  # r(q) of this step, before any perturbed evaluation
        sk = self.seek
        if sk is not None and sk.active and sk.update(t, r, x if seen else None):
            self.set_box_centre(sk.centre)  # from the next step on (spec 8.5 e)
        if not status and seen and not self.clock_law:
            det = self.diag[D_BMARGIN]
            if self._det_prev is not None and det * self._det_prev < 0.0:  # det B crossed zero
                status = STATUS_SINGULAR_B
            self._det_prev = det
        elif not seen:
            self._det_prev = None
        if status:
            self.status = status
            self._raise(status, t)
        rate = self._clock_rate(seen)
        fade, dfade = self._fade_pair  # of this step's own kernel call (not the perturbed ones below)
        self.fade = fade
        self.w = self.diag[D_W]
        self.clock_rate = rate
        dthk, dthz = self._dthk, self._dthz
        # the dead zone ζ (rfc.adaptation.DeadZone): 1 out of view and without one
        dz = self.dead_zone
        zeta = dz.factor(x, self.diag[D_XD:D_XD + 2]) if (seen and dz is not None) else 1.0
        self.adapt_factor = zeta
        # q̂¨_r
        if self.qr_dd_mode == "filtered":
            if self._qr_d_prev is None:
                self._qr_d_prev = qr_d.copy()
            else:
                k = self.dt / (self.qr_dd_filter_s + self.dt)
                self.qr_dd += k * ((qr_d - self._qr_d_prev) / self.dt - self.qr_dd)
                self._qr_d_prev[:] = qr_d
        else:
            zk = zeta if (dz is not None and dz.laws == "all") else 1.0
            self.qr_dd = self._exact_qr_dd(t, theta, rate, q, qd, x, xdot, seen, zk * dthk, zk * dthz)
            self.diag[D_W] = self.w
        # Y_d terms (28)–(29)
        Yd = self.robot.regressor(q, qd, qr_d, self.qr_dd)[:, self.idx_d]
        s = qd - qr_d
        self.s_hat = s
        self.tau = self._tau_a - self.K_s @ s + Yd @ self.theta_d
        g = self.gains
        self.dissipation = float(s @ self.K_s @ s) + g.k_p * self.diag[D_U2] \
            - g.k_p * g.alpha_r * dfade * rate * self.diag[D_PC]
        # integrate the estimates and the clock (explicit Euler over the control period)
        dt = self.dt
        step_d = -dt * (self.L_d @ (Yd.T @ s))
        self.theta_d += zeta * step_d
        self.clock = max(0.0, theta + dt * rate)
        if seen:
            step_k, step_z = dt * dthk, dt * dthz
            zk = zeta if (dz is not None and dz.laws == "all") else 1.0
            self.theta_k += zk * step_k
            self.theta_z += zk * step_z
            if zeta != 1.0:  # the dead zone's correction of the Euler step, for the energy oracle
                self.mod_d[:] = (zeta - 1.0) * step_d
                self.mod_k[:] = (zk - 1.0) * step_k
                self.mod_z[:] = (zk - 1.0) * step_z
            elif self.mod_k.any() or self.mod_z.any() or self.mod_d.any():
                self.mod_d[:] = 0.0
                self.mod_k[:] = 0.0
                self.mod_z[:] = 0.0
            pr = self.projection
            if pr is not None:
                self.proj_k[:] = self.theta_k
                self.proj_z[:] = self.theta_z
                moved = pr.depth(self.theta_z, r, R)
                if pr.on_k and not self.diag[D_LMIN] > 2.0 * pr.eps:
                    moved = pr.jacobian(self.theta_k, x, R, Jr, Jw) or moved
                self.proj_k[:] = self.theta_k - self.proj_k
                self.proj_z[:] = self.theta_z - self.proj_z
                self.projected_steps += moved
            self._thk_full[self.kin.idx_k] = self.theta_k
            self._thz_full[self.kin.idx_z] = self.theta_z
        else:
            self.proj_k[:] = 0.0
            self.proj_z[:] = 0.0
            self.mod_d[:] = 0.0
            self.mod_k[:] = 0.0
            self.mod_z[:] = 0.0
        return self.tau

    def _exact_qr_dd(self, t, theta, rate, q, qd, x, xdot, seen, dthk, dthz, h: float = 1e-6) -> np.ndarray:
        """d/dt q̂˙_r along (q̇, ẋ, 1, ϑ̇, θ̂˙) by a central difference of step h (s)."""
        out_p = np.empty(self.n)
        out_m = np.empty(self.n)
        kin = self.kin
        saved = (self._tau_a.copy(), self._dthk.copy(), self._dthz.copy(), self.diag.copy(), self._kin_last)
        thk_p = self._thk_full.copy()
        thk_m = self._thk_full.copy()
        thz_p = self._thz_full.copy()
        thz_m = self._thz_full.copy()
        if seen:
            thk_p[kin.idx_k] += h * dthk
            thk_m[kin.idx_k] -= h * dthk
            thz_p[kin.idx_z] += h * dthz
            thz_m[kin.idx_z] -= h * dthz
        if self.robot.nq == self.robot.nv:
            q_p, q_m = q + h * qd, q - h * qd
        else:  # continuous joints etc.: move on the configuration manifold
            q_p = pin.integrate(self.robot.model, q, h * qd)
            q_m = pin.integrate(self.robot.model, q, -h * qd)
        self._core(t + h, theta + h * rate, q_p, qd, x + h * xdot, xdot, seen, thk_p, thz_p, out_p)
        self._core(t - h, max(0.0, theta - h * rate), q_m, qd, x - h * xdot, xdot, seen, thk_m, thz_m, out_m)
        self._tau_a[:], self._dthk[:], self._dthz[:], self.diag[:], self._kin_last = saved
        return (out_p - out_m) / (2.0 * h)
