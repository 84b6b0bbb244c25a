"""ETH/UCY leave-one-scene-out: SAIL, its Table 8 ablations, the plain predictor, constant velocity.

``python -m examples.sail.eth_ucy_benchmark``: see `examples.sail.studies.eth_ucy_runs`."""

from .studies.eth_ucy_runs import main

if __name__ == "__main__":
    main()
