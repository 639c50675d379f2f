"""The ``t2m`` command line (entry point ``t2m.cli.main:main``, also ``python -m t2m``).

Importing this package sets t2m's OpenMP defaults (``OMP_WAIT_POLICY=PASSIVE``,
a thread count from the usable CPUs; see :mod:`t2m._env`) before any stage
module imports torch; variables the user set are kept.
"""

from t2m._env import configure_openmp

OPENMP = configure_openmp()  # before torch: libgomp reads the environment once, at load
