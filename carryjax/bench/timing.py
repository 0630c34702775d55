"""How the benchmark times calls and reports figures: shared by every measurement."""

from __future__ import annotations

import statistics
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np


def median(values: Sequence[float]) -> float:
    """Median of ``values``; NaN for none (a size that measured no repeat)."""
    return float(statistics.median(values)) if values else float("nan")


def nanmax(values: Sequence[float]) -> float:
    """Largest finite value of ``values``; NaN if none is finite."""
    finite = [v for v in values if np.isfinite(v)]
    return max(finite) if finite else float("nan")


def gflops(flops: float, seconds: float) -> float:
    return flops / seconds / 1e9


def call_times(fn: Callable[[], Any], repeats: int) -> tuple[float, list[float]]:
    """Seconds of a first call of ``fn`` (compiling, for a jitted one) and of ``repeats``
    more; ``fn`` blocks until its result is ready."""
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return first, times


def say(text: str) -> None:
    """A progress line, on stderr (stdout carries the table)."""
    print(text, file=sys.stderr, flush=True)
