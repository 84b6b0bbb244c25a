"""``python -m examples.sail.eth_ucy_benchmark``: an alias of ``python -m examples.sail
benchmark`` with the same flags, so that old command lines keep running (see
`examples.sail.studies.eth_ucy_runs`)."""

import sys

from .__main__ import main

if __name__ == "__main__":
    main(["benchmark", *sys.argv[1:]])
