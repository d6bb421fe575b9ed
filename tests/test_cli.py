"""The `rfc` command and the run folders it writes."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rfc import cli
from rfc.experiments import PAPER_TOML

ROOT = Path(__file__).resolve().parents[1]


def short_config(tmp_path: Path, duration: float = 1.0, extra: str = "") -> Path:
    text = PAPER_TOML.read_text().replace("duration = 60.0", f"duration = {duration}")
    text = text.replace('urdf = "scara_tool.urdf"', f'urdf = "{ROOT / "urdf" / "scara_tool.urdf"}"')
    p = tmp_path / "short.toml"
    p.write_text(text + extra)
    return p


def test_run_writes_a_complete_folder_and_never_overwrites(tmp_path, capsys):
    cfg = short_config(tmp_path)
    out = tmp_path / "run1"
    assert cli.main(["run", str(cfg), "--out", str(out), "--quiet", "--no-scene"]) == cli.EXIT_NOT_TRACKED  # 1 s
    names = {p.name for p in out.iterdir()}
    assert {"config.toml", "log.npz", "summary.json", "paths.png", "image.png", "error.png", "depth.png",
            "lyapunov.png"} <= names
    assert [n for n in names if n.startswith(".")] == [".complete"], "only the completion marker is hidden"
    summary = json.loads((out / "summary.json").read_text())
    for key in ("start_outside_view", "entered_view_s", "rms_error_first_period_V", "rms_error_last_period_V",
                "lyapunov_initial", "max_lyapunov_increase", "final_depth_estimate_m", "final_true_depth_m",
                "preconditions", "peak_torque_fraction", "peak_velocity_fraction", "sim_seconds",
                "wall_seconds", "steps"):
        assert key in summary, key
    assert set(summary["preconditions"]) == {f"P{i}" for i in range(6)}
    assert summary["steps"] == 1000 and summary["sim_seconds"] == pytest.approx(1.0)
    with np.load(out / "log.npz") as z:
        assert z["t"].shape == (1001,) and z["q"].shape == (1001, 2)
    # the written config runs again as it is
    from rfc import config

    assert config.load(out / "config.toml")["sim"]["duration"] == 1.0
    before = (out / "summary.json").read_text()
    capsys.readouterr()
    assert cli.main(["run", str(cfg), "--out", str(out), "--quiet", "--no-scene"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert (out / "summary.json").read_text() == before  # untouched
    assert cli.main(["run", str(cfg), "--out", str(out), "--quiet", "--no-scene", "--overwrite"]) == 3
    assert not list(tmp_path.glob(".run1*")), "no temporary folder left behind"


def test_bad_config_exits_2_and_names_the_key(tmp_path, capsys):
    cfg = short_config(tmp_path, extra="\n[sim.extra]\nx = 1\n")
    assert cli.main(["run", str(cfg), "--out", str(tmp_path / "r"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "sim.extra" in err
    assert not (tmp_path / "r").exists()


def test_diverged_run_keeps_its_log(tmp_path, capsys):
    text = "\n".join(["", ""])
    cfg = short_config(tmp_path, duration=3.0)
    t = cfg.read_text().replace("alpha_r = 0.7 ", "alpha_r = 1000.0 ").replace("seed = 0", "seed = 0\nmax_joint_speed = 20.0"
                                                                                      "\ntorque_limit_factor = 0.0")
    cfg.write_text(t + text)
    out = tmp_path / "div"
    assert cli.main(["run", str(cfg), "--out", str(out), "--quiet", "--no-scene"]) == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["diverged"] and "diverged at t" in summary["error"]
    with np.load(out / "log.npz") as z:
        assert 0 < len(z["t"]) < 3000


def test_paper_compare_table(tmp_path):
    out = tmp_path / "paper"
    rc = cli.main(["paper", "--compare", "--duration", "2", "--out", str(out), "--quiet", "--no-scene"])
    assert rc == cli.EXIT_NOT_TRACKED  # 2 s: too short to track a whole period
    table = (out / "comparison.md").read_text()
    for name in ("regional_adaptive", "image_only", "exact_kinematics_assumed", "no_adaptation"):
        assert name in table
        if name != "regional_adaptive":
            assert (out / "compare" / name / "summary.json").is_file()
    rows = json.loads((out / "comparison.json").read_text())
    assert rows["image_only"]["entered_view_s"] is None or rows["image_only"]["entered_view_s"] > 0


def test_progress_prints_unless_quiet(monkeypatch, capsys):
    clock = iter([0.0, 3.0, 3.5, 6.0])  # construction, then one reading per call
    monkeypatch.setattr(cli.time, "perf_counter", lambda: next(clock))
    p = cli.Progress("paper", quiet=False)
    p(5.0, 60.0)  # 3 s of wall time: printed
    p(6.0, 60.0)  # 0.5 s later: not yet
    p(7.0, 60.0)
    err = capsys.readouterr().err
    assert err.count("[rfc] paper: t =") == 2 and "5.0 / 60.0" in err
    monkeypatch.setattr(cli.time, "perf_counter", iter([0.0, 100.0]).__next__)
    q = cli.Progress("paper", quiet=True)
    q(5.0, 60.0)
    assert capsys.readouterr().err == ""


def test_console_script_is_installed():
    exe = Path(sys.executable).parent / "rfc"
    if not exe.exists():
        pytest.skip("rfc is not installed in this interpreter's environment (run through scripts/test.sh)")
    res = subprocess.run([str(exe), "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "paper" in res.stdout and "view" in res.stdout


def test_readme_example_runs(tmp_path, monkeypatch):
    """The README's Python example, executed as it is written there."""
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "the README must hold a Python example"
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    assert "summary" in namespace and namespace["summary"]["start_outside_view"] is True


def test_run_compare_writes_every_variant_and_one_overlay_figure(tmp_path, capsys):
    """`rfc run CONFIG --compare` runs the variants of `rfc paper --compare` for any config."""
    from PIL import Image

    from rfc.experiments import COMPARISONS, ROLLED_TOML

    text = ROLLED_TOML.read_text().replace("duration = 60.0", "duration = 1.0")
    text = text.replace('urdf = "scara_tool.urdf"', f'urdf = "{ROOT / "urdf" / "scara_tool.urdf"}"')
    cfg = tmp_path / "rolled.toml"
    cfg.write_text(text)
    out = tmp_path / "cmp"
    assert cli.main(["run", str(cfg), "--compare", "--out", str(out), "--quiet", "--no-scene"]) == 3
    rows = json.loads((out / "comparison.json").read_text())
    assert list(rows) == list(COMPARISONS)
    assert rows["image_only"]["entered_view_s"] is None  # no Cartesian pull: never sees the target
    assert rows["no_adaptation"]["theta_relative_change"]["theta_k"] == 0.0
    assert rows["regional_adaptive"]["theta_relative_change"]["theta_k"] > 0.0
    for name in list(COMPARISONS)[1:]:
        assert (out / "compare" / name / "summary.json").is_file()
    with Image.open(out / "comparison.png") as im:
        assert im.size[0] > 600 and im.size[1] > 300
    md = (out / "comparison.md").read_text()
    assert all(name in md for name in COMPARISONS) and "energy residual" in md
