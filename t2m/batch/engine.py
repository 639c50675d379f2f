"""Run a manifest's cells on Ray: local by default, an existing cluster with ``address``.

:func:`run_batch` plans the cells, skips the finished ones (``WS/metrics.json``
marked done by the cell itself, with the same fingerprint), submits the others
as Ray tasks (``num_cpus`` = the cell's threads, ``num_gpus=1`` with
``device="cuda"``), retries a crashed or killed cell up to ``retries`` times
(Ray's own ``max_retries`` / ``retry_exceptions``), reports progress, and
writes the table (:mod:`t2m.batch.results`) whatever happened to the cells;
a cell that keeps failing is in the table's failures with its error, the others
are in the table. Ctrl-C cancels the cells that run (each subprocess gets
SIGTERM and leaves its files whole), writes the table of the finished ones and
raises KeyboardInterrupt: the same command continues where it stopped.

Ray is optional (``pip install 't2m[batch]'``); without it :class:`RayMissing`
(exit 2 in the CLI) says so. The sequences, the manifest's files and ``DIR``
must be at the same paths on every node of a cluster (a shared file system),
and t2m installed in the workers' Python.
"""

from __future__ import annotations

import logging
import os
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from t2m.batch.cell import CellCrashed, CellFailed, cell_done, run_cell
from t2m.batch.manifest import MAX_RETRIES, Cell, Manifest, plan_cells
from t2m.errors import InputError, T2MError

__all__ = ["RayMissing", "BatchOptions", "Progress", "BatchResult", "run_batch", "cell_spec", "import_ray",
           "INSTALL_HINT"]

log = logging.getLogger(__name__)

INSTALL_HINT = "pip install 't2m[batch]'  (or: pip install 'ray[client]>=2.61,<2.62')"
DEFAULT_RETRIES = 2
CANCEL_WAIT_S = 45.0  # after Ctrl-C: how long the cancelled cells get to stop (their subprocess: 30 s)


class RayMissing(T2MError):
    """``t2m batch`` needs Ray, the optional extra ``t2m[batch]``."""


def import_ray() -> Any:
    """``import ray``, or :class:`RayMissing` with the install command."""
    try:
        import ray
    except ImportError as exc:
        raise RayMissing(f"t2m batch runs its cells on Ray, which is not installed ({exc}); install it with: "
                         f"{INSTALL_HINT}") from None
    return ray


@dataclass
class BatchOptions:
    """How to run: where (``address``), on what (``device``, ``cpus_per_cell``), how often to retry."""

    address: str | None = None  # None: a local Ray sized to this machine; "auto" / "ray://host:10001": a cluster
    device: str = "cpu"  # cpu | cuda (each cell then asks Ray for one GPU)
    cpus_per_cell: int = 1  # CPUs Ray reserves for a cell, and its OpenMP / torch threads
    retries: int | None = None  # attempts after the first of a crashed / killed cell (None: manifest, else 2)
    python: list[str] | None = None  # how a worker starts Python for a cell (None: the worker's own interpreter)
    num_cpus: int | None = None  # local Ray only: its CPUs (None: os.cpu_count())
    extra_overrides: tuple[str, ...] = ()  # --set for every cell, after the manifest's
    config: str | None = None  # --config instead of the manifest's


@dataclass
class Progress:
    """Where a batch stands (passed to the progress callback)."""

    total: int
    skipped: int = 0  # finished before this invocation
    done: int = 0  # finished now
    failed: int = 0
    running: int = 0  # submitted and not finished, at most the slots the cluster has for cells
    queued: int = 0
    elapsed_s: float = 0.0
    eta_s: float | None = None
    last: str = ""  # the last event, e.g. "done seq_a/full/s0 (38 s)"


@dataclass
class BatchResult:
    """What :func:`run_batch` leaves: each cell's state, and the result files."""

    cells: list[Cell]
    done: dict[str, dict[str, Any]] = field(default_factory=dict)  # key -> {attempt, seconds, host} (or skipped)
    failed: dict[str, str] = field(default_factory=dict)  # key -> error
    files: list[Path] = field(default_factory=list)
    interrupted: bool = False
    seconds: float = 0.0
    table: str = ""  # results.md


def _options_for(manifest: Manifest, opts: BatchOptions) -> Manifest:
    from t2m.batch.manifest import with_options

    return with_options(manifest, opts.extra_overrides, opts.config)


def cell_spec(cell: Cell, out: Path, threads: int, device: str) -> dict[str, Any]:
    """What the cell's subprocess gets (JSON): the cell, its workspace, threads, device, fingerprint."""
    from dataclasses import asdict

    spec = asdict(cell)
    spec.update(key=cell.key, ws=str(cell.workspace(out)), threads=threads, device=device,
                fingerprint=cell.fingerprint(), overrides=list(cell.overrides))
    return spec


def _check_options(opts: BatchOptions) -> None:
    if opts.device not in ("cpu", "cuda"):
        raise InputError(f"--device {opts.device!r}: expected cpu or cuda")
    if not 1 <= int(opts.cpus_per_cell) <= 1024:
        raise InputError(f"--cpus-per-cell {opts.cpus_per_cell}: expected 1..1024")
    if opts.retries is not None and not 0 <= int(opts.retries) <= MAX_RETRIES:
        raise InputError(f"--retries {opts.retries}: expected 0..{MAX_RETRIES}")
    if opts.num_cpus is not None and not 1 <= int(opts.num_cpus) <= 4096:
        raise InputError(f"--num-cpus {opts.num_cpus}: expected 1..4096")


def _start_ray(ray: Any, opts: BatchOptions) -> bool:
    """Connect to or start Ray; True when this call started it (and so shuts it down)."""
    if ray.is_initialized():
        return False
    kw: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    try:
        if opts.address:
            ray.init(address=opts.address, **kw)
        else:
            ray.init(num_cpus=opts.num_cpus or os.cpu_count() or 1, **kw)
    except (ConnectionError, ValueError, RuntimeError) as exc:
        where = opts.address or "a local Ray instance"
        raise InputError(f"--address {where}: cannot start or reach Ray ({str(exc).splitlines()[0]})") from None
    return True


def _slots(ray: Any, opts: BatchOptions) -> int:
    res = ray.cluster_resources()
    n = int(res.get("CPU", 1) // opts.cpus_per_cell)
    if opts.device == "cuda":
        n = min(n, int(res.get("GPU", 0)))
    return max(n, 0)


def _error_text(exc: BaseException) -> str:
    """One line for a failed cell: our own message, else the first line of Ray's."""
    for cls in (CellFailed, CellCrashed):
        if isinstance(exc, cls):
            cause = getattr(exc, "cause", None)
            return str(cause if isinstance(cause, cls) else exc).strip().splitlines()[-1]
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"


def run_batch(manifest: Manifest, out: str | Path, opts: BatchOptions | None = None,
              progress: Callable[[Progress], None] | None = None) -> BatchResult:
    """Run every unfinished cell of ``manifest`` into ``out``; write ``out/results.{md,csv,json}``.

    Raises:
        RayMissing: Ray is not installed.
        InputError: bad options, a manifest entry overridden badly, Ray unreachable.
        KeyboardInterrupt: after Ctrl-C, once the running cells stopped and the table was written.
    """
    from t2m.batch.results import write_table

    opts = opts or BatchOptions()
    _check_options(opts)
    manifest = _options_for(manifest, opts)
    ray = import_ray()
    out = Path(out).absolute()
    cells = plan_cells(manifest)
    result = BatchResult(cells=cells)
    t0 = time.perf_counter()
    retries = opts.retries if opts.retries is not None else (
        manifest.retries if manifest.retries is not None else DEFAULT_RETRIES)
    todo = []
    for c in cells:
        if cell_done(c.workspace(out), c.fingerprint(), c.gt is not None):
            result.done[c.key] = {"skipped": True}
        else:
            todo.append(c)
    state = Progress(total=len(cells), skipped=len(cells) - len(todo))
    owned = _start_ray(ray, opts) if todo else False  # before anything is written: Ray unreachable -> exit 2
    try:
        if owned and _slots(ray, opts) == 0:  # a local instance never grows (a cluster's autoscaler may)
            res = ray.cluster_resources()
            raise InputError(f"--cpus-per-cell {opts.cpus_per_cell} --device {opts.device}: the local Ray has "
                             f"{res.get('CPU', 0):g} CPU(s) and {res.get('GPU', 0):g} GPU(s); no cell would start")
        if todo:
            _execute(ray, todo, out, opts, retries, result, state, progress, t0)
    except KeyboardInterrupt:
        result.interrupted = True
        result.seconds = time.perf_counter() - t0
        result.files = write_table(manifest, cells, out, result)  # the finished cells' table
        raise
    finally:
        if owned:
            ray.shutdown()
    result.seconds = time.perf_counter() - t0
    result.files = write_table(manifest, cells, out, result)
    return result


def _execute(ray: Any, todo: list[Cell], out: Path, opts: BatchOptions, retries: int, result: BatchResult,
             state: Progress, progress: Callable[[Progress], None] | None, t0: float) -> None:
    """Submit ``todo`` and collect it; on Ctrl-C cancel what runs and wait for it to stop."""
    batch_id = uuid.uuid4().hex[:12]
    task = ray.remote(run_cell)
    gpus = 1 if opts.device == "cuda" else 0
    refs = {}
    for c in todo:
        spec = cell_spec(c, out, int(opts.cpus_per_cell), opts.device)
        ref = task.options(num_cpus=int(opts.cpus_per_cell), num_gpus=gpus, max_retries=int(retries),
                           retry_exceptions=[CellCrashed], name=f"t2m-batch {c.key}").remote(spec, batch_id,
                                                                                              opts.python)
        refs[ref] = c
    slots = _slots(ray, opts)
    pending = list(refs)
    finished_s: list[float] = []
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=1.0)
            for ref in ready:
                c = refs[ref]
                try:
                    r = ray.get(ref)
                    result.done[c.key] = r
                    state.done += 1
                    state.last = f"done {c.key} ({r['seconds']:.0f} s, attempt {r['attempt']})"
                except Exception as exc:  # noqa: BLE001 - a cell's failure is reported, never hides the others
                    result.failed[c.key] = _error_text(exc)
                    state.failed += 1
                    state.last = f"FAILED {result.failed[c.key]}"
                finished_s.append(time.perf_counter() - t0)
            _tick(state, len(pending), slots, t0, finished_s, progress)
    except KeyboardInterrupt:
        log.warning("interrupted: cancelling %d cell(s); finished cells are kept, rerun to continue", len(pending))
        for ref in pending:
            ray.cancel(ref, force=False)
        ray.wait(pending, num_returns=len(pending), timeout=CANCEL_WAIT_S)
        raise


def _tick(state: Progress, pending: int, slots: int, t0: float, finished_s: list[float],
          progress: Callable[[Progress], None] | None) -> None:
    state.running = min(pending, slots)
    state.queued = pending - state.running
    state.elapsed_s = time.perf_counter() - t0
    n = state.done + state.failed
    # the rate of the cells finished in this invocation, parallelism included
    state.eta_s = state.elapsed_s / n * pending if n else None
    if progress is not None:
        progress(state)
