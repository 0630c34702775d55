"""``python -m carryjax.bench [--quick] [--no-peers] [--out PATH]``: measure, write the
report as JSON, print the table. ``--worker KIND`` (internal) runs one peer process."""

from __future__ import annotations

import os
import sys

if __name__ == "__main__" and "--worker" not in sys.argv[1:]:
    # Before jax starts: both CPU cores as two devices (a worker, one peer process,
    # keeps jax's default single device). Other XLA flags the caller set are kept.
    os.environ["XLA_FLAGS"] = " ".join(
        [f for f in os.environ.get("XLA_FLAGS", "").split() if "device_count" not in f]
        + ["--xla_force_host_platform_device_count=2"]
    )

import argparse
from collections.abc import Sequence
from pathlib import Path

from carryjax.bench import peers, table, workload
from carryjax.run import io


def _parser(prog: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description="carryjax speed against its peers.")
    parser.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    parser.add_argument("--no-peers", action="store_true", help="measure carryjax only")
    parser.add_argument(
        "--rate",
        action="store_true",
        help="only the training rows on all devices (a sweep's full rate, for "
        "`python -m carryjax sweep --bench`); default --out runs/rate.json",
    )
    parser.add_argument("--out", type=Path, help="default: figures/bench.json")
    parser.add_argument(
        "--peer-python", default=sys.executable, help="interpreter with the bench extras"
    )
    # Internal: one peer process.
    parser.add_argument("--worker", choices=sorted(peers.WORKERS), help=argparse.SUPPRESS)
    parser.add_argument("--worker-out", type=Path, help=argparse.SUPPRESS)
    parser.add_argument(
        "--steps", type=int, default=workload.FULL.peer_steps, help=argparse.SUPPRESS
    )
    parser.add_argument("--seeds", type=int, default=1, help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--repeats", type=int, default=1, help=argparse.SUPPRESS)
    return parser


def main(argv: Sequence[str] | None = None, prog: str = "python -m carryjax bench") -> int:
    args = _parser(prog).parse_args(argv)
    if args.worker:
        return peers.run_worker(args)
    # Deferred past the worker's return: carryjax's trainer would add to a peer's measured memory.
    from carryjax.bench import suite

    sizes = workload.QUICK if args.quick else workload.FULL
    if args.rate:
        report, out = suite.run_rate(sizes, quick=args.quick), args.out or Path("runs/rate.json")
    else:
        report = suite.run(
            sizes, with_peers=not args.no_peers, python=args.peer_python, quick=args.quick
        )
        out = args.out or Path("figures/bench.json")
    report = suite.json_clean(report)
    io.atomic_write_json(out, report)
    print(table.format_table(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
