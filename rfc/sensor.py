"""The simulated camera sensor: sampling, noise and faults (latency, dropped frames, occluders).

:class:`CameraSensor` samples a :class:`rfc.camera.PinholeCamera` at its own rate, adds noise and
the faults of docs/reliability.md ("Sensor faults"), and hands out :class:`Measurement` objects
(or, on the hot path, writes [x, ẋ] into the caller's array). Its compiled kernel
:func:`sample_step` works on two flat arrays, laid out by name here (:class:`rfc.layout.Layout`):
``C``, the constants (:data:`SENSOR_C`), and ``st``, the state (:data:`SENSOR_ST`, then the latency
ring of :data:`RING_ENTRY` rows and the dropout block of (G, L) pairs, at the offsets C holds).
Kernels read them by name: ``cget(C, "noise_std")``, ``cview(C, "bounds")``, ``sget(st, "why")``,
``sput(st, "why", v)``. The tables stay in this file, the kernels' own (docs/quirks.md).

(Moved from rfc/camera.py; ``from rfc.camera import CameraSensor`` still works.)
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .camera import PinholeCamera, _finite_float, _positive
from .errors import ConfigError
from .layout import Layout, fixed_accessors, follow_sources

__all__ = ["CameraSensor", "Measurement", "dropout_schedule", "check_latency", "WHY_NAMES", "SENSOR_C", "SENSOR_ST"]

#: the constants of sample_step (CameraSensor's C)
SENSOR_C = Layout("sensor C", [
    ("proj", 12, False, "image/m", "Π = K [R_cw | t_cw], row-major"),
    ("bounds", 4, False, "image", "the sensor (u_min, u_max, v_min, v_max)"),
    ("exact", 1, False, "-", "1: velocity 'exact', 0: 'filtered'"),
    ("noise_std", 1, False, "image", "standard deviation of the noise"),
    ("filter_s", 1, False, "s", "τ of the velocity filter"),
    ("rate_hz", 1, False, "Hz", "frame rate"),
    ("latency_s", 1, False, "s", "delivery latency"),
    ("dropout_on", 1, False, "-", "1: the dropout schedule is on"),
    ("ring_cap", 1, False, "-", "capacity of the latency ring (frames)"),
    ("ring_off", 1, False, "-", "offset of the latency ring in st"),
    ("drop_off", 1, False, "-", "offset of the dropout block in st"),
    ("drop_pairs", 1, False, "-", "(G, L) pairs in the dropout block"),
    ("n_occluders", 1, False, "-", "number of occluders"),
    ("occluders", None, False, "image, s", "OCCLUDER rows: x0, y0, x1, y1, t_from, t_to each"),
])
#: the sensor's state (CameraSensor's st), then the ring and the dropout block
SENSOR_ST = Layout("sensor st", [
    ("has_prev", 1, False, "-", "1 when the last sample was in view (the velocity filter has a previous one)"),
    ("prev_t", 1, False, "s", "time of the last sample in view"),
    ("prev_u", 1, False, "image", "u of the last sample in view"),
    ("prev_v", 1, False, "image", "v of the last sample in view"),
    ("y_u", 1, False, "image/s", "the velocity filter's u̇"),
    ("y_v", 1, False, "image/s", "the velocity filter's v̇"),
    ("noise_i", 1, False, "-", "the next normal of the noise block"),
    ("next", 1, False, "periods", "the next sample instant"),
    ("seen", 1, False, "-", "1 when the held sample sees the tip"),
    ("taken", 1, False, "s", "the time the held frame was taken"),
    ("why", 1, False, "-", "why the held sample has no measurement (WHY_*)"),
    ("drop_start", 1, False, "frames", "where the current/next burst starts"),
    ("drop_end", 1, False, "frames", "the first frame after it"),
    ("drop_i", 1, False, "-", "the next pair of the drawn dropout block"),
    ("ring_head", 1, False, "-", "the latency ring's oldest entry"),
    ("ring_n", 1, False, "-", "entries waiting in the ring"),
    ("buffers", None, False, "-", "the latency ring (RING_ENTRY rows) at C's ring_off, the dropout block at drop_off"),
])
#: one frame waiting in the latency ring
RING_ENTRY = Layout("ring entry", [
    ("t_image", 1, False, "s", "the time the image was taken"),
    ("why", 1, False, "-", "WHY_* of the image"),
    ("x", 4, False, "image", "[u, v, u̇, v̇]"),
])
#: one occluder of C's tail
OCCLUDER = Layout("occluder", [
    ("rect", 4, False, "image", "x0, y0, x1, y1"),
    ("t_from", 1, False, "s", "there from"),
    ("t_to", 1, False, "s", "until (excluded)"),
])
cget, _cput, cview = fixed_accessors(SENSOR_C, "c")
sget, sput, sview = fixed_accessors(SENSOR_ST, "s")
rget, rput, rview = fixed_accessors(RING_ENTRY, "r")
oget, _oput, oview = fixed_accessors(OCCLUDER, "o")
_ST_SIZE = SENSOR_ST.end
_RING_WIDTH = RING_ENTRY.end
_OCC_WIDTH = OCCLUDER.end
#: public indices into the state array of :meth:`CameraSensor.kernel_arrays`: why there is no
#: measurement (WHY_*) and the time the held frame was taken (s)
ST_WHY, ST_TAKEN = SENSOR_ST.offset["why"], SENSOR_ST.offset["taken"]
_ROUND_OFF = 1e-6  # fraction of a sample period forgiven when comparing times
SAMPLE_NONE, SAMPLE_HELD, SAMPLE_NEW, SAMPLE_NO_V, SAMPLE_REFILL = 0, 1, 2, 3, 4  # codes of sample_step
SAMPLE_REFILL_DROPS, SAMPLE_OVERFLOW = 5, 6
#: why the controller has no measurement (CameraSensor.why, the log's ``sensor_why``)
WHY_SEEN, WHY_OUT_OF_VIEW, WHY_DROPPED, WHY_OCCLUDED, WHY_WAITING = 0, 1, 2, 3, 4
WHY_NAMES = ("measured", "out of view", "dropped", "occluded", "waiting for the first frame (latency)")


@njit(cache=True)
def _take_sample(C, st, t, p, v, have_v, noise, dropped, out):
    """One image of :class:`CameraSensor` (see :meth:`CameraSensor.sample`) into ``out`` = [u, v, u̇, v̇]:
    returns WHY_SEEN (0) when the tip is measured, else why not: WHY_OUT_OF_VIEW (Z ≤ 0 or off the
    sensor), WHY_OCCLUDED (its true image inside an occluder active at t), WHY_DROPPED (``dropped``: the frame is
    lost; the velocity filter keeps its state, so the next difference spans the gap); −1 when
    ``velocity="exact"`` needs the tip velocity and none was given. Python's float arithmetic, in
    the same order as :meth:`PinholeCamera.project`."""
    px = p[0]
    py = p[1]
    pz = p[2]
    Pi = cview(C, "proj")  # Π row-major: Pi[4 i + j] = Π_ij
    Z = Pi[8] * px + Pi[9] * py + Pi[10] * pz + Pi[11]
    if Z <= 0.0:
        sput(st, "has_prev", 0.0)
        return WHY_OUT_OF_VIEW
    u = (Pi[0] * px + Pi[1] * py + Pi[2] * pz + Pi[3]) / Z
    w = (Pi[4] * px + Pi[5] * py + Pi[6] * pz + Pi[7]) / Z
    b = cview(C, "bounds")  # u_min, u_max, v_min, v_max
    if not (b[0] <= u <= b[1] and b[2] <= w <= b[3]):
        sput(st, "has_prev", 0.0)
        return WHY_OUT_OF_VIEW
    occ = cview(C, "occluders")
    for j in range(int(cget(C, "n_occluders"))):
        oc = occ[_OCC_WIDTH * j:_OCC_WIDTH * (j + 1)]
        r = oview(oc, "rect")  # x0, y0, x1, y1
        if oget(oc, "t_from") <= t < oget(oc, "t_to") and r[0] <= u <= r[2] and r[1] <= w <= r[3]:
            sput(st, "has_prev", 0.0)
            return WHY_OCCLUDED
    if dropped:
        return WHY_DROPPED
    exact = cget(C, "exact") != 0.0
    du = 0.0
    dv = 0.0
    if exact:
        if not have_v:
            return -1
        vx = v[0]
        vy = v[1]
        vz = v[2]
        c = Pi[8] * vx + Pi[9] * vy + Pi[10] * vz
        du = (Pi[0] * vx + Pi[1] * vy + Pi[2] * vz - u * c) / Z
        dv = (Pi[4] * vx + Pi[5] * vy + Pi[6] * vz - w * c) / Z
    std = cget(C, "noise_std")
    if std > 0.0:
        i = int(sget(st, "noise_i"))
        sput(st, "noise_i", i + 2)
        u += std * noise[i]
        w += std * noise[i + 1]
    if not exact:
        if sget(st, "has_prev") == 0.0:
            sput(st, "y_u", 0.0)
            sput(st, "y_v", 0.0)
        else:
            dt = t - sget(st, "prev_t")
            tau = cget(C, "filter_s")
            a = 1.0 - np.exp(-dt / tau) if tau > 0.0 else 1.0
            sput(st, "y_u", sget(st, "y_u") + (a * ((u - sget(st, "prev_u")) / dt - sget(st, "y_u"))))
            sput(st, "y_v", sget(st, "y_v") + (a * ((w - sget(st, "prev_v")) / dt - sget(st, "y_v"))))
        sput(st, "has_prev", 1.0)
        sput(st, "prev_t", t)
        sput(st, "prev_u", u)
        sput(st, "prev_v", w)
        du = sget(st, "y_u")
        dv = sget(st, "y_v")
    out[0] = u
    out[1] = w
    out[2] = du
    out[3] = dv
    return WHY_SEEN


@njit(cache=True)
def _deliver(C, st, t, out):
    """The latency ring: hand out every waiting frame whose t_image + latency ≤ t (1e-6 of a period
    forgiven); the last one handed out becomes the held sample (``out`` = its [x, ẋ] when it sees).
    SAMPLE_NEW / SAMPLE_NONE when one arrived at this step, else the held sample's code."""
    cap = int(cget(C, "ring_cap"))
    off = int(cget(C, "ring_off"))
    lat = cget(C, "latency_s")
    slack = _ROUND_OFF / cget(C, "rate_hz")
    arrived = False
    while sget(st, "ring_n") > 0.0:
        e = off + _RING_WIDTH * int(sget(st, "ring_head"))
        ent = st[e:e + _RING_WIDTH]
        if t < rget(ent, "t_image") + lat - slack:
            break
        why = rget(ent, "why")
        sput(st, "why", why)
        sput(st, "taken", rget(ent, "t_image"))
        if why == WHY_SEEN:
            xe = rview(ent, "x")
            out[0] = xe[0]
            out[1] = xe[1]
            out[2] = xe[2]
            out[3] = xe[3]
            sput(st, "seen", 1.0)
        else:
            sput(st, "seen", 0.0)
        sput(st, "ring_head", (sget(st, "ring_head") + 1.0) % cap)
        sput(st, "ring_n", sget(st, "ring_n") - 1.0)
        arrived = True
    if arrived:
        return SAMPLE_NEW if sget(st, "seen") != 0.0 else SAMPLE_NONE
    return SAMPLE_HELD if sget(st, "seen") != 0.0 else SAMPLE_NONE


@njit(cache=True)
def sample_step(C, st, t, p, v, have_v, noise, out):
    """:meth:`CameraSensor.sample_into` as one kernel (``C``, ``st``: the sensor's constants and
    state, :meth:`CameraSensor.kernel_arrays`): SAMPLE_NEW (2) when a measurement of the tip arrives
    at this step, with out = [u, v, u̇, v̇]; SAMPLE_HELD (1) while the held measurement sees it
    (``out`` untouched); SAMPLE_NONE (0) when there is no measurement (sget(st, "why") says why);
    SAMPLE_NO_V (3) when ``velocity="exact"`` needs the tip velocity and none was given;
    SAMPLE_REFILL (4) / SAMPLE_REFILL_DROPS (5), before any state the call would repeat has changed,
    when the noise block / the dropout block is used up (the caller draws the next one and calls
    again: :meth:`CameraSensor.after_sample`); SAMPLE_OVERFLOW (6) if the latency ring is full
    (its capacity is proven enough: a bug).

    At a sample instant t_k = k / rate the image is taken (:func:`_take_sample`); frame k is lost
    when the dropout schedule says so (bursts of drawn lengths separated by drawn good runs, spec:
    docs/reliability.md "Sensor faults"). Without latency it is the held sample at once; with
    latency d it waits in a ring in ``st`` and arrives at the first step with t ≥ t_k + d."""
    s = t * cget(C, "rate_hz")
    lat = cget(C, "latency_s")
    if s < sget(st, "next"):
        if lat > 0.0 and sget(st, "ring_n") > 0.0:
            return _deliver(C, st, t, out)
        return SAMPLE_HELD if sget(st, "seen") != 0.0 else SAMPLE_NONE
    if cget(C, "noise_std") > 0.0 and sget(st, "noise_i") >= noise.shape[0]:
        return SAMPLE_REFILL
    k = np.floor(s + _ROUND_OFF)
    dropped = False
    if cget(C, "dropout_on") != 0.0:
        while k >= sget(st, "drop_end"):  # the next burst: G >= 1 good frames, then L >= 1 lost ones
            i = int(sget(st, "drop_i"))
            if i >= int(cget(C, "drop_pairs")):
                return SAMPLE_REFILL_DROPS
            b = int(cget(C, "drop_off")) + 2 * i  # the pair (G good frames, L lost ones) i of the block
            sput(st, "drop_start", sget(st, "drop_end") + st[b])
            sput(st, "drop_end", sget(st, "drop_start") + st[b + 1])
            sput(st, "drop_i", i + 1)
        dropped = k >= sget(st, "drop_start")
    if lat > 0.0 and sget(st, "ring_n") >= cget(C, "ring_cap"):
        return SAMPLE_OVERFLOW
    sput(st, "next", k + 1.0 - _ROUND_OFF)
    if lat == 0.0:
        why = _take_sample(C, st, t, p, v, have_v, noise, dropped, out)
        if why < 0:
            return SAMPLE_NO_V
        sput(st, "why", why)
        sput(st, "seen", 1.0 if why == WHY_SEEN else 0.0)
        sput(st, "taken", t)
        return SAMPLE_NEW if why == WHY_SEEN else SAMPLE_NONE
    cap = int(cget(C, "ring_cap"))
    e = int(cget(C, "ring_off")) + _RING_WIDTH * ((int(sget(st, "ring_head")) + int(sget(st, "ring_n"))) % cap)
    ent = st[e:e + _RING_WIDTH]
    why = _take_sample(C, st, t, p, v, have_v, noise, dropped, rview(ent, "x"))
    if why < 0:
        return SAMPLE_NO_V
    rput(ent, "t_image", t)
    rput(ent, "why", why)
    sput(st, "ring_n", sget(st, "ring_n") + 1.0)
    return _deliver(C, st, t, out)



class Measurement:
    """One camera sample: image position ``x`` (2,), image velocity ``x_dot`` (2,), time ``t``.

    ``x``: image units; ``x_dot``: image units per second; ``t``: the simulation time
    (s) at which the image was taken. The arrays are read-only (the same object is
    handed out while a sample is held).
    """

    __slots__ = ("x", "x_dot", "t")

    def __init__(self, x: np.ndarray, x_dot: np.ndarray, t: float):
        self.x = x
        self.x_dot = x_dot
        self.t = t

    def __repr__(self) -> str:
        return f"Measurement(x={self.x.tolist()}, x_dot={self.x_dot.tolist()}, t={self.t!r})"


_VELOCITY_MODES = ("exact", "filtered")
_NOISE_BLOCK = 4096  # standard normals drawn at a time (pairs of 2048 samples)
_DROP_BLOCK = 1024  # dropout (good run, burst) pairs drawn at a time
#: the most frames a latency may hold in flight (latency_s x rate_hz; the ring is 48 bytes a frame)
MAX_LATENCY_FRAMES = 1e6
#: the longest burst of lost frames (dropout_burst_s x rate_hz)
MAX_BURST_FRAMES = 1e9
#: the spawn key of the dropout stream: SeedSequence(seed, spawn_key=(_DROP_STREAM,)) ("DROP"),
#: independent of the noise stream default_rng(seed), so a run without dropout keeps its noise bit for bit
_DROP_STREAM = 0x44524F50


def dropout_schedule(p: float, burst_s: float, rate_hz: float) -> tuple[int, float, float]:
    """The dropout model of :class:`CameraSensor` (docs/reliability.md, "Sensor faults"):
    ``(n_max, mean_burst, a)``.

    Frames are lost in bursts of L frames, L uniform on {1, …, n_max} with
    n_max = max(1, ⌊burst_s · rate_hz⌋) (``burst_s``: the longest burst, s), mean
    E[L] = (n_max + 1)/2; a burst follows G ≥ 1 good frames, G geometric with
    P(G = g) = (1 − a)^{g−1} a (mean 1/a), so two bursts never touch and no observed run of
    lost frames is longer than n_max. The long-run fraction of lost frames is
    E[L] / (E[G] + E[L]) = p, hence a = p / (E[L] (1 − p)). That needs a ≤ 1:
    p ≤ E[L] / (E[L] + 1) (at least one good frame after each burst); a larger ``p`` raises
    ConfigError("dropout_p"). ``p`` = 0: no frame is lost (a = 0, nothing is drawn).
    """
    p = _finite_float("dropout_p", p, "a probability in [0, 1)")
    if not 0.0 <= p < 1.0:
        raise ConfigError("dropout_p", p, "a probability in [0, 1) (the long-run fraction of frames lost)")
    burst_s = _finite_float("dropout_burst_s", burst_s, "a finite number >= 0 (s, the longest burst)")
    if burst_s < 0.0:
        raise ConfigError("dropout_burst_s", burst_s, "a finite number >= 0 (s, the longest burst)")
    rate = _positive("rate_hz", rate_hz, "frames per second, Hz")
    if not burst_s * rate <= MAX_BURST_FRAMES:
        raise ConfigError("dropout_burst_s", burst_s, f"a finite number >= 0 (s, the longest burst) of at most "
                          f"{MAX_BURST_FRAMES:.0e} frames at rate_hz = {rate:g} Hz")
    n_max = max(1, int(math.floor(burst_s * rate + 1e-9)))
    mean = 0.5 * (n_max + 1)
    p_max = mean / (mean + 1.0)
    if p > p_max:
        raise ConfigError("dropout_p", p, f"a probability in [0, {p_max:.6g}] with bursts of at most {n_max} "
                          f"frame(s) (dropout_burst_s = {burst_s:g} s at rate_hz = {rate:g} Hz, mean burst "
                          f"{mean:g} frames, at least one good frame after each): a longer dropout_burst_s allows more")
    return n_max, mean, (p / (mean * (1.0 - p)) if p > 0.0 else 0.0)


def check_latency(latency_s: float, rate_hz: float) -> None:
    """ConfigError("latency_s") when more than :data:`MAX_LATENCY_FRAMES` frames would be in flight."""
    if not latency_s * rate_hz <= MAX_LATENCY_FRAMES:
        raise ConfigError("latency_s", latency_s, f"a finite number >= 0 (s) with at most {MAX_LATENCY_FRAMES:.0e} "
                          f"frames in flight (latency_s x rate_hz, rate_hz = {rate_hz:g} Hz)")


#: what ``occluders`` allows (rfc.config uses the same words)
OCCLUDERS_ALLOWED = ("a list of rectangles [x0, y0, x1, y1] (image units, finite, x0 < x1 and y0 < y1), each "
                     "optionally with [..., t_from, t_to] (s, t_from < t_to: there only while t_from <= t < t_to): "
                     "the image regions where the tip is not measured")


def occluder_problem(r) -> str:
    """Why ``r`` is not an occluder ([x0, y0, x1, y1] or [x0, y0, x1, y1, t_from, t_to]), or ""."""
    if len(r) not in (4, 6):
        return f"{len(r)} numbers instead of 4 or 6"
    if not all(map(math.isfinite, r)):
        return "not all finite"
    if not (r[0] < r[2] and r[1] < r[3]):
        return "not x0 < x1 and y0 < y1"
    if len(r) == 6 and not r[4] < r[5]:
        return "not t_from < t_to"
    return ""


def _occluders(value) -> tuple[tuple[float, ...], ...]:
    """The occluders as 6-tuples (x0, y0, x1, y1, t_from, t_to); a rectangle without times is there always."""
    try:
        rects = [tuple(float(c) for c in r) for r in value]
    except (TypeError, ValueError):
        raise ConfigError("occluders", value, OCCLUDERS_ALLOWED) from None
    for i, r in enumerate(rects):
        why = occluder_problem(r)
        if why:
            raise ConfigError("occluders", value, f"{OCCLUDERS_ALLOWED}; rectangle {i}, {list(r)}, is {why}")
    return tuple(r if len(r) == 6 else r + (-math.inf, math.inf) for r in rects)


def _measurement(r: np.ndarray, t: float) -> Measurement:
    """A :class:`Measurement` of read-only copies of r = [x, ẋ] (4,) taken at ``t``."""
    x = r[:2].copy()
    x.setflags(write=False)
    xd = r[2:].copy()
    xd.setflags(write=False)
    return Measurement(x, xd, t)


class CameraSensor:
    """A sampled, optionally noisy and faulty view of a :class:`PinholeCamera`, as the simulator sees it.

    Parameters
    ----------
    camera : PinholeCamera
        The true camera.
    rate_hz : float
        Frame rate, Hz (> 0). Sample instants are t_k = k / rate_hz, k integer.
    noise_std : float
        Standard deviation (≥ 0) of zero-mean Gaussian noise added to each sampled
        image coordinate, image units. Drawn from ``numpy.random.default_rng(seed)``.
    seed : int
        Seed of the noise generator and (an independent stream) of the dropout schedule;
        :meth:`reset` restarts both.
    velocity : "exact" | "filtered"
        Image velocity reported in the measurement. ``"exact"``: ẋ = Z⁻¹ E(x) Π̄ ṗ
        at the sample instant (spec eq. 4–5), from the true ``p``, ``v``, without
        noise. ``"filtered"``: a first-order low-pass, time constant
        ``velocity_filter_s``, of the backward difference of successive sampled
        (noisy) images, y_k = y_{k−1} + (1 − e^{−Δt/τ}) ((x_k − x_{k−1})/Δt − y_{k−1});
        it restarts from y = 0 (and x_dot = 0 on the first sample) whenever the point
        (re-)enters the view or leaves an occluder; across dropped frames it keeps its
        state (Δt spans the gap).
    velocity_filter_s : float
        τ, seconds (≥ 0; 0 means the raw backward difference).
    latency_s : float
        d ≥ 0, seconds: the image taken at t_k arrives at the first step with t ≥ t_k + d
        (a ring of the waiting frames in the sensor's state); :attr:`Measurement.t` is t_k.
    dropout_p, dropout_burst_s : float
        The long-run fraction of frames lost, in [0, 1), and the longest burst of lost frames
        (s, ≥ 0): see :func:`dropout_schedule`. A lost frame delivers nothing (``None``) until
        the next good one; the schedule runs on the frame index, whatever the tip does.
    occluders : sequence of [x0, y0, x1, y1] or [x0, y0, x1, y1, t_from, t_to]
        Image rectangles (image units, bounds inclusive) where the tip is not measured
        (decided on its true image, as the field of view is); with times (s), only for the
        images taken at t_from ≤ t < t_to (a person walking past; the whole sensor for
        one frame is one lost frame at a chosen time).

    :meth:`sample` is called at every simulation step. It takes a new image only
    when t has reached the next sample instant (up to 1e-6 of a period of round-off),
    otherwise it returns the held last result: the *same* :class:`Measurement`
    object, or ``None`` if the last frame that arrived saw nothing. The first call after
    construction or :meth:`reset` always samples. Visibility (Z > 0, x on the sensor,
    not occluded) is decided on the true projection; the noise is added afterwards.
    :attr:`why` says why there is no measurement (WHY_*), :meth:`age` how old the held one is.
    With every fault option at its default the samples are those of a sensor without them,
    bit for bit.
    """

    def __init__(
        self,
        camera: PinholeCamera,
        rate_hz: float = 1000.0,
        noise_std: float = 0.0,
        seed: int = 0,
        velocity: str = "exact",
        velocity_filter_s: float = 0.01,
        latency_s: float = 0.0,
        dropout_p: float = 0.0,
        dropout_burst_s: float = 0.0,
        occluders=(),
    ):
        if not isinstance(camera, PinholeCamera):
            raise ConfigError("camera", camera, "a rfc.camera.PinholeCamera")
        self.camera = camera
        self.rate_hz = _positive("rate_hz", rate_hz, "frames per second, Hz")
        std_allowed = "a finite number >= 0 (image units)"
        self.noise_std = _finite_float("noise_std", noise_std, std_allowed)
        if self.noise_std < 0.0:
            raise ConfigError("noise_std", noise_std, std_allowed)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ConfigError("seed", seed, "a non-negative integer")
        self.seed = int(seed)
        if velocity not in _VELOCITY_MODES:
            raise ConfigError("velocity", velocity, "one of " + ", ".join(map(repr, _VELOCITY_MODES)))
        self.velocity = velocity
        tau_allowed = "a finite number >= 0 (seconds)"
        self.velocity_filter_s = _finite_float("velocity_filter_s", velocity_filter_s, tau_allowed)
        if self.velocity_filter_s < 0.0:
            raise ConfigError("velocity_filter_s", velocity_filter_s, tau_allowed)
        lat_allowed = "a finite number >= 0 (s: the image of t arrives at t + latency_s)"
        self.latency_s = _finite_float("latency_s", latency_s, lat_allowed)
        if self.latency_s < 0.0:
            raise ConfigError("latency_s", latency_s, lat_allowed)
        check_latency(self.latency_s, self.rate_hz)
        self.dropout_burst_frames, _, self._drop_a = dropout_schedule(dropout_p, dropout_burst_s, self.rate_hz)
        self.dropout_p, self.dropout_burst_s = float(dropout_p), float(dropout_burst_s)
        self.occluders = _occluders(occluders)
        self._exact = velocity == "exact"
        # the latency ring holds every frame taken in the last latency_s: at most ⌊d·rate⌋ + 2 of them
        # (instants 1/rate apart up to 1e-6 of round-off); the dropout block follows it in st
        ring = int(math.floor(self.latency_s * self.rate_hz * (1.0 + 1e-5))) + 3 if self.latency_s > 0.0 else 0
        ring_off = _ST_SIZE
        drop_off = ring_off + _RING_WIDTH * ring
        pairs = _DROP_BLOCK if self._drop_a > 0.0 else 0
        self._st_size = drop_off + 2 * pairs
        # the constants of sample_step (SENSOR_C), the occluders its tail (OCCLUDER rows)
        self._C = np.zeros(SENSOR_C.end + _OCC_WIDTH * len(self.occluders))
        SENSOR_C.pack(self._C, {
            "proj": camera.projection_matrix, "bounds": camera.sensor, "exact": float(self._exact),
            "noise_std": self.noise_std, "filter_s": self.velocity_filter_s, "rate_hz": self.rate_hz,
            "latency_s": self.latency_s, "dropout_on": float(pairs > 0), "ring_cap": float(ring),
            "ring_off": float(ring_off), "drop_off": float(drop_off), "drop_pairs": float(pairs),
            "n_occluders": float(len(self.occluders)), "occluders": [c for r in self.occluders for c in r]})
        self._drop_off, self._drop_pairs = drop_off, pairs
        self._out = np.empty(4)
        self._no_v = np.zeros(3)
        self._st = np.zeros(self._st_size)
        self.reset()

    @property
    def faulty(self) -> bool:
        """True when a fault option (latency, dropout, occluders) is on."""
        return self.latency_s > 0.0 or self._drop_a > 0.0 or bool(self.occluders)

    def reset(self) -> None:
        """Forget every sample and restart the noise stream and the dropout schedule from ``seed``
        (the state array of :meth:`kernel_arrays` is the same object before and after)."""
        self._rng = np.random.default_rng(self.seed)
        self._noise = np.zeros(0)  # a block of standard normals, consumed in pairs (index in _st)
        self._drop_rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(_DROP_STREAM,)))
        # has_prev, (t, u, v) of the last sample in view, the filter state (u̇, v̇), the noise index,
        # the next sample instant (in periods), whether the held sample sees the tip, its time, why not,
        # the dropout schedule, the latency ring; then the ring and the dropout block
        st = self._st
        st[:] = 0.0
        sput(st, "next", -math.inf)
        sput(st, "why", WHY_WAITING)
        sview(st, "drop_i")[0] = self._drop_pairs  # the first frame draws the first block
        self._held: Measurement | None = None  # the Measurement of the held sample, once made
        self._buf = self._out  # the array the held sample was written into

    def kernel_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(C, st)``: the constants and the state of :func:`sample_step`, for a caller that runs the
        kernel itself (the fused loop, :func:`rfc.simulation._sense_and_pre`). Both stay the same
        arrays across :meth:`reset`. Pass :attr:`noise_block` as ``noise`` at each call (a new block
        is drawn now and then), hand the codes ≥ SAMPLE_NO_V to :meth:`after_sample`, and call
        :meth:`delivered` with ``out`` after a SAMPLE_NEW."""
        return self._C, self._st

    @property
    def noise_block(self) -> np.ndarray:
        """The block of standard normals :func:`sample_step` draws the noise from (see :meth:`kernel_arrays`)."""
        return self._noise

    def delivered(self, out: np.ndarray) -> None:
        """Tell the sensor that the held sample was written into ``out`` (after a SAMPLE_NEW of the
        caller's own :func:`sample_step` call), so that :attr:`last` reads it from there."""
        self._buf = out

    @property
    def why(self) -> int:
        """Why there is no measurement now: WHY_SEEN (0, there is one), WHY_OUT_OF_VIEW (1),
        WHY_DROPPED (2), WHY_OCCLUDED (3), WHY_WAITING (4: no frame has arrived yet, latency)."""
        return int(sget(self._st, "why"))

    @property
    def taken(self) -> float:
        """The time (s) the last frame that arrived was taken (0.0 before the first one)."""
        return float(sget(self._st, "taken"))

    def age(self, t: float) -> float:
        """How old the held measurement is at time ``t`` (s): t − its image time; NaN when there is none."""
        return float(t - sget(self._st, "taken")) if sget(self._st, "seen") != 0.0 else math.nan

    @property
    def last(self) -> Measurement | None:
        """The measurement currently held (what :meth:`sample` returns between instants)."""
        st = self._st
        if sget(st, "seen") == 0.0:
            return None
        h = self._held
        if h is None or h.t != sget(st, "taken"):  # sampled by sample_into: make the Measurement once
            h = self._held = _measurement(self._buf, float(sget(st, "taken")))
        return h

    def sample(self, t: float, p, v=None) -> Measurement | None:
        """The camera's output at simulation time ``t`` (s) for the true tip ``p``.

        ``p``: (3,) true world position, metres; ``v``: (3,) its velocity, m/s (needed
        for ``velocity="exact"``, ignored otherwise). Returns a new
        :class:`Measurement` when a frame that sees the point arrives (at a sample instant, or
        ``latency_s`` after one), ``None`` where there is none (Z ≤ 0, x off the sensor or in an
        occluder, a dropped frame, nothing arrived yet: :attr:`why`), and the held previous result
        in between.
        """
        if type(p) is not np.ndarray or p.dtype != np.float64:
            p = np.asarray(p, dtype=float)
        have_v = v is not None
        if not have_v:
            v = self._no_v
        elif type(v) is not np.ndarray or v.dtype != np.float64:
            v = np.asarray(v, dtype=float)
        code = self._sample(t, p, v, have_v, self._out)
        if code == SAMPLE_NEW:
            self._held = _measurement(self._out, float(sget(self._st, "taken")))
            return self._held
        return self.last if code == SAMPLE_HELD else None

    def sample_into(self, t: float, p, v, out: np.ndarray) -> int:
        """:meth:`sample` without a :class:`Measurement`: 2 when a frame that sees the tip arrives at
        this step (a new measurement), 1 when the held one of an earlier step sees it, 0 when there is
        no measurement.

        ``p``, ``v``: float64 arrays (3,) (:meth:`sample` converts other sequences). When a frame that
        sees the tip arrives, writes [x, ẋ] into ``out`` (4,); otherwise leaves ``out``
        as it was (the simulation passes the same array every step, so it holds the last sample;
        leave it unchanged in between). The same stream of samples, noise and filter states as
        :meth:`sample` (one kernel, :func:`sample_step`); :attr:`last` makes the
        :class:`Measurement` when asked.
        """
        return self._sample(t, p, v, True, out)

    def _sample(self, t: float, p, v, have_v: bool, out: np.ndarray) -> int:
        code = sample_step(self._C, self._st, t, p, v, have_v, self._noise, out)
        if code >= SAMPLE_NO_V:
            code = self.after_sample(code, t, p, v, have_v, out)
        if code == SAMPLE_NEW:
            self._buf = out
        return code

    def after_sample(self, code: int, t: float, p, v, have_v: bool, out: np.ndarray) -> int:
        """What :func:`sample_step` leaves to Python: draws the next noise block (SAMPLE_REFILL) or
        dropout block (SAMPLE_REFILL_DROPS) and samples again, raises for a missing tip velocity
        (SAMPLE_NO_V) or a full latency ring (SAMPLE_OVERFLOW); returns the code of the sample.
        (For callers of :func:`sample_step` that then call :meth:`delivered` with ``out`` at
        SAMPLE_NEW, as :meth:`sample_into` does.)"""
        while code in (SAMPLE_REFILL, SAMPLE_REFILL_DROPS):
            if code == SAMPLE_REFILL:
                self._noise = self._rng.standard_normal(_NOISE_BLOCK)  # the same stream, drawn a block at a time
                sput(self._st, "noise_i", 0.0)
            else:
                n_max, off, pairs = self.dropout_burst_frames, self._drop_off, self._drop_pairs
                block = self._st[off:off + 2 * pairs].reshape(pairs, 2)
                block[:, 0] = self._drop_rng.geometric(self._drop_a, pairs)  # G >= 1 good frames
                block[:, 1] = self._drop_rng.integers(1, n_max + 1, pairs)  # then L lost frames
                sput(self._st, "drop_i", 0.0)
            code = sample_step(self._C, self._st, t, p, v, have_v, self._noise, out)
        if code == SAMPLE_NO_V:
            raise ConfigError("v", None, "the tip velocity (3,) in m/s when velocity='exact'")
        if code == SAMPLE_OVERFLOW:
            raise RuntimeError(f"CameraSensor: the latency ring ({int(cget(self._C, 'ring_cap'))} frames) is full at "
                               f"t = {t} s (latency_s = {self.latency_s}, rate_hz = {self.rate_hz}): a bug")
        return code


#: the spawn key of marker i's noise stream (i >= 1; marker 1 keeps the sensor's own stream, so m = 1 is unchanged)
_MARKER_STREAM = 7


class MarkerSensor:
    """The camera watching m markers (issue #18): one :class:`CameraSensor` per marker on the same frame clock.

    Each marker is measured on its own true image (in view, occluded, ...), with its own seen flag; the dropout
    schedule is the same for every marker (one seed: a dropped frame drops all markers); marker 1's noise is
    the single-point sensor's stream, marker i's an independent stream (spawn key (7, i)). The latency ring
    and the velocity filter run per marker, exactly as for one point.
    """

    def __init__(self, camera: PinholeCamera, m: int, **kwargs):
        if not (isinstance(m, (int, np.integer)) and m >= 1):
            raise ConfigError("markers", m, "an integer >= 1")
        self.m = int(m)
        self.camera = camera
        self.sensors = [CameraSensor(camera, **kwargs) for _ in range(self.m)]
        self.rate_hz = self.sensors[0].rate_hz
        self._bufs = np.zeros((self.m, 4))
        self.why = np.zeros(self.m)
        self.taken = np.zeros(self.m)
        self.reset()

    @property
    def faulty(self) -> bool:
        return self.sensors[0].faulty

    def reset(self) -> None:
        for i, s in enumerate(self.sensors):
            s.reset()
            if i:
                s._rng = np.random.default_rng(np.random.SeedSequence(s.seed, spawn_key=(_MARKER_STREAM, i)))
        self._bufs[:] = 0.0

    def sample_markers(self, t: float, P: np.ndarray, V: np.ndarray, out: np.ndarray, seen: np.ndarray) -> int:
        """Sample every marker at ``t`` (true positions P (m, 3) in m and velocities V (m, 3) in m/s): the held
        measurements into ``out`` = [x₁, …, x_m, ẋ₁, …, ẋ_m] (4m,; a marker's entries keep its last sample),
        its flags into ``seen`` (m,: 2 a new frame, 1 the held one, 0 none), why not into :attr:`why`.
        Returns the largest flag."""
        m = self.m
        best = 0
        for i, s in enumerate(self.sensors):
            c = s.sample_into(t, P[i], V[i], self._bufs[i])
            seen[i] = c
            self.why[i] = s.why
            self.taken[i] = s.taken
            best = max(best, c)
            out[2 * i:2 * i + 2] = self._bufs[i, :2]
            out[2 * m + 2 * i:2 * m + 2 * i + 2] = self._bufs[i, 2:]
        return best


# sample_step's cache follows rfc.layout's accessors and the camera module it came from (docs/quirks.md)
from . import camera as _camera, layout as _layout  # noqa: E402

CACHE_FLUSHED = follow_sources((_take_sample, _deliver, sample_step), _layout, _camera)
