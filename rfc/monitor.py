"""The theorem as a test oracle: the Lyapunov function (34) and preconditions P0–P5.

The simulator knows the truth, so V is evaluated at every logged step with the true
inertia matrix M(q), the true image position x of the tip (also when the camera does
not see it) and the true parameters θ (in the controller's base coordinates):

    V = ½ ŝᵀ M ŝ + v P_O(x) + (1 − σ(c/T_c)) P_C(r) + ½ Δθ_dᵀ L_d⁻¹ Δθ_d + ½ Δθ_kᵀ L_k⁻¹ Δθ_k + ½ Δθ_zᵀ L_z⁻¹ Δθ_z

with Δθ = θ − θ̂, the fade factor of spec 8.5 d at the vision confidence c (1 without a fade) and
the vision weight v of spec 9.1 (1 while the measurement is steady; logged as ``vision``). A term whose
adaptation gain is zero (adaptation off) is left out of V: its Δθ is then constant
and the proof does not cover the run.

The energy-balance oracle (spec 8.3): (37) is an equality, V̇ = −D with the
dissipation D the controller reports (:class:`rfc.controller.RegionalController`),
so per logged step

    ρ_k = V_{k+1} − V_k + Δt · D_k − ΔE_proj,k − ΔE_mod,k − ΔE_Euler,k

must vanish up to discretisation, on the steps the proof covers: a step whose controller had no
measurement but acted on its observer's prediction x̂ (spec 9.1, ``prediction_s`` > 0), or
had none while the true tip was on the sensor (a dropout: P_O moves at the true x with nothing
cancelling it), is *not covered* — its ρ is reported apart (``uncovered_energy``, ``uncovered_steps``)
and left out of the residual. The proof says nothing there; what bounds such a stretch is its
length (at most 2 t_h on the prediction, ``controller.hold_s``) and, after it, the reaching
phase's k_p α_r max P_C of spec 8.5 d (counted in D through ċ = −1). ΔE_proj,k ≤ 0 is the change of the parameter
energy caused by the projection at that step (from the logged corrections),
ΔE_mod,k the change caused by the dead zone of :class:`rfc.adaptation.DeadZone`
(the logged corrections ``mod_*``: the update was ζ δ instead of δ; 0 without one), and
ΔE_Euler,k = ½ δᵀ L⁻¹ δ ≥ 0, δ = θ̂_{k+1} − θ̂_k − (projection) − (dead zone), is the
second-order term of the explicit-Euler update of θ̂: E(θ̂ + δ) − E(θ̂) =
−δᵀ L⁻¹ Δθ + ½ δᵀ L⁻¹ δ, whose first part is what the proof cancels and whose second
part grows with L (it is the discrete-time reason why too large an adaptation gain
makes V rise). Both are known without the truth. The
summary reports Σρ / Σ(Δt · D) as ``energy_residual``: a wrong update law breaks the
cancellations of the proof and leaves a residual of the order of the dissipation
itself, while "V never rises" cannot see it because V is mostly parameter energy.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numba import njit

from .regions import (CartesianBox, ImageRegions, _superellipse_axis, cartesian_axis, cartesian_potential,
                      external_potential, external_potential_s, superellipse, superellipse_points, task_boundary_points,
                      task_potential, task_potential_s)

V_TERMS = ("kinetic", "P_O", "P_C", "theta_d", "theta_k", "theta_z")


def mass_matrices(robot, q: np.ndarray, native: bool | None = None) -> np.ndarray:
    """M(q) (n, nv, nv) of ``robot`` (:class:`rfc.robot.RobotModel`) at each row of ``q``, by
    Pinocchio's CRBA (a fresh Data). Only the upper triangle is meaningful (what the C++
    CRBA fills; :func:`kinetic_energies` reads only that): :meth:`RobotModel.mass_matrix`
    without its per-call symmetrisation.

    ``native``: True computes them in one C call over every row (rfc.native's ``crba_batch`` on a C++
    copy of the model: the same CRBA of the wheel's library, without a Python call per row); False
    with one ``pinocchio.crba`` call per row (the reference path); None (default): natively when this
    process has loaded rfc.native already (the compiled loop did), never building or loading it here."""
    if native is None:
        from . import native as _native

        native = _native.loaded() is not None
    if native and len(q):
        from .native import NativeModel

        return NativeModel(robot.model).crba_batch(q)
    return _mass_matrices_python(robot, q)


def _mass_matrices_python(robot, q: np.ndarray) -> np.ndarray:
    crba, model, data = pin.crba, robot.model, robot.model.createData()
    out = np.empty((len(q), robot.nv, robot.nv))
    for i, qi in enumerate(q):
        out[i] = crba(model, data, qi)
    return out


@njit(cache=True)
def kinetic_energies(M, s, out):
    """out[i] = ½ sᵢᵀ Mᵢ sᵢ with Mᵢ symmetric from its upper triangle."""
    n = s.shape[1]
    for i in range(s.shape[0]):
        e = 0.0
        for a in range(n):
            e += M[i, a, a] * s[i, a] * s[i, a]
            for b in range(a + 1, n):
                e += 2.0 * M[i, a, b] * s[i, a] * s[i, b]
        out[i] = 0.5 * e


@njit(cache=True)
def _potentials(x, xd, r, rc, xE, a, nE, kappa, kxE, xbp, xbm, kT, N, half, mask, NC, Ps, PO, PC):
    """P_T + P_E of (12), (14) at each (x, x_d) and P_C/(k_p α_r) of (20) at each r (box centre
    rc[i], or rc[0] for a fixed box).

    On scalars: :func:`rfc.regions.task_potential_s` and :func:`rfc.regions.external_potential_s` (what
    task_potential and external_potential return, without writing a gradient array) and, per constrained
    coordinate, :func:`rfc.regions.cartesian_axis` summed as :func:`rfc.regions.cartesian_potential` sums it:
    the same values without three compiled calls a row on array arguments (two row slices and the region
    arrays, each increfed and decrefed); bit for bit with :func:`_potentials_arrays` (tests/test_overhead_cache.py)."""
    fixed = rc.shape[0] == 1
    for i in range(x.shape[0]):
        x0, x1 = x[i, 0], x[i, 1]
        PT, _, _ = task_potential_s(x0, x1, xd[i, 0], xd[i, 1], xbp[0], xbp[1], xbm[0], xbm[1], kT, N)
        PE, _, _ = external_potential_s(x0, x1, xE[0], xE[1], a[0], a[1], nE, kappa, kxE, N)
        PO[i] = PT + PE
        PC[i] = _box_potential_s(r, i, rc, 0 if fixed else i, half, mask, NC, Ps)


@njit(cache=True)
def _potentials_arrays(x, xd, r, rc, xE, a, nE, kappa, kxE, xbp, xbm, kT, N, half, mask, NC, Ps, PO, PC):
    """:func:`_potentials` as it was, by the region functions on the row's slices (the reference)."""
    g2 = np.empty(2)
    g3 = np.empty(3)
    fixed = rc.shape[0] == 1
    for i in range(x.shape[0]):
        PO[i] = task_potential(x[i], xd[i], xbp, xbm, kT, N, g2) + external_potential(x[i], xE, a, nE, kappa, kxE,
                                                                                        N, g2)
        PC[i] = cartesian_potential(r[i], rc[0] if fixed else rc[i], half, mask, NC, Ps, g3)


def box_centres(result) -> np.ndarray:
    """The Cartesian box's centre at each logged step (n_log, 3), or (1, 3) for a fixed box
    (a log with a ``box_centre`` signal: the seek moved it)."""
    log = result.log
    if "box_centre" in log:
        return np.ascontiguousarray(log["box_centre"], dtype=float)
    return np.asarray(result.setup.box.centre, float).reshape(1, 3)


def lyapunov(result) -> tuple[np.ndarray, np.ndarray]:
    """V of eq. (34) at every logged step and its six terms (columns as :data:`V_TERMS`).

    Vectorised over the log: the true M(q) of every step by Pinocchio (:func:`mass_matrices`),
    then one compiled loop each for the kinetic term and the potentials. Equal to the
    per-step evaluation (tests/test_monitor.py) to round-off.
    """
    s = result.setup
    ctrl = s.controller
    log = result.log
    n_log = len(log["t"])
    terms = np.zeros((n_log, 6))
    reg: ImageRegions = s.regions
    box: CartesianBox = s.box
    g = ctrl.gains
    truth = s.truth
    if n_log:
        f64 = lambda key: np.ascontiguousarray(log[key], dtype=float)  # noqa: E731
        kinetic_energies(mass_matrices(s.plant, f64("q")), f64("s_hat"), terms[:, 0])
        PO, PC = feature_potentials(result, f64("x"), f64("x_d"), f64("r"))
        terms[:, 1] = g.k_p * g.alpha_x * PO * (log["vision"] if "vision" in log else 1.0)
        terms[:, 2] = g.k_p * g.alpha_r * PC * (log["fade"] if "fade" in log else 1.0)
    for col, key, L, th in ((3, "theta_d", ctrl.L_d, truth.theta_d), (4, "theta_k", ctrl.L_k, truth.theta_k),
                            (5, "theta_z", ctrl.L_z, truth.theta_z)):
        if not L.any():
            continue
        Linv = np.linalg.inv(L)
        if SUMMARY_BATCHED and n_log:  # ½ (θ − θ̂_i)ᵀ L⁻¹ (θ − θ̂_i) row by row, without the (n, n_θ) error array
            A = np.ascontiguousarray(Linv, dtype=float)
            _half_error_quadratics(np.ascontiguousarray(th, dtype=float), np.ascontiguousarray(log[key], dtype=float),
                                   A, not np.any(A - np.diag(np.diagonal(A))), np.empty(len(th)), terms[:, col])
            continue
        d = th[None, :] - log[key]
        terms[:, col] = 0.5 * _quadratic_rows(d, Linv)
    return terms.sum(axis=1), terms


@njit(cache=True)
def _half_error_quadratics(th, est, A, diagonal, buf, out):
    """out[i] = ½ (θ − θ̂_i)ᵀ A (θ − θ̂_i): :func:`lyapunov`'s ``0.5 * _quadratic_rows(θ − θ̂, A)`` row by row, the
    same operations (the error, then the row's sum as :func:`_quadratic_rows_kernel` forms it): the same bits."""
    m = th.shape[0]
    for i in range(est.shape[0]):
        for a in range(m):
            buf[a] = th[a] - est[i, a]
        out[i] = 0.5 * _quad_row(buf, m, A, diagonal)


def feature_potentials(result, x: np.ndarray, x_d: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P_O, P_C/(k_p α_r)) per logged step: P_O = Σ_a (P_T + P_E)(x_a, x_d,a), the sum over the m feature points of
    eq. (21) (x, x_d of width 2m, point after point; m = 1: the one point), at the true image positions."""
    s = result.setup
    reg: ImageRegions = s.regions
    box: CartesianBox = s.box
    n_log = len(x)
    PO, PC = np.zeros(n_log), np.empty(n_log)
    po = np.empty(n_log)
    for a in range(x.shape[1] // 2):
        xa = x if x.shape[1] == 2 else np.ascontiguousarray(x[:, 2 * a:2 * a + 2])
        xda = x_d if x_d.shape[1] == 2 else np.ascontiguousarray(x_d[:, 2 * a:2 * a + 2])
        (_potentials if SUMMARY_BATCHED else _potentials_arrays)(
                    xa, xda, r, box_centres(result), reg.x_E, reg.a, reg.n_E, reg.kappa, reg.k_xE, reg.xb_plus,
                    reg.xb_minus, reg.k_T, reg.N, box.half, box.mask, box.N, box.Ps, po, PC)
        if a == 0:
            PO[:] = po
        else:
            PO += po
    return PO, PC


def box_potential(box: CartesianBox, r, centre=None) -> float:
    """P_C/(k_p α_r) of the box at r, about ``centre`` (the box's own centre when None)."""
    if centre is None:
        return box.potential(r)[0]
    g = np.empty(3)
    return cartesian_potential(np.asarray(r, float), np.asarray(centre, float), box.half, box.mask, box.N, box.Ps, g)


def seek_energy(result) -> np.ndarray:
    """ΔE_seek,k = k_p α_r fade_{k+1} [P̄_C(r_{k+1}; r_c,k+1) − P̄_C(r_{k+1}; r_c,k)] per logged step (rfc.seek).

    The explicit change of V when the seek moves the box between two steps; zero where
    the box did not move.
    """
    log = result.log
    n = len(log["t"])
    out = np.zeros(max(n - 1, 0))
    c = log.get("box_centre")
    if c is None or n < 2:
        return out
    moved = np.flatnonzero(np.any(c[1:] != c[:-1], axis=1))
    if not moved.size:
        return out
    s = result.setup
    g = s.controller.gains
    box = s.box
    fade = log["fade"] if "fade" in log else np.ones(n)
    if SUMMARY_BATCHED:  # one compiled pass over the moved rows, the same operations (_seek_energy_rows)
        _seek_energy_rows(moved.astype(np.int64), np.ascontiguousarray(log["r"], dtype=float),
                          np.ascontiguousarray(c, dtype=float), np.ascontiguousarray(fade, dtype=float),
                          g.k_p * g.alpha_r, box.half, box.mask, box.N, box.Ps, out)
        return out
    for k in moved:
        r = log["r"][k + 1]
        out[k] = g.k_p * g.alpha_r * fade[k + 1] * (box_potential(box, r, c[k + 1]) - box_potential(box, r, c[k]))
    return out


@njit(cache=True, inline="always")
def _box_potential_s(r, k, c, kc, half, mask, NC, Ps):
    """P̄_C at r[k] about the centre c[kc]: :func:`box_potential` (rfc.regions.cartesian_potential's sum of
    cartesian_axis) on a row, without arrays made or passed."""
    P = 0.0
    for j in range(3):
        if mask[j] != 0.0:
            on, pj, _ = cartesian_axis(r[k, j] - c[kc, j], half[j], NC, Ps[j])
            if on:
                P += pj
    return P


@njit(cache=True)
def _seek_energy_rows(moved, r, c, fade, kpar, half, mask, NC, Ps, out):
    """out[k] = (k_p α_r) fade_{k+1} (P̄_C(r_{k+1}; c_{k+1}) − P̄_C(r_{k+1}; c_k)) at the moved rows k: the loop of
    :func:`seek_energy`, the same products in the same order (bit for bit, tests/test_overhead_cache.py)."""
    for i in range(moved.shape[0]):
        k = moved[i]
        out[k] = kpar * fade[k + 1] * (_box_potential_s(r, k + 1, c, k + 1, half, mask, NC, Ps)
                                       - _box_potential_s(r, k + 1, c, k, half, mask, NC, Ps))


def parameter_energies(result, theta_k: np.ndarray, theta_z: np.ndarray) -> np.ndarray:
    """½ Δθᵀ L⁻¹ Δθ of the kinematic and depth terms for rows of estimates (n_log,)."""
    s = result.setup
    ctrl, truth = s.controller, s.truth
    out = np.zeros(len(theta_k))
    for L, th, est in ((ctrl.L_k, truth.theta_k, theta_k), (ctrl.L_z, truth.theta_z, theta_z)):
        if L.any():
            d = th[None, :] - est
            out += 0.5 * _quadratic_rows(d, np.linalg.inv(L))
    return out


def energy_balance(result, V: np.ndarray | None = None) -> dict:
    """The oracle of spec 8.3: residual ρ per logged step and its summary numbers.

    Returns ``rho`` (n_log − 1,), ``energy_residual`` = Σρ / Σ(Δt D),
    ``energy_residual_max_step`` = max |ρ_k| / mean(Δt D) (the largest single step in
    units of the mean dissipation per step), ``dissipated`` = Σ Δt D, and
    ``projection_energy`` = Σ ΔE_proj (≤ 0), ``euler_energy`` = Σ ΔE_Euler (≥ 0),
    ``dead_zone_energy`` = Σ ΔE_mod (either sign: what the frozen laws left uncancelled).
    Exact only with ``sim.log_every = 1``.
    """
    log = result.log
    if V is None:
        V, _ = lyapunov(result)
    n = len(V)
    if n < 2 or "dissipation" not in log:
        return {"rho": np.zeros(0), "energy_residual": None, "energy_residual_max_step": None,
                "dissipated": 0.0, "projection_energy": 0.0, "euler_energy": 0.0, "dead_zone_energy": 0.0,
                "seek_energy": 0.0, "uncovered_energy": 0.0, "uncovered_steps": 0}
    dt = np.diff(log["t"])
    D = log["dissipation"][:-1]
    if SUMMARY_BATCHED:
        dE, dEm, dEu = _parameter_terms(result, n)
    else:
        dE, dEm, dEu = _parameter_terms_numpy(result, n)
    dS = seek_energy(result)
    rho = np.diff(V) + dt * D - dE - dEm - dEu - dS
    unc = uncovered_steps(result)[:-1]
    cov = ~unc
    total = float(np.sum(dt[cov] * D[cov]))
    mean = total / max(int(cov.sum()), 1)
    rc = rho[cov]
    return {"rho": rho, "energy_residual": float(rc.sum() / total) if total > 0 else None,
            "energy_residual_max_step": float(np.abs(rc).max() / mean) if mean > 0 and rc.size else None,
            "dissipated": total, "projection_energy": float(dE.sum()), "euler_energy": float(dEu.sum()),
            "dead_zone_energy": float(dEm.sum()), "seek_energy": float(dS.sum()),
            "uncovered_energy": float(rho[unc].sum()), "uncovered_steps": int(unc.sum())}


#: the summary's compiled passes (issue #19, brief sweep19d): the energy balance's parameter terms (ΔE_proj, ΔE_mod,
#: ΔE_Euler, :func:`_parameter_terms`), V's parameter terms, the seek's energy, the potentials and region flags on
#: scalars (:func:`_potentials`, :func:`_region_flags`); False: the references of before (numpy, the Python loop,
#: the kernels on array slices), the same bits (tests/test_overhead_cache.py)
SUMMARY_BATCHED = True


def _law_inputs(result, key, L, th, width):
    """(L⁻¹, its diagonal flag, used, θ) of one law for :func:`_parameter_terms_kernel` (an unused law: zeros)."""
    if not L.any():
        return np.zeros((width, width)), False, False, np.zeros(width)
    Linv = np.ascontiguousarray(np.linalg.inv(L), dtype=float)
    return Linv, not np.any(Linv - np.diag(np.diagonal(Linv))), True, np.ascontiguousarray(th, dtype=float)


def _parameter_terms(result, n: int):
    """(ΔE_proj, ΔE_mod, ΔE_Euler) per logged step (n − 1 each) of :func:`energy_balance`, in one numba pass
    (:func:`_parameter_terms_kernel`): the same operations on the same numbers in the same order as
    :func:`_parameter_terms_numpy` (the differences, the projection's and dead zone's corrections, each row's
    quadratic form as :func:`_quadratic_rows_kernel` sums it), without its 30-odd temporary (n, n_θ) arrays and
    row selections: bit for bit (tests/test_overhead_cache.py)."""
    log = result.log
    ctrl, truth = result.setup.controller, result.setup.truth
    f64 = lambda key: np.ascontiguousarray(log[key], dtype=float)  # noqa: E731
    laws = []
    for key, L, th, mk in (("theta_d", ctrl.L_d, truth.theta_d, "mod_d"), ("theta_k", ctrl.L_k, truth.theta_k, "mod_k"),
                           ("theta_z", ctrl.L_z, truth.theta_z, "mod_z")):
        est = f64(key)
        Linv, diag, used, tv = _law_inputs(result, key, L, th, est.shape[1])
        mod = f64(mk) if mk in log else np.zeros((0, est.shape[1]))
        laws.append((est, mod, mk in log, Linv, diag, used, tv))
    (Td, Md, hd, Ad, gd, ud, td), (Tk, Mk, hk, Ak, gk, uk, tk), (Tz, Mz, hz, Az, gz, uz, tz) = laws
    dE, dEm, dEu = np.zeros(n - 1), np.zeros(n - 1), np.zeros(n - 1)
    buf = np.empty(max(Td.shape[1], Tk.shape[1], Tz.shape[1], 1))
    _parameter_terms_kernel(Td, Tk, Tz, f64("proj_k"), f64("proj_z"), Md, Mk, Mz, hd, hk, hz, Ad, Ak, Az, gd, gk, gz,
                            ud, uk, uz, td, tk, tz, buf, dE, dEm, dEu)
    return dE, dEm, dEu


@njit(cache=True, inline="always")  # inlined: a compiled call per row increfs and decrefs each array argument
def _quad_row(v, m, A, diagonal):
    """vᵀ A v of the first m entries of v, summed as :func:`_quadratic_rows_kernel` sums a row."""
    s = 0.0
    if diagonal:
        for a in range(m):
            s += A[a, a] * v[a] * v[a]
    else:
        for a in range(m):
            row = 0.0
            for b in range(m):
                row += A[a, b] * v[b]
            s += v[a] * row
    return s


@njit(cache=True, inline="always")
def _fill_error(th, est, k, sub, ks, use_sub, buf):
    """buf[:m] = th − (est[k] − sub[ks]) (or th − est[k] without ``sub``): the estimate's error at a row."""
    m = est.shape[1]
    for a in range(m):
        if use_sub:
            buf[a] = th[a] - (est[k, a] - sub[ks, a])
        else:
            buf[a] = th[a] - est[k, a]
    return m


@njit(cache=True)
def _law_terms(T, P, hp, M, hm, A, g, th, buf, dEm, dEu):
    """ΔE_mod and ΔE_Euler of one law, added into dEm and dEu at every row (as the numpy reference adds them)."""
    nr = dEu.shape[0]
    m = T.shape[1]
    for k in range(nr):
        if hm:
            nonzero = False
            for a in range(m):
                if M[k, a] != 0.0:
                    nonzero = True
                    break
            if nonzero:  # a = θ − (θ̂_{k+1} − c_k), b = a + m_k: ½ (aᵀ L⁻¹ a − bᵀ L⁻¹ b)
                for a in range(m):
                    buf[a] = th[a] - (T[k + 1, a] - (P[k, a] if hp else 0.0))
                qa = _quad_row(buf, m, A, g)
                for a in range(m):
                    buf[a] = buf[a] + M[k, a]
                qb = _quad_row(buf, m, A, g)
                dEm[k] = dEm[k] + 0.5 * (qa - qb)
        # δ = θ̂_{k+1} − θ̂_k − c_k (− m_k): ½ δᵀ L⁻¹ δ
        for a in range(m):
            v = (T[k + 1, a] - T[k, a]) - (P[k, a] if hp else 0.0)
            if hm:
                v = v - M[k, a]
            buf[a] = v
        dEu[k] = dEu[k] + 0.5 * _quad_row(buf, m, A, g)


@njit(cache=True)
def _projection_terms(Tk, Tz, Pk, Pz, Ak, Az, gk, gz, uk, uz, tk, tz, buf, dE):
    """ΔE_proj at the rows the projection moved: E(θ̂_{k+1}) − E(θ̂_{k+1} − c_k), E the kinematic and depth
    energies (:func:`parameter_energies`'s sum, kinematic first)."""
    nk, nz = Tk.shape[1], Tz.shape[1]
    for k in range(dE.shape[0]):
        moved = False
        for a in range(nk):
            if Pk[k, a] != 0.0:
                moved = True
                break
        if not moved:
            for a in range(nz):
                if Pz[k, a] != 0.0:
                    moved = True
                    break
        if not moved:
            continue
        e1 = 0.0
        e2 = 0.0
        if uk:
            _fill_error(tk, Tk, k + 1, Pk, k, False, buf)
            e1 = e1 + 0.5 * _quad_row(buf, nk, Ak, gk)
        if uz:
            _fill_error(tz, Tz, k + 1, Pz, k, False, buf)
            e1 = e1 + 0.5 * _quad_row(buf, nz, Az, gz)
        if uk:
            _fill_error(tk, Tk, k + 1, Pk, k, True, buf)
            e2 = e2 + 0.5 * _quad_row(buf, nk, Ak, gk)
        if uz:
            _fill_error(tz, Tz, k + 1, Pz, k, True, buf)
            e2 = e2 + 0.5 * _quad_row(buf, nz, Az, gz)
        dE[k] = e1 - e2


def _parameter_terms_kernel(Td, Tk, Tz, Pk, Pz, Md, Mk, Mz, hd, hk, hz, Ad, Ak, Az, gd, gk, gz, ud, uk, uz,
                            td, tk, tz, buf, dE, dEm, dEu):
    """The compiled passes of :func:`_parameter_terms`: ΔE_proj, then ΔE_mod and ΔE_Euler law by law (d, k, z)."""
    _projection_terms(Tk, Tz, Pk, Pz, Ak, Az, gk, gz, uk, uz, tk, tz, buf, dE)
    for T, P, hp, M, hm, A, g, u, th in ((Td, Pk, False, Md, hd, Ad, gd, ud, td), (Tk, Pk, True, Mk, hk, Ak, gk, uk, tk),
                                         (Tz, Pz, True, Mz, hz, Az, gz, uz, tz)):
        if u:
            _law_terms(T, P, hp, M, hm, A, g, th, buf, dEm, dEu)


def _parameter_terms_numpy(result, n: int):
    """(ΔE_proj, ΔE_mod, ΔE_Euler) per logged step of :func:`energy_balance`: the numpy reference."""
    log = result.log
    # the projection at step k moved θ̂_{k+1} by c_k: ΔE = E(θ̂_{k+1}) − E(θ̂_{k+1} − c_k)
    thk1, thz1 = log["theta_k"][1:], log["theta_z"][1:]
    ck, cz = log["proj_k"][:-1], log["proj_z"][:-1]
    moved = np.flatnonzero(np.any(ck != 0, axis=1) | np.any(cz != 0, axis=1))
    dE = np.zeros(n - 1)
    if moved.size:
        dE[moved] = parameter_energies(result, thk1[moved], thz1[moved]) - \
            parameter_energies(result, thk1[moved] - ck[moved], thz1[moved] - cz[moved])
    ctrl = result.setup.controller
    truth = result.setup.truth
    dEu = np.zeros(n - 1)
    dEm = np.zeros(n - 1)
    for key, L, pk, mk, th in (("theta_d", ctrl.L_d, None, "mod_d", truth.theta_d),
                               ("theta_k", ctrl.L_k, "proj_k", "mod_k", truth.theta_k),
                               ("theta_z", ctrl.L_z, "proj_z", "mod_z", truth.theta_z)):
        if not L.any():
            continue
        Linv = np.linalg.inv(L)
        d = np.diff(log[key], axis=0) - (log[pk][:-1] if pk else 0.0)
        if mk in log:
            # the dead zone at step k changed θ̂ by m_k before the projection:
            # ΔE_mod = E(θ̂_{k+1} − c_k) − E(θ̂_{k+1} − c_k − m_k)
            m = log[mk][:-1]
            rows = np.flatnonzero(np.any(m != 0, axis=1))
            if rows.size:
                a = th[None, :] - (log[key][1:][rows] - (log[pk][:-1][rows] if pk else 0.0))
                b = a + m[rows]
                dEm[rows] += 0.5 * (_quadratic_rows(a, Linv) - _quadratic_rows(b, Linv))
            d = d - m
        dEu += 0.5 * _quadratic_rows(d, Linv)
    return dE, dEm, dEu


def image_step_residual(result, percentile: float = 90.0, eb: dict | None = None) -> float | None:
    """The ``percentile`` of |ρ_k| / (Δt D_k) over the covered steps where the image term acts (``mode`` bit 2):
    the oracle step by step where the image law is at work. A wrong law of the image terms (for m points: a wrong
    stacking of Ĵ, a feature dropped from Δε_x) leaves a residual of the order of the dissipation at most such steps,
    where the run's total ``energy_residual`` may be dominated by the reaching phase (issue #18's mutation tests).
    None when no step qualifies."""
    log = result.log
    if eb is None:
        eb = energy_balance(result)
    rho = eb["rho"]
    if not rho.size:
        return None
    vis = (np.asarray(log["mode"][:-1]).astype(int) & 2) > 0
    dtD = np.diff(log["t"]) * log["dissipation"][:-1]
    ok = vis & ~uncovered_steps(result)[:-1] & (dtD > 0)
    if not ok.any():
        return None
    return float(np.percentile(np.abs(rho[ok]) / dtD[ok], percentile))


def uncovered_steps(result) -> np.ndarray:
    """Per logged step: True where the proof does not cover the controller's step (spec 9.1): it had no
    measurement and either acted on its prediction x̂ (``prediction_s`` > 0) or the true tip was on the
    sensor (a lost frame, latency, an occluder: the image potential moves at the true x uncancelled)."""
    log = result.log
    n = len(log["t"])
    seen = log["seen"] > 0 if n else np.zeros(0, bool)
    if not n or "prediction_s" not in log:
        return np.zeros(n, bool)
    x = log["x"]
    u0, u1, v0, v1 = result.setup.camera.sensor
    per = uncovered_markers(result) if x.shape[1] > 2 else None
    if per is not None:  # m markers: a step is uncovered when a marker not measured is on the sensor
        return per.any(axis=1) | (log["prediction_s"] > 0)
    on_sensor = (x[:, 0] >= u0) & (x[:, 0] <= u1) & (x[:, 1] >= v0) & (x[:, 1] <= v1) & (log["Z"] > 0)
    return ~seen & ((log["prediction_s"] > 0) | on_sensor)


def uncovered_markers(result) -> np.ndarray | None:
    """m > 1 markers: (n_log, m), True where marker a was not measured (``seen_used``) while its true image was on
    the sensor (with a positive depth): the markers that make a step uncovered in :func:`uncovered_steps` (which
    adds the steps on a prediction). The sensor's rectangle, not the external region: a conservative superset, since
    P_E and P_T are flat outside the external region. None for one point. Reads the stacked columns (``x_markers``,
    ``Z_markers`` after :func:`rfc.markers.tip_view`, else ``x``, ``Z``)."""
    log = result.log
    x = log.get("x_markers", log["x"]) if hasattr(log, "get") else log["x"]
    if "seen_used" not in log or x.ndim != 2 or x.shape[1] <= 2 or not len(x):
        return None
    Z = log["Z_markers"] if "Z_markers" in log else log["Z"]
    u0, u1, v0, v1 = result.setup.camera.sensor
    used = log["seen_used"] > 0
    m = x.shape[1] // 2
    out = np.zeros((len(x), m), bool)
    for a in range(m):
        xa = x[:, 2 * a:2 * a + 2]
        on = (xa[:, 0] >= u0) & (xa[:, 0] <= u1) & (xa[:, 1] >= v0) & (xa[:, 1] <= v1) & (Z[:, a] > 0)
        out[:, a] = ~used[:, a] & on
    return out


def _quadratic_rows(d: np.ndarray, A: np.ndarray) -> np.ndarray:
    """dᵢᵀ A dᵢ for each row dᵢ of ``d``, in one compiled loop (:func:`_quadratic_rows_kernel`; a
    diagonal A, as the scaled form's L⁻¹ is, costs one product per entry). The matmul-then-row-dots
    of before (:func:`_quadratic_rows_numpy`, the reference: tests/test_monitor_native.py) took
    20 ms for one law over a 60 s run at load 5, seven times per summary; the three-operand einsum
    "ij,jk,ik->i" before it looped in C without BLAS and took 0.08 s."""
    d = np.ascontiguousarray(d, dtype=float)
    A = np.ascontiguousarray(A, dtype=float)
    out = np.empty(len(d))
    if len(d):
        diagonal = not np.any(A - np.diag(np.diagonal(A)))
        _quadratic_rows_kernel(d, A, diagonal, out)
    return out


def _quadratic_rows_numpy(d: np.ndarray, A: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", d @ A, d)


@njit(cache=True)
def _quadratic_rows_kernel(d, A, diagonal, out):
    n = d.shape[1]
    for i in range(d.shape[0]):
        s = 0.0
        if diagonal:
            for a in range(n):
                s += A[a, a] * d[i, a] * d[i, a]
        else:
            for a in range(n):
                row = 0.0
                for b in range(n):
                    row += A[a, b] * d[i, b]
                s += d[i, a] * row
        out[i] = s


def desired_positions(trajectory, n: int = 90) -> np.ndarray:
    """Every x_d the trajectory can ask for: x_c + w x_v(t), w ∈ [0, 1], over its whole span (one period, or
    its duration: a finite trajectory holds its end point after it)."""
    span = getattr(trajectory, "span", None) or trajectory.period
    periodic = getattr(trajectory, "periodic", True)
    t = np.linspace(0.0, span, n, endpoint=not periodic)
    return np.vstack([trajectory.sample(t, w) for w in np.linspace(0.0, 1.0, 6)])


def static_region_preconditions(reg, trajectory, n: int = 90) -> tuple[bool, bool]:
    """(P0, P1) over every x_d = x_c + w x_v(t) the trajectory can ask for (w ∈ [0, 1], one period).

    The same for every run of a sweep that keeps the regions and the trajectory: kept per process
    (rfc.cache) under a key of everything it reads, the regions' six numbers and, for a compiled
    trajectory (rfc.trajectory.CompiledTrajectory), its table, centre, span, period and periodicity."""
    from . import cache
    from .trajectory import CompiledTrajectory

    compute = lambda: _static_region_preconditions(reg, trajectory, n)  # noqa: E731
    if type(trajectory) is not CompiledTrajectory:
        return compute()
    key = (np.asarray(reg.x_E, float), np.asarray(reg.a, float), float(reg.n_E), float(reg.kappa),
           np.asarray(reg.xb_plus, float), np.asarray(reg.xb_minus, float), np.asarray(trajectory.table),
           tuple(map(float, trajectory.centre)), getattr(trajectory, "span", None), trajectory.period,
           bool(getattr(trajectory, "periodic", True)), int(n))
    return cache.memo("static_region_preconditions", key, compute, copy=None)


def _static_region_preconditions(reg, trajectory, n: int = 90) -> tuple[bool, bool]:
    xds = desired_positions(trajectory, n).reshape(-1, 2)  # m feature points: every marker's x_d (issue #18)
    # P0: f_E (10) < 0 on every task boundary (13); vectorised over x_d and the boundary points
    tb = task_boundary_points(xds, reg.xb_plus, reg.xb_minus, 64)  # (k, 64, 2)
    fE = np.sum(((tb - reg.x_E) / reg.a) ** reg.n_E, axis=-1) - 1.0
    p0 = bool(np.all(fE < 0.0))
    # P1: f_T (13) <= 0 on the reference region's boundary (11), with the four-part boundary
    ref = superellipse_points(reg.x_E, reg.kappa * reg.a, reg.n_E, 128)[None]  # (1, 128, 2)
    xd = xds[:, None, :]
    xb = np.where(ref >= xd, reg.xb_plus, reg.xb_minus)
    fT = np.sum((ref - xd) ** 2 / (xb - xd) ** 2, axis=-1) - 1.0
    p1 = bool(np.all(fT <= 0.0))
    return p0, p1


def geometric_preconditions(setup) -> dict[str, bool]:
    """P0, P1 (region geometry over the whole trajectory) and P5 (parameters)."""
    reg = setup.regions
    p0, p1 = static_region_preconditions(reg, setup.trajectory)
    c = setup.controller
    g = c.gains
    gains_ok = g.k_p > 0 and g.alpha_x > 0 and g.alpha_r > 0 and reg.k_xE > 0 and reg.k_T > 0
    spd = all(np.linalg.eigvalsh(M).min() > 0 for M in (c.K_s, c.L_d, c.L_k, c.L_z))
    p5 = bool(reg.N % 2 == 0 and reg.N >= 4 and reg.n_E % 2 == 0 and 0 < reg.kappa < 1 and gains_ok and spd)
    return {"P0": bool(p0), "P1": bool(p1), "P5": p5}


@njit(cache=True)
def _region_flags(x, seen, r, rc, xE, a, a_ref, nE, half, mask, in_ref, in_box, in_ext):
    """The flags of :func:`region_flags` row by row, f_Er and f_E by their axes' terms on scalars
    (:func:`rfc.regions._superellipse_axis`, the terms :func:`rfc.regions.superellipse` adds to −1 in the same
    order): the same values without two compiled calls a row on array arguments (a row's slice and four arrays,
    each increfed and decrefed) — a third of the time, the same flags (tests/test_overhead_cache.py against
    :func:`_region_flags_arrays`)."""
    fixed = rc.shape[0] == 1
    for i in range(x.shape[0]):
        if seen[i]:
            x0, x1 = x[i, 0], x[i, 1]
            t0, _ = _superellipse_axis(x0, xE[0], a_ref[0], nE)
            t1, _ = _superellipse_axis(x1, xE[1], a_ref[1], nE)
            f = -1.0
            f += t0
            f += t1
            in_ref[i] = f <= 0.0
            t0, _ = _superellipse_axis(x0, xE[0], a[0], nE)
            t1, _ = _superellipse_axis(x1, xE[1], a[1], nE)
            f = -1.0
            f += t0
            f += t1
            in_ext[i] = f < 0.0
        else:
            in_ref[i] = False
            in_ext[i] = False
        ci = 0 if fixed else i
        inside = True
        for j in range(3):
            if mask[j] > 0 and not abs(r[i, j] - rc[ci, j]) < half[j]:
                inside = False
        in_box[i] = inside


@njit(cache=True)
def _region_flags_arrays(x, seen, r, rc, xE, a, a_ref, nE, half, mask, in_ref, in_box, in_ext):
    """:func:`_region_flags` as it was, by :func:`rfc.regions.superellipse` on the row's slice (the reference)."""
    g = np.empty(2)
    fixed = rc.shape[0] == 1
    for i in range(x.shape[0]):
        if seen[i]:
            in_ref[i] = superellipse(x[i], xE, a_ref, nE, g) <= 0.0
            in_ext[i] = superellipse(x[i], xE, a, nE, g) < 0.0
        else:
            in_ref[i] = False
            in_ext[i] = False
        c = rc[0] if fixed else rc[i]
        inside = True
        for j in range(3):
            if mask[j] > 0 and not abs(r[i, j] - c[j]) < half[j]:
                inside = False
        in_box[i] = inside


def region_flags(result) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per logged step: (tip seen inside the reference region f_Er ≤ 0, flange inside its box,
    tip seen inside the external region f_E < 0): the tests of P2 and P3, in one compiled loop.

    Kept on ``result`` for the summary's second caller (:func:`preconditions`, then
    rfc.results.precondition_false_s), under the identity of the logged arrays it reads: a log
    replaced or given new signal arrays is computed again."""
    s = result.setup
    log = result.log
    n = len(log["t"])
    key = (log["x"], log["r"], log["seen"], log.get("box_centre"), s.regions, s.box)  # held, compared by identity
    derived = getattr(result, "derived", None)
    kept = derived.get("region_flags") if isinstance(derived, dict) else None
    if kept is not None and len(kept[1][0]) == n and all(a is b for a, b in zip(kept[0], key)):
        return tuple(f.copy() for f in kept[1])
    flags = _region_flags_of(result, n)
    if isinstance(derived, dict):  # a result type without it: not kept
        derived["region_flags"] = (key, tuple(f.copy() for f in flags))
    return flags


def _region_flags_of(result, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = result.setup
    log = result.log
    reg, box = s.regions, s.box
    flags = np.zeros((3, n), dtype=np.bool_)
    if n:
        (_region_flags if SUMMARY_BATCHED else _region_flags_arrays)(
                      np.ascontiguousarray(log["x"], dtype=float), log["seen"] > 0,
                      np.ascontiguousarray(log["r"], dtype=float), box_centres(result), reg.x_E, reg.a,
                      reg.kappa * reg.a, reg.n_E, box.half, box.mask, flags[0], flags[1], flags[2])
    return flags[0], flags[1], flags[2]


def preconditions(result) -> dict[str, bool]:
    """P0–P5 of spec section 6: P0, P1, P5 from the geometry, P2–P4 along the run."""
    s = result.setup
    log = result.log
    out = geometric_preconditions(s)
    seen = log["seen"] > 0
    in_ref, in_box, in_ext = region_flags(result)
    out["P2"] = bool(np.all(in_box[in_ref]))
    out["P3"] = bool(np.all(in_ext[in_box]))
    z_ok = np.all(log["Z_hat"][seen] > 0)
    j_ok = np.all(log["cond_J"][seen] > s.cfg["sim"]["jacobian_tol"])
    out["P4"] = bool(z_ok and j_ok) and not result.error
    return {k: out[k] for k in ("P0", "P1", "P2", "P3", "P4", "P5")}
