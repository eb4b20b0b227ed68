"""The balanced and adaptive (D-optimal) clip-assignment rules on small pools with known answers."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from analysis.mapping.assignment import (
    AdaptiveRule,
    choose_adaptive,
    choose_balanced,
    design_rows,
    greedy_d_optimal,
    information_matrix,
    log_det_information,
)
from analysis.mapping.errors import MappingError

TINY_PRIOR = 1e-6


def _rows(x: np.ndarray) -> np.ndarray:
    """Design rows [x…, 1] without scaling (the rule is affine-invariant)."""
    x = np.asarray(x, dtype=float).reshape(len(x), -1)
    return np.hstack([x, np.ones((x.shape[0], 1))])


def _greedy(design: np.ndarray, n: int, counts: np.ndarray | None = None) -> list[int]:
    counts = np.zeros(len(design)) if counts is None else counts
    return greedy_d_optimal(
        design,
        counts,
        n,
        candidates=np.ones(len(design), dtype=bool),
        prior_precision=TINY_PRIOR,
        tie_keys=np.linspace(0.9, 0.1, len(design)),
    ).tolist()


def test_greedy_d_optimal_picks_the_ends_of_a_line() -> None:
    # y = a + b x on x in [-1, 1]: the D-optimal 2-point design is {-1, 1}.
    x = np.array([-0.5, 1.0, 0.0, -1.0, 0.5])
    assert sorted(x[_greedy(_rows(x), 2)].tolist()) == [-1.0, 1.0]


def test_greedy_d_optimal_picks_the_corners_of_a_square() -> None:
    # First-order model in two factors on a 3×3 grid: the D-optimal 4-point design is the 2²
    # factorial, i.e. the four corners.
    grid = np.array(list(itertools.product([-1.0, 0.0, 1.0], repeat=2)))
    picked = grid[_greedy(_rows(grid), 4)]
    assert {tuple(p) for p in picked} == {(-1, -1), (-1, 1), (1, -1), (1, 1)}


def test_greedy_d_optimal_balances_an_end_that_already_has_ratings() -> None:
    x = np.array([-1.0, 0.0, 1.0])
    counts = np.array([10.0, 0.0, 0.0])  # the left end is well known already
    assert x[_greedy(_rows(x), 1, counts)].tolist() == [1.0]


def test_greedy_d_optimal_step_is_the_exhaustive_best_single_pick() -> None:
    rng = np.random.default_rng(3)
    design = _rows(rng.normal(size=(12, 3)))
    counts = rng.integers(0, 4, size=12).astype(float)
    best = max(
        range(12),
        key=lambda c: log_det_information(design, counts + np.eye(12)[c], TINY_PRIOR),
    )
    assert _greedy(design, 1, counts) == [best]


def test_greedy_d_optimal_rank_one_updates_equal_a_fresh_inverse() -> None:
    # Each pick sees M updated by the previous ones: the sequential result must equal picking
    # one at a time with the counts recomputed from scratch.
    rng = np.random.default_rng(5)
    design = _rows(rng.normal(size=(20, 2)))
    counts = np.zeros(20)
    one_by_one = []
    for _ in range(6):
        free = np.ones(20, dtype=bool)
        free[one_by_one] = False
        (pick,) = greedy_d_optimal(
            design,
            counts,
            1,
            candidates=free,
            prior_precision=TINY_PRIOR,
            tie_keys=np.linspace(0.9, 0.1, 20),
        )
        one_by_one.append(int(pick))
        counts[pick] += 1
    assert _greedy(design, 6) == one_by_one


def test_design_rows_are_affine_invariant_for_the_d_criterion() -> None:
    rng = np.random.default_rng(0)
    raw = rng.normal(size=(30, 2))
    counts = rng.integers(0, 5, size=30).astype(float)
    a = design_rows(raw, ("v_avg", "j_l"))
    b = design_rows(raw * [3.0, 0.01] + [100.0, -2.0], ("v_avg", "j_l"))
    # The pool's own percentile scaling removes any affine change of units exactly.
    np.testing.assert_allclose(a, b, atol=1e-12)
    assert information_matrix(a, counts, 1.0).shape == (3, 3)


def test_choose_adaptive_never_repeats_and_returns_n_clips() -> None:
    rng = np.random.default_rng(1)
    design = _rows(rng.normal(size=(25, 3)))
    loads = np.zeros(25)
    for p in range(30):
        chosen = choose_adaptive(design, loads, 10, AdaptiveRule(), np.random.default_rng(p))
        assert chosen.size == 10 and np.unique(chosen).size == 10
        loads[chosen] += 1


def test_choose_adaptive_serves_clips_below_the_minimum_first() -> None:
    rng = np.random.default_rng(2)
    design = _rows(rng.normal(size=(40, 3)))
    rule = AdaptiveRule(random_share=0.3, min_per_clip=2)
    loads = np.zeros(40)
    # 7 non-random picks per participant: 40 clips × 2 ratings need 12 participants at most.
    for p in range(12):
        loads[choose_adaptive(design, loads, 10, rule, np.random.default_rng(p))] += 1
    assert loads.min() >= 2


def test_choose_adaptive_random_share_reaches_clips_the_criterion_never_would() -> None:
    # A pool of two extreme clusters and a centre clip that D-optimality never wants: with
    # no minimum and no cap, only the random share can reach the centre.
    line = np.concatenate([np.full(10, -1.0), np.full(10, 1.0), [0.0]])
    design = _rows(line + np.linspace(-1e-3, 1e-3, 21))
    centre = 20
    free_rule = AdaptiveRule(random_share=0.0, min_per_clip=0, max_load_ratio=1e9)
    random_rule = AdaptiveRule(random_share=0.5, min_per_clip=0, max_load_ratio=1e9)
    seen = {"free": 0, "random": 0}
    for name, rule in (("free", free_rule), ("random", random_rule)):
        loads = np.zeros(21)
        for p in range(400):
            chosen = choose_adaptive(design, loads, 4, rule, np.random.default_rng(p))
            loads[chosen] += 1
            seen[name] += int(centre in chosen)
    assert seen["free"] == 0
    # 2 random clips of 21 per participant: P(centre) = 2/21 ≈ 0.095 → about 38 of 400.
    assert 20 <= seen["random"] <= 60


def test_choose_adaptive_caps_the_load_of_any_clip() -> None:
    rng = np.random.default_rng(4)
    design = _rows(rng.normal(size=(50, 3)))
    rule = AdaptiveRule(random_share=0.0, min_per_clip=0, max_load_ratio=2.0)
    loads = np.zeros(50)
    for p in range(100):
        loads[choose_adaptive(design, loads, 10, rule, np.random.default_rng(p))] += 1
        # A clip is skipped once above 2× the mean, so it can exceed the cap by one pick.
        assert loads.max() <= 2.0 * max(loads.mean(), 1.0) + 1


def test_choose_adaptive_is_reproducible_from_the_participant_seed() -> None:
    design = _rows(np.random.default_rng(6).normal(size=(30, 2)))
    loads = np.arange(30.0) % 3
    a = choose_adaptive(design, loads, 8, AdaptiveRule(), np.random.default_rng(42))
    b = choose_adaptive(design, loads, 8, AdaptiveRule(), np.random.default_rng(42))
    assert a.tolist() == b.tolist()


def test_choose_balanced_takes_the_lowest_loads() -> None:
    loads = np.array([3, 0, 2, 0, 1, 5, 0, 2], dtype=float)
    chosen = choose_balanced(loads, 4, np.random.default_rng(0))
    assert sorted(chosen.tolist()) == [1, 3, 4, 6]  # the three unrated clips, then load 1


def test_choose_balanced_breaks_ties_by_seed() -> None:
    loads = np.zeros(20)
    picks = {tuple(sorted(choose_balanced(loads, 5, np.random.default_rng(s)))) for s in range(20)}
    assert len(picks) > 10


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("random_share", 1.5),
        ("min_per_clip", -1),
        ("prior_precision", 0.0),
        ("max_load_ratio", 0.5),
    ],
)
def test_adaptive_rule_refuses_bad_settings(field: str, value: float) -> None:
    with pytest.raises(MappingError, match=field):
        AdaptiveRule(**{field: value})
