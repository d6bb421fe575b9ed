"""RobotModel.mass_matrix: exact, symmetric and fresh (the monitor's hot path)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest


@pytest.fixture(params=["scara", "ur5"])
def arm(request):
    return request.getfixturevalue(request.param)


def _states(arm, n, seed):
    rng = np.random.default_rng(seed)
    return [arm.random_state(rng)[0] for _ in range(n)]


def test_mass_matrix_is_the_upper_triangle_of_crba_mirrored_exactly(arm):
    d = arm.model.createData()
    for q in _states(arm, 5, seed=11):
        pin.crba(arm.model, d, q)
        U = np.triu(d.M)
        expected = U + np.triu(U, 1).T
        M = arm.mass_matrix(q)
        np.testing.assert_array_equal(M, expected)
        np.testing.assert_array_equal(M, M.T)


def test_mass_matrix_fills_the_lower_triangle_when_the_binding_leaves_it_empty(arm, monkeypatch):
    """Pinocchio's C++ CRBA writes only the upper triangle; some bindings return it as is."""
    real = pin.crba
    monkeypatch.setattr(pin, "crba", lambda model, data, q: np.triu(real(model, data, q)))
    q = _states(arm, 1, seed=12)[0]
    M = arm.mass_matrix(q)
    monkeypatch.undo()
    np.testing.assert_array_equal(M, arm.mass_matrix(q))
    assert np.all(np.linalg.eigvalsh(M) > 0)


def test_mass_matrix_result_is_fresh(arm):
    q1, q2 = _states(arm, 2, seed=13)
    M1 = arm.mass_matrix(q1)
    keep = M1.copy()
    arm.mass_matrix(q2)
    np.testing.assert_array_equal(M1, keep)
    assert not np.shares_memory(M1, arm.data.M)
