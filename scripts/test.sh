#!/usr/bin/env bash
# The test suite (unit tests, real-data checks when ../shared/data is present, and the
# notebooks executed headless), then the course book rendered from the notebooks the tests
# just executed (notebooks/_executed/ -> book/_build/ci/, no second execution: seconds), so
# CI proves the book builds. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --test
export MPLBACKEND=Agg
started=$(date +%s)
# two pytest workers (pytest-xdist) on a machine with two or more cores: most tests and every
# notebook kernel leave a core idle (Python, start-up, I/O), so two at once take about two
# thirds of the time; VOXSLAM_TEST_WORKERS=0 runs them in this process, one after another
# (one process when an argument needs the terminal: --pdb, --trace, -s; `-n N` given wins)
workers=${VOXSLAM_TEST_WORKERS:-$([ "$(nproc)" -ge 2 ] && echo 2 || echo 0)}
for arg in "$@"; do
    case "$arg" in --pdb|--trace|-s|--capture=no) workers=${VOXSLAM_TEST_WORKERS:-0} ;; esac
done
# the slowest 15 listed: the suite must stay well under 20 min
.venv/bin/python -m pytest -q -n "$workers" --durations=15 "$@"
.venv/bin/python scripts/book.py --from-executed notebooks/_executed --since "$started"
