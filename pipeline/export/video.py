"""``turntable.mp4`` beside ``turntable.gif``: the same frames as an H.264 video.

Encoded with imageio's ffmpeg plugin (the ``imageio-ffmpeg`` wheel ships its own ffmpeg binary, so no
system ffmpeg is needed). Frames are padded with white to a multiple of 16 pixels (H.264 / yuv420p
macroblocks) rather than resized.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from PIL import Image, ImageSequence

from ..errors import OutputError
from ..geometry.frame import Frame
from ..io.atomic import atomic_write_bytes
from .context import ExportContext

__all__ = ["gif_frames", "write_mp4", "write_turntable_mp4"]

_BLOCK = 16


def gif_frames(path: str | Path) -> tuple[list[np.ndarray], float]:
    """The RGB frames (H, W, 3) uint8 of a GIF and its frame rate (frames per second)."""
    im = Image.open(path)
    frames = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]
    ms = float(im.info.get("duration") or 80)
    return frames, 1000.0 / max(ms, 1.0)


def _pad(frame: np.ndarray) -> np.ndarray:
    h, w = frame.shape[:2]
    H, W = -(-h // _BLOCK) * _BLOCK, -(-w // _BLOCK) * _BLOCK
    if (H, W) == (h, w):
        return frame
    out = np.full((H, W, 3), 255, dtype=np.uint8)
    out[:h, :w] = frame
    return out


def write_mp4(path: str | Path, frames: Sequence[np.ndarray], fps: float) -> None:
    """Encode RGB frames (H, W, 3) uint8 as an H.264 MP4 (written atomically)."""
    import imageio.v2 as imageio

    if not frames:
        raise ValueError("no frames for the video")
    try:
        import imageio_ffmpeg  # noqa: F401  (the ffmpeg binary imageio's plugin runs)
    except ImportError:
        raise OutputError("turntable.mp4 needs the imageio-ffmpeg package (make setup installs it)") from None
    with tempfile.TemporaryDirectory(prefix="wir3d_mp4_") as tmp:
        out = Path(tmp) / "video.mp4"
        writer = imageio.get_writer(str(out), format="FFMPEG", fps=float(fps), codec="libx264",
                                    pixelformat="yuv420p", macro_block_size=_BLOCK, quality=8,
                                    ffmpeg_log_level="error")
        try:
            for f in frames:
                writer.append_data(_pad(np.ascontiguousarray(f[..., :3], dtype=np.uint8)))
        finally:
            writer.close()
        atomic_write_bytes(path, out.read_bytes())


def write_turntable_mp4(curves: torch.Tensor, stages: Sequence[int], frame: Frame, out_dir: Path,
                        context: ExportContext | None = None) -> Path | None:
    """The exporter: ``turntable.mp4`` from the ``turntable.gif`` already in ``out_dir`` (None without one)."""
    gif = Path(out_dir) / "turntable.gif"
    if not gif.is_file():
        from ..errors import warn

        warn(f"no turntable.gif in {out_dir}: turntable.mp4 not written")
        return None
    frames, fps = gif_frames(gif)
    path = Path(out_dir) / "turntable.mp4"
    write_mp4(path, frames, fps)
    return path
