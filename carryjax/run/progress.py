"""The progress bars of fits and sweeps: one tqdm, with the project's settings, in one place.

    with_bar = bar(total=700, desc="env steps", unit="step")   # on stderr
    with_bar.update(50)
    with_bar.close()

A bar draws on stderr (stdout stays for results and, in a worker process, for the counts
its parent reads: ``carryjax.run.workers``), through ``tqdm.auto`` (a notebook widget in
a notebook), and is drawn unless ``enabled`` is False (``--no-progress``); a disabled bar
takes every call and draws nothing. Its ``unit`` is readable either way (a disabled tqdm
keeps none of its own), for what counts into it (``fit``: "step" or "ep").
"""

from __future__ import annotations

import sys

from tqdm.auto import tqdm

SMOOTHING = 0.3  # tqdm's own: the rate shown weighs the last updates this much
SWEEP_SMOOTHING = 0.05  # a sweep's bar: updates from many groups, the rate over longer


def bar(
    total: int, desc: str, unit: str, *, enabled: bool = True, smoothing: float = SMOOTHING
) -> tqdm:
    """A tqdm bar on stderr counting ``unit`` up to ``total``, labelled ``desc``.

    Args:
      enabled: False gives a bar that takes every call and draws nothing (its ``unit`` set).
      smoothing: the weight of the latest updates in the rate shown (tqdm's meaning: 0
        averages over the whole bar, 1 shows the last update's rate).
    """
    out = tqdm(
        total=total, desc=desc, unit=unit, disable=not enabled, file=sys.stderr, smoothing=smoothing
    )
    out.unit = unit  # a disabled tqdm keeps no unit of its own
    return out
