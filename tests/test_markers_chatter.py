"""Issue #18 (branch chatter20): two options of the weak-direction metric W = I + β w J̃ᵀ(J̃J̃ᵀ + λI)⁻²J̃
(docs/theory.md, "A weak-direction gain", "W as markers enter, and W's basis"):

* ``gains.weak_basis = "nominal"``: J̃ from the nominal Ẑ₀⁻¹Ĵ₀ (θ̂_k(0), θ̂_z(0)) at the step's q and measured x
  instead of the adapted estimate's;
* ``gains.weak_activation = "all_markers"``: J̃ the unweighted rows of every marker and β × Π_a g_a, instead of
  marker a's rows × g_a (a marker partly in its reference region, small g_a, made a weak direction of its own).

Their rows against an independent computation, the independence of the estimate and of the truth, W's bounds, the
kernel against the reference, and the energy oracle with them on."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

from rfc.config import load, validate
from rfc.errors import ConfigError

EXAMPLE = Path(__file__).resolve().parent.parent / "rfc" / "experiments" / "ur5_markers.toml"
SECONDS = 7.0  # every marker in view, the fade over and x_d's ramp w reaching 1 (W fades in with w)


def _cfg(weak_gain=30.0, weak_damping=1.0, basis="nominal", activation="per_marker"):
    cfg = load(EXAMPLE)
    cfg["gains"]["weak_gain"] = weak_gain
    cfg["gains"]["weak_damping"] = weak_damping
    cfg["gains"]["weak_basis"] = basis
    cfg["gains"]["weak_activation"] = activation
    return cfg


def test_the_key_is_checked_and_off_by_default():
    raw = tomllib.loads(EXAMPLE.read_text())
    bad = copy.deepcopy(raw)
    bad["gains"]["weak_basis"] = "truth"
    with pytest.raises(ConfigError, match="gains.weak_basis.*'estimate', 'nominal'"):
        validate(bad)
    bad = copy.deepcopy(raw)
    bad["gains"]["weak_activation"] = "some"
    with pytest.raises(ConfigError, match="gains.weak_activation.*'per_marker', 'all_markers'"):
        validate(bad)
    bare = copy.deepcopy(raw)
    bare["gains"].pop("weak_basis", None)
    bare["gains"].pop("weak_activation", None)
    assert validate(bare)["gains"]["weak_basis"] == "estimate"
    assert validate(bare)["gains"]["weak_activation"] == "per_marker"
    from rfc.markers import MarkerController

    with pytest.raises(ConfigError, match="gains.weak_basis"):
        MarkerController.set_weak_gain(object.__new__(MarkerController), 1.0, 1.0, "true")
    with pytest.raises(ConfigError, match="gains.weak_activation"):
        MarkerController.set_weak_gain(object.__new__(MarkerController), 1.0, 1.0, "nominal", "any")


def test_a_replaced_activation_or_basis_takes_the_reference_path(monkeypatch):
    """The kernel does not call weak_activation / weak_nominal_rows: a test that replaces them must get the
    reference path (MarkerController.uses_kernel), or the replacement would be ignored."""
    from rfc.markers import MarkerController
    from rfc.setup import build

    s = build(_cfg(30.0, 1.0, "nominal", "all_markers"))
    assert s.controller.uses_kernel()
    for name in ("weak_activation", "weak_nominal_rows"):
        with monkeypatch.context() as mp:
            orig = getattr(MarkerController, name)
            mp.setattr(MarkerController, name, lambda self, *a, _o=orig: _o(self, *a))
            assert not s.controller.uses_kernel(), name
    assert s.controller.uses_kernel()


@pytest.fixture(scope="module")
def nominal_setup():
    from rfc.setup import build

    return build(_cfg(30.0, 1.0, "nominal"))


def _rows_at(s, q, x, theta_k=None):
    """weak_nominal_rows at (q, x) as the law's step calls it (Γ, φ of the known arm at q)."""
    from rfc.markers import gamma_basis

    c = s.controller
    if theta_k is not None:  # an adapted estimate: W's nominal basis must not see it
        c._thk_full = c.kin.embed_k(theta_k)
    J6, H = c.robot.flange_jacobian(q)
    r, R = H[:3, 3].copy(), H[:3, :3].copy()
    Gam = gamma_basis(R, J6[:3], J6[3:])
    phi = c.kin.phi_full(r, R)[:, c.kin.idx_z]
    return c.weak_nominal_rows(x, Gam, phi, np.ones(c.m), np.ones(c.m, bool))


def test_the_nominal_rows_are_the_nominal_image_jacobian(nominal_setup):
    """At the nominal pattern's own image, Ẑ₀⁻¹Ĵ₀ of weak_nominal_rows is ∂x/∂q of the nominal markers through the
    nominal camera (central differences: an independent computation), whatever θ̂_k holds; the truth does not enter
    (another true tool and camera give the same bits)."""
    from rfc.setup import build

    s = nominal_setup
    c = s.controller
    cam = s.camera_nominal
    P = np.asarray(s.cfg["tool"]["nominal_markers"], float)
    q = np.asarray(s.cfg["start"]["q_ref"], float)

    def image(qq):
        r, R, _, _ = s.known.kinematics(qq)
        return cam.project_each(r + P @ R.T)[0].reshape(-1)

    x = image(q)
    h = 1e-6
    E = np.eye(len(q))
    Jfd = np.column_stack([(image(q + h * E[i]) - image(q - h * E[i])) / (2 * h) for i in range(len(q))])
    J0, Z0, g0 = _rows_at(s, q, x)
    np.testing.assert_allclose(J0 / np.repeat(Z0, 2)[:, None], Jfd, rtol=1e-5, atol=1e-6 * np.abs(Jfd).max())
    assert np.all(g0 == 1.0)
    moved = c.theta_k0 * (1.0 + 0.3 * np.sin(np.arange(c.theta_k0.size)))  # an estimate far from the nominal
    J1, Z1, _ = _rows_at(s, q, x, moved)
    assert np.array_equal(J1, J0) and np.array_equal(Z1, Z0)
    assert not np.allclose(c.kin.J_hat(x, q, moved), J0)  # (the estimate's rows do move)
    cfg = _cfg(30.0, 1.0, "nominal")
    t = cfg["tool"]
    t["true_markers"] = [t["true_markers"][0], [0.06, -0.03, -0.07], [0.08, 0.05, 0.03]]
    cfg["camera"]["true"] = dict(cfg["camera"]["true"], height=1.3, tilt_deg=9.0, roll_deg=7.0)
    other = build(cfg)
    J2, Z2, _ = _rows_at(other, q, x)
    assert np.array_equal(J2, J0) and np.array_equal(Z2, Z0)


def test_the_nominal_metric_keeps_its_bounds(nominal_setup):
    """W from the nominal rows is symmetric, I ≤ W ≤ (1 + β/(4λ)) I, and (W − I)u, uᵀ(W − I)u of weak_term are
    those of the explicit matrix (what the proof of V̇ = −D needs of any basis)."""
    s = nominal_setup
    c = s.controller
    q = np.asarray(s.cfg["start"]["q_ref"], float)
    x = c.x_c + 0.3
    J0, Z0, g0 = _rows_at(s, q, x)
    gw = np.array([1.0, 0.6, 0.2]) * g0
    seen = np.ones(c.m, bool)
    beta, lam = c.weak_beta, c.weak_lambda
    Jt, A = c.weak_metric(J0, Z0, gw, seen)
    Ai = np.linalg.inv(A)
    W = np.eye(c.n) + beta * Jt.T @ Ai @ Ai @ Jt
    np.testing.assert_allclose(W, W.T, atol=1e-12 * np.abs(W).max())
    ev = np.linalg.eigvalsh(0.5 * (W + W.T))
    assert ev.min() >= 1.0 - 1e-9 and ev.max() <= 1.0 + beta / (4.0 * lam) + 1e-9
    u = np.random.default_rng(20).normal(size=c.n)
    dW, dD = c.weak_term(J0, Z0, gw, seen, u, beta)
    np.testing.assert_allclose(dW, (W - np.eye(c.n)) @ u, rtol=1e-9, atol=1e-12)
    assert dD == pytest.approx(float(u @ (W - np.eye(c.n)) @ u), rel=1e-9) and dD >= 0.0


def test_a_marker_partly_in_makes_no_weak_direction_with_all_markers(nominal_setup):
    """The failure "all_markers" removes, measured on the formula: with marker a's rows × g_a, a marker at a small
    g_a brings rows of singular value ∝ g_a into J̃, so at g_a σ_a ≈ √λ W boosts that marker's strong image
    direction by nearly its maximum 1 + β/(4λ); with "all_markers" β × Π g_a is ≤ g_a β, so the boost is at most
    1 + g_a β/(4λ) there, and with a marker out (g = 0, or not seen) W = I; with every g_a = 1 the two agree."""
    s = nominal_setup
    c = s.controller
    q = np.asarray(s.cfg["start"]["q_ref"], float)
    x = c.x_c.copy()
    J = s.kin.J_hat(x, q, c.theta_k0)
    Zh = s.kin.Z_hat(q, c.theta_z0)
    seen = np.ones(c.m, bool)
    s2n = c.weak_beta / 30.0  # σ²_min of the nominal at the design's pose (the setup's b = 30)
    beta, lam = 100.0 * s2n, 0.1 * s2n  # the sweep's b = 100, l = 0.1
    bmax = 1.0 + beta / (4.0 * lam)
    lam0 = c.weak_lambda
    c.weak_lambda = lam  # weak_metric's λ

    def wmax(gw, b):
        Jt, A = c.weak_metric(J, Zh, gw, seen)
        Ai = np.linalg.inv(A)
        return np.linalg.eigvalsh(np.eye(c.n) + b * Jt.T @ Ai @ Ai @ Jt).max()

    # marker 2's own rows (unweighted) are strong: σ²_min of its 2 × n block ≫ λ
    J2 = (J / np.repeat(Zh, 2)[:, None])[2:4]
    s2 = np.linalg.svd(J2, compute_uv=False) ** 2
    assert s2.min() > 100.0 * lam
    g2 = np.sqrt(lam / s2.min())  # the weight at which marker 2's weakest row direction has σ² = λ
    gw = np.array([1.0, g2, 1.0])
    c.weak_all = False
    b_per, g_per = c.weak_activation(beta, gw, seen)
    assert b_per == beta and np.array_equal(g_per, gw)
    per = wmax(g_per, b_per)
    c.weak_all = True
    try:
        b_all, g_all = c.weak_activation(beta, gw, seen)
        assert b_all == pytest.approx(beta * g2) and np.all(g_all == 1.0)
        both = wmax(g_all, b_all)
        assert per > 0.5 * bmax, (per, bmax)  # near the maximum
        assert both - 1.0 <= g2 * beta / (4.0 * lam) * (1.0 + 1e-9), (both, g2)
        assert both - 1.0 < 0.1 * (per - 1.0), (both, per)
        assert c.weak_activation(beta, np.array([1.0, 0.0, 1.0]), seen)[0] == 0.0
        assert c.weak_activation(beta, np.ones(3), np.array([True, True, False]))[0] == 0.0
        b1, g1 = c.weak_activation(beta, np.ones(3), seen)
        c.weak_all = False
        assert wmax(g1, b1) == pytest.approx(wmax(np.ones(3), beta), rel=1e-12)
    finally:
        c.weak_all = False
        c.weak_lambda = lam0


@pytest.fixture(scope="module")
def runs():
    """SECONDS of the example with W's nominal basis on the compiled law and on the reference, and with the
    estimate's basis (the law as before) on the compiled law."""
    from rfc.setup import build
    from rfc.simulation import simulate

    out = {}
    for name, basis, act, reference in (("fast", "nominal", "per_marker", False), ("ref", "nominal", "per_marker", True),
                                        ("est", "estimate", "per_marker", False),
                                        ("fast_all", "estimate", "all_markers", False),
                                        ("ref_all", "estimate", "all_markers", True),
                                        ("fast_nall", "nominal", "all_markers", False),
                                        ("ref_nall", "nominal", "all_markers", True)):
        s = build(_cfg(30.0, 1.0, basis, act))
        s.controller.reference = reference
        assert s.controller.uses_kernel() is (not reference)
        out[name] = simulate(s, SECONDS)
    return out


@pytest.mark.parametrize("fast_name, ref_name", [("fast", "ref"), ("fast_all", "ref_all"), ("fast_nall", "ref_nall")])
def test_the_kernel_gives_the_reference_log(runs, fast_name, ref_name):
    fast, ref, est = runs[fast_name].log, runs[ref_name].log, runs["est"].log
    assert fast.keys() == ref.keys() and len(fast["t"]) == len(ref["t"])
    for key in fast:
        a, b = fast[key], ref[key]
        if a.dtype.kind != "f":
            np.testing.assert_array_equal(a, b, err_msg=key)
            continue
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=key)
        ok = ~np.isnan(b)
        scale = np.max(np.abs(b[ok]), initial=0.0)
        np.testing.assert_allclose(a[ok], b[ok], rtol=1e-9, atol=1e-9 * scale, err_msg=key)
    # the options act only through W, which fades in with w (and with Π g_a): bit for bit the estimate's
    # per-marker law until w leaves 0, then they act
    w = fast["w"]
    assert w[-1] == 1.0 and (w == 0.0).sum() > 100
    k = int(np.argmax(w > 0.0))
    assert np.all(fast["seen_used"][-1] == 1.0)
    for key in ("qr_d", "tau_cmd", "dissipation", "theta_k"):
        np.testing.assert_array_equal(fast[key][:k], est[key][:k], err_msg=key)
    assert np.abs(fast["qr_d"][k:] - est["qr_d"][k:]).max() > 1e-6


@pytest.mark.parametrize("name", ["fast", "fast_all", "fast_nall"])
def test_the_oracle_balances_with_the_options(runs, name):
    """V̇ = −D with D = ŝᵀK_sŝ + k_p uᵀWu for W of either option: the energy oracle closes as for the law as
    before, and V does not rise at any step beyond the oracle's tolerance once W acts."""
    from rfc import monitor

    res = runs[name]
    eb = monitor.energy_balance(res)
    est = monitor.energy_balance(runs["est"])
    assert abs(eb["energy_residual"]) < 0.02, eb["energy_residual"]
    assert abs(eb["energy_residual"] - est["energy_residual"]) < 0.005, (eb["energy_residual"], est["energy_residual"])
    log, ctrl = res.log, res.setup.controller
    V, _ = monitor.lyapunov(res)
    dtD = np.diff(log["t"]) * log["dissipation"][:-1]
    assert np.all(log["dissipation"] >= 0.0)
    euler = np.zeros(len(V) - 1)  # ½ δᵀL⁻¹δ of each explicit-Euler step δ of θ̂ (the projection's part taken out)
    for key, L, pk in (("theta_d", ctrl.L_d, None), ("theta_k", ctrl.L_k, "proj_k"), ("theta_z", ctrl.L_z, "proj_z")):
        d = np.diff(log[key], axis=0) - (log[pk][:-1] if pk else 0.0)
        euler += 0.5 * np.einsum("ij,jk,ik->i", d, np.linalg.inv(L), d)
    w_on = log["w"][:-1] > 0.0
    tol = 0.05 * np.mean(dtD[w_on])
    assert np.max(np.abs(eb["rho"][w_on])) < tol
    rise = np.diff(V) - euler
    assert np.max(rise[w_on]) < tol, (np.max(rise[w_on]), tol)
