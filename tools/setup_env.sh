#!/usr/bin/env bash
# Idempotent set-up used by `make setup` (and so by `make demo` / `make test`):
# Debian libusb-1.0-0 for Open3D, a .venv, the CPU torch wheel first, then t2m.
set -euo pipefail
cd "$(dirname "$0")/.."

PY="${PYTHON:-python3}"
VENV="${VENV:-.venv}"

# Open3D's wheel links libusb-1.0; Debian minimal images lack it.
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1\.0\.so\.0'; then
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
        echo "setup: installing Debian package libusb-1.0-0 (needed by Open3D)"
        apt-get update -qq >/dev/null
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null
    else
        echo "setup: Open3D needs libusb-1.0; install it with: sudo apt-get install libusb-1.0-0" >&2
        exit 1
    fi
fi

# The browser tests (tests/viz/test_browser.py) drive Debian's Chromium headless through Playwright,
# which is never let download a browser of its own.
if ! command -v chromium >/dev/null || ! command -v chromedriver >/dev/null; then
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
        echo "setup: installing Debian packages chromium chromium-driver (the browser tests)"
        apt-get update -qq >/dev/null
        if ! DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null; then
            echo "setup: could not install chromium; the browser tests will be skipped" >&2
        fi
    else
        echo "setup: no chromium; the browser tests will be skipped (sudo apt-get install chromium chromium-driver)" >&2
    fi
fi

if [ ! -x "$VENV/bin/python" ]; then
    echo "setup: creating $VENV"
    "$PY" -m venv "$VENV"
fi
# torch first, pinned: the CPU build lies on disk; an unpinned torch would pull CUDA.
if ! "$VENV/bin/python" -c 'import torch, sys; sys.exit(torch.__version__.split("+")[0] != "2.13.0")' 2>/dev/null; then
    echo "setup: installing torch==2.13.0 (CPU)"
    "$VENV/bin/pip" install -q torch==2.13.0
fi
echo "setup: installing t2m and its dependencies"
"$VENV/bin/pip" install -q -e '.[dev,viz,batch]'  # viz: rerun-sdk, viser, playwright; batch: Ray (t2m batch)
