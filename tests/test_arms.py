"""Every fixed-base arm of example-robot-data (issue #17, items 1-4): loaded by name and by a plain
URDF path, meshes found (or warned about) before simulating, one angle per joint, a design that
respects the arm. The short runs of each shipped arm config are in test_arm_runs.py."""

from __future__ import annotations

import copy
import shutil

import numpy as np
import pinocchio as pin
import pytest

from rfc import config, design, preflight
from rfc.errors import ConfigError
from rfc.experiments import shipped
from rfc.robot import EXAMPLE_ROBOTS, RobotModel, example_robot_data_dir
from rfc.setup import build, known_arm, make_camera, start_q

#: name -> number of joints left after the gripper lock (the arm's own DoF)
DOF = {"ur3": 6, "ur5": 6, "ur10": 6, "panda": 7, "kinova": 6, "xarm7": 7, "z1": 6, "so100": 5, "so101": 5}


def _validate(cfg: dict) -> dict:
    return config.validate({k: v for k, v in cfg.items() if not k.startswith("_")})


def _urdf_path_config(name: str) -> dict:
    """The shipped config of ``name`` with the arm given by robot.urdf (the same file), flange and lock list."""
    cfg = config.load(shipped(name))
    rel, flange, lock = EXAMPLE_ROBOTS[name]
    cfg["robot"].update(example_robot_data="", urdf=str(example_robot_data_dir() / rel), flange=flange,
                        lock_joints=list(cfg["robot"]["lock_joints"] or lock))
    return _validate(cfg)


#: Every arm loadable by name has a shipped config (the SO-100's since its wrist-roll analysis, docs/robots.md)
SHIPPED = sorted(EXAMPLE_ROBOTS)


def test_every_listed_arm_has_a_dof_count_and_a_short_shipped_config():
    assert set(EXAMPLE_ROBOTS) == set(DOF)
    for name in SHIPPED:
        assert config.load(shipped(name))["robot"]["example_robot_data"] == name
        assert len(shipped(name).read_text().splitlines()) < 20, name
    with pytest.raises(ConfigError, match="a shipped experiment: .*so100"):
        shipped("so99")


@pytest.mark.parametrize("name", sorted(EXAMPLE_ROBOTS))
def test_each_arm_loads_with_its_flange_lock_list_and_meshes(name):
    arm = RobotModel.from_example_robot_data(name)
    rel, flange, lock = EXAMPLE_ROBOTS[name]
    assert arm.nv == DOF[name] and arm.flange == flange
    assert not set(lock) & set(arm.joint_names)  # the gripper's joints are locked
    assert arm.model.frames[arm.flange_id].name == flange
    # every visual mesh resolves: Pinocchio's own loader builds the visual model with its meshes
    assert arm.missing_meshes == ()
    gm = pin.buildGeomFromUrdfString(arm.model, arm.urdf_xml, pin.GeometryType.VISUAL, package_dirs=arm.package_dirs)
    meshes = [g.meshPath for g in gm.geometryObjects if g.meshPath]
    assert meshes and all(__import__("os").path.isfile(m) for m in meshes)


def test_an_unknown_arm_lists_the_ones_there_are():
    with pytest.raises(ConfigError) as e:
        RobotModel.from_example_robot_data("talos")
    assert e.value.key == "robot.example_robot_data"
    for name in EXAMPLE_ROBOTS:
        assert name in str(e.value)


def test_a_plain_urdf_path_into_the_package_finds_its_package_meshes():
    """issue #17: the Kinova through robot.urdf failed after 60 s on package://example-robot-data/... meshes."""
    path = example_robot_data_dir() / EXAMPLE_ROBOTS["kinova"][0]
    arm = RobotModel.from_urdf(path, "j2s6s200_end_effector")
    assert arm.missing_meshes == ()
    share = example_robot_data_dir().parent.parent.resolve()  # the folder holding example-robot-data
    assert share in [__import__("pathlib").Path(d).resolve() for d in arm.package_dirs]
    gm = pin.buildGeomFromUrdfString(arm.model, arm.urdf_xml, pin.GeometryType.VISUAL, package_dirs=arm.package_dirs)
    assert sum(bool(g.meshPath) for g in gm.geometryObjects) > 0


def test_meshes_that_cannot_be_found_are_warned_about_before_simulating_and_the_scene_goes_without(tmp_path):
    from rfc.viz import scene as scene_mod

    src = example_robot_data_dir() / EXAMPLE_ROBOTS["kinova"][0]
    lone = tmp_path / "kinova_alone.urdf"
    shutil.copy(src, lone)  # outside its package: package://example-robot-data/... resolves nowhere
    with pytest.warns(UserWarning, match="mesh file.*not found.*drawn without them"):
        arm = RobotModel.from_urdf(lone, "j2s6s200_end_effector")
    assert arm.missing_meshes and all(m.startswith("package://example-robot-data/") for m in arm.missing_meshes)
    with pytest.raises((ValueError, RuntimeError)):  # what the scene met after the run before issue #17
        pin.buildGeomFromUrdfString(arm.model, arm.urdf_xml, pin.GeometryType.VISUAL, package_dirs=arm.package_dirs)
    cfg = config.load(shipped("kinova"))
    cfg["robot"].update(example_robot_data="", urdf=str(lone), flange="j2s6s200_end_effector")
    with pytest.warns(UserWarning, match="mesh file"):  # when the arm is loaded, before the pre-flight's finding
        rep = preflight.check(_validate(cfg))
    warn = [f for f in rep.warnings if f.check == "meshes"]
    assert len(warn) == 1 and str(len(arm.missing_meshes)) in warn[0].message
    assert not rep.infeasible
    gm = scene_mod._visual_model(arm)  # no error: the visual model without the missing meshes
    assert not any(g.meshPath for g in gm.geometryObjects)


def test_a_wrong_flange_names_the_key_and_lists_the_frames():
    cfg = config.load(shipped("ur10"))
    cfg["robot"]["flange"] = "tool9"
    with pytest.raises(ConfigError) as e:
        known_arm(_validate(cfg))
    assert e.value.key == "robot.flange" and e.value.value == "tool9"
    for frame in ("tool0", "wrist_3_link", "ee_link"):
        assert frame in str(e.value)


def test_a_wrong_lock_joint_names_the_key_and_lists_the_joints():
    cfg = config.load(shipped("z1"))
    cfg["robot"]["lock_joints"] = ["jointGrip"]
    with pytest.raises(ConfigError) as e:
        known_arm(_validate(cfg))
    assert e.value.key == "robot.lock_joints" and "jointGripper" in str(e.value) and "joint1" in str(e.value)


# ---------------------------------------------------------------------------- one angle per joint
def test_continuous_joints_take_one_angle_each_and_match_pinocchios_cos_sin():
    arm = RobotModel.from_example_robot_data("kinova")
    assert (arm.nq, arm.nv) == (9, 6)
    rng = np.random.default_rng(3)
    for _ in range(5):
        a = rng.uniform(-3.0, 3.0, 6)
        q = arm.q_from_angles(a)
        assert q.shape == (9,)
        # Pinocchio's own integrate from neutral by the angles gives the same configuration
        np.testing.assert_allclose(q, pin.integrate(arm.model, pin.neutral(arm.model), a), atol=1e-12)
        np.testing.assert_allclose(arm.angles_from_q(q), np.arctan2(np.sin(a), np.cos(a)), atol=1e-12)
    # a continuous joint has no angle limits, a revolute one keeps its URDF limits
    assert np.isinf(arm.angle_lower[0]) and arm.angle_lower[1] == pytest.approx(arm.lower[2])


def test_a_wrong_number_of_joint_values_names_the_key_and_the_joints():
    arm = RobotModel.from_example_robot_data("kinova")
    for key in ("start.q", "start.q_ref"):
        with pytest.raises(ConfigError) as e:
            arm.q_from_angles([0.0] * 9, key)
        assert e.value.key == key and "6 joint values" in str(e.value)
        for j in arm.joint_names:
            assert j in str(e.value)


def test_start_q_outside_a_limit_names_the_joint():
    arm = RobotModel.from_example_robot_data("kinova")
    with pytest.raises(ConfigError) as e:
        start_q(arm, [0.0, 0.1, 1.0, 0.0, 1.0, 0.0])  # joint 2 allows [0.82, 5.46] rad
    assert e.value.key == "start.q" and "j2s6s200_joint_2" in str(e.value)


def test_the_kinova_design_prints_and_builds_from_six_angles():
    cfg = config.load(shipped("kinova"))
    rep = preflight.check(cfg)
    assert len(rep.designed["start.q"]) == 6 and len(rep.designed["start.q_ref"]) == 6
    s = build(rep.cfg)
    assert s.q0.shape == (9,)
    np.testing.assert_allclose(s.known.angles_from_q(s.q0), rep.designed["start.q"], atol=1e-12)
    # the same six angles written by hand give the same start
    cfg2 = copy.deepcopy(cfg)
    cfg2["start"]["q"] = rep.designed["start.q"]
    s2 = build(preflight.check(_validate(cfg2)).cfg)
    np.testing.assert_allclose(s2.q0, s.q0, atol=1e-12)


# ---------------------------------------------------------------------------- a design that respects the arm
def test_without_a_tool_down_posture_the_ready_posture_still_puts_the_tip_over_the_target():
    """The SO-101 of so101.toml (wrist roll locked: 4 DoF) cannot point the tool down over its target."""
    cfg = config.load(shipped("so101"))
    arm = known_arm(cfg)
    p = np.array(cfg["tool"]["nominal_offset"])
    q = design.ready_configuration(arm, p, cfg["camera"]["nominal"]["target"])
    r, R, _, _ = arm.kinematics(q)
    np.testing.assert_allclose((r + R @ p)[:2], cfg["camera"]["nominal"]["target"], atol=1e-6)
    assert (R @ p / np.linalg.norm(p))[2] > -1.0 + 1e-4  # not straight down: the fallback without the direction


@pytest.mark.parametrize("name", ["ur3", "ur10", "kinova", "panda", "xarm7"])
def test_the_ready_posture_points_the_tool_down_over_the_camera_target(name):
    cfg = config.load(shipped(name))
    arm = known_arm(cfg)
    p = np.array(cfg["tool"]["nominal_offset"])
    target = cfg["camera"]["nominal"]["target"]
    q = design.ready_configuration(arm, p, target)
    assert q is not None
    r, R, _, _ = arm.kinematics(q)
    tip = r + R @ p
    np.testing.assert_allclose(tip[:2], target, atol=1e-6)
    np.testing.assert_allclose(R @ p / np.linalg.norm(p), [0.0, 0.0, -1.0], atol=1e-5)
    geo = design.arm_geometry(arm)
    assert geo["shoulder_z"] - 1e-9 <= tip[2] <= geo["shoulder_z"] + 0.5 * geo["reach"] + 1e-9
    a = arm.angles_from_q(q)
    assert np.all(a >= arm.angle_lower - 1e-12) and np.all(a <= arm.angle_upper + 1e-12)


@pytest.mark.parametrize("name", SHIPPED)
def test_the_designed_plane_and_box_lie_above_the_base_clear_of_it_and_reachable(name):
    """issue #17: the UR10's design chose plane height 0.0116 m and a box centre at z = -0.66 m."""
    cfg = config.load(shipped(name))
    rep = preflight.check(cfg)
    assert not rep.infeasible, rep.text()
    ws = [f for f in rep.findings if f.check == "workspace"]
    if name != "ur5":  # ur5.toml gives its start by hand
        assert [f.level for f in ws] == ["ok"], rep.text()
    h = rep.cfg["robot"]["plane_height"]
    c = np.array(rep.cfg["cartesian"]["centre"])
    half = np.array(rep.cfg["cartesian"]["half_width"])
    geo = design.arm_geometry(known_arm(cfg))
    assert h > geo["mount_z"] and c[2] - half[2] > geo["mount_z"]
    assert np.linalg.norm(c[:2] - geo["base_xy"]) - np.linalg.norm(half[:2]) >= design.BASE_CLEARANCE_M


def test_workspace_findings_flag_a_plane_under_the_base_a_box_over_it_and_out_of_reach():
    arm = RobotModel.from_example_robot_data("ur10")
    mask = [1.0, 1.0, 1.0]
    assert design.workspace_findings(arm, 0.3, [0.7, 0.1, 0.4], [0.06] * 3, mask, 125, 125) == []
    low = design.workspace_findings(arm, -0.1, [0.7, 0.1, 0.03], [0.06] * 3, mask, 125, 125)
    assert len(low) == 2 and "robot.plane_height" in low[0][1] and "under the base" in low[1][1]
    over = design.workspace_findings(arm, 0.3, [0.05, 0.0, 0.4], [0.06] * 3, mask, 125, 125)
    assert len(over) == 1 and "first joint" in over[0][1]
    far = design.workspace_findings(arm, 0.3, [0.7, 0.1, 0.4], [0.06] * 3, mask, 100, 125)
    assert len(far) == 1 and "100 of the 125" in far[0][1]


def test_the_arm_design_never_reads_the_truth():
    cfg = config.load(shipped("kinova"))
    _, designed = design.resolve(cfg, known_arm(cfg), make_camera)
    other = copy.deepcopy(cfg)
    other["tool"].update(true_offset=[0.05, -0.03, 0.14], true_mass=0.3)
    other["camera"]["true"].update(target=[0.3, 0.3], height=0.6, tilt_deg=20.0, roll_deg=30.0)
    _, designed2 = design.resolve(other, known_arm(other), make_camera)
    assert designed2 == designed and "start.q_ref" in designed
    # the converse: the nominal camera's target moves the ready posture
    third = copy.deepcopy(cfg)
    third["camera"]["nominal"]["target"] = [0.40, -0.10]
    _, designed3 = design.resolve(third, known_arm(third), make_camera)
    assert designed3["start.q_ref"] != designed["start.q_ref"]


def test_warnings_name_the_table_their_hypotheses_come_from():
    cfg = config.load(shipped("ur10"))
    text = preflight.check(cfg).text()
    assert "hypotheses of the bounds" not in text  # every one names its table: here the default bounds
    assert "hypotheses of the [uncertainty] bounds (some or all of them the defaults" in text
    cfg2 = copy.deepcopy(cfg)
    cfg2["uncertainty"]["tool_length_m"] = [0.06, 0.09]
    text2 = preflight.check(_validate(cfg2)).text()
    assert "hypotheses of the [uncertainty] bounds" in text2 and "hypotheses of the bounds" not in text2
    cfg3 = copy.deepcopy(cfg)
    cfg3["uncertainty"] = {k: [] for k in cfg3["uncertainty"]}  # every bound known exactly
    text3 = preflight.check(_validate(cfg3)).text()
    assert "the nominal tool and camera alone" in text3 and "hypotheses of the bounds" not in text3


def test_the_urdf_path_designs_what_the_name_designs():
    a = preflight.check(config.load(shipped("xarm7")))
    b = preflight.check(_urdf_path_config("xarm7"))
    assert a.designed.keys() == b.designed.keys()
    for k in a.designed:
        assert b.designed[k] == pytest.approx(a.designed[k], abs=1e-9), k


def _box_and_start_configurations(cfg: dict):
    """The configurations K_s is designed over (design.resolve): the box's and the start's."""
    from rfc.regions import CartesianBox
    rep = preflight.check(cfg)
    c, arm = rep.cfg, known_arm(cfg)
    cc = c["cartesian"]
    mask = [float(b) for b in cc["constrain"]]
    box = CartesianBox(cc["centre"], cc["half_width"], mask, N=c["regions"]["N"], potential_kind=cc["potential"],
                       saturation=cc["saturation_m"])
    qc = design.flange_configuration(arm, box.centre, design.reference_q(arm, c["start"]), mask)
    qs = design.box_configurations(arm, box.centre, box.half, mask, qc) + [arm.q_from_angles(c["start"]["q"])]
    return arm, qs, c


def test_the_so100_K_s_is_the_diagonal_design_within_the_euler_bound_and_never_reads_the_truth():
    """so100.toml's K_s is design.diagonal_K_s of its box (4 digits): the wrist roll (lightest) keeps the scalar
    design's share, the heavy joints get their own, and dt λ_max(M̂⁻¹ K_s) stays far below 2."""
    cfg = config.load(shipped("so100"))
    arm, qs, c = _box_and_start_configurations(cfg)
    dt, scale = c["sim"]["dt"], c["dynamics"]["nominal_scale"]
    K = design.diagonal_K_s(arm, qs, scale, dt)
    np.testing.assert_allclose(cfg["gains"]["K_s"], K, rtol=2e-4)
    scalar = design.KS_FRACTION * design.euler_bound_K_s(arm, qs, scale, dt)
    assert K.min() == pytest.approx(scalar) and K[0] > 50.0 * scalar  # the pan: 64 times the scalar's damping
    margin = max(dt * np.abs(np.linalg.eigvals(np.linalg.solve(scale * arm.mass_matrix(q), np.diag(K)))).max()
                 for q in qs)
    assert 2.0 * design.KS_FRACTION <= margin < 0.6  # the scalar design's 0.5, raised only by the floor
    other = copy.deepcopy({k: v for k, v in cfg.items() if not k.startswith("_")})
    other["tool"].update(true_offset=[0.03, -0.02, 0.12], true_mass=0.05)
    other["camera"]["true"].update(target=[0.2, -0.05], height=0.45, tilt_deg=12.0)
    arm2, qs2, _ = _box_and_start_configurations(_validate(other))
    np.testing.assert_array_equal(design.diagonal_K_s(arm2, qs2, scale, dt), K)
