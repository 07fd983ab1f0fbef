#!/usr/bin/env bash
# Build the course book: every notebook executed with its shipped parameters by stock
# nbconvert (ExecutePreprocessor + HTMLExporter) into static pages, book/_build/html/
# (index.html, one page per chapter, the glossary). Sets itself up first (scripts/setup.sh).
# Usage: bash scripts/book.sh [--quick] [--only NN ...]
#   --quick   the short CI parameters of tests/test_notebooks.py (a smoke build, minutes)
# With the shipped parameters (the teaching preset) the chapters take about 10 min on 2 cores;
# scripts/test.sh renders the notebooks its tests executed with --from-executed (no execution).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --test
exec .venv/bin/python scripts/book.py "$@"
