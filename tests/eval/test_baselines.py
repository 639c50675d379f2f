"""Open3D's RGB-D odometry baseline: conventions checked on an analytic rigid scene."""

import numpy as np
import pytest

from t2m.config import SynthConfig
from t2m.errors import InputError
from t2m.eval.baselines import open3d_rgbd_odometry
from t2m.eval.trajectory_metrics import trajectory_errors
from t2m.synthetic import SyntheticScene


def test_recovers_a_rigid_camera_motion_from_gt_depth():
    scene = SyntheticScene(SynthConfig(frames=6, width=160, height=128, deform="none", motion="moving", seed=3))
    frames = [scene.render(t) for t in range(6)]
    T, ms = open3d_rgbd_odometry([f.left for f in frames], [f.depth_left for f in frames], scene.K)
    gt = scene.poses_left()
    assert T.shape == (6, 4, 4) and np.allclose(T[0], np.eye(4)) and ms > 0
    moved = np.linalg.norm(gt[-1, :3, 3] - gt[0, :3, 3])
    err = trajectory_errors(T, gt, align=False).ate_rmse_unaligned
    assert moved > 1e-3 and err < 0.2 * moved  # the right direction and frame convention, not just noise


def test_mismatched_inputs():
    with pytest.raises(InputError, match="as many images"):
        open3d_rgbd_odometry([np.zeros((4, 4, 3))], [], np.eye(3))
