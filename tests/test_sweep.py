"""Sweeps (rfc.sweep, rfc sweep): the sweep file, the plan, the run function, the engines,
resuming, failures and the table. Every run here simulates 1-2 s."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rfc import cli, sweep
from rfc.errors import ConfigError
from rfc.experiments import paper_config, with_changes

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "rfc" / "experiments" / "sweep_small.toml"


# ---------------------------------------------------------------- task functions the workers import
def _mark(task):
    """A marker file per computed run, in the folder the config's description names."""
    desc = task["config"]["description"]
    if desc.startswith("markers:"):
        Path(desc[len("markers:"):], f"{task['key']}-{uuid.uuid4().hex}").touch()


def counting_task(task):
    """sweep._task, leaving a marker file per computed run."""
    _mark(task)
    return sweep._task(task)


def crashing_task(task):
    """Kills its worker process when the config's name is 'crash'."""
    _mark(task)
    if task["config"]["name"] == "crash":
        os._exit(3)
    return sweep._task(task)


def hanging_task(task):
    """Marks its worker's pid, then runs for a minute (the sweep is killed meanwhile)."""
    folder = Path(task["config"]["description"].split("markers:", 1)[1])
    (folder / f"pid-{os.getpid()}").touch()
    time.sleep(60.0)
    return sweep._task(task)


@pytest.fixture
def markers(tmp_path):
    folder = tmp_path / "markers"
    folder.mkdir()
    return folder


def computed(markers, keys) -> dict:
    keys = set(keys)
    out = {k: 0 for k in keys}
    for p in markers.iterdir():
        k = p.name.split("-")[0]
        if k in keys:
            out[k] += 1
    return out


@pytest.fixture(scope="module")
def dask_cluster():
    from rfc.sweep import local_cluster

    cluster = local_cluster(2)  # as `rfc sweep --workers 2` starts it
    yield cluster
    cluster.close()


def test_the_local_cluster_quiets_dask_s_periodic_work_in_its_workers_and_scheduler(dask_cluster):
    """rfc's LocalCluster config reaches the worker processes (they take it when they start)
    and the scheduler: no statistical profiler in the workers, slower health ticks, one retry."""
    import dask
    from distributed import Client

    from rfc.sweep import LOCAL_CLUSTER_CONFIG

    keys = list(LOCAL_CLUSTER_CONFIG)
    with Client(dask_cluster) as client:
        seen = client.run(lambda: [dask.config.get(k) for k in keys])
        sched = client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures)
    assert len(seen) == 2
    for worker, values in seen.items():
        assert dict(zip(keys, values)) == LOCAL_CLUSTER_CONFIG, worker
    assert LOCAL_CLUSTER_CONFIG["distributed.worker.profile.enabled"] is False
    assert sched == 1
    assert dask.config.get("distributed.worker.profile.enabled") is True  # the caller's config is left as it was


def write_spec(tmp_path: Path, body: str, name: str = "s.toml", duration: float = 1.0, markers=None) -> Path:
    p = tmp_path / name
    mark = f'description = "markers:{markers}"\n' if markers else ""
    p.write_text(f'base = "paper"\n{body}\n[overrides]\n"sim.duration" = {duration}\n{mark}')
    return p


# ---------------------------------------------------------------- the sweep file
@pytest.mark.parametrize("body, key, words", [
    ("colour = 1", "colour", "unknown"),
    ('[axes]\n"gains.k_X" = [1.0]', "axes.gains.k_X", "k_T"),
    ('[axes]\n"gain.k_T" = [1.0]', "axes.gain.k_T", "gains"),
    ('[axes]\n"gains" = [1.0]', "axes.gains", "gains.k_T"),
    ('[axes]\n"gains.k_T.0" = [1.0]', "axes.gains.k_T.0", "list index"),
    ('[overrides]\n"sim.durat" = 1.0', "overrides.sim.durat", "duration"),
    ('[axes]\n"gains.k_T" = []', "axes.gains.k_T", "non-empty"),
    ('draws = 3\n[distributions]\n"gains.k_T" = {uniform = [2.0, 1.0]}', "distributions.gains.k_T", "low <= high"),
    ('draws = 2\n[distributions]\n"gains.k_T" = {beta = [1, 2]}', "distributions.gains.k_T", "choice"),
    ("draws = 3", "draws", "no [distributions]"),
    ('[axes]\n"gains.k_T" = [1.0, -2.0]', "gains.k_T", "> 0.0"),  # every run validated up front
    ('[axes]\n"tool.true_offset.5" = [0.1]', "tool.true_offset.5", "index below 3"),
    ('[axes]\n"paper.k_T" = [0.1]', "axes.paper.k_T", "free-form"),
    ('[links]\n"adaptation.noise_lvl" = "camera.sensor.noise_std"', "links.adaptation.noise_lvl", "noise_level"),
    ('[links]\n"adaptation.noise_level" = "camera.sensor.noise"', "links.adaptation.noise_level", "copy the value from"),
    ('[links]\n"adaptation.noise_level" = 0.01', "links.adaptation.noise_level", "as a string"),
    ('[overrides]\n"adaptation.noise_level" = 0.01\n[links]\n"adaptation.noise_level" = "camera.sensor.noise_std"',
     "links.adaptation.noise_level", "also in [overrides]"),
    ('[links]\n"adaptation.noise_level" = "gains.k_T"\n"gains.k_T" = "gains.k_p"', "links.adaptation.noise_level",
     "not itself linked"),
    ('success = ["skipped"]', "success", "stalled"),  # a skipped draw is never a success
    ('[axes]\n"start.elbow" = ["left"]', "start.elbow", "'up'"),
])
def test_a_bad_sweep_file_is_refused_with_the_key_value_and_what_is_allowed(tmp_path, body, key, words):
    p = tmp_path / "bad.toml"
    p.write_text(f'base = "paper"\n{body}\n')
    with pytest.raises(ConfigError) as e:
        sweep.load_spec(p)
    assert e.value.key == key
    assert words in e.value.allowed


def test_base_is_a_shipped_experiment_or_a_path_relative_to_the_sweep_file(tmp_path):
    (tmp_path / "cfgs").mkdir()
    text = (ROOT / "rfc" / "experiments" / "paper.toml").read_text().replace("name = \"paper\"", "name = \"mine\"")
    (tmp_path / "cfgs" / "mine.toml").write_text(text)
    p = tmp_path / "s.toml"
    p.write_text('base = "cfgs/mine.toml"\n')
    assert sweep.load_spec(p).base["name"] == "mine"
    p.write_text('base = "nope"\n')
    with pytest.raises(ConfigError, match="paper, .*rolled_camera, .*ur5"):
        sweep.load_spec(p)


def test_bad_engine_arguments_exit_2(tmp_path, capsys):
    p = write_spec(tmp_path, '[axes]\n"gains.k_T" = [1.0]')
    assert cli.main(["sweep", str(p), "--out", str(tmp_path / "o"), "--workers", "0", "--quiet"]) == 2
    assert "--workers" in capsys.readouterr().err
    with pytest.raises(sweep.RfcError, match="cannot reach the Dask scheduler"):
        sweep.run_sweep(p, tmp_path / "o", scheduler="tcp://127.0.0.1:1", connect_timeout=1, progress=False)
    assert cli.main(["sweep", str(p), "--quiet"]) == 2  # no --out
    assert cli.main(["sweep", "--status", str(tmp_path)]) == 2
    assert "not a sweep folder" in capsys.readouterr().err


def test_a_bad_sweep_file_exits_2_before_anything_runs(tmp_path, capsys):
    p = write_spec(tmp_path, '[axes]\n"gains.kT" = [1.0]')
    out = tmp_path / "out"
    assert cli.main(["sweep", str(p), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "axes.gains.kT" in err and "k_T" in err
    assert not out.exists()


# ---------------------------------------------------------------- the plan
def test_plan_is_the_grid_times_the_draws_and_reproducible_from_the_seed(tmp_path):
    body = ('seed = 7\ndraws = 3\n[axes]\n"gains.k_T" = [0.5, 1.0]\n'
            '[distributions]\n"tool.true_offset.0" = {uniform = [0.05, 0.14]}\n'
            '"trajectory.omega" = {choice = [0.4, -0.4]}\n"sim.seed" = {randint = [0, 9]}')
    spec = sweep.load_spec(write_spec(tmp_path, body))
    runs = sweep.plan(spec)
    assert [r.index for r in runs] == list(range(6))
    assert [r.values["gains.k_T"] for r in runs] == [0.5] * 3 + [1.0] * 3
    again = sweep.plan(sweep.load_spec(write_spec(tmp_path, body, "t.toml")))
    assert [r.key for r in runs] == [r.key for r in again]
    # draw d is the same random point at every grid point
    for d in range(3):
        a, b = runs[d].values, runs[3 + d].values
        assert {k: v for k, v in a.items() if k != "gains.k_T"} == {k: v for k, v in b.items() if k != "gains.k_T"}
    offsets = [r.values["tool.true_offset.0"] for r in runs[:3]]
    assert len(set(offsets)) == 3 and all(0.05 <= x <= 0.14 for x in offsets)
    for r in runs:  # the index sets one entry of the list, the rest is the base's
        assert r.config["tool"]["true_offset"] == [r.values["tool.true_offset.0"], 0.02, 0.0]
        assert r.config["trajectory"]["omega"] == r.values["trajectory.omega"]
        assert r.config["sim"]["duration"] == 1.0 and r.config["gains"]["k_T"] == r.values["gains.k_T"]
    other = sweep.plan(sweep.load_spec(write_spec(tmp_path, body.replace("seed = 7", "seed = 8"), "u.toml")))
    assert [r.values["tool.true_offset.0"] for r in other[:3]] != offsets


def test_a_link_sets_a_key_to_the_run_s_value_of_another(tmp_path):
    """[links]: the declared noise level is the drawn noise of each run (docs/sweeps.md); without the
    link it stays the base's 0."""
    body = ('draws = 4\n[distributions]\n"camera.sensor.noise_std" = {uniform = [0.0, 0.01]}\n'
            '"camera.sensor.latency_s" = {uniform = [0.0, 0.05]}\n'
            '[links]\n"adaptation.noise_level" = "camera.sensor.noise_std"')
    runs = sweep.plan(sweep.load_spec(write_spec(tmp_path, body)))
    drawn = [r.values["camera.sensor.noise_std"] for r in runs]
    assert len(set(drawn)) == 4
    assert [r.config["adaptation"]["noise_level"] for r in runs] == drawn
    assert [r.config["camera"]["sensor"]["noise_std"] for r in runs] == drawn
    plain = sweep.plan(sweep.load_spec(write_spec(tmp_path, body.split("[links]")[0], "t.toml")))
    assert [r.values for r in plain] == [r.values for r in runs]  # the link draws nothing
    assert all(r.config["adaptation"]["noise_level"] == 0.0 for r in plain)
    assert {r.key for r in plain}.isdisjoint(r.key for r in runs)


def test_the_key_is_a_hash_of_the_resolved_config_and_the_version(monkeypatch):
    cfg = with_changes(paper_config(), {"sim": {"duration": 1.0}})
    k = sweep.run_key(cfg)
    assert len(k) == 16 and k == sweep.run_key(dict(cfg, _source="/elsewhere/paper.toml"))
    assert sweep.run_key(with_changes(cfg, {"gains": {"k_T": 1.5}})) != k
    monkeypatch.setattr(sweep, "__version__", "9.9.9")
    assert sweep.run_key(cfg) != k


@pytest.mark.parametrize("summary, outcome", [
    ({"outcome": "custom"}, "custom"),
    ({"diverged": True, "rms_error_last_period": 0.001, "entered_view_s": 1.0}, "diverged"),
    ({"diverged": False, "rms_error_last_period": 0.01, "entered_view_s": 1.0}, "tracked"),
    ({"diverged": False, "rms_error_last_period": 0.02, "entered_view_s": 1.0}, "not_tracked"),
    ({"diverged": False, "rms_error_last_period": None, "entered_view_s": 3.0}, "not_tracked"),
    ({"diverged": False, "rms_error_last_period": None, "entered_view_s": None}, "never_entered"),
])
def test_outcome_of_a_summary(summary, outcome):
    assert sweep.outcome_of(summary) == outcome


# ---------------------------------------------------------------- the run function
def test_run_one_is_a_flat_row_of_the_summary_and_records_what_raises():
    cfg = with_changes(paper_config(), {"sim": {"duration": 1.0}, "start": {"q": [-0.6, 1.85]}})
    row = sweep.run_one(cfg)
    assert row["key"] == sweep.run_key(cfg) and row["status"] == "ok" and row["error"] is None
    assert row["outcome"] == "too_short" and row["entered_view_s"] == 0.0  # starts in view; 1 s is too short
    assert row["preconditions.P0"] in (True, False) and "time_in_mode_s.both" in row
    assert json.loads(row["peak_torque_fraction_per_joint"])  # lists travel as JSON text
    assert not any(isinstance(v, (dict, list)) for v in row.values())
    assert np.isfinite(row["start_tip_x_m"]) and row["steps"] == 1000
    same = sweep.run_one(cfg)
    assert {k: v for k, v in row.items() if k not in sweep.VOLATILE_COLUMNS} == \
        {k: v for k, v in same.items() if k not in sweep.VOLATILE_COLUMNS}
    bad = with_changes(cfg, {"robot": {"flange": "no_such_frame"}})
    row = sweep.run_one(bad)
    assert row["status"] == "failed" and row["outcome"] == "failed"
    assert row["error_type"] == "ConfigError" and "'robot.flange' = 'no_such_frame'" in row["error"]
    assert "Traceback" in row["traceback"]


# ---------------------------------------------------------------- sweeps
def test_the_shipped_small_sweep_runs_with_the_command(tmp_path, capsys):
    """What CI runs: 4 draws of 2 s over the paper's config."""
    out = tmp_path / "small"
    assert cli.main(["sweep", str(SMALL), "--out", str(out), "--quiet", "--jobs", "2"]) == 0
    text = capsys.readouterr().out
    assert "4 runs computed now" in text and "4 of 4 done, 0 left" in text
    df = pd.read_parquet(out / "table.parquet")
    assert len(df) == 4 and df["key"].is_unique and set(df["status"]) == {"ok"}
    assert {"tool.true_offset.0", "trajectory.omega", "start.q.0", "outcome", "entered_view_s",
            "start_tip_x_m", "start_tip_y_m"} <= set(df.columns)
    assert df["sim_seconds"].tolist() == pytest.approx([2.0] * 4)
    assert set(df["trajectory.omega"]) <= {0.4, -0.4}
    for f in ("success_map.png", "success_by_axis.png"):
        assert (out / "figures" / f).stat().st_size > 10_000
    assert (out / "sweep.toml").read_text() == SMALL.read_text()
    capsys.readouterr()
    assert cli.main(["sweep", "--status", str(out)]) == 0
    assert "4 of 4 runs done (4 ok, 0 failed), 0 left" in capsys.readouterr().out


def test_a_sweep_survives_a_run_that_raises_and_records_its_error(tmp_path, capsys):
    p = write_spec(tmp_path, '[axes]\n"robot.flange" = ["flange", "no_such_frame"]\n"gains.k_T" = [1.0, 2.0]')
    out = tmp_path / "out"
    assert cli.main(["sweep", str(p), "--out", str(out), "--quiet", "--jobs", "2", "--keep-logs", "failed"]) == 0
    assert "4 runs computed now (2 ok, 2 failed)" in capsys.readouterr().out
    df = sweep.read_table(out)
    assert df["index"].tolist() == [0, 1, 2, 3]
    ok, failed = df[df["status"] == "ok"], df[df["status"] == "failed"]
    assert set(ok["robot.flange"]) == {"flange"} and set(failed["robot.flange"]) == {"no_such_frame"}
    assert all("'robot.flange' = 'no_such_frame'" in e and "ConfigError" in e for e in failed["error"])
    assert ok["steps"].tolist() == [1000, 1000] and failed["steps"].isna().all()
    for key in failed["key"]:  # a failed run's kept "log": its config and the error
        assert "no_such_frame" in (out / "logs" / key / "error.txt").read_text()
        assert (out / "logs" / key / "config.toml").is_file()
    for key in ok["key"]:  # not tracked in 1 s: kept as well, as a run folder
        assert {"config.toml", "log.npz", "summary.json"} <= {f.name for f in (out / "logs" / key).iterdir()}
    st = sweep.status(out)
    assert (st["done"], st["ok"], st["failed"], st["left"]) == (4, 2, 2, 0)


def test_resume_computes_only_the_runs_left_and_never_rewrites_a_part(tmp_path, markers, dask_cluster):
    p = write_spec(tmp_path, '[axes]\n"gains.k_T" = [0.5, 1.0, 1.5, 2.0, 2.5, 3.0]', markers=markers)
    out = tmp_path / "out"
    keys = [r.key for r in sweep.plan(sweep.load_spec(p))]
    # flush_seconds: one part for the two runs however slow the machine (a part is also written every 10 s by
    # default; with the default [uncertainty] bounds each paper run's pre-flight takes ~1 s more, issue #16)
    c = sweep.run_sweep(p, out, processes=2, limit=2, progress=False, keep_logs="none", fn=counting_task,
                        flush_seconds=3600.0)
    assert (c["computed"], c["done"], c["left"]) == (2, 2, 4)
    assert sweep.status(out) == {"total": 6, "done": 2, "ok": 2, "failed": 0, "left": 4, "parts": 1,
                                 "skipped_draws": 0}
    first = {q.name: q.read_bytes() for q in (out / "parts").iterdir()}
    first_keys = set(pd.read_parquet(out / "parts" / next(iter(first)))["key"])
    assert sum(computed(markers, keys).values()) == 2
    # the same call again, on the other engine (a Dask cluster): the 4 left
    c = sweep.run_sweep(p, out, scheduler=dask_cluster.scheduler_address, progress=False, keep_logs="none",
                        fn=counting_task)
    assert (c["computed"], c["skipped"], c["done"], c["left"]) == (4, 2, 6, 0)
    assert computed(markers, keys) == {k: 1 for k in keys}  # each run computed exactly once
    for name, data in first.items():
        assert (out / "parts" / name).read_bytes() == data
    new = [q for q in (out / "parts").iterdir() if q.name not in first]
    new_keys = set(pd.concat([pd.read_parquet(q) for q in new])["key"])
    assert new_keys == set(keys) - first_keys and len(new_keys) == 4
    assert sweep.read_table(out)["key"].tolist() == keys
    assert not (out / "logs").exists()  # --keep-logs none
    # a third time: nothing left to do
    c = sweep.run_sweep(p, out, processes=2, progress=False, fn=counting_task)
    assert (c["computed"], c["skipped"]) == (0, 6)


def test_a_folder_of_another_sweep_is_refused(tmp_path):
    out = tmp_path / "out"
    p = write_spec(tmp_path, '[axes]\n"gains.k_T" = [0.5]')
    sweep.run_sweep(p, out, processes=1, progress=False, figures=False)
    q = write_spec(tmp_path, '[axes]\n"gains.k_T" = [0.7]', "q.toml")
    with pytest.raises(sweep.RfcError, match="another sweep"):
        sweep.run_sweep(q, out, processes=1, progress=False)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "summary.json").write_text("{}")
    with pytest.raises(sweep.RfcError, match="not a sweep folder"):
        sweep.run_sweep(p, tmp_path / "other", processes=1, progress=False)
    assert sweep.status(out)["done"] == 1


def _rows(df):
    return df.drop(columns=[c for c in sweep.VOLATILE_COLUMNS if c in df.columns]).sort_values("key") \
        .reset_index(drop=True)


def test_a_2_worker_local_cluster_gives_the_same_rows_as_the_local_pool(tmp_path):
    body = ('draws = 4\n[distributions]\n"start.q.0" = {uniform = [-0.95, -0.6]}\n'
            '"tool.true_offset.0" = {uniform = [0.05, 0.14]}')
    p = write_spec(tmp_path, body)
    sweep.run_sweep(p, tmp_path / "local", processes=2, progress=False, figures=False)
    sweep.run_sweep(p, tmp_path / "dask", workers=2, progress=False, figures=False)  # rfc sweep --workers 2
    a, b = sweep.read_table(tmp_path / "local"), sweep.read_table(tmp_path / "dask")
    assert len(a) == 4 and set(a["status"]) == {"ok"}
    pd.testing.assert_frame_equal(_rows(a), _rows(b))


def test_a_killed_worker_s_run_is_retried_once_then_recorded_as_failed_local_pool(tmp_path, markers):
    p = write_spec(tmp_path, '[axes]\nname = ["a", "crash", "b"]', markers=markers)
    keys = {r.values["name"]: r.key for r in sweep.plan(sweep.load_spec(p))}
    c = sweep.run_sweep(p, tmp_path / "out", processes=2, progress=False, figures=False, fn=crashing_task)
    assert (c["ok"], c["failed"], c["left"]) == (2, 1, 0)
    df = sweep.read_table(tmp_path / "out").set_index("name")
    assert df.loc["crash", "status"] == "failed" and "died" in df.loc["crash", "error"]
    assert set(df.drop(index="crash")["status"]) == {"ok"}
    assert computed(markers, [keys["crash"]])[keys["crash"]] == 2  # tried, retried once


def test_a_killed_worker_s_run_is_retried_once_then_recorded_as_failed_dask(tmp_path, markers, dask_cluster):
    p = write_spec(tmp_path, '[axes]\nname = ["crash", "d"]', duration=1.5, markers=markers)
    keys = {r.values["name"]: r.key for r in sweep.plan(sweep.load_spec(p))}
    c = sweep.run_sweep(p, tmp_path / "out", scheduler=dask_cluster.scheduler_address, progress=False,
                        figures=False, fn=crashing_task)
    assert (c["ok"], c["failed"]) == (1, 1)
    df = sweep.read_table(tmp_path / "out").set_index("name")
    assert df.loc["crash", "status"] == "failed" and "KilledWorker" in df.loc["crash", "error"]
    assert computed(markers, [keys["crash"]])[keys["crash"]] == 2


def test_killing_the_sweep_ends_its_workers(tmp_path, markers):
    """The pool's workers are the fork server's children: SIGKILL of the sweep must not leave them running."""
    p = write_spec(tmp_path, '[axes]\nname = ["a", "b", "c"]', markers=markers)
    code = ("import sys; from pathlib import Path; from rfc import sweep; import test_sweep; "
            f"sweep.run_sweep(Path({str(p)!r}), Path({str(tmp_path / 'out')!r}), processes=2, progress=False, "
            "figures=False, fn=test_sweep.hanging_task)")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-c", code], env=env)
    try:
        deadline = time.monotonic() + 120.0
        while len(list(markers.glob("pid-*"))) < 2 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        pids = [int(m.name.split("-")[1]) for m in markers.glob("pid-*")]
        assert len(pids) == 2, "the two workers never started"
        assert all(sweep._alive(pid) for pid in pids)
    finally:
        proc.kill()
        proc.wait()
    deadline = time.monotonic() + 10.0
    while any(sweep._alive(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(sweep._alive(pid) for pid in pids), "a worker outlived the killed sweep"
    assert len(list(markers.glob("pid-*"))) == 2  # and none took the third run


def test_the_wilson_interval_encloses_the_rate_in_floats():
    from rfc.sweep_plots import _wilson

    for n in range(1, 201):
        for k in range(n + 1):
            lo, hi = _wilson(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0, (k, n, lo, hi)


@pytest.mark.parametrize("outcome", ["tracked", "stalled"])
def test_the_rate_figure_draws_bins_where_every_run_or_none_succeeded(tmp_path, outcome):
    """The robustness sweep's figures once failed after its 200th run: every draw tracked."""
    from rfc import sweep_plots
    from rfc.experiments import shipped

    spec = sweep.load_spec(shipped("robustness"))
    table = pd.DataFrame([{**r.values, "outcome": outcome} for r in sweep.plan(spec)[:60]])
    path = sweep_plots.success_by_axis(table, spec, tmp_path / "rates.png")
    assert path.stat().st_size > 10_000


def test_the_rate_per_bin_leaves_skipped_draws_out_and_counts_them():
    """A skipped draw is no run: a bin of 3 tracked and 5 skipped draws is at rate 1, with 5 skipped beside it
    (the figure once showed such a sweep at about 0.5 everywhere)."""
    from rfc.sweep_plots import bin_rates

    outcome = np.array(["tracked"] * 3 + ["skipped"] * 5 + ["stalled", "tracked", "skipped"])
    success, realised = outcome == "tracked", outcome != "skipped"
    groups = [(0.0, np.arange(11) < 8), (1.0, np.arange(11) >= 8), (2.0, np.zeros(11, bool))]
    xs, rate, lo, hi, ns, sk = bin_rates(success, realised, groups)
    assert xs == [0.0, 1.0] and rate == [1.0, 0.5] and ns == [3, 2] and sk == [5, 1]
    assert all(v >= 0 for v in lo + hi)
    only_skipped = [(0.0, outcome == "skipped")]
    assert bin_rates(success, realised, only_skipped)[0] == []  # no realised draw: no bar


# ---------------------------------------------------------------- starts that cannot be realised (issue #16)
def _designed_start(**start):
    return with_changes(paper_config(), {"start": {"q": "auto", **start}, "sim": {"duration": 1.0}})


def test_a_start_out_of_reach_is_skipped_with_the_reason_and_nothing_simulated():
    cfg = _designed_start(side_deg=45.0, outside_m=0.15)  # up and right of the view: beyond the 0.79 m reach
    why, tip = sweep.start_skip_reason(cfg)
    assert why.startswith("start out of reach") and "start.outside_m" in why and tip is None
    row = sweep.run_one(cfg)
    assert (row["status"], row["outcome"]) == ("ok", "skipped") and row["outcome_reason"] == why
    assert "steps" not in row  # never simulated


def test_a_start_inside_the_true_view_is_skipped_and_one_outside_it_is_run():
    cfg = _designed_start(side_deg=270.0, outside_m=0.05)
    why, tip = sweep.start_skip_reason(cfg)
    assert why is None  # the paper's true camera: the tip starts outside its view
    cam = with_changes(cfg, {"camera": {"true": {"height": 2.5}}})  # a true camera that sees far more of the plane
    why, tip2 = sweep.start_skip_reason(cam)
    assert why is not None and "inside the true view" in why
    assert tip2 == pytest.approx(tip)  # the same designed start: the design does not see the true camera
    given = with_changes(cam, {"start": {"q": [-0.95, 1.85]}})  # a start given by hand is run as given
    assert sweep.start_skip_reason(given) == (None, None)


def test_skipped_draws_are_counted_by_the_sweep_and_its_status(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text('base = "paper"\n[axes]\n"start.side_deg" = [45.0, 270.0]\n[overrides]\n"start.q" = "auto"\n'
                 '"start.outside_m" = 0.15\n"sim.duration" = 0.5\n')
    out = tmp_path / "out"
    assert cli.main(["sweep", str(p), "--out", str(out), "--quiet", "--jobs", "1"]) == 0
    text = capsys.readouterr().out
    assert "1 draws skipped" in text and "1 skipped" in text
    st = sweep.status(out)
    assert st["skipped_draws"] == 1 and st["done"] == 2
    df = sweep.read_table(out)
    assert df.set_index("start.side_deg").loc[45.0, "outcome"] == "skipped"
    assert (out / "figures" / "success_by_side.png").stat().st_size > 10_000


def test_the_side_sectors_count_runs_and_skipped_draws_apart():
    from rfc import sweep_plots

    table = pd.DataFrame({"start.side_deg": [5.0, 10.0, 95.0, 359.0, 365.0], "start.elbow": ["up", "up", "down", "up", "up"],
                          "outcome": ["tracked", "skipped", "stalled", "tracked", "never_entered"]})
    s = sweep_plots.side_sectors(table, ("tracked",))
    assert set(s) == {"up", "down"} and len(s["up"]) == 12
    assert s["up"][0] == (0.0, 1, 2, 1)  # 5° tracked, 365° = 5° never entered; 10° skipped, not a run
    assert s["up"][11] == (330.0, 1, 1, 0)
    assert s["down"][3] == (90.0, 0, 1, 0)
