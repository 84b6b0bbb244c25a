"""``python -m examples.sail.train``: an alias of ``python -m examples.sail train`` with the
same flags, so that old command lines keep running (see `examples.sail.training.cli`)."""

import sys

from .__main__ import main

if __name__ == "__main__":
    main(["train", *sys.argv[1:]])
