"""The meshcat scene of a run (robot, camera, regions, paths, animation) and its viewer.

One module per concept (docs/architecture.md):

- :mod:`rfc.viz.server`: the meshcat server, started and always ended
  (:func:`meshcat_visualizer`, :class:`ViewerError`);
- :mod:`rfc.viz.geometry`: ribbons, planes, polygons, poses, the robot's visual model;
- :mod:`rfc.viz.scene`: :func:`build_scene` (vis, run), the layers, the legend and overlay;
- :mod:`rfc.viz.export`: :func:`save_scene` (run, folder) -> Path and :func:`scene_html`,
  the self-contained ``scene.html``;
- :mod:`rfc.viz.live`: :func:`view` (run_dir, open_browser=True, block=True) -> URL,
  the live viewer.

Every public name is importable from ``rfc.viz`` and from ``rfc.viz.scene``.
See docs/visualization.md.
"""

from .export import save_scene, scene_html, sequential_commands
from .live import view
from .scene import DEFAULT_FPS, LAYERS, SceneInfo, build_scene, legend_png
from .server import ViewerError, meshcat_visualizer

__all__ = [
    "DEFAULT_FPS",
    "LAYERS",
    "SceneInfo",
    "ViewerError",
    "build_scene",
    "legend_png",
    "meshcat_visualizer",
    "save_scene",
    "scene_html",
    "sequential_commands",
    "view",
]
