"""``WS/run.log``: what a ``t2m run`` / ``odometry`` / ``map`` printed, plus its debug detail.

:func:`workspace_log` is a context manager the CLI wraps a stage in. For its
duration a :class:`logging.FileHandler` on the root logger writes, with a UTC
time stamp, every ``t2m.*`` record from DEBUG up and other libraries' records
from INFO up into ``WS/run.log``; what the stage prints on stdout goes there
too (and still to the terminal). The console keeps its own level (``-q``,
``-v``): the root logger is lowered to DEBUG only for the file. On the way out
the handler is removed and stdout restored; an exception is logged before it
propagates (a :class:`~t2m.errors.T2MError` as its one ``t2m: error:`` line,
anything else with its traceback).

Every invocation appends to the log, headed by its command line: a run that
is refused (a workspace holding another run, a failed resume check) must not
erase the log of the run that is there.
"""

from __future__ import annotations

import contextlib
import logging
import sys
import time
from pathlib import Path
from typing import Iterator, TextIO

from t2m.errors import InputError, T2MError

#: Format of a run.log line: UTC time, level initial, logger, message.
LOG_FORMAT = "%(asctime)s.%(msecs)03dZ %(levelname).1s %(name)s: %(message)s"
LOG_NAME = "run.log"


class _Tee:
    """A text stream that writes to the terminal's stream and to the log."""

    def __init__(self, stream: TextIO, log: logging.Logger):
        self._stream, self._log, self._buf = stream, log, ""

    def write(self, text: str) -> int:
        n = self._stream.write(text)
        self._buf += text
        while "\n" in self._buf:
            line, self._buf = self._buf.split("\n", 1)
            self._log.info("%s", line)
        return n

    def flush(self) -> None:
        self._stream.flush()

    def close_line(self) -> None:
        if self._buf:
            self._log.info("%s", self._buf)
            self._buf = ""

    def __getattr__(self, name: str):  # isatty, encoding, fileno, ... of the real stream
        return getattr(self._stream, name)


class _File(logging.Filter):
    """t2m's own records from DEBUG, everybody else's from INFO (matplotlib, PIL... are chatty at DEBUG)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return record.name.split(".")[0] in ("t2m", "__main__") or record.levelno >= logging.INFO


@contextlib.contextmanager
def workspace_log(ws: str | Path, command: str) -> Iterator[Path]:
    """Log into ``ws/run.log`` for the duration of the ``with`` block (module docstring).

    Args:
        ws: the workspace folder (created when missing).
        command: what is being run, for the first line (e.g. ``"t2m run DATA --out WS"``).

    Yields:
        The log's path.

    Raises:
        InputError: the workspace folder cannot be created or the log not opened.
    """
    from t2m import __version__

    path = Path(ws) / LOG_NAME
    if Path(ws).exists() and not Path(ws).is_dir():
        raise InputError(f"{ws}: is a file, not a workspace folder")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handler = logging.FileHandler(path, mode="a", encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot write the run log ({exc.strerror or exc})") from None
    fmt = logging.Formatter(LOG_FORMAT, datefmt="%Y-%m-%dT%H:%M:%S")
    fmt.converter = time.gmtime
    handler.setFormatter(fmt)
    handler.setLevel(logging.DEBUG)
    handler.addFilter(_File())
    root = logging.getLogger()
    old_level = root.level
    pinned = [h for h in root.handlers if h.level == logging.NOTSET]
    for h in pinned:  # the console keeps the level it had through the root logger
        h.setLevel(old_level)
    root.addHandler(handler)
    root.setLevel(logging.DEBUG)
    # the log's own lines (stdout, banner, the error) go to the file only, not again to the console
    log = logging.getLogger("t2m.runlog")
    log.propagate = False
    log.setLevel(logging.DEBUG)
    log.addHandler(handler)
    out = _Tee(sys.stdout, log.getChild("stdout"))
    old_stdout, sys.stdout = sys.stdout, out
    log.debug("%s (t2m %s, Python %s)", command, __version__, sys.version.split()[0])
    failed = True
    try:
        yield path
        failed = False
    except T2MError as exc:
        log.error("t2m: error: %s", exc)
        raise
    except BaseException:
        log.exception("t2m: stopped by an exception")
        raise
    finally:
        out.close_line()
        sys.stdout = old_stdout
        root.removeHandler(handler)
        log.removeHandler(handler)
        try:
            handler.close()  # flushes: a full disk fails here
        except OSError as exc:
            if not failed:  # else the error already on its way is the one to report
                raise InputError(f"{path}: cannot write the run log ({exc.strerror or exc})") from None
        finally:
            root.setLevel(old_level)
            for h in pinned:
                h.setLevel(logging.NOTSET)
