"""Independent baselines run on the same inputs as t2m (for the benchmarks)."""

from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np

from t2m.errors import InputError
from t2m.geometry.se3 import se3_inverse
from t2m.imageops import to_uint8


def open3d_rgbd_odometry(images: Sequence[np.ndarray], depths: Sequence[np.ndarray], K: Any,
                         T_rect_raw: Any = None) -> tuple[np.ndarray, float]:
    """Chained frame-to-frame Open3D RGB-D odometry (hybrid photometric + geometric Jacobian).

    Args:
        images: (H, W, 3) float RGB in [0, 1], rectified left views.
        depths: matching (H, W) float32 depth maps, metres, 0 = invalid.
        K: (3, 3) rectified intrinsics.
        T_rect_raw: (4, 4) raw → rectified left camera (``StereoRectifier.T_rect_raw``);
            when given, the poses are of the raw left camera, like ``odometry.tum``.

    Returns:
        ``(T_w_c (N, 4, 4), median ms per frame pair)``; world = the (raw) left camera of
        frame 0. A pair Open3D cannot align contributes zero motion.
    """
    import open3d as o3d

    if len(images) != len(depths) or len(images) == 0:
        raise InputError(f"open3d_rgbd_odometry: need as many images as depth maps, "
                         f"got {len(images)} and {len(depths)}")
    K = np.asarray(K, np.float64)
    h, w = np.asarray(depths[0]).shape
    intr = o3d.camera.PinholeCameraIntrinsic(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    opt = o3d.pipelines.odometry.OdometryOption()
    jac = o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm()

    def rgbd(rgb: np.ndarray, d: np.ndarray) -> Any:
        return o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(to_uint8(rgb, "floor"))),
            o3d.geometry.Image(np.ascontiguousarray(np.asarray(d, np.float32))),
            depth_scale=1.0, depth_trunc=10.0, convert_rgb_to_intensity=True)

    T = [np.eye(4)]
    ms = []
    prev = rgbd(images[0], depths[0])
    for rgb, d in zip(images[1:], depths[1:]):
        cur = rgbd(rgb, d)
        t0 = time.perf_counter()
        # source = cur, target = prev: the transform maps current-camera points into the previous camera
        ok, T_prev_cur, _ = o3d.pipelines.odometry.compute_rgbd_odometry(cur, prev, intr, np.eye(4), jac, opt)
        ms.append(1e3 * (time.perf_counter() - t0))
        T.append(T[-1] @ (T_prev_cur if ok else np.eye(4)))
        prev = cur
    T = np.stack(T)
    if T_rect_raw is not None:
        T = T @ np.asarray(T_rect_raw, np.float64)
        T = se3_inverse(T[0]) @ T
    return T, float(np.median(ms)) if ms else float("nan")
