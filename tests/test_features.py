"""rfc.features: the per-feature RMS and the orientation error of marker 1 -> 2, on synthetic logs
whose answers are known in closed form (issue #18, the summary keys of the contract)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfc import features
from rfc.results import _rms_window

DT = 0.01
T = np.arange(0.0, 20.0 + DT / 2, DT)
PERIOD = 5.0
W = np.clip(T / 4.0, 0.0, 1.0)  # w reaches 1 at 4 s
PATTERN = np.array([[3.0, 1.5], [3.3, 1.5], [3.0, 1.9]])  # marker 1 -> 2 along +u


def desired():
    """Three markers translating on a circle of 0.2 about their rest places: (N, 6)."""
    c = 0.2 * np.c_[np.cos(0.4 * T), np.sin(0.4 * T)]
    return (PATTERN[None] + c[:, None]).reshape(len(T), -1)


def test_per_feature_rms_is_each_features_own_error_over_the_last_period():
    xd = desired()
    x = xd.copy().reshape(len(T), 3, 2)
    # feature 1: a constant error 0.003 along u; feature 2: 0.004 sin(2π t / 2.5) along v (RMS 0.004/√2 over
    # whole periods of 2.5 s); feature 3: none. Before 4 s (w < 1) a large error that must not count
    x[:, 0, 0] += 0.003
    x[:, 1, 1] += 0.004 * np.sin(2 * np.pi * T / 2.5)
    x[T < 4.0] += 0.5
    x = x.reshape(len(T), 6)
    seen = np.ones(len(T))
    out = features.feature_summary(T, x, xd, seen, W, PERIOD)
    rms = out["rms_error_last_period_per_feature"]
    assert len(rms) == 3
    assert rms[0] == pytest.approx(0.003, rel=1e-9)
    # the window [15, 20] holds 501 samples: two whole periods plus one sample at a zero of the sine
    assert rms[1] == pytest.approx(0.004 / math.sqrt(2), rel=2e-3)
    assert rms[2] == pytest.approx(0.0, abs=1e-15)
    # 1 -> 2 is d = (0.3, 0) desired and d + (−0.003, 0.004 sin) here: the error is that vector's angle
    a = np.degrees(np.arctan2(0.004 * np.sin(2 * np.pi * T / 2.5), 0.297))[T >= 15.0 - 1e-9]
    o = out["orientation_error_deg_last_period"]
    assert o["max"] == pytest.approx(np.abs(a).max(), rel=1e-9)
    assert o["rms"] == pytest.approx(np.sqrt(np.mean(a ** 2)), rel=1e-9)
    assert o["max"] == pytest.approx(math.degrees(math.atan(0.004 / 0.297)), rel=1e-4)
    # the same samples as the summary's rms_error_last_period (rfc.results) for each feature alone
    for i in range(3):
        e = np.linalg.norm(x[:, 2 * i:2 * i + 2] - xd[:, 2 * i:2 * i + 2], axis=1)
        assert rms[i] == pytest.approx(_rms_window(T, e, T[-1] - PERIOD, T[-1]), rel=1e-12, abs=1e-18)


def test_orientation_error_follows_a_known_rotation():
    xd = desired().reshape(len(T), 3, 2)
    delta = np.radians(2.0) * np.sin(2 * np.pi * T / 2.5)  # x turned about marker 1 by δ(t)
    d = xd - xd[:, :1]
    c, s = np.cos(delta)[:, None], np.sin(delta)[:, None]
    x = xd[:, :1] + np.stack([c * d[..., 0] - s * d[..., 1], s * d[..., 0] + c * d[..., 1]], axis=-1)
    e = features.orientation_error_deg(x.reshape(len(T), 6), xd.reshape(len(T), 6))
    np.testing.assert_allclose(e, np.degrees(delta), atol=1e-9)
    out = features.feature_summary(T, x.reshape(len(T), 6), xd.reshape(len(T), 6), np.ones(len(T)), W, PERIOD)
    o = out["orientation_error_deg_last_period"]
    assert o["rms"] == pytest.approx(2.0 / math.sqrt(2), rel=2e-3)
    assert o["max"] == pytest.approx(2.0, rel=1e-4)  # a sample within 0.005 s of each peak (t = 15.625 + 2.5 k)
    # marker 1 is the pivot: its error is zero; marker 2's is 2 |d| sin(|δ|/2)
    rms = out["rms_error_last_period_per_feature"]
    assert rms[0] == pytest.approx(0.0, abs=1e-15) and rms[1] > 0 and rms[2] > rms[1]  # |d₃| = 0.4 > |d₂| = 0.3


def test_orientation_wraps_across_the_half_turn():
    xd = np.array([[0.0, 0.0, -1.0, 0.01]])  # 1 -> 2 at 179.4°
    x = np.array([[0.0, 0.0, -1.0, -0.01]])  # at -179.4°
    e = features.orientation_error_deg(x, xd)
    assert e[0] == pytest.approx(2 * math.degrees(math.atan(0.01)), rel=1e-9)  # +1.15° past 180°, not −358.9°
    assert features.orientation(np.array([[0.0, 0.0, 0.0, 1.0]]))[0] == pytest.approx(math.pi / 2)


def test_no_window_before_w_reaches_1_and_one_feature_has_no_orientation():
    xd = desired()[:, :2]
    x = xd + 0.001
    w_late = np.clip(T / 18.0, 0.0, 1.0)  # w = 1 only at 18 s: no whole last period of 5 s
    out = features.feature_summary(T, x, xd, np.ones(len(T)), w_late, PERIOD)
    assert out == {"rms_error_last_period_per_feature": None}
    out = features.feature_summary(T, x, xd, np.ones(len(T)), W, PERIOD)
    assert set(out) == {"rms_error_last_period_per_feature"}
    assert out["rms_error_last_period_per_feature"][0] == pytest.approx(0.001 * math.sqrt(2), rel=1e-9)
    # never seen: no window either; seen (N, m) counts when every marker is seen
    assert features.last_period_window(T, np.zeros(len(T)), W, PERIOD) is None
    sm = np.ones((len(T), 2))
    sm[T < 6.0, 1] = 0
    idx = features.last_period_window(T, sm, W, PERIOD)
    assert idx is not None and T[idx[0]] == pytest.approx(15.0)
    sm[:, 1] = 0
    assert features.last_period_window(T, sm, W, PERIOD) is None


def test_non_finite_samples_are_left_out_and_bad_shapes_refused():
    xd = desired()
    x = xd + np.tile([0.002, 0.0, 0.0, 0.0, 0.0, 0.0], (len(T), 1))
    x[-10:, 2:4] = np.nan  # marker 2 lost (behind the camera) at the end
    out = features.feature_summary(T, x, xd, np.ones(len(T)), W, PERIOD)
    assert out["rms_error_last_period_per_feature"][0] == pytest.approx(0.002, rel=1e-9)
    assert out["rms_error_last_period_per_feature"][1] == pytest.approx(0.0, abs=1e-15)
    assert math.isfinite(out["orientation_error_deg_last_period"]["rms"])
    with pytest.raises(ValueError, match="2m"):
        features.feature_errors(np.zeros((3, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="differ"):
        features.feature_errors(np.zeros((3, 4)), np.zeros((3, 6)))
    with pytest.raises(ValueError, match="m >= 2"):
        features.orientation(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="period"):
        features.feature_summary(T, x, xd, np.ones(len(T)), W, 0.0)
