"""The meshcat scene of a run: robot, camera, regions and paths, animated over the run.

A run (anything with ``.setup``, an :class:`rfc.setup.Setup`, and ``.log``, the dict of
logged arrays of :func:`rfc.simulation.simulate`; e.g. :class:`rfc.results.LoadedRun`)
is drawn in four layers, each on its own path of meshcat's scene tree so that the
viewer's control panel (Scene → ...) switches it off:

``robot/``
    The plant (true robot + true tool) from its URDF visuals, loaded by Pinocchio's
    :class:`~pinocchio.visualize.MeshcatVisualizer` (``robot/visuals/<geometry>``),
    shown at the run's last configuration and animated over the run.
``camera/``
    The true camera: a small body at its centre, oriented by its axes (``body``,
    ``lens``), and its viewing frustum cut at the motion plane (``frustum``: lines
    from the centre to the four corners of the FOV footprint, and faint faces).
``regions/``
    On the motion plane: the FOV footprint (``fov``, the plane points whose image
    falls on the sensor), the footprints of the external region (10) and of the
    reference region (11) (``external``, ``reference``: the image superellipses of
    order n_E carried back onto the plane through the true camera), the task
    region (13) for x_d = x_c (``task``) and the Cartesian box (19) of the flange
    (``box``).
``paths/``
    The desired image trajectory x_c + x_v(t) (w = 1, one period) carried back onto
    the plane (``desired``), the flange path (``flange``), the tool tip path coloured
    by which feedback acts (``tip``; colours of :data:`rfc.style.MODES`), two
    animated markers, the tip and x_d(t) carried back onto the plane
    (``markers/tip``, a ball, and ``markers/x_d``, a ring), and a legend (``legend``).
    With m > 1 feature points on the tool (issue #18: the log's ``r_markers`` (N, 3m) and x_d of
    (N, 2m)): every marker's desired path (``desired``, ``desired/marker<i>``), its path
    (``features/path<i>``), a ball at it (``features/marker<i>``, colours of :data:`rfc.style.MARKERS`)
    and its ray to the true camera's centre (``features/ray<i>``), all animated.

:func:`build_scene` draws them into a ``meshcat.Visualizer`` (e.g. from
:func:`rfc.viz.server.meshcat_visualizer`); its legend is a 3D panel
(:func:`legend_png`) and, in ``scene.html``, an HTML overlay (:func:`_overlay`).
The rest of :mod:`rfc.viz` lives beside it: the server (:mod:`rfc.viz.server`), the
geometry (:mod:`rfc.viz.geometry`), the HTML export (:mod:`rfc.viz.export`) and the
live viewer (:mod:`rfc.viz.live`); their public names are importable from here too.
Units: metres and seconds; image quantities in image units (volts for the PSD).
"""

from __future__ import annotations

import html as _html
import io
import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from .. import style
from ..errors import ConfigError
from ..regions import superellipse_points, task_boundary_points
from .geometry import (_backproject, _closed, _default_eye, _mg, _plane_geometry, _polygon_fill, _pose,
                       _quat_xyzw, _ray_pose, _ray_transform, _ribbon, _ribbon_object, _unit,
                       _visual_model)  # noqa: F401 (_ribbon: re-export)
from .server import ViewerError, _meshcat, meshcat_visualizer  # noqa: F401 (re-exports)

__all__ = [
    "LAYERS",
    "ViewerError",
    "SceneInfo",
    "meshcat_visualizer",
    "build_scene",
    "legend_png",
    "scene_html",
    "save_scene",
    "sequential_commands",
    "view",
    "DEFAULT_FPS",
]

#: The scene's top-level layers (paths in meshcat's tree), each toggleable in the viewer.
LAYERS = ("robot", "camera", "regions", "paths")

#: Animation frame rate (frames per second of run time). The paper's 60 s run makes a
#: scene.html of 3.3 MB at 10 fps, 3.8 MB at 20, 4.4 MB at 30 (each frame adds ~1 kB);
#: three.js interpolates linearly between frames (slerp for the rotations).
DEFAULT_FPS = 20.0

#: Paths are decimated to one vertex per this many seconds (plus every mode change).
DEFAULT_PATH_STEP_S = 0.01

# ribbon half-widths (m) and heights above the plane (m, against z-fighting)
_W_TIP = 0.0030
_W_PATH = 0.0020
_W_DESIRED = 0.0009  # thin and on top of the tip path, which converges onto it
_W_REGION = 0.0015
_H_FILL = 0.0004
_H_REGION = 0.0010
_H_FLANGE = 0.0016
_H_TIP = 0.0022
_H_DESIRED = 0.0028


@dataclass
class SceneInfo:
    """What :func:`build_scene` drew: node paths, animation frame count, timings (s)."""

    nodes: list[str] = field(default_factory=list)
    frames: int = 0
    fps: float = 0.0
    duration_s: float = 0.0
    seconds: float = 0.0
    legend: list[tuple[str, str]] = field(default_factory=list)  # (label, '#rrggbb')
    title: str = ""
    camera_target: np.ndarray | None = None
    camera_position: np.ndarray | None = None


def _path_indices(t: np.ndarray, mode: np.ndarray | None, step_s: float) -> np.ndarray:
    """Indices of logged samples kept for drawing: one per ``step_s`` s, every mode change, the last."""
    if len(t) == 0:
        return np.zeros(0, int)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else step_s
    every = max(1, int(round(step_s / dt))) if dt > 0 else 1
    keep = np.zeros(len(t), bool)
    keep[::every] = True
    keep[-1] = True
    if mode is not None and len(mode) > 1:
        ch = np.flatnonzero(np.diff(mode) != 0)
        keep[ch] = True
        keep[ch + 1] = True
    return np.flatnonzero(keep)


def _frame_times(t: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """(frame times from t[0] to t[-1] at ``fps``, index of the logged sample of each)."""
    if len(t) == 0:
        return np.zeros(0), np.zeros(0, int)
    t0, t1 = float(t[0]), float(t[-1])
    n = int(math.floor((t1 - t0) * fps + 1e-9)) + 1
    ft = t0 + np.arange(n) / fps
    if ft[-1] < t1 - 1e-9:
        ft = np.append(ft, t1)
    idx = np.clip(np.searchsorted(t, ft - 1e-9), 0, len(t) - 1)
    return ft, idx


def _legend_entries(mode: np.ndarray, markers: int = 1) -> list[tuple[str, str]]:
    present = set(np.unique(mode.astype(int)).tolist()) if len(mode) else set()
    entries = []
    for code in (1, 3, 2, 0):
        if code in style.MODES and (code != 0 or code in present):
            label, colour = style.MODES[code]
            entries.append((f"tip: {label}", colour))
    entries += [(f"marker {i + 1}" + (" (tip)" if i == 0 else "") + " and its ray to the camera",
                 style.MARKERS[i % len(style.MARKERS)]) for i in range(markers if markers > 1 else 0)]
    entries += [
        ("desired image trajectory (on the plane)", style.DESIRED),
        ("flange path", style.FLANGE),
        ("FOV footprint", style.FOV),
        ("external region (10)", style.EXTERNAL),
        ("reference region (11)", style.REFERENCE),
        ("task region (13), x_d = x_c", style.TASK),
        ("Cartesian box (19) of the flange", style.BOX),
        ("true camera's viewing frustum (grey)", style.CAMERA),
    ]
    return entries


@dataclass
class _Canvas:
    """Where :func:`build_scene` draws: the visualizer, what it drew (``info``), the motion plane."""

    vis: object
    info: SceneInfo
    p0: np.ndarray  # a point of the motion plane (m)
    nrm: np.ndarray  # its unit normal

    def put(self, path: str, obj, T: np.ndarray | None = None) -> None:
        """Set ``obj`` (skipped when None) at ``path``, with the pose ``T`` if given; note the node."""
        if obj is None:
            return
        self.vis[path].set_object(obj)
        if T is not None:
            self.vis[path].set_transform(T)
        self.info.nodes.append(path)

    def on_plane(self, points: np.ndarray, h: float) -> np.ndarray:
        """``points`` lifted ``h`` m along the plane's normal (against z-fighting)."""
        return np.asarray(points, float) + h * self.nrm

    def back(self, camera, x: np.ndarray) -> np.ndarray:
        """Image points carried back onto the motion plane through ``camera``."""
        return _backproject(camera, x, self.p0, self.nrm)


def build_scene(vis, run, *, fps: float = DEFAULT_FPS, path_step_s: float = DEFAULT_PATH_STEP_S,
                animate: bool = True) -> SceneInfo:
    """Draw ``run`` into the meshcat visualizer ``vis`` (layers: see the module doc).

    Parameters
    ----------
    vis : meshcat.Visualizer
        E.g. from :func:`meshcat_visualizer`. Its scene is cleared first.
    run : object with ``.setup`` (:class:`rfc.setup.Setup`) and ``.log`` (dict of arrays)
        A :class:`rfc.results.LoadedRun` or an in-memory :class:`rfc.simulation.Result`.
    fps : float
        Animation frames per second of run time (> 0); the animation plays in real
        time (a 60 s run plays in 60 s). At the default 20 fps scene.html of the
        paper's run is 3.8 MB.
    path_step_s : float
        Drawn paths keep one logged sample per ``path_step_s`` seconds (and every
        change of feedback mode).
    animate : bool
        Whether to add the animation (robot joint placements, tip and x_d markers).

    Returns a :class:`SceneInfo` (node paths drawn, frames, timings).
    """
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise ConfigError("fps", fps, "a finite number > 0 (frames per second)")
    t_start = time.perf_counter()
    s = run.setup
    log = run.log
    info = SceneInfo(fps=float(fps))
    info.title = str(s.cfg.get("name", "run")) if isinstance(getattr(s, "cfg", None), dict) else "run"
    cv = _Canvas(vis, info, np.asarray(s.plane_point, float), _unit(s.plane_normal))

    vis.delete()
    t = np.asarray(log["t"], float)
    q = np.asarray(log["q"], float)
    mode = np.asarray(log["mode"], float) if "mode" in log else np.ones(len(t))
    mode = np.where(np.isfinite(mode), mode, 0).astype(int)
    info.duration_s = float(t[-1] - t[0]) if len(t) else 0.0

    robot = _draw_robot(cv, s.plant, q)
    foot = _draw_camera(cv, s.camera)
    ext = _draw_regions(cv, s, log, foot)
    keep, xd_log = _draw_paths(cv, s, log, mode, path_step_s, foot)
    pts = [foot, ext]
    if len(keep) and "r_t" in log:
        pts.append(np.asarray(log["r_t"], float)[keep])
    centre, radius, eye = _set_view(cv, np.vstack(pts), robot[1])
    info.legend = _legend_entries(mode, _marker_count(log))
    cv.put("paths/legend", *_legend_3d(info, centre, radius, eye, cv.nrm))
    feats = _draw_features(cv, s.camera, log, keep)
    if animate and len(t) > 1:
        _animate(cv, robot, s.camera, log, q, xd_log, fps, feats)
    info.seconds = time.perf_counter() - t_start
    return info


def _draw_robot(cv: _Canvas, plant, q: np.ndarray):
    """``robot/``: the plant's URDF visuals at the run's last configuration; (viz, model, visual model)."""
    import pinocchio as pin
    from pinocchio.visualize import MeshcatVisualizer

    model = plant.model
    vmodel = _visual_model(plant)
    viz = MeshcatVisualizer(model, None, vmodel)
    viz.initViewer(viewer=cv.vis)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        viz.loadViewerModel(rootNodeName="robot")
    viz.display(q[-1] if len(q) else pin.neutral(model))
    cv.info.nodes += [viz.getViewerNodeName(g, pin.GeometryType.VISUAL) for g in vmodel.geometryObjects]
    return viz, model, vmodel


def _draw_camera(cv: _Canvas, cam) -> np.ndarray:
    """``camera/``: the true camera's body, lens and frustum; returns its FOV footprint (4, 3) m."""
    mg = _mg()
    c = np.asarray(cam.position, float)
    R_wc = np.asarray(cam.R_cw, float).T
    foot = cam.footprint(cv.p0, cv.nrm)
    size = 0.05
    body = mg.Box([size, size, 1.4 * size])
    cv.put("camera/body", mg.Mesh(body, mg.MeshLambertMaterial(color=style.hex_to_int(style.CAMERA))),
           _pose(R_wc, c - R_wc[:, 2] * 0.7 * size))
    lens = mg.Cylinder(0.3 * size, radius=0.3 * size)  # along its y axis
    R_lens = R_wc @ np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # y_lens -> z_cam
    cv.put("camera/lens", mg.Mesh(lens, mg.MeshLambertMaterial(color=0x111111)),
           _pose(R_lens, c + R_wc[:, 2] * 0.15 * size))
    seg = np.vstack([np.vstack([c, fc]) for fc in foot]).astype(np.float32)
    cv.put("camera/frustum/edges", mg.LineSegments(mg.PointsGeometry(seg.T),
                                                   mg.LineBasicMaterial(color=style.hex_to_int(style.CAMERA))))
    fv = np.vstack([c, foot])
    ff = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]])
    cv.put("camera/frustum/faces", mg.Mesh(mg.TriangularMeshGeometry(fv, ff),
                                           mg.MeshBasicMaterial(color=style.hex_to_int(style.CAMERA), opacity=0.05,
                                                                transparent=True, depthWrite=False)))
    return foot


def _draw_regions(cv: _Canvas, s, log: dict, foot: np.ndarray) -> np.ndarray:
    """``regions/``: FOV footprint, regions (10), (11), (13) and the box (19); returns region (10)'s footprint."""
    mg = _mg()
    cam, reg, nrm = s.camera, s.regions, cv.nrm
    cv.put("regions/fov/fill", _polygon_fill(cv.on_plane(foot, _H_FILL), "#ffffff", 0.55))
    cv.put("regions/fov/outline", _ribbon_object(cv.on_plane(_closed(foot), _H_REGION), _W_REGION, nrm, style.FOV))
    ext = cv.back(cam, superellipse_points(reg.x_E, reg.a, reg.n_E))
    cv.put("regions/external", _ribbon_object(cv.on_plane(ext, _H_REGION), _W_REGION, nrm, style.EXTERNAL))
    ref = cv.back(cam, superellipse_points(reg.x_E, reg.kappa * np.asarray(reg.a), reg.n_E))
    cv.put("regions/reference", _ribbon_object(cv.on_plane(ref, _H_REGION), _W_REGION, nrm, style.REFERENCE))
    xc = np.asarray(s.trajectory.centre, float).reshape(-1, 2)  # one x_c per feature point
    per = np.size(reg.xb_plus) == 2
    for i in range(len(xc) if per else 1):
        xb = (reg.xb_plus, reg.xb_minus) if per else (np.asarray(reg.xb_plus).reshape(-1, 2)[i],
                                                   np.asarray(reg.xb_minus).reshape(-1, 2)[i])
        task = cv.back(cam, task_boundary_points(xc[i], *xb))
        cv.put("regions/task" + (f"/marker{i + 1}" if i else ""),
               _ribbon_object(cv.on_plane(task, _H_REGION), _W_REGION, nrm, style.TASK))
    box = s.box
    r_all = np.asarray(log["r"], float) if "r" in log else np.zeros((0, 3))
    lo = np.nanmin(np.vstack([foot, r_all]), axis=0) - 0.05
    hi = np.nanmax(np.vstack([foot, r_all]), axis=0) + 0.05
    bc, bh, bm = np.asarray(box.centre, float), np.asarray(box.half, float), np.asarray(box.mask, float) > 0
    blo = np.where(bm, bc - bh, lo)
    bhi = np.where(bm, bc + bh, hi)
    if not bm[2]:  # planar box (z free): a rectangle on the motion plane at the box centre's height
        zc = cv.p0[2] if abs(nrm[2]) > 0.99 else bc[2]
        rect = np.array([[blo[0], blo[1], zc], [bhi[0], blo[1], zc], [bhi[0], bhi[1], zc], [blo[0], bhi[1], zc]])
        cv.put("regions/box", _ribbon_object(cv.on_plane(_closed(rect), _H_REGION), _W_REGION, nrm, style.BOX))
    else:
        corners = np.array([[x, y, z] for x in (blo[0], bhi[0]) for y in (blo[1], bhi[1]) for z in (blo[2], bhi[2])])
        edges = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]
        seg = np.vstack([corners[[a, b]] for a, b in edges]).astype(np.float32)
        cv.put("regions/box", mg.LineSegments(mg.PointsGeometry(seg.T),
                                              mg.LineBasicMaterial(color=style.hex_to_int(style.BOX))))
    return ext


def _draw_paths(cv: _Canvas, s, log: dict, mode: np.ndarray, path_step_s: float, foot: np.ndarray):
    """``paths/``: desired, flange and tip paths, and the two markers; (indices drawn, x_d of the log)."""
    mg = _mg()
    cam, nrm = s.camera, cv.nrm
    t = np.asarray(log["t"], float)
    traj = s.trajectory
    tt = np.linspace(0.0, traj.period, 361)
    path = traj.sample(tt, 1.0)
    for i in range(path.shape[1] // 2):  # every feature point's (one for m = 1)
        desired = cv.back(cam, path[:, 2 * i:2 * i + 2])
        cv.put("paths/desired" + (f"/marker{i + 1}" if i else ""),
               _ribbon_object(cv.on_plane(desired, _H_DESIRED), _W_DESIRED, nrm, style.DESIRED))
    keep = _path_indices(t, mode, path_step_s)
    if "r" in log and len(keep) > 1:
        r = np.asarray(log["r"], float)[keep]
        cv.put("paths/flange", _ribbon_object(cv.on_plane(r, _H_FLANGE), _W_PATH, nrm, style.FLANGE))
    if "r_t" in log and len(keep) > 1:
        tip = np.asarray(log["r_t"], float)[keep]
        seg_col = style.mode_rgb(mode[keep][:-1])
        colors = np.vstack([seg_col, seg_col[-1:]])
        cv.put("paths/tip", _ribbon_object(cv.on_plane(tip, _H_TIP), _W_TIP, nrm, colors=colors))

    # markers
    cv.put("paths/markers/tip/ball", mg.Mesh(mg.Sphere(0.008), mg.MeshLambertMaterial(color=0x222222)))
    # x_d: a ring on the plane around the desired point (the tip's ball sits in it when tracking)
    e1 = _unit(np.cross(nrm, [1.0, 0.0, 0.0]) if abs(nrm[0]) < 0.9 else np.cross(nrm, [0.0, 1.0, 0.0]))
    e2 = np.cross(nrm, e1)
    th = np.linspace(0.0, 2.0 * np.pi, 49)
    ring = 0.013 * (np.outer(np.cos(th), e1) + np.outer(np.sin(th), e2))
    cv.put("paths/markers/x_d/ring", _ribbon_object(ring, 0.0025, nrm, style.DESIRED))
    c = np.asarray(cam.position, float)
    r_t_last = np.asarray(log["r_t"][-1], float) if "r_t" in log and len(t) else c
    cv.vis["paths/markers/tip"].set_transform(_pose(np.eye(3), r_t_last + _H_TIP * nrm))
    xc = np.asarray(traj.centre, float)
    xd_log = np.asarray(log["x_d"], float)[:, :2] if "x_d" in log else np.tile(xc[:2], (len(t), 1))  # the tip's
    xd_last = cv.back(cam, xd_log[-1:])[0] if len(t) else foot.mean(axis=0)
    if np.all(np.isfinite(xd_last)):
        cv.vis["paths/markers/x_d"].set_transform(_pose(np.eye(3), xd_last + _H_DESIRED * nrm))
    return keep, xd_log


def _marker_count(log: dict) -> int:
    """m of the log's ``r_markers`` (N, 3m); 1 without it."""
    r = log.get("r_markers") if hasattr(log, "get") else None
    return int(np.shape(r)[1]) // 3 if r is not None and np.ndim(r) == 2 and np.shape(r)[1] >= 3 else 1


_R_MARKER = 0.006  # m: a marker's ball
_R_RAY = 0.0012  # m: a ray's radius


def _draw_features(cv: _Canvas, cam, log: dict, keep: np.ndarray) -> np.ndarray | None:
    """``paths/features/``: for m > 1 markers (``r_markers`` (N, 3m) in the log), each marker's path, a
    ball at its last place and its ray to the camera's centre; returns the markers' positions (N, m, 3),
    or None for m = 1 (nothing drawn: the scene is as before)."""
    m = _marker_count(log)
    if m < 2 or not len(log["t"]):
        return None
    mg = _mg()
    R = np.asarray(log["r_markers"], float).reshape(len(log["t"]), m, 3)
    c = np.asarray(cam.position, float)
    for i in range(m):
        col = style.MARKERS[i % len(style.MARKERS)]
        mat = mg.MeshBasicMaterial(color=style.hex_to_int(col))
        if len(keep) > 1:
            cv.put(f"paths/features/path{i + 1}", _ribbon_object(R[keep, i], 0.0012, cv.nrm, col))
        cv.put(f"paths/features/marker{i + 1}/ball", mg.Mesh(mg.Sphere(_R_MARKER), mat))
        cv.vis[f"paths/features/marker{i + 1}"].set_transform(_pose(np.eye(3), R[-1, i]))
        cv.put(f"paths/features/ray{i + 1}/line", mg.Mesh(mg.Cylinder(1.0, radius=_R_RAY), mat))
        cv.vis[f"paths/features/ray{i + 1}"].set_transform(_ray_transform(R[-1, i], c))
    return R


def _set_view(cv: _Canvas, pts: np.ndarray, model) -> tuple[np.ndarray, float, np.ndarray]:
    """The default view of the points ``pts`` (N, 3) from across the workspace; (centre, radius, eye)."""
    vis, info, nrm = cv.vis, cv.info, cv.nrm
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    radius = 0.5 * float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    base = np.asarray(model.jointPlacements[1].translation, float) if model.njoints > 1 else np.zeros(3)
    eye = _default_eye(centre, pts, nrm, base=base)
    info.camera_target, info.camera_position = centre, eye
    # meshcat 0.3.2's orbit controls always look at (and turn about) the world origin:
    # moving /Cameras/default only moves the eye. So the scene itself (vis.path,
    # "/meshcat") is shifted to put its centre at the origin; the grid stays the floor.
    vis.set_transform(_pose(np.eye(3), -centre))
    vis["/Grid"].set_transform(_pose(np.eye(3), np.array([0.0, 0.0, -centre[2]])))
    off = eye - centre
    # the camera's parent "rotated" is R_x(90 deg): world (X, Y, Z) = local (X, -Z, Y)
    vis["/Cameras/default/rotated/<object>"].set_property("position", [float(off[0]), float(off[2]), float(-off[1])])
    vis["/Axes"].set_property("visible", False)  # it would mark the shifted origin
    vis["/Background"].set_property("top_color", [0.97, 0.97, 0.97])
    vis["/Background"].set_property("bottom_color", [0.80, 0.82, 0.86])
    return centre, radius, eye


def _animate(cv: _Canvas, robot, cam, log: dict, q: np.ndarray, xd_log: np.ndarray, fps: float,
             feats: np.ndarray | None = None) -> None:
    """The animation: each moving visual's placement, the tip and x_d markers, at ``fps`` frames per second."""
    import pinocchio as pin

    ma = _meshcat().animation
    vis, nrm = cv.vis, cv.nrm
    viz, model, vmodel = robot
    t = np.asarray(log["t"], float)
    ft, idx = _frame_times(t, fps)
    cv.info.frames = len(ft)
    anim = ma.Animation(default_framerate=fps)
    data = model.createData()
    gdata = vmodel.createData()
    moving = [g for g in vmodel.geometryObjects if g.parentJoint != 0]
    tracks = {g.name: ([], []) for g in moving}
    for k in idx:
        pin.forwardKinematics(model, data, q[k])
        pin.updateGeometryPlacements(model, data, vmodel, gdata)
        for g in moving:
            M = gdata.oMg[vmodel.getGeometryId(g.name)]
            tracks[g.name][0].append(M.translation.tolist())
            tracks[g.name][1].append(_quat_xyzw(M.rotation))
    frames = (np.round((ft - ft[0]) * fps, 6)).tolist()
    for g in moving:
        clip = ma.AnimationClip(fps=fps)
        clip.tracks["position"] = ma.AnimationTrack("position", "vector3", list(frames), tracks[g.name][0])
        clip.tracks["quaternion"] = ma.AnimationTrack("quaternion", "quaternion", list(frames), tracks[g.name][1])
        anim.clips[vis[viz.getViewerNodeName(g, pin.GeometryType.VISUAL)].path] = clip
    if "r_t" in log:
        tip_f = np.asarray(log["r_t"], float)[idx] + _H_TIP * nrm
        _position_clip(anim, vis["paths/markers/tip"].path, frames, tip_f, fps)
    xd_f = cv.back(cam, xd_log[idx]) + _H_DESIRED * nrm
    _position_clip(anim, vis["paths/markers/x_d"].path, frames, xd_f, fps)
    if feats is not None:  # m > 1: each marker's ball and its ray (position, turn and length) to the camera
        c = np.asarray(cam.position, float)
        for i in range(feats.shape[1]):
            _position_clip(anim, vis[f"paths/features/marker{i + 1}"].path, frames, feats[idx, i], fps)
            poses = [_ray_pose(p, c) for p in feats[idx, i]]
            ok = [k for k, (_, _, L) in enumerate(poses) if L > 0]
            if not ok:
                continue
            clip = ma.AnimationClip(fps=fps)
            fr = [frames[k] for k in ok]
            clip.tracks["position"] = ma.AnimationTrack("position", "vector3", fr, [poses[k][1].tolist() for k in ok])
            clip.tracks["quaternion"] = ma.AnimationTrack("quaternion", "quaternion", fr,
                                                          [_quat_xyzw(poses[k][0]) for k in ok])
            clip.tracks["scale"] = ma.AnimationTrack("scale", "vector3", fr, [[1.0, poses[k][2], 1.0] for k in ok])
            anim.clips[vis[f"paths/features/ray{i + 1}"].path] = clip
    vis.set_animation(anim, play=True, repetitions=1)


def _position_clip(anim, path, frames: list, pos: np.ndarray, fps: float) -> None:
    ma = _meshcat().animation

    ok = np.all(np.isfinite(pos), axis=1)
    if not ok.any():
        return
    fr = [f for f, k in zip(frames, ok) if k]
    clip = ma.AnimationClip(fps=fps)
    clip.tracks["position"] = ma.AnimationTrack("position", "vector3", fr, pos[ok].tolist())
    anim.clips[path] = clip


def legend_png(entries: list[tuple[str, str]], title: str = "", scale: int = 2) -> bytes:
    """The legend as a PNG (Pillow's built-in font): a swatch and a label per entry."""
    from PIL import Image, ImageDraw, ImageFont

    fs = 15 * scale
    font = ImageFont.load_default(size=fs)
    bold = ImageFont.load_default(size=int(fs * 1.1))
    pad, sw, gap, lh = 8 * scale, 14 * scale, 6 * scale, int(1.45 * fs)
    rows = ([(title, None)] if title else []) + list(entries)
    width = max(int(font.getlength(lbl)) for lbl, _ in rows) + 2 * pad + sw + gap
    height = 2 * pad + lh * len(rows)
    img = Image.new("RGBA", (width, height), (255, 255, 255, 225))
    dr = ImageDraw.Draw(img)
    dr.rectangle([0, 0, width - 1, height - 1], outline=(120, 120, 120, 255), width=scale)
    y = pad
    for lbl, colour in rows:
        if colour is None:
            dr.text((pad, y), lbl, fill=(20, 20, 20, 255), font=bold)
        else:
            top = y + (lh - sw) // 2
            dr.rectangle([pad, top, pad + sw, top + sw], fill=colour, outline=(60, 60, 60, 255))
            dr.text((pad + sw + gap, y + (lh - fs) // 2 - scale), lbl, fill=(20, 20, 20, 255), font=font)
        y += lh
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue()


def _legend_3d(info: SceneInfo, centre, radius: float, eye: np.ndarray, nrm: np.ndarray,
               fov_deg: float = 75.0, aspect: float = 1.6):
    """(object, transform) of the legend: a textured panel in the default view's upper right corner.

    meshcat has no legend widget (and meshcat-python 0.3.2 no text object), so the
    legend is a PNG drawn with Pillow on a plane; the viewer's control panel
    switches it off with the rest of ``paths/``.
    """
    from PIL import Image

    mg = _mg()
    png = legend_png(info.legend, title=f"rfc run: {info.title}")
    w_px, h_px = Image.open(io.BytesIO(png)).size
    fwd = _unit(np.asarray(centre, float) - eye)
    right = np.cross(fwd, nrm)
    right = _unit(right) if np.linalg.norm(right) > 1e-6 else np.array([1.0, 0.0, 0.0])
    up = _unit(np.cross(right, fwd))
    R = np.column_stack([right, up, -fwd])  # plane faces the eye (+z toward it)
    # in the upper right corner of the default view, at 0.8 of the target's depth
    z = 0.8 * float(np.linalg.norm(np.asarray(centre, float) - eye))
    tv = math.tan(math.radians(fov_deg / 2))
    th = tv * aspect
    height = 0.36 * 2 * tv * z
    width = min(height * w_px / h_px, 0.45 * 2 * th * z)
    height = width * h_px / w_px
    x = th * z * 0.97 - 0.5 * width
    y = tv * z * 0.90 - 0.5 * height
    pos = eye + z * fwd + x * right + y * up
    tex = mg.ImageTexture(mg.PngImage(png))
    obj = mg.Mesh(_plane_geometry(width, height),
                  mg.MeshBasicMaterial(color=0xffffff, map=tex, transparent=True))
    return obj, _pose(R, pos)


def _overlay(info: SceneInfo) -> str:
    """HTML legend overlay for scene.html (bottom right, below meshcat's controls, where the default view is emptiest)."""
    items = "".join(
        f'<div><span style="display:inline-block;width:14px;height:14px;margin-right:6px;'
        f'vertical-align:-2px;background:{colour};border:1px solid #0003"></span>{_html.escape(label)}</div>'
        for label, colour in info.legend
    )
    return (
        # meshcat's control panel (dat.gui, "dg main") stays above the legend when opened
        '<style>.dg.main { z-index: 20 !important; }</style>'
        '<div id="rfc-legend" style="position:fixed;right:10px;bottom:10px;z-index:10;'
        'font:12px/1.45 sans-serif;color:#222;background:rgba(255,255,255,0.85);padding:8px 10px;'
        'border-radius:6px;box-shadow:0 1px 4px #0003;pointer-events:none">'
        f'<div style="font-weight:bold;margin-bottom:3px">rfc run: {_html.escape(info.title)} '
        f'({info.duration_s:.4g} s)</div>{items}'
        '<div style="margin-top:4px;color:#333;font-size:11px">animated: black ball = tool tip, '
        'red ring = x_d(t) on the plane</div>'
        '<div style="margin-top:2px;color:#555;font-size:11px">Open Controls (top right): '
        'Scene &rarr; meshcat &rarr; robot / camera / regions / paths<br>switches a layer; '
        'Animations &rarr; play, reset, time</div></div>'
    )


# The HTML export and the live viewer build on this module; their names are
# importable from here as before (loaded on first use: they import this module).
_ELSEWHERE = {"scene_html": "export", "save_scene": "export", "sequential_commands": "export",
              "view": "live"}


def __getattr__(name: str):
    if name in _ELSEWHERE:
        import importlib

        return getattr(importlib.import_module(f"{__package__}.{_ELSEWHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
