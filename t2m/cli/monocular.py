"""The monocular options shared by ``t2m run`` and ``t2m odometry`` (parsing only; docs/monocular.md)."""

from __future__ import annotations

import argparse
from typing import Any

from t2m.config import Config
from t2m.errors import InputError
from t2m.options import DepthKind, choices


def add_monocular_arguments(p: argparse.ArgumentParser) -> None:
    """``--monocular``, ``--depth-dir``, ``--depth-kind``, ``--depth-scale``, ``--depth-png-scale``."""
    g = p.add_argument_group("monocular mode (the left view alone, depth maps from an external model)")
    g.add_argument("--monocular", action="store_true",
                   help="use the left view only (a left/ folder, a plain video, or the left half of a StereoMIS "
                        "sequence) with --depth-dir maps instead of stereo depth")
    g.add_argument("--depth-dir", default=None, metavar="DIR",
                   help="one depth map per frame: NNNNNN.npy (float) or 16-bit NNNNNN.png, of the raw left frames")
    g.add_argument("--depth-kind", choices=choices(DepthKind), default=None,
                   help="what the maps hold: metric (metres), relative (affine in depth) or inverse-relative "
                        "(affine in 1/depth, e.g. Depth Anything V2); default metric")
    g.add_argument("--depth-scale", type=float, default=None, metavar="S",
                   help="first frame's scale: depth = S x map (relative, metric) or S / map (inverse-relative); "
                        "default: the first frame's median depth is monocular.first_median_depth")
    g.add_argument("--depth-png-scale", type=float, default=None, metavar="U",
                   help="map value of one 16-bit PNG count (default 0.001: millimetres)")


def apply_monocular_arguments(cfg: Config, args: argparse.Namespace) -> dict[str, str]:
    """Set ``cfg.monocular`` from the options; returns the ``origins`` of the keys set (for ``validate``).

    Raises:
        InputError: a depth option without ``--monocular``, or ``--monocular`` without a depth folder.
    """
    origins: dict[str, str] = {}
    mc = cfg.monocular
    if _endonerf_defaults(cfg, args, origins):
        return origins
    given = {"depth_dir": args.depth_dir, "depth_kind": args.depth_kind, "depth_scale": args.depth_scale,
             "png_scale": args.depth_png_scale}
    flags = {"depth_dir": "--depth-dir", "depth_kind": "--depth-kind", "depth_scale": "--depth-scale",
             "png_scale": "--depth-png-scale"}
    if not (args.monocular or mc.enabled):
        used = [flags[k] for k, v in given.items() if v is not None]
        if used:
            raise InputError(f"{used[0]}: only with --monocular (the stereo mode computes its own depth)")
        return origins
    mc.enabled = True
    for key, value in given.items():
        if value is not None:
            setattr(mc, key, value)
            origins[f"monocular.{key}"] = f"{flags[key]} {value}"
    if not str(mc.depth_dir).strip():
        raise InputError("--monocular: needs --depth-dir DIR, one depth map per frame")
    return origins


def monocular_note(cfg: Any) -> str:
    """`` (monocular, KIND depth from DIR)`` for a report line, or ``""``."""
    mc = cfg.monocular
    return f" (monocular, {mc.depth_kind} depth from {mc.depth_dir})" if mc.enabled else ""


def _endonerf_defaults(cfg: Config, args: argparse.Namespace, origins: dict[str, str]) -> bool:
    """DATA an EndoNeRF folder (images/, depth/, masks/, poses_bounds.npy): the monocular mode on its depth/.

    Its maps are metric (one PNG count = --depth-png-scale, default 1 mm) unless --depth-kind says
    otherwise; the other monocular options apply as given. Returns False for any other DATA.
    """
    from pathlib import Path

    from t2m.io.endonerf import is_endonerf

    data = getattr(args, "data", None)
    if data is None or not is_endonerf(data):
        return False
    mc = cfg.monocular
    mc.enabled = True
    mc.depth_dir = args.depth_dir or str(Path(data) / "depth")
    origins["monocular.depth_dir"] = f"{data}: EndoNeRF folder"
    for key, value, flag in (("depth_kind", args.depth_kind, "--depth-kind"), ("depth_scale", args.depth_scale,
                             "--depth-scale"), ("png_scale", args.depth_png_scale, "--depth-png-scale")):
        if value is not None:
            setattr(mc, key, value)
            origins[f"monocular.{key}"] = f"{flag} {value}"
    if not Path(mc.depth_dir).is_dir():
        raise InputError(f"{data}: an EndoNeRF folder without depth/ (the monocular mode needs one depth map "
                         "per frame; pass --depth-dir DIR)")
    return True
