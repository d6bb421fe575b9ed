#!/usr/bin/env python3
"""The compiled SCARA step by parts (docs/performance.md, "The compiled step by parts").

A copy of the compiled loop's step (rfc.compiled.loop_kernel) with a cycle counter (``llvm.readcyclecounter``,
the TSC: about 12 ns a read) between its parts, run over the first ``--seconds`` of the paper run (the
seek's first 2.15 s on the Python loop, as a run does, then the copy), on the arrays rfc.compiled.run
passes. The parts' copy makes the five separate C calls (tip state, flange Jacobian, two regressors, ABA)
and the numba Euler, so that each is timed on its own. The TSC is calibrated against
``time.perf_counter_ns`` over the parts' run, and the cost of one read is subtracted from each part.

Then an A/B, alternated ``--rounds`` times over the same steps: ``fused`` (rfc.compiled.loop_kernel's step:
three fused C calls, two a step, the regressors read in place) and ``five`` (the kernel before them: five C
calls a step, Euler in numba),
each as a copy with one counter read at the start of each step; the figure is the median step (start to
start), robust to a shared machine's preemptions (a block's wall time is not). The three kernels (the real
one and the two copies) are first checked to log the same rows.

Prints one JSON line: per part the median over steps (µs), mean, p90, p99, the sum of the medians, the A/B's
medians and rounds, and the C++ floor (rfc.native.floor_block, 20 000 calls at q0) timed after them.

    .venv/bin/python scripts/compiled_parts.py [--seconds 10] [--rounds 5] [--config rfc/experiments/ur5.toml]

The parts: ``native_pre`` (the C calls before the law: tip state, flange Jacobian and pose),
``sensor`` (sample_step and the two sget), ``law_pre`` (control_step_pre), ``native_reg`` (the two
regressors), ``law_post`` (control_step_post), ``clip_log`` (the torque clip and the two row copies),
``native_aba`` (ABA), ``euler``. PARTS_DUMP=file.npy saves the per-step matrix (µs, steps x parts).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core.extending import intrinsic

from rfc import compiled, config
from rfc.compiled import _NULL, RUN_CHUNK, RUN_END
from rfc.experiments import PAPER_TOML
from rfc.law import borrow, control_step_post, control_step_pre
from rfc.plants import _euler
from rfc.sensor import SAMPLE_NO_V, sample_step, sget
from rfc.setup import build

def five_calls() -> tuple:
    """The five separate C calls of the compiled loop before it fused them (tip_state, frame_jacobian,
    regressor, aba), as kernel arguments: the parts' copy times each on its own."""
    from rfc import native
    from rfc.compiled import _CFunction

    fn = native.functions()
    i32, i64, ptr = types.int32, types.int64, types.uint64
    return (_CFunction(fn["tip_state"], i32(i64, ptr, ptr, i64, ptr, ptr)),
            _CFunction(fn["frame_jacobian"], i32(i64, ptr, i64, ptr, ptr)),
            _CFunction(fn["regressor"], i32(i64, ptr, ptr, ptr, ptr)),
            _CFunction(fn["aba"], i32(i64, ptr, ptr, ptr, ptr)))


PARTS = ("native_pre", "sensor", "law_pre", "native_reg", "law_post", "clip_log", "native_aba", "euler")


@intrinsic
def rdtsc(typingctx):
    sig = types.int64()

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(64), [])
        fn = builder.module.declare_intrinsic("llvm.readcyclecounter", fnty=fnty)
        return builder.call(fn, [])

    return sig, codegen


@njit
def tsc_cost(n):
    """The median cost (ticks) of one counter read, over n pairs."""
    out = np.empty(n, dtype=np.int64)
    for j in range(n):
        a = rdtsc()
        b = rdtsc()
        out[j] = b - a
    return np.median(out.astype(np.float64))


def make_parts_kernel(control_step_pre, control_step_post, borrowed=True):
    """:func:`parts_kernel` with the law's two kernels given (``--before``: an earlier law, the same steps);
    ``borrowed``: the arrays passed to the law's and the camera's kernels borrowed (rfc.law.borrow), as
    rfc.compiled.loop_kernel does since step19d; False: counted, as before."""

    @njit
    def parts_kernel(c_tip, c_jac, c_reg, c_aba, k, k_end, steps, every, i, dt, vmax, saturate, effort,
                     hp, hk, tip, fid, rec, q, v, tau_buf, p, pv, m, zero4, why_buf, iseen,
                     Cc, st, noise, P, I, S, both, pre, va, vb, qr_dd, tau_cmd, J6, H, Y1, Y2, acc,
                     rows_ctrl, rows_pre, rows, T, seen_out, out):
        """rfc.compiled.loop_kernel's step, with the counter read between the parts into T[k, :]."""
        n = v.shape[0]
        if borrowed:
            P, I, S, v, J6, H, m, zero4, Y1, Y2 = (borrow(P), borrow(I), borrow(S), borrow(v), borrow(J6), borrow(H),
                                                   borrow(m), borrow(zero4), borrow(Y1), borrow(Y2))
            Cc, st, p, pv, noise = borrow(Cc), borrow(st), borrow(p), borrow(pv), borrow(noise)
            rec, both, rows_ctrl, rows = borrow(rec), borrow(both), borrow(rows_ctrl), borrow(rows)
        status = RUN_CHUNK
        while k < k_end:
            t0 = rdtsc()
            logging = k % every == 0
            t = k * dt
            rec[0] = t
            rc = c_tip(hp, q.ctypes.data, v.ctypes.data, tip, p.ctypes.data, pv.ctypes.data)
            rc += c_jac(hk, q.ctypes.data, fid, J6.ctypes.data, H.ctypes.data)
            t1 = rdtsc()
            seen = sample_step(Cc, st, t, p, pv, True, noise, m)
            if seen >= SAMPLE_NO_V:
                status = 9
                break
            why_buf[0] = sget(st, "why")
            why_buf[1] = sget(st, "taken")
            t2 = rdtsc()
            pre_status = control_step_pre(P, I, S, t, v, J6, H, m if seen else zero4, seen, True)
            rec[iseen] = 1.0 if seen else 0.0
            if pre_status != 0:
                status = 9
                break
            t3 = rdtsc()
            rc += c_reg(hk, q.ctypes.data, va.ctypes.data, qr_dd.ctypes.data, Y1.ctypes.data)
            rc += c_reg(hk, q.ctypes.data, vb.ctypes.data, qr_dd.ctypes.data, Y2.ctypes.data)
            t4 = rdtsc()
            if control_step_post(P, I, S, Y1, Y2, seen) != 0:
                status = 9
                break
            t5 = rdtsc()
            for c in range(n):
                x = tau_cmd[c]
                if saturate:
                    if x < -effort[c]:
                        x = -effort[c]
                    elif x > effort[c]:
                        x = effort[c]
                tau_buf[c] = x
            if logging:
                rows_ctrl[i + 1, :] = both
                rows[i, :] = rec
                i += 1
            if k == steps:
                status = RUN_END
                break
            t6 = rdtsc()
            rc += c_aba(hp, q.ctypes.data, v.ctypes.data, tau_buf.ctypes.data, acc.ctypes.data)
            t7 = rdtsc()
            ok = _euler(q, v, acc, dt, vmax)
            t8 = rdtsc()
            if rc != 0 or not ok:
                status = 9
                break
            T[k, 0] = t1 - t0
            T[k, 1] = t2 - t1
            T[k, 2] = t3 - t2
            T[k, 3] = t4 - t3
            T[k, 4] = t5 - t4
            T[k, 5] = t6 - t5
            T[k, 6] = t7 - t6
            T[k, 7] = t8 - t7
            seen_out[k] = seen
            k += 1
        out[0] = k
        out[1] = i
        out[2] = status

    return parts_kernel


parts_kernel = make_parts_kernel(control_step_pre, control_step_post)


@njit
def five_call_kernel(c_tip, c_jac, c_reg, c_aba, k, k_end, steps, every, i, dt, vmax, saturate, effort,
                     hp, hk, tip, fid, rec, q, v, tau_buf, p, pv, m, zero4, why_buf, iseen,
                     Cc, st, noise, P, I, S, both, pre, va, vb, qr_dd, tau_cmd, J6, H, Y1, Y2, acc,
                     rows_ctrl, rows_pre, rows, ticks, out):
    """rfc.compiled.loop_kernel as it was before the fused calls (five C calls a step, Euler in numba):
    the A side of the A/B; ticks[k]: the counter at the start of step k."""
    n = v.shape[0]
    status = RUN_CHUNK
    while k < k_end:
        ticks[k] = rdtsc()
        logging = k % every == 0
        t = k * dt
        rec[0] = t
        rc = c_tip(hp, q.ctypes.data, v.ctypes.data, tip, p.ctypes.data, pv.ctypes.data)
        rc += c_jac(hk, q.ctypes.data, fid, J6.ctypes.data, H.ctypes.data)
        seen = sample_step(Cc, st, t, p, pv, True, noise, m)
        if seen >= SAMPLE_NO_V:
            status = 9
            break
        why_buf[0] = sget(st, "why")
        why_buf[1] = sget(st, "taken")
        pre_status = control_step_pre(P, I, S, t, v, J6, H, m if seen else zero4, seen, True)
        rec[iseen] = 1.0 if seen else 0.0
        if pre_status != 0:
            status = 9
            break
        rc += c_reg(hk, q.ctypes.data, va.ctypes.data, qr_dd.ctypes.data, Y1.ctypes.data)
        rc += c_reg(hk, q.ctypes.data, vb.ctypes.data, qr_dd.ctypes.data, Y2.ctypes.data)
        if control_step_post(P, I, S, Y1, Y2, seen) != 0:
            status = 9
            break
        for c in range(n):
            x = tau_cmd[c]
            if saturate:
                if x < -effort[c]:
                    x = -effort[c]
                elif x > effort[c]:
                    x = effort[c]
            tau_buf[c] = x
        if logging:
            rows_ctrl[i + 1, :] = both
            rows[i, :] = rec
            i += 1
        if k == steps:
            status = RUN_END
            break
        rc += c_aba(hp, q.ctypes.data, v.ctypes.data, tau_buf.ctypes.data, acc.ctypes.data)
        if rc != 0 or not _euler(q, v, acc, dt, vmax):
            status = 9
            break
        k += 1
    out[0] = k
    out[1] = i
    out[2] = status


@njit
def fused_kernel(c_sense, c_regs, c_advance, k, k_end, steps, every, i, dt, vmax, saturate, effort,
                 hp, hk, tip, fid, rec, q, v, tau_buf, p, pv, m, zero4, why_buf, iseen,
                 Cc, st, noise, P, I, S, both, pre, va, vb, qr_dd, tau_cmd, J6, H, Y1, Y2, acc, prev,
                 rows_ctrl, rows_pre, rows, ticks, out):
    """rfc.compiled.loop_kernel's step (the fused calls), with the counter at the start of each step into
    ticks[k]: the B side of the A/B."""
    n = v.shape[0]
    status = RUN_CHUNK
    rc = c_sense(hp, hk, q.ctypes.data, v.ctypes.data, tip, fid, p.ctypes.data, pv.ctypes.data, J6.ctypes.data,
                 H.ctypes.data)
    while k < k_end:
        ticks[k] = rdtsc()
        logging = k % every == 0
        t = k * dt
        rec[0] = t
        seen = sample_step(Cc, st, t, p, pv, True, noise, m)
        if seen >= SAMPLE_NO_V:
            status = 9
            break
        why_buf[0] = sget(st, "why")
        why_buf[1] = sget(st, "taken")
        pre_status = control_step_pre(P, I, S, t, v, J6, H, m if seen else zero4, seen, True)
        rec[iseen] = 1.0 if seen else 0.0
        if pre_status != 0:
            status = 9
            break
        rc += c_regs(hk, q.ctypes.data, va.ctypes.data, vb.ctypes.data, qr_dd.ctypes.data, _NULL, _NULL)
        if control_step_post(P, I, S, Y1, Y2, seen) != 0:
            status = 9
            break
        for c in range(n):
            x = tau_cmd[c]
            if saturate:
                if x < -effort[c]:
                    x = -effort[c]
                elif x > effort[c]:
                    x = effort[c]
            tau_buf[c] = x
        if logging:
            rows_ctrl[i + 1, :] = both
            rows[i, :] = rec
            i += 1
        if k == steps:
            status = RUN_END
            break
        for c in range(n):
            prev[c] = q[c]
            prev[n + c] = v[c]
            prev[2 * n + c] = tau_buf[c]
        prev[3 * n] = 1.0
        rc += c_advance(hp, hk, q.ctypes.data, v.ctypes.data, tau_buf.ctypes.data, dt, vmax, acc.ctypes.data, tip,
                        fid, p.ctypes.data, pv.ctypes.data, J6.ctypes.data, H.ctypes.data)
        if rc != 0:
            status = 9
            break
        k += 1
    out[0] = k
    out[1] = i
    out[2] = status


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--config", type=Path, default=PAPER_TOML)
    ap.add_argument("--rounds", type=int, default=5, help="A/B rounds of the fused and the five-call kernel")
    ap.add_argument("--before", default=None,
                    help="a module with an earlier law's control_step_pre/post (e.g. rfc_before.law, a copy of an "
                         "earlier rfc on PYTHONPATH): instead of the five/fused A/B, --rounds alternated rounds of the "
                         "parts with each law over the same steps (their rows asserted equal)")
    ap.add_argument("--counted", action="store_true",
                    help="with --before: also this law with the arrays passed counted (not borrowed), 'after_counted'")
    ap.add_argument("--before-borrowed", action="store_true",
                    help="with --before: the earlier law's arguments borrowed too (the A/B of the law alone)")
    args = ap.parse_args()
    from rfc.compiled import _Models, c_functions
    from rfc.simulation import ClosedLoop, _python_loop

    cfg = config.load(args.config)
    cfg["sim"]["loop"] = "compiled"
    fns = c_functions()
    five = five_calls()

    def prepare():
        setup = build(cfg)
        loop = ClosedLoop(setup)
        ctrl, sensor, plant = loop.controller, loop.sensor, loop.plant
        steps = int(round(args.seconds / loop.dt))
        rows_ctrl = np.zeros((steps + 2, ctrl.records.size))
        rows = np.zeros((steps + 1, loop.record.size))
        rows_ctrl.fill(0.0)  # touch the pages before the loop, as simulate does
        rows.fill(0.0)
        rows_ctrl[0] = ctrl.records
        k, i = 0, 0
        seek = getattr(ctrl, "seek", None)
        if seek is not None and seek.active:
            k, i, error, done = _python_loop(loop, steps, 1, rows_ctrl, None, rows, None, 0.0, 0, 0,
                                             lambda: not seek.active)
            assert not done, error
        P, I, S, _, _, fid, _ = ctrl.kernel_inputs()
        hp, hk = _Models.get(plant.model, ctrl.robot.model)
        lay, rec = loop.layout, loop.record
        sl = {key: ctrl.state_field(key) for key in ("va", "vb", "qr_dd", "tau_cmd")}
        n = ctrl.robot.nv
        ncol = 10 * (hk.njoints - 1)
        Cc, st = sensor.kernel_arrays()

        def view(name, m=None):
            a0, m0 = lay[name]
            return rec[a0:a0 + (m0 if m is None else m)]

        arrays = dict(
            dt=float(loop.dt), vmax=float(cfg["sim"]["max_joint_speed"]), saturate=loop.saturate,
            effort=np.ascontiguousarray(loop.effort, dtype=float), hp=hp.handle, hk=hk.handle, tip=plant.tip_id,
            fid=fid, rec=rec, q=loop.q, v=loop.v, tau_buf=view("tau"), p=view("r_t"), pv=np.zeros(3),
            m=view("meas"), zero4=np.zeros(4), why_buf=view("sensor_why", 2), iseen=lay["seen"][0], Cc=Cc, st=st,
            noise=sensor.noise_block, P=P, I=I, S=S, both=ctrl.records, pre=ctrl.pre_record, va=sl["va"],
            vb=sl["vb"], qr_dd=sl["qr_dd"], tau_cmd=sl["tau_cmd"], J6=np.zeros((6, n)), H=np.zeros((4, 4)),
            Y1=np.zeros((n, ncol)), Y2=np.zeros((n, ncol)), acc=np.zeros(n), rows_ctrl=rows_ctrl,
            rows_pre=np.zeros((0, ctrl.pre_record.size)), rows=rows)
        from rfc import native

        arrays["Y1F"], arrays["Y2F"] = native.regressor_buffers(hk)
        return loop, steps, k, i, arrays, (hp, hk)

    def run_parts(kernel=None):
        kernel = parts_kernel if kernel is None else kernel
        loop, steps, k0, i0, a, keep = prepare()
        T = np.zeros((steps + 1, len(PARTS)), dtype=np.int64)
        seen = np.zeros(steps + 1, dtype=np.int64)
        out = np.zeros(3, dtype=np.int64)
        kernel(*five, k0, steps, steps, 1, i0, a["dt"], a["vmax"], a["saturate"], a["effort"], a["hp"],
                     a["hk"], a["tip"], a["fid"], a["rec"], a["q"], a["v"], a["tau_buf"], a["p"], a["pv"], a["m"],
                     a["zero4"], a["why_buf"], a["iseen"], a["Cc"], a["st"], a["noise"], a["P"], a["I"], a["S"],
                     a["both"], a["pre"], a["va"], a["vb"], a["qr_dd"], a["tau_cmd"], a["J6"], a["H"], a["Y1"],
                     a["Y2"], a["acc"], a["rows_ctrl"], a["rows_pre"], a["rows"], T, seen, out)
        if kernel is not parts_kernel:
            return k0, int(out[0]), T, seen, int(out[2]), a["rows"][:int(out[1])].copy()
        return k0, int(out[0]), T, seen, int(out[2])

    def run_whole(which):
        """A whole kernel over the same steps (no counters): wall time / steps. ``which``: "fused" (today's
        rfc.compiled.loop_kernel) or "five" (the kernel before the fused calls)."""
        loop, steps, k0, i0, a, keep = prepare()
        out = np.zeros(5, dtype=np.int64)
        common = (a["dt"], a["vmax"], a["saturate"], a["effort"], a["hp"], a["hk"], a["tip"], a["fid"], a["rec"],
                  a["q"], a["v"], a["tau_buf"], a["p"], a["pv"], a["m"], a["zero4"], a["why_buf"], a["iseen"], a["Cc"],
                  a["st"], a["noise"], a["P"], a["I"], a["S"], a["both"], a["pre"], a["va"], a["vb"], a["qr_dd"],
                  a["tau_cmd"], a["J6"], a["H"], a["Y1"], a["Y2"], a["acc"])
        tail = (a["rows_ctrl"], a["rows_pre"], a["rows"], out)
        prev = np.zeros(3 * a["v"].size + 1)
        ticks = np.zeros(steps + 1, dtype=np.int64)
        fcommon = common[:-3] + (a["Y1F"], a["Y2F"], a["acc"])  # the fused kernel reads the C++ buffers
        if which == "real":  # rfc.compiled.loop_kernel itself: its rows (the copies' must be the same)
            compiled.loop_kernel(*fns, k0, steps, steps, 1, i0, -1, *fcommon, prev, *tail, np.zeros(a["v"].size))  # peak
        elif which == "fused":
            fused_kernel(*fns, k0, steps, steps, 1, i0, *fcommon, prev, a["rows_ctrl"], a["rows_pre"], a["rows"],
                         ticks, out)
        else:
            five_call_kernel(*five, k0, steps, steps, 1, i0, *common, a["rows_ctrl"], a["rows_pre"], a["rows"],
                             ticks, out)
        assert out[2] == RUN_CHUNK and out[0] == steps, out
        # the median step (counter ticks from one step's start to the next's): robust to preemptions
        return float(np.median(np.diff(ticks[k0:steps]))), steps - k0, int(out[2]), a["rows"][:int(out[1])].copy()

    if args.before:
        import importlib

        old = importlib.import_module(args.before)
        kernels = {"after": make_parts_kernel(control_step_pre, control_step_post),
                   "before": make_parts_kernel(old.control_step_pre, old.control_step_post,
                                               borrowed=args.before_borrowed)}
        if args.counted:
            kernels["after_counted"] = make_parts_kernel(control_step_pre, control_step_post, borrowed=False)
        cost = tsc_cost(100000)
        t0n, c0 = time.perf_counter_ns(), int(rdtsc_py())
        rows = {w: run_parts(kernels[w])[5] for w in kernels}  # compile both
        t1n, c1 = time.perf_counter_ns(), int(rdtsc_py())
        assert all(np.array_equal(rows["after"], rows[w]) for w in rows), "the laws log the same rows"
        ns_per_tick = (t1n - t0n) / (c1 - c0)
        res = {"config": args.config.name, "before": args.before, "tsc_read_ns": round(cost * ns_per_tick, 1),
               "loadavg_start": round(os.getloadavg()[0], 2)}
        got = {w: {nm: [] for nm in PARTS + ("step",)} for w in kernels}
        for r in range(args.rounds):  # alternated, the order swapped each round
            order = list(kernels)
            for w in order[r % len(order):] + order[:r % len(order)]:  # each kernel first in turn
                k0, k1, T, seen, status, _ = run_parts(kernels[w])
                us = (T[k0:k1].astype(float) - cost) * ns_per_tick / 1e3
                for j, nm in enumerate(PARTS):
                    got[w][nm].append(round(float(np.median(us[:, j])), 3))
                got[w]["step"].append(round(float(np.median(us.sum(axis=1) + len(PARTS) * cost * ns_per_tick / 1e3)),
                                            3))
        res["rounds"] = got
        res["median"] = {w: {nm: round(float(np.median(v)), 3) for nm, v in got[w].items()} for w in got}
        res["loadavg_end"] = round(os.getloadavg()[0], 2)
        print(json.dumps(res))
        return
    run_parts()  # compile
    ra, rb, rc = run_whole("real")[3], run_whole("fused")[3], run_whole("five")[3]
    assert np.array_equal(ra, rb) and np.array_equal(ra, rc), "the three kernels log the same rows"
    cost = tsc_cost(100000)
    t0n, c0 = time.perf_counter_ns(), int(rdtsc_py())
    k0, k1, T, seen, status = run_parts()
    t1n, c1 = time.perf_counter_ns(), int(rdtsc_py())
    ns_per_tick = (t1n - t0n) / (c1 - c0)
    ab = {"fused": [], "five": []}
    for _ in range(args.rounds):  # A/B, alternated: the same seconds of the machine for both
        for which in ("five", "fused"):
            ab[which].append(run_whole(which)[0] * ns_per_tick / 1e3)
    whole = float(np.median(ab["fused"]))
    us = (T[k0:k1].astype(float) - cost) * ns_per_tick / 1e3
    sv = seen[k0:k1] > 0
    res = {"config": args.config.name, "steps": int(k1 - k0), "status": status,
           "tsc_read_ns": round(cost * ns_per_tick, 1)}
    for j, name in enumerate(PARTS):
        res[name] = round(float(np.median(us[:, j])), 3)
    res["sum_of_medians"] = round(float(np.median(us, axis=0).sum()), 3)
    def means(rows):
        return {nm: round(float(us[rows, j].mean()), 3) for j, nm in enumerate(PARTS)} if rows.any() else None

    res["mean_in_view"] = means(sv)
    res["mean_out_of_view"] = means(~sv)
    res["steps_in_view"] = int(sv.sum())
    res["mean"] = {nm: round(float(us[:, j].mean()), 3) for j, nm in enumerate(PARTS)}
    res["p90"] = {nm: round(float(np.percentile(us[:, j], 90)), 3) for j, nm in enumerate(PARTS)}
    res["p99"] = {nm: round(float(np.percentile(us[:, j], 99)), 3) for j, nm in enumerate(PARTS)}
    res["sum_of_means"] = round(float(us.mean(axis=0).sum()), 3)
    if os.environ.get("PARTS_DUMP"):
        np.save(os.environ["PARTS_DUMP"], us)
    res["whole_step_us_fused"] = round(whole, 3)
    res["whole_step_us_five_calls"] = round(float(np.median(ab["five"])), 3)
    res["ab_rounds"] = {w: [round(x, 3) for x in xs] for w, xs in ab.items()}
    from rfc import native

    setup = build(cfg)
    hp, hk = native.NativeModel(setup.plant.model), native.NativeModel(setup.known.model)
    rng = np.random.default_rng(0)
    n = setup.known.nv
    fl = native.floor_block(hp, hk, setup.plant.flange_id, setup.known.flange_id, setup.q0, rng.normal(size=n) * 0.1,
                            rng.normal(size=n), rng.normal(size=n), 20000)
    res["floor_cpp_us"] = round(float(np.median(fl)) / 1e3, 3)
    res["loadavg_1m"] = round(os.getloadavg()[0], 2)
    print(json.dumps(res))


@njit
def _rdtsc_njit():
    return rdtsc()


def rdtsc_py() -> int:
    return _rdtsc_njit()


if __name__ == "__main__":
    main()
