"""The fixed, uncalibrated camera: pinhole projection, field of view, PSD preset, sampling.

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


# the sensor's state vector (CameraSensor._st) and constants (CameraSensor._C)
_ST_HAS_PREV, _ST_PREV_T, _ST_PREV_U, _ST_PREV_V, _ST_YU, _ST_YV, _ST_NOISE_I = range(7)
_ST_NEXT, _ST_SEEN, _ST_TAKEN = 7, 8, 9  # next sample instant (in periods), the held sample sees, its time
# why the held sample has no measurement (WHY_*), the dropout schedule (the frame index where the
# current/next burst starts and the first frame after it, the next pair of the drawn block), the
# latency ring (its oldest entry, the number of entries waiting)
_ST_WHY, _ST_DROP_START, _ST_DROP_END, _ST_DROP_I, _ST_RING_HEAD, _ST_RING_N = 10, 11, 12, 13, 14, 15
#: public indices into the state array of :meth:`CameraSensor.kernel_arrays`: why there is no
#: measurement (WHY_*) and the time the held frame was taken (s)
ST_WHY, ST_TAKEN = _ST_WHY, _ST_TAKEN
_ST_SIZE = 16  # then the latency ring (_RING_WIDTH per entry), then the dropout block (pairs G, L)
_RING_WIDTH = 6  # one frame waiting to be delivered: [t_image, why, u, v, u̇, v̇]
_C_BOUNDS, _C_EXACT, _C_STD, _C_TAU, _C_RATE = 12, 16, 17, 18, 19
# latency (s), dropout on (0/1), ring capacity and offset in st, dropout block offset and pairs, occluders
_C_LAT, _C_DROP, _C_RING_CAP, _C_RING_OFF, _C_DROP_OFF, _C_DROP_PAIRS, _C_NOCC, _C_OCC = range(20, 28)
_ROUND_OFF = 1e-6  # fraction of a sample period forgiven when comparing times
SAMPLE_NONE, SAMPLE_HELD, SAMPLE_NEW, SAMPLE_NO_V, SAMPLE_REFILL = 0, 1, 2, 3, 4  # codes of sample_step
SAMPLE_REFILL_DROPS, SAMPLE_OVERFLOW = 5, 6
#: why the controller has no measurement (CameraSensor.why, the log's ``sensor_why``)
WHY_SEEN, WHY_OUT_OF_VIEW, WHY_DROPPED, WHY_OCCLUDED, WHY_WAITING = 0, 1, 2, 3, 4
WHY_NAMES = ("measured", "out of view", "dropped", "occluded", "waiting for the first frame (latency)")


@njit(cache=True)
def _take_sample(C, st, t, p, v, have_v, noise, dropped, out):
    """One image of :class:`CameraSensor` (see :meth:`CameraSensor.sample`) into ``out`` = [u, v, u̇, v̇]:
    returns WHY_SEEN (0) when the tip is measured, else why not: WHY_OUT_OF_VIEW (Z ≤ 0 or off the
    sensor), WHY_OCCLUDED (its true image inside an occluder active at t), WHY_DROPPED (``dropped``: the frame is
    lost; the velocity filter keeps its state, so the next difference spans the gap); −1 when
    ``velocity="exact"`` needs the tip velocity and none was given. Python's float arithmetic, in
    the same order as :meth:`PinholeCamera.project`."""
    px = p[0]
    py = p[1]
    pz = p[2]
    Z = C[8] * px + C[9] * py + C[10] * pz + C[11]
    if Z <= 0.0:
        st[_ST_HAS_PREV] = 0.0
        return WHY_OUT_OF_VIEW
    u = (C[0] * px + C[1] * py + C[2] * pz + C[3]) / Z
    w = (C[4] * px + C[5] * py + C[6] * pz + C[7]) / Z
    if not (C[_C_BOUNDS] <= u <= C[_C_BOUNDS + 1] and C[_C_BOUNDS + 2] <= w <= C[_C_BOUNDS + 3]):
        st[_ST_HAS_PREV] = 0.0
        return WHY_OUT_OF_VIEW
    for j in range(int(C[_C_NOCC])):
        o = _C_OCC + 6 * j
        if C[o + 4] <= t < C[o + 5] and C[o] <= u <= C[o + 2] and C[o + 1] <= w <= C[o + 3]:
            st[_ST_HAS_PREV] = 0.0
            return WHY_OCCLUDED
    if dropped:
        return WHY_DROPPED
    exact = C[_C_EXACT] != 0.0
    du = 0.0
    dv = 0.0
    if exact:
        if not have_v:
            return -1
        vx = v[0]
        vy = v[1]
        vz = v[2]
        c = C[8] * vx + C[9] * vy + C[10] * vz
        du = (C[0] * vx + C[1] * vy + C[2] * vz - u * c) / Z
        dv = (C[4] * vx + C[5] * vy + C[6] * vz - w * c) / Z
    std = C[_C_STD]
    if std > 0.0:
        i = int(st[_ST_NOISE_I])
        st[_ST_NOISE_I] = i + 2
        u += std * noise[i]
        w += std * noise[i + 1]
    if not exact:
        if st[_ST_HAS_PREV] == 0.0:
            st[_ST_YU] = 0.0
            st[_ST_YV] = 0.0
        else:
            dt = t - st[_ST_PREV_T]
            tau = C[_C_TAU]
            a = 1.0 - np.exp(-dt / tau) if tau > 0.0 else 1.0
            st[_ST_YU] += a * ((u - st[_ST_PREV_U]) / dt - st[_ST_YU])
            st[_ST_YV] += a * ((w - st[_ST_PREV_V]) / dt - st[_ST_YV])
        st[_ST_HAS_PREV] = 1.0
        st[_ST_PREV_T] = t
        st[_ST_PREV_U] = u
        st[_ST_PREV_V] = w
        du = st[_ST_YU]
        dv = st[_ST_YV]
    out[0] = u
    out[1] = w
    out[2] = du
    out[3] = dv
    return WHY_SEEN


@njit(cache=True)
def _deliver(C, st, t, out):
    """The latency ring: hand out every waiting frame whose t_image + latency ≤ t (1e-6 of a period
    forgiven); the last one handed out becomes the held sample (``out`` = its [x, ẋ] when it sees).
    SAMPLE_NEW / SAMPLE_NONE when one arrived at this step, else the held sample's code."""
    cap = int(C[_C_RING_CAP])
    off = int(C[_C_RING_OFF])
    lat = C[_C_LAT]
    slack = _ROUND_OFF / C[_C_RATE]
    arrived = False
    while st[_ST_RING_N] > 0.0:
        e = off + _RING_WIDTH * int(st[_ST_RING_HEAD])
        if t < st[e] + lat - slack:
            break
        why = st[e + 1]
        st[_ST_WHY] = why
        st[_ST_TAKEN] = st[e]
        if why == WHY_SEEN:
            out[0] = st[e + 2]
            out[1] = st[e + 3]
            out[2] = st[e + 4]
            out[3] = st[e + 5]
            st[_ST_SEEN] = 1.0
        else:
            st[_ST_SEEN] = 0.0
        st[_ST_RING_HEAD] = (st[_ST_RING_HEAD] + 1.0) % cap
        st[_ST_RING_N] -= 1.0
        arrived = True
    if arrived:
        return SAMPLE_NEW if st[_ST_SEEN] != 0.0 else SAMPLE_NONE
    return SAMPLE_HELD if st[_ST_SEEN] != 0.0 else SAMPLE_NONE


@njit(cache=True)
def sample_step(C, st, t, p, v, have_v, noise, out):
    """:meth:`CameraSensor.sample_into` as one kernel (``C``, ``st``: the sensor's constants and
    state, :meth:`CameraSensor.kernel_arrays`): SAMPLE_NEW (2) when a measurement of the tip arrives
    at this step, with out = [u, v, u̇, v̇]; SAMPLE_HELD (1) while the held measurement sees it
    (``out`` untouched); SAMPLE_NONE (0) when there is no measurement (st[_ST_WHY] says why);
    SAMPLE_NO_V (3) when ``velocity="exact"`` needs the tip velocity and none was given;
    SAMPLE_REFILL (4) / SAMPLE_REFILL_DROPS (5), before any state the call would repeat has changed,
    when the noise block / the dropout block is used up (the caller draws the next one and calls
    again: :meth:`CameraSensor.after_sample`); SAMPLE_OVERFLOW (6) if the latency ring is full
    (its capacity is proven enough: a bug).

    At a sample instant t_k = k / rate the image is taken (:func:`_take_sample`); frame k is lost
    when the dropout schedule says so (bursts of drawn lengths separated by drawn good runs, spec:
    docs/reliability.md "Sensor faults"). Without latency it is the held sample at once; with
    latency d it waits in a ring in ``st`` and arrives at the first step with t ≥ t_k + d."""
    s = t * C[_C_RATE]
    lat = C[_C_LAT]
    if s < st[_ST_NEXT]:
        if lat > 0.0 and st[_ST_RING_N] > 0.0:
            return _deliver(C, st, t, out)
        return SAMPLE_HELD if st[_ST_SEEN] != 0.0 else SAMPLE_NONE
    if C[_C_STD] > 0.0 and st[_ST_NOISE_I] >= noise.shape[0]:
        return SAMPLE_REFILL
    k = np.floor(s + _ROUND_OFF)
    dropped = False
    if C[_C_DROP] != 0.0:
        while k >= st[_ST_DROP_END]:  # the next burst: G >= 1 good frames, then L >= 1 lost ones
            i = int(st[_ST_DROP_I])
            if i >= int(C[_C_DROP_PAIRS]):
                return SAMPLE_REFILL_DROPS
            b = int(C[_C_DROP_OFF]) + 2 * i
            st[_ST_DROP_START] = st[_ST_DROP_END] + st[b]
            st[_ST_DROP_END] = st[_ST_DROP_START] + st[b + 1]
            st[_ST_DROP_I] = i + 1
        dropped = k >= st[_ST_DROP_START]
    if lat > 0.0 and st[_ST_RING_N] >= C[_C_RING_CAP]:
        return SAMPLE_OVERFLOW
    st[_ST_NEXT] = k + 1.0 - _ROUND_OFF
    if lat == 0.0:
        why = _take_sample(C, st, t, p, v, have_v, noise, dropped, out)
        if why < 0:
            return SAMPLE_NO_V
        st[_ST_WHY] = why
        st[_ST_SEEN] = 1.0 if why == WHY_SEEN else 0.0
        st[_ST_TAKEN] = t
        return SAMPLE_NEW if why == WHY_SEEN else SAMPLE_NONE
    cap = int(C[_C_RING_CAP])
    e = int(C[_C_RING_OFF]) + _RING_WIDTH * ((int(st[_ST_RING_HEAD]) + int(st[_ST_RING_N])) % cap)
    why = _take_sample(C, st, t, p, v, have_v, noise, dropped, st[e + 2:e + 6])
    if why < 0:
        return SAMPLE_NO_V
    st[e] = t
    st[e + 1] = why
    st[_ST_RING_N] += 1.0
    return _deliver(C, st, t, out)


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
        """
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


# --------------------------------------------------------------------------- sensor


class Measurement:
    """One camera sample: image position ``x`` (2,), image velocity ``x_dot`` (2,), time ``t``.

    ``x``: image units; ``x_dot``: image units per second; ``t``: the simulation time
    (s) at which the image was taken. The arrays are read-only (the same object is
    handed out while a sample is held).
    """

    __slots__ = ("x", "x_dot", "t")

    def __init__(self, x: np.ndarray, x_dot: np.ndarray, t: float):
        self.x = x
        self.x_dot = x_dot
        self.t = t

    def __repr__(self) -> str:
        return f"Measurement(x={self.x.tolist()}, x_dot={self.x_dot.tolist()}, t={self.t!r})"


_VELOCITY_MODES = ("exact", "filtered")
_NOISE_BLOCK = 4096  # standard normals drawn at a time (pairs of 2048 samples)
_DROP_BLOCK = 1024  # dropout (good run, burst) pairs drawn at a time
#: the most frames a latency may hold in flight (latency_s x rate_hz; the ring is 48 bytes a frame)
MAX_LATENCY_FRAMES = 1e6
#: the longest burst of lost frames (dropout_burst_s x rate_hz)
MAX_BURST_FRAMES = 1e9
#: the spawn key of the dropout stream: SeedSequence(seed, spawn_key=(_DROP_STREAM,)) ("DROP"),
#: independent of the noise stream default_rng(seed), so a run without dropout keeps its noise bit for bit
_DROP_STREAM = 0x44524F50


def dropout_schedule(p: float, burst_s: float, rate_hz: float) -> tuple[int, float, float]:
    """The dropout model of :class:`CameraSensor` (docs/reliability.md, "Sensor faults"):
    ``(n_max, mean_burst, a)``.

    Frames are lost in bursts of L frames, L uniform on {1, …, n_max} with
    n_max = max(1, ⌊burst_s · rate_hz⌋) (``burst_s``: the longest burst, s), mean
    E[L] = (n_max + 1)/2; a burst follows G ≥ 1 good frames, G geometric with
    P(G = g) = (1 − a)^{g−1} a (mean 1/a), so two bursts never touch and no observed run of
    lost frames is longer than n_max. The long-run fraction of lost frames is
    E[L] / (E[G] + E[L]) = p, hence a = p / (E[L] (1 − p)). That needs a ≤ 1:
    p ≤ E[L] / (E[L] + 1) (at least one good frame after each burst); a larger ``p`` raises
    ConfigError("dropout_p"). ``p`` = 0: no frame is lost (a = 0, nothing is drawn).
    """
    p = _finite_float("dropout_p", p, "a probability in [0, 1)")
    if not 0.0 <= p < 1.0:
        raise ConfigError("dropout_p", p, "a probability in [0, 1) (the long-run fraction of frames lost)")
    burst_s = _finite_float("dropout_burst_s", burst_s, "a finite number >= 0 (s, the longest burst)")
    if burst_s < 0.0:
        raise ConfigError("dropout_burst_s", burst_s, "a finite number >= 0 (s, the longest burst)")
    rate = _positive("rate_hz", rate_hz, "frames per second, Hz")
    if not burst_s * rate <= MAX_BURST_FRAMES:
        raise ConfigError("dropout_burst_s", burst_s, f"a finite number >= 0 (s, the longest burst) of at most "
                          f"{MAX_BURST_FRAMES:.0e} frames at rate_hz = {rate:g} Hz")
    n_max = max(1, int(math.floor(burst_s * rate + 1e-9)))
    mean = 0.5 * (n_max + 1)
    p_max = mean / (mean + 1.0)
    if p > p_max:
        raise ConfigError("dropout_p", p, f"a probability in [0, {p_max:.6g}] with bursts of at most {n_max} "
                          f"frame(s) (dropout_burst_s = {burst_s:g} s at rate_hz = {rate:g} Hz, mean burst "
                          f"{mean:g} frames, at least one good frame after each): a longer dropout_burst_s allows more")
    return n_max, mean, (p / (mean * (1.0 - p)) if p > 0.0 else 0.0)


def check_latency(latency_s: float, rate_hz: float) -> None:
    """ConfigError("latency_s") when more than :data:`MAX_LATENCY_FRAMES` frames would be in flight."""
    if not latency_s * rate_hz <= MAX_LATENCY_FRAMES:
        raise ConfigError("latency_s", latency_s, f"a finite number >= 0 (s) with at most {MAX_LATENCY_FRAMES:.0e} "
                          f"frames in flight (latency_s x rate_hz, rate_hz = {rate_hz:g} Hz)")


#: what ``occluders`` allows (rfc.config uses the same words)
OCCLUDERS_ALLOWED = ("a list of rectangles [x0, y0, x1, y1] (image units, finite, x0 < x1 and y0 < y1), each "
                     "optionally with [..., t_from, t_to] (s, t_from < t_to: there only while t_from <= t < t_to): "
                     "the image regions where the tip is not measured")


def occluder_problem(r) -> str:
    """Why ``r`` is not an occluder ([x0, y0, x1, y1] or [x0, y0, x1, y1, t_from, t_to]), or ""."""
    if len(r) not in (4, 6):
        return f"{len(r)} numbers instead of 4 or 6"
    if not all(map(math.isfinite, r)):
        return "not all finite"
    if not (r[0] < r[2] and r[1] < r[3]):
        return "not x0 < x1 and y0 < y1"
    if len(r) == 6 and not r[4] < r[5]:
        return "not t_from < t_to"
    return ""


def _occluders(value) -> tuple[tuple[float, ...], ...]:
    """The occluders as 6-tuples (x0, y0, x1, y1, t_from, t_to); a rectangle without times is there always."""
    try:
        rects = [tuple(float(c) for c in r) for r in value]
    except (TypeError, ValueError):
        raise ConfigError("occluders", value, OCCLUDERS_ALLOWED) from None
    for i, r in enumerate(rects):
        why = occluder_problem(r)
        if why:
            raise ConfigError("occluders", value, f"{OCCLUDERS_ALLOWED}; rectangle {i}, {list(r)}, is {why}")
    return tuple(r if len(r) == 6 else r + (-math.inf, math.inf) for r in rects)


def _measurement(r: np.ndarray, t: float) -> Measurement:
    """A :class:`Measurement` of read-only copies of r = [x, ẋ] (4,) taken at ``t``."""
    x = r[:2].copy()
    x.setflags(write=False)
    xd = r[2:].copy()
    xd.setflags(write=False)
    return Measurement(x, xd, t)


class CameraSensor:
    """A sampled, optionally noisy and faulty view of a :class:`PinholeCamera`, as the simulator sees it.

    Parameters
    ----------
    camera : PinholeCamera
        The true camera.
    rate_hz : float
        Frame rate, Hz (> 0). Sample instants are t_k = k / rate_hz, k integer.
    noise_std : float
        Standard deviation (≥ 0) of zero-mean Gaussian noise added to each sampled
        image coordinate, image units. Drawn from ``numpy.random.default_rng(seed)``.
    seed : int
        Seed of the noise generator and (an independent stream) of the dropout schedule;
        :meth:`reset` restarts both.
    velocity : "exact" | "filtered"
        Image velocity reported in the measurement. ``"exact"``: ẋ = Z⁻¹ E(x) Π̄ ṗ
        at the sample instant (spec eq. 4–5), from the true ``p``, ``v``, without
        noise. ``"filtered"``: a first-order low-pass, time constant
        ``velocity_filter_s``, of the backward difference of successive sampled
        (noisy) images, y_k = y_{k−1} + (1 − e^{−Δt/τ}) ((x_k − x_{k−1})/Δt − y_{k−1});
        it restarts from y = 0 (and x_dot = 0 on the first sample) whenever the point
        (re-)enters the view or leaves an occluder; across dropped frames it keeps its
        state (Δt spans the gap).
    velocity_filter_s : float
        τ, seconds (≥ 0; 0 means the raw backward difference).
    latency_s : float
        d ≥ 0, seconds: the image taken at t_k arrives at the first step with t ≥ t_k + d
        (a ring of the waiting frames in the sensor's state); :attr:`Measurement.t` is t_k.
    dropout_p, dropout_burst_s : float
        The long-run fraction of frames lost, in [0, 1), and the longest burst of lost frames
        (s, ≥ 0): see :func:`dropout_schedule`. A lost frame delivers nothing (``None``) until
        the next good one; the schedule runs on the frame index, whatever the tip does.
    occluders : sequence of [x0, y0, x1, y1] or [x0, y0, x1, y1, t_from, t_to]
        Image rectangles (image units, bounds inclusive) where the tip is not measured
        (decided on its true image, as the field of view is); with times (s), only for the
        images taken at t_from ≤ t < t_to (a person walking past; the whole sensor for
        one frame is one lost frame at a chosen time).

    :meth:`sample` is called at every simulation step. It takes a new image only
    when t has reached the next sample instant (up to 1e-6 of a period of round-off),
    otherwise it returns the held last result: the *same* :class:`Measurement`
    object, or ``None`` if the last frame that arrived saw nothing. The first call after
    construction or :meth:`reset` always samples. Visibility (Z > 0, x on the sensor,
    not occluded) is decided on the true projection; the noise is added afterwards.
    :attr:`why` says why there is no measurement (WHY_*), :meth:`age` how old the held one is.
    With every fault option at its default the samples are those of a sensor without them,
    bit for bit.
    """

    def __init__(
        self,
        camera: PinholeCamera,
        rate_hz: float = 1000.0,
        noise_std: float = 0.0,
        seed: int = 0,
        velocity: str = "exact",
        velocity_filter_s: float = 0.01,
        latency_s: float = 0.0,
        dropout_p: float = 0.0,
        dropout_burst_s: float = 0.0,
        occluders=(),
    ):
        if not isinstance(camera, PinholeCamera):
            raise ConfigError("camera", camera, "a rfc.camera.PinholeCamera")
        self.camera = camera
        self.rate_hz = _positive("rate_hz", rate_hz, "frames per second, Hz")
        std_allowed = "a finite number >= 0 (image units)"
        self.noise_std = _finite_float("noise_std", noise_std, std_allowed)
        if self.noise_std < 0.0:
            raise ConfigError("noise_std", noise_std, std_allowed)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ConfigError("seed", seed, "a non-negative integer")
        self.seed = int(seed)
        if velocity not in _VELOCITY_MODES:
            raise ConfigError("velocity", velocity, "one of " + ", ".join(map(repr, _VELOCITY_MODES)))
        self.velocity = velocity
        tau_allowed = "a finite number >= 0 (seconds)"
        self.velocity_filter_s = _finite_float("velocity_filter_s", velocity_filter_s, tau_allowed)
        if self.velocity_filter_s < 0.0:
            raise ConfigError("velocity_filter_s", velocity_filter_s, tau_allowed)
        lat_allowed = "a finite number >= 0 (s: the image of t arrives at t + latency_s)"
        self.latency_s = _finite_float("latency_s", latency_s, lat_allowed)
        if self.latency_s < 0.0:
            raise ConfigError("latency_s", latency_s, lat_allowed)
        check_latency(self.latency_s, self.rate_hz)
        self.dropout_burst_frames, _, self._drop_a = dropout_schedule(dropout_p, dropout_burst_s, self.rate_hz)
        self.dropout_p, self.dropout_burst_s = float(dropout_p), float(dropout_burst_s)
        self.occluders = _occluders(occluders)
        self._exact = velocity == "exact"
        self._Pf = camera._Pf
        self._sensor = camera.sensor
        # the latency ring holds every frame taken in the last latency_s: at most ⌊d·rate⌋ + 2 of them
        # (instants 1/rate apart up to 1e-6 of round-off); the dropout block follows it in st
        ring = int(math.floor(self.latency_s * self.rate_hz * (1.0 + 1e-5))) + 3 if self.latency_s > 0.0 else 0
        ring_off = _ST_SIZE
        drop_off = ring_off + _RING_WIDTH * ring
        pairs = _DROP_BLOCK if self._drop_a > 0.0 else 0
        self._st_size = drop_off + 2 * pairs
        # the constants of sample_step: Π row-major, the sensor bounds, exact, noise_std, filter τ, rate,
        # then latency, dropout on, the ring's capacity and offset, the dropout block's offset and size,
        # the occluders (their number, then x0, y0, x1, y1, t_from, t_to each)
        self._C = np.array(camera._Pf + tuple(camera.sensor) + (float(self._exact), self.noise_std,
                                                                self.velocity_filter_s, self.rate_hz)
                           + (self.latency_s, float(pairs > 0), float(ring), float(ring_off), float(drop_off),
                              float(pairs), float(len(self.occluders)))
                           + tuple(c for r in self.occluders for c in r))
        self._drop_off, self._drop_pairs = drop_off, pairs
        self._out = np.empty(4)
        self._no_v = np.zeros(3)
        self._st = np.zeros(self._st_size)
        self.reset()

    @property
    def faulty(self) -> bool:
        """True when a fault option (latency, dropout, occluders) is on."""
        return self.latency_s > 0.0 or self._drop_a > 0.0 or bool(self.occluders)

    def reset(self) -> None:
        """Forget every sample and restart the noise stream and the dropout schedule from ``seed``
        (the state array of :meth:`kernel_arrays` is the same object before and after)."""
        self._rng = np.random.default_rng(self.seed)
        self._noise = np.zeros(0)  # a block of standard normals, consumed in pairs (index in _st)
        self._drop_rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(_DROP_STREAM,)))
        # has_prev, (t, u, v) of the last sample in view, the filter state (u̇, v̇), the noise index,
        # the next sample instant (in periods), whether the held sample sees the tip, its time, why not,
        # the dropout schedule, the latency ring; then the ring and the dropout block
        st = self._st
        st[:] = 0.0
        st[_ST_NEXT] = -math.inf
        st[_ST_WHY] = WHY_WAITING
        st[_ST_DROP_I] = self._drop_pairs  # the first frame draws the first block
        self._held: Measurement | None = None  # the Measurement of the held sample, once made
        self._buf = self._out  # the array the held sample was written into

    def kernel_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(C, st)``: the constants and the state of :func:`sample_step`, for a caller that runs the
        kernel itself (the fused loop, :func:`rfc.simulation._sense_and_pre`). Both stay the same
        arrays across :meth:`reset`. Pass :attr:`noise_block` as ``noise`` at each call (a new block
        is drawn now and then), hand the codes ≥ SAMPLE_NO_V to :meth:`after_sample`, and call
        :meth:`delivered` with ``out`` after a SAMPLE_NEW."""
        return self._C, self._st

    @property
    def noise_block(self) -> np.ndarray:
        """The block of standard normals :func:`sample_step` draws the noise from (see :meth:`kernel_arrays`)."""
        return self._noise

    def delivered(self, out: np.ndarray) -> None:
        """Tell the sensor that the held sample was written into ``out`` (after a SAMPLE_NEW of the
        caller's own :func:`sample_step` call), so that :attr:`last` reads it from there."""
        self._buf = out

    @property
    def why(self) -> int:
        """Why there is no measurement now: WHY_SEEN (0, there is one), WHY_OUT_OF_VIEW (1),
        WHY_DROPPED (2), WHY_OCCLUDED (3), WHY_WAITING (4: no frame has arrived yet, latency)."""
        return int(self._st[_ST_WHY])

    @property
    def taken(self) -> float:
        """The time (s) the last frame that arrived was taken (0.0 before the first one)."""
        return float(self._st[_ST_TAKEN])

    def age(self, t: float) -> float:
        """How old the held measurement is at time ``t`` (s): t − its image time; NaN when there is none."""
        return float(t - self._st[_ST_TAKEN]) if self._st[_ST_SEEN] != 0.0 else math.nan

    @property
    def last(self) -> Measurement | None:
        """The measurement currently held (what :meth:`sample` returns between instants)."""
        st = self._st
        if st[_ST_SEEN] == 0.0:
            return None
        h = self._held
        if h is None or h.t != st[_ST_TAKEN]:  # sampled by sample_into: make the Measurement once
            h = self._held = _measurement(self._buf, float(st[_ST_TAKEN]))
        return h

    def sample(self, t: float, p, v=None) -> Measurement | None:
        """The camera's output at simulation time ``t`` (s) for the true tip ``p``.

        ``p``: (3,) true world position, metres; ``v``: (3,) its velocity, m/s (needed
        for ``velocity="exact"``, ignored otherwise). Returns a new
        :class:`Measurement` when a frame that sees the point arrives (at a sample instant, or
        ``latency_s`` after one), ``None`` where there is none (Z ≤ 0, x off the sensor or in an
        occluder, a dropped frame, nothing arrived yet: :attr:`why`), and the held previous result
        in between.
        """
        if type(p) is not np.ndarray or p.dtype != np.float64:
            p = np.asarray(p, dtype=float)
        have_v = v is not None
        if not have_v:
            v = self._no_v
        elif type(v) is not np.ndarray or v.dtype != np.float64:
            v = np.asarray(v, dtype=float)
        code = self._sample(t, p, v, have_v, self._out)
        if code == SAMPLE_NEW:
            self._held = _measurement(self._out, float(self._st[_ST_TAKEN]))
            return self._held
        return self.last if code == SAMPLE_HELD else None

    def sample_into(self, t: float, p, v, out: np.ndarray) -> int:
        """:meth:`sample` without a :class:`Measurement`: 2 when a frame that sees the tip arrives at
        this step (a new measurement), 1 when the held one of an earlier step sees it, 0 when there is
        no measurement.

        ``p``, ``v``: float64 arrays (3,) (:meth:`sample` converts other sequences). When a frame that
        sees the tip arrives, writes [x, ẋ] into ``out`` (4,); otherwise leaves ``out``
        as it was (the simulation passes the same array every step, so it holds the last sample;
        leave it unchanged in between). The same stream of samples, noise and filter states as
        :meth:`sample` (one kernel, :func:`sample_step`); :attr:`last` makes the
        :class:`Measurement` when asked.
        """
        return self._sample(t, p, v, True, out)

    def _sample(self, t: float, p, v, have_v: bool, out: np.ndarray) -> int:
        code = sample_step(self._C, self._st, t, p, v, have_v, self._noise, out)
        if code >= SAMPLE_NO_V:
            code = self.after_sample(code, t, p, v, have_v, out)
        if code == SAMPLE_NEW:
            self._buf = out
        return code

    def after_sample(self, code: int, t: float, p, v, have_v: bool, out: np.ndarray) -> int:
        """What :func:`sample_step` leaves to Python: draws the next noise block (SAMPLE_REFILL) or
        dropout block (SAMPLE_REFILL_DROPS) and samples again, raises for a missing tip velocity
        (SAMPLE_NO_V) or a full latency ring (SAMPLE_OVERFLOW); returns the code of the sample.
        (For callers of :func:`sample_step` that then call :meth:`delivered` with ``out`` at
        SAMPLE_NEW, as :meth:`sample_into` does.)"""
        while code in (SAMPLE_REFILL, SAMPLE_REFILL_DROPS):
            if code == SAMPLE_REFILL:
                self._noise = self._rng.standard_normal(_NOISE_BLOCK)  # the same stream, drawn a block at a time
                self._st[_ST_NOISE_I] = 0.0
            else:
                n_max, off, pairs = self.dropout_burst_frames, self._drop_off, self._drop_pairs
                block = self._st[off:off + 2 * pairs].reshape(pairs, 2)
                block[:, 0] = self._drop_rng.geometric(self._drop_a, pairs)  # G >= 1 good frames
                block[:, 1] = self._drop_rng.integers(1, n_max + 1, pairs)  # then L lost frames
                self._st[_ST_DROP_I] = 0.0
            code = sample_step(self._C, self._st, t, p, v, have_v, self._noise, out)
        if code == SAMPLE_NO_V:
            raise ConfigError("v", None, "the tip velocity (3,) in m/s when velocity='exact'")
        if code == SAMPLE_OVERFLOW:
            raise RuntimeError(f"CameraSensor: the latency ring ({int(self._C[_C_RING_CAP])} frames) is full at "
                               f"t = {t} s (latency_s = {self.latency_s}, rate_hz = {self.rate_hz}): a bug")
        return code
