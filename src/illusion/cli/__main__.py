"""``python -m illusion.cli``: the command line."""

from illusion.cli.app import entry

entry()
