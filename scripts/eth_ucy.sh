#!/usr/bin/env bash
# The ETH/UCY leave-one-out benchmark exactly as docs/results/ shows it:
#   bash scripts/eth_ucy.sh PATH/TO/eth_ucy
# Every run is cached under runs/eth_ucy*/ and skipped when present, so an interrupted call
# resumes. About 3 hours on 2 idle CPU cores from an empty cache.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -ne 1 ]; then
    echo "usage: bash scripts/eth_ucy.sh PATH/TO/eth_ucy (the folder holding eth/, hotel/, ...)" >&2
    exit 2
fi
root="$1"
source scripts/_env.sh .venv dev,docs,nuscenes,lightning
benchmark() { .venv/bin/python -m examples.sail benchmark --root "$root" "$@"; }

# the budget of the tables: every variant with seed 0, the headline pair (0, F) and the
# diagnostic H with two more seeds, the ablations with one more
benchmark --out runs/eth_ucy --seeds 0
benchmark --out runs/eth_ucy --variants 0 F H --seeds 1 2
benchmark --out runs/eth_ucy --variants A B C D E --seeds 1
benchmark --out runs/eth_ucy --report-only --report docs/results

# three times the epochs for the headline pair
benchmark --out runs/eth_ucy_long --epochs 24 --variants 0 F --seeds 0 \
    --report docs/results/long_budget

# the most probable mode with the mode scorer and the study of docs/results/study.md: see
# scripts/study.sh, which runs them (their per-window results are committed in results/)
