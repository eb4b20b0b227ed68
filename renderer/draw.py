"""Draw one top-down frame (a BGR numpy image) of a road and vehicle rectangles.

Drawing knows nothing of tracks, selection or encoding: it takes a road, a camera, the point
the camera follows and vehicle rectangles in road coordinates. The clip renderer and the
navigation episode renderer (``renderer/costmap.py``) both draw with :class:`FramePainter`.

Why it is fast: the road (surface, solid edges, dashed lane lines) is rendered once into a band
one dash period wider than the frame; each frame copies a shifted slice of it, so the dashes
move with the road at the cost of one memory copy. All rectangles of one colour are filled by
one ``cv2.fillPoly`` call with sub-pixel vertices (``shift``) and anti-aliased edges.

Every vehicle carries a dark windscreen a little behind its front bumper, so the direction it
faces can be seen in a still frame (a plain rectangle looks the same both ways round).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from renderer.camera import Camera
from renderer.road import RoadSection

__all__ = ["BGR", "Boxes", "FramePainter", "Style", "box_corners", "windscreen_corners"]

BGR = tuple[int, int, int]

#: Fractional bits of the fixed-point vertices passed to OpenCV (1/16 px resolution).
_SHIFT = 4

#: Called with (image, camera, view_x, view_y) between road and vehicles (underlay) or after
#: the vehicles (overlay), e.g. a cost-map heat layer or route lines.
Layer = Callable[[np.ndarray, Camera, float, float], None]


@dataclass(frozen=True)
class Style:
    """Colours (BGR) and marking sizes of a frame. Sizes in metres scale with the camera.

    The colours are few and far apart so a test (or a viewer on a poor phone screen) tells road,
    markings, grey vehicles and the red target apart after yuv420p chroma subsampling.
    Lane-line dash and gap follow US freeway practice (10 ft line, 30 ft gap).
    """

    background: BGR = (70, 100, 70)  # verge, muted green
    off_section: BGR = (40, 40, 40)  # outside the recorded section: no data, so no road drawn
    road: BGR = (90, 90, 90)
    marking: BGR = (235, 235, 235)
    vehicle: BGR = (185, 185, 185)
    target: BGR = (30, 30, 220)
    windscreen: BGR = (75, 45, 25)  # dark blue glass: the heading mark on every vehicle
    edge_width_m: float = 0.25  # [m]
    line_width_m: float = 0.15  # [m]
    dash_m: float = 3.0  # [m]
    gap_m: float = 9.0  # [m]
    verge_m: float = 1.5  # paved shoulder drawn outside each edge [m]
    scale_bar_m: float = 10.0  # [m]
    min_line_px: int = 2  # markings never thinner than this, or they flicker after encoding
    # Windscreen, as fractions of the vehicle's cab length min(length, cab_m) [-]: it starts
    # `hood` behind the front bumper and is `windscreen_len` long, across `windscreen_span` of
    # the vehicle's width. A truck gets a car-sized windscreen at the front of its cab.
    cab_m: float = 4.5  # [m]
    hood: float = 0.2
    windscreen_len: float = 0.2
    windscreen_span: float = 0.76
    heading_marks: bool = True

    @property
    def dash_period_m(self) -> float:
        return self.dash_m + self.gap_m


@dataclass(frozen=True)
class Boxes:
    """Vehicle rectangles in road coordinates, arrays of shape (n,).

    Parameters
    ----------
    cx, cy : ndarray
        Centre of each rectangle [m] (note: the canonical table's ``x`` is the *front* bumper;
        :func:`analysis.road.front_to_centre` gives the centre).
    length, width : ndarray
        Size [m].
    heading : ndarray
        Angle of travel [rad], 0 = along +x, positive towards +y (towards the right-hand lanes).
    """

    cx: np.ndarray
    cy: np.ndarray
    length: np.ndarray
    width: np.ndarray
    heading: np.ndarray

    def __len__(self) -> int:
        return int(np.asarray(self.cx).shape[0])

    def take(self, index: np.ndarray) -> Boxes:
        """The rectangles at ``index`` (an integer or boolean index array)."""
        return Boxes(
            np.asarray(self.cx)[index],
            np.asarray(self.cy)[index],
            np.asarray(self.length)[index],
            np.asarray(self.width)[index],
            np.asarray(self.heading)[index],
        )


def box_corners(boxes: Boxes) -> tuple[np.ndarray, np.ndarray]:
    """Road coordinates of the four corners of every rectangle, each of shape (n, 4) [m]."""
    c, s = np.cos(boxes.heading), np.sin(boxes.heading)
    hl = np.asarray(boxes.length)[:, None] * np.array([0.5, 0.5, -0.5, -0.5])
    hw = np.asarray(boxes.width)[:, None] * np.array([-0.5, 0.5, 0.5, -0.5])
    x = np.asarray(boxes.cx)[:, None] + hl * c[:, None] - hw * s[:, None]
    y = np.asarray(boxes.cy)[:, None] + hl * s[:, None] + hw * c[:, None]
    return x, y


def windscreen_corners(boxes: Boxes, style: Style) -> tuple[np.ndarray, np.ndarray]:
    """Road coordinates of the windscreen corners of every rectangle, each (n, 4) [m]."""
    length = np.asarray(boxes.length, dtype=np.float64)
    cab = np.minimum(length, style.cab_m)
    front = 0.5 * length - style.hood * cab  # along the heading, from the centre [m]
    back = front - style.windscreen_len * cab
    half = 0.5 * style.windscreen_span * np.asarray(boxes.width, dtype=np.float64)
    along = np.stack([front, front, back, back], axis=1)
    across = np.stack([-half, half, half, -half], axis=1)
    c, s = np.cos(boxes.heading)[:, None], np.sin(boxes.heading)[:, None]
    x = np.asarray(boxes.cx)[:, None] + along * c - across * s
    y = np.asarray(boxes.cy)[:, None] + along * s + across * c
    return x, y


class FramePainter:
    """Draws frames of one road seen by one camera.

    Parameters
    ----------
    road : RoadSection
        Lanes and the recorded section; nothing is drawn outside ``[x_start, x_end]``.
    camera : Camera
        Frame size, scale and the pixel the followed point is drawn at.
    style : Style
        Colours and marking sizes.
    """

    def __init__(self, road: RoadSection, camera: Camera, style: Style | None = None) -> None:
        self.road = road
        self.camera = camera
        self.style = style or Style()
        self._period_px = self.style.dash_period_m * camera.px_per_m
        self._margin_px = int(math.ceil(self.style.verge_m * camera.px_per_m)) + 2
        self._band = self._render_band()
        self._scale_bar = self._scale_bar_slices()
        # Whole-frame fills are copies of these (a memcpy), not broadcasts of a BGR triple,
        # which numpy does ~20x slower.
        self._background = _solid(camera, self.style.background)
        self._off_section = _solid(camera, self.style.off_section)

    # -- pre-rendered road -----------------------------------------------------------------

    def _line_px(self, width_m: float) -> int:
        return max(self.style.min_line_px, int(round(width_m * self.camera.px_per_m)))

    def _band_row(self, y: float) -> float:
        """Band row (fractional) of lateral position ``y`` [m]."""
        return self._margin_px + y * self.camera.px_per_m

    def _render_band(self) -> np.ndarray:
        """The road across its full width, one dash period wider than the frame."""
        st, cam, road = self.style, self.camera, self.road
        ppm = cam.px_per_m
        rows = int(math.ceil(road.width * ppm)) + 2 * self._margin_px + 1
        cols = cam.width + int(math.ceil(self._period_px)) + 2
        band = np.empty((rows, cols, 3), np.uint8)
        band[:] = st.background
        shoulder = st.verge_m * ppm
        top, bottom = self._band_row(0) - shoulder, self._band_row(road.width) + shoulder
        band[int(round(top)) : int(round(bottom)) + 1] = st.road
        scale = 1 << _SHIFT
        edge_px = self._line_px(st.edge_width_m)
        for y in road.edges:
            r = self._band_row(float(y))
            _fill_rows(band, r, edge_px, st.marking)
        line_px = self._line_px(st.line_width_m)
        # Dash k covers band columns [k P, k P + D] (P period, D dash, in px); column i of the
        # band is road x = i / ppm modulo P, see `draw`.
        starts = np.arange(0, cols + self._period_px, self._period_px)
        ends = starts + st.dash_m * ppm
        polys = []
        # Built once per painter (a few dozen dashes), not per frame.
        for y in road.lane_lines:
            r0 = self._band_row(float(y)) - line_px / 2
            r1 = r0 + line_px
            for a, b in zip(starts, ends, strict=True):
                polys.append(
                    np.round(np.array([[a, r0], [b, r0], [b, r1], [a, r1]]) * scale).astype(
                        np.int32
                    )
                )
        if polys:
            cv2.fillPoly(band, polys, st.marking, lineType=cv2.LINE_AA, shift=_SHIFT)
        return band

    def _scale_bar_slices(self) -> list[tuple[slice, slice]]:
        """A horizontal bar of ``scale_bar_m`` with end ticks, bottom left, as (rows, cols).

        Drawn as whole pixels so its length is exact: the white columns span
        ``scale_bar_m * px_per_m`` pixels from first to last.
        """
        cam = self.camera
        length = int(round(self.style.scale_bar_m * cam.px_per_m))
        pad = max(8, cam.height // 30)
        u0, v0 = pad, cam.height - pad - 2
        tick = max(3, cam.height // 90)
        return [
            (slice(v0, v0 + 2), slice(u0, u0 + length + 1)),
            (slice(v0 - tick, v0), slice(u0, u0 + 2)),
            (slice(v0 - tick, v0), slice(u0 + length - 1, u0 + length + 1)),
        ]

    # -- per frame ------------------------------------------------------------------------

    def road_rows(self, view_y: float) -> dict[str, np.ndarray]:
        """Frame rows (fractional) of the road edges and lane lines while following ``view_y``."""
        _, v_edges = self.camera.to_pixels(0.0, self.road.edges, 0.0, view_y)
        _, v_lines = self.camera.to_pixels(0.0, self.road.lane_lines, 0.0, view_y)
        return {"edges": np.asarray(v_edges), "lane_lines": np.asarray(v_lines)}

    def section_columns(self, view_x: float) -> tuple[int, int]:
        """Frame columns ``[lo, hi)`` inside the recorded section while following ``view_x``."""
        cam = self.camera
        u_start, _ = cam.to_pixels(self.road.x_start, 0.0, view_x, 0.0)
        u_end, _ = cam.to_pixels(self.road.x_end, 0.0, view_x, 0.0)
        # Columns whose pixel centre lies inside [x_start, x_end].
        lo = (
            int(np.clip(math.ceil(float(u_start)), 0, cam.width))
            if math.isfinite(self.road.x_start)
            else 0
        )
        hi = (
            int(np.clip(math.floor(float(u_end)) + 1, 0, cam.width))
            if math.isfinite(self.road.x_end)
            else cam.width
        )
        return lo, max(lo, hi)

    def draw(
        self,
        view_x: float,
        view_y: float,
        boxes: Boxes,
        *,
        target: int | None = None,
        colors: np.ndarray | None = None,
        underlay: Layer | None = None,
        overlay: Layer | None = None,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Draw one frame.

        Parameters
        ----------
        view_x, view_y : float
            Road point [m] the camera follows; drawn at ``camera.anchor_px``.
        boxes : Boxes
            Vehicles to draw (any subset; those outside the frame cost nothing).
        target : int, optional
            Index into ``boxes`` of the vehicle drawn in ``style.target`` colour, on top.
        colors : ndarray of shape (n, 3), optional
            Per-box BGR colours instead of ``style.vehicle`` (e.g. an ego car in another colour);
            ``target`` still overrides its box.
        underlay, overlay : callable, optional
            ``f(image, camera, view_x, view_y)`` drawing into the image before (after) the
            vehicles, e.g. a cost-map heat layer (route lines).
        out : ndarray of shape (height, width, 3), uint8, optional
            Image to draw into (reused across frames to avoid allocation).

        Returns
        -------
        ndarray of shape (height, width, 3), uint8, BGR
        """
        cam, st = self.camera, self.style
        if out is None:
            out = np.empty((cam.height, cam.width, 3), np.uint8)
        np.copyto(out, self._background)
        self._paste_road(out, view_x, view_y)
        if underlay is not None:
            underlay(out, cam, view_x, view_y)
        self._draw_boxes(out, view_x, view_y, boxes, target, colors)
        if overlay is not None:
            overlay(out, cam, view_x, view_y)
        lo, hi = self.section_columns(view_x)
        # Outside the recorded section there is no data: blank it after the vehicles so that a
        # vehicle crossing the section edge is cut there and slides in or out across it.
        out[:, :lo] = self._off_section[:, :lo]
        out[:, hi:] = self._off_section[:, hi:]
        for rows, cols in self._scale_bar:
            out[rows, cols] = st.marking
        return out

    def _paste_road(self, out: np.ndarray, view_x: float, view_y: float) -> None:
        cam, band = self.camera, self._band
        ppm = cam.px_per_m
        u0, v0 = cam.anchor_px
        # Frame column u shows road x = view_x + (u - u0) / ppm; band column i shows x = i / ppm
        # (mod one dash period), so frame column u is band column u + shift.
        shift = int(round(((view_x - u0 / ppm) % self.style.dash_period_m) * ppm))
        # Band row j is y = (j - margin) / ppm; frame row v is y = view_y + (v - v0) / ppm.
        dv = int(round(v0 - self._margin_px - view_y * ppm))
        r0, r1 = max(0, dv), min(cam.height, dv + band.shape[0])
        if r1 > r0:
            out[r0:r1] = band[r0 - dv : r1 - dv, shift : shift + cam.width]

    def _draw_boxes(
        self,
        out: np.ndarray,
        view_x: float,
        view_y: float,
        boxes: Boxes,
        target: int | None,
        colors: np.ndarray | None,
    ) -> None:
        if len(boxes) == 0:
            return
        pts = self._fixed_point(box_corners(boxes), view_x, view_y)
        # Only rectangles that touch the frame are passed to OpenCV.
        w, h = (self.camera.width + 1) << _SHIFT, (self.camera.height + 1) << _SHIFT
        inside = (
            (pts[..., 0].max(1) >= 0)
            & (pts[..., 0].min(1) <= w)
            & (pts[..., 1].max(1) >= 0)
            & (pts[..., 1].min(1) <= h)
        )
        is_target = np.zeros(len(boxes), bool)
        if target is not None:
            is_target[target] = True
        others = inside & ~is_target
        if colors is None:
            if others.any():
                cv2.fillPoly(
                    out, list(pts[others]), self.style.vehicle, lineType=cv2.LINE_AA, shift=_SHIFT
                )
        else:
            colors = np.asarray(colors, dtype=np.uint8)
            # One fillPoly call per distinct colour (few), not per vehicle.
            keys = colors[others]
            for color in np.unique(keys, axis=0):
                sel = np.flatnonzero(others)[(keys == color).all(axis=1)]
                cv2.fillPoly(
                    out,
                    list(pts[sel]),
                    tuple(int(c) for c in color),
                    lineType=cv2.LINE_AA,
                    shift=_SHIFT,
                )
        marks = (
            self._fixed_point(windscreen_corners(boxes, self.style), view_x, view_y)
            if self.style.heading_marks
            else None
        )
        if marks is not None and others.any():
            cv2.fillPoly(
                out, list(marks[others]), self.style.windscreen, lineType=cv2.LINE_AA, shift=_SHIFT
            )
        if target is not None and inside[target]:
            cv2.fillPoly(out, [pts[target]], self.style.target, lineType=cv2.LINE_AA, shift=_SHIFT)
            if marks is not None:
                cv2.fillPoly(
                    out, [marks[target]], self.style.windscreen, lineType=cv2.LINE_AA, shift=_SHIFT
                )

    def _fixed_point(
        self, corners: tuple[np.ndarray, np.ndarray], view_x: float, view_y: float
    ) -> np.ndarray:
        """Road corners (n, 4) -> OpenCV fixed-point pixel vertices (n, 4, 2)."""
        u, v = self.camera.to_pixels(*corners, view_x, view_y)
        return np.round(np.stack([u, v], axis=-1) * (1 << _SHIFT)).astype(np.int32)


def _solid(camera: Camera, color: BGR) -> np.ndarray:
    img = np.empty((camera.height, camera.width, 3), np.uint8)
    img[:] = color
    return img


def _fill_rows(img: np.ndarray, centre_row: float, thickness: int, color: BGR) -> None:
    """Fill ``thickness`` whole rows centred on the fractional row ``centre_row``."""
    r0 = int(math.floor(centre_row - (thickness - 1) / 2 + 0.5))
    img[max(0, r0) : max(0, r0 + thickness)] = color
