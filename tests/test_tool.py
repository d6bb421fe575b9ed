"""Tests of rfc.tool: tool offsets and appending a tool to a URDF."""

import numpy as np
import pinocchio as pin
import pytest

from rfc.errors import FrameNotFoundError, URDFError
from rfc.robot import RobotModel
from rfc.tool import TOOL_RADIUS, attach_tool, tool_offset

TRUE_TOOL = np.array([0.10, 0.02, 0.0])  # m, in the flange frame (spec section 7)


def test_tool_offset():
    np.testing.assert_allclose(tool_offset(0.07), [0.07, 0.0, 0.0], atol=0)
    np.testing.assert_allclose(tool_offset(0.2, np.pi / 2), [0.0, 0.2, 0.0], atol=1e-16)
    length, angle = np.hypot(0.10, 0.02), np.arctan2(0.02, 0.10)
    np.testing.assert_allclose(tool_offset(length, angle), TRUE_TOOL, atol=1e-15)


@pytest.mark.parametrize("offset", [TRUE_TOOL, tool_offset(0.07), np.array([0.03, -0.05, 0.12])])
def test_tip_is_flange_plus_rotated_offset_scara(scara_urdf, offset):
    xml = attach_tool(scara_urdf, offset)
    assert isinstance(xml, str)
    plant = RobotModel.from_urdf(xml, "flange")
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = rng.uniform(plant.lower, plant.upper)
        r, R, *_ = plant.kinematics(q)
        np.testing.assert_allclose(plant.frame_position(q, "tool_tip"), r + R @ offset, atol=1e-12)
        # and the SCARA closed form: flange + rotation by q1 + q2 of the offset
        c, s = np.cos(q.sum()), np.sin(q.sum())
        x, y, z = offset
        tip = r + np.array([c * x - s * y, s * x + c * y, z])
        np.testing.assert_allclose(plant.frame_position(q, "tool_tip"), tip, atol=1e-12)


def test_tip_on_ur5_tool0_keeps_package_paths(ur5):
    offset = np.array([0.02, -0.03, 0.15])
    xml = attach_tool(ur5.urdf_xml, offset, parent="tool0")
    assert "package://example-robot-data/robots/ur_description" in xml  # not resolved
    plant = RobotModel.from_urdf(xml, "tool0", package_dirs=ur5.package_dirs)
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 6)
        r, R, *_ = plant.kinematics(q)
        np.testing.assert_allclose(r, ur5.kinematics(q)[0], atol=1e-12)  # arm unchanged
        np.testing.assert_allclose(plant.frame_position(q, "tool_tip"), r + R @ offset, atol=1e-12)
    # the meshes still resolve with the share folder as package_dirs
    geom = pin.buildGeomFromUrdfString(plant.model, xml, pin.GeometryType.VISUAL,
                                       package_dirs=plant.package_dirs)
    assert geom.ngeoms > 6


def test_true_and_nominal_from_one_description(scara_urdf):
    true = RobotModel.from_urdf(attach_tool(scara_urdf, TRUE_TOOL), "flange")
    nominal = RobotModel.from_urdf(attach_tool(scara_urdf, tool_offset(0.07)), "flange")
    q = np.array([0.4, 0.9])
    d = true.frame_position(q, "tool_tip") - nominal.frame_position(q, "tool_tip")
    assert np.linalg.norm(d) == pytest.approx(np.linalg.norm(TRUE_TOOL - [0.07, 0, 0]))


def test_massless_tool_keeps_dynamics(scara, scara_urdf):
    plant = RobotModel.from_urdf(attach_tool(scara_urdf, TRUE_TOOL), "flange")
    np.testing.assert_allclose(plant.dynamic_parameters(), scara.dynamic_parameters(), atol=1e-12)
    np.testing.assert_array_equal(plant.effort_limit, scara.effort_limit)
    np.testing.assert_array_equal(plant.velocity_limit, scara.velocity_limit)
    np.testing.assert_array_equal(plant.lower, scara.lower)
    np.testing.assert_array_equal(plant.upper, scara.upper)


def test_tool_mass_is_a_rod_at_half_the_offset(scara, scara_urdf):
    """Link 2's parameters gain the rod: m, m c and I_zz about joint 2 (parallel axis)."""
    m = 0.25
    plant = RobotModel.from_urdf(attach_tool(scara_urdf, TRUE_TOOL, mass=m), "flange")
    th0, th = scara.dynamic_parameters()[10:], plant.dynamic_parameters()[10:]
    c = np.array([0.37, 0.0, 0.0]) + TRUE_TOOL / 2  # rod centre in the joint-2 frame
    L = np.linalg.norm(TRUE_TOOL)
    assert th[0] == pytest.approx(th0[0] + m)
    np.testing.assert_allclose(th[1:4], th0[1:4] + m * c, atol=1e-12)
    # the rod lies in the x-y plane: about z it turns end over end
    izz_rod = m * (3 * TOOL_RADIUS**2 + L**2) / 12 + m * (c[0] ** 2 + c[1] ** 2)
    assert th[9] == pytest.approx(th0[9] + izz_rod, rel=1e-9)
    # link 1 unchanged
    np.testing.assert_allclose(plant.dynamic_parameters()[:10], scara.dynamic_parameters()[:10])


def test_missing_parent_lists_links(scara_urdf):
    with pytest.raises(FrameNotFoundError) as info:
        attach_tool(scara_urdf, TRUE_TOOL, parent="wrist")
    msg = str(info.value)
    assert "'wrist'" in msg
    for link in ("base_link", "link1", "link2", "flange"):
        assert link in msg
    assert info.value.available == ["world", "base_link", "link1", "link2", "flange"]


def test_name_clash(scara_urdf):
    with pytest.raises(URDFError, match="link2"):
        attach_tool(scara_urdf, TRUE_TOOL, name="link2")


def test_attach_twice_with_other_names(scara_urdf):
    xml = attach_tool(scara_urdf, TRUE_TOOL)
    with pytest.raises(URDFError, match="already exists"):
        attach_tool(xml, TRUE_TOOL)
    xml2 = attach_tool(xml, tool_offset(0.07), name="nominal_tool")
    robot = RobotModel.from_urdf(xml2, "flange")
    assert {"tool_tip", "nominal_tool_tip"} <= set(robot.frame_names())


def test_bad_inputs(tmp_path):
    with pytest.raises(URDFError, match="does not exist"):
        attach_tool(tmp_path / "none.urdf", TRUE_TOOL)
    with pytest.raises(URDFError, match="(?i)malformed"):
        attach_tool('<robot name="x"><link name="flange"></robot>', TRUE_TOOL)
    with pytest.raises(ValueError, match="3-vector"):
        attach_tool('<robot name="x"><link name="flange"/></robot>', [0.1, 0.0])
    with pytest.raises(ValueError, match="mass"):
        attach_tool('<robot name="x"><link name="flange"/></robot>', TRUE_TOOL, mass=-1.0)


def test_visual_is_a_cylinder_from_flange_to_tip(scara_urdf):
    import xml.etree.ElementTree as ET

    root = ET.fromstring(attach_tool(scara_urdf, TRUE_TOOL))
    tool = next(link for link in root.iter("link") if link.get("name") == "tool")
    cyl = tool.find("visual/geometry/cylinder")
    assert float(cyl.get("length")) == pytest.approx(np.linalg.norm(TRUE_TOOL))
    origin = tool.find("visual/origin")
    np.testing.assert_allclose(np.array(origin.get("xyz").split(), float), TRUE_TOOL / 2)
    R = pin.rpy.rpyToMatrix(np.array(origin.get("rpy").split(), float))
    np.testing.assert_allclose(R[:, 2], TRUE_TOOL / np.linalg.norm(TRUE_TOOL), atol=1e-12)
    assert tool.find("visual/material/color") is not None
    assert tool.find("inertial") is None  # massless by default


def test_panda_plant_with_tool_keeps_fingers_locked():
    """A tool on the Panda: reload with the known model's locked joints -> still 7 DoF."""
    known = RobotModel.from_example_robot_data("panda")
    xml = attach_tool(known.urdf_xml, tool_offset(0.1), parent=known.flange)
    plant = RobotModel.from_urdf(xml, "tool_tip", package_dirs=known.package_dirs,
                                 lock_joints=known.locked_joints)
    assert plant.nv == known.nv == 7
    q = known.random_state(np.random.default_rng(3))[0]
    r, R, *_ = known.kinematics(q)
    np.testing.assert_allclose(plant.kinematics(q)[0], r + R @ tool_offset(0.1), atol=1e-12)
    with pytest.raises(FrameNotFoundError, match="panda_joint1"):
        RobotModel.from_urdf(xml, "tool_tip", lock_joints=["no_such_joint"])
