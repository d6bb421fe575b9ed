"""The ``rfc`` command.

    rfc run CONFIG.toml [--out DIR] [--compare] [--duration S] [--overwrite] [--quiet]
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
    from .config import load

    return _run_config(load(Path(args.config)), args)


def cmd_paper(args) -> int:
    from .experiments import paper_config

    return _run_config(paper_config(), args)


def _run_config(cfg: dict, args) -> int:
    """One run, or with ``--compare`` the full method and its variants, into one folder."""
    from .experiments import comparison_table, run, run_comparison

    if args.compare:
        rows, folder = run_comparison(cfg, out=args.out, duration=args.duration, overwrite=args.overwrite,
                                      progress=lambda name: Progress(name, args.quiet), scene=not args.no_scene,
                                      log=None if args.quiet else (lambda m: print(f"[rfc] {m}", file=sys.stderr)))
        summary = rows["regional_adaptive"]
    else:
        _, summary, folder = run(cfg, out=args.out, duration=args.duration, overwrite=args.overwrite,
                                 progress=Progress(cfg["name"], args.quiet), scene=not args.no_scene)
    print(f"[rfc] {cfg['name']} written to {folder}/ ({_outputs(folder)})")
    if (folder / "scene.html").exists():
        print(f"[rfc] 3-D scene: {folder / 'scene.html'} (opens offline), or live: rfc view {folder}")
    _print_summary(summary, args.quiet)
    if args.compare:
        print(f"[rfc] comparison: {folder / 'comparison.md'}, {folder / 'comparison.png'}; "
              f"variants under {folder / 'compare'}/")
        if not args.quiet:
            print(comparison_table(rows))
    return 1 if summary["diverged"] else 0


def cmd_view(args) -> int:
    from .viz import view

    view(args.run_dir, open_browser=not args.no_browser)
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
    r.add_argument("--compare", action="store_true",
                   help="also run the image-only, exact-kinematics and no-adaptation variants from the same start, "
                        "with one overlay figure of their image errors (comparison.png)")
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
