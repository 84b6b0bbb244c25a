"""``python -m examples.sail.report``."""

from .cli import main

main()
