"""The carryjax command line: ``python -m carryjax COMMAND [ARGS]``.

    python -m carryjax train --task easy --seeds 4      # one config over N seeds
    python -m carryjax sweep sweeps/paper.toml          # a sweep file -> runs/paper
    python -m carryjax figures runs/paper               # figures/ and REPORT.md
    python -m carryjax report difficulty runs/difficulty  # a study's page
    python -m carryjax plan runs/paper runs/replication  # power table -> sweeps/plan.toml
    python -m carryjax plan-study runs/study_pilot      # -> sweeps/study_plan.toml
    python -m carryjax tasks                            # the named tasks, solved exactly
    python -m carryjax bench                            # speed against the peers
    python -m carryjax digests runs/paper --check sweeps/paper.sha256  # the same bits?

Each command's options are its module's (``python -m carryjax COMMAND --help``). The
module is imported only once the command is known, after ``XLA_FLAGS`` is set, so that
JAX starts with both CPU cores as two devices.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

# command -> (the module whose ``main(argv, prog)`` runs it, or ``module:function``, what it does)
COMMANDS = {
    "train": ("carryjax.run.train_command", "train one config over N seeds, print a summary"),
    "sweep": ("carryjax.run.sweep", "run a sweep file (sweeps/*.toml) into runs/"),
    "figures": ("carryjax.analysis.figures", "draw figures/ and REPORT.md from a sweep's results"),
    "report": (
        "carryjax.analysis.figures:report_main",
        "write a study's page (study, agents, difficulty)",
    ),
    "plan": ("carryjax.analysis.decide", "the pilot's power table and the frozen plan file"),
    "plan-study": ("carryjax.analysis.study_plan", "the studies' frozen plan, from their pilot"),
    "tasks": ("carryjax.env.catalogue", "list the named tasks, each solved exactly"),
    "bench": ("carryjax.bench.__main__", "measure carryjax's speed against its peers"),
    "digests": ("carryjax.run.digests", "record or check a sweep's arrays' SHA-256 digests"),
}
DEVICES = "--xla_force_host_platform_device_count=2"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m carryjax",
        description="Two mobile robots carrying one object, trained with DQN: the paper's "
        "ablations as jitted JAX programs, judged against the exact optimum.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (_, about) in COMMANDS.items():
        sub.add_parser(name, help=about, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; returns its exit code (2 for bad input)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in COMMANDS:
        _parser().parse_args(argv)  # prints the commands (--help) or names the bad one
    command, rest = argv[0], argv[1:]
    if "device_count" not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {DEVICES}".strip()
    module, _, function = COMMANDS[command][0].partition(":")
    run = getattr(importlib.import_module(module), function or "main")
    return run(rest, prog=f"python -m carryjax {command}")


def entry_point(old: str, name: str, command: str, module: str, works: bool) -> None:
    """An entry point of earlier releases, ``python -m OLD``: it runs ``command`` (``works``)
    or exits 2 naming it. Imported rather than run, it raises ``ImportError`` naming
    ``module``, where its code is now."""
    if name != "__main__":
        raise ImportError(f"{old} is no longer a module: import {module}")
    if works:
        raise SystemExit(main([*command.split(), *sys.argv[1:]]))
    print(f"error: `python -m {old}` is now `python -m carryjax {command}`", file=sys.stderr)
    raise SystemExit(2)


if __name__ == "__main__":
    entry_point("carryjax.cli", __name__, "train", "carryjax.cli", works=False)
