"""``python -m illusion.cli``: the command line."""

from illusion.cli import main

raise SystemExit(main())
