#!/usr/bin/env bash
# Set up voxslam on a fresh Debian machine (idempotent): the system library Open3D
# needs, a virtual environment in .venv, the pinned packages and voxslam itself.
# Usage: scripts/setup.sh [--test | --bench]
#   --test   also installs the test tools (into .venv)
#   --bench  builds .venv-bench instead: environment.txt and the test tools with the pins of
#            benchmarks/requirements.txt, for the peers of benchmarks/suite.py (kiss-slam's
#            map_closures needs an older numpy than environment.txt pins)
set -euo pipefail
cd "$(dirname "$0")/.."

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
    echo "[setup] installing libusb-1.0-0 (needed by Open3D on headless Linux)"
    if [ "$(id -u)" -ne 0 ]; then SUDO=sudo; else SUDO=; fi
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
fi

PYTHON="${PYTHON:-$(command -v python3.11 || command -v python3)}"
VENV=.venv
reqs=(environment.txt)
case "${1:-}" in
    --test) reqs+=(tests/requirements.txt) ;;
    --bench) VENV=.venv-bench; reqs+=(tests/requirements.txt benchmarks/requirements.txt) ;;
esac
if [ ! -x "$VENV/bin/python" ]; then
    echo "[setup] creating $VENV with $($PYTHON --version)"
    "$PYTHON" -m venv "$VENV"
fi

stamp="$VENV/.installed-$(cat "${reqs[@]}" pyproject.toml | sha256sum | cut -c1-16)"
if [ ! -f "$stamp" ]; then
    echo "[setup] installing pinned packages from ${reqs[*]} into $VENV (first run takes a few minutes)"
    "$VENV/bin/python" -m pip install -q --upgrade pip
    args=()
    if [ "$VENV" = .venv-bench ]; then
        # benchmarks/requirements.txt re-pins some of environment.txt's packages: drop those lines
        pinned=$(sed -n 's/^\([A-Za-z0-9_.-]*\)==.*/\1/p' benchmarks/requirements.txt | paste -sd'|')
        grep -v -i -E "^($pinned)==" environment.txt > "$VENV/environment-bench.txt"
        args+=(-r "$VENV/environment-bench.txt" -r tests/requirements.txt -r benchmarks/requirements.txt)
    else
        for r in "${reqs[@]}"; do args+=(-r "$r"); done
    fi
    "$VENV/bin/python" -m pip install -q "${args[@]}"
    "$VENV/bin/python" -m pip install -q --no-deps -e .
    "$VENV/bin/python" -m ipykernel install --sys-prefix --name python3 >/dev/null
    touch "$stamp"
fi
# byte-compile voxslam (only what changed): its imports are then read, not compiled, even
# where PYTHONDONTWRITEBYTECODE keeps Python from writing the caches itself
"$VENV/bin/python" -m compileall -q voxslam >/dev/null
