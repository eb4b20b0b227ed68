"""The names of every quantity the product exchanges (DESIGN §4, §6, §10).

Code, database columns, API payloads and docs all use exactly these keys, in this order.
"""

from __future__ import annotations

from analysis.errors import InputError

__all__ = [
    "ATTENTION_KEYS",
    "ATTENTION_RANGE",
    "BEHAVIOR_KEYS",
    "BEHAVIOR_RANGE",
    "DEFAULT_FEATURE_SET",
    "EXTENDED_KEYS",
    "FEATURE_KEYS",
    "FEATURE_SETS",
    "FEATURE_TRANSFORMS",
    "TRANSFORMS",
    "NEGATIVE_BEHAVIORS",
    "RATE_KEYS",
    "RATING_KEYS",
    "RATING_RANGES",
    "feature_keys",
]

#: Trajectory features f0..f9 (paper Table I).
FEATURE_KEYS: tuple[str, ...] = (
    "v_front",
    "v_back",
    "v_left",
    "v_right",
    "v_nei",
    "v_avg",
    "s_front",
    "j_l",
    "j_p",
    "s_center",
)

#: Features beyond the paper (docs/trajectory_core.md, "Extended features"): headway and
#: conflict measures the paper's ten lack, acceleration spread, rates per unit time of the
#: paper's count and integral features (so windows of different lengths compare), and two
#: closest-approach distances that the on-ramp merges of the RISEE data call for.
EXTENDED_KEYS: tuple[str, ...] = (
    "thw_mean",
    "thw_min",
    "thw_lt1",
    "ttc_min",
    "tet3",
    "acc_long_std",
    "hard_brake_rate",
    "lane_change_rate",
    "acc_lat_rms",
    "v_nei_rate",
    "s_center_rate",
    "s_front_min",
    "d_nei_min",
    "ttc2d_min",
    "tet2d3",
    "act_min",
    "drac_max",
    "brake_follower_rate",
)

#: Count rates (events per minute): one event in a short window makes a large rate, so fits
#: made with transforms shrink them toward the training median below a minimum window
#: (docs/mapping.md, "Short windows"). ``v_nei_rate`` and ``s_center_rate`` are time averages
#: of bounded integrands, not counts, and are left alone.
RATE_KEYS: tuple[str, ...] = ("hard_brake_rate", "lane_change_rate", "brake_follower_rate")

#: The transforms a feature may pass through before its percentile scaling.
TRANSFORMS: tuple[str, ...] = ("linear", "inverse", "log")

#: The transform of each feature before the p5-p95 scaling, wherever it enters a model
#: (docs/mapping.md, "Transforms"); keys not listed are ``linear``. Exports keep raw values.
#: ``inverse``: time to collision and headway, as perceived risk grows with 1/TTC and 1/THW
#: (looming, Lee 1976; Kondoh et al. 2008; Kiefer et al. 2005), and "no leader" is then 0.
#: ``log``: closest gaps and distances, whose metres matter less the larger they are.
#: The paper's ten stay linear (a fit on the paper set is the paper's method, and
#: ``paper-2018`` is applied as published).
FEATURE_TRANSFORMS: dict[str, str] = {
    "thw_mean": "inverse",
    "thw_min": "inverse",
    "ttc_min": "inverse",
    "ttc2d_min": "inverse",
    "act_min": "inverse",
    "s_front_min": "log",
    "d_nei_min": "log",
}

#: Named feature sets: ``paper`` (the default everywhere, and the set of ``paper-2018``) and
#: ``extended`` (the paper's ten first, in the same order, then :data:`EXTENDED_KEYS`).
FEATURE_SETS: dict[str, tuple[str, ...]] = {
    "paper": FEATURE_KEYS,
    "extended": FEATURE_KEYS + EXTENDED_KEYS,
}

DEFAULT_FEATURE_SET = "paper"


def feature_keys(feature_set: str) -> tuple[str, ...]:
    """The keys of a named feature set; a clear ``InputError`` for an unknown name."""
    try:
        return FEATURE_SETS[feature_set]
    except (KeyError, TypeError):
        raise InputError(
            f"`feature_set` must be one of {sorted(FEATURE_SETS)}; got {feature_set!r}"
        ) from None


#: Behaviours b0..b5, rated on a 7-point scale encoded -3..3.
BEHAVIOR_KEYS: tuple[str, ...] = (
    "aggressive",
    "reckless",
    "threatening",
    "careful",
    "cautious",
    "timid",
)

#: Attention b6..b9 (attention the rater would pay when *they* follow the target, precede it,
#: drive next to it, are far from it), rated on a 5-point scale encoded -2..2.
ATTENTION_KEYS: tuple[str, ...] = ("following", "preceding", "adjacent", "far")

#: The rating scales (DESIGN §6), inclusive bounds of the integer codes: behaviours on a
#: 7-point agreement scale coded -3..3 (Strongly disagree .. Strongly agree), attention on a
#: 5-point scale coded -2..2 (Not at all .. A lot). Centred codes, because the paper's
#: intercepts only make sense with them. The questionnaire's wording of each point is in
#: app.services.questions; the database's check constraints, the API's schemas, the fit's
#: input checks and the simulated raters all read these bounds.
BEHAVIOR_RANGE: tuple[int, int] = (-3, 3)
ATTENTION_RANGE: tuple[int, int] = (-2, 2)

#: The ten rated quantities in the survey's order: six behaviours, four attentions.
RATING_KEYS: tuple[str, ...] = (*BEHAVIOR_KEYS, *ATTENTION_KEYS)
#: Every rated key -> the (low, high) bounds of its scale, in :data:`RATING_KEYS` order.
RATING_RANGES: dict[str, tuple[int, int]] = {
    **{k: BEHAVIOR_RANGE for k in BEHAVIOR_KEYS},
    **{k: ATTENTION_RANGE for k in ATTENTION_KEYS},
}

#: The adjectives whose agreement marks an unsafe driver (paper §IV-D).
NEGATIVE_BEHAVIORS: frozenset[str] = frozenset({"aggressive", "reckless", "threatening"})
