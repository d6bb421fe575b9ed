"""Issue #18: the weak-direction metric W of the stacked law (gains.weak_gain, gains.weak_damping; rfc.markers):
q̂˙_r = Ĵ^⊕Ẑẋ_a − W u, τ = −k_p u − K_s ŝ + Y_d θ̂_d, V̇ = −D with D = ŝᵀK_sŝ + k_p uᵀWu (docs/theory.md, "A
weak-direction gain"). Its formula, its design from nominal knowledge only, the kernel against the reference and the
energy oracle with it on."""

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


def _cfg(weak_gain=10.0, weak_damping=1.0):
    cfg = load(EXAMPLE)
    cfg["gains"]["weak_gain"] = weak_gain
    cfg["gains"]["weak_damping"] = weak_damping
    return cfg


@pytest.fixture(scope="module")
def design_setup():
    from rfc.markers import weak_gain_design
    from rfc.setup import build

    s = build(_cfg(10.0, 2.0))
    cam_nom = s.camera_nominal
    wd = weak_gain_design(s.cfg, s.known, s.kin, cam_nom, s.controller.theta_k0, s.controller.theta_z0)
    return s, wd, cam_nom


def test_the_keys_are_range_checked():
    raw = tomllib.loads(EXAMPLE.read_text())
    for key, value in (("weak_gain", -1.0), ("weak_gain", float("nan")), ("weak_damping", 0.0),
                       ("weak_damping", -2.0)):
        bad = copy.deepcopy(raw)
        bad["gains"][key] = value
        with pytest.raises(ConfigError, match=f"gains.{key}"):
            validate(bad)
    from rfc.setup import build

    one = copy.deepcopy(raw)  # one feature point: the metric is the stacked law's only (refused at the build, as
    del one["tool"]["true_markers"], one["tool"]["nominal_markers"]  # controller.null_space_gain is)
    one["gains"]["weak_gain"] = 5.0
    with pytest.raises(ConfigError, match="gains.weak_gain.*one feature point"):
        build(validate(one))
    bare = copy.deepcopy(raw)
    bare["gains"].pop("weak_gain", None)
    bare["gains"].pop("weak_damping", None)
    assert validate(bare)["gains"]["weak_gain"] == 0.0  # off by default


def test_the_metric_is_the_formula(design_setup):
    """At the design's pose with every marker in its reference region (g_a = 1): W ≥ I, W ≤ (1 + β/(4λ)) I, the image
    rate J̃WJ̃ᵀ has the eigenvalues σ²(1 + βσ²/(σ² + λ)²) of J̃'s singular values (an SVD, not the code's solves), and
    weak_term is ((W − I)u, uᵀ(W − I)u); with no marker weighted W = I."""
    s, wd, _ = design_setup
    c = s.controller
    beta, lam = c.weak_beta, c.weak_lambda
    q = wd["q"]
    r, R, _, _ = s.known.kinematics(q)
    x = c.x_c  # any image points: the formula holds for any J̃
    J = s.kin.J_hat(x, q, c.theta_k0)
    Zh = s.kin.Z_hat(q, c.theta_z0)
    seen = np.ones(c.m, bool)
    gw = np.array([1.0, 0.7, 0.3])
    Jt, A = c.weak_metric(J, Zh, gw, seen)
    np.testing.assert_allclose(Jt, (J / np.repeat(Zh, 2)[:, None]) * np.repeat(gw, 2)[:, None], rtol=1e-14)
    W = np.eye(c.n) + beta * Jt.T @ np.linalg.inv(A) @ np.linalg.inv(A) @ Jt
    ev = np.linalg.eigvalsh(0.5 * (W + W.T))
    assert ev.min() >= 1.0 - 1e-9 and ev.max() <= 1.0 + beta / (4.0 * lam) + 1e-9
    U, sv, Vt = np.linalg.svd(Jt)
    rate = np.sort(np.linalg.eigvalsh(Jt @ W @ Jt.T))
    expect = np.sort(sv ** 2 * (1.0 + beta * sv ** 2 / (sv ** 2 + lam) ** 2))
    np.testing.assert_allclose(rate, expect, rtol=1e-8, atol=1e-10 * expect.max())
    rng = np.random.default_rng(18)
    for _ in range(5):
        u = rng.normal(size=c.n)
        dW, dD = c.weak_term(J, Zh, gw, seen, u, beta)
        np.testing.assert_allclose(dW, (W - np.eye(c.n)) @ u, rtol=1e-9, atol=1e-12)
        assert dD == pytest.approx(float(u @ (W - np.eye(c.n)) @ u), rel=1e-9) and dD >= 0.0
    dW, dD = c.weak_term(J, Zh, np.zeros(c.m), seen, u, beta)  # no marker in its reference region: W = I
    assert np.all(dW == 0.0) and dD == 0.0
    dW, dD = c.weak_term(J, Zh, gw, np.zeros(c.m, bool), u, beta)  # none seen
    assert np.all(dW == 0.0) and dD == 0.0
    # continuous as a marker's weight leaves 0
    a0, _ = c.weak_term(J, Zh, np.array([1.0, 1.0, 0.0]), seen, u, beta)
    a1, _ = c.weak_term(J, Zh, np.array([1.0, 1.0, 1e-9]), seen, u, beta)
    assert np.abs(a1 - a0).max() < 1e-6 * max(1.0, np.abs(a0).max())


def test_the_design_is_nominal_only(design_setup):
    """β, λ = weak_gain, weak_damping × σ²_min of the nominal Ẑ₀⁻¹Ĵ₀ = ∂x/∂q at the design's pose: equal to an
    independent computation (central differences of the nominal markers' images through the nominal camera), the
    same bits when the truth (true markers, true camera, true tool mass) changes, and different when the nominal
    camera does."""
    from rfc.setup import build

    s, wd, cam_nom = design_setup
    c = s.controller
    q = wd["q"]
    P = np.asarray(s.cfg["tool"]["nominal_markers"], float)

    def image(qq):
        r, R, _, _ = s.known.kinematics(qq)
        return cam_nom.project_each(r + P @ R.T)[0].reshape(-1)

    h = 1e-6
    E = np.eye(len(q))
    J = np.column_stack([(image(q + h * E[i]) - image(q - h * E[i])) / (2 * h) for i in range(len(q))])
    s2 = np.linalg.svd(J, compute_uv=False) ** 2
    assert wd["sigma2_min"] == pytest.approx(s2.min(), rel=1e-5)
    assert wd["sigma2_max"] == pytest.approx(s2.max(), rel=1e-5)
    assert c.weak_beta == pytest.approx(10.0 * s2.min(), rel=1e-6)
    assert c.weak_lambda == pytest.approx(2.0 * s2.min(), rel=1e-6)
    cfg = _cfg(10.0, 2.0)
    t = cfg["tool"]
    t["true_markers"] = [t["true_markers"][0], [0.06, -0.03, -0.07], [0.08, 0.05, 0.03]]
    t["true_mass"] = 0.5
    cfg["camera"]["true"] = dict(cfg["camera"]["true"], height=1.3, tilt_deg=9.0, roll_deg=7.0)
    other = build(cfg).controller
    assert (other.weak_beta, other.weak_lambda) == (c.weak_beta, c.weak_lambda)
    cfg = _cfg(10.0, 2.0)
    cfg["camera"]["nominal"] = dict(cfg["camera"]["nominal"], height=1.1)
    moved = build(cfg).controller
    assert moved.weak_beta != c.weak_beta and moved.weak_lambda / moved.weak_beta == pytest.approx(0.2)


@pytest.fixture(scope="module")
def runs():
    """SECONDS of the example with W on, on the compiled law and on the reference, and with W off."""
    from rfc.setup import build
    from rfc.simulation import simulate

    out = {}
    for name, b, reference in (("fast", 30.0, False), ("ref", 30.0, True), ("off", 0.0, False)):
        s = build(_cfg(b, 1.0))
        s.controller.reference = reference
        assert s.controller.uses_kernel() is (not reference)
        out[name] = simulate(s, SECONDS)
    return out


def test_the_kernel_gives_the_reference_log(runs):
    fast, ref, off = runs["fast"].log, runs["ref"].log, runs["off"].log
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
    # W fades in with x_d's ramp w: the law of W = I, bit for bit, until w leaves 0; then it acts
    w = fast["w"]
    assert w[-1] == 1.0 and (w == 0.0).sum() > 100
    k = int(np.argmax(w > 0.0))
    for key in ("qr_d", "tau_cmd", "dissipation", "theta_k"):
        np.testing.assert_array_equal(fast[key][:k], off[key][:k], err_msg=key)
    assert np.abs(fast["qr_d"][k:] - off["qr_d"][k:]).max() > 1e-3


def _oracle(result):
    from rfc import monitor

    eb = monitor.energy_balance(result)
    return eb, monitor.image_step_residual(result, 90.0, eb)


def test_the_oracle_balances_with_w_and_sees_a_d_without_it(runs, monkeypatch):
    """With W on the energy balance holds as the theorem says (V̇ = −D, D with k_p uᵀWu), and V never rises by more
    than the oracle's bookkeeping (the Euler term) and its tolerance; a law that puts W in q̂˙_r but leaves D without
    k_p uᵀ(W − I)u is caught."""
    from rfc import monitor
    from rfc.markers import MarkerController
    from rfc.setup import build
    from rfc.simulation import simulate

    res = runs["fast"]
    eb, step = _oracle(res)
    assert abs(eb["energy_residual"]) < 0.02, eb["energy_residual"]  # 0.0066 measured
    assert step < 0.1, step  # 0.024 measured
    log, ctrl = res.log, res.setup.controller
    V, _ = monitor.lyapunov(res)
    dtD = np.diff(log["t"]) * log["dissipation"][:-1]
    assert np.all(log["dissipation"] >= 0.0)  # D = ŝᵀK_sŝ + k_p uᵀWu (+ the fade's term) ≥ 0
    euler = np.zeros(len(V) - 1)  # ½ δᵀL⁻¹δ of each explicit-Euler step δ of θ̂ (the projection's part taken out)
    for key, L, pk in (("theta_d", ctrl.L_d, None), ("theta_k", ctrl.L_k, "proj_k"), ("theta_z", ctrl.L_z, "proj_z")):
        d = np.diff(log[key], axis=0) - (log[pk][:-1] if pk else 0.0)
        euler += 0.5 * np.einsum("ij,jk,ik->i", d, np.linalg.inv(L), d)
    w_on = log["w"][:-1] > 0.0
    tol = 0.05 * np.mean(dtD[w_on])  # the oracle's tolerance per step: 5 % of the mean dissipation per step
    assert np.max(np.abs(eb["rho"][w_on])) < tol  # 0.0027 of the mean measured
    rise = np.diff(V) - euler  # = −dt D + ΔE_proj + ρ ≤ ρ
    assert np.max(rise[w_on]) < tol, (np.max(rise[w_on]), tol)  # −0.35 of the mean measured: V falls at every step

    orig = MarkerController.weak_term

    def no_d(self, J, Zh, gw, seen, u, beta):
        dW, _ = orig(self, J, Zh, gw, seen, u, beta)
        return dW, 0.0  # W in q̂˙_r, D without uᵀ(W − I)u

    monkeypatch.setattr(MarkerController, "weak_term", no_d)
    s = build(_cfg(30.0, 1.0))
    assert not s.controller.uses_kernel()
    bad = simulate(s, SECONDS)
    beb, bstep = _oracle(bad)
    rho = beb["rho"][w_on]
    assert np.max(np.abs(rho)) > tol, (np.max(np.abs(rho)), tol)  # 1.7 of the mean measured (640 × the law's)
    assert bstep > 0.3, bstep  # 1.34 measured (the law's 0.024)
