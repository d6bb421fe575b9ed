"""The fixed, uncalibrated camera: pinhole projection, field of view, PSD preset.

The sampled sensor (:class:`rfc.sensor.CameraSensor`: rate, noise, faults, its compiled kernel and
its layout) lives in :mod:`rfc.sensor`; its names are still importable from here.

Spec section 2 (kinematic partition) and eq. (4)–(5); section 7 (the paper's PSD).

Model
-----
A world point r ∈ R³ (metres) with homogeneous coordinates r̄ = [r; 1] is imaged by

    Π = K [R_cw | t_cw] ∈ R^{3×4},     K = [[α_u, s, u₀], [0, α_v, v₀], [0, 0, 1]],

    Z = π₃ᵀ r̄                   (metric depth along the optical axis, metres),
    x = (Π r̄)₁,₂ / Z            (image position, image units: pixels or volts).

``R_cw`` (a proper rotation) and ``t_cw`` (metres) map world to camera coordinates,
r_c = R_cw r + t_cw. Because K's last row is [0, 0, 1] and R_cw is orthonormal, the
third row of Π is [z_cᵀ, t_z]: Z is exactly the camera-frame z coordinate, the
distance from the camera centre along the optical axis. α_u, α_v are image units
per unit normalized coordinate (focal length × sensor gain), s the skew and
(u₀, v₀) the principal point, all in image units.

The feature is *measured* only when Z > 0 and x lies on the sensor,
u_min ≤ u ≤ u_max and v_min ≤ v ≤ v_max; otherwise the sensor returns nothing
(:meth:`PinholeCamera.measure` returns ``None``). The simulated sensor
(:class:`CameraSensor`) adds sampling, noise and faults: latency, dropped frames in
bursts, occluded image regions (issue #16 item 3; docs/reliability.md, "Sensor faults").

Eq. (4)–(5): differentiating x = (Π r̄)₁,₂ / Z gives

    Z ẋ = L(x) ṙ,   L(x) = E(x) Π̄,   E(x) = [I₂ | −x],   Π̄ = Π[:, :3].

Image-axis convention
---------------------
The camera frame is the usual computer-vision one: z_c is the optical axis
(forward), image u grows along x_c ("right") and image v along y_c ("down" on a
screen, as images are displayed). For a camera above a horizontal motion plane
looking straight down (:meth:`PinholeCamera.tilted_above` with no tilt, or
:meth:`PinholeCamera.looking_at` with ``up=(0, 1, 0)``):

    u points along world +x,   v points along world −y.

A proper rotation cannot give u along +x *and* v along +y while looking down
(that image would be a mirror image, det R_cw = −1), so this is the unmirrored
choice: draw the image with the v axis pointing down (matplotlib
``ax.invert_yaxis()``) and it looks exactly like the plane seen from above with
world x to the right and world y up.

Hot path
--------
:meth:`PinholeCamera.project` and :meth:`CameraSensor.sample` run at every 1 ms
simulation step. Both use Π cached as plain Python floats and scalar arithmetic
(numpy on 3-vectors costs more than it saves); a held sample allocates nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from numba import njit

from .errors import ConfigError

__all__ = [
    "PinholeCamera",
    "CameraSensor",
    "Measurement",
    "PSD_FOCAL_LENGTH_M",
    "PSD_VOLTS_PER_M",
    "PSD_SENSOR_V",
    "PSD_HALF_WIDTH_V",
    "dropout_schedule",
    "WHY_NAMES",
]

#: Hamamatsu PSD C5949 (spec section 7): focal length of the lens, metres.
PSD_FOCAL_LENGTH_M = 0.025
#: Output −5…5 V over a 0.01 m × 0.01 m image plane: 1000 V per metre on the sensor.
PSD_VOLTS_PER_M = 1000.0
#: Sensor bounds (u_min, u_max, v_min, v_max) of the PSD, volts.
PSD_SENSOR_V = (-5.0, 5.0, -5.0, 5.0)
#: The PSD's half-width (V): the reference of :attr:`PinholeCamera.image_scale`.
PSD_HALF_WIDTH_V = 5.0

_ORTHO_TOL = 1e-9


# --------------------------------------------------------------------------- helpers


def _finite_array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float64 array of ``shape`` with finite entries, else ConfigError."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(name, value, f"a finite real array of shape {shape}") from None
    if a.shape != shape:
        raise ConfigError(name, value, f"a finite real array of shape {shape}, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ConfigError(name, value, f"a finite real array of shape {shape} (no NaN or inf)")
    return a


def _finite_float(name: str, value: Any, allowed: str = "a finite real number") -> float:
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise ConfigError(name, value, allowed) from None
    if not math.isfinite(f):
        raise ConfigError(name, value, allowed)
    return f


def _positive(name: str, value: Any, unit: str) -> float:
    allowed = f"a finite number > 0 ({unit})"
    f = _finite_float(name, value, allowed)
    if not f > 0.0:
        raise ConfigError(name, value, allowed)
    return f


def _unit(name: str, value: Any) -> np.ndarray:
    a = _finite_array(name, value, (3,))
    n = float(np.linalg.norm(a))
    if n < 1e-12:
        raise ConfigError(name, value, "a non-zero, finite 3-vector")
    return a / n


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: rotation by ``angle`` (rad, right-hand rule) about unit ``axis``."""
    x, y, z = axis
    c, s = math.cos(angle), math.sin(angle)
    C = 1.0 - c
    return np.array(
        [
            [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
            [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
            [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
        ]
    )


# --------------------------------------------------------------------------- camera


@njit(cache=True)
def _project_rows(Pf, pts, x, Z):
    """PinholeCamera.project of each row of ``pts`` into ``x``, ``Z`` (the same operations in the same order)."""
    P00, P01, P02, P03, P10, P11, P12, P13, P20, P21, P22, P23 = (Pf[0], Pf[1], Pf[2], Pf[3], Pf[4], Pf[5],
                                                                  Pf[6], Pf[7], Pf[8], Pf[9], Pf[10], Pf[11])
    for i in range(pts.shape[0]):
        px = pts[i, 0]
        py = pts[i, 1]
        pz = pts[i, 2]
        z = P20 * px + P21 * py + P22 * pz + P23
        Z[i] = z
        if z != 0.0:
            x[i, 0] = (P00 * px + P01 * py + P02 * pz + P03) / z
            x[i, 1] = (P10 * px + P11 * py + P12 * pz + P13) / z
        else:
            x[i, 0] = np.nan
            x[i, 1] = np.nan


@dataclass(frozen=True, eq=False)
class PinholeCamera:
    """An immutable pinhole camera Π = K [R_cw | t_cw] with a rectangular sensor.

    Fields
    ------
    K : (3, 3)
        Intrinsics [[α_u, s, u₀], [0, α_v, v₀], [0, 0, 1]], image units (pixels or
        volts) per unit normalized coordinate; α_u, α_v > 0.
    R_cw : (3, 3)
        World-to-camera rotation (proper: orthonormal, det = +1). Its rows are the
        camera axes x_c, y_c, z_c expressed in the world frame.
    t_cw : (3,)
        World-to-camera translation, metres: r_c = R_cw r + t_cw.
    sensor : (u_min, u_max, v_min, v_max)
        Sensor bounds, image units, u_min < u_max and v_min < v_max.
    unit : str
        The image unit's name, for people: "V" (the PSD, the default) or "px"
        (:meth:`pinhole`). Every message, summary and figure says it
        (:attr:`image_scale` carries the image-space constants over).

    Use :meth:`looking_at`, :meth:`tilted_above`, :meth:`psd` or :meth:`pinhole` rather than the raw
    fields. Arrays are stored as read-only float64 copies. Two cameras compare equal
    when all fields are equal.
    """

    K: np.ndarray
    R_cw: np.ndarray
    t_cw: np.ndarray
    sensor: tuple[float, float, float, float]
    unit: str = "V"

    # ------------------------------------------------------------------ validation

    def __post_init__(self) -> None:
        K = _finite_array("K", self.K, (3, 3))
        if K[0, 0] <= 0.0:
            raise ConfigError("alpha_u", float(K[0, 0]), "a finite number > 0 (image units)")
        if K[1, 1] <= 0.0:
            raise ConfigError("alpha_v", float(K[1, 1]), "a finite number > 0 (image units)")
        if K[1, 0] != 0.0 or K[2, 0] != 0.0 or K[2, 1] != 0.0 or K[2, 2] != 1.0:
            raise ConfigError(
                "K", self.K, "an upper-triangular intrinsic matrix with last row [0, 0, 1]"
            )
        R = _finite_array("R_cw", self.R_cw, (3, 3))
        err = float(np.max(np.abs(R.T @ R - np.eye(3))))
        if err > _ORTHO_TOL:
            raise ConfigError(
                "R_cw", self.R_cw, f"an orthonormal matrix (max |RᵀR − I| ≤ {_ORTHO_TOL:g}, got {err:.3g})"
            )
        if np.linalg.det(R) <= 0.0:
            raise ConfigError(
                "R_cw", self.R_cw, "a proper rotation with det = +1 (a mirror image is not a camera)"
            )
        t = _finite_array("t_cw", self.t_cw, (3,))
        try:
            sensor = tuple(float(b) for b in self.sensor)
        except (TypeError, ValueError):
            raise ConfigError(
                "sensor", self.sensor, "4 finite numbers (u_min, u_max, v_min, v_max), image units"
            ) from None
        if len(sensor) != 4 or not all(math.isfinite(b) for b in sensor):
            raise ConfigError(
                "sensor", self.sensor, "4 finite numbers (u_min, u_max, v_min, v_max), image units"
            )
        if not (sensor[0] < sensor[1] and sensor[2] < sensor[3]):
            raise ConfigError(
                "sensor", self.sensor, "bounds ordered as u_min < u_max and v_min < v_max"
            )

        P = K @ np.hstack([R, t[:, None]])
        P[2] = np.concatenate([R[2], t[2:]])  # exactly [z_cᵀ, t_z]: π₃ᵀ r̄ = metric depth
        center = -R.T @ t
        Kinv = np.linalg.inv(K)
        s = object.__setattr__
        s(self, "K", _readonly(K))
        s(self, "R_cw", _readonly(R))
        s(self, "t_cw", _readonly(t))
        s(self, "sensor", sensor)
        if not isinstance(self.unit, str) or not self.unit.strip():
            raise ConfigError("unit", self.unit, "a non-empty name of the image unit (\"V\", \"px\", ...)")
        s(self, "_P", _readonly(P))
        s(self, "_Pf", tuple(P.ravel().tolist()))  # 12 plain floats, row-major
        s(self, "_center", _readonly(center))
        s(self, "_ray_w", _readonly(R.T @ Kinv))  # world ray direction of [u, v, 1]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, PinholeCamera):
            return NotImplemented
        return (
            np.array_equal(self.K, other.K)
            and np.array_equal(self.R_cw, other.R_cw)
            and np.array_equal(self.t_cw, other.t_cw)
            and self.sensor == other.sensor
            and self.unit == other.unit
        )

    def __hash__(self) -> int:
        return hash((self.K.tobytes(), self.R_cw.tobytes(), self.t_cw.tobytes(), self.sensor, self.unit))

    # ------------------------------------------------------------------ properties

    @property
    def projection_matrix(self) -> np.ndarray:
        """Π = K [R_cw | t_cw], (3, 4), read-only; π₃ᵀ [r; 1] is the metric depth Z (m)."""
        return self._P

    @property
    def position(self) -> np.ndarray:
        """Camera centre in the world frame, metres: c = −R_cwᵀ t_cw (read-only (3,))."""
        return self._center

    @property
    def optical_axis(self) -> np.ndarray:
        """Unit optical axis z_c in the world frame (the direction of increasing Z)."""
        return self.R_cw[2]

    @property
    def alpha_u(self) -> float:
        """α_u = K[0, 0], image units per unit normalized coordinate."""
        return float(self.K[0, 0])

    @property
    def alpha_v(self) -> float:
        """α_v = K[1, 1], image units per unit normalized coordinate."""
        return float(self.K[1, 1])

    @property
    def skew(self) -> float:
        """s = K[0, 1], image units."""
        return float(self.K[0, 1])

    @property
    def half_width(self) -> float:
        """Half the sensor's width (u_max − u_min)/2, image units: 5 V for the PSD, 320 px for 640 px."""
        return 0.5 * (self.sensor[1] - self.sensor[0])

    @property
    def image_scale(self) -> float:
        """:attr:`half_width` / 5 V, the PSD's half-width (1 for the PSD, 64 for a 640 px wide image).

        Every absolute image-space constant of rfc was set on the PSD (the "tracked" RMS
        of 0.01 V, the default prediction noise, ...); multiplied by this factor of the
        *nominal* camera it keeps the same size relative to the sensor (docs/config.md,
        "Image units")."""
        return self.half_width / PSD_HALF_WIDTH_V

    @property
    def principal_point(self) -> tuple[float, float]:
        """(u₀, v₀) = (K[0, 2], K[1, 2]), image units."""
        return float(self.K[0, 2]), float(self.K[1, 2])

    # ------------------------------------------------------------------ projection

    def project(self, p) -> tuple[np.ndarray, float]:
        """Image position and depth of world point ``p`` (spec section 2).

        ``p``: (3,) metres, world frame. Returns ``(x, Z)``: x = (Π r̄)₁,₂ / Z, a new
        (2,) array in image units, and Z = π₃ᵀ r̄ in metres. Always returns both;
        x is meaningless when Z ≤ 0 (the point is behind the camera) and is NaN
        when Z = 0. Does not look at the sensor bounds (see :meth:`measure`).
        """
        px, py, pz = p.tolist() if type(p) is np.ndarray else map(float, p)
        P00, P01, P02, P03, P10, P11, P12, P13, P20, P21, P22, P23 = self._Pf
        Z = P20 * px + P21 * py + P22 * pz + P23
        x = np.empty(2)
        if Z != 0.0:
            x[0] = (P00 * px + P01 * py + P02 * pz + P03) / Z
            x[1] = (P10 * px + P11 * py + P12 * pz + P13) / Z
        else:
            x[:] = np.nan
        return x, Z

    def project_each(self, points) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`project` of each row of ``points`` (N, 3), in one compiled loop with the same
        arithmetic (so the same bits): x (N, 2), Z (N,). :meth:`project_points` is the
        matrix form, equal to round-off."""
        pts = np.ascontiguousarray(points, dtype=float).reshape(-1, 3)
        x = np.empty((len(pts), 2))
        Z = np.empty(len(pts))
        _project_rows(np.array(self._Pf), pts, x, Z)
        return x, Z

    def project_points(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Vectorized :meth:`project`: ``points`` (N, 3) metres → x (N, 2), Z (N,)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        h = pts @ self._P[:, :3].T + self._P[:, 3]
        Z = h[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = h[:, :2] / Z[:, None]
        x[Z == 0.0] = np.nan
        return x, Z

    def measure(self, p) -> np.ndarray | None:
        """What the sensor returns for world point ``p`` ((3,), metres).

        The image position x ((2,), image units) when Z > 0 and x lies on the sensor
        (bounds inclusive), else ``None``: the sensor returns nothing (spec section 2).
        """
        x, Z = self.project(p)
        if Z <= 0.0:
            return None
        u_min, u_max, v_min, v_max = self.sensor
        if u_min <= x[0] <= u_max and v_min <= x[1] <= v_max:
            return x
        return None

    def sees(self, p) -> bool:
        """True when :meth:`measure` would return an image position for ``p`` ((3,), m)."""
        px, py, pz = p.tolist() if type(p) is np.ndarray else map(float, p)
        P00, P01, P02, P03, P10, P11, P12, P13, P20, P21, P22, P23 = self._Pf
        Z = P20 * px + P21 * py + P22 * pz + P23
        if Z <= 0.0:
            return False
        u = (P00 * px + P01 * py + P02 * pz + P03) / Z
        v = (P10 * px + P11 * py + P12 * pz + P13) / Z
        u_min, u_max, v_min, v_max = self.sensor
        return u_min <= u <= u_max and v_min <= v <= v_max

    def image_velocity(self, p, v) -> np.ndarray:
        """Exact image velocity ẋ = Z⁻¹ E(x) Π̄ ṗ (spec eq. 4–5).

        ``p``: (3,) world point, metres; ``v``: (3,) its velocity ṗ, m/s. Returns
        ẋ (2,) in image units per second: ẋ_c = (π̄_c ṗ − x_c π̄₃ ṗ) / Z, c = 1, 2.
        Meaningful only where Z > 0 (NaN at Z = 0).
        """
        px, py, pz = p.tolist() if type(p) is np.ndarray else map(float, p)
        vx, vy, vz = v.tolist() if type(v) is np.ndarray else map(float, v)
        P00, P01, P02, P03, P10, P11, P12, P13, P20, P21, P22, P23 = self._Pf
        Z = P20 * px + P21 * py + P22 * pz + P23
        xd = np.empty(2)
        if Z == 0.0:
            xd[:] = np.nan
            return xd
        u = (P00 * px + P01 * py + P02 * pz + P03) / Z
        w = (P10 * px + P11 * py + P12 * pz + P13) / Z
        c = P20 * vx + P21 * vy + P22 * vz
        xd[0] = (P00 * vx + P01 * vy + P02 * vz - u * c) / Z
        xd[1] = (P10 * vx + P11 * vy + P12 * vz - w * c) / Z
        return xd

    def interaction_matrix(self, p) -> tuple[np.ndarray, float]:
        """L(x) = E(x) Π̄ and Z at world point ``p`` ((3,), m), so that Z ẋ = L(x) ṗ (eq. 4–5).

        Returns L (2, 3) in image units per metre, and Z in metres.
        """
        x, Z = self.project(p)
        Pb = self._P[:, :3]
        return Pb[:2] - np.outer(x, Pb[2]), Z

    # ------------------------------------------------------------------ geometry

    def backproject_to_plane(self, x, plane_point, plane_normal) -> np.ndarray:
        """The world point on a plane whose image is ``x``.

        ``x``: (2,) image units; ``plane_point``: (3,) a point of the plane, metres;
        ``plane_normal``: (3,) its normal (any non-zero length). The ray
        r(λ) = c + λ d, d = R_cwᵀ K⁻¹ [u; v; 1] (λ = Z, since z_cᵀ d = 1) meets the
        plane at λ = nᵀ(p₀ − c) / nᵀd. Returns r(λ), (3,) metres.

        Raises ConfigError when the ray is parallel to the plane or meets it
        behind the camera (λ ≤ 0): then no point of the plane has image x.
        """
        xv = _finite_array("x", x, (2,))
        p0 = _finite_array("plane_point", plane_point, (3,))
        n = _unit("plane_normal", plane_normal)
        d = self._ray_w @ np.array([xv[0], xv[1], 1.0])
        c = self._center
        den = float(n @ d)
        lam = float(n @ (p0 - c)) / den if den != 0.0 else math.inf
        if not (math.isfinite(lam) and lam > 0.0):
            raise ConfigError(
                "x", x, "an image point whose ray meets the plane in front of the camera "
                f"(plane through {p0.tolist()} with normal {n.tolist()}; got depth {lam:.6g} m)"
            )
        return c + lam * d

    def footprint(self, plane_point, plane_normal) -> np.ndarray:
        """The field-of-view footprint: the sensor corners carried onto a plane.

        ``plane_point`` (3,) metres, ``plane_normal`` (3,). Returns (4, 3) metres, the
        back-projections of (u_min, v_min), (u_max, v_min), (u_max, v_max),
        (u_min, v_max) in that order (a convex quadrilateral). Raises ConfigError if
        a corner ray misses the plane in front of the camera (unbounded footprint).

        Kept on the camera (immutable) per plane, exactly as given (its float64 bytes): the pre-flight
        asks each hypothesis camera for the distance of many tips (a fresh copy is returned each time).
        """
        key = (np.asarray(plane_point, float).tobytes(), np.asarray(plane_normal, float).tobytes())
        kept = self.__dict__.get("_footprints")
        if kept is not None and key in kept:
            return kept[key].copy()
        out = self._footprint(plane_point, plane_normal)
        if kept is None or len(kept) >= 8:
            kept = {}
            object.__setattr__(self, "_footprints", kept)
        kept[key] = out.copy()
        return out

    def _footprint(self, plane_point, plane_normal) -> np.ndarray:
        u_min, u_max, v_min, v_max = self.sensor
        corners = ((u_min, v_min), (u_max, v_min), (u_max, v_max), (u_min, v_max))
        try:
            return np.array(
                [self.backproject_to_plane(c, plane_point, plane_normal) for c in corners]
            )
        except ConfigError as e:
            if e.key != "x":
                raise
            raise ConfigError(
                "plane_normal", plane_normal,
                "a plane that every sensor-corner ray meets in front of the camera "
                "(otherwise the footprint is unbounded)",
            ) from None

    def distance_outside_footprint(self, p, plane_point, plane_normal) -> float:
        """Signed distance in the plane from ``p`` to the FOV footprint, metres (> 0 outside).

        ``p`` (3,) metres is first projected orthogonally onto the plane
        (``plane_point`` (3,) m, ``plane_normal`` (3,)). The result is the distance
        to the nearest edge of :meth:`footprint`, positive outside the footprint,
        negative inside, zero on its boundary. Example: "the tool tip starts at
        least 5 cm outside the FOV" is ``distance_outside_footprint(tip, …) ≥ 0.05``.
        """
        pv = _finite_array("p", p, (3,))
        n = _unit("plane_normal", plane_normal)
        C = self.footprint(plane_point, n)
        q = pv - n * float(n @ (pv - C[0]))
        dmin = math.inf
        signs = []
        for i in range(4):
            a, b = C[i], C[(i + 1) % 4]
            e = b - a
            w = q - a
            signs.append(float(n @ np.cross(e, w)))
            tt = min(1.0, max(0.0, float(e @ w) / float(e @ e)))
            dmin = min(dmin, float(np.linalg.norm(w - tt * e)))
        inside = all(s >= 0.0 for s in signs) or all(s <= 0.0 for s in signs)
        return -dmin if inside else dmin

    # ------------------------------------------------------------------ constructors

    @staticmethod
    def intrinsic_matrix(
        alpha_u: float, alpha_v: float, u0: float = 0.0, v0: float = 0.0, skew: float = 0.0
    ) -> np.ndarray:
        """K = [[α_u, s, u₀], [0, α_v, v₀], [0, 0, 1]] (image units); validates α > 0."""
        au = _positive("alpha_u", alpha_u, "image units per unit normalized coordinate")
        av = _positive("alpha_v", alpha_v, "image units per unit normalized coordinate")
        return np.array(
            [
                [au, _finite_float("skew", skew), _finite_float("u0", u0)],
                [0.0, av, _finite_float("v0", v0)],
                [0.0, 0.0, 1.0],
            ]
        )

    @classmethod
    def from_pose(
        cls,
        R_wc,
        position,
        *,
        alpha_u: float,
        alpha_v: float | None = None,
        u0: float = 0.0,
        v0: float = 0.0,
        skew: float = 0.0,
        sensor: Sequence[float],
    ) -> "PinholeCamera":
        """Camera whose axes x_c, y_c, z_c are the columns of ``R_wc`` (camera-to-world
        rotation, (3, 3)) with its centre at ``position`` ((3,), metres). Intrinsics as in
        :meth:`intrinsic_matrix` (``alpha_v`` defaults to ``alpha_u``); ``sensor`` =
        (u_min, u_max, v_min, v_max), image units."""
        R_wc = _finite_array("R_wc", R_wc, (3, 3))
        c = _finite_array("position", position, (3,))
        K = cls.intrinsic_matrix(alpha_u, alpha_u if alpha_v is None else alpha_v, u0, v0, skew)
        R_cw = R_wc.T
        return cls(K, R_cw, -R_cw @ c, tuple(sensor))

    @classmethod
    def looking_at(
        cls,
        position,
        target,
        up=(0.0, 1.0, 0.0),
        *,
        alpha_u: float,
        alpha_v: float | None = None,
        u0: float = 0.0,
        v0: float = 0.0,
        skew: float = 0.0,
        sensor: Sequence[float],
    ) -> "PinholeCamera":
        """A camera at ``position`` whose optical axis passes through ``target``.

        ``position``, ``target``: (3,) metres, world frame. ``up``: (3,) the world
        direction that appears *up* in the image, i.e. towards −v (images are drawn
        with v downward); it must not be parallel to the viewing direction. Axes:
        z_c = (target − position)/‖·‖, x_c = (z_c × up)/‖·‖ (image u, "right"),
        y_c = z_c × x_c (image v, "down"). With the default ``up = (0, 1, 0)`` a
        camera above the z = const plane looking straight down has u along world +x
        and v along world −y (see the module docstring).

        Intrinsics: ``alpha_u``, ``alpha_v`` (default ``alpha_u``) > 0, image units
        per unit normalized coordinate; ``u0``, ``v0``, ``skew`` image units;
        ``sensor`` = (u_min, u_max, v_min, v_max), image units.
        """
        c = _finite_array("position", position, (3,))
        tg = _finite_array("target", target, (3,))
        if np.linalg.norm(tg - c) < 1e-12:
            raise ConfigError("target", target, f"a point different from position {c.tolist()}")
        z = (tg - c) / np.linalg.norm(tg - c)
        upv = _unit("up", up)
        xc = np.cross(z, upv)
        nx = float(np.linalg.norm(xc))
        if nx < 1e-9:
            raise ConfigError("up", up, f"a direction not parallel to the viewing direction {z.tolist()}")
        xc /= nx
        yc = np.cross(z, xc)
        return cls.from_pose(
            np.column_stack([xc, yc, z]), c,
            alpha_u=alpha_u, alpha_v=alpha_v, u0=u0, v0=v0, skew=skew, sensor=sensor,
        )

    @classmethod
    def tilted_above(
        cls,
        point_on_plane,
        height: float,
        tilt_deg: float = 0.0,
        tilt_axis=(1.0, 0.0, 0.0),
        *,
        alpha_u: float,
        alpha_v: float | None = None,
        u0: float = 0.0,
        v0: float = 0.0,
        skew: float = 0.0,
        sensor: Sequence[float],
        roll_deg: float = 0.0,
    ) -> "PinholeCamera":
        """A camera ``height`` metres above a horizontal plane, looking down, tilted and rolled.

        World z is up; the motion plane is z = ``point_on_plane[2]``. Start from the
        untilted camera straight above ``point_on_plane`` (axes x_c = +x, y_c = −y,
        z_c = −z: u along world +x, v along world −y). Rotate it rigidly about the
        horizontal line through ``point_on_plane`` along ``tilt_axis`` ((3,), must be
        horizontal) by ``tilt_deg`` (degrees, right-hand rule, |tilt| < 90), and slide
        it along its optical axis so that its centre stays ``height`` (m, > 0) above the
        plane. The optical axis then passes through ``point_on_plane`` and makes
        ``|tilt_deg|`` with the vertical; the camera centre is
        ``point_on_plane + height/cos(tilt) · R_tilt e_z``.

        Sign: with ``tilt_axis = (1, 0, 0)`` and ``tilt_deg > 0`` the camera centre
        moves towards −y and the optical axis leans towards +y (it looks along
        (0, sin, −cos)); depth then grows towards image −v (world +y). The image axes
        are carried along by the tilt (u along R_tilt x̂, v along −R_tilt ŷ).

        Roll: ``roll_deg`` (degrees) turns the camera about its own optical axis z_c
        (right-hand rule about z_c, applied last): its axes become
        (x_c, y_c) ← (cos ψ x_c + sin ψ y_c, −sin ψ x_c + cos ψ y_c), so the image of
        a fixed scene turns by −ψ about the principal point. The optical axis, the
        camera centre and hence every depth are unchanged.

        Intrinsics and ``sensor`` as in :meth:`looking_at`.
        """
        p0 = _finite_array("point_on_plane", point_on_plane, (3,))
        roll = _finite_float("roll_deg", roll_deg, "a finite angle in degrees")
        h = _positive("height", height, "metres above the plane")
        tilt = _finite_float("tilt_deg", tilt_deg, "a finite angle in degrees, |tilt_deg| < 90")
        if not abs(tilt) < 90.0:
            raise ConfigError("tilt_deg", tilt_deg, "a finite angle in degrees, |tilt_deg| < 90")
        axis = _unit("tilt_axis", tilt_axis)
        if abs(axis[2]) > 1e-9:
            raise ConfigError("tilt_axis", tilt_axis, "a horizontal direction (z component 0)")
        th = math.radians(tilt)
        Rt = _rotation_about(axis, th)
        R_wc = Rt @ np.diag([1.0, -1.0, -1.0]) @ _rotation_about(np.array([0.0, 0.0, 1.0]), math.radians(roll))
        c = p0 + (h / math.cos(th)) * (Rt @ np.array([0.0, 0.0, 1.0]))
        return cls.from_pose(
            R_wc, c, alpha_u=alpha_u, alpha_v=alpha_v, u0=u0, v0=v0, skew=skew, sensor=sensor
        )

    @classmethod
    def psd(
        cls,
        point_on_plane,
        height: float,
        tilt_deg: float = 0.0,
        tilt_axis=(1.0, 0.0, 0.0),
        *,
        focal_scale: float = 1.0,
        roll_deg: float = 0.0,
    ) -> "PinholeCamera":
        """The paper's Hamamatsu PSD C5949 camera (spec section 7), posed as :meth:`tilted_above`.

        Focal length f = 0.025 m, image plane 0.01 m × 0.01 m, output −5…5 V, so
        1000 V per metre on the sensor: α_u = α_v = focal_scale · f · 1000 V/m
        = focal_scale · 25 V, u₀ = v₀ = 0, s = 0, sensor (−5, 5, −5, 5) V.
        ``focal_scale`` (> 0, dimensionless) models a nominal camera whose focal
        scale is off (e.g. 1.1 for 10 % too long). Pose arguments: ``point_on_plane``
        (3,) m, ``height`` m, ``tilt_deg`` degrees (the paper's camera: 6.6),
        ``tilt_axis`` (3,) horizontal, ``roll_deg`` degrees about the optical axis.
        """
        fs = _positive("focal_scale", focal_scale, "dimensionless")
        alpha = fs * PSD_FOCAL_LENGTH_M * PSD_VOLTS_PER_M
        return cls.tilted_above(
            point_on_plane, height, tilt_deg, tilt_axis,
            alpha_u=alpha, alpha_v=alpha, sensor=PSD_SENSOR_V, roll_deg=roll_deg,
        )

    @classmethod
    def pinhole(
        cls,
        point_on_plane,
        height: float,
        tilt_deg: float = 0.0,
        tilt_axis=(1.0, 0.0, 0.0),
        *,
        fx: float,
        fy: float,
        cx: float,
        cy: float,
        skew: float = 0.0,
        width: float,
        height_px: float,
        focal_scale: float = 1.0,
        roll_deg: float = 0.0,
    ) -> "PinholeCamera":
        """A pixel camera (``camera.*.kind = "pinhole"``), posed as :meth:`tilted_above`.

        K = [[focal_scale·fx, skew, cx], [0, focal_scale·fy, cy], [0, 0, 1]] (pixels), the
        sensor (0, ``width``, 0, ``height_px``) px (u to the right, v down, the origin at the
        image's top-left corner), unit "px". The optical axis passes through
        ``point_on_plane``, which images at the principal point (cx, cy). ``focal_scale``
        (> 0) scales both focal lengths, as the PSD's does (the ``[uncertainty]`` bound
        ``camera_focal_scale`` is relative to the written fx, fy).
        """
        fs = _positive("focal_scale", focal_scale, "dimensionless")
        w = _positive("width", width, "pixels")
        hp = _positive("height_px", height_px, "pixels")
        fxv = _positive("fx", fx, "pixels")
        fyv = _positive("fy", fy, "pixels")
        cxv = _finite_float("cx", cx)
        cyv = _finite_float("cy", cy)
        if not 0.0 < cxv < w:
            raise ConfigError("cx", cx, f"a principal point inside the image: 0 < cx < width = {w:g} px")
        if not 0.0 < cyv < hp:
            raise ConfigError("cy", cy, f"a principal point inside the image: 0 < cy < height_px = {hp:g} px")
        cam = cls.tilted_above(
            point_on_plane, height, tilt_deg, tilt_axis,
            alpha_u=fs * fxv, alpha_v=fs * fyv, u0=cxv, v0=cyv, skew=_finite_float("skew", skew),
            sensor=(0.0, w, 0.0, hp), roll_deg=roll_deg,
        )
        return cls(cam.K, cam.R_cw, cam.t_cw, cam.sensor, unit="px")



# --------------------------------------------------------------------------- the sensor (rfc.sensor)

#: names that moved to :mod:`rfc.sensor` (the sampled sensor, its kernel and its layout), still
#: importable from here: ``from rfc.camera import CameraSensor`` (resolved on first use, so that
#: rfc.sensor, which imports this module, may be imported first)
_SENSOR_NAMES = frozenset((
    "CameraSensor", "Measurement", "dropout_schedule", "check_latency", "occluder_problem", "OCCLUDERS_ALLOWED",
    "sample_step", "WHY_NAMES", "WHY_SEEN", "WHY_OUT_OF_VIEW", "WHY_DROPPED", "WHY_OCCLUDED", "WHY_WAITING",
    "SAMPLE_NONE", "SAMPLE_HELD", "SAMPLE_NEW", "SAMPLE_NO_V", "SAMPLE_REFILL", "SAMPLE_REFILL_DROPS",
    "SAMPLE_OVERFLOW", "ST_WHY", "ST_TAKEN", "MAX_LATENCY_FRAMES", "MAX_BURST_FRAMES", "SENSOR_C", "SENSOR_ST",
))


def __getattr__(name: str):
    if name in _SENSOR_NAMES:
        from . import sensor

        return getattr(sensor, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def camera_from_config(c: dict, plane_height: float, key: str) -> PinholeCamera:
    """A camera from a ``[camera.true]`` / ``[camera.nominal]`` table: the PSD preset (kind = "psd") or a
    pixel camera (kind = "pinhole", its ``[intrinsics]`` sub-table), posed by the shared pose keys.

    ``plane_height``: z of the working plane (m) the optical axis meets at ``target``; ``key``: the
    table's dotted path, which prefixes every :class:`ConfigError`. A new camera kind is a branch here
    plus its keys in :mod:`rfc.config` (docs/architecture.md, "Adding a camera")."""
    point = [c["target"][0], c["target"][1], plane_height]
    try:
        if c.get("kind", "psd") == "pinhole":
            k = c["intrinsics"]
            return PinholeCamera.pinhole(point, c["height"], c["tilt_deg"], c["tilt_axis"], fx=k["fx"], fy=k["fy"],
                                         cx=k["cx"], cy=k["cy"], skew=k.get("skew") or 0.0, width=k["width"],
                                         height_px=k["height"], focal_scale=c["focal_scale"], roll_deg=c["roll_deg"])
        return PinholeCamera.psd(point, c["height"], c["tilt_deg"],
                                 c["tilt_axis"], focal_scale=c["focal_scale"], roll_deg=c["roll_deg"])
    except ConfigError as exc:  # re-key it to the config's dotted path
        name = {"height_px": "intrinsics.height"}.get(exc.key, exc.key)
        if exc.key in ("fx", "fy", "cx", "cy", "skew", "width"):
            name = "intrinsics." + exc.key
        raise ConfigError(f"{key}.{name}", exc.value, exc.allowed) from None
