"""The ``rfc`` command.

    rfc run CONFIG.toml [--out DIR] [--compare] [--duration S] [--overwrite] [--quiet] [--no-scene]
    rfc paper [--out DIR] [--compare] [--duration S] [--overwrite] [--quiet] [--no-scene]
    rfc view RUN_DIR [--no-browser]
    rfc sweep SWEEP.toml --out DIR [--workers N | --scheduler tcp://HOST:PORT] [--keep-logs failed|all|none]
    rfc sweep --status DIR
    rfc check CONFIG.toml|SWEEP.toml [--all]
    rfc --version

Exit codes:

* 0: the run tracked (outcome ``tracked``: RMS image error ≤ 0.01 V over the last
  period of the trajectory, 0.2 % of the half-width for a pixel camera: 0.64 px at 640 px)
  and its folder is written;
* 1: the run did not succeed (outcome ``diverged`` or ``stopped``); its folder is
  still written, complete, with the log up to the stop, and the summary says why;
* 3: the run ran to its end without tracking (outcome ``never_entered``, ``too_short``
  (less than one whole period tracked: the sentence gives the RMS so far), ``stalled``
  or ``left_view``); its folder is written; a figure or the scene that fails after the
  run is named in a warning and in ``summary.json`` (``output_failures``), and the exit
  code stays the run's;
* 4: the pre-flight found the design infeasible (``rfc check``, and before every
  run): the message gives the conflicting numbers and one change that fixes it;
  nothing was simulated or written;
* 2: bad input: a config key, a URDF, an output folder that cannot be written, a
  folder that is not a complete run; the message names it and nothing was simulated
  or written;
* 130: interrupted by Ctrl-C (SIGINT); 143: stopped by SIGTERM. Either way the
  partial run folder is removed (the message says which) and nothing is left under
  the final name.

Every run folder is written into a temporary sibling ``.NAME.tmp-PID-XXXX`` and
renamed into place last (:class:`rfc.results.RunFolder`), so a folder under the
final name is always complete; ``rfc view`` refuses anything else.
"""

from __future__ import annotations

import argparse
import contextlib
import faulthandler
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path

from . import __version__
from .errors import InfeasibleError, Interrupted, RfcError, interrupt_cause
from .results import PRECONDITIONS

KEY_FIGURES = ("start_outside_view", "entered_view_s", "rms_error_first_period", "rms_error_last_period",
               "lyapunov_initial", "max_lyapunov_increase", "final_depth_estimate_m", "final_true_depth_m",
               "peak_torque_fraction", "peak_velocity_fraction", "preconditions", "sim_seconds", "wall_seconds")

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_NOT_TRACKED, EXIT_SIGINT, EXIT_SIGTERM = 0, 1, 2, 3, 130, 143
EXIT_INFEASIBLE = 4


def exit_code(summary: dict) -> int:
    """0 tracked; 1 diverged or stopped by a guard; 3 ran to its end without tracking."""
    outcome = summary.get("outcome")
    if summary.get("diverged") or outcome in ("diverged", "stopped", "torque_limit"):
        return EXIT_FAILED
    return EXIT_OK if outcome == "tracked" else EXIT_NOT_TRACKED


class Progress:
    """Prints the simulated time every few seconds of wall time (to stderr)."""

    def __init__(self, label: str, quiet: bool):
        self.label, self.quiet = label, quiet
        self.t0 = self.last = time.perf_counter()

    def __call__(self, t: float, total: float) -> None:
        raise_pending()  # a checkpoint about every simulated second
        now = time.perf_counter()
        if self.quiet or now - self.last < 2.0:
            return
        self.last = now
        print(f"[rfc] {self.label}: t = {t:5.1f} / {total:.1f} s simulated ({now - self.t0:.0f} s)",
              file=sys.stderr, flush=True)


def _num(v, fmt: str = ".3g", unit: str = "") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:{fmt}}" + (f" {unit}" if unit else "")


def summary_text(summary: dict) -> str:
    """The summary of a run as a person reads it: outcome, key figures with units, P0–P5 in words."""
    lines = []
    outcome = summary.get("outcome")
    if outcome:
        reason = summary.get("outcome_reason") or ""
        lines.append(f"outcome: {str(outcome).replace('_', ' ')}" + (f": {reason}" if reason else ""))
    elif summary.get("diverged"):
        lines.append(f"outcome: stopped early: {summary.get('error') or 'no reason recorded'}")
    else:
        lines.append(f"outcome: finished the {_num(summary.get('sim_seconds'), '.1f', 's')} it was asked to run"
                     " (tracking quality below)")
    d = summary.get("start_distance_outside_fov_m")
    if summary.get("start_outside_view"):
        lines.append(f"start: the tool tip outside the camera's view ({_num(d, '.3f', 'm')} outside its footprint)")
    elif summary.get("start_outside_view") is False:
        lines.append("start: the tool tip already inside the camera's view")
    ent = summary.get("entered_view_s")
    if ent is None:
        lines.append("view: the camera never saw the tool tip")
    else:
        w1 = summary.get("w_reached_1_s")
        lines.append(f"view: entered at t = {_num(ent, '.2f', 's')}"
                     + (f"; the full trajectory (w = 1) from t = {_num(w1, '.2f', 's')}" if w1 is not None else
                        "; the weight w never reached 1 (the trajectory never got its full radius)")
                     + ("; it left the view again later" if summary.get("left_view_after_entry") else ""))
    unit = summary.get("unit") or "V"  # the nominal camera's image unit (rfc.results.summarize)
    lines.append("image error: RMS over the first full period " + _num(summary.get("rms_error_first_period"),
                 ".3g", unit) + ", over the last period " + _num(summary.get("rms_error_last_period"), ".3g", unit)
                 + ", final |x - x_d| " + _num(summary.get("final_error"), ".3g", unit))
    lines.extend(_marker_lines(summary, unit))
    tr = summary.get("trajectory")
    if tr:  # issue #15: the trajectory as the kernel ran it, and how well its table fits it
        span = (f"period {_num(tr.get('span_s'), '.4g', 's')}" if tr.get("periodic") else
                f"duration {_num(tr.get('span_s'), '.4g', 's')}" + ("" if tr.get("open_ended") else ", then held"))
        lines.append(f"trajectory: {tr.get('kind')}, {span}, last period {_num(tr.get('last_period_s'), '.4g', 's')}; "
                     f"the kernel's table fits it to {_num(tr.get('fit_error'), '.2g', unit)} (its derivative to "
                     f"{_num(tr.get('fit_error_rate'), '.2g', unit + '/s')})")
    inc = summary.get("max_lyapunov_increase")
    rel = summary.get("max_lyapunov_increase_relative")
    lines.append(f"Lyapunov function V (eq. 34, with the truth): V(0) = {_num(summary.get('lyapunov_initial'))}, "
                 f"final {_num(summary.get('lyapunov_final'))}; "
                 + ("it never rose" if inc is not None and inc <= 0 else
                    f"largest rise in one step {_num(inc)}" + (f" ({_num(rel)} of V(0))" if rel is not None else "")))
    lines.append(f"depth: estimate {_num(summary.get('final_depth_estimate_m'), '.3f', 'm')}, true "
                 f"{_num(summary.get('final_true_depth_m'), '.3f', 'm')} (started from "
                 f"{_num(summary.get('initial_depth_estimate_m'), '.3f', 'm')})")
    tq, vq = summary.get("peak_torque_fraction"), summary.get("peak_velocity_fraction")
    sat = (f"; torque saturation on, {summary.get('saturated_steps', 0)} steps saturated"
           if summary.get("saturation") else "")
    lines.append(f"limits: peak torque {_num(None if tq is None else 100 * tq, '.0f', '%')} of the URDF's effort "
                 f"limit, peak joint speed {_num(None if vq is None else 100 * vq, '.0f', '%')} of its velocity "
                 f"limit{sat}")
    if "energy_residual" in summary:
        note = summary.get("energy_residual_note")
        unc = summary.get("uncovered_steps") or 0
        lines.append(f"energy residual: {note}" if summary.get("energy_residual") is None and note else
                     f"energy residual: {_num(summary.get('energy_residual'))}"
                     + (f" over the covered steps ({unc} uncovered left out; after a re-entry the covered steps give "
                        "back a jump of q̂˙_r made in an uncovered step, which can pull the residual towards -uncovered_energy / "
                        "energy_dissipated = "
                        f"{_num(-summary['uncovered_energy'] / summary['energy_dissipated'])}: docs/theory.md)"
                        if unc and summary.get("uncovered_energy") is not None and summary.get("energy_dissipated")
                        else ""))
    lines.append(f"time: {_num(summary.get('sim_seconds'), '.2f', 's')} simulated in "
                 f"{_num(summary.get('wall_seconds'), '.1f', 's')} of wall time ({summary.get('steps', 'n/a')} steps"
                 + (f", the {summary['loop']} loop" if summary.get("loop") else "") + ")")
    for name, why in (summary.get("output_failures") or {}).items():
        lines.append(f"not written: {name} ({why}); the run, its log and summary are complete")
    pre = summary.get("preconditions") or {}
    if pre:
        lines.append("preconditions of the convergence proof (spec section 6):")
        false_s = summary.get("precondition_false_s") or {}
        first = summary.get("precondition_first_false_at_s") or {}
        for key in sorted(pre):
            ok = pre[key]
            text = f"{key} ({PRECONDITIONS.get(key, '')}): {'true' if ok else 'false'}"
            if not ok and key in false_s:
                text += f" for {_num(false_s[key], '.3g', 's')}"
                if first.get(key) is not None:
                    text += f" (first at t = {_num(first[key], '.2f', 's')})"
            lines.append("  " + text)
        if not all(pre.values()):
            lines.append("  (a false precondition means the proof does not cover this run, not that it failed)")
    return "\n".join(lines)


def _marker_lines(summary: dict, unit: str) -> list[str]:
    """m > 1 markers (issue #18): the per-marker RMS over the last period (with the bound and how often each marker
    was seen), the orientation of marker 1 -> 2 in the image, and the markers on the sensor but not measured (the
    steps the proof does not cover); [] for one point."""
    m = summary.get("markers")
    if not isinstance(m, int) or m < 2:
        return []
    per = summary.get("rms_error_last_period_per_feature")
    seen = summary.get("seen_fraction_per_feature")
    rms = ", ".join(f"{a + 1}: {_num(v, '.3g', unit)}" for a, v in enumerate(per)) if per else "n/a (no whole last period)"
    bound = summary.get("tracked_rms")
    out = [f"markers: {m}; RMS over the last period per marker {rms}"
           + (f" (tracked needs every one ≤ {_num(bound, '.3g', unit)})" if bound is not None and per else "")
           + (("; seen " + ", ".join(f"{100 * f:.0f} %" for f in seen) + " of the run") if seen else "")]
    o = summary.get("orientation_error_deg_last_period")
    out.append("orientation (the image angle of marker 1 -> 2 against x_d's): "
               + (f"error over the last period RMS {_num(o.get('rms'), '.3g', 'deg')}, max {_num(o.get('max'), '.3g', 'deg')}"
                  if isinstance(o, dict) else "n/a (no whole last period)"))
    unc = [(a, u) for a, u in enumerate(summary.get("uncovered_per_feature") or [])
           if isinstance(u, dict) and u.get("s", 0.0) > 0.0]
    if unc:
        out.append("not covered by the proof (a marker on the sensor but not measured): "
                   + ", ".join(f"marker {a + 1} for {_num(u['s'], '.3g', 's')} from t = {_num(u.get('from_s'), '.3g', 's')}"
                               f" ({u.get('why')})" for a, u in unc)
                   + f"; {summary.get('uncovered_steps', 'n/a')} steps, their energy residual "
                   f"{_num(summary.get('uncovered_energy'))} apart (uncovered_energy)")
    return out


def _print_summary(summary: dict, quiet: bool) -> None:
    if quiet:
        return
    for line in summary_text(summary).splitlines():
        print("  " + line)


def _outputs(folder: Path) -> str:
    names = sorted(p.name for p in folder.iterdir() if p.suffix in (".png", ".gif", ".html"))
    return ", ".join(names)


def _check_duration(args, dt: float) -> None:
    """--duration must be finite, > 0 and at least one step (refused before any work)."""
    d = getattr(args, "duration", None)
    if d is None:
        return
    if not (math.isfinite(d) and d > 0):
        raise RfcError(f"--duration {d!r} is not allowed: expected a finite number of simulated seconds > 0")
    if d < dt:
        raise RfcError(f"--duration {d!r} is not allowed: it is shorter than one control step "
                       f"(sim.dt = {dt} s), so nothing would be simulated; give at least {dt}")
    from .config import too_many_steps

    problem = too_many_steps(d, dt)
    if problem:
        raise RfcError(f"--duration {d!r} is not allowed: {problem}")


def cmd_run(args) -> int:
    from .config import load

    return _run_config(load(Path(args.config)), args)


def cmd_paper(args) -> int:
    from .experiments import paper_config

    return _run_config(paper_config(), args)


def _run_config(cfg: dict, args) -> int:
    """One run, or with ``--compare`` the full method and its variants, into one folder.

    The output folder is refused or probed before any simulation (``RunFolder``)."""
    from .experiments import comparison_table
    from .results import new_run_dir

    _check_duration(args, cfg["sim"]["dt"])
    target = Path(args.out) if args.out else new_run_dir("runs", cfg["name"])
    args._target = target
    with _output_warnings_on_stderr():
        rows, summary, folder = _simulate_and_write(cfg, args, target)
    print(f"[rfc] {cfg['name']} written to {folder}/ ({_outputs(folder)})")
    if summary.get("output_failures"):
        print(f"[rfc] not written after the run: {', '.join(summary['output_failures'])} (the reasons are in "
              f"{folder / 'summary.json'}, output_failures); the run itself is complete", file=sys.stderr)
    if (folder / "scene.html").exists():
        print(f"[rfc] 3-D scene: {folder / 'scene.html'} (opens offline), or live: rfc view {folder}")
    _print_summary(summary, args.quiet)
    if args.compare:
        print(f"[rfc] comparison: {folder / 'comparison.md'}, {folder / 'comparison.png'}; "
              f"variants under {folder / 'compare'}/")
        if not args.quiet:
            print(comparison_table(rows))
    return exit_code(summary)


def _simulate_and_write(cfg: dict, args, target: Path):
    """(rows or None, the main summary, folder) of ``rfc run``/``rfc paper``, with or without --compare."""
    from .experiments import run, run_comparison

    if args.compare:
        rows, folder = run_comparison(cfg, out=target, duration=args.duration, overwrite=args.overwrite,
                                      progress=lambda name: Progress(name, args.quiet), scene=not args.no_scene,
                                      log=None if args.quiet else (lambda m: print(f"[rfc] {m}", file=sys.stderr)),
                                      full_log=args.full_log, quiet=args.quiet)
        return rows, rows["regional_adaptive"], folder
    _, summary, folder = run(cfg, out=target, duration=args.duration, overwrite=args.overwrite,
                             progress=Progress(cfg["name"], args.quiet), scene=not args.no_scene,
                             full_log=args.full_log, quiet=args.quiet)
    return None, summary, folder


@contextlib.contextmanager
def _output_warnings_on_stderr():
    """A figure or the scene that failed after the run (:class:`rfc.results.OutputWarning`) is
    printed as one ``rfc: warning: NAME was not written: WHY`` line on stderr; other warnings
    pass as usual."""
    import warnings

    from .results import OutputWarning

    old = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, OutputWarning):
            print(f"rfc: warning: {message}", file=sys.stderr, flush=True)
        else:
            old(message, category, filename, lineno, file, line)

    with warnings.catch_warnings():
        warnings.simplefilter("always", OutputWarning)
        warnings.showwarning = show
        yield


def cmd_view(args) -> int:
    from .results import check_complete
    from .viz import view

    check_complete(args.run_dir)  # before a server is started
    view(args.run_dir, open_browser=not args.no_browser)
    return EXIT_OK


def cmd_sweep(args) -> int:
    """rfc sweep SWEEP.toml --out DIR [--workers N | --scheduler ADDR | --jobs N] [--keep-logs ...] [--limit N];
    rfc sweep --status DIR. Exit 0 when the sweep completed (failed runs included: it prints the
    counts), 2 for a bad sweep file or arguments (docs/sweeps.md)."""
    from .sweep import load_spec, run_sweep, status

    if args.status:
        st = status(args.status)
        print(f"[rfc] sweep {args.status}: {st['done']} of {st['total']} runs done ({st['ok']} ok, "
              f"{st['failed']} failed), {st['left']} left; {st['skipped_draws']} draws skipped (their start "
              "out of reach or inside the true view)")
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
    if c["outcomes"].get("skipped"):
        print(f"[rfc] {c['outcomes']['skipped']} draws skipped: their start is out of reach or inside the true view "
              "(the reason is in the table's outcome_reason)")
    print(f"[rfc] table: {Path(args.out) / 'table.parquet'}, figures: {Path(args.out) / 'figures'}/")
    if c["left"]:
        print("[rfc] rerun the same command to do the runs left", file=sys.stderr)
    return 0


def cmd_check(args) -> int:
    """rfc check CONFIG: the pre-flight (rfc.preflight) without simulating; exit 0 feasible, 4 infeasible.

    A sweep file checks its base config, or with --all every run of its plan."""
    from .config import load
    from .preflight import check

    path = Path(args.config)
    from .sweep import is_sweep_file, load_spec, plan

    if is_sweep_file(path):
        spec = load_spec(path)
        runs = plan(spec)
        todo = [(f"run {r.index}", r.config) for r in runs] if args.all else [("run 0", runs[0].config)]
        print(f"[rfc] {path}: a sweep of {len(runs)} runs (plan valid); checking "
              + ("every run" if args.all else "its first run (--all for every run)"))
    else:
        todo = [(path.name, load(path))]
    from .design import StartUnreachable
    from .experiments import CHECK_KERNELS, CHECK_MARKER_KERNELS, COMPILE_NOTICE, cold_kernels, marker_count

    cfg0 = todo[0][1] if todo else {}
    sim0, m0 = cfg0.get("sim", {}), marker_count(cfg0)
    if cold_kernels(sim0.get("plant", "pinocchio"), sim0.get("loop", "auto"),
                    kernels=CHECK_MARKER_KERNELS if m0 > 1 else CHECK_KERNELS, markers=m0):
        print(COMPILE_NOTICE, file=sys.stderr, flush=True)  # the pre-flight compiles the law's kernels
    bad = skipped = 0
    loop_said = False
    for name, cfg in todo:
        try:
            rep = check(cfg)
        except StartUnreachable as exc:  # a sweep skips such a draw (rfc.sweep.start_skip_reason)
            if not is_sweep_file(path):
                raise
            print(f"[rfc] pre-flight of {name}: skipped by the sweep: start out of reach ({exc.key} = {exc.value!r}: "
                  f"{exc.allowed})")
            skipped += 1
            continue
        state = "INFEASIBLE" if rep.infeasible else ("feasible, with warnings" if rep.warnings else "feasible")
        print(f"[rfc] pre-flight of {name}: {state}")
        if not loop_said and not rep.infeasible:  # the first feasible run: would it take the Python loop with a warning?
            loop_said = True
            said = _loop_fallback(rep)
            if said:
                print(f"[rfc] {said[0]}: {said[1]}", file=sys.stderr, flush=True)
        if rep.designed and not args.quiet:
            print("  designed from nominal knowledge: " + "; ".join(f"{k} = {_short(v)}" for k, v in
                                                                     sorted(rep.designed.items())))
        if not args.quiet or rep.infeasible:
            print(rep.text())
        bad += bool(rep.infeasible)
    if len(todo) > 1:
        print(f"[rfc] {bad} of {len(todo)} runs infeasible" + (f", {skipped} skipped (start out of reach)"
                                                             if skipped else ""))
    return EXIT_INFEASIBLE if bad else EXIT_OK


def _loop_fallback(rep):
    """(class name, text) of the warning a run of the pre-flight's config would give on taking the Python loop
    (:func:`rfc.simulation.loop_fallback_warning`: no compiler for the native build, or ``sim.loop = "compiled"``
    and an ineligible run), or None; the setup is built only when the answer needs it."""
    from .setup import build
    from .simulation import loop_fallback_warning

    return loop_fallback_warning(rep.cfg, lambda: build(rep.cfg, rep.trajectory))


def _short(v):
    if isinstance(v, list):
        return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rfc", description="Adaptive regional feedback control (Li & Cheah) on Pinocchio",
        epilog="exit codes: 0 the run tracked; 1 it diverged or a guard stopped it; 3 it ran to its end "
               "without tracking (never entered, too short, stalled, left the view); the folder is written in all three; "
               "2 bad input (nothing simulated or written); 4 the pre-flight found the design infeasible (nothing "
               "simulated); 130 Ctrl-C; 143 SIGTERM (the partial folder is "
               "removed)")
    p.add_argument("--version", action="version", version=f"rfc {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp):
        sp.add_argument("--out", help="the run's folder (default runs/NAME-YYYYmmdd-HHMMSS); never overwritten "
                        "unless --overwrite; checked as writable before anything is simulated")
        sp.add_argument("--duration", type=float, help="simulated seconds (default: the config's sim.duration; "
                        "at least one step, sim.dt)")
        sp.add_argument("--overwrite", action="store_true",
                        help="replace an existing run folder --out (only a run folder) and clear the leftover "
                             "of a killed run of that name")
        sp.add_argument("--quiet", action="store_true", help="no progress and no summary on the terminal")
        sp.add_argument("--no-scene", action="store_true", help="skip the meshcat scene.html")
        sp.add_argument("--full-log", action="store_true",
                        help="save every logged step in float64 (default: log.npz keeps about 6000 steps, every "
                             "event among them, in float32: about 1.5 MB for 60 s at 1 kHz)")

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
    v.add_argument("run_dir", help="a complete run folder written by rfc run or rfc paper (e.g. runs/paper-...); "
                   "an interrupted one is refused with the reason")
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
    ck = sub.add_parser("check", help="the pre-flight: check a design statically, without simulating "
                        "(exit 0 feasible, 4 infeasible)")
    ck.add_argument("config", help="experiment TOML file, or a sweep TOML file (checks its first run)")
    ck.add_argument("--all", action="store_true", help="for a sweep file: check every run of its plan")
    ck.add_argument("--quiet", action="store_true", help="print only the verdicts and any infeasible check")
    ck.set_defaults(func=cmd_check)
    return p


@contextlib.contextmanager
def _signals_as_interrupted(restore: bool = True):
    """Ctrl-C and SIGTERM raise :class:`rfc.errors.Interrupted` (main thread only).

    With ``restore`` false (the command line: the process ends next) they are
    ignored afterwards, so a signal during the interpreter's shutdown cannot turn a
    finished, complete run into a silent death by SIGINT.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        _PENDING[0] = signum
        raise Interrupted(signum)

    def unraisable(u, default=sys.unraisablehook):
        # a signal that lands in a finalizer (a weakref callback, a __del__) is "ignored" by Python with
        # a traceback on stderr; keep it pending instead, to be raised at the next checkpoint
        if isinstance(u.exc_value, Interrupted):
            return
        default(u)

    old = {sg: signal.signal(sg, handler) for sg in (signal.SIGINT, signal.SIGTERM)}
    old_hook, sys.unraisablehook = sys.unraisablehook, unraisable
    _PENDING[0] = None
    try:
        yield
    finally:
        sys.unraisablehook = old_hook
        for sg, h in old.items():
            signal.signal(sg, h if restore else signal.SIG_IGN)


_PENDING: list = [None]  # the signal last delivered by _signals_as_interrupted's handler


def raise_pending() -> None:
    """Raise :class:`Interrupted` for a signal that a finalizer swallowed (a checkpoint)."""
    if _PENDING[0] is not None:
        raise Interrupted(_PENDING[0])


def _interrupted(exc: KeyboardInterrupt, args) -> int:
    signum = getattr(exc, "signum", signal.SIGINT)
    name = "SIGTERM" if signum == signal.SIGTERM else "Ctrl-C (SIGINT)"
    removed = getattr(exc, "removed", None) or []
    target = getattr(args, "_target", None)
    msg = f"rfc: interrupted by {name}"
    if removed:
        msg += "; removed the partial run folder " + ", ".join(f"'{p}'" for p in removed)
    if target is not None:
        msg += (f"; '{target}' holds the complete run (it was finished before the signal)" if Path(target).exists()
                else f"; nothing was written under '{target}'")
    print(msg, file=sys.stderr, flush=True)
    return EXIT_SIGTERM if signum == signal.SIGTERM else EXIT_SIGINT


def _enable_crash_report() -> None:
    """Python's faulthandler on stderr: a crash inside compiled code (SIGSEGV, SIGABRT, ...)
    prints the Python stack of every thread before the process dies, instead of nothing (one
    SIGTERM test of CI died silently with -11 once, and was not reproduced in 41 tries)."""
    try:  # the process's own stderr (fd 2): a test's captured sys.stderr has no file descriptor
        faulthandler.enable(file=sys.__stderr__, all_threads=True)
    except (AttributeError, ValueError, OSError):  # no stderr at all (an embedded interpreter)
        pass


def _exit_now(rc: int) -> None:
    """End an interrupted command-line process at once (``os._exit``), after flushing stdout and
    stderr: the run's partial folder is already removed and the message printed, and what the
    signal cut off mid-call (a GIF half encoded, a figure half drawn, a kernel being compiled) is
    not finalized. Twice in fresh-clone CI (2026-12-16) an interrupted `rfc run` printed its
    message and then died in the interpreter's shutdown (-6, "PyThreadState_Get ... Python
    runtime state: finalizing") or with -11 (docs/reliability.md)."""
    for f in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            f.flush()
    os._exit(rc)


def main(argv: list[str] | None = None) -> int:
    _enable_crash_report()
    args = build_parser().parse_args(argv)
    with _signals_as_interrupted(restore=argv is not None):
        try:
            try:
                rc = args.func(args)
                raise_pending()  # a signal swallowed while the folder was written: report it
                return rc
            except InfeasibleError as exc:
                print(f"rfc: error: {exc}", file=sys.stderr)
                return EXIT_INFEASIBLE
            except RfcError as exc:
                print(f"rfc: error: {exc}", file=sys.stderr)
                return EXIT_BAD_INPUT
            except OSError as exc:  # the last resort: still a message, never a traceback
                where = f" '{exc.filename}'" if exc.filename else ""
                print(f"rfc: error:{where} {exc.strerror or exc}", file=sys.stderr)
                return EXIT_BAD_INPUT
            except MemoryError:
                print("rfc: error: out of memory; try a shorter --duration or a larger sim.log_every",
                      file=sys.stderr)
                return EXIT_BAD_INPUT
        except KeyboardInterrupt as exc:  # also SIGTERM, as Interrupted; and one that arrives while reporting
            rc = _interrupted(exc, args)
        except Exception as exc:  # a signal that Python wrapped (RuntimeError from __set_name__ in an import)
            intr = interrupt_cause(exc)
            if intr is None:
                raise
            rc = _interrupted(intr, args)
    if argv is None:  # the command line: end now, without finalizing what the signal cut off
        _exit_now(rc)
    return rc


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
