"""What the online model makes of the scripted risky car: its risk weight in recorded episodes.

``python -m analysis.navigation.closed_loop.diagnose --model PATH --seeds 1000 1001 ...`` runs
one recorded ``tdbm-online`` episode per situation × seed (tuned weights) and prints, per
situation and risky type, the median risk weight ``ρ = 1 / (1 + exp(S_TDBM))`` the model gave
the scripted risky car over the controlled steps, next to the median over the careful and timid
neighbours in view (ρ = 0.5 is what neutral scores give).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from analysis.navigation.closed_loop.config import SITUATIONS, EpisodeConfig
from analysis.navigation.closed_loop.episode import run_episode
from analysis.navigation.closed_loop.scene import RISKY_ID

if TYPE_CHECKING:
    from analysis.mapping import Fit

__all__ = ["risky_scores"]


def risky_scores(fit: Fit, seeds: list[int], weights: Any) -> pd.DataFrame:
    """One row per situation × seed: the risky car's type, its median ρ and the median ρ of
    careful/timid neighbours over the controlled steps."""
    rows = []
    for sit in SITUATIONS:
        for seed in seeds:
            cfg = EpisodeConfig(situation=sit, policy="tdbm-online", seed=seed, record=True)
            res = run_episode(replace(cfg, weights=weights), fit=fit)
            risky, safe, kind = [], [], ""
            for f in res.frames:
                for v, t, r in zip(f.ids, f.vtype, f.risk, strict=True):
                    if v == RISKY_ID:
                        kind = t
                        risky.append(r)
                    elif t in ("careful", "timid"):
                        safe.append(r)
            rows.append(
                {
                    "situation": sit,
                    "seed": seed,
                    "risky_type": kind,
                    "risky_rho_median": float(np.nanmedian(risky)) if risky else np.nan,
                    "careful_timid_rho_median": float(np.nanmedian(safe)) if safe else np.nan,
                }
            )
    return pd.DataFrame(rows)


def main() -> None:  # pragma: no cover - a command-line wrapper
    from analysis.errors import InputError
    from analysis.mapping.loading import load_model
    from analysis.navigation.closed_loop.tuning import load_tuned

    ap = argparse.ArgumentParser(description=__doc__)
    # The science layer reads no database: a stored fit is named by its JSON file here
    # (``tdbm fit --out``, or ``GET /api/v1/fits/{id}``).
    ap.add_argument("--model", default="paper-2018", help="paper-2018 or a fit JSON file")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001, 1002, 1003, 1004])
    a = ap.parse_args()
    try:
        fit = load_model(a.model)
    except InputError as exc:
        ap.error(str(exc))  # one line and exit status 2, like the tdbm commands
    table = risky_scores(fit, a.seeds, load_tuned()["tdbm-online"])
    print(table.to_string(index=False))
    g = table.groupby(["situation", "risky_type"])
    print(g[["risky_rho_median", "careful_timid_rho_median"]].median().round(2).to_string())


if __name__ == "__main__":  # pragma: no cover
    main()
