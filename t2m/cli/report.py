"""``t2m report WS``: one self-contained HTML page of a run (figures inside the file; no network to open it)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from t2m.cli.common import check_out_file, require_workspace


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``report`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "report",
        help="one self-contained HTML page of a run: summary, trajectory vs GT, PSNR, gate, pose graph, timings",
        description=(
            "Write WS/report.html (or --out): the run's command and configuration, the summary table, the "
            "trajectory (vs ground truth when the sequence has groundtruth.txt, or --gt) and ATE per frame, PSNR / "
            "sharpness / depth error per frame, the gate timeline with sigma_theta and held frames, input | render "
            "| depth of the best and worst frames, the pose graph, timings per stage and the warnings of run.log. "
            "The page needs no network: styles and figures are inside the file. See docs/viewer.md."
        ),
    )
    p.add_argument("ws", metavar="WS", help="workspace of `t2m run`")
    p.add_argument("--out", default=None, metavar="FILE.html", help="the page (default WS/report.html)")
    p.add_argument("--gt", default=None, metavar="PATH",
                   help="ground truth: a sequence folder or a TUM / KITTI file (default: the run's sequence's "
                        "groundtruth.txt, when it has one)")
    p.add_argument("--data", default=None, metavar="DIR",
                   help="the sequence's new place, when it moved since the run (also $T2M_DATA)")
    return p


def run(args: argparse.Namespace) -> int:
    """Write the page and print where; T2MErrors propagate to ``t2m.cli.main``."""
    from t2m.viz.report import write_report

    ws = require_workspace(Path(args.ws), f"t2m run DATA --out {args.ws}")
    if args.out is not None:
        check_out_file(Path(args.out))
    done = write_report(ws, args.out, gt=args.gt, data=args.data)
    missing = [k for k, ok in done["figures"].items() if not ok]
    print(f"t2m report: {done['path']} ({done['bytes'] / 1e3:.0f} kB, {len(done['figures']) - len(missing)} of "
          f"{len(done['figures'])} figures" + (f"; not drawn: {', '.join(missing)}" if missing else "")
          + f", {len(done['warnings'])} warning(s))")
    return 0
