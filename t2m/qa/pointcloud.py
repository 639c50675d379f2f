"""Point-cloud QA: Open3D statistical outlier removal and the figures of ``qa.json``.

:func:`pointcloud_qa` cleans a fused cloud (e.g. the Gaussian centres, or the
lifted depth of the processed frames) and measures it:

- **outliers**: Open3D ``remove_statistical_outlier(nb_neighbors, std_ratio)``:
  a point goes when its mean distance to its ``nb_neighbors`` nearest
  neighbours exceeds the cloud's mean of that distance by ``std_ratio``
  standard deviations. ``points_in``, ``points_out``, ``removed_fraction``.
- **spacing**: the median nearest-neighbour distance ``s`` (``spacing_mm``).
- **density** (points per cm² of surface): for every point, the number of
  other points within ``r = 4.5 s`` divided by the disk area ``π r²``; the
  median over points (``density_per_cm2``). A disk of a few spacings is flat
  enough on tissue (curvature radii of centimetres at ``s`` ≈ 0.1–0.5 mm); the
  median ignores the half-disks of border points. Measured: within ~2 % for
  uniform random samples of a plane or a sphere, within ~7 % for regular or
  jittered grids (the lattice makes the count jump with ``r``).
- **bounding box**: axis-aligned, of the cleaned cloud, metres
  (``bbox_min_m``, ``bbox_max_m``, ``bbox_extent_m``).
- **normals**: the given ones, or estimated by Open3D (PCA of the
  ``normal_neighbors`` nearest neighbours) and oriented towards
  ``camera_location`` (a point the surface was seen from, e.g. the mean camera
  centre; the fast and reliable choice) or, without one, by Open3D's
  consistent tangent-plane propagation (:func:`orient_without_camera`).
  Two figures over all (point, k-nearest-neighbour) pairs:
  ``normal_consistency`` = mean ``|n_i · n_j|`` (sign-free smoothness of the
  surface at the neighbour scale; 1 for a plane) and ``normal_agreement`` = the
  fraction of pairs with ``n_i · n_j > cos 30°`` (also checks the orientation).

Units: metres in, metres out, except the names ending ``_mm`` / ``_per_cm2``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from t2m.errors import InputError
from t2m.io.workspace import atomic_write_text

#: Density disk radius, in median nearest-neighbour spacings.
DENSITY_RADIUS_SPACINGS = 4.5
#: Neighbour pairs whose normals are within this angle count as agreeing, degrees.
NORMAL_AGREEMENT_DEG = 30.0
#: Smallest cloud the QA measures (the kNN statistics need neighbours).
MIN_POINTS = 4


def _points(points: Any, name: str, n: int | None = None) -> np.ndarray:
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or (n is not None and len(P) != n):
        want = "(N, 3)" if n is None else f"({n}, 3)"
        raise InputError(f"pointcloud_qa: {name} must have shape {want}, got {np.shape(points)}")
    if not np.all(np.isfinite(P)):
        raise InputError(f"pointcloud_qa: {name} has non-finite values")
    return P


def make_point_cloud(points: Any, colors: Any = None, normals: Any = None):
    """An ``open3d.geometry.PointCloud`` of (N, 3) points (m), optional (N, 3) colours in [0, 1] and normals."""
    import open3d as o3d

    P = _points(points, "points")
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    if colors is not None:
        C = _points(colors, "colors", len(P))
        if C.size and (C.min() < 0 or C.max() > 1):
            raise InputError("pointcloud_qa: colors must be in [0, 1] (float RGB)")
        pc.colors = o3d.utility.Vector3dVector(C)
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(_points(normals, "normals", len(P)))
    return pc


def density_per_cm2(P: np.ndarray, spacing: float | None = None) -> tuple[float, float]:
    """(median density in points / cm², median nearest-neighbour spacing in m) of (N, 3) points on a surface."""
    from scipy.spatial import cKDTree

    tree = cKDTree(P)
    if spacing is None:
        d, _ = tree.query(P, k=2)
        spacing = float(np.median(d[:, 1]))
    if spacing <= 0:
        return float("inf"), 0.0
    r = DENSITY_RADIUS_SPACINGS * spacing
    counts = tree.query_ball_point(P, r, return_length=True) - 1  # others within r
    rho_m2 = np.median(counts) / (np.pi * r * r)
    return float(rho_m2 * 1e-4), spacing


def normal_figures(P: np.ndarray, N: np.ndarray, k: int) -> tuple[float, float]:
    """(mean |n_i·n_j|, fraction of n_i·n_j > cos 30°) over each point's ``k`` nearest neighbours."""
    from scipy.spatial import cKDTree

    k = min(k, len(P) - 1)
    _, idx = cKDTree(P).query(P, k=k + 1)
    Nn = N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)
    dots = np.einsum("nd,nkd->nk", Nn, Nn[idx[:, 1:]])
    return float(np.mean(np.abs(dots))), float(np.mean(dots > np.cos(np.radians(NORMAL_AGREEMENT_DEG))))


def orient_without_camera(cloud: Any, k: int) -> str:
    """Orient estimated normals without a viewpoint; returns the method used.

    Open3D's consistent tangent-plane propagation (MST over the kNN graph);
    its Qhull step fails on exactly co-spherical input, and then the normals
    are turned away from the centroid (right for closed, roughly convex shapes).
    """
    try:
        cloud.orient_normals_consistent_tangent_plane(k)
        return "tangent_plane"
    except RuntimeError:
        P, N = np.asarray(cloud.points), np.asarray(cloud.normals)
        flip = np.sum(N * (P - P.mean(axis=0)), axis=1) < 0
        N[flip] *= -1.0
        import open3d as o3d

        cloud.normals = o3d.utility.Vector3dVector(N)
        return "away_from_centroid"


def pointcloud_qa(points: Any, colors: Any = None, normals: Any = None, nb_neighbors: int = 20,
                  std_ratio: float = 2.0, normal_neighbors: int = 20,
                  camera_location: Any = None) -> tuple[Any, dict[str, Any]]:
    """Remove statistical outliers and measure the cloud (see the module docstring).

    Args:
        points: (N, 3) float64 points, metres (world frame).
        colors: optional (N, 3) RGB in [0, 1].
        normals: optional (N, 3) normals (estimated when None).
        nb_neighbors: neighbours of the statistical outlier removal.
        std_ratio: standard deviations above the mean neighbour distance that make an outlier.
        normal_neighbors: k of the normal estimation and of the normal figures.
        camera_location: optional (3,) point to orient estimated normals towards, m.

    Returns:
        cloud: the cleaned ``open3d.geometry.PointCloud`` (with normals, and colours when given).
        qa: JSON-ready dict: ``points_in``, ``points_out``, ``removed_fraction``,
        ``spacing_mm``, ``density_per_cm2``, ``bbox_min_m``, ``bbox_max_m``,
        ``bbox_extent_m``, ``normal_consistency``, ``normal_agreement``,
        ``normals`` (``given`` | ``towards_camera`` | ``tangent_plane`` |
        ``away_from_centroid``),
        ``params``.

    Raises:
        InputError: bad shapes or values, fewer than :data:`MIN_POINTS` points
            (before or after the outlier removal), bad parameters.
    """
    import open3d as o3d

    if int(nb_neighbors) < 1 or int(normal_neighbors) < 3 or not (np.isfinite(std_ratio) and std_ratio > 0):
        raise InputError(f"pointcloud_qa: need nb_neighbors >= 1, normal_neighbors >= 3, std_ratio > 0; got "
                         f"{nb_neighbors}, {normal_neighbors}, {std_ratio}")
    pc = make_point_cloud(points, colors, normals)
    n_in = len(pc.points)
    if n_in < MIN_POINTS:
        raise InputError(f"pointcloud_qa: points has {n_in} points, need at least {MIN_POINTS}")
    cleaned, _ = pc.remove_statistical_outlier(nb_neighbors=int(nb_neighbors), std_ratio=float(std_ratio))
    P = np.asarray(cleaned.points)
    if len(P) < MIN_POINTS:
        raise InputError(f"pointcloud_qa: only {len(P)} points survive the outlier removal (std_ratio {std_ratio})")
    if normals is not None:
        how = "given"
    else:
        cleaned.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=int(normal_neighbors)))
        if camera_location is not None:
            cam = np.asarray(camera_location, np.float64).reshape(-1)
            if cam.shape != (3,) or not np.all(np.isfinite(cam)):
                raise InputError(f"pointcloud_qa: camera_location must be a finite (3,) point, "
                                 f"got {np.shape(camera_location)}")
            cleaned.orient_normals_towards_camera_location(cam)
            how = "towards_camera"
        else:
            how = orient_without_camera(cleaned, int(normal_neighbors))
    rho, spacing = density_per_cm2(P)
    consistency, agreement = normal_figures(P, np.asarray(cleaned.normals), int(normal_neighbors))
    lo, hi = P.min(axis=0), P.max(axis=0)
    qa = {
        "points_in": int(n_in), "points_out": int(len(P)), "removed_fraction": float(1.0 - len(P) / n_in),
        "spacing_mm": 1e3 * spacing, "density_per_cm2": rho,
        "bbox_min_m": lo.tolist(), "bbox_max_m": hi.tolist(), "bbox_extent_m": (hi - lo).tolist(),
        "normal_consistency": consistency, "normal_agreement": agreement, "normals": how,
        "params": {"nb_neighbors": int(nb_neighbors), "std_ratio": float(std_ratio),
                   "normal_neighbors": int(normal_neighbors),
                   "density_radius_spacings": DENSITY_RADIUS_SPACINGS,
                   "normal_agreement_deg": NORMAL_AGREEMENT_DEG},
    }
    return cleaned, qa


def write_point_cloud(path: str | Path, cloud: Any) -> Path:
    """Write an Open3D point cloud (binary PLY by the extension) atomically."""
    import open3d as o3d

    from t2m.qa import atomic_o3d_write

    return atomic_o3d_write(path, lambda p: o3d.io.write_point_cloud(p, cloud, write_ascii=False))


def write_pointcloud_qa(out_dir: str | Path, cloud: Any, qa: dict[str, Any], ply_name: str = "pointcloud.ply",
                        json_name: str = "qa.json") -> tuple[Path, Path]:
    """Write ``out_dir/pointcloud.ply`` and ``out_dir/qa.json`` (each atomically).

    Args:
        out_dir: the folder (a workspace), created when missing.
        cloud: the cleaned cloud of :func:`pointcloud_qa`.
        qa: its QA dict.

    Returns:
        (ply path, json path).
    """
    out = Path(out_dir)
    ply = write_point_cloud(out / ply_name, cloud)
    js = out / json_name
    atomic_write_text(js, json.dumps(qa, indent=2, allow_nan=False) + "\n")
    return ply, js
