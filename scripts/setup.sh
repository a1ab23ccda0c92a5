#!/usr/bin/env bash
# Sets up spdpose in ./.venv: the system library open3d needs (libusb-1.0), then the package.
# Usage: scripts/setup.sh [extras]   e.g. scripts/setup.sh dev
set -euo pipefail
cd "$(dirname "$0")/.."
extras="${1:-}"

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
    echo "setup: installing libusb-1.0 (needed by open3d)" >&2
    if [ "$(id -u)" = "0" ]; then
        apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || { apt-get update -qq && apt-get install -y -qq libusb-1.0-0; }
    elif command -v sudo >/dev/null 2>&1; then
        sudo apt-get install -y -qq libusb-1.0-0 || { sudo apt-get update -qq && sudo apt-get install -y -qq libusb-1.0-0; }
    else
        echo "setup: please install libusb-1.0 (Debian/Ubuntu: apt-get install libusb-1.0-0)" >&2
        exit 1
    fi
fi

python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
if [ -n "$extras" ]; then
    .venv/bin/python -m pip install -q -e ".[$extras]"
else
    .venv/bin/python -m pip install -q -e .
fi
echo "setup: done (.venv)" >&2
