#!/usr/bin/env python3
"""Does kinematic adaptation help tracking? The paper's run with larger nominal errors.

Nominal tool 0.05 m (true 0.102 m at 11.3°), nominal camera 1.6 m above the plane
with a 40 % focal-scale error and its axis 10 cm off (true: 1.1 m, tilted 6.6°), for
kinematic adaptation rates γ_k ∈ {0, 3, 10, 30} (scaled form, 1/s; γ_z and γ_d as
shipped, and all three 0 in the first column). Prints a Markdown table.

    .venv/bin/python scripts/uncertainty_study.py
"""

from __future__ import annotations

from rfc.experiments import paper_config, simulate, with_changes

HARD = {"tool": {"nominal_offset": [0.05, 0.0, 0.0]},
        "camera": {"nominal": {"focal_scale": 1.4, "height": 1.6, "target": [0.36, 0.34]}}}
KEYS = [("entered view (s)", "entered_view_s"), ("RMS error, last period (V)", "rms_error_last_period"),
        ("final \\|x − x_d\\| (V)", "final_error"), ("final depth estimate (m)", "final_depth_estimate_m"),
        ("true depth (m)", "final_true_depth_m"), ("peak torque / limit", "peak_torque_fraction"),
        ("max V increase / V(0)", "max_lyapunov_increase_relative"), ("energy residual", "energy_residual")]


def main() -> None:
    cols = {}
    for L in (0.0, 3.0, 10.0, 30.0):
        gains = {"L_k": L} if L else {"L_d": 0.0, "L_k": 0.0, "L_z": 0.0}
        _, summary = simulate(with_changes(paper_config(), {**HARD, "gains": gains}))
        cols[f"γ_k = {L:g}" if L else "no adaptation"] = summary
    print("| | " + " | ".join(cols) + " |")
    print("|---|" + "---|" * len(cols))
    for label, key in KEYS:
        vals = [cols[c][key] for c in cols]
        print(f"| {label} | " + " | ".join("–" if v is None else f"{v:.3g}" for v in vals) + " |")


if __name__ == "__main__":
    main()
