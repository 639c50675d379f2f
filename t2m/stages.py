"""Each stage alone, over a workspace: the Python API behind ``t2m rectify | depth | track | gate |
odometry | map | export``.

``t2m run`` (:class:`t2m.pipeline.Pipeline`) does the stages online, frame by frame; these
functions run one stage over a whole sequence, reading what earlier stages left in the
workspace (DESIGN.md, Workspace) and writing its own files there. They share the pieces of
the online loop: :class:`t2m.chain.FrontEnd` (the front-end chain) and
:class:`t2m.pipeline.MappingStage` (the mapper and its renders). Each returns a summary dict
that its CLI module prints.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from t2m.config import AUTO, Config, save_config
from t2m.errors import InputError
from t2m.imageops import to_uint8
from t2m.pipeline import FrameRecord, MappingStage, export_map, load_checkpoint, summarise

log = logging.getLogger(__name__)


def rectify_sequence(data: str | Path, ws: str | Path, config: Config,
                     size: tuple[int, int] | None = None) -> dict[str, Any]:
    """``t2m rectify``: rectify a sequence once, record it (WS/rectification.json, config.yaml).

    Returns the rectifier's ``summary()`` plus ``frames``, ``offset`` (the vertical offset
    of SIFT matches on frame 0, :func:`~t2m.frontend.rectify.vertical_offset`) and ``record``
    (the path written).
    """
    from t2m.frontend.rectify import RectifiedSource, StereoRectifier, vertical_offset
    from t2m.chain import auto_image_mask
    from t2m.io.rectification import write_image_mask, write_rectification
    from t2m.io.sources import open_sequence
    from t2m.io.workspace import Workspace

    ws = Workspace(ws)
    with open_sequence(data, size=size) as source:
        rect = StereoRectifier(source.calibration, alpha=config.rectify.alpha)
        rectified = RectifiedSource(source, rect)
        border = auto_image_mask(rectified, config)
        rectified.set_image_mask(None if border is None else border.valid)
        frame = rectified.frame(0)
        offset = vertical_offset(frame.left, frame.right, frame.mask)
        record = write_rectification(ws, rect, source=Path(data).resolve())
        write_image_mask(ws, rectified.image_mask)
        save_config(config, ws.path("config.yaml"))
        n = len(source)
    return {**rect.summary(), "frames": n, "offset": offset, "record": record}


def depth_workspace(ws: str | Path, config: Config, precomputed: str | Path | None = None,
                    progress: bool = False) -> dict[str, Any]:
    """``t2m depth``: a depth map per frame of a rectified workspace into WS/depth/.

    ``precomputed``: a folder of the user's own maps (:class:`~t2m.io.depth.DepthFolder`)
    instead of SGBM. Returns ``coverage`` (per frame: the fraction of usable pixels with
    depth), ``empty`` (frames with none) and ``seconds`` (per frame).
    """
    from tqdm import tqdm

    from t2m.chain import resolve_config
    from t2m.frontend.depth import make_estimator
    from t2m.io.depth import DepthFolder, write_workspace_depth
    from t2m.io.rectification import open_rectified
    from t2m.io.workspace import Workspace

    ws = Workspace(ws)
    coverage, empty, seconds = [], [], []
    with open_rectified(ws) as source:
        if source.fB is None and precomputed is None:
            raise InputError(f"{ws.root}: a monocular workspace (no right view for stereo depth): its depth comes "
                             "from `t2m odometry DATA --monocular --depth-dir DIR`, or pass --precomputed DIR")
        maps = DepthFolder(precomputed) if precomputed is not None else None
        config, _ = resolve_config(source, config)  # the auto depth range for this rig
        estimator = make_estimator(config.depth, source.fB, maps, width=source.size[0])
        for frame in tqdm(source, total=len(source), desc="depth", unit="frame", disable=not progress, leave=False):
            t0 = time.perf_counter()
            result = estimator.estimate_frame(frame)
            seconds.append(time.perf_counter() - t0)
            write_workspace_depth(ws.root, frame.index, result.depth)
            usable = frame.mask if frame.mask is not None else np.ones(result.valid.shape, bool)
            n_usable = int(usable.sum())
            coverage.append(float((result.valid & usable).sum() / n_usable) if n_usable else 0.0)
            if not result.valid.any():
                empty.append(frame.index)
                log.warning("frame %d: depth invalid everywhere (written as zeros; later stages skip it)", frame.index)
    save_config(config, ws.path("config.yaml"))
    return {"coverage": coverage, "empty": empty, "seconds": seconds,
            "min_depth": config.depth.min_depth, "max_depth": config.depth.max_depth}


def track_workspace(ws: str | Path, config: Config, progress: bool = False) -> dict[str, Any]:
    """``t2m track``: LK tracks over a rectified workspace into WS/tracks.npz (lifted where WS/depth/ exists).

    Returns ``frames``, ``pairs`` (correspondences per frame) and ``lifted`` (frames lifted with depth).
    """
    from tqdm import tqdm

    from t2m.frontend.odometry import lift_pixels
    from t2m.frontend.tracking import LKTracker, TrackLog
    from t2m.io.depth import read_workspace_depth, workspace_depth_path
    from t2m.io.rectification import open_rectified
    from t2m.io.tracks import write_tracks
    from t2m.io.workspace import Workspace

    ws = Workspace(ws)
    tracker = LKTracker(config.tracking)
    recorder = TrackLog()
    frames, lifted, n_pairs = [], 0, []
    with open_rectified(ws) as source:
        for frame in tqdm(source, total=len(source), desc="track", unit="frame", disable=not progress):
            corr = tracker.step(frame.index, frame.left, frame.mask)
            n_pairs.append(len(corr))
            ids, uv, conf = tracker.live()
            P = None
            if workspace_depth_path(ws.root, frame.index).is_file():
                P = lift_pixels(uv, read_workspace_depth(ws.root, frame.index), source.K, config.align)
                lifted += 1
            recorder.add(frame.index, ids, uv, conf, P)
            frames.append(frame.index)
        K = source.K
    write_tracks(ws.path("tracks.npz"), recorder.arrays(), K)
    return {"frames": frames, "pairs": n_pairs, "lifted": lifted}


def gate_workspace(ws: str | Path, config: Config) -> list[Any]:
    """``t2m gate``: the motion gate of every frame from WS/tracks.npz into WS/gate.csv; returns the GateResults.

    The ``rigid`` mode fits the tracks' lifted points (``obs_P_c``: tracks.npz from
    ``t2m odometry``, or ``t2m track`` after ``t2m depth``); frames without them are
    gated on the 2D flow (``reason`` ``*_2d``).
    """
    from t2m.frontend.gate import MotionGate, TissueReturn, judge_return
    from t2m.io.gate import write_gate_csv
    from t2m.io.tracks import consecutive_lifted_pairs, read_tracks

    ws = Path(ws)
    data = read_tracks(ws / "tracks.npz")
    if "K" not in data:
        raise InputError(f"{ws / 'tracks.npz'}: no intrinsics K (written by an older t2m?): run `t2m track WS` again")
    if config.align.threshold == AUTO:  # derived from the rig and the first frame's lifted tracks' depth
        from t2m.geometry.scale import resolve_scale
        from t2m.io.rectification import load_rectifier

        rect = load_rectifier(ws)
        z = data["obs_P_c"][data["obs_frame"] == data["frames"][0], 2] if len(data["frames"]) else np.zeros(0)
        with np.errstate(divide="ignore", invalid="ignore"):
            config, _ = resolve_scale(config, rect.fB, rect.size[0], np.where(z > 0, rect.fB / z, 0.0))
    gate = MotionGate(config.gate, config.align, data["K"], seed=config.odometry.seed)
    # tissue excursions that return (the odometry's rule; its held frames aside, the same decisions)
    returns = TissueReturn(config.gate, float(np.asarray(data["K"])[0, 0]))
    # the live tracks of every frame, for the displacement from the rest frame (as the odometry measures it)
    obs = data["obs_frame"]
    live = {int(f): (data["obs_track"][obs == f], data["obs_points"][obs == f]) for f in np.unique(obs)}
    if len(data["frames"]):
        returns.update(int(data["frames"][0]), False, *live.get(int(data["frames"][0]), ([], [])), float("nan"))
    results = []
    for _, f, q0, q1, w, P0, P1 in consecutive_lifted_pairs(data):
        g = gate.decide(q0, q1, w, P0, P1, frame=f)
        ids, uv = live.get(int(f), (np.zeros(0, int), np.zeros((0, 2))))
        judge_return(returns, gate, g, ids, uv)
        results.append(g)
        returned = set(returns.update(int(f), g.gate, ids, uv, g.return_px, g.nonrigid))
        for r in results if returned else []:
            if r.frame in returned:
                r.gate, r.reason = False, "returned"
    write_gate_csv(ws / "gate.csv", results)
    return results


def run_odometry(data: str | Path, ws: str | Path, config: Config, prior: str | Path | None = None,
                 size: tuple[int, int] | None = None, save_depth: bool = True, progress: bool = False,
                 **plugins: Any) -> dict[str, Any]:
    """``t2m odometry``: the front end alone over a whole sequence, into a workspace.

    Writes WS/odometry.tum (raw left camera), gate.csv, tracks.npz, posegraph.g2o,
    depth/ (unless ``save_depth`` is False), rectification.json and config.yaml.
    ``plugins``: ``estimator`` / ``tracker`` for :class:`~t2m.chain.FrontEnd`.

    Returns:
        ``frames``, ``statuses`` (count per status), ``use_gate``, ``prior`` (bool),
        ``ms_median`` (per stage: depth, track, gate, align, graph; over the frames where
        the stage ran).
    """
    from tqdm import tqdm

    from t2m.chain import FrontEnd
    from t2m.io.g2o import write_g2o
    from t2m.io.gate import write_gate_csv
    from t2m.io.rectification import write_image_mask, write_rectification
    from t2m.io.tracks import write_tracks
    from t2m.io.trajectory import read_pose_prior, save_trajectory
    from t2m.io.depth import write_workspace_depth
    from t2m.io.workspace import Workspace

    ws = Workspace(ws)
    save = (lambda t, d: write_workspace_depth(ws.root, t, d)) if save_depth else None
    with FrontEnd.open(data, config, size=size, **plugins) as fe:
        priors = read_pose_prior(prior, range(len(fe)), len(fe)) if prior else {}
        if hasattr(fe, "check_frames"):  # monocular: every frame has a depth map, the first one reads
            fe.check_frames(list(range(len(fe))))
        write_rectification(ws, fe.rectifier, source=Path(data).resolve())
        write_image_mask(ws, fe.image_mask)
        config = fe.cfg  # the resolved configuration (auto depth range / thresholds for this rig)
        save_config(config, ws.path("config.yaml"))
        bar = tqdm(total=len(fe), desc="odometry", unit="frame", disable=not progress)
        depth_s = []
        for t in range(len(fe)):
            step = fe.step(t, priors.get(t), on_depth=save)
            depth_s.append(step.seconds["depth"])
            bar.update(1)
            if step.result.gate is not None:
                g = step.result.gate
                bar.set_postfix_str(f"σθ={g.sigma_theta:.2f} gate={int(g.gate)} {step.result.status}")
        bar.close()
        save_trajectory(ws.path("odometry.tum"), fe.trajectory("raw"))
        coverage, low = fe.coverage_summary()
        if low:
            log.warning("%s", low)
        from t2m.frontend.odometry import held_summary

        held, held_warning = held_summary(fe.odometry.results)
        if held_warning:
            log.warning("%s", held_warning)
    odo = fe.odometry
    write_gate_csv(ws.path("gate.csv"), [r.gate for r in odo.results if r.gate is not None])
    write_tracks(ws.path("tracks.npz"), odo.tracks.arrays(), fe.K)
    write_g2o(ws.path("posegraph.g2o"), odo.graph)
    fits = None
    if hasattr(odo, "fits"):  # monocular: the per-frame affine map of the depth
        from t2m.frontend.monodepth import fit_summary
        from t2m.io.monocular import DEPTH_FITS_FILE, write_depth_fits

        write_depth_fits(ws.path(DEPTH_FITS_FILE), odo.fits)
        fits = fit_summary(odo.fits)
    statuses = [str(r.status) for r in odo.results]
    ms = {"depth": 1e3 * float(np.median(depth_s))}
    ms.update({k: 1e3 * float(np.median([r.seconds[k] for r in odo.results if k in r.seconds] or [0.0]))
               for k in ("track", "gate", "align", "graph")})
    return {"frames": len(odo.results), "statuses": {s: statuses.count(s) for s in dict.fromkeys(statuses)},
            "use_gate": odo.use_gate, "prior": bool(priors), "ms_median": ms, "depth_coverage": coverage,
            "held": held,
            **({"depth_fits": fits} if fits is not None else {})}


def _workspace_gates(path: Path) -> dict[int, tuple[float, bool]]:
    """``{frame: (sigma_theta, gate)}`` of WS/gate.csv (empty, with a warning, when missing)."""
    from t2m.io.gate import read_gate_csv

    if not path.is_file():
        log.warning("%s not found: the gate is taken as closed on every frame (pose never refined)", path)
        return {}
    return {f: (s, bool(g)) for f, s, g in read_gate_csv(path)}


def map_workspace(ws: str | Path, config: Config, frames: int | None = None, progress: bool = False
                  ) -> dict[str, Any]:
    """``t2m map``: the mapper over what ``t2m odometry`` left in a workspace.

    Reads the recorded rectification, WS/depth/, WS/odometry.tum (pose init), WS/gate.csv
    (g_t) and WS/tracks.npz (correspondences); writes WS/trajectory.tum (refined, raw left
    camera), WS/renders/ and WS/mapping.json (``frames``: the records of ``t2m run`` plus the
    mapper's counts and losses; ``summary``: :func:`summarise` plus the pose-refined count,
    the statuses and the ablation flags). Each frame goes through :class:`MappingStage`, as in
    ``t2m run``. Returns the summary.
    """
    import json

    from tqdm import tqdm

    from t2m.io.depth import read_workspace_depth
    from t2m.io.rectification import open_rectified
    from t2m.io.tracks import consecutive_pairs, read_tracks
    from t2m.io.trajectory import load_trajectory, save_trajectory
    from t2m.io.workspace import Workspace, atomic_write_text
    from t2m.geometry.trajectory import Trajectory

    ws = Workspace(ws)
    odo_path = ws.path("odometry.tum")
    if not odo_path.is_file():
        raise InputError(f"{odo_path}: not found: run `t2m odometry DATA --out {ws.root}` first")
    odo = load_trajectory(odo_path)
    if frames is not None:
        odo = odo.head(frames)
    gates = _workspace_gates(ws.path("gate.csv"))
    pairs = {}
    if ws.path("tracks.npz").is_file():
        pairs = {f: (q0, q1, w) for _, f, q0, q1, w in consecutive_pairs(read_tracks(ws.path("tracks.npz")))}
    else:
        log.warning("%s not found: no track-anchored deformation init and no L_trk", ws.path("tracks.npz"))

    records, rows, refined = [], [], {}
    with open_rectified(ws.root) as source:
        rect = source.rectifier
        stage = MappingStage(ws, source.K, source.size, config)
        init = odo.to("rect", rect.T_rect_raw)
        bar = tqdm(total=len(init), desc="map", unit="frame", disable=not progress)
        for t, T_init in zip(init.frames.tolist(), init.T_w_c):
            if not 0 <= t < len(source):
                raise InputError(f"{odo_path}: frame {t} is outside the sequence (0..{len(source) - 1})")
            depth = read_workspace_depth(ws.root, t, "depth not found: rerun `t2m odometry` without --no-depth-files")
            sigma, gate = gates.get(t, (float("nan"), False))
            m = stage.process(t, source.frame(t), depth, T_init, gate, pairs.get(t))
            refined[t] = m.T_w_c
            rec = FrameRecord(frame=t, status=m.status, gate=int(gate), sigma_theta=float(sigma), psnr=float(m.psnr),
                              n_gaussians=m.n_gaussians, pose_optimised=m.pose_optimised,
                              seconds={"mapping": m.seconds}, iterations=m.iterations)
            records.append(rec)
            rows.append({**rec.as_dict(), "n_anchors": m.n_anchors, "n_added": m.n_added, "n_pruned": m.n_pruned,
                         "losses": m.losses})
            bar.update(1)
            bar.set_postfix_str(f"PSNR {m.psnr:.1f} N {m.n_gaussians}")
        bar.close()
        save_trajectory(ws.path("trajectory.tum"), Trajectory.from_poses(refined, "rect").to("raw", rect.T_rect_raw))
    mc = config.mapping
    summary = {**summarise(records), "pose_refined_frames": int(sum(r.pose_optimised for r in records)),
               "statuses": {s: sum(r.status == s for r in records) for s in dict.fromkeys(r.status for r in records)},
               "ablation": {"no_pose_opt": mc.no_pose_opt, "no_gating": mc.no_gating,
                            "no_deformation": mc.no_deformation}}
    atomic_write_text(ws.path("mapping.json"), json.dumps({"summary": summary, "frames": rows}, indent=1,
                                                          default=float) + "\n")
    return summary


def restore_mapper(ws: str | Path, config: Config) -> tuple[Any, dict[str, Any]]:
    """(mapper, checkpoint state) of a run, restored from ``WS/checkpoint/state.pt``."""
    from t2m.mapping.mapper import Mapper

    state = load_checkpoint(ws)
    m = state["mapper"]
    mapper = Mapper(np.asarray(m["K"]), int(m["width"]), int(m["height"]), config)
    mapper.load_state_dict(m)
    return mapper, state


def _check_frame_recorded(mapper: Any, frame: int, ws: Path) -> None:
    """InputError naming the checkpoint when ``frame``'s deformation was not recorded."""
    if mapper.history is None:
        raise InputError(f"{ws / 'checkpoint/state.pt'}: no per-frame deformation recorded "
                         "(the run had mapping.record_deformation off)")
    if int(frame) not in mapper.history.frames:
        have = sorted(mapper.history.frames)
        raise InputError(f"--frame {frame}: not a mapped frame of {ws} (mapped: {len(have)} frames, "
                         f"{have[0] if have else '-'}..{have[-1] if have else '-'})")


def export_workspace(ws: str | Path, config: Config, out: str | Path | None = None, ply: bool = True,
                     mesh: bool = True, pointcloud: bool = True, colmap: bool = False,
                     colmap_text: bool = False, frame: int | None = None,
                     data: str | Path | None = None, progress: bool = False) -> dict[str, Any]:
    """``t2m export``: restore a run's map from its checkpoint and export it into ``out`` (default WS).

    Only the poses of WS/trajectory.tum up to the checkpoint's last frame are used (the ones
    the checkpointed map has seen). ``colmap``: a COLMAP model of the rectified left frames
    and their refined poses under ``out/colmap`` (``sparse/0``, ``images/``, and ``masks/``
    when the sequence has tool masks or a partial rectified region); ``colmap_text`` adds the
    ``.txt`` model beside the ``.bin`` one. ``config.run.sh_degree`` sets the PLY's SH degree.
    ``frame``: only ``gaussians_NNNNNN.ply``, the map as at that mapped frame (the Gaussians
    added up to it, deformed as then). ``data``: the sequence's new place when it moved.
    Returns what :func:`export_map` returns, plus ``colmap`` and ``last_frame`` (with
    ``frame``: ``gaussians``, ``path``, ``frame``, ``last_frame``).
    """
    from t2m.io.rectification import open_rectified
    from t2m.io.colmap import write_colmap_masks, write_colmap_model
    from t2m.io.trajectory import load_trajectory
    from t2m.io.workspace import Workspace, atomic_write_image, deferred_renames
    from t2m.imageops import sh_to_rgb
    from t2m.pipeline import export_gaussians

    ws = Path(ws)
    out = Workspace(ws if out is None else out)
    mapper, state = restore_mapper(ws, config)
    if frame is not None:
        _check_frame_recorded(mapper, frame, ws)
        path = out.path(f"gaussians_{int(frame):06d}.ply")
        n = export_gaussians(mapper.gaussian_arrays(int(frame)), path)
        return {"gaussians": n, "path": str(path), "frame": int(frame), "last_frame": int(state["last_frame"])}
    if not (ws / "trajectory.tum").is_file():
        raise InputError(f"{ws / 'trajectory.tum'}: not found (written by `t2m run`)")
    traj = load_trajectory(ws / "trajectory.tum")
    traj = traj.head(int(np.searchsorted(traj.frames, int(state["last_frame"]), side="right")))
    with open_rectified(ws, data) as source, deferred_renames():  # all the exports replace the earlier ones, or none
        T_rect = list(traj.to("rect", source.rectifier.T_rect_raw).T_w_c)
        done = export_map(mapper, out.root, T_rect, config, ply=ply, mesh=mesh, pointcloud=pointcloud,
                          progress=progress)
        if colmap:
            names, masks = [], []
            for f in traj.frames.tolist():
                fr = source.frame(f)
                name = f"{f:06d}.png"
                atomic_write_image(out.path("colmap", "images", name), to_uint8(fr.left, "half_even"))
                names.append(name)
                masks.append(fr.mask)
            if any(m is not None for m in masks):  # trainers want a mask for every image or none
                full = np.ones((mapper.height, mapper.width), bool)
                write_colmap_masks(out.path("colmap", "masks"), names, [full if m is None else m for m in masks])
            g = mapper.gaussian_arrays()
            write_colmap_model(out.path("colmap", "sparse", "0"), mapper.K, mapper.width, mapper.height,
                               np.stack(T_rect), names, g["means"].astype(np.float64),
                               np.clip(sh_to_rgb(g["f_dc"]), 0, 1), text=colmap_text)
            done["colmap"] = {"images": len(names), "points": int(len(g["means"])),
                              "masks": int(sum(m is not None for m in masks))}
    done["last_frame"] = int(state["last_frame"])
    return done


def _render_pose(ws: Path, frame: int, pose: str | Path | None, T_rect_raw: np.ndarray) -> np.ndarray:
    """The rectified camera-to-world pose to render ``frame`` at: ``pose``'s, else the run's refined one.

    ``pose``: a TUM / KITTI file of raw-left-camera poses (as trajectory.tum); its pose with
    timestamp ``frame`` if it has one, else its only pose.
    """
    from t2m.io.trajectory import load_trajectory, read_trajectory

    if pose is not None:
        stamps, T = read_trajectory(pose)
        hit = np.flatnonzero(np.abs(stamps - frame) < 1e-6)
        if len(hit) == 0 and len(T) != 1:
            raise InputError(f"--pose {pose}: no pose with timestamp {frame} (and more than one pose)")
        T_raw = T[hit[0]] if len(hit) else T[0]
        return T_raw @ np.linalg.inv(T_rect_raw)
    path = ws / "trajectory.tum"
    if not path.is_file():
        raise InputError(f"{path}: not found (written by `t2m run`); give --pose FILE")
    traj = load_trajectory(path)
    if frame not in set(traj.frames.tolist()):
        raise InputError(f"{path}: has no pose of frame {frame}; give --pose FILE")
    return traj.to("rect", T_rect_raw).pose(frame)


def render_workspace(ws: str | Path, config: Config, frames: list[int] | None = None, pose: str | Path | None = None,
                     out: str | Path | None = None, video: str | Path | None = None,
                     data: str | Path | None = None, progress: bool = False,
                     depth_png: bool = False) -> dict[str, Any]:
    """``t2m render``: the checkpointed map rendered as it was at mapped frames (colour, depth, a video).

    Each frame T of ``frames`` (None: every mapped frame) is rendered with the Gaussians added
    up to T, deformed with the anchor state recorded after T, at T's refined pose (or
    ``pose``'s) into ``out`` (default WS/render): ``NNNNNN.png`` (colour) and
    ``depth/NNNNNN.npy`` (float32 m, 0 = nothing rendered; ``depth_png``: also ``depth/NNNNNN.png``,
    16-bit millimetres). ``video``: a ``.webm`` (VP9) or ``.mp4`` with the rectified input on the
    left and the render on the right, one frame per rendered T.

    Returns ``frames`` (rendered), ``out``, ``video`` (path or None), ``last_frame``.
    """
    from tqdm import tqdm

    from t2m.imageops import to_uint8
    from t2m.io.rectification import load_rectifier, open_rectified
    from t2m.io.video import VideoWriter
    from t2m.io.workspace import Workspace, atomic_save_npy, atomic_write_image

    ws = Path(ws)
    mapper, state = restore_mapper(ws, config)
    if frames is None:
        if mapper.history is None:
            _check_frame_recorded(mapper, 0, ws)
        frames = sorted(mapper.history.frames)
    for t in frames:
        _check_frame_recorded(mapper, t, ws)
    dest = Workspace(ws / "render" if out is None else out)
    T_rect_raw = load_rectifier(ws).T_rect_raw
    writer = source = None
    done = False
    try:
        if video is not None:
            source = open_rectified(ws, data)
            writer = VideoWriter(video, fps=float(getattr(source.source, "fps", 0.0) or 10.0))
        for t in tqdm(frames, desc="render", unit="frame", disable=not progress):
            r = mapper.render(_render_pose(ws, t, pose, T_rect_raw), frame=t)
            rgb = to_uint8(np.clip(r["rgb"], 0, 1))
            atomic_write_image(dest.frame_path("", t, "png"), rgb)
            atomic_save_npy(dest.frame_path("depth", t, "npy"), r["depth"].astype(np.float32))
            if depth_png:
                from t2m.io.depth import depth_to_png

                atomic_write_image(dest.frame_path("depth", t, "png"), depth_to_png(r["depth"]))
            if writer is not None:
                writer.write(np.concatenate([to_uint8(source.frame(t).left, "half_even"), rgb], axis=1))
        done = True
    finally:
        if writer is not None:
            writer.close(keep=done)
        if source is not None:
            source.close()
    return {"frames": list(frames), "out": str(dest.root), "video": None if video is None else str(video),
            "last_frame": int(state["last_frame"])}
