#!/usr/bin/env bash
# The main job on its embedded default: a short AMCL + FDCL training run on synthetic trajectories.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/_env.sh .venv dev,docs,nuscenes
.venv/bin/python examples/demo_synthetic.py "$@"
