"""The pre-flight (issue #7, item 2; rfc.preflight): each failure with its message, before anything is simulated."""

from __future__ import annotations

import pytest

from rfc import cli, preflight
from rfc.errors import InfeasibleError
from rfc.experiments import paper_config, simulate, with_changes

SHIPPED = ["paper", "rolled_camera", "ur5"]


def _levels(rep):
    return {f.check: f.level for f in rep.findings}


@pytest.mark.parametrize("name", SHIPPED)
def test_the_shipped_experiments_pass_their_preflight(name):
    from rfc.config import load
    from rfc.experiments import shipped

    rep = preflight.check(load(shipped(name)))
    assert not rep.infeasible, rep.text()
    levels = _levels(rep)
    for check in ("bounds", "sensor", "P0", "P1", "P5", "euler", "view", "start", "P4", "P3", "P2", "seek"):
        assert check in levels, check


def test_a_camera_that_never_sees_the_box_is_infeasible_with_the_numbers():
    cfg = with_changes(paper_config(), {"cartesian": {"centre": [0.10, 0.60, 0.4]}})  # a box far from the view
    rep = preflight.check(cfg)
    bad = {f.check: f for f in rep.infeasible}
    assert "view" in bad and "does not see the box" in bad["view"].message and "images at" in bad["view"].message
    assert "cartesian.centre" in bad["view"].fix
    with pytest.raises(InfeasibleError, match="view: the nominal camera does not see the box") as e:
        simulate(cfg, duration=0.01)
    assert e.value.findings[0][0] == "view"


def test_a_trajectory_larger_than_its_regions_is_infeasible():
    hand = {"x_E": [3.12, 1.57], "a": [1.8, 3.3], "xb_plus": [4.74, 4.54], "xb_minus": [1.5, -1.4]}
    cfg = with_changes(paper_config(), {"trajectory": {"radius": 1.5}, "regions": hand})  # κ a_h = 1.08 V < 1.5
    rep = preflight.check(cfg)
    bad = {f.check: f for f in rep.infeasible}
    assert "sensor" in bad and "leaves the reference region" in bad["sensor"].message
    assert "trajectory.radius" in bad["sensor"].fix


def test_an_external_region_off_the_sensor_is_infeasible():
    cfg = with_changes(paper_config(), {"regions": {"x_E": [3.12, 1.57], "a": [2.5, 3.3], "xb_plus": [4.74, 4.54],
                                                    "xb_minus": [1.5, -1.4]}})  # 3.12 + 2.5 > 5 V
    bad = {f.check: f for f in preflight.check(cfg).infeasible}
    assert "sensor" in bad and "leaves the sensor" in bad["sensor"].message


def test_task_boundaries_outside_the_external_region_break_P0():
    cfg = with_changes(paper_config(), {"regions": {"x_E": [3.12, 1.57], "a": [1.8, 3.3], "xb_plus": [4.95, 4.54],
                                                    "xb_minus": [1.5, -1.4]}})  # beyond x_E + a = 4.92 V
    rep = preflight.check(cfg)
    bad = {f.check: f for f in rep.infeasible}
    assert "P0" in bad or "sensor" in bad, rep.text()


def test_K_s_beyond_the_explicit_euler_bound_is_infeasible_with_the_bound():
    cfg = with_changes(paper_config(), {"gains": {"K_s": 500.0}})
    bad = {f.check: f for f in preflight.check(cfg).infeasible}
    assert "euler" in bad and "unstable" in bad["euler"].message
    bound = float(bad["euler"].fix.split("below ")[1].split(" ")[0])
    assert 50.0 < bound < 500.0  # the shipped K_s = 5 is far inside it
    # and the bound is real: well above it the simulated plant diverges, inside it it does not (the pre-flight
    # is bypassed here: build and simulate directly)
    from rfc.errors import DivergenceError
    from rfc.setup import build
    from rfc.simulation import simulate as raw_simulate

    with pytest.raises(DivergenceError):
        raw_simulate(build(with_changes(paper_config(), {"gains": {"K_s": 3.0 * bound}})), duration=1.0)
    raw_simulate(build(with_changes(paper_config(), {"gains": {"K_s": 0.5 * bound}})), duration=1.0)


def test_the_paper_law_gets_a_det_B_warning_and_the_clock_none():
    rep = preflight.check(with_changes(paper_config(), {"controller": {"reference": "paper"}}))
    assert _levels(rep)["det_B"] == "warning"
    assert "det_B" not in _levels(preflight.check(paper_config()))


def test_a_start_inside_the_view_is_a_warning():
    rep = preflight.check(with_changes(paper_config(), {"start": {"q": [-0.6, 1.8]}}))
    assert _levels(rep)["start"] == "warning"
    assert "inside the nominal view" in next(f.message for f in rep.findings if f.check == "start")


def test_warnings_go_into_the_summary():
    _, s = simulate(paper_config(), duration=0.05)
    assert s["preflight"]["infeasible"] == []
    assert any(w.startswith("P2:") for w in s["preflight"]["warnings"])
    assert s["designed"]["cartesian.centre"] == pytest.approx([0.4544, 0.2397, 0.40], abs=1e-4)


def test_rfc_check_exits_4_on_an_infeasible_config_and_0_on_the_shipped_ones(tmp_path, capsys):
    from rfc.experiments import shipped

    assert cli.main(["check", str(shipped("paper")), "--quiet"]) == 0
    text = shipped("paper").read_text().replace("K_s = 5.0 ", "K_s = 900.0 ")
    assert "K_s = 900.0" in text
    p = tmp_path / "bad.toml"
    p.write_text(text)
    capsys.readouterr()
    assert cli.main(["check", str(p)]) == cli.EXIT_INFEASIBLE == 4
    out = capsys.readouterr().out
    assert "INFEASIBLE" in out and "[FAIL] euler" in out and "Fix: lower gains.K_s below" in out
    assert cli.main(["run", str(p), "--out", str(tmp_path / "r"), "--quiet"]) == 4
    assert not (tmp_path / "r").exists()  # nothing simulated, nothing written


def test_rfc_check_on_a_sweep_file_checks_its_first_run(capsys):
    from rfc.experiments import shipped

    assert cli.main(["check", str(shipped("robustness")), "--quiet"]) == 0
    assert "a sweep of 200 runs" in capsys.readouterr().out


def test_the_preflight_says_which_hypotheses_need_the_seek():
    from rfc.sweep import load_spec, plan
    from rfc.experiments import shipped

    cfg = plan(load_spec(shipped("robustness")))[2].config
    rep = preflight.check(cfg)
    seek = next(f for f in rep.findings if f.check == "seek")
    assert seek.level == "warning" and "need the seek" in seek.message and "0.14 m tool" in seek.message
    n_need, n_all = map(int, seek.message.split("from this start ")[1].split(" hypotheses")[0].split(" of "))
    assert 0 < n_need < n_all == 135


def test_rfc_check_says_when_the_bounds_are_the_defaults(tmp_path, capsys):
    """Issue #16: no [uncertainty] table (paper.toml) -> default bounds, named in rfc check; a full table -> ok."""
    from rfc import design
    from rfc.experiments import shipped

    assert cli.main(["check", str(shipped("paper"))]) == 0
    out = capsys.readouterr().out
    assert "[warn] bounds: [uncertainty] absent: default bounds" in out
    assert "tool_length_m = [0.035, 0.105] m (nominal ± 50%)" in out and "camera_height_m = [1.105, 1.495] m" in out
    rep = preflight.check(with_changes(paper_config(), {"uncertainty": {"tool_length_m": [0.05, 0.14]}}))
    bounds = next(f for f in rep.findings if f.check == "bounds")
    assert bounds.message.startswith("[uncertainty] partly absent") and "tool_length_m" not in bounds.message
    full = {k: [] for k in design.DEFAULT_BOUNDS}
    rep = preflight.check(with_changes(paper_config(), {"uncertainty": full}))
    bounds = next(f for f in rep.findings if f.check == "bounds")
    assert bounds.level == "ok" and "known exactly" in bounds.message


def test_rfc_check_all_counts_the_starts_a_sweep_skips(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text('base = "paper"\n[axes]\n"start.side_deg" = [45.0, 270.0]\n[overrides]\n"start.q" = "auto"\n'
                 '"start.outside_m" = 0.15\n')
    assert cli.main(["check", str(p), "--all", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "run 0: skipped by the sweep: start out of reach (start.side_deg = 45.0" in out
    assert "0 of 2 runs infeasible, 1 skipped (start out of reach)" in out


# ---------------------------------------------------------------- the newcomer's findings (issues #15/#16)


@pytest.mark.parametrize("plant, key, words", [
    ({"damping": 0.05}, "plant.damping", "0 with sim.plant = \"pinocchio\""),
    ({"friction": 0.03}, "plant.friction", "0 with sim.plant = \"pinocchio\""),
    ({"friction": [0.1, 0.1, 0.1]}, "plant.friction", "2 numbers >= 0 (one per joint)"),
])
def test_rfc_check_refuses_the_plant_keys_that_rfc_run_refuses(plant, key, words):
    """mine/bad_fric_pin.toml, mine/bad_fric_list.toml: check passed what build (rfc run) refused."""
    from rfc.errors import ConfigError
    from rfc.setup import build

    cfg = with_changes(paper_config(), {"plant": plant, "sim": {"plant": "pinocchio"}})
    with pytest.raises(ConfigError) as by_check:
        preflight.check(cfg)
    with pytest.raises(ConfigError) as by_run:
        build(cfg)
    assert by_check.value.key == key and words in str(by_check.value)
    assert str(by_check.value) == str(by_run.value)  # the same validation, the same words


def _pixel_cfg(changes=None):
    from rfc.config import load
    from rfc.experiments import shipped

    cfg = load(shipped("pixel_camera"))
    return with_changes(cfg, changes) if changes else cfg


def test_a_pixel_camera_gets_its_unit_in_the_trajectory_line_and_the_latency_warning():
    cfg = _pixel_cfg({"camera": {"sensor": {"latency_s": 0.03}}})
    width = cfg["camera"]["nominal"]["intrinsics"]["width"]
    scale = 0.5 * width / 5.0  # image_scale: the half-width against the PSD's 5 V
    rep = preflight.check(cfg)
    traj = next(f for f in rep.findings if f.check == "trajectory")
    assert f"{rep.trajectory.extent:.4g} px" in traj.message and " px/s" in traj.message, traj.message
    lat = next(f for f in rep.findings if f.check == "latency" and f.level == "warning")
    assert f"{0.026 * scale:.2g} px instead of {6.6e-4 * scale:.2g} px" in lat.message, lat.message
    assert " V" not in lat.message


def test_the_psd_latency_warning_keeps_the_measured_volts():
    rep = preflight.check(with_changes(paper_config(), {"camera": {"sensor": {"latency_s": 0.03}}}))
    lat = next(f for f in rep.findings if f.check == "latency" and f.level == "warning")
    assert "0.026 V instead of 0.00066 V" in lat.message


def test_occluded_spans_cut_the_sensor_exactly():
    b = (-5.0, 5.0, -5.0, 5.0)
    halves = [[-5.0, -5.0, 0.0, 5.0], [0.0, -5.0, 5.0, 5.0]]  # two halves: the whole sensor
    assert preflight.occluded_spans(halves, b, 0.0, 10.0) == [(0.0, 10.0)]
    gap = [[-5.0, -5.0, -0.1, 5.0], [0.1, -5.0, 5.0, 5.0]]  # a strip 0.2 V wide stays free
    assert preflight.occluded_spans(gap, b, 0.0, 10.0) == []
    timed = [[-6.0, -6.0, 6.0, 6.0, 2.0, 3.0], [-6.0, -6.0, 6.0, 6.0, 3.0, 4.5], [-6, -6, 6, 6, 8.0, 20.0]]
    assert preflight.occluded_spans(timed, b, 0.0, 10.0) == [(2.0, 4.5), (8.0, 10.0)]


def test_an_occluder_over_the_whole_sensor_for_the_whole_run_is_infeasible():
    """mine/bad_occl_all.toml: nothing can ever be measured."""
    cfg = with_changes(paper_config(), {"camera": {"sensor": {"occluders": [[-5.0, -5.0, 5.0, 5.0]]}}})
    bad = {f.check: f for f in preflight.check(cfg).infeasible}
    assert "occluders" in bad and "camera.sensor.occluders" in bad["occluders"].message
    assert "can never be measured" in bad["occluders"].message
    cfg2 = with_changes(paper_config(), {"camera": {"sensor": {"occluders": [[-5.0, -5.0, 5.0, 5.0, 20.0, 22.0]]}}})
    rep = preflight.check(cfg2)
    warn = [f for f in rep.findings if f.check == "occluders"]
    assert [f.level for f in warn] == ["warning"] and "for 2 s" in warn[0].message and "20..22 s" in warn[0].message
    cfg3 = with_changes(paper_config(), {"camera": {"sensor": {"occluders": [[-5.0, -5.0, 4.9, 5.0]]}}})
    assert not [f for f in preflight.check(cfg3).findings if f.check == "occluders"]  # a strip stays visible


def test_a_latency_beyond_what_was_measured_warns_and_beyond_the_run_is_infeasible():
    """mine/bad_latency_big.toml: camera.sensor.latency_s = 2 passed silently."""
    rep = preflight.check(with_changes(paper_config(), {"camera": {"sensor": {"latency_s": 2.0}}}))
    big = [f for f in rep.findings if f.check == "latency" and "beyond" in f.message]
    assert len(big) == 1 and big[0].level == "warning" and "camera.sensor.latency_s = 2 s" in big[0].message
    rep2 = preflight.check(with_changes(paper_config(), {"camera": {"sensor": {"latency_s": 0.05}}}))
    assert not [f for f in rep2.findings if f.check == "latency" and "beyond" in f.message]
    cfg = with_changes(paper_config(), {"sim": {"duration": 3.0}, "camera": {"sensor": {"latency_s": 3.0}}})
    bad = {f.check: f for f in preflight.check(cfg).infeasible}
    assert "latency" in bad and "no frame is ever delivered" in bad["latency"].message
