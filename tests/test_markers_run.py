"""Issue #18: `rfc run` of an m-marker config writes every figure, the camera view and the scene, and a complete folder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rfc import cli

EXAMPLE = Path(__file__).resolve().parent.parent / "rfc" / "experiments" / "ur5_markers.toml"


def test_rfc_run_of_markers_writes_every_figure_and_a_complete_folder(tmp_path, capsys):
    from rfc.results import check_complete

    out = tmp_path / "m3"
    code = cli.main(["run", str(EXAMPLE), "--out", str(out), "--quiet", "--duration", "1.5"])
    err = capsys.readouterr().err
    assert code in (cli.EXIT_NOT_TRACKED, 0), err
    check_complete(out)
    names = {p.name for p in out.iterdir()}
    want = {"config.toml", "log.npz", "summary.json", "paths.png", "image.png", "error.png", "orientation.png",
            "depth.png", "lyapunov.png", "camera_view.png", "camera_view.gif", "scene.html"}
    assert want <= names, want - names
    assert "was not written" not in err, err
    summary = json.loads((out / "summary.json").read_text())
    assert not summary.get("output_failures"), summary.get("output_failures")
    assert summary["markers"] == 3 and summary["outcome"]
    with np.load(out / "log.npz") as z:  # the contract's names and shapes
        n = len(z["t"])
        for key, shape in (("x", (n, 6)), ("x_d", (n, 6)), ("x_meas", (n, 6)), ("xd_meas", (n, 6)),
                           ("x_hat", (n, 6)), ("Z", (n, 3)), ("Z_hat", (n, 3)), ("meas_age", (n, 3)),
                           ("sensor_why", (n, 3)), ("seen_markers", (n, 3)), ("seen_used", (n, 3)),
                           ("r_markers", (n, 9)), ("seen", (n,)), ("r_t", (n, 3))):
            assert z[key].shape == shape, (key, z[key].shape)
    # the scene holds every marker, its path and its ray (the commands of tests/test_viz.py)
    from test_viz import commands

    paths = {c.get("path", "") for c in commands((out / "scene.html").read_text(encoding="utf-8"))}
    for i in (1, 2, 3):
        for node in (f"features/path{i}", f"features/marker{i}/ball", f"features/ray{i}/line"):
            assert f"/meshcat/paths/{node}" in paths, node


def test_kind_pattern_from_a_config_moves_the_nominal_pattern():
    """kind = "pattern" in a config: the setup passes the nominal pattern's image (rfc.setup.nominal_pattern) to the
    trajectory; x_c is that pattern with marker 1 at the path's centre, and the nominal arm reaches it (6 image
    coordinates, 6 joints); x_d turns by the declared rotation about marker 1."""
    from rfc.config import load
    from rfc.features import orientation
    from rfc.setup import build, known_arm, nominal_pattern
    from test_markers_continuity import _pose

    cfg = load(EXAMPLE.with_name("ur5_markers_moving.toml"))
    tr = cfg["trajectory"]
    assert tr["kind"] == "pattern" and tr["rotation_deg"] > 0
    P = nominal_pattern(cfg, known_arm(cfg))
    assert P.shape == (3, 2) and np.all(np.isfinite(P))
    s = build(cfg)
    c = np.asarray(s.trajectory.centre, float).reshape(3, 2)
    np.testing.assert_allclose(c[0], tr["centre"], atol=1e-12)
    np.testing.assert_allclose(c - c[0], P - P[0], atol=1e-12)  # the pattern's shape, pivot marker 1
    _pose(s)  # the nominal arm puts the nominal markers' image at x_c (a residual < 1e-8, or it fails)
    T = np.linspace(0.0, s.trajectory.period, 400)
    xd = np.asarray(s.trajectory.centre)[None] + np.moveaxis(s.trajectory.x_v(T), 0, -1)
    turn = np.degrees(np.unwrap(orientation(xd) - orientation(c.reshape(1, 6))[0]))
    assert np.max(np.abs(turn)) == __import__("pytest").approx(tr["rotation_deg"], rel=1e-3)
    np.testing.assert_allclose(np.linalg.norm(xd[:, :2] - c[0], axis=1), tr["radius"], rtol=1e-9)  # marker 1's circle


def test_the_sweep_classifies_a_markers_start_with_the_design_proxy():
    """rfc.sweep.start_skip_reason designs an m-marker draw as rfc.setup.build does (the one-point proxy of the
    pattern; the full 2m-wide pattern used to be refused by the design), and the pattern does not depend on the
    drawn start (the design's q_ref, not the designed start)."""
    from rfc.config import load
    from rfc.setup import known_arm, nominal_pattern
    from rfc.sweep import start_skip_reason

    cfg = load(EXAMPLE)
    why, tip = start_skip_reason(cfg)
    assert why is None and np.all(np.isfinite(tip))  # the example's start: reachable, outside the true view
    known = known_arm(cfg)
    P = nominal_pattern(cfg, known)
    cfg["start"]["side_deg"] = (cfg["start"]["side_deg"] or 0.0) + 123.0
    np.testing.assert_array_equal(nominal_pattern(cfg, known), P)


def test_the_nominal_pattern_does_not_depend_on_the_start_and_a_written_config_rebuilds(tmp_path):
    """The pattern's image is taken at the design's reference pose, from start.q_ref, never from the start: with the
    designed start written out as start.q (what a run folder's config.toml holds), or another start, the pattern is
    the same, and the resolved config builds the same task again (a sweep draw's folder did not rebuild: marker 2's
    x_c fell outside the reference region)."""
    from rfc.config import load
    from rfc.setup import build, known_arm, nominal_pattern

    cfg = load(EXAMPLE)
    s = build(cfg)
    P = nominal_pattern(cfg, known_arm(cfg))
    resolved = s.cfg
    assert resolved["start"]["q"] != "auto"  # the designed start, explicit
    np.testing.assert_array_equal(np.asarray(resolved["trajectory"]["pattern"]), P)  # kept with the designed values
    assert "trajectory.pattern" in resolved["_design"]
    other = load(EXAMPLE)
    other["start"]["q"] = [float(a) + 0.4 for a in resolved["start"]["q"]]
    np.testing.assert_array_equal(nominal_pattern(other, known_arm(other)), P)
    from rfc.results import config_text

    written = tmp_path / "config.toml"  # what a run folder holds
    written.write_text(config_text(resolved))
    again = build(load(written))
    np.testing.assert_array_equal(np.asarray(again.trajectory.centre), np.asarray(s.trajectory.centre))
    np.testing.assert_array_equal(again.box.centre, s.box.centre)
