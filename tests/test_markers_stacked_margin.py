"""Issue #18: adaptation.stacked_margin = ε_s of the stacked law's Jacobian projection (rfc.markers.MarkerProjection.
stacked): its range check, "auto" = the value before the key (STACKED_MARGIN × jacobian_margin) bit for bit, the value
reaching the projection and the compiled kernel, and the projection's property λ_min(sym(Ĵ Ĵ₀⁺)) ≥ ε_s computed
independently (numpy's eigvalsh of the stacked Ĵ against the nominal's pseudo-inverse)."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

from rfc.config import validate
from rfc.errors import ConfigError

EXAMPLE = Path(__file__).resolve().parent.parent / "rfc" / "experiments" / "ur5_markers.toml"


def _raw(**adaptation):
    raw = tomllib.loads(EXAMPLE.read_text())
    raw.setdefault("adaptation", {}).update(adaptation)
    return raw


def test_the_key_is_range_checked():
    for value in (-0.1, 1.0, 2.0, float("nan"), "half"):
        with pytest.raises(ConfigError, match="adaptation.stacked_margin"):
            validate(_raw(stacked_margin=value))
    assert validate(_raw())["adaptation"]["stacked_margin"] == "auto"


def test_one_feature_point_refuses_a_value():
    from rfc.setup import build

    one = _raw(stacked_margin=0.1)
    del one["tool"]["true_markers"], one["tool"]["nominal_markers"]
    with pytest.raises(ConfigError, match="adaptation.stacked_margin.*one feature point"):
        build(validate(one))
    one["adaptation"]["stacked_margin"] = "auto"
    build(validate(one))  # the default is accepted


def test_auto_is_the_old_value_and_a_number_reaches_the_kernel():
    from rfc.law_m import PAR_M, pack
    from rfc.markers import STACKED_MARGIN
    from rfc.setup import build

    auto = build(validate(_raw())).controller
    assert auto.projection.stacked_margin == STACKED_MARGIN * auto.projection.eps  # 0.2 x 0.1, as before the key
    c = build(validate(_raw(stacked_margin=0.1))).controller
    assert c.projection.stacked_margin == 0.1
    assert c.projection.eps == auto.projection.eps  # the per-feature margin untouched
    off = build(validate(_raw(stacked_margin=0.0))).controller
    assert off.projection.stacked_margin == 0.0
    # what the compiled law is given
    P = pack(c)[0]
    assert float(PAR_M.unpack(P)["stacked_margin"][0]) == 0.1


def test_the_projection_holds_the_margin():
    """A θ̂_k that puts the stacked λ_min below ε_s is moved onto ε_s (to the projection's tolerance), and one above
    it is left alone: λ_min recomputed here from Ĵ = Σ θ_i A_i and the nominal Ĵ₀'s pseudo-inverse."""
    from rfc.markers import gamma_basis
    from rfc.setup import build

    s = build(validate(_raw(stacked_margin=0.1)))
    c, kin = s.controller, s.controller.kin
    pr = c.projection
    q = np.asarray(s.q0, float)
    x = np.asarray(c.trajectory.centre, float).reshape(-1)
    r, R, Jr, Jw = s.known.kinematics(q)
    Gam = gamma_basis(R, Jr, Jw)
    A = np.concatenate([kin.jacobian_basis_rows(x, Gam, a) for a in range(kin.m)], axis=1)
    J0 = np.tensordot(pr.theta_k0, A, axes=1)

    def lam_min(th):
        M = np.tensordot(th, A, axes=1) @ np.linalg.pinv(J0)
        return float(np.linalg.eigvalsh(0.5 * (M + M.T))[0])

    assert lam_min(pr.theta_k0) == pytest.approx(1.0, abs=1e-9)  # the nominal itself: sym(I)
    rng = np.random.default_rng(18)
    moved = 0
    for _ in range(20):
        th = pr.theta_k0 * (1.0 + 0.6 * rng.standard_normal(pr.theta_k0.shape))
        before = lam_min(th)
        out = th.copy()
        did = pr.stacked(out, kin, x, Gam)
        if before >= 0.1:
            assert not did and np.array_equal(out, th)
        else:
            assert did
            moved += 1
            assert lam_min(out) == pytest.approx(0.1, abs=1e-8)  # onto the set's boundary (the nearest point)
    assert moved >= 5
