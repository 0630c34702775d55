"""``python -m carryjax.agents_report`` of earlier releases: now ``report agents``."""

from carryjax.cli import entry_point

entry_point(
    "carryjax.agents_report",
    __name__,
    "report agents",
    "carryjax.analysis.report.agents",
    works=False,
)
