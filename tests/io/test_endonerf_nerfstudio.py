"""The EndoNeRF layout and nerfstudio's transforms.json: conventions against known cameras, round trips."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from t2m.errors import CalibrationError, InputError
from t2m.geometry.se3 import se3_exp
from t2m.io.depth import depth_to_png
from t2m.io.endonerf import (POSES_BOUNDS, EndoNeRFFrames, endonerf_camera, read_poses_bounds, resample_to_camera,
                             write_endonerf_frame, write_poses_bounds)
from t2m.io.nerfstudio import read_transforms, write_transforms

POSE_TOL = 1e-9
W, H, F = 64, 48, 50.0


def _poses(n: int = 4, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([se3_exp(np.r_[rng.normal(0, 0.01, 3), rng.normal(0, 0.2, 3)]) for _ in range(n)])


def _deform3dgs_c2w(row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What Deform3DGS' EndoNeRF_Dataset.load_meta makes of one row (an independent transcription)."""
    pose = row[:15].reshape(3, 5)
    h, w, focal = pose[:, -1]
    K = np.array([[focal, 0, w // 2], [0, focal, h // 2], [0, 0, 1]])
    pose = np.concatenate([pose[:, :1], -pose[:, 1:2], -pose[:, 2:3], pose[:, 3:4]], -1)
    return np.concatenate([pose, [[0, 0, 0, 1]]], 0), K


def test_poses_bounds_as_deform3dgs_reads_them(tmp_path):
    T = _poses()
    K = endonerf_camera(W, H, F)
    write_poses_bounds(tmp_path / POSES_BOUNDS, T, K, (W, H), (0.03, 0.2))
    rows = np.load(tmp_path / POSES_BOUNDS)
    assert rows.shape == (4, 17)
    for row, T_i in zip(rows, T):
        c2w, K_loaded = _deform3dgs_c2w(row)
        assert np.allclose(K_loaded, K)
        # the loader's c2w is OpenCV and in the file's unit, millimetres
        assert np.allclose(c2w[:3, :3], T_i[:3, :3], atol=POSE_TOL)
        assert np.allclose(c2w[:3, 3], T_i[:3, 3] * 1000.0, atol=1e-6)
    assert np.allclose(rows[:, 15:], [30.0, 200.0])
    T_back, K_back, size, bounds = read_poses_bounds(tmp_path / POSES_BOUNDS)
    assert size == (W, H) and np.allclose(K_back, K) and np.allclose(bounds, [0.03, 0.2])
    assert np.abs(T_back - T).max() < POSE_TOL


def test_a_known_camera_in_poses_bounds():
    """A camera at (0, 0, -0.05) m looking along world +z: its block is [x, -y, -z] = diag(1, -1, -1)."""
    import tempfile
    from pathlib import Path

    T = np.eye(4)
    T[2, 3] = -0.05
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / POSES_BOUNDS
        write_poses_bounds(p, T[None], endonerf_camera(W, H, F), (W, H), (0.01, 0.1))
        P = np.load(p)[0, :15].reshape(3, 5)
    assert np.allclose(P[:, :3], np.diag([1.0, -1.0, -1.0]))
    assert np.allclose(P[:, 3], [0, 0, -50.0]) and np.allclose(P[:, 4], [H, W, F])


def test_poses_bounds_refuses_what_the_layout_cannot_hold(tmp_path):
    K = endonerf_camera(W, H, F)
    K[0, 2] += 0.5
    with pytest.raises(InputError, match="principal point"):
        write_poses_bounds(tmp_path / POSES_BOUNDS, _poses(1), K, (W, H), (0.01, 0.1))
    np.save(tmp_path / "bad.npy", np.zeros((3, 12)))
    with pytest.raises(CalibrationError, match="bad.npy"):
        read_poses_bounds(tmp_path / "bad.npy")


def test_resampling_moves_the_principal_point_exactly():
    """A pixel feature seen by K_from at u lands where K_to projects the same ray."""
    K_from = np.array([[F, 0, 30.0], [0, F, 21.0], [0, 0, 1]])
    K_to = endonerf_camera(W, H, F)  # (32, 24)
    img = np.zeros((H, W), np.float32)
    img[10, 20] = 1.0
    out = resample_to_camera(img, K_from, K_to, nearest=True)
    assert np.argwhere(out == 1.0).tolist() == [[13, 22]]
    same = resample_to_camera(img, K_to, K_to)
    assert np.array_equal(same, img)


def test_depth_png_is_millimetres():
    d = np.array([[0.0, 0.0301, np.nan, 70.0]], np.float32)
    assert depth_to_png(d).tolist() == [[0, 30, 0, 0]]  # beyond 65.535 m: none


def _endonerf_folder(tmp_path, n=3, polarity_tool=True):
    T = _poses(n)
    K = endonerf_camera(W, H, F)
    rng = np.random.default_rng(1)
    rgb = [rng.integers(0, 255, (H, W, 3), dtype=np.uint8) for _ in range(n)]
    depth = [np.full((H, W), 0.05 + 0.001 * i, np.float32) for i in range(n)]
    tissue = np.ones((H, W), bool)
    tissue[:10, :10] = False
    for i in range(n):
        write_endonerf_frame(tmp_path, i, rgb[i], depth[i], tissue, K, K)
    write_poses_bounds(tmp_path / POSES_BOUNDS, T, K, (W, H), (0.04, 0.06))
    return T, K, rgb, depth, tissue


def test_endonerf_folder_reads_back(tmp_path):
    from t2m.io.depth import DepthFolder
    from t2m.io.monocular import open_mono_sequence

    T, K, rgb, depth, tissue = _endonerf_folder(tmp_path)
    m = cv2.imread(str(tmp_path / "masks" / "frame-000000.mask.png"), cv2.IMREAD_UNCHANGED)
    assert m.dtype == np.uint8 and m[0, 0] == 255 and m[20, 20] == 0  # EndoNeRF: 255 = tool
    files = EndoNeRFFrames(tmp_path)
    assert len(files.images) == 3
    src = open_mono_sequence(tmp_path)
    assert src.layout == "endonerf" and len(src) == 3
    assert np.allclose(src.calibration.K, K)
    assert np.abs(src.poses - T).max() < POSE_TOL
    fr = src.frame(1)
    assert np.array_equal(fr.mask, tissue)
    assert np.allclose(fr.left, rgb[1] / 255.0, atol=1e-6)
    maps = DepthFolder(tmp_path / "depth", kind="metric")
    assert np.allclose(maps.read(2), depth[2], atol=5e-4)
    with pytest.raises(InputError, match="frame 3"):
        maps.path(3)


def test_mask_polarity_option_and_inverted_warning(tmp_path, caplog):
    from t2m.io.monocular import open_mono_sequence

    _, _, _, _, tissue = _endonerf_folder(tmp_path)
    src = open_mono_sequence(tmp_path, mask_polarity="tissue")  # the wrong polarity for this folder
    assert np.array_equal(src.frame(0).mask, ~tissue)
    assert any("look inverted" in r.getMessage() and "--mask-polarity tool" in r.getMessage()
               for r in caplog.records)
    caplog.clear()
    open_mono_sequence(tmp_path)
    assert not any("inverted" in r.getMessage() for r in caplog.records)


def test_count_mismatch_names_the_folder(tmp_path):
    _endonerf_folder(tmp_path)
    (tmp_path / "depth" / "frame-000002.depth.png").unlink()
    with pytest.raises(Exception, match="depth: 2 files for the 3 poses"):
        EndoNeRFFrames(tmp_path)


def test_transforms_json_against_a_known_camera(tmp_path):
    """nerfstudio's convention, checked by projecting a world point the way nerfstudio's cameras do."""
    from t2m.geometry.camera import project, transform_points
    from t2m.geometry.se3 import se3_inverse

    K = np.array([[60.0, 0, 31.0], [0, 62.0, 25.0], [0, 0, 1]])
    T = _poses(3, seed=5)
    write_transforms(tmp_path / "transforms.json", K, (W, H), [4, 5, 6], T)
    meta = read_transforms(tmp_path / "transforms.json")
    assert meta["frames"] == [4, 5, 6] and meta["size"] == (W, H) and np.allclose(meta["K"], K)
    assert np.abs(meta["T_w_c"] - T).max() < POSE_TOL
    assert meta["depth_file_path"][0] == "depth/frame_000004.png" and meta["mask_path"][2] == "masks/frame_000006.png"
    import json

    raw = json.loads((tmp_path / "transforms.json").read_text())
    X_w = np.array([0.01, -0.004, 0.06])
    for fr, T_i in zip(raw["frames"], T):
        c2w = np.asarray(fr["transform_matrix"])
        # nerfstudio / OpenGL camera: looks down -z, y up: u = fx x / -z + cx, v = -fy y / -z + cy, in image
        # coordinates whose pixel (u, v) has its centre at (u + 0.5, v + 0.5) (nerfstudio's pixel_offset)
        x, y, z = (np.linalg.inv(c2w) @ np.r_[X_w, 1.0])[:3]
        u_ns = np.array([raw["fl_x"] * x / -z + raw["cx"], -raw["fl_y"] * y / -z + raw["cy"]])
        uv, _ = project(transform_points(se3_inverse(T_i), X_w[None]), K)
        assert np.allclose(u_ns - 0.5, uv[0], atol=1e-9)


def test_stereo_mask_polarity_through_the_config(tmp_path, caplog):
    from t2m.chain import FrontEnd
    from t2m.config import SynthConfig, load_config
    from t2m.errors import ConfigError
    from t2m.io.sources import open_sequence
    from t2m.synthetic import write_sequence

    write_sequence(SynthConfig(frames=2, width=64, height=48, pngs=True), tmp_path / "seq", progress=False)
    with open_sequence(tmp_path / "seq") as src:
        tissue = src.frame(1).mask
    assert tissue.mean() > 0.5 and not any("inverted" in r.getMessage() for r in caplog.records)
    cfg = load_config(None, ["rectify.mask_polarity=tool"])
    front = FrontEnd.open(tmp_path / "seq", cfg)
    try:
        assert np.array_equal(front.raw.frame(1).mask, ~tissue)
    finally:
        front.close()
    assert any("look inverted" in r.getMessage() for r in caplog.records)
    with pytest.raises(ConfigError, match="mask_polarity"):
        load_config(None, ["rectify.mask_polarity=inverted"])
