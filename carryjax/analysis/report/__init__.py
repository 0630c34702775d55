"""The reports: ``paper`` (REPORT.md: the paper grid and its replication, written by the
``figures`` command with the figures), ``agents`` (the agents ablation, AGENTS.md) and
``difficulty`` (the difficulty study and the Sec. V-C regime, DIFFICULTY.md).

    python -m carryjax report agents runs/agents [--out figures]
    python -m carryjax report difficulty runs/difficulty [--out figures] [--report REPORT.md]
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Sequence

STUDIES = ("agents", "difficulty")


def main(argv: Sequence[str] | None = None, prog: str = "python -m carryjax report") -> int:
    """``report STUDY RUNS ...``: the study's own command line (``STUDY --help``)."""
    parser = argparse.ArgumentParser(prog=prog, description="Write a study's page and figures.")
    parser.add_argument("study", choices=STUDIES, help="which study's page")
    args, rest = parser.parse_known_args(argv)
    study = importlib.import_module(f"carryjax.analysis.report.{args.study}")
    return study.main(rest, prog=f"{prog} {args.study}")
