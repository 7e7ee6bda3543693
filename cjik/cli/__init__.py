"""The ``cjik`` command line (one module per command)."""

from cjik.cli.main import main

__all__ = ["main"]
