"""COLMAP export: pycolmap reads back the same intrinsics, poses, names and points; replaced atomically."""

from __future__ import annotations

import numpy as np
import pytest

from t2m.errors import InputError
from t2m.geometry.se3 import se3_exp
from t2m.io.colmap import read_colmap_model, write_colmap_model

POSE_TOL = 1e-9  # COLMAP stores float64 quaternions and translations


def _model(n=6, m=50, seed=0):
    rng = np.random.default_rng(seed)
    K = np.array([[300.5, 0.0, 159.25], [0.0, 301.0, 127.75], [0.0, 0.0, 1.0]])
    T = np.stack([se3_exp(rng.normal(scale=[0.01] * 3 + [0.2] * 3)) for _ in range(n)])
    names = [f"{i:06d}.png" for i in range(n)]
    return K, T, names, rng.normal(scale=0.02, size=(m, 3)) + [0, 0, 0.06], rng.integers(0, 256, (m, 3), np.uint8)


@pytest.mark.parametrize("binary,text", [(True, False), (False, True), (True, True)])
def test_pycolmap_reads_back_the_model(tmp_path, binary, text):
    import pycolmap

    K, T, names, P, C = _model()
    out = write_colmap_model(tmp_path / "sparse" / "0", K, 320, 256, T, names, P, C, binary=binary, text=text)
    files = {p.name for p in out.iterdir()}
    if binary:
        assert {"cameras.bin", "images.bin", "points3D.bin"} <= files
    if text:
        assert {"cameras.txt", "images.txt", "points3D.txt"} <= files
    rec = pycolmap.Reconstruction(str(out))
    assert rec.num_cameras() == 1 and rec.num_images() == 6 and rec.num_points3D() == 50
    cam = rec.cameras[1]
    assert cam.model_name == "PINHOLE" and (cam.width, cam.height) == (320, 256)
    np.testing.assert_allclose(cam.params, [300.5, 301.0, 159.25, 127.75], atol=0 if binary else 1e-9)
    back = read_colmap_model(out)
    assert back["names"] == names
    np.testing.assert_allclose(back["T_w_c"], T, atol=POSE_TOL)
    np.testing.assert_allclose(back["K"], K, atol=1e-9)
    order = np.lexsort(P.T)
    got = np.lexsort(back["points_xyz"].T)
    np.testing.assert_allclose(back["points_xyz"][got], P[order], atol=1e-12)
    np.testing.assert_array_equal(back["points_rgb"][got], C[order])
    # COLMAP's convention: image i projects its world points with cam_from_world = inv(T_w_c)
    im = rec.images[1]
    p_c = np.linalg.inv(T[0]) @ np.r_[P[0], 1.0]
    np.testing.assert_allclose(im.cam_from_world() * P[0], p_c[:3], atol=1e-12)


def test_replaces_an_existing_model_and_leaves_no_temporaries(tmp_path):
    K, T, names, P, C = _model()
    out = tmp_path / "model"
    write_colmap_model(out, K, 320, 256, T, names, P, C)
    write_colmap_model(out, K, 320, 256, T[:3], names[:3], P[:5], None)
    back = read_colmap_model(out)
    assert len(back["names"]) == 3 and len(back["points_xyz"]) == 5
    np.testing.assert_array_equal(back["points_rgb"], 128)
    assert [p.name for p in tmp_path.iterdir()] == ["model"]


def test_bad_input(tmp_path):
    K, T, names, P, C = _model()
    with pytest.raises(InputError, match="6 poses but 5 image names"):
        write_colmap_model(tmp_path / "m", K, 320, 256, T, names[:5], P, C)
    bad = T.copy()
    bad[2, :3, :3] *= 1.1
    with pytest.raises(InputError, match="not a rotation"):
        write_colmap_model(tmp_path / "m", K, 320, 256, bad, names, P, C)
    with pytest.raises(InputError, match="points_rgb"):
        write_colmap_model(tmp_path / "m", K, 320, 256, T, names, P, C[:3])
    with pytest.raises(InputError, match="unique"):
        write_colmap_model(tmp_path / "m", K, 320, 256, T, ["a.png"] * 6, P, C)
    with pytest.raises(InputError, match="points_xyz"):
        write_colmap_model(tmp_path / "m", K, 320, 256, T, names, P[:, :2], None)
    assert not (tmp_path / "m").exists()
