#!/usr/bin/env python3
"""The paper's run on the Pinocchio plant and on the MuJoCo plant: one JSON line (docs/plants.md).

    .venv/bin/python scripts/compare_plants.py [--duration 60] [--damping B] [--friction F] [--armature A]

Prints, for each plant, the outcome, the entry time (s), the RMS and max image error over the
last period (V) and the run's wall time (s), then the relative RMS difference and the entry-time
difference (issue #15's acceptance: <= 2 % and <= 0.01 s). The [plant] options apply to the
MuJoCo run only (unmodelled: the controller is not told). Needs the [mujoco] extra.
"""

from __future__ import annotations

import argparse
import json
import os
import time

from rfc.experiments import paper_config, with_changes
from rfc.results import summarize
from rfc.setup import build
from rfc.simulation import simulate

KEYS = ("outcome", "entered_view_s", "rms_error_last_period", "max_error_last_period")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds (60: the paper's run)")
    for key, unit in (("damping", "N m s/rad"), ("friction", "N m"), ("armature", "kg m^2")):
        ap.add_argument(f"--{key}", type=float, default=0.0, help=f"plant.{key} of the MuJoCo run ({unit})")
    args = ap.parse_args()
    out: dict = {"load_start": round(os.getloadavg()[0], 2)}
    for kind in ("pinocchio", "mujoco"):
        changes: dict = {"sim": {"plant": kind}}
        if kind == "mujoco":
            changes["plant"] = {"damping": args.damping, "friction": args.friction, "armature": args.armature}
        setup = build(with_changes(paper_config(), changes))
        t0 = time.perf_counter()
        result = simulate(setup, duration=args.duration)
        wall = time.perf_counter() - t0
        s = summarize(result)
        out[kind] = {**{k: s.get(k) for k in KEYS}, "wall_s": round(wall, 2)}
    a, b = out["pinocchio"], out["mujoco"]
    if a["rms_error_last_period"] and b["rms_error_last_period"]:
        out["rms_rel_diff"] = abs(b["rms_error_last_period"] / a["rms_error_last_period"] - 1.0)
    if a["entered_view_s"] is not None and b["entered_view_s"] is not None:
        out["entry_diff_s"] = round(abs(b["entered_view_s"] - a["entered_view_s"]), 6)
    out["load_end"] = round(os.getloadavg()[0], 2)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
