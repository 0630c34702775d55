"""The text the reports share: how their tables print a p-value, a correlation, a claim's
interval, margin and censored runs, the count of each verdict, a step count and the
machine a sweep ran on. ``paper`` (REPORT.md), ``agents`` and ``difficulty`` (the studies'
pages) and ``carryjax.analysis.figures`` (the difficulty figures' axes) import it; it
imports none of them.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from carryjax.analysis import claims
from carryjax.run import io

DIRECTION = {+1: "A > B", -1: "A < B", 0: "A ≈ B"}  # a claim's direction, as stated


def cell(value: str) -> str:
    """Text for a markdown table cell: a bare "|" would end the cell."""
    return value.replace("|", "\\|")


def p_text(p: float) -> str:
    """A p-value as the report's tables print it."""
    return "n/a" if not np.isfinite(p) else ("<1e-4" if p < 1e-4 else f"{p:.2g}")


def rho_text(row: claims.Row) -> str:
    """A claim row's between-arm correlation as the tables print it ("—": unpaired)."""
    return f"{row.correlation:+.2f}" if np.isfinite(row.correlation) else "—"


def ratio_text(d) -> str:
    """A log-ratio interval (``stats.Interval`` of log(A) − log(B)) as the ratio A / B
    and its interval, with the point as a percentage: "×0.78 [×0.70, ×0.90] (−22%)"."""
    r, lo, hi = (float(np.exp(x)) for x in d)
    pct = f"{100 * (r - 1):+.0f}%" if np.isfinite(r) else "n/a"
    return f"×{r:.2f} [×{lo:.2f}, ×{hi:.2f}] ({pct})"


def interval_text(row: claims.Row) -> str:
    """A claim row's difference and 95% interval as the tables print it (percent where
    the claim is relative, the ratio A / B where it is a log ratio)."""
    d = row.diff
    if d is None:
        return "n/a"
    if row.claim.log_ratio:
        return ratio_text(d)
    if row.claim.relative:
        return f"{100 * d.point:+.1f}% [{100 * d.lo:+.1f}%, {100 * d.hi:+.1f}%]"
    return f"{d.point:+.3f} [{d.lo:+.3f}, {d.hi:+.3f}]"


def margin_text(claim: claims.Claim) -> str:
    """A claim's margin: a percentage where the claim is relative, the ratio bounds
    where it is a log ratio ("×0.80-×1.25")."""
    if claim.log_ratio:
        return f"×{np.exp(-claim.margin):.2f}-×{np.exp(claim.margin):.2f}"
    return f"±{100 * claim.margin:.0f}%" if claim.relative else f"{claim.margin:g}"


def role_text(claim: claims.Claim) -> str:
    """The claim's role: primary (the paper's headline statement) or secondary."""
    return "primary" if claim.primary else "secondary"


def censored_text(row: claims.Row) -> str:
    """A claim row's censored runs as A · B ("" where its metric has no threshold)."""
    ca, cb = claims.censored_counts(row)
    return "" if ca is None else f"{ca}/{row.n[0]} · {cb}/{row.n[1]}"


def verdict_counts(verdicts: Iterable[str]) -> str:
    """How many of ``verdicts`` are each of ``claims.VERDICTS`` ("2 reproduced, 0 no
    meaningful effect, ..."), and how many are ``claims.NOT_RUN`` if any are."""
    verdicts = list(verdicts)
    names = list(claims.VERDICTS) + [claims.NOT_RUN] * (claims.NOT_RUN in verdicts)
    return ", ".join(f"{verdicts.count(v)} {v}" for v in names)


def steps_text(x: float) -> str:
    """A count of environment steps: in thousands from 1,000 on."""
    return f"{x / 1e3:,.0f}k" if abs(x) >= 1e3 else f"{x:,.0f}"


def machine_text(summary: dict) -> str:
    """Where a sweep ran, from its sweep.json: the CPU model and the JAX devices."""
    cpu = summary.get("machine", {}).get("cpu", "unknown CPU")
    devices = summary.get("devices", [])
    return f"{cpu}, {len(devices)} JAX device{'' if len(devices) == 1 else 's'}"


def splice(report: Path, lines: list[str], before: tuple[str, ...] = ("## Caveats",)) -> None:
    """Put a section (``lines``, its heading first) into an existing REPORT.md: in place of
    a section of the same heading, else before the first of the ``before`` headings it
    has, else at its end."""
    text = report.read_text().split("\n")
    heading, body = lines[0], list(lines)
    ahead = [h for h in before if h in text]
    if heading in text:
        start = text.index(heading)
        end = next((i for i in range(start + 1, len(text)) if text[i].startswith(("## ", "# "))),
                   len(text))  # fmt: skip
        text[start:end] = body
    elif ahead:
        at = text.index(ahead[0])
        text[at:at] = body
    else:
        text += [""] + body
    io.atomic_write_bytes(report, "\n".join(text).encode())
