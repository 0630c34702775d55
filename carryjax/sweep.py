"""``python -m carryjax.sweep`` of earlier releases: it runs ``python -m carryjax sweep``."""

from carryjax.cli import entry_point

entry_point("carryjax.sweep", __name__, "sweep", "carryjax.run.sweep", works=True)
