"""What is the same for every run of a sweep, kept once (issue #19 item 3, brief sweep19d): the skip check's
design is the pre-flight's, the seek's tour is computed once a draw, the nominal and hypothesis cameras and the
scaled form's normalisations once a process.

Each kept value equals the value computed afresh bit for bit (the same float64 bytes), a changed input (its
last bit) computes again, and a sweep row is the same with these caches on and off, every column but the
timing ones.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfc import adaptation, cache, design, sweep
from rfc.camera import camera_from_config
from rfc.experiments import as_config, paper_config, shipped, with_changes
from rfc.setup import build, known_arm, make_camera, trajectory_of

NEW = ("seek_positions", "camera", "gain_scales", "box_configurations")


@pytest.fixture(autouse=True)
def fresh_cache(monkeypatch):
    monkeypatch.delenv("RFC_CACHE", raising=False)
    cache.clear()
    yield
    cache.clear()


@pytest.fixture(scope="module")
def runs():
    return sweep.plan(sweep.load_spec(shipped("robustness")))


def _bits(x):
    """An exact fingerprint of a value (floats by their bytes)."""
    return cache.fingerprint(x)


def _miss(name):
    return cache.stats().get(name, {}).get("misses", 0)


@pytest.mark.parametrize("index", [1, 8])  # draw 1 runs; draw 8's start is out of reach (skipped)
def test_skip_check_and_preflight_share_one_design(runs, index, monkeypatch):
    from rfc.preflight import check

    cfg = runs[index].config
    out = {}
    for shared in (False, True):
        cache.clear()
        monkeypatch.setattr(sweep, "SKIP_SHARES_DESIGN", shared)
        reason, tip = sweep.start_skip_reason(cfg)
        rep = None if reason is not None else check(as_config(cfg))
        out[shared] = (reason, None if tip is None else tip.tobytes(),
                       None if rep is None else _bits([rep.designed, rep.cfg["_design"], rep.text()]), _miss("design"))
    (r0, t0, d0, m0), (r1, t1, d1, m1) = out[False], out[True]
    assert r0 == r1 and t0 == t1 and d0 == d1  # the same skip verdict, start tip and designed values, bit for bit
    if index == 8:
        assert r1 is not None and r1.startswith("start out of reach")
        return
    assert r1 is None
    # shared: the skip check's design, then the first-torque build's resolve of the resolved config (3 before)
    assert (m0, m1) == (3, 2)


def test_skip_check_designs_as_without_a_trajectory(runs, monkeypatch):
    """The compiled trajectory the skip check now hands to the design gives the design it found without one."""
    monkeypatch.setenv("RFC_CACHE", "0")
    for r in runs[:6]:
        known = known_arm(r.config)
        got = []
        for traj in (None, trajectory_of(r.config, known)):
            try:
                got.append(_bits(design.resolve(r.config, known, make_camera, traj)))
            except design.StartUnreachable as exc:
                got.append(str(exc))
        assert got[0] == got[1], r.index


def _resolved(runs, index=1):
    from rfc.preflight import check

    return check(as_config(runs[index].config)).cfg


def test_seek_tour_kept_equals_computed(runs):
    cfg = _resolved(runs)
    known = known_arm(cfg)
    fresh = design._seek_positions(cfg, known, make_camera)
    assert len(fresh) >= 2
    cache.clear()
    first = design.seek_positions(cfg, known, make_camera)
    first[0][0] = 99.0  # a caller's change reaches neither the stored tour nor the next caller
    second = design.seek_positions(cfg, known, make_camera)
    assert cache.stats()["seek_positions"] == {"hits": 1, "misses": 1}
    assert len(second) == len(fresh)
    for a, b in zip(second, fresh):
        assert a.tobytes() == b.tobytes()
    # the drawn start's last bit: another key, computed, and that start's own tour
    q = list(cfg["start"]["q"])
    q[0] = math.nextafter(q[0], 10.0)
    moved = dict(cfg, start=dict(cfg["start"], q=q))
    got = design.seek_positions(moved, known, make_camera)
    assert cache.stats()["seek_positions"]["misses"] == 2
    assert _bits(got) == _bits(design._seek_positions(moved, known, make_camera))
    # another camera maker is not rfc.setup's: not kept
    design.seek_positions(cfg, known, lambda c, h, k: make_camera(c, h, k))
    assert cache.stats()["seek_positions"] == {"hits": 1, "misses": 2}


def _camera_bits(cam):
    return _bits([cam.K, cam.R_cw, cam.t_cw, list(cam.sensor), cam.unit, cam.projection_matrix])


def test_nominal_cameras_kept_and_keyed(runs):
    cfg = as_config(runs[1].config)
    table, h = cfg["camera"]["nominal"], 0.1
    a = make_camera(table, h, "camera.nominal")
    b = make_camera(table, h, "camera.nominal")
    assert cache.stats()["camera"] == {"hits": 1, "misses": 1}
    assert a is not b  # each call its own object (the pre-flight tells cameras apart by identity)
    fresh = camera_from_config(table, h, "camera.nominal")
    assert _camera_bits(a) == _camera_bits(fresh) == _camera_bits(b)
    pp, n = np.array([0.0, 0.0, h]), np.array([0.0, 0.0, 1.0])
    assert a.footprint(pp, n).tobytes() == fresh.footprint(pp, n).tobytes()
    assert make_camera(table, h, "camera.nominal").footprint(pp, n).tobytes() == fresh.footprint(pp, n).tobytes()
    # a hypothesis's last bit (height) and the plane's: other cameras, computed afresh
    t2 = dict(table, height=math.nextafter(float(table["height"]), 10.0))
    c = make_camera(t2, h, "camera.nominal")
    assert _camera_bits(c) == _camera_bits(camera_from_config(t2, h, "camera.nominal")) != _camera_bits(a)
    make_camera(table, math.nextafter(h, 1.0), "camera.nominal")
    assert cache.stats()["camera"]["misses"] == 3
    # the true camera (the harness's) is never kept
    t1 = make_camera(cfg["camera"]["true"], h, "camera.true")
    t2 = make_camera(cfg["camera"]["true"], h, "camera.true")
    assert t1 is not t2 and cache.stats()["camera"]["misses"] == 3


def test_gain_scales_kept_equal_computed():
    cfg = paper_config()
    assert cfg["adaptation"]["form"] == "scaled"
    s1 = build(cfg)
    s2 = build(cfg)
    assert cache.stats()["gain_scales"] == {"hits": 1, "misses": 1}
    known, kin, cam, p = s1.known, s1.kin, s1.camera_nominal, np.array(cfg["tool"]["nominal_offset"], float)
    base_d = known.base_dynamics(seed=cfg["sim"]["seed"])  # as rfc.setup.build makes its inputs
    theta_d0 = base_d.reduce_parameters(known.dynamic_parameters() * cfg["dynamics"]["nominal_scale"])
    theta_k0, theta_z0 = kin.parameters(cam.projection_matrix, p)
    ref = adaptation.gain_scales(known, kin, base_d, theta_d0, theta_k0, theta_z0, cam.projection_matrix, p,
                                 s1.regions, s1.trajectory, cfg["gains"]["k_p"], cfg["gains"]["alpha_x"],
                                 seed=cfg["sim"]["seed"], image_scale=cam.image_scale)
    for s in (s1, s2):
        g = s.gain_scales
        assert _bits([g.N_d, g.N_k, g.N_z, g.report]) == _bits([ref.N_d, ref.N_k, ref.N_z, ref.report])
    assert s2.gain_scales is not s1.gain_scales and s2.gain_scales.N_d is not s1.gain_scales.N_d  # copies
    assert _bits(vars(s1.gain_scales)) == _bits(vars(s2.gain_scales))
    # uncached: the same bits
    cache.DISABLED.add("gain_scales")
    try:
        s3 = build(cfg)
    finally:
        cache.DISABLED.discard("gain_scales")
    assert _bits(vars(s3.gain_scales)) == _bits(vars(s1.gain_scales))
    # a changed input (k_p's last bit): computed again
    build(with_changes(cfg, {"gains": {"k_p": math.nextafter(float(cfg["gains"]["k_p"]), 10.0)}}))
    assert cache.stats()["gain_scales"]["misses"] == 3  # the first, the DISABLED one, this one


def test_a_sweep_row_is_the_same_with_the_new_caches_off(runs, monkeypatch):
    """Two robustness draws (short runs), one after the other as a worker runs them: every column of the row
    but the timing ones is the same with the skip check's own design, the seek's tour, the cameras and the
    normalisations computed afresh."""
    cfgs = []
    for r in runs[1:3]:
        c = with_changes(r.config, {"sim": {"duration": 3.0}})
        c["_source"] = r.config.get("_source", "")
        cfgs.append(c)
    kept = [sweep.run_one(c) for c in cfgs]
    assert cache.stats()["seek_positions"]["hits"] >= 1 and cache.stats()["camera"]["hits"] >= 50
    assert cache.stats()["gain_scales"]["hits"] >= 1
    cache.clear()
    monkeypatch.setattr(sweep, "SKIP_SHARES_DESIGN", False)
    monkeypatch.setattr(cache, "DISABLED", set(NEW))
    plain = [sweep.run_one(c) for c in cfgs]
    for a, b in zip(kept, plain):
        assert a["status"] == b["status"] == "ok", (a.get("error"), b.get("error"))
        assert a["outcome"] != "skipped"
        diff = [k for k in set(a) | set(b) if k not in sweep.VOLATILE_COLUMNS and not _same(a.get(k), b.get(k))]
        assert not diff, diff


def _same(x, y):
    if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
        return True
    return x == y


# ---------------------------------------------------------------------------- the summary's parameter terms
def _short_result(cfg, seconds):
    from rfc.preflight import check
    from rfc.simulation import simulate

    c = with_changes(cfg, {"sim": {"duration": float(seconds)}})
    c["_source"] = cfg.get("_source", "")
    rep = check(as_config(c) if "_design" not in c else c)
    s = build(rep.cfg, rep.trajectory)
    try:
        return simulate(s)
    except Exception as exc:  # noqa: BLE001 - a diverged run still has its log
        return exc.result


@pytest.mark.parametrize("which", ["paper", "noise", "robustness_seek", "ur5", "faults"])  # noise: 30 Hz, declared
def test_energy_terms_compiled_equal_numpy(which, runs):
    """ΔE_proj, ΔE_mod, ΔE_Euler of rfc.monitor.energy_balance by the compiled pass equal the numpy reference's
    bytes (NaN included), on runs with the projection acting, the dead zone (noise: mod_* rows), the seek and
    a 6-joint arm; and so do V's parameter terms (rfc.monitor.lyapunov) and the whole energy balance."""
    from rfc import monitor
    from rfc.config import load

    if which == "robustness_seek":
        cfg, seconds = runs[4].config, 8.0
    elif which == "noise":  # a noisy 30 Hz camera, its noise declared: the dead zone acts (mod_* rows)
        cfg, seconds = with_changes(paper_config(), {"camera": {"sensor": {"rate_hz": 30.0, "noise_std": 0.005}},
                                                     "adaptation": {"noise_level": 0.005}}), 6.0
    elif which == "faults":  # a faulty camera's draw (dropouts, latency, noise)
        cfg, seconds = sweep.plan(sweep.load_spec(shipped("faults")))[3].config, 6.0
    else:
        cfg, seconds = load(shipped(which)), 6.0
    res = _short_result(cfg, seconds)
    n = len(res.log["t"])
    assert n > 1000
    got = monitor._parameter_terms(res, n)
    ref = monitor._parameter_terms_numpy(res, n)
    for a, b in zip(got, ref):
        assert a.dtype == b.dtype and a.shape == b.shape == (n - 1,)
        assert a.tobytes() == b.tobytes()
    assert np.any(got[2] != 0.0)  # the Euler term acts on every run (not vacuous)
    if which == "noise":
        assert np.any(got[1] != 0.0)  # the dead zone's term acts
    V, terms = monitor.lyapunov(res)
    e1 = monitor.energy_balance(res, V)
    old = monitor.SUMMARY_BATCHED
    monitor.SUMMARY_BATCHED = False
    try:
        V0, terms0 = monitor.lyapunov(res)
        e0 = monitor.energy_balance(res, V0)
    finally:
        monitor.SUMMARY_BATCHED = old
    assert terms.tobytes() == terms0.tobytes() and V.tobytes() == V0.tobytes()  # the parameter terms of V too
    assert np.any(terms[:, 3:] != 0.0)
    assert e1["rho"].tobytes() == e0["rho"].tobytes()
    _scalar_kernels_equal_array_kernels(res)
    monitor.SUMMARY_BATCHED = False
    try:
        s0 = monitor.seek_energy(res)
    finally:
        monitor.SUMMARY_BATCHED = old
    s1 = monitor.seek_energy(res)
    assert s1.tobytes() == s0.tobytes()
    if which == "robustness_seek":
        assert np.any(s1 != 0.0)  # the seek moved the box (not vacuous)
    from rfc.results import summarize

    a = summarize(res)
    monitor.SUMMARY_BATCHED = False
    try:
        b = summarize(res)
    finally:
        monitor.SUMMARY_BATCHED = old
    assert _bits(a) == _bits(b)  # the whole summary, every number by its bits
    assert _bits({k: v for k, v in e1.items() if k != "rho"}) == _bits({k: v for k, v in e0.items() if k != "rho"})


def test_energy_terms_projection_rows_counted(runs):
    """The compiled pass finds the rows the projection moved as the numpy reference does: a changed correction
    in one row (a proj_k entry set) changes ΔE_proj at that row only."""
    from rfc import monitor
    from rfc.config import load

    res = _short_result(load(shipped("paper")), 3.0)
    n = len(res.log["t"])
    before = monitor._parameter_terms(res, n)[0].copy()
    k = n // 2
    res.log["proj_k"] = np.array(res.log["proj_k"], copy=True)
    res.log["proj_k"][k, 0] += 1e-3
    after = monitor._parameter_terms(res, n)[0]
    ref = monitor._parameter_terms_numpy(res, n)[0]
    assert after.tobytes() == ref.tobytes()
    changed = np.flatnonzero(after != before)
    assert k in changed and set(changed) <= {k - 1, k}


# ---------------------------------------------------------------------------- the footprint's distance
def test_footprint_distance_equals_the_cameras(runs):
    """rfc.design.FootprintDistance gives distance_outside_footprint's bits for every hypothesis camera of the
    robustness bounds, at points inside, outside, on the edges' lines and at the corners, on the motion plane
    and off it, and for a tilted plane normal."""
    cfg = as_config(runs[1].config)
    from rfc.preflight import check

    rcfg = check(cfg).cfg
    h = rcfg["robot"]["plane_height"]
    unc = design._nominal_view(rcfg)["uncertainty"]
    cams = [make_camera(c, h, "camera.nominal") for c in design.camera_hypotheses(rcfg["camera"]["nominal"], unc)]
    rng = np.random.default_rng(3)
    n_inside = n_outside = 0
    for normal in (np.array([0.0, 0.0, 1.0]), np.array([0.02, -0.01, 1.0])):
        pp = np.array([0.0, 0.0, h])
        for cam in cams:
            C = cam.footprint(pp, normal / np.linalg.norm(normal))
            centre = C.mean(axis=0)
            pts = list(centre + rng.normal(0.0, 0.4, (40, 3))) + list(C) + [0.5 * (C[0] + C[1]), centre]
            dist = design.FootprintDistance(cam, pp, normal)
            for p in pts:
                want = cam.distance_outside_footprint(p, pp, normal)
                got = dist(p)
                assert np.float64(got).tobytes() == np.float64(want).tobytes(), (p, got, want)
                n_inside += want < 0
                n_outside += want > 0
    assert n_inside > 50 and n_outside > 50  # both branches of the sign test ran
    with pytest.raises(Exception, match="p"):
        design.FootprintDistance(cams[0], pp, normal)([0.0, np.nan, 0.0])  # validated as the camera's


@pytest.mark.parametrize("index", [1, 4])
def test_preflight_and_start_design_same_with_the_cameras_own_distance(runs, index, monkeypatch):
    """The pre-flight's findings (the start's spread over the hypotheses) and the designed start (its bisection)
    are the same bits with FootprintDistance as with the camera's own distance_outside_footprint."""
    from rfc.preflight import check

    cfg = as_config(runs[index].config)
    monkeypatch.setenv("RFC_CACHE", "0")
    rep = check(cfg)
    fast = _bits([rep.designed, rep.text(), rep.summary()])

    class CamerasOwn:
        def __init__(self, cam, pp, n):
            self.cam, self.pp, self.n = cam, pp, n

        def __call__(self, p):
            return self.cam.distance_outside_footprint(p, self.pp, self.n)

    monkeypatch.setattr(design, "FootprintDistance", CamerasOwn)
    rep0 = check(cfg)
    assert _bits([rep0.designed, rep0.text(), rep0.summary()]) == fast
    assert "outside their views" in rep.text()  # the spread line is there (the start outside the view)


def test_box_grid_kept_equals_computed(runs):
    """The box's grid of configurations (rfc.design.box_configurations): kept = computed, bit for bit; the same
    grid for two draws' designs (the box's centre configuration does not depend on the drawn start); a changed
    q0 (its last bit) is another key."""
    from rfc.sweep import start_skip_reason

    start_skip_reason(runs[1].config)
    assert cache.stats()["box_configurations"] == {"hits": 0, "misses": 1}  # the ceiling's grid (K_s is given)
    start_skip_reason(runs[2].config)
    assert cache.stats()["box_configurations"] == {"hits": 1, "misses": 1}  # the next draw: no new grid
    cfg = as_config(runs[1].config)
    known = known_arm(cfg)
    rcfg, _ = design.resolve(cfg, known, make_camera)
    box_c, half = np.asarray(rcfg["cartesian"]["centre"], float), np.asarray(rcfg["cartesian"]["half_width"], float)
    mask = [float(b) for b in rcfg["cartesian"]["constrain"]]
    q0 = known.q_from_angles(rcfg["start"]["q"], "start.q")
    a = design.box_configurations(known, box_c, half, mask, q0)
    a[0][0] = 99.0  # the caller's change does not reach the stored grid
    b = design.box_configurations(known, box_c, half, mask, q0)
    fresh = design._box_configurations(known, box_c, half, mask, q0)
    assert len(b) == len(fresh) == 25 and all(x.tobytes() == y.tobytes() for x, y in zip(b, fresh))
    q1 = q0.copy()
    q1[1] = math.nextafter(q1[1], 10.0)
    misses = cache.stats()["box_configurations"]["misses"]
    c = design.box_configurations(known, box_c, half, mask, q1)
    assert cache.stats()["box_configurations"]["misses"] == misses + 1
    assert _bits(c) == _bits(design._box_configurations(known, box_c, half, mask, q1))


def _scalar_kernels_equal_array_kernels(res):
    """The summary's region flags and potentials on scalars equal the kernels on array slices, bit for bit."""
    from rfc import monitor

    log, reg, box = res.log, res.setup.regions, res.setup.box
    n = len(log["t"])
    rc = monitor.box_centres(res)
    x, r = np.ascontiguousarray(log["x"], dtype=float), np.ascontiguousarray(log["r"], dtype=float)
    out = []
    for kern in (monitor._region_flags, monitor._region_flags_arrays):
        f = np.zeros((3, n), dtype=np.bool_)
        kern(x, log["seen"] > 0, r, rc, reg.x_E, reg.a, reg.kappa * reg.a, reg.n_E, box.half, box.mask, f[0], f[1], f[2])
        out.append(f)
    assert np.array_equal(out[0], out[1]) and out[0].any() and not out[0].all()
    xd = np.ascontiguousarray(log["x_d"], dtype=float)
    pots = []
    for kern in (monitor._potentials, monitor._potentials_arrays):
        po, pc = np.empty(n), np.empty(n)
        kern(x[:, :2].copy() if x.shape[1] > 2 else x, xd[:, :2].copy() if xd.shape[1] > 2 else xd, r, rc, reg.x_E,
             reg.a, reg.n_E, reg.kappa, reg.k_xE, reg.xb_plus, reg.xb_minus, reg.k_T, reg.N, box.half, box.mask, box.N,
             box.Ps, po, pc)
        pots.append((po.tobytes(), pc.tobytes()))
    assert pots[0] == pots[1]


def test_a_camera_table_the_key_cannot_encode_is_built_not_kept(runs):
    """A nominal table holding an object the cache cannot fingerprint exactly: the camera is built as before
    (camera_from_config reads only its numbers), never kept."""
    cfg = as_config(runs[1].config)
    table = dict(cfg["camera"]["nominal"], note=object())
    with pytest.raises(TypeError):
        cache.fingerprint(table)
    a = make_camera(table, 0.1, "camera.nominal")
    b = make_camera(table, 0.1, "camera.nominal")
    assert a is not b and _camera_bits(a) == _camera_bits(make_camera(cfg["camera"]["nominal"], 0.1, "camera.nominal"))
    assert cache.stats().get("camera", {}).get("hits", 0) == 0


def test_markers_preflight_same_with_cameras_kept_and_not(monkeypatch):
    """The UR5 three-marker pre-flight (its per-marker P3 tells the nominal camera from the hypotheses by identity,
    and one hypothesis equals the nominal camera): the same report with the cameras kept as built afresh."""
    from rfc.config import load
    from rfc.preflight import check

    cfg = load(shipped("ur5_markers"))
    kept = check(cfg)
    kept2 = check(cfg)  # every camera a kept one now
    assert cache.stats()["camera"]["hits"] > 0
    monkeypatch.setattr(cache, "DISABLED", {"camera"})
    fresh = check(cfg)
    assert kept.text() == kept2.text() == fresh.text()
    assert "of 1875" in kept.text()


def test_p3_count_compiled_equals_f_E(runs, monkeypatch):
    """P3's count by the compiled pass equals regions.f_E per hypothesis: on random image points around the
    external region (inside, outside, behind the camera, NaN) and in the pre-flight's P3 line of robustness draws
    and the UR5."""
    from rfc import preflight
    from rfc.config import load
    from rfc.regions import ImageRegions

    reg = ImageRegions([0.1, -0.2], [3.0, 2.5], 4, 0.7, [2.0, 1.5], [-1.8, -1.9], N=4, k_xE=1.0, k_T=1.0, delta=0.05)
    rng = np.random.default_rng(5)
    x = rng.normal(0.0, 3.0, (4000, 2))
    x[7] = np.nan
    Z = rng.normal(1.0, 0.8, 4000)
    want = sum(not (z > 0 and reg.f_E(xi) < 0.0) for xi, z in zip(x, Z))
    got = preflight._outside_external(x, Z, reg.x_E, reg.a, reg.n_E)
    assert got == want and 0 < want < 4000
    for cfg in (as_config(runs[1].config), as_config(runs[4].config), load(shipped("ur5"))):
        texts = []
        for compiled in (True, False):
            monkeypatch.setattr(preflight, "P3_COMPILED", compiled)
            rep = preflight.check(cfg)
            texts.append([(f.check, f.level, f.message) for f in rep.findings if f.check == "P3"])
        assert texts[0] == texts[1] and len(texts[0]) == 1
