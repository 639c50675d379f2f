"""Point-cloud QA on analytic clouds: outliers removed, density, bounding box, normal figures, files written."""

from __future__ import annotations

import json

import numpy as np
import pytest

from t2m.errors import InputError
from t2m.qa.pointcloud import density_per_cm2, pointcloud_qa, write_pointcloud_qa

DENSITY_RTOL = 0.04  # median-count density estimator on a few thousand random points
GRID_RTOL = 0.08  # lattice clouds: the count jumps with the radius


def noisy_plane(n=3000, side=0.05, z=0.06, noise=1e-4, seed=0):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-side / 2, side / 2, size=(n, 2))
    return np.c_[xy, z + rng.normal(scale=noise, size=n)]


def test_noisy_plane_with_outliers():
    rng = np.random.default_rng(1)
    plane = noisy_plane()
    outliers = np.c_[rng.uniform(-0.05, 0.05, size=(40, 2)), rng.uniform(0.07, 0.12, size=40)]
    P = np.r_[plane, outliers]
    colors = rng.uniform(size=(len(P), 3))
    cloud, qa = pointcloud_qa(P, colors=colors, camera_location=[0.0, 0.0, 0.0])
    Q = np.asarray(cloud.points)
    assert qa["points_in"] == 3040
    assert np.all(Q[:, 2] < 0.065)  # every injected outlier is gone
    assert 2900 <= qa["points_out"] <= 3000  # and few plane points with them
    assert qa["removed_fraction"] == pytest.approx(1 - qa["points_out"] / 3040)
    np.testing.assert_allclose(qa["bbox_min_m"][:2], [-0.025, -0.025], atol=1.5e-3)
    np.testing.assert_allclose(qa["bbox_max_m"][:2], [0.025, 0.025], atol=1.5e-3)
    assert qa["bbox_extent_m"][2] < 1.5e-3
    # 3000 points on 25 cm^2
    assert qa["density_per_cm2"] == pytest.approx(120.0, rel=DENSITY_RTOL)
    assert qa["normal_consistency"] > 0.99 and qa["normal_agreement"] > 0.99
    assert qa["normals"] == "towards_camera"
    N = np.asarray(cloud.normals)
    assert np.all(N[:, 2] < 0)  # facing the camera at the origin
    assert np.asarray(cloud.colors).shape == Q.shape


def test_sphere_density_and_normals():
    rng = np.random.default_rng(2)
    v = rng.normal(size=(4000, 3))
    R = 0.01
    P = R * v / np.linalg.norm(v, axis=1, keepdims=True) + [0.0, 0.0, 0.05]
    cloud, qa = pointcloud_qa(P)  # no camera: oriented without a viewpoint
    assert qa["normals"] in ("tangent_plane", "away_from_centroid")
    assert qa["points_in"] == 4000 and qa["points_out"] > 3800  # std_ratio 2: a few % of any cloud
    assert qa["density_per_cm2"] == pytest.approx(4000 / (4 * np.pi * 1.0), rel=DENSITY_RTOL)  # R = 1 cm
    np.testing.assert_allclose(qa["bbox_extent_m"], [2 * R] * 3, rtol=0.03)
    assert qa["normal_consistency"] > 0.97 and qa["normal_agreement"] > 0.97
    Q, N = np.asarray(cloud.points), np.asarray(cloud.normals)
    radial = np.abs(np.sum(N * (Q - [0, 0, 0.05]) / R, axis=1))
    assert np.median(radial) > 0.98  # normals are radial


def test_density_on_a_regular_grid_and_normal_agreement_sees_flips():
    s = 5e-4
    g = np.arange(0, 0.02, s)
    X, Y = np.meshgrid(g, g)
    P = np.c_[X.ravel(), Y.ravel(), np.full(X.size, 0.05)]
    jitter = np.random.default_rng(4).uniform(-0.3 * s, 0.3 * s, size=(len(P), 2))
    rho, spacing = density_per_cm2(P + np.c_[jitter, np.zeros(len(P))])
    assert 0.5 * s < spacing < s
    assert rho == pytest.approx(1e-4 / s ** 2, rel=GRID_RTOL)
    # normals with random signs: consistent surface, disagreeing orientation
    signs = np.where(np.random.default_rng(3).uniform(size=len(P)) < 0.5, -1.0, 1.0)
    _, qa = pointcloud_qa(P, normals=np.c_[np.zeros((len(P), 2)), signs])
    assert qa["normals"] == "given"
    assert qa["normal_consistency"] == pytest.approx(1.0)
    assert 0.3 < qa["normal_agreement"] < 0.7


def test_writes_ply_and_json(tmp_path):
    import open3d as o3d

    cloud, qa = pointcloud_qa(noisy_plane(n=500), camera_location=[0, 0, 0])
    ply, js = write_pointcloud_qa(tmp_path / "ws", cloud, qa)
    assert ply.name == "pointcloud.ply" and js.name == "qa.json"
    back = o3d.io.read_point_cloud(str(ply))
    assert len(back.points) == qa["points_out"]
    assert json.loads(js.read_text()) == qa
    assert sorted(p.name for p in (tmp_path / "ws").iterdir()) == ["pointcloud.ply", "qa.json"]  # no temporaries


def test_bad_input():
    with pytest.raises(InputError, match=r"points must have shape \(N, 3\)"):
        pointcloud_qa(np.zeros((10, 2)))
    with pytest.raises(InputError, match="at least"):
        pointcloud_qa(np.zeros((2, 3)))
    with pytest.raises(InputError, match="colors"):
        pointcloud_qa(noisy_plane(n=50), colors=np.full((50, 3), 2.0))
    with pytest.raises(InputError, match="non-finite"):
        pointcloud_qa(np.full((10, 3), np.nan))
