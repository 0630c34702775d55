"""Tests for ``carryjax.analysis.study_plan``: the levels' rule, the confirmation's n, the
plan file's round trip, its one-line errors, and a run tied to its plan."""

from __future__ import annotations

from pathlib import Path

import pytest

from carryjax.analysis import plan, study, study_plan
from carryjax.run import sweep

LEVELS = ["far", "sparse", "sparse_far_short"]
NS = (10, 40, 60)


def _entries() -> list[study_plan.Entry]:
    endpoints = study_plan.endpoints_for(LEVELS, "sparse_far_short", {})
    return [
        study_plan.Entry(e, "reproduced", 0.25, 0.5 + 0.01 * i, 40 if i % 2 else None,
                         i % 3 == 0, (0.1, 0.5, 0.6))
        for i, e in enumerate(endpoints)
    ]  # fmt: skip


def _write(tmp_path: Path, text: str | None = None) -> Path:
    path = tmp_path / "study_plan.toml"
    if text is None:
        text = study_plan.plan_text(
            _entries(), pilot="runs/study_pilot", pilot_seeds="0-9", sweep="sweeps/study.toml",
            first_seed=2000, seeds=40, max_seeds=60, levels=LEVELS, regime="sparse_far_short",
            ns=NS, reps=400, seed=0,
        )  # fmt: skip
    path.write_text(text)
    return path


def test_choose_levels__nearest_each_aim_ties_to_the_earlier():
    rates = {"hard": 0.7, "far": 0.6, "sparse": 0.8, "sparse_far": 0.4, "sparse_far_short": 0.3}
    assert study_plan.choose_levels(rates) == ["far", "sparse", "sparse_far_short"]
    tied = {"hard": 0.8, "far": 0.8, "sparse": 0.6, "sparse_far": 0.3}
    assert study_plan.choose_levels(tied) == ["hard", "sparse", "sparse_far"]  # hard first
    # each level once: 0.9 takes "a"; 0.6 and 0.3 are left "b" (nearer 0.6) then "c"
    assert study_plan.choose_levels({"a": 0.95, "b": 0.9, "c": 0.0}) == ["a", "b", "c"]


def test_seeds_for__smallest_n_powering_every_powerable_primary_endpoint():
    curves = {"x": {10: 0.3, 40: 0.7, 60: 0.85}, "y": {10: 0.9, 40: 1.0, 60: 1.0},
              "z": {10: 0.1, 40: 0.2, 60: 0.3}}  # fmt: skip
    assert study_plan.seeds_for(curves, ["x", "y"], max_n=80) == 60  # x's n
    assert study_plan.seeds_for(curves, ["y"], max_n=60) == study_plan.MIN_N  # at least 40
    assert study_plan.seeds_for(curves, ["x"], max_n=50) == 50  # x needs 60: all the budget
    assert study_plan.seeds_for(curves, ["y", "z"], max_n=60) == 60  # z never: all of it


def test_plan__round_trip(tmp_path):
    p = study_plan.load(_write(tmp_path))
    assert (p.seeds, p.max_seeds, p.first_seed, p.ns) == (40, 60, 2000, NS)
    assert p.levels == tuple(LEVELS) and p.regime == "sparse_far_short"
    want = _entries()
    assert [e.endpoint for e in p.entries.values()] == [e.endpoint for e in want]
    got = p.entries[want[1].endpoint.id]
    assert (got.n_for_power, got.underpowered, got.power) == (40, False, (0.1, 0.5, 0.6))
    assert p.entries[want[0].endpoint.id].n_for_power is None
    assert len(p.sha256) == 64
    primary = [e for e in p.endpoints(["difficulty"]) if e.role == "primary"]
    assert len(primary) == 6


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t.replace("alpha = 0.05", "alpha = 0.05\nbeta = 1"), "beta: unknown key"),
        (lambda t: t.replace('regime = "sparse_far_short"', 'regime = "hard"'), "regime: must be"),
        (lambda t: t.replace("seeds = 40", "seeds = 1"), "confirmation.seeds: must be"),
        (lambda t: t.replace("Fisher's exact test", "a t-test", 1), "test: the code runs"),
        (lambda t: t.replace('kind = "success"', 'kind = "speed"', 1), "kind: must be one of"),
        (lambda t: t.replace("direction = 1", "direction = 0", 1), r"direction: must be \+1 or -1"),
        (lambda t: t.replace("power = [0.1, 0.5, 0.6]", "power = [0.1]", 1), "power: must list"),
        (lambda t: t.replace("underpowered = true", "underpowered = 1", 1), "underpowered"),
        (lambda t: t.replace("[power]", "[power]\nbogus = 2"), "power.bogus: unknown key"),
        (lambda t: t + "\n[", "not TOML"),
    ],
)
def test_plan__a_bad_file_is_refused_in_one_line(tmp_path, edit, message):
    good = _write(tmp_path).read_text()
    bad = edit(good)
    assert bad != good
    with pytest.raises(plan.PlanError, match=message) as err:
        study_plan.load(_write(tmp_path, bad))
    assert "\n" not in str(err.value) and str(tmp_path) in str(err.value)


def test_plan__no_such_file(tmp_path):
    with pytest.raises(plan.PlanError, match="no such plan file"):
        study_plan.load(tmp_path / "missing.toml")


def test_check_run__hash_and_seeds(tmp_path):
    p = study_plan.load(_write(tmp_path))
    seeds = list(range(2000, 2040))
    study_plan.check_run(p, {"plan_sha256": p.sha256, "seeds": seeds})
    with pytest.raises(plan.PlanMismatch, match="ran under plan"):
        study_plan.check_run(p, {"plan_sha256": "0" * 64, "seeds": seeds})
    with pytest.raises(plan.PlanMismatch, match="ran under no plan"):
        study_plan.check_run(p, {"seeds": seeds})
    with pytest.raises(plan.PlanMismatch, match="ran seeds 2000-2029, the plan 2000-2039"):
        study_plan.check_run(p, {"plan_sha256": p.sha256, "seeds": seeds[:30]})


def test_main__bad_arguments_exit_2(capsys, tmp_path):
    assert study_plan.main([str(tmp_path), "--max-n", "1"]) == 2
    assert "--max-n 1 must be >= 2" in capsys.readouterr().err
    assert study_plan.main([str(tmp_path / "nothing"), "--out", str(tmp_path / "p.toml")]) == 2
    assert "error:" in capsys.readouterr().err
    assert not (tmp_path / "p.toml").exists()


def test_study_toml__the_pilots_arms_on_the_plans_levels_and_fresh_seeds():
    root = Path(__file__).resolve().parents[1]
    pilot = sweep.load_sweep(root / "sweeps" / "study_pilot.toml")
    confirm = sweep.load_sweep(root / "sweeps" / "study.toml")
    p = study_plan.load(root / "sweeps" / "study_plan.toml")
    assert list(confirm.seeds) == list(range(p.first_seed, p.first_seed + p.seeds))
    assert not set(pilot.seeds) & set(confirm.seeds)
    assert confirm.plan == root / "sweeps" / "study_plan.toml"
    levels = {a.name: a for a in pilot.ablations}
    names = [a.name for a in confirm.ablations]
    assert names == [*p.levels, *study.AGENT_TASKS]
    for ablation in confirm.ablations:  # the same configs, arm for arm
        assert ablation.arms == levels[ablation.name].arms, ablation.name
    for e in p.endpoints():  # every arm an endpoint reads is run
        assert {e.a, e.b} <= set(levels[e.ablation].arms), e.id
