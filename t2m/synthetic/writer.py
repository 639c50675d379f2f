"""Write a synthetic sequence in the StereoMIS layout, with its ground truth under ``gt/``.

Layout of ``OUT`` (see ``docs/synthetic.md``)::

    OUT/<OUT name>.mp4             left on top, right below, uint8, with noise_sigma noise ('mp4v')
      or OUT/video_frames/NNNNNNl.png + NNNNNNr.png   (--pngs; lossless, same noise)
    OUT/StereoCalibration.ini      the rig (write_stereomis_ini)
    OUT/groundtruth.txt            TUM, T_w_c of the left camera, timestamp = frame index
    OUT/masks/NNNNNNl.png          255 = tissue, 0 = tool
    OUT/scene.json                 every parameter: config, seed, K, distortion, R, T, version
    OUT/gt/left/NNNNNN.png         noise-free left view (uint8 RGB PNG)
    OUT/gt/right/NNNNNN.png        noise-free right view
    OUT/gt/depth/NNNNNN.npy        left depth, float32 m, z in the camera, 0 = no hit
    OUT/gt/depth_right/NNNNNN.npy  right depth
    OUT/gt/mask_right/NNNNNN.png   right-view tissue mask (255 = tissue)
    OUT/gt/tracks.npz              tracks of a material grid in the left view
    OUT/gt/camera_moving.csv       frame,camera_moving (0/1)
    OUT/gt/poses_left.npy          (T, 4, 4) float64 T_w_c of the left camera, bitwise exact
    OUT/gt/poses_right.npy         (T, 4, 4) float64 T_w_cr of the right camera

With ``mono`` (``t2m synth --mono``) also a monocular copy (``docs/monocular.md``)::

    OUT/mono/left/NNNNNN.png       the same noisy left view (lossless PNG)
    OUT/mono/masks/NNNNNN.png      its tissue mask
    OUT/mono/camera.yaml           the left camera (t2m camera YAML, with its distortion)
    OUT/mono/groundtruth.txt       as OUT/groundtruth.txt
    OUT/mono/depth_metric/         "learned" metric maps: the true depth blurred, with noise and a per-frame tilt
    OUT/mono/depth_relative/       the same through a per-frame random affine map of depth
    OUT/mono/depth_inverse/        the same through a per-frame random affine map of 1 / depth
    OUT/mono/depth_affine.json     the per-frame affine maps (scale, shift) of the two relative kinds
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from t2m import __version__
from t2m.config import Config, SynthConfig
from t2m.errors import InputError
from t2m.imageops import to_uint8
from t2m.io.calibration import write_stereomis_ini
from t2m.io.trajectory import write_tum
from t2m.io.workspace import atomic_save_npy, atomic_save_npz, atomic_write_image, atomic_write_text
from t2m.synthetic import scene as sc

log = logging.getLogger(__name__)

VIDEO_FOURCC = "mp4v"  # the MPEG-4 Part 2 encoder every opencv-python FFmpeg build has
SCENE_FORMAT_VERSION = 1  # bump when the gt/ layout changes
_TMP_DIR = ".synth_tmp"
# Everything write_sequence creates at the top level of OUT (removed first with overwrite=True).
_OWNED = ("video_frames", "masks", "gt", "StereoCalibration.ini", "groundtruth.txt", "scene.json", "mono", _TMP_DIR)
#: "Learned" monocular maps (``mono``): Gaussian blur of the true depth, px (at 320 px width); white multiplicative
#: noise; a per-frame linear tilt across the image (peak relative error); the per-frame affine maps:
#: log-normal scale spread, and the shift as a depth offset (relative) or a fraction of the mean 1/z (inverse).
MONO_BLUR_PX, MONO_NOISE, MONO_TILT = 1.5, 0.01, 0.01
MONO_SCALE_LOG_SIGMA, MONO_SHIFT_M, MONO_INV_SHIFT = 0.2, 0.005, 0.05


@dataclass(frozen=True)
class SynthResult:
    """What :func:`write_sequence` wrote.

    Attributes:
        out_dir: the sequence folder.
        frames: number of stereo frames.
        image_size: (width, height) of each view.
        video: the stacked .mp4, or None with ``pngs``.
        tracks: number of GT track points.
        seconds: wall time of the whole write.
        setup_seconds: building the scene (texture, mesh, rays) before the first frame.
        render_seconds: time spent rendering frames (without encoding and writing).
    """

    out_dir: Path
    frames: int
    image_size: tuple[int, int]
    video: Path | None
    tracks: int
    seconds: float
    setup_seconds: float
    render_seconds: float


def _frame_uint8(image: np.ndarray) -> np.ndarray:
    """float [0, 1] -> uint8, in float32, ties to even, clipped."""
    return to_uint8(np.asarray(image, np.float32), "half_even")


def noisy_uint8(image: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Add N(0, sigma²) noise (image units) and quantise to uint8."""
    if sigma <= 0:
        return _frame_uint8(image)
    return _frame_uint8(image + rng.standard_normal(image.shape).astype(np.float32) * np.float32(sigma))


def frame_noise_rng(seed: int, t: int) -> np.random.Generator:
    """The noise generator of frame ``t`` (independent of the writing order)."""
    return np.random.default_rng([int(seed), 5, int(t)])


def _prepare_out(out_dir: Path, overwrite: bool) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{out_dir}: output path exists and is not a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not overwrite:
            raise InputError(f"{out_dir}: output folder is not empty (pass --overwrite to replace it)")
        for name in (*_OWNED, f"{out_dir.name}.mp4"):
            p = out_dir / name
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            elif p.exists() or p.is_symlink():
                p.unlink()
    out_dir.mkdir(parents=True, exist_ok=True)


def _scene_json(scene: sc.SyntheticScene, cfg: SynthConfig, video: Path | None) -> dict:
    rig = scene.rig
    return {
        "generator": "t2m.synthetic",
        "t2m_version": __version__,
        "format_version": SCENE_FORMAT_VERSION,
        "config": dataclasses.asdict(cfg),
        "seed": int(cfg.seed),
        "frames": int(cfg.frames),
        "image_size": [int(cfg.width), int(cfg.height)],
        "K_left": rig.K_left.tolist(),
        "K_right": rig.K_right.tolist(),
        "dist_left": rig.dist_left.tolist(),
        "dist_right": rig.dist_right.tolist(),
        "R": rig.R.tolist(),
        "T": rig.T.tolist(),
        "baseline": rig.baseline,
        "rectified": not cfg.distort,
        "fB": float(rig.K_left[0, 0] * rig.baseline) if not cfg.distort else None,
        "world_frame": "left camera of frame 0 (OpenCV axes: x right, y down, z forward), metres",
        "ground_truth_camera": (
            "raw left camera (distorted, unrectified)" if cfg.distort else "left camera (rectified rig)"
        ),
        "depth": "z of the first hit in each camera, float32 m, 0 = no hit; tool pixels carry the tool depth",
        "video": video.name if video is not None else None,
        "video_fourcc": VIDEO_FOURCC if video is not None else None,
        "tissue": {
            "patch_uv": [float(v) for v in scene.patch],
            "grid_spacing": sc.GRID_SPACING,
            "vertices": int(len(scene.vertex_uv)),
            "triangles": int(len(scene.triangles)),
            "curvature": sc.CURVATURE,
            "texel": float(scene.texel),
            "texture_size": [int(scene.texture.shape[1]), int(scene.texture.shape[0])],
        },
        "tool": None
        if cfg.deform != "tool"
        else {
            "radius": sc.TOOL_RADIUS,
            "length": sc.TOOL_LENGTH,
            "direction_w": sc.TOOL_DIR_W.tolist(),
            "dent_center_uv": sc.DENT_CENTER_UV.tolist(),
        },
        "tracks": int(len(scene.track_uv)),
    }


def _write_rig_and_poses(out: Path, scene: sc.SyntheticScene, T: int) -> None:
    """Write the calibration, the TUM trajectory, the left/right GT poses and ``camera_moving.csv``."""
    write_stereomis_ini(out / "StereoCalibration.ini", scene.rig)
    T_w_c = np.array(scene.poses_left())
    write_tum(out / "groundtruth.txt", T_w_c, timestamps=np.arange(T, dtype=np.float64))
    atomic_save_npy(out / "gt" / "poses_left.npy", T_w_c)
    atomic_save_npy(out / "gt" / "poses_right.npy", np.stack([scene.pose_right(t) for t in range(T)]))
    moving = scene.camera_moving()
    atomic_write_text(
        out / "gt" / "camera_moving.csv",
        "frame,camera_moving\n" + "".join(f"{t},{int(m)}\n" for t, m in enumerate(moving)),
    )


def _open_video(out: Path, cfg: SynthConfig) -> tuple[Path | None, cv2.VideoWriter | None, Path | None]:
    """Open the stacked-video writer in the temporary folder; returns (video_path, writer, tmp_video).

    All three are None with ``cfg.pngs``. Raises InputError when OpenCV cannot encode ``VIDEO_FOURCC``.
    """
    video_path = None if cfg.pngs else out / f"{out.name}.mp4"
    writer = None
    tmp_video = None
    if video_path is not None:
        tmp_video = out / _TMP_DIR / video_path.name
        tmp_video.parent.mkdir(parents=True, exist_ok=True)
        writer = cv2.VideoWriter(str(tmp_video), cv2.VideoWriter_fourcc(*VIDEO_FOURCC), float(cfg.fps),
                                 (cfg.width, 2 * cfg.height))
        if not writer.isOpened():
            raise InputError(f"{tmp_video}: this OpenCV build cannot write '{VIDEO_FOURCC}' video (use --pngs)")
    return video_path, writer, tmp_video


def _write_frame(out: Path, t: int, fr: sc.StereoFrame, cfg: SynthConfig,
                 writer: cv2.VideoWriter | None) -> np.ndarray:
    """Write frame ``t``: the noisy stereo pair (video or PNGs), the masks, GT views and GT depths.

    Returns the noisy left view (uint8) as written.
    """
    rng = frame_noise_rng(cfg.seed, t)
    noisy_l = noisy_uint8(fr.left, cfg.noise_sigma, rng)
    noisy_r = noisy_uint8(fr.right, cfg.noise_sigma, rng)
    if writer is not None:
        writer.write(cv2.cvtColor(np.vstack([noisy_l, noisy_r]), cv2.COLOR_RGB2BGR))
    else:
        atomic_write_image(out / "video_frames" / f"{t:06d}l.png", noisy_l)
        atomic_write_image(out / "video_frames" / f"{t:06d}r.png", noisy_r)
    atomic_write_image(out / "masks" / f"{t:06d}l.png", fr.mask_left.astype(np.uint8) * 255)
    atomic_write_image(out / "gt" / "mask_right" / f"{t:06d}.png", fr.mask_right.astype(np.uint8) * 255)
    atomic_write_image(out / "gt" / "left" / f"{t:06d}.png", _frame_uint8(fr.left))
    atomic_write_image(out / "gt" / "right" / f"{t:06d}.png", _frame_uint8(fr.right))
    atomic_save_npy(out / "gt" / "depth" / f"{t:06d}.npy", fr.depth_left)
    atomic_save_npy(out / "gt" / "depth_right" / f"{t:06d}.npy", fr.depth_right)
    return noisy_l


def learned_depth(depth: np.ndarray, seed: int, t: int) -> tuple[dict[str, np.ndarray], dict[str, list[float]]]:
    """What a monocular network might give for the true ``depth`` of frame ``t``: maps of three kinds.

    ``metric``: the depth blurred (:data:`MONO_BLUR_PX`), with white noise (:data:`MONO_NOISE`) and a
    random tilt (:data:`MONO_TILT`); ``relative`` = ``a_t · metric + c_t``; ``inverse-relative`` =
    ``a'_t / metric + c'_t``, with per-frame random ``a, c`` (seeded by ``seed`` and ``t``). 0 stays 0.

    Returns:
        (maps by kind, ``{"relative": [a, c], "inverse-relative": [a', c']}``).
    """
    rng = np.random.default_rng([int(seed), 7, int(t)])
    H, W = depth.shape
    valid = depth > 0
    sigma = MONO_BLUR_PX * W / 320.0
    blurred = cv2.GaussianBlur(depth.astype(np.float32), (0, 0), sigma)
    weight = cv2.GaussianBlur(valid.astype(np.float32), (0, 0), sigma)
    z = np.where(valid, blurred / np.maximum(weight, 1e-6), 0.0)
    ang = rng.uniform(0.0, 2.0 * np.pi)
    yy, xx = np.mgrid[0:H, 0:W]
    ramp = ((xx - W / 2) * np.cos(ang) + (yy - H / 2) * np.sin(ang)) / (0.5 * np.hypot(W, H))
    z = z * (1.0 + MONO_TILT * ramp) * (1.0 + MONO_NOISE * rng.standard_normal((H, W)))
    z = np.where(valid, np.maximum(z, 1e-4), 0.0)
    zbar = float(np.mean(z[valid])) if valid.any() else 1.0
    a = float(np.exp(rng.normal(0.0, MONO_SCALE_LOG_SIGMA))) / zbar  # relative maps around 1
    c = a * float(rng.uniform(-MONO_SHIFT_M, MONO_SHIFT_M))
    ai = float(np.exp(rng.normal(0.0, MONO_SCALE_LOG_SIGMA))) * zbar
    ci = float(rng.uniform(-MONO_INV_SHIFT, MONO_INV_SHIFT))
    with np.errstate(divide="ignore"):
        maps = {"metric": z, "relative": np.where(valid, np.maximum(a * z + c, 1e-6), 0.0),
                "inverse-relative": np.where(valid, np.maximum(ai / np.where(valid, z, 1.0) + ci, 1e-6), 0.0)}
    return {k: v.astype(np.float32) for k, v in maps.items()}, {"relative": [a, c], "inverse-relative": [ai, ci]}


MONO_DEPTH_DIRS = {"metric": "depth_metric", "relative": "depth_relative", "inverse-relative": "depth_inverse"}


def _write_mono_frame(out: Path, t: int, fr: sc.StereoFrame, noisy_left: np.ndarray, seed: int) -> dict:
    """Frame ``t`` of the monocular copy; returns its affine maps."""
    mono = out / "mono"
    atomic_write_image(mono / "left" / f"{t:06d}.png", noisy_left)
    atomic_write_image(mono / "masks" / f"{t:06d}.png", fr.mask_left.astype(np.uint8) * 255)
    maps, affine = learned_depth(fr.depth_left, seed, t)
    for kind, name in MONO_DEPTH_DIRS.items():
        atomic_save_npy(mono / name / f"{t:06d}.npy", maps[kind])
    return affine


def _write_mono_rig(out: Path, scene: sc.SyntheticScene) -> None:
    from t2m.geometry.rig import MonoCalibration
    from t2m.io.monocular import write_mono_calibration

    write_mono_calibration(out / "mono" / "camera.yaml", MonoCalibration.left_of(scene.rig))
    shutil.copyfile(out / "groundtruth.txt", out / "mono" / "groundtruth.txt")


def write_sequence(
    cfg: SynthConfig | Config, out_dir: str | Path, overwrite: bool = False, progress: bool = True
) -> SynthResult:
    """Render the scene of ``cfg`` and write it (layout in the module docstring).

    Args:
        cfg: the scene parameters (a full :class:`~t2m.config.Config` uses its ``synth``).
        out_dir: the sequence folder; created when missing.
        overwrite: replace what a previous ``write_sequence`` left in a non-empty ``out_dir``.
        progress: a tqdm bar (only when stderr is a terminal).

    Returns:
        a :class:`SynthResult`.

    Raises:
        InputError: ``out_dir`` is a file, or a non-empty folder without ``overwrite``; a folder
            or file that cannot be written (read-only, permission, no space left), naming it.
    """
    try:
        return _write_sequence(cfg, out_dir, overwrite, progress)
    except OSError as exc:
        raise InputError(f"{exc.filename or out_dir}: cannot write ({exc.strerror or exc})") from None


def _check_video(path: Path, frames: int) -> None:
    """The video OpenCV wrote can be read back with all its frames (OpenCV's writer fails silently)."""
    cap = cv2.VideoCapture(str(path))
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
    finally:
        cap.release()
    if n != frames:
        raise InputError(f"{path}: the video was not written completely ({n} of {frames} frames readable; "
                         "is the disk full?)")


def _write_sequence(cfg: SynthConfig | Config, out_dir: str | Path, overwrite: bool, progress: bool) -> SynthResult:
    t_start = time.perf_counter()
    if isinstance(cfg, Config):
        cfg = cfg.synth
    out = Path(out_dir)
    scene = sc.SyntheticScene(cfg)  # validate the config before touching the folder
    setup_s = time.perf_counter() - t_start
    _prepare_out(out, overwrite)
    W, H, T = cfg.width, cfg.height, cfg.frames

    _write_rig_and_poses(out, scene, T)
    if cfg.mono:
        _write_mono_rig(out, scene)
    affine = {}
    video_path, writer, tmp_video = _open_video(out, cfg)

    N = len(scene.track_uv)
    points = np.zeros((T, N, 2), np.float32)
    visible = np.zeros((T, N), bool)
    points_3d = np.zeros((T, N, 3), np.float64)
    points_cam = np.zeros((T, N, 3), np.float64)
    render_s = 0.0
    show = progress and sys.stderr.isatty()
    try:
        for t in tqdm(range(T), desc="synth", unit="frame", disable=not show, leave=False):
            t0 = time.perf_counter()
            fr = scene.render(t, tracks=True)
            render_s += time.perf_counter() - t0
            tr = fr.tracks
            points[t], visible[t] = tr["points"], tr["visible"]
            points_3d[t], points_cam[t] = tr["points_3d"], tr["points_cam"]
            noisy_left = _write_frame(out, t, fr, cfg, writer)
            if cfg.mono:
                affine[t] = _write_mono_frame(out, t, fr, noisy_left, cfg.seed)
        if writer is not None:
            writer.release()
            writer = None
            _check_video(tmp_video, T)
            os.replace(tmp_video, video_path)
    finally:
        if writer is not None:
            writer.release()
        shutil.rmtree(out / _TMP_DIR, ignore_errors=True)

    atomic_save_npz(
        out / "gt" / "tracks.npz",
        points=points,
        visible=visible,
        confidence=visible.astype(np.float32),
        points_3d=points_3d,
        points_cam=points_cam,
        frames=np.arange(T, dtype=np.int64),
        material_uv=scene.track_uv,
    )
    if cfg.mono:
        rows = {kind: [affine[t][kind] for t in range(T)] for kind in ("relative", "inverse-relative")}
        atomic_write_text(out / "mono" / "depth_affine.json", json.dumps(
            {"model": {"relative": "map = a * z + c", "inverse-relative": "map = a / z + c"},
             "z": "the blurred, noisy metric map (depth_metric/), m", "per_frame_a_c": rows}, indent=1) + "\n")
    atomic_write_text(out / "scene.json", json.dumps(_scene_json(scene, cfg, video_path), indent=2) + "\n")
    seconds = time.perf_counter() - t_start
    log.info("wrote %d frames %dx%d to %s in %.1f s", T, W, H, out, seconds)
    return SynthResult(out, T, (W, H), video_path, N, seconds, setup_s, render_s)
