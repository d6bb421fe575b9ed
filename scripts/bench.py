#!/usr/bin/env python3
"""Speed of one closed-loop step (camera + controller + plant), and its Pinocchio floor.

Prints one JSON line:
  us_per_step_scara   median wall time of a step of the paper's experiment (µs), over
                      every step of its first 30 s (out of view, entry, tracking)
  floor_us_scara      median time of only the Pinocchio calls such a step makes (µs), timed
                      in blocks of 500 after every 500 steps at the state the loop reached,
                      so that step and floor span the same seconds of the machine
  ratio_scara         us_per_step_scara / floor_us_scara (target <= 4)
  us_per_step_arm6, floor_us_arm6, ratio_arm6: the same for the UR5 example
                      (rfc/experiments/ur5.toml)
  floor_cpp_us_scara, floor_cpp_us_arm6  the same seven calls made from C++ (rfc.native's
                      floor_block, steady_clock inside C++, on the wheel's libpinocchio_default),
                      timed in the same blocks, right after each Python floor block (None when
                      rfc.native is unavailable)
  step_us_markers_arm6, floor_us_markers_arm6, ratio_markers_arm6  the UR5 3-marker step of
                      rfc/experiments/ur5_markers.toml (rfc.simulation.MarkerLoop: the markers' states, each
                      marker's camera, the compiled stacked law rfc.law_m, the plant; from outside the view) over
                      the Python floor of its own Pinocchio calls (the true flange's Jacobian, ABA, the
                      controller's flange Jacobian, two regressors), timed interleaved as the ratios above
                      (issue 18's target <= 4); _in_view, _out_of_view: the medians over those steps
  us_per_step_compiled_scara, us_per_step_compiled_arm6  the compiled loop's step (rfc.compiled,
                      sim.loop = "compiled"; logging included): the kernel runs blocks of 500 steps, a
                      block's wall time / 500, median over the whole blocks it ran (the seek's steps
                      included; a block cut by a guided shift is not counted: compiled_blocks_*); floor_cpp_us_* is then the C++
                      floor timed after each of those blocks at the state reached
  ratio_cpp_scara, ratio_cpp_arm6  us_per_step_compiled_* / floor_cpp_us_* (issue 19's target <= 3);
                      without rfc.native: today's Python step over its C++ floor
  ratio_cpp_*_python_step, floor_cpp_us_*_python_step  today's Python-driven step over the C++ floor
                      timed interleaved with it (the ratio_cpp_* of the bench lines before the compiled loop)
plus the out-of-view and in-view medians of each, and floor_us_*_standalone: the floor
timed once after the loop (20 000 calls at q0; how the floor was timed before 2026-12-16).
Logging is not part of a step. And the whole-run and sweep figures (docs/performance.md):
  run_wall_s          median wall time of rfc.simulation.simulate + rfc.results.summarize
                      for the paper's 60 s run (the build is not timed; one 1 s run before
                      loads numba's cache of every kernel, as a sweep worker's first run does)
  floor_run_s         60 000 x the SCARA floor per step, timed in blocks of 10 000 before
                      and after each timed run: the Pinocchio floor of those 60 000 steps
  ratio_run           run_wall_s / floor_run_s (target <= 6)
  run_wall_s_compiled, floor_cpp_run_s, ratio_cpp_run  the same 60 s run (simulate + summarize) with
                      sim.loop = "compiled", over 60 000 x the SCARA C++ floor timed in blocks before
                      and after it (issue 19's target <= 4)
  sweep_runs_per_min_2w  robustness-set draws (rfc/experiments/robustness.toml: the paper's SCARA and
                      task, the truth and the start drawn; 60 s runs, whole: design, pre-flight, run,
                      summary, table row) per minute of a sweep on a 2-worker LocalCluster
                      (rfc.sweep.run_sweep; each cluster is started and warmed before its clock starts)
  sweep_runs_per_min_1w  the same on 1 worker: one sweep of 40 draws on 2 workers (sweep_runs) between
                      the two halves of the same 40 draws on 1 (sweep_runs_1w = 40: draws 0-19, then
                      20-39 in the same folder, run_sweep's limit), so that both see the same drift of a
                      shared machine, run the same draws, and pay the same fixed cost of a sweep (plan,
                      folder, table) per run a worker runs: one sweep of 20 runs a worker on 2 workers,
                      two of 20 on 1; all after an untimed warm-up sweep (2 draws, seed 998, 1 worker;
                      its wall time is sweep_warmup_s), so that the first timed sweep does not pay the
                      driver's first-sweep costs alone
  scaling_2w          sweep_runs_per_min_2w / (2 x sweep_runs_per_min_1w) (target >= 0.85)
  ratio_cpp_sweep_run  the median sweep run's own wall time on 2 workers (run_wall_s column: what the
                      worker spent on the run, design to table row; skipped draws, which stop before the
                      run, left out) over 60 000 x floor_cpp_us_scara_sweep, the SCARA's C++ floor timed in
                      the driver before and after each sweep (issue 19's target <= 6);
                      ratio_cpp_sweep_run_1w the same on 1 worker; sweep_run_s_ran_* those medians (s)
  sweep_skipped, sweep_loops  skipped draws of the 2-worker sweep; which loops ran the runs
  sweep_busy_1w, sweep_busy_2w  sum of the runs' own wall times (run_wall_s column) /
                      (workers x the sweeps' wall time): 1 means no time lost in the
                      engine; a run's own time grows when the cores are shared
  sweep_run_s_1w, sweep_run_s_2w  median of a run's own wall time on 1 and on 2 workers, skipped
                      draws included (scaling_2w ~ busy_2w / busy_1w x run_s_1w / run_s_2w)
  loadavg_1m_start/end  the 1-minute load average before and after (other processes
                      on a shared machine lower every figure, scaling_2w most)

    .venv/bin/python scripts/bench.py [--seconds 30] [--quick]
    .venv/bin/python scripts/bench.py --monitor   # old vs new mass_matrix in the monitor
    .venv/bin/python scripts/bench.py --stages    # each call of the SCARA's step timed on its own
    .venv/bin/python scripts/bench.py --markers-only [--seconds 10]   # only the 3-marker UR5 step

--quick: 10 s of steps per robot, one timed run, 8 sweep draws on 2 workers (4 + 4 on 1)
instead of 40 (10 + 10).
    .venv/bin/python scripts/bench.py --sweep-only [--quick]   # only the sweep figures
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

from rfc import config
from rfc.experiments import PAPER_TOML
from rfc.setup import build
from rfc.simulation import ClosedLoop

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _floor_calls(setup) -> tuple:
    """The objects of the floor's Pinocchio calls (:func:`time_floor_block`), on their own Data."""
    pm, km = setup.plant.model, setup.known.model
    return (pm, pm.createData(), km, km.createData(), setup.plant.flange_id, setup.known.flange_id,
            np.random.default_rng(0).normal(size=setup.known.nv))


def time_floor_block(objs: tuple, q, v, tau, reps: int, out: np.ndarray) -> None:
    """``reps`` timed repetitions into ``out`` (ns) of the Pinocchio calls one step makes at
    (q, v, τ): the plant's tip state and ABA, the controller's flange Jacobian and two regressors."""
    pm, pd, km, kd, tip, fl, a = objs
    fk, ufp, gfv, aba = pin.forwardKinematics, pin.updateFramePlacement, pin.getFrameVelocity, pin.aba
    cfj, reg = pin.computeFrameJacobian, pin.computeJointTorqueRegressor
    clock = time.perf_counter_ns
    for k in range(reps):
        t0 = clock()
        fk(pm, pd, q, v)
        ufp(pm, pd, tip)
        gfv(pm, pd, tip, LWA)
        aba(pm, pd, q, v, tau)
        cfj(km, kd, q, fl, LWA)
        reg(km, kd, q, v, a)
        reg(km, kd, q, v, a)
        out[k] = clock() - t0


def _cpp_floor_calls(setup, objs: tuple) -> tuple | None:
    """The C++ floor's handles (rfc.native: copies of the plant's and the known model), frame
    ids and the regressor's acceleration ``a`` of ``objs``; None when rfc.native is unavailable."""
    from rfc import native

    if not native.available():
        return None
    return (native.NativeModel(setup.plant.model), native.NativeModel(setup.known.model),
            setup.plant.flange_id, setup.known.flange_id, objs[-1])


def time_cpp_floor_block(cpp: tuple, q, v, tau, reps: int, out: np.ndarray) -> None:
    """:func:`time_floor_block`'s seven calls made from C++, timed there (ns into ``out``)."""
    from rfc import native

    pm, km, tip, fl, a = cpp
    native.floor_block(pm, km, tip, fl, q, v, tau, a, reps, out)


def time_loop(cfg_path: Path, seconds: float, block: int = 500) -> dict:
    """Median wall time of a step over the first ``seconds`` of the run, and its floor.

    The floor is timed in blocks of ``block`` repetitions, one after each ``block`` steps,
    at the state the loop has reached: both medians span the same seconds of the same
    machine (a shared VM's speed drifts by 2x over seconds; a floor timed once, after the
    loop, is kept as ``floor_standalone`` for comparison with bench lines before 2026-12-16)."""
    setup = build(config.load(cfg_path))
    loop = ClosedLoop(setup)
    for _ in range(50):  # compile and warm up
        loop.step()
    loop.reset()
    calls = _floor_calls(setup)
    cpp = _cpp_floor_calls(setup, calls)
    steps = int(round(seconds / loop.dt))
    times = np.empty(steps)
    floor = np.empty(steps)
    floor_cpp = np.empty(steps)
    seen = np.zeros(steps, dtype=bool)
    clock = time.perf_counter_ns
    control, advance, rec, iseen = loop.control_fast, loop.advance, loop.record, loop.layout["seen"][0]
    for b in range(0, steps, block):
        e = min(b + block, steps)
        for k in range(b, e):  # what rfc.simulation.simulate runs per step, less the logging
            t0 = clock()
            advance(control()[2])
            times[k] = clock() - t0
            seen[k] = rec[iseen] > 0
        state = (loop.q.copy(), loop.v.copy(), loop._tau.copy())
        time_floor_block(calls, *state, e - b, floor[b:e])
        if cpp is not None:  # the same calls from C++, at the same state, in the same seconds
            time_cpp_floor_block(cpp, *state, e - b, floor_cpp[b:e])
    us = times / 1e3
    return {"median": float(np.median(us)),
            "floor": float(np.median(floor) / 1e3),
            "floor_cpp": float(np.median(floor_cpp) / 1e3) if cpp is not None else None,
            "floor_standalone": time_floor(setup),
            "out_of_view": float(np.median(us[~seen])) if (~seen).any() else None,
            "in_view": float(np.median(us[seen])) if seen.any() else None,
            "setup": setup}


def time_markers_floor_block(objs: tuple, q, v, tau, reps: int, out: np.ndarray) -> None:
    """``reps`` timed repetitions into ``out`` (ns) of the Pinocchio calls one step of the markers loop makes at
    (q, v, τ) (rfc.simulation.MarkerLoop): the true flange's Jacobian and pose (the markers' states), the plant's
    ABA, the controller's flange Jacobian and its two regressors."""
    pm, pd, km, kd, pfl, fl, a = objs
    aba, cfj, reg = pin.aba, pin.computeFrameJacobian, pin.computeJointTorqueRegressor
    clock = time.perf_counter_ns
    for k in range(reps):
        t0 = clock()
        cfj(pm, pd, q, pfl, LWA)
        aba(pm, pd, q, v, tau)
        cfj(km, kd, q, fl, LWA)
        reg(km, kd, q, v, a)
        reg(km, kd, q, v, a)
        out[k] = clock() - t0


def time_markers(cfg_path: Path, seconds: float, block: int = 500) -> dict:
    """The m-marker step (rfc.simulation.MarkerLoop: the markers' states, the camera of each marker, the compiled
    stacked law rfc.law_m, the plant) over the first ``seconds`` of ``cfg_path``, and the Python floor of its own
    Pinocchio calls (:func:`time_markers_floor_block`), timed in blocks of ``block`` after every ``block`` steps at
    the state reached, as :func:`time_loop` does for one point."""
    from rfc.simulation import MarkerLoop

    setup = build(config.load(cfg_path))
    loop = MarkerLoop(setup)
    for _ in range(50):  # compile (or load the cache) and warm up
        loop.step()
    loop.reset()
    pm, km = setup.plant.model, setup.known.model
    calls = (pm, pm.createData(), km, km.createData(), setup.plant.flange_id, setup.known.flange_id,
             np.random.default_rng(0).normal(size=setup.known.nv))
    steps = int(round(seconds / loop.dt))
    times, floor, seen = np.empty(steps), np.empty(steps), np.zeros(steps, dtype=bool)
    clock = time.perf_counter_ns
    control, advance, rec, iseen = loop.control_fast, loop.advance, loop.record, loop.layout["seen"][0]
    for b in range(0, steps, block):
        e = min(b + block, steps)
        for k in range(b, e):  # what rfc.simulation.simulate runs per step, less the logging
            t0 = clock()
            advance(control()[2])
            times[k] = clock() - t0
            seen[k] = rec[iseen] > 0
        time_markers_floor_block(calls, loop.q.copy(), loop.v.copy(), loop._view["tau"].copy(), e - b, floor[b:e])
    us = times / 1e3
    return {"median": float(np.median(us)), "floor": float(np.median(floor) / 1e3),
            "in_view": float(np.median(us[seen])) if seen.any() else None,
            "out_of_view": float(np.median(us[~seen])) if (~seen).any() else None,
            "kernel": setup.controller.uses_kernel()}


def time_compiled(cfg_path: Path, seconds: float, block: int = 500) -> dict | None:
    """The compiled loop (rfc.compiled, ``sim.loop = "compiled"``) over the first ``seconds`` of the run:
    the kernel runs blocks of ``block`` steps (logging every step, as a run does) and after each block the
    C++ floor is timed ``block`` times at the state reached, as :func:`time_loop` does for the Python step.
    A block's step time is its wall time / its steps (the kernel has no Python between steps to time one
    alone); the medians are over the blocks the kernel ran (the seek's steps run on the Python loop and
    are not counted). None when rfc.native is unavailable."""
    from rfc import compiled

    if not compiled.available():
        return None
    cfg = config.load(cfg_path)
    cfg["sim"]["loop"] = "compiled"
    compiled.bench_run(build(cfg), 0.1, block, None)  # compile the kernel once (not timed)
    setup = build(cfg)
    cpp = _cpp_floor_calls(setup, _floor_calls(setup))
    clock = time.perf_counter_ns
    per_step, floor = [], []
    out = np.empty(block)
    box = {}

    def between(k0, k):
        t1 = clock()
        if k - k0 == block and "t0" in box and box["k"] == k0:  # a whole block, run by the kernel alone
            per_step.append((t1 - box["t0"]) / block / 1e3)
            loop = box["loop"]
            time_cpp_floor_block(cpp, loop.q.copy(), loop.v.copy(), loop._tau.copy(), block, out)
            floor.append(float(np.median(out)) / 1e3)
        box["k"] = k
        box["t0"] = clock()

    from rfc.simulation import ClosedLoop

    orig_init = ClosedLoop.__init__

    def init(self, *a, **kw):  # keep the loop bench_run makes, to read its state in between()
        orig_init(self, *a, **kw)
        box["loop"] = self

    ClosedLoop.__init__ = init
    try:
        box["t0"], box["k"] = clock(), 0
        _, k, error = compiled.bench_run(setup, seconds, block, between)
    finally:
        ClosedLoop.__init__ = orig_init
    if not per_step:
        return None
    return {"median": float(np.median(per_step)), "floor_cpp": float(np.median(floor)), "blocks": len(per_step)}


def time_floor(setup, reps: int = 20000) -> float:
    """The floor's calls ``reps`` times in a row at q0 and a random v, τ (the floor of the
    bench lines before 2026-12-16, timed once after the loop)."""
    rng = np.random.default_rng(0)
    v = rng.normal(size=setup.known.nv) * 0.1
    tau = rng.normal(size=setup.known.nv)
    out = np.empty(reps)
    time_floor_block(_floor_calls(setup), setup.q0.copy(), v, tau, reps, out)
    return float(np.median(out) / 1e3)


def time_run(repeats: int, floor_reps: int = 10000, loop: str = "python") -> tuple[float, float]:
    """Median wall time (s) of simulate + summarize for the paper's 60 s run, and the median
    floor per step (µs) timed in blocks of ``floor_reps`` before and after each timed run (the
    floor of the seconds the runs took). ``loop``: ``sim.loop``; with "compiled" the floor is the C++
    floor (rfc.native) and the first, untimed, run compiles the kernel."""
    from rfc.results import summarize
    from rfc.simulation import simulate

    cfg = config.load(PAPER_TOML)
    cfg["sim"]["loop"] = loop
    summarize(simulate(build(cfg), duration=1.0))  # load numba's cache of every kernel once, as a sweep worker does
    if loop == "compiled":  # the paper's seek runs its first 2 s on the Python loop: load the compiled kernel too
        summarize(simulate(build(dict(cfg, cartesian=dict(cfg["cartesian"], seek=False))), duration=0.1))
    times = []
    floors = []
    out = np.empty(floor_reps)
    rng = np.random.default_rng(0)
    for _ in range(repeats):
        setup = build(cfg)
        calls = _floor_calls(setup)
        cpp = _cpp_floor_calls(setup, calls) if loop == "compiled" else None

        def timed_floor():
            if cpp is not None:
                time_cpp_floor_block(cpp, setup.q0.copy(), v, tau, floor_reps, out)
            else:
                time_floor_block(calls, setup.q0.copy(), v, tau, floor_reps, out)
            floors.append(out.copy())

        v, tau = rng.normal(size=setup.known.nv) * 0.1, rng.normal(size=setup.known.nv)
        timed_floor()
        t0 = time.perf_counter()
        result = simulate(setup)
        summarize(result)
        times.append(time.perf_counter() - t0)
        assert result.loop == loop, (result.loop, loop)
        timed_floor()
    return float(np.median(times)), float(np.median(np.concatenate(floors)) / 1e3)


ROBUSTNESS_TOML = PAPER_TOML.with_name("robustness.toml")


def robustness_spec(draws: int, seed: int, name: str):
    """The robustness set (rfc/experiments/robustness.toml: the paper's SCARA and task, the truth and the
    start drawn) with ``draws`` draws from ``seed``: draw d is the same for every ``draws`` >= d + 1."""
    import re

    from rfc.sweep import loads_spec

    text = ROBUSTNESS_TOML.read_text()
    text = re.sub(r"(?m)^draws = \d+", f"draws = {int(draws)}", text)
    text = re.sub(r"(?m)^seed = \d+", f"seed = {int(seed)}", text)
    return loads_spec(text, folder=ROBUSTNESS_TOML.parent, name=name)


def _warm_worker() -> None:
    """On a worker, before the clock: import rfc and run robustness draws for 5 s each (past the seek's
    first 2 s, so the compiled loop's kernel loads too) until one is not skipped: numba's cache,
    rfc.native, Pinocchio's first calls. Its draws (seed 999) are none of the timed sweeps'."""
    from rfc.experiments import with_changes
    from rfc.sweep import plan, run_one

    for run in plan(robustness_spec(8, 999, "warm")):
        cfg = with_changes(run.config, {"sim": {"duration": 5.0}})
        cfg["_source"] = run.config.get("_source", "")
        if run_one(cfg)["outcome"] != "skipped":
            return


def sweep_throughput(runs: int, workers: int, seed: int, out: Path | None = None,
                     limit: int | None = None) -> tuple[float, list[dict]]:
    """One sweep of ``runs`` robustness draws (:func:`robustness_spec`: the whole sweep run, design,
    pre-flight, run, summary, table row) on a LocalCluster of ``workers`` processes, started and warmed
    before the clock starts (the sweep itself is timed: plan, tasks, parts, table): its wall time (s) and,
    per run, its own wall time (``run_wall_s``, what the worker spent on it), outcome and loop.
    ``out``: the sweep's folder (default: a fresh one), ``limit``: run only the first ``limit`` draws not
    finished there (``rfc.sweep.run_sweep``'s; a second call on the same folder runs the next ones)."""
    import contextlib

    from distributed import Client

    from rfc.sweep import local_cluster, plan, read_table, run_sweep

    spec = robustness_spec(runs, seed, f"bench{workers}w")
    assert len(plan(spec)) == runs
    n = runs if limit is None else limit
    cluster = local_cluster(workers)  # as `rfc sweep --workers N` starts it
    try:
        with Client(cluster) as client:
            client.run(_warm_worker)
        with (tempfile.TemporaryDirectory() if out is None else contextlib.nullcontext(None)) as tmp:
            folder = Path(tmp) / "sweep" if out is None else out
            before = set(read_table(folder)["key"]) if (folder / "parts").is_dir() else set()
            t0 = time.perf_counter()
            c = run_sweep(spec, folder, scheduler=cluster.scheduler_address, keep_logs="none",
                          progress=False, figures=False, limit=limit)
            wall = time.perf_counter() - t0
            table = read_table(folder)
            table = table[~table["key"].isin(before)]  # this call's runs only
            rows = [{"run_wall_s": float(w), "outcome": str(o), "loop": (str(lp) if lp == lp else None)}
                    for w, o, lp in zip(table["run_wall_s"], table["outcome"],
                                        table["loop"] if "loop" in table else [None] * len(table))]
    finally:
        cluster.close()
    assert c["computed"] == n == len(rows) and c["failed"] == 0, c
    return wall, rows


def sweep_scaling(runs_2w: int, floor_reps: int = 10000) -> dict:
    """One sweep of ``runs_2w`` robustness draws on 2 workers between the two halves of the same draws on
    1 (1w, 2w, 1w: both sides see the same drift of a shared machine, and the 2-worker sweep is one sweep,
    as `rfc sweep --workers 2` runs it; the 1-worker side runs the same draws, the first half in one sweep,
    the second in another in the same folder, so that each side pays one sweep's fixed cost per runs_2w / 2
    runs a worker, 2 on 1 worker and 1 on 2: until 2026-12-20 it ran two sweeps of a quarter, the first
    quarter twice, and paid twice the fixed cost per run, which put scaling_2w above 1): runs
    per minute on each, scaling_2w, busy fractions, median run times; and the SCARA's C++ floor timed in
    this process before and after each sweep (while the workers wait), for ratio_cpp_sweep_run: the
    median whole sweep run on 2 workers (skipped draws left out: they stop before the run) over
    60 000 x that floor."""
    import pandas  # noqa: F401 - the driver's first sweep would import these inside its clock
    import pyarrow.parquet  # noqa: F401

    setup = build(config.load(PAPER_TOML))
    cpp = _cpp_floor_calls(setup, _floor_calls(setup))
    rng = np.random.default_rng(0)
    v, tau = rng.normal(size=setup.known.nv) * 0.1, rng.normal(size=setup.known.nv)
    out, floors = np.empty(floor_reps), []

    def timed_floor():
        if cpp is not None:
            time_cpp_floor_block(cpp, setup.q0.copy(), v, tau, floor_reps, out)
            floors.append(out.copy())

    half = max(1, runs_2w // 2)
    order = ((1, half), (2, None), (1, runs_2w - half))  # (workers, limit): the 1-worker side's halves
    wall = {1: 0.0, 2: 0.0}
    rows: dict[int, list[dict]] = {1: [], 2: []}
    # an untimed warm-up sweep first (2 draws of another seed, on 1 worker): what the driver process pays at its
    # first sweep (the engine's imports and first tasks, the table's writer) would otherwise fall on the first
    # timed sweep, the 1-worker one, and flatter scaling_2w; every timed sweep then starts on a warm driver, and
    # each cluster's workers are warmed alike (_warm_worker) before its clock starts
    t_warm = time.perf_counter()
    sweep_throughput(2, 1, seed=998)
    t_warm = time.perf_counter() - t_warm
    with tempfile.TemporaryDirectory() as tmp1:
        for workers, limit in order:
            timed_floor()
            w, r = sweep_throughput(runs_2w, workers, seed=7, out=Path(tmp1) / "sweep" if workers == 1 else None,
                                    limit=limit)
            wall[workers] += w
            rows[workers] += r
    timed_floor()
    run_s = {w: [r["run_wall_s"] for r in rows[w]] for w in (1, 2)}
    ran = {w: [r["run_wall_s"] for r in rows[w] if r["outcome"] != "skipped"] for w in (1, 2)}
    per_min = {w: len(run_s[w]) / wall[w] * 60.0 for w in (1, 2)}
    floor_us = float(np.median(np.concatenate(floors)) / 1e3) if floors else None
    med = {w: float(np.median(ran[w])) if ran[w] else None for w in (1, 2)}
    ratio = (lambda w: med[w] / (60000 * floor_us / 1e6) if floor_us and med[w] else None)
    loops = sorted({str(r["loop"]) for w in (1, 2) for r in rows[w] if r["outcome"] != "skipped"})
    return {"sweep_warmup_s": round(t_warm, 2),
            "sweep_runs_per_min_2w": round(per_min[2], 2),
            "sweep_runs_per_min_1w": round(per_min[1], 2),
            "scaling_2w": round(per_min[2] / (2 * per_min[1]), 3),
            "ratio_cpp_sweep_run": _r(ratio(2), 2),
            "ratio_cpp_sweep_run_1w": _r(ratio(1), 2),
            "floor_cpp_us_scara_sweep": _r(floor_us, 3),
            "sweep_run_s_ran_2w": _r(med[2], 3),
            "sweep_run_s_ran_1w": _r(med[1], 3),
            "sweep_busy_1w": round(sum(run_s[1]) / wall[1], 3),
            "sweep_busy_2w": round(sum(run_s[2]) / (2 * wall[2]), 3),
            "sweep_run_s_1w": round(float(np.median(run_s[1])), 3),
            "sweep_run_s_2w": round(float(np.median(run_s[2])), 3),
            "sweep_runs_1w": len(run_s[1]),
            "sweep_runs": len(run_s[2]),
            "sweep_skipped": sum(r["outcome"] == "skipped" for r in rows[2]),
            "sweep_loops": loops}


def stages(cfg_path: Path, seconds: float) -> dict:
    """Where a step's time goes: the loop of ClosedLoop's fused path with each call timed on
    its own (µs medians over all steps, and over 2 s windows): the plant's tip state (3
    Pinocchio calls and 2 conversions), the flange Jacobian and pose, the camera + pre kernel,
    the controller's finisher (seek check, 2 regressors, post kernel), ABA, the Euler kernel."""
    from rfc.simulation import _euler, _sense_and_pre

    setup = build(config.load(cfg_path))
    loop = ClosedLoop(setup)
    for _ in range(50):
        loop.step()
    loop.reset()
    c, sensor, plant = loop.controller, loop.sensor, loop.plant
    P, I, S, km, kd, fid, oMf = c.kernel_inputs()
    finish = c.finisher()
    pm, pd, tid = plant.model, plant.data, plant.tip_id
    tip = pd.oMf[tid]  # a live reference into the plant's data
    Cc, st = sensor.kernel_arrays()
    why_buf = np.zeros(2)
    q, v, m, zero4, p_buf = loop._q, loop._v, loop._m, loop._zero4, loop._p
    fk, ufp, gfv, cfj, aba = pin.forwardKinematics, pin.updateFramePlacement, pin.getFrameVelocity, \
        pin.computeFrameJacobian, pin.aba
    dt, vmax = loop.dt, loop.max_speed
    clock = time.perf_counter_ns
    steps = int(round(seconds / dt))
    T = np.empty((steps, 6))
    for k in range(steps):
        t = k * dt
        t0 = clock()
        fk(pm, pd, q, v)
        ufp(pm, pd, tid)
        pv = gfv(pm, pd, tid, LWA).linear
        p = tip.translation
        t1 = clock()
        J6 = cfj(km, kd, q, fid, LWA)
        H = oMf.homogeneous
        t2 = clock()
        code = _sense_and_pre(Cc, st, sensor.noise_block, t, p, pv, m, zero4, p_buf, why_buf, P, I, S, v, J6, H)
        if 3 <= code < 8:
            raise SystemExit("--stages needs a run without camera noise")
        seen = code & 7
        if seen == 2:
            sensor.delivered(m)
        t3 = clock()
        tau = finish(t, q, v, seen, code >> 3)
        t4 = clock()
        a = aba(pm, pd, q, v, tau)
        t5 = clock()
        _euler(q, v, a, dt, vmax)
        t6 = clock()
        T[k] = (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5)
    names = ("tip_state", "flange_jacobian", "camera_and_pre", "finisher", "aba", "euler")
    us = T / 1e3
    out = {n: round(float(np.median(us[:, i])), 2) for i, n in enumerate(names)}
    out["sum"] = round(float(np.median(us, axis=0).sum()), 2)
    w = int(round(2.0 / dt))
    out["per_2s"] = [[round(float(x), 1) for x in np.median(us[i:i + w], axis=0)] for i in range(0, steps - w + 1, w)]
    return out


def _mass_matrix_before(self, q):
    """RobotModel.mass_matrix as it was before docs/performance.md's change (two np.triu)."""
    M = pin.crba(self.model, self._data, q)
    return np.triu(M) + np.triu(M, 1).T


def monitor_before_after(repeats: int = 3) -> dict:
    """The Lyapunov monitor with the old and the new mass_matrix, alternated in one process
    (so both see the same machine load): medians of a call, of lyapunov() and summarize()
    over the paper's 60 s run."""
    from rfc.monitor import lyapunov
    from rfc.results import summarize
    from rfc.robot import RobotModel
    from rfc.simulation import simulate

    new = RobotModel.mass_matrix
    setup = build(config.load(PAPER_TOML))
    result = simulate(setup)
    q = result.log["q"][100]
    out = {n: {"mass_matrix_us": [], "lyapunov_s": [], "summarize_s": []} for n in ("before", "after")}
    try:
        for _ in range(repeats):
            for name, f in (("before", _mass_matrix_before), ("after", new)):
                RobotModel.mass_matrix = f
                t0 = time.perf_counter()
                for _ in range(20000):
                    setup.plant.mass_matrix(q)
                out[name]["mass_matrix_us"].append((time.perf_counter() - t0) / 20000 * 1e6)
                t0 = time.perf_counter()
                lyapunov(result)
                out[name]["lyapunov_s"].append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                summarize(result)
                out[name]["summarize_s"].append(time.perf_counter() - t0)
    finally:
        RobotModel.mass_matrix = new
    return {f"{k}_{n}": round(float(np.median(v)), 3) for n, d in out.items() for k, v in d.items()}


def _markers_keys(mk: dict) -> dict:
    return {"step_us_markers_arm6": round(mk["median"], 2), "floor_us_markers_arm6": round(mk["floor"], 2),
            "ratio_markers_arm6": round(mk["median"] / mk["floor"], 2),
            "step_us_markers_arm6_in_view": _r(mk["in_view"], 2),
            "step_us_markers_arm6_out_of_view": _r(mk["out_of_view"], 2)}


def _r(x: float | None, n: int) -> float | None:
    return None if x is None else round(x, n)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=None, help="simulated seconds timed per robot (30; 10 --quick)")
    ap.add_argument("--quick", action="store_true", help="fewer runs: 10 s of steps, 1 timed run, 8 + 8 sweep runs")
    ap.add_argument("--stages", action="store_true",
                    help="only where a step's time goes: each call of the SCARA's step timed on its own")
    ap.add_argument("--sweep-only", action="store_true",
                    help="only the sweep figures (runs per minute, scaling_2w, ratio_cpp_sweep_run)")
    ap.add_argument("--markers-only", action="store_true",
                    help="only the 3-marker UR5 step (ratio_markers_arm6, rfc/experiments/ur5_markers.toml)")
    ap.add_argument("--monitor", action="store_true",
                    help="only the Lyapunov monitor with the old and the new mass_matrix (docs/performance.md)")
    args = ap.parse_args()
    if args.stages:
        print(json.dumps(stages(PAPER_TOML, args.seconds or 10.0)))
        return
    if args.monitor:
        load = os.getloadavg()[0]
        print(json.dumps({**monitor_before_after(), "loadavg_1m_start": round(load, 2),
                          "loadavg_1m_end": round(os.getloadavg()[0], 2)}))
        return
    seconds = args.seconds if args.seconds is not None else (10.0 if args.quick else 30.0)
    sweep_runs = 8 if args.quick else 40
    here = Path(__file__).resolve().parents[1]
    markers_toml = here / "rfc" / "experiments" / "ur5_markers.toml"
    if args.markers_only:
        load = os.getloadavg()[0]
        mk = time_markers(markers_toml, seconds)
        print(json.dumps({**_markers_keys(mk), "seconds_timed": seconds, "loadavg_1m_start": round(load, 2),
                          "loadavg_1m_end": round(os.getloadavg()[0], 2), "cores": os.cpu_count()}))
        return
    if args.sweep_only:
        load = os.getloadavg()[0]
        print(json.dumps({**sweep_scaling(sweep_runs), "quick": bool(args.quick), "loadavg_1m_start": round(load, 2),
                          "loadavg_1m_end": round(os.getloadavg()[0], 2), "cores": os.cpu_count()}))
        return
    load_start = os.getloadavg()[0]  # the machine may be shared: say how busy it was
    scara = time_loop(PAPER_TOML, seconds)
    arm6 = time_loop(here / "rfc" / "experiments" / "ur5.toml", seconds)
    markers = time_markers(markers_toml, seconds)
    scara_c = time_compiled(PAPER_TOML, seconds)
    arm6_c = time_compiled(here / "rfc" / "experiments" / "ur5.toml", seconds)
    run_wall, floor_run = time_run(1 if args.quick else 3)
    from rfc import compiled

    run_c = time_run(1 if args.quick else 3, loop="compiled") if compiled.available() else None
    sweep = sweep_scaling(sweep_runs)
    print(json.dumps({
        "us_per_step_scara": round(scara["median"], 2),
        "floor_us_scara": round(scara["floor"], 2),
        "us_per_step_arm6": round(arm6["median"], 2),
        "floor_us_arm6": round(arm6["floor"], 2),
        "ratio_scara": round(scara["median"] / scara["floor"], 2),
        "ratio_arm6": round(arm6["median"] / arm6["floor"], 2),
        **_markers_keys(markers),
        "floor_cpp_us_scara": _r(scara_c["floor_cpp"] if scara_c else scara["floor_cpp"], 3),
        "floor_cpp_us_arm6": _r(arm6_c["floor_cpp"] if arm6_c else arm6["floor_cpp"], 3),
        "us_per_step_compiled_scara": _r(scara_c["median"] if scara_c else None, 2),
        "us_per_step_compiled_arm6": _r(arm6_c["median"] if arm6_c else None, 2),
        "ratio_cpp_scara": _r(scara_c["median"] / scara_c["floor_cpp"] if scara_c else
                              (scara["median"] / scara["floor_cpp"] if scara["floor_cpp"] else None), 2),
        "ratio_cpp_arm6": _r(arm6_c["median"] / arm6_c["floor_cpp"] if arm6_c else
                             (arm6["median"] / arm6["floor_cpp"] if arm6["floor_cpp"] else None), 2),
        "compiled_blocks_scara": scara_c["blocks"] if scara_c else 0,
        "compiled_blocks_arm6": arm6_c["blocks"] if arm6_c else 0,
        "floor_cpp_us_scara_python_step": _r(scara["floor_cpp"], 3),
        "floor_cpp_us_arm6_python_step": _r(arm6["floor_cpp"], 3),
        "ratio_cpp_scara_python_step": _r(scara["median"] / scara["floor_cpp"] if scara["floor_cpp"] else None, 2),
        "ratio_cpp_arm6_python_step": _r(arm6["median"] / arm6["floor_cpp"] if arm6["floor_cpp"] else None, 2),
        "us_per_step_scara_out_of_view": round(scara["out_of_view"], 2) if scara["out_of_view"] else None,
        "us_per_step_scara_in_view": round(scara["in_view"], 2) if scara["in_view"] else None,
        "us_per_step_arm6_in_view": round(arm6["in_view"], 2) if arm6["in_view"] else None,
        "floor_us_scara_standalone": round(scara["floor_standalone"], 2),
        "floor_us_arm6_standalone": round(arm6["floor_standalone"], 2),
        "run_wall_s": round(run_wall, 3),
        "floor_run_s": round(60000 * floor_run / 1e6, 3),
        "ratio_run": round(run_wall / (60000 * floor_run / 1e6), 2),
        "run_wall_s_compiled": _r(run_c[0] if run_c else None, 3),
        "floor_cpp_run_s": _r(60000 * run_c[1] / 1e6 if run_c else None, 3),
        "ratio_cpp_run": _r(run_c[0] / (60000 * run_c[1] / 1e6) if run_c else None, 2),
        **sweep,
        "seconds_timed": seconds,
        "quick": bool(args.quick),
        "loadavg_1m_start": round(load_start, 2),
        "loadavg_1m_end": round(os.getloadavg()[0], 2),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "pinocchio": pin.__version__,
    }))


if __name__ == "__main__":
    main()
