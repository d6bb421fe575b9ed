#!/usr/bin/env python3
"""Speed of one closed-loop step (camera + controller + plant), and its Pinocchio floor.

Prints one JSON line:
  us_per_step_scara   median wall time of a step of the paper's experiment (µs), over
                      every step of its first 30 s (out of view, entry, tracking)
  floor_us_scara      median time of only the Pinocchio calls such a step makes (µs)
  us_per_step_arm6, floor_us_arm6: the same for the UR5 example (rfc/experiments/ur5.toml)
plus the out-of-view and in-view medians of each. Logging is not part of a step.
And the whole-run and sweep figures (docs/performance.md):
  run_wall_s          median wall time of rfc.simulation.simulate + rfc.results.summarize
                      for the paper's 60 s run (the build is not timed; one 1 s run before
                      loads numba's cache of every kernel, as a sweep worker's first run does)
  floor_run_s         60 000 x floor_us_scara: the Pinocchio floor of those 60 000 steps
  sweep_runs_per_min_2w  paper-size (60 s) runs per minute of a sweep on a 2-worker
                      LocalCluster (rfc.sweep.run_sweep; the cluster is started and
                      warmed before the clock starts)
  sweep_runs_per_min_1w  the same sweep on 1 worker, in the same bench run
  scaling_2w          sweep_runs_per_min_2w / (2 x sweep_runs_per_min_1w)
  sweep_busy_1w, sweep_busy_2w  sum of the runs' own wall times (run_wall_s column) /
                      (workers x the sweep's wall time): 1 means no time lost in the
                      engine; a run's own time grows when the cores are shared
  sweep_run_s_1w, sweep_run_s_2w  median of a run's own wall time on 1 and on 2 workers
                      (scaling_2w ~ busy_2w / busy_1w x run_s_1w / run_s_2w)
  loadavg_1m_start/end  the 1-minute load average before and after (other processes
                      on a shared machine lower every figure, scaling_2w most)

    .venv/bin/python scripts/bench.py [--seconds 30] [--quick]
    .venv/bin/python scripts/bench.py --monitor   # old vs new mass_matrix in the monitor

--quick: 10 s of steps per robot, one timed run, 6 sweep runs instead of 40.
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
    control, advance, rec, iseen = loop.control_fast, loop.advance, loop.record, loop.layout["seen"][0]
    for k in range(steps):  # what rfc.simulation.simulate runs per step, less the logging
        t0 = clock()
        advance(control()[2])
        times[k] = clock() - t0
        seen[k] = rec[iseen] > 0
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


def time_run(repeats: int) -> float:
    """Median wall time (s) of simulate + summarize for the paper's 60 s run."""
    from rfc.results import summarize
    from rfc.simulation import simulate

    cfg = config.load(PAPER_TOML)
    summarize(simulate(build(cfg), duration=1.0))  # load numba's cache of every kernel once, as a sweep worker does
    times = []
    for _ in range(repeats):
        setup = build(cfg)
        t0 = time.perf_counter()
        summarize(simulate(setup))
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _warm_worker() -> None:
    """On a worker: import rfc and run 0.1 s once (numba's cache, Pinocchio's first calls)."""
    from rfc.experiments import paper_config, simulate, with_changes

    simulate(with_changes(paper_config(), {"sim": {"duration": 0.1}}))


def sweep_throughput(runs: int, workers: int) -> tuple[float, float, float]:
    """Paper-size runs per minute of a sweep of ``runs`` draws (sim.seed drawn: the same
    dynamics each time, distinct keys) on a LocalCluster of ``workers`` processes, started
    and warmed before the clock starts (the sweep itself is timed: plan, tasks, parts, table)."""
    import dask
    from distributed import Client, LocalCluster

    from rfc.sweep import loads_spec, plan, read_table, run_sweep

    spec = loads_spec(f'base = "paper"\nseed = {workers}\ndraws = {runs}\n'
                      '[distributions]\n"sim.seed" = {randint = [0, 1000000000]}\n', name=f"bench{workers}w")
    assert len(plan(spec)) == runs
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0")
    try:
        with Client(cluster) as client, tempfile.TemporaryDirectory() as tmp:
            client.run(_warm_worker)
            t0 = time.perf_counter()
            c = run_sweep(spec, Path(tmp) / "sweep", scheduler=cluster.scheduler_address, keep_logs="none",
                          progress=False, figures=False)
            wall = time.perf_counter() - t0
            run_s = read_table(Path(tmp) / "sweep")["run_wall_s"]
    finally:
        cluster.close()
    assert c["computed"] == runs and c["failed"] == 0, c
    return runs / wall * 60.0, float(run_s.sum()) / (workers * wall), float(run_s.median())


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=None, help="simulated seconds timed per robot (30; 10 --quick)")
    ap.add_argument("--quick", action="store_true", help="fewer runs: 1 timed run, 6 sweep runs")
    ap.add_argument("--monitor", action="store_true",
                    help="only the Lyapunov monitor with the old and the new mass_matrix (docs/performance.md)")
    args = ap.parse_args()
    if args.monitor:
        load = os.getloadavg()[0]
        print(json.dumps({**monitor_before_after(), "loadavg_1m_start": round(load, 2),
                          "loadavg_1m_end": round(os.getloadavg()[0], 2)}))
        return
    seconds = args.seconds if args.seconds is not None else (10.0 if args.quick else 30.0)
    sweep_runs = 6 if args.quick else 40
    here = Path(__file__).resolve().parents[1]
    load_start = os.getloadavg()[0]  # the machine may be shared: say how busy it was
    # each floor right after the steps it is compared to (the load of a shared machine drifts)
    scara = time_loop(PAPER_TOML, seconds)
    floor_scara = time_floor(scara["setup"])
    arm6 = time_loop(here / "rfc" / "experiments" / "ur5.toml", seconds)
    floor_arm6 = time_floor(arm6["setup"])
    run_wall = time_run(1 if args.quick else 3)
    per_min_1, busy_1, run_s_1 = sweep_throughput(sweep_runs, 1)
    per_min_2, busy_2, run_s_2 = sweep_throughput(sweep_runs, 2)
    print(json.dumps({
        "us_per_step_scara": round(scara["median"], 2),
        "floor_us_scara": round(floor_scara, 2),
        "us_per_step_arm6": round(arm6["median"], 2),
        "floor_us_arm6": round(floor_arm6, 2),
        "us_per_step_scara_out_of_view": round(scara["out_of_view"], 2) if scara["out_of_view"] else None,
        "us_per_step_scara_in_view": round(scara["in_view"], 2) if scara["in_view"] else None,
        "us_per_step_arm6_in_view": round(arm6["in_view"], 2) if arm6["in_view"] else None,
        "run_wall_s": round(run_wall, 3),
        "floor_run_s": round(60000 * floor_scara / 1e6, 3),
        "sweep_runs_per_min_2w": round(per_min_2, 2),
        "sweep_runs_per_min_1w": round(per_min_1, 2),
        "scaling_2w": round(per_min_2 / (2 * per_min_1), 3),
        "sweep_busy_1w": round(busy_1, 3),
        "sweep_busy_2w": round(busy_2, 3),
        "sweep_run_s_1w": round(run_s_1, 3),
        "sweep_run_s_2w": round(run_s_2, 3),
        "sweep_runs": sweep_runs,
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
