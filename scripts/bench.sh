#!/usr/bin/env bash
# The speed benchmarks, in their own environment (it adds pytorch-metric-learning as a baseline).
# Each benchmark's output is kept in docs/performance/components/ (its first line: the CPU,
# torch, the commit, the date), from which benchmarks/component_tables.py writes the
# Performance page's tables. Run it on an idle machine.
# Usage: bash scripts/bench.sh [bench_NAME.py ...]   (default: every component benchmark)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/_env.sh .venv-bench dev,bench
out=docs/performance/components
mkdir -p "$out"
cd benchmarks
scripts=("$@")
if [ ${#scripts[@]} -eq 0 ]; then
  scripts=(bench_amcl.py bench_fdcl.py bench_efc.py bench_efc_scale.py bench_attributes.py
           bench_augment.py)
fi
for script in "${scripts[@]}"; do
  header=$(../.venv-bench/bin/python -c "import torch; from _timing import commit, cpu_name; \
from datetime import date; print(f'# {cpu_name()}, torch {torch.__version__}, commit \`{commit()}\`, {date.today()}')")
  { echo "$header"; ../.venv-bench/bin/python "$script"; } | tee "../$out/${script%.py}.txt"
done
../.venv-bench/bin/python component_tables.py
