"""``python -m carryjax.figures`` of earlier releases: it runs ``python -m carryjax figures``."""

from carryjax.cli import entry_point

entry_point("carryjax.figures", __name__, "figures", "carryjax.analysis.figures", works=True)
