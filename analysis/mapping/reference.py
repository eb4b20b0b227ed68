"""Regenerate the reference scaling of the built-in ``paper-2018`` model.

The paper does not publish the p5/p95 it scaled its features with, so the built-in model uses
percentiles from a stated reference set: the project's sample traffic
(``analysis/data/sample_traffic.txt.gz``) cut into windows of the clip length (15 s), each
window's ten features computed by :func:`analysis.features.compute_features`. Every window
counts once, exactly as every rated clip counts once in a fit (:mod:`.scaling`).

Run ``python -m analysis.mapping.reference [TRACKS] [--window 15] [--out PATH]``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from analysis.keys import FEATURE_KEYS
from analysis.mapping.model import PAPER_SCALING_PATH
from analysis.mapping.scaling import percentile_scaling

__all__ = ["DEFAULT_REFERENCE_TRACKS", "reference_scaling_payload", "write_reference_scaling"]

DEFAULT_REFERENCE_TRACKS = Path(__file__).resolve().parents[1] / "data" / "sample_traffic.txt.gz"


def reference_scaling_payload(tracks_path: Path, *, window_s: float = 15.0) -> dict[str, object]:
    """Scaling file content computed from a trajectory file.

    Parameters
    ----------
    tracks_path : Path
        Any file :func:`analysis.readers.read_tracks` reads.
    window_s : float
        Window length [s]; the clip length, so the reference describes what raters see.
    """
    # Imported here: the trajectory core is only needed to regenerate, not to load the model.
    from analysis.features import compute_features
    from analysis.readers import read_tracks

    frames = [compute_features(t, window_s=window_s) for t in read_tracks(tracks_path)]
    values = np.concatenate([f.loc[:, list(FEATURE_KEYS)].to_numpy(float) for f in frames])
    scaling = percentile_scaling(values, FEATURE_KEYS)
    digest = hashlib.sha256(Path(tracks_path).read_bytes()).hexdigest()
    return {
        "reference": {
            "status": "computed",
            "source": Path(tracks_path).name,
            "source_sha256": digest,
            "window_s": window_s,
            "n_windows": int(values.shape[0]),
            "n_defined": {
                k: int(np.isfinite(values[:, j]).sum()) for j, k in enumerate(FEATURE_KEYS)
            },
            "features": "analysis.features.compute_features(tracks, window_s=window_s), "
            "default FeatureParams",
            "generated_by": "python -m analysis.mapping.reference",
            "generated_at": datetime.now(UTC).isoformat(timespec="seconds"),
        },
        "scaling": {k: s.to_dict() for k, s in scaling.items()},
    }


def write_reference_scaling(
    tracks_path: Path = DEFAULT_REFERENCE_TRACKS,
    *,
    out: Path = PAPER_SCALING_PATH,
    window_s: float = 15.0,
) -> Path:
    """Compute the reference scaling and write it as JSON to ``out``; returns ``out``."""
    payload = reference_scaling_payload(tracks_path, window_s=window_s)
    out.write_text(json.dumps(payload, indent=2) + "\n")
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tracks", nargs="?", type=Path, default=DEFAULT_REFERENCE_TRACKS)
    parser.add_argument("--window", type=float, default=15.0, help="window length [s]")
    parser.add_argument("--out", type=Path, default=PAPER_SCALING_PATH)
    args = parser.parse_args(argv)
    path = write_reference_scaling(args.tracks, out=args.out, window_s=args.window)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
