"""``t2m run DATA --out WS``: the whole online Track2Map loop, frame by frame."""

from __future__ import annotations

import argparse
import math
from typing import Any

from t2m.cli.common import command_line, parse_size, show_progress
from t2m.cli.monocular import add_monocular_arguments, apply_monocular_arguments, monocular_note
from t2m.config import load_config
from t2m.errors import ConfigError


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``run`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "run",
        help="online deformable stereo SLAM: trajectory + deformable 3D Gaussian map",
        description=(
            "Run Track2Map online: per frame the stereo front end (rectification, SGBM depth, LK tracks, the "
            "motion gate, robust alignment, iSAM2 pose graph with static-camera constraints) initialises the pose "
            "(from --prior when given), the deformable Gaussian mapper refines scene, deformation and, when the gate "
            "is open, the pose; the refined pose goes back into the pose graph. Writes the workspace listed in "
            "docs/formats.md (trajectory.tum, odometry.tum, gate.csv, tracks.npz, renders/, gaussians.ply, "
            "mesh.ply, pointcloud.ply + qa.json, posegraph.g2o, metrics.json, config.yaml) and a checkpoint every "
            "run.checkpoint_every frames; --resume continues an interrupted run, --overwrite replaces an earlier "
            "one. The workspace is locked while the run lasts (WS/.t2m.lock)."
        ),
    )
    p.add_argument("data", metavar="DATA",
                   help="sequence folder (or a stacked stereo video); with --monocular also a left/ folder or a video")
    p.add_argument("--out", required=True, metavar="WS",
                   help="workspace folder (created; one that holds a run's outputs needs --resume or --overwrite)")
    p.add_argument("--prior", default=None, metavar="FILE",
                   help="pose prior, TUM-like lines `frame tx ty tz qx qy qz qw` (e.g. groundtruth.txt)")
    p.add_argument("--size", default=None, metavar="WxH", help="processing size, e.g. 640x512")
    p.add_argument("--start", type=int, default=0, help="first frame")
    p.add_argument("--end", type=int, default=None, help="stop before this frame")
    p.add_argument("--every", type=int, default=None, help="process every k-th frame (run.keyframe_every)")
    p.add_argument("--holdout", type=int, default=None, metavar="K",
                   help="hold every K-th frame (not the first) out of the mapping: rendered at the front end's pose "
                        "and scored, not optimised on (run.holdout_every; the EndoNeRF test split is 8)")
    p.add_argument("--no-gate", action="store_true",
                   help="ablation: no motion gate (no static constraints, pose refined on every frame)")
    p.add_argument("--resume", action="store_true",
                   help="continue the interrupted run in WS from WS/checkpoint/ (refused when the data, the "
                        "configuration or the prior differ from that run's)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the outputs of an earlier run in WS (without it a workspace holding any is refused)")
    p.add_argument("--device", choices=("cpu", "cuda", "auto"), default=None,
                   help="torch device of the mapper (mapping.device; default cpu; auto = cuda when torch sees a GPU)")
    p.add_argument("--mapping-mode", choices=("sync", "async"), default=None,
                   help="run.mapping_mode: sync maps every frame in the loop (deterministic, resumable); async maps "
                        "keyframes in a background worker while the front end runs ahead (docs/architecture.md)")
    p.add_argument("--rerun", nargs="?", const="spawn", default=None, metavar="FILE.rrd|spawn|serve",
                   help="log every frame to Rerun: into FILE.rrd, a spawned viewer (default; without a display: "
                        "WS/rerun.rrd), or serve the web viewer (serve); needs t2m[viz]")
    p.add_argument("--mask-polarity", choices=("tissue", "tool"), default=None,
                   help="what a nonzero pixel of the sequence's masks/ marks (rectify.mask_polarity; default: "
                        "tissue, tool in an EndoNeRF folder); a frame 0 that looks inverted is warned about")
    p.add_argument("--view", nargs="?", type=int, const=8080, default=None, metavar="PORT",
                   help="serve `t2m view WS` live on http://localhost:PORT (default 8080) while the run goes on "
                        "(and, on a terminal, after it until Ctrl-C); needs t2m[viz] (docs/viewer.md)")
    add_monocular_arguments(p)
    return p


def _f(x: float, spec: str = ".2f") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def run(args: argparse.Namespace) -> int:
    """Check the arguments, run the pipeline (it logs into WS/run.log), print its summary.

    T2MErrors propagate to ``t2m.cli.main``; nothing is written before the arguments are checked.
    """
    from t2m.pipeline import Pipeline

    cfg = load_config(getattr(args, "config", None), getattr(args, "overrides", []) or [])
    if args.every is not None:
        cfg.run.keyframe_every = int(args.every)
    if args.holdout is not None:
        cfg.run.holdout_every = int(args.holdout)
    if args.no_gate:
        cfg.mapping.no_gating = True
    if cfg.mapping.no_gating:
        cfg.odometry.use_gate = False
    if args.device is not None:
        cfg.mapping.device = args.device
    if args.mapping_mode is not None:
        cfg.run.mapping_mode = args.mapping_mode
    if args.mask_polarity is not None:
        cfg.rectify.mask_polarity = args.mask_polarity
    origins = apply_monocular_arguments(cfg, args)
    if args.every is not None:
        origins["run.keyframe_every"] = f"--every {args.every}"
    if args.holdout is not None:
        origins["run.holdout_every"] = f"--holdout {args.holdout}"
    cfg.validate(origins)
    from t2m.mapping.mapper import resolve_device

    resolve_device(cfg.mapping.device)  # `cuda` without a GPU: one line, before anything is written
    _check_observers(cfg, args)
    size = parse_size(args.size) if args.size is not None else None
    pipe = Pipeline(args.data, args.out, cfg, prior=args.prior, size=size, start=args.start, end=args.end,
                    resume=args.resume, overwrite=args.overwrite, inputs={"--config": args.config},
                    log_command=command_line(args, f"t2m run {args.data} --out {args.out}"))  # WS/run.log
    live = _start_view(pipe, args)
    try:
        _report(_run_observed(pipe, args, show_progress(cfg, args)), pipe.ws.root, monocular_note(cfg))
        _keep_viewing(live, args)
    finally:
        if live is not None:
            from t2m.viz.viewer import stop_live_viewer

            stop_live_viewer(live)
    return 0


def _check_observers(cfg: Any, args: argparse.Namespace) -> None:
    """``--rerun`` and ``--view``: one line each when they cannot work, before the workspace is made."""
    if args.rerun is not None:
        from t2m.viz.rerun import check_target

        if cfg.run.mapping_mode == "async":
            raise ConfigError("--rerun needs run.mapping_mode=sync (the viewer reads the map while the async "
                              "mapper changes it in its own thread)")

        check_target(args.rerun)  # a bad --rerun (or no rerun-sdk): before the workspace is made
    if args.view is not None:
        from t2m.viz.viewer import DEFAULT_HOST, check_port_free, check_viewer

        if not 0 < args.view < 65536:
            raise ConfigError(f"--view {args.view}: expected a port 1..65535")
        check_viewer()  # no viser: one line, before the workspace is made
        check_port_free(DEFAULT_HOST, args.view)


def _start_view(pipe: Any, args: argparse.Namespace) -> Any:
    """The live viewer's process (``--view``), or None."""
    if args.view is None:
        return None
    from t2m.viz.viewer import start_live_viewer

    print(f"t2m run: starting the viewer of {pipe.ws.root} on http://localhost:{args.view}", flush=True)
    return start_live_viewer(pipe.ws.root, port=args.view)


def _keep_viewing(live: Any, args: argparse.Namespace) -> None:
    """After the run, on a terminal: the viewer serves the finished workspace until Ctrl-C.

    Without a terminal on stdin (a script, a batch job) the viewer stops with the run.
    """
    import sys

    if live is None or live.poll() is not None or not sys.stdin.isatty():
        return
    from t2m.cli.main import Terminated

    print(f"t2m run: done; the viewer keeps serving {args.out} on http://localhost:{args.view} until Ctrl-C",
          flush=True)
    try:
        live.wait()
    except Terminated:
        raise
    except KeyboardInterrupt:
        print("t2m run: viewer stopped", flush=True)


def _run_observed(pipe: Any, args: argparse.Namespace, progress: bool) -> dict:
    """``pipe.run`` with the Rerun observer when ``--rerun`` asks for it."""
    viz = None
    if args.rerun is not None:
        from t2m.viz.rerun import RerunLogger

        viz = RerunLogger(pipe, args.rerun)
    try:
        if viz is None:
            return pipe.run(progress=progress)
        return pipe.run(progress=progress, on_frame=viz.on_frame)
    finally:
        if viz is not None:
            viz.close()


def _report(s: dict, root: Any, note: str = "") -> None:
    sec = s.get("seconds_median", {})
    print(f"t2m run: {s['frames']} frames, gate open on {s.get('gate_open', 0)}, "
          f"{s.get('n_gaussians', 0)} Gaussians, mean PSNR {_f(s.get('psnr_mean'))} dB"
          + (f", held-out PSNR {_f(s['psnr_holdout_mean'])} dB ({s['holdout_frames']} frames)"
             if "psnr_holdout_mean" in s else "") + note)
    print("t2m run: median s/frame: " + ", ".join(f"{k} {v:.3f}" for k, v in sec.items()))
    if s.get("held"):
        print("t2m run: held (pose kept for want of a measurement): "
              + ", ".join(f"{k} {n}" for k, n in s["held"].items()))
    written = [n for n in ("trajectory.tum", "gaussians.ply", "mesh.ply", "pointcloud.ply", "metrics.json",
                           "run.log") if (root / n).is_file()]
    print(f"t2m run: wrote {root} ({', '.join(written) or 'no outputs'}, ...)")
