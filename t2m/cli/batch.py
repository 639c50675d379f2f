"""``t2m batch MANIFEST --out DIR``: every sequence x setting of a manifest, each a `t2m run` (+ `t2m eval`), on Ray."""

from __future__ import annotations

import argparse
import sys
from typing import Any

EXIT_FAILED_CELLS = 1


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``batch`` on the ``t2m`` sub-command parser and return its parser."""
    p = subparsers.add_parser(
        "batch",
        help="many sequences x settings (priors, noise levels, ablations, seeds) on Ray, local or on a cluster",
        description=(
            "Run the cells of MANIFEST (YAML: sequences with optional prior and GT, and a grid of settings, prior "
            "levels and seeds; docs/batch.md), each one `t2m run` (+ `t2m eval` where GT exists) into "
            "DIR/<sequence>/<setting>/s<seed>/, as Ray tasks: by default on a local Ray instance sized to this "
            "machine (one cell per core), with --address auto or ray://HOST:10001 on an existing cluster. A "
            "finished cell is skipped on a rerun; a crashed or killed cell is retried (--retries); a cell that "
            "keeps failing is reported with its error, the others go on. Ctrl-C stops the running cells cleanly. "
            "Writes DIR/results.md, results.csv and results.json: per sequence x setting the median [min-max] "
            "over seeds of PSNR, SSIM, ATE, RPE and s/frame. --config / --set apply to every cell. "
            "Exit 1 when a cell failed. Needs the extra t2m[batch] (Ray)."
        ),
    )
    p.add_argument("manifest", metavar="MANIFEST", help="the batch manifest (YAML)")
    p.add_argument("--out", required=True, metavar="DIR", help="batch folder (cells, results.*)")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="an existing Ray cluster: auto, or ray://HOST:10001 (default: start a local Ray)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu",
                   help="mapper device of every cell; cuda asks Ray for one GPU per cell (default cpu)")
    p.add_argument("--cpus-per-cell", type=int, default=1, metavar="N",
                   help="CPUs Ray reserves for each cell, and its OpenMP / torch threads (default 1)")
    p.add_argument("--num-cpus", type=int, default=None, metavar="N",
                   help="CPUs of the local Ray instance (default: all of this machine's)")
    p.add_argument("--retries", type=int, default=None, metavar="N",
                   help="attempts after the first of a crashed or killed cell (default: the manifest's, else 2)")
    p.add_argument("--python", default=None, metavar="EXE",
                   help="the Python that runs each cell on the workers (default: the worker's own interpreter)")
    p.add_argument("--plan", action="store_true", help="list the cells and whether each is done; run nothing")
    return p


class _Printer:
    """One status line: rewritten in place on a terminal, a line per event elsewhere."""

    def __init__(self, quiet: bool):
        self.quiet, self.tty, self._last = quiet, sys.stderr.isatty(), ""

    def __call__(self, s: Any) -> None:
        if self.quiet:
            return
        eta = "" if s.eta_s is None else f", ETA {_hms(s.eta_s)}"
        line = (f"t2m batch: {s.done + s.skipped}/{s.total} done ({s.skipped} skipped), {s.running} running, "
                f"{s.queued} queued, {s.failed} failed, {_hms(s.elapsed_s)}{eta}")
        if self.tty:
            if s.last != self._last:
                print(f"\r\033[K  {s.last}", file=sys.stderr)
            print(f"\r\033[K{line}", end="", file=sys.stderr, flush=True)
        elif s.last != self._last:
            print(f"{line}  | {s.last}", file=sys.stderr, flush=True)
        self._last = s.last

    def close(self) -> None:
        if self.tty and not self.quiet:
            print(file=sys.stderr)


def _hms(sec: float) -> str:
    sec = int(round(sec))
    return f"{sec // 3600}:{sec // 60 % 60:02d}:{sec % 60:02d}" if sec >= 3600 else f"{sec // 60}:{sec % 60:02d}"


def _plan(manifest: Any, args: argparse.Namespace) -> int:
    from pathlib import Path

    from t2m.batch.cell import cell_done
    from t2m.batch.manifest import plan_cells, with_options

    out = args.out
    cells = plan_cells(with_options(manifest, getattr(args, "overrides", []) or [], getattr(args, "config", None)))
    for c in cells:
        done = cell_done(c.workspace(Path(out).absolute()), c.fingerprint(), c.gt is not None)
        print(f"{'done   ' if done else 'to run '} {c.key}")
    print(f"t2m batch: {len(cells)} cells")
    return 0


def run(args: argparse.Namespace) -> int:
    """Load the manifest, run the batch, print the table; T2MErrors propagate to ``t2m.cli.main``."""
    from t2m.batch import BatchOptions, load_manifest, run_batch

    manifest = load_manifest(args.manifest)
    if args.plan:
        return _plan(manifest, args)
    opts = BatchOptions(address=args.address, device=args.device, cpus_per_cell=args.cpus_per_cell,
                        retries=args.retries, python=[args.python] if args.python else None,
                        num_cpus=args.num_cpus, extra_overrides=tuple(getattr(args, "overrides", []) or []),
                        config=getattr(args, "config", None))
    printer = _Printer(args.quiet)
    try:
        res = run_batch(manifest, args.out, opts, progress=printer)
    except KeyboardInterrupt:
        printer.close()
        print(f"t2m batch: interrupted; finished cells are kept, the table of those is in {args.out}/results.md; "
              "run the same command to continue", file=sys.stderr)
        raise
    printer.close()
    print(res.table, end="")
    print(f"t2m batch: {len(res.done)}/{len(res.cells)} cells done, {len(res.failed)} failed, "
          f"{res.seconds:.0f} s; wrote {', '.join(str(p) for p in res.files)}")
    return EXIT_FAILED_CELLS if res.failed else 0
