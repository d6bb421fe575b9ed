"""Shared fixtures: the project's SCARA and a 6-DoF arm from example-robot-data."""

from pathlib import Path

import pytest

from rfc.robot import RobotModel

SCARA_URDF = Path(__file__).resolve().parents[1] / "urdf" / "scara_tool.urdf"


@pytest.fixture(scope="session")
def scara_urdf() -> Path:
    """Path of urdf/scara_tool.urdf (the SCARA without tool)."""
    return SCARA_URDF


@pytest.fixture(scope="session")
def scara() -> RobotModel:
    """The Sony SCARA's first two links (urdf/scara_tool.urdf), flange frame 'flange'."""
    return RobotModel.from_urdf(SCARA_URDF, "flange")


@pytest.fixture(scope="session")
def ur5() -> RobotModel:
    """UR5 from example-robot-data, flange frame 'tool0'."""
    return RobotModel.from_example_robot_data("ur5")
