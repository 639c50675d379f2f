"""The files of ``t2m batch``: the manifest (YAML), each cell's log, the results table.

``t2m/batch`` plans and runs the cells; every file it reads or writes goes
through here. The results (``DIR/results.{md,csv,json}``) are written
atomically, so an interrupted batch leaves the previous table whole.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO, Any

import yaml

from t2m.errors import InputError
from t2m.io.workspace import atomic_write_text

__all__ = ["read_manifest", "open_cell_log", "read_cell_log", "cell_log_tail", "write_results", "RESULTS_STEM",
           "CELL_LOG"]

#: ``DIR/results.md``, ``.csv``, ``.json``.
RESULTS_STEM = "results"
#: Each cell's log (every attempt appended): ``DIR/<sequence>/<setting>/s<seed>/batch.log``.
CELL_LOG = "batch.log"


class _DuplicateKey(yaml.YAMLError):
    def __init__(self, key: Any, line: int):
        super().__init__(f"duplicate key {key!r}")
        self.key, self.line = key, line


class _UniqueKeyLoader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):  # libyaml's parser where installed
    """PyYAML's safe loader refusing a key given twice in one mapping (it keeps the last one silently)."""

    def construct_mapping(self, node: Any, deep: bool = False) -> dict:
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            try:
                repeated = key in seen
            except TypeError:  # an unhashable key: the base class reports it
                break
            if repeated:
                raise _DuplicateKey(key, key_node.start_mark.line + 1)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def read_manifest(path: str | Path) -> dict[str, Any]:
    """The parsed manifest, a YAML mapping; an InputError naming the file (and the line) otherwise.

    A key given twice in one mapping (two ``settings:`` blocks, a setting named twice) is an
    error naming it and its line: YAML parsers keep the last one and drop the rest silently.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: manifest not found" if not p.exists() else f"{p}: is not a file")
    try:
        data = yaml.load(p.read_bytes().decode("utf-8-sig"), Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader)
    except _DuplicateKey as exc:
        raise InputError(f"{p}: key {exc.key!r} given twice (line {exc.line}); each key once") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{p}: not UTF-8 text (byte {exc.start}); a manifest is a YAML text file") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise InputError(f"{p}: not valid YAML{at} ({exc.__class__.__name__})") from None
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror or exc})") from None
    if not isinstance(data, dict):
        raise InputError(f"{p}: expected a YAML mapping with `sequences:` (see docs/batch.md), "
                         f"got {type(data).__name__}")
    return data


def open_cell_log(path: str | Path) -> IO[str]:
    """``path`` opened for appending (its folder created): the cell's subprocess writes into it."""
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        return open(p, "a", encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{p}: cannot write the cell's log ({exc.strerror or exc})") from None


def read_cell_log(path: str | Path) -> str:
    """The cell's log as text ('' when it is missing or unreadable)."""
    try:
        return Path(path).read_bytes().decode("utf-8", "replace")
    except OSError:
        return ""


def cell_log_tail(path: str | Path, since: int = 0, lines: int = 6) -> list[str]:
    """The last ``lines`` lines written to the log after byte offset ``since`` ([] when unreadable)."""
    try:
        with open(path, "rb") as f:
            f.seek(since)
            text = f.read().decode("utf-8", "replace")
    except OSError:
        return []
    return [s for s in text.splitlines() if s.strip()][-lines:]


def write_results(out: str | Path, markdown: str, csv_text: str, record: dict[str, Any]) -> list[Path]:
    """Write ``DIR/results.md``, ``results.csv`` and ``results.json`` atomically; returns their paths."""
    root = Path(out)
    paths = [root / f"{RESULTS_STEM}.{ext}" for ext in ("md", "csv", "json")]
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{root}: cannot create the batch folder ({exc.strerror or exc})") from None
    atomic_write_text(paths[0], markdown)
    atomic_write_text(paths[1], csv_text)
    atomic_write_text(paths[2], json.dumps(record, indent=1, allow_nan=False) + "\n")
    return paths
