"""rfc.native's fused calls of the compiled loop (rfc_sense, rfc_regressors, rfc_advance_sense) equal the
Pinocchio Python API's calls they fuse, exactly (the same instantiations of libpinocchio_default, the same
order), for the paper's SCARA and the UR5 at 50 random states, rfc_regressors also where it leaves them in
place (rfc.native.regressor_buffers); rfc_advance_sense's Euler step is
rfc.plants._euler's, bit for bit, and a step over sim.max_joint_speed or to a non-finite state returns 1
without sensing; a bad frame id is refused (-2). Skipped only without the native build."""

from __future__ import annotations

import ctypes as C
import warnings

import numpy as np
import pinocchio as pin
import pytest

from rfc import config, native
from rfc.experiments import PAPER_TOML
from rfc.plants import _euler
from rfc.setup import build

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_D = C.POINTER(C.c_double)


def _p(a):
    assert a.dtype == np.float64 and a.flags.c_contiguous
    return a.ctypes.data_as(_D)


@pytest.fixture(scope="module", params=[PAPER_TOML, PAPER_TOML.with_name("ur5.toml")], ids=["scara", "ur5"])
def arm(request):
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        lib = native.load()
    if lib is None:
        pytest.skip("the native library is unavailable")
    s = build(config.load(request.param))
    return lib, s, native.NativeModel(s.plant.model), native.NativeModel(s.known.model)


def _states(robot, n=50, seed=3):
    rng = np.random.default_rng(seed)
    eff = np.where(np.isfinite(robot.effort_limit) & (robot.effort_limit > 0), robot.effort_limit, 10.0)
    for _ in range(n):
        q, v, _, a = robot.random_state(rng)
        yield q, v, rng.uniform(-eff, eff), a, rng.normal(size=robot.nv)


def _python_sense(s, q, v):
    pm, pd, tip = s.plant.model, s.plant.model.createData(), s.plant.flange_id
    km, kd, fl = s.known.model, s.known.model.createData(), s.known.flange_id
    pin.forwardKinematics(pm, pd, q, v)
    pin.updateFramePlacement(pm, pd, tip)
    vel = pin.getFrameVelocity(pm, pd, tip, LWA).linear
    J = pin.computeFrameJacobian(km, kd, q, fl, LWA)
    return pd.oMf[tip].translation.copy(), vel.copy(), J.copy(), kd.oMf[fl].homogeneous.copy()


def test_sense_and_regressors_equal_python(arm):
    lib, s, hp, hk = arm
    n, tip, fl = s.known.nv, s.plant.flange_id, s.known.flange_id
    km, kd = s.known.model, s.known.model.createData()
    ncol = 10 * (km.njoints - 1)
    pos, vel, J, H = np.empty(3), np.empty(3), np.empty((6, n)), np.empty((4, 4))
    Y1, Y2 = np.empty((n, ncol)), np.empty((n, ncol))
    for q, v, _, a, vb in _states(s.known):
        assert lib.rfc_sense(hp.handle, hk.handle, _p(q), _p(v), tip, fl, _p(pos), _p(vel), _p(J), _p(H)) == 0
        for got, want, what in zip((pos, vel, J, H), _python_sense(s, q, v), ("tip", "tip velocity", "J", "pose")):
            np.testing.assert_array_equal(got, want, err_msg=what)
        assert lib.rfc_regressors(hk.handle, _p(q), _p(v), _p(vb), _p(a), _p(Y1), _p(Y2)) == 0
        np.testing.assert_array_equal(Y1, pin.computeJointTorqueRegressor(km, kd, q, v, a))
        np.testing.assert_array_equal(Y2, pin.computeJointTorqueRegressor(km, kd, q, vb, a))
        assert not np.array_equal(Y1, Y2)  # two velocities, two regressors
        # with NULL outputs both stay in the handle: the compiled loop reads them there (Fortran-order views)
        B1, B2 = native.regressor_buffers(hk)
        assert B1.shape == B2.shape == Y1.shape and B1.flags.f_contiguous and not B1.flags.c_contiguous or n == 1
        assert lib.rfc_regressors(hk.handle, _p(q), _p(vb), _p(v), _p(a), None, None) == 0  # swapped
        np.testing.assert_array_equal(B1, Y2)
        np.testing.assert_array_equal(B2, Y1)


def test_advance_sense_is_aba_euler_then_sense(arm):
    lib, s, hp, hk = arm
    n, tip, fl = s.known.nv, s.plant.flange_id, s.known.flange_id
    pm, pd = s.plant.model, s.plant.model.createData()
    dt = 1e-3
    pos, vel, J, H, acc = np.empty(3), np.empty(3), np.empty((6, n)), np.empty((4, 4)), np.empty(n)
    for q, v, tau, _, _ in _states(s.plant, seed=4):
        qc, vc = q.copy(), v.copy()
        rc = lib.rfc_advance_sense(hp.handle, hk.handle, _p(qc), _p(vc), _p(tau), dt, 1e9, _p(acc), tip, fl,
                                   _p(pos), _p(vel), _p(J), _p(H))
        assert rc == 0
        a = pin.aba(pm, pd, q, v, tau)
        np.testing.assert_array_equal(acc, a)
        qp, vp = q.copy(), v.copy()
        assert _euler(qp, vp, a, dt, 1e9)
        np.testing.assert_array_equal(qc, qp)
        np.testing.assert_array_equal(vc, vp)
        for got, want, what in zip((pos, vel, J, H), _python_sense(s, qp, vp), ("tip", "tip velocity", "J", "pose")):
            np.testing.assert_array_equal(got, want, err_msg=what)


def test_advance_sense_reports_a_divergence_and_bad_frames(arm):
    lib, s, hp, hk = arm
    n, tip, fl = s.known.nv, s.plant.flange_id, s.known.flange_id
    q, v, tau, _, _ = next(_states(s.plant, seed=5))
    pos, vel, J, H, acc = np.full(3, 7.0), np.empty(3), np.empty((6, n)), np.empty((4, 4)), np.empty(n)
    args = (_p(acc), tip, fl, _p(pos), _p(vel), _p(J), _p(H))
    qc, vc = q.copy(), v.copy()
    assert lib.rfc_advance_sense(hp.handle, hk.handle, _p(qc), _p(vc), _p(tau), 1e-3, 1e-9, *args) == 1  # too fast
    qp, vp = q.copy(), v.copy()
    assert not _euler(qp, vp, acc, 1e-3, 1e-9)  # the same verdict and the same (stepped) state
    np.testing.assert_array_equal(qc, qp)
    assert np.all(pos == 7.0)  # no sense after a diverged step
    qn = q.copy()
    qn[0] = np.nan
    assert lib.rfc_advance_sense(hp.handle, hk.handle, _p(qn), _p(v.copy()), _p(tau), 1e-3, 1e9, *args) == 1
    bad = hk.nframes
    assert lib.rfc_sense(hp.handle, hk.handle, _p(q), _p(v), tip, bad, _p(pos), _p(vel), _p(J), _p(H)) == -2
    assert lib.rfc_sense(hp.handle, hk.handle, _p(q), _p(v), -1, fl, _p(pos), _p(vel), _p(J), _p(H)) == -2


def test_the_kernel_arguments_are_typed_once(arm):
    """rfc.compiled's C-function arguments carry their numba type and address, made once: numba's typeof of
    the protocol would build a new FunctionType at every kernel call (about 10 µs an argument)."""
    import numba

    from rfc import compiled

    lib = arm[0]
    fns = compiled.c_functions()
    for f, name in zip(fns, ("rfc_sense", "rfc_regressors", "rfc_advance_sense")):
        assert numba.typeof(f) is numba.typeof(f) is f._ftype
        assert f._ftype.check_signature(f.signature())
        assert f.__wrapper_address__() == C.cast(getattr(lib, name), C.c_void_p).value
