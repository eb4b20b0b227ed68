"""RISEE scenarios as rows: the ego's and the most interacting actor's features, and ratings.

RISEE (Wu, Chen, Wang, Chen, Meng, Shen, ITSC 2025, doi 10.1109/ITSC60802.2025.11423845; CC BY
4.0): 179 highway-merge scenarios replayed in a simulator and rated by 17-21 participants each
for the perceived risk of the whole scenario, 1 (low) to 5 (high), from the ego's seat.

For each scenario (docs/validation.md):

* the **ego**'s features over its whole track (after the reader trims simulator artefacts);
* the **most interacting actor**: the actor whose outline comes closest to the ego's outline
  over the frames both are recorded (axis-aligned rectangles in the road frame: the gap along
  the road beyond the half-lengths, across it beyond the half-widths); its features over its
  own whole track. A scenario with no recorded actor has none (its features are NaN);
* both vehicles in the extended set (whose first ten are the paper's set), prefixed ``ego_`` and
  ``mia_``, plus each window's duration [s] and the closest outline gap [m].
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.keys import FEATURE_SETS
from analysis.road import front_to_centre
from analysis.tracks import TrackDataError, Tracks

__all__ = [
    "ROLES",
    "most_interacting_actor",
    "read_ratings",
    "read_scenarios",
    "scenario_table",
]

#: The two vehicles of a scenario whose features are used, as column prefixes.
ROLES = ("ego", "mia")
RATING_COLUMNS = ("scenario", "sub_avg", "dnda", "ttc_s", "n_raters")


def read_ratings(data_dir: str | Path) -> pd.DataFrame:
    """``ratings.csv``: ``scenario, sub_avg, dnda, ttc_s, n_raters`` (``ttc_s`` may be inf)."""
    path = Path(data_dir) / "ratings.csv"
    if not path.is_file():
        raise TrackDataError("no ratings.csv in the RISEE folder", source=str(path))
    table = pd.read_csv(path)
    missing = [c for c in RATING_COLUMNS if c not in table.columns]
    if missing:
        raise TrackDataError(
            f"missing column(s) {missing}; expected {list(RATING_COLUMNS)}",
            source=str(path),
            line=1,
        )
    for col in RATING_COLUMNS:
        values = pd.to_numeric(table[col], errors="coerce").to_numpy(float)
        bad = np.isnan(values) | (np.isinf(values) & (col != "ttc_s"))
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise TrackDataError(
                f"{table[col].iloc[row]!r} is not a number",
                source=str(path),
                line=row + 2,
                column=col,
            )
    table = table.loc[:, list(RATING_COLUMNS)].astype(float)
    table["scenario"] = table["scenario"].astype(int)
    table["n_raters"] = table["n_raters"].astype(int)
    return table.set_index("scenario")


def read_scenarios(
    data_dir: str | Path, scenarios: Iterable[int] | None = None
) -> dict[int, Tracks]:
    """Each scenario's tracks (``trajectories/scenario_NNN.csv``), keyed by scenario number."""
    from analysis.readers.risee import read_risee

    folder = Path(data_dir) / "trajectories"
    if not folder.is_dir():
        raise TrackDataError("no trajectories/ folder in the RISEE folder", source=str(data_dir))
    files = {int(p.stem.split("_")[-1]): p for p in sorted(folder.glob("scenario_*.csv"))}
    if not files:
        raise TrackDataError("no scenario_NNN.csv files", source=str(folder))
    wanted = sorted(files) if scenarios is None else sorted(set(scenarios))
    unknown = [s for s in wanted if s not in files]
    if unknown:
        raise TrackDataError(f"no file for scenario(s) {unknown[:5]}", source=str(folder))
    map_path = Path(data_dir) / "map.xodr"
    return {s: read_risee(files[s], map_path=map_path)[0] for s in wanted}


def most_interacting_actor(tracks: Tracks, ego_id: int) -> tuple[int | None, float]:
    """The actor whose outline comes closest to the ego's, and that closest gap [m].

    The gap between two vehicles in one frame is ``hypot(max(0, |Δx_c| - (L_a + L_b)/2),
    max(0, |Δy| - (W_a + W_b)/2))`` with ``x_c`` the centres along the road (front bumper minus
    half a length). None (and NaN) when no actor shares a frame with the ego.
    """
    d = tracks.data
    ego = d.loc[d["vehicle_id"] == ego_id, ["frame", "x", "y", "length", "width"]]
    others = d[d["vehicle_id"] != ego_id]
    if others.empty:
        return None, float("nan")
    both = others.merge(ego, on="frame", suffixes=("", "_ego"), how="inner")
    if both.empty:
        return None, float("nan")
    x_c, _ = front_to_centre(both["x"].to_numpy(), 0.0, both["length"].to_numpy())
    x_c_ego, _ = front_to_centre(both["x_ego"].to_numpy(), 0.0, both["length_ego"].to_numpy())
    dx = np.abs(x_c - x_c_ego)
    gx = np.maximum(dx - (both["length"] + both["length_ego"]) / 2, 0.0)
    gy = np.maximum(
        np.abs(both["y"] - both["y_ego"]) - (both["width"] + both["width_ego"]) / 2, 0.0
    )
    gap = pd.Series(np.hypot(gx, gy).to_numpy(), index=both["vehicle_id"].to_numpy())
    closest = gap.groupby(level=0).min()
    vid = int(closest.idxmin())
    return vid, float(closest[vid])


def scenario_table(scenarios: dict[int, Tracks]) -> pd.DataFrame:
    """One row per scenario: ``ego_<key>`` and ``mia_<key>`` for every extended key, each
    window's ``duration_s``, and ``mia_id``, ``mia_gap_min_m``, ``n_actors``."""
    from analysis.features import MissingLengthWarning, compute_features

    keys = FEATURE_SETS["extended"]
    rows = []
    for number, tracks in scenarios.items():
        ego_id = tracks.meta["ego_id"]
        assert isinstance(ego_id, int), "RISEE tracks carry their ego id"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MissingLengthWarning)  # RISEE gives every size
            feats = compute_features(tracks, feature_set="extended").set_index("vehicle_id")
        mia, gap = most_interacting_actor(tracks, ego_id)
        row: dict[str, object] = {
            "scenario": number,
            "n_actors": int(tracks.data["vehicle_id"].nunique() - 1),
            "mia_id": mia,
            "mia_gap_min_m": gap,
        }
        for role, vid in (("ego", ego_id), ("mia", mia)):
            if vid is None:
                values = dict.fromkeys(keys, np.nan)
                duration = np.nan
            else:
                values = feats.loc[vid, list(keys)].to_dict()
                duration = float(feats.loc[vid, "t_end"] - feats.loc[vid, "t_start"])
            row[f"{role}_duration_s"] = duration
            for k in keys:
                row[f"{role}_{k}"] = float(values[k])
        rows.append(row)
    return pd.DataFrame(rows).set_index("scenario").sort_index()
