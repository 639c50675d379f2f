"""``t2m eval``: trajectory and image metrics of a workspace against ground truth (the work behind the CLI).

What is compared:

- **Estimate**: ``WS/trajectory.tum`` (refined poses), or ``WS/odometry.tum``
  when there is no refined trajectory; camera-to-world of the raw left camera
  (the camera ``groundtruth.txt`` describes), timestamps = frame indices.
- **Ground truth**: a sequence folder (its ``groundtruth.txt`` through
  :func:`t2m.io.sources.open_sequence`, timestamps = frame indices) or a
  trajectory file (TUM / KITTI) given directly.
- **Association**: each estimated pose takes the ground-truth pose with the
  nearest timestamp within ``max_diff`` (default 0.01, as evo); unmatched
  estimates are dropped and counted.

A monocular workspace (``rectification.json`` ``"camera": "monocular"``) also gets the ATE
after a Sim(3) alignment and its scale (evo ``ape -as``; ``docs/monocular.md``).

Figures (:func:`t2m.eval.trajectory_metrics.trajectory_errors`, which agrees
with evo to 1e-9): ATE RMSE after SE(3) Umeyama alignment (evo ``ape -a``),
without alignment (evo ``ape``), after aligning the first poses (evo ``ape
--align_origin``; this equals the public Track2Map code's ``ate_m``, which
expresses both trajectories relative to their first frame), RPE translation
and rotation RMSE at ``delta`` frames (evo ``rpe --delta 1 --delta_unit f``).

Images: every ``WS/renders/NNNNNN.png`` against the rectified left frame
NNNNNN of the workspace's sequence (:func:`t2m.io.rectification.open_rectified`)
over its tissue mask (the rectified tool mask AND the valid region; all pixels
without one): PSNR and SSIM (:mod:`t2m.eval.image_metrics`) per frame, and
their means over frames. Without renders (or without ``WS/rectification.json``)
the image metrics are skipped with a note.

Depth: ``WS/renders/depth/*.npy`` against the ground-truth depth of the
sequence (``gt/depth/``) or else the stereo depth (``WS/depth/``): RMSE, abs-rel
and δ < 1.25 over tissue (:mod:`t2m.eval.depth_metrics`); skipped with a note
without rendered depth.

A workspace whose data moved since the run reads it from ``data`` (``--data``,
or ``$T2M_DATA``; :func:`t2m.io.rectification.resolve_source`).

Results are merged into ``WS/metrics.json`` under the key ``"eval"``
(:func:`t2m.io.metrics.merge_metrics`); keys that other stages wrote are kept.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import Any

import numpy as np

from t2m.errors import InputError
from t2m.eval.trajectory_metrics import ate_sim3, trajectory_errors

log = logging.getLogger(__name__)

#: Largest |t_est - t_gt| for two poses to be associated (evo's default max_diff).
MAX_DIFF = 0.01
_RENDER_RE = re.compile(r"^(\d+)\.png$")


def estimate_path(ws: str | Path) -> Path:
    """``WS/trajectory.tum``, else ``WS/odometry.tum``; an InputError naming both when neither exists."""
    ws = Path(ws)
    for name in ("trajectory.tum", "odometry.tum"):
        if (ws / name).is_file():
            return ws / name
    raise InputError(f"{ws}: no trajectory.tum or odometry.tum: run `t2m run` or `t2m odometry` first")


def load_ground_truth(gt: str | Path) -> tuple[np.ndarray, np.ndarray, str]:
    """(timestamps (N,), T_w_c (N, 4, 4), description) of a sequence folder or a trajectory file.

    Raises:
        InputError: the path does not exist, or the sequence has no ``groundtruth.txt``.
    """
    from t2m.io.trajectory import read_trajectory

    from t2m.io.groundtruth import is_scared_frame_data, read_scared_poses

    gt = Path(gt)
    if is_scared_frame_data(gt):
        stamps, T = read_scared_poses(gt)
        return stamps, T, f"{gt} (SCARED frame_data)"
    if gt.is_file() and gt.suffix.lower() not in (".mp4", ".avi", ".mkv", ".mov"):
        stamps, T = read_trajectory(gt)
        return stamps, T, str(gt)
    if not gt.exists():
        raise InputError(f"--gt {gt}: not found (expected a sequence folder or a TUM / KITTI file)")
    from t2m.errors import SequenceError
    from t2m.io.sources import open_sequence

    try:
        seq = open_sequence(gt)
    except SequenceError:  # a monocular sequence (a left/ folder, a plain video)
        from t2m.io.monocular import open_mono_sequence

        seq = open_mono_sequence(gt)
    with seq:
        poses = seq.poses
        source = "poses_bounds.npy" if getattr(seq, "layout", "") == "endonerf" else "groundtruth.txt"
    if poses is None:
        raise InputError(f"--gt {gt}: the sequence has no groundtruth.txt")
    return np.arange(len(poses), dtype=np.float64), poses, f"{gt} ({source})"


def associate(
    stamps_est: np.ndarray, stamps_gt: np.ndarray, max_diff: float = MAX_DIFF
) -> tuple[np.ndarray, np.ndarray]:
    """Indices (i_est, i_gt) of nearest-timestamp matches within ``max_diff``, each ground-truth pose used once."""
    order = np.argsort(stamps_gt, kind="stable")
    sg = stamps_gt[order]
    i_est, i_gt, used = [], [], set()
    for i, t in enumerate(stamps_est):
        k = int(np.searchsorted(sg, t))
        cand = [j for j in (k - 1, k) if 0 <= j < len(sg)]
        if not cand:
            continue
        j = min(cand, key=lambda c: abs(sg[c] - t))
        if abs(sg[j] - t) <= max_diff and j not in used:
            used.add(j)
            i_est.append(i)
            i_gt.append(int(order[j]))
    return np.array(i_est, dtype=int), np.array(i_gt, dtype=int)


def align_origin(T_w_c_est: np.ndarray, T_w_c_gt: np.ndarray) -> np.ndarray:
    """The estimate moved so its first pose equals the ground truth's (evo ``align_origin``)."""
    return T_w_c_gt[0] @ np.linalg.inv(T_w_c_est[0]) @ T_w_c_est


def trajectory_report(T_w_c_est: np.ndarray, T_w_c_gt: np.ndarray, delta: int = 1,
                      sim3: bool = False) -> dict[str, Any]:
    """ATE (SE(3)-aligned, unaligned, origin-aligned) and RPE in mm / degrees of associated poses.

    ``sim3``: also the ATE after a Sim(3) alignment and its scale (``ate_rmse_sim3_mm``,
    ``sim3_scale``; a monocular run, whose scale is unobservable).
    """
    err = trajectory_errors(T_w_c_est, T_w_c_gt, delta=delta, align=True)
    origin = trajectory_errors(align_origin(T_w_c_est, T_w_c_gt), T_w_c_gt, delta=delta, align=False)
    out = err.as_dict(mm_deg=True)
    out["ate_rmse_origin_mm"] = 1e3 * origin.ate_rmse_unaligned
    out["rpe_delta_frames"] = int(delta)
    if sim3:
        s3 = ate_sim3(T_w_c_est, T_w_c_gt)
        out["ate_rmse_sim3_mm"], out["sim3_scale"] = 1e3 * s3.rmse, s3.scale
    return out


def is_monocular_workspace(ws: str | Path) -> bool:
    """Whether ``WS/rectification.json`` records a monocular run (False without a readable record)."""
    from t2m.io.rectification import is_monocular, read_rectification

    if not (Path(ws) / "rectification.json").is_file():
        return False
    try:
        return is_monocular(read_rectification(ws))
    except InputError:
        return False


def image_report(ws: str | Path, data: str | Path | None = None, progress: bool = False) -> dict[str, Any]:
    """PSNR / SSIM of ``WS/renders/*.png`` against the rectified left frames (see the module docstring).

    Returns:
        ``{"frames": [{"frame", "psnr_db", "ssim", "tissue_fraction"}], "psnr_mean_db", "ssim_mean", "n"}``,
        or ``{"skipped": reason}``.
    """
    from t2m.eval.image_metrics import masked_psnr, masked_ssim
    from t2m.io.sources import read_image_rgb

    ws = Path(ws)
    renders = sorted((int(m.group(1)), p) for p in (ws / "renders").glob("*.png")
                     if (m := _RENDER_RE.match(p.name))) if (ws / "renders").is_dir() else []
    if not renders:
        return {"skipped": f"no renders in {ws / 'renders'}"}
    if not (ws / "rectification.json").is_file():
        return {"skipped": f"{ws / 'rectification.json'} not found: the rendered frames' sequence is unknown"}
    from t2m.io.rectification import open_rectified

    from tqdm import tqdm

    rows = []
    with open_rectified(ws, data) as src:
        n_frames = len(src)
        for index, path in tqdm(renders, desc="t2m eval: PSNR / SSIM", unit="frame", disable=not progress):
            if index >= n_frames:
                raise InputError(f"{path}: frame {index} is beyond the sequence's {n_frames} frames")
            frame = src.frame(index)
            pred = read_image_rgb(path)
            if pred.shape != frame.left.shape:
                raise InputError(f"{path}: render is {pred.shape[1]}x{pred.shape[0]}, the rectified frame "
                                 f"{frame.left.shape[1]}x{frame.left.shape[0]}")
            mask = frame.mask
            if mask is not None and not mask.any():
                log.warning("frame %d: no tissue pixels, left out of the image metrics", index)
                continue
            rows.append({"frame": index, "psnr_db": masked_psnr(pred, frame.left, mask),
                         "ssim": masked_ssim(pred, frame.left, mask),
                         "tissue_fraction": 1.0 if mask is None else float(mask.mean())})
    if not rows:
        return {"skipped": "no render has tissue pixels"}
    psnr = np.array([r["psnr_db"] for r in rows])
    finite = psnr[np.isfinite(psnr)]
    return {"frames": rows, "n": len(rows),
            "psnr_mean_db": float(finite.mean()) if len(finite) else float("inf"),
            "ssim_mean": float(np.mean([r["ssim"] for r in rows]))}


def evaluate_workspace(ws: str | Path, gt: str | Path | None, delta: int = 1, max_diff: float = MAX_DIFF,
                       images: bool = True, depth: bool = True, data: str | Path | None = None,
                       gt_depth: Any = None, progress: bool = False) -> dict[str, Any]:
    """Trajectory and image metrics of a workspace (see the module docstring).

    Args:
        ws: the workspace folder.
        gt: a sequence folder with ``groundtruth.txt``, a TUM / KITTI file or a SCARED ``frame_data``
            folder; None: no trajectory metrics (``gt_depth`` only).
        delta: RPE frame offset.
        max_diff: association tolerance on timestamps (frame indices here).
        images: False skips PSNR / SSIM.
        depth: False skips the depth metrics.
        data: the sequence's new place when it moved since the run.
        gt_depth: a :class:`t2m.io.groundtruth.GTDepthFolder` of ground-truth depth (``--gt-depth``), or None.
        progress: tqdm bars over the frames the image and depth metrics read.

    Returns:
        JSON-ready dict: ``estimate``, ``ground_truth`` (paths), ``matched``,
        ``unmatched``, ``trajectory`` (:func:`trajectory_report`), ``images``
        (:func:`image_report`), ``depth`` (:func:`t2m.eval.depth_metrics.depth_report`).

    Raises:
        InputError: a missing workspace / estimate / ground truth, fewer than
            two associated poses.
    """
    from t2m.io.trajectory import read_tum

    ws = Path(ws)
    if not ws.is_dir():
        raise InputError(f"{ws}: workspace not found")
    est_path = estimate_path(ws)
    out: dict[str, Any] = {"estimate": str(est_path), "monocular": is_monocular_workspace(ws)}
    if gt is not None:
        stamps_est, T_est = read_tum(est_path)
        stamps_gt, T_gt, gt_desc = load_ground_truth(gt)
        i_est, i_gt = associate(stamps_est, stamps_gt, max_diff)
        if len(i_est) < 2:
            raise InputError(f"{est_path}: only {len(i_est)} of its {len(T_est)} poses match a ground-truth "
                             f"timestamp of {gt_desc} within {max_diff}; need at least 2")
        out.update({"ground_truth": gt_desc, "matched": int(len(i_est)), "unmatched": int(len(T_est) - len(i_est))})
        out["trajectory"] = trajectory_report(T_est[i_est], T_gt[i_gt], delta=delta, sim3=out["monocular"])
        out["per_frame"] = per_frame_errors(stamps_est[i_est], T_est[i_est], T_gt[i_gt], out["monocular"])
    else:
        out["trajectory"] = {"skipped": "no --gt"}
    sources = pose_sources(ws)
    if sources is not None:
        out["pose_sources"] = sources
    from t2m.eval.depth_metrics import depth_report

    out["images"] = image_report(ws, data, progress=progress) if images else {"skipped": "not requested"}
    out["depth"] = depth_report(ws, gt, data, gt_depth=gt_depth, median_scale=out["monocular"],
                                progress=progress) if depth else {"skipped": "not requested"}
    return out


def pose_sources(ws: Path) -> dict[str, int] | None:
    """``{status: frames}`` of WS/gate.csv's ``status`` column (where each pose came from); None without it."""
    from t2m.frontend.odometry import STATUSES
    from t2m.io.gate import read_gate_table

    path = Path(ws) / "gate.csv"
    if not path.is_file():
        return None
    rows = read_gate_table(path)
    codes = [int(r["status"]) for r in rows if "status" in r and int(r["status"]) >= 0]
    if not codes:
        return None
    names = [str(STATUSES[c]) if c < len(STATUSES) else f"status {c}" for c in codes]
    return {n: names.count(n) for n in dict.fromkeys(names)}


def _sources_lines(sources: dict[str, int] | None) -> list[str]:
    if not sources:
        return []
    from t2m.frontend.odometry import HELD_WARN_FRACTION, UNMEASURED

    n = sum(sources.values())
    unmeasured = sum(k for s, k in sources.items() if s in UNMEASURED)
    lines = ["pose sources  " + ", ".join(f"{s} {k}" for s, k in sources.items())]
    if unmeasured > HELD_WARN_FRACTION * n:
        lines.append(f"WARNING       {unmeasured} of {n} frames held or lost: their poses were not measured, "
                     "the figures above include them")
    return lines


def per_frame_errors(stamps: np.ndarray, T_est: np.ndarray, T_gt: np.ndarray, sim3: bool) -> dict[str, list]:
    """The aligned position error per associated frame (m): ``frames``, ``ate_m``, and the aligned
    estimated and ground-truth positions ``xyz_est`` / ``xyz_gt`` (for the summary figure).

    Alignment: SE(3) Umeyama (Sim(3) for a monocular run), as the ATE.
    """
    from t2m.errors import DegenerateError
    from t2m.geometry.align import umeyama

    P_est, P_gt = T_est[:, :3, 3], T_gt[:, :3, 3]
    try:
        T = umeyama(P_est, P_gt, with_scale=sim3).T_dst_src  # T[:3, :3] = s R
    except DegenerateError:  # a fixed camera: nothing to align (as trajectory_errors)
        T = np.eye(4)
    aligned = P_est @ T[:3, :3].T + T[:3, 3]
    return {"frames": stamps.astype(int).tolist(), "ate_m": np.linalg.norm(aligned - P_gt, axis=1).tolist(),
            "xyz_est": aligned.tolist(), "xyz_gt": P_gt.tolist()}


def format_table(report: dict[str, Any]) -> str:
    """The printed table of :func:`evaluate_workspace`'s result."""
    t = report["trajectory"]
    if "skipped" in t:
        lines = [f"estimate      {report['estimate']}", "", f"{'metric':<34}{'value':>12}",
                 f"{'ATE / RPE':<34}{'skipped':>12}  ({t['skipped']})"]
        return "\n".join(lines + _image_depth_lines(report))
    d = t["rpe_delta_frames"]
    lines = [f"estimate      {report['estimate']}  "
             f"({report['matched']} poses matched, {report['unmatched']} unmatched)",
             f"ground truth  {report['ground_truth']}",
             "",
             f"{'metric':<34}{'value':>12}",
             f"{'ATE RMSE, SE(3)-aligned [mm]':<34}{t['ate_rmse_mm']:>12.4f}",
             f"{'ATE RMSE, unaligned [mm]':<34}{t['ate_rmse_unaligned_mm']:>12.4f}",
             f"{'ATE RMSE, first pose aligned [mm]':<34}{t['ate_rmse_origin_mm']:>12.4f}",
             *([f"{'ATE RMSE, Sim(3)-aligned [mm]':<34}{t['ate_rmse_sim3_mm']:>12.4f}",
                f"{'  Sim(3) scale (gt / estimate)':<34}{t['sim3_scale']:>12.4f}"] if "ate_rmse_sim3_mm" in t else []),
             f"{f'RPE trans RMSE, {d} frame [mm]':<34}{t['rpe_trans_rmse_mm']:>12.4f}",
             f"{f'RPE rot RMSE, {d} frame [deg]':<34}{t['rpe_rot_rmse_deg']:>12.4f}"]
    lines[2:2] = _sources_lines(report.get("pose_sources"))
    return "\n".join(lines + _image_depth_lines(report))


def _image_depth_lines(report: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    im = report.get("images", {})
    if "skipped" in im:
        lines.append(f"{'PSNR / SSIM':<34}{'skipped':>12}  ({im['skipped']})")
    else:
        lines += [f"{'PSNR mean over tissue [dB]':<34}{im['psnr_mean_db']:>12.3f}",
                  f"{'SSIM mean over tissue':<34}{im['ssim_mean']:>12.4f}",
                  f"{'frames with renders':<34}{im['n']:>12d}"]
    dp = report.get("depth", {})
    if "skipped" in dp:
        lines.append(f"{'depth error':<34}{'skipped':>12}  ({dp['skipped']})")
    elif dp:
        lines += [f"depth against {dp['reference']}" + (" (median-scaled per frame)" if dp.get("median_scaled")
                                                        else ""),
                  f"{'depth RMSE over tissue [mm]':<34}{dp['rmse_mm_mean']:>12.4f}",
                  f"{'depth abs-rel':<34}{dp['abs_rel_mean']:>12.4f}",
                  f"{'depth delta < 1.25':<34}{dp['delta_1_25_mean']:>12.4f}",
                  f"{'frames with rendered depth':<34}{dp['n']:>12d}"]
    return lines
