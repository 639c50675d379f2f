"""Reading and writing files: everything that touches the disk lives here.

* :mod:`t2m.io.calibration` — StereoMIS ``.ini`` and OpenCV FileStorage YAML/XML
  readers and writers of :class:`~t2m.geometry.rig.StereoCalibration`.
* :mod:`t2m.io.sources` — :class:`FrameSource` and :func:`open_sequence` for
  StereoMIS videos / PNG frames and ``left/`` + ``right/`` folders.
* :mod:`t2m.io.rectification` — ``WS/rectification.json`` and :func:`open_rectified`.
* :mod:`t2m.io.depth` — precomputed depth map files (``.npy`` m, 16-bit ``.png`` mm).
* :mod:`t2m.io.gate` — ``WS/gate.csv``, both ways.
* :mod:`t2m.io.g2o` — ``WS/posegraph.g2o``, both ways.
* :mod:`t2m.io.tracks` — ``WS/tracks.npz``.
* :mod:`t2m.io.trajectory` — TUM and KITTI trajectories (evo-compatible).
* :mod:`t2m.io.metrics` — ``WS/metrics.json``, merged by every stage.
* :mod:`t2m.io.figures` — matplotlib figures saved atomically.
* :mod:`t2m.io.ply`, :mod:`t2m.io.colmap` — 3DGS PLY and COLMAP exports.
* :mod:`t2m.io.workspace` — atomic writes and the run's output folder.

The data types these read and write come from the other packages
(``t2m.geometry.rig``, ``t2m.frontend``); those never import ``t2m.io``.
See ``docs/architecture.md``.
"""
