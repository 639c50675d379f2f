"""Helpers shared by the stage modules of the ``t2m`` CLI (parsing only, no math)."""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import sys
from pathlib import Path
from typing import Any, Iterator

from t2m.config import MAX_IMAGE_SIDE, MIN_IMAGE_SIDE, Config, load_config
from t2m.errors import InputError

_SIZE_RE = re.compile(r"^\s*(\d{1,9})\s*[xX]\s*(\d{1,9})\s*$")

# Path arguments that must not be empty (``Path("")`` is the current folder): dest -> how the CLI names it.
PATH_ARGS = {"data": "DATA", "ws": "WS", "poses": "POSES", "out": "--out", "gt": "--gt", "prior": "--prior",
             "config": "--config"}


def parse_size(text: str) -> tuple[int, int]:
    """``"320x256"`` -> (320, 256); anything else is an InputError naming ``--size``.

    Each side must be in ``MIN_IMAGE_SIDE..MAX_IMAGE_SIDE`` (16..8192 px).
    """
    m = _SIZE_RE.match(text or "")
    if not m:
        raise InputError(f"--size {text!r}: expected WIDTHxHEIGHT in pixels, e.g. 320x256")
    w, h = int(m.group(1)), int(m.group(2))
    if not (MIN_IMAGE_SIDE <= w <= MAX_IMAGE_SIDE and MIN_IMAGE_SIDE <= h <= MAX_IMAGE_SIDE):
        raise InputError(
            f"--size {text!r}: width and height must be {MIN_IMAGE_SIDE}..{MAX_IMAGE_SIDE} px, got {w}x{h}"
        )
    return w, h


def check_paths(args: argparse.Namespace) -> None:
    """Refuse an empty path argument (``--out ''`` would write into the current folder)."""
    for dest, name in PATH_ARGS.items():
        value = getattr(args, dest, None)
        if isinstance(value, str) and not value.strip():
            raise InputError(f"{name} {value!r}: empty path (name a file or folder; '.' for the current one)")


def check_out_file(out: Path, option: str = "--out") -> None:
    """An output file's folder must be a folder (or creatable): ``afile/p.txt`` is an InputError, not EEXIST."""
    for parent in Path(out).parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"{option} {out}: {parent} is a file, not a folder")
            return


def stage_config(args: argparse.Namespace) -> Config:
    """``--config`` then ``--set``, loaded and validated (for stages without a workspace config)."""
    return load_config(getattr(args, "config", None), getattr(args, "overrides", []) or [])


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


def command_line(args: argparse.Namespace, fallback: str) -> str:
    """The command line as typed (every option: --config, --set, --rerun, --device, ...), shell-quoted.

    ``fallback`` when the arguments did not come through :func:`t2m.cli.main.main` (a direct call).
    """
    import shlex

    argv = getattr(args, "argv", None)
    return shlex.join(["t2m", *argv]) if argv else fallback


@contextlib.contextmanager
def locked_workspace(ws: str | Path, fresh: bool = False, overwrite: bool = False,
                     inputs: dict[str, Any] | None = None) -> Iterator[Path]:
    """Hold ``WS/.t2m.lock`` for a stage that writes into ``ws``; yields the folder (created when missing).

    Every stage that writes into a workspace runs inside this, as ``t2m run`` does: a second
    process into the same folder fails at once (:class:`~t2m.io.workspace.WorkspaceBusy`), and the
    temporaries a killed process left are removed. ``fresh`` (a stage that starts a workspace:
    ``rectify``, ``odometry``) also applies the fresh-workspace rule of ``t2m run``
    (:func:`t2m.pipeline.check_fresh_workspace`: another run's outputs refused unless ``overwrite``,
    an input inside an output always refused).
    """
    from t2m.io.workspace import Workspace, remove_orphaned_temporaries

    w = Workspace(ws)
    with w.lock():
        remove_orphaned_temporaries(w.root)
        if fresh:
            from t2m.pipeline import check_fresh_workspace

            check_fresh_workspace(w.root, overwrite, inputs)
        yield w.root


def check_sequence(data: str | Path, cfg: Any, size: tuple[int, int] | None = None) -> None:
    """Open and close the sequence ``data`` (its reader's one-line error when it cannot be read).

    Called before a stage's ``--overwrite`` removes anything: a wrong DATA must not cost the earlier run.
    """
    if cfg.monocular.enabled:
        from t2m.io.monocular import open_mono_sequence as opener
    else:
        from t2m.io.sources import open_sequence as opener
    with opener(data, size=size):
        pass


def inside(path: str | Path, folder: str | Path) -> bool:
    """``path`` is ``folder`` or lies under it (both resolved)."""
    p, f = os.path.realpath(path), os.path.realpath(folder)
    return p == f or p.startswith(f.rstrip(os.sep) + os.sep)
