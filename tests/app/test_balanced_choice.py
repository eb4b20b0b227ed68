"""The production balanced rule (``app.services.assignment.balanced_choice``) gives exactly the
clips and the order it gave before it was made a wrapper over
``analysis.mapping.assignment.choose_balanced``: the outputs below were recorded from the
earlier pure-Python implementation, on fixed small cases and on 2,000 seeded random ones."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator

import numpy as np
import pytest

from app.services.assignment import balanced_choice

#: sha256 over the JSON of every output of :func:`_random_cases`, one per line, as the
#: pure-Python rule (sorted ids, ``sorted`` by (load, random key), then a permutation) gave them.
RECORDED_DIGEST = "7a7d6ff3f392a707bf53bcce5c3a6581bc421b2fe423427caf33be8c237922e8"


def _random_cases() -> Iterator[tuple[dict[str, int], int, int]]:
    """2,000 (loads, n, seed): 0–39 clips with unsorted ids, loads with many ties, n from 0 to
    14 (often more than the clips there are)."""
    gen = np.random.default_rng(20180)
    for _ in range(2000):
        n_clips = int(gen.integers(0, 40))
        hi = int(gen.integers(1, 6))
        ids = [f"c{int(i):04d}" for i in gen.choice(10000, size=n_clips, replace=False)]
        loads = {c: int(gen.integers(0, hi)) for c in ids}
        n = int(gen.integers(0, 15))
        seed = int(gen.integers(0, 2**63))
        yield loads, n, seed


@pytest.mark.parametrize(
    ("loads", "n", "seed", "expected"),
    [
        ({"a": 1, "b": 0, "c": 0, "d": 2, "e": 0}, 3, 7, ["b", "c", "e"]),
        ({"x": 0, "y": 0}, 5, 1, ["x", "y"]),
        (
            {f"clip-{i:02d}": i % 3 for i in range(12)},
            6,
            42,
            ["clip-10", "clip-09", "clip-04", "clip-06", "clip-00", "clip-03"],
        ),
    ],
)
def test_balanced_choice_known_outputs(
    loads: dict[str, int], n: int, seed: int, expected: list[str]
) -> None:
    assert balanced_choice(loads, n, np.random.default_rng(seed)) == expected


def test_balanced_choice_matches_the_recorded_outputs_on_random_cases() -> None:
    digest = hashlib.sha256()
    for loads, n, seed in _random_cases():
        chosen = balanced_choice(loads, n, np.random.default_rng(seed))
        assert len(chosen) == len(set(chosen)) == min(n, len(loads))
        digest.update(json.dumps(chosen).encode())
        digest.update(b"\n")
    assert digest.hexdigest() == RECORDED_DIGEST


def test_balanced_choice_does_not_depend_on_the_order_of_the_loads() -> None:
    loads = {f"k{i}": i % 2 for i in range(9)}
    shuffled = dict(reversed(list(loads.items())))
    assert balanced_choice(loads, 4, np.random.default_rng(3)) == balanced_choice(
        shuffled, 4, np.random.default_rng(3)
    )
