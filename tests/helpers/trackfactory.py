"""Builders of analytic tracks for the trajectory-core tests.

``make_tracks`` turns a few vehicles given as functions of time into canonical :class:`Tracks`,
so each test states its trajectory as the formula a reader can check.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from analysis.tracks import Tracks, from_frame

LANE_WIDTH = 3.7  # [m]


def lane_centre(lane: int) -> float:
    """Centre of lane ``lane`` (1 = leftmost) [m from the left edge]."""
    return (lane - 0.5) * LANE_WIDTH


def vehicle(
    vehicle_id: int,
    frames: np.ndarray,
    *,
    x: np.ndarray,
    y: np.ndarray,
    lane: np.ndarray | int | None = None,
    speed: np.ndarray | None = None,
    length: float = 4.5,
    width: float = 1.8,
    fps: float = 10.0,
) -> pd.DataFrame:
    """One vehicle's canonical rows; lane from ``y`` when not given."""
    frames = np.asarray(frames, dtype=np.int64)
    if lane is None:
        lane = np.floor(np.asarray(y) / LANE_WIDTH).astype(np.int64) + 1
    lane = np.broadcast_to(np.asarray(lane, dtype=np.int64), frames.shape)
    if speed is None:
        speed = np.gradient(np.asarray(x, dtype=float), 1.0 / fps)
    return pd.DataFrame(
        {
            "vehicle_id": vehicle_id,
            "frame": frames,
            "x": np.asarray(x, dtype=float),
            "y": np.asarray(y, dtype=float),
            "speed": speed,
            "accel": 0.0,
            "lane": lane,
            "length": length,
            "width": width,
            "preceding": 0,
            "following": 0,
        }
    )


def make_tracks(*vehicles: pd.DataFrame, fps: float = 10.0) -> Tracks:
    return from_frame(pd.concat(vehicles, ignore_index=True), fps=fps, source="analytic")
