"""The one exception of the mapping package.

``MappingError`` (a ``ValueError``) is raised when the inputs of a fit or a prediction cannot give
a well-defined model: a missing column, a rating out of range, too few responses or clips for the
number of parameters, a constant feature or target, an unknown feature name. Its message names
what was wrong and where; the REST layer turns it into a 422.
"""

from __future__ import annotations

__all__ = ["MappingError"]


class MappingError(ValueError):
    """Raised when responses, clip features or parameters cannot give a well-defined mapping."""
