"""rfc.law.block and the law's allocation-free projection (issue #19: the law's step without its overheads).

``block(a, lo, shape)`` replaces ``a[lo:lo + size].reshape(shape)`` in the law's kernels (a borrowed view,
without numba's reshape call); the projection's step-kernel forms (``_project_jacobian_w``,
``_jacobian_basis_w``, ``_step_conditioning_w``) take their work arrays instead of allocating. Both must give
the very same numbers as the forms they replace: tests/test_layout.py's pinned logs check it on whole runs,
these check the pieces on their own.
"""

import numpy as np
import pytest
from numba import njit

from rfc.adaptation import (_eigen_step, _eigen_step_w, _jacobian_basis, _jacobian_basis_w, _project_jacobian,
                            _project_jacobian_w, _step_conditioning, _step_conditioning_w)
from numba.core import ir_utils

from rfc.law import I_STATE, STATE, block, borrow, seg, soff


@njit
def _blocks(a, lo, n):
    """block's views against numpy's slice + reshape, and a write through each."""
    b1 = block(a, lo, n)
    b2 = block(a, lo, (2, n))
    b3 = block(a, lo, (n, 2, 3))
    r1 = a[lo:lo + n].copy()
    r2 = a[lo:lo + 2 * n].reshape((2, n)).copy()
    r3 = a[lo:lo + 6 * n].reshape((n, 2, 3)).copy()
    same = np.array_equal(b1, r1) and np.array_equal(b2, r2) and np.array_equal(b3, r3)
    b3[n - 1, 1, 2] = -7.0  # the last entry of the block: a view of a's own buffer
    return same, b2.shape[0], b2.shape[1], b3.strides[0], b3.strides[1], b3.strides[2]


@pytest.mark.parametrize("lo, n", [(0, 1), (3, 2), (5, 6)])
def test_block_is_the_reshaped_slice_of_the_same_buffer(lo, n):
    a = np.arange(100.0) * 1.5
    same, r, c, s0, s1, s2 = _blocks(a, lo, n)
    assert same
    assert (r, c) == (2, n)
    assert (s0, s1, s2) == (6 * 8, 3 * 8, 8)  # C-contiguous
    assert a[lo + 6 * n - 1] == -7.0 and a[lo + 6 * n] == (lo + 6 * n) * 1.5  # the write landed there, only there


@njit
def _seg_view(S, I):
    v = seg(S, I, "theta_k")
    v[0] = 42.0
    return v.size, v[1]


def test_the_borrowed_segment_is_the_field_of_s():
    sizes = {"n": 2, "nd": 4, "nk": 12, "nz": 5, "lat": 0}
    slots = STATE.slots(sizes)
    base = __import__("rfc.law", fromlist=["I_STATE"]).I_STATE
    I = np.zeros(base + len(STATE) + 1, dtype=np.int64)
    for k, name in enumerate(STATE.names):
        I[base + k] = slots[name][0]
    I[base + len(STATE)] = STATE.total(sizes)
    S = np.arange(float(STATE.total(sizes)))
    o, m = slots["theta_k"]
    size, second = _seg_view(S, I)
    assert (size, second) == (m, o + 1.0)
    assert S[o] == 42.0
    assert seg(S, I, "theta_k").size == m  # the Python form: the same field


def _ring_write(S, I, k, v):
    """control_step_pre's latency-ring write: through S's segment, at a run-time index, the view not used after
    it; S read back after it in the same kernel."""
    ring = seg(S, I, "ring")
    ring[k] = v
    return S[soff(I, "ring") + k]


def _ring_state():
    sizes = {"n": 2, "nd": 4, "nk": 12, "nz": 5, "lat": 10}
    slots = STATE.slots(sizes)
    I = np.zeros(I_STATE + len(STATE) + 1, dtype=np.int64)
    for k, name in enumerate(STATE.names):
        I[I_STATE + k] = slots[name][0]
    I[I_STATE + len(STATE)] = STATE.total(sizes)
    return np.zeros(STATE.total(sizes)), I, slots["ring"]


@pytest.mark.parametrize("k", [0, 5, 19])
def test_a_write_through_a_borrowed_segment_at_a_run_time_index_lands_in_s(k):
    S, I, (o, m) = _ring_state()
    assert m == 20
    assert njit(_ring_write)(S, I, k, 2.5) == 2.5  # read back in the kernel
    assert S[o + k] == 2.5 and np.count_nonzero(S) == 1  # there, only there


def test_without_the_alias_of_block_numba_drops_that_write():
    """Why rfc.law registers block's alias (docs/quirks.md): without it numba's dead-code elimination, run after
    it inlines an overload (seg is one), drops the write. If numba stops doing so, this fails, and the quirk's
    entry can say so."""
    key = ("block", "rfc.law")
    saved = ir_utils.alias_func_extensions.pop(key)
    try:
        S, I, (o, m) = _ring_state()
        got = njit(_ring_write)(S, I, 5, 2.5)
    finally:
        ir_utils.alias_func_extensions[key] = saved
    assert got == 0.0 and not S.any()


@njit
def _borrowed(a, S, I, k, v):
    """borrow(a): its shape, strides and first entry's address; a write through borrow(S) at a run-time index
    (the view not used after it, an inlined overload in the kernel: the case of numba's dead-code elimination),
    read back through S."""
    b = borrow(a)
    same = b.ctypes.data == a.ctypes.data and b.shape == a.shape and b.strides == a.strides
    w = borrow(S)
    w[k] = v
    return same, S[soff(I, "ring") - soff(I, "ring") + k]


@pytest.mark.parametrize("order", ["C", "F"])
def test_borrow_is_the_array_itself_and_writes_through_it_land(order):
    a = np.asfortranarray(np.arange(12.0).reshape(3, 4)) if order == "F" else np.arange(12.0).reshape(3, 4)
    S, I, _ = _ring_state()
    same, back = _borrowed(a, S, I, 7, -3.5)
    assert same
    assert back == -3.5 and S[7] == -3.5 and np.count_nonzero(S) == 1


def _projection_inputs(seed, n, nk):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=2) * 0.3
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    Jr = rng.normal(size=(3, n))
    Jw = rng.normal(size=(3, n))
    idx_k = np.sort(rng.choice(36, size=nk, replace=False)).astype(np.int64)
    M = rng.normal(size=(nk, nk))
    L = M @ M.T + nk * np.eye(nk)
    return x, R, Jr, Jw, idx_k, L, rng


@pytest.mark.parametrize("seed, n, nk", [(0, 2, 12), (1, 6, 36), (2, 3, 20)])
def test_the_step_kernel_projection_equals_the_allocating_one_bit_for_bit(seed, n, nk):
    x, R, Jr, Jw, idx_k, L, rng = _projection_inputs(seed, n, nk)
    A1 = np.empty((nk, 2, n))
    _jacobian_basis(x, R, Jr, Jw, idx_k, np.empty((3, 4)), np.empty((2, nk)), A1)
    A2 = np.full((nk, 2, n), np.nan)  # every entry must be written
    _jacobian_basis_w(x, R, Jr, Jw, idx_k, np.empty((3, 4)), np.empty((2, nk)), A2, np.full(n, np.nan))
    assert np.array_equal(A1, A2)
    theta0 = rng.normal(size=nk)
    moved_any = False
    for trial in range(6):  # θ far from θ0 (the projection acts) and near it (it does not)
        theta = theta0 + rng.normal(size=nk) * (2.0 if trial % 2 else 0.01)
        t1, t2 = theta.copy(), theta.copy()
        m1 = _project_jacobian(t1, theta0, A1, L, 0.1, 6, 1.5 if trial < 3 else 0.0)
        m2 = _project_jacobian_w(t2, theta0, A1, L, 0.1, 6, 1.5 if trial < 3 else 0.0, np.full((2, n), np.nan),
                                 np.empty((n, 2)), np.empty((nk, 3)), np.empty(nk), np.empty(nk))
        assert m1 == m2
        assert np.array_equal(t1, t2)
        moved_any |= bool(m1)
    assert moved_any  # the comparison covered the projection's steps, not only its early return


@pytest.mark.parametrize("nk", [12, 36])
def test_the_eigen_step_into_a_given_vector_is_l_times_grad_as_numba_matmul(nk):
    rng = np.random.default_rng(nk)
    M = rng.normal(size=(nk, nk))
    L = M @ M.T + np.eye(nk)
    B = rng.normal(size=(nk, 3))
    t1 = rng.normal(size=nk)
    t2 = t1.copy()
    g1, g2, Lg = np.empty(nk), np.empty(nk), np.full(nk, np.nan)
    assert _eigen_step(t1, B, L, g1, 0.6, 0.8, 0.3, 1.0) == _eigen_step_w(t2, B, L, g2, Lg, 0.6, 0.8, 0.3, 1.0)
    assert np.array_equal(t1, t2)
    assert np.array_equal(Lg, _matmul(L, g2))


@njit
def _matmul(L, g):
    return L @ g


@pytest.mark.parametrize("seed, n", [(3, 2), (4, 6)])
def test_the_step_conditioning_with_its_work_equals_the_allocating_one(seed, n):
    x, R, Jr, Jw, idx_k, _, rng = _projection_inputs(seed, n, 12)
    full = rng.normal(size=36)
    dthk = rng.normal(size=12)
    a = _step_conditioning(x, R, Jr, Jw, full, idx_k, dthk, 0.01)
    b = _step_conditioning_w(x, R, Jr, Jw, full, idx_k, dthk, 0.01, np.full(36, np.nan), np.full((2, n), np.nan))
    assert a == b and 0.0 < a <= 1.0
