"""A run's numbers (``summary.json``) and its folder, written atomically.

A run folder holds the config it ran (``config.toml``), the log (``log.npz``, with ``descriptions.json``),
``summary.json``, the figures and the completion marker ``.complete`` (the names and
sizes of every file, written last). It is assembled in a hidden temporary folder
``.NAME.tmp-PID-XXXX`` beside the target and renamed into place at the end, so a
folder either holds a whole run or does not exist: on an error, Ctrl-C or SIGTERM
the temporary folder is removed; after SIGKILL it stays, is never taken for a run
(:func:`check_complete`), and the next run of that name explains it. An existing
folder is never overwritten unless asked. See docs/reliability.md.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import functools
import glob
import json
import math
import os
import re
import shutil
import signal
import subprocess
import tempfile
import threading
from pathlib import Path

import numpy as np

from . import __version__
from .errors import IncompleteRunError, OutputError, RfcError, interrupt_cause
from .monitor import V_TERMS, energy_balance, lyapunov, preconditions, region_flags


def _rms_window(t, err, t0, t1):
    m = (t >= t0 - 1e-12) & (t <= t1 + 1e-12)
    return float(np.sqrt(np.mean(err[m] ** 2))) if m.any() else None


def _relative_change(theta: np.ndarray) -> float | None:
    """‖θ̂(T) − θ̂(0)‖ / ‖θ̂(0)‖ over a logged run: how far the adaptation moved."""
    if len(theta) < 2:
        return None
    n0 = float(np.linalg.norm(theta[0]))
    return float(np.linalg.norm(theta[-1] - theta[0]) / n0) if n0 > 0 else None


@functools.lru_cache(maxsize=1)
def git_revision() -> str:
    """The short commit of the rfc checkout this process imported, ``-dirty`` with changes to tracked files (as
    ``git describe --dirty``: an untracked file, such as a user's own configs in the checkout, is not a change)
    (asked of git once per process: two subprocesses cost about 5–20 ms, a tenth of a sweep run's summary)."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).parent,
                             capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=Path(__file__).parent,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return out.stdout.strip() + ("-dirty" if dirty else "") if out.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def prediction_summary(result, eb: dict) -> dict:
    """Spec 9.1: how long the controller acted on its observer's prediction x̂ without a measurement
    (``predicted_s``, the number of such stretches and the longest; each is at most 2 t_h by
    construction, ``prediction_bound_s``), and the energy oracle's steps the proof does not cover."""
    log = result.log
    c = result.setup.controller
    dt = result.setup.cfg["sim"]["dt"] * result.setup.cfg["sim"]["log_every"]
    pr = log["prediction_s"] > 0 if "prediction_s" in log else np.zeros(len(log["t"]), bool)
    starts = np.flatnonzero(pr & ~np.concatenate([[False], pr[:-1]]))
    return {"predicted_s": float(pr.sum() * dt), "prediction_stretches": int(starts.size),
            "longest_prediction_s": float(log["prediction_s"].max()) if pr.any() else 0.0,
            "prediction_bound_s": 2.0 * c.hold_s, "hold_s": c.hold_s, "latency_declared_s": c.latency_s,
            "uncovered_steps": eb.get("uncovered_steps", 0), "uncovered_energy": eb.get("uncovered_energy", 0.0)}


def joint_speed_summary(t, qd, velocity_limit, joint_names=()) -> dict:
    """Peak |q̇_i| over the run against the URDF velocity limit of the known model, per joint.

    ``peak_velocity_fraction_per_joint[i]`` = max_t |q̇_i| / velocity_limit_i (None for a joint
    whose URDF gives no limit: 0 or not finite); ``peak_velocity_fraction`` the largest of them
    (None when no joint has one); ``joints_over_velocity_limit`` one entry per joint above 1
    (``joint`` 1-based, ``name`` from the URDF, ``fraction``, ``peak_rad_s``, ``limit_rad_s``, and
    ``at_s``, the time of the peak).
    Above its limit is a warning, not an outcome: the simulated plant has no speed limit
    (``sim.max_joint_speed`` is the simulator's own bound, docs/reliability.md), but the real
    arm's drive would refuse such a speed.
    """
    qd = np.asarray(qd, float)
    vel = np.asarray(velocity_limit, float)
    names = list(joint_names)
    if qd.ndim != 2 or len(qd) == 0:
        return {"peak_velocity_fraction": None, "peak_velocity_fraction_per_joint": [],
                "joints_over_velocity_limit": []}
    peak = np.max(np.abs(qd), axis=0)
    at = np.asarray(t, float)[np.argmax(np.abs(qd), axis=0)]
    limited = np.isfinite(vel) & (vel > 0)
    frac = [float(p / v) if ok else None for p, v, ok in zip(peak, vel, limited)]
    over = [{"joint": i + 1, "name": names[i] if i < len(names) else "", "fraction": f,
             "peak_rad_s": float(peak[i]), "limit_rad_s": float(vel[i]), "at_s": float(at[i])}
            for i, f in enumerate(frac) if f is not None and f > 1.0]
    known = [f for f in frac if f is not None]
    return {"peak_velocity_fraction": max(known) if known else None,
            "peak_velocity_fraction_per_joint": frac, "joints_over_velocity_limit": over}


def joint_limit_margin_summary(angles, lower, upper, joint_names=()) -> dict:
    """The distance of each joint to its nearest URDF position limit over the run, as a fraction of its range.

    ``angles`` (N, nv): one value per joint (:meth:`rfc.robot.RobotModel.angles_from_q`); ``lower``, ``upper`` (nv,)
    the known arm's limits (``angle_lower``, ``angle_upper``). Per joint i with finite limits and range
    R_i = upper_i − lower_i > 0: min over the run of min(q_i − lower_i, upper_i − q_i) / R_i (0.5 at mid-range, 0 at a
    limit, negative beyond it); None for a joint without limits (continuous). ``joint_limit_margin_min`` is the
    smallest of them (None when no joint has limits), ``joint_limit_margin_joint`` its 1-based joint and
    ``joint_limit_margin_name`` its URDF name. Issue #18 asks the Panda with 3 markers for
    >= 0.1 on every joint.
    """
    a = np.asarray(angles, float)
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    names = list(joint_names)
    limited = np.isfinite(lo) & np.isfinite(hi) & (hi > lo)
    if a.ndim != 2 or len(a) == 0:
        return {"joint_limit_margin_min": None, "joint_limit_margin_per_joint": [], "joint_limit_margin_joint": None,
                "joint_limit_margin_name": None}
    per = []
    for i in range(a.shape[1]):
        if not limited[i]:
            per.append(None)
            continue
        d = np.minimum(a[:, i] - lo[i], hi[i] - a[:, i]) / (hi[i] - lo[i])
        per.append(float(np.min(d)))
    known = [(f, i) for i, f in enumerate(per) if f is not None]
    if not known:
        return {"joint_limit_margin_min": None, "joint_limit_margin_per_joint": per, "joint_limit_margin_joint": None,
                "joint_limit_margin_name": None}
    f, i = min(known)
    return {"joint_limit_margin_min": f, "joint_limit_margin_per_joint": per, "joint_limit_margin_joint": i + 1,
            "joint_limit_margin_name": names[i] if i < len(names) else ""}


def _angles(known, q) -> np.ndarray:
    """The log's q (N, nq) as one value per joint (N, nv)."""
    q = np.asarray(q, float)
    if q.ndim != 2 or len(q) == 0 or q.shape[1] == known.nv:
        return q
    return np.array([known.angles_from_q(row) for row in q])


def joint_speed_warning(over: list[dict]) -> str:
    """One sentence for the joints above their URDF velocity limit (entries of :func:`joint_speed_summary`)."""
    parts = [f"joint {o['joint']}" + (f" ('{o['name']}')" if o.get("name") else "")
             + f" reached {100 * o['fraction']:.0f} % of its URDF velocity limit"
             f" ({o['peak_rad_s']:.3g} of {o['limit_rad_s']:.3g} rad/s, at t = {o['at_s']:.2f} s)" for o in over]
    return "; ".join(parts) + "; the simulated plant allows it, a real arm's drive would not"


def energy_residual_note(eb: dict) -> str | None:
    """Why ``energy_residual`` is n/a (None), for the summary and the terminal (docs/theory.md, "A lost
    measurement"); None when it has a value."""
    if eb.get("energy_residual") is not None:
        return None
    rho = eb.get("rho")
    n = 0 if rho is None else len(rho)
    if n == 0:
        return "n/a: fewer than two logged steps, or no dissipation logged"
    unc = int(eb.get("uncovered_steps", 0))
    return (f"n/a: the residual is relative to the dissipation Σ Δt D over the covered steps, and it sums to "
            f"{eb.get('dissipated', 0.0):.3g} <= 0 over the {n - unc} covered of {n} steps ({unc} uncovered: the tip "
            "on the sensor but not measured, whose energy is reported apart as uncovered_energy); through losses "
            "D holds terms of either sign (the clock's fade, the v-dot term of spec 9.1), see docs/theory.md")


def torque_warning(frac, names, effort, saturate: bool) -> str:
    """One sentence for the joints whose commanded torque exceeded 100 % of the URDF's effort limit at some
    step (``frac``: peak_torque_fraction_per_joint, from every step), or "" (issue #16)."""
    parts = [f"joint {i + 1}" + (f" ('{names[i]}')" if i < len(names) and names[i] else "")
             + f" was commanded {100 * f:.1f} % of its URDF effort limit ({f * effort[i]:.4g} of {effort[i]:.4g} N m)"
             for i, f in enumerate(frac) if f is not None and f > 1.0]
    if not parts:
        return ""
    return "; ".join(parts) + ("; the simulation clipped it to the limit (sim.saturate)" if saturate else
                               "; the simulated plant applied it, a real arm's drive would clip or refuse it")


def _peak_tau(result) -> np.ndarray:
    """max |τ commanded| per joint over every step (:attr:`rfc.simulation.Result.tau_peak`, the loop's running
    max; with the logged rows as well, and only them for a result without it, e.g. the markers loop's)."""
    peak = np.max(np.abs(result.log["tau_cmd"]), axis=0)
    extra = getattr(result, "tau_peak", None)
    if extra is not None and len(extra) == len(peak):
        peak = np.maximum(peak, extra)
    return peak


def prediction_words(summary: dict) -> str:
    """The outcome sentence's clause on the steps run on the predicted x̂ (``predicted_s`` > 0)."""
    n = summary["prediction_stretches"]
    return (f"; the controller acted {summary['predicted_s']:.3g} s on its predicted x_hat without a measurement "
            f"({n} stretch{'' if n == 1 else 'es'}, the longest {summary['longest_prediction_s']:.3g} s "
            f"<= 2 hold_s = {summary['prediction_bound_s']:.3g} s), which the proof does not cover")


def summarize(result) -> dict:
    """The summary of a run (keys as issue #2 names them), with V computed from the truth.

    The image errors (the keys ending in ``_V``, named when the PSD was the only camera) are in the
    nominal camera's image unit, ``summary["unit"]`` ("V" or "px"); ``tracked_rms`` is the outcome's
    threshold in that unit (:func:`rfc.outcome.tracked_rms`)."""
    from .outcome import tracked_rms

    s = result.setup
    log = result.log
    cfg = s.cfg
    t = log["t"]
    seen = log["seen"] > 0
    V, terms = lyapunov(result)
    result.log["V"] = V
    result.log["V_terms"] = terms
    if isinstance(getattr(result, "descriptions", None), dict):
        from .monitor import V_TERMS

        result.descriptions["V"] = "the Lyapunov function V of eq. (34), from the truth (J)"
        result.descriptions["V_terms"] = ("V's six terms, columns " + ", ".join(V_TERMS)
                                          + ": ½ sᵀMs, the image and Cartesian potentials, the three estimates' (J)")
    eb = energy_balance(result, V)
    markers = getattr(s, "markers", 1)
    if markers > 1:  # issue #18: the one-point keys below are marker 1's (the tip's); the per-feature ones are added
        from .features import feature_summary, uncovered_per_feature
        from .markers import tip_view
        from .monitor import uncovered_markers

        unc_m = uncovered_markers(result)  # on the stacked log, before tip_view keeps marker 1's columns only
        unc_per = (None if unc_m is None or "sensor_why" not in log else
                   uncovered_per_feature(t, unc_m, log["sensor_why"], cfg["sim"]["dt"] * cfg["sim"]["log_every"]))

        result = tip_view(result)
        log = result.log
        seen = log["seen"] > 0
        # the same window as rms_error_last_period (the tip seen with w = 1 before the last period starts)
        per_feature = feature_summary(t, log["x_markers"], log["x_d_markers"], seen, log["w"], s.trajectory.period)
        if "seen_markers" in log:  # which marker the camera saw how often (a marker never seen: rfc.outcome)
            from .features import seen_fractions

            per_feature["seen_fraction_per_feature"] = seen_fractions(log["seen_markers"])
        if unc_per is not None:  # which marker made the steps the proof does not cover (spec section 9)
            per_feature["uncovered_per_feature"] = unc_per
    err = np.linalg.norm(log["x"] - log["x_d"], axis=1)
    period = s.trajectory.period
    full = np.flatnonzero(seen & (log["w"] >= 1.0 - 1e-12))
    t_full = float(t[full[0]]) if full.size else None
    rms_first = _rms_window(t, err, t_full, t_full + period) if t_full is not None and t_full + period <= t[-1] + 1e-9 else None
    rms_last = _rms_window(t, err, t[-1] - period, t[-1]) if t_full is not None and t[-1] - period >= t_full else None
    dV = np.diff(V)
    known = s.known
    eff = known.effort_limit
    vel = known.velocity_limit
    p0 = s.plant.kinematics(s.q0)[0]
    start_out = s.camera.distance_outside_footprint(p0, s.plane_point, s.plane_normal)
    entered = float(t[np.flatnonzero(seen)[0]]) if seen.any() else None
    # out of view (not a dropped, occluded or delayed frame: the sensor's why-not code, rfc.camera)
    out = (log["sensor_why"] == 1.0) if "sensor_why" in log else ~seen
    left = bool(entered is not None and np.any(out[np.flatnonzero(seen)[0]:]))
    mode = log["mode"].astype(int)
    finite = all(np.all(np.isfinite(log[k])) for k in ("q", "qd", "tau"))
    c = s.controller
    peak_tau = _peak_tau(result) if len(t) else None  # once (two keys read it; a pass over every logged τ)
    summary = {
        "name": cfg["name"],
        "start_outside_view": bool(not seen[0]) if len(seen) else None,
        "start_distance_outside_fov_m": float(start_out),
        "entered_view_s": entered,
        "left_view_after_entry": left,
        "w_reached_1_s": t_full,
        # the image unit of the image errors below (rms_error_*, final_error, max_error_*, tracked_rms): the
        # nominal camera's ("V" for the PSD, "px" for a pixel camera); before 2026-12-19 those keys ended in _V
        "unit": s.camera_nominal.unit,
        "image_half_width": float(s.camera_nominal.half_width),
        "tracked_rms": float(tracked_rms(s)),
        "rms_error_first_period": rms_first,
        "rms_error_last_period": rms_last,
        "final_error": float(err[-1]) if len(t) else None,
        "max_error_last_period": float(err[t >= t[-1] - period].max()) if rms_last is not None else None,
        "lyapunov_initial": float(V[0]) if len(V) else None,
        "lyapunov_final": float(V[-1]) if len(V) else None,
        "max_lyapunov_increase": float(dV.max()) if dV.size else 0.0,
        "max_lyapunov_increase_relative": float(dV.max() / V[0]) if dV.size and V[0] > 0 else None,
        "energy_residual": eb["energy_residual"],
        "energy_residual_max_step": eb["energy_residual_max_step"],
        "energy_residual_note": energy_residual_note(eb),
        "energy_dissipated": eb["dissipated"],
        "projection_energy": eb["projection_energy"],
        "euler_energy": eb["euler_energy"],
        "seek_energy": eb["seek_energy"],
        "designed": dict(cfg.get("_design") or {}),
        "preflight": s.preflight,
        "trajectory": s.trajectory.summary(),  # its kind, span, last period, the kernel table's fit error
        "seek": result.setup.controller.seek.summary() if result.setup.controller.seek is not None else None,
        "dead_zone_energy": eb.get("dead_zone_energy", 0.0),
        "dead_zone_mean_factor": float(np.mean(log["adapt_factor"][seen])) if "adapt_factor" in log and seen.any() else None,
        "projected_steps": int(np.count_nonzero(np.any(log["proj_k"] != 0, axis=1) | np.any(log["proj_z"] != 0, axis=1))),
        "theta_relative_change": {key: _relative_change(log[key]) for key in ("theta_d", "theta_k", "theta_z")},
        "reference": cfg["controller"]["reference"],
        "clock_final_s": float(log["clock"][-1]) if len(t) else None,
        "fade_final": float(log["fade"][-1]) if len(t) else None,
        "lyapunov_terms_initial": dict(zip(V_TERMS, map(float, terms[0]))) if len(V) else {},
        "lyapunov_terms_final": dict(zip(V_TERMS, map(float, terms[-1]))) if len(V) else {},
        "final_depth_estimate_m": float(log["Z_hat"][seen][-1]) if seen.any() else None,
        "final_true_depth_m": float(log["Z"][-1]) if len(t) else None,
        "initial_depth_estimate_m": float(np.atleast_1d(s.kin.Z_hat(s.q0, c.theta_z0))[0]),  # marker 1 for m > 1
        "true_tool_length_m": float(np.linalg.norm(s.truth.tool_offset)),
        "nominal_tool_length_m": float(np.linalg.norm(cfg["tool"]["nominal_offset"])),
        "preconditions": preconditions(result),
        "peak_torque_fraction": float(np.max(peak_tau / eff)) if len(t) else None,
        "peak_torque_fraction_per_joint": (peak_tau / eff).tolist() if len(t) else [],
        **joint_speed_summary(t, log["qd"], vel, getattr(known, "joint_names", [])),
        **joint_limit_margin_summary(_angles(known, log["q"]), known.angle_lower, known.angle_upper,
                                     getattr(known, "joint_names", [])),
        "saturation": bool(cfg["sim"]["saturate"]),
        "saturated_steps": int(np.sum(np.any(np.abs(log["tau_cmd"]) > eff, axis=1))) if cfg["sim"]["saturate"] else 0,
        "time_in_mode_s": {name: float(np.sum(mode == m) * cfg["sim"]["dt"] * cfg["sim"]["log_every"])
                           for m, name in ((0, "none"), (1, "cartesian_only"), (3, "both"), (2, "vision_only"))},
        "min_det_B": float(np.nanmin(log["det_B"])) if len(t) else None,
        "no_nan": bool(finite),
        "diverged": bool(result.error),
        "error": result.error,
        "sim_seconds": float(t[-1]) if len(t) else 0.0,
        "wall_seconds": float(result.wall_seconds),
        "loop": getattr(result, "loop", "python"),  # which loop ran it: "compiled" (rfc.compiled) or "python"
        "steps": int(result.steps),
        "dt": cfg["sim"]["dt"],
        "base_parameters": {"dynamic": int(len(c.theta_d)), "kinematic": int(len(c.theta_k)),
                            "depth": int(len(c.theta_z))},
        **prediction_summary(result, eb),
        "seed": cfg["sim"]["seed"],
        "rfc_version": __version__,
        "git_revision": git_revision(),
        "paper": cfg.get("paper", {}),
    }
    if markers > 1:
        summary["markers"] = markers
        summary.update(per_feature)
    from .outcome import classify

    outcome, when, reason = classify(result, summary)
    summary["outcome"] = outcome
    summary["outcome_time_s"] = when
    from .outcome import join_clause

    if summary["predicted_s"] > 0:
        reason = join_clause(reason, prediction_words(summary))
    if summary["joints_over_velocity_limit"]:
        reason = join_clause(reason, "; warning: " + joint_speed_warning(summary["joints_over_velocity_limit"]))
    over_tau = torque_warning(summary.get("peak_torque_fraction_per_joint") or [], getattr(known, "joint_names", []),
                              known.effort_limit, bool(cfg["sim"]["saturate"]))
    if over_tau:
        reason = join_clause(reason, "; warning: " + over_tau)
    summary["outcome_reason"] = reason
    false_s, first_s = precondition_false_s(result)
    summary["precondition_false_s"] = false_s
    summary["precondition_first_false_at_s"] = first_s
    return summary


#: What each precondition of the proof (spec section 6) says, for people.
PRECONDITIONS = {
    "P0": "the task region lies inside the external region for every desired position",
    "P1": "the reference region lies inside the task region",
    "P2": "the reference region is reached only with the flange inside its box",
    "P3": "the flange is inside its box only with the tip inside the external region",
    "P4": "the estimated depth stays > 0 and the estimated image Jacobian well conditioned",
    "P5": "N and n_E even, 0 < kappa < 1, every gain > 0, K_s and each L positive definite",
}


def precondition_false_s(result) -> tuple[dict, dict]:
    """For how long (s) each of P2–P4 was false along the run, and when it first was.

    Returns ``({"P2": s, "P3": s, "P4": s}, {"P2": t or None, ...})``. Each logged
    step counts ``dt · log_every``; the tests are those of
    :func:`rfc.monitor.preconditions` (P2: tip seen in the reference region with the
    flange outside the box; P3: flange in the box with the tip not seen inside the
    external region; P4: tip seen with Ẑ ≤ 0 or Ĵ's conditioning at or below
    ``sim.jacobian_tol``). A run that stopped early makes P4 false at its last step.
    """
    s = result.setup
    log = result.log
    t = log["t"]
    n = len(t)
    if n == 0:
        return {k: 0.0 for k in ("P2", "P3", "P4")}, {k: None for k in ("P2", "P3", "P4")}
    seen = log["seen"] > 0
    in_ref, in_box, in_ext = region_flags(result)
    with np.errstate(invalid="ignore"):
        bad4 = seen & ~((log["Z_hat"] > 0) & (log["cond_J"] > s.cfg["sim"]["jacobian_tol"]))
    if result.error:
        bad4[-1] = True
    step = s.cfg["sim"]["dt"] * s.cfg["sim"]["log_every"]
    out, first = {}, {}
    for key, bad in (("P2", in_ref & ~in_box), ("P3", in_box & ~in_ext), ("P4", bad4)):
        out[key] = float(np.count_nonzero(bad) * step)
        first[key] = float(t[np.flatnonzero(bad)[0]]) if bad.any() else None
    return out, first


def _clean(o):
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, np.generic):
        return _clean(o.item())
    return o


def new_run_dir(parent: str | Path, name: str) -> Path:
    """A folder name under ``parent`` that does not exist yet: NAME-YYYYmmdd-HHMMSS[-k]."""
    parent = Path(parent)
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    k = 0
    while True:
        p = parent / (f"{name}-{stamp}" + (f"-{k}" if k else ""))
        if not p.exists():
            return p
        k += 1


#: The file written last into a run folder, just before it is renamed into place: a
#: folder without it is not a complete run (``rfc view`` and :class:`LoadedRun` refuse it).
MARKER = ".complete"
_PARTIAL = re.compile(r"^\.(?P<name>.+)\.(?P<kind>tmp|old|probe)-(?:(?P<pid>\d+)-)?")


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc)


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # exists, owned by someone else
        return True
    return True


def partial_siblings(target: str | Path) -> list[Path]:
    """Leftover temporary folders of runs named like ``target`` (``.NAME.tmp-*``, ``.NAME.old-*``).

    They stay behind only when a process was killed with SIGKILL (or lost its power)
    while writing that run; they are never runs.
    """
    target = Path(target)
    try:
        return sorted(p for p in target.parent.glob(f".{glob.escape(target.name)}.*-*")
                      if _PARTIAL.match(p.name) and _PARTIAL.match(p.name)["name"] == target.name)
    except OSError:
        return []


def _owner(p: Path) -> int | None:
    m = _PARTIAL.match(p.name)
    return int(m["pid"]) if m and m["pid"] else None


@contextlib.contextmanager
def _signals_deferred():
    """Hold Ctrl-C and SIGTERM back for a few system calls (in the main thread).

    A signal that arrives meanwhile is delivered, to the handler that was in place,
    when the block ends, so a rename and its marker are never torn apart.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    sigs = [signal.SIGINT, signal.SIGTERM]
    old = {}
    for sg in sigs:
        old[sg] = signal.signal(sg, lambda signum, frame: got.append(signum))
    try:
        yield
    finally:
        for sg in sigs:
            signal.signal(sg, old[sg])
        for signum in got[:1]:
            h = old[signum]
            if callable(h):
                h(signum, None)
            elif h == signal.SIG_DFL:
                os.kill(os.getpid(), signum)


def mark_complete(folder: str | Path) -> None:
    """Write the completion marker: the names and sizes of every file, as the last file."""
    folder = Path(folder)
    files = {str(p.relative_to(folder)): p.stat().st_size for p in sorted(folder.rglob("*"))
             if p.is_file() and p.name != MARKER}
    body = {"rfc_version": __version__, "completed": _dt.datetime.now().isoformat(timespec="seconds"),
            "files": files}
    tmp = folder / (MARKER + ".tmp")
    with open(tmp, "w") as fh:
        fh.write(json.dumps(body, indent=1) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, folder / MARKER)


def check_complete(folder: str | Path) -> None:
    """Raise :class:`IncompleteRunError` unless ``folder`` is a whole run written by rfc."""
    folder = Path(folder)
    m = _PARTIAL.match(folder.name)
    if m:
        raise IncompleteRunError(folder, f"it is the temporary folder of a run named '{m['name']}' that was "
                                 "killed before it finished (rfc writes a run into .NAME.tmp-* and renames "
                                 "it to NAME as its last step); it holds no usable run: delete it")
    if not folder.exists():
        extra = partial_siblings(folder)
        hint = (f"; an interrupted run of that name left {', '.join(p.name for p in extra)} (not a run)"
                if extra else "")
        raise IncompleteRunError(folder, "no such folder" + hint)
    if not folder.is_dir():
        raise IncompleteRunError(folder, "it is a file, not a folder")
    core = [f for f in ("config.toml", "log.npz", "summary.json") if not (folder / f).is_file()]
    marker = folder / MARKER
    if not marker.is_file():
        what = f"missing {', '.join(core)}; " if core else ""
        raise IncompleteRunError(folder, f"{what}it has no completion marker '{MARKER}' (rfc writes it last, "
                                 "so the run was interrupted before it finished, or the folder was not written "
                                 "by rfc run/paper): run it again")
    try:
        files = json.loads(marker.read_text())["files"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise IncompleteRunError(folder, f"its completion marker '{MARKER}' is unreadable ({exc})") from None
    for name, size in files.items():
        p = folder / name
        if not p.is_file():
            raise IncompleteRunError(folder, f"'{name}' was written with the run but is missing now")
        if p.stat().st_size != size:
            raise IncompleteRunError(folder, f"'{name}' has {p.stat().st_size} bytes, the run wrote {size}")
    if core:
        raise IncompleteRunError(folder, f"missing {', '.join(core)}")


class RunFolder:
    """Context manager: files go to a temporary sibling renamed to ``target`` on success.

    * Construction checks everything that can be checked before a run is spent: an
      existing ``target`` is refused unless ``overwrite`` (and even then only a run
      folder or an empty folder is replaced, never another kind of folder or a file);
      a leftover ``.NAME.tmp-*`` of a killed run is explained (``overwrite`` clears it);
      the parent folder is made writable-tested with a probe folder.
    * The block writes into ``.NAME.tmp-PID-XXXX`` beside the target. On success the
      completion marker (:data:`MARKER`) is written last and the folder renamed into
      place; an existing target is replaced only then.
    * On any exception, Ctrl-C or SIGTERM the temporary folder is removed, so a folder
      under the final name is always complete. ``removed`` then lists what was
      deleted (also set on a :class:`rfc.errors.Interrupted` as ``removed``).

    Every ``OSError`` becomes an :class:`rfc.errors.OutputError` with the path and
    the operating system's reason.
    """

    def __init__(self, target: str | Path, overwrite: bool = False):
        self.target = Path(target)
        self.overwrite = overwrite
        self.removed: list[str] = []
        self.tmp: Path | None = None
        t = self.target
        if t.name in ("", ".", ".."):
            raise OutputError(t, "a run folder needs a name of its own (not '.', '..' or a root)")
        if _PARTIAL.match(t.name):
            raise OutputError(t, "names like .NAME.tmp-* and .NAME.old-* are rfc's temporary folders")
        if t.is_symlink() or t.exists():
            self._check_replaceable()
        self._stale = []
        for p in partial_siblings(t):
            pid = _owner(p)
            if pid is not None and _pid_alive(pid):
                raise OutputError(t, f"another rfc process (pid {pid}) is writing a run of that name now, "
                                  f"into '{p}'", "wait for it or choose another --out")
            self._stale.append(p)
        if self._stale and not overwrite:
            raise OutputError(t, "a run of that name was killed before it finished and left "
                              + ", ".join(f"'{p}'" for p in self._stale)
                              + " (a temporary folder, not a run)",
                              "delete it, choose another --out, or pass --overwrite to clear it")
        self._probe()

    def _check_replaceable(self) -> None:
        t = self.target
        if not t.is_dir():
            raise OutputError(t, "it exists and is not a folder (a file is in the way)",
                              "choose another --out")
        if not self.overwrite:
            raise OutputError(t, "the folder already exists; rfc never overwrites a run unasked",
                              "choose another --out or pass --overwrite")
        try:
            names = {p.name for p in t.iterdir()}
        except OSError as exc:
            raise OutputError(t, _reason(exc)) from None
        if names and MARKER not in names and not {"config.toml", "summary.json"} <= names:
            raise OutputError(t, "it exists and is not a run folder (no config.toml and summary.json); "
                              "--overwrite replaces only run folders", "choose another --out")

    def _probe(self) -> None:
        """Make sure a folder can be created beside the target (before the run is spent)."""
        parent = self.target.parent
        anc = parent
        while not anc.exists() and not anc.is_symlink() and anc != anc.parent:
            anc = anc.parent
        if not anc.is_dir():
            raise OutputError(self.target, f"'{anc}' is a file, not a folder")
        try:
            d = tempfile.mkdtemp(prefix=f".{self.target.name}.probe-", dir=anc)
            os.rmdir(d)
        except OSError as exc:
            kernel = str(anc.resolve()).split("/")[1:2] in (["proc"], ["sys"], ["dev"])
            raise OutputError(self.target, f"no folder can be created in '{anc}' ({_reason(exc)}"
                              + ("; it is a kernel file system, not storage" if kernel else "") + ")",
                              "choose another --out") from None

    def __enter__(self) -> Path:
        try:
            self.target.parent.mkdir(parents=True, exist_ok=True)
            self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.tmp-{os.getpid()}-",
                                             dir=self.target.parent))
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(self.tmp, 0o777 & ~umask)  # mkdtemp makes it 0700; a run folder is an ordinary folder
        except OSError as exc:
            raise OutputError(exc.filename or self.target.parent, _reason(exc)) from None
        return self.tmp

    def _discard(self) -> None:
        if self.tmp is not None and self.tmp.exists():
            with _signals_deferred():
                shutil.rmtree(self.tmp, ignore_errors=True)
            self.removed.append(str(self.tmp))

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            self._discard()
            intr = interrupt_cause(exc)  # also one wrapped by Python (a RuntimeError from __set_name__)
            if intr is not None:
                removed = getattr(intr, "removed", None)
                if isinstance(removed, list):
                    removed.extend(self.removed)
                else:
                    try:
                        intr.removed = list(self.removed)
                    except AttributeError:  # pragma: no cover
                        pass
            if isinstance(exc, OSError):
                raise OutputError(exc.filename or self.target, _reason(exc),
                                  "nothing was written under the final name") from exc
            return False
        try:
            with _signals_deferred():
                self._finish()
        except BaseException as e:
            self._discard()
            if isinstance(e, OSError):
                raise OutputError(e.filename or self.target, _reason(e),
                                  "nothing was written under the final name") from e
            raise
        return False

    def _finish(self) -> None:
        mark_complete(self.tmp)
        for p in self._stale:
            shutil.rmtree(p, ignore_errors=True)
            self.removed.append(str(p))
        t = self.target
        if t.exists() or t.is_symlink():
            if not self.overwrite:
                raise OutputError(t, "the folder appeared while the run was going; the new run was not written")
            old = t.with_name(f".{t.name}.old-{os.getpid()}-{os.urandom(3).hex()}")
            os.rename(t, old)
            os.rename(self.tmp, t)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(self.tmp, t)
        self.tmp = None


def write_json(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(_clean(obj), indent=2) + "\n")
    os.replace(tmp, path)


def config_text(cfg: dict) -> str:
    """The effective config (defaults filled in, overrides applied) as TOML."""
    import tomli_w

    def unset_dropped(d):  # an optional key left unset is None, which TOML cannot write: leave it out
        return {k: unset_dropped(v) if isinstance(v, dict) else v for k, v in d.items() if v is not None}

    head = f"# effective config of this run (rfc {__version__}); source: {cfg.get('_source') or '<in memory>'}\n"
    designed = cfg.get("_design") or {}
    if designed:
        head += "# designed from nominal knowledge (\"auto\", rfc.design): " + ", ".join(sorted(designed)) + "\n"
    return head + tomli_w.dumps(unset_dropped({k: v for k, v in cfg.items() if not k.startswith("_")}))


#: a saved log keeps at most about this many samples unless the full log is asked for
SAVED_SAMPLES = 6000


def saved_indices(log: dict, samples: int = SAVED_SAMPLES) -> np.ndarray:
    """The logged steps a saved log keeps: every k-th (k = ⌈n/samples⌉) plus every event.

    Events are the first and the last step, every step where ``seen`` changes (so the
    entry and exit times are exact), and the first step with w = 1.
    """
    n = len(log["t"])
    k = max(1, -(-n // samples))
    keep = np.zeros(n, dtype=bool)
    keep[::k] = True
    if n:
        keep[[0, n - 1]] = True
        seen = log["seen"] > 0
        change = np.flatnonzero(np.diff(seen.astype(int)) != 0)
        keep[change] = True
        keep[change + 1] = True
        full = np.flatnonzero(log["w"] >= 1.0 - 1e-12)
        if full.size:
            keep[full[0]] = True
    return np.flatnonzero(keep)


def saved_log(log: dict, full: bool = False) -> dict:
    """What ``log.npz`` holds: the log at :func:`saved_indices`, time in float64 and every
    other signal in float32 (about 1.5 MB for a 60 s run at 1 kHz), or the whole log in
    float64 with ``full``. Every figure and the scene draw from either; the summary is
    computed from the whole log in memory before it is saved."""
    if full:
        return dict(log)
    idx = saved_indices(log)
    return {key: (val[idx] if key == "t" else val[idx].astype(np.float32)) for key, val in log.items()}


def write_run(folder: Path, result, summary: dict, full_log: bool = False) -> None:
    """config.toml, log.npz (:func:`saved_log`) and summary.json of one run into ``folder`` (already temporary)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.toml").write_text(config_text(result.setup.cfg))
    saved = saved_log(result.log, full=full_log)
    np.savez_compressed(folder / "log.npz", **saved)
    desc = getattr(result, "descriptions", None) or {}
    write_json(folder / "descriptions.json", {k: desc[k] for k in saved if k in desc})
    write_json(folder / "summary.json", summary)


class OutputWarning(UserWarning):
    """A figure or the scene of a finished run could not be written (the run itself is kept)."""


def note_output_failures(folder: Path | None, summary: dict, failures: dict) -> None:
    """Record the files of a run that failed after it was simulated (issue #17, item 2).

    Each failure is warned about (:class:`OutputWarning`, naming the file and why); with
    ``folder`` the summary gets ``output_failures`` (file name -> reason, merged with any
    recorded before) and ``folder/summary.json`` is rewritten atomically. Nothing is done
    when ``failures`` is empty.
    """
    import warnings

    if not failures:
        return
    for name, why in failures.items():
        warnings.warn(f"{name} was not written: {why} (the run, its log and summary are kept)",
                      OutputWarning, stacklevel=3)
    summary["output_failures"] = {**(summary.get("output_failures") or {}), **failures}
    if folder is not None:
        write_json(Path(folder) / "summary.json", summary)


class LoadedRun:
    """A run folder read back: ``setup`` (rebuilt from its config.toml), ``log``, ``summary``, and
    ``descriptions`` (what each signal of ``log`` is, with its unit: descriptions.json; {} for older folders)."""

    def __init__(self, folder: str | Path):
        from .config import load
        from .setup import build

        self.folder = Path(folder)
        check_complete(self.folder)
        self.cfg = load(self.folder / "config.toml")
        self.setup = build(self.cfg)
        with np.load(self.folder / "log.npz") as z:
            self.log = {k: z[k] for k in z.files}
        d = self.folder / "descriptions.json"  # what each logged signal is, with its unit (absent before 2026-12-20)
        self.descriptions = json.loads(d.read_text()) if d.is_file() else {}
        self.summary = json.loads((self.folder / "summary.json").read_text())
