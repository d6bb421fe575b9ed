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
from numba import njit

from .regions import superellipse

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


# ----------------------------------------------------------------------------- the seek compiled (issue #19)
# :meth:`Seek.update` as a numba function on the seek's state packed into one float64 array, so that the
# compiled loop (rfc/compiled.py) runs the seek's steps too. The same arithmetic in the same order (the
# norms as numpy.linalg.norm's √(Σ xᵢ²), left to right: the same bits, tests/test_compiled_loop.py); the one
# branch it does not take is the guided shift (it calls the nominal camera's back-projection in Python): there
# it leaves the state as it was and returns SEEK_PYTHON, and the caller runs :meth:`Seek.update` for that step.

SEEK_PYTHON = -1  # seek_update: this step's update needs Python (the guide); nothing was changed

# the packed state (pack_state / unpack_state)
SK_STATE, SK_NEXT, SK_SETTLED, SK_TICK, SK_INSIDE, SK_HAS_PREV = 0, 1, 2, 3, 4, 5
SK_RPREV, SK_PATH, SK_FOUND, SK_EXHAUSTED, SK_VISITED, SK_GUIDED, SK_HAS_TARGET = 6, 9, 10, 11, 12, 13, 14
SK_TARGET, SK_CENTRE, SK_SIZE = 15, 18, 21
# the parameters (pack_params): speed, settle_speed, settle_s, dt, every, max_guided, has_guide, delta
SP_SPEED, SP_SETTLE_SPEED, SP_SETTLE_S, SP_DT, SP_EVERY, SP_MAX_GUIDED, SP_GUIDE, SP_DELTA, SP_SIZE = range(9)


def pack_params(seek: Seek) -> tuple:
    """(params, centres (K, 3), mask (3,) 0/1, x_E (2,), semi (2,) = κ a) of ``seek`` for :func:`seek_update`."""
    rg = seek.regions
    par = np.array([seek.speed, seek.settle_speed, seek.settle_s, seek.dt, seek.every, seek.max_guided,
                    1.0 if seek.guide is not None else 0.0, rg.delta], dtype=float)
    centres = np.array(seek.centres, dtype=float).reshape(-1, 3)
    return (par, centres, seek.mask.astype(float), np.asarray(rg.x_E, float).copy(),
            np.asarray(rg.kappa * rg.a, float).copy())


def pack_state(seek: Seek, st: np.ndarray) -> None:
    """The state of ``seek`` into ``st`` (SK_SIZE,)."""
    st[SK_STATE] = SEEK_STATES.index(seek.state)
    st[SK_NEXT] = seek.next
    st[SK_SETTLED] = seek.settled_for
    st[SK_TICK] = seek.tick
    st[SK_INSIDE] = seek.inside_for
    st[SK_HAS_PREV] = 0.0 if seek.r_prev is None else 1.0
    st[SK_RPREV:SK_RPREV + 3] = 0.0 if seek.r_prev is None else seek.r_prev
    st[SK_PATH] = seek.path_m
    st[SK_FOUND] = np.nan if seek.found_s is None else seek.found_s
    st[SK_EXHAUSTED] = np.nan if seek.exhausted_s is None else seek.exhausted_s
    st[SK_VISITED] = seek.visited
    st[SK_GUIDED] = seek.guided
    st[SK_HAS_TARGET] = 0.0 if seek.target is None else 1.0
    st[SK_TARGET:SK_TARGET + 3] = 0.0 if seek.target is None else seek.target
    st[SK_CENTRE:SK_CENTRE + 3] = seek.centre


def unpack_state(seek: Seek, st: np.ndarray) -> None:
    """``st`` back into ``seek`` (the inverse of :func:`pack_state`)."""
    seek.state = SEEK_STATES[int(st[SK_STATE])]
    seek.next = int(st[SK_NEXT])
    seek.settled_for = float(st[SK_SETTLED])
    seek.tick = int(st[SK_TICK])
    seek.inside_for = float(st[SK_INSIDE])
    seek.r_prev = st[SK_RPREV:SK_RPREV + 3].copy() if st[SK_HAS_PREV] else None
    seek.path_m = float(st[SK_PATH])
    seek.found_s = None if np.isnan(st[SK_FOUND]) else float(st[SK_FOUND])
    seek.exhausted_s = None if np.isnan(st[SK_EXHAUSTED]) else float(st[SK_EXHAUSTED])
    seek.visited = int(st[SK_VISITED])
    seek.guided = int(st[SK_GUIDED])
    seek.target = st[SK_TARGET:SK_TARGET + 3].copy() if st[SK_HAS_TARGET] else None
    seek.centre = st[SK_CENTRE:SK_CENTRE + 3].copy()


@njit(cache=True)
def seek_update(st, work, par, centres, mask, x_E, semi, n_E, t, r, x, seen, grad):
    """:meth:`Seek.update` on the packed state ``st`` (``work``: SK_SIZE scratch; ``grad``: 2 scratch): 1 when
    the box centre moved (``st[SK_CENTRE:]``), 0 when not, SEEK_PYTHON when the step takes the guided shift
    (``st`` unchanged: the caller runs :meth:`Seek.update`). ``seen``: the tip is seen (x is x̂). ``n_E``: the
    regions' exponent as they hold it (an int: ``d ** (n - 1)`` is then numba's integer power, as in
    :meth:`rfc.regions.ImageRegions.f_Er`)."""
    s = st[SK_STATE]
    if s != 0.0 and s != 1.0:  # not active
        return 0
    for c in range(SK_SIZE):
        work[c] = st[c]
    if s == 0.0:
        work[SK_TICK] += 1.0
        if work[SK_TICK] < par[SP_EVERY]:
            st[SK_TICK] = work[SK_TICK]
            return 0
        work[SK_TICK] = 0.0
        h = par[SP_EVERY] * par[SP_DT]
    else:
        h = par[SP_DT]
    inside = seen and superellipse(x, x_E, semi, n_E, grad) <= -0.5 * par[SP_DELTA]
    work[SK_INSIDE] = work[SK_INSIDE] + h if inside else 0.0
    if work[SK_INSIDE] >= par[SP_SETTLE_S] - 1e-9:
        work[SK_STATE] = 2.0
        work[SK_FOUND] = t
        st[:] = work
        return 0
    had_prev = work[SK_HAS_PREV] != 0.0
    d0 = r[0] - work[SK_RPREV]
    d1 = r[1] - work[SK_RPREV + 1]
    d2 = r[2] - work[SK_RPREV + 2]
    work[SK_HAS_PREV] = 1.0
    for c in range(3):
        work[SK_RPREV + c] = r[c]
    if inside and s == 1.0:
        work[SK_STATE] = 0.0
        work[SK_SETTLED] = 0.0
        st[:] = work
        return 0
    if s == 0.0:
        speed = 0.0
        if had_prev:
            acc = 0.0
            if mask[0] > 0.0:
                acc += d0 * d0
            if mask[1] > 0.0:
                acc += d1 * d1
            if mask[2] > 0.0:
                acc += d2 * d2
            speed = np.sqrt(acc) / h
        work[SK_SETTLED] = work[SK_SETTLED] + h if speed < par[SP_SETTLE_SPEED] else 0.0
        if work[SK_SETTLED] < par[SP_SETTLE_S] - 1e-9 or inside:
            st[:] = work
            return 0
        if seen and par[SP_GUIDE] != 0.0 and work[SK_GUIDED] < par[SP_MAX_GUIDED]:
            return SEEK_PYTHON  # the guided shift: Python's update, from the state as it was
        elif work[SK_HAS_TARGET] != 0.0:
            pass
        elif work[SK_NEXT] < centres.shape[0]:
            j = int(work[SK_NEXT])
            for c in range(3):
                work[SK_TARGET + c] = centres[j, c]
            work[SK_HAS_TARGET] = 1.0
            work[SK_NEXT] += 1.0
        else:
            work[SK_STATE] = 3.0
            work[SK_EXHAUSTED] = t
            st[:] = work
            return 0
        work[SK_STATE] = 1.0
    e0 = work[SK_TARGET] - work[SK_CENTRE]
    e1 = work[SK_TARGET + 1] - work[SK_CENTRE + 1]
    e2 = work[SK_TARGET + 2] - work[SK_CENTRE + 2]
    dist = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    step = par[SP_SPEED] * par[SP_DT]
    if dist <= step:
        for c in range(3):
            work[SK_CENTRE + c] = work[SK_TARGET + c]
        work[SK_HAS_TARGET] = 0.0
        work[SK_PATH] += dist
        work[SK_VISITED] += 1.0
        work[SK_STATE] = 0.0
        work[SK_SETTLED] = 0.0
    else:
        f = step / dist
        work[SK_CENTRE] = work[SK_CENTRE] + e0 * f
        work[SK_CENTRE + 1] = work[SK_CENTRE + 1] + e1 * f
        work[SK_CENTRE + 2] = work[SK_CENTRE + 2] + e2 * f
        work[SK_PATH] += step
    st[:] = work
    return 1
