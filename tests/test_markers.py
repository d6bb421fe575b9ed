"""Issue #18: m feature points (markers) on the tool: config, sensor, the stacked regressors and law, the oracle."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rfc.config import load, validate
from rfc.errors import ConfigError

EXAMPLE = Path(__file__).resolve().parent.parent / "rfc" / "experiments" / "ur5_markers.toml"


def _raw(tool):
    import tomllib

    raw = tomllib.loads(EXAMPLE.read_text())
    raw["tool"] = tool
    return raw


def test_marker_keys_must_agree():
    tip, nom = [0.01, 0.0, 0.1], [0.0, 0.0, 0.07]
    base = {"true_offset": tip, "nominal_offset": nom}
    with pytest.raises(ConfigError, match="tool.nominal_markers"):
        validate(_raw(dict(base, true_markers=[tip, [0.05, 0, 0]], nominal_markers=[nom])))
    with pytest.raises(ConfigError, match="tool.true_markers.*marker 1 the tool tip"):
        validate(_raw(dict(base, true_markers=[[0.0, 0.0, 0.1], [0.05, 0, 0]], nominal_markers=[nom, [0.05, 0, 0]])))
    with pytest.raises(ConfigError, match="tool.nominal_markers"):
        validate(_raw(dict(base, true_markers=[tip, [0.05, 0, 0]])))
    with pytest.raises(ConfigError, match="rows of 3 finite numbers"):
        validate(_raw(dict(base, true_markers=[tip, [0.05, 0]], nominal_markers=[nom, [0.05, 0, 0]])))
    cfg = validate(_raw(dict(base, true_markers=[tip, [0.05, 0, 0]], nominal_markers=[nom, [0.05, 0, 0]])))
    assert len(cfg["tool"]["true_markers"]) == 2
    assert validate(_raw(base))["tool"]["true_markers"] == []  # absent: m = 1, the tip


@pytest.fixture(scope="module")
def ur5():
    from rfc.setup import known_arm

    return known_arm(load(EXAMPLE))


def test_stacked_regressor_is_the_camera(ur5):
    """Y_k θ_k = Z_a ẋ_a = Ĵ q̇ and Ẑ_a = Z_a for the true camera and markers, against the camera's own projection."""
    from rfc.camera import PinholeCamera
    from rfc.markers import MarkerRegressors

    cam = PinholeCamera.looking_at(np.array([0.3, 0.1, 1.2]), np.array([0.3, 0.15, 0.0]), alpha_u=2.0, sensor=(-5, 5, -5, 5))
    P = np.array([[0.01, 0.0, 0.1], [0.05, 0.01, 0.02], [-0.01, 0.05, 0.04]])
    kin = MarkerRegressors(ur5, 3, image_range=(-1.0, 1.0), samples=60, seed=1)
    assert kin.n_k <= 9 + 27 * 3 and kin.n_z <= 4 + 9 * 3
    thk, thz = kin.parameters(cam.projection_matrix, P)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = ur5.random_state(rng)[0]
        qd = rng.normal(size=ur5.nv)
        r, R, Jr, Jw = ur5.kinematics(q)
        x, xd, Z = [], [], []
        for p in P:
            pt = r + R @ p
            xa, Za = cam.project(pt)
            x.append(xa)
            Z.append(Za)
            xd.append(cam.image_velocity(pt, Jr @ qd + np.cross(Jw @ qd, R @ p)))
        x, xd, Z = np.concatenate(x), np.concatenate(xd), np.array(Z)
        np.testing.assert_allclose(kin.Y_k(x, q, qd) @ thk, np.repeat(Z, 2) * xd, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(kin.J_hat(x, q, thk) @ qd, np.repeat(Z, 2) * xd, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(kin.Z_hat(q, thz), Z, rtol=1e-12)


def test_marker_sensor_marker_one_is_the_point_sensor():
    """Marker 1's samples are the one-point sensor's (noise stream included); a dropped frame drops every marker."""
    from rfc.camera import PinholeCamera
    from rfc.sensor import CameraSensor, MarkerSensor

    cam = PinholeCamera.looking_at(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.0]), alpha_u=2.0, sensor=(-5, 5, -5, 5))
    kw = dict(rate_hz=100.0, noise_std=0.01, seed=4, dropout_p=0.3, dropout_burst_s=0.05)
    one, many = CameraSensor(cam, **kw), MarkerSensor(cam, 3, **kw)
    P = np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0], [0.0, 0.02, 0.0]])
    V = np.zeros((3, 3))
    out1, outm, flags = np.zeros(4), np.zeros(12), np.zeros(3, dtype=np.int64)
    dropped = 0
    for k in range(300):
        t = k * 1e-3 * 3
        c1 = one.sample_into(t, P[0], V[0], out1)
        many.sample_markers(t, P, V, outm, flags)
        assert flags[0] == c1
        np.testing.assert_array_equal(outm[[0, 1, 6, 7]], out1)
        if c1 == 0:
            dropped += 1
            assert not flags.any()  # the same schedule: all markers lost together
        else:
            assert flags.all()
    assert dropped > 0
    n1 = outm[0:2] - cam.project(P[0])[0]
    n2 = outm[2:4] - cam.project(P[1])[0]
    assert np.all(n1 != 0.0) and not np.allclose(n1, n2)  # each marker its own noise stream


@pytest.fixture(scope="module")
def short_setup():
    from rfc.setup import build

    cfg = load(EXAMPLE)
    cfg["sim"]["duration"] = 5.0  # the image term acts from about 2.7 s
    return build(cfg)


def _residual(setup):
    from rfc import monitor
    from rfc.simulation import simulate

    res = simulate(setup)
    eb = monitor.energy_balance(res)
    eb["image_step_residual"] = monitor.image_step_residual(res, 90.0, eb)
    return eb, res


def test_markers_run_balances_energy(short_setup):
    s = short_setup
    assert s.markers == 3 and s.trajectory.width == 6
    eb, res = _residual(s)
    log = res.log
    assert log["x"].shape == (len(log["t"]), 6) and log["x_d"].shape == log["x"].shape
    assert log["seen_markers"].shape == (len(log["t"]), 3) and log["r_markers"].shape == (len(log["t"]), 9)
    assert log["seen_used"].any(axis=0).all()  # every marker entered the view
    assert not log["seen_used"][0].any()  # from outside the view
    from rfc.results import summarize

    summary = summarize(res)  # a named outcome, the tip's one-point keys, the per-feature ones
    assert summary["markers"] == 3 and summary["outcome"] in ("tracked", "too_short", "stalled", "never_entered")
    # the per-feature keys use rms_error_last_period's window (rfc.features.last_period_window, the tip's seen)
    per = summary["rms_error_last_period_per_feature"]
    assert "orientation_error_deg_last_period" in summary
    assert (per is None) == (summary["rms_error_last_period"] is None)
    if per is not None:  # marker 1 is the tip: the one-point key
        assert per[0] == pytest.approx(summary["rms_error_last_period"])
    assert abs(eb["energy_residual"]) < 0.02, eb["energy_residual"]
    assert eb["image_step_residual"] < 0.1, eb["image_step_residual"]  # 0.036 measured


@pytest.mark.parametrize("mutation", ["swapped", "dropped"])
def test_oracle_catches_wrong_stacking(short_setup, monkeypatch, mutation):
    """Mutations of the stacked law: features 1 and 2 swapped in Ĵ, and feature 2 dropped from Δε_x (only where the
    law uses it: the potential still counts it) leave a residual the oracle sees."""
    from rfc.markers import MarkerController, MarkerRegressors

    if mutation == "swapped":
        orig = MarkerRegressors.jacobian_rows

        def rows(self, thk, x, Gam, a):
            return orig(self, thk, x, Gam, {0: 1, 1: 0}.get(a, a))  # feature 1's rows are feature 2's

        monkeypatch.setattr(MarkerRegressors, "jacobian_rows", rows)
    else:
        orig = MarkerController.feature_error

        def fe(self, a, xa, xda):
            out = orig(self, a, xa, xda)
            return 0.0 * out if a == 1 else out

        monkeypatch.setattr(MarkerController, "feature_error", fe)
    eb, _ = _residual(short_setup)
    assert eb["image_step_residual"] > 0.3, eb["image_step_residual"]  # 0.80 (swapped), 4.2 (dropped) measured


def test_markers_refuse_what_they_do_not_support():
    from rfc.setup import build

    cfg = load(EXAMPLE)
    cfg["controller"]["reference"] = "paper"
    with pytest.raises(ConfigError, match="controller.reference"):
        build(cfg)
    cfg = load(EXAMPLE)
    cfg["sim"]["loop"] = "compiled"
    with pytest.raises(ConfigError, match="sim.loop"):
        build(cfg)
    cfg = load(EXAMPLE)
    cfg["tool"]["true_markers"] = cfg["tool"]["true_markers"] + [[0.02, 0.02, 0.0]]
    cfg["tool"]["nominal_markers"] = cfg["tool"]["nominal_markers"] + [[0.02, 0.02, 0.0]]
    if cfg["trajectory"]["kind"] == "points":  # kind = "pattern" takes the 4 nominal markers' image by itself
        cfg["trajectory"]["points"] = cfg["trajectory"]["points"] + [[3.0, 1.5]]
    with pytest.raises(ConfigError, match="tool.true_markers.*2m <= n"):
        build(cfg)


def test_one_marker_is_the_point_law():
    """tool.true_markers of one row (the tip) is m = 1: today's controller, not the stacked one."""
    from rfc.controller import RegionalController
    from rfc.setup import build

    cfg = load(Path(__file__).resolve().parent.parent / "rfc" / "experiments" / "ur5.toml")
    cfg["tool"]["true_markers"] = [cfg["tool"]["true_offset"]]
    cfg["tool"]["nominal_markers"] = [cfg["tool"]["nominal_offset"]]
    s = build(cfg)
    assert s.markers == 1 and type(s.controller) is RegionalController
