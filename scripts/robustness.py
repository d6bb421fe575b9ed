#!/usr/bin/env python
"""The robustness set (issue #7, item 6): the 200-draw sweep with and without adaptation, and its figures.

    python scripts/robustness.py --out runs/robustness [--draws N] [--jobs 2] [--docs]

Runs ``rfc sweep rfc/experiments/robustness.toml`` into OUT/adaptive and the same draws
with L_d = L_k = L_z = 0 into OUT/no_adaptation (both resumable: rerun to finish), then
prints the acceptance figures: the share of draws tracked, the infeasible ones listed
apart with their reasons, the median over draws tracked in both of RMS(adaptive) /
RMS(no adaptation), and every draw that did not track with its outcome and reason.
``--docs`` also writes docs/img/robustness_map.png, robustness_rates.png, robustness_sides.png and
robustness_map_L0.png. Draws whose start cannot be realised (out of reach, or the true tip inside the
true view) are skipped by the sweep and counted apart (issue #16); the shares are of the realised draws.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rfc.experiments import shipped  # noqa: E402
from rfc.sweep import loads_spec, read_table, run_sweep  # noqa: E402

NO_ADAPTATION = '\n"gains.L_d" = 0.0\n"gains.L_k" = 0.0\n"gains.L_z" = 0.0\n'
AXES = {"tool.true_length": "tool length (m)", "tool.true_angle_deg": "grasp angle (deg)",
        "camera.true.tilt_deg": "camera tilt (deg)", "camera.true.roll_deg": "camera roll (deg)",
        "camera.true.height": "camera height (m)", "camera.true.focal_scale": "focal scale",
        "start.outside_m": "start outside the view (m)", "start.side_deg": "start side (deg)",
        "start.elbow": "start elbow", "trajectory.omega": "omega (rad/s)"}


def spec_text(draws: int | None, no_adaptation: bool) -> str:
    text = shipped("robustness").read_text()
    if draws is not None:
        text = text.replace("draws = 200", f"draws = {draws}")
    if no_adaptation:  # [overrides] is the file's last table
        text += NO_ADAPTATION
    return text


def run(out: Path, draws: int | None, jobs: int | None, quiet: bool) -> tuple:
    tables = []
    for name, off in (("adaptive", False), ("no_adaptation", True)):
        spec = loads_spec(spec_text(draws, off), folder=shipped("robustness").parent, name=f"robustness_{name}")
        run_sweep(spec, out / name, processes=jobs, keep_logs="none", progress=not quiet)
        tables.append(read_table(out / name))
    return tables


def report(adaptive, plain) -> dict:
    n = len(adaptive)
    out = adaptive["outcome"].value_counts().to_dict()
    infeasible = adaptive[adaptive["outcome"] == "infeasible"]
    skipped = adaptive[adaptive["outcome"] == "skipped"]  # the start cannot be realised (rfc.sweep.start_skip_reason)
    realised = adaptive[adaptive["outcome"] != "skipped"]
    feasible = realised[realised["outcome"] != "infeasible"]
    tracked = int((adaptive["outcome"] == "tracked").sum())
    both = adaptive.merge(plain, on="index", suffixes=("", "_L0"))
    both = both[(both["outcome"] == "tracked") & (both["outcome_L0"] == "tracked")]
    ratio = (both["rms_error_last_period"] / both["rms_error_last_period_L0"]).to_numpy(float)
    fails = adaptive[~adaptive["outcome"].isin(["tracked", "infeasible", "skipped"])]
    reach = skipped["outcome_reason"].astype(str).str.startswith("start out of reach")
    res = {"draws": n, "outcomes": out, "tracked": tracked, "tracked_share": tracked / n,
           "skipped": len(skipped), "skipped_out_of_reach": int(reach.sum()),
           "skipped_inside_true_view": int((~reach).sum()), "realised": len(realised),
           "tracked_share_of_realised": tracked / max(1, len(realised)),
           "diverged": int((adaptive["outcome"] == "diverged").sum()),
           "tracked_share_of_feasible": tracked / max(1, len(feasible)),
           "infeasible": len(infeasible), "infeasible_share": len(infeasible) / n,
           "tracked_without_adaptation": int((plain["outcome"] == "tracked").sum()),
           "tracked_in_both": int(len(both)),
           "median_rms_ratio_adaptive_over_L0": float(np.median(ratio)) if ratio.size else None,
           "median_rms_adaptive_V": float(both["rms_error_last_period"].median()) if len(both) else None,
           "median_rms_L0_V": float(both["rms_error_last_period_L0"].median()) if len(both) else None,
           "failures": [{"index": int(r["index"]), "outcome": r["outcome"], "reason": r.get("outcome_reason"),
                         **{k: r.get(k) for k in AXES}} for _, r in fails.iterrows()],
           "infeasible_list": [{"index": int(r["index"]), "reason": r.get("error")} for _, r in infeasible.iterrows()]}
    return res


def figures(out: Path) -> None:
    img = ROOT / "docs" / "img"
    figs = out / "adaptive" / "figures"
    plain = out / "no_adaptation" / "figures"
    for src, dst in ((figs / "success_map.png", "robustness_map.png"),
                     (figs / "success_by_axis.png", "robustness_rates.png"),
                     (figs / "success_by_side.png", "robustness_sides.png"),
                     (plain / "success_map.png", "robustness_map_L0.png")):
        if not src.exists():
            raise SystemExit(f"robustness.py: the sweep drew no {src}; nothing more copied into docs/img")
        shutil.copyfile(src, img / dst)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="runs/robustness", help="folder of the two sweeps (resumed if present)")
    ap.add_argument("--draws", type=int, help="fewer draws than the file's 200 (a quick look)")
    ap.add_argument("--jobs", type=int, help="processes (default: all cores)")
    ap.add_argument("--docs", action="store_true", help="copy the figures into docs/img/")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    out = Path(a.out)
    adaptive, plain = run(out, a.draws, a.jobs, a.quiet)
    res = report(adaptive, plain)
    (out / "report.json").write_text(json.dumps(res, indent=2, default=str) + "\n")
    print(f"draws {res['draws']}: skipped {res['skipped']} (start out of reach {res['skipped_out_of_reach']}, "
          f"inside the true view {res['skipped_inside_true_view']}); of the {res['realised']} realised: tracked "
          f"{res['tracked']} ({res['tracked_share_of_realised']:.1%}; {res['tracked_share_of_feasible']:.1%} of the "
          f"feasible), infeasible {res['infeasible']}, diverged {res['diverged']}; outcomes {res['outcomes']}")
    print(f"without adaptation: tracked {res['tracked_without_adaptation']}; tracked in both: {res['tracked_in_both']}; "
          f"median RMS ratio adaptive / L = 0: {res['median_rms_ratio_adaptive_over_L0']}"
          f" ({res['median_rms_adaptive_V']} V vs {res['median_rms_L0_V']} V)")
    for f in res["failures"]:
        print(f"  draw {f['index']}: {f['outcome']}: {f['reason']}")
    for f in res["infeasible_list"]:
        print(f"  draw {f['index']} infeasible: {f['reason']}")
    if a.docs:
        figures(out)
    print(f"report: {out / 'report.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
