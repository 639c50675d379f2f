"""``WS/metrics.json``: the figures of a run, merged by every stage that adds some.

One JSON object (indent 1): ``frames`` (per-frame records of ``t2m run``),
``summary``, ``exports``, ``eval`` (``t2m eval``), ... Each stage merges its
keys with :func:`update_metrics` and keeps the keys the others wrote; numpy
scalars and arrays are written as numbers and lists. A float that is not finite
(frame 0's ``sigma_theta``, a skipped frame's ``psnr``) is written as ``null``,
so the file is strict JSON; :func:`read_frame_records` turns ``null`` back into
``nan`` for computing.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from t2m.errors import InputError
from t2m.io.workspace import atomic_write_text, current_version

__all__ = ["METRICS_FILE", "read_metrics", "read_frame_records", "check_metrics", "update_metrics", "merge_metrics"]

#: File name of the metrics record in a workspace.
METRICS_FILE = "metrics.json"


def _parse(path: Path) -> dict[str, Any]:
    try:  # bare NaN / Infinity, as earlier versions wrote, are still read
        data = json.loads(current_version(path).read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise InputError(f"{path}: not valid JSON; move it away to let t2m write a new one") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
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


def check_metrics(ws: str | Path) -> None:
    """Raise now (before a long run) when an existing ``WS/metrics.json`` could not be merged into later."""
    path = Path(ws) / METRICS_FILE
    if path.exists():
        _parse(path)


def read_frame_records(ws: str | Path) -> list[dict[str, Any]]:
    """The per-frame records of ``t2m run`` (``metrics["frames"]``), with ``null`` figures back as ``nan``."""
    frames = read_metrics(ws).get("frames") or []
    return [{k: (float("nan") if v is None and k in _FLOAT_FIELDS else v) for k, v in f.items()} for f in frames]


_FLOAT_FIELDS = ("sigma_theta", "psnr")


def merge_metrics(ws: str | Path, key: str, value: Any) -> Path:
    """Set ``metrics[key] = value`` in ``WS/metrics.json`` atomically, keeping the other keys."""
    return update_metrics(ws, {key: value})


def update_metrics(ws: str | Path, update: dict[str, Any]) -> Path:
    """Merge ``update`` into ``WS/metrics.json`` atomically, keeping the keys other stages wrote.

    Raises:
        InputError: an existing ``metrics.json`` that is not a JSON object (it is left untouched).
    """
    path = Path(ws) / METRICS_FILE
    # inside deferred_renames the last write may still be pending: read that (a first write is not on disk yet)
    data: dict[str, Any] = _parse(path) if current_version(path).is_file() else {}
    data.update(update)
    atomic_write_text(path, json.dumps(strict_json(data), indent=1, allow_nan=False) + "\n")
    return path


def strict_json(o: Any) -> Any:
    """``o`` with numpy scalars / arrays as Python numbers / lists and every non-finite float as None."""
    if isinstance(o, dict):
        return {k: strict_json(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [strict_json(v) for v in o]
    if isinstance(o, np.ndarray):
        return strict_json(o.tolist())
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if o is None or isinstance(o, (str, int, float, bool)):
        return o
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
