"""``WS/rectification.json``: the rectification a workspace was made with, and re-opening its sequence.

``t2m rectify DATA --out WS`` (and ``t2m odometry`` / ``t2m run``) record the
rectifier with :func:`write_rectification`; later stages call
:func:`open_rectified` to re-open the sequence with the same maps, or
:func:`load_rectifier` for the rectifier alone. The record is
:meth:`StereoRectifier.to_dict <t2m.frontend.rectify.StereoRectifier.to_dict>`
as indented JSON (see ``docs/frontend-stereo.md``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from t2m.errors import InputError
from t2m.frontend.rectify import RectifiedSource, StereoRectifier
from t2m.io.sources import open_sequence
from t2m.io.workspace import Workspace, atomic_write_text

__all__ = ["RECTIFICATION_FILE", "rectification_path", "write_rectification", "read_rectification",
           "load_rectifier", "open_rectified"]

#: File name of the rectification record in a workspace.
RECTIFICATION_FILE = "rectification.json"


def rectification_path(ws: Workspace | str | Path) -> Path:
    """``WS/rectification.json`` of a :class:`~t2m.io.workspace.Workspace` or a folder path."""
    root = ws.root if isinstance(ws, Workspace) else Path(ws)  # (a Path has a .root too: "/")
    return root / RECTIFICATION_FILE


def write_rectification(ws: Workspace | str | Path, rectifier: StereoRectifier,
                        source: str | Path | None = None) -> Path:
    """Write ``WS/rectification.json`` atomically and return its path.

    Args:
        ws: a :class:`~t2m.io.workspace.Workspace` or a folder path.
        rectifier: the rectifier to record.
        source: the sequence path, so later stages can re-open it.
    """
    ws = ws if isinstance(ws, Workspace) else Workspace(ws)
    path = ws.path(RECTIFICATION_FILE)
    atomic_write_text(path, json.dumps(rectifier.to_dict(source), indent=2) + "\n")
    return path


def read_rectification(ws: Workspace | str | Path) -> dict[str, Any]:
    """The parsed ``WS/rectification.json``.

    Raises:
        InputError: the file is missing (the message says to run ``t2m rectify``
            first) or is not valid JSON.
    """
    path = rectification_path(ws)
    if not path.is_file():
        raise InputError(f"{path} not found: run `t2m rectify DATA --out {path.parent}` first")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc.__class__.__name__}); rerun `t2m rectify`") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object")
    return data


def load_rectifier(ws: Workspace | str | Path) -> StereoRectifier:
    """Rebuild the rectifier stored in ``WS/rectification.json`` (see :func:`read_rectification`).

    Raises:
        InputError: as :func:`read_rectification`, or a record that
            :meth:`StereoRectifier.from_dict` refuses (names the file).
    """
    return StereoRectifier.from_dict(read_rectification(ws), where=rectification_path(ws))


def open_rectified(ws: Workspace | str | Path) -> RectifiedSource:
    """Re-open the sequence of a workspace, rectified as ``t2m rectify`` recorded it.

    Reads ``WS/rectification.json``, opens its ``source`` at the recorded size
    (with the recorded calibration file, if it was not the folder's default),
    and checks that the sequence's calibration is still the recorded one.

    Raises:
        InputError: ``WS/rectification.json`` is missing (run ``t2m rectify``
            first), malformed, has no source, or the calibration changed since.
        SequenceError, CalibrationError: the sequence cannot be opened.
    """
    path = rectification_path(ws)
    data = read_rectification(ws)
    rect = StereoRectifier.from_dict(data, where=path)
    src_path = data.get("source")
    if not src_path:
        raise InputError(f"{path}: has no source sequence; rerun `t2m rectify DATA --out {path.parent}`")
    calib_file = (data.get("calibration") or {}).get("file")
    source = open_sequence(src_path, calibration=calib_file, size=rect.size)
    c, r = source.calibration, rect.calibration
    same = all(
        np.allclose(np.asarray(getattr(c, k)).reshape(-1), np.asarray(getattr(r, k)).reshape(-1), rtol=1e-9, atol=1e-12)
        if np.asarray(getattr(c, k)).size == np.asarray(getattr(r, k)).size
        else False
        for k in ("K_left", "K_right", "dist_left", "dist_right", "R", "T")
    )
    if not same:
        source.close()
        raise InputError(
            f"{path}: the calibration of {src_path} differs from the one recorded by `t2m rectify`; "
            f"rerun `t2m rectify {src_path} --out {path.parent}`"
        )
    return RectifiedSource(source, rect)
