"""Issue #16 items 4–6 (spec 9.1–9.3): a lost or late measurement never moves x_d or q̂˙_r by a jump,
latency is predicted over, any trajectory size tracks, and a torque beyond the limit stops the run
at that step.

The losses are fed from a user's own loop (tests/userloop.py), as the issue's measurements were made.
"""

from __future__ import annotations

import numpy as np
import pytest

from rfc.controller import HOLD_MIN_S, auto_hold_s
from rfc.errors import ConfigError, RfcError, TorqueLimitError
from rfc.experiments import paper_config, simulate, with_changes
from rfc.outcome import TRACKED_RMS
from rfc.setup import build
from userloop import rms_last_period, run


@pytest.fixture(scope="module")
def paper_setup():
    return build(paper_config())


@pytest.fixture(scope="module")
def baseline():
    """The paper run without a loss (the fused simulation: the same steps as the user's loop)."""
    return simulate(paper_config())


def _xd_rate_bound(s):
    """max |ẋ_d| of the clock law (spec 8.1): |ω| ρ from the circle plus max σ' ρ / T_w = 1.875 ρ / T_w from
    the ramp, each at most once per unit of ϑ̇ ≤ 1 or ċ ≤ 1."""
    tr = s.trajectory
    return abs(tr.omega) * tr.radius + 1.875 * tr.radius / s.controller.T_w


def _assert_continuous(res, s, ref_qr_step, window):
    t = res["t"]
    m = (t >= window[0]) & (t <= window[1])
    dxd = np.linalg.norm(np.diff(res["x_d"][m], axis=0), axis=1)
    dqr = np.abs(np.diff(res["qr_d"][m], axis=0)).max(axis=1)
    assert dxd.max() <= _xd_rate_bound(s) * s.controller.dt * (1 + 1e-9), dxd.max()
    assert dqr.max() <= 2.0 * ref_qr_step, (dqr.max(), ref_qr_step)


def _ref_qr_step(baseline):
    """The largest per-step change of q̂˙_r of the run without a loss (over the whole run)."""
    return float(np.abs(np.diff(baseline[0].log["qr_d"], axis=0)).max())


def test_one_dropped_frame_at_20_s_tracks_as_without_it(paper_setup, baseline):
    """Spec 9.1: one None at t = 20 s (the tip on the sensor) sent ϑ from 18.3 back to T_c and the run to
    NaN at 20.087 s. Now: tracked, RMS over the last period ≤ 2× the run without it."""
    s = paper_setup
    res = run(s, 60.0, drops=[(20.0, 20.0005)])
    assert res["error"] == ""
    assert (~res["seen"] & (res["t"] > 10.0)).sum() == 1  # one step without a measurement once tracking
    rms = rms_last_period(res, s.trajectory.period)
    base = baseline[1]["rms_error_last_period"]
    assert rms <= 2.0 * base, (rms, base)
    k = int(np.flatnonzero(~res["seen"] & (res["t"] > 10.0))[0])
    assert res["t"][k] == pytest.approx(20.0)
    assert res["clock"][k + 1] > res["clock"][k - 1]  # the clock ran on through the lost frame
    _assert_continuous(res, s, _ref_qr_step(baseline), (19.5, 21.0))


def test_a_200_ms_occlusion_recovers_without_a_jump(paper_setup, baseline):
    """Longer than the hold (50 ms): the image terms fade out over another t_h, c falls, and re-entry
    ramps them back in; tracked at the end, x_d and q̂˙_r continuous through it."""
    s = paper_setup
    res = run(s, 40.0, drops=[(20.0, 20.2)])
    assert res["error"] == ""
    t = res["t"]
    lost = (t >= 20.0) & (t < 20.2)
    assert res["vision"][lost].min() == 0.0  # the image terms did fade out completely
    assert res["vision"][-1] == 1.0
    assert np.all(np.diff(res["clock"]) >= 0.0)  # ϑ never goes back
    rms = rms_last_period(res, s.trajectory.period)
    assert rms <= TRACKED_RMS, rms
    assert rms <= 2.0 * baseline[1]["rms_error_last_period"], rms
    _assert_continuous(res, s, _ref_qr_step(baseline), (19.5, 22.0))


def test_a_one_second_loss_hands_back_to_the_cartesian_term_continuously(paper_setup, baseline):
    """1 s without a measurement: x_d moves back toward x_c at the rate the ramp allows (no step), and the
    image terms come back over controller.reentry_s; the run tracks again."""
    s = paper_setup
    res = run(s, 40.0, drops=[(20.0, 21.0)])
    assert res["error"] == ""
    t = res["t"]
    k0, k1 = np.searchsorted(t, 20.0), np.searchsorted(t, 21.0)
    assert res["confidence"][k1] < res["confidence"][k0] - 0.5  # c fell while unseen
    assert res["clock"][k1] == pytest.approx(res["clock"][k0], abs=0.2)  # ϑ held (up to the hold)
    _assert_continuous(res, s, _ref_qr_step(baseline), (19.5, 23.0))
    assert rms_last_period(res, s.trajectory.period) <= TRACKED_RMS


def test_30_ms_latency_with_compensation_tracks_within_twice_the_no_latency_rms(baseline):
    """Spec 9.2: measured 0.026 V at 30 ms without compensation (0.00067 V at 0)."""
    cfg = with_changes(paper_config(), {"controller": {"latency_s": 0.03}})
    s = build(cfg)
    assert s.controller.latency_steps == 30
    res = run(s, 60.0, latency_s=0.03)
    assert res["error"] == ""
    rms = rms_last_period(res, s.trajectory.period)
    assert rms <= 2.0 * baseline[1]["rms_error_last_period"], rms


def test_latency_compensation_predicts_the_delayed_frame():
    """At a fresh frame x̂ = x_m + Σ dt x̂˙_j + β d (ẋ_m − x̂˙ at the frame) over the ring of d/dt steps: with
    q̇ = 0 (x̂˙ = 0 in the ring) each frame comes out moved by β d ẋ_m exactly."""
    s = build(with_changes(paper_config(), {"controller": {"latency_s": 0.005}}))
    c = s.controller
    c.reset()
    q = np.array([-0.6, 1.8])  # the tip on the sensor
    x = s.camera.measure(s.plant.kinematics(q)[0])
    assert x is not None
    xdot = np.array([0.2, -0.1])
    m = np.concatenate([x, xdot])
    b = c.latency_velocity_weight
    assert 0.0 < b <= 1.0
    c.step_measured(0.0, q, np.zeros(2), m, 2)  # the first frame (the ring is empty: 0)
    np.testing.assert_allclose(c.x_hat, x + b * 5 * c.dt * xdot, rtol=0, atol=1e-15)
    for k in range(1, 8):  # q̇ = 0: x̂˙ = 0 in the ring, so each fresh frame is moved by β d ẋ_m alone
        m2 = np.concatenate([x + 0.01 * k, xdot])
        c.step_measured(k * c.dt, q, np.zeros(2), m2, 2)
        np.testing.assert_allclose(c.x_hat, m2[:2] + b * 0.005 * xdot, rtol=0, atol=1e-12)
    # with a moving arm the ring holds Ẑ⁻¹Ĵq̇ of the last d/dt steps: β = 0 moves the frame by their sum
    s0 = build(with_changes(paper_config(), {"controller": {"latency_s": 0.005, "latency_velocity_weight": 0.0}}))
    c0 = s0.controller
    c0.reset()
    qd = np.array([0.1, -0.2])
    hist = []
    for k in range(12):
        c0.step_measured(k * c0.dt, q, qd, m, 2 if k in (0, 11) else 1)
        hist.append(c0.diag[11:13].copy())  # x̂˙ of (22) at each step
    expected = m[:2] + c0.dt * np.sum(hist[6:11], axis=0)  # x̂˙ of the five steps before the fresh one
    np.testing.assert_allclose(c0.x_hat, expected, rtol=0, atol=1e-12)
    with pytest.raises(ConfigError, match="controller.latency_s"):
        build(with_changes(paper_config(), {"controller": {"latency_s": -0.01}}))
    # β "auto" from the declared latency alone: 1 up to 30 ms, then (0.03 / d)²
    from rfc.controller import auto_latency_weight
    assert auto_latency_weight(0.0) == auto_latency_weight(0.03) == 1.0
    assert auto_latency_weight(0.06) == pytest.approx(0.25)
    assert build(with_changes(paper_config(), {"controller": {"latency_s": 0.1}})).controller.latency_velocity_weight \
        == pytest.approx(0.09)


def test_hold_time_comes_from_the_declared_camera_rate_only():
    assert auto_hold_s(1000.0) == HOLD_MIN_S
    assert auto_hold_s(30.0) == pytest.approx(0.1)
    cfg = paper_config()
    a = build(cfg).controller.hold_s
    other = with_changes(cfg, {"camera": {"true": {"tilt_deg": 2.0, "height": 1.0}},
                               "tool": {"true_offset": [0.12, -0.03, 0.0]}})
    assert build(other).controller.hold_s == a == HOLD_MIN_S
    assert build(with_changes(cfg, {"camera": {"sensor": {"rate_hz": 30.0}}})).controller.hold_s == pytest.approx(0.1)
    with pytest.raises(ConfigError, match="controller.hold_s"):
        build(with_changes(cfg, {"controller": {"hold_s": -1.0}}))


@pytest.mark.parametrize("radius", [0.0, 0.001, 0.05])
def test_any_radius_tracks(radius):
    """Spec 9.3: 0.001 and 0.05 diverged after a clean pre-flight (the scaled adaptation gains grew as
    1/radius); a set-point (radius 0) was refused by the config. Issue #16 item 5: each either tracks
    ("tracked" now also asks RMS <= 0.25 x the radius) or is refused before simulating (0.001: below
    rfc.preflight.min_adaptive_extent with the kinematic law on)."""
    from rfc.errors import InfeasibleError

    cfg = with_changes(paper_config(), {"trajectory": {"radius": radius}})
    if 0.0 < radius < 0.04:
        with pytest.raises(InfeasibleError, match="trajectory.radius"):
            simulate(cfg, duration=40.0)
        return
    res, s = simulate(cfg, duration=40.0)
    assert s["outcome"] == "tracked", (s["outcome"], s["outcome_reason"])
    if radius > 0.0:
        assert s["rms_error_last_period"] <= 0.25 * radius
    assert s["peak_torque_fraction"] <= 1.0
    if radius == 0.0:
        assert np.all(res.log["x_d"] == np.asarray(res.setup.trajectory.centre))
        assert s["rms_error_last_period"] <= 1e-6


def test_the_gain_scales_do_not_grow_as_the_radius_shrinks():
    """The nominal motion of the scaled form is at least MIN_IMAGE_SPEED b̄ per second: below that radius
    the gains are the same; the paper's circle (0.28 V/s > 0.23 V/s) keeps its own."""
    from rfc.adaptation import MIN_IMAGE_SPEED

    scales = {r: build(with_changes(paper_config(), {"trajectory": {"radius": r}})).gain_scales
              for r in (0.7, 0.05, 0.001, 0.0)}
    for r in (0.05, 0.001):
        np.testing.assert_allclose(scales[r].N_k, scales[0.0].N_k, rtol=1e-12)
        np.testing.assert_allclose(scales[r].N_z, scales[0.0].N_z, rtol=1e-12)
    assert scales[0.7].report["image_speed"] == pytest.approx(0.28)
    assert scales[0.0].report["image_speed"] > 0 and np.all(np.isfinite(scales[0.0].N_k))
    assert np.trace(scales[0.7].N_k) < np.trace(scales[0.0].N_k)
    assert MIN_IMAGE_SPEED * 2.29 < 0.28


def test_torque_above_the_limit_stops_the_run_at_that_step_and_keeps_the_log():
    """K_s past the explicit-Euler bound (the pre-flight refuses it; the loop is run here without it): the
    torque grows by a factor each step. The first step above 4× the effort limit is refused, the log
    before it is kept and summarised (outcome torque_limit, exit code 1); with the guard off the same run
    goes on to |q̇| beyond the speed bound (diverged) with 10⁴× larger torques."""
    from rfc import cli
    from rfc.errors import DivergenceError
    from rfc.results import summarize
    from rfc.simulation import simulate as run_loop

    cfg = with_changes(paper_config(), {"gains": {"K_s": 300.0}})  # dt λ_max(M̂⁻¹K_s) ≈ 3.4 > 2
    with pytest.raises(DivergenceError, match="torque_limit at t = ") as e:
        run_loop(build(cfg), duration=3.0)
    res = e.value.result
    s = summarize(res)
    assert s["outcome"] == "torque_limit" and s["diverged"] and cli.exit_code(s) == 1
    assert "exceeds sim.torque_limit_factor = 4" in s["outcome_reason"]
    log = res.log
    dt = res.setup.cfg["sim"]["dt"]
    t_stop = float(s["error"].split("torque_limit at t = ")[1].split(" s")[0])
    assert 0.0 < t_stop < 3.0 and len(log["t"]) >= 2
    # the log ends at the step before the refused one; every logged torque is within the limit
    assert log["t"][-1] == pytest.approx(t_stop - dt, abs=1e-12)
    eff = res.setup.known.effort_limit
    assert np.all(np.abs(log["tau_cmd"]) <= 4.0 * eff) and s["no_nan"]
    assert s["peak_torque_fraction"] <= 4.0
    with pytest.raises(DivergenceError, match="diverged at t = ") as e2:
        run_loop(build(with_changes(cfg, {"sim": {"torque_limit_factor": 0.0}})), duration=3.0)
    off = e2.value.result.log
    assert off["t"][-1] > log["t"][-1] and np.abs(off["tau_cmd"]).max() > 10.0 * np.abs(log["tau_cmd"]).max()


def test_a_users_loop_gets_an_rfc_error_not_a_huge_or_nan_torque(paper_setup):
    s = paper_setup
    c = s.controller
    c.reset()
    with pytest.raises(TorqueLimitError, match=r"t = 2\.5000 s: the commanded torque .* exceeds") as e:
        c.step(2.5, s.q0.copy(), np.array([1e3, 0.0]), None)
    assert isinstance(e.value, RfcError) and e.value.t == 2.5
    c.reset()
    with pytest.raises(RfcError, match="not finite"):
        c.step(1.0, s.q0.copy(), np.array([np.nan, 0.0]), None)
    c.reset()
    tau = c.step(0.0, s.q0.copy(), np.zeros(2), None)
    assert np.all(np.isfinite(tau))  # an ordinary step still returns its torque
    with pytest.raises(ConfigError, match="sim.torque_limit_factor"):
        build(with_changes(paper_config(), {"sim": {"torque_limit_factor": -1.0}}))


def test_leaving_the_view_is_reported_as_time_on_the_prediction():
    """The tip starts in view and is thrown out of it: the controller acts on its prediction for at most
    2 t_h per stretch; the summary counts it, the oracle leaves those steps out of its residual, the
    reason says so."""
    cfg = with_changes(paper_config(), {"start": {"q": [-0.6, 1.8], "qd": [-1.5, 0.0]}, "gains": {"alpha_r": 0.0}})
    res, s = simulate(cfg, duration=3.0)
    assert s["prediction_stretches"] >= 1
    assert 0 < s["longest_prediction_s"] <= s["prediction_bound_s"] + 1e-9 == 2 * s["hold_s"] + 1e-9
    assert s["predicted_s"] <= s["prediction_stretches"] * s["prediction_bound_s"] + 1e-9
    assert s["uncovered_steps"] >= round(s["predicted_s"] / res.setup.cfg["sim"]["dt"]) - 1
    assert "predicted x_hat without a measurement" in s["outcome_reason"]
    log = res.log
    pred = log["prediction_s"] > 0
    assert np.all(log["seen"][pred] == 0) and np.all(np.isfinite(log["x_hat"][pred]))
