"""Issue #16 (F1): a measurement no sensor can give (NaN, or far outside the sensor) handed to
RegionalController.step from a user's own loop is refused before any state changes, with an error naming
the measurement, its value, the time and the allowed range; the controller keeps working afterwards."""

from __future__ import annotations

import numpy as np
import pytest

from rfc.camera import Measurement
from rfc.errors import MeasurementError, RfcError
from rfc.experiments import paper_config, simulate
from rfc.setup import build
from userloop import rms_last_period, run


@pytest.fixture(scope="module")
def paper_setup():
    return build(paper_config())


def _state(c):
    return {k: np.array(getattr(c, k), copy=True) for k in ("theta_k", "theta_z", "theta_d", "clock", "confidence",
                                                              "x_hat", "vision")}


@pytest.mark.parametrize("x, key", [([np.nan, np.nan], "measurement.x"), ([1e6, -1e6], "measurement.x"),
                                    ([5.0, 6.0], "measurement.x"), ([0.1, np.inf], "measurement.x")])
def test_an_impossible_measurement_is_refused_before_any_state_changes(paper_setup, x, key):
    s = paper_setup
    c = s.controller
    c.reset()
    q, v = s.q0.copy(), s.qd0.copy()
    before = _state(c)
    with pytest.raises(MeasurementError) as e:
        c.step(0.0, q, v, Measurement(np.array(x), np.zeros(2), 0.0))
    msg = str(e.value)
    assert isinstance(e.value, RfcError) and e.value.key == key
    assert key in msg and "t = 0.0000 s" in msg and "[-5, 5] x [-5, 5]" in msg
    after = _state(c)
    for k in before:
        np.testing.assert_array_equal(before[k], after[k], err_msg=k)
    tau = c.step(0.0, q, v, None)  # the controller goes on
    assert np.all(np.isfinite(tau))


def test_a_measurement_just_outside_the_sensor_is_accepted_and_a_non_finite_velocity_refused(paper_setup):
    c = paper_setup.controller
    c.reset()
    q, v = paper_setup.q0.copy(), paper_setup.qd0.copy()
    with pytest.raises(MeasurementError, match="measurement.x_dot"):
        c.step(0.0, q, v, Measurement(np.array([0.0, 0.0]), np.array([np.nan, 0.0]), 0.0))
    c.step(0.0, q, v, Measurement(np.array([5.02, -5.01]), np.zeros(2), 0.0))  # noise at the edge: within 5 %


def test_a_nan_frame_at_20_s_is_refused_and_the_run_tracks_as_with_one_dropped_frame(paper_setup):
    """The newcomer's case: a NaN frame at t = 20 s raised SingularJacobianError ("lower L_k") and every later
    step raised again. Now: refused with MeasurementError, the step taken with None, and the run tracks with the
    last period's RMS ≤ 2× the run without a loss (the one-dropped-frame test's criterion)."""
    s = paper_setup
    k20 = int(round(20.0 / s.controller.dt))
    res = run(s, 60.0, bad={k20: [np.nan, np.nan]})
    assert res["error"] == ""
    assert len(res["refused"]) == 1
    k, exc = res["refused"][0]
    assert k == k20 and isinstance(exc, MeasurementError) and "t = 20.0000 s" in str(exc)
    assert not res["seen"][k20] and res["seen"][k20 + 1]
    base = simulate(paper_config())[1]["rms_error_last_period"]
    rms = rms_last_period(res, s.trajectory.period)
    assert rms <= 2.0 * base, (rms, base)
    assert res["clock"][k20 + 1] > res["clock"][k20 - 1]


@pytest.mark.parametrize("m, key", [([np.nan, 0.0, 0.0, 0.0], "measurement.x"), ([1e6, -1e6, 0.0, 0.0], "measurement.x"),
                                    ([5.0, 6.0, 0.0, 0.0], "measurement.x"), ([0.1, np.inf, 0.0, 0.0], "measurement.x"),
                                    ([0.0, 0.0, np.nan, 0.0], "measurement.x_dot")])
def test_the_checked_stepper_refuses_what_step_refuses_before_any_state_changes(paper_setup, m, key):
    """Issue #19's newcomer (finding 14): the compiled stepper of a user's own loop took a NaN frame and failed
    later with a misleading SingularJacobianError; stepper(check_measurements=True) refuses it as step does."""
    s = paper_setup
    c = s.controller
    c.reset()
    q, v = s.q0.copy(), s.qd0.copy()
    step = c.stepper(check_measurements=True)
    before = _state(c)
    with pytest.raises(MeasurementError) as e:
        step(0.0, q, v, np.array(m), 2)
    assert e.value.key == key and "t = 0.0000 s" in str(e.value)
    after = _state(c)
    for k in before:
        np.testing.assert_array_equal(before[k], after[k], err_msg=k)
    assert np.all(np.isfinite(step(0.0, q, v, np.zeros(4), 0)))  # it goes on
    # the edge's noise margin is accepted, as by step
    step(0.0, q, v, np.array([5.02, -5.01, 0.0, 0.0]), 2)


def test_the_checked_stepper_gives_the_unchecked_torques_bit_for_bit():
    """The check only reads m: on a run's real frames both closures give the same τ at every step."""
    from rfc.simulation import Plant

    out = []
    for check in (False, True):
        s = build(paper_config())
        c, sensor, plant = s.controller, s.sensor, Plant(s.plant)
        c.reset()
        sensor.reset()
        step, m = c.stepper(check_measurements=check), np.zeros(4)
        q, v, taus = s.q0.copy(), s.qd0.copy(), []
        for k in range(3000):
            t = k * c.dt
            p, pv = plant.tip_state(q, v)
            code = sensor.sample_into(t, p, pv, m)
            tau = step(t, q, v, m, code).copy()
            taus.append(tau)
            q, v = plant.step(q, v, tau, c.dt)
        out.append(np.array(taus))
    assert np.array_equal(out[0], out[1])
