"""Issue #18: the mirror guard of the stacked law's kinematic adaptation (adaptation.mirror_guard = δ; rfc.markers):
θ̂˙_k and θ̂˙_z scaled by ρ = smoothstep((A/A_d)/δ), A and A_d the signed areas of the seen and the desired image
triangle of markers 1 → 2 → 3. Its range check, its formula, the kernel against the reference through a flip of the
image, and that it scales the two rates and nothing else."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

from rfc.config import load, validate
from rfc.errors import ConfigError

EXAMPLE = Path(__file__).resolve().parent.parent / "rfc" / "experiments" / "ur5_markers.toml"


def _shoelace(p):
    """Signed area of a polygon (rows: points) by the shoelace formula: an independent computation."""
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def test_the_key_is_range_checked_and_off_by_default():
    raw = tomllib.loads(EXAMPLE.read_text())
    for value in (-0.1, 1.5, float("nan")):
        bad = copy.deepcopy(raw)
        bad.setdefault("adaptation", {})["mirror_guard"] = value
        with pytest.raises(ConfigError, match="adaptation.mirror_guard"):
            validate(bad)
    assert validate(copy.deepcopy(raw))["adaptation"]["mirror_guard"] == 0.0
    from rfc.setup import build

    one = copy.deepcopy(raw)  # one feature point: refused at the build (the guard reads markers 1, 2, 3)
    del one["tool"]["true_markers"], one["tool"]["nominal_markers"]
    one.setdefault("adaptation", {})["mirror_guard"] = 0.2
    with pytest.raises(ConfigError, match="adaptation.mirror_guard.*one feature point"):
        build(validate(one))


def test_two_markers_are_refused():
    from rfc.setup import build

    c = build(load(EXAMPLE)).controller
    c.m = 2  # the check reads m only
    with pytest.raises(ConfigError, match=r"adaptation.mirror_guard.*m = 2 < 3"):
        c.set_mirror_guard(0.2)
    c.m = 3
    for bad in (-0.5, 2.0, float("inf")):
        with pytest.raises(ConfigError, match="adaptation.mirror_guard"):
            c.set_mirror_guard(bad)


def test_rho_is_the_formula():
    from rfc.law_m import _mirror_factor
    from rfc.markers import mirror_factor, signed_area

    rng = np.random.default_rng(18)
    xd = np.array([0.3, -0.3, 1.5, -0.2, 0.9, 1.4, 7.0, 7.0])  # a 4th marker: not read
    Ad = _shoelace(xd[:6].reshape(3, 2))
    assert Ad > 0 and signed_area(xd) == pytest.approx(Ad, rel=1e-14)
    seen = np.ones(4, np.int64)
    n_mid = 0
    for _ in range(400):
        x = xd + rng.normal(0.0, 1.2, 8)
        for delta in (0.2, 0.7, 1.0):
            s = (_shoelace(x[:6].reshape(3, 2)) / Ad) / delta
            want = 1.0 if s >= 1 else (0.0 if s <= 0 else 3 * s**2 - 2 * s**3)
            n_mid += 0.0 < want < 1.0
            assert mirror_factor(x, xd, seen, delta) == pytest.approx(want, abs=1e-12)
            assert _mirror_factor(x, xd, seen, delta) == pytest.approx(want, abs=1e-12)
    assert n_mid > 50  # the smooth part is sampled, not only 0 and 1
    mirrored = xd.copy()
    mirrored[0::2] *= -1.0  # x_h → −x_h: the same triangle seen mirrored
    assert mirror_factor(mirrored, xd, seen, 0.2) == 0.0
    assert mirror_factor(xd, xd, seen, 0.2) == 1.0
    for miss in range(3):  # one of markers 1, 2, 3 not seen: ρ = 1
        s2 = seen.copy()
        s2[miss] = 0
        assert mirror_factor(mirrored, xd, s2, 0.2) == 1.0 and _mirror_factor(mirrored, xd, s2, 0.2) == 1.0
    s2 = seen.copy()
    s2[3] = 0  # the 4th marker does not matter
    assert mirror_factor(mirrored, xd, s2, 0.2) == 0.0
    assert mirror_factor(mirrored, xd, seen, 0.0) == 1.0  # off
    # continuous in x: ρ across the flip of marker 3 through the line of markers 1, 2
    ts = np.linspace(0.0, 1.0, 2001)
    p3 = xd[4:6]
    foot = xd[0:2] + np.dot(p3 - xd[0:2], xd[2:4] - xd[0:2]) / np.sum((xd[2:4] - xd[0:2]) ** 2) * (xd[2:4] - xd[0:2])
    rhos = []
    for t in ts:
        x = xd.copy()
        x[4:6] = p3 + 2.0 * t * (foot - p3)  # t = 0.5: collinear, t = 1: mirrored across the line
        rhos.append(mirror_factor(x, xd, seen, 0.2))
    rhos = np.array(rhos)
    assert rhos[0] == 1.0 and rhos[-1] == 0.0 and np.max(np.abs(np.diff(rhos))) < 0.01
    assert np.all(np.diff(rhos) <= 0.0)  # monotone through the flip


def _flip_steps(delta, reference, projection=True, steps=400):
    """The example's controller from its start pose with all three markers measured, marker 3's image moving across
    the line of markers 1 and 2 (the pattern turning over): (records per step, ρ per step, the controller)."""
    from rfc.setup import build

    cfg = load(EXAMPLE)
    cfg["adaptation"]["mirror_guard"] = delta
    s = build(cfg)
    c = s.controller
    if not projection:
        c.projection = None
    c.reference = reference
    c.reset()
    c._v["confidence"][0] = c.T_c + c.T_w  # w = 1
    c._v["clock"][0] = 1.0
    xd = np.asarray(s.trajectory.centre, float).reshape(-1)
    q, qd = np.asarray(s.q0, float).copy(), 0.05 * np.cos(np.arange(c.n))  # q̇ ≠ 0: Y_k ≠ 0
    base = xd + np.array([0.4, -0.3, 0.2, 0.1, -0.3, 0.2])
    p1, p2, p3 = base[0:2], base[2:4], base[4:6]
    d = p2 - p1
    foot = p1 + np.dot(p3 - p1, d) / np.dot(d, d) * d
    seen = np.ones(3, np.int64)
    rows, rho = [], []
    for k in range(steps):
        x = base.copy()
        x[4:6] = p3 + 2.0 * (k / (steps - 1)) * (foot - p3)
        meas = np.concatenate([x, np.zeros(6)])
        meas[10:12] = 2.0 * (foot - p3) / ((steps - 1) * c.dt)  # ẋ_3 of the motion (θ̂˙_z reads it)
        tau = c.step_markers(k * c.dt, q, qd, meas, seen).copy()
        rows.append(np.concatenate([tau, c.records]))
        rho.append(float(c._v["adapt_factor"][0]))
    return np.array(rows), np.array(rho), c


def test_the_kernel_gives_the_reference_through_a_flip():
    """Projection off: through the collinear image the projection's iterations amplify round-off (the law without the
    guard gives kernel and reference 3e-6 apart there, with or without it); without the projection they agree to
    6e-14 (measured), and the guard's ρ takes its three branches."""
    a, rho_a, ca = _flip_steps(0.2, reference=False, projection=False)
    b, rho_b, cb = _flip_steps(0.2, reference=True, projection=False)
    assert ca.uses_kernel() and not cb.uses_kernel()
    assert rho_b[0] == 1.0 and rho_b[-1] == 0.0 and ((rho_b > 0) & (rho_b < 1)).sum() > 5  # every branch of ρ
    np.testing.assert_allclose(rho_a, rho_b, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    ok = ~np.isnan(b)
    scale = np.where(ok, np.abs(b), 0.0).max(axis=0)
    np.testing.assert_allclose(a[ok], b[ok], rtol=1e-9, atol=1e-9 * max(scale.max(), 1.0))
    off, rho_off, _ = _flip_steps(0.0, reference=False, projection=False)
    assert np.all(rho_off == 1.0)
    k = int(np.argmax(rho_b < 1.0))
    np.testing.assert_array_equal(a[:k], off[:k])  # ρ = 1: the law without the guard, bit for bit
    assert np.abs(a[k + 5:] - off[k + 5:]).max() > 1e-9 * max(scale.max(), 1.0)  # then the estimates differ
    j = int(np.argmax(rho_b == 0.0))
    assert np.abs(b[-1, :] - b[j, :]).max() > 0  # the law still acts while ρ = 0 (only θ̂_k, θ̂_z stop)


def _one_step(delta, reference):
    """(τ, Δθ̂_k, Δθ̂_z, Δθ̂_d, ρ, the formula's ρ) of one step of the example's controller from its reset state,
    projection off, markers 1, 2, 3 at a triangle of a tenth of the desired one's area (ρ = smoothstep(0.5) = 0.5
    at δ = 0.2)."""
    from rfc.markers import mirror_factor
    from rfc.setup import build

    cfg = load(EXAMPLE)
    cfg["adaptation"]["mirror_guard"] = delta
    s = build(cfg)
    c = s.controller
    c.projection = None
    c.reference = reference
    c.reset()
    c._v["confidence"][0] = c.T_c + c.T_w
    c._v["clock"][0] = 1.0
    xd = np.asarray(s.trajectory.centre, float).reshape(-1)
    Ad = _shoelace(xd.reshape(3, 2))
    x = xd + np.array([0.4, -0.3, 0.2, 0.1, 0.0, 0.0])
    p1, p2 = x[0:2], x[2:4]
    d = p2 - p1
    nrm = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    x[4:6] = p1 + 0.5 * d + (2.0 * 0.1 * Ad / np.linalg.norm(d)) * nrm  # area 0.1 A_d
    assert _shoelace(x.reshape(3, 2)) == pytest.approx(0.1 * Ad, rel=1e-9)
    meas = np.concatenate([x, 0.01 * np.arange(1, 7)])
    before = {k: c._v[k].copy() for k in ("theta_k", "theta_z", "theta_d")}
    qd = 0.05 * np.cos(np.arange(c.n))  # q̇ ≠ 0: Y_k ≠ 0
    tau = c.step_markers(0.0, np.asarray(s.q0, float), qd, meas, np.ones(3, np.int64)).copy()
    delta_th = {k: c._v[k] - before[k] for k in before}
    delta_th["mod_k"], delta_th["mod_z"] = c._v["mod_k"].copy(), c._v["mod_z"].copy()
    return tau, delta_th, float(c._v["adapt_factor"][0]), mirror_factor(x, c._v["x_d"], np.ones(3), delta)


@pytest.mark.parametrize("reference", [True, False])
def test_one_step_scales_the_two_rates_by_rho_and_nothing_else(reference):
    tau0, d0, rho0, _ = _one_step(0.0, reference)
    tau1, d1, rho1, want = _one_step(0.2, reference)
    assert rho0 == 1.0
    assert rho1 == pytest.approx(0.5, abs=1e-9) and rho1 == pytest.approx(want, abs=1e-12)
    assert np.abs(d0["theta_k"]).max() > 0 and np.abs(d0["theta_z"]).max() > 0
    np.testing.assert_allclose(d1["theta_k"], rho1 * d0["theta_k"], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(d1["theta_z"], rho1 * d0["theta_z"], rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(d1["theta_d"], d0["theta_d"])
    np.testing.assert_array_equal(tau1, tau0)
    # the correction is logged for the energy oracle (as the dead zone's m_k): step − m_k = the law's step
    assert not d0["mod_k"].any() and not d0["mod_z"].any()
    np.testing.assert_allclose(d1["theta_k"] - d1["mod_k"], d0["theta_k"], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(d1["theta_z"] - d1["mod_z"], d0["theta_z"], rtol=1e-12, atol=1e-15)
