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
