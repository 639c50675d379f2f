"""Stereo calibration: one dataclass and readers/writers for the formats users have.

Formats (see ``docs/formats.md``):

* StereoMIS ``StereoCalibration.ini``: sections ``[StereoLeft]`` and
  ``[StereoRight]`` with ``res_x res_y fc_x fc_y cc_x cc_y kc_0..kc_7``; the
  right section adds ``R_0..R_8`` (row-major) and ``T_0..T_2`` in millimetres,
  OpenCV ``stereoCalibrate`` convention ``X_right = R @ X_left + T``.
* OpenCV FileStorage YAML/XML with ``M1 D1 M2 D2 R T`` and the image size.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class StereoCalibration:
    """Intrinsics and extrinsics of a stereo rig, in SI units.

    Attributes:
        image_size: (width, height) in pixels of each view.
        K_left: (3, 3) float64 intrinsics of the left camera.
        dist_left: (n,) float64 OpenCV distortion coefficients
            (k1, k2, p1, p2[, k3[, k4, k5, k6]]) of the left camera.
        K_right: (3, 3) float64 intrinsics of the right camera.
        dist_right: (n,) float64 distortion of the right camera.
        R: (3, 3) float64 rotation, left camera to right camera.
        T: (3,) float64 translation in metres, ``X_right = R @ X_left + T``.
        source: the file the calibration was read from, if any.
    """

    image_size: tuple[int, int]
    K_left: np.ndarray
    dist_left: np.ndarray
    K_right: np.ndarray
    dist_right: np.ndarray
    R: np.ndarray
    T: np.ndarray
    source: Path | None = field(default=None, compare=False)

    @property
    def baseline(self) -> float:
        """Distance between the two optical centres, metres."""
        return float(np.linalg.norm(self.T))

    @property
    def T_right_left(self) -> np.ndarray:
        """(4, 4) float64 pose mapping left-camera points to the right camera."""
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.T
        return T
