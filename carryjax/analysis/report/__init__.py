"""The reports: ``paper`` (REPORT.md: the paper grid and its replication, written by the
``figures`` command with the figures), ``agents`` (the agents ablation, AGENTS.md) and
``difficulty`` (the difficulty study and the Sec. V-C regime, DIFFICULTY.md); ``text``
holds the cells and counts their tables print alike. None of them draws: a study's
figures are ``carryjax.analysis.figures``'s, which imports the studies (never the other
way) and so runs the ``report`` command too (``figures.report_main``).

    python -m carryjax report agents runs/agents [--out figures]
    python -m carryjax report difficulty runs/difficulty [--out figures] [--report REPORT.md]
"""

STUDIES = ("agents", "difficulty", "study")
