"""Trajectories of m feature points (issue #18, item 3): ``kind = "pattern"`` and ``kind = "markers"``.

The compiled tables (what the kernel evaluates, :func:`rfc.trajectory.table_eval`) are checked against
formulas written out here: a similarity transform of the pattern (a rotation keeps the distances
between the points, the orientation of marker 1 -> 2 follows the rotation angle, the scale multiplies
the distances, the pivot follows the path's own formula), each marker on its own kind's formula, and
the combined period. Bad values are refused by name.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfc.errors import ConfigError
from rfc.experiments import paper_config, with_changes
from rfc.trajectory import (CircleTrajectory, LemniscateTrajectory, MarkersTrajectory, PatternTrajectory,
                            SetpointTrajectory, WaypointTrajectory, combined_span, compile_trajectory, from_config,
                            table_eval)

XC = (3.12, 1.57)
# three markers' image at rest (V): marker 1 (the tip) at x_c, 2 to its right, 3 below it
PATTERN = np.array([[3.12, 1.57], [3.42, 1.62], [3.05, 1.87]])
RNG = np.random.default_rng(18)


def points(ct, s):
    """x_d with w = 1 of the compiled table at the times s: (len(s), m, 2), and dx_v/ds likewise."""
    w = ct.width
    out = np.empty(2 * w)
    xs, ds = [], []
    for x in np.atleast_1d(s):
        table_eval(ct.table, 0, float(x), out)
        xs.append(np.asarray(ct.centre) + out[:w])
        ds.append(out[w:].copy())
    return np.array(xs).reshape(-1, w // 2, 2), np.array(ds).reshape(-1, w // 2, 2)


def angle(p, q):
    d = q - p
    return np.arctan2(d[..., 1], d[..., 0])


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def pair_distances(X):
    """(n, m, 2) -> (n, m(m-1)/2) distances between the points."""
    m = X.shape[1]
    return np.stack([np.linalg.norm(X[:, i] - X[:, j], axis=1) for i in range(m) for j in range(i + 1, m)], axis=1)


def test_a_pure_rotation_keeps_the_distances_and_turns_marker_1_to_2_by_its_angle():
    A, w, ph = 25.0, 0.3, 0.4
    tr = PatternTrajectory(PATTERN, SetpointTrajectory(XC), rotation_deg=A, rotation_omega=w, rotation_phase=ph)
    ct = compile_trajectory(tr)
    assert ct.kind == "pattern" and ct.width == 6 and ct.points == 3
    assert ct.periodic and ct.period == pytest.approx(2 * math.pi / w)
    s = RNG.uniform(0, 60, 200)
    X, _ = points(ct, s)
    rest = PATTERN[None]
    np.testing.assert_allclose(pair_distances(X), np.repeat(pair_distances(rest), len(s), 0), atol=1e-12)
    theta = math.radians(A) * np.sin(w * s + ph)
    np.testing.assert_allclose(wrap(angle(X[:, 0], X[:, 1]) - angle(PATTERN[0], PATTERN[1])), theta, atol=1e-12)
    # about marker 1 (pivot "first"): the tip stays at x_c; the pattern at rest sits there with x_v = 0 at w = 0
    np.testing.assert_allclose(X[:, 0], np.tile(XC, (len(s), 1)), atol=1e-12)
    np.testing.assert_allclose(np.asarray(ct.centre).reshape(3, 2), PATTERN, atol=1e-15)


def test_the_scale_multiplies_the_distances_and_the_centroid_pivot_follows_the_path():
    r, om, A = 0.3, 0.4, 0.2
    tr = PatternTrajectory(PATTERN, CircleTrajectory(XC, r, om), scale_amplitude=A, scale_omega=2 * om,
                           scale_phase=0.1, pivot="centroid")
    ct = compile_trajectory(tr)
    assert ct.period == pytest.approx(2 * math.pi / om)  # the circle's, a multiple of the scale's
    s = RNG.uniform(0, 40, 200)
    X, D = points(ct, s)
    sigma = 1 + A * np.sin(2 * om * s + 0.1)
    np.testing.assert_allclose(pair_distances(X), sigma[:, None] * pair_distances(PATTERN[None]), atol=1e-12)
    a = om * s
    np.testing.assert_allclose(X.mean(axis=1), np.asarray(XC) + r * np.c_[np.cos(a), np.sin(a)], atol=1e-12)
    # no rotation: every marker's direction from the centroid is its direction at rest
    g = PATTERN.mean(axis=0)
    np.testing.assert_allclose(wrap(angle(X.mean(axis=1)[:, None], X) - angle(g, PATTERN)[None]), 0.0, atol=1e-10)
    # the table's rate against a central difference of the formula
    h = 1e-6

    def f(t):
        sg = 1 + A * np.sin(2 * om * t + 0.1)
        c = np.asarray(XC) + r * np.c_[np.cos(om * t), np.sin(om * t)]
        return c[:, None] + sg[:, None, None] * (PATTERN - g)[None]

    np.testing.assert_allclose(D, (f(s + h) - f(s - h)) / (2 * h), atol=1e-8)
    assert ct.fit_error < 1e-12 and ct.fit_error_rate < 1e-10


def test_rotation_scale_and_translation_together_and_the_second_derivative():
    path = LemniscateTrajectory(XC, 0.25, 0.2)
    tr = PatternTrajectory(PATTERN, path, rotation_deg=15.0, scale_amplitude=0.1, spin_deg_s=0.0)
    # the rates default to the path's omega
    assert tr.rotation_omega == 0.2 and tr.scale_omega == 0.2
    assert tr.ddx_v is None  # the lemniscate gives none: the table's from a spline of dx_v
    ct = compile_trajectory(tr)
    s = RNG.uniform(0, 80, 150)
    X, _ = points(ct, s)
    th = math.radians(15.0) * np.sin(0.2 * s)
    sg = 1 + 0.1 * np.sin(0.2 * s)
    c, sn = np.cos(th), np.sin(th)
    d = PATTERN - PATTERN[0]
    Rd = np.stack([c[:, None] * d[None, :, 0] - sn[:, None] * d[None, :, 1],
                   sn[:, None] * d[None, :, 0] + c[:, None] * d[None, :, 1]], axis=-1)
    a = 0.2 * s
    den = 1 + np.sin(a) ** 2
    tip = np.asarray(XC) + 0.25 * np.c_[np.cos(a) / den, np.sin(a) * np.cos(a) / den]
    np.testing.assert_allclose(X, tip[:, None] + sg[:, None, None] * Rd, atol=1e-12)
    # with a circle (which gives ẍ_v) the object's ẍ_v is the derivative of its ẋ_v (the table is C²)
    tc = PatternTrajectory(PATTERN, CircleTrajectory(XC, 0.3, 0.4), rotation_deg=20.0, scale_amplitude=0.15,
                           scale_omega=0.8, spin_deg_s=0.0)
    t = RNG.uniform(0, 30, 50)
    h = 1e-6
    np.testing.assert_allclose(tc.ddx_v(t), (tc.dx_v(t + h) - tc.dx_v(t - h)) / (2 * h), atol=1e-7)
    np.testing.assert_allclose(tc.dx_v(t), (tc.x_v(t + h) - tc.x_v(t - h)) / (2 * h), atol=1e-8)


def test_a_constant_spin_and_its_period():
    tr = PatternTrajectory(PATTERN, SetpointTrajectory(XC), spin_deg_s=-12.0)
    ct = compile_trajectory(tr)
    assert ct.periodic and ct.period == pytest.approx(30.0)
    s = np.linspace(0, 29, 59)
    X, D = points(ct, s)
    turned = angle(X[:, 0], X[:, 1]) - angle(PATTERN[0], PATTERN[1])
    np.testing.assert_allclose(wrap(turned - np.radians(-12.0) * s), 0.0, atol=1e-10)
    # marker 2 circles marker 1 at |d| |Ω|
    np.testing.assert_allclose(np.linalg.norm(D[:, 1], axis=1),
                               np.linalg.norm(PATTERN[1] - PATTERN[0]) * math.radians(12.0), rtol=1e-8)


def test_one_marker_pattern_is_its_path():
    path = CircleTrajectory(XC, 0.7, 0.4, 0.3)
    a, b = compile_trajectory(PatternTrajectory(PATTERN[:1], path, rotation_deg=30.0)), compile_trajectory(path)
    assert a.width == 2
    s = RNG.uniform(0, 50, 50)
    np.testing.assert_allclose(points(a, s)[0], points(b, s)[0], atol=1e-14)


def test_combined_span():
    assert combined_span([(2.0, None), (3.0, None)]) == (pytest.approx(6.0), None)
    assert combined_span([(2 * math.pi / 0.4, None), (2 * math.pi / 0.8, None)])[0] == pytest.approx(2 * math.pi / 0.4)
    assert combined_span([(1.0, None), (math.sqrt(2), None)]) == (None, None)  # incommensurate: open-ended
    assert combined_span([(None, 5.0), (None, 8.0), (None, 0.0)]) == (None, 8.0)
    assert combined_span([(4.0, None), (None, 0.0)]) == (4.0, None)  # at rest changes nothing
    assert combined_span([(4.0, None), (None, 3.0)]) == (None, None)
    assert combined_span([(4.0, None), (None, None)]) == (None, None)


def test_an_incommensurate_rotation_makes_the_pattern_open_ended():
    tr = PatternTrajectory(PATTERN, CircleTrajectory(XC, 0.3, 0.4), rotation_deg=10.0, rotation_omega=0.4 * math.sqrt(2))
    assert tr.period is None and tr.duration is None
    ct = compile_trajectory(tr, run_s=25.0)
    assert ct.open_ended and ct.span == 25.0


def test_markers_each_follow_their_own_kind():
    parts = [CircleTrajectory(XC, 0.3, 0.4), LemniscateTrajectory((3.4, 1.6), 0.2, 0.8), SetpointTrajectory((3.0, 1.9))]
    ct = compile_trajectory(MarkersTrajectory(parts))
    assert ct.kind == "markers" and ct.width == 6 and ct.period == pytest.approx(2 * math.pi / 0.4)
    s = RNG.uniform(0, 40, 100)
    X, _ = points(ct, s)
    np.testing.assert_allclose(X[:, 0], np.asarray(XC) + 0.3 * np.c_[np.cos(0.4 * s), np.sin(0.4 * s)], atol=1e-12)
    a = 0.8 * s
    den = 1 + np.sin(a) ** 2
    np.testing.assert_allclose(X[:, 1], np.array([3.4, 1.6]) + 0.2 * np.c_[np.cos(a) / den, np.sin(a) * np.cos(a) / den],
                               atol=1e-12)
    np.testing.assert_allclose(X[:, 2], np.tile([3.0, 1.9], (len(s), 1)), atol=1e-15)
    # all finite: finite, the longest duration
    fin = MarkersTrajectory([WaypointTrajectory([[3, 1.5], [3.2, 1.6]], [0, 4]),
                             WaypointTrajectory([[3.3, 1.5], [3.1, 1.4]], [0, 9])])
    assert fin.period is None and fin.duration == 9.0


class _ScalarPoint:
    """A user's one-point trajectory, scalar code, with a wrong derivative."""

    centre = XC
    period = 4.0

    def x_v(self, s):
        return [0.1 * math.sin(math.pi * s / 2), 0.0]

    def dx_v(self, s):
        return [0.2 * math.cos(math.pi * s / 2), 0.0]  # the true one is 0.05 π cos(…)


class _GoodScalarPoint(_ScalarPoint):
    def dx_v(self, s):
        return [0.05 * math.pi * math.cos(math.pi * s / 2), 0.0]


def test_a_users_part_is_checked_like_a_users_trajectory():
    ok = compile_trajectory(MarkersTrajectory([SetpointTrajectory((3.0, 1.5)), _GoodScalarPoint()]))
    assert ok.period == 4.0 and ok.kind == "python: MarkersTrajectory"  # checked point by point, as a user's
    np.testing.assert_allclose(points(ok, [1.0])[0][0, 1], [XC[0] + 0.1, XC[1]], atol=1e-12)
    with pytest.raises(ConfigError, match="is the derivative of its x_v"):
        compile_trajectory(MarkersTrajectory([CircleTrajectory(XC, 0.3, 0.4), _ScalarPoint()]), run_s=20.0)
    with pytest.raises(ConfigError) as e:
        MarkersTrajectory([CircleTrajectory(XC, 0.3, 0.4), compile_trajectory(SetpointTrajectory(XC))])
    assert e.value.key == "trajectory.markers[1] (marker 2)"
    with pytest.raises(ConfigError) as e:
        MarkersTrajectory([])
    assert e.value.key == "trajectory.markers"


@pytest.mark.parametrize("kw, key, words", [
    (dict(rotation_deg=200.0), "trajectory.rotation_deg", "[0, 180]"),
    (dict(rotation_deg=10.0, rotation_omega=0.0), "trajectory.rotation_omega", "non-zero"),
    (dict(rotation_deg=10.0), "trajectory.rotation_omega", "the path has no omega"),
    (dict(scale_amplitude=0.95, scale_omega=1.0), "trajectory.scale_amplitude", "[0, 0.9]"),
    (dict(scale_amplitude=0.1), "trajectory.scale_omega", "the path has no omega"),
    (dict(spin_deg_s=float("nan")), "trajectory.spin_deg_s", "non-zero"),
    (dict(spin_deg_s=5000.0), "trajectory.spin_deg_s", "[-3600, 3600]"),
    (dict(pivot="middle"), "trajectory.pivot", "'first'"),
])
def test_bad_pattern_values_are_refused_by_name(kw, key, words):
    with pytest.raises(ConfigError) as e:
        PatternTrajectory(PATTERN, SetpointTrajectory(XC), **kw)
    assert e.value.key == key and words in str(e.value)


@pytest.mark.parametrize("pattern", [np.zeros((0, 2)), [[1.0, 2.0, 3.0]], [[1.0, float("inf")]], "abc"])
def test_a_bad_pattern_is_refused(pattern):
    with pytest.raises(ConfigError) as e:
        PatternTrajectory(pattern, SetpointTrajectory(XC))
    assert e.value.key == "trajectory.pattern"


# --------------------------------------------------------------------------- from the config


def _pattern_cfg(**tr):
    base = {"kind": "pattern", "path": "circle"}
    base.update(tr)
    return with_changes(paper_config(), {"trajectory": base})


def test_a_pattern_from_the_config_needs_the_pattern_and_then_is_the_objects():
    cfg = _pattern_cfg(rotation_deg=20.0, scale_amplitude=0.1, pivot="centroid")
    tr = cfg["trajectory"]
    with pytest.raises(ConfigError) as e:
        from_config(tr)
    assert e.value.key == "trajectory.kind" and "pattern" in str(e.value)
    obj = from_config(tr, pattern=PATTERN)
    assert isinstance(obj, PatternTrajectory) and obj.pivot == "centroid"
    assert isinstance(obj.path, CircleTrajectory) and obj.path.radius == tr["radius"]
    assert obj.rotation_omega == tr["omega"] and obj.scale_omega == tr["omega"]
    from rfc.trajectory import for_config

    ct = for_config(cfg, pattern=PATTERN)
    ref = compile_trajectory(PatternTrajectory(PATTERN, CircleTrajectory(tuple(tr["centre"]), tr["radius"], tr["omega"],
                                                                         tr["phase"] or 0.0),
                                               rotation_deg=20.0, scale_amplitude=0.1, pivot="centroid"))
    np.testing.assert_array_equal(ct.table, ref.table)


@pytest.mark.parametrize("tr, key, words", [
    ({"rotation_deg": 190.0}, "trajectory.rotation_deg", "<= 180"),
    ({"rotation_omega": 0.3}, "trajectory.rotation_omega", "rotation_deg > 0"),
    ({"scale_phase": 0.3}, "trajectory.scale_phase", "scale_amplitude > 0"),
    ({"path": "setpoint", "radius": None, "omega": None, "phase": None, "rotation_deg": 10.0},
     "trajectory.rotation_omega", "the path has no omega"),
    ({"path": "setpoint"}, "trajectory.radius", "not used by it"),
    ({"path": "pattern"}, "trajectory.path", "one of"),
    ({"path": "lissajous"}, "trajectory.radius", "not used by it"),
    ({"path": "lissajous", "radius": None}, "trajectory.amplitude", "required by kind 'pattern' with path 'lissajous'"),
    ({"spin_deg_s": 0.0}, "trajectory.spin_deg_s", "non-zero"),
    ({"pivot": "middle"}, "trajectory.pivot", "'centroid'"),
    ({"markers": [{"kind": "setpoint", "centre": [3.0, 1.5]}]}, "trajectory.markers", "not used by it"),
])
def test_bad_pattern_keys_are_refused_by_name(tr, key, words):
    with pytest.raises(ConfigError) as e:
        _pattern_cfg(**tr)
    assert e.value.key == key and words in str(e.value), str(e.value)


NO_CIRCLE = {"centre": None, "radius": None, "omega": None, "phase": None}


def test_markers_from_the_config():
    subs = [{"kind": "circle", "centre": [3.12, 1.57], "radius": 0.3, "omega": 0.4},
            {"kind": "setpoint", "centre": [3.4, 1.6]},
            {"kind": "lissajous", "centre": [3.0, 1.9], "amplitude": [0.1, 0.2], "frequencies": [1, 2], "omega": 0.2}]
    cfg = with_changes(paper_config(), {"trajectory": {"kind": "markers", "markers": subs, **NO_CIRCLE}})
    checked = cfg["trajectory"]["markers"]
    assert [c["kind"] for c in checked] == ["circle", "setpoint", "lissajous"]
    assert all(v is not None for c in checked for v in c.values())  # unset keys left out (TOML cannot write None)
    obj = from_config(cfg["trajectory"])
    assert isinstance(obj, MarkersTrajectory) and obj.points == 3
    ct = compile_trajectory(obj)
    assert ct.period == pytest.approx(2 * math.pi / 0.2)
    X, _ = points(ct, [3.0])
    np.testing.assert_allclose(X[0, 2], [3.0 + 0.1 * math.sin(0.6), 1.9 + 0.2 * math.sin(1.2)], atol=1e-12)


@pytest.mark.parametrize("subs, key, words", [
    ([{"kind": "circle", "centre": [3.0, 1.5], "radius": 0.3}], "trajectory.markers[0] (marker 1).omega", "required"),
    ([{"kind": "setpoint", "centre": [3.0, 1.5]}, {"kind": "setpoint", "centre": [3.0, 1.5], "radius": 0.3}],
     "trajectory.markers[1] (marker 2).radius", "not used by it"),
    ([{"kind": "pattern"}], "trajectory.markers[0] (marker 1).kind", "of one point"),
    ([{"kind": "setpoint", "centre": [3.0, 1.5], "rotation_deg": 3.0}], "trajectory.markers[0] (marker 1).rotation_deg",
     "unknown key"),
    ([{"kind": "circle", "centre": [3.0, 1.5], "radius": -1.0, "omega": 0.4}], "trajectory.markers[0] (marker 1).radius", ">= 0"),
    ([], "trajectory.markers", "non-empty"),
])
def test_bad_marker_tables_are_refused_by_name(subs, key, words):
    with pytest.raises(ConfigError) as e:
        with_changes(paper_config(), {"trajectory": {"kind": "markers", "markers": subs, **NO_CIRCLE}})
    assert e.value.key == key and words in str(e.value), str(e.value)


def test_a_markers_config_round_trips_through_the_effective_config_and_the_summary_names_m():
    """The run folder's config.toml (rfc.results.config_text) of kind = "markers" loads back to the same tables."""
    from rfc import config
    from rfc.results import config_text

    subs = [{"kind": "circle", "centre": [3.12, 1.57], "radius": 0.3, "omega": 0.4},
            {"kind": "waypoints", "points": [[3.4, 1.6], [3.5, 1.7]], "times": [0.0, 3.0]}]
    cfg = with_changes(paper_config(), {"trajectory": {"kind": "markers", "markers": subs, **NO_CIRCLE}})
    back = config.loads(config_text(cfg))
    assert back["trajectory"]["markers"] == cfg["trajectory"]["markers"]
    ct = compile_trajectory(from_config(back["trajectory"]), run_s=10.0)
    assert ct.open_ended and ct.summary()["points"] == 2  # periodic and finite parts: open-ended
    assert "points" not in compile_trajectory(CircleTrajectory(XC, 0.3, 0.4)).summary()  # m = 1 as before


def test_a_one_marker_pattern_runs_through_todays_law_as_its_path():
    """From Python, a pattern of one point (its rotation moves nothing) is the paper's circle: the same run."""
    from rfc.experiments import simulate

    cfg = paper_config()
    tr = cfg["trajectory"]
    circle = CircleTrajectory(tuple(tr["centre"]), tr["radius"], tr["omega"], tr["phase"] or 0.0)
    pat = PatternTrajectory([tr["centre"]], circle, rotation_deg=30.0, scale_amplitude=0.2)
    a, sa = simulate(cfg, trajectory=pat, duration=7.0, quiet=True)
    b, sb = simulate(cfg, duration=7.0, quiet=True)
    assert sa["trajectory"]["kind"] == "pattern" and sb["trajectory"]["kind"] == "circle"
    assert sa["w_reached_1_s"] == sb["w_reached_1_s"] is not None
    np.testing.assert_allclose(a.log["x_d"], b.log["x_d"], atol=1e-12)
    np.testing.assert_allclose(a.log["x"], b.log["x"], atol=1e-9)
