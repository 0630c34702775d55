"""The studies' frozen plan: their levels, endpoints, tests, n and power, from the pilot.

    python -m carryjax plan-study runs/study_pilot [--out sweeps/study_plan.toml] [--max-n 50]

reads the pilot (``sweeps/study_pilot.toml``, exploratory), keeps the difficulty levels
by the rule the pilot's sweep file states (``choose_levels``: the levels whose random
sampling success rates lie nearest 0.9, 0.6 and 0.3), the regime's level (the kept
level of lowest baseline success), and each agents endpoint's direction (where the
pilot's point lies), simulates each study's power at every n of ``NS``
(``study.power_table``: each endpoint's target outcome and its power there), sets n
(``seeds_for``) and writes the plan file. It is committed *before* the
confirmation (``sweeps/study.toml``, which names it: its SHA-256 goes into the run's
``sweep.json``) runs, and the report (``python -m carryjax report study``) judges the
run only against a plan of that hash.

The plan governs: ``endpoints`` gives each endpoint with the plan's direction, margin
and role; ``load`` refuses a plan whose test text differs from the code's (the plan was
written for other code), an unknown or missing key, or a value out of range, in one line.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from carryjax.analysis import plan, power, stats, study
from carryjax.run import io, results

NS = (10, 20, 30, 40, 50, 60, 80, 100, 150)  # the power table's seeds per arm
MIN_N = 40  # the confirmation's seeds per arm at least, where the budget allows
TARGET_POWER = 0.8
POWER_REPS = 400
CANDIDATES = ("hard", "far", "sparse", "sparse_far", "sparse_far_short")
AIMS = (0.9, 0.6, 0.3)  # the baseline success rates the kept levels lie nearest
PLAN_KEYS = ("alpha", "target_power", "threshold", "pilot", "confirmation", "power",
             "levels", "regime", "endpoint")  # fmt: skip
CONFIRMATION_KEYS = ("sweep", "first_seed", "seeds", "max_seeds")
POWER_KEYS = ("reps", "seed", "ns")
ENTRY_KEYS = (
    *("study", "ablation", "a", "b", "kind", "direction", "margin", "role", "text", "test"),
    *("target", "pilot_effect", "power_at_n", "n_for_power", "underpowered", "power"),
)


class Entry(NamedTuple):
    """One endpoint as the plan fixes it, with its pilot power."""

    endpoint: study.Endpoint
    target: str
    pilot_effect: float
    power_at_n: float
    n_for_power: int | None
    underpowered: bool
    power: tuple[float, ...]  # at each n of the plan's power.ns


class Plan(NamedTuple):
    path: Path
    sha256: str
    alpha: float
    target_power: float
    threshold: float
    pilot: str
    sweep: str
    first_seed: int
    seeds: int  # n: runs per arm in the confirmation
    max_seeds: int  # what the budget allows
    ns: tuple[int, ...]
    levels: tuple[str, ...]
    regime: str
    entries: dict[str, Entry]

    def endpoints(self, studies: Sequence[str] = study.STUDIES) -> list[study.Endpoint]:
        """The plan's endpoints of ``studies``, in the file's order."""
        return [e.endpoint for e in self.entries.values() if e.endpoint.study in studies]

    def underpowered(self) -> dict[str, bool]:
        return {k: e.underpowered for k, e in self.entries.items()}


# ------------------------------------------------------------------------ reading


def _entry(path: Path, eid: str, raw: Any, ns: tuple[int, ...]) -> Entry:
    where = f"endpoint.{eid}"
    plan.required(path, raw, ENTRY_KEYS, where, optional=("n_for_power",))

    def choice(key: str, allowed: Sequence[str]) -> str:
        return plan.choice(path, f"{where}.{key}", raw[key], allowed)

    kind = choice("kind", study.KINDS)
    if raw["test"] != study.TESTS[kind]:
        raise plan.fail(path, f"{where}.test", f"the code runs {study.TESTS[kind]!r}")
    if not isinstance(raw["underpowered"], bool):
        raise plan.fail(path, f"{where}.underpowered", "must be true or false")
    for key in ("ablation", "a", "b", "text"):
        if not isinstance(raw[key], str) or not raw[key]:
            raise plan.fail(path, f"{where}.{key}", "must be a non-empty string")
    direction = plan.number(path, f"{where}.direction", raw["direction"], lo=-1, hi=1, integer=True)
    if direction == 0:
        raise plan.fail(path, f"{where}.direction", "must be +1 or -1")
    curve = raw["power"]
    if not isinstance(curve, list) or len(curve) != len(ns):
        raise plan.fail(
            path, f"{where}.power", f"must list a power for each of power.ns ({len(ns)})"
        )
    n_for = raw.get("n_for_power")
    endpoint = study.Endpoint(
        eid, choice("study", study.STUDIES), raw["ablation"], raw["a"], raw["b"], kind,
        direction, float(plan.number(path, f"{where}.margin", raw["margin"], lo=1e-12)),
        choice("role", study.ROLES), raw["text"],
    )  # fmt: skip
    return Entry(
        endpoint,
        choice("target", study.DECIDED),
        float(plan.number(path, f"{where}.pilot_effect", raw["pilot_effect"])),
        float(plan.number(path, f"{where}.power_at_n", raw["power_at_n"], lo=0, hi=1)),
        None if n_for is None else plan.number(path, f"{where}.n_for_power", n_for, lo=1,
                                               integer=True),
        raw["underpowered"],
        tuple(float(plan.number(path, f"{where}.power", x, lo=0, hi=1)) for x in curve),
    )  # fmt: skip


def load(path: Path | str) -> Plan:
    """Read and check a study plan file.

    Raises:
      plan.PlanError: one line naming the file and the key at fault.
    """
    path = Path(path)
    if not path.is_file():
        raise plan.PlanError(f"{path}: no such plan file")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise plan.PlanError(f"{path}: not TOML: {err}") from None
    plan.keys_of(path, raw, PLAN_KEYS, "")
    missing = [k for k in PLAN_KEYS if k not in raw]
    if missing:
        raise plan.fail(path, "plan", f"missing {', '.join(missing)}")
    conf = plan.required(path, raw["confirmation"], CONFIRMATION_KEYS, "confirmation")
    pw = plan.required(path, raw["power"], POWER_KEYS, "power")
    ns = pw["ns"]
    if (
        not isinstance(ns, list)
        or not ns
        or any(isinstance(n, bool) or not isinstance(n, int) or n < 2 for n in ns)
    ):
        raise plan.fail(path, "power.ns", "must be a list of integers >= 2")
    levels = raw["levels"]
    if not isinstance(levels, list) or not levels or not all(isinstance(x, str) for x in levels):
        raise plan.fail(path, "levels", "must be a list of level names")
    if raw["regime"] not in levels:
        raise plan.fail(
            path, "regime", f"must be one of the levels {levels}, got {raw['regime']!r}"
        )
    if not isinstance(raw["endpoint"], dict):
        raise plan.fail(path, "endpoint", "must be a table of endpoints")
    entries = raw["endpoint"]

    def count(key: str, lo: int) -> int:
        return plan.number(path, f"confirmation.{key}", conf[key], lo=lo, integer=True)

    if not entries:
        raise plan.fail(path, "endpoint", "no endpoints")
    return Plan(
        path=path,
        sha256=plan.sha256(path),
        alpha=float(plan.number(path, "alpha", raw["alpha"], lo=1e-9, hi=0.5)),
        target_power=float(plan.number(path, "target_power", raw["target_power"], lo=0, hi=1)),
        threshold=float(plan.number(path, "threshold", raw["threshold"], lo=1e-9, hi=1)),
        pilot=str(raw["pilot"]),
        sweep=str(conf["sweep"]),
        first_seed=count("first_seed", 0),
        seeds=count("seeds", 2),
        max_seeds=count("max_seeds", 2),
        ns=tuple(ns),
        levels=tuple(levels),
        regime=raw["regime"],
        entries={k: _entry(path, k, v, tuple(ns)) for k, v in entries.items()},
    )  # fmt: skip


def check_run(p: Plan, summary: dict, directory: Path | str = "the run") -> None:
    """``plan.check_run`` for a study plan: ``PlanMismatch`` unless the hashes agree and
    the run has the plan's seeds."""
    plan.check_run(p, summary, directory)  # type: ignore[arg-type]
    seeds = list(summary.get("seeds", []))
    if seeds != list(range(p.first_seed, p.first_seed + p.seeds)):
        span = f"{min(seeds)}-{max(seeds)}" if seeds else "none"
        raise plan.PlanMismatch(
            f"{directory}: ran seeds {span}, the plan {p.first_seed}-{p.first_seed + p.seeds - 1}"
        )


# ------------------------------------------------------------------------ choosing


def choose_levels(rates: Mapping[str, float], aims: Sequence[float] = AIMS) -> list[str]:
    """The levels (``rates``: level -> baseline success rate, in the candidates' order)
    whose rates lie nearest each aim in turn, each level once, ties to the earlier."""
    left, kept = list(rates), []
    for aim in aims:
        best = min(left, key=lambda lv: (abs(rates[lv] - aim), left.index(lv)))
        kept.append(best)
        left.remove(best)
    return sorted(kept, key=list(rates).index)


def endpoints_for(levels: Sequence[str], regime: str, directions: Mapping[str, int]):
    """Every study's endpoints: the difficulty study's on ``levels``, the regime's on
    ``regime``, the agents' with ``directions``."""
    return [*study.difficulty_endpoints(levels), *study.regime_endpoints(regime),
            *study.agent_endpoints(directions)]  # fmt: skip


def agent_directions(points: Mapping[str, float]) -> dict[str, int]:
    """Each agents endpoint's direction: the sign of its pilot point effect (``points``:
    endpoint id -> effect; +1 at 0)."""
    out = {}
    for e in study.agent_endpoints({}):
        out[e.id] = -1 if points[e.id] < 0 else +1
    return out


def seeds_for(curves: Mapping[str, Mapping[int, float]], primary: Sequence[str], max_n: int,
              target: float = TARGET_POWER) -> int:  # fmt: skip
    """The confirmation's n: the smallest n of the table, at least ``MIN_N``, at which every
    primary endpoint reaches ``target`` power; ``max_n`` (what the budget allows) when
    none up to it does."""
    need = [power.smallest_n(curves[eid], target) for eid in primary]
    if any(n is None or n > max_n for n in need):
        return max_n
    return min(max_n, max([MIN_N, *need]))


# ------------------------------------------------------------------------ writing

HEADER = """\
# The studies' frozen analysis plan, written by `python -m carryjax plan-study` from
# the pilot ({pilot}: sweeps/study_pilot.toml, seeds {pilot_seeds}, exploratory) and
# committed before the confirmation ({sweep}) ran. The confirmation's sweep.json
# records this file's SHA-256; the report judges the run only against a plan of that hash.
#
# levels: the difficulty levels kept by the pilot's rule (random sampling's success
# rates nearest 0.9, 0.6 and 0.3); regime: the kept level of lowest baseline success,
# where the paper's Sec. V-C is studied. A run succeeds when its final greedy return is
# >= threshold of its own action set's exact V*(start).
#
# Per endpoint: the study, the ablation and the arms A and B, the kind (success, time,
# value) and its test, the direction (+1: A's effect positive), the margin (the smallest
# effect that matters, in the effect's units: a rate difference; a ratio - 1), the role
# (Holm's correction runs within each study's primary endpoints, and apart within its
# secondary ones, which are exploratory), the target (the decided verdict the design is
# most likely to give), the pilot's effect, the power at n (the chance of the target),
# whether the endpoint is underpowered at n (declared here, in advance), the smallest n
# of power.ns reaching target_power (absent: none), and the power at each n of power.ns.
#
# The power: {reps} simulated confirmations at each n, success counts drawn binomially
# from the pilot's rates (k + 1/2) / (n + 1), times and value errors resampled from the
# pilot's runs, each endpoint judged by its test, Holm within its family. An endpoint's
# target is the decided verdict its simulations give most often at the table's largest
# n, its power the share giving it. n is the smallest n (at least {min_n}) at which every
# primary endpoint reaches target_power, or max_seeds when none up to it does: the seeds
# per arm the 30-minute budget allows on this machine.
"""


def plan_text(entries: Sequence[Entry], *, pilot: str, pilot_seeds: str, sweep: str,
              first_seed: int, seeds: int, max_seeds: int, levels: Sequence[str], regime: str,
              ns: Sequence[int], reps: int, seed: int, alpha: float = stats.ALPHA,
              target_power: float = TARGET_POWER) -> str:  # fmt: skip
    """The plan file's text (``load`` reads it)."""
    t = plan.toml_value
    lines = HEADER.format(pilot=pilot, pilot_seeds=pilot_seeds, sweep=sweep, reps=reps,
                          min_n=MIN_N).splitlines()  # fmt: skip
    lines += [
        "",
        f"alpha = {alpha}",
        f"target_power = {target_power}",
        f"threshold = {study.THRESHOLD}",
        f"pilot = {t(pilot)}",
        f"levels = {t(list(levels))}",
        f"regime = {t(regime)}",
        "",
        "[confirmation]",
        f"sweep = {t(sweep)}",
        f"first_seed = {first_seed}",
        f"seeds = {seeds}",
        f"max_seeds = {max_seeds}",
        "",
        "[power]",
        f"reps = {reps}",
        f"seed = {seed}",
        f"ns = {t(list(ns))}",
    ]
    for entry in entries:
        e = entry.endpoint
        body = {
            "study": e.study, "ablation": e.ablation, "a": e.a, "b": e.b, "kind": e.kind,
            "direction": e.direction, "margin": float(e.margin), "role": e.role,
            "text": e.text, "test": study.TESTS[e.kind], "target": entry.target,
            "pilot_effect": entry.pilot_effect, "power_at_n": entry.power_at_n,
            "underpowered": entry.underpowered, "power": list(entry.power),
        }  # fmt: skip
        if entry.n_for_power is not None:
            body["n_for_power"] = entry.n_for_power
        lines += ["", f'[endpoint."{e.id}"]', *(f"{k} = {t(v)}" for k, v in body.items())]
    return "\n".join(lines) + "\n"


def write_plan(pilot_dir: Path | str, out: Path | str, *, max_n: int, sweep: str,
               first_seed: int, reps: int = POWER_REPS, seed: int = 0,
               ns: Sequence[int] = NS) -> Plan:  # fmt: skip
    """The plan from the pilot, written to ``out`` (atomically) and read back."""
    res = results.load_results(pilot_dir)
    present = [lv for lv in CANDIDATES if res.arm(lv, study.BASELINE) is not None]
    if len(present) < len(AIMS):
        raise results.MissingResults(
            f"{pilot_dir}: {len(present)} candidate levels ({', '.join(present) or 'none'}) of "
            f"{', '.join(CANDIDATES)}; the rule keeps {len(AIMS)}"
        )
    base = {lv: study.outcome(res, lv, study.BASELINE) for lv in present}
    levels = choose_levels({lv: float(o.success.mean()) for lv, o in base.items()})
    regime = min(levels, key=lambda lv: (float(base[lv].success.mean()), levels.index(lv)))
    provisional = endpoints_for(levels, regime, {})  # the ids and arms; directions below
    pilot = study.outcomes(res, provisional)
    points = {e.id: float(study.test(e, pilot[e.ablation, e.a], pilot[e.ablation, e.b])
                          .effect.point) for e in provisional}  # fmt: skip
    endpoints = endpoints_for(levels, regime, agent_directions(points))
    ns = sorted({*ns, max_n})
    entries = []
    by_study = {s: [e for e in endpoints if e.study == s] for s in study.STUDIES}
    targets: dict[str, str] = {}
    curves: dict[str, dict[int, float]] = {}
    for s, group in by_study.items():
        print(f"power: {s} ({len(group)} endpoints, n = {ns})", file=sys.stderr, flush=True)
        got = study.power_table(group, pilot, ns, reps=reps, seed=seed)
        targets.update(got[0])
        curves.update(got[1])
    primary = [e.id for e in endpoints if e.role == "primary"]
    n = seeds_for(curves, primary, max_n)
    for e in endpoints:
        curve = curves[e.id]
        at_n = plan.interpolated(curve, n)
        entries.append(Entry(e, targets[e.id], points[e.id], at_n,
                             power.smallest_n(curve, TARGET_POWER),
                             at_n < TARGET_POWER, tuple(curve[k] for k in ns)))  # fmt: skip
    seeds = res.summary["seeds"]
    text = plan_text(entries, pilot=str(pilot_dir), pilot_seeds=f"{min(seeds)}-{max(seeds)}",
                     sweep=sweep, first_seed=first_seed, seeds=n, max_seeds=max_n,
                     levels=levels, regime=regime, ns=ns, reps=reps, seed=seed)  # fmt: skip
    io.atomic_write_bytes(out, text.encode())
    return load(out)


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    parser.add_argument("pilot", help="the pilot's sweep directory (runs/study_pilot)")
    parser.add_argument("--out", default="sweeps/study_plan.toml", help="the plan file")
    parser.add_argument(
        "--max-n",
        type=int,
        default=50,
        help="seeds per arm the confirmation's budget allows (default 50)",
    )
    parser.add_argument("--sweep", default="sweeps/study.toml", help="the confirmation sweep")
    parser.add_argument(
        "--first-seed", type=int, default=2000, help="the confirmation's first seed (default 2000)"
    )
    parser.add_argument(
        "--reps", type=int, default=POWER_REPS, help=f"simulations per n (default {POWER_REPS})"
    )
    args = parser.parse_args(argv)
    if args.max_n < 2 or args.reps < 1:
        print(f"error: --max-n {args.max_n} must be >= 2 and --reps {args.reps} >= 1",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        p = write_plan(args.pilot, args.out, max_n=args.max_n, sweep=args.sweep,
                       first_seed=args.first_seed, reps=args.reps)  # fmt: skip
    except (results.MissingResults, plan.PlanError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"{p.path}: levels {', '.join(p.levels)}; regime {p.regime}; n = {p.seeds} "
          f"(budget {p.max_seeds}); {len(p.entries)} endpoints; SHA-256 {p.sha256}")  # fmt: skip
    for entry in p.entries.values():
        if entry.endpoint.role == "primary":
            print(f"  {entry.endpoint.id}: {entry.target}, power at n {entry.power_at_n:.2f}"
                  f"{' (underpowered)' if entry.underpowered else ''}")  # fmt: skip
    return 0
