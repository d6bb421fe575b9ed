"""Figures that read right (issue #17, item 6): every figure of every shipped example is opened,
its PNG size checked against the cap, and no legend may cover a data line.

The examples are every experiment TOML shipped in rfc/experiments/ that is not a sweep file, so an
arm added there later is covered without touching this file. Each runs for a short time
(:data:`DURATION`); the overlap test uses matplotlib's own bounding boxes: each legend's
``get_window_extent()`` against the display-space paths of every line and line collection,
clipped to its axes.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.lines import Line2D
from PIL import Image

from rfc import plots
from rfc.experiments import COMPARISONS, paper_config, simulate, with_changes
from rfc.sweep import is_sweep_file

EXPERIMENTS = Path(plots.__file__).parent / "experiments"
EXAMPLES = sorted(p.stem for p in EXPERIMENTS.glob("*.toml") if not is_sweep_file(p))
DURATION = 1.5  # s of simulated time per example: the tip moves, the figures have every element
MIN_FONT_PT = 6.0


def _figures(run):
    for name, func in plots.FIGURES.items():
        yield name, getattr(plots, func)(run)
    yield "camera_view.png", plots.camera_frame(run)


def _png_size(fig) -> tuple[int, int]:
    """The size (px) of the PNG that rfc.plots writes (bbox_inches="tight", pad 0.05 in), from the
    tight bounding box of the last draw (one draw per figure keeps the test within its budget)."""
    bb = fig.get_tightbbox(fig.canvas.get_renderer())
    return (int(round((bb.width + 0.1) * plots.DPI)), int(round((bb.height + 0.1) * plots.DPI)))


def test_the_size_is_that_of_the_written_png(tmp_path):
    fig = plots._figure(5, 3)
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1], label="a line")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.canvas.draw()
    w, h = _png_size(fig)
    plots._save_fig(fig, tmp_path / "f.png")
    with Image.open(tmp_path / "f.png") as im:
        assert abs(im.size[0] - w) <= 3 and abs(im.size[1] - h) <= 3, (im.size, (w, h))


def _display_points(artist) -> list[np.ndarray]:
    """The artist's paths in display coordinates, densified to about one point per 2 px."""
    if isinstance(artist, Line2D):
        if artist.get_linestyle() in ("None", "none", " ", "") or not len(artist.get_xdata()):
            paths = []  # markers only: not a line
        else:
            paths = [artist.get_transform().transform_path(artist.get_path())]
    else:
        tr = artist.get_transform()
        paths = [tr.transform_path(p) for p in artist.get_paths()]
    out = []
    for p in paths:
        v = np.asarray(p.vertices, float)
        a, b = v[:-1], v[1:]
        ok = np.isfinite(a).all(1) & np.isfinite(b).all(1)
        a, b = a[ok], b[ok]
        if not len(a):
            continue
        k = int(min(50, max(2, math.ceil(np.max(np.linalg.norm(b - a, axis=1)) / 2.0))))
        f = np.linspace(0.0, 1.0, k)[None, :, None]
        out.append((a[:, None, :] + f * (b - a)[:, None, :]).reshape(-1, 2))
    return out


def legend_overlaps(fig) -> list[str]:
    """Every (legend, line) pair where a visible part of a data line lies inside a legend's box
    (from the figure's last draw)."""
    legends = [lg for lg in fig.legends] + [a.get_legend() for a in fig.axes if a.get_legend() is not None]
    boxes = [(lg, lg.get_window_extent()) for lg in legends if lg.get_visible()]
    found = []
    for ax in fig.axes:
        clip = ax.get_window_extent()
        artists = [ln for ln in ax.lines if ln.get_visible()]
        artists += [c for c in ax.collections if isinstance(c, LineCollection) and c.get_visible()]
        for art in artists:
            for pts in _display_points(art):
                inside_axes = ((pts[:, 0] >= clip.x0) & (pts[:, 0] <= clip.x1)
                               & (pts[:, 1] >= clip.y0) & (pts[:, 1] <= clip.y1))
                pts = pts[inside_axes]
                for lg, bb in boxes:
                    hit = ((pts[:, 0] > bb.x0 + 1) & (pts[:, 0] < bb.x1 - 1)
                           & (pts[:, 1] > bb.y0 + 1) & (pts[:, 1] < bb.y1 - 1))
                    if hit.any():
                        found.append(f"legend {[t.get_text() for t in lg.get_texts()][:3]} covers "
                                     f"{art.get_label() or type(art).__name__} of '{ax.get_title()}'")
    return found


def _small_fonts(fig) -> list[str]:
    return [f"{t.get_text()[:40]!r} at {t.get_fontsize():.1f} pt" for t in fig.findobj(
        lambda a: hasattr(a, "get_fontsize") and hasattr(a, "get_text") and a.get_visible())
        if t.get_text().strip() and t.get_fontsize() < MIN_FONT_PT]


def test_the_checker_finds_a_legend_on_a_line_and_none_beside_it():
    """The overlap test can fail: a legend put on a line is found, the same legend beside the axes is not."""
    fig = plots._figure(5, 3)
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1], label="diagonal")
    ax.plot([0, 1], [0.9, 0.9], label="near the top")
    ax.legend(loc="upper right")
    fig.canvas.draw()
    assert legend_overlaps(fig), "a legend in the upper right covers the line at y = 0.9"
    ax.get_legend().remove()
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.canvas.draw()
    assert legend_overlaps(fig) == []


@pytest.fixture(scope="module", params=EXAMPLES)
def example_run(request):
    res, summary = simulate(EXPERIMENTS / f"{request.param}.toml", duration=DURATION, quiet=True)
    return request.param, res


def test_every_figure_of_every_shipped_example_reads_right(example_run):
    name, res = example_run
    problems = []
    for fname, fig in _figures(res):
        fig.canvas.draw()  # once: the size, the legends' and the lines' boxes all come from this draw
        w, h = _png_size(fig)
        if w > plots.MAX_PX[0] or h > plots.MAX_PX[1] or w < 400 or h < 300:
            problems.append(f"{fname}: {w}x{h} px, outside 400x300 .. {plots.MAX_PX[0]}x{plots.MAX_PX[1]}")
        problems += [f"{fname}: {p}" for p in legend_overlaps(fig)]
        problems += [f"{fname}: text {p} (< {MIN_FONT_PT} pt)" for p in _small_fonts(fig)]
    assert not problems, f"{name}:\n" + "\n".join(problems)


def test_paths_are_drawn_as_the_camera_sees_them_when_the_tip_leaves_the_plane(example_run):
    """For an arm whose tip leaves the motion plane (6-, 7-DoF), the tip path drawn on paths.png is
    the tip carried onto the plane along the true camera's ray: its image through the true camera is
    the tip's own logged image x. A planar arm is drawn from above (the x, y of the tip)."""
    name, res = example_run
    s = res.setup
    n = np.asarray(s.plane_normal, float) / np.linalg.norm(s.plane_normal)
    tip = np.asarray(res.log["r_t"], float)
    off = np.max(np.abs((tip - np.asarray(s.plane_point)) @ n))
    fig = plots.plot_paths(res)
    segs = [c for c in fig.axes[1].collections if isinstance(c, LineCollection)]
    first, last = segs[0].get_segments()[0][0], segs[-1].get_segments()[-1][-1]
    if off <= plots.OFF_PLANE_M:
        assert np.allclose(first, tip[0, :2]) and np.allclose(last, tip[-1, :2])
        assert "seen from above" in fig._suptitle.get_text()
        return
    assert "as the true camera sees it" in fig._suptitle.get_text()
    assert abs(n[2]) > 0.999, "the shipped motion planes are horizontal"
    x = np.asarray(res.log["x"], float)[:, :2]  # the tip's image (marker 1 of m: x is (N, 2m))
    for drawn, k in ((first, 0), (last, -1)):
        img, _ = s.camera.project(np.array([drawn[0], drawn[1], s.plane_point[2]]))
        assert np.allclose(img, x[k], atol=1e-9), (img, x[k])  # on the tip's ray: the tip's own image
    above, _ = s.camera.project(np.array([tip[0, 0], tip[0, 1], s.plane_point[2]]))
    assert np.linalg.norm(above - x[0]) > 1e-3, "seen from above, the start would be drawn elsewhere"


def test_the_comparison_figure_keeps_its_legend_off_every_line():
    """comparison.png once covered the image-only line with its legend (issue #17)."""
    runs = {}
    for name, (_, changes) in COMPARISONS.items():
        runs[name] = simulate(with_changes(paper_config(), changes), duration=DURATION)[0]
    fig = plots.plot_comparison(runs, "paper: image error of each variant")
    fig.canvas.draw()
    assert legend_overlaps(fig) == []
    w, h = _png_size(fig)
    assert w <= plots.MAX_PX[0] and h <= plots.MAX_PX[1]


@pytest.mark.parametrize("duration, zoom", [(8.0, True), (2.0, False)])
def test_error_enlarges_the_cartesian_start_only_when_it_is_short(duration, zoom):
    """The paper's tip is in the Cartesian-only mode until 0.64 s: 8 % of an 8 s run (enlarged on the
    left, up to past the entry into the view), 32 % of a 2 s run (not enlarged)."""
    res, s = simulate(paper_config(), duration=duration, quiet=True)
    fig = plots.plot_error(res)
    assert len(fig.axes) == (4 if zoom else 2)
    if zoom:
        t0, t1 = fig.axes[0].get_xlim()
        assert t0 == pytest.approx(0.0) and s["entered_view_s"] < t1 < 0.5 * duration
        assert fig.axes[1].get_xlim()[1] == pytest.approx(duration, abs=1e-3)
        first = plots._mode_runs(plots._Run(res).mode, np.ones(len(res.log["t"]), bool))[0]
        assert first[2] == 1  # the first segment is the Cartesian-only one


def test_lyapunov_draws_v_above_every_term():
    res, _ = simulate(paper_config(), duration=1.0, quiet=True)
    ax = plots.plot_lyapunov(res).axes[0]
    v = [ln for ln in ax.lines if ln.get_label().startswith("$V$")]
    terms = [ln for ln in ax.lines if ln.get_label().startswith("$") and ln not in v]
    assert len(v) == 1 and terms
    assert all(v[0].get_zorder() > t.get_zorder() for t in terms)
    assert all(t.get_linewidth() > v[0].get_linewidth() and t.get_alpha() < 1 for t in terms)
