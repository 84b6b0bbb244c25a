#!/usr/bin/env bash
# The main job on its embedded default: SAIL trained and evaluated on a generated
# nuScenes-schema database (generated once, cached in data/nuscenes-synthetic/).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/_env.sh .venv dev,docs,nuscenes,lightning
.venv/bin/python -m examples.sail demo "$@"
