"""The meshcat scene of m markers (issue #18, item 6): every marker, its path and its ray to the camera,
animated; drawn by a real browser (headless Chromium, the pattern of tests/test_viz.py).

The run is synthetic (rfc.features.synthetic_run: the paper run's tip, and two more markers whose true
images are turned about it, carried back onto the motion plane); for m = 1 nothing of this is drawn."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from rfc import style
from rfc.experiments import paper_config, simulate
from rfc.features import synthetic_run
from rfc.trajectory import PatternTrajectory, compile_trajectory
from rfc.viz import save_scene
from rfc.viz import scene as scene_mod
from test_viz import IN_CI, chromium, colour_pixels, commands, screenshot

DURATION_S = 12.0
OFFSETS = np.array([[0.0, 0.0], [0.25, 0.05], [0.05, 0.3]])


@pytest.fixture(scope="module")
def runs():
    res, _ = simulate(paper_config(), duration=DURATION_S, quiet=True)
    tr = res.setup.trajectory
    ct = compile_trajectory(PatternTrajectory(OFFSETS + np.asarray(tr.centre), tr.source, rotation_deg=20.0))
    return res, synthetic_run(res, ct)


@pytest.fixture(scope="module")
def scenes(runs, tmp_path_factory):
    res, syn = runs
    # the m = 1 run with its log's r_markers of one marker: still the scene of today (the negative control)
    one = SimpleNamespace(setup=res.setup, log=dict(res.log, r_markers=np.asarray(res.log["r_t"])))
    return (save_scene(syn, tmp_path_factory.mktemp("m3")), save_scene(one, tmp_path_factory.mktemp("m1")))


def test_every_marker_its_path_and_its_ray_are_drawn_and_animated(scenes, runs):
    _, syn = runs
    cmds = commands(scenes[0].read_text(encoding="utf-8"))
    paths = {c.get("path", "") for c in cmds}
    for i in (1, 2, 3):
        for node in (f"features/path{i}", f"features/marker{i}/ball", f"features/ray{i}/line"):
            assert f"/meshcat/paths/{node}" in paths, node
    for node in ("paths/desired", "paths/desired/marker2", "paths/desired/marker3"):
        assert f"/meshcat/{node}" in paths, node
    anim = next(c for c in cmds if c["type"] == "set_animation")
    clips = {a["path"]: a["clip"] for a in anim["animations"]}
    cam = np.asarray(syn.setup.camera.position, float)
    R = syn.log["r_markers"].reshape(len(syn.log["t"]), 3, 3)
    for i in range(3):
        ball = clips[f"/meshcat/paths/features/marker{i + 1}"]
        pos = np.array([k["value"] for k in ball["tracks"][0]["keys"]])
        np.testing.assert_allclose(pos[-1], R[-1, i], atol=1e-6)  # the last frame at the marker's last place
        ray = clips[f"/meshcat/paths/features/ray{i + 1}"]
        tracks = {tr["name"]: tr for tr in ray["tracks"]}
        mid = np.array([k["value"] for k in tracks[".position"]["keys"]])
        scale = np.array([k["value"] for k in tracks[".scale"]["keys"]])
        # the ray runs from the marker to the camera's centre: its middle, and its length
        np.testing.assert_allclose(mid[-1], 0.5 * (R[-1, i] + cam), atol=1e-6)
        np.testing.assert_allclose(scale[:, 1], np.linalg.norm(cam - pos, axis=1), rtol=1e-6)
        assert np.all(scale[:, [0, 2]] == 1.0)
    legend = dict(scene_mod._legend_entries(np.array([1, 2]), 3))
    assert legend["marker 1 (tip) and its ray to the camera"] == style.MARKERS[0]


def test_a_rays_pose_puts_a_unit_cylinder_from_the_marker_to_the_camera():
    from rfc.viz.geometry import _ray_pose, _ray_transform

    a, b = np.array([0.4, 0.3, 0.4]), np.array([0.3, 0.29, 1.5])
    T = _ray_transform(a, b)
    ends = (T @ np.array([[0, -0.5, 0, 1], [0, 0.5, 0, 1]]).T).T[:, :3]  # the cylinder's ends (height 1, along y)
    np.testing.assert_allclose(ends, [a, b], atol=1e-12)
    R, p, L = _ray_pose(a, b)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0) and L == pytest.approx(np.linalg.norm(b - a))
    assert _ray_pose(a, a)[2] == 0.0


def test_one_marker_draws_no_features(scenes):
    paths = {c.get("path", "") for c in commands(scenes[1].read_text(encoding="utf-8"))}
    assert not any("/features/" in p for p in paths)
    assert not any(p.startswith("/meshcat/paths/desired/") for p in paths)


def test_markers_and_rays_draw_in_headless_chromium(scenes, tmp_path):
    if chromium() is None:
        if IN_CI:
            pytest.fail("CI is set but Chromium is missing: install Debian's 'chromium' package")
        pytest.skip("no /usr/bin/chromium (apt-get install chromium); runs and must pass when CI is set")
    from PIL import Image

    counts = []
    for k, path in enumerate(scenes):
        png = tmp_path / f"scene{k}.png"
        r = screenshot(path, png, fragment="#no-overlay")
        assert r.returncode == 0, r.stderr[-2000:]
        img = np.asarray(Image.open(png).convert("RGB"))
        assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50, "WebGL did not draw"
        counts.append({i: colour_pixels(img, style.MARKERS[i]) for i in range(3)})
    three, one = counts
    # every marker's colour is drawn (its ray, its ball, its path: unlit, so exact up to antialiasing)
    assert all(n >= 100 for n in three.values()), three
    # and without the markers those colours are (nearly) absent: the pixels are the markers'
    assert all(n < 30 for n in one.values()), one
