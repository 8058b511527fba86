"""The bindings' docstrings, written in the Rust source so that ``help(felis.Agent)`` and
editors show them, say what the stub ``_core.pyi`` says (type checkers and editors read that):
one check keeps the two in step."""

from __future__ import annotations

import ast
from pathlib import Path

import felis
from felis import _core

STUB = Path(felis.__file__).resolve().parent / "_core.pyi"


def stub_docstrings() -> dict[str, str]:
    """Each docstring of the stub by its dotted name (``Agent.learn``), where the compiled module
    has that name (the TypedDicts exist only for type checkers)."""
    docs: dict[str, str] = {}
    for node in ast.parse(STUB.read_text(encoding="utf-8")).body:
        if not isinstance(node, (ast.ClassDef, ast.FunctionDef)) or not hasattr(_core, node.name):
            continue
        if (doc := ast.get_docstring(node)) is not None:
            docs[node.name] = doc
        for member in node.body if isinstance(node, ast.ClassDef) else []:
            if isinstance(member, ast.FunctionDef) and (doc := ast.get_docstring(member)):
                docs[f"{node.name}.{member.name}"] = doc
    return docs


def runtime_doc(dotted: str) -> str | None:
    obj: object = _core
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj.__doc__


def words(text: str | None) -> str:
    return " ".join((text or "").split())


def test_the_compiled_module_carries_the_stubs_docstrings() -> None:
    docs = stub_docstrings()
    assert {"Agent", "Agent.learn", "Agent.steps", "DivergenceError", "peak_gflops"} <= set(docs)
    differ = [name for name, doc in docs.items() if words(runtime_doc(name)) != words(doc)]
    assert not differ, f"docstrings that differ between lib.rs and _core.pyi: {differ}"


def test_every_public_name_of_the_bindings_is_documented() -> None:
    names = [n for n in _core.__all__ if not n.startswith("_")]
    names += [f"Agent.{n}" for n in vars(_core.Agent) if not n.startswith("_")]
    undocumented = [n for n in names if not words(runtime_doc(n))]
    assert not undocumented, f"no docstring in lib.rs: {undocumented}"
