"""Rendered-depth metrics: the figures, and ground truth of the raw camera brought into the rectified one."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from t2m.config import SynthConfig
from t2m.errors import InputError
from t2m.eval.depth_metrics import depth_errors, raw_depth_to_rectified
from t2m.frontend.rectify import StereoRectifier
from t2m.io.sources import open_sequence
from t2m.synthetic import write_sequence


def test_depth_errors_by_hand():
    ref = np.full((2, 3), 0.05)
    pred = ref.copy()
    pred[0, 0] = 0.07  # ratio 1.4: fails delta
    pred[0, 1] = 0.0  # no render: left out
    mask = np.ones((2, 3), bool)
    mask[1, 2] = False
    e = depth_errors(pred, ref, mask)
    assert e["n_pixels"] == 4
    assert e["rmse_mm"] == pytest.approx(1e3 * np.sqrt(0.02 ** 2 / 4))
    assert e["abs_rel"] == pytest.approx(0.4 / 4)
    assert e["delta_1_25"] == pytest.approx(0.75)
    assert np.isnan(depth_errors(pred, ref, np.zeros((2, 3), bool))["rmse_mm"])
    with pytest.raises(InputError, match="same"):
        depth_errors(pred, ref[:1])


def test_raw_ground_truth_depth_lands_on_the_same_points_in_the_rectified_camera(tmp_path):
    write_sequence(SynthConfig(frames=1, width=160, height=128, seed=2, deform="none", distort=True, pngs=True),
                   tmp_path / "seq", progress=False)
    src = open_sequence(tmp_path / "seq")
    rect = StereoRectifier(src.calibration)
    assert not np.allclose(rect.R1, np.eye(3))  # the test needs a rectification that turns the camera
    raw = np.load(tmp_path / "seq" / "gt" / "depth" / "000000.npy")
    z = raw_depth_to_rectified(raw, rect)
    v, u = np.nonzero(z > 0)
    assert len(u) > 0.8 * z.size
    # each rectified pixel's 3D point, taken back to the raw camera and projected with its distortion,
    # meets the raw depth map where the raw depth is that point's z
    X_rect = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(rect.K).T * z[v, u][:, None]
    X_raw = X_rect @ rect.R1  # R1^T x, row-wise
    c = src.calibration
    p, _ = cv2.projectPoints(X_raw, np.zeros(3), np.zeros(3), c.K_left, c.dist_left)
    p = np.rint(p.reshape(-1, 2)).astype(int)
    ok = (p[:, 0] >= 0) & (p[:, 0] < 160) & (p[:, 1] >= 0) & (p[:, 1] < 128)
    rel = np.abs(raw[p[ok, 1], p[ok, 0]] - X_raw[ok, 2]) / X_raw[ok, 2]
    assert np.median(rel) < 1e-6
    # read without the conversion, the rotated camera's depth differs by far more
    assert np.median(np.abs(raw[v, u] - z[v, u]) / z[v, u]) > 10 * max(np.median(rel), 1e-7)
