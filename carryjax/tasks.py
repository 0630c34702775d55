"""``python -m carryjax.tasks`` of earlier releases: it runs ``python -m carryjax tasks``."""

from carryjax.cli import entry_point

entry_point("carryjax.tasks", __name__, "tasks", "carryjax.env.catalogue", works=True)
