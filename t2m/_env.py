"""OpenMP settings of the ``t2m`` entry point, applied before anything imports torch.

torch's CPU kernels (and the rasterizer's C++ extension, which shares torch's
libgomp pool) run on OpenMP. libgomp reads its environment once, when torch
loads it, so these must be in ``os.environ`` before ``import torch``:

- ``OMP_WAIT_POLICY=PASSIVE``: idle pool threads sleep instead of spinning.
  With the default policy a thread waiting at a barrier spins for up to
  ~300 000 iterations; when another process takes a core, the spinning threads
  and the working ones fight for it and an iteration can get 10× slower
  (``docs/rasterizer.md``, "Measured speed"). A value the user set is kept.
- ``OMP_NUM_THREADS``: the CPUs this process may run on — its affinity mask
  (``taskset``, ``docker --cpuset-cpus``), capped by a cgroup v2 CPU quota
  (``docker --cpus``, Kubernetes limits) — instead of torch's default (every
  physical core of the machine, whatever the container allows). ``T2M_THREADS``
  sets it for t2m alone; a user's ``OMP_NUM_THREADS`` is kept.

Only the command line applies this (``t2m.cli`` imports it first, and
``python -m t2m`` goes through ``t2m.cli.main``): ``import t2m`` from a
library or a notebook changes no environment variable. Programs that import
t2m can call :func:`configure_openmp` themselves before ``import torch``.

The entry point also sets glibc's allocator thresholds (:func:`configure_malloc`): each
mapper iteration allocates and frees a dozen image-sized buffers (a 640×480 RGB float
image is 3.7 MB), and with glibc's defaults such blocks go back to the kernel when freed
(``mmap`` above the threshold, ``brk`` trimming of the heap's top) and come back as
zeroed pages on the next write: 130–1900 page faults and 0.6–7.5 ms of system time per
iteration, measured (``docs/rasterizer.md``, "Page faults"). Keeping freed blocks up to
32 MB in the heap removes them.

This module must not import torch (or anything that does); a test pins it.
"""

from __future__ import annotations

import math
import os

__all__ = ["configure_openmp", "configure_malloc", "usable_cpus", "WAIT_POLICY", "THREADS_VAR"]

# The policy set when the user has not chosen one.
WAIT_POLICY = "PASSIVE"
# Thread count for t2m alone (wins over the automatic count, not over OMP_NUM_THREADS).
THREADS_VAR = "T2M_THREADS"

_CGROUP_CPU_MAX = "/sys/fs/cgroup/cpu.max"

# glibc mallopt parameters (malloc.h) and the values the entry point sets
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
MMAP_THRESHOLD = 32 * 1024 * 1024  # glibc's largest allowed value on 64-bit (HEAP_MAX_SIZE / 2)
TRIM_THRESHOLD = 256 * 1024 * 1024  # free memory kept at the heap's top before it is returned
_MALLOC_VARS = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "GLIBC_TUNABLES")


def _cgroup_quota(path: str = _CGROUP_CPU_MAX) -> int | None:
    """CPUs allowed by a cgroup v2 quota (``cpu.max`` = "quota period", or "max period"); None if none."""
    try:
        with open(path, encoding="ascii") as f:
            quota, period = f.read().split()[:2]
    except (OSError, ValueError):
        return None
    if quota == "max":
        return None
    try:
        q, p = int(quota), int(period)
    except ValueError:
        return None
    return max(1, math.ceil(q / p)) if q > 0 and p > 0 else None


def usable_cpus(cgroup_cpu_max: str = _CGROUP_CPU_MAX) -> int:
    """CPUs this process may use: the affinity mask, capped by a cgroup v2 quota; at least 1."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        n = os.cpu_count() or 1
    quota = _cgroup_quota(cgroup_cpu_max)
    return max(1, min(n, quota) if quota else n)


def _positive_int(value: str | None) -> int | None:
    try:
        n = int(str(value).strip())
    except (TypeError, ValueError):
        return None
    return n if n >= 1 else None


def configure_openmp(environ: dict[str, str] | None = None) -> dict[str, str]:
    """Set ``OMP_WAIT_POLICY`` and ``OMP_NUM_THREADS`` in ``environ`` (default ``os.environ``) unless set.

    Must run before torch is imported to have an effect (libgomp reads the
    environment once). ``T2M_THREADS`` (a positive int) gives the thread count
    when ``OMP_NUM_THREADS`` is not set; an invalid value is ignored (the
    automatic count is used) and said so in ``"warning"``, which the command line logs.

    Returns:
        ``{"OMP_WAIT_POLICY": ..., "OMP_NUM_THREADS": ..., "source": "user" | "T2M_THREADS" | "auto"}``,
        what the process runs with and where the thread count came from, and ``"warning"`` when
        ``T2M_THREADS`` was set to something else than a positive integer.
    """
    env = os.environ if environ is None else environ
    if not env.get("OMP_WAIT_POLICY"):
        env["OMP_WAIT_POLICY"] = WAIT_POLICY
    if env.get("OMP_NUM_THREADS"):
        source = "user"
    elif _positive_int(env.get(THREADS_VAR)) is not None:
        env["OMP_NUM_THREADS"] = str(_positive_int(env.get(THREADS_VAR)))
        source = THREADS_VAR
    else:
        env["OMP_NUM_THREADS"] = str(usable_cpus())
        source = "auto"
    out = {"OMP_WAIT_POLICY": env["OMP_WAIT_POLICY"], "OMP_NUM_THREADS": env["OMP_NUM_THREADS"], "source": source}
    given = env.get(THREADS_VAR)
    if given is not None and _positive_int(given) is None:
        out["warning"] = (f"{THREADS_VAR}={given!r}: not a positive integer, ignored (threads: "
                          f"{env['OMP_NUM_THREADS']}, {'OMP_NUM_THREADS' if source == 'user' else 'the usable CPUs'})")
    return out


def configure_malloc(environ: dict[str, str] | None = None, libc: object | None = None) -> dict[str, object]:
    """Keep freed image-sized blocks in glibc's heap: ``mallopt`` of the mmap and trim thresholds.

    Takes effect at once, for later allocations (unlike the environment variables, which
    glibc reads at start-up). Skipped when the user tuned the allocator
    (``MALLOC_MMAP_THRESHOLD_``, ``MALLOC_TRIM_THRESHOLD_`` or ``GLIBC_TUNABLES`` set),
    when ``T2M_MALLOC=0``, and where the C library is not glibc (``mallopt`` missing).

    Returns:
        ``{"applied": bool, "why": str}``, what was done and why.
    """
    env = os.environ if environ is None else environ
    if env.get("T2M_MALLOC", "").strip() == "0":
        return {"applied": False, "why": "T2M_MALLOC=0"}
    user = [v for v in _MALLOC_VARS if env.get(v)]
    if user:
        return {"applied": False, "why": f"set by the user ({', '.join(user)})"}
    if libc is None:
        import ctypes
        try:
            libc = ctypes.CDLL(None)
            libc.gnu_get_libc_version  # noqa: B018 - glibc only
        except (OSError, AttributeError):
            return {"applied": False, "why": "not glibc"}
    try:
        ok = libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1 and libc.mallopt(
            _M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
    except AttributeError:
        return {"applied": False, "why": "no mallopt"}
    return {"applied": bool(ok), "why": "mallopt" if ok else "mallopt refused the values"}
