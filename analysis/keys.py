"""The names of every quantity the product exchanges (DESIGN §4, §6, §10).

Code, database columns, API payloads and docs all use exactly these keys, in this order.
"""

from __future__ import annotations

__all__ = ["ATTENTION_KEYS", "BEHAVIOR_KEYS", "FEATURE_KEYS", "NEGATIVE_BEHAVIORS"]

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

#: The adjectives whose agreement marks an unsafe driver (paper §IV-D).
NEGATIVE_BEHAVIORS: frozenset[str] = frozenset({"aggressive", "reckless", "threatening"})
