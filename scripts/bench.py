#!/usr/bin/env python3
"""Speed of one closed-loop step (camera + controller + plant), and its Pinocchio floor.

Prints one JSON line:
  us_per_step_scara   median wall time of a step of the paper's experiment (µs), over
                      every step of its first 30 s (out of view, entry, tracking)
  floor_us_scara      median time of only the Pinocchio calls such a step makes (µs)
  us_per_step_arm6, floor_us_arm6: the same for the UR5 example (rfc/experiments/ur5.toml)
plus the out-of-view and in-view medians of each. Logging is not part of a step.

    .venv/bin/python scripts/bench.py [--seconds 30]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

from rfc import config
from rfc.experiments import PAPER_TOML
from rfc.setup import build
from rfc.simulation import ClosedLoop

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def time_loop(cfg_path: Path, seconds: float) -> dict:
    setup = build(config.load(cfg_path))
    loop = ClosedLoop(setup)
    for _ in range(50):  # compile and warm up
        loop.step()
    loop.reset()
    steps = int(round(seconds / loop.dt))
    times = np.empty(steps)
    seen = np.zeros(steps, dtype=bool)
    clock = time.perf_counter_ns
    for k in range(steps):
        t0 = clock()
        _, _, meas, _, tau = loop.control()
        loop.advance(tau)
        times[k] = clock() - t0
        seen[k] = meas is not None
    us = times / 1e3
    return {"median": float(np.median(us)),
            "out_of_view": float(np.median(us[~seen])) if (~seen).any() else None,
            "in_view": float(np.median(us[seen])) if seen.any() else None,
            "setup": setup}


def time_floor(setup, reps: int = 20000) -> float:
    """The Pinocchio calls one step makes: plant tip state + ABA, controller kinematics + 2 regressors."""
    pm, pd = setup.plant.model, setup.plant.model.createData()
    km, kd = setup.known.model, setup.known.model.createData()
    tip, fl = setup.plant.flange_id, setup.known.flange_id
    rng = np.random.default_rng(0)
    q = setup.q0.copy()
    v = rng.normal(size=setup.known.nv) * 0.1
    tau = rng.normal(size=setup.known.nv)
    a = rng.normal(size=setup.known.nv)
    out = np.empty(reps)
    clock = time.perf_counter_ns
    for k in range(reps):
        t0 = clock()
        pin.forwardKinematics(pm, pd, q, v)
        pin.updateFramePlacement(pm, pd, tip)
        pin.getFrameVelocity(pm, pd, tip, LWA)
        pin.aba(pm, pd, q, v, tau)
        pin.computeFrameJacobian(km, kd, q, fl, LWA)
        pin.computeJointTorqueRegressor(km, kd, q, v, a)
        pin.computeJointTorqueRegressor(km, kd, q, v, a)
        out[k] = clock() - t0
    return float(np.median(out) / 1e3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="simulated seconds timed per robot")
    args = ap.parse_args()
    here = Path(__file__).resolve().parents[1]
    scara = time_loop(PAPER_TOML, args.seconds)
    arm6 = time_loop(here / "rfc" / "experiments" / "ur5.toml", args.seconds)
    print(json.dumps({
        "us_per_step_scara": round(scara["median"], 2),
        "floor_us_scara": round(time_floor(scara["setup"]), 2),
        "us_per_step_arm6": round(arm6["median"], 2),
        "floor_us_arm6": round(time_floor(arm6["setup"]), 2),
        "us_per_step_scara_out_of_view": round(scara["out_of_view"], 2) if scara["out_of_view"] else None,
        "us_per_step_scara_in_view": round(scara["in_view"], 2) if scara["in_view"] else None,
        "us_per_step_arm6_in_view": round(arm6["in_view"], 2) if arm6["in_view"] else None,
        "seconds_timed": args.seconds,
        "python": platform.python_version(),
        "pinocchio": pin.__version__,
    }))


if __name__ == "__main__":
    main()
