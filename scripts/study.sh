#!/usr/bin/env bash
# The study behind docs/results/study.md ("Does SAIL improve the tail?"): the ETH/UCY
# leave-one-out runs and the controlled study on the generated world, then every table and
# the plot from the cached results. The runs' per-window results are committed in results/,
# so on a clone the training calls find them cached and only the tables are rebuilt.
# Usage: bash scripts/study.sh path/to/eth_ucy
set -euo pipefail
cd "$(dirname "$0")/.."
root="$1"
source scripts/_env.sh .venv dev,docs,nuscenes,lightning
benchmark() { .venv/bin/python -m examples.sail benchmark --root "$root" "$@"; }
world() { .venv/bin/python -m examples.sail synthetic-study --converged "$@"; }
tables() {
    .venv/bin/python -m examples.sail study --eth-ucy results/eth_ucy_modes \
        --synthetic results/synthetic --eth-ucy-converged results/eth_ucy_converged \
        --synthetic-converged results/synthetic_converged \
        --synthetic-earlier-cap results/synthetic_converged_cap48 \
        --synthetic-superseded results/synthetic_converged_patience6 --out docs/results
}

# ETH/UCY: 0, F (the objective's defaults), Fw and Fp (chosen on validation windows) on five
# seeds, the option Fn on seed 0; variant 0 of seed 5 ranks the pooled tails
benchmark --out results/eth_ucy_modes --variants 0 F Fw Fp --seeds 0 1 2 3 4
benchmark --out results/eth_ucy_modes --variants Fn --seeds 0
benchmark --out results/eth_ucy_modes --variants 0 --seeds 5 \
    --report docs/results/mode_scorer --heldout-seed 5

# the generated world, labelled by construction (a database in data/nuscenes-study/)
.venv/bin/python -m examples.sail synthetic-study --out results/synthetic \
    --variants 0 F Fp --seeds 0 1 2
.venv/bin/python -m examples.sail synthetic-study --out results/synthetic --variants 0 --seeds 5

# the converged study: each run passes over its training windows until validation stops
# improving (Budget.converged). ETH/UCY first, its runs being the short ones: 0 and F on every
# scene and seed, so that the headline exists early, then variant 0 of seed 5 and the options on
# two seeds for the validation choice, the chosen one (which the tables print) on the other
# seeds unless it is F; then the generated world, every pass of its cap with the best epoch
# kept on a validation world of its own, with the same variants, and the Table 8 ablation
benchmark --out results/eth_ucy_converged --converged --variants 0 F --seeds 0 1 2 3 4
benchmark --out results/eth_ucy_converged --converged --variants 0 --seeds 5
benchmark --out results/eth_ucy_converged --converged --variants Fp Fk --seeds 0 1
chosen=$(tables | sed -n 's/^Converged budget: chose //p')
if [ -n "$chosen" ] && [ "$chosen" != F ]; then
    benchmark --out results/eth_ucy_converged --converged --variants "$chosen" --seeds 2 3 4
fi
world --out results/synthetic_converged --variants 0 F --seeds 0 1 2 3 4
world --out results/synthetic_converged --variants 0 --seeds 5
if [ -n "$chosen" ] && [ "$chosen" != F ]; then
    world --out results/synthetic_converged --variants "$chosen" --seeds 0 1 2 3 4
fi
world --out results/synthetic_converged --variants A B C D E --seeds 0 1 2

tables
