"""The meshcat scene (rfc.viz): its file, its server hygiene, and a real browser drawing it.

The browser test opens scene.html in headless Chromium (Debian's ``chromium``) and
checks the pixels: Chromium exits 0 even when WebGL fails, so only the screenshot
tells. When the environment variable CI is set it must run (a missing Chromium
fails it); elsewhere it skips without Chromium.
"""

from __future__ import annotations

import base64
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from rfc import style
from rfc.experiments import paper_config, simulate
from rfc.viz import LAYERS, ViewerError, meshcat_visualizer, save_scene, view
from rfc.viz import geometry as geometry_mod
from rfc.viz import live as live_mod
from rfc.viz import scene as scene_mod
from rfc.viz import server as server_mod

DURATION_S = 22.0  # the tip enters the view at ~8.8 s; all three feedback modes occur by 19 s
SERVER_MODULE = "meshcat.servers.zmqserver"
# the only URLs in meshcat's inlined viewer: the XHTML namespace of createElementNS (not a fetch)
ALLOWED_URLS = {"http://www.w3.org/1999/xhtml"}
IN_CI = os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


# --------------------------------------------------------------------------- helpers


def meshcat_servers() -> dict[int, int]:
    """pid -> parent pid of every live (not zombie) meshcat server process, from /proc."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode("utf-8", "replace")
            status = (d / "status").read_text()
        except OSError:
            continue
        if SERVER_MODULE not in cmd:
            continue
        fields = dict(line.split(":\t", 1) for line in status.splitlines() if ":\t" in line)
        if fields.get("State", "").startswith("Z"):
            continue
        out[int(d.name)] = int(fields.get("PPid", "0"))
    return out


def ours() -> set[int]:
    """meshcat servers whose parent is this test process."""
    return {pid for pid, ppid in meshcat_servers().items() if ppid == os.getpid()}


def commands(html: str) -> list[dict]:
    """The meshcat commands inlined in a static scene (base64 msgpack, in order)."""
    import umsgpack

    return [umsgpack.unpackb(base64.b64decode(m)) for m in re.findall(r'rfc_command\("([A-Za-z0-9+/=]+)"\)', html)]


def chromium() -> str | None:
    for c in ("/usr/bin/chromium", shutil.which("chromium") or "", shutil.which("chromium-browser") or ""):
        if c and os.access(c, os.X_OK):
            return c
    return None


def screenshot(html: Path, png: Path, budget_ms: int = 8000, fragment: str = "") -> subprocess.CompletedProcess:
    exe = chromium()
    with tempfile.TemporaryDirectory(prefix="rfc-chromium-") as profile:
        return subprocess.run(
            [exe, "--headless", "--no-sandbox", "--enable-unsafe-swiftshader",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--no-first-run", f"--user-data-dir={profile}", "--host-resolver-rules=MAP * ~NOTFOUND",
             f"--virtual-time-budget={budget_ms}", "--window-size=1280,800", f"--screenshot={png}",
             html.resolve().as_uri() + fragment],
            capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
        )


def colour_pixels(img: np.ndarray, hex_colour: str, tol: int = 12) -> int:
    rgb = np.array([int(hex_colour.lstrip("#")[i:i + 2], 16) for i in (0, 2, 4)])
    return int(np.sum(np.all(np.abs(img[..., :3].astype(int) - rgb) <= tol, axis=-1)))


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def short_run():
    res, summary = simulate(paper_config(), duration=DURATION_S)
    assert summary["entered_view_s"] is not None and summary["entered_view_s"] < DURATION_S - 5
    return res, summary


@pytest.fixture(scope="module")
def scene_file(short_run, tmp_path_factory):
    before = ours()
    folder = tmp_path_factory.mktemp("scene")
    path = save_scene(short_run[0], folder)
    assert ours() - before == set(), "a meshcat server outlived save_scene"
    return path


# --------------------------------------------------------------------------- the file


def test_scene_html_is_self_contained(scene_file):
    html = scene_file.read_text(encoding="utf-8")
    assert scene_file.name == "scene.html"
    assert not list(scene_file.parent.glob(".scene.html.*")), "temporary file left behind"
    umask = os.umask(0o022)
    os.umask(umask)
    assert scene_file.stat().st_mode & 0o777 == 0o666 & ~umask  # like any file written with open()
    # nothing loaded from elsewhere: no src/href attributes, no <link>, no CSS url(), no import
    assert not re.search(r"<script[^>]*\bsrc\s*=", html, re.I)
    assert not re.search(r"<link\b", html, re.I)
    assert not re.search(r"""\b(?:src|href)\s*=\s*["']?\s*(?:https?:)?//""", html, re.I)
    assert not re.search(r"url\(\s*['\"]?(?:https?:)?//", html, re.I)
    assert not re.search(r"""\bimport\s*(?:\(|[^;]*\bfrom)\s*["']https?:""", html)
    urls = set(re.findall(r"https?://[^\s\"'`)<>\\]+", html))
    assert urls <= ALLOWED_URLS, f"unexpected URLs in scene.html: {sorted(urls - ALLOWED_URLS)}"
    # meshcat's viewer is inlined, and every drawing command is inline and applied in order
    assert "MeshCat.Viewer" in html and len(html) > 500_000
    assert "fetch(" not in html.split("var viewer = new MeshCat.Viewer(", 1)[1].split("</script>", 1)[0]
    assert len(commands(html)) > 20
    assert scene_file.stat().st_size < 20e6


def test_scene_has_every_layer_and_the_animation(scene_file, short_run):
    cmds = commands(scene_file.read_text(encoding="utf-8"))
    paths = {c.get("path", "") for c in cmds}
    for layer in LAYERS:
        assert any(p.startswith(f"/meshcat/{layer}/") for p in paths), layer
    for node in ("camera/body", "camera/frustum/edges", "regions/fov/outline", "regions/external",
                 "regions/reference", "regions/task", "regions/box", "paths/desired", "paths/flange",
                 "paths/tip", "paths/markers/tip/ball", "paths/markers/x_d/ring", "paths/legend"):
        assert f"/meshcat/{node}" in paths, node
    robot = [p for p in paths if p.startswith("/meshcat/robot/visuals/")]
    assert any("tool" in p for p in robot), robot  # the true tool is drawn
    anim = [c for c in cmds if c["type"] == "set_animation"]
    assert len(anim) == 1
    animated = {a["path"] for a in anim[0]["animations"]}
    assert {"/meshcat/paths/markers/tip", "/meshcat/paths/markers/x_d"} <= animated
    assert any(p.startswith("/meshcat/robot/visuals/link2") for p in animated)
    clip = next(a["clip"] for a in anim[0]["animations"] if a["path"] == "/meshcat/paths/markers/tip")
    keys = clip["tracks"][0]["keys"]
    t = short_run[0].log["t"]
    assert keys[-1]["time"] / clip["fps"] == pytest.approx(t[-1] - t[0], abs=1e-6)
    # the tip path is coloured per vertex with rfc.style's mode colours
    tip = next(c for c in cmds if c.get("path") == "/meshcat/paths/tip")
    assert tip["object"]["materials"][0]["vertexColors"]


def test_full_length_run_stays_small(short_run, tmp_path):
    """A 60 s log (the short one tiled) keeps scene.html well under 20 MB."""
    res = short_run[0]
    n = len(res.log["t"])
    reps = int(np.ceil(60.0 / DURATION_S))
    log = {k: np.concatenate([v] * reps)[: n * reps] for k, v in res.log.items()}
    log["t"] = np.arange(len(log["t"])) * float(res.log["t"][1] - res.log["t"][0])
    keep = log["t"] <= 60.0
    log = {k: v[keep] for k, v in log.items()}
    path = save_scene(SimpleNamespace(setup=res.setup, log=log), tmp_path)
    assert path.stat().st_size < 10e6, path.stat().st_size


def test_every_public_name_is_one_object_from_rfc_viz_and_from_rfc_viz_scene():
    """The split (server, geometry, scene, export, live) keeps rfc.viz.scene's names importable."""
    import importlib

    import rfc.viz as viz

    homes = {"meshcat_visualizer": "server", "ViewerError": "server", "build_scene": "scene",
             "legend_png": "scene", "SceneInfo": "scene", "scene_html": "export", "save_scene": "export",
             "sequential_commands": "export", "view": "live"}
    assert set(homes) <= set(viz.__all__) and set(viz.__all__) <= set(scene_mod.__all__)
    for name in viz.__all__:
        obj = getattr(viz, name)
        assert getattr(scene_mod, name) is obj, name
        if name in homes:
            assert getattr(importlib.import_module(f"rfc.viz.{homes[name]}"), name) is obj, name
            assert getattr(obj, "__module__", None) == f"rfc.viz.{homes[name]}", name
    with pytest.raises(AttributeError, match="no_such_name"):
        scene_mod.no_such_name


# --------------------------------------------------------------------------- server hygiene


def test_server_ends_with_the_block_and_on_error():
    before = ours()
    with pytest.raises(RuntimeError, match="boom"):
        with meshcat_visualizer() as vis:
            proc = vis.window.server_proc
            assert proc.poll() is None and proc.pid in meshcat_servers()
            raise RuntimeError("boom")
    assert proc.poll() is not None
    assert proc.pid not in meshcat_servers()
    assert ours() - before == set()


def test_save_scene_error_leaves_no_server(tmp_path, short_run):
    before = ours()
    broken = SimpleNamespace(setup=short_run[0].setup, log={"t": np.zeros(3)})  # no q
    with pytest.raises(KeyError):
        save_scene(broken, tmp_path)
    assert ours() - before == set()
    assert not (tmp_path / "scene.html").exists()


def test_dead_server_is_an_error_not_a_hang(monkeypatch):
    monkeypatch.setattr(server_mod, "_REPLY_TIMEOUT_MS", 500)
    before = ours()
    with pytest.raises(ViewerError, match="did not answer"):
        with meshcat_visualizer() as vis:
            vis.window.server_proc.kill()
            vis.window.server_proc.wait()
            vis["x"].set_transform(np.eye(4))
    assert ours() - before == set()


@pytest.fixture(scope="module")
def run_dir(short_run, tmp_path_factory):
    from rfc.results import mark_complete, write_run

    folder = tmp_path_factory.mktemp("run")
    write_run(folder, short_run[0], short_run[1])
    mark_complete(folder)  # what RunFolder writes last; rfc view refuses a folder without it
    return folder


def test_view_returns_url_and_cleans_up(run_dir, capsys):
    before = ours()
    url = view(run_dir, open_browser=False, block=False)
    assert re.match(r"^http://127\.0\.0\.1:\d+/static/$", url), url
    assert url in capsys.readouterr().out
    assert ours() - before == set()


def test_view_blocks_until_ctrl_c_and_opens_the_browser(run_dir, monkeypatch, capsys):
    opened = []
    monkeypatch.setattr(live_mod.webbrowser, "open", lambda u, new=0: opened.append(u))
    seen = {}

    def interrupt(_s):  # the user presses Ctrl-C while view() waits
        seen["alive"] = ours()
        raise KeyboardInterrupt

    monkeypatch.setattr(live_mod, "_wait_step", interrupt)
    before = ours()
    url = view(run_dir)
    assert opened == [url]
    assert seen["alive"] - before, "the server was not running while view() blocked"
    assert ours() - before == set()
    assert "viewer stopped" in capsys.readouterr().out


def test_view_of_a_missing_run_says_so(tmp_path):
    from rfc.errors import RfcError

    with pytest.raises(RfcError, match="not a run folder"):
        view(tmp_path, open_browser=False, block=False)


# --------------------------------------------------------------------------- geometry


def test_region_footprints_project_back_onto_their_image_curves(short_run):
    from rfc.regions import task_function

    s = short_run[0].setup
    reg, cam = s.regions, s.camera
    pts = scene_mod.superellipse_points(reg.x_E, reg.a, reg.n_E, count=64)
    f = np.sum(((pts - reg.x_E) / reg.a) ** reg.n_E, axis=1) - 1.0
    assert np.max(np.abs(f)) < 1e-12
    world = geometry_mod._backproject(cam, pts, s.plane_point, s.plane_normal)
    assert np.allclose((world - s.plane_point) @ s.plane_normal, 0.0, atol=1e-12)
    back = np.array([cam.project(p)[0] for p in world])
    assert np.allclose(back, pts, atol=1e-9)
    xc = np.asarray(s.trajectory.centre)
    task = scene_mod.task_boundary_points(xc, reg.xb_plus, reg.xb_minus, count=64)
    assert max(abs(task_function(x, xc, reg.xb_plus, reg.xb_minus)) for x in task) < 1e-12


def test_ribbon_keeps_colour_changes_sharp():
    pts = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [np.nan] * 3, [3, 0, 0], [4, 0, 0]], float)
    cols = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 0], [0, 0, 1], [0, 0, 1]], float)
    v, f, c = geometry_mod._ribbon(pts, 0.1, np.array([0, 0, 1.0]), cols)
    assert len(f) == 2 * 3 and len(v) == 4 * 3  # the NaN splits the strip; 3 segments
    assert np.allclose(c[:4], [1, 0, 0]) and np.allclose(c[4:8], [0, 1, 0]) and np.allclose(c[8:], [0, 0, 1])
    assert np.allclose(np.abs(v[:, 1]), 0.1)


# --------------------------------------------------------------------------- a real browser


def test_scene_draws_in_headless_chromium(scene_file, short_run, tmp_path):
    if chromium() is None:
        if IN_CI:
            pytest.fail("CI is set but Chromium is missing: install Debian's 'chromium' package "
                        "(.ci/run does: apt-get install -y chromium); the scene test must not skip in CI")
        pytest.skip("no /usr/bin/chromium (apt-get install chromium); runs and must pass when CI is set")
    from PIL import Image

    png = tmp_path / "scene.png"
    # '#no-overlay' hides the HTML legend, whose swatches have the very colours checked below
    r = screenshot(scene_file, png, fragment="#no-overlay")
    assert r.returncode == 0, r.stderr[-2000:]
    assert png.is_file() and png.stat().st_size > 0, r.stderr[-2000:]
    img = np.asarray(Image.open(png).convert("RGB"))
    assert img.shape[:2] == (800, 1280)
    flat = img.reshape(-1, 3)
    assert len(np.unique(flat, axis=0)) > 50, "the screenshot is (nearly) one colour: WebGL did not draw"
    # the paths' colours appear, drawn by WebGL (unlit, so exact up to antialiasing)
    mode = short_run[0].log["mode"].astype(int)
    dt = float(np.median(np.diff(short_run[0].log["t"])))
    # each for at least 0.3 s (the bounded pull brings the tip into view in 0.64 s)
    expected = {style.MODES[m][1]: style.MODES[m][0] for m in (1, 3, 2) if np.sum(mode == m) * dt > 0.3}
    assert len(expected) == 3, expected  # the short run shows all three kinds of feedback
    expected[style.FLANGE] = "flange path"
    expected[style.EXTERNAL] = "external region"
    missing = {label: colour_pixels(img, colour) for colour, label in expected.items()
               if colour_pixels(img, colour) < 30}
    assert not missing, f"colours not drawn (pixel counts): {missing}; screenshot {png}"


def test_pixel_check_catches_a_failed_webgl(scene_file, tmp_path):
    """Negative control: with WebGL off, Chromium still exits 0, and the pixel check fails."""
    if chromium() is None:
        pytest.skip("no Chromium (the positive browser test reports this, and fails under CI)")
    from PIL import Image

    png = tmp_path / "nogl.png"
    with tempfile.TemporaryDirectory(prefix="rfc-chromium-") as profile:
        r = subprocess.run(
            [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-software-rasterizer",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--no-first-run", f"--user-data-dir={profile}", "--virtual-time-budget=3000",
             "--window-size=1280,800", f"--screenshot={png}", scene_file.resolve().as_uri() + "#no-overlay"],
            capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert r.returncode == 0  # the exit code says nothing about WebGL
    img = np.asarray(Image.open(png).convert("RGB"))
    if len(np.unique(img.reshape(-1, 3), axis=0)) > 50:
        pytest.skip("this Chromium draws WebGL even with --disable-gpu --disable-software-rasterizer")
    assert all(colour_pixels(img, c) < 30 for c in (style.MODES[1][1], style.FLANGE))


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
def test_no_server_outlives_a_stopped_viewer_process(run_dir, sig):
    """`rfc view` ended by SIGTERM (cleanup) or even SIGKILL (PR_SET_PDEATHSIG) leaves no server."""
    import signal
    import time

    code = "import sys; from rfc.viz import view; view(sys.argv[1], open_browser=False)"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    p = subprocess.Popen([sys.executable, "-c", code, str(run_dir)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = p.stdout.readline()
        assert "http://127.0.0.1:" in line, (line, p.stderr.read() if p.poll() is not None else "")
        servers = [pid for pid, ppid in meshcat_servers().items() if ppid == p.pid]
        assert len(servers) == 1
        p.send_signal(getattr(signal, sig))
        p.wait(30)
        deadline = time.monotonic() + 10
        while servers[0] in meshcat_servers() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert servers[0] not in meshcat_servers(), f"the meshcat server outlived a viewer ended by {sig}"
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
