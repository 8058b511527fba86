"""The link between two machines, as two network namespaces this test makes itself (root and
``ip`` needed, else skipped): a robot served in one, an agent in the other, over a CURVE link on
the namespaces' own veth pair. No other address is ever a target; every wait is bounded."""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("zmq")

PYTHON_PATH = str(Path(__file__).resolve().parent.parent / "python")
# Addresses that exist only on the veth pair between the two namespaces made here.
ROBOT_IP, AGENT_IP = "10.231.77.1", "10.231.77.2"
PORT = 5790


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


@pytest.fixture
def two_machines() -> Iterator[tuple[str, str]]:
    """Two network namespaces joined by a veth pair: (the robot's, the agent's)."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("network namespaces need root and iproute2's ip")
    robot, agent = f"felis-robot-{os.getpid()}", f"felis-agent-{os.getpid()}"
    veth = f"fv{os.getpid() % 100000}"
    try:
        _ip("netns", "add", robot)
        _ip("netns", "add", agent)
    except subprocess.CalledProcessError as err:
        for ns in (robot, agent):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)
        pytest.skip(f"cannot make network namespaces here: {err.stderr.decode().strip()}")
    try:
        _ip("link", "add", f"{veth}r", "type", "veth", "peer", "name", f"{veth}a")
        _ip("link", "set", f"{veth}r", "netns", robot)
        _ip("link", "set", f"{veth}a", "netns", agent)
        for ns, dev, address in ((robot, f"{veth}r", ROBOT_IP), (agent, f"{veth}a", AGENT_IP)):
            _ip("-n", ns, "addr", "add", f"{address}/30", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield robot, agent
    finally:
        for ns in (robot, agent):  # the veth pair goes with them
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)


AGENT = textwrap.dedent(
    """
    import json, sys
    from pathlib import Path
    import felis
    from felis.robot.link import RemoteRobot
    from felis.robot.transport import RobotLinkError

    address = sys.argv[1]
    server_key, key, stranger = (Path(a) for a in sys.argv[2:5])
    try:
        RemoteRobot(address, server_key=server_key, key=stranger, timeout=1)
        refused = False
    except RobotLinkError as err:
        refused = "no robot answered" in str(err)  # CURVE drops a stranger's handshake
    with RemoteRobot(address, server_key=server_key, key=key, timeout=5) as robot:
        agent = felis.Agent("replaying-bac", robot.obs_dim, robot.act_dim, seed=0)
        trials = []
        runner = felis.Runner(robot, agent, clock="real-time", on_trial_end=trials.append)
        stats = runner.run(steps=60)
        accounts = robot.accounts()
    print(json.dumps({"steps": stats.steps, "trials": len(trials), "refused": refused,
                      "commands": accounts["commands"], "ticks": accounts["ticks"]}))
    """
)


def test_an_agent_drives_a_robot_on_another_machine_over_an_authenticated_link(
    two_machines: tuple[str, str], tmp_path: Path
) -> None:
    import zmq.auth

    robot_ns, agent_ns = two_machines
    for folder in ("robot", "agents", "other"):
        (tmp_path / folder).mkdir()
    _, robot_secret = zmq.auth.create_certificates(str(tmp_path / "robot"), "robot")
    _, agent_secret = zmq.auth.create_certificates(str(tmp_path / "agents"), "agent")
    _, stranger_secret = zmq.auth.create_certificates(str(tmp_path / "other"), "stranger")
    env = {**os.environ, "PYTHONPATH": PYTHON_PATH}
    serve = subprocess.Popen(
        ["ip", "netns", "exec", robot_ns, sys.executable, "-m", "felis.cli", "serve",
         "Pendulum-v1", "--bind", ROBOT_IP, "--port", str(PORT), "--key", robot_secret,
         "--clients", str(tmp_path / "agents"), "--trial-steps", "20", "--seconds", "60"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        assert serve.stdout is not None
        line = serve.stdout.readline()
        assert f"on tcp://{ROBOT_IP}:{PORT}" in line, line + (serve.stderr or io.StringIO()).read()
        agent = subprocess.run(
            ["ip", "netns", "exec", agent_ns, sys.executable, "-c", AGENT,
             f"tcp://{ROBOT_IP}:{PORT}", str(Path(robot_secret).with_suffix(".key")),
             agent_secret, stranger_secret],
            capture_output=True, text=True, env=env, timeout=120,
        )  # fmt: skip
        assert agent.returncode == 0, agent.stderr
        said = json.loads(agent.stdout.strip().splitlines()[-1])
    finally:
        serve.kill()
        serve.wait(10)
        for stream in (serve.stdout, serve.stderr):
            if stream is not None:
                stream.close()
    assert said["refused"], "an agent whose key the robot does not hold is not served"
    assert said["steps"] == said["commands"] == 60 and said["trials"] >= 2
