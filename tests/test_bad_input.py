"""Issue #9's table, replayed: each bad input or interruption gets a named error or a
refusal before simulating, and nothing is lost or left half-written."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import rfc.experiments as experiments
from rfc import cli
from rfc.errors import ConfigError, Interrupted
from rfc.experiments import PAPER_TOML, paper_config, with_changes
from rfc.results import RunFolder, partial_siblings

ROOT = Path(__file__).resolve().parents[1]


def short_config(tmp_path: Path, duration: float = 0.5, urdf: str | None = None, extra: str = "") -> Path:
    text = PAPER_TOML.read_text().replace("duration = 60.0", f"duration = {duration}")
    if urdf is not None:
        text = text.replace('urdf = "scara_tool.urdf"', f'urdf = "{urdf}"')
    p = tmp_path / "short.toml"
    p.write_text(text + extra)
    return p


@pytest.fixture
def no_simulation(monkeypatch):
    """Fails the test if anything is simulated: a refusal must come before."""

    def boom(*a, **k):
        raise AssertionError("simulated although the input was refused")

    monkeypatch.setattr(experiments, "simulate", boom)


# --- row 1: a URDF path that does not exist never falls back to the bundled file ----------
def test_a_missing_urdf_path_is_refused_even_if_its_name_is_bundled(tmp_path, capsys):
    cfg = short_config(tmp_path, urdf="/home/me/robots/scara_tool.urdf")
    out = tmp_path / "r"
    assert cli.main(["run", str(cfg), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "robot.urdf" in err and "/home/me/robots/scara_tool.urdf" in err and "never replaced" in err
    assert list(tmp_path.iterdir()) == [cfg], "nothing written, no config saved with the missing path"


def test_a_bare_urdf_name_still_finds_the_bundled_file(tmp_path):
    from rfc.setup import resolve_urdf

    assert resolve_urdf("scara_tool.urdf", str(tmp_path / "x.toml")).name == "scara_tool.urdf"
    with pytest.raises(ConfigError, match="never replaced"):
        resolve_urdf("robots/scara_tool.urdf", str(tmp_path / "x.toml"))


def test_a_missing_urdf_lists_each_folder_once(tmp_path):
    from rfc.setup import resolve_urdf

    with pytest.raises(ConfigError) as info:
        resolve_urdf("nope.urdf", str(Path.cwd() / "cfg.toml"))  # config folder == cwd: listed once
    places = re.findall(r"'([^']*nope\.urdf)'", str(info.value))
    parents = [str(Path(p).parent) for p in places]
    assert places and len(parents) == len(set(parents)), places


# --- row 2: --out that cannot be written is refused before simulating ----------------------
@pytest.mark.parametrize("where", ["file", "under_file", "proc", "sys"])
def test_an_unwritable_out_is_refused_before_simulating(tmp_path, capsys, no_simulation, where):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    out = {"file": blocker, "under_file": blocker / "run", "proc": Path("/proc/rfc-run"),
           "sys": Path("/sys/rfc-run")}[where]
    if where in ("proc", "sys") and not Path("/" + where).is_dir():
        pytest.skip(f"no /{where} here")
    cfg = short_config(tmp_path)
    assert cli.main(["run", str(cfg), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rfc: error: cannot write") and str(out) in err and "Traceback" not in err
    assert (out == blocker or not out.exists()) and blocker.read_text() == "x"


def test_an_os_error_while_saving_is_named_and_leaves_nothing(tmp_path, capsys, monkeypatch):
    import rfc.plots

    def disk_full(result, folder, *a, **k):
        raise OSError(28, "No space left on device", str(Path(folder) / "paths.png"))

    monkeypatch.setattr(rfc.plots, "save_figures", disk_full)
    out = tmp_path / "r"
    assert cli.main(["run", str(short_config(tmp_path)), "--out", str(out), "--quiet", "--no-scene"]) == 2
    err = capsys.readouterr().err
    assert "No space left on device" in err and "paths.png" in err and "nothing was written" in err
    assert not out.exists() and not partial_siblings(out)


# --- row 3: Ctrl-C (or SIGTERM) while rfc run saves --------------------------------------
@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
def test_an_interrupt_while_saving_leaves_no_folder(tmp_path, capsys, monkeypatch, sig, code):
    import rfc.plots

    real = rfc.plots.save_figures

    def interrupted(result, folder, *a, **k):
        real(result, folder, *a, **k)  # figures written, GIF and marker not yet: the moment
        raise Interrupted(sig)

    monkeypatch.setattr(rfc.plots, "save_figures", interrupted)
    out = tmp_path / "r"
    assert cli.main(["run", str(short_config(tmp_path)), "--out", str(out), "--quiet", "--no-scene"]) == code
    err = capsys.readouterr().err
    assert "removed the partial run folder" in err and ".r.tmp-" in err and f"nothing was written under '{out}'" in err
    assert not out.exists() and not partial_siblings(out)
    assert cli.main(["view", str(out), "--no-browser"]) == 2  # and there is nothing to open


def test_an_interrupt_python_wrapped_in_a_class_body_is_still_an_interrupt(tmp_path, capsys, monkeypatch):
    """CI 2026-12-19: SIGINT landed while matplotlib imported its axes during the save; Python wrapped
    the handler's Interrupted in RuntimeError('Error calling __set_name__ ...'), exit 1 with a traceback."""
    import rfc.plots

    real = rfc.plots.save_figures

    class Hook:
        def __set_name__(self, owner, name):
            raise Interrupted(signal.SIGINT)  # what the signal handler raises at that moment

    def wrapped(result, folder, *a, **k):
        real(result, folder, *a, **k)
        type("Axes", (), {"get_xticklabels": Hook()})  # Python raises RuntimeError from the Interrupted

    with pytest.raises(RuntimeError, match="__set_name__") as info:  # the premise: Python wraps it
        type("Axes", (), {"h": Hook()})
    assert isinstance(info.value.__cause__, Interrupted)
    monkeypatch.setattr(rfc.plots, "save_figures", wrapped)
    out = tmp_path / "r"
    assert cli.main(["run", str(short_config(tmp_path)), "--out", str(out), "--quiet", "--no-scene"]) == 130
    err = capsys.readouterr().err
    assert "Traceback" not in err and "interrupted by Ctrl-C" in err
    assert "removed the partial run folder" in err and f"nothing was written under '{out}'" in err
    assert not out.exists() and not partial_siblings(out)


# --- row 4: Ctrl-C during rfc paper ---------------------------------------------------------
def test_ctrl_c_during_paper_leaves_no_folder_and_does_not_block_the_name(tmp_path, capsys, monkeypatch):
    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(experiments, "simulate", interrupted)
    out = tmp_path / "paper"
    # a single run simulates before its temporary folder exists; --compare writes variants as it goes
    for extra, said in (([], "nothing was written"), (["--compare"], "removed the partial run folder")):
        assert cli.main(["paper", "--out", str(out), "--quiet", "--duration", "1", *extra]) == 130
        assert said in capsys.readouterr().err
        assert list(tmp_path.iterdir()) == []
        RunFolder(out)  # the name is free


# --- row 5: a duration shorter than one step ---------------------------------------------
def test_a_duration_shorter_than_dt_is_refused(tmp_path, capsys, no_simulation):
    out = tmp_path / "r"
    for d in ("0.0001", "inf", "nan", "-1", "1e300"):
        assert cli.main(["run", str(short_config(tmp_path)), "--out", str(out), "--duration", d, "--quiet"]) == 2
        err = capsys.readouterr().err
        assert "--duration" in err and "not allowed" in err, (d, err)
    assert cli.main(["paper", "--out", str(out), "--duration", "0.0001", "--quiet"]) == 2
    assert "shorter than one control step" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(ConfigError, match="sim.duration"):
        with_changes(paper_config(), {"sim": {"duration": 0.0001}})


# --- rows 6 and 7: gain messages quote what the user wrote ----------------------------------
@pytest.mark.parametrize("key,value,expect", [
    ("K_s", -20, "> 0"), ("L_d", -1e-3, ">= 0"), ("L_k", -1.0, ">= 0"), ("L_z", [-1.0, 2.0], "every entry > 0"),
    ("K_s", float("nan"), "finite"), ("L_d", float("inf"), "finite"), ("K_s", [], "empty list"),
    ("K_s", [[1.0, 2.0], [3.0]], "square"), ("K_s", [[1.0, 2.0], [2.0, 1.0]], "positive definite"),
])
def test_gain_errors_quote_the_value_written(key, value, expect):
    with pytest.raises(ConfigError) as info:
        with_changes(paper_config(), {"gains": {key: value}})
    msg = str(info.value)
    assert info.value.key == f"gains.{key}" and expect in msg
    assert repr(value) in msg and len(msg) < 300, msg  # no 6×6 or 36×36 matrix the user never wrote


def test_a_gain_of_the_wrong_size_quotes_the_value_written():
    from rfc.setup import build

    with pytest.raises(ConfigError) as info:
        build(with_changes(paper_config(), {"gains": {"L_d": [1e-3, 1e-3, 1e-3]}}))
    assert "[0.001, 0.001, 0.001]" in str(info.value) and len(str(info.value)) < 300


# --- row 9: rfc view's argument is described; rfc --version ---------------------------------
def test_view_help_and_version(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["view", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert re.search(r"run_dir\s+a complete run folder", out), out
    with pytest.raises(SystemExit):
        cli.main(["--version"])
    from rfc import __version__

    assert capsys.readouterr().out.strip() == f"rfc {__version__}"


# --- row 10: the summary a person reads ------------------------------------------------------
def test_the_terminal_summary_is_in_words(tmp_path, capsys):
    out = tmp_path / "r"
    assert cli.main(["run", str(short_config(tmp_path, duration=1.0)), "--out", str(out), "--no-scene"]) == 3
    text = capsys.readouterr().out
    assert "outcome: too short: the run ended at 1 s, before one whole period" in text and "RMS image error so far" in text
    assert "start: the tool tip outside the camera's view (0.106 m outside its footprint)" in text
    assert re.search(r"peak torque \d+ % of the URDF's effort limit", text)
    assert "P2 (the reference region is reached only with the flange inside its box): true" in text
    assert "{" not in text and "'P0'" not in text, "no raw dictionary"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["precondition_false_s"] == {"P2": 0.0, "P3": 0.0, "P4": 0.0}


def test_the_summary_spells_out_a_false_precondition_and_the_outcome():
    s = {"outcome": "tracked", "outcome_reason": "the tip followed the circle to 0.002 V",
         "preconditions": {"P0": True, "P1": True, "P2": False, "P3": True, "P4": True, "P5": True},
         "precondition_false_s": {"P2": 0.17, "P3": 0.0, "P4": 0.0},
         "precondition_first_false_at_s": {"P2": 18.66, "P3": None, "P4": None},
         "sim_seconds": 60.0, "rms_error_last_period": 0.0018}
    text = cli.summary_text(s)
    assert text.splitlines()[0] == "outcome: tracked: the tip followed the circle to 0.002 V"
    assert ("P2 (the reference region is reached only with the flange inside its box): false for 0.17 s "
            "(first at t = 18.66 s)") in text
    assert "over the last period 0.0018 V" in text
    diverged = cli.summary_text({"diverged": True, "error": "diverged at t = 1.2 s: NaN"})
    assert diverged.splitlines()[0] == "outcome: stopped early: diverged at t = 1.2 s: NaN"


def test_the_console_script_exits_143_on_sigterm_without_a_traceback(tmp_path):
    """SIGTERM to the real process, during the simulation of a long run."""
    import time

    out = tmp_path / "r"
    proc = subprocess.Popen([sys.executable, "-m", "rfc.cli", "run", str(PAPER_TOML), "--out", str(out),
                             "--duration", "600", "--quiet"], stderr=subprocess.PIPE, text=True)
    status = Path(f"/proc/{proc.pid}/status")
    for _ in range(6000):  # until main() catches SIGTERM (Linux); then it is simulating
        if not status.exists() or proc.poll() is not None:
            break
        line = next(x for x in status.read_text().splitlines() if x.startswith("SigCgt:"))
        if int(line.split()[1], 16) >> (signal.SIGTERM - 1) & 1:
            break
        time.sleep(0.01)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "interrupted by SIGTERM" in err and "Traceback" not in err and f"nothing was written under '{out}'" in err
    assert not out.exists() and not partial_siblings(out)


def test_a_crash_in_compiled_code_prints_where_it_happened():
    """rfc's console turns on faulthandler: a segmentation fault prints the Python stack on
    stderr instead of dying silently (what `rfc.cli.main` calls first)."""
    code = "from rfc import cli; cli._enable_crash_report(); import ctypes; ctypes.string_at(0)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == -signal.SIGSEGV
    assert "Segmentation fault" in proc.stderr and "File \"<string>\", line 1" in proc.stderr
