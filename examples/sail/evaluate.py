"""``python -m examples.sail.evaluate``: an alias of ``python -m examples.sail evaluate`` with the
same flags, so that old command lines keep running (see `examples.sail.report.evaluate`)."""

import sys

from .__main__ import main

if __name__ == "__main__":
    main(["evaluate", *sys.argv[1:]])
