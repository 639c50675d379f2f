"""The ``t2m`` command line (entry point ``t2m.cli.main:main``, also ``python -m t2m``).

Importing this package sets t2m's OpenMP defaults (``OMP_WAIT_POLICY=PASSIVE``,
a thread count from the usable CPUs; see :mod:`t2m._env`) before any stage
module imports torch, and glibc's allocator thresholds (:func:`t2m._env.configure_malloc`);
variables the user set are kept.
"""

from t2m._env import configure_malloc, configure_openmp

OPENMP = configure_openmp()  # before torch: libgomp reads the environment once, at load
MALLOC = configure_malloc()  # freed image buffers stay in the heap (no page faults per iteration)
