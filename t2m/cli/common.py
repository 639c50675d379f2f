"""Helpers shared by the stage modules of the ``t2m`` CLI (parsing only, no math)."""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from t2m.config import Config, load_config
from t2m.errors import InputError

_SIZE_RE = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")


def parse_size(text: str) -> tuple[int, int]:
    """``"320x256"`` -> (320, 256); anything else is an InputError naming ``--size``."""
    m = _SIZE_RE.match(text or "")
    if not m:
        raise InputError(f"--size {text!r}: expected WIDTHxHEIGHT in pixels, e.g. 320x256")
    w, h = int(m.group(1)), int(m.group(2))
    if w <= 0 or h <= 0:
        raise InputError(f"--size {text!r}: width and height must be positive")
    return w, h


def workspace_config(args: argparse.Namespace, ws: Path) -> Config:
    """The configuration of a stage run on ``ws``: ``--config`` or ``WS/config.yaml``, then ``--set``."""
    path = getattr(args, "config", None)
    if path is None and (Path(ws) / "config.yaml").is_file():
        path = Path(ws) / "config.yaml"
    return load_config(path, getattr(args, "overrides", []) or [])


def require_workspace(ws: Path, producer: str) -> Path:
    """``ws`` must be a folder; else an InputError saying which stage makes it."""
    ws = Path(ws)
    if not ws.is_dir():
        raise InputError(f"{ws}: workspace not found: run `{producer}` first")
    return ws


def show_progress(cfg: Config, args: argparse.Namespace) -> bool:
    """tqdm on only on a terminal, when the config allows it and without --quiet."""
    return bool(cfg.logging.progress and not getattr(args, "quiet", False) and sys.stderr.isatty())
