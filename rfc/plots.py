"""Figures of a run and the camera-eye GIF (matplotlib, Agg, no pyplot).

Every function takes a *run*: any object with ``.setup`` (:class:`rfc.setup.Setup`)
and ``.log`` (the dict of arrays of :class:`rfc.simulation.Result`), i.e. an
in-memory ``Result`` or a :class:`rfc.results.LoadedRun`. ``V`` and ``V_terms``
are taken from the log when :func:`rfc.results.summarize` has added them, else
computed with :func:`rfc.monitor.lyapunov`.

* :func:`plot_paths`    – tool tip and flange in the motion plane (m), robot at start/end.
* :func:`plot_image`    – the tip's image path with the sensor and the regions (V, or px for a pixel camera).
* :func:`plot_error`    – image error |x − x_d| (the image unit) and the weight w against time (s).
* :func:`plot_depth`    – depth estimate Ẑ vs true depth Z (m); tool length |p̂| (mm).
* :func:`plot_lyapunov` – V of eq. (34), its six terms and the increments ΔV.
* :func:`plot_orientation` – for m >= 2 markers (issue #18): the image angle of marker 1 → 2 and x_d's, and
  their difference (deg); saved as orientation.png. With m > 1, plot_image and plot_error draw every marker
  (x, x_d of shape (N, 2m); ``seen_markers`` (N, m)); with m = 1 every figure is as before.
* :func:`camera_gif`    – animated image plane (Pillow, palette GIF).
* :func:`save_figures`  – all of the above into a folder, each file written atomically.
* :func:`plot_comparison` – the image errors of several runs of one config, overlaid.

Colours come from :mod:`rfc.style`: the tip's path is coloured by the ``mode``
signal (which feedback acts) everywhere. Image axes follow rfc.camera's
convention (u along world +x, v along world −y) and are drawn with v pointing
down, so an image looks like the motion plane seen from above.

Figures are :class:`matplotlib.figure.Figure` objects with their own Agg canvas:
nothing touches pyplot's global state, so nothing needs closing.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Polygon, Rectangle

from . import style
from .regions import superellipse_points, task_boundary_points

__all__ = [
    "plot_paths",
    "plot_image",
    "plot_error",
    "plot_depth",
    "plot_lyapunov",
    "plot_orientation",
    "camera_gif",
    "camera_frame",
    "save_figures",
    "plot_comparison",
    "FIGURES",
]

DPI = 150
#: file name -> figure function, in the order :func:`save_figures` writes them
FIGURES = {
    "paths.png": "plot_paths",
    "image.png": "plot_image",
    "error.png": "plot_error",
    "depth.png": "plot_depth",
    "lyapunov.png": "plot_lyapunov",
}
_NOTE_COLOUR = "#b00000"
_UNSEEN = "#9a9a9a"
_TERM_STYLE = {  # V_TERMS -> (label, colour)
    "kinetic": (r"$\frac{1}{2}\hat s^\top M \hat s$", "#e6ab02"),
    "P_O": (r"$P_O(x)$", style.EXTERNAL),
    "P_C": (r"$P_C(r)$", style.BOX),
    "theta_d": (r"$\frac{1}{2}\Delta\theta_d^\top L_d^{-1}\Delta\theta_d$", "#666666"),
    "theta_k": (r"$\frac{1}{2}\Delta\theta_k^\top L_k^{-1}\Delta\theta_k$", "#7570b3"),
    "theta_z": (r"$\frac{1}{2}\Delta\theta_z^\top L_z^{-1}\Delta\theta_z$", "#1b9e77"),
}


# --------------------------------------------------------------------------- helpers


def _figure(w: float, h: float) -> Figure:
    fig = Figure(figsize=(w, h), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


class _Run:
    """What every figure needs from a run, computed once (arrays over logged steps)."""

    def __init__(self, run):
        self.run = run
        self.setup = run.setup
        self.log = run.log
        log = self.log
        self.t = np.asarray(log.get("t", np.zeros(0)), float)
        self.n = len(self.t)
        self.T = float(self.t[-1]) if self.n else 0.0
        # m feature points (issue #18): x, x_d of shape (N, 2m); ``seen_markers`` (N, m) says which marker was
        # measured (absent: every marker as ``seen``); ``seen`` (N,) is the tip's (marker 1's when it is absent)
        x = np.asarray(log["x"]) if self.n and "x" in log else None
        self.m = (x.shape[1] // 2 if x is not None and x.ndim == 2
                  else int(getattr(self.setup.trajectory, "width", 2) or 2) // 2)
        if self.n and "seen_markers" in log:
            self.seen_m = np.asarray(log["seen_markers"]).reshape(self.n, -1) > 0
        else:
            self.seen_m = None
        if self.n and "seen" in log:
            self.seen = np.asarray(log["seen"]).reshape(self.n, -1)[:, 0] > 0
        elif self.seen_m is not None:
            self.seen = self.seen_m[:, 0].copy()
        else:
            self.seen = np.zeros(self.n, bool)
        if self.seen_m is None:
            self.seen_m = np.repeat(self.seen[:, None], self.m, axis=1)
        self.mode = np.nan_to_num(np.asarray(log["mode"], float), nan=0.0).astype(int) if self.n else np.zeros(0, int)
        idx = np.flatnonzero(self.seen)
        self.entered = float(self.t[idx[0]]) if idx.size else None
        full = np.flatnonzero(self.seen & (np.asarray(log.get("w", np.zeros(self.n))) >= 1.0 - 1e-12))
        self.w_full = float(self.t[full[0]]) if full.size else None
        summary = getattr(run, "summary", None) or {}
        self.error = getattr(run, "error", "") or summary.get("error") or ""
        self.name = self.setup.cfg.get("name", "run")
        self.unit = _unit(self.setup)

    @property
    def note(self) -> str:
        """A warning line for the figure when the run is short or stopped early."""
        if self.n == 0:
            return "the log is empty: nothing was logged"
        if self.error:
            e = self.error if len(self.error) <= 110 else self.error[:107] + "..."
            return f"run stopped early at t = {self.T:.3f} s: {e}"
        return ""

    def lyapunov(self) -> tuple[np.ndarray, np.ndarray]:
        if "V" in self.log and "V_terms" in self.log and len(self.log["V"]) == self.n:
            return np.asarray(self.log["V"], float), np.asarray(self.log["V_terms"], float)
        if self.n == 0:
            return np.zeros(0), np.zeros((0, 6))
        from .monitor import lyapunov

        return lyapunov(self.run)


def _add_note(fig: Figure, r: _Run, extra: str = "") -> None:
    text = "; ".join(s for s in (r.note, extra) if s)
    if text:
        fig.suptitle(text, fontsize=7.5, color=_NOTE_COLOUR)


def _empty(ax, msg: str) -> None:
    ax.text(0.5, 0.5, msg, transform=ax.transAxes, ha="center", va="center", fontsize=9, color=_NOTE_COLOUR,
            wrap=True)


def _num(v: float, fmt: str = "g") -> str:
    """A number with a typographic minus, as matplotlib draws tick labels."""
    return format(v, fmt).replace("-", "\u2212")


def _mode_colour(code: int) -> str:
    return style.MODES.get(int(code), ("", style.MODES[0][1]))[1]


def _mode_runs(mode: np.ndarray, valid: np.ndarray) -> list[tuple[int, int, int]]:
    """Index ranges [i0, i1) where ``valid`` holds and ``mode`` is constant, with their code."""
    m = np.where(valid, mode, -1)
    if m.size == 0:
        return []
    cut = np.flatnonzero(np.diff(m)) + 1
    starts = np.r_[0, cut]
    stops = np.r_[cut, m.size]
    return [(int(a), int(b), int(m[a])) for a, b in zip(starts, stops) if m[a] >= 0]


def _mode_collection(xy: np.ndarray, mode: np.ndarray, valid: np.ndarray | None = None, lw: float = 1.6,
                     **kw) -> tuple[LineCollection, list[int]]:
    """A LineCollection of ``xy`` (K, 2), one polyline per constant-mode run, coloured by mode.

    A run is extended by one point into the next run (when that point is valid) so
    that the path is unbroken where the mode changes. Returns the collection and the
    mode codes drawn.
    """
    valid = np.ones(len(xy), bool) if valid is None else valid
    segs, cols, codes = [], [], []
    for a, b, code in _mode_runs(mode, valid):
        stop = b + 1 if b < len(xy) and valid[b] else b
        seg = xy[a:stop]
        if len(seg) == 1:
            seg = np.vstack([seg, seg])
        segs.append(seg)
        cols.append(to_rgba(_mode_colour(code)))
        codes.append(code)
    lc = LineCollection(segs, colors=cols if cols else "k", linewidths=lw, capstyle="round", joinstyle="round", **kw)
    return lc, sorted(set(codes), key=lambda c: list(style.MODES).index(c) if c in style.MODES else 99)


def _mode_handles(codes) -> list[Line2D]:
    return [Line2D([], [], color=_mode_colour(c), lw=2, label="tip: " + style.MODES.get(c, (f"mode {c}",))[0])
            for c in codes]


def _unit(setup) -> str:
    """The image unit of the run's nominal camera ("V" for the PSD, "px" for a pixel camera): every axis label."""
    from .outcome import image_unit

    return image_unit(setup)[0]
def _kind(setup) -> str:
    """The trajectory's kind for a legend ("circle", "lissajous", ...; a Python object's class: "path")."""
    kind = str(getattr(setup.trajectory, "kind", "path") or "path")
    return "path" if kind.startswith("python") else kind


def _desired_circle(setup, n: int = 200) -> np.ndarray:
    tr = setup.trajectory
    return tr.sample(np.linspace(0.0, getattr(tr, "span", None) or tr.period, n), 1.0)  # the whole path


def _image_view(setup, margin: float = 0.2) -> tuple[tuple[float, float], tuple[float, float]]:
    """Axis limits: the sensor plus ``margin`` of its size on each side."""
    u0, u1, v0, v1 = setup.camera.sensor
    du, dv = margin * (u1 - u0), margin * (v1 - v0)
    return (u0 - du, u1 + du), (v0 - dv, v1 + dv)


def _decimate(n: int, k: int) -> np.ndarray:
    """About ``k`` indices spread over range(n), always with the first and the last."""
    if n == 0:
        return np.zeros(0, int)
    return np.unique(np.linspace(0, n - 1, min(n, k)).round().astype(int))


def _time_markers(ax, r: _Run, label: bool = True) -> None:
    if r.entered is not None and r.entered > r.t[0]:  # seen from the start: nothing to mark
        ax.axvline(r.entered, color=style.FOV, ls="--", lw=0.9,
                   label=f"tip enters the view ({r.entered:.2f} s)" if label else None)
    if r.w_full is not None:
        ax.axvline(r.w_full, color="#555555", ls="-.", lw=0.9,
                   label=f"w reaches 1 ({r.w_full:.2f} s)" if label else None)


def _shade_unseen(ax, r: _Run, label: bool = True) -> None:
    """Grey spans where the camera did not see the tip."""
    if r.n == 0:
        return
    first = True
    for a, b, _ in _mode_runs(np.zeros(r.n, int), ~r.seen):
        t1 = r.t[b] if b < r.n else r.t[-1]
        ax.axvspan(r.t[a], t1, color="#000000", alpha=0.06, lw=0,
                   label="tip not in view" if (label and first) else None)
        first = False


def _robot_points(setup, q) -> np.ndarray:
    """World positions (m): every joint origin of the plant, its flange, then the tool tip."""
    import pinocchio as pin

    plant = setup.plant
    model = plant.model
    data = model.createData()
    q = np.asarray(q, float)
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    pts = [data.oMi[j].translation.copy() for j in range(1, model.njoints)]
    for name in (setup.known.flange, "tool_tip"):
        try:
            pts.append(data.oMf[plant.frame_id(name)].translation.copy())
        except Exception:  # a frame of that name may not exist in another model
            pass
    return np.array(pts)


# --------------------------------------------------------------------------- (a) paths


def _bounds(pts: list, pad_frac: float = 0.05, min_pad: float = 1e-3, aspect: float | None = None):
    """(lo, hi) of the points, padded; widened to ``aspect`` = width/height if given. None if no points."""
    good = [p[np.isfinite(p).all(1)] for p in pts if len(p)]
    good = [p for p in good if len(p)]
    if not good:
        return None
    allp = np.vstack(good)
    lo, hi = allp.min(0), allp.max(0)
    pad = pad_frac * max(hi - lo) + min_pad
    lo, hi = lo - pad, hi + pad
    if aspect:
        mid, size = (lo + hi) / 2, hi - lo
        if size[0] / size[1] < aspect:
            size[0] = aspect * size[1]
        else:
            size[1] = size[0] / aspect
        lo, hi = mid - size / 2, mid + size / 2
    return lo, hi


#: the largest PNG a figure may be (px at :data:`DPI`): wider figures are laid out smaller
MAX_PX = (2000, 1400)
#: a tip that leaves the motion plane by more than this (m) is drawn as the camera sees it
OFF_PLANE_M = 1e-3


def _via_camera(setup, pts: np.ndarray) -> np.ndarray:
    """World points (N, 3) carried onto the motion plane along the true camera's rays: (N, 2) x, y (m).

    A point on the plane stays where it is; a point above it moves to where the camera's
    ray through it meets the plane, so a path drawn this way has the shape its image has
    (the desired image circle carried onto the plane is then where the tracking tip is
    drawn). Points behind the camera, or on its plane, are NaN.
    """
    pts = np.asarray(pts, float).reshape(-1, 3)
    c = np.asarray(setup.camera.position, float)
    n = np.asarray(setup.plane_normal, float)
    n = n / np.linalg.norm(n)
    d = pts - c
    den = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = float((np.asarray(setup.plane_point, float) - c) @ n) / den
    out = c + lam[:, None] * d
    out[~(np.isfinite(lam) & (lam > 0))] = np.nan
    return out[:, :2]


def _hull(xy: np.ndarray) -> np.ndarray:
    """The convex hull of 2-D points, counter-clockwise (Andrew's monotone chain)."""
    pts = sorted(map(tuple, xy[np.isfinite(xy).all(1)]))
    if len(pts) < 3:
        return np.array(pts).reshape(-1, 2)

    def half(seq):
        out = []
        for p in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(reversed(pts))
    return np.array(lower[:-1] + upper[:-1])


def plot_paths(run) -> Figure:
    """Tool-tip and flange paths on the motion plane (x, y in m).

    Left: the whole scene; right: the working area enlarged (its extent is the
    dashed rectangle on the left). The tip's path is coloured by the ``mode``
    signal; shown are the true camera's FOV footprint on the plane, the Cartesian
    box of the flange (its constrained axes), the desired image circle carried onto
    the plane through the true camera, the start, and the robot (joint origins →
    flange → tip) at start and end.

    A planar arm (the tip stays on the plane) is drawn seen from above. When the tip
    leaves the plane by more than :data:`OFF_PLANE_M` (a 6- or 7-DoF arm), every point
    is drawn as the true camera sees it (:func:`_via_camera`, issue #17 item 6): seen
    from above, the desired circle carried onto the plane would lie away from where
    the tip tracks it, since the tip is not on the plane. The PNG stays within
    :data:`MAX_PX`.
    """
    r = _Run(run)
    s = r.setup
    notes = []
    n_hat = np.asarray(s.plane_normal, float) / np.linalg.norm(s.plane_normal)
    p0 = np.asarray(s.plane_point, float)
    tip3 = np.asarray(r.log["r_t"], float).reshape(-1, 3) if r.n else np.zeros((0, 3))
    with np.errstate(invalid="ignore"):
        off = float(np.nanmax(np.abs((tip3 - p0) @ n_hat))) if r.n and np.isfinite(tip3).any() else 0.0
    camera_view = off > OFF_PLANE_M

    def flat(pts3):
        pts3 = np.asarray(pts3, float).reshape(-1, 3)
        return _via_camera(s, pts3) if camera_view else pts3[:, :2]

    # --- geometry first (it sets the figure's shape)
    try:
        fp = s.camera.footprint(s.plane_point, s.plane_normal)[:, :2]
    except Exception as exc:  # noqa: BLE001 - unbounded footprint: say so, draw the rest
        fp = None
        notes.append(f"FOV footprint not drawn ({type(exc).__name__})")
    box = s.box
    c, h, mk = np.asarray(box.centre, float), np.asarray(box.half, float), box.mask > 0
    circ = []
    path = _desired_circle(s, 120)
    for i in range(path.shape[1] // 2):  # every feature point's desired path (m > 1: split by a NaN row)
        if i:
            circ.append(np.full(2, np.nan))
        for x in path[:, 2 * i:2 * i + 2]:
            try:
                circ.append(s.camera.backproject_to_plane(x, s.plane_point, s.plane_normal)[:2])
            except Exception:  # noqa: BLE001 - a ray that misses the plane
                pass
    circ = np.array(circ).reshape(-1, 2)
    # m > 1 markers (issue #18): the markers other than the tip, from the log's r_markers (N, 3m)
    feats = []
    if r.n and r.m > 1 and "r_markers" in r.log:
        rm = np.asarray(r.log["r_markers"], float).reshape(r.n, -1, 3)
        feats = [flat(rm[:, i]) for i in range(1, rm.shape[1])]
    robots = []
    if r.n:
        tip = flat(tip3)
        fl = flat(r.log["r"])
        q = np.asarray(r.log["q"], float)
        for k, (qq, col, lab) in enumerate(((q[0], "#aaaaaa", "robot at start"), (q[-1], "#333333", "robot at end"))):
            if (k == 0 or r.n > 1) and np.all(np.isfinite(qq)):
                robots.append((flat(_robot_points(s, qq)), col, lab + " (joints, flange, tip)"))
    else:
        tip = fl = np.zeros((0, 2))
    box_outline = None
    if mk[0] and mk[1]:
        if camera_view:  # the cuboid's outline as the camera sees it (its z extent when constrained)
            hz = h[2] if mk[2] else 0.0
            corners = np.array([[c[0] + a * h[0], c[1] + b * h[1], c[2] + e * hz]
                                for a in (-1, 1) for b in (-1, 1) for e in (-1, 1)])
            box_outline = _hull(_via_camera(s, corners))
        else:
            box_outline = np.array([[c[0] - h[0], c[1] - h[1]], [c[0] + h[0], c[1] - h[1]],
                                    [c[0] + h[0], c[1] + h[1]], [c[0] - h[0], c[1] + h[1]]])
    boxpts = box_outline if box_outline is not None else np.zeros((0, 2))
    zoom_pts = [boxpts, circ, tip, fl, *feats]
    over = _bounds([*(p for p, _, _ in robots), fp if fp is not None else np.zeros((0, 2))] + zoom_pts)
    if over is None:
        over = (np.array([-0.5, -0.5]), np.array([0.5, 0.5]))
    aspect = float(np.clip((over[1][0] - over[0][0]) / (over[1][1] - over[0][1]), 0.6, 1.6))
    zb = _bounds(zoom_pts, pad_frac=0.08, min_pad=2e-3, aspect=aspect)
    # the overview holds the enlarged area's dashed outline too, at the panels' shared aspect
    over = _bounds([np.array(over)] + ([np.array(zb)] if zb is not None else []), pad_frac=0.02, min_pad=0.0,
                   aspect=aspect)
    # --- the figure: two panels of the overview's shape, legend on the right, within MAX_PX
    legend_w = 3.0
    ph = min(3.9, (MAX_PX[0] / DPI - 0.3 - legend_w) / (2 * aspect + 0.35))
    pw = ph * aspect
    fig = _figure(2 * pw + legend_w + 0.7, ph + 1.0)
    ax, axz = fig.subplots(1, 2)
    both = (ax, axz)
    handles: list = []
    if fp is not None:
        for a in both:
            a.add_patch(Polygon(fp, closed=True, fill=False, ec=style.FOV, lw=1.0))
        handles.append(Line2D([], [], color=style.FOV, lw=1.0, label="camera's field of view on the plane"))
    for a in both:
        if box_outline is not None:
            a.add_patch(Polygon(box_outline, closed=True, fill=False, ec=style.BOX, lw=1.2))
        elif mk[0]:
            for v in (c[0] - h[0], c[0] + h[0]):
                a.axvline(v, color=style.BOX, lw=1.2)
        elif mk[1]:
            for v in (c[1] - h[1], c[1] + h[1]):
                a.axhline(v, color=style.BOX, lw=1.2)
    if mk[0] or mk[1]:
        names = ", ".join(n for n, m in zip("xyz", mk) if m)
        handles.append(Line2D([], [], color=style.BOX, lw=1.2, label=f"Cartesian box of the flange ({names})"))
    if len(circ):
        for a in both:
            a.plot(circ[:, 0], circ[:, 1], color=style.DESIRED, lw=1.0, ls="--", zorder=6)
        handles.append(Line2D([], [], color=style.DESIRED, lw=1.0, ls="--",
                              label="desired image path,\ncarried onto the plane"))
    if r.n:
        for a in both:
            a.plot(fl[:, 0], fl[:, 1], color=style.FLANGE, lw=1.0, alpha=0.9, zorder=3)
            lc, codes = _mode_collection(tip, r.mode, lw=1.8, zorder=4)
            a.add_collection(lc)
        handles.append(Line2D([], [], color=style.FLANGE, lw=1.0, label="flange path"))
        handles += _mode_handles(codes)
        for i, fp_i in enumerate(feats, start=1):
            for a in both:
                a.plot(fp_i[:, 0], fp_i[:, 1], color=_marker_colour(i), lw=1.1, zorder=3.5)
            handles.append(Line2D([], [], color=_marker_colour(i), lw=1.1, label=_marker_label(i) + " path"))
        for pts, col, lab in robots:
            for a in both:
                a.plot(pts[:, 0], pts[:, 1], "-o", color=col, lw=1.0, ms=3.0, mfc="white", mew=0.8, zorder=2.5)
            handles.append(Line2D([], [], color=col, lw=1.0, marker="o", ms=3.0, mfc="white", label=lab))
        for a in both:
            a.plot(*tip[0], marker="*", ms=10, color="k", mfc="#ffd700", mew=0.7, zorder=7, ls="none")
        handles.append(Line2D([], [], marker="*", ms=10, color="k", mfc="#ffd700", mew=0.7, ls="none",
                              label=f"tip at start (t = {r.t[0]:g} s)"))
    else:
        _empty(axz, "no logged samples")
    ax.set_xlim(over[0][0], over[1][0])
    ax.set_ylim(over[0][1], over[1][1])
    if zb is not None:
        axz.set_xlim(zb[0][0], zb[1][0])
        axz.set_ylim(zb[0][1], zb[1][1])
        ax.add_patch(Rectangle(zb[0], *(zb[1] - zb[0]), fill=False, ec="#777777", lw=0.7, ls=(0, (3, 2)), zorder=1))
    for a, title in ((ax, "whole scene"), (axz, "working area (dashed on the left)")):
        a.set_aspect("equal", adjustable="box")
        a.set_xlabel("x (m)")
        a.set_ylabel("y (m)")
        a.grid(True, lw=0.3, alpha=0.5)
        a.set_title(title, fontsize=9)
    fig.legend(handles=handles, fontsize=7, loc="outside right upper", frameon=False)
    if camera_view:
        fig.suptitle(f"Motion plane (z = {s.plane_point[2]:.3g} m) as the true camera sees it: every point carried "
                     f"onto the plane along the camera's ray\n(the tip leaves the plane by up to {100 * off:.3g} cm; "
                     "seen from above, its path would not match the circle it tracks in the image)", fontsize=9)
    else:
        fig.suptitle(f"Motion plane (z = {s.plane_point[2]:.3g} m), seen from above", fontsize=10)
    note = "; ".join(t for t in (r.note, *notes) if t)
    if note:
        fig.text(0.01, 0.005, note, fontsize=7, color=_NOTE_COLOUR, ha="left", va="bottom")
        fig.get_layout_engine().set(rect=(0, 0.04, 1, 0.96))
    return fig


# --------------------------------------------------------------------------- (b) image


def _draw_image_static(ax, s, final_xd=None, lw: float = 1.0, legend: list | None = None) -> None:
    """Sensor bounds, external/reference regions, desired circle (and the task region about ``final_xd``)."""
    reg = s.regions
    u0, u1, v0, v1 = s.camera.sensor
    ax.add_patch(Rectangle((u0, v0), u1 - u0, v1 - v0, fill=False, ec=style.FOV, lw=lw * 1.2))
    ext = superellipse_points(reg.x_E, reg.a, reg.n_E)
    ref = superellipse_points(reg.x_E, reg.kappa * reg.a, reg.n_E)
    ax.plot(ext[:, 0], ext[:, 1], color=style.EXTERNAL, lw=lw)
    ax.plot(ref[:, 0], ref[:, 1], color=style.REFERENCE, lw=lw)
    circ = _desired_circle(s)
    for i in range(circ.shape[1] // 2):  # every feature point's desired path (one for m = 1)
        ax.plot(circ[:, 2 * i], circ[:, 2 * i + 1], color=style.DESIRED, lw=lw, ls="--", zorder=5)
    c = np.asarray(s.trajectory.centre, float)
    ax.plot(c[0::2], c[1::2], marker="+", color=style.DESIRED, ms=7, mew=1.0, ls="none", zorder=5)
    if legend is not None:
        legend += [Line2D([], [], color=style.FOV, lw=lw * 1.2, label=f"sensor bounds ({_num(u0)} … {_num(u1)} × {_num(v0)} … {_num(v1)} {_unit(s)})"),
                   Line2D([], [], color=style.EXTERNAL, lw=lw, label=f"external region (10), $n_E$ = {reg.n_E}"),
                   Line2D([], [], color=style.REFERENCE, lw=lw,
                          label=f"reference region (11), $\\kappa_E$ = {reg.kappa:g}"),
                   Line2D([], [], color=style.DESIRED, lw=lw, ls="--", label=f"desired {_kind(s)}, centre $x_c$ (+)")]
    if final_xd is not None and np.all(np.isfinite(final_xd)):
        fx = np.asarray(final_xd, float).reshape(-1, 2)
        per = np.size(reg.xb_plus) == 2  # one task box of 2 half-widths, about each feature's x_d
        for i in range(len(fx) if per else 1):
            xb = (reg.xb_plus, reg.xb_minus) if per else (np.asarray(reg.xb_plus).reshape(-1, 2)[i],
                                                       np.asarray(reg.xb_minus).reshape(-1, 2)[i])
            tb = task_boundary_points(fx[i], *xb)
            ax.plot(tb[:, 0], tb[:, 1], color=style.TASK, lw=lw)
        if legend is not None:
            legend.append(Line2D([], [], color=style.TASK, lw=lw, label="task region (13) about the final $x_d$"))


def _image_axes(ax, s, margin: float = 0.2) -> None:
    (ul, uh), (vl, vh) = _image_view(s, margin)
    ax.set_xlim(ul, uh)
    ax.set_ylim(vh, vl)  # v points down: the image looks like the plane seen from above
    ax.set_aspect("equal")
    ax.set_xlabel(f"u ({_unit(s)})")
    ax.set_ylabel(f"v ({_unit(s)}), pointing down")


def plot_image(run) -> Figure:
    """The tip's image path (u, v in the image unit, V or px) with the sensor, the regions and the desired circle.

    The measured path (where the camera sees the tip) is coloured by mode; the true
    image of the tip while it is not seen is drawn grey and dotted, and the view is
    clipped a little beyond the sensor (that part of the path may lie far off it).
    """
    r = _Run(run)
    if r.m > 1:
        return _plot_image_markers(r)
    s = r.setup
    fig = _figure(7.4, 5.0)
    ax = fig.add_subplot()
    legend: list = []
    final_xd = np.asarray(r.log["x_d"][-1], float) if r.n else None
    _draw_image_static(ax, s, final_xd, legend=legend)
    _image_axes(ax, s)
    extra = ""
    if r.n:
        x = np.asarray(r.log["x"], float)
        unseen = ~r.seen
        if unseen.any():
            xu = np.where(unseen[:, None], x, np.nan)
            ax.plot(xu[:, 0], xu[:, 1], color=_UNSEEN, lw=1.0, ls=":", zorder=2)
            legend.append(Line2D([], [], color=_UNSEEN, lw=1.0, ls=":", label="true image while not seen"))
            (ul, uh), (vl, vh) = _image_view(s)
            off = unseen & ((x[:, 0] < ul) | (x[:, 0] > uh) | (x[:, 1] < vl) | (x[:, 1] > vh))
            if off.any():
                xo = x[unseen]
                extra = (f"view clipped at (u, v) ∈ [{_num(ul)}, {_num(uh)}] × [{_num(vl)}, {_num(vh)}] {r.unit}; "
                         "the true image of the unseen tip spans "
                         f"u ∈ [{_num(np.nanmin(xo[:, 0]), '.3g')}, {_num(np.nanmax(xo[:, 0]), '.3g')}], "
                         f"v ∈ [{_num(np.nanmin(xo[:, 1]), '.3g')}, {_num(np.nanmax(xo[:, 1]), '.3g')}] {r.unit}")
        if r.seen.any():
            xm = np.asarray(r.log["x_meas"], float)
            xm = np.where(np.isfinite(xm), xm, x)
            lc, codes = _mode_collection(xm, r.mode, r.seen, lw=1.5, zorder=4)
            ax.add_collection(lc)
            legend += _mode_handles(codes)
            i0 = int(np.flatnonzero(r.seen)[0])
            ax.plot(*xm[i0], marker="o", ms=6, mfc="none", mec="k", mew=0.8, ls="none", zorder=6)
            legend.append(Line2D([], [], marker="o", ms=6, mfc="none", mec="k", mew=0.8, ls="none",
                                 label=f"first seen ({r.entered:.2f} s)"))
        else:
            ax.text(0.5, 0.97, f"the camera never saw the tip (0–{r.T:.3g} s)", transform=ax.transAxes,
                    ha="center", va="top", fontsize=8.5, color=_NOTE_COLOUR,
                    bbox=dict(fc="white", ec="none", alpha=0.8))
        if np.all(np.isfinite(final_xd)):
            ax.plot(*final_xd, marker="x", ms=7, mew=1.5, color=style.DESIRED, ls="none", zorder=7)
            legend.append(Line2D([], [], marker="x", ms=7, mew=1.5, color=style.DESIRED, ls="none",
                                 label=f"$x_d$ at the end ({r.T:.3g} s)"))
    else:
        _empty(ax, "no logged samples")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_title("Image plane of the (true) camera", fontsize=10)
    ax.legend(handles=legend, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    if extra:
        fig.text(0.01, 0.005, extra, fontsize=6.5, color="#444444", ha="left", va="bottom")
        fig.get_layout_engine().set(rect=(0, 0.035, 1, 0.965))
    _add_note(fig, r)
    return fig


# --------------------------------------------------------------------------- (c) error


#: the start of the run is enlarged in error.png when what happens before the image term takes over
#: (Cartesian feedback, entry into the view) lasts less than this fraction of the run
ZOOM_FRACTION = 0.1


def _zoom_span(r: _Run) -> tuple[float, float] | None:
    """(t0, t1) of the start enlarged in error.png, or None when it is long enough to see.

    Enlarged when the first constant-mode segment (the Cartesian approach from outside
    the view, issue #17 item 6) lasts less than :data:`ZOOM_FRACTION` of the run; the
    span reaches on to 1.2 times the first step where only the image term acts when that
    is within the first half of the run, else to 2.5 times the first segment.
    """
    if r.n < 2:
        return None
    t0 = float(r.t[0])
    change = np.flatnonzero(r.mode != r.mode[0])
    if not change.size:
        return None
    key = float(r.t[change[0]])
    if key - t0 >= ZOOM_FRACTION * (r.T - t0):
        return None
    vision = np.flatnonzero(r.mode == 2)
    end = t0 + 2.5 * (key - t0)
    if vision.size and t0 + 1.2 * (r.t[vision[0]] - t0) <= t0 + 0.5 * (r.T - t0):
        end = max(end, t0 + 1.2 * float(r.t[vision[0]] - t0))
    return t0, min(r.T, end)


def plot_error(run) -> Figure:
    """|x − x_d| (the image unit, log scale, coloured by mode) and the weight w against time (s).

    When the Cartesian part of the run (before only the image term acts) is shorter
    than :data:`ZOOM_FRACTION` of it, a left column shows the start enlarged
    (:func:`_zoom_span`; the span is shaded on the right), so that segment can be
    seen (issue #17, item 6). The legend is beside the axes, never on the data.
    """
    r = _Run(run)
    if r.m > 1:
        return _plot_error_markers(r)
    span = _zoom_span(r)
    fig = _figure(8.8 if span else 7.6, 4.8)
    if span:
        gs = fig.add_gridspec(2, 2, height_ratios=[2.2, 1], width_ratios=[1, 2.3])
        axs = fig.add_subplot(gs[0, 0])
        ax = fig.add_subplot(gs[0, 1], sharey=axs)
        axsw = fig.add_subplot(gs[1, 0], sharex=axs)
        axw = fig.add_subplot(gs[1, 1], sharex=ax, sharey=axsw)
        axs.tick_params(labelbottom=False)
        ax.tick_params(labelbottom=False, labelleft=False)
        axw.tick_params(labelleft=False)
        panels = ((axs, axsw), (ax, axw))
    else:
        ax, axw = fig.subplots(2, 1, sharex=True, height_ratios=[2.2, 1])
        axs = axsw = None
        panels = ((ax, axw),)
    title = "Image error (true image of the tip, also where not seen)"
    if r.n:
        x = np.asarray(r.log["x"], float)
        xd = np.asarray(r.log["x_d"], float)
        err = np.linalg.norm(x - xd, axis=1)
        pos = err[np.isfinite(err) & (err > 0)]
        e_plot = np.maximum(err, pos.min() if pos.size else 1e-12)
        for k, (a, aw) in enumerate(panels):
            main = a is ax
            _shade_unseen(a, r, label=main)
            lc, codes = _mode_collection(np.column_stack([r.t, e_plot]), r.mode, lw=1.3)
            a.add_collection(lc)
            _time_markers(a, r, label=main)
            _time_markers(aw, r, label=False)
            _shade_unseen(aw, r, label=False)
            aw.plot(r.t, r.log["w"], color="k", lw=1.1)
        ax.set_xlim(r.t[0], max(r.T, r.t[0] + 1e-3))
        if span:
            axs.set_xlim(*span)
            for a in (ax, axw):
                a.axvspan(*span, color=style.MODES[1][1], alpha=0.10, lw=0,
                          label="enlarged on the left" if a is ax else None)
            axs.set_title(f"the first {span[1] - span[0]:.2g} s enlarged", fontsize=8)
        if pos.size:
            ax.set_yscale("log")
            ax.set_ylim(pos.min() / 1.5, pos.max() * 1.5)
        else:
            ax.set_ylim(-1, 1)
        period = r.setup.trajectory.period
        if r.w_full is not None and r.T - period >= r.w_full:
            last = (r.t >= r.T - period) & np.isfinite(err)
            rms = float(np.sqrt(np.mean(err[last] ** 2)))
            title += f"\nRMS over the last period ({period:.3g} s): {rms:.3g} {r.unit}"
        h, _ = ax.get_legend_handles_labels()
        ax.legend(handles=_mode_handles(codes) + h, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                  frameon=False)
    else:
        _empty(ax, "no logged samples")
    (axs or ax).set_ylabel(r"$|x - x_d|$" + f" ({r.unit})")
    fig.suptitle(title, fontsize=10)
    (axsw or axw).set_ylabel("weight $w$")
    axw.set_ylim(-0.05, 1.08)
    for a in (axsw, axw):
        if a is not None:
            a.set_xlabel("time (s)")
    for a in (ax, axw, axs, axsw):
        if a is not None:
            a.grid(True, lw=0.3, alpha=0.5)
    if r.note:
        fig.text(0.01, 0.005, r.note, fontsize=7, color=_NOTE_COLOUR, ha="left", va="bottom")
        fig.get_layout_engine().set(rect=(0, 0.04, 1, 0.96))
    return fig


# --------------------------------------------------------------------------- m feature points (issue #18)


def _points_of(run) -> int:
    """The feature points m of a run: the log's x is (N, 2m); an empty log: the trajectory's width / 2."""
    x = run.log.get("x") if hasattr(run.log, "get") else None
    if x is not None and np.ndim(x) == 2 and len(x):
        return int(np.shape(x)[1]) // 2
    return int(getattr(run.setup.trajectory, "width", 2) or 2) // 2


def _marker_colour(i: int) -> str:
    return style.MARKERS[i % len(style.MARKERS)]


def _marker_label(i: int) -> str:
    return f"marker {i + 1}" + (" (tip)" if i == 0 else "")


def _last_window(r: _Run):
    """Indices of the last period (rfc.features.last_period_window) and the period (s), or (None, period)."""
    from .features import last_period_window

    period = float(r.setup.trajectory.period)
    idx = last_period_window(r.t, r.seen_m, r.log["w"], period) if r.n else None
    return idx, period


def _plot_image_markers(r: _Run) -> Figure:
    """plot_image for m > 1: every marker's image path (solid where that marker is seen, grey dotted
    where not), the desired path of each (dashed), the pattern's outline at the end (true and desired)."""
    s = r.setup
    fig = _figure(7.6, 5.0)
    ax = fig.add_subplot()
    legend: list = []
    final_xd = np.asarray(r.log["x_d"][-1], float) if r.n else None
    _draw_image_static(ax, s, final_xd, legend=legend)
    _image_axes(ax, s)
    legend[3].set_label(f"desired {_kind(s)} of each marker, centres $x_c$ (+)")  # after sensor, external, reference
    if r.n:
        x = np.asarray(r.log["x"], float)
        xm = np.asarray(r.log["x_meas"], float) if "x_meas" in r.log else x
        xm = np.where(np.isfinite(xm), xm, x)
        any_unseen = False
        for i in range(r.m):
            seen = r.seen_m[:, i]
            xi, mi = x[:, 2 * i:2 * i + 2], xm[:, 2 * i:2 * i + 2]
            if (~seen).any():
                any_unseen = True
                xu = np.where(~seen[:, None], xi, np.nan)
                ax.plot(xu[:, 0], xu[:, 1], color=_UNSEEN, lw=0.9, ls=":", zorder=2)
            ms = np.where(seen[:, None], mi, np.nan)
            ax.plot(ms[:, 0], ms[:, 1], color=_marker_colour(i), lw=1.4, zorder=4)
            legend.append(Line2D([], [], color=_marker_colour(i), lw=1.4, label=_marker_label(i) + ", measured"))
        if any_unseen:
            legend.append(Line2D([], [], color=_UNSEEN, lw=0.9, ls=":", label="true image while not seen"))
        end = x[-1].reshape(-1, 2)
        if np.all(np.isfinite(end)):
            loop = np.vstack([end, end[:1]])
            ax.plot(loop[:, 0], loop[:, 1], color="k", lw=0.9, zorder=6)
            ax.plot(end[:, 0], end[:, 1], marker="o", ms=4, color="k", ls="none", zorder=6)
            legend.append(Line2D([], [], color="k", lw=0.9, marker="o", ms=4,
                                 label=f"the pattern at the end ({r.T:.3g} s)"))
        if np.all(np.isfinite(final_xd)):
            fd = final_xd.reshape(-1, 2)
            loop = np.vstack([fd, fd[:1]])
            ax.plot(loop[:, 0], loop[:, 1], color=style.DESIRED, lw=0.9, ls=":", zorder=7)
            ax.plot(fd[:, 0], fd[:, 1], marker="x", ms=6, mew=1.3, color=style.DESIRED, ls="none", zorder=7)
            legend.append(Line2D([], [], marker="x", ms=6, mew=1.3, color=style.DESIRED, ls=":", lw=0.9,
                                 label=f"$x_d$ at the end ({r.T:.3g} s)"))
        if not r.seen_m.any():
            ax.text(0.5, 0.97, f"the camera never saw a marker (0–{r.T:.3g} s)", transform=ax.transAxes,
                    ha="center", va="top", fontsize=8.5, color=_NOTE_COLOUR, bbox=dict(fc="white", ec="none", alpha=0.8))
    else:
        _empty(ax, "no logged samples")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_title(f"Image plane of the (true) camera: {r.m} markers", fontsize=10)
    ax.legend(handles=legend, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    _add_note(fig, r)
    return fig


def _plot_error_markers(r: _Run) -> Figure:
    """plot_error for m > 1: |x_i − x_d,i| of every marker (log scale; dotted where that marker is not
    seen) and the weight w against time; the title gives each marker's RMS over the last period."""
    fig = _figure(7.8, 4.8)
    ax, axw = fig.subplots(2, 1, sharex=True, height_ratios=[2.2, 1])
    title = f"Image error of each of the {r.m} markers (true image, also where not seen)"
    if r.n:
        from .features import feature_errors, rms_per_feature

        e = feature_errors(r.log["x"], r.log["x_d"])
        pos = e[np.isfinite(e) & (e > 0)]
        floor = pos.min() if pos.size else 1e-12
        _shade_unseen(ax, r)
        _shade_unseen(axw, r, label=False)
        for i in range(r.m):
            ei = np.maximum(e[:, i], floor)
            seen = r.seen_m[:, i]
            ax.plot(r.t, np.where(seen, ei, np.nan), color=_marker_colour(i), lw=1.2, label=_marker_label(i))
            if (~seen).any():
                ax.plot(r.t, np.where(~seen, ei, np.nan), color=_marker_colour(i), lw=0.9, ls=":")
        _time_markers(ax, r)
        _time_markers(axw, r, label=False)
        axw.plot(r.t, r.log["w"], color="k", lw=1.1)
        ax.set_xlim(r.t[0], max(r.T, r.t[0] + 1e-3))
        if pos.size:
            ax.set_yscale("log")
            ax.set_ylim(pos.min() / 1.5, pos.max() * 1.5)
        idx, period = _last_window(r)
        if idx is not None:
            rms = rms_per_feature(r.log["x"], r.log["x_d"], idx)
            title += (f"\nRMS over the last period ({period:.3g} s), {r.unit}: "
                      + ", ".join(f"{i + 1}: " + ("—" if v is None else f"{v:.3g}") for i, v in enumerate(rms)))
        h, _ = ax.get_legend_handles_labels()
        if any((~r.seen_m[:, i]).any() for i in range(r.m)):
            h.append(Line2D([], [], color="#555555", lw=0.9, ls=":", label="that marker not seen"))
        ax.legend(handles=h, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    else:
        _empty(ax, "no logged samples")
    ax.set_ylabel(r"$|x_i - x_{d,i}|$" + f" ({r.unit})")
    axw.set_ylabel("weight $w$")
    axw.set_ylim(-0.05, 1.08)
    axw.set_xlabel("time (s)")
    for a in (ax, axw):
        a.grid(True, lw=0.3, alpha=0.5)
    fig.suptitle(title, fontsize=10)
    if r.note:
        fig.text(0.01, 0.005, r.note, fontsize=7, color=_NOTE_COLOUR, ha="left", va="bottom")
        fig.get_layout_engine().set(rect=(0, 0.04, 1, 0.96))
    return fig


def plot_orientation(run) -> Figure:
    """For m >= 2 markers: the image angle of marker 1 → 2, atan2(Δv, Δu) (deg, unwrapped), of the true
    image and of x_d against time, and the size of their difference (deg, log scale; RMS and max over the
    last period in the title, :mod:`rfc.features`). Grey spans: the tip not in view; dotted: marker 1 or 2 not seen."""
    from .features import orientation, orientation_error_deg, orientation_error_stats

    r = _Run(run)
    fig = _figure(7.8, 4.8)
    ax, axe = fig.subplots(2, 1, sharex=True, height_ratios=[1.6, 1])
    title = "Orientation in the image of marker 1 → 2"
    if r.m < 2:
        _empty(ax, "one feature point: no orientation")
    elif r.n:
        x, xd = np.asarray(r.log["x"], float), np.asarray(r.log["x_d"], float)
        a, ad = orientation(x), orientation(xd)
        ok, okd = np.isfinite(a), np.isfinite(ad)
        a_deg = np.full(r.n, np.nan)
        ad_deg = np.full(r.n, np.nan)
        a_deg[ok] = np.degrees(np.unwrap(a[ok]))
        ad_deg[okd] = np.degrees(np.unwrap(ad[okd]))
        e = np.abs(orientation_error_deg(x, xd))
        fin = e[np.isfinite(e) & (e > 0)]
        e_plot = np.maximum(e, fin.min() if fin.size else 1e-12)
        both = r.seen_m[:, 0] & r.seen_m[:, 1]
        _shade_unseen(ax, r)
        _shade_unseen(axe, r, label=False)
        ax.plot(r.t, ad_deg, color=style.DESIRED, lw=1.1, ls="--", label="desired (of $x_d$)")
        ax.plot(r.t, np.where(both, a_deg, np.nan), color=_marker_colour(0), lw=1.3, label="true image, measured")
        if (~both).any():
            ax.plot(r.t, np.where(~both, a_deg, np.nan), color=_marker_colour(0), lw=0.9, ls=":",
                    label="true image, marker 1 or 2 not seen")
        axe.plot(r.t, np.where(both, e_plot, np.nan), color="k", lw=1.1)
        if (~both).any():
            axe.plot(r.t, np.where(~both, e_plot, np.nan), color="k", lw=0.8, ls=":")
        if fin.size:
            axe.set_yscale("log")
            axe.set_ylim(fin.min() / 1.5, fin.max() * 1.5)
        _time_markers(ax, r)
        _time_markers(axe, r, label=False)
        ax.set_xlim(r.t[0], max(r.T, r.t[0] + 1e-3))
        idx, period = _last_window(r)
        if idx is not None:
            st = orientation_error_stats(x, xd, idx)
            if st is not None:
                title += f"\nerror over the last period ({period:.3g} s): RMS {st['rms']:.3g}°, max {st['max']:.3g}°"
                axe.axvspan(r.t[idx[0]], r.t[idx[-1]], color="#000000", alpha=0.04, lw=0)
                axe.text(0.99, 0.95, "shaded: the last period", transform=axe.transAxes, ha="right", va="top",
                         fontsize=6.5, color="#555555")
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    else:
        _empty(ax, "no logged samples")
    ax.set_ylabel("angle of 1 → 2 (deg)")
    axe.set_ylabel("|error| (deg)")
    axe.set_xlabel("time (s)")
    for a_ in (ax, axe):
        a_.grid(True, lw=0.3, alpha=0.5)
    fig.suptitle(title, fontsize=10)
    _add_note(fig, r)
    return fig


# --------------------------------------------------------------------------- (d) depth and tool


def _tool_lengths(r: _Run, samples: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """Times (s) and |p̂| (m) of the tool estimate on ``samples`` decimated steps."""
    from .regressors import estimate_tool

    s = r.setup
    Pi0 = s.camera_nominal.projection_matrix
    p0 = np.asarray(s.cfg["tool"]["nominal_offset"], float)
    idx = _decimate(r.n, samples)
    th_k, th_z = np.asarray(r.log["theta_k"], float), np.asarray(r.log["theta_z"], float)
    out = np.full(len(idx), np.nan)
    prev = None
    for j, i in enumerate(idx):
        if not (np.all(np.isfinite(th_k[i])) and np.all(np.isfinite(th_z[i]))):
            continue
        key = (th_k[i].tobytes(), th_z[i].tobytes())
        if key == prev:  # frozen estimates (out of view): same answer
            out[j] = out[j - 1]
            continue
        prev = key
        try:
            p, _ = estimate_tool(s.kin, th_k[i], th_z[i], Pi0, p0)
            out[j] = float(np.linalg.norm(p))
        except Exception:  # noqa: BLE001 - a failed fit is a gap in the curve, not a crash
            pass
    return r.t[idx], out


def plot_depth(run) -> Figure:
    """Depth estimate Ẑ vs the true depth Z (m), and the tool length |p̂| (mm) vs true and nominal."""
    r = _Run(run)
    if r.m > 1 and r.n and np.ndim(r.log["Z"]) == 2 and np.shape(r.log["Z"])[1] == r.m:  # the stacked law's log
        return _plot_depth_markers(r)
    s = r.setup
    fig = _figure(8.6, 5.0)
    axz, axp = fig.subplots(2, 1, sharex=True)
    true_len = float(np.linalg.norm(s.truth.tool_offset))
    nom_len = float(np.linalg.norm(s.cfg["tool"]["nominal_offset"]))
    if r.n:
        Z = np.asarray(r.log["Z"], float)
        Zh = np.asarray(r.log["Z_hat"], float)
        _shade_unseen(axz, r)
        axz.plot(r.t, Z, color="k", lw=1.2, label="true depth $Z$ of the tip")
        if np.isfinite(Zh).any():
            axz.plot(r.t, Zh, color="#1f77b4", lw=2.2, alpha=0.8, label=r"estimate $\hat Z$ (while seen)")
            fin = Zh[np.isfinite(Zh)]
            axz.text(1.02, 0.0, f"$\\hat Z$: {fin[0]:.4f} → {fin[-1]:.4f} m\n$Z$ at the end: {Z[-1]:.4f} m",
                     transform=axz.transAxes, ha="left", va="bottom", fontsize=7)  # beside the data, not on it
        else:
            axz.text(0.5, 0.5, r"never seen: $\hat Z$ was never used or adapted", transform=axz.transAxes,
                     ha="center", va="center", fontsize=8.5, color=_NOTE_COLOUR)
        z0 = float(s.kin.Z_hat(s.q0, s.controller.theta_z0))
        axz.axhline(z0, color="#444444", lw=1.0, ls=":", zorder=5, label=rf"initial $\hat Z(0)$ = {z0:.3g} m")
        _time_markers(axz, r)
        axz.set_xlim(r.t[0], max(r.T, r.t[0] + 1e-3))

        tt, L = _tool_lengths(r)
        _shade_unseen(axp, r, label=False)
        axp.plot(tt, 1e3 * L, color="#1f77b4", lw=2.2, alpha=0.8, label=r"estimate $|\hat p|$ (least-squares fit)")
        if np.isfinite(L).any():
            fin = L[np.isfinite(L)]
            axp.text(1.02, 0.0, f"$|\\hat p|$: {1e3 * fin[0]:.3f} → {1e3 * fin[-1]:.3f} mm",
                     transform=axp.transAxes, ha="left", va="bottom", fontsize=7)
        _time_markers(axp, r, label=False)
    else:
        _empty(axz, "no logged samples")
    axp.axhline(1e3 * true_len, color="k", lw=1.2, label=f"true length ({1e3 * true_len:.1f} mm)")
    axp.axhline(1e3 * nom_len, color="#444444", lw=1.0, ls=":", zorder=5,
                label=f"nominal length ({1e3 * nom_len:.1f} mm)")
    axz.set_ylabel("depth (m)")
    axz.set_title("Depth and tool-length estimates", fontsize=10)
    axp.set_ylabel("tool length (mm)")
    axp.set_xlabel("time (s)")
    lo, hi = min(true_len, nom_len), max(true_len, nom_len)
    if r.n and np.isfinite(L).any():  # keep the estimate in view wherever it goes
        lo, hi = min(lo, float(np.nanmin(L))), max(hi, float(np.nanmax(L)))
    axp.set_ylim(1e3 * (lo - 0.15 * (hi - lo + 1e-3)), 1e3 * (hi + 0.15 * (hi - lo + 1e-3)))
    for a in (axz, axp):
        a.grid(True, lw=0.3, alpha=0.5)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    _add_note(fig, r)
    return fig


def _plot_depth_markers(r: _Run) -> Figure:
    """plot_depth for m > 1: each marker's true depth Z_a and estimate Ẑ_a (m; the log's Z, Z_hat of shape
    (N, m)), and the relative error (Ẑ_a − Z_a)/Z_a while that marker is seen (there is no single tool length
    to fit: each marker has its own offset in the stacked θ_k, θ_z)."""
    s = r.setup
    fig = _figure(8.6, 5.0)
    axz, axe = fig.subplots(2, 1, sharex=True)
    if r.n:
        Z = np.asarray(r.log["Z"], float).reshape(r.n, -1)
        Zh = np.asarray(r.log["Z_hat"], float).reshape(r.n, -1)
        _shade_unseen(axz, r)
        _shade_unseen(axe, r, label=False)
        z0 = np.atleast_1d(s.kin.Z_hat(s.q0, s.controller.theta_z0))
        text = []
        for i in range(r.m):
            c = _marker_colour(i)
            axz.plot(r.t, Z[:, i], color=c, lw=0.9, ls="--", label=f"true $Z$ of {_marker_label(i)}")
            if np.isfinite(Zh[:, i]).any():
                axz.plot(r.t, Zh[:, i], color=c, lw=2.0, alpha=0.8, label=rf"estimate $\hat Z$ of marker {i + 1}")
                rel = (Zh[:, i] - Z[:, i]) / Z[:, i]
                axe.plot(r.t, 1e2 * rel, color=c, lw=1.4, label=_marker_label(i))
                fin = Zh[np.isfinite(Zh[:, i]), i]
                text.append(f"{i + 1}: {fin[0]:.3f} → {fin[-1]:.3f} m (true {Z[-1, i]:.3f}; "
                            f"$\\hat Z(0)$ {z0[i]:.3f})")
        if not text:
            axz.text(0.5, 0.5, r"never seen: $\hat Z$ was never used or adapted", transform=axz.transAxes,
                     ha="center", va="center", fontsize=8.5, color=_NOTE_COLOUR)
        else:
            axz.text(1.02, 0.0, "\n".join(text), transform=axz.transAxes, ha="left", va="bottom", fontsize=6.5)
        axe.axhline(0.0, color="k", lw=0.8)
        _time_markers(axz, r)
        _time_markers(axe, r, label=False)
        axz.set_xlim(r.t[0], max(r.T, r.t[0] + 1e-3))
    else:
        _empty(axz, "no logged samples")
    axz.set_ylabel("depth (m)")
    axz.set_title(f"Depth estimates of the {r.m} markers", fontsize=10)
    axe.set_ylabel(r"$(\hat Z - Z)/Z$ (%)")
    axe.set_xlabel("time (s)")
    for a in (axz, axe):
        a.grid(True, lw=0.3, alpha=0.5)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    _add_note(fig, r)
    return fig


# --------------------------------------------------------------------------- (e) Lyapunov


def plot_lyapunov(run) -> Figure:
    """V of eq. (34) and its six terms (log scale), and the increments ΔV(t_k)/V(0)."""
    from .monitor import V_TERMS

    r = _Run(run)
    V, terms = r.lyapunov()
    fig = _figure(6.6, 5.4)
    ax, axd = fig.subplots(2, 1, sharex=True, height_ratios=[2.0, 1])
    if r.n:
        _time_markers(ax, r)
        for j, key in enumerate(V_TERMS):
            y = np.where(terms[:, j] > 0, terms[:, j], np.nan)
            if not np.isfinite(y).any():
                continue
            lab, col = _TERM_STYLE[key]
            # the terms are wide and translucent, V a thin black line on top of them: where one term
            # is nearly all of V (θ_z's often is), both stay visible (issue #17, item 6)
            ax.plot(r.t, y, color=col, lw=3.2 if key.startswith("theta") else 2.2, alpha=0.6, label=lab,
                    solid_capstyle="butt", zorder=3)
        Vp = np.where(V > 0, V, np.nan)
        ax.plot(r.t, Vp, color="k", lw=1.0, label="$V$ (sum, drawn on top)", zorder=10)
        if np.isfinite(Vp).any():
            ax.set_yscale("log")
            positive = terms[terms > 0]
            ax.set_ylim(bottom=max(positive.min(), np.nanmax(Vp) * 1e-13) / 3, top=np.nanmax(Vp) * 8)
        drop = V[0] - V[-1]
        rel = f"= {_num(-drop / V[0], '.2g')} V(0)" if V[0] > 0 else ""
        ax.text(1.03, 0.0, f"V(0) = {V[0]:.6g}\nV(end) = {V[-1]:.6g}\nchange {_num(-drop, '.3g')}\n"
                f"{rel}\n\nterms equal to 0\nare not drawn", transform=ax.transAxes, ha="left",
                va="bottom", fontsize=7)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
        ax.set_xlim(r.t[0], max(r.T, r.t[0] + 1e-3))
        if r.n >= 2:
            dV = np.diff(V) / (V[0] if V[0] > 0 else 1.0)
            tk = r.t[1:]
            dec = np.where(dV < 0, -dV, np.nan)
            inc = np.where(dV > 0, dV, np.nan)
            if np.isfinite(dec).any():
                axd.plot(tk, dec, color="#555555", lw=0.7, label=r"decrease $-\Delta V/V(0)$")
            if np.isfinite(inc).any():
                axd.plot(tk, inc, color=_NOTE_COLOUR, ls="none", marker=".", ms=3,
                         label=r"increase $\Delta V/V(0)$ (> 0)")
            if np.isfinite(dec).any() or np.isfinite(inc).any():
                axd.set_yscale("log")
            k = int(np.nanargmax(dV))
            verdict = "V never increased" if dV[k] <= 0 else f"largest increase at t = {tk[k]:.3f} s"
            axd.set_title(f"increments between logged steps: max $\\Delta V/V(0)$ = {_num(dV[k], '.3g')} ({verdict})",
                          fontsize=8, color="k" if dV[k] <= 0 else _NOTE_COLOUR)
            if axd.get_legend_handles_labels()[0]:
                axd.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
        else:
            _empty(axd, "fewer than two logged samples: no increments")
        _time_markers(axd, r, label=False)
    else:
        _empty(ax, "no logged samples")
    ax.set_ylabel("V and its terms")
    ax.set_title("Lyapunov function (34), evaluated with the true parameters", fontsize=10)
    axd.set_ylabel(r"$|\Delta V(t_k)|\,/\,V(0)$")
    axd.set_xlabel("time (s)")
    for a in (ax, axd):
        a.grid(True, lw=0.3, alpha=0.5)
    _add_note(fig, r)
    return fig


# --------------------------------------------------------------------------- camera-eye view


class _CameraView:
    """A reusable image-plane figure: static layers once, per-frame trail, markers and time."""

    def __init__(self, run, size_in: float = 4.0, dpi: int = 90, trail_dt: float = 0.02, blit: bool = False):
        r = self.r = _Run(run)
        s = r.setup
        self.fig = _figure(size_in * 1.0, size_in * 1.02)
        self.fig.set_dpi(dpi)
        ax = self.ax = self.fig.add_subplot()
        _draw_image_static(ax, s, lw=0.9)
        self.margin = 0.15
        _image_axes(ax, s, margin=self.margin)
        ax.tick_params(labelsize=7)
        ax.xaxis.label.set_size(8)
        ax.yaxis.label.set_size(8)
        ax.set_ylabel(f"v ({r.unit})")
        # the trail: decimated to ~trail_dt of sim time
        dt = float(np.median(np.diff(r.t))) if r.n > 1 else 1.0
        step = max(1, int(round(trail_dt / dt)))
        self.idx = np.arange(0, r.n, step)
        if r.n and self.idx[-1] != r.n - 1:
            self.idx = np.r_[self.idx, r.n - 1]
        if r.n:
            x = np.asarray(r.log["x"], float)
            xm = np.asarray(r.log["x_meas"], float)
            self.x = x
            self.xm = np.where(np.isfinite(xm), xm, x)
            self.xd = np.asarray(r.log["x_d"], float)
            self.w = np.asarray(r.log["w"], float)
        self.trail = LineCollection([], linewidths=1.4, capstyle="round", joinstyle="round", zorder=4)
        ax.add_collection(self.trail)
        (self.xd_mark,) = ax.plot([], [], marker="o", ms=6, mfc="none", mec=style.DESIRED, mew=1.5, ls="none",
                                  zorder=6)
        (self.tip_mark,) = ax.plot([], [], marker="o", ms=4.5, mfc="k", mec="white", mew=0.6, ls="none", zorder=7)
        (self.ghost,) = ax.plot([], [], marker="o", ms=4.5, mfc="none", mec=_UNSEEN, mew=1.0, ls="none", zorder=7)
        # m > 1 (issue #18): the other markers, each in its colour and symbol (style.MARKERS, MARKER_SHAPES, as in
        # the other figures; a ring of its symbol where not seen), and the pattern's outline (true, and desired)
        self.others, self.others_ghost = [], []
        for i in range(1, r.m):
            shape = style.MARKER_SHAPES[i % len(style.MARKER_SHAPES)]
            self.others.append(ax.plot([], [], marker=shape, ms=4.5, mfc=_marker_colour(i), mec="white", mew=0.5,
                                       ls="none", zorder=7)[0])
            self.others_ghost.append(ax.plot([], [], marker=shape, ms=4.5, mfc="none", mec=_UNSEEN, mew=1.0,
                                             ls="none", zorder=7)[0])
        if r.m > 1:  # the tip's dot in marker 1's colour
            self.tip_mark.set_markerfacecolor(_marker_colour(0))
        (self.outline,) = ax.plot([], [], color="k", lw=0.7, zorder=6)
        (self.outline_d,) = ax.plot([], [], color=style.DESIRED, lw=0.7, ls=":", zorder=5)
        # time stamp and status sit in the margin between the axes' edge and the sensor bounds
        self.stamp = ax.text(0.015, 0.985, "", transform=ax.transAxes, ha="left", va="top", fontsize=7.5,
                             family="monospace", zorder=8)
        self.status = ax.text(0.015, 0.935, "", transform=ax.transAxes, ha="left", va="top", fontsize=6.5,
                              zorder=8)
        handles = [Line2D([], [], marker="o", ms=5, mfc="none", mec=style.DESIRED, mew=1.3, ls="none",
                          label="$x_d$"),
                   Line2D([], [], color=style.DESIRED, lw=0.9, ls="--", label=f"desired {_kind(s)}"),
                   Line2D([], [], color=style.EXTERNAL, lw=0.9, label="external"),
                   Line2D([], [], color=style.REFERENCE, lw=0.9, label="reference")]
        handles += [Line2D([], [], color=c, lw=1.6, label=lab.replace(" feedback", "")) for lab, c in
                    (style.MODES[1], style.MODES[3], style.MODES[2])]
        handles += [Line2D([], [], marker=style.MARKER_SHAPES[i % len(style.MARKER_SHAPES)], ms=4.5,
                           mfc=_marker_colour(i), mec="white", mew=0.5, ls="none", label=_marker_label(i))
                    for i in range(r.m if r.m > 1 else 0)]
        self.fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=6, frameon=False,
                        handlelength=1.5, columnspacing=1.0)
        ax.set_title(f"camera view: {r.name}", fontsize=8.5)
        if r.note:
            self.fig.suptitle(r.note, fontsize=6, color=_NOTE_COLOUR)
        # lay out once with the widest texts, then freeze it: frames must not jitter
        self.stamp.set_text("t = 000.00 s   w = 0.00")
        self.status.set_text(f"tip not in view (true image at u = 00.00, v = 00.00 {r.unit})")
        self.fig.canvas.draw()
        self.fig.set_layout_engine("none")
        self.view = _image_view(s, self.margin)
        self.dynamic = (self.trail, self.xd_mark, self.tip_mark, self.ghost, self.stamp, self.status, *self.others,
                        *self.others_ghost, self.outline, self.outline_d)
        self.blit = blit
        if blit:  # draw the static layers once; frames redraw only the moving artists over them
            for a in self.dynamic:
                a.set_animated(True)
            self.fig.canvas.draw()
            self._background = self.fig.canvas.copy_from_bbox(self.fig.bbox)

    def frame_times(self, every_s: float, max_frames: int) -> np.ndarray:
        r = self.r
        if r.n == 0:
            return np.zeros(1)
        t0, T = float(r.t[0]), r.T
        step = max(every_s, (T - t0) / max(1, max_frames - 1))
        times = np.arange(t0, T + 1e-9, step)
        if (T - times[-1] > 0.25 * step or (len(times) == 1 and T > t0)) and len(times) < max_frames:
            times = np.r_[times, T]  # end on the last logged state; a short run still moves
        return times[:max_frames]

    def update(self, t: float) -> None:
        r = self.r
        if r.n == 0:
            self.stamp.set_text("t = 0.0 s")
            self.status.set_text("no logged samples")
            return
        k = int(min(np.searchsorted(r.t, t + 1e-9, side="right") - 1, r.n - 1))
        k = max(k, 0)
        sel = self.idx[self.idx <= k]
        if not len(sel) or sel[-1] != k:
            sel = np.r_[sel, k]
        seen = r.seen[sel]
        segs, cols = [], []
        pts = self.xm[sel, :2]  # the tip's (marker 1's) trail
        for a, b, code in _mode_runs(r.mode[sel], seen):
            stop = b + 1 if b < len(sel) and seen[b] else b
            if stop - a >= 2:
                segs.append(pts[a:stop])
                cols.append(to_rgba(_mode_colour(code)))
        self.trail.set_segments(segs)
        self.trail.set_colors(cols if cols else [(0, 0, 0, 0)])
        xd = self.xd[k]
        self.xd_mark.set_data(xd[0::2], xd[1::2])  # every feature's x_d (one for m = 1)
        if r.m > 1:  # the other markers: dots where seen, rings where not; the pattern's outline
            (ul, uh), (vl, vh) = self.view
            sm = r.seen_m[k]
            pts = self.xm[k].reshape(-1, 2)
            tru = self.x[k].reshape(-1, 2)
            for i in range(1, r.m):
                seen_i = bool(sm[i])
                self.others[i - 1].set_data(pts[i:i + 1, 0] if seen_i else [], pts[i:i + 1, 1] if seen_i else [])
                self.others_ghost[i - 1].set_data(np.clip(tru[i:i + 1, 0], ul, uh) if not seen_i else [],
                                                  np.clip(tru[i:i + 1, 1], vl, vh) if not seen_i else [])
            loop = np.vstack([np.where(sm[:, None], pts, tru), np.where(sm[:1, None], pts[:1], tru[:1])])
            self.outline.set_data(np.clip(loop[:, 0], ul, uh), np.clip(loop[:, 1], vl, vh))
            dl = np.vstack([xd.reshape(-1, 2), xd[:2]])
            self.outline_d.set_data(dl[:, 0], dl[:, 1])
        if r.seen[k]:
            self.tip_mark.set_data([self.xm[k, 0]], [self.xm[k, 1]])
            self.ghost.set_data([], [])
            label = style.MODES.get(int(r.mode[k]), (f"mode {r.mode[k]}",))[0]
            self.status.set_text(f"seen: {label}" + (f"; {int(r.seen_m[k].sum())} of {r.m} markers" if r.m > 1
                                                     else ""))
        else:
            self.tip_mark.set_data([], [])
            (ul, uh), (vl, vh) = self.view
            u, v = self.x[k, :2]
            inside = ul <= u <= uh and vl <= v <= vh
            # an image beyond the view is shown at the view's edge, on the way to it
            self.ghost.set_data([np.clip(u, ul, uh)], [np.clip(v, vl, vh)])
            self.status.set_text(f"tip not in view (true image at u = {u:.2f}, v = {v:.2f} {r.unit}"
                                 + (")" if inside else ", off the view)"))
        self.stamp.set_text(f"t = {r.t[k]:6.2f} s   w = {self.w[k]:.2f}")

    def rgb(self) -> np.ndarray:
        canvas = self.fig.canvas
        if self.blit:
            canvas.restore_region(self._background)
            for a in self.dynamic:
                self.ax.draw_artist(a)
        else:
            canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def camera_frame(run, t: float | None = None) -> Figure:
    """One frame of the camera-eye view at sim time ``t`` (s; default the end of the run)."""
    view = _CameraView(run, size_in=4.2, dpi=DPI)
    view.update(view.r.T if t is None else float(t))
    return view.fig


def camera_gif(run, path, fps: float = 10, every_s: float = 0.5, max_frames: int = 160) -> Path:
    """An animated GIF of the image plane over the run, written atomically to ``path``.

    One frame every ``every_s`` seconds of sim time (more when the run would need
    more than ``max_frames``), shown at ``fps`` frames per second. Frames are drawn
    with matplotlib and written by Pillow in palette mode with one shared palette.
    """
    from PIL import Image

    path = Path(path)
    view = _CameraView(run, blit=True)
    frames = []
    for t in view.frame_times(every_s, max_frames):
        view.update(float(t))
        frames.append(Image.fromarray(view.rgb()))
    # one palette for every frame (no flicker), taken from the last frame, which holds the whole trail
    pal = frames[-1].quantize(colors=96, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    pframes = [f.quantize(palette=pal, dither=Image.Dither.NONE) for f in frames]
    duration = int(round(1000.0 / fps))
    durations = [duration] * len(pframes)
    durations[-1] = max(duration, 1500)  # hold the final frame a moment before looping

    def write(tmp):
        pframes[0].save(tmp, format="GIF", save_all=True, append_images=pframes[1:], duration=durations, loop=0,
                        optimize=False, disposal=1)

    _atomic(path, write)
    return path


# --------------------------------------------------------------------------- saving


def _umask() -> int:
    """The process's umask, read without changing it where /proc allows."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _atomic(path: Path, write) -> None:
    """Call ``write(tmp_path)`` on a temporary name beside ``path``, then rename it into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the usual permissions
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _save_fig(fig: Figure, path: Path, dpi: int = DPI) -> None:
    _atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=dpi, bbox_inches="tight", pad_inches=0.05))


def save_figures(run, folder, failures: dict | None = None) -> list[Path]:
    """Write paths.png, image.png, error.png, depth.png, lyapunov.png, camera_view.png and
    camera_view.gif into ``folder`` (created if needed); returns the paths written.

    Each file is written under a temporary name in ``folder`` and renamed into place.
    With ``failures`` (a dict), a figure that raises is skipped and recorded there as
    ``name -> "ExceptionType: message"``, and the others are still written (issue #17,
    item 2: a figure failing after a run never loses the run); without it the first
    failure is raised.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    jobs = [(name, lambda p, f=func: _save_fig(globals()[f](run), p)) for name, func in FIGURES.items()]
    if _points_of(run) >= 2:  # m feature points (issue #18): the orientation of marker 1 -> 2 too
        jobs.insert(3, ("orientation.png", lambda p: _save_fig(plot_orientation(run), p)))
    jobs.append(("camera_view.png", lambda p: _save_fig(camera_frame(run), p)))
    jobs.append(("camera_view.gif", lambda p: camera_gif(run, p)))
    for name, job in jobs:
        p = folder / name
        try:
            job(p)
        except Exception as exc:  # noqa: BLE001 - recorded and named; the run is kept
            if failures is None:
                raise
            failures[name] = failure_text(exc)
            continue
        out.append(p)
    return out


def failure_text(exc: BaseException) -> str:
    """One line naming an exception: its type and its message (first line, at most 300 characters)."""
    msg = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    msg = msg if len(msg) <= 300 else msg[:297] + "..."
    return f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__


# --------------------------------------------------------------------------- comparison overlay

_VARIANT_STYLE = ("-", "--", "-.", ":")
_VARIANT_COLOURS = ("#000000", "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#8c564b")


def plot_comparison(runs: dict, title: str = "") -> Figure:
    """|x − x_d| (the image unit, log scale) against time (s) for each run of ``runs`` (name -> run), overlaid.

    Each line is the true image error (also where the tip is not seen); the legend
    gives each variant's RMS error over the last period of the trajectory when it
    was tracking by then.
    """
    fig = _figure(7.0, 4.4)
    ax = fig.subplots()
    lo, hi = np.inf, 0.0
    unit = "V"
    for k, (name, run) in enumerate(runs.items()):
        r = _Run(run)
        unit = r.unit
        if not r.n:
            continue
        err = np.linalg.norm(np.asarray(r.log["x"], float) - np.asarray(r.log["x_d"], float), axis=1)
        pos = err[np.isfinite(err) & (err > 0)]
        if pos.size:
            lo, hi = min(lo, pos.min()), max(hi, pos.max())
        period = r.setup.trajectory.period
        label = name
        if r.w_full is not None and r.T - period >= r.w_full:
            last = (r.t >= r.T - period) & np.isfinite(err)
            label += f" (RMS last period {np.sqrt(np.mean(err[last] ** 2)):.2g} {unit})"
        else:
            label += " (never tracked the whole trajectory)"
        idx = _decimate(r.n, 4000)
        ax.plot(r.t[idx], np.maximum(err[idx], 1e-12), lw=1.2, ls=_VARIANT_STYLE[k % 4],
                color=_VARIANT_COLOURS[k % len(_VARIANT_COLOURS)], label=label)
    if hi > 0:
        ax.set_yscale("log")
        ax.set_ylim(max(lo, hi * 1e-6) / 1.5, hi * 1.5)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(r"$|x - x_d|$" + f" ({unit})")
    ax.set_title(title or "Image error of each variant, same start", fontsize=10)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.16), ncol=2, frameon=False)  # below the data
    return fig


def save_comparison(runs: dict, path, title: str = "") -> Path:
    """:func:`plot_comparison` into ``path`` (PNG), written atomically."""
    path = Path(path)
    _save_fig(plot_comparison(runs, title), path)
    return path
