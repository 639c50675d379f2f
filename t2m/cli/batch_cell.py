"""``python -m t2m.cli.batch_cell SPEC``: one cell's commands in one interpreter (started by :mod:`t2m.batch.cell`).

In order, through t2m's own CLI (``t2m.cli.main.main``, so the cell is exactly
what a user would type): ``t2m perturb`` (prior level light / heavy, seeded),
``t2m run DATA --out WS --overwrite`` and, where the cell has ground truth,
``t2m eval WS --gt GT``, then ``t2m report WS`` (``WS/report.html``, linked
from the batch's results page). Its last write marks ``WS/metrics.json`` done (key
``batch``: the cell's fingerprint, seconds, peak RSS); the exit status is the
first non-zero one of the commands. One interpreter for the three spares two
imports of torch, Open3D and GTSAM per cell.
"""

from __future__ import annotations

import json
import os
import resource
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Any

PRIOR_FILE = "prior.tum"  # the perturbed prior of a light / heavy cell, in its workspace


def _die_with_parent() -> None:
    """SIGTERM when the process that started this one dies (a killed Ray worker): no orphaned run (Linux)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - no glibc
        pass


def _prior(spec: dict[str, Any], t2m: Any) -> tuple[str | None, int]:
    """The ``--prior`` of the run (None for level none) and the exit status of making it."""
    level = spec["prior_level"]
    if level == "none":
        return None, 0
    src = Path(spec["prior_source"])
    if src.is_dir():  # a sequence folder given as the GT: its groundtruth.txt
        src = src / "groundtruth.txt"
    if level == "clean":
        return str(src), 0
    out = str(Path(spec["ws"]) / PRIOR_FILE)
    return out, t2m(["perturb", str(src), "--level", level, "--seed", str(spec["seed"]), "--out", out, "-q"])


def _run_args(spec: dict[str, Any], prior: str | None) -> list[str]:
    args = ["run", spec["data"], "--out", spec["ws"], "--overwrite", "-q"]
    if spec.get("config"):
        args += ["--config", spec["config"]]
    for item in spec.get("overrides", []):
        args += ["--set", item]
    if prior is not None:
        args += ["--prior", prior]
    if spec.get("size"):
        args += ["--size", spec["size"]]
    if spec.get("device") and spec["device"] != "cpu":
        args += ["--device", spec["device"]]
    return args


def run_spec(spec: dict[str, Any]) -> int:
    """perturb -> run -> eval -> the done mark; returns the first non-zero exit status (0 when done)."""
    from t2m.cli.main import main as t2m
    from t2m.io.metrics import merge_metrics

    t0 = time.perf_counter()
    prior, rc = _prior(spec, t2m)
    if rc:
        return rc
    rc = t2m(_run_args(spec, prior))
    if rc:
        return rc
    if spec.get("gt"):
        rc = t2m(["eval", spec["ws"], "--gt", spec["gt"], "-q"])
        if rc:
            return rc
    # the cell's page (linked from DIR/results.md); a convenience: a failure is logged, not the cell's
    if t2m(["report", spec["ws"], "-q"] + (["--gt", spec["gt"]] if spec.get("gt") else [])):
        print("t2m batch: the cell's report.html was not written (the line above says why)", file=sys.stderr)
    merge_metrics(spec["ws"], "batch", {
        "fingerprint": spec["fingerprint"], "cell": spec["key"], "seconds": time.perf_counter() - t0,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "threads": spec["threads"],
        "host": socket.gethostname(), "pid": os.getpid()})
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    _die_with_parent()
    spec = json.loads(argv[0])
    import torch

    torch.set_num_threads(int(spec["threads"]))
    return run_spec(spec)


if __name__ == "__main__":
    sys.exit(main())
