"""A pixel camera in config (issue #15, item 3): ``camera.*.kind = "pinhole"`` with pixel intrinsics,
validated key by key; the intrinsics reach :class:`rfc.camera.PinholeCamera` (a point projected by rfc
and by K [R | t] written out here); the image unit "px" in the summary, the outcome sentence and the
CLI's text; a short pixel run tracks with an RMS, relative to the half-width, like the PSD run's."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest

from rfc import cli
from rfc.camera import PinholeCamera
from rfc.config import load, validate
from rfc.errors import ConfigError
from rfc.experiments import paper_config, simulate, with_changes
from rfc.outcome import TRACKED_RMS
from rfc.setup import make_camera

PIXEL_TOML = Path(__file__).resolve().parent.parent / "rfc" / "experiments" / "pixel_camera.toml"
IN_VIEW = [-0.6, 1.8]  # rad: the tip on the sensor at t = 0 (tests/test_outcome.py), for both cameras
FAST = {"start": {"q": IN_VIEW}, "cartesian": {"fade_s": 0.1}, "trajectory": {"omega": 2.0}}


def _raw() -> dict:
    """pixel_camera.toml as parsed TOML (before validation), with its URDF path made absolute."""
    import tomllib

    data = tomllib.loads(PIXEL_TOML.read_text())
    data["robot"]["urdf"] = str(Path(__file__).resolve().parent.parent / "urdf" / data["robot"]["urdf"])
    return data


def _refused(data: dict) -> ConfigError:
    with pytest.raises(ConfigError) as exc:
        validate(data)
    return exc.value


# ------------------------------------------------------------------------------------ validation
@pytest.mark.parametrize("which, key, value, words", [
    ("true", "fx", -5.0, "a finite number > 0"),
    ("nominal", "fy", 0.0, "a finite number > 0"),
    ("true", "cx", 700.0, "0 < cx < camera.true.intrinsics.width = 640"),
    ("nominal", "cy", -1.0, "0 < cy < camera.nominal.intrinsics.height = 480"),
    ("true", "width", 2e6, "(0, 1e+06] px"),
    ("true", "skew", 5000.0, "max(fx, fy)"),
    ("true", "fx", "wide", "a number"),
])
def test_a_bad_intrinsic_names_its_key_value_and_range(which, key, value, words):
    data = _raw()
    data["camera"][which]["intrinsics"][key] = value
    e = _refused(data)
    assert e.key == f"camera.{which}.intrinsics.{key}" and e.value == value
    assert words in e.allowed, e.allowed


def test_pinhole_needs_its_intrinsics_and_psd_refuses_them():
    data = _raw()
    del data["camera"]["nominal"]["intrinsics"]["cx"]
    e = _refused(data)
    assert e.key == "camera.nominal.intrinsics.cx" and e.value is None and "needs fx, fy, cx, cy" in e.allowed
    data = _raw()
    data["camera"]["nominal"]["kind"] = "psd"  # a PSD with pixel intrinsics written under it
    e = _refused(data)
    assert e.key == "camera.nominal.intrinsics.fx" and 'kind = "psd"' in e.allowed
    data = _raw()
    data["camera"]["true"]["kind"] = "psd"
    del data["camera"]["true"]["intrinsics"]
    e = _refused(data)
    assert e.key == "camera.true.kind" and e.value == "psd" and "one image unit" in e.allowed
    data = _raw()
    data["camera"]["true"]["kind"] = "fisheye"
    e = _refused(data)
    assert e.key == "camera.true.kind" and "'pinhole'" in e.allowed


def test_the_image_size_is_known():
    data = _raw()
    data["camera"]["true"]["intrinsics"]["width"] = 800
    e = _refused(data)
    assert e.key == "camera.true.intrinsics.width" and e.value == 800 and "640" in e.allowed


def test_the_default_prediction_noise_follows_the_image_scale():
    cfg = validate(_raw())
    assert cfg["controller"]["prediction_noise"] == pytest.approx(0.0058 * 320.0 / 5.0, rel=1e-12)
    assert paper_config()["controller"]["prediction_noise"] == 0.0058  # the PSD's, exactly as before
    data = _raw()
    data.setdefault("controller", {})["prediction_noise"] = 0.5  # written: kept as written
    assert validate(data)["controller"]["prediction_noise"] == 0.5


# ------------------------------------------------------------------------ the intrinsics reach the camera
@pytest.mark.parametrize("focal_scale, skew", [(1.0, 0.0), (1.1, 3.0)])
def test_the_config_intrinsics_reach_the_pinhole_camera(focal_scale, skew):
    """An untilted pixel camera H above the plane z = h looking straight down: its axes are x_c = +x,
    y_c = −y, z_c = −z (rfc.camera's convention), so K [R | t] is written out here by hand."""
    table = copy.deepcopy(validate(_raw())["camera"]["nominal"])
    table.update(tilt_deg=0.0, roll_deg=0.0, focal_scale=focal_scale)
    table["intrinsics"]["skew"] = skew
    h = 0.4
    cam = make_camera(table, h, "camera.nominal")
    k = table["intrinsics"]
    K = np.array([[focal_scale * k["fx"], skew, k["cx"]], [0.0, focal_scale * k["fy"], k["cy"]], [0.0, 0.0, 1.0]])
    R = np.diag([1.0, -1.0, -1.0])
    centre = np.array([table["target"][0], table["target"][1], h + table["height"]])
    Rt = np.hstack([R, (-R @ centre)[:, None]])
    assert cam.unit == "px" and cam.sensor == (0.0, 640.0, 0.0, 480.0)
    assert cam.half_width == 320.0 and cam.image_scale == 64.0
    for p in ([0.40, 0.30, 0.40], [0.25, 0.45, 0.40], [0.33, 0.38, 0.55]):
        ph = K @ Rt @ np.r_[p, 1.0]
        x, Z = cam.project(p)
        assert Z == pytest.approx(ph[2], abs=1e-12)
        assert x == pytest.approx(ph[:2] / ph[2], abs=1e-9)
    # the optical axis's target images at the principal point
    x, _ = cam.project([table["target"][0], table["target"][1], h])
    assert x == pytest.approx([k["cx"], k["cy"]], abs=1e-9)


def test_the_built_setup_holds_the_pixel_cameras():
    from rfc.setup import build

    cfg = validate(_raw())
    s = build(cfg)
    assert s.camera.unit == s.camera_nominal.unit == "px"
    assert s.camera.K[0, 0] == 1200.0 and s.camera_nominal.K[0, 0] == 1320.0
    assert s.camera_nominal.principal_point == (352.0, 264.0)
    # the design filled the regions in px, from the nominal camera's sensor: 96 % of the room to its edge
    room = np.array([min(640 - 470.0, 470.0), min(480 - 315.0, 315.0)])
    assert s.regions.a == pytest.approx(0.96 * room)


def test_a_psd_camera_is_unchanged():
    cam = make_camera(paper_config()["camera"]["true"], 0.4, "camera.true")
    ref = PinholeCamera.psd([0.30, 0.42, 0.4], 1.1, 6.6, [1.0, 0.0, 0.0])
    assert cam == ref and cam.unit == "V" and cam.image_scale == 1.0


# ------------------------------------------------------------------------------------ a pixel run
@pytest.fixture(scope="module")
def fast_runs():
    """The fast circle (period π s) from in view, 7 s, with the PSD (paper.toml) and the pixel camera."""
    _, s_v = simulate(with_changes(paper_config(), FAST), duration=7.0)
    res_p, s_p = simulate(with_changes(validate(_raw()), FAST), duration=7.0)
    return s_v, res_p, s_p


def test_the_summary_and_the_sentences_say_px(fast_runs):
    s_v, res_p, s_p = fast_runs
    assert s_v["unit"] == "V" and s_v["tracked_rms"] == TRACKED_RMS
    assert s_p["unit"] == "px" and s_p["image_half_width"] == 320.0
    assert s_p["tracked_rms"] == pytest.approx(TRACKED_RMS * 64.0)
    assert s_p["outcome"] == "tracked", s_p["outcome_reason"]
    assert " px over the last period (≤ 0.64 px)" in s_p["outcome_reason"] and " V" not in s_p["outcome_reason"]
    text = cli.summary_text(s_p)
    assert "over the last period " + f"{s_p['rms_error_last_period']:.3g} px" in text
    # the logged image error is in px: the summary's RMS is the log's
    t, err = res_p.log["t"], np.linalg.norm(res_p.log["x"] - res_p.log["x_d"], axis=1)
    last = t >= t[-1] - math.pi  # the period 2π / ω of the fast circle
    assert s_p["rms_error_last_period"] == pytest.approx(float(np.sqrt(np.mean(err[last] ** 2))), rel=1e-3)


def test_a_short_pixel_run_tracks_like_the_psd_run(fast_runs):
    """Both enter (start in view) and track; their RMS over the last period, each over its own half-width,
    agree within a factor of 3 (the pixel camera's nominal intrinsics are 10 % off, the PSD's focal scale)."""
    s_v, _, s_p = fast_runs
    assert s_v["outcome"] == "tracked" and s_p["outcome"] == "tracked"
    assert s_p["entered_view_s"] is not None and s_p["entered_view_s"] < 1.0
    rel_v = s_v["rms_error_last_period"] / 5.0
    rel_p = s_p["rms_error_last_period"] / 320.0
    assert rel_p < 0.002 and 1.0 / 3.0 < rel_p / rel_v < 3.0, (rel_v, rel_p)


def test_a_pixel_run_from_outside_enters_the_view():
    """pixel_camera.toml's own start (0.106 m outside the view): the tip enters within 2 s, the reason in px."""
    _, s = simulate(load(PIXEL_TOML), duration=2.0)
    assert s["start_outside_view"] is True and s["start_distance_outside_fov_m"] > 0.05
    assert s["entered_view_s"] is not None and s["entered_view_s"] < 2.0
    assert s["outcome"] == "too_short" and " px " in s["outcome_reason"]


# ------------------------------------------------------------------- the scaled form in another unit
def test_the_depth_row_floor_follows_the_image_scale():
    """θ_k of a camera whose image rows are 64 times the PSD's (the same geometry in px, the origin kept):
    the image rows' magnitudes are 64 times the PSD's and the depth row's the same, as the units say;
    the PSD's own magnitudes are nominal_magnitudes' exactly."""
    from rfc.adaptation import kinematic_magnitudes, nominal_magnitudes
    from rfc.regressors import theta_k_full

    cam = PinholeCamera.psd([0.33, 0.38, 0.4], 1.3, 0.0, focal_scale=1.1)
    Pi = cam.projection_matrix.copy()
    Pi_px = Pi.copy()
    Pi_px[:2] *= 64.0
    p = np.array([0.07, 0.0, 0.0])
    th, th_px = theta_k_full(Pi, p), theta_k_full(Pi_px, p)
    depth = np.arange(36) >= 24  # θ_k index 12 i + 4 j + k, i = 2: the depth row π₃
    s = kinematic_magnitudes(th, depth, 1.0)
    assert np.array_equal(s, nominal_magnitudes(th))
    s_px = kinematic_magnitudes(th_px, depth, 64.0)
    assert s_px[~depth] == pytest.approx(64.0 * s[~depth], rel=1e-12)
    assert s_px[depth] == pytest.approx(s[depth], rel=1e-12)
    # without the image scale the depth row's floor would be 64 times the PSD's
    assert nominal_magnitudes(th_px)[depth].max() == pytest.approx(64.0 * s[depth].max(), rel=1e-12)


def test_the_comparison_table_names_the_summaries_unit():
    from rfc.experiments import comparison_table

    row = {"description": "one variant", "rms_error_last_period": 0.0571}
    assert "RMS error, last period (px) | 0.0571 |" in comparison_table({"a": {**row, "unit": "px"}})
    assert "RMS error, last period (V) | 0.0571 |" in comparison_table({"a": row})  # a summary before units: V
