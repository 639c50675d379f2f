"""``t2m depth WS``: metric depth of every rectified frame (SGBM, or precomputed maps) into ``WS/depth/``."""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from t2m.cli.common import require_workspace, show_progress, workspace_config
from t2m.config import save_config

log = logging.getLogger(__name__)


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``depth`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "depth",
        help="metric depth maps of a rectified workspace (writes WS/depth/NNNNNN.npy)",
        description=(
            "Estimate the depth of every frame of the sequence recorded by `t2m rectify` (SGBM with a left-right "
            "check and the WLS filter; `depth` section of the configuration), or import precomputed maps with "
            "--precomputed DIR (NNNNNN.npy in metres or 16-bit NNNNNN.png in millimetres, rectified left camera, "
            "processed size). Writes WS/depth/NNNNNN.npy (float32 m, 0 = invalid) and prints a coverage summary. "
            "The configuration is WS/config.yaml unless --config is given; --set applies on top."
        ),
    )
    p.add_argument("ws", metavar="WS", help="workspace folder written by `t2m rectify`")
    p.add_argument("--precomputed", default=None, metavar="DIR", help="folder of precomputed depth maps")
    return p


def run(args: argparse.Namespace) -> int:
    """Estimate and write the depth maps; T2MErrors propagate to ``t2m.cli.main``."""
    from tqdm import tqdm

    from t2m.frontend.depth import make_estimator
    from t2m.io.depth import DepthFolder
    from t2m.io.rectification import open_rectified
    from t2m.io.workspace import Workspace, atomic_save_npy

    root = Path(args.ws)
    require_workspace(root, f"t2m rectify DATA --out {root}")
    cfg = workspace_config(args, root)
    ws = Workspace(root)
    show = show_progress(cfg, args)
    coverage, empty, seconds = [], [], []
    with open_rectified(ws) as source:
        maps = DepthFolder(args.precomputed) if args.precomputed is not None else None
        estimator = make_estimator(cfg.depth, source.fB, maps)
        for frame in tqdm(source, total=len(source), desc="depth", unit="frame", disable=not show, leave=False):
            t0 = time.perf_counter()
            result = estimator.estimate_frame(frame)
            seconds.append(time.perf_counter() - t0)
            atomic_save_npy(ws.frame_path("depth", frame.index, "npy"), result.depth)
            usable = frame.mask if frame.mask is not None else np.ones(result.valid.shape, bool)
            n_usable = int(usable.sum())
            coverage.append(float((result.valid & usable).sum() / n_usable) if n_usable else 0.0)
            if not result.valid.any():
                empty.append(frame.index)
                log.warning("frame %d: depth invalid everywhere (written as zeros; later stages skip it)", frame.index)
    save_config(cfg, ws.path("config.yaml"))
    cov = np.asarray(coverage)
    kind = f"precomputed maps from {args.precomputed}" if args.precomputed else f"SGBM ({cfg.depth.mode}, lr_check={cfg.depth.lr_check}, wls={cfg.depth.wls})"
    print(
        f"t2m depth: {len(cov)} frames, {kind}, range {cfg.depth.min_depth * 100:.0f}-{cfg.depth.max_depth * 100:.0f} cm\n"
        f"t2m depth: coverage of usable (tissue) pixels: median {100 * np.median(cov):.1f} %, "
        f"min {100 * cov.min():.1f} %; {len(empty)} frame(s) with no valid depth"
        f"{' (' + ', '.join(map(str, empty[:10])) + (', ...' if len(empty) > 10 else '') + ')' if empty else ''}; "
        f"{1e3 * float(np.median(seconds)):.1f} ms/frame\n"
        f"t2m depth: wrote {ws.root / 'depth'}/NNNNNN.npy"
    )
    return 0
