"""The fault set's two law changes (issue #16): the bound on θ̂_k's relative rate in (30)–(31)
(rfc.adaptation._rate_factor, ``adaptation.rate_limit``) and the α–β observer of x̂
(rfc.adaptation.alpha_beta_update in rfc.controller.observe, ``controller.observer_velocity_gain``)."""

from __future__ import annotations

import numpy as np
import pytest

from rfc import controller as ctl
from rfc import law
from rfc.adaptation import _rate_factor, alpha_beta_update, benedict_bordner_beta, nominal_magnitudes
from rfc.errors import ConfigError
from rfc.experiments import paper_config, simulate, with_changes
from rfc.setup import build


# ---------------------------------------------------------------------------- the rate bound
def test_the_rate_factor_bounds_every_relative_rate_and_is_one_below_the_bound():
    rng = np.random.default_rng(3)
    for _ in range(200):
        th0 = rng.normal(size=12) * rng.choice([1e-3, 1.0, 30.0], size=12)
        dth = rng.normal(size=12) * 10.0 ** rng.uniform(-3, 3)
        rbar = 10.0 ** rng.uniform(-1, 2)
        rho = _rate_factor(dth, th0, rbar, np.arange(0, 36, 3), 1.0)  # the PSD: image scale 1
        rel = np.abs(dth) / nominal_magnitudes(th0)  # an independent computation of |θ̂˙_i| / s_i
        assert 0.0 < rho <= 1.0
        assert np.max(rho * rel) <= rbar * (1 + 1e-12)
        if rel.max() <= rbar:
            assert rho == 1.0
        else:  # the bound is reached, not undershot: the step is scaled no more than needed
            assert np.max(rho * rel) == pytest.approx(rbar, rel=1e-12)
    assert _rate_factor(np.full(3, 1e9), np.ones(3), 0.0, np.arange(3), 1.0) == 1.0  # 0: no bound


def test_the_rate_factor_uses_the_scaled_form_s_i_for_a_pixel_camera():
    """For a pinhole camera the floor of the depth row π₃'s entries (full θ_k index ≥ 24) is divided by the image
    scale, as in the scaled form's kinematic_magnitudes: checked against that function on the pixel camera's own
    θ̂_k(0), and the controller hands the kernel the nominal camera's image scale."""
    from rfc import config
    from rfc.adaptation import kinematic_magnitudes
    from rfc.experiments import shipped

    s = build(config.load(shipped("pixel_camera")))
    c = s.controller
    scale = s.camera_nominal.image_scale
    assert scale > 10 and c.image_scale == scale
    assert law.par(c.kernel_inputs()[0], "image_scale") == scale
    th0, idx = c.theta_k0, np.asarray(s.kin.idx_k, np.int64)
    s_k = kinematic_magnitudes(th0, idx >= 24, scale)
    floored = (idx >= 24) & (np.abs(th0) < 0.05 * np.abs(th0).max())
    assert floored.any()  # a depth-row entry below the image rows' floor: where the two floors differ
    rng = np.random.default_rng(5)
    for _ in range(100):
        dth = rng.normal(size=th0.size) * s_k * 10.0 ** rng.uniform(-1, 3)
        rho = _rate_factor(dth, th0, 30.0, idx, scale)
        rel = np.abs(dth) / s_k
        assert np.max(rho * rel) <= 30.0 * (1 + 1e-12)
        assert rho == (1.0 if rel.max() <= 30.0 else pytest.approx(30.0 / rel.max(), rel=1e-12))
    i = int(np.flatnonzero(floored)[0])
    dth = np.zeros(th0.size)
    dth[i] = 100.0 * s_k[i]  # 100 of its own magnitudes per second: bound to 30 with the scale, not without
    assert _rate_factor(dth, th0, 30.0, idx, scale) == pytest.approx(0.3, rel=1e-12)
    assert _rate_factor(dth, th0, 30.0, idx, 1.0) == 1.0


def _theta_k_steps(rate_limit, duration=2.2, conditioning=False, with_cond=False):
    """The Euler steps of θ̂_k (the log's change minus the projection's correction) over the paper run's
    entry into the view (at 1.3 s), relative to the nominal magnitudes, per second (the plain bound r̄:
    ``adaptation.rate_conditioning`` off unless ``conditioning``); ``with_cond``: also σ_min²/σ_max² of Ĵ
    at each step (the log's cond_J)."""
    cfg = with_changes(paper_config(), {"adaptation": {"rate_limit": rate_limit, "rate_conditioning": conditioning}})
    res, _ = simulate(cfg, duration=duration, quiet=True)
    th = np.asarray(res.log["theta_k"])
    proj = np.asarray(res.log["proj_k"])
    dt = cfg["sim"]["dt"]
    step = np.diff(th, axis=0) - proj[:-1]  # row i: θ̂ before step i, the projection of step i
    rel = np.max(np.abs(step) / nominal_magnitudes(th[0]), axis=1) / dt
    if with_cond:
        return rel, np.asarray(res.log["cond_J"])[:-1]
    return rel


def test_theta_k_steps_per_sample_are_bounded_at_entry():
    free = _theta_k_steps(0.0)
    assert free.max() > 3.0  # the paper run's entry moves θ̂_k at about 7 s_i per second (without the bound)
    bounded = _theta_k_steps(2.0)
    assert bounded.max() <= 2.0 * (1 + 1e-6)
    assert bounded.max() > 1.9  # it binds at entry, and only scales the step (the run still adapts)


def test_the_default_bound_leaves_the_paper_run_as_it_was():
    """The paper run's largest relative rate (7.3/s) is below the default 30/s: the same θ̂_k (the plain bound;
    the conditioned one below binds there)."""
    assert paper_config()["adaptation"]["rate_limit"] == 30.0
    assert _theta_k_steps(30.0, duration=1.6).tolist() == _theta_k_steps(0.0, duration=1.6).tolist()


# ---------------------------------------------------------------------------- the conditioned rate bound
def _cond2(J):
    sv = np.linalg.svd(J, compute_uv=False)
    return (sv[-1] / sv[0]) ** 2


def test_step_conditioning_is_the_conditioning_of_j_hat_after_the_step():
    """rfc.adaptation._step_conditioning against numpy: σ_min²/σ_max² (SVD) of Ĵ(θ̂_k + h θ̂˙_k) built from
    the projection's basis ∂Ĵ/∂θ_i (Projection.jacobian_basis, an independent path to Ĵ)."""
    from rfc.adaptation import _step_conditioning, conditioning

    b = build(paper_config())
    c = b.controller
    pr = c.projection
    kin = pr.kin
    rng = np.random.default_rng(5)
    q = np.array([-0.95, 1.85])  # about the paper run's configurations (elbow up)
    for _ in range(20):
        qq = q + rng.normal(scale=0.3, size=q.size)
        J6, H = c.robot.flange_jacobian(qq)
        R = np.ascontiguousarray(H[:3, :3])
        x = rng.normal(scale=1.0, size=2)
        A = pr.jacobian_basis(x, R, J6[:3], J6[3:])
        th = pr.theta_k0 * (1 + 0.3 * rng.normal(size=pr.theta_k0.size))
        d = rng.normal(size=th.size) * np.abs(pr.theta_k0)
        h = 10.0 ** rng.uniform(-3, -1)
        full = _embed(c, th)
        got = _step_conditioning(x, R, np.ascontiguousarray(J6[:3]), np.ascontiguousarray(J6[3:]), full,
                                 np.asarray(kin.idx_k), d, h)
        want = _cond2(np.tensordot(th + h * d, A, axes=1))
        assert got == pytest.approx(want, rel=1e-9, abs=1e-15)
        assert conditioning(np.tensordot(th, A, axes=1)) == pytest.approx(_cond2(np.tensordot(th, A, axes=1)), rel=1e-9)


def _embed(c, th):
    """θ̂_k in base coordinates embedded in the full vector the kernel reads (zeros elsewhere)."""
    full = np.zeros(law.mat(c.kernel_inputs()[0], c.kernel_inputs()[1], "thk0_full").size)
    full[np.asarray(c.projection.kin.idx_k)] = th
    return full


def test_the_conditioned_bound_slows_only_the_steps_toward_rank_loss_and_binds():
    """``adaptation.rate_conditioning``: an in-view step of θ̂_k whose relative rate exceeds
    r̄ √(σ_min²/σ_max²) of that step's Ĵ (the log's cond_J) is one that raises Ĵ's conditioning (checked
    independently: Ĵ before and after the logged step from Projection.jacobian_basis at the logged x̂ and q);
    the steps that lower it are held to the bound, and it binds there (scaled to it, not below), so
    Ĵ⁺'s relative rate ‖Ĵ⁺‖‖Ĵ˙‖ is what r̄ bounds on the way to rank loss."""
    assert paper_config()["adaptation"]["rate_conditioning"] is True  # the default since issue #16
    rbar = 30.0
    cfg = with_changes(paper_config(), {"adaptation": {"rate_limit": rbar, "rate_conditioning": True}})
    res, _ = simulate(cfg, duration=2.2, quiet=True)
    log = res.log
    th = np.asarray(log["theta_k"])
    step = np.diff(th, axis=0) - np.asarray(log["proj_k"])[:-1]
    rel = np.max(np.abs(step) / nominal_magnitudes(th[0]), axis=1) / cfg["sim"]["dt"]
    cond = np.asarray(log["cond_J"])[:-1]
    seen = np.isfinite(cond) & (rel > 0)
    bound = rbar * np.sqrt(np.where(seen, cond, 1.0))
    over = np.flatnonzero(seen & (rel > bound * (1 + 1e-6)))
    b = build(cfg)
    pr = b.controller.projection
    lowering = []
    for i in np.flatnonzero(seen):
        J6, H = b.controller.robot.flange_jacobian(np.asarray(log["q"][i]))
        A = pr.jacobian_basis(np.asarray(log["x_hat"][i]), np.ascontiguousarray(H[:3, :3]), J6[:3], J6[3:])
        before = _cond2(np.tensordot(th[i], A, axes=1))
        assert before == pytest.approx(cond[i], rel=1e-6)  # the log's x̂, q and θ̂_k are those of the step
        after = _cond2(np.tensordot(th[i] + step[i], A, axes=1))
        if i in over:
            assert after >= before  # above the scaled bound only on the way out of rank loss
        elif after < before:
            lowering.append(rel[i] / bound[i])
    assert len(lowering) > 100 and len(over) > 0  # both kinds of step occur at the paper run's entry (1383, 40)
    assert max(lowering) > 0.99  # it binds at the paper run's entry (the plain 30/s does not: 7.3/s there)
    assert max(lowering) <= 1 + 1e-6


def test_the_conditioned_bound_keeps_the_fault_draw_176_below_the_effort_limit():
    """Draw 176 of the fault set (elbow down at 134°, 85 Hz, 12.5 ms latency, 23 % lost frames): with the plain
    bound θ̂_k ran at 30 s_i/s while Ĵ fell to σ_min²/σ_max² = 0.005 at 1.35 s, and q̂˙_r = Ĵ⁺(…) with it:
    the commanded torque reached 1.17 × the effort limit. With the conditioned bound it stays below it."""
    from rfc.sweep import load_spec, plan

    cfg = plan(load_spec("rfc/experiments/faults.toml"))[176].config
    assert cfg["adaptation"]["rate_conditioning"] is True  # the default (faults.toml no longer declares it)
    assert "adaptation.rate_conditioning" not in load_spec("rfc/experiments/faults.toml").overrides
    _, on = simulate(cfg, duration=2.0, quiet=True)
    _, off = simulate(with_changes(cfg, {"adaptation": {"rate_conditioning": False}}), duration=2.0, quiet=True)
    assert off["peak_torque_fraction"] > 1.0
    assert on["peak_torque_fraction"] <= 1.0


# ---------------------------------------------------------------------------- the α–β observer
def _observer_run(alpha, beta, v, T_steps, frames, dt, nf=1, every_step=False):
    """x̂ from rfc.controller.observe (the kernel) on x(t) = x0 + v t, a fresh frame every T_steps
    control steps, the controller's own prediction Ẑ⁻¹Ĵq̇ held at 0 (so the prediction's velocity
    error is v); returns x̂ − x just after each frame."""
    c = build(paper_config()).controller
    P, I, S = (a.copy() for a in c.kernel_inputs()[:3])
    for name, value in (("obs_predict", 1.0), ("obs_gain", alpha), ("obs_beta", beta), ("latency_steps", 0.0),
                        ("dt", dt), ("obs_spread_steps", nf)):
        law.ppar(P, name, value)
    law.dview(law.seg(S, I, "diag"), "xhat_dot")[:] = 0.0
    S[law.soff(I, "have_obs")] = 0.0
    x0 = np.array([0.3, -0.2])
    out = np.empty(2)
    errs = []
    for k in range(frames * T_steps + 1):
        t = k * dt
        fresh = k % T_steps == 0
        m = np.array([*(x0 + v * ((k // T_steps) * T_steps * dt)), 0.0, 0.0])  # the held frame of the last frame time
        ctl.observe(P, I, S, m, fresh, out)
        if fresh or every_step:
            errs.append(out - (x0 + v * t))
    return np.array(errs)


@pytest.mark.parametrize("alpha", [1.0, 0.5, 0.15])
def test_the_alpha_beta_observer_error_follows_the_analytic_recursion_and_goes_to_zero(alpha):
    dt, T_steps, v = 1e-3, 25, np.array([4.0, -1.5])  # a 40 Hz camera, a tip at 4 V/s the prediction misses
    T = dt * T_steps
    beta = benedict_bordner_beta(alpha)
    errs = _observer_run(alpha, beta, v, T_steps, 400, dt)
    # [e; T ε_b]⁺ = M [e; T ε_b], e = x̂ − x after a frame, ε_b = b̂ − v; the first frame is taken as it is
    M = np.array([[1 - alpha, 1 - alpha], [-beta, 1 - beta]])
    z = np.stack([np.zeros(2), -T * v])  # rows: e, T ε_b (per coordinate)
    for j, e in enumerate(errs):
        assert e == pytest.approx(z[0], abs=1e-9)
        z = M @ z
    assert np.abs(errs[-1]).max() < 1e-6  # no lag left on a constant velocity error
    assert np.abs(np.linalg.eigvals(M)).max() < 1.0 or alpha == 1.0
    if alpha == 1.0:  # dead-beat: exact from the third frame on
        assert np.abs(errs[2:]).max() < 1e-9


@pytest.mark.parametrize("alpha", [0.5, 0.15])
def test_without_the_velocity_gain_the_observer_lags_by_T_v_1_minus_K_over_K(alpha):
    dt, T_steps, v = 1e-3, 25, np.array([4.0, -1.5])
    T = dt * T_steps
    errs = _observer_run(alpha, 0.0, v, T_steps, 400, dt)
    assert errs[-1] == pytest.approx(-T * v * (1 - alpha) / alpha, rel=1e-6)


def test_benedict_bordner_gains_are_stable_for_every_position_gain():
    for a in np.linspace(0.01, 1.0, 100):
        b = benedict_bordner_beta(a)
        assert b == pytest.approx(a * a / (2 - a))
        rho = np.abs(np.linalg.eigvals([[1 - a, 1 - a], [-b, 1 - b]])).max()
        assert rho < 1.0 or a == 1.0
    with pytest.raises(ConfigError):
        benedict_bordner_beta(0.0)


def test_alpha_beta_update_moves_b_by_beta_r_over_dt():
    b = np.array([0.1, -0.2])
    alpha_beta_update(b, 0.02, -0.04, 0.5, 0.05)
    assert b.tolist() == pytest.approx([0.1 + 0.5 * 0.02 / 0.05, -0.2 - 0.5 * 0.04 / 0.05])
    alpha_beta_update(b, 1.0, 1.0, 0.0, 0.05)  # β = 0: the position-only observer
    assert b.tolist() == pytest.approx([0.3, -0.6])


def test_the_designed_velocity_gain_follows_the_designed_observer_gain():
    cfg = with_changes(paper_config(), {"adaptation": {"noise_level": 0.01}, "camera": {"sensor": {"rate_hz": 30.0}}})
    c = build(cfg).controller
    assert 0.0 < c.observer_gain < 1.0
    K = c.observer_gain
    assert c.observer_velocity_gain == pytest.approx((1 - K) * K ** 2 / (2 - K))
    assert build(paper_config()).controller.observer_velocity_gain == 0.0  # no declared noise: K = 1, no lag to remove
    given = build(with_changes(paper_config(), {"controller": {"observer_velocity_gain": 0.0}})).controller
    assert given.observer_velocity_gain == 0.0


def test_the_new_keys_are_refused_out_of_range_with_key_value_and_range():
    for changes, key, allowed in (({"adaptation": {"rate_limit": -1.0}}, "adaptation.rate_limit", ">= 0.0"),
                                  ({"adaptation": {"rate_conditioning": "yes"}}, "adaptation.rate_conditioning",
                                   "true or false"),
                                  ({"controller": {"observer_velocity_gain": 1.5}}, "controller.observer_velocity_gain",
                                   "[0, 1]"),
                                  ({"controller": {"observer_velocity_gain": "guess"}},
                                   "controller.observer_velocity_gain", "auto")):
        with pytest.raises(ConfigError) as e:
            with_changes(paper_config(), changes)
        assert e.value.key == key and allowed in str(e.value)


def test_a_spread_correction_moves_x_hat_continuously_and_leaves_the_frames_recursion_as_it_was():
    dt, T_steps, v, alpha = 1e-3, 25, np.array([4.0, -1.5]), 0.4
    beta = benedict_bordner_beta(alpha)
    at_once = _observer_run(alpha, beta, v, T_steps, 40, dt, nf=1, every_step=True)
    spread = _observer_run(alpha, beta, v, T_steps, 40, dt, nf=10, every_step=True)
    # from the 10th step after each frame to the next frame, x̂ is the same: the whole correction has entered
    k = np.arange(len(at_once))
    done = (k % T_steps) >= 9
    np.testing.assert_allclose(spread[done], at_once[done], atol=1e-12)
    assert np.abs(spread[~done] - at_once[~done]).max() > 1e-3  # and before that it is on its way
    # x̂'s largest step: a tenth of the largest correction K r (plus the prediction's dt b̂), not all of it
    x_true = np.outer(k * dt, v)
    jumps = np.abs(np.diff(spread + x_true, axis=0)).max()
    jumps_once = np.abs(np.diff(at_once + x_true, axis=0)).max()
    assert jumps < 0.2 * jumps_once


def test_the_spread_is_at_most_a_frame_period_and_none_without_declared_noise():
    assert ctl.spread_steps(0.01, 1000.0, 1e-3, 0.3) == 1
    assert ctl.spread_steps(0.01, 200.0, 1e-3, 0.3) == 5
    assert ctl.spread_steps(0.01, 30.0, 1e-3, 0.3) == 10
    assert ctl.spread_steps(0.01, 30.0, 1e-3, 1.0) == 1
    assert ctl.spread_steps(0.0, 30.0, 1e-3, 0.3) == 1
    with pytest.raises(ConfigError) as e:
        with_changes(paper_config(), {"controller": {"spread_s": -0.01}})
    assert e.value.key == "controller.spread_s"


# ---------------------------------------------------------------------------- the projection's ceiling
def _in_view(s, rng):
    while True:
        q = s.q0 + rng.uniform(-0.6, 0.6, size=2) + np.array([0.6, -0.2])
        x = s.camera.measure(s.plant.kinematics(q)[0])
        if x is not None and s.regions.f_E(x) < 0:
            return q, np.asarray(x[:2], float)


def _sym_eigs(pr, theta, x, R, Jr, Jw):
    """λ_min, λ_max of sym(Ĵ(θ) Ĵ₀⁺) by numpy (independent of the kernel's 2×2 closed form)."""
    A = pr.jacobian_basis(x, R, Jr, Jw)
    J0 = np.tensordot(pr.theta_k0, A, axes=1)
    M = np.tensordot(theta, A, axes=1) @ np.linalg.pinv(J0)
    return np.linalg.eigvalsh(0.5 * (M + M.T))


def test_the_ceiling_keeps_lambda_max_below_E_and_never_moves_away_from_an_admissible_theta():
    from rfc.adaptation import Projection

    s = build(paper_config())
    c = s.controller
    pr0 = c.projection
    assert paper_config()["adaptation"]["jacobian_ceiling"] == "auto"  # the default: from the bounds (issue #16)
    assert pr0.ceiling == s.cfg["adaptation"]["jacobian_ceiling"] > pr0.eps
    pr = Projection(pr0.kin, pr0.theta_k0, pr0.theta_z0, pr0.L_k, pr0.L_z, jacobian_margin=pr0.eps,
                    iterations=60, jacobian_ceiling=2.0)  # as the robustness and fault sets declare it
    L = pr.L_k
    Li = np.linalg.inv(L)
    rng = np.random.default_rng(11)
    moved = 0
    for _ in range(30):
        q, x = _in_view(s, rng)
        _, R, Jr, Jw = s.known.kinematics(q)
        theta = pr.theta_k0 * rng.uniform(2.5, 4.0) + rng.normal(scale=0.5, size=pr.theta_k0.size)  # too large
        before = theta.copy()
        if _sym_eigs(pr, theta, x, R, Jr, Jw)[1] <= pr.ceiling:
            continue
        assert pr.jacobian(theta, x, R, Jr, Jw)
        moved += 1
        lo, hi = _sym_eigs(pr, theta, x, R, Jr, Jw)
        assert hi <= pr.ceiling * (1 + 1e-6) and lo >= pr.eps - 1e-6
        for _ in range(20):  # any θ* in ε ≤ λ ≤ E is no farther away (L⁻¹ metric) after the projection
            star = pr.theta_k0 * rng.uniform(0.3, 1.9) + rng.normal(scale=0.3, size=theta.size)
            lo_s, hi_s = _sym_eigs(pr, star, x, R, Jr, Jw)
            if not (lo_s >= pr.eps and hi_s <= pr.ceiling):
                continue
            d1, d0 = theta - star, before - star
            assert d1 @ Li @ d1 <= d0 @ Li @ d0 * (1 + 1e-12)
    assert moved >= 10


def test_the_paper_truth_is_below_the_ceiling():
    """The assumption, on the paper's truth: λ_max(sym(J Ĵ₀⁺)) ≤ E at in-view states (as ε's), for E = "auto"
    (from the paper's default bounds, which the truth's camera height 1.1 m lies just outside: 1.105–1.495 m)
    and for the declared E = 2."""
    for E in ("auto", 2.0):
        s = build(with_changes(paper_config(), {"adaptation": {"jacobian_ceiling": E}}))
        pr = s.controller.projection
        assert pr.ceiling == (s.cfg["_design"]["adaptation.jacobian_ceiling"] if E == "auto" else 2.0) > 1.0
        rng = np.random.default_rng(2)
        for _ in range(30):
            q, x = _in_view(s, rng)
            _, R, Jr, Jw = s.known.kinematics(q)
            lo, hi = _sym_eigs(pr, s.truth.theta_k, x, R, Jr, Jw)
            assert pr.eps <= lo and hi <= pr.ceiling


def test_the_ceiling_is_refused_at_or_below_the_margin():
    from rfc.adaptation import Projection

    pr0 = build(paper_config()).controller.projection
    for bad in (0.1, 0.05):
        with pytest.raises(ConfigError) as e:
            Projection(pr0.kin, pr0.theta_k0, pr0.theta_z0, pr0.L_k, pr0.L_z, jacobian_margin=0.1,
                       jacobian_ceiling=bad)
        assert e.value.key == "adaptation.jacobian_ceiling" and "> adaptation.jacobian_margin" in str(e.value)
    with pytest.raises(ConfigError) as e:
        with_changes(paper_config(), {"adaptation": {"jacobian_ceiling": -1.0}})
    assert e.value.key == "adaptation.jacobian_ceiling"


def test_the_ceiling_keeps_the_fault_draw_191_below_the_effort_limit():
    """Draw 191 of the fault set (elbow down, 158 Hz, 49 ms latency): with only the margin ε the estimate's
    Ĵ Ĵ₀⁺ grew to singular values 2.5 and 0.2 (the truth's: 0.93–0.99) and the image term pulled the tip at
    27 V/s at 6.2 s: 2.59 × the effort limit. With the ceiling E = 2 it stayed below the limit (0.90), and so it
    does with the default E = "auto" from faults.toml's declared bounds (1.88: 0.41 ×)."""
    from rfc.sweep import load_spec, plan

    cfg = plan(load_spec("rfc/experiments/faults.toml"))[191].config
    assert cfg["adaptation"]["jacobian_ceiling"] == "auto"  # the default: faults.toml declares the bounds only
    res, on = simulate(cfg, duration=7.0, quiet=True)
    assert 1.5 <= res.setup.controller.projection.ceiling < 2.5  # from the bounds: 1.5 × the hypotheses' top
    _, off = simulate(with_changes(cfg, {"adaptation": {"jacobian_ceiling": 0.0}}), duration=7.0, quiet=True)
    assert off["peak_torque_fraction"] > 1.0
    assert on["peak_torque_fraction"] <= 1.0
