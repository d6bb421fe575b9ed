"""The figures of docs/experiments/markers.md (issue #18): a synthetic run of three markers.

Not a closed-loop run of m markers (that is the stacked law's, markers_law): the paper's one-point run
(SCARA, PSD camera, start outside the view) gives the tip, marker 1; markers 2 and 3 are placed by a
``kind = "pattern"`` trajectory about the tip (the paper's circle as its path, a ±20° rotation and a
±10 % scale at the circle's rate), their true images turned about the tip by an orientation error that
decays from 4° with a time constant of 3 s (rfc.features.synthetic_run). Writes docs/img/markers/
image.png, error.png, orientation.png, camera_view.png and, with Chromium, scene.png; prints the
summary keys of rfc.features.

    python scripts/markers_figures.py [--duration 40] [--out docs/img/markers]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from rfc import plots
from rfc.experiments import paper_config, simulate
from rfc.features import feature_summary, synthetic_run
from rfc.trajectory import PatternTrajectory, compile_trajectory

#: the markers' image at rest about the tip (V): marker 2 to its right, marker 3 below it
OFFSETS = np.array([[0.0, 0.0], [0.25, 0.05], [0.05, 0.3]])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--out", default="docs/img/markers")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    res, _ = simulate(paper_config(), duration=a.duration, quiet=True)
    tr = res.setup.trajectory
    ct = compile_trajectory(PatternTrajectory(OFFSETS + np.asarray(tr.centre), tr.source, rotation_deg=20.0,
                                              scale_amplitude=0.1))
    run = synthetic_run(res, ct)
    for name, fig in (("image.png", plots.plot_image(run)), ("error.png", plots.plot_error(run)),
                      ("orientation.png", plots.plot_orientation(run)),
                      ("camera_view.png", plots.camera_frame(run, 12.0))):
        fig.savefig(out / name, dpi=110, bbox_inches="tight", pad_inches=0.05)
    chromium = shutil.which("chromium")
    if chromium:
        from rfc.viz import save_scene

        with tempfile.TemporaryDirectory() as tmp, tempfile.TemporaryDirectory() as profile:
            html = save_scene(run, Path(tmp))
            subprocess.run([chromium, "--headless", "--no-sandbox", "--enable-unsafe-swiftshader",
                            "--disable-background-networking", "--no-first-run", f"--user-data-dir={profile}",
                            "--host-resolver-rules=MAP * ~NOTFOUND", "--virtual-time-budget=8000",
                            "--window-size=1280,800", f"--screenshot={(out / 'scene.png').resolve()}",
                            html.resolve().as_uri()], check=True, capture_output=True, timeout=300)
    log = run.log
    fs = feature_summary(log["t"], log["x"], log["x_d"], log["seen_markers"], log["w"], ct.period)
    print(json.dumps({"trajectory": ct.summary(), **fs}, indent=1, default=float))


if __name__ == "__main__":
    main()
