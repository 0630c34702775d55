"""The reports: ``paper`` (REPORT.md: the paper grid and its replication, written by the
``figures`` command with the figures), ``agents`` (the agents ablation, AGENTS.md) and
``difficulty`` (the difficulty study and the Sec. V-C regime, DIFFICULTY.md); ``text``
holds the cells and counts their tables print alike. None of them draws: a study's
figures are ``carryjax.analysis.figures``'s, which imports the studies (never the other
way) and so runs the ``report`` command too.

    python -m carryjax report agents runs/agents [--out figures]
    python -m carryjax report difficulty runs/difficulty [--out figures] [--report REPORT.md]
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

STUDIES = ("agents", "difficulty")


def main(argv: Sequence[str] | None = None, prog: str = "python -m carryjax report") -> int:
    """``report STUDY RUNS ...``: the study's own command line (``STUDY --help``), which
    ``carryjax.analysis.figures`` runs (``agents_main``, ``difficulty_main``): it writes the
    page and draws the figures."""
    parser = argparse.ArgumentParser(prog=prog, description="Write a study's page and figures.")
    parser.add_argument("study", choices=STUDIES, help="which study's page")
    args, rest = parser.parse_known_args(argv)
    # Imported when the command runs, not with the package: figures imports the studies.
    from carryjax.analysis import figures

    command = {"agents": figures.agents_main, "difficulty": figures.difficulty_main}[args.study]
    return command(rest, prog=f"{prog} {args.study}")
