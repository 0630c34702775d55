"""The frozen analysis plan: per claim, what is tested, how, and on how many seeds.

A plan file (``sweeps/plan.toml``) is written from the pilot (``python -m carryjax plan``:
``decide.power_table``, then ``plan_text``, which writes what ``load`` reads) and
committed *before* the confirmation grid runs. It fixes, for every claim of
``claims.CLAIMS``: the metric, the paper's direction, the margin and its scale
(a difference, a relative difference, or a log ratio), primary or secondary, the test,
the family it is Holm-corrected in, the outcome it is powered for, the seeds per arm
``n`` and the power at ``n`` the pilot predicts (a claim the budget cannot power is
marked underpowered). The confirmation sweep names the plan (``plan = "plan.toml"``):
the sweep records the plan's SHA-256 in its ``sweep.json``, and the report judges the
run only against a plan of that hash (``check_run``).

The plan governs: ``family`` gives the claims with the plan's direction, margin, scale
and primary flag, so a verdict follows the file, not the code's defaults. The metric
and the test are what the code computes; ``load`` refuses a plan whose metric or test
differs from the code's (the plan was written for other code).

    p = plan.load("sweeps/plan.toml")           # Plan, or PlanError (one line)
    plan.check_run(p, results.summary)           # PlanMismatch if the hashes differ
    rows = claims.evaluate_claims(res, ..., family=plan.family(p), families=p.families)
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from carryjax.analysis import claims, power, stats
from carryjax.run import io

SCALES = ("difference", "relative", "log-ratio")
OUTCOMES = claims.VERDICTS[:-1]  # the decisive ones: a claim is powered for one
FAMILIES = ("primary", "secondary")
PLAN_KEYS = ("alpha", "target_power", "pilot", "confirmation", "judge", "claim")
CONFIRMATION_KEYS = ("sweep", "first_seed", "seeds")
JUDGE_KEYS = ("resamples", "inner", "seed", "ns")
ENTRY_KEYS = (
    *("metric", "direction", "margin", "scale", "primary", "test", "family", "target", "n"),
    *("n_for_power", "power_at_n", "underpowered", "pilot_effect", "power"),
)


class PlanError(ValueError):
    """A plan file that cannot be read as a plan: one line naming the file and the key."""


class PlanMismatch(PlanError):
    """A run judged against a plan other than the one it ran under."""


class Entry(NamedTuple):
    """One claim's line of the plan."""

    id: str
    metric: str
    direction: int  # +1 / -1: the paper says A > B / A < B; 0: A and B differ little
    margin: float  # in the claim's units (a log ratio for "log-ratio")
    scale: str  # SCALES
    primary: bool
    test: str  # claims.test_of(claim)
    family: str  # FAMILIES: Holm's correction runs within a family
    target: str  # OUTCOMES: the outcome the claim is powered for (the pilot's point)
    n: int  # seeds per arm of the confirmation (timing repeats for a step's cost)
    n_for_power: int | None  # the pilot's n for target_power; None: beyond the grid
    power_at_n: float  # the pilot's power at n (NaN: not computed)
    underpowered: bool  # power_at_n < target_power: declared in advance
    pilot_effect: float  # the pilot's point estimate (seeds of both pilot grids)
    power: tuple[float, ...]  # the pilot's power at each n of the plan's judge.ns


class Plan(NamedTuple):
    path: Path
    sha256: str
    alpha: float
    target_power: float
    pilot: tuple[str, ...]  # the pilot sweeps' names (exploratory)
    sweep: str  # the confirmation sweep file, relative to the plan
    first_seed: int
    seeds: int
    judge: dict[str, Any]  # the power analysis' settings (decide.judge)
    entries: dict[str, Entry]

    @property
    def families(self) -> dict[str, str]:
        """claim id -> its family (``claims.evaluate_claims``' ``families``)."""
        return {k: e.family for k, e in self.entries.items()}


def sha256(path: Path | str) -> str:
    """The SHA-256 of a plan file's bytes, hex (``io.file_sha256``, as the sweep records it)."""
    return io.file_sha256(path)


def scale_of(claim: claims.Claim) -> str:
    """The claim's scale: "log-ratio", "relative" or "difference"."""
    return "log-ratio" if claim.log_ratio else "relative" if claim.relative else "difference"


def test_of(claim: claims.Claim) -> str:
    """The test the code runs for a claim, in words (a plan's ``test``)."""
    if claims.pairs_on(claim) == claims.REPEATS:
        return "paired bootstrap of the IQM difference over timing repeats"
    if claim.id == "actions-time":
        return "bootstrap of the relative compute-time difference over seeds and timing repeats"
    if claim.id.startswith("paths-") and claim.id != "paths-reach":
        return "one-sample bootstrap of the IQM against the optimal path's count"
    return "paired bootstrap of the IQM difference over seeds"


def family_name(claim: claims.Claim) -> str:
    """The family a new plan corrects a claim in: its role, primary or secondary."""
    return "primary" if claim.primary else "secondary"


def fail(path: Path, where: str, what: str) -> PlanError:
    return PlanError(f"{path}: {where}: {what}")


def keys_of(path: Path, table: Any, allowed: tuple[str, ...], where: str) -> dict:
    if not isinstance(table, dict):
        raise fail(path, where, "must be a table")
    for key in table:
        if key not in allowed:
            raise fail(path, f"{where}.{key}" if where else key, "unknown key")
    return table


def required(path: Path, table: Any, keys: tuple[str, ...], where: str,
             optional: tuple[str, ...] = ()) -> dict:  # fmt: skip
    """``table`` (``keys_of``), with every key of ``keys`` but the ``optional`` present."""
    keys_of(path, table, keys, where)
    missing = [k for k in keys if k not in table and k not in optional]
    if missing:
        raise fail(path, where, f"missing {', '.join(missing)}")
    return table


def choice(path: Path, where: str, value: Any, allowed: Sequence[str]) -> Any:
    """``value`` if it is one of ``allowed``, else ``PlanError`` naming ``where``."""
    if value not in allowed:
        raise fail(path, where, f"must be one of {tuple(allowed)}, got {value!r}")
    return value


def number(path, where, value, *, lo=-math.inf, hi=math.inf, integer=False) -> Any:
    kind = int if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kind) or not lo <= value <= hi:
        want = "an integer" if integer else "a number"
        raise fail(path, where, f"must be {want} in [{lo}, {hi}], got {value!r}")
    return value


def _entry(path: Path, cid: str, raw: dict, claim: claims.Claim, ns: list) -> Entry:
    where = f"claim.{cid}"
    required(path, raw, ENTRY_KEYS, where, optional=("n_for_power",))

    def pick(key: str, allowed: tuple[str, ...]) -> str:
        return choice(path, f"{where}.{key}", raw[key], allowed)

    if raw["metric"] != claim.metric:
        raise fail(
            path, f"{where}.metric", "differs from the code's metric (a plan for other code)"
        )
    if raw["test"] != test_of(claim):
        raise fail(path, f"{where}.test", f"the code runs {test_of(claim)!r}")
    if not isinstance(raw["primary"], bool) or not isinstance(raw["underpowered"], bool):
        raise fail(path, where, "primary and underpowered must be true or false")
    n_for = raw.get("n_for_power")
    curve = raw["power"]
    if not isinstance(curve, list) or len(curve) not in (0, len(ns)):
        raise fail(path, f"{where}.power", f"must list a power for each of judge.ns ({len(ns)})")
    return Entry(
        id=cid,
        metric=raw["metric"],
        direction=number(path, f"{where}.direction", raw["direction"], lo=-1, hi=1, integer=True),
        margin=float(number(path, f"{where}.margin", raw["margin"], lo=1e-12)),
        scale=pick("scale", SCALES),
        primary=raw["primary"],
        test=raw["test"],
        family=pick("family", FAMILIES),
        target=pick("target", OUTCOMES),
        n=number(path, f"{where}.n", raw["n"], lo=1, integer=True),
        n_for_power=None
        if n_for is None
        else number(path, f"{where}.n_for_power", n_for, lo=1, integer=True),  # fmt: skip
        power_at_n=float(number(path, f"{where}.power_at_n", raw["power_at_n"], lo=0, hi=1)),
        underpowered=raw["underpowered"],
        pilot_effect=float(number(path, f"{where}.pilot_effect", raw["pilot_effect"])),
        power=tuple(float(number(path, f"{where}.power", x, lo=0, hi=1)) for x in curve),
    )


def load(path: Path | str, family: tuple[claims.Claim, ...] = claims.CLAIMS) -> Plan:
    """Read and check a plan file against the claims ``family``.

    Raises:
      PlanError: one line naming the file and the key at fault (no such file, not TOML,
        an unknown or missing key, a value out of range, a claim the code lacks or a
        claim of the code the plan lacks, a metric or test other than the code's).
    """
    path = Path(path)
    if not path.is_file():
        raise PlanError(f"{path}: no such plan file")
    try:
        raw = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise PlanError(f"{path}: not valid TOML ({err})") from None
    keys_of(path, raw, PLAN_KEYS, "")
    for key in PLAN_KEYS:
        if key not in raw:
            raise fail(path, key, "missing")
    conf = keys_of(path, raw["confirmation"], CONFIRMATION_KEYS, "confirmation")
    judge = keys_of(path, raw["judge"], JUDGE_KEYS, "judge")
    table = keys_of(path, raw["claim"], tuple(raw["claim"]), "claim")
    by_id = {c.id: c for c in family}
    unknown = [cid for cid in table if cid not in by_id]
    if unknown:
        raise fail(path, f"claim.{unknown[0]}", "no such claim in carryjax.analysis.claims")
    absent = [cid for cid in by_id if cid not in table]
    if absent:
        raise fail(path, f"claim.{absent[0]}", "missing (every claim needs its line)")
    pilot = raw["pilot"]
    if not isinstance(pilot, list) or not all(isinstance(x, str) for x in pilot):
        raise fail(path, "pilot", "must be a list of sweep names")
    ns = judge.get("ns")
    if not isinstance(ns, list) or not all(isinstance(n, int) and n >= 1 for n in ns):
        raise fail(path, "judge.ns", "must be a list of integers >= 1")
    if not isinstance(conf.get("sweep"), str):
        raise fail(path, "confirmation.sweep", "must be a sweep file's name")
    return Plan(
        path=path,
        sha256=sha256(path),
        alpha=float(number(path, "alpha", raw["alpha"], lo=1e-6, hi=0.5)),
        target_power=float(number(path, "target_power", raw["target_power"], lo=0.01, hi=1)),
        pilot=tuple(pilot),
        sweep=conf["sweep"],
        first_seed=number(
            path, "confirmation.first_seed", conf.get("first_seed"), lo=0, integer=True
        ),  # fmt: skip
        seeds=number(path, "confirmation.seeds", conf.get("seeds"), lo=1, integer=True),
        judge=dict(judge),
        entries={c.id: _entry(path, c.id, table[c.id], c, ns) for c in family},
    )


def family(
    plan: Plan, family: tuple[claims.Claim, ...] = claims.CLAIMS
) -> tuple[claims.Claim, ...]:
    """The claims as the plan states them: each with the plan's direction, margin, scale
    and primary flag (the code's measure and metric)."""
    out = []
    for claim in family:
        e = plan.entries[claim.id]
        out.append(claim._replace(direction=e.direction, margin=e.margin, primary=e.primary,
                                  relative=e.scale == "relative",
                                  log_ratio=e.scale == "log-ratio"))  # fmt: skip
    return tuple(out)


def check_run(plan: Plan, summary: dict, directory: Path | str = "the run") -> None:
    """Raise ``PlanMismatch`` unless the run's ``sweep.json`` names this plan's hash."""
    ran = summary.get("plan_sha256")
    if ran is None:
        raise PlanMismatch(f"{directory}: ran under no plan; judge it without --plan")
    if ran != plan.sha256:
        raise PlanMismatch(
            f"{directory} ran under plan {ran[:12]}, but {plan.path} is {plan.sha256[:12]}: "
            "judge it against the plan it ran under"
        )


# ------------------------------------------------------------------------ the plan file

PLAN_HEADER = """\
# The frozen analysis plan of the confirmation grid ({sweep}), written by
# `python -m carryjax plan` from the pilot ({pilot}: seeds {pilot_seeds}, exploratory)
# and committed before the confirmation grid ran. The confirmation's sweep.json records
# this file's SHA-256; the report judges the run only against a plan of that hash.
#
# Per claim: the metric (as the code computes it), the paper's direction (+1: A > B,
# -1: A < B, 0: A and B differ little), the margin (the smallest difference that
# matters, in the claim's units; a log ratio on the "log-ratio" scale), primary or
# secondary, the test, the family Holm's correction runs within, the outcome the claim
# is powered for (where the pilot's point estimate lies), n (seeds per arm; timing
# repeats for a step's cost), the smallest n of the power table reaching the target
# power (absent: none up to {n_max}), the pilot's power at n, and whether the claim is
# underpowered at n (declared here, in advance), and its power at each n of [judge].ns.
#
# The power analysis: {resamples} resamples of the pilot's per-seed rows at each n (with
# replacement), each judged by the bootstrap-normal test (the statistic, its standard
# error from {inner} inner paired resamples, normal tails), Holm within the family;
# the power is the share of resamples whose adjusted p of the target is below alpha.
#
# The verdicts: each claim's test on the confirmation grid's seeds, Holm within its
# family; an inconclusive claim declared underpowered here reads "underpowered". Beside
# them, without verdicts of their own: P(A > B) with its paired bootstrap interval; each
# ablation's success rate (final greedy return >= 0.9 V*) with its Clopper-Pearson
# interval and McNemar's exact test (paired by seed); each time to the threshold as
# censored data (Kaplan-Meier curves, the two-sided log-rank test); performance profiles
# of the final greedy return / V*; each verdict's stability (how often 200 random subsets
# of the pilot's size, 10 seeds, of the confirmation's give its adjusted verdict, by the
# test above) and its sensitivity (the full procedure with every margin x0.5 and x2, and
# with the convergence threshold at 0.85 and 0.95).
"""


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, float):
        return repr(round(value, 6))
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return str(value)


def plan_text(
    table: Sequence,
    family: tuple[claims.Claim, ...],
    *,
    pilot: Sequence[str],
    pilot_seeds: str,
    sweep: str,
    first_seed: int,
    seeds: int,
    fixed: Mapping[str, int],
    settings: Any,
    alpha: float = stats.ALPHA,
    target_power: float = 0.8,
) -> str:
    """The plan file's text (``load`` reads it) from the power table: rows of
    ``decide.power_table`` (``claim``, ``target``, ``point``, ``power`` as ``{n: power}``);
    a claim of ``family`` without a row has no pilot values (underpowered)."""
    by_row = {r.claim: r for r in table}
    ns = sorted({n for r in table for n in r.power})
    lines = PLAN_HEADER.format(sweep=sweep, pilot=", ".join(pilot), pilot_seeds=pilot_seeds,
                               n_max=max(ns), resamples=settings.resamples,
                               inner=settings.inner).splitlines()  # fmt: skip
    lines += [
        "",
        f"alpha = {alpha}",
        f"target_power = {target_power}",
        f"pilot = {toml_value(list(pilot))}",
        "",
        "[confirmation]",
        f"sweep = {toml_value(sweep)}",
        f"first_seed = {first_seed}",
        f"seeds = {seeds}",
        "",
        "[judge]",
        f"resamples = {settings.resamples}",
        f"inner = {settings.inner}",
        f"seed = {settings.seed}",
        f"ns = {toml_value(ns)}",
    ]
    for claim in family:
        row = by_row.get(claim.id)
        n = fixed.get(claim.id, seeds)
        at_n = float("nan") if row is None else interpolated(row.power, n)
        n_power = None if row is None else power.smallest_n(row.power, target_power)
        entry = {
            "metric": claim.metric,
            "direction": claim.direction,
            "margin": float(claim.margin),
            "scale": scale_of(claim),
            "primary": claim.primary,
            "test": test_of(claim),
            "family": family_name(claim),
            "target": "reproduced" if row is None else row.target,
            "n": n,
            "power_at_n": 0.0 if not np.isfinite(at_n) else at_n,
            "underpowered": not (np.isfinite(at_n) and at_n >= target_power),
            "pilot_effect": 0.0 if row is None or not np.isfinite(row.point) else row.point,
            "power": [] if row is None else [row.power[k] for k in ns],
        }
        if n_power is not None:
            entry["n_for_power"] = n_power
        lines += ["", f'[claim."{claim.id}"]']
        lines += [f"{key} = {toml_value(value)}" for key, value in entry.items()]
    return "\n".join(lines) + "\n"


def interpolated(curve: Mapping[int, float], n: int) -> float:
    """A power curve's value at ``n``: its own there, else linear between its two nearest
    ns (the end one's beyond them)."""
    ns = sorted(curve)
    if n in curve:
        return curve[n]
    return float(np.interp(n, ns, [curve[k] for k in ns]))
