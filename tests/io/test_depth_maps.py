"""Precomputed depth map files: .npy metres and 16-bit .png millimetres, read back; every bad file named."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from t2m.config import DepthConfig
from t2m.errors import InputError
from t2m.frontend.depth import PrecomputedDepth, make_estimator
from t2m.io.depth import DepthFolder, open_precomputed, read_depth_map


def test_precomputed_round_trip_and_errors(tmp_path: Path):
    rng = np.random.default_rng(2)
    z = rng.uniform(0.04, 0.12, (12, 16)).astype(np.float32)
    z[0, 0] = 0.0
    d = tmp_path / "maps"
    d.mkdir()
    np.save(d / "000000.npy", z)
    cv2.imwrite(str(d / "000001.png"), np.rint(z * 1000).astype(np.uint16))
    cfg = DepthConfig()
    est = make_estimator(cfg, fB=1.2, precomputed=DepthFolder(d))
    assert isinstance(est, PrecomputedDepth)
    mask = np.ones_like(z, bool)
    mask[5, 5] = False
    a = est.load(0, shape=z.shape, mask=mask)
    np.testing.assert_array_equal(a.depth[mask & (z > 0)], z[mask & (z > 0)])
    assert not a.valid[0, 0] and not a.valid[5, 5] and a.disparity[1, 1] == pytest.approx(1.2 / z[1, 1])
    b = est.load(1, shape=z.shape)
    np.testing.assert_allclose(b.depth[b.valid], z[b.valid], atol=0.5e-3 + 1e-7)  # mm quantisation
    frame = type("F", (), {"index": 0, "left": np.zeros((12, 16, 3), np.float32), "mask": None})()
    assert est.estimate_frame(frame).valid.sum() == z.size - 1
    with pytest.raises(InputError, match="frame index"):
        est.estimate(frame.left, frame.left)
    with pytest.raises(InputError, match=r"000007\.npy: depth map of frame 7 not found"):
        est.load(7)
    with pytest.raises(InputError, match="but the frames are 20x12"):
        est.load(0, shape=(12, 20))
    np.save(d / "000001.npy", z)
    with pytest.raises(InputError, match="both"):
        est.load(1)
    np.save(d / "000002.npy", z * 1000)
    with pytest.raises(InputError, match="must be in metres"):
        est.load(2)
    np.save(d / "000003.npy", -z)
    with pytest.raises(InputError, match="negative"):
        est.load(3)
    np.save(d / "000004.npy", np.rint(z * 1000).astype(np.int32))
    with pytest.raises(InputError, match="float array of metres"):
        est.load(4)
    cv2.imwrite(str(d / "000005.png"), np.zeros((12, 16), np.uint8))
    with pytest.raises(InputError, match="16-bit PNG of millimetres"):
        est.load(5)
    with pytest.raises(InputError, match="depth folder not found"):
        DepthFolder(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no depth maps"):
        open_precomputed(tmp_path / "empty")


def test_read_depth_map_and_open_precomputed(tmp_path: Path):
    z = np.full((4, 5), 0.05, np.float64)
    z[1, 1], z[2, 2] = np.nan, np.inf
    np.save(tmp_path / "000000.npy", z[..., None])  # (H, W, 1) is accepted
    a = read_depth_map(tmp_path / "000000.npy")
    assert a.dtype == np.float32 and a.shape == (4, 5) and a[1, 1] == 0 and a[2, 2] == 0
    (tmp_path / "000001.npy").write_bytes(b"not numpy")
    with pytest.raises(InputError, match=r"000001\.npy: not a readable \.npy file"):
        read_depth_map(tmp_path / "000001.npy")
    (tmp_path / "000002.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match=r"000002\.png: unreadable or corrupt PNG"):
        read_depth_map(tmp_path / "000002.png")
    est = open_precomputed(tmp_path, fB=1.0)
    assert isinstance(est, PrecomputedDepth) and isinstance(est.maps, DepthFolder) and est.fB == 1.0
    assert est.maps.path(0) == tmp_path / "000000.npy"
    np.testing.assert_array_equal(est.load(0).depth, a)


@pytest.mark.parametrize("cut", [0, 10, 200, -7])
def test_a_truncated_workspace_depth_map_is_one_error(tmp_path, cut):
    # Issue 16.5: what `--resume` reads back; a zero-byte file was an EOFError traceback.
    from t2m.io.depth import read_workspace_depth, workspace_depth_path, write_workspace_depth

    path = write_workspace_depth(tmp_path, 3, np.full((12, 16), 0.05, np.float32))
    assert read_workspace_depth(tmp_path, 3).shape == (12, 16)
    data = path.read_bytes()
    path.write_bytes(data[:cut] if cut >= 0 else data[:len(data) + cut])
    with pytest.raises(InputError, match=r"000003\.npy: unreadable depth map .*truncated"):
        read_workspace_depth(tmp_path, 3)
    assert workspace_depth_path(tmp_path, 3) == path


def test_a_workspace_depth_map_of_the_wrong_shape_is_refused(tmp_path):
    from t2m.io.depth import read_workspace_depth, workspace_depth_path

    workspace_depth_path(tmp_path, 0).parent.mkdir(parents=True)
    np.save(workspace_depth_path(tmp_path, 0), np.zeros(5, np.int64))
    with pytest.raises(InputError, match=r"expected an \(H, W\) float depth map, got int64 \(5,\)"):
        read_workspace_depth(tmp_path, 0)


def test_a_truncated_tracks_file_is_one_error(tmp_path):
    from t2m.io.tracks import read_tracks

    (tmp_path / "tracks.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(InputError, match="not a readable tracks file"):
        read_tracks(tmp_path / "tracks.npz")
