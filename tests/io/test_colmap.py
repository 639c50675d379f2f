"""COLMAP export: pycolmap reads back the same intrinsics (in COLMAP's pixel-centre convention), poses,
names and points; a COLMAP-convention renderer sees what t2m renders; masks; replaced atomically."""

from __future__ import annotations

import numpy as np
import pytest

from t2m.errors import InputError
from t2m.geometry.se3 import se3_exp
from t2m.io.colmap import COLMAP_PIXEL_CENTRE, read_colmap_model, write_colmap_masks, write_colmap_model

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
    # COLMAP's principal point is t2m's (OpenCV's) + 0.5 px
    np.testing.assert_allclose(cam.params, [300.5, 301.0, 159.75, 128.25], atol=0 if binary else 1e-9)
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


def test_a_centred_camera_is_centred_in_colmap_terms(tmp_path):
    """cx = (W - 1) / 2 in t2m (OpenCV) is W / 2 in COLMAP, as pycolmap's own centred camera has it."""
    import pycolmap

    W, H, f = 320, 256, 300.0
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    out = write_colmap_model(tmp_path / "m", K, W, H, np.eye(4)[None], ["a.png"], np.zeros((0, 3)))
    cam = pycolmap.Reconstruction(str(out)).cameras[1]
    centred = pycolmap.Camera.create_from_model_name(1, "PINHOLE", f, W, H)  # COLMAP's default principal point
    assert (cam.principal_point_x, cam.principal_point_y) == (160.0, 128.0)
    assert (cam.principal_point_x, cam.principal_point_y) == (centred.principal_point_x, centred.principal_point_y)


def _splat_colmap_convention(cam, T_c_w, means, quats, log_scales, opacity, colors):
    """A small dense 3DGS renderer as gsplat/nerfstudio use a COLMAP camera: pixel (u, v) is sampled at
    image point (u + 0.5, v + 0.5); centres projected by pycolmap's ``img_from_cam``; EWA covariance + 0.3 px²,
    a 3-sigma footprint."""
    from t2m.geometry.se3 import quat_wxyz_to_matrix

    fx, fy = cam.focal_length_x, cam.focal_length_y
    P = means @ T_c_w[:3, :3].T + T_c_w[:3, 3]
    mean2d = cam.img_from_cam(P)
    u, v = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    pix = np.stack([u, v], -1)
    rgb, T = np.zeros((cam.height, cam.width, 3)), np.ones((cam.height, cam.width))
    for i in np.argsort(P[:, 2]):  # front to back
        x, y, z = P[i]
        J = np.array([[fx / z, 0, -fx * x / z ** 2], [0, fy / z, -fy * y / z ** 2]])
        M = T_c_w[:3, :3] @ quat_wxyz_to_matrix(quats[i]) @ np.diag(np.exp(log_scales[i]))
        S = J @ M @ M.T @ J.T + 0.3 * np.eye(2)
        d = pix - mean2d[i]
        a = np.minimum(0.99, opacity[i] * np.exp(-0.5 * np.einsum("hwi,ij,hwj->hw", d, np.linalg.inv(S), d)))
        k = min(3.0, np.sqrt(2 * np.log(max(opacity[i] * 255, 1.0))))  # footprint: k sigma box, as 3DGS
        box = (np.abs(d[..., 0]) <= k * np.sqrt(S[0, 0])) & (np.abs(d[..., 1]) <= k * np.sqrt(S[1, 1]))
        a = np.where(box & (a >= 1 / 255), a, 0.0)
        rgb += (T * a)[..., None] * colors[i]
        T *= 1 - a
    return rgb


def test_rendering_with_the_colmap_camera_matches_t2m(tmp_path):
    """A renderer that trusts the COLMAP model (pixel centres at +0.5) sees what t2m's rasterizer renders."""
    import pycolmap
    import torch

    from t2m.mapping.rasterizer import render

    rng = np.random.default_rng(3)
    W, H = 64, 48
    K = np.array([[60.0, 0, 31.5], [0, 61.0, 23.25], [0, 0, 1]])
    T_w_c = se3_exp(np.r_[0.002, -0.001, 0.0, 0.02, -0.01, 0.03])
    n = 40
    means = (T_w_c[:3, :3] @ np.c_[rng.uniform(-0.025, 0.025, n), rng.uniform(-0.02, 0.02, n),
                                   rng.uniform(0.05, 0.07, n)].T).T + T_w_c[:3, 3]
    quats = rng.normal(size=(n, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    log_scales = np.log(rng.uniform(2e-4, 8e-4, (n, 3)))
    logits, colors = rng.normal(1.0, 1.0, n), rng.uniform(0, 1, (n, 3))
    out = write_colmap_model(tmp_path / "m", K, W, H, T_w_c[None], ["a.png"], means)
    rec = pycolmap.Reconstruction(str(out))
    cam = rec.cameras[1]
    T_c_w = np.eye(4)
    T_c_w[:3, :4] = rec.images[1].cam_from_world().matrix()
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float64)  # noqa: E731
    ours = render(t(means), t(quats), t(log_scales), t(logits), t(colors), K, np.linalg.inv(T_w_c), W, H,
                  backend="reference").rgb.numpy()
    theirs = _splat_colmap_convention(cam, T_c_w, means, quats, log_scales, 1 / (1 + np.exp(-logits)), colors)
    assert ours.max() > 0.5  # the scene is in view
    psnr = lambda a: -10 * np.log10(np.mean((a - ours) ** 2))  # noqa: E731
    # the same image up to the renderers' footprint edges (alpha ~ 1/255 there): ~72 dB
    assert psnr(theirs) > 60 and np.abs(theirs - ours).max() < 0.02
    # without the +0.5 (the old export) the trusting renderer is half a pixel off
    fx, fy, cx, cy = cam.params
    cam.params = [fx, fy, cx - COLMAP_PIXEL_CENTRE, cy - COLMAP_PIXEL_CENTRE]
    shifted = _splat_colmap_convention(cam, T_c_w, means, quats, log_scales, 1 / (1 + np.exp(-logits)), colors)
    assert psnr(shifted) < 35  # ~28 dB


def test_masks_for_the_trainers(tmp_path):
    import cv2

    m = np.zeros((8, 10), bool)
    m[2:5, 3:9] = True
    out = write_colmap_masks(tmp_path / "masks", ["000000.png", "000001.jpg"], [m, ~m])
    assert sorted(p.name for p in out.iterdir()) == ["000000.png", "000001.png"]  # nerfstudio: name.with_suffix(.png)
    a = cv2.imread(str(out / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert a.dtype == np.uint8 and a.shape == (8, 10)  # one channel
    np.testing.assert_array_equal(a, np.where(m, 255, 0))  # nonzero = keep
    with pytest.raises(InputError, match="2 image names but 1 masks"):
        write_colmap_masks(tmp_path / "x", ["a.png", "b.png"], [m])
