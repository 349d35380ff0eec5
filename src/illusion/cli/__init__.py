"""The `illusion` command line (entry point ``illusion.cli:entry``, or ``python -m illusion.cli``).

* :mod:`illusion.cli.app` -- the parser, the error boundary (exit codes),
  :func:`~illusion.cli.app.main`;
* :mod:`illusion.cli.console` -- what it prints: one line per message, help without markup;
* one module per command, each with ``register(subparsers)``: :mod:`~illusion.cli.run`,
  :mod:`~illusion.cli.check`, :mod:`~illusion.cli.reproduce`, :mod:`~illusion.cli.report`
  (``plot`` and ``report``); ``sweep`` is :mod:`illusion.sweeps.command`'s;
* :mod:`illusion.cli.outputs` -- which command writes which file.

Importing this package loads the standard library and :mod:`illusion.errors` only: each
command imports what it needs (the core, matplotlib, tqdm) when it runs.
"""

from illusion.cli.app import entry, main, parser, private_mplconfigdir
from illusion.cli.console import one_line, plain, status, wrote

__all__ = [
    "entry",
    "main",
    "one_line",
    "parser",
    "plain",
    "private_mplconfigdir",
    "status",
    "wrote",
]
