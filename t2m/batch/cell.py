"""One cell of ``t2m batch``, on the machine that runs it: a subprocess, its log, its verdict.

:func:`run_cell` is the body of the Ray task. It runs ``python -m t2m.cli.batch_cell
SPEC`` (the cell's ``t2m perturb`` / ``t2m run`` / ``t2m eval``, one interpreter)
with the thread count of the task's CPUs, appends the subprocess's output to
``WS/batch.log`` and turns its exit status into one of:

* success: the child marked ``WS/metrics.json`` done (key ``batch``, the cell's
  fingerprint) as its very last write, so a cell killed at any point before it
  is not done, whatever half of a run it left;
* :class:`CellFailed`: exit 2 or missing input, a user error that the same input
  repeats: not retried, reported with the ``t2m: error:`` line;
* :class:`CellCrashed`: killed by a signal, or any other exit status: retried by
  Ray (``retry_exceptions``), like the death of the worker itself.

The subprocess gets SIGTERM when the task is cancelled (Ctrl-C of the batch)
and, through ``PR_SET_PDEATHSIG``, when the worker dies, so no orphaned run
keeps a core busy.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from t2m.errors import InputError

__all__ = ["CellFailed", "CellCrashed", "run_cell", "cell_done", "thread_env"]

EXIT_INPUT = 2  # t2m's exit status for a user error
POLL_S = 0.25  # s between two looks at the subprocess (a cancel is seen within this)
GRACE_S = 30.0  # after SIGTERM, the subprocess has this long to leave its files whole before SIGKILL
ATTEMPT_TAG = "=== t2m batch"


class CellFailed(Exception):
    """The cell's input is wrong (exit 2, a missing path): retrying would fail the same way."""


class CellCrashed(Exception):
    """The cell's process was killed or crashed: Ray retries it."""


def thread_env(threads: int, base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a cell's subprocess: ``threads`` OpenMP / BLAS / torch threads, passive waits.

    ``OMP_WAIT_POLICY=PASSIVE``: an OpenMP thread that spins while it waits takes a
    core from the cell beside it.
    """
    env = dict(os.environ if base is None else base)
    for key in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
        env[key] = str(threads)
    env["OMP_WAIT_POLICY"] = "PASSIVE"
    return env


def cell_done(ws: str | Path, fingerprint: str, needs_eval: bool) -> bool:
    """True when ``WS/metrics.json`` (t2m's own reader) says this cell finished: its batch mark, run and eval."""
    from t2m.io.metrics import read_metrics

    try:
        m = read_metrics(ws)
    except InputError:  # missing or torn: not done
        return False
    mark = m.get("batch")
    return (isinstance(mark, dict) and mark.get("fingerprint") == fingerprint and "exports" in m
            and "summary" in m and (not needs_eval or "eval" in m))


def _attempt(log_path: Path, batch_id: str) -> int:
    """1 + the attempts of this batch already in the cell's log."""
    from t2m.io.batch import read_cell_log

    lines = read_cell_log(log_path).splitlines()
    return 1 + sum(1 for line in lines if line.startswith(ATTEMPT_TAG) and f" batch {batch_id} " in line)


def _error_line(lines: list[str]) -> str:
    errors = [s for s in lines if s.startswith("t2m: error:") or s.startswith("t2m: ")]
    return (errors or lines or ["(no output)"])[-1].strip()


def _wait_for_lock(ws: Path, timeout: float = GRACE_S + 15.0) -> None:
    """Wait until no process holds ``WS/.t2m.lock``: the run of an attempt whose worker died gets SIGTERM
    (``PR_SET_PDEATHSIG``) and may still be leaving when Ray starts the next attempt."""
    from t2m.io.workspace import WorkspaceBusy, WorkspaceLock

    if not ws.is_dir():
        return
    t_end = time.monotonic() + timeout
    while True:
        try:
            WorkspaceLock(ws).acquire().release()
            return
        except WorkspaceBusy:
            if time.monotonic() > t_end:
                return  # `t2m run` itself then says who holds it (exit 2)
            time.sleep(0.5)


def _wait(proc: subprocess.Popen) -> int:
    """Wait for the subprocess; on a cancel (KeyboardInterrupt) SIGTERM it, give it GRACE_S, then SIGKILL.

    Polled: Ray cancels a task with ``_thread.interrupt_main()``, which runs the SIGINT handler only between
    bytecodes, never inside a blocking ``waitpid``.
    """
    try:
        while True:
            try:
                return proc.wait(POLL_S)
            except subprocess.TimeoutExpired:
                continue
    except BaseException:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(GRACE_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        raise


def run_cell(spec: dict[str, Any], batch_id: str, python: list[str] | None = None) -> dict[str, Any]:
    """Run one cell (the Ray task's body); returns {attempt, seconds, host} or raises CellFailed / CellCrashed.

    Args:
        spec: :func:`t2m.batch.engine.cell_spec` (workspace, data, prior, overrides, threads, ...).
        batch_id: the id of this ``t2m batch`` invocation (attempts are counted per invocation).
        python: the command that starts Python on this machine (default: this worker's interpreter).
    """
    from t2m.io.batch import CELL_LOG, cell_log_tail, open_cell_log

    ws = Path(spec["ws"])
    log_path = ws / CELL_LOG
    attempt = _attempt(log_path, batch_id)
    host = socket.gethostname()
    key = spec["key"]
    for what, p in (("sequence", spec["data"]), ("prior", spec.get("prior_source")), ("gt", spec.get("gt"))):
        if p is not None and (what != "prior" or spec["prior_level"] != "none") and not Path(p).exists():
            raise CellFailed(f"{what} {p}: not found on {host}")
    cmd = list(python or [sys.executable]) + ["-m", "t2m.cli.batch_cell", json.dumps(spec)]
    _wait_for_lock(ws)
    t0 = time.perf_counter()
    with open_cell_log(log_path) as log:
        start = log.tell()
        log.write(f"{ATTEMPT_TAG} {key} batch {batch_id} attempt {attempt} on {host} "
                  f"({time.strftime('%Y-%m-%d %H:%M:%S')}, {spec['threads']} thread(s))\n")
        log.flush()
        try:
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    env=thread_env(int(spec["threads"])))
        except OSError as exc:
            raise CellFailed(f"cannot start {cmd[0]} on {host} ({exc.strerror or exc})") from None
        try:
            rc = _wait(proc)
        except BaseException:
            log.write(f"{ATTEMPT_TAG} {key} attempt {attempt}: cancelled after {time.perf_counter() - t0:.1f} s "
                      f"(the subprocess got SIGTERM, exit {proc.returncode})\n")
            raise
        tail = cell_log_tail(log_path, start, 40)
        log.write(f"{ATTEMPT_TAG} {key} attempt {attempt}: exit {rc} after {time.perf_counter() - t0:.1f} s\n")
    where = f"attempt {attempt} (log {log_path})"
    if rc == EXIT_INPUT:
        raise CellFailed(f"{where}: {_error_line(tail)}")
    if rc < 0:
        raise CellCrashed(f"{where}: killed by {signal.Signals(-rc).name}")
    if rc != 0:
        raise CellCrashed(f"{where}: exit {rc}: {_error_line(tail)}")
    return {"attempt": attempt, "seconds": time.perf_counter() - t0, "host": host}
