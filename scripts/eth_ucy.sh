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
benchmark() { .venv/bin/python -m examples.sail.eth_ucy_benchmark --root "$root" "$@"; }

# the budget of the tables: every variant with seed 0, the headline pair (0, F) and the
# diagnostic H with two more seeds, the ablations with one more
benchmark --out runs/eth_ucy --seeds 0
benchmark --out runs/eth_ucy --variants 0 F H --seeds 1 2
benchmark --out runs/eth_ucy --variants A B C D E --seeds 1
benchmark --out runs/eth_ucy --report-only --report docs/results

# three times the epochs for the headline pair
benchmark --out runs/eth_ucy_long --epochs 24 --variants 0 F --seeds 0 \
    --report docs/results/long_budget

# the study (docs: "Does SAIL improve the tail?"): 0, F (the objective's defaults) and Fw
# on five seeds, the options Fn and Fp on seed 0 (the choice is made on validation windows),
# variant 0 of seed 5 ranks the pooled tails. Every run's per-window results are committed in
# results/, so on a clone these calls only rebuild the tables (the mode-scorer ones too).
benchmark --out results/eth_ucy_modes --variants 0 F Fw --seeds 0 1 2 3 4
benchmark --out results/eth_ucy_modes --variants Fn Fp --seeds 0
benchmark --out results/eth_ucy_modes --variants 0 --seeds 5 \
    --report docs/results/mode_scorer --heldout-seed 5
.venv/bin/python -m examples.sail.study --eth-ucy results/eth_ucy_modes --out docs/results
