"""Surface meshes with Open3D: TSDF fusion of RGB-D frames (default) or screened Poisson on points.

- :class:`TSDFFusion` / :func:`mesh_from_rgbd`: Open3D's voxel-hashing TSDF
  (``o3d.t.geometry.VoxelBlockGrid``, the tensor form of
  ``ScalableTSDFVolume``), fed per frame with depth (float32 m, 0 = invalid),
  colour, the intrinsics and the pose; marching cubes gives the mesh.
  Voxel 1 mm (endoscopic scenes are a few cm across, seen from 3–20 cm),
  truncation 4 voxels.
- :func:`mesh_from_points`: screened Poisson (Kazhdan & Hoppe 2013) on
  oriented points, then the vertices of the lowest Poisson densities (least
  supported by samples: the extrapolated "balloon") are trimmed, and the mesh
  is cropped to the points' bounding box.

The pipeline's default is TSDF fusion of the **rendered** depth of the final
map at the processed poses: see ``docs/exports.md`` for why.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable

import numpy as np

from t2m.checks import as_intrinsics, as_mask
from t2m.errors import InputError

#: TSDF voxel size for endoscopy, m.
DEFAULT_VOXEL = 1e-3
#: TSDF truncation distance, in voxels.
DEFAULT_TRUNC_VOXELS = 4.0
#: Poisson: fraction of the lowest-density vertices removed.
DEFAULT_DENSITY_QUANTILE = 0.02


class TSDFFusion:
    """Incremental TSDF fusion of RGB-D frames (Open3D voxel hashing, ``o3d.t.geometry.VoxelBlockGrid``).

    The tensor ``VoxelBlockGrid`` is the same voxel-hashing TSDF as the legacy
    ``ScalableTSDFVolume``; it is used because the legacy class of the Open3D
    0.20 wheel integrates nothing beyond its first volume units here (a plane
    at 0.5 m with 2 cm voxels gives an empty volume, at 0.3 m a surface), and
    because it runs on a CUDA device unchanged.

    Args:
        K: (3, 3) intrinsics of the (rectified left) camera, px.
        width, height: image size, px.
        voxel: voxel edge, m (default 1 mm).
        sdf_trunc: truncation distance, m (default 4 voxels).
        depth_max: depths beyond this are ignored, m.
        min_views: marching cubes uses voxels fused from at least this many frames.
        device: Open3D device string (``"CPU:0"``, ``"CUDA:0"``).

    Example:
        >>> fusion = TSDFFusion(np.array([[100., 0, 32], [0, 100., 24], [0, 0, 1]]), 64, 48)
        >>> fusion.integrate(np.full((48, 64), 0.05, np.float32), None, np.eye(4))
        >>> len(fusion.extract_mesh().vertices) > 0
        True
    """

    def __init__(self, K: Any, width: int, height: int, voxel: float = DEFAULT_VOXEL, sdf_trunc: float | None = None,
                 depth_max: float = 0.5, min_views: int = 1, device: str = "CPU:0"):
        import open3d as o3d
        import open3d.core as o3c

        self.K = as_intrinsics(K, "K", "TSDFFusion", upper_triangular=False)
        self.width, self.height = int(width), int(height)
        if self.width <= 0 or self.height <= 0:
            raise InputError(f"TSDFFusion: image size must be positive, got {width}x{height}")
        if not (np.isfinite(voxel) and voxel > 0):
            raise InputError(f"TSDFFusion: voxel must be > 0 m, got {voxel}")
        self.voxel = float(voxel)
        self.sdf_trunc = float(sdf_trunc) if sdf_trunc is not None else DEFAULT_TRUNC_VOXELS * self.voxel
        if not self.sdf_trunc > self.voxel:
            raise InputError(f"TSDFFusion: sdf_trunc ({self.sdf_trunc} m) must exceed the voxel ({self.voxel} m)")
        if not (np.isfinite(depth_max) and depth_max > 0):
            raise InputError(f"TSDFFusion: depth_max must be > 0 m, got {depth_max}")
        self.depth_max = float(depth_max)
        if int(min_views) < 1:
            raise InputError(f"TSDFFusion: min_views must be >= 1, got {min_views}")
        self.min_views = int(min_views)
        self.frames = 0
        self._device = o3c.Device(device)
        self._K = o3c.Tensor(self.K, o3c.float64)
        self._grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"), attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
            attr_channels=((1), (1), (3)), voxel_size=self.voxel, block_resolution=16, block_count=4000,
            device=self._device)

    def integrate(self, depth: Any, rgb: Any, T_w_c: Any, mask: Any = None) -> None:
        """Fuse one frame.

        Args:
            depth: (H, W) float32 depth, m, 0 = invalid.
            rgb: (H, W, 3) float RGB in [0, 1] (or uint8), or None (grey).
            T_w_c: (4, 4) camera-to-world pose of this frame.
            mask: optional (H, W) bool, True = tissue; other pixels are not fused.
        """
        import open3d as o3d
        import open3d.core as o3c

        D = np.asarray(depth, np.float32)
        if D.shape != (self.height, self.width):
            raise InputError(
                f"TSDFFusion.integrate: depth must have shape ({self.height}, {self.width}), got {D.shape}"
            )
        D = np.where(np.isfinite(D) & (D > 0), D, 0.0).astype(np.float32)
        if mask is not None:
            m = as_mask(mask, "mask", "TSDFFusion.integrate", D.shape, cast=True)
            D = np.where(m, D, 0.0).astype(np.float32)
        if rgb is None:
            C = np.full((self.height, self.width, 3), 0.5, np.float32)
        else:
            C = np.asarray(rgb)
            if C.shape != (self.height, self.width, 3):
                raise InputError(
                    f"TSDFFusion.integrate: rgb must have shape ({self.height}, {self.width}, 3), got {C.shape}"
                )
            C = (C.astype(np.float32) / 255.0) if C.dtype == np.uint8 else np.clip(C, 0.0, 1.0).astype(np.float32)
        T = np.asarray(T_w_c, np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError(f"TSDFFusion.integrate: T_w_c must be a finite (4, 4) pose, got {T.shape}")
        D = np.where(D <= self.depth_max, D, 0.0).astype(np.float32)  # Open3D ignores them anyway
        if not np.any(D > 0):
            return  # nothing to fuse (Open3D would abort: "No block is touched in TSDF volume")
        d = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(D))).to(self._device)
        c = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(C))).to(self._device)
        T_c_w = o3c.Tensor(np.linalg.inv(T), o3c.float64)  # Open3D's extrinsic is world-to-camera
        trunc_mult = self.sdf_trunc / self.voxel
        try:
            blocks = self._grid.compute_unique_block_coordinates(d, self._K, T_c_w, 1.0, self.depth_max,
                                                                 trunc_voxel_multiplier=trunc_mult)
        except RuntimeError as exc:  # every valid pixel outside the volume Open3D can hash
            if "No block is touched" not in str(exc):
                raise
            return
        self._grid.integrate(blocks, d, c, self._K, T_c_w, 1.0, self.depth_max, trunc_voxel_multiplier=trunc_mult)
        self.frames += 1

    def extract_mesh(self):
        """Marching cubes of the fused volume: a legacy ``open3d.geometry.TriangleMesh`` with colours and normals."""
        import open3d as o3d

        if self.frames == 0:
            return o3d.geometry.TriangleMesh()
        # Open3D keeps voxels with weight > threshold; each frame adds weight 1
        mesh = self._grid.extract_triangle_mesh(weight_threshold=self.min_views - 0.5).to_legacy()
        mesh.compute_vertex_normals()
        return mesh


def mesh_from_rgbd(depths: Iterable[Any], colors: Iterable[Any] | None, K: Any, T_w_c: Iterable[Any],
                   masks: Iterable[Any] | None = None, voxel: float = DEFAULT_VOXEL,
                   sdf_trunc: float | None = None, depth_max: float = 0.5, min_views: int = 1):
    """TSDF fusion of a sequence of RGB-D frames (see :class:`TSDFFusion`).

    Args:
        depths: (H, W) float32 depth maps, m, 0 = invalid (rendered depth of the final map, in the pipeline).
        colors: matching (H, W, 3) RGB in [0, 1], or None.
        K: (3, 3) intrinsics, px.
        T_w_c: matching (4, 4) camera-to-world poses.
        masks: optional matching (H, W) bool tissue masks.
        voxel, sdf_trunc, depth_max, min_views: see :class:`TSDFFusion`.

    Returns:
        ``open3d.geometry.TriangleMesh``.

    Raises:
        InputError: no frames, mismatched lengths or shapes.
    """
    depths = list(depths)
    poses = list(T_w_c)
    cols = list(colors) if colors is not None else [None] * len(depths)
    ms = list(masks) if masks is not None else [None] * len(depths)
    if not depths:
        raise InputError("mesh_from_rgbd: no frames")
    if not (len(poses) == len(cols) == len(ms) == len(depths)):
        raise InputError(f"mesh_from_rgbd: {len(depths)} depth maps but {len(poses)} poses, {len(cols)} colour "
                         f"images, {len(ms)} masks")
    h, w = np.shape(depths[0])[:2]
    fusion = TSDFFusion(K, w, h, voxel=voxel, sdf_trunc=sdf_trunc, depth_max=depth_max, min_views=min_views)
    for d, c, T, m in zip(depths, cols, poses, ms):
        fusion.integrate(d, c, T, m)
    return fusion.extract_mesh()


def mesh_from_points(points: Any, normals: Any = None, colors: Any = None, depth: int = 8,
                     density_quantile: float = DEFAULT_DENSITY_QUANTILE, camera_location: Any = None,
                     normal_neighbors: int = 20):
    """Screened Poisson surface of oriented points, trimmed where the samples do not support it.

    Args:
        points: (N, 3) points, m (e.g. the Gaussian centres).
        normals: optional (N, 3) normals; estimated (PCA of ``normal_neighbors``
            neighbours) and oriented towards ``camera_location`` (or by
            tangent-plane propagation) when None.
        colors: optional (N, 3) RGB in [0, 1] (Poisson interpolates them).
        depth: octree depth (grid ≤ 2^depth per side).
        density_quantile: remove vertices whose Poisson density is below this quantile.
        camera_location: optional (3,) point the surface was seen from, m.
        normal_neighbors: k of the normal estimation.

    Returns:
        ``open3d.geometry.TriangleMesh`` cropped to the points' bounding box.
    """
    import open3d as o3d

    from t2m.qa.pointcloud import make_point_cloud, orient_without_camera

    pc = make_point_cloud(points, colors, normals)
    if len(pc.points) < 10:
        raise InputError(f"mesh_from_points: {len(pc.points)} points, need at least 10")
    if not 0.0 <= density_quantile < 1.0:
        raise InputError(f"mesh_from_points: density_quantile must be in [0, 1), got {density_quantile}")
    if normals is None:
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=int(normal_neighbors)))
        if camera_location is not None:
            pc.orient_normals_towards_camera_location(np.asarray(camera_location, np.float64).reshape(3))
        else:
            orient_without_camera(pc, int(normal_neighbors))
    mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pc, depth=int(depth), n_threads=1)
    dens = np.asarray(dens)
    if density_quantile > 0 and len(dens):
        mesh.remove_vertices_by_mask(dens < np.quantile(dens, density_quantile))
    mesh = mesh.crop(pc.get_axis_aligned_bounding_box())
    mesh.remove_unreferenced_vertices()
    mesh.compute_vertex_normals()
    return mesh


def drop_small_components(mesh: Any, min_triangles: int) -> tuple[Any, dict[str, int]]:
    """Remove the connected components of a mesh with fewer than ``min_triangles`` triangles (floaters).

    TSDF fusion of a rendered map leaves small closed blobs where a few stray
    Gaussians were seen from several views; they carry no tissue surface but
    stretch the bounding box. Components are edge-connected sets of triangles
    (Open3D ``cluster_connected_triangles``); the largest one is always kept.

    Args:
        mesh: ``open3d.geometry.TriangleMesh`` (modified in place and returned).
        min_triangles: components with fewer triangles go; 0 keeps everything.

    Returns:
        ``(mesh, stats)`` with stats ``components`` (before), ``components_removed``,
        ``triangles_removed``.

    Raises:
        InputError: a negative ``min_triangles``.
    """
    if int(min_triangles) < 0:
        raise InputError(f"drop_small_components: min_triangles must be >= 0, got {min_triangles}")
    if len(mesh.triangles) == 0:
        return mesh, {"components": 0, "components_removed": 0, "triangles_removed": 0}
    labels, sizes, _ = mesh.cluster_connected_triangles()
    labels, sizes = np.asarray(labels), np.asarray(sizes)
    small = sizes < int(min_triangles)
    small[int(np.argmax(sizes))] = False  # never drop the whole surface
    drop = small[labels]
    if drop.any():
        mesh.remove_triangles_by_mask(drop)
        mesh.remove_unreferenced_vertices()
    return mesh, {"components": int(len(sizes)), "components_removed": int(small.sum()),
                  "triangles_removed": int(drop.sum())}


def mesh_summary(mesh: Any) -> dict[str, Any]:
    """Vertex and triangle counts, bounding box (m) and surface area (cm²) of a mesh."""
    V = np.asarray(mesh.vertices)
    lo, hi = (V.min(axis=0), V.max(axis=0)) if len(V) else (np.zeros(3), np.zeros(3))
    return {"vertices": int(len(V)), "triangles": int(len(mesh.triangles)),
            "bbox_min_m": lo.tolist(), "bbox_max_m": hi.tolist(),
            "area_cm2": float(mesh.get_surface_area() * 1e4) if len(mesh.triangles) else 0.0}


def canonical_mesh(mesh: Any) -> Any:
    """A copy of an Open3D triangle mesh in a canonical order, so equal meshes give equal files.

    Open3D's parallel TSDF extraction emits the same vertices and triangles in a
    thread-dependent order (each triangle's own vertex order, its orientation, is
    fixed). Vertices are sorted by (x, y, z, colour), the triangles renumbered
    and sorted; colours follow their vertex (the order ``tools/demo_digest.py``
    hashes in). Vertex normals, when the mesh has them, are recomputed from the
    sorted triangles (area-weighted face normals summed in that order):
    Open3D's ``compute_vertex_normals`` sums in the extraction's thread order,
    so its normals differ in the last bit from run to run.
    """
    import open3d as o3d

    v = np.asarray(mesh.vertices)
    colours = np.asarray(mesh.vertex_colors) if mesh.has_vertex_colors() else np.zeros((len(v), 0))
    order = np.lexsort(np.hstack([v, colours]).T[::-1])
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    tri = rank[np.asarray(mesh.triangles, dtype=np.int64)].reshape(-1, 3)
    tri = tri[np.lexsort(tri.T[::-1])]
    out = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v[order]),
                                    o3d.utility.Vector3iVector(tri.astype(np.int32)))
    if colours.shape[1]:
        out.vertex_colors = o3d.utility.Vector3dVector(colours[order])
    if mesh.has_vertex_normals():
        out.vertex_normals = o3d.utility.Vector3dVector(_vertex_normals(v[order], tri))
    return out


def _vertex_normals(v: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(V, 3) unit vertex normals: the sum of the adjacent triangles' cross products, in ``tri``'s order."""
    face = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, tri[:, k], face)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(length > 0, length, 1.0)  # a vertex of no (or only degenerate) triangles keeps 0


def write_mesh(path: str | Path, mesh: Any) -> Path:
    """Write an Open3D triangle mesh (binary PLY, or another format by the extension) atomically.

    The mesh is written in :func:`canonical_mesh` order: two exports of one map give the same bytes.

    Raises:
        InputError: an empty mesh, or Open3D / the folder cannot write it.
    """
    import open3d as o3d

    from t2m.qa import atomic_o3d_write

    if len(mesh.vertices) == 0:
        raise InputError(f"{path}: refusing to write an empty mesh (no vertices)")
    canonical = canonical_mesh(mesh)
    return atomic_o3d_write(path, lambda p: o3d.io.write_triangle_mesh(p, canonical, write_ascii=False))
