#!/usr/bin/env python3
"""The numbers of docs/theory.md and docs/experiments/paper.md for the law of issue #6.

Prints three Markdown tables, each from 60 s runs of the shipped paper config:

* ``--kT``: the paper circle and the reversed circle (ω = −0.4) for k_T = 1 and 5, with
  the clock and the fade (default) and with the paper's law (25)–(27) without a fade;
* ``--oracle``: the energy residual Σρ/Σ(dt D) of the shipped law and of four wrong laws
  (sign of (30)–(31) flipped, (30) dropped, (31) dropped, both doubled), applied by
  scaling θ̂˙_k, θ̂˙_z after the kernel, as tests/test_law.py does;
* ``--adaptation``: θ̂ movement and tracking for the paper and rolled-camera configs with
  and without adaptation.

    .venv/bin/python scripts/law_study.py [--kT] [--oracle] [--adaptation]   (all three by default)
"""

from __future__ import annotations

import argparse

from rfc import config
from rfc.controller import RegionalController
from rfc.experiments import ROLLED_TOML, paper_config, simulate, with_changes

MUTATIONS = {"shipped law": (1.0, 1.0), "sign of (30)-(31) flipped": (-1.0, -1.0), "(30) dropped": (0.0, 1.0),
             "(31) dropped": (1.0, 0.0), "both laws doubled": (2.0, 2.0)}


def f(v, fmt="{:.3g}"):
    return "–" if v is None else fmt.format(v)


def kT_table() -> None:
    print("| circle | law | k_T | entered (s) | RMS last period (V) | peak torque / limit | "
          "peak speed / limit | energy residual | stopped |")
    print("|---|---|---|---|---|---|---|---|---|")
    for omega in (0.4, -0.4):
        for law in ("clock", "paper"):
            for kT in (1.0, 5.0):
                ch = {"trajectory": {"omega": omega}, "gains": {"k_T": kT}}
                if law == "paper":
                    ch.update(controller={"reference": "paper"}, cartesian={"fade_s": 0.0})
                _, s = simulate(with_changes(paper_config(), ch))
                print(f"| ω = {omega:+.1f} | {law} | {kT:g} | {f(s['entered_view_s'])} | "
                      f"{f(s['rms_error_last_period'])} | {s['peak_torque_fraction']:.3g} | "
                      f"{s['peak_velocity_fraction']:.3g} | {f(s['energy_residual'], '{:+.2%}')} | "
                      f"{s['error'][:90] or 'no'} |", flush=True)


def oracle_table() -> None:
    core = RegionalController._core
    print("| law | energy residual Σρ/Σ(dt D) | max V increase / V(0) | RMS last period (V) |")
    print("|---|---|---|---|")
    try:
        for name, (k, z) in MUTATIONS.items():
            def wrapped(self, *args, _k=k, _z=z):
                status = core(self, *args)
                self._dthk *= _k
                self._dthz *= _z
                return status

            RegionalController._core = wrapped
            _, s = simulate(paper_config())
            print(f"| {name} | {f(s['energy_residual'], '{:+.2%}')} | {f(s['max_lyapunov_increase_relative'])} | "
                  f"{f(s['rms_error_last_period'])} |", flush=True)
    finally:
        RegionalController._core = core


def adaptation_table() -> None:
    print("| experiment | adaptation | RMS last period (V) | θ̂_d moved | θ̂_k moved | θ̂_z moved | "
          "final Ẑ (m) | true Z (m) | projected steps |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, cfg in (("paper", paper_config()), ("rolled_camera", config.load(ROLLED_TOML))):
        for label, ch in (("on (default)", {}), ("off (L = 0)", {"gains": {"L_d": 0.0, "L_k": 0.0, "L_z": 0.0}})):
            _, s = simulate(with_changes(cfg, ch))
            m = s["theta_relative_change"]
            print(f"| {name} | {label} | {f(s['rms_error_last_period'])} | {m['theta_d']:.2%} | "
                  f"{m['theta_k']:.2%} | {m['theta_z']:.2%} | {f(s['final_depth_estimate_m'])} | "
                  f"{f(s['final_true_depth_m'])} | {s['projected_steps']} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kT", action="store_true")
    ap.add_argument("--oracle", action="store_true")
    ap.add_argument("--adaptation", action="store_true")
    a = ap.parse_args()
    every = not (a.kT or a.oracle or a.adaptation)
    if a.kT or every:
        kT_table()
        print()
    if a.oracle or every:
        oracle_table()
        print()
    if a.adaptation or every:
        adaptation_table()


if __name__ == "__main__":
    main()
