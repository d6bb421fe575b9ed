"""The controller (eq. 22–31) against an independent plain-numpy reading of the spec."""

from __future__ import annotations

import gc

import numpy as np
import pytest

from rfc.camera import Measurement
from rfc.controller import D_W
from rfc.errors import DepthEstimateError, SingularJacobianError
from rfc.experiments import paper_config, with_changes
from rfc.setup import build


PAPER_LAW = {"controller": {"reference": "paper"}, "cartesian": {"fade_s": 0.0}, "adaptation": {"projection": False}}


@pytest.fixture(scope="module")
def setup():
    """The paper's experiment with the paper's reference law (25)-(27), no fade, no projection."""
    return build(with_changes(paper_config(), PAPER_LAW))


@pytest.fixture(scope="module")
def clock_setup():
    """The default config: the trajectory clock with the fade."""
    return build(paper_config())


def smooth(u):
    """σ(u) = 10u³ − 15u⁴ + 6u⁵ on [0, 1] and its derivative, written out."""
    u = min(max(u, 0.0), 1.0)
    return 10 * u**3 - 15 * u**4 + 6 * u**5, 30 * u**2 - 60 * u**3 + 30 * u**4


def reference_clock_step(s, theta, q, qd, x, xdot, th_k, th_z, th_d, qr_dd):
    """The clock law of spec 8.1 with the fade of 8.5 d, with matrices and pinv (no shortcuts)."""
    c = s.controller
    g = c.gains
    reg, box, kin, robot, tr = s.regions, s.box, s.kin, s.known, s.trajectory
    Tc, Tw = s.cfg["cartesian"]["fade_s"], s.cfg["controller"]["T_w"]
    r, R, Jr, Jw = robot.kinematics(q)
    _, dEr = box.potential(r)
    sc, dsc = smooth(theta / Tc)
    ar = g.alpha_r * (1.0 - sc)
    J = kin.J_hat(x, q, th_k)
    Z = kin.Z_hat(q, th_z)
    tau_v = max(0.0, theta - Tc)
    w, dw = smooth(tau_v / Tw)
    dw = dw / Tw if theta > Tc else 0.0
    xv = tr.radius * np.array([np.cos(tr.omega * tau_v), np.sin(tr.omega * tau_v)])
    xvd = tr.omega * np.array([-xv[1], xv[0]])
    xd = np.asarray(tr.centre) + w * xv
    dxd_dtheta = dw * xv + w * xvd
    gx, _ = reg.w(x)  # the clock rate g(x) = σ(−f_Er/δ)
    _, gT = reg.P_T(x, xd)
    _, gE = reg.P_E(x)
    dEx = gT + gE
    xb = np.where(x >= xd, reg.xb_plus, reg.xb_minus)
    S = np.diag((xb - x) / (xb - xd))
    xa = S @ (gx * dxd_dtheta)
    Jp = np.linalg.pinv(J)
    u = g.alpha_x * J.T @ dEx / Z + ar * Jr.T @ dEr
    qr_d = Jp @ (Z * xa) - u
    s_hat = qd - qr_d
    Yd = robot.regressor(q, qd, qr_d, qr_dd)[:, c.idx_d]
    tau = -g.k_p * u - c.K_s @ s_hat + Yd @ th_d
    D = s_hat @ c.K_s @ s_hat + g.k_p * u @ u + g.k_p * g.alpha_r * (dsc / Tc) * gx * box.potential(r)[0]
    return {"qr_d": qr_d, "tau": tau, "x_d": xd, "rate": gx, "dissipation": D,
            "dthk": g.k_p * g.alpha_x * c.L_k @ kin.Y_k(x, q, qd).T @ dEx / Z,
            "dthz": -g.k_p * g.alpha_x * c.L_z @ kin.Y_z(q, xdot).T @ dEx / Z}


def reference_step(s, t, q, qd, x, xdot, th_k, th_z, th_d, qr_dd):
    """Eq. (22)-(31) written out with matrices, pinv and solve (no shortcuts)."""
    c = s.controller
    g = c.gains
    reg, box, kin, robot = s.regions, s.box, s.kin, s.known
    r, R, Jr, Jw = robot.kinematics(q)
    PC, dEr = box.potential(r)
    out = {}
    if x is None:
        qr_d = -g.alpha_r * Jr.T @ dEr
        s_hat = qd - qr_d
        Yd = robot.regressor(q, qd, qr_d, qr_dd)[:, c.idx_d]
        out["qr_d"] = qr_d
        out["tau"] = -g.k_p * g.alpha_r * Jr.T @ dEr - c.K_s @ s_hat + Yd @ th_d
        out["dthk"] = np.zeros_like(th_k)
        out["dthz"] = np.zeros_like(th_z)
        out["dthd"] = -c.L_d @ Yd.T @ s_hat
        return out
    J = kin.J_hat(x, q, th_k)
    Z = kin.Z_hat(q, th_z)
    xv = np.array([s.trajectory.radius * np.cos(s.trajectory.omega * t), s.trajectory.radius * np.sin(s.trajectory.omega * t)])
    xvd = s.trajectory.omega * np.array([-xv[1], xv[0]])
    w, cw = reg.w(x)
    xd = np.asarray(s.trajectory.centre) + w * xv
    _, gT = reg.P_T(x, xd)
    _, gE = reg.P_E(x)
    dEx = gT + gE
    xb = np.where(x >= xd, reg.xb_plus, reg.xb_minus)
    S = np.diag((xb - x) / (xb - xd))
    xf = w * S @ xvd
    A = S @ np.outer(xv, cw)  # the exact rank-one block of (24)
    Jp = np.linalg.pinv(J)
    B = np.eye(robot.nv) - Jp @ (Z * A / Z) @ J
    rhs = Jp @ (Z * xf) - g.alpha_x * J.T @ dEx / Z - g.alpha_r * Jr.T @ dEr
    qr_d = np.linalg.solve(B, rhs)
    s_hat = qd - qr_d
    Yd = robot.regressor(q, qd, qr_d, qr_dd)[:, c.idx_d]
    tau = -B.T @ (g.k_p * g.alpha_x * J.T @ dEx / Z + g.k_p * g.alpha_r * Jr.T @ dEr) - c.K_s @ s_hat + Yd @ th_d
    Yk = kin.Y_k(x, q, qd)
    Yz = kin.Y_z(q, xdot)
    out.update(qr_d=qr_d, tau=tau, dthd=-c.L_d @ Yd.T @ s_hat,
               dthk=g.k_p * g.alpha_x * c.L_k @ Yk.T @ dEx / Z,
               dthz=-g.k_p * g.alpha_x * c.L_z @ Yz.T @ dEx / Z,
               sq_25=qd - Jp @ (Z * (S @ (w * xvd + xv * (cw @ (J @ qd / Z))))) + g.alpha_x * J.T @ dEx / Z
               + g.alpha_r * Jr.T @ dEr, B=B, s_hat=s_hat)
    return out


def controller_step(s, t, q, qd, meas):
    c = s.controller
    th = (c.theta_k.copy(), c.theta_z.copy(), c.theta_d.copy())
    tau = c.step(t, q, qd, meas).copy()
    dt = c.dt
    # θ̂˙_k, θ̂˙_z as the controller computed them; θ̂˙_d from the Euler update (round-off ~1e-13)
    return tau, c.qr_d.copy(), [c._dthk.copy(), c._dthz.copy(), (c.theta_d - th[2]) / dt], th


def random_in_view_state(s, rng):
    """A joint state whose true tip projects inside the reference/task regions."""
    reg = s.regions
    while True:
        q = s.q0 + rng.uniform(-0.6, 0.6, size=2) + np.array([0.6, -0.2])
        p = s.plant.kinematics(q)[0]
        x = s.camera.measure(p)
        if x is not None and reg.f_E(x) < -0.2:
            return q, x


def test_in_view_step_matches_reference(setup):
    s = setup
    c = s.controller
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(40):
        c.reset()
        # perturb the estimates so the test does not only pass at θ̂(0)
        c.theta_k = c.theta_k0 * (1 + 0.05 * rng.standard_normal(c.theta_k0.size))
        c.theta_z = c.theta_z0 + 0.01 * rng.standard_normal(c.theta_z0.size)
        c._thk_full = s.kin.embed_k(c.theta_k)
        c._thz_full = s.kin.embed_z(c.theta_z)
        q, x = random_in_view_state(s, rng)
        qd = rng.normal(scale=0.3, size=2)
        xdot = rng.normal(scale=0.5, size=2)
        t = rng.uniform(0, 30)
        tau, qr_d, dth, th = controller_step(s, t, q, qd, Measurement(x, xdot, t))
        ref = reference_step(s, t, q, qd, x, xdot, th[0], th[1], th[2], np.zeros(2))
        np.testing.assert_allclose(qr_d, ref["qr_d"], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(tau, ref["tau"], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(dth[0], ref["dthk"], rtol=1e-7, atol=1e-14)
        np.testing.assert_allclose(dth[1], ref["dthz"], rtol=1e-7, atol=1e-14)
        np.testing.assert_allclose(dth[2], ref["dthd"], rtol=1e-6, atol=1e-11)
        # (25) and (26)-(27): s_q = B s_hat
        np.testing.assert_allclose(ref["sq_25"], ref["B"] @ ref["s_hat"], rtol=1e-9, atol=1e-12)
        checked += c.diag[D_W] > 0
    assert checked > 5, "too few samples had w > 0: the A block was barely exercised"


def test_clock_step_matches_reference(clock_setup):
    """The default law (spec 8.1 clock, 8.5 d fade) against the plain-numpy reading, at
    clock values before, inside and after the fade (B = I: no det B anywhere)."""
    s = clock_setup
    c = s.controller
    rng = np.random.default_rng(4)
    Tc = s.cfg["cartesian"]["fade_s"]
    moving = 0
    for k in range(30):
        c.reset()
        c.clock = [0.0, 0.4 * Tc, 0.9 * Tc, Tc + 0.7, Tc + 5.0][k % 5]
        theta = c.clock
        c.confidence = min(theta, Tc + c.T_w)  # seen throughout: c = ϑ up to its cap (spec 9.1)
        q, x = random_in_view_state(s, rng)
        qd = rng.normal(scale=0.3, size=2)
        xdot = rng.normal(scale=0.5, size=2)
        tau, qr_d, dth, th = controller_step(s, 7.0, q, qd, Measurement(x, xdot, 7.0))
        ref = reference_clock_step(s, theta, q, qd, x, xdot, th[0], th[1], th[2], np.zeros(2))
        np.testing.assert_allclose(qr_d, ref["qr_d"], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(tau, ref["tau"], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(c.diag[1:3], ref["x_d"], rtol=1e-12)
        np.testing.assert_allclose(dth[0], ref["dthk"], rtol=1e-7, atol=1e-14)
        np.testing.assert_allclose(dth[1], ref["dthz"], rtol=1e-7, atol=1e-14)
        assert c.dissipation == pytest.approx(ref["dissipation"], rel=1e-9)
        assert c.clock == pytest.approx(theta + c.dt * ref["rate"], abs=1e-15)  # ϑ̇ = g(x)
        moving += ref["rate"] > 0 and theta > Tc
    assert moving > 3, "too few samples with a moving x_d and g > 0"


def test_unseen_after_the_fade_lowers_the_confidence_not_the_clock(clock_setup):
    """Spec 9.1: unseen (and no prediction to hold), ϑ stays where it is and the confidence c falls at
    rate 1: x_d returns to x_c within T_w, then the Cartesian pull within T_c; no state jumps."""
    s = clock_setup
    c = s.controller
    Tc, Tw = s.cfg["cartesian"]["fade_s"], c.T_w
    c.reset()
    c.clock = Tc + 4.0
    c.confidence = Tc + Tw
    c.step(1.0, s.q0.copy(), np.zeros(2), None)
    assert c.clock == Tc + 4.0
    assert c.confidence == pytest.approx(Tc + Tw - c.dt)
    assert c.fade == 0.0  # the fade factor at c = T_c + T_w
    out = np.zeros(4)
    xd = []
    for _ in range(int(round((Tc + Tw) / c.dt)) + 5):
        c.step(1.0, s.q0.copy(), np.zeros(2), None)
        c.desired(1.0, c.clock, out, c.confidence)
        xd.append(out[:2].copy())
        assert c.clock == Tc + 4.0
    assert c.confidence == 0.0 and c.fade == 1.0  # the whole Cartesian pull is back
    xd = np.array(xd)
    step = np.abs(np.diff(xd, axis=0)).max()
    # x_d − x_c = σ(max(0, c − T_c)/T_w) x_v: its rate is at most max σ' · |x_v| / T_w = 1.875 r / T_w
    assert step <= 1.875 * s.trajectory.radius / Tw * c.dt * (1 + 1e-6)
    assert np.all(xd[-1] == 0.0)  # back at x_c
    c.reset()


def test_out_of_view_only_the_cartesian_term_acts(setup):
    s = setup
    c = s.controller
    c.reset()
    rng = np.random.default_rng(1)
    q = s.q0.copy()
    qd = rng.normal(scale=0.2, size=2)
    tau, qr_d, dth, th = controller_step(s, 0.0, q, qd, None)
    ref = reference_step(s, 0.0, q, qd, None, None, th[0], th[1], th[2], np.zeros(2))
    np.testing.assert_allclose(qr_d, ref["qr_d"], rtol=1e-12)
    np.testing.assert_allclose(tau, ref["tau"], rtol=1e-12)
    assert np.all(dth[0] == 0) and np.all(dth[1] == 0), "theta_k, theta_z must be frozen out of view"
    np.testing.assert_array_equal(c.theta_k, th[0])
    np.testing.assert_array_equal(c.theta_z, th[1])
    assert np.linalg.norm(qr_d) > 0, "the start is outside the box: the Cartesian term must act"
    assert c.diag[D_W] == 0.0  # w = 0


def test_filtered_qr_dd_is_a_low_passed_difference(setup):
    s = setup
    c = s.controller
    c.reset()
    q, qd = s.q0.copy(), np.zeros(2)
    c.step(0.0, q, qd, None)
    v0 = c.qr_d.copy()
    q1 = q + np.array([0.01, -0.02])
    c.step(c.dt, q1, qd, None)
    v1 = c.qr_d.copy()
    k = c.dt / (c.qr_dd_filter_s + c.dt)
    np.testing.assert_allclose(c.qr_dd, k * (v1 - v0) / c.dt, rtol=1e-12)


def test_exact_qr_dd_is_the_time_derivative_along_the_motion():
    s = build(with_changes(paper_config(), {"sim": {"qr_dd": "exact"}}))
    c = s.controller
    rng = np.random.default_rng(5)
    q, x = random_in_view_state(s, rng)
    qd = rng.normal(scale=0.3, size=2)
    xdot = rng.normal(scale=0.5, size=2)
    t = 3.0
    c.reset()
    c.step(t, q, qd, Measurement(x, xdot, t))
    analytic = c.qr_dd.copy()
    # independent: evaluate q̂˙_r at two nearby instants of the motion with the same θ̂ update
    h = 1e-5
    vals = []
    for sgn in (1, -1):
        c.reset()
        th_k0, th_z0 = c.theta_k.copy(), c.theta_z.copy()
        c.step(t, q, qd, Measurement(x, xdot, t))  # to learn θ̂˙
        dk = (c.theta_k - th_k0) / c.dt
        dz = (c.theta_z - th_z0) / c.dt
        c.reset()
        c.theta_k = th_k0 + sgn * h * dk
        c.theta_z = th_z0 + sgn * h * dz
        c._thk_full = s.kin.embed_k(c.theta_k)
        c._thz_full = s.kin.embed_z(c.theta_z)
        c.step(t + sgn * h, q + sgn * h * qd, qd, Measurement(x + sgn * h * xdot, xdot, t))
        vals.append(c.qr_d.copy())
    fd = (vals[0] - vals[1]) / (2 * h)
    np.testing.assert_allclose(analytic, fd, rtol=1e-4, atol=1e-8)


def test_singular_J_hat_is_reported_not_divided(setup):
    s = setup
    c = s.controller
    c.reset()
    c.theta_k = np.zeros_like(c.theta_k)  # Ĵ = 0
    c._thk_full = s.kin.embed_k(c.theta_k)
    rng = np.random.default_rng(0)
    q, x = random_in_view_state(s, rng)
    with pytest.raises(SingularJacobianError, match="J_hat is near-singular"):
        c.step(1.0, q, np.zeros(2), Measurement(x, np.zeros(2), 1.0))
    c.reset()


def test_non_positive_depth_is_reported(setup):
    s = setup
    c = s.controller
    c.reset()
    c.theta_z = -c.theta_z0
    c._thz_full = s.kin.embed_z(c.theta_z)
    q, x = random_in_view_state(s, np.random.default_rng(0))
    with pytest.raises(DepthEstimateError, match="Z_hat = -"):
        c.step(1.0, q, np.zeros(2), Measurement(x, np.zeros(2), 1.0))
    c.reset()


def _reachable(obj, limit=20000):
    """Every object reachable from ``obj`` through references (breadth first)."""
    seen = {id(obj): obj}
    todo = [obj]
    while todo and len(seen) < limit:
        o = todo.pop()
        for r in gc.get_referents(o):
            if id(r) not in seen and not isinstance(r, type):
                seen[id(r)] = r
                todo.append(r)
    return seen.values()


def test_controller_cannot_reach_the_truth(setup):
    """Nothing reachable from the controller is the plant, the true camera or a true parameter."""
    s = setup
    reach = list(_reachable(s.controller))
    ids = {id(o) for o in reach}
    for forbidden in (s.plant, s.camera, s.sensor, s.truth, s.truth.theta_k, s.truth.theta_z, s.truth.theta_d):
        assert id(forbidden) not in ids
    true_Pi = s.camera.projection_matrix
    p_true = s.truth.tool_offset
    for o in reach:
        if isinstance(o, np.ndarray) and o.dtype.kind == "f":
            assert not (o.shape == true_Pi.shape and np.allclose(o, true_Pi)), "true projection matrix reachable"
            assert not (o.shape == p_true.shape and np.allclose(o, p_true)), "true tool offset reachable"
            assert not (o.shape == s.truth.theta_k.shape and np.allclose(o, s.truth.theta_k))
    # and the step signature takes only what a real controller has
    import inspect

    assert list(inspect.signature(type(s.controller).step).parameters) == ["self", "t", "q", "qd", "measurement"]
