"""``python -m volren.cli ...``: the same command line as ``python -m volren``."""

from . import main

raise SystemExit(main())
