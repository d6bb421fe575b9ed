"""Run folders: atomic, never overwritten unasked; a folder under the final name is complete."""

import numpy as np
import pytest

from rfc.errors import IncompleteRunError, OutputError, RfcError
from rfc.results import MARKER, RunFolder, check_complete, new_run_dir


def test_run_folder_is_atomic_and_refuses_to_overwrite(tmp_path):
    target = tmp_path / "run"
    with RunFolder(target) as tmp:
        (tmp / "a.txt").write_text("1")
        assert not target.exists(), "nothing appears under the final name before the run is complete"
    assert (target / "a.txt").read_text() == "1"
    with pytest.raises(RfcError, match="already exists"):
        RunFolder(target)
    with RunFolder(target, overwrite=True) as tmp:
        (tmp / "b.txt").write_text("2")
    assert not (target / "a.txt").exists() and (target / "b.txt").read_text() == "2"
    assert [p.name for p in tmp_path.iterdir()] == ["run"]
    assert (target / MARKER).is_file(), "the completion marker is written with the folder"


@pytest.mark.parametrize("exc", [ZeroDivisionError("a run that fails half-way"), KeyboardInterrupt()])
def test_an_error_or_ctrl_c_leaves_nothing_under_the_final_name(tmp_path, exc):
    target = tmp_path / "partial"
    rf = RunFolder(target)
    with pytest.raises(type(exc)) as info:
        with rf as tmp:
            (tmp / "log.npz").write_text("partial")
            raise exc
    assert list(tmp_path.iterdir()) == [], "neither the final folder nor the temporary sibling is left"
    assert rf.removed == [str(tmp)]
    if isinstance(exc, KeyboardInterrupt):
        assert info.value.removed == [str(tmp)], "Ctrl-C carries what was removed, for the command to say"


def test_an_os_error_while_writing_becomes_an_output_error(tmp_path):
    target = tmp_path / "r"
    with pytest.raises(OutputError) as info:
        with RunFolder(target) as tmp:
            (tmp / "no_such_dir" / "x.txt").write_text("1")
    assert "No such file" in str(info.value) and "no_such_dir" in str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_a_leftover_of_a_killed_run_is_explained_and_cleared_by_overwrite(tmp_path):
    target = tmp_path / "run"
    leftover = tmp_path / ".run.tmp-999999999-abcd"  # a pid that cannot be alive
    leftover.mkdir()
    (leftover / "config.toml").write_text("")
    with pytest.raises(OutputError, match=r"killed before it finished.*--overwrite"):
        RunFolder(target)
    with pytest.raises(IncompleteRunError, match="killed before it finished"):
        check_complete(leftover)
    with pytest.raises(IncompleteRunError, match=r"no such folder.*\.run\.tmp-"):
        check_complete(target)
    rf = RunFolder(target, overwrite=True)
    with rf:
        pass
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"] and str(leftover) in rf.removed


def test_overwrite_replaces_only_run_folders(tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("precious")
    with pytest.raises(OutputError, match="not a run folder"):
        RunFolder(tmp_path / "mine", overwrite=True)
    (tmp_path / "f").write_text("a file")
    with pytest.raises(OutputError, match="not a folder"):
        RunFolder(tmp_path / "f", overwrite=True)
    assert (tmp_path / "mine" / "thesis.tex").read_text() == "precious"


def test_a_folder_without_the_marker_is_refused(tmp_path):
    run = tmp_path / "run"
    with RunFolder(run) as tmp:
        for name in ("config.toml", "log.npz", "summary.json"):
            (tmp / name).write_text("x")
    check_complete(run)
    (run / "log.npz").write_text("shorter")  # changed after the run
    with pytest.raises(IncompleteRunError, match="log.npz"):
        check_complete(run)
    (run / MARKER).unlink()
    with pytest.raises(IncompleteRunError, match="completion marker"):
        check_complete(run)


def test_new_run_dir_never_reuses_a_name(tmp_path):
    a = new_run_dir(tmp_path, "paper")
    a.mkdir()
    b = new_run_dir(tmp_path, "paper")
    assert a != b and not b.exists() and b.name.startswith("paper-")


def test_run_folder_has_ordinary_permissions(tmp_path):
    import os

    umask = os.umask(0o022)
    try:
        with RunFolder(tmp_path / "perm"):
            pass
    finally:
        os.umask(umask)
    assert (tmp_path / "perm").stat().st_mode & 0o777 == 0o755


def test_the_saved_log_is_small_and_reproduces_the_summary(tmp_path):
    """Issue #8: a 60 s run's default log.npz is at most 3 MB, decimated and float32; from it the entry time
    comes out exactly and the RMS over the last period to 1e-6 V; the figures draw from it."""
    from rfc.experiments import paper_config, simulate
    from rfc.plots import plot_error
    from rfc.results import LoadedRun, saved_log, write_run

    result, summary = simulate(paper_config())
    assert len(result.log["t"]) == 60001
    folder = tmp_path / "run"
    write_run(folder, result, summary)
    assert (folder / "log.npz").stat().st_size <= 3 * 2**20
    log = saved_log(result.log)
    t, seen = log["t"], log["seen"] > 0
    assert len(t) <= 6100 and log["x"].dtype == np.float32 and t.dtype == np.float64
    assert float(t[np.flatnonzero(seen)[0]]) == summary["entered_view_s"]
    err = np.linalg.norm(log["x"].astype(float) - log["x_d"].astype(float), axis=1)
    last = t >= t[-1] - result.setup.trajectory.period - 1e-12
    assert abs(float(np.sqrt(np.mean(err[last] ** 2))) - summary["rms_error_last_period"]) <= 1e-6
    # the full log on request is the log as it was
    full = saved_log(result.log, full=True)
    assert all(np.array_equal(full[k], result.log[k], equal_nan=True) for k in result.log)
    # and a figure draws from the folder read back
    from rfc.results import mark_complete

    mark_complete(folder)
    fig = plot_error(LoadedRun(folder))
    assert fig.axes
