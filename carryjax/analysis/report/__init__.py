"""The reports: ``paper`` (REPORT.md: the paper grid and its replication, written by the
``figures`` command with the figures), ``verdicts`` (REPORT.md's confirmation section),
``study`` (the studies' confirmation under their plan: difficulty x method, the Sec. V-C
regime and the agents, STUDY.md, its primary tables in REPORT.md), ``agents`` and
``difficulty`` (the exploratory pages of the agents and difficulty sweeps, AGENTS.md and
DIFFICULTY.md); ``text`` holds the cells and counts their tables print alike. None of
them draws: a study's figures are ``carryjax.analysis.figures``'s, which imports the
studies (never the other way) and so runs the ``report`` command too
(``figures.report_main``).

    python -m carryjax report study runs/study --plan sweeps/study_plan.toml [--out figures]
    python -m carryjax report agents runs/agents [--out figures]
    python -m carryjax report difficulty runs/difficulty [--out figures] [--report REPORT.md]
"""

STUDIES = ("agents", "difficulty", "study")
