"""Render a set of clips from trajectory files: plan, draw and encode in parallel, write a manifest.

``plan_clips`` decides *what* (candidate windows, selection, each clip's features over exactly
its window via :func:`analysis.features.compute_features`); ``render_clips`` does it: one worker
process per core renders whole clips (draw + encode of a clip is sequential, clips are
independent), each clip's MP4 and poster PNG are written atomically, clips already present are
skipped on a rerun with the same pixel settings, and ``DIR/manifest.json`` lists them all.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import multiprocessing
import os
import re
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd

from analysis.errors import InputError
from analysis.features import MissingLateralWarning, MissingLengthWarning, compute_features
from analysis.road import DEFAULT_VEHICLE_LENGTH, DEFAULT_VEHICLE_WIDTH
from analysis.tracks import Tracks
from renderer._version import __version__
from renderer.camera import Camera
from renderer.draw import Boxes, FramePainter, Style
from renderer.encode import EncoderSettings, H264Writer
from renderer.framing import study_px_per_m, target_anchor
from renderer.interpolate import interpolate_motion
from renderer.manifest import (
    MANIFEST_NAME,
    atomic_write_bytes,
    features_json,
    file_sha256,
    read_manifest,
    write_manifest,
)
from renderer.poses import row_poses
from renderer.road import RoadSection, road_from_tracks
from renderer.select import (
    STRATIFY_KEYS,
    SelectionError,
    candidate_windows,
    select_diverse,
    select_ids,
    window_frames,
)

__all__ = [
    "ClipJob",
    "ClipPlan",
    "ClipsSettings",
    "RenderSettings",
    "clip_anchor",
    "clip_frames",
    "clip_id_for",
    "parse_select",
    "plan_clips",
    "render_clip",
    "render_clips",
]


@dataclass(frozen=True)
class RenderSettings:
    """Everything that decides a clip's pixels (and so whether an existing clip can be kept).

    Parameters
    ----------
    seconds : float
        Clip length W [s]; a whole number of track frames.
    fps : int
        Video frame rate [Hz].
    width, height : int
        Frame size [px], even.
    px_per_m : float
        Scale of every clip [px/m]. :func:`render_clips` chooses it for the study with
        :func:`renderer.framing.study_px_per_m` unless given (20 px/m for the five-lane sample
        traffic at 540 px high: a 4.8 m car is 96 px, 0.5 m is 10 px, 48 m of road across
        960 px).
    lane_change_s : float
        Displayed lane-change duration for sources without lateral data [s].
    section_quantile : float
        See :func:`renderer.road.visible_section`.
    encoder, style
        x264 settings and colours.
    """

    seconds: float = 15.0
    fps: int = 30
    width: int = 960
    height: int = 540
    px_per_m: float = 20.0
    lane_change_s: float = 3.0
    section_quantile: float = 0.95
    encoder: EncoderSettings = field(default_factory=EncoderSettings)
    style: Style = field(default_factory=Style)

    def __post_init__(self) -> None:
        if not self.seconds > 0:
            raise InputError(f"`seconds` must be > 0 [s]; got {self.seconds}")
        if int(self.fps) != self.fps or self.fps < 1:
            raise InputError(f"`fps` must be a positive integer [Hz]; got {self.fps}")
        Camera(self.width, self.height, self.px_per_m)  # validates size and scale

    @property
    def n_out(self) -> int:
        """Output frames per clip."""
        return int(round(self.seconds * self.fps))

    def as_json(self) -> dict[str, Any]:
        return json.loads(json.dumps(asdict(self)))


@dataclass(frozen=True)
class ClipJob:
    """One clip to render: a window of one target in one site, and its features."""

    clip_id: str
    site: int
    vehicle_id: int
    start_frame: int
    end_frame: int
    features: dict[str, float | None]


@dataclass(frozen=True)
class ClipPlan:
    """What :func:`render_clips` will render.

    Attributes
    ----------
    jobs : list of ClipJob
    roads : list of RoadSection
        Per site (same order as the tracks).
    n_candidates : int
        Candidate windows considered.
    spread : DataFrame or None
        :func:`renderer.select.spread_table` of the choice (``diverse`` only).
    notes : list of str
        Things the user should know (e.g. a source without lateral data).
    """

    jobs: list[ClipJob]
    roads: list[RoadSection]
    n_candidates: int
    spread: pd.DataFrame | None
    notes: list[str] = field(default_factory=list)


def parse_select(select: str) -> tuple[str, list[int]]:
    """``"diverse"``, ``"all"`` or ``"ids:1,2,3"`` -> (kind, ids)."""
    text = select.strip()
    if text in ("diverse", "all"):
        return text, []
    if text.startswith("ids:"):
        parts = [p.strip() for p in text[4:].split(",") if p.strip()]
        try:
            ids = [int(p) for p in parts]
        except ValueError:
            ids = []
        if ids:
            return "ids", ids
    raise SelectionError(
        f"`--select` must be 'diverse', 'all' or 'ids:ID,ID,...' (integers); got {select!r}"
    )


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-.") or "tracks"


def clip_id_for(tracks: Tracks, vehicle_id: int, start_frame: int, end_frame: int) -> str:
    """``<source stem>[-<location>]-v<id>-f<start>-<end>``, e.g. ``sample_traffic-v12-f100-249``."""
    stem = Path(tracks.source).name.split(".")[0]
    site = _slug(stem) + (f"-{_slug(tracks.location)}" if tracks.location else "")
    return f"{site}-v{vehicle_id}-f{start_frame}-{end_frame}"


def _features(tracks: Tracks, windows: pd.DataFrame) -> pd.DataFrame:
    """Features over exactly ``windows``, joined back onto them by (vehicle, start, end)."""
    if len(windows) == 0:
        return windows.assign(**{k: [] for k in STRATIFY_KEYS})
    with warnings.catch_warnings():
        # No lateral data: j_l and s_center are NaN, which the manifest states as null and
        # plan_clips reports in its notes; the warning itself would repeat per call.
        warnings.simplefilter("ignore", MissingLateralWarning)
        warnings.simplefilter("ignore", MissingLengthWarning)  # also in the notes
        # The extended set, so a study can be fitted on either set (its first ten are the
        # paper's, computed exactly as the paper set computes them).
        feats = compute_features(
            tracks,
            windows=windows[["vehicle_id", "start_frame", "end_frame"]],
            feature_set="extended",
        )
    keys = ["vehicle_id", "start_frame", "end_frame"]
    return windows[keys].merge(feats, on=keys, how="left", validate="one_to_one")


def plan_clips(
    tracks_list: Sequence[Tracks],
    *,
    n: int | None = 12,
    select: str = "diverse",
    seed: int = 0,
    settings: RenderSettings | None = None,
) -> ClipPlan:
    """Candidate windows, the selection, and each chosen clip's features.

    Parameters
    ----------
    tracks_list : sequence of Tracks
        Sites (readers return one per road section); candidates pool all of them.
    n : int or None
        Clips for ``diverse`` (default 12); for ``all`` a cap (None = every candidate).
    select : str
        ``diverse``, ``all`` (every candidate window, non-overlapping per vehicle) or
        ``ids:1,2`` (the earliest candidate window of each listed vehicle).
    seed : int
        Seed of the diverse choice.
    settings : RenderSettings
    """
    settings = settings or RenderSettings()
    kind, ids = parse_select(select)
    if not tracks_list:
        raise SelectionError("no tracks given")
    roads = [road_from_tracks(t, section_quantile=settings.section_quantile) for t in tracks_list]
    for t in tracks_list:
        window_frames(settings.seconds, t.fps)  # W must be whole track frames at every site
    candidates = _candidates(tracks_list, roads, settings.seconds, kind)
    spread = None
    if kind == "diverse":
        chosen, spread = _choose_diverse(tracks_list, candidates, 12 if n is None else n, seed)
    elif kind == "all":
        chosen = candidates if n is None else candidates.iloc[:n]
    else:
        chosen = _choose_ids(tracks_list, candidates, ids)
    return ClipPlan(
        jobs=_unique_ids(_jobs(tracks_list, chosen, with_features=kind == "diverse")),
        roads=roads,
        n_candidates=len(candidates),
        spread=spread,
        notes=_notes(tracks_list),
    )


def _candidates(
    tracks_list: Sequence[Tracks], roads: list[RoadSection], seconds: float, kind: str
) -> pd.DataFrame:
    """Every site's candidate windows, with its ``site`` number; refuses none at all."""
    # Overlapping candidates (a third of W apart) give diverse more to choose from; 'all'
    # and 'ids' want whole, non-overlapping windows.
    stride = seconds / 3 if kind == "diverse" else seconds
    cands = []
    for site, (t, road) in enumerate(zip(tracks_list, roads, strict=True)):
        c = candidate_windows(t, road, seconds=seconds, stride_s=stride)
        cands.append(c.assign(site=site))
    candidates = pd.concat(cands, ignore_index=True)
    if len(candidates) == 0:
        raise SelectionError(
            f"no vehicle stays whole inside the recorded section for {seconds:g} s in "
            f"{', '.join(t.source for t in tracks_list)}; use a shorter --seconds"
        )
    return candidates


def _choose_diverse(
    tracks_list: Sequence[Tracks], candidates: pd.DataFrame, n_pick: int, seed: int
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The diverse choice of ``n_pick`` windows, with their features, and its spread."""
    with_features = pd.concat(
        [
            _features(tracks_list[s], g.drop(columns="site")).assign(site=s)
            for s, g in candidates.groupby("site", sort=True)
        ],
        ignore_index=True,
    )
    selection = select_diverse(with_features, n_pick, seed=seed, vehicle_key=("site", "vehicle_id"))
    # The chosen windows' features were computed with every candidate's: reuse them.
    keys = ["site", "vehicle_id", "start_frame", "end_frame"]
    chosen = selection.chosen[keys].merge(with_features, on=keys, how="left", validate="one_to_one")
    return chosen, selection.spread


def _choose_ids(
    tracks_list: Sequence[Tracks], candidates: pd.DataFrame, ids: list[int]
) -> pd.DataFrame:
    """The earliest candidate window of each listed vehicle, at whichever sites it is;
    refuses a vehicle no site has a window of."""
    parts = []
    for s, t in enumerate(tracks_list):
        site_cands = candidates[candidates["site"] == s]
        present = [v for v in ids if v in set(site_cands["vehicle_id"])]
        if present:
            parts.append(select_ids(site_cands, present, source=t.source).assign(site=s))
    found = set().union(*(set(p["vehicle_id"]) for p in parts)) if parts else set()
    missing = [v for v in ids if v not in found]
    if missing:
        select_ids(candidates.iloc[:0], missing, source=", ".join(t.source for t in tracks_list))
    return pd.concat(parts, ignore_index=True)


def _jobs(
    tracks_list: Sequence[Tracks], chosen: pd.DataFrame, *, with_features: bool
) -> list[ClipJob]:
    """One job per chosen window; its features computed here unless ``with_features``."""
    jobs = []
    for s, g in chosen.groupby("site", sort=False):
        t = tracks_list[int(s)]
        # The manifest's features: compute_features over exactly the clip windows (for
        # 'diverse' already done, over every candidate window).
        feats = g if with_features else _features(t, g.drop(columns="site"))
        for row in feats.to_dict("records"):
            vid, a, b = int(row["vehicle_id"]), int(row["start_frame"]), int(row["end_frame"])
            jobs.append(
                ClipJob(
                    clip_id=clip_id_for(t, vid, a, b),
                    site=int(s),
                    vehicle_id=vid,
                    start_frame=a,
                    end_frame=b,
                    features=features_json(row),
                )
            )
    return jobs


def _unique_ids(jobs: list[ClipJob]) -> list[ClipJob]:
    """``jobs`` with a clip id seen before suffixed by its site."""
    ids_seen: dict[str, int] = {}
    for i, job in enumerate(jobs):
        if job.clip_id in ids_seen:
            # Two sites whose files share a name (in different folders) and the same vehicle
            # and frames: keep every id unique by naming the site.
            jobs[i] = dataclasses.replace(job, clip_id=f"{job.clip_id}-s{job.site}")
        ids_seen[jobs[i].clip_id] = i
    return jobs


def _notes(tracks_list: Sequence[Tracks]) -> list[str]:
    """What the user should know about the sources: no lateral positions, no sizes."""
    return [
        f"{t.source}: no lateral positions; cars are drawn on lane centres and j_l, s_center "
        "are null"
        for t in tracks_list
        if not t.has_lateral
    ] + [
        f"{t.source}: no vehicle sizes; drawn as {DEFAULT_VEHICLE_LENGTH:g} m x "
        f"{DEFAULT_VEHICLE_WIDTH:g} m, and gaps (s_front) are front to front"
        for t in tracks_list
        if not t.has_size
    ]


@dataclass(frozen=True)
class _Task:
    """Everything a worker needs for one clip (small: only the rows of the clip's frames)."""

    clip_id: str
    video: Path
    poster: Path
    poses: dict[str, np.ndarray]
    road: RoadSection
    target: int
    start_frame: int
    fps_in: float
    settings: RenderSettings
    anchor: tuple[float, float]


def clip_anchor(
    poses: dict[str, np.ndarray] | pd.DataFrame,
    road: RoadSection,
    *,
    target: int,
    start_frame: int,
    end_frame: int,
    settings: RenderSettings,
) -> tuple[float, float]:
    """Pixel ``(u, v)`` of the target in every frame of its clip (:func:`target_anchor`)."""
    vid = np.asarray(poses["vehicle_id"])
    frame = np.asarray(poses["frame"])
    rows = (vid == target) & (frame >= start_frame) & (frame <= end_frame)
    if not rows.any():
        raise SelectionError(
            f"target {target} is not recorded in frames {start_frame}..{end_frame}"
        )
    return target_anchor(
        road,
        np.asarray(poses["cy"], dtype=np.float64)[rows],
        width=settings.width,
        height=settings.height,
        px_per_m=settings.px_per_m,
        target_width_m=float(np.max(np.asarray(poses["width"])[rows])),
    )


def clip_frames(
    poses: dict[str, np.ndarray],
    road: RoadSection,
    *,
    target: int,
    start_frame: int,
    fps_in: float,
    settings: RenderSettings,
    anchor: tuple[float, float] | None = None,
) -> Iterator[np.ndarray]:
    """The frames of one clip, in order, as BGR images (one buffer, overwritten each time).

    Parameters
    ----------
    poses : dict of ndarray
        :data:`renderer.poses.POSE_COLUMNS` of the rows around the clip (any superset).
    road : RoadSection
    target : int
        Vehicle id the camera follows, drawn red.
    start_frame : int
        Track frame of output frame 0.
    fps_in : float
        Track rate [Hz].
    settings : RenderSettings
    anchor : (float, float), optional
        Pixel the target is drawn at in every frame; by default :func:`clip_anchor` over the
        clip's track frames.
    """
    s = settings
    if anchor is None:
        n_track = int(round(s.seconds * fps_in))
        anchor = clip_anchor(
            poses,
            road,
            target=target,
            start_frame=start_frame,
            end_frame=start_frame + n_track - 1,
            settings=s,
        )
    motion = interpolate_motion(
        poses["vehicle_id"],
        poses["frame"],
        poses["cx"],
        poses["cy"],
        poses["heading"],
        poses["length"],
        poses["width"],
        start_frame=start_frame,
        n_out=s.n_out,
        fps_in=fps_in,
        fps_out=s.fps,
    )
    col = motion.index_of(target)
    if not motion.visible[:, col].all():
        raise SelectionError(f"target {target} is not recorded all along the clip")
    painter = FramePainter(road, Camera(s.width, s.height, s.px_per_m, anchor=anchor), s.style)
    image = np.empty((s.height, s.width, 3), np.uint8)
    # Frames are produced in order, one at a time (the encoder consumes them sequentially);
    # each frame's drawing is vectorised over its vehicles.
    for k in range(s.n_out):
        idx = np.flatnonzero(motion.visible[k])
        boxes = Boxes(
            motion.cx[k, idx],
            motion.cy[k, idx],
            motion.length[idx],
            motion.width[idx],
            motion.heading[k, idx],
        )
        tgt = int(np.searchsorted(idx, col))
        yield painter.draw(motion.cx[k, col], motion.cy[k, col], boxes, target=tgt, out=image)


def render_clip(task: _Task) -> str:
    """Draw and encode one clip, then write its poster (the first frame); returns its id."""
    s = task.settings
    frames = clip_frames(
        task.poses,
        task.road,
        target=task.target,
        start_frame=task.start_frame,
        fps_in=task.fps_in,
        settings=s,
        anchor=task.anchor,
    )
    poster = None
    with H264Writer(
        task.video, width=s.width, height=s.height, fps=s.fps, settings=s.encoder
    ) as writer:
        for image in frames:
            writer.write(image)
            if poster is None:
                poster = image.copy()
    assert poster is not None
    ok, png = cv2.imencode(".png", poster)
    if not ok:
        raise RuntimeError(f"{task.clip_id}: PNG encoding of the poster failed")
    atomic_write_bytes(task.poster, png.tobytes())
    return task.clip_id


def _render_on_dask(tasks: list[_Task], scheduler: str, finished: Callable[[str], None]) -> None:
    """Render ``tasks`` as Dask tasks on the cluster at ``scheduler``, reporting each finish."""
    from distributed import as_completed as dask_completed

    from analysis.cluster import dask_client

    with dask_client(scheduler) as client:
        # pure=False: two clips are never "the same computation" to Dask's cache.
        futures = client.map(render_clip, tasks, pure=False)
        for fut in dask_completed(futures):
            finished(fut.result())


def _road_json(road: RoadSection) -> dict[str, int | float | None]:
    """A road as JSON: an unbounded section edge (±inf) becomes null."""
    return {
        "lanes": road.lanes,
        "lane_width": road.lane_width,
        "x_start": road.x_start if np.isfinite(road.x_start) else None,
        "x_end": road.x_end if np.isfinite(road.x_end) else None,
    }


ProgressFn = Callable[[int, int, str, bool], None]


@dataclass(frozen=True)
class ClipsSettings:
    """Everything :func:`render_clips` is asked to do: which windows, their pixels, where.

    Parameters
    ----------
    n, select, seed
        See :func:`plan_clips` (``n`` None: every candidate window of the ``"all"`` rule).
    pixels : RenderSettings
        Clip length, frame rate, frame size, scale, encoder and style.
    study_scale : bool
        True (default): one scale for the whole study, chosen from its widest road
        (:func:`renderer.framing.study_px_per_m`), replacing ``pixels.px_per_m``; False:
        ``pixels.px_per_m`` as given.
    workers : int, optional
        Worker processes; the number of cores by default; 1 renders in this process.
    scheduler : str, optional
        Address of a ``dask.distributed`` scheduler, or ``"local"`` for a LocalCluster
        (DESIGN §9): clips are then rendered as Dask tasks on its workers instead of local
        processes (``workers`` is ignored). The workers must see the output folder at the
        same path (a shared filesystem).
    """

    n: int | None = 12
    select: str = "diverse"
    seed: int = 0
    pixels: RenderSettings = field(default_factory=RenderSettings)
    study_scale: bool = True
    workers: int | None = None
    scheduler: str | None = None

    @classmethod
    def of(
        cls,
        *,
        seconds: float = 15.0,
        fps: int = 30,
        size: tuple[int, int] = (960, 540),
        px_per_m: float | None = None,
        encoder: EncoderSettings | None = None,
        **rest: Any,
    ) -> ClipsSettings:
        """The settings from the command line's terms: ``size`` = (width, height) [px] and
        ``px_per_m`` None for the study's scale; ``rest`` are the other fields."""
        pixels = RenderSettings(
            seconds=float(seconds),
            fps=int(fps),
            width=int(size[0]),
            height=int(size[1]),
            encoder=encoder or EncoderSettings(),
        )
        if px_per_m is not None:
            pixels = dataclasses.replace(pixels, px_per_m=float(px_per_m))
        return cls(pixels=pixels, study_scale=px_per_m is None, **rest)


def render_clips(
    tracks_list: Sequence[Tracks],
    out_dir: str | os.PathLike[str],
    settings: ClipsSettings | None = None,
    *,
    on_plan: Callable[[ClipPlan], None] | None = None,
    on_progress: ProgressFn | None = None,
) -> Path:
    """Render clips of the selected windows into ``out_dir`` and write its manifest.

    Parameters
    ----------
    tracks_list : sequence of Tracks
        Sites to take windows from.
    out_dir : path
        Created if absent; clips ``<clip_id>.mp4`` / ``.png`` and ``manifest.json`` go there.
    settings : ClipsSettings, optional
        What to render and where (default ``ClipsSettings()``: 12 diverse 15-s clips at
        960 × 540, 30 fps, the study's scale, on every core).
    on_plan : callable, optional
        Called with the :class:`ClipPlan` before rendering (e.g. to print the spread).
    on_progress : callable, optional
        ``f(done, total, clip_id, skipped)`` after each clip.

    Returns
    -------
    Path
        ``out_dir/manifest.json``.
    """
    settings = settings if settings is not None else ClipsSettings()
    pixels = settings.pixels
    # Absolute: task paths must mean the same on Dask workers started elsewhere. Created
    # first, so an unusable folder fails before the planning work.
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    plan = plan_clips(
        tracks_list, n=settings.n, select=settings.select, seed=settings.seed, settings=pixels
    )
    if settings.study_scale:
        # One scale for the whole study, from its widest road (renderer/framing.py).
        pixels = dataclasses.replace(
            pixels,
            px_per_m=study_px_per_m(plan.roads, pixels.height, verge_m=pixels.style.verge_m),
        )
    if on_plan is not None:
        on_plan(plan)
    manifest_path = out / MANIFEST_NAME
    pixel_settings = {"version": __version__, **pixels.as_json()}
    previous = read_manifest(manifest_path)
    same_pixels = previous is None or (
        previous.get("renderer", {}).get("settings", {}).get("pixels") == pixel_settings
    )
    todo, skipped, anchors = _tasks(tracks_list, plan, out, pixels, keep_existing=same_pixels)
    _run_tasks(todo, skipped, len(plan.jobs), settings, on_progress)
    manifest = {
        "schema_version": 1,
        "created_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "renderer": {
            "version": __version__,
            "settings": {
                "seconds": pixels.seconds,
                "fps": pixels.fps,
                "width": pixels.width,
                "height": pixels.height,
                "px_per_m": pixels.px_per_m,
                "select": settings.select,
                "seed": int(settings.seed),
                "n": settings.n,
                "encoder": pixels.encoder.as_dict(),
                "lane_change_s": pixels.lane_change_s,
                "section_quantile": pixels.section_quantile,
                "roads": [_road_json(r) for r in plan.roads],
                "pixels": pixel_settings,
            },
        },
        "clips": _manifest_clips(tracks_list, plan, pixels, anchors),
    }
    return write_manifest(manifest_path, manifest)


def _tasks(
    tracks_list: Sequence[Tracks],
    plan: ClipPlan,
    out: Path,
    pixels: RenderSettings,
    *,
    keep_existing: bool,
) -> tuple[list[_Task], list[str], dict[str, tuple[float, float]]]:
    """The clips to render, those kept (both files present and ``keep_existing``), and every
    clip's target pixel."""
    poses = [
        row_poses(t, road, lane_change_s=pixels.lane_change_s)
        for t, road in zip(tracks_list, plan.roads, strict=True)
    ]
    todo: list[_Task] = []
    skipped: list[str] = []
    anchors: dict[str, tuple[float, float]] = {}
    for job in plan.jobs:
        video, poster = out / f"{job.clip_id}.mp4", out / f"{job.clip_id}.png"
        anchors[job.clip_id] = clip_anchor(
            poses[job.site],
            plan.roads[job.site],
            target=job.vehicle_id,
            start_frame=job.start_frame,
            end_frame=job.end_frame,
            settings=pixels,
        )
        if keep_existing and video.is_file() and poster.is_file():
            skipped.append(job.clip_id)
            continue
        site_poses = poses[job.site]
        n_track = window_frames(pixels.seconds, tracks_list[job.site].fps)
        frames = site_poses["frame"].to_numpy()
        rows = (frames >= job.start_frame) & (frames <= job.start_frame + n_track + 1)
        todo.append(
            _Task(
                clip_id=job.clip_id,
                video=video,
                poster=poster,
                poses={c: site_poses[c].to_numpy()[rows] for c in site_poses.columns},
                road=plan.roads[job.site],
                target=job.vehicle_id,
                start_frame=job.start_frame,
                fps_in=tracks_list[job.site].fps,
                settings=pixels,
                anchor=anchors[job.clip_id],
            )
        )
    return todo, skipped, anchors


def _run_tasks(
    todo: list[_Task],
    skipped: list[str],
    total: int,
    settings: ClipsSettings,
    on_progress: ProgressFn | None,
) -> None:
    """Render ``todo`` on Dask, in this process or in worker processes, reporting every clip
    (the ``skipped`` ones first)."""
    done = 0
    for clip_id in skipped:
        done += 1
        if on_progress is not None:
            on_progress(done, total, clip_id, True)

    def finished(clip_id: str) -> None:
        nonlocal done
        done += 1
        if on_progress is not None:
            on_progress(done, total, clip_id, False)

    workers, scheduler = settings.workers, settings.scheduler
    n_workers = max(1, min(workers or len(os.sched_getaffinity(0)), len(todo)))
    if scheduler is not None and todo:
        _render_on_dask(todo, scheduler, finished)
    elif n_workers == 1:
        for task in todo:
            finished(render_clip(task))
    else:
        # spawn: workers start clean (no inherited threads or open encoders from the parent).
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=n_workers, mp_context=ctx) as pool:
            futures = [pool.submit(render_clip, task) for task in todo]
            for fut in as_completed(futures):
                finished(fut.result())


def _manifest_clips(
    tracks_list: Sequence[Tracks],
    plan: ClipPlan,
    pixels: RenderSettings,
    anchors: dict[str, tuple[float, float]],
) -> list[dict[str, Any]]:
    """The manifest's entry of every planned clip."""
    hashes = {t.source: file_sha256(Path(t.source)) for t in tracks_list}
    clips = []
    for job in plan.jobs:
        t = tracks_list[job.site]
        clips.append(
            {
                "clip_id": job.clip_id,
                "video": f"{job.clip_id}.mp4",
                "poster": f"{job.clip_id}.png",
                "source": Path(t.source).name,
                "source_sha256": hashes[t.source],
                "location": t.location,
                "vehicle_id": job.vehicle_id,
                "start_frame": job.start_frame,
                "end_frame": job.end_frame,
                "fps": pixels.fps,
                "width": pixels.width,
                "height": pixels.height,
                "duration_s": pixels.n_out / pixels.fps,
                "target_px": list(anchors[job.clip_id]),
                "features": job.features,
            }
        )
    return clips
