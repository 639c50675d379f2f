"""``t2m synth OUT``: write an analytic synthetic stereo sequence with exact ground truth."""

from __future__ import annotations

import argparse
from typing import Any

from t2m.cli.common import parse_size
from t2m.config import DEFORM_MODES, MOTION_MODES, load_config


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``synth`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "synth",
        help="write a synthetic stereo sequence with exact ground truth",
        description=(
            "Render an analytic deforming tissue scene (Open3D ray casting) seen by a stereo endoscope and "
            "write it in the StereoMIS layout (video or PNGs, StereoCalibration.ini, groundtruth.txt, masks/) "
            "with exact ground truth under OUT/gt/ (depth, noise-free views, 2D/3D tracks, camera_moving). "
            "Flags override --config / --set values of the synth section. See docs/synthetic.md."
        ),
    )
    p.add_argument("out", metavar="OUT", help="output sequence folder (must be empty unless --overwrite)")
    p.add_argument("--frames", type=int, default=None, help="number of stereo frames (synth.frames)")
    p.add_argument("--size", default=None, metavar="WxH", help="image size of each view, e.g. 320x256")
    p.add_argument("--deform", choices=DEFORM_MODES, default=None, help="tissue deformation (synth.deform)")
    p.add_argument("--motion", choices=MOTION_MODES, default=None, help="camera motion (synth.motion)")
    p.add_argument("--seed", type=int, default=None, help="seed of texture, relief, path and noise")
    p.add_argument(
        "--distort",
        action="store_true",
        default=None,
        help="lens distortion and a ~1 degree inter-camera rotation (an unrectified rig)",
    )
    p.add_argument("--pngs", action="store_true", default=None, help="write video_frames/*.png instead of an .mp4")
    p.add_argument("--mono", action="store_true", default=None,
                   help="also write a monocular copy under OUT/mono/: the left view, camera.yaml and \"learned\" "
                        "depth maps (metric, relative, inverse-relative) with their per-frame affine maps")
    p.add_argument("--stride", type=int, default=None, metavar="K",
                   help="keep every K-th frame of a K-times longer sequence: K times the motion between frames "
                        "(synth.stride)")
    p.add_argument("--overwrite", action="store_true", help="replace a previous synth output in OUT")
    return p


def run(args: argparse.Namespace) -> int:
    """Resolve the configuration, write the sequence, print a one-line summary."""
    from t2m.synthetic.writer import write_sequence  # heavy imports (open3d) only when run

    cfg = load_config(getattr(args, "config", None), getattr(args, "overrides", []) or [])
    s = cfg.synth
    if args.size is not None:
        s.width, s.height = parse_size(args.size)
    for name in ("frames", "stride", "deform", "motion", "seed", "distort", "pngs", "mono"):
        value = getattr(args, name)
        if value is not None:
            setattr(s, name, value)
    cfg.validate()
    progress = cfg.logging.progress and not getattr(args, "quiet", False)
    res = write_sequence(s, args.out, overwrite=args.overwrite, progress=progress)
    fps = res.frames / res.render_seconds if res.render_seconds > 0 else float("inf")
    print(
        f"t2m synth: {res.frames} frames {res.image_size[0]}x{res.image_size[1]} "
        f"(deform={s.deform}, motion={s.motion}, seed={s.seed}{', distorted' if s.distort else ''}"
        f"{f', every {s.stride}th frame' if s.stride > 1 else ''}) "
        f"-> {res.out_dir} ({'PNGs' if res.video is None else res.video.name}, {res.tracks} GT tracks"
        f"{', monocular copy in mono/' if s.mono else ''}) "
        f"in {res.seconds:.1f} s ({fps:.1f} rendered frames/s)"
    )
    return 0
