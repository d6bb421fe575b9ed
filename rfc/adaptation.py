"""Adaptation gains in a scale-free form, and the projection of the update laws (spec 8.2).

Scale-free gains
----------------
The update laws (29)–(31) are θ̂˙ = L Yᵀ e with e = −ŝ (29) or e = ±k_p α_x Ẑ⁻¹ Δε_x
(30)–(31). A raw L means nothing across robots and cameras: the spec measured θ̂_k
moving 2·10⁻⁶ of its error in 60 s with L = 10⁻³. In the ``"scaled"`` form a gain
γ (1/s) is turned into

    L = γ · diag(s)² / (ȳ · ē),

* s: the nominal magnitude of each base parameter, s_i = max(|θ̂_i(0)|, 0.05 max_j |θ̂_j(0)|)
  (the floor lets a parameter the nominal model puts at zero, such as a rolled
  camera's cross terms, move too);
* ȳ: the RMS size of a scaled regressor column |Y_{:,i}| s_i over a nominal motion
  (random joint configurations within the limits; for (30)–(31) the nominal tip
  moving in the image at the trajectory's speed |ω| ρ, but at least :data:`MIN_IMAGE_SPEED` b̄ per
  second (issue #16: ȳ ∝ |ω| ρ made L ∝ 1/ρ, 14× the paper's at ρ = 0.05 V and 700× at 0.001 V,
  which drove Ẑ to 4.4 m and Ĵ singular within 1.7 s; a set-point, ρ = 0, divided by zero); for (29) an energetic motion
  of the arm, q̇ = q̇_r uniform within ±0.3 of the URDF's velocity limits and q̈_r
  within ±0.3 of the accelerations its effort limits give, τ_max / diag M(q));
* ē: the error signal's reference size: for (30)–(31) k_p α_x (k_T / b̄) / Z̄₀, the
  task-region gradient half-way to the task boundary (b̄ its mean half-width, Z̄₀
  the nominal depth); for (29) a tenth of the RMS joint speed limit of the URDF.

Then the relative rate of a typical parameter, (θ̂˙_i/s_i), is about γ per second
when the error signal is at its reference size: one number means "adapts within
about 1/γ seconds" on any robot and camera. Everything here comes from nominal
knowledge (known arm, nominal camera and tool, regions, trajectory), never from the
truth. In the ``"raw"`` form L is the configured matrix as before.

Projection
----------
After each explicit-Euler update θ̂⁺ = θ̂ + dt θ̂˙, the estimate is projected, in the
metric of L⁻¹ (the metric of V's parameter terms), onto

* the depth half-space  { θ_z : φ(q)ᵀ θ_z ≥ Z_min(q) },  Z_min(q) = ρ_Z · φ(q)ᵀ θ̂_z(0),
* the Jacobian set      { θ_k : λ_min(sym(Ĵ(θ_k) Ĵ₀⁺)) ≥ ε },  Ĵ₀ = Ĵ(θ̂_k(0)),

at the current state (q, x). Both are convex: the first is a half-space; the second
is a super-level set of the concave function λ_min of a matrix affine in θ_k. The
second guarantees rank Ĵ = 2 (a matrix whose symmetric part is positive definite is
non-singular). The Jacobian set is reached by projecting onto its supporting
half-space λ(θ̂⁺) + ∇λᵀ(θ − θ̂⁺) ≥ ε (which contains the set because λ_min is concave),
repeated at most a few times.

Why V̇ ≤ 0 survives: projecting a point p onto a closed convex set C in a norm
‖·‖_{L⁻¹} gives ‖P(p) − θ‖ ≤ ‖p − θ‖ for every θ ∈ C (the obtuse-angle property), so
if the truth θ lies in C the parameter energy ½ Δθᵀ L⁻¹ Δθ can only fall. This holds
step by step even though C moves with the state. The truth lies in C when the
true depth exceeds ρ_Z times the nominal one (ρ_Z = 0.5 by default) and when the
true image Jacobian is the nominal one rotated by less than arccos(ε/k) and scaled by
k (e.g. a camera rolled by 60° with its focal scale within ±20 %: sym(R(60°)) k = 0.5 k I
≥ ε = 0.1 I): declared assumptions, documented in docs/theory.md.

Dead zone (robustness to measurement noise)
-------------------------------------------
With a noisy camera the laws (29)–(31) integrate the noise: the regressors are
correlated with it through the closed loop (the arm reacts to a noisy image within
a frame, and the filtered q̂¨_r of (29) is a lagged derivative of the noisy q̂˙_r), so
their mean is not zero and θ̂ drifts (docs/reliability.md measures it). The
standard remedy for a bounded disturbance is a dead zone (e.g. Ioannou & Sun,
*Robust Adaptive Control*, 8.4; Slotine & Li, *Applied Nonlinear Control*, 8.8):
adapt only while the error is larger than what the noise alone can produce. Here,
with a declared image noise level σ_n (``adaptation.noise_level``, image units, per
coordinate) and a multiple c (``adaptation.dead_zone``), the dynamic law (29) — or,
with ``adaptation.dead_zone_laws = "all"``, each of (29)–(31) — is scaled by

    ζ = σ((‖x̂ − x_d‖ − c σ_n) / (c σ_n)) ∈ [0, 1]

(σ the quintic smoothstep: ζ = 0 up to c σ_n, 1 from 2 c σ_n on, C² between), in
view; out of view (no image, no image noise) ζ = 1. σ_n = 0 switches it off
(ζ ≡ 1). What it does to V is in docs/theory.md ("Noise"): V̇ = −D + (1 − ζ)·(the
terms the scaled laws cancel), so V decreases wherever the laws act and may rise only
inside the dead zone, where the image error is below 2 c σ_n: the error is
uniformly ultimately bounded instead of converging. Why (29) only by default: with
a 30 Hz camera and 0.01 V noise it is (29) that drifts (its filtered q̂¨_r is a lagged
derivative of the noisy q̂˙_r, so its regressor is correlated with the noise in ŝ),
while gating (30)–(31) too left θ̂_k to move only on the noise's large excursions,
a biased sample, and tracked worse (docs/reliability.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from numba import njit

from .errors import ConfigError
from .regions import smoothstep5
from .regressors import depth_features, gram2, jacobian_estimate, kinematic_regressor, tip_velocity_basis

# the regressors' kernels inlined where the step's projection calls them (numba's inline="always" on the same
# source, as rfc.law._inlined): no incref/decref of their array arguments at each call
_gram2_i, _jacobian_estimate_i, _kinematic_regressor_i, _tip_velocity_basis_i = (
    njit(inline="always")(k.py_func) for k in (gram2, jacobian_estimate, kinematic_regressor, tip_velocity_basis))

FORMS = ("scaled", "raw")


def benedict_bordner_beta(alpha: float) -> float:
    """β = α²/(2 − α): the velocity gain of the α–β observer for the position gain α (Benedict–Bordner;
    :func:`alpha_beta_update`)."""
    if not (math.isfinite(alpha) and 0.0 < alpha <= 1.0):
        raise ConfigError("controller.observer_gain", alpha, "a number in (0, 1]")
    return alpha * alpha / (2.0 - alpha)


def auto_velocity_gain(alpha: float) -> float:
    """``controller.observer_velocity_gain = "auto"``: β = (1 − α) α²/(2 − α), Benedict–Bordner's gain
    (:func:`benedict_bordner_beta`) weighted by the share 1 − α of a frame's residual that the position update
    leaves: what b̂ is there to remove is the position-only observer's lag T (1 − α)/α |ẋ − Ẑ⁻¹Ĵq̇|, which
    vanishes as α → 1 (no declared noise: each frame taken as it is), and so does this β, continuously.

    Measured (issue #16): at high α the full Benedict–Bordner β lets b̂ follow the loop's own frame-rate
    motion. Fault-set draw 67 (37 Hz, α = 0.86): β = 0.66 stalled (0.042 V), β = 0 tracked (0.0039 V), this
    β = 0.09 tracked (0.0031 V); draw 12 (49 Hz, α = 0.90): peak torque 1.01 → 0.67 of the effort limit;
    draw 18 (40 Hz, α = 0.28): tracked with either, peak 0.84 → 1.12. On the paper run at 30 Hz without
    noise (α = 1) the dead-beat α = β = 1 made the mean |x̂ − x| over the first 3 s 0.57 of the held
    frame's (0.32 without b̂)."""
    if not (math.isfinite(alpha) and 0.0 < alpha <= 1.0):
        raise ConfigError("controller.observer_gain", alpha, "a number in (0, 1]")
    return (1.0 - alpha) * benedict_bordner_beta(alpha)
DEAD_ZONE_LAWS = ("dynamic", "all")


def nominal_magnitudes(theta0: np.ndarray, floor: float = 0.05) -> np.ndarray:
    """s_i = max(|θ_i(0)|, floor · max_j |θ_j(0)|) (1 where everything is zero)."""
    a = np.abs(np.asarray(theta0, float))
    top = float(a.max()) if a.size else 0.0
    if top == 0.0:
        return np.ones_like(a)
    return np.maximum(a, floor * top)


def kinematic_magnitudes(theta_k0: np.ndarray, depth_row: np.ndarray, image_scale: float = 1.0,
                         floor: float = 0.05) -> np.ndarray:
    """s_i of θ_k: :func:`nominal_magnitudes`, with the floor of the entries of Π's depth row π₃
    (``depth_row``: θ_k index 12 i + 4 j + k with i = 2, unit-free) divided by ``image_scale``
    (the same as :func:`nominal_magnitudes` for the PSD, ``image_scale`` = 1)."""
    s = nominal_magnitudes(theta_k0, floor)
    if image_scale == 1.0:
        return s
    a = np.abs(np.asarray(theta_k0, float))
    top = float(a.max()) if a.size else 0.0
    if top == 0.0:
        return s
    depth_row = np.asarray(depth_row, bool)
    return np.where(depth_row, np.maximum(a, floor * top / float(image_scale)), s)


@dataclass
class GainScales:
    """The normalisations of the scaled form: L_X = γ_X · N_X (each N_X diagonal)."""

    N_d: np.ndarray
    N_k: np.ndarray
    N_z: np.ndarray
    report: dict


#: The nominal motion's smallest image speed, in mean task half-widths b̄ per second (0.23 V/s on the paper's
#: regions, below its circle's 0.28 V/s: the paper's gains are unchanged; issue #16).
MIN_IMAGE_SPEED = 0.1


def trajectory_speed(trajectory) -> float:
    """The trajectory's peak image speed max|ẋ_v| (image units/s; a circle's r|ω|)."""
    speed = getattr(trajectory, "peak_speed", None)
    if speed is None:
        from .trajectory import compile_trajectory

        speed = compile_trajectory(trajectory).peak_speed
    return float(speed)


def gain_scales(known, kin, base_d, theta_d0, theta_k0, theta_z0, Pi_nominal, p_nominal, regions, trajectory,
                k_p: float, alpha_x: float, seed: int = 0, samples: int = 64,
                image_scale: float = 1.0) -> GainScales:
    """N_d, N_k, N_z of the scaled form from nominal knowledge only (see the module docstring).

    Args: the known arm (:class:`rfc.robot.RobotModel`), its kinematic regressors and
    dynamic base reduction, θ̂(0) in base coordinates, the *nominal* camera Π (3×4) and
    tool offset (m), the image regions and trajectory, k_p, α_x and a seed;
    ``image_scale``: the nominal camera's :attr:`rfc.camera.PinholeCamera.image_scale`
    (1 for the PSD). The depth row π₃ of Π is unit-free while its two image rows are in
    image units, so the floor of :func:`nominal_magnitudes` (a fraction of the largest
    |θ̂_k|, an image-row entry) is divided by it for the depth row's θ_k entries
    (:func:`kinematic_magnitudes`): in px the floor would otherwise be 64² times
    too large for them against the PSD (docs/config.md, "Image units").
    """
    rng = np.random.default_rng(seed)
    n = known.nv
    Pi = np.asarray(Pi_nominal, float)
    p = np.asarray(p_nominal, float)
    b_bar = float(np.mean(np.concatenate([regions.xb_plus - np.asarray(trajectory.centre),
                                          np.asarray(trajectory.centre) - regions.xb_minus])))
    # image speed of the nominal motion (image units/s): the trajectory's, at least MIN_IMAGE_SPEED b̄ per second
    v_ref = max(trajectory_speed(trajectory), MIN_IMAGE_SPEED * b_bar)
    G = np.empty((3, 4))
    phi = np.empty(13)
    Yk = np.empty((2, kin.n_k))
    Yk_all = np.empty((2, 36))
    yk, yz, yd, qds, Zs = [], [], [], [], []
    thk0_full = kin.embed_k(theta_k0)
    tries = 0
    while len(yk) < samples and tries < 20 * samples:
        tries += 1
        q = known.random_state(rng)[0]
        r, R, Jr, Jw = known.kinematics(q)
        rt = r + R @ p
        h = Pi @ np.append(rt, 1.0)
        if not h[2] > 0:
            continue
        Z = h[2]
        x = np.clip(h[:2] / Z, regions.x_E - regions.a, regions.x_E + regions.a)
        qd = rng.normal(size=n)
        tip_velocity_basis(R, Jr, Jw, qd, G)
        kinematic_regressor(x, G, np.arange(36), Yk_all)
        xdot = (Yk_all @ thk0_full) / Z  # nominal image velocity
        sp = float(np.linalg.norm(xdot))
        if not sp > 1e-12:
            continue
        qd *= v_ref / sp
        xdot *= v_ref / sp
        tip_velocity_basis(R, Jr, Jw, qd, G)
        kinematic_regressor(x, G, kin.idx_k, Yk)
        yk.append(Yk.copy())
        depth_features(r, R, phi)
        yz.append(np.outer(xdot, phi[kin.idx_z]))
        vd = 0.3 * np.asarray(known.velocity_limit, float) * rng.uniform(-1.0, 1.0, n)
        ad = 0.3 * np.asarray(known.effort_limit, float) / np.diag(known.mass_matrix(q)) * rng.uniform(-1.0, 1.0, n)
        yd.append(known.regressor(q, vd, vd, ad)[:, base_d.independent])
        qds.append(qd)
        Zs.append(Z)
    if not yk:
        raise ValueError("no joint configuration puts the nominal tool tip in front of the nominal camera")
    s_z, s_d = (nominal_magnitudes(t) for t in (theta_z0, theta_d0))
    s_k = kinematic_magnitudes(theta_k0, np.asarray(kin.idx_k) >= 24, image_scale)

    def col_rms(Ys, s):
        Y = np.stack(Ys)  # (samples, rows, cols)
        return float(np.sqrt(np.mean(np.sum(Y ** 2, axis=1) * s[None, :] ** 2)))

    Z_bar = float(np.mean(Zs))
    e_kz = k_p * alpha_x * regions.k_T / b_bar / Z_bar
    vlim = np.asarray(known.velocity_limit, float)
    e_d = 0.1 * float(np.sqrt(np.mean(vlim ** 2)))
    y_k, y_z, y_d = col_rms(yk, s_k), col_rms(yz, s_z), col_rms(yd, s_d)
    report = {"samples": len(yk), "image_speed": v_ref, "e_ref_kz": e_kz, "e_ref_d_rad_s": e_d,
              "y_rms_k": y_k, "y_rms_z": y_z, "y_rms_d": y_d, "nominal_depth_m": Z_bar}
    return GainScales(np.diag(s_d ** 2 / (y_d * e_d)), np.diag(s_k ** 2 / (y_k * e_kz)),
                      np.diag(s_z ** 2 / (y_z * e_kz)), report)


@dataclass
class DeadZone:
    """The dead zone of the module docstring: ζ(‖x̂ − x_d‖) for the declared noise level.

    Args:
        noise_level: σ_n, the declared standard deviation of the image noise per
            coordinate (image units); 0 switches the dead zone off.
        width: c, the multiple of σ_n below which the gated laws stop (full rate from 2 c σ_n).
        laws: ``"dynamic"`` (default): ζ scales (29) only; ``"all"``: (29)–(31).
    """

    noise_level: float = 0.0
    width: float = 3.0
    laws: str = "dynamic"

    def __post_init__(self):
        if self.laws not in DEAD_ZONE_LAWS:
            raise ConfigError("adaptation.dead_zone_laws", self.laws, "one of " + ", ".join(map(repr, DEAD_ZONE_LAWS)))

    @property
    def threshold(self) -> float:
        """c σ_n (image units): ζ = 0 up to here, 1 from twice this on."""
        return self.width * self.noise_level

    def factor(self, x, x_d) -> float:
        """ζ ∈ [0, 1] for the estimated image position x̂ and the desired x_d (image units)."""
        e0 = self.threshold
        if not e0 > 0.0:
            return 1.0
        e = float(np.hypot(x[0] - x_d[0], x[1] - x_d[1]))
        return smoothstep5((e - e0) / e0)[0]


class Projection:
    """Projection of θ̂_k, θ̂_z onto the convex sets of the module docstring (metric L⁻¹).

    Args:
        kin: :class:`rfc.regressors.KinematicRegressors`.
        theta_k0, theta_z0: the nominal estimates (base coordinates).
        L_k, L_z: the adaptation gains (a zero matrix switches that projection off).
        depth_floor: ρ_Z, Z_min(q) = ρ_Z Ẑ(q, θ̂_z(0)) (0 < ρ_Z < 1).
        jacobian_margin: ε > 0, the smallest λ_min(sym(Ĵ Ĵ₀⁺)) allowed.
        jacobian_ceiling: E > ε, the largest λ_max(sym(Ĵ Ĵ₀⁺)) allowed (0: no ceiling).
    """

    def __init__(self, kin, theta_k0, theta_z0, L_k, L_z, depth_floor: float = 0.5,
                 jacobian_margin: float = 0.1, iterations: int = 6, jacobian_ceiling: float = 0.0):
        self.kin = kin
        self.theta_k0 = np.asarray(theta_k0, float)
        self.theta_z0 = np.asarray(theta_z0, float)
        self.L_k, self.L_z = L_k, L_z
        self.on_k, self.on_z = bool(L_k.any()), bool(L_z.any())
        self.depth_floor = float(depth_floor)
        self.eps = float(jacobian_margin)
        self.ceiling = float(jacobian_ceiling)
        if self.ceiling != 0.0 and not self.ceiling > self.eps:
            raise ConfigError("adaptation.jacobian_ceiling", jacobian_ceiling,
                              f"0 (none) or a number > adaptation.jacobian_margin = {self.eps}")
        self.iterations = int(iterations)
        self._phi = np.empty(13)
        self._work = np.empty(13 + 2 * kin.n_z)
        self._G = np.empty((3, 4))
        self._Yk = np.empty((2, kin.n_k))

    def depth(self, theta_z: np.ndarray, r, R) -> bool:
        """Project θ̂_z (in place) onto φᵀθ_z ≥ ρ_Z φᵀθ̂_z(0); True if it moved."""
        if not self.on_z:
            return False
        return bool(_project_depth(theta_z, np.asarray(r, float), np.asarray(R, float), self.kin.idx_z,
                                   self.theta_z0, self.L_z, self.depth_floor, self._work))

    def jacobian_basis(self, x, R, Jr, Jw) -> np.ndarray:
        """A (n_k, 2, n): ∂Ĵ/∂θ_i for each base parameter i at image point x."""
        A = np.empty((self.kin.n_k, 2, Jr.shape[1]))
        _jacobian_basis(np.asarray(x, float), R, Jr, Jw, self.kin.idx_k, self._G, self._Yk, A)
        return A

    def jacobian(self, theta_k: np.ndarray, x, R, Jr, Jw) -> bool:
        """Project θ̂_k (in place) onto ε ≤ λ(sym(Ĵ Ĵ₀⁺)) ≤ E; True if it moved (one compiled kernel)."""
        if not self.on_k:
            return False
        A = self.jacobian_basis(x, R, Jr, Jw)
        return bool(_project_jacobian(theta_k, self.theta_k0, A, self.L_k, self.eps, self.iterations, self.ceiling))

    def margin(self, theta_k: np.ndarray, x, R, Jr, Jw) -> float:
        """λ_min(sym(Ĵ(θ_k) Ĵ₀⁺)) at image point x (for tests and reports)."""
        A = self.jacobian_basis(np.asarray(x, float), R, Jr, Jw)
        J0 = np.tensordot(self.theta_k0, A, axes=1)
        J = np.tensordot(np.asarray(theta_k, float), A, axes=1)
        M = J @ J0.T @ np.linalg.inv(J0 @ J0.T)
        return float(np.linalg.eigvalsh(0.5 * (M + M.T))[0])


@njit(cache=True, inline="always")  # inlined: no incref/decref of its arrays a step (rfc.law._inlined)
def _project_depth(theta_z, r, R, idx_z, theta_z0, L_z, depth_floor, W):
    """The depth projection of :meth:`Projection.depth` on θ_z (in place; one compiled
    kernel, also called by the controller's step kernel); returns True if θ_z moved.
    ``W``: work, at least 13 + 2 n_z."""
    phi = W[:13]
    depth_features(r, R, phi)
    nz = idx_z.shape[0]
    f = W[13:13 + nz]
    z0 = 0.0
    z = 0.0
    for i in range(nz):
        f[i] = phi[idx_z[i]]
        z0 += f[i] * theta_z0[i]
        z += f[i] * theta_z[i]
    gap = depth_floor * z0 - z
    if gap <= 0.0:
        return False
    Lf = W[13 + nz:13 + 2 * nz]
    Lf[:] = 0.0
    den = 0.0
    for i in range(nz):
        for j in range(nz):
            Lf[i] += L_z[i, j] * f[j]
        den += f[i] * Lf[i]
    k = gap / den
    for i in range(nz):
        theta_z[i] += Lf[i] * k
    return True


@njit(cache=True)
def _jacobian_basis(x, R, Jr, Jw, idx_k, G, Yk, A):
    """A[i, :, c] = Y_k(x, q, e_c)[:, i]: the columns of ∂Ĵ/∂θ_i (Ĵ q̇ = Y_k θ_k for every q̇)."""
    _jacobian_basis_w(x, R, Jr, Jw, idx_k, G, Yk, A, np.zeros(Jr.shape[1]))


@njit(cache=True, inline="always")  # inlined in rfc.law's step: no allocation, no incref/decref of its arrays
def _jacobian_basis_w(x, R, Jr, Jw, idx_k, G, Yk, A, e):
    """:func:`_jacobian_basis` with its unit vector ``e`` (n) given: the step kernel's form (allocates nothing)."""
    n = Jr.shape[1]
    for c in range(n):
        for d in range(n):
            e[d] = 0.0
        e[c] = 1.0
        _tip_velocity_basis_i(R, Jr, Jw, e, G)
        _kinematic_regressor_i(x, G, idx_k, Yk)
        for i in range(Yk.shape[1]):
            A[i, 0, c] = Yk[0, i]
            A[i, 1, c] = Yk[1, i]


@njit(cache=True)
def _min_eig_sym2(a, b, d):
    """Smallest eigenvalue of [[a, b], [b, d]] and its unit eigenvector."""
    h = 0.5 * (a - d)
    r = np.sqrt(h * h + b * b)
    lam = 0.5 * (a + d) - r
    # (A − λI) v = 0: v ∝ (b, λ − a) or (λ − d, b), whichever is better conditioned
    v0, v1 = b, lam - a
    w0, w1 = lam - d, b
    if v0 * v0 + v1 * v1 < w0 * w0 + w1 * w1:
        v0, v1 = w0, w1
    nv = np.sqrt(v0 * v0 + v1 * v1)
    if nv == 0.0:
        return lam, 1.0, 0.0
    return lam, v0 / nv, v1 / nv


_min_eig_sym2_i = njit(inline="always")(_min_eig_sym2.py_func)


@njit(cache=True)
def _project_jacobian(theta, theta0, A, L, eps, iterations, ceiling=0.0):
    """The Jacobian projection of :class:`Projection` on θ (in place); returns True if θ moved.

    B_i = sym(A_i Ĵ₀⁺), M(θ) = Σ θ_i B_i; while λ_min(M) < ε, project θ in the L⁻¹
    metric onto the supporting half-space λ(θ) + ∇λᵀ(θ' − θ) ≥ ε, ∇λ_i = vᵀ B_i v; then, with a
    ceiling E > 0, while λ_max(M) > E, onto λ_max(θ) + ∇λ_maxᵀ(θ' − θ) ≤ E (λ_max is convex, so that
    half-space contains {λ_max ≤ E}: the set ε ≤ λ(M) ≤ E is convex and the step non-expansive).
    """
    nk, _, n = A.shape
    return _project_jacobian_w(theta, theta0, A, L, eps, iterations, ceiling, np.zeros((2, n)), np.empty((n, 2)),
                               np.empty((nk, 3)), np.empty(nk), np.empty(nk))


@njit(cache=True, inline="always")  # inlined in rfc.law's step: no allocation, no incref/decref of its arrays
def _project_jacobian_w(theta, theta0, A, L, eps, iterations, ceiling, J0, P, B, grad, Lg):
    """:func:`_project_jacobian` with its work arrays given (the step kernel's form, allocates nothing):
    ``J0`` (2, n) Ĵ₀, ``P`` (n, 2) Ĵ₀⁺, ``B`` (n_k, 3) the B_i, ``grad`` and ``Lg`` (n_k) ∇λ and L ∇λ.
    The same operations in the same order (L ∇λ by the same BLAS gemv)."""
    nk, _, n = A.shape
    J0[:, :] = 0.0
    for i in range(nk):
        for r in range(2):
            for c in range(n):
                J0[r, c] += theta0[i] * A[i, r, c]
    g00, g01, g11 = _gram2_i(J0)
    det = g00 * g11 - g01 * g01
    if not det > 0.0:
        return False
    # Ĵ₀⁺ = Ĵ₀ᵀ (Ĵ₀ Ĵ₀ᵀ)⁻¹ (n × 2)
    for c in range(n):
        P[c, 0] = (J0[0, c] * g11 - J0[1, c] * g01) / det
        P[c, 1] = (-J0[0, c] * g01 + J0[1, c] * g00) / det
    for i in range(nk):  # (00, 01, 11) of each symmetric 2×2 B_i
        m00 = 0.0
        m01 = 0.0
        m10 = 0.0
        m11 = 0.0
        for c in range(n):
            m00 += A[i, 0, c] * P[c, 0]
            m01 += A[i, 0, c] * P[c, 1]
            m10 += A[i, 1, c] * P[c, 0]
            m11 += A[i, 1, c] * P[c, 1]
        B[i, 0] = m00
        B[i, 1] = 0.5 * (m01 + m10)
        B[i, 2] = m11
    moved = False
    for _ in range(iterations):
        a = 0.0
        b = 0.0
        d = 0.0
        for i in range(nk):
            a += theta[i] * B[i, 0]
            b += theta[i] * B[i, 1]
            d += theta[i] * B[i, 2]
        lam, v0, v1 = _min_eig_sym2_i(a, b, d)
        if lam >= eps - 1e-12:
            if not ceiling > 0.0:
                break
            top = a + d - lam  # λ_max(M)
            if top <= ceiling + 1e-12:
                break
            _, v0, v1 = _min_eig_sym2_i(-a, -b, -d)  # the eigenvector of λ_max(M)
            if not _eigen_step_w(theta, B, L, grad, Lg, v0, v1, top - ceiling, -1.0):
                break
            moved = True
            continue
        if not _eigen_step_w(theta, B, L, grad, Lg, v0, v1, eps - lam, 1.0):
            break
        moved = True
    return moved


@njit(cache=True)
def _eigen_step(theta, B, L, grad, v0, v1, gap, sign):
    """One step of :func:`_project_jacobian` (in place): θ += sign · L ∇λ · gap / (∇λᵀ L ∇λ), ∇λ_i = vᵀ B_i v
    for the unit eigenvector v = (v0, v1) of M(θ); sign +1 raises λ_min to ε, −1 lowers λ_max to E by
    ``gap``. False (θ unchanged) when ∇λᵀ L ∇λ is not positive."""
    return _eigen_step_w(theta, B, L, grad, np.empty(theta.shape[0]), v0, v1, gap, sign)


@njit(cache=True, inline="always")
def _eigen_step_w(theta, B, L, grad, Lg, v0, v1, gap, sign):
    """:func:`_eigen_step` with L ∇λ into ``Lg`` (n_k): ``np.dot(L, grad, Lg)`` is the BLAS gemv of ``L @ grad``
    (numba's ``L @ grad`` allocates its result and calls the same ``np.dot(L, grad, out)``)."""
    nk = theta.shape[0]
    for i in range(nk):
        grad[i] = v0 * v0 * B[i, 0] + 2.0 * v0 * v1 * B[i, 1] + v1 * v1 * B[i, 2]
    np.dot(L, grad, Lg)
    den = 0.0
    for i in range(nk):
        den += grad[i] * Lg[i]
    if not den > 0.0:
        return False
    step = gap / den
    for i in range(nk):
        theta[i] += sign * Lg[i] * step
    return True


@njit(cache=True, inline="always")  # inlined: no incref/decref of its arrays a step (rfc.law._inlined)
def _rate_factor(dtheta, theta0, rate_limit, idx_k, image_scale):
    """ρ = min(1, r̄ / max_i |θ̂˙_i| / s_i) ∈ (0, 1]: the factor that bounds the relative rate of an estimate
    (``adaptation.rate_limit`` = r̄, 1/s; s_i = :func:`kinematic_magnitudes` of θ̂_k(0): the scaled form's own
    s_i, whose floor for the entries of Π's unit-free depth row π₃ (``idx_k`` ≥ 24, the full θ_k indices of
    the base columns) is divided by the nominal camera's ``image_scale``: for a pixel camera the floor of
    the image rows' px-sized entries would otherwise be 64 × too large for them and leave their rate
    unbounded; for the PSD, ``image_scale`` = 1, the same as :func:`nominal_magnitudes`); 1 when r̄ ≤ 0.

    Why (issue #16, the fault set's torque_limit runs): (30) moves θ̂_k at k_p α_x L_k Y_kᵀ Ẑ⁻¹ Δε_x, and Y_k
    grows with the image speed: a tip that enters the view at 10 V/s (35 × the scaled form's reference speed)
    with the image error of the view's edge moved θ̂_k by 450 of its nominal magnitudes per second, Ĵ went from
    σ_min²/σ_max² = 0.13 to 0.004 in 25 ms, and q̂˙_r = Ĵ⁺(…) and the torque followed (4 × the effort limit).
    Scaling the step by ρ keeps its direction (the gradient of V's cross term) and only bounds its length, so
    θ̂_k and Ĵ(θ̂_k) are Lipschitz in time with the constant r̄ s_i; what ρ < 1 leaves uncancelled in V̇,
    (1 − ρ) × the law's cross term, goes to the energy oracle like the dead zone's (mod_k, mod_z)."""
    if not rate_limit > 0.0:
        return 1.0
    n = theta0.shape[0]
    top = 0.0
    for i in range(n):
        a = abs(theta0[i])
        if a > top:
            top = a
    worst = 0.0
    for i in range(n):
        floor = 0.05 * top
        if image_scale != 1.0 and idx_k[i] >= 24:
            floor = floor / image_scale
        s = max(abs(theta0[i]), floor)
        if s == 0.0:
            s = 1.0
        r = abs(dtheta[i]) / s
        if r > worst:
            worst = r
    if worst <= rate_limit:
        return 1.0
    return rate_limit / worst


def rate_magnitudes(theta_k0, idx_k, image_scale: float = 1.0) -> np.ndarray:
    """The s_i that :func:`_rate_factor` computes from θ̂_k(0) at each call, computed once (rfc.controller packs
    them into P's ``rate_s`` for :func:`_rate_factor_s`): :func:`kinematic_magnitudes` with the depth row
    ``idx_k`` ≥ 24, the same floating-point operations in the same order (so ρ is the same bit for bit)."""
    return kinematic_magnitudes(np.asarray(theta_k0, float), np.asarray(idx_k) >= 24, image_scale)


@njit(cache=True, inline="always")  # inlined in rfc.law's step
def _rate_factor_s(dtheta, s, rate_limit):
    """:func:`_rate_factor` with its magnitudes ``s`` given (:func:`rate_magnitudes`, computed once at packing
    instead of at every seen step): ρ = min(1, r̄ / max_i |θ̂˙_i| / s_i); 1 when r̄ ≤ 0. The division by s_i is
    kept (not a product with 1/s_i, which would round differently)."""
    if not rate_limit > 0.0:
        return 1.0
    worst = 0.0
    for i in range(s.shape[0]):
        r = abs(dtheta[i]) / s[i]
        if r > worst:
            worst = r
    if worst <= rate_limit:
        return 1.0
    return rate_limit / worst


@njit(cache=True)
def conditioning(J):
    """σ_min²/σ_max² of a 2×n matrix (Ĵ): det(ĴĴᵀ)/λ_max(ĴĴᵀ)², as the law's ``cond_J``; 0 for a zero Ĵ."""
    g00, g01, g11 = gram2(J)
    det = g00 * g11 - g01 * g01
    disc = np.sqrt(max(0.0, 0.25 * (g00 - g11) ** 2 + g01 * g01))
    lmax = 0.5 * (g00 + g11) + disc
    return (det / lmax) / lmax if lmax > 0.0 else 0.0


@njit(cache=True)
def _step_conditioning(x, R, Jr, Jw, thk_full, idx_k, dthk, h):
    """σ_min²/σ_max² of Ĵ(θ̂_k + h θ̂˙_k) at image point x (θ̂˙_k = ``dthk`` in base coordinates, θ̂_k embedded
    in ``thk_full``): whether the step h θ̂˙_k moves Ĵ toward rank loss (the conditioned rate bound of
    rfc.law.integrate_estimates, ``adaptation.rate_conditioning``)."""
    return _step_conditioning_w(x, R, Jr, Jw, thk_full, idx_k, dthk, h, np.empty(thk_full.shape[0]),
                                np.empty((2, Jr.shape[1])))


@njit(cache=True, inline="always")  # inlined in rfc.law's step: no allocation
def _step_conditioning_w(x, R, Jr, Jw, thk_full, idx_k, dthk, h, th, J):
    """:func:`_step_conditioning` with its work given: ``th`` (as ``thk_full``), ``J`` (2, n)."""
    th[:] = thk_full
    for c in range(idx_k.shape[0]):
        th[idx_k[c]] += h * dthk[c]
    _jacobian_estimate_i(x, R, Jr, Jw, th, J)
    g00, g01, g11 = _gram2_i(J)  # conditioning(J), inlined
    det = g00 * g11 - g01 * g01
    disc = np.sqrt(max(0.0, 0.25 * (g00 - g11) ** 2 + g01 * g01))
    lmax = 0.5 * (g00 + g11) + disc
    return (det / lmax) / lmax if lmax > 0.0 else 0.0


@njit(cache=True)
def alpha_beta_update(b, r0, r1, beta, elapsed):
    """The velocity half of the α–β observer of x̂ (rfc.controller.observe; docs/theory.md, "Noise"):
    b̂ ← b̂ + β r / Δt at a fresh frame, r = x_m − x̂⁻ the frame's residual (after the prediction
    x̂⁻ = x̂ + Σ dt (Ẑ⁻¹Ĵq̇ + b̂)), Δt = ``elapsed`` the time since the last fresh frame (a lost frame
    lengthens it). b̂ estimates the persistent part of the prediction's error ẋ − Ẑ⁻¹Ĵq̇, which the
    position-only observer follows with the lag T (1 − α)/α |ẋ − Ẑ⁻¹Ĵq̇| (0.8 V on a tip that entered
    a 40 Hz view at 4 V/s with α = 0.15).

    With a constant velocity error and frames every T the error e = x̂ − x, ε_b = b̂ − (ẋ − Ẑ⁻¹Ĵq̇)
    obeys [e; T ε_b]⁺ = [[1 − α, 1 − α], [−β, 1 − β]] [e; T ε_b], characteristic polynomial
    z² + (α + β − 2) z + (1 − α): stable for 0 < α ≤ 1, 0 < β < 4 − 2α, and both poles at 0 (dead-beat)
    for α = β = 1. Benedict–Bordner's β = α²/(2 − α) is ≤ 1 < 4 − 2α, so stable for every α ∈ (0, 1], and so is
    the design's :func:`auto_velocity_gain` (1 − α) α²/(2 − α), smaller still."""
    if beta > 0.0 and elapsed > 0.0:
        k = beta / elapsed
        b[0] += k * r0
        b[1] += k * r1
