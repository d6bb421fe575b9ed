#!/usr/bin/env python3
"""The bounded Cartesian potential against the paper's (spec 8.4 b, issue #6 item 6).

Starts the paper's experiment with the flange 5, 15, 30 and 45 cm outside its box
(along −y, away from the camera's view; inverse kinematics on the known arm with the
paper start's elbow), once with the bounded potential and one α_r for all four, once
with the paper's potential (20) and its own tuned α_r. Prints a Markdown table:
entry time, RMS image error over the last period, peak torque and joint speed as
fractions of the URDF limits, and the peak flange speed of the approach.

    .venv/bin/python scripts/potential_study.py [--duration 60] [--alpha-paper 1e-6]
"""

from __future__ import annotations

import argparse

import numpy as np

from rfc.experiments import paper_config, simulate, with_changes
from rfc.setup import build

DISTANCES_M = (0.05, 0.15, 0.30, 0.45)


def start_for(known, target_xy: np.ndarray, q0: np.ndarray) -> np.ndarray:
    """Joint angles that put the flange at ``target_xy`` (damped least squares from q0)."""
    q = q0.copy()
    for _ in range(200):
        r, _, Jr, _ = known.kinematics(q)
        e = target_xy - r[:2]
        if np.linalg.norm(e) < 1e-10:
            break
        J = Jr[:2]
        q = q + J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(2), e)
    q = np.clip(q, known.lower, known.upper)
    if np.linalg.norm(known.kinematics(q)[0][:2] - target_xy) > 1e-6:
        raise RuntimeError(f"flange position {target_xy} not reachable")
    return q


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--alpha-paper", type=float, default=1e-6, help="alpha_r for the paper's potential")
    args = ap.parse_args()
    base = paper_config()
    s0 = build(base)
    box = s0.box
    rows = []
    for d in DISTANCES_M:
        target = box.centre[:2] - np.array([0.0, box.half[1] + d])
        q = start_for(s0.known, target, s0.q0)
        for kind, alpha in (("bounded", base["gains"]["alpha_r"]), ("paper", args.alpha_paper)):
            cfg = with_changes(base, {"start": {"q": q.tolist()}, "cartesian": {"potential": kind},
                                      "gains": {"alpha_r": alpha}})
            res, s = simulate(cfg, duration=args.duration)
            r = res.log["r"]
            speed = np.linalg.norm(np.diff(r[:, :2], axis=0), axis=1) / np.diff(res.log["t"])
            rows.append((d, kind, alpha, s, float(speed.max()) if speed.size else 0.0))
            print(f"[potential_study] d = {d:.2f} m, {kind}: entered {s['entered_view_s']}, "
                  f"RMS {s['rms_error_last_period']}", flush=True)

    def f(v, fmt="{:.3g}"):
        return "never" if v is None else fmt.format(v)

    print()
    print("| start outside the box (m) | potential | alpha_r | starts out of view | enters view (s) | "
          "RMS last period (V) | peak torque / limit | peak joint speed / limit | peak flange speed (m/s) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for d, kind, alpha, s, vmax in rows:
        print(f"| {d:.2f} | {kind} | {alpha:g} | {'yes' if s['start_outside_view'] else 'no'} | "
              f"{f(s['entered_view_s'])} | {f(s['rms_error_last_period'])} | {s['peak_torque_fraction']:.3g} | "
              f"{s['peak_velocity_fraction']:.3g} | {vmax:.3g} |" + (f" stopped: {s['error']}" if s["error"] else ""))


if __name__ == "__main__":
    main()
