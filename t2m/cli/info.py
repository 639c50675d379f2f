"""``t2m info DATA``: what a sequence holds (layout, frames, size, calibration, poses, masks)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from t2m.io.sources import FrameSource, StereoMISVideoSource, open_sequence


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``info`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "info",
        help="describe a sequence: frames, size, calibration, poses, masks",
        description=(
            "Describe a stereo sequence (StereoMIS video or PNG frames, or left/ + right/ folders): "
            "layout, frame count and size, calibration (focal length, principal point, baseline, f*B), "
            "ground-truth poses and tool masks. Reads only file headers and the first frame."
        ),
    )
    p.add_argument("data", metavar="DATA", help="sequence folder (or a stacked stereo video)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    return p


def describe(source: FrameSource) -> dict[str, Any]:
    """A JSON-ready description of ``source`` (what ``t2m info`` prints).

    Returns:
        dict with ``path``, ``layout``, ``frames``, ``width``, ``height`` (px),
        ``calibration`` (:meth:`StereoCalibration.summary` plus ``baseline_mm``),
        ``poses`` (count or None) and ``masks`` (bool); ``fps`` for a video.
    """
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
        "poses": None if poses is None else int(len(poses)),
        "masks": bool(source.has_masks),
    }
    if isinstance(source, StereoMISVideoSource):
        out["fps"] = source.fps
    return out


def format_table(info: dict[str, Any]) -> str:
    """The human-readable table ``t2m info`` prints for :func:`describe`'s dict."""
    c = info["calibration"]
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
        ("  rectified", "looks rectified (R = I, no distortion)" if c["rectified_like"] else "no (needs rectification)"),
        ("poses", f"yes ({info['poses']})" if info["poses"] is not None else "no"),
        ("masks", "yes" if info["masks"] else "no"),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def run(args: argparse.Namespace) -> int:
    """Print the description of ``args.data``; T2MErrors propagate to ``t2m.cli.main``."""
    with open_sequence(args.data) as source:
        info = describe(source)
    print(json.dumps(info, indent=2) if args.json else format_table(info))
    return 0
