"""Videos of rendered frames (``t2m render --video``), written atomically.

Frames are RGB uint8 (H, W, 3), all the same size (the first one's); the file is
encoded by OpenCV's FFmpeg backend into a temporary sibling and renamed over the
target on :meth:`VideoWriter.close`, so an interrupted render leaves no torn file.
The codec follows the extension (:data:`VIDEO_CODECS`): ``.webm`` is VP9, which
Chrome, Firefox and Safari play; ``.mp4`` is MPEG-4 part 2 (``mp4v``: ffmpeg, VLC,
QuickTime; browsers do not play it). OpenCV's FFmpeg prints one line about the
``VP90`` tag when it opens a WebM file and falls back to the container's own tag;
the stream is VP9 all the same.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from t2m.errors import InputError

__all__ = ["VideoWriter", "VIDEO_FOURCC", "VIDEO_CODECS"]

#: FourCC of each video extension.
VIDEO_CODECS = {".mp4": "mp4v", ".webm": "VP90"}
#: Codec of ``.mp4`` videos.
VIDEO_FOURCC = VIDEO_CODECS[".mp4"]


class VideoWriter:
    """Write RGB frames into ``path`` (``.mp4`` or ``.webm``) at ``fps`` frames per second."""

    def __init__(self, path: str | Path, fps: float = 10.0):
        self.path = Path(path)
        ext = self.path.suffix.lower()
        if ext not in VIDEO_CODECS:
            raise InputError(f"{self.path}: the video must be a .webm (VP9, for browsers) or .mp4 file")
        self.fourcc = VIDEO_CODECS[ext]
        if not fps > 0:
            raise InputError(f"{self.path}: fps must be positive, got {fps}")
        self.fps = float(fps)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.stem}.tmp{os.getpid()}{ext}")
        self._writer: cv2.VideoWriter | None = None
        self._size: tuple[int, int] | None = None
        self.frames = 0

    def write(self, rgb: np.ndarray) -> None:
        """Append one RGB uint8 (H, W, 3) frame."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise InputError(f"{self.path}: frames must be uint8 (H, W, 3), got {rgb.dtype} {rgb.shape}")
        size = (rgb.shape[1], rgb.shape[0])
        if self._writer is None:
            self._size = size
            self._writer = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter_fourcc(*self.fourcc), self.fps, size)
            if not self._writer.isOpened():
                raise InputError(f"{self.path}: OpenCV cannot encode {self.fourcc} video here")
        elif size != self._size:
            raise InputError(f"{self.path}: frame {self.frames} is {size[0]}x{size[1]}, the first "
                             f"{self._size[0]}x{self._size[1]}")
        self._writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        self.frames += 1

    def close(self, keep: bool = True) -> None:
        """Finish the file and move it into place (``keep`` False, or no frames: nothing is left)."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if keep and self.frames and self._tmp.is_file():
            os.replace(self._tmp, self.path)
        elif self._tmp.is_file():
            self._tmp.unlink()
