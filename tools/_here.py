"""Make a tool import the ``t2m`` of its own checkout, and its subprocesses too.

A script's ``sys.path[0]`` is its own folder (``tools/``), not the checkout, so
``python tools/bench_x.py`` run from a second checkout (a ``git worktree`` of
another revision, for a side-by-side timing) imported the ``t2m`` that the
virtual environment's editable install points at — the main checkout's — and
a "before against after" compared one tree with itself (2026-12-24: two such
sets of ``tools/bench_rasterizer.py`` gave "ratios" of 0.76 and 0.83 that were
this VM's noise). Importing this module first puts the checkout at the front of
``sys.path`` and of ``PYTHONPATH`` (which the tools' worker processes and
``python -m t2m`` / ``t2m`` subprocesses inherit).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

if not sys.path or sys.path[0] != str(ROOT):
    sys.path.insert(0, str(ROOT))
_rest = os.environ.get("PYTHONPATH", "")
if _rest.split(os.pathsep)[0] != str(ROOT):
    os.environ["PYTHONPATH"] = str(ROOT) + (os.pathsep + _rest if _rest else "")
