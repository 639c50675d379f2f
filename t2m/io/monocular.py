"""Monocular sequences and their one-camera calibration (``t2m run DATA --monocular``, ``docs/monocular.md``).

Layouts (the frames of the left view only)::

    seq/left/*.png                   left frames, natural name order (a right/ beside it is ignored)
    seq/video_frames/000000l.png     a StereoMIS PNG sequence: its left frames
    seq/seq.mp4 (or a video path)    a plain video; a StereoMIS stacked video (its calibration is a
                                     stereo one) gives its top half, the left view
    seq/masks/<frame stem>.png       optional; nonzero = tissue
    seq/images/ + poses_bounds.npy   an EndoNeRF folder (:func:`open_endonerf`): images/, depth/, masks/
                                     (255 = tool), the camera and poses of poses_bounds.npy
    seq/groundtruth.txt              optional; T_w_c of the camera, one line per frame

Calibrations (:func:`read_mono_calibration`; found in the folder by :data:`MONO_CALIBRATION_NAMES`):

* a StereoMIS ``StereoCalibration.ini``: its ``[StereoLeft]`` (``[StereoRight]`` may be absent);
* an OpenCV FileStorage YAML/XML with ``K`` (or ``M1``, ``camera_matrix``, ``cameraMatrix``) and
  ``D`` (or ``D1``, ``distortion_coefficients``, ``dist_coeffs``, ``distCoeffs``) and the image size;
* a small t2m YAML (:func:`write_mono_calibration`)::

      camera: monocular
      width: 320
      height: 256
      fx: 228.5
      fy: 228.5
      cx: 159.5
      cy: 127.5
      dist: [0, 0, 0, 0, 0]     # optional, OpenCV order

Every error names the file.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from t2m.errors import CalibrationError, SequenceError
from t2m.geometry.rig import Frame, MonoCalibration, validate_mono_calibration
from t2m.io.calibration import check_rig
from t2m.io.sources import (IMAGE_EXTENSIONS, VIDEO_EXTENSIONS, FrameSource, _find_video, _mask_paths, list_folder,
                            _to_rgb_float, native_image_size, natural_key, read_image_rgb)

__all__ = ["MONO_CALIBRATION_NAMES", "read_mono_calibration", "write_mono_calibration", "find_mono_calibration",
           "MonoImagesSource", "MonoVideoSource", "open_mono_sequence", "open_endonerf", "write_depth_fits",
           "read_depth_fits", "DEPTH_FITS_FILE"]

log = logging.getLogger(__name__)

#: Calibration file names tried in a monocular sequence folder, in order.
MONO_CALIBRATION_NAMES = ("camera.yaml", "camera.yml", "StereoCalibration.ini", "stereo_calibration.ini",
                          "endoscope_calibration.yaml", "calibration.yaml", "calibration.yml", "calibration.xml")
_K_NODES = ("K", "M1", "camera_matrix", "cameraMatrix", "M")
_D_NODES = ("D", "D1", "distortion_coefficients", "dist_coeffs", "distCoeffs")
_T2M_KEYS = ("width", "height", "fx", "fy", "cx", "cy")


# --------------------------------------------------------------------------- calibration

def _read_ini_left(path: Path) -> tuple[MonoCalibration, bool]:
    import configparser

    from t2m.io.calibration import _IniNumbers

    parser = configparser.ConfigParser(interpolation=None)
    parser.optionxform = str
    try:
        with open(path, encoding="utf-8-sig") as f:
            parser.read_file(f)
    except (configparser.Error, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path}: not a valid INI file ({str(exc).strip().splitlines()[0]})") from None
    if not parser.has_section("StereoLeft"):
        found = ", ".join(parser.sections()) or "none"
        raise CalibrationError(f"{path}: missing section [StereoLeft] (found: {found})")
    num = _IniNumbers(parser, path)
    K, dist = num.intrinsics("StereoLeft")
    return MonoCalibration(num.size("StereoLeft"), K, dist, path), parser.has_section("StereoRight")


def _read_t2m_yaml(data: dict, path: Path) -> MonoCalibration:
    missing = [k for k in _T2M_KEYS if k not in data]
    if missing:
        raise CalibrationError(f"{path}: missing key {missing[0]} (a t2m camera YAML has {', '.join(_T2M_KEYS)}, "
                               "and optionally dist)")
    try:
        vals = {k: float(data[k]) for k in _T2M_KEYS}
        dist = np.asarray(data.get("dist", []) or [], np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise CalibrationError(f"{path}: {', '.join(_T2M_KEYS)} and dist must be numbers") from None
    for k in ("width", "height"):
        if not (np.isfinite(vals[k]) and vals[k] > 0 and vals[k] == int(vals[k])):
            raise CalibrationError(f"{path}: {k} must be a positive whole number of pixels, got {data[k]!r}")
    if not all(np.isfinite(vals[k]) for k in _T2M_KEYS):
        raise CalibrationError(f"{path}: non-finite intrinsics")
    K = np.array([[vals["fx"], 0.0, vals["cx"]], [0.0, vals["fy"], vals["cy"]], [0.0, 0.0, 1.0]])
    return MonoCalibration((int(vals["width"]), int(vals["height"])), K, dist, path)


def _read_opencv_mono(path: Path, image_size: tuple[int, int] | None) -> tuple[MonoCalibration, bool]:
    from t2m.io.calibration import _checked_size, _fs_array, _fs_open, _fs_size

    fs = _fs_open(path)
    try:
        found = {}
        for role, names in (("K", _K_NODES), ("D", _D_NODES)):
            for name in names:
                a = _fs_array(fs, name)
                if a is not None:
                    found[role] = (name, a)
                    break
        stereo = _fs_array(fs, "M2") is not None
        size = _fs_size(fs, path)
    finally:
        fs.release()
    if "K" not in found:
        raise CalibrationError(f"{path}: no camera matrix (expected one of the nodes {', '.join(_K_NODES)})")
    name, K = found["K"]
    if K.size != 9 or not np.all(np.isfinite(K)):
        raise CalibrationError(f"{path}: node {name} must be a finite 3x3 matrix, got shape {K.shape}")
    dist = np.zeros(0)
    if "D" in found:
        dname, dist = found["D"]
        if not np.all(np.isfinite(dist)):
            raise CalibrationError(f"{path}: node {dname} has non-numeric or non-finite values")
    size = _checked_size(size, image_size, path)
    return MonoCalibration(size, K.reshape(3, 3), dist.reshape(-1), path), stereo


def read_mono_calibration(path: str | Path, image_size: tuple[int, int] | None = None
                          ) -> tuple[MonoCalibration, bool]:
    """(the camera, whether the file describes a stereo rig) of a calibration file (see the module docstring).

    Args:
        path: ``.ini`` (StereoMIS ``[StereoLeft]``), ``.yaml``/``.yml``/``.xml`` (OpenCV or t2m YAML).
        image_size: (width, height) for an OpenCV file without a size.

    Raises:
        CalibrationError: a missing file, an unknown format, a missing key or node, bad values, a pixel
            aspect ratio no camera has (:func:`~t2m.io.calibration.check_rig`; ``T2M_RIG=any``: a warning).
    """
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: calibration file not found")
    ext = path.suffix.lower()
    head = path.read_bytes()[:4096].decode("utf-8", errors="replace")
    if ext == ".ini" or "[StereoLeft]" in head:
        calib, stereo = _read_ini_left(path)
    elif ext in (".yaml", ".yml", ".xml") or head.lstrip().startswith(("%YAML", "<?xml")):
        data = None
        if not head.lstrip().startswith(("%YAML", "<?xml", "<opencv_storage")):
            try:
                data = yaml.safe_load(path.read_text(encoding="utf-8-sig"))
            except (yaml.YAMLError, UnicodeDecodeError, ValueError):
                data = None
        if isinstance(data, dict) and "fx" in data:
            calib, stereo = _read_t2m_yaml(data, path), False
        else:
            calib, stereo = _read_opencv_mono(path, image_size)
    else:
        raise CalibrationError(f"{path}: unknown calibration format (expected a StereoMIS .ini, an OpenCV "
                               "FileStorage .yaml/.xml or a t2m camera .yaml)")
    return check_rig(validate_mono_calibration(calib, path), path), stereo


def write_mono_calibration(path: str | Path, calib: MonoCalibration) -> None:
    """Write ``calib`` as a t2m camera YAML (atomically); :func:`read_mono_calibration` reads it back exactly."""
    from t2m.io.workspace import atomic_write_text

    calib = validate_mono_calibration(calib, f"write_mono_calibration({path})")
    K = calib.K
    data = {"camera": "monocular", "width": int(calib.image_size[0]), "height": int(calib.image_size[1]),
            "fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
            "dist": [float(v) for v in np.asarray(calib.dist).reshape(-1)]}
    atomic_write_text(path, yaml.safe_dump(data, sort_keys=False))


def find_mono_calibration(folder: str | Path) -> Path:
    """The calibration file of a monocular sequence folder (:data:`MONO_CALIBRATION_NAMES`)."""
    folder = Path(folder)
    for name in MONO_CALIBRATION_NAMES:
        if (folder / name).is_file():
            return folder / name
    raise CalibrationError(f"{folder}: no calibration file found (looked for {', '.join(MONO_CALIBRATION_NAMES[:5])}, "
                           "...; pass the camera's intrinsics as camera.yaml)")


# --------------------------------------------------------------------------- sources

class _MonoSource(FrameSource):
    """A :class:`~t2m.io.sources.FrameSource` of one view: frames have ``right = None``."""

    def _read_left(self, i: int) -> np.ndarray:
        raise NotImplementedError

    def _read_pair(self, i: int) -> tuple[np.ndarray, None]:
        return self._read_left(i), None

    def _make_frame(self, i: int, left: np.ndarray, right: Any) -> Frame:
        mask = self._mask(i)
        if self._resize is not None:
            left = cv2.resize(left, self._resize, interpolation=cv2.INTER_AREA)
            if mask is not None:
                mask = cv2.resize(mask.astype(np.uint8), self._resize, interpolation=cv2.INTER_NEAREST) != 0
        return Frame(index=i, left=left, right=None, mask=mask, timestamp=float(i))


class MonoImagesSource(_MonoSource):
    """Left frames from image files (a ``left/`` folder, or StereoMIS ``NNNNNNl.png``), in the given order."""

    layout = "mono-images"

    def __init__(self, path: Path, images: list[Path], calibration: MonoCalibration, **kwargs: Any):
        self._native = native_image_size(path, images[0] if images else None)
        self._images = images
        super().__init__(path, calibration, **kwargs)

    def __len__(self) -> int:
        return len(self._images)

    @property
    def native_size(self) -> tuple[int, int]:
        return self._native

    def _image_files(self, i: int) -> list[Path]:
        return [self._images[i]]

    def _read_left(self, i: int) -> np.ndarray:
        img = read_image_rgb(self._images[i])
        if (img.shape[1], img.shape[0]) != self._native:
            raise SequenceError(f"{self._images[i]}: image is {img.shape[1]}x{img.shape[0]}, expected "
                                f"{self._native[0]}x{self._native[1]} like the first frame")
        return img


class MonoVideoSource(_MonoSource):
    """A plain video (or the top half of a stacked StereoMIS video, ``stacked=True``), decoded lazily."""

    layout = "mono-video"

    def __init__(self, video: Path, calibration: MonoCalibration, stacked: bool = False, **kwargs: Any):
        self._video, self._stacked = Path(video), bool(stacked)
        cap = cv2.VideoCapture(str(self._video))
        if not cap.isOpened():
            raise SequenceError(f"{self._video}: OpenCV cannot open this video")
        n = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
        w, h = int(round(cap.get(cv2.CAP_PROP_FRAME_WIDTH))), int(round(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        self.fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        cap.release()
        if n <= 0 or w <= 0 or h <= 0:
            raise SequenceError(f"{self._video}: the video reports no frames or no frame size")
        self._n, self._view = n, (w, h // 2 if stacked else h)
        self._cap, self._next = None, 0
        super().__init__(self._video, calibration, **kwargs)

    def __len__(self) -> int:
        return self._n

    @property
    def native_size(self) -> tuple[int, int]:
        return self._view

    def _read_left(self, i: int) -> np.ndarray:
        if self._cap is None:
            self._cap, self._next = cv2.VideoCapture(str(self._video)), 0
        if i != self._next:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, i)
        ok, img = self._cap.read()
        if not ok or img is None:
            self.close()
            raise SequenceError(f"{self._video}: could not decode frame {i} of {self._n}")
        self._next = i + 1
        rgb = _to_rgb_float(img, self._video)
        return np.ascontiguousarray(rgb[: self._view[1]])

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap, self._next = None, 0


def _left_images(path: Path) -> tuple[Path, list[Path]] | None:
    """(folder, left image files) of a ``left/`` folder or StereoMIS ``video_frames/``, or None."""
    if (path / "left").is_dir():
        imgs = sorted((p for p in list_folder(path / "left") if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS),
                      key=natural_key)
        if not imgs:
            raise SequenceError(f"{path / 'left'}: no images found")
        return path, imgs
    if (path / "video_frames").is_dir():
        imgs = [p for p in list_folder(path / "video_frames")
                if p.suffix.lower() in IMAGE_EXTENSIONS and p.stem[:-1].isdigit() and p.stem.endswith("l")]
        if not imgs:
            raise SequenceError(f"{path / 'video_frames'}: no NNNNNNl.png left frames found")
        return path, sorted(imgs, key=lambda p: int(p.stem[:-1]))
    return None


def open_mono_sequence(path: str | Path, calibration: MonoCalibration | str | Path | None = None,
                       size: tuple[int, int] | None = None, mask_polarity: str | None = None) -> FrameSource:
    """Open the left view of a sequence (layouts in the module docstring).

    Args:
        path: a sequence folder or a video file.
        calibration: a :class:`MonoCalibration` or a file; default the folder's (:func:`find_mono_calibration`).
        size: (width, height) to resize frames to, or None.
        mask_polarity: what a nonzero pixel of ``masks/`` marks; None: the layout's own (``tool`` in an
            EndoNeRF folder, else ``tissue``).

    Raises:
        SequenceError: no frames, unreadable images, missing masks, a pose count that differs.
        CalibrationError: no or a malformed calibration.
    """
    path = Path(path)
    if not path.exists():
        raise SequenceError(f"{path}: no such file or folder")
    from t2m.io.endonerf import is_endonerf

    if is_endonerf(path):
        return open_endonerf(path, calibration, size, mask_polarity or "tool")
    mask_polarity = mask_polarity or "tissue"
    if path.is_file():
        if path.suffix.lower() not in VIDEO_EXTENSIONS:
            raise SequenceError(f"{path}: not a sequence folder or a video ({', '.join(VIDEO_EXTENSIONS)})")
        folder, video, images = path.parent, path, None
    else:
        folder = path
        found = _left_images(path)
        images = None if found is None else found[1]
        video = None if found is not None else _find_video(path)
        if images is None and video is None:
            raise SequenceError(f"{path}: no frames found (expected left/ images, video_frames/NNNNNNl.png or a video)")
    if isinstance(calibration, MonoCalibration):
        calib, stereo = calibration, False
    else:
        file = find_mono_calibration(folder) if calibration is None else Path(calibration)
        calib, stereo = read_mono_calibration(file)
    masks_dir = folder / "masks"
    kwargs: dict[str, Any] = {
        "groundtruth": folder / "groundtruth.txt" if (folder / "groundtruth.txt").is_file() else None, "size": size,
        "mask_polarity": mask_polarity}
    if images is not None:
        kwargs["mask_paths"] = _mask_paths(masks_dir, [f"{p.stem}.png" for p in images]) if masks_dir.is_dir() else None
        return MonoImagesSource(folder, images, calib, **kwargs)
    cap = cv2.VideoCapture(str(video))
    n = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT))) if cap.isOpened() else 0
    cap.release()
    # a stereo calibration with a video: StereoMIS' stacked layout, the left view on top
    kwargs["mask_paths"] = (_mask_paths(masks_dir, [f"{i:06d}l.png" for i in range(n)])
                            if masks_dir.is_dir() and stereo else
                            _mask_paths(masks_dir, [f"{i:06d}.png" for i in range(n)]) if masks_dir.is_dir() else None)
    return MonoVideoSource(video, calib, stacked=stereo, **kwargs)


def open_endonerf(path: str | Path, calibration: MonoCalibration | str | Path | None = None,
                  size: tuple[int, int] | None = None, mask_polarity: str = "tool") -> FrameSource:
    """An EndoNeRF folder (:mod:`t2m.io.endonerf`) as a monocular sequence.

    The frames are ``images/`` in name order, the camera the loaders build from ``poses_bounds.npy``
    (its ``hwf``; a ``calibration`` given instead wins, ``poses_bounds.npy`` itself names the default),
    the masks ``masks/`` with EndoNeRF's polarity (255 = tool) unless ``mask_polarity`` says otherwise,
    and the poses of ``poses_bounds.npy`` the sequence's ground truth (:attr:`FrameSource.poses`).
    Its ``depth/`` maps are read by :class:`t2m.io.depth.DepthFolder`.
    """
    from t2m.io.endonerf import POSES_BOUNDS, EndoNeRFFrames

    files = EndoNeRFFrames(path)
    if isinstance(calibration, MonoCalibration):
        calib = calibration
    elif calibration is None or Path(calibration).name == POSES_BOUNDS:
        calib = files.calibration()
    else:
        calib = read_mono_calibration(calibration)[0]
    source = MonoImagesSource(Path(path), files.images, calib, mask_paths=files.masks, size=size,
                              mask_polarity=mask_polarity)
    source.layout = "endonerf"
    source._poses = files.T_w_c
    return source



# --------------------------------------------------------------------------- WS/depth_fits.csv

#: Columns of ``WS/depth_fits.csv`` (:class:`t2m.frontend.monodepth.DepthFit`).
DEPTH_FITS_COLUMNS = ("frame", "scale", "shift", "status", "n_points", "n_inliers", "residual")
DEPTH_FITS_FILE = "depth_fits.csv"


def write_depth_fits(path: str | Path, fits: list[Any]) -> Path:
    """``WS/depth_fits.csv``: the per-frame affine map of a monocular run (one :class:`DepthFit` a line), atomically."""
    from t2m.io.workspace import atomic_write_text

    lines = [",".join(DEPTH_FITS_COLUMNS)]
    for f in fits:
        lines.append(f"{f.frame},{f.scale!r},{f.shift!r},{f.status},{f.n_points},{f.n_inliers},{f.residual!r}")
    atomic_write_text(path, "\n".join(lines) + "\n")
    return Path(path)


def read_depth_fits(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a ``depth_fits.csv`` (InputError naming the file and line when malformed)."""
    import csv

    path = Path(path)
    if not path.is_file():
        raise SequenceError(f"{path}: not found")
    rows = []
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        if tuple(reader.fieldnames or ()) != DEPTH_FITS_COLUMNS:
            raise SequenceError(f"{path}: expected the columns {','.join(DEPTH_FITS_COLUMNS)}")
        for n, row in enumerate(reader, start=2):
            try:
                rows.append({"frame": int(row["frame"]), "scale": float(row["scale"]), "shift": float(row["shift"]),
                             "status": row["status"], "n_points": int(row["n_points"]),
                             "n_inliers": int(row["n_inliers"]), "residual": float(row["residual"])})
            except (TypeError, ValueError):
                raise SequenceError(f"{path}: line {n}: malformed row") from None
    return rows
