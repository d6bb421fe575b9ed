#!/usr/bin/env python
"""Where a run's energy residual accrues: on the steps the projection corrected θ̂, in the
25 ms after them, and elsewhere, by time window.

    .venv/bin/python scripts/residual_breakdown.py rfc/experiments/robustness.toml 152
    .venv/bin/python scripts/residual_breakdown.py rfc/experiments/robustness.toml 152 --qr-dd exact

Runs draw INDEX of the sweep file (its resolved config, as the sweep runs it) for
``--duration`` simulated seconds, computes the oracle of spec 8.3 (``rfc.monitor.energy_balance``:
ρ_k = ΔV + dt D − the projection's, the dead zone's, the Euler steps' and the seek's terms) and
prints one JSON object: the residual Σρ / Σ dt D, Σρ over the projected steps, over the 25 ms
after them and over the rest, the rest per time window, and the five most negative steps.
A run that diverges prints the error and exits 1 (the breakdown of its log up to there
is still printed).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys

import numpy as np


def breakdown(result, after_s: float = 0.025) -> dict:
    from rfc.monitor import energy_balance

    eb = energy_balance(result)
    rho = eb["rho"]
    log = result.log
    t = log["t"][:-1]
    dt = float(result.setup.cfg["sim"]["dt"])
    proj = np.any(log["proj_k"][:-1] != 0, axis=1) | np.any(log["proj_z"][:-1] != 0, axis=1)
    near = proj.copy()
    for lag in range(1, int(round(after_s / dt)) + 1):
        near[lag:] |= proj[:-lag]
    rest = ~near
    end = float(t[-1]) + dt if len(t) else 0.0
    edges = [e for e in (0.0, 0.1, 0.3, 1.0, 3.0) if e < end] + [end]
    worst = np.argsort(rho)[:5]
    return {
        "energy_residual": eb["energy_residual"],
        "rho_sum": float(rho.sum()),
        "dissipated": eb["dissipated"],
        "projected_steps": int(proj.sum()),
        "first_projected_t": float(t[proj][0]) if proj.any() else None,
        "rho_on_projected_steps": float(rho[proj].sum()),
        f"rho_within_{after_s * 1e3:g}ms_after": float(rho[near & ~proj].sum()),
        "rho_rest": float(rho[rest].sum()),
        "rho_rest_by_window_s": {f"{a:g}-{b:g}": float(rho[rest & (t >= a) & (t < b)].sum())
                                 for a, b in zip(edges[:-1], edges[1:])},
        "most_negative_steps": [{"t": float(t[j]), "rho": float(rho[j]), "projected": bool(proj[j])} for j in worst],
    }


def main() -> int:
    from rfc.errors import DivergenceError
    from rfc.setup import build
    from rfc.simulation import simulate
    from rfc.sweep import load_spec, plan

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep", help="a sweep file (e.g. rfc/experiments/robustness.toml)")
    ap.add_argument("index", type=int, help="the draw's index in the sweep's plan")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds (default 10)")
    ap.add_argument("--qr-dd", choices=("filtered", "exact"), default=None, help="override sim.qr_dd")
    args = ap.parse_args()
    runs = plan(load_spec(args.sweep))
    if not 0 <= args.index < len(runs):
        print(f"index {args.index} is outside the plan: 0 .. {len(runs) - 1}", file=sys.stderr)
        return 2
    cfg = copy.deepcopy(runs[args.index].config)
    if args.qr_dd:
        cfg["sim"]["qr_dd"] = args.qr_dd
    code = 0
    try:
        result = simulate(build(cfg), duration=args.duration)
    except DivergenceError as exc:
        print(f"the run stopped: {exc}", file=sys.stderr)
        result, code = exc.result, 1
    print(json.dumps({"sweep": args.sweep, "index": args.index, "qr_dd": cfg["sim"]["qr_dd"],
                      "duration_s": args.duration, **breakdown(result)}))
    return code


if __name__ == "__main__":
    sys.exit(main())
