"""``WS/rectification.json``: the rectification a workspace was made with, and re-opening its sequence.

``t2m rectify DATA --out WS`` (and ``t2m odometry`` / ``t2m run``) record the
rectifier with :func:`write_rectification`; later stages call
:func:`open_rectified` to re-open the sequence with the same maps, or
:func:`load_rectifier` for the rectifier alone. The record is
:meth:`StereoRectifier.to_dict <t2m.frontend.rectify.StereoRectifier.to_dict>`
as indented JSON (see ``docs/frontend-stereo.md``).

Paths: the sequence (``source``) and the calibration file (``calibration.file``)
are stored absolute, plus relative to the workspace (``source_rel``,
``calibration.file_rel``), so a workspace reads the same from any working
directory, and a workspace moved together with its data (keeping their relative
place) still finds it. Data moved elsewhere is found with ``data=`` (the CLI's
``--data DIR``) or the ``T2M_DATA`` environment variable; without them the
error names both recorded paths.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from t2m.errors import InputError
from t2m.frontend.rectify import RectifiedSource, StereoRectifier
from t2m.io.sources import open_sequence
from t2m.io.workspace import Workspace, atomic_write_image, atomic_write_text

__all__ = ["RECTIFICATION_FILE", "rectification_path", "write_rectification", "read_rectification",
           "load_rectifier", "open_rectified", "DATA_ENV", "resolve_source", "is_monocular", "IMAGE_MASK_FILE",
           "write_image_mask", "read_image_mask"]

#: Environment variable naming the sequence's new place when it moved since the run.
DATA_ENV = "T2M_DATA"

#: File name of the rectification record in a workspace.
RECTIFICATION_FILE = "rectification.json"


#: File name of the sequence's valid-image mask (its border masked; white = image) in a workspace.
IMAGE_MASK_FILE = "image_mask.png"


def write_image_mask(ws: Workspace | str | Path, mask: np.ndarray | None) -> Path | None:
    """Write ``WS/image_mask.png`` (255 = image, 0 = border) atomically; None removes a stale one.

    Returns the path written, or None.
    """
    ws = ws if isinstance(ws, Workspace) else Workspace(ws)
    path = ws.path(IMAGE_MASK_FILE)
    if mask is None:
        path.unlink(missing_ok=True)
        return None
    atomic_write_image(path, np.asarray(mask, bool).astype(np.uint8) * 255)
    return path


def read_image_mask(ws: Workspace | str | Path, size: tuple[int, int] | None = None) -> np.ndarray | None:
    """``WS/image_mask.png`` as (H, W) bool (True = image), or None when the workspace has none.

    Raises:
        InputError: the file is unreadable or not ``size`` (width, height).
    """
    from t2m.errors import SequenceError
    from t2m.io.sources import read_mask

    root = ws.root if isinstance(ws, Workspace) else Path(ws)
    path = root / IMAGE_MASK_FILE
    if not path.is_file():
        return None
    try:
        mask = read_mask(path)
    except SequenceError as exc:
        raise InputError(str(exc)) from None
    if size is not None and mask.shape != (size[1], size[0]):
        raise InputError(f"{path}: {mask.shape[1]}x{mask.shape[0]}, the rectified frames are {size[0]}x{size[1]}; "
                         "remove it (the next `t2m run` detects the border again)")
    return mask


def rectification_path(ws: Workspace | str | Path) -> Path:
    """``WS/rectification.json`` of a :class:`~t2m.io.workspace.Workspace` or a folder path."""
    root = ws.root if isinstance(ws, Workspace) else Path(ws)  # (a Path has a .root too: "/")
    return root / RECTIFICATION_FILE


def write_rectification(ws: Workspace | str | Path, rectifier: Any,
                        source: str | Path | None = None) -> Path:
    """Write ``WS/rectification.json`` atomically and return its path.

    Args:
        ws: a :class:`~t2m.io.workspace.Workspace` or a folder path.
        rectifier: the rectifier to record.
        source: the sequence path, so later stages can re-open it.
    """
    ws = ws if isinstance(ws, Workspace) else Workspace(ws)
    path = ws.path(RECTIFICATION_FILE)
    root = ws.root.resolve()
    record = rectifier.to_dict(None if source is None else Path(source).resolve())
    record["source_rel"] = None if source is None else _relative(Path(source).resolve(), root)
    calib = record["calibration"]
    if calib.get("file"):
        calib["file"] = str(Path(calib["file"]).resolve())
        calib["file_rel"] = _relative(Path(calib["file"]), root)
    atomic_write_text(path, json.dumps(record, indent=2) + "\n")
    return path


def _relative(path: Path, root: Path) -> str | None:
    """``path`` relative to ``root`` (with ``..`` parts), or None where none exists (another drive)."""
    try:
        return os.path.relpath(path, root)
    except ValueError:
        return None


def resolve_source(ws: Workspace | str | Path, data: str | Path | None = None) -> tuple[Path, Path | None]:
    """(sequence path, calibration file or None) of a workspace's record, wherever the data now is.

    The sequence: ``data`` if given, else ``$T2M_DATA``, else the recorded absolute
    ``source``, else ``source_rel`` joined to the workspace. The calibration file
    (None = the sequence folder's default): the recorded absolute file, else
    ``file_rel`` joined to the workspace; with ``data`` / ``$T2M_DATA`` a file that
    sat inside the old sequence folder is taken at the same place inside the new one.

    Raises:
        InputError: no recorded path exists (names them and how to point at the data),
            or ``data`` does not exist.
    """
    path = rectification_path(ws)
    rec = read_rectification(ws)
    root = path.parent.resolve()
    src, rel = rec.get("source"), rec.get("source_rel")
    if not src and not rel:
        raise InputError(f"{path}: has no source sequence; rerun `t2m rectify DATA --out {path.parent}`")
    override = data if data is not None else os.environ.get(DATA_ENV) or None
    if override is not None:
        seq = Path(override).expanduser().resolve()
        if not seq.exists():
            origin = "--data" if data is not None else f"${DATA_ENV}"
            raise InputError(f"{origin} {override}: no such file or folder")
    else:
        candidates = [p for p in (Path(src) if src else None, _join(root, rel)) if p is not None]
        found = [p for p in candidates if p.exists()]
        if not found:
            tried = " nor ".join(dict.fromkeys(str(p) for p in candidates))
            raise InputError(f"{path}: the sequence is not at {tried} (the recorded paths; did it move?): "
                             f"pass --data DIR or set {DATA_ENV}=DIR to its new place")
        seq = found[0].resolve()
    return seq, _calibration_file(rec.get("calibration") or {}, root, src, seq if override is not None else None)


def _calibration_file(calib: dict[str, Any], root: Path, old_src: str | None, new_src: Path | None) -> Path | None:
    """The recorded calibration file, where it now is (see :func:`resolve_source`); None = the folder's default."""
    file, rel = calib.get("file"), calib.get("file_rel")
    if not file and not rel:
        return None
    if new_src is not None and file and old_src:
        old_dir = Path(old_src) if not Path(old_src).suffix else Path(old_src).parent
        new_dir = new_src if new_src.is_dir() else new_src.parent
        try:
            inside = Path(file).relative_to(old_dir)
        except ValueError:
            inside = None
        if inside is not None:
            return new_dir / inside  # the data moved with its calibration (it was the folder's own)
    for p in (Path(file) if file else None, _join(root, rel)):
        if p is not None and p.is_file():
            return p
    return Path(file) if file else _join(root, rel)  # open_sequence names it as missing


def _join(root: Path, rel: str | None) -> Path | None:
    """``root / rel`` with ``..`` folded (None when there is no relative path)."""
    return Path(os.path.normpath(root / rel)) if rel else None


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


def is_monocular(record: dict[str, Any]) -> bool:
    """Whether a rectification record is a monocular workspace's (``"camera": "monocular"``)."""
    from t2m.frontend.mono import CAMERA_MONOCULAR

    return record.get("camera") == CAMERA_MONOCULAR


def load_rectifier(ws: Workspace | str | Path) -> Any:
    """Rebuild the rectifier stored in ``WS/rectification.json`` (see :func:`read_rectification`).

    A monocular workspace's record gives a :class:`~t2m.frontend.mono.MonoRectifier`.

    Raises:
        InputError: as :func:`read_rectification`, or a record that
            :meth:`StereoRectifier.from_dict` refuses (names the file).
    """
    record = read_rectification(ws)
    if is_monocular(record):
        from t2m.frontend.mono import MonoRectifier

        return MonoRectifier.from_dict(record, where=rectification_path(ws))
    return StereoRectifier.from_dict(record, where=rectification_path(ws))


def open_rectified(ws: Workspace | str | Path, data: str | Path | None = None) -> RectifiedSource:
    """Re-open the sequence of a workspace, rectified as ``t2m rectify`` recorded it.

    Reads ``WS/rectification.json``, opens its ``source`` (found by
    :func:`resolve_source`; ``data``: the sequence's new place) at the recorded size
    (with the recorded calibration file, if it was not the folder's default),
    and checks that the sequence's calibration is still the recorded one.

    Raises:
        InputError: ``WS/rectification.json`` is missing (run ``t2m rectify``
            first), malformed, has no source, or the calibration changed since.
        SequenceError, CalibrationError: the sequence cannot be opened.
    """
    path = rectification_path(ws)
    record = read_rectification(ws)
    if is_monocular(record):
        return _open_mono_rectified(ws, record, data)
    rect = StereoRectifier.from_dict(record, where=path)
    src_path, calib_file = resolve_source(ws, data)
    source = open_sequence(src_path, calibration=calib_file, size=rect.size,
                           mask_polarity=recorded_mask_polarity(ws) or "tissue")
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
    return _with_recorded_mask(RectifiedSource(source, rect), ws)


def recorded_mask_polarity(ws: Workspace | str | Path) -> str | None:
    """The run's ``rectify.mask_polarity`` (``WS/config.yaml``); None for ``auto`` or without a config."""
    root = ws.root if isinstance(ws, Workspace) else Path(ws)
    if not (root / "config.yaml").is_file():
        return None
    from t2m.config import load_config

    p = load_config(root / "config.yaml").rectify.mask_polarity
    return None if p == "auto" else p


def _with_recorded_mask(rectified: RectifiedSource, ws: Workspace | str | Path) -> RectifiedSource:
    """``rectified`` with the image mask the run recorded (``WS/image_mask.png``, if any); closed on an error."""
    try:
        rectified.set_image_mask(read_image_mask(ws, rectified.size))
    except BaseException:
        rectified.close()
        raise
    return rectified


def _open_mono_rectified(ws: Workspace | str | Path, record: dict[str, Any], data: str | Path | None) -> Any:
    """:func:`open_rectified` of a monocular workspace: the left view, undistorted as recorded."""
    from t2m.frontend.mono import MonoRectifiedSource, MonoRectifier
    from t2m.io.monocular import open_mono_sequence

    path = rectification_path(ws)
    rect = MonoRectifier.from_dict(record, where=path)
    src_path, calib_file = resolve_source(ws, data)
    source = open_mono_sequence(src_path, calibration=calib_file, size=rect.size,
                                mask_polarity=recorded_mask_polarity(ws))
    c, r = source.calibration, rect.calibration
    same = all(np.asarray(getattr(c, k)).size == np.asarray(getattr(r, k)).size
               and np.allclose(np.asarray(getattr(c, k)).reshape(-1), np.asarray(getattr(r, k)).reshape(-1),
                               rtol=1e-9, atol=1e-12) for k in ("K", "dist"))
    if not same:
        source.close()
        raise InputError(f"{path}: the calibration of {src_path} differs from the one the monocular run recorded; "
                         f"rerun `t2m odometry {src_path} --monocular ... --out {path.parent}`")
    return _with_recorded_mask(MonoRectifiedSource(source, rect), ws)
