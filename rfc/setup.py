"""Build an experiment from a validated config: the truth and the controller's guesses.

The data flow is one-way (design notes): the config makes a :class:`Setup`, which
holds the *plant* (true robot + true tool), the *true camera* and its sensor, and
the *controller*, which is built from nominal guesses only (the known arm, the
nominal tool and camera, nominal inertias). The truth is kept beside the
controller for the Lyapunov monitor, never handed to it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .adaptation import DeadZone, GainScales, Projection, auto_velocity_gain, gain_scales
from .camera import CameraSensor, PinholeCamera, camera_from_config
from .design import resolve, seek_positions
from .controller import Gains, RegionalController, auto_hold_s, auto_latency_weight, spread_steps
from .errors import ConfigError, FrameNotFoundError
from .plants import make_plant
from .regions import CartesianBox, ImageRegions
from .regressors import KinematicRegressors
from .robot import RobotModel
from .seek import PlaneGuide, Seek
from .tool import attach_tool
from .trajectory import CompiledTrajectory, for_config

URDF_DIR = Path(__file__).resolve().parent.parent / "urdf"


def resolve_urdf(name: str, config_source: str = "") -> Path:
    """The file that ``robot.urdf = name`` means.

    * A bare file name (no folder in it, e.g. ``"scara_tool.urdf"``) is looked for
      beside the config file, then in the current folder, then among the URDFs
      shipped with rfc.
    * A path (absolute, ``~/...``, or with a folder in it) means that file only:
      a relative one is taken beside the config file, then in the current folder.
      It is never replaced by a bundled URDF of the same name.

    Raises ConfigError (key ``robot.urdf``) naming each place looked in, once.
    """
    raw = str(name)
    p = Path(raw).expanduser()
    bare = p.name == raw and "/" not in raw and "\\" not in raw and not raw.startswith("~")
    candidates: list[Path] = []
    if p.is_absolute():
        candidates.append(p)
    else:
        if config_source:
            candidates.append(Path(config_source).parent / p)
        candidates.append(Path.cwd() / p)
        if bare:
            candidates += [d / p for d in (URDF_DIR, Path(__file__).resolve().parent / "data") if d.is_dir()]
    seen: set[Path] = set()
    unique: list[Path] = []
    for c in candidates:
        try:
            key = c.resolve()
        except (OSError, RuntimeError):
            key = c
        if key not in seen:
            seen.add(key)
            unique.append(c)
    for c in unique:
        try:
            if c.is_file():
                return c
        except OSError:
            continue
    where = ", ".join(f"'{c}'" for c in unique)
    why = "no such file"
    for c in unique:
        try:
            if c.exists():
                why = f"'{c}' is not a regular file"
                break
        except OSError as exc:
            why = f"'{c}': {exc.strerror or exc}"
            break
    hint = ("" if bare or why != "no such file" else "; a path is used as written and never replaced by a URDF shipped with rfc "
            f"(write the bare name '{p.name}' to use one of those)")
    raise ConfigError("robot.urdf", raw, f"an existing URDF file ({why}; looked for {where}{hint})")


def known_arm(cfg: dict) -> RobotModel:
    """The controller's model of the arm up to its flange (``[robot]``); a flange or a joint to lock
    that the model lacks is a :class:`ConfigError` naming ``robot.flange`` or ``robot.lock_joints``."""
    rc = cfg["robot"]
    try:
        if rc["urdf"]:
            path = resolve_urdf(rc["urdf"], cfg.get("_source", ""))
            load = lambda: RobotModel.from_urdf(path, rc["flange"] or "flange", lock_joints=rc["lock_joints"])  # noqa: E731
            source = ("urdf", str(Path(path).resolve()), Path(path).read_bytes())
        else:
            load = lambda: RobotModel.from_example_robot_data(rc["example_robot_data"], rc["flange"] or None,  # noqa: E731
                                                              lock_joints=rc["lock_joints"] or None)
            source = ("example_robot_data", rc["example_robot_data"], _example_robot_bytes(rc["example_robot_data"]))
        return _cached_arm(load, source, rc)
    except FrameNotFoundError as exc:  # name the config key (issue #17): the flange, or a joint to lock
        key = "robot.lock_joints" if str(exc).startswith("joint to lock") else "robot.flange"
        value = rc["lock_joints"] if key == "robot.lock_joints" else (rc["flange"] or exc.name)
        raise ConfigError(key, value, f"{'joints' if key == 'robot.lock_joints' else 'a frame'} of the model "
                          f"('{exc.name}' is not one); it has: " + ", ".join(exc.available)) from None


def _example_robot_bytes(name: str) -> bytes | None:
    """The URDF text of an example-robot-data robot (part of the cache key of :func:`known_arm`), or None
    for an unknown name (the load then raises its ConfigError)."""
    from .robot import EXAMPLE_ROBOTS, example_robot_data_dir

    if name not in EXAMPLE_ROBOTS:
        return None
    p = example_robot_data_dir() / EXAMPLE_ROBOTS[name][0]
    return p.read_bytes() if p.is_file() else None


class _LoadedArm:
    """What :func:`_cached_arm` keeps: the parsed arm, and whether its load warns of missing meshes (as
    ``RobotModel.from_urdf`` does on every load; from_example_robot_data does not)."""

    def __init__(self, arm: RobotModel, warns: bool):
        self.arm, self.warns, self.just_loaded = arm, warns, True


def _fresh_arm(kept: _LoadedArm) -> RobotModel:
    """A new RobotModel on a copy of the kept arm's Pinocchio model (its own Data and caches), with the arm's
    derived values (:attr:`rfc.robot.RobotModel.derived`, e.g. :func:`rfc.design.arm_geometry`, functions of
    the model alone) carried over."""
    import pinocchio as pin

    arm = kept.arm
    if kept.just_loaded:  # from_urdf warned of its missing meshes itself
        kept.just_loaded = False
    elif arm.missing_meshes and kept.warns:
        import warnings  # the load's own warning (rfc.robot.RobotModel.from_urdf), again for every run of it

        warnings.warn(f"{len(arm.missing_meshes)} mesh file(s) of URDF '{arm.source}' are not found (e.g. "
                      f"{arm.missing_meshes[0]}; package_dirs = {arm.package_dirs}, and ROS_PACKAGE_PATH): the 3-D "
                      "scene is drawn without them", stacklevel=3)
    out = RobotModel(pin.Model(arm.model), arm.flange, source=arm.source, urdf_xml=arm.urdf_xml,
                     package_dirs=arm.package_dirs or None, locked_joints=arm.locked_joints,
                     missing_meshes=arm.missing_meshes)
    out.derived.update({k: dict(v) if isinstance(v, dict) else v for k, v in arm.derived.items()})
    return out


def _cached_arm(load, source: tuple, rc: dict) -> RobotModel:
    """The known arm, parsed once per process for one URDF text, flange and locked joints (rfc.cache):
    every run gets a fresh copy of the parsed model. The key holds the URDF file's bytes (a changed
    file is parsed again) and ROS_PACKAGE_PATH (where its meshes are looked for)."""
    import os

    from . import cache
    from .design import arm_geometry

    def compute():
        arm = load()
        try:
            arm_geometry(arm)  # kept on the arm: the same for every run of it
        except Exception:  # noqa: BLE001 - the design computes (and reports) it itself when it needs it
            pass
        return _LoadedArm(arm, warns=source[0] == "urdf")

    key = (source, rc["flange"], list(rc["lock_joints"] or []), os.environ.get("ROS_PACKAGE_PATH", ""))
    out = cache.memo("known_arm", key, compute, copy=_fresh_arm)
    return out.arm if isinstance(out, _LoadedArm) else out  # RFC_CACHE=0: the arm just loaded, no copy


def start_q(known: RobotModel, values, key: str = "start.q") -> np.ndarray:
    """q (nq,) of ``start.q`` / ``start.q_ref``: one value per joint (nv), inside the joint limits.

    A continuous joint's angle becomes Pinocchio's (cos, sin) (:meth:`RobotModel.q_from_angles`);
    ConfigError naming ``key`` and the joints for a wrong length or a value outside a limit.
    """
    a = np.asarray(values, float)
    q = known.q_from_angles(values, key)
    bad = (a < known.angle_lower - 1e-12) | (a > known.angle_upper + 1e-12)
    if bad.any():
        j = int(np.flatnonzero(bad)[0])
        raise ConfigError(key, list(values), f"inside the joint limits; joint {j} allows "
                          f"[{known.angle_lower[j]:.4g}, {known.angle_upper[j]:.4g}] rad ('{known.joint_names[j]}')")
    return q


def make_camera(c: dict, plane_height: float, key: str) -> PinholeCamera:
    """A camera from a ``[camera.true]`` / ``[camera.nominal]`` table (:func:`rfc.camera.camera_from_config`).

    ``camera.nominal`` cameras (the nominal one and the bounds' hypotheses the design, the pre-flight and the
    seek's tour build: 80-90 a robustness draw, the same for every draw) are kept per process (rfc.cache) under
    a key of the table, the plane height and the key; each call gets its own object (:func:`_camera_copy`: a
    :class:`PinholeCamera` is immutable and its arrays read-only, so the copy shares them, with the footprints
    kept so far), never the kept one itself: code that tells cameras apart by identity (the pre-flight's
    per-marker P3 leaves out the nominal camera by ``is not``, and a hypothesis may equal it) sees what it saw
    when every call built its own. The true camera (``camera.true``: the harness's) is built afresh every time."""
    if key != "camera.nominal":
        return camera_from_config(c, plane_height, key)
    from . import cache

    try:
        table = cache.fingerprint(c)  # the table's exact encoding (hashed), the key's first part
    except TypeError:  # a table holding something the key cannot encode exactly: built afresh, never kept
        return camera_from_config(c, plane_height, key)
    return cache.memo("camera", (table, float(plane_height), key), lambda: camera_from_config(c, plane_height, key),
                      copy=_camera_copy)


def _camera_copy(cam: PinholeCamera) -> PinholeCamera:
    """A new PinholeCamera object with ``cam``'s attributes (its read-only arrays shared) and its own copy of the
    footprints ``cam`` has kept."""
    import copy

    out = copy.copy(cam)
    kept = cam.__dict__.get("_footprints")
    if kept is not None:
        object.__setattr__(out, "_footprints", dict(kept))
    return out


def _gain_scales_kept(known, kin, base_d, theta_d0, theta_k0, theta_z0, Pi, p, regions, traj, k_p, alpha_x, seed,
                      image_scale):
    """:func:`rfc.adaptation.gain_scales`, kept per process (rfc.cache) under a key of everything it reads: the
    known arm's model (its serialization), flange, joint limits and effort and velocity limits; the kinematic
    and dynamic base columns; θ̂(0); the nominal Π and tool offset; the regions' numbers; the trajectory's
    centre and peak speed; k_p, α_x, the seed and the image scale. The same for every draw of a sweep that
    draws the truth and the start (64 seeded random states, regressors and CRBAs a build, two builds a
    sweep run); the same bits (tests/test_overhead_cache.py)."""
    from . import cache
    from .adaptation import trajectory_speed

    key = (known.model.saveToString(), known.flange_id, list(known.locked_joints), known.lower, known.upper,
           np.asarray(known.velocity_limit, float), np.asarray(known.effort_limit, float), kin.idx_k, kin.idx_z,
           base_d.independent, theta_d0, theta_k0, theta_z0, np.asarray(Pi, float), np.asarray(p, float),
           regions.x_E, regions.a, regions.xb_plus, regions.xb_minus, float(regions.k_T),
           np.asarray(traj.centre, float), trajectory_speed(traj), float(k_p), float(alpha_x), int(seed),
           float(image_scale))
    return cache.memo("gain_scales", key, lambda: gain_scales(
        known, kin, base_d, theta_d0, theta_k0, theta_z0, Pi, p, regions, traj, k_p, alpha_x, seed=seed,
        image_scale=image_scale))


@dataclass
class Truth:
    """What only the simulator knows (θ in the controller's base coordinates)."""

    theta_d: np.ndarray
    theta_k: np.ndarray
    theta_z: np.ndarray
    tool_offset: np.ndarray


@dataclass
class Setup:
    cfg: dict
    known: RobotModel  # the controller's model: the arm up to the flange
    plant: RobotModel  # the true robot with the true tool; its "flange" is the tool tip
    camera: PinholeCamera  # true camera
    camera_nominal: PinholeCamera
    sensor: CameraSensor
    kin: KinematicRegressors
    regions: ImageRegions
    box: CartesianBox
    trajectory: CompiledTrajectory  # any trajectory, compiled into the kernel's table (rfc.trajectory)
    gains: Gains
    controller: RegionalController
    truth: Truth
    q0: np.ndarray
    qd0: np.ndarray
    plane_point: np.ndarray
    plane_normal: np.ndarray
    gain_scales: GainScales | None = None  # the scaled form's normalisations (nominal knowledge only)
    preflight: dict | None = None  # the pre-flight's summary (rfc.preflight), when it ran
    physics: object | None = None  # the plant the loop integrates (rfc.plants; sim.plant and [plant]), truth only
    markers: int = 1  # m, the feature points on the tool (tool.true_markers; issue #18)


def build(cfg: dict, trajectory=None) -> Setup:
    """Make every object of an experiment from a validated config (:func:`rfc.config.load`).

    ``trajectory``: any trajectory object (the protocol of :mod:`rfc.trajectory`), a plain callable
    x_v(s) (x_c is then ``trajectory.centre``) or a compiled one, used instead of ``[trajectory]``;
    ``setup.trajectory`` is the compiled table the controller runs.
    """
    known = known_arm(cfg)
    if trajectory is None:
        cfg = pattern_config(cfg, known)
    traj = trajectory_of(cfg, known, trajectory)
    m = len(cfg["tool"]["true_markers"]) or 1
    if m > 1:
        return _build_markers(cfg, known, traj, m)
    if cfg["controller"]["null_space_gain"] != 0:  # issue #18 item 4: the posture term is the stacked law's only
        raise ConfigError("controller.null_space_gain", cfg["controller"]["null_space_gain"], "0 with one feature point "
                          "(the null-space posture term is implemented for m > 1 markers, tool.true_markers; rfc.redundancy)")
    if cfg["adaptation"]["mirror_guard"] != 0:  # issue #18: the mirror guard reads markers 1, 2, 3 (rfc.markers)
        raise ConfigError("adaptation.mirror_guard", cfg["adaptation"]["mirror_guard"], "0 with one feature point (the "
                          "mirror guard needs m >= 3 markers, tool.true_markers; rfc.markers.mirror_factor)")
    if cfg["adaptation"]["stacked_margin"] != "auto":  # issue #18: the stacked projection is the stacked law's only
        raise ConfigError("adaptation.stacked_margin", cfg["adaptation"]["stacked_margin"], "\"auto\" with one "
                          "feature point (the stacked Jacobian projection is the m > 1 markers law's, tool.true_markers; "
                          "rfc.markers.MarkerProjection.stacked)")
    if cfg["gains"]["weak_gain"] != 0:  # issue #18: the weak-direction metric is the stacked law's only (rfc.markers)
        raise ConfigError("gains.weak_gain", cfg["gains"]["weak_gain"], "0 with one feature point (the weak-direction "
                          "metric W is implemented for m > 1 markers, tool.true_markers; rfc.markers)")
    cfg, _ = resolve(cfg, known, make_camera, traj)  # every "auto", from nominal knowledge only (cfg["_design"])
    rc = cfg["robot"]
    tc = cfg["tool"]
    plant_xml = attach_tool(known.urdf_xml, np.array(tc["true_offset"]), parent=known.model.frames[known.flange_id].name,
                            mass=tc["true_mass"])
    plant = RobotModel.from_urdf(plant_xml, "tool_tip", package_dirs=known.package_dirs or None,
                                 lock_joints=known.locked_joints)
    physics = make_plant(cfg, plant)  # sim.plant and [plant]: the truth's dynamics, never the controller's
    n = known.nv
    sc = cfg["start"]
    q0 = start_q(known, sc["q"])
    qd0 = np.array(sc["qd"] or [0.0] * n, float)
    if qd0.shape != (n,):
        raise ConfigError("start.qd", sc["qd"], f"{n} joint velocities (rad/s), one per joint "
                          f"({', '.join(known.joint_names)}), or []")
    h = rc["plane_height"]
    cam = make_camera(cfg["camera"]["true"], h, "camera.true")
    cam_nom = make_camera(cfg["camera"]["nominal"], h, "camera.nominal")
    s = cfg["camera"]["sensor"]
    try:
        sensor = CameraSensor(cam, rate_hz=s["rate_hz"], noise_std=s["noise_std"], seed=cfg["sim"]["seed"],
                              velocity=s["velocity"], velocity_filter_s=s["velocity_filter_s"],
                              latency_s=s["latency_s"], dropout_p=s["dropout_p"],
                              dropout_burst_s=s["dropout_burst_s"], occluders=s["occluders"])
    except ConfigError as exc:  # re-key it to the config's dotted path
        raise ConfigError(f"camera.sensor.{exc.key}", exc.value, exc.allowed) from None
    g = cfg["gains"]
    rg = cfg["regions"]
    regions = ImageRegions(rg["x_E"], rg["a"], rg["n_E"], rg["kappa"], rg["xb_plus"], rg["xb_minus"],
                           N=rg["N"], k_xE=g["k_xE"], k_T=g["k_T"], delta=rg["delta"])
    lo, hi = cam.sensor[0:2], cam.sensor[2:4]
    ext_lo, ext_hi = regions.x_E - regions.a, regions.x_E + regions.a
    if ext_lo[0] < lo[0] or ext_hi[0] > lo[1] or ext_lo[1] < hi[0] or ext_hi[1] > hi[1]:
        raise ConfigError("regions.a", rg["a"], f"an external region inside the sensor {list(cam.sensor)} {cam.unit} "
                          f"(x_E ± a spans {ext_lo.tolist()}..{ext_hi.tolist()} {cam.unit})")
    cc = cfg["cartesian"]
    tr = cfg["trajectory"]
    box = CartesianBox(cc["centre"], cc["half_width"], [float(b) for b in cc["constrain"]], N=rg["N"],
                       potential_kind=cc["potential"], saturation=cc["saturation_m"])
    kin = KinematicRegressors(known, image_range=(min(cam.sensor), max(cam.sensor)), seed=cfg["sim"]["seed"])
    base_d = known.base_dynamics(seed=cfg["sim"]["seed"])
    theta_d0 = base_d.reduce_parameters(known.dynamic_parameters() * cfg["dynamics"]["nominal_scale"])
    theta_k0, theta_z0 = kin.parameters(cam_nom.projection_matrix, np.array(tc["nominal_offset"]))
    ad = cfg["adaptation"]
    L = {key: g[key] for key in ("L_d", "L_k", "L_z")}
    scales = None
    if ad["form"] == "scaled":
        for key in L:
            if not isinstance(L[key], (int, float)) or L[key] < 0:
                raise ConfigError(f"gains.{key}", L[key], "with adaptation.form = 'scaled', one rate gamma >= 0 "
                                  "(1/s: a typical parameter moves by about gamma of its nominal size per second); "
                                  "matrices need adaptation.form = 'raw'")
        scales = _gain_scales_kept(known, kin, base_d, theta_d0, theta_k0, theta_z0, cam_nom.projection_matrix,
                                   np.array(tc["nominal_offset"]), regions, traj, g["k_p"], g["alpha_x"],
                                   cfg["sim"]["seed"], cam_nom.image_scale)
        L = {"L_d": L["L_d"] * scales.N_d, "L_k": L["L_k"] * scales.N_k, "L_z": L["L_z"] * scales.N_z}
    gains = Gains(k_p=g["k_p"], alpha_x=g["alpha_x"], alpha_r=g["alpha_r"], K_s=g["K_s"], **L)
    sim = cfg["sim"]
    ctrl_args = dict(dt=sim["dt"], qr_dd=sim["qr_dd"], qr_dd_filter_s=sim["qr_dd_filter_s"],
                     jacobian_tol=sim["jacobian_tol"], b_margin_tol=sim["b_margin_tol"],
                     reference=cfg["controller"]["reference"], T_w=cfg["controller"]["T_w"], fade_s=cc["fade_s"],
                     between_frames=cfg["controller"]["between_frames"],
                     observer_gain=cfg["controller"]["observer_gain"],
                     hold_s=(auto_hold_s(cfg["camera"]["sensor"]["rate_hz"]) if cfg["controller"]["hold_s"] == "auto"
                             else cfg["controller"]["hold_s"]),
                     latency_s=cfg["controller"]["latency_s"], torque_limit_factor=sim["torque_limit_factor"],
                     reentry_s=cfg["controller"]["reentry_s"], latency_velocity_weight=(auto_latency_weight(cfg["controller"]["latency_s"])
                                              if cfg["controller"]["latency_velocity_weight"] == "auto"
                                              else cfg["controller"]["latency_velocity_weight"]),
                     rate_limit=ad["rate_limit"], rate_conditioning=ad["rate_conditioning"],
                     image_scale=cam_nom.image_scale,
                     spread_steps=spread_steps(cfg["controller"]["spread_s"], cfg["camera"]["sensor"]["rate_hz"], sim["dt"],
                                               cfg["controller"]["observer_gain"]),
                     observer_velocity_gain=(auto_velocity_gain(cfg["controller"]["observer_gain"])
                                             if cfg["controller"]["observer_velocity_gain"] == "auto"
                                             else cfg["controller"]["observer_velocity_gain"]),
                     dead_zone=DeadZone(ad["noise_level"], ad["dead_zone"], ad["dead_zone_laws"]) if ad["noise_level"] > 0 else None)
    controller = RegionalController(known, kin, regions, box, traj, gains, theta_d0, theta_k0, theta_z0, base_d,
                                    **ctrl_args)
    controller.image_bounds = tuple(cam_nom.sensor)  # what step() accepts as a measurement (issue #16)
    if ad["projection"]:
        controller.projection = Projection(kin, theta_k0, theta_z0, controller.L_k, controller.L_z,
                                           depth_floor=ad["depth_floor"], jacobian_margin=ad["jacobian_margin"],
                                           jacobian_ceiling=ad["jacobian_ceiling"])
    if cc["seek"]:  # spec 8.5 e: the tour of flange positions the declared bounds allow
        guide = PlaneGuide(cam_nom, traj.centre, np.array([0.0, 0.0, h]), np.array([0.0, 0.0, 1.0]))
        controller.seek = Seek(seek_positions(cfg, known, make_camera), box.centre, box.half, box.mask,
                               cc["seek_speed"], cc["settle_speed"], cc["settle_s"], sim["dt"], regions, guide=guide)
    th_k, th_z = kin.parameters(cam.projection_matrix, np.array(tc["true_offset"]))
    truth = Truth(base_d.reduce_parameters(plant.dynamic_parameters()), th_k, th_z, np.array(tc["true_offset"]))
    return Setup(cfg, known, plant, cam, cam_nom, sensor, kin, regions, box, traj, gains, controller, truth,
                 q0, qd0, np.array([0.0, 0.0, h]), np.array([0.0, 0.0, 1.0]), scales, physics=physics)


def pattern_config(cfg: dict, known: RobotModel) -> dict:
    """``cfg`` with ``trajectory.pattern`` filled for ``kind = "pattern"`` (issue #18): the nominal pattern this run
    moves (:func:`nominal_pattern`), kept in the effective config with the other designed values (a run folder's
    config.toml), so that the folder rebuilds its run: the pattern is taken at the design of marker 1's path, which
    the resolved values (the box, the regions, the plane) would not give again. Called by the pre-flight
    (:func:`rfc.preflight.check`, whose config the run builds) and by :func:`build`; any other config as it is."""
    if cfg["trajectory"].get("kind") != "pattern" or cfg["trajectory"].get("pattern"):
        return cfg
    P = nominal_pattern(cfg, known).tolist()
    return dict(cfg, trajectory=dict(cfg["trajectory"], pattern=P),
                _design={**cfg.get("_design", {}), "trajectory.pattern": P})


def keep_pattern_centre(given: dict, resolved: dict) -> dict:
    """``resolved`` (the design of an m-marker config through :func:`_design_proxy`) with the user's
    ``trajectory.centre`` of ``kind = "pattern"`` put back: the design writes the proxy's centre, marker 1's x_c,
    which for ``pivot = "centroid"`` is not the path's centre, and a run folder's config.toml holding it moved the
    pattern on rebuild (the design's values, the regions and the box, are made and kept; only the key is restored)."""
    tr = given["trajectory"]
    if tr.get("kind") != "pattern" or tr.get("centre") is None:
        return resolved
    out = dict(resolved, trajectory=dict(resolved["trajectory"], centre=list(tr["centre"])))
    if "_design" in out and "trajectory.centre" in out["_design"] and "trajectory.centre" not in given.get("_design", {}):
        out["_design"] = {k: v for k, v in out["_design"].items() if k != "trajectory.centre"}
    return out


def trajectory_of(cfg: dict, known: RobotModel, trajectory=None) -> CompiledTrajectory:
    """The compiled trajectory of a config (:func:`rfc.trajectory.for_config`); for ``kind = "pattern"`` (issue #18)
    with the nominal pattern's image at rest, :func:`nominal_pattern`, from nominal knowledge only."""
    if trajectory is None and cfg["trajectory"].get("kind") == "pattern":
        given = cfg["trajectory"].get("pattern")  # a run folder's config.toml holds the one its run used
        traj = for_config(cfg, None, pattern=np.asarray(given, float) if given else nominal_pattern(cfg, known))
        _pattern_on_sensor(cfg, traj, given)
        return traj
    traj = for_config(cfg, trajectory)
    if not cfg["tool"].get("true_markers") and traj.width != 2:  # kind = "markers" / "points" on a one-marker tool
        c = np.asarray(traj.centre, float)
        raise ConfigError("trajectory", f"{traj.kind} of {traj.width // 2} feature points (x_c = "
                          f"{np.round(c, 6).tolist()})", "a trajectory of 1 feature point (2 image coordinates: a "
                          "one-point kind, setpoint, circle, ...), as the tool has 1 marker (tool.true_markers not "
                          "given); for m points give m markers in tool.true_markers and tool.nominal_markers")
    return traj


def _pattern_on_sensor(cfg: dict, traj: CompiledTrajectory, given) -> None:
    """Every marker's x_c of ``kind = "pattern"`` (the pattern at rest moved to trajectory.centre) on the nominal
    camera's sensor, else a ConfigError naming the marker and its point (before the design, whose message would
    give the pattern's reach alone)."""
    h = cfg["robot"]["plane_height"]
    cam = make_camera(cfg["camera"]["nominal"], 0.0 if h == "auto" else h, "camera.nominal")
    u0, u1, v0, v1 = (float(b) for b in cam.sensor)
    c = np.asarray(traj.centre, float).reshape(-1, 2)
    for i, (u, v) in enumerate(c):
        if not (u0 < u < u1 and v0 < v < v1):
            src = (f"trajectory.pattern's point {i + 1}, {np.round(np.asarray(given, float)[i], 4).tolist()}" if given
                   else f"the nominal image of tool.nominal_markers[{i}] at the design's reference pose")
            raise ConfigError("trajectory.pattern" if given else "tool.nominal_markers",
                              f"marker {i + 1} at x_c = {np.round(c[i], 4).tolist()} {cam.unit} ({src}, moved to "
                              f"trajectory.centre)", f"every marker's x_c on the nominal camera's sensor [{u0:g}, {u1:g}] "
                              f"x [{v0:g}, {v1:g}] {cam.unit}: "
                              + (f"correct point {i + 1} of trajectory.pattern (or leave the key out: the setup "
                                 "takes the nominal pattern's image) or move trajectory.centre" if given else
                                 "bring the markers closer together (tool.nominal_markers) or move trajectory.centre"))


def nominal_pattern(cfg: dict, known: RobotModel) -> np.ndarray:
    """The nominal pattern's image at rest (m, 2) that ``kind = "pattern"`` moves: the nominal markers
    (``tool.nominal_markers``; the nominal tip for m = 1) through the nominal camera, with the flange at the
    design's reference pose: the box centre that the design (:func:`rfc.design.resolve`, run for the pattern's
    path alone, marker 1's) gives, reached from the reference posture ``start.q_ref``. Nominal knowledge only."""
    from .design import flange_configuration, reference_q
    from .trajectory import compile_trajectory, from_config

    tc = cfg["tool"]
    P = np.array(tc["nominal_markers"] or [tc["nominal_offset"]], float)
    m = len(P)
    dummy = np.c_[np.arange(m, dtype=float), np.zeros(m)]  # any m distinct points: only the path is read here
    path = from_config(cfg["trajectory"], cfg.get("_source", ""), dummy).path
    # the design as for a start left "auto": an explicit start.q would seed the reference posture (rfc.design.reference_q)
    free = dict(cfg, start=dict(cfg["start"], q="auto"))
    rcfg, _ = resolve(free, known, make_camera, compile_trajectory(path, float(cfg["sim"]["duration"])))
    cc = rcfg["cartesian"]
    mask = [float(b) for b in cc["constrain"]]
    # the design's q_ref, never the start: a start given as start.q (a run folder's config.toml writes the designed one)
    # would seed the IK with it, and another start gave another pattern (the folder's config did not rebuild its run)
    q_ref = reference_q(known, dict(rcfg["start"], q="auto"))
    q = flange_configuration(known, np.asarray(cc["centre"], float), q_ref, mask)
    if q is None:
        raise ConfigError("cartesian.centre", cc["centre"], "a flange position the arm reaches (the reference pose of "
                          "the nominal pattern, trajectory.kind = 'pattern')")
    r, R, _, _ = known.kinematics(q)
    cam_nom = make_camera(rcfg["camera"]["nominal"], rcfg["robot"]["plane_height"], "camera.nominal")
    x, Z = cam_nom.project_each(r + P @ R.T)
    Z = np.asarray(Z, float).reshape(-1)
    if not np.all(Z > 0):
        bad = [i + 1 for i in range(m) if not Z[i] > 0]
        raise ConfigError("tool.nominal_markers", tc["nominal_markers"], "markers in front of the nominal camera at the "
                          f"design's reference pose (trajectory.kind = 'pattern'): marker{'s' if len(bad) > 1 else ''} "
                          f"{', '.join(map(str, bad))} (tool.nominal_markers[{', '.join(str(b - 1) for b in bad)}] = "
                          f"{[P[b - 1].tolist() for b in bad]} m in the flange frame) at depth "
                          f"{', '.join(f'{Z[b - 1]:.3g}' for b in bad)} m, behind the camera")
    return np.asarray(x, float).reshape(m, 2)


def _design_proxy(traj: CompiledTrajectory) -> CompiledTrajectory:
    """A one-point stand-in of an m-point trajectory for the design (rfc.design reads centre, extent, peak speed):
    marker 1's (the tip's) centre, the extent grown by the pattern's reach from it, so that the regions designed
    about it hold every marker's path and the box and the start are designed for the tip as for one point (the box
    then brings marker 1 to its x_c and, at the design's orientation, the pattern near its own)."""
    import dataclasses

    from .trajectory import PointsTrajectory, compile_trajectory

    c = np.asarray(traj.centre, float).reshape(-1, 2)
    tip = c[0]
    spread = float(np.max(np.linalg.norm(c - tip, axis=1)))
    one = compile_trajectory(PointsTrajectory((tuple(tip),)))
    hv = np.max(np.abs(c - tip), axis=0)
    return dataclasses.replace(one, kind=f"{traj.kind} (design proxy of {len(c)} points: marker 1)",
                               extent=float(traj.extent) + spread,
                               extent_hv=(float(traj.extent_hv[0] + hv[0]), float(traj.extent_hv[1] + hv[1])),
                               peak_speed=float(traj.peak_speed), periodic=traj.periodic, span=traj.span,
                               duration=traj.duration, size_key=traj.size_key, size_advice=traj.size_advice)


def _build_markers(cfg: dict, known: RobotModel, traj: CompiledTrajectory, m: int) -> Setup:
    """:func:`build` for m > 1 markers (issue #18; rfc.markers): the design (every "auto") for the pattern's
    centroid (:func:`_design_proxy`), the true plant with the true tip (marker 1), a :class:`rfc.sensor.MarkerSensor`,
    the stacked regressors and :class:`rfc.markers.MarkerController`. What the stacked law does not support is a
    ConfigError (rfc.markers.unsupported)."""
    from .markers import MarkerController, MarkerProjection, MarkerRegressors, marker_gain_scales, unsupported
    from .sensor import MarkerSensor

    unsupported(cfg)
    if 2 * m > known.nv:  # before the design: Ĵ⁺ = Ĵᵀ(ĴĴᵀ)⁻¹ needs 2m <= n (2m < n: rfc.redundancy's posture term)
        raise ConfigError("tool.true_markers", f"{m} markers", f"at most n/2 = {known.nv // 2} markers on this "
                          f"{known.nv}-joint arm (2m <= n: the stacked law's Ĵ⁺ = Ĵᵀ(ĴĴᵀ)⁻¹; with 2m > n Ĵ has more rows "
                          "than joints and the least-squares form is not implemented): remove markers")
    if traj.width != 2 * m:
        raise ConfigError("trajectory", f"{traj.kind} of width {traj.width}", f"a trajectory of {m} feature points "
                          f"(2m = {2 * m} image coordinates: kind = \"points\" or a Python object of width {2 * m}), as "
                          f"tool.true_markers has {m} markers")
    given = cfg
    cfg, _ = resolve(cfg, known, make_camera, _design_proxy(traj))
    cfg = keep_pattern_centre(given, cfg)

    tc = cfg["tool"]
    plant_xml = attach_tool(known.urdf_xml, np.array(tc["true_offset"]), parent=known.model.frames[known.flange_id].name,
                            mass=tc["true_mass"])
    plant = RobotModel.from_urdf(plant_xml, "tool_tip", package_dirs=known.package_dirs or None,
                                 lock_joints=known.locked_joints)
    physics = make_plant(cfg, plant)
    n = known.nv
    sc = cfg["start"]
    q0 = start_q(known, sc["q"])
    qd0 = np.array(sc["qd"] or [0.0] * n, float)
    if qd0.shape != (n,):
        raise ConfigError("start.qd", sc["qd"], f"{n} joint velocities (rad/s), or []")
    h = cfg["robot"]["plane_height"]
    cam = make_camera(cfg["camera"]["true"], h, "camera.true")
    cam_nom = make_camera(cfg["camera"]["nominal"], h, "camera.nominal")
    s = cfg["camera"]["sensor"]
    try:
        sensor = MarkerSensor(cam, m, rate_hz=s["rate_hz"], noise_std=s["noise_std"], seed=cfg["sim"]["seed"],
                              velocity=s["velocity"], velocity_filter_s=s["velocity_filter_s"],
                              latency_s=s["latency_s"], dropout_p=s["dropout_p"],
                              dropout_burst_s=s["dropout_burst_s"], occluders=s["occluders"])
    except ConfigError as exc:
        raise ConfigError(f"camera.sensor.{exc.key}", exc.value, exc.allowed) from None
    g = cfg["gains"]
    rg = cfg["regions"]
    regions = ImageRegions(rg["x_E"], rg["a"], rg["n_E"], rg["kappa"], rg["xb_plus"], rg["xb_minus"],
                           N=rg["N"], k_xE=g["k_xE"], k_T=g["k_T"], delta=rg["delta"])
    c = np.asarray(traj.centre, float).reshape(-1, 2)
    for a, xa in enumerate(c):  # every marker's set-point inside the reference region κ a (w > 0 there)
        f = float(np.sum(np.abs((xa - regions.x_E) / (regions.kappa * regions.a)) ** regions.n_E) - 1.0)
        if not f < 0.0:
            raise ConfigError("trajectory", f"marker {a + 1} at {xa.tolist()}", "every marker's x_c inside the "
                              f"reference region (x_E = {regions.x_E.tolist()}, kappa a = "
                              f"{(regions.kappa * regions.a).tolist()}): move the pattern or widen regions.a")
    cc = cfg["cartesian"]
    box = CartesianBox(cc["centre"], cc["half_width"], [float(b) for b in cc["constrain"]], N=rg["N"],
                       potential_kind=cc["potential"], saturation=cc["saturation_m"])
    seed = cfg["sim"]["seed"]
    kin = MarkerRegressors(known, m, image_range=(min(cam_nom.sensor), max(cam_nom.sensor)), seed=seed)
    base_d = known.base_dynamics(seed=seed)
    theta_d0 = base_d.reduce_parameters(known.dynamic_parameters() * cfg["dynamics"]["nominal_scale"])
    nominal = np.array(tc["nominal_markers"], float)
    theta_k0, theta_z0 = kin.parameters(cam_nom.projection_matrix, nominal)
    ad = cfg["adaptation"]
    L = {key: g[key] for key in ("L_d", "L_k", "L_z")}
    scales = None
    if ad["form"] == "scaled":
        for key in L:
            if not isinstance(L[key], (int, float)) or L[key] < 0:
                raise ConfigError(f"gains.{key}", L[key], "with adaptation.form = 'scaled', one rate gamma >= 0 (1/s)")
        scales = marker_gain_scales(known, kin, base_d, theta_d0, theta_k0, theta_z0, cam_nom.projection_matrix,
                                    nominal, regions, traj, g["k_p"], g["alpha_x"], seed=seed,
                                    image_scale=cam_nom.image_scale)
        L = {"L_d": L["L_d"] * scales.N_d, "L_k": L["L_k"] * scales.N_k, "L_z": L["L_z"] * scales.N_z}
    gains = Gains(k_p=g["k_p"], alpha_x=g["alpha_x"], alpha_r=g["alpha_r"], K_s=g["K_s"], **L)
    sim = cfg["sim"]
    controller = MarkerController(known, kin, regions, box, traj, gains, theta_d0, theta_k0, theta_z0, base_d,
                                  dt=sim["dt"], qr_dd_filter_s=sim["qr_dd_filter_s"], jacobian_tol=sim["jacobian_tol"],
                                  T_w=cfg["controller"]["T_w"], fade_s=cc["fade_s"],
                                  torque_limit_factor=sim["torque_limit_factor"],
                                  null_space_gain=cfg["controller"]["null_space_gain"],
                                  null_space_margin=cfg["controller"]["null_space_margin"],
                                  null_space_band=cfg["controller"]["null_space_band"])
    if ad["projection"]:
        controller.projection = MarkerProjection(theta_k0, theta_z0, controller.L_k, controller.L_z,
                                                 depth_floor=ad["depth_floor"], jacobian_margin=ad["jacobian_margin"],
                                                 stacked_margin=(None if ad["stacked_margin"] == "auto"
                                                                 else ad["stacked_margin"]))
    controller.set_mirror_guard(ad["mirror_guard"])  # issue #18 (0: off; refused for m < 3)
    if g["weak_gain"] != 0:  # issue #18: the weak-direction metric, nominal knowledge only (rfc.markers.weak_gain_design)
        from .markers import weak_gain_design

        wd = weak_gain_design(cfg, known, kin, cam_nom, theta_k0, theta_z0)
        controller.set_weak_gain(wd["beta"], wd["lambda"], g["weak_basis"], g["weak_activation"])  # chatter20
    th_k, th_z = kin.parameters(cam.projection_matrix, np.array(tc["true_markers"], float))
    truth = Truth(base_d.reduce_parameters(plant.dynamic_parameters()), th_k, th_z, np.array(tc["true_offset"]))
    return Setup(cfg, known, plant, cam, cam_nom, sensor, kin, regions, box, traj, gains, controller, truth,
                 q0, qd0, np.array([0.0, 0.0, h]), np.array([0.0, 0.0, 1.0]), scales, physics=physics, markers=m)
