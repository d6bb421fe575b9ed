"""Named outcomes (issues #7 item 4, #17 item 5): each class from a config made to produce it, the
exit codes, and a sweep of six runs whose table names each run's outcome and reason."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from rfc import cli, config, sweep
from rfc.experiments import paper_config, simulate, with_changes
from rfc.outcome import OUTCOMES, TRACKED_RMS

IN_VIEW = [-0.6, 1.8]  # rad: the tip on the sensor at t = 0
EXIT = {"tracked": 0, "never_entered": 3, "too_short": 3, "left_view": 3, "stalled": 3, "diverged": 1,
        "stopped": 1, "torque_limit": 1}


@pytest.mark.parametrize("name, changes, duration, words", [
    ("never_entered", {"gains": {"alpha_r": 0.0}}, 1.0, "never saw the tip"),
    ("diverged", {"gains": {"alpha_r": 1000.0}, "sim": {"max_joint_speed": 20.0, "torque_limit_factor": 0.0}}, 3.0,
     "diverged at t ="),
    ("torque_limit", {"gains": {"alpha_r": 1000.0}}, 1.0, "exceeds sim.torque_limit_factor"),
    ("stopped", {"trajectory": {"omega": -0.4}, "controller": {"reference": "paper"}, "cartesian": {"fade_s": 0.0}},
     5.0, "det B"),
    ("left_view", {"start": {"q": IN_VIEW, "qd": [-1.5, 0.0]}, "gains": {"alpha_r": 0.0}}, 3.0, "last seen at"),
    ("too_short", {}, 1.0, "before one whole period (15.7 s) of tracking"),
    # a fast circle from in view, a camera rolled 20° and no adaptation: a whole period tracked, 0.03 V off
    ("stalled", {"start": {"q": IN_VIEW}, "cartesian": {"fade_s": 0.1}, "trajectory": {"omega": 2.0},
                 "camera": {"true": {"roll_deg": 20.0}}, "gains": {"L_d": 0.0, "L_k": 0.0, "L_z": 0.0}}, 7.0,
     "only the image term acts, and it holds the tip off its target. RMS error over the last period 0.03"),
])
def test_each_outcome_from_a_config_made_to_produce_it(name, changes, duration, words):
    _, s = simulate(with_changes(paper_config(), changes), duration=duration)
    assert s["outcome"] == name, (s["outcome"], s["outcome_reason"])
    assert words in s["outcome_reason"]
    assert s["outcome_time_s"] is not None and 0.0 <= s["outcome_time_s"] <= duration + 1e-9
    assert cli.exit_code(s) == EXIT[name]


def test_too_short_gives_the_rms_so_far_and_a_longer_run_tracks():
    """A fast circle (period π s) from in view: 2 s is too short (the RMS so far is the RMS of
    |x − x_d| since w reached 1, recomputed here from the log); the same run for 7 s tracks."""
    import numpy as np

    base = {"start": {"q": IN_VIEW}, "cartesian": {"fade_s": 0.1}, "trajectory": {"omega": 2.0}}
    res, s = simulate(with_changes(paper_config(), base), duration=2.5)
    assert s["outcome"] == "too_short", s["outcome_reason"]
    w1 = s["w_reached_1_s"]
    t, err = res.log["t"], np.linalg.norm(res.log["x"] - res.log["x_d"], axis=1)
    since = w1 if w1 is not None else s["entered_view_s"]
    rms = float(np.sqrt(np.mean(err[t >= since - 1e-12] ** 2)))
    m = re.search(r"RMS image error so far ([0-9.e+-]+) V", s["outcome_reason"])
    assert m and float(m.group(1)) == pytest.approx(rms, rel=4e-3)  # printed to 3 digits
    assert s["rms_error_last_period"] is None and s["outcome_time_s"] == pytest.approx(2.5, abs=1e-3)
    _, s = simulate(with_changes(paper_config(), base), duration=7.0)
    assert s["outcome"] == "tracked" and s["rms_error_last_period"] <= TRACKED_RMS


def test_every_outcome_has_an_exit_code_and_a_sweep_colour():
    from rfc.sweep_plots import OUTCOME_STYLE

    assert {"tracked", "never_entered", "too_short", "stalled", "left_view", "diverged", "stopped"} <= set(OUTCOMES)
    for o in OUTCOMES:
        assert o in OUTCOME_STYLE, o
        assert cli.exit_code({"outcome": o, "diverged": o == "diverged"}) == EXIT.get(o, cli.exit_code(
            {"outcome": o}))
    assert cli.exit_code({"outcome": "tracked", "diverged": False}) == 0
    assert cli.exit_code({"outcome": "too_short", "diverged": False}) == 3


# A sweep of six runs, each made to end one way: the tip starts outside the view (the paper's start)
# or on the sensor, with no kick, a small kick or a large kick of the first joint, and a Cartesian
# pull (alpha_r = 0.05) too weak to bring the tip in from outside within 7 s. A circle of period
# π s (omega = 2) makes 7 s enough to track a whole period.
SWEEP = """
name = "outcomes"
base = "paper"
success = ["tracked", "too_short"]
[axes]
"start.q" = [[-0.95, 1.85], [-0.6, 1.8]]
"start.qd" = [[0.0, 0.0], [-1.5, 0.0], [-5.0, 0.0]]
[overrides]
"sim.duration" = 7.0
"gains.alpha_r" = 0.05
"trajectory.omega" = 2.0
"cartesian.fade_s" = 0.1
"""
EXPECTED = {  # (start.q[0], start.qd[0]) -> (outcome, words in the reason)
    # the paper config declares no [uncertainty]: the default bounds give the seek a tour (issue #16)
    (-0.95, 0.0): ("never_entered", r"the camera never saw the tip in 7 s \(it started 0.106 m outside the view\); "
                                    r"at the end the flange is outside its Cartesian box; the seek was still under way "
                                    r"at the end \(0 of 14 positions visited\): a longer run may find the tip$"),
    (-0.95, -1.5): ("never_entered", r"the camera never saw the tip in 7 s"),
    (-0.95, -5.0): ("never_entered", r"the camera never saw the tip in 7 s"),
    (-0.6, 0.0): ("tracked", r"RMS image error 0\.00[0-9]+ V over the last period \(≤ 0.01 V\)"),
    (-0.6, -1.5): ("too_short", r"the run ended at 7 s, before one whole period \(3.14 s\) of tracking "
                                r"\(w reached 1 at [0-9.]+ s\); RMS image error so far [0-9.e-]+ V"),
    (-0.6, -5.0): ("left_view", r"the tip was last seen at 0.0[0-9]+ s and is out of view at the end \(7 s\)"),
}


def test_a_sweep_of_six_runs_reports_each_outcome_word(tmp_path):
    import pandas as pd

    spec = sweep.loads_spec(SWEEP)
    c = sweep.run_sweep(spec, tmp_path / "sw", processes=1, progress=False, keep_logs="none", figures=True)
    assert c["total"] == 6 and c["done"] == 6 and c["failed"] == 0
    df = pd.read_parquet(tmp_path / "sw" / "table.parquet")
    assert len(df) == 6
    for _, row in df.iterrows():
        q0 = round(float(row["start.q"].strip("[]").split(",")[0]) if isinstance(row["start.q"], str)
                   else float(row["start.q"][0]), 3)
        qd0 = round(float(row["start.qd"].strip("[]").split(",")[0]) if isinstance(row["start.qd"], str)
                    else float(row["start.qd"][0]), 3)
        word, pattern = EXPECTED[(q0, qd0)]
        assert row["outcome"] == word, (q0, qd0, row["outcome"], row["outcome_reason"])
        assert re.search(pattern, row["outcome_reason"]), (q0, qd0, row["outcome_reason"])
    assert c["outcomes"] == {"never_entered": 3, "tracked": 1, "too_short": 1, "left_view": 1}
    assert (tmp_path / "sw" / "figures" / "success_by_axis.png").is_file()


def test_the_shipped_small_sweep_counts_a_run_that_entered_as_a_success():
    """sweep_small's 2 s runs cannot track a whole period (15.7 s): a run in view at the end is
    too_short, and the file counts it, so its success figures are not 0 % on every axis."""
    from rfc.experiments import shipped

    spec = sweep.load_spec(shipped("sweep_small"))
    assert "too_short" in spec.success and "not_tracked" not in spec.success
    cfg = sweep.plan(spec)[0].config
    _, s = simulate(cfg)
    assert s["outcome"] in spec.success, (s["outcome"], s["outcome_reason"])


def test_an_occluded_or_dropped_last_frame_is_not_the_tip_leaving_the_view():
    """The tip on the sensor at the end but its last frames hidden by an occluder (sensor_why 3):
    the run is judged on the true state (too_short here), not called left_view, and the summary's
    left_view_after_entry stays false (the newcomer's run with dropout read 'left the view')."""
    whole = [-100.0, -100.0, 100.0, 100.0, 1.5, 10.0]  # the whole image, from 1.5 s on
    _, s = simulate(with_changes(paper_config(), {"start": {"q": IN_VIEW}, "camera": {"sensor": {"occluders": [whole]}}}),
                    duration=2.0)
    assert s["outcome"] == "too_short", (s["outcome"], s["outcome_reason"])
    assert s["left_view_after_entry"] is False
    _, s2 = simulate(with_changes(paper_config(), {"start": {"q": IN_VIEW, "qd": [-1.5, 0.0]},
                                                   "gains": {"alpha_r": 0.0}}), duration=3.0)
    assert s2["outcome"] == "left_view" and s2["left_view_after_entry"] is True  # the tip really left


def test_a_loss_longer_than_the_hold_time_is_in_the_outcome_sentence():
    """The newcomer's 2 s occlusion was not in the sentence (only "the longest 0.099 s" of prediction)."""
    from rfc.outcome import measurement_losses

    cover = [-100.0, -100.0, 100.0, 100.0, 2.0, 4.0]  # the whole image from 2 s to 4 s
    res, s = simulate(with_changes(paper_config(), {"start": {"q": IN_VIEW}, "camera": {"sensor": {"occluders": [cover]}}}),
                      duration=6.0)
    losses = measurement_losses(res)
    assert len(losses) == 1
    start, length, why = losses[0]
    assert start == pytest.approx(2.0, abs=2e-3) and length == pytest.approx(2.0, abs=2e-3) and why == "occluded"
    assert "the measurement was lost for 2 s from t = 2 s (occluded; then measured again)" in s["outcome_reason"]
    assert "hold_s" in s["outcome_reason"]
    _, s0 = simulate(with_changes(paper_config(), {"start": {"q": IN_VIEW}}), duration=6.0)
    assert "measurement was lost" not in s0["outcome_reason"]


# ---------------------------------------------------------------------------- finite trajectories (issue #16 leftover)
def _shipped(name):
    from rfc import config
    from rfc.experiments import shipped

    return config.load(shipped(name))


def test_a_finite_trajectory_is_judged_over_its_duration_and_the_sentence_says_so():
    """waypoints.toml (duration 40 s, then its end held) has no period: a 45 s run is too short for its 40 s
    window after w = 1 at 6.6 s, a 50 s run tracks over it, and neither sentence speaks of a period."""
    _, s = simulate(_shipped("waypoints"), duration=45.0, quiet=True)
    assert s["outcome"] == "too_short", s["outcome_reason"]
    assert "before one whole window (40 s, the trajectory's duration 40 s: a finite trajectory is judged over it" \
        in s["outcome_reason"]
    assert "period (" not in s["outcome_reason"]
    ended = re.search(r"the trajectory's motion ended at t = ([0-9.]+) s", s["outcome_reason"])
    assert ended and 40.0 < float(ended.group(1)) < 45.0  # its clock started at the entry, after t = 0
    _, s = simulate(_shipped("waypoints"), duration=50.0, quiet=True)
    assert s["outcome"] == "tracked", s["outcome_reason"]
    assert s["outcome_reason"].startswith(f"RMS image error {s['rms_error_last_period']:.3g} V over the last 40 s "
                                          "(the trajectory's duration 40 s; a finite trajectory has no period)")
    assert "last period" not in s["outcome_reason"]


def test_a_stalled_run_whose_tip_is_on_target_at_the_end_says_so_and_how_much_longer_to_run():
    """The set-point (window 5 s) at 12 s: the RMS over the last 5 s still counts the approach, so it is
    "stalled", but the tip is 0.0004 V from x_d at the end; the sentence says so (not "holds the tip off its
    target") and how much longer a run must be to judge it on target alone, which a run that long confirms."""
    _, s = simulate(_shipped("setpoint"), duration=12.0, quiet=True)
    why = s["outcome_reason"]
    assert s["outcome"] == "stalled" and s["final_error"] <= TRACKED_RMS, why
    assert "and the tip is on its target at the end (within 0.01 V of x_d since t = " in why
    assert "holds the tip off its target" not in why
    later = float(re.search(r"a run ([0-9.]+) s longer judges the tip on its target alone", why).group(1))
    assert 0.0 < later < 5.0
    _, s2 = simulate(_shipped("setpoint"), duration=12.0 + later + 0.05, quiet=True)
    assert s2["outcome"] == "tracked", s2["outcome_reason"]


def test_a_moving_tip_briefly_on_target_is_not_promised_a_longer_run():
    """Newcomer #15 (F2): unmodelled friction on the MuJoCo plant; the tip follows the circle with an error that
    swings between ~1e-4 and ~0.02 V. At the end it is within 0.01 V for under 2 s of the 15.7 s window: the
    sentence gives the swing, not "a run N s longer judges the tip on its target alone" (which a 56 s run
    disproved: stalled again, with the same promise)."""
    pytest.importorskip("mujoco")
    from rfc.outcome import ON_TARGET_FRACTION

    result, s = simulate(config.load(Path(__file__).parent / "data" / "ur5_mujoco_friction.toml"), quiet=True)
    why = s["outcome_reason"]
    assert s["outcome"] == "stalled", why
    assert "longer judges" not in why and "on its target at the end" not in why
    m = re.search(r"swings between ([0-9.e-]+) and ([0-9.e-]+) V \(within 0.01 V only for the last ([0-9.]+) s", why)
    assert m, why
    lo, hi, last = map(float, m.groups())
    t, err = result.log["t"], np.linalg.norm(result.log["x"] - result.log["x_d"], axis=1)
    win = t >= t[-1] - result.setup.trajectory.period - 1e-12
    assert lo == pytest.approx(err[win].min(), rel=1e-2) and hi == pytest.approx(err[win].max(), rel=1e-2)
    assert lo < 0.01 < hi and last < ON_TARGET_FRACTION * result.setup.trajectory.period


def test_with_several_markers_every_marker_must_track():
    """Issue #18: "tracked" with m > 1 markers needs every marker's RMS within the bound, not only marker 1's (the
    markers sweep had runs called tracked with marker 3 at 1 % of the half-width). On a short ur5_markers run's
    result, the same summary is tracked with every marker below the bound and not tracked with marker 3 above it,
    and the sentence names marker 3."""
    from rfc.markers import tip_view
    from rfc.outcome import classify, tracked_rms

    result, s = simulate(_shipped("ur5_markers"), duration=1.0, quiet=True)
    result = tip_view(result)  # what rfc.results.summarize classifies for m > 1
    thr = tracked_rms(result.setup)
    base = dict(s, rms_error_last_period=0.1 * thr, w_reached_1_s=0.5)
    ok, _, why = classify(result, dict(base, rms_error_last_period_per_feature=[0.1 * thr, 0.2 * thr, 0.9 * thr]))
    assert ok == "tracked" and "the worst, marker 3" in why, why
    bad, _, why = classify(result, dict(base, rms_error_last_period_per_feature=[0.1 * thr, 0.2 * thr, 2.0 * thr]))
    assert bad != "tracked", why
    if bad == "stalled":
        assert f"marker 1's {0.1 * thr:.3g} V ≤ {thr:.3g} V, but marker 3's {2.0 * thr:.3g} V > {thr:.3g} V" in why, why
    lost, _, why = classify(result, dict(base, rms_error_last_period_per_feature=[0.1 * thr, None, 0.1 * thr]))
    assert lost != "tracked", why  # a marker without a value over the window is not tracked
