#!/usr/bin/env python3
"""Where a sweep run's time goes outside the closed loop, stage by stage (issue #19, item 3).

Runs draws of a sweep (default: the robustness set, rfc/experiments/robustness.toml) one after the
other in this process, as a sweep worker runs them (:func:`rfc.sweep._execute`), but with each stage
timed on its own:

  skip_check     rfc.sweep.start_skip_reason: the start's design (design.resolve) and the true-view check
  config         rfc.experiments.as_config and the cold-kernel check (numba's cache index)
  preflight      rfc.preflight.check: design.resolve again, then every static check (P0-P5, euler, seek, ...)
  setup          rfc.setup.build: the known arm's URDF, design.resolve again, attach the true tool, the
                 plant's URDF, the base parameters, the controller, the seek's tour
  simulate       rfc.simulation.simulate (the loop: compiled when rfc.native loads)
  summary        rfc.results.summarize (the monitor's mass matrices and energies, the outcome)
  row            the sweep's table row (outcome_of, _flatten of the summary)
  part_write     one Parquet part of 16 such rows (rfc.sweep._write_part), divided by 16

and inside those, the inclusive time of named functions (``parts``: a function called from two stages
is counted once per call, in each). The first draw of the process also loads numba's cache of every
kernel and the native library (``first_run_s``, not in the medians: a worker pays it once).

    python scripts/overhead.py [--draws 6] [--sweep rfc/experiments/robustness.toml] [--json]
    python scripts/overhead.py --ab [--draws 6]   # each draw twice: without and with issue 19's savings
    python scripts/overhead.py --ab --before run19   # ... without and with the run19 branch's (below)
    python scripts/overhead.py --ab --before sweep19d   # ... without and with the sweep19d branch's (below)
    python scripts/overhead.py --run-ab 3            # the bench's 60 s paper run, before (run19) and after
    python scripts/overhead.py --run-ab 3 --before sweep19d   # ... before and after the sweep19d branch's
    python scripts/overhead.py --summary-ab 9        # that run's summary alone, before and after (sweep19d)

Prints a table of median seconds per stage (and its share of the median run) and one JSON line.
``--ab`` runs every draw twice in this process, in alternating order, "before" (``RFC_CACHE=0``: nothing
kept between runs; the monitor's mass matrices by one ``pinocchio.crba`` per row, its row quadratics by
matmul + einsum; the region flags computed by each of their two callers; the camera's footprint computed
at every call) and "after" (the defaults), and prints both columns and the median of the paired
differences. ``--before run19``: the before side is instead the seek's steps on the Python loop
(``rfc.compiled.SEEK_COMPILED``), P2 by ``design.solve_tip`` one solve at a time (``rfc.preflight.P2_COMPILED``),
the log rows allocated and filled every run (``rfc.simulation.REUSE_LOG_ROWS``) and cut one strided copy a
signal (``rfc.simulation.UNPACK_SCATTER``), the Jacobian ceiling computed by every resolve that misses (the
skip check's and the pre-flight's: ``design.jacobian_ceiling`` for ``design._jacobian_ceiling_kept``).
``--before sweep19d``: the before side's skip check resolves under its own design key, and the seek's tour,
the nominal cameras and the scaled form's normalisations are computed at every call, the footprint distances
by the camera's own method and the energy balance's parameter terms by numpy (:class:`_BeforeSweep19d`).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parents[1]

#: (module, attribute): functions whose inclusive time is reported as ``parts``
PARTS = (
    ("rfc.setup", "known_arm"),
    ("rfc.design", "resolve"),
    ("rfc.design", "_resolve"),  # a design computed (resolve's misses)
    ("rfc.design", "start_configuration"),
    ("rfc.preflight", "_first_torque"),  # the pre-flight's own build of the setup (the first step's torque)
    ("rfc.setup", "build"),
    ("rfc.adaptation", "gain_scales"),
    ("rfc.design", "seek_positions"),
    ("rfc.design", "jacobian_ceiling"),
    ("rfc.preflight", "_p2"),
    ("rfc.design", "solve_tip_chains"),  # P2 compiled, inside _p2
    ("rfc.preflight", "_p3"),
    ("rfc.preflight", "_p4"),
    ("rfc.preflight", "_seek"),
    ("rfc.preflight", "_euler"),
    ("rfc.trajectory", "for_config"),
    ("rfc.robot.RobotModel", "from_urdf"),
    ("rfc.tool", "attach_tool"),
    ("rfc.monitor", "lyapunov"),
    ("rfc.monitor", "mass_matrices"),
    ("rfc.monitor", "energy_balance"),
    ("rfc.monitor", "preconditions"),
    ("rfc.results", "precondition_false_s"),
    ("rfc.simulation", "_unpack_log"),
    ("rfc.simulation", "_python_loop"),  # the seek's steps (the Python loop), inside simulate
    ("rfc.compiled", "loop_kernel"),  # the compiled kernel's calls, inside simulate
)


def _wrap(acc: dict, name: str, f):
    def timed(*a, **kw):
        t0 = time.perf_counter()
        try:
            return f(*a, **kw)
        finally:
            acc[name] = acc.get(name, 0.0) + time.perf_counter() - t0
    timed.__name__ = getattr(f, "__name__", name)
    return timed


def instrument(acc: dict) -> None:
    """Wrap :data:`PARTS` in their modules and in the modules that imported them by name."""
    import sys

    for modname, attr in PARTS:
        if modname.endswith(".RobotModel"):
            from rfc.robot import RobotModel

            f = RobotModel.__dict__[attr].__func__
            setattr(RobotModel, attr, classmethod(_wrap(acc, f"robot.{attr}", f)))
            continue
        mod = importlib.import_module(modname)
        f = getattr(mod, attr)
        w = _wrap(acc, f"{modname.split('.')[-1]}.{attr}", f)
        for m in list(sys.modules.values()):  # `from .x import f` bound it elsewhere too
            if m is not None and getattr(m, "__name__", "").startswith("rfc") and getattr(m, attr, None) is f:
                setattr(m, attr, w)


def one_run(cfg: dict, values: dict, tmp: Path, acc: dict) -> dict:
    """One draw, as rfc.sweep._execute runs it, with each stage timed: {stage: seconds}."""
    from rfc.errors import DivergenceError, InfeasibleError
    from rfc.experiments import as_config, cold_kernels
    from rfc.preflight import check
    from rfc.results import summarize
    from rfc.setup import build
    from rfc.simulation import simulate
    from rfc.sweep import _flatten, _values_row, _write_part, outcome_of, run_key, start_skip_reason

    acc.clear()
    st = {}
    clock = time.perf_counter
    t0 = clock()
    skip, _ = start_skip_reason(cfg)
    t1 = clock()
    st["skip_check"] = t1 - t0
    if skip is not None:
        return {"stages": st, "parts": dict(acc), "outcome": "skipped"}
    c = as_config(cfg)
    cold_kernels(c["sim"]["plant"])
    t2 = clock()
    st["config"] = t2 - t1
    try:
        report = check(c)
        report.raise_if_infeasible()
    except InfeasibleError:
        st["preflight"] = clock() - t2
        return {"stages": st, "parts": dict(acc), "outcome": "infeasible"}
    t3 = clock()
    st["preflight"] = t3 - t2
    setup = build(report.cfg, report.trajectory)
    setup.preflight = report.summary()
    t4 = clock()
    st["setup"] = t4 - t3
    try:
        result = simulate(setup)
    except DivergenceError as exc:
        result = exc.result
    t5 = clock()
    st["simulate"] = t5 - t4
    summary = summarize(result)
    t6 = clock()
    st["summary"] = t6 - t5
    row = {"key": run_key(cfg), **_values_row(values), "status": "ok", "outcome": outcome_of(summary)}
    row.update(_flatten({k: v for k, v in summary.items() if k not in ("paper", "error")}))
    t7 = clock()
    st["row"] = t7 - t6
    _write_part(tmp, int(t7 * 1e6) % 1000000, [dict(row, key=f"{row['key']}{i}") for i in range(16)])
    st["part_write"] = (clock() - t7) / 16
    return {"stages": st, "parts": dict(acc), "outcome": row["outcome"], "loop": result.loop}


class _Before:
    """The "before" side of --ab: no cache, the Python CRBA per row, the region flags computed twice."""

    def __enter__(self):
        from rfc import monitor, results
        from rfc.camera import PinholeCamera

        self.saved = (os.environ.get("RFC_CACHE"), monitor.mass_matrices, monitor.region_flags, results.region_flags,
                      monitor._quadratic_rows, PinholeCamera.footprint)
        os.environ["RFC_CACHE"] = "0"
        mm = monitor.mass_matrices
        monitor.mass_matrices = lambda robot, q: mm(robot, q, native=False)
        fresh = lambda r: monitor._region_flags_of(r, len(r.log["t"]))  # noqa: E731
        monitor.region_flags = results.region_flags = fresh
        monitor._quadratic_rows = monitor._quadratic_rows_numpy
        PinholeCamera.footprint = PinholeCamera._footprint
        return self

    def __exit__(self, *exc):
        from rfc import monitor, results
        from rfc.camera import PinholeCamera

        (env, monitor.mass_matrices, monitor.region_flags, results.region_flags, monitor._quadratic_rows,
         PinholeCamera.footprint) = self.saved
        if env is None:
            os.environ.pop("RFC_CACHE", None)
        else:
            os.environ["RFC_CACHE"] = env
        return False


class _BeforeRun19:
    """The "before" side of ``--ab --before run19``: the seek's steps on the Python loop, P2 by solve_tip one by
    one, the log rows fresh and filled every run, the log cut one strided copy a signal."""

    FLAGS = (("rfc.compiled", "SEEK_COMPILED"), ("rfc.preflight", "P2_COMPILED"), ("rfc.simulation", "REUSE_LOG_ROWS"),
             ("rfc.simulation", "UNPACK_SCATTER"))

    def __enter__(self):
        from rfc import design

        self.saved = []
        for mod, name in self.FLAGS:
            m = importlib.import_module(mod)
            self.saved.append((m, name, getattr(m, name)))
            setattr(m, name, False)
        # the Jacobian ceiling computed by each resolve that misses (the skip check's and the pre-flight's)
        self.saved.append((design, "_jacobian_ceiling_kept", design._jacobian_ceiling_kept))
        design._jacobian_ceiling_kept = design.jacobian_ceiling
        return self

    def __exit__(self, *exc):
        for m, name, v in reversed(self.saved):
            setattr(m, name, v)
        return False


class _BeforeSweep19d:
    """The "before" side of ``--ab --before sweep19d``: the skip check resolves its draw under its own design key
    (``rfc.sweep.SKIP_SHARES_DESIGN``), and the seek's tour, the nominal cameras, the scaled form's
    normalisations and the box's grid of configurations are computed at every call (``rfc.cache.DISABLED``); the
    footprint distances by the camera's own method (for ``rfc.design.FootprintDistance``); P3 by ``regions.f_E``
    per hypothesis
    (``rfc.preflight.P3_COMPILED``); the summary's parts by numpy and the array kernels
    (``rfc.monitor.SUMMARY_BATCHED``)."""

    NAMES = ("seek_positions", "camera", "gain_scales", "box_configurations")

    class _CamerasOwnDistance:  # rfc.design.FootprintDistance's before: the camera's method at every point
        def __init__(self, cam, plane_point, plane_normal):
            self.cam, self.pp, self.n = cam, plane_point, plane_normal

        def __call__(self, p):
            return self.cam.distance_outside_footprint(p, self.pp, self.n)

    def __enter__(self):
        from rfc import cache, design, monitor, preflight, sweep

        self.saved = (sweep.SKIP_SHARES_DESIGN, set(cache.DISABLED), getattr(monitor, "SUMMARY_BATCHED", None),
                      design.FootprintDistance, preflight.P3_COMPILED)
        design.FootprintDistance = self._CamerasOwnDistance
        preflight.P3_COMPILED = False
        sweep.SKIP_SHARES_DESIGN = False
        cache.DISABLED.update(self.NAMES)
        if self.saved[2] is not None:
            monitor.SUMMARY_BATCHED = False
        return self

    def __exit__(self, *exc):
        from rfc import cache, design, monitor, preflight, sweep

        design.FootprintDistance = self.saved[3]
        preflight.P3_COMPILED = self.saved[4]
        sweep.SKIP_SHARES_DESIGN = self.saved[0]
        cache.DISABLED.clear()
        cache.DISABLED.update(self.saved[1])
        if self.saved[2] is not None:
            monitor.SUMMARY_BATCHED = self.saved[2]
        return False


def _medians(rows):
    done = [r for r in rows if r["outcome"] not in ("skipped", "infeasible")]
    stages = list(done[0]["stages"]) if done else []
    med = {s: float(np.median([r["stages"][s] for r in done])) for s in stages}
    parts = sorted({p for r in done for p in r["parts"]})
    pmed = {p: float(np.median([r["parts"].get(p, 0.0) for r in done])) for p in parts}
    total = float(np.median([r["total"] for r in done])) if done else None
    return done, med, pmed, total


def ab(runs, draws: int, acc: dict, before=None) -> None:
    import contextlib

    _Before = before or globals()["_Before"]  # noqa: N806 - the "before" side's context manager

    load0 = os.getloadavg()[0]
    out = {"before": [], "after": []}
    with tempfile.TemporaryDirectory() as tmp:
        one_run(runs[0].config, runs[0].values, Path(tmp), acc)  # load every kernel (both sides use them)
        with _Before():
            one_run(runs[0].config, runs[0].values, Path(tmp), acc)
        for i, r in enumerate(runs[1:1 + draws]):
            for side in (("before", "after") if i % 2 == 0 else ("after", "before")):
                if before is not None:  # each side resolves the draw afresh, as a worker's new draw does (its
                    from rfc import cache  # start is drawn: a new design); the other caches stay (a worker's)

                    for name in (("design", "seek_positions") if before is _BeforeSweep19d
                                 else ("design", "jacobian_ceiling")):  # sweep19d: the ceiling is the same every draw
                        cache._store.pop(name, None)
                with (_Before() if side == "before" else contextlib.nullcontext()):
                    t = time.perf_counter()
                    row = one_run(r.config, r.values, Path(tmp), acc)
                    row["total"] = time.perf_counter() - t
                out[side].append(row)
    res = {side: _medians(rows) for side, rows in out.items()}
    b, a = res["before"], res["after"]
    pairs = [(x, y) for x, y in zip(out["before"], out["after"]) if x["outcome"] not in ("skipped", "infeasible")]

    def saved(get):  # the median over the draws of (before - after) of the same draw
        return float(np.median([get(x) - get(y) for x, y in pairs])) if pairs else float("nan")

    print(f"{'stage':<28}{'before s':>10}{'after s':>10}{'saved s':>10}   (medians; saved: of the paired differences)")
    for s in b[1]:
        print(f"{s:<28}{b[1][s]:>10.4f}{a[1].get(s, float('nan')):>10.4f}"
              f"{saved(lambda r: r['stages'][s]):>10.4f}")
    print(f"{'whole run':<28}{b[3]:>10.4f}{a[3]:>10.4f}{saved(lambda r: r['total']):>10.4f}")
    for p in b[2]:
        print(f"  {p:<26}{b[2][p]:>10.4f}{a[2].get(p, float('nan')):>10.4f}"
              f"{saved(lambda r: r['parts'].get(p, 0.0)):>10.4f}")
    print(json.dumps({side: {"stages_s": {k: round(v, 4) for k, v in m.items()}, "run_s": round(t, 4),
                             "parts_s": {k: round(v, 4) for k, v in pm.items()}}
                      for side, (_, m, pm, t) in res.items()} | {
        "draws_timed": len(a[0]), "loadavg_1m_start": round(load0, 2), "loadavg_1m_end": round(os.getloadavg()[0], 2)}))


def run_ab(pairs: int, before=None) -> None:
    """The bench's 60 s paper run (scripts/bench.py ``time_run``: simulate + summarize on the compiled loop, over
    60 000 x the SCARA C++ floor timed before and after it) ``pairs`` times on each side of ``--before run19``,
    in alternating order: one JSON line with both sides' runs, floors and ratios (``ratio_cpp_run``)."""
    import contextlib
    import sys

    sys.path.insert(0, str(HERE / "scripts"))
    import bench

    load0 = os.getloadavg()[0]
    out = {"before": [], "after": []}
    for i in range(pairs):
        for side in (("before", "after") if i % 2 == 0 else ("after", "before")):
            with ((before or _BeforeRun19)() if side == "before" else contextlib.nullcontext()):
                wall, floor_us = bench.time_run(1, loop="compiled")
            out[side].append({"run_s": round(wall, 4), "floor_cpp_us": round(floor_us, 4),
                              "ratio_cpp_run": round(wall / (0.06 * floor_us), 2)})
    med = {side: {k: float(np.median([r[k] for r in rows])) for k in rows[0]} for side, rows in out.items()}
    print(json.dumps({"paper_run": out, "median": med, "loadavg_1m_start": round(load0, 2),
                      "loadavg_1m_end": round(os.getloadavg()[0], 2)}))


def summary_ab(rounds: int) -> None:
    """The summary of the bench's 60 s paper run (compiled loop) ``rounds`` times on each side of
    ``rfc.monitor.SUMMARY_BATCHED`` (False: main's numpy and array-slice kernels; True: this branch's compiled
    passes), alternating, on the same result (its kept region flags dropped before each): one JSON line with
    the medians (ms), the whole summary's and its parts', and whether both sides' summaries are the same bits."""
    from rfc import cache, config, monitor
    from rfc.results import summarize
    from rfc.setup import build
    from rfc.simulation import simulate

    load0 = os.getloadavg()[0]
    res = simulate(build(config.load(HERE / "rfc" / "experiments" / "paper.toml")))
    parts = {"lyapunov": lambda: monitor.lyapunov(res), "energy_balance": lambda: monitor.energy_balance(res),
             "region_flags": lambda: monitor._region_flags_of(res, len(res.log["t"]))}
    out = {side: {k: [] for k in ("summarize", *parts)} for side in ("before", "after")}
    fps = {}
    for i in range(rounds):
        for side in (("before", "after") if i % 2 == 0 else ("after", "before")):
            monitor.SUMMARY_BATCHED = side == "after"
            try:
                res.derived.pop("region_flags", None)
                t = time.perf_counter()
                summ = summarize(res)
                out[side]["summarize"].append(time.perf_counter() - t)
                fps[side] = cache.fingerprint({k: v for k, v in summ.items() if k != "wall_seconds"})
                for k, f in parts.items():
                    res.derived.pop("region_flags", None)
                    t = time.perf_counter()
                    f()
                    out[side][k].append(time.perf_counter() - t)
            finally:
                monitor.SUMMARY_BATCHED = True
    med = {side: {k: round(float(np.median(v)) * 1e3, 2) for k, v in d.items()} for side, d in out.items()}
    print(json.dumps({"summary_ms": med, "same_bits": fps["before"] == fps["after"], "rounds": rounds,
                      "log_rows": len(res.log["t"]), "loadavg_1m_start": round(load0, 2),
                      "loadavg_1m_end": round(os.getloadavg()[0], 2)}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweep", default=str(HERE / "rfc" / "experiments" / "robustness.toml"))
    ap.add_argument("--draws", type=int, default=6, help="timed draws after the first (default 6)")
    ap.add_argument("--json", action="store_true", help="only the JSON line")
    ap.add_argument("--ab", action="store_true", help="each draw twice: before and after (--before)")
    ap.add_argument("--before", choices=("cache", "run19", "sweep19d"), default="cache",
                    help="what --ab's before side turns off: cache (issue 19 items 3-4: the cache, the native summary), "
                         "run19 (the seek in the kernel, P2 compiled, the log rows kept and scattered) or sweep19d (the "
                         "skip check's design shared with the pre-flight, the seek's tour, cameras and normalisations "
                         "kept)")
    ap.add_argument("--run-ab", type=int, default=0, metavar="PAIRS",
                    help="only the bench's 60 s paper run, PAIRS times before (run19, or --before sweep19d) and after")
    ap.add_argument("--summary-ab", type=int, default=0, metavar="ROUNDS",
                    help="only the 60 s paper run's summary, ROUNDS times before and after (rfc.monitor.SUMMARY_BATCHED)")
    args = ap.parse_args()
    if args.summary_ab:
        summary_ab(args.summary_ab)
        return
    if args.run_ab:
        run_ab(args.run_ab, before=_BeforeSweep19d if args.before == "sweep19d" else None)
        return
    from rfc.sweep import load_spec, plan

    load0 = os.getloadavg()[0]
    runs = plan(load_spec(args.sweep))
    acc: dict = {}
    instrument(acc)
    if args.ab:
        ab(runs, args.draws, acc, before={"run19": _BeforeRun19, "sweep19d": _BeforeSweep19d}.get(args.before))
        return
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        first = one_run(runs[0].config, runs[0].values, Path(tmp), acc)
        first_s = time.perf_counter() - t0
        for r in runs[1:1 + args.draws]:
            t = time.perf_counter()
            out = one_run(r.config, r.values, Path(tmp), acc)
            out["total"] = time.perf_counter() - t
            rows.append(out)
    done = [r for r in rows if r["outcome"] not in ("skipped", "infeasible")]
    stages = list(done[0]["stages"]) if done else []
    med = {s: float(np.median([r["stages"][s] for r in done])) for s in stages}
    parts = sorted({p for r in done for p in r["parts"]})
    pmed = {p: float(np.median([r["parts"].get(p, 0.0) for r in done])) for p in parts}
    total = float(np.median([r["total"] for r in done])) if done else None
    line = {"stages_s": {k: round(v, 4) for k, v in med.items()}, "parts_s": {k: round(v, 4) for k, v in pmed.items()},
            "run_s": round(total, 4) if total else None, "first_run_s": round(first_s, 3),
            "first_outcome": first["outcome"], "draws_timed": len(done),
            "outcomes": [r["outcome"] for r in rows], "loop": done[0].get("loop") if done else None,
            "loadavg_1m_start": round(load0, 2), "loadavg_1m_end": round(os.getloadavg()[0], 2)}
    if not args.json and done:
        print(f"{'stage':<28}{'median s':>10}{'share':>8}")
        for s, v in med.items():
            print(f"{s:<28}{v:>10.4f}{v / total:>8.1%}")
        print(f"{'whole run (median)':<28}{total:>10.4f}")
        print("parts (inclusive, summed over the stages that call them):")
        for p, v in pmed.items():
            print(f"  {p:<26}{v:>10.4f}")
    print(json.dumps(line))


if __name__ == "__main__":
    main()
