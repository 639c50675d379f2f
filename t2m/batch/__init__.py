"""``t2m batch``: many sequences x settings, each a ``t2m run`` (+ ``t2m eval``), on Ray.

* :mod:`t2m.batch.manifest`: the YAML manifest, checked, planned into cells;
* :mod:`t2m.batch.engine`: the cells as Ray tasks, local or on a cluster, resumable, retried;
* :mod:`t2m.batch.cell`: one cell on its worker (a subprocess, its log, its verdict);
* :mod:`t2m.cli.batch_cell` (CLI layer): the subprocess (``t2m perturb`` / ``run`` / ``eval`` in one interpreter);
* :mod:`t2m.batch.results`: the table, median [min-max] over seeds.

Ray is imported only when a batch runs (the optional extra ``t2m[batch]``). See docs/batch.md.
"""

from t2m.batch.engine import BatchOptions, BatchResult, Progress, RayMissing, run_batch
from t2m.batch.manifest import Cell, Manifest, load_manifest, parse_manifest, plan_cells

__all__ = ["BatchOptions", "BatchResult", "Progress", "RayMissing", "run_batch", "Cell", "Manifest",
           "load_manifest", "parse_manifest", "plan_cells"]
