"""The paper's experiment as issue #2 states its acceptance, over the full 60 s."""

import numpy as np
import pytest

from rfc.experiments import paper_config, simulate


@pytest.fixture(scope="module")
def paper():
    cfg = paper_config()
    assert cfg["sim"]["duration"] >= 60.0 and cfg["sim"]["saturate"] is False
    return simulate(cfg)


def test_paper_acceptance(paper):
    result, s = paper
    assert s["sim_seconds"] >= 60.0 and not s["diverged"] and s["no_nan"]
    assert s["start_outside_view"] is True
    assert s["start_distance_outside_fov_m"] >= 0.05
    assert s["entered_view_s"] is not None
    assert s["rms_error_last_period_V"] <= 0.02
    assert s["max_lyapunov_increase"] <= 1e-6 * s["lyapunov_initial"]
    assert s["peak_torque_fraction"] <= 1.0 and s["peak_velocity_fraction"] <= 1.0
    assert s["preconditions"]["P0"] and s["preconditions"]["P1"]
    # the estimates start from the paper's guesses
    assert s["initial_depth_estimate_m"] == pytest.approx(1.3, abs=1e-9)
    assert s["nominal_tool_length_m"] == pytest.approx(0.07)
    assert result.setup.cfg["camera"]["true"]["tilt_deg"] == 6.6


def test_paper_trajectory_is_the_papers(paper):
    result, s = paper
    log = result.log
    done = log["w"] >= 1.0
    t = log["t"][done]
    expected = np.stack([3.12 + 0.7 * np.cos(0.4 * t), 1.57 + 0.7 * np.sin(0.4 * t)], axis=1)
    np.testing.assert_allclose(log["x_d"][done], expected, atol=1e-12)
