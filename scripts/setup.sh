#!/usr/bin/env bash
# Set up pie-deploy on a fresh Linux machine with Python 3.11: system library for the RealSense driver,
# a virtual environment in .venv, and the package with its test extras (editable, so calibration/,
# policies/ and scenarios/ are read from this checkout), at the versions pinned in constraints.txt.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null || PYTHON=python3

# librealsense (pyrealsense2) needs libusb-1.0 at import time.
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
    if [ "$(id -u)" = 0 ]; then
        (apt-get update -qq && apt-get install -y -qq libusb-1.0-0) >/dev/null
    elif command -v sudo >/dev/null; then
        (sudo apt-get update -qq && sudo apt-get install -y -qq libusb-1.0-0) >/dev/null
    else
        echo "warning: libusb-1.0-0 is not installed; the RealSense driver will not load" >&2
    fi
fi

[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
# Exact versions from constraints.txt (the ranges are in pyproject.toml; scripts/lock.sh refreshes the pins).
.venv/bin/python -m pip install -q --disable-pip-version-check -c constraints.txt -e '.[dev]'
