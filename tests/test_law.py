"""Issue #6: the law off the tuned case, over full 60 s runs.

* the reversed circle, which makes the paper's (25)-(27) singular, runs through with the clock;
* the rolled camera (nominal rolled 60° from the true one) tracks only with adaptation;
* the energy-balance oracle of spec 8.3 holds for the shipped law and catches each of
  four wrong laws, applied here from the test (they are not config options);
* with the fade, tracking does not depend on out-pulling the Cartesian term (k_T = 1 and 5).
"""

from __future__ import annotations

import numpy as np
import pytest

from rfc.controller import RegionalController
from rfc.experiments import ROLLED_TOML, paper_config, simulate, with_changes
from rfc import config

NO_ADAPTATION = {"gains": {"L_d": 0.0, "L_k": 0.0, "L_z": 0.0}}
REVERSED = {"trajectory": {"omega": -0.4}}


def tracked_within_limits(s, rms=0.005):
    assert not s["diverged"] and s["error"] == "", s["error"]
    assert s["sim_seconds"] >= 60.0 and s["no_nan"]
    assert s["rms_error_last_period"] is not None and s["rms_error_last_period"] <= rms
    assert s["peak_torque_fraction"] <= 1.0 and s["peak_velocity_fraction"] <= 1.0


def test_reversed_circle_runs_through_with_the_clock():
    _, s = simulate(with_changes(paper_config(), REVERSED))
    tracked_within_limits(s)
    assert s["min_det_B"] == 1.0  # B ≡ I
    assert abs(s["energy_residual"]) <= 0.01
    assert s["max_lyapunov_increase"] <= 1e-6 * s["lyapunov_initial"]


def test_reversed_circle_makes_the_papers_law_singular_and_its_guard_stops_it():
    """Spec 8.1: det B = 1 − cᵀ S x_v crosses zero when x_v points inward at entry."""
    cfg = with_changes(paper_config(), {**REVERSED, "controller": {"reference": "paper"}, "cartesian": {"fade_s": 0.0}})
    _, s = simulate(cfg, duration=30.0)
    assert s["diverged"] and "det B" in s["error"] and "reference = 'clock'" in s["error"]
    assert s["min_det_B"] < 0.5


@pytest.fixture(scope="module")
def rolled():
    cfg = config.load(ROLLED_TOML)
    assert cfg["camera"]["nominal"]["roll_deg"] - cfg["camera"]["true"]["roll_deg"] == 60.0
    return simulate(cfg), simulate(with_changes(cfg, NO_ADAPTATION))


def test_rolled_camera_tracks_with_adaptation(rolled):
    (_, full), _ = rolled
    assert full["start_outside_view"] is True and full["start_distance_outside_fov_m"] >= 0.05
    tracked_within_limits(full)
    assert abs(full["energy_residual"]) <= 0.01
    assert full["theta_relative_change"]["theta_k"] > 0.3  # it had a rotation to learn


def test_rolled_camera_without_adaptation_is_ten_times_worse(rolled):
    (_, full), (_, none) = rolled
    rms = none["rms_error_last_period"]
    assert rms is None or rms >= 10.0 * full["rms_error_last_period"]


# ------------------------------------------------------------------ the oracle and four wrong laws

MUTATIONS = {
    "sign of (30)-(31) flipped": (-1.0, -1.0),
    "(30) dropped": (0.0, 1.0),
    "(31) dropped": (1.0, 0.0),
    "both laws doubled": (2.0, 2.0),
}


def mutate(monkeypatch, k: float, z: float) -> None:
    """Scale θ̂˙_k by k and θ̂˙_z by z after every evaluation of the control kernel."""
    core = RegionalController._core

    def wrapped(self, *args):
        status = core(self, *args)
        self._dthk *= k
        self._dthz *= z
        return status

    monkeypatch.setattr(RegionalController, "_core", wrapped)


def energy_balance_holds(s) -> bool:
    """The oracle test: |Σρ / Σ(dt D)| ≤ 0.01 over the run."""
    return s["energy_residual"] is not None and abs(s["energy_residual"]) <= 0.01


def test_the_shipped_law_passes_the_oracle():
    _, s = simulate(paper_config())
    assert energy_balance_holds(s), s["energy_residual"]


@pytest.mark.parametrize("name", list(MUTATIONS))
def test_each_wrong_law_fails_the_oracle(monkeypatch, name):
    mutate(monkeypatch, *MUTATIONS[name])
    _, s = simulate(paper_config())
    assert not energy_balance_holds(s), f"{name}: energy_residual = {s['energy_residual']}"


def test_the_mutation_hook_is_inert_at_one(monkeypatch):
    """The hook itself changes nothing when it scales by 1 (so a failure above is the mutation's)."""
    mutate(monkeypatch, 1.0, 1.0)
    _, s = simulate(paper_config(), duration=20.0)
    assert energy_balance_holds(s)


# ------------------------------------------------------------------ the fade: k_T no longer matters

@pytest.mark.parametrize("reverse", [False, True], ids=["paper circle", "reversed circle"])
def test_with_the_fade_k_T_5_tracks_too(reverse):
    cfg = with_changes(paper_config(), {"gains": {"k_T": 5.0}, **(REVERSED if reverse else {})})
    _, s = simulate(cfg)
    tracked_within_limits(s)
