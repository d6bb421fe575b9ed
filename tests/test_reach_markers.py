"""Issue #18 item 3: the pattern's reach over the declared marker bounds (rfc.reach), the pre-flight line
"reach (pattern)", and that the marker bounds never move robot.plane_height (it carries the cameras).
Every case is rfc/experiments/ur5_markers.toml with some keys changed."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from rfc import design, preflight, reach
from rfc.config import load
from rfc.errors import ConfigError
from rfc.experiments import shipped, with_changes
from rfc.setup import _design_proxy, known_arm, make_camera, nominal_pattern, trajectory_of
from rfc.sweep import JointDraw, about_nominal

# the camera bounds of rfc/experiments/ur5_markers_robustness.toml's [overrides]
CAMERA_BOUNDS = {"camera_tilt_deg": [0.0, 12.0], "camera_roll_deg": [-20.0, 20.0], "camera_height_m": [1.02, 1.38],
                 "camera_focal_scale": [0.935, 1.265], "camera_target_x_m": [0.22, 0.28],
                 "camera_target_y_m": [0.12, 0.18]}
MARKER_BOUNDS = {"marker_scale": [0.7, 1.3], "marker_rotate_deg": [-20.0, 20.0]}


@pytest.fixture(scope="module")
def base():
    return load(shipped("ur5_markers"))


def _with(cfg, **unc):
    return with_changes(cfg, {"uncertainty": unc})


def _find(rep, check):
    (f,) = [f for f in rep.findings if f.check == check]
    return f


def test_marker_bounds_are_checked_by_name(base):
    for key, bad in (("marker_scale", [1.3, 0.7]), ("marker_scale", [0.0, 1.0]), ("marker_scale", [0.7]),
                     ("marker_rotate_deg", [-200.0, 0.0]), ("marker_rotate_deg", [10.0, -10.0])):
        with pytest.raises(ConfigError) as e:
            _with(base, **{key: bad})
        assert e.value.key == f"uncertainty.{key}" and "low <= high" in str(e.value)
    one = copy.deepcopy(base)
    one["tool"]["true_markers"], one["tool"]["nominal_markers"] = [], []
    one["trajectory"] = {"kind": "setpoint", "centre": [0.3, -0.3]}
    with pytest.raises(ConfigError) as e:
        _with(one, marker_scale=[0.9, 1.1])
    assert e.value.key == "uncertainty.marker_scale" and "m > 1" in str(e.value)
    assert _with(base, marker_scale=[0.9, 1.1])["uncertainty"]["marker_scale"] == [0.9, 1.1]


def test_marker_hypotheses_follow_the_sweeps_model(base):
    """The hypotheses are rfc.sweep.about_nominal's markers (with the nominal tip as marker 1) for their factors."""
    P = np.asarray(base["tool"]["nominal_markers"], float)
    assert len(reach.marker_hypotheses(P, {})) == 1 and np.array_equal(reach.marker_hypotheses(P, {})[0], P)
    hyps = reach.marker_hypotheses(P, MARKER_BOUNDS)
    assert len(hyps) == 1 + 4 + reach.SEEDED_DRAWS
    assert np.allclose(hyps[0], P, atol=1e-15)  # the middle of [0.7, 1.3] x [-20, 20]: the nominal markers
    for H, (s, a) in zip(hyps[1:5], ((0.7, -20.0), (0.7, 20.0), (1.3, -20.0), (1.3, 20.0))):
        want = about_nominal(P, P[0], JointDraw(((s, s, s),) * (len(P) - 1), a))
        assert np.allclose(H, want, atol=1e-15)
    for H in hyps[5:]:  # seeded draws inside the box: the distances from the tip within the scaled range
        for p, h in zip(P[1:], H[1:]):
            d0, d = np.linalg.norm(p - P[0]), np.linalg.norm(h - P[0])
            assert 0.7 * d0 - 1e-12 <= d <= 1.3 * d0 + 1e-12
    assert all(np.array_equal(H[0], P[0]) for H in hyps)


def test_the_pose_images_the_markers_at_the_set_point(base):
    """pattern_pose's q, projected by the camera object itself, puts every marker of a hypothesis at x_d."""
    known = known_arm(base)
    cfg, _ = design.resolve(base, known, make_camera, _design_proxy(trajectory_of(base, known)))
    x_d = nominal_pattern(base, known)
    h = cfg["robot"]["plane_height"]
    cam = make_camera(dict(cfg["camera"]["nominal"], height=1.3, roll_deg=8.0), h, "camera.nominal")
    P = reach.markers_of(base["tool"]["nominal_markers"], 1.1, 10.0)
    q_ref = design.reference_q(known, dict(cfg["start"], q="auto"))
    q_c = design.flange_configuration(known, np.asarray(cfg["cartesian"]["centre"], float), q_ref, [1.0, 1.0, 1.0])
    r, R, _, _ = known.kinematics(q_c)
    x0, _ = cam.project_each(r + P @ R.T)
    assert np.max(np.abs(np.asarray(x0).reshape(-1, 2) - x_d)) > 0.1  # not there at the design's pose
    q, res = reach.pattern_pose(known, P, cam, x_d, q_c)
    r, R, _, _ = known.kinematics(q)
    x, Z = cam.project_each(r + P @ R.T)
    err = np.linalg.norm(np.asarray(x).reshape(-1, 2) - x_d, axis=1)
    assert np.all(np.asarray(Z) > 0) and np.max(err) <= reach.REACH_TOL and res == pytest.approx(np.max(err), abs=1e-12)
    assert np.all(q >= known.lower) and np.all(q <= known.upper)


def test_the_preflight_line_passes_for_ur5_markers(base):
    f = _find(preflight.check(base), "reach (pattern)")
    assert f.level == "ok" and "15 × 1" in f.message and "no marker bounds declared" in f.message


def test_the_preflight_line_fails_for_an_unreachable_pattern(base):
    """Markers declared at 30-40 % of their nominal offsets: the pattern's image then needs the tool far closer to
    the camera than the arm reaches. The height is given (the ready one) so the design's rule does not move it."""
    known = known_arm(base)
    h = design._resolve(base, known, make_camera, _design_proxy(trajectory_of(base, known)))[0]["robot"]["plane_height"]
    small = with_changes(_with(base, marker_scale=[0.3, 0.4]), {"robot": {"plane_height": h}})
    f = _find(preflight.check(small), "reach (pattern)")
    n = 15 * (1 + 2 + reach.SEEDED_DRAWS)  # no rotation bound: the middle, the scale's two ends, the draws
    assert f.level == "warning" and f"{n} of {n} camera × marker hypotheses" in f.message
    high = with_changes(base, {"robot": {"plane_height": h}, "uncertainty": {"camera_height_m": [3.0, 3.2]}})
    f = _find(preflight.check(high), "reach (pattern)")
    assert f.level == "warning" and "camera hypothesis" in f.message


def test_marker_bounds_leave_the_height_the_ready_one(base):
    """The design does not move robot.plane_height for declared marker bounds (it would move the cameras, the true one
    included: test below): with and without them, the nominal tip's height at the reference posture, and nothing
    designed differs; changing every tool.true_* and camera.true.* key moves neither the design nor the pattern."""
    known = known_arm(base)
    rcfg, d = design.resolve(base, known, make_camera, _design_proxy(trajectory_of(base, known)))
    q_ref = design.reference_q(known, rcfg["start"] | {"q": "auto"})
    assert d["robot.plane_height"] == design.plane_height(known, np.asarray(base["tool"]["nominal_offset"]), q_ref)
    cfg = _with(base, **MARKER_BOUNDS)
    _, d2 = design.resolve(cfg, known, make_camera, _design_proxy(trajectory_of(cfg, known)))
    assert d2["robot.plane_height"] == d["robot.plane_height"]
    other = copy.deepcopy(cfg)
    other["tool"].update(true_offset=[0.02, 0.01, 0.12], true_mass=0.5,
                         true_markers=[[0.02, 0.01, 0.12], [0.06, -0.04, -0.03], [0.12, 0.05, 0.03]])
    other["camera"]["true"].update(target=[0.2, 0.2], height=1.3, tilt_deg=9.0, tilt_axis=[0.0, 1.0, 0.0],
                                   focal_scale=0.95, roll_deg=15.0)
    _, d3 = design.resolve(other, known, make_camera, _design_proxy(trajectory_of(other, known)))
    assert d3 == d2 and np.array_equal(nominal_pattern(cfg, known), nominal_pattern(other, known))
    from rfc import preflight  # the pre-flight line reads no truth either: the same message for both

    f1, f2 = (_find(preflight.check(c), "reach (pattern)") for c in (cfg, other))
    assert (f1.level, f1.message) == (f2.level, f2.message)


def test_the_plane_height_carries_the_cameras(base):
    """docs/quirks.md: camera.*.height is above the motion plane, so robot.plane_height moves the camera too."""
    cam_table = dict(base["camera"]["nominal"], tilt_deg=0.0)
    for h in (0.44, 0.516):
        cam = make_camera(cam_table, h, "camera.nominal")
        assert cam.position == pytest.approx([cam_table["target"][0], cam_table["target"][1], h + cam_table["height"]])


def test_a_moving_pattern_is_checked_along_its_path():
    cfg = load(shipped("ur5_markers_moving"))
    known = known_arm(cfg)
    xds = reach.path_points(trajectory_of(cfg, known), 3)
    assert xds.shape == (reach.PATH_POINTS, 3, 2) and np.ptp(xds[:, 0, 0]) > 0.1  # marker 1 on its circle
    f = _find(preflight.check(cfg), "reach (pattern)")
    assert f.level == "ok" and "all 15" in f.message
