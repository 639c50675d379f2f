"""Atomic file writes and the workspace folder a run fills.

Every file t2m writes goes through :func:`atomic_write` : the content is
written to a temporary file in the same folder, flushed and fsynced, then
renamed over the target, so an interrupted run leaves either the old file or
the new one, never a torn one.
"""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
from pathlib import Path
from typing import IO, Callable, Iterator

import numpy as np

from t2m.errors import InputError


@contextlib.contextmanager
def _temp_sibling(path: Path, suffix: str = ".tmp") -> Iterator[tuple[int, str]]:
    """``(fd, name)`` of a new temporary file beside ``path``; renamed over ``path`` on success.

    The body must close ``fd`` (or hand it to ``os.fdopen``) and leave complete,
    fsynced content in the file; on any exception the temporary file is removed
    and ``path`` is untouched.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    try:
        yield fd, tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary sibling of ``path`` for writing; rename it over ``path`` on success.

    On an exception the temporary file is removed and ``path`` is untouched.

    Example:
        >>> with atomic_write("/tmp/t2m_example.txt", "w") as f:
        ...     _ = f.write("hello")
    """
    if mode not in ("w", "wb"):
        raise InputError(f"atomic_write: mode must be 'w' or 'wb', got {mode!r}")
    with _temp_sibling(Path(path)) as (fd, _):
        with os.fdopen(fd, mode, **({"encoding": "utf-8", "newline": "\n"} if mode == "w" else {})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())


def atomic_write_by_name(path: str | Path, write: Callable[[str], bool]) -> Path:
    """Run a writer that takes a file *name* (Open3D's) on a temporary sibling, then rename it over ``path``.

    The temporary name keeps ``path``'s extension, from which such writers pick
    the format.

    Args:
        path: the target file.
        write: ``write(tmp_name) -> bool`` (e.g. ``lambda p: o3d.io.write_point_cloud(p, pc)``).

    Raises:
        InputError: the writer reported failure or the folder is not writable;
            ``path`` is then untouched.
    """
    path = Path(path)
    try:
        with _temp_sibling(path, suffix=path.suffix) as (fd, tmp):
            os.close(fd)
            if not write(tmp):
                raise InputError(f"{path}: could not write this file")
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
    except OSError as exc:
        raise InputError(f"{path}: cannot write ({exc.strerror or exc})") from None
    return path


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_write(path, "w") as f:
        f.write(text)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_write(path, "wb") as f:
        f.write(data)


def atomic_save_npy(path: str | Path, array: np.ndarray) -> None:
    """``np.save`` to ``path`` atomically (``path`` should end in .npy)."""
    buf = io.BytesIO()
    np.save(buf, np.asarray(array), allow_pickle=False)
    atomic_write_bytes(path, buf.getvalue())


def atomic_save_npz(path: str | Path, **arrays: np.ndarray) -> None:
    """``np.savez_compressed`` to ``path`` atomically (``path`` should end in .npz)."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    atomic_write_bytes(path, buf.getvalue())


def atomic_write_image(path: str | Path, image: np.ndarray) -> None:
    """Encode an image with OpenCV by the extension of ``path`` and write it atomically.

    Args:
        image: (H, W) uint8/uint16 grey, or (H, W, 3) uint8 **RGB** (converted to BGR here).
    """
    import cv2

    path = Path(path)
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, enc = cv2.imencode(path.suffix or ".png", img)
    if not ok:
        raise InputError(f"{path}: OpenCV could not encode an image of shape {img.shape} dtype {img.dtype}")
    atomic_write_bytes(path, enc.tobytes())


class Workspace:
    """The output folder of a run (layout in DESIGN.md, "Workspace").

    Args:
        root: the folder; created when missing.
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if self.root.exists() and not self.root.is_dir():
            raise InputError(f"{self.root}: workspace path exists and is not a folder")
        self.root.mkdir(parents=True, exist_ok=True)

    def path(self, *parts: str) -> Path:
        """A path inside the workspace; parent folders are created."""
        p = self.root.joinpath(*parts)
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def frame_path(self, folder: str, index: int, ext: str) -> Path:
        """``WS/<folder>/NNNNNN.<ext>`` for frame ``index``."""
        return self.path(folder, f"{index:06d}.{ext.lstrip('.')}")
