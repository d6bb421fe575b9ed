"""The soak script in its CI length (30 s): no NaN, no stop, memory flat, tracking, every number reported.

The 10-minute run is a benchmark, not a test: ``scripts/soak.py`` (docs/reliability.md).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "soak.py"


@pytest.fixture(scope="module")
def soak():
    res = subprocess.run([sys.executable, str(SCRIPT), "--duration", "30"], capture_output=True, text=True,
                         timeout=600)
    report = json.loads(res.stdout.strip().splitlines()[-1])
    return res, report


def test_soak_30s_has_no_nan_and_does_not_stop(soak):
    res, r = soak
    assert res.returncode == 0, res.stdout + res.stderr
    assert (r["camera_rate_hz"], r["noise_std_V"], r["saturate"]) == (30.0, 0.01, True)
    assert r["nan_in"] == [] and not r["stopped_early"] and r["steps"] == 30000
    assert "energy residual" in res.stdout and "peak RSS at t = 15.0 s" in res.stdout


def test_soak_memory_stays_flat(soak):
    _, r = soak
    mem = r["memory"]
    ck, loop, end = mem["checkpoint"], mem["end_of_loop"], mem["end_of_simulation"]
    assert ck["t_s"] == pytest.approx(15.0, abs=1.0) and loop["t_s"] == pytest.approx(29.0, abs=1.0)
    assert end["t_s"] == pytest.approx(30.0)
    # the log is allocated and touched before the loop: the second half of the loop must not grow the process
    assert loop["peak_rss_mb"] <= ck["peak_rss_mb"] + 1.0, mem  # untouched (np.empty) it grew 1.2 MB here
    assert loop["rss_mb"] is None or loop["rss_mb"] <= ck["rss_mb"] + 1.0, mem


def test_soak_stays_in_view_with_a_30hz_camera(soak):
    """With the trajectory clock, the fade and the bounded pull the tip enters and never leaves."""
    _, r = soak
    assert r["entered_view_s"] is not None and r["final_error"] is not None
    assert not r["left_view_after_entry"] and r["final_error"] < 0.05, r


def test_soak_tracks_with_a_30hz_camera(soak):
    """Tracked (RMS ≤ 0.01 V over the last period) with x̂ predicted between frames, observer gain 0.1 and
    the dead zone on (29) from the declared 0.01 V (before them: 0.042 V at 60 s, diverged at 138 s)."""
    _, r = soak
    assert (r["declared_noise_V"], r["observer_gain"], r["between_frames"]) == (0.01, 0.1, "predict")
    assert r["rms_error_last_period"] is not None and r["rms_error_last_period"] <= 0.01, r
    assert r["outcome"] == "tracked" and r["saturated_steps"] == 0, r
    # the dead zone held the dynamic estimate: it moved less than 5 % of its nominal size
    assert r["theta_relative_change"]["theta_d"] < 0.05, r
