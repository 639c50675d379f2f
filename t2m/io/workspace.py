"""Atomic file writes and the workspace folder a run fills.

Every file t2m writes goes through :func:`atomic_write` : the content is
written to a temporary file in the same folder, flushed and fsynced, then
renamed over the target, so an interrupted run leaves either the old file or
the new one, never a torn one.
"""

from __future__ import annotations

import contextlib
import contextvars
import errno
import io
import logging
import os
import random
import re
import tempfile
from pathlib import Path
from typing import IO, Callable, Iterator

import numpy as np

from t2m.errors import InputError

log = logging.getLogger(__name__)


#: A temporary file of an atomic write: ``.<name>.<8 random chars>.tmp`` (+ the target's extension for
#: :func:`atomic_write_by_name`); what a killed process leaves behind, removed by :func:`remove_orphaned_temporaries`.
TEMP_PATTERN = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp(\.[A-Za-z0-9]{1,8})?$")

# The renames an open :func:`deferred_renames` block holds back: {target: temporary}.
_PENDING: contextvars.ContextVar[dict[Path, str] | None] = contextvars.ContextVar("t2m_pending_renames",
                                                                                  default=None)


def write_error(path: str | Path, exc: OSError) -> InputError:
    """The one-line error of a failed write: the path and the OS reason (e.g. "No space left on device")."""
    return InputError(f"{path}: cannot write ({exc.strerror or exc})")


def _file_mode() -> int:
    """0666 less the process umask: the mode ``open()`` gives a new file."""
    try:  # Linux: read it without changing it (os.umask is process-wide, racy under threads)
        with open("/proc/self/status", encoding="ascii") as f:
            mask = next(int(line.split()[1], 8) for line in f if line.startswith("Umask:"))
    except (OSError, StopIteration, ValueError):
        mask = os.umask(0o022)
        os.umask(mask)
    return 0o666 & ~mask


def check_output_file(path: str | Path, option: str) -> Path:
    """Refuse an output file that cannot be written, before any work starts; returns it as a Path.

    The nearest existing folder above it must be a folder (``afile/out.rrd`` is refused) in which a
    file can be created: a temporary file is made and removed there, which finds a read-only file
    system or a missing permission as the real write would (and, unlike ``os.access``, for root too).

    Raises:
        InputError: ``<option> <path>: <problem>``.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{option} {path}: is a folder; name a file")
    for parent in path.parents:
        if not parent.exists():
            continue
        if not parent.is_dir():
            raise InputError(f"{option} {path}: {parent} is a file, not a folder")
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent)
            os.close(fd)
            os.unlink(tmp)
        except OSError as exc:
            raise InputError(f"{option} {path}: cannot write in {parent} ({exc.strerror or exc})") from None
        break
    return path


def _mkdir(folder: Path) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{folder}: cannot create this folder ({exc.strerror or exc})") from None


@contextlib.contextmanager
def _temp_sibling(path: Path, suffix: str = ".tmp") -> Iterator[tuple[int, str]]:
    """``(fd, name)`` of a new temporary file beside ``path``; renamed over ``path`` on success.

    The body must close ``fd`` (or hand it to ``os.fdopen``) and leave complete,
    fsynced content in the file; on any exception the temporary file is removed
    and ``path`` is untouched. An OSError (no space left, read-only, permission)
    becomes an InputError naming ``path`` and the OS reason. Inside
    :func:`deferred_renames` the rename waits for the end of the block.
    """
    _mkdir(path.parent)
    names: list[str] = []  # the name is held before the file exists: a Ctrl-C at its creation removes it
    try:
        fd = _create_temporary(path, suffix, names)
        tmp = names[-1]
        os.fchmod(fd, _file_mode())  # 0600 -> what the umask gives any other new file
        yield fd, tmp
        pending = _PENDING.get()
        if pending is None:
            os.replace(tmp, path)
        else:
            earlier = pending.pop(path, None)
            if earlier is not None:
                os.unlink(earlier)
            pending[path] = tmp
    except BaseException as exc:
        if names:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(names[-1])
        if isinstance(exc, OSError):
            raise write_error(path, exc) from None
        raise


_TEMP_CHARS = "abcdefghijklmnopqrstuvwxyz0123456789_"
_TEMP_RANDOM = random.Random()  # seeded from the OS: names differ between processes


def _create_temporary(path: Path, suffix: str, names: list[str]) -> int:
    """The fd of a new file ``.<name>.<8 random chars><suffix>`` beside ``path`` (mode 0600).

    Unlike ``tempfile.mkstemp`` the name is appended to ``names`` (the caller's) before the file
    is created: a KeyboardInterrupt that lands as the file is created, before this returns, is
    caught by the caller's clean-up, which removes ``names[-1]``.
    """
    for _ in range(100):
        names.append(str(path.parent / f".{path.name}.{''.join(_TEMP_RANDOM.choices(_TEMP_CHARS, k=8))}{suffix}"))
        try:
            return os.open(names[-1], os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:  # someone else's: not ours to remove
            names.pop()
    raise FileExistsError(errno.EEXIST, f"no unused temporary name beside {path.name}")


@contextlib.contextmanager
def deferred_renames() -> Iterator[None]:
    """Write a group of files all or nothing: every atomic write in the block renames at its end.

    The temporaries are written (and fsynced) as the block runs; only when it
    completes are they renamed over their targets (a rename needs no space).
    When the block fails (no space left on device, any exception) every
    temporary is removed and all the targets keep their earlier content, so a
    workspace never holds a mix of old and new outputs. Blocks nest (the outer
    one commits). Read a file written earlier in the block with
    :func:`current_version`.
    """
    if _PENDING.get() is not None:
        yield
        return
    token = _PENDING.set({})
    pending = _PENDING.get()
    try:
        yield
        for target, tmp in list(pending.items()):
            try:
                os.replace(tmp, target)
            except OSError as exc:
                raise write_error(target, exc) from None
            del pending[target]
    finally:
        for tmp in pending.values():
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        _PENDING.reset(token)


def current_version(path: str | Path) -> Path:
    """``path``, or the temporary holding its new content while a :func:`deferred_renames` block is open."""
    pending = _PENDING.get()
    tmp = None if pending is None else pending.get(Path(path))
    return Path(tmp) if tmp is not None else Path(path)


def remove_orphaned_temporaries(root: str | Path) -> list[Path]:
    """Remove the temporaries of atomic writes a killed process left under ``root`` (:data:`TEMP_PATTERN`).

    Only t2m's own temporary names are touched; call it while holding the
    workspace lock (:meth:`Workspace.lock`), so no live writer owns them.
    Returns the files removed.
    """
    removed = []
    for folder, _, names in os.walk(root):
        for name in names:
            if TEMP_PATTERN.match(name):
                p = Path(folder) / name
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()
                    removed.append(p)
    if removed:
        log.info("removed %d temporary file(s) an interrupted process left in %s", len(removed), root)
    return removed


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary sibling of ``path`` for writing; rename it over ``path`` on success.

    On an exception the temporary file is removed and ``path`` is untouched.

    Example:
        >>> with atomic_write("/tmp/t2m_example.txt", "w") as f:
        ...     _ = f.write("hello")
    """
    if mode not in ("w", "wb"):
        raise InputError(f"atomic_write: mode must be 'w' or 'wb', got {mode!r}")
    with _temp_sibling(Path(path)) as (fd, _):
        with os.fdopen(fd, mode, **({"encoding": "utf-8", "newline": "\n"} if mode == "w" else {})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())


def atomic_write_by_name(path: str | Path, write: Callable[[str], bool]) -> Path:
    """Run a writer that takes a file *name* (Open3D's) on a temporary sibling, then rename it over ``path``.

    The temporary name keeps ``path``'s extension, from which such writers pick
    the format.

    Args:
        path: the target file.
        write: ``write(tmp_name) -> bool`` (e.g. ``lambda p: o3d.io.write_point_cloud(p, pc)``).

    Raises:
        InputError: the writer reported failure or the folder is not writable;
            ``path`` is then untouched.
    """
    path = Path(path)
    try:
        with _temp_sibling(path, suffix=".tmp" + path.suffix) as (fd, tmp):
            os.close(fd)
            if not write(tmp):
                raise InputError(f"{path}: could not write this file")
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
    except OSError as exc:
        raise InputError(f"{path}: cannot write ({exc.strerror or exc})") from None
    return path


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_write(path, "w") as f:
        f.write(text)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_write(path, "wb") as f:
        f.write(data)


def atomic_save_npy(path: str | Path, array: np.ndarray) -> None:
    """``np.save`` to ``path`` atomically (``path`` should end in .npy)."""
    buf = io.BytesIO()
    np.save(buf, np.asarray(array), allow_pickle=False)
    atomic_write_bytes(path, buf.getvalue())


def atomic_save_npz(path: str | Path, **arrays: np.ndarray) -> None:
    """``np.savez_compressed`` to ``path`` atomically (``path`` should end in .npz)."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    atomic_write_bytes(path, buf.getvalue())


def atomic_write_image(path: str | Path, image: np.ndarray) -> None:
    """Encode an image with OpenCV by the extension of ``path`` and write it atomically.

    Args:
        image: (H, W) uint8/uint16 grey, or (H, W, 3) uint8 **RGB** (converted to BGR here).
    """
    import cv2

    path = Path(path)
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, enc = cv2.imencode(path.suffix or ".png", img)
    if not ok:
        raise InputError(f"{path}: OpenCV could not encode an image of shape {img.shape} dtype {img.dtype}")
    atomic_write_bytes(path, enc.tobytes())


LOCK_FILE = ".t2m.lock"


class WorkspaceBusy(InputError):
    """Another live t2m process holds the workspace lock."""


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def _read_pid(path: Path) -> int | None:
    try:
        return int(path.read_text(encoding="ascii").split()[0])
    except (OSError, ValueError, IndexError):
        return None


class WorkspaceLock:
    """An exclusive lock on a workspace: ``WS/.t2m.lock`` holding the owner's pid.

    On POSIX an ``flock`` on the file is the lock, so the kernel releases it when
    the process dies however it dies (SIGKILL included); a lock file left by a
    dead process (its pid no longer running) is taken over with a log line.
    Without ``fcntl`` the file's existence is the lock and a dead pid in it is stale.
    """

    def __init__(self, root: Path):
        self.path = root / LOCK_FILE
        self._fd: int | None = None

    def _busy(self, pid: int | None) -> WorkspaceBusy:
        who = f"pid {pid}" if pid is not None else "another process"
        return WorkspaceBusy(f"{self.path.parent}: in use by another t2m run ({who} holds {self.path}); "
                             "wait for it to finish or use another --out")

    def acquire(self) -> "WorkspaceLock":
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX
            return self._acquire_exclusive_create()
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, _file_mode())
            except OSError as exc:
                raise InputError(f"{self.path.parent}: output folder is not writable "
                                 f"({exc.strerror or exc})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise self._busy(_read_pid(self.path)) from None
            try:  # the holder before us may have removed the file after we opened it: lock the current one
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        self._fd = fd
        self._claim(_read_pid(self.path))
        return self

    def _acquire_exclusive_create(self) -> "WorkspaceLock":  # pragma: no cover - not POSIX
        try:
            self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL, _file_mode())
        except FileExistsError:
            pid = _read_pid(self.path)
            if pid is not None and _pid_alive(pid):
                raise self._busy(pid) from None
            os.unlink(self.path)
            return self._acquire_exclusive_create()
        self._claim(None)
        return self

    def _claim(self, previous: int | None) -> None:
        if previous is not None and previous != os.getpid():
            log.info("%s: stale lock of pid %d (no longer running) taken over", self.path, previous)
        try:
            os.ftruncate(self._fd, 0)
            os.write(self._fd, f"{os.getpid()}\n".encode())
            os.fsync(self._fd)
        except OSError as exc:  # a full disk: the lock is held (flock), but say why the run cannot go on
            self.release()
            raise write_error(self.path, exc) from None

    def release(self) -> None:
        if self._fd is None:
            return
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)  # while still holding it: a waiter re-checks the inode
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> "WorkspaceLock":
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


class Workspace:
    """The output folder of a run (layout in DESIGN.md, "Workspace").

    Args:
        root: the folder; created when missing.
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if self.root.exists() and not self.root.is_dir():
            raise InputError(f"{self.root}: workspace path exists and is not a folder")
        _mkdir(self.root)

    def path(self, *parts: str) -> Path:
        """A path inside the workspace; parent folders are created."""
        p = self.root.joinpath(*parts)
        _mkdir(p.parent)
        return p

    def frame_path(self, folder: str, index: int, ext: str) -> Path:
        """``WS/<folder>/NNNNNN.<ext>`` for frame ``index``."""
        return self.path(folder, f"{index:06d}.{ext.lstrip('.')}")

    def lock(self) -> WorkspaceLock:
        """The workspace's exclusive lock (a context manager; :class:`WorkspaceBusy` when another run holds it)."""
        return WorkspaceLock(self.root)
