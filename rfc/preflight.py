"""The pre-flight (issue #7, item 2): check a design statically before simulating it.

:func:`check` resolves the config's ``"auto"`` values (:func:`rfc.design.resolve`) and
checks, from nominal knowledge and the declared ``[uncertainty]`` bounds only (never
the truth), over the whole box and every hypothesis of the bounds
(:func:`rfc.design.tool_hypotheses` × :func:`rfc.design.camera_hypotheses`), not only
over the states a run happens to visit:

========== =========== ==============================================================
check      if it fails what it checks
========== =========== ==============================================================
sensor     infeasible  the external region lies on the sensor, the trajectory circle in
                       the reference region, the task region's boundaries on the sensor
P0, P1     infeasible  reference ⊂ task ⊂ external for every x_d of the trajectory
P5         infeasible  N, n_E even, 0 < κ < 1, every gain > 0, K_s positive definite
euler      infeasible  dt λ_max(M̂⁻¹ K_s) < 2 over the box and at the start (explicit
                       Euler of the damping term); a warning above 1
det_B      warning     with ``controller.reference = "paper"``: min det B = 1 − cᵀ S x_v
                       over the transition band and the circle stays > sim.b_margin_tol
                       (a warning: the guard stops a run only if its path goes there)
view       infeasible  the nominal camera sees the middle tool's tip with the flange at
                       the box centre
start      warning     the start's nominal tip is outside the nominal view, and for
                       every hypothesis (else the reach into the view is not exercised)
P4         infeasible  the nominal depth Ẑ > 0 and Ĵ₀ of full rank over the box
P3         warning     the flange in the box puts the tip inside the external region,
                       for every hypothesis and box point
P2         warning     the reference region is reached only with the flange in its box,
                       for every hypothesis (the fade makes P2 unnecessary after T_c)
seek       warning     the hypotheses whose tip is outside the reference region with the
                       flange settled where it arrives from the start: these need the
                       seek (spec 8.5 e)
latency    warning     camera.sensor.latency_s > 0 is declared to the controller
                       (controller.latency_s > 0); undeclared it is not compensated;
           warning     camera.sensor.latency_s ≤ 0.1 s, the largest measured
                       (docs/reliability.md)
           infeasible  camera.sensor.latency_s < sim.duration (else no frame arrives)
occluders  infeasible  camera.sensor.occluders do not cover the whole sensor for the
                       whole run (a warning, with the spans, when they do for a part)
size       infeasible  a moving trajectory's extent max|x_v| ≥ :func:`min_adaptive_extent`
                       (0.04 V) while gains.L_k > 0: smaller, the kinematic law's slow
                       transient wanders more than 0.25 × its extent (issue #16 item 5)
occl_path  warning     no occluder lies on the desired path x_d (which one, the fraction
                       of a period inside it; a tip held there stalls)
torque     warning     the first step's commanded torque (the controller, built from the
                       nominal knowledge, at the start without a measurement) is within
                       sim.torque_limit_factor x the effort limit (else the run stops at
                       t = 0 with an empty log)
========== =========== ==============================================================

With m > 1 markers (issue #18) the checks above are marker 1's on the design's one-point stand-in,
and :func:`per_marker` adds each marker's own lines, "<check> (marker i)", from the nominal markers:

========== =========== ==============================================================
path       infeasible  marker i's x_d (every w, its span) inside the reference region
P0, P1     infeasible  its task region inside the external region / holding the
                       reference region, for every x_d of marker i
view       infeasible  the nominal camera sees marker i with the flange at the box centre
start      warning     marker i starts outside the nominal view
P4         infeasible  its depth > 0 over the box for the nominal camera and every
                       camera hypothesis, and its rows Ĵ₀,i of full rank over the box
P3         warning     the flange in its box puts marker i inside the external region,
                       for every box point × camera hypothesis
P4         infeasible  "P4 (markers)": the stacked Ĵ₀ (2m × n) of full rank at the
                       design's pose; a warning when it loses rank elsewhere in the box
========== =========== ==============================================================

Before anything is designed, ``[plant]`` is checked against ``sim.plant`` by the same
function :func:`rfc.plants.make_plant` uses (:func:`rfc.plants.plant_values`): the same
ConfigError from ``rfc check`` as from ``rfc run``.

An infeasible check stops ``rfc run`` and every sweep run before simulating, with
:class:`rfc.errors.InfeasibleError` naming the numbers and one change that fixes it;
warnings go into the run's summary (``preflight``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from . import design
from .errors import ConfigError, InfeasibleError
from .regions import _superellipse_axis


@dataclass
class Finding:
    check: str
    level: str  # "ok", "warning", "infeasible"
    message: str
    fix: str = ""


@dataclass
class Report:
    """The pre-flight's findings and the config it resolved."""

    cfg: dict
    designed: dict
    findings: list[Finding] = field(default_factory=list)
    trajectory: object = None  # the compiled trajectory (rfc.trajectory.CompiledTrajectory)

    def add(self, check, level, message, fix=""):
        self.findings.append(Finding(check, level, message, fix))

    @property
    def infeasible(self) -> list[Finding]:
        return [f for f in self.findings if f.level == "infeasible"]

    @property
    def warnings(self) -> list[Finding]:
        return [f for f in self.findings if f.level == "warning"]

    def summary(self) -> dict:
        """For the run's summary: the warnings and what was designed."""
        return {"infeasible": [f"{f.check}: {f.message}" for f in self.infeasible],
                "trajectory": self.trajectory.summary() if self.trajectory is not None else None,
                "warnings": [f"{f.check}: {f.message}" for f in self.warnings],
                "designed": sorted(self.designed)}

    def text(self) -> str:
        mark = {"ok": "ok  ", "warning": "warn", "infeasible": "FAIL"}
        lines = []
        for f in self.findings:
            lines.append(f"  [{mark[f.level]}] {f.check}: {sentence(f.message)}" + (f" Fix: {f.fix}" if f.fix else ""))
        return "\n".join(lines)

    def raise_if_infeasible(self) -> None:
        bad = self.infeasible
        if bad:
            raise InfeasibleError([(f.check, f.message, f.fix) for f in bad])


def _trajectory(rep, traj, unit="V", proxy=None) -> None:
    """The kernel's table of the trajectory (rfc.trajectory): its fit error, extent, speed and span, in the
    nominal camera's image unit ``unit`` (V or px). ``proxy``: for m > 1 markers, the one-point stand-in the design
    was made for (rfc.setup._design_proxy), named after the task's own numbers."""
    span = (f"period {traj.span:.4g} s" if traj.periodic else f"open-ended (neither a period nor a duration): over "
            f"the run's {traj.span:.4g} s" if traj.open_ended else f"duration {traj.span:.4g} s, then its end held")
    segs = traj.n_segments
    m = len(traj.centre) // 2
    what = f"{traj.kind} of {m} points" if m > 1 else traj.kind
    rep.add("trajectory", "ok", f"{what}: {span}, last period {traj.period:.4g} s; extent max|x_v| "
            f"{traj.extent:.4g} {unit}, peak speed max|x_v'| {traj.peak_speed:.4g} {unit}/s"
            f"{' (of any marker)' if m > 1 else ''}; the kernel's table ({segs} quintic segment{'s' if segs != 1 else ''}) "
            f"fits it to {traj.fit_error:.2e} {unit} (its derivative to {traj.fit_error_rate:.2e} {unit}/s)"
            + ("" if proxy is None else f"; the design (regions, box, start) and the checks below without a marker are "
               f"made for marker 1 alone, at its x_c {_fmt(proxy.centre[:2])} {unit} with the extent grown by the "
               f"pattern's reach from it to {proxy.extent:.4g} {unit}"))


def min_adaptive_extent(image_scale: float = 1.0) -> float:
    """The smallest extent max|x_v| (image units) of a moving trajectory the pre-flight accepts with the kinematic
    law on (gains.L_k > 0): TRACKED_RMS / TRACKED_FRACTION = 0.04 V × the image scale, the extent below which
    "tracked" asks for less than the absolute 0.01 V (rfc.outcome). Below it the law (30) on the paper's SCARA
    makes the tip wander by 0.0075-0.0088 V RMS (radius 0.005-0.02 V, docs/reliability.md), more than
    TRACKED_FRACTION × the radius: no design here shows such a circle tracked."""
    from .outcome import TRACKED_FRACTION, TRACKED_RMS

    return TRACKED_RMS / TRACKED_FRACTION * float(image_scale)


def trajectory_size(rep, traj, gains, cam) -> None:
    """Issue #16 item 5: a moving trajectory smaller than :func:`min_adaptive_extent` with the kinematic law on
    is refused (infeasible), with the reason and the fixes; a set-point (extent 0) and any size with
    gains.L_k = 0 pass."""
    ext = float(getattr(traj, "extent", 0.0) or 0.0)
    L_k = np.asarray(gains["L_k"], float)
    unit, scale = str(getattr(cam, "unit", "V")), float(getattr(cam, "image_scale", 1.0))
    e_min = min_adaptive_extent(scale)
    if not ext > 0.0:
        rep.add("size", "ok", "a set-point (extent 0): judged by the absolute RMS bound")
        return
    if ext >= e_min or not np.any(L_k > 0.0):
        rep.add("size", "ok", f"extent max|x_v| {ext:.3g} {unit}" + (
            f" >= {e_min:.3g} {unit}" if ext >= e_min else ", with the kinematic law off (gains.L_k = 0)"))
        return
    from .outcome import TRACKED_FRACTION

    size = "trajectory.radius" if traj.kind == "circle" else getattr(traj, "size_key", "trajectory")
    rep.add("size", "infeasible", f"{size}: the trajectory's extent max|x_v| = {ext:.3g} {unit} is below "
            f"{e_min:.3g} {unit}: with the kinematic law on (gains.L_k > 0) its estimates wander on so small a "
            f"motion and move the tip by about 0.008 V RMS (measured on the paper's SCARA at radius 0.005-0.02 V), "
            f"more than the {TRACKED_FRACTION:g} × extent a run must reach to be tracked, so the tip would not "
            "follow it",
            f"{size} for an extent of at least {e_min:.3g} {unit}, a set-point (extent 0), or gains.L_k = 0 (no "
            "kinematic adaptation: a circle of radius 0.01 V then tracks to 3.5e-5 V)")


def _fmt(v, d=3):
    return np.round(np.asarray(v, float), d).tolist()


def check(cfg: dict, trajectory=None) -> Report:
    """Every check of the module docstring on a validated config (never reads the truth).

    ``trajectory``: a Python trajectory used instead of ``[trajectory]`` (:func:`rfc.trajectory.for_config`);
    the report keeps the compiled one (``report.trajectory``) for :func:`rfc.setup.build`."""
    from .regions import CartesianBox, ImageRegions
    from .setup import known_arm, make_camera

    known = known_arm(cfg)
    _plant(cfg, known)
    from .setup import keep_pattern_centre, pattern_config, trajectory_of

    if trajectory is None:  # kind = "pattern": the nominal pattern kept in the config the run builds (and saves)
        cfg = pattern_config(cfg, known)
    traj = trajectory_of(cfg, known, trajectory)  # kind = "pattern": with the nominal pattern's image
    full = traj
    m = len(cfg["tool"]["true_markers"]) or 1
    if m > 1:  # issue #18: the checks below are marker 1's (the tip's), the design's proxy (rfc.setup._design_proxy)
        from .markers import unsupported
        from .setup import _design_proxy

        unsupported(cfg)
        if 2 * m > known.nv:
            raise ConfigError("tool.true_markers", f"{m} markers", f"at most n/2 = {known.nv // 2} markers on this "
                              f"{known.nv}-joint arm (2m <= n; the null-space form is not implemented)")
        if traj.width != 2 * m:
            raise ConfigError("trajectory", f"{traj.kind} of width {traj.width}", f"a trajectory of {m} feature points "
                              f"(2m = {2 * m} image coordinates), as tool.true_markers has {m} markers")
        traj = _design_proxy(traj)
    rcfg, designed = design.resolve(cfg, known, make_camera, traj)
    rcfg = keep_pattern_centre(cfg, rcfg)  # the design's proxy centre (marker 1's) not written over the user's
    designed = {k: v for k, v in designed.items() if k != "trajectory.centre" or k in rcfg.get("_design", {})}
    rep = Report(rcfg, designed)
    rep.trajectory = full
    if m > 1:
        rep.add("markers", "warning", f"{m} markers (the stacked law, rfc/markers.py): the checks below without a marker "
                "are marker 1's (the tip's), with the regions grown by the pattern's reach (the design's stand-in); "
                "each marker's own are the lines '(marker i)': path, P0, P1, view, start, P4, P3, and 'P4 (markers)', "
                "'P4 (path)', 'posture' the stacked ones (P2 is the tip's: the clock, the fade and the box follow "
                "marker 1; the seek is off, cartesian.seek = false, for m > 1); a marker counts as seen when measured and "
                "acts only inside the external region, so V̇ = −D holds with any subset seen while each unseen marker's "
                "true image is outside the external region; not covered: a marker lost (occluded, dropped) inside it "
                "(docs/theory.md, \"m feature points\")", "")
    nom = design._nominal_view(rcfg)
    rc, cc, rg, g, tr, st = (nom["robot"], nom["cartesian"], nom["regions"], nom["gains"], nom["trajectory"],
                             nom["start"])
    unc = nom["uncertainty"]
    h = rc["plane_height"]
    plane_point, plane_normal = np.array([0.0, 0.0, h]), np.array([0.0, 0.0, 1.0])
    cam_nom = make_camera(nom["camera"]["nominal"], h, "camera.nominal")
    _trajectory(rep, full, cam_nom.unit, traj if m > 1 else None)  # the task's own numbers (m > 1: not the proxy's)
    mask = [float(b) for b in cc["constrain"]]
    p_nom = np.asarray(nom["tool"]["nominal_offset"], float)
    sensor = cam_nom.sensor
    regions = ImageRegions(rg["x_E"], rg["a"], rg["n_E"], rg["kappa"], rg["xb_plus"], rg["xb_minus"], N=rg["N"],
                           k_xE=g["k_xE"], k_T=g["k_T"], delta=rg["delta"])
    box = CartesianBox(cc["centre"], cc["half_width"], mask, N=rg["N"], potential_kind=cc["potential"],
                       saturation=cc["saturation_m"])
    _bounds(rep, cfg, designed, unc)
    _ceiling(rep, cfg, rcfg)
    _sensor_checks(rep, regions, traj, sensor, cam_nom.unit)
    _p5(rep, rg, g, known.nv)
    _latency_declared(rep, cfg, cam_nom)
    _faults(rep, cfg, sensor, cam_nom.unit, traj)
    trajectory_size(rep, traj, g, cam_nom)
    q_ref = design.reference_q(known, st)
    q_c = design.flange_configuration(known, box.centre, q_ref, mask)
    q0 = known.q_from_angles(st["q"], "start.q")  # one angle per joint -> Pinocchio's q
    configs = design.box_configurations(known, box.centre, box.half, mask, q_c) + [q0]
    n_grid = 5 ** int(sum(np.asarray(mask) > 0))
    for level, msg, fix in design.workspace_findings(known, h, box.centre, box.half, mask, len(configs) - 1, n_grid):
        rep.add("workspace", level, msg, fix)
    if not any(f.check == "workspace" for f in rep.findings):
        rep.add("workspace", "ok", "the motion plane and the box lie above the arm's mounting surface, clear of its "
                "base, inside its reach")
    if known.missing_meshes:
        rep.add("meshes", "warning", f"{len(known.missing_meshes)} mesh file(s) of the URDF are not found "
                f"(e.g. {known.missing_meshes[0]}; package_dirs = {known.package_dirs}): the 3-D scene is drawn "
                "without them", "put the URDF's packages on ROS_PACKAGE_PATH, or keep the URDF inside its package")
    _euler(rep, known, configs, g["K_s"], nom["dynamics"]["nominal_scale"], nom["sim"]["dt"])
    if nom["controller"]["reference"] == "paper":
        _det_b(rep, regions, traj, cfg["sim"]["b_margin_tol"])
    cameras_t = design.camera_hypotheses(nom["camera"]["nominal"], unc)
    cameras = [make_camera(c, h, "camera.nominal") for c in cameras_t]
    tools = design.tool_hypotheses(p_nom, unc)
    # the view: the middle tool at the box centre, nominal camera
    tip_c = design.tip_position(known, q_c, design.middle_tool(p_nom, unc))
    xc_img = cam_nom.measure(tip_c)
    if xc_img is None:
        x_img, _ = cam_nom.project(tip_c)
        rep.add("view", "infeasible", f"the nominal camera does not see the box: with the flange at the box centre "
                f"{_fmt(box.centre)} m the tool tip {_fmt(tip_c)} m images at {_fmt(x_img)} {cam_nom.unit} "
                f"(sensor {list(sensor)} {cam_nom.unit})",
                "set cartesian.centre = \"auto\" (or move it under the camera), or check camera.nominal.target")
    else:
        rep.add("view", "ok", f"the nominal camera sees the tip with the flange at the box centre (at {_fmt(xc_img)} "
                f"{cam_nom.unit})")
    # the start
    tip0 = design.tip_position(known, q0, p_nom)
    d0 = cam_nom.distance_outside_footprint(tip0, plane_point, plane_normal)
    if d0 <= 0:
        rep.add("start", "warning", f"the start is inside the nominal view: its nominal tip {_fmt(tip0)} m is "
                f"{-d0:.3g} m inside the footprint, so the run does not exercise the reach into the view "
                "(start.q = \"auto\" with start.outside_m > 0 starts outside)")
    else:
        tips0 = [design.tip_position(known, q0, p) for p in tools]
        seen_by = sum(cam.sees(tip) for cam in cameras for tip in tips0)
        n_h = len(cameras) * len(tools)
        # how far outside each hypothesis's own view its tip starts (negative: inside)
        dists = [d for cam in cameras for d in map(design.FootprintDistance(cam, plane_point, plane_normal), tips0)]
        spread = f"; over the hypotheses {min(dists):.3g} to {max(dists):.3g} m outside their views"
        if seen_by:
            rep.add("start", "warning", f"the start's nominal tip is {d0:.3g} m outside the nominal view, but "
                    f"{seen_by} of {n_h} hypotheses of the bounds would see the tip from the start" + spread)
        else:
            rep.add("start", "ok", f"the start's nominal tip is {d0:.3g} m outside the nominal view, and outside "
                    f"it for all {n_h} hypotheses of the bounds" + spread)
    _p4(rep, nom, known, configs, cam_nom)
    _p3(rep, known, configs[:-1], tools, cameras, regions)
    _p2(rep, known, tools, cameras, regions, box, plane_point, plane_normal, q_c, mask)
    _seek(rep, known, q0, q_c, box, tools, cameras, cameras_t, regions, cc["seek"], mask)
    if m > 1:
        per_marker(rep, known, np.asarray(rcfg["tool"]["nominal_markers"], float), full, regions, cam_nom, cameras,
                   q_c, q0, configs[:-1], float(nom["sim"]["jacobian_tol"]))
        along_path(rep, nom, known, np.asarray(rcfg["tool"]["nominal_markers"], float), full, cam_nom, q_c)
        reach_pattern(rep, known, np.asarray(rcfg["tool"]["nominal_markers"], float), full, cam_nom, cameras,
                      box.centre, mask, design.reference_q(known, dict(st, q="auto")), unc)
    _name_the_table(rep, unc, designed)
    _first_torque(rep)
    return rep


def _first_torque(rep) -> None:
    """The first step's commanded torque, predicted by the controller itself (built from the nominal knowledge
    only; the truth the setup also holds is not used) at the start (q0, q̇0) without a measurement, against
    ``sim.torque_limit_factor`` x the URDF's effort limit: above it the run will stop at t = 0 with an empty
    log (issue #16). A warning, not a refusal: the run's own guard then ends it as ``torque_limit``, which a
    user may mean to test (tests/test_outcome.py makes that outcome so). Skipped with m > 1 markers, or when the setup cannot be built (other findings say why)."""
    cfg = rep.cfg
    factor = float(cfg["sim"]["torque_limit_factor"])
    if factor <= 0 or rep.infeasible or len(cfg["tool"].get("true_markers") or []) > 1:
        return
    import copy

    from .errors import RfcError
    from .setup import build

    c = copy.deepcopy(cfg)
    c["sim"]["torque_limit_factor"] = 0.0  # the guard off: the torque itself, not the refusal
    try:
        s = build(c, rep.trajectory)
        ctrl = s.controller
        ctrl.reset()
        tau = np.array(ctrl.step(0.0, s.q0.copy(), s.qd0.copy(), None), float)
    except (RfcError, ValueError, RuntimeError):
        return
    eff = np.asarray(s.known.effort_limit, float)
    frac = np.abs(tau) / eff
    i = int(np.argmax(frac))
    need = float(frac[i])
    msg = (f"the first step's commanded torque (the controller at the start, without a measurement) is "
           f"{_fmt(tau)} N m: joint {i + 1} at {need:.3g} x its URDF effort limit {eff[i]:.4g} N m, against "
           f"sim.torque_limit_factor = {factor:g}")
    if need > factor:
        rep.add("torque", "warning", msg + ": the run will stop at t = 0 (outcome torque_limit) with an empty log",
                f"raise sim.torque_limit_factor above {need:.3g} (the first step's; later steps may need more: the "
                "default is 4, 0 turns the guard off), or lower gains.K_s or start nearer the view")
    else:
        rep.add("torque", "ok", msg)


def _plant(cfg, known) -> None:
    """The simulated plant ``sim.plant`` can be built (what :func:`rfc.plants.make_plant` refuses at build,
    refused here before anything is designed or simulated: ``rfc check`` and ``rfc run`` agree)."""
    from .errors import ConfigError
    from .plants import mujoco_available, plant_values

    plant_values(cfg, known.nv)  # the [plant] keys against sim.plant: the same validation as make_plant
    if cfg["sim"]["plant"] != "mujoco":
        return
    if not mujoco_available():
        raise ConfigError("sim.plant", "mujoco", "\"pinocchio\", or \"mujoco\" once the optional extra is installed: "
                          "pip install \"regional-feedback-control[mujoco]\" (import mujoco failed)")
    if known.nq != known.nv:
        raise ConfigError("sim.plant", "mujoco", f"\"pinocchio\" for this arm: the MuJoCo plant needs one coordinate "
                          f"per joint, and this arm has nq = {known.nq}, nv = {known.nv} (continuous joints)")


def _name_the_table(rep, unc, designed) -> None:
    """Every "hypotheses" of a finding names where they come from (issue #17: "1 of 1 hypotheses of the
    bounds" with no table written): the declared ``[uncertainty]`` bounds, the default bounds about the
    nominal values that the design filled in for the keys left out (issue #16), or, with every bound
    ``[]``, the nominal tool and camera alone."""
    import re

    defaulted = any(k.startswith("uncertainty.") for k in designed)
    declared = any(bool(v) for v in unc.values())
    src = ("hypotheses of the [uncertainty] bounds (some or all of them the defaults about the nominal values)"
           if defaulted else "hypotheses of the [uncertainty] bounds" if declared else
           "hypotheses (every [uncertainty] bound is []: the nominal tool and camera alone)")
    for f in rep.findings:
        f.message = re.sub(r"hypotheses( of the bounds)?(?! \(| of the \[)", src, f.message)


_BOUND_UNITS = {"tool_length_m": " m", "tool_angle_deg": "°", "camera_tilt_deg": "°", "camera_roll_deg": "°",
                "camera_height_m": " m", "camera_focal_scale": "", "camera_target_x_m": " m", "camera_target_y_m": " m"}


def _bound_text(key, v) -> str:
    kind, size = design.DEFAULT_BOUNDS[key]
    how = {"scale": f"nominal ± {size:.0%}", "plus": f"nominal ± {size:g}{_BOUND_UNITS[key]}",
           "tilt": f"the nominal tilt ± {size:g}°, at least 0"}[kind]
    if not v:
        return f"{key} = [] (no nominal value to bound about: the nominal tool has no part in the flange's x–y plane)"
    return f"{key} = [{v[0]:.4g}, {v[1]:.4g}]{_BOUND_UNITS[key]} ({how})"


def _bounds(rep, cfg, designed, unc):
    """Which ``[uncertainty]`` bounds are declared and which are the defaults of :data:`rfc.design.DEFAULT_BOUNDS`
    (issue #16): the design, the pre-flight and the seek use them alike."""
    defaulted = [k for k in design.DEFAULT_BOUNDS if f"uncertainty.{k}" in designed]
    if not defaulted:
        known = [k for k in design.DEFAULT_BOUNDS if not unc[k]]
        rep.add("bounds", "ok", "every [uncertainty] bound is declared" + (
            f" (taken as known exactly, []: {', '.join(known)})" if known else ""))
        return
    what = "absent" if len(defaulted) == len(design.DEFAULT_BOUNDS) else "partly absent"
    rep.add("bounds", "warning", f"[uncertainty] {what}: default bounds about the nominal values: "
            + "; ".join(_bound_text(k, unc[k]) for k in defaulted)
            + ". The design, the pre-flight and the seek use them",
            "declare the [uncertainty] table (a bound [low, high] per unknown, [] for one known exactly)")


def _ceiling(rep, cfg, rcfg) -> None:
    """The Jacobian projection's ceiling E (``adaptation.jacobian_ceiling``): its value and where it came from
    (issue #16: "auto" from the bounds' hypotheses, :func:`rfc.design.jacobian_ceiling`, or the config's number)."""
    ad = rcfg["adaptation"]
    E = ad["jacobian_ceiling"]
    if not ad["projection"]:
        rep.add("ceiling", "ok", "adaptation.projection = false: no Jacobian projection, so no ceiling")
        return
    if cfg["adaptation"]["jacobian_ceiling"] == "auto":
        why = rcfg.get("_design_notes", {}).get("adaptation.jacobian_ceiling", "designed from the bounds")
        if E > 0:
            rep.add("ceiling", "ok", f"adaptation.jacobian_ceiling = {E:.4g} (auto: {why}): the projection keeps "
                    f"{ad['jacobian_margin']:g} <= λ(sym(Ĵ Ĵ₀⁺)) <= {E:.4g}")
        else:
            rep.add("ceiling", "ok", f"adaptation.jacobian_ceiling = 0, no ceiling (auto: {why}); the projection keeps "
                    f"λ_min(sym(Ĵ Ĵ₀⁺)) >= {ad['jacobian_margin']:g} only",
                    "give adaptation.jacobian_ceiling a number (> adaptation.jacobian_margin) if the true image "
                    "Jacobian is known to be at most that multiple of the nominal")
        return
    rep.add("ceiling", "ok", f"adaptation.jacobian_ceiling = {E:g} (given in the config" +
            ("; 0: no ceiling)" if E == 0 else f"): the projection keeps {ad['jacobian_margin']:g} <= "
             f"λ(sym(Ĵ Ĵ₀⁺)) <= {E:g}"))


def _sensor_checks(rep, regions, traj, sensor, unit="V"):
    """The regions and the trajectory on the sensor; image quantities in the nominal camera's ``unit``."""
    u0, u1, v0, v1 = sensor
    lo, hi = regions.x_E - regions.a, regions.x_E + regions.a
    if lo[0] < u0 or hi[0] > u1 or lo[1] < v0 or hi[1] > v1:
        rep.add("sensor", "infeasible", f"the external region x_E ± a = {_fmt(lo)}..{_fmt(hi)} {unit} leaves the sensor "
                f"[{u0:g}, {u1:g}] × [{v0:g}, {v1:g}] {unit}", "set regions.x_E, regions.a, xb_plus and xb_minus to \"auto\"")
        return
    ref = regions.kappa * regions.a
    eh, ev = traj.extent_hv  # max |x_v| per image coordinate (a circle's radius)
    worst = max(abs(traj.centre[0] - regions.x_E[0]) + eh - ref[0],
                abs(traj.centre[1] - regions.x_E[1]) + ev - ref[1])
    if worst >= 0 or max(regions.f_Er(p) for p in traj.sample(np.linspace(0, traj.span, 64))) >= 0:
        rep.add("sensor", "infeasible", f"the trajectory (centre {_fmt(traj.centre)} {unit}, extent {traj.extent:g} {unit}) leaves "
                f"the reference region x_E ± κ a = {_fmt(regions.x_E - ref)}..{_fmt(regions.x_E + ref)} {unit}",
                f"shrink {traj.size_key} (its extent below {max(0.0, traj.extent - worst):.3g} {unit}) or set the regions "
                "to \"auto\"")
        return
    bp, bm = regions.xb_plus, regions.xb_minus
    if bm[0] < u0 or bp[0] > u1 or bm[1] < v0 or bp[1] > v1:
        rep.add("sensor", "infeasible", f"the task boundaries {_fmt(bm)}..{_fmt(bp)} {unit} leave the sensor",
                "set regions.xb_plus and regions.xb_minus to \"auto\"")
        return
    from .monitor import static_region_preconditions

    p0, p1 = static_region_preconditions(regions, traj)
    for name, ok, what in (("P0", p0, "the task region lies inside the external region"),
                           ("P1", p1, "the reference region lies inside the task region")):
        rep.add(name, "ok" if ok else "infeasible", what + (" for every x_d" if ok else " fails for some x_d"),
                "" if ok else "set regions.xb_plus, regions.xb_minus (and a) to \"auto\"")
    rep.add("sensor", "ok", "the regions, the trajectory and its task region fit on the sensor")


def _p5(rep, rg, g, n):
    zero = [k for k in ("alpha_x", "alpha_r") if not g[k] > 0]  # allowed: the image-only / Cartesian-only variants
    bad = [k for k in ("k_p", "k_xE", "k_T") if not g[k] > 0]
    K = np.asarray(g["K_s"], float)
    K = K * np.eye(n) if K.ndim == 0 else (np.diag(K) if K.ndim == 1 else K)
    if K.shape != (n, n) or np.linalg.eigvalsh(0.5 * (K + K.T)).min() <= 0:
        bad.append("K_s")
    if bad:
        rep.add("P5", "infeasible", "gains not > 0 (or not positive definite): " + ", ".join(f"gains.{k}" for k in bad),
                "give each a positive value (K_s may be \"auto\")")
    elif zero:
        rep.add("P5", "warning", "the proof needs every gain > 0, and " + ", ".join(f"gains.{k}" for k in zero)
                + " = 0: a variant of the method (alpha_r = 0: nothing pulls a tip outside the view into it)")
    else:
        rep.add("P5", "ok", "N, n_E even, 0 < kappa < 1, every gain > 0, K_s positive definite")


def _euler(rep, known, configs, K_s, scale, dt):
    n = known.nv
    K = np.asarray(K_s, float)
    K = K * np.eye(n) if K.ndim == 0 else (np.diag(K) if K.ndim == 1 else K)
    if K.shape != (n, n):  # P5 (_p5) has already reported K_s as infeasible
        return
    worst, q_w = 0.0, None
    for q in configs:
        M = scale * known.mass_matrix(q)
        lam = float(np.max(np.real(np.linalg.eigvals(np.linalg.solve(M, K)))))
        if lam > worst:
            worst, q_w = lam, q
    margin = dt * worst
    bound = design.euler_bound_K_s(known, configs, scale, dt)
    msg = (f"dt λ_max(M̂⁻¹ K_s) = {margin:.3g} over the box and the start (stable below 2; at the joint angles {_fmt(known.angles_from_q(q_w))} rad); "
           f"a scalar K_s must stay below {bound:.4g}")
    if margin >= 2.0:
        rep.add("euler", "infeasible", "explicit Euler is unstable: " + msg,
                f"lower gains.K_s below {bound:.4g} (\"auto\" gives {design.KS_FRACTION * bound:.4g}) or shorten sim.dt")
    elif margin > 1.0:
        rep.add("euler", "warning", "less than a factor 2 from the explicit-Euler bound: " + msg)
    else:
        rep.add("euler", "ok", msg)


def _det_b(rep, regions, traj, tol):
    pts = []
    for s in np.linspace(0.55, 1.0, 10):  # the transition band of w: 0 < −f_Er < δ, sampled on superellipses
        from .regions import superellipse_points

        pts.append(superellipse_points(regions.x_E, regions.kappa * regions.a * s, regions.n_E, 48))
    xs = [x for x in np.vstack(pts) if -regions.delta < regions.f_Er(x) < 0.0]
    ts = np.linspace(0.0, traj.span, 48, endpoint=False)
    xv = traj.sample(ts) - np.asarray(traj.centre)
    worst = np.inf
    for x in xs:
        w, c = regions.w(x)
        for v in xv:
            S = regions.task_ratios(x, np.asarray(traj.centre) + w * v)
            worst = min(worst, 1.0 - float(c @ (S * v)))
    if not np.isfinite(worst):
        rep.add("det_B", "ok", "det B = 1 everywhere sampled")
    elif worst <= tol:  # risky, not certain: a run stops only if its path reaches that part of the band
        rep.add("det_B", "warning", f"the paper's law can reach det B = 1 − cᵀ S x_v = {worst:.3g} ≤ "
                f"sim.b_margin_tol = {tol:g} in the transition band of w (the run stops there if it does); "
                "controller.reference = \"clock\" has B = I")
    else:
        rep.add("det_B", "ok", f"min det B = {worst:.3g} over the transition band and the circle (> {tol:g})")


def _p4(rep, nom, known, configs, cam_nom):
    p = np.asarray(nom["tool"]["nominal_offset"], float)
    worst_z, worst_c = np.inf, np.inf
    for q in configs:
        tip = design.tip_position(known, q, p)
        x, Z = cam_nom.project(tip)
        worst_z = min(worst_z, Z)
        _, R, Jr, Jw = known.kinematics(q)
        Jt = Jr - np.cross(R @ p, Jw.T).T
        L, _ = cam_nom.interaction_matrix(tip)
        J = L @ Jt
        sv = np.linalg.svd(J, compute_uv=False)
        worst_c = min(worst_c, (sv[-1] / sv[0]) ** 2 if sv[0] > 0 else 0.0)
    if worst_z <= 0:
        rep.add("P4", "infeasible", f"the nominal depth of the tip reaches {worst_z:.3g} m ≤ 0 over the box",
                "check camera.nominal.height")
    elif worst_c <= nom["sim"]["jacobian_tol"]:
        rep.add("P4", "infeasible", f"the nominal image Jacobian loses rank over the box (σ²_min/σ²_max = {worst_c:.3g})",
                "move the box away from the arm's singular configurations")
    else:
        rep.add("P4", "ok", f"nominal depth ≥ {worst_z:.3g} m and σ²_min/σ²_max(Ĵ₀) ≥ {worst_c:.3g} over the box")


def _marker_regions(regions, xds) -> tuple[float, bool, bool]:
    """(max f_Er over the x_d of one marker, P0, P1) for the rows ``xds`` (k, 2): the reference region holds every
    x_d (f_Er < 0), the task region of each lies inside the external region (P0) and holds the reference region (P1),
    as :func:`rfc.monitor.static_region_preconditions` for one feature."""
    from .regions import superellipse_points, task_boundary_points

    f_ref = float(np.max(np.sum(np.abs((xds - regions.x_E) / (regions.kappa * regions.a)) ** regions.n_E, axis=-1) - 1.0))
    tb = task_boundary_points(xds, regions.xb_plus, regions.xb_minus, 64)
    p0 = bool(np.all(np.sum(((tb - regions.x_E) / regions.a) ** regions.n_E, axis=-1) - 1.0 < 0.0))
    ref = superellipse_points(regions.x_E, regions.kappa * regions.a, regions.n_E, 128)[None]
    xd = xds[:, None, :]
    xb = np.where(ref >= xd, regions.xb_plus, regions.xb_minus)
    p1 = bool(np.all(np.sum((ref - xd) ** 2 / (xb - xd) ** 2, axis=-1) - 1.0 <= 0.0))
    return f_ref, p0, p1


def _marker_jacobian(known, q, P, cam) -> tuple[np.ndarray, np.ndarray]:
    """(the stacked nominal image Jacobian (2m × n), the depths (m,)) of the markers P (m, 3) at q: rows 2a, 2a + 1
    are L(x_a) (J_r − [R p_a]× J_ω) of marker a (as :func:`_p4`'s for the tip)."""
    r, R, Jr, Jw = known.kinematics(q)
    rows, Z = [], []
    for p in P:
        L, z = cam.interaction_matrix(r + R @ p)
        rows.append(L @ (Jr - np.cross(R @ p, Jw.T).T))
        Z.append(z)
    return np.vstack(rows), np.array(Z)


def _cond(J) -> float:
    sv = np.linalg.svd(J, compute_uv=False)
    return float((sv[-1] / sv[0]) ** 2) if sv[0] > 0 else 0.0


def per_marker(rep, known, P, traj, regions, cam_nom, cameras, q_c, q0, box_configs, jacobian_tol) -> None:
    """Issue #18 item 5: every marker's own pre-conditions, lines "<check> (marker a)", from the nominal markers P
    (m, 3) only (never the true ones):

    * path: marker a's x_d (every w ∈ [0, 1], its span) inside the reference region κ a (infeasible if not);
    * P0, P1: its task region inside the external region, and holding the reference region (infeasible);
    * view: the nominal camera sees marker a with the flange at the box centre, the design's pose (infeasible);
    * start: marker a starts outside the nominal view (a warning if inside: its reach into the view is not tested);
    * P4: its nominal depth > 0 over the box, for the nominal camera and every camera hypothesis of the bounds, and
      its rows Ĵ₀,a of full rank over the box (infeasible); then "P4 (markers)": the stacked Ĵ₀ (2m × n) of full
      rank at the design's pose (infeasible: the pattern is not locally reachable there) and its smallest
      σ²_min/σ²_max over the box (a warning below sim.jacobian_tol: the feed-forward's Ĵ⁺ of a moving pattern);
    * P3: the flange in its box puts marker a inside the external region for every box point × camera hypothesis
      (a warning, as the tip's P3)."""
    m = len(P)
    unit = cam_nom.unit
    xds = desired_positions_of(traj).reshape(-1, m, 2)
    r_c, R_c, _, _ = known.kinematics(q_c)
    r_0, R_0, _, _ = known.kinematics(q0)
    kin = [known.kinematics(q) for q in box_configs]
    for a in range(m):
        tag = f"(marker {a + 1})"
        pa = P[a]
        f_ref, p0, p1 = _marker_regions(regions, xds[:, a])
        if f_ref < 0.0:
            rep.add(f"path {tag}", "ok", f"its x_d lies inside the reference region (max f_Er = {f_ref:.3g})")
        else:
            worst = xds[:, a][int(np.argmax(np.sum(np.abs((xds[:, a] - regions.x_E) / (regions.kappa * regions.a))
                                                   ** regions.n_E, axis=-1)))]
            rep.add(f"path {tag}", "infeasible", f"its x_d leaves the reference region x_E ± κ a = "
                    f"{_fmt(regions.x_E - regions.kappa * regions.a)}..{_fmt(regions.x_E + regions.kappa * regions.a)} "
                    f"{unit} (at {_fmt(worst)} {unit}, f_Er = {f_ref:.3g})",
                    "move or shrink the pattern (trajectory) so that every marker's path stays in the reference region, "
                    "or widen regions.a")
        for name, ok, what in (("P0", p0, "its task region lies inside the external region"),
                               ("P1", p1, "the reference region lies inside its task region")):
            rep.add(f"{name} {tag}", "ok" if ok else "infeasible", what + (" for every x_d" if ok else
                    " fails for some of its x_d"), "" if ok else "set regions.xb_plus, regions.xb_minus (and a) to \"auto\"")
        x_c, Z_c = cam_nom.project(r_c + R_c @ pa)
        if cam_nom.measure(r_c + R_c @ pa) is not None:
            rep.add(f"view {tag}", "ok", f"the nominal camera sees it with the flange at the box centre (at "
                    f"{_fmt(x_c)} {unit})")
        else:
            where = "behind the nominal camera" if Z_c <= 0 else f"at {_fmt(x_c)} {unit}, off the sensor"
            rep.add(f"view {tag}", "infeasible", f"the nominal camera does not see it with the flange at the box centre "
                    f"(depth {Z_c:.3g} m, {where}; sensor {list(cam_nom.sensor)} {unit})",
                    "check tool.nominal_markers (m, flange frame) and the camera")
        if cam_nom.measure(r_0 + R_0 @ pa) is not None:
            rep.add(f"start {tag}", "warning", "it starts inside the nominal view (at "
                    f"{_fmt(cam_nom.project(r_0 + R_0 @ pa)[0])} {unit}): its reach into the view is not tested")
        else:
            rep.add(f"start {tag}", "ok", "it starts outside the nominal view")
        worst_z, worst_c, bad3, total3 = np.inf, np.inf, 0, 0
        for (r, R, Jr, Jw) in kin:
            pt = r + R @ pa
            L, z = cam_nom.interaction_matrix(pt)
            worst_c = min(worst_c, _cond(L @ (Jr - np.cross(R @ pa, Jw.T).T)))
            for cam in [cam_nom] + list(cameras):
                x, zz = cam.project(pt)
                worst_z = min(worst_z, zz)
                if cam is not cam_nom:
                    total3 += 1
                    bad3 += not (zz > 0 and regions.f_E(x) < 0.0)
        if worst_z <= 0:
            rep.add(f"P4 {tag}", "infeasible", f"its depth reaches {worst_z:.3g} m ≤ 0 over the box (the nominal camera "
                    "and the camera hypotheses of the bounds): it is behind the camera there",
                    "check tool.nominal_markers and camera.nominal.height")
        elif worst_c <= jacobian_tol:
            rep.add(f"P4 {tag}", "infeasible", f"its nominal image Jacobian rows lose rank over the box "
                    f"(σ²_min/σ²_max = {worst_c:.3g} ≤ sim.jacobian_tol = {jacobian_tol:g})",
                    "move the box away from the arm's singular configurations")
        else:
            rep.add(f"P4 {tag}", "ok", f"depth ≥ {worst_z:.3g} m over the box and the bounds, σ²_min/σ²_max(Ĵ₀,{a + 1}) ≥ "
                    f"{worst_c:.3g}")
        _count(rep, f"P3 {tag}", bad3, f"the flange in its box puts it outside the external region for {bad3} of "
               f"{total3} (box point × camera) hypotheses of the bounds: it is not measured or not pulled there",
               f"the flange in its box puts it inside the external region for all {total3} hypotheses")
    J_c, Z_c = _marker_jacobian(known, q_c, P, cam_nom)
    c_design = _cond(J_c) if np.all(Z_c > 0) else 0.0
    c_box = min([_cond(J) for J, Z in (_marker_jacobian(known, q, P, cam_nom) for q in box_configs) if np.all(Z > 0)],
                default=0.0)
    n = J_c.shape[1]
    msg = (f"the stacked nominal Ĵ₀ ({2 * m} × {n}): σ²_min/σ²_max = {c_design:.3g} at the design's pose, ≥ "
           f"{c_box:.3g} over the box")
    if not np.all(Z_c > 0):
        rep.add("P4 (markers)", "infeasible", f"the stacked nominal Ĵ₀ ({2 * m} × {n}) is not defined at the design's "
                f"pose: marker(s) {', '.join(str(a + 1) for a in np.flatnonzero(Z_c <= 0))} behind the nominal camera",
                "check tool.nominal_markers (m, flange frame) and the camera")
    elif not c_design > jacobian_tol:
        rep.add("P4 (markers)", "infeasible", msg + f": rank lost at the design's pose (≤ sim.jacobian_tol = "
                f"{jacobian_tol:g}), so the pattern is not locally reachable there",
                "spread the markers (not on one line through the tip), or move the box off the arm's singularities")
    elif not c_box > jacobian_tol:
        rep.add("P4 (markers)", "warning", msg + f": below sim.jacobian_tol = {jacobian_tol:g} somewhere in the box "
                "(the feedback needs no inverse; a moving pattern's feed-forward stops the run there)")
    else:
        rep.add("P4 (markers)", "ok", msg)


#: σ²_min/σ²_max of the stacked nominal Ĵ₀ below which "P4 (path)" warns: docs/quirks.md ("Three markers on a tool:
#: the stacked Ĵ is ill-conditioned") finds the UR5's 3-marker pattern at about 5e-5 (markers 4 cm apart) slow to
#: converge in its weak directions and stalling; the newcomer's spinning Kinova pattern went from 2.7e-5 at the
#: design's pose to a stop on P4 at 13.4 s
PATH_COND_WARN = 5e-5
#: the path points "P4 (path)" reaches by the nominal IK (times spread over the trajectory's span, at w = 1)
PATH_POINTS = 24


def along_path(rep, nom, known, P, traj, cam_nom, q_c) -> None:
    """Issue #18 item 3 (reachability along the path) and item 4 (the posture term), for m > 1 markers, nominal
    knowledge only:

    * "P4 (path)": the nominal arm's IK of :data:`PATH_POINTS` points of the pattern's path (x_c + x_v(t), t over its
      span, in time order, each from the last, the first from the design's pose q_c): damped Gauss–Newton steps on
      the stacked nominal image of the nominal markers P (m, 3). At each point reached, σ²_min/σ²_max of the stacked
      Ĵ₀ (2m × n): infeasible where it is ≤ sim.jacobian_tol (rank lost: the pattern is not locally reachable there,
      and the feed-forward's Ĵ⁺ blows up), a warning below :data:`PATH_COND_WARN` or where the IK does not reach a
      point (the nominal model cannot make that image: the run stalls or leaves the path there), else ok with the
      smallest value and where;
    * "posture": the null-space posture term on (controller.null_space_gain > 0) or off, and the dimension n − 2m of
      the stacked Ĵ's null space at full rank; on with 2m = n is a warning: that null space is {0} once every marker
      is inside its external region (rfc.redundancy's N^⊕ annihilates every active row), so the term acts only
      during the reach and cannot keep the arm from its limits while it tracks. A warning, not a refusal: there it
      still acts, and the proof does not need it (N^⊕ u = 0)."""
    import pinocchio as pin

    m, n = len(P), known.nv
    unit = cam_nom.unit
    k_null = float(nom["controller"]["null_space_gain"])
    dim = n - 2 * m
    state = f"on (controller.null_space_gain = {k_null:g} rad/s)" if k_null > 0 else "off (controller.null_space_gain = 0)"
    if k_null > 0 and dim == 0:
        rep.add("posture", "warning", f"the null-space posture term is {state}, but 2m = n = {n}: the stacked Ĵ "
                f"({2 * m} × {n}) is square, its null space {{0}} once every marker is inside its external region, so "
                "the term acts only during the reach and does not keep the arm from its joint limits while it tracks "
                "(it needs 2m < n: rfc.redundancy)", "set controller.null_space_gain = 0, or use fewer markers")
    else:
        rep.add("posture", "ok", f"the null-space posture term is {state}; the stacked Ĵ ({2 * m} × {n}) leaves a null "
                f"space of dimension n − 2m = {dim} at full rank" + ("" if dim > 0 else " (2m = n: no self-motion "
                "while every marker is inside its external region)"))
    tol = float(nom["sim"]["jacobian_tol"])
    span = float(getattr(traj, "span", None) or traj.period)
    periodic = bool(getattr(traj, "periodic", True))
    t = np.linspace(0.0, span, PATH_POINTS, endpoint=not periodic) if span > 0 else np.zeros(1)
    X = np.asarray(traj.sample(t, 1.0), float).reshape(len(t), m, 2)
    scale = float(max(np.ptp(np.asarray(cam_nom.sensor, float)[:2]), np.ptp(np.asarray(cam_nom.sensor, float)[2:])))
    q = np.asarray(q_c, float).copy()
    worst, worst_t, missed = np.inf, 0.0, []
    for k in range(len(t)):
        err = np.inf
        for _ in range(60):
            r, R, _, _ = known.kinematics(q)
            x, Z = cam_nom.project_each(r + P @ R.T)
            if not np.all(Z > 0):
                break
            e = (X[k] - x).reshape(-1)
            err = float(np.max(np.abs(e)))
            if err < 1e-7 * scale:
                break
            J, _ = _marker_jacobian(known, q, P, cam_nom)
            lam = 1e-6 * float(np.linalg.norm(J, 2)) ** 2
            dq = J.T @ np.linalg.solve(J @ J.T + lam * np.eye(2 * m), e)
            step = float(np.max(np.abs(dq)))
            if step > 0.2:
                dq *= 0.2 / step
            q = pin.integrate(known.model, q, dq)
        J, Z = _marker_jacobian(known, q, P, cam_nom)
        c = _cond(J) if np.all(Z > 0) else 0.0
        if c < worst:
            worst, worst_t = c, float(t[k])
        if not err < 1e-4 * scale:
            missed.append((float(t[k]), err))
    where = f"at t = {worst_t:.3g} s of {span:.3g} s"
    msg = (f"the stacked nominal Ĵ₀ ({2 * m} × {n}) along the pattern's path ({len(t)} points by the nominal IK from "
           f"the design's pose): σ²_min/σ²_max ≥ {worst:.3g} ({where})")
    if not worst > tol:
        rep.add("P4 (path)", "infeasible", msg + f": rank lost (≤ sim.jacobian_tol = {tol:g}), so the pattern is not "
                "reachable there and the feed-forward's Ĵ⁺ blows up", "shrink the pattern's rotation or motion "
                "(trajectory.spin_deg_s, rotation_deg, scale_amplitude, the path's size), or spread the markers")
    elif missed:
        rep.add("P4 (path)", "warning", msg + f"; the nominal IK does not reach {len(missed)} of the {len(t)} points "
                f"(first at t = {missed[0][0]:.3g} s, {missed[0][1]:.3g} {unit} off): the nominal arm does not make "
                "that image of the markers", "shrink the pattern's rotation or motion, or spread the markers")
    elif worst < PATH_COND_WARN:
        rep.add("P4 (path)", "warning", msg + f": below {PATH_COND_WARN:g}, where the stacked law stalls in its weak "
                "directions (docs/quirks.md, \"Three markers on a tool\")", "spread the markers (farther apart, not in "
                "a plane facing the camera), or shrink the pattern's rotation (trajectory.spin_deg_s, rotation_deg)")
    else:
        rep.add("P4 (path)", "ok", msg)
def reach_pattern(rep, known, P, traj, cam_nom, cameras, box_centre, mask, q_ref, unc) -> None:
    """Issue #18 item 3: the line "reach (pattern)". For every camera hypothesis of the bounds × marker hypothesis
    of the declared marker bounds (rfc.reach.marker_hypotheses: the nominal markers alone without them), a pose
    within the joint limits that images that hypothesis' markers at the pattern's x_d (w = 1; every point of a
    moving pattern's path, rfc.reach.path_points) through that camera, from the design's pose (the flange at the box
    centre reached from start.q_ref, as rfc.setup.nominal_pattern takes it: never the start, so a sweep's draws
    share the study, rfc.reach.reach_study).
    A warning naming how many of how many fail (residual above rfc.reach.REACH_TOL × the image scale, σ_min of the
    6 × n frame Jacobian below rfc.reach.SINGULAR_FRACTION of its value at start.q_ref, or a joint within
    rfc.reach.LIMIT_FRACTION of its range of a limit) and the worst; ok when none fails. Nominal knowledge only."""
    from . import reach

    hyps = reach.marker_hypotheses(P, unc)
    m = len(P)
    q_c = design.flange_configuration(known, box_centre, q_ref, mask)
    if q_c is None:  # the view and P4 lines say why
        rep.add("reach (pattern)", "infeasible", "the design's pose (the flange at the box centre) is not reachable",
                "check cartesian.centre")
        return
    recs = reach.reach_study(known, cameras, hyps, reach.path_points(traj, m), q_c, q_ref, cam_nom.image_scale)
    s = reach.summary(recs)
    what = (f"camera × marker hypotheses ({len(cameras)} × {len(hyps)}: " + (
        "the declared marker bounds" if reach.declared(unc) else "no marker bounds declared: the nominal markers") + ")")
    tol = reach.REACH_TOL * cam_nom.image_scale
    w = s["worst"]
    worst = (f"the worst: camera hypothesis {w['camera'] + 1}, marker hypothesis {w['markers'] + 1}, residual "
             f"{w['residual']:.3g} {cam_nom.unit}, σ_min ratio {w['sigma']:.3g}, joint-limit margin {w['limit']:.3g}")
    if s["failed"]:
        rep.add("reach (pattern)", "warning", f"{s['failed']} of {s['total']} {what} have no pose within the joint limits "
                f"that images their markers at the pattern's x_d (residual ≤ {tol:g} {cam_nom.unit}) away from a "
                f"singularity (σ_min of the frame Jacobian ≥ {reach.SINGULAR_FRACTION:g} × its value at start.q_ref) "
                f"and the limits (≥ {reach.LIMIT_FRACTION:g} of each range); {worst}",
                "narrow the marker bounds, spread the nominal markers, or place the task where the arm has room to "
                "move the tool towards and away from the camera (the camera and the design's pose; a smaller "
                "pattern or a farther camera needs the tool closer to the camera)")
    else:
        rep.add("reach (pattern)", "ok", f"all {s['total']} {what} have a pose within the joint limits that images "
                f"their markers at the pattern's x_d (residual ≤ {tol:g} {cam_nom.unit}), σ_min ratio ≥ "
                f"{min(r['sigma'] for r in recs):.3g}, joint-limit margin ≥ {min(r['limit'] for r in recs):.3g}")


def desired_positions_of(traj, n: int = 90) -> np.ndarray:
    """Every x_d of ``traj`` (rfc.monitor.desired_positions): (k, 2m)."""
    from .monitor import desired_positions

    return np.asarray(desired_positions(traj, n), float)


def _images(cam, tips):
    x, Z = cam.project_points(np.asarray(tips))
    return x, Z


def _tips(known, q, tools) -> np.ndarray:
    """The tip of every tool hypothesis (rows, m) with the arm at q: r + R_F p."""
    r, R, _, _ = known.kinematics(q)
    return r[None, :] + (R @ np.array(tools).T).T


def _count(rep, check, bad, warning, ok):
    """A warning when ``bad`` hypotheses fail the check, else ok (P2, P3)."""
    if bad:
        rep.add(check, "warning", warning)
    else:
        rep.add(check, "ok", ok)


@njit(cache=True)
def _outside_external(x, Z, xE, a, nE) -> int:
    """How many rows (x_i, Z_i) are not (Z_i > 0 and f_E(x_i) < 0): ``regions.f_E`` (rfc.regions.superellipse) on
    each row's scalars, its axes' terms added to −1 in superellipse's order (the same values, the same count)."""
    bad = 0
    for i in range(x.shape[0]):
        if not Z[i] > 0:
            bad += 1
            continue
        t0, _ = _superellipse_axis(x[i, 0], xE[0], a[0], nE)
        t1, _ = _superellipse_axis(x[i, 1], xE[1], a[1], nE)
        f = -1.0
        f += t0
        f += t1
        if not f < 0.0:
            bad += 1
    return bad


#: P3's count by :func:`_outside_external` (one compiled call per camera and box point); False: ``regions.f_E`` per
#: hypothesis (issue #19, brief sweep19d: 3375 Python calls a robustness draw; the same count, tests)
P3_COMPILED = True


def _p3(rep, known, configs, tools, cameras, regions):
    total = bad = 0
    for q in configs:
        tips = _tips(known, q, tools)
        for cam in cameras:
            x, Z = _images(cam, tips)
            if P3_COMPILED:
                total += len(Z)
                bad += int(_outside_external(np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(Z, dtype=float),
                                             regions.x_E, regions.a, regions.n_E))
                continue
            for xi, zi in zip(x, Z):
                total += 1
                bad += not (zi > 0 and regions.f_E(xi) < 0.0)
    _count(rep, "P3", bad, f"the flange in its box puts the tip outside the external region for {bad} of {total} "
           "(box point × tool × camera) hypotheses of the bounds: the image terms cannot pull there (spec 8.4); the "
           "seek moves the box", f"the flange in its box puts the tip inside the external region for all {total} "
           "hypotheses")


#: P2's solves by the compiled solver when it applies (scripts/overhead.py --ab --before run19 turns it off)
P2_COMPILED = True


def _p2(rep, known, tools, cameras, regions, box, plane_point, plane_normal, q_c, mask, compiled=None):
    """P2: every (region point × tool × camera) hypothesis puts the flange in its box. The solves are one
    compiled call (:func:`rfc.design.solve_tip_chains`, the native C ABI, when the library is built) unless
    ``compiled`` (default :data:`P2_COMPILED`) is False, else :func:`rfc.design.solve_tip` one by one: the
    same chains, q and the flange to round-off (2.2e-16 m measured), the same verdicts
    (tests/test_overhead_p2.py). 135 targets × 9 tools on the robustness set: 0.2–0.5 s → 2 ms."""
    from .regions import superellipse_points

    xs = np.vstack([superellipse_points(regions.x_E, regions.kappa * regions.a, regions.n_E, 8), regions.x_E[None]])
    targets = np.array([cam.backproject_to_plane(x, plane_point, plane_normal) for cam in cameras for x in xs])
    total = bad = 0
    compiled = P2_COMPILED if compiled is None else compiled
    fast = design.solve_tip_chains(known, tools, targets, q_c, mask, iterations=40) if compiled else None
    if fast is not None:
        errs, flanges = fast
        solved = ~(errs > 1e-6)
        # box.contains of each solved flange, all at once: the same comparisons |r - centre| < half, element by
        # element, on the constrained coordinates
        inside = np.all((np.abs(flanges - box.centre) < box.half)[..., np.asarray(box.mask) > 0], axis=-1)
        total = int(np.count_nonzero(solved))
        bad = int(np.count_nonzero(solved & ~inside))
    else:
        for target in targets:
            q_prev = q_c
            for p in tools:  # adjacent hypotheses: warm-started from the last solution
                q, err = design.solve_tip(known, p, target, q_prev, mask, iterations=40)
                if err > 1e-6:
                    continue
                q_prev = q
                total += 1
                bad += not box.contains(known.kinematics(q)[0])
    _count(rep, "P2", bad, f"the tip reaches the reference region with the flange outside its box for {bad} of "
           f"{total} (region point × tool × camera) hypotheses; the fade (cartesian.fade_s) removes the Cartesian "
           "pull once the clock runs, so P2 is not needed after it (spec 8.5 d)",
           f"the reference region is reached only with the flange in its box, for all {total} hypotheses")


def _seek(rep, known, q0, q_c, box, tools, cameras, cameras_t, regions, seek_on, mask):
    """Which hypotheses need the seek from this start: the tip outside the reference region with the
    flange where it settles (the box point nearest the start's flange)."""
    r0 = known.kinematics(q0)[0]
    m = np.asarray(mask) > 0
    settle = box.centre.copy()
    settle[m] = np.clip(r0[m], (box.centre - box.half)[m], (box.centre + box.half)[m])
    q = design.flange_configuration(known, settle, q_c, mask)
    if q is None:
        return
    tips = _tips(known, q, tools)
    need = []
    for cam, ct in zip(cameras, cameras_t):
        x, Z = _images(cam, tips)
        for p, xi, zi in zip(tools, x, Z):
            if not (zi > 0 and regions.f_Er(xi) <= 0.0):
                need.append((p, ct))
    n_h = len(cameras) * len(tools)
    if not need:
        rep.add("seek", "ok", f"from this start every one of the {n_h} hypotheses has the tip in the reference "
                "region once the flange settles in its box: no seek needed")
        return
    ex = need[-1]
    if len(tools) > 1:
        lengths = sorted({round(float(np.hypot(p[0], p[1])), 3) for p, _ in need})
        tool = (f"tool lengths {lengths} m; e.g. a {np.hypot(ex[0][0], ex[0][1]):.3g} m tool at "
                f"{np.degrees(np.arctan2(ex[0][1], ex[0][0])):.0f}°")
    else:
        tool = f"the tool {_fmt(ex[0])} m"
    example = (f"{tool} with a camera {ex[1]['height']:.3g} m high, tilted {ex[1]['tilt_deg']:.3g}°, rolled "
               f"{ex[1]['roll_deg']:.3g}°")
    msg = (f"from this start {len(need)} of {n_h} hypotheses leave the tip outside the reference region with the "
           f"flange settled at {_fmt(settle)} m ({example}): these need the seek")
    rep.add("seek", "warning", msg + ("" if seek_on else ", and it is off (cartesian.seek = false)"))


def _latency_declared(rep, cfg, cam_nom=None) -> None:
    """A camera latency that the controller is not told of: a warning naming both keys.

    With ``controller.latency_s`` = 0 the controller takes each frame as the image of now, so a
    delivery latency of d is not compensated (spec 9.2; docs/reliability.md: 0.026 V at d = 30 ms
    against 6.6e-4 V declared). Only warns; nothing is set from ``camera.sensor.latency_s``:
    the declared value is the user's knowledge of their camera.
    """
    d = float(cfg["camera"]["sensor"]["latency_s"])
    declared = float(cfg["controller"]["latency_s"])
    if d <= 0:
        return
    if declared > 0:
        rep.add("latency", "ok", f"the controller is told of a latency (controller.latency_s = {declared:g} s; "
                f"camera.sensor.latency_s = {d:g} s)")
        return
    # docs/reliability.md's numbers were measured on the PSD (5 V half-width): scaled by the nominal camera's
    # image_scale they keep their size relative to the sensor, in its own unit
    scale, unit = (cam_nom.image_scale, cam_nom.unit) if cam_nom is not None else (1.0, "V")
    rep.add("latency", "warning", f"camera.sensor.latency_s = {d:g} s but controller.latency_s = 0: the "
            "controller takes each frame as the image of now and does not compensate the latency (spec 9.2; "
            f"docs/reliability.md, on the PSD: a tracking RMS of {0.026 * scale:.2g} {unit} instead of "
            f"{6.6e-4 * scale:.2g} {unit} at 30 ms, scaled to this camera's half-width of "
            f"{5.0 * scale:g} {unit})",
            "declare the camera's latency as you know it: controller.latency_s = the delay of its frames (s)")


#: the longest camera latency docs/reliability.md measured (s): beyond it no run has been looked at
LATENCY_MEASURED_S = 0.1


def path_occlusion(occluders, traj, T: float, samples: int = 720) -> list[tuple[int, float]]:
    """(index, fraction of one period of x_d inside it) for each of ``occluders`` that the desired path x_d
    of ``traj`` (:meth:`rfc.trajectory.CompiledTrajectory.sample`, every feature point; at w = 1, sampled over
    one period, or the window of a finite trajectory) crosses while the occluder is there (its times within
    the run [0, T]); only those with a fraction > 0."""
    if traj is None or not occluders:
        return []
    W = float(traj.period)
    ts = np.linspace(0.0, W, samples, endpoint=False)
    xd = np.asarray(traj.sample(ts), float)  # (samples, 2 m)
    pts = xd.reshape(len(ts), -1, 2)
    out = []
    for i, r in enumerate(occluders):
        r = [float(a) for a in r]
        if len(r) == 6 and (r[5] <= 0.0 or r[4] >= T):
            continue  # not there during the run
        inside = np.any((pts[..., 0] >= r[0]) & (pts[..., 0] <= r[2]) & (pts[..., 1] >= r[1]) & (pts[..., 1] <= r[3]),
                        axis=1)
        f = float(np.mean(inside))
        if f > 0.0:
            out.append((i, f))
    return out


def _occluders_on_path(rep, occluders, traj, T, unit) -> None:
    for i, f in path_occlusion(occluders, traj, T):
        r = [float(a) for a in occluders[i]]
        when = f" while it is there ({r[4]:g} to {r[5]:g} s)" if len(r) == 6 else ""
        rep.add("occl_path", "warning",
                f"camera.sensor.occluders[{i}] = {r} {unit} lies on the desired path x_d: {100 * f:.0f} % of a period "
                f"({float(traj.period):.3g} s) of x_d is inside it{when}; the tip is not measured there, and a tip "
                "held back by the occlusion can park in it (a stalled run)",
                "move the occluder, or the trajectory (trajectory.centre, trajectory.radius) off it, if this "
                "occlusion is not what you mean to test")


def sentence(text: str) -> str:
    """``text`` ending with a full stop (before "Fix:", issue #16)."""
    text = text.rstrip()
    return text if not text or text[-1] in ".!?" else text + "."


def sensor_rect(sensor) -> list[float]:
    """The sensor's bounds (u_min, u_max, v_min, v_max) in the occluders' order [x0, y0, x1, y1]."""
    u0, u1, v0, v1 = (float(a) for a in sensor)
    return [u0, v0, u1, v1]


def occluded_spans(occluders, bounds, t0: float, t1: float) -> list[tuple[float, float]]:
    """The time spans within [t0, t1] during which the union of ``occluders`` (rows [x0, y0, x1, y1] or
    [x0, y0, x1, y1, t_from, t_to], camera.sensor.occluders) covers the whole sensor ``bounds``
    (u_min, u_max, v_min, v_max): there no position of the tip can be measured. Exact: the sensor is
    cut at every rectangle's edges and the centre of each cell must lie in an active rectangle."""
    rects = [tuple(map(float, r)) if len(r) == 6 else tuple(map(float, r)) + (-np.inf, np.inf) for r in occluders]
    u0, u1, v0, v1 = map(float, bounds)
    us = np.unique(np.clip([u0, u1] + [c for r in rects for c in (r[0], r[2])], u0, u1))
    vs = np.unique(np.clip([v0, v1] + [c for r in rects for c in (r[1], r[3])], v0, v1))
    cu, cv = 0.5 * (us[1:] + us[:-1]), 0.5 * (vs[1:] + vs[:-1])
    times = np.unique(np.clip([t0, t1] + [c for r in rects for c in (r[4], r[5])], t0, t1))
    spans: list[tuple[float, float]] = []
    for a, b in zip(times[:-1], times[1:]):
        t = 0.5 * (a + b)
        active = [r for r in rects if r[4] <= t < r[5]]
        covered = all(any(r[0] <= x <= r[2] and r[1] <= y <= r[3] for r in active) for x in cu for y in cv)
        if covered:
            if spans and spans[-1][1] == a:
                spans[-1] = (spans[-1][0], float(b))
            else:
                spans.append((float(a), float(b)))
    return spans


def _faults(rep, cfg, sensor, unit, traj) -> None:
    """Faults of ``[camera.sensor]`` that leave nothing (or too little) to measure: occluders covering the
    whole (nominal) sensor, a latency beyond the run or beyond what was measured (docs/reliability.md)."""
    s = cfg["camera"]["sensor"]
    T = float(cfg["sim"]["duration"])
    spans = occluded_spans(s["occluders"], sensor, 0.0, T)
    covered = sum(b - a for a, b in spans)
    if spans and covered >= T:
        rep.add("occluders", "infeasible", f"camera.sensor.occluders = {s['occluders']} cover the whole sensor "
                f"[x0, y0, x1, y1] = {_fmt(sensor_rect(sensor))} {unit} for the whole run (0 to {T:g} s): the tip can never be measured",
                "shrink the occluders, or give them times [x0, y0, x1, y1, t_from, t_to] (s)")
    elif spans:
        where = ", ".join(f"{a:g}..{b:g} s" for a, b in spans)
        rep.add("occluders", "warning", f"camera.sensor.occluders cover the whole sensor [x0, y0, x1, y1] = {_fmt(sensor_rect(sensor))} {unit} for "
                f"{covered:g} s of the {T:g} s run ({where}): no measurement at all there, the controller runs on "
                "its prediction and then its Cartesian pull (spec 9.3)",
                "shrink the occluders or shorten their times if this loss is not what you mean to test")
    _occluders_on_path(rep, s["occluders"], traj, T, unit)
    d = float(s["latency_s"])
    if d >= T:
        rep.add("latency", "infeasible", f"camera.sensor.latency_s = {d:g} s is not shorter than the run "
                f"(sim.duration = {T:g} s): no frame is ever delivered",
                "set camera.sensor.latency_s to your camera's delay (s), well below sim.duration")
    elif d > LATENCY_MEASURED_S:
        moved = traj.peak_speed * d
        rep.add("latency", "warning", f"camera.sensor.latency_s = {d:g} s is beyond the {LATENCY_MEASURED_S:g} s "
                f"measured (docs/reliability.md): every frame is {d:g} s old when it arrives, the first one at "
                f"t = {d:g} s, and x_d moves up to {moved:.3g} {unit} in that time (peak speed "
                f"{traj.peak_speed:.3g} {unit}/s)",
                "check the value (seconds, not milliseconds?), and declare it: controller.latency_s")

