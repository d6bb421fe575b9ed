"""The named layouts of the kernels' arrays (issue #15 item 1): rfc.layout, rfc.law's and rfc.sensor's tables.

The tables generate the packing, the views, record_layout and the log's descriptions; these tests
check that each named field round-trips through them, that the compiled accessors read what the
Python ones read, that a name not in a table is refused by name, that a cached kernel follows the
files it inlines (docs/quirks.md), and that the log of two short runs equals the one main computed
before the layout (tests/data/layout_reference.npz, made by tests/data/make_layout_reference.py).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from numba import njit
from numba.core.errors import TypingError

from rfc import law, sensor
from rfc.camera import PinholeCamera
from rfc.experiments import paper_config, with_changes
from rfc.layout import Layout, fixed_accessors
from rfc.setup import build
from rfc.simulation import LOG_ORDER, LOOP, _signals, simulate

HERE = Path(__file__).resolve().parent
FIXED = (law.PAR, law.DIAG, law.DIMS, sensor.SENSOR_C, sensor.SENSOR_ST, sensor.RING_ENTRY, sensor.OCCLUDER)
SIZED = (law.STATE, law.PMAT, law.IDX, LOOP)


@pytest.fixture(scope="module")
def ctrl():
    return build(paper_config()).controller


@pytest.mark.parametrize("table", FIXED + SIZED, ids=lambda t: t.name)
def test_each_table_is_contiguous_and_packs_and_unpacks_every_field(table):
    dims = {"n": 3, "nd": 5, "nk": 4, "nz": 2, "nq": 3, "lat": 2, "n_traj": 7}
    slots = table.slots(dims) if not table.fixed or all(r.size is not None for r in table.rows) else None
    if slots is None:  # a fixed table with a tail: the tail gets 6 entries here
        slots = {r.name: (table.offset[r.name], 6 if r.size is None else r.size) for r in table.rows}
    o = table.start
    for r in table.rows:
        assert slots[r.name][0] == o, (table.name, r.name)
        o += slots[r.name][1]
    arr = np.zeros(o)
    rng = np.random.default_rng(0)
    values = {name: rng.standard_normal(m) for name, (a, m) in slots.items()}
    table.pack(arr, values, dims)
    back = table.unpack(arr, dims)
    for name, v in values.items():
        np.testing.assert_array_equal(back[name][:v.size], v)
    assert len(set(table.names)) == len(table.names)


def test_every_state_field_round_trips_through_the_controllers_views_and_records(ctrl):
    S = ctrl._S
    saved = S.copy()
    try:
        S[:] = np.arange(S.size, dtype=float)  # each entry its own value
        dims = ctrl._dims()
        layout = ctrl.record_layout()
        for row in law.STATE.rows:
            v = ctrl.state_field(row.name)
            assert v.size == law.STATE.size_of(row.name, dims)
            start = int(v[0])  # the entry's own index: where the table says the field is
            assert start == ctrl._slots[row.name][0]
            assert start == ctrl._I[law.I_STATE + law.STATE.index[row.name]]  # what the kernels' seg reads
            if row.logged:
                rec, a, m = layout[row.name]
                block = ctrl.pre_record if rec == "pre" else ctrl.post_record
                np.testing.assert_array_equal(block[a:a + m], v)
        # the public views are the table's fields
        for prop, field in (("theta_d", "theta_d"), ("theta_k", "theta_k"), ("theta_z", "theta_z"),
                            ("diag", "diag"), ("flange_position", "r"), ("s_hat", "s_hat"), ("qr_d", "qr_d"),
                            ("qr_dd", "qr_dd"), ("tau", "tau_cmd"), ("x_hat", "x_hat"), ("mod_d", "mod_d")):
            np.testing.assert_array_equal(getattr(ctrl, prop), ctrl.state_field(field))
        for prop, field in (("clock", "clock"), ("clock_rate", "clock_rate"), ("fade", "fade"),
                            ("dissipation", "dissipation"), ("adapt_factor", "adapt_factor"),
                            ("confidence", "confidence"), ("vision", "vision"), ("prediction_s", "prediction_s")):
            assert getattr(ctrl, prop) == ctrl.state_field(field)[0]
        assert ctrl.w == ctrl.state_field("diag")[law.DIAG.offset["w"]]
        # the records hold exactly the fields logged pre and post, in table order
        logged = [r.name for r in law.STATE.rows if r.logged]
        assert list(layout) == logged
        assert ctrl.records.size == sum(layout[k][2] for k in logged)
    finally:
        S[:] = saved


def test_the_parameters_are_packed_where_the_tables_say(ctrl):
    P, I = ctrl._P, ctrl._I
    g, reg, box = ctrl.gains, ctrl.regions, ctrl.box
    assert law.par(P, "k_p") == g.k_p and law.par(P, "alpha_r") == g.alpha_r
    assert law.par(P, "kappa") == reg.kappa and law.par(P, "delta") == reg.delta
    np.testing.assert_array_equal(law.parv(P, "x_E"), reg.x_E)
    np.testing.assert_array_equal(law.parv(P, "box_half"), box.half)
    np.testing.assert_array_equal(law.parv(P, "x_c"), ctrl.trajectory.centre)
    assert law.par(P, "dt") == ctrl.dt and law.par(P, "T_w") == ctrl.T_w
    assert law.par(P, "latency_steps") == ctrl.latency_steps
    assert P.size == law.NP + law.PMAT.total(ctrl._dims())
    n, nd, nk, nz = ctrl.n, ctrl.base_d.n_base, ctrl.kin.n_k, ctrl.kin.n_z
    assert [law.dim(I, k) for k in ("n", "nd", "nk", "nz")] == [n, nd, nk, nz]
    np.testing.assert_array_equal(law.mat(P, I, "K_s").reshape(n, n), ctrl.K_s)
    np.testing.assert_array_equal(law.mat(P, I, "L_d").reshape(nd, nd), ctrl.L_d)
    np.testing.assert_array_equal(law.mat(P, I, "L_k").reshape(nk, nk), ctrl.L_k)
    np.testing.assert_array_equal(law.mat(P, I, "effort"), ctrl.effort)
    np.testing.assert_array_equal(law.ivec(I, "idx_k"), ctrl.kin.idx_k)
    np.testing.assert_array_equal(law.ivec(I, "idx_d"), ctrl.idx_d)
    assert I.size == law.N_I + nk + nz + nd


def _reader(table: Layout, get, view):
    """A kernel that reads every field of a fixed table by name (generated: the names must be literals)."""
    lines = ["def read(a, out):", "    i = 0"]
    for r in table.rows:
        if r.size == 1:
            lines += [f"    out[i] = get(a, {r.name!r})", "    i += 1"]
        elif r.size is not None:
            lines += [f"    v = view(a, {r.name!r})", "    for j in range(v.shape[0]):",
                      "        out[i] = v[j]", "        i += 1"]
    lines.append("    return i")
    ns = {"get": get, "view": view}
    exec("\n".join(lines), ns)  # noqa: S102 - the test's own generated source
    return njit(ns["read"]), ns["read"]


@pytest.mark.parametrize("which", ["PAR", "DIAG", "SENSOR_C", "SENSOR_ST"])
def test_the_compiled_accessors_read_what_the_python_ones_read(which):
    table, get, view = {"PAR": (law.PAR, law.par, law.parv), "DIAG": (law.DIAG, law.dget, law.dview),
                        "SENSOR_C": (sensor.SENSOR_C, sensor.cget, sensor.cview),
                        "SENSOR_ST": (sensor.SENSOR_ST, sensor.sget, sensor.sview)}[which]
    a = np.random.default_rng(1).standard_normal(table.end + 6)
    fast, slow = _reader(table, get, view)
    out_f, out_s = np.full(table.end, np.nan), np.full(table.end, np.nan)
    assert fast(a, out_f) == slow(a, out_s) == table.end
    np.testing.assert_array_equal(out_f, out_s)
    np.testing.assert_array_equal(out_f, a[:table.end])  # the fields tile the record, in order


def test_a_name_not_in_the_table_is_refused_by_name_when_compiling():
    get, put, view = fixed_accessors(Layout("demo", [("k_p", 1, False, "1", "a gain")]), "demo")

    @njit
    def bad(a):
        return get(a, "k_q")

    with pytest.raises(TypingError, match=r"layout demo has no field 'k_q'; it has k_p"):
        bad(np.zeros(1))
    with pytest.raises(KeyError, match="layout demo has no field 'k_q'"):
        get(np.zeros(1), "k_q")


def test_the_sensor_constants_are_packed_where_the_table_says():
    cam = PinholeCamera.psd((0.0, 0.0, 0.0), 1.1)
    occ = [[-1.0, -2.0, 1.0, 2.0], [0.0, 0.0, 0.5, 0.5, 1.0, 2.0]]
    s = sensor.CameraSensor(cam, rate_hz=500.0, noise_std=0.01, latency_s=0.01, dropout_p=0.1,
                            dropout_burst_s=0.01, occluders=occ)
    C, st = s.kernel_arrays()
    np.testing.assert_array_equal(sensor.cview(C, "proj"), cam.projection_matrix.ravel())
    np.testing.assert_array_equal(sensor.cview(C, "bounds"), cam.sensor)
    assert sensor.cget(C, "rate_hz") == 500.0 and sensor.cget(C, "latency_s") == 0.01
    assert sensor.cget(C, "n_occluders") == 2
    rows = sensor.cview(C, "occluders").reshape(2, sensor.OCCLUDER.end)
    np.testing.assert_array_equal(rows[0], [-1.0, -2.0, 1.0, 2.0, -np.inf, np.inf])
    np.testing.assert_array_equal(rows[1], occ[1])
    assert st.size == sensor.cget(C, "drop_off") + 2 * sensor.cget(C, "drop_pairs")
    assert sensor.cget(C, "ring_off") == sensor.SENSOR_ST.end
    assert sensor.sget(st, "why") == s.why == sensor.WHY_WAITING


def test_the_log_descriptions_come_from_the_tables():
    spec = _signals(2, 5, 7, 3)
    assert tuple(spec) == LOG_ORDER
    for row in law.STATE.rows:
        if row.logged and row.name != "diag":
            assert spec[row.name][1] == row.meaning
    for row in law.DIAG.rows:
        if row.logged:
            assert spec[row.name] == (() if row.size == 1 else (row.size,), row.meaning)
    assert spec["theta_d"][0] == (5,) and spec["theta_k"][0] == (7,) and spec["q"][0] == (2,)
    assert _signals(1, 1, 1, 1)["theta_z"][0] == (1,)  # a one-parameter vector stays a vector


@pytest.fixture(scope="module")
def reference():
    return np.load(HERE / "data" / "layout_reference.npz")


@pytest.mark.parametrize("case", ["paper", "faults"])
def test_the_log_equals_mains_before_the_layout(reference, case):
    """Bit for bit: the 4 s paper run and a 4 s run with noise, latency, dropout and an occluder, against
    the logs of the integer-offset code before the layout (main at 325bdcb; since the merges of issue
    #15's trajectories and #16's observer, the `faults` branch at d11c7ff, old-style code that carries
    both behaviours: its logs equal the traj branch's on the paper case bit for bit). After a change of
    behaviour, regenerate: python tests/data/make_layout_reference.py OUT."""
    spec = importlib_ref()
    cfg = with_changes(paper_config(), spec.CASES[case])
    log = simulate(build(cfg), duration=4.0).log
    keys = sorted(k.split("/", 1)[1] for k in reference.files if k.startswith(case + "/"))
    assert sorted(log) == keys
    for k in keys:
        np.testing.assert_array_equal(log[k], reference[f"{case}/{k}"], err_msg=k)


def importlib_ref():
    path = HERE / "data" / "make_layout_reference.py"
    src = path.read_text().split("out = {}")[0]  # the cases only, not the run
    ns = {}
    exec(compile(src, str(path), "exec"), ns)  # noqa: S102
    return type("Ref", (), ns)


KERNEL = '''
from numba import njit
import dep
from rfc.layout import follow_sources

@njit(cache=True)
def k(x):
    return dep.f(x)

FOLLOW = {follow}
if FOLLOW:
    follow_sources((k,), dep)
print(k(1.0))
'''
DEP = '''
from numba import njit

@njit(cache=True)
def f(x):
    return x + {c}
'''


def _run(tmp: Path, follow: bool, c: float) -> float:
    (tmp / "dep.py").write_text(textwrap.dedent(DEP.format(c=c)))
    (tmp / "kern.py").write_text(textwrap.dedent(KERNEL.format(follow=follow)))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp), str(HERE.parent)]))
    out = subprocess.run([sys.executable, str(tmp / "kern.py")], capture_output=True, text=True, env=env, cwd=tmp)
    assert out.returncode == 0, out.stderr
    return float(out.stdout.split()[-1])


@pytest.mark.parametrize("follow", [False, True])
def test_a_cached_kernel_follows_the_file_it_inlines_only_with_follow_sources(tmp_path, follow):
    """The quirk of docs/quirks.md and its fix: numba keys a cached kernel on its own file, so after
    the callee's file changes, the caller's cache keeps the old callee (stale 2.0) unless
    follow_sources names that file (3.0)."""
    assert _run(tmp_path, follow, 1.0) == 2.0
    assert _run(tmp_path, follow, 2.0) == (3.0 if follow else 2.0)
