"""Figures of m feature points (issue #18, item 6): every marker's image path and error, the orientation
of marker 1 -> 2. The run is synthetic (rfc.features.synthetic_run: the paper run's tip plus a pattern of
three markers, turned by a decaying orientation error); each figure's data is checked against the log."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.colors import to_rgba
from PIL import Image

from rfc import plots, style
from rfc.experiments import paper_config, simulate
from rfc.features import feature_summary, orientation, synthetic_run
from rfc.trajectory import PatternTrajectory, compile_trajectory

OFFSETS = np.array([[0.0, 0.0], [0.25, 0.05], [0.05, 0.3]])  # the markers' image at rest about the tip (V)


@pytest.fixture(scope="module")
def runs():
    """The paper run for 24 s (w reaches 1 at 6.7 s: one whole last period of 15.7 s) and its 3-marker twin."""
    res, summary = simulate(paper_config(), duration=24.0, quiet=True)
    tr = res.setup.trajectory
    ct = compile_trajectory(PatternTrajectory(OFFSETS + np.asarray(tr.centre), tr.source, rotation_deg=20.0))
    return res, summary, synthetic_run(res, ct)


def _lines(fig, colour, ls="-"):
    rgba = to_rgba(colour)
    return [ln for ax in fig.axes for ln in ax.get_lines()
            if to_rgba(ln.get_color()) == rgba and ln.get_linestyle() == ls and len(ln.get_xdata()) > 1]


def test_the_synthetic_run_is_the_paper_runs_tip_and_a_turned_pattern(runs):
    res, summary, syn = runs
    log = syn.log
    assert log["x"].shape[1] == 6 and log["seen_markers"].shape == (len(log["t"]), 3)
    np.testing.assert_array_equal(log["x"][:, :2], res.log["x"])  # marker 1 is the tip
    np.testing.assert_allclose(log["x_d"][:, :2], res.log["x_d"], atol=1e-9)  # the same desired path
    fs = feature_summary(log["t"], log["x"], log["x_d"], log["seen_markers"], log["w"], syn.setup.trajectory.period)
    assert fs["rms_error_last_period_per_feature"][0] == pytest.approx(summary["rms_error_last_period"], rel=1e-9)


def test_image_figure_draws_every_markers_path_and_desired_path(runs):
    _, _, syn = runs
    fig = plots.plot_image(syn)
    x, xm, seen = syn.log["x"], syn.log["x_meas"], syn.log["seen_markers"] > 0
    for i in range(3):
        (ln,) = [ln for ln in _lines(fig, style.MARKERS[i]) if len(ln.get_xdata()) == len(x)]
        got = np.c_[ln.get_xdata(), ln.get_ydata()]
        np.testing.assert_allclose(got[seen[:, i]], xm[seen[:, i], 2 * i:2 * i + 2])
        assert np.all(np.isnan(got[~seen[:, i]]))
    desired = _lines(fig, style.DESIRED, "--")
    assert len(desired) == 3
    tr = syn.setup.trajectory
    path = tr.sample(np.linspace(0.0, tr.span, 200), 1.0)
    for i, ln in enumerate(desired):
        np.testing.assert_allclose(np.c_[ln.get_xdata(), ln.get_ydata()], path[:, 2 * i:2 * i + 2])
    texts = "\n".join(t.get_text() for t in fig.legends[0].get_texts()) if fig.legends else \
        "\n".join(t.get_text() for t in fig.axes[0].get_legend().get_texts())
    assert "marker 1 (tip), measured" in texts and "marker 3, measured" in texts and "3 markers" in fig.axes[0].get_title()


def test_error_figure_has_each_markers_error_and_its_rms(runs):
    _, _, syn = runs
    fig = plots.plot_error(syn)
    e = np.linalg.norm((syn.log["x"] - syn.log["x_d"]).reshape(len(syn.log["t"]), 3, 2), axis=2)
    seen = syn.log["seen_markers"] > 0
    for i in range(3):
        (ln,) = _lines(fig, style.MARKERS[i])
        y = np.asarray(ln.get_ydata(), float)
        np.testing.assert_allclose(y[seen[:, i] & (e[:, i] > 1e-8)], e[seen[:, i] & (e[:, i] > 1e-8), i])
    fs = feature_summary(syn.log["t"], syn.log["x"], syn.log["x_d"], seen, syn.log["w"], syn.setup.trajectory.period)
    title = fig._suptitle.get_text()
    for i, v in enumerate(fs["rms_error_last_period_per_feature"]):
        assert f"{i + 1}: {v:.3g}" in title


def test_orientation_figure_against_the_desired_one(runs):
    _, _, syn = runs
    fig = plots.plot_orientation(syn)
    (d,) = _lines(fig, style.DESIRED, "--")
    np.testing.assert_allclose(d.get_ydata(), np.degrees(np.unwrap(orientation(syn.log["x_d"]))))
    fs = feature_summary(syn.log["t"], syn.log["x"], syn.log["x_d"], syn.log["seen_markers"], syn.log["w"],
                         syn.setup.trajectory.period)["orientation_error_deg_last_period"]
    title = fig._suptitle.get_text()
    assert f"RMS {fs['rms']:.3g}°" in title and f"max {fs['max']:.3g}°" in title
    # the desired orientation turns by the pattern's ±20° once w = 1 (the rest angle of 1 -> 2 is 11.3°)
    late = syn.log["w"] >= 1
    rest = np.degrees(np.arctan2(0.05, 0.25))
    assert np.ptp(np.asarray(d.get_ydata())[late]) == pytest.approx(40.0, abs=0.2)
    assert np.asarray(d.get_ydata())[0] == pytest.approx(rest, abs=1e-9)


def test_save_figures_adds_orientation_for_several_markers_and_not_for_one(runs, tmp_path):
    res, _, syn = runs
    names = [p.name for p in plots.save_figures(syn, tmp_path / "m3")]
    assert names == ["paths.png", "image.png", "error.png", "orientation.png", "depth.png", "lyapunov.png",
                     "camera_view.png", "camera_view.gif"]
    for n in names:
        with Image.open(tmp_path / "m3" / n) as im:
            im.verify()
    one = [p.name for p in plots.save_figures(res, tmp_path / "m1")]
    assert "orientation.png" not in one and len(one) == 7


def test_camera_view_shows_every_marker_and_its_x_d(runs):
    _, _, syn = runs
    view = plots._CameraView(syn)
    t = 12.0
    view.update(t)
    k = int(np.searchsorted(syn.log["t"], t + 1e-9, side="right") - 1)
    xd = syn.log["x_d"][k]
    np.testing.assert_allclose(np.c_[view.xd_mark.get_xdata(), view.xd_mark.get_ydata()], xd.reshape(3, 2))
    others = np.vstack([np.c_[ln.get_xdata(), ln.get_ydata()] for ln in view.others])  # markers 2, 3 in order
    np.testing.assert_allclose(others, syn.log["x"][k, 2:].reshape(2, 2))  # both seen at 12 s
    assert "3 of 3 markers" in view.status.get_text()


def test_a_marker_out_of_view_is_drawn_dotted_and_a_never_seen_run_says_so(runs):
    _, _, syn = runs
    from types import SimpleNamespace

    log = dict(syn.log)
    sm = log["seen_markers"].copy()
    t = log["t"]
    sm[(t > 10) & (t < 12), 2] = 0
    log["seen_markers"] = sm
    fig = plots.plot_error(SimpleNamespace(setup=syn.setup, log=log))
    dotted = _lines(fig, style.MARKERS[2], ":")
    assert len(dotted) == 1 and np.isfinite(np.asarray(dotted[0].get_ydata())[(t > 10.1) & (t < 11.9)]).all()
    log["seen_markers"] = np.zeros_like(sm)
    log["seen"] = np.zeros_like(log["seen"])
    fig = plots.plot_image(SimpleNamespace(setup=syn.setup, log=log))
    assert "never saw a marker" in "\n".join(t.get_text() for t in fig.axes[0].texts)
    plots.plot_orientation(SimpleNamespace(setup=syn.setup, log=log))  # no window: no statistics, no crash


def test_paths_figure_draws_every_markers_desired_path_and_the_markers(runs):
    """m > 1: each marker's desired path carried onto the plane (three pieces), and markers 2, 3 from r_markers."""
    _, _, syn = runs
    fig = plots.plot_paths(syn)
    ax = fig.axes[0]
    desired = [ln for ln in ax.get_lines() if to_rgba(ln.get_color()) == to_rgba(style.DESIRED)]
    assert len(desired) == 1
    xy = np.c_[desired[0].get_xdata(), desired[0].get_ydata()]
    assert np.isnan(xy[:, 0]).sum() == 2  # three paths, split by NaN rows
    s = syn.setup
    tr = s.trajectory
    x3 = tr.sample(np.linspace(0.0, tr.span, 120), 1.0)[:, 4:6]
    on_plane = np.array([s.camera.backproject_to_plane(x, s.plane_point, s.plane_normal)[:2] for x in x3])
    np.testing.assert_allclose(xy[-120:], on_plane)
    R = syn.log["r_markers"].reshape(len(syn.log["t"]), 3, 3)
    for i in (1, 2):
        (ln,) = [ln for ln in ax.get_lines() if to_rgba(ln.get_color()) == to_rgba(style.MARKERS[i])]
        np.testing.assert_allclose(np.c_[ln.get_xdata(), ln.get_ydata()], R[:, i, :2])
