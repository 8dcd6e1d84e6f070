"""`python -m spectralgrad` runs the command line."""

from spectralgrad.cli.main import entry

entry()
