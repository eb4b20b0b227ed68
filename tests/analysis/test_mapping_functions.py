"""The pure steps of DESIGN §6, each on a case whose answer can be checked by hand."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.linear_model import Lasso

from analysis.keys import BEHAVIOR_KEYS
from analysis.mapping import MappingError
from analysis.mapping.bootstrap import (
    bootstrap_estimates,
    participant_stats,
    replicate_estimates,
    resample_weights,
)
from analysis.mapping.labels import pca_labels
from analysis.mapping.lasso import lasso_convergence, lasso_convergence_grouped, select_features
from analysis.mapping.pca import CAREFUL_INDEX, behavior_pca, orient_components, pca_scores
from analysis.mapping.regression import add_intercept, grouped_cv_residuals, loocv_residuals, ols
from analysis.mapping.reliability import krippendorff_alpha_interval
from analysis.mapping.scaling import FeatureScaling, apply_scaling, percentile_scaling

# --- scaling ------------------------------------------------------------------------------


def test_scaling_maps_p5_to_0_and_p95_to_1_on_0_to_100():
    # 101 clips with values 0..100: p5 = 5, p95 = 95 exactly, median 50.
    values = np.arange(101.0)[:, None].repeat(2, axis=1)
    scaling = percentile_scaling(values, ["v_avg", "s_front"])
    assert scaling["v_avg"] == FeatureScaling(p5=5.0, p95=95.0, fill=50.0, fill_rule="median")
    assert scaling["s_front"].fill == 95.0 and scaling["s_front"].fill_rule == "p95"
    out = apply_scaling(
        np.array([[5.0, 95.0], [50.0, np.nan], [95.0, 5.0]]), ["v_avg", "s_front"], scaling
    )
    np.testing.assert_allclose(out, [[0.0, 1.0], [0.5, 1.0], [1.0, 0.0]])


def test_scaling_imputes_median_for_other_features():
    values = np.array([[1.0], [2.0], [np.nan], [3.0], [4.0], [5.0]])
    scaling = percentile_scaling(values, ["v_front"])
    assert scaling["v_front"].fill == 3.0  # median of 1..5, the NaN clip ignored
    x = apply_scaling(np.array([[np.nan]]), ["v_front"], scaling)
    np.testing.assert_allclose(x, (3.0 - scaling["v_front"].p5) / scaling["v_front"].span)


def test_scaling_refuses_constant_and_undefined_features():
    values = np.array([[2.0, np.nan], [2.0, np.nan], [2.0, np.nan]])
    scaling = percentile_scaling(values, ["v_avg", "j_l"])
    with pytest.raises(MappingError, match=r"\['v_avg'\] are constant"):
        apply_scaling(values[:, :1], ["v_avg"], scaling)
    with pytest.raises(MappingError, match=r"\['j_l'\] are undefined"):
        apply_scaling(values[:, 1:], ["j_l"], scaling)


# --- Lasso convergence ---------------------------------------------------------------------


def _lasso_data(seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.random((40, 5))
    x = x[rng.integers(0, 40, 120)]  # repeated rows, as responses repeat clip features
    y = x @ np.array([3.0, -2.0, 1.0, 0.3, 0.0]) + 0.5 * rng.normal(size=120)
    return x, y


def _sk_lasso(x: np.ndarray, y: np.ndarray, alpha: float) -> np.ndarray:
    return Lasso(alpha=alpha, tol=1e-14, max_iter=200_000).fit(x, y).coef_


def test_lasso_knots_match_a_brute_force_grid_of_sklearn_lasso():
    x, y = _lasso_data()
    knots = lasso_convergence(x, y[:, None])[0]
    assert np.isfinite(knots).all()
    grid = np.logspace(np.log10(knots.min()) - 0.5, np.log10(knots.max()) + 0.5, 120)
    nonzero = np.array([_sk_lasso(x, y, a) != 0.0 for a in grid])  # (grid, features)
    step = grid[1] / grid[0]
    for j, knot in enumerate(knots):
        largest = grid[nonzero[:, j]].max()  # brute force: largest α with β_j != 0
        assert largest <= knot * (1 + 1e-9)
        assert largest > knot / step  # within one grid step below the knot


def test_lasso_knot_is_the_exact_switch_point():
    x, y = _lasso_data(seed=5)
    knots = lasso_convergence(x, y[:, None])[0]
    for j, knot in enumerate(knots):
        assert _sk_lasso(x, y, knot * 1.001)[j] == 0.0
        assert _sk_lasso(x, y, knot * 0.999)[j] != 0.0


def test_lasso_on_clip_sums_equals_lasso_on_the_expanded_rows():
    rng = np.random.default_rng(8)
    x_clip = rng.random((25, 4))
    clip = rng.integers(0, 25, 300)
    y = rng.normal(size=(300, 3)) + x_clip[clip] @ rng.normal(size=(4, 3))
    sums = np.zeros((25, 3))
    np.add.at(sums, clip, y)
    grouped = lasso_convergence_grouped(x_clip, np.bincount(clip, minlength=25), sums)
    np.testing.assert_allclose(grouped, lasso_convergence(x_clip[clip], y), rtol=1e-10)


def test_lasso_constant_feature_never_enters():
    x, y = _lasso_data()
    x[:, 4] = 7.0
    assert np.isnan(lasso_convergence(x, y[:, None])[0, 4])


def test_select_features_by_threshold_orders_by_robustness():
    log10 = np.array([[-1.0, -3.0, np.nan, -2.0], [-2.5, -0.5, np.nan, -4.0]])
    keys = ["a", "b", "c", "d"]
    assert select_features(log10, keys, threshold=-2.0) == ("b", "a", "d")
    assert select_features(log10, keys, threshold=-2.0, aggregate="min") == ()
    assert select_features(log10, keys, threshold=-3.0, aggregate="min") == ("a", "b")


# --- OLS and cross-validation --------------------------------------------------------------


def test_ols_recovers_an_exact_plane():
    x = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [2.0, 1.0]])
    y = (1.5 * x[:, 0] - 2.0 * x[:, 1] + 0.25)[:, None]
    np.testing.assert_allclose(ols(x, y).coef, [[1.5, -2.0, 0.25]], atol=1e-12)


def test_ols_names_collinear_features():
    x = np.array([[0.0, 0.0], [1.0, 2.0], [2.0, 4.0], [3.0, 6.0]])
    with pytest.raises(MappingError, match="rank deficient"):
        ols(x, np.arange(4.0)[:, None], names=["v_avg", "s_front"])


def test_closed_form_loocv_equals_n_refits():
    rng = np.random.default_rng(1)
    x = rng.random((30, 3))
    y = rng.normal(size=(30, 2))
    fast = loocv_residuals(ols(x, y))
    slow = np.empty_like(y)
    d = add_intercept(x)
    for i in range(30):
        keep = np.arange(30) != i
        beta = np.linalg.lstsq(d[keep], y[keep], rcond=None)[0]
        slow[i] = y[i] - d[i] @ beta
    np.testing.assert_allclose(fast, slow, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("shared", [True, False], ids=["shared-rows", "distinct-rows"])
def test_grouped_cv_equals_refits_without_each_group(shared):
    rng = np.random.default_rng(2)
    clip_x = rng.random((12, 3))
    groups = rng.integers(0, 12, 80)
    x = clip_x[groups]  # every row of a group shares its features, as responses of a clip do
    if not shared:  # and the identity must hold without that too
        x[::7] += 0.01 * rng.normal(size=x[::7].shape)
    y = rng.normal(size=(80, 2))
    fast = grouped_cv_residuals(x, ols(x, y), groups)
    slow = np.empty_like(y)
    d = add_intercept(x)
    for g in np.unique(groups):
        out = groups == g
        beta = np.linalg.lstsq(d[~out], y[~out], rcond=None)[0]
        slow[out] = y[out] - d[out] @ beta
    np.testing.assert_allclose(fast, slow, rtol=1e-9, atol=1e-12)


def test_grouped_cv_with_too_few_groups_is_refused():
    x = np.array([[0.0], [0.0], [1.0], [1.0]])
    with pytest.raises(MappingError, match="leaving out group"):
        grouped_cv_residuals(
            x, ols(x, np.array([[0.0], [1.0], [2.0], [2.5]])), np.array([0, 0, 1, 1])
        )


# --- PCA -----------------------------------------------------------------------------------


def _data_with_covariance(cov: np.ndarray, n: int = 500, seed: int = 0) -> np.ndarray:
    """Rows whose sample covariance (n - 1 denominator) is exactly ``cov``."""
    rng = np.random.default_rng(seed)
    z = rng.normal(size=(n, cov.shape[0]))
    z -= z.mean(axis=0)
    z = z @ np.linalg.inv(np.linalg.cholesky(np.cov(z, rowvar=False)).T)  # sample cov = I
    return z @ np.linalg.cholesky(cov).T + 1.0


def test_pca_recovers_a_known_covariance():
    rng = np.random.default_rng(4)
    basis, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    variances = np.array([6.0, 2.0, 1.0, 0.5, 0.3, 0.2])
    cov = basis @ np.diag(variances) @ basis.T
    result = behavior_pca(_data_with_covariance(cov))
    np.testing.assert_allclose(result.explained_variance, variances, rtol=1e-10)
    np.testing.assert_allclose(result.explained_variance_ratio, variances / 10.0, rtol=1e-10)
    # Components are the basis columns up to sign.
    np.testing.assert_allclose(np.abs(result.components @ basis), np.eye(6), atol=1e-8)
    assert result.components[0, CAREFUL_INDEX] > 0


def test_pc1_sign_makes_careful_load_positively():
    # One latent factor: careful/cautious/timid up, aggressive/reckless/threatening down.
    rng = np.random.default_rng(0)
    latent = rng.normal(size=400)
    signs = np.array([-1, -1, -1, 1, 1, 1])
    ratings = latent[:, None] * signs + 0.1 * rng.normal(size=(400, 6))
    pca = behavior_pca(ratings)
    assert (np.sign(pca.components[0]) == signs).all()
    # High PC1 = safe: the PC1 score rises with the latent carefulness.
    assert np.corrcoef(pca_scores(ratings, pca)[:, 0], latent)[0, 1] > 0.99


def test_orient_components_flips_pc1_when_careful_is_negative():
    c = np.eye(6)
    c[0] = [0.5, 0.5, 0.5, -0.5, 0.0, 0.0]
    c[1] = -np.eye(6)[1]
    out = orient_components(c)
    np.testing.assert_allclose(out[0], [-0.5, -0.5, -0.5, 0.5, 0.0, 0.0])
    np.testing.assert_allclose(out[1], np.eye(6)[1])  # largest loading made positive


# --- labels --------------------------------------------------------------------------------


def test_labels_by_hand():
    #          aggr rek thr car cau tim
    ratings = [
        [3, 1, 0, -2, -2, -3],  # aggressive, strongly
        [0, 0, 0, 1, 2, 0],  # cautious, agree
        [0, 0, 0, 0, 0, 0],  # nobody reaches "somewhat agree"
        [2, 0, 0, 2, 0, 0],  # tie aggressive/careful: contradictory
        [1, 1, 0, -1, 0, 0],  # tie aggressive/reckless: same sign, first key
        [-3, -3, -3, -3, -3, -3],
    ]
    labels, strength = pca_labels(np.array(ratings))
    assert labels.tolist() == [
        "aggressive",
        "cautious",
        "undefined",
        "undefined",
        "aggressive",
        "undefined",
    ]
    assert strength.tolist() == [3, 2, 0, 0, 1, 0]


# --- reliability ---------------------------------------------------------------------------


def test_krippendorff_interval_alpha_of_krippendorffs_own_example():
    # Krippendorff (2011), "Computing Krippendorff's alpha-reliability", section C: 4 observers,
    # 12 units, missing values; published interval alpha = 0.849.
    nan = np.nan
    table = np.array(
        [
            [1, 2, 3, 3, 2, 1, 4, 1, 2, nan, nan, nan],
            [1, 2, 3, 3, 2, 2, 4, 1, 2, 5, nan, 3],
            [nan, 3, 3, 3, 2, 3, 4, 2, 2, 5, 1, nan],
            [1, 2, 3, 3, 2, 4, 4, 1, 2, 5, 1, nan],
        ]
    )
    units = np.tile(np.arange(12), 4)
    assert krippendorff_alpha_interval(table.ravel(), units) == pytest.approx(0.849, abs=5e-4)


def test_krippendorff_perfect_agreement_is_one():
    values = np.array([[1.0, 2.0], [1.0, 0.0], [3.0, 2.0], [3.0, 0.0]])
    alpha = krippendorff_alpha_interval(values, np.array([0, 0, 1, 1]))
    assert alpha[0] == pytest.approx(1.0)
    assert alpha[1] < 0  # the second column disagrees within every unit


# --- bootstrap -----------------------------------------------------------------------------


def _boot_inputs(seed: int = 0):
    rng = np.random.default_rng(seed)
    n = 90
    xb, xa = rng.random((n, 2)), rng.random((n, 1))
    rb = rng.integers(-3, 4, (n, 6)).astype(float)
    ra = rng.integers(-2, 3, (n, 4)).astype(float)
    participant = rng.integers(0, 9, n)
    return xb, rb, xa, ra, participant


def test_bootstrap_with_unit_weights_reproduces_the_full_fit():
    xb, rb, xa, ra, participant = _boot_inputs()
    stats = participant_stats(add_intercept(xb), rb, add_intercept(xa), ra, participant)
    est = replicate_estimates(stats, np.ones((1, stats.count.size)))
    np.testing.assert_allclose(est.behavior[0], ols(xb, rb).coef, atol=1e-10)
    np.testing.assert_allclose(est.attention[0], ols(xa, ra).coef, atol=1e-10)
    pca = behavior_pca(rb)
    np.testing.assert_allclose(est.evr[0], pca.explained_variance_ratio, atol=1e-12)
    pc1 = pca_scores(rb, pca)[:, :1]
    np.testing.assert_allclose(est.s_tdbm[0], ols(xb, pc1).coef, atol=1e-10)


def test_bootstrap_weights_equal_a_refit_on_the_resampled_participants():
    xb, rb, xa, ra, participant = _boot_inputs(1)
    stats = participant_stats(add_intercept(xb), rb, add_intercept(xa), ra, participant)
    people = np.unique(participant)
    drawn = np.array([0, 0, 2, 3, 3, 3, 5, 7, 8])  # participant indices, with repeats
    weights = np.bincount(drawn, minlength=people.size)[None, :].astype(float)
    rows = np.concatenate([np.flatnonzero(participant == people[p]) for p in drawn])
    est = replicate_estimates(stats, weights)
    np.testing.assert_allclose(est.behavior[0], ols(xb[rows], rb[rows]).coef, atol=1e-10)
    pca = behavior_pca(rb[rows])
    np.testing.assert_allclose(est.evr[0], pca.explained_variance_ratio, atol=1e-12)
    pc1 = pca_scores(rb[rows], pca)[:, :1]
    np.testing.assert_allclose(est.s_tdbm[0], ols(xb[rows], pc1).coef, atol=1e-10)
    assert BEHAVIOR_KEYS[CAREFUL_INDEX] == "careful"


def test_bootstrap_chunks_do_not_change_the_draws():
    xb, rb, xa, ra, participant = _boot_inputs(2)
    stats = participant_stats(add_intercept(xb), rb, add_intercept(xa), ra, participant)
    whole = replicate_estimates(stats, resample_weights(stats.count.size, 50, 9))
    chunked = bootstrap_estimates(stats, 50, 9, chunk=7)
    # Same draws; only the matrix products' blocking differs (last-bit rounding).
    np.testing.assert_allclose(chunked.behavior, whole.behavior, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(chunked.evr, whole.evr, rtol=1e-12, atol=1e-14)
    weights = resample_weights(stats.count.size, 50, 9)
    assert (weights.sum(axis=1) == stats.count.size).all()


def test_percentile_interval_of_failed_replicates_is_nan_without_warning():
    from analysis.mapping.bootstrap import percentile_interval

    samples = np.stack([np.arange(101.0), np.full(101, np.nan)], axis=1)
    samples[::10, 0] = np.nan  # dropped replicates are ignored
    low, high = percentile_interval(samples, 0.9)
    kept = np.delete(np.arange(101.0), np.arange(0, 101, 10))
    assert low[0] == pytest.approx(np.percentile(kept, 5))
    assert high[0] == pytest.approx(np.percentile(kept, 95))
    assert np.isnan(low[1]) and np.isnan(high[1])
