"""Per-frame exports of a workspace in the field's own formats (``t2m export --endonerf | --nerfstudio |
--depth-png | --pointclouds``; ``docs/exports.md``).

Each exported frame is one pose of ``WS/trajectory.tum`` (up to the checkpoint's last frame when
there is a checkpoint), as the rectified left camera (the camera of the images, depth maps and
map), with:

* the rectified left frame (RGB uint8) and its tool mask (the sequence's masks and the recorded
  image mask);
* a depth map: ``stereo`` (``WS/depth/NNNNNN.npy``, what the front end used: SGBM, a precomputed
  map, or the monocular mode's aligned map) or ``render`` (the map rendered at that frame, deformed
  as then, where its alpha exceeds 0.5; needs the checkpoint and ``mapping.record_deformation``).

The writers of the formats live in :mod:`t2m.io.endonerf`, :mod:`t2m.io.nerfstudio` and
:mod:`t2m.io.ply`; this module reads the workspace and hands them arrays.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from t2m.config import Config
from t2m.errors import InputError

log = logging.getLogger(__name__)

__all__ = ["DEPTH_SOURCES", "export_frames", "parse_frames", "export_gaussian_sequence"]

#: Where the exported depth maps come from.
DEPTH_SOURCES = ("stereo", "render")
#: Rendered pixels with less alpha than this get no depth (as the mesh export).
RENDER_ALPHA_MIN = 0.5
#: Percentiles of the exported depth that give EndoNeRF's near / far bounds.
BOUND_PERCENTILES = (0.1, 99.9)


class _Depths:
    """The depth map of each exported frame, from the workspace or from the map."""

    def __init__(self, ws: Path, source: str, config: Config):
        self.ws, self.source, self.mapper = ws, source, None
        if source == "render":
            from t2m.stages import _check_frame_recorded, restore_mapper

            self.mapper, state = restore_mapper(ws, config)
            self.last_frame = int(state["last_frame"])
            self._check = lambda t: _check_frame_recorded(self.mapper, t, ws)
        else:
            self.last_frame = None

    def __call__(self, t: int, T_w_c_rect: np.ndarray) -> np.ndarray:
        if self.mapper is None:
            from t2m.io.depth import read_workspace_depth

            return np.asarray(read_workspace_depth(self.ws, t, "not found: the stereo depth of this frame "
                                                   "(written by `t2m run`); or pass --depth-source render"),
                              np.float32)
        self._check(t)
        r = self.mapper.render(T_w_c_rect, frame=t)
        return np.where(r["alpha"] > RENDER_ALPHA_MIN, r["depth"], 0.0).astype(np.float32)


def export_frames(ws: str | Path, config: Config, out: str | Path | None = None, endonerf: str | Path | None = None,
                  nerfstudio: str | Path | None = None, depth_png: bool = False, pointclouds: bool = False,
                  depth_source: str = "stereo", data: str | Path | None = None,
                  progress: bool = False) -> dict[str, Any]:
    """Write the per-frame exports asked for; returns what was written.

    Args:
        ws: the workspace of a run.
        out: the folder of ``depth_png/`` and ``pointclouds/`` (default WS).
        endonerf: an EndoNeRF folder to write (:mod:`t2m.io.endonerf`).
        nerfstudio: a nerfstudio data folder to write (:mod:`t2m.io.nerfstudio`).
        depth_png: ``OUT/depth_png/NNNNNN.png``, 16-bit, 1 count = 1 mm, 0 = none.
        pointclouds: ``OUT/pointclouds/NNNNNN.ply``: each frame's depth on tissue back-projected,
            coloured, in the world frame (the raw left camera of the first frame, metres).
        depth_source: ``stereo`` or ``render`` (module docstring).
        data: the sequence's new place when it moved.

    Raises:
        InputError: an unknown depth source, no trajectory, a missing depth map or checkpoint.
    """
    from tqdm import tqdm

    from t2m.imageops import to_uint8
    from t2m.io.rectification import open_rectified
    from t2m.io.trajectory import load_trajectory
    from t2m.io.workspace import deferred_renames

    if depth_source not in DEPTH_SOURCES:
        raise InputError(f"--depth-source {depth_source!r}: expected one of {', '.join(DEPTH_SOURCES)}")
    ws = Path(ws)
    out = ws if out is None else Path(out)
    path = ws / "trajectory.tum"
    if not path.is_file():
        raise InputError(f"{path}: not found (written by `t2m run`)")
    traj = load_trajectory(path)
    depths = _Depths(ws, depth_source, config)
    if depths.last_frame is not None:
        traj = traj.head(int(np.searchsorted(traj.frames, depths.last_frame, side="right")))
    writers = [w for w in (_EndoNeRFWriter(endonerf) if endonerf else None,
                           _NerfstudioWriter(nerfstudio) if nerfstudio else None,
                           _DepthPngWriter(out) if depth_png else None,
                           _PointCloudWriter(out) if pointclouds else None) if w is not None]
    if not writers:
        return {"frames": 0}
    with open_rectified(ws, data) as source, deferred_renames():  # every file of the export, or none
        K, size = np.asarray(source.rectifier.K, np.float64), tuple(source.rectifier.size)
        T_rect = traj.to("rect", source.rectifier.T_rect_raw)
        for w in writers:
            w.start(K, size, len(traj.frames))
        for t, T in tqdm(list(zip(traj.frames.tolist(), T_rect.T_w_c)), desc="t2m export: frames", unit="frame",
                         disable=not progress):
            fr = source.frame(int(t))
            rgb = to_uint8(fr.left, "half_even")
            depth = depths(int(t), T)
            for w in writers:
                w.frame(int(t), rgb, depth, fr.mask, T)
        done = {"frames": int(len(traj.frames)), "depth_source": depth_source}
        for w in writers:
            done.update(w.finish())
    return done


class _EndoNeRFWriter:
    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.poses: list[np.ndarray] = []
        self.samples: list[np.ndarray] = []

    def start(self, K: np.ndarray, size: tuple[int, int], n: int) -> None:
        from t2m.io.endonerf import endonerf_camera, endonerf_names

        ours = {endonerf_names(i)["images"] for i in range(n)}
        images = self.folder / "images"
        other = sorted(p.name for p in images.iterdir() if p.is_file() and p.name not in ours) \
            if images.is_dir() else []
        if other:  # the loaders take every image of the folder: stale frames would join this export's
            raise InputError(f"--endonerf {self.folder}: images/ holds {len(other)} files this export does not "
                             f"write ({other[0]}, ...); use an empty folder")
        self.K, self.size = K, size
        self.K_to = endonerf_camera(size[0], size[1], K[0, 0])
        if not np.isclose(K[0, 0], K[1, 1], rtol=1e-6):
            log.warning("%s: fx %.6g != fy %.6g: the EndoNeRF layout holds one focal length; the frames are "
                        "resampled to fx", self.folder, K[0, 0], K[1, 1])
        shift = np.hypot(*(self.K_to[:2, 2] - K[:2, 2]))
        if shift > 0:
            log.info("%s: principal point moved by %.2f px to (W//2, H//2), where the EndoNeRF loaders put it",
                     self.folder, shift)

    def frame(self, t: int, rgb: np.ndarray, depth: np.ndarray, tissue: Any, T: np.ndarray) -> None:
        from t2m.io.endonerf import write_endonerf_frame

        write_endonerf_frame(self.folder, len(self.poses), rgb, depth, tissue, self.K, self.K_to)
        self.poses.append(T)
        valid = depth[depth > 0]
        if valid.size:
            self.samples.append(valid[:: max(1, valid.size // 2000)])

    def finish(self) -> dict[str, Any]:
        from t2m.io.endonerf import POSES_BOUNDS, write_poses_bounds

        d = np.concatenate(self.samples) if self.samples else np.array([0.001, 1.0])
        near, far = (float(np.percentile(d, q)) for q in BOUND_PERCENTILES)
        far = max(far, near * 1.001 + 1e-6)
        write_poses_bounds(self.folder / POSES_BOUNDS, np.stack(self.poses), self.K_to, self.size, (near, far))
        return {"endonerf": str(self.folder)}


class _NerfstudioWriter:
    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.frames: list[int] = []
        self.poses: list[np.ndarray] = []

    def start(self, K: np.ndarray, size: tuple[int, int], n: int) -> None:
        self.K, self.size = K, size

    def frame(self, t: int, rgb: np.ndarray, depth: np.ndarray, tissue: Any, T: np.ndarray) -> None:
        from t2m.io.depth import depth_to_png
        from t2m.io.nerfstudio import nerfstudio_names
        from t2m.io.workspace import atomic_write_image

        names = nerfstudio_names(t)
        atomic_write_image(self.folder / names["images"], rgb)
        atomic_write_image(self.folder / names["depth"], depth_to_png(depth))
        m = np.ones(rgb.shape[:2], bool) if tissue is None else np.asarray(tissue, bool)
        atomic_write_image(self.folder / names["masks"], np.where(m, 255, 0).astype(np.uint8))
        self.frames.append(t)
        self.poses.append(T)

    def finish(self) -> dict[str, Any]:
        from t2m.io.nerfstudio import TRANSFORMS, write_transforms

        write_transforms(self.folder / TRANSFORMS, self.K, self.size, self.frames, np.stack(self.poses))
        return {"nerfstudio": str(self.folder / TRANSFORMS)}


class _DepthPngWriter:
    def __init__(self, out: Path):
        self.out, self.n = Path(out), 0

    def start(self, K: np.ndarray, size: tuple[int, int], n: int) -> None:
        pass

    def frame(self, t: int, rgb: np.ndarray, depth: np.ndarray, tissue: Any, T: np.ndarray) -> None:
        from t2m.io.depth import depth_to_png
        from t2m.io.workspace import atomic_write_image

        atomic_write_image(self.out / "depth_png" / f"{t:06d}.png", depth_to_png(depth))
        self.n += 1

    def finish(self) -> dict[str, Any]:
        return {"depth_png": str(self.out / "depth_png")}


class _PointCloudWriter:
    def __init__(self, out: Path):
        self.out, self.points = Path(out), 0

    def start(self, K: np.ndarray, size: tuple[int, int], n: int) -> None:
        self.K = K

    def frame(self, t: int, rgb: np.ndarray, depth: np.ndarray, tissue: Any, T: np.ndarray) -> None:
        from t2m.geometry.camera import backproject_depth, transform_points
        from t2m.io.ply import write_points_ply

        P_c = backproject_depth(depth, self.K)
        keep = depth > 0
        if tissue is not None:
            keep &= np.asarray(tissue, bool)
        P_w = transform_points(T, P_c[keep])
        self.points += write_points_ply(self.out / "pointclouds" / f"{t:06d}.ply", P_w,
                                        rgb[keep].astype(np.float64) / 255.0)

    def finish(self) -> dict[str, Any]:
        return {"pointclouds": str(self.out / "pointclouds"), "points": int(self.points)}


def parse_frames(text: str) -> range:
    """``A:B[:step]`` -> ``range(A, B, step)`` (B exclusive, as a Python slice; both bounds required).

    Raises:
        InputError: not two or three whole numbers, A >= B or a step < 1.
    """
    parts = str(text).split(":")
    try:
        nums = [int(p) for p in parts]
    except ValueError:
        nums = []
    if len(nums) not in (2, 3) or nums[0] < 0 or nums[1] <= nums[0] or (len(nums) == 3 and nums[2] < 1):
        raise InputError(f"--frames {text!r}: expected A:B or A:B:STEP with 0 <= A < B and STEP >= 1 "
                         "(frames A, A+STEP, ... below B)")
    return range(nums[0], nums[1], nums[2] if len(nums) == 3 else 1)


def export_gaussian_sequence(ws: str | Path, config: Config, out: str | Path, frames: list[int] | range,
                             progress: bool = False) -> dict[str, Any]:
    """``OUT/gaussians_NNNNNN.ply`` for each of ``frames``: the map as at that mapped frame (a 4D sequence).

    Frames of the list that the run did not map are an InputError when given one by one; a
    range (``--frames``) keeps the mapped ones among them (an error when it holds none).
    Every PLY is written, or none.
    """
    from tqdm import tqdm

    from t2m.io.workspace import Workspace, deferred_renames
    from t2m.pipeline import export_gaussians
    from t2m.stages import _check_frame_recorded, restore_mapper

    ws = Path(ws)
    dest = Workspace(out)
    mapper, state = restore_mapper(ws, config)
    if isinstance(frames, range):
        if mapper.history is None:
            _check_frame_recorded(mapper, frames.start, ws)  # raises: nothing recorded
        have = set(int(f) for f in mapper.history.frames)
        wanted, frames = frames, [t for t in frames if t in have]
        if not frames:
            raise InputError(f"--frames {wanted.start}:{wanted.stop}:{wanted.step}: none of these is a mapped "
                             f"frame of {ws} ({len(have)} mapped, {min(have) if have else '-'}.."
                             f"{max(have) if have else '-'})")
    for t in frames:
        _check_frame_recorded(mapper, int(t), ws)
    paths, counts = [], []
    with deferred_renames():
        for t in tqdm(frames, desc="t2m export: gaussians", unit="frame", disable=not progress):
            p = dest.path(f"gaussians_{int(t):06d}.ply")
            counts.append(export_gaussians(mapper.gaussian_arrays(int(t)), p, config.run.sh_degree))
            paths.append(str(p))
    return {"frames": [int(t) for t in frames], "paths": paths, "gaussians": counts,
            "last_frame": int(state["last_frame"])}
