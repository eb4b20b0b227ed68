"""Road-to-pixel transform of a top-down camera that follows a point on the road.

The road is horizontal with travel to the right. ``y`` grows from the road's left edge, which
for a driver facing right is *up* on the screen, so ``y`` grows *down* in pixel rows, as image
rows do: no mirror is needed. One scale ``px_per_m`` for both axes and for every clip, so sizes
and gaps compare across clips. Pixel coordinates are those of OpenCV: pixel ``(u, v)`` is
column ``u``, row ``v``, and integer coordinates are pixel centres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from analysis.errors import InputError

__all__ = ["Camera"]


@dataclass(frozen=True)
class Camera:
    """A camera fixed to a followed point: that point is always drawn at pixel ``anchor``.

    Parameters
    ----------
    width, height : int
        Frame size [px]; both even, as yuv420p requires.
    px_per_m : float
        Scale [px/m].
    anchor : tuple of float, optional
        Pixel ``(u, v)`` where the followed point is drawn; the frame centre by default.
    """

    width: int
    height: int
    px_per_m: float
    anchor: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if value < 16 or value % 2:
                raise InputError(f"`{name}` must be an even number >= 16 [px]; got {value}")
        if not self.px_per_m > 0:
            raise InputError(f"`px_per_m` must be > 0 [px/m]; got {self.px_per_m}")

    @property
    def anchor_px(self) -> tuple[float, float]:
        """Pixel ``(u, v)`` of the followed point."""
        if self.anchor is not None:
            return self.anchor
        return ((self.width - 1) / 2, (self.height - 1) / 2)

    def to_pixels(
        self, x: npt.ArrayLike, y: npt.ArrayLike, view_x: npt.ArrayLike, view_y: npt.ArrayLike
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pixel ``(u, v)`` of road points ``(x, y)`` [m] while following ``(view_x, view_y)`` [m].

        Broadcasts: e.g. ``x`` of shape (n_frames, n_vehicles) with ``view_x`` of shape
        (n_frames, 1).
        """
        u0, v0 = self.anchor_px
        return (
            u0 + (np.asarray(x, dtype=np.float64) - np.asarray(view_x)) * self.px_per_m,
            v0 + (np.asarray(y, dtype=np.float64) - np.asarray(view_y)) * self.px_per_m,
        )

    def to_road(
        self, u: npt.ArrayLike, v: npt.ArrayLike, view_x: npt.ArrayLike, view_y: npt.ArrayLike
    ) -> tuple[np.ndarray, np.ndarray]:
        """Inverse of :meth:`to_pixels`: road ``(x, y)`` [m] of pixels ``(u, v)``."""
        u0, v0 = self.anchor_px
        return (
            np.asarray(view_x) + (np.asarray(u, dtype=np.float64) - u0) / self.px_per_m,
            np.asarray(view_y) + (np.asarray(v, dtype=np.float64) - v0) / self.px_per_m,
        )

    def view_x_range(self, view_x: float) -> tuple[float, float]:
        """Road ``x`` [m] at the left and right frame borders (outer pixel edges)."""
        u0, _ = self.anchor_px
        return (
            view_x + (-0.5 - u0) / self.px_per_m,
            view_x + (self.width - 0.5 - u0) / self.px_per_m,
        )
