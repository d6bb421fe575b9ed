"""The pre-flight per marker (issue #18, item 5; rfc.preflight.per_marker): each marker's own lines, each with a case
that fails it. The cases change only the nominal markers, the regions or the per-marker set-points of
rfc/experiments/ur5_markers.toml."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from rfc import cli, preflight
from rfc.config import load
from rfc.experiments import shipped, with_changes

LINES = ("path", "P0", "P1", "view", "start", "P4", "P3")
# ur5_markers' designed regions (rfc check rfc/experiments/ur5_markers.toml), given so that a moved set-point does not
# move them
REGIONS = {"x_E": [0.3, -0.3], "a": [4.512, 4.512], "xb_plus": [4.3608, 3.7608], "xb_minus": [-3.7608, -4.3608]}


@pytest.fixture(scope="module")
def base():
    return load(shipped("ur5_markers"))


def _levels(rep):
    return {f.check: f.level for f in rep.findings}


def _find(rep, check):
    (f,) = [f for f in rep.findings if f.check == check]
    return f


def _setpoints(cfg, centres, **changes):
    """ur5_markers with one set-point per marker (kind = "markers") at ``centres`` and ``changes``."""
    c = copy.deepcopy(cfg)
    c["trajectory"] = {"kind": "markers", "markers": [{"kind": "setpoint", "centre": list(x)} for x in centres]}
    return with_changes(c, changes)


PATTERN = [[0.3, -0.3], [2.0, -0.6], [0.2, 1.9]]  # about ur5_markers' nominal pattern image


def test_every_marker_has_its_own_lines_and_the_shipped_config_passes_them(base):
    rep = preflight.check(base)
    levels = _levels(rep)
    for a in (1, 2, 3):
        for line in LINES:
            assert f"{line} (marker {a})" in levels, (line, a)
    assert "P4 (markers)" in levels
    assert not rep.infeasible, rep.text()
    # marker 3 stands farthest out: for a few box points x cameras of the bounds it leaves the external region
    assert levels["P3 (marker 3)"] == "warning" and levels["P3 (marker 1)"] == "ok"
    assert "of 1875" in _find(rep, "P3 (marker 3)").message
    # the stacked 6 x 6 nominal Jacobian's conditioning at the design's pose: docs/experiments/markers.md's 4.0e-4
    msg = _find(rep, "P4 (markers)").message
    assert "(6 × 6)" in msg and "0.000422 at the design's pose" in msg
    # the old stand-in sentence is gone: the per-marker lines are named
    assert "'(marker i)'" in _find(rep, "markers").message


def test_a_marker_behind_the_camera_fails_its_view_and_depth_lines(base):
    nominal = copy.deepcopy(base["tool"]["nominal_markers"])
    nominal[2] = [0.0, 0.0, -1.5]  # 1.5 m above the flange: above the camera (1.2 m over the plane)
    rep = preflight.check(_setpoints(base, PATTERN, tool={"nominal_markers": nominal}))
    levels = _levels(rep)
    assert levels["view (marker 3)"] == "infeasible" and "behind the nominal camera" in _find(rep, "view (marker 3)").message
    assert levels["P4 (marker 3)"] == "infeasible" and "≤ 0 over the box" in _find(rep, "P4 (marker 3)").message
    assert levels["P4 (markers)"] == "infeasible" and "marker(s) 3 behind" in _find(rep, "P4 (markers)").message
    assert levels["P3 (marker 3)"] == "warning"
    for a in (1, 2):  # the others are unaffected
        assert levels[f"view (marker {a})"] == "ok" and levels[f"P4 (marker {a})"] == "ok"
    with pytest.raises(preflight.InfeasibleError, match=r"view \(marker 3\)"):
        rep.raise_if_infeasible()


def test_a_marker_path_leaving_the_reference_region_fails_path_and_p0(base):
    rep = preflight.check(_setpoints(base, [PATTERN[0], [4.5, 0.0], PATTERN[2]], regions=REGIONS))
    levels = _levels(rep)
    f = _find(rep, "path (marker 2)")
    assert f.level == "infeasible" and "at [4.5, 0.0] V" in f.message and "regions.a" in f.fix
    # f_Er of (4.5, 0) against x_E = (0.3, -0.3), κ a: computed here from the regions
    kappa = rep.cfg["regions"]["kappa"]
    n_E = rep.cfg["regions"]["n_E"]
    f_er = sum(abs((x - c) / (kappa * 4.512)) ** n_E for x, c in zip((4.5, 0.0), (0.3, -0.3))) - 1.0
    assert f"f_Er = {f_er:.3g}" in f.message
    assert levels["P0 (marker 2)"] == "infeasible"
    assert levels["path (marker 1)"] == "ok" and levels["path (marker 3)"] == "ok"


def test_a_marker_whose_task_region_misses_the_reference_region_fails_p1(base):
    rep = preflight.check(_setpoints(base, [PATTERN[0], [2.5, 2.0], PATTERN[2]], regions=REGIONS))
    levels = _levels(rep)
    assert levels["P1 (marker 2)"] == "infeasible"
    assert levels["path (marker 2)"] == "ok" and levels["P0 (marker 2)"] == "ok"  # inside the reference region
    assert levels["P1 (marker 1)"] == "ok" and levels["P1 (marker 3)"] == "ok"


def test_a_marker_inside_the_view_at_the_start_is_a_start_warning(base):
    rep0 = preflight.check(base)
    from rfc.setup import known_arm, make_camera

    known = known_arm(base)
    r0, R0, _, _ = known.kinematics(known.q_from_angles(rep0.cfg["start"]["q"], "start.q"))
    # the nominal marker that, at the start pose, sits 7 cm under the box centre (where the camera looks)
    target = np.array(rep0.cfg["cartesian"]["centre"]) - [0.0, 0.0, 0.07]
    nominal = copy.deepcopy(base["tool"]["nominal_markers"])
    nominal[2] = np.round(R0.T @ (target - r0), 4).tolist()
    cam = make_camera(rep0.cfg["camera"]["nominal"], rep0.cfg["robot"]["plane_height"], "camera.nominal")
    assert cam.measure(r0 + R0 @ np.array(nominal[2])) is not None  # the case: in view at the start
    rep = preflight.check(_setpoints(base, PATTERN, tool={"nominal_markers": nominal}))
    f = _find(rep, "start (marker 3)")
    assert f.level == "warning" and "starts inside the nominal view" in f.message
    assert _levels(rep)["start (marker 1)"] == "ok"


def test_markers_on_one_line_through_the_tip_lose_the_stacked_rank(base):
    line = [[0.0, 0.0, 0.07], [0.0, 0.0, -0.03], [0.0, 0.0, -0.13]]  # along the tool axis: its turn is unseen
    rep = preflight.check(with_changes(base, {"tool": {"nominal_markers": line}}))
    f = _find(rep, "P4 (markers)")
    assert f.level == "infeasible" and "rank lost at the design's pose" in f.message and "spread the markers" in f.fix
    for a in (1, 2, 3):  # each marker alone is fine
        assert _levels(rep)[f"P4 (marker {a})"] == "ok"


def test_rfc_check_prints_the_per_marker_lines(capsys):
    assert cli.main(["check", str(shipped("ur5_markers"))]) == 0
    out = capsys.readouterr().out
    for a in (1, 2, 3):
        assert f"view (marker {a}): the nominal camera sees it" in out
    assert "[warn] P3 (marker 3)" in out
