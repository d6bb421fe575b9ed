"""The robot: any URDF on Pinocchio, its flange frame, kinematics and dynamics.

This is the *known portion* of spec section 2: the arm from its base up to a named
flange frame F. It gives

- the flange kinematics r = p_F(q), R_F(q), J_r(q), J_ω(q) (frame Jacobian in
  ``LOCAL_WORLD_ALIGNED``), used by eq. (3) ``ṙ_t = (J_r + J_t) q̇`` and the
  Cartesian feedback;
- the rigid-body dynamics M(q) q̈ + C(q, q̇) q̇ + g(q) = τ with the Christoffel C
  (so Ṁ − 2C is skew-symmetric), eq. (8);
- the Slotine–Li regressor Y_d(q, q̇, q̇_r, q̈_r) with
  Y_d θ_d = M q̈_r + C(q, q̇) q̇_r + g, eq. (9), and its base-parameter reduction
  (spec section 3).

A :class:`RobotModel` holds an immutable Pinocchio ``model`` and one ``data``
workspace that every method reuses (Pinocchio's model/data separation). It is not
thread-safe: give each thread its own :class:`RobotModel`.

Units are SI throughout: q in rad (m for prismatic joints), q̇ in rad/s, q̈ in
rad/s², τ in N·m (N), positions in m, masses in kg, inertias in kg·m².
"""

from __future__ import annotations

import ctypes
import importlib.metadata
import os
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
import pinocchio as pin

from .base_params import BaseReduction
from .errors import ConfigError, FrameNotFoundError, URDFError

__all__ = ["RobotModel", "EXAMPLE_ROBOTS", "example_robot_data_dir", "resolve_package_dirs",
           "urdf_without_meshes"]

# The fixed-base single arms of example-robot-data that from_example_robot_data() loads by name
# (docs/robots.md lists them, and the package's robots left out, with why):
# name -> (URDF path under .../example-robot-data/robots, default flange, joints to lock: the gripper's)
EXAMPLE_ROBOTS: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "ur3": ("ur_description/urdf/ur3_robot.urdf", "tool0", ()),
    "ur5": ("ur_description/urdf/ur5_robot.urdf", "tool0", ()),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", "tool0", ()),
    "panda": (
        "panda_description/urdf/panda.urdf",
        "panda_hand",
        ("panda_finger_joint1", "panda_finger_joint2"),
    ),
    # Kinova Jaco² j2s6s200: joints 1, 4 and 6 are continuous (nq = 2 each: cos, sin); its fingers are fixed
    "kinova": ("kinova_description/robots/kinova.urdf", "j2s6s200_end_effector", ()),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", "link_eef", ()),
    "z1": ("z1_description/urdf/z1.urdf", "gripperStator", ("jointGripper",)),
    "so100": ("so_arm_description/urdf/so100.urdf", "gripper", ("gripper",)),
    "so101": ("so_arm_description/urdf/so101.urdf", "gripper_frame_link", ("gripper",)),
}

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_INV_2SQRT2 = 0.5 / np.sqrt(2.0)


def example_robot_data_dir() -> Path:
    """The ``robots`` folder of the installed example-robot-data (version ≥ 6: data only).

    Its parent's parent (``.../share``) is what Pinocchio needs as ``package_dirs``
    so that ``package://example-robot-data/robots/...`` mesh paths resolve.
    """
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as exc:
        raise URDFError(
            "example-robot-data is not installed; install it with "
            "'pip install example-robot-data'"
        ) from exc
    robots = Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))
    if not robots.is_dir():
        raise URDFError(
            f"example-robot-data is installed but its robots folder {robots} does not "
            "exist; reinstall example-robot-data (version >= 6 ships its data there)"
        )
    return robots


def _fflush_c_stdio() -> None:
    """Flush C stdio buffers (urdfdom writes through ``stderr`` of the C library)."""
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # pragma: no cover - non-POSIX platform
        pass


@contextmanager
def _capture_fd2() -> Iterator[list[str]]:
    """Redirect the C-level file descriptor 2 into a temporary file.

    urdfdom reports why a URDF is invalid only on fd 2 (Pinocchio then raises a bare
    ``ValueError``). The yielded list receives the captured text when the block ends.
    fd 2 is process-wide: other threads' stderr output during the block is captured too.
    """
    sys.stderr.flush()
    saved = os.dup(2)
    captured: list[str] = []
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield captured
        finally:
            _fflush_c_stdio()
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            captured.append(tmp.read().decode("utf-8", errors="replace"))


def _is_xml(urdf: object) -> bool:
    return isinstance(urdf, str) and ("<robot" in urdf or urdf.lstrip().startswith("<"))


#: A link of at most this mass (kg) may have a zero inertia: a placeholder, not a body (URDF check).
NEGLIGIBLE_MASS_KG = 1e-6

#: The joint types of the URDF specification (urdfdom knows no others).
JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed", "floating", "planar")


def _floats(el, attr: str, n: int, what: str, default: str | None = None) -> list[float]:
    text = el.get(attr, default)
    if text is None:
        raise URDFError(f"{what} has no '{attr}' attribute")
    try:
        vals = [float(x) for x in text.split()]
    except ValueError:
        raise URDFError(f"{what}: {attr}=\"{text}\" is not {n} number{'s' if n > 1 else ''}") from None
    if len(vals) != n or not all(np.isfinite(vals)):
        raise URDFError(f"{what}: {attr}=\"{text}\" is not {n} finite number{'s' if n > 1 else ''}")
    return vals


def _check_inertial(link_name: str, inertial) -> None:
    what = f"link '{link_name}': <inertial>"
    mass_el = inertial.find("mass")
    if mass_el is None:
        raise URDFError(f"{what} has no <mass> element")
    (m,) = _floats(mass_el, "value", 1, f"{what} <mass>")
    if m < 0:
        raise URDFError(f"{what} <mass value=\"{mass_el.get('value')}\"> is negative; a mass is >= 0 kg")
    I_el = inertial.find("inertia")
    if I_el is None:
        if m > 0:
            raise URDFError(f"{what} has a mass but no <inertia> element")
        return
    g = {k: _floats(I_el, k, 1, f"{what} <inertia>")[0] for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
    Imat = np.array([[g["ixx"], g["ixy"], g["ixz"]], [g["ixy"], g["iyy"], g["iyz"]], [g["ixz"], g["iyz"], g["izz"]]])
    if 0 < m <= NEGLIGIBLE_MASS_KG and not np.any(Imat != 0):
        return  # a marker frame's placeholder mass with no inertia (the SO-101's gripper_frame_link: 1e-9 kg)
    if m == 0:
        if np.any(Imat != 0):
            raise URDFError(f"{what} has <mass value=\"0\"> but a non-zero <inertia>; give the link its mass, "
                            "or zero inertia for a massless frame")
        return
    eig = np.linalg.eigvalsh(Imat)
    scale = max(float(np.abs(eig).max()), 1e-300)
    if eig.min() <= 1e-12 * scale:
        raise URDFError(f"{what} <inertia> of a {m:g} kg body is not positive definite (principal moments "
                        f"{', '.join(f'{e:.3g}' for e in eig)} kg m^2); a body with mass has three moments > 0")
    if eig[0] + eig[1] < eig[2] * (1.0 - 1e-6):
        raise URDFError(f"{what} <inertia> is not physically consistent: the principal moments "
                        f"{', '.join(f'{e:.3g}' for e in eig)} kg m^2 break the triangle inequality "
                        "(the two smaller must add up to at least the largest)")


def _check_urdf_xml(xml: str, where: str) -> None:
    """Check a URDF's structure and numbers before urdfdom reads it; URDFError naming the element.

    urdfdom accepts negative masses, non-positive inertias and, when a number does
    not parse, drops the whole <inertial> with only a message on stderr (docs/quirks.md).
    What urdfdom itself refuses with a message naming the element (a joint without
    limits, a missing parent link, two roots) is left to it.
    """
    from lxml import etree

    parser = etree.XMLParser(resolve_entities=False, no_network=True, huge_tree=False)
    try:
        root = etree.fromstring(xml.encode("utf-8"), parser)
    except etree.XMLSyntaxError as exc:
        raise URDFError(f"invalid URDF ({where}): not well-formed XML: {exc}") from None
    except ValueError as exc:  # e.g. an encoding declaration lxml refuses
        raise URDFError(f"invalid URDF ({where}): {exc}") from None
    if root.tag != "robot":
        raise URDFError(f"invalid URDF ({where}): the root element is <{root.tag}>; a URDF's is <robot>")
    links: set[str] = set()
    for el in root.findall("link"):
        name = el.get("name")
        if not name:
            raise URDFError(f"invalid URDF ({where}): a <link> (line {el.sourceline}) has no name")
        if name in links:
            raise URDFError(f"invalid URDF ({where}): two links are named '{name}'")
        links.add(name)
        for inertial in el.findall("inertial"):
            try:
                _check_inertial(name, inertial)
            except URDFError as exc:
                raise URDFError(f"invalid URDF ({where}): {exc}") from None
    if not links:
        raise URDFError(f"invalid URDF ({where}): no <link> element")
    joints: set[str] = set()
    parent_of: dict[str, tuple[str, str]] = {}  # child link -> (joint, parent link)
    for el in root.findall("joint"):  # not <transmission><joint name=...>
        name = el.get("name")
        if not name:
            raise URDFError(f"invalid URDF ({where}): a <joint> (line {el.sourceline}) has no name")
        what = f"joint '{name}'"
        if name in joints:
            raise URDFError(f"invalid URDF ({where}): two joints are named '{name}'")
        joints.add(name)
        jtype = el.get("type")
        if jtype not in JOINT_TYPES:
            raise URDFError(f"invalid URDF ({where}): {what} has type {jtype!r}; a URDF joint is one of "
                            + ", ".join(JOINT_TYPES))
        # a missing or unknown parent/child link: urdfdom's own message names both (kept)
        p_el, c_el = el.find("parent"), el.find("child")
        if p_el is not None and c_el is not None and p_el.get("link") and c_el.get("link"):
            child = c_el.get("link")
            if child in parent_of:
                raise URDFError(f"invalid URDF ({where}): link '{child}' is the child of two joints, "
                                f"'{parent_of[child][0]}' and '{name}'; a URDF is a tree")
            parent_of[child] = (name, p_el.get("link"))
        try:
            origin = el.find("origin")
            if origin is not None:
                _floats(origin, "xyz", 3, f"{what} <origin>", "0 0 0")
                _floats(origin, "rpy", 3, f"{what} <origin>", "0 0 0")
            axis = el.find("axis")
            if axis is not None and jtype in ("revolute", "continuous", "prismatic", "planar"):
                if np.linalg.norm(_floats(axis, "xyz", 3, f"{what} <axis>")) == 0:
                    raise URDFError(f"{what} <axis xyz=\"{axis.get('xyz')}\"> is the zero vector")
            limit = el.find("limit")
            if limit is not None and jtype in ("revolute", "prismatic", "continuous"):
                vals = {}
                for attr in ("lower", "upper", "effort", "velocity"):
                    if limit.get(attr) is not None:
                        (vals[attr],) = _floats(limit, attr, 1, f"{what} <limit>")
                for attr in ("effort", "velocity"):
                    if vals.get(attr, 0.0) < 0:
                        raise URDFError(f"{what} <limit {attr}=\"{limit.get(attr)}\"> is negative")
                if jtype != "continuous" and vals.get("lower", 0.0) > vals.get("upper", 0.0):
                    raise URDFError(f"{what} <limit lower=\"{limit.get('lower')}\" upper=\"{limit.get('upper')}\">: "
                                    "lower is above upper")
        except URDFError as exc:
            raise URDFError(f"invalid URDF ({where}): {exc}") from None
    for start in parent_of:  # urdfdom silently drops links on a loop that has no root
        chain, link = [], start
        while link in parent_of:
            if link in chain:
                loop = chain[chain.index(link):]
                raise URDFError(f"invalid URDF ({where}): joints "
                                + ", ".join(f"'{parent_of[k][0]}'" for k in loop)
                                + " form a loop (link '" + link + "' is its own ancestor); a URDF is a tree")
            chain.append(link)
            link = parent_of[link][1]


def _check_model(model: pin.Model, where: str) -> None:
    """Every moving joint must move some mass: M(q) positive definite (at neutral)."""
    if model.nv == 0:
        return
    data = model.createData()
    q = pin.neutral(model)
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    if not np.all(np.isfinite(M)):
        raise URDFError(f"invalid URDF ({where}): the mass matrix is not finite")
    eig = np.linalg.eigvalsh(M)
    if eig.min() <= 1e-12 * max(1.0, float(np.abs(eig).max())):
        diag = np.diag(M)
        names = [model.names[j] for j in range(1, model.njoints)
                 if any(diag[model.idx_vs[j] + k] <= 1e-12 for k in range(model.nvs[j]))]
        who = (("joints " if len(names) > 1 else "joint ") + ", ".join(f"'{n}'" for n in names)) if names \
            else "a joint"
        raise URDFError(f"invalid URDF ({where}): {who} moves no mass (the mass matrix is singular, "
                        f"smallest eigenvalue {eig.min():.3g}); give the links after it an <inertial>")


def _read_urdf(urdf: str | os.PathLike) -> tuple[str, Path | None]:
    """(XML text, path or None) of a URDF given as a path or as XML text."""
    if _is_xml(urdf):
        return str(urdf), None
    if not isinstance(urdf, (str, os.PathLike)):
        raise URDFError(
            f"a URDF must be a file path or a string of URDF XML, got {type(urdf).__name__}"
        )
    try:
        path = Path(urdf).expanduser()
        is_file = path.is_file()
    except (OSError, ValueError) as exc:  # e.g. a name too long, a NUL byte
        raise URDFError(f"'{str(urdf)[:80]}' is neither URDF XML nor a usable file path ({exc})") from None
    if not is_file:
        raise URDFError(
            f"URDF file '{path}' does not exist (and the argument is not URDF XML: "
            "no '<robot' tag); check the path"
        )
    try:
        return path.read_text(encoding="utf-8"), path
    except (OSError, UnicodeDecodeError) as exc:
        raise URDFError(f"cannot read URDF file '{path}': {exc}") from exc


def _build_model(xml: str, path: Path | None) -> pin.Model:
    """Pinocchio model of a URDF; URDFError with urdfdom's own reason on failure."""
    where = f"file '{path}'" if path is not None else "given as an XML string"
    _check_urdf_xml(xml, where)
    error: Exception | None = None
    with _capture_fd2() as err:
        try:
            model = (
                pin.buildModelFromUrdf(str(path))
                if path is not None
                else pin.buildModelFromXML(xml)
            )
        except (ValueError, RuntimeError) as exc:
            error = exc
    text = err[0].strip() if err else ""
    if error is not None:
        reason = text or "(urdfdom printed no reason)"
        raise URDFError(
            f"invalid URDF ({where}): {reason}\n[pinocchio: {error}]"
        ) from error
    if "Error" in text:  # urdfdom dropped an element but returned a model: refuse it
        raise URDFError(f"invalid URDF ({where}): {text}")
    if text:  # warnings of a successful load: pass them on, never swallow them
        sys.stderr.write(text + "\n")
    return model


def _mesh_uris(xml: str) -> list[str]:
    """The distinct ``<mesh filename=...>`` of the URDF's ``<visual>`` elements, in order."""
    from lxml import etree

    root = etree.fromstring(xml.encode("utf-8"), etree.XMLParser(resolve_entities=False, no_network=True))
    out: list[str] = []
    for mesh in root.iterfind(".//visual/geometry/mesh"):
        f = mesh.get("filename")
        if f and f not in out:
            out.append(f)
    return out


def urdf_without_meshes(xml: str, uris: Sequence[str]) -> str:
    """The URDF with every ``<visual>`` whose mesh is one of ``uris`` removed (a scene without those meshes)."""
    from lxml import etree

    root = etree.fromstring(xml.encode("utf-8"), etree.XMLParser(resolve_entities=False, no_network=True))
    drop = set(uris)
    for vis in list(root.iterfind(".//visual")):
        mesh = vis.find("geometry/mesh")
        if mesh is not None and mesh.get("filename") in drop:
            vis.getparent().remove(vis)
    return etree.tostring(root, encoding="unicode")


def _ros_package_path() -> list[Path]:
    return [Path(p) for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]


def resolve_package_dirs(xml: str, path: Path | None, given: Sequence[str | os.PathLike] | None = None
                         ) -> tuple[list[str], list[str]]:
    """``(package_dirs, missing)``: the folders that resolve the URDF's mesh paths, and the meshes none does.

    A ``package://PKG/rest`` mesh is found as ``DIR/PKG/rest`` for a DIR of ``given``, of
    ``ROS_PACKAGE_PATH``, or among the URDF file's ancestors (the parent of a folder named
    PKG, or a folder that holds PKG): so ``robot.urdf`` pointing into an installed
    example-robot-data finds ``package://example-robot-data/...`` without a package path.
    A ``file://`` or plain mesh path is taken as written, relative to the URDF's folder.
    This is how Pinocchio's ``buildGeomFromUrdf`` looks them up (``package_dirs``, then
    ``ROS_PACKAGE_PATH``); checking here, before simulating, turns a mesh that would fail
    the scene after the run into a warning before it (issue #17, item 2).
    """
    dirs = [Path(d) for d in (given or [])]
    base = path.parent if path is not None else None
    ancestors = list(base.resolve().parents) if base is not None else []
    if base is not None:
        ancestors.insert(0, base.resolve())
    found: list[Path] = list(dirs)
    missing: list[str] = []
    for uri in _mesh_uris(xml):
        if uri.startswith("package://"):
            pkg, _, rest = uri[len("package://"):].partition("/")
            cands = dirs + _ros_package_path()
            for a in ancestors:
                cands += [a.parent] if a.name == pkg else []
                cands += [a] if (a / pkg).is_dir() else []
            hit = next((d for d in cands if (d / pkg / rest).is_file()), None)
            if hit is None:
                missing.append(uri)
            elif hit not in found:
                found.append(hit)
        else:
            f = Path(uri[len("file://"):] if uri.startswith("file://") else uri).expanduser()
            if not f.is_absolute():
                f = (base / f) if base is not None else f
            if not f.is_file():
                missing.append(uri)
    return [str(d) for d in found], missing


def _lock(model: pin.Model, joints: Sequence[str]) -> pin.Model:
    """The model with ``joints`` locked at their neutral position (buildReducedModel)."""
    if not joints:
        return model
    ids = []
    for j in joints:
        if not model.existJointName(j):
            raise FrameNotFoundError(j, list(model.names)[1:], what="joint to lock")
        ids.append(model.getJointId(j))
    return pin.buildReducedModel(model, ids, pin.neutral(model))


def _fixed_joints_xml(xml: str, joints: Sequence[str]) -> str:
    """The URDF with ``joints`` turned into fixed joints (locked at q = 0, Pinocchio's neutral of a revolute)."""
    from lxml import etree

    root = etree.fromstring(xml.encode("utf-8"), etree.XMLParser(resolve_entities=False, no_network=True))
    for el in root.findall("joint"):
        if el.get("name") in joints:
            el.set("type", "fixed")
            for child in list(el):
                if child.tag in ("axis", "limit", "mimic", "dynamics", "safety_controller", "calibration"):
                    el.remove(child)
    return etree.tostring(root, encoding="unicode")


def _load_locked(xml: str, path: Path | None, joints: Sequence[str]) -> pin.Model:
    """The model of a URDF with ``joints`` locked at neutral (:func:`_lock`).

    ``buildReducedModel`` refuses a joint that shares its name with a link (the SO-100's
    ``gripper``: "Several frames match the filter"); the same lock is then made in the
    URDF itself, the joint turned fixed at 0 (the same kinematics and merged inertia).
    """
    model = _build_model(xml, path)
    try:
        return _lock(model, joints)
    except ValueError:
        return _build_model(_fixed_joints_xml(xml, joints), None)


def _frame_id(model: pin.Model, name: str, what: str = "frame") -> int:
    """Index of a frame by name, preferring a BODY (link) frame; FrameNotFoundError else."""
    if model.existFrame(name, pin.FrameType.BODY):
        return int(model.getFrameId(name, pin.FrameType.BODY))
    if model.existFrame(name):
        return int(model.getFrameId(name))
    raise FrameNotFoundError(name, [f.name for f in model.frames], what=what)


class RobotModel:
    """A manipulator loaded from a URDF, with a named flange frame F (spec section 2).

    Attributes
    ----------
    model : pinocchio.Model
        The kinematic tree and inertias (do not modify).
    data : pinocchio.Data
        The workspace reused by every method (read-only attribute).
    flange : str
        Name of the flange frame F, the end of the known portion of the arm.
    flange_id : int
        Its index in ``model.frames``.
    nq, nv : int
        Configuration and velocity dimensions (equal for revolute/prismatic arms).
    effort_limit, velocity_limit : ndarray (nv,)
        |τ| bounds in N·m (N) and |q̇| bounds in rad/s (m/s), from the URDF.
    lower, upper : ndarray (nq,)
        Position limits in rad (m), from the URDF.
    source : str
        Where the model came from (file path, "<xml string>", example-robot-data name).
    urdf_xml : str
        The URDF text the model was built from (the visualizer uses it).
    package_dirs : list[str]
        Folders that resolve ``package://`` paths of the URDF's meshes.
    locked_joints : tuple[str, ...]
        Joints removed by ``pinocchio.buildReducedModel`` (e.g. Panda's fingers).
    missing_meshes : tuple[str, ...]
        Visual mesh paths of the URDF that no folder of ``package_dirs`` resolves
        (:func:`resolve_package_dirs`); the scene is then drawn without meshes.
    angle_lower, angle_upper : ndarray (nv,)
        Position limits per joint as a user writes them (one angle per joint, rad; ±inf
        for a continuous joint): the bounds of :meth:`angles_from_q`.
    """

    def __init__(
        self,
        model: pin.Model,
        flange: str,
        *,
        source: str,
        urdf_xml: str,
        package_dirs: Sequence[str | os.PathLike] | None = None,
        locked_joints: Sequence[str] = (),
        missing_meshes: Sequence[str] = (),
    ):
        self.model = model
        self._data = model.createData()
        self.flange = flange
        self.flange_id = _frame_id(model, flange, what="flange frame")
        self.nq = int(model.nq)
        self.nv = int(model.nv)
        self.effort_limit = np.array(model.effortLimit, dtype=float)
        self.velocity_limit = np.array(model.velocityLimit, dtype=float)
        self.lower = np.array(model.lowerPositionLimit, dtype=float)
        self.upper = np.array(model.upperPositionLimit, dtype=float)
        self.source = source
        self.urdf_xml = urdf_xml
        self.package_dirs = [str(p) for p in (package_dirs or [])]
        self.locked_joints = tuple(locked_joints)
        self.missing_meshes = tuple(missing_meshes)
        self._angle_layout()
        self._base_cache: dict[tuple[int, int], BaseReduction] = {}
        #: values computed from this model alone, kept for its next callers (e.g. ``"arm_geometry"``,
        #: :func:`rfc.design.arm_geometry`); a fresh copy of the arm carries them over (rfc.setup)
        self.derived: dict[str, object] = {}
        self._bind_workspace()

    def _bind_workspace(self) -> None:
        """Hot-path caches bound to ``self._data``.

        ``data.oMf[i]`` returns a *reference* into data (its arrays are views that
        the next call overwrites), so it is bound once here and read with
        ``.homogeneous``, which returns a fresh 4x4 copy. A copied or unpickled
        reference would be a frozen value, hence ``__getstate__``/``__setstate__``.
        """
        self._oMf_flange = self._data.oMf[self.flange_id]
        self._buf_a = np.empty(self.nv)
        self._buf_b = np.empty(self.nv)
        self._strict_lower = np.tri(self.nv, k=-1, dtype=bool)  # mass_matrix's mirror mask

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        for key in ("_data", "_oMf_flange", "_buf_a", "_buf_b", "_strict_lower"):
            state.pop(key, None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._data = self.model.createData()
        self._bind_workspace()

    # ------------------------------------------------------------------ loading
    @classmethod
    def from_urdf(
        cls,
        urdf: str | os.PathLike,
        flange: str,
        package_dirs: Sequence[str | os.PathLike] | None = None,
        *,
        lock_joints: Sequence[str] = (),
    ) -> "RobotModel":
        """Load any URDF.

        Parameters
        ----------
        urdf : str or path-like
            A path to a ``.urdf`` file, or the URDF XML itself (a string containing
            ``<robot``).
        flange : str
            Name of the frame F (a link name, usually) that ends the known portion.
        package_dirs : sequence of paths, optional
            Folders that resolve ``package://`` mesh paths (kept for the visualizer;
            the kinematic/dynamic model needs no meshes). Defaults to the URDF file's
            folder when ``urdf`` is a path.
        lock_joints : sequence of str, optional
            Joints to remove, locked at their neutral position
            (``pinocchio.buildReducedModel``); e.g. ``robot.locked_joints`` of an
            example-robot-data Panda when loading it again with a tool attached.

        Raises
        ------
        URDFError
            The file does not exist, or the URDF is malformed; the message carries
            urdfdom's own reason (captured from file descriptor 2) and the path.
        FrameNotFoundError
            ``flange`` is not a frame of the model (or a joint in ``lock_joints`` is
            not a joint); the message lists those that exist.
        """
        xml, path = _read_urdf(urdf)
        model = _load_locked(xml, path, lock_joints)
        _check_model(model, f"file '{path}'" if path is not None else "given as an XML string")
        if package_dirs is None and path is not None:
            package_dirs = [str(path.parent)]
        package_dirs, missing = resolve_package_dirs(xml, path, package_dirs)
        if missing and path is not None:  # before anything is simulated (issue #17); the pre-flight lists it too
            import warnings

            warnings.warn(f"{len(missing)} mesh file(s) of URDF '{path}' are not found (e.g. {missing[0]}; "
                          f"package_dirs = {package_dirs}, and ROS_PACKAGE_PATH): the 3-D scene is drawn without "
                          "them", stacklevel=2)
        source = str(path.resolve()) if path is not None else f"<xml string: robot '{model.name}'>"
        return cls(model, flange, source=source, urdf_xml=xml, package_dirs=package_dirs,
                   locked_joints=lock_joints, missing_meshes=missing)

    @classmethod
    def from_example_robot_data(cls, name: str, flange: str | None = None,
                                lock_joints: Sequence[str] | None = None) -> "RobotModel":
        """Load a robot shipped by example-robot-data (≥ 6, data only).

        Parameters
        ----------
        name : str
            One of :data:`EXAMPLE_ROBOTS` (docs/robots.md): ``"ur3"``, ``"ur5"``,
            ``"ur10"`` (6 DoF, default flange ``"tool0"``), ``"panda"`` (7 DoF: the two
            finger joints are locked at 0 with ``pinocchio.buildReducedModel``; default
            flange ``"panda_hand"``), ``"kinova"`` (6 DoF, three continuous joints),
            ``"xarm7"`` (7), ``"z1"`` (6, gripper locked), ``"so100"``, ``"so101"``
            (5, gripper locked).
        flange : str, optional
            Another frame to use as the flange.
        lock_joints : sequence of str, optional
            Joints to lock at their neutral position instead of the robot's default
            (the Panda's two fingers); ``[]`` locks none.

        Raises
        ------
        ConfigError
            Unknown ``name``; the message lists the supported ones.
        URDFError, FrameNotFoundError
            As :meth:`from_urdf`.
        """
        if name not in EXAMPLE_ROBOTS:
            raise ConfigError(
                "robot.example_robot_data", name, "one of the example-robot-data robots " + ", ".join(EXAMPLE_ROBOTS)
            )
        rel, default_flange, lock = EXAMPLE_ROBOTS[name]
        if lock_joints is not None:
            lock = tuple(lock_joints)
        robots = example_robot_data_dir()
        path = robots / rel
        xml, path = _read_urdf(path)
        model = _load_locked(xml, path, lock)
        _check_model(model, f"file '{path}'")
        package_dirs, missing = resolve_package_dirs(xml, path, [robots.parent.parent])  # the 'share' folder
        return cls(
            model,
            flange or default_flange,
            source=f"example-robot-data:{name} ({path})",
            urdf_xml=xml,
            package_dirs=package_dirs,
            locked_joints=lock,
            missing_meshes=missing,
        )

    # ------------------------------------------------------------------ names
    @property
    def data(self) -> pin.Data:
        """The Pinocchio workspace reused by every method."""
        return self._data

    @property
    def flange_placement(self) -> pin.SE3:
        """The flange's placement in :attr:`data` (``data.oMf[flange_id]``): a live reference that
        every kinematics call on :attr:`data` updates (read ``.homogeneous`` for a fresh 4×4 copy).
        For callers that run the flange Jacobian themselves (the controller's step driver)."""
        return self._oMf_flange

    @property
    def joint_names(self) -> list[str]:
        """Names of the (unlocked) joints, in the order of q."""
        return list(self.model.names)[1:]

    # ------------------------------------------------------------------ joint values as a user writes them
    def _angle_layout(self) -> None:
        """Per joint: its q slice, v index, and whether it is a continuous one (nq = 2: cos, sin)."""
        self._layout = []
        lo, hi = np.full(self.nv, -np.inf), np.full(self.nv, np.inf)
        for j in range(1, self.model.njoints):
            jm = self.model.joints[j]
            if jm.nv == 0:
                continue
            if jm.nq == jm.nv:
                kind = "plain"
                lo[jm.idx_v:jm.idx_v + jm.nv] = self.lower[jm.idx_q:jm.idx_q + jm.nq]
                hi[jm.idx_v:jm.idx_v + jm.nv] = self.upper[jm.idx_q:jm.idx_q + jm.nq]
            elif jm.nq == 2 and jm.nv == 1:
                kind = "continuous"
            else:
                raise URDFError(f"joint '{self.model.names[j]}' ({jm.shortname()}, nq = {jm.nq}, nv = {jm.nv}) is "
                                "not a joint of a fixed-base arm: rfc takes revolute, continuous and prismatic joints")
            self._layout.append((jm.idx_q, jm.nq, jm.idx_v, jm.nv, kind))
        self.angle_lower, self.angle_upper = lo, hi

    def _expected(self) -> str:
        return f"{self.nv} joint values (rad, m), one per joint: " + ", ".join(self.joint_names)

    def q_from_angles(self, angles, key: str = "start.q") -> np.ndarray:
        """q (nq,) of one value per joint (nv,): a continuous joint's angle θ becomes (cos θ, sin θ).

        Pinocchio's continuous joints (``JointModelRUB*``) have nq = 2; a user writes one
        angle per joint (issue #17, item 3). A wrong length raises ConfigError naming
        ``key`` and the joints expected.
        """
        a = np.asarray(angles, float)
        if a.shape != (self.nv,) or not np.all(np.isfinite(a)):
            raise ConfigError(key, list(angles) if a.ndim else angles, self._expected())
        if self.nq == self.nv:
            return a.copy()
        q = np.empty(self.nq)
        for iq, nq, iv, nv, kind in self._layout:
            if kind == "continuous":
                q[iq], q[iq + 1] = np.cos(a[iv]), np.sin(a[iv])
            else:
                q[iq:iq + nq] = a[iv:iv + nv]
        return q

    def angles_from_q(self, q) -> np.ndarray:
        """One value per joint (nv,) of q (nq,): a continuous joint's (cos, sin) becomes atan2(sin, cos) in (−π, π]."""
        q = np.asarray(q, float)
        if q.shape != (self.nq,):
            raise ValueError(f"q must have nq = {self.nq} entries, got shape {q.shape}")
        if self.nq == self.nv:
            return q.copy()
        a = np.empty(self.nv)
        for iq, nq, iv, nv, kind in self._layout:
            if kind == "continuous":
                a[iv] = np.arctan2(q[iq + 1], q[iq])
            else:
                a[iv:iv + nv] = q[iq:iq + nq]
        return a

    def frame_names(self) -> list[str]:
        """Names of every frame of the model (links, joints, 'universe'), in index order."""
        return [f.name for f in self.model.frames]

    def frame_id(self, name: str) -> int:
        """Index of frame ``name`` in ``model.frames`` (a link frame if there are several).

        Raises FrameNotFoundError listing the frames when it does not exist.
        """
        return _frame_id(self.model, name)

    # ------------------------------------------------------------------ kinematics
    def kinematics(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Flange kinematics of spec section 2 (used by eq. 3): ``(r, R_F, J_r, J_ω)``.

        Parameters
        ----------
        q : ndarray (nq,), float64
            Joint configuration in rad (m).

        Returns
        -------
        r : ndarray (3,)
            Flange position p_F(q) in the world frame, m.
        R_F : ndarray (3, 3)
            Flange orientation (columns: flange axes in world coordinates).
        J_r : ndarray (3, nv)
            ṙ = J_r q̇ in m/s: linear rows of the frame Jacobian in
            ``LOCAL_WORLD_ALIGNED`` (the velocity of the flange origin, in world axes).
        J_ω : ndarray (3, nv)
            ω = J_ω q̇ in rad/s, in world axes: the angular rows.

        Hot path (called every control step): one ``computeFrameJacobian`` (which
        runs the forward kinematics and updates ``data.oMf[flange_id]`` itself), no
        separate forward-kinematics call. The arrays are fresh (not overwritten by a
        later call); ``J_r`` and ``J_ω`` are views of one 6×nv array.
        """
        J, H = self.flange_jacobian(q)
        return H[:3, 3], H[:3, :3], J[:3], J[3:]

    def flange_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(J, H)``: the flange's 6×nv ``LOCAL_WORLD_ALIGNED`` Jacobian (linear rows first)
        and its 4×4 pose ``H`` (rotation ``H[:3, :3]``, position ``H[:3, 3]``), both fresh
        arrays: :meth:`kinematics` without the four slices (the controller's hot path)."""
        return pin.computeFrameJacobian(self.model, self._data, q, self.flange_id, _LWA), self._oMf_flange.homogeneous

    def frame_position(self, q: np.ndarray, frame_name: str) -> np.ndarray:
        """World position (m, shape (3,)) of frame ``frame_name`` at configuration q (rad).

        Raises FrameNotFoundError listing the frames when the name does not exist.
        """
        fid = _frame_id(self.model, frame_name)
        pin.forwardKinematics(self.model, self._data, q)
        return pin.updateFramePlacement(self.model, self._data, fid).translation.copy()

    # ------------------------------------------------------------------ dynamics
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia M(q) (nv, nv) in kg·m² (eq. 8), symmetric, by CRBA.

        Pinocchio's C++ CRBA fills only the upper triangle; the lower one is filled here
        (whatever the binding returns) by copying the upper one over it in place, so M is
        exactly symmetric. Joint armature, if the model has any, is included.

        Hot path of the Lyapunov monitor (one call per logged step): one masked
        ``np.copyto`` (about 1 µs for the SCARA, 2 µs for a 6-DoF arm) instead of two
        ``np.triu`` and a sum (11–16 µs); docs/performance.md. The result is a fresh
        array (not a view of ``data.M``).
        """
        M = np.array(pin.crba(self.model, self._data, q), order="C")
        np.copyto(M, M.T, where=self._strict_lower)
        return M

    def coriolis_matrix(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Coriolis/centrifugal matrix C(q, q̇) (nv, nv), N·m·s/rad (eq. 8).

        q in rad, v = q̇ in rad/s. Pinocchio's ``computeCoriolisMatrix`` builds the
        Christoffel form, so Ṁ − 2C is skew-symmetric and C(q, q̇) q̇ is the Coriolis and
        centrifugal torque.
        """
        return pin.computeCoriolisMatrix(self.model, self._data, q, v)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Gravity torque g(q) (nv,) in N·m at configuration q (rad); model.gravity is used."""
        return pin.computeGeneralizedGravity(self.model, self._data, q)

    def dynamic_parameters(self) -> np.ndarray:
        """The model's true inertial parameters θ_d, shape (10·(njoints−1),) = (10 n,).

        Per joint j = 1..n (order of q), ``model.inertias[j].toDynamicParameters()`` =
        [m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz] in kg, kg·m, kg·m²,
        with c and I about the joint frame origin in joint axes: the column order of
        :meth:`regressor`.
        """
        return np.concatenate(
            [self.model.inertias[j].toDynamicParameters() for j in range(1, self.model.njoints)]
        )

    def regressor(
        self, q: np.ndarray, v: np.ndarray, v_r: np.ndarray, a_r: np.ndarray
    ) -> np.ndarray:
        """Slotine–Li regressor Y_d(q, q̇, q̇_r, q̈_r), shape (nv, 10 n) (eq. 9).

        Y_d θ_d = M(q) q̈_r + C(q, q̇) q̇_r + g(q)   with the Christoffel C of eq. (8),
        θ_d = :meth:`dynamic_parameters` (10 per joint).

        Parameters
        ----------
        q : ndarray (nq,)   configuration, rad
        v : ndarray (nv,)   q̇, joint velocity, rad/s
        v_r : ndarray (nv,) q̇_r, reference velocity, rad/s
        a_r : ndarray (nv,) q̈_r, reference acceleration, rad/s²

        Returns Y_d in units such that Y_d θ_d is in N·m.

        Spec section 3 writes it with R = ``pinocchio.computeJointTorqueRegressor``
        (R(q, v, a) θ = M a + C(q, v) v + g, exactly quadratic in v) as

            Y_d = R(q, 0, q̈_r) + ¼ [R(q, q̇ + q̇_r, 0) − R(q, q̇ − q̇_r, 0)].

        Hot path: this evaluates the same matrix with two regressor calls instead of
        three. Writing R(q, v, a) = A(a) + Q(v) + G with Q(v) = Γ(v, v) the
        symmetric Christoffel form, and a = q̇ + q̇_r, b = q̇ − q̇_r,

            2 R(q, a/(2√2), q̈_r) − R(q, b/2, q̈_r)
              = (2 − 1) A(q̈_r) + ¼ Q(a) − ¼ Q(b) + (2 − 1) G = Y_d.

        The result is a fresh array (not a view of ``data``).
        """
        R = pin.computeJointTorqueRegressor
        a, b = self._buf_a, self._buf_b
        np.add(v, v_r, out=a)
        np.multiply(a, _INV_2SQRT2, out=a)
        np.subtract(v, v_r, out=b)
        np.multiply(b, 0.5, out=b)
        Y = R(self.model, self._data, q, a, a_r)
        Y *= 2.0
        Y -= R(self.model, self._data, q, b, a_r)
        return Y

    def torque_regressors(self, q: np.ndarray, a: np.ndarray, b: np.ndarray, a_r: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray]:
        """The two Pinocchio calls of :meth:`regressor` without the arithmetic around them:
        ``(R(q, a, a_r), R(q, b, a_r))`` with ``a = (q̇ + q̇_r)/(2√2)``, ``b = (q̇ − q̇_r)/2``
        given by the caller, so that Y_d = 2 R₁ − R₂ (fresh arrays; the controller's kernel
        forms Y_d)."""
        R = pin.computeJointTorqueRegressor
        return R(self.model, self._data, q, a, a_r), R(self.model, self._data, q, b, a_r)

    # ------------------------------------------------------------------ base parameters
    def random_state(
        self, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """A random (q, q̇, q̇_r, q̈_r) inside the joint limits, from ``rng``.

        q uniform in [lower, upper] (±π where a bound is infinite, then normalized
        for joints such as continuous ones); q̇ and q̇_r uniform in ±velocity_limit
        (±1 rad/s where it is 0 or infinite); q̈_r uniform in ±5 rad/s².
        """
        lo = np.where(np.isfinite(self.lower), self.lower, -np.pi)
        hi = np.where(np.isfinite(self.upper), self.upper, np.pi)
        q = pin.normalize(self.model, rng.uniform(lo, hi))
        vmax = np.where(
            np.isfinite(self.velocity_limit) & (self.velocity_limit > 0), self.velocity_limit, 1.0
        )
        v = rng.uniform(-vmax, vmax)
        v_r = rng.uniform(-vmax, vmax)
        a_r = rng.uniform(-5.0, 5.0, self.nv)
        return q, v, v_r, a_r

    def base_dynamics(self, samples: int = 100, seed: int = 0) -> BaseReduction:
        """Base-parameter reduction of the dynamic regressor (spec section 3, eq. 9).

        Stacks :meth:`regressor` over ``samples`` random states of
        :meth:`random_state` (seeded by ``seed``) and runs
        :meth:`rfc.base_params.BaseReduction.from_samples`: Y_d θ_d = Y_B θ_base with
        Y_B = ``reduction.reduce_regressor(Y_d)``,
        θ_base = ``reduction.reduce_parameters(θ_d)``. Results are cached per
        (samples, seed).

        Raises ConfigError when ``samples · nv`` is below the number of parameters.
        """
        key = (int(samples), int(seed))
        if key in self._base_cache:
            return self._base_cache[key]
        n_full = 10 * (self.model.njoints - 1)
        if samples * self.nv < n_full:
            raise ConfigError(
                "samples", samples, f"an integer with samples * nv >= {n_full} (nv = {self.nv})"
            )
        from . import cache

        def compute():
            rng = np.random.default_rng(seed)
            Y = np.vstack([self.regressor(*self.random_state(rng)) for _ in range(samples)])
            return BaseReduction.from_samples(Y)

        # also kept per process for another RobotModel of the same model (a sweep's runs), under its
        # serialization (rfc.cache): the regressor and the random states depend on the model alone
        red = cache.memo("base_dynamics", (self.model.saveToString(),) + key, compute)
        self._base_cache[key] = red
        return red

    def base_parameters(self, samples: int = 100, seed: int = 0) -> np.ndarray:
        """θ_base = θ_B + K θ_D of the model's true inertias (:meth:`dynamic_parameters`)."""
        return self.base_dynamics(samples, seed).reduce_parameters(self.dynamic_parameters())

    def __repr__(self) -> str:
        return (
            f"RobotModel({self.model.name!r}, nq={self.nq}, nv={self.nv}, "
            f"flange={self.flange!r}, source={self.source!r})"
        )
