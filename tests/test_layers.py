"""Imports go one way down the layers (the contracts in pyproject.toml, run by import-linter),
and no module hides an import of felis inside a function to get round a cycle."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import felis

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = ROOT / "pyproject.toml"
PACKAGE = Path(felis.__file__).resolve().parent


def lint_imports(package_parent: Path) -> subprocess.CompletedProcess[str]:
    # A process of its own: import-linter finds felis on the path it is given.
    env = {**os.environ, "PYTHONPATH": str(package_parent)}
    code = (
        "import sys; from importlinter.cli import lint_imports; "
        "sys.exit(lint_imports(config_filename=sys.argv[1], no_cache=True, no_logo=True))"
    )
    return subprocess.run(
        [sys.executable, "-c", code, str(PYPROJECT)], capture_output=True, text=True, env=env
    )


def test_imports_go_one_way_down_the_layers() -> None:
    done = lint_imports(PACKAGE.parent)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "1 kept, 0 broken" in done.stdout


def test_an_upward_import_breaks_the_contract(tmp_path: Path) -> None:
    copy = tmp_path / "felis"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("*.so", "__pycache__"))
    evaluation = copy / "evaluation.py"
    evaluation.write_text(evaluation.read_text() + "\nfrom felis.training import make_env\n")
    done = lint_imports(tmp_path)
    assert done.returncode != 0
    assert "felis.evaluation is not allowed to import felis.training" in done.stdout


def _imports_in_functions(path: Path) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        for inner in ast.walk(node):
            if isinstance(inner, ast.Import):
                names = [alias.name for alias in inner.names]
            elif isinstance(inner, ast.ImportFrom):
                names = [inner.module or ""]
            else:
                continue
            found += [
                f"{path.name}:{inner.lineno} {n}" for n in names if n.split(".")[0] == "felis"
            ]
    return found


def test_no_module_imports_felis_inside_a_function() -> None:
    # felis.envs alone delays its own modules: registering an environment must not load MuJoCo.
    modules = [p for p in PACKAGE.rglob("*.py") if "envs" not in p.relative_to(PACKAGE).parts]
    assert len(modules) > 20
    assert [hit for path in modules for hit in _imports_in_functions(path)] == []
