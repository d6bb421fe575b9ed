"""The paper's experiment (default config: the trajectory clock, the fade, the bounded pull,
scaled adaptation with projection) as issues #2 and #6 state their acceptance, over 60 s."""

import numpy as np
import pytest

from rfc.experiments import paper_config, simulate


@pytest.fixture(scope="module")
def paper():
    cfg = paper_config()
    assert cfg["sim"]["duration"] >= 60.0 and cfg["sim"]["saturate"] is False
    assert cfg["controller"]["reference"] == "clock" and cfg["adaptation"]["form"] == "scaled"
    return simulate(cfg)


def test_paper_acceptance(paper):
    result, s = paper
    assert s["sim_seconds"] >= 60.0 and not s["diverged"] and s["no_nan"]
    assert s["start_outside_view"] is True
    assert s["start_distance_outside_fov_m"] >= 0.05
    assert s["entered_view_s"] is not None
    assert s["rms_error_last_period"] <= 0.005  # issue #6 (issue #2 asked for 0.02)
    assert s["max_lyapunov_increase"] <= 1e-6 * s["lyapunov_initial"]
    assert abs(s["energy_residual"]) <= 0.01
    assert s["peak_torque_fraction"] <= 1.0 and s["peak_velocity_fraction"] <= 1.0
    assert s["preconditions"]["P0"] and s["preconditions"]["P1"]
    assert s["outcome"] == "tracked" and "RMS image error" in s["outcome_reason"]
    # the estimates start from the paper's guesses
    assert s["initial_depth_estimate_m"] == pytest.approx(1.3, abs=1e-9)
    assert s["nominal_tool_length_m"] == pytest.approx(0.07)
    assert result.setup.cfg["camera"]["true"]["tilt_deg"] == 6.6


def test_paper_adaptation_adapts(paper):
    """Spec 8.2: the default gains move θ̂ visibly within the run (the old L = 1e-3 moved θ̂_k by ~2e-6)."""
    _, s = paper
    change = s["theta_relative_change"]
    assert change["theta_k"] > 0.05 and change["theta_z"] > 0.01 and change["theta_d"] > 1e-3


def test_paper_trajectory_is_the_papers_on_the_clock(paper):
    """Once w = 1, x_d is the paper's circle with t replaced by the clock time ϑ − T_c."""
    result, s = paper
    log = result.log
    done = log["w"] >= 1.0
    assert done.sum() > 30000
    Tc = result.setup.cfg["cartesian"]["fade_s"]
    tau = log["clock"][done] - Tc
    expected = np.stack([3.12 + 0.7 * np.cos(0.4 * tau), 1.57 + 0.7 * np.sin(0.4 * tau)], axis=1)
    np.testing.assert_allclose(log["x_d"][done], expected, atol=1e-12)
    # inside the reference region the clock runs at the rate of time
    assert np.median(log["clock_rate"][done]) == pytest.approx(1.0)
