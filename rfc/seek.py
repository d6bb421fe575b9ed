"""The seek (spec 8.5 e): move the Cartesian box while the tip is not yet in view.

When the flange has settled (slower than ``settle_speed`` for ``settle_s``: in its box,
or held where the Cartesian and image pulls balance, spec 8.4 a) and the camera has
not yet seen the tip inside the reference region,
the box centre r_c moves at ``seek_speed`` to the next flange position the declared
bounds allow (:func:`rfc.design.seek_centres`: for every tool × camera hypothesis,
the flange position that puts that tip on x_c), and the flange settles again. The
seek ends

* ``found``: the tip has been seen well inside the reference region, where the
  trajectory clock runs at least at half its rate (g(x) ≥ ½, f_Er ≤ −δ/2), for
  ``settle_s`` without a break: the box stays where it is
  and vision takes over (the clock, then the fade of spec 8.5 d). A tip that enters
  the reference region while the box moves stops the box there; one that only passes
  through it (it leaves again before ``settle_s``) does not end the seek, which
  goes on from where the box stopped. (Robustness draw 127 once ended its seek
  when the tip passed f_Er ≤ 0, then held it at the region's edge, where the clock
  ran at 1.5 % of its rate and the fade never came: stalled for 47 s.)
* ``exhausted``: every position was visited and the tip was never found: the run's
  outcome is ``never_entered`` and its reason says so.

While the tip is seen but not yet well inside the reference region (in view outside the
external region, where the image potentials are flat, or held where the pulls
balance), a settled flange instead shifts the box by ``guide(x)``: the displacement on
the motion plane between the nominal camera's back-projections of x and of x_c (a
Newton step with the nominal camera), at most ``max_guided`` times.

**V during the seek.** P_C(r; r_c) is time-varying while r_c moves, so V̇ gains the
explicit term ∂P_C/∂r_c · ṙ_c = −k_p α_r Δε_rᵀ ṙ_c (the law cancels every other term
as before): V may rise, by at most k_p α_r max|Δε_r| · seek_speed per second and
k_p α_r max|Δε_r| · (path length) over the whole seek, finite because the bounded
potential's gradient is (:meth:`rfc.regions.CartesianBox.max_gradient`) and the path
is finite (a tour of len(centres) positions and at most max_guided guided shifts). The controller knows this term (it moves r_c), so the energy oracle
of :mod:`rfc.monitor` subtracts it per step (``seek_energy`` in the summary).

The seek reads only the flange position (joint encoders and the known arm) and
whether the camera sees the tip: nominal knowledge and measurements.
"""

from __future__ import annotations

import numpy as np

SEEK_STATES = ("settling", "moving", "found", "exhausted")


class Seek:
    """The seek's state machine; :meth:`update` is called once per control step.

    While the box settles, the state is looked at every ``check_s`` (10 ms) only: the
    flange's speed over that interval, the time the tip has been well inside. That keeps
    the seek's Python out of most steps (looking at every one cost 15–21 µs a step, a third
    to a half of a step, in timings on the shared machine that varied that much); while the
    box moves it advances every step.

    Args:
        centres: the flange positions to visit, in order (m, k × 3).
        start: the box's designed centre (m, 3).
        half, mask: the box's half-widths and constrained coordinates.
        speed: how fast r_c moves (m/s); settle_speed (m/s) and settle_s (s): "settled".
        dt: the control period (s).
        regions: the image regions (f_Er decides "found").
    """

    def __init__(self, centres, start, half, mask, speed: float, settle_speed: float, settle_s: float, dt: float,
                 regions, guide=None, max_guided: int = 8, check_s: float = 0.01):
        self.centres = [np.asarray(c, float) for c in centres]
        self.start = np.asarray(start, float).copy()
        self.half = np.asarray(half, float)
        self.mask = np.asarray(mask, float) > 0
        self.speed, self.settle_speed, self.settle_s, self.dt = float(speed), float(settle_speed), float(settle_s), dt
        self.every = max(1, int(round(float(check_s) / dt)))  # steps between two looks while settling
        self.regions = regions
        self.guide, self.max_guided = guide, int(max_guided)
        self.reset()

    def reset(self) -> None:
        self.centre = self.start.copy()
        self.state = "settling"
        self.next = 0  # index of the next centre to visit
        self.settled_for = 0.0
        self.tick = 0  # steps since the last look while settling
        self.inside_for = 0.0  # s the tip has been seen in the reference region without a break
        self.r_prev = None
        self.path_m = 0.0
        self.found_s = None
        self.exhausted_s = None
        self.visited = 0
        self.guided = 0
        self.target = None  # the centre the box is moving to; kept while a pass through the region stops it

    @property
    def active(self) -> bool:
        return self.state in ("settling", "moving")

    def update(self, t: float, r, x) -> bool:
        """Advance by one step given the flange position r (m) and the measured x (None unseen).

        Returns True when the box centre moved (read :attr:`centre`).
        """
        if not self.active:
            return False
        if self.state == "settling":
            self.tick += 1
            if self.tick < self.every:
                return False
            self.tick = 0
            h = self.every * self.dt  # the time since the last look
        else:
            h = self.dt
        r = np.asarray(r, float)
        inside = x is not None and self.regions.f_Er(x) <= -0.5 * self.regions.delta
        self.inside_for = self.inside_for + h if inside else 0.0
        if self.inside_for >= self.settle_s - 1e-9:
            self.state = "found"
            self.found_s = t
            return False
        r_prev, self.r_prev = self.r_prev, r.copy()
        if inside and self.state == "moving":  # stop the box where the tip came into the reference region
            self.state = "settling"  # (its target stays: if the tip leaves again, the box goes on to it)
            self.settled_for = 0.0
            return False
        if self.state == "settling":
            speed = 0.0 if r_prev is None else float(np.linalg.norm((r - r_prev)[self.mask])) / h
            self.settled_for = self.settled_for + h if speed < self.settle_speed else 0.0
            if self.settled_for < self.settle_s - 1e-9 or inside:
                return False
            if x is not None and self.guide is not None and self.guided < self.max_guided:
                # seen, not yet in the reference region: shift the box by what the nominal camera says
                # separates the tip from x_c on the plane (a Newton step with the nominal camera)
                self.target = self.centre + np.where(self.mask, self.guide(x), 0.0)
                self.guided += 1
            elif self.target is not None:
                pass  # on to the target the pass through the reference region interrupted
            elif self.next < len(self.centres):
                self.target = self.centres[self.next]
                self.next += 1
            else:
                self.state = "exhausted"
                self.exhausted_s = t
                return False
            self.state = "moving"
        target = self.target
        d = target - self.centre
        dist = float(np.linalg.norm(d))
        step = self.speed * self.dt
        if dist <= step:
            self.centre = target.copy()
            self.target = None
            self.path_m += dist
            self.visited += 1
            self.state = "settling"
            self.settled_for = 0.0
        else:
            self.centre = self.centre + d * (step / dist)
            self.path_m += step
        return True

    def summary(self) -> dict:
        """What the seek did, for the run's summary."""
        return {"state": self.state, "positions": len(self.centres), "visited": self.visited, "guided": self.guided,
                "path_m": self.path_m, "found_s": self.found_s, "exhausted_s": self.exhausted_s}


class PlaneGuide:
    """guide(x): the displacement (m, 3) on the motion plane from the nominal camera's back-projection of the
    image point x to that of x_c (what the seek shifts the box by while the tip is seen)."""

    def __init__(self, camera_nominal, x_c, plane_point, plane_normal):
        self.camera, self.plane_point, self.plane_normal = camera_nominal, plane_point, plane_normal
        self.target = camera_nominal.backproject_to_plane(np.asarray(x_c, float), plane_point, plane_normal)

    def __call__(self, x) -> np.ndarray:
        return self.target - self.camera.backproject_to_plane(np.asarray(x, float), self.plane_point,
                                                              self.plane_normal)
