"""The adaptive regional controller, eq. (22)–(31) of Li & Cheah, with the spec's section-8 decisions.

:class:`RegionalController` receives only what a real controller has: the joint
state q, q̇, the camera's measurement (or ``None`` when the tip is out of view), the
time t, and its own nominal guesses (the known arm model, the nominal camera and
tool mapped to θ̂_k(0), θ̂_z(0), and nominal inertias mapped to θ̂_d(0)). It never
reads the true tool, camera or inertias.

Two reference laws (``reference``):

* ``"clock"`` (default, spec 8.1): the desired trajectory runs on its own clock ϑ,
  ϑ̇ = g(x) = σ(−f_Er(x)/δ) while the tip is seen. With the fade (below) the
  trajectory starts once the fade is over: τ_v = max(0, ϑ − T_c),
  x_d = x_c + σ(τ_v/T_w) x_v(τ_v), ẋ_d = g(x) · dx_d/dϑ. ẋ_d holds neither q̇ nor ẋ,
  so B ≡ I of (25)–(27), ŝ_q = ŝ and
  q̂˙_r = Ĵ⁺ Ẑ ẋ_a − α_x Ĵᵀ Ẑ⁻¹ Δε_x − ᾱ_r J_rᵀ Δε_r,  ẋ_a = S ẋ_d (24).
* ``"paper"``: (23)–(27) as printed, x_d = x_c + w(x) x_v(t), w = σ(−f_Er/δ),
  ẋ_a = ẋ_f + A x̂˙ with the exact rank-one A = S x_v cᵀ,
  B = I − Ĵ⁺ Ẑ A Ẑ⁻¹ Ĵ, q̂˙_r = B⁻¹(Ĵ⁺ Ẑ ẋ_f − α_x Ĵᵀ Ẑ⁻¹ Δε_x − ᾱ_r J_rᵀ Δε_r).
  With one feature the scalar Ẑ cancels, B = I − β γᵀ (β = Ĵ⁺ S x_v, γ = Ĵᵀ c),
  B⁻¹ by Sherman–Morrison, det B = 1 − cᵀ S x_v; it can cross zero (spec 8.1), so
  the run stops when |det B| ≤ ``b_margin_tol`` or det B changes sign.

Both: (22) x̂˙ = Ẑ⁻¹ Ĵ q̇;
(28) τ = −Bᵀ k_p [α_x Ĵᵀ Ẑ⁻¹ Δε_x + ᾱ_r J_rᵀ Δε_r] − K_s ŝ + Y_d θ̂_d (B = I for the clock);
(29) θ̂˙_d = −L_d Y_dᵀ ŝ, (30) θ̂˙_k = k_p α_x L_k Y_kᵀ Ẑ⁻¹ Δε_x,
(31) θ̂˙_z = −k_p α_x L_z Y_zᵀ Ẑ⁻¹ Δε_x (Y_z with the measured ẋ), followed by the
projection of :mod:`rfc.adaptation` (Ẑ ≥ Z_min, Ĵ away from rank loss).

**Fade** (spec 8.5 d, ``fade_s`` = T_c > 0): ᾱ_r = (1 − σ(ϑ/T_c)) α_r, so the
Cartesian pull fades out once vision has held the tip in the reference region for
T_c of clock time. After the fade, if the tip leaves the view, the clock jumps back
to ϑ = T_c (the trajectory restarts from x_c; V does not change, since P_T is flat
outside the view) and then runs backwards at rate 1 while the tip is unseen, so the
Cartesian pull returns within T_c; V may rise by at most k_p α_r P_C(r) over such a
rewind (docs/theory.md). ``fade_s = 0`` keeps the paper's pull for ever.

Out of view: Δε_x = 0, ẋ_a = 0, B = I, θ̂_k and θ̂_z frozen,
q̂˙_r = −ᾱ_r J_rᵀ Δε_r. Only the Cartesian term acts.

q̂¨_r, needed by Y_d, is a spec decision, configurable (``qr_dd``):

* ``"filtered"`` (default): the backward difference of q̂˙_r low-passed with a
  first-order filter of time constant ``qr_dd_filter_s``;
* ``"exact"``: the total time derivative of q̂˙_r(q, x, t, ϑ, θ̂) along the current
  motion (q̇, the measured ẋ, 1, ϑ̇, θ̂˙), by a central difference of step 1e-6 s.

Each step also reports the dissipation of (37) (with the fade term of spec 8.5 d),

    D = ŝᵀ K_s ŝ + k_p ‖α_x Ĵᵀ Ẑ⁻¹ Δε_x + ᾱ_r J_rᵀ Δε_r‖² + k_p α_r σ′(ϑ/T_c)/T_c · ϑ̇ · P_C(r),

which :mod:`rfc.monitor` balances against the change of V (the energy oracle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .adaptation import rate_magnitudes
from .errors import ConfigError, DepthEstimateError, MeasurementError, SingularJacobianError, TorqueLimitError
from .law import (  # noqa: F401 - the law's kernels and layouts, re-exported under their old home
    BETWEEN_FRAMES, D_BMARGIN, D_COND, D_DER, D_DEX, D_G, D_LMIN, D_MODE, D_PC, D_PO, D_U2, D_W, D_XD, D_XHATD,
    D_ZHAT, DIAG, DIMS, I_IDX, I_PMAT, I_STATE, IDX, MODE_CARTESIAN, MODE_VISION, N_DIAG, N_I, NP, PAR, PMAT,
    REFERENCES, STATE, STATUS_DEPTH, STATUS_OK, STATUS_SINGULAR_B, STATUS_SINGULAR_J, STATUS_TORQUE, control_core,
    control_step_post, control_step_pre, dget, fade_pair, integrate_estimates, mat, observe, par, parv, ppar,
    trajectory_input,
)

from .trajectory import CompiledTrajectory, compile_trajectory

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


#: "auto" hold time t_h of spec 9.1: at least this long (s) ...
HOLD_MIN_S = 0.05
#: ... and at least this many frame periods of the camera.
HOLD_FRAMES = 3


def spread_steps(spread_s: float, rate_hz: float, dt: float, observer_gain: float = 0.5) -> int:
    """n_f of :class:`RegionalController` (``spread_steps``) for ``controller.spread_s``: the control steps over which a
    frame's correction of x̂ enters it, round(min(spread_s, one frame period 1 / rate_hz) / dt), at least 1; 1 (at
    once) for an observer gain K = 1 (no declared noise: x̂ is each frame as it is, as ``observer_gain`` says).

    Why (issue #16, the fault set): a frame's correction K r added at once steps x̂, hence q̂˙_r(x̂) and ŝ, and
    −K_s ŝ turns the step into a torque spike (1.35 × the effort limit on draw 12, 40 ms of lost frames then a
    0.23 V correction with Ĵ near rank loss). Spread over 10 ms it was 1.01 ×; over the whole frame period (21 ms at
    49 Hz) the added delay made that draw's loop oscillate (stalled at 0.054 V, 2.0 ×)."""
    if not (math.isfinite(spread_s) and spread_s >= 0):
        raise ConfigError("controller.spread_s", spread_s, "a finite number >= 0 (s)")
    if observer_gain >= 1.0:
        return 1
    return max(1, int(round(min(float(spread_s), 1.0 / float(rate_hz)) / float(dt))))


def auto_hold_s(rate_hz: float) -> float:
    """``controller.hold_s = "auto"``: t_h = max(:data:`HOLD_MIN_S`, :data:`HOLD_FRAMES` / rate) (s), from
    the declared camera rate alone. 50 ms bridges a burst of lost frames at any camera rate while the
    observer's prediction drifts by about |Ẑ⁻¹Ĵ − Z⁻¹J| |q̇| t_h (≈ 1e-3 V on the paper run with 20 %
    Jacobian error); three periods keep a slow camera (30 Hz: 0.1 s) from fading out between frames
    of a burst."""
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError("camera.sensor.rate_hz", rate_hz, "a finite number > 0 (Hz)")
    return max(HOLD_MIN_S, HOLD_FRAMES / float(rate_hz))


#: "auto" β of the latency prediction: 1 up to this declared latency (s), then falling as its square.
LATENCY_FULL_VELOCITY_S = 0.03


def auto_latency_weight(latency_s: float) -> float:
    """``controller.latency_velocity_weight = "auto"``: β = min(1, (:data:`LATENCY_FULL_VELOCITY_S` / d)²)
    from the declared latency d alone. Measured on the paper run (docs/reliability.md): β = 1 tracks at
    10 and 30 ms (6.6e-4 V, as without latency) and stops on the torque limit at 50 ms; β = 0.5 tracks at
    50 ms and stops at 100 ms; β = 0 tracks at 100 ms but leaves 2.3× the no-latency error at 30 ms.
    The loop through the delayed velocity grows as β d², hence the square."""
    if not (np.isfinite(latency_s) and latency_s >= 0):
        raise ConfigError("controller.latency_s", latency_s, "a finite number >= 0 (s)")
    return 1.0 if latency_s <= LATENCY_FULL_VELOCITY_S else (LATENCY_FULL_VELOCITY_S / latency_s) ** 2


def _spd(key: str, value, n: int, allow_zero: bool = False) -> np.ndarray:
    """A scalar (times I), a list of n diagonal entries, or an n×n SPD matrix.

    With ``allow_zero`` a zero (scalar, list or matrix) is accepted: that
    adaptation is switched off (the paper's comparisons; the proof then fails).
    """
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = float(arr) * np.eye(n)
    elif arr.ndim == 1 and arr.size == n:
        arr = np.diag(arr)
    if arr.shape != (n, n) or not np.all(np.isfinite(arr)):
        raise ConfigError(key, np.asarray(value).tolist(), f"a number, {n} numbers or a {n}×{n} matrix")
    if allow_zero and not arr.any():
        return arr
    if not np.allclose(arr, arr.T) or np.linalg.eigvalsh(0.5 * (arr + arr.T)).min() <= 0:
        raise ConfigError(key, arr.tolist(), "a symmetric positive definite matrix (all entries > 0 if diagonal)")
    return arr


@dataclass
class Gains:
    """Gains of eq. (25)–(31): scalars > 0; K_s, L_d, L_k, L_z each a scalar (× I),
    a diagonal (list) or a full SPD matrix, sized when bound to a controller."""

    k_p: float = 1.0
    alpha_x: float = 1.0
    alpha_r: float = 3e-7
    K_s: object = 5.0
    L_d: object = 1e-3
    L_k: object = 1e-3
    L_z: object = 1e-3

    def __post_init__(self):
        for key in ("k_p", "alpha_x", "alpha_r"):
            v = getattr(self, key)
            if isinstance(v, bool) or not np.isfinite(float(v)) or float(v) < 0:
                raise ConfigError(f"gains.{key}", v, "a finite number >= 0")
        if self.k_p <= 0:
            raise ConfigError("gains.k_p", self.k_p, "a finite number > 0")


class RegionalController:
    """The adaptive regional controller (eq. 22–31) for one image feature.

    Args:
        robot: the known model up to the flange (:class:`rfc.robot.RobotModel`).
        kin: its :class:`rfc.regressors.KinematicRegressors`.
        regions: :class:`rfc.regions.ImageRegions` (image units).
        box: :class:`rfc.regions.CartesianBox` of the flange (m).
        trajectory: desired image trajectory: any of :mod:`rfc.trajectory` (compiled here unless it is a
            :class:`rfc.trajectory.CompiledTrajectory` already).
        gains: :class:`Gains` (K_s, L_d, L_k, L_z may be passed already as matrices).
        theta_d0: θ̂_d(0) in the base coordinates of ``base_d`` (nominal inertias).
        theta_k0, theta_z0: θ̂_k(0), θ̂_z(0) in base coordinates (nominal camera and tool).
        base_d: the dynamic base reduction (:class:`rfc.base_params.BaseReduction`).
        dt: control period (s); the estimates and the clock are integrated with it (explicit Euler).
        qr_dd: ``"filtered"`` or ``"exact"`` (see the module docstring).
        qr_dd_filter_s: time constant of the ``"filtered"`` derivative (s).
        jacobian_tol: smallest σ_min²/σ_max² of Ĵ accepted before
            :class:`SingularJacobianError` (precondition P4).
        b_margin_tol: smallest |det B| accepted by the paper's law before
            :class:`SingularJacobianError`: B⁻¹ amplifies q̂˙_r by about its inverse.
        reference: ``"clock"`` (default) or ``"paper"`` (module docstring).
        T_w: the clock's ramp time (s): x_d leaves x_c as σ(τ_v/T_w).
        fade_s: T_c (s of clock time) of the Cartesian fade; 0 switches the fade off.
        projection: an :class:`rfc.adaptation.Projection`, or ``None`` for none.
        dead_zone: an :class:`rfc.adaptation.DeadZone` scaling (29) (``laws="all"``: (29)–(31)) by ζ, or
            ``None`` for none (ζ ≡ 1).
        between_frames: ``"predict"`` (default) or ``"hold"``: what x̂ is between two
            camera frames (see :meth:`observe`).
        observer_gain: K ∈ (0, 1], the weight of a new frame in x̂ (1: take it as it is).
        hold_s: t_h of spec 9.1 (s, ≥ 0): after the last measurement the image terms act on the
            observer's prediction x̂ for t_h at full weight, then their weight v falls to 0 over
            another t_h (and rises back over t_h on a measurement); 0 turns the hold off (v ≡ 1: a
            lost measurement drops the image terms at once, as before issue #16).
        reentry_s: after a loss that faded the image terms (v < 1), the time over which v rises back
            to 1 on the measurement (s, > 0). The error found at re-entry is the loss's (x_d went back
            toward x_c, the tip did not): 0.05 s re-engaged the image term on a 0.3 V error within the
            inner loop's time constant and oscillated to 5.6× the effort limit after a 1 s occlusion
            of the paper run; 0.3 s and 1 s both recover (docs/reliability.md).
        latency_s: the declared delivery latency d of the measurements (s, ≥ 0; spec 9.2): a fresh
            frame is moved forward by Σ dt x̂˙ over the last d/dt steps. A nominal value, never the
            sensor's true latency.
        latency_velocity_weight: β ∈ [0, 1] of :func:`observe`'s latency prediction (0: spec 9.2 as written).
        observer_velocity_gain: β ∈ [0, 1] of the α–β observer (α = ``observer_gain``): at a fresh frame the
            prediction's velocity error b̂ (added to Ẑ⁻¹Ĵq̇ between frames and through a loss) moves by β r / Δt,
            r the frame's residual, Δt the time since the last fresh frame (:func:`rfc.adaptation.alpha_beta_update`);
            0: the position-only observer.
        spread_steps: n_f ≥ 1: a fresh frame's correction K r of x̂ is added in n_f equal parts over the next n_f
            control steps (the setup: a frame period, round(1 / (rate dt))), so x̂ and q̂˙_r(x̂) move continuously
            instead of stepping at each frame; the observer's recursion at the frames is the same. 1: at once.
        rate_limit: r̄ ≥ 0 (1/s): the steps of (30)–(31) are scaled by ρ = min(1, r̄ / max_i |θ̂˙_k,i| / s_i)
            (:func:`rfc.adaptation._rate_factor`), so θ̂_k moves by at most r̄ dt s_i per step; 0: no bound.
        rate_conditioning: if true, a step that lowers Ĵ's σ_min²/σ_max² (:func:`rfc.adaptation._step_conditioning`)
            is bounded by r̄ σ_min/σ_max(Ĵ) instead of r̄, so r̄ bounds Ĵ⁺'s relative rate on the way to rank loss
            (docs/theory.md, "A bound on θ̂_k's rate"); the config's default is true, this class's false.
        image_scale: the nominal camera's :attr:`rfc.camera.PinholeCamera.image_scale` (1 for the PSD): the rate
            bound's magnitudes s_i of θ̂_k are the scaled form's (:func:`rfc.adaptation.kinematic_magnitudes`).
        torque_limit_factor: F > 0: a step whose torque is not finite or exceeds F × ``effort``
            raises :class:`rfc.errors.TorqueLimitError` (nothing is integrated); 0: only a
            non-finite torque raises.
        effort: the known arm's effort limits (N·m, n); default the URDF's (``robot.effort_limit``).
    """

    def __init__(self, robot, kin, regions, box, trajectory, gains: Gains, theta_d0, theta_k0, theta_z0,
                 base_d, dt: float = 1e-3, qr_dd: str = "filtered", qr_dd_filter_s: float = 0.02,
                 jacobian_tol: float = 1e-8, b_margin_tol: float = 0.01, reference: str = "clock",
                 T_w: float = 2.0, fade_s: float = 0.0, projection=None, dead_zone=None,
                 between_frames: str = "predict", observer_gain: float = 1.0, hold_s: float = 0.0,
                 latency_s: float = 0.0, torque_limit_factor: float = 0.0, effort=None, reentry_s: float = 1.0,
                 latency_velocity_weight: float = 1.0, rate_limit: float = 0.0,
                 rate_conditioning: bool = False,
                 observer_velocity_gain: float = 0.0, spread_steps: int = 1, image_scale: float = 1.0):
        if qr_dd not in ("filtered", "exact"):
            raise ConfigError("sim.qr_dd", qr_dd, "'filtered' or 'exact'")
        if not dt > 0:
            raise ConfigError("sim.dt", dt, "a number > 0 (s)")
        if not qr_dd_filter_s > 0:
            raise ConfigError("sim.qr_dd_filter_s", qr_dd_filter_s, "a number > 0 (s)")
        if reference not in REFERENCES:
            raise ConfigError("controller.reference", reference, "one of " + ", ".join(map(repr, REFERENCES)))
        if not (np.isfinite(T_w) and T_w > 0):
            raise ConfigError("controller.T_w", T_w, "a finite number > 0 (s)")
        if not (np.isfinite(fade_s) and fade_s >= 0):
            raise ConfigError("cartesian.fade_s", fade_s, "a finite number >= 0 (s; 0 = no fade)")
        self.robot, self.kin, self.regions, self.box, self.trajectory = robot, kin, regions, box, trajectory
        self.gains = gains
        n = robot.nv
        self.n = n
        self.dt = float(dt)
        self.qr_dd_mode = qr_dd
        self.qr_dd_filter_s = float(qr_dd_filter_s)
        self.reference = reference
        self.clock_law = reference == "clock"
        self.T_w = float(T_w)
        self.T_c = float(fade_s)
        self.base_d = base_d
        self.idx_d = base_d.independent
        self.K_s = _spd("gains.K_s", gains.K_s, n)
        self.L_d = _spd("gains.L_d", gains.L_d, base_d.n_base, allow_zero=True)
        self.L_k = _spd("gains.L_k", gains.L_k, kin.n_k, allow_zero=True)
        self.L_z = _spd("gains.L_z", gains.L_z, kin.n_z, allow_zero=True)
        self.seek = None  # an rfc.seek.Seek, or None: the box stays where it was designed
        if between_frames not in BETWEEN_FRAMES:
            raise ConfigError("controller.between_frames", between_frames,
                              "one of " + ", ".join(map(repr, BETWEEN_FRAMES)))
        if not (np.isfinite(observer_gain) and 0.0 < observer_gain <= 1.0):
            raise ConfigError("controller.observer_gain", observer_gain, "a number in (0, 1]")
        self.predict = between_frames == "predict"
        self.observer_gain = float(observer_gain)
        if not (np.isfinite(hold_s) and hold_s >= 0):
            raise ConfigError("controller.hold_s", hold_s, "a finite number >= 0 (s), or \"auto\"")
        if not (np.isfinite(latency_s) and latency_s >= 0):
            raise ConfigError("controller.latency_s", latency_s, "a finite number >= 0 (s)")
        if not (np.isfinite(torque_limit_factor) and torque_limit_factor >= 0):
            raise ConfigError("sim.torque_limit_factor", torque_limit_factor, "a finite number >= 0 (0: off)")
        if not (np.isfinite(reentry_s) and reentry_s > 0):
            raise ConfigError("controller.reentry_s", reentry_s, "a finite number > 0 (s)")
        if not (np.isfinite(latency_velocity_weight) and 0.0 <= latency_velocity_weight <= 1.0):
            raise ConfigError("controller.latency_velocity_weight", latency_velocity_weight, "a number in [0, 1]")
        self.latency_velocity_weight = float(latency_velocity_weight)
        if not (np.isfinite(rate_limit) and rate_limit >= 0):
            raise ConfigError("adaptation.rate_limit", rate_limit, "a finite number >= 0 (1/s; 0: no bound)")
        self.rate_limit = float(rate_limit)
        self.rate_conditioning = bool(rate_conditioning)
        if not (np.isfinite(image_scale) and image_scale > 0):
            raise ConfigError("camera.nominal", image_scale, "a camera whose image scale is a finite number > 0")
        self.image_scale = float(image_scale)
        if not (np.isfinite(observer_velocity_gain) and 0.0 <= observer_velocity_gain <= 1.0):
            raise ConfigError("controller.observer_velocity_gain", observer_velocity_gain, "a number in [0, 1]")
        self.observer_velocity_gain = float(observer_velocity_gain)
        if not (int(spread_steps) == spread_steps and spread_steps >= 1):
            raise ConfigError("controller.spread_steps", spread_steps, "an integer >= 1 (control steps)")
        self.spread_steps = int(spread_steps)
        self.hold_s = float(hold_s)
        self.reentry_s = float(reentry_s)
        self.latency_s = float(latency_s)
        self.latency_steps = int(round(self.latency_s / self.dt))
        self.torque_limit_factor = float(torque_limit_factor)
        self.effort = np.array(robot.effort_limit if effort is None else effort, float).reshape(-1)
        self._joint_names = list(robot.joint_names) if hasattr(robot, "joint_names") else []
        if self.effort.shape != (n,) or not np.all(self.effort > 0):
            raise ConfigError("robot.effort", self.effort.tolist(), f"{n} effort limits > 0 (N m)")
        P = np.zeros(NP)
        ppar(P, "k_p", gains.k_p)
        ppar(P, "alpha_x", gains.alpha_x)
        ppar(P, "alpha_r", gains.alpha_r)
        ppar(P, "k_xE", regions.k_xE)
        ppar(P, "k_T", regions.k_T)
        ppar(P, "kappa", regions.kappa)
        ppar(P, "delta", regions.delta)
        parv(P, "x_E")[:] = regions.x_E
        parv(P, "a")[:] = regions.a
        parv(P, "xb_plus")[:] = regions.xb_plus
        parv(P, "xb_minus")[:] = regions.xb_minus
        parv(P, "box_centre")[:] = box.centre
        parv(P, 'box_half')[:] = box.half
        parv(P, "box_mask")[:] = box.mask
        if not isinstance(trajectory, CompiledTrajectory):  # any trajectory: compiled into the kernel's table
            trajectory = compile_trajectory(trajectory)
            self.trajectory = trajectory
        parv(P, "x_c")[:] = trajectory.centre
        ppar(P, "jacobian_tol", jacobian_tol)
        ppar(P, "b_margin_tol", b_margin_tol)
        ppar(P, "reference", REFERENCES.index(reference))
        parv(P, "box_Ps")[:] = box.Ps
        ppar(P, "T_w", self.T_w)
        ppar(P, "T_c", self.T_c)
        ppar(P, "dt", self.dt)
        ppar(P, "qr_dd_filter_s", self.qr_dd_filter_s)
        ppar(P, "filtered", 1.0 if qr_dd == "filtered" else 0.0)
        self._N = int(regions.N)
        if int(box.N) != self._N:
            raise ConfigError("regions.N", box.N, f"the same N for the image regions ({self._N}) and the box")
        self._nE = int(regions.n_E)
        self.theta_d0 = np.array(theta_d0, float)
        self.theta_k0 = np.array(theta_k0, float)
        self.theta_z0 = np.array(theta_z0, float)
        if self.theta_d0.shape != (base_d.n_base,):
            raise ConfigError("theta_d0", self.theta_d0.shape, f"{base_d.n_base} base parameters")
        self._thk0_full = kin.embed_k(self.theta_k0)
        ppar(P, "obs_predict", float(self.predict))
        ppar(P, "obs_gain", self.observer_gain)
        ppar(P, "hold_s", self.hold_s)
        ppar(P, "latency_steps", float(self.latency_steps))
        ppar(P, "torque_limit_factor", self.torque_limit_factor)
        ppar(P, "reentry_s", self.reentry_s)
        ppar(P, "latency_velocity_weight", self.latency_velocity_weight)
        ppar(P, "rate_limit", self.rate_limit)
        ppar(P, "rate_conditioning", 1.0 if self.rate_conditioning else 0.0)
        ppar(P, "image_scale", self.image_scale)
        ppar(P, "obs_beta", self.observer_velocity_gain)
        ppar(P, "obs_spread_steps", float(self.spread_steps))
        self._pack(P, n)
        self._zero4 = np.zeros(4)
        self._m4 = np.zeros(4)
        self.projection = projection
        self.dead_zone = dead_zone
        self.reset()

    # ------------------------------------------------------------------ packed state
    def _dims(self) -> dict:
        """The dimensions the sized tables (rfc.law.STATE, PMAT, IDX) depend on."""
        return {"n": self.n, "nd": self.base_d.n_base, "nk": self.kin.n_k, "nz": self.kin.n_z,
                "lat": self.latency_steps, "n_traj": int(self.trajectory.table.size)}

    def _pack(self, P0: np.ndarray, n: int) -> None:
        """Lay out the step kernels' arrays from the tables of :mod:`rfc.law`: P (:data:`~rfc.law.PAR`'s
        scalars ``P0``, then :data:`~rfc.law.PMAT`: the gain matrices, θ̂_k(0) embedded, the projection's
        own, the effort limits), S (:data:`~rfc.law.STATE`: the "pre" record θ̂_d, θ̂_k, θ̂_z, ϑ; the "post"
        record; then the kernels' state and work) and I (:data:`~rfc.law.DIMS`, the offsets of STATE, PMAT
        and IDX, then the index vectors of :data:`~rfc.law.IDX`)."""
        dims = self._dims()
        idx = {"idx_k": np.asarray(self.kin.idx_k), "idx_z": np.asarray(self.kin.idx_z),
               "idx_d": np.asarray(self.idx_d)}
        I = np.zeros(N_I + IDX.total(dims), dtype=np.int64)  # noqa: E741
        DIMS.pack(I, {"n": n, "nd": dims["nd"], "nk": dims["nk"], "nz": dims["nz"], "n_reg": self._N,
                      "n_E": self._nE})
        self._slots = STATE.place(I, I_STATE, dims)
        self._S = np.zeros(STATE.total(dims))
        names = STATE.names
        pre = [k for k in names if STATE.row(k).logged == "pre"]
        post = [k for k in names if STATE.row(k).logged == "post"]
        self._pre = (self._slots[pre[0]][0], sum(self._slots[pre[-1]]))
        self._post = (self._slots[post[0]][0], sum(self._slots[post[-1]]))
        assert self._pre[1] == self._post[0] and all(  # the records are adjacent and in table order
            names.index(k) == names.index(pre[0]) + i for i, k in enumerate(pre + post))
        nk, nz = dims["nk"], dims["nz"]
        mats = {"L_k": self.L_k, "L_z": self.L_z, "L_d": self.L_d, "K_s": self.K_s, "thk0_full": self._thk0_full,
                "proj_L_k": np.zeros((nk, nk)), "proj_L_z": np.zeros((nz, nz)), "proj_theta_k0": np.zeros(nk),
                "proj_theta_z0": np.zeros(nz), "effort": self.effort, "traj": self.trajectory.table,
                # the rate bound's s_i, once (rfc.adaptation._rate_factor_s): from θ̂_k(0) as the kernel read it
                "rate_s": rate_magnitudes(self._thk0_full[np.asarray(self.kin.idx_k)], self.kin.idx_k, self.image_scale)}
        PMAT.place(I, I_PMAT, dims, start=NP)
        P = np.zeros(NP + PMAT.total(dims))
        P[:NP] = P0
        PMAT.pack(P, mats, dims, start=NP)
        ppar(P, "traj_offset", float(I[I_PMAT + PMAT.names.index("traj")]))  # trajectory_input reads P only
        IDX.place(I, I_IDX, dims, start=N_I)
        IDX.pack(I, idx, dims, start=N_I)
        self._P, self._I = P, I
        self._bind_views()

    def _bind_views(self) -> None:
        """Views of S on the hot path (rebuilt after a copy or unpickling)."""
        S, sl = self._S, self._slots
        self._tau_v, self._va, self._vb, self._qr_dd_v, self._r_v, self._x_v4 = (
            S[sl[k][0]:sl[k][0] + sl[k][1]] for k in ("tau_cmd", "va", "vb", "qr_dd", "r", "meas"))
        self._x_v = self._x_v4[:2]  # x̂ of this step (the seek's input)
        self._driver = None  # (the _core it was built for, stepper()): built at the first step_measured

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        for key in ("_tau_v", "_va", "_vb", "_qr_dd_v", "_r_v", "_x_v4", "_x_v", "_driver"):
            state.pop(key, None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._bind_views()

    def _view(key, doc=None):  # noqa: N805 (a property factory, used in the class body only)
        def get(self):
            o, m = self._slots[key]
            return self._S[o:o + m]

        def put(self, value):
            o, m = self._slots[key]
            self._S[o:o + m] = value

        return property(get, put, doc=doc or f"{STATE.row(key).meaning} (a view of the controller's state)")

    def _scalar(key, doc=None, cast=float):  # noqa: N805
        def get(self):
            return cast(self._S[self._slots[key][0]])

        def put(self, value):
            self._S[self._slots[key][0]] = value

        return property(get, put, doc=doc or STATE.row(key).meaning)

    theta_d = _view("theta_d", "θ̂_d (base coordinates), a view of the controller's state")
    theta_k = _view("theta_k", "θ̂_k (base coordinates)")
    theta_z = _view("theta_z", "θ̂_z (base coordinates)")
    _thk_full = _view("thk_full")
    _thz_full = _view("thz_full")
    diag = _view("diag", "the diagnostics of the last step (layout rfc.law.DIAG; offsets D_*)")
    flange_position = _view("r", "r(q) of the last step (m), before any perturbed evaluation")
    proj_k = _view("proj_k")
    proj_z = _view("proj_z")
    s_hat = _view("s_hat")
    qr_d = _view("qr_d")
    qr_dd = _view("qr_dd")
    tau = _view("tau_cmd", "τ of the last step (what step returns)")
    _tau_a = _view("tau_a")
    _dthk = _view("dthk")
    _dthz = _view("dthz")
    clock = _scalar("clock", "ϑ (s of clock time)")
    clock_rate = _scalar("clock_rate", "ϑ̇ used at the last step")
    fade = _scalar("fade", "1 − σ(ϑ/T_c) at the last step")
    dissipation = _scalar("dissipation", "D of (37) at the last step")
    projected_steps = _scalar("proj_steps", "steps at which the projection moved θ̂", int)
    adapt_factor = _scalar("adapt_factor", "ζ of the dead zone at the last step (1: full rate)")
    mod_d = _view("mod_d", "the dead zone's correction of θ̂_d at the last step, (ζ − 1) × its Euler step")
    mod_k = _view("mod_k", "the dead zone's correction of θ̂_k at the last step")
    mod_z = _view("mod_z", "the dead zone's correction of θ̂_z at the last step")
    x_hat = _view("x_hat", "x̂, the image position the last step used (:meth:`observe`; stale when unseen)")
    confidence = _scalar("confidence", "c, the vision confidence of spec 9.1 after the last step (s, in [0, T_c + T_w])")
    vision = _scalar("vision", "v, the weight of the image terms at the last step (spec 9.1; 1 while seen steadily)")
    prediction_s = _scalar("prediction_s", "s the controller has acted on its prediction x̂ without a measurement, "
                                           "at the last step (spec 9.1; 0 with a measurement, or with none and "
                                           "nothing to predict)")
    _vis_u = _scalar("vis_u")
    _conf_rate = _scalar("conf_rate")
    _vis_dot = _scalar("vis_dot")
    del _view, _scalar

    def state_field(self, name: str) -> np.ndarray:
        """The field ``name`` of :data:`rfc.law.STATE` as a view of the controller's state."""
        o, m = self._slots[STATE.row(name).name]
        return self._S[o:o + m]

    @property
    def w(self) -> float:
        """The weight of the last step (w of (23); the clock's σ(τ_v/T_w))."""
        return float(dget(self.diag, "w"))

    @property
    def pre_record(self) -> np.ndarray:
        """θ̂_d, θ̂_k, θ̂_z, ϑ as one view (what the simulation logs before a step)."""
        return self._S[self._pre[0]:self._pre[1]]

    @property
    def post_record(self) -> np.ndarray:
        """The fields of :data:`rfc.law.STATE` logged "post" (diag, r, ϑ̇, fade, D, proj_k, proj_z, ŝ, q̂˙_r, τ,
        ζ, mod_d, mod_k, mod_z, x̂, r_c, c, v, time unseen) as one view (logged after a step)."""
        return self._S[self._post[0]:self._post[1]]

    @property
    def records(self) -> np.ndarray:
        """:attr:`pre_record` then :attr:`post_record`, one view (they are adjacent in the state)."""
        return self._S[self._pre[0]:self._post[1]]

    def record_layout(self) -> dict[str, tuple[str, int, int]]:
        """name -> (record, offset, size) of what :attr:`pre_record` and :attr:`post_record` hold
        (the rows of :data:`rfc.law.STATE` logged "pre" or "post")."""
        out = {}
        for row in STATE.rows:
            if row.logged in ("pre", "post"):
                o, m = self._slots[row.name]
                base = self._pre[0] if row.logged == "pre" else self._post[0]
                out[row.name] = (row.logged, o - base, m)
        return out

    @property
    def projection(self):
        """The :class:`rfc.adaptation.Projection` after each update, or ``None``."""
        return self._projection

    @projection.setter
    def projection(self, pr) -> None:
        self._projection = pr
        P, I = self._P, self._I
        ppar(P, "proj_on", 0.0 if pr is None else 1.0)
        if pr is None:
            return
        ppar(P, "proj_k_on", float(pr.on_k))
        ppar(P, "proj_z_on", float(pr.on_z))
        ppar(P, "proj_eps", pr.eps)
        ppar(P, "proj_ceiling", pr.ceiling)
        ppar(P, "proj_floor", pr.depth_floor)
        ppar(P, "proj_iterations", pr.iterations)
        for key, m in (("proj_L_k", pr.L_k), ("proj_L_z", pr.L_z), ("proj_theta_k0", pr.theta_k0),
                       ("proj_theta_z0", pr.theta_z0)):
            m = np.ascontiguousarray(m, float).reshape(-1)
            mat(P, I, key)[:m.size] = m

    @property
    def dead_zone(self):
        """The :class:`rfc.adaptation.DeadZone` scaling the update laws by ζ, or ``None``."""
        return self._dead_zone

    @dead_zone.setter
    def dead_zone(self, dz) -> None:
        self._dead_zone = dz
        ppar(self._P, "dz_threshold", 0.0 if dz is None else dz.threshold)
        ppar(self._P, "dz_all", 1.0 if (dz is not None and dz.laws == "all") else 0.0)

    def reset(self) -> None:
        """Back to θ̂(0), ϑ = 0 and an empty q̂¨_r filter."""
        self._S[:] = 0.0
        self.adapt_factor = 1.0
        self._last_meas = None
        self.theta_d = self.theta_d0
        self.theta_k = self.theta_k0
        self.theta_z = self.theta_z0
        self._thk_full = self.kin.embed_k(self.theta_k0)
        self._thz_full = self.kin.embed_z(self.theta_z0)
        self.flange_position = np.nan
        self.fade = 1.0  # 1 − σ(c/T_c) at the last step
        self._vis_u = 1.0  # the first entry is taken at full weight (v = 1)
        self.vision = 1.0
        self.status = STATUS_OK
        seek = getattr(self, "seek", None)
        if seek is not None:
            seek.reset()
            self.set_box_centre(seek.start)

    # ------------------------------------------------------------------ clock
    def fade_factor(self, conf: float) -> tuple[float, float]:
        """(1 − σ(c/T_c), d/dc of it) at the confidence c; (1, 0) without a fade."""
        return fade_pair(self._P, float(conf))

    def desired(self, t: float, theta: float, out: np.ndarray, conf: float | None = None) -> float:
        """The trajectory input of the kernel into ``out`` (4,); returns the weight w.

        Clock: τ_v = max(0, ϑ − T_c), w = σ(τ_v/T_w),
        out = [w x_v(τ_v), σ′(τ_v/T_w) x_v(τ_v)/T_w + w ẋ_v(τ_v)] = [x_d − x_c, dx_d/dϑ].
        Paper: out = [x_v(t), ẋ_v(t)] (the kernel applies w(x)). ``conf``: the confidence c of the
        ramp (spec 9.1); default c = ϑ (no loss so far).
        """
        return trajectory_input(self._P, float(t), float(theta), float(theta if conf is None else conf), out)

    def _raise(self, status, t):
        d = self.diag
        if status == STATUS_TORQUE:
            tau, lim = self.tau, self.effort
            frac = np.abs(tau) / lim
            i = int(np.argmax(np.where(np.isfinite(frac), frac, np.inf)))
            name = f", '{self._joint_names[i]}'" if i < len(self._joint_names) else ""
            what = ("is not finite" if not np.all(np.isfinite(tau)) else
                    f"exceeds sim.torque_limit_factor = {self.torque_limit_factor:g} x the URDF's effort limit "
                    f"at joint {i + 1} of {len(tau)}{name} (|tau| = {abs(tau[i]):.4g} N m, {frac[i]:.3g} x its effort "
                    f"{lim[i]:.4g} N m)")
            raise TorqueLimitError(
                f"t = {t:.4f} s: the commanded torque tau = {np.array2string(tau, precision=4)} N m {what}; "
                "the step is refused (nothing integrated). Either sim.torque_limit_factor is set below what the "
                "task needs, or the law has left the region where the proof holds (a lost or delayed measurement, "
                "a design the pre-flight could not check): see docs/reliability.md.",
                t)
        if status == STATUS_SINGULAR_J:
            raise SingularJacobianError(
                f"t = {t:.4f} s: the estimated image Jacobian J_hat is near-singular "
                f"(sigma_min^2/sigma_max^2 = {dget(d, 'cond_J'):.3g} <= jacobian_tol = {par(self._P, 'jacobian_tol'):.3g}); "
                "precondition P4 fails. Keep the arm away from its singularities (e.g. a stretched SCARA) "
                "or lower the adaptation gains L_k."
            )
        if status == STATUS_DEPTH:
            raise DepthEstimateError(
                f"t = {t:.4f} s: the estimated depth Z_hat = {dget(d, 'Z_hat'):.4g} m is not positive; "
                "precondition P4 fails. Check the nominal camera (theta_z(0)) or lower L_z."
            )
        raise SingularJacobianError(
            f"t = {t:.4f} s: B = I - J_hat^+ Z A Z^-1 J_hat of the paper's reference law is near-singular: "
            f"det B = 1 - c^T S x_v = {dget(d, 'det_B'):.3g}, |det B| <= sim.b_margin_tol = {par(self._P, 'b_margin_tol'):.3g}. "
            "The weight w rises while the circle's offset x_v points where the tip is heading (spec 8.1); "
            "use controller.reference = 'clock', whose B is the identity, or widen regions.delta."
        )

    def set_box_centre(self, centre) -> None:
        """Move the Cartesian box (19) to ``centre`` (m, 3), from the next step on (the seek, spec 8.5 e)."""
        c = np.asarray(centre, float).reshape(3)
        if not np.all(np.isfinite(c)):
            raise ConfigError("cartesian.centre", c.tolist(), "3 finite numbers (m)")
        object.__setattr__(self.box, "centre", c.copy())
        parv(self._P, "box_centre")[:] = c

    def step(self, t: float, q: np.ndarray, qd: np.ndarray, measurement) -> np.ndarray:
        """One control step: joint torque τ (N·m, n) from eq. (28); updates θ̂ by (29)–(31) and ϑ.

        Args:
            t: time (s).
            q, qd: joint positions (rad) and velocities (rad/s).
            measurement: the camera's :class:`rfc.camera.Measurement` (image position x
                and velocity ẋ, image units), or ``None`` when the tip is not seen.

        Returns the torque array (owned by the controller; copy it to keep it).
        Raises :class:`SingularJacobianError` / :class:`DepthEstimateError` when
        precondition P4 fails, and :class:`rfc.errors.MeasurementError` (before any state
        changes: the same step may be taken again with ``None``) for a measurement no sensor
        can give (:meth:`check_measurement`).
        """
        if measurement is not None:
            self.check_measurement(t, measurement)  # before anything changes (issue #16, F1)
            m = self._m4
            m[:2] = measurement.x
            m[2:] = measurement.x_dot
            fresh = measurement is not self._last_meas  # the camera holds the same object between frames
            self._last_meas = measurement
            return self.step_measured(t, q, qd, m, 2 if fresh else 1)
        self._last_meas = None
        return self.step_measured(t, q, qd, self._zero4, 0)

    #: the sensor's bounds (u_min, u_max, v_min, v_max), image units, that :meth:`step` checks a
    #: measurement against (:func:`rfc.setup.build` sets the nominal camera's); None: finiteness only
    image_bounds = None
    #: how far outside :attr:`image_bounds` a measured position may lie, as a fraction of the sensor's
    #: width (noise at the edge), before :meth:`step` refuses it
    IMAGE_MARGIN = 0.05

    def check_measurement(self, t: float, measurement) -> None:
        """Refuse a measurement that no sensor can deliver, before any state changes: x or ẋ not finite,
        or x outside :attr:`image_bounds` by more than :attr:`IMAGE_MARGIN` of the width. Raises
        :class:`rfc.errors.MeasurementError` naming the value, the time and the allowed range; the
        controller is untouched, so the caller may go on (e.g. with ``None``, a lost frame)."""
        x = np.asarray(measurement.x, float).reshape(-1)
        xd = np.asarray(measurement.x_dot, float).reshape(-1)
        b = self.image_bounds
        if b is not None:
            u0, u1, v0, v1 = (float(a) for a in b)
            mu, mv = self.IMAGE_MARGIN * (u1 - u0), self.IMAGE_MARGIN * (v1 - v0)
            allowed = (f"finite, inside the sensor [{u0:g}, {u1:g}] x [{v0:g}, {v1:g}] "
                       f"(+/- {mu:g}, {mv:g} for noise at the edge)")
        else:
            allowed = "finite"
        bad = None
        if x.shape != (2,) or not np.all(np.isfinite(x)):
            bad = ("measurement.x", x)
        elif xd.shape != (2,) or not np.all(np.isfinite(xd)):
            bad, allowed = ("measurement.x_dot", xd), "2 finite numbers (image units per second)"
        elif b is not None and not (u0 - mu <= x[0] <= u1 + mu and v0 - mv <= x[1] <= v1 + mv):
            bad = ("measurement.x", x)
        if bad is not None:
            raise MeasurementError(
                f"t = {float(t):.4f} s: {bad[0]} = {np.array2string(bad[1], precision=6)} is not a measurement "
                f"the sensor can give (allowed: {allowed}); the step is refused before any state changed. "
                "Pass None for this step (a lost frame) and go on: see docs/reliability.md.", bad[0], bad[1], t)

    def step_measured(self, t: float, q: np.ndarray, qd: np.ndarray, m: np.ndarray, seen: int) -> np.ndarray:
        """:meth:`step` with the camera's held sample as one array ``m`` = [x, ẋ] (4,; ignored when
        not seen). ``seen``: 0 not seen, 1 seen (the frame of an earlier step), 2 seen (a new frame;
        what :meth:`rfc.camera.CameraSensor.sample_into` returns).

        The whole step is two compiled kernels around Pinocchio: the flange Jacobian and pose,
        :func:`control_step_pre` (with :func:`observe`), the seek's update (Python, while it is
        active), the two regressor calls, :func:`control_step_post`.
        """
        drv = self._driver
        if drv is None or drv[0] is not type(self)._core:  # built once, again if a test replaced _core
            drv = self._driver = (type(self)._core, self.stepper())
        return drv[1](t, q, qd, m, seen)

    def stepper(self, check_measurements: bool = False):
        """The one driver of a control step, as a closure ``step(t, q, q̇, m, seen) -> τ`` over the
        controller's arrays and Pinocchio objects: the flange Jacobian and pose, :func:`control_step_pre`
        (with :func:`observe`), then :meth:`finisher` (the seek's update while it is active, the error
        for a failed precondition, the "exact" q̂¨_r, the two regressor calls, :func:`control_step_post`).
        :meth:`step_measured` (and so :meth:`step`) calls it; the simulation's fused path runs the same
        sequence with the camera's kernel fused into the pre kernel (:meth:`kernel_inputs`) and this
        same :meth:`finisher`. Valid while this controller and its robot are not copied. A ``_core``
        replaced on the class (the law mutations of tests/test_law.py) is called instead of the kernel.

        ``check_measurements``: for a user's own loop (docs/architecture.md), each new frame (``seen = 2``) is
        checked as :meth:`step` checks a :class:`rfc.camera.Measurement` (:meth:`check_measurement`: finite, on
        the sensor within :attr:`IMAGE_MARGIN`) before any state changes, and a bad one raises
        :class:`rfc.errors.MeasurementError`; a few float comparisons a new frame. False (the simulation's own
        loops, whose camera cannot give such a frame): no check.
        """
        if check_measurements:
            return self._checked(self.stepper())
        P, I, S = self._P, self._I, self._S
        robot = self.robot
        model, data, fid, oMf = robot.model, robot.data, robot.flange_id, robot.flange_placement
        cfj, lwa = pin.computeFrameJacobian, _LWA
        core = None if type(self)._core is _KERNEL_CORE else self._core
        pre, finish = control_step_pre, self.finisher()

        def step(t, q, qd, m, seen):
            J6 = cfj(model, data, q, fid, lwa)
            H = oMf.homogeneous
            status = pre(P, I, S, t, qd, J6, H, m, seen, True) if core is None else core(t, qd, J6, H, m, seen, True)
            return finish(t, q, qd, seen, status)

        return step

    def _checked(self, step):
        """``step`` behind :meth:`check_measurement` for new frames (:meth:`stepper`'s ``check_measurements``)."""
        b = self.image_bounds
        if b is not None:
            u0, u1, v0, v1 = (float(a) for a in b)
            mu, mv = self.IMAGE_MARGIN * (u1 - u0), self.IMAGE_MARGIN * (v1 - v0)
            lo_u, hi_u, lo_v, hi_v = u0 - mu, u1 + mu, v0 - mv, v1 + mv
        else:
            lo_u = lo_v = -math.inf
            hi_u = hi_v = math.inf
        isfinite = math.isfinite

        class _Frame:  # what check_measurement reads of a Measurement
            __slots__ = ("x", "x_dot")

        def checked(t, q, qd, m, seen):
            if seen == 2:
                x0, x1, d0, d1 = float(m[0]), float(m[1]), float(m[2]), float(m[3])
                if not (isfinite(x0) and isfinite(x1) and isfinite(d0) and isfinite(d1)
                        and lo_u <= x0 <= hi_u and lo_v <= x1 <= hi_v):
                    f = _Frame()
                    f.x, f.x_dot = np.array([x0, x1]), np.array([d0, d1])
                    self.check_measurement(t, f)  # raises, naming the value, the time and the range
            return step(t, q, qd, m, seen)

        return checked

    def kernel_inputs(self) -> tuple | None:
        """(P, I, S, model, data, flange id, flange placement): what a caller needs to run
        the flange Jacobian and :func:`control_step_pre` itself, then :meth:`finisher` (the
        simulation fuses the camera's kernel with the pre kernel); None when ``_core`` is
        replaced on the class (tests/test_law.py), whose steps must go through :meth:`stepper`."""
        if type(self)._core is not _KERNEL_CORE:
            return None
        robot = self.robot
        return self._P, self._I, self._S, robot.model, robot.data, robot.flange_id, robot.flange_placement

    def finisher(self):
        """The rest of :meth:`step_measured` after :func:`control_step_pre` returned ``status``,
        as a closure ``finish(t, q, q̇, seen, status) -> τ``: the seek's update while it is
        active, the error for a failed precondition, the "exact" q̂¨_r, the two regressors and
        :func:`control_step_post`."""
        P, I, S = self._P, self._I, self._S
        robot = self.robot
        model, data = robot.model, robot.data
        reg = pin.computeJointTorqueRegressor
        va, vb, qr_dd, tau = self._va, self._vb, self._qr_dd_v, self._tau_v
        exact = self.qr_dd_mode != "filtered"
        post = control_step_post
        r_v, x_v, x_v4 = self._r_v, self._x_v, self._x_v4

        def finish(t, q, qd, seen, status):
            sk = self.seek
            if sk is not None and sk.active and sk.update(t, r_v, x_v if seen else None):
                self.set_box_centre(sk.centre)  # from the next step on (spec 8.5 e)
            if status:
                self.status = status
                self._raise(status, t)
            if exact:
                self._exact_qr_dd(t, q, qd, x_v4.copy(), seen)
            if post(P, I, S, reg(model, data, q, va, qr_dd), reg(model, data, q, vb, qr_dd), seen):
                self.status = STATUS_TORQUE
                self._raise(STATUS_TORQUE, t)
            return tau

        return finish

    def _core(self, t, qd, J6, H, m, seen, main) -> int:
        """One evaluation of the control kernel (:func:`control_step_pre`), the law's rates
        θ̂˙_k, θ̂˙_z in :attr:`_dthk`, :attr:`_dthz` for :func:`control_step_post` to integrate
        (tests/test_law.py wraps this to mutate the law)."""
        return control_step_pre(self._P, self._I, self._S, t, qd, J6, H, m, seen, main)

    def _exact_qr_dd(self, t, q, qd, m, seen, h: float = 1e-6) -> None:
        """q̂¨_r = d/dt q̂˙_r along (q̇, ẋ, 1, ϑ̇, ċ, v̇, θ̂˙) by a central difference of step h (s)."""
        S = self._S
        saved = S.copy()
        kin = self.kin
        theta, rate = self.clock, self.clock_rate
        ic, iv = self._slots["confidence"][0], self._slots["vision"][0]
        conf, crate = S[ic], self._conf_rate
        vis, vdot = S[iv], self._vis_dot
        zk = self.adapt_factor if par(self._P, "dz_all") != 0.0 else 1.0  # θ̂˙ as the dead zone lets it move
        dthk, dthz = zk * self._dthk, zk * self._dthz
        thk, thz = self._thk_full.copy(), self._thz_full.copy()
        if self.robot.nq == self.robot.nv:
            q_p, q_m = q + h * qd, q - h * qd
        else:  # continuous joints etc.: move on the configuration manifold
            q_p = pin.integrate(self.robot.model, q, h * qd)
            q_m = pin.integrate(self.robot.model, q, -h * qd)
        out = []
        for sgn, tt, th, qq in ((1.0, t + h, theta + h * rate, q_p), (-1.0, t - h, max(0.0, theta - h * rate), q_m)):
            thk_s, thz_s = thk.copy(), thz.copy()
            if seen:
                thk_s[kin.idx_k] += sgn * h * dthk
                thz_s[kin.idx_z] += sgn * h * dthz
            self._thk_full, self._thz_full, self.clock = thk_s, thz_s, th
            S[ic] = max(0.0, conf + sgn * h * crate)
            S[iv] = min(1.0, max(0.0, vis + sgn * h * vdot))
            J6, H = self.robot.flange_jacobian(qq)
            x, xdot = m[:2], m[2:]
            self._core(tt, qd, J6, H, np.concatenate([x + sgn * h * xdot, xdot]), seen, False)
            out.append(self.qr_d.copy())
            S[:] = saved
        self.qr_dd = (out[0] - out[1]) / (2.0 * h)


_KERNEL_CORE = RegionalController._core  # as defined here (stepper calls the kernel directly unless it was replaced)
