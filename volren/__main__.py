"""``python -m volren ...``: the same command line as ``volren`` (see :mod:`volren.cli`)."""

from .cli import main

raise SystemExit(main())
