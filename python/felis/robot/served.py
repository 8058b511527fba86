"""A simulated task served in a process of its own, as a robot across a real process boundary.

``Config(env="served:felis/HalfCheetah-v0", clock="real-time", env_options={...})`` trains on
:class:`ServedRobot`: it starts ``felis serve`` (:mod:`felis.robot.server`) for the task in a
child process on a free loopback port, with the options' added latency, jitter and loss, and
is that robot's agent side (:class:`~felis.robot.link.RemoteRobot`) to the runner. The task
then runs on the robot's clock, one control step per period of wall-clock time, whatever the
learner does, as a physical machine would; closing it stops the server.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import tempfile
from typing import Any

from felis.robot.link import RemoteRobot
from felis.robot.transport import RobotLinkError

__all__ = ["LINKED", "SERVED", "ServedRobot", "is_robot", "linked_address", "served_task"]

#: The prefix of an environment id that is served (``served:ENV_ID``).
SERVED = "served:"
#: The prefix of an environment id that is a robot served elsewhere, by its address
#: (``robot:tcp://HOST:PORT``: a :class:`~felis.robot.link.RemoteRobot`).
LINKED = "robot:"
_STARTUP_SECONDS = 60.0  # importing felis and building the task in the child


def served_task(env: str) -> str | None:
    """The task of a served environment id (``served:Pendulum-v1`` -> ``Pendulum-v1``), or
    ``None`` for another id."""
    return env[len(SERVED) :] if env.startswith(SERVED) else None


def linked_address(env: str) -> str | None:
    """The address of a robot served elsewhere (``robot:tcp://127.0.0.1:5755`` ->
    ``tcp://127.0.0.1:5755``), or ``None`` for another id."""
    return env[len(LINKED) :] if env.startswith(LINKED) else None


def is_robot(env: str) -> bool:
    """Whether `env` names a robot (``served:`` or ``robot:``), which runs on its own clock."""
    return served_task(env) is not None or linked_address(env) is not None


class ServedRobot:
    """`task` served by ``felis serve`` in a child process, and the link to it.

    Args:
        task: A Gymnasium id.
        latency_ms, jitter_ms, loss: The link's impairment
            (:class:`~felis.robot.server.Impairment`).
        seed: Seed of the served task and of the loss.
        trial_steps: End each trial after this many steps (default: the task's own).
        timeout: Seconds the agent waits for a tick before the link counts as down.

    Raises:
        RobotLinkError: the server did not start (its error is in the message).
    """

    def __init__(
        self,
        task: str,
        *,
        latency_ms: float = 0.0,
        jitter_ms: float = 0.0,
        loss: float = 0.0,
        seed: int = 0,
        trial_steps: int | None = None,
        timeout: float = 5.0,
    ) -> None:
        argv = [sys.executable, "-m", "felis.cli", "serve", task, "--port", "0"]
        argv += ["--latency-ms", str(latency_ms), "--jitter-ms", str(jitter_ms)]
        argv += ["--loss", str(loss), "--seed", str(seed), "--exit-with-parent"]
        if trial_steps is not None:
            argv += ["--trial-steps", str(trial_steps)]
        self.task = task
        # its warnings go to a file, not a pipe that nobody reads and that would fill
        self._errors = tempfile.TemporaryFile(mode="w+")
        self._server = subprocess.Popen(
            argv,
            stdout=subprocess.PIPE,
            stderr=self._errors,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            # a session of its own: a terminal's Ctrl-C goes to the run, which ends its trial
            # and checkpoints with the robot still ticking, then stops it
            start_new_session=True,
        )
        out = self._server.stdout
        # its first line says where it listens; a child that hangs is given up on
        ready = out is not None and select.select([out], [], [], _STARTUP_SECONDS)[0]
        line = out.readline() if ready and out is not None else ""
        if " on tcp://" not in line:
            self._server.kill()
            self._server.wait(timeout=_STARTUP_SECONDS)
            self._errors.seek(0)
            said = (self._errors.read() or line).strip().splitlines()
            reason = said[-1] if said else "it printed nothing"
            raise RobotLinkError(f"felis serve {task} did not start: {reason}")
        address = line.split(" on ", 1)[1].split(",", 1)[0].strip()
        try:
            self.link = RemoteRobot(address, timeout=timeout)
        except Exception:
            self._stop()
            raise

    def __getattr__(self, name: str) -> Any:
        # reset, send, receive, control_period, the spaces, accounts: the link's
        return getattr(self.link, name)

    def _stop(self) -> None:
        if self._server.poll() is None:
            self._server.send_signal(signal.SIGINT)  # the server writes its safe command
            try:
                self._server.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._server.kill()
                self._server.wait()

    def close(self) -> None:
        """Closes the link and stops the server."""
        if "link" in self.__dict__:
            self.link.close()
        self._stop()
        if self._server.stdout is not None:
            self._server.stdout.close()
        self._errors.close()

    def __del__(self) -> None:
        if "_server" in self.__dict__:
            self._stop()
