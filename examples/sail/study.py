"""The study's results: ``study.csv``, its Markdown tables and plot, from the cached runs.

``python -m examples.sail.study``: see `examples.sail.studies.study`."""

from .studies.study import main

if __name__ == "__main__":
    main()
