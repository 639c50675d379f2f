"""A camera trajectory as a value: frame indices, camera-to-world poses and which camera they describe.

t2m keeps two left cameras apart: the **raw** one (what the calibration,
``groundtruth.txt`` and every trajectory file describe) and the **rectified**
one (what the rectified images, the depth maps, the tracks, the pose graph and
the mapper live in; same centre, rotated by the rectifier's R1). Everything
inside the pipeline is rectified; files are raw. :class:`Trajectory` carries
the camera with the poses, so a conversion is explicit (:meth:`Trajectory.to`)
and two trajectories of different cameras cannot be mixed silently. Model:
evo's ``PoseTrajectory3D`` (poses with their stamps), plus the camera.

    traj = Trajectory(frames, T_w_c, camera="rect")
    raw = traj.to("raw", T_rect_raw)          # T_w_craw = T_w_crect · T_rect_raw
    raw.pose(12)                              # (4, 4) of frame 12
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from t2m.errors import InputError

__all__ = ["Camera", "Trajectory", "frames_from_stamps", "to_raw", "to_rect"]

#: The left camera a pose describes: "raw" (calibrated, unrectified) or "rect" (rectified).
Camera = Literal["raw", "rect"]

#: Largest accepted distance of a stamp from an integer when stamps are frame indices.
STAMP_TOL = 1e-6


def to_rect(T_w_craw: np.ndarray, T_raw_rect: np.ndarray) -> np.ndarray:
    """``T_w_crect = T_w_craw · T_raw_rect`` for one (4, 4) or a stack (N, 4, 4) of poses."""
    return np.asarray(T_w_craw) @ T_raw_rect


def to_raw(T_w_crect: np.ndarray, T_rect_raw: np.ndarray) -> np.ndarray:
    """``T_w_craw = T_w_crect · T_rect_raw`` for one (4, 4) or a stack (N, 4, 4) of poses."""
    return np.asarray(T_w_crect) @ T_rect_raw


def frames_from_stamps(stamps: np.ndarray, what: str = "trajectory") -> np.ndarray:
    """Frame indices (int64) from TUM timestamps that are frame indices; InputError otherwise."""
    stamps = np.asarray(stamps, np.float64).reshape(-1)
    frames = np.rint(stamps).astype(np.int64)
    off = np.abs(stamps - frames)
    if off.size and off.max() > STAMP_TOL:
        raise InputError(f"{what}: timestamps must be frame indices; got {stamps[int(np.argmax(off))]!r}")
    return frames


@dataclass(frozen=True)
class Trajectory:
    """Poses of one camera at a set of frames.

    Attributes:
        frames: (N,) int64 frame indices, strictly increasing.
        T_w_c: (N, 4, 4) float64 camera-to-world poses, metres.
        camera: which left camera the poses describe (:data:`Camera`).
    """

    frames: np.ndarray
    T_w_c: np.ndarray
    camera: Camera = "raw"

    def __post_init__(self) -> None:
        frames = np.asarray(self.frames, np.int64).reshape(-1)
        T = np.asarray(self.T_w_c, np.float64)
        if len(frames) == 0:
            T = T.reshape(0, 4, 4)
        if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) != len(frames):
            raise InputError(f"Trajectory: T_w_c must be (N, 4, 4) for N = {len(frames)} frames, got {T.shape}")
        if len(frames) > 1 and np.any(np.diff(frames) <= 0):
            raise InputError("Trajectory: frames must be strictly increasing")
        if self.camera not in get_args(Camera):
            raise InputError(f"Trajectory: camera must be one of {get_args(Camera)}, got {self.camera!r}")
        object.__setattr__(self, "frames", frames)
        object.__setattr__(self, "T_w_c", T)

    @classmethod
    def from_stamps(cls, stamps: np.ndarray, T_w_c: np.ndarray, camera: Camera = "raw",
                    what: str = "trajectory") -> "Trajectory":
        """From TUM timestamps that are frame indices (as t2m writes them)."""
        return cls(frames_from_stamps(stamps, what), T_w_c, camera)

    @classmethod
    def from_poses(cls, poses: dict[int, np.ndarray], camera: Camera = "raw") -> "Trajectory":
        """From ``{frame: (4, 4) T_w_c}``, sorted by frame."""
        frames = sorted(poses)
        T = np.stack([poses[f] for f in frames]) if frames else np.zeros((0, 4, 4))
        return cls(np.array(frames, np.int64), T, camera)

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def stamps(self) -> np.ndarray:
        """The frame indices as float64 TUM timestamps."""
        return self.frames.astype(np.float64)

    def pose(self, frame: int) -> np.ndarray:
        """The (4, 4) pose of ``frame`` (InputError when the trajectory has none)."""
        k = np.searchsorted(self.frames, frame)
        if k >= len(self.frames) or self.frames[k] != frame:
            raise InputError(f"Trajectory: no pose for frame {frame}")
        return self.T_w_c[k]

    def head(self, n: int) -> "Trajectory":
        """The first ``n`` poses."""
        return Trajectory(self.frames[:n], self.T_w_c[:n], self.camera)

    def to(self, camera: Camera, T_rect_raw: np.ndarray, T_raw_rect: np.ndarray | None = None) -> "Trajectory":
        """The same trajectory expressed for ``camera``.

        Args:
            camera: the target camera.
            T_rect_raw: (4, 4) raw → rectified left camera (``StereoRectifier.T_rect_raw``).
            T_raw_rect: its inverse, when the caller holds it (else computed with ``np.linalg.inv``).
        """
        if camera == self.camera:
            return self
        if camera == "raw":
            return Trajectory(self.frames, to_raw(self.T_w_c, T_rect_raw), "raw")
        inv = np.linalg.inv(T_rect_raw) if T_raw_rect is None else T_raw_rect
        return Trajectory(self.frames, to_rect(self.T_w_c, inv), "rect")
