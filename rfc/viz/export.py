"""The scene as one self-contained HTML file: ``scene.html`` of a run folder.

:func:`save_scene` writes it atomically; :func:`scene_html` gives its text; the meshcat
commands in it are applied in order by :func:`sequential_commands`. The file inlines
meshcat's viewer and loads nothing from anywhere. The meshcat server used to build it
is ended before these return (:func:`rfc.viz.server.meshcat_visualizer`).
"""

from __future__ import annotations

import contextlib
import html as _html
import os
import re
import tempfile
from pathlib import Path

from .scene import DEFAULT_FPS, DEFAULT_PATH_STEP_S, SceneInfo, _overlay, build_scene
from .server import meshcat_visualizer

__all__ = ["scene_html", "save_scene", "sequential_commands"]


#: scene.html#t=SECONDS opens paused at that time of the run; #no-overlay hides the
#: HTML legend (a clean picture; the browser test checks colours without it).
_HASH_JS = """<script>
(function () {
  var h = {};
  location.hash.replace(/^#/, "").split("&").forEach(function (kv) {
    var p = kv.split("="); if (p[0]) h[decodeURIComponent(p[0])] = p.length > 1 ? decodeURIComponent(p[1]) : "";
  });
  var legend = document.getElementById("rfc-legend");
  if ("no-overlay" in h && legend) legend.style.display = "none";
  var t = parseFloat(h.t);
  if (isFinite(t) && typeof viewer !== "undefined" && viewer.animator && viewer.animator.actions.length) {
    viewer.animator.pause(); viewer.animator.seek(t); viewer.animator.display_progress(t);
  }
})();
</script>"""


_FETCH_COMMAND = re.compile(
    r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]*)"\)\s*'
    r'\.then\(res => res\.arrayBuffer\(\)\)\s*'
    r'\.then\(buffer => viewer\.handle_command_bytearray\(new Uint8Array\(buffer\)\)\);')
_VIEWER_LINE = "var viewer = new MeshCat.Viewer("
_RUN_COMMAND_JS = (
    "function rfc_command(b64) {  // rfc: apply one inlined meshcat command now, in order\n"
    "  try { var s = atob(b64), a = new Uint8Array(s.length);\n"
    "    for (var i = 0; i < s.length; i++) a[i] = s.charCodeAt(i);\n"
    "    viewer.handle_command_bytearray(a); } catch (e) { console.error('rfc scene command', e); }\n"
    "}\n"
)


def sequential_commands(text: str) -> str:
    """meshcat's static HTML with its commands applied synchronously, in order.

    ``static_html()`` of meshcat 0.3.2 replays each command as its own
    ``fetch("data:...").then(...)``: the promises settle in no guaranteed order, so
    a static transform could land after the animation had moved the node (seen in
    headless Chromium: the x_d marker stuck at its last pose). Each command becomes
    ``rfc_command("<base64>")``, decoded with ``atob`` and handled at once, in the
    tree order meshcat wrote them. HTML of another shape is returned unchanged.
    """
    if _VIEWER_LINE not in text or not _FETCH_COMMAND.search(text):
        return text
    text = _FETCH_COMMAND.sub(lambda m: f'rfc_command("{m.group(1)}");', text)
    return text.replace(_VIEWER_LINE, _RUN_COMMAND_JS + _VIEWER_LINE, 1)


def scene_html(run, *, fps: float = DEFAULT_FPS, path_step_s: float = DEFAULT_PATH_STEP_S,
               overlay: bool = True) -> tuple[str, SceneInfo]:
    """(self-contained HTML of the scene of ``run``, SceneInfo); the server is ended before return."""
    with meshcat_visualizer() as vis:
        info = build_scene(vis, run, fps=fps, path_step_s=path_step_s)
        if overlay:  # the HTML overlay carries the legend; the 3D panel stays switchable
            vis["paths/legend"].set_property("visible", False)
        text = vis.static_html()
    text = sequential_commands(text)
    text = text.replace("<title>MeshCat</title>", f"<title>rfc scene: {_html.escape(info.title)}</title>", 1)
    extra = (_overlay(info) if overlay else "") + "\n" + _HASH_JS + "\n"
    i = text.rfind("</body>")
    text = text[:i] + extra + text[i:] if i >= 0 else text + extra
    return text, info


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def save_scene(run, folder: str | os.PathLike, *, fps: float = DEFAULT_FPS,
               path_step_s: float = DEFAULT_PATH_STEP_S, name: str = "scene.html") -> Path:
    """Write ``folder/scene.html``: one self-contained file of the scene of ``run``.

    The file inlines meshcat's viewer (three.js, ~0.85 MB of JavaScript) and every
    drawing command as a base64 string applied in order (:func:`sequential_commands`);
    it opens offline from ``file://`` and loads nothing from anywhere. It is
    written atomically (temporary file in ``folder``, then ``os.replace``). The
    meshcat server used to build it is ended before this returns, also on error.
    Returns the path written.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    text, _ = scene_html(run, fps=fps, path_step_s=path_step_s)
    target = folder / name
    fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=folder)
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600; a scene is for sharing
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return target
