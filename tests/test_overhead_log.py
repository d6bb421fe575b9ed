"""The log's unpacking in one pass over the rows (rfc.simulation._unpack_log, issue #19 brief run19 item 3) gives
the signals of the one-copy-a-signal reference (_unpack_log_numpy) bit for bit: the same keys in the same order,
shapes, dtypes, values and NaNs, on the paper run, a faulty sensor (NaNs where unseen), log_every = 7 (the
estimates from their own rows) and the Python loop; each signal is C-contiguous and no two share memory."""

from __future__ import annotations

import numpy as np
import pytest

from rfc import simulation
from rfc.errors import DivergenceError
from rfc.experiments import paper_config, with_changes
from rfc.setup import build


def _check(monkeypatch, cfg, duration):
    seen = []
    fast = simulation._unpack_log

    def both(setup, ctrl, loop, rows_pre, rows_post, rows, blocks=None):
        ref = simulation._unpack_log_numpy(setup, ctrl, loop, rows_pre, rows_post, rows)
        got = fast(setup, ctrl, loop, rows_pre, rows_post, rows, blocks=blocks)
        seen.append((ref, got, blocks is not None))
        return got

    monkeypatch.setattr(simulation, "_unpack_log", both)
    try:
        r = simulation.simulate(build(cfg), duration=duration)
    except DivergenceError as exc:
        r = exc.result
    (ref, got, had_blocks), = seen
    assert had_blocks
    assert list(got) == list(ref) == list(simulation.LOG_ORDER)
    spans = []
    for key in ref:
        a, b = ref[key], got[key]
        assert a.shape == b.shape and a.dtype == b.dtype and b.flags.c_contiguous, key
        assert a.tobytes() == b.tobytes(), key  # the same bits (NaN payloads too)
        if b.size:
            lo = b.__array_interface__["data"][0]
            spans.append((lo, lo + b.nbytes, key))
    spans.sort()
    for (a0, a1, ka), (b0, b1, kb) in zip(spans, spans[1:]):
        assert a1 <= b0, (ka, kb)  # no overlap: each signal its own memory
    return r


@pytest.mark.parametrize("changes, duration, expect", [
    ({}, 3.0, "compiled"),
    ({"camera": {"sensor": {"rate_hz": 250.0, "noise_std": 0.005, "dropout_p": 0.2, "latency_s": 0.01}}}, 3.0,
     "compiled"),
    ({"sim": {"log_every": 7}}, 2.0, "compiled"),
    ({"sim": {"loop": "python"}}, 2.5, "python"),
])
def test_unpack_same_bits(monkeypatch, changes, duration, expect):
    r = _check(monkeypatch, with_changes(paper_config(), changes), duration)
    assert r.loop == expect
    assert np.isnan(r.log["x_meas"]).any() and np.isfinite(r.log["x_meas"]).any()  # unseen and seen rows


def test_unpack_of_a_stopped_run(monkeypatch):
    cfg = with_changes(paper_config(), {"gains": {"alpha_r": 30.0}, "cartesian": {"seek": False}})
    r = _check(monkeypatch, cfg, 1.0)
    assert r.error.startswith("torque_limit at t = ") and 0 < len(r) < 1000


def test_log_rows_kept_between_runs_change_nothing(monkeypatch):
    """simulate's log rows are one per-thread buffer kept between runs: the second run writes into the first's
    buffer (the same memory), its log is the same bits as with a fresh buffer (RFC_LOG_ROWS_REUSE=0), and the
    first run's log is untouched by it (the signals are copies, not views of the rows)."""
    cfg = with_changes(paper_config(), {"camera": {"sensor": {"noise_std": 0.005}}})
    first = simulation.simulate(build(cfg), duration=3.0)
    kept = {k: v.copy() for k, v in first.log.items()}
    buf = simulation._log_rows._local.buf
    second = simulation.simulate(build(paper_config()), duration=2.5)  # (rows that fit in the first's buffer)
    assert simulation._log_rows._local.buf is buf
    for key in kept:
        assert kept[key].tobytes() == first.log[key].tobytes(), key
    monkeypatch.setenv("RFC_LOG_ROWS_REUSE", "0")
    fresh = simulation.simulate(build(paper_config()), duration=2.5)
    assert simulation._log_rows._local.buf is buf  # not replaced by a run that does not keep its rows
    for key in fresh.log:
        assert fresh.log[key].tobytes() == second.log[key].tobytes(), key
