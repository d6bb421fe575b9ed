"""Colours shared by the figures, the camera-eye GIF and the meshcat scene.

The tool tip's path is coloured by which feedback acts at that instant (the
``mode`` signal of the log: bit 1 = Cartesian term Δε_r ≠ 0, bit 2 = image term
Δε_x ≠ 0), with the same colours everywhere so a legend reads the same.
"""

from __future__ import annotations

import numpy as np

#: mode code -> (label, hex colour)
MODES: dict[int, tuple[str, str]] = {
    0: ("no feedback acts", "#7f7f7f"),
    1: ("Cartesian feedback only", "#1f77b4"),
    3: ("Cartesian and vision feedback", "#9467bd"),
    2: ("vision feedback only", "#2ca02c"),
}

DESIRED = "#d62728"  # desired image trajectory
FLANGE = "#ff7f0e"  # flange path
FOV = "#000000"  # sensor bounds / FOV footprint
EXTERNAL = "#8c564b"  # external region (10)
REFERENCE = "#e377c2"  # reference region (11)
TASK = "#bcbd22"  # task region (13)
BOX = "#17becf"  # Cartesian box (19)
CAMERA = "#444444"
#: the feature points (markers) of a tool with m > 1 (issue #18): marker i has MARKERS[i % len(MARKERS)]; marker 2's
#: dark magenta was a dark green (#006d2c) too close to "vision feedback only" in paths.png (the newcomer of #18)
MARKERS = ("#08519c", "#c51b7d", "#b8860b", "#54278f", "#7f2704", "#0a7c8c", "#4d4d4d")
#: and its symbol in the camera view (marker 1, the tip, a dot as for one point)
MARKER_SHAPES = ("o", "s", "^", "D", "v", "P", "X")


def hex_to_rgb(h: str) -> tuple[float, float, float]:
    """'#rrggbb' -> (r, g, b) in [0, 1]."""
    h = h.lstrip("#")
    return tuple(int(h[i:i + 2], 16) / 255.0 for i in (0, 2, 4))


def hex_to_int(h: str) -> int:
    """'#rrggbb' -> 0xrrggbb (meshcat's colour format)."""
    return int(h.lstrip("#"), 16)


def mode_rgb(mode: np.ndarray) -> np.ndarray:
    """(K,) mode codes -> (K, 3) RGB colours in [0, 1]."""
    mode = np.asarray(mode).astype(int)
    out = np.empty((mode.size, 3))
    for code, (_, colour) in MODES.items():
        out[mode == code] = hex_to_rgb(colour)
    return out
