"""The questionnaire of paper §IV: wording, scale labels and their codes (DESIGN §6).

One place for the text, so the HTML pages, the JSON API and the docs cannot drift apart.
"""

from __future__ import annotations

from analysis.keys import ATTENTION_KEYS, ATTENTION_RANGE, BEHAVIOR_KEYS, BEHAVIOR_RANGE

__all__ = [
    "AGREEMENT_SCALE",
    "ATTENTION_PROMPTS",
    "ATTENTION_SCALE",
    "BEHAVIOR_PROMPTS",
    "attention_check_prompt",
    "label_of",
]


def _scale(bounds: tuple[int, int], labels: tuple[str, ...]) -> tuple[tuple[int, str], ...]:
    """(code, label) pairs: the codes are the scale's (analysis.keys), one label each."""
    low, high = bounds
    return tuple(zip(range(low, high + 1), labels, strict=True))


#: 7-point agreement, codes BEHAVIOR_RANGE = −3…3 (paper §IV; "nor" where the paper's
#: typesetting says "or").
AGREEMENT_SCALE: tuple[tuple[int, str], ...] = _scale(
    BEHAVIOR_RANGE,
    (
        "Strongly disagree",
        "Disagree",
        "Somewhat disagree",
        "Neither agree nor disagree",
        "Somewhat agree",
        "Agree",
        "Strongly agree",
    ),
)

#: 5-point attention, codes ATTENTION_RANGE = −2…2: the paper names −2 "not at all", 0 "a
#: moderate amount" and 2 "a lot"; the two steps between are the usual Likert amount labels.
ATTENTION_SCALE: tuple[tuple[int, str], ...] = _scale(
    ATTENTION_RANGE, ("Not at all", "A little", "A moderate amount", "Quite a bit", "A lot")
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
