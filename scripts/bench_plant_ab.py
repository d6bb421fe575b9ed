#!/usr/bin/env python3
"""The loop's step before and after issue #15's plant protocol, in one process (docs/performance.md).

"old" is ClosedLoop's fused path as it was on main at 4b27e92, with the Pinocchio calls written
inline in the loop. "new" is today's ClosedLoop, which calls the plant's bound tip_state() and
advance(tau). Both run the same experiment on two setups of one config, in alternating blocks
of 500 steps, so that both see the same load of a shared machine. The script prints the
median step (µs) of each, for the SCARA and the UR5, and checks that both reach the same state.

    PYTHONPATH=$PWD .venv/bin/python scripts/bench_plant_ab.py
"""
import json
import os
import time
from pathlib import Path
import numpy as np
import pinocchio as pin
from rfc import config
from rfc.experiments import PAPER_TOML
from rfc.setup import build
from rfc.simulation import ClosedLoop, _sense_and_pre
from rfc.plants import _euler
from rfc.camera import SAMPLE_NEW, SAMPLE_NO_V
from rfc.controller import control_step_pre

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def old_closures(loop):
    """ClosedLoop._bind's fused path as on main (the Pinocchio calls inline)."""
    plant, rec, dt = loop.plant, loop.record, loop.dt
    q, v, tau_buf, p_buf, m, zero4, iseen = loop._q, loop._v, loop._tau, loop._p, loop._m, loop._zero4, loop._iseen
    model, data, tip_id, tip = plant.model, plant.data, plant.tip_id, plant._tip
    fk, ufp, gfv, aba, lwa = pin.forwardKinematics, pin.updateFramePlacement, pin.getFrameVelocity, pin.aba, LWA
    sensor = loop.sensor
    saturate, effort, neg_effort = loop.saturate, loop.effort, -loop.effort
    euclidean, max_speed = plant._euclidean, loop.max_speed
    P, I, S, kmodel, kdata, fid, oMf = loop.controller.kernel_inputs()
    cfj, finish, sense_pre = pin.computeFrameJacobian, loop.controller.finisher(), _sense_and_pre
    Cc, st = sensor._C, sensor._st

    def control_fast():
        t = loop.k * dt
        rec[0] = t
        fk(model, data, q, v)
        ufp(model, data, tip_id)
        J6 = cfj(kmodel, kdata, q, fid, lwa)
        code = sense_pre(Cc, st, sensor._noise, t, tip.translation, gfv(model, data, tip_id, lwa).linear, m,
                         zero4, p_buf, P, I, S, v, J6, oMf.homogeneous)
        if code >= SAMPLE_NO_V and code < 8:
            seen = sensor.after_sample(code, t, p_buf.copy(), gfv(model, data, tip_id, lwa).linear, True, m)
            status = control_step_pre(P, I, S, t, v, J6, oMf.homogeneous, m if seen else zero4, seen, True)
        else:
            seen = code & 7
            status = code >> 3
        if seen:
            if seen == SAMPLE_NEW:
                sensor._buf = m
            rec[iseen] = 1.0
        else:
            rec[iseen] = 0.0
        tau_cmd = finish(t, q, v, seen, status)
        if saturate:
            np.clip(tau_cmd, neg_effort, effort, out=tau_buf)
        else:
            tau_buf[:] = tau_cmd
        return t, tau_cmd, tau_buf

    def advance(tau):
        ok = _euler(q, v, aba(model, data, q, v, tau), dt, max_speed)
        loop.k += 1
        return ok

    return control_fast, advance


def measure(cfg_path, seconds=10.0, block=500):
    s_old, s_new = build(config.load(cfg_path)), build(config.load(cfg_path))
    old, new = ClosedLoop(s_old), ClosedLoop(s_new)
    old.control_fast, old.advance = old_closures(old)
    for lp in (old, new):
        for _ in range(50):
            lp.advance(lp.control_fast()[2])
        lp.reset()
    old.control_fast, old.advance = old_closures(old)  # reset keeps the closures; rebind to be sure
    steps = int(round(seconds / new.dt))
    t_old, t_new = np.empty(steps), np.empty(steps)
    clock = time.perf_counter_ns
    for b in range(0, steps, block):
        e = min(b + block, steps)
        for lp, out in ((old, t_old), (new, t_new)) if (b // block) % 2 == 0 else ((new, t_new), (old, t_old)):
            c, a = lp.control_fast, lp.advance
            for k in range(b, e):
                t0 = clock()
                a(c()[2])
                out[k] = clock() - t0
    np.testing.assert_allclose(old.q, new.q, rtol=0, atol=1e-12)  # the same run
    return float(np.median(t_old) / 1e3), float(np.median(t_new) / 1e3)


root = Path(__file__).resolve().parents[1]
out = {"load_start": round(os.getloadavg()[0], 2)}
for name, path in (("scara", PAPER_TOML), ("arm6", root / "rfc" / "experiments" / "ur5.toml")):
    o, n = measure(path)
    out[name] = {"old_us": round(o, 2), "new_us": round(n, 2), "change": round(n / o - 1, 4)}
out["load_end"] = round(os.getloadavg()[0], 2)
print(json.dumps(out))
