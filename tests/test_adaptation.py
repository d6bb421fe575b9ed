"""Scale-free adaptation gains and the projection of the update laws (spec 8.2, rfc.adaptation)."""

from __future__ import annotations

import numpy as np
import pytest

from rfc.adaptation import DeadZone, Projection, nominal_magnitudes
from rfc.errors import ConfigError
from rfc.experiments import paper_config, with_changes
from rfc.setup import build


@pytest.fixture(scope="module")
def setup():
    return build(paper_config())


def energy(L, a, b):
    d = a - b
    return float(d @ np.linalg.solve(L, d))


def in_view_state(s, rng):
    while True:
        q = s.q0 + rng.uniform(-0.6, 0.6, size=2) + np.array([0.6, -0.2])
        x = s.camera.measure(s.plant.kinematics(q)[0])
        if x is not None and s.regions.f_E(x) < 0:
            return q, x


def test_depth_projection_lands_on_the_floor_and_never_moves_away_from_any_admissible_theta(setup):
    s = setup
    c = s.controller
    pr: Projection = c.projection
    rng = np.random.default_rng(0)
    for _ in range(30):
        q, _ = in_view_state(s, rng)
        r, R, _, _ = s.known.kinematics(q)
        phi = s.kin.phi(q)
        zmin = pr.depth_floor * phi @ c.theta_z0
        theta = c.theta_z0 * rng.uniform(-1.0, 0.4)  # depth far below the floor
        before = theta.copy()
        assert pr.depth(theta, r, R)
        assert phi @ theta == pytest.approx(zmin, rel=1e-10)
        for _ in range(10):  # any θ* with φᵀθ* ≥ Z_min is no farther away after the projection
            star = c.theta_z0 + rng.normal(scale=0.5, size=theta.size) * np.abs(c.theta_z0).max()
            if phi @ star < zmin:
                continue
            assert energy(c.L_z, theta, star) <= energy(c.L_z, before, star) * (1 + 1e-12)
        # a θ inside the set is left alone
        ok = c.theta_z0.copy()
        assert not pr.depth(ok, r, R) and np.array_equal(ok, c.theta_z0)


def test_jacobian_projection_restores_the_margin_without_moving_away_from_admissible_thetas(setup):
    s = setup
    c = s.controller
    pr: Projection = c.projection
    rng = np.random.default_rng(1)
    moved = 0
    for _ in range(20):
        q, x = in_view_state(s, rng)
        _, R, Jr, Jw = s.known.kinematics(q)
        # shrink and rotate the nominal estimate towards rank loss
        theta = c.theta_k0 * rng.uniform(-0.3, 0.15) + rng.normal(scale=0.5, size=c.theta_k0.size)
        before = theta.copy()
        if pr.margin(theta, x, R, Jr, Jw) >= pr.eps:
            continue
        assert pr.jacobian(theta, x, R, Jr, Jw)
        moved += 1
        assert pr.margin(theta, x, R, Jr, Jw) >= pr.eps - 1e-6
        J = s.kin.J_hat(x, q, theta)
        assert np.linalg.matrix_rank(J) == 2
        for _ in range(20):
            star = c.theta_k0 * rng.uniform(0.3, 1.5) + rng.normal(scale=0.3, size=theta.size)
            if pr.margin(star, x, R, Jr, Jw) < pr.eps:
                continue
            assert energy(c.L_k, theta, star) <= energy(c.L_k, before, star) * (1 + 1e-12)
    assert moved >= 5


def test_the_truth_is_inside_the_projection_sets_of_the_shipped_experiments(setup):
    """The declared assumption, checked on the paper's truth: true depth ≥ ρ_Z Ẑ₀, margin of J ≥ ε."""
    s = setup
    c, pr = s.controller, s.controller.projection
    rng = np.random.default_rng(2)
    for _ in range(30):
        q, x = in_view_state(s, rng)
        _, R, Jr, Jw = s.known.kinematics(q)
        phi = s.kin.phi(q)
        assert phi @ s.truth.theta_z >= pr.depth_floor * phi @ c.theta_z0
        assert pr.margin(s.truth.theta_k, x, R, Jr, Jw) >= pr.eps


def test_scaled_gains_and_projection_never_see_the_truth():
    """Changing the true tool, camera and inertias leaves every designed gain unchanged."""
    a = build(paper_config())
    b = build(with_changes(paper_config(), {
        "tool": {"true_offset": [0.13, -0.05, 0.0], "true_mass": 0.2},
        "camera": {"true": {"height": 0.9, "tilt_deg": 11.0, "roll_deg": 15.0, "focal_scale": 0.87,
                            "target": [0.27, 0.45]}},
    }))
    assert not np.allclose(a.truth.theta_k, b.truth.theta_k)
    for key in ("L_d", "L_k", "L_z"):
        np.testing.assert_array_equal(getattr(a.controller, key), getattr(b.controller, key))
    for key in ("N_d", "N_k", "N_z"):
        np.testing.assert_array_equal(getattr(a.gain_scales, key), getattr(b.gain_scales, key))
    assert a.gain_scales.report == b.gain_scales.report


def test_scaled_gain_is_rate_times_the_normalisation(setup):
    s = setup
    g = s.cfg["gains"]
    np.testing.assert_allclose(s.controller.L_k, g["L_k"] * s.gain_scales.N_k, rtol=1e-15)
    np.testing.assert_allclose(s.controller.L_z, g["L_z"] * s.gain_scales.N_z, rtol=1e-15)
    # each diagonal entry is γ s_i² / (ȳ ē): proportional to the nominal magnitude squared
    s_k = nominal_magnitudes(s.controller.theta_k0)
    ratio = np.diag(s.gain_scales.N_k) / s_k ** 2
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-12)


def test_scaled_form_refuses_a_matrix_and_names_the_key():
    with pytest.raises(ConfigError, match="gains.L_k") as e:
        build(with_changes(paper_config(), {"gains": {"L_k": [1.0] * 12}}))
    assert "adaptation.form = 'raw'" in str(e.value)


def test_raw_form_uses_the_matrices_as_given():
    s = build(with_changes(paper_config(), {"adaptation": {"form": "raw"}, "gains": {"L_k": 0.5, "L_z": 0.7}}))
    np.testing.assert_array_equal(s.controller.L_k, 0.5 * np.eye(12))
    np.testing.assert_array_equal(s.controller.L_z, 0.7 * np.eye(5))
    assert s.gain_scales is None


def test_nominal_magnitudes_floor():
    np.testing.assert_array_equal(nominal_magnitudes(np.array([2.0, 0.0, -0.5])), [2.0, 0.1, 0.5])
    np.testing.assert_array_equal(nominal_magnitudes(np.zeros(3)), np.ones(3))


def test_the_auto_box_comes_from_nominal_knowledge_only():
    """cartesian.centre = "auto": the nominal tip images at x_c in the nominal camera; the truth is not read."""
    from rfc.design import nominal_box_centre  # noqa: F401  (the function the setup calls)

    assert paper_config()["cartesian"]["centre"] == "auto"
    a = build(paper_config())
    assert a.cfg["_design"]["cartesian.centre"] == a.cfg["cartesian"]["centre"] == a.box.centre.tolist()
    b = build(with_changes(paper_config(), {
        "tool": {"true_offset": [0.14, 0.06, 0.0], "true_mass": 0.15},
        "camera": {"true": {"height": 1.2, "tilt_deg": 12.0, "roll_deg": -20.0, "focal_scale": 1.15}}}))
    np.testing.assert_array_equal(a.box.centre, b.box.centre)
    # independent check: find the configuration with this flange position and image its nominal tip
    s = a
    q = s.q0.copy()
    for _ in range(100):  # inverse kinematics of the flange alone
        r, _, Jr, _ = s.known.kinematics(q)
        q = q + np.linalg.solve(Jr[:2], (s.box.centre - r)[:2])
    r, R, _, _ = s.known.kinematics(q)
    tip = r + R @ np.array(s.cfg["tool"]["nominal_offset"])
    x, _ = s.camera_nominal.project(tip)
    np.testing.assert_allclose(x, s.trajectory.centre, atol=1e-8)
    # and through the true camera and tool it is elsewhere: the box is not the truth's
    x_true, _ = s.camera.project(s.plant.kinematics(q)[0])
    assert np.linalg.norm(x_true - np.array(s.trajectory.centre)) > 0.1


def test_an_unreachable_auto_box_is_a_named_error():
    with pytest.raises(ConfigError, match="cartesian.centre") as e:
        build(with_changes(paper_config(), {"trajectory": {"centre": [4.9, -4.9]}, "regions": {
            "x_E": [3.12, 1.57], "a": [1.8, 3.3], "xb_plus": [4.74, 4.54], "xb_minus": [1.5, -1.4]}, "camera": {"nominal": {"target": [2.0, 2.0]}}}))
    assert "nominal" in str(e.value)


# ------------------------------------------------------------------ noise: the dead zone and the observer



def test_dead_zone_factor_is_zero_inside_one_outside_and_the_smoothstep_between():
    dz = DeadZone(noise_level=0.01, width=3.0)
    xd = np.array([3.0, 1.0])
    assert dz.threshold == pytest.approx(0.03)
    for e, want in ((0.0, 0.0), (0.029, 0.0), (0.03, 0.0), (0.06, 1.0), (0.5, 1.0)):
        assert dz.factor(xd + [0.6 * e, 0.8 * e], xd) == pytest.approx(want, abs=1e-12)
    es = np.linspace(0.03, 0.06, 31)
    z = [dz.factor(xd + [0.0, e], xd) for e in es]
    assert np.all(np.diff(z) >= 0) and 0 < z[15] < 1
    # between: σ((e − cσ_n)/(cσ_n)), σ the quintic 10u³ − 15u⁴ + 6u⁵
    u = (0.04 - 0.03) / 0.03
    assert dz.factor(xd + [0.04, 0.0], xd) == pytest.approx(10 * u**3 - 15 * u**4 + 6 * u**5, rel=1e-12)
    assert DeadZone(noise_level=0.0).factor(xd, xd) == 1.0  # no declared noise: no dead zone


def test_noise_keys_are_refused_out_of_range_with_key_value_and_range():
    for changes, key, allowed in (({"adaptation": {"noise_level": -0.01}}, "adaptation.noise_level", ">= 0.0"),
                                  ({"adaptation": {"dead_zone": 0.0}}, "adaptation.dead_zone", "> 0.0"),
                                  ({"controller": {"observer_gain": 1.5}}, "controller.observer_gain", "<= 1.0"),
                                  ({"controller": {"observer_gain": 0.0}}, "controller.observer_gain", "> 0.0"),
                                  ({"controller": {"between_frames": "guess"}}, "controller.between_frames", "'hold'")):
        with pytest.raises(ConfigError) as e:
            with_changes(paper_config(), changes)
        assert e.value.key == key and allowed in str(e.value), str(e.value)
        assert str(list(list(changes.values())[0].values())[0]) in str(e.value)


def test_no_declared_noise_means_no_dead_zone_and_a_declared_one_reaches_the_controller(setup):
    assert setup.controller.dead_zone is None
    s = build(with_changes(paper_config(), {"adaptation": {"noise_level": 0.004, "dead_zone": 2.5}}))
    assert s.controller.dead_zone.threshold == pytest.approx(0.01)
    # the declared level is nominal knowledge: the simulated sensor's own noise is not read
    s2 = build(with_changes(paper_config(), {"adaptation": {"noise_level": 0.004, "dead_zone": 2.5},
                                              "camera": {"sensor": {"noise_std": 0.05}}}))
    assert s2.controller.dead_zone == s.controller.dead_zone


def test_the_oracle_accounts_for_the_dead_zone():
    """With the dead zone acting (noiseless, a declared level that freezes the laws while tracking),
    ρ = ΔV + dt·D − ΔE_proj − ΔE_mod − ΔE_Euler still balances to 1 %; without ΔE_mod it does not."""
    from rfc.experiments import simulate
    from rfc.monitor import energy_balance

    cfg = with_changes(paper_config(), {"adaptation": {"noise_level": 0.02, "dead_zone": 3.0,
                                                       "dead_zone_laws": "all"}})
    result, s = simulate(cfg, duration=20.0)
    seen = result.log["seen"] > 0
    zeta = result.log["adapt_factor"][seen]
    assert np.mean(zeta == 0.0) > 0.3 and np.mean(zeta == 1.0) > 0.01  # it froze and it adapted
    assert abs(s["energy_residual"]) <= 0.01, s["energy_residual"]
    assert abs(s["dead_zone_energy"]) > 0.05 * s["energy_dissipated"]
    log = {k: v for k, v in result.log.items() if not k.startswith("mod_")}
    blind = energy_balance(type(result)(result.setup, log, result.steps, result.wall_seconds))
    assert abs(blind["energy_residual"]) > 0.05, blind["energy_residual"]  # measured: +15 % (with it: +0.10 %)


def test_between_frames_the_prediction_is_nearer_the_truth_than_the_held_frame():
    """30 Hz camera, no noise: x̂ (predicted with Ẑ⁻¹Ĵq̇) against the held frame x_m, both against the true x."""
    from rfc.experiments import simulate

    cfg = with_changes(paper_config(), {"camera": {"sensor": {"rate_hz": 30.0}}, "start": {"q": [-0.3, 1.6]}})
    result, _ = simulate(cfg, duration=3.0)
    log = result.log
    seen = log["seen"] > 0
    assert seen.all()
    held = np.linalg.norm(log["x_meas"] - log["x"], axis=1)
    pred = np.linalg.norm(log["x_hat"] - log["x"], axis=1)
    assert np.mean(pred) < 0.5 * np.mean(held), (np.mean(pred), np.mean(held))  # measured: 0.32
    # at each new frame x̂ is the frame (observer gain 1)
    new = np.flatnonzero(np.diff(log["x_meas"][:, 0]) != 0) + 1
    np.testing.assert_array_equal(log["x_hat"][new], log["x_meas"][new])
    # "hold" gives back the frame at every step
    res_hold, _ = simulate(with_changes(cfg, {"controller": {"between_frames": "hold"}}), duration=0.3)
    np.testing.assert_array_equal(res_hold.log["x_hat"], res_hold.log["x_meas"])


def test_at_the_control_rate_the_observer_takes_every_frame_as_it_is():
    from rfc.experiments import simulate

    result, _ = simulate(with_changes(paper_config(), {"start": {"q": [-0.3, 1.6]}}), duration=0.2)
    np.testing.assert_array_equal(result.log["x_hat"], result.log["x_meas"])
