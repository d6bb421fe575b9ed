"""The paper's stacked law for m feature points (issue #18): regressors and controller for m > 1 markers.

The tool carries m markers at unknown offsets p_a in the flange frame F (``tool.true_markers``, marker 1
the tip). Each marker's image x_a = (Π̄ (r + R_F p_a) + π)/Z_a, Z_a = π₃ᵀ(r + R_F p_a) + π₃₄, so with the
per-feature E(x) = [[1, 0, −x_h], [0, 1, −x_v]] and G(q, q̇) of :mod:`rfc.regressors` (ṙ_a = G p̄_a):

* x, x_d ∈ R^2m point after point; Ẑ = diag(ẑ_a I₂); Ĵ ∈ R^{2m×n}, its rows 2a, 2a + 1 Ĵ_a = E(x_a) Σ_k Θ̂_a,k Γ_k.
* θ_k (full, :data:`n_k_full` = 9 + 27 m entries): the camera's Π̄_ij shared by every marker (the p̄_0 = 1
  column, 9 entries), then per marker a the 27 products Π̄_ij p_a,k; Y_k (2m × n_k) stacks each marker's
  rows, so Y_k θ_k = Ẑ ẋ = J q̇ (eq. 7 stacked).
* θ_z (full, 4 + 9 m): π₃ⱼ, π₃₄ shared, then per marker π₃ⱼ p_a,k; Z_a = φ_aᵀ θ_z, φ_a = [r, 1, R_F entries of
  marker a], Y_z rows 2a, 2a+1 = ẋ_a φ_aᵀ (eq. 6 stacked).
* Both reduced to base parameters on the stacked regressor (:class:`rfc.base_params.BaseReduction`): what
  the image cannot tell apart (e.g. the common scale of Π̄ and π₃, a marker's offset along a joint axis that
  never turns) is dropped, the shared camera entries are estimated once for all markers.

The law (clock reference, spec 8.1), per step, with S_a the task ratios of (24) per feature:

    q̂˙_r = Ĵ^⊕ Ẑ ẋ_a − α_x Ĵᵀ Ẑ⁻¹ Δε_x − ᾱ_r J_rᵀ Δε_r,   Ĵ^⊕ → Ĵ⁺ = Ĵᵀ (Ĵ Ĵᵀ)⁻¹ deep inside,  ẋ_a = S g dx_d/dϑ   (2m ≤ n)
    τ = −k_p (α_x Ĵᵀ Ẑ⁻¹ Δε_x + ᾱ_r J_rᵀ Δε_r) − K_s ŝ + Y_d θ̂_d
    θ̂˙_d = −L_d Y_dᵀ ŝ,  θ̂˙_k = k_p α_x L_k Y_kᵀ Ẑ⁻¹ Δε_x,  θ̂˙_z = −k_p α_x L_z Y_zᵀ Ẑ⁻¹ Δε_x

With ``gains.weak_gain`` ≠ 0 the feedback part of q̂˙_r is −W u instead of −u (u = α_x ĴᵀẐ⁻¹Δε_x + ᾱ_r J_rᵀΔε_r, τ
unchanged): W = I + β w J̃ᵀ(J̃J̃ᵀ + λI)⁻²J̃, J̃ the seen rows of Ẑ⁻¹Ĵ weighted by g_a, w x_d's ramp, β and λ from the
nominal Ĵ₀ at the design's pose (:func:`weak_gain_design`); D gains k_p uᵀ(W − I)u (docs/theory.md, "A weak-direction
gain").

Δε_x stacks each feature's ∂(P_T + P_E)/∂x_a (eq. 16–18 per feature, summed potentials of eq. 21). A marker
the camera does not measure contributes nothing: its rows of Δε_x are zero (so are its rows' terms in u and
in the update laws). The clock and the confidence run at marker 1's (the tip's) rate g_1 = σ(−f_Er(x_1)/δ), as for
one point, so the fade and the seek follow the tip; the feed-forward is the continuous inverse of the seen rows,
Ĵ^⊕ Ẑ ẋ_a (:meth:`MarkerController.feed_forward`: each marker's rows activated by its region weight g_a; Ĵ_s⁺ Ẑ_s ẋ_a,s,
what the proof needs, when every g_a is 0 or 1). The feedback terms are continuous as markers enter and leave one by
one (Δε_x,a is 0 outside the external region), and so is the feed-forward (g_a is 0 before a marker leaves its
reference region; docs/theory.md, "m feature points").

Out of scope for m > 1 (refused by :func:`unsupported`, ConfigError naming the key): the paper's reference
law, the observer's prediction between frames and through losses (x̂ is the held measurement), declared
latency, the dead zone, the rate bound, the seek, the exact q̂¨_r and the Jacobian ceiling. The controller's
step is the compiled law of :mod:`rfc.law_m` (two kernels around the Pinocchio calls, in the Python loop
:class:`rfc.simulation.MarkerLoop`; ``sim.loop = "compiled"`` is refused); :meth:`MarkerController.step_markers_reference`
is the same law in plain numpy, the reference it is tested against (tests/test_law_m.py).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .base_params import BaseReduction
from .errors import ConfigError, DepthEstimateError, SingularJacobianError, TorqueLimitError
from . import law_m as _law_m
from .regions import cartesian_potential, external_potential, smoothstep5, task_potential, task_ratio, weight
from .redundancy import add_null_space, null_space_params
from .regressors import tip_velocity_basis
from .trajectory import CompiledTrajectory, compile_trajectory, table_eval

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_INV_2SQRT2 = 0.5 / np.sqrt(2.0)


def n_k_full(m: int) -> int:
    """Entries of the full stacked θ_k: 9 shared camera entries + 27 per marker."""
    return 9 + 27 * m


def n_z_full(m: int) -> int:
    """Entries of the full stacked θ_z: 4 shared depth entries + 9 per marker."""
    return 4 + 9 * m


def theta_k_stacked(Pi: np.ndarray, markers: np.ndarray) -> np.ndarray:
    """Full θ_k for a projection Π (3×4) and marker offsets (m, 3): [Π̄_ij], then per marker Π̄_ij p_a,k."""
    Pb = np.asarray(Pi, float)[:, :3]
    P = np.asarray(markers, float).reshape(-1, 3)
    return np.concatenate([Pb.reshape(-1)] + [np.einsum("ij,k->ijk", Pb, p).reshape(-1) for p in P])


def theta_z_stacked(Pi: np.ndarray, markers: np.ndarray) -> np.ndarray:
    """Full θ_z: [π₃₁, π₃₂, π₃₃, π₃₄], then per marker π₃ⱼ p_a,k (j row-major)."""
    Pi = np.asarray(Pi, float)
    P = np.asarray(markers, float).reshape(-1, 3)
    return np.concatenate([Pi[2, :3], [Pi[2, 3]]] + [np.outer(Pi[2, :3], p).reshape(-1) for p in P])


def gamma_basis(R, Jr, Jw) -> np.ndarray:
    """Γ (4, 3, n): Γ₀ = J_r, Γ_k = −[R_F e_k]× J_ω, so ṙ_a = Σ_k Γ_k q̇ p̄_a,k."""
    n = Jr.shape[1]
    out = np.empty((4, 3, n))
    out[0] = Jr
    for k in range(3):
        e = R[:, k]
        out[k + 1] = -np.cross(e[:, None], Jw, axis=0)
    return out


def signed_area(x) -> float:
    """The signed area of the image triangle of markers 1 -> 2 -> 3 (x stacked point after point, image units²;
    > 0 counter-clockwise). Its sign against the desired pattern's tells a mirrored view (issue #18)."""
    x = np.asarray(x, float)
    return 0.5 * float((x[2] - x[0]) * (x[5] - x[1]) - (x[4] - x[0]) * (x[3] - x[1]))


def mirror_factor(x, xd, seen, delta: float) -> float:
    """ρ of the mirror guard (issue #18, ``adaptation.mirror_guard`` = δ): smoothstep((A/A_d)/δ), the cubic
    3s² − 2s³ clipped to [0, 1], with A, A_d the signed areas (:func:`signed_area`) of the seen pattern x and the
    desired x_d; 1 when the guard is off (δ = 0), when one of markers 1, 2, 3 is not seen, or when A_d = 0.
    So ρ = 1 while A/A_d >= δ, 0 while the view is mirrored (A/A_d <= 0), continuous in x."""
    if not delta > 0.0 or len(seen) < 3 or not (seen[0] and seen[1] and seen[2]):
        return 1.0
    Ad = signed_area(xd)
    if Ad == 0.0:
        return 1.0
    s = (signed_area(x) / Ad) / delta
    if s >= 1.0:
        return 1.0
    if s <= 0.0:
        return 0.0
    return s * s * (3.0 - 2.0 * s)


def _E(x) -> np.ndarray:
    return np.array([[1.0, 0.0, -x[0]], [0.0, 1.0, -x[1]]])


class MarkerRegressors:
    """Y_k, Y_z, Ĵ, Ẑ of the stacked parameterization (module docstring), with the base reduction.

    Args:
        robot: the known model (:class:`rfc.robot.RobotModel`).
        m: markers (>= 1).
        image_range: image coordinates sampled to find the base columns (image units).
        samples, seed: the random (q, q̇, x) samples stacked for the reduction.
    """

    def __init__(self, robot, m: int, image_range=(-5.0, 5.0), samples: int = 200, seed: int = 0):
        self.robot, self.m = robot, int(m)
        rng = np.random.default_rng(seed)
        n = robot.nv
        G = np.empty((3, 4))
        rows_k, rows_z = [], []
        for _ in range(samples):
            q = robot.random_state(rng)[0]
            qd = rng.normal(size=n)
            x = rng.uniform(*image_range, size=2 * self.m)
            r, R, Jr, Jw = robot.kinematics(q)
            tip_velocity_basis(R, Jr, Jw, qd, G)
            rows_k.append(self.Y_k_full(x, G))
            rows_z.append(self.phi_full(r, R))
        self.base_k = BaseReduction.from_samples(np.vstack(rows_k))
        self.base_z = BaseReduction.from_samples(np.vstack(rows_z))
        self.idx_k = self.base_k.independent.astype(np.int64)
        self.idx_z = self.base_z.independent.astype(np.int64)

    @property
    def n_k(self) -> int:
        return self.base_k.n_base

    @property
    def n_z(self) -> int:
        return self.base_z.n_base

    def Y_k_full(self, x, G) -> np.ndarray:
        """The full stacked Y_k (2m × (9 + 27m)) at image points x (2m,) and G (3×4)."""
        m = self.m
        Y = np.zeros((2 * m, n_k_full(m)))
        for a in range(m):
            E = _E(x[2 * a:2 * a + 2])
            blk = np.einsum("ri,jk->rijk", E, G)  # (2, 3, 3, 4): E[r, i] G[j, k]
            Y[2 * a:2 * a + 2, :9] = blk[..., 0].reshape(2, 9)
            Y[2 * a:2 * a + 2, 9 + 27 * a:9 + 27 * (a + 1)] = blk[..., 1:].reshape(2, 27)
        return Y

    def phi_full(self, r, R) -> np.ndarray:
        """The full φ_a of every marker (m × (4 + 9m)): Z_a = φ_a θ_z."""
        m = self.m
        out = np.zeros((m, n_z_full(m)))
        out[:, :3] = r
        out[:, 3] = 1.0
        for a in range(m):
            out[a, 4 + 9 * a:4 + 9 * (a + 1)] = R.reshape(-1)
        return out

    def parameters(self, Pi, markers) -> tuple[np.ndarray, np.ndarray]:
        """(θ_k, θ_z) in base coordinates for a camera Π (3×4) and marker offsets (m, 3)."""
        return (self.base_k.reduce_parameters(theta_k_stacked(Pi, markers)),
                self.base_z.reduce_parameters(theta_z_stacked(Pi, markers)))

    def embed_k(self, theta_k_base) -> np.ndarray:
        full = np.zeros(n_k_full(self.m))
        full[self.idx_k] = theta_k_base
        return full

    def embed_z(self, theta_z_base) -> np.ndarray:
        full = np.zeros(n_z_full(self.m))
        full[self.idx_z] = theta_z_base
        return full

    def jacobian_rows(self, thk_full, x, Gam, a) -> np.ndarray:
        """Ĵ_a (2 × n), marker a's rows of Ĵ: E(x_a) Σ_k Θ̂_a,k Γ_k."""
        Th = np.empty((3, 3, 4))
        Th[:, :, 0] = thk_full[:9].reshape(3, 3)
        Th[:, :, 1:] = thk_full[9 + 27 * a:9 + 27 * (a + 1)].reshape(3, 3, 3)
        M = np.einsum("ijk,kjc->ic", Th, Gam)
        return _E(x[2 * a:2 * a + 2]) @ M

    def jacobian_basis_rows(self, x, Gam, a) -> np.ndarray:
        """∂Ĵ_a/∂θ_base (n_k, 2, n): marker a's rows of Ĵ are Σ_i θ_i A[i]."""
        n = Gam.shape[2]
        E = _E(x[2 * a:2 * a + 2])
        full = np.zeros((n_k_full(self.m), 2, n))
        blk = np.einsum("ri,kjc->ijkrc", E, Gam)  # (3, 3, 4, 2, n)
        full[:9] = blk[:, :, 0].reshape(9, 2, n)
        full[9 + 27 * a:9 + 27 * (a + 1)] = blk[:, :, 1:].reshape(27, 2, n)
        return full[self.idx_k]

    # --- plain evaluation from q (tests, the pre-flight)
    def J_hat(self, x, q, theta_k_base) -> np.ndarray:
        """The stacked Ĵ (2m × n) at image points x (2m,)."""
        r, R, Jr, Jw = self.robot.kinematics(np.asarray(q, float))
        Gam = gamma_basis(R, Jr, Jw)
        th = self.embed_k(theta_k_base)
        return np.vstack([self.jacobian_rows(th, np.asarray(x, float), Gam, a) for a in range(self.m)])

    def Z_hat(self, q, theta_z_base) -> np.ndarray:
        """Ẑ_a (m,) (m)."""
        r, R, _, _ = self.robot.kinematics(np.asarray(q, float))
        return self.phi_full(r, R)[:, self.idx_z] @ np.asarray(theta_z_base, float)

    def Y_k(self, x, q, qd) -> np.ndarray:
        """Y_k (2m × n_k) in base columns."""
        r, R, Jr, Jw = self.robot.kinematics(np.asarray(q, float))
        G = np.empty((3, 4))
        tip_velocity_basis(R, Jr, Jw, np.asarray(qd, float), G)
        return self.Y_k_full(np.asarray(x, float), G)[:, self.idx_k]


#: the marker controller's state record (its table lives in rfc.law_m, the kernels' own file: numba's cache keys on it)
STATE_M = _law_m.STATE_M


def unsupported(cfg: dict) -> None:
    """ConfigError for what the m > 1 law does not support yet (module docstring), naming the key and the fix."""
    c, ad, sim, cc = cfg["controller"], cfg["adaptation"], cfg["sim"], cfg["cartesian"]
    m = len(cfg["tool"]["true_markers"])
    fix = f"(with {m} markers, tool.true_markers: the stacked law of rfc.markers supports only this; docs/theory.md)"
    checks = [
        ("controller.reference", c["reference"], c["reference"] == "clock", "'clock'"),
        ("controller.latency_s", c["latency_s"], c["latency_s"] == 0, "0"),
        ("controller.hold_s", c["hold_s"], c["hold_s"] in (0, 0.0), "0 (no hold through losses; \"auto\" is a "
         "hold)"),
        ("adaptation.noise_level", ad["noise_level"], ad["noise_level"] == 0, "0 (no dead zone)"),
        ("adaptation.rate_limit", ad["rate_limit"], ad["rate_limit"] == 0, "0 (no rate bound)"),
        ("adaptation.jacobian_ceiling", ad["jacobian_ceiling"], ad["jacobian_ceiling"] in (0, "auto"),
         "0 or 'auto' (the default; no ceiling for m > 1: the projection keeps each marker's Ĵ_i)"),
        ("cartesian.seek", cc["seek"], not cc["seek"], "false"),
        ("sim.qr_dd", sim["qr_dd"], sim["qr_dd"] == "filtered", "'filtered'"),
        ("sim.loop", sim.get("loop", "python"), sim.get("loop", "python") != "compiled",
         "'python' or 'auto' (the compiled loop is for one feature point)"),
    ]
    for key, value, ok, allowed in checks:
        if not ok:
            raise ConfigError(key, value, f"{allowed} {fix}")


class MarkerController:
    """The stacked adaptive regional controller for m > 1 markers (module docstring).

    The same interface as :class:`rfc.controller.RegionalController` where the simulation needs it:
    :meth:`step_markers`, :meth:`reset`, :attr:`pre_record`, :attr:`post_record`, :attr:`records`,
    :meth:`record_layout`, the gains L_d, L_k, L_z, K_s and θ̂ views.
    """

    def __init__(self, robot, kin: MarkerRegressors, regions, box, trajectory, gains, theta_d0, theta_k0,
                 theta_z0, base_d, dt=1e-3, qr_dd_filter_s=0.02, jacobian_tol=1e-8, T_w=2.0, fade_s=0.0,
                 projection=None, torque_limit_factor=0.0, effort=None, null_space_gain=0.0, null_space_margin=0.25,
                 null_space_band=0.5, reference=False):
        from .controller import _spd

        self.robot, self.kin, self.regions, self.box, self.gains = robot, kin, regions, box, gains
        self.m = kin.m
        n = robot.nv
        self.n = n
        if 2 * self.m > n:
            raise ConfigError("tool.true_markers", f"{self.m} markers", f"at most n/2 = {n // 2} markers on this "
                              f"{n}-joint arm (2m <= n: Ĵ⁺ = Ĵᵀ(ĴĴᵀ)⁻¹ needs 2m <= n; with 2m > n Ĵ has more rows "
                              "than joints and the least-squares form is not implemented): remove markers")
        if not isinstance(trajectory, CompiledTrajectory):
            trajectory = compile_trajectory(trajectory)
        if trajectory.width != 2 * self.m:
            raise ConfigError("trajectory", f"width {trajectory.width}", f"a trajectory of 2m = {2 * self.m} image "
                              f"coordinates ({self.m} markers, tool.true_markers)")
        self.trajectory = trajectory
        self.x_c = np.asarray(trajectory.centre, float)
        self.dt, self.qr_dd_filter_s, self.jacobian_tol = float(dt), float(qr_dd_filter_s), float(jacobian_tol)
        self.T_w, self.T_c = float(T_w), float(fade_s)
        self.base_d, self.idx_d = base_d, base_d.independent
        self.K_s = _spd("gains.K_s", gains.K_s, n)
        self.L_d = _spd("gains.L_d", gains.L_d, base_d.n_base, allow_zero=True)
        self.L_k = _spd("gains.L_k", gains.L_k, kin.n_k, allow_zero=True)
        self.L_z = _spd("gains.L_z", gains.L_z, kin.n_z, allow_zero=True)
        self.theta_d0 = np.asarray(theta_d0, float).copy()
        self.theta_k0 = np.asarray(theta_k0, float).copy()
        self.theta_z0 = np.asarray(theta_z0, float).copy()
        self._projection = projection  # a MarkerProjection or None
        self._reference = bool(reference)
        self.torque_limit_factor = float(torque_limit_factor)
        self.effort = np.array(robot.effort_limit if effort is None else effort, float).reshape(-1)
        self.seek = None
        self.set_null_space(null_space_gain, null_space_margin, null_space_band)
        self.set_weak_gain(0.0, 1.0)
        self.set_mirror_guard(0.0)
        self.dims = {"m": self.m, "n": n, "nd": base_d.n_base, "nk": kin.n_k, "nz": kin.n_z, "nkf": n_k_full(self.m)}
        self._slots = STATE_M.slots(self.dims)
        self._S = np.zeros(STATE_M.total(self.dims))
        self._v = {k: self._S[o:o + s] for k, (o, s) in self._slots.items()}
        names = STATE_M.names
        pre = [k for k in names if STATE_M.row(k).logged == "pre"]
        post = [k for k in names if STATE_M.row(k).logged == "post"]
        self._pre = (self._slots[pre[0]][0], sum(self._slots[pre[-1]]))
        self._post = (self._slots[post[0]][0], sum(self._slots[post[-1]]))
        self._xv = np.empty(4 * self.m)
        self._kernel = None  # (P, I, the step closure) of the compiled law, packed by reset() and a new projection
        self.reset()

    state_layout = STATE_M

    def set_null_space(self, gain: float, margin: float = 0.25, band: float = 0.5) -> None:
        """The posture term of :mod:`rfc.redundancy` (k_null = ``gain`` rad/s, 0: off; μ = ``margin``; δ_N = ``band``):
        the known arm's URDF limits per joint (±inf for a continuous joint: no cost) and the packed constants."""
        robot = self.robot
        qi = np.zeros(self.n, np.int64)
        for j in range(1, robot.model.njoints):
            jm = robot.model.joints[j]
            for k in range(jm.nv):
                qi[jm.idx_v + k] = jm.idx_q + k
        lo = np.asarray(getattr(robot, "angle_lower", np.full(self.n, -np.inf)), float).copy()
        hi = np.asarray(getattr(robot, "angle_upper", np.full(self.n, np.inf)), float).copy()
        prm = null_space_params(float(gain), float(margin), float(band), self.T_c, self.T_w, self.regions, self.box)
        self.null_space = (qi, lo, hi, prm)
        self.null_space_gain = float(gain)
        self.posture_cost = 0.0
        self._kernel = None  # the compiled law's closure holds the constants: built again at the next step

    def set_weak_gain(self, beta: float, lam: float = 1.0, basis: str = "estimate",
                      activation: str = "per_marker") -> None:
        """The weak-direction metric W = I + β J̃ᵀ(J̃J̃ᵀ + λI)⁻²J̃ of the reference velocity (q̂˙_r = Ĵ^⊕Ẑẋ_a − W u;
        J̃ the seen rows of Ẑ⁻¹Ĵ, marker a's weighted by its region weight g_a; β = 0: off, W = I). β, λ in the
        units of (Ẑ⁻¹Ĵ)², from nominal knowledge (:func:`weak_gain_design`; docs/theory.md "A weak-direction gain").
        ``basis`` (``gains.weak_basis``): "estimate" builds J̃ from the adapted Ĵ, Ẑ; "nominal" from the nominal
        Ĵ₀ = Ĵ(x, q; θ̂_k(0)), Ẑ₀ = Ẑ(q; θ̂_z(0)) at the same q and x (W then never follows the estimate).
        ``activation`` (``gains.weak_activation``): "per_marker" weights marker a's rows by g_a; "all_markers" takes
        every marker's rows unweighted and scales β by Π_a g_a (0 unless every marker is seen: W = I)."""
        beta, lam = float(beta), float(lam)
        if not (np.isfinite(beta) and beta >= 0.0):
            raise ConfigError("gains.weak_gain", beta, "β a finite number >= 0 (0: off)")
        if not (np.isfinite(lam) and lam > 0.0):
            raise ConfigError("gains.weak_damping", lam, "λ a finite number > 0")
        if basis not in ("estimate", "nominal"):
            raise ConfigError("gains.weak_basis", basis, "one of 'estimate', 'nominal'")
        self.weak_beta, self.weak_lambda = beta, lam
        if activation not in ("per_marker", "all_markers"):
            raise ConfigError("gains.weak_activation", activation, "one of 'per_marker', 'all_markers'")
        self.weak_nominal = basis == "nominal"
        self.weak_all = activation == "all_markers"
        self._thk0_full = self.kin.embed_k(self.theta_k0)
        self._kernel = None  # packed again at the next step

    def set_mirror_guard(self, delta: float) -> None:
        """The mirror guard of θ̂˙_k and θ̂˙_z (issue #18, ``adaptation.mirror_guard`` = δ; 0: off): both are scaled by
        ρ = :func:`mirror_factor` of the seen and the desired pattern's signed areas (markers 1, 2, 3); m >= 3 only."""
        delta = float(delta)
        if not (np.isfinite(delta) and 0.0 <= delta <= 1.0):
            raise ConfigError("adaptation.mirror_guard", delta, "δ a number in [0, 1] (0: off)")
        if delta > 0.0 and self.m < 3:
            raise ConfigError("adaptation.mirror_guard", delta, f"0 with m = {self.m} < 3 markers (the guard reads "
                              "the signed area of markers 1, 2, 3)")
        self.mirror_delta = delta
        self._kernel = None  # packed again at the next step

    def weak_metric(self, J, Zh, gw, seen):
        """(J̃ (2m × n), the factor of A = J̃J̃ᵀ + λI) of the weak-direction metric at a step: marker a's rows of Ĵ times
        g_a / Ẑ_a where seen, 0 elsewhere (so W = I with no marker in its reference region, continuous as they enter
        and leave)."""
        fac = np.repeat(np.where(seen, np.where(seen, gw, 0.0) / np.where(seen, Zh, 1.0), 0.0), 2)
        Jt = J * fac[:, None]
        return Jt, Jt @ Jt.T + self.weak_lambda * np.eye(J.shape[0])

    def weak_activation(self, beta, gw, seen):
        """(β of the step, the row weights of :meth:`weak_metric`) from β w and the markers' region weights g_a:
        "per_marker" (``gains.weak_activation``) (β w, g); "all_markers" (β w Π_a g_a, 1 for every marker), the
        product 0 unless every marker is seen, so W = I until all are inside their reference regions."""
        if not self.weak_all:
            return beta, gw
        gp = 1.0
        for a in range(self.m):
            gp *= gw[a] if seen[a] else 0.0
        return beta * gp, np.ones(self.m)

    def weak_nominal_rows(self, x, Gam, phi, gw, seen):
        """(Ĵ₀ (2m × n), Ẑ₀ (m,), g) of W's nominal basis (``gains.weak_basis = "nominal"``): marker a's rows of Ĵ at
        θ̂_k(0) and the measured x, its depth at θ̂_z(0) (φ_a the step's depth regressor), for :meth:`weak_metric`;
        a marker not seen, or one the nominal puts at a depth ≤ 0, has weight 0 (and depth 1)."""
        m, n = self.m, self.n
        J0 = np.zeros((2 * m, n))
        Z0 = np.ones(m)
        for a in np.flatnonzero(seen):
            J0[2 * a:2 * a + 2] = self.kin.jacobian_rows(self._thk0_full, x, Gam, a)
            Z0[a] = float(phi[a] @ self.theta_z0)
        ok = Z0 > 0.0
        return J0, np.where(ok, Z0, 1.0), np.where(ok, gw, 0.0)

    def weak_term(self, J, Zh, gw, seen, u, beta) -> tuple[np.ndarray, float]:
        """((W − I) u (n,), uᵀ(W − I)u) of the weak-direction metric at the step's β (= β w, the trajectory's ramp
        weight): β J̃ᵀ A⁻² J̃ u and β |A⁻¹ J̃ u|² ≥ 0, the part of D = ŝᵀK_sŝ + k_p uᵀWu it adds (tests mutate it: the
        oracle sees a D without it)."""
        Jt, A = self.weak_metric(J, Zh, gw, seen)
        z = np.linalg.solve(A, Jt @ u)
        return beta * (Jt.T @ np.linalg.solve(A, z)), beta * float(z @ z)

    def __getstate__(self) -> dict:
        """Pickled without the views of the state (they would come back as copies, no longer views of ``_S``) and
        the compiled law's closure (rebuilt at the next step)."""
        state = self.__dict__.copy()
        state.pop("_v", None)
        state["_kernel"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._v = {k: self._S[o:o + s] for k, (o, s) in self._slots.items()}
    # what the one-point summaries read (rfc.results): no hold, no declared latency, no observer for m > 1
    hold_s = 0.0
    latency_s = 0.0
    reference = "clock"
    observer_gain = 1.0

    # --- records (the simulation's log)
    @property
    def pre_record(self):
        return self._S[self._pre[0]:self._pre[1]]

    @property
    def post_record(self):
        return self._S[self._post[0]:self._post[1]]

    @property
    def records(self):
        return self._S[self._pre[0]:self._post[1]]

    def record_layout(self) -> dict:
        out = {}
        for row in STATE_M.rows:
            if row.logged in ("pre", "post"):
                o, s = self._slots[row.name]
                base = self._pre[0] if row.logged == "pre" else self._post[0]
                out[row.name] = (row.logged, o - base, s)
        return out

    def _get(name):  # noqa: N805
        def get(self):
            v = self._v[name]
            return v[0] if STATE_M.row(name).size == 1 else v

        def put(self, value):
            self._v[name][:] = value

        return property(get, put)

    theta_d = _get("theta_d")
    theta_k = _get("theta_k")
    theta_z = _get("theta_z")
    clock = _get("clock")
    qr_d = _get("qr_d")
    tau = _get("tau_cmd")
    status = 0

    @property
    def reference(self) -> bool:
        """True: every step on the numpy reference path (:meth:`step_markers_reference`); setting it takes effect
        at the next step."""
        return self._reference

    @reference.setter
    def reference(self, value) -> None:
        self._reference = bool(value)
        self._kernel = None

    @property
    def projection(self):
        """The projection (a :class:`MarkerProjection` or None); setting it packs the compiled law afresh."""
        return self._projection

    @projection.setter
    def projection(self, pr) -> None:
        self._projection = pr
        self._kernel = None

    @property
    def _thk_full(self):
        """θ̂_k embedded in the full stacked coordinates (a view of the state; assigning copies into it)."""
        return self._v["thk_full"]

    @_thk_full.setter
    def _thk_full(self, value) -> None:
        self._v["thk_full"][:] = value

    @property
    def _have_prev(self) -> bool:
        return bool(self._v["have_prev"][0])

    @_have_prev.setter
    def _have_prev(self, value) -> None:
        self._v["have_prev"][0] = 1.0 if value else 0.0

    def reset(self) -> None:
        self._S[:] = 0.0
        self._v["theta_d"][:] = self.theta_d0
        self._v["theta_k"][:] = self.theta_k0
        self._v["theta_z"][:] = self.theta_z0
        self._v["box_centre"][:] = self.box.centre
        self._v["vision"][0] = 1.0
        self._v["adapt_factor"][0] = 1.0
        self._v["det_B"][0] = 1.0
        self._have_prev = False
        self._thk_full = self.kin.embed_k(self.theta_k0)
        self._kernel = None  # packed again at the next step (the gains, box or projection may have been replaced)

    def fade_pair(self, c: float) -> tuple[float, float]:
        if self.T_c <= 0.0:
            return 1.0, 0.0
        s, ds = smoothstep5(c / self.T_c)
        return 1.0 - s, -ds / self.T_c

    def trajectory_input(self, theta: float, conf: float) -> float:
        """The clock's [x_d − x_c, dx_d/dϑ] (4m,) into self._xv (as rfc.law.trajectory_input, 2m wide); returns w."""
        out = self._xv
        tc = conf - self.T_c
        if tc <= 0.0:
            out[:] = 0.0
            return 0.0
        table_eval(self.trajectory.table, 0, max(0.0, theta - self.T_c), out)
        w2 = 2 * self.m
        w, dw = smoothstep5(tc / self.T_w)
        dw /= self.T_w
        xv = out[:w2].copy()
        out[:w2] = w * xv
        out[w2:] = dw * xv + w * out[w2:]
        return w

    def feature_error(self, a: int, xa: np.ndarray, xda: np.ndarray) -> np.ndarray:
        """Δε_x of feature a: ∂(P_T + P_E)/∂x at its image x_a and desired x_d,a (eq. 16–18; tests mutate it)."""
        reg = self.regions
        gT, gE = np.empty(2), np.empty(2)
        task_potential(xa, xda, reg.xb_plus, reg.xb_minus, reg.k_T, reg.N, gT)
        external_potential(xa, reg.x_E, reg.a, reg.n_E, reg.kappa, reg.k_xE, reg.N, gE)
        return gT + gE

    def feed_forward(self, J, y, h, t=0.0) -> np.ndarray:
        """The feed-forward Ĵ^⊕ y (n,) of the stacked law: the continuous inverse of Mansard, Remazeilles & Chaumette
        (2009, "Continuity of varying-feature-set control laws", IEEE TAC 54(11)) with marker a's activation h_a:

            Ĵ^⊕ y = Σ_{P ⊆ {a: h_a > 0}} (Π_{a∈P} h_a Π_{a∉P} (1 − h_a)) J_P⁺ y_P,   J_P⁺ = J_Pᵀ (J_P J_Pᵀ)⁻¹,

        J_P, y_P the rows of the markers in P (J (2m × n), y (2m,)). With every h_a ∈ {0, 1} it is the pseudo-inverse
        of the active rows, J_s⁺ y_s (so J_s q̂˙_r = Ẑ_s ẋ_a,s, what the proof needs); it is continuous in h, so
        with h_a = g_a (the marker's region weight, 0 outside its reference region, C² in x_a) q̂˙_r has no step as a
        marker enters or leaves. Raises SingularJacobianError (P4) for an active set with weight > 0 whose
        σ_min²/σ_max² <= jacobian_tol."""
        h = np.clip(np.asarray(h, float), 0.0, 1.0)
        part = np.flatnonzero((h > 0.0) & (h < 1.0))
        full = np.flatnonzero(h >= 1.0)
        out = np.zeros(J.shape[1])
        for bits in range(1 << len(part)):
            inP = np.array([(bits >> k) & 1 for k in range(len(part))], bool)
            wP = float(np.prod(np.where(inP, h[part], 1.0 - h[part]))) if len(part) else 1.0
            P = np.sort(np.concatenate([full, part[inP]])).astype(int)
            if not (wP > 0.0 and len(P)):
                continue
            rows = np.ravel(np.column_stack([2 * P, 2 * P + 1]))
            JP = J[rows]
            sv = np.linalg.svd(JP, compute_uv=False)
            cond = float((sv[-1] / sv[0]) ** 2) if sv[0] > 0 else 0.0
            if not cond > self.jacobian_tol:
                self.status = 1
                raise SingularJacobianError(
                    f"t = {t:.4f} s: the estimated image Jacobian of markers {', '.join(str(a + 1) for a in P)} is "
                    f"near-singular (sigma_min^2/sigma_max^2 = {cond:.3g} <= jacobian_tol = {self.jacobian_tol:.3g}); "
                    "precondition P4 fails. Spread the markers (not on one line through the tip) or keep the arm off "
                    "its singularities.")
            out += wP * (JP.T @ np.linalg.solve(JP @ JP.T, y[rows]))
        return out

    # --- the step
    def uses_kernel(self) -> bool:
        """True when :meth:`step_markers` runs the compiled law (:mod:`rfc.law_m`): not ``reference``, and the law's
        Python parts (:meth:`feature_error`, :meth:`feed_forward`, :meth:`MarkerRegressors.jacobian_rows`, the
        projection's methods) are this module's own (tests mutate them on the class: those steps take the
        reference path, which calls them)."""
        if self.reference or type(self.kin) is not MarkerRegressors:
            return False
        cls = type(self)
        if (cls.feature_error is not _ORIGINAL["feature_error"] or cls.feed_forward is not _ORIGINAL["feed_forward"]
                or cls.weak_term is not _ORIGINAL["weak_term"] or cls.weak_metric is not _ORIGINAL["weak_metric"]
                or cls.weak_activation is not _ORIGINAL["weak_activation"]
                or cls.weak_nominal_rows is not _ORIGINAL["weak_nominal_rows"]
                or cls.step_markers_reference is not _ORIGINAL["step_markers_reference"]
                or MarkerRegressors.jacobian_rows is not _ORIGINAL["jacobian_rows"]):
            return False
        pr = self._projection
        if pr is not None and (type(pr) is not MarkerProjection or any(
                getattr(MarkerProjection, k) is not _ORIGINAL["projection." + k] for k in ("depth", "jacobian",
                                                                                           "stacked"))):
            return False
        return True

    def step_markers(self, t, q, qd, meas, seen) -> np.ndarray:
        """One control step: τ (n,) from q, q̇, the held measurements ``meas`` = [x (2m), ẋ (2m)] and the per-marker
        flags ``seen`` (m,) (non-zero: that marker is measured). Updates θ̂ and the clock. Raises the precondition
        errors of :mod:`rfc.errors` as :class:`rfc.controller.RegionalController` does.

        The compiled law (:mod:`rfc.law_m`) when :meth:`uses_kernel`, else :meth:`step_markers_reference`; both give
        the same log to round-off (tests/test_law_m.py)."""
        k = self._kernel
        if k is None:
            if not self.uses_kernel():
                return self.step_markers_reference(t, q, qd, meas, seen)
            k = self._kernel = self._build_kernel()
        return k[2](t, q, qd, meas, seen)

    def _build_kernel(self):
        """(P, I, step): the compiled law's arrays and a closure ``step(t, q, q̇, meas, seen) -> τ`` over them and the
        Pinocchio objects: the flange Jacobian and pose, :func:`rfc.law_m.markers_pre`, the two regressors,
        :func:`rfc.law_m.markers_post`; a status other than 0 raised by :meth:`_raise` (the reference's errors)."""
        P, I, dims = _law_m.pack(self)
        if STATE_M.slots(dims) != self._slots:  # the state's layout is the kernels'
            raise AssertionError("rfc.law_m.pack: the dims disagree with the controller's state")
        S, v = self._S, self._v
        robot = self.robot
        model, data, fid, oMf = robot.model, robot.data, robot.flange_id, robot.flange_placement
        cfj, reg, lwa = pin.computeFrameJacobian, pin.computeJointTorqueRegressor, _LWA
        pre, post = _law_m.markers_pre, _law_m.markers_post
        va, vb, qr_dd, tau = v["va"], v["vb"], v["qr_dd"], v["tau_cmd"]
        fail = self._raise
        qi, lo, hi, prm = self.null_space  # the posture term's joints and constants (set_null_space: rebuilt after it)

        def step(t, q, qd, meas, seen):
            J6 = cfj(model, data, q, fid, lwa)
            status = pre(P, I, S, t, q, qd, J6, oMf.homogeneous, meas, seen, qi, lo, hi, prm)
            if status:
                fail(status, t)
            if post(P, I, S, reg(model, data, q, va, qr_dd), reg(model, data, q, vb, qr_dd), seen):
                fail(_law_m.STATUS_TORQUE, t)
            return tau

        return P, I, step

    def _raise(self, status, t):
        """The reference's error for a status of the compiled law (its marker, set and value in err_a, err_v)."""
        v = self._v
        self.status = int(status)
        a, val = int(v["err_a"][0]), float(v["err_v"][0])
        if status == _law_m.STATUS_DEPTH:
            raise DepthEstimateError(f"t = {t:.4f} s: the estimated depth of marker {a + 1} Z_hat = {val:.4g} m "
                                     "is not positive; precondition P4 fails. Check the nominal camera and "
                                     "markers or lower L_z.")
        if status == _law_m.STATUS_SINGULAR_J:
            P = [b for b in range(self.m) if (a >> b) & 1]
            raise SingularJacobianError(
                f"t = {t:.4f} s: the estimated image Jacobian of markers {', '.join(str(b + 1) for b in P)} is "
                f"near-singular (sigma_min^2/sigma_max^2 = {val:.3g} <= jacobian_tol = {self.jacobian_tol:.3g}); "
                "precondition P4 fails. Spread the markers (not on one line through the tip) or keep the arm off "
                "its singularities.")
        if status == _law_m.STATUS_TORQUE:
            tau, lim = v["tau_cmd"], self.torque_limit_factor
            i = int(np.argmax(np.abs(tau) / self.effort))
            raise TorqueLimitError(f"t = {t:.4f} s: the commanded torque exceeds sim.torque_limit_factor = {lim:g} x "
                                   f"the effort limit at joint {i + 1} (|tau| = {abs(tau[i]):.4g} N m); the step is "
                                   "refused (nothing integrated)", t)
        raise RuntimeError(f"rfc.law_m: unknown status {status} at t = {t:.4f} s")

    def step_markers_reference(self, t, q, qd, meas, seen) -> np.ndarray:
        """:meth:`step_markers` in plain numpy: the reference of the compiled law (:mod:`rfc.law_m`), the same
        operations in the same order; the path of ``reference=True`` and of the law's mutations in the tests."""
        m, n, v = self.m, self.n, self._v
        g = self.gains
        kp, ax = g.k_p, g.alpha_x
        reg, box = self.regions, self.box
        J6, H = self.robot.flange_jacobian(q)
        Jr, Jw = J6[:3], J6[3:]
        r, R = H[:3, 3].copy(), H[:3, :3].copy()
        v["r"][:] = r
        theta, conf = v["clock"][0], v["confidence"][0]
        fade, dfade = self.fade_pair(conf)
        ar = g.alpha_r * fade
        dEr = np.empty(3)
        PC = cartesian_potential(r, box.centre, box.half, box.mask, box.N, box.Ps, dEr)
        JrT_dEr = Jr.T @ dEr
        mode = 1.0 if (ar != 0.0 and np.any(dEr != 0.0)) else 0.0
        seen = np.asarray(seen, bool)
        v["seen_used"][:] = seen
        w = self.trajectory_input(theta, conf)
        w2 = 2 * m
        xd = self.x_c + self._xv[:w2]
        dxd = self._xv[w2:]
        v["w"][0] = w
        v["x_d"][:] = xd
        x = meas[:w2]
        xdot = meas[w2:]
        xh = v["x_hat"]
        xh[:] = np.nan
        Zh = v["Z_hat"]
        Zh[:] = np.nan
        dex = v["dex"]
        dex[:] = 0.0
        u = ar * JrT_dEr
        qr = -ar * JrT_dEr
        dthk = np.zeros(self.kin.n_k)
        dthz = np.zeros(self.kin.n_z)
        rate = 0.0
        v["cond_J"][0] = np.nan
        J = np.zeros((w2, n))
        weak_D = 0.0
        v["adapt_factor"][0] = 1.0  # the mirror guard's ρ (1: off, or not all of markers 1, 2, 3 seen)
        if self.mirror_delta > 0.0:
            v["mod_k"][:] = 0.0
            v["mod_z"][:] = 0.0
        if seen.any():
            thz = v["theta_z"]
            thk_full = self._thk_full
            Gam = gamma_basis(R, Jr, Jw)
            phi = self.kin.phi_full(r, R)[:, self.kin.idx_z]
            G = np.empty((3, 4))
            tip_velocity_basis(R, Jr, Jw, qd, G)
            Yk = self.kin.Y_k_full(np.where(np.repeat(seen, 2), x, 0.0), G)[:, self.kin.idx_k]
            rows = np.flatnonzero(np.repeat(seen, 2))
            S = np.ones(w2)
            g1 = 0.0
            gw = np.zeros(m)
            cw = np.empty(2)
            for a in np.flatnonzero(seen):
                sl = slice(2 * a, 2 * a + 2)
                xa = x[sl].copy()
                xh[sl] = xa
                Za = float(phi[a] @ thz)
                Zh[a] = Za
                if not Za > 0.0:
                    self.status = 2
                    raise DepthEstimateError(f"t = {t:.4f} s: the estimated depth of marker {a + 1} Z_hat = {Za:.4g} m "
                                             "is not positive; precondition P4 fails. Check the nominal camera and "
                                             "markers or lower L_z.")
                J[sl] = self.kin.jacobian_rows(thk_full, x, Gam, a)
                ga = weight(xa, reg.x_E, reg.a, reg.n_E, reg.kappa, reg.delta, cw)
                gw[a] = ga
                if a == 0:
                    g1 = ga
                dex[sl] = self.feature_error(a, xa, xd[sl].copy())
                Sa = np.empty(2)
                task_ratio(xa, xd[sl].copy(), reg.xb_plus, reg.xb_minus, Sa)
                S[sl] = Sa
            Js = J[rows]
            sv = np.linalg.svd(Js, compute_uv=False)
            cond = float((sv[-1] / sv[0]) ** 2) if sv[0] > 0 else 0.0
            v["cond_J"][0] = cond
            # the clock's rate: marker 1's (the tip's) weight g_1, as for one point (the fade and the ramp follow the tip)
            rate = g1 if seen[0] else 0.0
            # P4 where the law needs it: the pseudo-inverses J_P⁺ = J_Pᵀ(J_PJ_Pᵀ)⁻¹ of the active sets of seen markers enter
            # only through the feed-forward (rate > 0 and a moving x_d); the feedback Ĵᵀ Ẑ⁻¹ Δε_x needs no inverse (the
            # nominal 3-point Ĵ is singular at some poses on the way in: ur5_markers at t = 1.6 s, σ_min²/σ_max² = 2e-9)
            feed = rate > 0.0 and np.any(dxd[rows] != 0.0)
            Zrow = np.repeat(np.where(seen, Zh, 1.0), 2)
            e = dex / Zrow  # Ẑ⁻¹ Δε_x (0 on the unseen rows)
            JT_e = J.T @ e
            u = ax * JT_e + ar * JrT_dEr
            qr = -ax * JT_e - ar * JrT_dEr
            # the weak-direction metric, faded in with x_d's ramp w (W = I through the entry and the fade):
            # q̂˙_r −= (W − I) u = β w J̃ᵀ A⁻² J̃ u; uᵀ(W − I)u = β w |A⁻¹ J̃ u|² into D
            bw, gr = self.weak_activation(self.weak_beta * w, gw, seen)
            if bw > 0.0:
                if self.weak_nominal:  # gains.weak_basis = "nominal": J̃ from Ĵ₀, Ẑ₀ at the same q and x
                    J0, Z0, g0 = self.weak_nominal_rows(x, Gam, phi, gr, seen)
                    dW, weak_D = self.weak_term(J0, Z0, g0, seen, u, bw)
                else:
                    dW, weak_D = self.weak_term(J, Zh, gr, seen, u, bw)
                qr = qr - dW
            if np.any(dex != 0.0):
                mode += 2.0
            if feed:  # ẋ_a = S g dx_d/dϑ; the continuous inverse of the seen rows weighted by each marker's g_a
                qr = qr + self.feed_forward(J, Zrow * (S * rate * dxd), np.where(seen, gw, 0.0), t)
            ke = kp * ax * e
            dthk = self.L_k @ (Yk.T @ ke)
            yz = np.zeros(self.kin.n_z)  # Y_zᵀ v = Σ_a φ_a (ẋ_aᵀ v_a)
            for a in np.flatnonzero(seen):
                sl = slice(2 * a, 2 * a + 2)
                yz += phi[a] * float(xdot[sl] @ ke[sl])
            dthz = -(self.L_z @ yz)
            if self.mirror_delta > 0.0:  # issue #18: the mirror guard (adaptation.mirror_guard), ρ in adapt_factor
                rho = mirror_factor(x, xd, seen, self.mirror_delta)
                v["adapt_factor"][0] = rho
                # the correction of the Euler step, booked by the energy oracle as the dead zone's (ΔE_mod)
                v["mod_k"][:] = (rho - 1.0) * (self.dt * dthk)
                v["mod_z"][:] = (rho - 1.0) * (self.dt * dthz)
                dthk = rho * dthk
                dthz = rho * dthz
        # (issue #18 item 4: the null-space posture term of 2m < n adds to q̂˙_r here, before it is logged and the
        # filtered q̂¨_r, and at the marked place of rfc.law_m.markers_pre: both paths, or the two logs disagree)
        v["mode"][0] = mode
        self.posture_cost = add_null_space(qr, q, J, x, seen, Jr, r, conf, *self.null_space)  # 2m < n (rfc.redundancy)
        v["qr_d"][:] = qr
        # the rates (spec 9.1 for m points, the tip's as for one point): ϑ̇ = ċ = g_1(x_1) while marker 1 is seen;
        # without it ϑ̇ = 0 and c falls at rate 1 (the Cartesian pull returns), whatever the other markers do
        if seen[0]:
            crate = rate if conf < self.T_c + self.T_w else 0.0
        else:
            crate = -1.0 if conf > 0.0 else 0.0
        v["clock_rate"][0] = rate
        v["fade"][0] = fade
        # filtered q̂¨_r
        qr_dd = v["qr_dd"]
        if not self._have_prev:
            v["qr_d_prev"][:] = qr
            self._have_prev = True
        else:
            k = self.dt / (self.qr_dd_filter_s + self.dt)
            qr_dd += k * ((qr - v["qr_d_prev"]) / self.dt - qr_dd)
            v["qr_d_prev"][:] = qr
        # dynamics: Y_d = 2 R(q, (q̇ + q̂˙_r)/(2√2)) − R(q, (q̇ − q̂˙_r)/2) on the base columns
        model, data = self.robot.model, self.robot.data
        va = (qd + qr) * _INV_2SQRT2
        vb = (qd - qr) * 0.5
        R1 = pin.computeJointTorqueRegressor(model, data, q, va, qr_dd)
        R2 = pin.computeJointTorqueRegressor(model, data, q, vb, qr_dd)
        Yd = (2.0 * R1 - R2)[:, self.idx_d]
        s = qd - qr
        v["s_hat"][:] = s
        tau = -kp * u - self.K_s @ s + Yd @ v["theta_d"]
        v["tau_cmd"][:] = tau
        lim = self.torque_limit_factor
        if not np.all(np.isfinite(tau)) or (lim > 0 and np.any(np.abs(tau) > lim * self.effort)):
            self.status = 4
            i = int(np.argmax(np.abs(tau) / self.effort))
            raise TorqueLimitError(f"t = {t:.4f} s: the commanded torque exceeds sim.torque_limit_factor = {lim:g} x "
                                   f"the effort limit at joint {i + 1} (|tau| = {abs(tau[i]):.4g} N m); the step is "
                                   "refused (nothing integrated)", t)
        D = float(s @ self.K_s @ s) + kp * (float(u @ u) + weak_D) - kp * g.alpha_r * dfade * crate * PC
        v["dissipation"][0] = D
        dt = self.dt
        v["theta_d"][:] -= dt * (self.L_d @ (Yd.T @ s))
        v["proj_k"][:] = 0.0
        v["proj_z"][:] = 0.0
        if seen.any():
            v["theta_k"][:] += dt * dthk
            v["theta_z"][:] += dt * dthz
            pr = self.projection
            if pr is not None:
                before_k, before_z = v["theta_k"].copy(), v["theta_z"].copy()
                pr.depth(v["theta_z"], self.kin.phi_full(r, R)[:, self.kin.idx_z])
                pr.jacobian(v["theta_k"], self.kin, np.where(np.repeat(seen, 2), x, 0.0), gamma_basis(R, Jr, Jw), seen)
                v["proj_k"][:] = v["theta_k"] - before_k
                v["proj_z"][:] = v["theta_z"] - before_z
            self._thk_full = self.kin.embed_k(v["theta_k"])
        v["clock"][0] = max(0.0, theta + dt * rate)
        cap = self.T_c + self.T_w
        v["confidence"][0] = min(cap, max(0.0, conf + dt * crate))
        return v["tau_cmd"]


#: the stacked Jacobian projection's margin, as a fraction of adaptation.jacobian_margin (the per-feature one's).
#: 0.2 (ε_s = 0.2 ε). 2.0 was measured over the whole 100-draw ur5_markers_robustness sweep (6 of 98 tracked against 4)
#: but doubles the draws whose energy residual exceeds 5 % (18 against 9, the 90th percentile 9.4 % against 4.6 %) and
#: the draws with a torque peak above the effort (5 against 1), so it is not the default (docs/experiments/markers.md)
STACKED_MARGIN = 0.2


class MarkerProjection:
    """The projection of spec 8.2 generalised to m markers (metric L⁻¹, each step non-expansive towards the truth):

    * depth: each Ẑ_a = φ_aᵀ θ̂_z ≥ ρ_Z φ_aᵀ θ̂_z(0) (cyclic projection onto the m half-spaces);
    * Jacobian: λ_min(sym(Ĵ_a Ĵ₀,a⁺)) ≥ ε for each seen feature's rows Ĵ_a (2 × n), Ĵ₀,a the nominal's: each feature's
      Jacobian is kept from rank loss relative to the nominal, as the single point's (:meth:`jacobian` says why not
      the stacked one); the stacked Ĵ's conditioning is the pre-condition P4 checked at each step.
    """

    def __init__(self, theta_k0, theta_z0, L_k, L_z, depth_floor=0.5, jacobian_margin=0.1, iterations=6,
                 stacked_margin=None):
        self.theta_k0 = np.asarray(theta_k0, float)
        self.theta_z0 = np.asarray(theta_z0, float)
        self.L_k, self.L_z = L_k, L_z
        self.on_k, self.on_z = bool(L_k.any()), bool(L_z.any())
        self.depth_floor, self.eps, self.iterations = float(depth_floor), float(jacobian_margin), int(iterations)
        self.stacked_margin = STACKED_MARGIN * self.eps if stacked_margin is None else float(stacked_margin)

    def depth(self, theta_z, phi) -> bool:
        """θ̂_z (in place) onto φ_aᵀθ ≥ ρ_Z φ_aᵀθ₀ for every row φ_a of ``phi`` (base columns)."""
        if not self.on_z:
            return False
        moved = False
        for _ in range(self.iterations):
            done = True
            for f in phi:
                gap = self.depth_floor * float(f @ self.theta_z0) - float(f @ theta_z)
                if gap > 1e-15:
                    Lf = self.L_z @ f
                    theta_z += Lf * (gap / float(f @ Lf))
                    moved, done = True, False
            if done:
                break
        return moved

    def margin(self, theta_k, kin, x, Gam, a=None) -> float:
        """λ_min(sym(Ĵ_a Ĵ₀,a⁺)) of feature a's rows (the smallest over the features for a = None)."""
        feats = range(kin.m) if a is None else (a,)
        out = np.inf
        for b in feats:
            A = kin.jacobian_basis_rows(x, Gam, b)
            J0 = np.tensordot(self.theta_k0, A, axes=1)
            J = np.tensordot(np.asarray(theta_k, float), A, axes=1)
            M = J @ np.linalg.pinv(J0)
            out = min(out, float(np.linalg.eigvalsh(0.5 * (M + M.T))[0]))
        return out

    def jacobian(self, theta_k, kin, x, Gam, seen=None) -> bool:
        """θ̂_k (in place) onto λ_min(sym(Ĵ_a Ĵ₀,a⁺)) ≥ ε for every seen feature a (Ĵ_a its 2 × n rows, Ĵ₀,a the nominal's):
        the single point's convex set (rfc.adaptation._project_jacobian) per feature, projected onto in turn (the
        intersection of convex sets that each hold the truth when the single-point one does). True if it moved.

        Why per feature and not the stacked λ_min(sym(Ĵ Ĵ₀⁺)): with 3 markers on a 6-joint arm Ĵ is square and
        ill-conditioned (σ_min²/σ_max² ≈ 1e-5 on ur5_markers), so the nominal's error in its weak direction puts the
        true Ĵ outside the stacked set; projecting onto it moved θ̂_k by O(10) a step and ŝ chattered (the oracle's
        residual rose to 7.5 % in 5 s)."""
        if not self.on_k:
            return False
        from .adaptation import _project_jacobian

        moved = False
        for a in range(kin.m):
            if seen is not None and not seen[a]:
                continue
            A = np.ascontiguousarray(kin.jacobian_basis_rows(x, Gam, a))
            if _project_jacobian(theta_k, self.theta_k0, A, self.L_k, self.eps, self.iterations, 0.0):
                moved = True
        if seen is None or np.all(seen):
            moved |= self.stacked(theta_k, kin, x, Gam)
        return moved

    def stacked(self, theta_k, kin, x, Gam) -> bool:
        """θ̂_k (in place) onto λ_min(sym(Ĵ Ĵ₀⁺)) ≥ ε_s for the stacked Ĵ (all markers seen), ε_s = ``stacked_margin``
        (0: off): keeps the stacked Ĵ from rank loss relative to the nominal (per-feature sets do not: on ur5_markers
        the stacked Ĵ's σ_min fell from 0.8 to 1e-3 of the nominal's scale with them alone, and the law stalled).
        A convex set; it holds the truth when the nominal's error is small in Ĵ's weak directions."""
        eps = self.stacked_margin
        if not eps > 0.0:
            return False
        A = np.concatenate([kin.jacobian_basis_rows(x, Gam, a) for a in range(kin.m)], axis=1)  # (nk, 2m, n)
        J0 = np.tensordot(self.theta_k0, A, axes=1)
        try:
            P = J0.T @ np.linalg.inv(J0 @ J0.T)
        except np.linalg.LinAlgError:
            return False
        B = np.einsum("irc,cs->irs", A, P)
        B = 0.5 * (B + np.transpose(B, (0, 2, 1)))
        moved = False
        for _ in range(self.iterations):
            lam, vec = np.linalg.eigh(np.tensordot(theta_k, B, axes=1))
            if lam[0] >= eps - 1e-12:
                break
            vv = vec[:, 0]
            grad = np.einsum("irs,r,s->i", B, vv, vv)
            Lg = self.L_k @ grad
            den = float(grad @ Lg)
            if not den > 0.0:
                break
            theta_k += Lg * ((eps - lam[0]) / den)
            moved = True
        return moved

def weak_gain_design(cfg: dict, known, kin: MarkerRegressors, cam_nom, theta_k0, theta_z0) -> dict:
    """β and λ of the weak-direction metric (:meth:`MarkerController.set_weak_gain`) from nominal knowledge only: the
    singular values of the nominal J̃₀ = Ẑ₀⁻¹Ĵ₀ (the stacked law's Ĵ at θ̂_k(0), θ̂_z(0)) at the design's pose (the
    flange at the designed box centre, reached from the reference posture ``start.q_ref`` as for
    :func:`rfc.setup.nominal_pattern`), the nominal markers at their nominal image there:
    β = ``gains.weak_gain`` σ²_min, λ = ``gains.weak_damping`` σ²_min. ``cfg`` is the resolved config (its
    "auto" designed). Returns {"beta", "lambda", "sigma2_min", "sigma2_max", "q"}; never reads the truth."""
    from .design import flange_configuration, reference_q

    g, cc = cfg["gains"], cfg["cartesian"]
    mask = [float(b) for b in cc["constrain"]]
    q_ref = reference_q(known, dict(cfg["start"], q="auto"))  # the design's, never the start (as nominal_pattern)
    q = flange_configuration(known, np.asarray(cc["centre"], float), q_ref, mask)
    if q is None:
        raise ConfigError("cartesian.centre", cc["centre"], "a flange position the arm reaches (the design's pose of "
                          "gains.weak_gain)")
    r, R, _, _ = known.kinematics(q)
    P = np.asarray(cfg["tool"]["nominal_markers"], float)
    x, Z = cam_nom.project_each(r + P @ R.T)
    if not np.all(np.asarray(Z) > 0):
        raise ConfigError("tool.nominal_markers", cfg["tool"]["nominal_markers"], "markers in front of the nominal "
                          "camera at the design's pose (gains.weak_gain)")
    J0 = kin.J_hat(np.asarray(x, float).reshape(-1), q, theta_k0)
    Z0 = kin.Z_hat(q, theta_z0)
    sv = np.linalg.svd(J0 / np.repeat(Z0, 2)[:, None], compute_uv=False)
    s2min, s2max = float(sv[-1] ** 2), float(sv[0] ** 2)
    if not s2min > 0.0:
        raise ConfigError("gains.weak_gain", g["weak_gain"], "0: the nominal stacked Ĵ₀ has lost rank at the design's "
                          "pose (σ_min = 0), so the metric has no scale")
    return {"beta": float(g["weak_gain"]) * s2min, "lambda": float(g["weak_damping"]) * s2min,
            "sigma2_min": s2min, "sigma2_max": s2max, "q": q}


def marker_gain_scales(known, kin: MarkerRegressors, base_d, theta_d0, theta_k0, theta_z0, Pi_nominal,
                       nominal_markers, regions, trajectory, k_p, alpha_x, seed=0, samples=64, image_scale=1.0):
    """N_d, N_k, N_z of the scaled form (rfc.adaptation.gain_scales) for the stacked θ_k, θ_z: N_d and the reference
    error e_kz from the single-point computation of marker 1 (the tip), then s_i² / (y_rms e_kz) per stacked
    parameter, y_rms the regressor's column RMS at the nominal image speed (nominal knowledge only)."""
    from .adaptation import GainScales, gain_scales, kinematic_magnitudes, nominal_magnitudes
    from .regressors import KinematicRegressors
    from .trajectory import PointsTrajectory

    tip = KinematicRegressors(known, image_range=(-5.0, 5.0), samples=60, seed=seed)
    P = np.asarray(nominal_markers, float)
    k1, z1 = tip.parameters(Pi_nominal, P[0])
    c = np.asarray(trajectory.centre, float)
    proxy = compile_trajectory(PointsTrajectory(((c[0::2].mean(), c[1::2].mean()),)))
    object.__setattr__(proxy, "peak_speed", float(trajectory.peak_speed))
    one = gain_scales(known, tip, base_d, theta_d0, k1, z1, Pi_nominal, P[0], regions, proxy, k_p, alpha_x,
                      seed=seed, samples=samples, image_scale=image_scale)
    v_ref = one.report["image_speed"]
    e_kz = one.report["e_ref_kz"]
    rng = np.random.default_rng(seed)
    n = known.nv
    Pi = np.asarray(Pi_nominal, float)
    thk0_full = kin.embed_k(theta_k0)
    G = np.empty((3, 4))
    yk, yz = [], []
    tries = 0
    while len(yk) < samples and tries < 20 * samples:
        tries += 1
        q = known.random_state(rng)[0]
        r, R, Jr, Jw = known.kinematics(q)
        pts = r + P @ R.T
        hh = np.c_[pts, np.ones(len(P))] @ Pi.T
        if not np.all(hh[:, 2] > 0):
            continue
        Z = hh[:, 2]
        x = np.clip(hh[:, :2] / Z[:, None], regions.x_E - regions.a, regions.x_E + regions.a).reshape(-1)
        qd = rng.normal(size=n)
        tip_velocity_basis(R, Jr, Jw, qd, G)
        Yf = kin.Y_k_full(x, G)
        xdot = (Yf @ thk0_full) / np.repeat(Z, 2)
        sp = float(np.linalg.norm(xdot)) / np.sqrt(kin.m)
        if not sp > 1e-12:
            continue
        qd *= v_ref / sp
        xdot *= v_ref / sp
        tip_velocity_basis(R, Jr, Jw, qd, G)
        yk.append(kin.Y_k_full(x, G)[:, kin.idx_k])
        phi = kin.phi_full(r, R)[:, kin.idx_z]
        yz.append(np.vstack([np.outer(xdot[2 * a:2 * a + 2], phi[a]) for a in range(kin.m)]))
    if not yk:
        raise ValueError("no joint configuration puts every nominal marker in front of the nominal camera")
    # the depth row π₃ of Π (unit-free) in the stacked θ_k: shared entries 6..8, per marker 9 + 27a + 18..26
    full = np.arange(n_k_full(kin.m))
    depth_row = (((full >= 6) & (full < 9)) | ((full >= 9) & (((full - 9) % 27) >= 18)))[kin.idx_k]
    s_k = kinematic_magnitudes(theta_k0, depth_row, image_scale)
    s_z = nominal_magnitudes(theta_z0)

    def col_rms(Ys, sc):
        Y = np.stack(Ys)
        return float(np.sqrt(np.mean(np.sum(Y ** 2, axis=1) * sc[None, :] ** 2)))

    y_k, y_z = col_rms(yk, s_k), col_rms(yz, s_z)
    report = dict(one.report, y_rms_k=y_k, y_rms_z=y_z, samples_markers=len(yk))
    return GainScales(one.N_d, np.diag(s_k ** 2 / (y_k * e_kz)), np.diag(s_z ** 2 / (y_z * e_kz)), report)


def tip_view(result):
    """A copy of an m-marker :class:`rfc.simulation.Result` whose log holds marker 1's (the tip's) columns under the
    one-point names (x, x_d, x_meas, xd_meas, x_hat: the first 2 columns; Z, Z_hat, sensor_why, meas_age: the first;
    seen: marker 1 measured), so the one-point summary, pre-conditions and outcome read the tip as for m = 1; the
    stacked signals stay under their own names (x_markers, x_d_markers)."""
    import dataclasses

    log = dict(result.log)
    for key in ("x", "x_d", "x_meas", "xd_meas", "x_hat"):
        if key in log and log[key].ndim == 2 and log[key].shape[1] > 2:
            log[key + "_markers"] = log[key]
            log[key] = np.ascontiguousarray(log[key][:, :2])
    for key in ("Z", "Z_hat", "sensor_why", "meas_age"):
        if key in log and log[key].ndim == 2:
            log[key + "_markers"] = log[key]
            log[key] = np.ascontiguousarray(log[key][:, 0])
    if "seen_used" in log:
        log["seen"] = np.ascontiguousarray(log["seen_used"][:, 0])
    return dataclasses.replace(result, log=log)



#: the law's Python parts as defined here (MarkerController.uses_kernel: a replaced one takes the reference path)
_ORIGINAL = {"feature_error": MarkerController.feature_error, "feed_forward": MarkerController.feed_forward,
             "step_markers_reference": MarkerController.step_markers_reference,
             "weak_term": MarkerController.weak_term, "weak_metric": MarkerController.weak_metric,
             "weak_activation": MarkerController.weak_activation,
             "weak_nominal_rows": MarkerController.weak_nominal_rows,
             "jacobian_rows": MarkerRegressors.jacobian_rows,
             **{"projection." + k: getattr(MarkerProjection, k) for k in ("depth", "jacobian", "stacked")}}
