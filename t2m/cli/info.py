"""``t2m info DATA``: what a sequence holds (layout, frames, size, calibration, poses, masks)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from t2m.cli.common import stage_config
from t2m.config import Config
from t2m.io.framecheck import check_decode, check_headers
from t2m.io.sources import FrameSource, StereoMISVideoSource, open_sequence


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``info`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "info",
        help="describe a sequence: frames, size, calibration, poses, masks",
        description=(
            "Describe a stereo sequence (StereoMIS video or PNG frames, or left/ + right/ folders): "
            "layout, frame count and size, calibration (focal length, principal point, baseline, f*B), "
            "ground-truth poses and tool masks, and the disparity range SGBM will search (from the calibration "
            "and the configuration's depth.min_depth..max_depth). Checks every frame's image header (sizes of "
            "both views and the masks; a video's first and last frames); --deep decodes every frame."
        ),
    )
    p.add_argument("data", metavar="DATA", help="sequence folder (or a stacked stereo video)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--deep", action="store_true", help="decode every frame (slow) instead of reading headers")
    return p


def describe(source: FrameSource, config: Config | None = None) -> dict[str, Any]:
    """A JSON-ready description of ``source`` (what ``t2m info`` prints).

    Args:
        config: the run's configuration; its ``depth`` section gives ``disparity`` (default: the defaults).

    Returns:
        dict with ``path``, ``layout``, ``frames``, ``width``, ``height`` (px),
        ``calibration`` (:meth:`StereoCalibration.summary` plus ``baseline_mm``),
        ``disparity`` (``min_px``, ``max_px`` SGBM searches, ``min_depth``, ``max_depth`` m),
        ``poses`` (count or None) and ``masks`` (bool); ``fps`` for a video.

    Raises:
        InputError: the depth range cannot be searched at this size (:func:`~t2m.frontend.depth.disparity_range`).
    """
    from t2m.frontend.depth import disparity_range
    from t2m.frontend.rectify import StereoRectifier

    from t2m.chain import resolve_config
    from t2m.frontend.rectify import RectifiedSource

    from t2m.geometry.scale import search_mismatch

    rect = StereoRectifier(source.calibration)
    # an `auto` depth range is derived from the rig and the first frame (t2m/geometry/scale.py)
    resolved, scale = resolve_config(RectifiedSource(source, rect), config or Config(), warn=False)
    depth = resolved.depth
    d_min, n = disparity_range(rect.fB, depth.min_depth, depth.max_depth, rect.size[0])
    calib = source.calibration.summary()
    calib["baseline_mm"] = calib["baseline_m"] * 1e3
    poses = source.poses
    out: dict[str, Any] = {
        "path": str(source.path),
        "layout": source.layout,
        "frames": len(source),
        "width": int(source.size[0]),
        "height": int(source.size[1]),
        "calibration": calib,
        "disparity": {"min_px": d_min, "max_px": d_min + n - 1, "min_depth": depth.min_depth,
                      "max_depth": depth.max_depth, "observed_far_px": scale.disparity_far_px,
                      "observed_near_px": scale.disparity_near_px,
                      "warning": search_mismatch(scale, d_min, d_min + n - 1)},
        "poses": None if poses is None else int(len(poses)),
        "masks": bool(source.has_masks),
    }
    if isinstance(source, StereoMISVideoSource):
        out["fps"] = source.fps
    return out


def format_table(info: dict[str, Any]) -> str:
    """The human-readable table ``t2m info`` prints for :func:`describe`'s dict."""
    c, d = info["calibration"], info["disparity"]
    rows = [
        ("path", info["path"]),
        ("layout", info["layout"]),
        ("frames", str(info["frames"]) + (f" ({info['fps']:.3g} fps)" if info.get("fps") else "")),
        ("frame size", f"{info['width']} x {info['height']} px"),
        ("calibration", c["source"] or "(given)"),
        ("  fx, fy", f"{c['fx']:.2f}, {c['fy']:.2f} px"),
        ("  cx, cy", f"{c['cx']:.2f}, {c['cy']:.2f} px"),
        ("  baseline", f"{c['baseline_mm']:.3f} mm"),
        ("  f*B", f"{c['fB_px_m']:.4f} px*m"),
        ("  distortion", "yes" if c["distortion"] else "no"),
        ("  rectified",
         "looks rectified (R = I, no distortion)" if c["rectified_like"] else "no (needs rectification)"),
        ("disparity", f"{d['min_px']}..{d['max_px']} px searched for {d['min_depth']:g}..{d['max_depth']:g} m "
                      "(depth.min_depth..max_depth)"),
        ("  first frame", "no disparity observed" if d.get("observed_far_px") is None else
         f"{d['observed_far_px']:.1f}..{d['observed_near_px']:.1f} px (far..near, 2nd..98th percentile)"),
        ("poses", f"yes ({info['poses']})" if info["poses"] is not None else "no"),
        ("masks", "yes" if info["masks"] else "no"),
    ]
    if d.get("warning"):
        rows.append(("  WARNING", d["warning"]))
    if "checked" in info:
        what = "frames decoded" if info["checked"] == "decoded" else "image headers checked"
        rows.append(("checked", f"{info['checked_files']} {what}"))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def run(args: argparse.Namespace) -> int:
    """Print the description of ``args.data``; T2MErrors propagate to ``t2m.cli.main``."""
    cfg = stage_config(args)
    with open_sequence(args.data) as source:
        # the frames are checked first: describe() reads frame 0 to resolve an `auto` depth range
        checked = check_decode(source) if args.deep else check_headers(source)
        info = describe(source, cfg)
        info["checked"] = "decoded" if args.deep else "headers"
        info["checked_files"] = checked
    print(json.dumps(info, indent=2) if args.json else format_table(info))
    return 0
