"""Issue #16 item 5: any trajectory size, and "tracked" means the tip follows the trajectory.

A circle of radius 0.005-0.02 V on the paper's SCARA ended "tracked" with an RMS of 0.0075-0.0088 V (0.37-1.7 x
its radius): the kinematic law (30) makes the tip wander by about 0.008 V on so small a motion (with L_k = 0 the
same run tracks to 3.5e-5 V). "tracked" now also asks RMS <= TRACKED_FRACTION x the extent, and the pre-flight
refuses a moving trajectory smaller than min_adaptive_extent with the kinematic law on.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from rfc.errors import InfeasibleError
from rfc.experiments import paper_config, simulate, with_changes
from rfc.outcome import TRACKED_FRACTION, TRACKED_RMS, tracked_rms
from rfc.preflight import check, min_adaptive_extent


def _setup(extent, unit="V", scale=1.0):
    return SimpleNamespace(trajectory=SimpleNamespace(extent=extent, kind="circle"),
                           camera_nominal=SimpleNamespace(unit=unit, image_scale=scale))


def test_the_tracked_bound_is_relative_below_0_04_V_and_absolute_above():
    assert TRACKED_FRACTION == 0.25
    assert tracked_rms(_setup(0.01)) == pytest.approx(0.0025)
    assert tracked_rms(_setup(0.001)) == pytest.approx(0.00025)
    assert tracked_rms(_setup(0.04)) == pytest.approx(TRACKED_RMS)
    assert tracked_rms(_setup(0.7)) == TRACKED_RMS  # the paper's circle and the sets: unchanged
    assert tracked_rms(_setup(0.0)) == TRACKED_RMS  # a set-point keeps the absolute bound
    assert tracked_rms(_setup(34.0, "px", 64.0)) == pytest.approx(TRACKED_RMS * 64.0)  # pixel_camera.toml
    assert tracked_rms(_setup(1.0, "px", 64.0)) == pytest.approx(0.25)
    assert min_adaptive_extent() == pytest.approx(TRACKED_RMS / TRACKED_FRACTION)


def _size(rep):
    return [f for f in rep.findings if f.check == "size"]


@pytest.mark.parametrize("radius", [0.001, 0.005, 0.01])
def test_a_tiny_circle_with_the_kinematic_law_is_refused_with_the_reason_and_the_fixes(radius):
    rep = check(with_changes(paper_config(), {"trajectory": {"radius": radius}}))
    (f,) = _size(rep)
    assert f.level == "infeasible" and f in rep.infeasible
    assert "trajectory.radius" in f.message and f"{radius:.3g} V" in f.message and "0.04 V" in f.message
    assert "gains.L_k = 0" in f.fix and "set-point" in f.fix and "trajectory.radius for an extent of at least 0.04 V" in f.fix
    with pytest.raises(InfeasibleError, match="size: trajectory.radius"):
        rep.raise_if_infeasible()


@pytest.mark.parametrize("changes", [{"trajectory": {"radius": 0.05}}, {"trajectory": {"radius": 0.0}},
                                     {"trajectory": {"radius": 0.01}, "gains": {"L_k": 0.0}}, {}])
def test_other_sizes_pass_the_size_check(changes):
    (f,) = _size(check(with_changes(paper_config(), changes)))
    assert f.level == "ok", f.message


def test_a_tiny_circle_without_the_kinematic_law_tracks_to_a_fraction_of_its_radius():
    res, s = simulate(with_changes(paper_config(), {"trajectory": {"radius": 0.01}, "gains": {"L_k": 0.0}}),
                      duration=40.0)
    assert s["outcome"] == "tracked", (s["outcome"], s["outcome_reason"])
    assert s["rms_error_last_period"] <= TRACKED_FRACTION * 0.01
    assert s["tracked_rms"] == pytest.approx(TRACKED_FRACTION * 0.01)


def test_a_tiny_circle_run_past_the_pre_flight_is_not_tracked_and_says_why():
    """The refused design, simulated anyway (build without the pre-flight's refusal): its RMS is below the
    absolute 0.01 V bound's reach of 'tracked' before issue #16 item 5, but above 0.25 x its radius."""
    from rfc.results import summarize
    from rfc.setup import build
    from rfc.simulation import simulate as run

    rep = check(with_changes(paper_config(), {"trajectory": {"radius": 0.01}}))
    assert rep.infeasible
    s = summarize(run(build(rep.cfg, rep.trajectory), duration=40.0))
    assert s["outcome"] == "stalled", (s["outcome"], s["outcome_reason"])
    assert s["rms_error_last_period"] > TRACKED_FRACTION * 0.01
    assert "the tip does not follow the circle" in s["outcome_reason"].lower()
    assert "× its radius 0.01 V" in s["outcome_reason"]
    assert np.isfinite(s["rms_error_last_period"])


def test_the_size_check_reads_any_kind_of_trajectory_and_names_its_key():
    from rfc.experiments import as_config, shipped

    cfg = as_config(shipped("lissajous"))
    from rfc.trajectory import for_config

    small = with_changes(cfg, {"trajectory": {"amplitude": [0.012, 0.01]}})
    ext = for_config(small).extent
    assert 0.012 <= ext <= np.hypot(0.012, 0.01)
    (f,) = _size(check(small))
    assert f.level == "infeasible" and "trajectory.amplitude" in f.message and f"{ext:.3g} V" in f.message
    (f,) = _size(check(cfg))
    assert f.level == "ok"
