"""Mapping refit speed: a refit of 100,000 responses, and the closed-form
leave-one-out against a plain scikit-learn ``LeaveOneOut`` loop on 2,000 responses.

    .venv/bin/python bench/fit.py [--responses 100000] [--loop-responses 2000] [--repeat 5]

Data: the ten features of the SUMO sample's 15 s windows (``analysis/data/sample_traffic.txt.gz``,
500 clips) and simulated raters answering the paper-2018 model plus seeded noise, 10 clips per
participant. Targets: refit < 2 s; LOO numbers equal to 1e-9; closed form >= 100x faster.
Figures are printed, never asserted; on a shared machine they vary with the load.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS, FEATURE_KEYS  # noqa: E402
from analysis.mapping import FitParams, fit_tdbm, paper_2018, predict  # noqa: E402
from analysis.mapping.figures import render_figures  # noqa: E402
from analysis.mapping.regression import grouped_cv_residuals, loocv_residuals, ols  # noqa: E402
from analysis.mapping.scaling import apply_scaling, percentile_scaling  # noqa: E402

TRACKS = REPO / "analysis" / "data" / "sample_traffic.txt.gz"


def clip_features() -> pd.DataFrame:
    from analysis.features import compute_features
    from analysis.readers import read_tracks

    feats = compute_features(read_tracks(TRACKS)[0], window_s=15.0)
    feats["clip_id"] = [
        f"sample-v{v}-f{s}" for v, s in zip(feats.vehicle_id, feats.start_frame, strict=True)
    ]
    return feats[["clip_id", *FEATURE_KEYS]].reset_index(drop=True)


def simulate(clips: pd.DataFrame, n: int, *, per: int = 10, seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    n_participants = max(1, n // per)
    participant = np.repeat(np.arange(n_participants), per)[:n]
    clip = (np.arange(n) + rng.integers(0, len(clips), n_participants).repeat(per)[:n]) % len(clips)
    expected = predict(paper_2018(), clips.iloc[clip].reset_index(drop=True))
    out = pd.DataFrame(
        {
            "response_id": np.arange(1, n + 1),
            "participant_id": [f"p{p}" for p in participant],
            "clip_id": clips.clip_id.to_numpy()[clip],
        }
    )
    for key in BEHAVIOR_KEYS:
        z = 0.5 * expected.behavior[key].to_numpy() + rng.normal(0, 1.0, n)
        out[key] = np.clip(np.round(z), -3, 3).astype(int)
    for key in ATTENTION_KEYS:
        z = 0.5 * expected.attention[key].to_numpy() + rng.normal(0, 0.7, n)
        out[key] = np.clip(np.round(z), -2, 2).astype(int)
    return out


def timed(fn: Callable[[], object], repeat: int) -> tuple[float, float, object]:
    """(median wall [s], median CPU of this process [s], last result)."""
    walls, cpus, result = [], [], None
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        result = fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return statistics.median(walls), statistics.median(cpus), result


def sklearn_loop(x: np.ndarray, y: np.ndarray, splitter: object, groups=None) -> np.ndarray:
    """The plain reference: refit scikit-learn OLS once per held-out sample (or clip)."""
    from sklearn.linear_model import LinearRegression

    out = np.empty_like(y)
    for train, test in splitter.split(x, y, groups):  # one refit per fold, by design
        model = LinearRegression().fit(x[train], y[train])
        out[test] = y[test] - model.predict(x[test])
    return out


def bench_refit(clips: pd.DataFrame, n: int, repeat: int) -> None:
    responses = simulate(clips, n)
    params = FitParams()  # paper feature sets, 200 participant bootstrap replicates
    wall, cpu, fit = timed(lambda: fit_tdbm(responses, clips, params), repeat)
    print(
        f"fit_tdbm, {n} responses, {responses.participant_id.nunique()} participants, "
        f"{len(clips)} clips (validation, scaling, Lasso paths x10, OLS, LOO, LOCO, PCA, "
        f"S_TDBM, {params.n_boot} bootstrap replicates, Krippendorff alpha):"
    )
    print(f"  median wall {wall:.3f} s, CPU {cpu:.3f} s over {repeat} runs  (target < 2 s)")
    rb = responses[list(BEHAVIOR_KEYS)].to_numpy(float)
    ra = responses[list(ATTENTION_KEYS)].to_numpy(float)
    wall_f, _, _ = timed(lambda: render_figures(fit, rb, ra), max(1, repeat // 2))
    print(f"  figures (3 PNGs, scatters of a 10,000-response subset): {wall_f:.3f} s")
    bench_service(clips, responses, repeat)


def bench_service(clips: pd.DataFrame, responses: pd.DataFrame, repeat: int) -> None:
    """The whole POST /fits path minus HTTP: read the DB snapshot, fit, draw, store."""
    from sqlalchemy import insert
    from sqlalchemy.orm import Session

    from app.db import make_engine, upgrade
    from app.models import Clip, Participant
    from app.models import ResponseRow as Response
    from app.services import fits as service

    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{tmp}/bench.db"
        upgrade(url)
        engine = make_engine(url)
        with engine.begin() as conn:
            conn.execute(
                insert(Clip),
                [
                    {
                        "clip_id": c,
                        "vehicle_id": i,
                        "source": TRACKS.name,
                        "start_frame": 0,
                        "end_frame": 149,
                        "fps": 10.0,
                        "width": 960,
                        "height": 540,
                        "duration_s": 15.0,
                        "video_path": f"/nonexistent/{c}.mp4",
                        "manifest_path": "/nonexistent",
                        "features": {
                            k: (None if pd.isna(v) else float(v))
                            for k, v in row[list(FEATURE_KEYS)].items()
                        },
                    }
                    for i, (c, row) in enumerate(clips.set_index("clip_id").iterrows())
                ],
            )
            conn.execute(
                insert(Participant),
                [
                    {
                        "id": p,
                        "token_hash": "0" * 64,
                        "completion_code": "C",
                        "platform": "api",
                        "seed": 0,
                    }
                    for p in responses.participant_id.unique()
                ],
            )
            rows = responses.drop(columns="response_id").assign(watched_s=15.0)
            conn.execute(insert(Response), rows.to_dict("records"))
        n = len(responses)
        for figures in (False, True):

            def run(figures: bool = figures) -> dict:
                with Session(engine, expire_on_commit=False) as session:
                    return service.refit(session, figures=figures)

            wall, _, payload = timed(run, max(1, repeat // 2))
            what = "with the 3 figures" if figures else "without figures"
            print(
                f"  service refit from SQLite ({n} rows read, fit stored) {what}: "
                f"{wall:.3f} s (n_responses={payload['n_responses']})"
            )
        engine.dispose()


def bench_loop(clips: pd.DataFrame, n: int, repeat: int) -> None:
    from sklearn.model_selection import LeaveOneGroupOut, LeaveOneOut

    responses = simulate(clips, n, seed=1)
    fit = fit_tdbm(responses, clips, FitParams())
    scaling = percentile_scaling(
        clips.loc[clips.clip_id.isin(responses.clip_id), list(FEATURE_KEYS)].to_numpy(float),
        FEATURE_KEYS,
    )
    feats = clips.set_index("clip_id").loc[responses.clip_id]
    groups = responses.clip_id.to_numpy()
    errors, loco_errors, ours_t, loop_t, ours_g, loop_g = [], [], 0.0, 0.0, 0.0, 0.0
    for keys, target_keys in (
        (fit.behavior.features, BEHAVIOR_KEYS),
        (fit.attention.features, ATTENTION_KEYS),
    ):
        x = apply_scaling(feats[list(keys)].to_numpy(float), keys, scaling)
        y = responses[list(target_keys)].to_numpy(float)
        w, _, ours = timed(lambda x=x, y=y: loocv_residuals(ols(x, y)), repeat)
        w2, _, ref = timed(lambda x=x, y=y: sklearn_loop(x, y, LeaveOneOut()), 1)
        wg, _, ours_gr = timed(lambda x=x, y=y: grouped_cv_residuals(x, ols(x, y), groups), repeat)
        wg2, _, ref_gr = timed(lambda x=x, y=y: sklearn_loop(x, y, LeaveOneGroupOut(), groups), 1)
        ours_t, loop_t, ours_g, loop_g = ours_t + w, loop_t + w2, ours_g + wg, loop_g + wg2
        mae_ours, mae_ref = np.abs(ours).mean(axis=0), np.abs(ref).mean(axis=0)
        errors.append(np.abs(mae_ours - mae_ref).max())
        errors.append(np.abs(ours - ref).max())
        loco_errors.append(np.abs(ours_gr - ref_gr).max())
        stored = np.array([fit.loocv_mae[k] for k in target_keys])
        errors.append(np.abs(stored - mae_ref).max())
    wall_fit, _, _ = timed(lambda: fit_tdbm(responses, clips, FitParams()), repeat)
    print(f"\nleave-one-out on {n} responses (behaviour 6 targets x 5 features + attention 4 x 3):")
    print(f"  sklearn LinearRegression x LeaveOneOut loop: {loop_t:.3f} s ({2 * n} refits)")
    print(
        f"  closed form e/(1-h):                         {ours_t * 1e3:.2f} ms  "
        f"-> {loop_t / ours_t:,.0f}x faster"
    )
    print(
        f"  whole fit_tdbm (incl. Lasso, LOCO, PCA, 200 bootstrap):  {wall_fit * 1e3:.1f} ms"
        f"  -> {loop_t / wall_fit:,.0f}x faster than the LOO loop alone"
    )
    print(
        f"  max |difference| (residuals, MAE, stored loocv_mae): {max(errors):.2e}  "
        f"(target <= 1e-9)"
    )
    n_groups = len(np.unique(groups))
    print(
        f"leave-one-clip-out ({n_groups} clips): sklearn LeaveOneGroupOut loop {loop_g:.3f} s, "
        f"closed form {ours_g * 1e3:.2f} ms -> {loop_g / ours_g:,.0f}x; "
        f"max |difference| {max(loco_errors):.2e}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--responses", type=int, default=100_000)
    parser.add_argument("--loop-responses", type=int, default=2_000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    clips = clip_features()
    bench_refit(clips, args.responses, args.repeat)
    # fit_tdbm runs BLAS single-threaded (see analysis/mapping/fit.py); give the reference
    # loop and the bare closed form the same, so the comparison is like for like.
    with threadpool_limits(limits=1, user_api="blas"):
        bench_loop(clips, args.loop_responses, args.repeat)


if __name__ == "__main__":
    main()
