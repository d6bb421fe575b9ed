"""The closed loop compiled end to end (issue #19): N steps of :func:`rfc.simulation.simulate` in one ``@njit`` call.

One step of the compiled loop is what the Python loop's fused path does (rfc/simulation.py,
:meth:`rfc.simulation.ClosedLoop.control_fast` and ``advance``), in the same order and with the same
kernels, with Pinocchio called through the C ABI of :mod:`rfc.native` instead of its Python bindings:

1. the plant's tip state (forwardKinematics, updateFramePlacement, getFrameVelocity LWA, on the plant's
   model) into the loop's record, and the controller's flange Jacobian and pose (computeFrameJacobian on
   the KNOWN model): one C call, ``rfc_sense``;
2. the camera's :func:`rfc.sensor.sample_step`, then the law's :func:`rfc.law.control_step_pre`;
3. the two torque regressors (known model; one C call, ``rfc_regressors``, which leaves them in the C++
   ``Data``: the kernel's Y1, Y2 are Fortran-order views of those buffers, :func:`rfc.native.regressor_buffers`,
   so they are not copied) and :func:`rfc.law.control_step_post`;
4. the torque clip (``sim.saturate``), the logging into the preallocated rows (the same rows the
   Python loop logs), then ABA (plant's model), the plant's semi-implicit Euler (the arithmetic of
   :func:`rfc.plants._euler`, with its divergence check) and the next step's item 1: one C call,
   ``rfc_advance_sense``.

So a step crosses into C++ twice (three times on the first step of a kernel call), not five times; the
Pinocchio calls and their order are those of the Python loop, on the wheel's own instantiations, so the
log is the same bit for bit (tests/test_compiled_loop.py).

The kernel returns to Python (:func:`run`) at the end of a chunk (about a simulated second, for
``progress``) and at a step it cannot finish itself: the camera's next noise or dropout block (drawn
in Python by :meth:`rfc.sensor.CameraSensor.after_sample`; the kernel resumes the same step with the
sample's code), a failed precondition or a torque stop (Python's :meth:`~rfc.controller.RegionalController.finisher`
raises the very error the Python loop raises), a divergence, a failed C call. Nothing is logged for a
step that stopped, as in the Python loop.

What it does not do runs on the Python loop (:func:`ineligible` says why; no warning, it is not a
failure): a plant other than :class:`rfc.plants.PinocchioPlant` (MuJoCo, a user's plant), joints whose
q is not a plain vector (nq != nv), ``sim.qr_dd = "exact"``, a replaced ``_core`` (the law mutations of
tests/test_law.py). A seek (spec 8.5 e) runs in chunks: while it is active (its Python ``update`` moves
the box) the steps run on the Python loop, and once it has ended (found or exhausted, for good) the
compiled kernel takes the rest of the run over, from the same arrays. Without the native build the Python
loop runs, with :mod:`rfc.native`'s one :class:`~rfc.native.NativeUnavailable` warning. The kernel computes
on the C++ copies' own ``Data``; when it stops, :func:`refresh_python_data` makes the same Pinocchio calls on
the Python ``pinocchio.Data`` of the plant and of the known arm at the final step, so that they (and
``RobotModel.flange_placement``) hold what the Python loop leaves in them.

The C functions are arguments of the kernel (numba first-class functions, :func:`c_functions`: their
addresses are read at run time), so the kernel is cached on disk like the law's kernels (``cache=True``,
following the files of the kernels it inlines: :func:`rfc.layout.follow_sources`); a closure over the
ctypes functions would bake their addresses into the machine code and compile afresh in every process
(6.6 s on this machine, more than a 60 s run costs).
"""

from __future__ import annotations

import ctypes

import numpy as np
from numba import njit, types
from numba.extending import typeof_impl
from numba.experimental.function_type import WrapperAddressProtocol

from .errors import RfcError, TorqueLimitError
from .law import borrow, control_step_post, control_step_pre
from .plants import PinocchioPlant
from .seek import SEEK_PYTHON, SK_CENTRE, SK_SIZE, pack_params, pack_state, seek_update, unpack_state
from .sensor import SAMPLE_NEW, SAMPLE_NO_V, sample_step, sget

__all__ = ["LOOPS", "ineligible", "available", "run", "loop_kernel", "c_functions", "bench_run",
           "refresh_python_data", "RUN_CHUNK",
           "RUN_END", "RUN_SENSOR", "RUN_CTRL", "RUN_TORQUE", "RUN_DIVERGED", "RUN_NATIVE", "RUN_SEEK",
           "SEEK_COMPILED"]

#: the values of ``sim.loop``
LOOPS = ("auto", "compiled", "python")

# what the kernel returns in out[2] (out = [k, i, status, code, delivered])
RUN_CHUNK = 0     # steps up to k_end - 1 done (k = k_end)
RUN_END = 1       # the last step (k = steps) logged: the run is over
RUN_SENSOR = 2    # sample_step returned code >= SAMPLE_NO_V at step k (nothing changed): Python's after_sample
RUN_CTRL = 3      # control_step_pre returned a status (code) at step k: the finisher raises
RUN_TORQUE = 4    # control_step_post refused the torque at step k: the finisher raises
RUN_DIVERGED = 5  # the plant's step from k diverged (q, v hold the bad state)
RUN_NATIVE = 6    # a C call failed at step k (code: its return code)
RUN_SEEK = 7      # the seek's update at step k takes the guided shift (Python's Seek.update; code: the sample's
#                   code): the kernel resumes the step after it (resume_seek = 1)

#: the seek's steps in the kernel (rfc.seek.seek_update); False: on the Python loop while the seek is active, as
#: before (the reference of tests/test_compiled_loop.py, and scripts/overhead.py --ab --before run19)
SEEK_COMPILED = True

_fns = None
_NULL = np.uint64(0)  # a NULL pointer argument (the C signatures take pointers as uint64)


def available() -> bool:
    """True when the native library loads (else one NativeUnavailable warning, from :mod:`rfc.native`)."""
    from . import native

    return native.load() is not None


def ineligible(setup, loop) -> str:
    """Why the run of ``loop`` (:class:`rfc.simulation.ClosedLoop`) cannot use the compiled loop, or "" when it
    can (the native build is checked separately, :func:`available`)."""
    ctrl = loop.controller
    if type(loop.plant) is not PinocchioPlant:
        return f"the plant is {type(loop.plant).__name__}, not rfc.plants.PinocchioPlant"
    if loop.plant.nq != loop.plant.nv or ctrl.robot.nq != ctrl.robot.nv:
        return "nq != nv (joints integrated on their manifold)"
    if ctrl.kernel_inputs() is None:
        return "the controller's _core is replaced"
    if ctrl.qr_dd_mode != "filtered":
        return f"sim.qr_dd = {ctrl.qr_dd_mode!r}"
    if not isinstance(loop.sensor.noise_block, np.ndarray):
        return "the sensor is not rfc.sensor.CameraSensor"
    return ""


class _CFunction(WrapperAddressProtocol):
    """A C function of the native library as a numba first-class function: its address is an argument
    of the kernel at run time (not a constant of its machine code), so the kernel is cached on disk.
    Pointers go as uint64 (``arr.ctypes.data``), handles and frame ids as int64. The numba type and the
    address are made once (:func:`_typeof_cfunction`): numba's own typeof of such an argument builds a new
    ``FunctionType`` from the signature at every call, about 10 µs an argument (docs/quirks.md)."""

    def __init__(self, cfunc, sig):
        self._cfunc, self._sig = cfunc, sig
        self._addr = ctypes.cast(cfunc, ctypes.c_void_p).value
        self._ftype = types.FunctionType(sig)

    def __wrapper_address__(self):
        return self._addr

    def signature(self):
        return self._sig


@typeof_impl.register(_CFunction)
def _typeof_cfunction(val, c):
    """The kernel argument's numba type, made once per function (numba's typeof for the protocol makes it anew)."""
    return val._ftype


def c_functions() -> tuple:
    """(sense, regressors, advance_sense) of the native library as kernel arguments (:class:`_CFunction`):
    the step's three crossings (module docstring); needs the library (:func:`available`)."""
    global _fns
    if _fns is None:
        from . import native

        fn = native.functions()
        i32, i64, ptr, f64 = types.int32, types.int64, types.uint64, types.float64
        _fns = (_CFunction(fn["sense"], i32(i64, i64, ptr, ptr, i64, i64, ptr, ptr, ptr, ptr)),
                _CFunction(fn["regressors"], i32(i64, ptr, ptr, ptr, ptr, ptr, ptr)),
                _CFunction(fn["advance_sense"], i32(i64, i64, ptr, ptr, ptr, f64, f64, ptr, i64, i64, ptr, ptr, ptr,
                                                    ptr)))
    return _fns


@njit(cache=True)
def loop_kernel(c_sense, c_regs, c_advance, k, k_end, steps, every, i, first_code, dt, vmax, saturate, effort,
                hp, hk, tip, fid, rec, q, v, tau_buf, p, pv, m, zero4, why_buf, iseen,
                Cc, st, noise, P, I, S, both, pre, va, vb, qr_dd, tau_cmd, J6, H, Y1, Y2, acc, prev,
                rows_ctrl, rows_pre, rows, out, peak,
                sk_on, resume_seek, sk_st, sk_work, sk_par, sk_centres, sk_mask, sk_xE, sk_semi, n_E, box_off, r_v, x_v,
                sk_grad):
    """Steps k..k_end-1 of the closed loop (module docstring); out = [k reached, rows logged, RUN_*, code,
    1 when a new sample was delivered into m]. ``c_*``: :func:`c_functions`; ``hp``, ``hk``: the plant's and the
    known model's native handles; the arrays are the loop's, the controller's and the sensor's own; ``prev``
    (3 n + 1) receives (q, q̇, τ) before each plant step and 1.0 in its last entry (the last plant step, for
    :func:`refresh_python_data`); ``peak`` (n): the record's running max |τ commanded|, updated every step.
    ``sk_*``: the seek (``sk_on``: 1 when there is one), its packed state, parameters and tour
    (:func:`rfc.seek.pack_params`), updated between the two law kernels as the controller's finisher does,
    the box centre written into P at ``box_off``; ``resume_seek`` = 1: step k's sample, pre kernel and seek
    update are done (Python ran the seek's guided shift, RUN_SEEK), the step goes on from the regressors with
    the sample's code ``first_code``."""
    n = v.shape[0]
    # the arrays the step passes to the law's, the camera's and the seek's kernels, and the log's, borrowed
    # (rfc.law.borrow: numba's incref/decref of each at each call become a test for NULL)
    P, I, S, v, J6, H, m, zero4, Y1, Y2 = (borrow(P), borrow(I), borrow(S), borrow(v), borrow(J6), borrow(H),
                                           borrow(m), borrow(zero4), borrow(Y1), borrow(Y2))
    Cc, st, p, pv, noise = borrow(Cc), borrow(st), borrow(p), borrow(pv), borrow(noise)
    rec, both, pre, rows_ctrl, rows_pre, rows = borrow(rec), borrow(both), borrow(pre), borrow(rows_ctrl), \
        borrow(rows_pre), borrow(rows)
    sk_st, sk_work, sk_par, sk_centres, sk_mask = borrow(sk_st), borrow(sk_work), borrow(sk_par), borrow(sk_centres), \
        borrow(sk_mask)
    sk_xE, sk_semi, r_v, x_v, sk_grad = borrow(sk_xE), borrow(sk_semi), borrow(r_v), borrow(x_v), borrow(sk_grad)
    delivered = 0
    status = RUN_CHUNK
    code = 0
    # step k's tip state, flange Jacobian and pose; each later step's come with the plant's step before it
    rc = c_sense(hp, hk, q.ctypes.data, v.ctypes.data, tip, fid, p.ctypes.data, pv.ctypes.data, J6.ctypes.data,
                 H.ctypes.data)
    if rc != 0:
        status, code = RUN_NATIVE, rc
        k_end = k
    while k < k_end:
        logging = k % every == 0
        t = k * dt
        if resume_seek:  # the sample, the pre kernel and the seek's update of step k were done
            seen = first_code
            first_code = -1
            resume_seek = 0
        else:
            if logging and every > 1:  # the estimates at t_k, before this step updates them
                rows_pre[i, :] = pre
            rec[0] = t
            if first_code >= 0:  # the sample of this step was made by Python (after_sample)
                seen = first_code
                first_code = -1
            else:
                seen = sample_step(Cc, st, t, p, pv, True, noise, m)
                if seen >= SAMPLE_NO_V:
                    status, code = RUN_SENSOR, seen
                    break
            why_buf[0] = sget(st, "why")
            why_buf[1] = sget(st, "taken")
            pre_status = control_step_pre(P, I, S, t, v, J6, H, m if seen else zero4, seen, True)
            if seen == SAMPLE_NEW:
                delivered = 1
            rec[iseen] = 1.0 if seen else 0.0
            if pre_status != 0:  # (the finisher runs the seek's update of this step, then raises)
                status, code = RUN_CTRL, pre_status
                break
            if sk_on and sk_st[0] < 2.0:  # the seek is active: its update, as the controller's finisher does
                moved = seek_update(sk_st, sk_work, sk_par, sk_centres, sk_mask, sk_xE, sk_semi, n_E, t, r_v, x_v,
                                    seen != 0, sk_grad)
                if moved == SEEK_PYTHON:
                    status, code = RUN_SEEK, seen
                    break
                if moved == 1:  # set_box_centre: from the next step on
                    for c in range(3):
                        P[box_off + c] = sk_st[SK_CENTRE + c]
        # into Y1, Y2 (the C++ Data's buffers)
        rc = c_regs(hk, q.ctypes.data, va.ctypes.data, vb.ctypes.data, qr_dd.ctypes.data, _NULL, _NULL)
        if rc != 0:
            status, code = RUN_NATIVE, rc
            break
        if control_step_post(P, I, S, Y1, Y2, seen) != 0:
            status, code = RUN_TORQUE, seen
            break
        for c in range(n):
            x = tau_cmd[c]
            if abs(x) > peak[c]:  # every step, as the Python loop's np.maximum (τ is finite here: the guard)
                peak[c] = abs(x)
            if saturate:  # np.clip(x, -effort, effort): NaN stays NaN
                if x < -effort[c]:
                    x = -effort[c]
                elif x > effort[c]:
                    x = effort[c]
            tau_buf[c] = x
        if logging:
            rows_ctrl[i + 1, :] = both
            rows[i, :] = rec
            i += 1
        if k == steps:
            status = RUN_END
            break
        for c in range(n):
            prev[c] = q[c]
            prev[n + c] = v[c]
            prev[2 * n + c] = tau_buf[c]
        prev[3 * n] = 1.0
        # ABA, the plant's semi-implicit Euler (rfc.plants._euler's arithmetic) with its divergence check, and
        # the next step's sense
        rc = c_advance(hp, hk, q.ctypes.data, v.ctypes.data, tau_buf.ctypes.data, dt, vmax, acc.ctypes.data, tip,
                       fid, p.ctypes.data, pv.ctypes.data, J6.ctypes.data, H.ctypes.data)
        if rc == 1:
            status = RUN_DIVERGED
            break
        if rc != 0:
            status, code = RUN_NATIVE, rc
            break
        k += 1
    out[0] = k
    out[1] = i
    out[2] = status
    out[3] = code
    out[4] = delivered


# the kernel inlines the law's, the sensor's and the plant's kernels and tables: its cache follows their files
from . import adaptation as _adaptation, camera as _camera, law as _law, layout as _layout  # noqa: E402
from . import plants as _plants, regions as _regions, regressors as _regressors, sensor as _sensor  # noqa: E402
from . import seek as _seek  # noqa: E402
from .layout import follow_sources  # noqa: E402

CACHE_FLUSHED = follow_sources((loop_kernel,), _law, _sensor, _layout, _adaptation, _regions, _regressors, _plants,
                               _camera, _seek)


class _Models:
    """The C++ copies of the plant's and the known model (:class:`rfc.native.NativeModel`), kept per pair of
    Python models (a sweep's runs rebuild their setups; a copy costs a serialization)."""

    cache: dict = {}

    @classmethod
    def get(cls, plant_model, known_model):
        from . import native

        key = (id(plant_model), id(known_model))
        hit = cls.cache.get(key)
        if hit is not None and hit[0] is plant_model and hit[1] is known_model:
            return hit[2], hit[3]
        if len(cls.cache) > 8:
            cls.cache.clear()
        hp, hk = native.NativeModel(plant_model), native.NativeModel(known_model)
        cls.cache[key] = (plant_model, known_model, hp, hk)
        return hp, hk


def run(setup, loop, steps: int, every: int, rows_ctrl, rows_pre, rows, progress=None, T: float = 0.0,
        chunk: int | None = None, between=None):
    """Steps 0..``steps`` of ``loop`` (:class:`rfc.simulation.ClosedLoop`, just reset) by the compiled kernel,
    logging into the rows of :func:`rfc.simulation.simulate` (``rows_ctrl[0]`` already holds the estimates at
    t_0); returns (k, i, error) as the Python loop leaves them: the last step reached, the rows logged, and
    the error text ("" when the run ended).

    ``chunk``: steps per kernel call (default a simulated second); ``between(k0, k)``: called after each
    kernel call that ran steps k0..k-1 to the end of its chunk (scripts/bench.py times the chunks)."""
    ctrl, sensor, plant = loop.controller, loop.sensor, loop.plant
    sim = setup.cfg["sim"]
    dt, vmax = float(loop.dt), float(sim["max_joint_speed"])
    P, I, S, _, _, fid, _ = ctrl.kernel_inputs()
    hp, hk = _Models.get(plant.model, ctrl.robot.model)
    fns = c_functions()
    n = ctrl.robot.nv
    rec = loop.record
    lay = loop.layout
    q, v = loop.q, loop.v
    a0, m0 = lay["tau"]
    tau_buf = rec[a0:a0 + m0]
    a0, m0 = lay["r_t"]
    p = rec[a0:a0 + m0]
    a0, m0 = lay["meas"]
    m = rec[a0:a0 + m0]
    iwhy = lay["sensor_why"][0]
    why_buf = rec[iwhy:iwhy + 2]
    iseen = lay["seen"][0]
    a0, m0 = lay["tau_peak"]
    peak = rec[a0:a0 + m0]
    pv, zero4, acc, prev = np.zeros(3), np.zeros(4), np.zeros(n), np.zeros(3 * n + 1)
    J6, H = np.zeros((6, n)), np.zeros((4, 4))
    from . import native

    Y1, Y2 = native.regressor_buffers(hk)  # where rfc_regressors leaves them: views of the C++ Data, no copy
    Cc, st = sensor.kernel_arrays()
    both, pre = ctrl.records, ctrl.pre_record
    sl = {key: ctrl.state_field(key) for key in ("va", "vb", "qr_dd", "tau_cmd")}
    if rows_pre is None:
        rows_pre = np.zeros((0, pre.size))
    effort = np.ascontiguousarray(loop.effort, dtype=float)
    out = np.zeros(5, dtype=np.int64)
    chunk = max(1, int(round(1.0 / dt))) if chunk is None else max(1, int(chunk))
    k, i, first = 0, 0, -1
    next_progress = 1.0
    finish = ctrl.finisher()
    seek = getattr(ctrl, "seek", None)
    sk = _seek_arrays(ctrl, seek) if (seek is not None and SEEK_COMPILED) else _NO_SEEK
    resume = 0
    while True:
        if seek is not None and not SEEK_COMPILED and seek.active and first < 0:  # (the seek on the Python loop)
            from .simulation import _python_loop

            k, i, error, done = _python_loop(loop, steps, every, rows_ctrl, rows_pre, rows, progress, T, k, i,
                                             lambda: not seek.active)
            if done:
                return k, i, error
            next_progress = float(int(k * dt)) + 1.0
        # chunks end on whole simulated seconds, as the Python loop's progress calls do (after a seek's
        # hand-back at 2.15 s the next chunk ends at 3 s, not 3.15 s)
        k_end = min(steps + 1, max(k + 1, ((k - 1) // chunk + 1) * chunk + 1))
        k_start = k
        if sk[0]:
            pack_state(seek, sk[2])
        loop_kernel(*fns, k, k_end, steps, every, i, first, dt, vmax, loop.saturate, effort,
                    hp.handle, hk.handle, plant.tip_id, fid, rec, q, v, tau_buf, p, pv, m, zero4, why_buf, iseen,
                    Cc, st, sensor.noise_block, P, I, S, both, pre, sl["va"], sl["vb"], sl["qr_dd"], sl["tau_cmd"],
                    J6, H, Y1, Y2, acc, prev, rows_ctrl, rows_pre, rows, out, peak, sk[0], resume, *sk[2:])
        k, i, status, code, delivered = (int(x) for x in out)
        first, resume = -1, 0
        if sk[0]:  # the kernel's seek state back into the Seek (its summary, the finisher, a Python step)
            unpack_state(seek, sk[2])
            if not np.array_equal(ctrl.box.centre, seek.centre):  # the kernel moved it in P: the box object too
                ctrl.set_box_centre(seek.centre)
        if delivered:
            sensor.delivered(m)
        loop.k = k
        t = k * dt
        if status == RUN_CHUNK:
            if between is not None:
                between(k_start, k)
            if progress is not None and (k - 1) * dt >= next_progress:
                progress((k - 1) * dt, T)
                next_progress += 1.0
            continue
        if status == RUN_END:
            refresh_python_data(loop, q, v, prev, regressors=True)
            return k, i, ""
        if status == RUN_DIVERGED:
            from .simulation import divergence_text  # the Python loop's text, word for word

            refresh_python_data(loop, q, v, prev, regressors=True, diverged=True)
            return k, i, divergence_text(q, v, tau_buf, t + dt, vmax)
        if status == RUN_NATIVE:
            raise RuntimeError(f"rfc.native: a C call failed ({code}) at step {k}: "
                               f"{native.last_error()}")
        if status == RUN_SEEK:  # the guided shift: Seek.update in Python, then the kernel resumes step k after it
            if seek.update(t, ctrl.state_field("r"), ctrl.state_field("meas")[:2] if code else None):
                ctrl.set_box_centre(seek.centre)
            first, resume = code, 1
            continue
        try:
            if status == RUN_SENSOR:  # the next noise/dropout block; then the kernel resumes this step
                first = sensor.after_sample(code, t, p.copy(), pv, True, m)
                continue
            # RUN_CTRL / RUN_TORQUE: the finisher raises the error the Python loop raises at this step (and, for
            # RUN_TORQUE, calls the two regressors on the known arm's Python Data first, as the Python loop does)
            refresh_python_data(loop, q, v, prev, regressors=False)
            finish(t, q, v, code if status == RUN_TORQUE else 0, code if status == RUN_CTRL else 0)
            raise RuntimeError(f"the compiled loop stopped at step {k} (status {status}, code {code}) "
                               "where the Python finisher does not: a bug")
        except TorqueLimitError as exc:
            return k, i, f"torque_limit at {exc}"
        except RfcError as exc:
            return k, i, f"controller stopped at t = {k * dt:.4f} s: {exc}"


_NO_SEEK = (0, 0, np.zeros(SK_SIZE), np.zeros(SK_SIZE), np.zeros(9), np.zeros((1, 3)), np.zeros(3), np.zeros(2),
            np.ones(2), 4, 0, np.zeros(3), np.zeros(2), np.zeros(2))


def _seek_arrays(ctrl, seek) -> tuple:
    """The kernel's seek arguments: (1, resume placeholder, state, work, params, centres, mask, x_E, κ a, n_E,
    the box centre's offset in P, the controller's r and x̂ views, scratch)."""
    from .law import parv

    par, centres, mask, x_E, semi = pack_params(seek)
    P = ctrl.kernel_inputs()[0]
    box_off = (parv(P, "box_centre").ctypes.data - P.ctypes.data) // P.itemsize
    if len(centres) == 0:
        centres = np.zeros((0, 3))
    return (1, 0, np.zeros(SK_SIZE), np.zeros(SK_SIZE), par, centres, mask, x_E, semi, seek.regions.n_E, int(box_off),
            ctrl.state_field("r"), ctrl.state_field("meas")[:2], np.zeros(2))  # views of the state: r and x̂


def refresh_python_data(loop, q, v, prev, regressors: bool, diverged: bool = False) -> None:
    """The Python ``pinocchio.Data`` of the plant and of the known arm as the Python loop leaves them at the
    step the compiled kernel stopped at (the kernel computes on the C++ copies' own Data, so without this a
    user's ``setup.known.flange_placement``, ``robot.data`` or ``plant.data`` would hold the state of the
    last step the Python loop ran, or none). The same Pinocchio calls through the Python API, in the Python
    loop's order: the plant's last ABA (``prev`` = [q, q̇, τ, 1] of the kernel's last plant step, none when
    its last entry is 0), the plant's tip state at (q, q̇) (forwardKinematics, updateFramePlacement), the
    known arm's flange Jacobian at q and, with ``regressors``, its two torque regressors. ``diverged``: the
    step from ``prev`` diverged (q, q̇ are the bad state): the tip state, Jacobian, regressors and ABA of that
    step, at its start. About 10 µs."""
    import pinocchio as pin

    plant, ctrl = loop.plant, loop.controller
    robot = ctrl.robot
    n = robot.nv
    pq, pv, ptau = prev[:n], prev[n:2 * n], prev[2 * n:3 * n]
    last_aba = prev[3 * n] != 0.0
    if diverged:
        q, v = pq, pv
    elif last_aba:
        pin.aba(plant.model, plant.data, pq, pv, ptau)
    plant.tip_state(q, v)
    robot.flange_jacobian(q)
    if regressors:
        reg = pin.computeJointTorqueRegressor
        qr_dd = ctrl.state_field("qr_dd")
        reg(robot.model, robot.data, q, ctrl.state_field("va"), qr_dd)
        reg(robot.model, robot.data, q, ctrl.state_field("vb"), qr_dd)
    if diverged:
        pin.aba(plant.model, plant.data, pq, pv, ptau)


def bench_run(setup, duration: float, chunk: int, between):
    """:func:`run` of ``setup``'s loop for ``duration`` s, logging every step as :func:`rfc.simulation.simulate`
    does (the rows only, no Result), with ``chunk`` and ``between`` (scripts/bench.py); returns (loop, k, error)."""
    from .simulation import ClosedLoop

    loop = ClosedLoop(setup)
    ctrl = loop.controller
    steps = int(round(duration / loop.dt))
    both = ctrl.records
    rows_ctrl = np.empty((steps + 2, both.size))
    rows = np.empty((steps + 1, loop.record.size))
    for block in (rows_ctrl, rows):  # touch every page before the loop, as simulate does (else the first write
        block.fill(0.0)              # of each page, a page fault, is timed as part of a step: ~0.3 µs a step)
    rows_ctrl[0] = both
    k, _, error = run(setup, loop, steps, 1, rows_ctrl, None, rows, chunk=chunk, between=between)
    return loop, k, error
