"""A process ends with its parent (felis.orphan): however the parent dies, SIGKILL included."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

PYTHON_PATH = str(Path(__file__).resolve().parent.parent / "python")

# The parent starts a child that watches it, says the child's pid, and waits to be killed.
PARENT = textwrap.dedent(
    """
    import subprocess, sys, time
    child = subprocess.Popen([sys.executable, "-c", sys.argv[1], sys.argv[2]])
    print(child.pid, flush=True)
    time.sleep(60)
    """
)
CHILD = textwrap.dedent(
    """
    import sys, threading, time
    from pathlib import Path
    from felis.orphan import on_parent_exit
    gone = threading.Event()
    on_parent_exit(gone.set, every=0.05)
    Path(sys.argv[1] + ".watching").touch()
    if gone.wait(30):
        Path(sys.argv[1]).write_text("the parent went")
    """
)


def test_a_watched_child_calls_back_when_its_parent_is_killed(tmp_path: Path) -> None:
    said = tmp_path / "said"
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT, CHILD, str(said)],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": PYTHON_PATH},
    )
    try:
        assert parent.stdout is not None
        child = int(parent.stdout.readline())
        deadline = time.monotonic() + 30
        while not (tmp_path / "said.watching").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        assert not said.exists(), "nothing said while the parent lives"
        parent.send_signal(signal.SIGKILL)
        parent.wait(5)
        deadline = time.monotonic() + 20
        while not said.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert said.read_text() == "the parent went"
    finally:
        parent.kill()
        parent.wait()
        if parent.stdout is not None:
            parent.stdout.close()
        try:
            os.kill(child, signal.SIGKILL)
        except (ProcessLookupError, UnboundLocalError):
            pass
