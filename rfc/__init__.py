"""rfc: adaptive regional feedback control of robot manipulators (Li & Cheah), on Pinocchio.

The public API, one concept per module:

* :class:`RobotModel` (any URDF, a named flange), :func:`attach_tool`
* :class:`PinholeCamera`, :class:`CameraSensor` (sampled, noisy, out-of-view aware)
* :class:`ImageRegions`, :class:`CartesianBox` (eq. 10–21), the trajectories of :mod:`rfc.trajectory`
  (:class:`CircleTrajectory` and the other kinds, any object or callable via :func:`compile_trajectory`)
* :class:`KinematicRegressors` (Y_k, Y_z, Ĵ, Ẑ), :class:`RegionalController` (eq. 22–31), :class:`Gains`
* :func:`build` (config → Setup), :func:`simulate`, :func:`run`, :func:`paper_config`
* the errors in :mod:`rfc.errors`
"""

__version__ = "0.1.0"

from .camera import CameraSensor, Measurement, PinholeCamera  # noqa: E402
from .controller import Gains, RegionalController  # noqa: E402
from .errors import (  # noqa: E402
    ConfigError,
    DepthEstimateError,
    DivergenceError,
    FrameNotFoundError,
    RfcError,
    SingularJacobianError,
    URDFError,
)
from .experiments import paper_config, run, simulate, with_changes  # noqa: E402
from .regions import CartesianBox, ImageRegions  # noqa: E402
from .regressors import KinematicRegressors  # noqa: E402
from .robot import RobotModel  # noqa: E402
from .setup import build  # noqa: E402
from .tool import attach_tool  # noqa: E402
from .trajectory import (  # noqa: E402
    CircleTrajectory,
    LemniscateTrajectory,
    LissajousTrajectory,
    SetpointTrajectory,
    TableTrajectory,
    WaypointTrajectory,
    compile_trajectory,
)

__all__ = [
    "RobotModel", "attach_tool", "PinholeCamera", "CameraSensor", "Measurement", "ImageRegions", "CartesianBox",
    "CircleTrajectory", "SetpointTrajectory", "LemniscateTrajectory", "LissajousTrajectory", "WaypointTrajectory",
    "TableTrajectory", "compile_trajectory", "KinematicRegressors", "RegionalController", "Gains", "build", "simulate", "run",
    "paper_config", "with_changes", "RfcError", "ConfigError", "URDFError", "FrameNotFoundError",
    "SingularJacobianError", "DepthEstimateError", "DivergenceError",
]
