"""Meshes: TSDF fusion of analytic depth maps lands on the surface within a voxel; \
Poisson on sphere points; atomic writes."""

from __future__ import annotations

import numpy as np
import pytest

from t2m.errors import InputError
from t2m.geometry.se3 import se3_exp
from t2m.qa.mesh import TSDFFusion, mesh_from_points, mesh_from_rgbd, mesh_summary, write_mesh

W, H = 80, 64
K = np.array([[80.0, 0.0, (W - 1) / 2], [0.0, 80.0, (H - 1) / 2], [0.0, 0.0, 1.0]])
VOXEL = 1e-3
CENTRE = np.array([0.0, 0.0, 0.06])
RADIUS = 0.015


def rays_world(T_w_c):
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    r_c = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T  # z = 1: ray length t is the depth
    return T_w_c[:3, 3], r_c @ T_w_c[:3, :3].T


def plane_depth(T_w_c, z=0.06):
    o, d = rays_world(T_w_c)
    t = (z - o[2]) / d[..., 2]
    return np.where(t > 0, t, 0.0).astype(np.float32)


def sphere_depth(T_w_c):
    o, d = rays_world(T_w_c)
    oc = o - CENTRE
    a = np.sum(d * d, -1)
    b = 2 * np.sum(d * oc, -1)
    c = oc @ oc - RADIUS ** 2
    disc = b * b - 4 * a * c
    t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    return np.where(disc > 0, t, 0.0).astype(np.float32)


def look_at(eye, target=CENTRE):
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.c_[x, np.cross(z, x), z]
    T[:3, 3] = eye
    return T


def test_tsdf_of_a_plane_lies_on_the_plane():
    poses = [se3_exp(np.array([0.004 * i, -0.002 * i, 0.001 * i, 0.02 * i, -0.03 * i, 0.01 * i])) for i in range(4)]
    depths = [plane_depth(T) for T in poses]
    colors = [np.full((H, W, 3), 0.25 * (i + 1)) for i in range(4)]
    mesh = mesh_from_rgbd(depths, colors, K, poses, voxel=VOXEL)
    V = np.asarray(mesh.vertices)
    assert len(V) > 1000 and len(mesh.triangles) > 1000
    assert np.abs(V[:, 2] - 0.06).max() < VOXEL
    assert np.asarray(mesh.vertex_colors).shape == V.shape
    # the mask keeps pixels out: a masked-out half leaves no surface there
    masks = [np.broadcast_to(np.arange(W) < W // 2, (H, W)) for _ in poses]
    half = np.asarray(mesh_from_rgbd(depths[:1], None, K, poses[:1], masks=masks[:1], voxel=VOXEL).vertices)
    assert half[:, 0].max() < 0.002


def test_tsdf_of_a_sphere_lies_on_the_sphere():
    fusion = TSDFFusion(K, W, H, voxel=VOXEL)
    for eye in ([0, 0, 0], [0.03, 0, 0.01], [-0.03, 0, 0.01], [0, 0.03, 0.01], [0, -0.03, 0.01]):
        T = look_at(np.array(eye, float))
        fusion.integrate(sphere_depth(T), None, T)
    V = np.asarray(fusion.extract_mesh().vertices)
    r = np.linalg.norm(V - CENTRE, axis=1)
    assert len(V) > 500
    assert np.abs(r - RADIUS).max() < VOXEL


def test_poisson_on_sphere_points(tmp_path):
    import open3d as o3d

    rng = np.random.default_rng(0)
    v = rng.normal(size=(3000, 3))
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    mesh = mesh_from_points(CENTRE + RADIUS * n, normals=n, depth=7, density_quantile=0.0)
    V = np.asarray(mesh.vertices)
    r = np.linalg.norm(V - CENTRE, axis=1)
    assert len(V) > 1000
    assert np.percentile(np.abs(r - RADIUS), 99) < 5e-4
    assert mesh_summary(mesh)["area_cm2"] == pytest.approx(4 * np.pi * 1.5 ** 2, rel=0.02)
    path = write_mesh(tmp_path / "mesh.ply", mesh)
    back = o3d.io.read_triangle_mesh(str(path))
    assert len(back.vertices) == len(V) and len(back.triangles) == len(mesh.triangles)
    assert [p.name for p in tmp_path.iterdir()] == ["mesh.ply"]


def test_poisson_on_an_open_cap_does_not_balloon():
    """A cap seen from the camera (polar angle < 60 deg): trimming and the crop remove the closing surface."""
    rng = np.random.default_rng(1)
    v = rng.normal(size=(6000, 3))
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    cap = n[n[:, 2] < -0.5]
    for normals in (cap, None):  # given, or estimated and oriented towards the camera
        mesh = mesh_from_points(CENTRE + RADIUS * cap, normals=normals, depth=7, camera_location=[0.0, 0.0, 0.0])
        r = np.linalg.norm(np.asarray(mesh.vertices) - CENTRE, axis=1)
        assert np.percentile(np.abs(r - RADIUS), 99) < 5e-4
        cap_area = 2 * np.pi * 1.5 ** 2 * 0.5  # cm^2
        assert mesh_summary(mesh)["area_cm2"] == pytest.approx(cap_area, rel=0.1)


def test_bad_input(tmp_path):
    import open3d as o3d

    with pytest.raises(InputError, match="no frames"):
        mesh_from_rgbd([], None, K, [])
    with pytest.raises(InputError, match="2 depth maps but 1 poses"):
        mesh_from_rgbd([np.zeros((H, W), np.float32)] * 2, None, K, [np.eye(4)])
    with pytest.raises(InputError, match="depth must have shape"):
        TSDFFusion(K, W, H).integrate(np.zeros((H, W + 1), np.float32), None, np.eye(4))
    with pytest.raises(InputError, match="K must be"):
        TSDFFusion(np.eye(2), W, H)
    with pytest.raises(InputError, match="sdf_trunc"):
        TSDFFusion(K, W, H, voxel=1e-3, sdf_trunc=5e-4)
    with pytest.raises(InputError, match="empty mesh"):
        write_mesh(tmp_path / "m.ply", o3d.geometry.TriangleMesh())


def test_small_components_are_dropped_and_counted():
    """A plane fused from two views plus three small blobs: the blobs go, the bounding box shrinks to the plane."""
    import open3d as o3d

    from t2m.qa.mesh import drop_small_components

    mesh = mesh_from_rgbd([plane_depth(np.eye(4)), plane_depth(se3_exp(np.r_[0.002, 0, 0, 0, 0, 0]))], None, K,
                          [np.eye(4), se3_exp(np.r_[0.002, 0, 0, 0, 0, 0])], voxel=VOXEL)
    n_plane = len(mesh.triangles)
    for c in ([0.0, 0.0, 0.03], [0.01, 0.005, 0.04], [-0.01, 0.0, 0.095]):  # floaters in front of and behind it
        blob = o3d.geometry.TriangleMesh.create_sphere(radius=0.001, resolution=4)
        mesh += blob.translate(c)
    n_blob = len(blob.triangles)
    assert mesh_summary(mesh)["bbox_max_m"][2] > 0.09
    kept, stats = drop_small_components(mesh, 100)
    assert stats == {"components": 4, "components_removed": 3, "triangles_removed": 3 * n_blob}
    assert len(kept.triangles) == n_plane and len(kept.vertices) == len(np.unique(np.asarray(kept.triangles)))
    assert abs(mesh_summary(kept)["bbox_max_m"][2] - 0.06) < 2 * VOXEL
    same, stats0 = drop_small_components(kept, 0)  # 0 keeps everything
    assert stats0["components_removed"] == 0 and len(same.triangles) == n_plane
    _, big = drop_small_components(kept, 10 ** 9)  # the largest component always stays
    assert big["components_removed"] == 0
    with pytest.raises(InputError, match="min_triangles"):
        drop_small_components(kept, -1)


def test_write_mesh_bytes_do_not_depend_on_vertex_and_triangle_order(tmp_path):
    """Open3D's parallel TSDF extraction orders vertices by thread: the file must not."""
    import open3d as o3d

    from t2m.qa.mesh import write_mesh

    rng = np.random.default_rng(0)
    v = rng.random((40, 3))
    tri = np.array([rng.choice(40, 3, replace=False) for _ in range(60)])
    col = rng.random((40, 3))

    def mesh(perm_v, perm_t):
        inv = np.argsort(perm_v)
        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v[perm_v]),
                                      o3d.utility.Vector3iVector(inv[tri[perm_t]].astype(np.int32)))
        m.vertex_colors = o3d.utility.Vector3dVector(col[perm_v])
        return m

    write_mesh(tmp_path / "a.ply", mesh(np.arange(40), np.arange(60)))
    write_mesh(tmp_path / "b.ply", mesh(rng.permutation(40), rng.permutation(60)))
    assert (tmp_path / "a.ply").read_bytes() == (tmp_path / "b.ply").read_bytes()
    back = o3d.io.read_triangle_mesh(str(tmp_path / "a.ply"))
    assert len(back.vertices) == 40 and len(back.triangles) == 60
