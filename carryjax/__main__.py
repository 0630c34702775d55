"""``python -m carryjax COMMAND``: see ``carryjax.cli``."""

from carryjax.cli import main

raise SystemExit(main())
