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
.venv/bin/python -m pytest -q --durations=15 "$@"   # the slowest 15 listed: the suite must stay well under 20 min
.venv/bin/python scripts/book.py --from-executed notebooks/_executed --since "$started"
