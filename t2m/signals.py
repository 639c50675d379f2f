"""Keep Python's handlers of the stop signals when a native library installs its own.

``import pycolmap`` calls glog's ``InstallFailureSignalHandler``, which puts a
C++ stack-dump handler on SIGTERM (and SIGSEGV, SIGABRT, ...) over Python's: a
``t2m`` process stopped by ``timeout``, ``docker stop``, SLURM or a ``t2m
batch`` Ctrl-C then dumps a stack and dies without its clean-up (the workspace
lock, the temporaries). Python still *believes* its handler is installed
(``signal.getsignal``), so nothing notices. Every import of such a library goes
through :func:`import_native`, which re-installs, at the C level, the handler
Python holds for each of :data:`STOP_SIGNALS`. Crash signals (SIGSEGV, ...)
keep the library's dump handler: it reports a native crash, which is a bug.

Measured which libraries t2m loads change a handler (``sigaction`` before and
after the import): pycolmap (SIGTERM, SIGILL, SIGABRT, SIGBUS, SIGFPE,
SIGSEGV); open3d, gtsam, torch, cv2 and rerun none.

Nothing here imports a library itself; ``t2m.geometry`` may use it (it is
below every layer, as ``t2m.checks``).
"""

from __future__ import annotations

import importlib
import signal
import threading
from types import ModuleType

__all__ = ["STOP_SIGNALS", "import_native", "reclaim_signals"]

#: The signals that ask a process to stop, which t2m turns into a clean exit (``t2m.cli.main``).
STOP_SIGNALS = tuple(s for s in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)) if s is not None)

_checked: set[str] = set()


def reclaim_signals() -> bool:
    """Re-install Python's handler of each stop signal at the C level; False off the main thread (cannot)."""
    if threading.current_thread() is not threading.main_thread():
        return False
    for sig in STOP_SIGNALS:
        handler = signal.getsignal(sig)
        if handler is not None:  # None: installed outside Python, not ours to change
            signal.signal(sig, handler)
    return True


def import_native(name: str) -> ModuleType:
    """``importlib.import_module(name)``, then :func:`reclaim_signals` (once per module, from the main thread).

    Example:
        >>> import_native("math").sqrt(4.0)
        2.0
    """
    module = importlib.import_module(name)
    if name not in _checked and reclaim_signals():
        _checked.add(name)
    return module
