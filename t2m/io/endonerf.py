"""The EndoNeRF layout, read and written: what EndoNeRF, Deform3DGS, EndoGaussian, EndoGS, Endo-4DGS and
Local-EndoGS load (``docs/formats.md``, "EndoNeRF layout")::

    DIR/images/frame-NNNNNN.color.png   RGB uint8, the (rectified) left view
    DIR/depth/frame-NNNNNN.depth.png    16-bit unsigned, one count = 1 mm (0 = no depth)
    DIR/masks/frame-NNNNNN.mask.png     uint8, 255 = tool, 0 = tissue (EndoNeRF's polarity)
    DIR/poses_bounds.npy                (N, 17) float64: per frame a 3x5 [R | t | hwf] row-major, then near, far

``poses_bounds.npy`` as the endoscopic loaders read it (EndoNeRF ``load_llff_data(...,
davinci_endoscopic=True)`` keeps the matrix as stored; Deform3DGS' ``EndoNeRF_Dataset`` turns it
into OpenCV with ``[c0, -c1, -c2, t]``):

* ``R | t``: camera-to-world in the **OpenGL** axes (x right, y up, z backwards), i.e. the OpenCV
  camera-to-world with its y and z columns negated. LLFF's own [down, right, back] order is
  **not** used by the endoscopic loaders (EndoNeRF skips LLFF's reordering for DaVinci data).
* ``t``, ``near``, ``far``: millimetres, the unit of the depth maps (the loaders back-project the
  depth PNG values with the poses unchanged, so both must share one unit).
* ``hwf``: image height, width (px) and one focal length (px). The loaders put the principal point
  at ``(W // 2, H // 2)`` and use ``fx = fy = f``; :func:`write_endonerf_frame` resamples each image
  onto that camera (:func:`endonerf_camera`) when the source camera differs.

Frames are named by their t2m frame index, so ``sorted(glob(...))`` (how the loaders list them)
is frame order. Every error names the file.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path
import cv2
import numpy as np

from t2m.errors import CalibrationError, InputError, SequenceError
from t2m.geometry.rig import MonoCalibration
from t2m.io.depth import depth_to_png

__all__ = ["POSES_BOUNDS", "ENDONERF_UNIT_M", "is_endonerf", "write_poses_bounds", "read_poses_bounds",
           "endonerf_camera", "resample_to_camera", "write_endonerf_frame", "endonerf_names", "EndoNeRFFrames",
           "gl_from_cv", "cv_from_gl", "depth_to_png"]

log = logging.getLogger(__name__)

POSES_BOUNDS = "poses_bounds.npy"
#: Metres per unit of the poses and depth maps of an EndoNeRF folder that t2m writes (millimetres).
ENDONERF_UNIT_M = 1e-3
#: OpenCV camera axes (x right, y down, z forward) -> OpenGL (x right, y up, z backward): negate y and z.
_FLIP_YZ = np.diag([1.0, -1.0, -1.0, 1.0])
_INDEX_RE = re.compile(r"(\d+)")


def gl_from_cv(T_w_c: np.ndarray) -> np.ndarray:
    """(…, 4, 4) camera-to-world of an OpenCV camera -> of the same camera in OpenGL axes (columns y, z negated)."""
    return np.asarray(T_w_c, np.float64) @ _FLIP_YZ


def cv_from_gl(T_w_gl: np.ndarray) -> np.ndarray:
    """The inverse of :func:`gl_from_cv` (it is its own inverse)."""
    return np.asarray(T_w_gl, np.float64) @ _FLIP_YZ


def is_endonerf(path: str | Path) -> bool:
    """Whether ``path`` is an EndoNeRF folder (``images/`` and ``poses_bounds.npy``)."""
    p = Path(path)
    return p.is_dir() and (p / "images").is_dir() and (p / POSES_BOUNDS).is_file()


def endonerf_camera(width: int, height: int, f: float) -> np.ndarray:
    """(3, 3) the camera the EndoNeRF loaders build from ``hwf``: ``fx = fy = f``, principal point (W//2, H//2)."""
    return np.array([[float(f), 0.0, float(int(width) // 2)], [0.0, float(f), float(int(height) // 2)],
                     [0.0, 0.0, 1.0]])


def write_poses_bounds(path: str | Path, T_w_c: np.ndarray, K: np.ndarray, size: tuple[int, int],
                       bounds: tuple[float, float], unit_m: float = ENDONERF_UNIT_M) -> Path:
    """Write ``poses_bounds.npy`` atomically.

    Args:
        path: the file.
        T_w_c: (N, 4, 4) float64 camera-to-world, OpenCV camera axes, metres.
        K: (3, 3) the camera of every frame; it must be :func:`endonerf_camera` of its own ``fx``
            (the layout stores one focal length and no principal point).
        size: (width, height), px.
        bounds: (near, far) scene depth bounds, metres.
        unit_m: metres per unit of the file (default millimetres).

    Raises:
        InputError: poses of another shape, a camera the layout cannot hold, bounds not 0 <= near < far.
    """
    from t2m.io.workspace import atomic_save_npy

    T = np.asarray(T_w_c, np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or not len(T):
        raise InputError(f"{path}: expected (N, 4, 4) poses, got {T.shape}")
    w, h = int(size[0]), int(size[1])
    K = np.asarray(K, np.float64)
    if not np.allclose(K, endonerf_camera(w, h, K[0, 0]), rtol=0, atol=1e-9):
        raise InputError(f"{path}: the layout holds fx = fy and the principal point (W//2, H//2) = "
                         f"({w // 2}, {h // 2}); got K = {K.tolist()} (resample the frames first)")
    near, far = (float(b) for b in bounds)
    if not (np.isfinite(near) and np.isfinite(far) and 0 <= near < far):
        raise InputError(f"{path}: bounds must be 0 <= near < far, got {near}, {far}")
    gl = gl_from_cv(T)
    rows = np.zeros((len(T), 17))
    for i, G in enumerate(gl):
        P = np.concatenate([G[:3, :3], G[:3, 3:4] / unit_m, np.array([[h], [w], [K[0, 0]]], np.float64)], axis=1)
        rows[i, :15] = P.reshape(-1)
        rows[i, 15:] = (near / unit_m, far / unit_m)
    atomic_save_npy(path, rows)
    return Path(path)


def read_poses_bounds(path: str | Path, unit_m: float = ENDONERF_UNIT_M
                      ) -> tuple[np.ndarray, np.ndarray, tuple[int, int], np.ndarray]:
    """``poses_bounds.npy`` as (T_w_c (N, 4, 4) OpenCV axes in metres, K (3, 3), (width, height), bounds (N, 2) m).

    ``K`` is what the loaders build (:func:`endonerf_camera` of the first frame's ``hwf``). A file of
    (N, 15) rows (no bounds, as some conversions write) gives NaN bounds.

    Raises:
        CalibrationError: not an (N, 17) or (N, 15) float array, non-finite values, a non-positive
            focal length or image size.
    """
    p = Path(path)
    try:
        a = np.load(p, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise CalibrationError(f"{p}: not a readable .npy file ({exc.__class__.__name__})") from None
    if a.ndim != 2 or a.shape[1] not in (15, 17) or not len(a) or not np.issubdtype(a.dtype, np.number):
        raise CalibrationError(f"{p}: expected (N, 17) rows of a 3x5 [R|t|hwf] and near, far; got {a.dtype} {a.shape}")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        raise CalibrationError(f"{p}: non-finite values")
    P = a[:, :15].reshape(-1, 3, 5)
    h, w, f = P[0, :, 4]
    if not (f > 0 and h >= 1 and w >= 1 and h == int(h) and w == int(w)):
        raise CalibrationError(f"{p}: hwf = ({h}, {w}, {f}): expected a whole height and width and a positive focal")
    gl = np.tile(np.eye(4), (len(P), 1, 1))
    gl[:, :3, :3] = P[:, :, :3]
    gl[:, :3, 3] = P[:, :, 3] * unit_m
    det = np.linalg.det(gl[:, :3, :3])
    if not np.allclose(det, 1.0, atol=1e-4):
        bad = int(np.argmax(np.abs(det - 1.0)))
        raise CalibrationError(f"{p}: row {bad}: the 3x3 block is not a rotation (det {det[bad]:.6g})")
    bounds = a[:, 15:17] * unit_m if a.shape[1] == 17 else np.full((len(a), 2), np.nan)
    return cv_from_gl(gl), endonerf_camera(int(w), int(h), f), (int(w), int(h)), bounds


def resample_to_camera(image: np.ndarray, K_from: np.ndarray, K_to: np.ndarray, nearest: bool = False,
                       fill: float = 0) -> np.ndarray:
    """``image`` seen by camera ``K_from`` as camera ``K_to`` (same centre and axes) would see it, same size.

    A change of intrinsics only: each output pixel p' samples ``K_from K_to⁻¹ p'`` of the input.
    Depth values (z along the shared optical axis) are unchanged by it. ``nearest`` for depth and
    masks; ``fill`` where the output sees outside the input. Returns a copy of ``image`` when the
    two cameras are the same.
    """
    K_from, K_to = np.asarray(K_from, np.float64), np.asarray(K_to, np.float64)
    if np.allclose(K_from, K_to, rtol=0, atol=1e-9):
        return np.array(image, copy=True)
    h, w = image.shape[:2]
    M = K_from @ np.linalg.inv(K_to)  # output pixel -> input pixel
    flags = (cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR) | cv2.WARP_INVERSE_MAP
    return cv2.warpPerspective(image, M, (w, h), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=fill)


def endonerf_names(index: int) -> dict[str, str]:
    """File names of frame ``index`` in the three folders (EndoNeRF's own naming)."""
    stem = f"frame-{int(index):06d}"
    return {"images": f"{stem}.color.png", "depth": f"{stem}.depth.png", "masks": f"{stem}.mask.png"}


def write_endonerf_frame(folder: str | Path, index: int, rgb: np.ndarray, depth_m: np.ndarray | None,
                         tissue: np.ndarray | None, K_from: np.ndarray, K_to: np.ndarray) -> None:
    """Write one frame's colour, depth (16-bit mm) and mask (255 = tool) into an EndoNeRF folder.

    Args:
        rgb: (H, W, 3) uint8 RGB of camera ``K_from``; depth_m: (H, W) metres or None;
        tissue: (H, W) bool, True = tissue, or None (all tissue); K_to: the layout's camera
        (:func:`endonerf_camera`): everything is resampled onto it.
    """
    from t2m.io.workspace import atomic_write_image

    folder = Path(folder)
    names = endonerf_names(index)
    atomic_write_image(folder / "images" / names["images"], resample_to_camera(rgb, K_from, K_to))
    if depth_m is not None:
        d = resample_to_camera(np.asarray(depth_m, np.float32), K_from, K_to, nearest=True)
        atomic_write_image(folder / "depth" / names["depth"], depth_to_png(d))
    t = np.ones(rgb.shape[:2], bool) if tissue is None else np.asarray(tissue, bool)
    t = resample_to_camera(t.astype(np.uint8), K_from, K_to, nearest=True, fill=0) != 0  # outside: no tissue
    atomic_write_image(folder / "masks" / names["masks"], np.where(t, 0, 255).astype(np.uint8))


def _indexed(folder: Path, what: str) -> list[Path]:
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    if not files:
        raise SequenceError(f"{folder}: no {what} images")
    return files


class EndoNeRFFrames:
    """The files of an EndoNeRF folder, frame by frame in sorted-name order (how the loaders list them).

    Attributes:
        images, depth, masks: lists of paths (``depth`` / ``masks`` None when the folder has none).
        T_w_c: (N, 4, 4) poses (OpenCV axes, metres; :func:`read_poses_bounds`), K, size, bounds.

    Raises:
        SequenceError / CalibrationError naming the folder or file: a count that differs from
        the poses', unreadable ``poses_bounds.npy``.
    """

    def __init__(self, folder: str | Path, unit_m: float = ENDONERF_UNIT_M):
        self.folder = Path(folder)
        self.T_w_c, self.K, self.size, self.bounds = read_poses_bounds(self.folder / POSES_BOUNDS, unit_m)
        self.images = _indexed(self.folder / "images", "colour")
        n = len(self.T_w_c)
        self.depth = _indexed(self.folder / "depth", "depth") if (self.folder / "depth").is_dir() else None
        self.masks = _indexed(self.folder / "masks", "mask") if (self.folder / "masks").is_dir() else None
        for name, files in (("images", self.images), ("depth", self.depth), ("masks", self.masks)):
            if files is not None and len(files) != n:
                raise SequenceError(f"{self.folder / name}: {len(files)} files for the {n} poses of "
                                    f"{self.folder / POSES_BOUNDS}")

    def calibration(self) -> MonoCalibration:
        """The camera of the frames (no distortion), with ``poses_bounds.npy`` as its source."""
        return MonoCalibration(self.size, self.K.copy(), np.zeros(5), self.folder / POSES_BOUNDS)
