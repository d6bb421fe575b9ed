#!/usr/bin/env python3
"""Two versions of rfc's loop in one process, alternating blocks of 500 steps: the per-step medians and their ratio.

Both loops run the same config and must reach the same state (asserted), so each block of steps
is timed on the same seconds of a shared machine for both (issue #15 item 1: the named layout,
docs/performance.md). The old version is a copy of an earlier rfc package renamed rfc_before
(it imports itself relatively); its URDFs beside it:

    mkdir -p /tmp/ab /tmp/before && git archive 325bdcb | tar -x -C /tmp/before
    cp -r /tmp/before/rfc /tmp/ab/rfc_before && cp -r /tmp/before/urdf /tmp/ab/
    PYTHONPATH=/tmp/ab:$PWD .venv/bin/python scripts/bench_layout_ab.py paper.toml 10
    PYTHONPATH=/tmp/ab:$PWD .venv/bin/python scripts/bench_layout_ab.py ur5.toml 10
    # a later version whose law acts differently on that config: --behaviour-changed (prints max |Δq|)
"""
import json, os, sys, time
import numpy as np
import rfc, rfc_before
from rfc import config as cfg_new
from rfc.setup import build as build_new
from rfc.simulation import ClosedLoop as Loop_new
from rfc_before import config as cfg_old
from rfc_before.setup import build as build_old
from rfc_before.simulation import ClosedLoop as Loop_old

name = sys.argv[1]
seconds = float(sys.argv[2])
here_new = os.path.dirname(rfc.__file__); here_old = os.path.dirname(rfc_before.__file__)
loops = {}
for key, (cfg, build, Loop, here) in {"old": (cfg_old, build_old, Loop_old, here_old),
                                      "new": (cfg_new, build_new, Loop_new, here_new)}.items():
    setup = build(cfg.load(os.path.join(here, "experiments", name)))
    loop = Loop(setup)
    for _ in range(50):
        loop.step()
    loop.reset()
    loops[key] = loop
steps = int(round(seconds / loops["new"].dt))
T = {k: [] for k in loops}
clock = time.perf_counter_ns
block = 500
order = ["old", "new"]
for b in range(0, steps, block):
    for key in (order if (b // block) % 2 == 0 else order[::-1]):
        loop = loops[key]
        control, advance = loop.control_fast, loop.advance
        for k in range(b, min(b + block, steps)):
            t0 = clock()
            advance(control()[2])
            T[key].append(clock() - t0)
old, new = np.array(T["old"]) / 1e3, np.array(T["new"]) / 1e3
if "--behaviour-changed" in sys.argv:  # a version whose law differs on this config (e.g. the rate bound of
    # issue #16 acting on the UR5): time both anyway and report how far their states drifted apart
    state_diff = float(np.max(np.abs(loops["old"].q - loops["new"].q)))
else:
    assert np.array_equal(loops["old"].q, loops["new"].q), "the two loops left the same state"
    state_diff = 0.0
print(json.dumps({"robot": name, "old_us": round(float(np.median(old)), 3), "new_us": round(float(np.median(new)), 3),
                  "ratio": round(float(np.median(new) / np.median(old)), 4), "load": round(os.getloadavg()[0], 2), "max_abs_dq": state_diff}))
