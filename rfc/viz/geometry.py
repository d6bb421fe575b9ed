"""The scene's geometry: ribbons, planes, polygons, poses, the robot's visual model.

Pure geometry (numpy) and the meshcat objects built from it; nothing here draws.
Lines are flat ribbons of triangles (WebGL ignores a line width, so meshcat lines are
always one pixel wide), unlit (``MeshBasicMaterial``), so that their colours reach the
screen exactly as :mod:`rfc.style` gives them. Units: metres; image points in image
units.
"""

from __future__ import annotations

import math

import numpy as np

from .. import style
from ..errors import ConfigError
from .server import _meshcat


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


def _ray_pose(start, end) -> tuple[np.ndarray, np.ndarray, float]:
    """(rotation, midpoint, length) placing a unit cylinder along its local y axis (meshcat's Cylinder,
    centred at its origin) from ``start`` to ``end``, scaled along y by the length (issue #18: a marker's
    ray to the camera). A zero-length or non-finite ray gives (I, start, 0)."""
    a, b = np.asarray(start, float), np.asarray(end, float)
    d = b - a
    L = float(np.linalg.norm(d)) if np.all(np.isfinite(d)) else 0.0
    if L <= 1e-12:
        return np.eye(3), a.copy(), 0.0
    y = d / L
    ref = np.array([1.0, 0.0, 0.0]) if abs(y[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    x = _unit(np.cross(y, ref))
    z = np.cross(x, y)
    return np.column_stack([x, y, z]), 0.5 * (a + b), L


def _ray_transform(start, end) -> np.ndarray:
    """The 4×4 transform of :func:`_ray_pose` with the scale along the local y axis."""
    R, p, L = _ray_pose(start, end)
    T = _pose(R, p)
    T[:3, 1] *= max(L, 1e-9)
    return T
