"""The online Track2Map loop (``t2m run``): front end → pose initialisation → mapper → outputs.

Per processed frame t:

1. the rectified stereo pair → SGBM depth (``WS/depth/NNNNNN.npy``);
2. :class:`~t2m.frontend.odometry.StereoOdometry`: tracks, the motion gate,
   the robust alignment and the pose graph give ``T_t^init`` (the prior when one
   is given, fused with the alignment and the static-camera constraints);
3. :class:`~t2m.mapping.mapper.Mapper`: track-anchored deformation
   initialisation, joint optimisation, and δξ when the gate is open (eq. 3);
4. a refined pose goes back into the pose graph as a measurement, so the next
   frame chains from it;
5. outputs are appended (renders, per-frame metrics) and, every
   ``run.checkpoint_every`` frames, the trajectories, gate, metrics and a
   checkpoint are rewritten atomically.

At the end: ``trajectory.tum``, ``odometry.tum``, ``gate.csv``, ``tracks.npz``,
``posegraph.g2o``, ``gaussians.ply``, ``mesh.ply`` (TSDF fusion of the final
map rendered at every processed pose), ``pointcloud.ply`` + ``qa.json``,
``metrics.json`` and ``config.yaml``.

Resuming (``--resume``) restores the mapper from ``WS/checkpoint/state.pt`` and
rebuilds the front end by replaying it over the checkpointed frames from the
saved depth maps and refined poses; both are deterministic, so a resumed run
gives the trajectory of an uninterrupted one. The checkpoint records what the
run read (:func:`run_fingerprints`: the sequence, the resolved configuration,
the prior and the first and last frames' pixels); a resume that differs in any
of them is refused before anything is written.

Workspace rules (docs/cli.md): a run holds ``WS/.t2m.lock`` while it runs; a
fresh run refuses a workspace that holds a run's outputs (:data:`RUN_OUTPUTS`)
unless ``overwrite`` (which deletes them first); the tables and the checkpoint,
and the final exports, are each written all or nothing
(:func:`~t2m.io.workspace.deferred_renames`).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from t2m.config import AUTO, Config, save_config
from t2m.errors import InputError

log = logging.getLogger(__name__)

CHECKPOINT = "checkpoint/state.pt"
# 3: fingerprints of config, prior and content; 2: refined poses of the rectified camera (1: raw)
CHECKPOINT_VERSION = 3
#: Checkpoint versions ``t2m export`` still reads (the mapper state is unchanged since 2).
READABLE_VERSIONS = (2, 3)
#: What a run (and the stages after it) writes into a workspace: a fresh run refuses a workspace
#: holding any of these unless ``overwrite``, which deletes them first; other files are left alone.
RUN_OUTPUTS = ("trajectory.tum", "odometry.tum", "gate.csv", "tracks.npz", "posegraph.g2o", "posegraph.png",
               "gaussians.ply", "mesh.ply", "pointcloud.ply", "qa.json", "metrics.json", "config.yaml",
               "rectification.json", "mapping.json", "summary.png", "renders", "depth", "checkpoint", "colmap",
               "depth_fits.csv")
#: Configuration keys a resumed run may change: they do not change what the run computes.
RESUMABLE_KEYS = ("run.checkpoint_every", "logging.")


@dataclass
class FrameRecord:
    """One processed frame, as ``metrics.json`` lists it."""

    frame: int
    status: str
    gate: int
    sigma_theta: float
    psnr: float
    n_gaussians: int
    pose_optimised: bool
    seconds: dict[str, float] = field(default_factory=dict)
    psnr_holdout: float = float("nan")  # a frame held out of the mapping (run.holdout_every): PSNR of its render
    iterations: int = 0  # the mapper's optimisation steps on this frame (pose-only ones included; 0: not mapped)

    def as_dict(self) -> dict[str, Any]:
        return {"frame": self.frame, "status": self.status, "gate": self.gate, "sigma_theta": self.sigma_theta,
                "psnr": self.psnr, "n_gaussians": self.n_gaussians, "pose_optimised": self.pose_optimised,
                "seconds": self.seconds, "psnr_holdout": self.psnr_holdout, "iterations": self.iterations}


def flat_config(config: Config) -> dict[str, Any]:
    """``{"section.key": value}`` of the settings a run depends on (not ``synth``, nor :data:`RESUMABLE_KEYS`)."""
    out = {}
    for section, values in config.to_dict().items():
        if section == "synth":
            continue
        for key, value in values.items():
            name = f"{section}.{key}"
            if not any(name == k or (k.endswith(".") and name.startswith(k)) for k in RESUMABLE_KEYS):
                out[name] = value
    return out


def _digest(*arrays: Any) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def run_fingerprints(source: Any, frames: list[int], config: Config, priors: dict[int, np.ndarray],
                     prior_path: str | Path | None) -> dict[str, Any]:
    """What a resumed run must share with the checkpointed one.

    ``sequence`` (:func:`sequence_fingerprint`), ``config`` (:func:`flat_config`, kept in
    full so a refusal can name the keys), ``prior`` (a hash of the prior poses of the
    processed frames, None without a prior), ``content`` (a hash of the first and
    last processed frames' pixels: the same path with other images is caught) and
    ``files`` (per processed frame, a hash of its files' names, sizes and modification
    times: a frame replaced in between is caught without decoding every frame).
    """
    prior = None
    if prior_path is not None:
        ids = sorted(priors)
        prior = _digest(np.array(ids, np.int64), *[np.asarray(priors[t], np.float64) for t in ids])
    pixels = []
    for t in sorted({frames[0], frames[-1]}) if frames else []:
        f = source.frame(t)
        pixels += [f.left] if f.right is None else [f.left, f.right]  # monocular frames have no right view
    return {"sequence": sequence_fingerprint(source, frames), "config": flat_config(config), "prior": prior,
            "prior_path": None if prior_path is None else str(prior_path), "content": _digest(*pixels),
            "files": _frame_files_digests(source, frames)}


def _frame_files_digests(source: Any, frames: list[int]) -> dict[int, str] | None:
    """Per frame, a short hash of (name, size, mtime) of the files it is read from; None for a source without."""
    if not hasattr(source, "frame_files"):
        return None
    out = {}
    for t in frames:
        h = hashlib.sha256()
        for p in source.frame_files(t):
            try:
                st = os.stat(p)
                h.update(f"{Path(p).name}\0{st.st_size}\0{st.st_mtime_ns}\0".encode())
            except OSError:
                h.update(f"{Path(p).name}\0missing\0".encode())
        out[int(t)] = h.hexdigest()[:12]
    return out


def fingerprint_mismatch(saved: dict[str, Any], now: dict[str, Any]) -> str | None:
    """Why a checkpoint with fingerprints ``saved`` cannot be resumed by a run with ``now`` (None: it can)."""
    if saved["sequence"] != now["sequence"]:
        return "the checkpoint belongs to another sequence, size, calibration or frame range"
    if saved["content"] != now["content"]:
        return "the images differ from those the checkpointed run read (same path, other data)"
    old_files, new_files = saved.get("files"), now.get("files")  # checkpoints before this record have none
    if old_files is not None and new_files is not None and old_files != new_files:
        t = min(t for t in set(old_files) | set(new_files) if old_files.get(t) != new_files.get(t))
        return (f"the files of frame {t} changed since the checkpointed run read them (size or modification "
                "time: a frame replaced)")
    if saved["prior"] != now["prior"]:
        def name(fp: dict) -> str:
            return "no prior" if fp["prior"] is None else f"prior {fp['prior_path']}"
        if saved["prior"] is not None and now["prior"] is not None and saved["prior_path"] == now["prior_path"]:
            return f"the poses in the prior {now['prior_path']} differ from those the checkpointed run read"
        return f"the pose prior differs (checkpointed run: {name(saved)}; now: {name(now)})"
    old, new = saved["config"], now["config"]
    diff = sorted(k for k in set(old) | set(new) if old.get(k, "<unset>") != new.get(k, "<unset>"))
    if diff:
        shown = ", ".join(f"{k} {old.get(k, '<unset>')!r} -> {new.get(k, '<unset>')!r}" for k in diff[:3])
        more = f" and {len(diff) - 3} more" if len(diff) > 3 else ""
        return (f"the configuration differs from the checkpointed run's ({shown}{more}); pass the same "
                "--config and --set options (WS/config.yaml holds them)")
    return None


def sequence_fingerprint(source: Any, frames: list[int]) -> str:
    """A short hash of what a run reads: path, frame count, size, calibration, frame list."""
    c = source.calibration
    h = hashlib.sha256()
    h.update(str(Path(source.path).resolve()).encode())
    h.update(repr((len(source), tuple(source.size), list(frames))).encode())
    for name in ("K_left", "K_right", "R", "T", "dist_left", "dist_right"):  # a MonoCalibration has the left two
        a = getattr(c, name, None)
        if a is not None:
            h.update(np.ascontiguousarray(a, np.float64).tobytes())
    return h.hexdigest()[:16]


class MappingStage:
    """The mapper of a run and what it leaves per frame: shared by ``t2m run`` and ``t2m map``.

    Args:
        ws: the :class:`~t2m.io.workspace.Workspace`.
        K: (3, 3) rectified intrinsics; size: (width, height).
        config: the run's configuration (``mapping``; ``run.save_renders``).
    """

    def __init__(self, ws: Any, K: np.ndarray, size: tuple[int, int], config: Config):
        from t2m.config import scale_mapping_to_size
        from t2m.mapping.mapper import Mapper

        self.ws, self.cfg = ws, config
        mapping_cfg = scale_mapping_to_size(config, size[0], size[1])  # the budget and strides at this size
        if mapping_cfg is not config:
            m = mapping_cfg.mapping
            log.info("mapping at %dx%d: max_gaussians %d, seed_stride %d, add_stride %d (run.mapping_scaling=auto)",
                     size[0], size[1], m.max_gaussians, m.seed_stride, m.add_stride)
        self.mapper = Mapper(K, size[0], size[1], mapping_cfg)
        self.last: tuple[int, Any, Any] | None = None  # (t, rectified frame, MapResult) of the last mapped frame

    def process(self, t: int, frame: Any, depth: np.ndarray, T_w_c_init: np.ndarray, gate_open: bool,
                correspondences: Any) -> Any:
        """Map rectified frame ``t`` from ``T_w_c_init`` (rectified camera); write its render."""
        from t2m.imageops import to_uint8
        from t2m.io.workspace import atomic_write_image

        m = self.mapper.process(t, frame.left, depth, frame.mask, T_w_c_init, gate_open, correspondences)
        self.last = (t, frame, m)
        if self.cfg.run.save_renders and m.render is not None:
            atomic_write_image(self.ws.frame_path("renders", t, "png"), to_uint8(m.render))
        if self.cfg.run.save_render_depth and m.render_depth is not None:
            from t2m.io.depth import write_render_depth

            write_render_depth(self.ws.root, t, m.render_depth)
        return m

    def evaluate(self, t: int, frame: Any, T_w_c: np.ndarray) -> tuple[np.ndarray | None, float]:
        """A held-out frame (``run.holdout_every``): render the map at ``T_w_c``, nothing optimised.

        Returns:
            (render (H, W, 3) float32 or None on an empty map, PSNR on tissue in dB; nan on an empty map
            or without tissue).
        """
        rgb, psnr = self._render_at(t, frame, T_w_c)
        self.last = (t, frame, rgb)
        return rgb, psnr

    def track(self, frame: Any, T_pred: np.ndarray, steps: int, reference_psnr: float, margin: float
              ) -> tuple[np.ndarray | None, float, float]:
        """Pose-only alignment of a frame against the map from ``T_pred`` (:meth:`Mapper.align_pose`).

        Returns ``(T_w_c or None, PSNR at T_pred, PSNR after)``: the pose when the alignment did not make the
        frame's PSNR on tissue worse and brought it within ``margin`` dB of ``reference_psnr`` (what the map
        gives the recent mapped frames): the test that it converged onto the view, not beside it.
        """
        from t2m.eval.image_metrics import masked_psnr

        if len(self.mapper.gaussians) == 0 or steps <= 0 or not np.isfinite(reference_psnr):
            return None, float("nan"), float("nan")
        before = masked_psnr(self.mapper.render(T_pred)["rgb"], frame.left, frame.mask)
        T = self.mapper.align_pose(frame.left, frame.mask, T_pred, int(steps))
        after = masked_psnr(self.mapper.render(T)["rgb"], frame.left, frame.mask)
        ok = np.isfinite(after) and after >= before and after >= reference_psnr - margin
        return (T if ok else None), float(before), float(after)

    def render_only(self, t: int, frame: Any, T_w_c: np.ndarray) -> float:
        """Render the map as it is at ``T_w_c`` for a frame the mapper does not map; write it; its PSNR on tissue.

        Async mapping (:mod:`t2m.pipeline_async`) gives every frame it skips a render this
        way, so the renders and the per-frame PSNR stay complete. nan on an empty map (nothing written).
        """
        return self._render_at(t, frame, T_w_c)[1]

    def _render_at(self, t: int, frame: Any, T_w_c: np.ndarray) -> tuple[np.ndarray | None, float]:
        """Render at ``T_w_c``, write the render (and its depth, as configured), score it on tissue."""
        from t2m.eval.image_metrics import masked_psnr
        from t2m.imageops import to_uint8
        from t2m.io.workspace import atomic_write_image

        if len(self.mapper.gaussians) == 0:
            return None, float("nan")
        r = self.mapper.render(T_w_c)
        rgb = r["rgb"]
        mask = np.ones(rgb.shape[:2], bool) if frame.mask is None else np.asarray(frame.mask, bool)
        psnr = masked_psnr(rgb, frame.left, mask) if mask.any() else float("nan")
        if self.cfg.run.save_renders:
            atomic_write_image(self.ws.frame_path("renders", t, "png"), to_uint8(rgb))
        if self.cfg.run.save_render_depth:
            from t2m.io.depth import write_render_depth

            write_render_depth(self.ws.root, t, r["depth"])
        return rgb, psnr


def summarise(records: list[FrameRecord]) -> dict[str, Any]:
    """Figures over the processed frames: PSNR, gate, Gaussians, seconds per frame by stage."""
    if not records:
        return {"frames": 0}
    psnr = np.array([r.psnr for r in records if np.isfinite(r.psnr)] or [np.nan])  # mapped frames
    stages = sorted({k for r in records for k in r.seconds})
    held = [r.psnr_holdout for r in records if np.isfinite(r.psnr_holdout)]
    return {
        "frames": len(records),
        "psnr_mean": float(np.nanmean(psnr)) if np.isfinite(psnr).any() else float("nan"),
        **({"psnr_holdout_mean": float(np.mean(held)), "holdout_frames": len(held)} if held else {}),
        "gate_open": int(sum(r.gate for r in records)),
        "n_gaussians": records[-1].n_gaussians,
        "seconds_median": {k: float(np.median([r.seconds.get(k, 0.0) for r in records[1:]]
                                              or [records[0].seconds.get(k, 0.0)])) for k in stages},
    }


class Pipeline:
    """One ``t2m run``: open the sequence, process frames online, export.

    Args:
        data: the sequence (any layout :func:`t2m.io.sources.open_sequence` reads).
        ws: the workspace folder.
        config: the resolved configuration.
        prior: a pose-prior file (TUM-like, frame index first) or None.
        size: processing size (w, h) or None for the native size.
        start, end: the frame range [start, end) (end None = to the last frame).
        resume: continue from ``WS/checkpoint/`` (refused when the sequence, its images, the
            configuration or the prior differ from the checkpointed run's).
        estimator, tracker: a depth estimator / point tracker instead of the configured ones.
        overwrite: delete the outputs of an earlier run in ``ws`` first (:data:`RUN_OUTPUTS`);
            without it (or ``resume``) a workspace holding any is refused.
        log_command: when given, the run logs into ``WS/run.log`` (:func:`t2m.io.runlog.workspace_log`)
            under this command line, from the moment its start-up checks pass (the lock held, the
            workspace and a resume checked): a refused run leaves the log of the run that is there alone.
        inputs: other files the run reads, by the option that named them (``{"--config": path}``):
            like ``data``, ``prior`` and the monocular depth folder, refused when inside an output
            of the workspace (:func:`check_fresh_workspace`).
    """

    def __init__(self, data: str | Path, ws: str | Path, config: Config, prior: str | Path | None = None,
                 size: tuple[int, int] | None = None, start: int = 0, end: int | None = None,
                 resume: bool = False, estimator: Any = None, tracker: Any = None, overwrite: bool = False,
                 log_command: str | None = None, inputs: dict[str, Any] | None = None):
        from t2m.io.workspace import Workspace

        if resume and overwrite:
            raise InputError("--resume and --overwrite: pass one (continue the run in the workspace, or replace it)")
        self.data, self.cfg, self.prior_path, self.size = Path(data), config, prior, size
        self.start, self.end, self.resume, self.overwrite = int(start), end, bool(resume), bool(overwrite)
        self._plugins = {"estimator": estimator, "tracker": tracker}
        self.log_command = log_command
        self._inputs = dict(inputs or {})
        self.ws = Workspace(ws)  # InputError naming the folder when it cannot be created
        self.records: list[FrameRecord] = []
        self.refined: dict[int, np.ndarray] = {}  # the mapper's refined poses (rectified camera)
        self.odometry_poses: dict[int, np.ndarray] = {}  # the front end's poses (rectified camera)
        self._key: tuple | None = None  # (frame, track ids, points, confidence) of the last mapped frame
        self._moved_since_key = False
        self._since_key = 0  # processed frames since the last mapped one
        self.async_stats: dict[str, int] | None = None  # async mapping: keyframes mapped, due ones rendered only

    # ------------------------------------------------------------------ set-up
    def _open(self) -> None:
        import torch

        # Bitwise-reproducible runs (a resumed run must equal an uninterrupted one): some CPU
        # scatter/index kernels accumulate in a thread-dependent order unless asked not to.
        torch.use_deterministic_algorithms(True, warn_only=True)
        from t2m.chain import FrontEnd
        from t2m.io.trajectory import read_pose_prior

        self.front = FrontEnd.open(self.data, self.cfg, size=self.size, **self._plugins)
        # the resolved configuration (auto depth range / thresholds derived for this rig): what the
        # mapper, config.yaml and a resumed run see
        self.cfg = self.front.cfg
        self.raw, self.rect, self.odo = self.front.raw, self.front.rectifier, self.front.odometry
        n = len(self.raw)
        end = n if self.end is None else min(int(self.end), n)
        if not 0 <= self.start < end:
            raise InputError(f"--start/--end: empty frame range {self.start}..{end} of a {n}-frame sequence")
        k = max(1, int(self.cfg.run.keyframe_every))
        self.frames = list(range(self.start, end, k))
        self.priors = read_pose_prior(self.prior_path, self.frames, n) if self.prior_path else {}
        if hasattr(self.front, "check_frames"):  # monocular: every frame has a depth map, the first one reads
            self.front.check_frames(self.frames)
            check_metric_maps(self.front, self.frames[0])
        self.stage = MappingStage(self.ws, self.rect.K, self.rect.size, self.cfg)
        self.mapper = self.stage.mapper
        self.fingerprints = run_fingerprints(self.raw, self.frames, self.cfg, self.priors, self.prior_path)

    def close(self) -> None:
        if getattr(self, "front", None) is not None:
            self.front.close()

    # ------------------------------------------------------------------ one frame
    def _front(self, t: int, depth: np.ndarray | None = None) -> Any:
        from t2m.io.depth import write_workspace_depth

        save = None if depth is not None else (lambda i, d: write_workspace_depth(self.ws.root, i, d))
        step = self.front.step(t, self.priors.get(t), depth=depth, on_depth=save)
        self.odometry_poses[t] = step.result.T_w_c.copy()
        return step

    def _keyframe(self, t: int, r: Any) -> tuple[bool, Any]:
        """Whether frame ``t`` goes to the mapper, and its correspondences to the last mapped frame.

        With ``run.keyframe_min_flow_px`` = 0 every processed frame is mapped and the
        front end's own pairs are used. Otherwise a frame is mapped when the median
        displacement of the tracks shared with the last mapped frame reaches the
        threshold, when ``run.keyframe_max_gap`` frames have passed, or when too few
        tracks survive to tell; the pairs are chained through the track ids.
        """
        by_flow = self.cfg.run.keyframe_min_flow_px > 0
        if self._key is None or (not by_flow and self._since_key == 0):
            return True, r.correspondences
        # pairs chained to the last mapped frame (keyframes, or a held-out frame in between)
        _, k_ids, k_pts, _ = self._key
        ids, pts, conf = self.odo.tracker.live()
        _, ia, ib = np.intersect1d(k_ids, ids, assume_unique=True, return_indices=True)
        gap = self._since_key + 1  # processed frames since the last mapped one, this one included
        flow = float(np.median(np.linalg.norm(pts[ib] - k_pts[ia], axis=1))) if len(ia) else float("inf")
        due = (not by_flow or flow >= self.cfg.run.keyframe_min_flow_px or gap >= self.cfg.run.keyframe_max_gap
               or len(ia) < self.cfg.gate.min_tracks)
        return due, (k_pts[ia], pts[ib], conf[ib])

    def _step(self, t: int) -> FrameRecord:
        t0 = time.perf_counter()
        step = self._front(t)
        r = step.result
        t3 = time.perf_counter()
        self._moved_since_key |= r.status == "moving"
        held = self._held_out(t)
        if r.status == "lost":
            self._track_on_map(t, step)
        lost = r.status == "lost"  # shares nothing with the recent frames nor the map: no pose to map it at
        map_it, corr = (False, None) if held or lost else self._keyframe(t, r)
        # the mapper's gate: did the camera move since the last mapped frame (this frame, without keyframes)
        gate_open = self._moved_since_key if map_it else r.status == "moving"
        m = None
        psnr_holdout = float("nan")
        if held:  # the EndoNeRF-style test split: rendered at the front end's pose, not optimised on
            _, psnr_holdout = self.stage.evaluate(t, step.frame, r.T_w_c)
            self._since_key += 1
        elif map_it:
            m = self.stage.process(t, step.frame, step.depth, r.T_w_c, gate_open, corr)
            self._key = (t, *self.odo.tracker.live())
            self._moved_since_key = False
            self._since_key = 0
            if m.pose_optimised:
                self.refined[t] = m.T_w_c.copy()
                self.odo.add_measurement(t, m.T_w_c, self.cfg.run.refine_sigma_trans,
                                         self.cfg.run.refine_sigma_rot)
        else:
            self._since_key += 1
        t5 = time.perf_counter()
        seconds = {**step.seconds, "mapping": (m.seconds if m is not None else 0.0)}
        seconds["outputs"] = max(0.0, (t5 - t3) - seconds["mapping"])
        seconds["total"] = t5 - t0
        what = m.status if m is not None else ("held out" if held else "lost, not mapped" if lost else "not mapped")
        rec = FrameRecord(frame=t, status=f"{r.status}/{what}", psnr_holdout=psnr_holdout,
                          gate=int(gate_open),
                          sigma_theta=float("nan") if r.gate is None else float(r.gate.sigma_theta),
                          psnr=float(m.psnr) if m is not None else float("nan"),
                          n_gaussians=len(self.mapper.gaussians),
                          pose_optimised=bool(m is not None and m.pose_optimised),
                          seconds=seconds, iterations=int(m.iterations) if m is not None else 0)
        self.records.append(rec)
        return rec

    def _track_on_map(self, t: int, step: Any) -> None:
        """A frame lost to the front end: align it against the map from the constant-velocity prediction."""
        c = self.cfg.run
        done = [r.frame for r in self.records]
        psnr = [r.psnr for r in self.records[-5:] if np.isfinite(r.psnr)]
        if c.map_tracking_steps <= 0 or not done or not psnr:
            return
        T_last = self.odo.graph.estimate(done[-1])
        T_pred = T_last
        if len(done) >= 2:  # constant velocity: the last relative motion once more
            T_pred = T_last @ np.linalg.inv(self.odo.graph.estimate(done[-2])) @ T_last
        T, before, after = self.stage.track(step.frame, T_pred, int(c.map_tracking_steps), float(np.median(psnr)),
                                            float(c.map_tracking_margin))
        if T is None:
            log.warning("frame %d: lost, and the map does not place it either (PSNR %.1f -> %.1f dB)", t, before,
                        after)
            return
        self.odo.set_map_tracked(t, T, c.refine_sigma_trans, c.refine_sigma_rot)
        log.info("frame %d: tracked against the map (PSNR %.1f -> %.1f dB)", t, before, after)

    def _held_out(self, t: int) -> bool:
        """Frame ``t`` is in the test split: every ``run.holdout_every``-th processed frame, the first one never."""
        k = int(self.cfg.run.holdout_every)
        p = (t - self.start) // max(1, int(self.cfg.run.keyframe_every))  # its position in the processed frames
        return k > 0 and p > 0 and p % k == 0

    # ------------------------------------------------------------------ outputs
    def write_tables(self) -> None:
        """Rewrite trajectory.tum, odometry.tum, gate.csv and the per-frame part of metrics.json."""
        from t2m.geometry.trajectory import Trajectory
        from t2m.io.gate import write_gate_csv
        from t2m.io.trajectory import save_trajectory

        traj = self.front.trajectory("raw")
        if len(traj):
            save_trajectory(self.ws.path("trajectory.tum"), traj)
            # the front end's own poses, as it gave them, but for the frames of tissue excursions it pinned at
            # rest afterwards (TissueReturn): those as it revised them
            poses = dict(self.odometry_poses)
            poses.update({r.index: r.T_w_c for r in self.odo.results
                          if r.gate is not None and r.gate.reason == "returned" and r.index in poses})
            odo = Trajectory.from_poses(poses, "rect")
            save_trajectory(self.ws.path("odometry.tum"), odo.to("raw", self.rect.T_rect_raw))
        write_gate_csv(self.ws.path("gate.csv"), [r.gate for r in self.odo.results if r.gate is not None])
        if hasattr(self.odo, "fits"):  # monocular: the per-frame affine map of the depth
            from t2m.io.monocular import DEPTH_FITS_FILE, write_depth_fits

            write_depth_fits(self.ws.path(DEPTH_FITS_FILE), self.odo.fits)
        self._merge_metrics({"frames": [r.as_dict() for r in self.records], "summary": self.summary()})

    def _merge_metrics(self, update: dict[str, Any]) -> None:
        from t2m.io.metrics import update_metrics

        update_metrics(self.ws.root, update)

    def summary(self) -> dict[str, Any]:
        """Figures over the processed frames: PSNR, gate, Gaussians, seconds per frame by stage."""
        s = summarise(self.records)
        coverage, _ = self.front.coverage_summary() if getattr(self, "front", None) is not None else (None, None)
        if coverage is not None:
            s["depth_coverage"] = coverage
        if getattr(self, "odo", None) is not None:
            from t2m.frontend.odometry import held_summary

            s["held"], _ = held_summary(self.odo.results)
        if self.async_stats is not None:
            s["async"] = dict(self.async_stats)
        return s

    def export(self) -> dict[str, Any]:
        """Write tracks, pose graph, 3DGS PLY, mesh, point cloud + QA at the end of a run."""
        from t2m.io.g2o import write_g2o
        from t2m.io.tracks import write_tracks

        write_tracks(self.ws.path("tracks.npz"), self.odo.tracks.arrays(), self.rect.K)
        write_g2o(self.ws.path("posegraph.g2o"), self.odo.graph)
        return export_map(self.mapper, self.ws.root, list(self.front.trajectory("rect").T_w_c), self.cfg,
                          progress=getattr(self, "progress", False))

    # ------------------------------------------------------------------ checkpoints
    def save_checkpoint(self, last_frame: int) -> None:
        import torch

        from t2m.io.workspace import atomic_write_bytes

        state = {"version": CHECKPOINT_VERSION, "fingerprints": self.fingerprints, "last_frame": int(last_frame),
                 "frames": self.frames, "mapper": self.mapper.state_dict(),
                 "refined": {k: v.copy() for k, v in self.refined.items()},
                 "records": [r.as_dict() for r in self.records],
                 "keyframe": None if self._key is None else [np.asarray(a).copy() if i else a
                                                             for i, a in enumerate(self._key)],
                 "moved_since_key": self._moved_since_key, "since_key": self._since_key}
        buf = io.BytesIO()
        torch.save(state, buf)
        atomic_write_bytes(self.ws.path(CHECKPOINT), buf.getvalue())

    def _check_resume(self) -> dict[str, Any]:
        """The checkpoint to resume, once it is known to match this run (nothing written yet)."""
        state = load_checkpoint(self.ws.root)
        if "fingerprints" not in state:
            raise InputError(f"{self.ws.root / CHECKPOINT}: written by an older t2m (checkpoint version "
                             f"{state.get('version')}) that did not record the configuration, prior and images; "
                             "it cannot be resumed safely: start afresh with --overwrite")
        why = fingerprint_mismatch(state["fingerprints"], self.fingerprints)
        if why is not None:
            raise InputError(f"{self.ws.root}: cannot resume: {why}; use a fresh --out folder, or --overwrite "
                             f"instead of --resume to start afresh with {self.data}")
        return state

    def _check_fresh(self) -> None:
        """A fresh run: refuse a workspace holding a run's outputs, or delete them with ``overwrite``."""
        check_fresh_workspace(self.ws.root, self.overwrite, self.inputs())

    def inputs(self) -> dict[str, Any]:
        """What this run reads, by the option that named it: kept out of what a fresh run replaces."""
        mono = self.cfg.monocular
        return {"DATA": self.data, "--prior": self.prior_path,
                "--depth-dir": mono.depth_dir if mono.enabled and str(mono.depth_dir).strip() else None,
                **self._inputs}

    def _check_start(self) -> dict[str, Any] | None:
        """Every check that can fail before the first frame; returns the checkpoint to resume (or None)."""
        from t2m.errors import ConfigError
        from t2m.io.metrics import check_metrics
        from t2m.io.workspace import remove_orphaned_temporaries

        for key in ("mesh_voxel", "mesh_trunc"):
            v = getattr(self.cfg.run, key)
            if v != AUTO and not (np.isfinite(float(v)) and float(v) > 0):
                raise ConfigError(f"run.{key}: must be a positive number of metres (the mesh export at the end "
                                  f"needs it), got {v}")
        if AUTO not in (self.cfg.run.mesh_trunc, self.cfg.run.mesh_voxel) and \
                not self.cfg.run.mesh_trunc > self.cfg.run.mesh_voxel:
            raise ConfigError(f"run.mesh_trunc ({self.cfg.run.mesh_trunc}) must exceed run.mesh_voxel "
                              f"({self.cfg.run.mesh_voxel})")
        if self.cfg.run.mapping_mode == "async" and int(self.cfg.run.holdout_every) > 0:
            raise ConfigError("run.holdout_every: the held-out split needs run.mapping_mode=sync (the async worker "
                              "chooses the mapped frames by timing)")
        if self.resume and self.cfg.run.mapping_mode == "async":
            raise ConfigError("--resume: run.mapping_mode=async is not resumable (which frames the mapper took "
                              "depends on timing); resume with run.mapping_mode=sync, the mode that writes "
                              "checkpoints during a run")
        remove_orphaned_temporaries(self.ws.root)
        if not self.resume:
            self._check_fresh()
            return None
        check_metrics(self.ws.root)  # a damaged metrics.json fails now, not after the last frame
        return self._check_resume()

    def _restore(self, state: dict[str, Any]) -> int:
        """Replay the front end up to the checkpoint ``state``; returns the index in ``frames`` to continue at."""
        from t2m.io.depth import read_workspace_depth

        last = int(state["last_frame"])
        done = self.frames[: self.frames.index(last) + 1]
        self.refined = {int(k): np.asarray(v) for k, v in state["refined"].items()}
        for t in done:  # deterministic replay of the front end from the saved depth maps
            self._front(t, depth=read_workspace_depth(self.ws.root, t,
                                                      "missing; the workspace does not match its checkpoint"))
            if t in self.refined:
                self.odo.add_measurement(t, self.refined[t], self.cfg.run.refine_sigma_trans,
                                         self.cfg.run.refine_sigma_rot)
        if hasattr(self.odo, "restore_fits") and self.ws.path("depth_fits.csv").is_file():  # monocular
            from t2m.io.monocular import read_depth_fits

            self.odo.restore_fits(read_depth_fits(self.ws.path("depth_fits.csv")))
        self.mapper.load_state_dict(state["mapper"])
        self.records = [FrameRecord(**r) for r in state["records"]]
        key = state.get("keyframe")
        self._key = None if key is None else tuple(key)
        self._moved_since_key = bool(state.get("moved_since_key", False))
        self._since_key = int(state.get("since_key", 0))
        log.info("resumed after frame %d (%d frames replayed)", last, len(done))
        return len(done)

    # ------------------------------------------------------------------ the loop
    def run(self, progress: bool = False, on_frame: Callable[[FrameRecord], None] | None = None) -> dict[str, Any]:
        """Process the frames online and export; returns the summary (also in ``metrics.json``)."""
        self.progress = bool(progress)
        with self.ws.lock(), contextlib.ExitStack() as logs:
            try:
                self._open()
                return self._run(progress, on_frame, logs)
            finally:
                self.close()

    def _run(self, progress: bool, on_frame: Callable[[FrameRecord], None] | None,
             logs: contextlib.ExitStack) -> dict[str, Any]:
        from tqdm import tqdm

        from t2m.io.rectification import write_image_mask, write_rectification
        from t2m.io.workspace import deferred_renames

        state = self._check_start()  # check first, write after
        if self.log_command:
            from t2m.io.runlog import workspace_log

            logs.enter_context(workspace_log(self.ws.root, self.log_command))
        with deferred_renames():
            save_config(self.cfg, self.ws.path("config.yaml"))
            write_rectification(self.ws, self.rect, source=self.data.resolve())
            write_image_mask(self.ws, self.front.image_mask)
        first = self._restore(state) if state is not None else 0
        bar = tqdm(self.frames[first:], desc="t2m run", unit="frame", disable=not progress)
        if self.cfg.run.mapping_mode == "async":
            self._loop_async(bar, on_frame)
        else:
            self._loop_sync(bar, first, on_frame)
        bar.close()
        with deferred_renames():  # the final outputs all replace the last checkpoint's, or none does
            self.write_tables()
            if self.frames and self.records:
                self.save_checkpoint(self.records[-1].frame)  # the final state, for `t2m export`
            exports = self.export()
            log.debug("exports: %s", exports)
            from t2m.frontend.odometry import held_summary

            for warning in (self.front.coverage_summary()[1], held_summary(self.odo.results)[1]):
                if warning:
                    log.warning("%s", warning)
            summary = self.summary()
            # what was derived for this sequence: the auto scale (docs/scale.md) and the border mask
            front = {"scale": self.front.scale.summary() if self.front.scale is not None else None,
                     "image_mask": self.front.border.summary() if self.front.border is not None else None}
            self._merge_metrics({"summary": summary, "exports": exports, "front_end": front})
        self._summary_figure()  # from the files just moved into place
        log.info("summary: %s", summary)
        if self.records and not summary.get("n_gaussians"):  # written, but no success: say so (exit 2)
            raise InputError(f"{self.ws.root}: the run mapped nothing (0 Gaussians after {len(self.records)} "
                             "frames): no frame had usable depth; see WS/run.log and the depth maps")
        return summary

    def _summary_figure(self) -> None:
        """``WS/summary.png`` (:mod:`t2m.eval.summary`): trajectory (and the sequence's ground truth), PSNR, gate."""
        from t2m.eval.summary import workspace_summary_figure
        from t2m.io.figures import save_figure

        if not self.records:
            return
        save_figure(self.ws.path("summary.png"), workspace_summary_figure(self.ws.root, gt_T_w_c=self.raw.poses))

    def _loop_sync(self, bar: Any, first: int, on_frame: Callable[[FrameRecord], None] | None) -> None:
        """Map every frame in turn; tables and checkpoint every ``run.checkpoint_every`` frames."""
        from t2m.io.workspace import deferred_renames

        every = int(self.cfg.run.checkpoint_every)
        for k, t in enumerate(bar, start=first):
            rec = self._step(t)
            self._show(rec, bar, on_frame)
            if every > 0 and (k + 1) % every == 0:
                with deferred_renames():  # tables and checkpoint of one frame, or neither
                    self.write_tables()
                    self.save_checkpoint(t)

    def _loop_async(self, bar: Any, on_frame: Callable[[FrameRecord], None] | None) -> None:
        """The front end here, the mapper in a worker thread (:mod:`t2m.pipeline_async`); tables only on the way."""
        from t2m.io.workspace import deferred_renames
        from t2m.pipeline_async import AsyncMapping

        every = int(self.cfg.run.checkpoint_every)
        loop = AsyncMapping(self)
        try:
            for k, t in enumerate(bar):
                for rec in loop.step(t):
                    self._show(rec, bar, on_frame)
                if every > 0 and (k + 1) % every == 0:
                    with deferred_renames():  # the frames complete so far; no checkpoint (not resumable)
                        self.write_tables()
            for rec in loop.finish():
                self._show(rec, bar, on_frame)
        finally:
            loop.close()
        self.async_stats = {"keyframes": loop.n_keyframes, "skipped": loop.n_skipped}

    @staticmethod
    def _show(rec: FrameRecord, bar: Any, on_frame: Callable[[FrameRecord], None] | None) -> None:
        log.debug("frame %d: %s gate=%d sigma_theta=%.3f PSNR=%.2f N=%d pose_refined=%s iterations=%d seconds %s",
                  rec.frame, rec.status, rec.gate, rec.sigma_theta, rec.psnr, rec.n_gaussians, rec.pose_optimised,
                  rec.iterations,
                  " ".join(f"{name}={sec:.3f}" for name, sec in rec.seconds.items()))
        bar.set_postfix_str(f"σθ={rec.sigma_theta:.2f} g={rec.gate} PSNR={rec.psnr:.1f} "
                            f"N={rec.n_gaussians} {rec.seconds['total']:.2f}s")
        if on_frame is not None:
            on_frame(rec)


def export_gaussians(g: dict[str, np.ndarray], path: str | Path, sh_degree: int = 0) -> int:
    """Write ``Mapper.gaussian_arrays()`` as the standard 3DGS PLY; returns the number of Gaussians.

    ``sh_degree`` > 0 adds the ``f_rest_*`` properties of that degree, all zero (the
    map is view-independent): loaders derived from the Inria code assert 45 of them.
    """
    from t2m.io.ply import write_gaussians_ply

    n = len(g["means"])
    f_rest = np.zeros((n, (sh_degree + 1) ** 2 - 1, 3), np.float32) if sh_degree > 0 else None
    write_gaussians_ply(path, g["means"], g["f_dc"], g["opacity_logits"], g["log_scales"], g["quats_wxyz"],
                        f_rest=f_rest)
    return int(n)


def export_mesh(mapper: Any, path: str | Path, T_w_c_rect: list[np.ndarray], voxel: Any, trunc: Any,
                min_component: int = 0, depth_max: Any = None, progress: bool = False) -> dict:
    """TSDF fusion of the map rendered at every given pose (rectified left camera) into ``path``.

    ``voxel`` / ``trunc``: m, or ``"auto"`` (:func:`t2m.geometry.scale.mesh_scale`: from the map's
    rendered depth); ``depth_max``: farthest depth fused, m (the run's ``depth.max_depth``), or
    None / ``"auto"``: twice the farthest rendered depth. A map that renders nothing, or nothing
    within ``depth_max``, gives ``{"vertices": 0}`` and a warning, no file.

    The mesh is the map's own surface, consistent across views, rather than the
    noisier per-frame stereo depth; pixels the map covers with alpha < 0.5 are left out.
    Connected components of fewer than ``min_component`` triangles (floaters) are dropped
    (:func:`~t2m.qa.mesh.drop_small_components`); the summary counts them.
    """
    from t2m.geometry.scale import mesh_scale
    from t2m.qa.mesh import TSDFFusion, drop_small_components, mesh_summary, write_mesh

    def view(T_w_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = mapper.render(T_w_c)
        return np.where(r["alpha"] > 0.5, r["depth"], 0.0).astype(np.float32), np.clip(r["rgb"], 0, 1)

    # the scale of an `auto` voxel and of an unknown range: the map's depth at up to 8 of the poses
    probe = [view(T_w_c_rect[i])[0] for i in np.unique(np.linspace(0, len(T_w_c_rect) - 1, 8).astype(int))] \
        if len(T_w_c_rect) else []
    if not any((d > 0).any() for d in probe):
        log.warning("the map renders no depth at the processed poses; %s not written", path)
        return {"vertices": 0}
    voxel, trunc = mesh_scale(voxel, trunc, np.concatenate([d.ravel() for d in probe]))
    if depth_max is None or depth_max == AUTO:
        depth_max = 2.0 * max(float(d.max()) for d in probe)
    fusion = TSDFFusion(mapper.K, mapper.width, mapper.height, voxel=voxel, sdf_trunc=trunc,
                        depth_max=float(depth_max))
    from tqdm import tqdm

    for T_w_c in tqdm(T_w_c_rect, desc="t2m export: mesh (TSDF)", unit="pose", disable=not progress):
        d, rgb = view(T_w_c)
        fusion.integrate(d, rgb, T_w_c)
    mesh = fusion.extract_mesh()
    if len(mesh.vertices) == 0:
        log.warning("TSDF fusion gave an empty mesh; %s not written", path)
        return {"vertices": 0}
    mesh, floaters = drop_small_components(mesh, min_component)
    log.debug("mesh: %d components, %d below %d triangles dropped (%d triangles)", floaters["components"],
              floaters["components_removed"], min_component, floaters["triangles_removed"])
    write_mesh(path, mesh)
    return {**mesh_summary(mesh), **floaters, "min_component_triangles": int(min_component)}


def export_map(mapper: Any, out_dir: str | Path, T_w_c_rect: list[np.ndarray], cfg: Config,
               ply: bool = True, mesh: bool = True, pointcloud: bool = True, progress: bool = False) -> dict[str, Any]:
    """``gaussians.ply``, ``mesh.ply`` and ``pointcloud.ply`` + ``qa.json`` of a map into ``out_dir``.

    ``progress``: a tqdm bar over the poses the mesh fusion renders.
    """
    from t2m.imageops import sh_to_rgb
    from t2m.qa.pointcloud import pointcloud_qa, write_pointcloud_qa

    out_dir = Path(out_dir)
    out: dict[str, Any] = {}
    g = mapper.gaussian_arrays()  # the deformed state, once for the PLY and the point cloud
    if ply:
        out["gaussians"] = export_gaussians(g, out_dir / "gaussians.ply", cfg.run.sh_degree)
    n = len(g["means"])
    if n < 4:
        log.warning("the map has %d Gaussians: no mesh or point cloud written", n)
        return out
    if mesh:
        out["mesh"] = export_mesh(mapper, out_dir / "mesh.ply", T_w_c_rect, cfg.run.mesh_voxel, cfg.run.mesh_trunc,
                                  cfg.run.mesh_min_component, depth_max=cfg.depth.max_depth, progress=progress)
    if pointcloud:
        cam = T_w_c_rect[0][:3, 3] if len(T_w_c_rect) else None
        cloud, qa = pointcloud_qa(g["means"].astype(np.float64), np.clip(sh_to_rgb(g["f_dc"]), 0, 1),
                                  camera_location=cam)
        if "mesh" in out:
            qa["mesh"] = out["mesh"]  # the floaters dropped from mesh.ply, with its bounding box
        write_pointcloud_qa(out_dir, cloud, qa)
        out["pointcloud"] = qa
    return out


#: A metric monocular map with less than this fraction of its valid pixels inside the depth range is refused:
#: almost everything would be dropped (a unit or PNG scale off by 10x, inverse maps passed as metric).
MIN_METRIC_IN_RANGE = 0.05


def check_metric_maps(front: Any, frame: int) -> None:
    """Refuse monocular metric maps whose first map lies (almost) all outside the depth range.

    The range is the one the front end keeps (``depth.min_depth..max_depth``, after
    ``monocular.depth_scale``); other front ends (stereo, relative maps) pass.

    Raises:
        InputError: naming the map, the fraction inside, its median and the range.
    """
    maps = getattr(front, "estimator", None)
    if getattr(maps, "depth_range", None) is None or not hasattr(maps, "maps"):
        return
    check_metric_range(maps.maps, frame, maps.depth_range, maps.metric_scale)


def check_metric_config(config: Config, frame: int = 0) -> None:
    """:func:`check_metric_maps` from a configuration alone (``t2m odometry``, before its front end is built).

    The monocular front end's range: the endoscope constants of ``auto`` (``t2m.geometry.scale.concrete``).
    """
    from t2m.geometry.scale import concrete
    from t2m.io.depth import DepthFolder

    mc = config.monocular
    if not (mc.enabled and mc.depth_kind == "metric" and str(mc.depth_dir).strip()):
        return
    c = concrete(config)
    check_metric_range(DepthFolder(mc.depth_dir, kind=mc.depth_kind, png_scale=mc.png_scale), frame,
                       (c.depth.min_depth, c.depth.max_depth), mc.depth_scale if mc.depth_scale > 0 else 1.0)


def check_metric_range(maps: Any, frame: int, depth_range: tuple[float, float], metric_scale: float) -> None:
    """The map of ``frame`` (``maps.read``, ``maps.path``) has >= :data:`MIN_METRIC_IN_RANGE` of it in range."""
    raw = maps.read(frame)
    z = raw[raw > 0].astype(np.float64) * float(metric_scale)
    lo, hi = depth_range
    inside = float(np.mean((z >= lo) & (z <= hi))) if z.size else 0.0
    if inside < MIN_METRIC_IN_RANGE:
        raise InputError(f"{maps.path(frame)}: {100 * inside:.1f} % of the map lies within depth.min_depth.."
                         f"max_depth ({lo:g}..{hi:g} m; median {float(np.median(z)) if z.size else 0:.4g} m): "
                         "the maps' unit (--depth-scale, --depth-png-scale) or kind (--depth-kind relative / "
                         "inverse-relative)?")


def _overlapping_input(root: Path, found: list[str], inputs: dict[str, Any]) -> tuple[str, Path, Path] | None:
    """The first input (option, path) at or under one of the outputs ``found`` in ``root``, with that output."""
    import os

    for option, value in inputs.items():
        if value is None or not str(value).strip():
            continue
        spots = {os.path.abspath(value), os.path.realpath(value)}
        for name in found:
            out = root / name
            # a symlinked output is unlinked, not emptied: only the link itself is at risk
            targets = {os.path.abspath(out)} | (set() if out.is_symlink() else {os.path.realpath(out)})
            if any(p == t or p.startswith(t.rstrip(os.sep) + os.sep) for p in spots for t in targets):
                return option, Path(value), out
    return None


def check_fresh_workspace(root: str | Path, overwrite: bool, inputs: dict[str, Any] | None = None,
                          outputs: tuple[str, ...] = RUN_OUTPUTS) -> None:
    """The fresh-workspace rule of every stage that starts a workspace (``t2m run``, ``odometry``, ``rectify``).

    A workspace holding any of ``outputs`` is refused unless ``overwrite``, which deletes them. An input
    of the run (``inputs``: option -> path, e.g. ``{"--depth-dir": "WS/depth"}``) at or under one of
    them is refused in both cases, naming it, before anything is deleted: the run would delete or
    overwrite what it is about to read. Call it holding the workspace lock.

    Raises:
        InputError: the workspace holds outputs (no ``overwrite``), an interrupted run's checkpoint
            (no ``overwrite``), an input lies inside an output, or an output cannot be removed.
    """
    import shutil

    root = Path(root)
    found = [name for name in outputs if (root / name).exists() or (root / name).is_symlink()]
    if not found:
        return
    clash = _overlapping_input(root, found, inputs or {})
    if clash is not None:
        option, value, out = clash
        fate = "--overwrite would delete it" if overwrite else "the run writes its own outputs there"
        raise InputError(f"{value}: the input of {option} lies inside {out}, a workspace output ({fate}); "
                         "move it out of the workspace or use another --out")
    if not overwrite:
        ckpt = root / CHECKPOINT
        if ckpt.is_file() and "exports" not in _quiet_metrics(root):  # no final export: interrupted
            raise InputError(f"{root}: holds an interrupted run ({ckpt}); pass --resume to continue it, "
                             "or --overwrite to delete it and start afresh")
        shown = ", ".join(found[:4]) + (", ..." if len(found) > 4 else "")
        raise InputError(f"{root}: already holds the outputs of a run ({shown}); pass --overwrite to "
                         "replace them, or use a fresh --out folder")
    for name in found:
        p = root / name
        try:
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
        except OSError as exc:
            raise InputError(f"{p}: cannot remove it to overwrite the workspace ({exc.strerror or exc})") from None
    log.info("%s: --overwrite: removed the earlier run's %s", root, ", ".join(found))


def load_checkpoint(ws: str | Path) -> dict[str, Any]:
    """The state saved in ``WS/checkpoint/state.pt`` (InputError when missing or unreadable)."""
    import torch

    path = Path(ws) / CHECKPOINT
    if not path.is_file():
        raise InputError(f"{path}: no checkpoint (written by `t2m run` every run.checkpoint_every frames "
                         "and at the end)")
    try:
        state = torch.load(io.BytesIO(path.read_bytes()), weights_only=False)
    except Exception as exc:  # a foreign or damaged file
        raise InputError(f"{path}: unreadable checkpoint ({exc.__class__.__name__})") from None
    if not isinstance(state, dict) or state.get("version") not in READABLE_VERSIONS:
        raise InputError(f"{path}: not a t2m checkpoint of version {'/'.join(map(str, READABLE_VERSIONS))}")
    return state


def _quiet_metrics(ws: Path) -> dict[str, Any]:
    """``WS/metrics.json``, or {} when it is missing or unreadable (only to word a message)."""
    from t2m.io.metrics import read_metrics

    try:
        return read_metrics(ws)
    except InputError:
        return {}
