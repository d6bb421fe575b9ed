"""Tests of rfc.plots: the figure files, the camera GIF and the odd runs (never seen, short log).

Each test runs a short simulation of the paper's experiment (module-scoped fixtures,
about 2 s of simulated time each), so the module stays fast.
"""

import sys
import types

import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from PIL import Image

from rfc import plots, style
from rfc.experiments import paper_config, simulate, with_changes

PNGS = ("paths.png", "image.png", "error.png", "depth.png", "lyapunov.png", "camera_view.png")
START_IN_VIEW = [-0.6, 1.8]  # rad: the SCARA pose that puts the tip on the sensor at t = 0


@pytest.fixture(scope="module")
def outside_run():
    """The paper's start (tip outside the view) for 0.5 s: the camera never sees the tip (it enters at 0.64 s)."""
    return simulate(paper_config(), duration=0.5)


@pytest.fixture(scope="module")
def seen_run():
    """Tip on the sensor from t = 0, 4 s: image feedback acts (modes 3, then 2 once the 0.1 s fade is over)."""
    return simulate(with_changes(paper_config(), {"start": {"q": START_IN_VIEW}, "cartesian": {"fade_s": 0.1}}),
                    duration=4.0)


@pytest.fixture(scope="module")
def diverged_run():
    """A run that the simulator stops after a few ms (a joint-speed bound far below the motion's)."""
    return simulate(with_changes(paper_config(), {"sim": {"max_joint_speed": 0.05}}), duration=2.0)


def _rgba_set(colors) -> set:
    return {tuple(np.round(c, 4)) for c in np.atleast_2d(colors)}


def _mode_rgba(code: int) -> tuple:
    return tuple(np.round(to_rgba(style.MODES[code][1]), 4))


def _texts(fig: Figure) -> str:
    return "\n".join(t.get_text() for t in fig.findobj(lambda a: hasattr(a, "get_text") and callable(a.get_text)))


def test_save_figures_writes_valid_files(outside_run, tmp_path):
    res, summary = outside_run
    out = tmp_path / "figs"
    paths = plots.save_figures(res, out)
    assert [p.name for p in paths] == [*PNGS[:-1], "camera_view.png", "camera_view.gif"]
    for p in paths:
        assert p.is_file() and p.parent == out
        assert 5_000 < p.stat().st_size < 3_000_000, (p.name, p.stat().st_size)
        with Image.open(p) as im:
            im.verify()
        with Image.open(p) as im:
            assert im.format == ("GIF" if p.suffix == ".gif" else "PNG")
            w, h = im.size
            assert 300 <= w <= 2600 and 300 <= h <= 1800, (p.name, im.size)
    # ~150 dpi paper figures are larger than the GIF's frames
    with Image.open(out / "paths.png") as im:
        assert im.size[0] > 1000
    # atomic writes leave no temporary files behind
    assert sorted(f.name for f in out.iterdir()) == sorted(p.name for p in paths)


def test_gif_is_animated_palette_and_frames_differ(outside_run, tmp_path):
    res, _ = outside_run
    p = plots.camera_gif(res, tmp_path / "cam.gif", fps=10, every_s=0.1)
    with Image.open(p) as im:
        assert im.n_frames == 6  # t = 0, 0.1, ..., 0.5 s
        assert im.info.get("duration") == 100  # 10 fps
        assert im.mode == "P"  # (Pillow reads the later frames of a GIF back as RGB)
        frames = []
        for k in range(im.n_frames):
            im.seek(k)
            frames.append(np.asarray(im.convert("RGB"), dtype=int))
    assert all(f.shape == frames[0].shape for f in frames)
    assert all(np.any(a != b) for a, b in zip(frames, frames[1:]))  # the time stamp changes at least


def test_gif_frame_cap_and_the_seen_trail(seen_run, tmp_path):
    res, _ = seen_run
    p = plots.camera_gif(res, tmp_path / "cam.gif", every_s=0.01, max_frames=12)
    with Image.open(p) as im:
        assert 2 <= im.n_frames <= 12
        im.seek(0)
        first = np.asarray(im.convert("RGB"), dtype=int)
        im.seek(im.n_frames - 1)
        last = np.asarray(im.convert("RGB"), dtype=int)
    green = np.array([int(style.MODES[2][1][i:i + 2], 16) for i in (1, 3, 5)])
    # the GIF palette (256 colours for the whole animation) may move the green by up to ~50
    near = lambda img: int(np.sum(np.abs(img - green).sum(axis=-1) < 60))  # noqa: E731
    assert near(last) > near(first) + 10  # the vision-only trail (short: the tip settles fast) is drawn by the end


def test_paths_tip_colours_are_the_logged_modes(outside_run, seen_run):
    for (res, _), expect in ((outside_run, {1}), (seen_run, {2, 3})):
        assert set(np.unique(res.log["mode"]).astype(int)) == expect
        fig = plots.plot_paths(res)
        cols = set()
        for lc in fig.findobj(LineCollection):
            cols |= _rgba_set(lc.get_colors())
        assert {_mode_rgba(c) for c in expect} <= cols
        others = {_mode_rgba(c) for c in style.MODES if c not in expect}
        assert not (cols & others), "a mode that never occurred is drawn"
    fig = plots.plot_paths(outside_run[0])
    assert _mode_rgba(1) in {c for lc in fig.findobj(LineCollection) for c in _rgba_set(lc.get_colors())}


def test_never_seen_run_image_figure(outside_run):
    res, summary = outside_run
    assert summary["entered_view_s"] is None and not np.any(res.log["seen"] > 0)
    fig = plots.plot_image(res)
    fig.canvas.draw()
    assert "never saw the tip" in _texts(fig)
    # nothing measured, so no mode-coloured image path
    assert not any(len(lc.get_segments()) for lc in fig.findobj(LineCollection))
    for f in (plots.plot_error, plots.plot_depth, plots.plot_lyapunov):
        f(res).canvas.draw()


def test_seen_run_image_path_is_coloured_where_seen(seen_run):
    res, summary = seen_run
    assert summary["entered_view_s"] == 0.0
    fig = plots.plot_image(res)
    segs = [s for lc in fig.findobj(LineCollection) for s in lc.get_segments()]
    pts = np.vstack(segs)
    np.testing.assert_allclose(pts[0], res.log["x_meas"][0])
    u0, u1, v0, v1 = res.setup.camera.sensor
    assert np.all((pts[:, 0] >= u0) & (pts[:, 0] <= u1) & (pts[:, 1] >= v0) & (pts[:, 1] <= v1))
    assert fig.axes[0].yaxis_inverted()  # v points down


def test_lyapunov_figure_reports_the_largest_increase(seen_run, outside_run):
    for res, _ in (seen_run, outside_run):
        dV = np.diff(res.log["V"]) / res.log["V"][0]
        text = _texts(plots.plot_lyapunov(res))
        assert f"{dV.max():.3g}".replace("-", "\u2212") in text
        assert ("V never increased" in text) == (dV.max() <= 0)


def test_diverged_run_says_so(diverged_run, tmp_path):
    res, summary = diverged_run
    assert summary["diverged"] and len(res.log["t"]) < 100
    paths = plots.save_figures(res, tmp_path)
    assert len(paths) == 7
    for f in (plots.plot_paths, plots.plot_image, plots.plot_error, plots.plot_depth, plots.plot_lyapunov):
        assert "stopped early" in _texts(f(res))
    with Image.open(tmp_path / "camera_view.gif") as im:
        assert im.n_frames >= 2  # start and end, even though the run lasted ~10 ms


@pytest.mark.parametrize("n", [0, 1])
def test_very_short_logs_do_not_crash(outside_run, tmp_path, n):
    res, _ = outside_run
    run = types.SimpleNamespace(setup=res.setup, log={k: v[:n] for k, v in res.log.items()})
    paths = plots.save_figures(run, tmp_path)
    assert all(p.is_file() for p in paths)
    if n == 0:
        assert "no logged samples" in _texts(plots.plot_error(run))


def test_lyapunov_is_computed_when_the_log_lacks_it(outside_run):
    res, _ = outside_run
    log = {k: v for k, v in res.log.items() if k not in ("V", "V_terms")}
    fig = plots.plot_lyapunov(types.SimpleNamespace(setup=res.setup, log=log))
    dV = np.diff(res.log["V"]) / res.log["V"][0]
    assert f"{dV.max():.3g}".replace("-", "\u2212") in _texts(fig)


def test_atomic_write_keeps_the_old_file_on_failure(tmp_path):
    target = tmp_path / "paths.png"
    target.write_bytes(b"old")

    def broken(tmp):
        with open(tmp, "wb") as f:
            f.write(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        plots._atomic(target, broken)
    assert target.read_bytes() == b"old"
    assert [f.name for f in tmp_path.iterdir()] == ["paths.png"]


def test_no_pyplot_figures_are_left_open(outside_run):
    res, _ = outside_run
    before = sys.modules.get("matplotlib.pyplot")
    n_before = len(before.get_fignums()) if before else 0
    figs = [plots.plot_paths(res), plots.plot_image(res), plots.camera_frame(res)]
    assert all(isinstance(f, Figure) for f in figs)
    after = sys.modules.get("matplotlib.pyplot")
    assert after is None or len(after.get_fignums()) == n_before
