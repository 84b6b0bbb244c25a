"""The controlled study: SAIL on the generated traffic world, whose rare behaviours are known.

``python -m examples.sail.synthetic_study``: see `examples.sail.studies.synthetic`."""

from .studies.synthetic import main

if __name__ == "__main__":
    main()
