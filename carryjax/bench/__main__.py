"""``python -m carryjax.bench [--quick] [--no-peers] [--out PATH]``: measure, write the
report as JSON, print the table. ``--rate``: the full rate alone (into runs/rate.json).
``--utilisation DIR [--rate REPORT]``: measure nothing, print the sweep's utilisation
from its sweep.json and the report's full rate (``carryjax.run.utilisation.of_sweep``).
``--worker KIND`` (internal) runs one peer process."""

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
from carryjax.run import io, utilisation

MEASURE_RATE = "measure"  # ``--rate`` without a report: measure the full rate


def _parser(prog: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description="carryjax speed against its peers.")
    parser.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    parser.add_argument("--no-peers", action="store_true", help="measure carryjax only")
    parser.add_argument(
        "--rate",
        nargs="?",
        const=MEASURE_RATE,
        default=None,
        metavar="REPORT",
        help="alone: measure only the full rate on all devices (what --utilisation divides "
        "by; default --out runs/rate.json); with --utilisation: the report whose full rate "
        "it divides by (default figures/bench.json)",
    )
    parser.add_argument(
        "--utilisation",
        type=Path,
        metavar="DIR",
        help="measure nothing: print the utilisation of the sweep in DIR (its sweep.json) "
        "against --rate REPORT's full rate, of the sweep's CPU and device count",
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
    parser = _parser(prog)
    args = parser.parse_args(argv)
    if args.worker:
        return peers.run_worker(args)
    if args.utilisation is not None:
        if args.quick or args.no_peers or args.out or args.rate == MEASURE_RATE:
            parser.error("--utilisation measures nothing: it takes --rate REPORT alone")
        return _utilisation(args.utilisation, Path(args.rate or "figures/bench.json"))
    if args.rate not in (None, MEASURE_RATE):
        parser.error(f"--rate {args.rate}: a report goes with --utilisation DIR")
    # Deferred past the worker's return: carryjax's trainer would add to a peer's measured memory.
    from carryjax.bench import suite

    sizes = workload.QUICK if args.quick else workload.FULL
    if args.rate == MEASURE_RATE:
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


def _utilisation(run_dir: Path, bench: Path) -> int:
    """Print the sweep's utilisation line; exit 2 with one line if it has none."""
    try:
        print(utilisation.of_sweep(run_dir, bench))
    except (utilisation.NoRate, io.CorruptFileError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
