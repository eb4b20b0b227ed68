"""The questionnaire of paper §IV: wording, scale labels and their codes (DESIGN §6).

One place for the text, so the HTML pages, the JSON API and the docs cannot drift apart.
"""

from __future__ import annotations

from analysis.keys import ATTENTION_KEYS, BEHAVIOR_KEYS

__all__ = [
    "AGREEMENT_SCALE",
    "ATTENTION_PROMPTS",
    "ATTENTION_SCALE",
    "BEHAVIOR_PROMPTS",
    "attention_check_prompt",
    "label_of",
]

#: 7-point agreement, code −3…3 (paper §IV; "nor" where the paper's typesetting says "or").
AGREEMENT_SCALE: tuple[tuple[int, str], ...] = (
    (-3, "Strongly disagree"),
    (-2, "Disagree"),
    (-1, "Somewhat disagree"),
    (0, "Neither agree nor disagree"),
    (1, "Somewhat agree"),
    (2, "Agree"),
    (3, "Strongly agree"),
)

#: 5-point attention, code −2…2: the paper names −2 "not at all", 0 "a moderate amount" and
#: 2 "a lot"; the two steps between are the usual Likert amount labels.
ATTENTION_SCALE: tuple[tuple[int, str], ...] = (
    (-2, "Not at all"),
    (-1, "A little"),
    (0, "A moderate amount"),
    (1, "Quite a bit"),
    (2, "A lot"),
)

#: Paper Table I-b0..b5: agreement with "The driver of the red car is <adjective>."
BEHAVIOR_PROMPTS: dict[str, str] = {
    key: f"The driver of the red car is {key}." for key in BEHAVIOR_KEYS
}

#: Paper Table I-b6..b9: the rater imagines driving in each place relative to the red car.
ATTENTION_PROMPTS: dict[str, str] = {
    "following": "How much attention would you pay to the red car if you were driving "
    "behind it (following it)?",
    "preceding": "How much attention would you pay to the red car if you were driving "
    "in front of it (it follows you)?",
    "adjacent": "How much attention would you pay to the red car if you were driving next to it?",
    "far": "How much attention would you pay to the red car if you were far from it?",
}
assert tuple(ATTENTION_PROMPTS) == ATTENTION_KEYS


def label_of(value: int, scale: tuple[tuple[int, str], ...] = AGREEMENT_SCALE) -> str:
    return dict(scale)[value]


def attention_check_prompt(value: int) -> str:
    """The instructed-response item: one right answer, stated in the question itself."""
    return (
        "This question checks that you are reading carefully: please select "
        f"\u201c{label_of(value)}\u201d."
    )
