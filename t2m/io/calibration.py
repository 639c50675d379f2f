"""Stereo calibration files: readers and writers for the formats users have.

The data type, :class:`~t2m.geometry.rig.StereoCalibration`, and its contract
check, :func:`~t2m.geometry.rig.validate_calibration`, live in
:mod:`t2m.geometry.rig`; this module reads and writes them.

Formats (see ``docs/formats.md``):

* StereoMIS ``StereoCalibration.ini``: sections ``[StereoLeft]`` and
  ``[StereoRight]`` with ``res_x res_y fc_x fc_y cc_x cc_y kc_0..kc_7``; the
  right section adds ``R_0..R_8`` (row-major) and ``T_0..T_2`` in millimetres,
  OpenCV ``stereoCalibrate`` convention ``X_right = R @ X_left + T``.
  ``kc_0..kc_7`` are OpenCV's ``(k1, k2, p1, p2, k3, k4, k5, k6)``, in that
  order (aimi-lab/robust-pose-estimator passes them to OpenCV unchanged).
* OpenCV FileStorage YAML/XML with ``M1 D1 M2 D2 R T`` and the image size
  (as SCARED's ``endoscope_calibration.yaml``). ``T`` is read in millimetres
  unless ``units="m"`` is passed (SCARED's is in mm).

Every reader validates what it returns (finite values, positive focal lengths,
3x3 shapes, ``R`` a rotation) and raises :class:`~t2m.errors.CalibrationError`
with a message that names the file and the bad key or section.

Rig sanity: a file that reads as a valid calibration can still describe no
stereo endoscope (cameras 150 deg apart, a right focal length 2.7 x the left,
a 6 m baseline: a file in another convention, unit or of another rig). With the
rig kind ``endoscope`` (the default) the readers refuse what
:func:`~t2m.geometry.rig.rig_problems` finds, naming the file and the number;
``rig="any"`` (or the environment variable ``T2M_RIG=any``, which every
``t2m`` command honours) logs them as warnings instead, for other stereo rigs
(EuRoC's 11 cm, a wide-baseline pair).
"""

from __future__ import annotations

import configparser
import logging
import os
from pathlib import Path
from typing import Any

import numpy as np

from t2m.errors import CalibrationError, InputError
from t2m.geometry.rig import StereoCalibration, calibration_warnings, rig_problems, validate_calibration
from t2m.io.workspace import atomic_write_text

log = logging.getLogger(__name__)

#: The environment variable naming the kind of rig the calibrations describe (:data:`RIG_KINDS`).
RIG_VAR = "T2M_RIG"
#: endoscope: what no stereo endoscope can be is refused; any: the same is a warning.
RIG_KINDS = ("endoscope", "any")


def rig_kind(rig: str | None = None) -> str:
    """``rig``, else ``$T2M_RIG``, else ``"endoscope"``; anything else is an InputError naming where it came from."""
    where = "rig" if rig is not None else RIG_VAR
    value = rig if rig is not None else (os.environ.get(RIG_VAR, "").strip() or "endoscope")
    if value not in RIG_KINDS:
        raise InputError(f"{where}={value!r}: must be one of {', '.join(RIG_KINDS)} (any: no endoscope limits on "
                         "the calibration, its problems logged as warnings)")
    return value


def check_rig(calib: Any, path: str | Path, rig: str | None = None) -> Any:
    """Refuse (endoscope) or log (any) the :func:`~t2m.geometry.rig.rig_problems` of ``calib`` read from ``path``.

    Raises:
        CalibrationError: ``<path>: <the first problem> (...T2M_RIG=any...)`` for an endoscope.
    """
    kind = rig_kind(rig)
    problems = rig_problems(calib)
    if problems and kind == "endoscope":
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise CalibrationError(f"{path}: {problems[0]}{more}; for a rig that is no endoscope set {RIG_VAR}=any")
    for problem in problems:
        log.warning("%s: %s", path, problem)
    return calib

#: Names tried, in order, when a sequence folder is searched for its calibration.
CALIBRATION_NAMES = (
    "StereoCalibration.ini",
    "stereo_calibration.ini",
    "endoscope_calibration.yaml",
    "calibration.yaml",
    "calibration.yml",
    "calibration.xml",
    "stereo_calibration.yaml",
    "stereo_calibration.yml",
    "stereo_calibration.xml",
)
_LENGTH_UNITS = {"mm": 1e-3, "m": 1.0}
_INI_SECTIONS = ("StereoLeft", "StereoRight")
_N_KC = 8


# --------------------------------------------------------------------------- StereoMIS .ini


class _IniNumbers:
    """Typed values of a parsed StereoMIS ini; every problem a CalibrationError naming the file and key."""

    def __init__(self, parser: configparser.ConfigParser, path: Path):
        self.parser, self.path = parser, path

    def __call__(self, sec: str, key: str) -> float:
        path, parser = self.path, self.parser
        if not parser.has_option(sec, key):
            raise CalibrationError(f"{path}: [{sec}] is missing key {key}")
        raw = parser.get(sec, key).strip()
        try:
            v = float(raw)
        except ValueError:
            raise CalibrationError(f"{path}: [{sec}] {key} is not a number: {raw!r}") from None
        if not np.isfinite(v):
            raise CalibrationError(f"{path}: [{sec}] {key} is not finite: {raw!r}")
        return v

    def size(self, sec: str) -> tuple[int, int]:
        out = []
        for key in ("res_x", "res_y"):
            v = self(sec, key)
            if v != int(v) or v <= 0:
                raise CalibrationError(f"{self.path}: [{sec}] {key} must be a positive whole number of pixels, got {v}")
            out.append(int(v))
        return out[0], out[1]

    def intrinsics(self, sec: str) -> tuple[np.ndarray, np.ndarray]:
        fx, fy, cx, cy = (self(sec, k) for k in ("fc_x", "fc_y", "cc_x", "cc_y"))
        for key, v in (("fc_x", fx), ("fc_y", fy)):
            if v <= 0:
                raise CalibrationError(f"{self.path}: [{sec}] {key} must be a positive focal length in px, got {v}")
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        dist = np.array([self(sec, f"kc_{i}") for i in range(_N_KC)])
        return K, dist


def read_stereomis_ini(path: str | Path, rig: str | None = None) -> StereoCalibration:
    """Read a StereoMIS ``StereoCalibration.ini``.

    Args:
        path: the ``.ini`` file.
        rig: the rig kind of :func:`check_rig` (default ``$T2M_RIG``, else endoscope).

    Returns:
        The calibration; ``T`` converted from the file's millimetres to metres,
        ``dist_*`` the 8 coefficients ``kc_0..kc_7`` (OpenCV order
        k1 k2 p1 p2 k3 k4 k5 k6).

    Raises:
        CalibrationError: the file is missing or unparsable, a section or key
            is missing (``calib.ini: [StereoRight] is missing key T_2``), a
            value is not a finite number, or the values fail
            :func:`validate_calibration`.
    """
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: calibration file not found")
    parser = configparser.ConfigParser(interpolation=None)
    parser.optionxform = str  # keys are case-sensitive names
    try:
        with open(path, encoding="utf-8-sig") as f:
            parser.read_file(f)
    except (configparser.Error, UnicodeDecodeError) as exc:
        first = str(exc).strip().splitlines()[0]
        raise CalibrationError(f"{path}: not a valid INI file ({first})") from None
    for sec in _INI_SECTIONS:
        if not parser.has_section(sec):
            raise CalibrationError(f"{path}: missing section [{sec}] (found: {', '.join(parser.sections()) or 'none'})")

    num = _IniNumbers(parser, path)
    size, intrinsics = num.size, num.intrinsics
    size_left, size_right = size("StereoLeft"), size("StereoRight")
    if size_left != size_right:
        raise CalibrationError(
            f"{path}: [StereoLeft] res {size_left[0]}x{size_left[1]} differs from "
            f"[StereoRight] res {size_right[0]}x{size_right[1]}"
        )
    K_left, dist_left = intrinsics("StereoLeft")
    K_right, dist_right = intrinsics("StereoRight")
    R = np.array([num("StereoRight", f"R_{i}") for i in range(9)]).reshape(3, 3)
    T_mm = np.array([num("StereoRight", f"T_{i}") for i in range(3)])
    calib = StereoCalibration(
        image_size=size_left,
        K_left=K_left,
        dist_left=dist_left,
        K_right=K_right,
        dist_right=dist_right,
        R=R,
        T=T_mm * _LENGTH_UNITS["mm"],
        source=path,
    )
    return _warn_implausible(check_rig(validate_calibration(calib, path), path, rig), path)


def _warn_implausible(calib: StereoCalibration, path: Path) -> StereoCalibration:
    """Log :func:`~t2m.geometry.rig.calibration_warnings` naming ``path``; return ``calib``."""
    for problem in calibration_warnings(calib):
        log.warning("%s: %s", path, problem)
    return calib


def write_stereomis_ini(path: str | Path, calib: StereoCalibration) -> None:
    """Write ``calib`` as a StereoMIS ``StereoCalibration.ini`` (atomically).

    The inverse of :func:`read_stereomis_ini`: ``T`` is written in mm,
    distortion padded with zeros to the 8 coefficients ``kc_0..kc_7``; numbers
    are written with ``repr`` so they read back exactly (``T`` to rounding of
    the mm conversion).

    Args:
        path: the file to write.
        calib: a valid calibration with at most 8 distortion coefficients per camera.

    Raises:
        CalibrationError: ``calib`` is invalid or has more than 8 nonzero-able
            distortion coefficients (thin-prism / tilt models have no ini keys).
    """
    path = Path(path)
    calib = validate_calibration(calib, f"write_stereomis_ini({path})")

    def kc(d: np.ndarray, side: str) -> np.ndarray:
        d = np.asarray(d, dtype=np.float64).reshape(-1)
        if d.size > _N_KC:
            if np.any(d[_N_KC:] != 0):
                raise CalibrationError(
                    f"{path}: dist_{side} has {d.size} coefficients; the StereoMIS ini stores only kc_0..kc_7"
                )
            d = d[:_N_KC]
        return np.concatenate([d, np.zeros(_N_KC - d.size)])

    def fmt(v: float) -> str:
        return repr(float(v))

    lines: list[str] = []
    T_mm = np.asarray(calib.T, dtype=np.float64) / _LENGTH_UNITS["mm"]
    for sec, K, d in (
        ("StereoLeft", calib.K_left, kc(calib.dist_left, "left")),
        ("StereoRight", calib.K_right, kc(calib.dist_right, "right")),
    ):
        lines.append(f"[{sec}]")
        lines.append(f"res_x={calib.image_size[0]}")
        lines.append(f"res_y={calib.image_size[1]}")
        lines += [f"fc_x={fmt(K[0, 0])}", f"fc_y={fmt(K[1, 1])}", f"cc_x={fmt(K[0, 2])}", f"cc_y={fmt(K[1, 2])}"]
        lines += [f"kc_{i}={fmt(v)}" for i, v in enumerate(d)]
        if sec == "StereoRight":
            lines += [f"R_{i}={fmt(v)}" for i, v in enumerate(np.asarray(calib.R).reshape(-1))]
            lines += [f"T_{i}={fmt(v)}" for i, v in enumerate(T_mm)]
        lines.append("")
    atomic_write_text(path, "\n".join(lines))


# --------------------------------------------------------------------------- OpenCV FileStorage

# Image-size spellings seen in calibration files: one node holding (w, h) ...
_SIZE_NODES = ("image_size", "imageSize", "ImageSize", "img_size", "size", "Size", "resolution")
# ... or a pair of scalar nodes.
_SIZE_PAIRS = (
    ("width", "height"),
    ("image_width", "image_height"),
    ("imageWidth", "imageHeight"),
    ("img_width", "img_height"),
    ("Camera.width", "Camera.height"),
    ("res_x", "res_y"),
)


def _fs_array(fs: Any, key: str) -> np.ndarray | None:
    """A FileStorage node as a float64 array: a matrix, a sequence or a scalar; None when absent."""
    import cv2

    node = fs.getNode(key)
    if node is None or node.empty() or node.isNone():
        return None
    if node.isMap():
        try:
            m = node.mat()
        except (cv2.error, SystemError):  # a map that is no opencv-matrix (rows/cols/dt/data missing)
            return np.array([np.nan])
        return None if m is None else np.asarray(m, dtype=np.float64)
    if node.isSeq():
        vals = []
        for i in range(node.size()):
            item = node.at(i)
            if not item.isReal() and not item.isInt():
                return np.array([np.nan])
            vals.append(item.real())
        return np.asarray(vals, dtype=np.float64)
    if node.isReal() or node.isInt():
        return np.array([node.real()], dtype=np.float64)
    if node.isString():
        try:
            return np.array([float(node.string())])
        except ValueError:
            return np.array([np.nan])
    return None


def _fs_open(path: Path) -> Any:
    """An open ``cv2.FileStorage`` of ``path``, or a CalibrationError with OpenCV's reason."""
    import cv2

    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # a parse error surfaces as either, by OpenCV build
        cause = exc.__cause__ or exc.__context__ or exc
        lines = [ln.strip() for ln in str(cause).splitlines() if ln.strip()]
        msg = lines[-1] if lines else "parse error"
        raise CalibrationError(f"{path}: not a valid OpenCV FileStorage YAML/XML file ({msg})") from None
    if not fs.isOpened():
        raise CalibrationError(f"{path}: OpenCV could not open it as FileStorage YAML/XML")
    return fs


def _fs_matrices(fs: Any, path: Path) -> dict[str, np.ndarray]:
    """M1 M2 D1 D2 R T of an open FileStorage, present, finite and of the right size."""
    arrays = {}
    for key, sizes in (("M1", (9,)), ("M2", (9,)), ("D1", None), ("D2", None), ("R", (9,)), ("T", (3,))):
        a = _fs_array(fs, key)
        if a is None:
            raise CalibrationError(f"{path}: missing node {key} (expected M1 D1 M2 D2 R T)")
        if not np.all(np.isfinite(a)):
            raise CalibrationError(f"{path}: node {key} has non-numeric or non-finite values")
        if sizes is not None and a.size not in sizes:
            want = "3x3" if sizes == (9,) else "3 values"
            raise CalibrationError(f"{path}: node {key} must be {want}, got shape {a.shape}")
        arrays[key] = a
    return arrays


def _fs_size(fs: Any, path: Path) -> tuple[float, float] | None:
    """The image size node (or width/height pair) of an open FileStorage, unchecked; None without one."""
    for key in _SIZE_NODES:
        a = _fs_array(fs, key)
        if a is not None:
            if a.size != 2 or not np.all(np.isfinite(a)):
                raise CalibrationError(f"{path}: node {key} must hold (width, height), got {a.reshape(-1).tolist()}")
            return a.reshape(-1)[0], a.reshape(-1)[1]
    for kw, kh in _SIZE_PAIRS:
        aw, ah = _fs_array(fs, kw), _fs_array(fs, kh)
        if aw is not None and ah is not None:
            return aw.reshape(-1)[0], ah.reshape(-1)[0]
    return None


def _checked_size(size: tuple[float, float] | None, image_size: Any, path: Path) -> tuple[int, int]:
    """The file's size (whole positive pixels, equal to ``image_size`` when given), else ``image_size``."""
    if size is not None:
        if not all(np.isfinite(v) and v > 0 and v == int(v) for v in size):
            raise CalibrationError(f"{path}: image size must be positive whole pixels, got {size}")
        size = (int(size[0]), int(size[1]))
        if image_size is not None and tuple(int(v) for v in image_size) != size:
            raise CalibrationError(
                f"{path}: image size {size[0]}x{size[1]} in the file differs from the frames' "
                f"{int(image_size[0])}x{int(image_size[1])}"
            )
        return size
    if image_size is not None:
        return int(image_size[0]), int(image_size[1])
    raise CalibrationError(
        f"{path}: no image size (expected one of {', '.join(_SIZE_NODES)} "
        f"or a width/height pair such as {', '.join('/'.join(p) for p in _SIZE_PAIRS)})"
    )


def read_opencv_calibration(
    path: str | Path, units: str = "mm", image_size: tuple[int, int] | None = None, rig: str | None = None
) -> StereoCalibration:
    """Read an OpenCV FileStorage YAML/XML stereo calibration (``M1 D1 M2 D2 R T``).

    The image size is read from the first node found among ``image_size``,
    ``imageSize``, ``size`` (a 2-vector, width first), or the pairs
    ``width``/``height``, ``image_width``/``image_height``,
    ``Camera.width``/``Camera.height``; SCARED's ``endoscope_calibration.yaml``
    may have none, so pass ``image_size`` (``open_sequence`` passes the frame size).

    Units rule: ``T`` is in millimetres unless ``units="m"``: OpenCV stores it in
    whatever unit the calibration target was measured in, and the endoscope
    datasets we read (SCARED, StereoMIS) use mm. A baseline under 0.5 "mm" (a
    file in metres) is one of the rig problems :func:`check_rig` refuses.

    Args:
        path: ``.yaml``, ``.yml`` or ``.xml`` file.
        units: ``"mm"`` or ``"m"``, the unit of ``T`` in the file.
        image_size: (width, height) px, used when the file has no size (a size
            in the file wins, and a different one is an error).
        rig: the rig kind of :func:`check_rig` (default ``$T2M_RIG``, else endoscope).

    Returns:
        The calibration with ``T`` in metres.

    Raises:
        CalibrationError: unreadable file, a missing or malformed node, or
            values that fail :func:`validate_calibration`.
    """
    path = Path(path)
    if units not in _LENGTH_UNITS:
        raise InputError(f"read_opencv_calibration: units must be one of {sorted(_LENGTH_UNITS)}, got {units!r}")
    if not path.is_file():
        raise CalibrationError(f"{path}: calibration file not found")
    fs = _fs_open(path)
    try:
        arrays = _fs_matrices(fs, path)
        size = _fs_size(fs, path)
    finally:
        fs.release()
    size = _checked_size(size, image_size, path)
    T = arrays["T"].reshape(3) * _LENGTH_UNITS[units]
    calib = StereoCalibration(
        image_size=size,
        K_left=arrays["M1"].reshape(3, 3),
        dist_left=arrays["D1"].reshape(-1),
        K_right=arrays["M2"].reshape(3, 3),
        dist_right=arrays["D2"].reshape(-1),
        R=arrays["R"].reshape(3, 3),
        T=T,
        source=path,
    )
    return _warn_implausible(check_rig(validate_calibration(calib, path), path, rig), path)


def write_opencv_calibration(path: str | Path, calib: StereoCalibration, units: str = "mm") -> None:
    """Write ``calib`` as OpenCV FileStorage (``.yaml``/``.yml``/``.xml`` by extension), atomically.

    Writes ``image_width``/``image_height`` and ``M1 D1 M2 D2 R T`` with ``T``
    in ``units``; :func:`read_opencv_calibration` with the same ``units`` reads it back.
    """
    import cv2

    path = Path(path)
    if units not in _LENGTH_UNITS:
        raise InputError(f"write_opencv_calibration: units must be one of {sorted(_LENGTH_UNITS)}, got {units!r}")
    calib = validate_calibration(calib, f"write_opencv_calibration({path})")
    fs = cv2.FileStorage(f"{path.suffix}", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    fs.write("image_width", int(calib.image_size[0]))
    fs.write("image_height", int(calib.image_size[1]))
    fs.write("M1", np.asarray(calib.K_left, dtype=np.float64))
    fs.write("D1", np.asarray(calib.dist_left, dtype=np.float64).reshape(1, -1))
    fs.write("M2", np.asarray(calib.K_right, dtype=np.float64))
    fs.write("D2", np.asarray(calib.dist_right, dtype=np.float64).reshape(1, -1))
    fs.write("R", np.asarray(calib.R, dtype=np.float64))
    fs.write("T", (np.asarray(calib.T, dtype=np.float64) / _LENGTH_UNITS[units]).reshape(3, 1))
    atomic_write_text(path, fs.releaseAndGetString())


# --------------------------------------------------------------------------- dispatch


def read_calibration(
    path: str | Path, units: str = "mm", image_size: tuple[int, int] | None = None, rig: str | None = None
) -> StereoCalibration:
    """Read a stereo calibration in any supported format.

    Dispatches on the extension (``.ini`` → StereoMIS; ``.yaml .yml .xml`` →
    OpenCV FileStorage), else on the content (``[StereoLeft]`` → StereoMIS,
    ``%YAML`` or ``<?xml`` → OpenCV).

    Args:
        path: the calibration file.
        units: unit of ``T`` in an OpenCV file (see :func:`read_opencv_calibration`).
        image_size: (width, height) fallback for an OpenCV file without a size.
        rig: ``"endoscope"`` (refuse what no stereo endoscope can be) or ``"any"`` (warn);
            default ``$T2M_RIG``, else endoscope (:func:`check_rig`).

    Raises:
        CalibrationError: missing file, unknown format, any reader error, or (endoscope) a rig
            problem (:func:`~t2m.geometry.rig.rig_problems`).
    """
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: calibration file not found")
    ext = path.suffix.lower()
    if ext == ".ini":
        return read_stereomis_ini(path, rig=rig)
    if ext in (".yaml", ".yml", ".xml"):
        return read_opencv_calibration(path, units=units, image_size=image_size, rig=rig)
    head = path.read_bytes()[:4096].decode("utf-8", errors="replace")
    if "[StereoLeft]" in head or "[StereoRight]" in head:
        return read_stereomis_ini(path, rig=rig)
    if head.lstrip().startswith(("%YAML", "<?xml", "<opencv_storage")):
        return read_opencv_calibration(path, units=units, image_size=image_size, rig=rig)
    raise CalibrationError(
        f"{path}: unknown calibration format (expected a StereoMIS .ini or an OpenCV FileStorage .yaml/.xml)"
    )


def find_calibration(folder: str | Path) -> Path:
    """The calibration file of a sequence folder, by the names in :data:`CALIBRATION_NAMES`.

    Raises:
        CalibrationError: none of them exists; the message names the folder.
    """
    folder = Path(folder)
    for name in CALIBRATION_NAMES:
        p = folder / name
        if p.is_file():
            return p
    raise CalibrationError(
        f"{folder}: no calibration file found (looked for {', '.join(CALIBRATION_NAMES[:4])}, ...)"
    )
