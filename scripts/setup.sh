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

# A full disk otherwise shows up as an OSError deep in pip's output. The figures are what
# .venv took here (base about 0.7 GB, with torch about 2.9 GB) plus room for pip's unpacking.
case ",$extras," in
    *,dev,*|*,train,*|*,maskrcnn,*) need_mb=3500 ;;
    *) need_mb=1200 ;;
esac
for dir in . "${TMPDIR:-/tmp}"; do
    free_mb=$(df -Pm "$dir" | awk 'NR == 2 {print $4}')
    if [ -n "$free_mb" ] && [ "$free_mb" -lt "$need_mb" ]; then
        echo "setup: only ${free_mb} MB free on $(cd "$dir" && pwd) (the filesystem of $(df -P "$dir" | awk 'NR == 2 {print $6}')); installing${extras:+ [$extras]} needs about ${need_mb} MB" >&2
        exit 1
    fi
done

python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
if [ -n "$extras" ]; then
    .venv/bin/python -m pip install -q -e ".[$extras]"
else
    .venv/bin/python -m pip install -q -e .
fi
echo "setup: done (.venv)" >&2
