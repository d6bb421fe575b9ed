"""The desired image trajectory of the paper: x_d = x_c + w x_v(t)."""

import math

import numpy as np
import pytest

from rfc.errors import ConfigError
from rfc.trajectory import CircleTrajectory


def test_paper_circle_and_its_derivative():
    tr = CircleTrajectory((3.12, 1.57), 0.7, 0.4)
    out = np.empty(4)
    for t in (0.0, 1.3, 7.9, 42.0):
        tr.evaluate(t, out)
        np.testing.assert_allclose(out[:2], [0.7 * math.cos(0.4 * t), 0.7 * math.sin(0.4 * t)], rtol=1e-14)
        h = 1e-6
        a, b = np.empty(4), np.empty(4)
        tr.evaluate(t + h, a)
        tr.evaluate(t - h, b)
        np.testing.assert_allclose(out[2:], (a[:2] - b[:2]) / (2 * h), rtol=1e-7)
    np.testing.assert_allclose(tr.sample([0.0], 1.0), [[3.82, 1.57]])
    np.testing.assert_allclose(tr.sample([5.0], 0.0), [[3.12, 1.57]])  # w = 0: x_d = x_c
    assert tr.period == pytest.approx(2 * math.pi / 0.4)


@pytest.mark.parametrize("kw,key", [({"radius": -1.0}, "trajectory.radius"), ({"omega": 0.0}, "trajectory.omega"),
                                    ({"centre": (1.0,)}, "trajectory.centre")])
def test_bad_trajectory_is_refused(kw, key):
    args = {"centre": (3.12, 1.57), "radius": 0.7, "omega": 0.4, **kw}
    with pytest.raises(ConfigError, match=key):
        CircleTrajectory(**args)
