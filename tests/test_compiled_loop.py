"""rfc.compiled: the closed loop compiled end to end gives the Python loop's log to round-off.

The Python loop (``sim.loop = "python"``, Pinocchio's Python API) is the reference. Each case runs the
same config twice, once per loop, and compares every logged signal (NaN where the other has NaN), the
number of steps, and the error text of a stopped run (the same step, the same outcome): the paper run
(its seek in the kernel, rfc.seek.seek_update), robustness draws whose seek moves the box to positions of
its tour and takes a guided shift (Python's Seek.update for that step, then the kernel), a faulty sensor (noise blocks
and dropout blocks drawn in Python mid-run, latency), a noisy 30 Hz camera, the UR5, log_every > 1 with
saturation, a divergence and a torque stop. Skipped, with the reason, only when the native library
cannot be built (scripts/test.sh builds it first).
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import numpy as np
import pytest

from rfc import compiled, config, native
from rfc.errors import ConfigError, DivergenceError
from rfc.experiments import PAPER_TOML, paper_config, with_changes
from rfc.setup import build
from rfc.simulation import ClosedLoop, simulate

UR5_TOML = PAPER_TOML.with_name("ur5.toml")


@pytest.fixture(scope="module", autouse=True)
def _native_or_skip():
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        lib = native.load()
    if lib is None:
        pytest.skip("the native library is unavailable: " + ("; ".join(str(x.message) for x in w) or "load() is None"))


def _run(cfg, kind, duration):
    cfg = with_changes(cfg, {"sim": {"loop": kind}})
    s = build(cfg)
    try:
        return simulate(s, duration=duration)
    except DivergenceError as exc:
        return exc.result


def _same_logs(cfg, duration, expect_error=False):
    a = _run(cfg, "python", duration)
    b = _run(cfg, "compiled", duration)
    assert a.loop == "python" and b.loop == "compiled"
    assert a.steps == b.steps and len(a) == len(b) and len(a) > 0
    assert a.error == b.error
    assert bool(a.error) == expect_error, a.error
    assert list(a.log) == list(b.log)
    for key in a.log:
        x, y = a.log[key], b.log[key]
        assert x.shape == y.shape, key
        np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-13, equal_nan=True, err_msg=key)
    return a, b


def test_paper_run_same_log():
    a, b = _same_logs(paper_config(), 4.0)
    seek = b.setup.controller.seek
    assert seek is not None and not seek.active, "the seek ended within the run: the kernel ran the rest"
    assert np.any(a.log["seen"] == 1.0) and np.any(a.log["seen"] == 0.0)


def _robustness_draw(index):
    from rfc.experiments import as_config
    from rfc.sweep import load_spec, plan

    return as_config(plan(load_spec(PAPER_TOML.with_name("robustness.toml")))[index].config)


@pytest.mark.parametrize("index, visited, guided", [(4, 3, 1), (2, 0, 1)])
def test_seek_in_the_kernel_same_log(monkeypatch, index, visited, guided):
    """The seek's steps run in the kernel (never on the Python loop), its tour and guided shift included: the
    same log bit for bit as the Python loop's (the seek's arithmetic is Seek.update's) and the same seek."""
    from rfc import simulation

    cfg = _robustness_draw(index)
    a = _run(cfg, "python", 10.0)
    monkeypatch.setattr(simulation, "_python_loop", lambda *a, **k: pytest.fail("the Python loop ran a step"))
    b = _run(cfg, "compiled", 10.0)
    assert a.loop == "python" and b.loop == "compiled" and a.steps == b.steps and a.error == b.error == ""
    sa, sb = a.setup.controller.seek.summary(), b.setup.controller.seek.summary()
    assert sa == sb and sa["state"] == "found" and (sa["visited"], sa["guided"]) == (visited, guided), sa
    assert np.array_equal(a.setup.controller.box.centre, b.setup.controller.box.centre)
    assert list(a.log) == list(b.log)
    for key in a.log:
        np.testing.assert_array_equal(b.log[key], a.log[key], err_msg=key)  # NaN where NaN: the same bits
    assert np.ptp(a.log["box_centre"][:, 0]) > 0.01  # the box moved


def test_seek_on_the_python_loop_still_the_same(monkeypatch):
    """compiled.SEEK_COMPILED = False (the seek's steps on the Python loop, then the kernel) is the same log."""
    cfg = _robustness_draw(4)
    a = _run(cfg, "compiled", 10.0)
    monkeypatch.setattr(compiled, "SEEK_COMPILED", False)
    b = _run(cfg, "compiled", 10.0)
    for key in a.log:
        np.testing.assert_array_equal(b.log[key], a.log[key], err_msg=key)


def test_faulty_sensor_same_log():
    cfg = with_changes(paper_config(), {"camera": {"sensor": {"rate_hz": 250.0, "noise_std": 0.005, "dropout_p": 0.2,
                                                              "dropout_burst_s": 0.02, "latency_s": 0.01}}})
    a, _ = _same_logs(cfg, 12.0)
    why = a.log["sensor_why"]
    assert np.any(why == 2.0), "frames were dropped"
    assert np.sum(a.log["seen"]) * 2 / 250.0 > 0  # seen at all
    # more than one noise block (4096 normals) was used: refills happened inside the run
    assert np.count_nonzero(np.diff(a.log["meas_age"][np.isfinite(a.log["meas_age"])]) < 0) > 2048


def test_noisy_30hz_same_log():
    cfg = with_changes(paper_config(), {"camera": {"sensor": {"rate_hz": 30.0, "noise_std": 0.005}}})
    _same_logs(cfg, 6.0)


def test_ur5_same_log():
    _same_logs(config.load(UR5_TOML), 1.5)


def test_log_every_and_saturation_same_log():
    cfg = with_changes(paper_config(), {"gains": {"alpha_r": 300.0},
                                        "sim": {"saturate": True, "torque_limit_factor": 0.0, "log_every": 7}})
    a, _ = _same_logs(cfg, 0.5)
    assert np.any(np.abs(a.log["tau_cmd"]) > a.setup.known.effort_limit)  # the clip acted


# the stops below happen without the seek (cartesian.seek = false), so inside the compiled kernel


def test_divergence_stops_at_the_same_step():
    cfg = with_changes(paper_config(), {"gains": {"alpha_r": 30.0}, "cartesian": {"seek": False},
                                        "sim": {"max_joint_speed": 20.0, "torque_limit_factor": 0.0}})
    a, b = _same_logs(cfg, 5.0, expect_error=True)
    assert b.error.startswith("diverged at t = ") and 10 < len(b) < 5000


def test_torque_stop_at_the_same_step():
    cfg = with_changes(paper_config(), {"gains": {"alpha_r": 30.0}, "cartesian": {"seek": False}})
    a, b = _same_logs(cfg, 1.0, expect_error=True)
    assert b.error.startswith("torque_limit at t = ") and "exceeds sim.torque_limit_factor" in b.error
    assert 10 < len(b) < 1000


def test_ineligible_runs_take_the_python_loop_warned_once_when_compiled_was_asked(monkeypatch):
    """"auto" falls back in silence; "compiled" asked by name and not taken says so, once a process per reason
    (issue #19's newcomer, finding 7: the Kinova's nq != nv ran Python without a word)."""
    from rfc import simulation as sim_mod
    from rfc.errors import LoopFallback

    monkeypatch.setattr(sim_mod, "_FALLBACK_WARNED", set())
    cfg = with_changes(paper_config(), {"sim": {"loop": "compiled", "qr_dd": "exact"}})
    s = build(cfg)
    assert "qr_dd" in compiled.ineligible(s, ClosedLoop(s))
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        runs = [simulate(build(cfg), duration=0.05) for _ in range(2)]
    assert [r.loop for r in runs] == ["python", "python"]
    fell = [x for x in w if issubclass(x.category, LoopFallback)]
    assert len(fell) == 1 and "sim.qr_dd = 'exact'" in str(fell[0].message), [str(x.message) for x in w]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        quiet = simulate(build(with_changes(cfg, {"sim": {"loop": "auto"}})), duration=0.05)
    assert quiet.loop == "python"
    auto = simulate(build(with_changes(paper_config(), {"sim": {"loop": "auto"}})), duration=0.05)
    assert auto.loop == "compiled"


def test_bad_loop_value_names_the_key():
    with pytest.raises(ConfigError, match="sim.loop"):
        build(with_changes(paper_config(), {"sim": {"loop": "fast"}}))


def test_the_kernel_is_cached_on_disk():
    """The C functions are arguments of the kernel, not constants: a second process loads it from numba's cache."""
    code = ("from rfc.experiments import paper_config, with_changes; from rfc.setup import build; "
            "from rfc.simulation import simulate; import rfc.compiled as c; "
            "r = simulate(build(with_changes(paper_config(), {'cartesian': {'seek': False}})), duration=0.01); "
            "print(r.loop, sum(c.loop_kernel.stats.cache_hits.values()), sum(c.loop_kernel.stats.cache_misses.values()))")
    outs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=os.environ.copy(),
                           timeout=600) for _ in range(2)]
    assert outs[0].returncode == 0, outs[0].stderr
    assert outs[1].returncode == 0, outs[1].stderr
    assert outs[1].stdout.split() == ["compiled", "1", "0"], outs[1].stdout


def test_without_the_native_build_the_python_loop_runs_with_one_warning(monkeypatch):
    from rfc.native import _build as nbuild

    monkeypatch.setattr(native, "_tried", False)  # as in a fresh process where the library is not built
    monkeypatch.setattr(native, "_lib", None)
    monkeypatch.setattr(native, "cached_library", lambda: None)
    monkeypatch.setattr(native, "build_library", lambda: nbuild.warn_once("no C++ compiler (test)"))
    monkeypatch.setattr(nbuild, "_warned", False)
    cfg = with_changes(paper_config(), {"cartesian": {"seek": False}})
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        runs = [simulate(build(cfg), duration=0.05) for _ in range(2)]
    assert [r.loop for r in runs] == ["python", "python"]
    unavailable = [x for x in w if issubclass(x.category, native.NativeUnavailable)]
    assert len(unavailable) == 1 and "no C++ compiler (test)" in str(unavailable[0].message)


def test_seek_update_is_seek_update_step_by_step():
    """rfc.seek.seek_update against Seek.update on the same random walk of the flange and the measurement
    (seen, unseen, inside the reference region or not), through settling, moving, the guided shift (Python's
    update when the kernel hands it back), a pass through the region and the end of the tour: the same state,
    the same bits, after every step."""
    from rfc import seek as sk_mod
    from rfc.setup import build

    s = build(with_changes(paper_config(), {"cartesian": {"seek_speed": 0.5}}))
    ref = s.controller.seek
    rg = ref.regions
    rng = np.random.default_rng(3)
    ends, guided, seen_states = [], 0, set()
    for trial in range(4):
        ref.reset()
        ref.settle_s = 0.02 if trial < 3 else 0.01
        twin = type(ref).__new__(type(ref))
        twin.__dict__.update(ref.__dict__)
        twin.max_guided = 2 * trial  # trial 0: no guided shift, the tour to its end (exhausted)
        ref.max_guided = twin.max_guided
        twin.reset()
        par, centres, mask, x_E, semi = sk_mod.pack_params(twin)
        st, work, grad = np.zeros(sk_mod.SK_SIZE), np.zeros(sk_mod.SK_SIZE), np.zeros(2)
        sk_mod.pack_state(twin, st)
        r = ref.start.copy()
        states, python_steps = set(), 0
        for k in range(20000):
            t = k * ref.dt
            r = r + rng.normal(0.0, 2e-5 if rng.random() < 0.99 else 1e-3, 3)
            mode = rng.random()
            p_none, p_far = ((0.5, 0.5), (0.5, 0.4), (0.3, 0.3), (0.2, 0.1))[trial]  # the rest: inside
            if mode < p_none:
                x = None
            elif mode < p_none + p_far:  # seen, outside the reference region: a settled box is guided
                x = rg.x_E + 1.2 * rg.a
            else:
                x = rg.x_E + rng.normal(0.0, 0.02, 2)
            moved_ref = ref.update(t, r, x)
            got = sk_mod.seek_update(st, work, par, centres, mask, x_E, semi, rg.n_E, t, r,
                                     np.zeros(2) if x is None else x, x is not None, grad)
            if got == sk_mod.SEEK_PYTHON:
                python_steps += 1
                sk_mod.unpack_state(twin, st)
                got = int(twin.update(t, r, x))
                sk_mod.pack_state(twin, st)
            assert got == int(moved_ref), k
            sk_mod.unpack_state(twin, st)
            for key in ("state", "next", "settled_for", "tick", "inside_for", "path_m", "found_s", "exhausted_s",
                        "visited", "guided"):
                assert getattr(twin, key) == getattr(ref, key), (trial, k, key)
            for key in ("r_prev", "target", "centre"):
                a, b = getattr(twin, key), getattr(ref, key)
                assert (a is None) == (b is None) and (a is None or np.array_equal(a, b)), (trial, k, key)
            states.add(ref.state)
            if not ref.active:
                break
        assert python_steps == ref.guided
        assert not ref.active, (trial, ref.summary())
        ends.append(ref.state)
        seen_states.update(states)
        guided += ref.guided
        if trial == 0:
            assert ref.state == "exhausted" and ref.visited == len(ref.centres)
    assert "found" in ends and guided > 0 and "moving" in seen_states, (ends, guided, seen_states)
