"""nerfstudio's ``transforms.json`` (``ns-train ... nerfstudio-data --data DIR``), written and read back.

Layout (``docs/formats.md``, "nerfstudio")::

    DIR/transforms.json
    DIR/images/frame_NNNNNN.png     RGB uint8, the rectified left view
    DIR/depth/frame_NNNNNN.png      16-bit unsigned millimetres, 0 = no depth (``depth_file_path``)
    DIR/masks/frame_NNNNNN.png      uint8, 255 = use (tissue), 0 = ignore (tool)  (``mask_path``)

``transforms.json``: one shared pinhole camera (``camera_model`` ``PINHOLE``, ``fl_x fl_y cx cy w h``,
pixels, the principal point in nerfstudio's corner-at-0 convention: t2m's ``cx + 0.5``, :data:`PIXEL_CENTRE`)
and per frame ``file_path``, ``transform_matrix``, ``depth_file_path``, ``mask_path``
(paths relative to DIR). ``transform_matrix`` is camera-to-world in nerfstudio's (OpenGL's,
Blender's) camera axes: x right, y up, z backwards (the camera looks down -z), in metres;
the OpenCV camera-to-world with its y and z columns negated. nerfstudio's dataparser turns
depth PNG counts into metres with its ``depth_unit_scale_factor`` (default 1e-3: millimetres).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from t2m.errors import InputError
from t2m.io.endonerf import cv_from_gl, gl_from_cv

__all__ = ["TRANSFORMS", "DEPTH_UNIT_SCALE", "nerfstudio_names", "write_transforms", "read_transforms"]

TRANSFORMS = "transforms.json"
#: Metres per depth PNG count (nerfstudio's default ``depth_unit_scale_factor``).
DEPTH_UNIT_SCALE = 1e-3
#: nerfstudio casts the ray of pixel (u, v) through (u + 0.5, v + 0.5) (``pixel_offset``), the image corner
#: at 0 as COLMAP; t2m's pixel centres are at integers: its principal point is written + 0.5, read back - 0.5.
PIXEL_CENTRE = 0.5


def nerfstudio_names(index: int) -> dict[str, str]:
    """Paths (relative to the folder) of frame ``index``'s image, depth and mask."""
    name = f"frame_{int(index):06d}.png"
    return {"images": f"images/{name}", "depth": f"depth/{name}", "masks": f"masks/{name}"}


def write_transforms(path: str | Path, K: np.ndarray, size: tuple[int, int], frames: list[int],
                     T_w_c: np.ndarray, depth: bool = True, masks: bool = True) -> Path:
    """Write ``transforms.json`` atomically.

    Args:
        K: (3, 3) intrinsics of every frame (no skew); size: (width, height) px.
        frames: frame indices (named as :func:`nerfstudio_names`).
        T_w_c: (N, 4, 4) camera-to-world, OpenCV camera axes, metres.
        depth, masks: whether the frames carry ``depth_file_path`` / ``mask_path``.
    """
    from t2m.io.workspace import atomic_write_text

    T = np.asarray(T_w_c, np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) != len(frames):
        raise InputError(f"{path}: expected ({len(frames)}, 4, 4) poses, got {T.shape}")
    K = np.asarray(K, np.float64)
    meta: dict[str, Any] = {
        "camera_model": "PINHOLE", "fl_x": float(K[0, 0]), "fl_y": float(K[1, 1]),
        "cx": float(K[0, 2]) + PIXEL_CENTRE, "cy": float(K[1, 2]) + PIXEL_CENTRE, "w": int(size[0]), "h": int(size[1]),
        "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0,
        "frames": [],
    }
    for f, G in zip(frames, gl_from_cv(T)):
        names = nerfstudio_names(f)
        entry: dict[str, Any] = {"file_path": names["images"], "transform_matrix": G.tolist(), "frame": int(f)}
        if depth:
            entry["depth_file_path"] = names["depth"]
        if masks:
            entry["mask_path"] = names["masks"]
        meta["frames"].append(entry)
    atomic_write_text(path, json.dumps(meta, indent=2) + "\n")
    return Path(path)


def read_transforms(path: str | Path) -> dict[str, Any]:
    """A ``transforms.json`` as ``K`` (3, 3), ``size``, ``T_w_c`` (N, 4, 4) OpenCV axes, and the per-frame paths.

    Returns:
        dict with ``K``, ``size`` (w, h), ``T_w_c``, ``file_path``, ``depth_file_path``, ``mask_path``
        (lists; None where a frame has none) and ``frames`` (the ``frame`` key of each, or its position).

    Raises:
        InputError: unreadable JSON, missing camera keys or frames, a non-4x4 ``transform_matrix``.
    """
    p = Path(path)
    try:
        meta = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{p}: not a readable JSON file ({exc.__class__.__name__})") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("frames"), list) or not meta["frames"]:
        raise InputError(f"{p}: expected an object with a non-empty \"frames\" list")
    try:
        K = np.array([[float(meta["fl_x"]), 0.0, float(meta["cx"]) - PIXEL_CENTRE],
                      [0.0, float(meta["fl_y"]), float(meta["cy"]) - PIXEL_CENTRE], [0.0, 0.0, 1.0]])
        size = (int(meta["w"]), int(meta["h"]))
        G = np.array([np.asarray(fr["transform_matrix"], np.float64) for fr in meta["frames"]])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{p}: missing or malformed camera or frame keys ({exc})") from None
    if G.shape[1:] != (4, 4):
        raise InputError(f"{p}: transform_matrix must be 4x4, got {G.shape[1:]}")
    fr = meta["frames"]
    return {"K": K, "size": size, "T_w_c": cv_from_gl(G), "file_path": [f.get("file_path") for f in fr],
            "depth_file_path": [f.get("depth_file_path") for f in fr], "mask_path": [f.get("mask_path") for f in fr],
            "frames": [int(f.get("frame", i)) for i, f in enumerate(fr)]}
