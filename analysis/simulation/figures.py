"""How far apart the driver types are: features per vehicle, Mann-Whitney AUCs, box plots.

Every vehicle is described over the same duration (DESIGN §4: integrals grow with time), the
first ``window_s`` seconds of its track inside the section; shorter tracks (vehicles cut by the
start or end of the recording) are left out. Nothing here imports SUMO.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from analysis.errors import InputError
from analysis.features import compute_features
from analysis.keys import FEATURE_KEYS
from analysis.tracks import TrackDataError, Tracks

__all__ = [
    "TYPE_ORDER",
    "feature_table",
    "mann_whitney_auc",
    "plot_feature_boxes",
    "separation_table",
    "window_features",
]

#: Order of the driver types in tables and figures.
TYPE_ORDER: tuple[str, ...] = ("aggressive", "careful", "timid", "weaving")

#: Units of the features, for axis labels (DESIGN §4).
FEATURE_UNITS: dict[str, str] = {
    "v_front": "m/s",
    "v_back": "m/s",
    "v_left": "m/s",
    "v_right": "m/s",
    "v_nei": "-",
    "v_avg": "m/s",
    "s_front": "m",
    "j_l": "m/s³",
    "j_p": "m/s³",
    "s_center": "m²·s",
}


def mann_whitney_auc(positive: np.ndarray, negative: np.ndarray) -> float:
    """P(a random ``positive`` value > a random ``negative`` one), ties counting one half.

    The Mann-Whitney U statistic of ``positive`` divided by ``n_pos * n_neg``, from mid-ranks of
    the pooled sample. NaNs are dropped first.

    Raises
    ------
    InputError
        If either sample is empty after dropping NaNs.
    """
    a = np.asarray(positive, dtype=float)
    b = np.asarray(negative, dtype=float)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if len(a) == 0 or len(b) == 0:
        raise InputError(f"AUC needs two non-empty samples; got {len(a)} and {len(b)} values")
    ranks = pd.Series(np.concatenate([a, b])).rank(method="average").to_numpy()
    u = ranks[: len(a)].sum() - len(a) * (len(a) + 1) / 2.0
    return float(u / (len(a) * len(b)))


def window_features(tracks: Tracks, vehicles: pd.DataFrame, *, window_s: float) -> pd.DataFrame:
    """The ten features of each vehicle over its first ``window_s`` seconds, with its type.

    Parameters
    ----------
    tracks : Tracks
    vehicles : DataFrame
        With ``vehicle_id`` and ``driver_type`` (the ``.types.csv`` table).
    window_s : float
        Window length [s]; vehicles with fewer frames are left out.

    Returns
    -------
    DataFrame
        :func:`analysis.features.compute_features` columns plus ``driver_type``.
    """
    n = int(round(window_s * tracks.fps))
    if n < 2:
        raise InputError(f"`window_s` must cover at least 2 frames; got {window_s}")
    d = tracks.data
    first = d.groupby("vehicle_id")["frame"].agg(["min", "count"])
    first = first[first["count"] >= n]
    if first.empty:
        raise InputError(f"no vehicle has a track of {window_s} s ({n} frames)")
    windows = pd.DataFrame(
        {
            "vehicle_id": first.index.to_numpy(),
            "start_frame": first["min"].to_numpy(),
            "end_frame": first["min"].to_numpy() + n - 1,
        }
    )
    feats = compute_features(tracks, windows=windows)
    types = vehicles[["vehicle_id", "driver_type"]]
    out = feats.merge(types, on="vehicle_id", how="left", validate="one_to_one")
    missing = out["driver_type"].isna()
    if missing.any():
        raise TrackDataError(
            f"vehicle {int(out['vehicle_id'][missing].iloc[0])} has no driver type",
            source=tracks.source,
            column="driver_type",
        )
    return out


def feature_table(
    tracks_path: str | Path, types_path: str | Path, *, window_s: float
) -> pd.DataFrame:
    """:func:`window_features` of a tracks file (any reader format) and its ``.types.csv``."""
    from analysis.readers import read_tracks
    from analysis.simulation.sample import read_driver_types

    sites = read_tracks(tracks_path)
    if len(sites) != 1:
        raise TrackDataError(f"expected one site; got {len(sites)}", source=str(tracks_path))
    return window_features(sites[0], read_driver_types(types_path), window_s=window_s)


def separation_table(table: pd.DataFrame) -> pd.DataFrame:
    """AUC of every feature for every ordered pair of types (rows: ``positive>negative``).

    AUC 0.5 = no separation; 1 (or 0) = every vehicle of one type above (below) every vehicle
    of the other.
    """
    present = [t for t in TYPE_ORDER if (table["driver_type"] == t).any()]
    rows = {}
    for i, a in enumerate(present):
        for b in present[i + 1 :]:
            rows[f"{a}>{b}"] = {
                k: mann_whitney_auc(
                    table.loc[table["driver_type"] == a, k].to_numpy(),
                    table.loc[table["driver_type"] == b, k].to_numpy(),
                )
                if table.loc[table["driver_type"].isin([a, b]), k].notna().any()
                else np.nan
                for k in FEATURE_KEYS
            }
    return pd.DataFrame.from_dict(rows, orient="index")[list(FEATURE_KEYS)]


def plot_feature_boxes(table: pd.DataFrame, path: str | Path, *, title: str | None = None) -> Path:
    """Box plots of the ten features per driver type, one panel per feature, as a PNG.

    ``s_center`` and ``v_nei`` span orders of magnitude, so their panels use a symlog axis.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    present = [t for t in TYPE_ORDER if (table["driver_type"] == t).any()]
    colors = {
        "aggressive": "#d62728",
        "careful": "#1f77b4",
        "timid": "#2ca02c",
        "weaving": "#ff7f0e",
    }
    fig, axes = plt.subplots(2, 5, figsize=(16, 6.4), constrained_layout=True)
    for ax, key in zip(axes.ravel(), FEATURE_KEYS, strict=True):
        data = [table.loc[table["driver_type"] == t, key].dropna().to_numpy() for t in present]
        box = ax.boxplot(
            [d if len(d) else np.array([np.nan]) for d in data],
            tick_labels=present,
            patch_artist=True,
            showfliers=True,
            flierprops={"markersize": 2},
        )
        for patch, t in zip(box["boxes"], present, strict=True):
            patch.set_facecolor(colors.get(t, "#999999"))
            patch.set_alpha(0.7)
        if key in ("s_center", "v_nei"):
            ax.set_yscale("symlog", linthresh=0.01 if key == "v_nei" else 0.1)
        ax.set_title(f"{key} [{FEATURE_UNITS[key]}]")
        ax.tick_params(axis="x", labelrotation=30, labelsize=8)
        ax.grid(axis="y", alpha=0.3)
    counts = ", ".join(f"{t} n={int((table['driver_type'] == t).sum())}" for t in present)
    fig.suptitle(title or f"Ten TDBM features per SUMO driver type ({counts})")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # fixed metadata so the same table gives the same bytes
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)
    return path
