"""scripts/residual_breakdown.py: its parts add up to the oracle's residual, and it runs as a command."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rfc.experiments import paper_config, with_changes
from rfc.monitor import energy_balance
from rfc.setup import build
from rfc.simulation import simulate

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "residual_breakdown.py"


def _module():
    spec = importlib.util.spec_from_file_location("residual_breakdown", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_parts_partition_the_residual_and_the_projected_steps_are_those_the_log_marks():
    result = simulate(build(with_changes(paper_config(), {"sim": {"duration": 2.0}})))
    b = _module().breakdown(result)
    rho = energy_balance(result)["rho"]
    assert b["rho_sum"] == pytest.approx(float(rho.sum()), abs=1e-15)
    parts = b["rho_on_projected_steps"] + b["rho_within_25ms_after"] + b["rho_rest"]
    assert parts == pytest.approx(b["rho_sum"], rel=1e-9, abs=1e-15)
    assert sum(b["rho_rest_by_window_s"].values()) == pytest.approx(b["rho_rest"], rel=1e-9, abs=1e-15)
    proj = np.any(result.log["proj_k"][:-1] != 0, axis=1) | np.any(result.log["proj_z"][:-1] != 0, axis=1)
    assert b["projected_steps"] == int(proj.sum()) > 0, "the paper's first 2 s project"
    assert len(b["most_negative_steps"]) == 5


def test_an_index_outside_the_plan_exits_2_and_says_the_range():
    out = subprocess.run([sys.executable, str(SCRIPT), "rfc/experiments/sweep_small.toml", "999"],
                         capture_output=True, text=True, cwd=SCRIPT.parents[1])
    assert out.returncode == 2
    assert "outside the plan: 0 .." in out.stderr


def test_the_command_prints_one_json_line_for_a_draw():
    out = subprocess.run([sys.executable, str(SCRIPT), "rfc/experiments/sweep_small.toml", "0", "--duration", "0.5"],
                         capture_output=True, text=True, cwd=SCRIPT.parents[1])
    assert out.returncode == 0, out.stderr
    row = json.loads(out.stdout.strip().splitlines()[-1])
    assert row["index"] == 0 and row["duration_s"] == 0.5 and row["qr_dd"] in ("filtered", "exact")
