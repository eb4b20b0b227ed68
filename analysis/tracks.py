"""The canonical trajectory table every reader produces and every consumer reads.

One row per vehicle per frame, SI units, road frame (DESIGN §3):

========================  ===================================================================
column                    meaning
========================  ===================================================================
``vehicle_id``, ``frame``  int64; ``t = frame / fps`` [s]
``x``                      [m] along the road in the direction of travel (front bumper;
                           :func:`analysis.road.front_to_centre` gives the centre)
``y``                      [m] lateral, from the left edge of the section (vehicle centre)
``speed``, ``accel``       [m/s], [m/s²] as recorded (features recompute their own derivatives)
``lane``                   int, 1 = leftmost
``length``, ``width``      [m]; 0 where the source does not give them
``preceding``, ``following``  vehicle ids as recorded, 0 = none
========================  ===================================================================

A :class:`Tracks` holds one *site* (one road section of one recording). Readers return a list
of them, so vehicles of two sites can never be mixed by construction.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from analysis.errors import TrackDataError

__all__ = [
    "CANONICAL_COLUMNS",
    "INT_COLUMNS",
    "TrackDataError",
    "Tracks",
    "from_frame",
]

CANONICAL_COLUMNS: tuple[str, ...] = (
    "vehicle_id",
    "frame",
    "x",
    "y",
    "speed",
    "accel",
    "lane",
    "length",
    "width",
    "preceding",
    "following",
)
INT_COLUMNS: frozenset[str] = frozenset({"vehicle_id", "frame", "lane", "preceding", "following"})


@dataclass(frozen=True)
class Tracks:
    """The vehicles of one site, sorted by (vehicle_id, frame).

    Parameters
    ----------
    data : DataFrame
        The canonical columns (:data:`CANONICAL_COLUMNS`), one row per vehicle per frame.
    fps : float
        Frames per second of ``frame`` [Hz].
    source : str
        Path or name of the file the rows came from (for messages and manifests).
    location : str or None
        Site name where the source has several (NGSIM CSV ``Location``, highD direction).
    has_lateral : bool
        False when the source's lateral position is missing (all zero, or one value shared by
        cars in several lanes): lateral features are then NaN rather than nonsense.
    has_size : bool
        False when ``length``/``width`` are missing (all zero).
    """

    data: pd.DataFrame
    fps: float
    source: str
    location: str | None = None
    has_lateral: bool = True
    has_size: bool = True
    meta: dict[str, object] = field(default_factory=dict)

    @property
    def n_vehicles(self) -> int:
        return int(self.data["vehicle_id"].nunique())

    def __len__(self) -> int:
        return len(self.data)


def from_frame(
    data: pd.DataFrame | Mapping[str, np.ndarray],
    *,
    fps: float,
    source: str,
    location: str | None = None,
    meta: dict[str, object] | None = None,
) -> Tracks:
    """Validate a canonical table and wrap it as :class:`Tracks`.

    Checks what every reader must guarantee: all canonical columns present and finite, no
    duplicated (vehicle_id, frame), frames strictly increasing within a vehicle. Rows are sorted
    by (vehicle_id, frame) in the result. ``has_lateral`` and ``has_size`` are detected here.

    ``data`` may also be a mapping of column name to array (what a reader builds): its arrays
    are then taken over without a copy, while a DataFrame's columns are copied.
    """
    missing = [c for c in CANONICAL_COLUMNS if c not in data]
    if missing:
        raise TrackDataError(
            f"missing canonical column(s) {missing}; expected {list(CANONICAL_COLUMNS)}",
            source=source,
        )
    if fps <= 0 or not np.isfinite(fps):
        raise TrackDataError(f"`fps` must be > 0; got {fps}", source=source)
    # One block per column (copy=False): consolidating 11 columns into two blocks would copy
    # every row once more for nothing.
    convert = np.array if isinstance(data, pd.DataFrame) else np.asarray
    out = pd.DataFrame(
        {
            c: convert(data[c], dtype=np.int64 if c in INT_COLUMNS else np.float64)
            for c in CANONICAL_COLUMNS
        },
        copy=False,
    )
    if len(out) == 0:
        raise TrackDataError("no rows; expected at least one vehicle", source=source)
    for c in CANONICAL_COLUMNS:
        values = out[c].to_numpy()
        if c not in INT_COLUMNS and not np.isfinite(values).all():
            bad = int(np.flatnonzero(~np.isfinite(values))[0])
            raise TrackDataError(
                f"value {values[bad]} is not finite; expected a number",
                source=source,
                line=bad + 1,
                column=c,
            )
    vid = out["vehicle_id"].to_numpy()
    frame = out["frame"].to_numpy()
    # Readers mostly deliver rows already in (vehicle_id, frame) order: check in O(n), sort
    # only when needed.
    in_order = (vid[1:] > vid[:-1]) | ((vid[1:] == vid[:-1]) & (frame[1:] >= frame[:-1]))
    if not in_order.all():
        order = np.lexsort((frame, vid))
        out = out.iloc[order].reset_index(drop=True)
        vid, frame = vid[order], frame[order]
    same = vid[1:] == vid[:-1]
    dup = same & (frame[1:] == frame[:-1])
    if dup.any():
        i = int(np.flatnonzero(dup)[0]) + 1
        raise TrackDataError(
            f"duplicated (vehicle_id, frame) = ({vid[i]}, {frame[i]}); expected one row each",
            source=source,
            column="frame",
        )
    # Not recorded: all zero (NGSIM re-extractions), or one value shared by cars in several lanes.
    y = out["y"].to_numpy()
    constant = bool(np.ptp(y) <= 1e-9)
    has_lateral = not (constant and (y[0] == 0 or out["lane"].nunique() > 1))
    has_size = bool((out["length"].to_numpy() > 0).any())
    return Tracks(
        data=out,
        fps=float(fps),
        source=source,
        location=location,
        has_lateral=has_lateral,
        has_size=has_size,
        meta=dict(meta or {}),
    )
