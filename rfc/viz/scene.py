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

Lines are drawn as flat ribbons of triangles (WebGL ignores a line width, so meshcat
lines are always one pixel wide), unlit (``MeshBasicMaterial``), so that their
colours reach the screen exactly as :mod:`rfc.style` gives them.

Every meshcat server this module starts is ended by :func:`meshcat_visualizer`, a
context manager: no server outlives :func:`save_scene`, :func:`view` or an exception
(and, on Linux, not even a killed Python: the server gets ``PR_SET_PDEATHSIG``).
Units: metres and seconds; image quantities in image units (volts for the PSD).
"""

from __future__ import annotations

import contextlib
import ctypes
import html as _html
import io
import math
import os
import re
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
import warnings
import webbrowser
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import ConfigError, RfcError
from .. import style
from ..regions import superellipse_points, task_boundary_points

__all__ = [
    "LAYERS",
    "ViewerError",
    "SceneInfo",
    "meshcat_visualizer",
    "build_scene",
    "scene_html",
    "save_scene",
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

_SERVER_START_TIMEOUT_S = 30.0
_REPLY_TIMEOUT_MS = 60_000
_PR_SET_PDEATHSIG = 1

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


class ViewerError(RfcError, RuntimeError):
    """The meshcat server could not be started, or stopped answering."""


def _meshcat():
    """``import meshcat`` without pyzmq's DeprecationWarning about zmq.eventloop.ioloop.

    meshcat 0.3.2's visualizer imports its server module, which imports the
    deprecated ``zmq.eventloop.ioloop``; the warning is meshcat's, not ours.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"meshcat(\.|$)")
        warnings.filterwarnings("ignore", message=r".*zmq\.eventloop\.ioloop.*", category=DeprecationWarning)
        import meshcat
        import meshcat.animation
        import meshcat.geometry
        import meshcat.visualizer
    return meshcat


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


# --------------------------------------------------------------------------- server


def _set_pdeathsig() -> None:  # pragma: no cover - runs in the child
    """In the server child: die with SIGTERM when the parent dies (Linux)."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _start_server(timeout_s: float = _SERVER_START_TIMEOUT_S) -> tuple[subprocess.Popen, str, str]:
    """Start ``python -m meshcat.servers.zmqserver``; (process, zmq_url, web_url).

    Like meshcat's own ``start_zmq_server_as_subprocess`` but with a start timeout
    (stdout unbuffered, ``bufsize=0``: a buffered reader would swallow the second
    line while ``select`` waits on the file descriptor),
    stderr into a temporary file (not an unread pipe that could fill up), and
    ``PR_SET_PDEATHSIG`` so that the server ends even when this process is killed.
    """
    meshcat = _meshcat()

    env = dict(os.environ)
    site = os.path.dirname(os.path.dirname(os.path.abspath(meshcat.__file__)))
    env["PYTHONPATH"] = site + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    err = tempfile.TemporaryFile()
    proc = subprocess.Popen(
        [sys.executable, "-u", "-m", "meshcat.servers.zmqserver"],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=err, env=env, bufsize=0,
        start_new_session=True, preexec_fn=_set_pdeathsig if sys.platform.startswith("linux") else None,
    )
    urls: dict[str, str] = {}
    deadline = time.monotonic() + timeout_s
    try:
        while len(urls) < 2:
            left = deadline - time.monotonic()
            if left <= 0:
                raise ViewerError(f"the meshcat server did not report its URLs within {timeout_s:g} s")
            ready, _, _ = select.select([proc.stdout], [], [], min(left, 0.5))
            if ready:
                line = proc.stdout.readline().decode("utf-8", "replace").strip()
                if not line and proc.poll() is not None:
                    err.seek(0)
                    raise ViewerError("the meshcat server exited at start with code "
                                      f"{proc.returncode}: {err.read().decode('utf-8', 'replace').strip()}")
                for key in ("zmq_url", "web_url"):
                    if line.startswith(key + "="):
                        urls[key] = line.split("=", 1)[1]
            elif proc.poll() is not None:
                err.seek(0)
                raise ViewerError("the meshcat server exited at start with code "
                                  f"{proc.returncode}: {err.read().decode('utf-8', 'replace').strip()}")
    except BaseException:
        _stop_process(proc)
        err.close()
        raise
    proc._rfc_stderr = err  # closed by _stop_process
    return proc, urls["zmq_url"], urls["web_url"]


def _stop_process(proc: subprocess.Popen | None, timeout_s: float = 5.0) -> None:
    """Terminate ``proc`` (SIGTERM, then SIGKILL after ``timeout_s``), reap it, close its pipes."""
    if proc is None:
        return
    if proc.poll() is None:
        try:
            proc.terminate()
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        except ProcessLookupError:  # pragma: no cover - already gone
            pass
    for f in (proc.stdout, proc.stderr, getattr(proc, "_rfc_stderr", None)):
        if f is not None:
            with contextlib.suppress(OSError):
                f.close()


@contextlib.contextmanager
def meshcat_visualizer(timeout_s: float = _SERVER_START_TIMEOUT_S) -> Iterator["meshcat.Visualizer"]:
    """A :class:`meshcat.Visualizer` on a server of its own, ended when the block ends.

    meshcat's ``Visualizer`` has no ``close()``; this context manager starts the
    server subprocess, yields the visualizer, and on exit (normal, exception or
    KeyboardInterrupt) closes the ZeroMQ socket, terminates the server
    (``vis.window.server_proc``) and waits for it. Requests to the server time out
    after 60 s (``ViewerError``-worthy: a dead server no longer hangs the caller).

    Example::

        with meshcat_visualizer() as vis:
            build_scene(vis, run)
            html = vis.static_html()
    """
    import zmq

    meshcat = _meshcat()

    class Window(meshcat.visualizer.ViewerWindow):
        """meshcat's window whose sockets time out, and which closes the socket it replaces.

        (``ViewerWindow.__init__`` connects twice when it does not start the server,
        leaking the first REQ socket: a ResourceWarning under ``python -X dev``.)
        """

        def connect_zmq(self):
            old = getattr(self, "zmq_socket", None)
            if old is not None:
                old.close(linger=0)
            super().connect_zmq()
            for opt in (zmq.RCVTIMEO, zmq.SNDTIMEO):
                self.zmq_socket.setsockopt(opt, _REPLY_TIMEOUT_MS)

    proc, zmq_url, web_url = _start_server(timeout_s)
    window = None
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # ViewerWindow prints the URL
            window = Window(zmq_url=zmq_url, start_server=False, server_args=[])
        window.server_proc = proc
        window.web_url = web_url
        vis = meshcat.Visualizer(window=window)
        yield vis
    except zmq.Again as exc:
        raise ViewerError(f"the meshcat server at {zmq_url} did not answer within "
                          f"{_REPLY_TIMEOUT_MS / 1000:g} s") from exc
    finally:
        if window is not None:
            with contextlib.suppress(Exception):
                window.zmq_socket.close(linger=0)
        _stop_process(proc)


# --------------------------------------------------------------------------- geometry


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _backproject(camera, x: np.ndarray, plane_point, plane_normal) -> np.ndarray:
    """(K, 2) image points -> (K, 3) plane points; NaN rows where the ray misses the plane."""
    out = np.full((len(x), 3), np.nan)
    for i, xi in enumerate(np.asarray(x, float)):
        if np.all(np.isfinite(xi)):
            try:
                out[i] = camera.backproject_to_plane(xi, plane_point, plane_normal)
            except ConfigError:
                pass
    return out


def _ribbon(points: np.ndarray, half_width: float, normal: np.ndarray,
            colors: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """A flat strip of triangles along a polyline, lying across ``normal``.

    ``points`` (K, 3) m (NaN rows split the strip); ``half_width`` m; ``colors``
    None or (K-1, 3) RGB per segment (each segment gets its own 4 vertices, so a
    colour change is sharp). Returns (vertices (V, 3), faces (F, 3), vertex colours).
    """
    pts = np.asarray(points, float)
    ok = np.all(np.isfinite(pts), axis=1)
    verts, faces, cols = [], [], []
    n = _unit(normal)
    base = 0
    # split into finite runs
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), int), None if colors is None else np.zeros((0, 3))
    breaks = np.flatnonzero(np.diff(idx) > 1)
    runs = np.split(idx, breaks + 1)
    for run in runs:
        if run.size < 2:
            continue
        p = pts[run]
        seg = np.diff(p, axis=0)
        ln = np.linalg.norm(seg, axis=1)
        keep = ln > 1e-12
        if not keep.any():
            continue
        t_seg = np.zeros_like(seg)
        t_seg[keep] = seg[keep] / ln[keep, None]
        # per-vertex tangent: average of adjacent segment tangents
        t_v = np.zeros_like(p)
        t_v[:-1] += t_seg
        t_v[1:] += t_seg
        side = np.cross(n, t_v)
        sl = np.linalg.norm(side, axis=1)
        good = sl > 1e-9
        fallback = np.cross(n, np.array([1.0, 0.0, 0.0]))
        if np.linalg.norm(fallback) < 1e-9:
            fallback = np.cross(n, np.array([0.0, 1.0, 0.0]))
        side[good] /= sl[good, None]
        side[~good] = _unit(fallback)
        # miter length limited to 2x
        left = p + half_width * side
        right = p - half_width * side
        m = len(p) - 1
        k = np.arange(m)
        quad = np.empty((m, 4, 3))
        quad[:, 0] = left[:-1]
        quad[:, 1] = right[:-1]
        quad[:, 2] = left[1:]
        quad[:, 3] = right[1:]
        verts.append(quad.reshape(-1, 3))
        f = np.empty((m, 2, 3), int)
        b = base + 4 * k
        f[:, 0] = np.stack([b, b + 1, b + 2], axis=1)
        f[:, 1] = np.stack([b + 1, b + 3, b + 2], axis=1)
        faces.append(f.reshape(-1, 3))
        if colors is not None:
            c = np.asarray(colors, float)[run[:-1]]
            cols.append(np.repeat(c, 4, axis=0))
        base += 4 * m
    if not verts:
        return np.zeros((0, 3)), np.zeros((0, 3), int), None if colors is None else np.zeros((0, 3))
    return (np.concatenate(verts), np.concatenate(faces),
            None if colors is None else np.concatenate(cols))


def _closed(points: np.ndarray) -> np.ndarray:
    return np.vstack([points, points[:1]])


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


# --------------------------------------------------------------------------- meshcat bits


def _mg():
    return _meshcat().geometry


def _plane_geometry(width: float, height: float):
    mg = _mg()

    class PlaneGeometry(mg.Geometry):
        """three.js PlaneGeometry (meshcat 0.3.2 has no Plane)."""

        def __init__(self, w, h):
            super().__init__()
            self.w, self.h = w, h

        def lower(self, object_data):
            return {"uuid": self.uuid, "type": "PlaneGeometry", "width": self.w, "height": self.h,
                    "widthSegments": 1, "heightSegments": 1}

    return PlaneGeometry(width, height)


def _ribbon_object(points, half_width, normal, color_hex: str | None = None, colors=None,
                   opacity: float = 1.0):
    """A meshcat Mesh of :func:`_ribbon` (unlit), one colour or per-segment colours."""
    mg = _mg()
    v, f, c = _ribbon(points, half_width, normal, colors)
    if len(f) == 0:
        return None
    if c is not None:
        geom = mg.TriangularMeshGeometry(v, f, color=c)
        mat = mg.MeshBasicMaterial(color=0xffffff, vertexColors=True, opacity=opacity)
    else:
        geom = mg.TriangularMeshGeometry(v, f)
        mat = mg.MeshBasicMaterial(color=style.hex_to_int(color_hex), opacity=opacity)
    return mg.Mesh(geom, mat)


def _polygon_fill(points: np.ndarray, color_hex: str, opacity: float):
    """A filled convex polygon (fan from its centroid), unlit, translucent."""
    mg = _mg()
    p = np.asarray(points, float)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) < 3:
        return None
    c = p.mean(axis=0)
    v = np.vstack([c, p])
    k = np.arange(1, len(p) + 1)
    f = np.stack([np.zeros_like(k), k, np.roll(k, -1)], axis=1)
    mat = mg.MeshBasicMaterial(color=style.hex_to_int(color_hex), opacity=opacity, transparent=True,
                               depthWrite=False)
    return mg.Mesh(mg.TriangularMeshGeometry(v, f), mat)


def _pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def _quat_xyzw(R: np.ndarray) -> list[float]:
    import pinocchio as pin

    q = pin.Quaternion(np.asarray(R, float))
    q.normalize()
    return [float(q.x), float(q.y), float(q.z), float(q.w)]


# --------------------------------------------------------------------------- the scene


def _visual_model(plant):
    """The plant's visual GeometryModel, from its URDF text (Pinocchio 3/4).

    ``pin.buildModelsFromUrdf`` takes a *file name* only; for URDF text Pinocchio
    has ``buildGeomFromUrdfString(model, xml, GeometryType.VISUAL, package_dirs=...)``.
    Meshes that no package folder resolves (``plant.missing_meshes``, found when the
    robot was loaded and warned about by the pre-flight before simulating) are left
    out: the scene then shows the rest (the tool, primitive shapes) without them.
    """
    import pinocchio as pin

    from ..robot import _capture_fd2, urdf_without_meshes

    error = None
    missing = tuple(getattr(plant, "missing_meshes", ()))
    xml = urdf_without_meshes(plant.urdf_xml, missing) if missing else plant.urdf_xml
    with _capture_fd2() as err:
        try:
            gm = pin.buildGeomFromUrdfString(plant.model, xml, pin.GeometryType.VISUAL,
                                             package_dirs=list(plant.package_dirs))
        except (ValueError, RuntimeError) as exc:
            error = exc
    if error is not None:
        from ..errors import URDFError

        raise URDFError(f"cannot build the visual model of the robot ({plant.source or 'URDF text'}): "
                        f"{error}; urdfdom says: {(err[0] if err else '').strip() or 'nothing'}; "
                        f"package_dirs = {plant.package_dirs}") from error
    return gm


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


def _legend_entries(mode: np.ndarray) -> list[tuple[str, str]]:
    present = set(np.unique(mode.astype(int)).tolist()) if len(mode) else set()
    entries = []
    for code in (1, 3, 2, 0):
        if code in style.MODES and (code != 0 or code in present):
            label, colour = style.MODES[code]
            entries.append((f"tip: {label}", colour))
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
    import pinocchio as pin

    ma = _meshcat().animation
    from pinocchio.visualize import MeshcatVisualizer

    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise ConfigError("fps", fps, "a finite number > 0 (frames per second)")
    mg = _mg()
    t_start = time.perf_counter()
    s = run.setup
    log = run.log
    cam = s.camera
    p0 = np.asarray(s.plane_point, float)
    nrm = _unit(s.plane_normal)
    info = SceneInfo(fps=float(fps))
    info.title = str(s.cfg.get("name", "run")) if isinstance(getattr(s, "cfg", None), dict) else "run"

    def put(path: str, obj, T: np.ndarray | None = None):
        if obj is None:
            return
        vis[path].set_object(obj)
        if T is not None:
            vis[path].set_transform(T)
        info.nodes.append(path)

    def on_plane(points: np.ndarray, h: float) -> np.ndarray:
        return np.asarray(points, float) + h * nrm

    vis.delete()
    t = np.asarray(log["t"], float)
    q = np.asarray(log["q"], float)
    mode = np.asarray(log["mode"], float) if "mode" in log else np.ones(len(t))
    mode = np.where(np.isfinite(mode), mode, 0).astype(int)
    info.duration_s = float(t[-1] - t[0]) if len(t) else 0.0

    # ---------------------------------------------------------------- robot/
    plant = s.plant
    model = plant.model
    vmodel = _visual_model(plant)
    viz = MeshcatVisualizer(model, None, vmodel)
    viz.initViewer(viewer=vis)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        viz.loadViewerModel(rootNodeName="robot")
    q_show = q[-1] if len(q) else pin.neutral(model)
    viz.display(q_show)
    info.nodes += [viz.getViewerNodeName(g, pin.GeometryType.VISUAL) for g in vmodel.geometryObjects]

    # ---------------------------------------------------------------- camera/
    c = np.asarray(cam.position, float)
    R_wc = np.asarray(cam.R_cw, float).T
    foot = cam.footprint(p0, nrm)
    size = 0.05
    body = mg.Box([size, size, 1.4 * size])
    put("camera/body", mg.Mesh(body, mg.MeshLambertMaterial(color=style.hex_to_int(style.CAMERA))),
        _pose(R_wc, c - R_wc[:, 2] * 0.7 * size))
    lens = mg.Cylinder(0.3 * size, radius=0.3 * size)  # along its y axis
    R_lens = R_wc @ np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # y_lens -> z_cam
    put("camera/lens", mg.Mesh(lens, mg.MeshLambertMaterial(color=0x111111)),
        _pose(R_lens, c + R_wc[:, 2] * 0.15 * size))
    seg = np.vstack([np.vstack([c, fc]) for fc in foot]).astype(np.float32)
    put("camera/frustum/edges", mg.LineSegments(mg.PointsGeometry(seg.T),
                                                mg.LineBasicMaterial(color=style.hex_to_int(style.CAMERA))))
    fv = np.vstack([c, foot])
    ff = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]])
    put("camera/frustum/faces", mg.Mesh(mg.TriangularMeshGeometry(fv, ff),
                                        mg.MeshBasicMaterial(color=style.hex_to_int(style.CAMERA), opacity=0.05,
                                                             transparent=True, depthWrite=False)))

    # ---------------------------------------------------------------- regions/
    reg = s.regions
    put("regions/fov/fill", _polygon_fill(on_plane(foot, _H_FILL), "#ffffff", 0.55))
    put("regions/fov/outline", _ribbon_object(on_plane(_closed(foot), _H_REGION), _W_REGION, nrm, style.FOV))
    ext = _backproject(cam, superellipse_points(reg.x_E, reg.a, reg.n_E), p0, nrm)
    put("regions/external", _ribbon_object(on_plane(ext, _H_REGION), _W_REGION, nrm, style.EXTERNAL))
    ref = _backproject(cam, superellipse_points(reg.x_E, reg.kappa * np.asarray(reg.a), reg.n_E), p0, nrm)
    put("regions/reference", _ribbon_object(on_plane(ref, _H_REGION), _W_REGION, nrm, style.REFERENCE))
    xc = np.asarray(s.trajectory.centre, float)
    task = _backproject(cam, task_boundary_points(xc, reg.xb_plus, reg.xb_minus), p0, nrm)
    put("regions/task", _ribbon_object(on_plane(task, _H_REGION), _W_REGION, nrm, style.TASK))
    box = s.box
    r_all = np.asarray(log["r"], float) if "r" in log else np.zeros((0, 3))
    lo = np.nanmin(np.vstack([foot, r_all]), axis=0) - 0.05
    hi = np.nanmax(np.vstack([foot, r_all]), axis=0) + 0.05
    bc, bh, bm = np.asarray(box.centre, float), np.asarray(box.half, float), np.asarray(box.mask, float) > 0
    blo = np.where(bm, bc - bh, lo)
    bhi = np.where(bm, bc + bh, hi)
    free_z = not bm[2]
    if free_z:  # planar box: a rectangle on the motion plane at the box centre's height
        zc = p0[2] if abs(nrm[2]) > 0.99 else bc[2]
        rect = np.array([[blo[0], blo[1], zc], [bhi[0], blo[1], zc], [bhi[0], bhi[1], zc], [blo[0], bhi[1], zc]])
        put("regions/box", _ribbon_object(on_plane(_closed(rect), _H_REGION), _W_REGION, nrm, style.BOX))
    else:
        corners = np.array([[x, y, z] for x in (blo[0], bhi[0]) for y in (blo[1], bhi[1]) for z in (blo[2], bhi[2])])
        edges = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]
        seg = np.vstack([corners[[a, b]] for a, b in edges]).astype(np.float32)
        put("regions/box", mg.LineSegments(mg.PointsGeometry(seg.T),
                                           mg.LineBasicMaterial(color=style.hex_to_int(style.BOX))))

    # ---------------------------------------------------------------- paths/
    traj = s.trajectory
    tt = np.linspace(0.0, traj.period, 361)
    xd_circle = traj.sample(tt, 1.0)
    desired = _backproject(cam, xd_circle, p0, nrm)
    put("paths/desired", _ribbon_object(on_plane(desired, _H_DESIRED), _W_DESIRED, nrm, style.DESIRED))
    keep = _path_indices(t, mode, path_step_s)
    if "r" in log and len(keep) > 1:
        put("paths/flange", _ribbon_object(on_plane(r_all[keep], _H_FLANGE), _W_PATH, nrm, style.FLANGE))
    if "r_t" in log and len(keep) > 1:
        tip = np.asarray(log["r_t"], float)[keep]
        seg_col = style.mode_rgb(mode[keep][:-1])
        colors = np.vstack([seg_col, seg_col[-1:]])
        put("paths/tip", _ribbon_object(on_plane(tip, _H_TIP), _W_TIP, nrm, colors=colors))

    # markers
    put("paths/markers/tip/ball", mg.Mesh(mg.Sphere(0.008), mg.MeshLambertMaterial(color=0x222222)))
    # x_d: a ring on the plane around the desired point (the tip's ball sits in it when tracking)
    e1 = _unit(np.cross(nrm, [1.0, 0.0, 0.0]) if abs(nrm[0]) < 0.9 else np.cross(nrm, [0.0, 1.0, 0.0]))
    e2 = np.cross(nrm, e1)
    th = np.linspace(0.0, 2.0 * np.pi, 49)
    ring = 0.013 * (np.outer(np.cos(th), e1) + np.outer(np.sin(th), e2))
    put("paths/markers/x_d/ring", _ribbon_object(ring, 0.0025, nrm, style.DESIRED))
    r_t_last = np.asarray(log["r_t"][-1], float) if "r_t" in log and len(t) else c
    vis["paths/markers/tip"].set_transform(_pose(np.eye(3), r_t_last + _H_TIP * nrm))
    xd_log = np.asarray(log["x_d"], float) if "x_d" in log else np.tile(xc, (len(t), 1))
    xd_last = _backproject(cam, xd_log[-1:], p0, nrm)[0] if len(t) else foot.mean(axis=0)
    if np.all(np.isfinite(xd_last)):
        vis["paths/markers/x_d"].set_transform(_pose(np.eye(3), xd_last + _H_DESIRED * nrm))

    # ---------------------------------------------------------------- view + legend
    pts = [foot, ext]
    if len(keep) and "r_t" in log:
        pts.append(np.asarray(log["r_t"], float)[keep])
    pts = np.vstack(pts)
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

    info.legend = _legend_entries(mode)
    put("paths/legend", *_legend_3d(info, centre, radius, eye, nrm))

    # ---------------------------------------------------------------- animation
    if animate and len(t) > 1:
        ft, idx = _frame_times(t, fps)
        info.frames = len(ft)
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
        xd_f = _backproject(cam, xd_log[idx], p0, nrm) + _H_DESIRED * nrm
        _position_clip(anim, vis["paths/markers/x_d"].path, frames, xd_f, fps)
        vis.set_animation(anim, play=True, repetitions=1)
    info.seconds = time.perf_counter() - t_start
    return info


def _position_clip(anim, path, frames: list, pos: np.ndarray, fps: float) -> None:
    ma = _meshcat().animation

    ok = np.all(np.isfinite(pos), axis=1)
    if not ok.any():
        return
    fr = [f for f, k in zip(frames, ok) if k]
    clip = ma.AnimationClip(fps=fps)
    clip.tracks["position"] = ma.AnimationTrack("position", "vector3", fr, pos[ok].tolist())
    anim.clips[path] = clip


def _default_eye(centre, points: np.ndarray, nrm: np.ndarray, base: np.ndarray,
                 elevation_deg: float = 65.0, fov_deg: float = 75.0, aspect: float = 1.6,
                 margin: float = 0.9) -> np.ndarray:
    """Default eye point: across the workspace from the robot's base, looking back at it.

    Seen from there the arm reaches into the view from behind instead of covering
    the plane. The eye is ``elevation_deg`` above the motion plane (to the right of
    the line base -> centre, so the arm is seen from its side) and as close to ``centre`` as lets
    every one of ``points`` (N, 3) fall inside ``margin`` of the view (meshcat's
    camera: vertical field of view ``fov_deg``; ``aspect`` width/height of a
    landscape window, 1280 x 800 for the screenshots).
    """
    c = np.asarray(centre, float)
    toward = c - base
    toward -= (toward @ nrm) * nrm
    if np.linalg.norm(toward) < 1e-6:
        toward = np.array([1.0, 0.0, 0.0]) - nrm[0] * nrm
    toward = _unit(toward)
    side = _unit(np.cross(toward, nrm))  # right of base -> centre
    horiz = _unit(toward + 0.6 * side)
    el = math.radians(elevation_deg)
    d = _unit(math.cos(el) * horiz + math.sin(el) * nrm)
    fwd = -d
    right = _unit(np.cross(fwd, nrm))
    up = np.cross(right, fwd)
    tv = math.tan(math.radians(fov_deg / 2)) * margin
    th = tv * aspect
    pts = np.asarray(points, float)
    pts = pts[np.all(np.isfinite(pts), axis=1)]

    def fits(dist: float) -> bool:
        v = pts - (c + dist * d)
        z = v @ fwd
        if np.any(z <= 1e-3):
            return False
        return bool(np.all(np.abs(v @ right) <= th * z) and np.all(np.abs(v @ up) <= tv * z))

    lo, hi = 0.05, 0.5
    while not fits(hi) and hi < 100.0:
        lo, hi = hi, 2.0 * hi
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if fits(mid) else (mid, hi)
    return c + hi * d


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


# --------------------------------------------------------------------------- files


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


#: scene.html#t=SECONDS opens paused at that time of the run; #no-overlay hides the
#: HTML legend (a clean picture; the browser test checks colours without it).
_HASH_JS = """<script>
(function () {
  var h = {};
  location.hash.replace(/^#/, "").split("&").forEach(function (kv) {
    var p = kv.split("="); if (p[0]) h[decodeURIComponent(p[0])] = p.length > 1 ? decodeURIComponent(p[1]) : "";
  });
  var legend = document.getElementById("rfc-legend");
  if ("no-overlay" in h && legend) legend.style.display = "none";
  var t = parseFloat(h.t);
  if (isFinite(t) && typeof viewer !== "undefined" && viewer.animator && viewer.animator.actions.length) {
    viewer.animator.pause(); viewer.animator.seek(t); viewer.animator.display_progress(t);
  }
})();
</script>"""


_FETCH_COMMAND = re.compile(
    r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]*)"\)\s*'
    r'\.then\(res => res\.arrayBuffer\(\)\)\s*'
    r'\.then\(buffer => viewer\.handle_command_bytearray\(new Uint8Array\(buffer\)\)\);')
_VIEWER_LINE = "var viewer = new MeshCat.Viewer("
_RUN_COMMAND_JS = (
    "function rfc_command(b64) {  // rfc: apply one inlined meshcat command now, in order\n"
    "  try { var s = atob(b64), a = new Uint8Array(s.length);\n"
    "    for (var i = 0; i < s.length; i++) a[i] = s.charCodeAt(i);\n"
    "    viewer.handle_command_bytearray(a); } catch (e) { console.error('rfc scene command', e); }\n"
    "}\n"
)


def sequential_commands(text: str) -> str:
    """meshcat's static HTML with its commands applied synchronously, in order.

    ``static_html()`` of meshcat 0.3.2 replays each command as its own
    ``fetch("data:...").then(...)``: the promises settle in no guaranteed order, so
    a static transform could land after the animation had moved the node (seen in
    headless Chromium: the x_d marker stuck at its last pose). Each command becomes
    ``rfc_command("<base64>")``, decoded with ``atob`` and handled at once, in the
    tree order meshcat wrote them. HTML of another shape is returned unchanged.
    """
    if _VIEWER_LINE not in text or not _FETCH_COMMAND.search(text):
        return text
    text = _FETCH_COMMAND.sub(lambda m: f'rfc_command("{m.group(1)}");', text)
    return text.replace(_VIEWER_LINE, _RUN_COMMAND_JS + _VIEWER_LINE, 1)


def scene_html(run, *, fps: float = DEFAULT_FPS, path_step_s: float = DEFAULT_PATH_STEP_S,
               overlay: bool = True) -> tuple[str, SceneInfo]:
    """(self-contained HTML of the scene of ``run``, SceneInfo); the server is ended before return."""
    with meshcat_visualizer() as vis:
        info = build_scene(vis, run, fps=fps, path_step_s=path_step_s)
        if overlay:  # the HTML overlay carries the legend; the 3D panel stays switchable
            vis["paths/legend"].set_property("visible", False)
        text = vis.static_html()
    text = sequential_commands(text)
    text = text.replace("<title>MeshCat</title>", f"<title>rfc scene: {_html.escape(info.title)}</title>", 1)
    extra = (_overlay(info) if overlay else "") + "\n" + _HASH_JS + "\n"
    i = text.rfind("</body>")
    text = text[:i] + extra + text[i:] if i >= 0 else text + extra
    return text, info


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def save_scene(run, folder: str | os.PathLike, *, fps: float = DEFAULT_FPS,
               path_step_s: float = DEFAULT_PATH_STEP_S, name: str = "scene.html") -> Path:
    """Write ``folder/scene.html``: one self-contained file of the scene of ``run``.

    The file inlines meshcat's viewer (three.js, ~0.85 MB of JavaScript) and every
    drawing command as a base64 string applied in order (:func:`sequential_commands`);
    it opens offline from ``file://`` and loads nothing from anywhere. It is
    written atomically (temporary file in ``folder``, then ``os.replace``). The
    meshcat server used to build it is ended before this returns, also on error.
    Returns the path written.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    text, _ = scene_html(run, fps=fps, path_step_s=path_step_s)
    target = folder / name
    fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=folder)
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600; a scene is for sharing
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return target


# --------------------------------------------------------------------------- live viewer


def view(run_dir: str | os.PathLike, open_browser: bool = True, block: bool = True,
         fps: float = DEFAULT_FPS) -> str:
    """Serve the scene of the run in ``run_dir`` live in meshcat; returns its URL.

    Loads the run (:class:`rfc.results.LoadedRun`), starts a meshcat server, draws
    the scene, prints the URL, opens a browser on it unless ``open_browser`` is
    false, and blocks until Ctrl-C (or SIGTERM) when ``block`` is true. With
    ``block=False`` it returns at once (for tests). Either way the server is ended
    before this returns.
    """
    from ..results import LoadedRun

    run = LoadedRun(run_dir)
    with meshcat_visualizer() as vis:
        build_scene(vis, run, fps=fps)
        url = vis.url()
        print(f"meshcat scene of {run_dir}: {url}", flush=True)
        if open_browser:
            webbrowser.open(url, new=2)
        if block:
            print("press Ctrl-C to stop the viewer", flush=True)
            _block_until_interrupted(vis.window.server_proc)
    return url


def _wait_step(seconds: float) -> None:
    """One wait of the blocking loop of :func:`view` (a seam for tests)."""
    time.sleep(seconds)


def _block_until_interrupted(proc: subprocess.Popen) -> None:
    """Sleep until Ctrl-C, SIGTERM (main thread only) or the server's exit."""
    old = None
    main = threading.current_thread() is threading.main_thread()

    def _term(signum, frame):
        raise KeyboardInterrupt

    if main:
        old = signal.signal(signal.SIGTERM, _term)
    try:
        while proc.poll() is None:
            _wait_step(0.5)
        print(f"the meshcat server exited (code {proc.returncode})", file=sys.stderr)
    except KeyboardInterrupt:
        print("viewer stopped", flush=True)
    finally:
        if main:
            signal.signal(signal.SIGTERM, old)
