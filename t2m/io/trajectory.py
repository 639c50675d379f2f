"""Trajectory files: TUM and KITTI, read and written so that evo loads them unchanged.

* TUM: one pose a line, ``timestamp tx ty tz qx qy qz qw`` (Hamilton
  quaternion, scalar last), camera-to-world ``T_w_c``; the timestamp is the
  frame index unless the source has times. StereoMIS ``groundtruth.txt``
  (``frame tx ty tz qx qy qz qw``) is the same format.
* KITTI: one pose a line, the 12 entries of the top 3x4 block of ``T_w_c``,
  row-major, no timestamps.

Lines that are blank or start with ``#`` are skipped. A malformed line is a
:class:`~t2m.errors.TrajectoryError` that names the file and the line number.
Numbers are written with ``repr`` (shortest round-trip form), so a
write→read round trip is exact up to the quaternion conversion (~1e-16).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from t2m.errors import InputError, TrajectoryError
from t2m.geometry.trajectory import Trajectory
from t2m.io.workspace import atomic_write

#: Largest accepted ``| ||q|| - 1 |`` of a TUM quaternion (files store ~6-9 digits);
#: quaternions within it are normalised, beyond it the line is an error.
QUAT_NORM_TOL = 1e-3
#: Largest accepted ``max|R^T R - I|`` of a KITTI rotation block read from a file.
KITTI_ORTHO_TOL = 1e-3
#: Largest accepted ``max|R^T R - I|`` of a pose passed to a writer.
WRITE_ORTHO_TOL = 1e-6

TUM_HEADER = "# timestamp tx ty tz qx qy qz qw"


def _data_lines(path: Path):
    """(line number, fields) of every non-blank, non-comment line of ``path``."""
    if not path.is_file():
        raise TrajectoryError(f"{path}: trajectory file not found")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise TrajectoryError(f"{path}: not a text file") from None
    for n, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        yield n, s.replace(",", " ").split()


def _numbers(path: Path, n: int, fields: list[str], ncols: int, what: str) -> np.ndarray:
    if len(fields) != ncols:
        raise TrajectoryError(f"{path}: line {n}: expected {ncols} columns ({what}), got {len(fields)}")
    try:
        vals = np.array([float(f) for f in fields], dtype=np.float64)
    except ValueError:
        bad = next(f for f in fields if not _is_float(f))
        raise TrajectoryError(f"{path}: line {n}: not a number: {bad!r}") from None
    if not np.all(np.isfinite(vals)):
        raise TrajectoryError(f"{path}: line {n}: non-finite value")
    return vals


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory (also StereoMIS ``groundtruth.txt``).

    Args:
        path: text file, lines ``timestamp tx ty tz qx qy qz qw``.

    Returns:
        timestamps: (N,) float64 (seconds or frame indices, as in the file).
        T_w_c: (N, 4, 4) float64 camera-to-world poses, translation in the
        file's unit (metres by convention).

    Raises:
        TrajectoryError: missing file, no poses, or a line with the wrong
            number of columns, a non-numeric or non-finite value, or a
            zero / non-unit quaternion (beyond :data:`QUAT_NORM_TOL`); the
            message names the file and the line.
    """
    path = Path(path)
    stamps, trans, quats = [], [], []
    for n, fields in _data_lines(path):
        v = _numbers(path, n, fields, 8, "timestamp tx ty tz qx qy qz qw")
        q = v[4:8]
        norm = float(np.linalg.norm(q))
        if norm == 0.0:
            raise TrajectoryError(f"{path}: line {n}: zero quaternion")
        if abs(norm - 1.0) > QUAT_NORM_TOL:
            raise TrajectoryError(f"{path}: line {n}: quaternion is not unit (norm {norm:.6g})")
        stamps.append(v[0])
        trans.append(v[1:4])
        quats.append(q / norm)
    if not stamps:
        raise TrajectoryError(f"{path}: no poses (every line is blank or a comment)")
    T_w_c = np.tile(np.eye(4), (len(stamps), 1, 1))
    T_w_c[:, :3, :3] = Rotation.from_quat(np.array(quats)).as_matrix()  # scipy: (x, y, z, w), as TUM
    T_w_c[:, :3, 3] = np.array(trans)
    return np.array(stamps, dtype=np.float64), T_w_c


def _check_poses(T_w_c: np.ndarray, name: str) -> np.ndarray:
    T = np.asarray(T_w_c, dtype=np.float64)
    if T.ndim == 2:
        T = T[None]
    if T.ndim != 3 or T.shape[1:] not in ((4, 4), (3, 4)):
        raise InputError(f"{name}: T_w_c must have shape (N, 4, 4), got {np.shape(T_w_c)}")
    if not np.all(np.isfinite(T)):
        raise InputError(f"{name}: T_w_c has non-finite values")
    if T.shape[1] == 4 and not np.allclose(T[:, 3], [0.0, 0.0, 0.0, 1.0], atol=1e-12):
        raise InputError(f"{name}: T_w_c bottom rows must be [0, 0, 0, 1]")
    R = T[:, :3, :3]
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2)) if len(T) else np.zeros(0)
    det = np.linalg.det(R) if len(T) else np.zeros(0)
    bad = np.flatnonzero((err > WRITE_ORTHO_TOL) | (det <= 0))
    if bad.size:
        i = int(bad[0])
        raise InputError(
            f"{name}: T_w_c[{i}] rotation is not a rotation (max |R^T R - I| = {err[i]:.3g}, det {det[i]:.6g})"
        )
    return T


def _fmt(v: float) -> str:
    return repr(float(v))


def write_tum(path: str | Path, T_w_c: np.ndarray, timestamps: np.ndarray | None = None) -> None:
    """Write a TUM trajectory atomically (with a ``#`` header line).

    Args:
        path: the file to write.
        T_w_c: (N, 4, 4) float64 camera-to-world poses, metres.
        timestamps: (N,) float64; default the frame indices ``0 .. N-1``.

    Quaternions are written ``qx qy qz qw`` with ``qw >= 0``; numbers with
    ``repr`` so :func:`read_tum` (and evo) read the same values back.

    Raises:
        InputError: wrong shapes, non-finite values, rotations that are not
            rotations, or ``timestamps`` of the wrong length.
    """
    path = Path(path)
    T = _check_poses(T_w_c, f"write_tum({path})")
    n = len(T)
    ts = np.arange(n, dtype=np.float64) if timestamps is None else np.asarray(timestamps, dtype=np.float64).reshape(-1)
    if ts.shape != (n,):
        raise InputError(f"write_tum({path}): timestamps must have shape ({n},), got {np.shape(timestamps)}")
    if not np.all(np.isfinite(ts)):
        raise InputError(f"write_tum({path}): timestamps have non-finite values")
    q = Rotation.from_matrix(T[:, :3, :3]).as_quat() if n else np.zeros((0, 4))  # (x, y, z, w)
    q[q[:, 3] < 0] *= -1.0
    with atomic_write(path, "w") as f:
        f.write(TUM_HEADER + "\n")
        for t, p, qi in zip(ts, T[:, :3, 3], q):
            f.write(" ".join(_fmt(v) for v in (t, *p, *qi)) + "\n")


def read_kitti(path: str | Path) -> np.ndarray:
    """Read a KITTI trajectory.

    Args:
        path: text file, 12 numbers a line (row-major 3x4 ``[R | t]`` of ``T_w_c``).

    Returns:
        T_w_c: (N, 4, 4) float64.

    Raises:
        TrajectoryError: missing file, no poses, wrong column count, a
            non-numeric value, or a rotation block that is not a rotation
            (beyond :data:`KITTI_ORTHO_TOL`); the message names the line.
    """
    path = Path(path)
    rows = []
    for n, fields in _data_lines(path):
        v = _numbers(path, n, fields, 12, "row-major 3x4 [R | t]")
        M = v.reshape(3, 4)
        R = M[:, :3]
        err = float(np.abs(R.T @ R - np.eye(3)).max())
        if err > KITTI_ORTHO_TOL or np.linalg.det(R) <= 0:
            raise TrajectoryError(f"{path}: line {n}: the 3x3 block is not a rotation (max |R^T R - I| = {err:.3g})")
        rows.append(M)
    if not rows:
        raise TrajectoryError(f"{path}: no poses (every line is blank or a comment)")
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :] = np.array(rows)
    return T


def write_kitti(path: str | Path, T_w_c: np.ndarray) -> None:
    """Write a KITTI trajectory atomically (12 numbers a line, ``repr`` precision).

    Args:
        path: the file to write.
        T_w_c: (N, 4, 4) float64 camera-to-world poses, metres.
    """
    path = Path(path)
    T = _check_poses(T_w_c, f"write_kitti({path})")
    with atomic_write(path, "w") as f:
        for M in T:
            f.write(" ".join(_fmt(v) for v in M[:3, :4].reshape(-1)) + "\n")


def read_trajectory(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM or KITTI file, told apart by the column count of the first pose line.

    Returns:
        timestamps: (N,) float64 (frame indices for KITTI); T_w_c: (N, 4, 4) float64.
    """
    path = Path(path)
    for n, fields in _data_lines(path):
        if len(fields) == 8:
            return read_tum(path)
        if len(fields) == 12:
            T = read_kitti(path)
            return np.arange(len(T), dtype=np.float64), T
        raise TrajectoryError(f"{path}: line {n}: expected 8 columns (TUM) or 12 (KITTI), got {len(fields)}")
    raise TrajectoryError(f"{path}: no poses (every line is blank or a comment)")


def read_pose_prior(path: str | Path, frames: "np.ndarray | list[int]", n_frames: int) -> dict[int, np.ndarray]:
    """A pose prior for the frames a run processes: ``{frame: T_w_c}``.

    The file is TUM-like (``frame tx ty tz qx qy qz qw``, as StereoMIS
    ``groundtruth.txt``) whose first column is the frame index.

    Args:
        path: the prior file.
        frames: the frame indices the run will process.
        n_frames: number of frames in the sequence.

    Raises:
        TrajectoryError: unreadable lines (wrong columns, NaN, bad quaternion),
            non-integer or repeated frame ids, ids outside ``0 .. n_frames-1``,
            or processed frames without a pose; the message names the file.
    """
    path = Path(path)
    ts, T = read_tum(path)
    unknown = ts[(ts < -0.5) | (ts >= n_frames - 0.5)]  # compared as floats: 1e30 must not overflow an int
    if unknown.size:
        raise TrajectoryError(f"{path}: {unknown.size} pose(s) for unknown frames (e.g. {float(unknown[0]):g}); "
                              f"the sequence has frames 0..{n_frames - 1}")
    idx = np.rint(ts).astype(np.int64)
    fractional = ts[np.abs(ts - idx) > 1e-6]
    if fractional.size:
        raise TrajectoryError(f"{path}: the first column must be the frame index; got non-integer values "
                              f"such as {float(fractional[0]):g}")
    uniq, counts = np.unique(idx, return_counts=True)
    if (counts > 1).any():
        raise TrajectoryError(f"{path}: frame {int(uniq[counts > 1][0])} has more than one pose")
    poses = {int(i): T[k] for k, i in enumerate(idx)}
    missing = [int(f) for f in frames if int(f) not in poses]
    if missing:
        raise TrajectoryError(f"{path}: {len(poses)} poses but {len(missing)} processed frame(s) have none "
                              f"(first: {missing[0]})")
    return poses


def load_trajectory(path: str | Path) -> Trajectory:
    """A t2m trajectory file (TUM, timestamps = frame indices) as a raw-camera :class:`Trajectory`."""
    path = Path(path)
    stamps, T = read_tum(path)
    return Trajectory.from_stamps(stamps, T, "raw", what=str(path))


def save_trajectory(path: str | Path, trajectory: Trajectory) -> None:
    """Write a raw-camera :class:`Trajectory` as TUM with frame indices for timestamps.

    Files describe the raw left camera (DESIGN.md); convert a rectified one
    first with ``trajectory.to("raw", rectifier.T_rect_raw)``.
    """
    if trajectory.camera != "raw":
        raise InputError(f"save_trajectory({path}): trajectory files hold the raw left camera; "
                         f"got a {trajectory.camera!r} trajectory (convert it with .to('raw', T_rect_raw))")
    write_tum(path, trajectory.T_w_c, trajectory.stamps)
