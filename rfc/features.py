"""Per-feature figures of merit of a run with m feature points (issue #18): functions of the log's arrays.

The log holds ``x``, ``x_d`` of shape (N, 2m), point after point ([h₁, v₁, h₂, v₂, …], image units);
for m = 1 they are today's (N, 2). These helpers compute what the summary reports per feature:

* :func:`feature_errors` – |x_i − x_d,i| of every feature at every step, (N, m);
* :func:`orientation` – the image angle (rad) of marker 1 → 2, atan2(Δv, Δu), (N,);
* :func:`orientation_error_deg` – that angle of x against x_d's, wrapped into [−180°, 180°), (N,);
* :func:`last_period_window` – the samples of "the last period" (the window of ``rms_error_last_period``
  in :func:`rfc.results.summarize`: the trajectory's :attr:`~rfc.trajectory.CompiledTrajectory.period`
  at the end of the run, once w has reached 1 with the feature(s) seen before it), or None;
* :func:`feature_summary` – the summary's keys ``rms_error_last_period_per_feature`` (a list of m RMS
  values, image units) and, for m >= 2, ``orientation_error_deg_last_period`` (``{"rms": …, "max": …}``,
  deg), so that :mod:`rfc.outcome` / :mod:`rfc.results` need only a call;
* :func:`seen_fractions` – the summary's ``seen_fraction_per_feature``: the fraction of the logged steps at
  which each marker was seen (measured and inside the external region, the log's ``seen_markers``), so
  that an outcome can name a marker never or rarely seen (:data:`rfc.outcome.RARELY_SEEN`);
* :func:`uncovered_per_feature` – the summary's ``uncovered_per_feature``: per marker, how long it was on the
  sensor without being measured (the steps the proof does not cover, :func:`rfc.monitor.uncovered_markers`),
  from when, and why (the sensor's most frequent reason over those steps).

Samples where a value is not finite (a marker behind the camera) are left out of an RMS or a maximum;
a window without any finite sample gives None.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["feature_errors", "orientation", "orientation_error_deg", "last_period_window", "feature_summary",
           "rms_per_feature", "orientation_error_stats", "seen_fractions",
           "uncovered_per_feature"]


def _points(x) -> np.ndarray:
    """(N, 2m) -> (N, m, 2); a width that is not even is refused."""
    x = np.asarray(x, float)
    if x.ndim == 1:
        x = x[None]
    if x.ndim != 2 or x.shape[1] % 2 or x.shape[1] == 0:
        raise ValueError(f"image coordinates of shape (N, 2m) expected, got {np.shape(x)}")
    return x.reshape(len(x), -1, 2)


def feature_errors(x, x_d) -> np.ndarray:
    """|x_i − x_d,i| (image units) of every feature i at every step: (N, m)."""
    a, b = _points(x), _points(x_d)
    if a.shape != b.shape:
        raise ValueError(f"x {np.shape(x)} and x_d {np.shape(x_d)} differ in shape")
    return np.linalg.norm(a - b, axis=2)


def orientation(x) -> np.ndarray:
    """The image angle (rad) of marker 1 → marker 2, atan2(v₂ − v₁, u₂ − u₁), at every step: (N,)."""
    p = _points(x)
    if p.shape[1] < 2:
        raise ValueError("the orientation of marker 1 -> 2 needs m >= 2 feature points")
    d = p[:, 1] - p[:, 0]
    return np.arctan2(d[:, 1], d[:, 0])


def orientation_error_deg(x, x_d) -> np.ndarray:
    """The angle of marker 1 → 2 in x against the one in x_d (deg, wrapped into [−180, 180)): (N,)."""
    e = np.degrees(orientation(x) - orientation(x_d))
    return (e + 180.0) % 360.0 - 180.0


def last_period_window(t, seen, w, period: float) -> np.ndarray | None:
    """The indices of "the last period": t ∈ [t_N − period, t_N], if w reached 1 (with ``seen``) at or
    before its start, else None. ``seen`` (N,) or (N, m) (then: every marker seen) — the same rule as
    ``rms_error_last_period`` of :func:`rfc.results.summarize`."""
    t = np.asarray(t, float)
    if t.size == 0:
        return None
    s = np.asarray(seen) > 0
    if s.ndim == 2:
        s = s.all(axis=1)
    full = np.flatnonzero(s & (np.asarray(w, float) >= 1.0 - 1e-12))
    if not full.size or t[-1] - period < t[full[0]]:
        return None
    return np.flatnonzero((t >= t[-1] - period - 1e-12) & (t <= t[-1] + 1e-12))


def _rms(v: np.ndarray) -> float | None:
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v ** 2))) if v.size else None


def rms_per_feature(x, x_d, idx) -> list:
    """The RMS of |x_i − x_d,i| over the samples ``idx``, one per feature (None where none is finite)."""
    e = feature_errors(x, x_d)[idx]
    return [_rms(e[:, i]) for i in range(e.shape[1])]


def orientation_error_stats(x, x_d, idx) -> dict | None:
    """{"rms", "max"} of the orientation error of marker 1 → 2 (deg) over the samples ``idx``."""
    e = orientation_error_deg(x, x_d)[idx]
    e = e[np.isfinite(e)]
    if not e.size:
        return None
    return {"rms": float(np.sqrt(np.mean(e ** 2))), "max": float(np.abs(e).max())}


def feature_summary(t, x, x_d, seen, w, period: float) -> dict:
    """The summary's per-feature keys from the log's arrays (module docstring).

    ``rms_error_last_period_per_feature``: a list of m RMS values (image units), or None when the run
    never tracked a whole last period; ``orientation_error_deg_last_period``: for m >= 2,
    {"rms": …, "max": …} in deg (None likewise); absent for m = 1."""
    if not (isinstance(period, (int, float, np.floating)) and math.isfinite(period) and period > 0):
        raise ValueError(f"period: a finite number > 0 (s), got {period!r}")
    m = _points(x).shape[1]
    idx = last_period_window(t, seen, w, float(period))
    out = {"rms_error_last_period_per_feature": None if idx is None else rms_per_feature(x, x_d, idx)}
    if m >= 2:
        out["orientation_error_deg_last_period"] = None if idx is None else orientation_error_stats(x, x_d, idx)
    return out


def seen_fractions(seen_markers) -> list | None:
    """The fraction (0..1) of the logged steps at which each marker was seen, from ``seen_markers`` (N, m):
    a list of m numbers, or None without a step."""
    s = np.asarray(seen_markers, float)
    if s.ndim == 1:
        s = s[:, None]
    if s.ndim != 2 or not len(s):
        return None
    return [float(v) for v in np.mean(s > 0, axis=0)]


def uncovered_per_feature(t, unc, why, dt: float) -> list:
    """Per marker a: {"s": the time (s) of the steps where ``unc[:, a]`` (n_log, m) holds (each ``dt``, the
    logged step), "from_s": the first such step's t (None without one), "why": the most frequent name of
    :data:`rfc.sensor.WHY_NAMES` in ``why[:, a]`` (the sensor's why-not code) over them, or None}."""
    from .sensor import WHY_NAMES

    t = np.asarray(t, float)
    unc = np.asarray(unc, bool)
    why = np.asarray(why, float).reshape(len(t), -1) if len(t) else np.zeros((0, unc.shape[1]))
    out = []
    for a in range(unc.shape[1]):
        k = np.flatnonzero(unc[:, a])
        name = None
        if k.size:
            codes, counts = np.unique(why[k, a].astype(int), return_counts=True)
            c = int(codes[np.argmax(counts)])
            name = WHY_NAMES[c] if 0 <= c < len(WHY_NAMES) else f"why {c}"
        out.append({"s": float(k.size * dt), "from_s": float(t[k[0]]) if k.size else None, "why": name})
    return out


# --------------------------------------------------------------------------- a synthetic run of m markers


class _SetupWith:
    """A run's setup with another trajectory (everything else is the original's)."""

    def __init__(self, setup, trajectory):
        self.__dict__["_setup"] = setup
        self.__dict__["trajectory"] = trajectory

    def __getattr__(self, name):
        return getattr(self.__dict__["_setup"], name)


def synthetic_run(run, trajectory, turn_deg: float = 4.0, settle_s: float = 3.0, world_offsets=None):
    """A run of m markers made from a one-point run (for the figures' tests and docs/experiments/markers.md,
    before the stacked law runs): not a simulation.

    ``trajectory``: a compiled trajectory of width 2m whose marker 1 follows the run's own one-point
    trajectory (e.g. ``kind = "pattern"`` about its path with ``pivot = "first"``). x_d of the markers
    is x_c + w x_v(τ_v) at the run's phase (τ_v = max(0, ϑ − T_c) of the logged clock ϑ; t for the
    paper's law) and logged weight w, so marker 1's is the
    logged x_d to the tables' fit error. Marker i's true image is the tip's, x₁(t), plus x_d,i − x_d,1
    turned about the tip by an orientation error δ(t) = ``turn_deg`` e^(−t/``settle_s``); a marker is
    seen when its image is on the sensor and the tip is seen. ``r_markers`` (N, 3m): marker 1 the true
    tip, the others their true images carried back onto the motion plane through the true camera
    (or, with ``world_offsets`` (m × 3, m), the tip plus those fixed offsets). Returns an object with ``.setup`` (the run's, with ``trajectory``)
    and ``.log``."""
    from types import SimpleNamespace

    log = dict(run.log)
    t = np.asarray(log["t"], float)
    m = int(trajectory.width) // 2
    cfg = run.setup.cfg
    if cfg["controller"]["reference"] == "clock" and "clock" in log:  # τ_v = max(0, ϑ − T_c) (rfc.controller)
        tau = np.maximum(0.0, np.asarray(log["clock"], float) - float(cfg["cartesian"]["fade_s"]))
    else:  # the paper's law: x_v(t)
        tau = t
    w = np.asarray(log["w"], float)
    xd = np.asarray(trajectory.centre)[None] + w[:, None] * np.moveaxis(trajectory.x_v(tau), 0, -1)
    tip = np.asarray(log["x"], float)[:, :2]
    rel = (xd.reshape(len(t), m, 2) - xd[:, None, :2])
    d = np.radians(turn_deg) * np.exp(-(t - t[0]) / settle_s)
    c, s = np.cos(d)[:, None], np.sin(d)[:, None]
    x = tip[:, None] + np.stack([c * rel[..., 0] - s * rel[..., 1], s * rel[..., 0] + c * rel[..., 1]], axis=-1)
    u0, u1, v0, v1 = run.setup.camera.sensor
    seen_tip = np.asarray(log["seen"]) > 0
    seen_m = ((x[..., 0] >= u0) & (x[..., 0] <= u1) & (x[..., 1] >= v0) & (x[..., 1] <= v1)) & seen_tip[:, None]
    seen_m[:, 0] = seen_tip
    x = x.reshape(len(t), 2 * m)
    log["x"] = x
    log["x_d"] = xd
    log["x_meas"] = np.where(np.repeat(seen_m, 2, axis=1), x, np.nan)
    log["seen_markers"] = seen_m.astype(float)
    r_t = np.asarray(log["r_t"], float)
    if world_offsets is not None:
        off = np.asarray(world_offsets, float)
        if off.ndim != 2 or off.shape[1] != 3 or len(off) < m:
            raise ValueError(f"world_offsets: {m} offsets of 3 numbers (m) needed, got shape {off.shape}")
        rm = r_t[:, None] + off[None, :m]
    else:
        from .errors import ConfigError

        cam, p0, nrm = run.setup.camera, run.setup.plane_point, run.setup.plane_normal
        rm = np.repeat(r_t[:, None], m, axis=1)
        for k in range(len(t)):
            for i in range(1, m):
                try:
                    rm[k, i] = cam.backproject_to_plane(x[k, 2 * i:2 * i + 2], p0, nrm)
                except ConfigError:  # a ray that misses the plane
                    rm[k, i] = np.nan
    log["r_markers"] = rm.reshape(len(t), 3 * m)
    return SimpleNamespace(setup=_SetupWith(run.setup, trajectory), log=log, summary=getattr(run, "summary", None),
                           error=getattr(run, "error", ""))
