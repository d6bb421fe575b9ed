"""Design from nominal knowledge (issue #7, item 1; rfc.design): never the truth, and each value from its reason."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from rfc import config, design
from rfc.errors import ConfigError
from rfc.experiments import paper_config
from rfc.regions import CartesianBox, ImageRegions
from rfc.setup import known_arm, make_camera
from rfc.trajectory import CircleTrajectory
from rfc.monitor import static_region_preconditions

UNCERTAINTY = {"tool_length_m": [0.05, 0.14], "tool_angle_deg": [-35.0, 35.0], "camera_tilt_deg": [0.0, 12.0],
               "camera_roll_deg": [-20.0, 20.0], "camera_height_m": [0.935, 1.265],
               "camera_focal_scale": [0.85, 1.15], "camera_target_x_m": [0.27, 0.33],
               "camera_target_y_m": [0.39, 0.45]}


def _all_auto() -> dict:
    cfg = paper_config()
    cfg["robot"]["plane_height"] = "auto"
    for k in ("x_E", "a", "xb_plus", "xb_minus"):
        cfg["regions"][k] = "auto"
    cfg["cartesian"]["centre"] = "auto"
    cfg["gains"]["K_s"] = "auto"
    cfg["gains"]["alpha_r"] = "auto"
    cfg["start"]["q"] = "auto"
    cfg["start"]["q_ref"] = [-0.95, 1.85]
    cfg["start"]["outside_m"] = 0.1
    cfg["start"]["side_deg"] = 300.0
    cfg["uncertainty"].update(UNCERTAINTY)
    return config.validate({k: v for k, v in cfg.items() if not k.startswith("_")})


def _resolve(cfg):
    return design.resolve(cfg, known_arm(cfg), make_camera)


def test_the_design_never_reads_the_truth():
    cfg = _all_auto()
    _, designed = _resolve(cfg)
    assert set(designed) == {"robot.plane_height", "regions.x_E", "regions.a", "regions.xb_plus", "regions.xb_minus",
                             "cartesian.centre", "gains.K_s", "gains.alpha_r", "start.q", "controller.observer_gain",
                             "adaptation.jacobian_ceiling"}
    other = copy.deepcopy(cfg)
    other["tool"].update(true_offset=[0.14, -0.05, 0.01], true_mass=0.2)
    other["camera"]["true"].update(target=[0.1, 0.6], height=0.7, tilt_deg=25.0, tilt_axis=[0.0, 1.0, 0.0],
                                   focal_scale=0.6, roll_deg=45.0)
    other["dynamics"] = dict(other["dynamics"])  # nominal inertias unchanged
    other["camera"]["sensor"]["noise_std"] = 0.05  # the true noise (the declared one is adaptation.noise_level)
    _, designed2 = _resolve(other)
    assert designed2 == designed
    assert not any("true" in k for k in design.NOMINAL_KEYS)
    view = design._nominal_view(cfg)
    assert "true" not in view["camera"] and set(view["tool"]) == {"nominal_offset"}
    assert set(view["camera"]["sensor"]) == {"rate_hz"}  # never noise_std
    seek1 = design.seek_positions(_resolve(cfg)[0], known_arm(cfg), make_camera)
    seek2 = design.seek_positions(_resolve(other)[0], known_arm(other), make_camera)
    assert len(seek1) > 1 and all(np.array_equal(a, b) for a, b in zip(seek1, seek2))


def test_the_designed_values_change_with_the_nominal_knowledge():
    """The converse: the design does read what it is meant to (an independence test that could not fail otherwise)."""
    cfg = _all_auto()
    _, d1 = _resolve(cfg)
    cfg2 = copy.deepcopy(cfg)
    cfg2["camera"]["nominal"]["target"] = [0.36, 0.35]
    cfg2["uncertainty"]["tool_length_m"] = [0.05, 0.10]
    _, d2 = _resolve(cfg2)
    assert d1["cartesian.centre"] != d2["cartesian.centre"]


def test_plane_height_is_the_scara_joint_plane():
    cfg = _all_auto()
    _, d = _resolve(cfg)
    assert d["robot.plane_height"] == pytest.approx(0.40, abs=1e-12)  # the URDF's joint frames lie at z = 0.40


def test_regions_are_nested_and_fit_the_sensor():
    cfg = _all_auto()
    _, d = _resolve(cfg)
    x_c = np.array(cfg["trajectory"]["centre"])
    room = np.array([5.0 - x_c[0], 5.0 - x_c[1]])  # the PSD's ±5 V sensor; x_c lies right of and above its centre
    assert d["regions.a"] == pytest.approx((design.REGION_ROOM * room).tolist())
    assert d["regions.a"] == pytest.approx([1.8, 3.3], rel=0.01)  # what paper.toml set by hand before issue #7
    reg = ImageRegions(d["regions.x_E"], d["regions.a"], 4, 0.6, d["regions.xb_plus"], d["regions.xb_minus"])
    assert static_region_preconditions(reg, CircleTrajectory(tuple(x_c), 0.7, 0.4)) == (True, True)


def test_a_trajectory_larger_than_the_sensor_is_refused_with_the_numbers():
    cfg = _all_auto()
    cfg["trajectory"]["radius"] = 4.0
    with pytest.raises(ConfigError) as e:
        _resolve(cfg)
    assert e.value.key == "trajectory.radius" and "reference region" in str(e.value) and "shrink" in str(e.value)


def test_K_s_is_a_quarter_of_the_explicit_euler_bound():
    """dt λ_max(M̂⁻¹ K_s) = 2 is where the explicit-Euler map of the damping q̇ ← (I − dt M̂⁻¹ K_s) q̇ turns unstable."""
    cfg = _all_auto()
    rcfg, d = _resolve(cfg)
    known = known_arm(cfg)
    box = CartesianBox(rcfg["cartesian"]["centre"], rcfg["cartesian"]["half_width"], [1.0, 1.0, 0.0])
    qc = design.flange_configuration(known, box.centre, np.array(rcfg["start"]["q"]), [1, 1, 0])
    configs = design.box_configurations(known, box.centre, box.half, [1, 1, 0], qc) + [np.array(rcfg["start"]["q"])]
    bound = d["gains.K_s"] / design.KS_FRACTION
    dt, scale = cfg["sim"]["dt"], cfg["dynamics"]["nominal_scale"]

    def radius(K):
        return max(np.abs(np.linalg.eigvals(np.eye(2) - dt * np.linalg.solve(scale * known.mass_matrix(q),
                                                                               K * np.eye(2)))).max()
                   for q in configs)

    assert radius(0.99 * bound) < 1.0 < radius(1.01 * bound)
    assert radius(d["gains.K_s"]) < 1.0


def test_alpha_r_moves_the_flange_at_the_reach_speed():
    cfg = _all_auto()
    rcfg, d = _resolve(cfg)
    known = known_arm(cfg)
    cc = rcfg["cartesian"]
    box = CartesianBox(cc["centre"], cc["half_width"], [1.0, 1.0, 0.0], potential_kind="bounded",
                       saturation=cc["saturation_m"])
    q0 = np.array(rcfg["start"]["q"])
    q = design.flange_configuration(known, box.centre, q0, [1, 1, 0])
    _, _, Jr, _ = known.kinematics(q)
    A = Jr[:2] @ Jr[:2].T
    lam, vec = np.linalg.eigh(A)
    G = box.max_gradient(600).max()
    alpha_c = cc["reach_speed"] / (G * lam[-1])  # at the box centre: at most v in its fastest direction
    speed = np.linalg.norm(alpha_c * A @ (G * vec[:, -1]))  # ṙ = α_r J_r J_rᵀ Δε_r, Δε_r saturated
    assert speed == pytest.approx(cc["reach_speed"], rel=1e-9)
    # ... and the flange leaves the start at v (the pull of (21) at the start), within [1, 10] alpha_c
    r0, _, Jr0, _ = known.kinematics(q0)
    _, g0 = box.potential(r0)
    v_start = np.linalg.norm(Jr0 @ Jr0.T @ (g0 * box.mask))
    alpha_s = cc["reach_speed"] / v_start
    assert d["gains.alpha_r"] == pytest.approx(min(max(alpha_s, alpha_c), design.ALPHA_R_BOOST_MAX * alpha_c), rel=1e-9)
    if alpha_c < alpha_s < design.ALPHA_R_BOOST_MAX * alpha_c:
        assert d["gains.alpha_r"] * v_start == pytest.approx(cc["reach_speed"], rel=1e-9)
    assert design.reach_alpha_r(known, box, q, cc["reach_speed"]) == pytest.approx(alpha_c, rel=1e-9)
    cfg["cartesian"]["potential"] = "paper"
    with pytest.raises(ConfigError, match="bounded potential"):
        _resolve(cfg)


def test_the_start_is_outside_the_nominal_view_by_the_asked_distance_and_side():
    cfg = _all_auto()
    rcfg, _ = _resolve(cfg)
    known = known_arm(cfg)
    cam = make_camera(cfg["camera"]["nominal"], 0.40, "camera.nominal")
    tip = design.tip_position(known, rcfg["start"]["q"], cfg["tool"]["nominal_offset"])
    pp, pn = np.array([0, 0, 0.4]), np.array([0, 0, 1.0])
    assert cam.distance_outside_footprint(tip, pp, pn) == pytest.approx(0.1, abs=1e-6)
    centre = cam.footprint(pp, pn).mean(axis=0)
    ang = math.degrees(math.atan2(tip[1] - centre[1], tip[0] - centre[0])) % 360
    assert ang == pytest.approx(300.0, abs=1e-6)


def test_a_start_out_of_reach_names_the_side():
    cfg = _all_auto()
    cfg["start"]["side_deg"] = 45.0  # up and right of the view: beyond the SCARA's 0.79 m reach
    cfg["start"]["outside_m"] = 0.15
    with pytest.raises(ConfigError) as e:
        _resolve(cfg)
    assert e.value.key == "start.side_deg" and "out of reach" in str(e.value)


def test_the_box_puts_the_middle_tool_on_x_c_in_the_middle_camera():
    cfg = _all_auto()
    rcfg, d = _resolve(cfg)
    known = known_arm(cfg)
    unc = rcfg["uncertainty"]
    cam = make_camera(design.camera_hypotheses(rcfg["camera"]["nominal"], unc)[0], 0.4, "camera.nominal")
    q = design.flange_configuration(known, np.array(d["cartesian.centre"]), np.array(rcfg["start"]["q"]), [1, 1, 0])
    tip = design.tip_position(known, q, design.middle_tool(rcfg["tool"]["nominal_offset"], unc))
    x, _ = cam.project(tip)
    assert x == pytest.approx(cfg["trajectory"]["centre"], abs=1e-6)
    mid = design.middle_tool([0.07, 0.0, 0.0], unc)
    assert mid == pytest.approx([0.095, 0.0, 0.0])


def test_hypotheses_span_the_declared_bounds():
    unc = dict(UNCERTAINTY)
    tools = design.tool_hypotheses([0.07, 0.0, 0.0], unc)
    lengths = sorted({round(float(np.hypot(*p[:2])), 6) for p in tools})
    assert lengths == [0.05, 0.095, 0.14] and len(tools) == 9
    cams = design.camera_hypotheses({"kind": "psd", "target": [0.33, 0.38], "height": 1.3, "tilt_deg": 0.0,
                                     "tilt_axis": [1.0, 0.0, 0.0], "focal_scale": 1.1, "roll_deg": 0.0,
                                     "tilt_azimuth_deg": None}, unc)
    heights = {c["height"] for c in cams}
    assert min(heights) == 0.935 and max(heights) == 1.265
    assert max(c["tilt_deg"] for c in cams) == 12.0
    none = {k: [] for k in unc}
    assert len(design.tool_hypotheses([0.0, 0.0, 0.07], none)) == 1  # no bounds: the nominal tool itself
    assert design.tool_hypotheses([0.0, 0.0, 0.07], none)[0] == pytest.approx([0.0, 0.0, 0.07])


# ---------------------------------------------------------------------------- default bounds (issue #16, item 2)
def _no_uncertainty() -> dict:
    """The paper config as a user writes it: no [uncertainty] table, the start designed."""
    cfg = paper_config()
    assert all(cfg["uncertainty"][k] == "auto" for k in design.DEFAULT_BOUNDS)  # absent keys read "auto"
    # the marker bounds (issue #18 item 3) read [] when absent: no marker hypotheses, no default about the nominal
    assert set(cfg["uncertainty"]) - set(design.DEFAULT_BOUNDS) == {"marker_scale", "marker_rotate_deg"}
    assert cfg["uncertainty"]["marker_scale"] == [] and cfg["uncertainty"]["marker_rotate_deg"] == []
    cfg["start"]["q"] = "auto"
    cfg["start"]["side_deg"] = 100.0
    cfg["start"]["outside_m"] = 0.107
    return cfg


def test_absent_bounds_are_the_documented_defaults_about_the_nominal_values():
    cfg = _no_uncertainty()
    rcfg, d = _resolve(cfg)
    # paper.toml's nominal tool (0.07, 0, 0) m and camera (1.3 m, focal scale 1.1, target (0.33, 0.38), untilted)
    expected = {"tool_length_m": [0.035, 0.105], "tool_angle_deg": [-35.0, 35.0], "camera_tilt_deg": [0.0, 12.0],
                "camera_roll_deg": [-20.0, 20.0], "camera_height_m": [1.3 * 0.85, 1.3 * 1.15],
                "camera_focal_scale": [1.1 * 0.85, 1.1 * 1.15], "camera_target_x_m": [0.30, 0.36],
                "camera_target_y_m": [0.35, 0.41]}
    for k, v in expected.items():
        assert d[f"uncertainty.{k}"] == pytest.approx(v, abs=1e-12), k
        assert rcfg["uncertainty"][k] == pytest.approx(v, abs=1e-12)
    assert len(design.seek_positions(rcfg, known_arm(cfg), make_camera)) > 1  # the seek has a tour


def test_declared_bounds_are_kept_and_only_the_absent_ones_defaulted():
    cfg = _no_uncertainty()
    cfg["uncertainty"]["tool_length_m"] = [0.05, 0.14]
    cfg["uncertainty"]["camera_roll_deg"] = []  # declared known exactly
    _, d = _resolve(cfg)
    assert "uncertainty.tool_length_m" not in d and "uncertainty.camera_roll_deg" not in d
    assert d["uncertainty.tool_angle_deg"] == [-35.0, 35.0]
    cams = design.camera_hypotheses(cfg["camera"]["nominal"], {**cfg["uncertainty"], **{
        k.split(".")[1]: v for k, v in d.items() if k.startswith("uncertainty.")}})
    assert {c["roll_deg"] for c in cams} == {0.0}  # [] means the nominal roll alone


def test_default_bounds_follow_the_nominal_values_and_never_the_truth():
    cfg = _no_uncertainty()
    rcfg, d = _resolve(cfg)
    other = copy.deepcopy(cfg)  # another truth, far from the nominal values
    other["tool"].update(true_offset=[0.14, -0.05, 0.01], true_mass=0.2)
    other["camera"]["true"].update(target=[0.1, 0.6], height=0.7, tilt_deg=25.0, tilt_axis=[0.0, 1.0, 0.0],
                                   focal_scale=0.6, roll_deg=45.0)
    rother, d2 = _resolve(other)
    assert d2 == d
    s1 = design.seek_positions(rcfg, known_arm(cfg), make_camera)
    s2 = design.seek_positions(rother, known_arm(other), make_camera)
    assert len(s1) == len(s2) and all(np.array_equal(a, b) for a, b in zip(s1, s2))
    nominal = copy.deepcopy(cfg)  # the converse: the defaults are about the nominal values
    nominal["camera"]["nominal"].update(height=1.0, roll_deg=5.0, tilt_deg=4.0)
    nominal["tool"]["nominal_offset"] = [0.0, 0.1, 0.0]
    _, d3 = _resolve(nominal)
    assert d3["uncertainty.camera_height_m"] == pytest.approx([0.85, 1.15])
    assert d3["uncertainty.camera_roll_deg"] == pytest.approx([-15.0, 25.0])
    assert d3["uncertainty.camera_tilt_deg"] == pytest.approx([0.0, 16.0])
    assert d3["uncertainty.tool_length_m"] == pytest.approx([0.05, 0.15])
    assert d3["uncertainty.tool_angle_deg"] == pytest.approx([55.0, 125.0])


def test_a_tool_along_the_flange_z_has_no_default_length_bound():
    assert design.default_bound("tool_length_m", [0.0, 0.0, 0.1], None) == []
    assert design.default_bound("tool_angle_deg", [0.0, 0.0, 0.1], None) == []
    assert design.tool_hypotheses([0.0, 0.0, 0.1], {"tool_length_m": "auto", "tool_angle_deg": "auto"}) == \
        [pytest.approx([0.0, 0.0, 0.1])]


def test_a_bad_uncertainty_value_names_the_key():
    with pytest.raises(ConfigError) as e:
        config.loads(open(paper_config()["_source"]).read() + '\n[uncertainty]\ntool_length_m = [0.2, 0.1]\n')
    assert e.value.key == "uncertainty.tool_length_m" and "auto" in e.value.allowed


# ---------------------------------------------------------------------------- the start: every side, either elbow
@pytest.mark.parametrize("side,elbow", [(0.0, "up"), (0.0, "down"), (100.0, "up"), (100.0, "down"), (180.0, "up"),
                                        (270.0, "up"), (270.0, "down")])
def test_the_start_is_on_the_asked_side_and_elbow(side, elbow):
    cfg = _all_auto()
    cfg["start"].update(side_deg=side, elbow=elbow, outside_m=0.05)
    known = known_arm(cfg)
    rcfg, _ = _resolve(cfg)
    q = np.array(rcfg["start"]["q"])
    assert design.elbow_of(q) == elbow
    assert np.all(q >= known.lower - 1e-12) and np.all(q <= known.upper + 1e-12)
    cam = make_camera(cfg["camera"]["nominal"], 0.40, "camera.nominal")
    pp, pn = np.array([0, 0, 0.4]), np.array([0, 0, 1.0])
    tip = design.tip_position(known, q, cfg["tool"]["nominal_offset"])
    assert cam.distance_outside_footprint(tip, pp, pn) == pytest.approx(0.05, abs=1e-6)
    centre = cam.footprint(pp, pn).mean(axis=0)
    ang = math.degrees(math.atan2(tip[1] - centre[1], tip[0] - centre[0]))
    assert (ang - side + 180.0) % 360.0 - 180.0 == pytest.approx(0.0, abs=1e-6)


def test_left_of_the_view_near_the_base_only_one_elbow_reaches():
    """(0.044, 0.38) m, 5 cm left of the view: the down elbow needs the shoulder at 2.74 rad, beyond its 2.6."""
    cfg = _all_auto()
    cfg["start"].update(side_deg=180.0, elbow="down", outside_m=0.05)
    with pytest.raises(design.StartUnreachable) as e:
        _resolve(cfg)
    assert e.value.key == "start.elbow" and "reached with it up" in str(e.value)


def test_both_elbows_reach_the_same_start_point_on_the_scara():
    cfg = _all_auto()
    cfg["start"].update(side_deg=270.0, outside_m=0.1)
    qs = {}
    for elbow in ("up", "down"):
        cfg["start"]["elbow"] = elbow
        qs[elbow] = np.array(_resolve(cfg)[0]["start"]["q"])
    known = known_arm(cfg)
    p = cfg["tool"]["nominal_offset"]
    assert qs["up"][1] > 0 > qs["down"][1]
    assert design.tip_position(known, qs["up"], p)[:2] == pytest.approx(design.tip_position(known, qs["down"], p)[:2],
                                                                         abs=1e-6)


def test_an_elbow_that_cannot_reach_says_the_other_does():
    cfg = _all_auto()
    known = known_arm(cfg)
    cam = make_camera(cfg["camera"]["nominal"], 0.40, "camera.nominal")
    pp, pn = np.array([0, 0, 0.4]), np.array([0, 0, 1.0])
    found = None  # a side where exactly one elbow reaches (the SCARA's elbow limit of ±2.5 rad near the base)
    for side in np.arange(0.0, 360.0, 10.0):
        ok = {}
        for elbow in ("up", "down"):
            try:
                design.start_configuration(known, cam, cfg["tool"]["nominal_offset"], pp, pn, 0.15, side,
                                           [-0.95, 1.85], elbow=elbow)
                ok[elbow] = True
            except design.StartUnreachable as exc:
                ok[elbow] = exc
        if (ok["up"] is True) != (ok["down"] is True):
            found = ok
            break
    assert found is not None
    exc = found["up"] if found["up"] is not True else found["down"]
    assert exc.key == "start.elbow" and "reached with it" in str(exc)
    with pytest.raises(ConfigError, match="start.elbow"):
        design.start_configuration(known, cam, cfg["tool"]["nominal_offset"], pp, pn, 0.1, 0.0, [0.0, 1.0],
                                   elbow="sideways")


# ---------------------------------------------------------------------------- the Jacobian ceiling from the bounds
def _hypotheses(rcfg):
    nom = design._nominal_view(rcfg)
    h, unc = nom["robot"]["plane_height"], nom["uncertainty"]
    cams = [make_camera(c, h, "camera.nominal") for c in design.camera_hypotheses(nom["camera"]["nominal"], unc)]
    return cams, design.tool_hypotheses(nom["tool"]["nominal_offset"], unc), make_camera(nom["camera"]["nominal"], h,
                                                                                         "camera.nominal")


def test_the_image_jacobian_of_the_ceiling_is_the_law_s_j_hat():
    """design.image_jacobian (Π and p directly) equals the law's Ĵ(θ_k(Π, p)) from the kinematic regressor
    (Projection.jacobian_basis): the ceiling compares what the projection compares."""
    from rfc.setup import build

    s = build(paper_config())
    pr, kin = s.controller.projection, s.kin
    cams, tools, _ = _hypotheses(s.cfg)
    rng = np.random.default_rng(3)
    for cam, p in [(cams[i], tools[j]) for i, j in zip(rng.integers(0, len(cams), 6), rng.integers(0, len(tools), 6))]:
        q = s.known.random_state(rng)[0]
        x = rng.uniform(-4.0, 4.0, 2)
        _, R, Jr, Jw = s.known.kinematics(q)
        A = pr.jacobian_basis(x, R, Jr, Jw)
        th_k, _ = kin.parameters(cam.projection_matrix, p)
        np.testing.assert_allclose(design.image_jacobian(s.known, q, x, cam.projection_matrix, p),
                                   np.tensordot(th_k, A, axes=1), rtol=1e-9, atol=1e-12)


def test_the_auto_ceiling_is_the_margin_times_the_hypotheses_top_and_never_reads_the_truth():
    """E = "auto" (the default): 1.5 × the largest λ_max(sym(J Ĵ₀⁺)) of the bounds' hypotheses on the box's
    grid, recomputed here with numpy's eigvalsh over the same states, and the same whatever the truth."""
    from rfc.setup import build

    cfg = _all_auto()
    assert cfg["adaptation"]["jacobian_ceiling"] == "auto"
    rcfg, designed = _resolve(cfg)
    E = designed["adaptation.jacobian_ceiling"]
    known = known_arm(cfg)
    cams, tools, cam0 = _hypotheses(rcfg)
    nom = design._nominal_view(rcfg)
    rg, g, cc = nom["regions"], nom["gains"], nom["cartesian"]
    regions = ImageRegions(rg["x_E"], rg["a"], rg["n_E"], rg["kappa"], rg["xb_plus"], rg["xb_minus"], N=rg["N"],
                           k_xE=g["k_xE"], k_T=g["k_T"], delta=rg["delta"])
    mask = [float(b) for b in cc["constrain"]]
    q_c = design.flange_configuration(known, np.asarray(cc["centre"]), design.reference_q(known, nom["start"]), mask)
    top = 0.0
    for q in design.box_configurations(known, cc["centre"], cc["half_width"], mask, q_c):
        for p in tools:
            tip = design.tip_position(known, q, p)
            for cam in cams:
                x = cam.measure(tip)
                if x is None or regions.f_E(np.asarray(x[:2])) >= 0:
                    continue
                J0 = design.image_jacobian(known, q, x[:2], cam0.projection_matrix, nom["tool"]["nominal_offset"])
                M = design.image_jacobian(known, q, x[:2], cam.projection_matrix, p) @ np.linalg.pinv(J0)
                top = max(top, np.linalg.eigvalsh(0.5 * (M + M.T)).max())
    assert top > 1.0  # the bounds admit Jacobians larger than the nominal one
    assert E == pytest.approx(design.CEILING_MARGIN * top, rel=1e-5)
    assert "_design_notes" in rcfg and "1.5 ×" in rcfg["_design_notes"]["adaptation.jacobian_ceiling"]
    # the truth changes, E does not; the projection receives it
    other = copy.deepcopy(cfg)
    other["tool"].update(true_offset=[0.14, -0.05, 0.0], true_mass=0.2)
    other["camera"]["true"].update(height=0.7, tilt_deg=25.0, focal_scale=0.6, roll_deg=45.0, target=[0.1, 0.6])
    assert _resolve(other)[1]["adaptation.jacobian_ceiling"] == E
    assert build(other).controller.projection.ceiling == build(cfg).controller.projection.ceiling == E
    # wider declared bounds give a larger ceiling (it does read them)
    wide = copy.deepcopy(cfg)
    wide["uncertainty"]["camera_focal_scale"] = [0.5, 2.0]
    assert _resolve(wide)[1]["adaptation.jacobian_ceiling"] > E


def test_a_number_overrides_the_auto_ceiling_and_zero_turns_it_off():
    from rfc.experiments import with_changes
    from rfc.setup import build

    for E in (2.0, 0.0):
        cfg = with_changes(_all_auto(), {"adaptation": {"jacobian_ceiling": E}})
        rcfg, designed = _resolve(cfg)
        assert "adaptation.jacobian_ceiling" not in designed and rcfg["adaptation"]["jacobian_ceiling"] == E
        assert build(cfg).controller.projection.ceiling == E


def test_no_auto_ceiling_when_the_tool_reaches_along_the_unbounded_flange_z():
    """The SO-101's nominal tool is (0, 0, 0.07) m: no [uncertainty] key bounds its length along the flange z,
    and the arm tilts that axis, so no upper bound of J follows: E = 0, and rfc check says why. On the planar
    SCARA a tool part along z does not move the tip (ω stays along the flange z): E is still derived."""
    from rfc.experiments import shipped, with_changes
    from rfc import preflight

    so = config.load(shipped("so101"))
    rcfg, designed = design.resolve(so, known_arm(so), make_camera)
    assert designed["adaptation.jacobian_ceiling"] == 0.0
    assert "flange's z axis" in rcfg["_design_notes"]["adaptation.jacobian_ceiling"]
    text = preflight.check(so).text()
    assert "ceiling: adaptation.jacobian_ceiling = 0, no ceiling (auto: the nominal tool reaches along" in text
    scara = with_changes(paper_config(), {"tool": {"nominal_offset": [0.07, 0.0, 0.03]}})
    E = design.resolve(scara, known_arm(scara), make_camera)[1]["adaptation.jacobian_ceiling"]
    E0 = design.resolve(paper_config(), known_arm(paper_config()), make_camera)[1]["adaptation.jacobian_ceiling"]
    assert E == pytest.approx(E0, rel=1e-9) and E > 1.5


def test_rfc_check_says_the_ceiling_and_where_it_came_from():
    from rfc.experiments import with_changes
    from rfc import preflight

    auto = preflight.check(paper_config())
    E = auto.cfg["adaptation"]["jacobian_ceiling"]
    line = [f.message for f in auto.findings if f.check == "ceiling"]
    assert len(line) == 1 and line[0].startswith(f"adaptation.jacobian_ceiling = {E:.4g} (auto: 1.5 × ")
    assert "hypotheses of the [uncertainty] bounds" in line[0]
    given = preflight.check(with_changes(paper_config(), {"adaptation": {"jacobian_ceiling": 2.5}}))
    line = [f.message for f in given.findings if f.check == "ceiling"]
    assert line == ["adaptation.jacobian_ceiling = 2.5 (given in the config): the projection keeps 0.1 <= "
                    "λ(sym(Ĵ Ĵ₀⁺)) <= 2.5"]
