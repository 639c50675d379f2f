"""Ground truth of real datasets for ``t2m eval``: depth maps (16-bit PNG, ``.npy``, SCARED ``scene_points``
TIFF) and SCARED ``frame_data`` poses (``docs/formats.md``, "Ground truth").

Depth, one file per frame, the frame index being the last run of digits in the name
(``000123.png``, ``scene_points000123.tiff``, ``frame-000123.depth.png``):

* ``.png``: single-channel 16-bit; value x ``scale`` in ``unit`` (default millimetres: Hamlyn's
  rectified sets, C3VD (``--depth-scale`` 100/65535 for its 0-100 mm range), t2m's own exports);
* ``.npy``: (H, W) float; value x ``scale`` in ``unit`` (default metres);
* ``.tif`` / ``.tiff``: SCARED's point images, (H, W, 3) float32 X, Y, Z per pixel of the left
  camera in millimetres (``scene_points``: the left view above the right one, 2H rows; the top
  half is taken; keyframes' ``left_depth_map.tiff``: H rows); the depth is Z. OpenCV reads the
  channels in reverse order (its BGR convention), so Z is OpenCV's channel 0.

Depth is z along the optical axis of the dataset's (raw, unrectified) left camera, 0 / NaN = none.

SCARED poses: ``frame_data/frame_dataNNNNNN.json``, key ``camera-pose``: a 4x4 matrix, read as
the left camera's camera-to-world ``T_w_c`` with its translation in millimetres (as the
StereoMIS authors' ``scared2freiburg`` turns it into a ``groundtruth.txt``).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np

from t2m.errors import InputError

__all__ = ["DEPTH_UNITS", "default_depth_unit", "read_gt_depth", "GTDepthFolder", "read_scared_poses",
           "is_scared_frame_data"]

#: Metres per unit.
DEPTH_UNITS = {"mm": 1e-3, "m": 1.0}
_DIGITS = re.compile(r"(\d+)")
_EXT = (".png", ".npy", ".tif", ".tiff")


def default_depth_unit(path: str | Path) -> str:
    """``m`` for ``.npy`` maps, ``mm`` for 16-bit PNGs and SCARED TIFFs."""
    return "m" if Path(path).suffix.lower() == ".npy" else "mm"


def read_gt_depth(path: str | Path, unit: str | None = None, scale: float = 1.0,
                  height: int | None = None) -> np.ndarray:
    """One ground-truth depth file as (H, W) float32 metres, 0 = none.

    Args:
        unit: ``mm`` or ``m``; None: :func:`default_depth_unit`.
        scale: file value x ``scale`` = depth in ``unit``.
        height: the frames' height, px: a SCARED TIFF of 2 x ``height`` rows is the stacked pair
            (its top half is taken); None: the TIFF is taken whole.

    Raises:
        InputError naming the file: unreadable, of the wrong kind (not 16-bit, not 2D float,
        not a 3-channel float TIFF), negative depth.
    """
    p = Path(path)
    unit = unit or default_depth_unit(p)
    if unit not in DEPTH_UNITS:
        raise InputError(f"--depth-unit {unit!r}: expected one of {', '.join(DEPTH_UNITS)}")
    if not (np.isfinite(scale) and scale > 0):
        raise InputError(f"--depth-scale {scale}: must be a positive number")
    ext = p.suffix.lower()
    if ext == ".npy":
        try:
            a = np.load(p, allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise InputError(f"{p}: not a readable .npy file ({exc.__class__.__name__})") from None
        a = a[..., 0] if a.ndim == 3 and a.shape[2] == 1 else a
        if a.ndim != 2 or not np.issubdtype(a.dtype, np.number):
            raise InputError(f"{p}: expected an (H, W) depth array, got {a.dtype} {a.shape}")
        d = a.astype(np.float64)
    elif ext in (".tif", ".tiff"):
        d = _scared_depth(p, height)
    else:
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(f"{p}: unreadable or corrupt image")
        if img.ndim != 2 or img.dtype != np.uint16:
            raise InputError(f"{p}: expected a single-channel 16-bit depth PNG, got {img.dtype} {img.shape}")
        d = img.astype(np.float64)
    d = np.where(np.isfinite(d), d, 0.0) * (scale * DEPTH_UNITS[unit])
    if (d < 0).any():
        raise InputError(f"{p}: negative depth values")
    return d.astype(np.float32)


def _scared_depth(p: Path, height: int | None) -> np.ndarray:
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{p}: unreadable or corrupt TIFF")
    if img.ndim != 3 or img.shape[2] != 3 or not np.issubdtype(img.dtype, np.floating):
        raise InputError(f"{p}: expected SCARED's (H, W, 3) float point image (X, Y, Z in mm), got "
                         f"{img.dtype} {img.shape}")
    rows = img.shape[0]
    if height is not None and rows == 2 * int(height):
        img = img[: rows // 2]  # scene_points: the left view on top of the right one
    elif height is not None and rows != int(height):
        raise InputError(f"{p}: {rows} rows, neither the frames' {height} nor twice that (a stacked pair)")
    return img[..., 0].astype(np.float64)  # OpenCV's channel 0 is the file's third, Z


def _index(path: Path) -> int | None:
    runs = _DIGITS.findall(path.stem)
    return int(runs[-1]) if runs else None


class GTDepthFolder:
    """A folder of ground-truth depth maps indexed by the digits in their names (module docstring).

    Args:
        folder: the folder; unit, scale: as :func:`read_gt_depth`.
        offset: frame index = file index - offset (a folder that starts at 1: offset 1).

    Raises:
        InputError: the folder is missing, holds no depth file, or two files share an index.
    """

    def __init__(self, folder: str | Path, unit: str | None = None, scale: float = 1.0, offset: int = 0):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise InputError(f"--gt-depth {self.folder}: folder not found")
        self.unit, self.scale, self.offset = unit, float(scale), int(offset)
        self.files: dict[int, Path] = {}
        for p in sorted(self.folder.iterdir()):
            i = _index(p) if p.is_file() and p.suffix.lower() in _EXT else None
            if i is None:
                continue
            if i - self.offset in self.files:
                raise InputError(f"{p}: frame {i} also has {self.files[i - self.offset].name}; keep one")
            self.files[i - self.offset] = p
        if not self.files:
            raise InputError(f"--gt-depth {self.folder}: no depth maps (.png 16-bit, .npy, SCARED .tiff) named "
                             "by frame index")

    def __contains__(self, index: int) -> bool:
        return int(index) in self.files

    def read(self, index: int, height: int | None = None) -> np.ndarray:
        """The map of frame ``index`` (metres); InputError when the folder has none."""
        if int(index) not in self.files:
            raise InputError(f"--gt-depth {self.folder}: no depth map of frame {index}")
        return read_gt_depth(self.files[int(index)], self.unit, self.scale, height)

    def __repr__(self) -> str:
        return f"GTDepthFolder({str(self.folder)!r}, {len(self.files)} maps)"


def is_scared_frame_data(path: str | Path) -> bool:
    """A SCARED ``frame_data`` folder (``*.json`` with ``camera-pose``), or one such file."""
    p = Path(path)
    if p.is_dir():
        files = sorted(p.glob("*.json"))
        p = files[0] if files else p
    if not (p.is_file() and p.suffix.lower() == ".json"):
        return False
    try:
        return "camera-pose" in json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, TypeError):
        return False


def read_scared_poses(path: str | Path, unit: str = "mm") -> tuple[np.ndarray, np.ndarray]:
    """SCARED ``frame_data``: (frame indices (N,), T_w_c (N, 4, 4) in metres), in frame order.

    ``path``: the ``frame_data`` folder (one ``frame_dataNNNNNN.json`` per frame) or a keyframe's
    data folder holding it.

    Raises:
        InputError naming the file: no JSON, a file without ``camera-pose`` or not a rigid 4x4 matrix.
    """
    p = Path(path)
    if p.is_dir() and (p / "frame_data").is_dir():
        p = p / "frame_data"
    files = sorted(p.glob("*.json"), key=lambda f: (_index(f) is None, _index(f) or 0)) if p.is_dir() else [p]
    if not files:
        raise InputError(f"{p}: no frame_data*.json files")
    stamps, poses = [], []
    for n, f in enumerate(files):
        try:
            T = np.asarray(json.loads(f.read_text(encoding="utf-8"))["camera-pose"], np.float64)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError):
            raise InputError(f"{f}: not a SCARED frame_data file (a JSON object with a 4x4 \"camera-pose\")") from None
        if T.shape != (4, 4) or not np.isfinite(T).all() or \
                np.abs(T[:3, :3].T @ T[:3, :3] - np.eye(3)).max() > 1e-3 or not np.allclose(T[3], [0, 0, 0, 1]):
            raise InputError(f"{f}: camera-pose is not a rigid 4x4 transform")
        T = T.copy()
        T[:3, 3] *= DEPTH_UNITS[unit]
        stamps.append(_index(f) if _index(f) is not None else n)
        poses.append(T)
    order = np.argsort(stamps, kind="stable")
    return np.asarray(stamps, np.float64)[order], np.stack(poses)[order]
