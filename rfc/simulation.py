"""The closed loop: true plant (Pinocchio ABA), sampled camera, controller; logging.

Fixed-step semi-implicit Euler at ``sim.dt`` (1 kHz by default): at every step the
camera samples the true tool tip (at its own rate, held in between), the controller
computes τ from (q, q̇, measurement, t), the plant's forward dynamics (ABA) gives q̈,
then q̇ ← q̇ + dt q̈, q ← q ⊕ dt q̇.

A divergence (NaN, a joint speed above ``sim.max_joint_speed``, or a controller
error such as a singular Ĵ) stops the run with :class:`rfc.errors.DivergenceError`
whose ``result`` keeps the log up to that step.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import pinocchio as pin

from .controller import D_BMARGIN, D_COND, D_MODE, D_W, D_XD, D_ZHAT
from .errors import DivergenceError, RfcError

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class Plant:
    """The true robot with the true tool, integrated by ABA (no controller knowledge).

    Args:
        robot: a :class:`rfc.robot.RobotModel` of the plant whose flange frame is the
            tool tip (``tool_tip`` from :func:`rfc.tool.attach_tool`).
        saturate: clip τ to the URDF's effort limits (the proof assumes no saturation).
    """

    def __init__(self, robot, saturate: bool = False):
        self.robot = robot
        self.model = robot.model
        self.data = self.model.createData()
        self.tip_id = robot.flange_id
        self.saturate = bool(saturate)
        self.effort = robot.effort_limit.copy()
        self._euclidean = robot.nq == robot.nv
        self._tip = self.data.oMf[self.tip_id]

    def tip_state(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True tool-tip position (m) and linear velocity (m/s), world frame."""
        pin.forwardKinematics(self.model, self.data, q, v)
        pin.updateFramePlacement(self.model, self.data, self.tip_id)
        vel = pin.getFrameVelocity(self.model, self.data, self.tip_id, _LWA)
        return self._tip.translation, vel.linear

    def step(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Semi-implicit Euler step of M q̈ + C q̇ + g = τ (eq. 8) by ABA."""
        a = pin.aba(self.model, self.data, q, v, tau)
        v = v + dt * a
        q = q + dt * v if self._euclidean else pin.integrate(self.model, q, dt * v)
        return q, v


class ClosedLoop:
    """One step of the loop without logging: camera → controller → plant (what the bench times)."""

    def __init__(self, setup):
        self.setup = setup
        self.dt = setup.cfg["sim"]["dt"]
        self.controller = setup.controller
        self.sensor = setup.sensor
        self.plant = Plant(setup.plant, saturate=setup.cfg["sim"]["saturate"])
        self.reset()

    def reset(self) -> None:
        self.controller.reset()
        self.sensor.reset()
        self.q = self.setup.q0.copy()
        self.v = self.setup.qd0.copy()
        self.k = 0

    def control(self):
        """Camera and controller at t_k: returns (t, tip position p, measurement, τ commanded, τ applied)."""
        t = self.k * self.dt
        p, pv = self.plant.tip_state(self.q, self.v)
        meas = self.sensor.sample(t, p, pv)
        tau_cmd = self.controller.step(t, self.q, self.v, meas)
        tau = np.clip(tau_cmd, -self.plant.effort, self.plant.effort) if self.plant.saturate else tau_cmd
        return t, p, meas, tau_cmd, tau

    def advance(self, tau: np.ndarray) -> None:
        """The plant's step from t_k to t_k+1 under τ."""
        self.q, self.v = self.plant.step(self.q, self.v, tau, self.dt)
        self.k += 1

    def step(self) -> None:
        """One whole period: :meth:`control` then :meth:`advance`."""
        self.advance(self.control()[4])


def _signals(n: int, nd: int, nk: int, nz: int) -> dict[str, tuple]:
    """The logged signals: name -> (shape after the step axis, description)."""
    return {
        "t": ((), "time (s)"),
        "q": ((n,), "joint positions (rad)"),
        "qd": ((n,), "joint velocities (rad/s)"),
        "tau": ((n,), "applied joint torques (N m)"),
        "tau_cmd": ((n,), "commanded joint torques before saturation (N m)"),
        "r": ((3,), "flange position (m)"),
        "r_t": ((3,), "true tool-tip position (m)"),
        "x": ((2,), "true image position of the tip, also when not seen (image units)"),
        "x_meas": ((2,), "measured image position, NaN when not seen (image units)"),
        "xd_meas": ((2,), "measured image velocity, NaN when not seen (image units/s)"),
        "seen": ((), "1 when the camera measured the tip"),
        "x_d": ((2,), "desired image position x_c + w x_v (image units)"),
        "w": ((), "weight w of (23)"),
        "mode": ((), "bit 1: Cartesian term acts, bit 2: image term acts"),
        "Z": ((), "true depth of the tip (m)"),
        "Z_hat": ((), "estimated depth, NaN when not seen (m)"),
        "cond_J": ((), "sigma_min^2/sigma_max^2 of J_hat, NaN when not seen"),
        "det_B": ((), "det B = 1 - c^T S x_v of the paper's law (1 for the clock and when not seen)"),
        "clock": ((), "the trajectory clock theta (s of clock time)"),
        "clock_rate": ((), "d theta/dt used at the step"),
        "fade": ((), "fade factor 1 - sigma(theta/T_c) of the Cartesian term (1 without a fade)"),
        "dissipation": ((), "D of (37) with the fade term: the predicted -dV/dt (W-like units of V per s)"),
        "proj_k": ((nk,), "the projection's correction of theta_k at the step (base coordinates)"),
        "proj_z": ((nz,), "the projection's correction of theta_z at the step (base coordinates)"),
        "adapt_factor": ((), "dead-zone factor zeta of the update laws at the step (1: full rate, 0: frozen)"),
        "mod_d": ((nd,), "the dead zone's correction of theta_d at the step (base coordinates)"),
        "mod_k": ((nk,), "the dead zone's correction of theta_k at the step (base coordinates)"),
        "mod_z": ((nz,), "the dead zone's correction of theta_z at the step (base coordinates)"),
        "x_hat": ((2,), "the image position the controller used (camera frame, predicted between frames), NaN when not seen"),
        "s_hat": ((n,), "sliding vector s_hat = qd - qr_d (rad/s)"),
        "qr_d": ((n,), "reference velocity (rad/s)"),
        "theta_d": ((nd,), "dynamic parameter estimate (base coordinates)"),
        "theta_k": ((nk,), "kinematic parameter estimate (base coordinates)"),
        "theta_z": ((nz,), "depth parameter estimate (base coordinates)"),
        "box_centre": ((3,), "centre r_c of the Cartesian box used at the step (m; moves only during the seek)"),
    }


@dataclass
class Result:
    """Everything a run logged (arrays over logged steps) and its bookkeeping."""

    setup: object
    log: dict[str, np.ndarray]
    steps: int
    wall_seconds: float
    error: str = ""
    descriptions: dict[str, str] = field(default_factory=dict)

    @property
    def t(self) -> np.ndarray:
        return self.log["t"]

    def __len__(self) -> int:
        return len(self.log["t"])


def simulate(setup, duration: float | None = None, progress: Callable[[float, float], None] | None = None) -> Result:
    """Run the closed loop of ``setup`` (:func:`rfc.setup.build`) and return its :class:`Result`.

    Args:
        duration: simulated time (s); default ``sim.duration`` of the config.
        progress: called as ``progress(t, duration)`` about every simulated second.

    Raises :class:`DivergenceError` (with ``.result``) if the run diverges.
    """
    cfg = setup.cfg
    sim = cfg["sim"]
    dt = sim["dt"]
    T = sim["duration"] if duration is None else float(duration)
    steps = int(round(T / dt))
    every = sim["log_every"]
    loop = ClosedLoop(setup)
    ctrl = loop.controller
    cam = setup.camera
    known = setup.known
    spec = _signals(known.nv, len(ctrl.theta_d), len(ctrl.theta_k), len(ctrl.theta_z))
    n_log = steps // every + 1
    log = {k: np.full((n_log,) + shp, np.nan) for k, (shp, _) in spec.items()}
    vmax = sim["max_joint_speed"]
    diag = ctrl.diag
    next_progress = 1.0
    i = 0
    error = ""
    wall0 = time.perf_counter()
    k = 0
    for k in range(steps + 1):
        logging = k % every == 0
        if logging:  # the estimates at t_k, before this step updates them
            log["theta_d"][i] = ctrl.theta_d
            log["theta_k"][i] = ctrl.theta_k
            log["theta_z"][i] = ctrl.theta_z
            log["clock"][i] = ctrl.clock
            log["box_centre"][i] = ctrl.box.centre
        q, v = loop.q, loop.v
        try:
            t, p, meas, tau_cmd, tau = loop.control()
        except RfcError as exc:
            error = f"controller stopped at t = {k * dt:.4f} s: {exc}"
            break
        if logging:
            x_true, Z_true = cam.project(p)
            log["t"][i] = t
            log["q"][i] = q
            log["qd"][i] = v
            log["tau"][i] = tau
            log["tau_cmd"][i] = tau_cmd
            log["r"][i] = ctrl.flange_position
            log["r_t"][i] = p
            log["x"][i] = x_true
            log["Z"][i] = Z_true
            if meas is not None:
                log["x_meas"][i] = meas.x
                log["xd_meas"][i] = meas.x_dot
                log["seen"][i] = 1.0
            else:
                log["seen"][i] = 0.0
            log["x_d"][i] = diag[D_XD:D_XD + 2]
            log["w"][i] = diag[D_W]
            log["mode"][i] = diag[D_MODE]
            log["Z_hat"][i] = diag[D_ZHAT]
            log["cond_J"][i] = diag[D_COND]
            log["det_B"][i] = diag[D_BMARGIN]
            log["clock_rate"][i] = ctrl.clock_rate
            log["fade"][i] = ctrl.fade
            log["dissipation"][i] = ctrl.dissipation
            log["proj_k"][i] = ctrl.proj_k
            log["proj_z"][i] = ctrl.proj_z
            log["adapt_factor"][i] = ctrl.adapt_factor
            log["mod_d"][i] = ctrl.mod_d
            log["mod_k"][i] = ctrl.mod_k
            log["mod_z"][i] = ctrl.mod_z
            if meas is not None:
                log["x_hat"][i] = ctrl._obs_x if ctrl.predict else meas.x
            log["s_hat"][i] = ctrl.s_hat
            log["qr_d"][i] = ctrl.qr_d
            i += 1
        if k == steps:
            break
        loop.advance(tau)
        v = loop.v
        if not (np.all(np.isfinite(loop.q)) and np.all(np.abs(v) <= vmax)):
            bad = "NaN" if not np.all(np.isfinite(v)) else f"|q_dot| = {np.abs(v).max():.3g} rad/s > sim.max_joint_speed = {vmax}"
            error = f"diverged at t = {t + dt:.4f} s: {bad} (|tau| was {np.abs(tau).max():.3g} N m)"
            break
        if progress is not None and t >= next_progress:
            progress(t, T)
            next_progress += 1.0
    wall = time.perf_counter() - wall0
    log = {key: val[:i] for key, val in log.items()}
    result = Result(setup, log, k, wall, error, {key: d for key, (_, d) in spec.items()})
    if error:
        raise DivergenceError(error + f"; the log up to t = {log['t'][-1] if i else 0.0:.4f} s is kept in .result",
                              result)
    return result
