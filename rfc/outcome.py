"""The named outcome of a run (issue #7, item 4): what happened, when, and one sentence why.

Every run ends with one of

* ``tracked``: RMS image error ≤ 0.01 V (:data:`TRACKED_RMS`) over the last period of
  the trajectory;
* ``diverged``: the simulator stopped it (NaN or a joint speed above the bound);
* ``stopped``: the controller stopped it (a guard: det B of the paper's law, a
  near-singular Ĵ or a non-positive Ẑ);
* ``torque_limit``: a commanded torque was not finite or above ``sim.torque_limit_factor`` × the
  URDF's effort limit; the step was refused (issue #16);
* ``never_entered``: the camera never saw the tip;
* ``left_view``: the tip was seen, and is out of view at the end;
* ``stalled``: the tip is in view at the end but the run did not track (the sentence
  says where it is, which terms act, and whether the run was simply too short for a
  tracked period).

:func:`classify` reads only the log and the summary numbers; it is called by
:func:`rfc.results.summarize`.
"""

from __future__ import annotations

import numpy as np

OUTCOMES = ("tracked", "never_entered", "stalled", "left_view", "diverged", "stopped", "torque_limit")
TRACKED_RMS = 0.01  # V: "tracked" means an RMS image error at most this over the last period


def _where(setup, x) -> str:
    reg = setup.regions
    if reg.f_Er(x) <= 0:
        return "inside the reference region"
    if reg.f_E(x) < 0:
        return "inside the external region, outside the reference region"
    return "in view but outside the external region, where the image potentials are flat"


def classify(result, summary: dict) -> tuple[str, float | None, str]:
    """(outcome, time in s or None, one sentence) for a finished or stopped run."""
    log = result.log
    t = log["t"]
    err = result.error or ""
    t_end = float(t[-1]) if len(t) else 0.0
    if err.startswith("diverged"):
        return "diverged", t_end, err
    if err.startswith("torque_limit"):
        return "torque_limit", t_end, err
    if err:
        return "stopped", t_end, err
    seen = log["seen"] > 0
    if not seen.any():
        d = summary.get("start_distance_outside_fov_m")
        r = log["r"][-1] if len(t) else None
        box = result.setup.box
        in_box = r is not None and box.contains(r)
        sk = summary.get("seek") or {}
        if sk.get("state") == "exhausted":
            seek = (f"; the seek visited all {sk['positions']} flange positions the declared bounds allow "
                    f"({sk['path_m']:.3g} m of box travel, exhausted at {sk['exhausted_s']:.3g} s), so the truth "
                    "lies outside the [uncertainty] bounds or the start is too far")
        elif sk.get("state") in ("settling", "moving"):
            seek = (f"; the seek was still under way at the end ({sk['visited']} of {sk['positions']} positions "
                    "visited): a longer run may find the tip")
        else:
            seek = ""
        return "never_entered", t_end, (
            f"the camera never saw the tip in {t_end:.3g} s (it started {d:.3g} m outside the view); at the end the "
            f"flange is {'inside' if in_box else 'outside'} its Cartesian box"
            + ((", so the box does not put the tip in view: the box or the nominal camera is off" if in_box else
                ", still on its way or held back") if not seek else "") + seek)
    rms = summary.get("rms_error_last_period_V")
    if rms is not None and rms <= TRACKED_RMS:
        return "tracked", summary.get("w_reached_1_s"), (
            f"RMS image error {rms:.3g} V over the last period (≤ {TRACKED_RMS} V); tracking since w reached 1 at "
            f"{summary.get('w_reached_1_s'):.3g} s")
    if not seen[-1]:
        last = float(t[np.flatnonzero(seen)[-1]])
        return "left_view", last, (
            f"the tip was last seen at {last:.3g} s and is out of view at the end ({t_end:.3g} s)"
            + ("" if rms is None else f"; RMS error over the last period {rms:.3g} V"))
    x = log["x"][-1]
    xd = log["x_d"][-1]
    mode = int(log["mode"][-1])
    period = result.setup.trajectory.period
    w1 = summary.get("w_reached_1_s")
    if w1 is None or t_end - period < w1:  # too short to judge: say what acts, not what balances
        terms = {0: "no feedback term acts", 1: "only the Cartesian term acts", 2: "the image term acts",
                 3: "the Cartesian and the image terms act"}[mode]
        short = (" The run ended before one whole period of tracking"
                 + (f" (w reached 1 at {w1:.3g} s, period {period:.3g} s)" if w1 is not None else
                    " (x_d had not yet reached the whole circle)") + ".")
    else:
        terms = {0: "no feedback term acts (the tip sits where every potential is flat)",
                 1: "only the Cartesian term acts",
                 2: "only the image term acts, and it holds the tip off its target",
                 3: "the Cartesian and the image pulls balance"}[mode]
        short = f" RMS error over the last period {rms:.3g} V > {TRACKED_RMS} V."
    # since when it has been where it is (within 0.05 V of its final image position)
    far = np.flatnonzero(np.linalg.norm(log["x"] - x, axis=1) > 0.05)
    since = float(t[far[-1] + 1]) if far.size and far[-1] + 1 < len(t) else float(t[0])
    return "stalled", since, (
        f"at the end the tip is {_where(result.setup, x)}, {np.linalg.norm(x - xd):.3g} V from x_d; {terms}." + short)
