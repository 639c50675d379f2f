"""``t2m report WS``: one self-contained HTML page of a run (``WS/report.html``).

The page needs no network to open: its style sheet is inline and every figure
is a PNG inside the file (a ``data:`` URI), so it can be mailed, archived beside
the workspace or opened on a machine without t2m. It holds, in this order:

- **run**: the command line(s) from ``WS/run.log``, the workspace, the sequence
  and the resolved configuration (``WS/config.yaml``);
- **summary**: frames, gate, Gaussians, PSNR (``metrics.json`` ``summary``) and,
  when ground truth is known, ATE / RPE (:func:`t2m.eval.evaluate.trajectory_report`);
- figures (``<figure data-figure=NAME>``, :data:`FIGURES`): ``trajectory`` (camera
  centres, SE(3)-aligned to the ground truth when there is one), ``ate`` (the
  aligned position error per frame), ``image`` (PSNR, sharpness = gradient-energy
  ratio render / input on tissue, depth error of the rendered depth per frame),
  ``strips`` (input | render | depth of the best and the worst frames by PSNR),
  ``gate`` (σθ with τ or the rigid gate's flows, the open gate shaded, held frames
  marked), ``posegraph`` (the graph's vertices and edges by kind, the factors' χ²
  per frame), ``timings`` (seconds per stage and frame, and their medians);
- **warnings**: held frames by reason, the Gaussian cap reached, failed
  alignments, and the warning / error lines of ``WS/run.log``.

A part whose inputs are missing (no ground truth, no renders, no pose graph) is
kept in the page as a figure with a note that says what is missing and which
command writes it, so the page's layout is the same for every run.
Everything is read with the readers of ``t2m/io``; the report writes only its
own file.
"""

from __future__ import annotations

import base64
import html
import io
import logging
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from t2m.errors import InputError, T2MError

log = logging.getLogger(__name__)

__all__ = ["FIGURES", "RunData", "collect_run", "build_report", "write_report", "REPORT_FILE"]

#: Default file name of the page in a workspace.
REPORT_FILE = "report.html"
#: The figures of the page, in order (each a ``<figure data-figure=NAME>``).
FIGURES = ("trajectory", "ate", "image", "strips", "gate", "posegraph", "timings")
#: How many frames the best / worst strips show each.
STRIP_FRAMES = 2
#: Resolution of the page's figures, dots per inch.
DPI = 90
#: JPEG quality of the strips' images (0-100).
JPEG_QUALITY = 90
#: Most run.log warning lines listed (the rest are counted).
MAX_LOG_LINES = 60

_COMMAND_RE = re.compile(r"^\S+ D t2m\.runlog: (.+?) \(t2m [^,]+, Python [^)]+\)$")
_LOG_RE = re.compile(r"^(\S+) ([WE]) (\S+): (.*)$")
_RENDER_RE = re.compile(r"^(\d+)\.png$")


@dataclass
class RunData:
    """What the page shows, read from a workspace (None / empty where the workspace lacks it)."""

    ws: Path
    config_text: str | None = None
    config: Any = None
    commands: list[str] = field(default_factory=list)
    source: str | None = None
    size: tuple[int, int] | None = None  # the rectified (processing) size, (w, h)
    metrics: dict[str, Any] = field(default_factory=dict)
    records: list[dict[str, Any]] = field(default_factory=list)
    frames: np.ndarray | None = None  # (N,) frames of the refined trajectory
    T_w_c: np.ndarray | None = None  # (N, 4, 4) refined raw-left-camera poses
    odometry: tuple[np.ndarray, np.ndarray] | None = None  # front-end (frames, T_w_c)
    gt: np.ndarray | None = None  # (M, 4, 4) ground truth indexed by frame
    gt_note: str = ""
    gate_rows: list[tuple[int, float, int]] = field(default_factory=list)
    gate_table: list[dict[str, Any]] | None = None  # every column of gate.csv (the rigid gate's statistics)
    renders: dict[int, Path] = field(default_factory=dict)
    sharpness: dict[int, float] = field(default_factory=dict)
    inputs: dict[int, np.ndarray] = field(default_factory=dict)  # rectified left views of the strip frames
    masks: dict[int, np.ndarray | None] = field(default_factory=dict)
    depth: dict[str, Any] = field(default_factory=dict)  # :func:`t2m.eval.depth_metrics.depth_report`
    graph: Any = None
    log_lines: list[tuple[str, str, str, str]] = field(default_factory=list)  # (time, level, logger, message)
    notes: dict[str, str] = field(default_factory=dict)  # part -> what is missing


def _read_text(path: Path) -> str | None:
    try:
        return path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None


def _read_log(data: RunData) -> None:
    text = _read_text(data.ws / "run.log")
    if text is None:
        data.notes["log"] = f"{data.ws / 'run.log'} not found"
        return
    for line in text.splitlines():
        m = _COMMAND_RE.match(line)
        if m:
            data.commands.append(m.group(1))
            continue
        m = _LOG_RE.match(line)
        if m and not m.group(3).startswith("t2m.runlog"):
            data.log_lines.append((m.group(1), m.group(2), m.group(3), m.group(4)))
        elif m and m.group(2) == "E":
            data.log_lines.append((m.group(1), m.group(2), "t2m", m.group(4)))


def _read_config(data: RunData) -> None:
    from t2m.config import load_config

    path = data.ws / "config.yaml"
    data.config_text = _read_text(path)
    try:
        data.config = load_config(path if path.is_file() else None)
    except T2MError as exc:
        data.notes["config"] = str(exc)
        data.config = load_config(None)


def _read_trajectories(data: RunData) -> None:
    from t2m.io.trajectory import load_trajectory

    for name in ("trajectory.tum", "odometry.tum"):
        path = data.ws / name
        if not path.is_file():
            continue
        try:
            traj = load_trajectory(path)
        except T2MError as exc:
            data.notes.setdefault("trajectory", str(exc))
            continue
        if name == "trajectory.tum":
            data.frames, data.T_w_c = traj.frames, traj.T_w_c
        else:
            data.odometry = (traj.frames, traj.T_w_c)
    if data.T_w_c is None and data.odometry is not None:
        data.frames, data.T_w_c = data.odometry
        data.notes["trajectory"] = "no trajectory.tum (refined poses): the front end's odometry.tum is shown"
    elif data.T_w_c is None:
        data.notes["trajectory"] = f"no trajectory.tum nor odometry.tum in {data.ws} (written by `t2m run`)"


def _read_ground_truth(data: RunData, gt: str | Path | None, source: Path | None) -> None:
    from t2m.eval.evaluate import load_ground_truth

    where = gt if gt is not None else source
    if where is None:
        data.gt_note = "no ground truth: the sequence is unknown (no rectification.json); pass --gt"
        return
    try:
        stamps, T, desc = load_ground_truth(where)
    except T2MError as exc:
        data.gt_note = f"no ground truth ({exc})"
        return
    idx = np.rint(stamps).astype(int)
    if len(idx) == 0 or idx.min() < 0 or np.any(np.abs(stamps - idx) > 1e-6):
        data.gt_note = f"ground truth {desc}: its timestamps are not frame indices; not shown"
        return
    full = np.full((idx.max() + 1, 4, 4), np.nan)
    full[idx] = T
    data.gt, data.gt_note = full, f"ground truth: {desc}"


def _read_images(data: RunData, source_ok: bool, data_dir: str | Path | None) -> None:
    """Renders, per-frame sharpness against the rectified inputs, and the strip frames' inputs."""
    folder = data.ws / "renders"
    if folder.is_dir():
        data.renders = {int(m.group(1)): p for p in folder.glob("*.png") if (m := _RENDER_RE.match(p.name))}
    if not data.renders:
        data.notes["renders"] = f"no renders in {folder} (written by `t2m run` / `t2m map`)"
        return
    if not source_ok:
        data.notes["inputs"] = "the input frames cannot be read (sequence not found): no sharpness, no inputs"
        return
    from t2m.eval.image_metrics import gradient_energy_ratio
    from t2m.io.rectification import open_rectified
    from t2m.io.sources import read_image_rgb

    strip = set(_strip_frames(data))
    try:
        with open_rectified(data.ws, data_dir) as src:
            for t in sorted(data.renders):
                if t >= len(src):
                    continue
                frame = src.frame(t)
                pred = read_image_rgb(data.renders[t])
                if pred.shape != frame.left.shape or (frame.mask is not None and not frame.mask.any()):
                    continue
                data.sharpness[t] = gradient_energy_ratio(pred, frame.left, frame.mask)
                if t in strip:
                    data.inputs[t], data.masks[t] = frame.left, frame.mask
    except T2MError as exc:
        data.notes["inputs"] = f"the input frames cannot be read ({exc})"


def _read_depth(data: RunData, gt: str | Path | None, data_dir: str | Path | None) -> None:
    ev = data.metrics.get("eval") if isinstance(data.metrics.get("eval"), dict) else {}
    if isinstance(ev.get("depth"), dict) and ev["depth"].get("frames"):
        data.depth = ev["depth"]
        return
    from t2m.eval.depth_metrics import depth_report

    try:
        data.depth = depth_report(data.ws, gt, data_dir)
    except T2MError as exc:
        data.depth = {"skipped": str(exc)}


def _read_graph(data: RunData) -> None:
    from t2m.io.g2o import read_g2o

    path = data.ws / "posegraph.g2o"
    if not path.is_file():
        data.notes["posegraph"] = f"{path} not found (written at the end of `t2m run`, by `t2m odometry`)"
        return
    try:
        data.graph = read_g2o(path)
    except T2MError as exc:
        data.notes["posegraph"] = str(exc)


def _strip_frames(data: RunData) -> list[int]:
    """The best then the worst frames by PSNR among those with a render (each list best / worst first)."""
    scored = [(r["psnr"], r["frame"]) for r in data.records
              if r.get("frame") in data.renders and np.isfinite(r.get("psnr", np.nan))]
    scored.sort(key=lambda s: (-s[0], s[1]))
    k = min(STRIP_FRAMES, len(scored) // 2) if len(scored) > 1 else len(scored)
    best = [f for _, f in scored[:k]]
    worst = [f for _, f in scored[::-1] if f not in best][:k]
    return best + worst


def collect_run(ws: str | Path, gt: str | Path | None = None, data: str | Path | None = None) -> RunData:
    """Read everything the page shows from workspace ``ws``.

    Args:
        ws: the workspace of ``t2m run``.
        gt: ground truth (a sequence folder or a TUM / KITTI file); default the
            ``groundtruth.txt`` of the sequence the run read, when it has one.
        data: the sequence's new place when it moved since the run.

    Raises:
        InputError: ``ws`` is not a folder, or it holds no ``metrics.json`` (no run has
            written into it yet) or an unreadable one.
    """
    from t2m.io.metrics import read_frame_records, read_metrics

    root = Path(ws)
    if not root.is_dir():
        raise InputError(f"{root}: workspace not found: run `t2m run DATA --out {root}` first")
    out = RunData(ws=root)
    out.metrics = read_metrics(root)
    out.records = read_frame_records(root)
    _read_config(out)
    _read_log(out)
    _read_trajectories(out)
    source = None
    if (root / "rectification.json").is_file():
        from t2m.io.rectification import resolve_source

        from t2m.io.rectification import load_rectifier

        try:
            out.size = tuple(int(v) for v in load_rectifier(root).size)
            source = resolve_source(root, data)[0]
            out.source = str(source)
        except T2MError as exc:
            out.notes["source"] = str(exc)
    _read_ground_truth(out, gt, source)
    if (root / "gate.csv").is_file():
        from t2m.io.gate import read_gate_csv, read_gate_table

        try:
            out.gate_rows = read_gate_csv(root / "gate.csv")
            out.gate_table = read_gate_table(root / "gate.csv")
        except T2MError as exc:
            out.notes["gate"] = str(exc)
    else:
        out.notes["gate"] = f"{root / 'gate.csv'} not found"
    _read_images(out, source is not None, data)
    _read_depth(out, gt, data)
    _read_graph(out)
    return out


# ---------------------------------------------------------------------------------------------- figures


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    _plt().close(fig)
    return buf.getvalue()


def _aligned(data: RunData) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(frames, aligned estimated centres (N, 3), ground-truth centres (N, 3)) of the frames with both."""
    if data.gt is None or data.T_w_c is None:
        return None
    from t2m.eval.trajectory_metrics import trajectory_errors

    ok = (data.frames < len(data.gt))
    ok[ok] = np.isfinite(data.gt[data.frames[ok]]).all(axis=(1, 2))
    if ok.sum() < 2:
        return None
    f, est, gt = data.frames[ok], data.T_w_c[ok], data.gt[data.frames[ok]]
    A = trajectory_errors(est, gt).T_gt_est
    return f, est[:, :3, 3] @ A[:3, :3].T + A[:3, 3], gt[:, :3, 3]


def _principal_axes(points: np.ndarray) -> np.ndarray:
    """(3, 2) the two directions of largest spread of ``points`` (N, 3): the plane the plot shows."""
    c = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(c if len(c) > 1 else np.eye(3), full_matrices=False)
    return vt[:2].T


def fig_trajectory(data: RunData) -> bytes:
    """Camera centres on their plane of largest spread (mm), estimate vs ground truth."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    al = _aligned(data)
    if al is not None:
        f, est, gt = al
        label = "t2m (SE(3)-aligned to GT)"
    else:
        f, est, gt = data.frames, data.T_w_c[:, :3, 3], None
        label = "t2m (refined)"
    P = _principal_axes(np.vstack([est] + ([gt] if gt is not None else [])))
    origin = (gt if gt is not None else est)[0]
    xy = 1e3 * (est - origin) @ P
    axes[0].plot(xy[:, 0], xy[:, 1], ".-", color="tab:blue", ms=3, label=label)
    if gt is not None:
        g = 1e3 * (gt - origin) @ P
        axes[0].plot(g[:, 0], g[:, 1], "--", color="k", lw=1, label="ground truth")
    axes[0].plot(xy[:1, 0], xy[:1, 1], "o", color="tab:green", label=f"frame {int(f[0])}")
    axes[0].set_xlabel("principal axis 1 (mm)")
    axes[0].set_ylabel("principal axis 2 (mm)")
    axes[0].set_aspect("equal", adjustable="datalim")
    axes[0].legend(fontsize=8)
    colours = ("tab:red", "tab:green", "tab:blue")
    for k, name in enumerate("xyz"):
        axes[1].plot(f, 1e3 * est[:, k], color=colours[k], label=f"{name}")
        if gt is not None:
            axes[1].plot(f, 1e3 * gt[:, k], color=colours[k], ls="--", lw=1)
    axes[1].set_xlabel("frame")
    axes[1].set_ylabel("camera position (mm)" + (", dashed: GT" if gt is not None else ""))
    axes[1].legend(fontsize=8, ncol=3)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return _png(fig)


def fig_ate(data: RunData) -> bytes:
    """The SE(3)-aligned position error per frame (mm), with its RMSE."""
    f, est, gt = _aligned(data)
    err = 1e3 * np.linalg.norm(est - gt, axis=1)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(10, 2.8))
    ax.plot(f, err, ".-", color="tab:red", ms=3)
    rmse = float(np.sqrt(np.mean(err ** 2)))
    ax.axhline(rmse, color="k", ls="--", lw=0.8, label=f"ATE RMSE {rmse:.3f} mm")
    ax.set_xlabel("frame")
    ax.set_ylabel("position error (mm)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _png(fig)


def fig_image(data: RunData) -> bytes:
    """PSNR, sharpness and the rendered depth's error per frame (the panels that have data)."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(10, 6.5), sharex=True)
    fr = np.array([r["frame"] for r in data.records])
    psnr = np.array([r.get("psnr", np.nan) for r in data.records], float)
    hold = np.array([r.get("psnr_holdout", np.nan) for r in data.records], float)
    axes[0].plot(fr, psnr, ".-", color="tab:purple", ms=3, label="mapped frames")
    if np.isfinite(hold).any():
        axes[0].plot(fr, hold, "s", color="tab:orange", ms=4, label="held-out frames")
    axes[0].set_ylabel("PSNR on tissue (dB)")
    axes[0].legend(fontsize=8)
    if data.sharpness:
        s = sorted(data.sharpness.items())
        axes[1].plot([k for k, _ in s], [v for _, v in s], ".-", color="tab:brown", ms=3)
        axes[1].axhline(1.0, color="k", ls=":", lw=0.8)
    else:
        axes[1].text(0.5, 0.5, data.notes.get("inputs", data.notes.get("renders", "no sharpness")), ha="center",
                     va="center", transform=axes[1].transAxes, fontsize=8)
    axes[1].set_ylabel("sharpness\n(render / input)")
    rows = data.depth.get("frames") or []
    if rows:
        axes[2].plot([r["frame"] for r in rows], [r["rmse_mm"] for r in rows], ".-", color="tab:cyan", ms=3)
        axes[2].set_title(f"against {data.depth.get('reference', '?')}", fontsize=8, loc="left")
    else:
        axes[2].text(0.5, 0.5, data.depth.get("skipped", "no rendered depth"), ha="center", va="center",
                     transform=axes[2].transAxes, fontsize=8, wrap=True)
    axes[2].set_ylabel("depth RMSE (mm)")
    axes[2].set_xlabel("frame")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return _png(fig)


def _held(data: RunData) -> dict[int, str]:
    """frame -> front-end status of the frames whose pose was not measured (``held_no_tracks``, ``lost``, ...)."""
    front = {int(r["frame"]): str(r.get("status", "")).split("/")[0] for r in data.records}
    from t2m.frontend.odometry import UNMEASURED

    return {f: s for f, s in front.items() if s in UNMEASURED}


def fig_gate(data: RunData) -> bytes:
    """The gate's statistics per frame (σθ with τ; the rigid gate's flows and threshold), open shaded, held marked."""
    from t2m.frontend.graph_report import _gate_panel

    plt = _plt()
    fig, ax = plt.subplots(figsize=(10, 3))
    _gate_panel(ax, data.gate_rows, float(data.config.gate.tau), data.gate_table)
    held = _held(data)
    if held:
        ax.vlines(sorted(held), 0, 1, transform=ax.get_xaxis_transform(), color="tab:red", lw=1.5,
                  label=f"pose held ({len(held)})")
        ax.legend(fontsize=8, loc="upper right")
    frames = [r["frame"] for r in data.records] or [r[0] for r in data.gate_rows]
    ax.set_xlim(min(frames) - 0.5, max(frames) + 0.5)
    ax.set_xlabel("frame")
    fig.tight_layout()
    return _png(fig)


def _depth_image(depth: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8 of a depth map (turbo colour map over its 2-98 % range; black = no depth)."""
    import cv2

    d = np.asarray(depth, np.float32)
    valid = np.isfinite(d) & (d > 0)
    out = np.zeros(shape + (3,), np.uint8)
    if valid.any():
        lo, hi = np.percentile(d[valid], [2, 98])
        u = np.clip((d - lo) / max(hi - lo, 1e-9), 0, 1)
        bgr = cv2.applyColorMap((255 * u).astype(np.uint8), cv2.COLORMAP_TURBO)
        out = np.where(valid[..., None], bgr[..., ::-1], 0).astype(np.uint8)
    return out


def _strip_depth(data: RunData, t: int) -> tuple[np.ndarray | None, str]:
    from t2m.io.depth import read_depth_map, read_workspace_depth, render_depth_path, workspace_depth_path

    try:
        if render_depth_path(data.ws, t).is_file():
            return read_depth_map(render_depth_path(data.ws, t)), "rendered depth"
        if workspace_depth_path(data.ws, t).is_file():
            return read_workspace_depth(data.ws, t), "stereo depth (no rendered depth saved)"
    except T2MError:
        pass
    return None, "no depth"


def _jpeg_uri(image: np.ndarray) -> str:
    import cv2

    from t2m.imageops import to_uint8

    img = image if image.dtype == np.uint8 else to_uint8(np.clip(image, 0, 1))
    ok, enc = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ValueError(f"OpenCV could not encode an image of shape {img.shape}")
    return "data:image/jpeg;base64," + base64.b64encode(enc.tobytes()).decode("ascii")


def fig_strips(data: RunData) -> str:
    """input | render | depth of the best and the worst frames by PSNR, a row each, at full resolution (HTML)."""
    from t2m.io.sources import read_image_rgb

    frames = _strip_frames(data)
    psnr = {r["frame"]: r["psnr"] for r in data.records}
    k = min(STRIP_FRAMES, len(frames) // 2) if len(frames) > 1 else len(frames)
    rows = []
    for row, t in enumerate(frames):
        render = read_image_rgb(data.renders[t])
        depth, what = _strip_depth(data, t)
        inp = data.inputs.get(t)
        tiles = [(inp, "input (rectified)" if inp is not None else "input not readable"), (render, "render"),
                 (None if depth is None else _depth_image(depth, render.shape[:2]), what)]
        cells = "".join(f'<td><img class=tile alt="{_e(title)}" src="{_jpeg_uri(0 * render if img is None else img)}">'
                        f"<br><span class=muted>{_e(title)}</span></td>" for img, title in tiles)
        tag = "best" if row < k else "worst"
        rows.append(f"<tr><th>frame {t}<br>{tag}<br>{_fmt(psnr.get(t), '.2f')} dB</th>{cells}</tr>")
    return f"<table class=strips>{''.join(rows)}</table>"


def _edge_segments(graph: Any, P: np.ndarray, origin: np.ndarray) -> dict[str, list[np.ndarray]]:
    segs: dict[str, list[np.ndarray]] = {}
    for kind, i, j, *_ in graph.edges:
        if i in graph.poses and j in graph.poses:
            a = 1e3 * (graph.poses[i][:3, 3] - origin) @ P
            b = 1e3 * (graph.poses[j][:3, 3] - origin) @ P
            segs.setdefault(kind, []).append(np.stack([a, b]))
    return segs


def fig_posegraph(data: RunData) -> bytes:
    """The pose graph: vertices and edges by kind on the plane of largest spread; χ² of the factors per frame."""
    from matplotlib.collections import LineCollection

    from t2m.frontend.graph_report import factor_residuals

    g = data.graph
    keys = sorted(g.poses)
    C = np.stack([g.poses[k][:3, 3] for k in keys])
    P, origin = _principal_axes(C), C[0]
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), gridspec_kw={"width_ratios": [1, 1.3]})
    styles = {"odometry": ("0.45", 1.0), "static": ("tab:green", 2.0), "between": ("tab:blue", 1.0)}
    for kind, segs in _edge_segments(g, P, origin).items():
        colour, lw = styles.get(kind, ("tab:blue", 1.0))
        axes[0].add_collection(LineCollection(segs, colors=colour, linewidths=lw, label=f"{kind} ({len(segs)})"))
    xy = 1e3 * (C - origin) @ P
    axes[0].plot(xy[:, 0], xy[:, 1], "o", ms=2.5, color="k", label=f"poses ({len(keys)})")
    prior_frames = sorted({i for _, i, *_ in g.priors if i in g.poses})
    if prior_frames:
        pp = 1e3 * (np.stack([g.poses[i][:3, 3] for i in prior_frames]) - origin) @ P
        axes[0].plot(pp[:, 0], pp[:, 1], "*", ms=8, color="tab:orange", label=f"priors ({len(prior_frames)})")
    axes[0].autoscale()
    axes[0].set_aspect("equal", adjustable="datalim")
    axes[0].set_xlabel("principal axis 1 (mm)")
    axes[0].set_ylabel("principal axis 2 (mm)")
    axes[0].legend(fontsize=7)
    res = factor_residuals(g)
    for kind, marker in (("odometry", "."), ("static", "s"), ("prior", "*"), ("anchor", "^"), ("between", "x")):
        rs = [r for r in res if r.kind == kind]
        if rs:
            axes[1].semilogy([r.frames[-1] for r in rs], [max(r.chi2, 1e-12) for r in rs], marker, ms=4,
                             label=kind, color=styles.get(kind, ("tab:orange", 1))[0])
    axes[1].set_xlabel("frame (factor's last)")
    axes[1].set_ylabel("χ² (before the robust kernel)")
    axes[1].legend(fontsize=7)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return _png(fig)


def _stage_seconds(data: RunData) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    stages = sorted({k for r in data.records for k in (r.get("seconds") or {}) if k != "total"})
    fr = np.array([r["frame"] for r in data.records])
    return fr, {k: np.array([(r.get("seconds") or {}).get(k, 0.0) for r in data.records], float) for k in stages}


def fig_timings(data: RunData) -> bytes:
    """Seconds per frame by stage (stacked), and each stage's median."""
    fr, per = _stage_seconds(data)
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.2), gridspec_kw={"width_ratios": [2.2, 1]})
    if per:
        axes[0].stackplot(fr, *per.values(), labels=list(per), step="mid", alpha=0.85)
        axes[0].legend(fontsize=7, ncol=2, loc="upper right")
        total = np.sum(list(per.values()), axis=0)
        if len(total) > 2 and total[0] > 3 * np.percentile(total[1:], 99):  # the first frame's long initial mapping
            axes[0].set_ylim(0, 1.5 * float(np.percentile(total[1:], 99)))
            axes[0].set_title(f"frame {int(fr[0])} (initial map, off the scale): {total[0]:.2f} s", fontsize=8,
                              loc="left")
        med = {k: float(np.median(v[1:] if len(v) > 1 else v)) for k, v in per.items()}
        axes[1].barh(list(med), list(med.values()), color="tab:blue")
        axes[1].invert_yaxis()
    axes[0].set_xlabel("frame")
    axes[0].set_ylabel("seconds")
    axes[1].set_xlabel("median s/frame (frame 0 excluded)")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return _png(fig)


def _figure_plan(data: RunData) -> dict[str, tuple[Callable[[RunData], bytes | str] | None, str, str]]:
    """name -> (drawing function or None, caption, note when it cannot be drawn)."""
    no_traj = data.notes.get("trajectory", "")
    return {
        "trajectory": (None if data.T_w_c is None else fig_trajectory,
                       "Camera trajectory: centres on their plane of largest spread and per axis. " + data.gt_note,
                       no_traj),
        "ate": (fig_ate if _aligned(data) is not None else None,
                "Absolute trajectory error per frame (SE(3) Umeyama alignment, as evo ape -a).",
                no_traj or data.gt_note or "fewer than two frames with ground truth"),
        "image": (fig_image if data.records else None,
                  "Per frame: PSNR on tissue (metrics.json), sharpness (gradient-energy ratio render / input on "
                  "tissue; 1 = as sharp as the input), RMSE of the rendered depth.", "no frame records"),
        "gate": (fig_gate if data.gate_rows else None,
                 "Motion gate per frame: σθ (eq. 1) with τ, or in the rigid mode the fitted motion's flow, the "
                 "residual flow and the threshold (px); green: gate open (camera moving, pose refined); red: frames "
                 "whose pose was held.", data.notes.get("gate", "")),
        "strips": (fig_strips if _strip_frames(data) else None,
                   "Input | render | depth of the best and the worst frames by PSNR.",
                   data.notes.get("renders", "no frame with a render and a PSNR")),
        "posegraph": (fig_posegraph if data.graph is not None and data.graph.poses else None,
                      "Pose graph (posegraph.g2o): vertices and edges by kind (green: static-camera constraints), "
                      "and each factor's χ².", data.notes.get("posegraph", "the pose graph is empty")),
        "timings": (fig_timings if data.records else None, "Seconds per frame by stage.", "no frame records"),
    }


# ---------------------------------------------------------------------------------------------- page


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:0 auto;max-width:1000px;padding:1em;
color:#222;background:#fff}
h1{font-size:1.5em;margin-bottom:.2em}h2{font-size:1.2em;border-bottom:1px solid #ccc;padding-bottom:.2em;
margin-top:1.6em}
table{border-collapse:collapse;font-size:.9em}td,th{border:1px solid #ddd;padding:.25em .6em;text-align:left}
th{background:#f4f4f4}td.num{text-align:right;font-variant-numeric:tabular-nums}
code,pre{font-family:ui-monospace,Menlo,Consolas,monospace;font-size:.85em}
pre{background:#f6f6f6;padding:.6em;overflow-x:auto;max-height:28em}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #eee}figcaption{font-size:.85em;color:#555}
figure.missing{background:#fff6e5;border:1px dashed #d9a441;padding:.8em}
table.strips{width:100%}table.strips td,table.strips th{border:none;vertical-align:top;font-size:.8em}
table.strips td{width:31%}img.tile{width:100%}
.warn{color:#8a4b00}.muted{color:#777}ul.warnings li{margin:.2em 0}
"""


def _e(x: Any) -> str:
    return html.escape(str(x))


def _fmt(x: Any, spec: str = ".3f") -> str:
    if isinstance(x, bool) or x is None:
        return "–" if x is None else str(x)
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, (float, np.floating)):
        return format(float(x), spec) if np.isfinite(x) else "–"
    return _e(x)


def _trajectory_figures(data: RunData) -> dict[str, Any]:
    """ATE / RPE of the refined (and front-end) trajectory against the ground truth ({} without)."""
    from t2m.eval.evaluate import trajectory_report

    out: dict[str, Any] = {}
    if data.gt is None:
        return out
    for name, traj in (("refined", (data.frames, data.T_w_c)), ("front end", data.odometry)):
        if traj is None or traj[1] is None:
            continue
        f, T = traj
        ok = f < len(data.gt)
        ok[ok] = np.isfinite(data.gt[f[ok]]).all(axis=(1, 2))
        if ok.sum() >= 2:
            out[name] = trajectory_report(T[ok], data.gt[f[ok]])
    return out


def summary_rows(data: RunData) -> list[tuple[str, str]]:
    """(label, value) rows of the summary table."""
    s = data.metrics.get("summary") if isinstance(data.metrics.get("summary"), dict) else {}
    held = _held(data)
    rows = [("frames processed", _fmt(s.get("frames", len(data.records)))),
            ("gate open (camera moving)", _fmt(s.get("gate_open"))),
            ("frames with the pose held", _fmt(len(held))),
            ("Gaussians (last frame)", _fmt(s.get("n_gaussians"))),
            ("mean PSNR on tissue, mapped frames [dB]", _fmt(s.get("psnr_mean"), ".2f"))]
    if "psnr_holdout_mean" in s:
        rows.append((f"mean PSNR, {s.get('holdout_frames')} held-out frames [dB]",
                     _fmt(s["psnr_holdout_mean"], ".2f")))
    if data.sharpness:
        rows.append(("mean sharpness (render / input)", _fmt(float(np.mean(list(data.sharpness.values()))))))
    if data.depth.get("frames"):
        rows.append((f"depth RMSE vs {data.depth.get('reference')} [mm]", _fmt(data.depth.get("rmse_mm_mean"))))
    for name, t in _trajectory_figures(data).items():
        rows += [(f"ATE RMSE, {name}, SE(3)-aligned [mm]", _fmt(t["ate_rmse_mm"])),
                 (f"RPE, {name}, 1 frame [mm / deg]", f"{_fmt(t['rpe_trans_rmse_mm'])} / "
                                                    f"{_fmt(t['rpe_rot_rmse_deg'])}")]
    sec = s.get("seconds_median") if isinstance(s.get("seconds_median"), dict) else {}
    if "total" in sec:
        rows.append(("median seconds per frame", _fmt(sec["total"])))
    ev = data.metrics.get("eval") if isinstance(data.metrics.get("eval"), dict) else {}
    im = ev.get("images") if isinstance(ev.get("images"), dict) else {}
    if "ssim_mean" in im:
        rows.append(("SSIM mean over tissue (t2m eval)", _fmt(im["ssim_mean"])))
    return rows


def warnings(data: RunData) -> list[str]:
    """The page's warnings, plain text: held frames, Gaussian cap, failed alignments, missing parts."""
    out = []
    held = _held(data)
    if held:
        by: dict[str, list[int]] = {}
        for f, status in held.items():
            by.setdefault(status, []).append(f)
        out += [f"{len(fs)} frame(s) {status.replace('_', ' ')}: {_frame_list(fs)}" for status, fs in by.items()]
    cap = _gaussian_cap(data)
    n = [int(r.get("n_gaussians", 0)) for r in data.records]
    if cap and n and max(n) >= cap:
        first = next(r["frame"] for r in data.records if int(r.get("n_gaussians", 0)) >= cap)
        out.append(f"Gaussian cap reached: the budget of {cap} (mapping.max_gaussians at this image size) was hit "
                   f"at frame {first}; from then on the longest unseen Gaussians were dropped")
    failed = [m for _, _, _, m in data.log_lines if "alignment failed" in m]
    if failed:
        out.append(f"{len(failed)} failed alignment(s) (pose held): " + "; ".join(failed[:5]))
    for key in ("log", "config", "source", "inputs"):
        if key in data.notes:
            out.append(data.notes[key])
    if data.gt is None and data.gt_note:
        out.append(data.gt_note)
    return out


def _gaussian_cap(data: RunData) -> int | None:
    """The mapper's Gaussian budget of this run: ``mapping.max_gaussians`` scaled to its image size."""
    if data.config is None:
        return None
    if data.size is None:
        return int(data.config.mapping.max_gaussians)
    from t2m.config import scale_mapping_to_size

    return int(scale_mapping_to_size(data.config, *data.size).mapping.max_gaussians)


def _frame_list(frames: list[int], most: int = 20) -> str:
    fs = sorted(frames)
    text = ", ".join(map(str, fs[:most]))
    return text + (f" … (+{len(fs) - most})" if len(fs) > most else "")


def _figure_html(name: str, draw: Callable[[RunData], bytes | str] | None, caption: str, note: str,
                 data: RunData) -> tuple[str, bool]:
    """The ``<figure>`` of one part: ``draw``'s PNG (bytes) or HTML (str), else the note of what is missing."""
    if draw is not None:
        try:
            content = draw(data)
        except (T2MError, ValueError, np.linalg.LinAlgError) as exc:  # a figure never fails the page
            log.warning("report: figure %s not drawn (%s)", name, exc)
            note, content = f"not drawn: {exc}", None
        if isinstance(content, bytes):
            src = "data:image/png;base64," + base64.b64encode(content).decode("ascii")
            content = f'<img alt="{_e(name)}" src="{src}">'
        if content is not None:
            return (f'<figure id="fig-{name}" data-figure="{name}">{content}'
                    f"<figcaption>{_e(caption)}</figcaption></figure>"), True
    return (f'<figure id="fig-{name}" data-figure="{name}" class="missing"><strong>{_e(name)}</strong>: '
            f"{_e(note or 'no data')}<figcaption>{_e(caption)}</figcaption></figure>"), False


def _timings_table(data: RunData) -> str:
    _, per = _stage_seconds(data)
    if not per:
        return ""
    rows = "".join(f"<tr><td>{_e(k)}</td><td class=num>{_fmt(float(np.median(v[1:] if len(v) > 1 else v)))}</td>"
                   f"<td class=num>{_fmt(float(v.sum()), '.2f')}</td></tr>" for k, v in per.items())
    return f"<table><tr><th>stage</th><th>median s/frame</th><th>total s</th></tr>{rows}</table>"


def _log_html(data: RunData) -> str:
    lines = data.log_lines
    if not lines:
        return "<p class=muted>run.log holds no warning or error line.</p>"
    items = "".join(f"<li><code>{_e(t)} {_e(level)} {_e(name)}</code>: {_e(msg)}</li>"
                    for t, level, name, msg in lines[:MAX_LOG_LINES])
    more = f"<p class=muted>… and {len(lines) - MAX_LOG_LINES} more in run.log</p>" if len(lines) > MAX_LOG_LINES \
        else ""
    return f"<p>{len(lines)} warning / error line(s) in run.log:</p><ul class=warnings>{items}</ul>{more}"


def build_report(data: RunData) -> tuple[str, dict[str, bool]]:
    """The page's HTML and, per figure of :data:`FIGURES`, whether it was drawn (False: a note stands there)."""
    from t2m import __version__

    drawn: dict[str, bool] = {}
    figs = {}
    for name, (draw, caption, note) in _figure_plan(data).items():
        figs[name], drawn[name] = _figure_html(name, draw, caption, note, data)
    commands = "".join(f"<pre>{_e(c)}</pre>" for c in data.commands) or "<p class=muted>no command recorded " \
                                                                        "(run.log missing)</p>"
    summary = "".join(f"<tr><td>{_e(k)}</td><td class=num>{v}</td></tr>" for k, v in summary_rows(data))
    warns = "".join(f"<li class=warn>{_e(w)}</li>" for w in warnings(data)) or "<li>none</li>"
    stamp = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    body = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">
<title>t2m report: {_e(data.ws.name)}</title><style>{_CSS}</style></head><body>
<h1>t2m report: {_e(data.ws.name)}</h1>
<p class=muted>workspace <code>{_e(data.ws.resolve())}</code>; sequence <code>{_e(data.source or 'unknown')}</code>;
written by t2m {_e(__version__)} at {stamp}</p>
<section id="run"><h2>Run</h2>{commands}
<details><summary>configuration (config.yaml)</summary><pre>{_e(data.config_text or 'config.yaml not found')}</pre>
</details></section>
<section id="summary"><h2>Summary</h2><table>{summary}</table></section>
<section id="trajectory"><h2>Trajectory</h2>{figs['trajectory']}{figs['ate']}</section>
<section id="images"><h2>Images and depth</h2>{figs['image']}{figs['strips']}</section>
<section id="gate"><h2>Motion gate</h2>{figs['gate']}</section>
<section id="posegraph"><h2>Pose graph</h2>{figs['posegraph']}</section>
<section id="timings"><h2>Timings</h2>{figs['timings']}{_timings_table(data)}</section>
<section id="warnings"><h2>Warnings</h2><ul class=warnings>{warns}</ul>{_log_html(data)}</section>
</body></html>
"""
    return body, drawn


def write_report(ws: str | Path, out: str | Path | None = None, gt: str | Path | None = None,
                 data: str | Path | None = None) -> dict[str, Any]:
    """Collect, build and write the page (atomically) to ``out`` (default ``WS/report.html``).

    Returns ``{"path", "figures": {name: drawn}, "warnings": [...], "bytes"}``.
    """
    from t2m.io.workspace import atomic_write_text

    run = collect_run(ws, gt, data)
    page, drawn = build_report(run)
    path = Path(out) if out is not None else Path(ws) / REPORT_FILE
    atomic_write_text(path, page)
    return {"path": str(path), "figures": drawn, "warnings": warnings(run), "bytes": len(page.encode())}
