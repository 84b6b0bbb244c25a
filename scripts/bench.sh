#!/usr/bin/env bash
# The speed benchmarks, in their own environment (it adds pytorch-metric-learning as a baseline).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/_env.sh .venv-bench dev,bench
cd benchmarks
for script in bench_*.py; do
  ../.venv-bench/bin/python "$script"
done
