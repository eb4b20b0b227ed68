"""Hand-made traffic and decoding helpers for the renderer tests (fixtures in conftest.py).

The traffic is analytic so every expectation can be worked out by hand: vehicles at constant
speed on lane centres (some weaving sinusoidally, one changing lane with a cosine ramp), recorded
only while their front bumper is inside a 0..SECTION_END m section, as a camera would see them.
"""

from __future__ import annotations

from pathlib import Path

import av
import numpy as np
import pandas as pd

from analysis.tracks import Tracks, from_frame

LANE_WIDTH = 3.7  # [m]
FPS = 10.0  # [Hz]
SECTION_END = 700.0  # [m]
N_FRAMES = 400  # 40 s


def lane_centre(lane: float) -> float:
    return (lane - 0.5) * LANE_WIDTH


def vehicle_rows(
    vehicle_id: int,
    *,
    x0: float,
    speed: float,
    lane: int,
    weave_m: float = 0.0,
    change_at_s: float | None = None,
    length: float = 4.5,
    width: float = 1.8,
) -> pd.DataFrame:
    """Rows of one vehicle while its front bumper is in [0, SECTION_END] [m]."""
    frame = np.arange(N_FRAMES)
    t = frame / FPS
    x = x0 + speed * t
    y = np.full(len(t), lane_centre(lane)) + weave_m * np.sin(2 * np.pi * t / 4.0)
    lanes = np.full(len(t), lane)
    if change_at_s is not None:
        # Cosine ramp over 3 s to the next lane (to the right).
        u = np.clip((t - change_at_s) / 3.0, 0, 1)
        y = y + LANE_WIDTH * (1 - np.cos(np.pi * u)) / 2
        lanes = np.floor(y / LANE_WIDTH).astype(int) + 1
    inside = (x >= 0) & (x <= SECTION_END)
    return pd.DataFrame(
        {
            "vehicle_id": vehicle_id,
            "frame": frame[inside],
            "x": x[inside],
            "y": y[inside],
            "speed": speed,
            "accel": 0.0,
            "lane": lanes[inside],
            "length": length,
            "width": width,
            "preceding": 0,
            "following": 0,
        }
    )


def traffic() -> Tracks:
    """14 vehicles on 3 lanes, 40 s; speeds, gaps and weaving differ so features spread."""
    specs = [
        # id, x0 [m], speed [m/s], lane, weave [m], lane change at [s], length [m]
        (1, 60.0, 20.0, 2, 0.0, None, 4.5),
        (2, 95.0, 19.0, 2, 0.0, None, 4.8),
        (3, 30.0, 24.0, 1, 0.3, None, 4.2),
        (4, 150.0, 18.0, 3, 0.0, None, 12.0),
        (5, 10.0, 22.0, 1, 0.0, 12.0, 4.5),
        (6, -40.0, 26.0, 2, 0.6, None, 4.5),
        (7, -100.0, 27.0, 3, 0.0, None, 5.0),
        (8, 200.0, 17.0, 1, 0.1, None, 4.4),
        (9, -160.0, 25.0, 1, 0.9, None, 4.6),
        (10, -220.0, 23.0, 2, 0.0, None, 4.5),
        (11, 250.0, 21.0, 2, 0.2, None, 4.7),
        (12, -300.0, 28.0, 3, 0.4, None, 4.3),
        (13, 120.0, 16.0, 1, 0.0, None, 4.5),
        (14, -260.0, 20.0, 3, 0.0, 20.0, 4.5),
    ]
    rows = [
        vehicle_rows(i, x0=x0, speed=v, lane=ln, weave_m=wv, change_at_s=lc, length=length)
        for i, x0, v, ln, wv, lc, length in specs
    ]
    # Lane 3 -> 4 would leave the road: vehicle 14 changes to the left instead.
    df = pd.concat(rows, ignore_index=True)
    m = df["vehicle_id"] == 14
    df.loc[m, "y"] = 2 * lane_centre(3) - df.loc[m, "y"]
    df.loc[m, "lane"] = np.floor(df.loc[m, "y"] / LANE_WIDTH).astype(int) + 1
    return from_frame(df, fps=FPS, source="handmade")


def decode(path: Path) -> dict[str, object]:
    """Codec, pixel format, rate and every frame (BGR) of a video, as PyAV reads them."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        frames, pts = [], []
        for frame in container.decode(stream):
            frames.append(frame.to_ndarray(format="bgr24"))
            pts.append(float(frame.pts * frame.time_base))
        return {
            "codec": stream.codec_context.name,
            "pix_fmt": stream.codec_context.pix_fmt,
            "rate": float(stream.average_rate),
            "width": stream.codec_context.width,
            "height": stream.codec_context.height,
            "frames": frames,
            "pts": np.array(pts),
        }


def red_mask(image: np.ndarray) -> np.ndarray:
    """Pixels of the target's red (BGR (30, 30, 220)), tolerant of yuv420p chroma blur."""
    b, g, r = (image[..., k].astype(int) for k in range(3))
    return (r > 150) & (r - g > 90) & (r - b > 90)


def centroid(mask: np.ndarray) -> tuple[float, float]:
    """(column, row) centroid of a boolean mask [px]."""
    rows, cols = np.nonzero(mask)
    return float(cols.mean()), float(rows.mean())


def box_centre(mask: np.ndarray) -> tuple[float, float]:
    """(column, row) centre of a boolean mask's bounding box [px].

    The target's red body surrounds its dark windscreen on every side, so the red pixels'
    box is the car's box; their centroid is not the car's centre (the windscreen is ahead of it).
    """
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        return float("nan"), float("nan")
    return float(cols.min() + cols.max()) / 2, float(rows.min() + rows.max()) / 2


def top_level_boxes(path: Path) -> list[str]:
    """Types of the top-level ISO-BMFF boxes of an MP4 file, in file order."""
    data = path.read_bytes()
    boxes, i = [], 0
    while i + 8 <= len(data):
        size = int.from_bytes(data[i : i + 4], "big")
        kind = data[i + 4 : i + 8].decode("latin-1")
        if size == 1:
            size = int.from_bytes(data[i + 8 : i + 16], "big")
        elif size == 0:
            size = len(data) - i
        boxes.append(kind)
        i += size
    return boxes
