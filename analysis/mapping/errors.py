"""The one exception of the mapping package, :class:`analysis.errors.MappingError`.

``MappingError`` (an ``InputError``, so a ``ValueError``) is raised when the inputs of a fit or a
prediction cannot give a well-defined model: a missing column, a rating out of range, too few
responses or clips for the number of parameters, a constant feature or target, an unknown
feature name. Its message names what was wrong and where; the REST layer answers it with a 422
(app.main.ERROR_STATUS). It is defined in :mod:`analysis.errors` with the rest of the tree.
"""

from __future__ import annotations

from analysis.errors import MappingError

__all__ = ["MappingError"]
