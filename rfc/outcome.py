"""The named outcome of a run (issue #7, item 4): what happened, when, and one sentence why.

Every run ends with one of

* ``tracked``: RMS image error ≤ 0.01 V (:data:`TRACKED_RMS`) over the last period of
  the trajectory; for another camera the same fraction of its sensor's half-width, 0.2 %
  (:func:`tracked_rms`: 0.64 px for a 640 px wide image); and also at most
  :data:`TRACKED_FRACTION` = 0.25 × the trajectory's extent max|x_v| (a circle's radius), so that
  "tracked" means the tip follows the trajectory: a 0.01 V circle tracked to 0.0088 V is not tracked
  (issue #16, item 5). The relative bound binds only for extents below 0.04 V (0.01 / 0.25); a
  set-point (extent 0) keeps the absolute bound alone. A finite trajectory (waypoints, a
  table, a set-point) has no period: "the last period" is then its window, its duration (at
  least 5 s), and the sentences say so (:func:`_window_words`). With m > 1 markers every marker's RMS
  (``rms_error_last_period_per_feature``) must be within the bound, not only marker 1's (the tip's);
* ``diverged``: the simulator stopped it (NaN or a joint speed above the bound);
* ``stopped``: the controller stopped it (a guard: det B of the paper's law, a
  near-singular Ĵ or a non-positive Ẑ); its time is said once, and with m > 1 the markers seen at fewer
  than :data:`RARELY_SEEN` of the logged steps are named first (a near-singular Ĵ of the others is then
  the seen subset's, :func:`_stopped_text`);
* ``torque_limit``: a commanded torque was not finite or above ``sim.torque_limit_factor`` × the
  URDF's effort limit; the step was refused (issue #16);
* ``never_entered``: the camera never saw the tip;
* ``left_view``: the tip was seen, and is out of view at the end;
* ``too_short``: the tip is in view at the end, but the run ended before one whole
  period of the trajectory had passed since w reached 1 (or, when w never did, since
  the tip entered the view): the run cannot be judged yet; the sentence gives the RMS
  image error so far and what acts (issue #17, item 5);
* ``stalled``: the tip is in view at the end, at least one whole period was tracked,
  and the RMS error over the last period is above :func:`tracked_rms`, or w never
  reached 1 in more than a period in view: the run stopped moving onto the trajectory
  (the sentence says where the tip is, which terms act, and since when it sits there).

:func:`classify` tests them in this order: an error (diverged, stopped), never seen,
tracked, out of view at the end, too short, stalled.

:func:`classify` reads only the log and the summary numbers; it is called by
:func:`rfc.results.summarize`.
"""

from __future__ import annotations

import re

import numpy as np

#: every outcome word, one a line (other outcomes are added here; rfc.sweep and the CLI read this tuple)
OUTCOMES = (
    "tracked",
    "never_entered",
    "too_short",
    "stalled",
    "left_view",
    "diverged",
    "stopped",
    "torque_limit",
)
TRACKED_RMS = 0.01  # V: "tracked" means an RMS image error at most this over the last period (PSD)
#: a stalled run on a moving trajectory whose tip is within the bound at the end is said to be "on its target" (with
#: how much longer a run must be to judge it so) only when it has been within it for at least this fraction of
#: the window; a shorter stretch is an error that swings with the path (newcomer #15's F2: 1.7 s of a 31 s window)
ON_TARGET_FRACTION = 0.5
#: ... and at most this fraction of the trajectory's extent max|x_v| (a circle's radius; 0: a set-point, no bound)
TRACKED_FRACTION = 0.25
#: The stalled tip's "where it sits": within this of its final image position (V; × the image scale)
SETTLED_V = 0.05
#: m > 1 markers: a marker seen (measured and inside the external region) at fewer than this fraction of the logged
#: steps is "rarely seen" and named in a stopped or not-tracked run's sentence (``seen_fraction_per_feature``)
RARELY_SEEN = 0.05


def image_unit(setup) -> tuple[str, float]:
    """(the image unit's name, the image scale) of a run's nominal camera: ("V", 1.0) for the PSD,
    ("px", half-width / 5 V) for a pixel camera (:attr:`rfc.camera.PinholeCamera.image_scale`)."""
    cam = getattr(setup, "camera_nominal", None)
    return str(getattr(cam, "unit", "V")), float(getattr(cam, "image_scale", 1.0))


def trajectory_extent(setup) -> float:
    """The trajectory's extent max|x_v| (image units; a circle's radius, 0 for a set-point or none known)."""
    ext = getattr(getattr(setup, "trajectory", None), "extent", 0.0)
    try:
        ext = float(ext)
    except (TypeError, ValueError):
        return 0.0
    return ext if np.isfinite(ext) and ext > 0.0 else 0.0


def tracked_rms(setup) -> float:
    """The RMS image error (image units) at most which a run is "tracked": :data:`TRACKED_RMS` × the nominal
    camera's image scale (0.01 V for the PSD, exactly; 0.2 % of the half-width for any camera), and at most
    :data:`TRACKED_FRACTION` × the trajectory's extent when it has one (:func:`trajectory_extent`: a
    trajectory smaller than 0.04 V is judged against its own size; a set-point by the absolute bound)."""
    thr = TRACKED_RMS * image_unit(setup)[1]
    ext = trajectory_extent(setup)
    return min(thr, TRACKED_FRACTION * ext) if ext > 0.0 else thr


def _size_words(setup, rms: float, unit: str) -> str:
    """The sentence of a run not tracked because its RMS is above :data:`TRACKED_FRACTION` × the extent
    while below the absolute bound ("" when the absolute bound is the one exceeded)."""
    ext = trajectory_extent(setup)
    if not ext > 0.0 or not rms > TRACKED_FRACTION * ext:
        return ""
    kind = str(getattr(setup.trajectory, "kind", ""))
    shape, size = ("circle", "radius") if kind == "circle" else ("trajectory", "extent max|x_v|")
    return (f" The tip does not follow the {shape}: RMS {rms / ext:.3g} × its {size} {ext:.3g} {unit}, above the "
            f"{TRACKED_FRACTION:g} × {size} a run must reach to be tracked (rfc.outcome.TRACKED_FRACTION).")


def _where(setup, x) -> str:
    reg = setup.regions
    if reg.f_Er(x) <= 0:
        return "inside the reference region"
    if reg.f_E(x) < 0:
        return "inside the external region, outside the reference region"
    return "in view but outside the external region, where the image potentials are flat"


def measurement_losses(result) -> list[tuple[float, float, str]]:
    """The losses of the measurement longer than the controller's hold time ``hold_s`` after the tip was
    first seen, from the logged ``sensor_why``: (start s, length s, why) each, why the most frequent
    reason of the stretch (:data:`rfc.sensor.WHY_NAMES`: out of view, dropped, occluded, ...)."""
    from .sensor import WHY_NAMES

    log = result.log
    if "sensor_why" not in log or not len(log["t"]):
        return []
    t = np.asarray(log["t"], float)
    why = np.asarray(log["sensor_why"], float)
    seen = np.flatnonzero(np.asarray(log["seen"]) > 0)
    if not seen.size:
        return []
    dt = float(result.setup.cfg["sim"]["dt"]) * int(result.setup.cfg["sim"]["log_every"])
    hold = float(result.setup.controller.hold_s)
    lost = why != 0.0
    lost[:seen[0]] = False  # before the first measurement the tip was not yet found: not a loss
    edges = np.diff(np.concatenate([[0], lost.astype(int), [0]]))
    out = []
    for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
        length = (b - a) * dt
        if length > hold + 1e-12:
            codes, counts = np.unique(why[a:b].astype(int), return_counts=True)
            c = int(codes[np.argmax(counts)])
            out.append((float(t[a]), float(length), WHY_NAMES[c] if 0 <= c < len(WHY_NAMES) else f"why {c}"))
    return out


def _losses_text(result) -> str:
    """The clause of the sentence on the losses of :func:`measurement_losses` ("" when there are none)."""
    losses = measurement_losses(result)
    if not losses:
        return ""
    t_end = float(result.log["t"][-1])
    start, length, why = max(losses, key=lambda x: x[1])
    dt = float(result.setup.cfg["sim"]["dt"]) * int(result.setup.cfg["sim"]["log_every"])
    until = "until the end" if start + length >= t_end + dt - 1e-9 else "then measured again"
    hold = f"the hold time hold_s = {result.setup.controller.hold_s:.3g} s"
    what = f"{length:.3g} s from t = {start:.3g} s ({why}; {until})"
    if len(losses) > 1:
        return f"; the measurement was lost {len(losses)} times for longer than {hold}, the longest {what}"
    return f"; the measurement was lost for {what}, longer than {hold}"


def classify(result, summary: dict) -> tuple[str, float | None, str]:
    """(outcome, time in s or None, one sentence) for a finished or stopped run; when the tip was seen and
    the run was not stopped, the sentence also names the losses of the measurement longer than the hold
    time (:func:`measurement_losses`)."""
    outcome, when, reason = _classify(result, summary)
    if outcome in ("tracked", "left_view", "too_short", "stalled"):
        reason = join_clause(reason, _losses_text(result))
    if outcome != "tracked":
        first = occluded_text(result)
        if first:  # the cause first, then the symptoms (issue #16)
            reason = first + "; " + reason
    return outcome, when, join_clause(reason, uncovered_text(summary))


def uncovered_text(summary: dict) -> str:
    """m > 1 markers: the clause naming each marker that was on the sensor without being measured, for how long,
    from when and why (``uncovered_per_feature``), the steps the convergence proof does not cover with a partial
    view (spec section 9, docs/theory.md), with their Σρ (``uncovered_energy``); "" when there are none."""
    per = summary.get("uncovered_per_feature")
    if not isinstance(per, (list, tuple)):
        return ""
    parts = [f"marker {a + 1} for {u['s']:.3g} s from t = {u['from_s']:.3g} s ({u['why']})"
             for a, u in enumerate(per) if isinstance(u, dict) and u.get("s", 0.0) > 0.0 and u.get("from_s") is not None]
    if not parts:
        return ""
    steps = summary.get("uncovered_steps")
    energy = summary.get("uncovered_energy")
    tail = "" if steps is None else (f": {steps} steps" + (f" (their energy residual {energy:.3g} is reported apart "
                                                            "as uncovered_energy)" if energy is not None else ""))
    return ("; the proof does not cover the steps with a marker on the sensor but not measured, "
            + ", ".join(parts) + tail)


def join_clause(reason: str, clause: str) -> str:
    """``reason`` followed by ``clause`` ("; ..."), without a full stop before the semicolon (".;", issue #16)."""
    if not clause:
        return reason
    if clause.startswith(";") and reason.endswith("."):
        reason = reason[:-1]
    return reason + clause


def occluded_text(result) -> str:
    """When the tip spent most of the last period (the judged window) occluded: a clause naming how long and
    which of ``camera.sensor.occluders`` held it (the one holding the logged true image most often), else ""."""
    log = result.log
    if "sensor_why" not in log or not len(log["t"]):
        return ""
    from .sensor import WHY_NAMES

    t = np.asarray(log["t"], float)
    W = float(result.setup.trajectory.period)
    last = t >= t[-1] - W - 1e-12
    occ = np.asarray(log["sensor_why"], float)[last] == float(WHY_NAMES.index("occluded"))
    frac = float(np.mean(occ)) if occ.size else 0.0
    if frac <= 0.5:
        return ""
    rects = result.setup.cfg["camera"]["sensor"].get("occluders") or []
    which = ""
    if rects and "x" in log:
        x = np.asarray(log["x"], float)[last][occ][:, :2]
        tl = t[last][occ]
        counts = []
        for r in rects:
            r = [float(a) for a in r]
            on = (x[:, 0] >= r[0]) & (x[:, 0] <= r[2]) & (x[:, 1] >= r[1]) & (x[:, 1] <= r[3])
            if len(r) == 6:
                on &= (tl >= r[4]) & (tl < r[5])
            counts.append(int(on.sum()))
        if max(counts) > 0:
            i = int(np.argmax(counts))
            which = f" by camera.sensor.occluders[{i}] = {[float(a) for a in rects[i]]}"
    return (f"the tip was occluded{which} for {100 * frac:.0f} % of the last {W:.3g} s: an occluder on the desired "
            "path x_d parks the tip where it is not measured (rfc check warns of it; move the occluder or the "
            "trajectory)")


def _window_words(result) -> tuple[str, str, str]:
    """(the judged window as a noun phrase, "over ..." for the RMS, a clause on the trajectory's end) of the
    run's trajectory (:attr:`rfc.trajectory.CompiledTrajectory.period`, the window of "the last period"):
    a periodic one is judged over its last period; a finite one (waypoints, a table, a set-point: it holds
    its end point after its duration) over its last D s, D its duration (at least
    :data:`rfc.trajectory.MIN_WINDOW_S`), which is no period; an open-ended one over its last
    MIN_WINDOW_S s. The clause says when a finite trajectory's motion ended on the run's clock ("" when it
    has not, or for the others)."""
    traj = result.setup.trajectory
    W = float(traj.period)
    if getattr(traj, "periodic", True):
        return f"one whole period ({W:.3g} s)", "over the last period", ""
    if getattr(traj, "open_ended", False):
        return (f"one whole window ({W:.3g} s: an open-ended trajectory is judged over its last {W:.3g} s)",
                f"over the last {W:.3g} s (an open-ended trajectory's window)", "")
    D = float(getattr(traj, "duration", None) or 0.0)
    what = (f"the trajectory's duration {D:.3g} s" if D >= W - 1e-9 else
            f"at least {W:.3g} s: the trajectory's duration is {D:.3g} s")
    log = result.log
    end = ""
    if "clock" in log and len(log["t"]) and D > 0:
        done = np.flatnonzero(np.asarray(log["clock"], float) >= D - 1e-9)
        if done.size:
            end = (f"; the trajectory's motion ended at t = {float(log['t'][done[0]]):.3g} s (its clock reached its "
                   f"duration, {D:.3g} s), and its end point is held after it")
    return (f"one whole window ({W:.3g} s, {what}: a finite trajectory is judged over it, not over a period)",
            f"over the last {W:.3g} s ({what}; a finite trajectory has no period)", end)


def _bounds_words(setup) -> tuple[str, str]:
    """(which bounds the seek's tour came from, where the truth then lies) for the never_entered sentence:
    the declared [uncertainty] bounds, or the default ones (rfc.design.DEFAULT_BOUNDS) for the keys left out."""
    designed = (getattr(setup, "cfg", None) or {}).get("_design", {}) or {}
    n_def = sum(1 for k in designed if str(k).startswith("uncertainty."))
    if not n_def:
        return "the declared bounds", "the [uncertainty] bounds"
    from .design import DEFAULT_BOUNDS

    return (("the default bounds (no [uncertainty] table)" if n_def >= len(DEFAULT_BOUNDS) else
             f"the bounds ({n_def} of them defaults, the rest declared)"),
            "those bounds (declare wider ones in [uncertainty])")


def _worst_feature(summary: dict) -> tuple[int, float] | None:
    """(index, RMS) of the marker with the largest RMS over the last period (``rms_error_last_period_per_feature``,
    m > 1; a marker without a finite value counts as infinite), or None for one point."""
    per = summary.get("rms_error_last_period_per_feature")
    if not isinstance(per, (list, tuple)) or len(per) < 2:
        return None
    vals = [float(v) if v is not None and np.isfinite(v) else np.inf for v in per]
    a = int(np.argmax(vals))
    return a, vals[a]


def rarely_seen(summary: dict) -> list[tuple[int, float]]:
    """(index, fraction) of every marker seen at fewer than :data:`RARELY_SEEN` of the logged steps (m > 1, from
    ``seen_fraction_per_feature``), [] for one point or when every marker was seen often enough."""
    fr = summary.get("seen_fraction_per_feature")
    if not isinstance(fr, (list, tuple)) or len(fr) < 2:
        return []
    return [(a, float(f)) for a, f in enumerate(fr) if f is not None and float(f) < RARELY_SEEN]


def _marker_list(idx) -> str:
    idx = [int(a) + 1 for a in idx]
    return ("marker " if len(idx) == 1 else "markers ") + ", ".join(map(str, idx))


def _rarely_seen_words(rare: list[tuple[int, float]]) -> str:
    """"marker 3 was never seen (0 % of the run)" / "markers 2, 3 were seen only 1 %, 0 % of the run" ..."""
    never = all(f == 0.0 for _, f in rare)
    verb = "was" if len(rare) == 1 else "were"
    pct = ", ".join(f"{100 * f:.2g} %" for _, f in rare)
    if never:
        return f"{_marker_list([a for a, _ in rare])} {verb} never seen (0 % of the run)"
    return (f"{_marker_list([a for a, _ in rare])} {verb} seen only {pct} of the run (< {100 * RARELY_SEEN:g} %, "
            "rfc.outcome.RARELY_SEEN)")


_DOUBLE_TIME = re.compile(r"^(controller stopped at t = ([0-9.eE+-]+) s): t = \2 s: ")
_SINGULAR_SET = re.compile(r"image Jacobian of markers? ([0-9, ]+) is near-singular")


def _stopped_text(err: str, summary: dict) -> str:
    """The sentence of a stopped run: the controller's error, its time said once ("controller stopped at t = 14.2120
    s: t = 14.2120 s: ..." of rfc.simulation's wrapper and the law's own prefix), and with m > 1 markers first the
    markers never or rarely seen (:func:`rarely_seen`): a near-singular Ĵ of the other markers is then the Ĵ of
    the seen subset, which the stacked projection (it acts with every marker seen) does not keep from rank loss."""
    err = _DOUBLE_TIME.sub(r"\1: ", err)
    rare = rarely_seen(summary)
    if not rare:
        return err
    cause = _rarely_seen_words(rare)
    m = _SINGULAR_SET.search(err)
    if m:
        P = [int(a) - 1 for a in m.group(1).replace(" ", "").split(",") if a]
        rare_idx = {a for a, _ in rare}
        if not rare_idx & set(P):
            cause += (f", so the law ran on {_marker_list(P)} alone and it is the Ĵ of that seen subset that lost "
                      "rank (the stacked projection keeps Ĵ from rank loss only while every marker is seen): check "
                      f"{_marker_list(sorted(rare_idx))}'s offset in tool.true_markers / tool.nominal_markers "
                      "against the camera's view")
    head, sep, rest = err.partition(": ")
    return f"{head}: {cause}; {rest}" if sep and head.startswith("controller stopped at") else f"{cause}; {err}"


def _failing_markers(summary: dict, thr: float) -> list[tuple[int, float]]:
    """(index, RMS) of every marker whose RMS over the last period is above ``thr`` (m > 1; a marker without a
    finite value counts as infinite), [] for one point or without per-feature values."""
    per = summary.get("rms_error_last_period_per_feature")
    if not isinstance(per, (list, tuple)) or len(per) < 2:
        return []
    vals = [float(v) if v is not None and np.isfinite(v) else np.inf for v in per]
    return [(a, v) for a, v in enumerate(vals) if v > thr]


def _classify(result, summary: dict) -> tuple[str, float | None, str]:
    """(outcome, time in s or None, one sentence) of :func:`classify`, without the losses."""
    log = result.log
    t = log["t"]
    err = result.error or ""
    t_end = float(t[-1]) if len(t) else 0.0
    if err.startswith("diverged"):
        return "diverged", t_end, err
    if err.startswith("torque_limit"):
        return "torque_limit", t_end, err
    if err:
        return "stopped", t_end, _stopped_text(err, summary)
    seen = log["seen"] > 0
    if not seen.any():
        d = summary.get("start_distance_outside_fov_m")
        r = log["r"][-1] if len(t) else None
        box = result.setup.box
        in_box = r is not None and box.contains(r)
        sk = summary.get("seek") or {}
        if sk.get("state") == "exhausted":
            which, fix = _bounds_words(result.setup)
            seek = (f"; the seek visited all {sk['positions']} flange positions {which} allow "
                    f"({sk['path_m']:.3g} m of box travel, exhausted at {sk['exhausted_s']:.3g} s), so the truth "
                    f"lies outside {fix} or the start is too far")
        elif sk.get("state") in ("settling", "moving") and sk.get("positions"):  # a tour of 0 positions is no seek
            seek = (f"; the seek was still under way at the end ({sk['visited']} of {sk['positions']} positions "
                    "visited): a longer run may find the tip")
        else:
            seek = ""
        return "never_entered", t_end, (
            f"the camera never saw the tip in {t_end:.3g} s (it started {d:.3g} m outside the view); at the end the "
            f"flange is {'inside' if in_box else 'outside'} its Cartesian box"
            + ((", so the box does not put the tip in view: the box or the nominal camera is off" if in_box else
                ", still on its way or held back") if not seek else "") + seek)
    unit, scale = image_unit(result.setup)
    thr = tracked_rms(result.setup)
    rms = summary.get("rms_error_last_period")
    window, over, ended = _window_words(result)
    worst = _worst_feature(summary)  # m > 1 markers: every marker must track, not only marker 1 (the tip)
    if rms is not None and rms <= thr and (worst is None or worst[1] <= thr):
        every = "" if worst is None else f", every marker's ≤ {worst[1]:.3g} {unit} (the worst, marker {worst[0] + 1})"
        return "tracked", summary.get("w_reached_1_s"), (
            f"RMS image error {rms:.3g} {unit} {over} (≤ {thr:.3g} {unit}){every}; tracking since w reached 1 at "
            f"{summary.get('w_reached_1_s'):.3g} s" + ended)
    # out of view at the end: the sensor's why-not code says "out of view" (a dropped, occluded or
    # still-delayed last frame is not the tip leaving the view)
    out_at_end = (log["sensor_why"][-1] == 1.0) if "sensor_why" in log else not seen[-1]
    if out_at_end:
        last = float(t[np.flatnonzero(seen)[-1]])
        return "left_view", last, (
            f"the tip was last seen at {last:.3g} s and is out of view at the end ({t_end:.3g} s)"
            + ("" if rms is None else f"; RMS error {over} {rms:.3g} {unit}"))
    x = log["x"][-1]
    xd = log["x_d"][-1]
    mode = int(log["mode"][-1])
    period = result.setup.trajectory.period
    w1 = summary.get("w_reached_1_s")
    entered = summary.get("entered_view_s")
    since_t = w1 if w1 is not None else (entered if entered is not None else float(t[0]))
    where = f"at the end the tip is {_where(result.setup, x)}, {np.linalg.norm(x - xd):.3g} {unit} from x_d"
    # too short to judge (no whole period after w = 1, so no last-period RMS): say what acts, not what balances
    if (rms is None) if w1 is not None else (t_end - since_t < period):
        terms = {0: "no feedback term acts", 1: "only the Cartesian term acts", 2: "the image term acts",
                 3: "the Cartesian and the image terms act"}[mode]
        err = np.linalg.norm(log["x"] - log["x_d"], axis=1)
        m = (t >= since_t - 1e-12) & np.isfinite(err)
        so_far = float(np.sqrt(np.mean(err[m] ** 2))) if m.any() else float("nan")
        start = (f"w reached 1 at {w1:.3g} s" if w1 is not None else
                 f"the tip entered the view at {since_t:.3g} s and x_d had not yet reached its full size (w < 1)")
        return "too_short", t_end, (
            f"the run ended at {t_end:.3g} s, before {window} of tracking ({start}); "
            f"RMS image error so far {so_far:.3g} {unit} over the {t_end - since_t:.3g} s since{ended}; {where}; {terms}")
    if w1 is None:
        terms = {0: "no feedback term acts (the tip sits where every potential is flat)",
                 1: "only the Cartesian term acts", 2: "only the image term acts",
                 3: "the Cartesian and the image terms act"}[mode]
        short = (f" The weight w never reached 1 in the {t_end - since_t:.3g} s since the tip entered the view: "
                 f"{window.replace('one whole ', 'no whole ', 1)} of tracking to judge.")
    else:
        marker_only = rms is not None and rms <= thr and worst is not None and worst[1] > thr
        failing = _failing_markers(summary, thr)
        held = ("the tip off its target" if not marker_only else
                f"{_marker_list([a for a, _ in failing])} off {'its' if len(failing) < 2 else 'their'} target")
        terms = {0: "no feedback term acts (the tip sits where every potential is flat)",
                 1: "only the Cartesian term acts",
                 2: f"only the image term acts, and it holds {held}",
                 3: "the Cartesian and the image pulls balance"}[mode]
        if failing:  # m > 1: the markers that do not track first (issue #18, the newcomer's c1), then the tip
            vals = ", ".join(f"{v:.3g}" for _, v in failing)
            pl = len(failing) > 1
            lead = (f"{_marker_list([a for a, _ in failing])} {'are' if pl else 'is'} off {'their' if pl else 'its'} "
                    f"target{'s' if pl else ''} (RMS error {over} {vals} {unit} > {thr:.3g} {unit})")
            lead += ", not the tip (marker 1): " if marker_only else ": "
            where = lead + where.replace("the tip is", "the tip (marker 1) is", 1)
        if marker_only:  # marker 1 tracks, another marker does not
            short = (f" RMS error {over}: marker 1's {rms:.3g} {unit} ≤ {thr:.3g} {unit}, but marker {worst[0] + 1}'s "
                     f"{worst[1]:.3g} {unit} > {thr:.3g} {unit}" + (ended + "." if ended else "."))
        else:
            short = (f" RMS error {over} {rms:.3g} {unit} > {thr:.3g} {unit}" + (ended + "." if ended else ".")
                     + _size_words(result.setup, rms, unit))
        err = np.linalg.norm(log["x"] - log["x_d"], axis=1)
        if np.isfinite(err[-1]) and err[-1] <= thr and mode in (2, 3) and not marker_only:
            # on its target at the end: the window's RMS counts how it got there (not a tip held off its target)
            bad = np.flatnonzero(~(err <= thr))
            t_bad = float(t[bad[-1]]) if bad.size else float(t[0])
            acts = "only the image term acts" if mode == 2 else "the Cartesian and the image terms act"
            later = t_bad - (t_end - period)
            if trajectory_extent(result.setup) > 0.0 and t_end - t_bad < ON_TARGET_FRACTION * period:
                # a moving x_d, and on target for only a short part of the window: an error that swings with the
                # path (a tip that follows less precisely than the bound), not one that settles; no promise
                win = (t >= t_end - period - 1e-12) & np.isfinite(err)
                terms = (acts + f"; over the window the tip's error swings between {err[win].min():.3g} and "
                         f"{err[win].max():.3g} {unit} (within {thr:.3g} {unit} only for the last "
                         f"{t_end - t_bad:.3g} s of it): the tip follows x_d less precisely than the bound")
            else:
                terms = acts + (f", and the tip is on its target at the end (within {thr:.3g} {unit} of x_d since "
                                f"t = {t_bad:.3g} s)")
                short += (f" The window still holds the {later:.3g} s before that: a run {later:.3g} s longer "
                          "judges the tip on its target alone." if later > 0 else "")
    # since when it has been where it is (within 0.05 V, × the image scale, of its final image position)
    far = np.flatnonzero(np.linalg.norm(log["x"] - x, axis=1) > SETTLED_V * scale)
    since = float(t[far[-1] + 1]) if far.size and far[-1] + 1 < len(t) else float(t[0])
    return "stalled", since, f"{where}; {terms}." + short
