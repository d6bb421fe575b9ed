"""Desired image trajectories x_d(t) = x_c + w x_v(t) (eq. 23), as objects (issue #15, item 2).

**The trajectory protocol.** Any object with

* ``centre``: x_c, 2 numbers (image units: V for the PSD camera);
* ``x_v(s)``: the time-varying part at time s (s), 2 numbers;
* optionally ``dx_v(s)`` (its derivative, image units/s) and ``ddx_v(s)`` (the second);
* ``period`` (s, > 0: periodic, it wraps) or ``duration`` (s, >= 0: finite, it holds its end point
  x_v(duration) afterwards); neither: finite over the whole run;

is a trajectory; so is a plain callable ``x_v(s) -> (2,)`` (its centre is then ``trajectory.centre``
of the config). The config's kinds (``[trajectory] kind``) are the classes below:
:class:`SetpointTrajectory`, :class:`CircleTrajectory`, :class:`LemniscateTrajectory`,
:class:`LissajousTrajectory`, :class:`WaypointTrajectory` and :class:`TableTrajectory`.

**One kernel path.** :func:`compile_trajectory` turns any of them, at build time, into a
:class:`CompiledTrajectory`: a table of quintic Hermite segments on a uniform grid of the
trajectory's period (it wraps) or duration (it holds its end), matching x_v, ẋ_v and ẍ_v at every
node (so the table is C²). Node derivatives are the object's own when it gives them, else those of
a C² cubic spline through the node values. :func:`table_eval` (numba) evaluates it for the
controller's kernel; the fit error (max over a dense check grid between the nodes, of x_v and of
ẋ_v) is reported in ``rfc check`` and the summary. Anything the kernel cannot use (a value that is
not finite, a wrong shape, a callable that raises, a period that is not a finite number > 0) is
refused with a :class:`rfc.errors.ConfigError` naming it; nothing is silently replaced.

**The last period** (the outcome "tracked", the summary's RMS over the last period): a periodic
trajectory's period; for a finite one its duration D, at least :data:`MIN_WINDOW_S` (a set-point:
:data:`MIN_WINDOW_S`); for one with neither a period nor a duration (open-ended, e.g. a plain
callable) :data:`MIN_WINDOW_S`. :attr:`CompiledTrajectory.period` is that window: the RMS is over
the last window of the run, once w has reached 1 before it.

Units: image units, seconds.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from .errors import ConfigError

#: the kinds of ``[trajectory] kind``
KINDS = ("setpoint", "circle", "lemniscate", "lissajous", "waypoints", "table")

#: the shortest "last period" (s) of a trajectory that is not periodic (a set-point's, a short path's)
MIN_WINDOW_S = 5.0

#: the table's largest segment (s) and its fewest / most segments
SEGMENT_S = 0.02
MIN_SEGMENTS, MAX_SEGMENTS = 16, 200_000

#: floats per segment of the table: 6 coefficients (in u = (s − s_k)/h ∈ [0, 1]) of each image coordinate
SEG_FLOATS = 12

#: the header of a table in the controller's P: span, number of segments, segment length, periodic flag
HEADER = 4


def _key(name: str) -> str:
    return f"trajectory.{name}"


def _finite_vec(v, n, key, what):
    a = np.asarray(v, float).reshape(-1) if _is_numeric(v) else None
    if a is None or a.size != n or not np.all(np.isfinite(a)):
        raise ConfigError(key, v, f"{n} finite numbers ({what})")
    return a


def _is_numeric(v) -> bool:
    try:
        np.asarray(v, float)
        return True
    except (TypeError, ValueError):
        return False


def _positive(v, key, what):
    if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
        raise ConfigError(key, v, f"a finite number > 0 ({what})")
    return float(v)


class _Analytic:
    """Shared: vectorised x_v, dx_v, ddx_v give :meth:`evaluate` and :meth:`sample`."""

    def evaluate(self, t: float, out: np.ndarray) -> None:
        """Write [x_v,h, x_v,v, ẋ_v,h, ẋ_v,v] at time t (s) into ``out`` (4,)."""
        out[0:2] = self.x_v(t)
        out[2:4] = self.dx_v(t)

    def sample(self, t, w=1.0) -> np.ndarray:
        """x_d at times t (s) for weights w: (len(t), 2)."""
        t = np.asarray(t, float)
        w = np.broadcast_to(np.asarray(w, float), t.shape)
        xv = np.asarray(self.x_v(t), float).reshape(2, -1).T.reshape(t.shape + (2,))
        return np.asarray(self.centre) + w[..., None] * xv


def _check_rate(omega, phase) -> None:
    """``trajectory.omega`` finite and non-zero (rad/s), ``trajectory.phase`` finite (rad), else ConfigError."""
    if not (math.isfinite(omega) and omega != 0):
        raise ConfigError("trajectory.omega", omega, "a finite non-zero number (rad/s)")
    if not math.isfinite(phase):
        raise ConfigError("trajectory.phase", phase, "a finite number (rad)")


def _angular_period(omega: float) -> float:
    """2π/|ω| (s): the period of the kinds that run at ``trajectory.omega``."""
    return 2.0 * math.pi / abs(omega)


def _centre(c, key="trajectory.centre"):
    a = _finite_vec(c, 2, key, "x_c, image units")
    return (float(a[0]), float(a[1]))


@dataclass(frozen=True)
class SetpointTrajectory(_Analytic):
    """x_v ≡ 0: the tip is held at x_c (``kind = "setpoint"``); finite, of duration 0."""

    centre: tuple[float, float]
    kind = "setpoint"
    period = None
    duration = 0.0
    size_key = "trajectory.centre"

    def __post_init__(self):
        object.__setattr__(self, "centre", _centre(self.centre))

    def x_v(self, s):
        s = np.asarray(s, float)
        return np.zeros((2,) + s.shape)

    dx_v = ddx_v = x_v


@dataclass(frozen=True)
class CircleTrajectory(_Analytic):
    """x_v(t) = radius · (cos(ω t + φ₀), sin(ω t + φ₀)) about ``centre`` = x_c (``kind = "circle"``).

    The paper's experiment: centre (3.12, 1.57) V, radius 0.7 V, ω = 0.4 rad/s. Period 2π/|ω|.
    """

    centre: tuple[float, float]
    radius: float
    omega: float
    phase: float = 0.0
    kind = "circle"
    duration = None
    size_key = "trajectory.radius"

    def __post_init__(self):
        object.__setattr__(self, "centre", _centre(self.centre))
        if not (math.isfinite(self.radius) and self.radius >= 0):
            raise ConfigError("trajectory.radius", self.radius, "a finite number >= 0 (image units; 0: a set-point)")
        _check_rate(self.omega, self.phase)

    @property
    def period(self) -> float:
        """Period of the circle (s)."""
        return _angular_period(self.omega)

    @property
    def extent(self) -> float:
        """max |x_v| (image units): the radius."""
        return float(self.radius)

    @property
    def peak_speed(self) -> float:
        """max |ẋ_v| (image units/s): r |ω|."""
        return float(self.radius) * abs(float(self.omega))

    def x_v(self, s):
        a = self.omega * np.asarray(s, float) + self.phase
        return self.radius * np.array([np.cos(a), np.sin(a)])

    def dx_v(self, s):
        a = self.omega * np.asarray(s, float) + self.phase
        return self.radius * self.omega * np.array([-np.sin(a), np.cos(a)])

    def ddx_v(self, s):
        return -self.omega ** 2 * self.x_v(s)


@dataclass(frozen=True)
class LemniscateTrajectory(_Analytic):
    """Bernoulli's lemniscate (a figure eight) about x_c (``kind = "lemniscate"``):
    x_v = radius · (cos a, sin a cos a) / (1 + sin² a), a = ω t + φ₀; half-width ``radius``,
    period 2π/|ω|. It passes through x_c at a = π/2 and 3π/2."""

    centre: tuple[float, float]
    radius: float
    omega: float
    phase: float = 0.0
    kind = "lemniscate"
    duration = None
    size_key = "trajectory.radius"

    def __post_init__(self):
        CircleTrajectory.__post_init__(self)

    @property
    def period(self) -> float:
        return _angular_period(self.omega)

    def x_v(self, s):
        a = self.omega * np.asarray(s, float) + self.phase
        c, sn = np.cos(a), np.sin(a)
        d = 1.0 + sn * sn
        return self.radius * np.array([c / d, sn * c / d])

    def dx_v(self, s):
        a = self.omega * np.asarray(s, float) + self.phase
        c, sn = np.cos(a), np.sin(a)
        d = 1.0 + sn * sn
        dd = 2.0 * sn * c
        fx = (-sn * d - c * dd) / d ** 2
        fy = ((c * c - sn * sn) * d - sn * c * dd) / d ** 2
        return self.radius * self.omega * np.array([fx, fy])

    ddx_v = None  # from the spline of the table's nodes (the object need not give it)


@dataclass(frozen=True)
class LissajousTrajectory(_Analytic):
    """x_v = (A_h sin(n_h ω t + φ₀), A_v sin(n_v ω t)) about x_c (``kind = "lissajous"``):
    ``amplitude`` = [A_h, A_v], ``frequencies`` = [n_h, n_v] (positive integers), period 2π/|ω|."""

    centre: tuple[float, float]
    amplitude: tuple[float, float]
    frequencies: tuple[int, int]
    omega: float
    phase: float = 0.0
    kind = "lissajous"
    duration = None
    size_key = "trajectory.amplitude"

    def __post_init__(self):
        object.__setattr__(self, "centre", _centre(self.centre))
        a = _finite_vec(self.amplitude, 2, "trajectory.amplitude", "image units, each >= 0")
        if np.any(a < 0):
            raise ConfigError("trajectory.amplitude", list(self.amplitude), "2 finite numbers >= 0 (image units)")
        object.__setattr__(self, "amplitude", (float(a[0]), float(a[1])))
        f = list(self.frequencies) if _is_numeric(self.frequencies) else None
        if (f is None or len(f) != 2 or not all(math.isfinite(x) and float(x) == int(x) and 1 <= x <= 1000 for x in f)):
            raise ConfigError("trajectory.frequencies", self.frequencies,
                              "2 integers in [1, 1000] (the multiples of omega of the two coordinates)")
        object.__setattr__(self, "frequencies", (int(f[0]), int(f[1])))
        _check_rate(self.omega, self.phase)

    @property
    def period(self) -> float:
        return _angular_period(self.omega)

    def x_v(self, s):
        s = np.asarray(s, float)
        (A, B), (m, n) = self.amplitude, self.frequencies
        return np.array([A * np.sin(m * self.omega * s + self.phase), B * np.sin(n * self.omega * s)])

    def dx_v(self, s):
        s = np.asarray(s, float)
        (A, B), (m, n) = self.amplitude, self.frequencies
        w = self.omega
        return np.array([A * m * w * np.cos(m * w * s + self.phase), B * n * w * np.cos(n * w * s)])

    def ddx_v(self, s):
        s = np.asarray(s, float)
        (A, B), (m, n) = self.amplitude, self.frequencies
        w = self.omega
        return np.array([-A * (m * w) ** 2 * np.sin(m * w * s + self.phase), -B * (n * w) ** 2 * np.sin(n * w * s)])


def hermite5(p0, v0, a0, p1, v1, a1, h):
    """The coefficients c_0..c_5 (in u ∈ [0, 1]) of the quintic with the given value, derivative and
    second derivative (per second) at both ends of a segment of length h: (6, ...)."""
    d = p1 - p0
    return np.array([p0, h * v0, 0.5 * h * h * a0,
                     10.0 * d - h * (6.0 * v0 + 4.0 * v1) - h * h * (1.5 * a0 - 0.5 * a1),
                     -15.0 * d + h * (8.0 * v0 + 7.0 * v1) + h * h * (1.5 * a0 - a1),
                     6.0 * d - 3.0 * h * (v0 + v1) + h * h * (-0.5 * a0 + 0.5 * a1)])


def _poly_eval(c, u, h):
    """Value, first and second derivative (per second) of the quintics c (6, ...) at u."""
    p = ((((c[5] * u + c[4]) * u + c[3]) * u + c[2]) * u + c[1]) * u + c[0]
    dp = (((5 * c[5] * u + 4 * c[4]) * u + 3 * c[3]) * u + 2 * c[2]) * u + c[1]
    ddp = ((20 * c[5] * u + 12 * c[4]) * u + 6 * c[3]) * u + 2 * c[2]
    return p, dp / h, ddp / (h * h)


class WaypointTrajectory(_Analytic):
    """Image points with times (``kind = "waypoints"``): a C² piecewise quintic through
    ``points`` (absolute image points, (m, 2)) at ``times`` (s, strictly increasing from 0), at rest
    at both ends (zero velocity and acceleration); the inner nodes' velocity and acceleration are a
    C² cubic spline's through the points with zero end velocity. Finite: duration = times[-1], the
    last point held after it. x_c = ``centre``, default the first point (so x_v(0) = 0)."""

    kind = "waypoints"
    period = None
    size_key = "trajectory.points"

    def __init__(self, points, times, centre=None):
        from scipy.interpolate import CubicSpline

        try:
            P = np.asarray(points, float)
        except (TypeError, ValueError):
            P = None
        if P is None or P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 2 or not np.all(np.isfinite(P)):
            raise ConfigError("trajectory.points", points, "a list of at least 2 image points [x_h, x_v] "
                              "(finite, image units)")
        try:
            T = np.asarray(times, float).reshape(-1)
        except (TypeError, ValueError):
            T = None
        if T is None or T.size != P.shape[0] or not np.all(np.isfinite(T)) or T[0] != 0.0 or np.any(np.diff(T) <= 0):
            raise ConfigError("trajectory.times", times, f"{P.shape[0]} finite times (s), one per point, the first 0, "
                              "strictly increasing")
        self.centre = _centre(P[0] if centre is None else centre)
        self.points, self.times = P, T
        self.duration = float(T[-1])
        sp = CubicSpline(T, P, bc_type="clamped")
        V, A = sp(T, 1), sp(T, 2)
        V[0] = V[-1] = 0.0
        A[0] = A[-1] = 0.0
        h = np.diff(T)
        self._c = hermite5(P[:-1], V[:-1], A[:-1], P[1:], V[1:], A[1:], h[:, None])  # (6, m-1, 2)
        self._h = h

    def _eval(self, s):
        s = np.clip(np.asarray(s, float), 0.0, self.duration)
        k = np.clip(np.searchsorted(self.times, s, side="right") - 1, 0, len(self._h) - 1)
        h = self._h[k]
        u = (s - self.times[k]) / h
        c = self._c[:, k]  # (6, ..., 2)
        p, dp, ddp = _poly_eval(c, u[..., None], h[..., None])
        off = np.asarray(self.centre)
        return np.moveaxis(p - off, -1, 0), np.moveaxis(dp, -1, 0), np.moveaxis(ddp, -1, 0)

    def x_v(self, s):
        return self._eval(s)[0]

    def dx_v(self, s):
        s = np.asarray(s, float)
        inside = (s >= 0.0) & (s <= self.duration)
        return self._eval(s)[1] * inside

    def ddx_v(self, s):
        s = np.asarray(s, float)
        inside = (s >= 0.0) & (s <= self.duration)
        return self._eval(s)[2] * inside


class TableTrajectory(_Analytic):
    """A CSV of t, x_h, x_v (``kind = "table"``; absolute image points, t strictly increasing from
    0), interpolated by a C² cubic spline: ``periodic = true`` wraps it (the last row must repeat the
    first; period = the last t), else it is clamped (zero velocity at both ends) and holds the last
    row after it. x_c = ``centre``, default the first row."""

    kind = "table"
    size_key = "trajectory.file"

    def __init__(self, t, xy, centre=None, periodic: bool = False, source: str = ""):
        from scipy.interpolate import CubicSpline

        key = "trajectory.file"
        where = source or "the table"
        t = np.asarray(t, float).reshape(-1)
        xy = np.asarray(xy, float)
        if t.size < 2 or xy.shape != (t.size, 2) or not (np.all(np.isfinite(t)) and np.all(np.isfinite(xy))):
            raise ConfigError(key, where, "a table of at least 2 rows of 3 finite numbers t, x_h, x_v")
        if t[0] != 0.0 or np.any(np.diff(t) <= 0):
            raise ConfigError(key, where, "times t (first column) starting at 0 and strictly increasing")
        if periodic and not np.allclose(xy[0], xy[-1], rtol=0, atol=1e-9 * max(1.0, np.abs(xy).max())):
            raise ConfigError("trajectory.periodic", True, f"false, or a table whose last row repeats the first "
                              f"({xy[-1].tolist()} != {xy[0].tolist()} in {where})")
        self.source = source
        self.centre = _centre(xy[0] if centre is None else centre)
        self.t, self.xy = t, xy
        self.periodic = bool(periodic)
        if periodic:
            xy = xy.copy()
            xy[-1] = xy[0]
            self.period, self.duration = float(t[-1]), None
        else:
            self.period, self.duration = None, float(t[-1])
        self._sp = CubicSpline(t, xy, bc_type="periodic" if periodic else "clamped")

    @classmethod
    def from_csv(cls, path, centre=None, periodic: bool = False):
        """Read ``t, x_h, x_v`` rows (a header row of names is skipped; ``#`` starts a comment)."""
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ConfigError("trajectory.file", str(path), f"a readable CSV file of t, x_h, x_v ({exc.strerror})") from None
        rows = []
        for i, row in enumerate(csv.reader(line for line in text.splitlines()
                                           if line.strip() and not line.lstrip().startswith("#"))):
            try:
                vals = [float(x) for x in row]
            except ValueError:
                if i == 0 and not rows:
                    continue  # a header
                raise ConfigError("trajectory.file", str(path), f"rows of 3 numbers t, x_h, x_v (row {i + 1}: {row})") from None
            if len(vals) != 3:
                raise ConfigError("trajectory.file", str(path), f"rows of 3 numbers t, x_h, x_v (row {i + 1}: {row})")
            rows.append(vals)
        a = np.array(rows, float).reshape(-1, 3)
        return cls(a[:, 0], a[:, 1:], centre, periodic, str(path))

    def _s(self, s):
        s = np.asarray(s, float)
        return np.mod(s, self.period) if self.periodic else np.clip(s, 0.0, self.duration)

    def x_v(self, s):
        return np.moveaxis(self._sp(self._s(s)) - np.asarray(self.centre), -1, 0)

    def dx_v(self, s):
        s = np.asarray(s, float)
        d = np.moveaxis(self._sp(self._s(s), 1), -1, 0)
        return d if self.periodic else d * ((s >= 0.0) & (s <= self.duration))

    def ddx_v(self, s):
        s = np.asarray(s, float)
        d = np.moveaxis(self._sp(self._s(s), 2), -1, 0)
        return d if self.periodic else d * ((s >= 0.0) & (s <= self.duration))


# ---------------------------------------------------------------------------- from the config
def from_config(tr: dict, source: str = ""):
    """The trajectory object of a validated ``[trajectory]`` table; ``source`` is the config file
    (a table's ``file`` is taken relative to its folder). Keys that the kind does not use, or
    missing ones it needs, are :class:`ConfigError` naming them."""
    check_keys(tr)
    kind = tr.get("kind", "circle")
    g = lambda k, d=None: d if tr.get(k) is None else tr[k]  # noqa: E731
    if kind == "setpoint":
        return SetpointTrajectory(tuple(tr["centre"]))
    if kind == "circle":
        return CircleTrajectory(tuple(tr["centre"]), tr["radius"], tr["omega"], g("phase", 0.0))
    if kind == "lemniscate":
        return LemniscateTrajectory(tuple(tr["centre"]), tr["radius"], tr["omega"], g("phase", 0.0))
    if kind == "lissajous":
        return LissajousTrajectory(tuple(tr["centre"]), tuple(tr["amplitude"]), tuple(tr["frequencies"]), tr["omega"],
                                   g("phase", 0.0))
    if kind == "waypoints":
        return WaypointTrajectory(tr["points"], tr["times"], g("centre"))
    p = Path(tr["file"]).expanduser()
    if not p.is_absolute() and source:
        p = Path(source).parent / p
    return TableTrajectory.from_csv(p, g("centre"), bool(g("periodic", False)))


#: the keys of each kind (the schema's [trajectory] holds their union; rfc.config)
KIND_KEYS = {
    "setpoint": {"required": ["centre"], "optional": []},
    "circle": {"required": ["centre", "radius", "omega"], "optional": ["phase"]},
    "lemniscate": {"required": ["centre", "radius", "omega"], "optional": ["phase"]},
    "lissajous": {"required": ["centre", "amplitude", "frequencies", "omega"], "optional": ["phase"]},
    "waypoints": {"required": ["points", "times"], "optional": ["centre"]},
    "table": {"required": ["file"], "optional": ["centre", "periodic"]},
}

KEY_DOCS = {
    "centre": "x_c, 2 image coordinates",
    "radius": "image units >= 0",
    "omega": "rad/s, non-zero",
    "phase": "rad",
    "amplitude": "[A_h, A_v], image units >= 0",
    "frequencies": "[n_h, n_v], positive integers",
    "points": "a list of image points [x_h, x_v]",
    "times": "s, one per point, from 0, increasing",
    "file": "a CSV of t, x_h, x_v beside the config",
    "periodic": "true or false",
}


# ---------------------------------------------------------------------------- the compiled table
def _call(f, s, what):
    """f(s) as a (2,) float array, or ConfigError naming the trajectory and what went wrong."""
    try:
        v = f(s)
    except Exception as exc:  # noqa: BLE001 - a user's callable: named, never swallowed
        raise ConfigError("trajectory", _name(f), f"a trajectory whose {what}(s) returns 2 finite numbers; "
                          f"{what}({s:.6g}) raised {type(exc).__name__}: {exc}") from exc
    try:
        a = np.asarray(v, float)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape not in ((2,), (2, 1), (1, 2)):
        raise ConfigError("trajectory", _name(f), f"a trajectory whose {what}(s) returns 2 numbers; "
                          f"{what}({s:.6g}) returned {v!r}")
    a = a.reshape(2)
    if not np.all(np.isfinite(a)):
        raise ConfigError("trajectory", _name(f), f"a trajectory whose {what}(s) returns finite numbers; "
                          f"{what}({s:.6g}) returned {a.tolist()}")
    return a


def _name(obj) -> str:
    return getattr(obj, "__qualname__", None) or type(obj).__name__


def _sample(f, s, what, builtin):
    """f at every s: (len(s), 2). Built-in (vectorised) kinds at once, anything else one call each."""
    if builtin:
        a = np.asarray(f(s), float)
        return a.reshape(2, -1).T
    return np.array([_call(f, float(x), what) for x in s]).reshape(-1, 2)


@dataclass
class CompiledTrajectory:
    """A trajectory as the kernel sees it: the table (:func:`table_eval`) and what the design, the
    pre-flight and the summary need (image units, s).

    ``period`` is the window of "the last period" (module docstring); ``periodic`` says whether the
    table wraps; ``span`` is the table's length in time (its period, or its duration: after it, the
    end point is held)."""

    source: object
    kind: str
    centre: tuple[float, float]
    periodic: bool
    span: float
    duration: float | None
    table: np.ndarray  # HEADER + n * SEG_FLOATS floats
    fit_error: float  # max |x_v(table) − x_v(object)| over the dense check grid (image units)
    fit_error_rate: float  # the same of ẋ_v (image units/s); of the spline's if the object gives no dx_v
    extent: float  # max |x_v| (image units)
    extent_hv: tuple[float, float]  # max |x_v,h|, max |x_v,v|
    peak_speed: float  # max |ẋ_v| (image units/s)
    size_key: str = "trajectory"
    open_ended: bool = False  # neither a period nor a duration: the table spans the run

    @property
    def period(self) -> float:
        """The window of "the last period" (s): the period, or max(duration, MIN_WINDOW_S)."""
        if self.periodic:
            return self.span
        if self.open_ended:
            return MIN_WINDOW_S
        return max(self.duration or 0.0, MIN_WINDOW_S)

    def __getattr__(self, name):
        """The source object's own attributes (a circle's ``radius``, ``omega``, ...)."""
        if name.startswith("__") or name == "source":
            raise AttributeError(name)
        try:
            return getattr(self.__dict__["source"], name)
        except KeyError:
            raise AttributeError(name) from None

    @property
    def n_segments(self) -> int:
        return int(self.table[1])

    def evaluate(self, t: float, out: np.ndarray) -> None:
        """[x_v, ẋ_v] of the table at time t (s) into ``out`` (4,) — exactly what the kernel uses."""
        table_eval(self.table, 0, float(t), out)

    def x_v(self, s) -> np.ndarray:
        """x_v of the table at s (scalar or array): (2,) or (2, len(s))."""
        s = np.asarray(s, float)
        out = np.empty(4)
        vals = np.empty(s.shape + (2,))
        for i, x in np.ndenumerate(s):
            table_eval(self.table, 0, float(x), out)
            vals[i] = out[:2]
        return np.moveaxis(vals, -1, 0)

    def sample(self, t, w=1.0) -> np.ndarray:
        """x_d = x_c + w x_v(t) of the table at times t (s): (len(t), 2)."""
        t = np.asarray(t, float)
        w = np.broadcast_to(np.asarray(w, float), t.shape)
        return np.asarray(self.centre) + w[..., None] * np.moveaxis(self.x_v(t), 0, -1)

    def summary(self) -> dict:
        return {"kind": self.kind, "periodic": self.periodic, "open_ended": self.open_ended, "span_s": self.span, "duration_s": self.duration,
                "last_period_s": self.period, "segments": self.n_segments, "extent": self.extent,
                "peak_speed": self.peak_speed, "fit_error": self.fit_error, "fit_error_rate": self.fit_error_rate}


def compile_trajectory(obj, run_s: float | None = None, centre=None) -> CompiledTrajectory:
    """Compile any trajectory (module docstring) into the kernel's table.

    Args:
        obj: an object of the trajectory protocol, a plain callable x_v(s), or a
            :class:`CompiledTrajectory` (returned as it is).
        run_s: the run's duration (s): the span of a trajectory with neither a period nor a duration.
        centre: x_c for an object without ``centre`` (the config's ``trajectory.centre``).
    """
    if isinstance(obj, CompiledTrajectory):
        return obj
    # rfc's own kinds are vectorised; a subclass (which may override x_v with scalar code) is called point by point
    builtin = type(obj) in (SetpointTrajectory, CircleTrajectory, LemniscateTrajectory, LissajousTrajectory,
                            WaypointTrajectory, TableTrajectory)
    fx = getattr(obj, "x_v", None)
    if fx is None:
        if not callable(obj):
            raise ConfigError("trajectory", _name(obj), "an object with x_v(s) (and centre, period or duration), "
                              "or a callable x_v(s) -> 2 numbers")
        fx = obj
    elif not callable(fx):
        raise ConfigError("trajectory", _name(obj), "an object whose x_v is a method x_v(s) -> 2 numbers")
    c = getattr(obj, "centre", None)
    if c is None:
        c = centre
    if c is None:
        raise ConfigError("trajectory.centre", None, f"x_c (2 image coordinates) for the trajectory {_name(obj)}, "
                          "which has no centre")
    c = _centre(c, "trajectory.centre")
    period = getattr(obj, "period", None)
    duration = getattr(obj, "duration", None)
    open_ended = period is None and duration is None
    if period is not None:
        if not (isinstance(period, (int, float, np.floating)) and math.isfinite(period) and period > 0):
            raise ConfigError("trajectory.period", period, f"a finite number > 0 (s) for {_name(obj)}, or None")
        periodic, span = True, float(period)
        duration = None
    else:
        if duration is None:
            if run_s is None or not run_s > 0:
                raise ConfigError("trajectory.duration", None, f"a period or a duration (s) of {_name(obj)}, or "
                                  "the run's duration")
            duration = float(run_s)
        if not (isinstance(duration, (int, float, np.floating)) and math.isfinite(duration) and duration >= 0):
            raise ConfigError("trajectory.duration", duration, f"a finite number >= 0 (s) for {_name(obj)}")
        periodic, span = False, float(duration)
    kind = getattr(obj, "kind", None) if builtin else f"python: {_name(obj)}"
    if span == 0.0:  # at rest: one constant segment (a set-point)
        p0 = _sample(fx, np.array([0.0]), "x_v", builtin)[0]
        n, h = 1, 1.0
        coef = np.zeros((1, 2, 6))
        coef[0, :, 0] = p0
        table = np.concatenate([[0.0, 1.0, h, 0.0], coef.reshape(-1)])
        ext = float(np.linalg.norm(p0))
        return CompiledTrajectory(obj, kind, c, False, 0.0, 0.0, table, 0.0, 0.0, ext,
                                  (abs(float(p0[0])), abs(float(p0[1]))), 0.0,
                                  getattr(obj, "size_key", "trajectory"))
    n = int(min(MAX_SEGMENTS, max(MIN_SEGMENTS, math.ceil(span / SEGMENT_S))))
    h = span / n
    s = np.linspace(0.0, span, n + 1)
    X = _sample(fx, s, "x_v", builtin)
    fd = getattr(obj, "dx_v", None) if fx is not obj else None
    fdd = getattr(obj, "ddx_v", None) if fx is not obj else None
    if fd is not None and not callable(fd):
        fd = None
    if fdd is not None and not callable(fdd):
        fdd = None
    from scipy.interpolate import CubicSpline

    if periodic:
        Xs = X.copy()
        gap = np.abs(X[-1] - X[0]).max()
        scale = max(1.0, float(np.abs(X).max()))
        if gap > 1e-6 * scale:
            raise ConfigError("trajectory.period", period, f"the period of {_name(obj)}: x_v(period) = "
                              f"{X[-1].tolist()} differs from x_v(0) = {X[0].tolist()} by {gap:.3g}")
        Xs[-1] = Xs[0]
        sp = CubicSpline(s, Xs, bc_type="periodic")
    else:
        sp = CubicSpline(s, X, bc_type="not-a-knot")
    V = _sample(fd, s, "dx_v", builtin) if fd is not None else sp(s, 1)
    # a user's object must be consistent with itself (its ẋ_v the derivative of its x_v, its ẍ_v of its ẋ_v):
    # else the table is not its path. rfc's own kinds are by construction (tests/test_trajectory_kinds.py
    # checks them against their formulas); a spline check of them refused a legitimate CSV, a rounded
    # square whose third derivative jumps at the corners (the spline through ẋ_v overshoots there)
    if fd is not None and not builtin:
        Vsp = sp(s, 1)
        gap = np.abs(V - Vsp).max(axis=1)
        tol = 0.01 * max(float(np.abs(Vsp).max()), float(np.abs(V).max())) + 1e-9
        if gap.max() > tol:
            k = int(np.argmax(gap))
            raise ConfigError("trajectory", _name(obj), f"a trajectory whose dx_v(s) is the derivative of its x_v(s); "
                              f"at s = {s[k]:.6g} dx_v = {V[k].tolist()}, while x_v changes at {Vsp[k].tolist()} "
                              "(per s)")
    if fdd is not None and builtin:
        A = _sample(fdd, s, "ddx_v", builtin)
    elif fdd is not None:
        A = _sample(fdd, s, "ddx_v", builtin)
        Vs = V.copy()
        if periodic:
            Vs[-1] = Vs[0]
        Asp = CubicSpline(s, Vs, bc_type="periodic" if periodic else "not-a-knot")(s, 1)
        gap = np.abs(A - Asp).max(axis=1)
        tol = 0.01 * max(float(np.abs(Asp).max()), float(np.abs(A).max())) + 1e-9
        if gap.max() > tol:  # the object's ẍ_v must be the derivative of its ẋ_v
            k = int(np.argmax(gap))
            raise ConfigError("trajectory", _name(obj), f"a trajectory whose ddx_v(s) is the derivative of its dx_v(s); "
                              f"at s = {s[k]:.6g} ddx_v = {A[k].tolist()}, while dx_v changes at {Asp[k].tolist()} "
                              "(per s)")
    elif fd is not None:  # the derivative of the object's own ẋ_v: a spline through it
        Vs = V.copy()
        if periodic:
            Vs[-1] = Vs[0]
        A = CubicSpline(s, Vs, bc_type="periodic" if periodic else "not-a-knot")(s, 1)
    else:
        A = sp(s, 2)
    if periodic:
        V[-1], A[-1] = V[0], A[0]
    coef = hermite5(X[:-1], V[:-1], A[:-1], X[1:], V[1:], A[1:], h)  # (6, n, 2)
    coef = np.transpose(coef, (1, 2, 0))  # (n, 2, 6)
    table = np.concatenate([[span, float(n), h, 1.0 if periodic else 0.0], coef.reshape(-1)])
    if not np.all(np.isfinite(table)):
        raise ConfigError("trajectory", _name(obj), "a trajectory whose table is finite (its derivatives overflow)")
    # the fit error on a dense check grid between the nodes (at most ~20000 points)
    per = max(1, min(7, 20000 // n))
    u = (np.arange(per) + 0.5) / per
    sc = (np.arange(n)[:, None] + u[None, :]).reshape(-1) * h
    Xc = _sample(fx, sc, "x_v", builtin)
    Vc = _sample(fd, sc, "dx_v", builtin) if fd is not None else sp(sc, 1)
    out = np.empty(4)
    T = np.empty((sc.size, 4))
    for i, x in enumerate(sc):
        table_eval(table, 0, float(x), out)
        T[i] = out
    fit = float(np.abs(T[:, :2] - Xc).max())
    fit_rate = float(np.abs(T[:, 2:] - Vc).max())
    allX = np.vstack([X, Xc])
    allV = np.vstack([V, T[:, 2:]])
    ext_hv = np.abs(allX).max(axis=0)
    extent = _declared(obj, "extent", float(np.linalg.norm(allX, axis=1).max()))
    peak = _declared(obj, "peak_speed", float(np.linalg.norm(allV, axis=1).max()))
    return CompiledTrajectory(obj, kind, c, periodic, span, None if periodic else span, table, fit, fit_rate,
                              extent, (float(ext_hv[0]), float(ext_hv[1])), peak,
                              getattr(obj, "size_key", "trajectory"), open_ended)


def _declared(obj, name: str, sampled: float) -> float:
    """The object's own exact bound ``name`` (optional: a circle's radius, r|ω|) if it gives one, else the
    sampled one. A declared bound below the sampled maximum (beyond rounding) is refused by name."""
    v = getattr(obj, name, None)
    if v is None or callable(v):
        return sampled
    if not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and v >= 0):
        raise ConfigError(f"trajectory.{name}", v, f"a finite number >= 0 for {_name(obj)}, or None")
    if v < sampled * (1.0 - 1e-9) - 1e-12:
        raise ConfigError(f"trajectory.{name}", v, f"a bound of {_name(obj)} at least its sampled maximum {sampled:.6g}")
    return float(v)


@njit(cache=True)
def table_eval(T, o, s, out):
    """x_v and dx_v/ds at s of the table at T[o:] (:func:`compile_trajectory`) into ``out`` (4,).

    A periodic table wraps s into [0, span); a finite one holds its end points outside [0, span]
    (x_v there, dx_v/ds = 0)."""
    span = T[o]
    n = int(T[o + 1])
    h = T[o + 2]
    rate = 1.0
    if T[o + 3] != 0.0:
        s = s - span * np.floor(s / span)
    elif s <= 0.0:
        s = 0.0
        rate = 0.0
    elif s >= span:
        s = span
        rate = 0.0
    k = int(s / h)
    if k >= n:
        k = n - 1
    if k < 0:
        k = 0
    u = s / h - k
    b = o + HEADER + SEG_FLOATS * k
    for j in range(2):
        c = b + 6 * j
        p = ((((T[c + 5] * u + T[c + 4]) * u + T[c + 3]) * u + T[c + 2]) * u + T[c + 1]) * u + T[c]
        dp = (((5.0 * T[c + 5] * u + 4.0 * T[c + 4]) * u + 3.0 * T[c + 3]) * u + 2.0 * T[c + 2]) * u + T[c + 1]
        out[j] = p
        out[2 + j] = rate * dp / h


def check_keys(tr: dict) -> None:
    """The keys of a ``[trajectory]`` table fit its kind: each key it needs is given, none it does not use
    (ConfigError naming the key, the value and the kind's keys). Called by :func:`rfc.config.validate`."""
    kind = tr.get("kind", "circle")
    if kind not in KINDS:
        raise ConfigError("trajectory.kind", kind, "one of " + ", ".join(map(repr, KINDS)))
    uses = KIND_KEYS[kind]
    keys = uses["required"] + uses["optional"]
    for k, v in tr.items():
        if k != "kind" and v is not None and k not in keys:
            raise ConfigError(_key(k), v, f"a key of kind '{kind}' ({', '.join(keys)}); '{k}' is not used by it")
    for k in uses["required"]:
        if tr.get(k) is None:
            raise ConfigError(_key(k), None, f"a value ({KEY_DOCS[k]}); it is required by kind '{kind}'")
    if kind == "waypoints" and len(tr["points"]) != len(tr["times"]):
        raise ConfigError("trajectory.times", tr["times"], f"one time per point ({len(tr['points'])} points)")


def for_config(cfg: dict, trajectory=None) -> CompiledTrajectory:
    """The compiled trajectory of a validated config: its ``[trajectory]`` table, or ``trajectory``
    (any object of the protocol, a plain callable x_v(s) or a :class:`CompiledTrajectory`) given
    from Python instead (then the config's ``trajectory.centre`` is x_c of an object without one).
    A trajectory with neither a period nor a duration spans the run (``sim.duration``)."""
    run_s = float(cfg["sim"]["duration"])
    if trajectory is None:
        tr, src = cfg["trajectory"], cfg.get("_source", "")
        make = lambda: compile_trajectory(from_config(tr, src), run_s)  # noqa: E731
        if tr.get("kind") == "table":  # read from a file: not cached (its text is not in the key)
            return make()
        from . import cache

        # the same [trajectory] table and run length: the same compiled table (rfc.cache; a copy each call)
        return cache.memo("trajectory", (tr, src, run_s), make)
    return compile_trajectory(trajectory, run_s, centre=cfg["trajectory"].get("centre"))
