"""The observer gain designed from a declared noise level (rfc.design.observer_gain; docs/theory.md,
"Noise": "An observer gain from the declared noise"; issue #16, the fault set's noise range)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfc.design import observer_gain
from rfc.errors import ConfigError
from rfc.experiments import paper_config, with_changes

Q_SQRT = 0.0058  # the config's default controller.prediction_noise (V/√s)
E_BIAS = 0.07  # the config's default controller.prediction_bias (1)


def _error_variance(K, Q, R):
    """The stationary variance of x̂ − x after a frame for the observer x̂ ← K x_m + (1 − K) x̂⁻ on the
    random walk x⁺ = x + w (var Q) measured as x + n (var R): ε⁺ = (1 − K)(ε + w) − K n."""
    return ((1 - K) ** 2 * Q + K ** 2 * R) / (1 - (1 - K) ** 2)


@pytest.mark.parametrize("sigma, rate", [(0.01, 30.0), (0.01, 1000.0), (0.001, 30.0), (0.005, 200.0), (1e-4, 30.0)])
def test_the_gain_is_the_fixed_point_of_the_riccati_recursion_and_minimises_the_error_variance(sigma, rate):
    K = observer_gain(sigma, rate, Q_SQRT)
    Q, R = Q_SQRT ** 2 / rate, sigma ** 2
    # the Kalman recursion from P = R, iterated to its steady state
    P = R
    for _ in range(20000):
        Pm = P + Q
        Kk = Pm / (Pm + R)
        P = (1 - Kk) * Pm
    assert K == pytest.approx(Kk, rel=1e-9)
    assert 0.0 < K < 1.0
    # no other gain of the same observer leaves less error variance
    Ks = np.linspace(1e-4, 1.0, 20001)
    assert _error_variance(K, Q, R) <= _error_variance(Ks, Q, R).min() * (1 + 1e-9)
    # and a Monte Carlo of that observer agrees with the stationary variance to a few per cent
    rng = np.random.default_rng(1)
    n = 200000
    x = np.cumsum(rng.normal(0.0, math.sqrt(Q), n))
    xm = x + rng.normal(0.0, sigma, n)
    xh, err = 0.0, np.empty(n)
    for j in range(n):
        xh = K * xm[j] + (1 - K) * xh
        err[j] = xh - x[j]
    assert np.var(err[1000:]) == pytest.approx(_error_variance(K, Q, R), rel=0.05)


def test_no_declared_noise_means_each_frame_as_it_is_and_more_noise_or_a_faster_camera_lower_the_gain():
    assert observer_gain(0.0, 30.0, Q_SQRT) == 1.0 and observer_gain(0.0, 1000.0, Q_SQRT) == 1.0
    ks = [observer_gain(s, 100.0, Q_SQRT) for s in (1e-4, 1e-3, 5e-3, 1e-2, 5e-2)]
    assert all(a > b for a, b in zip(ks, ks[1:]))
    ks = [observer_gain(0.01, r, Q_SQRT) for r in (30.0, 100.0, 300.0, 1000.0)]
    assert all(a > b for a, b in zip(ks, ks[1:]))
    # small λ: K ≈ √λ
    lam = Q_SQRT ** 2 / 1000.0 / 0.01 ** 2
    assert observer_gain(0.01, 1000.0, Q_SQRT) == pytest.approx(math.sqrt(lam), rel=0.01)


@pytest.mark.parametrize("sigma, rate, bias", [(0.01, 30.0, 0.02), (0.01, 1000.0, 0.02), (0.001, 60.0, 0.1),
                                               (0.005, 200.0, 0.005)])
def test_with_a_prediction_bias_the_gain_minimises_noise_plus_lag(sigma, rate, bias):
    T, Q, R = 1.0 / rate, Q_SQRT ** 2 / rate, sigma ** 2
    K = observer_gain(sigma, rate, Q_SQRT, bias)

    def cost(k):
        return _error_variance(k, Q, R) + (bias * T * (1 - k) / k) ** 2

    Ks = np.linspace(1e-4, 1.0, 200001)
    assert cost(K) <= cost(Ks).min() * (1 + 1e-6)
    # a lag can only call for a larger gain than the noise alone, and more lag for a larger one still
    assert observer_gain(sigma, rate, Q_SQRT) < K < observer_gain(sigma, rate, Q_SQRT, 2 * bias) <= 1.0
    assert observer_gain(0.0, rate, Q_SQRT, bias) == 1.0


@pytest.mark.parametrize("args, key", [((0.01, 30.0, Q_SQRT, -0.1), "controller.prediction_bias"),((-0.01, 30.0, Q_SQRT), "adaptation.noise_level"),
                                       ((math.nan, 30.0, Q_SQRT), "adaptation.noise_level"),
                                       ((0.01, 0.0, Q_SQRT), "camera.sensor.rate_hz"),
                                       ((0.01, 30.0, 0.0), "controller.prediction_noise"),
                                       ((0.01, 30.0, math.inf), "controller.prediction_noise")])
def test_bad_input_to_the_gain_names_the_key(args, key):
    with pytest.raises(ConfigError) as e:
        observer_gain(*args)
    assert e.value.key == key


def test_bad_config_values_are_refused_with_key_value_and_range():
    for changes, key, allowed in (({"controller": {"observer_gain": "guess"}}, "controller.observer_gain", "auto"),
                                  ({"controller": {"prediction_noise": 0.0}}, "controller.prediction_noise", "> 0.0"),
                                  ({"controller": {"prediction_bias": -0.1}}, "controller.prediction_bias", ">= 0.0")):
        with pytest.raises(ConfigError) as e:
            with_changes(paper_config(), changes)
        assert e.value.key == key and allowed in str(e.value)


def test_the_built_controller_gets_the_designed_gain_from_the_declared_noise_never_the_true_one():
    from rfc.setup import build

    declared = build(with_changes(paper_config(), {"camera": {"sensor": {"rate_hz": 30.0, "noise_std": 0.0}},
                                                   "adaptation": {"noise_level": 0.01}}))
    speed = 0.7 * 0.4  # paper.toml's r |ω| (V/s)
    assert declared.controller.observer_gain == pytest.approx(observer_gain(0.01, 30.0, Q_SQRT, E_BIAS * speed),
                                                              rel=1e-12)
    assert declared.cfg["_design"]["controller.observer_gain"] == declared.controller.observer_gain
    undeclared = build(with_changes(paper_config(), {"camera": {"sensor": {"rate_hz": 30.0, "noise_std": 0.01}}}))
    assert undeclared.controller.observer_gain == 1.0  # the true noise is not read
    given = build(with_changes(paper_config(), {"adaptation": {"noise_level": 0.01},
                                                "controller": {"observer_gain": 0.3}}))
    assert given.controller.observer_gain == 0.3 and "controller.observer_gain" not in given.cfg["_design"]


@pytest.mark.parametrize("rate_hz", [30.0, 1000.0])
def test_the_paper_run_with_0_01_V_of_declared_noise_tracks(rate_hz):
    """With K = 1 (each noisy frame taken as it is) this run diverged at 50.7 s at 1 kHz
    (docs/theory.md, "Noise"); with the designed gain it must track over the full 60 s."""
    from rfc.errors import DivergenceError
    from rfc.results import summarize
    from rfc.setup import build
    from rfc.simulation import simulate

    setup = build(with_changes(paper_config(), {"camera": {"sensor": {"rate_hz": rate_hz, "noise_std": 0.01}},
                                                "adaptation": {"noise_level": 0.01}}))
    assert setup.controller.observer_gain < 0.5  # not K = 1: the declared noise was designed for
    try:
        result = simulate(setup)
    except DivergenceError as exc:  # pragma: no cover - reported through the outcome below
        result = exc.result
    s = summarize(result)
    assert s["outcome"] == "tracked", (s["outcome"], s.get("error"), s["rms_error_last_period"])
    assert s["rms_error_last_period"] <= 0.01 and s["peak_torque_fraction"] <= 1.0
    # the dynamic estimates do not drift (K = 1: θ̂_d moved 15 % in the first 10 s, 3600 % by 50.7 s)
    assert s["theta_relative_change"]["theta_d"] < 0.05
