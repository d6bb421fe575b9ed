"""A user's own loop around the controller (issue #16, spec 9.1–9.2): the true plant
(:class:`rfc.simulation.Plant`), the configured camera sensor, and faults applied to its measurements
from outside the controller: frames dropped over time windows, and a delivery latency (the
measurement of time t handed to the controller at t + d).

``api="step"`` calls the public :meth:`rfc.controller.RegionalController.step` with
:class:`rfc.camera.Measurement` objects (``None`` when there is none); ``api="stepper"`` its compiled
closure :meth:`~rfc.controller.RegionalController.stepper` with [x, ẋ] and the seen code (the same
operations in the same order, tests/test_simulation.py; about twice as fast, so the 60 s runs of
tests/test_loss.py use it). Not part of the package: a user writes this loop; the controller must
survive whatever it feeds.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from rfc.camera import Measurement
from rfc.errors import RfcError
from rfc.simulation import Plant


def run(setup, duration: float, drops=(), latency_s: float = 0.0, api: str = "stepper", bad=None) -> dict:
    """Run ``setup`` for ``duration`` s; ``drops``: (t0, t1) windows (s) in which the controller is
    given no measurement; ``latency_s``: delivery delay of each frame (whole control periods).
    Returns arrays t, x (true image position), x_d, qr_d, tau, seen (what the controller was given),
    vision, clock, confidence, x_hat, and ``error`` ('' or the message of the :class:`rfc.errors.RfcError`
    that stopped it, the arrays up to the step before). ``bad``: {step index: x} frames handed to
    :meth:`~rfc.controller.RegionalController.step` with the position replaced by x; an RfcError from
    such a frame is kept in ``refused`` (k, message) and the step is taken again with None (a lost frame)."""
    c = setup.controller
    c.reset()
    sensor = setup.sensor
    sensor.reset()
    plant = Plant(setup.plant)
    dt = c.dt
    q, v = setup.q0.copy(), setup.qd0.copy()
    steps = int(round(duration / dt))
    lag = int(round(latency_s / dt))
    queue: deque = deque()
    step = c.stepper() if api == "stepper" else None
    m = np.zeros(4)
    zero4 = np.zeros(4)
    delivered = np.zeros(4)
    last_t = None
    meas = None
    n = steps + 1
    out = {"t": np.full(n, np.nan), "p": np.zeros((n, 3)), "x_d": np.zeros((n, 2)), "qr_d": np.zeros((n, c.n)),
           "tau": np.zeros((n, c.n)), "seen": np.zeros(n, bool), "vision": np.zeros(n), "clock": np.zeros(n),
           "confidence": np.zeros(n), "x_hat": np.zeros((n, 2))}
    error = ""
    refused = []
    k_end = n
    for k in range(n):
        t = k * dt
        p, pv = plant.tip_state(q, v)
        code = sensor.sample_into(t, p, pv, m)  # 2 a new frame, 1 the held one, 0 none
        taken = t if code == 2 else last_t if code == 1 else None
        if code == 2:
            last_t = t
        if lag:
            queue.append(None if code == 0 else (m.copy(), taken))
            item = queue.popleft() if len(queue) > lag else None
        else:
            item = None if code == 0 else (m, taken)
        if item is not None and any(t0 <= t < t1 for t0, t1 in drops):
            item = None
        fresh = 0
        if item is not None:
            fresh = 2 if (meas is None or meas.t != item[1]) else 1
            if fresh == 2:
                delivered[:] = item[0]
                meas = Measurement(delivered[:2].copy(), delivered[2:].copy(), item[1])
        else:
            meas = None
        if bad is not None and k in bad and fresh:
            try:
                c.step(t, q, v, Measurement(np.asarray(bad[k], float), delivered[2:].copy(), item[1]))
                raise AssertionError(f"step {k}: the bad measurement {bad[k]} was accepted")
            except RfcError as exc:
                refused.append((k, exc))
            fresh = 0
        try:
            if step is not None:
                tau = step(t, q, v, delivered if fresh else zero4, fresh)
            else:
                tau = c.step(t, q, v, meas)
        except RfcError as exc:
            error = str(exc)
            k_end = k
            break
        out["t"][k] = t
        out["p"][k] = p
        out["x_d"][k] = c.diag[1:3]
        out["qr_d"][k] = c.qr_d
        out["tau"][k] = tau
        out["seen"][k] = fresh > 0
        out["vision"][k] = c.vision
        out["clock"][k] = c.clock
        out["confidence"][k] = c.confidence
        out["x_hat"][k] = c.x_hat
        if k == steps:
            break
        q, v = plant.step(q, v, tau, dt)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            error = f"diverged at t = {t + dt:.4f} s"
            k_end = k + 1
            break
    res = {key: val[:k_end] for key, val in out.items()}
    res["x"] = setup.camera.project_each(res["p"])[0]
    res["error"] = error
    res["refused"] = refused
    return res


def rms_last_period(res: dict, period: float) -> float:
    """RMS of |x − x_d| over the last ``period`` s (as rfc.results.summarize)."""
    t = res["t"]
    m = t >= t[-1] - period - 1e-12
    return float(np.sqrt(np.mean(np.sum((res["x"][m] - res["x_d"][m]) ** 2, axis=1))))
