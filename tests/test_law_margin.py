"""The projection's margin λ_min(sym(Ĵ Ĵ₀⁺)) in the law's diagnostics (issue #19, branch step19d): control_core
computes Ĵ₀ and λ_min only when integrate_estimates reads them (the θ̂_k projection on, without a ceiling E; with
one, the projection computes its own Ĵ₀ at every seen step), NaN otherwise; nothing else of the step changes."""

import numpy as np
import pytest

from rfc import law
from rfc.experiments import paper_config
from rfc.regressors import jacobian_estimate
from rfc.setup import build
from rfc.simulation import simulate


@pytest.fixture(scope="module")
def state():
    """The controller after 3 s of the paper run (the tip in view): P, I and a copy of S."""
    setup = build(paper_config())
    res = simulate(setup, duration=3.0)
    assert res.log["seen"][-1] == 1.0
    P, I, S = setup.controller.kernel_inputs()[:3]
    return P.copy(), I, S.copy()


def _core(P, I, S):
    """control_core on the state S holds after a step (its x̂, R_F, J, θ̂): the outputs and the diagnostics."""
    f = lambda name: law.seg(S, I, name).copy()  # noqa: E731
    n, nk, nz = law.dim(I, "n"), law.dim(I, "nk"), law.dim(I, "nz")
    J6 = f("J6").reshape(6, n)
    out = {k: np.zeros(m) for k, m in (("qr_d", n), ("tau_a", n), ("dthk", nk), ("dthz", nz))}
    diag = np.zeros(law.N_DIAG)
    W = np.zeros(38 + 12 * n + 3 * nk)
    meas = f("meas")
    st = law.control_core(P, law.dim(I, "n_reg"), law.dim(I, "n_E"), f("xv"), f("qd"), f("r"), f("rot").reshape(3, 3),
                          J6[:3].copy(), J6[3:].copy(), True, meas[:2].copy(), meas[2:].copy(), f("thk_full"),
                          f("thz_full"), law.mat(P, I, "thk0_full").copy(), law.ivec(I, "idx_k"),
                          law.ivec(I, "idx_z"), law.mat(P, I, "L_k").reshape(nk, nk).copy(),
                          law.mat(P, I, "L_z").reshape(nz, nz).copy(), law.par(P, "alpha_r"), out["qr_d"],
                          out["tau_a"], out["dthk"], out["dthz"], diag, W, 1.0)
    assert st == law.STATUS_OK
    return out, diag, (f("meas")[:2], f("rot").reshape(3, 3), J6, f("thk_full"), law.mat(P, I, "thk0_full").copy())


def test_the_margin_is_computed_only_without_a_ceiling_and_nothing_else_changes(state):
    P, I, S = state
    ceiling = law.PAR.offset["proj_ceiling"]
    assert P[ceiling] > 0.0  # the paper run's "auto" ceiling E
    out_e, diag_e, (x, R, J6, thk, thk0) = _core(P, I, S)
    P0 = P.copy()
    P0[ceiling] = 0.0
    out_0, diag_0, _ = _core(P0, I, S)
    assert np.isnan(diag_e[law.D_LMIN])
    lam = diag_0[law.D_LMIN]
    assert np.isfinite(lam)
    # λ_min(sym(Ĵ Ĵ₀ᵀ (Ĵ₀ Ĵ₀ᵀ)⁻¹)), independently
    J, J0 = np.zeros((2, J6.shape[1])), np.zeros((2, J6.shape[1]))
    jacobian_estimate(x, R, J6[:3].copy(), J6[3:].copy(), thk, J)
    jacobian_estimate(x, R, J6[:3].copy(), J6[3:].copy(), thk0, J0)
    M = J @ J0.T @ np.linalg.inv(J0 @ J0.T)
    np.testing.assert_allclose(lam, np.linalg.eigvalsh(0.5 * (M + M.T))[0], rtol=1e-10, atol=1e-12)
    # every other output the same, bit for bit
    for k in out_e:
        np.testing.assert_array_equal(out_e[k], out_0[k], err_msg=k)
    others = np.arange(law.N_DIAG) != law.D_LMIN
    np.testing.assert_array_equal(diag_e[others], diag_0[others])
