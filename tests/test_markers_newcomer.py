"""Issue #18, a newcomer's findings from a fresh clone: a centroid-pivot pattern's run folder rebuilds its run, the
one-marker kinds of m points, the messages, the posture term with 2m = n, the pre-flight along the pattern's path."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rfc import cli
from rfc.errors import ConfigError

EXAMPLE = Path(__file__).resolve().parent.parent / "rfc" / "experiments" / "ur5_markers.toml"


#: the newcomer's kinova_spin.toml: a Kinova Jaco2 with 3 markers, a PSD camera, the pattern spinning about its centroid
SPIN = """\
name = "kinova_spin"
robot = { example_robot_data = "kinova" }

[tool]
true_offset = [0.01, 0.0, 0.10]
nominal_offset = [0.0, 0.0, 0.07]
true_mass = 0.1
true_markers = [[0.01, 0.0, 0.10], [0.03, -0.022, 0.005], [-0.022, -0.03, 0.025]]
nominal_markers = [[0.0, 0.0, 0.07], [0.025, -0.02, 0.0], [-0.02, -0.025, 0.02]]

[camera]
true = { target = [0.47, 0.12], height = 0.9, tilt_deg = 5.0 }
nominal = { target = [0.45, 0.1], height = 1.1, focal_scale = 1.1 }

[cartesian]
half_width = [0.06, 0.06, 0.06]
constrain = [true, true, true]
seek = false

[controller]
hold_s = 0.0

[gains]
L_k = 0.5
L_z = 0.002
weak_gain = 100.0
weak_damping = 0.1

[adaptation]
mirror_guard = 0.2
rate_limit = 0.0

[trajectory]
kind = "pattern"
centre = [0.5, 0.0]
pivot = "centroid"
spin_deg_s = 12.0

[sim]
duration = 60.0
"""


def _centroid_spin(tmp_path: Path, text: str = SPIN) -> Path:
    path = tmp_path / "spin.toml"
    path.write_text(text)
    return path


#: the same pattern turned ±5° about its centroid instead of spinning (the spin is refused by "P4 (path)" now)
TURN = SPIN.replace("spin_deg_s = 12.0\n", "rotation_deg = 5.0\nrotation_omega = 0.3\n")


def test_a_centroid_pivot_run_folder_rebuilds_its_run_bit_for_bit(tmp_path, capsys):
    """`rfc run` of a pivot = "centroid" pattern (the newcomer's Kinova pattern, turned ±5° about its centroid), then `rfc run` of its folder's config.toml: the folder holds the
    user's trajectory.centre (the design wrote marker 1's x_c over it, and the rebuild moved the pattern by 0.39 V)
    and trajectory.pattern (docs/experiments/markers.md says it does), and the rebuild's x_d is the same, bit for
    bit."""
    import tomllib

    assert TURN != SPIN
    src = _centroid_spin(tmp_path, TURN)
    first, again = tmp_path / "k1", tmp_path / "k1_rebuild"
    code = cli.main(["run", str(src), "--out", str(first), "--quiet", "--duration", "0.3", "--no-scene", "--full-log"])
    assert code in (cli.EXIT_NOT_TRACKED, 0), capsys.readouterr().err
    saved = tomllib.loads((first / "config.toml").read_text())
    assert saved["trajectory"]["centre"] == [0.5, 0.0]  # the user's, not marker 1's
    P = np.asarray(saved["trajectory"]["pattern"], float)
    assert P.shape == (3, 2) and np.all(np.isfinite(P))
    head = (first / "config.toml").read_text().splitlines()[1]
    assert "trajectory.pattern" in head and "trajectory.centre" not in head, head  # named as designed; the centre not
    code = cli.main(["run", str(first / "config.toml"), "--out", str(again), "--quiet", "--duration", "0.3",
                     "--no-scene", "--full-log"])
    assert code in (cli.EXIT_NOT_TRACKED, 0), capsys.readouterr().err
    with np.load(first / "log.npz") as a, np.load(again / "log.npz") as b:
        assert a["x_d"].shape == b["x_d"].shape and len(a["x_d"]) > 1
        np.testing.assert_array_equal(a["x_d"], b["x_d"])
    resaved = tomllib.loads((again / "config.toml").read_text())
    assert resaved["trajectory"]["centre"] == [0.5, 0.0]
    np.testing.assert_array_equal(np.asarray(resaved["trajectory"]["pattern"], float), P)
    with np.load(first / "log.npz") as a:  # x_d at t = 0 is the pattern at rest, its centroid the user's centre
        np.testing.assert_allclose(np.asarray(a["x_d"][0], float).reshape(3, 2).mean(axis=0), [0.5, 0.0],
                                   atol=1e-9)


#: the newcomer's ur10_px_markers.toml without markers: a UR10, a pixel camera, one feature point (the tip)
UR10_PX = """\
name = "ur10_px"
robot = { example_robot_data = "ur10" }
[tool]
true_offset = [0.01, 0.0, 0.1]
nominal_offset = [0.0, 0.0, 0.07]
true_mass = 0.1
[camera.true]
kind = "pinhole"
target = [0.62, 0.22]
height = 1.0
tilt_deg = 5.0
intrinsics = { fx = 1200.0, fy = 1200.0, cx = 320.0, cy = 240.0, width = 640, height = 480 }
[camera.nominal]
kind = "pinhole"
target = [0.6, 0.2]
height = 1.2
intrinsics = { fx = 1300.0, fy = 1300.0, cx = 330.0, cy = 250.0, width = 640, height = 480 }
[cartesian]
half_width = [0.06, 0.06, 0.06]
constrain = [true, true, true]
seek = false
[sim]
duration = 60.0
"""


@pytest.mark.parametrize("trajectory", [
    '[trajectory]\nkind = "markers"\n[[trajectory.markers]]\nkind = "circle"\ncentre = [340.0, 250.0]\nradius = 8.0\n'
    'omega = 0.2\n[[trajectory.markers]]\nkind = "setpoint"\ncentre = [300.0, 310.0]\n',
    '[trajectory]\nkind = "points"\npoints = [[340.0, 250.0], [300.0, 300.0]]\n',
])
def test_an_m_point_kind_on_a_one_marker_tool_is_a_config_error(tmp_path, capsys, trajectory):
    """kind = "markers" or "points" of 2 points with no tool.true_markers: exit 2 with the ConfigError naming the
    trajectory, its 2 points and the 1 feature point the tool has (it was a ValueError, broadcast (4,) (2,), in
    rfc.design.design_regions, exit 1)."""
    path = tmp_path / "m1.toml"
    path.write_text(UR10_PX + trajectory)
    code = cli.main(["check", str(path)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "config key 'trajectory'" in err and "2 feature points" in err, err
    assert "a trajectory of 1 feature point" in err and "tool.true_markers" in err, err
    assert "Traceback" not in err and "broadcast" not in err, err
    with_regions = path.read_text().replace("[sim]", "[regions]\nx_E = [330.0, 250.0]\na = [280.0, 200.0]\n"
                                            "xb_plus = [500.0, 400.0]\nxb_minus = [150.0, 100.0]\n[sim]")
    path.write_text(with_regions)  # regions given: no design_regions; the same refusal ('x' of shape (4,) before)
    code = cli.main(["check", str(path)])
    err = capsys.readouterr().err
    assert code == 2 and "config key 'trajectory'" in err and "a trajectory of 1 feature point" in err, err


def test_design_regions_refuses_a_stacked_centre_by_name():
    from rfc.design import design_regions

    with pytest.raises(ConfigError) as e:
        design_regions((0.0, 640.0, 0.0, 480.0), [340.0, 250.0, 300.0, 310.0], 8.0, 0.6, "trajectory.radius", "px")
    assert e.value.key == "trajectory" and "1 feature point" in str(e.value)
    assert design_regions((0.0, 640.0, 0.0, 480.0), [340.0, 250.0], 8.0, 0.6, "trajectory.radius", "px")["x_E"] \
        == [340.0, 250.0]  # one point as before


#: the newcomer's ur10_px_markers.toml: UR10_PX with 3 markers and a spinning, breathing pattern
MARKERS = """\
true_markers = [[0.01, 0.0, 0.1], [0.06, 0.05, -0.04], [-0.05, 0.07, 0.02]]
nominal_markers = [[0.0, 0.0, 0.07], [0.05, 0.045, -0.05], [-0.045, 0.06, 0.01]]
"""
M3 = """\
[controller]
hold_s = 0.0
[gains]
L_k = 0.5
L_z = 0.002
weak_gain = 100.0
weak_damping = 0.1
[adaptation]
mirror_guard = 0.2
rate_limit = 0.0
"""
PATTERN = """\
[trajectory]
kind = "pattern"
path = "circle"
centre = [340.0, 250.0]
radius = 8.0
omega = 0.2
rotation_deg = 4.0
"""


def _ur10_markers(tmp_path, trajectory=PATTERN + "scale_amplitude = 0.05\n", markers=MARKERS) -> Path:
    text = UR10_PX.replace("true_mass = 0.1\n", "true_mass = 0.1\n" + markers) + M3 + trajectory
    path = tmp_path / "m3.toml"
    path.write_text(text)
    return path


def _check_error(path, capsys) -> str:
    code = cli.main(["check", str(path)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err, err
    return err


def test_a_markers_table_is_named_by_its_marker_number(tmp_path, capsys):
    """trajectory.markers[2] is marker 3 (the file's index is 0-based; every other message counts markers from 1):
    the key names both."""
    subs = "".join(f'[[trajectory.markers]]\nkind = "setpoint"\ncentre = [{u}, 250.0]\n' for u in (340.0, 300.0))
    subs += '[[trajectory.markers]]\nkind = "circle"\ncentre = [380.0, 250.0]\nradius = -1.0\nomega = 0.2\n'
    err = _check_error(_ur10_markers(tmp_path, '[trajectory]\nkind = "markers"\n' + subs), capsys)
    assert "'trajectory.markers[2] (marker 3).radius' = -1.0" in err, err


def test_the_regions_fit_a_spread_along_u_by_the_semi_axis_along_u():
    """Markers' set-points ±140 px along u about marker 1's (the newcomer's c1d_unreachable.toml) fit the reference
    region reaching kappa a_u = 172.8 px along u (they were refused by the vertical semi-axis, 132.5 px); ±180 px is
    refused, per axis, with the kind's advice (not "move trajectory.centre", which kind = "markers" lacks)."""
    from rfc.design import design_regions

    sensor = (0.0, 640.0, 0.0, 480.0)
    advice = "bring the markers' set-points closer"
    reg = design_regions(sensor, [340.0, 250.0], 140.0, 0.6, "trajectory.markers", "px", (140.0, 0.0), advice)
    np.testing.assert_allclose(reg["a"], [288.0, 220.8])
    with pytest.raises(ConfigError):  # the scalar test alone (no per-axis extent) refuses it, as before
        design_regions(sensor, [340.0, 250.0], 140.0, 0.6, "trajectory.markers", "px")
    with pytest.raises(ConfigError) as e:
        design_regions(sensor, [340.0, 250.0], 180.0, 0.6, "trajectory.markers", "px", (180.0, 0.0), advice)
    msg = str(e.value)
    assert e.value.key == "trajectory.markers" and "180 along u, 0 along v" in msg and "[172.8, 132.5]" in msg, msg
    assert msg.endswith(advice) and "move trajectory.centre" not in msg, msg
    with pytest.raises(ConfigError):  # a box corner outside the ellipse, each axis inside its own semi-axis
        design_regions(sensor, [340.0, 250.0], 180.0, 0.6, "trajectory.markers", "px", (150.0, 110.0), advice)


def test_a_markers_task_spread_along_u_passes_the_pre_flight(tmp_path, capsys):
    subs = "".join(f'[[trajectory.markers]]\nkind = "setpoint"\ncentre = [{u}, 250.0]\n' for u in (340.0, 480.0, 200.0))
    code = cli.main(["check", str(_ur10_markers(tmp_path, '[trajectory]\nkind = "markers"\n' + subs))])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "path (marker 2): its x_d lies inside the reference region" in out.out, out.out


def test_a_pattern_point_off_the_sensor_is_named(tmp_path, capsys):
    err = _check_error(_ur10_markers(tmp_path, PATTERN + "pattern = [[340.0, 250.0], [700.0, 300.0], [268.0, 203.0]]\n"),
                       capsys)
    assert "'trajectory.pattern'" in err and "marker 2 at x_c = [700.0, 300.0] px" in err, err
    assert "point 2 of trajectory.pattern" in err and "[0, 640] x [0, 480] px" in err, err


def test_a_pattern_too_big_by_its_scale_names_the_scale(tmp_path, capsys):
    err = _check_error(_ur10_markers(tmp_path, PATTERN + "scale_amplitude = 0.9\n"), capsys)
    assert "'trajectory.pattern'" in err and "trajectory.scale_amplitude = 0.9" in err, err
    assert "shrink the pattern's reach" in err and "the markers' spread" in err and "shrink it" not in err, err


def test_a_nominal_marker_behind_the_camera_is_named(tmp_path, capsys):
    behind = MARKERS.replace("[-0.045, 0.06, 0.01]]", "[0.0, 0.0, -1.5]]")
    assert behind != MARKERS
    err = _check_error(_ur10_markers(tmp_path, markers=behind), capsys)
    assert "'tool.nominal_markers'" in err and "marker 3 (tool.nominal_markers[2] = [[0.0, 0.0, -1.5]]" in err, err
    assert "behind the camera" in err, err


def _findings(path, check=None):
    from rfc.config import load
    from rfc.preflight import check as preflight

    rep = preflight(load(path))
    return {f.check: f for f in rep.findings if check is None or f.check == check}


def test_the_posture_term_with_2m_equal_n_is_a_warning_and_its_null_space_is_stated(tmp_path):
    """controller.null_space_gain > 0 with 3 markers on the 6-joint UR10 (2m = n): the pre-flight warns that the term
    acts only during the reach (the newcomer's q_null_space_m_eq.toml was accepted silently); off, one ok line with
    the null space's dimension n − 2m = 0."""
    on = _ur10_markers(tmp_path, trajectory=PATTERN.replace("[trajectory]", "[trajectory]") + "scale_amplitude = 0.05\n")
    text = on.read_text().replace("hold_s = 0.0\n", "hold_s = 0.0\nnull_space_gain = 0.5\n")
    assert "null_space_gain = 0.5" in text
    on.write_text(text)
    f = _findings(on)["posture"]
    assert f.level == "warning" and "2m = n = 6" in f.message and "on (controller.null_space_gain = 0.5" in f.message
    assert "null_space_gain = 0" in f.fix
    off = _findings(_ur10_markers(tmp_path))["posture"]
    assert off.level == "ok" and "off" in off.message and "dimension n − 2m = 0" in off.message, off.message


def test_the_pre_flight_checks_the_stacked_jacobian_along_the_pattern_path(tmp_path, monkeypatch):
    """"P4 (path)": the nominal IK of points of the pattern's path from the design's pose and the stacked Ĵ₀'s
    σ²_min/σ²_max there. The newcomer's Kinova pattern spinning about its centroid (every line ok, then a stop on P4
    at 13.4 s) is infeasible: it loses rank along the spin; the UR10's breathing pattern is ok, and a warning once
    the threshold is above the value found (the threshold is the one used)."""
    from rfc import preflight

    spin = _findings(_centroid_spin(tmp_path))
    assert spin["P4 (markers)"].level == "ok"  # the design's pose alone passes, as the newcomer saw
    assert spin["P4 (path)"].level == "infeasible" and "rank lost" in spin["P4 (path)"].message
    ok = _findings(_ur10_markers(tmp_path))["P4 (path)"]
    assert ok.level == "ok", ok.message
    value = float(ok.message.split("≥ ")[1].split(" ")[0])
    assert preflight.PATH_COND_WARN < value < 1.0
    monkeypatch.setattr(preflight, "PATH_COND_WARN", value * 2)
    warned = _findings(_ur10_markers(tmp_path))["P4 (path)"]
    assert warned.level == "warning" and "docs/quirks.md" in warned.message, warned.message


def test_the_config_doc_rows_say_what_m_markers_require():
    """controller.hold_s, adaptation.rate_limit, cartesian.seek: their rows (docs/config.md) name what m > 1 requires,
    which rfc.markers.unsupported refuses otherwise (the newcomer needed three edit rounds)."""
    from rfc.config_doc import DOCS

    for key, need in (("controller.hold_s", "require 0"), ("adaptation.rate_limit", "require 0"),
                      ("cartesian.seek", "require false")):
        text = DOCS[key].meaning
        assert "m > 1 markers" in text and need in text, (key, text)
    doc = (Path(__file__).resolve().parent.parent / "docs" / "config.md").read_text()
    assert doc.count("m > 1 markers (tool.true_markers) require") >= 3
    md = (Path(__file__).resolve().parent.parent / "docs" / "experiments" / "markers.md").read_text()
    assert "| `points` |" in md and "P2 and the seek stay the tip's" not in md


def test_the_trajectory_line_gives_the_tasks_numbers_and_names_the_stand_in(tmp_path):
    """For m > 1 the pre-flight's trajectory line is the task's own (the kind, its m points, 1 segment for a
    set-point, in the singular), then the design's one-point stand-in said plainly (not "design proxy")."""
    subs = "".join(f'[[trajectory.markers]]\nkind = "setpoint"\ncentre = [{u}, 250.0]\n' for u in (340.0, 400.0, 280.0))
    f = _findings(_ur10_markers(tmp_path, '[trajectory]\nkind = "markers"\n' + subs))
    msg = f["trajectory"].message
    assert msg.startswith("markers of 3 points:") and "(1 quintic segment)" in msg and "design proxy" not in msg, msg
    assert "made for marker 1 alone, at its x_c [340.0, 250.0] px" in msg and "to 60 px" in msg, msg
    assert "the seek is off, cartesian.seek = false, for m > 1" in f["markers"].message
