"""Issue #18, the newcomer's findings on the outcomes, the summaries and the figures of m-marker runs
(brief nc18b): a marker never seen, the failing marker named first, the loss behind an occluder said."""

from __future__ import annotations

import re

import numpy as np
import pytest

from rfc import config
from rfc.experiments import simulate
from rfc.outcome import RARELY_SEEN, _stopped_text, rarely_seen

# the newcomer's ur10 task with a pixel camera and 3 markers (its my/ur10_px_markers.toml)
UR10_PX = """
name = "ur10_px_markers"
[robot]
example_robot_data = "ur10"
[tool]
true_offset = [0.01, 0.0, 0.1]
nominal_offset = [0.0, 0.0, 0.07]
true_mass = 0.1
true_markers = [[0.01, 0.0, 0.1], [0.06, 0.05, -0.04], [%(m3)s]]
nominal_markers = [[0.0, 0.0, 0.07], [0.05, 0.045, -0.05], [-0.045, 0.06, 0.01]]
[camera.true]
kind = "pinhole"
target = [0.62, 0.22]
height = 1.0
tilt_deg = 5.0
[camera.true.intrinsics]
fx = 1200.0
fy = 1200.0
cx = 320.0
cy = 240.0
width = 640
height = 480
[camera.nominal]
kind = "pinhole"
target = [0.6, 0.2]
height = 1.2
[camera.nominal.intrinsics]
fx = 1300.0
fy = 1300.0
cx = 330.0
cy = 250.0
width = 640
height = 480
%(sensor)s
[cartesian]
half_width = [0.06, 0.06, 0.06]
constrain = [true, true, true]
seek = false
[controller]
hold_s = 0.0
[gains]
L_k = 0.5
L_z = 0.002
weak_gain = 100.0
weak_damping = 0.1
[adaptation]
mirror_guard = 0.2
rate_limit = 0.0
[trajectory]
kind = "pattern"
path = "circle"
centre = [340.0, 250.0]
radius = 8.0
omega = 0.2
rotation_deg = 4.0
scale_amplitude = 0.05
[sim]
duration = 60.0
"""


def _cfg(m3="-0.05, 0.07, 0.02", sensor=""):
    return config.loads(UR10_PX % {"m3": m3, "sensor": sensor})


# ---------------------------------------------------------------------------- 1. a marker never seen
SINGULAR = ("controller stopped at t = 14.2120 s: t = 14.2120 s: the estimated image Jacobian of markers 1, 2 is "
            "near-singular (sigma_min^2/sigma_max^2 = 8.83e-09 <= jacobian_tol = 1e-08); precondition P4 fails. "
            "Spread the markers (not on one line through the tip) or keep the arm off its singularities.")


def test_the_stopped_sentence_says_its_time_once_and_names_a_marker_never_seen():
    s = {"seen_fraction_per_feature": [0.85, 0.83, 0.0]}
    why = _stopped_text(SINGULAR, s)
    assert why.count("t = 14.2120 s") == 1, why
    assert why.startswith("controller stopped at t = 14.2120 s: marker 3 was never seen (0 % of the run)"), why
    assert "markers 1, 2 alone and it is the Ĵ of that seen subset that lost rank" in why, why
    assert "sigma_min^2/sigma_max^2 = 8.83e-09" in why  # the controller's numbers are kept
    # every marker seen often enough: only the doubled time goes
    why = _stopped_text(SINGULAR, {"seen_fraction_per_feature": [0.85, 0.83, 0.5]})
    assert why == SINGULAR.replace("t = 14.2120 s: t = 14.2120 s:", "t = 14.2120 s:")
    # rarely (not never) seen, at the stated fraction's edge: named with its fraction; a marker at RARELY_SEEN is not
    assert rarely_seen({"seen_fraction_per_feature": [0.9, RARELY_SEEN, 0.5 * RARELY_SEEN]}) == [
        (2, 0.5 * RARELY_SEEN)]
    why = _stopped_text(SINGULAR, {"seen_fraction_per_feature": [0.9, 0.5, 0.01]})
    assert "marker 3 was seen only 1 % of the run (< 5 %" in why, why
    # the rarely seen marker is in the singular set itself: no claim about "the seen subset"
    why = _stopped_text(SINGULAR, {"seen_fraction_per_feature": [0.9, 0.01, 0.5]})
    assert "marker 2 was seen only 1 %" in why and "seen subset" not in why, why
    assert rarely_seen({"seen_fraction_per_feature": [0.0]}) == []  # one point: never named this way


def test_a_marker_off_the_sensor_all_run_ends_in_a_sentence_that_names_it():
    """The newcomer's c2b: the true marker 3 at (-0.3, 0.3) m in the flange, off the sensor all run: the run stops
    at 14.2 s on the seen markers' Ĵ, and the outcome names marker 3 (seen at 0 % of the logged steps, recomputed
    here from the log's seen_markers), with the stop's time once."""
    result, s = simulate(_cfg(m3="-0.3, 0.3, 0.02"), duration=16.0, quiet=True)
    assert s["outcome"] == "stopped", s["outcome_reason"]
    seen = np.asarray(result.log["seen_markers"]) > 0
    frac = seen.mean(axis=0)
    assert frac[2] == 0.0 and frac[0] > 0.5 and frac[1] > 0.5, frac
    assert s["seen_fraction_per_feature"] == pytest.approx(frac.tolist())
    why = s["outcome_reason"]
    assert "marker 3 was never seen (0 % of the run)" in why, why
    stamp = re.match(r"controller stopped at (t = [0-9.]+ s):", why)
    assert stamp and why.count(stamp.group(1)) == 1, why


# ---------------------------------------------------------------------------- 2. the failing marker named first
@pytest.fixture(scope="module")
def ur10_run():
    """12 s of the newcomer's ur10 task: the tip in view at the end, the law at work (one run for the tests below,
    which give the classifier summaries made to be stalled)."""
    from rfc.markers import tip_view

    result, s = simulate(_cfg(), duration=12.0, quiet=True)
    return tip_view(result), s  # what rfc.results.summarize classifies for m > 1


def test_a_stalled_sentence_names_the_failing_marker_before_the_tip(ur10_run):
    from rfc.outcome import classify, tracked_rms

    result, s = ur10_run
    thr = tracked_rms(result.setup)
    base = dict(s, rms_error_last_period=0.1 * thr, w_reached_1_s=5.0)
    out, _, why = classify(result, dict(base, rms_error_last_period_per_feature=[0.1 * thr, 0.2 * thr, 2.0 * thr]))
    assert out == "stalled", why
    assert why.startswith(f"marker 3 is off its target (RMS error over the last period {2.0 * thr:.3g} px > "
                          f"{thr:.3g} px), not the tip (marker 1): at the end the tip (marker 1) is "), why
    assert "holds the tip off its target" not in why, why  # the tip is within the bound: it is marker 3 held off
    # two markers fail, the tip among them: both named first, the tip's sentence after
    out, _, why = classify(result, dict(base, rms_error_last_period=1.5 * thr,
                                        rms_error_last_period_per_feature=[1.5 * thr, 0.2 * thr, 2.0 * thr]))
    assert out == "stalled" and why.startswith(
        f"markers 1, 3 are off their targets (RMS error over the last period {1.5 * thr:.3g}, {2.0 * thr:.3g} px > "
        f"{thr:.3g} px): at the end the tip (marker 1) is "), why
    # one point (no per-feature values): the sentence as before
    out, _, why = classify(result, dict(base, rms_error_last_period=1.5 * thr, rms_error_last_period_per_feature=None))
    assert out == "stalled" and why.startswith("at the end the tip is "), why


# ---------------------------------------------------------------------------- 2. the summary per marker, the loss said
OCCLUDER = "[camera.sensor]\noccluders = [[240.0, 175.0, 300.0, 235.0, 8.0, 12.0]]"  # over marker 3's x_d, 8-12 s


@pytest.fixture(scope="module")
def occluded_run():
    """The newcomer's c2 (an occluder over marker 3's x_d), made shorter: occluded from 8 to 12 s, 14 s run."""
    return simulate(_cfg(sensor=OCCLUDER), duration=14.0, quiet=True)


def test_a_marker_lost_behind_an_occluder_is_named_with_its_uncovered_time(occluded_run):
    result, s = occluded_run
    log = result.log
    t = np.asarray(log["t"])
    # independently: marker 3's true image inside the occluder's rectangle during its 8-12 s, and on the sensor
    x3 = np.asarray(log["x"])[:, 4:6]
    inside = (x3[:, 0] >= 240) & (x3[:, 0] <= 300) & (x3[:, 1] >= 175) & (x3[:, 1] <= 235) & (t >= 8) & (t < 12)
    dt = result.setup.cfg["sim"]["dt"] * result.setup.cfg["sim"]["log_every"]
    assert inside.sum() * dt > 3.0  # the occluder holds marker 3 for most of its window
    per = s["uncovered_per_feature"]
    assert [u["s"] for u in per[:2]] == [0.0, 0.0], per
    assert per[2]["why"] == "occluded" and per[2]["from_s"] == pytest.approx(t[inside][0], abs=2 * dt)
    assert per[2]["s"] == pytest.approx(inside.sum() * dt, abs=0.05), per
    assert s["uncovered_steps"] == int(round(sum(u["s"] for u in per) / dt))  # only marker 3 made steps uncovered
    why = s["outcome_reason"]
    assert (f"the proof does not cover the steps with a marker on the sensor but not measured, marker 3 for "
            f"{per[2]['s']:.3g} s from t = {per[2]['from_s']:.3g} s (occluded): {s['uncovered_steps']} steps") in why, why
    from rfc.cli import summary_text

    text = summary_text(s)
    assert f"marker 3 for {per[2]['s']:.3g} s from t = {per[2]['from_s']:.3g} s (occluded)" in text, text
    bound = -s["uncovered_energy"] / s["energy_dissipated"]
    assert (f"energy residual: {s['energy_residual']:.3g} over the covered steps ({s['uncovered_steps']} uncovered "
            f"left out; after a re-entry the covered steps give back a jump of q̂˙_r made in an uncovered step, which can "
            f"pull the residual towards -uncovered_energy / energy_dissipated = {bound:.3g}") in text, text
    # without the occluder: nothing uncovered, nothing said
    _, s0 = simulate(_cfg(), duration=14.0, quiet=True)
    assert s0["uncovered_steps"] == 0 and "does not cover" not in s0["outcome_reason"]
    assert "not covered by the proof" not in summary_text(s0)
    assert f"energy residual: {s0['energy_residual']:.3g}\n" in summary_text(s0)


def test_the_printed_summary_has_the_per_marker_rms_and_the_orientation():
    """The terminal summary of an m-marker run (the newcomer's c2 numbers): every marker's RMS over the last period,
    how often each was seen, the orientation of marker 1 -> 2; a one-point run prints none of these lines."""
    from rfc.cli import summary_text

    s = {"outcome": "stalled", "outcome_reason": "...", "unit": "px", "markers": 3, "tracked_rms": 0.64,
         "rms_error_last_period_per_feature": [0.8065678, 0.6870020, 0.9330566],
         "seen_fraction_per_feature": [0.98, 0.97, 0.812],
         "orientation_error_deg_last_period": {"rms": 0.2124806, "max": 1.1603543}}
    text = summary_text(s)
    assert ("markers: 3; RMS over the last period per marker 1: 0.807 px, 2: 0.687 px, 3: 0.933 px (tracked needs "
            "every one ≤ 0.64 px); seen 98 %, 97 %, 81 % of the run") in text, text
    assert "error over the last period RMS 0.212 deg, max 1.16 deg" in text, text
    one = summary_text({"outcome": "tracked", "outcome_reason": "...", "unit": "V", "rms_error_last_period": 0.001})
    assert "markers:" not in one and "orientation" not in one


# ---------------------------------------------------------------------------- 3. what the residual counts
def test_the_covered_residual_after_a_re_entry_is_the_echo_of_the_uncovered_jump(occluded_run):
    """The newcomer's c2 had energy_residual -3.3 % with the occluder against 0.19 % without, close to
    -uncovered_energy / energy_dissipated: the uncovered steps are not counted, but marker 3's return at the
    occluder's end makes q̂˙_r jump in that (uncovered) step, ½ŝᵀMŝ rises by ρ there, and the filtered q̂¨_r
    (sim.qr_dd_filter_s) carries the jump into the next covered steps, which give it back without D accounting
    for it (docs/theory.md, "What the residual counts with partial views")."""
    from rfc.monitor import energy_balance, lyapunov, uncovered_steps

    result, s = occluded_run
    V, terms = lyapunov(result)
    eb = energy_balance(result, V)
    rho, unc = eb["rho"], uncovered_steps(result)[:-1]
    t = np.asarray(result.log["t"])[:-1]
    ends = np.flatnonzero(unc[:-1] & ~unc[1:])  # the last uncovered step of each stretch: marker 3 measured after it
    assert len(ends) == 1 and t[ends[0]] == pytest.approx(12.0, abs=0.01), t[ends]
    k = ends[0]
    jump = float(np.diff(terms[:, 0])[k])  # the kinetic term's rise in that step
    assert jump > 0.5 * s["uncovered_energy"] and rho[k] == pytest.approx(jump, rel=0.01)
    tau = result.setup.cfg["sim"]["qr_dd_filter_s"]
    echo = (t > t[k]) & (t <= t[k] + 4 * tau) & ~unc
    assert rho[echo].sum() == pytest.approx(-rho[k], rel=0.05)  # given back within 4 filter time constants
    cov = ~unc & ~echo
    dtD = np.diff(result.log["t"]) * result.log["dissipation"][:-1]
    rest = rho[cov].sum() / dtD[cov].sum()
    assert abs(rest) < 0.02 < abs(s["energy_residual"]), (rest, s["energy_residual"])


# ---------------------------------------------------------------------------- 4. the figures
def test_a_sub_key_of_an_about_nominal_draw_is_binned_in_the_rate_figure(tmp_path):
    """success_by_axis.png drew "tool.true_markers:rotate_deg" (an about_nominal draw's sub-key, no distribution of
    its own) as one point per value, n = 1 each; it is a continuous draw: binned as docs/sweeps.md says."""
    import pandas as pd

    from rfc import sweep, sweep_plots
    from rfc.experiments import shipped

    spec = sweep.load_spec(shipped("ur5_markers_robustness"))
    key = "tool.true_markers:rotate_deg"
    assert key in spec.swept and key not in spec.distributions
    assert sweep_plots.key_distribution(spec, key) == spec.distributions["tool.true_markers"]
    rows = [r.values for r in sweep.plan(spec)[:12]]
    raw = [v[key] for v in rows]
    assert len(set(raw)) == 12
    groups, width, ticks = sweep_plots.axis_groups(raw, sweep_plots.key_distribution(spec, key))
    assert len(groups) == 3 and width is not None and ticks is None  # round(√12) = 3 equal-width bins
    masks = np.array([m for _, m in groups])
    assert (masks.sum(axis=0) == 1).all()  # each draw in exactly one bin
    lo, hi = min(raw), max(raw)
    for (c, m), b in zip(groups, range(3)):
        assert c == pytest.approx(lo + (b + 0.5) * (hi - lo) / 3)
        assert all(lo + b * (hi - lo) / 3 - 1e-9 <= v <= lo + (b + 1) * (hi - lo) / 3 + 1e-9
                   for v in np.asarray(raw)[m])
    # a grid axis of numbers keeps one point per value
    g, w, _ = sweep_plots.axis_groups([1.0, 2.0, 2.0], None)
    assert [c for c, _ in g] == [1.0, 2.0] and w is None
    table = pd.DataFrame([{**v, "outcome": "tracked"} for v in rows])
    assert sweep_plots.success_by_axis(table, spec, tmp_path / "rates.png").stat().st_size > 10_000


def test_each_marker_has_its_own_colour_and_symbol_in_the_camera_view_and_none_looks_like_a_mode():
    """The camera view drew markers 2 and 3 as identical blue squares, and paths.png's marker 2 (dark green
    #006d2c, 0.26 from "vision feedback only" #2ca02c in RGB) read as the tip's vision-only path."""
    from matplotlib.colors import to_rgb

    from rfc import plots, style
    from rfc.experiments import paper_config
    from rfc.features import synthetic_run
    from rfc.trajectory import PatternTrajectory, compile_trajectory

    def dist(a, b):
        return float(np.linalg.norm(np.subtract(to_rgb(a), to_rgb(b))))

    for i in range(1, 3):  # markers 2 and 3, drawn beside the tip's mode-coloured path
        for _, mode_colour in style.MODES.values():
            assert dist(style.MARKERS[i], mode_colour) >= 0.4, (i, style.MARKERS[i], mode_colour)
    assert dist(style.MARKERS[1], "#006d2c") > 0.3  # not the old green
    run, _ = simulate(paper_config(), duration=1.0, quiet=True)
    tr = run.setup.trajectory
    offsets = np.array([[0.0, 0.0], [0.3, 0.0], [0.0, 0.3]])  # a pattern of 3 markers about the tip (V)
    syn = synthetic_run(run, compile_trajectory(PatternTrajectory(offsets + np.asarray(tr.centre), tr.source)))
    view = plots._CameraView(syn)
    view.update(float(syn.log["t"][-1]))
    assert len(view.others) == 2 == len(view.others_ghost)
    looks = [(to_rgb(ln.get_markerfacecolor()), ln.get_marker()) for ln in view.others]
    looks.append((to_rgb(view.tip_mark.get_markerfacecolor()), view.tip_mark.get_marker()))
    assert len(set(looks)) == 3, looks  # three markers, three looks
    assert [c for c, _ in looks] == [to_rgb(style.MARKERS[1]), to_rgb(style.MARKERS[2]), to_rgb(style.MARKERS[0])]
