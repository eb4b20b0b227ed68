"""A closed-loop episode as a clip: vehicles, each policy's chosen route and the TDBM cost map
around the neighbours (paper Fig. 5), drawn with :class:`renderer.draw.FramePainter` and encoded
with :class:`renderer.encode.H264Writer`.

The cost map at a road point ``p`` is the TDBM proximity ``Σ_n c(n)`` the ego would pay if its
centre were at ``p`` now (DESIGN §7, fixed form), with each neighbour's place (ahead, behind,
beside) taken relative to ``p``: :func:`analysis.navigation.costs.cost_field`, the field the
planner's kernel integrates along a candidate (tested against it), sampled on a grid every
``grid_px`` pixels and shown as a heat layer under the
vehicles. Routes: red = the TDBM cost's best candidate, white = AutonoVi's (paper Fig. 5),
both evaluated in the same state; the ego is the red car, high-risk drivers (SUMO types
aggressive/weaving) are orange, the others grey.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from analysis.errors import InputError
from analysis.navigation.costs import ProximityParams, cost_field
from analysis.road import DEFAULT_LANE_WIDTH, DEFAULT_VEHICLE_LENGTH, DEFAULT_VEHICLE_WIDTH
from renderer.camera import Camera
from renderer.draw import Boxes, FramePainter, Layer
from renderer.encode import H264Writer
from renderer.road import RoadSection

__all__ = ["render_episode_clip"]

#: BGR colours of the overlay.
TDBM_ROUTE = (40, 40, 235)
AUTONOVI_ROUTE = (245, 245, 245)
HIGH_RISK = (0, 140, 255)
OTHER = (185, 185, 185)
EGO = (30, 30, 220)
#: Cost shown at the top colour. The largest cost one neighbour can add is ρ·max(B) ≤ 1; a fixed
#: scale keeps colours comparable across frames and clips (0.5: typical risky neighbours reach
#: the top colours).
HEAT_SCALE = 0.5


def render_episode_clip(
    result: Any,
    path: str | Path,
    *,
    width: int = 1280,
    height: int = 320,
    px_per_m: float = 11.0,
    fps: int = 10,
    grid_px: int = 4,
    params: ProximityParams = ProximityParams(),
    lane_width: float = DEFAULT_LANE_WIDTH,
) -> Path:
    """Encode a recorded episode (``EpisodeConfig(record=True)``) as an H.264 MP4.

    Parameters
    ----------
    result : analysis.navigation.closed_loop.EpisodeResult
        With ``frames`` (one per planner step, 0.1 s apart).
    path : path
        Output ``.mp4``; its folder is created.
    width, height : int
        Frame size [px] (even).
    px_per_m : float
        Scale [px/m].
    fps : int
        Output frame rate [Hz]; 10 = one frame per planner step (real time).
    grid_px : int
        Cost-map sampling step [px] (bilinear upsampling in between).
    params : ProximityParams
        Of the cost map (:func:`analysis.navigation.costs.cost_field`).
    lane_width : float
        [m], the episode's.

    Raises
    ------
    InputError
        If the episode has no frames (it was not run with ``record=True``).
    """
    frames = result.frames
    if not frames:
        raise InputError("episode has no frames; run it with EpisodeConfig(record=True)")
    road = RoadSection(lanes=result.config.lanes, lane_width=lane_width)
    camera = Camera(
        width=width, height=height, px_per_m=px_per_m, anchor=(width * 0.35, height / 2)
    )
    painter = FramePainter(road, camera)
    view_y = road.width / 2
    heat = _HeatGrid(camera, road, width=width, height=height, grid_px=grid_px, params=params)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    image = np.empty((height, width, 3), np.uint8)
    with H264Writer(path, width=width, height=height, fps=fps) as writer:
        for f in frames:  # one image per recorded step: encoding is sequential
            ex, ey, epsi, espeed = f.ego
            colour, alpha = heat.layer(f, ex, view_y)
            boxes, colors = _vehicles(f, ex, ey, epsi)
            painter.draw(
                ex,
                view_y,
                boxes,
                target=len(f.x),
                colors=colors,
                underlay=_heat_underlay(colour, alpha),
                overlay=_routes_overlay(f, result.config.situation, espeed),
                out=image,
            )
            writer.write(image)
    return path


class _HeatGrid:
    """The cost map sampled every ``grid_px`` pixels, upsampled to the frame as colours."""

    def __init__(
        self,
        camera: Camera,
        road: RoadSection,
        *,
        width: int,
        height: int,
        grid_px: int,
        params: ProximityParams,
    ) -> None:
        self.camera, self.road, self.params = camera, road, params
        self.width, self.height = width, height
        self.gw, self.gh = width // grid_px, height // grid_px
        gu = (np.arange(self.gw) + 0.5) * grid_px - 0.5
        gv = (np.arange(self.gh) + 0.5) * grid_px - 0.5
        self.uu, self.vv = np.meshgrid(gu, gv)
        self.on_road_rows: np.ndarray | None = None

    def layer(self, f: Any, ex: float, view_y: float) -> tuple[np.ndarray, np.ndarray]:
        """BGR colour and alpha of frame ``f``'s heat layer, the camera following ``ex``."""
        road = self.road
        gx, gy = self.camera.to_road(self.uu, self.vv, np.asarray(ex), np.asarray(view_y))
        field = cost_field(
            gx.ravel(),
            gy.ravel(),
            f.x,
            f.y,
            f.place_w,
            f.far_w,
            road=road,
            params=self.params,
        ).reshape(self.gh, self.gw)
        if self.on_road_rows is None:
            self.on_road_rows = ((gy >= 0) & (gy <= road.width)).astype(np.float32)
        heat = np.clip(field / HEAT_SCALE, 0.0, 1.0).astype(np.float32) * self.on_road_rows
        heat_full = cv2.resize(heat, (self.width, self.height), interpolation=cv2.INTER_LINEAR)
        colour = cv2.applyColorMap((heat_full * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)
        alpha = (0.85 * np.sqrt(heat_full))[..., None]
        return colour, alpha


def _heat_underlay(colour: np.ndarray, alpha: np.ndarray) -> Layer:
    """The heat layer blended over the road, under the vehicles."""

    def underlay(img: np.ndarray, cam: Camera, vx: float, vy: float) -> None:
        img[:] = (img * (1 - alpha) + colour * alpha).astype(np.uint8)

    return underlay


def _routes_overlay(f: Any, situation: str, espeed: float) -> Layer:
    """Both policies' routes of frame ``f`` and the caption, over the vehicles."""

    def overlay(img: np.ndarray, cam: Camera, vx: float, vy: float) -> None:
        # white drawn wider under red: where both policies agree the red line has a
        # white rim, where they differ both lines show
        for policy, col, thick in (
            ("autonovi", AUTONOVI_ROUTE, 6),
            ("tdbm", TDBM_ROUTE, 2),
        ):
            if policy not in f.routes:
                continue
            rx, ry = f.routes[policy]
            u, v = cam.to_pixels(rx, ry, np.asarray(vx), np.asarray(vy))
            pts = np.round(np.stack([u, v], -1) * 16).astype(np.int32)
            cv2.polylines(img, [pts], False, col, thick, cv2.LINE_AA, shift=4)
        text = (
            f"situation {situation}  t = {f.t:4.1f} s  "
            f"ego {espeed:4.1f} m/s   red: TDBM route   white: AutonoVi route   "
            f"heat: TDBM cost c(n)   orange: aggressive/weaving"
        )
        cv2.putText(
            img,
            text,
            (10, 22),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.5,
            (255, 255, 255),
            1,
            cv2.LINE_AA,
        )

    return overlay


def _vehicles(f: Any, ex: float, ey: float, epsi: float) -> tuple[Boxes, np.ndarray]:
    """The neighbours of frame ``f`` and the ego (last) as boxes, and their colours."""
    n = len(f.x)
    boxes = Boxes(
        cx=np.r_[f.x, ex],
        cy=np.r_[f.y, ey],
        length=np.r_[f.length, DEFAULT_VEHICLE_LENGTH],  # the episode's ego size
        width=np.r_[f.width, DEFAULT_VEHICLE_WIDTH],
        heading=np.r_[f.heading, epsi],
    )
    colors = np.array(
        [HIGH_RISK if t in ("aggressive", "weaving") else OTHER for t in f.vtype] + [EGO],
        dtype=np.uint8,
    ).reshape(n + 1, 3)
    return boxes, colors
