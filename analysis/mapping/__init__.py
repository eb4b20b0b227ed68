"""TDBM mapping (paper §IV, DESIGN §6): from survey ratings and clip features to the model.

Public API::

    from analysis.mapping import Fit, FitParams, MappingError, fit_tdbm, paper_2018, predict

``fit_tdbm(responses, clip_features, params)`` runs every step of DESIGN §6 and returns a
:class:`Fit`; ``paper_2018()`` is the published model in the same record; ``predict(fit,
features)`` applies either to raw features. The pure steps live in their own modules
(:mod:`.scaling`, :mod:`.lasso`, :mod:`.regression`, :mod:`.pca`, :mod:`.labels`,
:mod:`.bootstrap`, :mod:`.reliability`).
"""

from __future__ import annotations

from analysis.mapping.errors import MappingError
from analysis.mapping.fit import fit_tdbm
from analysis.mapping.model import Prediction, paper_2018, predict, rebase
from analysis.mapping.record import Fit, FitParams, LinearMap

__all__ = [
    "Fit",
    "FitParams",
    "LinearMap",
    "MappingError",
    "Prediction",
    "fit_tdbm",
    "paper_2018",
    "predict",
    "rebase",
]
