"""Rendered-depth error of a workspace: RMSE, abs-rel and δ < 1.25 over tissue pixels (``t2m eval``).

What is compared:

- **Prediction**: ``WS/renders/depth/NNNNNN.npy``, the map's depth rendered at
  each mapped frame's refined pose (float32 metres, rectified left camera;
  written when ``run.save_render_depth`` is on), else ``WS/render/depth/NNNNNN.npy``
  (what ``t2m render WS`` writes: the same maps, rendered afterwards from the checkpoint).
- **Reference**, the first that exists: ``--gt-depth DIR`` (:class:`t2m.io.groundtruth.GTDepthFolder`:
  16-bit PNG, ``.npy`` or SCARED ``scene_points`` TIFF of the raw left camera), the sequence's
  ground-truth depth ``gt/depth/NNNNNN.npy`` (the synthetic scenes ship it: z in the **raw** left
  camera, at the sequence's native size), else the run's stereo depth
  ``WS/depth/NNNNNN.npy`` (rectified left camera). Ground truth of the raw camera
  is brought into the rectified one by :func:`raw_depth_to_rectified`, so scenes
  made with ``--distort`` (or any rectifier that turns the camera) compare the
  same surface point per pixel.
- **Pixels**: the rectified tissue mask of the frame (tool pixels and the
  invalid border out), where both depths are positive and finite.

A monocular run (``median_scale``) is scored after per-frame median scaling, as monocular depth
is (Eigen et al.; monodepth2): the prediction times median(reference) / median(prediction) over
the frame's scored pixels; ``median_ratio`` records each frame's factor.

Figures (the usual monocular/stereo depth metrics): ``rmse_mm`` =
sqrt(mean (d − d*)²) in mm, ``abs_rel`` = mean |d − d*| / d*, ``delta_1_25`` =
the fraction of pixels with max(d/d*, d*/d) < 1.25; per frame, and their means
over frames.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from t2m.errors import InputError

log = logging.getLogger(__name__)

__all__ = ["depth_errors", "raw_depth_to_rectified", "depth_report", "rendered_depth_folder", "median_scaled",
           "DELTA"]

#: Threshold of the δ accuracy: max(d/d*, d*/d) < DELTA.
DELTA = 1.25
_NPY_RE = re.compile(r"^(\d+)\.npy$")


def depth_errors(pred: Any, ref: Any, mask: Any = None) -> dict[str, float]:
    """RMSE (mm), abs-rel and δ < 1.25 of ``pred`` against ``ref`` (both (H, W) metres) over ``mask``.

    Pixels count where the mask (None = all) holds and both depths are finite and
    positive; ``n_pixels`` says how many. With none, the figures are NaN.

    Raises:
        InputError: the shapes differ.
    """
    d, g = np.asarray(pred, np.float64), np.asarray(ref, np.float64)
    if d.shape != g.shape or d.ndim != 2:
        raise InputError(f"depth_errors: prediction {d.shape} and reference {g.shape} must be the same (H, W)")
    ok = np.isfinite(d) & np.isfinite(g) & (d > 0) & (g > 0)
    if mask is not None:
        ok &= np.asarray(mask, bool)
    n = int(ok.sum())
    if n == 0:
        return {"rmse_mm": float("nan"), "abs_rel": float("nan"), "delta_1_25": float("nan"), "n_pixels": 0}
    d, g = d[ok], g[ok]
    ratio = np.maximum(d / g, g / d)
    return {"rmse_mm": 1e3 * float(np.sqrt(np.mean((d - g) ** 2))), "abs_rel": float(np.mean(np.abs(d - g) / g)),
            "delta_1_25": float(np.mean(ratio < DELTA)), "n_pixels": n}


def raw_depth_to_rectified(depth_raw: np.ndarray, rectifier: Any) -> np.ndarray:
    """Depth (z, metres) of the raw left camera → depth of the rectified left camera, per rectified pixel.

    Each rectified pixel (u, v) looks along d = K_rect⁻¹ (u, v, 1); in the raw camera
    that ray is R1ᵀ d, and it meets the raw image at the rectifier's map (distortion
    included). The raw depth there (nearest pixel: no blending across edges) is
    z_raw = s (R1ᵀ d)_z of the point s d, and the rectified depth is its z = s.
    A map at another size than the rectifier's (a run with ``--size``) is resized
    (nearest) first. 0 = no depth.
    """
    z = np.asarray(depth_raw, np.float32)
    w, h = rectifier.size
    if (z.shape[1], z.shape[0]) != (w, h):
        z = cv2.resize(z, (w, h), interpolation=cv2.INTER_NEAREST)
    z = np.where(np.isfinite(z) & (z > 0), z, 0.0).astype(np.float32)
    if rectifier.is_identity:
        return z
    mx, my = rectifier._map_left
    z_src = cv2.remap(z, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(rectifier.K).T
    z_dir = rays @ np.asarray(rectifier.R1)[:, 2]  # (R1^T d)_z = column 3 of R1 . d
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where((z_src > 0) & (z_dir > 1e-9), z_src / z_dir, 0.0)
    return out.astype(np.float32)


def _gt_depth_dir(candidates: list[Path | None]) -> Path | None:
    for c in candidates:
        if c is None:
            continue
        folder = c if c.is_dir() else c.parent
        if (folder / "gt" / "depth").is_dir():
            return folder / "gt" / "depth"
    return None


def rendered_depth_folder(ws: str | Path) -> Path:
    """``WS/renders/depth`` (the run's) when it holds maps, else ``WS/render/depth`` (``t2m render``'s)."""
    ws = Path(ws)
    for folder in (ws / "renders" / "depth", ws / "render" / "depth"):
        if folder.is_dir() and any(_NPY_RE.match(p.name) for p in folder.iterdir()):
            return folder
    return ws / "renders" / "depth"


def median_scaled(pred: np.ndarray, ref: np.ndarray, mask: Any) -> tuple[np.ndarray, float]:
    """``pred`` x median(ref) / median(pred) over the pixels both have (and ``mask``); the factor (nan: none)."""
    ok = np.isfinite(pred) & np.isfinite(ref) & (pred > 0) & (ref > 0)
    if mask is not None:
        ok &= np.asarray(mask, bool)
    if not ok.any():
        return pred, float("nan")
    ratio = float(np.median(ref[ok]) / np.median(pred[ok]))
    return (pred * ratio).astype(np.float32), ratio


def depth_report(ws: str | Path, gt: str | Path | None = None, data: str | Path | None = None,
                 gt_depth: Any = None, median_scale: bool = False, progress: bool = False) -> dict[str, Any]:
    """Depth metrics of the rendered depth (see the module docstring).

    Args:
        ws: the workspace.
        gt: the ``--gt`` of ``t2m eval``: a sequence folder with ``gt/depth/`` is used first.
        data: the sequence's new place, if it moved (:func:`t2m.io.rectification.open_rectified`).
        gt_depth: a :class:`t2m.io.groundtruth.GTDepthFolder` (``--gt-depth``), used before anything else.
        median_scale: per-frame median scaling of the prediction (monocular runs).
        progress: a tqdm bar over the rendered frames.

    Returns:
        ``{"reference", "frames": [{"frame", "rmse_mm", "abs_rel", "delta_1_25", "n_pixels"}], "n",
        "rmse_mm_mean", "abs_rel_mean", "delta_1_25_mean"}`` or ``{"skipped": reason}``.
    """
    from t2m.io.depth import read_depth_map
    from t2m.io.rectification import open_rectified, resolve_source

    ws = Path(ws)
    folder = rendered_depth_folder(ws)
    renders = sorted((int(m.group(1)), p) for p in folder.glob("*.npy") if (m := _NPY_RE.match(p.name))) \
        if folder.is_dir() else []
    if not renders:
        return {"skipped": f"no rendered depth in {ws / 'renders' / 'depth'} or {ws / 'render' / 'depth'} (run "
                           f"with --set run.save_render_depth=true, or `t2m render {ws}`, which renders every "
                           "mapped frame into WS/render)"}
    if not (ws / "rectification.json").is_file():
        return {"skipped": f"{ws / 'rectification.json'} not found: the rendered frames' sequence is unknown"}
    gt_dir = None if gt_depth is not None else \
        _gt_depth_dir([Path(gt) if gt is not None else None, resolve_source(ws, data)[0]])
    reference = (f"ground truth {gt_depth.folder}" if gt_depth is not None else
                 f"ground truth {gt_dir}" if gt_dir is not None else f"stereo depth {ws / 'depth'}")
    rows = []
    with open_rectified(ws, data) as src:
        native_h = _native_height(src)
        from tqdm import tqdm

        for index, path in tqdm(renders, desc="t2m eval: depth", unit="frame", disable=not progress):
            if index >= len(src):
                raise InputError(f"{path}: frame {index} is beyond the sequence's {len(src)} frames")
            ref = _reference(index, ws, src, gt_depth, gt_dir, native_h)
            if ref is None:
                continue
            pred = read_depth_map(path)
            if pred.shape != ref.shape:
                raise InputError(f"{path}: rendered depth is {pred.shape[1]}x{pred.shape[0]}, the reference "
                                 f"{ref.shape[1]}x{ref.shape[0]}")
            mask = src.frame(index).mask
            ratio = None
            if median_scale:
                pred, ratio = median_scaled(pred, ref, mask)
            row = depth_errors(pred, ref, mask)
            if row["n_pixels"]:
                rows.append({"frame": index, **row, **({"median_ratio": ratio} if median_scale else {})})
    if not rows:
        return {"skipped": "no rendered frame has tissue pixels with both depths"}
    out: dict[str, Any] = {"reference": reference, "prediction": str(folder), "frames": rows, "n": len(rows),
                           "median_scaled": bool(median_scale)}
    for key in ("rmse_mm", "abs_rel", "delta_1_25"):
        out[f"{key}_mean"] = float(np.mean([r[key] for r in rows]))
    return out


def _native_height(src: Any) -> int | None:
    """The raw frames' height as stored (a SCARED ``scene_points`` TIFF stacks two views of it), or None."""
    native = getattr(getattr(src, "source", None), "native_size", None)
    return int(native[1]) if native is not None else None


def _reference(index: int, ws: Path, src: Any, gt_depth: Any, gt_dir: Path | None,
               native_h: int | None) -> np.ndarray | None:
    """The reference depth of frame ``index`` in the rectified camera (None: the frame is left out, logged)."""
    from t2m.io.depth import read_depth_map, read_workspace_depth, workspace_depth_path

    if gt_depth is not None:
        if index not in gt_depth:
            log.warning("frame %d: no ground-truth depth in %s, left out of the depth metrics", index, gt_depth.folder)
            return None
        return raw_depth_to_rectified(gt_depth.read(index, height=native_h), src.rectifier)
    if gt_dir is not None:
        gt_path = gt_dir / f"{index:06d}.npy"
        if not gt_path.is_file():
            raise InputError(f"{gt_path}: ground-truth depth of rendered frame {index} not found")
        return raw_depth_to_rectified(read_depth_map(gt_path), src.rectifier)
    if workspace_depth_path(ws, index).is_file():
        return read_workspace_depth(ws, index)
    log.warning("frame %d: no stereo depth in %s, left out of the depth metrics", index, ws / "depth")
    return None
