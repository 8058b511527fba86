"""Every list of settings, algorithms and kernels agrees with the core's tables."""

from __future__ import annotations

import argparse
import ast
import importlib.util
import re
from pathlib import Path

import pytest

import felis
from felis import _core
from felis.cli import build_parser
from felis.cli.arguments import whole_number
from felis.config import _KERNELS, SETTINGS

ROOT = Path(__file__).resolve().parents[1]


def stub_literal(alias: str) -> list[str]:
    """The strings of ``alias = Literal[...]`` in ``_core.pyi``."""
    tree = ast.parse((Path(felis.__file__).parent / "_core.pyi").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", None) == alias:
            assert isinstance(node.value, ast.Subscript), alias
            return [
                ast.literal_eval(e)
                for e in ast.walk(node.value.slice)
                if isinstance(e, ast.Constant)
            ]
    raise AssertionError(f"_core.pyi has no {alias}")


def test_the_stubs_literals_are_the_modules_tables() -> None:
    assert stub_literal("AlgorithmName") == _core.algorithms()
    assert stub_literal("Kernels") == _core.kernel_names()


def test_the_registry_and_the_table_agree() -> None:
    table: dict[str, _core.SettingSchema] = {s["name"]: s for s in _core.settings_schema()}
    rows = _core.algorithm_schema()
    assert [a["name"] for a in rows] == _core.algorithms()
    for a in rows:
        defaults = _core.default_settings(a["name"])
        assert list(defaults) == a["settings"]
        for name, value in defaults.items():
            row = table[name]
            assert row["defaults"][a["name"]] == value
            assert isinstance(value, int) == (row["kind"] == "whole"), name
    assert {a for s in table.values() for a in s["defaults"]} == set(_core.algorithms())


@pytest.mark.parametrize("row", _core.settings_schema(), ids=lambda r: r["name"])
def test_each_range_is_the_one_the_agent_enforces(row: dict) -> None:
    algorithm = next(iter(row["defaults"]))
    key = "lambda_" if row["name"] == "lambda" else row["name"]
    outside = [row["min"] - 1]
    if row["min_open"]:
        outside.append(row["min"])
    if row["max"] < float("inf"):
        outside.append(row["max"] * 10 if row["max"] > 1 else row["max"] + 1)
        if row["max_open"]:
            outside.append(row["max"])
    for value in outside:
        with pytest.raises(ValueError, match=re.escape(f"{row['name']} must be {row['rule']}")):
            _core.Agent(algorithm, 2, 1, **{key: value})


def test_config_and_cli_take_the_table() -> None:
    table = _core.settings_schema()
    assert list(SETTINGS) == [s["name"] for s in table]
    assert [whole for _, whole in SETTINGS.values()] == [s["kind"] == "whole" for s in table]
    assert list(_KERNELS) == _core.kernel_names()
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    train = sub.choices["train"]
    options = {o: a for a in train._actions for o in a.option_strings}
    assert list(options["--kernels"].choices) == _core.kernel_names()
    for s in table:
        action = options[f"--{s['name'].replace('_', '-')}"]
        assert action.type is (whole_number if s["kind"] == "whole" else float), s["name"]


def docs_hooks():
    """The site's build hooks (scripts/docs_hooks.py), which make the learners' settings tables."""
    spec = importlib.util.spec_from_file_location("docs_hooks", ROOT / "scripts" / "docs_hooks.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("algorithm", _core.algorithms())
def test_each_learners_page_tables_its_settings_from_the_core(
    algorithm: _core.AlgorithmName,
) -> None:
    page = (ROOT / "docs" / "learners" / f"{algorithm}.md").read_text(encoding="utf-8")
    assert f"<!-- settings: {algorithm} -->" in page
    table = docs_hooks().settings_table(algorithm)
    listed = re.findall(r"^\| `(\w+)` \|", table, flags=re.M)
    assert listed == list(_core.default_settings(algorithm))


def test_no_page_types_a_table_of_settings() -> None:
    # The settings are tabled once, from the core, when the site is built: a row of a hand-typed
    # table that starts with a setting's name would be a second copy, and drift.
    names = {s["name"] for s in _core.settings_schema()}
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    typed = [
        (page.name, name)
        for page in pages
        for name in re.findall(r"^\| `(\w+)`", page.read_text(encoding="utf-8"), flags=re.M)
        if name in names
    ]
    assert not typed
