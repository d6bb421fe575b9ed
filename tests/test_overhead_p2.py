"""The pre-flight's P2 by the compiled solver (issue #19, brief run19 item 2) gives the same verdicts as
:func:`rfc.design.solve_tip` one solve at a time.

:func:`rfc.design.solve_tip_chains` runs the same Gauss-Newton chains in numba, with the flange kinematics
through the native C ABI (``rfc_frame_jacobian``, the wheel's own computeFrameJacobian) and the 2x2 / 3x3
normal equations by elimination with partial pivoting instead of LAPACK: so q agrees to round-off, not bit
for bit. Stated tolerance: the flange position at each solution within 1e-9 m of the Python solver's (2.2e-16
measured on the robustness set), the same hypotheses solved (error below 1e-6 on both or on neither), the
same box verdict for each, and the same P2 finding, word for word, on robustness draws.
"""

from __future__ import annotations

import numpy as np
import pytest

from rfc import design, native, preflight
from rfc.robot import RobotModel

pytestmark = pytest.mark.skipif(not native.available(), reason="rfc.native is not built")


def _compare(known, tools, targets, q_c, mask):
    """Both solvers on the same chains: the number of hypotheses solved."""
    got = design.solve_tip_chains(known, tools, targets, q_c, mask, iterations=40)
    assert got is not None
    errs, flanges = got
    solved = 0
    for t, target in enumerate(targets):
        q_prev = q_c
        for j, p in enumerate(tools):
            q, err = design.solve_tip(known, p, target, q_prev, mask, iterations=40)
            assert (err > 1e-6) == (errs[t, j] > 1e-6), (t, j, err, errs[t, j])
            if err > 1e-6:
                continue
            q_prev = q
            solved += 1
            np.testing.assert_allclose(flanges[t, j], known.kinematics(q)[0], rtol=0, atol=1e-9)
    return solved


@pytest.mark.parametrize("name", ["scara", "ur5"])
def test_chains_agree_with_solve_tip(name):
    from tests.conftest import SCARA_URDF

    if name == "scara":
        known, masks = RobotModel.from_urdf(SCARA_URDF, "flange"), [(1.0, 1.0, 0.0)]
    else:
        known, masks = RobotModel.from_example_robot_data("ur5"), [(1.0, 1.0, 1.0), (1.0, 1.0, 0.0)]
    rng = np.random.default_rng(7)
    lo, hi = np.maximum(known.lower, -3.0), np.minimum(known.upper, 3.0)
    for mask in masks:
        q_c = rng.uniform(lo, hi)
        r0 = known.kinematics(q_c)[0]
        # reachable targets near the start's flange and a few far away (unreachable: error above 1e-6)
        targets = np.vstack([r0 + rng.normal(0.0, 0.05, (6, 3)), r0 + np.array([[5.0, 0.0, 0.0], [0.0, -4.0, 1.0]])])
        tools = rng.normal(0.0, 0.03, (4, 3))
        solved = _compare(known, tools, targets, q_c, mask)
        assert solved >= 4 * 4  # most reachable chains are solved (the check is not vacuous)


def test_chains_refuse_what_they_do_not_do():
    known = RobotModel.from_example_robot_data("kinova")  # continuous joints: nq != nv, solve_tip's path
    assert design.solve_tip_chains(known, np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(known.nq), (1.0, 1.0, 1.0)) \
        is None


def test_p2_same_finding_on_robustness_draws(monkeypatch):
    """The P2 finding of the pre-flight, compiled and not, on the first robustness draws that are not skipped."""
    from rfc.experiments import as_config
    from rfc.sweep import load_spec, plan, start_skip_reason

    seen = []
    orig = preflight._p2

    def both(rep, *args, compiled=None):
        reps = []
        for c in (True, False):
            r = preflight.Report(cfg={}, designed={})
            orig(r, *args, compiled=c)
            reps.append([(f.check, f.level, f.message) for f in r.findings])
        seen.append(reps)
        return orig(rep, *args, compiled=True)

    monkeypatch.setattr(preflight, "_p2", both)
    runs = plan(load_spec("rfc/experiments/robustness.toml"))
    checked = 0
    for r in runs[:8]:
        if start_skip_reason(r.config)[0] is not None:
            continue
        preflight.check(as_config(r.config))
        checked += 1
        if checked == 3:
            break
    assert checked == 3 and len(seen) == 3
    for compiled, python in seen:
        assert compiled == python and len(compiled) == 1 and compiled[0][0] == "P2"


def test_jacobian_ceiling_kept_same_bits_and_once_a_draw(monkeypatch):
    """design.jacobian_ceiling is kept (rfc.cache) under a key of all its inputs: the skip check and the
    pre-flight of one robustness draw compute it once, and give the value of an uncached computation bit for
    bit; a configuration changed in its last bit is a fresh computation."""
    from rfc import cache
    from rfc.experiments import as_config
    from rfc.sweep import load_spec, plan, start_skip_reason

    calls = []
    orig = design.jacobian_ceiling

    def counted(*a, **k):
        calls.append(a)
        return orig(*a, **k)

    monkeypatch.setattr(design, "jacobian_ceiling", counted)
    runs = plan(load_spec("rfc/experiments/robustness.toml"))
    cfg = next(r.config for r in runs[:8] if start_skip_reason(r.config)[0] is None)
    cache.clear()
    calls.clear()
    start_skip_reason(cfg)
    rep = preflight.check(as_config(cfg))
    assert len(calls) == 1
    kept = rep.cfg["_design"]["adaptation.jacobian_ceiling"]
    known, cameras, tools, cam_nom, p_nom, configs, regions = calls[0]
    E, how = orig(known, cameras, tools, cam_nom, p_nom, configs, regions)
    assert kept == round(E, 6) and how["states"] > 0
    E1, how1 = design._jacobian_ceiling_kept(*calls[0])
    assert (E1, how1) == (E, how) and len(calls) == 1  # from the cache, the same bits
    bumped = [q.copy() for q in configs]
    bumped[0][0] = np.nextafter(bumped[0][0], np.inf)
    design._jacobian_ceiling_kept(known, cameras, tools, cam_nom, p_nom, bumped, regions)
    assert len(calls) == 2  # a changed input: computed again
    monkeypatch.setenv("RFC_CACHE", "0")
    calls.clear()
    start_skip_reason(cfg)
    rep0 = preflight.check(as_config(cfg))
    assert len(calls) == 2 and rep0.cfg["_design"]["adaptation.jacobian_ceiling"] == kept


def _ceiling_before(known, cameras, tools, camera_nominal, nominal_offset, configurations, regions, margin=1.5):
    """design.jacobian_ceiling's loop as it was before the tip Jacobians were made once per (q, tool)."""
    p0 = np.asarray(nominal_offset, float)
    Pi0 = camera_nominal.projection_matrix
    top, states = 1.0, 0
    for q in configurations:
        r, R = known.kinematics(q)[:2]
        for p in tools:
            tip = r + R @ np.asarray(p, float)
            for cam in cameras:
                x = cam.measure(tip)
                if x is None or not regions.f_E(np.asarray(x[:2], float)) < 0:
                    continue
                J0 = design.image_jacobian(known, q, x[:2], Pi0, p0)
                if np.linalg.matrix_rank(J0) < 2:
                    continue
                M = design.image_jacobian(known, q, x[:2], cam.projection_matrix, p) @ np.linalg.pinv(J0)
                top = max(top, float(np.linalg.eigvalsh(0.5 * (M + M.T))[-1]))
                states += 1
    return margin * top, states


def test_jacobian_ceiling_same_bits_as_before(monkeypatch):
    """The ceiling with each tip Jacobian made once per (q, tool) is the loop of before, bit for bit, on two
    robustness draws (E and the number of states)."""
    from rfc.experiments import as_config
    from rfc.sweep import load_spec, plan, start_skip_reason

    calls = []
    orig = design.jacobian_ceiling

    def counted(*a, **k):
        calls.append(a)
        return orig(*a, **k)

    monkeypatch.setattr(design, "jacobian_ceiling", counted)
    monkeypatch.setenv("RFC_CACHE", "0")
    runs = plan(load_spec("rfc/experiments/robustness.toml"))
    for r in runs[:3]:
        calls.clear()
        start_skip_reason(r.config)
        assert calls
        E, how = orig(*calls[0])
        E0, states0 = _ceiling_before(*calls[0])
        assert E == E0 and how["states"] == states0 > 0
        assert E > 1.5  # a hypothesis above the nominal's λ = 1: the maximum is not the floor
