"""Run folders: atomic, never overwritten unasked, partial results kept."""

import pytest

from rfc.errors import RfcError
from rfc.results import RunFolder, new_run_dir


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


def test_partial_results_are_kept_on_error(tmp_path):
    target = tmp_path / "partial"
    with pytest.raises(ZeroDivisionError):
        with RunFolder(target) as tmp:
            (tmp / "log.npz").write_text("partial")
            raise ZeroDivisionError("a run that fails half-way")
    assert (target / "log.npz").read_text() == "partial"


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
