"""Issue #18 item 4: the null-space posture term for 2m < n (rfc.redundancy), its config keys and the summary's
joint-limit margin (rfc.results.joint_limit_margin_summary)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rfc import config
from rfc.errors import ConfigError
from rfc.redundancy import (add_null_space, blended_projector, cartesian_activation, joint_limit_gradient,
                            marker_activation, null_projector)
from rfc.results import joint_limit_margin_summary

EXP = Path(__file__).resolve().parent.parent / "rfc" / "experiments"
PANDA = EXP / "panda_markers.toml"


# ------------------------------------------------------------------ the cost H and its gradient

def test_joint_limit_gradient_is_the_gradient_of_H_and_zero_in_the_middle():
    rng = np.random.default_rng(1)
    n = 7
    lo = -rng.uniform(1.0, 3.0, n)
    hi = rng.uniform(1.0, 3.0, n)
    qi = np.arange(n)
    mu = 0.25
    g = np.empty(n)
    for _ in range(20):
        q = rng.uniform(lo, hi)
        H = joint_limit_gradient(q, qi, lo, hi, mu, g)
        # central differences of H (C¹, piecewise quadratic)
        fd = np.empty(n)
        gg = np.empty(n)
        for i in range(n):
            e = np.zeros(n)
            e[i] = 1e-6
            fd[i] = (joint_limit_gradient(q + e, qi, lo, hi, mu, gg) - joint_limit_gradient(q - e, qi, lo, hi, mu, gg)) / 2e-6
        np.testing.assert_allclose(g, fd, atol=1e-6)
        # the hand formula: rho_i outside the middle band, 0 inside it
        R = hi - lo
        up, dn = hi - mu * R, lo + mu * R
        want = np.where(q > up, (q - up) / (mu * R), np.where(q < dn, (q - dn) / (mu * R), 0.0))
        np.testing.assert_allclose(g, want, rtol=0, atol=1e-15)
        assert H == pytest.approx(np.sum(0.5 * mu * R * want ** 2), rel=1e-12)
    # at a limit rho = ±1; mu = 0.5: the centring cost (q - mid)/(R/2) everywhere; an unlimited joint has none
    q = hi.copy()
    joint_limit_gradient(q, qi, lo, hi, mu, g)
    np.testing.assert_allclose(g, 1.0)
    q = rng.uniform(lo, hi)
    joint_limit_gradient(q, qi, lo, hi, 0.5, g)
    np.testing.assert_allclose(g, (q - 0.5 * (lo + hi)) / (0.5 * (hi - lo)), atol=1e-14)
    lo2, hi2 = lo.copy(), hi.copy()
    lo2[3], hi2[3] = -np.inf, np.inf
    joint_limit_gradient(hi * 0.99, qi, lo2, hi2, mu, g)
    assert g[3] == 0.0 and g[0] != 0.0


# ------------------------------------------------------------------ the projector

def _rand(rng, m=3, n=7):
    return rng.normal(size=(2 * m, n)), rng.normal(size=(3, n))


def test_null_projector_is_the_orthogonal_projector_onto_the_null_space():
    rng = np.random.default_rng(2)
    N = np.empty((7, 7))
    for k in (0, 2, 4, 6, 7, 9):
        A = rng.normal(size=(k, 7))
        null_projector(A, N)
        if k:
            want = np.eye(7) - np.linalg.pinv(A) @ A
        else:
            want = np.eye(7)
        np.testing.assert_allclose(N, want, atol=1e-12)


def test_blended_projector_annihilates_every_fully_active_block_and_u():
    """Ĵ_a N ψ = 0 for each marker with h_a = 1, J_r N ψ = 0 with h_r = 1, and uᵀ N ψ = 0 for any u built from those
    blocks only (the proof's condition), with the other blocks partly active."""
    rng = np.random.default_rng(3)
    N = np.empty((7, 7))
    for trial in range(200):
        J, Jr = _rand(rng)
        h = rng.choice([0.0, 1.0, rng.uniform(0.01, 0.99)], size=3)
        hr = float(rng.choice([0.0, 1.0, rng.uniform(0.01, 0.99)]))
        blended_projector(J, h, Jr, hr, N)
        np.testing.assert_allclose(N, N.T, atol=1e-12)
        lam = np.linalg.eigvalsh(0.5 * (N + N.T))
        assert lam.min() > -1e-12 and lam.max() < 1 + 1e-12
        psi = rng.normal(size=7)
        y = N @ psi
        rows = [J[2 * a:2 * a + 2] for a in range(3) if h[a] == 1.0] + ([Jr] if hr == 1.0 else [])
        for A in rows:
            assert np.max(np.abs(A @ y)) <= 1e-12 * np.linalg.norm(A) * np.linalg.norm(psi)
        if rows:
            u = np.vstack(rows).T @ rng.normal(size=sum(len(A) for A in rows))
            assert abs(u @ y) <= 1e-12 * np.linalg.norm(u) * np.linalg.norm(psi)
        else:  # nothing fully active: the blend is not the identity unless every h is 0
            if not (h.any() or hr):
                np.testing.assert_allclose(N, np.eye(7), atol=1e-15)


def test_blended_projector_is_continuous_as_a_block_enters_and_leaves():
    rng = np.random.default_rng(4)
    J, Jr = _rand(rng)
    N0, N1, Na, Nb = (np.empty((7, 7)) for _ in range(4))
    for base_h, base_r in ((np.array([1.0, 0.0, 0.0]), 0.0), (np.array([1.0, 1.0, 0.0]), 1.0),
                           (np.array([0.3, 1.0, 0.0]), 0.6)):
        for b in range(4):  # each block's activation: 0 against 1e-9, 1 against 1 - 1e-9
            for end, eps in ((0.0, 1e-9), (1.0, 1.0 - 1e-9)):
                h, hr = base_h.copy(), base_r
                h2, hr2 = base_h.copy(), base_r
                if b < 3:
                    h[b], h2[b] = end, eps
                else:
                    hr, hr2 = end, eps
                blended_projector(J, h, Jr, hr, Na)
                blended_projector(J, h2, Jr, hr2, Nb)
                assert np.max(np.abs(Na - Nb)) < 1e-8
    # and a plain projector would jump: adding marker 3's rows to marker 1's changes N by O(1)
    blended_projector(J, np.array([1.0, 0.0, 0.0]), Jr, 0.0, N0)
    blended_projector(J, np.array([1.0, 0.0, 1.0]), Jr, 0.0, N1)
    assert np.max(np.abs(N0 - N1)) > 0.1


# ------------------------------------------------------------------ the activations

def test_activations_are_one_wherever_their_block_carries_u():
    from rfc.redundancy import null_space_params
    from rfc.regions import CartesianBox, ImageRegions

    reg = ImageRegions([0.3, -0.3], [4.5, 4.5], 4, 0.6, [4.3, 3.7], [-3.7, -4.3], N=4, k_xE=1.0, k_T=1.0, delta=0.5)
    box = CartesianBox([0.6, 0.0, 0.5], [0.06, 0.06, 0.06], [1.0, 1.0, 1.0], N=4)
    p = null_space_params(1.0, 0.25, 0.1, 3.0, 2.0, reg, box)
    rng = np.random.default_rng(5)
    gE = np.empty(2)
    from rfc.regions import external_potential
    for _ in range(500):
        x = rng.uniform(-5, 5, 2)
        P = external_potential(x, reg.x_E, reg.a, reg.n_E, reg.kappa, reg.k_xE, reg.N, gE)
        h = marker_activation(x[0], x[1], p)
        fE = np.sum(((x - reg.x_E) / reg.a) ** 4) - 1
        if fE <= 0:
            assert h == 1.0
        elif fE >= 0.1:
            assert h == 0.0 and not gE.any()
        else:
            assert 0.0 < h < 1.0 and not gE.any()
    # h_r: 1 with the flange outside its box while the fade acts (c < T_c); 0 once c = T_c + T_w
    out = np.array([0.6, 0.0, 0.58])
    inside = np.array([0.6, 0.0, 0.5])
    assert cartesian_activation(out, 0.0, p) == 1.0 and cartesian_activation(out, 2.9, p) == 1.0
    assert cartesian_activation(inside, 0.0, p) == 0.0
    assert 0.0 < cartesian_activation(out, 4.0, p) < 1.0
    assert cartesian_activation(out, 5.0, p) == 0.0
    p0 = null_space_params(1.0, 0.25, 0.1, 0.0, 2.0, reg, box)  # fade_s = 0: the Cartesian term never fades
    assert cartesian_activation(out, 5.0, p0) == 1.0


# ------------------------------------------------------------------ on the Panda with 3 markers

@pytest.fixture(scope="module")
def panda_setup():
    from rfc.setup import build

    return build(config.load(PANDA))


def test_the_term_is_in_the_null_space_of_the_seen_rows_on_random_states(panda_setup):
    """Ĵ (N^⊕ψ) = 0 to round-off with every marker inside the external region and the fade done, at random joint
    states and images; with one marker seen and the Cartesian term active, J_r (N^⊕ψ) = 0 and Ĵ_1 (N^⊕ψ) = 0."""
    s = panda_setup
    c = s.controller
    known = s.known
    rng = np.random.default_rng(6)
    qi, lo, hi, prm = c.null_space
    prm = prm.copy()
    prm[0] = 1.0  # k_null
    prm[1] = 0.5  # the centring cost: ψ ≠ 0 everywhere
    reg = s.regions
    checked = 0
    for _ in range(30):
        q = known.random_state(rng)[0]
        x = np.concatenate([reg.x_E + 0.5 * reg.a * rng.uniform(-1, 1, 2) for _ in range(3)])
        J = s.kin.J_hat(x, q, c.theta_k)
        J6, H = known.flange_jacobian(q)
        Jr = J6[:3].copy()
        r = H[:3, 3].copy()
        qr = np.zeros(7)
        cost = add_null_space(qr, q, J, x, np.ones(3, bool), Jr, r, c.T_c + c.T_w, qi, lo, hi, prm)
        assert cost > 0 and np.linalg.norm(qr) > 1e-6
        assert np.max(np.abs(J @ qr)) <= 1e-11 * np.linalg.norm(J) * np.linalg.norm(qr)
        # marker 1 seen, 2 and 3 not, the Cartesian term acting (c = 0, the flange 10 cm off the box centre)
        r_out = s.box.centre + np.array([0.0, 0.0, 0.1])
        qr2 = np.zeros(7)
        add_null_space(qr2, q, J, x, np.array([True, False, False]), Jr, r_out, 0.0, qi, lo, hi, prm)
        A = np.vstack([J[:2], Jr])
        assert np.linalg.norm(qr2) > 1e-6
        assert np.max(np.abs(A @ qr2)) <= 1e-11 * np.linalg.norm(A) * np.linalg.norm(qr2)
        checked += 1
    assert checked == 30


def test_k_null_zero_leaves_q_r_bit_for_bit_and_computes_nothing(panda_setup):
    c = panda_setup.controller
    qi, lo, hi, prm = c.null_space
    prm = prm.copy()
    prm[0] = 0.0
    qr = np.random.default_rng(7).normal(size=7)
    before = qr.copy()
    q = np.array(panda_setup.known.angle_upper) - 1e-3  # at the limits: ψ would be large
    cost = add_null_space(qr, q, np.zeros((6, 7)), np.zeros(6), np.ones(3, bool), np.zeros((3, 7)), np.zeros(3),
                          0.0, qi, lo, hi, prm)
    assert cost == 0.0 and qr.tobytes() == before.tobytes()


def test_with_k_null_zero_a_markers_run_is_the_run_without_the_call(monkeypatch):
    """A short ur5_markers run (k_null = 0, the default) gives the same log, bit for bit, as the same run with the
    posture call replaced by nothing: the call changes nothing when off."""
    import rfc.markers as mk
    from rfc.setup import build
    from rfc.simulation import simulate

    cfg = config.load(EXP / "ur5_markers.toml")
    assert cfg["controller"]["null_space_gain"] == 0.0
    a = simulate(build(cfg), duration=0.6).log
    monkeypatch.setattr(mk, "add_null_space", lambda *args: 0.0)
    b = simulate(build(config.load(EXP / "ur5_markers.toml")), duration=0.6).log
    assert a.keys() == b.keys()
    for key in a:
        assert np.asarray(a[key]).tobytes() == np.asarray(b[key]).tobytes(), key


def test_short_panda_run_near_a_limit_keeps_a_larger_margin_with_the_term_on():
    """The Panda with 3 markers started with joint 7 near its upper limit (margin 0.051 of its range): after 3 s its
    margin (distance to its nearest limit / range) is larger with the posture term on than off (0.106 against 0.064
    measured; while the box acts with every marker seen, 2m + 3 = 9 >= n rows leave no null space), and
    the summary's keys are the hand computation from the log and the URDF limits."""
    import pinocchio as pin

    from rfc.results import summarize
    from rfc.setup import build
    from rfc.simulation import simulate

    out = {}
    for k in (0.0, 1.0):
        cfg = config.load(PANDA)
        cfg["controller"]["null_space_gain"] = k
        cfg["controller"]["null_space_margin"] = 0.25  # pinned: the numbers below were measured with these
        cfg["gains"]["alpha_x"] = 1.0
        cfg["start"]["q"] = [0.0, -0.457, 0.0, -2.201, 0.0, 1.051, 2.6]
        s = build(cfg)
        res = simulate(s, duration=3.0)
        summ = summarize(res)
        q = res.log["q"]
        model = s.known.model
        lo, hi = np.array(model.lowerPositionLimit), np.array(model.upperPositionLimit)
        per = np.min(np.minimum(q - lo, hi - q) / (hi - lo), axis=0)
        np.testing.assert_allclose(summ["joint_limit_margin_per_joint"], per, rtol=0, atol=1e-12)
        assert summ["joint_limit_margin_min"] == pytest.approx(per.min(), abs=1e-12)
        out[k] = np.minimum(q[-1] - lo, hi - q[-1]) / (hi - lo)  # the margin at the end
    start = (2.8973 - 2.6) / (2 * 2.8973)  # joint 7's margin at the start (URDF limits ±2.8973 rad)
    assert out[1.0][6] > out[0.0][6] + 0.03, out  # measured: 0.106 on, 0.064 off
    assert out[1.0][6] > start + 0.04, out


def test_joint_limit_margin_summary_against_a_hand_computation():
    t_angles = np.array([[0.0, 1.0, 5.0], [0.5, -0.5, -5.0], [0.9, 0.0, 2.0]])
    lo = np.array([-1.0, -1.0, -np.inf])
    hi = np.array([1.0, 2.0, np.inf])
    s = joint_limit_margin_summary(t_angles, lo, hi, ["a", "b", "c"])
    # joint 1: min over (1, 0.5, 0.1)/2 → 0.05; joint 2: range 3, distances (1, 0.5, 1) → 0.5/3; joint 3: no limits
    assert s["joint_limit_margin_per_joint"][0] == pytest.approx(0.05)
    assert s["joint_limit_margin_per_joint"][1] == pytest.approx(0.5 / 3)
    assert s["joint_limit_margin_per_joint"][2] is None
    assert s["joint_limit_margin_min"] == pytest.approx(0.05)
    assert s["joint_limit_margin_joint"] == 1 and s["joint_limit_margin_name"] == "a"
    beyond = joint_limit_margin_summary(np.array([[1.2, 0.0, 0.0]]), lo, hi)
    assert beyond["joint_limit_margin_min"] == pytest.approx(-0.1)
    none = joint_limit_margin_summary(np.zeros((2, 1)), np.array([-np.inf]), np.array([np.inf]))
    assert none["joint_limit_margin_min"] is None


# ------------------------------------------------------------------ config errors

@pytest.mark.parametrize("key,value,allowed", [
    ("null_space_gain", -1.0, ">= 0.0"),
    ("null_space_margin", 0.0, "> 0.0"),
    ("null_space_margin", 0.6, "<= 0.5"),
    ("null_space_band", 0.0, "> 0.0"),
])
def test_bad_null_space_values_name_key_value_and_range(key, value, allowed):
    lines = [ln for ln in PANDA.read_text().splitlines() if not ln.startswith(key)]
    text = "\n".join(lines).replace("[controller]", f"[controller]\n{key} = {value}")
    with pytest.raises(ConfigError) as e:
        config.loads(text)
    assert e.value.key == f"controller.{key}"
    msg = str(e.value)
    assert f"controller.{key}" in msg and allowed in msg and str(value) in msg


def test_null_space_gain_with_one_point_is_refused_by_name():
    from rfc.setup import build

    cfg = config.load(EXP / "panda.toml")
    cfg["controller"]["null_space_gain"] = 0.5
    with pytest.raises(ConfigError) as e:
        build(cfg)
    assert e.value.key == "controller.null_space_gain" and "m > 1" in str(e.value)


def test_null_space_params_unpack_by_name_to_their_inputs():
    """The packed constants read back by name (rfc.redundancy.NULL_SPACE_PRM) are the values given: the table, not
    integer offsets, is what null_space_params and the kernels share."""
    from rfc.redundancy import BOX_BAND, NULL_SPACE_PRM, N_PRM, nget, nview, null_space_params
    from rfc.regions import CartesianBox, ImageRegions

    reg = ImageRegions([0.3, -0.3], [4.5, 4.2], 4, 0.6, [4.3, 3.7], [-3.7, -4.3], N=4, k_xE=1.0, k_T=1.0, delta=0.5)
    box = CartesianBox([0.6, -0.1, 0.5], [0.06, 0.07, 0.08], [1.0, 0.0, 1.0], N=4)
    p = null_space_params(1.5, 0.25, 0.1, 3.0, 2.0, reg, box)
    assert p.shape == (N_PRM,) == (NULL_SPACE_PRM.end,)
    v = NULL_SPACE_PRM.unpack(p)
    want = {"k_null": 1.5, "margin": 0.25, "band": 0.1, "T_c": 3.0, "T_w": 2.0, "x_E": reg.x_E, "a": reg.a,
            "n_E": reg.n_E, "box_centre": box.centre, "box_half": box.half, "box_mask": box.mask, "beta": BOX_BAND}
    assert set(v) == set(want)
    for k, w in want.items():
        np.testing.assert_array_equal(v[k], np.ravel(w), err_msg=k)
        np.testing.assert_array_equal(nview(p, k), np.ravel(w), err_msg=k)
    assert nget(p, "k_null") == 1.5 and nget(p, "n_E") == reg.n_E
