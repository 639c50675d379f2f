"""``WS/metrics.json``: the figures of a run, merged by every stage that adds some.

One JSON object (indent 1): ``frames`` (per-frame records of ``t2m run``),
``summary``, ``exports``, ``eval`` (``t2m eval``), ... Each stage merges its
keys with :func:`update_metrics` and keeps the keys the others wrote; numpy
scalars and arrays are written as numbers and lists.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from t2m.errors import InputError
from t2m.io.workspace import atomic_write_text

__all__ = ["METRICS_FILE", "read_metrics", "update_metrics", "merge_metrics"]

#: File name of the metrics record in a workspace.
METRICS_FILE = "metrics.json"


def _parse(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise InputError(f"{path}: not valid JSON; move it away to let t2m write a new one") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object")
    return data


def read_metrics(ws: str | Path) -> dict[str, Any]:
    """The parsed ``WS/metrics.json``.

    Raises:
        InputError: the file is missing, not valid JSON or not a JSON object.
    """
    path = Path(ws) / METRICS_FILE
    if not path.is_file():
        raise InputError(f"{path}: not found (written by `t2m run`, `t2m eval`)")
    return _parse(path)


def merge_metrics(ws: str | Path, key: str, value: Any) -> Path:
    """Set ``metrics[key] = value`` in ``WS/metrics.json`` atomically, keeping the other keys."""
    return update_metrics(ws, {key: value})


def update_metrics(ws: str | Path, update: dict[str, Any]) -> Path:
    """Merge ``update`` into ``WS/metrics.json`` atomically, keeping the keys other stages wrote.

    Raises:
        InputError: an existing ``metrics.json`` that is not a JSON object (it is left untouched).
    """
    path = Path(ws) / METRICS_FILE
    data: dict[str, Any] = _parse(path) if path.is_file() else {}
    data.update(update)
    atomic_write_text(path, json.dumps(data, indent=1, default=_json_default) + "\n")
    return path


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
