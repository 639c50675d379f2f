"""``WS/tracks.npz``: every tracked observation of a run, 2D and lifted 3D.

Layout (numpy ``.npz``, written atomically), the arrays of
:meth:`t2m.frontend.tracking.TrackLog.arrays` plus K:

- ``obs_frame`` (M,) int64, ``obs_track`` (M,) int64: which frame and which
  track each observation belongs to (long format: one row per tracked point per
  frame, so the file grows with observations, not frames × tracks);
- ``obs_points`` (M, 2) float32: pixel (x, y) in the rectified left image;
- ``obs_confidence`` (M,) float32 in [0, 1];
- ``obs_P_c`` (M, 3) float32: the point lifted with that frame's depth, metres,
  in the rectified left camera of that frame (NaN where depth was invalid or
  not available);
- ``frames`` (T,) int64: the processed frames; ``K`` (3, 3) float64: the
  rectified intrinsics.

:func:`t2m.frontend.tracking.densify` gives the dense ``Tracks`` of DESIGN.md
(``points`` (T, N, 2), ``visible``, ``confidence``, ``frames``) over any frame
range, and :func:`consecutive_pairs` the (q^{t−1}, q^t, ω) correspondences of
each frame.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from t2m.errors import InputError
from t2m.io.workspace import atomic_save_npz

REQUIRED = ("obs_frame", "obs_track", "obs_points", "obs_confidence", "obs_P_c", "frames")


def write_tracks(path: str | Path, arrays: dict[str, np.ndarray], K: Any) -> None:
    """Write the sparse observation arrays (``TrackLog.arrays()``) and K atomically."""
    missing = [k for k in REQUIRED if k not in arrays]
    if missing:
        raise InputError(f"write_tracks: missing arrays {missing}")
    atomic_save_npz(path, K=np.asarray(K, np.float64), **arrays)


def read_tracks(path: str | Path) -> dict[str, np.ndarray]:
    """Read ``tracks.npz``; an InputError names the file when it is missing or malformed."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: tracks not found: run `t2m track WS` or `t2m odometry DATA --out WS` first")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise InputError(f"{path}: not a readable tracks file ({exc.__class__.__name__})") from None
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise InputError(f"{path}: missing arrays {', '.join(missing)}")
    m = len(data["obs_frame"])
    if any(len(data[k]) != m for k in REQUIRED[:5]):
        raise InputError(f"{path}: observation arrays have different lengths")
    return data


def consecutive_pairs(data: dict[str, np.ndarray]) -> list[tuple[int, int, np.ndarray, np.ndarray, np.ndarray]]:
    """Per processed frame after the first: ``(prev_frame, frame, q_prev (M,2), q (M,2), ω (M,))``.

    A pair is a track observed in both consecutive processed frames; ω is the
    confidence at the later frame.
    """
    return [p[:5] for p in consecutive_lifted_pairs(data)]


def consecutive_lifted_pairs(data: dict[str, np.ndarray]) -> list[tuple]:
    """:func:`consecutive_pairs` plus the lifted points: ``(..., ω, P_prev (M,3), P (M,3))``.

    ``P_prev`` / ``P``: ``obs_P_c`` of each pair in the earlier / later frame (float64,
    metres, NaN where that frame had no valid depth).
    """
    frames = np.asarray(data["frames"], np.int64)
    order = np.lexsort((data["obs_track"], data["obs_frame"]))
    f, tid = data["obs_frame"][order], data["obs_track"][order]
    uv, conf = data["obs_points"][order], data["obs_confidence"][order]
    P = np.asarray(data["obs_P_c"], np.float64)[order]
    starts = np.searchsorted(f, frames, side="left")
    ends = np.searchsorted(f, frames, side="right")
    out = []
    for k in range(1, len(frames)):
        a = slice(starts[k - 1], ends[k - 1])
        b = slice(starts[k], ends[k])
        _, ia, ib = np.intersect1d(tid[a], tid[b], assume_unique=True, return_indices=True)
        out.append((int(frames[k - 1]), int(frames[k]), uv[a][ia], uv[b][ib], conf[b][ib], P[a][ia], P[b][ib]))
    return out
