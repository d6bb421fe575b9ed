"""Tests of rfc.robot: loading, flange kinematics, dynamics, Slotine–Li regressor.

Every quantity is compared with an independent computation: Pinocchio's own
crba / computeCoriolisMatrix / computeGeneralizedGravity / rnea on a *fresh* Data,
finite differences, or closed-form two-link formulas with numbers read from the URDF.
"""

import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from rfc.errors import ConfigError, FrameNotFoundError, URDFError
from rfc.robot import EXAMPLE_ROBOTS, RobotModel

ARMS = ["scara", "ur5"]

BAD_PARENT_URDF = """<robot name="broken">
  <link name="base"/>
  <link name="arm"/>
  <joint name="j1" type="revolute">
    <parent link="no_such_link"/>
    <child link="arm"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
</robot>
"""


@pytest.fixture(params=ARMS)
def arm(request) -> RobotModel:
    return request.getfixturevalue(request.param)


def states(robot: RobotModel, n: int, seed: int):
    rng = np.random.default_rng(seed)
    return [robot.random_state(rng) for _ in range(n)]


def reference_terms(robot: RobotModel, q, v, v_r, a_r):
    """M a_r + C(q, v) v_r + g straight from Pinocchio, on a fresh Data."""
    m = robot.model
    d = m.createData()
    M = pin.crba(m, d, q)
    M = np.triu(M) + np.triu(M, 1).T
    C = pin.computeCoriolisMatrix(m, d, q, v)
    g = pin.computeGeneralizedGravity(m, d, q)
    return M @ a_r + C @ v_r + g


# ---------------------------------------------------------------- regressor (eq. 9)
def test_regressor_equals_M_C_g(arm):
    theta = arm.dynamic_parameters()
    for q, v, v_r, a_r in states(arm, 20, seed=1):
        Y = arm.regressor(q, v, v_r, a_r)
        assert Y.shape == (arm.nv, 10 * arm.nv)
        tau = reference_terms(arm, q, v, v_r, a_r)
        np.testing.assert_allclose(Y @ theta, tau, rtol=1e-10, atol=1e-10)


def test_regressor_equals_spec_formula(arm):
    """The two-call evaluation equals the literal three-call formula of spec section 3."""
    R = pin.computeJointTorqueRegressor
    m = arm.model
    d = m.createData()
    z = np.zeros(arm.nv)
    for q, v, v_r, a_r in states(arm, 10, seed=2):
        literal = R(m, d, q, z, a_r) + 0.25 * (R(m, d, q, v + v_r, z) - R(m, d, q, v - v_r, z))
        np.testing.assert_allclose(arm.regressor(q, v, v_r, a_r), literal, atol=1e-11)


def test_regressor_with_v_r_equal_v_is_rnea(arm):
    """With q̇_r = q̇ and q̈_r = q̈, Y_d θ is the inverse dynamics τ = RNEA(q, q̇, q̈)."""
    theta = arm.dynamic_parameters()
    d = arm.model.createData()
    for q, v, _, a in states(arm, 10, seed=3):
        np.testing.assert_allclose(
            arm.regressor(q, v, v, a) @ theta, pin.rnea(arm.model, d, q, v, a), atol=1e-10
        )


def test_regressor_is_linear_in_v_r_and_a_r(scara):
    """Y_d(q, v, ·, ·) θ is affine in (v_r, a_r), and Y_d(q, v, v_r, 0) θ = C(q, v) v_r + g."""
    theta = scara.dynamic_parameters()
    (q, v, v1, a1), (_, _, v2, a2) = states(scara, 2, seed=4)
    y = lambda vr, ar: scara.regressor(q, v, vr, ar) @ theta  # noqa: E731
    g = scara.gravity(q)
    np.testing.assert_allclose(y(v1 + v2, a1 + a2) - g, (y(v1, a1) - g) + (y(v2, a2) - g),
                               atol=1e-10)
    C = pin.computeCoriolisMatrix(scara.model, scara.model.createData(), q, v)
    np.testing.assert_allclose(y(v1, 0 * a1), C @ v1 + g, atol=1e-10)


def test_ur5_gravity_is_exercised(ur5):
    """The UR5 cases above test the gravity columns (the SCARA's g is zero)."""
    q, *_ = states(ur5, 1, seed=5)[0]
    assert np.linalg.norm(ur5.gravity(q)) > 1.0


def test_regressor_result_is_fresh(scara):
    (q1, v1, r1, a1), (q2, v2, r2, a2) = states(scara, 2, seed=6)
    Y1 = scara.regressor(q1, v1, r1, a1)
    keep = Y1.copy()
    scara.regressor(q2, v2, r2, a2)
    np.testing.assert_array_equal(Y1, keep)


# ---------------------------------------------------------------- dynamics wrappers (eq. 8)
def test_dynamics_wrappers(arm):
    m = arm.model
    d = m.createData()
    for q, v, *_ in states(arm, 5, seed=7):
        M = arm.mass_matrix(q)
        np.testing.assert_allclose(M, M.T, atol=0)
        assert np.all(np.linalg.eigvalsh(M) > 0)
        # M v is the RNEA of (q, 0, v) minus gravity: independent of crba.
        np.testing.assert_allclose(
            M @ v, pin.rnea(m, d, q, 0 * v, v) - pin.rnea(m, d, q, 0 * v, 0 * v), atol=1e-10
        )
        np.testing.assert_allclose(
            arm.coriolis_matrix(q, v) @ v,
            pin.rnea(m, d, q, v, 0 * v) - pin.rnea(m, d, q, 0 * v, 0 * v),
            atol=1e-10,
        )
        np.testing.assert_allclose(arm.gravity(q), pin.rnea(m, d, q, 0 * v, 0 * v), atol=1e-10)


def test_Mdot_minus_2C_is_skew(arm):
    """Ṁ − 2C skew-symmetric (Christoffel C, eq. 8); Ṁ by central differences along q̇."""
    h = 1e-6
    for q, v, *_ in states(arm, 5, seed=8):
        Mdot = (arm.mass_matrix(q + h * v) - arm.mass_matrix(q - h * v)) / (2 * h)
        N = Mdot - 2 * arm.coriolis_matrix(q, v)
        scale = np.abs(Mdot).max()
        assert scale > 1e-3  # the test is not vacuous
        np.testing.assert_allclose(N + N.T, 0, atol=1e-6 * scale)
        # and Ṁ = C + Cᵀ, which a non-Christoffel C (e.g. 2C) would fail
        C = arm.coriolis_matrix(q, v)
        np.testing.assert_allclose(Mdot, C + C.T, atol=1e-6 * scale)


def test_dynamic_parameters_match_urdf(scara, scara_urdf):
    root = ET.parse(scara_urdf).getroot()
    masses = {
        link.get("name"): float(link.find("inertial/mass").get("value"))
        for link in root.iter("link")
        if link.find("inertial") is not None
    }
    theta = scara.dynamic_parameters()
    assert theta.shape == (20,)
    assert theta[0] == pytest.approx(masses["link1"]) == pytest.approx(4.0)
    assert theta[10] == pytest.approx(masses["link2"]) == pytest.approx(2.0)
    # first moments m c with the centres at mid-link: 4·0.175, 2·0.185
    np.testing.assert_allclose(theta[1:4], [4 * 0.175, 0, 0], atol=1e-12)
    np.testing.assert_allclose(theta[11:14], [2 * 0.185, 0, 0], atol=1e-12)


# ---------------------------------------------------------------- base parameters
def test_scara_has_four_base_parameters(scara):
    """A planar 2R arm with vertical axes (no gravity torque) has 4 base parameters.

    Of the 20 inertial parameters only these combinations reach the torques:
    ZZ1R = Izz1 + m2 l1² (link 1 only rotates about its axis; m2 acts through l1),
    m2 c2x and m2 c2y (the Coriolis/centrifugal coupling l1 m2 (c2x sin q2 + c2y cos q2)),
    and ZZ2 (Izz of link 2 about its joint). Link 1's first moments and all other
    inertia components would only act through gravity or out-of-plane motion.
    """
    red = scara.base_dynamics()
    assert red.n_base == 4
    assert list(red.independent) == [9, 11, 12, 19]  # Izz1, m2 c2x, m2 c2y, Izz2
    # The numbers, from the URDF's values (inertias about the centre + parallel axis):
    l1 = 0.35
    zz1 = 0.0429667 + 4.0 * 0.175**2 + 2.0 * l1**2
    zz2 = 0.0234167 + 2.0 * 0.185**2
    np.testing.assert_allclose(scara.base_parameters(), [zz1, 2 * 0.185, 0.0, zz2], atol=1e-9)


def test_base_form_reproduces_torques(arm):
    """Y_B θ_base = M a_r + C v_r + g at states not used for the reduction."""
    red = arm.base_dynamics(samples=100, seed=0)
    theta_b = arm.base_parameters()
    assert red.n_base < red.n_full
    for q, v, v_r, a_r in states(arm, 10, seed=99):
        Y_B = red.reduce_regressor(arm.regressor(q, v, v_r, a_r))
        assert Y_B.shape == (arm.nv, red.n_base)
        np.testing.assert_allclose(
            Y_B @ theta_b, reference_terms(arm, q, v, v_r, a_r), rtol=1e-8, atol=1e-8
        )


def test_base_dynamics_too_few_samples(ur5):
    with pytest.raises(ConfigError, match="samples"):
        ur5.base_dynamics(samples=2)


# ---------------------------------------------------------------- kinematics
def test_jacobians_match_finite_differences(arm):
    """J_r = ∂r/∂q and J_ω = ∂/∂q log3(R(q) R(q₀)ᵀ): LOCAL_WORLD_ALIGNED, world axes."""
    h = 1e-6
    for q, *_ in states(arm, 5, seed=10):
        r, R, J_r, J_w = arm.kinematics(q)
        assert J_r.shape == J_w.shape == (3, arm.nv)
        for i in range(arm.nv):
            e = np.zeros(arm.nv)
            e[i] = h
            rp, Rp, *_ = arm.kinematics(q + e)
            rm, Rm, *_ = arm.kinematics(q - e)
            np.testing.assert_allclose(J_r[:, i], (rp - rm) / (2 * h), atol=1e-8)
            np.testing.assert_allclose(J_w[:, i], pin.log3(Rp @ Rm.T) / (2 * h), atol=1e-8)


def test_kinematics_matches_fresh_forward_kinematics(arm):
    """No stale state: r, R_F equal framesForwardKinematics on a fresh Data, calls in turn."""
    d = arm.model.createData()
    for q, *_ in states(arm, 5, seed=11):
        arm.regressor(q, q, q, q)  # scramble the shared workspace in between
        r, R, J_r, J_w = arm.kinematics(q)
        pin.framesForwardKinematics(arm.model, d, q)
        np.testing.assert_allclose(r, d.oMf[arm.flange_id].translation, atol=1e-14)
        np.testing.assert_allclose(R, d.oMf[arm.flange_id].rotation, atol=1e-14)
        np.testing.assert_allclose(arm.frame_position(q, arm.flange), r, atol=1e-14)


def test_kinematics_results_are_not_overwritten(arm):
    (q1, *_), (q2, *_) = states(arm, 2, seed=12)
    out1 = arm.kinematics(q1)
    keep = [x.copy() for x in out1]
    arm.kinematics(q2)
    for a, b in zip(out1, keep):
        np.testing.assert_array_equal(a, b)


def _urdf_joint(root, name):
    return next(j for j in root.iter("joint") if j.get("name") == name)


def test_scara_forward_kinematics_is_two_link_formula(scara, scara_urdf):
    root = ET.parse(scara_urdf).getroot()

    def xyz(joint):
        return np.array(_urdf_joint(root, joint).find("origin").get("xyz").split(), float)

    height = xyz("joint1")[2]
    l1 = xyz("joint2")[0]
    l2 = xyz("flange_joint")[0]
    assert (l1, l2, height) == (0.35, 0.37, 0.40)  # the paper's lengths; the plane of motion
    rng = np.random.default_rng(13)
    for _ in range(20):
        q = rng.uniform(scara.lower, scara.upper)
        r, R, J_r, J_w = scara.kinematics(q)
        c1, s1 = np.cos(q[0]), np.sin(q[0])
        c12, s12 = np.cos(q.sum()), np.sin(q.sum())
        np.testing.assert_allclose(r, [l1 * c1 + l2 * c12, l1 * s1 + l2 * s12, height], atol=1e-12)
        np.testing.assert_allclose(R, [[c12, -s12, 0], [s12, c12, 0], [0, 0, 1]], atol=1e-12)
        np.testing.assert_allclose(
            J_r, [[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12], [0, 0]],
            atol=1e-12,
        )
        np.testing.assert_allclose(J_w, [[0, 0], [0, 0], [1, 1]], atol=1e-12)


def test_scara_limits_read_from_urdf(scara, scara_urdf):
    root = ET.parse(scara_urdf).getroot()
    lim = [_urdf_joint(root, j).find("limit").attrib for j in ("joint1", "joint2")]
    np.testing.assert_array_equal(scara.lower, [float(x["lower"]) for x in lim])
    np.testing.assert_array_equal(scara.upper, [float(x["upper"]) for x in lim])
    np.testing.assert_array_equal(scara.effort_limit, [float(x["effort"]) for x in lim])
    np.testing.assert_array_equal(scara.velocity_limit, [float(x["velocity"]) for x in lim])
    np.testing.assert_array_equal(scara.upper, [2.6, 2.5])
    np.testing.assert_array_equal(scara.effort_limit, [50.0, 30.0])
    np.testing.assert_array_equal(scara.velocity_limit, [3.0, 4.0])
    assert scara.nq == scara.nv == 2
    assert scara.joint_names == ["joint1", "joint2"]


def test_scara_gravity_free(scara):
    for q, *_ in states(scara, 5, seed=14):
        np.testing.assert_allclose(scara.gravity(q), 0.0, atol=1e-12)


def test_random_state_within_limits(arm):
    for q, v, v_r, _ in states(arm, 50, seed=15):
        assert np.all(q >= arm.lower) and np.all(q <= arm.upper)
        assert np.all(np.abs(v) <= arm.velocity_limit)
        assert np.all(np.abs(v_r) <= arm.velocity_limit)


# ---------------------------------------------------------------- loading and errors
def test_load_from_string_keeps_xml(scara_urdf):
    xml = scara_urdf.read_text()
    robot = RobotModel.from_urdf(xml, "flange")
    assert robot.urdf_xml == xml
    assert "xml string" in robot.source
    q = np.array([0.3, -0.4])
    ref = RobotModel.from_urdf(scara_urdf, "flange")
    assert ref.urdf_xml == xml and ref.source == str(scara_urdf)
    np.testing.assert_allclose(robot.kinematics(q)[0], ref.kinematics(q)[0], atol=0)


@pytest.mark.parametrize("as_file", [False, True])
def test_malformed_urdf_carries_urdfdom_reason(tmp_path, as_file):
    arg = BAD_PARENT_URDF
    if as_file:
        arg = tmp_path / "broken.urdf"
        arg.write_text(BAD_PARENT_URDF)
    with pytest.raises(URDFError) as info:
        RobotModel.from_urdf(arg, "arm")
    msg = str(info.value)
    # urdfdom's own words, only ever printed on fd 2
    assert "parent link [no_such_link] of joint [j1] not found" in msg
    if as_file:
        assert str(arg) in msg


def test_fd2_is_restored_after_a_failed_load(capfd):
    with pytest.raises(URDFError):
        RobotModel.from_urdf(BAD_PARENT_URDF, "arm")
    import os

    os.write(2, b"after-load\n")
    err = capfd.readouterr().err
    assert "after-load" in err
    assert "no_such_link" not in err  # urdfdom's text went into the exception, not stderr


def test_broken_xml_syntax():
    with pytest.raises(URDFError, match="(?i)xml"):
        RobotModel.from_urdf('<robot name="x"><link name="a"></robot>', "a")


def test_missing_file_names_the_path(tmp_path):
    missing = tmp_path / "nowhere" / "robot.urdf"
    with pytest.raises(URDFError, match=str(missing)):
        RobotModel.from_urdf(missing, "flange")


def test_wrong_flange_lists_frames(scara_urdf):
    with pytest.raises(FrameNotFoundError) as info:
        RobotModel.from_urdf(scara_urdf, "flang")
    msg = str(info.value)
    assert "'flang'" in msg
    for name in ("link1", "link2", "flange", "joint2"):
        assert name in msg
    assert "flange" in info.value.available


def test_frame_position_wrong_name(scara):
    with pytest.raises(FrameNotFoundError, match="link2"):
        scara.frame_position(np.zeros(2), "link3")


def test_frame_position_of_link2_is_elbow(scara):
    q = np.array([0.7, -1.1])
    np.testing.assert_allclose(
        scara.frame_position(q, "link2"), [0.35 * np.cos(0.7), 0.35 * np.sin(0.7), 0.4], atol=1e-12
    )


def test_unknown_example_robot_lists_supported():
    with pytest.raises(ConfigError) as info:
        RobotModel.from_example_robot_data("kuka_kr6")
    for name in EXAMPLE_ROBOTS:
        assert name in str(info.value)


def test_ur5_from_example_robot_data(ur5):
    assert (ur5.nq, ur5.nv, ur5.flange) == (6, 6, "tool0")
    assert ur5.model.frames[ur5.flange_id].name == "tool0"
    assert "package://" in ur5.urdf_xml
    assert ur5.package_dirs and ur5.package_dirs[0].endswith("share")
    np.testing.assert_array_equal(ur5.effort_limit, [150, 150, 150, 28, 28, 28])


def test_panda_fingers_locked():
    panda = RobotModel.from_example_robot_data("panda")
    assert panda.nq == panda.nv == 7
    assert panda.flange == "panda_hand"
    assert not any("finger" in j for j in panda.joint_names)
    q, v, v_r, a_r = panda.random_state(np.random.default_rng(16))
    np.testing.assert_allclose(
        panda.regressor(q, v, v_r, a_r) @ panda.dynamic_parameters(),
        reference_terms(panda, q, v, v_r, a_r),
        atol=1e-9,
    )


def test_example_robot_wrong_flange():
    with pytest.raises(FrameNotFoundError, match="tool0"):
        RobotModel.from_example_robot_data("ur5", flange="tool9")


@pytest.mark.parametrize("how", ["copy", "deepcopy", "pickle"])
def test_copies_get_their_own_workspace(scara, how):
    """A copied RobotModel must not keep a frozen flange placement of the original."""
    import copy
    import pickle

    dup = {"copy": copy.copy, "deepcopy": copy.deepcopy,
           "pickle": lambda x: pickle.loads(pickle.dumps(x))}[how](scara)
    assert dup.data is not scara.data
    for q in (np.array([0.5, 0.5]), np.array([-1.0, 2.0])):
        for a, b in zip(dup.kinematics(q), scara.kinematics(q)):
            np.testing.assert_allclose(a, b, atol=1e-15)
        np.testing.assert_allclose(dup.regressor(q, q, q, q), scara.regressor(q, q, q, q))
