"""The package's layers (pyproject.toml's import-linter contracts) and its one command line:
``lint-imports`` keeps the tree and catches an upward import; ``python -m carryjax`` lists
its commands, each answers ``--help``, and every entry point of earlier releases runs its
command or exits 2 with one line naming it."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from carryjax import cli

ROOT = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")


def _lint(tree: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(LINT), "--config", "pyproject.toml", "--no-cache"],
        cwd=tree,
        capture_output=True,
        text=True,
        timeout=120,
    )


def _python(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=120
    )


def test_lint_imports__the_tree_keeps_every_contract():
    done = _lint(ROOT)
    assert done.returncode == 0, done.stdout[-2000:]
    assert "0 broken" in done.stdout


@pytest.mark.parametrize(
    "module, line",
    [
        ("env/rng.py", "from carryjax.run import io  # noqa: F401"),
        ("learn/dqn.py", "from carryjax.analysis import stats  # noqa: F401"),
        ("compat/__init__.py", "from carryjax.learn import networks  # noqa: F401"),
    ],
)
def test_lint_imports__an_upward_import_breaks_a_contract(tmp_path, module, line):
    shutil.copytree(ROOT / "carryjax", tmp_path / "carryjax")
    shutil.copy(ROOT / "pyproject.toml", tmp_path)
    with open(tmp_path / "carryjax" / module, "a") as f:
        f.write(f"\n{line}\n")
    done = _lint(tmp_path)
    assert done.returncode != 0
    importer = "carryjax." + module.removesuffix(".py").removesuffix("/__init__").replace("/", ".")
    imported = line.split()[1] + "." + line.split()[3]
    assert f"{importer} -> {imported}" in done.stdout, done.stdout[-2000:]


def test_cli__help_lists_every_command():
    done = _python("-m", "carryjax", "--help")
    assert done.returncode == 0, done.stderr
    for command in cli.COMMANDS:  # a long name's help goes on the next line
        assert re.search(rf"^    {re.escape(command)}\s", done.stdout, re.M), done.stdout


def test_cli__an_unknown_command_exits_2_naming_it():
    done = _python("-m", "carryjax", "trian")
    assert done.returncode == 2
    assert "invalid choice: 'trian'" in done.stderr


@pytest.mark.parametrize("command", sorted(cli.COMMANDS))
def test_cli__each_command_answers_help_under_its_own_name(command, capsys):
    # In this process (``cli.main`` as ``python -m carryjax`` calls it): a new interpreter a
    # command costs seconds of imports; the subprocess tests above cover ``__main__``.
    with pytest.raises(SystemExit) as done:
        cli.main([command, "--help"])
    out = capsys.readouterr().out
    assert done.value.code == 0
    assert out.startswith(f"usage: python -m carryjax {command}"), out[:200]


@pytest.mark.parametrize(
    "old, new",
    [
        ("carryjax.train", "python -m carryjax train"),
        ("carryjax.cli", "python -m carryjax train"),
        ("carryjax.agents_report", "python -m carryjax report agents"),
        ("carryjax.difficulty_report", "python -m carryjax report difficulty"),
    ],
)
def test_entry_point__a_retired_one_exits_2_in_one_line_naming_the_command(old, new):
    done = _python("-m", old, "--task", "easy")
    assert done.returncode == 2
    assert done.stdout == ""
    assert done.stderr == f"error: `python -m {old}` is now `{new}`\n"


@pytest.mark.parametrize("old", ["carryjax.sweep", "carryjax.figures", "carryjax.tasks"])
def test_entry_point__a_kept_one_runs_its_command(old):
    command = old.split(".")[1]
    done = _python("-m", old, "--help")
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"usage: python -m carryjax {command}"), done.stdout[:200]


def test_entry_point__imported_it_names_the_module_to_import():
    with pytest.raises(ImportError, match="import carryjax.learn.train"):
        import carryjax.train  # noqa: F401
