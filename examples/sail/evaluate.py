"""Evaluate a trained SAIL run and write its long-tail report, next to constant velocity.

``python -m examples.sail.evaluate``: see `examples.sail.report.evaluate`."""

from .report.evaluate import main

if __name__ == "__main__":
    main()
