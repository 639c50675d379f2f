"""Ground-truth readers of real datasets: 16-bit PNG / .npy depth, SCARED scene_points TIFF, frame_data poses."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from t2m.errors import InputError
from t2m.io.groundtruth import GTDepthFolder, is_scared_frame_data, read_gt_depth, read_scared_poses


def test_png_depth_units_and_scale(tmp_path):
    cv2.imwrite(str(tmp_path / "000003.png"), np.array([[0, 50, 1000]], np.uint16))
    assert np.allclose(read_gt_depth(tmp_path / "000003.png"), [[0, 0.05, 1.0]])
    assert np.allclose(read_gt_depth(tmp_path / "000003.png", unit="m"), [[0, 50, 1000]])
    c3vd = read_gt_depth(tmp_path / "000003.png", scale=100 / 65535)  # C3VD: 0..65535 = 0..100 mm
    assert c3vd[0, 2] == pytest.approx(1000 * 100 / 65535 * 1e-3, rel=1e-6)
    cv2.imwrite(str(tmp_path / "rgb.png"), np.zeros((2, 2, 3), np.uint8))
    with pytest.raises(InputError, match="rgb.png: expected a single-channel 16-bit"):
        read_gt_depth(tmp_path / "rgb.png")


def test_scared_scene_points_tiff_takes_z_of_the_left_half(tmp_path):
    tifffile = pytest.importorskip("tifffile")  # writes the file as SCARED's tools do (X, Y, Z channel order)
    H, W = 4, 5
    pts = np.zeros((2 * H, W, 3), np.float32)
    pts[:H, :, 0], pts[:H, :, 1], pts[:H, :, 2] = 1.0, 2.0, 60.0  # left view: Z = 60 mm
    pts[H:, :, 2] = 99.0  # the right view below
    pts[0, 0] = np.nan  # no measurement
    tifffile.imwrite(tmp_path / "scene_points000007.tiff", pts, photometric="rgb")
    d = read_gt_depth(tmp_path / "scene_points000007.tiff", height=H)
    assert d.shape == (H, W) and d[0, 0] == 0 and np.allclose(d.ravel()[1:], 0.06)
    folder = GTDepthFolder(tmp_path)
    assert 7 in folder and 6 not in folder
    assert np.allclose(folder.read(7, height=H)[1:], 0.06)
    with pytest.raises(InputError, match="neither the frames' 3"):
        read_gt_depth(tmp_path / "scene_points000007.tiff", height=3)


def test_depth_folder_index_clash_and_missing(tmp_path):
    np.save(tmp_path / "000001.npy", np.ones((2, 2), np.float32))
    assert GTDepthFolder(tmp_path).read(1).tolist() == [[1, 1], [1, 1]]
    with pytest.raises(InputError, match="no depth map of frame 2"):
        GTDepthFolder(tmp_path).read(2)
    cv2.imwrite(str(tmp_path / "frame-000001.depth.png"), np.ones((2, 2), np.uint16))
    with pytest.raises(InputError, match="frame 1 also has"):
        GTDepthFolder(tmp_path)


def test_scared_frame_data_poses(tmp_path):
    fd = tmp_path / "data" / "frame_data"
    fd.mkdir(parents=True)
    for i in (2, 0, 1):
        T = np.eye(4)
        T[:3, 3] = [i * 1.0, 0.0, -2.0 * i]  # mm
        (fd / f"frame_data{i:06d}.json").write_text(json.dumps({"camera-calibration": {}, "camera-pose": T.tolist()}))
    assert is_scared_frame_data(fd) and is_scared_frame_data(fd / "frame_data000000.json")
    stamps, T = read_scared_poses(tmp_path / "data")
    assert stamps.tolist() == [0, 1, 2]
    assert np.allclose(T[:, :3, 3], [[0, 0, 0], [0.001, 0, -0.002], [0.002, 0, -0.004]])
    (fd / "frame_data000003.json").write_text(json.dumps({"camera-pose": [[1, 0], [0, 1]]}))
    with pytest.raises(InputError, match="frame_data000003.json: camera-pose is not a rigid"):
        read_scared_poses(fd)
