"""The vectorised Lyapunov monitor and precondition checks against the per-step
implementation they replaced (issue #8: "the monitor's V equals the old implementation's V
to round-off on a short run")."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from rfc.experiments import paper_config, with_changes
from rfc.monitor import geometric_preconditions, lyapunov, region_flags
from rfc.regions import superellipse_points, task_boundary_points
from rfc.setup import build
from rfc.simulation import simulate


@pytest.fixture(scope="module")
def short_run():
    """2 s of the paper's run: out of view, the entry at 0.64 s, the first second in view."""
    result = simulate(build(paper_config()), duration=2.0)
    seen = result.log["seen"] > 0
    assert 0 < seen.sum() < len(seen), "the run must have steps out of view and in view"
    return result


def lyapunov_per_step(result):
    """rfc.monitor.lyapunov as it was before issue #8: a Python loop over the logged steps."""
    s = result.setup
    ctrl = s.controller
    log = result.log
    n_log = len(log["t"])
    terms = np.zeros((n_log, 6))
    plant, reg, box, g, truth = s.plant, s.regions, s.box, ctrl.gains, s.truth
    for i in range(n_log):
        sh = log["s_hat"][i]
        M = plant.mass_matrix(log["q"][i])
        terms[i, 0] = 0.5 * sh @ M @ sh
        x = log["x"][i]
        PT, _ = reg.P_T(x, log["x_d"][i])
        PE, _ = reg.P_E(x)
        terms[i, 1] = g.k_p * g.alpha_x * (PT + PE)
        PC, _ = box.potential(log["r"][i])
        terms[i, 2] = g.k_p * g.alpha_r * PC * (log["fade"][i] if "fade" in log else 1.0)
    for col, key, L, th in ((3, "theta_d", ctrl.L_d, truth.theta_d), (4, "theta_k", ctrl.L_k, truth.theta_k),
                            (5, "theta_z", ctrl.L_z, truth.theta_z)):
        if not L.any():
            continue
        d = th[None, :] - log[key]
        terms[:, col] = 0.5 * np.einsum("ij,jk,ik->i", d, np.linalg.inv(L), d)
    return terms.sum(axis=1), terms


def test_V_equals_the_per_step_implementation(short_run):
    V_old, terms_old = lyapunov_per_step(short_run)
    V, terms = lyapunov(short_run)
    assert np.all(terms_old[:, 0] > 0) and np.any(terms_old[:, 1] > 0) and np.any(terms_old[:, 2] > 0), (
        "every term must be exercised")
    np.testing.assert_allclose(terms, terms_old, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(V, V_old, rtol=1e-13)


def test_V_reads_only_the_upper_triangle_of_crba(short_run, monkeypatch):
    """Pinocchio's C++ CRBA fills the upper triangle; a binding that leaves the lower one
    empty (or stale) must not change V."""
    from rfc import native

    monkeypatch.setattr(native, "loaded", lambda: None)  # the Python path (pinocchio.crba per row), not rfc.native's
    V, _ = lyapunov(short_run)
    real = pin.crba
    monkeypatch.setattr(pin, "crba", lambda model, data, q: np.triu(real(model, data, q)) + np.tril(
        np.full((model.nv, model.nv), 1e3), -1))
    V_upper, _ = lyapunov(short_run)
    np.testing.assert_array_equal(V_upper, V)


def test_V_uses_a_logged_box_centre(short_run):
    """A log with the box centre per step (the seek moves the box) puts each step's centre in P_C."""
    log = dict(short_run.log)
    box = short_run.setup.box
    centre = np.tile(box.centre, (len(log["t"]), 1))
    centre[:, 0] += np.linspace(0.0, 0.05, len(log["t"]))
    log["box_centre"] = centre
    moved = type(short_run)(short_run.setup, log, short_run.steps, 0.0)
    _, terms = lyapunov(moved)
    g = short_run.setup.controller.gains
    for i in (0, len(centre) // 2, len(centre) - 1):
        from rfc.regions import cartesian_potential
        PC = cartesian_potential(log["r"][i], centre[i], box.half, box.mask, box.N, box.Ps, np.empty(3))
        assert terms[i, 2] == pytest.approx(g.k_p * g.alpha_r * PC * log["fade"][i], rel=1e-14, abs=1e-300)
    assert not np.allclose(terms[:, 2], lyapunov(short_run)[1][:, 2])


def test_region_flags_equal_the_per_step_tests(short_run):
    s, log = short_run.setup, short_run.log
    reg, box = s.regions, s.box
    x, seen = log["x"], log["seen"] > 0
    in_ref = np.array([seen[i] and reg.f_Er(x[i]) <= 0.0 for i in range(len(x))], dtype=bool)
    in_box = np.array([box.contains(r) for r in log["r"]], dtype=bool)
    in_ext = np.array([seen[i] and reg.f_E(x[i]) < 0.0 for i in range(len(x))], dtype=bool)
    got = region_flags(short_run)
    for a, b in zip(got, (in_ref, in_box, in_ext)):
        np.testing.assert_array_equal(a, b)
    assert in_ref.any() and (~in_ref).any() and in_ext.any() and (~in_box).any(), "both values of each flag"


def _geometric_per_step(setup):
    """P0 and P1 of rfc.monitor.geometric_preconditions as they were: point by point."""
    from rfc.monitor import desired_positions

    reg = setup.regions
    xds = desired_positions(setup.trajectory)
    p0 = all(max(reg.f_E(p) for p in task_boundary_points(xd, reg.xb_plus, reg.xb_minus, 64)) < 0.0 for xd in xds)
    ref = superellipse_points(reg.x_E, reg.kappa * reg.a, reg.n_E, 128)
    p1 = all(max(reg.f_T(p, xd) for p in ref) <= 0.0 for xd in xds)
    return {"P0": bool(p0), "P1": bool(p1)}


@pytest.mark.parametrize("changes", [
    {},
    {"regions": {"xb_plus": [4.99, 4.9], "xb_minus": [1.0, -1.9]}},  # P0 fails
    {"regions": {"kappa": 0.95}},  # the reference region reaches outside the task region: P1 fails
])
def test_geometric_preconditions_equal_the_point_by_point_ones(changes):
    s = build(with_changes(paper_config(), changes))
    got = geometric_preconditions(s)
    want = _geometric_per_step(s)
    assert {k: got[k] for k in want} == want
    if changes:
        assert not (want["P0"] and want["P1"]), "this case must make P0 or P1 false"
