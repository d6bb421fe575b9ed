"""Issue #18: the stacked m-marker law as compiled kernels (rfc.law_m) against its numpy reference
(MarkerController.step_markers_reference), its errors, and MarkerLoop's tau_peak."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rfc.config import load

EXAMPLE = Path(__file__).resolve().parent.parent / "rfc" / "experiments" / "ur5_markers.toml"
SECONDS = 3.0  # every marker enters the view (from outside it), the projection acts; see test_the_run_covers


@pytest.fixture(scope="module")
def runs():
    """The example's first SECONDS on the compiled law and on the numpy reference (the same plant, camera, start)."""
    from rfc.setup import build
    from rfc.simulation import simulate

    cfg = load(EXAMPLE)
    fast = build(cfg)
    assert fast.controller.uses_kernel()
    ref = build(cfg)
    ref.controller.reference = True
    assert not ref.controller.uses_kernel()
    return simulate(fast, SECONDS), simulate(ref, SECONDS)


def test_the_run_covers_entry_and_the_projection(runs):
    fast, _ = runs
    seen = fast.log["seen_used"] > 0
    assert not seen[0].any() and seen.any(axis=0).all()  # from outside the view, every marker enters
    first = [int(np.argmax(seen[:, a])) for a in range(3)]
    assert len(set(first)) > 1  # not all at once: the seen set changes step by step
    assert (~seen[min(first):]).any()  # some marker unseen after the first entered (partial views)
    assert (np.abs(fast.log["proj_k"]).sum(axis=1) > 0).sum() > 100  # the projection acts at many steps


def test_the_kernel_gives_the_reference_log(runs):
    """State by state, every logged signal equal to round-off (rtol 1e-9 of the signal's own scale)."""
    fast, ref = runs
    assert fast.log.keys() == ref.log.keys() and len(fast.log["t"]) == len(ref.log["t"])
    for key in fast.log:
        a, b = fast.log[key], ref.log[key]
        if a.dtype.kind != "f":
            np.testing.assert_array_equal(a, b, err_msg=key)
            continue
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=key)
        ok = ~np.isnan(b)
        scale = np.max(np.abs(b[ok]), initial=0.0)
        np.testing.assert_allclose(a[ok], b[ok], rtol=1e-9, atol=1e-9 * scale, err_msg=key)


def test_a_marker_that_leaves_and_comes_back_gives_the_reference(runs):
    """Marker 3 blanked (not measured) for 0.2 s and back, with the pattern moving (the feed-forward acts): the
    kernel's steps against the reference's, from the same state."""
    from rfc.setup import build
    from rfc.trajectory import CircleTrajectory, PatternTrajectory

    cfg = load(EXAMPLE)
    P = np.asarray(build(cfg).trajectory.centre, float).reshape(-1, 2)
    traj = PatternTrajectory(P, CircleTrajectory(tuple(P[0]), 0.05, 1.0), rotation_deg=5.0)
    fast_run, _ = runs
    k0 = len(fast_run.log["t"]) - 1  # the last logged state: every marker in view
    assert (fast_run.log["seen_used"][k0] > 0).all()
    out, moving = [], []
    for reference in (False, True):
        s = build(cfg, trajectory=traj)
        c = s.controller
        c.reference = reference
        c.reset()
        c._v["confidence"][0] = c.T_c + c.T_w  # w = 1: x_d moves
        c._v["clock"][0] = 1.0
        q, qd = fast_run.log["q"][k0].copy(), fast_run.log["qd"][k0].copy()
        meas = np.concatenate([fast_run.log["x"][k0], np.zeros(6)])
        rows = []
        for k in range(600):
            seen = np.array([1, 1, 0 if 200 <= k < 400 else 1], dtype=np.int64)
            tau = c.step_markers(k * c.dt, q, qd, meas, seen).copy()
            rows.append(np.concatenate([tau, c.records]))
            meas[:6] += 1e-4 * np.sin(0.01 * k + np.arange(6))  # a slowly moving image
            q = q + c.dt * qd
        out.append(np.array(rows))
        moving.append(bool(np.any(c._xv[6:] != 0.0)) if reference else True)
    a, b = out
    assert all(moving)  # dx_d/dϑ ≠ 0: the feed-forward acts
    assert np.abs(b[:, :6]).max() > 0
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))  # Ẑ_3, x̂_3 NaN while marker 3 is not seen
    ok = ~np.isnan(b)
    scale = np.where(ok, np.abs(b), 0.0).max(axis=0)
    np.testing.assert_allclose(a[ok], b[ok], rtol=1e-9, atol=1e-9 * max(scale.max(), 1.0))


def _controller():
    from rfc.setup import build

    return build(load(EXAMPLE))


def test_the_kernels_errors_are_the_references():
    """A non-positive Ẑ_a, a singular active set and a torque over the limit: the same error and message on both."""
    from rfc.errors import DepthEstimateError, TorqueLimitError

    s = _controller()
    q = s.q0.copy()
    qd = np.zeros(s.known.nv)
    meas = np.concatenate([np.asarray(s.trajectory.centre, float), np.zeros(6)])
    seen = np.ones(3, dtype=np.int64)
    msgs = []
    for reference in (False, True):
        c = s.controller
        c.reference = reference
        c.reset()
        c._v["theta_z"][:] = -c.theta_z0  # every Ẑ_a = −(its nominal) < 0
        with pytest.raises(DepthEstimateError) as e:
            c.step_markers(0.5, q, qd, meas, seen)
        msgs.append(str(e.value))
        assert c.status == 2
    assert msgs[0] == msgs[1] and "marker 1" in msgs[0]
    msgs = []
    for reference in (False, True):
        c = s.controller
        c.reference = reference
        c.reset()
        c.torque_limit_factor = 1e-9
        c._kernel = None  # the limit is packed with the controller (reset packs it again)
        with pytest.raises(TorqueLimitError) as e:
            c.step_markers(0.25, q, qd, meas, seen)
        msgs.append(str(e.value))
        assert c.status == 4
        c.torque_limit_factor = 0.0
        c._kernel = None
    assert msgs[0] == msgs[1] and "joint" in msgs[0]


def test_a_singular_active_set_raises_the_references_error():
    from rfc.errors import SingularJacobianError

    s = _controller()
    q, qd = s.q0.copy(), np.zeros(s.known.nv)
    c = s.controller
    meas = np.concatenate([np.asarray(s.trajectory.centre, float), np.zeros(6)])
    msgs = []
    for reference in (False, True):
        c.reference = reference
        c.reset()
        c.jacobian_tol = 0.99  # every active set fails P4 when the feed-forward acts
        c._kernel = None
        c._v["confidence"][0] = c.T_c + c.T_w
        # a moving x_d: a trajectory with motion
        from rfc.trajectory import CircleTrajectory, compile_trajectory, PatternTrajectory

        P = np.asarray(s.trajectory.centre, float).reshape(-1, 2)
        c.trajectory = compile_trajectory(PatternTrajectory(P, CircleTrajectory(tuple(P[0]), 0.05, 1.0)))
        c._kernel = None
        with pytest.raises(SingularJacobianError) as e:
            c.step_markers(0.1, q, qd, meas, np.ones(3, dtype=np.int64))
        msgs.append(str(e.value))
        assert c.status == 1
    assert msgs[0] == msgs[1] and "near-singular" in msgs[0]


def test_a_mutated_law_takes_the_reference_path(monkeypatch):
    """The law's mutations in tests/test_markers.py patch feature_error and jacobian_rows on the class: the controller
    then runs the reference, which calls them."""
    from rfc.markers import MarkerController, MarkerRegressors

    c = _controller().controller
    assert c.uses_kernel()
    monkeypatch.setattr(MarkerController, "feature_error", lambda self, a, xa, xda: np.zeros(2))
    assert not c.uses_kernel()
    monkeypatch.undo()
    orig = MarkerRegressors.jacobian_rows
    monkeypatch.setattr(MarkerRegressors, "jacobian_rows", lambda self, *a: orig(self, *a))
    assert not c.uses_kernel()


def test_marker_loop_keeps_tau_peak_over_every_step():
    """With log_every = 7 the running max of |τ commanded| is over every step: at least the logged rows' max, and
    equal to the max over every step computed alongside."""
    from rfc.setup import build
    from rfc.simulation import MarkerLoop, simulate

    cfg = load(EXAMPLE)
    cfg["sim"]["log_every"] = 7
    s = build(cfg)
    res = simulate(s, 0.5)
    logged = np.max(np.abs(res.log["tau_cmd"]), axis=0)
    assert res.tau_peak is not None and np.all(res.tau_peak >= logged)
    # every step, by hand: the same loop stepped alone
    s2 = build(cfg)
    loop = MarkerLoop(s2)
    peak = np.zeros(s2.known.nv)
    for _ in range(501):
        t, tau_cmd, tau = loop.control_fast()
        peak = np.maximum(peak, np.abs(tau_cmd))
        loop.advance(tau)
    np.testing.assert_array_equal(loop.tau_peak, peak)
    np.testing.assert_allclose(res.tau_peak, peak, rtol=1e-12)
    assert np.any(res.tau_peak > logged)  # some unlogged step had a larger torque than every logged one


def test_marker_loops_sampler_is_the_marker_sensors():
    """MarkerLoop.sample (one kernel over the markers' sensors) gives MarkerSensor.sample_markers' samples, flags,
    why and frame times, through new noise and dropout blocks (a 1 kHz noisy camera that drops frames, 6 s: more
    than one noise block of 4096 normals, 2048 frames, per marker) and markers in and out of view."""
    from rfc.setup import build
    from rfc.simulation import MarkerLoop

    cfg = load(EXAMPLE)
    cfg["camera"]["sensor"].update(rate_hz=1000.0, noise_std=0.002, dropout_p=0.2, dropout_burst_s=0.05)
    loop = MarkerLoop(build(cfg))
    other = build(cfg).sensor  # the same sensor, sampled the reference way
    m = loop.m
    rng = np.random.default_rng(5)
    x_c = loop.setup.box.centre
    a_meas, b_meas = np.zeros(4 * m), np.zeros(4 * m)
    a_fl, b_fl = np.zeros(m, np.int64), np.zeros(m, np.int64)
    kinds = set()
    first_blocks = [s.noise_block for s in loop.sensor.sensors]
    for k in range(6000):
        t = k * loop.dt
        P = x_c + 0.3 * np.sin(0.002 * k + np.arange(3 * m).reshape(m, 3)) + 0.01 * rng.normal(size=(m, 3))
        V = rng.normal(size=(m, 3))
        loop._P[:] = P
        best = loop.sample(t, loop._P, V, a_meas, a_fl)
        ref = other.sample_markers(t, P, V, b_meas, b_fl)
        assert best == ref
        np.testing.assert_array_equal(a_fl, b_fl)
        np.testing.assert_array_equal(a_meas, b_meas)
        np.testing.assert_array_equal(loop.sensor.why, other.why)
        np.testing.assert_array_equal(loop.sensor.taken, other.taken)
        kinds.update(int(w) for w in other.why)
        kinds.update(int(f) + 10 for f in b_fl)
    assert {0, 1, 2} <= kinds and {10, 12} <= kinds  # measured, out of view, dropped; none, new (1 kHz: no held)
    assert all(s.noise_block is not b for s, b in zip(loop.sensor.sensors, first_blocks))  # new blocks were drawn


def test_switching_to_the_reference_takes_effect_at_the_next_step():
    s = _controller()
    c = s.controller
    q, qd = s.q0.copy(), np.zeros(s.known.nv)
    meas = np.concatenate([np.asarray(s.trajectory.centre, float), np.zeros(6)])
    seen = np.ones(3, dtype=np.int64)
    c.step_markers(0.0, q, qd, meas, seen)
    assert c._kernel is not None  # the compiled law ran
    c.reference = True
    c.step_markers(0.001, q, qd, meas, seen)
    assert c._kernel is None and not c.uses_kernel()  # the reference ran
    c.reference = False
    c.step_markers(0.002, q, qd, meas, seen)
    assert c._kernel is not None


def test_a_pickled_controller_steps_as_the_original():
    import pickle

    s = _controller()
    c = s.controller
    q, qd = s.q0.copy(), np.zeros(s.known.nv)
    meas = np.concatenate([np.asarray(s.trajectory.centre, float), np.zeros(6)])
    seen = np.ones(3, dtype=np.int64)
    c.step_markers(0.0, q, qd, meas, seen)
    d = pickle.loads(pickle.dumps(c))
    a = c.step_markers(0.001, q, qd, meas, seen).copy()
    b = d.step_markers(0.001, q, qd, meas, seen).copy()
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(c.records, d.records)
    assert np.shares_memory(d._v["theta_k"], d._S)  # the views are views of the unpickled state


def test_the_null_space_posture_term_is_the_references():
    """Issue #18 item 4 on the compiled law: the Panda with 3 markers (2m = 6 < 7), joint 7 started near its limit
    and the posture term on; the kernel's log equals the reference's to round-off, and the term acts (q̂˙_r differs
    from the run with the term off)."""
    from rfc.setup import build
    from rfc.simulation import simulate

    logs = {}
    for name, k, reference in (("fast", 1.0, False), ("ref", 1.0, True), ("off", 0.0, False)):
        cfg = load(EXAMPLE.with_name("panda_markers.toml"))
        cfg["controller"]["null_space_gain"] = k
        cfg["start"]["q"] = [0.0, -0.457, 0.0, -2.201, 0.0, 1.051, 2.6]
        s = build(cfg)
        s.controller.reference = reference
        assert s.controller.uses_kernel() is (not reference)
        logs[name] = simulate(s, 4.0).log
    fast, ref = logs["fast"], logs["ref"]
    for key in ("q", "qr_d", "tau_cmd", "x", "theta_k", "theta_z", "theta_d"):
        a, b = fast[key], ref[key]
        ok = ~np.isnan(b)
        np.testing.assert_allclose(a[ok], b[ok], rtol=1e-9, atol=1e-9 * np.max(np.abs(b[ok]), initial=0.0),
                                   err_msg=key)
    assert np.abs(fast["qr_d"] - logs["off"]["qr_d"]).max() > 1e-3
