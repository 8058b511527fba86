"""docs/robot.md's worked driver runs as it is: a driver behind the robot-side limits, served
in a thread, driven by an agent across the loopback link for one second."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

pytest.importorskip("zmq")

DOC = Path(__file__).resolve().parent.parent / "docs" / "robot.md"


def test_the_worked_driver_runs(capsys) -> None:
    (code,) = re.findall(r"```python\n(.*?)```", DOC.read_text(encoding="utf-8"), flags=re.S)
    exec(compile(code, str(DOC), "exec"), {"__name__": "robot_doc"})
    out = capsys.readouterr().out
    said = re.search(r"^(\d+) ticks, (\d+) late, (\d+) lost", out, flags=re.M)
    assert said is not None, out
    assert int(said.group(1)) == 100
