#!/usr/bin/env bash
# The main job: set up, then run voxslam on the built-in simulated sequence.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MPLBACKEND=Agg
if [ ! -f data/sim_default/bag/metadata.yaml ]; then .venv/bin/voxslam simulate; fi
.venv/bin/voxslam info data/sim_default/bag
