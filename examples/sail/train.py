"""Train the SAIL predictor with the library's long-tail components, on nuScenes or ETH/UCY.

``python -m examples.sail.train``: see `examples.sail.training.trainer`."""

from .training.trainer import main

if __name__ == "__main__":
    main()
