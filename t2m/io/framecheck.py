"""Check every frame of a sequence before a run: image headers (cheap) or a full decode (``t2m info --deep``).

:func:`open_sequence <t2m.io.sources.open_sequence>` reads only the first frame; a
right view of another size, a zero-byte PNG at frame 4 or a video corrupt in the
middle would otherwise fail hours into a run. Every problem is a
:class:`~t2m.errors.SequenceError` naming the file and the frame.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from t2m.errors import SequenceError


def image_size(path: str | Path) -> tuple[int, int]:
    """(width, height) from an image file's header (PNG, JPEG, TIFF, BMP, ...), without decoding the pixels."""
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    if p.is_file() and p.stat().st_size == 0:
        raise SequenceError(f"{p}: empty file (0 bytes)")
    try:
        with Image.open(p) as img:
            return int(img.size[0]), int(img.size[1])
    except FileNotFoundError:
        raise SequenceError(f"{p}: image not found") from None
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
        raise SequenceError(f"{p}: unreadable or corrupt image header ({exc.__class__.__name__})") from None


def check_headers(source: Any) -> int:
    """Every frame's image headers (and masks') against the first frame's size; returns the files checked.

    A video has no per-frame header: its first and last frames are decoded instead
    (the container's frame count must be honest). ``--deep`` (:func:`check_decode`) decodes all.
    """
    paths = getattr(source, "frame_paths", None)
    if paths is None:  # a video
        n = len(source)
        for i in sorted({0, n - 1}):
            source.frame(i)
        return len({0, n - 1})
    w, h = source.native_size
    checked = 0
    for i, pair in enumerate(paths):
        for side, p in zip(("left", "right"), pair):
            size = image_size(p)
            if size != (w, h):
                raise SequenceError(f"{p}: frame {i}'s {side} view is {size[0]}x{size[1]}, expected {w}x{h} "
                                    "like frame 0's left view")
            checked += 1
    for i, p in enumerate(getattr(source, "_mask_paths", None) or []):
        size = image_size(p)
        if size != (w, h):
            raise SequenceError(f"{p}: frame {i}'s mask is {size[0]}x{size[1]}, expected {w}x{h}")
        checked += 1
    return checked


def check_decode(source: Any) -> int:
    """Decode every frame (views and mask) in order; returns the frames read."""
    for i in range(len(source)):
        try:
            source.frame(i)
        except SequenceError:
            raise
        except (OSError, ValueError) as exc:
            raise SequenceError(f"{source.path}: frame {i} cannot be read ({exc.__class__.__name__})") from None
    return len(source)
