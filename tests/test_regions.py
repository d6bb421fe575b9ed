"""Tests of rfc.regions: region functions, potentials, gradients, w (spec sections 4–5).

Every expected value is computed here independently from the spec's formulas
(eq. 10–21, 23, 24), never copied from an output of rfc.regions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from rfc.errors import ConfigError
from rfc.regions import CartesianBox, ImageRegions, smoothstep5

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# ---------------------------------------------------------------- strategies

fl = lambda lo, hi: st.floats(lo, hi, allow_nan=False, allow_infinity=False)  # noqa: E731


@st.composite
def regions(draw):
    """Random valid ImageRegions; x_d drawn strictly inside the task boundary."""
    x_E = np.array([draw(fl(-2.0, 2.0)), draw(fl(-2.0, 2.0))])
    a = np.array([draw(fl(0.8, 4.0)), draw(fl(0.8, 4.0))])
    n_E = draw(st.sampled_from([2, 4, 6]))
    kappa = draw(fl(0.2, 0.9))
    N = draw(st.sampled_from([4, 6, 8]))
    # task boundary: x_E ± (0.3..1.0) a on each side
    xb_plus = x_E + a * np.array([draw(fl(0.3, 1.0)), draw(fl(0.3, 1.0))])
    xb_minus = x_E - a * np.array([draw(fl(0.3, 1.0)), draw(fl(0.3, 1.0))])
    return ImageRegions(
        x_E=x_E, a=a, n_E=n_E, kappa=kappa, xb_plus=xb_plus, xb_minus=xb_minus, N=N,
        k_xE=draw(fl(1e-3, 10.0)), k_T=draw(fl(1e-2, 10.0)), delta=draw(fl(0.05, 1.0)),
    )


point = st.tuples(fl(-9.0, 9.0), fl(-9.0, 9.0)).map(np.array)  # the ±5 V sensor and beyond
angle = fl(0.0, 2.0 * math.pi)


def on_ray(reg: ImageRegions, theta: float, rho: float) -> np.ndarray:
    """x_E + rho a ∘ d with d on the unit superellipse Σ|d_c|^{n_E} = 1 (so f_E = rho^{n_E} − 1)."""
    d = np.array([math.cos(theta), math.sin(theta)])
    d /= np.sum(np.abs(d) ** reg.n_E) ** (1.0 / reg.n_E)
    return reg.x_E + rho * reg.a * d


def draw_xd(reg: ImageRegions, s) -> np.ndarray:
    """A desired point strictly inside [xb_minus, xb_plus], s ∈ [0.1, 0.9]²."""
    return reg.xb_minus + np.asarray(s) * (reg.xb_plus - reg.xb_minus)


frac = st.tuples(fl(0.1, 0.9), fl(0.1, 0.9))

# ---------------------------------------------------------------- independent formulas


def fE_ref(reg, x, semi=None):
    semi = reg.a if semi is None else semi
    return float(np.sum(((np.asarray(x) - reg.x_E) / semi) ** reg.n_E) - 1.0)


def PE_ref(reg, x):
    """Eq. (12)."""
    m = min(0.0, fE_ref(reg, x))
    u = min(0.0, m ** reg.N - (reg.kappa ** reg.n_E - 1.0) ** reg.N)
    return reg.k_xE / reg.N ** 2 * u ** reg.N


def PE_grad_scale(reg):
    """An upper bound of |∂P_E/∂x| between the regions: k_xE |u|^{N−1} |m|^{N−1} |∂f_E/∂x| with
    |u| ≤ (1 − κ^{n_E})^N, |m| ≤ 1, |∂f_E/∂x| ≤ n_E / a."""
    c = 1.0 - reg.kappa ** reg.n_E
    return reg.k_xE * c ** (reg.N * (reg.N - 1)) * reg.n_E / float(reg.a.min())


def fT_ref(reg, x, xd):
    """Eq. (13) with the four-part boundary."""
    x, xd = np.asarray(x, float), np.asarray(xd, float)
    xb = np.where(x >= xd, reg.xb_plus, reg.xb_minus)
    return float(np.sum((x - xd) ** 2 / (xb - xd) ** 2) - 1.0)


def PT_ref(reg, x, xd):
    """Eq. (14)."""
    return reg.k_T / reg.N * (1.0 - min(0.0, fT_ref(reg, x, xd)) ** reg.N)


def sigma_ref(u):
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return 10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5


def w_ref(reg, x):
    """Eq. (23): w = σ(−f_Er/δ)."""
    return sigma_ref(-fE_ref(reg, x, reg.kappa * reg.a) / reg.delta)


def central_gradient(f, x, h):
    x = np.asarray(x, float)
    g = np.empty(x.size)
    for c in range(x.size):
        e = np.zeros(x.size)
        e[c] = h
        g[c] = (f(x + e) - f(x - e)) / (2.0 * h)
    return g


def assert_gradient(g, g_fd, scale, rtol=2e-5):
    """|g − g_fd| ≤ rtol (|g| + scale), componentwise; scale = the gradient's natural size."""
    g, g_fd = np.asarray(g), np.asarray(g_fd)
    tol = rtol * (np.linalg.norm(g) + scale)
    assert np.all(np.abs(g - g_fd) <= tol), (g, g_fd, tol)


# ---------------------------------------------------------------- P_E (eq. 12, 17)


@SETTINGS
@given(reg=regions(), x=point)
def test_PE_value_and_gradient_match_formula_and_finite_difference(reg, x):
    P, g = reg.P_E(x)
    # u = m^N − c^N cancels near the reference boundary: allow the rounding of u (≈ 1e-13 c^N)
    # propagated through dP/du = k_xE/N u^{N−1}
    c_N = (1.0 - reg.kappa ** reg.n_E) ** reg.N
    u_ref = -(PE_ref(reg, x) * reg.N ** 2 / reg.k_xE) ** (1.0 / reg.N)
    assert P == pytest.approx(PE_ref(reg, x), rel=1e-12,
                              abs=1e-13 * reg.k_xE / reg.N * abs(u_ref) ** (reg.N - 1) * c_N + 1e-300)
    h = 1e-6 * float(reg.a.min())
    g_fd = central_gradient(lambda y: reg.P_E(y)[0], x, h)
    assert_gradient(g, g_fd, scale=PE_grad_scale(reg))


@SETTINGS
@given(reg=regions(), theta=angle, rho=fl(0.0, 1.3))
def test_PE_gradient_near_the_region_boundaries(reg, theta, rho):
    """Same finite-difference check on rays, where the reference and external boundaries lie."""
    x = on_ray(reg, theta, rho)
    _, g = reg.P_E(x)
    h = 1e-6 * float(reg.a.min())
    g_fd = central_gradient(lambda y: reg.P_E(y)[0], x, h)
    assert_gradient(g, g_fd, scale=PE_grad_scale(reg))


@SETTINGS
@given(reg=regions(), x=point)
def test_PE_flat_outside_external_zero_inside_reference_nonnegative(reg, x):
    P, g = reg.P_E(x)
    assert P >= 0.0
    top = reg.k_xE / reg.N ** 2 * (reg.kappa ** reg.n_E - 1.0) ** (reg.N * reg.N)
    if fE_ref(reg, x) >= 0.0:
        assert P == pytest.approx(top, rel=1e-12)
        assert np.all(g == 0.0)
    if fE_ref(reg, x, reg.kappa * reg.a) <= 0.0:
        assert P == 0.0
        assert np.all(g == 0.0)
    assert P <= top * (1 + 1e-12)


@SETTINGS
@given(reg=regions(), theta=angle, r1=fl(0.0, 1.5), r2=fl(0.0, 1.5))
def test_PE_monotone_along_rays_from_xE(reg, theta, r1, r2):
    lo, hi = sorted((r1, r2))
    P_lo = reg.P_E(on_ray(reg, theta, lo))[0]
    P_hi = reg.P_E(on_ray(reg, theta, hi))[0]
    assert P_lo <= P_hi * (1 + 1e-12) + 1e-300
    # strictly increasing between the reference (rho = κ) and the external (rho = 1) boundary
    k = reg.kappa
    if k + 1e-3 < lo and hi < 1.0 - 1e-3 and hi - lo > 1e-3:
        assert P_lo < P_hi


def test_PE_exact_case():
    reg = ImageRegions(x_E=[0.0, 0.0], a=[2.0, 1.0], n_E=2, kappa=0.5, xb_plus=[1.0, 1.0],
                       xb_minus=[-1.0, -1.0], N=4, k_xE=1.0)
    # x = (1.5, 0): f_E = 0.75² − 1 = −0.4375, f_Er = 1.5² − 1 = 1.25 (between the regions)
    u = 0.4375 ** 4 - 0.75 ** 4
    P, g = reg.P_E([1.5, 0.0])
    assert P == pytest.approx(u ** 4 / 16.0, rel=1e-13)
    # eq. (17): k_xE u³ m³ ∂f_E/∂x, ∂f_E/∂x = (2·1.5/4, 0)
    np.testing.assert_allclose(g, [u ** 3 * (-0.4375) ** 3 * 0.75, 0.0], rtol=1e-13, atol=0)
    # outside: (0.25 − 1)^16 / 16; inside the reference region: 0
    assert reg.P_E([2.5, 0.5])[0] == pytest.approx(0.75 ** 16 / 16.0, rel=1e-13)
    assert reg.P_E([0.9, 0.0])[0] == 0.0


# ---------------------------------------------------------------- P_T (eq. 13, 14, 18)


@SETTINGS
@given(reg=regions(), x=point, s=frac)
def test_PT_value_and_gradient(reg, x, s):
    xd = draw_xd(reg, s)
    P, g = reg.P_T(x, xd)
    assert reg.f_T(x, xd) == pytest.approx(fT_ref(reg, x, xd), rel=1e-12, abs=1e-12)
    assert P == pytest.approx(PT_ref(reg, x, xd), rel=1e-12, abs=1e-15 * reg.k_T)
    assert 0.0 <= P <= reg.k_T / reg.N * (1 + 1e-12)
    span = float(np.min(reg.xb_plus - reg.xb_minus))
    h = 1e-6 * span
    g_fd = central_gradient(lambda y: reg.P_T(y, xd)[0], x, h)
    assert_gradient(g, g_fd, scale=reg.k_T / span, rtol=5e-5)


@SETTINGS
@given(reg=regions(), s=frac, c=st.sampled_from([0, 1]), off=fl(-1e-7, 1e-7), t=fl(-0.9, 0.9))
def test_PT_gradient_where_the_boundary_switches(reg, s, c, off, t):
    """x_c at (or within 1e-7 of) x_d,c: the four-part boundary switches there; P_T is C¹."""
    xd = draw_xd(reg, s)
    x = xd.copy()
    x[c] += off
    o = 1 - c
    x[o] += t * ((reg.xb_plus if t >= 0 else reg.xb_minus)[o] - xd[o])  # inside the task region
    _, g = reg.P_T(x, xd)
    span = float(np.min(reg.xb_plus - reg.xb_minus))
    g_fd = central_gradient(lambda y: reg.P_T(y, xd)[0], x, 1e-6 * span)
    assert_gradient(g, g_fd, scale=reg.k_T / span, rtol=5e-5)
    # C¹ across the switch: the one-sided gradients at x_d,c ± ε tend to the one on the line
    # (a jump would stay O(k_T/span) as ε → 0; continuity gives O(k_T ε / (x_b − x_d)²))
    on = x.copy()
    on[c] = xd[c]
    g_on = reg.P_T(on, xd)[1]
    den = float(np.min(np.minimum(reg.xb_plus - xd, xd - reg.xb_minus))) ** 2
    for eps in (-1e-9 * span, 1e-9 * span):
        y = on.copy()
        y[c] += eps
        np.testing.assert_allclose(reg.P_T(y, xd)[1], g_on, rtol=0, atol=4 * reg.k_T * abs(eps) / den)


@SETTINGS
@given(reg=regions(), s=frac, x=point)
def test_PT_zero_at_xd_flat_outside(reg, s, x):
    xd = draw_xd(reg, s)
    P0, g0 = reg.P_T(xd, xd)
    assert P0 == 0.0
    np.testing.assert_array_equal(g0, 0.0)
    if fT_ref(reg, x, xd) >= 0.0:
        P, g = reg.P_T(x, xd)
        assert P == pytest.approx(reg.k_T / reg.N, rel=1e-14)
        np.testing.assert_array_equal(g, 0.0)


def test_PT_exact_case_four_part_boundary():
    reg = ImageRegions(x_E=[0.0, 0.0], a=[4.0, 4.0], n_E=2, kappa=0.5, xb_plus=[2.0, 3.0],
                       xb_minus=[-1.0, -2.0], N=4, k_T=2.0)
    xd = np.array([0.5, 0.0])
    # x_h > x_d,h uses x_b⁺ = 2 (distance 1.5); x_v < x_d,v uses x_b⁻ = −2 (distance 2)
    x = np.array([1.25, -1.0])
    fT = (0.75 / 1.5) ** 2 + (1.0 / 2.0) ** 2 - 1.0  # = −0.5
    P, g = reg.P_T(x, xd)
    assert P == pytest.approx(2.0 / 4 * (1 - fT ** 4), rel=1e-14)
    np.testing.assert_allclose(g, -2.0 * fT ** 3 * np.array([2 * 0.75 / 1.5 ** 2, 2 * -1.0 / 2.0 ** 2]),
                               rtol=1e-14)
    # the mirror point uses x_b⁻ = −1 (distance 1.5) and x_b⁺ = 3 (distance 3)
    x = np.array([-0.25, 1.5])
    fT = (0.75 / 1.5) ** 2 + (1.5 / 3.0) ** 2 - 1.0
    assert reg.P_T(x, xd)[0] == pytest.approx(0.5 * (1 - fT ** 4), rel=1e-14)
    assert reg.task_ratios(x, xd) == pytest.approx([(-1.0 + 0.25) / (-1.0 - 0.5), (3.0 - 1.5) / 3.0])


# ---------------------------------------------------------------- S of eq. (24)


@SETTINGS
@given(reg=regions(), s=frac)
def test_task_ratio_is_one_at_xd(reg, s):
    xd = draw_xd(reg, s)
    np.testing.assert_allclose(reg.task_ratios(xd, xd), [1.0, 1.0], rtol=0, atol=1e-15)


@SETTINGS
@given(reg=regions(), s=frac, theta=angle, rho=fl(0.05, 0.98), phi=angle, speed=fl(1e-3, 5.0))
def test_task_ratio_makes_dPT_dt_equal_grad_times_xdot_minus_xa(reg, s, theta, rho, phi, speed):
    """P_T(x, x_d + h ẋ_d) − P_T(x, x_d − h ẋ_d) ≈ −2h ∂P_T/∂x · ẋ_a, ẋ_a,c = ẋ_d,c S_c (eq. 24).

    So with x moving too, dP_T/dt = ∂P_T/∂x (ẋ − ẋ_a), the identity the proof of (24) needs.
    """
    xd = draw_xd(reg, s)
    xd_dot = speed * np.array([math.cos(phi), math.sin(phi)])
    # x inside the task region: on the four-part ellipse scaled by rho
    d = np.array([math.cos(theta), math.sin(theta)])
    xb = np.where(d >= 0, reg.xb_plus, reg.xb_minus)
    x = xd + rho * np.abs(d) * (xb - xd)
    assume(reg.f_T(x, xd) < -1e-6)
    span = float(np.min(reg.xb_plus - reg.xb_minus))
    h = 1e-6 * span / speed  # x_d moves by 1e-6 span either way
    # keep the switch of the boundary (x_c = x_d,c) out of the difference stencil
    assume(np.all(np.abs(x - xd) > 1e-3 * span))
    dP = (reg.P_T(x, xd + h * xd_dot)[0] - reg.P_T(x, xd - h * xd_dot)[0]) / (2 * h)
    _, g = reg.P_T(x, xd)
    S = reg.task_ratios(x, xd)
    # the ratio itself, independently: (x_b,c − x_c)/(x_b,c − x_d,c)
    xb_x = np.where(x >= xd, reg.xb_plus, reg.xb_minus)
    np.testing.assert_allclose(S, (xb_x - x) / (xb_x - xd), rtol=1e-12)
    predicted = -float(g @ (xd_dot * S))
    scale = np.linalg.norm(g) * np.linalg.norm(xd_dot) + reg.k_T / span * 1e-3 * np.linalg.norm(xd_dot)
    assert abs(dP - predicted) <= 1e-4 * scale + 1e-12, (dP, predicted)


# ---------------------------------------------------------------- the Cartesian box (eq. 19–21)


@st.composite
def boxes(draw):
    mask = draw(st.lists(st.booleans(), min_size=3, max_size=3).filter(any))
    centre = np.array([draw(fl(-1.0, 1.0)) for _ in range(3)])
    half = np.array([draw(fl(0.01, 0.3)) for _ in range(3)])
    return CartesianBox(centre=centre, half=half, mask=mask, N=draw(st.sampled_from([4, 6])))


@SETTINGS
@given(box=boxes(), u=st.tuples(fl(-4, 4), fl(-4, 4), fl(-4, 4)))
def test_PC_value_and_gradient(box, u):
    r = box.centre + np.asarray(u) * box.half  # up to 4 half-widths from the centre
    P, g = box.potential(r)
    # independent eq. (20)/(21) without k_p α_r
    f = (r - box.centre) ** 2 / box.half ** 2 - 1.0
    f = np.where(box.mask > 0, np.maximum(0.0, f), 0.0)
    assert P == pytest.approx(np.sum(f ** box.N) / box.N, rel=1e-12, abs=1e-300)
    assert P >= 0.0
    h = 1e-6 * float(box.half.min())
    g_fd = central_gradient(lambda y: box.potential(y)[0], r, h)
    # natural scale: max(0, f)^{N−1} · 2|e|/h² (the gradient of the largest coordinate term)
    scale = float(np.max((np.maximum(f, 1e-3)) ** (box.N - 1) * 2 * (np.abs(r - box.centre) + box.half)
                         / box.half ** 2))
    assert_gradient(g, g_fd, scale=scale, rtol=2e-5)


@SETTINGS
@given(box=boxes(), u=st.tuples(fl(-3, 3), fl(-3, 3), fl(-3, 3)), z=fl(-100.0, 100.0))
def test_PC_zero_inside_nonzero_outside_free_axis_ignored(box, u, z):
    r = box.centre + np.asarray(u) * box.half
    P, g = box.potential(r)
    e = np.abs(r - box.centre) / box.half  # in half-widths
    inside = np.all(e[box.mask > 0] <= 1.0 - 1e-9)
    if inside:
        assert P == 0.0
        np.testing.assert_array_equal(g, 0.0)
    elif np.any(e[box.mask > 0] > 1.0 + 1e-6):
        assert P > 0.0
        assert np.linalg.norm(g) > 0.0
    # free coordinates never contribute: moving them anywhere changes nothing
    free = box.mask == 0
    np.testing.assert_array_equal(g[free], 0.0)
    if free.any():
        r2 = r.copy()
        r2[free] = z
        P2, g2 = box.potential(r2)
        assert P2 == P
        np.testing.assert_array_equal(g2, g)
    # contains() agrees with the strict inside test on the constrained axes
    if np.all(e[box.mask > 0] < 1.0 - 1e-9):
        assert box.contains(r)
    if np.any(e[box.mask > 0] > 1.0 + 1e-9):
        assert not box.contains(r)


def test_PC_exact_case():
    box = CartesianBox(centre=[0.5, 0.0, 0.4], half=[0.1, 0.2, 0.0], mask=[True, True, False], N=4)
    r = np.array([0.7, 0.1, 3.0])  # x two half-widths out, y inside, z free
    f = 2.0 ** 2 - 1.0
    P, g = box.potential(r)
    assert P == pytest.approx(f ** 4 / 4, rel=1e-14)
    np.testing.assert_allclose(g, [f ** 3 * 2 * 0.2 / 0.01, 0.0, 0.0], rtol=1e-13)


# ---------------------------------------------------------------- w and σ (eq. 23)


@SETTINGS
@given(reg=regions(), x=point)
def test_weight_range_limits_and_formula(reg, x):
    w, c = reg.w(x)
    # ulp slack: σ's rounding just below u = 1 is tested exactly in test_sigma_never_exceeds_one
    assert 0.0 <= w <= 1.0
    fEr = fE_ref(reg, x, reg.kappa * reg.a)
    assert reg.f_Er(x) == pytest.approx(fEr, rel=1e-12, abs=1e-12)
    assert w == pytest.approx(w_ref(reg, x), rel=1e-12, abs=1e-15)
    if fEr >= 0.0:
        assert w == 0.0
        np.testing.assert_array_equal(c, 0.0)
    if fEr <= -reg.delta:
        assert w == 1.0
        np.testing.assert_array_equal(c, 0.0)


@SETTINGS
@given(reg=regions(), theta=angle, rho=fl(0.0, 1.2))
def test_weight_gradient_matches_finite_difference(reg, theta, rho):
    x = on_ray(reg, theta, rho * reg.kappa)  # through the band −δ ≤ f_Er ≤ 0
    _, c = reg.w(x)
    h = 1e-6 * float(reg.a.min())
    c_fd = central_gradient(lambda y: reg.w(y)[0], x, h)
    # natural scale: σ' ≤ 1.875, |∂f_Er/∂x| ~ n_E/(κ a)
    assert_gradient(c, c_fd, scale=reg.n_E / (reg.delta * reg.kappa * float(reg.a.min())), rtol=2e-5)


@SETTINGS
@given(reg=regions(), x1=point, x2=point)
def test_weight_monotone_in_minus_fEr(reg, x1, x2):
    f1, f2 = reg.f_Er(x1), reg.f_Er(x2)
    w1, w2 = reg.w(x1)[0], reg.w(x2)[0]
    if f1 <= f2:
        assert w1 >= w2
    else:
        assert w2 >= w1


def test_sigma_is_C2_with_the_right_end_values():
    s = lambda u: smoothstep5(u)[0]  # noqa: E731
    ds = lambda u: smoothstep5(u)[1]  # noqa: E731
    assert s(0.0) == 0.0 and s(1.0) == 1.0
    assert s(-3.0) == 0.0 and s(7.0) == 1.0
    for h in (1e-2, 1e-3, 1e-4):
        for u0 in (0.0, 1.0):
            d1 = (s(u0 + h) - s(u0 - h)) / (2 * h)
            d2 = (s(u0 + h) - 2 * s(u0) + s(u0 - h)) / h ** 2
            # σ' = σ'' = 0 at both ends: a non-zero value c would show as |d| → c, not O(h)
            assert abs(d1) <= 6 * h ** 2
            assert abs(d2) <= 11 * h
            assert ds(u0) == 0.0
    # σ'' one-sided from each side agrees (C²) at interior points, and σ' matches a difference
    u = np.linspace(0.01, 0.99, 99)
    h = 1e-6
    fd = np.array([(s(v + h) - s(v - h)) / (2 * h) for v in u])
    np.testing.assert_allclose([ds(v) for v in u], fd, rtol=1e-7, atol=1e-9)
    assert np.all(np.diff([s(v) for v in np.linspace(-0.5, 1.5, 401)]) >= 0.0)
    assert s(0.5) == pytest.approx(0.5, abs=1e-15)  # symmetric: σ(1 − u) = 1 − σ(u)
    for v in (0.1, 0.3, 0.77):
        assert s(1 - v) == pytest.approx(1 - s(v), abs=1e-15)


def test_sigma_never_exceeds_one_and_is_monotone_in_floating_point():
    u = np.linspace(1.0 - 1e-6, 1.0, 20001)
    v = np.array([smoothstep5(t)[0] for t in u])
    assert v.max() <= 1.0
    assert np.all(np.diff(v) >= 0.0)
    # the case found by hypothesis: f_Er = −0.99999987, δ = 1 gives w = 1.0000000000000004
    reg = ImageRegions(x_E=[0.125, 0.0], a=[2.0, 1.0], n_E=6, kappa=0.875, xb_plus=[2.125, 1.0],
                       xb_minus=[-1.875, -1.0], N=4, k_xE=1.0, k_T=1.0, delta=1.0)
    assert reg.w([0.0, 0.0])[0] <= 1.0


# ---------------------------------------------------------------- validation


GOOD = dict(x_E=[3.12, 1.57], a=[1.8, 3.3], n_E=4, kappa=0.6, xb_plus=[4.74, 4.54], xb_minus=[1.5, -1.4],
            N=4, k_xE=0.01, k_T=5.0, delta=0.3)


def test_good_parameters_accepted():
    reg = ImageRegions(**GOOD)
    assert reg.N == 4 and reg.n_E == 4
    ImageRegions(**{**GOOD, "delta": 1.0, "n_E": 2, "N": 6})  # δ = 1 and n_E = 2 are allowed
    ImageRegions(**{**GOOD, "N": 4.0})  # an integral float is an integer
    CartesianBox(centre=[0.5, 0, 0.4], half=[0.06, 0.06, 0.0], mask=[True, True, False])  # free z


@pytest.mark.parametrize(
    "key, value, name",
    [
        ("N", 3, "N"), ("N", 5, "N"), ("N", 2, "N"), ("N", 0, "N"), ("N", -4, "N"), ("N", 4.5, "N"),
        ("N", True, "N"),
        ("n_E", 3, "n_E"), ("n_E", 1, "n_E"), ("n_E", 0, "n_E"), ("n_E", 2.5, "n_E"),
        ("kappa", 0.0, "kappa"), ("kappa", 1.0, "kappa"), ("kappa", -0.2, "kappa"), ("kappa", 1.5, "kappa"),
        ("kappa", float("nan"), "kappa"),
        ("k_xE", 0.0, "k_xE"), ("k_xE", -0.01, "k_xE"), ("k_xE", float("inf"), "k_xE"),
        ("k_T", 0.0, "k_T"), ("k_T", -1.0, "k_T"),
        ("delta", 0.0, "delta"), ("delta", -0.3, "delta"), ("delta", 1.01, "delta"),
        ("delta", float("nan"), "delta"),
        ("a", [1.8, 0.0], "a"), ("a", [-1.0, 3.3], "a"),
        ("xb_minus", [4.74, -1.4], "xb_minus"), ("xb_minus", [1.5, 5.0], "xb_minus"),
    ],
)
def test_invalid_image_region_parameters_refused(key, value, name):
    with pytest.raises(ConfigError) as info:
        ImageRegions(**{**GOOD, key: value})
    msg = str(info.value)
    assert name in info.value.key and name in msg
    assert repr(value) in msg or str(value) in msg


def test_xb_plus_below_xb_minus_refused():
    with pytest.raises(ConfigError) as info:
        ImageRegions(**{**GOOD, "xb_plus": [1.0, 4.54]})
    assert "xb" in info.value.key and "1.0" in str(info.value)


@pytest.mark.parametrize(
    "kwargs, name, value",
    [
        (dict(half=[0.06, 0.0, 0.1]), "half_width", [0.06, 0.0, 0.1]),
        (dict(half=[-0.06, 0.06, 0.1]), "half_width", [-0.06, 0.06, 0.1]),
        (dict(half=[0.06, 0.06, 0.0], mask=[True, True, True]), "half_width", [0.06, 0.06, 0.0]),
        (dict(mask=[False, False, False]), "constrain", [False, False, False]),
        (dict(N=3), "N", 3),
        (dict(N=2), "N", 2),
    ],
)
def test_invalid_cartesian_box_refused(kwargs, name, value):
    args = dict(centre=[0.5, 0.0, 0.4], half=[0.06, 0.06, 0.1], mask=[True, True, False], N=4)
    args.update(kwargs)
    with pytest.raises(ConfigError) as info:
        CartesianBox(**args)
    msg = str(info.value)
    assert name in info.value.key and name in msg
    assert repr(value) in msg


@pytest.mark.parametrize("key, value", [("N", None), ("N", "four"), ("n_E", None), ("kappa", None),
                                        ("kappa", "x"), ("k_xE", None), ("k_T", "big"), ("delta", None)])
def test_non_numeric_scalar_refused_with_config_error(key, value):
    """A wrong type is a ConfigError naming the key and the value (errors.ConfigError), not a raw
    TypeError/ValueError from float()."""
    with pytest.raises(ConfigError) as info:
        ImageRegions(**{**GOOD, key: value})
    assert key in info.value.key and repr(value) in str(info.value)


# ---------------------------------------------------------------- the bounded Cartesian potential (spec 8.4 b)


@SETTINGS
@given(box=boxes(), u=st.tuples(fl(-40, 40), fl(-40, 40), fl(-40, 40)), sat=fl(0.005, 0.1))
def test_bounded_PC_gradient_is_its_potentials_and_saturates(box, u, sat):
    b = CartesianBox(box.centre, box.half, box.mask, box.N, potential_kind="bounded", saturation=sat)
    r = b.centre + np.asarray(u) * b.half  # up to 40 half-widths away
    P, g = b.potential(r)
    h = 1e-7 * float(b.half.min()) * max(1.0, float(np.max(np.abs(u))))
    g_fd = central_gradient(lambda y: b.potential(y)[0], r, h)
    assert_gradient(g, g_fd, scale=float(np.linalg.norm(g)) + 1e-9, rtol=1e-4)
    # bounded: never steeper than its supremum (per coordinate), and never steeper than the paper's
    assert np.all(np.abs(g) <= b.max_gradient() * (1 + 1e-3) + 1e-12)
    _, g_paper = box.potential(r)
    assert np.all(np.abs(g) <= np.abs(g_paper) * (1 + 1e-12) + 1e-300)


def test_bounded_PC_is_the_papers_near_the_box_and_linear_far_away():
    paper = CartesianBox([0.43, 0.25, 0.4], [0.06, 0.06, 1.0], [1, 1, 0], 4)
    b = CartesianBox([0.43, 0.25, 0.4], [0.06, 0.06, 1.0], [1, 1, 0], 4, potential_kind="bounded", saturation=0.01)
    near = np.array([0.43 + 0.0605, 0.25, 0.4])  # 0.5 mm outside
    assert b.potential(near)[0] == pytest.approx(paper.potential(near)[0], rel=1e-3)
    np.testing.assert_allclose(b.potential(near)[1], paper.potential(near)[1], rtol=1e-3)
    g_lim = b.saturated_gradient()[0]
    for d in (0.5, 1.0):  # far: the gradient is within 2 % of its limit, the potential grows linearly
        g = b.potential([0.43 + d, 0.25, 0.4])[1][0]
        assert g == pytest.approx(g_lim, rel=0.02)
    P1, P2 = b.potential([0.43 + 1.0, 0.25, 0.4])[0], b.potential([0.43 + 2.0, 0.25, 0.4])[0]
    assert (P2 - P1) / 1.0 == pytest.approx(g_lim, rel=0.02)


def test_bounded_PC_rejects_a_bad_kind_or_saturation():
    with pytest.raises(ConfigError, match="cartesian.potential"):
        CartesianBox([0, 0, 0], [0.1, 0.1, 0.1], potential_kind="steep")
    with pytest.raises(ConfigError, match="cartesian.saturation_m"):
        CartesianBox([0, 0, 0], [0.1, 0.1, 0.1], potential_kind="bounded", saturation=-0.01)


def test_task_boundary_points_about_many_centres_are_those_about_each():
    """The (k, count, 2) form the monitor's P0 check uses equals k calls about one x_d each,
    and every point lies on f_T = 0 of (13)."""
    from rfc.regions import task_boundary_points, task_function

    rng = np.random.default_rng(3)
    xb_plus, xb_minus = np.array([2.5, 3.0]), np.array([-2.0, -3.5])
    xds = rng.uniform(-1.5, 1.5, size=(9, 2))
    many = task_boundary_points(xds, xb_plus, xb_minus, 48)
    assert many.shape == (9, 48, 2)
    for i, xd in enumerate(xds):
        np.testing.assert_array_equal(many[i], task_boundary_points(xd, xb_plus, xb_minus, 48))
        fT = [task_function(p, xd, xb_plus, xb_minus) for p in many[i]]
        np.testing.assert_allclose(fT, 0.0, atol=1e-12)
