"""External validation of the behaviour model on real human ratings (docs/validation.md).

:func:`validate_risee` runs the RISEE check: scenario features of the ego and the most
interacting actor, grouped cross-validation over scenarios that share a physical vehicle,
the paper's and the extended features against the authors' indicators and a zero-shot score.
"""

from analysis.validation.risee import (
    MODELS,
    TARGET_R,
    ValidationResult,
    ValidationSettings,
    validate_risee,
)

__all__ = ["MODELS", "TARGET_R", "ValidationResult", "ValidationSettings", "validate_risee"]
