"""SHA-256 digests of a sweep's result and weight arrays, written once and checked later.

    python -m carryjax digests runs/paper --write sweeps/paper.sha256   # record them
    python -m carryjax digests runs/paper --check sweeps/paper.sha256   # compare, one line

Each array of every arm's ``results.npz`` and ``params.npz`` is digested with its dtype
and shape, under a label that names it by the first (ablation, arm) the arm serves, so
that the label does not depend on how arm directories are named. ``finished_at`` (the
wall-clock time a run finished) is the one array that is not a result and is left out.
The bits are those of one CPU model, JAX version and XLA backend: on another, expect
other bits (the check then names every array that differs).
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from carryjax.run import io

FILES = ("results.npz", "params.npz")
NOT_RESULTS = frozenset({"finished_at"})


def digest(array: np.ndarray) -> str:
    """The SHA-256 of ``array``'s dtype, shape and C-order bytes, as hex."""
    array = np.ascontiguousarray(array)
    h = hashlib.sha256(f"{array.dtype.str} {array.shape}\n".encode())
    h.update(array.tobytes())
    return h.hexdigest()


def sweep_digests(directory: Path | str) -> dict[str, str]:
    """Every result and weight array of the sweep in ``directory``, digested.

    Returns:
      ``{"<ablation>.<arm>/<file>:<array>": hex digest}``, sorted by label.

    Raises:
      FileNotFoundError: ``directory`` has no ``sweep.json`` or an arm lacks a file.
      io.CorruptFileError: a file cannot be read back whole.
    """
    directory = Path(directory)
    summary = io.load_json(directory / "sweep.json")
    out = {}
    for arm_dir, serves in summary["arms"].items():
        ablation, arm = serves[0]
        for name in FILES:
            for key, array in io.load_npz(directory / arm_dir / name).items():
                if key not in NOT_RESULTS:
                    out[f"{ablation}.{arm}/{name}:{key}"] = digest(array)
    return dict(sorted(out.items()))


def write(digests: dict[str, str], path: Path | str, source: str) -> None:
    """Write ``digests`` as ``<hex>  <label>`` lines under a comment naming their source."""
    lines = [f"# {source}"] + [f"{h}  {label}" for label, h in digests.items()]
    io.atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())


def read(path: Path | str) -> dict[str, str]:
    """The digests of a file ``write`` made."""
    out = {}
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        if line.startswith("#") or not line.strip():
            continue
        h, sep, label = line.partition("  ")
        if not sep or len(h) != 64:
            raise ValueError(f"{path}:{n}: not a '<sha256>  <label>' line")
        out[label] = h
    return out


def compare(found: dict[str, str], expected: dict[str, str]) -> tuple[int, list[str]]:
    """How many of ``expected`` match, and the labels that differ or are missing or extra."""
    matched = sum(found.get(label) == h for label, h in expected.items())
    differ = [label for label in expected if found.get(label) != expected[label]]
    extra = [label for label in found if label not in expected]
    return matched, differ + extra


def check_line(directory: Path | str, path: Path | str) -> tuple[str, bool]:
    """The one line that says how many of ``path``'s arrays ``directory`` matches, and
    whether all do."""
    expected = read(path)
    matched, off = compare(sweep_digests(directory), expected)
    line = f"{directory}: {matched} of {len(expected)} arrays match {path}"
    if off:
        shown = ", ".join(off[:8]) + (f" and {len(off) - 8} more" if len(off) > 8 else "")
        line += f"; differ: {shown}"
    return line, not off


def main(argv: Sequence[str] | None = None, prog: str = "python -m carryjax digests") -> int:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, help="a sweep's results, e.g. runs/paper")
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--check", type=Path, metavar="FILE", help="compare with these digests")
    what.add_argument("--write", type=Path, metavar="FILE", help="record the digests here")
    parser.add_argument("--strict", action="store_true", help="exit 1 when any array differs")
    args = parser.parse_args(argv)
    try:
        if args.write is not None:
            digests = sweep_digests(args.results)
            summary = io.load_json(args.results / "sweep.json")
            source = f"{args.results}: cpu {summary['machine']['cpu_id']}, " + ", ".join(
                f"{k} {v}" for k, v in sorted(summary["versions"].items()) if k in ("jax", "jaxlib")
            )
            write(digests, args.write, source)
            print(f"{args.results}: {len(digests)} arrays' digests written to {args.write}")
            return 0
        line, same = check_line(args.results, args.check)
    except (OSError, KeyError, ValueError, io.CorruptFileError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(line)
    return 1 if args.strict and not same else 0
