"""Issue #18: `rfc run` of an m-marker config writes every figure, the camera view and the scene, and a complete folder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rfc import cli

EXAMPLE = Path(__file__).resolve().parent.parent / "rfc" / "experiments" / "ur5_markers.toml"


def test_rfc_run_of_markers_writes_every_figure_and_a_complete_folder(tmp_path, capsys):
    from rfc.results import check_complete

    out = tmp_path / "m3"
    code = cli.main(["run", str(EXAMPLE), "--out", str(out), "--quiet", "--duration", "1.5"])
    err = capsys.readouterr().err
    assert code in (cli.EXIT_NOT_TRACKED, 0), err
    check_complete(out)
    names = {p.name for p in out.iterdir()}
    want = {"config.toml", "log.npz", "summary.json", "paths.png", "image.png", "error.png", "orientation.png",
            "depth.png", "lyapunov.png", "camera_view.png", "camera_view.gif", "scene.html"}
    assert want <= names, want - names
    assert "was not written" not in err, err
    summary = json.loads((out / "summary.json").read_text())
    assert not summary.get("output_failures"), summary.get("output_failures")
    assert summary["markers"] == 3 and summary["outcome"]
    with np.load(out / "log.npz") as z:  # the contract's names and shapes
        n = len(z["t"])
        for key, shape in (("x", (n, 6)), ("x_d", (n, 6)), ("x_meas", (n, 6)), ("xd_meas", (n, 6)),
                           ("x_hat", (n, 6)), ("Z", (n, 3)), ("Z_hat", (n, 3)), ("meas_age", (n, 3)),
                           ("sensor_why", (n, 3)), ("seen_markers", (n, 3)), ("seen_used", (n, 3)),
                           ("r_markers", (n, 9)), ("seen", (n,)), ("r_t", (n, 3))):
            assert z[key].shape == shape, (key, z[key].shape)
    # the scene holds every marker, its path and its ray (the commands of tests/test_viz.py)
    from test_viz import commands

    paths = {c.get("path", "") for c in commands((out / "scene.html").read_text(encoding="utf-8"))}
    for i in (1, 2, 3):
        for node in (f"features/path{i}", f"features/marker{i}/ball", f"features/ray{i}/line"):
            assert f"/meshcat/paths/{node}" in paths, node
