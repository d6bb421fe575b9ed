"""Desired image trajectories x_d(t) = x_c + w x_v(t) (eq. 23), as objects (issue #15, item 2).

**The trajectory protocol.** Any object with

* ``centre``: x_c, 2 numbers (image units: V for the PSD camera);
* ``x_v(s)``: the time-varying part at time s (s), 2 numbers;
* optionally ``dx_v(s)`` (its derivative, image units/s) and ``ddx_v(s)`` (the second);
* ``period`` (s, > 0: periodic, it wraps) or ``duration`` (s, >= 0: finite, it holds its end point
  x_v(duration) afterwards); neither: finite over the whole run;

is a trajectory; so is a plain callable ``x_v(s) -> (2,)`` (its centre is then ``trajectory.centre``
of the config). A trajectory of m feature points (issue #18) says so with ``width = 2m``: its
``centre`` and ``x_v(s)`` then hold 2m numbers, point after point ([h₁, v₁, h₂, v₂, …]). The config's kinds (``[trajectory] kind``) are the classes below:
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
KINDS = ("setpoint", "circle", "lemniscate", "lissajous", "waypoints", "table", "pattern", "markers", "points")

#: the shortest "last period" (s) of a trajectory that is not periodic (a set-point's, a short path's)
MIN_WINDOW_S = 5.0

#: the table's largest segment (s) and its fewest / most segments
SEGMENT_S = 0.02
MIN_SEGMENTS, MAX_SEGMENTS = 16, 200_000

#: coefficients per image coordinate of a segment (in u = (s − s_k)/h ∈ [0, 1]): a quintic
COEFS = 6

#: floats per segment of a one-point table (width 2): :data:`COEFS` of each image coordinate;
#: a table of width w (m feature points, w = 2m) has COEFS * w floats per segment
SEG_FLOATS = 12

#: the header of a table in the controller's P: span, number of segments, segment length, periodic
#: flag, width w (the number of image coordinates: 2 per feature point)
HEADER = 5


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
        """Write [x_v, ẋ_v] at time t (s) into ``out`` (2 width: [x_v,h, x_v,v, ẋ_v,h, ẋ_v,v] for one point)."""
        n = getattr(self, "width", 2)
        out[0:n] = np.asarray(self.x_v(t), float).reshape(n)
        out[n:2 * n] = np.asarray(self.dx_v(t), float).reshape(n)

    def sample(self, t, w=1.0) -> np.ndarray:
        """x_d at times t (s) for weights w: (len(t), width) (width 2 for one point)."""
        n = getattr(self, "width", 2)
        t = np.asarray(t, float)
        w = np.broadcast_to(np.asarray(w, float), t.shape)
        xv = np.asarray(self.x_v(t), float).reshape(n, -1).T.reshape(t.shape + (n,))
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


def _centre(c, key="trajectory.centre", w=2):
    a = _finite_vec(c, w, key, "x_c, image units" if w == 2 else f"x_c of {w // 2} feature points, image units")
    return tuple(float(x) for x in a)


def _width(obj) -> int:
    """The image coordinates of a trajectory: ``obj.width`` (2 per feature point; 2 when absent)."""
    w = getattr(obj, "width", 2)
    if not (isinstance(w, (int, np.integer)) and not isinstance(w, bool) and w >= 2 and w % 2 == 0):
        raise ConfigError("trajectory.width", w, f"an even integer >= 2 (2 image coordinates per feature point) "
                          f"for {_name(obj)}")
    return int(w)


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
class PointsTrajectory:
    """A set-point of m feature points (``kind = "points"``, issue #18): x_c = the points [h₁, v₁, h₂, v₂, …]
    (``points``: m image points [x_h, x_v]), x_v ≡ 0; width 2m, finite, of duration 0."""

    points: tuple
    kind = "points"
    period = None
    duration = 0.0
    size_key = "trajectory.points"

    def __post_init__(self):
        pts = np.asarray(self.points, float)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 1 or not np.all(np.isfinite(pts)):
            raise ConfigError("trajectory.points", np.asarray(self.points).tolist(),
                              "a list of m image points [x_h, x_v] (finite, image units)")
        object.__setattr__(self, "points", tuple(tuple(float(x) for x in p) for p in pts))

    @property
    def width(self) -> int:
        return 2 * len(self.points)

    @property
    def centre(self) -> tuple:
        return tuple(x for p in self.points for x in p)

    def x_v(self, s):
        s = np.asarray(s, float)
        return np.zeros((self.width,) + s.shape)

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
                              "strictly increasing" + _order_note(T, "times[{k}] = {b:g} after times[{j}] = {a:g}"))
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


def _order_note(t, fmt: str) -> str:
    """Where ``t`` first fails to increase, for an error message ("" when it does not)."""
    if t is None or t.size < 2:
        return ""
    bad = np.flatnonzero(~(np.diff(t) > 0))
    if not bad.size:
        return ""
    j = int(bad[0])
    return " (" + fmt.format(j=j, k=j + 1, n=j + 2, a=t[j], b=t[j + 1]) + ")"


#: the names a CSV header may give each column of a ``kind = "table"`` file (case and spaces ignored)
CSV_COLUMNS = {"t": ("t", "time", "t_s"), "x_h": ("x_h", "xh", "u"), "x_v": ("x_v", "xv", "v")}


def _csv_header(row: list[str], where: str) -> list[int]:
    """The column order of a CSV header that names t, x_h and x_v (in any order, :data:`CSV_COLUMNS`): the
    indices of t, x_h, x_v. Anything else is refused: a header is never skipped unread."""
    names = [c.strip().lower() for c in row]
    idx = {}
    for col, aliases in CSV_COLUMNS.items():
        hits = [i for i, n in enumerate(names) if n in aliases]
        if len(hits) == 1:
            idx[col] = hits[0]
    if len(names) != 3 or len(idx) != 3:
        raise ConfigError("trajectory.file", where, f"a header row naming the 3 columns t, x_h, x_v (in any order; "
                          f"also {', '.join(a for al in CSV_COLUMNS.values() for a in al[1:])}), or no header "
                          f"(got {row})")
    return [idx["t"], idx["x_h"], idx["x_v"]]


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
            raise ConfigError(key, where, "times t (first column) starting at 0 and strictly increasing"
                              + _order_note(t, "data row {n}: t = {b:g} after t = {a:g}"))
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
        """Read ``t, x_h, x_v`` rows (``#`` starts a comment). A first row of names is read as the columns'
        names (:data:`CSV_COLUMNS`, in any order: ``t,x_v,x_h`` swaps them back); a header that does not name
        all three is refused."""
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ConfigError("trajectory.file", str(path), f"a readable CSV file of t, x_h, x_v ({exc.strerror})") from None
        rows, order = [], [0, 1, 2]
        for i, row in enumerate(csv.reader(line for line in text.splitlines()
                                           if line.strip() and not line.lstrip().startswith("#"))):
            try:
                vals = [float(x) for x in row]
            except ValueError:
                if i == 0 and not rows:
                    order = _csv_header(row, str(path))  # a header: the columns by their names
                    continue
                raise ConfigError("trajectory.file", str(path), f"rows of 3 numbers t, x_h, x_v (row {i + 1}: {row})") from None
            if len(vals) != 3:
                raise ConfigError("trajectory.file", str(path), f"rows of 3 numbers t, x_h, x_v (row {i + 1}: {row})")
            rows.append(vals)
        a = np.array(rows, float).reshape(-1, 3)[:, order]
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


# ---------------------------------------------------------------------------- m feature points (issue #18)
#: the kinds of one point (the translation ``path`` of a pattern, a marker's own trajectory)
ONE_POINT_KINDS = ("setpoint", "circle", "lemniscate", "lissajous", "waypoints", "table")

#: the combined period of periodic parts (a path, a rotation, a scale) is their least common multiple
#: when their ratios are fractions a/b with b <= PERIOD_DENOMINATOR (to 1e-9 relative) and it is at most
#: PERIOD_MULTIPLE times the longest part's; else the trajectory is open-ended (its table spans the run)
PERIOD_DENOMINATOR = 64
PERIOD_MULTIPLE = 64


def combined_span(parts) -> tuple[float | None, float | None]:
    """(period, duration) of a trajectory made of ``parts``: (period or None, duration or None) each.

    A part at rest (duration 0) changes nothing. Periodic parts only: the least common multiple of their
    periods when it exists (:data:`PERIOD_DENOMINATOR`, :data:`PERIOD_MULTIPLE`), else open-ended
    (None, None). Finite parts only: finite, the longest duration. Periodic and finite (> 0) parts
    together, or an open-ended part: open-ended."""
    from fractions import Fraction

    periods, durations = [], []
    for period, duration in parts:
        if period is not None:
            periods.append(float(period))
        elif duration is not None:
            if duration > 0:
                durations.append(float(duration))
        else:
            return None, None
    if periods and durations:
        return None, None
    if not periods:
        return None, max(durations, default=0.0)
    lcm = periods[0]
    for p in periods[1:]:
        r = Fraction(lcm / p).limit_denominator(PERIOD_DENOMINATOR)
        if abs(float(r) - lcm / p) > 1e-9 * (lcm / p):
            return None, None
        lcm = lcm * r.denominator
    if lcm > PERIOD_MULTIPLE * max(periods) * (1 + 1e-12):
        return None, None
    return lcm, None


def _builtin(obj) -> bool:
    """rfc's own kinds, vectorised (a subclass, which may override x_v with scalar code, is not)."""
    if type(obj) in (SetpointTrajectory, CircleTrajectory, LemniscateTrajectory, LissajousTrajectory,
                     WaypointTrajectory, TableTrajectory, PointsTrajectory):
        return True
    return type(obj) in (PatternTrajectory, MarkersTrajectory) and obj._vectorised


def _part(obj, key: str):
    """A one-point part (a pattern's path, one marker's trajectory): an object of the protocol with a
    centre of 2 numbers, x_v(s) (and optionally dx_v, ddx_v); else ConfigError naming ``key``."""
    if isinstance(obj, CompiledTrajectory) or not callable(getattr(obj, "x_v", None)):
        raise ConfigError(key, _name(obj), "a trajectory object of one point (centre, x_v(s); rfc.trajectory's kinds "
                          "or your own class)")
    w = getattr(obj, "width", 2)
    if w != 2:
        raise ConfigError(key, _name(obj), f"a trajectory of one point (width 2), not of width {w}")
    if getattr(obj, "centre", None) is None:
        raise ConfigError(key + ".centre", None, f"x_c (2 image coordinates) of {_name(obj)}")
    centre = _centre(obj.centre, key + ".centre")
    period, duration = getattr(obj, "period", None), getattr(obj, "duration", None)
    if period is not None and not (isinstance(period, (int, float, np.floating)) and math.isfinite(period)
                                   and period > 0):
        raise ConfigError(key + ".period", period, f"a finite number > 0 (s) for {_name(obj)}, or None")
    if period is None and duration is not None and not (isinstance(duration, (int, float, np.floating))
                                                        and math.isfinite(duration) and duration >= 0):
        raise ConfigError(key + ".duration", duration, f"a finite number >= 0 (s) for {_name(obj)}, or None")
    return centre, (None if period is None else float(period), None if period is not None or duration is None
                    else float(duration))


def _part_eval(obj, name: str, s: np.ndarray, vectorised: bool):
    """The part's ``name`` (x_v, dx_v, ddx_v) at s: (2,) + s.shape."""
    f = getattr(obj, name)
    if vectorised:
        return np.asarray(f(s), float).reshape((2,) + s.shape)
    flat = np.array([_call(f, float(x), name) for x in s.reshape(-1)]).reshape(s.shape + (2,))
    return np.moveaxis(flat, -1, 0)


def _derivs(obj, builtin: bool) -> tuple[bool, bool]:
    """Whether the part gives dx_v and ddx_v (callables)."""
    d = callable(getattr(obj, "dx_v", None))
    return d, d and callable(getattr(obj, "ddx_v", None))


def _pattern_points(pattern, key: str = "trajectory.pattern") -> np.ndarray:
    try:
        P = np.asarray(pattern, float)
    except (TypeError, ValueError):
        P = None
    if P is None or P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 1 or not np.all(np.isfinite(P)):
        raise ConfigError(key, pattern if P is None else np.asarray(pattern).tolist(),
                          "the nominal pattern's image at rest: m >= 1 image points [x_h, x_v] (finite, image "
                          "units), marker 1 first")
    return P


def _rate(v, key: str, what: str) -> float:
    if not (isinstance(v, (int, float, np.floating)) and not isinstance(v, bool) and math.isfinite(v) and v != 0):
        raise ConfigError(key, v, f"a finite non-zero number ({what})")
    return float(v)


def _in(v, key: str, lo: float, hi: float, what: str) -> float:
    if not (isinstance(v, (int, float, np.floating)) and not isinstance(v, bool) and math.isfinite(v)
            and lo <= v <= hi):
        raise ConfigError(key, v, f"a number in [{lo:g}, {hi:g}] ({what})")
    return float(v)


class PatternTrajectory(_Analytic):
    """The nominal pattern's image moved by a similarity transform (``kind = "pattern"``, issue #18).

    ``pattern`` (m, 2): the markers' image at rest (marker 1 first), which the setup computes from the
    nominal model. Its pivot (``pivot = "first"``: marker 1, the tip; ``"centroid"``: the points'
    mean) follows the one-point trajectory ``path`` (any kind: x_c + x_v(t) of a circle, lemniscate, …),
    and the pattern turns about the pivot by θ(t) and is scaled about it by σ(t):

        x_i(t) = x_c + x_v,path(t) + σ(t) R(θ(t)) (p_i − p_pivot),
        θ(t) = A_θ sin(ω_θ t + φ_θ) + Ω t,     σ(t) = 1 + A_σ sin(ω_σ t + φ_σ),

    R(θ) turning from +u toward +v (the image angle atan2(Δv, Δu) of marker 1 → 2 grows by θ), A_θ =
    ``rotation_deg`` (deg), ω_θ = ``rotation_omega`` (rad/s; default the path's ``omega``), φ_θ =
    ``rotation_phase`` (rad), Ω = ``spin_deg_s`` (deg/s, a constant rate), A_σ = ``scale_amplitude``
    (in [0, 0.9]), ω_σ = ``scale_omega`` (default the path's ``omega``), φ_σ = ``scale_phase``.
    x_c of the stack is the pattern at rest moved to the path's centre, x_c,i = x_c + p_i − p_pivot;
    x_v,i(t) = x_i(t) − x_c,i, so with the weight w, x_d = x_c + w x_v fades the motion in from the
    pattern at rest. Width 2m; periodic with the least common multiple of the parts' periods when it
    exists (:func:`combined_span`), else open-ended.
    """

    kind = "pattern"
    size_key = "trajectory.pattern"

    def __init__(self, pattern, path, rotation_deg: float = 0.0, rotation_omega: float | None = None,
                 rotation_phase: float = 0.0, spin_deg_s: float = 0.0, scale_amplitude: float = 0.0,
                 scale_omega: float | None = None, scale_phase: float = 0.0, pivot: str = "first"):
        P = _pattern_points(pattern)
        c, span = _part(path, "trajectory.path")
        if pivot not in ("first", "centroid"):
            raise ConfigError("trajectory.pivot", pivot, "'first' (marker 1, the tip) or 'centroid'")
        self.pattern, self.path, self.pivot = P, path, pivot
        self.points_count = P.shape[0]
        self.width = 2 * P.shape[0]
        anchor = P[0] if pivot == "first" else P.mean(axis=0)
        self.offsets = P - anchor  # d_i = p_i − p_pivot (m, 2)
        self.path_centre = c
        self.centre = tuple(float(x) for x in (np.asarray(c) + self.offsets).reshape(-1))
        path_omega = getattr(path, "omega", None)
        self.rotation_deg = _in(rotation_deg, "trajectory.rotation_deg", 0.0, 180.0, "deg, the rotation's amplitude")
        self.rotation_phase = _in(rotation_phase, "trajectory.rotation_phase", -1e3, 1e3, "rad")
        self.scale_amplitude = _in(scale_amplitude, "trajectory.scale_amplitude", 0.0, 0.9,
                                   "the scale's relative amplitude: σ = 1 ± it")
        self.scale_phase = _in(scale_phase, "trajectory.scale_phase", -1e3, 1e3, "rad")
        self.spin_deg_s = 0.0 if spin_deg_s == 0 else _rate(spin_deg_s, "trajectory.spin_deg_s",
                                                             "deg/s, the constant rotation rate")
        if abs(self.spin_deg_s) > 3600.0:
            raise ConfigError("trajectory.spin_deg_s", spin_deg_s, "a non-zero number in [-3600, 3600] (deg/s)")
        parts = [span]
        self.rotation_omega = None
        if self.rotation_deg > 0:
            if rotation_omega is None and path_omega is None:
                raise ConfigError("trajectory.rotation_omega", None, "a finite non-zero rate (rad/s) of the rotation "
                                  f"of amplitude rotation_deg = {self.rotation_deg:g}; required: the path has no omega")
            self.rotation_omega = _rate(path_omega if rotation_omega is None else rotation_omega,
                                        "trajectory.rotation_omega", "rad/s")
            parts.append((_angular_period(self.rotation_omega), None))
        self.scale_omega = None
        if self.scale_amplitude > 0:
            if scale_omega is None and path_omega is None:
                raise ConfigError("trajectory.scale_omega", None, "a finite non-zero rate (rad/s) of the scale of "
                                  f"amplitude scale_amplitude = {self.scale_amplitude:g}; required: the path has no "
                                  "omega")
            self.scale_omega = _rate(path_omega if scale_omega is None else scale_omega, "trajectory.scale_omega",
                                     "rad/s")
            parts.append((_angular_period(self.scale_omega), None))
        if self.spin_deg_s != 0 and self.points_count > 1:
            parts.append((360.0 / abs(self.spin_deg_s), None))
        self.period, self.duration = combined_span(parts)
        self._vectorised = _builtin(path)
        has_d, has_dd = _derivs(path, self._vectorised)
        if not has_d:
            self.dx_v = None
        if not has_dd:
            self.ddx_v = None

    @property
    def points(self) -> int:
        """The feature points m."""
        return self.points_count

    def theta(self, s):
        """θ(s) (rad), θ'(s), θ''(s)."""
        s = np.asarray(s, float)
        th = np.radians(self.spin_deg_s) * s
        dth = np.full(s.shape, np.radians(self.spin_deg_s))
        ddth = np.zeros(s.shape)
        if self.rotation_omega is not None:
            A, w = np.radians(self.rotation_deg), self.rotation_omega
            a = w * s + self.rotation_phase
            th = th + A * np.sin(a)
            dth = dth + A * w * np.cos(a)
            ddth = ddth - A * w * w * np.sin(a)
        return th, dth, ddth

    def sigma(self, s):
        """σ(s), σ'(s), σ''(s)."""
        s = np.asarray(s, float)
        if self.scale_omega is None:
            return np.ones(s.shape), np.zeros(s.shape), np.zeros(s.shape)
        A, w = self.scale_amplitude, self.scale_omega
        a = w * s + self.scale_phase
        return 1.0 + A * np.sin(a), A * w * np.cos(a), -A * w * w * np.sin(a)

    def _rot(self, s):
        """R(θ) d_i and J R(θ) d_i (J: +90°): (m, 2) + s.shape each."""
        th = self.theta(s)[0]
        c, sn = np.cos(th), np.sin(th)
        d = self.offsets[(...,) + (None,) * th.ndim]  # (m, 2, ...)
        Rd = np.stack([c * d[:, 0] - sn * d[:, 1], sn * d[:, 0] + c * d[:, 1]], axis=1)
        JRd = np.stack([-Rd[:, 1], Rd[:, 0]], axis=1)
        return Rd, JRd

    def _stack(self, path_part, per_point):
        """(2,) + shape of the path and (m, 2) + shape of each point into (2m,) + shape."""
        return (path_part[None] + per_point).reshape((self.width,) + per_point.shape[2:])

    def x_v(self, s):
        s = np.asarray(s, float)
        T = _part_eval(self.path, "x_v", s, self._vectorised)
        Rd, _ = self._rot(s)
        sg = self.sigma(s)[0]
        d = self.offsets[(...,) + (None,) * s.ndim]
        return self._stack(T, sg * Rd - d)

    @property
    def size_advice(self) -> str:
        """What to shrink when the pattern's reach does not fit (rfc.design): the parts of it that are on."""
        parts = []
        if self.scale_amplitude > 0:
            parts.append(f"trajectory.scale_amplitude = {self.scale_amplitude:g} (the pattern grows to "
                         f"{1 + self.scale_amplitude:g} times its size)")
        if self.rotation_deg > 0 or self.spin_deg_s != 0:
            parts.append("the rotation (trajectory.rotation_deg, spin_deg_s: marker i sweeps its distance to the pivot)")
        parts.append("the path's size (trajectory.radius, .amplitude, .points)")
        parts.append("the markers' spread in the image (tool.nominal_markers, or the points of trajectory.pattern)")
        return ("shrink the pattern's reach from marker 1's x_c: " + "; ".join(parts)
                + "; or move trajectory.centre towards the sensor's centre")


    def dx_v(self, s):
        s = np.asarray(s, float)
        T = _part_eval(self.path, "dx_v", s, self._vectorised)
        Rd, JRd = self._rot(s)
        sg, dsg, _ = self.sigma(s)
        dth = self.theta(s)[1]
        return self._stack(T, dsg * Rd + sg * dth * JRd)

    def ddx_v(self, s):
        s = np.asarray(s, float)
        T = _part_eval(self.path, "ddx_v", s, self._vectorised)
        Rd, JRd = self._rot(s)
        sg, dsg, ddsg = self.sigma(s)
        _, dth, ddth = self.theta(s)
        return self._stack(T, ddsg * Rd + (2.0 * dsg * dth + sg * ddth) * JRd - sg * dth * dth * Rd)


class MarkersTrajectory(_Analytic):
    """One one-point trajectory per marker, stacked (``kind = "markers"``, issue #18): marker i follows
    ``parts[i]`` (any kind, or your own object), x_c = their centres point after point, x_v likewise.
    Periodic with the least common multiple of the parts' periods when it exists, finite (the longest
    duration) when every part is finite, else open-ended (:func:`combined_span`)."""

    kind = "markers"
    size_key = "trajectory.markers"

    def __init__(self, parts):
        parts = list(parts) if isinstance(parts, (list, tuple)) else None
        if not parts:
            raise ConfigError("trajectory.markers", parts, "a list of m >= 1 one-point trajectories, one per marker "
                              "(marker 1 first)")
        spans, centres = [], []
        for i, p in enumerate(parts):
            c, span = _part(p, f"trajectory.markers[{i}] (marker {i + 1})")
            centres.append(c)
            spans.append(span)
        self.parts = parts
        self.points_count = len(parts)
        self.width = 2 * len(parts)
        self.centre = tuple(float(x) for c in centres for x in c)
        self.period, self.duration = combined_span(spans)
        self._vectorised = all(_builtin(p) for p in parts)
        self._each = [_builtin(p) for p in parts]
        d = [_derivs(p, b) for p, b in zip(parts, self._each)]
        if not all(a for a, _ in d):
            self.dx_v = None
        if not all(b for _, b in d):
            self.ddx_v = None

    @property
    def points(self) -> int:
        return self.points_count

    @property
    def size_advice(self) -> str:
        """What to change when the markers' set-points and paths do not fit about marker 1's (rfc.design)."""
        return ("bring the markers' set-points (trajectory.markers[i].centre, marker i + 1) closer to marker 1's and to "
                "the sensor's centre, or shrink their paths (trajectory.markers[i].radius, .amplitude)")

    def _eval(self, name, s):
        s = np.asarray(s, float)
        return np.concatenate([_part_eval(p, name, s, b) for p, b in zip(self.parts, self._each)], axis=0)

    def x_v(self, s):
        return self._eval("x_v", s)
    def dx_v(self, s):
        return self._eval("dx_v", s)

    def ddx_v(self, s):
        return self._eval("ddx_v", s)


# ---------------------------------------------------------------------------- from the config
def from_config(tr: dict, source: str = "", pattern=None):
    """The trajectory object of a validated ``[trajectory]`` table; ``source`` is the config file
    (a table's ``file`` is taken relative to its folder). Keys that the kind does not use, or
    missing ones it needs, are :class:`ConfigError` naming them.

    ``pattern``: the nominal pattern's image at rest, (m, 2) image points (marker 1 first), which
    ``kind = "pattern"`` moves; the setup computes it from the nominal model and passes it in."""
    check_keys(tr)
    kind = tr.get("kind", "circle")
    g = lambda k, d=None: d if tr.get(k) is None else tr[k]  # noqa: E731
    if kind == "pattern":
        if pattern is None:
            raise ConfigError("trajectory.kind", "pattern", "a kind whose pattern is known: kind = 'pattern' moves the "
                              "nominal pattern's image (the image of tool.nominal_markers at rest), which the setup "
                              "passes in (rfc.trajectory.from_config(..., pattern=)); from Python, PatternTrajectory")
        path = {k: tr[k] for k in ("kind", *_all_keys(g("path", "setpoint"))) if k in tr}
        path["kind"] = g("path", "setpoint")
        return PatternTrajectory(pattern, from_config(path, source), g("rotation_deg", 0.0), g("rotation_omega"),
                                 g("rotation_phase", 0.0), g("spin_deg_s", 0.0), g("scale_amplitude", 0.0),
                                 g("scale_omega"), g("scale_phase", 0.0), g("pivot", "first"))
    if kind == "markers":
        return MarkersTrajectory([from_config(sub, source) for sub in tr["markers"]])
    if kind == "setpoint":
        return SetpointTrajectory(tuple(tr["centre"]))
    if kind == "circle":
        return CircleTrajectory(tuple(tr["centre"]), tr["radius"], tr["omega"], g("phase", 0.0))
    if kind == "lemniscate":
        return LemniscateTrajectory(tuple(tr["centre"]), tr["radius"], tr["omega"], g("phase", 0.0))
    if kind == "lissajous":
        return LissajousTrajectory(tuple(tr["centre"]), tuple(tr["amplitude"]), tuple(tr["frequencies"]), tr["omega"],
                                   g("phase", 0.0))
    if kind == "points":
        return PointsTrajectory(tuple(map(tuple, tr["points"])))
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
    # the pattern's own keys; besides them it takes the keys of its path's kind (check_keys)
    "pattern": {"required": [], "optional": ["path", "pivot", "pattern", "rotation_deg", "rotation_omega", "rotation_phase",
                                             "spin_deg_s", "scale_amplitude", "scale_omega", "scale_phase"]},
    "markers": {"required": ["markers"], "optional": []},
    "points": {"required": ["points"], "optional": []},
}

KEY_DOCS = {
    "centre": "x_c, 2 image coordinates",
    "radius": "image units >= 0",
    "omega": "rad/s, non-zero",
    "phase": "rad",
    "amplitude": "[A_h, A_v], image units >= 0",
    "frequencies": "[n_h, n_v], positive integers",
    "points": "a list of image points [x_h, x_v]",
    "pattern": "the nominal pattern's image at rest, one [x_h, x_v] per marker (absent: computed)",
    "times": "s, one per point, from 0, increasing",
    "file": "a CSV of t, x_h, x_v beside the config",
    "periodic": "true or false",
    "path": "the kind of the pattern's translation",
    "pivot": "'first' or 'centroid'",
    "rotation_deg": "deg in [0, 180]",
    "rotation_omega": "rad/s, non-zero",
    "rotation_phase": "rad",
    "spin_deg_s": "deg/s, non-zero",
    "scale_amplitude": "in [0, 0.9]",
    "scale_omega": "rad/s, non-zero",
    "scale_phase": "rad",
    "markers": "a list of one-point trajectory tables, one per marker",
}


def _all_keys(kind: str) -> list[str]:
    """The keys a kind uses: its own, and for a pattern those of its path's kind too."""
    uses = KIND_KEYS[kind]
    return uses["required"] + uses["optional"]


# ---------------------------------------------------------------------------- the compiled table
def _call(f, s, what, w=2):
    """f(s) as a (w,) float array, or ConfigError naming the trajectory and what went wrong."""
    try:
        v = f(s)
    except Exception as exc:  # noqa: BLE001 - a user's callable: named, never swallowed
        raise ConfigError("trajectory", _name(f), f"a trajectory whose {what}(s) returns {w} finite numbers; "
                          f"{what}({s:.6g}) raised {type(exc).__name__}: {exc}") from exc
    try:
        a = np.asarray(v, float)
    except (TypeError, ValueError):
        a = None
    if a is None or a.size != w or a.ndim > 2 or (a.ndim == 2 and 1 not in a.shape):
        raise ConfigError("trajectory", _name(f), f"a trajectory whose {what}(s) returns {w} numbers; "
                          f"{what}({s:.6g}) returned {v!r}")
    a = a.reshape(w)
    if not np.all(np.isfinite(a)):
        raise ConfigError("trajectory", _name(f), f"a trajectory whose {what}(s) returns finite numbers; "
                          f"{what}({s:.6g}) returned {a.tolist()}")
    return a


def _name(obj) -> str:
    return getattr(obj, "__qualname__", None) or type(obj).__name__


def _sample(f, s, what, builtin, w=2):
    """f at every s: (len(s), w). Built-in (vectorised) kinds at once, anything else one call each."""
    if builtin:
        a = np.asarray(f(s), float)
        return a.reshape(w, -1).T
    return np.array([_call(f, float(x), what, w) for x in s]).reshape(-1, w)


@dataclass
class CompiledTrajectory:
    """A trajectory as the kernel sees it: the table (:func:`table_eval`) and what the design, the
    pre-flight and the summary need (image units, s).

    ``period`` is the window of "the last period" (module docstring); ``periodic`` says whether the
    table wraps; ``span`` is the table's length in time (its period, or its duration: after it, the
    end point is held)."""

    source: object
    kind: str
    centre: tuple[float, ...]  # x_c: 2 image coordinates per feature point (the table's width)
    periodic: bool
    span: float
    duration: float | None
    table: np.ndarray  # HEADER + n * SEG_FLOATS floats
    fit_error: float  # max |x_v(table) − x_v(object)| over the dense check grid (image units)
    fit_error_rate: float  # the same of ẋ_v (image units/s); of the spline's if the object gives no dx_v
    extent: float  # max |x_v| of any feature point (image units)
    extent_hv: tuple[float, float]  # max |x_v,h|, max |x_v,v| over the feature points
    peak_speed: float  # max |ẋ_v| of any feature point (image units/s)
    size_key: str = "trajectory"
    open_ended: bool = False  # neither a period nor a duration: the table spans the run
    size_advice: str = ""  # what to shrink or move when it does not fit (the object's size_advice; rfc.design)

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

    @property
    def width(self) -> int:
        """The image coordinates of the table: 2 per feature point."""
        return int(self.table[4])

    @property
    def points(self) -> int:
        """The feature points m (width / 2)."""
        return self.width // 2

    def evaluate(self, t: float, out: np.ndarray) -> None:
        """[x_v, ẋ_v] of the table at time t (s) into ``out`` (2w,) — exactly what the kernel uses."""
        table_eval(self.table, 0, float(t), out)

    def x_v(self, s) -> np.ndarray:
        """x_v of the table at s (scalar or array): (w,) or (w, len(s))."""
        s = np.asarray(s, float)
        w = self.width
        out = np.empty(2 * w)
        vals = np.empty(s.shape + (w,))
        for i, x in np.ndenumerate(s):
            table_eval(self.table, 0, float(x), out)
            vals[i] = out[:w]
        return np.moveaxis(vals, -1, 0)

    def sample(self, t, w=1.0) -> np.ndarray:
        """x_d = x_c + w x_v(t) of the table at times t (s): (len(t), width)."""
        t = np.asarray(t, float)
        w = np.broadcast_to(np.asarray(w, float), t.shape)
        return np.asarray(self.centre) + w[..., None] * np.moveaxis(self.x_v(t), 0, -1)

    def summary(self) -> dict:
        out = {"kind": self.kind, "periodic": self.periodic, "open_ended": self.open_ended, "span_s": self.span, "duration_s": self.duration,
               "last_period_s": self.period, "segments": self.n_segments, "extent": self.extent,
               "peak_speed": self.peak_speed, "fit_error": self.fit_error, "fit_error_rate": self.fit_error_rate}
        if self.points > 1:  # m feature points (issue #18); a one-point summary is as before
            out["points"] = self.points
        return out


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
    builtin = _builtin(obj)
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
    wd = _width(obj)
    c = _centre(c, "trajectory.centre", wd)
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
        p0 = _sample(fx, np.array([0.0]), "x_v", builtin, wd)[0]
        n, h = 1, 1.0
        coef = np.zeros((1, wd, COEFS))
        coef[0, :, 0] = p0
        table = np.concatenate([[0.0, 1.0, h, 0.0, float(wd)], coef.reshape(-1)])
        P0 = np.abs(p0.reshape(-1, 2))
        ext = float(np.linalg.norm(P0, axis=1).max())
        return CompiledTrajectory(obj, kind, c, False, 0.0, 0.0, table, 0.0, 0.0, ext,
                                  (float(P0[:, 0].max()), float(P0[:, 1].max())), 0.0,
                                  getattr(obj, "size_key", "trajectory"), size_advice=_advice(obj))
    n = int(min(MAX_SEGMENTS, max(MIN_SEGMENTS, math.ceil(span / SEGMENT_S))))
    h = span / n
    s = np.linspace(0.0, span, n + 1)
    X = _sample(fx, s, "x_v", builtin, wd)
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
    V = _sample(fd, s, "dx_v", builtin, wd) if fd is not None else sp(s, 1)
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
        A = _sample(fdd, s, "ddx_v", builtin, wd)
    elif fdd is not None:
        A = _sample(fdd, s, "ddx_v", builtin, wd)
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
    coef = hermite5(X[:-1], V[:-1], A[:-1], X[1:], V[1:], A[1:], h)  # (6, n, w)
    coef = np.transpose(coef, (1, 2, 0))  # (n, w, 6)
    table = np.concatenate([[span, float(n), h, 1.0 if periodic else 0.0, float(wd)], coef.reshape(-1)])
    if not np.all(np.isfinite(table)):
        raise ConfigError("trajectory", _name(obj), "a trajectory whose table is finite (its derivatives overflow)")
    # the fit error on a dense check grid between the nodes (at most ~20000 points)
    per = max(1, min(7, 20000 // n))
    u = (np.arange(per) + 0.5) / per
    sc = (np.arange(n)[:, None] + u[None, :]).reshape(-1) * h
    Xc = _sample(fx, sc, "x_v", builtin, wd)
    Vc = _sample(fd, sc, "dx_v", builtin, wd) if fd is not None else sp(sc, 1)
    out = np.empty(2 * wd)
    T = np.empty((sc.size, 2 * wd))
    for i, x in enumerate(sc):
        table_eval(table, 0, float(x), out)
        T[i] = out
    fit = float(np.abs(T[:, :wd] - Xc).max())
    fit_rate = float(np.abs(T[:, wd:] - Vc).max())
    allX = np.vstack([X, Xc]).reshape(-1, 2)  # one row per feature point and sample
    allV = np.vstack([V, T[:, wd:]]).reshape(-1, 2)
    ext_hv = np.abs(allX).max(axis=0)
    extent = _declared(obj, "extent", float(np.linalg.norm(allX, axis=1).max()))
    peak = _declared(obj, "peak_speed", float(np.linalg.norm(allV, axis=1).max()))
    return CompiledTrajectory(obj, kind, c, periodic, span, None if periodic else span, table, fit, fit_rate,
                              extent, (float(ext_hv[0]), float(ext_hv[1])), peak,
                              getattr(obj, "size_key", "trajectory"), open_ended, size_advice=_advice(obj))


def _advice(obj) -> str:
    """An object's ``size_advice`` (what to shrink or move when it does not fit), "" when it has none."""
    a = getattr(obj, "size_advice", "")
    return a if isinstance(a, str) else ""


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
    """x_v and dx_v/ds at s of the table at T[o:] (:func:`compile_trajectory`) into ``out`` (2w,):
    out[:w] = x_v, out[w:] = dx_v/ds, w = the table's width (2 per feature point).

    A periodic table wraps s into [0, span); a finite one holds its end points outside [0, span]
    (x_v there, dx_v/ds = 0)."""
    span = T[o]
    n = int(T[o + 1])
    h = T[o + 2]
    w = int(T[o + 4])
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
    b = o + HEADER + COEFS * w * k
    for j in range(w):
        c = b + COEFS * j
        p = ((((T[c + 5] * u + T[c + 4]) * u + T[c + 3]) * u + T[c + 2]) * u + T[c + 1]) * u + T[c]
        dp = (((5.0 * T[c + 5] * u + 4.0 * T[c + 4]) * u + 3.0 * T[c + 3]) * u + 2.0 * T[c + 2]) * u + T[c + 1]
        out[j] = p
        out[w + j] = rate * dp / h


def check_keys(tr: dict, prefix: str = "trajectory") -> None:
    """The keys of a ``[trajectory]`` table fit its kind: each key it needs is given, none it does not use
    (ConfigError naming the key, the value and the kind's keys). Called by :func:`rfc.config.validate`.

    ``kind = "pattern"`` takes its own keys and those of its ``path``'s kind; ``kind = "markers"``
    checks each of its tables (``trajectory.markers[i]``, a one-point kind) against the schema's
    ``[trajectory]`` keys and replaces it by the checked table (unset keys left out)."""
    key = lambda k: f"{prefix}.{k}"  # noqa: E731
    kind = tr.get("kind", "circle")
    kinds = KINDS if prefix == "trajectory" else ONE_POINT_KINDS
    if kind not in kinds:
        raise ConfigError(key("kind"), kind, "one of " + ", ".join(map(repr, kinds))
                          + ("" if prefix == "trajectory" else " (a marker's trajectory is of one point)"))
    uses = KIND_KEYS[kind]
    required = list(uses["required"])
    keys = required + uses["optional"]
    if kind == "pattern":
        path = tr.get("path") or "setpoint"
        if path not in ONE_POINT_KINDS:
            raise ConfigError(key("path"), path, "one of " + ", ".join(map(repr, ONE_POINT_KINDS))
                              + " (the kind of the pattern's translation)")
        required += KIND_KEYS[path]["required"]
        keys += KIND_KEYS[path]["required"] + KIND_KEYS[path]["optional"]
    for k, v in tr.items():
        if k != "kind" and v is not None and k not in keys:
            what = f"kind '{kind}'" + (f" with path '{tr.get('path') or 'setpoint'}'" if kind == "pattern" else "")
            raise ConfigError(key(k), v, f"a key of {what} ({', '.join(keys)}); '{k}' is not used by it")
    for k in required:
        if tr.get(k) is None:
            raise ConfigError(key(k), None, f"a value ({KEY_DOCS[k]}); it is required by kind '{kind}'"
                              + (f" with path '{tr.get('path') or 'setpoint'}'" if kind == "pattern" else ""))
    if kind == "waypoints" and len(tr["points"]) != len(tr["times"]):
        raise ConfigError(key("times"), tr["times"], f"one time per point ({len(tr['points'])} points)")
    if kind == "pattern":
        has_omega = tr.get("omega") is not None
        for what, amp in (("rotation", "rotation_deg"), ("scale", "scale_amplitude")):
            on = (tr.get(amp) or 0.0) > 0
            for k in (f"{what}_omega", f"{what}_phase"):
                if tr.get(k) is not None and not on:
                    raise ConfigError(key(k), tr[k], f"given with {prefix}.{amp} > 0 (the {what}'s amplitude); "
                                      f"without it the {what} does not move")
            if on and tr.get(f"{what}_omega") is None and not has_omega:
                raise ConfigError(key(f"{what}_omega"), None, f"a finite non-zero rate (rad/s) of the {what} of "
                                  f"amplitude {amp} = {tr[amp]:g}; required: the path has no omega to default to")
    if kind == "markers":
        subs = tr["markers"]
        if not isinstance(subs, list) or not subs:
            raise ConfigError(key("markers"), subs, "a non-empty list of tables, one trajectory per marker")
        from .config import SCHEMA, _validate

        schema = {k: v for k, v in SCHEMA["trajectory"].items() if k in ONE_POINT_SCHEMA_KEYS}
        checked = []
        for i, sub in enumerate(subs):
            where = f"{prefix}.markers[{i}] (marker {i + 1})"  # 0-based in the file, 1-based like every marker
            if not isinstance(sub, dict):
                raise ConfigError(where, sub, "a table: one marker's trajectory (kind and its keys)")
            out = {k: v for k, v in _validate(schema, sub, where + ".").items() if v is not None}
            check_keys(out, where)
            checked.append(out)
        tr["markers"] = checked


#: the [trajectory] keys of the one-point kinds (a marker's table of kind = "markers" takes these only)
ONE_POINT_SCHEMA_KEYS = ("kind", *dict.fromkeys(k for kind in ONE_POINT_KINDS for k in _all_keys(kind)))


def for_config(cfg: dict, trajectory=None, pattern=None) -> CompiledTrajectory:
    """The compiled trajectory of a validated config: its ``[trajectory]`` table, or ``trajectory``
    (any object of the protocol, a plain callable x_v(s) or a :class:`CompiledTrajectory`) given
    from Python instead (then the config's ``trajectory.centre`` is x_c of an object without one).
    A trajectory with neither a period nor a duration spans the run (``sim.duration``).
    ``pattern``: the nominal pattern's image at rest, (m, 2), for ``kind = "pattern"`` (:func:`from_config`)."""
    run_s = float(cfg["sim"]["duration"])
    if trajectory is None:
        tr, src = cfg["trajectory"], cfg.get("_source", "")
        make = lambda: compile_trajectory(from_config(tr, src, pattern), run_s)  # noqa: E731
        if tr.get("kind") == "table":  # read from a file: not cached (its text is not in the key)
            return make()
        from . import cache

        # the same [trajectory] table and run length: the same compiled table (rfc.cache; a copy each call)
        pat = None if pattern is None else np.asarray(pattern, float)
        return cache.memo("trajectory", (tr, src, run_s, pat), make)
    return compile_trajectory(trajectory, run_s, centre=cfg["trajectory"].get("centre"))
