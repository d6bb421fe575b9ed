"""The seek (spec 8.5 e; rfc.seek): it finds a tip the designed box leaves unseen, V's rise is bounded and
accounted for, and exhausted bounds end in never_entered with the reason."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from rfc.experiments import paper_config, shipped, simulate, with_changes
from rfc.monitor import lyapunov, seek_energy
from rfc.regions import CartesianBox
from rfc.seek import Seek
from rfc.sweep import load_spec, plan


@pytest.fixture(scope="module")
def draw2():
    """Draw 2 of the robustness set: a 0.075 m tool, camera tilted 8°, start below the view; with the designed
    box its tip stops outside the reference region. (Since issue #16 the set draws the side over 0–360°; the
    start is pinned at this draw's side before that, 269.87°, on the paper's elbow.)"""
    return with_changes(plan(load_spec(shipped("robustness")))[2].config,
                        {"start": {"side_deg": 269.8654009454181, "elbow": "up"}})


@pytest.fixture(scope="module")
def with_and_without(draw2):
    on = simulate(draw2, duration=16.0)
    off = simulate(with_changes(draw2, {"cartesian": {"seek": False}}), duration=16.0)
    return on, off


def test_without_the_seek_the_tip_never_reaches_the_reference_region(with_and_without):
    _, (res, s) = with_and_without
    assert s["outcome"] in ("never_entered", "too_short") and s["seek"] is None
    reg = res.setup.regions
    seen = np.flatnonzero(res.log["seen"] > 0)
    assert all(reg.f_Er(res.log["x"][i]) > 0 for i in seen)  # the clock never starts: nothing to track


def test_the_seek_finds_it(with_and_without):
    (res, s), _ = with_and_without
    assert s["seek"]["state"] == "found" and s["seek"]["path_m"] > 0.01  # it moved the box (a tour or guided shift)
    assert s["entered_view_s"] is not None and s["entered_view_s"] <= s["seek"]["found_s"]
    c = res.log["box_centre"]
    assert np.linalg.norm(c[-1] - c[0]) > 0.01  # the box moved ...
    found = np.searchsorted(res.log["t"], s["seek"]["found_s"])
    assert np.all(c[found + 1:] == c[-1])  # ... and stays once the tip is in the reference region


def test_V_rises_only_by_the_seek_term_and_that_is_bounded(with_and_without, draw2):
    (res, s), _ = with_and_without
    V, _ = lyapunov(res)
    dS = seek_energy(res)
    assert dS.sum() > 0  # the moving box did raise V ...
    g = res.setup.controller.gains
    box = res.setup.box
    bound = g.k_p * g.alpha_r * float(np.max(box.max_gradient(600))) * s["seek"]["path_m"]
    assert dS.sum() <= bound  # ... by at most k_p α_r max|Δε_r| × the path (rfc.seek's docstring)
    assert np.all(np.abs(dS) <= g.k_p * g.alpha_r * float(np.max(box.max_gradient(600)))
                  * draw2["cartesian"]["seek_speed"] * draw2["sim"]["dt"] * 1.01 + 1e-12)
    assert abs(s["energy_residual"]) < 0.02, s["energy_residual"]  # and the oracle balances with the term


def test_exhausted_bounds_end_in_never_entered_with_the_reason(draw2):
    cfg = copy.deepcopy(draw2)  # declared bounds far too narrow for this draw's truth
    cfg["uncertainty"].update(tool_length_m=[0.06, 0.07], tool_angle_deg=[-2.0, 2.0], camera_tilt_deg=[],
                              camera_roll_deg=[], camera_height_m=[], camera_focal_scale=[], camera_target_x_m=[],
                              camera_target_y_m=[])
    res, s = simulate(cfg, duration=14.0)
    assert s["seek"]["state"] == "exhausted", s["seek"]
    assert s["outcome"] == "never_entered"
    assert "the seek visited all" in s["outcome_reason"] and "outside the [uncertainty] bounds" in s["outcome_reason"]


class _Regions:
    delta = 0.5  # "well inside" is f_Er <= -delta/2 = -0.25

    def f_Er(self, x):
        return x[1] if x[0] > 0 else 1.0


def test_the_state_machine_settles_moves_and_gives_up():
    box = CartesianBox([0.0, 0.0, 0.0], [0.05, 0.05, 1.0], [1.0, 1.0, 0.0])
    sk = Seek([np.array([0.1, 0.0, 0.0])], box.centre, box.half, box.mask, speed=0.1, settle_speed=0.01,
              settle_s=0.01, dt=0.001, regions=_Regions())
    r = np.zeros(3)
    moved = [sk.update(0.001 * k, r, None) for k in range(20)]
    assert sk.state == "moving" and any(moved)  # settled for 10 ms, then off to the next position
    for k in range(2000):
        sk.update(0.02 + 0.001 * k, r, None)
    assert sk.state == "exhausted" and sk.visited == 1 and sk.path_m == pytest.approx(0.1)
    sk.reset()
    inside = np.array([1.0, -1.0])
    for k in range(9):
        sk.update(0.001 * k, r, inside)
    assert sk.active  # seen well inside for 9 ms < settle_s: not yet found
    sk.update(0.009, r, inside)
    assert sk.state == "found" and not sk.active and sk.found_s == pytest.approx(0.009)


def test_a_tip_that_passes_through_the_reference_region_stops_the_box_but_does_not_end_the_seek():
    box = CartesianBox([0.0, 0.0, 0.0], [0.05, 0.05, 1.0], [1.0, 1.0, 0.0])
    sk = Seek([np.array([0.1, 0.0, 0.0])], box.centre, box.half, box.mask, speed=0.1, settle_speed=0.01,
              settle_s=0.01, dt=0.001, regions=_Regions())
    r = np.zeros(3)
    for k in range(20):
        sk.update(0.001 * k, r, None)
    assert sk.state == "moving"
    c = sk.centre.copy()
    assert not sk.update(0.02, r, np.array([1.0, -1.0]))  # well inside while moving: the box stops ...
    assert sk.state == "settling" and np.array_equal(sk.centre, c)
    for k in range(5):
        sk.update(0.021 + 0.001 * k, r, np.array([1.0, -1.0]))
    assert sk.active  # ... inside for 6 ms, then out again before settle_s: the seek goes on
    moved = [sk.update(0.03 + 0.001 * k, r, np.array([1.0, -0.1])) for k in range(30)]  # seen, only at the edge
    assert sk.state == "moving" and any(moved) and sk.active
    assert np.array_equal(sk.target, [0.1, 0.0, 0.0])  # on to the interrupted target, not past it


def test_the_paper_config_without_bounds_tracks_from_a_start_above_the_view():
    """Issue #16 (acceptance): paper.toml declares no [uncertainty]; with the default bounds the seek has a tour.

    A start above the view, 10.7 cm outside the nominal view at 100° (90° itself is 7 mm beyond the reach of the
    nominal 0.07 m tool): before the default bounds the tip entered at 0.57 s, left at 0.71 s, and the seek had
    0 positions to visit (left_view). Now it tracks.
    """
    cfg = with_changes(paper_config(), {"start": {"q": "auto", "side_deg": 100.0, "outside_m": 0.107}})
    from rfc.design import DEFAULT_BOUNDS

    assert all(cfg["uncertainty"][k] == "auto" for k in DEFAULT_BOUNDS)  # the defaults about the nominal values
    assert set(cfg["uncertainty"]) - set(DEFAULT_BOUNDS) == {"marker_scale", "marker_rotate_deg"}  # m > 1 only ...
    assert cfg["uncertainty"]["marker_scale"] == [] == cfg["uncertainty"]["marker_rotate_deg"]  # ... and absent: []
    res, s = simulate(cfg, duration=40.0)
    assert s["seek"]["positions"] > 1
    assert s["start_distance_outside_fov_m"] > 0.0  # the true tip starts outside the true view
    assert s["outcome"] == "tracked", s["outcome_reason"]
