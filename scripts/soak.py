#!/usr/bin/env python
"""Soak: a long simulated paper run with a 30 Hz camera, 0.01 V sensor noise and torque saturation.

    .venv/bin/python scripts/soak.py                  # 10 simulated minutes (docs/reliability.md)
    .venv/bin/python scripts/soak.py --duration 30    # what CI runs (tests/test_soak.py)

What the controller is told (nominal knowledge, never read from the simulated sensor):
the declared image noise level (``adaptation.noise_level``, default 0.01 V, the
sensor's datasheet value), which sets the dead zone of the update laws, and the
observer gain of x̂ between frames (``controller.observer_gain``, default 0.1; x̂
is predicted between frames, ``controller.between_frames = "predict"``).
docs/theory.md ("Noise") and docs/reliability.md say why.

It reports whether the run kept tracking (RMS image error over the last period of the
trajectory), whether any logged value is NaN, the energy residual when the summary
has one (``summary["energy_residual"]``), and the process's memory: peak RSS
(``resource.getrusage``) and current RSS at 1 simulated minute (or half-way, for a
shorter run) and at the end. The last line is one JSON object with every number.
Exit code: 0 when there is no NaN and the run did not stop early, 1 otherwise.
Nothing is written to disk.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time

import numpy as np

def rss_mb() -> dict:
    """Peak RSS (getrusage, kB on Linux) and current RSS (/proc/self/statm) in MB."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    cur = None
    try:
        with open("/proc/self/statm") as fh:
            cur = int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError):
        pass
    return {"peak_rss_mb": round(peak, 1), "rss_mb": None if cur is None else round(cur, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="simulated seconds (default 600)")
    ap.add_argument("--log-every", type=int, default=10, help="log every k-th step (default 10)")
    ap.add_argument("--checkpoint", type=float, default=60.0,
                    help="simulated time of the first memory reading (default 60 s, or half the run if shorter)")
    ap.add_argument("--rate-hz", type=float, default=30.0, help="camera rate (default 30 Hz)")
    ap.add_argument("--noise-std", type=float, default=0.01, help="sensor noise (default 0.01 V)")
    ap.add_argument("--no-saturate", action="store_true", help="torque saturation off (default on)")
    ap.add_argument("--declared-noise", type=float, default=0.01,
                    help="adaptation.noise_level: the noise level the controller is told (default 0.01 V; 0: no dead zone)")
    ap.add_argument("--dead-zone", type=float, default=3.0, help="adaptation.dead_zone (default 3)")
    ap.add_argument("--observer-gain", type=float, default=0.1, help="controller.observer_gain (default 0.1; 1: take each frame)")
    ap.add_argument("--between-frames", default="predict", choices=("predict", "hold"),
                    help="controller.between_frames (default predict)")
    args = ap.parse_args(argv)

    from rfc.experiments import paper_config, with_changes
    from rfc.results import summarize
    from rfc.setup import build
    from rfc.simulation import simulate
    from rfc.errors import DivergenceError

    changes = {"camera": {"sensor": {"rate_hz": args.rate_hz, "noise_std": args.noise_std}},
               "sim": {"saturate": not args.no_saturate, "duration": args.duration, "log_every": args.log_every},
               "adaptation": {"noise_level": args.declared_noise, "dead_zone": args.dead_zone},
               "controller": {"observer_gain": args.observer_gain, "between_frames": args.between_frames}}
    cfg = with_changes(paper_config(), changes)
    setup = build(cfg)
    check_t = min(args.checkpoint, args.duration / 2)
    readings = {"start": {"t_s": 0.0, **rss_mb()}}
    wall0 = time.perf_counter()

    def progress(t, total):
        if "checkpoint" not in readings and t >= check_t:
            readings["checkpoint"] = {"t_s": round(t, 1), "wall_s": round(time.perf_counter() - wall0, 1), **rss_mb()}
            print(f"[soak] t = {t:.0f} s: peak RSS {readings['checkpoint']['peak_rss_mb']} MB, "
                  f"RSS {readings['checkpoint']['rss_mb']} MB", file=sys.stderr, flush=True)
        else:
            if "checkpoint" in readings:  # the last of these is the end of the loop, before the log is unpacked
                readings["end_of_loop"] = {"t_s": round(t, 1), "wall_s": round(time.perf_counter() - wall0, 1),
                                           **rss_mb()}
            if int(t) % 60 == 0:
                print(f"[soak] t = {t:.0f} / {total:.0f} s", file=sys.stderr, flush=True)

    try:
        result = simulate(setup, progress=progress)
    except DivergenceError as exc:
        result = exc.result
    sim_wall = time.perf_counter() - wall0
    readings["end_of_simulation"] = {"t_s": round(float(result.log["t"][-1]), 1), "wall_s": round(sim_wall, 1),
                                     **rss_mb()}
    summary = summarize(result)
    readings["end"] = {"wall_s": round(time.perf_counter() - wall0, 1), **rss_mb()}
    log = result.log
    nan_keys = [k for k in ("q", "qd", "tau", "tau_cmd", "r", "r_t", "x", "x_d", "theta_d", "theta_k", "theta_z")
                if not np.all(np.isfinite(log[k]))]
    seen = log["seen"] > 0
    for k in ("Z_hat", "x_meas"):
        if not np.all(np.isfinite(log[k][seen])):
            nan_keys.append(k)
    period = setup.trajectory.period
    last = log["t"] >= log["t"][-1] - period
    seen_last = float(np.mean(seen[last])) if last.any() else 0.0
    report = {
        "duration_s": args.duration,
        "camera_rate_hz": cfg["camera"]["sensor"]["rate_hz"],
        "noise_std_V": cfg["camera"]["sensor"]["noise_std"],
        "saturate": cfg["sim"]["saturate"],
        "declared_noise_V": cfg["adaptation"]["noise_level"],
        "dead_zone": cfg["adaptation"]["dead_zone"],
        "observer_gain": cfg["controller"]["observer_gain"],
        "between_frames": cfg["controller"]["between_frames"],
        "dead_zone_mean_factor": summary.get("dead_zone_mean_factor"),
        "theta_relative_change": summary["theta_relative_change"],
        "log_every": args.log_every,
        "steps": summary["steps"],
        "stopped_early": summary["diverged"],
        "error": summary["error"],
        "outcome": summary.get("outcome"),
        "nan_in": nan_keys,
        "entered_view_s": summary["entered_view_s"],
        "w_reached_1_s": summary["w_reached_1_s"],
        "rms_error_last_period": summary["rms_error_last_period"],
        "max_error_last_period": summary["max_error_last_period"],
        "final_error": summary["final_error"],
        "left_view_after_entry": summary["left_view_after_entry"],
        "last_seen_s": float(log["t"][seen][-1]) if seen.any() else None,
        "seen_fraction_last_period": round(seen_last, 4),
        "saturated_steps": summary["saturated_steps"],
        "peak_torque_fraction": summary["peak_torque_fraction"],
        "max_lyapunov_increase_relative": summary["max_lyapunov_increase_relative"],
        "energy_residual": summary.get("energy_residual"),
        "precondition_false_s": summary.get("precondition_false_s"),
        "memory": readings,
        "sim_wall_s": round(sim_wall, 1),
        "us_per_step": round(1e6 * sim_wall / max(summary["steps"], 1), 1),
    }
    ck = readings.get("checkpoint", readings["start"])
    print(f"[soak] {args.duration:g} s simulated in {sim_wall:.0f} s ({report['us_per_step']} us/step); "
          f"stopped early: {report['stopped_early']}{' (' + report['error'] + ')' if report['error'] else ''}")
    def g(v, unit=""):
        return "n/a" if v is None else f"{v:.4g}{unit}"

    print(f"[soak] NaN: {', '.join(nan_keys) if nan_keys else 'none'}; entered the view at "
          f"{g(report['entered_view_s'], ' s')}; left it again: {report['left_view_after_entry']} (last seen at "
          f"{g(report['last_seen_s'], ' s')}); "
          f"seen during {100 * seen_last:.0f} % of the last period ({period:.1f} s)")
    print(f"[soak] image error over the last period: RMS {g(report['rms_error_last_period'], ' V')}, "
          f"max {g(report['max_error_last_period'], ' V')}; peak torque {g(report['peak_torque_fraction'])} x "
          f"the limit before saturation, {report['saturated_steps']} steps saturated")
    tc = report["theta_relative_change"]
    print(f"[soak] controller told: noise level {report['declared_noise_V']:g} V (dead zone below "
          f"{report['dead_zone']:g} x it), x_hat {report['between_frames']} between frames, observer gain "
          f"{report['observer_gain']:g}; mean dead-zone factor in view {g(report['dead_zone_mean_factor'])}; "
          f"theta moved (relative): d {tc['theta_d']:.3g}, k {tc['theta_k']:.3g}, z {tc['theta_z']:.3g}")
    if "energy_residual" in summary:
        print(f"[soak] energy residual: {summary['energy_residual']}")
    else:
        print("[soak] energy residual: not in the summary of this rfc version")
    lp = readings.get("end_of_loop", ck)
    print(f"[soak] peak RSS at t = {ck['t_s']} s: {ck['peak_rss_mb']} MB (RSS {ck['rss_mb']} MB); at t = {lp['t_s']} s, "
          f"the loop's last second: {lp['peak_rss_mb']} MB (RSS {lp['rss_mb']} MB); after the log is unpacked: "
          f"{readings['end_of_simulation']['peak_rss_mb']} MB (RSS {readings['end_of_simulation']['rss_mb']} MB); "
          f"after the summary: {readings['end']['peak_rss_mb']} MB")
    print(json.dumps(report))
    return 0 if not nan_keys and not summary["diverged"] else 1


if __name__ == "__main__":
    sys.exit(main())
