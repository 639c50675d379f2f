"""Frame sources: StereoMIS videos and PNG frames, and plain ``left/`` + ``right/`` folders.

Every layout is read through one interface, :class:`FrameSource`: its length,
frame size, calibration, optional tool masks and optional ground-truth poses,
and frames yielded lazily (a video is decoded one frame at a time, never held
in memory). :func:`open_sequence` detects the layout of a sequence folder.

Layouts (see ``docs/formats.md``)::

    seq/StereoCalibration.ini          (or an OpenCV endoscope_calibration.yaml, calibration.yaml, ...)
    seq/seq.mp4                        stacked video: left view on top, right below   -> StereoMISVideoSource
    seq/video_frames/000000l.png ...   + 000000r.png                                 -> StereoMISFramesSource
    seq/left/*.png  seq/right/*.png    paired by sorted name                          -> FolderSource
    seq/masks/000000l.png ...          optional; nonzero = tissue (``mask_polarity="tool"``: nonzero = tool)
    seq/groundtruth.txt                optional; ``frame tx ty tz qx qy qz qw``, T_w_c of the left camera

Frames are float32 RGB in [0, 1] (OpenCV's BGR is converted here), masks bool
with True = tissue.
"""

from __future__ import annotations

import abc
import logging
import re
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from t2m.errors import InputError, SequenceError
from t2m.geometry.rig import Frame, StereoCalibration
from t2m.io.calibration import find_calibration, read_calibration
from t2m.io.trajectory import read_tum

log = logging.getLogger(__name__)

#: A mask with less tissue than this fraction of the frame is warned about (once a sequence): most
#: likely a mask of the other polarity (tool = nonzero), which leaves almost nothing to use.
MIN_TISSUE_FRACTION = 0.1

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mkv", ".mov", ".m4v")
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".ppm", ".pgm")
_FRAME_RE = re.compile(r"^(\d+)([lr])$")
_DIGITS = re.compile(r"(\d+)")


def list_folder(folder: Path) -> list[Path]:
    """The entries of ``folder``; a SequenceError naming it when it cannot be listed (no read permission, I/O error)."""
    try:
        return list(Path(folder).iterdir())
    except OSError as exc:
        raise SequenceError(f"{folder}: cannot list this folder ({exc.strerror or exc})") from None


def natural_key(path: Path) -> tuple:
    """Sort key of a file name with its digit runs compared as numbers: frame2 < frame10 (unpadded names).

    Zero-padded names sort as they do by plain name; ties (``a1`` / ``a01``) fall back to the name.
    """
    parts = _DIGITS.split(path.name)
    return tuple((0, int(p), "") if i % 2 else (1, 0, p) for i, p in enumerate(parts)), path.name
#: Largest |calibration width x (frame height / calibration height) - frame width|, px,
#: for which a calibration at another size is rescaled rather than refused.
ASPECT_TOL_PX = 1.0


def _to_rgb_float(img: np.ndarray | None, path: Path) -> np.ndarray:
    """An OpenCV image (BGR[A] or grey, uint8/uint16/float) as (H, W, 3) float32 RGB in [0, 1]."""
    if img is None or img.size == 0:
        raise SequenceError(f"{path}: unreadable or corrupt image")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        raise SequenceError(f"{path}: expected 1, 3 or 4 channels, got {img.shape[2]}")
    if img.dtype == np.uint8:
        return img.astype(np.float32) / np.float32(255.0)
    if img.dtype == np.uint16:
        return img.astype(np.float32) / np.float32(65535.0)
    if np.issubdtype(img.dtype, np.floating):
        return np.clip(img.astype(np.float32), 0.0, 1.0)
    raise SequenceError(f"{path}: unsupported image dtype {img.dtype}")


def read_image_rgb(path: str | Path) -> np.ndarray:
    """Read an image file as (H, W, 3) float32 RGB in [0, 1].

    Raises:
        SequenceError: the file is missing, unreadable or corrupt.
    """
    path = Path(path)
    if not path.is_file():
        raise SequenceError(f"{path}: image file not found")
    return _to_rgb_float(cv2.imread(str(path), cv2.IMREAD_UNCHANGED), path)


def native_image_size(path: Path, first: Path | None) -> tuple[int, int]:
    """(width, height) of a sequence's first image file (its native size); SequenceError when there is none."""
    if first is None:
        raise SequenceError(f"{path}: no frames found")
    img = cv2.imread(str(first), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise SequenceError(f"{first}: unreadable or corrupt image")
    return int(img.shape[1]), int(img.shape[0])


#: What a nonzero mask pixel marks: ``tissue`` (t2m, StereoMIS, nerfstudio) or ``tool`` (EndoNeRF).
MASK_POLARITIES = ("tissue", "tool")
#: Frame 0's mask with less tissue than this fraction of its pixels looks inverted (tools cover far less).
INVERTED_MASK_TISSUE = 0.5


def read_mask(path: str | Path, polarity: str = "tissue") -> np.ndarray:
    """Read a mask image as (H, W) bool, True = tissue.

    Args:
        polarity: ``tissue``: a pixel is tissue where any channel is nonzero; ``tool``: where all are zero.

    Raises:
        SequenceError: the file is missing, unreadable or corrupt.
        InputError: an unknown ``polarity``.
    """
    if polarity not in MASK_POLARITIES:
        raise InputError(f"mask polarity {polarity!r}: expected one of {', '.join(MASK_POLARITIES)}")
    path = Path(path)
    if not path.is_file():
        raise SequenceError(f"{path}: mask file not found")
    m = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if m is None or m.size == 0:
        raise SequenceError(f"{path}: unreadable or corrupt mask image")
    if m.ndim == 3:
        m = m.max(axis=2)
    return (m != 0) if polarity == "tissue" else (m == 0)


def warn_if_inverted(mask: np.ndarray, path: Path, polarity: str) -> bool:
    """Log one warning when frame 0's tissue mask (True = tissue) is mostly not tissue; True if it did."""
    frac = float(np.mean(mask)) if mask.size else 1.0
    if frac >= INVERTED_MASK_TISSUE:
        return False
    other = "tool" if polarity == "tissue" else "tissue"
    log.warning("%s: only %.0f%% of frame 0 is tissue with --mask-polarity %s (nonzero = %s): the masks look "
                "inverted; if nonzero marks the %s, pass --mask-polarity %s", path, 100 * frac, polarity,
                polarity, other, other)
    return True


def calibration_for_frames(
    calibration: StereoCalibration, frame_size: tuple[int, int], where_frames: str | Path = "the frames"
) -> StereoCalibration:
    """The calibration at the frames' size: unchanged, rescaled, or a clear error.

    A calibration made at another resolution of the same sensor (StereoMIS
    calibrated at 1280x1024, frames exported at 640x512) has the same aspect
    ratio: its intrinsics are rescaled (:meth:`StereoCalibration.resized`) with a
    warning. A different aspect ratio means a crop or the wrong file, which no
    scaling can fix.

    Args:
        calibration: the rig as read from its file.
        frame_size: (width, height) of the frames, px.
        where_frames: the frames' path, named in messages.

    Raises:
        SequenceError: the aspect ratios differ by more than
            :data:`ASPECT_TOL_PX` (width predicted from the height scale).
    """
    cw, ch = (int(v) for v in calibration.image_size)
    fw, fh = (int(v) for v in frame_size)
    if (cw, ch) == (fw, fh):
        return calibration
    where = calibration.source if calibration.source is not None else "calibration"
    if abs(cw * fh / ch - fw) > ASPECT_TOL_PX:
        raise SequenceError(
            f"{where}: calibration is for {cw}x{ch} images but the frames in {where_frames} are {fw}x{fh}, "
            f"a different aspect ratio ({cw / ch:.4f} vs {fw / fh:.4f}); intrinsics cannot be rescaled "
            "across a crop: use the calibration of these frames"
        )
    log.warning(
        "%s: calibration is for %dx%d images, the frames in %s are %dx%d: intrinsics rescaled by %.4g x %.4g",
        where, cw, ch, where_frames, fw, fh, fw / cw, fh / ch,
    )
    return calibration.resized(fw, fh)


class FrameSource(abc.ABC):
    """A stereo sequence: frames, calibration, and optional masks and ground-truth poses.

    Subclasses implement :meth:`__len__`, :attr:`size` and :meth:`_read_pair`;
    everything else (masks, poses, iteration, validation) is shared.

    Args:
        path: the sequence folder (or video file) this source reads.
        calibration: the rig; at the frame size, or at another size of the same
            aspect ratio (then rescaled, see :func:`calibration_for_frames`).
        mask_paths: one mask file per frame (``None``: no masks).
        groundtruth: a ``groundtruth.txt`` with one pose per frame, or None.
        size: (width, height) to resize frames (and masks, and the calibration)
            to on read, or None for the native size.

    Attributes:
        layout: short name of the layout (``"stereomis-video"``, ``"stereomis-frames"``, ``"folders"``).
    """

    layout = "abstract"

    def __init__(
        self,
        path: Path,
        calibration: StereoCalibration,
        mask_paths: list[Path] | None = None,
        groundtruth: Path | None = None,
        size: tuple[int, int] | None = None,
        mask_polarity: str = "tissue",
    ):
        self._path = Path(path)
        self._mask_paths = mask_paths
        self.mask_polarity = mask_polarity
        native = self.native_size
        calibration = calibration_for_frames(calibration, native, self._path)
        if size is not None:
            size = (int(size[0]), int(size[1]))
            if size[0] <= 0 or size[1] <= 0:
                raise InputError(f"size: expected positive WxH, got {size[0]}x{size[1]}")
            if size == tuple(native):
                size = None
        self._resize = size
        self._calibration = calibration if size is None else calibration.resized(*size)
        if mask_paths is not None:
            if len(mask_paths) != len(self):
                raise SequenceError(f"{self._path}: {len(mask_paths)} masks for {len(self)} frames")
            if mask_paths:
                m = read_mask(mask_paths[0], mask_polarity)
                if (m.shape[1], m.shape[0]) != tuple(native):
                    raise SequenceError(
                        f"{mask_paths[0]}: mask is {m.shape[1]}x{m.shape[0]} but the frames are {native[0]}x{native[1]}"
                    )
                warn_if_inverted(m, mask_paths[0], mask_polarity)
        self._poses = None
        if groundtruth is not None:
            _, T_w_c = read_tum(groundtruth)
            if len(T_w_c) != len(self):
                raise SequenceError(
                    f"{groundtruth}: {len(T_w_c)} poses but the sequence has {len(self)} frames "
                    "(groundtruth.txt needs one line per frame)"
                )
            self._poses = T_w_c

    # -- what subclasses provide ------------------------------------------------------
    @abc.abstractmethod
    def __len__(self) -> int:
        """Number of stereo frames."""

    @property
    @abc.abstractmethod
    def native_size(self) -> tuple[int, int]:
        """(width, height) of each view as stored, px."""

    @abc.abstractmethod
    def _read_pair(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame ``i`` as two (H, W, 3) float32 RGB images at the native size."""

    # -- shared interface --------------------------------------------------------------
    @property
    def path(self) -> Path:
        """The sequence folder or video file."""
        return self._path

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the frames this source yields, px."""
        return self._resize if self._resize is not None else tuple(self.native_size)

    @property
    def calibration(self) -> StereoCalibration:
        """The rig, at :attr:`size`."""
        return self._calibration

    @property
    def has_masks(self) -> bool:
        """True when every frame has a tool mask."""
        return self._mask_paths is not None

    @property
    def poses(self) -> np.ndarray | None:
        """(N, 4, 4) float64 ground-truth ``T_w_c`` of the left camera (metres), or None."""
        return None if self._poses is None else self._poses.copy()

    def _check_index(self, i: int) -> int:
        n = len(self)
        if not isinstance(i, (int, np.integer)) or not 0 <= int(i) < n:
            raise InputError(f"{self._path}: frame index {i!r} out of range [0, {n})")
        return int(i)

    def _mask(self, i: int) -> np.ndarray | None:
        if self._mask_paths is None:
            return None
        p = self._mask_paths[i]
        m = read_mask(p, self.mask_polarity)
        w, h = self.native_size
        if m.shape != (h, w):
            raise SequenceError(f"{p}: mask is {m.shape[1]}x{m.shape[0]} but the frames are {w}x{h}")
        if not getattr(self, "_mask_warned", False) and m.mean() < MIN_TISSUE_FRACTION:
            self._mask_warned = True  # once a sequence: an inverted mask folder is inverted throughout
            log.warning("%s: marks %.0f %% of the frame as tool (0 = tool, nonzero = tissue); an inverted mask? "
                        "Such frames leave almost nothing to track or map", p, 100.0 * (1.0 - float(m.mean())))
        return m

    def frame_files(self, i: int) -> list[Path]:
        """The files frame ``i`` is read from: its images (a video: the video) and its mask."""
        files = self._image_files(self._check_index(i))
        return files + ([self._mask_paths[i]] if self._mask_paths is not None else [])

    def _image_files(self, i: int) -> list[Path]:
        return [self._path] if self._path.is_file() else []  # a video source reads its one file

    def _make_frame(self, i: int, left: np.ndarray, right: np.ndarray) -> Frame:
        mask = self._mask(i)
        if self._resize is not None:
            left = cv2.resize(left, self._resize, interpolation=cv2.INTER_AREA)
            right = cv2.resize(right, self._resize, interpolation=cv2.INTER_AREA)
            if mask is not None:
                mask = cv2.resize(mask.astype(np.uint8), self._resize, interpolation=cv2.INTER_NEAREST) != 0
        return Frame(index=i, left=left, right=right, mask=mask, timestamp=float(i))

    def frame(self, i: int) -> Frame:
        """Random access to frame ``i`` (0-based).

        Raises:
            InputError: ``i`` out of range. SequenceError: the frame cannot be read.
        """
        i = self._check_index(i)
        left, right = self._read_pair(i)
        return self._make_frame(i, left, right)

    def __iter__(self) -> Iterator[Frame]:
        """Yield every frame in order, reading one at a time."""
        for i in range(len(self)):
            yield self.frame(i)

    def close(self) -> None:
        """Release open files (a video capture); the source reopens them when read again."""

    def __enter__(self) -> "FrameSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        w, h = self.size
        return f"{type(self).__name__}({str(self._path)!r}, frames={len(self)}, size={w}x{h})"


def _check_same_size(a: np.ndarray, b: np.ndarray, pa: Path, pb: Path) -> None:
    if a.shape != b.shape:
        raise SequenceError(
            f"{pb}: size {b.shape[1]}x{b.shape[0]} differs from its partner {pa} ({a.shape[1]}x{a.shape[0]})"
        )


class StereoMISVideoSource(FrameSource):
    """A stacked stereo video (left view on top, right below), decoded lazily.

    One ``cv2.VideoCapture`` stays open; iterating reads frames sequentially,
    :meth:`frame` seeks when asked for a frame other than the next one (seeking
    is exact for intra-only codecs and may cost a decode from a key frame otherwise).

    Args:
        video: the ``.mp4``/``.avi`` file.
        calibration: the rig at (video width, video height / 2), or rescalable to it.
        mask_paths, groundtruth, size: as :class:`FrameSource`.

    Raises:
        SequenceError: the video cannot be opened, has no frames, or an odd height.
    """

    layout = "stereomis-video"

    def __init__(self, video: str | Path, calibration: StereoCalibration, **kwargs):
        self._video = Path(video)
        cap = self._open()
        try:
            n = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
            w = int(round(cap.get(cv2.CAP_PROP_FRAME_WIDTH)))
            h = int(round(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
            self.fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        finally:
            cap.release()
        if n <= 0:
            raise SequenceError(f"{self._video}: the video reports no frames")
        if w <= 0 or h <= 0:
            raise SequenceError(f"{self._video}: the video reports no frame size")
        if h % 2:
            raise SequenceError(
                f"{self._video}: frame height {h} is odd; a StereoMIS video stacks the left view on top "
                "of the right view, so its height must be even"
            )
        self._n = n
        self._view = (w, h // 2)
        self._cap: cv2.VideoCapture | None = None
        self._next = 0
        super().__init__(self._video, calibration, **kwargs)

    @property
    def video(self) -> Path:
        """The stacked video file."""
        return self._video

    def _open(self) -> cv2.VideoCapture:
        if not self._video.is_file():
            raise SequenceError(f"{self._video}: video file not found")
        cap = cv2.VideoCapture(str(self._video))
        if not cap.isOpened():
            raise SequenceError(f"{self._video}: OpenCV cannot open this video")
        return cap

    def __len__(self) -> int:
        return self._n

    @property
    def native_size(self) -> tuple[int, int]:
        return self._view

    def _read_pair(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        if self._cap is None or (i == 0 and self._next > 0):  # back to frame 0: reopen (a seek there can fail)
            self.close()
            self._cap = self._open()
            self._next = 0
        seeked = i != self._next
        if seeked:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, i)
        ok, img = self._cap.read()
        if (not ok or img is None) and seeked:  # some containers (a 1- or 2-frame mp4) do not seek: decode up to i
            self.close()
            self._cap = self._open()
            for _ in range(i):
                self._cap.grab()
            ok, img = self._cap.read()
        if not ok or img is None:
            self.close()
            raise SequenceError(f"{self._video}: could not decode frame {i} of {self._n}")
        self._next = i + 1
        w, hv = self._view
        if img.shape[:2] != (2 * hv, w):
            raise SequenceError(f"{self._video}: frame {i} is {img.shape[1]}x{img.shape[0]}, expected {w}x{2 * hv}")
        rgb = _to_rgb_float(img, self._video)
        return np.ascontiguousarray(rgb[:hv]), np.ascontiguousarray(rgb[hv:])

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
            self._next = 0


class _PairedFilesSource(FrameSource):
    """Shared reader for layouts with one image file per view and frame."""

    def __init__(self, path: Path, pairs: list[tuple[Path, Path]], calibration: StereoCalibration, **kwargs):
        self._native = native_image_size(path, pairs[0][0] if pairs else None)
        self._pairs = pairs
        super().__init__(path, calibration, **kwargs)

    def __len__(self) -> int:
        return len(self._pairs)

    @property
    def native_size(self) -> tuple[int, int]:
        return self._native

    def _image_files(self, i: int) -> list[Path]:
        return list(self._pairs[i])

    @property
    def frame_paths(self) -> list[tuple[Path, Path]]:
        """(left, right) image path of each frame."""
        return list(self._pairs)

    def _read_pair(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        pl, pr = self._pairs[i]
        left, right = read_image_rgb(pl), read_image_rgb(pr)
        w, h = self._native
        if left.shape[:2] != (h, w):
            raise SequenceError(
                f"{pl}: image is {left.shape[1]}x{left.shape[0]}, expected {w}x{h} like the first frame"
            )
        _check_same_size(left, right, pl, pr)
        return left, right


class StereoMISFramesSource(_PairedFilesSource):
    """StereoMIS PNG frames: ``video_frames/NNNNNNl.png`` + ``NNNNNNr.png``.

    Args:
        folder: the ``video_frames`` folder.
        calibration, mask_paths, groundtruth, size: as :class:`FrameSource`.

    Raises:
        SequenceError: no frames, or a left frame without its right partner (or
            the reverse); the message names the first offending file.
    """

    layout = "stereomis-frames"

    def __init__(self, folder: str | Path, calibration: StereoCalibration, **kwargs):
        folder = Path(folder)
        self.frames_dir = folder
        pairs = self.find_pairs(folder)
        super().__init__(folder.parent, pairs, calibration, **kwargs)

    @staticmethod
    def find_pairs(folder: Path) -> list[tuple[Path, Path]]:
        """(left, right) paths of ``folder/NNNNNNl.<ext>`` + ``NNNNNNr.<ext>``, by frame number."""
        views: dict[str, dict[str, Path]] = {"l": {}, "r": {}}
        for p in sorted(list_folder(folder)):
            if p.suffix.lower() not in IMAGE_EXTENSIONS:
                continue
            m = _FRAME_RE.match(p.stem)
            if m:
                views[m.group(2)][m.group(1)] = p
        left, right = views["l"], views["r"]
        if not left and not right:
            raise SequenceError(f"{folder}: no NNNNNNl.png / NNNNNNr.png frames found")
        orphans = sorted(
            [(k, left[k], "r") for k in left.keys() - right.keys()]
            + [(k, right[k], "l") for k in right.keys() - left.keys()],
            key=lambda t: (int(t[0]), t[1].name),
        )
        if orphans:
            k, p, missing = orphans[0]
            raise SequenceError(
                f"{p}: has no {'right' if missing == 'r' else 'left'} partner {k}{missing}{p.suffix} "
                f"({len(left)} left and {len(right)} right frames in {folder}; {len(orphans)} unpaired)"
            )
        return [(left[k], right[k]) for k in sorted(left, key=int)]


class FolderSource(_PairedFilesSource):
    """Two folders of images, ``left/`` and ``right/``, paired by file name in natural order (frame2 < frame10).

    Args:
        folder: the folder holding ``left/`` and ``right/``.
        calibration, mask_paths, groundtruth, size: as :class:`FrameSource`.

    Raises:
        SequenceError: an empty folder or different image counts; the message
            names the first image without a partner.
    """

    layout = "folders"

    def __init__(self, folder: str | Path, calibration: StereoCalibration, **kwargs):
        folder = Path(folder)
        pairs = self.find_pairs(folder)
        super().__init__(folder, pairs, calibration, **kwargs)

    @staticmethod
    def find_pairs(folder: Path) -> list[tuple[Path, Path]]:
        """(left, right) paths of ``folder/left/*`` and ``folder/right/*``, by name in natural order.

        Digit runs compare as numbers (:func:`natural_key`), so unpadded ``frame0 … frame11``
        are in frame order, not ``frame0, frame1, frame10, frame11, frame2``.
        """
        lists = {}
        for side in ("left", "right"):
            d = folder / side
            if not d.is_dir():
                raise SequenceError(f"{d}: folder not found")
            lists[side] = sorted((p for p in list_folder(d) if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS),
                                 key=natural_key)
            if not lists[side]:
                raise SequenceError(f"{d}: no images found")
        left, right = lists["left"], lists["right"]
        if len(left) != len(right):
            longer = left if len(left) > len(right) else right
            first = longer[min(len(left), len(right))]
            raise SequenceError(
                f"{first}: has no partner: {folder / 'left'} has {len(left)} images but "
                f"{folder / 'right'} has {len(right)}"
            )
        return list(zip(left, right))


def _mask_paths(masks_dir: Path, names: list[str]) -> list[Path]:
    """``masks_dir/<name>`` for each name; every one must exist."""
    paths = [masks_dir / n for n in names]
    missing = [p for p in paths if not p.is_file()]
    if missing:
        raise SequenceError(
            f"{missing[0]}: mask missing ({len(missing)} of {len(paths)} frames have no mask in {masks_dir}; "
            "when masks/ exists every frame needs one)"
        )
    return paths


def _find_video(folder: Path) -> Path | None:
    videos = sorted(p for p in list_folder(folder) if p.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS)
    if not videos:
        return None
    named = [p for p in videos if p.stem == folder.name]
    if named:
        return named[0]
    if len(videos) > 1:
        raise SequenceError(
            f"{folder}: several videos ({', '.join(p.name for p in videos)}) and none named {folder.name}.mp4"
        )
    return videos[0]


def detect_layout(path: str | Path) -> tuple[str, Path]:
    """The layout of a sequence folder and the path its frames come from.

    Order: ``video_frames/`` (StereoMIS PNGs), ``left/`` + ``right/`` (folders),
    then a video (``<folder>/<folder name>.mp4`` first, else the only video).
    A path to a video file is a ``stereomis-video``.

    Returns:
        (layout, frames path): ``("stereomis-frames", seq/video_frames)``,
        ``("folders", seq)`` or ``("stereomis-video", seq/seq.mp4)``.

    Raises:
        SequenceError: the path does not exist or holds no known layout.
    """
    path = Path(path)
    if not path.exists():
        raise SequenceError(f"{path}: no such file or folder")
    if path.is_file():
        if path.suffix.lower() in VIDEO_EXTENSIONS:
            return "stereomis-video", path
        raise SequenceError(f"{path}: not a sequence folder or a video ({', '.join(VIDEO_EXTENSIONS)})")
    if (path / "video_frames").is_dir():
        return "stereomis-frames", path / "video_frames"
    if (path / "left").is_dir() and (path / "right").is_dir():
        return "folders", path
    video = _find_video(path)
    if video is not None:
        return "stereomis-video", video
    raise SequenceError(
        f"{path}: no frames found (expected video_frames/NNNNNNl.png + NNNNNNr.png, left/ + right/ "
        f"image folders, or a stacked video {path.name}.mp4)"
    )


def open_sequence(
    path: str | Path,
    calibration: StereoCalibration | str | Path | None = None,
    size: tuple[int, int] | None = None,
    units: str = "mm",
    mask_polarity: str = "tissue",
) -> FrameSource:
    """Open a stereo sequence, detecting its layout (see the module docstring).

    Args:
        path: a sequence folder, or a stacked video file (its folder holds the
            calibration, masks and ground truth).
        calibration: a calibration, or a file to read it from; default the
            folder's ``StereoCalibration.ini`` or OpenCV YAML/XML
            (:data:`~t2m.io.calibration.CALIBRATION_NAMES`).
        size: (width, height) to resize frames to, or None for the native size.
        units: unit of ``T`` in an OpenCV calibration file (``"mm"`` or ``"m"``).
        mask_polarity: what a nonzero pixel of ``masks/`` marks (:data:`MASK_POLARITIES`).

    Returns:
        A :class:`FrameSource`: nothing is decoded yet beyond the first frame's header.

    Raises:
        CalibrationError: no calibration file in the folder (the message names
            the folder) or a malformed one.
        SequenceError: no known layout, unpaired frames, an odd video height,
            missing masks, a pose count that differs from the frame count, a
            calibration of another aspect ratio than the frames (one of the same
            aspect ratio is rescaled, with a warning).
        TrajectoryError: a malformed ``groundtruth.txt``.
    """
    layout, frames_path = detect_layout(path)
    folder = frames_path.parent if layout != "folders" else frames_path
    if calibration is None:
        calib_file = find_calibration(folder)
    elif isinstance(calibration, StereoCalibration):
        calib_file = None
    else:
        calib_file = Path(calibration)

    # Names of the mask file of each frame, and the frame size (an OpenCV
    # calibration without a size, as SCARED's, takes it from the frames).
    if layout == "stereomis-video":
        cap = cv2.VideoCapture(str(frames_path))
        if not cap.isOpened():
            raise SequenceError(f"{frames_path}: OpenCV cannot open this video")
        n = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
        frame_size = (
            int(round(cap.get(cv2.CAP_PROP_FRAME_WIDTH))),
            int(round(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))) // 2,
        )
        cap.release()
        mask_names = [f"{i:06d}l.png" for i in range(max(n, 0))]
    else:
        pairs = (StereoMISFramesSource if layout == "stereomis-frames" else FolderSource).find_pairs(frames_path)
        first = cv2.imread(str(pairs[0][0]), cv2.IMREAD_UNCHANGED)
        if first is None:
            raise SequenceError(f"{pairs[0][0]}: unreadable or corrupt image")
        frame_size = (int(first.shape[1]), int(first.shape[0]))
        mask_names = [f"{pl.stem}.png" for pl, _ in pairs]
    calib = calibration if calib_file is None else read_calibration(calib_file, units=units, image_size=frame_size)

    masks_dir = folder / "masks"
    kwargs = {
        "mask_paths": _mask_paths(masks_dir, mask_names) if masks_dir.is_dir() else None,
        "groundtruth": folder / "groundtruth.txt" if (folder / "groundtruth.txt").is_file() else None,
        "size": size,
        "mask_polarity": mask_polarity,
    }
    if layout == "stereomis-video":
        return StereoMISVideoSource(frames_path, calib, **kwargs)
    if layout == "stereomis-frames":
        return StereoMISFramesSource(frames_path, calib, **kwargs)
    return FolderSource(frames_path, calib, **kwargs)
