"""The law's compiled kernels, eq. (22)–(31), and the named layouts of their arrays.

:class:`rfc.controller.RegionalController` packs its parameters, state and sizes into three
flat arrays the kernels share: ``P`` (float: the scalars of :data:`PAR`, then the matrices
of :data:`PMAT`), ``S`` (float: the controller's whole state, :data:`STATE`; its "pre" and
"post" records are what the simulation logs) and ``I`` (int: the sizes of :data:`DIMS`,
then the offsets of the STATE, PMAT and IDX fields, then the index vectors of :data:`IDX`).
``S``'s entry ``diag`` is the diagnostics vector, :data:`DIAG`.

Each record is one table (:class:`rfc.layout.Layout`: name, size, logged, unit, meaning);
the kernels read fields by name through compile-time accessors: ``par(P, "k_p")``,
``parv(P, "x_E")`` (a fixed-size view), ``seg(S, I, "theta_d")`` (a sized segment of S),
``S[soff(I, "clock")]`` (a scalar of S), ``mat(P, I, "L_k")``, ``ivec(I, "idx_k")``,
``dim(I, "n")``, ``dget(diag, "Z_hat")``, ``dput(diag, "w", w)``, ``dview(diag, "x_d")``.
The tables stay in this file, the kernels' own: numba's cache keys on it (docs/quirks.md).
The module docstring of :mod:`rfc.controller` states the law.
"""

from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.core import cgutils
from numba.core.ir_utils import alias_func_extensions
from numba.extending import intrinsic, overload
from numba.np.arrayobj import make_array, populate_array

from .adaptation import (_jacobian_basis_w, _project_depth, _project_jacobian_w, _rate_factor_s, _step_conditioning_w,
                         alpha_beta_update)
from .layout import Layout, fixed_accessors, follow_sources, index_accessor, slot_accessor, slot_offset_accessor
from .regions import cartesian_axis, external_potential_s, smoothstep5, task_potential_s, task_ratio_s, weight_s
from .regressors import depth_features, gram2, jacobian_estimate, kinematic_regressor, tip_velocity_basis
from .trajectory import table_eval as _table_eval


def _inlined(kernel):
    """``kernel`` (another file's ``@njit`` function) inlined where the law's kernels call it (numba's
    ``inline="always"``, on the same Python source): numba increfs and decrefs each array argument of a
    compiled call, an atomic operation each way, and those were most of the law's cost
    (docs/performance.md, "The law's kernels"). Same operations in the same order."""
    return njit(inline="always")(kernel.py_func)


@intrinsic
def block(typingctx, a, lo, shape):
    """``a[lo:lo + prod(shape)].reshape(shape)`` for a C-contiguous 1-D array ``a``, as a C-contiguous *borrowed*
    view: the same buffer, without a reference to it (no meminfo: numba's incref and decref of the view, an
    atomic operation each, become a test for NULL), and without numba's reshape, which calls the C helper
    ``numba_attempt_nocopy_reshape`` at each reshape (18 in the law's step; docs/performance.md, "The law's
    step without its overheads"). Valid while ``a`` lives: inside a kernel on the kernel's own arguments (P, I,
    S, W), never returned from a kernel nor stored. The caller guarantees the block lies inside ``a`` (no
    check, as numba's indexing). ``shape``: an int or a tuple of ints."""
    if not (isinstance(a, types.Array) and a.ndim == 1 and a.layout == "C" and isinstance(lo, types.Integer)):
        return None
    if isinstance(shape, types.Integer):
        kinds = (shape,)
    elif isinstance(shape, types.BaseTuple) and len(shape) > 0 and all(isinstance(t, types.Integer) for t in shape):
        kinds = tuple(shape)
    else:
        return None
    nd = len(kinds)
    retty = a.copy(ndim=nd, layout="C")

    def codegen(context, builder, sig, args):
        ary = make_array(sig.args[0])(context, builder, value=args[0])
        start = context.cast(builder, args[1], sig.args[1], types.intp)
        if nd == 1 and isinstance(sig.args[2], types.Integer):
            dims = [context.cast(builder, args[2], sig.args[2], types.intp)]
        else:
            dims = [context.cast(builder, builder.extract_value(args[2], i), kinds[i], types.intp) for i in range(nd)]
        strides = []
        acc = ary.itemsize
        for d in reversed(dims):
            strides.insert(0, acc)
            acc = builder.mul(acc, d)
        out = make_array(retty)(context, builder)
        # borrowed: no meminfo (numba's incref/decref of it do nothing but test for NULL), no parent
        populate_array(out, data=cgutils.gep_inbounds(builder, ary.data, start), shape=dims, strides=strides,
                       itemsize=ary.itemsize, meminfo=None, parent=None)
        return out._getvalue()

    return retty(a, lo, shape), codegen


@intrinsic
def borrow(typingctx, a):
    """``a`` itself as a *borrowed* array (no meminfo, as :func:`block`'s views): numba increfs and decrefs each
    array a compiled call receives, an atomic operation each way; rfc.compiled's loop kernel passes 17 arrays a
    step to the law's and the camera's kernels, and passes them borrowed (docs/performance.md, "The borrowed
    ring found"). Valid while ``a`` lives: on a kernel's own arguments, never returned nor stored."""
    if not isinstance(a, types.Array):
        return None

    def codegen(context, builder, sig, args):
        ary = make_array(sig.args[0])(context, builder, value=args[0])
        out = make_array(sig.return_type)(context, builder)
        populate_array(out, data=ary.data, shape=ary.shape, strides=ary.strides, itemsize=ary.itemsize,
                       meminfo=None, parent=None)
        return out._getvalue()

    return a(a), codegen


def _block_aliases(lhs, args, alias_map, arg_aliases):
    """numba's alias analysis of :func:`block`: its result aliases its array ``a`` (as ``a[lo:hi]`` does).
    Without it, numba's dead-code elimination (run after it inlines an ``inline="always"`` overload, such as
    the layouts' accessors) takes ``block(S, ...)`` for a fresh array and drops a write ``v[i] = x`` with a
    run-time index through it when ``v`` is not used after the write, even though ``S`` is read later: the
    latency ring's write in :func:`control_step_pre` was lost that way when S's views were borrowed
    (docs/quirks.md). The same bookkeeping as numba's own ``ir_utils._add_alias``."""
    rhs = args[0].name
    if rhs in arg_aliases:
        arg_aliases.add(lhs)
    else:
        alias_map.setdefault(rhs, set()).add(lhs)
        alias_map.setdefault(lhs, set()).add(rhs)


alias_func_extensions[("block", __name__)] = _block_aliases
alias_func_extensions[("borrow", __name__)] = _block_aliases  # its result is its argument's buffer too

depth_features_i, gram2_i, jacobian_estimate_i, kinematic_regressor_i, tip_velocity_basis_i, table_eval = (
    _inlined(k)
    for k in (depth_features, gram2, jacobian_estimate, kinematic_regressor, tip_velocity_basis, _table_eval))

#: P's scalars (the step kernels' parameters), at fixed offsets from 0
PAR = Layout("P", [
    ("k_p", 1, False, "1", "k_p of (28)"),
    ("alpha_x", 1, False, "1", "α_x, the weight of the image term"),
    ("alpha_r", 1, False, "1", "α_r, the weight of the Cartesian term"),
    ("k_xE", 1, False, "1", "k_xE of the external region's potential"),
    ("k_T", 1, False, "1", "k_T of the task region's potential"),
    ("kappa", 1, False, "1", "κ of the weight w"),
    ("delta", 1, False, "1", "δ of the weight w and the clock's rate"),
    ("x_E", 2, False, "image", "centre x_E of the external region"),
    ("a", 2, False, "image", "half-axes a of the external region"),
    ("xb_plus", 2, False, "image", "upper bounds of the task region about x_d"),
    ("xb_minus", 2, False, "image", "lower bounds of the task region about x_d"),
    ("box_centre", 3, False, "m", "centre r_c of the Cartesian box (19); the seek moves it"),
    ("box_half", 3, False, "m", "half-sizes of the Cartesian box"),
    ("box_mask", 3, False, "1", "which axes the box bounds (1) or not (0)"),
    ("x_c", 2, False, "image", "centre x_c of the desired trajectory"),
    ("jacobian_tol", 1, False, "1", "smallest σ_min²/σ_max² of Ĵ (P4)"),
    ("b_margin_tol", 1, False, "1", "smallest |det B| of the paper's law"),
    ("reference", 1, False, "-", "0: the trajectory clock, 1: the paper's law"),
    ("box_Ps", 3, False, "1", "P_s of the bounded Cartesian potential (0: the paper's)"),
    ("traj_offset", 1, False, "-", "offset in P of the trajectory's table (rfc.trajectory.table_eval; trajectory_input reads P only)"),
    ("T_w", 1, False, "s", "the clock's ramp time T_w"),
    ("T_c", 1, False, "s", "T_c (fade_s) of the Cartesian fade; 0: no fade"),
    ("dt", 1, False, "s", "control period"),
    ("qr_dd_filter_s", 1, False, "s", "time constant of the filtered q̂¨_r"),
    ("filtered", 1, False, "-", "1: the filtered q̂¨_r (the kernel), 0: exact (Python, around the kernel)"),
    ("proj_on", 1, False, "-", "1: the projection of rfc.adaptation is on"),
    ("proj_k_on", 1, False, "-", "1: project θ̂_k"),
    ("proj_z_on", 1, False, "-", "1: project θ̂_z"),
    ("proj_eps", 1, False, "1", "the projection's margin ε"),
    ("proj_ceiling", 1, False, "1", "the projection's ceiling E on λ_max(sym(Ĵ Ĵ₀⁺)) (0: none)"),
    ("proj_floor", 1, False, "m", "the depth floor Z_min"),
    ("proj_iterations", 1, False, "-", "iterations of the Jacobian projection"),
    ("dz_threshold", 1, False, "image", "the dead zone's threshold c σ_n (0: none)"),
    ("dz_all", 1, False, "-", "1 if the dead zone gates (29)–(31), 0 if (29) only"),
    ("obs_predict", 1, False, "-", "x̂ between frames: 1 predict, 0 hold"),
    ("obs_gain", 1, False, "1", "the observer gain K"),
    ("hold_s", 1, False, "s", "t_h of spec 9.1"),
    ("latency_steps", 1, False, "-", "declared latency in steps, d/dt (spec 9.2)"),
    ("torque_limit_factor", 1, False, "1", "torque-limit factor (0: off)"),
    ("reentry_s", 1, False, "s", "the re-entry ramp time of the vision weight"),
    ("latency_velocity_weight", 1, False, "1", "β of the latency prediction"),
    ("rate_limit", 1, False, "1/s", "adaptation.rate_limit: the bound r̄ on θ̂_k's relative rate (rfc.adaptation._rate_factor; 0: none)"),
    ("rate_conditioning", 1, False, "1", "adaptation.rate_conditioning: 1 scales r̄ by σ_min/σ_max of Ĵ (bounds Ĵ⁺'s relative rate), 0 not"),
    ("image_scale", 1, False, "1", "the nominal camera's image scale (1 for the PSD): the rate bound's floor of π₃'s entries (rfc.adaptation._rate_factor)"),
    ("obs_beta", 1, False, "1", "β of the α–β observer (controller.observer_velocity_gain; 0: the position-only observer)"),
    ("obs_spread_steps", 1, False, "-", "the control steps over which a frame's correction of x̂ is spread (1: at once; observe)"),
])
#: P's matrices and vectors, after the scalars (offsets in I)
PMAT = Layout("P matrices", [
    ("L_k", "nk*nk", False, "1", "L_k of (30)"),
    ("L_z", "nz*nz", False, "1", "L_z of (31)"),
    ("L_d", "nd*nd", False, "1", "L_d of (29)"),
    ("K_s", "n*n", False, "1", "K_s of (28)"),
    ("thk0_full", 36, False, "1", "θ̂_k(0) embedded in the 36 entries the kernels read"),
    ("proj_L_k", "nk*nk", False, "1", "the projection's metric of θ̂_k"),
    ("proj_L_z", "nz*nz", False, "1", "the projection's metric of θ̂_z"),
    ("proj_theta_k0", "nk", False, "1", "the projection's θ̂_k(0)"),
    ("proj_theta_z0", "nz", False, "1", "the projection's θ̂_z(0)"),
    ("effort", "n", False, "N m", "the known arm's effort limits"),
    ("rate_s", "nk", False, "1", "the rate bound's magnitudes s_i of θ̂_k (rfc.adaptation.rate_magnitudes of θ̂_k(0), computed once)"),
    ("traj", "n_traj", False, "image", "the trajectory's compiled table (rfc.trajectory: a header, then quintic Hermite segments)"),
])
#: the diagnostics vector (S's ``diag``), fixed offsets
DIAG = Layout("diag", [
    ("w", 1, True, "1", "weight w of (23)"),
    ("x_d", 2, True, "image", "desired image position x_c + w x_v (image units)"),
    ("Z_hat", 1, True, "m", "estimated depth, NaN when not seen (m)"),
    ("mode", 1, True, "-", "bit 1: Cartesian term acts, bit 2: image term acts"),
    ("cond_J", 1, True, "1", "sigma_min^2/sigma_max^2 of J_hat, NaN when not seen"),
    ("dex", 2, False, "image", "the image region error Δε_x"),
    ("der", 3, False, "m", "the Cartesian region error Δε_r"),
    ("xhat_dot", 2, False, "image/s", "x̂˙ of (22), NaN when no image was used"),
    ("det_B", 1, True, "1", "det B = 1 - c^T S x_v of the paper's law (1 for the clock and when not seen)"),
    ("g", 1, False, "1", "the clock rate g(x)"),
    ("P_C", 1, False, "1", "the Cartesian potential P_C(r)"),
    ("u2", 1, False, "1", "‖u‖², u = α_x Ĵᵀ Ẑ⁻¹ Δε_x + ᾱ_r J_rᵀ Δε_r"),
    ("lambda_min", 1, False, "1", "λ_min(sym(Ĵ Ĵ₀⁺)), the projection's margin (NaN when the θ̂_k projection "
                                  "does not read it: off, or with a ceiling E > 0)"),
    ("P_O", 1, False, "1", "the image potential P_T + P_E at x̂"),
])
#: the controller's state S: the "pre" record (logged before a step), the "post" record (after it),
#: then the kernels' own state and work (logged False)
STATE = Layout("S", [
    ("theta_d", "nd", "pre", "1", "dynamic parameter estimate (base coordinates)"),
    ("theta_k", "nk", "pre", "1", "kinematic parameter estimate (base coordinates)"),
    ("theta_z", "nz", "pre", "1", "depth parameter estimate (base coordinates)"),
    ("clock", 1, "pre", "s", "the trajectory clock theta (s of clock time)"),
    ("diag", DIAG.end, "post", "-", "the diagnostics of the step (DIAG)"),
    ("r", 3, "post", "m", "flange position (m)"),
    ("clock_rate", 1, "post", "1", "d theta/dt used at the step"),
    ("fade", 1, "post", "1", "fade factor 1 - sigma(theta/T_c) of the Cartesian term (1 without a fade)"),
    ("dissipation", 1, "post", "1/s", "D of (37) with the fade term: the predicted -dV/dt (W-like units of V per s)"),
    ("proj_k", "nk", "post", "1", "the projection's correction of theta_k at the step (base coordinates)"),
    ("proj_z", "nz", "post", "1", "the projection's correction of theta_z at the step (base coordinates)"),
    ("s_hat", "n", "post", "rad/s", "sliding vector s_hat = qd - qr_d (rad/s)"),
    ("qr_d", "n", "post", "rad/s", "reference velocity (rad/s)"),
    ("tau_cmd", "n", "post", "N m", "commanded joint torques before saturation (N m)"),
    ("adapt_factor", 1, "post", "1", "dead-zone factor zeta of the update laws at the step (1: full rate, 0: frozen)"),
    ("mod_d", "nd", "post", "1", "the dead zone's correction of theta_d at the step (base coordinates)"),
    ("mod_k", "nk", "post", "1", "the dead zone's correction of theta_k at the step (base coordinates)"),
    ("mod_z", "nz", "post", "1", "the dead zone's correction of theta_z at the step (base coordinates)"),
    ("x_hat", 2, "post", "image", "the image position the controller used (camera frame, predicted between "
                                  "frames), NaN when not seen"),
    ("box_centre", 3, "post", "m", "centre r_c of the Cartesian box used at the step (m; moves only during the seek)"),
    ("confidence", 1, "post", "s", "vision confidence c after the step (s, spec 9.1): the fade and the ramp of x_d "
                                   "read it"),
    ("vision", 1, "post", "1", "weight v of the image terms at the step (spec 9.1): 1 seen steadily, < 1 fading "
                               "after a loss"),
    ("prediction_s", 1, "post", "s", "time the controller has acted on its predicted x_hat without a measurement "
                                     "(s; spec 9.1)"),
    ("thk_full", 36, False, "1", "θ̂_k embedded in the 36 entries the kernels read"),
    ("thz_full", 13, False, "1", "θ̂_z embedded in the 13 entries the kernels read"),
    ("qr_dd", "n", False, "rad/s²", "q̂¨_r of the step"),
    ("qr_d_prev", "n", False, "rad/s", "q̂˙_r of the previous step (the filtered q̂¨_r)"),
    ("tau_a", "n", False, "N m", "τ_a = −Bᵀ k_p u"),
    ("dthk", "nk", False, "1/s", "θ̂˙_k of the step"),
    ("dthz", "nz", False, "1/s", "θ̂˙_z of the step"),
    ("xv", 4, False, "image", "the trajectory input of control_core"),
    ("rot", 9, False, "1", "R_F of the step, row-major"),
    ("va", "n", False, "rad/s", "the first regressor velocity (q̇ + q̂˙_r)/(2√2)"),
    ("vb", "n", False, "rad/s", "the second regressor velocity (q̇ − q̂˙_r)/2"),
    ("dfade", 1, False, "1/s", "d/dc of the fade factor"),
    ("proj_steps", 1, False, "-", "steps at which the projection moved θ̂"),
    ("have_prev", 1, False, "-", "1 once the filtered q̂¨_r has a previous q̂˙_r"),
    ("det_prev", 1, False, "1", "det B of the previous step"),
    ("have_det", 1, False, "-", "1 once det_prev holds a value"),
    ("have_obs", 1, False, "-", "1 while x̂ holds an observation"),
    ("conf_rate", 1, False, "1", "ċ of the step"),
    ("vis_u", 1, False, "1", "the vision weight's ramp variable u (v = σ(u))"),
    ("vis_dot", 1, False, "1/s", "v̇ of the step"),
    ("vis_act", 1, False, "-", "1 while the image terms act"),
    ("ring", "2*max(1, lat)", False, "image", "the latency ring of dt x̂˙ over the last d/dt steps"),
    ("ring_i", 1, False, "-", "the ring's next entry"),
    ("x_corr", 2, False, "image", "the latency correction of the last fresh frame"),
    ("b_hat", 2, False, "image/s", "the α–β observer's b̂, the prediction's velocity error"),
    ("t_frame", 1, False, "s", "time since the last fresh frame"),
    ("x_inc", 2, False, "image", "the frame's correction of x̂ spread over a frame period: the per-step increment"),
    ("x_left", 1, False, "-", "steps left of the spread correction"),
    ("qd", "n", False, "rad/s", "this step's q̇"),
    ("J6", "6*n", False, "-", "this step's flange Jacobian (LOCAL_WORLD_ALIGNED)"),
    ("meas", 4, False, "image", "this step's [x̂, ẋ]"),
    ("work", "max(38 + 12*n + 3*nk, n*nd + nd + max(nk, 13 + 2*nz) + 2*n*nk + 7*nk + 7*n + 48)", False, "-",
     "work array of the kernels (control_core's; control_step_post's Y_d, then integrate_estimates' with the "
     "projection's)"),
])
#: the sizes at the head of I
DIMS = Layout("I sizes", [
    ("n", 1, False, "-", "joints (nv)"),
    ("nd", 1, False, "-", "dynamic base parameters"),
    ("nk", 1, False, "-", "kinematic base parameters"),
    ("nz", 1, False, "-", "depth base parameters"),
    ("n_reg", 1, False, "-", "N of the region functions"),
    ("n_E", 1, False, "-", "n_E of the external region"),
])
#: the index vectors at the tail of I
IDX = Layout("I index vectors", [
    ("idx_k", "nk", False, "-", "the kinematic base columns"),
    ("idx_z", "nz", False, "-", "the depth base columns"),
    ("idx_d", "nd", False, "-", "the dynamic base columns"),
])
#: where each table's offsets sit in I: the sizes, then STATE's, PMAT's, IDX's (each len + 1 entries)
I_STATE = DIMS.end
I_PMAT = I_STATE + len(STATE) + 1
I_IDX = I_PMAT + len(PMAT) + 1
N_I = I_IDX + len(IDX) + 1  # then the index vectors
NP = PAR.end  # after NP: the matrices of PMAT
# P's vector entries that control_core reads one by one (compile-time constants): the region kernels take
# scalars, not views of P, because numba increfs and decrefs each array a compiled call receives, an atomic
# operation each way, and those were most of the law's cost (docs/performance.md, "The law's kernels")
_P_BOX_C, _P_BOX_H, _P_BOX_M, _P_BOX_PS = (PAR.offset[k] for k in ("box_centre", "box_half", "box_mask", "box_Ps"))
_P_XE, _P_A, _P_XBP, _P_XBM = (PAR.offset[k] for k in ("x_E", "a", "xb_plus", "xb_minus"))
N_DIAG = DIAG.end

par, ppar, parv = fixed_accessors(PAR, "par")
dget, dput, dview = fixed_accessors(DIAG, "d")
dim, _dim_put, _dim_view = fixed_accessors(DIMS, "dim")
soff = slot_offset_accessor(STATE, I_STATE, "soff")
moff = slot_offset_accessor(PMAT, I_PMAT, "moff")


def _borrowed_segments(layout, base, prefix, offset):
    """rfc.layout.slot_accessor's ``seg(a, I, name)`` whose compiled form is a borrowed view (:func:`block`):
    numba's reference counting of each view a kernel makes (an atomic increment and decrement) was a large part
    of the law's cost. Used for S's segments (``seg``) and P's matrices (``mat``); ``offset``: the matching
    slot_offset_accessor (soff, moff)."""
    py = slot_accessor(layout, base, prefix)  # the Python form (and its checks of the name)

    def seg(a, I, name):  # noqa: E741
        return py(a, I, name)

    seg.__name__, seg.__doc__ = prefix, py.__doc__ + " (a borrowed view in a kernel: rfc.law.block)"

    @overload(seg, inline="always", prefer_literal=True)
    def _seg(a, I, name):  # noqa: E741
        if not isinstance(name, types.StringLiteral) or name.literal_value not in layout.index:
            return None
        i = base + layout.index[name.literal_value]
        j = i + 1

        def impl(a, I, name):  # noqa: E741
            return block(a, I[i], I[j] - I[i])

        return impl

    return seg


# S's segments are borrowed views too. They once changed the `faults` log: numba's dead-code elimination
# dropped the latency ring's write `ring[2 ri] = ...` (a run-time index through a view it did not know aliased
# S); :func:`_block_aliases` tells it (docs/quirks.md)
seg = _borrowed_segments(STATE, I_STATE, "seg", soff)
mat = _borrowed_segments(PMAT, I_PMAT, "mat", moff)
ivec = index_accessor(IDX, I_IDX, "ivec")

# the diagnostics' offsets under their old names (rfc.simulation, tests, scripts read them)
D_W, D_XD, D_ZHAT, D_MODE, D_COND = (DIAG.offset[k] for k in ("w", "x_d", "Z_hat", "mode", "cond_J"))
D_DEX, D_DER, D_XHATD, D_BMARGIN = (DIAG.offset[k] for k in ("dex", "der", "xhat_dot", "det_B"))
D_G, D_PC, D_U2, D_LMIN, D_PO = (DIAG.offset[k] for k in ("g", "P_C", "u2", "lambda_min", "P_O"))

REFERENCES = ("clock", "paper")
BETWEEN_FRAMES = ("predict", "hold")

MODE_CARTESIAN = 1  # bit: the Cartesian term Δε_r is non-zero
MODE_VISION = 2  # bit: the image term Δε_x is non-zero

STATUS_OK, STATUS_SINGULAR_J, STATUS_DEPTH, STATUS_SINGULAR_B, STATUS_TORQUE = 0, 1, 2, 3, 4

_INV_2SQRT2 = 0.5 / np.sqrt(2.0)  # as rfc.robot's regressor


@njit(cache=True, inline="always")
def control_core(P, N, nE, xv, qd, r, R, Jr, Jw, seen, x, xdot, thk, thz, thk0, idx_k, idx_z,
                 Lk, Lz, ar, qr_d, tau_a, dthk, dthz, diag, W, vis=1.0):
    """Everything of eq. (22)–(31) except the Y_d terms; returns a status code.

    ``xv`` (4,): for the paper's law [x_v(t), ẋ_v(t)]; for the clock
    [x_d − x_c, dx_d/dϑ]. ``ar`` is ᾱ_r, α_r times the fade factor. ``thk0`` is
    θ̂_k(0) embedded (the nominal Ĵ₀ for the projection's margin). ``vis``: the vision weight v ∈ [0, 1]
    of spec 9.1 (1 while the measurement is steady): α_x and the clock's rate in ẋ_a are scaled by it.

    ``W``: a work array of at least 38 + 12 n + 3 n_k entries (the kernel allocates nothing). Writes q̂˙_r into ``qr_d``, τ_a = −Bᵀ k_p u (without −K_s ŝ and Y_d θ̂_d) into
    ``tau_a``, θ̂˙_k, θ̂˙_z (base coordinates) into ``dthk``, ``dthz`` and the
    diagnostics (w, x_d, Ẑ, feedback mode, conditioning of Ĵ, Δε_x, Δε_r, x̂˙, det B,
    the clock rate g(x), P_C, ‖u‖², λ_min(sym(Ĵ Ĵ₀⁺))) into ``diag``.
    """
    n = qd.shape[0]
    kp = par(P, "k_p")
    ax = par(P, "alpha_x") * vis  # spec 9.1: the image terms fade with the vision weight v
    clock = par(P, "reference") == 0.0
    # Cartesian term, eq. (19)–(21)
    wo = 0  # the work array W (at least 38 + 12 n + 3 n_k): no allocation
    dEr = W[wo:wo + 3]
    wo += 3
    PC = 0.0  # rfc.regions.cartesian_potential, on P's entries
    for j in range(3):
        dEr[j] = 0.0
        if P[_P_BOX_M + j] != 0.0:
            on, pj, gj = cartesian_axis(r[j] - P[_P_BOX_C + j], P[_P_BOX_H + j], N, P[_P_BOX_PS + j])
            if on:
                PC += pj
                dEr[j] = gj
    dput(diag, "P_C", PC)
    JrT_dEr = W[wo:wo + n]
    wo += n
    JrT_dEr[:] = 0.0
    for c in range(n):
        JrT_dEr[c] = Jr[0, c] * dEr[0] + Jr[1, c] * dEr[1] + Jr[2, c] * dEr[2]
    mode = 0.0
    if ar != 0.0 and (dEr[0] != 0.0 or dEr[1] != 0.0 or dEr[2] != 0.0):
        mode += MODE_CARTESIAN
    dput(diag, "der", dEr[0])
    dview(diag, "der")[1] = dEr[1]
    dview(diag, "der")[2] = dEr[2]
    if not seen:
        # out of view: only the Cartesian term acts
        u2 = 0.0
        for c in range(n):
            qr_d[c] = -ar * JrT_dEr[c]
            tau_a[c] = -kp * ar * JrT_dEr[c]
            u2 += (ar * JrT_dEr[c]) ** 2
        for c in range(dthk.shape[0]):
            dthk[c] = 0.0
        for c in range(dthz.shape[0]):
            dthz[c] = 0.0
        dput(diag, "w", 0.0)
        if clock:
            dput(diag, "x_d", par(P, "x_c") + xv[0])
            dview(diag, "x_d")[1] = parv(P, "x_c")[1] + xv[1]
        else:
            dput(diag, "x_d", par(P, "x_c"))
            dview(diag, "x_d")[1] = parv(P, "x_c")[1]
        dput(diag, "Z_hat", np.nan)
        dput(diag, "mode", mode)
        dput(diag, "cond_J", np.nan)
        dput(diag, "dex", 0.0)
        dview(diag, "dex")[1] = 0.0
        dput(diag, "xhat_dot", np.nan)
        dview(diag, "xhat_dot")[1] = np.nan
        dput(diag, "det_B", 1.0)
        dput(diag, "g", 0.0)
        dput(diag, "u2", u2)
        dput(diag, "lambda_min", np.nan)
        dput(diag, "P_O", 0.0)
        return STATUS_OK

    # estimates Ĵ, Ẑ (22)
    J = block(W, wo, (2, n))
    wo += 2 * n
    jacobian_estimate_i(x, R, Jr, Jw, thk, J)
    phi = W[wo:wo + 13]
    wo += 13
    depth_features_i(r, R, phi)
    Zh = 0.0
    for c in range(13):
        Zh += phi[c] * thz[c]
    dput(diag, "Z_hat", Zh)
    if not Zh > 0.0:
        return STATUS_DEPTH
    # Ĵ⁺ = Ĵᵀ (Ĵ Ĵᵀ)⁻¹ and its conditioning
    g00, g01, g11 = gram2_i(J)
    det = g00 * g11 - g01 * g01
    tr = g00 + g11
    # ratio of the squared singular values of Ĵ, σ_min²/σ_max²
    disc = np.sqrt(max(0.0, 0.25 * (g00 - g11) ** 2 + g01 * g01))
    lmax = 0.5 * tr + disc
    cond = (det / lmax) / lmax if lmax > 0.0 else 0.0
    dput(diag, "cond_J", cond)
    if not cond > par(P, "jacobian_tol"):
        return STATUS_SINGULAR_J
    i00 = g11 / det
    i01 = -g01 / det
    i11 = g00 / det
    Jp = block(W, wo, (n, 2))
    wo += 2 * n
    for c in range(n):
        Jp[c, 0] = J[0, c] * i00 + J[1, c] * i01
        Jp[c, 1] = J[0, c] * i01 + J[1, c] * i11
    # margin of the projection: λ_min of sym(Ĵ Ĵ₀⁺), Ĵ₀ the nominal estimate; only integrate_estimates reads it,
    # and only for the θ̂_k projection without a ceiling E (with one, the projection runs at every seen step and
    # computes its own): NaN when nothing reads it (a second Ĵ estimate a step saved)
    J0 = block(W, wo, (2, n))
    wo += 2 * n
    h00 = h01 = h11 = hdet = 0.0
    if par(P, "proj_on") != 0.0 and par(P, "proj_k_on") != 0.0 and not par(P, "proj_ceiling") > 0.0:
        jacobian_estimate_i(x, R, Jr, Jw, thk0, J0)
        h00, h01, h11 = gram2_i(J0)
        hdet = h00 * h11 - h01 * h01
    if hdet > 0.0:
        # M = Ĵ Ĵ₀ᵀ (Ĵ₀ Ĵ₀ᵀ)⁻¹
        m00 = 0.0
        m01 = 0.0
        m10 = 0.0
        m11 = 0.0
        for c in range(n):
            m00 += J[0, c] * J0[0, c]
            m01 += J[0, c] * J0[1, c]
            m10 += J[1, c] * J0[0, c]
            m11 += J[1, c] * J0[1, c]
        a00 = (m00 * h11 - m01 * h01) / hdet
        a01 = (-m00 * h01 + m01 * h00) / hdet
        a10 = (m10 * h11 - m11 * h01) / hdet
        a11 = (-m10 * h01 + m11 * h00) / hdet
        sb = 0.5 * (a01 + a10)
        dput(diag, "lambda_min", 0.5 * (a00 + a11) - np.sqrt(0.25 * (a00 - a11) ** 2 + sb * sb))
    else:
        dput(diag, "lambda_min", np.nan)
    # x̂˙ (22)
    xh0 = 0.0
    xh1 = 0.0
    for c in range(n):
        xh0 += J[0, c] * qd[c]
        xh1 += J[1, c] * qd[c]
    xh0 /= Zh
    xh1 /= Zh
    dput(diag, "xhat_dot", xh0)
    dview(diag, "xhat_dot")[1] = xh1
    # weight, clock rate and desired trajectory (23)
    wo += 2  # (W's entries of c = ∂w/∂x, x_d, ∇P_T, ∇P_E, S before they became scalars)
    x0 = x[0]
    x1 = x[1]
    g, cw0, cw1 = weight_s(x0, x1, P[_P_XE], P[_P_XE + 1], P[_P_A], P[_P_A + 1], nE, par(P, "kappa"), par(P, "delta"))
    dput(diag, "g", g)
    wo += 2
    if clock:
        xd0 = par(P, "x_c") + xv[0]
        xd1 = parv(P, "x_c")[1] + xv[1]
    else:
        xd0 = par(P, "x_c") + g * xv[0]
        xd1 = parv(P, "x_c")[1] + g * xv[1]
        dput(diag, "w", g)
    dput(diag, "x_d", xd0)
    dview(diag, "x_d")[1] = xd1
    # image region error Δε_x (16)–(18)
    wo += 4
    PT, gT0, gT1 = task_potential_s(x0, x1, xd0, xd1, P[_P_XBP], P[_P_XBP + 1], P[_P_XBM], P[_P_XBM + 1],
                                    par(P, "k_T"), N)
    PE, gE0, gE1 = external_potential_s(x0, x1, P[_P_XE], P[_P_XE + 1], P[_P_A], P[_P_A + 1], nE, par(P, "kappa"),
                                        par(P, "k_xE"), N)
    dview(diag, "P_O")[0] = PT + PE
    de0 = gT0 + gE0
    de1 = gT1 + gE1
    dput(diag, "dex", de0)
    dview(diag, "dex")[1] = de1
    if de0 != 0.0 or de1 != 0.0:
        mode += MODE_VISION
    dput(diag, "mode", mode)
    # (24): S; clock: ẋ_a = S g dx_d/dϑ, B = I. Paper: ẋ_f = w S ẋ_v, A = S x_v cᵀ = a cᵀ
    wo += 2
    S0, S1 = task_ratio_s(x0, x1, xd0, xd1, P[_P_XBP], P[_P_XBP + 1], P[_P_XBM], P[_P_XBM + 1])
    beta = W[wo:wo + n]
    gam = W[wo + n:wo + 2 * n]
    wo += 2 * n
    beta[:] = 0.0
    gam[:] = 0.0
    if clock:
        gv = g * vis  # the clock's rate ϑ̇ = v g(x) (spec 9.1)
        xf0 = S0 * gv * xv[2]
        xf1 = S1 * gv * xv[3]
        one_m = 1.0
    else:
        xf0 = g * S0 * xv[2]
        xf1 = g * S1 * xv[3]
        a0 = S0 * xv[0]
        a1 = S1 * xv[1]
        # B = I − β γᵀ, β = Ĵ⁺ a, γ = Ĵᵀ c  (Ẑ cancels for m = 1)
        gb = 0.0
        for c in range(n):
            beta[c] = Jp[c, 0] * a0 + Jp[c, 1] * a1
            gam[c] = J[0, c] * cw0 + J[1, c] * cw1
            gb += gam[c] * beta[c]
        one_m = 1.0 - gb
    dput(diag, "det_B", one_m)
    if not abs(one_m) > par(P, "b_margin_tol"):
        return STATUS_SINGULAR_B
    # y = Ĵ⁺ Ẑ ẋ_f − α_x Ĵᵀ Ẑ⁻¹ Δε_x − ᾱ_r J_rᵀ Δε_r
    y = W[wo:wo + n]
    JT_dEx = W[wo + n:wo + 2 * n]
    wo += 2 * n
    for c in range(n):
        JT_dEx[c] = (J[0, c] * de0 + J[1, c] * de1) / Zh
        y[c] = Zh * (Jp[c, 0] * xf0 + Jp[c, 1] * xf1) - ax * JT_dEx[c] - ar * JrT_dEr[c]
    # q̂˙_r = B⁻¹ y = y + β (γᵀ y)/(1 − γᵀβ)   (β = γ = 0 for the clock)
    gy = 0.0
    for c in range(n):
        gy += gam[c] * y[c]
    gy /= one_m
    for c in range(n):
        qr_d[c] = y[c] + beta[c] * gy
    # τ_a = −Bᵀ k_p u, u = α_x Ĵᵀ Ẑ⁻¹ Δε_x + ᾱ_r J_rᵀ Δε_r;  Bᵀ u = u − γ (βᵀ u)
    bu = 0.0
    u = W[wo:wo + n]
    u2 = 0.0
    for c in range(n):
        u[c] = ax * JT_dEx[c] + ar * JrT_dEr[c]
        u2 += u[c] * u[c]
        bu += beta[c] * u[c]
    dput(diag, "u2", u2)
    for c in range(n):
        tau_a[c] = -kp * (u[c] - gam[c] * bu)
    # adaptation (30)–(31)
    G = block(W, wo, (3, 4))  # in W: an np.empty cost 20-40 ns a step
    wo += 12
    tip_velocity_basis_i(R, Jr, Jw, qd, G)
    nk = idx_k.shape[0]
    Yk = block(W, wo, (2, nk))
    wo += 2 * nk
    kinematic_regressor_i(x, G, idx_k, Yk)
    e0 = kp * ax * de0 / Zh
    e1 = kp * ax * de1 / Zh
    ytk = W[wo:wo + nk]
    wo += nk
    for c in range(nk):
        ytk[c] = Yk[0, c] * e0 + Yk[1, c] * e1
    for c in range(nk):
        s = 0.0
        for d in range(nk):
            s += Lk[c, d] * ytk[d]
        dthk[c] = s
    nz = idx_z.shape[0]
    xe = xdot[0] * e0 + xdot[1] * e1  # Y_zᵀ v = φ (ẋᵀ v)
    for c in range(nz):
        s = 0.0
        for d in range(nz):
            s += Lz[c, d] * phi[idx_z[d]]
        dthz[c] = -s * xe
    return STATUS_OK


@njit(cache=True, inline="always")
def trajectory_input(P, t, theta, conf, out):
    """The trajectory input of :func:`control_core` into ``out`` (4,); returns the weight w.

    Clock (spec 8.1, with the split of 9.1): the phase τ_v = max(0, ϑ − T_c) of the circle, the
    ramp w = σ(max(0, c − T_c)/T_w) from the vision confidence c (c = ϑ until c reaches its cap
    T_c + T_w, where w = 1; a loss lowers c, never ϑ),
    out = [w x_v(τ_v), σ′ x_v(τ_v)/T_w + w ẋ_v(τ_v)] = [x_d − x_c, dx_d/dϑ] for ċ = ϑ̇.
    Paper: out = [x_v(t), ẋ_v(t)] (the kernel applies w(x)); returns NaN.
    x_v and ẋ_v are the trajectory's table in P (:func:`rfc.trajectory.table_eval`, at par(P, "traj_offset")):
    every trajectory (any kind, any object) is compiled into it at build time.
    """
    o = int(par(P, "traj_offset"))
    if par(P, "reference") != 0.0:
        table_eval(P, o, t, out)
        return np.nan
    tc = conf - par(P, "T_c")
    if tc <= 0.0:
        out[:] = 0.0
        return 0.0
    tv = max(0.0, theta - par(P, "T_c"))
    table_eval(P, o, tv, out)
    c = out[0]
    s = out[1]
    x2 = out[2]
    x3 = out[3]
    w, dw = smoothstep5(tc / par(P, "T_w"))
    dw /= par(P, "T_w")
    out[0] = w * c
    out[1] = w * s
    out[2] = dw * c + w * x2
    out[3] = dw * s + w * x3
    return w


@njit(cache=True, inline="always")
def fade_pair(P, conf):
    """(1 − σ(c/T_c), d/dc of it) at the vision confidence c (spec 9.1; c = ϑ while the tip has been
    seen throughout); (1, 0) without a fade."""
    Tc = par(P, "T_c")
    if Tc <= 0.0:
        return 1.0, 0.0
    sg, dsg = smoothstep5(conf / Tc)
    return 1.0 - sg, -dsg / Tc


@njit(cache=True, inline="always")
def spread_correction(xo, inc, S, k_left):
    """One step of a frame's correction of x̂ (:func:`observe`): x̂ += inc while S[k_left] > 0 steps are left."""
    if S[k_left] > 0.0:
        xo[0] += inc[0]
        xo[1] += inc[1]
        S[k_left] -= 1.0


@njit(cache=True, inline="always")
def observe(P, I, S, m, fresh, x):
    """x̂ into ``x`` (and S's x̂ record) from the camera's held sample ``m`` = [x_m, ẋ_m], the
    tip seen (docs/theory.md, "Noise"): ``"hold"`` (par(P, "obs_predict") = 0) x̂ = x_m;
    ``"predict"`` between frames x̂ ← x̂ + dt x̂˙ (the last step's (22)) and at a ``fresh``
    frame x̂ ← K x_m + (1 − K) x̂; the first frame after the tip was unseen is taken as it is.

    Latency (spec 9.2, ``controller.latency_s`` = d declared, par(P, "latency_steps") = d/dt steps): x_m is the
    image of t − d, so at a fresh frame x_m is first moved forward (the ring buffer seg(S, I, "ring") of dt x̂˙
    over the last d/dt steps, filled by :func:`control_step_pre`):
    x(t) ≈ x(t − d) + Σ dt Ẑ⁻¹Ĵq̇ + β d (ẋ_m(t − d) − Ẑ⁻¹Ĵq̇(t − d)), β = ``latency_velocity_weight``.
    β = 0 is spec 9.2 as written (its error: that of Ẑ⁻¹Ĵ times the whole motion over d); β = 1 lets
    the frame's measured velocity carry the motion and the estimate only its change (the error of
    Ẑ⁻¹Ĵ times the change), but closes a loop through the delayed velocity that went unstable at
    50 ms on the paper run; docs/reliability.md has the numbers."""
    xo = seg(S, I, "x_hat")
    nl = int(par(P, "latency_steps"))
    xc = seg(S, I, "x_corr")
    if nl > 0 and fresh:
        ring = seg(S, I, "ring")[:2 * nl]
        c0 = 0.0
        c1 = 0.0
        for j in range(nl):
            c0 += ring[2 * j]
            c1 += ring[2 * j + 1]
        # the frame's own ẋ_m carries the motion of the delay; the observer adds only how q̇ changed since,
        # so the error of Ẑ⁻¹Ĵ multiplies the change of the motion, not the whole motion
        io = 2 * int(S[soff(I, "ring_i")])  # the oldest entry: dt x̂˙ at the frame's time
        o0, o1 = ring[io], ring[io + 1]
        b = par(P, "latency_velocity_weight")
        xc[0] = c0 + b * nl * (par(P, "dt") * m[2] - o0)
        xc[1] = c1 + b * nl * (par(P, "dt") * m[3] - o1)
    m0 = m[0] + xc[0]
    m1 = m[1] + xc[1]
    bh = seg(S, I, "b_hat")
    if par(P, "obs_predict") != 0.0 and S[soff(I, "have_obs")] != 0.0:
        xhd = dview(seg(S, I, "diag"), "xhat_dot")
        d0, d1 = xhd[0], xhd[1]
        if np.isfinite(d0) and np.isfinite(d1):
            xo[0] += par(P, "dt") * (d0 + bh[0])
            xo[1] += par(P, "dt") * (d1 + bh[1])
        S[soff(I, "t_frame")] += par(P, "dt")
        inc = seg(S, I, "x_inc")
        if fresh:
            K = par(P, "obs_gain")
            r0 = m0 - xo[0]
            r1 = m1 - xo[1]
            alpha_beta_update(bh, r0, r1, par(P, "obs_beta"), S[soff(I, "t_frame")])
            S[soff(I, "t_frame")] = 0.0
            # the correction K r, plus what is left of the last frame's, spread over n_f steps (a frame period)
            left = S[soff(I, "x_left")]
            nf = max(1.0, par(P, "obs_spread_steps"))
            inc[0] = (K * r0 + left * inc[0]) / nf
            inc[1] = (K * r1 + left * inc[1]) / nf
            S[soff(I, "x_left")] = nf
        spread_correction(xo, inc, S, soff(I, "x_left"))
    else:
        xo[0] = m0
        xo[1] = m1
        bh[0] = 0.0
        bh[1] = 0.0
        S[soff(I, "t_frame")] = 0.0
        seg(S, I, "x_inc")[:] = 0.0
        S[soff(I, "x_left")] = 0.0
    S[soff(I, "have_obs")] = 1.0
    x[0] = xo[0]
    x[1] = xo[1]


@njit(cache=True)
def control_step_pre(P, I, S, t, qd, J6, H, m, seen, main):
    """The first half of a control step, up to the Slotine–Li regressor: returns a status code.

    The controller's state lives in ``S`` (offsets in ``I``; :class:`RegionalController`
    names its parts). ``J6``, ``H``: the flange Jacobian and pose at q
    (:meth:`rfc.robot.RobotModel.flange_jacobian`); ``m`` = [x, ẋ] the measurement (ignored
    when not ``seen``). q̇, J and m are copied into S for :func:`control_step_post`. In order:
    (``main``) the latency ring buffer and x̂: :func:`observe` on a measurement; on a loss
    (spec 9.1) the observer's prediction x̂ ← x̂ + dt Ẑ⁻¹Ĵq̇ while the vision weight v > 0 (it
    holds for ``hold_s`` = t_h after the last frame, then falls to 0 over another t_h, and rises
    back over t_h on a measurement); the trajectory input at (ϑ, c) and the fade at c,
    :func:`control_core` with ᾱ_r = α_r (1 − σ(c/T_c)) and the image terms scaled by v (the
    Cartesian term alone once v = 0). With ``main`` (not for the perturbed evaluations of the
    "exact" q̂¨_r) also: the paper law's det B sign check, the rates ϑ̇ = v g(x̂), ċ = v g(x̂)
    (ϑ̇ = 0, ċ = −1 with v = 0: only rates change on a loss, never ϑ or c), the filtered
    q̂¨_r and the two regressor velocities (q̇ + q̂˙_r)/(2√2), (q̇ − q̂˙_r)/2.
    """
    n = dim(I, "n")
    nk = dim(I, "nk")
    nz = dim(I, "nz")
    clock_law = par(P, "reference") == 0.0
    ck = soff(I, "clock")
    cf = soff(I, "confidence")
    theta = S[ck]
    conf = S[cf]
    qd_s = seg(S, I, "qd")
    qd_s[:] = qd
    qd = qd_s
    J = block(S, soff(I, "J6"), (6, n))
    J[:, :] = J6
    meas = seg(S, I, "meas")
    meas[:] = m
    x = meas[:2]
    xdot = meas[2:]
    if main:
        seg(S, I, "box_centre")[:] = parv(P, "box_centre")  # the box centre this step uses (the seek moves it after)
        dt = par(P, "dt")
        xhd = dview(seg(S, I, "diag"), "xhat_dot")
        d0, d1 = xhd[0], xhd[1]  # x̂˙ of the last step (NaN when it used no image)
        if not (np.isfinite(d0) and np.isfinite(d1)):
            d0 = 0.0
            d1 = 0.0
        nl = int(par(P, "latency_steps"))
        if nl > 0:  # spec 9.2: the last d/dt steps of dt x̂˙
            ri = int(S[soff(I, "ring_i")])
            ring = seg(S, I, "ring")
            ring[2 * ri] = dt * d0
            ring[2 * ri + 1] = dt * d1
            S[soff(I, "ring_i")] = (ri + 1) % nl
        u = S[soff(I, "vis_u")]
        th = par(P, "hold_s")
        du = 0.0
        if seen:
            S[soff(I, "prediction_s")] = 0.0
            observe(P, I, S, m, seen == 2, x)
            act = 1.0
            if u < 1.0:
                du = 1.0 / par(P, "reentry_s")
                u = min(1.0, u + dt * du)
        elif S[soff(I, "have_obs")] != 0.0 and u > 0.0 and th > 0.0:
            # a loss (spec 9.1): predict x̂ with the observer, hold v for t_h, then fade it over t_h
            S[soff(I, "prediction_s")] += dt
            xo = seg(S, I, "x_hat")
            bh = seg(S, I, "b_hat")  # the α–β observer's velocity correction (0 without one)
            S[soff(I, "t_frame")] += dt
            xo[0] += dt * (d0 + bh[0])
            xo[1] += dt * (d1 + bh[1])
            spread_correction(xo, seg(S, I, "x_inc"), S, soff(I, "x_left"))  # the last frame's, to its end
            x[0] = xo[0]
            x[1] = xo[1]
            xdot[0] = d0 + bh[0]
            xdot[1] = d1 + bh[1]
            act = 1.0
            if S[soff(I, "prediction_s")] > th + 0.5 * dt:
                du = -1.0 / th
                u = max(0.0, u + dt * du)
                if u <= 0.0:
                    act = 0.0
        else:
            act = 0.0
        if act == 0.0:
            S[soff(I, "have_obs")] = 0.0
            S[soff(I, "prediction_s")] = 0.0
        S[soff(I, "vis_u")] = u
        vis, dvis = smoothstep5(u)
        S[soff(I, "vision")] = vis
        S[soff(I, "vis_dot")] = dvis * du
        S[soff(I, "vis_act")] = act
    act_seen = S[soff(I, "vis_act")] != 0.0
    vis = S[soff(I, "vision")]
    xv = seg(S, I, "xv")
    w = trajectory_input(P, t, theta, conf, xv)
    fade, dfade = fade_pair(P, conf)
    r = seg(S, I, "r")
    R = block(S, soff(I, "rot"), (3, 3))
    for i in range(3):
        r[i] = H[i, 3]
        for j in range(3):
            R[i, j] = H[i, j]
    diag = seg(S, I, "diag")
    qr_d = seg(S, I, "qr_d")
    Lk = block(P, moff(I, "L_k"), (nk, nk))
    Lz = block(P, moff(I, "L_z"), (nz, nz))
    idx_k = ivec(I, "idx_k")
    idx_z = ivec(I, "idx_z")
    status = control_core(P, dim(I, "n_reg"), dim(I, "n_E"), xv, qd, r, R, J[:3], J[3:], act_seen, x, xdot,
                          seg(S, I, "thk_full"), seg(S, I, "thz_full"),
                          mat(P, I, "thk0_full"), idx_k, idx_z, Lk, Lz, par(P, "alpha_r") * fade, qr_d,
                          seg(S, I, "tau_a"), seg(S, I, "dthk"),
                          seg(S, I, "dthz"), diag, seg(S, I, "work")[:38 + 12 * n + 3 * nk], vis)
    if clock_law:
        dput(diag, "w", w)
    if not main:
        return status
    if status == STATUS_OK and seen and not clock_law:
        det = dget(diag, "det_B")
        if S[soff(I, "have_det")] != 0.0 and det * S[soff(I, "det_prev")] < 0.0:  # det B crossed zero
            status = STATUS_SINGULAR_B
        S[soff(I, "det_prev")] = det
        S[soff(I, "have_det")] = 1.0
    elif not seen:
        S[soff(I, "have_det")] = 0.0
    if status != STATUS_OK:
        return status
    # ζ of the dead zone (rfc.adaptation.DeadZone.factor) at x̂ and this step's x_d
    zeta = 1.0
    e0 = par(P, "dz_threshold")
    if seen and e0 > 0.0:
        zeta = smoothstep5((np.hypot(x[0] - dget(diag, "x_d"), x[1] - dview(diag, "x_d")[1]) - e0) / e0)[0]
    S[soff(I, "adapt_factor")] = zeta
    # the rates at this step (spec 9.1): ϑ̇ = ċ = v g(x̂) while the image terms act; without them
    # ϑ̇ = 0 and ċ = −1 (floored at 0): x_d returns to x_c within T_w, then the Cartesian pull within T_c
    if act_seen:
        rate = vis * dget(diag, "g")
        crate = rate if S[cf] < par(P, "T_c") + par(P, "T_w") else 0.0
    else:
        rate = 0.0
        crate = -1.0 if S[cf] > 0.0 else 0.0
    S[soff(I, "clock_rate")] = rate
    S[soff(I, "conf_rate")] = crate
    S[soff(I, "fade")] = fade
    S[soff(I, "dfade")] = dfade
    if par(P, "filtered") != 0.0:
        qr_dd = seg(S, I, "qr_dd")
        prev = seg(S, I, "qr_d_prev")
        if S[soff(I, "have_prev")] == 0.0:
            prev[:] = qr_d
            S[soff(I, "have_prev")] = 1.0
        else:
            dt = par(P, "dt")
            k = dt / (par(P, "qr_dd_filter_s") + dt)
            for c in range(n):
                qr_dd[c] += k * ((qr_d[c] - prev[c]) / dt - qr_dd[c])
                prev[c] = qr_d[c]
    va = seg(S, I, "va")
    vb = seg(S, I, "vb")
    for c in range(n):
        va[c] = (qd[c] + qr_d[c]) * _INV_2SQRT2
        vb[c] = (qd[c] - qr_d[c]) * 0.5
    return STATUS_OK


@njit(cache=True, inline="always")
def integrate_estimates(P, I, S, Yd, s, seen, W):
    """The explicit-Euler update of θ̂ over the control period: (29) for θ̂_d and, in view,
    (30)–(31) for θ̂_k, θ̂_z (their rates from :func:`control_core`), scaled by the dead zone's ζ
    ((29) only, or all three; the corrections into mod_d, mod_k, mod_z), each followed by the
    projection of :mod:`rfc.adaptation` (its corrections into proj_k, proj_z). ``W``: work, at least
    nd + max(nk, 13 + 2 nz) + 2 n nk + 7 nk + 7 n + 48 entries: Yᵀŝ (nd), θ̂_k(0) or the depth projection's
    (max(nk, 13 + 2 nz)), then the conditioned rate bound's θ̂ (36) and Ĵ (2 n), then the Jacobian projection's
    A (nk × 2 × n), G (12), Y_k (2 nk), e (n), Ĵ₀ (2 n), Ĵ₀⁺ (2 n), B (3 nk), ∇λ and L ∇λ (nk each): the kernel
    allocates nothing."""
    n = dim(I, "n")
    nd = dim(I, "nd")
    nk = dim(I, "nk")
    nz = dim(I, "nz")
    pc = nd + max(nk, 13 + 2 * nz)  # the conditioned rate bound's work
    pw = pc + 36 + 2 * n  # the Jacobian projection's
    dt = par(P, "dt")
    theta_d = seg(S, I, "theta_d")
    Ld = block(P, moff(I, "L_d"), (nd, nd))
    ys = W[:nd]
    ys[:] = 0.0
    for j in range(nd):
        for i in range(n):
            ys[j] += Yd[i, j] * s[i]
    zeta = S[soff(I, "adapt_factor")]  # the dead zone's ζ (1 without one and out of view)
    mod_d = seg(S, I, "mod_d")
    for c in range(nd):
        acc = 0.0
        for j in range(nd):
            acc += Ld[c, j] * ys[j]
        step = -dt * acc
        theta_d[c] += zeta * step
        mod_d[c] = (zeta - 1.0) * step  # the dead zone's correction of the Euler step, for the energy oracle
    proj_k = seg(S, I, "proj_k")
    proj_z = seg(S, I, "proj_z")
    mod_k = seg(S, I, "mod_k")
    mod_z = seg(S, I, "mod_z")
    if not seen:
        proj_k[:] = 0.0
        proj_z[:] = 0.0
        mod_k[:] = 0.0
        mod_z[:] = 0.0
        return
    theta_k = seg(S, I, "theta_k")
    theta_z = seg(S, I, "theta_z")
    dthk = seg(S, I, "dthk")
    dthz = seg(S, I, "dthz")
    zk = zeta if par(P, "dz_all") != 0.0 else 1.0
    idx_k = ivec(I, "idx_k")
    if par(P, "rate_limit") > 0.0:  # the rate bound of (30)–(31) (rfc.adaptation._rate_factor_s), s_i packed once
        rl = par(P, "rate_limit")
        if par(P, "rate_conditioning") != 0.0:
            # r̄ σ_min/σ_max(Ĵ) for a step that lowers Ĵ's conditioning: the relative rate of Ĵ⁺ = Ĵᵀ(ĴĴᵀ)⁻¹ is
            # ‖Ĵ⁺‖‖Ĵ˙‖ ≈ (σ_max/σ_min) × that of θ̂_k, so this bounds Ĵ⁺'s relative rate by r̄ on the way to rank
            # loss; a step away from it keeps r̄ (slowing it would hold Ĵ near rank loss: fault draws 12, 191)
            c2 = dget(seg(S, I, "diag"), "cond_J")  # σ_min²/σ_max² of this step's Ĵ
            if np.isfinite(c2) and c2 < 1.0:
                J6 = block(S, soff(I, "J6"), (6, n))
                c2n = _step_conditioning_w(seg(S, I, "meas")[:2], block(S, soff(I, "rot"), (3, 3)), J6[:3], J6[3:],
                                           seg(S, I, "thk_full"), idx_k, dthk, dt * zk, W[pc:pc + 36],
                                           block(W, pc + 36, (2, n)))
                if c2n < c2:
                    rl *= np.sqrt(max(c2, 1e-12))  # > 0: a rate limit of 0 means none
        zk *= _rate_factor_s(dthk, mat(P, I, "rate_s"), rl)
    for c in range(nk):
        step = dt * dthk[c]
        theta_k[c] += zk * step
        mod_k[c] = (zk - 1.0) * step
    for c in range(nz):
        step = dt * dthz[c]
        theta_z[c] += zk * step
        mod_z[c] = (zk - 1.0) * step
    idx_z = ivec(I, "idx_z")
    if par(P, "proj_on") != 0.0:
        proj_k[:] = theta_k
        proj_z[:] = theta_z
        moved = False
        r = seg(S, I, "r")
        R = block(S, soff(I, "rot"), (3, 3))
        if par(P, "proj_z_on") != 0.0:
            moved = _project_depth(theta_z, r, R, idx_z, mat(P, I, "proj_theta_z0"),
                                   block(P, moff(I, "proj_L_z"), (nz, nz)), par(P, "proj_floor"), W[nd:])
        eps = par(P, "proj_eps")
        ceil = par(P, "proj_ceiling")
        if par(P, "proj_k_on") != 0.0 and (ceil > 0.0 or not dget(seg(S, I, "diag"), "lambda_min") > 2.0 * eps):
            # the projection's work after the rest (W's layout: the docstring)
            A = block(W, pw, (nk, 2, n))
            o = pw + 2 * n * nk
            J = block(S, soff(I, "J6"), (6, n))
            _jacobian_basis_w(seg(S, I, "meas")[:2], R, J[:3], J[3:], idx_k, block(W, o, (3, 4)),
                              block(W, o + 12, (2, nk)), A, W[o + 12 + 2 * nk:o + 12 + 2 * nk + n])
            o += 12 + 2 * nk + n
            if _project_jacobian_w(theta_k, mat(P, I, "proj_theta_k0"), A, block(P, moff(I, "proj_L_k"), (nk, nk)),
                                   eps, int(par(P, "proj_iterations")), ceil, block(W, o, (2, n)),
                                   block(W, o + 2 * n, (n, 2)), block(W, o + 4 * n, (nk, 3)),
                                   W[o + 4 * n + 3 * nk:o + 4 * n + 4 * nk], W[o + 4 * n + 4 * nk:o + 4 * n + 5 * nk]):
                moved = True
        for c in range(nk):
            proj_k[c] = theta_k[c] - proj_k[c]
        for c in range(nz):
            proj_z[c] = theta_z[c] - proj_z[c]
        if moved:
            S[soff(I, "proj_steps")] += 1.0
    thkf = seg(S, I, "thk_full")
    thzf = seg(S, I, "thz_full")
    for c in range(nk):
        thkf[idx_k[c]] = theta_k[c]
    for c in range(nz):
        thzf[idx_z[c]] = theta_z[c]


@njit(cache=True)
def control_step_post(P, I, S, Y1, Y2, seen):
    """The second half of a control step, after the regressor calls R₁, R₂
    (:meth:`rfc.robot.RobotModel.torque_regressors`): Y_d = 2 R₁ − R₂ on the base columns,
    ŝ = q̇ − q̂˙_r, τ of (28), the dissipation D, then :func:`integrate_estimates`, the
    clock ϑ ← ϑ + dt ϑ̇ and the confidence c ← min(T_c + T_w, max(0, c + dt ċ)) (spec 9.1).

    Returns a status: STATUS_TORQUE (nothing integrated) when τ is not finite or some |τ_i|
    exceeds ``sim.torque_limit_factor`` × the URDF's effort limit (par(P, "torque_limit_factor") > 0)."""
    n = dim(I, "n")
    nd = dim(I, "nd")
    idx_d = ivec(I, "idx_d")
    work = seg(S, I, "work")
    Yd = block(work, 0, (n, nd))
    qd = seg(S, I, "qd")
    for i in range(n):
        for j in range(nd):
            Yd[i, j] = 2.0 * Y1[i, idx_d[j]] - Y2[i, idx_d[j]]
    qr_d = seg(S, I, "qr_d")
    s = seg(S, I, "s_hat")
    for c in range(n):
        s[c] = qd[c] - qr_d[c]
    Ks = block(P, moff(I, "K_s"), (n, n))
    theta_d = seg(S, I, "theta_d")
    tau_a = seg(S, I, "tau_a")
    tau = seg(S, I, "tau_cmd")
    sKs = 0.0
    eff = moff(I, "effort")
    for c in range(n):
        ks = 0.0
        for j in range(n):
            ks += Ks[c, j] * s[j]
        yt = 0.0
        for j in range(nd):
            yt += Yd[c, j] * theta_d[j]
        tau[c] = tau_a[c] - ks + yt
        # the effort limit read in P (a view of it made in the loop cost an incref/decref each time)
        if not (abs(tau[c]) <= par(P, "torque_limit_factor") * P[eff + c]) and (par(P, "torque_limit_factor") > 0.0 or not np.isfinite(tau[c])):
            return STATUS_TORQUE
        sK = 0.0
        for j in range(n):
            sK += s[j] * Ks[j, c]
        sKs += sK * s[c]
    diag = seg(S, I, "diag")
    rate = S[soff(I, "clock_rate")]
    kp = par(P, "k_p")
    crate = S[soff(I, "conf_rate")]
    D = sKs + kp * dget(diag, "u2") - kp * par(P, "alpha_r") * S[soff(I, "dfade")] * crate * dget(diag, "P_C")
    vd = S[soff(I, "vis_dot")]
    if vd != 0.0:  # spec 9.1: V holds v k_p α_x P_O, so a changing v moves it by v̇ k_p α_x P_O(x̂)
        D -= kp * par(P, "alpha_x") * vd * dget(diag, "P_O")
    S[soff(I, "dissipation")] = D
    integrate_estimates(P, I, S, Yd, s, seen, work[n * nd:])
    ck = soff(I, "clock")
    S[ck] = max(0.0, S[ck] + par(P, "dt") * rate)
    cf = soff(I, "confidence")
    c = S[cf] + par(P, "dt") * crate
    cap = par(P, "T_c") + par(P, "T_w")
    S[cf] = cap if c > cap else (0.0 if c < 0.0 else c)
    return STATUS_OK



# numba keys each cached kernel on its own file: these kernels also inline the kernels of these
# files (and this file's tables through rfc.layout), so their cache follows them (docs/quirks.md)
from . import adaptation as _adaptation, layout as _layout, regions as _regions, regressors as _regressors  # noqa: E402
from . import trajectory as _trajectory  # noqa: E402

CACHE_FLUSHED = follow_sources((control_core, trajectory_input, fade_pair, observe, control_step_pre,
                                integrate_estimates, control_step_post), _adaptation, _layout, _regions, _regressors,
                                _trajectory)
