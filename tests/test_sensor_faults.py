"""Sensor faults of rfc.camera.CameraSensor (issue #16, item 3): latency, dropped frames, occluders.

Each property is checked against the camera's own projection (``PinholeCamera.project``,
``image_velocity``), against a fault-free sensor, or against the configured distribution
with a stated statistical tolerance.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfc.camera import (
    WHY_DROPPED,
    WHY_OCCLUDED,
    WHY_OUT_OF_VIEW,
    WHY_SEEN,
    WHY_WAITING,
    CameraSensor,
    PinholeCamera,
    dropout_schedule,
)
from rfc.errors import ConfigError
from rfc.experiments import paper_config, with_changes

CAM = PinholeCamera.psd((0.0, 0.0, 0.0), 1.1)
DT = 1e-3


def circling_tip(t):
    """A tip on a 3 cm circle in the plane z = 0 under the untilted PSD (always in view)."""
    w = 2.0
    p = np.array([0.03 * math.cos(w * t), 0.03 * math.sin(w * t), 0.0])
    v = np.array([-0.03 * w * math.sin(w * t), 0.03 * w * math.cos(w * t), 0.0])
    return p, v


def run(sensor, n, tip=circling_tip):
    """n control steps at 1 kHz: per step (t, Measurement or None, why, age)."""
    out = []
    for k in range(n):
        t = k * DT
        p, v = tip(t)
        m = sensor.sample(t, p, v)
        out.append((t, m, sensor.why, sensor.age(t)))
    return out


# ---------------------------------------------------------------------------- latency

@pytest.mark.parametrize("rate, latency", [(1000.0, 0.03), (200.0, 0.0125), (30.0, 0.05), (1000.0, 0.0005)])
def test_latency_delivers_the_image_of_t_minus_latency(rate, latency):
    """The measurement held at t is the image taken at the last sample instant t_k with
    t_k + latency <= t: its x and x_dot are the camera's own project / image_velocity of the tip at t_k."""
    s = CameraSensor(CAM, rate_hz=rate, latency_s=latency)
    period = 1.0 / rate
    rows = run(s, 800)
    first = None
    for t, m, why, age in rows:
        if m is None:
            assert t < latency + DT and why == WHY_WAITING and math.isnan(age), (t, why)
            continue
        first = t if first is None else first
        p, v = circling_tip(m.t)
        np.testing.assert_array_equal(m.x, CAM.project(p)[0])
        np.testing.assert_array_equal(m.x_dot, CAM.image_velocity(p, v))
        assert why == WHY_SEEN and age == t - m.t
        # the image was taken at the first step at or after a sample instant ...
        k = math.floor(m.t * rate + 1e-6)
        assert k / rate - 1e-9 <= m.t < k / rate + DT
        # ... it has waited at least the latency, and no later image was due yet
        assert latency - 1e-9 <= age < latency + period + DT
    assert first is not None and first >= latency - 1e-9


@pytest.mark.parametrize("velocity, std", [("exact", 0.0), ("filtered", 0.004)])
def test_latency_of_whole_steps_is_the_undelayed_stream_shifted(velocity, std):
    """With latency = j steps, the held measurement at step k is bit for bit the undelayed sensor's
    at step k - j (noise and filter included), and nothing is held before step j."""
    j = 37
    a = CameraSensor(CAM, rate_hz=500.0, noise_std=std, seed=3, velocity=velocity)
    b = CameraSensor(CAM, rate_hz=500.0, noise_std=std, seed=3, velocity=velocity, latency_s=j * DT)
    ra, rb = run(a, 5000), run(b, 5000)  # 5 s: past the first noise block (2048 frames at 500 Hz: 4.1 s)
    for k in range(5000):
        mb = rb[k][1]
        if k < j:
            assert mb is None and rb[k][2] == WHY_WAITING
            continue
        ma = ra[k - j][1]
        assert ma is not None and mb is not None
        np.testing.assert_array_equal(mb.x, ma.x)
        np.testing.assert_array_equal(mb.x_dot, ma.x_dot)
        assert mb.t == ma.t
        # the same object while held, a new one when a frame arrives
        if k > j:
            assert (rb[k][1] is rb[k - 1][1]) == (ra[k - j][1] is ra[k - j - 1][1])


def test_latency_carries_a_loss_of_view_late():
    """A tip that leaves the view at t_out is reported out of view from t_out + latency on."""
    def tip(t):  # leaves the ±5 V PSD (±0.22 m at 1.1 m) along +x at 0.5 s
        v = np.array([0.44, 0.0, 0.0])
        return v * t, v

    s = CameraSensor(CAM, rate_hz=1000.0, latency_s=0.02)
    rows = run(s, 700, tip)
    t_out = next(t for t, *_ in rows if not CAM.sees(tip(t)[0]))
    for t, m, why, _ in rows:
        if 0.02 <= t < t_out + 0.02 - 1e-9:
            assert m is not None, t
        elif t >= t_out + 0.02:
            assert m is None and why == WHY_OUT_OF_VIEW, t


# ---------------------------------------------------------------------------- dropout

def dropped_frames(p, burst_s, rate, n, seed=0, tip=None):
    """Whether each of n frames (one per step at the camera's rate) was dropped, and the why codes."""
    s = CameraSensor(CAM, rate_hz=rate, dropout_p=p, dropout_burst_s=burst_s, seed=seed)
    out = np.zeros(4)
    pos, vel = np.array([0.01, 0.02, 0.0]), np.zeros(3)
    why = np.empty(n, dtype=np.int64)
    for k in range(n):
        s.sample_into(k / rate, pos, vel, out)
        why[k] = s.why
    return why


def runs_of(mask):
    """Lengths of the maximal runs of True in ``mask``."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.flatnonzero(d == -1) - np.flatnonzero(d == 1)


@pytest.mark.parametrize("p, burst_s, rate", [(0.2, 0.05, 1000.0), (0.3, 0.1, 30.0), (0.05, 0.0, 500.0)])
def test_dropout_matches_the_configured_loss_rate_and_bursts(p, burst_s, rate):
    """Over 300 000 frames: the loss fraction within 5 standard errors of p (the delta-method SE of
    a renewal process: sd(L (1 - p) - p G) / (sqrt(cycles) E[G + L])); every burst is 1..n_max frames,
    their lengths uniform (chi-square, p-value > 1e-4) with the right mean; good runs >= 1 frame."""
    n = 300_000
    why = dropped_frames(p, burst_s, rate, n)
    assert set(np.unique(why)) <= {WHY_SEEN, WHY_DROPPED}
    lost = why == WHY_DROPPED
    n_max, mean_L, a = dropout_schedule(p, burst_s, rate)
    assert n_max == max(1, math.floor(burst_s * rate + 1e-9))
    mean_G = 1.0 / a
    var_L = (n_max ** 2 - 1) / 12.0
    var_G = (1.0 - a) / a ** 2
    cycles = n / (mean_G + mean_L)
    se = math.sqrt((1 - p) ** 2 * var_L + p ** 2 * var_G) / (math.sqrt(cycles) * (mean_G + mean_L))
    assert abs(lost.mean() - p) < 5 * se, (lost.mean(), p, se)
    bursts = runs_of(lost)[:-1]  # the last one may be cut by the end
    goods = runs_of(~lost)[1:-1]
    assert bursts.min() >= 1 and bursts.max() <= n_max and goods.min() >= 1
    assert abs(bursts.mean() - mean_L) < 5 * math.sqrt(var_L / len(bursts)) + 1e-12
    assert abs(goods.mean() - mean_G) < 5 * math.sqrt(var_G / len(goods))
    if n_max > 1:
        from scipy.stats import chisquare

        counts = np.bincount(bursts, minlength=n_max + 1)[1:]
        assert chisquare(counts).pvalue > 1e-4, counts


def test_dropout_is_seeded_and_independent_of_the_noise_stream():
    a = dropped_frames(0.2, 0.02, 1000.0, 20_000, seed=5)
    np.testing.assert_array_equal(a, dropped_frames(0.2, 0.02, 1000.0, 20_000, seed=5))
    b = dropped_frames(0.2, 0.02, 1000.0, 20_000, seed=6)
    assert np.mean(a != b) > 0.1
    # the noise of the frames that arrive is the fault-free sensor's noise stream, in order
    p = np.array([0.01, 0.02, 0.0])
    clean = CAM.project(p)[0]
    noisy = [CameraSensor(CAM, noise_std=0.01, seed=5, dropout_p=q, dropout_burst_s=0.02) for q in (0.0, 0.2)]
    got = [[], []]
    for k in range(6000):  # past the first noise block (2048 frames)
        for i, s in enumerate(noisy):
            m = s.sample(k * DT, p, np.zeros(3))
            if m is not None and m.t == k * DT:
                got[i].append(m.x - clean)
    n = len(got[1])
    assert 3000 < n < 5800
    np.testing.assert_array_equal(np.array(got[1]), np.array(got[0][:n]))


def test_a_dropped_frame_delivers_nothing_until_the_next_good_one():
    s = CameraSensor(CAM, rate_hz=100.0, dropout_p=0.3, dropout_burst_s=0.05, seed=2)
    rows = run(s, 3000)
    why = np.array([r[2] for r in rows])
    assert np.any(why == WHY_DROPPED)
    for t, m, w, age in rows:
        assert (m is None) == (w == WHY_DROPPED)
        if m is not None:
            assert 0.0 <= age < 0.01 + 1e-9  # a held frame of the last 10 ms instant, never an older one
    # the held Measurement between frames is the last good frame's; a dropped instant ends it
    for (t0, m0, w0, _), (t1, m1, w1, _) in zip(rows, rows[1:]):
        if m1 is not None and m0 is not None and math.floor(t1 * 100 + 1e-6) == math.floor(t0 * 100 + 1e-6):
            assert m1 is m0


def test_no_dropout_draws_nothing():
    s = CameraSensor(CAM, dropout_p=0.0, dropout_burst_s=0.1)
    assert not s.faulty and s._drop_pairs == 0
    assert all(r[1] is not None for r in run(s, 200))


# ---------------------------------------------------------------------------- occluders

def test_an_occluded_tip_is_not_measured_and_outside_it_is():
    rect = [-1.0, 0.5, 2.0, 3.0]
    s = CameraSensor(CAM, rate_hz=1000.0, occluders=[rect, [-4.0, -4.0, -3.5, -3.0]])
    plane = (np.zeros(3), np.array([0.0, 0.0, 1.0]))
    rng = np.random.default_rng(0)
    inside = outside = 0
    for k, x in enumerate(rng.uniform(-3.0, 4.0, (400, 2))):
        p = CAM.backproject_to_plane(x, *plane)
        u, v = CAM.project(p)[0]
        occluded = (rect[0] <= u <= rect[2] and rect[1] <= v <= rect[3]) or (-4 <= u <= -3.5 and -4 <= v <= -3)
        m = s.sample(k * DT, p, np.zeros(3))
        assert (m is None) == occluded and s.why == (WHY_OCCLUDED if occluded else WHY_SEEN), (u, v)
        if m is not None:
            np.testing.assert_array_equal(m.x, [u, v])
        inside += occluded
        outside += not occluded
    assert inside > 50 and outside > 50
    # the bounds belong to the occluder (as the sensor's own bounds belong to the view)
    p = CAM.backproject_to_plane([rect[0], 1.0], *plane)
    x = CAM.project(p)[0]
    assert (s.sample(1.0, p, np.zeros(3)) is None) == (rect[0] <= x[0] <= rect[2])
    # off the sensor is "out of view", whatever the occluders say
    s2 = CameraSensor(CAM, occluders=[[-10.0, -10.0, 10.0, 10.0]])
    assert s2.sample(0.0, np.array([1.0, 0.0, 0.0]), np.zeros(3)) is None and s2.why == WHY_OUT_OF_VIEW


def test_an_occluder_with_times_hides_the_tip_only_while_it_is_there():
    """[x0, y0, x1, y1, t_from, t_to]: the images taken at t_from <= t < t_to (here the whole sensor
    for 200 ms, and for the one frame of t = 0.5 s) are not measured; all others are."""
    s = CameraSensor(CAM, rate_hz=1000.0, occluders=[[-5.0, -5.0, 5.0, 5.0, 0.2, 0.4],
                                                     [-5.0, -5.0, 5.0, 5.0, 0.5, 0.5005]])
    rows = run(s, 700)
    hidden = [round(t, 6) for t, m, why, _ in rows if m is None]
    assert all(why == WHY_OCCLUDED for _, m, why, _ in rows if m is None)
    assert hidden == [round(0.2 + 1e-3 * i, 6) for i in range(200)] + [0.5]


def test_one_frame_occluded_in_a_paper_run_is_one_step_without_a_measurement():
    """The config form: a whole-sensor occluder for one frame at 1.0 s is one logged step with
    sensor_why = 3 (occluded), the frames around it measured (the tip is in view from 0.64 s)."""
    from rfc.setup import build
    from rfc.simulation import simulate as run_loop

    cfg = with_changes(paper_config(), {"camera": {"sensor": {"occluders": [[-5.0, -5.0, 5.0, 5.0, 1.0, 1.0005]]}},
                                        "sim": {"duration": 1.1}})
    log = run_loop(build(cfg)).log
    after = log["t"] >= 0.9
    why = log["sensor_why"][after]
    assert np.flatnonzero(why == WHY_OCCLUDED).tolist() == [100] and np.all(np.delete(why, 100) == WHY_SEEN)
    assert log["t"][after][100] == 1.0


def test_the_filtered_velocity_restarts_after_an_occlusion_and_spans_a_drop():
    """An occluder ends the filter's history like leaving the view (x_dot = 0 on the first frame
    after it); a dropped frame does not (the next difference spans the gap)."""
    s = CameraSensor(CAM, rate_hz=1000.0, velocity="filtered", velocity_filter_s=0.0,
                     occluders=[[-5.0, -5.0, 5.0, -0.3]])

    def tip(t):  # image v = -25 y / 1.1 V under the PSD: from v = -1 V upwards, out of the occluder at 0.15 s
        vel = np.array([0.0, -0.2, 0.0])
        return np.array([0.0, 0.044, 0.0]) + vel * t, vel

    rows = run(s, 400, tip)
    first = next(i for i, r in enumerate(rows) if r[1] is not None)
    assert rows[first - 1][2] == WHY_OCCLUDED and first > 0
    np.testing.assert_array_equal(rows[first][1].x_dot, [0.0, 0.0])
    # the raw backward difference afterwards is the true image velocity to round-off
    p, v = tip(rows[first + 5][0])
    np.testing.assert_allclose(rows[first + 5][1].x_dot, CAM.image_velocity(p, v), rtol=1e-6)
    # a dropped frame: the first frame after it differences across the gap, not from zero
    d = CameraSensor(CAM, rate_hz=1000.0, velocity="filtered", velocity_filter_s=0.0, dropout_p=0.3, seed=1)
    rows = run(d, 400)
    i = next(i for i in range(1, 400) if rows[i][1] is not None and rows[i - 1][1] is None)
    (t0, m0), (t1, m1) = (rows[i - 2][0], rows[i - 2][1]), (rows[i][0], rows[i][1])
    np.testing.assert_allclose(m1.x_dot, (m1.x - m0.x) / (t1 - t0), rtol=1e-12)
    assert abs(t1 - t0 - 2 * DT) < 1e-12


# ---------------------------------------------------------------------------- bad input

@pytest.mark.parametrize("kwargs, key, words", [
    ({"latency_s": -0.01}, "latency_s", ">= 0"),
    ({"latency_s": math.inf}, "latency_s", "finite"),
    ({"dropout_p": 1.0}, "dropout_p", "[0, 1)"),
    ({"dropout_p": -0.1}, "dropout_p", "[0, 1)"),
    ({"dropout_p": 0.6}, "dropout_p", "at most 1 frame"),
    ({"dropout_burst_s": -1.0}, "dropout_burst_s", ">= 0"),
    ({"occluders": [[0.0, 0.0, 1.0]]}, "occluders", "rectangle 0"),
    ({"occluders": [[0.0, 0.0, 1.0, 1.0], [1.0, 0.0, 0.0, 1.0]]}, "occluders", "rectangle 1"),
    ({"occluders": [[0.0, 0.0, 1.0, math.nan]]}, "occluders", "finite"),
    ({"occluders": [[0.0, 0.0, 1.0, 1.0, 2.0, 1.0]]}, "occluders", "t_from < t_to"),
    ({"occluders": [[0.0, 0.0, 1.0, 1.0, 2.0]]}, "occluders", "5 numbers instead of 4 or 6"),
    ({"occluders": 3.0}, "occluders", "rectangles"),
])
def test_bad_sensor_values_name_the_key(kwargs, key, words):
    with pytest.raises(ConfigError) as e:
        CameraSensor(CAM, **kwargs)
    assert e.value.key == key and words in str(e.value)


@pytest.mark.parametrize("sensor, key", [
    ({"latency_s": -0.001}, "camera.sensor.latency_s"),
    ({"dropout_p": 1.0}, "camera.sensor.dropout_p"),
    ({"dropout_p": 0.55, "dropout_burst_s": 0.0}, "camera.sensor.dropout_p"),
    ({"dropout_burst_s": -0.1}, "camera.sensor.dropout_burst_s"),
    ({"occluders": [[0.0, 0.0, 1.0]]}, "camera.sensor.occluders"),
    ({"occluders": [[2.0, 0.0, 1.0, 1.0]]}, "camera.sensor.occluders"),
    ({"occluders": [0.0, 0.0, 1.0, 1.0]}, "camera.sensor.occluders"),
    ({"occluders": [[0.0, 0.0, 1.0, 1.0, 3.0, 3.0]]}, "camera.sensor.occluders"),
    ({"latency_s": 1e300}, "camera.sensor.latency_s"),  # a ring of 1e303 frames
    ({"latency_s": 2000.0}, "camera.sensor.latency_s"),  # 2e6 frames at 1 kHz
    ({"dropout_burst_s": 1e300}, "camera.sensor.dropout_burst_s"),
])
def test_bad_sensor_config_names_the_dotted_key(sensor, key):
    with pytest.raises(ConfigError) as e:
        with_changes(paper_config(), {"camera": {"sensor": sensor}})
    assert e.value.key == key, str(e.value)
    # the longest burst allowed by the model is in the message of the burst-limited case
    if sensor.get("dropout_p") == 0.55:
        assert "0.5" in str(e.value) and "dropout_burst_s" in str(e.value)


# ---------------------------------------------------------------------------- the fault set

def test_the_fault_set_draws_the_robustness_truths_and_the_issue_s_fault_ranges():
    """faults.toml: draw d has the truth of robustness.toml's draw d (tool, camera, direction, start),
    plus dropout 0–0.3 with bursts up to 100 ms, latency 0–50 ms, a camera of 30–1000 Hz and noise
    0–0.01 V; the declared noise level is the drawn one (a visible [links] entry), nothing else is."""
    from rfc import sweep
    from rfc.experiments import shipped

    faults, rob = sweep.load_spec(shipped("faults")), sweep.load_spec(shipped("robustness"))
    assert faults.draws == rob.draws == 200 and faults.seed == rob.seed and faults.success == rob.success
    truth = {k: d for k, d in faults.distributions.items() if not k.startswith("camera.sensor.")}
    assert list(truth.items()) == list(rob.distributions.items())
    assert list(faults.distributions)[:len(truth)] == list(truth)  # drawn first, so the same numbers
    assert faults.overrides == rob.overrides
    assert faults.links == {"adaptation.noise_level": "camera.sensor.noise_std",  # declared = drawn
                            "controller.latency_s": "camera.sensor.latency_s"}
    ranges = {"dropout_p": (0.0, 0.3), "dropout_burst_s": (0.0, 0.1), "latency_s": (0.0, 0.05),
              "rate_hz": (30.0, 1000.0), "noise_std": (0.0, 0.01)}
    assert {k.split(".")[-1]: tuple(next(iter(d.values())))
            for k, d in faults.distributions.items() if k.startswith("camera.sensor.")} == ranges
    seen_lo = dict.fromkeys(ranges, math.inf)
    seen_hi = dict.fromkeys(ranges, -math.inf)
    for a, b in zip(sweep.plan(faults), sweep.plan(rob)):
        assert {k: v for k, v in a.values.items() if k in truth} == b.values
        s = a.config["camera"]["sensor"]
        assert a.config["adaptation"]["noise_level"] == s["noise_std"]
        for k, (lo, hi) in ranges.items():
            assert lo <= s[k] <= hi
            seen_lo[k], seen_hi[k] = min(seen_lo[k], s[k]), max(seen_hi[k], s[k])
    for k, (lo, hi) in ranges.items():  # 200 draws cover each range to within 5 % of its ends
        assert seen_lo[k] - lo < 0.05 * (hi - lo) and hi - seen_hi[k] < 0.05 * (hi - lo), k
