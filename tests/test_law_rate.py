"""The rate bound's magnitudes s_i computed once (issue #19: the law's step; rfc.adaptation.rate_magnitudes,
packed into P's ``rate_s`` by rfc.controller, read by rfc.adaptation._rate_factor_s in rfc.law's step).

The step used to recompute s_i from θ̂_k(0) at every seen step (rfc.adaptation._rate_factor); the packed form must
give the very same ρ, bit for bit, on every camera (the pixel camera's floor of π₃'s entries included), and the
packed vector must be the magnitudes of θ̂_k(0) as the kernel read it (the embedded θ̂_k(0) at idx_k).
"""

import numpy as np
import pytest

from rfc import law
from rfc.adaptation import _rate_factor, _rate_factor_s, kinematic_magnitudes, rate_magnitudes
from rfc.experiments import paper_config
from rfc.setup import build


@pytest.mark.parametrize("scale", [1.0, 64.0, 0.37])
def test_the_packed_magnitudes_give_the_same_factor_bit_for_bit(scale):
    rng = np.random.default_rng(7)
    below = 0
    for _ in range(400):
        nk = int(rng.integers(1, 14))
        idx = np.sort(rng.choice(36, nk, replace=False))
        th0 = rng.standard_normal(nk) * 10.0 ** rng.uniform(-3, 2, nk)
        if rng.random() < 0.1:
            th0[:] = 0.0  # every magnitude 1
        dth = rng.standard_normal(nk) * 10.0 ** rng.uniform(-2, 3)
        rbar = float(rng.choice([0.0, -1.0, rng.uniform(0.1, 50.0)]))
        rho = _rate_factor(dth, th0, rbar, idx, scale)
        assert _rate_factor_s(dth, rate_magnitudes(th0, idx, scale), rbar) == rho  # ==: the same bits
        below += rho < 1.0
    assert below > 50  # the bound acted in many draws (not only the trivial ρ = 1)


def test_the_magnitudes_are_the_scaled_forms_and_not_reciprocals():
    th0 = np.array([2.0, -0.001, 0.5, 0.0])
    idx = np.array([0, 5, 24, 30])  # the last two in π₃'s depth row
    s = rate_magnitudes(th0, idx, 64.0)
    np.testing.assert_array_equal(s, kinematic_magnitudes(th0, idx >= 24, 64.0))
    assert s.tolist() == [2.0, 0.05 * 2.0, 0.5, 0.05 * 2.0 / 64.0]
    np.testing.assert_array_equal(rate_magnitudes(np.zeros(3), np.arange(3), 1.0), np.ones(3))


def test_the_controller_packs_the_magnitudes_of_its_own_theta_k0():
    ctrl = build(paper_config()).controller
    P, I = ctrl._P, ctrl._I
    o = int(I[law.I_PMAT + law.PMAT.names.index("rate_s")])
    nk = len(ctrl.kin.idx_k)
    assert int(I[law.I_PMAT + law.PMAT.names.index("rate_s") + 1]) - o == nk
    idx = np.asarray(ctrl.kin.idx_k)
    expect = kinematic_magnitudes(ctrl.kin.embed_k(ctrl.theta_k0)[idx], idx >= 24, ctrl.image_scale)
    np.testing.assert_array_equal(P[o:o + nk], expect)
    assert np.all(P[o:o + nk] > 0.0)
