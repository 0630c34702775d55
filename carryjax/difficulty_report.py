"""``python -m carryjax.difficulty_report`` of earlier releases: now ``report difficulty``."""

from carryjax.cli import entry_point

entry_point(
    "carryjax.difficulty_report",
    __name__,
    "report difficulty",
    "carryjax.analysis.report.difficulty",
    works=False,
)
