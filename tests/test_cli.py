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
    for key in ("start_outside_view", "entered_view_s", "rms_error_first_period", "rms_error_last_period",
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


def test_a_figure_or_the_scene_failing_after_the_run_loses_nothing(tmp_path, capsys, monkeypatch):
    """Issue #17, item 2: the summary and log are written first; a figure and the scene that raise
    are named (stderr, summary.json) and skipped; the folder is complete; the exit code is the run's."""
    from rfc import plots, viz
    from rfc.results import check_complete

    def broken_lyapunov(run):
        raise RuntimeError("made to fail by the test")

    def broken_scene(run, folder, **kw):
        raise OSError(2, "No such file or directory", "package://robot/meshes/base.dae")

    monkeypatch.setattr(plots, "plot_lyapunov", broken_lyapunov)
    monkeypatch.setattr(viz, "save_scene", broken_scene)
    out = tmp_path / "r"
    rc = cli.main(["run", str(short_config(tmp_path, duration=1.0)), "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == cli.EXIT_NOT_TRACKED, cap.err  # the run's outcome (too_short), not 2 (bad input)
    check_complete(out)  # the marker and every file it lists
    names = {p.name for p in out.iterdir()}
    assert {"config.toml", "log.npz", "summary.json", "paths.png", "image.png", "error.png", "depth.png",
            "camera_view.png", "camera_view.gif"} <= names
    assert "lyapunov.png" not in names and "scene.html" not in names
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "too_short"
    assert s["output_failures"] == {"lyapunov.png": "RuntimeError: made to fail by the test",
                                    "scene.html": "FileNotFoundError: [Errno 2] No such file or directory: "
                                                  "'package://robot/meshes/base.dae'"}
    assert "rfc: warning: lyapunov.png was not written: RuntimeError: made to fail by the test" in cap.err
    assert "rfc: warning: scene.html was not written: FileNotFoundError" in cap.err
    assert "not written: lyapunov.png (RuntimeError: made to fail by the test)" in cap.out


def test_the_python_api_warns_and_keeps_the_run_when_a_figure_fails(tmp_path, monkeypatch):
    from rfc import plots
    from rfc.experiments import paper_config, run
    from rfc.results import OutputWarning

    def broken(run):
        raise ValueError("no")

    monkeypatch.setattr(plots, "plot_paths", broken)
    with pytest.warns(OutputWarning, match="paths.png was not written: ValueError: no"):
        _, summary, folder = run(paper_config(), out=tmp_path / "r", duration=0.3, scene=False)
    assert summary["output_failures"] == {"paths.png": "ValueError: no"}
    assert json.loads((folder / "summary.json").read_text())["output_failures"] == summary["output_failures"]
    assert (folder / "image.png").is_file() and not (folder / "paths.png").exists()


def test_the_first_compile_is_announced_unless_quiet(monkeypatch, capsys):
    """Issue #17, item 7: a cold numba cache makes the first run silent for about 30 s; the notice
    is printed before the first kernel call when rfc.experiments.cold_kernels finds kernels to compile."""
    from rfc import experiments
    from rfc.experiments import COMPILE_NOTICE, paper_config, simulate

    monkeypatch.setattr(experiments, "cold_kernels", lambda plant=None, loop=None, markers=1: ["rfc.simulation._euler"])
    simulate(paper_config(), duration=0.01)
    assert COMPILE_NOTICE in capsys.readouterr().err
    simulate(paper_config(), duration=0.01, quiet=True)
    assert COMPILE_NOTICE not in capsys.readouterr().err
    monkeypatch.setattr(experiments, "cold_kernels", lambda plant=None, loop=None, markers=1: [])
    simulate(paper_config(), duration=0.01)
    assert COMPILE_NOTICE not in capsys.readouterr().err


def test_check_announces_the_compile_too(monkeypatch, capsys):
    """Issue #19's newcomer, finding 3: a first `rfc check` compiled the law's kernels for 2 minutes in silence."""
    from rfc import experiments
    from rfc.experiments import CHECK_KERNELS, COMPILE_NOTICE, PAPER_TOML

    asked = []
    monkeypatch.setattr(experiments, "cold_kernels",
                        lambda plant=None, loop=None, kernels=None, markers=1: asked.append(kernels)
                        or ["rfc.law.control_step_pre"])
    assert cli.main(["check", str(PAPER_TOML)]) == 0
    assert COMPILE_NOTICE in capsys.readouterr().err and asked == [CHECK_KERNELS]
    monkeypatch.setattr(experiments, "cold_kernels", lambda plant=None, loop=None, kernels=None, markers=1: [])
    assert cli.main(["check", str(PAPER_TOML)]) == 0
    assert COMPILE_NOTICE not in capsys.readouterr().err


def test_cold_kernels_reads_numbas_own_cache(tmp_path):
    """In this process the kernels are compiled (none is cold); a process whose numba cache folder
    is empty finds the simulation's kernels cold (numba's index loader, nothing compiled)."""
    from rfc.experiments import cold_kernels, paper_config, simulate

    simulate(paper_config(), duration=0.01)
    assert cold_kernels("pinocchio", paper_config()["sim"]["loop"]) == []  # what simulate asks before its run
    env = {**__import__("os").environ, "NUMBA_CACHE_DIR": str(tmp_path / "empty"), "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", "from rfc.experiments import cold_kernels; print(cold_kernels())"],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "rfc.plants._euler" in out.stdout and "rfc.simulation._sense_and_pre" in out.stdout
    code = "from rfc.experiments import CHECK_KERNELS, cold_kernels; print(cold_kernels(kernels=CHECK_KERNELS))"
    o = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert o.returncode == 0 and "rfc.law.control_step_pre" in o.stdout, o.stdout + o.stderr  # what rfc check compiles
    from rfc import native

    if native.cached_library() is not None:  # the compiled loop (issue #19) is the first kernel of such a run
        assert "rfc.compiled.loop_kernel" in out.stdout
        # ... and it never calls the Python loop's Euler step (the seek runs in the kernel): not announced for it,
        # while a run on the Python loop still is
        for loop, euler in (("auto", False), ("python", True)):
            code = f"from rfc.experiments import cold_kernels; print(cold_kernels('pinocchio', {loop!r}))"
            o = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
            assert o.returncode == 0, o.stderr
            assert ("rfc.plants._euler" in o.stdout) is euler, (loop, o.stdout)
            assert ("rfc.simulation._sense_and_pre" in o.stdout) is euler, (loop, o.stdout)
            assert ("rfc.compiled.loop_kernel" in o.stdout) is not euler, (loop, o.stdout)
    # a MuJoCo run never calls the Pinocchio plant's Euler step: it must not stay "cold" for ever
    # (a MuJoCo sweep printed the compile notice before every run)
    code = "from rfc.experiments import cold_kernels; print(cold_kernels('mujoco'))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "rfc.plants._euler" not in out.stdout and "rfc.simulation._sense_and_pre" in out.stdout
    assert "rfc.compiled.loop_kernel" not in out.stdout  # MuJoCo runs on the Python loop


MARKERS_TOML = ROOT / "rfc" / "experiments" / "ur5_markers.toml"


def test_a_markers_run_checks_the_kernels_it_calls(monkeypatch, capsys):
    """m > 1 (tool.true_markers): simulate and rfc check ask cold_kernels about the markers' kernels (m = 3),
    m = 1 keeps the loop's; what each asks is the marker count of its config."""
    from rfc import experiments
    from rfc.experiments import CHECK_KERNELS, CHECK_MARKER_KERNELS, marker_count, paper_config, simulate
    from rfc.config import load

    assert marker_count(load(MARKERS_TOML)) == 3 and marker_count(paper_config()) == 1
    asked = []
    monkeypatch.setattr(experiments, "cold_kernels",
                        lambda plant=None, loop=None, kernels=None, markers=1: asked.append((kernels, markers)) or [])
    simulate(MARKERS_TOML, duration=0.01)
    simulate(paper_config(), duration=0.01)
    assert asked == [(None, 3), (None, 1)]
    asked.clear()
    assert cli.main(["check", str(MARKERS_TOML)]) == 0
    assert cli.main(["check", str(PAPER_TOML)]) == 0
    assert asked == [(CHECK_MARKER_KERNELS, 3), (CHECK_KERNELS, 1)]
    capsys.readouterr()


def test_a_markers_run_announces_the_compile_once(tmp_path):
    """A markers sweep printed the compile notice before every run: cold_kernels checked the m = 1 loop's kernels
    (rfc.compiled.loop_kernel, rfc.simulation._sense_and_pre, ...), which a markers run never calls. In an empty
    NUMBA_CACHE_DIR every kernel of MARKER_KERNELS is cold (so a first run announces) and none of the m = 1 loop's is
    asked for; and every kernel of MARKER_KERNELS is one a markers run calls: after a short markers run in this
    process each has a compiled signature (numba caches it, so the next process finds it warm) and cold_kernels finds
    nothing. (Checked without compiling from scratch in a subprocess, which takes 5-8 min.)"""
    import importlib

    from rfc import native
    from rfc.experiments import MARKER_KERNELS, cold_kernels, simulate

    env = {**__import__("os").environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT)}
    ask = "from rfc.experiments import cold_kernels; print(cold_kernels('pinocchio', 'auto', markers=3))"
    o = subprocess.run([sys.executable, "-c", ask], capture_output=True, text=True, env=env, timeout=300)
    assert o.returncode == 0, o.stderr
    cold_m = o.stdout.strip()
    for name in MARKER_KERNELS:  # all cold before the first run (_gn_chains only with the native build)
        assert (name in cold_m) or name == "rfc.design._gn_chains", (name, cold_m)
    assert "rfc.simulation._sense_and_pre" not in cold_m and "rfc.compiled.loop_kernel" not in cold_m
    simulate(str(MARKERS_TOML), duration=0.01, quiet=True)
    for name in MARKER_KERNELS:
        if name == "rfc.design._gn_chains" and native.cached_library() is None:
            continue  # the pre-flight's P2 chains run only with the native build
        mname, attr = name.rsplit(".", 1)
        assert getattr(importlib.import_module(mname), attr).signatures, f"{name}: a markers run never called it"
    assert cold_kernels("pinocchio", "auto", markers=3) == []


def test_check_says_when_runs_would_take_the_python_loop(monkeypatch, tmp_path, capsys):
    """rfc check without a C++ compiler (and no library built before) said nothing, while rfc run warns
    (NativeUnavailable); now it prints the run's warning text in one line, and with sim.loop = "compiled" and an
    ineligible run LoopFallback's. With the native build there, or sim.loop = "python", no such line."""
    import warnings

    from rfc import native
    from rfc import simulation as sim_mod
    from rfc.experiments import paper_config, simulate
    from rfc.native import _build as nbuild

    cfg = short_config(tmp_path, duration=0.05)
    lines = lambda err: [x for x in err.splitlines() if "Python loop" in x or "Python path" in x]  # noqa: E731
    monkeypatch.setattr(native, "_tried", False)  # as in a fresh process with no library loaded
    monkeypatch.setattr(native, "_lib", None)
    if native.cached_library() is not None:  # the build is there: the compiled loop runs, nothing to say
        assert cli.main(["check", str(cfg)]) == 0
        assert lines(capsys.readouterr().err) == []
    monkeypatch.setattr(native, "_tried", False)  # (the pre-flight's P2 loaded the library there)
    monkeypatch.setattr(native, "_lib", None)
    monkeypatch.setattr(nbuild, "cache_root", lambda: tmp_path / "no-cache")  # no library built before ...
    (tmp_path / "no-cache").mkdir()
    monkeypatch.setenv("CXX", "/nonexistent/g++")  # ... and no compiler
    assert cli.main(["check", str(cfg)]) == 0
    said = lines(capsys.readouterr().err)
    assert len(said) == 1 and said[0].startswith("[rfc] NativeUnavailable: "), said
    assert "no working C++ compiler '/nonexistent/g++'" in said[0]
    monkeypatch.setattr(nbuild, "_warned", False)
    with warnings.catch_warnings(record=True) as w:  # the run's own warning: the same text
        warnings.simplefilter("always")
        simulate(paper_config(), duration=0.01, quiet=True)
    run_said = [str(x.message) for x in w if issubclass(x.category, native.NativeUnavailable)]
    assert run_said == [said[0][len("[rfc] NativeUnavailable: "):]], (run_said, said)
    python = short_config(tmp_path, duration=0.05).read_text().replace('qr_dd = "filtered"', 'loop = "python"\nqr_dd = "filtered"')
    (tmp_path / "python.toml").write_text(python)
    assert cli.main(["check", str(tmp_path / "python.toml")]) == 0
    assert lines(capsys.readouterr().err) == []  # it never asks for the native build
    exact = short_config(tmp_path, duration=0.05).read_text().replace('qr_dd = "filtered"', 'loop = "compiled"\nqr_dd = "exact"')
    (tmp_path / "exact.toml").write_text(exact)
    assert cli.main(["check", str(tmp_path / "exact.toml")]) == 0
    said = lines(capsys.readouterr().err)
    assert said == ["[rfc] LoopFallback: " + sim_mod.fallback_text("sim.qr_dd = 'exact'")], said


@pytest.mark.parametrize("extra, key, value", [
    ('flange = "flang"', "robot.flange", "flang"),
    ('lock_joints = ["joint9"]', "robot.lock_joints", "joint9"),
])
def test_a_frame_or_joint_the_model_lacks_names_its_config_key(tmp_path, capsys, extra, key, value):
    """Issue #17, item 7: the message names the key, the value and what the model has; exit 2."""
    text = short_config(tmp_path).read_text().replace('flange = "flange"\n', extra + "\n", 1)
    p = tmp_path / "bad.toml"
    p.write_text(text)
    assert cli.main(["check", str(p)]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert f"config key '{key}' = " in err and f"'{value}' is not one" in err and "it has: " in err
    assert "joint2" in err  # one of the SCARA's names, listed


@pytest.mark.parametrize("camera", ["psd", "pixel"])
def test_a_run_folder_says_what_each_logged_signal_is_in_its_unit(tmp_path, camera):
    """Newcomer #15 (F3): descriptions.json beside log.npz names every saved signal (V and V_terms too) with the
    camera's unit ("(V)" for the PSD, "(px)" for a pixel camera; no "image units"); LoadedRun reads it back."""
    from rfc.results import LoadedRun

    if camera == "psd":
        cfg = short_config(tmp_path)
        unit = "V"
    else:
        src = (PAPER_TOML.parent / "pixel_camera.toml").read_text()
        cfg = tmp_path / "pixel.toml"
        cfg.write_text(src.replace('urdf = "scara_tool.urdf"', f'urdf = "{ROOT / "urdf" / "scara_tool.urdf"}"'))
        unit = "px"
    out = tmp_path / "run"
    cli.main(["run", str(cfg), "--out", str(out), "--quiet", "--no-scene", "--duration", "1"])
    desc = json.loads((out / "descriptions.json").read_text())
    with np.load(out / "log.npz") as z:
        assert set(desc) == set(z.files), set(z.files) ^ set(desc)
    assert desc["x"].endswith(f"({unit})") and f"({unit}/s)" in desc["xd_meas"], (desc["x"], desc["xd_meas"])
    assert not [k for k, d in desc.items() if "image units" in d]
    assert "Lyapunov" in desc["V"] and "P_O" in desc["V_terms"]
    run = LoadedRun(out)
    assert run.descriptions == desc and run.summary["unit"] == unit
