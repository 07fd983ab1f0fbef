#!/usr/bin/env bash
# The test suite (unit tests, real-data checks when ../shared/data is present, and the
# notebooks executed headless). Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --test
export MPLBACKEND=Agg
exec .venv/bin/python -m pytest -q "$@"
