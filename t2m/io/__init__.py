"""Reading and writing files: everything that touches the disk lives here.

* :mod:`t2m.io.calibration` — :class:`StereoCalibration`; StereoMIS ``.ini`` and
  OpenCV FileStorage YAML/XML readers and writers.
* :mod:`t2m.io.sources` — :class:`FrameSource` and :func:`open_sequence` for
  StereoMIS videos / PNG frames and ``left/`` + ``right/`` folders.
* :mod:`t2m.io.trajectory` — TUM and KITTI trajectories (evo-compatible).
* :mod:`t2m.io.workspace` — atomic writes and the run's output folder.
"""
