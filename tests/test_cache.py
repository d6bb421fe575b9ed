"""rfc.cache: what is the same for every run of a sweep, kept per process (issue #19, item 3).

Each cached value must equal the uncached one (the same numbers), and a changed input (a nominal value,
the URDF's text, a region's size) must give a fresh computation, never the stored value.
"""

import math

import numpy as np
import pinocchio as pin
import pytest

from rfc import cache
from rfc.experiments import paper_config, with_changes
from rfc.monitor import _static_region_preconditions, static_region_preconditions
from rfc.setup import known_arm
from rfc.trajectory import for_config


@pytest.fixture(autouse=True)
def fresh_cache(monkeypatch):
    monkeypatch.delenv("RFC_CACHE", raising=False)
    cache.clear()
    yield
    cache.clear()


def test_fingerprint_is_exact():
    a = {"x": [1.0, 2.0], "y": np.arange(3.0), "z": "s"}
    assert cache.fingerprint(a) == cache.fingerprint({"z": "s", "y": np.arange(3.0), "x": [1.0, 2.0]})
    b = {"x": [1.0, math.nextafter(2.0, 3.0)], "y": np.arange(3.0), "z": "s"}  # one bit of one float
    assert cache.fingerprint(a) != cache.fingerprint(b)
    assert cache.fingerprint(np.arange(3.0)) != cache.fingerprint(np.arange(3))  # the dtype is part of it
    assert cache.fingerprint(np.zeros((2, 3))) != cache.fingerprint(np.zeros((3, 2)))  # and the shape
    assert cache.fingerprint([1, 2]) != cache.fingerprint((1, 2)) != cache.fingerprint([1.0, 2.0])
    assert cache.fingerprint(True) != cache.fingerprint(1)
    with pytest.raises(TypeError, match="cannot fingerprint"):
        cache.fingerprint(object())


def test_memo_computes_once_per_key_and_copies():
    calls = []

    def compute(v):
        calls.append(v)
        return {"v": [v]}

    first = cache.memo("t", (1.0,), lambda: compute(1.0))
    first["v"].append("changed by the caller")
    second = cache.memo("t", (1.0,), lambda: compute(1.0))
    assert second == {"v": [1.0]} and calls == [1.0]  # stored once, and the caller's change did not reach it
    third = cache.memo("t", (math.nextafter(1.0, 2.0),), lambda: compute(2.0))
    assert third == {"v": [2.0]} and calls == [1.0, 2.0]  # another key: computed
    assert cache.stats()["t"] == {"hits": 1, "misses": 2}


def test_memo_off(monkeypatch):
    monkeypatch.setenv("RFC_CACHE", "0")
    n = []
    for _ in range(3):
        cache.memo("off", (1,), lambda: n.append(1))
    assert len(n) == 3 and not cache.enabled()


def _mass(arm, q):
    return pin.crba(arm.model, arm.model.createData(), q)


def test_known_arm_cached_equals_parsed(monkeypatch):
    cfg = paper_config()
    a1 = known_arm(cfg)
    a2 = known_arm(cfg)
    assert cache.stats()["known_arm"] == {"hits": 1, "misses": 1}
    monkeypatch.setenv("RFC_CACHE", "0")
    ref = known_arm(cfg)  # parsed from the URDF, no cache
    assert a2 is not a1 and a2.model is not a1.model  # a fresh copy each time
    assert a2.model == ref.model and a2.flange_id == ref.flange_id and a2.urdf_xml == ref.urdf_xml
    pin.seed(0)
    for _ in range(5):
        q = pin.randomConfiguration(ref.model)
        assert np.array_equal(_mass(a2, q), _mass(ref, q))
        assert np.array_equal(a2.kinematics(q)[0], ref.kinematics(q)[0])
    from rfc.design import arm_geometry

    g2, gr = arm_geometry(a2), arm_geometry(ref)
    assert g2.keys() == gr.keys() and all(np.array_equal(g2[k], gr[k]) for k in gr)
    # a change made to one copy does not reach the next run's
    a1.model.inertias[1].mass = 123.0
    assert known_arm(cfg).model.inertias[1].mass == ref.model.inertias[1].mass


def test_known_arm_changed_urdf_is_parsed_again(tmp_path):
    from rfc.setup import URDF_DIR

    src = (URDF_DIR / "scara_tool.urdf").read_text()
    p = tmp_path / "arm.urdf"
    p.write_text(src)
    cfg = with_changes(paper_config(), {"robot": {"urdf": str(p)}})
    m1 = known_arm(cfg).model.inertias[1].mass
    assert 'mass value="' in src
    i = src.index('mass value="') + len('mass value="')
    j = src.index('"', i)
    p.write_text(src[:i] + repr(float(src[i:j]) + 1.0) + src[j:])  # one nominal mass + 1 kg
    m2 = known_arm(cfg).model.inertias[1].mass
    assert m2 == pytest.approx(m1 + 1.0) and cache.stats()["known_arm"]["misses"] == 2


def test_trajectory_cached_equals_compiled(monkeypatch):
    cfg = paper_config()
    t1 = for_config(cfg)
    t2 = for_config(cfg)
    assert cache.stats()["trajectory"] == {"hits": 1, "misses": 1} and t2 is not t1
    monkeypatch.setenv("RFC_CACHE", "0")
    ref = for_config(cfg)
    assert np.array_equal(t2.table, ref.table) and t2.summary() == ref.summary()
    monkeypatch.delenv("RFC_CACHE")
    before = cache.stats()["trajectory"]
    other = for_config(with_changes(cfg, {"trajectory": {"radius": cfg["trajectory"]["radius"] * 1.01}}))
    after = cache.stats()["trajectory"]
    assert after["misses"] == before["misses"] + 1 and after["hits"] == before["hits"]
    assert not np.array_equal(other.table, ref.table)
    assert other.extent == pytest.approx(ref.extent * 1.01)


def test_static_region_preconditions_cached_and_keyed():
    import dataclasses

    from rfc.setup import build

    setup = build(paper_config())
    reg, traj = setup.regions, setup.trajectory
    first = static_region_preconditions(reg, traj)
    again = static_region_preconditions(dataclasses.replace(reg), traj)  # another object, the same numbers
    assert again == first == _static_region_preconditions(reg, traj) == (True, True)
    hits = cache.stats()["static_region_preconditions"]["hits"]
    assert hits >= 1
    # the external region's half-axes shrunk (the task boundaries kept): P0 fails, from a fresh computation
    small = dataclasses.replace(reg, a=np.asarray(reg.a) * 0.8)
    p0, p1 = static_region_preconditions(small, traj)
    assert (p0, p1) == _static_region_preconditions(small, traj) and p0 is False
    assert cache.stats()["static_region_preconditions"]["hits"] == hits


def test_a_sweep_run_is_the_same_with_and_without_the_cache(monkeypatch):
    """Two draws of the robustness set (short runs): the second reuses the cache; both rows equal those of
    the same draws with RFC_CACHE=0, every column but the timing ones."""
    from rfc.sweep import VOLATILE_COLUMNS, load_spec, plan, run_one
    from rfc.experiments import shipped

    runs = plan(load_spec(shipped("robustness")))
    cfgs = []
    for r in runs:
        c = with_changes(r.config, {"sim": {"duration": 3.0}})
        c["_source"] = r.config.get("_source", "")
        cfgs.append(c)
        if len(cfgs) == 2:
            break
    cached = [run_one(c) for c in cfgs]
    assert cache.stats()["known_arm"]["hits"] >= 2 and cache.stats()["trajectory"]["hits"] >= 2
    monkeypatch.setenv("RFC_CACHE", "0")
    plain = [run_one(c) for c in cfgs]
    for a, b in zip(cached, plain):
        assert a["status"] == b["status"] == "ok", (a.get("error"), b.get("error"))
        keys = set(a) | set(b)
        diff = [k for k in keys if k not in VOLATILE_COLUMNS and not _same(a.get(k), b.get(k))]
        assert not diff, diff


def _same(x, y):
    if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
        return True
    return x == y


def test_known_arm_warns_of_missing_meshes_on_every_load(tmp_path):
    import shutil

    from rfc import config
    from rfc.experiments import shipped
    from rfc.robot import EXAMPLE_ROBOTS, example_robot_data_dir

    lone = tmp_path / "kinova_alone.urdf"
    shutil.copy(example_robot_data_dir() / EXAMPLE_ROBOTS["kinova"][0], lone)  # its meshes resolve nowhere
    cfg = config.load(shipped("kinova"))
    cfg["robot"].update(example_robot_data="", urdf=str(lone), flange="j2s6s200_end_effector")
    for _ in range(2):  # parsed, then from the cache: the same warning
        with pytest.warns(UserWarning, match="mesh file.*not found.*drawn without them"):
            arm = known_arm(cfg)
        assert arm.missing_meshes
    assert cache.stats()["known_arm"] == {"hits": 1, "misses": 1}


def test_region_flags_kept_for_the_summary_and_recomputed_for_a_new_log():
    from rfc.monitor import _region_flags_of, region_flags
    from rfc.setup import build
    from rfc.simulation import simulate

    result = simulate(build(paper_config()), duration=6.0)
    n = len(result.log["t"])
    first = region_flags(result)
    assert first[0].any() and first[2].any()  # the tip was seen inside both regions
    assert all(np.array_equal(a, b) for a, b in zip(first, _region_flags_of(result, n)))
    first[0][:] = ~first[0]  # the caller's copy: the kept flags do not change
    assert all(np.array_equal(a, b) for a, b in zip(region_flags(result), _region_flags_of(result, n)))
    x = result.log["x"].copy()
    x[:] = 100.0  # far outside every region: a new signal array is computed again
    result.log["x"] = x
    in_ref, _, in_ext = region_flags(result)
    assert not in_ref.any() and not in_ext.any() and _region_flags_of(result, n)[0].sum() == 0


def _robustness_draws(n):
    from rfc.experiments import shipped
    from rfc.sweep import load_spec, plan

    return [r.config for r in plan(load_spec(shipped("robustness")))[:n]]


def test_design_cached_equals_designed(monkeypatch):
    from rfc import design
    from rfc.setup import make_camera

    cfg = _robustness_draws(1)[0]
    known = known_arm(cfg)
    out1, d1 = design.resolve(cfg, known, make_camera)
    out2, d2 = design.resolve(cfg, known_arm(cfg), make_camera)
    assert cache.stats()["design"] == {"hits": 1, "misses": 1}
    monkeypatch.setenv("RFC_CACHE", "0")
    ref_out, ref_d = design.resolve(cfg, known, make_camera)
    assert cache.fingerprint(d2) == cache.fingerprint(ref_d) and cache.fingerprint(out2) == cache.fingerprint(ref_out)
    assert "start.q" in ref_d and "cartesian.centre" in ref_d  # the draw's start and the box were designed
    d2["start.q"][0] += 1.0  # a caller's change does not reach the next run
    monkeypatch.delenv("RFC_CACHE")
    assert design.resolve(cfg, known, make_camera)[1]["start.q"] == ref_d["start.q"]


def test_design_key_holds_the_nominal_view_and_the_model():
    from rfc import design
    from rfc.setup import make_camera

    cfg = _robustness_draws(1)[0]
    known = known_arm(cfg)
    _, d0 = design.resolve(cfg, known, make_camera)
    # the truth is not an input of the design: another true tool is the same design, from the cache
    truth = with_changes(cfg, {"tool": {"true_mass": cfg["tool"]["true_mass"] + 0.05}})
    truth["_source"] = cfg["_source"]
    assert design.resolve(truth, known, make_camera)[1] == d0 and cache.stats()["design"]["hits"] == 1
    # a nominal value is: the nominal camera 2 cm higher moves the designed box centre and start
    nom = with_changes(cfg, {"camera": {"nominal": {"height": cfg["camera"]["nominal"]["height"] + 0.02}}})
    nom["_source"] = cfg["_source"]
    _, d1 = design.resolve(nom, known, make_camera)
    assert cache.stats()["design"]["misses"] == 2 and d1["start.q"] != d0["start.q"]
    # so is the known model itself: a heavier nominal link changes the designed damping K_s
    auto = with_changes(cfg, {"gains": {"K_s": "auto"}})
    auto["_source"] = cfg["_source"]
    _, d2 = design.resolve(auto, known, make_camera)
    heavy = known_arm(cfg)
    heavy.model.inertias[2].mass *= 2.0
    _, d3 = design.resolve(auto, heavy, make_camera)
    assert cache.stats()["design"]["misses"] == 4 and not np.array_equal(d3["gains.K_s"], d2["gains.K_s"])


def test_base_reductions_cached_equal_computed(monkeypatch):
    from rfc.regressors import KinematicRegressors

    cfg = paper_config()
    a = KinematicRegressors(known_arm(cfg), image_range=(-5.0, 5.0), seed=0)
    b = KinematicRegressors(known_arm(cfg), image_range=(-5.0, 5.0), seed=0)
    d1 = known_arm(cfg).base_dynamics(seed=0)
    d2 = known_arm(cfg).base_dynamics(seed=0)
    assert cache.stats()["kinematic_base"] == {"hits": 1, "misses": 1}
    assert cache.stats()["base_dynamics"] == {"hits": 1, "misses": 1}
    monkeypatch.setenv("RFC_CACHE", "0")
    ref = KinematicRegressors(known_arm(cfg), image_range=(-5.0, 5.0), seed=0)
    dref = known_arm(cfg).base_dynamics(seed=0)
    for x, y in ((b.base_k, ref.base_k), (b.base_z, ref.base_z), (d2, dref)):
        assert cache.fingerprint(x) == cache.fingerprint(y)  # every attribute, bit for bit
    assert b.base_k is not a.base_k and d2 is not d1
    monkeypatch.delenv("RFC_CACHE")
    # the image range, the seed and the model are in the key: each is a fresh reduction
    KinematicRegressors(known_arm(cfg), image_range=(-4.0, 4.0), seed=0)
    KinematicRegressors(known_arm(cfg), image_range=(-5.0, 5.0), seed=1)
    other = known_arm(cfg)
    other.model.lowerPositionLimit[0] += 0.1  # another sampled range of q
    KinematicRegressors(other, image_range=(-5.0, 5.0), seed=0)
    other.base_dynamics(seed=0)
    assert cache.stats()["kinematic_base"]["misses"] == 1 + 3 + 1  # (the RFC_CACHE=0 one counts too)
    assert cache.stats()["base_dynamics"]["misses"] == 1 + 1 + 1


def test_camera_footprint_kept_per_plane():
    from rfc.setup import build

    cam = build(paper_config()).camera_nominal
    p0, n = np.array([0.0, 0.0, 0.4]), np.array([0.0, 0.0, 1.0])
    first = cam.footprint(p0, n)
    assert np.array_equal(first, cam._footprint(p0, n))
    first[:] = 0.0  # the caller's copy
    assert np.array_equal(cam.footprint(p0, n), cam._footprint(p0, n))
    higher = cam.footprint(np.array([0.0, 0.0, 0.5]), n)  # another plane: computed for it
    assert np.array_equal(higher, cam._footprint(np.array([0.0, 0.0, 0.5]), n))
    assert not np.allclose(higher[:, :2], cam.footprint(p0, n)[:, :2])
    tip = np.array([0.1, 0.2, 0.4])
    import dataclasses

    fresh = dataclasses.replace(cam)  # the same camera, nothing kept yet
    assert "_footprints" not in fresh.__dict__
    assert cam.distance_outside_footprint(tip, p0, n) == fresh.distance_outside_footprint(tip, p0, n)


def test_design_with_a_compiled_trajectory_is_kept_and_keyed_by_it():
    from rfc import design
    from rfc.setup import make_camera

    cfg = _robustness_draws(1)[0]
    known = known_arm(cfg)
    traj = for_config(cfg)
    _, d0 = design.resolve(cfg, known, make_camera, traj)
    _, d1 = design.resolve(cfg, known, make_camera, for_config(cfg))
    assert d1 == d0 and cache.stats()["design"] == {"hits": 1, "misses": 1}
    c = cfg["trajectory"]["centre"]
    moved = for_config(with_changes(cfg, {"trajectory": {"centre": [c[0] - 0.1, c[1]]}}))
    _, d2 = design.resolve(cfg, known, make_camera, moved)  # the table's centre is x_c, the regions' centre
    assert cache.stats()["design"]["misses"] == 2 and d2["regions.x_E"] != d0["regions.x_E"]
