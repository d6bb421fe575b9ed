"""Issue #18, item 2: the stacked law is continuous as a marker leaves the view while x_d moves.

The feed-forward is the continuous inverse of the seen rows weighted by each marker's region weight g_a
(rfc.markers.MarkerController.feed_forward); the pseudo-inverse of the seen rows alone (the first round's)
jumps when the seen set changes, which the mutation below shows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rfc.config import load

EXAMPLE = Path(__file__).resolve().parent.parent / "rfc" / "experiments" / "ur5_markers.toml"


@pytest.fixture(scope="module")
def setup():
    from rfc.setup import build
    from rfc.trajectory import CircleTrajectory, PatternTrajectory

    cfg = load(EXAMPLE)
    P = np.asarray(build(cfg).trajectory.centre, float).reshape(-1, 2)  # the example's pattern at rest
    path = CircleTrajectory(tuple(P[0]), 0.05, 1.0)
    return build(cfg, trajectory=PatternTrajectory(P, path, rotation_deg=5.0))


def _images(setup, q):
    r, R, _, _ = setup.known.kinematics(q)
    P = np.asarray(setup.cfg["tool"]["nominal_markers"], float)
    return np.concatenate([setup.camera_nominal.project(r + R @ p)[0] for p in P])


def _pose(setup):
    """The joint angles at which the nominal markers' nominal image is the pattern's x_c (Gauss-Newton from q0)."""
    from rfc.design import flange_configuration, reference_q

    target = np.asarray(setup.trajectory.centre, float)
    start = dict(setup.cfg["start"], q="auto")  # from the design's reference posture, the flange at the box centre
    q = flange_configuration(setup.known, setup.box.centre, reference_q(setup.known, start), [1.0, 1.0, 1.0])
    for _ in range(100):  # damped Gauss-Newton
        e = _images(setup, q) - target
        if np.linalg.norm(e) < 1e-10:
            break
        J = np.column_stack([(_images(setup, q + 1e-7 * u) - _images(setup, q)) / 1e-7 for u in np.eye(len(q))])
        step = np.linalg.solve(J.T @ J + 1e-6 * np.trace(J.T @ J) * np.eye(len(q)), J.T @ e)
        q -= step / max(1.0, np.linalg.norm(step) / 0.2)
    assert np.linalg.norm(_images(setup, q) - target) < 1e-8
    return q


def _sweep(setup, steps=600):
    """q̂˙_r (steps, n) while marker 3 moves from halfway to its x_c out through its reference region's rim and then out of the
    external region (no longer seen); markers 1, 2 stay at their x_c; the clock runs, so x_d moves."""
    c = setup.controller
    c.reset()
    c._v["confidence"][0] = c.T_c + c.T_w  # the weight w = 1: the pattern moves
    c._v["clock"][0] = 2.0
    reg = setup.regions
    xc = np.asarray(setup.trajectory.centre, float).reshape(-1, 2)
    d = (xc[2] - reg.x_E) / np.linalg.norm(xc[2] - reg.x_E)
    # the distance along d from x_E to the external region's rim (superellipse of half-widths a, exponent n_E)
    s_out = float(np.sum(np.abs(d / reg.a) ** reg.n_E) ** (-1.0 / reg.n_E))
    s0 = 0.5 * float(np.linalg.norm(xc[2] - reg.x_E))  # from well inside its reference region (g_3 = 1)
    q, qd = _pose(setup), np.zeros(setup.known.nv)
    out, seen3, g3 = [], [], []
    cw = np.empty(2)
    from rfc.regions import weight

    for k in range(steps):
        s = s0 + (1.05 * s_out - s0) * k / (steps - 1)
        x = np.concatenate([xc[0], xc[1], reg.x_E + s * d])
        f = float(np.sum(np.abs((x[4:6] - reg.x_E) / reg.a) ** reg.n_E) - 1.0)
        seen = np.array([True, True, f < 0.0])
        c.step_markers(k * c.dt, q, qd, np.concatenate([x, np.zeros(6)]), seen)
        out.append(c.qr_d.copy())
        seen3.append(seen[2])
        g3.append(weight(x[4:6], reg.x_E, reg.a, reg.n_E, reg.kappa, reg.delta, cw))
    return np.array(out), np.array(seen3), np.array(g3)


def _jumps(qr, seen3, g3):
    d = np.linalg.norm(np.diff(qr, axis=0), axis=1)
    k0 = int(np.flatnonzero(~seen3)[0])  # the first step without marker 3
    assert seen3[:k0].all() and g3[0] > 0.99 and g3[k0 - 1] == 0.0  # it passed its rim before it left
    return d, k0


def test_no_step_in_the_reference_velocity_when_a_marker_leaves(setup):
    qr, seen3, g3 = _sweep(setup)
    d, k0 = _jumps(qr, seen3, g3)
    typical = np.median(d)
    assert typical > 0.0  # x_d moves: q̂˙_r changes at every step
    # the step at the leave (k0 - 1 -> k0) and the largest over the whole sweep, against the typical one
    assert d[k0 - 1] <= 3.0 * typical, (d[k0 - 1], typical)
    assert d.max() <= 20.0 * typical, (d.max(), typical)


def test_the_seen_rows_pseudo_inverse_jumps(setup, monkeypatch):
    """The mutation: the first round's feed-forward (the pseudo-inverse of every seen marker's rows, h_a = 1 for a
    seen marker) steps when marker 3 leaves; the test above would catch it."""
    from rfc.markers import MarkerController

    orig = MarkerController.feed_forward
    monkeypatch.setattr(MarkerController, "feed_forward",
                        lambda self, J, y, h, t=0.0: orig(self, J, y, (np.asarray(h) > 0) | self._seen_now, t))
    monkeypatch.setattr(MarkerController, "_seen_now", property(lambda self: self._v["seen_used"] > 0), raising=False)
    qr, seen3, g3 = _sweep(setup)
    d, k0 = _jumps(qr, seen3, g3)
    assert d[k0 - 1] > 10.0 * np.median(d), (d[k0 - 1], np.median(d))


def test_feed_forward_is_the_pseudo_inverse_at_binary_weights_and_continuous_between(setup):
    c = setup.controller
    rng = np.random.default_rng(2)
    J = rng.normal(size=(6, 6))
    y = rng.normal(size=6)
    full = np.linalg.solve(J, y)
    np.testing.assert_allclose(c.feed_forward(J, y, [1, 1, 1]), full, rtol=1e-10)
    J12 = J[:4]
    np.testing.assert_allclose(c.feed_forward(J, y, [1, 1, 0]), J12.T @ np.linalg.solve(J12 @ J12.T, y[:4]),
                               rtol=1e-10)
    # continuous in h_3 at both ends, and the blend of the two in between
    np.testing.assert_allclose(c.feed_forward(J, y, [1, 1, 1e-9]), c.feed_forward(J, y, [1, 1, 0]), atol=1e-7)
    np.testing.assert_allclose(c.feed_forward(J, y, [1, 1, 1 - 1e-9]), full, atol=1e-7)
    np.testing.assert_allclose(c.feed_forward(J, y, [1, 1, 0.25]),
                               0.25 * full + 0.75 * c.feed_forward(J, y, [1, 1, 0]), rtol=1e-10)
    assert not np.any(c.feed_forward(J, y, [0, 0, 0]))
