"""The frozen plan file: read and checked against the claims, applied to them, tied to a
run by its hash, and named by a sweep file."""

from pathlib import Path

import pytest

from carryjax.analysis import claims, plan
from carryjax.learn import config
from carryjax.run import sweep

ROOT = Path(__file__).resolve().parent.parent
PLAN = ROOT / "sweeps" / "plan.toml"


def edited(tmp_path: Path, old: str, new: str, count: int = 1) -> Path:
    text = PLAN.read_text()
    assert old in text, old
    path = tmp_path / "plan.toml"
    path.write_text(text.replace(old, new, count))
    return path


def test_committed_plan__has_every_claim_with_the_codes_metric_and_test():
    p = plan.load(PLAN)
    assert list(p.entries) == [c.id for c in claims.CLAIMS]
    assert p.sha256 == plan.sha256(PLAN) and len(p.sha256) == 64
    assert p.first_seed == 1000 and p.seeds >= 50  # disjoint from the pilot's 0-19
    for c in claims.CLAIMS:
        e = p.entries[c.id]
        assert e.metric == c.metric and e.test == plan.test_of(c)
        assert e.family == ("primary" if c.primary else "secondary")
        assert e.underpowered == (e.power_at_n < p.target_power)
        assert len(e.power) == len(p.judge["ns"])


def test_family__follows_the_plans_margin_direction_and_scale(tmp_path):
    block = '[claim."sampling-stable"]'
    text = PLAN.read_text()
    start = text.index(block)
    end = text.index("[claim.", start + 1)
    entry = text[start:end]
    changed = entry.replace("direction = -1", "direction = 1").replace(
        'scale = "log-ratio"', 'scale = "difference"'
    )
    margin = next(line for line in entry.splitlines() if line.startswith("margin = "))
    changed = changed.replace(margin, "margin = 0.5")
    path = tmp_path / "plan.toml"
    path.write_text(text[:start] + changed + text[end:])
    fam = {c.id: c for c in plan.family(plan.load(path))}
    got = fam["sampling-stable"]
    assert (got.direction, got.margin, got.log_ratio, got.relative) == (1, 0.5, False, False)
    same = {c.id: c for c in plan.family(plan.load(PLAN))}["sampling-stable"]
    assert (same.direction, same.log_ratio) == (-1, True)


@pytest.mark.parametrize(
    "old, new, names",
    [
        ("alpha = 0.05", "alpha = 0.05\nbeta = 1", "beta: unknown key"),
        ("seeds = 50", "seeds = 0", "confirmation.seeds"),
        ('family = "primary"', 'family = "tertiary"', "claim.bounds-train-return.family"),
        ('target = "reproduced"', 'target = "likely"', "claim.bounds-train-return.target"),
        ("direction = 1", "direction = 2", "claim.bounds-train-return.direction"),
        ('metric = "per seed', 'metric = "each seed', "claim.bounds-train-return.metric"),
        ('[claim."bounds-train-return"]', '[claim."bounds-new"]', "claim.bounds-new: no such"),
    ],
)
def test_load__a_bad_plan_is_one_line_naming_the_key(tmp_path, old, new, names):
    with pytest.raises(plan.PlanError) as err:
        plan.load(edited(tmp_path, old, new))
    message = str(err.value)
    assert names in message and "\n" not in message and "plan.toml" in message


def test_load__a_missing_claim_or_file_or_bad_toml_is_refused(tmp_path):
    text = PLAN.read_text()
    start = text.index('[claim."paths-obstacles"]')
    (tmp_path / "short.toml").write_text(text[:start])
    with pytest.raises(plan.PlanError, match="claim.paths-obstacles: missing"):
        plan.load(tmp_path / "short.toml")
    with pytest.raises(plan.PlanError, match="no such plan file"):
        plan.load(tmp_path / "none.toml")
    (tmp_path / "bad.toml").write_text("alpha = [")
    with pytest.raises(plan.PlanError, match="not valid TOML"):
        plan.load(tmp_path / "bad.toml")


def test_check_run__only_the_plan_the_run_names(tmp_path):
    p = plan.load(PLAN)
    plan.check_run(p, {"plan_sha256": p.sha256})  # the same plan: no error
    other = plan.load(edited(tmp_path, "target_power = 0.8", "target_power = 0.81"))
    with pytest.raises(plan.PlanMismatch, match=f"ran under plan {p.sha256[:12]}"):
        plan.check_run(other, {"plan_sha256": p.sha256}, "runs/confirmation")
    with pytest.raises(plan.PlanMismatch, match="ran under no plan"):
        plan.check_run(p, {})


def test_sweep__records_the_plan_it_names_and_refuses_a_missing_one(tmp_path):
    s = sweep.load_sweep(ROOT / "sweeps" / "confirmation.toml")
    assert s.plan == ROOT / "sweeps" / "plan.toml" and s.plan_sha256 == plan.sha256(PLAN)
    assert s.seeds == tuple(range(1000, 1000 + plan.load(PLAN).seeds))
    text = (ROOT / "sweeps" / "confirmation.toml").read_text()
    (tmp_path / "conf.toml").write_text(text)
    with pytest.raises(config.ConfigError, match="plan: .*plan.toml: no such plan file"):
        sweep.load_sweep(tmp_path / "conf.toml")
    assert sweep.load_sweep(ROOT / "sweeps" / "paper.toml").plan is None


def test_plan_text__what_the_plan_command_writes_loads_back(tmp_path):
    from carryjax.analysis import decide

    ns = (10, 50, 100)
    table = [
        decide.PowerRow(
            c.id,
            "reproduced",
            0.1 * (i + 1),
            20,
            dict(zip(ns, (0.1, 0.5 + i / 100, 0.9), strict=True)),
        )
        for i, c in enumerate(claims.CLAIMS[:-1])  # the last claim has no pilot rows
    ]
    fixed = {"actions-step-cost": 15}
    text = plan.plan_text(table, claims.CLAIMS, pilot=["a", "b"], pilot_seeds="0-19",
                            sweep="conf.toml", first_seed=1000, seeds=50, fixed=fixed,
                            settings=decide.Judge(40, 10, 0))  # fmt: skip
    path = tmp_path / "plan.toml"
    path.write_text(text)
    p = plan.load(path)
    assert (p.seeds, p.first_seed, p.pilot, p.judge["ns"]) == (50, 1000, ("a", "b"), list(ns))
    first = p.entries[claims.CLAIMS[0].id]
    assert first.power == (0.1, 0.5, 0.9) and first.power_at_n == 0.5 and first.underpowered
    assert first.n_for_power == 100 and first.pilot_effect == pytest.approx(0.1)
    assert p.entries["actions-step-cost"].n == 15
    last = p.entries[claims.CLAIMS[-1].id]
    assert last.underpowered and last.power == () and last.n_for_power is None
