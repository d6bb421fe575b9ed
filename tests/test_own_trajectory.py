"""Extensibility by test (issue #15): a trajectory written here, outside rfc, runs in rfc's loop.

:class:`Rose` has only the trajectory protocol of :mod:`rfc.trajectory` (``centre``, ``x_v(s)``,
``dx_v(s)``, ``period``); it is not a subclass of anything in rfc. The run's logged x_d is checked
against the object's own values (to the fit error the run reports), for both reference laws.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfc.experiments import paper_config, with_changes
from rfc.setup import build
from rfc.simulation import simulate


class Rose:
    """A three-petalled rose r = A cos(3 a) about x_c, a = ω s: a user's own trajectory."""

    def __init__(self, centre, A, omega):
        self.centre, self.A, self.omega = tuple(centre), float(A), float(omega)
        self.period = math.pi / abs(omega)  # the rose with an odd petal count closes after a = π
        self.calls = 0

    def x_v(self, s):
        self.calls += 1
        a = self.omega * s
        r = self.A * math.cos(3 * a)
        return np.array([r * math.cos(a), r * math.sin(a)])

    def dx_v(self, s):
        a = self.omega * s
        r = self.A * math.cos(3 * a)
        dr = -3 * self.A * self.omega * math.sin(3 * a)
        w = self.omega
        return np.array([dr * math.cos(a) - r * w * math.sin(a), dr * math.sin(a) + r * w * math.cos(a)])


def _rose_xv(A, omega, s):
    a = omega * np.asarray(s)
    r = A * np.cos(3 * a)
    return np.c_[r * np.cos(a), r * np.sin(a)]


def test_own_trajectory_runs_on_the_clock():
    rose = Rose((3.12, 1.57), 0.4, 0.15)
    setup = build(paper_config(), trajectory=rose)
    assert rose.calls > 0  # compiled from the object itself
    tr = setup.trajectory
    assert tr.kind == "python: Rose" and tr.periodic and tr.span == pytest.approx(math.pi / 0.15)
    assert tr.fit_error < 1e-9
    result = simulate(setup, duration=15.0)
    log = result.log
    tau = np.maximum(0.0, log["clock"] - setup.cfg["cartesian"]["fade_s"])
    expect = np.asarray(rose.centre) + log["w"][:, None] * _rose_xv(0.4, 0.15, tau)
    assert np.abs(log["x_d"] - expect).max() <= tr.fit_error + 1e-12
    assert tau.max() > 4.0 and log["w"].max() == 1.0  # it was under way, at its full size
    err = np.linalg.norm(log["x"] - log["x_d"], axis=1)[log["t"] > 10.0]
    assert np.sqrt(np.mean(err ** 2)) < 0.01  # and the tip followed it


def test_own_trajectory_runs_with_the_papers_law():
    rose = Rose((3.12, 1.57), 0.4, 0.2)
    # the paper's law as this test was written for it: no projection and (since issue #16 made it the default)
    # no conditioned rate bound. Without the projection Ĵ passes through rank loss here (σ_min²/σ_max² down to
    # 1.5e-7); the conditioned bound slows θ̂_k on the way there and so holds Ĵ near it (8e-6), and the torque
    # reaches 5.2 x the effort limit at 1.69 s (torque_limit; docs/theory.md). This test is about the trajectory.
    cfg = with_changes(paper_config(), {"controller": {"reference": "paper"}, "cartesian": {"fade_s": 0.0},
                                        "adaptation": {"projection": False, "rate_conditioning": False}})
    setup = build(cfg, trajectory=rose)
    result = simulate(setup, duration=6.0)
    log = result.log
    expect = np.asarray(rose.centre) + log["w"][:, None] * _rose_xv(0.4, 0.2, log["t"])  # x_v(t) on time itself
    assert np.abs(log["x_d"] - expect).max() <= setup.trajectory.fit_error + 1e-12
    # x_v took part: x_d left x_c by far more than the fit error (w(x) is small here: the tip stays near the
    # reference region's edge in 10 s of the paper's law without the fade)
    assert np.abs(log["x_d"] - np.asarray(rose.centre)).max() > 1e-3
