"""The examples of the user guide (docs/guide/) run as they are written."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import felis

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "guide"


def code_blocks() -> list[str]:
    pages = sorted(GUIDE.glob("*.md"))
    text = "".join(page.read_text(encoding="utf-8") for page in pages)
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_the_robot_example_runs(capsys) -> None:
    (example,) = [block for block in code_blocks() if "class Machine" in block]
    namespace: dict = {}
    exec(compile(example, str(GUIDE / "your-robot.md"), "exec"), namespace)  # noqa: S102
    stats, runner = namespace["stats"], namespace["runner"]
    assert stats.steps == 100 and runner.trials == 2
    assert isinstance(namespace["Machine"](), felis.Robot), "runs through send/receive"
    out = capsys.readouterr().out
    assert "Trial(trial=2" in out and "replays per step" in out


def test_the_export_snippet_is_the_agents_mean_action(tmp_path: Path, monkeypatch) -> None:
    (snippet,) = [block for block in code_blocks() if 'np.load("policy.npz")' in block]
    agent = felis.Agent("replaying-bac", 31, 6, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(50):  # move the weights away from their initial values
        agent.act(rng.normal(size=31))
        agent.observe(float(rng.normal()), rng.normal(size=31), False, False)
        agent.learn()
    monkeypatch.chdir(tmp_path)
    felis.export_policy(agent, "policy.npz", env="felis/HalfCheetah-v0")
    namespace: dict = {}
    exec(compile(snippet, str(GUIDE / "evaluation.md"), "exec"), namespace)  # noqa: S102
    state = rng.normal(size=31)
    np.testing.assert_allclose(namespace["mu"](state), agent.act(state, explore=False), atol=1e-12)


def test_the_onnx_snippet_gives_the_environments_action(tmp_path: Path, monkeypatch) -> None:
    pytest.importorskip("onnxruntime", reason="the ONNX snippet needs the test extra")
    (snippet,) = [block for block in code_blocks() if "onnxruntime.InferenceSession" in block]
    agent = felis.Agent("sac", 3, 1, seed=0, action_bound=30.0)
    monkeypatch.chdir(tmp_path)
    felis.export_policy(agent, "policy.onnx", env="Pendulum-v1")  # behind the adapter
    namespace: dict = {}
    exec(compile(snippet, str(GUIDE / "evaluation.md"), "exec"), namespace)  # noqa: S102
    env: Any = felis.envs.make("Pendulum-v1")  # a ScaleAction
    state = np.array([0.3, -0.9, 2.0])
    expected = env.action(agent.act(state, explore=False))
    np.testing.assert_allclose(namespace["act"](state), expected, rtol=1e-5)


def test_every_command_and_algorithm_is_documented() -> None:
    import argparse

    import felis.cli

    parser = felis.cli.build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    commands = set(sub.choices)
    assert "reproduce" in commands
    index = (GUIDE / "index.md").read_text(encoding="utf-8")
    table = index.split("## Commands", 1)[1].split("###", 1)[0]
    listed = set(re.findall(r"^\| `felis (\w+)", table, flags=re.M))
    assert listed == commands, "docs/guide/index.md's table of commands"
    first_line = felis.cli.__doc__.splitlines()[0]
    assert all(c in first_line for c in commands), "the CLI's docstring"
    for algorithm in felis.algorithms():
        assert f'``"{algorithm}"``' in felis.__doc__, f"the package docstring omits {algorithm}"


def test_docs_name_no_machine_paths_or_tracker_items() -> None:
    # The docs are read away from the machine the project was made on, without its tracker.
    root = GUIDE.parents[1]
    written = [p for p in sorted((root / "docs").rglob("*.md")) if "results" not in p.parts]
    for page in [root / "README.md", *written]:
        text = page.read_text(encoding="utf-8")
        for pattern in (
            r"/work/",
            r"/home/\w",
            r"/tmp/",
            r"\bissues?\b",
            r"\bsessions?\b",
            r"\bthe target\b(?! critic)",
        ):
            assert not re.search(pattern, text), f"{page.name}: {pattern}"
    assert "felis.demo" not in (root / "README.md").read_text(encoding="utf-8")
