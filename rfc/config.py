"""Experiment configuration: a TOML file checked against a schema.

Every key is declared in :data:`SCHEMA` with its type, default and allowed range.
An unknown key, a wrong type or a value out of range raises
:class:`rfc.errors.ConfigError` naming the dotted key, the value and what is allowed.
The table ``[paper]`` is free-form: it records the paper's own values beside the
ones used and is copied into the summary, never read by the simulation.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

from .errors import ConfigError

REQUIRED = object()


@dataclass(frozen=True)
class Field:
    kind: str  # "float", "int", "bool", "str", "floats", "bools", "matrix" (number | list | list of lists)
    default: Any = REQUIRED
    allowed: str = ""
    check: Callable[[Any], bool] | None = None
    length: int | None = None
    choices: tuple | None = None
    auto: bool = False  # the design step (rfc.design) can fill it: the value "auto"


def _f(default=REQUIRED, lo=None, hi=None, lo_open=False, hi_open=False):
    def check(v):
        if not math.isfinite(v):
            return False
        if lo is not None and (v <= lo if lo_open else v < lo):
            return False
        if hi is not None and (v >= hi if hi_open else v > hi):
            return False
        return True

    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {lo}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {hi}")
    allowed = "a finite number" + (" " + " and ".join(parts) if parts else "")
    return Field("float", default, allowed, check)


def _vec(n, default=REQUIRED, positive=False):
    return Field("floats", default, f"{n} finite numbers" + (" >= 0" if positive else ""),
                 (lambda v: all(math.isfinite(x) and x >= 0 for x in v)) if positive else
                 (lambda v: all(math.isfinite(x) for x in v)), length=n)


def _int(default=REQUIRED, lo=None, even=False):
    allowed = "an integer" + (f" >= {lo}" if lo is not None else "") + (", even" if even else "")
    return Field("int", default, allowed, lambda v: (lo is None or v >= lo) and (not even or v % 2 == 0))


def _choice(default, *choices):
    return Field("str", default, "one of " + ", ".join(repr(c) for c in choices), choices=choices)


def _gain(default):
    return Field("matrix", default, "a number > 0, a list of numbers > 0 (diagonal) or an SPD matrix")


def _opt(lo=None, hi=None, what=""):
    """An optional number: absent (None) unless written."""
    f = _f(None, lo, hi)
    return Field("float", None, f.allowed + (f" ({what})" if what else ""), f.check)


def _auto_vec(n, what, positive=False):
    """n finite numbers, or "auto" (filled by rfc.design)."""
    return Field("floats_or_auto", "auto", f"{n} finite numbers{' > 0' if positive else ''}, or \"auto\": {what}",
                 lambda v: v == "auto" or (len(v) == n and all(math.isfinite(x) and (x > 0 or not positive)
                                                                 for x in v)), auto=True)


def _per_joint(unit: str):
    """One number >= 0 for every joint, or a list of them, one per joint (its length checked at build)."""
    return Field("float_or_floats", 0.0, f"a number >= 0 or a list of numbers >= 0, one per joint ({unit})",
                 lambda v: all(math.isfinite(x) and x >= 0 for x in (v if isinstance(v, list) else [v]))
                 and v != [])


def _range(lo=None, hi=None, unit=""):
    """A declared bound [low, high] of an unknown (the [uncertainty] table); [] = the nominal value only;
    "auto" (the default: the key absent) = the documented default bound about the nominal value
    (:data:`rfc.design.DEFAULT_BOUNDS`, issue #16)."""
    lims = (f" within [{lo}, {hi}]" if lo is not None and hi is not None else f" >= {lo}" if lo is not None else "")
    return Field("floats_or_auto", "auto", f"[] (known: the nominal value), [low, high]{lims}, low <= high{unit}, "
                 "or \"auto\" (the default bound about the nominal value, rfc.design.DEFAULT_BOUNDS)",
                 lambda v: v == "auto" or len(v) == 0 or (len(v) == 2 and all(map(math.isfinite, v)) and v[0] <= v[1]
                                                          and (lo is None or v[0] >= lo) and (hi is None or v[1] <= hi)),
                 auto=True)


#: the allowed ranges of uncertainty.marker_scale and uncertainty.marker_rotate_deg
MARKER_SCALE_LIMITS = (0.01, 100.0)
MARKER_ROTATE_LIMITS = (-180.0, 180.0)


def _marker_range(lims, what: str):
    """A declared marker bound [low, high] (issue #18 item 3; rfc.reach.marker_hypotheses): [] (the default, absent:
    no marker hypotheses, the nominal markers alone) or [low, high] within ``lims``, low <= high; only with m > 1
    markers (rfc.config.check_marker_bounds)."""
    lo, hi = lims
    return Field("floats", [], f"[] (absent: the nominal markers alone) or [low, high] within [{lo:g}, {hi:g}], "
                 f"low <= high ({what}; only with m > 1 markers)",
                 lambda v: len(v) == 0 or (len(v) == 2 and all(map(math.isfinite, v)) and lo <= v[0] <= v[1] <= hi))


def _px(what: str, positive: bool = True):
    """An optional pixel quantity of ``[camera.*.intrinsics]`` (absent unless written; kind = "pinhole" needs it)."""
    return Field("float", None, (f"a finite number > 0 (px; {what})" if positive else f"a finite number (px; {what})"),
                 (lambda v: math.isfinite(v) and v > 0) if positive else math.isfinite)


#: ``[camera.true.intrinsics]`` / ``[camera.nominal.intrinsics]``: the pixel camera's K and image size
#: (rfc.camera.PinholeCamera.pinhole); only with kind = "pinhole". A sub-table, so that its ``height``
#: (px) cannot be confused with the camera's ``height`` above the plane (m).
INTRINSICS = {
    "fx": _px("the focal length along u, alpha_u"),
    "fy": _px("the focal length along v, alpha_v"),
    "cx": _px("the principal point's u, 0 < cx < width", positive=False),
    "cy": _px("the principal point's v, 0 < cy < height", positive=False),
    "skew": _px("K[0, 1]; absent: 0", positive=False),
    "width": _px("the image width: the sensor is 0 <= u <= width"),
    "height": _px("the image height: the sensor is 0 <= v <= height"),
}
#: What kind = "pinhole" needs in its intrinsics sub-table (skew may be absent: 0).
PINHOLE_REQUIRED = ("fx", "fy", "cx", "cy", "width", "height")
#: The largest image side and focal length accepted (px).
MAX_PIXELS = 1e6

CAMERA = {
    "kind": _choice("psd", "psd", "pinhole"),
    "target": _vec(2),
    "height": _f(REQUIRED, 0.0, lo_open=True),
    "tilt_deg": _f(0.0, -60.0, 60.0),
    "tilt_axis": _vec(3, [1.0, 0.0, 0.0]),
    "focal_scale": _f(1.0, 0.0, lo_open=True),
    "roll_deg": _f(0.0, -180.0, 180.0),
    "tilt_azimuth_deg": _opt(-360.0, 360.0, "deg; when given, tilt_axis = (cos, sin, 0) of it: a horizontal axis"),
    "intrinsics": INTRINSICS,
}

SCHEMA: dict[str, Any] = {
    "name": Field("str", "experiment"),
    "description": Field("str", ""),
    "robot": {
        "urdf": Field("str", ""),
        "example_robot_data": Field("str", ""),
        "flange": Field("str", "", "a frame name, or empty: the example-robot-data robot's own (tool0, panda_hand, "
                        "...: rfc.robot.EXAMPLE_ROBOTS), else the frame named 'flange'"),
        "plane_height": Field("float_or_auto", "auto", "the height of the motion plane (m), or \"auto\": the "
                              "height of the nominal tool tip at the reference configuration (rfc.design; with m > 1 "
                              "markers, declared marker bounds and kind = \"pattern\": the height within +-0.14 m of "
                              "it that reaches the most marker hypotheses, rfc.reach)",
                              lambda v: v == "auto" or math.isfinite(v), auto=True),
        "lock_joints": Field("strs", [], "a list of joint names, each locked at its neutral position"),
    },
    "tool": {
        "true_offset": _vec(3),
        "true_length": _opt(0.0, None, "m; when given, the true offset's in-plane part is "
                            "(true_length cos true_angle_deg, true_length sin true_angle_deg)"),
        "true_angle_deg": _opt(-180.0, 180.0, "deg, the grasp angle about the flange z; used with true_length"),
        "true_mass": _f(0.0, 0.0),
        "nominal_offset": _vec(3),
        "true_markers": Field("rects", [], "a list of m marker offsets [x, y, z] (m, flange frame; issue #18), marker 1 "
                              "the tip (equal to tool.true_offset); [] = one marker, the tip"),
        "nominal_markers": Field("rects", [], "the nominal guesses of tool.true_markers: m offsets [x, y, z] (m, flange "
                                 "frame), marker 1 equal to tool.nominal_offset; [] = one marker, the tip"),
    },
    "dynamics": {
        "nominal_scale": _f(1.0, 0.0, lo_open=True),
    },
    "camera": {
        "true": CAMERA,
        "nominal": CAMERA,
        "sensor": {
            "rate_hz": _f(1000.0, 0.0, lo_open=True),
            "noise_std": _f(0.0, 0.0),
            "velocity": _choice("exact", "exact", "filtered"),
            "velocity_filter_s": _f(0.01, 0.0, lo_open=True),
            # sensor faults (rfc.camera.CameraSensor; docs/reliability.md, "Sensor faults"), all off by default
            "latency_s": _f(0.0, 0.0),
            "dropout_p": _f(0.0, 0.0, 1.0, hi_open=True),
            "dropout_burst_s": _f(0.0, 0.0),
            "occluders": Field("rects", [], "a list of rectangles [x0, y0, x1, y1] (image units, finite, x0 < x1 and "
                               "y0 < y1), each optionally with [..., t_from, t_to] (s, t_from < t_to: there only while "
                               "t_from <= t < t_to): the image regions where the tip is not measured",
                               lambda v: all(len(r) in (4, 6) and all(map(math.isfinite, r)) and r[0] < r[2]
                                             and r[1] < r[3] and (len(r) == 4 or r[4] < r[5]) for r in v)),
        },
    },
    "regions": {
        "x_E": _auto_vec(2, "the trajectory's centre"),
        "a": _auto_vec(2, "96 % of the room between x_E and the sensor's edge", positive=True),
        "n_E": _int(4, lo=2, even=True),
        "kappa": _f(0.6, 0.0, 1.0, lo_open=True, hi_open=True),
        "xb_plus": _auto_vec(2, "x_E + 0.9 a"),
        "xb_minus": _auto_vec(2, "x_E - 0.9 a"),
        "delta": _f(0.5, 0.0, 1.0, lo_open=True),
        "N": _int(4, lo=4, even=True),
    },
    "cartesian": {
        "centre": Field("floats_or_auto", "auto", "3 finite numbers (m), or \"auto\": the flange position that puts the "
                        "nominal tool tip at the trajectory's centre in the nominal camera (rfc.design)",
                        lambda v: v == "auto" or (len(v) == 3 and all(map(math.isfinite, v))), auto=True),
        "half_width": _vec(3, positive=True),
        "constrain": Field("bools", [True, True, False], "3 booleans", length=3),
        "potential": _choice("bounded", "bounded", "paper"),
        "saturation_m": _f(0.01, 0.0, lo_open=True),
        "fade_s": _f(3.0, 0.0),
        "reach_speed": _f(0.2, 0.0, lo_open=True),
        "seek": Field("bool", True, "true or false (spec 8.5 e: move the box through the flange positions the "
                      "[uncertainty] bounds allow while the tip is unseen)"),
        "seek_speed": _f(0.05, 0.0, lo_open=True),
        "settle_speed": _f(0.01, 0.0, lo_open=True),
        "settle_s": _f(0.5, 0.0, lo_open=True),
    },
    "controller": {
        "reference": _choice("clock", "clock", "paper"),
        "T_w": _f(2.0, 0.0, lo_open=True),
        # x_hat between camera frames: "predict" with the controller's own x_hat_dot (22), "hold" the last
        # frame; observer_gain K: weight of a new frame (1: x_hat = the frame, as at the control rate);
        # "auto": the steady-state Kalman gain from adaptation.noise_level, camera.sensor.rate_hz and
        # prediction_noise (rfc.design.observer_gain; 1 without declared noise)
        "between_frames": _choice("predict", "predict", "hold"),
        "observer_gain": Field("float_or_auto", "auto", "a finite number > 0.0 and <= 1.0, or \"auto\": the steady-state Kalman "
                               "gain for the declared noise adaptation.noise_level at the camera's rate (rfc.design; "
                               "1 without declared noise)",
                               lambda v: v == "auto" or (math.isfinite(v) and 0.0 < v <= 1.0), auto=True),
        # beta of the alpha-beta observer (the prediction's velocity error, rfc.adaptation.alpha_beta_update); 0: off
        "observer_velocity_gain": Field("float_or_auto", "auto", "a number in [0, 1], or \"auto\": beta = (1 - K) K^2 / (2 - K) "
                                        "(Benedict-Bordner's, weighted by 1 - K) for K = controller.observer_gain; 0: a "
                                        "position-only observer",
                                        lambda v: v == "auto" or (math.isfinite(v) and 0.0 <= v <= 1.0), auto=True),
        # the time over which a new frame's correction of x_hat enters it (at most one frame period; 0: at once)
        "spread_s": _f(0.01, 0.0),
        # sqrt(q): the intensity of the random walk the prediction error of x_hat makes between frames
        "prediction_noise": _f(0.0058, 0.0, lo_open=True),
        # e: a persistent error of the predicted image velocity, as a fraction of the trajectory's r|omega|
        "prediction_bias": _f(0.07, 0.0),
        # spec 9.1: how long the image terms act on the observer's prediction after a lost measurement at full
        # weight (then they fade out over as long again); "auto": rfc.controller.auto_hold_s(camera.sensor.rate_hz)
        "hold_s": Field("float_or_auto", "auto", "a finite number >= 0 (s; 0: no hold), or \"auto\": "
                        "max(0.05 s, 3 frame periods of camera.sensor.rate_hz)",
                        lambda v: v == "auto" or (math.isfinite(v) and v >= 0), auto=True),
        # the time over which the image terms come back after a loss that faded them (rfc.controller)
        "reentry_s": _f(1.0, 0.0, lo_open=True),
        # spec 9.2: the declared delivery latency of the camera's measurements (nominal, never the true one)
        "latency_s": _f(0.0, 0.0),
        # beta in [0, 1]: how much of the frame's own measured velocity moves it forward (rfc.controller.observe)
        "latency_velocity_weight": Field("float_or_auto", "auto", "a number in [0, 1], or \"auto\": "
                                         "min(1, (0.03 s / controller.latency_s)^2)",
                                         lambda v: v == "auto" or (math.isfinite(v) and 0.0 <= v <= 1.0), auto=True),
        # issue #18 item 4, m > 1 markers: k_null of the null-space posture term q_r_dot += N psi, psi = -k_null grad H
        # (rfc.redundancy; 0: off), the margin mu (fraction of each joint's URDF range where H starts) and the band
        # delta_N (of f_E, outside the external region) over which a measured marker's rows leave the projector
        "null_space_gain": _f(0.0, 0.0),
        "null_space_margin": _f(0.25, 0.0, 0.5, lo_open=True),
        "null_space_band": _f(0.5, 0.0, lo_open=True),
    },
    "adaptation": {
        "form": _choice("scaled", "scaled", "raw"),
        "projection": Field("bool", True, "true or false"),
        "depth_floor": _f(0.5, 0.0, 1.0, lo_open=True, hi_open=True),
        "jacobian_margin": _f(0.1, 0.0, 1.0, lo_open=True, hi_open=True),
        # E: the projection also keeps lambda_max(sym(J_hat J_hat_0^+)) <= E (0: no ceiling); "auto": from the
        # [uncertainty] bounds (rfc.design.jacobian_ceiling: 1.5 x the hypotheses' largest lambda_max; issue #16)
        "jacobian_ceiling": Field("float_or_auto", "auto", "a finite number >= 0 (0: no ceiling; else > "
                                  "adaptation.jacobian_margin), or \"auto\": 1.5 x the largest lambda_max(sym(J J0^+)) "
                                  "over the hypotheses of the [uncertainty] bounds (rfc.design.jacobian_ceiling)",
                                  lambda v: v == "auto" or (math.isfinite(v) and v >= 0), auto=True),
        # the dead zone (rfc.adaptation.DeadZone): the declared image noise level sigma_n
        # (image units per coordinate, nominal knowledge: the sensor's datasheet; 0 = off)
        # and the multiple c of it below which nothing adapts (full rate from 2 c sigma_n)
        "noise_level": _f(0.0, 0.0),
        "dead_zone": _f(3.0, 0.0, 100.0, lo_open=True),
        # which laws the dead zone scales: "dynamic" (29) only, or "all" of (29)-(31) (docs/theory.md, "Noise")
        "dead_zone_laws": _choice("dynamic", "dynamic", "all"),
        # the bound on the relative rate |dtheta_k,i/dt| / s_i of (30)-(31) (1/s; 0: none; rfc.adaptation._rate_factor)
        "rate_limit": _f(30.0, 0.0),
        # true: a step toward rank loss of Ĵ is bounded by r̄ σ_min/σ_max(Ĵ), so r̄ bounds Ĵ⁺'s relative rate
        # (docs/theory.md; on by default since issue #16)
        "rate_conditioning": Field("bool", True, "true or false"),
        # issue #18: the mirror guard delta of the stacked law (m >= 3; rfc.markers.mirror_factor): theta_k's and
        # theta_z's rates times smoothstep((A/A_d)/delta) of the signed areas of markers 1, 2, 3; 0: off (bit for bit)
        "mirror_guard": _f(0.0, 0.0, 1.0),
        # issue #18: eps_s of the stacked law's Jacobian projection, lambda_min(sym(J_hat J_hat_0^+)) >= eps_s with every
        # marker seen (m > 1; rfc.markers.MarkerProjection.stacked); "auto": rfc.markers.STACKED_MARGIN x
        # adaptation.jacobian_margin (0.2 x 0.1 = 0.02 by default, as before the key); 0: off
        "stacked_margin": Field("float_or_auto", "auto", "a finite number >= 0 and < 1 (0: off), or \"auto\": "
                                "rfc.markers.STACKED_MARGIN x adaptation.jacobian_margin",
                                lambda v: v == "auto" or (math.isfinite(v) and 0 <= v < 1), auto=True),
    },
    # the union of the keys of every kind (rfc.trajectory.KIND_KEYS says which kind uses which; a key that
    # the kind does not use, or a missing one it needs, is refused by validate())
    "trajectory": {
        "kind": _choice("circle", "setpoint", "circle", "lemniscate", "lissajous", "waypoints", "table", "pattern",
                        "markers", "points"),
        "centre": Field("floats", None, "2 finite numbers (image units)", lambda v: all(map(math.isfinite, v)),
                        length=2),
        "radius": _opt(0.0),  # 0: a set-point (x_v = 0), issue #16
        "omega": Field("float", None, "a finite non-zero number (rad/s)", lambda v: math.isfinite(v) and v != 0),
        "phase": _opt(-1e3, 1e3, "rad"),
        "amplitude": Field("floats", None, "2 finite numbers >= 0 (image units)",
                           lambda v: all(math.isfinite(x) and x >= 0 for x in v), length=2),
        "frequencies": Field("floats", None, "2 integers in [1, 1000]",
                             lambda v: all(math.isfinite(x) and x == int(x) and 1 <= x <= 1000 for x in v), length=2),
        "points": Field("rects", None, "a list of at least 2 image points [x_h, x_v] (finite, image units)",
                        lambda v: len(v) >= 2 and all(len(p) == 2 and all(map(math.isfinite, p)) for p in v)),
        "times": Field("floats", None, "one time (s) per point, the first 0, strictly increasing",
                       lambda v: len(v) >= 2 and v[0] == 0 and all(math.isfinite(x) for x in v)
                       and all(b > a for a, b in zip(v, v[1:]))),
        "file": Field("str", None, "a CSV file of rows t, x_h, x_v (path relative to the config file)",
                      lambda v: v != ""),
        "periodic": Field("bool", None, "true or false"),
        # kind = "pattern" (issue #18): the nominal pattern's image moved by a similarity transform
        "path": Field("str", None, "one of 'setpoint', 'circle', 'lemniscate', 'lissajous', 'waypoints', 'table'",
                      choices=("setpoint", "circle", "lemniscate", "lissajous", "waypoints", "table")),
        "pivot": Field("str", None, "one of 'first', 'centroid'", choices=("first", "centroid")),
        "pattern": Field("rects", None, "one image point [x_h, x_v] per marker (finite, image units): the nominal "
                         "pattern's image at rest; absent: computed from nominal knowledge (rfc.setup.nominal_pattern)",
                         lambda v: len(v) >= 1 and all(len(p) == 2 and all(map(math.isfinite, p)) for p in v)),
        "rotation_deg": _opt(0.0, 180.0, "deg"),
        "rotation_omega": Field("float", None, "a finite non-zero number (rad/s)", lambda v: math.isfinite(v) and v != 0),
        "rotation_phase": _opt(-1e3, 1e3, "rad"),
        "spin_deg_s": Field("float", None, "a finite non-zero number in [-3600, 3600] (deg/s)",
                            lambda v: math.isfinite(v) and v != 0 and abs(v) <= 3600),
        "scale_amplitude": _opt(0.0, 0.9),
        "scale_omega": Field("float", None, "a finite non-zero number (rad/s)", lambda v: math.isfinite(v) and v != 0),
        "scale_phase": _opt(-1e3, 1e3, "rad"),
        # kind = "markers" (issue #18): one trajectory table of a one-point kind per marker
        "markers": Field("tables", None, "a non-empty list of tables, one trajectory of a one-point kind per marker "
                         "(each checked as a [trajectory] table)", lambda v: len(v) >= 1),
    },
    "gains": {
        "k_p": _f(1.0, 0.0, lo_open=True),
        "alpha_x": _f(1.0, 0.0),
        "alpha_r": Field("float_or_auto", "auto", "a finite number >= 0, or \"auto\": the saturated pull "
                         "of the bounded potential moves the flange at cartesian.reach_speed (rfc.design)",
                         lambda v: v == "auto" or (math.isfinite(v) and v >= 0), auto=True),
        "K_s": Field("matrix_or_auto", "auto", "a number > 0, a list of numbers > 0 (diagonal) or an SPD matrix, or "
                     "\"auto\": a quarter of the explicit-Euler bound 2 / (dt max lambda(M^-1)) over the box",
                     auto=True),
        "L_d": Field("matrix", 3.0, "a number >= 0, a list or an SPD matrix (0 turns the adaptation off)"),
        "L_k": Field("matrix", 10.0, "a number >= 0, a list or an SPD matrix (0 turns the adaptation off)"),
        "L_z": Field("matrix", 0.01, "a number >= 0, a list or an SPD matrix (0 turns the adaptation off)"),
        "k_xE": _f(1.0, 0.0, lo_open=True),
        "k_T": _f(1.0, 0.0, lo_open=True),
        # issue #18: the weak-direction metric W of the stacked law's reference velocity (rfc.markers, m > 1 only;
        # docs/theory.md "A weak-direction gain"): beta = weak_gain x, lambda = weak_damping x sigma_min^2 of the
        # nominal Z0^-1 J0 at the design's pose; 0: off (W = I, the law as before, bit for bit)
        "weak_gain": _f(0.0, 0.0, 1e6),
        "weak_damping": _f(1.0, 0.0, 1e6, lo_open=True),
        # issue #18 (branch chatter20): which J-tilde W is built from at each step: "estimate" (Z^-1 J of the
        # adapted estimate, as before) or "nominal" (Z0^-1 J0 of the nominal markers and camera at the same q and x)
        "weak_basis": _choice("estimate", "estimate", "nominal"),
        # issue #18 (branch chatter20): how W's rows are activated as markers enter: "per_marker" (marker a's rows
        # x g_a, as before) or "all_markers" (the unweighted rows of every marker, W - I x the product of every g_a)
        "weak_activation": _choice("per_marker", "per_marker", "all_markers"),
    },
    "start": {
        "q": Field("floats_or_auto", "auto", "joint positions (rad), one angle per joint (continuous ones too), or \"auto\": the nominal tool "
                   "tip start.outside_m outside the nominal camera's view in the direction start.side_deg (rfc.design)",
                   lambda v: v == "auto" or all(map(math.isfinite, v)), auto=True),
        "outside_m": _f(0.1, 0.0, lo_open=True),
        "side_deg": _f(180.0, -360.0, 360.0),
        "elbow": _choice("auto", "auto", "up", "down"),
        "q_ref": Field("floats", [], "joint positions (rad), one angle per joint, or empty for the arm's ready posture: "
                       "where the design's inverse kinematics begins (it keeps this elbow)",
                       lambda v: all(map(math.isfinite, v))),
        "qd": Field("floats", [], "joint velocities (rad/s), one per joint, or empty for zero",
                    lambda v: all(map(math.isfinite, v))),
    },
    "sim": {
        "duration": _f(60.0, 0.0, lo_open=True),
        "dt": _f(1e-3, 0.0, 0.1, lo_open=True),
        "qr_dd": _choice("filtered", "filtered", "exact"),
        "qr_dd_filter_s": _f(0.005, 0.0, lo_open=True),
        "log_every": _int(1, lo=1),
        "saturate": Field("bool", False, "true or false"),
        "seed": _int(0, lo=0),
        "max_joint_speed": _f(100.0, 0.0, lo_open=True),
        "jacobian_tol": _f(1e-8, 0.0, lo_open=True),
        "b_margin_tol": _f(0.01, 0.0, 1.0, lo_open=True, hi_open=True),
        # issue #16: a commanded torque above this multiple of the URDF's effort limit (or not finite) stops
        # the run at that step with the outcome torque_limit (0: only a non-finite torque stops it)
        "torque_limit_factor": _f(4.0, 0.0),
        "plant": _choice("pinocchio", "pinocchio", "mujoco"),
        # issue #19: the closed loop compiled end to end (rfc.compiled) or today's Python loop (the reference)
        "loop": _choice("auto", "auto", "compiled", "python"),
    },
    "plant": {  # the true plant's unmodelled joint effects (rfc.plants; sim.plant = "mujoco"): never told the controller
        "damping": _per_joint("N m s/rad"),
        "friction": _per_joint("N m, Coulomb"),
        "armature": _per_joint("kg m^2"),
        "limits": Field("bool", False, "true or false"),
    },
    "uncertainty": {  # declared bounds on the unknowns (nominal knowledge): the design, pre-flight and seek use them
        "tool_length_m": _range(0.0, None, " (m)"),
        "tool_angle_deg": _range(-180.0, 180.0, " (deg, grasp angle about the flange z)"),
        "camera_height_m": _range(0.0, None, " (m above the plane)"),
        "camera_tilt_deg": _range(0.0, 60.0, " (deg about any horizontal axis)"),
        "camera_roll_deg": _range(-180.0, 180.0, " (deg)"),
        "camera_focal_scale": _range(1e-3, 1e3),
        "camera_target_x_m": _range(None, None, " (m)"),
        "camera_target_y_m": _range(None, None, " (m)"),
        # issue #18 item 3: the markers' declared bounds (rfc.reach; the model of rfc.sweep.about_nominal), m > 1 only
        "marker_scale": _marker_range(MARKER_SCALE_LIMITS, "a factor on each coordinate of a nominal marker's offset "
                                      "from the nominal tip"),
        "marker_rotate_deg": _marker_range(MARKER_ROTATE_LIMITS, "deg, the pattern turned about the flange z through "
                                           "the tip"),
    },
    "paper": Field("table", {}),
}


def _type_ok(kind, v) -> bool:
    num = (int, float)
    if kind == "float":
        return isinstance(v, num) and not isinstance(v, bool)
    if kind == "int":  # TOML integers are 64-bit
        return isinstance(v, int) and not isinstance(v, bool) and -2**63 <= v < 2**63
    if kind == "bool":
        return isinstance(v, bool)
    if kind == "str":
        return isinstance(v, str)
    if kind == "floats":
        return isinstance(v, list) and all(isinstance(x, num) and not isinstance(x, bool) for x in v)
    if kind == "floats_or_auto":
        return v == "auto" or _type_ok("floats", v)
    if kind == "float_or_auto":
        return v == "auto" or _type_ok("float", v)
    if kind == "float_or_floats":
        return _type_ok("float", v) or _type_ok("floats", v)
    if kind == "matrix_or_auto":
        return v == "auto" or _type_ok("matrix", v)
    if kind == "strs":
        return isinstance(v, list) and all(isinstance(x, str) for x in v)
    if kind == "bools":
        return isinstance(v, list) and all(isinstance(x, bool) for x in v)
    if kind == "table":
        return isinstance(v, dict)
    if kind == "tables":
        return isinstance(v, list) and all(isinstance(x, dict) for x in v)
    if kind == "rects":
        return isinstance(v, list) and all(_type_ok("floats", r) for r in v)
    if kind == "matrix":
        if isinstance(v, num) and not isinstance(v, bool):
            return True
        if isinstance(v, list):
            return all(_type_ok("floats", row) for row in v) if v and isinstance(v[0], list) else _type_ok("floats", v)
    return False


_TYPE_NAMES = {"float": "a number", "int": "a (64-bit) integer", "bool": "true or false", "str": "a string",
               "floats": "a list of numbers", "floats_or_auto": "a list of numbers or \"auto\"",
               "float_or_auto": "a number or \"auto\"", "float_or_floats": "a number or a list of numbers",
               "matrix_or_auto": "a number, a list, a matrix or \"auto\"",
               "strs": "a list of strings", "rects": "a list of lists of numbers",
               "bools": "a list of booleans", "table": "a table", "tables": "a list of tables",
               "matrix": "a number, a list of numbers or a list of lists"}


def _matrix_problem(v, allow_zero: bool) -> str | None:
    """Why a "matrix" value (number | diagonal list | list of lists) is not allowed, or None.

    The size is checked when the controller is built (it needs the number of
    parameters); everything else here, so the message quotes what was written.
    """
    sign = ">= 0" if allow_zero else "> 0"
    off = " (0 switches the adaptation off)" if allow_zero else ""
    if not isinstance(v, list):
        if not math.isfinite(v):
            return f"a finite number {sign}{off}"
        if v < 0 or (v == 0 and not allow_zero):
            return f"a number {sign}{off}"
        return None
    if not v:
        return "a number, a non-empty list of numbers (the diagonal) or a square matrix; got an empty list"
    if not isinstance(v[0], list):
        if not all(math.isfinite(x) for x in v):
            return "a list of finite numbers (the diagonal)"
        if allow_zero and all(x == 0 for x in v):
            return None
        if not all(x > 0 for x in v):
            return ("a diagonal with every entry > 0" + (", or all 0 to switch the adaptation off" if allow_zero
                                                          else ""))
        return None
    n = len(v)
    if any(len(row) != n for row in v):
        return f"a square matrix: {n} rows of {n} numbers each (row lengths {[len(r) for r in v]})"
    if not all(math.isfinite(x) for row in v for x in row):
        return "a matrix of finite numbers"
    if allow_zero and all(x == 0 for row in v for x in row):
        return None
    if any(abs(v[i][j] - v[j][i]) > 1e-9 * max(1.0, abs(v[i][j])) for i in range(n) for j in range(i)):
        return "a symmetric matrix"
    import numpy as np

    if np.linalg.eigvalsh(np.array(v, dtype=float)).min() <= 0:
        return "a symmetric positive definite matrix" + (", or all 0" if allow_zero else "")
    return None


def _validate(schema: dict, data: dict, prefix: str) -> dict:
    if not isinstance(data, dict):
        raise ConfigError(prefix.rstrip("."), data, "a table")
    out = {}
    for key in data:
        if key not in schema:
            raise ConfigError(prefix + key, data[key], "a known key: unknown key; this table allows "
                              + ", ".join(sorted(schema)))
    for key, spec in schema.items():
        dotted = prefix + key
        if isinstance(spec, dict):
            out[key] = _validate(spec, data.get(key, {}), dotted + ".")
            continue
        if key not in data:
            if spec.default is REQUIRED:
                raise ConfigError(dotted, None, f"a value ({spec.allowed or _TYPE_NAMES[spec.kind]}); it is required")
            out[key] = copy.deepcopy(spec.default)
            continue
        v = data[key]
        if v is None and spec.default is None:  # an optional key left unset (a resolved config keeps it)
            out[key] = None
            continue
        if not _type_ok(spec.kind, v):
            raise ConfigError(dotted, v, f"{_TYPE_NAMES[spec.kind]}" + (f" ({spec.allowed})" if spec.allowed else ""))
        if spec.kind in ("matrix", "matrix_or_auto") and v != "auto":
            problem = _matrix_problem(v, allow_zero=">= 0" in spec.allowed)
            if problem is not None:
                raise ConfigError(dotted, v, problem)
        if spec.kind == "float" or (spec.kind in ("float_or_auto", "float_or_floats") and not isinstance(v, (str, list))):
            v = float(v)
        if spec.kind == "float_or_floats" and isinstance(v, list):
            v = [float(x) for x in v]
        if spec.kind == "floats" or (spec.kind == "floats_or_auto" and v != "auto"):
            v = [float(x) for x in v]
        if spec.kind == "rects":
            v = [[float(x) for x in r] for r in v]
        if spec.length is not None and len(v) != spec.length:
            raise ConfigError(dotted, v, spec.allowed or f"{spec.length} entries")
        if spec.choices is not None and v not in spec.choices:
            raise ConfigError(dotted, v, spec.allowed)
        if spec.check is not None and not spec.check(v):
            raise ConfigError(dotted, v, spec.allowed)
        out[key] = v
    return out


def validate(data: dict) -> dict:
    """Check a parsed config against :data:`SCHEMA`; return it with defaults filled in."""
    cfg = _validate(SCHEMA, data, "")
    robot = cfg["robot"]
    if bool(robot["urdf"]) == bool(robot["example_robot_data"]):
        raise ConfigError("robot.urdf", robot["urdf"], "exactly one of robot.urdf and robot.example_robot_data")
    tool = cfg["tool"]
    if tool["true_angle_deg"] is not None and tool["true_length"] is None:
        raise ConfigError("tool.true_angle_deg", tool["true_angle_deg"], "given together with tool.true_length")
    if tool["true_length"] is not None:  # the polar form defines the offset's in-plane part
        ang = math.radians(tool["true_angle_deg"] or 0.0)
        tool["true_offset"] = [tool["true_length"] * math.cos(ang), tool["true_length"] * math.sin(ang),
                               tool["true_offset"][2]]
    check_marker_bounds(cfg["uncertainty"], check_markers(tool))
    for which in ("true", "nominal"):
        cam = cfg["camera"][which]
        if cam["tilt_azimuth_deg"] is not None:
            az = math.radians(cam["tilt_azimuth_deg"])
            cam["tilt_axis"] = [math.cos(az), math.sin(az), 0.0]
    check_cameras(cfg)
    if "prediction_noise" not in (data.get("controller") or {}):  # the default follows the image unit
        cfg["controller"]["prediction_noise"] = PREDICTION_NOISE_V * image_scale(cfg["camera"]["nominal"])
    rg = cfg["regions"]
    if "auto" not in (rg["xb_minus"], rg["xb_plus"]) and any(b <= a for a, b in zip(rg["xb_minus"], rg["xb_plus"])):
        raise ConfigError("regions.xb_minus", cfg["regions"]["xb_minus"],
                          f"each entry < regions.xb_plus = {cfg['regions']['xb_plus']}")
    if cfg["sim"]["duration"] < cfg["sim"]["dt"]:
        raise ConfigError("sim.duration", cfg["sim"]["duration"], f">= sim.dt = {cfg['sim']['dt']}")
    for key in ("camera.true.tilt_axis", "camera.nominal.tilt_axis", "tool.true_offset", "tool.nominal_offset"):
        table, last = key.rsplit(".", 1)
        node = cfg
        for k in table.split("."):
            node = node[k]
        v = node[last]
        length = math.sqrt(sum(x * x for x in v)) if all(abs(x) < 1e150 for x in v) else math.inf
        if not math.isfinite(length) or (key.endswith("tilt_axis") and length == 0.0):
            raise ConfigError(key, v, "a vector of finite length" + (", not zero" if key.endswith("axis") else "")
                              + " (each entry below 1e150 in size)")
    for key in ("robot.plane_height", "camera.true.height", "camera.true.target", "camera.nominal.height",
                "camera.nominal.target", "cartesian.centre", "cartesian.half_width"):
        node = cfg
        for k in key.split("."):
            node = node[k]
        if node != "auto" and any(abs(x) > MAX_LENGTH_M for x in (node if isinstance(node, list) else [node])):
            raise ConfigError(key, node, f"lengths of at most {MAX_LENGTH_M:g} m in size (a camera's geometry "
                              "is lost in rounding beyond that)")
    for key in ("camera.true", "camera.nominal"):
        fs = cfg["camera"][key.split(".")[1]]["focal_scale"]
        if not MIN_FOCAL_SCALE <= fs <= MAX_FOCAL_SCALE:
            raise ConfigError(key + ".focal_scale", fs, f"a number in [{MIN_FOCAL_SCALE:g}, {MAX_FOCAL_SCALE:g}] "
                              "(a factor on the PSD's 25 mm focal length; beyond, the footprint degenerates)")
    sensor = cfg["camera"]["sensor"]
    from .camera import check_latency, dropout_schedule

    try:  # the ring's size and the burst model's limits (rfc.camera)
        check_latency(sensor["latency_s"], sensor["rate_hz"])
        dropout_schedule(sensor["dropout_p"], sensor["dropout_burst_s"], sensor["rate_hz"])
    except ConfigError as exc:
        raise ConfigError("camera.sensor." + exc.key, exc.value, exc.allowed) from None
    from .trajectory import check_keys

    check_keys(cfg["trajectory"])
    steps_problem = too_many_steps(cfg["sim"]["duration"], cfg["sim"]["dt"])
    if steps_problem:
        raise ConfigError("sim.duration", cfg["sim"]["duration"], steps_problem)
    return cfg


def check_markers(tool: dict) -> int:
    """The marker keys of ``[tool]`` (issue #18): both lists empty (m = 1, the tip), or both of the same
    m >= 1 rows of 3 finite numbers (m), marker 1 equal to the tip offset (tool.true_offset /
    tool.nominal_offset). Returns m; ConfigError naming the key otherwise."""
    tm, nm = tool.get("true_markers") or [], tool.get("nominal_markers") or []
    if not tm and not nm:
        return 1
    for key, v, tip in (("tool.true_markers", tm, "tool.true_offset"), ("tool.nominal_markers", nm, "tool.nominal_offset")):
        if not v:
            other = "tool.nominal_markers" if key == "tool.true_markers" else "tool.true_markers"
            raise ConfigError(key, v, f"a list of {len(tm) or len(nm)} marker offsets [x, y, z] (m), as {other} has")
        for i, row in enumerate(v):
            if len(row) != 3 or not all(math.isfinite(x) and abs(x) <= MAX_LENGTH_M for x in row):
                raise ConfigError(key, v, f"rows of 3 finite numbers (m, at most {MAX_LENGTH_M:g} in size); "
                                  f"row {i + 1} is {row}")
        if any(abs(a - b) > 1e-12 for a, b in zip(v[0], tool[tip.split(".")[1]])):
            raise ConfigError(key, v, f"marker 1 the tool tip: its first row equal to {tip} = {tool[tip.split('.')[1]]}")
    if len(tm) != len(nm):
        raise ConfigError("tool.nominal_markers", nm, f"as many markers as tool.true_markers ({len(tm)}), got {len(nm)}")
    return len(tm)


def check_marker_bounds(unc: dict, m: int) -> None:
    """``uncertainty.marker_scale`` / ``marker_rotate_deg`` declared with m = 1 (no markers beyond the tip): a
    ConfigError naming the key (the tip's own bounds are tool_length_m and tool_angle_deg)."""
    for key in ("marker_scale", "marker_rotate_deg"):
        if m < 2 and unc.get(key):
            raise ConfigError(f"uncertainty.{key}", unc[key], "[] with one marker (m = 1): the marker bounds need "
                              "m > 1 markers (tool.true_markers / tool.nominal_markers); the tip's own bounds are "
                              "uncertainty.tool_length_m and uncertainty.tool_angle_deg")


#: ``controller.prediction_noise``'s default for the PSD (V/√s); × :func:`image_scale` for another camera.
PREDICTION_NOISE_V = 0.0058


def image_unit(camera: dict) -> str:
    """The image unit of a ``[camera.*]`` table: "V" (kind = "psd") or "px" (kind = "pinhole")."""
    return "px" if camera.get("kind") == "pinhole" else "V"


def image_scale(camera: dict) -> float:
    """Half the image width of a validated ``[camera.*]`` table / the PSD's 5 V (1 for the PSD, 64 for
    640 px): the factor on rfc's absolute image-space constants (:attr:`rfc.camera.PinholeCamera.image_scale`)."""
    if camera.get("kind") != "pinhole":
        return 1.0
    return 0.5 * float(camera["intrinsics"]["width"]) / 5.0


def check_cameras(cfg: dict) -> None:
    """The ``[camera.*]`` kinds and their intrinsics: ConfigError naming the key, the value and what is allowed.

    kind = "psd" takes no ``intrinsics`` (the preset has its own); kind = "pinhole" needs fx, fy,
    cx, cy, width and height (skew may be absent: 0), the principal point inside the image; the true
    and the nominal camera are of one kind (the image unit is the camera's), and a pixel camera's image
    size is known (the same width and height in both)."""
    cams = cfg["camera"]
    for which in ("true", "nominal"):
        cam = cams[which]
        key = f"camera.{which}"
        intr = cam["intrinsics"]
        given = [k for k in INTRINSICS if intr.get(k) is not None]
        if cam["kind"] == "psd":
            if given:
                raise ConfigError(f"{key}.intrinsics.{given[0]}", intr[given[0]],
                                  f"absent with {key}.kind = \"psd\" (the PSD preset has its own intrinsics); "
                                  "set kind = \"pinhole\" to give pixel intrinsics")
            continue
        for k in PINHOLE_REQUIRED:
            if intr.get(k) is None:
                raise ConfigError(f"{key}.intrinsics.{k}", None, f"a value ({INTRINSICS[k].allowed}); "
                                  f"{key}.kind = \"pinhole\" needs fx, fy, cx, cy, width and height")
        for k in ("fx", "fy", "width", "height"):
            if intr[k] > MAX_PIXELS:
                raise ConfigError(f"{key}.intrinsics.{k}", intr[k], f"a finite number in (0, {MAX_PIXELS:g}] px")
        for k, side in (("cx", "width"), ("cy", "height")):
            if not 0.0 < intr[k] < intr[side]:
                raise ConfigError(f"{key}.intrinsics.{k}", intr[k], f"a principal point inside the image: "
                                  f"0 < {k} < {key}.intrinsics.{side} = {intr[side]:g} px")
        if intr["skew"] is not None and abs(intr["skew"]) > max(intr["fx"], intr["fy"]):
            raise ConfigError(f"{key}.intrinsics.skew", intr["skew"], f"a finite number of at most "
                              f"max(fx, fy) = {max(intr['fx'], intr['fy']):g} px in size (0: perpendicular pixel axes)")
    if cams["true"]["kind"] != cams["nominal"]["kind"]:
        raise ConfigError("camera.true.kind", cams["true"]["kind"], f"the kind of camera.nominal.kind = "
                          f"{cams['nominal']['kind']!r}: the true and the nominal camera share one image unit")
    if cams["nominal"]["kind"] == "pinhole":
        for k in ("width", "height"):
            t, n = cams["true"]["intrinsics"][k], cams["nominal"]["intrinsics"][k]
            if t != n:
                raise ConfigError(f"camera.true.intrinsics.{k}", t, f"camera.nominal.intrinsics.{k} = {n:g} px: "
                                  "the image size is known (the regions and the trajectory are in its pixels)")


#: The range of camera.*.focal_scale.
MIN_FOCAL_SCALE, MAX_FOCAL_SCALE = 1e-3, 1e3

#: The largest position or height in the camera geometry (m).
MAX_LENGTH_M = 1e4

#: The most steps one run may take (about 7 h of wall time at 27 µs a step).
MAX_STEPS = 10**9


def too_many_steps(duration: float, dt: float) -> str:
    """Why ``duration / dt`` steps are too many for one run, or "" (a run that would never end)."""
    steps = duration / dt
    if steps > MAX_STEPS:
        return (f"at most {MAX_STEPS:.0e} steps of sim.dt = {dt} s: this would be {steps:.3g} steps "
                "(shorten the run or raise sim.dt)")
    return ""


def read_text(path: Path, key: str, what: str) -> str:
    """The text of ``path``, or :class:`ConfigError` naming ``key``, the path and why it cannot be read."""
    try:
        return path.read_text()
    except OSError as exc:
        raise ConfigError(key, str(path), f"{what} ({exc.strerror})") from None


def load(path: str | Path) -> dict:
    """Read and validate a TOML experiment file. Relative URDF paths resolve against its folder."""
    path = Path(path)
    text = read_text(path, "config", "a readable TOML file")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("config", str(path), f"valid TOML ({exc})") from None
    cfg = validate(data)
    cfg["_source"] = str(path.resolve())
    return cfg


def loads(text: str) -> dict:
    """Validate a TOML experiment given as text."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("config", "<string>", f"valid TOML ({exc})") from None
    cfg = validate(data)
    cfg["_source"] = ""
    return cfg
