"""The behaviour model against real perceived-risk ratings (RISEE), written to a folder.

What ``tdbm validate risee`` does, without the printing: :func:`validate_risee_into` runs the
validation (:func:`analysis.validation.validate_risee`) and writes its report, tables and
figure; the command prints the report's numbers. Details: docs/validation.md.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from analysis.errors import InputError

__all__ = ["parse_scenarios", "validate_risee_into"]


def parse_scenarios(text: str | None) -> list[int] | None:
    """``"1-40,55"`` -> [1, ..., 40, 55]; None or empty (every scenario) stays None."""
    if not text:
        return None
    out = []
    for part in text.split(","):
        lo, sep, hi = part.partition("-")
        try:
            out += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
        except ValueError:
            raise InputError(f"--scenarios: {part!r} is not N or N-M") from None
    return out


def validate_risee_into(
    data: Path,
    out: Path,
    *,
    scenarios: str | None,
    n_splits: int,
    n_boot: int,
    seed: int,
    method: str,
) -> dict[str, Any]:
    """Validate on the RISEE folder ``data`` and write ``out/report.json``,
    ``predictions.csv``, ``scenarios.csv``, ``same_vehicle_pairs.csv`` and ``validation.png``;
    return the report. ``scenarios`` is a subset as :func:`parse_scenarios` reads it."""
    from analysis.validation import ValidationSettings, validate_risee
    from analysis.validation.figures import validation_figure

    settings = ValidationSettings(n_splits=n_splits, n_boot=n_boot, seed=seed, method=method)
    result = validate_risee(data, scenarios=parse_scenarios(scenarios), settings=settings)
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(result.report, indent=1) + "\n")
    result.predictions.to_csv(out / "predictions.csv", index=False)
    result.table.to_csv(out / "scenarios.csv")
    result.pairs.to_csv(out / "same_vehicle_pairs.csv", index=False)
    (out / "validation.png").write_bytes(validation_figure(result.predictions, result.report))
    return dict(result.report)
