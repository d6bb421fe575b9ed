"""Kinematic and depth regressors of the tool/camera product parameterization (eq. 5–7).

Spec section 3 (a decision: general for any URDF). With p̄ = [1; p] (p the unknown
tool-tip offset in the flange frame F) and

    G(q, q̇) = [J_r q̇, ω × R_F e₁, ω × R_F e₂, ω × R_F e₃] ∈ R^{3×4},   ω = J_ω q̇,

the tip velocity is ṙ_t = G p̄, so per feature

* θ_k ∈ R³⁶, θ_k[i,j,k] = Π̄_ij p̄_k, Y_k column (i,j,k) = E(x) e_i G_jk: Y_k θ_k = J q̇ = Z ẋ (7)
* θ_z ∈ R¹³, θ_z[j,k] = π₃ⱼ p̄_k, θ_z[12] = π₃₄, φ(q) = vec([p_F | R_F]) ⊕ 1:
  Z = φᵀ θ_z and Y_z(q, ẋ) = ẋ φᵀ, so Y_z θ_z = Z ẋ (6)
* Ĵ(q, θ̂_k) = E(x) Σ_k Θ̂_k Γ_k, Γ₀ = J_r, Γ_k = −[R_F e_k]× J_ω, so Ĵ q̇ = Y_k θ̂_k.

Index conventions: θ_k index 12 i + 4 j + k (i: row of Π̄, j: world axis, k: entry of
p̄); θ_z index 4 j + k, and 12 for π₃₄. Only one image feature (m = 1) is supported.

Both vectors are reduced to base parameters (:mod:`rfc.base_params`); the estimate
is kept in base coordinates and embedded back (dependent entries zero) to evaluate
Ĵ and Ẑ, which gives the same Y θ for every state.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .base_params import BaseReduction

N_K = 36
N_Z = 13


def theta_k_full(Pi: np.ndarray, p: np.ndarray) -> np.ndarray:
    """θ_k[12i+4j+k] = Π̄_ij p̄_k for a projection Π (3×4) and a tool offset p (m, 3)."""
    pbar = np.concatenate([[1.0], np.asarray(p, float)])
    return np.einsum("ij,k->ijk", np.asarray(Pi, float)[:, :3], pbar).reshape(-1)


def theta_z_full(Pi: np.ndarray, p: np.ndarray) -> np.ndarray:
    """θ_z[4j+k] = π₃ⱼ p̄_k, θ_z[12] = π₃₄ (the depth row of Π, metric depth)."""
    Pi = np.asarray(Pi, float)
    pbar = np.concatenate([[1.0], np.asarray(p, float)])
    return np.concatenate([np.outer(Pi[2, :3], pbar).reshape(-1), [Pi[2, 3]]])


@njit(cache=True)
def tip_velocity_basis(R, Jr, Jw, qd, G):
    """G(q, q̇) of spec section 3 into ``G`` (3×4): ṙ_t = G p̄."""
    n = qd.shape[0]
    w0 = 0.0
    w1 = 0.0
    w2 = 0.0
    for j in range(3):
        s = 0.0
        for c in range(n):
            s += Jr[j, c] * qd[c]
        G[j, 0] = s
    for c in range(n):
        w0 += Jw[0, c] * qd[c]
        w1 += Jw[1, c] * qd[c]
        w2 += Jw[2, c] * qd[c]
    for k in range(3):
        e0 = R[0, k]
        e1 = R[1, k]
        e2 = R[2, k]
        G[0, k + 1] = w1 * e2 - w2 * e1
        G[1, k + 1] = w2 * e0 - w0 * e2
        G[2, k + 1] = w0 * e1 - w1 * e0


@njit(cache=True)
def kinematic_regressor(x, G, idx, Yk):
    """Y_k (2 × len(idx)) of eq. (7) restricted to the base columns ``idx``."""
    for col in range(idx.shape[0]):
        full = idx[col]
        i = full // 12
        rem = full - 12 * i
        j = rem // 4
        k = rem - 4 * j
        g = G[j, k]
        if i == 0:
            Yk[0, col] = g
            Yk[1, col] = 0.0
        elif i == 1:
            Yk[0, col] = 0.0
            Yk[1, col] = g
        else:
            Yk[0, col] = -x[0] * g
            Yk[1, col] = -x[1] * g


@njit(cache=True)
def depth_features(r, R, phi):
    """φ(q) = vec([p_F | R_F]) ⊕ 1 (13,), so Z = φᵀ θ_z (spec section 3)."""
    for j in range(3):
        phi[4 * j] = r[j]
        for k in range(3):
            phi[4 * j + k + 1] = R[j, k]
    phi[12] = 1.0


@njit(cache=True)
def jacobian_estimate(x, R, Jr, Jw, thk_full, Jhat):
    """Ĵ = E(x) Σ_k Θ̂_k Γ_k (2×n), the estimate with Ĵ q̇ = Y_k θ̂_k (eq. 22).

    Column by column with scalars (no array allocated): for each column c,
    M[i, c] = Σ_k Σ_j θ̂_{ijk} Γ_k[j, c] summed in the order k, then j.
    """
    n = Jr.shape[1]
    for c in range(n):
        w0 = Jw[0, c]
        w1 = Jw[1, c]
        w2 = Jw[2, c]
        m0 = 0.0
        m1 = 0.0
        m2 = 0.0
        for k in range(4):
            if k == 0:
                g0 = Jr[0, c]
                g1 = Jr[1, c]
                g2 = Jr[2, c]
            else:
                e0 = R[0, k - 1]
                e1 = R[1, k - 1]
                e2 = R[2, k - 1]
                # Γ_k = −[e]× J_ω: column c of −[e]× J_ω
                g0 = -(e1 * w2 - e2 * w1)
                g1 = -(e2 * w0 - e0 * w2)
                g2 = -(e0 * w1 - e1 * w0)
            for i in range(3):
                for j in range(3):
                    th = thk_full[12 * i + 4 * j + k]
                    if th != 0.0:
                        gj = g0 if j == 0 else (g1 if j == 1 else g2)
                        if i == 0:
                            m0 += th * gj
                        elif i == 1:
                            m1 += th * gj
                        else:
                            m2 += th * gj
        Jhat[0, c] = m0 - x[0] * m2
        Jhat[1, c] = m1 - x[1] * m2


@njit(cache=True)
def gram2(J):
    """The entries (00, 01, 11) of the 2×2 Gram matrix J Jᵀ of a 2×n matrix (Ĵ, Ĵ₀)."""
    a = 0.0
    b = 0.0
    d = 0.0
    for c in range(J.shape[1]):
        a += J[0, c] * J[0, c]
        b += J[0, c] * J[1, c]
        d += J[1, c] * J[1, c]
    return a, b, d


class KinematicRegressors:
    """Y_k, Y_z, Ĵ, Ẑ of spec section 3 for one robot, with base-parameter reduction.

    Args:
        robot: the known model (:class:`rfc.robot.RobotModel`) with its flange frame.
        image_range: image coordinates sampled to find the base columns (image units).
        samples: number of random (q, q̇, x) samples stacked for the reduction.
        seed: seed of those samples.
    """

    def __init__(self, robot, image_range: tuple[float, float] = (-5.0, 5.0), samples: int = 200, seed: int = 0):
        from . import cache

        self.robot = robot
        # the reductions depend on the known model, its flange, the image range, the samples and the seed only:
        # kept per process for a sweep's runs (rfc.cache), under a key of all of those
        key = (robot.model.saveToString(), int(robot.flange_id), [float(x) for x in image_range], int(samples),
               int(seed))
        self.base_k, self.base_z = cache.memo("kinematic_base", key,
                                              lambda: self._reductions(robot, image_range, samples, seed))
        self.idx_k = self.base_k.independent.astype(np.int64)
        self.idx_z = self.base_z.independent.astype(np.int64)
        self._G = np.empty((3, 4))
        self._phi = np.empty(N_Z)

    @staticmethod
    def _reductions(robot, image_range, samples: int, seed: int):
        """(base_k, base_z): the base-column reductions of Y_k and φ stacked over ``samples`` seeded
        random (q, q̇, x)."""
        rng = np.random.default_rng(seed)
        n = robot.nv
        G = np.empty((3, 4))
        Yk_rows, phi_rows = [], []
        all_k = np.arange(N_K)
        Yk = np.empty((2, N_K))
        phi = np.empty(N_Z)
        for _ in range(samples):
            q = robot.random_state(rng)[0]  # inside the limits, normalized for continuous joints
            qd = rng.normal(size=n)
            x = rng.uniform(*image_range, size=2)
            r, R, Jr, Jw = robot.kinematics(q)
            tip_velocity_basis(R, Jr, Jw, qd, G)
            kinematic_regressor(x, G, all_k, Yk)
            Yk_rows.append(Yk.copy())
            depth_features(r, R, phi)
            phi_rows.append(phi.copy())
        return BaseReduction.from_samples(np.vstack(Yk_rows)), BaseReduction.from_samples(np.vstack(phi_rows))

    @property
    def n_k(self) -> int:
        return self.base_k.n_base

    @property
    def n_z(self) -> int:
        return self.base_z.n_base

    def parameters(self, Pi: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(θ_k, θ_z) in base coordinates for a camera Π (3×4) and tool offset p (m).

        The same map turns nominal guesses into θ̂(0) and the truth into θ for V.
        """
        return (
            self.base_k.reduce_parameters(theta_k_full(Pi, p)),
            self.base_z.reduce_parameters(theta_z_full(Pi, p)),
        )

    def embed_k(self, theta_k_base: np.ndarray) -> np.ndarray:
        full = np.zeros(N_K)
        full[self.idx_k] = theta_k_base
        return full

    def embed_z(self, theta_z_base: np.ndarray) -> np.ndarray:
        full = np.zeros(N_Z)
        full[self.idx_z] = theta_z_base
        return full

    # --- plain-Python evaluation (tests, monitors); the controller uses the kernels
    def Y_k(self, x, q, qd) -> np.ndarray:
        """Y_k(x, q, q̇) in base columns (2 × n_k), eq. (7)."""
        r, R, Jr, Jw = self.robot.kinematics(np.asarray(q, float))
        tip_velocity_basis(R, Jr, Jw, np.asarray(qd, float), self._G)
        out = np.empty((2, self.n_k))
        kinematic_regressor(np.asarray(x, float), self._G, self.idx_k, out)
        return out

    def phi(self, q) -> np.ndarray:
        """φ(q) in base columns (n_z,), so Z = φᵀ θ_z."""
        r, R, _, _ = self.robot.kinematics(np.asarray(q, float))
        depth_features(r, R, self._phi)
        return self._phi[self.idx_z].copy()

    def Y_z(self, q, xdot) -> np.ndarray:
        """Y_z(q, ẋ) = ẋ φᵀ in base columns (2 × n_z), eq. (6)."""
        return np.outer(np.asarray(xdot, float), self.phi(q))

    def J_hat(self, x, q, theta_k_base) -> np.ndarray:
        """Ĵ(q, θ̂_k) at image point x (2 × n)."""
        r, R, Jr, Jw = self.robot.kinematics(np.asarray(q, float))
        out = np.empty((2, self.robot.nv))
        jacobian_estimate(np.asarray(x, float), R, Jr, Jw, self.embed_k(theta_k_base), out)
        return out

    def Z_hat(self, q, theta_z_base) -> float:
        """Ẑ(q, θ̂_z) = φᵀ θ̂_z (m)."""
        return float(self.phi(q) @ np.asarray(theta_z_base, float))


def estimate_tool(kin: KinematicRegressors, theta_k: np.ndarray, theta_z: np.ndarray, Pi0: np.ndarray,
                  p0: np.ndarray, regularization: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """The tool offset p̂ (m) and projection Π̂ (3×4) that best explain θ̂_k, θ̂_z.

    θ_k and θ_z are products of camera and tool parameters, reduced to base
    coordinates, so the tool is not read off directly: this solves the nonlinear
    least-squares problem min ‖reduce(θ(Π, p)) − θ̂‖² (both vectors, each scaled by
    its norm) starting from the nominal (Π0, p0), with a small pull towards them
    (``regularization``) for the directions the robot cannot observe (a planar arm
    never sees the tool's offset along its joint axes). For plots and summaries;
    the controller never uses it.
    """
    import scipy.optimize

    th_k = np.asarray(theta_k, float)
    th_z = np.asarray(theta_z, float)
    sk = max(np.linalg.norm(th_k), 1e-12)
    sz = max(np.linalg.norm(th_z), 1e-12)
    x0 = np.concatenate([np.asarray(Pi0, float).reshape(-1), np.asarray(p0, float)])
    scale = np.abs(x0) + 1e-2

    def resid(u):
        x = x0 + u * scale
        Pi, p = x[:12].reshape(3, 4), x[12:]
        k, z = kin.parameters(Pi, p)
        return np.concatenate([(k - th_k) / sk, (z - th_z) / sz, regularization * u])

    sol = scipy.optimize.least_squares(resid, np.zeros_like(x0), method="lm", xtol=1e-12, ftol=1e-12)
    x = x0 + sol.x * scale
    return x[12:], x[:12].reshape(3, 4)
