"""The closed loop: a true plant (any object with :mod:`rfc.plants`' protocol), sampled camera, controller; logging.

Fixed step ``sim.dt`` (1 kHz by default): at every step the camera samples the true tool
tip (the plant's ``tip_state``; at the camera's own rate, held in between), the controller
computes τ from (q, q̇, measurement, t), and the plant advances by dt under τ (its
``step``). The default plant (:class:`rfc.plants.PinocchioPlant`) is ABA with
semi-implicit Euler, q̇ ← q̇ + dt q̈, q ← q ⊕ dt q̇; ``sim.plant = "mujoco"`` is
:class:`rfc.plants.MujocoPlant`; ``simulate(setup, plant=obj)`` takes any other.

A divergence (NaN, a joint speed above ``sim.max_joint_speed``, or a controller
error such as a singular Ĵ) stops the run with :class:`rfc.errors.DivergenceError`
whose ``result`` keeps the log up to that step.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import pinocchio as pin
from numba import njit

from .law import DIAG, STATE, control_step_pre
from .law_m import marker_states as _marker_states
from .layout import Layout
from .sensor import SAMPLE_NEW, SAMPLE_NO_V, sample_step, sget
from .errors import DivergenceError, RfcError, TorqueLimitError
from .plants import PinocchioPlant, _euler, bind_plant, check_plant  # noqa: F401 - _euler: scripts/bench.py

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


#: The Pinocchio plant under its old name (it moved to :mod:`rfc.plants`).
Plant = PinocchioPlant

#: the loop's own record (:attr:`ClosedLoop.record`), one row a logged step; ``logged``: the log's name
#: (``meas`` is cut into x_meas, xd_meas; ``meas_t`` becomes meas_age)
#: the plant's rows, shared by :data:`LOOP` and :data:`LOOP_M`
_PLANT_ROWS = [
    ("t", 1, "t", "s", "time (s)"),
    ("q", "nq", "q", "rad", "joint positions (rad)"),
    ("qd", "n", "qd", "rad/s", "joint velocities (rad/s)"),
    ("tau", "n", "tau", "N m", "applied joint torques (N m)"),
]
LOOP = Layout("loop record", _PLANT_ROWS + [
    ("r_t", 3, "r_t", "m", "true tool-tip position (m)"),
    ("seen", 1, "seen", "-", "1 when the controller had a measurement of the tip"),
    ("meas", 4, "x_meas", "image", "the held measurement [x, ẋ] (stale when not seen)"),
    ("sensor_why", 1, "sensor_why", "-", "why not (rfc.camera.WHY_NAMES): 0 measured, 1 out of view, 2 frame dropped, "
                                         "3 occluded, 4 no frame arrived yet (latency)"),
    ("meas_t", 1, "meas_age", "s", "the time the held measurement's image was taken (s)"),
    ("tau_peak", "n", "", "N m", "max |τ commanded| per joint over every step so far, not only the logged ones "
                                 "(N m; not logged: Result.tau_peak, the summary's peak_torque_fraction)"),
])
#: the signals of the log that no single row of LOOP, STATE or DIAG holds as it is: name -> (size, meaning)
DERIVED = {
    "x": ("2", "true image position of the tip, also when not seen (image units)"),
    "x_meas": ("2", "measured image position, NaN when not seen (image units)"),
    "xd_meas": ("2", "measured image velocity, NaN when not seen (image units/s)"),
    "meas_age": ("1", "age of the measurement the controller had: t minus the time its image was taken (s); "
                      "NaN when none"),
    "Z": ("1", "true depth of the tip (m)"),
}
#: the log's signals in their order (each described by its table row or DERIVED)
LOG_ORDER = ("t", "q", "qd", "tau", "tau_cmd", "r", "r_t", "x", "x_meas", "xd_meas", "seen", "sensor_why", "meas_age",
             "x_d", "w", "mode", "Z", "Z_hat", "cond_J", "det_B", "clock", "clock_rate", "fade", "dissipation",
             "proj_k", "proj_z", "adapt_factor", "mod_d", "mod_k", "mod_z", "x_hat", "s_hat", "qr_d", "theta_d",
             "theta_k", "theta_z", "box_centre", "confidence", "vision", "prediction_s")


@njit(cache=True)
def _sense_and_pre(Cc, st, noise, t, p, v, m, zero4, p_buf, why_buf, P, I, S, qd, J6, H):
    """The camera's :func:`rfc.camera.sample_step` of the true tip (p, v) into ``m``, then the
    controller's :func:`rfc.controller.control_step_pre` with the held sample (``zero4`` when
    not seen), in one kernel; p is copied into ``p_buf`` and the sensor's why-not code and image
    time into ``why_buf`` (the loop's record). Returns the
    sample's code + 8 x the pre kernel's status, or the sample's code alone when it is
    SAMPLE_NO_V or SAMPLE_REFILL (then the controller has not run)."""
    for i in range(3):
        p_buf[i] = p[i]
    seen = sample_step(Cc, st, t, p, v, True, noise, m)
    why_buf[0] = sget(st, "why")
    why_buf[1] = sget(st, "taken")
    if seen >= SAMPLE_NO_V:
        return seen
    status = control_step_pre(P, I, S, t, qd, J6, H, m if seen else zero4, seen, True)
    return seen + 8 * status


# _sense_and_pre inlines the sensor's and the law's kernels and tables: its cache follows their files
from . import adaptation as _adaptation, law as _law, layout as _layout, regions as _regions  # noqa: E402
from . import regressors as _regressors, sensor as _sensor, trajectory as _trajectory  # noqa: E402
@njit(cache=True)
def _sample_markers(Cs, sts, noises, t, P, V, bufs, meas, flags, why, taken, i0, states, J6, H, rel, v):
    """:meth:`rfc.sensor.MarkerSensor.sample_markers` from marker ``i0`` on, as one kernel over the markers' sensors
    (``Cs``, ``sts``, ``noises``: each one's :meth:`~rfc.sensor.CameraSensor.kernel_arrays` and
    :attr:`~rfc.sensor.CameraSensor.noise_block`): per marker :func:`rfc.sensor.sample_step` into ``bufs[i]``,
    its flag, why and frame time, its [x, ẋ] into ``meas``. Returns (i, code): the first marker whose code needs
    Python (≥ SAMPLE_NO_V: :meth:`~rfc.sensor.CameraSensor.after_sample`), or (m, 0) when all are done. With
    ``states`` and ``i0`` = 0 it first writes the true markers' states P, V (:func:`rfc.law_m.marker_states` of the true flange's
    J6, H at q̇ = v, the markers at ``rel``)."""
    m = P.shape[0]
    if states and i0 == 0:
        _marker_states(J6, H, rel, v, P, V)
    for i in range(i0, m):
        code = sample_step(Cs[i], sts[i], t, P[i], V[i], True, noises[i], bufs[i])
        if code >= SAMPLE_NO_V:
            return i, code
        flags[i] = code
        why[i] = sget(sts[i], "why")
        taken[i] = sget(sts[i], "taken")
        meas[2 * i] = bufs[i, 0]
        meas[2 * i + 1] = bufs[i, 1]
        meas[2 * m + 2 * i] = bufs[i, 2]
        meas[2 * m + 2 * i + 1] = bufs[i, 3]
    return m, 0


from .layout import follow_sources  # noqa: E402

CACHE_FLUSHED = follow_sources((_sense_and_pre, _sample_markers), _law, _sensor, _layout, _adaptation, _regions, _regressors,
                               _trajectory)


class ClosedLoop:
    """One step of the loop without logging: camera → controller → plant (what the bench times).

    The loop's own signals live in one array, :attr:`record` = [t, q, q̇, τ applied, tip
    position p, seen, x, ẋ] (q, q̇ before the plant's step; x, ẋ the held measurement,
    stale when not seen), so that logging a step is one copy.
    """

    def __init__(self, setup, plant=None):
        """``plant``: any object with the plant protocol (:mod:`rfc.plants`), or None for the
        setup's own (``setup.physics``, the plant ``sim.plant`` names; :func:`rfc.setup.build`
        makes it). TypeError/ValueError when ``plant`` lacks the protocol or has other sizes."""
        self.setup = setup
        self.dt = setup.cfg["sim"]["dt"]
        self.max_speed = setup.cfg["sim"]["max_joint_speed"]
        self.controller = setup.controller
        self.sensor = setup.sensor
        nq, n = setup.plant.nq, setup.plant.nv
        if plant is None:
            plant = getattr(setup, "physics", None)
            if plant is None:  # a Setup made by hand, without build()
                plant = PinocchioPlant(setup.plant, saturate=setup.cfg["sim"]["saturate"])
        check_plant(plant, nq, n)
        self.plant = plant
        self.saturate = bool(setup.cfg["sim"]["saturate"])
        self.effort = setup.plant.effort_limit.copy()
        self.layout = LOOP.slots({"nq": nq, "n": n})
        self.record = np.zeros(LOOP.total({"nq": nq, "n": n}))
        view = {key: self.record[a:a + m] for key, (a, m) in self.layout.items()}
        self._q, self._v, self._tau, self._p, self._m = view["q"], view["qd"], view["tau"], view["r_t"], view["meas"]
        self._iseen = self.layout["seen"][0]
        self._iwhy, self._itaken = self.layout["sensor_why"][0], self.layout["meas_t"][0]
        self._zero4 = np.zeros(4)
        self.reset()
        self._bind()

    @property
    def q(self) -> np.ndarray:
        """Joint positions now (a view of :attr:`record`, updated in place)."""
        return self._q

    @q.setter
    def q(self, value) -> None:
        self._q[:] = value

    @property
    def v(self) -> np.ndarray:
        """Joint velocities now (a view of :attr:`record`, updated in place)."""
        return self._v

    @v.setter
    def v(self, value) -> None:
        self._v[:] = value

    def reset(self) -> None:
        self.controller.reset()
        self.sensor.reset()
        self.record[:] = 0.0
        self._q[:] = self.setup.q0
        self._v[:] = self.setup.qd0
        self.plant.reset(self._q, self._v)
        self.k = 0

    def _bind(self) -> None:
        """:meth:`control_fast` and :meth:`advance` as closures over the loop's arrays, the
        plant's ``tip_state``/``advance`` (:func:`rfc.plants.bind_plant`: the plant's own fast
        closures when it has ``bind``, as the Pinocchio plant does), the sensor and the
        controller (the same calls as CameraSensor.sample_into and
        RegionalController.step_measured, without the look-ups between them). The camera's
        sample and the controller's pre kernel are one compiled call (:func:`_sense_and_pre`),
        unless the controller's ``_core`` is replaced (tests/test_law.py): then its
        :meth:`~rfc.controller.RegionalController.stepper`."""
        rec, dt = self.record, self.dt
        q, v, tau_buf, p_buf, m, zero4, iseen = self._q, self._v, self._tau, self._p, self._m, self._zero4, self._iseen
        tip_state, plant_advance = bind_plant(self.plant, q, v, dt, self.max_speed)
        lwa = _LWA
        iwhy, itaken = self._iwhy, self._itaken
        why_buf = rec[iwhy:iwhy + 2]  # [sensor_why, meas_t], adjacent in the layout
        sensor = self.sensor
        Cc, st = sensor.kernel_arrays()
        saturate, effort, neg_effort = self.saturate, self.effort, -self.effort
        a_pk, n_pk = self.layout["tau_peak"]
        peak, absv = rec[a_pk:a_pk + n_pk], np.empty(n_pk)
        fused = self.controller.kernel_inputs()

        if fused is None:
            sample = sensor.sample_into
            step = self.controller.stepper()

            def control_fast():
                t = self.k * dt
                rec[0] = t
                p, pv = tip_state()
                p_buf[:] = p
                seen = sample(t, p, pv, m)  # 2: a new frame, 1: the held one, 0: not seen
                rec[iwhy] = sget(st, "why")
                rec[itaken] = sget(st, "taken")
                if seen:
                    rec[iseen] = 1.0
                    tau_cmd = step(t, q, v, m, seen)
                else:
                    rec[iseen] = 0.0
                    tau_cmd = step(t, q, v, zero4, 0)
                np.maximum(peak, np.abs(tau_cmd, out=absv), out=peak)  # every step (issue #16)
                if saturate:
                    np.clip(tau_cmd, neg_effort, effort, out=tau_buf)
                else:
                    tau_buf[:] = tau_cmd
                return t, tau_cmd, tau_buf
        else:
            P, I, S, kmodel, kdata, fid, oMf = fused
            cfj, finish, sense_pre = pin.computeFrameJacobian, self.controller.finisher(), _sense_and_pre
            delivered = sensor.delivered

            def control_fast():
                t = self.k * dt
                rec[0] = t
                p, pv = tip_state()
                J6 = cfj(kmodel, kdata, q, fid, lwa)
                code = sense_pre(Cc, st, sensor.noise_block, t, p, pv, m, zero4, p_buf, why_buf, P, I, S, v, J6,
                                 oMf.homogeneous)
                if code >= SAMPLE_NO_V and code < 8:  # the next noise/dropout block (rare): the camera, then the pre kernel
                    seen = sensor.after_sample(code, t, p_buf.copy(), pv, True, m)
                    status = control_step_pre(P, I, S, t, v, J6, oMf.homogeneous, m if seen else zero4, seen, True)
                    rec[iwhy] = sget(st, "why")
                    rec[itaken] = sget(st, "taken")
                else:
                    seen = code & 7
                    status = code >> 3
                if seen:
                    if seen == SAMPLE_NEW:
                        delivered(m)
                    rec[iseen] = 1.0
                else:
                    rec[iseen] = 0.0
                tau_cmd = finish(t, q, v, seen, status)
                np.maximum(peak, np.abs(tau_cmd, out=absv), out=peak)  # every step (issue #16)
                if saturate:
                    np.clip(tau_cmd, neg_effort, effort, out=tau_buf)
                else:
                    tau_buf[:] = tau_cmd
                return t, tau_cmd, tau_buf

        def advance(tau):
            ok = plant_advance(tau)
            self.k += 1
            return ok

        control_fast.__doc__ = "Camera and controller at t_k into :attr:`record`: returns (t, τ commanded, τ applied)."
        advance.__doc__ = ClosedLoop.advance.__doc__
        self.control_fast, self.advance = control_fast, advance

    def control_fast(self) -> tuple[float, np.ndarray, np.ndarray]:
        """Camera and controller at t_k into :attr:`record`: returns (t, τ commanded, τ applied)."""
        self._bind()
        return self.control_fast()

    def control(self):
        """Camera and controller at t_k: returns (t, tip position p, measurement, τ commanded, τ applied)."""
        t, tau_cmd, tau = self.control_fast()
        return t, self._p, self.sensor.last if self.record[self._iseen] else None, tau_cmd, tau

    def advance(self, tau: np.ndarray) -> bool:
        """The plant's step from t_k to t_k+1 under τ (in place); False once q is not finite or a
        joint is faster than ``sim.max_joint_speed`` (the divergence check of :func:`simulate`)."""
        self._bind()
        return self.advance(tau)

    def step(self) -> bool:
        """One whole period: :meth:`control_fast` then :meth:`advance`."""
        return self.advance(self.control_fast()[2])


#: the loop's record for m > 1 markers (issue #18; :class:`MarkerLoop`): as :data:`LOOP`, with the held
#: measurements of every marker and their flags
LOOP_M = Layout("markers loop record", _PLANT_ROWS + [
    ("r_t", 3, "r_t", "m", "true tool-tip position, marker 1 (m)"),
    ("seen", 1, "seen", "-", "1 when the controller had a measurement of at least one marker"),
    ("meas", "4*m", "x_meas", "image", "the held measurements [x₁ … x_m, ẋ₁ … ẋ_m] (stale when not seen)"),
    ("sensor_why", "m", "sensor_why", "-", "per marker, why not (rfc.camera.WHY_NAMES)"),
    ("meas_t", "m", "meas_age", "s", "per marker, the time its held measurement's image was taken (s)"),
    ("seen_flags", "m", "seen_used", "-", "per marker: 1 when the controller had its measurement"),
    ("r_markers", "3*m", "r_markers", "m", "true marker positions, point after point (m)"),
])


class MarkerLoop:
    """:class:`ClosedLoop` for m > 1 markers (issue #18): the camera samples every true marker (from the true
    robot's flange pose and the true offsets), :class:`rfc.markers.MarkerController` computes τ, the plant
    advances. The Python loop only (``sim.loop = "compiled"`` is refused by :func:`rfc.markers.unsupported`).
    :attr:`tau_peak`: max |τ commanded| per joint over every step since :meth:`reset` (as :class:`ClosedLoop`'s
    record, issue #16), not only the logged ones."""

    def __init__(self, setup, plant=None):
        self.setup = setup
        self.dt = setup.cfg["sim"]["dt"]
        self.max_speed = setup.cfg["sim"]["max_joint_speed"]
        self.controller = setup.controller
        self.sensor = setup.sensor
        self.m = setup.sensor.m
        nq, n = setup.plant.nq, setup.plant.nv
        if plant is None:
            plant = getattr(setup, "physics", None) or PinocchioPlant(setup.plant, saturate=setup.cfg["sim"]["saturate"])
        check_plant(plant, nq, n)
        self.plant = plant
        self.saturate = bool(setup.cfg["sim"]["saturate"])
        self.effort = setup.plant.effort_limit.copy()
        dims = {"nq": nq, "n": n, "m": self.m}
        self.layout = LOOP_M.slots(dims)
        self.record = np.zeros(LOOP_M.total(dims))
        self._view = {key: self.record[a:a + m] for key, (a, m) in self.layout.items()}
        self._q, self._v = self._view["q"], self._view["qd"]
        tm = np.asarray(setup.cfg["tool"]["true_markers"], float)
        self._rel = np.ascontiguousarray(tm - tm[0])  # the true markers about the true tip, flange frame (the plant's
        self._flags = np.zeros(self.m, dtype=np.int64)  # "flange" is the tip)
        self._P = self._view["r_markers"].reshape(self.m, 3)  # the markers' states go straight into the record
        self._V = np.empty((self.m, 3))
        self._neg_effort = -self.effort
        self.tau_peak = np.zeros(n)
        self._absv = np.empty(n)
        self.reset()

    q = property(lambda self: self._q)
    v = property(lambda self: self._v)

    def reset(self) -> None:
        self.controller.reset()
        self.sensor.reset()
        self.record[:] = 0.0
        self._q[:] = self.setup.q0
        self._v[:] = self.setup.qd0
        self.plant.reset(self._q, self._v)
        self._tip_state, self._plant_advance = bind_plant(self.plant, self._q, self._v, self.dt, self.max_speed)
        self.tau_peak[:] = 0.0
        sensors = self.sensor.sensors
        bufs = np.zeros((self.m, 4))  # each marker's held [x, ẋ] (its sensor is told it is there: delivered)
        self._sense = (tuple(s.kernel_arrays()[0] for s in sensors), tuple(s.kernel_arrays()[1] for s in sensors),
                       bufs, [bufs[i] for i in range(self.m)])
        self._noises = tuple(s.noise_block for s in sensors)
        self._flange = self.setup.plant.flange_jacobian  # the true flange's (J6, H): the markers' states
        self._no_states = self._flange(self._q)  # arrays of J6's and H's kinds, for a call with P, V given
        self.k = 0

    def sample(self, t, P, V, meas, flags, states=None) -> int:
        """:meth:`rfc.sensor.MarkerSensor.sample_markers` (the same samples, flags, why and frame times, into the
        same arrays) with the markers' :func:`rfc.sensor.sample_step` in one kernel (:func:`_sample_markers`);
        the rare codes that need Python (a new noise or dropout block) through the sensor's own
        :meth:`~rfc.sensor.CameraSensor.after_sample`. ``states`` = (J6, H) of the true flange: the same kernel
        first writes the markers' states into P, V (:meth:`marker_states`). Returns the largest flag."""
        sensor, m = self.sensor, self.m
        Cs, sts, bufs, rows = self._sense
        why, taken = sensor.why, sensor.taken
        J6, H = self._no_states if states is None else states
        i = 0
        while True:
            i, code = _sample_markers(Cs, sts, self._noises, t, P, V, bufs, meas, flags, why, taken, i,
                                      states is not None, J6, H, self._rel, self._v)
            if i >= m:
                break
            s = sensor.sensors[i]
            code = s.after_sample(code, t, P[i], V[i], True, rows[i])
            self._noises = tuple(c.noise_block for c in sensor.sensors)  # a new block may have been drawn
            flags[i] = code
            why[i], taken[i] = s.why, s.taken
            meas[2 * i:2 * i + 2] = bufs[i, :2]
            meas[2 * m + 2 * i:2 * m + 2 * i + 2] = bufs[i, 2:]
            i += 1
        best = 0
        for i in range(m):
            c = flags[i]
            if c == SAMPLE_NEW:
                sensor.sensors[i].delivered(rows[i])
            if c > best:
                best = c
        return int(best)

    def marker_states(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        """True marker positions P (m, 3) and velocities V (m, 3) at (q, q̇) (the truth: the plant's robot; one
        kernel, :func:`rfc.law_m.marker_states`, into the loop's own two arrays, P a view of the record's
        r_markers: both are overwritten at the next call)."""
        J6, H = self.setup.plant.flange_jacobian(q)
        _marker_states(J6, H, self._rel, v, self._P, self._V)
        return self._P, self._V

    def control_fast(self):
        t = self.k * self.dt
        rv = self._view
        rv["t"][0] = t
        P, V = self._P, self._V  # P: a view of the record's r_markers
        flags, sensor, meas = self._flags, self.sensor, rv["meas"]
        best = self.sample(t, P, V, meas, flags, self._flange(self._q))  # the markers' states, then the camera
        rv["r_t"][:] = P[0]
        rv["sensor_why"][:] = sensor.why
        rv["meas_t"][:] = sensor.taken
        rv["seen"][0] = 1.0 if best else 0.0
        np.greater(flags, 0, out=rv["seen_flags"], casting="unsafe")
        tau_cmd = self.controller.step_markers(t, self._q, self._v, meas, flags)
        np.maximum(self.tau_peak, np.abs(tau_cmd, out=self._absv), out=self.tau_peak)  # every step (issue #16)
        tau = rv["tau"]
        if self.saturate:
            np.clip(tau_cmd, self._neg_effort, self.effort, out=tau)
        else:
            tau[:] = tau_cmd
        return t, tau_cmd, tau

    def advance(self, tau) -> bool:
        ok = self._plant_advance(tau)
        self.k += 1
        return ok

    def step(self) -> bool:
        return self.advance(self.control_fast()[2])


def _unpack_markers(setup, ctrl, loop, rows_pre, rows_post, rows) -> dict[str, np.ndarray]:
    """The log of a run with m > 1 markers (rfc/markers.py; the names of docs/architecture.md, "m feature points")."""
    m = loop.m
    log = {}
    for key, (a, size) in loop.layout.items():
        block = rows[:, a] if LOOP_M.row(key).size == 1 else rows[:, a:a + size]
        log[key] = np.ascontiguousarray(block)
    meas = log.pop("meas")
    flags = log.pop("seen_flags") > 0
    rep = np.repeat(flags, 2, axis=1)
    log["x_meas"] = np.where(rep, meas[:, :2 * m], np.nan)
    log["xd_meas"] = np.where(rep, meas[:, 2 * m:], np.nan)
    log["meas_age"] = np.where(flags, log["t"][:, None] - log.pop("meas_t"), np.nan)
    for key, (which, a, size) in ctrl.record_layout().items():
        block = rows_pre if which == "pre" else rows_post
        log[key] = np.ascontiguousarray(block[:, a] if ctrl.state_layout.row(key).size == 1 else block[:, a:a + size])
    pts = log["r_markers"].reshape(-1, 3)
    x, Z = setup.camera.project_each(pts)
    N = len(log["t"])
    log["x"] = np.asarray(x).reshape(N, 2 * m)
    log["Z"] = np.asarray(Z).reshape(N, m)
    reg = setup.regions
    inside = np.zeros((N, m), bool)
    for a in range(m):
        xa = log["x"][:, 2 * a:2 * a + 2]
        fE = np.sum(np.abs((xa - reg.x_E) / reg.a) ** reg.n_E, axis=1) - 1.0
        inside[:, a] = fE < 0.0
    log["seen_markers"] = (flags & inside).astype(float)  # measured and inside the external region
    return log


def _signals(n: int, nd: int, nk: int, nz: int, nq: int | None = None) -> dict[str, tuple]:
    """The logged signals: name -> (shape after the step axis, description), from the tables: the loop's
    :data:`LOOP`, the controller's :data:`rfc.law.STATE` (rows logged "pre"/"post") and its
    :data:`rfc.law.DIAG` (rows logged), and :data:`DERIVED`; in :data:`LOG_ORDER`."""
    dims = {"n": n, "nd": nd, "nk": nk, "nz": nz, "nq": n if nq is None else nq}
    rows = {}
    for table in (LOOP, STATE, DIAG):
        for r in table.rows:
            if r.logged and r.name not in ("meas", "meas_t", "diag"):
                rows[r.name] = (table.size_of(r.name, dims), r.size, r.meaning)
    for name, (size, meaning) in DERIVED.items():
        rows[name] = (int(size), int(size), meaning)
    out = {}
    for name in LOG_ORDER:
        size, declared, meaning = rows[name]
        out[name] = (() if declared == 1 else (size,), meaning)  # a field declared of size 1 is a scalar
    return out


@dataclass
class Result:
    """Everything a run logged (arrays over logged steps) and its bookkeeping."""

    setup: object
    log: dict[str, np.ndarray]
    steps: int
    wall_seconds: float
    error: str = ""
    descriptions: dict[str, str] = field(default_factory=dict)
    loop: str = "python"  # which loop ran it: "compiled" (rfc.compiled) or "python" (sim.loop, choose_loop)
    #: max |τ commanded| per joint over every step the loop took (N m), not only the logged ones (issue #16; the
    #: markers loop too); None when not known (a log read back): the summary then uses the logged rows
    tau_peak: np.ndarray | None = None
    #: values the summary computes from this log, kept for its other callers (e.g. ``"region_flags"``,
    #: :func:`rfc.monitor.region_flags`); not part of the result's data
    derived: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def t(self) -> np.ndarray:
        return self.log["t"]

    def __len__(self) -> int:
        return len(self.log["t"])


def in_unit(descriptions: dict[str, str], setup) -> dict[str, str]:
    """The log's descriptions with "image units" replaced by this run's image unit (the nominal camera's: "V" for
    the PSD, "px" for a pixel camera), so ``result.descriptions["x"]`` says "(V)" or "(px)"."""
    cam = getattr(setup, "camera_nominal", None)
    unit = getattr(cam, "unit", None)
    if not isinstance(unit, str):
        return dict(descriptions)
    return {k: d.replace("image units", unit) for k, d in descriptions.items()}


def simulate(setup, duration: float | None = None, progress: Callable[[float, float], None] | None = None,
             plant=None) -> Result:
    """Run the closed loop of ``setup`` (:func:`rfc.setup.build`) and return its :class:`Result`.

    Args:
        duration: simulated time (s); default ``sim.duration`` of the config.
        progress: called as ``progress(t, duration)`` about every simulated second.
        plant: the true plant to integrate, any object with the plant protocol
            (:mod:`rfc.plants`: ``nq``, ``nv``, ``reset(q, v)``, ``tip_state(q, v)``,
            ``step(q, v, tau, dt)``); default the setup's own (``sim.plant``). The logged
            ``r_t`` is what its ``tip_state`` returned; the controller never sees the plant.

    Raises :class:`DivergenceError` (with ``.result``) if the run diverges.

    A logged step is two row copies: the controller's :attr:`~rfc.controller.RegionalController.records`
    (``pre_record``, the estimates, then ``post_record``; with ``log_every = 1`` the estimates copied
    after step k are those before step k + 1) and the loop's :attr:`ClosedLoop.record`;
    the signals of :func:`_signals` are cut from those rows at the end, and the true image
    position and depth from the logged tip positions (:meth:`rfc.camera.PinholeCamera.project_each`).
    """
    cfg = setup.cfg
    sim = cfg["sim"]
    dt = sim["dt"]
    T = sim["duration"] if duration is None else float(duration)
    steps = int(round(T / dt))
    every = sim["log_every"]
    if getattr(setup, "markers", 1) > 1:
        return _simulate_markers(setup, T, steps, every, progress, plant)
    loop = ClosedLoop(setup, plant=plant)
    ctrl = loop.controller
    known = setup.known
    spec = _signals(known.nv, len(ctrl.theta_d), len(ctrl.theta_k), len(ctrl.theta_z))
    n_log = steps // every + 1
    pre, post, rec = ctrl.pre_record, ctrl.post_record, loop.record
    both = ctrl.records  # [pre | post], one view
    # row i of rows_ctrl: post of logged step i; pre of the step after it. The rows are scratch (the signals are
    # copied out of them, _unpack_log): this thread's buffer of the last run, resident already, when it is large
    # enough (else a new one, every page touched before the loop, so memory stays flat while it runs: np.empty's
    # pages were mapped on first write, RSS grew 100 MB over the soak)
    shapes = ((n_log + 1, both.size), (n_log, pre.size) if every > 1 else None, (n_log, rec.size))
    with _log_rows(shapes) as (rows_ctrl, rows_pre, rows):
        return _simulate_rows(setup, loop, ctrl, spec, steps, every, T, progress, rows_ctrl, rows_pre, rows)


class _log_rows:
    """The log rows of :func:`simulate` (a tuple of arrays of ``shapes``, None for a None shape) as views of one
    per-thread buffer kept between runs (a sweep worker's runs then write into pages that are resident: no
    ``fill`` and no page faults a run); a nested or concurrent use of the same thread's buffer gets a fresh one.
    ``RFC_LOG_ROWS_REUSE=0`` or :data:`REUSE_LOG_ROWS` = False: a fresh buffer every run (as before)."""

    _local = threading.local()

    def __init__(self, shapes):
        self.shapes = shapes

    def __enter__(self):
        sizes = [0 if sh is None else sh[0] * sh[1] for sh in self.shapes]
        total = sum(sizes)
        loc = self._local
        buf = getattr(loc, "buf", None)
        reuse = REUSE_LOG_ROWS and os.environ.get("RFC_LOG_ROWS_REUSE", "1") != "0"
        self.owned = reuse and not getattr(loc, "busy", False) and total <= KEEP_LOG_ROWS_MAX
        if not self.owned or buf is None or buf.size < total:
            buf = np.empty(total)
            buf.fill(0.0)  # every page resident before the loop
            if self.owned:
                loc.buf = buf
        if self.owned:
            loc.busy = True
        out, off = [], 0
        for sh, size in zip(self.shapes, sizes):
            out.append(None if sh is None else buf[off:off + size].reshape(sh))
            off += size
        return tuple(out)

    def __exit__(self, *exc):
        if self.owned:
            self._local.busy = False
        return False


#: :func:`simulate` keeps its log rows between runs (:class:`_log_rows`), up to this many float64 (256 MB: a
#: 60 s SCARA run's rows are 57 MB); a longer run's rows are its own
REUSE_LOG_ROWS = True
KEEP_LOG_ROWS_MAX = 32 * 1024 * 1024


def _simulate_rows(setup, loop, ctrl, spec, steps, every, T, progress, rows_ctrl, rows_pre, rows) -> Result:
    """:func:`simulate` on its log rows."""
    pre, rec, both = ctrl.pre_record, loop.record, ctrl.records
    wall0 = time.perf_counter()
    rows_ctrl[0] = both  # the estimates at t_0 (with log_every = 1 each row's copy holds the next step's)
    which = choose_loop(setup, loop)
    if which == "compiled":
        from . import compiled

        k, i, error = compiled.run(setup, loop, steps, every, rows_ctrl, rows_pre, rows, progress, T)
    else:
        k, i, error, _ = _python_loop(loop, steps, every, rows_ctrl, rows_pre, rows, progress, T)
    wall = time.perf_counter() - wall0
    npre = pre.size
    log = _unpack_log(setup, ctrl, loop, rows_ctrl[:i, :npre] if every == 1 else rows_pre[:i],
                      rows_ctrl[1:i + 1, npre:], rows[:i], blocks=(rows_ctrl, rows_pre, rows))
    result = Result(setup, log, k, wall, error, in_unit({key: d for key, (_, d) in spec.items()}, setup), which)
    a_pk, n_pk = loop.layout["tau_peak"]
    result.tau_peak = rec[a_pk:a_pk + n_pk].copy()
    if error:
        raise DivergenceError(error + f"; the log up to t = {log['t'][-1] if i else 0.0:.4f} s is kept in .result",
                              result)
    return result


def _simulate_markers(setup, T, steps, every, progress, plant) -> Result:
    """:func:`simulate` for m > 1 markers: :class:`MarkerLoop` in the Python loop."""
    loop = MarkerLoop(setup, plant=plant)
    ctrl = loop.controller
    n_log = steps // every + 1
    pre, rec, both = ctrl.pre_record, loop.record, ctrl.records
    rows_ctrl = np.zeros((n_log + 1, both.size))
    rows_pre = np.zeros((n_log, pre.size)) if every > 1 else None
    rows = np.zeros((n_log, rec.size))
    wall0 = time.perf_counter()
    rows_ctrl[0] = both
    k, i, error, _ = _python_loop(loop, steps, every, rows_ctrl, rows_pre, rows, progress, T)
    wall = time.perf_counter() - wall0
    npre = pre.size
    log = _unpack_markers(setup, ctrl, loop, rows_ctrl[:i, :npre] if every == 1 else rows_pre[:i],
                          rows_ctrl[1:i + 1, npre:], rows[:i])
    desc = {r.name: r.meaning for r in ctrl.state_layout.rows if r.logged}
    desc.update({r.logged: r.meaning for r in LOOP_M.rows})
    desc.update({"x": "true image positions of the markers, point after point (image units)",
                 "Z": "true depth of each marker (m)",
                 "seen_markers": "per marker: 1 when measured and inside the external region"})
    result = Result(setup, log, k, wall, error, in_unit(desc, setup), "python")
    result.tau_peak = loop.tau_peak.copy()
    if error:
        raise DivergenceError(error + f"; the log up to t = {log['t'][-1] if i else 0.0:.4f} s is kept in .result",
                              result)
    return result


def divergence_text(q, v, tau, t, vmax) -> str:
    """The text of a divergence at time t (the plant's step ended in q, v): which entries of the state are
    not finite (NaN or inf: a plant's step that broke), else the fastest joint against ``sim.max_joint_speed``.
    The one text of both loops (this module's and :func:`rfc.compiled.run`)."""
    q, v = np.asarray(q, float), np.asarray(v, float)
    parts = [f"{name}[{j}] = {float(x[j])}" for name, x in (("q", q), ("q_dot", v))
             for j in np.flatnonzero(~np.isfinite(x))]
    if parts:
        bad = "the state is not finite: " + ", ".join(parts) + " (the plant's step returned NaN or inf)"
    else:
        bad = f"|q_dot| = {np.abs(v).max():.3g} rad/s > sim.max_joint_speed = {vmax}"
    return f"diverged at t = {t:.4f} s: {bad} (|tau| was {np.abs(np.asarray(tau, float)).max():.3g} N m)"


def choose_loop(setup, loop) -> str:
    """``sim.loop`` resolved for this run: "compiled" (:mod:`rfc.compiled`) when it is "auto" or "compiled",
    the run is eligible (:func:`rfc.compiled.ineligible`: the Pinocchio plant, ``qr_dd = "filtered"``, no
    seek, ...) and the native build loads (else :mod:`rfc.native`'s one warning); otherwise "python"
    (today's loop, the reference; an ineligible run is not a failure: with "auto" it gives no warning, with
    "compiled", asked for by name, one :class:`rfc.errors.LoopFallback` a process per reason)."""
    kind = setup.cfg["sim"].get("loop", "python")
    if kind == "python":
        return "python"
    from . import compiled

    why = compiled.ineligible(setup, loop)
    if why:
        if kind == "compiled" and why not in _FALLBACK_WARNED:
            import warnings

            from .errors import LoopFallback

            _FALLBACK_WARNED.add(why)
            warnings.warn_explicit(fallback_text(why), LoopFallback,
                                   filename="rfc.simulation", lineno=0, module="rfc.simulation")
        return "python"
    return "compiled" if compiled.available() else "python"


#: the reasons :func:`choose_loop` has warned of in this process
_FALLBACK_WARNED: set = set()


def fallback_text(why: str) -> str:
    """The text of :func:`choose_loop`'s :class:`rfc.errors.LoopFallback` warning (``rfc check`` prints the same)."""
    return (f"sim.loop = 'compiled': this run takes the Python loop ({why}); the same results, "
            "slower (docs/performance.md, \"The closed loop compiled\")")


def loop_fallback_warning(cfg, setup) -> tuple[str, str] | None:
    """(the warning's class name, its text) of what a run of ``cfg`` would warn on taking the Python loop, or
    None: what :func:`choose_loop` and :func:`rfc.compiled.available` would say, found without building or loading
    the native library (``rfc check``). ``setup``: the run's :func:`rfc.setup.build`, or a callable that makes it,
    called only when the answer needs it. ``sim.loop = "python"`` and m > 1 markers take the Python loop in silence
    (as the run); an ineligible run (:func:`rfc.compiled.ineligible`) says so with "compiled" only (LoopFallback's
    text); an eligible one whose native build cannot be made (:func:`rfc.native._build.unbuildable_reason`: no
    compiler and no library built before, ...) gives NativeUnavailable's. A compile that would fail is known only
    by trying it: None."""
    from . import native
    from .native._build import unavailable_text, unbuildable_reason

    kind = cfg["sim"].get("loop", "python")
    if kind == "python" or len(cfg["tool"].get("true_markers") or []) > 1:
        return None
    why_native = None if native.loaded() is not None or native.cached_library() is not None else unbuildable_reason()
    if why_native is None and kind != "compiled":
        return None  # the compiled loop, or an ineligible run in silence: no need to build the loop
    from . import compiled

    if callable(setup):
        setup = setup()
    why = compiled.ineligible(setup, ClosedLoop(setup))
    if why:
        return ("LoopFallback", fallback_text(why)) if kind == "compiled" else None
    return ("NativeUnavailable", unavailable_text(why_native)) if why_native is not None else None


def _python_loop(loop, steps, every, rows_ctrl, rows_pre, rows, progress, T, k0=0, i0=0, until=None):
    """Steps k0..``steps`` of ``loop`` in Python (per step: :meth:`ClosedLoop.control_fast`, the two row copies,
    :meth:`ClosedLoop.advance`), logging from row ``i0``; returns (k, i, error, done): the last step reached,
    the rows logged, the error text, and False when ``until()`` became true before step k (not run; the
    compiled loop takes over there: :func:`rfc.compiled.run`)."""
    dt, vmax = loop.dt, loop.max_speed
    pre, rec, both = loop.controller.pre_record, loop.record, loop.controller.records
    control, advance = loop.control_fast, loop.advance
    next_progress = float(int(k0 * dt)) + 1.0
    i = i0
    error = ""
    k = k0
    for k in range(k0, steps + 1):
        if until is not None and until():
            return k, i, error, False
        logging = k % every == 0
        if logging and every > 1:  # the estimates at t_k, before this step updates them
            rows_pre[i] = pre
        try:
            t, tau_cmd, tau = control()
        except TorqueLimitError as exc:  # issue #16: refused before the plant sees it
            error = f"torque_limit at {exc}"  # the message starts with its time, "t = ... s: "
            break
        except RfcError as exc:
            error = f"controller stopped at t = {k * dt:.4f} s: {exc}"
            break
        if logging:
            rows_ctrl[i + 1] = both
            rows[i] = rec
            i += 1
        if k == steps:
            break
        if not advance(tau):
            error = divergence_text(loop.q, loop.v, tau, t + dt, vmax)
            break
        if progress is not None and t >= next_progress:
            progress(t, T)
            next_progress += 1.0
    return k, i, error, True


#: :func:`_unpack_log` by :func:`_scatter_rows` (False: :func:`_unpack_log_numpy`, scripts/overhead.py --before run19)
UNPACK_SCATTER = True


@njit(cache=True)
def _scatter_rows(block, r0, n, cols, dst, out):
    """out[dst[c, 0] + r dst[c, 1]] = block[r0 + r, cols[c]] for r < n: the columns of a block of logged rows into
    their signals' places in one flat buffer, row after row (one pass over the rows, not one a column)."""
    for r in range(n):
        row = r0 + r
        for c in range(cols.shape[0]):
            out[dst[c, 0] + r * dst[c, 1]] = block[row, cols[c]]


def _unpack_log(setup, ctrl, loop, rows_pre, rows_post, rows, blocks=None) -> dict[str, np.ndarray]:
    """The signals of :func:`_signals` from the logged rows: one pass of :func:`_scatter_rows` per block of rows
    into one flat buffer, each signal a C-contiguous view of its own part of it (n,) or (n, m) (the values of
    :func:`_unpack_log_numpy`, bit for bit: copies and the same subtraction). ``blocks``: (rows_ctrl, rows_pre,
    rows) whole, of which the three row arguments are views (rows_ctrl[:i, :npre] or rows_pre[:i],
    rows_ctrl[1:i + 1, npre:], rows[:i]); without it, :func:`_unpack_log_numpy`. The rows' columns that are
    not signals (``tau_peak``) are not copied."""
    if blocks is None or not UNPACK_SCATTER:
        return _unpack_log_numpy(setup, ctrl, loop, rows_pre, rows_post, rows)
    n = len(rows)
    npre = ctrl.pre_record.size
    ctrl_rows, pre_rows, loop_rows = blocks
    every1 = pre_rows is None
    plan = []  # (key, block 0 loop / 1 pre / 2 post, first column, width, scalar)
    for key, (a, m) in loop.layout.items():
        if key == "meas":
            plan.append(("x_meas", 0, a, 2, False))
            plan.append(("xd_meas", 0, a + 2, 2, False))
        elif key == "meas_t":
            plan.append(("meas_age", 0, a, 1, True))  # meas_t here, then t - meas_t in place
        else:
            plan.append((key, 0, a, m, LOOP.row(key).size == 1))
    for key, (which, a, m) in ctrl.record_layout().items():
        b = 1 if which == "pre" else 2
        if key == "diag":
            for r in DIAG.rows:
                if r.logged:
                    plan.append((r.name, b, a + DIAG.offset[r.name], r.size, r.size == 1))
        else:
            plan.append((key, b, a, m, STATE.row(key).size == 1))
    plan = [p for p in plan if p[0] in LOG_ORDER]
    total = sum(p[3] for p in plan) * n
    out = np.empty(total)
    log, off = {}, 0
    cols = ([], [], [])
    dst = ([], [], [])
    for key, b, a, m, scalar in plan:
        log[key] = out[off:off + n * m] if scalar else out[off:off + n * m].reshape(n, m)
        for j in range(m):
            cols[b].append(a + j)
            dst[b].append((off + j, m))
        off += n * m
    if n:
        for b in range(3):
            if not cols[b]:
                continue
            c = np.array(cols[b], dtype=np.int64)
            d = np.array(dst[b], dtype=np.int64).reshape(-1, 2)
            if b == 0:
                _scatter_rows(loop_rows, 0, n, c, d, out)
            elif b == 2:
                _scatter_rows(ctrl_rows, 1, n, c + npre, d, out)
            elif every1:  # pre of logged step i: row i of rows_ctrl (its first npre columns)
                _scatter_rows(ctrl_rows, 0, n, c, d, out)
            else:
                _scatter_rows(pre_rows, 0, n, c, d, out)
    unseen = log["seen"] == 0.0
    log["x_meas"][unseen] = np.nan
    log["xd_meas"][unseen] = np.nan
    np.subtract(log["t"], log["meas_age"], out=log["meas_age"])
    log["meas_age"][unseen] = np.nan
    log["x_hat"][unseen & (log["prediction_s"] == 0.0)] = np.nan  # kept where the controller predicted it
    log["x"], log["Z"] = setup.camera.project_each(log["r_t"])
    return {key: log[key] for key in LOG_ORDER}


def _unpack_log_numpy(setup, ctrl, loop, rows_pre, rows_post, rows) -> dict[str, np.ndarray]:
    """The signals of :func:`_signals` (each its own float64 array) from the logged rows, one strided copy a
    signal: the reference of :func:`_unpack_log` (the same bits, tests/test_compiled_loop.py)."""
    log = {}

    def cut(block, a, m, shape):
        return np.ascontiguousarray(block[:, a] if shape == () else block[:, a:a + m])

    for key, (a, m) in loop.layout.items():
        if key != "meas":
            log[key] = cut(rows, a, m, () if LOOP.row(key).size == 1 else (m,))
    a = loop.layout["meas"][0]
    unseen = log["seen"] == 0.0
    for key, b in (("x_meas", a), ("xd_meas", a + 2)):
        log[key] = cut(rows, b, 2, (2,))
        log[key][unseen] = np.nan
    log["meas_age"] = log["t"] - log.pop("meas_t")
    log["meas_age"][unseen] = np.nan
    for key, (which, a, m) in ctrl.record_layout().items():
        block = rows_pre if which == "pre" else rows_post
        if key == "diag":
            for r in DIAG.rows:
                if r.logged:
                    d = DIAG.offset[r.name]
                    log[r.name] = cut(block, a + d, r.size, () if r.size == 1 else (r.size,))
        else:
            log[key] = cut(block, a, m, () if STATE.row(key).size == 1 else (m,))
    log["x_hat"][unseen & (log["prediction_s"] == 0.0)] = np.nan  # kept where the controller predicted it
    log["x"], log["Z"] = setup.camera.project_each(log["r_t"])
    return {key: log[key] for key in LOG_ORDER}
