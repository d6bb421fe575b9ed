"""The closed loop: plant dynamics, the Lyapunov function as an oracle, divergence, limits."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import rfc.sensor as camera_module  # the sensor moved out of rfc.camera (its blocks are drawn there)
from rfc.errors import DivergenceError
from rfc.experiments import paper_config, simulate, with_changes
from rfc.monitor import geometric_preconditions, lyapunov
from rfc.setup import build
from rfc.simulation import Plant, simulate as run_loop


@pytest.fixture(scope="module")
def paper_run():
    """25 s of the paper's experiment: out of view, entry, w ramp, tracking."""
    return simulate(paper_config(), duration=25.0)


def test_plant_step_is_forward_dynamics(scara):
    s = build(paper_config())
    plant = Plant(s.plant)
    rng = np.random.default_rng(0)
    q, v, tau = rng.uniform(-1, 1, 2), rng.normal(size=2), rng.normal(size=2)
    M = s.plant.mass_matrix(q)
    C = s.plant.coriolis_matrix(q, v)
    g = s.plant.gravity(q)
    a = np.linalg.solve(M, tau - C @ v - g)
    dt = 1e-3
    q1, v1 = plant.step(q, v, tau, dt)
    np.testing.assert_allclose(v1, v + dt * a, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(q1, q + dt * v1, rtol=1e-12, atol=1e-14)  # semi-implicit Euler
    # tip state: position of the tool tip and its velocity J q̇
    p, pv = plant.tip_state(q, v)
    r, R, Jr, Jw = s.plant.kinematics(q)
    np.testing.assert_allclose(p, r, atol=1e-14)
    np.testing.assert_allclose(pv, Jr @ v, atol=1e-13)


def test_lyapunov_never_rises(paper_run):
    """Theorem (37): V̇ ≤ 0; over logged steps V may not rise beyond round-off."""
    result, summary = paper_run
    V = result.log["V"]
    assert summary["entered_view_s"] is not None and summary["w_reached_1_s"] is not None, (
        "the 25 s run must cover entry and the w ramp for this test to mean something")
    assert np.diff(V).max() <= 1e-9 * V[0]
    assert V[-1] < V[0]


def test_lyapunov_terms_recomputed_independently(paper_run):
    result, _ = paper_run
    s = result.setup
    log = result.log
    i = len(log["t"]) // 2
    M = pin.crba(s.plant.model, s.plant.model.createData(), log["q"][i])
    M = np.triu(M) + np.triu(M, 1).T
    kin = 0.5 * log["s_hat"][i] @ M @ log["s_hat"][i]
    c = s.controller
    dk = s.truth.theta_k - log["theta_k"][i]
    V_terms = log["V_terms"][i]
    np.testing.assert_allclose(V_terms[0], kin, rtol=1e-12)
    np.testing.assert_allclose(V_terms[4], 0.5 * dk @ np.linalg.solve(c.L_k, dk), rtol=1e-10)
    V, terms = lyapunov(result)
    np.testing.assert_allclose(V, terms.sum(axis=1))
    # the logged flange position is the known model's, at the logged q (not a perturbed one)
    for j in (0, i, len(log["t"]) - 1):
        np.testing.assert_allclose(log["r"][j], s.known.frame_position(log["q"][j], "flange"), atol=1e-14)


def test_the_run_enters_the_view_and_tracks(paper_run):
    result, summary = paper_run
    assert summary["start_outside_view"] is True
    assert summary["start_distance_outside_fov_m"] >= 0.05
    log = result.log
    late = log["t"] > summary["w_reached_1_s"] + 3.0
    err = np.linalg.norm(log["x"][late] - log["x_d"][late], axis=1)
    assert err.max() < 0.05  # V
    assert set(np.unique(log["mode"]).astype(int)) >= {1, 2}
    assert summary["preconditions"]["P0"] and summary["preconditions"]["P1"]
    assert summary["peak_torque_fraction"] <= 1.0 and summary["peak_velocity_fraction"] <= 1.0


def test_preconditions_detect_a_task_region_outside_the_external_one():
    """P0 fails when the task boundary reaches outside the external region."""
    s = build(with_changes(paper_config(), {"regions": {"xb_plus": [4.99, 4.9], "xb_minus": [1.0, -1.9]}}))
    assert geometric_preconditions(s)["P0"] is False
    assert geometric_preconditions(build(paper_config()))["P0"] is True


def test_divergence_stops_with_message_and_keeps_the_log():
    # the torque guard off (it would stop this run at its first step: tests/test_loss.py): the speed bound acts
    cfg = with_changes(paper_config(), {"gains": {"alpha_r": 1000.0},
                                        "sim": {"max_joint_speed": 20.0, "torque_limit_factor": 0.0}})
    s = build(cfg)
    with pytest.raises(DivergenceError, match=r"diverged at t = .* s: \|q_dot\|") as e:
        run_loop(s, duration=5.0)
    res = e.value.result
    n = len(res.log["t"])
    assert 0 < n < 5000
    assert np.all(np.isfinite(res.log["q"])) and res.error
    # the one-call API returns the partial result with the reason in the summary
    result, summary = simulate(cfg, duration=5.0)
    assert summary["diverged"] and "diverged at t" in summary["error"]
    assert summary["sim_seconds"] == pytest.approx(res.log["t"][-1])


def test_saturation_clips_to_the_urdf_limits():
    cfg = with_changes(paper_config(), {"gains": {"alpha_r": 300.0}, "sim": {"saturate": True, "torque_limit_factor": 0.0}})
    result, summary = simulate(cfg, duration=0.5)
    eff = result.setup.known.effort_limit
    assert np.all(np.abs(result.log["tau"]) <= eff + 1e-12)
    assert np.any(np.abs(result.log["tau_cmd"]) > eff), "this start should command more than the limit"
    assert summary["saturation"] is True and summary["saturated_steps"] > 0


def test_camera_rate_holds_measurements():
    cfg = with_changes(paper_config(), {"camera": {"sensor": {"rate_hz": 50.0}}, "start": {"q": [-0.3, 1.6]}})
    result, _ = simulate(cfg, duration=0.2)
    xm = result.log["x_meas"][:, 0]
    assert np.all(np.isfinite(xm)), "this start is in view"
    changes = np.flatnonzero(np.diff(xm) != 0) + 1
    assert len(changes) >= 5
    assert np.all(np.diff(changes) == 20)  # 1 kHz loop, 50 Hz camera


#: every sensor fault on: 12.3 ms of latency (not a whole number of steps), a fifth of the frames lost in
#: bursts of up to 20 ms, an occluder the tip crosses at about 1.1 s, noise and the filtered velocity at 500 Hz
FAULTY = {"camera": {"sensor": {"noise_std": 0.002, "velocity": "filtered", "rate_hz": 500.0, "latency_s": 0.0123,
                                "dropout_p": 0.2, "dropout_burst_s": 0.02, "occluders": [[2.0, 3.5, 2.3, 3.7]]}}}


@pytest.mark.parametrize("changes, T", [({}, 1.5), ({"camera": {"sensor": {"noise_std": 0.002, "velocity": "filtered"}}}, 2.2),
                                        (FAULTY, 2.5)],
                         ids=["paper", "noisy, filtered velocity", "every sensor fault"])
def test_the_log_equals_a_plain_loop_over_the_public_api(changes, T, monkeypatch):
    """simulate's fused loop (ClosedLoop's closures, the in-place plant step, CameraSensor.sample_into,
    the controller's stepper, the packed log rows) logs bit for bit what a plain loop over the
    public API computes: CameraSensor.sample, RegionalController.step with the Measurement,
    Plant.step. The noisy run passes the camera's second noise block (2048 samples of 2 normals at
    1 kHz: 2.048 s), drawn by Python between the fused kernel's two halves. The faulty run draws
    its noise 32 frames and its dropout schedule 4 bursts at a time, so both refills happen often
    inside the fused loop."""
    if changes is FAULTY:
        monkeypatch.setattr(camera_module, "_NOISE_BLOCK", 64)
        monkeypatch.setattr(camera_module, "_DROP_BLOCK", 4)
    cfg = with_changes(paper_config(), changes)
    log = run_loop(build(cfg), duration=T).log
    s = build(cfg)
    c, sensor, plant, cam = s.controller, s.sensor, Plant(s.plant), s.camera
    c.reset()
    sensor.reset()
    q, v = s.q0.copy(), s.qd0.copy()
    dt = s.cfg["sim"]["dt"]
    seen = 0
    for k in range(len(log["t"])):
        row = {"theta_d": c.theta_d.copy(), "theta_k": c.theta_k.copy(), "theta_z": c.theta_z.copy(), "clock": c.clock}
        t = k * dt
        p, pv = plant.tip_state(q, v)
        meas = sensor.sample(t, p, pv)
        tau = c.step(t, q, v, meas).copy()
        row.update(t=t, q=q, qd=v, tau=tau, tau_cmd=tau, r=c.flange_position, r_t=p, s_hat=c.s_hat, qr_d=c.qr_d,
                   x=cam.project(p)[0], Z=cam.project(p)[1], w=c.diag[0], clock_rate=c.clock_rate, fade=c.fade,
                   dissipation=c.dissipation, proj_k=c.proj_k, proj_z=c.proj_z, seen=float(meas is not None),
                   x_meas=meas.x if meas is not None else np.full(2, np.nan),
                   xd_meas=meas.x_dot if meas is not None else np.full(2, np.nan),
                   sensor_why=sensor.why, meas_age=sensor.age(t))
        for key, want in row.items():
            np.testing.assert_array_equal(log[key][k], want, err_msg=f"{key} at step {k}")
        seen += meas is not None
        q, v = plant.step(q, v, tau, dt)
    assert 0 < seen < len(log["t"]) and np.any(log["proj_k"] != 0), "in and out of view, with the projection acting"
    np.testing.assert_array_equal(log["seen"] == 1.0, log["sensor_why"] == 0.0)
    np.testing.assert_array_equal(np.isnan(log["meas_age"]), log["seen"] == 0.0)
    why = set(np.unique(log["sensor_why"]).tolist())
    if changes is FAULTY:
        assert why == {0, 1, 2, 3, 4}, why  # waiting, out of view, measured, dropped and occluded all happen
        assert np.nanmin(log["meas_age"]) >= 0.0123 - 1e-9
    else:
        assert why == {0, 1} and np.nanmax(log["meas_age"]) == 0.0


def test_the_loop_receives_its_plant_and_the_fast_path_is_the_plants():
    """ClosedLoop integrates setup.physics (the plant sim.plant names), not a plant of its own;
    PinocchioPlant.bind (the fused ABA + Euler kernel) gives the run that its protocol methods
    give through rfc.plants.protocol_closures, to round-off."""
    from rfc.plants import PinocchioPlant, protocol_closures
    from rfc.simulation import ClosedLoop

    s = build(paper_config())
    assert isinstance(s.physics, PinocchioPlant)
    assert ClosedLoop(s).plant is s.physics
    fast = run_loop(s, duration=2.0).log

    class Unbound:  # the same object without bind: the loop wraps tip_state and step itself
        def __init__(self, plant):
            self.p, self.nq, self.nv = plant, plant.nq, plant.nv
            self.reset, self.tip_state, self.step = plant.reset, plant.tip_state, plant.step

    plain = run_loop(s, duration=2.0, plant=Unbound(PinocchioPlant(s.plant))).log
    for key in ("q", "qd", "r_t", "tau", "x"):
        np.testing.assert_allclose(plain[key], fast[key], rtol=0, atol=1e-12, err_msg=key)
    q, v = s.q0.copy(), s.qd0.copy()
    tip, advance = protocol_closures(PinocchioPlant(s.plant), q, v, 1e-3, 1e-9)
    assert advance(np.array([50.0, 0.0])) is False  # faster than max_speed: the divergence check
