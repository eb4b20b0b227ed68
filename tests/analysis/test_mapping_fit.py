"""fit_tdbm end to end: recovery of a known model from simulated raters on real clip features,
and the refusals of DESIGN §6 (422 material)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import jsonschema
import numpy as np
import pandas as pd
import pytest

import analysis.mapping as mapping
from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS, FEATURE_KEYS
from analysis.mapping import Fit, FitParams, LinearMap, MappingError, fit_tdbm, predict
from analysis.mapping.record import PAPER_ATTENTION_FEATURES, PAPER_BEHAVIOR_FEATURES
from analysis.mapping.scaling import percentile_scaling

SCHEMA = json.loads((Path(mapping.__file__).with_name("fit.schema.json")).read_text())

# The shared NGSIM file (Coifman-Li reconstruction) records no lateral position, so j_l and
# s_center are NaN there: the recovery model uses features the file defines.
BEHAVIOR_FEATURES = ("v_nei", "s_front", "v_avg", "v_front", "j_p")
ATTENTION_FEATURES = ("v_nei", "v_avg", "v_back")
TRUE_BEHAVIOR = np.array(
    [
        [0.9, -0.5, 0.6, 0.3, 0.2, -0.6],
        [0.8, -0.4, 0.4, 0.2, 0.3, -0.5],
        [0.7, -0.6, 0.3, 0.1, 0.1, -0.3],
        [-0.8, 0.5, -0.5, -0.2, -0.2, 0.6],
        [-0.6, 0.6, -0.7, -0.1, -0.3, 0.5],
        [-0.5, 0.4, -0.9, 0.0, -0.1, 0.4],
    ]
)
TRUE_ATTENTION = np.array(
    [
        [0.6, 0.3, 0.2, -0.3],
        [0.5, 0.2, -0.2, -0.1],
        [0.7, 0.1, 0.1, -0.4],
        [0.4, 0.3, 0.0, -0.6],
    ]
)
BEHAVIOR_NOISE, ATTENTION_NOISE, RATER_BIAS = 1.0, 0.6, 0.3


@pytest.fixture(scope="module")
def clip_features(ngsim_csv: Path) -> pd.DataFrame:
    from analysis.features import compute_features
    from analysis.readers import read_tracks

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the missing-lateral warning is expected for this file
        feats = compute_features(read_tracks(ngsim_csv)[0], window_s=15)
    feats["clip_id"] = [
        f"ngsim-v{v}-f{s}" for v, s in zip(feats.vehicle_id, feats.start_frame, strict=True)
    ]
    return feats[["clip_id", *FEATURE_KEYS]].reset_index(drop=True)


def _truth(
    clips: pd.DataFrame,
    behavior: tuple[str, ...] = BEHAVIOR_FEATURES,
    attention: tuple[str, ...] = ATTENTION_FEATURES,
) -> Fit:
    """The known model, on features scaled exactly as a fit on these clips scales them."""
    used = sorted(set(behavior) | set(attention))
    scaling = percentile_scaling(clips[used].to_numpy(float), used)
    return Fit(
        model="truth",
        scaling=scaling,
        behavior=LinearMap(behavior, BEHAVIOR_KEYS, TRUE_BEHAVIOR),
        attention=LinearMap(attention, ATTENTION_KEYS, TRUE_ATTENTION),
        s_tdbm=LinearMap(behavior, ("s_tdbm",), np.zeros((1, 6))),
    )


def _coverage(truth: Fit, fit: Fit) -> tuple[np.ndarray, np.ndarray]:
    """Per coefficient: is the truth inside its interval; |estimate - truth| / half-width."""
    boot = fit.bootstrap
    assert boot is not None and boot.n_failed == 0
    true = np.concatenate([truth.behavior.matrix.ravel(), truth.attention.matrix.ravel()])
    low = np.concatenate([boot.behavior_low.ravel(), boot.attention_low.ravel()])
    high = np.concatenate([boot.behavior_high.ravel(), boot.attention_high.ravel()])
    est = np.concatenate([fit.behavior.matrix.ravel(), fit.attention.matrix.ravel()])
    assert (low <= est).all() and (est <= high).all()
    return (low <= true) & (true <= high), np.abs(est - true) / ((high - low) / 2)


def _simulate(
    clips: pd.DataFrame, truth: Fit, *, n_participants: int, per: int, seed: int
) -> pd.DataFrame:
    """Raters answer round(model + own bias + noise), clipped to the scale."""
    rng = np.random.default_rng(seed)
    n = n_participants * per
    participant = np.repeat(np.arange(n_participants), per)
    # Each participant sees `per` different clips; together they cover every clip.
    clip = (np.arange(n) + rng.integers(0, len(clips), n_participants).repeat(per)) % len(clips)
    clip[: len(clips)] = np.arange(len(clips))
    expected = predict(truth, clips.iloc[clip].reset_index(drop=True))
    bias = rng.normal(0, RATER_BIAS, n_participants)[participant]
    out = pd.DataFrame(
        {
            "response_id": np.arange(1, n + 1),
            "participant_id": participant,
            "clip_id": clips.clip_id.to_numpy()[clip],
        }
    )
    for key in BEHAVIOR_KEYS:
        z = expected.behavior[key].to_numpy() + bias + rng.normal(0, BEHAVIOR_NOISE, n)
        out[key] = np.clip(np.round(z), -3, 3).astype(int)
    for key in ATTENTION_KEYS:
        z = expected.attention[key].to_numpy() + rng.normal(0, ATTENTION_NOISE, n)
        out[key] = np.clip(np.round(z), -2, 2).astype(int)
    return out


PARAMS = FitParams(
    behavior_features=BEHAVIOR_FEATURES, attention_features=ATTENTION_FEATURES, n_boot=300, seed=1
)


@pytest.fixture(scope="module")
def recovered(clip_features: pd.DataFrame) -> tuple[Fit, Fit, pd.DataFrame]:
    truth = _truth(clip_features)
    responses = _simulate(clip_features, truth, n_participants=400, per=20, seed=7)
    return truth, fit_tdbm(responses, clip_features, PARAMS), responses


def test_refit_recovers_the_coefficients_within_their_bootstrap_intervals(recovered):
    truth, fit, _ = recovered
    inside, distance = _coverage(truth, fit)
    # 95 % intervals: of 52 coefficients a few may miss by chance, never many, never by far.
    assert inside.mean() >= 0.88, np.flatnonzero(~inside)
    assert (distance <= 2.0).all()


@pytest.fixture(scope="module")
def sample_clip_features() -> pd.DataFrame:
    from analysis.features import compute_features
    from analysis.mapping.reference import DEFAULT_REFERENCE_TRACKS
    from analysis.readers import read_tracks

    if not DEFAULT_REFERENCE_TRACKS.is_file():
        pytest.skip(f"{DEFAULT_REFERENCE_TRACKS} is absent")
    feats = compute_features(read_tracks(DEFAULT_REFERENCE_TRACKS)[0], window_s=15)
    feats["clip_id"] = [
        f"sample-v{v}-f{s}" for v, s in zip(feats.vehicle_id, feats.start_frame, strict=True)
    ]
    return feats[["clip_id", *FEATURE_KEYS]].reset_index(drop=True)


def test_refit_on_sample_traffic_recovers_a_model_on_the_papers_features(sample_clip_features):
    # The SUMO sample has lateral motion, so the paper's own feature sets apply (default params).
    truth = _truth(sample_clip_features, PAPER_BEHAVIOR_FEATURES, PAPER_ATTENTION_FEATURES)
    responses = _simulate(sample_clip_features, truth, n_participants=400, per=20, seed=11)
    fit = fit_tdbm(responses, sample_clip_features, FitParams(n_boot=300, seed=2))
    assert fit.behavior.features == PAPER_BEHAVIOR_FEATURES
    inside, distance = _coverage(truth, fit)
    assert inside.mean() >= 0.88, np.flatnonzero(~inside)
    assert (distance <= 2.0).all()
    want, got = predict(truth, sample_clip_features), predict(fit, sample_clip_features)
    rmse = np.sqrt(((want.behavior - got.behavior) ** 2).to_numpy().mean())
    assert rmse < 0.2 * BEHAVIOR_NOISE


def test_refit_predicts_the_model_with_rmse_well_under_the_noise(recovered, clip_features):
    truth, fit, _ = recovered
    want, got = predict(truth, clip_features), predict(fit, clip_features)
    rmse_b = np.sqrt(((want.behavior - got.behavior) ** 2).to_numpy().mean())
    rmse_a = np.sqrt(((want.attention - got.attention) ** 2).to_numpy().mean())
    assert rmse_b < 0.2 * BEHAVIOR_NOISE
    assert rmse_a < 0.2 * ATTENTION_NOISE


def test_cross_validated_errors_match_the_simulated_noise(recovered, clip_features):
    truth, fit, responses = recovered
    want = predict(truth, clip_features.set_index("clip_id").loc[responses.clip_id])
    # Out-of-sample error of the true model itself, per target: what CV should estimate.
    noise_mae = np.abs(responses[list(BEHAVIOR_KEYS)].to_numpy() - want.behavior.to_numpy()).mean(
        axis=0
    )
    loo = np.array([fit.loocv_mae[k] for k in BEHAVIOR_KEYS])
    loco = np.array([fit.loco_mae[k] for k in BEHAVIOR_KEYS])
    np.testing.assert_allclose(loo, noise_mae, rtol=0.03)
    np.testing.assert_allclose(loco, noise_mae, rtol=0.05)


def test_fit_payload_validates_and_round_trips(recovered):
    _, fit, _ = recovered
    payload = json.loads(json.dumps(fit.to_dict()))
    jsonschema.validate(payload, SCHEMA)
    assert Fit.from_dict(payload).to_dict() == payload
    assert payload["n_responses"] == 8000 and payload["n_participants"] == 400
    assert payload["response_id_min"] == 1 and payload["response_id_max"] == 8000
    # j_l and s_center are undefined in this file: Lasso reports them as never non-zero.
    assert payload["lasso_log10_alpha"]["aggressive"]["s_center"] is None
    assert sum(payload["pca"]["explained_variance_ratio"]) == pytest.approx(1.0)
    assert payload["pca"]["pc1_loadings"]["careful"] > 0


def test_lasso_ranks_the_strongest_true_feature_first(recovered):
    _, fit, _ = recovered
    # v_nei has the largest true slope for aggressiveness: it must enter the path first.
    row = fit.lasso_log10_alpha["aggressive"]
    best = max((v, k) for k, v in row.items() if v is not None)[1]
    assert best == "v_nei"


def test_threshold_selection_picks_the_features_the_model_uses(recovered, clip_features):
    _, fit, responses = recovered
    values = np.array(
        [[fit.lasso_log10_alpha[t][f] or -np.inf for f in FEATURE_KEYS] for t in ATTENTION_KEYS]
    )
    threshold = float(np.sort(values.max(axis=0))[-3])  # keep the three most robust
    params = FitParams(
        behavior_features=BEHAVIOR_FEATURES,
        attention_features=None,
        attention_threshold=threshold,
        n_boot=0,
    )
    refit = fit_tdbm(responses, clip_features, params)
    assert len(refit.attention.features) == 3
    assert "v_nei" in refit.attention.features


# --- refusals ------------------------------------------------------------------------------


def _small(clip_features: pd.DataFrame) -> pd.DataFrame:
    return _simulate(clip_features, _truth(clip_features), n_participants=30, per=10, seed=3)


def test_paper_features_are_refused_where_the_data_lacks_lateral_positions(clip_features):
    with pytest.raises(MappingError, match=r"\['s_center', 'j_l'\] are undefined"):
        fit_tdbm(_small(clip_features), clip_features, FitParams(n_boot=0))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda r: r.drop(columns="timid"), r"lack column\(s\) \['timid'\]"),
        (
            lambda r: r.assign(aggressive=r.aggressive.where(r.index != 4, 5)),
            r"row 4 \(response_id 5\): aggressive = 5 is not an integer in -3..3",
        ),
        (
            lambda r: r.assign(far=r.far.astype(float).where(r.index != 2, 0.5)),
            r"row 2 \(response_id 3\): far = 0.5",
        ),
        (
            lambda r: r.assign(clip_id=r.clip_id.where(r.index != 0, "nope")),
            r"clip\(s\) \['nope'\] that have no features",
        ),
        (lambda r: r.assign(careful=1), r"target\(s\) \['careful'\] have the same rating"),
        (lambda r: r.iloc[:0], "no responses"),
    ],
)
def test_bad_responses_are_refused_with_the_reason(clip_features, change, message):
    with pytest.raises(MappingError, match=message):
        fit_tdbm(change(_small(clip_features)), clip_features, PARAMS)


def test_a_constant_feature_is_refused(clip_features):
    clips = clip_features.assign(v_avg=20.0)
    with pytest.raises(MappingError, match=r"\['v_avg'\] are constant"):
        fit_tdbm(_small(clip_features), clips, PARAMS)


def test_too_few_clips_for_the_features_is_refused(clip_features):
    responses = _small(clip_features)
    few = responses[responses.clip_id.isin(clip_features.clip_id[:6])]
    with pytest.raises(MappingError, match="5 features need at least 7 rated clips"):
        fit_tdbm(few, clip_features, PARAMS)


def test_figures_are_pngs_of_the_stated_size(recovered):
    import io

    from matplotlib.image import imread

    from analysis.mapping.figures import FIGURE_NAMES, render_figures

    _, fit, responses = recovered
    pngs = render_figures(
        fit,
        responses[list(BEHAVIOR_KEYS)].to_numpy(float),
        responses[list(ATTENTION_KEYS)].to_numpy(float),
        max_points=2000,
    )
    assert tuple(pngs) == FIGURE_NAMES
    sizes = {name: imread(io.BytesIO(png), format="png").shape[:2] for name, png in pngs.items()}
    assert sizes == {"lasso": (550, 800), "pca_labels": (500, 1100), "pca_attention": (500, 1100)}
