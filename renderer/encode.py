"""H.264 MP4 writer that every browser plays, written atomically.

PyAV's libx264 encoder, because OpenCV's pip build cannot write H.264. The file is what
browsers (phones included) need: H.264 in MP4, ``yuv420p``, constant frame rate (frame ``k`` has
pts ``k`` in a ``1/fps`` time base), ``moov`` before ``mdat`` (``movflags=+faststart``, so
playback starts before the download ends), and BT.601 limited-range colour tags matching the
conversion OpenCV does (``COLOR_BGR2YUV_I420``), so colours are not shifted by the player.

Atomic: frames go to a hidden temporary file beside the target; only :meth:`H264Writer.close`
after the last frame renames it into place. An exception (or an interrupted process) leaves no
file under the target name, so a rerun that skips existing clips never skips a broken one.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from types import TracebackType

import av
import cv2
import numpy as np

from analysis.errors import InputError

__all__ = ["EncoderSettings", "H264Writer", "temporary_path"]

# libavutil enum values (AVColorSpace / AVColorPrimaries / AVColorTransferCharacteristic /
# AVColorRange): SMPTE 170M = BT.601 525-line; range 1 = MPEG (limited, 16-235).
_SMPTE170M = 6
_RANGE_MPEG = 1


@dataclass(frozen=True)
class EncoderSettings:
    """x264 settings; defaults chosen for flat synthetic graphics at one core per clip.

    Parameters
    ----------
    crf : int
        Constant rate factor (lower = better); 23 is x264's default quality.
    preset : str
        x264 speed preset; ``ultrafast`` measured ~2x faster than ``superfast`` on these frames,
        and flat colours compress well anyway (a 15 s 960x540 clip is 0.2-0.7 MB).
    tune : str or None
        None: ``tune=animation`` measured 15-25 % slower at ``ultrafast`` for the same size, and
        ``ultrafast`` turns off the tools it would tune.
    threads : int
        Encoder threads; 1 so that one worker process uses one core (parallelism comes from
        rendering several clips at once).
    """

    crf: int = 23
    preset: str = "ultrafast"
    tune: str | None = None
    threads: int = 1

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def temporary_path(path: Path) -> Path:
    """Hidden sibling of ``path`` that a write goes to before the rename (same filesystem)."""
    return path.with_name(f".{path.name}.{os.getpid()}.part")


class H264Writer:
    """Write BGR frames to an H.264 MP4 file.

    Use as a context manager; leaving the block normally finishes and renames the file,
    leaving it by an exception deletes the partial file::

        with H264Writer(path, width=960, height=540, fps=30) as w:
            for image in frames:
                w.write(image)

    Parameters
    ----------
    path : Path
        Final ``.mp4`` path; its folder must exist.
    width, height : int
        Frame size [px], both even (yuv420p halves chroma in both directions).
    fps : int
        Constant frame rate [Hz].
    settings : EncoderSettings, optional
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        width: int,
        height: int,
        fps: int = 30,
        settings: EncoderSettings | None = None,
    ) -> None:
        if width % 2 or height % 2 or width < 16 or height < 16:
            raise InputError(f"frame size must be even and >= 16 px; got {width}x{height}")
        if int(fps) != fps or fps < 1:
            raise InputError(f"`fps` must be a positive integer [Hz]; got {fps}")
        self.path = Path(path)
        self.width, self.height, self.fps = int(width), int(height), int(fps)
        self.settings = settings or EncoderSettings()
        self.frames_written = 0
        self._tmp = temporary_path(self.path)
        self._container = av.open(
            str(self._tmp), mode="w", format="mp4", options={"movflags": "+faststart"}
        )
        try:
            stream = self._container.add_stream("libx264", rate=self.fps)
            stream.width, stream.height = self.width, self.height
            stream.pix_fmt = "yuv420p"
            opts: dict[str, object] = {
                "crf": str(self.settings.crf),
                "preset": self.settings.preset,
            }
            if self.settings.tune:
                opts["tune"] = self.settings.tune
            stream.options = opts
            cc = stream.codec_context
            cc.thread_count = self.settings.threads
            cc.colorspace = _SMPTE170M
            cc.color_primaries = _SMPTE170M
            cc.color_trc = _SMPTE170M
            cc.color_range = _RANGE_MPEG
            self._stream = stream
        except Exception:
            self._discard()
            raise

    def write(self, image: np.ndarray) -> None:
        """Append one frame: a BGR uint8 image of shape (height, width, 3)."""
        if image.shape != (self.height, self.width, 3) or image.dtype != np.uint8:
            raise InputError(
                f"frame must be uint8 of shape ({self.height}, {self.width}, 3); "
                f"got {image.dtype} {image.shape}"
            )
        # OpenCV's SIMD BGR->I420 is ~10x faster than swscale's bgr24 reformat here.
        yuv = np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2YUV_I420), dtype=np.uint8)
        frame = av.VideoFrame.from_ndarray(yuv, format="yuv420p")
        frame.pts = self.frames_written
        self._container.mux(self._stream.encode(frame))
        self.frames_written += 1

    def close(self) -> Path:
        """Flush the encoder, finish the file and move it to :attr:`path`."""
        if self.frames_written == 0:
            self._discard()
            raise InputError(f"{self.path}: no frames were written")
        try:
            self._container.mux(self._stream.encode(None))
            self._container.close()
        except Exception:
            self._discard()
            raise
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Drop the partial file; :attr:`path` is left untouched."""
        self._discard()

    def _discard(self) -> None:
        # Closing a half-written container may itself fail; the file is deleted either way.
        with contextlib.suppress(Exception):
            self._container.close()
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> H264Writer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
