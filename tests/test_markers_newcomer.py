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


def _centroid_spin(tmp_path: Path) -> Path:
    path = tmp_path / "spin.toml"
    path.write_text(SPIN)
    return path


def test_a_centroid_pivot_run_folder_rebuilds_its_run_bit_for_bit(tmp_path, capsys):
    """`rfc run` of a pivot = "centroid" pattern, then `rfc run` of its folder's config.toml: the folder holds the
    user's trajectory.centre (the design wrote marker 1's x_c over it, and the rebuild moved the pattern by 0.39 V)
    and trajectory.pattern (docs/experiments/markers.md says it does), and the rebuild's x_d is the same, bit for
    bit."""
    import tomllib

    src = _centroid_spin(tmp_path)
    first, again = tmp_path / "k1", tmp_path / "k1_rebuild"
    code = cli.main(["run", str(src), "--out", str(first), "--quiet", "--duration", "0.3", "--no-scene", "--full-log"])
    assert code in (cli.EXIT_NOT_TRACKED, 0), capsys.readouterr().err
    saved = tomllib.loads((first / "config.toml").read_text())
    assert saved["trajectory"]["centre"] == [0.5, 0.0]  # the user's, not marker 1's
    P = np.asarray(saved["trajectory"]["pattern"], float)
    assert P.shape == (3, 2) and np.all(np.isfinite(P))
    assert "trajectory.pattern" in (first / "config.toml").read_text().splitlines()[1]  # named as designed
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


def test_design_regions_refuses_a_stacked_centre_by_name():
    from rfc.design import design_regions

    with pytest.raises(ConfigError) as e:
        design_regions((0.0, 640.0, 0.0, 480.0), [340.0, 250.0, 300.0, 310.0], 8.0, 0.6, "trajectory.radius", "px")
    assert e.value.key == "trajectory" and "1 feature point" in str(e.value)
    assert design_regions((0.0, 640.0, 0.0, 480.0), [340.0, 250.0], 8.0, 0.6, "trajectory.radius", "px")["x_E"] \
        == [340.0, 250.0]  # one point as before
