"""The fit's figures as PNG bytes (matplotlib Agg, no pyplot).

* ``lasso``: Lasso convergence values, targets x features, log10 α (paper Fig. 4);
* ``pca_labels``: PC1-PC2 and PC1-PC3 scores coloured by label, alpha by the top rating
  (paper Fig. 6: solid = strongly agree, faint = somewhat agree);
* ``pca_attention``: the same scatters coloured by mean attention ``(b6+b7+b8+b9)/4`` (Fig. 7).

Figures are drawn on :class:`matplotlib.figure.Figure` objects with their own Agg canvas, never
through pyplot's global state, so concurrent refits in a threaded server cannot mix them up.
Scatters of very many responses show a seeded random subset (``max_points``); the title says so.
"""

from __future__ import annotations

import io

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure

from analysis.keys import BEHAVIOR_KEYS
from analysis.mapping.errors import MappingError
from analysis.mapping.labels import UNDEFINED, pca_labels
from analysis.mapping.record import TARGET_KEYS
from analysis.mapping.record import Fit as FitRecord

__all__ = ["FIGURE_NAMES", "LABEL_COLORS", "render_figures"]

FIGURE_NAMES: tuple[str, ...] = ("lasso", "pca_labels", "pca_attention")

#: Warm colours for the negative adjectives, cool for the positive ones, green for undefined
#: (paper Fig. 6).
LABEL_COLORS: dict[str, str] = {
    "aggressive": "#d62728",
    "reckless": "#ff7f0e",
    "threatening": "#8c564b",
    "careful": "#1f77b4",
    "cautious": "#17becf",
    "timid": "#9467bd",
    UNDEFINED: "#2ca02c",
}
_STRENGTH_ALPHA = {0: 0.35, 1: 0.3, 2: 0.6, 3: 1.0}


def _png(fig: Figure) -> bytes:
    buf = io.BytesIO()
    FigureCanvasAgg(fig)
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


def lasso_figure(fit: FitRecord) -> bytes:
    """Heat map of log10 α, targets (rows) x features (columns); blank where never non-zero."""
    if fit.lasso_log10_alpha is None:
        raise MappingError(f"model {fit.model!r} has no Lasso convergence values to draw")
    keys = fit.feature_keys
    values = np.array(
        [
            [
                np.nan if fit.lasso_log10_alpha[t].get(f) is None else fit.lasso_log10_alpha[t][f]
                for f in keys
            ]
            for t in TARGET_KEYS
        ],
        dtype=float,
    )
    fig = Figure(figsize=(8.0 if len(keys) <= 10 else 13.0, 5.5))
    ax = fig.add_subplot()
    image = ax.imshow(np.ma.masked_invalid(values), cmap="viridis", aspect="auto")
    ax.set_xticks(range(len(keys)), keys, rotation=45, ha="right")
    ax.set_yticks(range(len(TARGET_KEYS)), [f"b{i} {t}" for i, t in enumerate(TARGET_KEYS)])
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            if np.isfinite(values[i, j]):
                ax.text(
                    j,
                    i,
                    f"{values[i, j]:.1f}",
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="white" if values[i, j] < np.nanmean(values) else "black",
                )
    fig.colorbar(image, ax=ax, label="log10 α at which β stops being zero")
    ax.set_title("Lasso convergence (larger = more robust feature)")
    fig.tight_layout()
    return _png(fig)


def _subset(n: int, max_points: int, seed: int) -> np.ndarray:
    if n <= max_points:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=max_points, replace=False))


def _scores(fit: FitRecord, behavior: np.ndarray) -> np.ndarray:
    if fit.pca_mean is None or fit.pca_components is None:
        raise MappingError(f"model {fit.model!r} carries no PCA components to project ratings")
    return (behavior - fit.pca_mean[None, :]) @ fit.pca_components[:3].T


def pca_label_figure(
    fit: FitRecord, behavior: np.ndarray, *, max_points: int = 10_000, seed: int = 0
) -> bytes:
    """PC1-PC2 and PC1-PC3 scatters coloured by label, alpha by strength."""
    keep = _subset(behavior.shape[0], max_points, seed)
    scores = _scores(fit, behavior[keep])
    labels, strength = pca_labels(behavior[keep])
    names = np.array(list(LABEL_COLORS))
    palette = np.array([to_rgba(LABEL_COLORS[n]) for n in names])  # (7, RGBA)
    order = np.argsort(names)
    colors = palette[order[np.searchsorted(names[order], labels)]]
    alphas = np.array([_STRENGTH_ALPHA[k] for k in range(4)])
    colors[:, 3] = alphas[np.clip(strength, 0, 3)]
    rng = np.random.default_rng(seed)
    jitter = rng.normal(0.0, 0.04, scores.shape)  # ratings are discrete: separate stacked dots
    fig = Figure(figsize=(11.0, 5.0))
    for k, pc in enumerate((1, 2), start=1):
        ax = fig.add_subplot(1, 2, k)
        ax.scatter(
            scores[:, 0] + jitter[:, 0],
            scores[:, pc] + jitter[:, pc],
            c=colors,
            s=9,
            linewidths=0,
            rasterized=True,
        )
        ax.set_xlabel("PC1 (high = safe)")
        ax.set_ylabel(f"PC{pc + 1}")
        ax.axhline(0, color="0.8", lw=0.5)
        ax.axvline(0, color="0.8", lw=0.5)
    for name in (*BEHAVIOR_KEYS, UNDEFINED):
        fig.axes[1].scatter([], [], color=LABEL_COLORS[name], label=name, s=20)
    fig.axes[1].legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=8, title="top-rated")
    shown = (
        f"{keep.size} of {behavior.shape[0]} responses"
        if keep.size < behavior.shape[0]
        else f"{behavior.shape[0]} responses"
    )
    fig.suptitle(
        f"PCA of behaviour ratings by label (alpha: somewhat/agree/strongly agree); {shown}"
    )
    fig.tight_layout()
    return _png(fig)


def pca_attention_figure(
    fit: FitRecord,
    behavior: np.ndarray,
    attention: np.ndarray,
    *,
    max_points: int = 10_000,
    seed: int = 0,
) -> bytes:
    """PC1-PC2 and PC1-PC3 scatters coloured by the mean of the four attention ratings."""
    keep = _subset(behavior.shape[0], max_points, seed)
    scores = _scores(fit, behavior[keep])
    mean_attention = attention[keep].mean(axis=1)
    jitter = np.random.default_rng(seed).normal(0.0, 0.04, scores.shape)
    fig = Figure(figsize=(11.0, 5.0))
    image = None
    for k, pc in enumerate((1, 2), start=1):
        ax = fig.add_subplot(1, 2, k)
        image = ax.scatter(
            scores[:, 0] + jitter[:, 0],
            scores[:, pc] + jitter[:, pc],
            c=mean_attention,
            cmap="coolwarm",
            vmin=-2,
            vmax=2,
            s=9,
            linewidths=0,
            rasterized=True,
        )
        ax.set_xlabel("PC1 (high = safe)")
        ax.set_ylabel(f"PC{pc + 1}")
    assert image is not None
    fig.colorbar(image, ax=fig.axes, label="mean attention (b6+b7+b8+b9)/4, -2..2")
    fig.suptitle("PCA of behaviour ratings coloured by mean attention")
    return _png(fig)


def render_figures(
    fit: FitRecord,
    behavior: np.ndarray,
    attention: np.ndarray,
    *,
    max_points: int = 10_000,
    seed: int = 0,
) -> dict[str, bytes]:
    """Every figure of a fit, as PNG bytes by name (:data:`FIGURE_NAMES`).

    Parameters
    ----------
    fit : Fit
        A fitted model (``fit_tdbm``'s output; it carries the PCA components).
    behavior : ndarray of shape (n, 6)
        The behaviour ratings the fit used.
    attention : ndarray of shape (n, 4)
        The attention ratings the fit used.
    max_points : int
        Largest number of responses drawn in a scatter (seeded subset beyond it).
    """
    behavior = np.asarray(behavior, dtype=float)
    attention = np.asarray(attention, dtype=float)
    return {
        "lasso": lasso_figure(fit),
        "pca_labels": pca_label_figure(fit, behavior, max_points=max_points, seed=seed),
        "pca_attention": pca_attention_figure(
            fit, behavior, attention, max_points=max_points, seed=seed
        ),
    }
