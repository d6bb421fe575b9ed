"""docs/config.md, generated from :data:`rfc.config.SCHEMA`.

The schema gives each key's type, default, allowed values and whether the design
step can fill it (``Field.auto``); :data:`DOCS` below adds what the schema does not
hold: the unit and a one-line meaning, keyed by the dotted path. A key added to the
schema without an entry in :data:`DOCS` still renders (marked undocumented) and
:func:`undocumented` names it, so ``tests/test_config_doc.py`` fails saying which
entries to write.

    python -m rfc.config_doc            # print the Markdown
    python -m rfc.config_doc --write    # write docs/config.md (atomically)
    python -m rfc.config_doc --check    # exit 1 if docs/config.md is out of date
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Any, Iterator, NamedTuple

from .config import REQUIRED, SCHEMA, Field
from .errors import ConfigError

#: Where ``--write`` puts the file: docs/config.md of the source tree.
DOC_PATH = Path(__file__).resolve().parent.parent / "docs" / "config.md"

REGENERATE = "python -m rfc.config_doc --write"


class Doc(NamedTuple):
    """What the schema does not say about a key."""

    unit: str  # "m", "rad/s", "V" (image units of the PSD), "1" (a pure number), "gain", "—" (not a quantity)
    meaning: str  # one line
    also: str = ""  # a rule checked outside the key's own Field (validate() across keys, or at build)


# Units: "V" is the PSD camera's image unit (volts); "1" a dimensionless number;
# "—" a string, a boolean or a choice.
_CAMERA = {
    "kind": Doc("—", "the camera model: \"psd\", the Hamamatsu PSD C5949 preset (f = 25 mm, 10 mm sensor, ±5 V; "
                     "image unit V), or \"pinhole\", a pixel camera with the intrinsics of its [intrinsics] "
                     "sub-table (image unit px; u right, v down from the top-left corner)",
                "the true and the nominal camera of one kind"),
    "target": Doc("m", "the point (x, y) on the motion plane that the optical axis passes through"),
    "height": Doc("m", "the camera centre's height above the motion plane"),
    "tilt_deg": Doc("deg", "the optical axis's angle from the vertical, right-hand rule about tilt_axis"),
    "tilt_axis": Doc("1", "the horizontal direction the camera tilts about (normalised; any length but 0)",
                     "a horizontal direction (z component 0), checked when the camera is built"),
    "focal_scale": Doc("1", "a factor on the focal length: the PSD's 25 mm, or a pinhole camera's fx and fy "
                            "(1.1 = 10 % too long)",
                       "also within [0.001, 1000] (rfc.config.MIN_FOCAL_SCALE, MAX_FOCAL_SCALE)"),
    "roll_deg": Doc("deg", "the camera's turn about its own optical axis, applied after the tilt"),
    "tilt_azimuth_deg": Doc("deg", "when given, the tilt axis is the horizontal direction (cos, sin, 0) of this "
                                   "angle from world x (it replaces tilt_axis); absent by default"),
}
_LENGTHS = "at most 1e4 m in size (rfc.config.MAX_LENGTH_M)"
#: ``[camera.*.intrinsics]``: only with kind = "pinhole" (rfc.camera.PinholeCamera.pinhole).
_INTRINSICS = {
    "fx": Doc("px", "α_u: the focal length along u, in pixels (K[0, 0], × focal_scale)",
              "required with kind = \"pinhole\", absent with \"psd\"; at most 1e6"),
    "fy": Doc("px", "α_v: the focal length along v, in pixels (K[1, 1], × focal_scale)",
              "required with kind = \"pinhole\", absent with \"psd\"; at most 1e6"),
    "cx": Doc("px", "u₀: the principal point's u (K[0, 2]): where the optical axis's target images",
              "required with kind = \"pinhole\"; 0 < cx < width"),
    "cy": Doc("px", "v₀: the principal point's v (K[1, 2])", "required with kind = \"pinhole\"; 0 < cy < height"),
    "skew": Doc("px", "s = K[0, 1] (absent: 0, perpendicular pixel axes; square pixels are fx = fy)", "at most max(fx, fy) in size"),
    "width": Doc("px", "the image width: the sensor is 0 ≤ u ≤ width; its half is the image scale's reference "
                       "(docs/config.md, \"Image units\")",
                 "required with kind = \"pinhole\"; at most 1e6; the same for the true and the nominal camera"),
    "height": Doc("px", "the image height (pixels; not the camera's height above the plane): 0 ≤ v ≤ height",
                  "required with kind = \"pinhole\"; at most 1e6; the same for the true and the nominal camera"),
}
#: The image unit: the camera's (V for the PSD, px for a pinhole camera).
_IMG = "V or px"

#: Unit and one-line meaning of every config key, by dotted path. Add one line per new key.
DOCS: dict[str, Doc] = {
    "name": Doc("—", "the experiment's name: in the summary, and the run folder's name when no --out is given"),
    "description": Doc("—", "one line saying what the experiment is"),
    "paper": Doc("—", "the paper's own values, recorded beside the ones used; copied into the summary, never "
                      "read by the simulation"),
    # [robot]
    "robot.urdf": Doc("—", "the known arm up to its flange: a URDF file (a bare name is also looked for among "
                           "rfc's URDFs)", "exactly one of robot.urdf and robot.example_robot_data"),
    "robot.example_robot_data": Doc("—", "the known arm from the example-robot-data package, by name: ur3, ur5, "
                                         "ur10, panda, kinova, xarm7, z1, so100, so101 (docs/robots.md: each one's "
                                         "flange and gripper lock)",
                                    "exactly one of robot.urdf and robot.example_robot_data"),
    "robot.flange": Doc("—", "the frame the tool is attached to: the end of what the controller knows; a name "
                             "that is not a frame of the model is refused naming this key and listing the frames"),
    "robot.lock_joints": Doc("—", "joints removed from the model, locked at their neutral position (e.g. the "
                                  "Panda's fingers); empty keeps an example-robot-data robot's own default"),
    "robot.plane_height": Doc("m", "the height z of the motion plane, on which the cameras' targets lie",
                              _LENGTHS),
    # [tool]
    "tool.true_offset": Doc("m", "the true tool tip in the flange frame (only the simulator knows it)",
                            "a vector of finite length"),
    "tool.true_mass": Doc("kg", "the true tool's mass, added to the plant at the tool tip"),
    "tool.true_length": Doc("m", "when given, the true offset's x–y part is true_length (cos, sin) of "
                                 "true_angle_deg (it replaces true_offset's first two entries); absent by default"),
    "tool.true_angle_deg": Doc("deg", "the true grasp angle about the flange z, with true_length (0 when absent)"),
    "tool.nominal_offset": Doc("m", "the controller's guess of the tool tip in the flange frame: θ̂_k(0)",
                               "a vector of finite length"),
    "tool.true_markers": Doc("m", "issue #18: the m true marker offsets in the flange frame (only the simulator "
                                  "knows them), marker 1 the tip (= true_offset); m > 1 runs the stacked law of "
                                  "rfc.markers (docs/theory.md, \"m feature points\"); [] = one point, the tip",
                             "both lists of the same m, rows of 3 finite numbers"),
    "tool.nominal_markers": Doc("m", "the controller's guesses of tool.true_markers (θ̂_k(0), θ̂_z(0) of the stacked "
                                     "law), marker 1 = nominal_offset", "as many rows as tool.true_markers"),
    # [dynamics]
    "dynamics.nominal_scale": Doc("1", "θ̂_d(0) is this factor times the URDF's inertial parameters"),
    # [camera.*]
    **{f"camera.{which}.{k}": Doc(d.unit, who + d.meaning,
                                  "; ".join(filter(None, [d.also, _LENGTHS if k in ("target", "height") else ""])))
       for which, who in (("true", "true camera: "), ("nominal", "the controller's guess: "))
       for k, d in _CAMERA.items()},
    **{f"camera.{which}.intrinsics.{k}": Doc(d.unit, who + d.meaning, d.also)
       for which, who in (("true", "true camera: "), ("nominal", "the controller's guess: "))
       for k, d in _INTRINSICS.items()},
    "camera.sensor.rate_hz": Doc("Hz", "the true camera's frame rate; between frames the last image is held"),
    "camera.sensor.noise_std": Doc(_IMG, "standard deviation of the Gaussian noise added to each image coordinate"),
    "camera.sensor.velocity": Doc("—", "the image velocity the controller gets: \"exact\" (from the true motion) or "
                                       "\"filtered\" (low-passed difference of the samples)"),
    "camera.sensor.velocity_filter_s": Doc("s", "the time constant of the \"filtered\" image velocity"),
    "camera.sensor.latency_s": Doc("s", "the true camera's latency: the image taken at t reaches the controller at the "
                                   "first step at or after t + latency_s (0: none)"),
    "camera.sensor.dropout_p": Doc("1", "the long-run fraction of frames lost, in [0, 1) (0: none); a lost frame "
                                   "delivers nothing until the next good one (docs/reliability.md, \"Sensor faults\")"),
    "camera.sensor.dropout_burst_s": Doc("s", "the longest burst of lost frames: a burst is uniform on 1 to "
                                         "max(1, floor(dropout_burst_s x rate_hz)) frames, after at least one good "
                                         "frame (0: single frames)"),
    "camera.sensor.occluders": Doc(_IMG + ", s", "image rectangles [x0, y0, x1, y1] where the tip is not measured (on "
                                   "its true image, bounds included), optionally only for the images taken at "
                                   "t_from <= t < t_to: [x0, y0, x1, y1, t_from, t_to]"),
    # [regions]
    "regions.x_E": Doc(_IMG, "the centre of the external region (10) in the image"),
    "regions.a": Doc(_IMG, "the external region's semi-axes (a_h, a_v)",
                     "each > 0 and x_E ± a inside the sensor, checked at build"),
    "regions.n_E": Doc("1", "the order of the external region function (10)"),
    "regions.kappa": Doc("1", "κ_E: the reference region (11) is the external one scaled by κ_E"),
    "regions.xb_plus": Doc(_IMG, "x_b⁺: the task region's (13) upper boundary, image position per axis"),
    "regions.xb_minus": Doc(_IMG, "x_b⁻: the task region's (13) lower boundary, image position per axis",
                            "each entry < regions.xb_plus"),
    "regions.delta": Doc("1", "δ, the transition width of g(x) = σ(−f_Er/δ): the clock's rate (the paper "
                              "law's weight w)"),
    "regions.N": Doc("1", "the order of the potentials P_E, P_T, P_C (C² from 4 on)"),
    # [cartesian]
    "cartesian.centre": Doc("m", "the centre r_c of the Cartesian box (19) the flange is pulled into", _LENGTHS),
    "cartesian.half_width": Doc("m", "the box's half-widths h_j along world x, y, z",
                                _LENGTHS + "; > 0 on every constrained coordinate, checked at build"),
    "cartesian.constrain": Doc("—", "which of world x, y, z the box constrains"),
    "cartesian.potential": Doc("—", "\"paper\": the paper's (20); \"bounded\": (20) near the box, its gradient "
                                    "saturating beyond saturation_m (spec 8.4 b)"),
    "cartesian.saturation_m": Doc("m", "the distance outside the box beyond which the bounded potential's "
                                       "gradient saturates"),
    "cartesian.fade_s": Doc("s", "T_c: the Cartesian pull fades out over this much clock time once vision "
                                 "holds the tip; 0 keeps it for ever"),
    "cartesian.reach_speed": Doc("m/s", "the flange speed the saturated pull asks for: what gains.alpha_r = "
                                        "\"auto\" is designed from"),
    "cartesian.seek": Doc("—", "the seek (spec 8.5 e): while the tip is not yet in the reference region, a "
                               "settled flange moves the box through the positions the [uncertainty] bounds allow; "
                               "m > 1 markers (tool.true_markers) require false: the default true is refused there"),
    "cartesian.seek_speed": Doc("m/s", "how fast the seek moves the box centre"),
    "cartesian.settle_speed": Doc("m/s", "the seek counts the flange as settled below this speed ..."),
    "cartesian.settle_s": Doc("s", "... held for this long"),
    # [controller]
    "controller.reference": Doc("—", "\"clock\": the trajectory runs on its own clock, B = I (spec 8.1); "
                                     "\"paper\": the paper's reference law (25)–(27)"),
    "controller.T_w": Doc("s", "the clock's ramp time: x_d leaves x_c as σ(τ/T_w)"),
    "controller.between_frames": Doc("—", "x̂ between camera frames: \"predict\" with the controller's own x̂˙ (22), "
                                          "\"hold\" the last frame"),
    "controller.observer_gain": Doc("1", "K: the weight of a new camera frame in x̂ (1: x̂ = the frame); \"auto\" "
                                         "(default): the steady-state Kalman gain K = (−λ + √(λ² + 4λ))/2, "
                                         "λ = q T / σ_n² (q = prediction_noise², T = 1 / camera.sensor.rate_hz, "
                                         "σ_n = adaptation.noise_level; 1 when σ_n = 0; rfc.design.observer_gain, "
                                         "docs/theory.md \"Noise\")"),
    "controller.observer_velocity_gain": Doc("1", "β of the α–β observer: at each new frame the prediction's velocity "
                                                  "error b̂ (added to Ẑ⁻¹Ĵq̇ between frames and through a loss) moves by "
                                                  "β r / Δt (r the frame's residual, Δt the time since the last frame); "
                                                  "\"auto\": β = (1 − K) K²/(2 − K) (Benedict–Bordner's, weighted by the "
                                                  "1 − K of the residual left; 0 at K = 1); 0: a position-only observer "
                                                  "(rfc.adaptation.alpha_beta_update)"),
    "controller.spread_s": Doc("s", "the time over which a new frame's correction K r of x̂ is added, in equal parts per "
                                    "control step (at most one frame period; 0, or observer_gain = 1: at once): x̂ and q̂˙_r move continuously "
                                    "instead of stepping at each frame (rfc.controller.spread_steps)"),
    "controller.prediction_noise": Doc("V/√s or px/√s", "√q: the intensity of the random walk the prediction error of x̂ "
                                              "makes between frames (ε̇ = w, E[w(t) w(s)] = q δ(t − s) per "
                                              "coordinate), the model behind observer_gain = \"auto\"; left out, "
                                              "0.0058 × the image scale (0.0058 V/√s for the PSD, 0.3712 px/√s for "
                                              "a 640 px wide image)"),
    "controller.prediction_bias": Doc("1", "e: a persistent error of the predicted image velocity x̂˙, as a fraction "
                                           "of the trajectory's image speed r|ω|; with it \"auto\" minimises noise "
                                           "plus the observer's lag e r|ω| T (1 − K)/K (rfc.design.observer_gain)"),
    "controller.hold_s": Doc("s", "t_h (spec 9.1): after a lost measurement the image terms act on the observer's "
                                  "prediction x̂ at full weight for t_h, then fade out over another t_h (0: no hold); "
                                  "\"auto\" = max(0.05 s, 3 / camera.sensor.rate_hz), from the declared camera rate; "
                                  "m > 1 markers (tool.true_markers) require 0: the default \"auto\" is refused there"),
    "controller.reentry_s": Doc("s", "after a loss that faded the image terms, the time over which they come back "
                                     "on the measurement"),
    "controller.latency_s": Doc("s", "the declared delivery latency d of the measurements (spec 9.2): each frame "
                                     "is moved forward by Σ dt Ẑ⁻¹Ĵq̇ over the last d/dt steps. A nominal value, "
                                     "never the sensor's true latency"),
    "controller.latency_velocity_weight": Doc("1", "β: a delayed frame is moved forward by Σ dt Ẑ⁻¹Ĵq̇ over d plus "
                                                   "β d (ẋ_m − Ẑ⁻¹Ĵq̇ at the frame's time); 0: spec 9.2 as written "
                                                   "(docs/reliability.md: 0, 0.5 and 1 at 10–100 ms); \"auto\" = "
                                                   "min(1, (0.03 s / d)²), from the declared d"),
    "controller.null_space_gain": Doc("rad/s", "k_null of the null-space posture term q̂˙_r += N^⊕ψ, ψ = −k_null ∇H(q) "
                                      "(rfc.redundancy, docs/theory.md \"Redundancy\"): moves the arm along its "
                                      "self-motion away from its URDF joint limits without entering V̇ = −D; 0: off",
                                      "m > 1 markers only (the stacked law); with one point any value but 0 is refused"),
    "controller.null_space_margin": Doc("1", "μ: the posture cost H acts within μ × range of each joint's limits "
                                        "(0.5: the centring cost (q − mid)², everywhere)"),
    "controller.null_space_band": Doc("1", "δ_N: a measured marker's rows leave the projector N^⊕ over f_E in [0, δ_N] "
                                      "outside the external region (f_E of eq. 10), so N^⊕ is continuous as markers "
                                      "enter and leave"),
    # [adaptation]
    "adaptation.form": Doc("—", "\"scaled\": gains.L_* are rates γ normalised by nominal magnitudes; "
                                "\"raw\": they are the paper's matrices L"),
    "adaptation.projection": Doc("—", "project the estimates onto the depth floor and the Jacobian margin "
                                      "after each update"),
    "adaptation.depth_floor": Doc("1", "ρ_Z: the projection keeps Ẑ ≥ ρ_Z × the nominal depth"),
    "adaptation.jacobian_margin": Doc("1", "ε: the projection keeps λ_min(sym(Ĵ Ĵ₀⁺)) ≥ ε"),
    "adaptation.jacobian_ceiling": Doc("1", "E: the projection also keeps λ_max(sym(Ĵ Ĵ₀⁺)) ≤ E (0: no ceiling; "
                                            "> jacobian_margin): the true image Jacobian at most E × the nominal one "
                                            "along any direction. \"auto\" (default): 1.5 × the largest "
                                            "λ_max(sym(J Ĵ₀⁺)) over the [uncertainty] bounds' hypotheses at the box's "
                                            "in-view states (the default bounds without a table), 0 when the nominal "
                                            "tool reaches along a tilting flange z that no bound covers; rfc check "
                                            "says which (rfc.design.jacobian_ceiling, docs/theory.md)"),
    "adaptation.noise_level": Doc(_IMG, "σ_n: the declared image noise per coordinate (the sensor's datasheet); "
                                       "0 switches the dead zone off"),
    "adaptation.dead_zone": Doc("1", "c: nothing adapts below c σ_n of image error, full rate from 2 c σ_n"),
    "adaptation.dead_zone_laws": Doc("—", "which laws the dead zone scales: \"dynamic\" (29) only, or \"all\" of "
                                          "(29)–(31)"),
    "adaptation.rate_limit": Doc("1/s", "r̄: the steps of (30)–(31) are scaled so that no base parameter of θ̂_k moves "
                                      "faster than r̄ s_i per second (s_i its nominal magnitude; 0: no bound); "
                                      "a tip entering the view fast moved θ̂_k at 450 s_i/s and Ĵ toward rank loss "
                                      "(rfc.adaptation._rate_factor); m > 1 markers (tool.true_markers) require 0: the "
                                      "default 30 is refused there"),
    "adaptation.mirror_guard": Doc("1", "δ of the mirror guard (m ≥ 3 markers only; 0: off): θ̂˙_k and θ̂˙_z are "
                                        "scaled by ρ = smoothstep((A/A_d)/δ) ∈ [0, 1], A and A_d the signed areas of "
                                        "the seen and the desired image triangle of markers 1 → 2 → 3 (ρ = 1 unless all "
                                        "three are seen), so Ĵ does not adapt while the pattern is seen mirrored "
                                        "(rfc.markers.mirror_factor; logged as adapt_factor; docs/theory.md)"),
    "adaptation.stacked_margin": Doc("1", "ε_s of the stacked law's Jacobian projection (m > 1 markers only): with every "
                                          "marker seen, θ̂_k is kept on λ_min(sym(Ĵ Ĵ₀⁺)) ≥ ε_s, so the stacked Ĵ stays "
                                          "away from rank loss relative to the nominal (rfc.markers.MarkerProjection."
                                          "stacked); \"auto\": rfc.markers.STACKED_MARGIN × adaptation.jacobian_margin "
                                          "(0.02 by default); 0: off (docs/experiments/markers.md)"),
    "adaptation.rate_conditioning": Doc("—", "true: a step of θ̂_k that lowers Ĵ's conditioning is bounded by "
                                             "r̄ σ_min/σ_max(Ĵ) instead of r̄, so r̄ bounds the relative rate of Ĵ⁺ "
                                             "(≈ σ_max/σ_min × θ̂_k's) on the way to rank loss (the fault set's "
                                             "torque peaks of 1.2–2.5 × the limit; on by default since issue #16; "
                                             "docs/theory.md)"),
    # [trajectory]
    "trajectory.kind": Doc("—", "the trajectory's kind (rfc.trajectory): \"setpoint\" (x_d → x_c), \"circle\", "
                                "\"lemniscate\" (a figure eight), \"lissajous\", \"waypoints\" (points with times), "
                                "\"table\" (a CSV); for m markers (issue #18, docs/experiments/markers.md): \"pattern\" "
                                "(the nominal pattern's image moved by a similarity transform), \"markers\" (one "
                                "trajectory per marker), \"points\" (a set-point of m points)", "each kind uses its own keys only (rfc.trajectory.KIND_KEYS)"),
    "trajectory.centre": Doc(_IMG, "x_c: the image point the trajectory is about (circle, lemniscate, lissajous: "
                                  "their centre; setpoint: the point held; waypoints, table: default their first point)",
                             "required by setpoint, circle, lemniscate, lissajous"),
    "trajectory.radius": Doc(_IMG, "circle: its radius (0: a set-point, x_d → x_c); lemniscate: its half-width",
                             "required by circle and lemniscate"),
    "trajectory.omega": Doc("rad/s", "circle, lemniscate, lissajous: the angular rate (period 2π/|ω|); its sign "
                                     "is the direction", "required by circle, lemniscate and lissajous"),
    "trajectory.phase": Doc("rad", "circle, lemniscate: the phase at t = 0; lissajous: the horizontal "
                                   "coordinate's phase δ (default 0)"),
    "trajectory.amplitude": Doc(_IMG, "lissajous: [A_h, A_v], x_v = (A_h sin(n_h ω t + δ), A_v sin(n_v ω t))",
                                "required by lissajous"),
    "trajectory.frequencies": Doc("1", "lissajous: [n_h, n_v], the integer multiples of ω of the two coordinates",
                                  "required by lissajous"),
    "trajectory.points": Doc(_IMG, "waypoints: the image points [x_h, x_v] passed at trajectory.times (C², at "
                                  "rest at the first and the last); points: the set-point of each marker, marker 1 "
                                  "first", "required by waypoints (one per time) and points (one per marker)"),
    "trajectory.times": Doc("s", "waypoints: the time of each point (from 0); after the last the last point is "
                                 "held", "required by waypoints"),
    "trajectory.file": Doc("—", "table: a CSV of t (s, from 0, increasing), x_h, x_v (image units: V or px), one row "
                                "each; a first row of names is read as the columns' names (t, x_h, x_v in any "
                                "order; a header that does not name all three is refused); relative to the config "
                                "file; interpolated by a C² cubic spline",
                           "required by table"),
    "trajectory.pattern": Doc(_IMG, "pattern: the nominal pattern's image at rest, one [x_h, x_v] per marker; absent: "
                                      "computed from nominal knowledge (rfc.setup.nominal_pattern: the nominal markers "
                                      "through the nominal camera at the design's pose for marker 1's path); a run "
                                      "folder's config.toml holds the one its run used"),
    "trajectory.periodic": Doc("—", "table: true wraps it (its last row repeats the first; period = the last t); "
                                    "false (default) clamps it at rest at both ends and holds the last row"),
    "trajectory.path": Doc("—", "pattern: the kind of the translation of the pattern's pivot (setpoint, circle, "
                                "lemniscate, lissajous, waypoints, table; default \"setpoint\"), with that kind's keys "
                                "(centre, radius, omega, …) in the same table"),
    "trajectory.pivot": Doc("—", "pattern: the point that follows the path and about which the pattern turns and "
                                 "scales: \"first\" (default; marker 1, the tip) or \"centroid\" (the markers' mean)"),
    "trajectory.rotation_deg": Doc("deg", "pattern: the amplitude A_θ of the rotation about the optical axis, "
                                          "θ = A_θ sin(ω_θ t + φ_θ) + Ω t (from +u toward +v; default 0)"),
    "trajectory.rotation_omega": Doc("rad/s", "pattern: ω_θ, the rate of the rotation's oscillation (default the "
                                              "path's omega)", "given with rotation_deg > 0; required then if the path "
                                              "has no omega"),
    "trajectory.rotation_phase": Doc("rad", "pattern: φ_θ, the rotation's phase (default 0)",
                                     "given with rotation_deg > 0"),
    "trajectory.spin_deg_s": Doc("deg/s", "pattern: Ω, a constant rotation rate added to the oscillation "
                                          "(period 360/|Ω|)"),
    "trajectory.scale_amplitude": Doc("1", "pattern: A_σ, the scale σ = 1 + A_σ sin(ω_σ t + φ_σ) about the pivot "
                                           "(default 0)"),
    "trajectory.scale_omega": Doc("rad/s", "pattern: ω_σ, the scale's rate (default the path's omega)",
                                  "given with scale_amplitude > 0; required then if the path has no omega"),
    "trajectory.scale_phase": Doc("rad", "pattern: φ_σ, the scale's phase (default 0)",
                                  "given with scale_amplitude > 0"),
    "trajectory.markers": Doc("—", "markers: one table per marker ([[trajectory.markers]], marker 1 first), each a "
                                   "one-point kind with its keys (kind, centre, radius, omega, …), checked as a "
                                   "[trajectory] table and named trajectory.markers[i] in errors"),
    # [gains]
    "gains.k_p": Doc("N m s/rad", "k_p: the gain on the feedback u = α_x Ĵᵀ Ẑ⁻¹ Δε_x + ᾱ_r J_rᵀ Δε_r (a joint "
                                  "velocity) in τ (28)"),
    "gains.alpha_x": Doc("gain", "α_x: the weight of the image feedback (vision) in u"),
    "gains.alpha_r": Doc("gain", "α_r: the weight of the Cartesian feedback (the box's pull) in u"),
    "gains.K_s": Doc("N m s/rad", "K_s: the damping of the sliding vector ŝ in τ (28); a number means K_s I",
                     "a list or matrix the size of the joint count, checked at build"),
    "gains.L_d": Doc("1/s (scaled)", "the adaptation gain of the dynamic parameters θ̂_d (29)",
                     "with adaptation.form = \"scaled\", one number; size checked at build"),
    "gains.L_k": Doc("1/s (scaled)", "the adaptation gain of the tool/camera parameters θ̂_k (30)",
                     "with adaptation.form = \"scaled\", one number; size checked at build"),
    "gains.L_z": Doc("1/s (scaled)", "the adaptation gain of the depth parameters θ̂_z (31)",
                     "with adaptation.form = \"scaled\", one number; size checked at build"),
    "gains.k_xE": Doc("gain", "k_xE: the gain of the external-region potential P_E (12)"),
    "gains.k_T": Doc("gain", "k_T: the gain of the task-region potential P_T (14)"),
    "gains.weak_gain": Doc("1", "b of the weak-direction metric W = I + β J̃ᵀ(J̃J̃ᵀ + λI)⁻²J̃ in the stacked law's "
                                "q̂˙_r = Ĵ^⊕Ẑẋ_a − W u (τ keeps −k_p u; V̇ = −D with D's k_p uᵀWu; docs/theory.md \"A "
                                "weak-direction gain\"): β = b σ²_min of the nominal Ẑ₀⁻¹Ĵ₀ at the design's pose, so the "
                                "nominal weakest direction's image rate is α_x σ²_min (1 + b/(1 + l)²); faded in with "
                                "x_d's ramp w (W = I through the entry and the fade); 0: off (W = I)",
                           "m > 1 markers only (the stacked law); with one point any value but 0 is refused"),
    "gains.weak_damping": Doc("1", "l of the weak-direction metric: λ = l σ²_min of the nominal Ẑ₀⁻¹Ĵ₀ at the design's "
                                   "pose; W ≤ (1 + b/(4l)) I, and directions of Ĵ with σ² ≪ λ are not sped up"),
    "gains.weak_basis": Doc("-", "which J̃ the weak-direction metric W is built from at each step: \"estimate\" the "
                                 "adapted Ẑ⁻¹Ĵ (as before), \"nominal\" the nominal Ẑ₀⁻¹Ĵ₀ (θ̂_k(0), θ̂_z(0)) at the "
                                 "same q and measured x, so W's boosted directions do not follow an estimate the "
                                 "stacked projection holds near-singular (issue #18: it removes the torque_limit "
                                 "chatter of draw 27 of the plane_height 0.44 sweep, not draw 31's, which "
                                 "gains.weak_activation does; docs/theory.md \"A weak-direction gain\"); V̇ = −D "
                                 "holds either way (W symmetric, ≥ I)",
                            "with gains.weak_gain = 0 it has no effect"),
    "gains.weak_activation": Doc("-", "how the weak-direction metric's rows enter as markers reach their reference "
                                      "regions: \"per_marker\" marker a's rows of J̃ × g_a (as before: a marker "
                                      "partly in, small g_a, makes a weak direction of its own that W boosts up to "
                                      "1 + b/(4l) along a direction its image moves fast in), \"all_markers\" the "
                                      "unweighted rows of every marker and β × Π_a g_a (W = I unless every marker is "
                                      "seen inside its reference region; issue #18, docs/theory.md \"A weak-direction "
                                      "gain\"); V̇ = −D holds either way",
                                 "with gains.weak_gain = 0 it has no effect"),
    # [start]
    "start.q": Doc("rad", "the start configuration, one angle per joint (nv entries, m for a prismatic joint; a "
                          "continuous joint's angle too, converted to Pinocchio's cos, sin)",
                   "inside the joint limits; a wrong count is refused naming the joints expected"),
    "start.qd": Doc("rad/s", "the start joint velocities; empty for zero", "the count is checked at build"),
    "start.outside_m": Doc("m", "with start.q = \"auto\": how far outside the nominal camera's view the nominal "
                                "tool tip starts"),
    "start.side_deg": Doc("deg", "with start.q = \"auto\": the direction from the nominal view's centre, from "
                                 "world x, in which the tip starts"),
    "start.elbow": Doc("—", "with start.q = \"auto\": the elbow branch of the start's inverse kinematics: \"up\" "
                            "(the arm's second joint at an angle >= 0), \"down\" (< 0), or \"auto\" (the elbow of "
                            "the box centre's configuration, else the other)"),
    "start.q_ref": Doc("rad", "where the design's inverse kinematics begins (it keeps this elbow), one angle per "
                              "joint; empty: the arm's ready posture (rfc.design.ready_configuration: the nominal "
                              "tool pointing down over the nominal camera's target, elbow up), else the joint-limit "
                              "midpoint. Ignored when start.q is given (it is used instead)",
                       "a wrong count is refused naming the joints expected"),
    # [uncertainty]: declared bounds of the unknowns (nominal knowledge: the design, the pre-flight and the seek)
    "uncertainty.tool_length_m": Doc("m", "the true tool's length (in the flange's x–y plane) lies in [low, high]"),
    "uncertainty.tool_angle_deg": Doc("deg", "the true tool's grasp angle about the flange z lies in [low, high]"),
    "uncertainty.camera_height_m": Doc("m", "the true camera's height above the plane lies in [low, high]"),
    "uncertainty.camera_tilt_deg": Doc("deg", "the true camera's tilt, about any horizontal axis, lies in "
                                              "[low, high]"),
    "uncertainty.camera_roll_deg": Doc("deg", "the true camera's roll lies in [low, high]"),
    "uncertainty.camera_focal_scale": Doc("1", "the true camera's focal scale lies in [low, high]"),
    "uncertainty.camera_target_x_m": Doc("m", "the x of the true optical axis's target lies in [low, high]; a pixel "
                                              "camera's uncertain principal point is declared here too (there is "
                                              "no key for it): Δc_x px moves the view on the plane by about "
                                              "Δc_x / f_x × the camera's height"),
    "uncertainty.camera_target_y_m": Doc("m", "the y of the true optical axis's target lies in [low, high]; likewise "
                                              "Δc_y / f_y × the height for the principal point's c_y"),
    "uncertainty.marker_scale": Doc("1", "each coordinate of a true marker's offset from the tip is its nominal "
                                         "one's times a factor in [low, high] (m > 1 markers; the model of the sweep's "
                                         "about_nominal; rfc.reach: the marker hypotheses of the pre-flight line "
                                         "'reach (pattern)' and of robot.plane_height = \"auto\"); absent: the nominal "
                                         "markers alone"),
    "uncertainty.marker_rotate_deg": Doc("deg", "the true pattern is the nominal one turned by an angle in [low, high] "
                                                "about the flange z through the tip (m > 1 markers; with "
                                                "uncertainty.marker_scale); absent: not turned"),
    # [sim]
    "sim.duration": Doc("s", "the simulated time", ">= sim.dt, and at most 1e9 steps of sim.dt"),
    "sim.dt": Doc("s", "the integration and control step"),
    "sim.qr_dd": Doc("—", "how q̂¨_r is formed: \"filtered\" (a low-passed difference of q̂˙_r) or \"exact\""),
    "sim.qr_dd_filter_s": Doc("s", "the time constant of the \"filtered\" q̂¨_r"),
    "sim.log_every": Doc("1", "log every this many steps"),
    "sim.saturate": Doc("—", "clip τ to the URDF's effort limits (the proof assumes no saturation)"),
    "sim.seed": Doc("1", "the seed of the sensor noise and of the random samples of the set-up"),
    "sim.max_joint_speed": Doc("rad/s", "a joint speed above this counts as divergence and stops the run"),
    "sim.jacobian_tol": Doc("1", "the smallest σ_min²/σ_max² of Ĵ accepted before the run stops (P4)"),
    "sim.b_margin_tol": Doc("1", "the smallest |det B| the paper's reference law accepts before the run stops"),
    "sim.plant": Doc("—", "the true plant the loop integrates (rfc.plants): \"pinocchio\" (ABA, semi-implicit Euler) or "
                          "\"mujoco\" (the same URDF and true tool compiled by MuJoCo; the optional extra "
                          "regional-feedback-control[mujoco]); docs/plants.md",
                     "\"mujoco\" without mujoco installed is refused naming sim.plant"),
    "sim.loop": Doc("—", "which loop runs the steps: \"compiled\" (rfc.compiled: one numba kernel over the C ABI of "
                         "rfc.native, the same log to round-off), \"python\" (today's loop, the reference) or \"auto\" "
                         "(compiled when the native build loads and the run is eligible; the seek's steps run in the compiled "
                         "kernel too); an ineligible run (sim.plant = \"mujoco\", a user's plant, sim.qr_dd = \"exact\", "
                         "nq != nv such as the Kinova's continuous joints, a controller whose _core is replaced) runs in "
                         "Python: silently with \"auto\", with one LoopFallback warning naming why with \"compiled\"; "
                         "summary.json's loop and the CLI's time line say which loop ran",
                    "a missing native build runs in Python with one NativeUnavailable warning"),
    "plant.damping": Doc("N·m·s/rad", "the true plant's viscous joint damping τ_f = −b q̇, never told the controller",
                         "non-zero needs sim.plant = \"mujoco\""),
    "plant.friction": Doc("N·m", "the true plant's Coulomb joint friction (MuJoCo's frictionloss), never told the "
                                 "controller", "non-zero needs sim.plant = \"mujoco\""),
    "plant.armature": Doc("kg·m²", "the true plant's rotor inertia added to the diagonal of M, never told the "
                                   "controller", "non-zero needs sim.plant = \"mujoco\""),
    "plant.limits": Doc("—", "enforce the URDF's joint ranges in the true plant (MuJoCo's limit constraints)",
                        "true needs sim.plant = \"mujoco\""),
    "sim.torque_limit_factor": Doc("1", "a commanded torque above this multiple of the URDF's effort limit (or not "
                                        "finite) is refused and the run ends at that step with the outcome "
                                        "torque_limit (0: only a non-finite torque)"),
}


# --------------------------------------------------------------------------- the schema walk

def fields(schema: dict | None = None, prefix: str = "") -> Iterator[tuple[str, Field]]:
    """Every (dotted key, Field) of ``schema`` (default :data:`SCHEMA`), in schema order."""
    for key, spec in (SCHEMA if schema is None else schema).items():
        if isinstance(spec, dict):
            yield from fields(spec, prefix + key + ".")
        else:
            yield prefix + key, spec


def undocumented(schema: dict | None = None, docs: dict | None = None) -> list[str]:
    """The schema's keys that have no entry in ``docs`` (default :data:`DOCS`)."""
    docs = DOCS if docs is None else docs
    return [k for k, _ in fields(schema) if k not in docs]


def stale(schema: dict | None = None, docs: dict | None = None) -> list[str]:
    """The entries of ``docs`` for keys the schema no longer has."""
    keys = {k for k, _ in fields(schema)}
    return sorted(k for k in (DOCS if docs is None else docs) if k not in keys)


# --------------------------------------------------------------------------- Markdown

_TYPES = {"float": "number", "int": "integer", "bool": "boolean", "str": "string", "floats": "list of numbers",
          "floats_or_auto": "list of numbers or \"auto\"", "bools": "list of booleans", "table": "table", "tables": "list of tables",
          "matrix": "number, list or matrix", "float_or_floats": "number or list of numbers"}


def toml_value(v: Any) -> str:
    """``v`` written as a TOML value (what a user would type)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    return repr(v)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _type(spec: Field) -> str:
    name = _TYPES.get(spec.kind, spec.kind)
    if spec.length is not None and spec.kind in ("floats", "bools"):
        name = f"{spec.length} " + name.replace("list of ", "")
    return name


def _allowed(spec: Field, doc: Doc | None) -> str:
    text = spec.allowed or (_TYPES.get(spec.kind, spec.kind) if spec.kind != "str" else "any string")
    if doc is not None and doc.also:
        text += "; " + doc.also
    return text


def _required_by_default_kind(key: str) -> bool:
    """A [trajectory] key that the default kind (\"circle\") needs: required unless another kind is chosen."""
    from .trajectory import KIND_KEYS

    return key.startswith("trajectory.") and key.split(".", 1)[1] in KIND_KEYS["circle"]["required"]


def _row(key: str, spec: Field, doc: Doc | None) -> str:
    default = ("required" if spec.default is REQUIRED or _required_by_default_kind(key) else "absent"
               if spec.default is None else f"`{toml_value(spec.default)}`")
    unit = doc.unit if doc else "**?**"
    meaning = doc.meaning if doc else f"**undocumented**: add `\"{key}\": Doc(unit, meaning)` to DOCS in rfc/config_doc.py"
    cells = [f"`{key}`", _type(spec), unit, default, _allowed(spec, doc), "yes" if spec.auto else "no", meaning]
    return "| " + " | ".join(_cell(c) for c in cells) + " |"


def _example_error() -> str:
    """A real refusal, formatted by rfc.errors.ConfigError with the schema's own allowed range."""
    spec = SCHEMA.get("gains", {}).get("k_p") if isinstance(SCHEMA.get("gains"), dict) else None
    allowed = spec.allowed if isinstance(spec, Field) and spec.allowed else "a finite number > 0.0"
    return str(ConfigError("gains.k_p", -1.0, allowed))


def _header() -> str:
    return f"""# Config keys

<!-- Generated from rfc/config.py (SCHEMA) and rfc/config_doc.py (units, meanings) by
     `{REGENERATE}`; do not edit by hand. tests/test_config_doc.py keeps it in step. -->

An experiment is one TOML file (`rfc run my.toml --out DIR`, `rfc.config.load`).
Each section below is one TOML table (`[gains]`, `[camera.true]`); a key left out
takes its default, and a key whose default reads *required* must be written. Shipped
examples, with a comment beside most values: [`paper.toml`](../rfc/experiments/paper.toml),
[`rolled_camera.toml`](../rfc/experiments/rolled_camera.toml),
[`ur5.toml`](../rfc/experiments/ur5.toml).

**"auto".** A key whose *design can fill it* column says *yes* may be given the string `"auto"`:
the design step (`rfc.design`) then fills it from nominal knowledge only (the known
arm, the nominal tool and camera, the task), never from `tool.true_*` or
`camera.true`. Other keys refuse `"auto"` (a string key takes it literally).

**Errors.** An unknown key, a wrong type or a value outside its allowed range stops
before anything is simulated, with exit code 2 and a message naming the dotted key,
the value written and what is allowed, for instance

    {_example_error()}

The *allowed values* column is what that message quotes. Text after a ";" there is a
further rule: one across keys is checked once the whole file is read; one marked
"checked at build" needs the robot or the camera (the number of joints, joint limits,
the sensor's size, matrix sizes) and is checked when the experiment is built, before
anything runs, with the same kind of message.

Units: `V` is the PSD camera's image unit (volts on the sensor, ±5 V), `px` a pinhole
camera's (pixels); `V or px` is the camera's own image unit (see "Image units" below); `1` a pure
number; `gain` a weight whose unit follows from the equation it enters
([theory.md](theory.md)); `—` a string, boolean or choice. Lengths are in metres in
the world frame; angles in degrees where the key ends in `_deg`, else radians.
Equation numbers are the paper's (Li & Cheah).

**Image units.** Every image quantity (the regions, the trajectory, the noise, the
occluders, the summary's image errors, the messages and the figures) is in the camera's
own unit: V for `kind = "psd"`, px for `kind = "pinhole"`, whose sensor is
0 ≤ u ≤ width, 0 ≤ v ≤ height (the summary's `unit` says which). rfc's absolute
image-space constants were set on the PSD's ±5 V; with another camera each is multiplied
by the *image scale*, the nominal camera's half-width / 5 V (1 for the PSD, so nothing
changes there; 64 for a 640 px wide image): the outcome "tracked" (RMS ≤ 0.01 V, i.e.
0.2 % of the half-width: 0.64 px, and for a moving trajectory also ≤ 0.25 × its extent,
rfc.outcome.tracked_rms), the stalled tip's 0.05 V, the default of
`controller.prediction_noise` (0.0058 V/√s), and in the scaled adaptation form the floor of
the magnitudes of θ_k's depth-row entries (`rfc.adaptation.kinematic_magnitudes`: Π's depth row
is unit-free, its floor was a fraction of an image-row entry). The others were already relative (the
adaptation's smallest image speed, 0.1 mean task half-widths per second;
`controller.prediction_bias`, a fraction of r|ω|; the dead zone, a multiple of the declared
`adaptation.noise_level`) or are written by the user in the camera's unit (the
trajectory, the regions, the noise, the occluders). The design fills the regions from
the nominal camera's sensor, in its unit.

To regenerate this file after changing the schema: `{REGENERATE}`.
"""


_COLUMNS = "| key | type | unit | default | allowed values | design can fill it | meaning |\n|---|---|---|---|---|---|---|"


def _sections(schema: dict, prefix: str = "") -> Iterator[tuple[str, list[tuple[str, Field]], list[tuple[str, Field]]]]:
    """(table name, its plain keys, its free-form table keys) per table, depth first, in schema order."""
    plain = [(prefix + k, v) for k, v in schema.items() if isinstance(v, Field) and v.kind != "table"]
    free = [(prefix + k, v) for k, v in schema.items() if isinstance(v, Field) and v.kind == "table"]
    yield prefix.rstrip("."), plain, []
    for k, v in schema.items():
        if isinstance(v, dict):
            yield from _sections(v, prefix + k + ".")
    for key, spec in free:
        yield key, [], [(key, spec)]


def render(schema: dict | None = None, docs: dict | None = None) -> str:
    """docs/config.md as a string: the header, then one section per table, one row per key.

    A key without an entry in ``docs`` is rendered with its unit and meaning marked
    undocumented (see :func:`undocumented`), never an error.
    """
    schema = SCHEMA if schema is None else schema
    docs = DOCS if docs is None else docs
    out = [_header()]
    for table, plain, free in _sections(schema):
        if not plain and not free:
            continue  # a table that holds only sub-tables
        out.append("## Top level (no table)" if not table else f"## `[{table}]`")
        out.append("")
        for key, spec in free:
            doc = docs.get(key)
            out.append(f"Free-form (any keys and values): {doc.meaning if doc else '**undocumented**'}. "
                       f"Default `{toml_value(spec.default)}`; the design step does not fill it.")
        if plain:
            out.append(_COLUMNS)
            out.extend(_row(key, spec, docs.get(key)) for key, spec in plain)
        out.append("")
    return "\n".join(out)


def write(path: Path = DOC_PATH, text: str | None = None) -> Path:
    """Write ``text`` (default :func:`render`) to ``path`` atomically: a temporary file beside it, then a rename."""
    text = render() if text is None else text
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m rfc.config_doc", description="Print docs/config.md, generated "
                                "from rfc.config.SCHEMA. Exits 1 when a key has no unit and meaning in "
                                "rfc/config_doc.py DOCS (the file is still printed or written).")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--write", action="store_true", help=f"write {DOC_PATH} (atomically)")
    g.add_argument("--check", action="store_true", help="exit 1 if the file differs from what would be written")
    args = p.parse_args(argv)
    text = render()
    status = 0
    if args.check:
        current = DOC_PATH.read_text(encoding="utf-8") if DOC_PATH.exists() else ""
        if current != text:
            print(f"{DOC_PATH} is out of date: run `{REGENERATE}`", file=sys.stderr)
            status = 1
    elif args.write:
        write(DOC_PATH, text)
        print(f"wrote {DOC_PATH}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    missing, gone = undocumented(), stale()
    if missing:
        print("undocumented config keys (add a unit and a meaning to DOCS in rfc/config_doc.py): "
              + ", ".join(missing), file=sys.stderr)
        status = 1
    if gone:
        print("DOCS entries for keys the schema no longer has (remove them): " + ", ".join(gone), file=sys.stderr)
        status = 1
    return status


if __name__ == "__main__":
    sys.exit(main())
