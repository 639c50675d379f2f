"""Depth map files: a workspace's own maps (``WS/depth/NNNNNN.npy``) and precomputed maps a user
brings (``t2m depth WS --precomputed DIR``).

``WS/depth/NNNNNN.npy`` is what a run writes (:func:`write_workspace_depth`): (H, W)
float32 metres of the rectified left view, 0 = invalid, bit-exact what the depth
stage gave; :func:`read_workspace_depth` reads it back for the later stages.

A folder holds one map per frame, named by the frame index:

* ``NNNNNN.npy``: (H, W) float32/float64 **metres**; NaN, inf and 0 are invalid.
* ``NNNNNN.png``: (H, W) 16-bit unsigned **millimetres** (OpenCV/KITTI-style); 0 is invalid.

A folder with no map named by digits alone (an EndoNeRF ``depth/``: ``frame-000000.depth.png``)
gives frame i the i-th map in name order; the monocular mode also takes 8-bit PNG maps there.

:class:`DepthFolder` reads them as (H, W) float32 metres, 0 = invalid, for
:class:`t2m.frontend.depth.PrecomputedDepth` (which applies the depth range and
the tool mask); :func:`open_precomputed` builds that estimator on a folder.
The monocular mode (``t2m run --monocular --depth-dir DIR``, ``docs/monocular.md``) reads a folder
the same way with ``DepthFolder(DIR, kind=..., png_scale=...)``: maps of any kind (metric, relative,
inverse-relative), a 16-bit PNG count worth ``png_scale``, and stricter checks (NaN or inf, negative
values, an all-zero map and a metric map implausibly far are errors, not invalid pixels).

Every error names the file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from t2m.config import DepthConfig
from t2m.errors import InputError
from t2m.frontend.depth import PrecomputedDepth

__all__ = ["PNG_DEPTH_UNIT_M", "NPY_IMPLAUSIBLE_M", "DepthFolder", "read_depth_map", "open_precomputed",
           "workspace_depth_path", "write_workspace_depth", "read_workspace_depth", "render_depth_path",
           "write_render_depth", "check_mono_map", "depth_to_png"]

#: Depth per unit of a 16-bit PNG depth map, metres (the files hold millimetres).
PNG_DEPTH_UNIT_M = 1e-3
WS_DEPTH = "depth"

#: A ``.npy`` depth map whose median valid value exceeds this (m) is taken for millimetres and refused.
NPY_IMPLAUSIBLE_M = 10.0


def read_depth_map(path: str | Path, kind: str | None = None, png_scale: float = PNG_DEPTH_UNIT_M) -> np.ndarray:
    """One map file (``.npy`` in metres or 16-bit ``.png`` in millimetres) as (H, W) float32 metres, 0 = invalid.

    Args:
        path: the ``.npy`` or ``.png`` file.
        kind: None (the stereo mode's precomputed metric maps, NaN/inf = invalid) or a monocular
            ``depth_kind`` (``metric``, ``relative``, ``inverse-relative``): the map's own values
            (``png_scale`` per PNG count), checked strictly (:func:`check_mono_map`).
        png_scale: the value of one PNG count (default: millimetres in metres).

    Raises:
        InputError: an unreadable file, a non-float or non-2D ``.npy``, negative
            values, a ``.npy`` whose median exceeds :data:`NPY_IMPLAUSIBLE_M`
            (millimetres saved as ``.npy``), or a PNG that is not single-channel 16-bit.
    """
    p = Path(path)
    if p.suffix == ".npy":
        try:
            a = np.load(p, allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise InputError(f"{p}: not a readable .npy file ({exc.__class__.__name__})") from None
        if a.ndim == 3 and a.shape[2] == 1:
            a = a[..., 0]
        if a.ndim != 2 or not np.issubdtype(a.dtype, np.floating):
            raise InputError(f"{p}: expected an (H, W) float array of metres, got {a.dtype} {a.shape}")
        if kind is not None:
            return check_mono_map(a.astype(np.float32), kind, p)
        a = np.where(np.isfinite(a), a, 0.0).astype(np.float32)
        if (a < 0).any():
            raise InputError(f"{p}: negative depth values (expected metres >= 0, 0 = invalid)")
        pos = a[a > 0]
        if pos.size and float(np.median(pos)) > NPY_IMPLAUSIBLE_M:
            raise InputError(
                f"{p}: median depth {float(np.median(pos)):.4g} m is implausible; .npy maps must be in metres "
                "(16-bit .png maps are millimetres)"
            )
        return a
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{p}: unreadable or corrupt PNG")
    if kind is not None and img.ndim == 2 and img.dtype == np.uint8:  # 8-bit maps (EndoNeRF's own depth/)
        return check_mono_map(img.astype(np.float32) * np.float32(png_scale), kind, p)
    if img.ndim != 2 or img.dtype != np.uint16:
        raise InputError(
            f"{p}: expected a single-channel 16-bit PNG of millimetres, got {img.dtype} with shape {img.shape}"
        )
    if kind is not None:
        return check_mono_map(img.astype(np.float32) * np.float32(png_scale), kind, p)
    return img.astype(np.float32) * np.float32(PNG_DEPTH_UNIT_M)


def check_mono_map(a: np.ndarray, kind: str, path: str | Path) -> np.ndarray:
    """A monocular map's values checked (returned unchanged, float32; 0 = invalid).

    Whether a ``metric`` map's values are metres depends on ``monocular.depth_scale``
    (``0.001`` for millimetres), which this reader does not know: the run checks its first map
    against the depth range after that scale (:func:`t2m.pipeline.check_metric_range`).

    Raises:
        InputError naming ``path``: NaN or inf (a broken export: invalid pixels are 0), negative
        values, or no positive value at all.
    """
    if not np.isfinite(a).all():
        raise InputError(f"{path}: {int((~np.isfinite(a)).sum())} NaN or inf values (a monocular map marks "
                         "invalid pixels with 0)")
    if (a < 0).any():
        raise InputError(f"{path}: negative values (min {float(a.min()):.4g}); maps must be >= 0, 0 = invalid")
    pos = a[a > 0]
    if not pos.size:
        raise InputError(f"{path}: the map is zero everywhere (no valid pixel)")
    return a


class DepthFolder:
    """A folder of precomputed depth maps, one per frame (see the module docstring).

    Implements :class:`t2m.frontend.depth.DepthMaps`.

    Args:
        folder: the folder of maps.
        kind: None (metric maps of the stereo mode) or the monocular ``depth_kind`` (see :func:`read_depth_map`).
        png_scale: the value of one 16-bit PNG count (monocular maps).

    Raises:
        InputError: the folder is missing or holds no ``.npy``/``.png`` maps.
    """

    def __init__(self, folder: str | Path, kind: str | None = None, png_scale: float = PNG_DEPTH_UNIT_M):
        self.folder = Path(folder)
        self.kind, self.png_scale = kind, float(png_scale)
        if not self.folder.is_dir():
            raise InputError(f"{self.folder}: depth folder not found")
        maps = [p for p in self.folder.iterdir() if p.is_file() and p.suffix.lower() in (".npy", ".png")]
        if not maps:
            raise InputError(f"{self.folder}: no depth maps (expected NNNNNN.npy in metres or 16-bit NNNNNN.png in mm)")
        # maps not named NNNNNN (an EndoNeRF depth/ folder, frame-000000.depth.png): frame i is the i-th by name
        self._ordered = None if any(p.stem.isdigit() for p in maps) else sorted(maps)

    def path(self, index: int) -> Path:
        """The map file of frame ``index``.

        Raises:
            InputError: neither ``NNNNNN.npy`` nor ``NNNNNN.png`` exists, or both do.
        """
        if self._ordered is not None:
            if not 0 <= int(index) < len(self._ordered):
                raise InputError(f"{self.folder}: no depth map of frame {index} (the folder holds "
                                 f"{len(self._ordered)} maps, frame i being the i-th by name)")
            return self._ordered[int(index)]
        npy, png = self.folder / f"{int(index):06d}.npy", self.folder / f"{int(index):06d}.png"
        if npy.is_file() and png.is_file():
            raise InputError(f"{npy}: both {npy.name} and {png.name} exist; keep one")
        if npy.is_file():
            return npy
        if png.is_file():
            return png
        raise InputError(
            f"{npy}: depth map of frame {index} not found "
            f"(expected {npy.name} in metres or 16-bit {png.name} in mm)"
        )

    def read(self, index: int) -> np.ndarray:
        """The map of frame ``index`` as (H, W) float32 metres, 0 = invalid (no range or mask applied)."""
        return read_depth_map(self.path(index), kind=self.kind, png_scale=self.png_scale)

    def check_frames(self, indices: Any) -> None:
        """InputError naming the first frame of ``indices`` without a map (before a run writes anything)."""
        if self._ordered is not None:
            for i in indices:
                self.path(int(i))
            return
        names = {p.name for p in self.folder.iterdir()}
        for i in indices:
            stem = f"{int(i):06d}"
            if f"{stem}.npy" not in names and f"{stem}.png" not in names:
                self.path(int(i))  # raises, naming the file

    def __repr__(self) -> str:
        return f"DepthFolder({str(self.folder)!r})"


def open_precomputed(
    folder: str | Path, fB: float | None = None, config: DepthConfig | None = None
) -> PrecomputedDepth:
    """:class:`~t2m.frontend.depth.PrecomputedDepth` on the maps of ``folder`` (a :class:`DepthFolder`).

    Args:
        folder: the folder of maps.
        fB: px·m of the rectified rig, to report a disparity; None: disparity 0.
        config: the ``depth`` section (depth range), or None for the defaults.

    Raises:
        InputError: as :class:`DepthFolder`.
    """
    return PrecomputedDepth(DepthFolder(folder), fB=fB, config=config)


def workspace_depth_path(ws: str | Path, index: int) -> Path:
    """``WS/depth/NNNNNN.npy`` of frame ``index``."""
    return Path(ws) / WS_DEPTH / f"{int(index):06d}.npy"


def write_workspace_depth(ws: str | Path, index: int, depth: np.ndarray) -> Path:
    """Write frame ``index``'s depth into the workspace atomically; returns the path."""
    from t2m.io.workspace import atomic_save_npy

    path = workspace_depth_path(ws, index)
    atomic_save_npy(path, depth)
    return path


def render_depth_path(ws: str | Path, index: int) -> Path:
    """``WS/renders/depth/NNNNNN.npy``: the map's rendered depth at frame ``index`` (``run.save_render_depth``)."""
    return Path(ws) / "renders" / "depth" / f"{int(index):06d}.npy"


def write_render_depth(ws: str | Path, index: int, depth: np.ndarray) -> Path:
    """Write frame ``index``'s rendered depth (float32 metres, 0 = nothing rendered) atomically; returns the path."""
    from t2m.io.workspace import atomic_save_npy

    path = render_depth_path(ws, index)
    atomic_save_npy(path, np.asarray(depth, np.float32))
    return path


def read_workspace_depth(ws: str | Path, index: int, missing: str = "not found") -> np.ndarray:
    """Frame ``index``'s depth as the run saved it.

    Args:
        missing: what the InputError says after the path when the file is absent
            (e.g. which command writes it).
    """
    path = workspace_depth_path(ws, index)
    if not path.is_file():
        raise InputError(f"{path}: {missing}")
    try:
        a = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:  # EOFError: a zero-byte file; ValueError: a truncated one
        raise InputError(f"{path}: unreadable depth map ({exc.__class__.__name__}: truncated or not a .npy file; "
                         "rerun without --resume)") from None
    if a.ndim != 2 or not np.issubdtype(a.dtype, np.floating):
        raise InputError(f"{path}: expected an (H, W) float depth map, got {a.dtype} {a.shape}")
    return a


def depth_to_png(depth_m: np.ndarray, unit_m: float = PNG_DEPTH_UNIT_M) -> np.ndarray:
    """(H, W) metres (0 / NaN = none) -> a 16-bit PNG map: uint16 counts of ``unit_m`` (default 1 mm), rounded;
    beyond 65535 counts (65.5 m) = 0 (none)."""
    d = np.asarray(depth_m, np.float64)
    counts = np.where(np.isfinite(d) & (d > 0), np.rint(d / unit_m), 0.0)
    counts[counts > np.iinfo(np.uint16).max] = 0
    return counts.astype(np.uint16)
