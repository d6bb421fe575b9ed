"""Tests of rfc.camera: pinhole projection, FOV, PSD preset, sampling and noise."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from rfc.camera import (
    PSD_SENSOR_V,
    CameraSensor,
    Measurement,
    PinholeCamera,
)
from rfc.errors import ConfigError

UP = np.array([0.0, 0.0, 1.0])
SENSOR = (-4.0, 6.0, -3.0, 5.0)  # deliberately asymmetric


def down_camera(height=2.0, alpha_u=30.0, alpha_v=40.0, u0=0.5, v0=-0.25, skew=0.0, sensor=SENSOR):
    """A camera ``height`` above the origin looking straight down (u = +x, v = −y)."""
    return PinholeCamera.looking_at(
        (0.0, 0.0, height), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0),
        alpha_u=alpha_u, alpha_v=alpha_v, u0=u0, v0=v0, skew=skew, sensor=sensor,
    )


def world_point_down(cam_h, u, v, Z, alpha_u=30.0, alpha_v=40.0, u0=0.5, v0=-0.25):
    """By hand: the world point of image (u, v) at depth Z for :func:`down_camera` (no skew)."""
    xn, yn = (u - u0) / alpha_u, (v - v0) / alpha_v
    # camera axes in the world: x_c = +x, y_c = −y, z_c = −z; centre (0, 0, cam_h)
    return np.array([Z * xn, -Z * yn, cam_h - Z])


finite = dict(allow_nan=False, allow_infinity=False)
coord = st.floats(-2.0, 2.0, **finite)
vec3 = st.tuples(coord, coord, coord).map(np.array)


@st.composite
def cameras(draw):
    pos = draw(vec3) + np.array([0.0, 0.0, 3.0])
    target = draw(vec3)
    up = draw(vec3)
    d = target - pos
    assume(np.linalg.norm(d) > 0.5)
    assume(np.linalg.norm(np.cross(d / np.linalg.norm(d), up)) > 0.2)
    return PinholeCamera.looking_at(
        pos, target, up,
        alpha_u=draw(st.floats(0.5, 2000.0)),
        alpha_v=draw(st.floats(0.5, 2000.0)),
        u0=draw(st.floats(-100.0, 100.0)),
        v0=draw(st.floats(-100.0, 100.0)),
        skew=draw(st.floats(-5.0, 5.0)),
        sensor=(-1e4, 1e4, -1e4, 1e4),
    )


# --------------------------------------------------------------------------- projection


def test_project_down_camera_by_hand_and_axis_convention():
    cam = down_camera(height=2.0)
    p = np.array([0.1, 0.3, 0.5])
    # camera frame by hand: x_c = +x, y_c = −y, z_c = −z, centre (0, 0, 2)
    rc = np.array([0.1, -0.3, 1.5])
    x, Z = cam.project(p)
    assert Z == pytest.approx(1.5, abs=1e-14)
    assert x == pytest.approx([30.0 * 0.1 / 1.5 + 0.5, 40.0 * rc[1] / 1.5 - 0.25], abs=1e-12)
    # documented convention: u grows with world +x, v grows with world −y
    assert cam.project(p + [0.01, 0, 0])[0][0] > x[0]
    assert cam.project(p + [0, 0.01, 0])[0][1] < x[1]
    np.testing.assert_allclose(cam.position, [0, 0, 2], atol=1e-15)
    np.testing.assert_allclose(cam.optical_axis, [0, 0, -1], atol=1e-15)


@given(cameras(), vec3)
def test_project_matches_independent_construction(cam, p):
    rc = cam.R_cw @ p + cam.t_cw  # world → camera by hand
    assume(rc[2] > 1e-3)
    xn, yn = rc[0] / rc[2], rc[1] / rc[2]
    u0, v0 = cam.principal_point
    expected = [cam.alpha_u * xn + cam.skew * yn + u0, cam.alpha_v * yn + v0]
    x, Z = cam.project(p)
    assert Z == pytest.approx(rc[2], rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(x, expected, rtol=1e-9, atol=1e-9 * (1 + np.max(np.abs(expected))))
    # and Π r̄ reproduces it
    h = cam.projection_matrix @ np.append(p, 1.0)
    np.testing.assert_allclose(h[:2] / h[2], x, rtol=1e-9, atol=1e-9 * (1 + np.max(np.abs(x))))
    # tuple input gives the same
    x2, Z2 = cam.project(tuple(p))
    np.testing.assert_array_equal(x, x2)
    assert Z2 == Z


@given(cameras(), vec3)
def test_depth_is_distance_along_optical_axis(cam, p):
    _, Z = cam.project(p)
    assert Z == pytest.approx(float((p - cam.position) @ cam.optical_axis), abs=1e-10)
    assert np.linalg.norm(cam.optical_axis) == pytest.approx(1.0, abs=1e-12)
    pi3 = cam.projection_matrix[2]
    assert Z == pytest.approx(float(pi3 @ np.append(p, 1.0)), abs=1e-12)


def test_project_points_matches_project():
    cam = PinholeCamera.psd((0.3, 0.1, 0.0), 1.1, 6.6)
    pts = np.random.default_rng(1).uniform(-0.5, 0.5, (20, 3))
    X, Zs = cam.project_points(pts)
    for p, x, Z in zip(pts, X, Zs):
        x1, Z1 = cam.project(p)
        np.testing.assert_allclose(x, x1, rtol=1e-12, atol=1e-12)
        assert Z == pytest.approx(Z1, abs=1e-12)


def test_project_at_zero_depth_is_nan_not_an_exception():
    cam = down_camera(height=2.0)
    x, Z = cam.project([0.3, 0.0, 2.0])
    assert Z == 0.0 and np.all(np.isnan(x))
    assert cam.measure([0.3, 0.0, 2.0]) is None


# --------------------------------------------------------------------------- sensor bounds


def test_measure_none_behind_camera():
    cam = down_camera(height=2.0)
    p = np.array([0.0, 0.0, 2.5])  # above a downward-looking camera
    assert cam.project(p)[1] < 0
    assert cam.measure(p) is None
    assert not cam.sees(p)
    # a point behind the camera whose projection formula lands on the sensor
    q = 2 * cam.position - world_point_down(2.0, 1.0, 1.0, 1.0)  # mirror through the centre
    x, Z = cam.project(q)
    assert Z < 0 and SENSOR[0] < x[0] < SENSOR[1] and SENSOR[2] < x[1] < SENSOR[3]
    assert cam.measure(q) is None and not cam.sees(q)


@pytest.mark.parametrize(
    "u, v",
    [
        (SENSOR[0], 1.0), (SENSOR[1], 1.0),  # left / right edges
        (1.0, SENSOR[2]), (1.0, SENSOR[3]),  # top / bottom edges
    ],
)
def test_measure_at_each_sensor_edge(u, v):
    cam = down_camera(height=2.0)
    eps = 1e-6
    cu, cv = 1.0, 1.0  # a point inside; step outward across the edge
    du, dv = np.sign(u - cu) * eps, np.sign(v - cv) * eps
    inside = world_point_down(2.0, u - du, v - dv, 1.3)
    outside = world_point_down(2.0, u + du, v + dv, 1.3)
    m = cam.measure(inside)
    assert m is not None and cam.sees(inside)
    np.testing.assert_allclose(m, [u - du, v - dv], atol=1e-9)
    assert cam.measure(outside) is None
    assert not cam.sees(outside)


# --------------------------------------------------------------------------- image velocity


@settings(max_examples=60)
@given(cameras(), vec3, vec3, vec3)
def test_image_velocity_matches_finite_difference(cam, p0, v, a):
    def p(t):
        return p0 + v * t + 0.5 * a * t * t

    t0, h = 0.3, 1e-6
    assume(cam.project(p(t0))[1] > 0.5)
    fd = (cam.project(p(t0 + h))[0] - cam.project(p(t0 - h))[0]) / (2 * h)
    xd = cam.image_velocity(p(t0), v + a * t0)
    scale = 1 + np.max(np.abs(fd))
    np.testing.assert_allclose(xd, fd, rtol=1e-5, atol=1e-5 * scale)
    # eq. (4): Z ẋ = L(x) ṙ
    L, Z = cam.interaction_matrix(p(t0))
    np.testing.assert_allclose(Z * xd, L @ (v + a * t0), rtol=1e-9, atol=1e-9 * Z * scale)


def test_image_velocity_of_motion_along_line_of_sight_is_zero():
    cam = down_camera(height=2.0)
    p = world_point_down(2.0, 1.0, 2.0, 1.5)
    ray = p - cam.position
    assert np.allclose(cam.image_velocity(p, 0.7 * ray), 0.0, atol=1e-12)
    assert np.linalg.norm(cam.image_velocity(p, [0.1, 0.0, 0.0])) > 1.0


# --------------------------------------------------------------------------- back-projection, footprint


@st.composite
def tilted_psd(draw):
    pt = np.array([draw(st.floats(-1, 1)), draw(st.floats(-1, 1)), draw(st.floats(-0.5, 0.5))])
    phi = draw(st.floats(0.0, 2 * math.pi))
    cam = PinholeCamera.psd(
        pt, draw(st.floats(0.3, 3.0)), draw(st.floats(-30.0, 30.0)),
        (math.cos(phi), math.sin(phi), 0.0),
        focal_scale=draw(st.floats(0.5, 2.0)),
    )
    return cam, pt


@given(tilted_psd(), st.floats(-5.0, 5.0), st.floats(-5.0, 5.0), st.floats(-0.3, 0.3))
def test_backproject_inverts_project(cam_pt, u, v, plane_z):
    cam, _ = cam_pt
    assume(cam.position[2] - plane_z > 0.1)
    p0 = np.array([0.2, -0.1, plane_z])
    p = cam.backproject_to_plane((u, v), p0, UP)
    assert p[2] == pytest.approx(plane_z, abs=1e-9)
    x, Z = cam.project(p)
    assert Z > 0
    np.testing.assert_allclose(x, [u, v], atol=1e-9)
    # and the other way round: a plane point → image → the same plane point
    q = np.array([p[0] + 0.01, p[1] - 0.02, plane_z])
    xq, Zq = cam.project(q)
    assume(Zq > 0)
    np.testing.assert_allclose(cam.backproject_to_plane(xq, p0, UP), q, atol=1e-9)


def test_backproject_on_a_tilted_plane():
    cam = PinholeCamera.psd((0.0, 0.0, 0.0), 1.0, 6.6)
    n = np.array([0.1, -0.2, 1.0])
    p0 = np.array([0.05, 0.02, -0.1])
    p = cam.backproject_to_plane((1.5, -2.0), p0, 3.0 * n)  # normal length is irrelevant
    assert float(n @ (p - p0)) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(cam.project(p)[0], [1.5, -2.0], atol=1e-10)


def test_backproject_behind_camera_raises():
    cam = down_camera(height=2.0)
    with pytest.raises(ConfigError, match="in front of the camera"):
        cam.backproject_to_plane((0.0, 0.0), (0.0, 0.0, 3.0), UP)  # plane above the camera
    with pytest.raises(ConfigError):
        cam.backproject_to_plane((0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0))  # ray in plane


@given(tilted_psd())
def test_footprint_corners_project_onto_sensor_corners(cam_pt):
    cam, pt = cam_pt
    F = cam.footprint(pt, UP)
    assert F.shape == (4, 3)
    np.testing.assert_allclose(F[:, 2], pt[2], atol=1e-9)
    u_min, u_max, v_min, v_max = cam.sensor
    corners = [(u_min, v_min), (u_max, v_min), (u_max, v_max), (u_min, v_max)]
    for c, f in zip(corners, F):
        x, Z = cam.project(f)
        assert Z > 0
        np.testing.assert_allclose(x, c, atol=1e-9)
    # the optical axis hits the plane at pt, inside the footprint
    assert cam.distance_outside_footprint(pt, pt, UP) < 0


def test_footprint_unbounded_raises():
    cam = PinholeCamera.looking_at((0, 0, 1), (1, 0, 0.9), (0, 0, 1), alpha_u=25, sensor=PSD_SENSOR_V)
    with pytest.raises(ConfigError, match="plane_normal"):
        cam.footprint((0, 0, 0), UP)  # nearly horizontal view: upper corners see the sky


def test_distance_outside_footprint_simple_cases():
    # untilted PSD 1 m above the origin: footprint is the square |x|, |y| ≤ 5/25 = 0.2 m
    cam = PinholeCamera.psd((0.0, 0.0, 0.0), 1.0)
    F = cam.footprint((0, 0, 0), UP)
    np.testing.assert_allclose(np.abs(F[:, :2]), 0.2, atol=1e-12)
    d = lambda p: cam.distance_outside_footprint(p, (0, 0, 0), UP)  # noqa: E731
    assert d((0.3, 0.0, 0.0)) == pytest.approx(0.1, abs=1e-12)
    assert d((0.0, -0.25, 0.0)) == pytest.approx(0.05, abs=1e-12)
    assert d((0.0, 0.0, 0.0)) == pytest.approx(-0.2, abs=1e-12)
    assert d((0.1, 0.05, 0.0)) == pytest.approx(-0.1, abs=1e-12)
    assert d((0.3, 0.4, 0.0)) == pytest.approx(math.hypot(0.1, 0.2), abs=1e-12)  # corner
    assert d((0.2, 0.0, 0.0)) == pytest.approx(0.0, abs=1e-12)  # on the edge
    assert d((0.3, 0.0, 0.7)) == pytest.approx(0.1, abs=1e-12)  # projected onto the plane
    # "tip starts at least 5 cm outside": 0.26 m is, 0.24 m is not
    assert d((0.26, 0.0, 0.0)) >= 0.05 > d((0.24, 0.0, 0.0))


def test_distance_outside_tilted_footprint_matches_visibility():
    cam = PinholeCamera.psd((0.4, 0.2, 0.0), 1.1, 6.6)
    rng = np.random.default_rng(3)
    for _ in range(300):
        p = np.array([*rng.uniform(-0.2, 1.0, 2), 0.0])
        d = cam.distance_outside_footprint(p, (0, 0, 0), UP)
        if abs(d) > 1e-9:
            assert (d < 0) == cam.sees(p)


# --------------------------------------------------------------------------- presets


def test_psd_preset_numbers():
    cam = PinholeCamera.psd((0.0, 0.0, 0.0), 1.1)
    assert cam.alpha_u == pytest.approx(0.025 * 1000.0) and cam.alpha_v == pytest.approx(25.0)
    assert cam.principal_point == (0.0, 0.0) and cam.skew == 0.0
    assert cam.sensor == (-5.0, 5.0, -5.0, 5.0)
    # 1.1 m below, 0.022 m off axis: image plane offset f·0.022/1.1 = 0.5 mm → 0.5 V
    expected_u = 0.025 * 0.022 / 1.1 * 1000.0
    assert expected_u == pytest.approx(0.5)
    x, Z = cam.project((0.022, 0.0, 0.0))
    assert Z == pytest.approx(1.1, abs=1e-12)
    np.testing.assert_allclose(x, [0.5, 0.0], atol=1e-12)
    x, _ = cam.project((0.0, 0.022, 0.0))
    np.testing.assert_allclose(x, [0.0, -0.5], atol=1e-12)  # v along world −y
    # the sensor edge: 5 V ↔ 5 mm on the sensor ↔ 0.22 m on the plane at 1.1 m
    assert cam.measure((0.22 - 1e-9, 0.0, 0.0)) is not None
    assert cam.measure((0.22 + 1e-9, 0.0, 0.0)) is None
    # a nominal camera 10 % off in focal scale
    nom = PinholeCamera.psd((0.0, 0.0, 0.0), 1.3, focal_scale=1.1)
    assert nom.alpha_u == pytest.approx(27.5) and nom.alpha_v == pytest.approx(27.5)
    assert nom.position[2] == pytest.approx(1.3)


def test_tilted_camera_axis_makes_6_6_degrees_with_vertical():
    pt = np.array([0.45, 0.15, 0.0])
    cam = PinholeCamera.psd(pt, 1.1, 6.6)
    angle = math.degrees(math.acos(float(-cam.optical_axis @ UP)))
    assert angle == pytest.approx(6.6, abs=1e-10)
    assert cam.position[2] == pytest.approx(1.1, abs=1e-12)  # height above the plane
    # the optical axis passes through pt (the principal point images it)
    x, Z = cam.project(pt)
    np.testing.assert_allclose(x, [0.0, 0.0], atol=1e-12)
    assert Z == pytest.approx(1.1 / math.cos(math.radians(6.6)), abs=1e-12)
    # documented sign: tilt about +x by +6.6° leans the axis towards +y
    assert cam.optical_axis[1] > 0 and abs(cam.optical_axis[0]) < 1e-15
    assert cam.position[1] < pt[1]
    # so the depth varies across the plane: deeper towards +y
    assert cam.project(pt + [0, 0.1, 0])[1] > cam.project(pt - [0, 0.1, 0])[1]
    # image axes still roughly u = +x, v = −y
    assert cam.project(pt + [0.05, 0, 0])[0][0] > 0.5
    assert cam.project(pt + [0, 0.05, 0])[0][1] < -0.5
    neg = PinholeCamera.psd(pt, 1.1, -6.6)
    assert neg.optical_axis[1] < 0


def test_untilted_above_equals_looking_down_with_up_y():
    a = PinholeCamera.tilted_above((0.1, 0.2, 0.3), 1.5, alpha_u=25.0, sensor=PSD_SENSOR_V)
    b = PinholeCamera.looking_at(
        (0.1, 0.2, 1.8), (0.1, 0.2, 0.3), (0, 1, 0), alpha_u=25.0, sensor=PSD_SENSOR_V
    )
    np.testing.assert_allclose(a.projection_matrix, b.projection_matrix, atol=1e-14)
    np.testing.assert_allclose(a.R_cw, np.diag([1.0, -1.0, -1.0]), atol=1e-15)


def test_camera_is_immutable_and_comparable():
    cam = PinholeCamera.psd((0, 0, 0), 1.0)
    with pytest.raises(AttributeError):
        cam.K = np.eye(3)
    with pytest.raises(ValueError):
        cam.projection_matrix[0, 0] = 1.0
    with pytest.raises(ValueError):
        cam.R_cw[0, 0] = 1.0
    same = PinholeCamera.psd((0, 0, 0), 1.0)
    assert cam == same and hash(cam) == hash(same)
    assert cam != PinholeCamera.psd((0, 0, 0), 1.0, focal_scale=1.1)


# --------------------------------------------------------------------------- sampling


def moving_tip(t):
    """A tip moving at constant velocity in the plane z = 0 under the untilted PSD."""
    v = np.array([0.02, -0.01, 0.0])
    return np.array([-0.05, 0.03, 0.0]) + v * t, v


@pytest.mark.parametrize("accumulate, jitter", [(False, 0.0), (True, 0.0), (False, -1e-12), (False, 1e-12)])
def test_sampling_at_100hz_holds_between_samples(accumulate, jitter):
    # jitter: call times a hair before/after the sample instants (float round-off)
    cam = PinholeCamera.psd((0.0, 0.0, 0.0), 1.1)
    sensor = CameraSensor(cam, rate_hz=100.0)
    t, dt = 0.0, 1e-3
    out = []
    for i in range(205):
        if not accumulate:
            t = i * dt + (jitter if i else 0.0)
        p, v = moving_tip(t)
        out.append((t, p, v, sensor.sample(t, p, v)))
        if accumulate:
            t += dt  # accumulated round-off: 0.01 becomes 0.009999999999999998
    for i, (t, p, v, m) in enumerate(out):
        assert isinstance(m, Measurement)
        k0 = 10 * (i // 10)  # index of the sample instant it holds
        if i % 10 == 0:
            assert i == 0 or m is not out[i - 1][3]
            np.testing.assert_allclose(m.x, cam.project(p)[0], atol=1e-12)
            np.testing.assert_allclose(m.x_dot, cam.image_velocity(p, v), atol=1e-12)
            assert m.t == t
        else:
            assert m is out[i - 1][3]  # held: the same object, no new allocation
        assert m.t == out[k0][0]
    assert len({id(m) for *_, m in out}) == 21


def test_sample_skips_to_next_instant_and_first_call_samples():
    cam = PinholeCamera.psd((0.0, 0.0, 0.0), 1.1)
    s = CameraSensor(cam, rate_hz=100.0)
    p, v = moving_tip(0.0)
    m1 = s.sample(0.0137, p, v)
    assert m1 is not None and m1.t == 0.0137
    assert s.sample(0.0199, p, v) is m1
    m2 = s.sample(0.02, p, v)
    assert m2 is not m1
    m3 = s.sample(0.0555, p, v)  # late call: samples, then waits for 0.06
    assert m3 is not m2 and s.sample(0.0599, p, v) is m3 and s.sample(0.06, p, v) is not m3


def test_sample_returns_none_out_of_view_and_holds_none():
    cam = PinholeCamera.psd((0.0, 0.0, 0.0), 1.1)
    s = CameraSensor(cam, rate_hz=100.0)
    far = np.array([0.5, 0.0, 0.0])
    inside = np.array([0.0, 0.0, 0.0])
    v = np.zeros(3)
    assert s.sample(0.0, far, v) is None
    assert s.sample(0.005, inside, v) is None  # held absence until the next instant
    m = s.sample(0.01, inside, v)
    assert m is not None and s.last is m
    assert s.sample(0.02, far, v) is None and s.last is None
    behind = np.array([0.0, 0.0, 2.0])
    assert s.sample(0.03, behind, v) is None


def test_measurement_arrays_are_read_only():
    s = CameraSensor(PinholeCamera.psd((0, 0, 0), 1.1))
    m = s.sample(0.0, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError):
        m.x[0] = 1.0
    with pytest.raises(ValueError):
        m.x_dot[0] = 1.0
    with pytest.raises(AttributeError):
        m.extra = 1  # slots
    assert "Measurement(x=" in repr(m)


def _noise_run(seed, n=2000, std=0.05, reset_at=None):
    cam = PinholeCamera.psd((0.0, 0.0, 0.0), 1.1)
    s = CameraSensor(cam, rate_hz=1000.0, noise_std=std, seed=seed)
    p = np.array([0.01, -0.02, 0.0])
    clean = cam.project(p)[0]
    out = np.empty((n, 2))
    for i in range(n):
        if reset_at is not None and i == reset_at:
            s.reset()
        out[i] = s.sample(i * 1e-3, p, np.zeros(3)).x - clean
    return out


def test_seeded_noise_is_reproducible():
    a, b = _noise_run(7), _noise_run(7)
    np.testing.assert_array_equal(a, b)
    c = _noise_run(8)
    assert not np.allclose(a, c)
    # reset restarts the same stream (a reset at sample 5000 > block size too)
    r = _noise_run(7, n=6000, reset_at=5000)
    np.testing.assert_array_equal(r[5000:], _noise_run(7, n=1000))


def test_noise_has_requested_std():
    std, n = 0.05, 20000
    e = _noise_run(11, n=n, std=std)
    # standard error of a sample std is σ/√(2n) ≈ 0.5 % of σ here; allow 6 of them
    tol = 6 * std / math.sqrt(2 * n)
    for c in range(2):
        assert abs(e[:, c].std() - std) < tol
        assert abs(e[:, c].mean()) < 6 * std / math.sqrt(n)
    assert abs(np.corrcoef(e[:, 0], e[:, 1])[0, 1]) < 6 / math.sqrt(n)
    # velocity "exact" is noise-free
    cam = PinholeCamera.psd((0.0, 0.0, 0.0), 1.1)
    s = CameraSensor(cam, noise_std=std, seed=1)
    p, v = moving_tip(0.0)
    np.testing.assert_allclose(s.sample(0.0, p, v).x_dot, cam.image_velocity(p, v), atol=1e-12)


def test_zero_noise_gives_exact_projection():
    e = _noise_run(3, n=50, std=0.0)
    assert np.all(e == 0.0)


def test_filtered_velocity_converges_to_exact_constant_image_velocity():
    # untilted camera and motion parallel to the image plane: ẋ is exactly constant
    cam = PinholeCamera.psd((0.0, 0.0, 0.0), 1.1)
    tau = 0.01
    s = CameraSensor(cam, rate_hz=1000.0, velocity="filtered", velocity_filter_s=tau)
    errs = []
    for i in range(201):
        t = i * 1e-3
        p, v = moving_tip(t)
        m = s.sample(t, p, v)
        exact = cam.image_velocity(p, v)
        if i == 0:
            np.testing.assert_array_equal(m.x_dot, [0.0, 0.0])  # no difference yet
        errs.append(np.linalg.norm(m.x_dot - exact) / np.linalg.norm(exact))
    assert errs[10] > 0.2  # still lagging after one time constant (e^-1 ≈ 0.37)
    assert errs[-1] < 1e-3  # e^-20 after 20 time constants


def test_filtered_velocity_tracks_tilted_camera_and_resets_on_reentry():
    cam = PinholeCamera.psd((0.0, 0.0, 0.0), 1.1, 6.6)
    s = CameraSensor(cam, rate_hz=500.0, velocity="filtered", velocity_filter_s=0.005)
    v = np.array([0.03, 0.02, 0.0])
    p0 = np.array([-0.1, -0.05, 0.0])
    for i in range(300):  # 0.3 s at 1 kHz calls
        t = i * 1e-3
        m = s.sample(t, p0 + v * t, v)
    exact = cam.image_velocity(p0 + v * m.t, v)
    np.testing.assert_allclose(m.x_dot, exact, rtol=2e-2)
    # leave the view, come back: the filter restarts from zero
    assert s.sample(0.3, np.array([1.0, 0.0, 0.0]), v) is None
    m2 = s.sample(0.302, p0, v)
    np.testing.assert_array_equal(m2.x_dot, [0.0, 0.0])
    m3 = s.sample(0.304, p0 + v * 0.002, v)
    assert 0.0 < np.linalg.norm(m3.x_dot) < np.linalg.norm(exact)


def test_reset_forgets_samples():
    cam = PinholeCamera.psd((0.0, 0.0, 0.0), 1.1)
    s = CameraSensor(cam, rate_hz=10.0)
    p, v = moving_tip(0.0)
    m = s.sample(0.0, p, v)
    assert s.sample(0.05, p, v) is m
    s.reset()
    assert s.last is None
    m2 = s.sample(0.0, p, v)  # a new run: samples again at once
    assert m2 is not m


def test_exact_mode_needs_velocity():
    s = CameraSensor(PinholeCamera.psd((0, 0, 0), 1.1))
    with pytest.raises(ConfigError, match="'v'"):
        s.sample(0.0, np.zeros(3))
    f = CameraSensor(PinholeCamera.psd((0, 0, 0), 1.1), velocity="filtered")
    assert f.sample(0.0, np.zeros(3)) is not None


# --------------------------------------------------------------------------- validation

I3 = np.eye(3)
R_down = np.diag([1.0, -1.0, -1.0])
T0 = np.array([0.0, 0.0, 1.0])


def _K(au=25.0, av=25.0):
    return np.array([[au, 0.0, 0.0], [0.0, av, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize(
    "make, key",
    [
        (lambda: PinholeCamera(_K(au=-1.0), R_down, T0, PSD_SENSOR_V), "alpha_u"),
        (lambda: PinholeCamera(_K(av=0.0), R_down, T0, PSD_SENSOR_V), "alpha_v"),
        (lambda: PinholeCamera(_K(au=np.nan), R_down, T0, PSD_SENSOR_V), "K"),
        (lambda: PinholeCamera(np.ones((3, 3)), R_down, T0, PSD_SENSOR_V), "K"),
        (lambda: PinholeCamera(np.eye(2), R_down, T0, PSD_SENSOR_V), "K"),
        (lambda: PinholeCamera(_K(), 1.01 * R_down, T0, PSD_SENSOR_V), "R_cw"),
        (lambda: PinholeCamera(_K(), np.diag([1.0, 1.0, -1.0]), T0, PSD_SENSOR_V), "R_cw"),  # mirror
        (lambda: PinholeCamera(_K(), R_down, [0.0, np.inf, 1.0], PSD_SENSOR_V), "t_cw"),
        (lambda: PinholeCamera(_K(), R_down, T0, (5.0, -5.0, -5.0, 5.0)), "sensor"),
        (lambda: PinholeCamera(_K(), R_down, T0, (-5.0, 5.0, 5.0, 5.0)), "sensor"),
        (lambda: PinholeCamera(_K(), R_down, T0, (-5.0, 5.0, -5.0)), "sensor"),
        (lambda: PinholeCamera(_K(), R_down, T0, (-np.inf, 5.0, -5.0, 5.0)), "sensor"),
        (lambda: PinholeCamera.intrinsic_matrix(0.0, 1.0), "alpha_u"),
        (lambda: PinholeCamera.intrinsic_matrix(1.0, 1.0, skew=np.nan), "skew"),
        (lambda: PinholeCamera.looking_at((0, 0, 1), (0, 0, 1), alpha_u=1, sensor=SENSOR), "target"),
        (lambda: PinholeCamera.looking_at((0, 0, 1), (0, 0, 0), (0, 0, 1), alpha_u=1, sensor=SENSOR), "up"),
        (lambda: PinholeCamera.psd((0, 0, 0), -1.0), "height"),
        (lambda: PinholeCamera.psd((0, 0, 0), 1.0, 95.0), "tilt_deg"),
        (lambda: PinholeCamera.psd((0, 0, 0), 1.0, 5.0, (0, 0, 1)), "tilt_axis"),
        (lambda: PinholeCamera.psd((0, 0, 0), 1.0, 5.0, (0, 0, 0)), "tilt_axis"),
        (lambda: PinholeCamera.psd((0, np.nan, 0), 1.0), "point_on_plane"),
        (lambda: PinholeCamera.psd((0, 0, 0), 1.0, focal_scale=0.0), "focal_scale"),
        (lambda: CameraSensor("cam"), "camera"),
        (lambda: CameraSensor(PinholeCamera.psd((0, 0, 0), 1.0), rate_hz=0.0), "rate_hz"),
        (lambda: CameraSensor(PinholeCamera.psd((0, 0, 0), 1.0), rate_hz=np.inf), "rate_hz"),
        (lambda: CameraSensor(PinholeCamera.psd((0, 0, 0), 1.0), noise_std=-0.1), "noise_std"),
        (lambda: CameraSensor(PinholeCamera.psd((0, 0, 0), 1.0), seed=1.5), "seed"),
        (lambda: CameraSensor(PinholeCamera.psd((0, 0, 0), 1.0), velocity="fast"), "velocity"),
        (lambda: CameraSensor(PinholeCamera.psd((0, 0, 0), 1.0), velocity_filter_s=-1), "velocity_filter_s"),
    ],
)
def test_invalid_parameters_raise_config_error_naming_them(make, key):
    with pytest.raises(ConfigError) as exc:
        make()
    assert exc.value.key == key
    assert f"'{key}'" in str(exc.value)
    assert "expected" in str(exc.value)


def test_config_error_message_states_value_and_range():
    with pytest.raises(ConfigError) as exc:
        CameraSensor(PinholeCamera.psd((0, 0, 0), 1.0), rate_hz=-3.0)
    msg = str(exc.value)
    assert "-3.0" in msg and "> 0" in msg and "Hz" in msg


def test_raw_constructor_matches_preset():
    raw = PinholeCamera(_K(), R_down, T0, PSD_SENSOR_V)  # 1 m above the origin, looking down
    assert raw == PinholeCamera.psd((0.0, 0.0, 0.0), 1.0)
    np.testing.assert_allclose(raw.position, [0.0, 0.0, 1.0], atol=1e-15)


@pytest.mark.parametrize("roll", [-170.0, -60.0, 25.0, 90.0])
def test_roll_turns_the_image_about_the_principal_point_and_keeps_depth(roll):
    """roll_deg turns the camera about its optical axis: the image of every point turns by −roll."""
    base = PinholeCamera.psd([0.3, 0.4, 0.4], 1.1, 6.6, (1.0, 0.0, 0.0))
    rolled = PinholeCamera.psd([0.3, 0.4, 0.4], 1.1, 6.6, (1.0, 0.0, 0.0), roll_deg=roll)
    np.testing.assert_allclose(rolled.position, base.position, atol=1e-12)
    np.testing.assert_allclose(rolled.optical_axis, base.optical_axis, atol=1e-12)
    rng = np.random.default_rng(2)
    a = math.radians(-roll)
    Rimg = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    for _ in range(20):
        p = np.array([0.3, 0.4, 0.4]) + rng.uniform(-0.2, 0.2, 3)
        x0, Z0 = base.project(p)
        x1, Z1 = rolled.project(p)
        assert Z1 == pytest.approx(Z0, rel=1e-12)
        np.testing.assert_allclose(x1, Rimg @ x0, atol=1e-9)


def test_roll_must_be_finite():
    with pytest.raises(ConfigError, match="roll_deg"):
        PinholeCamera.psd([0.3, 0.4, 0.4], 1.1, roll_deg=float("nan"))
