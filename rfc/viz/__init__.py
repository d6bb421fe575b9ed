"""The meshcat scene of a run (robot, camera, regions, paths, animation) and its viewer.

Public API (see :mod:`rfc.viz.scene` and docs/visualization.md):

- :func:`build_scene` (vis, run): draw a run into a ``meshcat.Visualizer``;
- :func:`save_scene` (run, folder) -> Path: write ``folder/scene.html``, self-contained;
- :func:`view` (run_dir, open_browser=True, block=True) -> URL: the live viewer;
- :func:`meshcat_visualizer`: a context manager that ends its meshcat server.
"""

from .scene import (
    DEFAULT_FPS,
    LAYERS,
    SceneInfo,
    ViewerError,
    build_scene,
    meshcat_visualizer,
    save_scene,
    scene_html,
    view,
)

__all__ = [
    "DEFAULT_FPS",
    "LAYERS",
    "SceneInfo",
    "ViewerError",
    "build_scene",
    "meshcat_visualizer",
    "save_scene",
    "scene_html",
    "view",
]
