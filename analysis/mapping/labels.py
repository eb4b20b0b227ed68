"""Labels of responses for the PCA figure (paper §IV-D, Fig. 6; DESIGN §6.8).

A response is labelled with its highest-rated behaviour if that rating is at least 1
("Somewhat agree"). It is ``"undefined"`` if no behaviour reaches 1, or if the top rating is
shared by a negative adjective (aggressive, reckless, threatening) and a positive one (careful,
cautious, timid). A tie among adjectives of the same sign takes the first in ``BEHAVIOR_KEYS``
order (the paper does not say; they mean the same thing for the figure).
"""

from __future__ import annotations

import numpy as np

from analysis.keys import BEHAVIOR_KEYS, NEGATIVE_BEHAVIORS

__all__ = ["UNDEFINED", "pca_labels"]

UNDEFINED = "undefined"

_NEGATIVE = np.array([k in NEGATIVE_BEHAVIORS for k in BEHAVIOR_KEYS])


def pca_labels(ratings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Label and strength of each response.

    Parameters
    ----------
    ratings : ndarray of shape (n, 6)
        Behaviour ratings in ``BEHAVIOR_KEYS`` order, integers -3..3.

    Returns
    -------
    labels : ndarray of str, shape (n,)
        A behaviour key or ``"undefined"``.
    strength : ndarray of int, shape (n,)
        The top rating (1 somewhat, 2 agree, 3 strongly agree) where labelled, else 0.
    """
    r = np.asarray(ratings)
    top = r.max(axis=1)
    at_top = r == top[:, None]
    mixed = (at_top & _NEGATIVE).any(axis=1) & (at_top & ~_NEGATIVE).any(axis=1)
    undefined = (top < 1) | mixed
    names = np.array(BEHAVIOR_KEYS + (UNDEFINED,))
    first = np.argmax(at_top, axis=1)
    labels = names[np.where(undefined, len(BEHAVIOR_KEYS), first)]
    strength = np.where(undefined, 0, top).astype(int)
    return labels, strength
