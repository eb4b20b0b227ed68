"""Off-screen top-down clips from trajectories: OpenCV draws, PyAV (libx264) encodes H.264.

Modules, one job each: :mod:`~renderer.road` (road geometry and the recorded section),
:mod:`~renderer.poses` (each row's rectangle as drawn), :mod:`~renderer.interpolate`
(10 Hz -> 30 fps), :mod:`~renderer.camera` (road -> pixel), :mod:`~renderer.draw` (one frame),
:mod:`~renderer.encode` (H.264 MP4 writer), :mod:`~renderer.select` (which windows),
:mod:`~renderer.manifest` (manifest.json), :mod:`~renderer.clips` (orchestration).
"""

from renderer._version import __version__

__all__ = ["__version__"]
