"""The H.264 writer: what a browser needs (codec, yuv420p, constant rate, faststart), atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from clipfactory import decode, top_level_boxes

from renderer.encode import H264Writer


def moving_square(k: int, width: int = 160, height: int = 96) -> np.ndarray:
    image = np.full((height, width, 3), 90, np.uint8)
    image[40:56, 4 * k : 4 * k + 16] = (30, 30, 220)
    return image


def test_writer_output_is_h264_yuv420p_at_constant_rate(tmp_path: Path) -> None:
    path = tmp_path / "clip.mp4"
    with H264Writer(path, width=160, height=96, fps=30) as w:
        for k in range(30):
            w.write(moving_square(k))
    clip = decode(path)
    assert clip["codec"] == "h264" and clip["pix_fmt"] == "yuv420p"
    assert (clip["width"], clip["height"]) == (160, 96)
    assert clip["rate"] == 30.0
    assert len(clip["frames"]) == 30
    # Constant frame rate: frame k is shown at k / 30 s.
    assert np.allclose(clip["pts"], np.arange(30) / 30)
    # Colours survive: the square is red where it was drawn (frame 10: columns 40..55).
    frame = clip["frames"][10]
    b, g, r = (int(c) for c in frame[48, 48])
    assert r > 180 and g < 70 and b < 70
    assert abs(int(frame[10, 10, 0]) - 90) <= 3


def test_stream_is_constrained_baseline_with_bt601_limited_range_tags(tmp_path: Path) -> None:
    import av

    path = tmp_path / "clip.mp4"
    with H264Writer(path, width=160, height=96, fps=30) as w:
        for k in range(5):
            w.write(moving_square(k))
    with av.open(str(path)) as container:
        cc = container.streams.video[0].codec_context
        # The most widely decodable H.264 profile (every phone's hardware decoder has it).
        assert cc.profile == "Constrained Baseline"
        assert (cc.colorspace, cc.color_range) == (6, 1)  # SMPTE 170M (BT.601), limited


def test_moov_box_precedes_mdat(tmp_path: Path) -> None:
    path = tmp_path / "clip.mp4"
    with H264Writer(path, width=160, height=96, fps=30) as w:
        for k in range(10):
            w.write(moving_square(k))
    boxes = top_level_boxes(path)
    assert "moov" in boxes and "mdat" in boxes
    assert boxes.index("moov") < boxes.index("mdat")


def test_interrupted_write_leaves_no_file_and_keeps_the_old_one(tmp_path: Path) -> None:
    path = tmp_path / "clip.mp4"
    path.write_bytes(b"previous clip")
    with (
        pytest.raises(RuntimeError, match="interrupted"),
        H264Writer(path, width=160, height=96, fps=30) as w,
    ):
        for k in range(5):
            w.write(moving_square(k))
        raise RuntimeError("interrupted")
    assert path.read_bytes() == b"previous clip"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4"]


def test_new_file_appears_only_when_complete(tmp_path: Path) -> None:
    path = tmp_path / "clip.mp4"
    w = H264Writer(path, width=160, height=96, fps=30)
    w.write(moving_square(0))
    assert not path.exists()  # still being written, under a hidden temporary name
    w.close()
    assert path.is_file() and len(decode(path)["frames"]) == 1
    assert [p.name for p in tmp_path.iterdir()] == ["clip.mp4"]


def test_writer_rejects_bad_frames_and_sizes(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="even"):
        H264Writer(tmp_path / "a.mp4", width=161, height=96)
    with H264Writer(tmp_path / "b.mp4", width=160, height=96) as w:
        with pytest.raises(ValueError, match=r"uint8 of shape \(96, 160, 3\)"):
            w.write(np.zeros((96, 160), np.uint8))
        w.write(moving_square(0))
