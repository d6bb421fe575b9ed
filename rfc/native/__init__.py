"""A small C ABI over Pinocchio's C++ (rfc_native.cpp), built against the `pin` wheel.

    from rfc import native
    lib = native.load()               # the ctypes library, or None (one NativeUnavailable warning)
    m = native.NativeModel(robot.model)  # a C++ copy of the model (Pinocchio's serialization)
    p, pv = m.tip_state(q, v, tip_id)    # forwardKinematics + updateFramePlacement + getFrameVelocity LWA
    a = m.aba(q, v, tau)
    J, H = m.frame_jacobian(q, flange_id)   # computeFrameJacobian LWA and the frame's 4x4 pose
    Y = m.regressor(q, v, a)                # computeJointTorqueRegressor

The same functions are callable from numba's nopython mode: :func:`functions` gives the
ctypes function objects, which an ``@njit`` function calls with ``h`` (``NativeModel.handle``,
an int) and arrays passed as ``arr.ctypes`` (no Python in between; :func:`njit_tip_and_aba`
is an example). Build: ``python -m rfc.native.build`` (rfc/native/build.py); when it cannot
be built rfc keeps the Pinocchio Python API, which stays the reference path.
"""

from __future__ import annotations

import ctypes as C
from pathlib import Path

import numpy as np

from ._build import NativeUnavailable, cached_library, warn_once
from ._build import build as build_library

__all__ = ["NativeUnavailable", "NativeModel", "available", "load", "functions", "njit_tip_and_aba",
           "library_path"]

ABI_VERSION = 1
_H = C.c_ssize_t  # a model handle: an intptr_t on the C side, a plain integer for numba
_I64 = C.c_int64
_D = C.POINTER(C.c_double)
_SIGNATURES = {  # name: (restype, argtypes)
    "rfc_abi_version": (C.c_int, []),
    "rfc_last_error": (C.c_char_p, []),
    "rfc_model_from_string": (_H, [C.c_char_p, _I64]),
    "rfc_model_free": (None, [_H]),
    "rfc_model_sizes": (C.c_int, [_H, C.POINTER(_I64)]),
    "rfc_model_to_string": (_I64, [_H, C.c_char_p, _I64]),
    "rfc_frame_name": (C.c_int, [_H, _I64, C.c_char_p, _I64]),
    "rfc_tip_state": (C.c_int, [_H, _D, _D, _I64, _D, _D]),
    "rfc_aba": (C.c_int, [_H, _D, _D, _D, _D]),
    "rfc_frame_jacobian": (C.c_int, [_H, _D, _I64, _D, _D]),
    "rfc_regressor": (C.c_int, [_H, _D, _D, _D, _D]),
    "rfc_floor_block": (C.c_int, [_H, _H, _I64, _I64, _D, _D, _D, _D, _I64, _D, _D]),
    "rfc_crba_batch": (C.c_int, [_H, _D, _I64, _D]),
}
# the compiled loop's fused calls (rfc/compiled.py: fewer crossings a step)
_SIGNATURES.update({
    "rfc_sense": (C.c_int, [_H, _H, _D, _D, _I64, _I64, _D, _D, _D, _D]),
    "rfc_regressors": (C.c_int, [_H, _D, _D, _D, _D, _D, _D]),
    "rfc_regressor_buffers": (C.c_int, [_H, C.POINTER(_D), C.POINTER(_D), C.POINTER(_I64)]),
    "rfc_advance_sense": (C.c_int, [_H, _H, _D, _D, _D, C.c_double, C.c_double, _D, _I64, _I64, _D, _D, _D, _D]),
})

_lib: C.CDLL | None = None
_tried = False


def library_path() -> Path | None:
    """The built library of this source and pin version, if it is in the cache (no build)."""
    return cached_library()


def _bind(path: Path) -> C.CDLL:
    lib = C.CDLL(str(path))
    for name, (res, args) in _SIGNATURES.items():
        f = getattr(lib, name)
        f.restype, f.argtypes = res, args
    v = lib.rfc_abi_version()
    if v != ABI_VERSION:
        raise OSError(f"{path} has ABI version {v}, this rfc wants {ABI_VERSION}")
    return lib


def load(build_if_missing: bool = True) -> C.CDLL | None:
    """The native library (ctypes, signatures set), built first if it is not cached and
    ``build_if_missing``; None, with one :class:`NativeUnavailable` warning per process, when it
    cannot be built or loaded. The result is kept: later calls cost nothing."""
    global _lib, _tried
    if _tried:
        return _lib
    path = cached_library()
    if path is None and build_if_missing:
        path = build_library()  # warns once itself on failure
    elif path is None:
        warn_once("not built: run `python -m rfc.native.build`")
    if path is not None:
        try:
            _lib = _bind(path)
        except (OSError, AttributeError) as e:
            warn_once(f"{path} does not load: {e}")
            _lib = None
    _tried = True
    return _lib


def loaded() -> C.CDLL | None:
    """The library if this process has loaded it already (by :func:`load`), else None: never builds,
    loads or warns (for callers that only take the native path when it is there anyway, such as the
    monitor's mass matrices after a compiled loop)."""
    return _lib if _tried else None


def last_error() -> str:
    """The text of the native library's last failed call (``rfc_last_error``), or "" when it is not loaded."""
    return _lib.rfc_last_error().decode() if _lib is not None else ""


def available() -> bool:
    """True when the native library is built (or buildable now) and loads."""
    return load() is not None


def functions() -> dict:
    """The ctypes function objects by short name (``tip_state``, ``aba``, ``frame_jacobian``,
    ``regressor``, ``floor_block``), for numba: an ``@njit`` function that refers to them (as
    globals or closure variables) calls them in nopython mode."""
    lib = _require()
    return {n[len("rfc_"):]: getattr(lib, n) for n in _SIGNATURES}


def _require() -> C.CDLL:
    lib = load()
    if lib is None:
        raise RuntimeError("rfc.native is unavailable (see the NativeUnavailable warning); "
                           "check rfc.native.available() first")
    return lib


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_D)


def _vec(x, n: int, what: str) -> np.ndarray:
    a = np.ascontiguousarray(x, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{what} must have shape ({n},), got {a.shape}")
    return a


class NativeModel:
    """A C++ copy of a ``pinocchio.Model`` (sent through ``saveToString``/``loadFromString``)
    with its own ``Data``; the methods call the C ABI and return new numpy arrays.

    ``handle`` is the integer to pass to the C functions (from numba too); the model is freed
    when this object is. :meth:`same_as` checks that both sides hold the same model."""

    def __init__(self, model):
        self._lib = _require()
        text = model.saveToString().encode()
        h = self._lib.rfc_model_from_string(text, len(text))
        if not h:
            raise RuntimeError(f"rfc.native: loadFromString failed: {self._lib.rfc_last_error().decode()}")
        self.handle = int(h)
        sizes = np.zeros(4, dtype=np.int64)
        self._lib.rfc_model_sizes(self.handle, sizes.ctypes.data_as(C.POINTER(_I64)))
        self.nq, self.nv, self.njoints, self.nframes = (int(x) for x in sizes)
        self._text = text

    def __del__(self):
        h, lib = getattr(self, "handle", 0), getattr(self, "_lib", None)
        if h and lib is not None:
            lib.rfc_model_free(h)
            self.handle = 0

    def to_string(self) -> str:
        """The C++ model serialized again (Pinocchio's text format)."""
        n = len(self._text) + 1
        while True:
            buf = C.create_string_buffer(n)
            m = self._lib.rfc_model_to_string(self.handle, buf, n)
            if m < 0:
                raise RuntimeError(self._lib.rfc_last_error().decode())
            if m <= n:
                return buf.raw[:m].decode()
            n = m

    def frame_names(self) -> list[str]:
        buf = C.create_string_buffer(1024)
        out = []
        for i in range(self.nframes):
            self._lib.rfc_frame_name(self.handle, i, buf, 1024)
            out.append(buf.value.decode())
        return out

    def same_as(self, model) -> bool:
        """True when the C++ model serializes to the same text as ``model`` (and so has the same
        joints, in the same order, the same inertias and the same frames)."""
        return self.to_string() == model.saveToString()

    def _frame(self, fid: int) -> int:
        fid = int(fid)
        if not 0 <= fid < self.nframes:
            raise ValueError(f"frame id {fid} is not in [0, {self.nframes - 1}]")
        return fid

    def _check(self, rc: int) -> None:
        if rc != 0:
            raise RuntimeError(f"rfc.native: call failed ({rc}): {self._lib.rfc_last_error().decode()}")

    def tip_state(self, q, v, fid: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame ``fid``'s world position (m) and linear velocity LWA (m/s) at (q, v)."""
        q, v = _vec(q, self.nq, "q"), _vec(v, self.nv, "v")
        p, pv = np.empty(3), np.empty(3)
        self._check(self._lib.rfc_tip_state(self.handle, _ptr(q), _ptr(v), self._frame(fid), _ptr(p), _ptr(pv)))
        return p, pv

    def aba(self, q, v, tau) -> np.ndarray:
        q, v, tau = _vec(q, self.nq, "q"), _vec(v, self.nv, "v"), _vec(tau, self.nv, "tau")
        a = np.empty(self.nv)
        self._check(self._lib.rfc_aba(self.handle, _ptr(q), _ptr(v), _ptr(tau), _ptr(a)))
        return a

    def frame_jacobian(self, q, fid: int) -> tuple[np.ndarray, np.ndarray]:
        """computeFrameJacobian(q, fid, LOCAL_WORLD_ALIGNED) (6 x nv) and the frame's 4x4 pose."""
        q = _vec(q, self.nq, "q")
        J, H = np.empty((6, self.nv)), np.empty((4, 4))
        self._check(self._lib.rfc_frame_jacobian(self.handle, _ptr(q), self._frame(fid), _ptr(J), _ptr(H)))
        return J, H

    def regressor(self, q, v, a) -> np.ndarray:
        """computeJointTorqueRegressor(q, v, a): nv x 10 (njoints - 1)."""
        q, v, a = _vec(q, self.nq, "q"), _vec(v, self.nv, "v"), _vec(a, self.nv, "a")
        Y = np.empty((self.nv, 10 * (self.njoints - 1)))
        self._check(self._lib.rfc_regressor(self.handle, _ptr(q), _ptr(v), _ptr(a), _ptr(Y)))
        return Y

    def crba_batch(self, q) -> np.ndarray:
        """crba(q_i) for every row of ``q`` (n, nq), in one C call: (n, nv, nv), only the upper
        triangle meaningful (as ``pinocchio.crba``'s; rfc.monitor.mass_matrices is the Python path)."""
        q = np.ascontiguousarray(q, dtype=float)
        if q.ndim != 2 or q.shape[1] != self.nq:
            raise ValueError(f"q must have shape (n, {self.nq}), got {q.shape}")
        M = np.empty((len(q), self.nv, self.nv))
        if len(q):
            self._check(self._lib.rfc_crba_batch(self.handle, _ptr(q), len(q), _ptr(M)))
        return M


def floor_block(plant: NativeModel, known: NativeModel, tip: int, flange: int, q, v, tau, a,
                reps: int, out_ns: np.ndarray | None = None) -> np.ndarray:
    """``reps`` timings (ns, steady_clock inside C++) of the seven Pinocchio calls of one step
    (scripts/bench.py's time_floor_block): the plant's forwardKinematics, updateFramePlacement,
    getFrameVelocity LWA and aba; the known model's computeFrameJacobian LWA and two
    computeJointTorqueRegressor."""
    n = known.nv
    q, v, tau, a = (_vec(x, n, w) for x, w in ((q, "q"), (v, "v"), (tau, "tau"), (a, "a")))
    out = np.empty(int(reps)) if out_ns is None else out_ns
    if out.dtype != np.float64 or not out.flags.c_contiguous or out.size < reps:
        raise ValueError("out_ns must be a contiguous float64 array of at least reps elements")
    sink = np.zeros(1)
    rc = plant._lib.rfc_floor_block(plant.handle, known.handle, plant._frame(tip), known._frame(flange),
                                    _ptr(q), _ptr(v), _ptr(tau), _ptr(a), int(reps), _ptr(out), _ptr(sink))
    plant._check(rc)
    return out


_njit_cache: dict = {}


def njit_tip_and_aba():
    """An ``@njit`` function ``f(h, q, v, tip, tau, p, pv, a) -> int`` that calls the C tip state
    and ABA from nopython mode (the C functions are closure constants of the compiled code;
    arrays go as ``arr.ctypes``): the pattern the compiled loop uses. Returns the sum of the two
    return codes (0 when both succeeded)."""
    if "tip_aba" in _njit_cache:
        return _njit_cache["tip_aba"]
    import numba

    fn = functions()
    c_tip, c_aba = fn["tip_state"], fn["aba"]

    @numba.njit(cache=False)
    def tip_and_aba(h, q, v, tip, tau, p, pv, a):
        r1 = c_tip(h, q.ctypes, v.ctypes, tip, p.ctypes, pv.ctypes)
        r2 = c_aba(h, q.ctypes, v.ctypes, tau.ctypes, a.ctypes)
        return r1 + r2

    _njit_cache["tip_aba"] = tip_and_aba
    return tip_and_aba


def regressor_buffers(model: NativeModel) -> tuple[np.ndarray, np.ndarray]:
    """The two regressors ``rfc_regressors`` leaves in ``model``'s handle when called with NULL outputs (the
    compiled loop): numpy views (nv x 10 (njoints - 1), Fortran order) of the C++ ``Data`` buffers, no copy.
    Valid while ``model`` lives; each ``rfc_regressors`` call rewrites them."""
    p1, p2, size = _D(), _D(), np.zeros(2, dtype=np.int64)
    model._check(model._lib.rfc_regressor_buffers(model.handle, C.byref(p1), C.byref(p2),
                                                  size.ctypes.data_as(C.POINTER(_I64))))
    rows, cols = (int(x) for x in size)
    out = []
    for ptr in (p1, p2):
        flat = np.ctypeslib.as_array(ptr, shape=(rows * cols,))
        out.append(flat.reshape((cols, rows)).T)  # column-major (rows, cols): a Fortran-order view
    return out[0], out[1]
