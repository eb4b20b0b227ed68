"""Clips of target vehicles rendered from track files, with their manifest.

What ``tdbm render`` does, without the printing: :func:`render_track_files` checks the options,
reads the files and renders (:func:`renderer.clips.render_clips`); the command shows the plan
and the progress through the callbacks and prints the :class:`RenderRun` it returns. OpenCV and
PyAV load inside the function, so importing this module costs nothing.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from analysis.errors import InputError

if TYPE_CHECKING:
    from analysis.tracks import Tracks
    from renderer.clips import ClipPlan

__all__ = ["RenderRun", "parse_size", "render_track_files"]

#: Clips the diverse choice makes when ``n`` is not given.
DEFAULT_DIVERSE_N = 12


@dataclass(frozen=True)
class RenderRun:
    """Where the manifest went, and how many clips were rendered or already present."""

    manifest: Path
    rendered: int
    skipped: int


def parse_size(text: str) -> tuple[int, int]:
    """``"960x540"`` -> (960, 540); both even and >= 16 (yuv420p)."""
    w, _, h = text.lower().partition("x")  # without the x h is "", not a number
    try:
        size = (int(w), int(h))
    except ValueError:
        raise InputError(
            f"--size must be WIDTHxHEIGHT in pixels (e.g. 960x540); got {text!r}"
        ) from None
    if min(size) < 16 or size[0] % 2 or size[1] % 2:
        raise InputError(f"--size: width and height must be even and >= 16 px; got {text!r}")
    return size


def _check_counts(workers: int | None, n: int | None, px_per_m: float | None) -> None:
    if workers is not None and workers < 1:
        raise InputError(f"--workers must be >= 1; got {workers}")
    if n is not None and n < 1:
        raise InputError(f"--n must be >= 1; got {n}")
    if px_per_m is not None and not px_per_m > 0:
        raise InputError(f"--px-per-m must be > 0 pixels per metre; got {px_per_m:g}")


def render_track_files(
    *,
    tracks: list[Path],
    out: Path,
    n: int | None,
    seconds: float,
    fps: int,
    size: str,
    select: str,
    workers: int | None,
    seed: int,
    format: str,  # noqa: A002 - the command's option name
    px_per_m: float | None,
    scheduler: str | None,
    on_plan: Callable[[ClipPlan], None] | None = None,
    on_progress: Callable[[int, int, str, bool], None] | None = None,
) -> RenderRun:
    """Render the clips of the chosen windows of every site of ``tracks`` into ``out``.

    ``on_plan`` sees the plan (the chosen windows and their spread) before any clip is
    rendered; ``on_progress`` (done, total, clip id, skipped) after each clip.
    """
    frame_size = parse_size(size)
    _check_counts(workers, n, px_per_m)
    # OpenCV and PyAV load here, not when any other command starts.
    from analysis.readers import read_tracks
    from renderer.clips import ClipsSettings, render_clips

    sites: list[Tracks] = []
    for path in tracks:
        sites.extend(read_tracks(path, format=format))
    counts = {"rendered": 0, "skipped": 0}

    def count(done: int, total: int, clip_id: str, skipped: bool) -> None:
        counts["skipped" if skipped else "rendered"] += 1
        if on_progress is not None:
            on_progress(done, total, clip_id, skipped)

    settings = ClipsSettings.of(
        n=(DEFAULT_DIVERSE_N if n is None else n) if select.strip() == "diverse" else n,
        seconds=seconds,
        fps=fps,
        size=frame_size,
        select=select,
        workers=workers,
        seed=seed,
        px_per_m=px_per_m,
        scheduler=scheduler,
    )
    manifest = render_clips(sites, out, settings, on_plan=on_plan, on_progress=count)
    return RenderRun(manifest=manifest, rendered=counts["rendered"], skipped=counts["skipped"])
