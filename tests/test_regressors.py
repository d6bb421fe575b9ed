"""Tests of rfc.regressors and rfc.base_params (spec sections 2–3, eq. 3–7).

The truth is built here from the camera model and Pinocchio only: the tip
r_t = r + R_F p, its velocity ṙ_t = (J_r − [R_F p]× J_ω) q̇ (eq. 3), checked against a
finite difference and against a plant with the tool attached (rfc.tool.attach_tool);
x, Z and ẋ come from rfc.camera. The regressors must reproduce Z ẋ and Z exactly.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from rfc.base_params import BaseReduction
from rfc.camera import PinholeCamera
from rfc.regressors import KinematicRegressors, estimate_tool
from rfc.robot import RobotModel
from rfc.tool import attach_tool, tool_offset

# ---------------------------------------------------------------- helpers


def skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def tip(robot, q, p):
    r, R, _, _ = robot.kinematics(q)
    return r + R @ p


def tip_velocity(robot, q, qd, p):
    """ṙ_t = (J_r + J_t) q̇, J_t = −[R_F p]× J_ω (eq. 3)."""
    _, R, Jr, Jw = robot.kinematics(q)
    return (Jr - skew(R @ p) @ Jw) @ qd


def full_G(robot, q, qd):
    """G = [J_r q̇, ω × R_F e₁, ω × R_F e₂, ω × R_F e₃] (spec section 3), independently."""
    _, R, Jr, Jw = robot.kinematics(q)
    w = Jw @ qd
    return np.column_stack([Jr @ qd] + [np.cross(w, R[:, k]) for k in range(3)])


def full_Yk(robot, x, q, qd):
    """Y_k with all 36 columns: column 12 i + 4 j + k = E(x) e_i G_jk."""
    E = np.hstack([np.eye(2), -np.asarray(x, float).reshape(2, 1)])
    G = full_G(robot, q, qd)
    Y = np.empty((2, 36))
    for i in range(3):
        for j in range(3):
            for k in range(4):
                Y[:, 12 * i + 4 * j + k] = E[:, i] * G[j, k]
    return Y


def full_theta_k(Pi, p):
    pbar = np.concatenate([[1.0], p])
    return np.array([Pi[i, j] * pbar[k] for i in range(3) for j in range(3) for k in range(4)])


def full_phi(robot, q):
    """φ(q) = vec([p_F | R_F]) ⊕ 1 (13,), row-major: [r_j, R_j0, R_j1, R_j2] for j = 0..2, then 1."""
    r, R, _, _ = robot.kinematics(q)
    return np.concatenate([np.concatenate([[r[j]], R[j]]) for j in range(3)] + [[1.0]])


def full_theta_z(Pi, p):
    pbar = np.concatenate([[1.0], p])
    return np.concatenate([np.outer(Pi[2, :3], pbar).reshape(-1), [Pi[2, 3]]])


def random_unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def random_camera(rng, target):
    """A general pinhole camera looking near ``target`` (m): random pose, intrinsics, skew, u₀, v₀."""
    pos = target + rng.uniform(0.5, 2.0) * random_unit(rng)
    aim = target + 0.05 * rng.normal(size=3)
    up = random_unit(rng)
    while np.linalg.norm(np.cross(up, aim - pos)) < 0.3 * np.linalg.norm(aim - pos):
        up = random_unit(rng)
    au = rng.uniform(200.0, 2000.0)
    return PinholeCamera.looking_at(
        pos, aim, up, alpha_u=au, alpha_v=au * rng.uniform(0.8, 1.2), u0=rng.uniform(-300, 300),
        v0=rng.uniform(-300, 300), skew=rng.uniform(-40, 40), sensor=(-1e5, 1e5, -1e5, 1e5),
    )


def random_q(robot, rng):
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    return rng.uniform(np.maximum(lo, -np.pi), np.minimum(hi, np.pi))


def rel_close(a, b, rtol=1e-10):
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(np.linalg.norm(a), np.linalg.norm(b), 1e-300)
    assert np.linalg.norm(a - b) <= rtol * scale, (a, b)


# ---------------------------------------------------------------- fixtures (this module only)

ROBOTS = {
    # name: tool offsets p in the flange frame (m)
    "scara": [np.array([0.10, 0.02, 0.0]), tool_offset(0.07), np.array([-0.04, 0.09, 0.05])],
    "ur5": [np.array([0.02, -0.03, 0.15]), np.array([0.1, 0.05, -0.02])],
}


@pytest.fixture(scope="module")
def robots(scara, ur5):
    """conftest's SCARA (RobotModel.from_urdf('urdf/scara_tool.urdf', 'flange')) and UR5 ('tool0')."""
    return {"scara": scara, "ur5": ur5}


@pytest.fixture(scope="module")
def kins(robots):
    return {name: KinematicRegressors(robot, seed=0) for name, robot in robots.items()}


def plant_with_tool(robot, p):
    """The plant model: the same URDF with the tool appended, tip frame 'tool_tip'."""
    xml = attach_tool(robot.urdf_xml, p, parent=robot.flange)
    return RobotModel.from_urdf(xml, robot.flange, package_dirs=robot.package_dirs)


# ---------------------------------------------------------------- the ground truth itself


@pytest.mark.parametrize("name", ["scara", "ur5"])
def test_true_tip_velocity_matches_finite_difference_and_plant(robots, name):
    robot = robots[name]
    rng = np.random.default_rng(11)
    for p in ROBOTS[name]:
        plant = plant_with_tool(robot, p)
        fid = plant.frame_id("tool_tip")
        for _ in range(5):
            q, qd = random_q(robot, rng), rng.normal(size=robot.nv)
            rt, vt = tip(robot, q, p), tip_velocity(robot, q, qd, p)
            np.testing.assert_allclose(plant.frame_position(q, "tool_tip"), rt, atol=1e-12)
            h = 1e-6
            fd = (tip(robot, q + h * qd, p) - tip(robot, q - h * qd, p)) / (2 * h)
            np.testing.assert_allclose(fd, vt, atol=1e-8 * (1 + np.linalg.norm(vt)))
            J = pin.computeFrameJacobian(plant.model, plant.data, q, fid, pin.LOCAL_WORLD_ALIGNED)
            np.testing.assert_allclose(J[:3] @ qd, vt, atol=1e-12)


# ---------------------------------------------------------------- the identities of eq. (6)–(7)


def states(robot, rng, p, n):
    """n random (q, q̇, camera) with the tip in front of the camera; plus the PSD camera for a SCARA."""
    out = []
    for s in range(n):
        q, qd = random_q(robot, rng), rng.normal(size=robot.nv)
        rt = tip(robot, q, p)
        if robot.nv == 2 and s % 2:  # the paper's PSD camera, tilted, above the SCARA's plane
            cam = PinholeCamera.psd(rt + [0.03, -0.02, 0.0], rng.uniform(0.8, 1.4),
                                    rng.uniform(-15, 15), tilt_axis=[np.cos(s), np.sin(s), 0.0])
        else:
            cam = random_camera(rng, rt)
        out.append((q, qd, cam))
    return out


@pytest.mark.parametrize("name", ["scara", "ur5"])
def test_regressors_reproduce_Z_xdot_and_Z(robots, kins, name):
    robot, kin = robots[name], kins[name]
    rng = np.random.default_rng(2024)
    for p in ROBOTS[name]:
        for q, qd, cam in states(robot, rng, p, 8):
            Pi = cam.projection_matrix
            rt, vt = tip(robot, q, p), tip_velocity(robot, q, qd, p)
            x, Z = cam.project(rt)
            assert Z > 0
            xdot = cam.image_velocity(rt, vt)
            # the camera's ẋ is the derivative of its x along the motion
            h = 1e-6
            x_fd = (cam.project(tip(robot, q + h * qd, p))[0] - cam.project(tip(robot, q - h * qd, p))[0]) / (2 * h)
            np.testing.assert_allclose(xdot, x_fd, rtol=1e-6, atol=1e-7 * np.abs(x_fd).max())
            th_k, th_z = kin.parameters(Pi, p)
            assert th_k.shape == (kin.n_k,) and th_z.shape == (kin.n_z,)
            Zxd = Z * xdot
            rel_close(kin.Y_k(x, q, qd) @ th_k, Zxd)  # eq. (7)
            rel_close(kin.Y_z(q, xdot) @ th_z, Zxd)  # eq. (6)
            assert kin.Z_hat(q, th_z) == pytest.approx(Z, rel=1e-12)
            rel_close(kin.J_hat(x, q, th_k) @ qd, Zxd)  # Ĵ(θ_k) q̇ = J q̇
            # and Ĵ(θ_k) is the true image Jacobian J = L(x)(J_r + J_t), column by column
            L, _ = cam.interaction_matrix(rt)
            _, R, Jr, Jw = robot.kinematics(q)
            J_true = L @ (Jr - skew(R @ p) @ Jw)
            rel_close(kin.J_hat(x, q, th_k), J_true)


@pytest.mark.parametrize("name", ["scara", "ur5"])
def test_J_hat_matches_Y_k_for_any_theta(robots, kins, name):
    """Ĵ(q, θ̂) q̇ = Y_k(x, q, q̇) θ̂ for every θ̂ (not only the true one), column by column."""
    robot, kin = robots[name], kins[name]
    rng = np.random.default_rng(7)
    for _ in range(10):
        q = random_q(robot, rng)
        x = rng.uniform(-8, 8, size=2)
        th = rng.normal(size=kin.n_k) * rng.uniform(0.1, 100)
        Jh = kin.J_hat(x, q, th)
        assert Jh.shape == (2, robot.nv)
        for c in range(robot.nv):
            e = np.zeros(robot.nv)
            e[c] = 1.0
            rel_close(Jh[:, c], kin.Y_k(x, q, e) @ th, rtol=1e-12)
        qd = rng.normal(size=robot.nv)
        rel_close(Jh @ qd, kin.Y_k(x, q, qd) @ th, rtol=1e-12)
        # Ẑ is linear in θ̂_z too, and equals φ_fullᵀ θ_full for any full vector
        tz_full = rng.normal(size=13)
        assert kin.Z_hat(q, kin.base_z.reduce_parameters(tz_full)) == pytest.approx(
            full_phi(robot, q) @ tz_full, rel=1e-10, abs=1e-12 * np.abs(tz_full).max())


# ---------------------------------------------------------------- base parameters


@pytest.mark.parametrize("name", ["scara", "ur5"])
def test_full_and_base_regressors_agree_on_fresh_states(robots, kins, name):
    """Y_full θ_full = Y_B θ_base at states not used for the reduction (seed ≠ 0), any θ_full."""
    robot, kin = robots[name], kins[name]
    rng = np.random.default_rng(987654)
    for _ in range(20):
        q, qd = random_q(robot, rng), rng.normal(size=robot.nv)
        x = rng.uniform(-20, 20, size=2)  # beyond the ±5 used to build the reduction
        Yf = full_Yk(robot, x, q, qd)
        np.testing.assert_array_equal(kin.base_k.reduce_regressor(Yf).shape, (2, kin.n_k))
        rel_close(kin.base_k.reduce_regressor(Yf), kin.Y_k(x, q, qd), rtol=1e-13)
        for th_full in (rng.normal(size=36), full_theta_k(random_camera(rng, np.zeros(3)).projection_matrix,
                                                           rng.normal(scale=0.1, size=3))):
            rel_close(Yf @ th_full, kin.Y_k(x, q, qd) @ kin.base_k.reduce_parameters(th_full), rtol=1e-9)
        phi = full_phi(robot, q)
        rel_close(phi[kin.base_z.independent], kin.phi(q), rtol=1e-14)
        tz = rng.normal(size=13)
        assert kin.phi(q) @ kin.base_z.reduce_parameters(tz) == pytest.approx(phi @ tz, rel=1e-9, abs=1e-12)
        xdot = rng.normal(size=2)
        rel_close(np.outer(xdot, phi) @ tz, kin.Y_z(q, xdot) @ kin.base_z.reduce_parameters(tz), rtol=1e-9)
    # parameters() is the reduction of the full θ's of the spec
    cam = random_camera(rng, np.zeros(3))
    p = rng.normal(scale=0.1, size=3)
    th_k, th_z = kin.parameters(cam.projection_matrix, p)
    rel_close(th_k, kin.base_k.reduce_parameters(full_theta_k(cam.projection_matrix, p)), rtol=1e-14)
    rel_close(th_z, kin.base_z.reduce_parameters(full_theta_z(cam.projection_matrix, p)), rtol=1e-14)


def test_base_sizes_match_theory(kins):
    """Expected numbers of base parameters (n_k of 36, n_z of 13).

    Y_k column (i, j, k) is E(x) e_i G_jk. Row 0 of the stacked Y_k involves the i = 0 and
    i = 2 columns as G_jk − x₀ G'_jk; since x is sampled independently of (q, q̇), a
    combination vanishes for all samples only if it vanishes separately for each i, so
    n_k = 3 · rank{G_jk(q, q̇)} (the span of the 12 scalar functions G_jk).

    SCARA (two vertical revolute axes, flange in the plane z = 0.40, R_F = Rot_z(ψ),
    ψ = q₁ + q₂, ω = (0, 0, ψ̇)):
      G_·0 = J_r q̇ = (−l₁ s₁ q̇₁ − l₂ s₁₂ ψ̇,  l₁ c₁ q̇₁ + l₂ c₁₂ ψ̇,  0)   (no z component)
      G_·1 = ω × R_F e₁ = ψ̇ (−s₁₂, c₁₂, 0)
      G_·2 = ω × R_F e₂ = ψ̇ (−c₁₂, −s₁₂, 0)   (= the same two functions, permuted, negated)
      G_·3 = ω × R_F e₃ = 0                  (ω ∥ e₃ = R_F e₃)
    so the span is {s₁ q̇₁, c₁ q̇₁, s₁₂ ψ̇, c₁₂ ψ̇}: rank 4, n_k = 3 · 4 = 12.
    φ = (r₀, R₀₀, R₀₁, R₀₂, r₁, R₁₀, R₁₁, R₁₂, r₂, R₂₀, R₂₁, R₂₂, 1) with
    r₀ = l₁c₁ + l₂c₁₂, r₁ = l₁s₁ + l₂s₁₂, r₂ = 0.40, R = [[c₁₂, −s₁₂, 0], [s₁₂, c₁₂, 0], [0, 0, 1]]:
    the span is {c₁, s₁, c₁₂, s₁₂, 1}, n_z = 5.

    UR5 (6 DoF, generic): J_r q̇ and ω are independent arbitrary vectors, and [ω]× R_F spans
    all 3×3 matrices as (ω, R_F) range over R³ × SO(3): rank 12, n_k = 36; (r, R_F, 1) with
    R_F over SO(3) (which spans all 3×3 matrices) and r free: n_z = 13 (no reduction).
    """
    assert (kins["scara"].n_k, kins["scara"].n_z) == (12, 5)
    assert (kins["ur5"].n_k, kins["ur5"].n_z) == (36, 13)
    # and the SCARA's kept depth columns contain the constant only once
    # (r₂ = 0.40, R₂₂ = 1 and the 1 are all multiples of the same constant function)
    assert len(set(kins["scara"].idx_z.tolist()) & {8, 11, 12}) == 1


def test_reduction_independent_of_sampling_seed(scara):
    """Another sampling seed gives the same base space (Y_B θ_base agrees for any θ_full)."""
    a, b = KinematicRegressors(scara, seed=0), KinematicRegressors(scara, seed=5, samples=60)
    assert (a.n_k, a.n_z) == (b.n_k, b.n_z)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, qd, x = random_q(scara, rng), rng.normal(size=2), rng.uniform(-5, 5, 2)
        th = rng.normal(size=36)
        rel_close(a.Y_k(x, q, qd) @ a.base_k.reduce_parameters(th), b.Y_k(x, q, qd) @ b.base_k.reduce_parameters(th),
                  rtol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_base_reduction_planted_dependencies(seed):
    rng = np.random.default_rng(seed)
    rows, n_ind, n_dep = 120, 7, 5
    A = rng.normal(size=(rows, n_ind)) * rng.uniform(0.01, 100, n_ind)  # badly scaled columns
    C = rng.normal(size=(n_ind, n_dep))
    C[rng.random(C.shape) < 0.4] = 0.0
    extra = np.column_stack([np.zeros(rows), A[:, 0], 3.0 * A[:, 2] - A[:, 4]])  # zero, duplicate, combo
    Y = np.hstack([A, A @ C, extra])
    perm = rng.permutation(Y.shape[1])
    Y = Y[:, perm]
    rank = np.linalg.matrix_rank(Y)
    assert rank == n_ind
    red = BaseReduction.from_samples(Y)
    assert red.n_full == Y.shape[1]
    assert red.n_base == rank
    assert np.linalg.matrix_rank(Y[:, red.independent]) == rank
    assert sorted(red.independent.tolist() + red.dependent.tolist()) == list(range(Y.shape[1]))
    np.testing.assert_allclose(Y[:, red.dependent], Y[:, red.independent] @ red.K,
                               atol=1e-9 * np.abs(Y).max())
    for _ in range(5):
        th = rng.normal(size=Y.shape[1])
        rel_close(Y @ th, red.reduce_regressor(Y) @ red.reduce_parameters(th), rtol=1e-9)
    # on fresh rows with the same dependencies the reduction still holds
    A2 = rng.normal(size=(10, n_ind))
    Y2 = np.hstack([A2, A2 @ C, np.column_stack([np.zeros(10), A2[:, 0], 3.0 * A2[:, 2] - A2[:, 4]])])[:, perm]
    th = rng.normal(size=Y.shape[1])
    rel_close(Y2 @ th, red.reduce_regressor(Y2) @ red.reduce_parameters(th), rtol=1e-9)


def test_base_reduction_keeps_a_nearly_dependent_column():
    """A column A₁ + 1e-6 noise is truly independent (relative size 1e-6 ≫ rtol = 1e-9): kept."""
    rng = np.random.default_rng(9)
    A = rng.normal(size=(100, 5))
    near = A[:, 1] + 1e-6 * rng.normal(size=100)
    Y = np.column_stack([A, near, A @ rng.normal(size=5)])
    assert np.linalg.matrix_rank(Y) == 6
    red = BaseReduction.from_samples(Y)
    assert red.n_base == 6
    assert red.dependent.size == 1
    th = rng.normal(size=7)
    rel_close(Y @ th, red.reduce_regressor(Y) @ red.reduce_parameters(th), rtol=1e-7)


def test_base_reduction_full_rank_keeps_everything():
    Y = np.random.default_rng(4).normal(size=(50, 6))
    red = BaseReduction.from_samples(Y)
    assert red.n_base == 6 and red.dependent.size == 0
    np.testing.assert_array_equal(red.independent, np.arange(6))


# ---------------------------------------------------------------- estimate_tool


@pytest.mark.parametrize(
    "p_true, tilt, height",
    [((0.10, 0.02, 0.0), 6.6, 1.1), ((0.12, -0.05, 0.0), -10.0, 0.9), ((0.05, 0.08, 0.03), 3.0, 1.2)],
)
def test_estimate_tool_recovers_in_plane_offset(kins, p_true, tilt, height):
    kin = kins["scara"]
    p_true = np.array(p_true)
    true_cam = PinholeCamera.psd([0.45, 0.3, 0.4], height, tilt)
    nominal = PinholeCamera.psd([0.40, 0.25, 0.4], 1.3, 0.0, focal_scale=1.1)  # 10 % focal error, untilted
    th_k, th_z = kin.parameters(true_cam.projection_matrix, p_true)
    p_hat, Pi_hat = estimate_tool(kin, th_k, th_z, nominal.projection_matrix, tool_offset(0.07))
    assert p_hat.shape == (3,) and Pi_hat.shape == (3, 4)
    np.testing.assert_allclose(p_hat[:2], p_true[:2], atol=1e-3)
    # the estimate explains the base parameters (what the robot can observe)
    k_hat, z_hat = kin.parameters(Pi_hat, p_hat)
    rel_close(k_hat, th_k, rtol=1e-2)
    rel_close(z_hat, th_z, rtol=1e-2)
