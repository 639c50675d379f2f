"""Open3D exports and their quality checks.

* :mod:`t2m.qa.pointcloud` — statistical outlier removal and the QA figures of
  a fused point cloud (``pointcloud.ply`` + ``qa.json``).
* :mod:`t2m.qa.mesh` — surface meshes: TSDF fusion of RGB-D frames (the
  pipeline's default) or screened Poisson on oriented points (``mesh.ply``).

See ``docs/exports.md``.
"""

from __future__ import annotations

from t2m.io.workspace import atomic_write_by_name as atomic_o3d_write  # noqa: F401  (Open3D writers take names)
