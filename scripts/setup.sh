#!/usr/bin/env bash
# Set up voxslam on a fresh Debian machine (idempotent): the system library Open3D
# needs, a virtual environment in .venv, the pinned packages and voxslam itself.
# Usage: scripts/setup.sh [--test]   (--test also installs the test/benchmark tools)
set -euo pipefail
cd "$(dirname "$0")/.."

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
    echo "[setup] installing libusb-1.0-0 (needed by Open3D on headless Linux)"
    if [ "$(id -u)" -ne 0 ]; then SUDO=sudo; else SUDO=; fi
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
fi

PYTHON="${PYTHON:-$(command -v python3.11 || command -v python3)}"
if [ ! -x .venv/bin/python ]; then
    echo "[setup] creating .venv with $($PYTHON --version)"
    "$PYTHON" -m venv .venv
fi

reqs=(environment.txt)
if [ "${1:-}" = "--test" ]; then reqs+=(tests/requirements.txt); fi
stamp=".venv/.installed-$(cat "${reqs[@]}" pyproject.toml | sha256sum | cut -c1-16)"
if [ ! -f "$stamp" ]; then
    echo "[setup] installing pinned packages from ${reqs[*]} (first run takes a few minutes)"
    .venv/bin/python -m pip install -q --upgrade pip
    args=(); for r in "${reqs[@]}"; do args+=(-r "$r"); done
    .venv/bin/python -m pip install -q "${args[@]}"
    .venv/bin/python -m pip install -q --no-deps -e .
    .venv/bin/python -m ipykernel install --sys-prefix --name python3 >/dev/null
    touch "$stamp"
fi
