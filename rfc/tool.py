"""The tool: a rigid offset p from the flange frame F to the tool tip (spec section 2).

The tip is at r_t = r + R_F p (eq. 3). The controller does not know p; the plant
does. One URDF description of the arm serves both: :func:`attach_tool` appends the
true tool (e.g. p = (0.10, 0.02, 0) m) for the plant, or the nominal guess
(``tool_offset(0.07)``, the paper's l̂₀(0) = 0.07 m) for a display of what the
controller believes.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np
import yourdfpy
from lxml import etree

from .errors import FrameNotFoundError, URDFError

__all__ = ["tool_offset", "attach_tool", "TOOL_RADIUS", "TOOL_RGBA"]

TOOL_RADIUS = 0.006  # m, radius of the tool's visual cylinder (and of its inertia model)
TOOL_RGBA = (0.95, 0.45, 0.05, 1.0)  # orange, distinct from the arm's colours


def tool_offset(length: float, angle: float = 0.0) -> np.ndarray:
    """Tip offset p in the flange frame F, shape (3,), in m.

    p = length · (cos angle, sin angle, 0): a tool of ``length`` m lying in the
    flange's x–y plane, turned by the grasp ``angle`` (rad) about the flange z axis.
    Example: ``tool_offset(0.07)`` is the paper's nominal l̂₀(0) = 0.07 m.
    """
    return float(length) * np.array([np.cos(angle), np.sin(angle), 0.0])


def _load_urdf(urdf: str | os.PathLike) -> yourdfpy.URDF:
    """yourdfpy.URDF of a path or XML string, ``package://`` paths left unchanged."""
    if isinstance(urdf, str) and "<robot" in urdf:
        data, where = urdf.encode("utf-8"), "given as an XML string"
    elif isinstance(urdf, (str, os.PathLike)):
        path = Path(urdf).expanduser()
        if not path.is_file():
            raise URDFError(
                f"URDF file '{path}' does not exist (and the argument is not URDF XML: "
                "no '<robot' tag); check the path"
            )
        data, where = path.read_bytes(), f"file '{path}'"
    else:
        raise URDFError(
            f"a URDF must be a file path or a string of URDF XML, got {type(urdf).__name__}"
        )
    # yourdfpy silently falls back to a recovering parser on broken XML: parse
    # strictly first so that a malformed file is reported, not half-read.
    try:
        root = etree.fromstring(data)
    except etree.XMLSyntaxError as exc:
        raise URDFError(f"malformed URDF XML ({where}): {exc}") from exc
    if root.tag != "robot":
        raise URDFError(f"not a URDF ({where}): the root element is <{root.tag}>, not <robot>")
    try:
        return yourdfpy.URDF.load(
            io.BytesIO(data),
            build_scene_graph=False,
            load_meshes=False,
            filename_handler=yourdfpy.filename_handler_null,
        )
    except Exception as exc:  # yourdfpy raises various types on bad content
        raise URDFError(f"yourdfpy cannot read the URDF ({where}): {exc}") from exc


def _frame_along(d: np.ndarray) -> np.ndarray:
    """A rotation matrix whose z column is the unit vector d."""
    z = d / np.linalg.norm(d)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def attach_tool(
    urdf: str | os.PathLike,
    offset: np.ndarray,
    *,
    parent: str = "flange",
    name: str = "tool",
    mass: float = 0.0,
) -> str:
    """Append a rigid tool to a URDF; return the new URDF XML as a ``str``.

    Adds, through fixed joints,

    - link ``name`` (joint ``{name}_joint``, at the ``parent`` link's origin): visual
      a thin cylinder (radius :data:`TOOL_RADIUS`) from the flange to the tip, in
      :data:`TOOL_RGBA`; if ``mass`` > 0 an inertial of that solid rod, centre at
      ``offset / 2``;
    - link ``{name}_tip`` (joint ``{name}_tip_joint``) at ``offset``: the tip frame.

    Parameters
    ----------
    urdf : str or path-like
        A URDF file path or the URDF XML (a string containing ``<robot``).
    offset : array (3,)
        Tip position p in the ``parent`` frame, m (see :func:`tool_offset`).
    parent : str
        Link the tool is rigidly attached to (the flange).
    name : str
        Name of the tool link; the tip link is ``{name}_tip``.
    mass : float
        Tool mass in kg (0: massless, no inertial element).

    Raises
    ------
    FrameNotFoundError
        ``parent`` is not a link of the URDF (the message lists the links);
        yourdfpy's ``validate()`` does not catch this.
    URDFError
        The URDF cannot be read, or ``name``/``{name}_tip`` already exist.
    ValueError
        ``offset`` is not a finite 3-vector or ``mass`` is negative.

    ``package://`` mesh paths are kept as they are. The yourdfpy writer drops
    ``<mimic>``, ``<transmission>`` and ``<gazebo>`` elements of the input.
    """
    p = np.asarray(offset, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"tool offset must be a finite 3-vector in m, got {offset!r}")
    if not (np.isfinite(mass) and mass >= 0.0):
        raise ValueError(f"tool mass must be >= 0 kg, got {mass!r}")

    model = _load_urdf(urdf)
    robot = model.robot
    links = [link.name for link in robot.links]
    if parent not in links:
        raise FrameNotFoundError(parent, links, what="parent link")
    tip = f"{name}_tip"
    joints = [j.name for j in robot.joints]
    for new, existing in ((name, links), (tip, links), (f"{name}_joint", joints),
                          (f"{tip}_joint", joints)):
        if new in existing:
            raise URDFError(
                f"cannot attach the tool: '{new}' already exists in the URDF; "
                "pass another name= to attach_tool"
            )

    length = float(np.linalg.norm(p))
    visuals = []
    inertial = None
    if length > 1e-9:
        T = np.eye(4)
        T[:3, :3] = _frame_along(p)
        T[:3, 3] = 0.5 * p
        visuals.append(
            yourdfpy.Visual(
                name=f"{name}_rod",
                origin=T,
                geometry=yourdfpy.Geometry(
                    cylinder=yourdfpy.Cylinder(radius=TOOL_RADIUS, length=length)
                ),
                material=yourdfpy.Material(
                    name=f"{name}_colour", color=yourdfpy.Color(rgba=np.array(TOOL_RGBA))
                ),
            )
        )
    if mass > 0.0:
        # Solid rod of radius r and length L along its axis a (unit): about its centre,
        # I = m r²/2 along a and m (3 r² + L²)/12 across it (thin-rod limit m L²/12).
        r = TOOL_RADIUS
        R = _frame_along(p) if length > 1e-9 else np.eye(3)
        I_local = np.diag([mass * (3 * r * r + length**2) / 12.0] * 2 + [mass * r * r / 2.0])
        T = np.eye(4)
        T[:3, 3] = 0.5 * p
        inertial = yourdfpy.Inertial(origin=T, mass=float(mass), inertia=R @ I_local @ R.T)

    robot.links.append(yourdfpy.Link(name=name, inertial=inertial, visuals=visuals))
    robot.links.append(yourdfpy.Link(name=tip))
    T_tip = np.eye(4)
    T_tip[:3, 3] = p
    robot.joints.append(
        yourdfpy.Joint(name=f"{name}_joint", type="fixed", parent=parent, child=name,
                       origin=np.eye(4))
    )
    robot.joints.append(
        yourdfpy.Joint(name=f"{tip}_joint", type="fixed", parent=name, child=tip, origin=T_tip)
    )
    # link_map/joint_map of a yourdfpy.URDF are not refreshed after appending: rebuild.
    model = yourdfpy.URDF(
        robot=robot,
        build_scene_graph=False,
        load_meshes=False,
        filename_handler=yourdfpy.filename_handler_null,
    )
    if tip not in model.link_map:  # pragma: no cover - guards the quirk above
        raise URDFError("internal error: the rebuilt URDF lost the tool tip link")
    # write_xml_string() returns bytes with an encoding declaration (which lxml then
    # refuses in a str); return plain text instead.
    return etree.tostring(model.write_xml(), encoding="unicode", pretty_print=True)
