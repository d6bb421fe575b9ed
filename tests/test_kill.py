"""Kill test: SIGINT, SIGTERM and SIGKILL at random moments of a short ``rfc run``.

Each kill must leave either nothing or a complete run under the final name, and
``rfc view`` must refuse anything incomplete with the reason. The moments are drawn
from a seeded generator; a second group waits for the temporary sibling to appear
(the save phase, where the issue's Ctrl-C lost a run) and kills in it.

Readiness: before ``rfc`` reaches its ``main()``, Python is still importing rfc and
numba, and a Ctrl-C there is Python's own KeyboardInterrupt (nothing is written
yet). The test knows that ``main()`` runs when the child catches SIGTERM, read from
``SigCgt`` in ``/proc/PID/status``; only kills after that are held to "no traceback".
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rfc.experiments import PAPER_TOML
from rfc.results import MARKER, check_complete, partial_siblings

pytestmark = pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux /proc")

SEED = 9
CMD = [sys.executable, "-m", "rfc.cli", "run", str(PAPER_TOML), "--duration", "2", "--no-scene", "--quiet"]
# a run that finished: 0 tracked, 3 ran to its end without tracking (a 2 s run is too short to track)
DONE = (0, 3)
EXPECTED_RC = {signal.SIGINT: 130, signal.SIGTERM: 143, signal.SIGKILL: -signal.SIGKILL}


def _catches_sigterm(pid: int) -> bool:
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = int(next(line.split()[1] for line in text.splitlines() if line.startswith("SigCgt:")), 16)
    return bool(mask >> (signal.SIGTERM - 1) & 1)


def _start(out: Path) -> subprocess.Popen:
    return subprocess.Popen(CMD + ["--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_ready(proc: subprocess.Popen, timeout: float = 60.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        if _catches_sigterm(proc.pid):
            return True
        time.sleep(0.005)
    return False


def _view(folder: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rfc.cli", "view", str(folder), "--no-browser"],
                          capture_output=True, text=True, timeout=120)


def _check_invariants(out: Path, sig: int, rc: int, err: str, ready: bool) -> str:
    """The folder under the final name is absent or complete; returns which."""
    if out.exists():
        check_complete(out)  # raises if anything is missing
        assert json.loads((out / "summary.json").read_text())["steps"] == 2000
        state = "complete"
    else:
        state = "absent"
    leftovers = partial_siblings(out)
    if sig != signal.SIGKILL:
        assert not leftovers, f"{signal.Signals(sig).name} left {leftovers}"
    if rc in DONE:
        assert state == "complete", f"exit {rc} without a run folder"
    if ready:
        assert rc in (*DONE, EXPECTED_RC[sig]), (rc, err)
        assert "Traceback" not in err, err
        if sig != signal.SIGKILL and rc not in DONE:
            assert "interrupted by" in err and ("nothing was written" in err or "holds the complete run" in err), err
            if "removed the partial run folder" in err:
                assert state == "absent"
    return state


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One uninterrupted run: its wall time bounds the random moments."""
    out = tmp_path_factory.mktemp("ref") / "run"
    t0 = time.monotonic()
    proc = _start(out)
    ready = _wait_ready(proc)
    t_ready = time.monotonic() - t0
    _, err = proc.communicate(timeout=300)
    total = time.monotonic() - t0
    assert proc.returncode in DONE, err
    assert ready
    check_complete(out)
    return {"out": out, "ready_s": t_ready, "total_s": total}


def test_an_uninterrupted_run_is_complete_and_opens(reference):
    out = reference["out"]
    assert (out / MARKER).is_file() and (out / "camera_view.gif").is_file()
    assert sorted(p.name for p in out.parent.iterdir()) == ["run"]


def test_random_kills_leave_nothing_or_a_complete_run(reference, tmp_path):
    rng = np.random.default_rng(SEED)
    sigs = [signal.SIGINT, signal.SIGTERM, signal.SIGKILL]
    seen = []
    for k, sig in enumerate(sigs):
        out = tmp_path / f"run{k}"
        proc = _start(out)
        ready = _wait_ready(proc)
        # a moment between readiness and a little after the reference run would end
        time.sleep(rng.uniform(0.0, 1.1 * max(reference["total_s"] - reference["ready_s"], 0.5)))
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        seen.append((signal.Signals(sig).name, proc.returncode,
                     _check_invariants(out, sig, proc.returncode, err, ready)))
    assert any(state == "absent" for *_, state in seen) or any(rc in DONE for _, rc, _ in seen), seen


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL], ids=lambda s: s.name)
def test_a_kill_while_saving_never_leaves_a_partial_run(sig, tmp_path):
    """The issue's case: the signal arrives while the figures and the GIF are written."""
    rng = np.random.default_rng([SEED, int(sig)])
    out = tmp_path / "run"
    proc = _start(out)
    ready = _wait_ready(proc)
    while proc.poll() is None and not any(".tmp-" in p.name for p in partial_siblings(out)):
        time.sleep(0.002)  # the temporary folder of the save (not the probe made before simulating)
    assert proc.poll() is None, "the run ended before its temporary folder was seen"
    time.sleep(rng.uniform(0.0, 0.3))
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    state = _check_invariants(out, sig, proc.returncode, err, ready)
    if sig != signal.SIGKILL:
        if state == "absent":
            assert "removed the partial run folder" in err and f".run.tmp-{proc.pid}-" in err, err
        return
    leftovers = partial_siblings(out)
    if state == "complete" or not leftovers:
        pytest.skip("SIGKILL landed after the rename; nothing to explain")
    # what a user meets next: view refuses the leftover and explains it under the name
    (left,) = leftovers
    res = _view(left)
    assert res.returncode == 2 and "killed before it finished" in res.stderr, res.stderr
    res = _view(out)
    assert res.returncode == 2 and "no such folder" in res.stderr and left.name in res.stderr, res.stderr
    # the next run with that name explains it and offers --overwrite (refused before simulating)
    again = subprocess.run(CMD + ["--out", str(out)], capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and "killed before it finished" in again.stderr and "--overwrite" in again.stderr
    assert not out.exists()
    again = subprocess.run(CMD + ["--out", str(out), "--overwrite"], capture_output=True, text=True, timeout=300)
    assert again.returncode in DONE, again.stderr
    check_complete(out)
    assert partial_siblings(out) == []


def test_view_refuses_an_incomplete_folder_with_the_reason(tmp_path, reference):
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(reference["out"], broken)
    (broken / "camera_view.gif").unlink()  # what the Ctrl-C left: no GIF
    res = _view(broken)
    assert res.returncode == 2 and "camera_view.gif" in res.stderr and "missing" in res.stderr, res.stderr
    (broken / MARKER).unlink()
    res = _view(broken)
    assert res.returncode == 2 and "completion marker" in res.stderr, res.stderr
    assert os.listdir(tmp_path) == ["broken"]
