"""The live viewer (``rfc view``): the scene of a run folder served by meshcat until Ctrl-C."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import webbrowser

from .scene import DEFAULT_FPS, build_scene
from .server import meshcat_visualizer

__all__ = ["view"]


def view(run_dir: str | os.PathLike, open_browser: bool = True, block: bool = True,
         fps: float = DEFAULT_FPS) -> str:
    """Serve the scene of the run in ``run_dir`` live in meshcat; returns its URL.

    Loads the run (:class:`rfc.results.LoadedRun`), starts a meshcat server, draws
    the scene, prints the URL, opens a browser on it unless ``open_browser`` is
    false, and blocks until Ctrl-C (or SIGTERM) when ``block`` is true. With
    ``block=False`` it returns at once (for tests). Either way the server is ended
    before this returns.
    """
    from ..results import LoadedRun

    run = LoadedRun(run_dir)
    with meshcat_visualizer() as vis:
        build_scene(vis, run, fps=fps)
        url = vis.url()
        print(f"meshcat scene of {run_dir}: {url}", flush=True)
        if open_browser:
            webbrowser.open(url, new=2)
        if block:
            print("press Ctrl-C to stop the viewer", flush=True)
            _block_until_interrupted(vis.window.server_proc)
    return url


def _wait_step(seconds: float) -> None:
    """One wait of the blocking loop of :func:`view` (a seam for tests)."""
    time.sleep(seconds)


def _block_until_interrupted(proc: subprocess.Popen) -> None:
    """Sleep until Ctrl-C, SIGTERM (main thread only) or the server's exit."""
    old = None
    main = threading.current_thread() is threading.main_thread()

    def _term(signum, frame):
        raise KeyboardInterrupt

    if main:
        old = signal.signal(signal.SIGTERM, _term)
    try:
        while proc.poll() is None:
            _wait_step(0.5)
        print(f"the meshcat server exited (code {proc.returncode})", file=sys.stderr)
    except KeyboardInterrupt:
        print("viewer stopped", flush=True)
    finally:
        if main:
            signal.signal(signal.SIGTERM, old)
