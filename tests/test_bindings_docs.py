"""The bindings' docstrings, written in the Rust source so that ``help(felis.Agent)`` and
editors show them, say what the stub ``_core.pyi`` says (type checkers and editors read that):
one check keeps the two in step."""

from __future__ import annotations

import ast
import pydoc
import types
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


def public_members(cls: type) -> list[str]:
    """What a class of the bindings defines itself, ``__reduce__`` among them, but for what
    Python fills in: its dict and module, ``__new__`` (the class's docstring and signature tell
    the constructor) and type slots such as ``__repr__``, whose docstring CPython writes."""
    skip = {"__doc__", "__module__", "__new__", "__dict__", "__weakref__"}
    return [
        name
        for name, member in vars(cls).items()
        if name not in skip and not isinstance(member, types.WrapperDescriptorType)
    ]


def test_every_public_callable_of_the_bindings_is_documented() -> None:
    names = [n for n in dir(_core) if not n.startswith("_")]
    assert sorted(names) == sorted(n for n in _core.__all__ if not n.startswith("_"))
    classes = [n for n in names if isinstance(getattr(_core, n), type)]
    assert {"Agent", "CheckpointError", "DivergenceError"} <= set(classes)
    names += [f"{c}.{m}" for c in classes for m in public_members(getattr(_core, c))]
    assert {"Agent.act", "Agent.steps", "Agent.load", "Agent.__reduce__"} <= set(names)
    undocumented = [n for n in names if not words(runtime_doc(n))]
    assert not undocumented, f"no docstring in lib.rs: {undocumented}"


def test_help_of_the_agent_shows_its_constructor_and_every_members_docstring() -> None:
    # as help() prints it, less the bars that frame a class's text
    shown = words(pydoc.plain(pydoc.render_doc(felis.Agent)).replace(" |", " "))
    assert "Agent(algorithm, obs_dim, act_dim, *, seed=None, kernels='auto', **settings)" in shown
    assert words(felis.Agent.__doc__)[:200] in shown
    for name in public_members(felis.Agent):
        first_line = words((runtime_doc(f"Agent.{name}") or "").splitlines()[0])
        assert f"{name}" in shown and first_line in shown, name
