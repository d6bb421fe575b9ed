"""The meshcat server of the scene: started, reached and always ended.

meshcat's own ``Visualizer`` starts a server that outlives a crash, a SIGTERM or a
SIGKILL of Python, and whose requests never time out. :func:`meshcat_visualizer`, a
context manager, starts the server itself and ends it when the block ends: no server
outlives :func:`rfc.viz.save_scene`, :func:`rfc.viz.view` or an exception (and, on
Linux, not even a killed Python: the server gets ``PR_SET_PDEATHSIG``). A server that
stops answering raises :class:`ViewerError` after 60 s instead of hanging.
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
import warnings
import weakref
from typing import Iterator

from ..errors import RfcError

__all__ = ["ViewerError", "meshcat_visualizer"]

_SERVER_START_TIMEOUT_S = 30.0
_REPLY_TIMEOUT_MS = 60_000
_PR_SET_PDEATHSIG = 1
#: the temporary file that holds each started server's stderr, closed by _stop_process
_STDERR: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


class ViewerError(RfcError, RuntimeError):
    """The meshcat server could not be started, or stopped answering."""


def _meshcat():
    """``import meshcat`` without pyzmq's DeprecationWarning about zmq.eventloop.ioloop.

    meshcat 0.3.2's visualizer imports its server module, which imports the
    deprecated ``zmq.eventloop.ioloop``; the warning is meshcat's, not ours.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"meshcat(\.|$)")
        warnings.filterwarnings("ignore", message=r".*zmq\.eventloop\.ioloop.*", category=DeprecationWarning)
        import meshcat
        import meshcat.animation
        import meshcat.geometry
        import meshcat.visualizer
    return meshcat


def _set_pdeathsig() -> None:  # pragma: no cover - runs in the child
    """In the server child: die with SIGTERM when the parent dies (Linux)."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _start_server(timeout_s: float = _SERVER_START_TIMEOUT_S) -> tuple[subprocess.Popen, str, str]:
    """Start ``python -m meshcat.servers.zmqserver``; (process, zmq_url, web_url).

    Like meshcat's own ``start_zmq_server_as_subprocess`` but with a start timeout
    (stdout unbuffered, ``bufsize=0``: a buffered reader would swallow the second
    line while ``select`` waits on the file descriptor),
    stderr into a temporary file (not an unread pipe that could fill up), and
    ``PR_SET_PDEATHSIG`` so that the server ends even when this process is killed.
    """
    meshcat = _meshcat()

    env = dict(os.environ)
    site = os.path.dirname(os.path.dirname(os.path.abspath(meshcat.__file__)))
    env["PYTHONPATH"] = site + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    err = tempfile.TemporaryFile()
    proc = subprocess.Popen(
        [sys.executable, "-u", "-m", "meshcat.servers.zmqserver"],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=err, env=env, bufsize=0,
        start_new_session=True, preexec_fn=_set_pdeathsig if sys.platform.startswith("linux") else None,
    )
    urls: dict[str, str] = {}
    deadline = time.monotonic() + timeout_s
    try:
        while len(urls) < 2:
            left = deadline - time.monotonic()
            if left <= 0:
                raise ViewerError(f"the meshcat server did not report its URLs within {timeout_s:g} s")
            ready, _, _ = select.select([proc.stdout], [], [], min(left, 0.5))
            if ready:
                line = proc.stdout.readline().decode("utf-8", "replace").strip()
                if not line and proc.poll() is not None:
                    err.seek(0)
                    raise ViewerError("the meshcat server exited at start with code "
                                      f"{proc.returncode}: {err.read().decode('utf-8', 'replace').strip()}")
                for key in ("zmq_url", "web_url"):
                    if line.startswith(key + "="):
                        urls[key] = line.split("=", 1)[1]
            elif proc.poll() is not None:
                err.seek(0)
                raise ViewerError("the meshcat server exited at start with code "
                                  f"{proc.returncode}: {err.read().decode('utf-8', 'replace').strip()}")
    except BaseException:
        _stop_process(proc)
        err.close()
        raise
    _STDERR[proc] = err  # closed by _stop_process
    return proc, urls["zmq_url"], urls["web_url"]


def _stop_process(proc: subprocess.Popen | None, timeout_s: float = 5.0) -> None:
    """Terminate ``proc`` (SIGTERM, then SIGKILL after ``timeout_s``), reap it, close its pipes."""
    if proc is None:
        return
    if proc.poll() is None:
        try:
            proc.terminate()
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        except ProcessLookupError:  # pragma: no cover - already gone
            pass
    for f in (proc.stdout, proc.stderr, _STDERR.pop(proc, None)):
        if f is not None:
            with contextlib.suppress(OSError):
                f.close()


@contextlib.contextmanager
def meshcat_visualizer(timeout_s: float = _SERVER_START_TIMEOUT_S) -> Iterator["meshcat.Visualizer"]:
    """A :class:`meshcat.Visualizer` on a server of its own, ended when the block ends.

    meshcat's ``Visualizer`` has no ``close()``; this context manager starts the
    server subprocess, yields the visualizer, and on exit (normal, exception or
    KeyboardInterrupt) closes the ZeroMQ socket, terminates the server
    (``vis.window.server_proc``) and waits for it. Requests to the server time out
    after 60 s (``ViewerError``-worthy: a dead server no longer hangs the caller).

    Example::

        with meshcat_visualizer() as vis:
            build_scene(vis, run)
            html = vis.static_html()
    """
    import zmq

    meshcat = _meshcat()

    class Window(meshcat.visualizer.ViewerWindow):
        """meshcat's window whose sockets time out, and which closes the socket it replaces.

        (``ViewerWindow.__init__`` connects twice when it does not start the server,
        leaking the first REQ socket: a ResourceWarning under ``python -X dev``.)
        """

        def connect_zmq(self):
            old = getattr(self, "zmq_socket", None)
            if old is not None:
                old.close(linger=0)
            super().connect_zmq()
            for opt in (zmq.RCVTIMEO, zmq.SNDTIMEO):
                self.zmq_socket.setsockopt(opt, _REPLY_TIMEOUT_MS)

    proc, zmq_url, web_url = _start_server(timeout_s)
    window = None
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # ViewerWindow prints the URL
            window = Window(zmq_url=zmq_url, start_server=False, server_args=[])
        window.server_proc = proc
        window.web_url = web_url
        vis = meshcat.Visualizer(window=window)
        yield vis
    except zmq.Again as exc:
        raise ViewerError(f"the meshcat server at {zmq_url} did not answer within "
                          f"{_REPLY_TIMEOUT_MS / 1000:g} s") from exc
    finally:
        if window is not None:
            with contextlib.suppress(Exception):
                window.zmq_socket.close(linger=0)
        _stop_process(proc)
