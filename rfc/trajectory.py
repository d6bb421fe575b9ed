"""Desired image trajectories x_d(t) = x_c + w x_v(t) (eq. 23).

A trajectory gives the constant part x_c and the time-varying part x_v(t) with
its derivative; the weight w (:func:`rfc.regions.weight`) is applied by the
controller. Units: image units (volts for the PSD camera), seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError


@dataclass(frozen=True)
class CircleTrajectory:
    """x_v(t) = radius · (cos(ω t + φ₀), sin(ω t + φ₀)) about ``centre`` = x_c.

    The paper's experiment: centre (3.12, 1.57) V, radius 0.7 V, ω = 0.4 rad/s.
    """

    centre: tuple[float, float]
    radius: float
    omega: float
    phase: float = 0.0

    def __post_init__(self):
        c = np.asarray(self.centre, float).reshape(-1)
        if c.size != 2 or not np.all(np.isfinite(c)):
            raise ConfigError("trajectory.centre", self.centre, "2 finite numbers (image units)")
        object.__setattr__(self, "centre", (float(c[0]), float(c[1])))
        if not (math.isfinite(self.radius) and self.radius >= 0):
            raise ConfigError("trajectory.radius", self.radius, "a finite number >= 0 (image units; 0: a set-point)")
        if not (math.isfinite(self.omega) and self.omega != 0):
            raise ConfigError("trajectory.omega", self.omega, "a finite non-zero number (rad/s)")

    @property
    def period(self) -> float:
        """Period of the circle (s)."""
        return 2.0 * math.pi / abs(self.omega)

    def evaluate(self, t: float, out: np.ndarray) -> None:
        """Write [x_v,h, x_v,v, ẋ_v,h, ẋ_v,v] at time t (s) into ``out`` (4,)."""
        a = self.omega * t + self.phase
        c = math.cos(a) * self.radius
        s = math.sin(a) * self.radius
        out[0] = c
        out[1] = s
        out[2] = -self.omega * s
        out[3] = self.omega * c

    def sample(self, t: np.ndarray, w: np.ndarray | float = 1.0) -> np.ndarray:
        """x_d at times t (s) for weights w: (len(t), 2)."""
        t = np.asarray(t, float)
        a = self.omega * t + self.phase
        w = np.broadcast_to(np.asarray(w, float), t.shape)
        return np.stack(
            [self.centre[0] + w * self.radius * np.cos(a), self.centre[1] + w * self.radius * np.sin(a)], axis=-1
        )
