"""The analysis layer: statistics, the paper's claims, the reports and the figures.

It reads saved results (``carryjax.run.results``) and the exact optimum
(``carryjax.env.optimal``); it trains nothing. ``stats`` (IQM, bootstraps, Holm),
``paths`` (greedy paths of trained networks and of the optimum), ``claims`` (the paper's
claims and the verdict rule), ``report`` (REPORT.md and the studies' pages; the text
their tables share in ``report.text``), ``figures`` (matplotlib, only here: every figure,
and the commands that draw them). Imports go one way: figures > the reports > text >
claims > paths > stats (the ``report`` command hands its study to figures when it runs).
"""
