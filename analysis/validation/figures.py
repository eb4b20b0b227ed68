"""The validation figure: out-of-fold predictions against ratings, and their calibration.

Matplotlib's object API with the Agg canvas (no pyplot, no display), as the mapping figures.
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["validation_figure"]

_LABELS = {
    "paper": "paper features (Lasso + OLS)",
    "extended": "extended features (Lasso + OLS)",
    "ttc": "min TTC (authors', log)",
    "dnda": "DNDA (authors')",
    "zero_shot": "zero-shot -S_TDBM (paper-2018)",
    "zero_shot_ego": "zero-shot -S_TDBM, ego",
    "headway4": "4 headway/TTC/gap/distance (exploratory)",
}


def _calibration(observed: np.ndarray, pred: np.ndarray, bins: int) -> tuple[np.ndarray, ...]:
    """Mean prediction, mean rating and its standard error per quantile bin of predictions."""
    edges = np.quantile(pred, np.linspace(0, 1, bins + 1))
    which = np.clip(np.searchsorted(edges, pred, side="right") - 1, 0, bins - 1)
    frame = pd.DataFrame({"bin": which, "p": pred, "y": observed})
    g = frame.groupby("bin")
    return (
        g["p"].mean().to_numpy(),
        g["y"].mean().to_numpy(),
        (g["y"].std(ddof=1) / np.sqrt(g["y"].count())).to_numpy(),
    )


def validation_figure(
    predictions: pd.DataFrame,
    report: dict,
    *,
    models: Sequence[str] = ("paper", "extended", "ttc", "dnda", "zero_shot", "headway4"),
    bins: int = 5,
) -> bytes:
    """PNG: one scatter per model (observed vs out-of-fold prediction, r with its 95 %
    interval) and a calibration panel (mean rating per fifth of each model's predictions)."""
    fig = Figure(figsize=(13.0, 8.2))
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, 4, width_ratios=(1, 1, 1, 1.35))
    y = predictions["observed"].to_numpy(float)
    lim = (0.8, 5.2)
    for i, name in enumerate(models):
        ax = fig.add_subplot(grid[i // 3, i % 3])
        p = predictions[name].to_numpy(float)
        ax.scatter(p, y, s=10, alpha=0.6, color="#1f77b4", edgecolors="none")
        ax.plot(lim, lim, color="0.6", lw=0.8, ls="--")
        m = report["models"][name]
        lo, hi = m["pearson_r_ci95"]
        ax.set_title(
            f"{_LABELS.get(name, name)}\nr = {m['pearson_r']:.2f} [{lo:.2f}, {hi:.2f}], "
            f"MAE {m['mae']:.2f}",
            fontsize=9,
        )
        ax.set_xlim(lim)
        ax.set_ylim(lim)
        ax.set_xlabel("out-of-fold prediction", fontsize=8)
        ax.set_ylabel("perceived risk (mean rating)", fontsize=8)
        ax.tick_params(labelsize=7)
    ax = fig.add_subplot(grid[:, 3])
    for name in models:
        p_mean, y_mean, se = _calibration(y, predictions[name].to_numpy(float), bins)
        ax.errorbar(p_mean, y_mean, yerr=1.96 * se, marker="o", ms=4, capsize=2, lw=1,
                    label=_LABELS.get(name, name))  # fmt: skip
    ax.plot(lim, lim, color="0.6", lw=0.8, ls="--")
    ax.set_xlim(1.5, 4.2)
    ax.set_ylim(1.2, 4.5)
    ax.set_xlabel("mean out-of-fold prediction (fifths of each model)", fontsize=8)
    ax.set_ylabel("mean perceived risk ± 95 %", fontsize=8)
    ax.set_title("calibration", fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    ax.tick_params(labelsize=7)
    d = report["data"]
    fig.suptitle(
        f"RISEE: perceived scenario risk from the ego's seat, {d['n_scenarios']} scenarios, "
        f"{report['settings']['n_splits']}-fold CV grouped by shared vehicle ({d['n_groups']} "
        "groups). Data: Wu et al., ITSC 2025 (CC BY 4.0)",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()
