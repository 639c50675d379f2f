"""``python -m t2m``: the ``t2m`` command line (``t2m.cli`` sets the OpenMP defaults before torch loads)."""

import sys

from t2m.cli.main import main

if __name__ == "__main__":
    sys.exit(main())
