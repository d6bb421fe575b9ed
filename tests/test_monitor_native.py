"""The monitor's mass matrices in one native call (rfc.native crba_batch) equal Pinocchio's Python CRBA.

The Python path (one ``pinocchio.crba`` per logged row) stays the reference: for the paper's SCARA
plant and the UR5 plant (with their true tools, as rfc.setup.build makes them) at 200 random states the
upper triangles agree to 1e-12 relative (measured: bit for bit, the same instantiation of the wheel's
library); so do the kinetic energies and V of a short run's summary computed on either path.
"""

from __future__ import annotations

import warnings

import numpy as np
import pinocchio as pin
import pytest

from rfc import config, native
from rfc.experiments import PAPER_TOML
from rfc.monitor import kinetic_energies, lyapunov, mass_matrices
from rfc.setup import build

RTOL = 1e-12


def _lib_or_skip():
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        lib = native.load()
    if lib is None:
        pytest.skip("the native library is unavailable")


@pytest.mark.parametrize("toml", [PAPER_TOML, PAPER_TOML.with_name("ur5.toml")], ids=["scara", "ur5"])
def test_native_mass_matrices_equal_pinocchio(toml):
    _lib_or_skip()
    plant = build(config.load(toml)).plant
    rng = np.random.default_rng(3)
    pin.seed(3)
    q = np.array([pin.randomConfiguration(plant.model) for _ in range(200)])
    ref = mass_matrices(plant, q, native=False)
    got = mass_matrices(plant, q, native=True)
    iu = np.triu_indices(plant.nv)
    a, b = ref[:, iu[0], iu[1]], got[:, iu[0], iu[1]]
    assert got.shape == ref.shape == (200, plant.nv, plant.nv)
    assert np.allclose(a, b, rtol=RTOL, atol=0.0)
    # and against the symmetric M of RobotModel.mass_matrix, row by row (an independent call)
    for i in range(0, 200, 20):
        assert np.allclose(got[i][iu], plant.mass_matrix(q[i])[iu], rtol=RTOL, atol=0.0)
    s = rng.normal(size=(200, plant.nv))
    e_ref, e_nat = np.empty(200), np.empty(200)
    kinetic_energies(ref, s, e_ref)
    kinetic_energies(got, s, e_nat)
    direct = 0.5 * np.einsum("ni,nij,nj->n", s, np.array([plant.mass_matrix(x) for x in q]), s)
    assert np.allclose(e_nat, e_ref, rtol=RTOL, atol=0.0) and np.allclose(e_nat, direct, rtol=1e-10, atol=0.0)


def test_native_mass_matrices_refuse_a_wrong_shape():
    _lib_or_skip()
    plant = build(config.load(PAPER_TOML)).plant
    with pytest.raises(ValueError, match=r"q must have shape \(n, 2\)"):
        native.NativeModel(plant.model).crba_batch(np.zeros((3, 5)))
    assert mass_matrices(plant, np.zeros((0, plant.nq)), native=True).shape == (0, plant.nv, plant.nv)


def test_lyapunov_is_the_same_on_both_paths(monkeypatch):
    _lib_or_skip()
    from rfc import monitor
    from rfc.simulation import simulate

    cfg = config.load(PAPER_TOML)
    result = simulate(build(cfg), duration=1.5)
    V_nat, T_nat = lyapunov(result)  # rfc.native is loaded: the default takes the native path
    assert native.loaded() is not None
    seen = []
    orig = monitor._mass_matrices_python
    monkeypatch.setattr(monitor, "_mass_matrices_python", lambda r, q: seen.append(1) or orig(r, q))
    monkeypatch.setattr(native, "loaded", lambda: None)  # as in a process that never loaded it
    V_py, T_py = lyapunov(result)
    assert seen, "the Python path did not run"
    assert np.allclose(V_nat, V_py, rtol=RTOL, atol=0.0) and np.allclose(T_nat, T_py, rtol=RTOL, atol=0.0)


@pytest.mark.parametrize("diagonal", [True, False])
def test_quadratic_rows_kernel_equals_numpy(diagonal):
    from rfc.monitor import _quadratic_rows, _quadratic_rows_numpy

    rng = np.random.default_rng(5)
    d = rng.normal(size=(5000, 12)) * rng.lognormal(size=(5000, 1))
    B = rng.normal(size=(12, 12))
    A = np.diag(rng.uniform(0.1, 3.0, 12)) if diagonal else B @ B.T + np.eye(12)
    got, ref = _quadratic_rows(d, A), _quadratic_rows_numpy(d, A)
    assert np.allclose(got, ref, rtol=1e-12, atol=0.0)
    direct = np.array([x @ A @ x for x in d[:50]])  # an independent evaluation
    assert np.allclose(got[:50], direct, rtol=1e-12, atol=0.0)
    assert _quadratic_rows(np.zeros((0, 12)), A).shape == (0,)
    assert np.array_equal(_quadratic_rows(d[:, :3][:, ::-1], A[:3, :3]), _quadratic_rows(d[:, 2::-1].copy(), A[:3, :3]))
