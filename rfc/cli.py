"""The ``rfc`` command.

    rfc run CONFIG.toml [--out DIR] [--duration S] [--overwrite] [--quiet]
    rfc paper [--out DIR] [--compare] [--duration S] [--overwrite] [--quiet]
    rfc view RUN_DIR [--no-browser]

Exit codes: 0 done; 1 the run diverged (what it logged is written, the summary
says why); 2 bad input (the message names what is wrong).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .errors import RfcError

KEY_FIGURES = ("start_outside_view", "entered_view_s", "rms_error_first_period_V", "rms_error_last_period_V",
               "lyapunov_initial", "max_lyapunov_increase", "final_depth_estimate_m", "final_true_depth_m",
               "peak_torque_fraction", "peak_velocity_fraction", "preconditions", "sim_seconds", "wall_seconds")


class Progress:
    """Prints the simulated time every few seconds of wall time (to stderr)."""

    def __init__(self, label: str, quiet: bool):
        self.label, self.quiet = label, quiet
        self.t0 = self.last = time.perf_counter()

    def __call__(self, t: float, total: float) -> None:
        now = time.perf_counter()
        if self.quiet or now - self.last < 2.0:
            return
        self.last = now
        print(f"[rfc] {self.label}: t = {t:5.1f} / {total:.1f} s simulated ({now - self.t0:.0f} s)",
              file=sys.stderr, flush=True)


def _print_summary(summary: dict, quiet: bool) -> None:
    if quiet:
        return
    for k in KEY_FIGURES:
        print(f"  {k}: {json.dumps(summary.get(k))}")
    if summary.get("error"):
        print(f"  stopped: {summary['error']}")


def _outputs(folder: Path) -> str:
    names = sorted(p.name for p in folder.iterdir() if p.suffix in (".png", ".gif", ".html"))
    return ", ".join(names)


def cmd_run(args) -> int:
    from .experiments import run

    cfg_path = Path(args.config)
    from .config import load

    cfg = load(cfg_path)
    result, summary, folder = run(cfg, out=args.out, duration=args.duration, overwrite=args.overwrite,
                                  progress=Progress(cfg["name"], args.quiet), scene=not args.no_scene)
    print(f"[rfc] run written to {folder}/ ({_outputs(folder)})")
    if (folder / "scene.html").exists():
        print(f"[rfc] 3-D scene: {folder / 'scene.html'} (opens offline), or live: rfc view {folder}")
    _print_summary(summary, args.quiet)
    return 1 if summary["diverged"] else 0


def cmd_paper(args) -> int:
    from .experiments import COMPARISONS, paper_config, save, simulate, with_changes
    from .results import RunFolder, new_run_dir, write_json

    base = paper_config()
    target = Path(args.out) if args.out else new_run_dir("runs", "paper")
    rf = RunFolder(target, overwrite=args.overwrite)
    rows = {}
    with rf as tmp:
        names = list(COMPARISONS) if args.compare else ["regional_adaptive"]
        for name in names:
            desc, changes = COMPARISONS[name]
            cfg = with_changes(base, changes)
            cfg["name"] = name if name != "regional_adaptive" else "paper"
            result, summary = simulate(cfg, duration=args.duration, progress=Progress(name, args.quiet))
            folder = tmp if name == "regional_adaptive" else tmp / "compare" / name
            save(folder, result, summary, figures=True, scene=(name == "regional_adaptive") and not args.no_scene)
            rows[name] = {"description": desc, **summary}
            if not args.quiet:
                print(f"[rfc] {name}: {desc}", file=sys.stderr)
        if args.compare:
            write_json(tmp / "comparison.json", rows)
            (tmp / "comparison.md").write_text(comparison_table(rows))
    print(f"[rfc] paper experiment written to {target}/ ({_outputs(target)})")
    if (target / "scene.html").exists():
        print(f"[rfc] 3-D scene: {target / 'scene.html'} (opens offline), or live: rfc view {target}")
    _print_summary(rows["regional_adaptive"], args.quiet)
    if args.compare:
        print(f"[rfc] comparison: {target / 'comparison.md'}; variants under {target / 'compare'}/")
        if not args.quiet:
            print(comparison_table(rows))
    return 1 if rows["regional_adaptive"]["diverged"] else 0


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def comparison_table(rows: dict) -> str:
    """A Markdown table of the comparison's numbers, one column per variant."""
    fields = [("start outside view", "start_outside_view"), ("entered view (s)", "entered_view_s"),
              ("w reached 1 (s)", "w_reached_1_s"), ("RMS error, first period (V)", "rms_error_first_period_V"),
              ("RMS error, last period (V)", "rms_error_last_period_V"),
              ("final \\|x - x_d\\| (V)", "final_error_V"),
              ("max V increase / V(0)", "max_lyapunov_increase_relative"),
              ("final depth estimate (m)", "final_depth_estimate_m"), ("true depth (m)", "final_true_depth_m"),
              ("peak torque / limit", "peak_torque_fraction"), ("peak speed / limit", "peak_velocity_fraction"),
              ("stopped early", "diverged")]
    names = list(rows)
    out = ["| | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for label, key in fields:
        out.append(f"| {label} | " + " | ".join(_fmt(rows[n].get(key)) for n in names) + " |")
    out.append("")
    for n in names:
        out.append(f"- **{n}**: {rows[n]['description']}" + (f" — {rows[n]['error']}" if rows[n].get("error") else ""))
    return "\n".join(out) + "\n"


def cmd_view(args) -> int:
    from .viz import view

    view(args.run_dir, open_browser=not args.no_browser)
    return 0


def cmd_sweep(args) -> int:
    """rfc sweep SWEEP.toml --out DIR [--workers N | --scheduler ADDR | --jobs N] [--keep-logs ...] [--limit N];
    rfc sweep --status DIR. Exit 0 when the sweep completed (failed runs included: it prints the
    counts), 2 for a bad sweep file or arguments (docs/sweeps.md)."""
    from .sweep import load_spec, run_sweep, status

    if args.status:
        st = status(args.status)
        print(f"[rfc] sweep {args.status}: {st['done']} of {st['total']} runs done ({st['ok']} ok, "
              f"{st['failed']} failed), {st['left']} left")
        return 0
    if not args.sweep or not args.out:
        print("rfc: error: rfc sweep needs SWEEP.toml and --out DIR (or --status DIR)", file=sys.stderr)
        return 2
    if args.scheduler and args.workers:
        print("rfc: error: give --scheduler or --workers, not both", file=sys.stderr)
        return 2
    spec = load_spec(args.sweep)
    c = run_sweep(spec, args.out, scheduler=args.scheduler, workers=args.workers, processes=args.jobs,
                  keep_logs=args.keep_logs, limit=args.limit, progress=not args.quiet)
    outcomes = ", ".join(f"{n} {o}" for o, n in sorted(c["outcomes"].items()))
    print(f"[rfc] sweep {spec.name}: {c['computed']} runs computed now ({c['ok']} ok, {c['failed']} failed), "
          f"{c['skipped']} already done; {c['done']} of {c['total']} done, {c['left']} left")
    if outcomes:
        print(f"[rfc] outcomes: {outcomes}")
    print(f"[rfc] table: {Path(args.out) / 'table.parquet'}, figures: {Path(args.out) / 'figures'}/")
    if c["left"]:
        print("[rfc] rerun the same command to do the runs left", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rfc", description="Adaptive regional feedback control (Li & Cheah) on Pinocchio")
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp):
        sp.add_argument("--out", help="the run's folder (default runs/NAME-YYYYmmdd-HHMMSS); never overwritten "
                        "unless --overwrite")
        sp.add_argument("--duration", type=float, help="simulated seconds (default: the config's sim.duration)")
        sp.add_argument("--overwrite", action="store_true", help="replace an existing --out folder")
        sp.add_argument("--quiet", action="store_true", help="no progress and no summary on the terminal")
        sp.add_argument("--no-scene", action="store_true", help="skip the meshcat scene.html")

    r = sub.add_parser("run", help="run an experiment described in TOML")
    r.add_argument("config", help="experiment TOML file")
    common(r)
    r.set_defaults(func=cmd_run)
    pp = sub.add_parser("paper", help="the paper's experiment (config shipped with rfc)")
    pp.add_argument("--compare", action="store_true",
                    help="also run image-only, exact-kinematics and no-adaptation variants from the same start")
    common(pp)
    pp.set_defaults(func=cmd_paper)
    v = sub.add_parser("view", help="open the live meshcat viewer on a run folder")
    v.add_argument("run_dir")
    v.add_argument("--no-browser", action="store_true", help="only print the viewer's URL")
    v.set_defaults(func=cmd_view)
    sw = sub.add_parser("sweep", help="run a sweep of configs (docs/sweeps.md); rerun to resume")
    sw.add_argument("sweep", nargs="?", help="sweep TOML file")
    sw.add_argument("--out", help="the sweep's folder (resumed if it holds this sweep)")
    sw.add_argument("--status", metavar="DIR", help="print how many runs of the sweep in DIR are done, failed, left")
    sw.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this running Dask cluster")
    sw.add_argument("--workers", type=int, metavar="N", help="start a Dask LocalCluster of N worker processes")
    sw.add_argument("--jobs", type=int, metavar="N", help="processes of the default local pool (default: all cores)")
    sw.add_argument("--keep-logs", choices=("failed", "all", "none"), default="failed",
                    help="full run folders under DIR/logs/ for runs not tracked (default), all or none")
    sw.add_argument("--limit", type=int, metavar="N", help="stop after N runs (the rest stay left)")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    sw.set_defaults(func=cmd_sweep)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "duration", None) is not None and not args.duration > 0:
        print("rfc: error: --duration must be > 0 (simulated seconds)", file=sys.stderr)
        return 2
    try:
        return args.func(args)
    except RfcError as exc:
        print(f"rfc: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rfc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
