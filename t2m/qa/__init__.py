"""Open3D exports and their quality checks.

* :mod:`t2m.qa.pointcloud` — statistical outlier removal and the QA figures of
  a fused point cloud (``pointcloud.ply`` + ``qa.json``).
* :mod:`t2m.qa.mesh` — surface meshes: TSDF fusion of RGB-D frames (the
  pipeline's default) or screened Poisson on oriented points (``mesh.ply``).

See ``docs/exports.md``.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Callable

from t2m.errors import InputError


def atomic_o3d_write(path: str | Path, write: Callable[[str], bool]) -> Path:
    """Run an Open3D writer on a temporary sibling of ``path`` (same extension), then rename it over ``path``.

    Open3D picks the format from the extension and writes to a file name, so
    :func:`t2m.io.workspace.atomic_write` (a file object) does not fit; this is
    the same protocol for it.

    Args:
        path: the target file (its extension selects Open3D's format).
        write: ``write(tmp_name) -> bool`` (e.g. ``lambda p: o3d.io.write_point_cloud(p, pc)``).

    Raises:
        InputError: the writer reported failure or the folder is not writable;
            ``path`` is then untouched.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    except OSError as exc:
        raise InputError(f"{path}: cannot write ({exc.strerror or exc})") from None
    os.close(fd)
    try:
        if not write(tmp):
            raise InputError(f"{path}: Open3D could not write this file")
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path
